"""The controller node: ``ros2 run rwbike_control controller`` (node name ``controller``).

It runs the selected strategy (LQR, LMPC or NMPC) every ``control_period_s`` on the node
clock, from ``imu/data`` + ``wheel/joint_states`` (``sensing:=imu``) or ``state/true``
(``sensing:=ideal``), through the safety supervisor, and publishes ``motor/voltage_cmd``,
``state/estimate`` (the state the tick used), ``controller/ready`` (latched, True while it
acts) and ``/diagnostics``; ``~/arm`` and ``~/disarm`` are its services. With
``use_sim_time:=true`` it takes the controller's half of the lockstep protocol
(``docs/architecture.md``): a tick waits until the samples stamped at its time have arrived
(at most ``lockstep_wait_timeout_s`` of wall time), and every tick publishes exactly one
command. Every rule, parameter and diagnostics key: ``docs/nodes.md`` ("controller").

This module only maps messages, parameters, timers and services onto
:class:`rwbike_control.control_loop.ControlLoop` (the loop without ROS) and publishes what
it returns. The parameters are declared in :mod:`rwbike_control.controller_params`; topics,
QoS, frames and conversions come from :mod:`rwbike_msgs_py`.
"""

from __future__ import annotations

import sys
import time
from functools import partial

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger

from rwbike_msgs_py import contract, convert, entry, params
from rwbike_msgs_py.lockstep import FirstMatchPublisher

from . import controller_params
from .control_loop import NO_PROBLEM, ControlLoop, TickOutput, check_parameters
from .samples import REASON_DECODE, REASON_NON_FINITE
from .sensing import IMU, TRUE_STATE, WHEEL, GridTimer

#: How often, per wait timeout, a pending lockstep tick is checked against it (wall clock).
_WATCHDOG_CHECKS_PER_TIMEOUT = 5


class ControllerNode(Node):
    """Balancing controller: sensing → supervised strategy → motor voltage, with diagnostics."""

    def __init__(self, **kwargs):
        super().__init__(contract.CONTROLLER_NODE, **kwargs)
        rules = params.rules(self)
        controller_params.declare(rules)
        # Weights, horizon, preset and limit must give a strategy that can be designed; the
        # supervisor's limits must fit together.
        rules.add_check(check_parameters)
        values = rules.values()
        self.lockstep = bool(self.get_parameter('use_sim_time').value)
        self.loop = ControlLoop(values, self.lockstep, imu_frame=contract.IMU_FRAME,
                                log=self._log)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._estimate_pub = self.create_publisher(JointState, contract.ESTIMATE_TOPIC,
                                                   contract.STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                               contract.DIAGNOSTICS_QOS)
        inputs = ({contract.IMU_TOPIC: (Imu, self._on_imu),
                   contract.WHEEL_TOPIC: (JointState, self._on_wheel)}
                  if values['sensing'] == 'imu' else
                  {contract.TRUE_STATE_TOPIC: (JointState, self._on_true_state)})
        # In lockstep the plant starts the run once it sees a subscriber on each of its sensor
        # topics and this node's command publisher. It cannot see whether imu/data, which the
        # filter publishes, is connected to this node: so the command topic is offered only
        # once it is, and the filter's sample stamped t_0 cannot be lost to discovery. (Not
        # for the plant's own topics: a test or recorder freezes the plant while this node
        # connects, and a frozen plant cannot be discovered.) Commands are held until the
        # command topic has first matched a subscriber (rwbike_msgs_py.lockstep).
        self._waiting_for = {contract.IMU_TOPIC} & set(inputs) if self.lockstep else set()
        self._input_subs = {
            topic: self.create_subscription(msg_type, topic, callback, contract.STREAM_QOS,
                                            event_callbacks=SubscriptionEventCallbacks(
                                                matched=partial(self._on_input_matched, topic)))
            for topic, (msg_type, callback) in inputs.items()}
        self._voltage_pub = None
        if not self._waiting_for:
            self._offer_command_topic()
        # controller/ready: False until the supervisor drives the motor (latched, so a plant
        # started later reads it at once).
        self._ready_pub = self.create_publisher(Bool, contract.CONTROLLER_READY_TOPIC,
                                                contract.READY_QOS)
        self._ready_pub.publish(Bool(data=False))
        self.create_service(Trigger, '~/arm', self._on_arm)
        self.create_service(Trigger, '~/disarm', self._on_disarm)
        # The control timer is on the node clock; in lockstep (sim time) it is the GridTimer
        # evaluated at each change of /clock, not an rclpy timer, which the EventsExecutor
        # fires unreliably on sim time (sensing.GridTimer). The watchdog and diagnostics run
        # on wall time, so they keep going while the simulation waits.
        period_s = values[contract.CONTROL_PERIOD_PARAM]
        if self.lockstep:
            self._grid = GridTimer(convert.s_to_ns(period_s), self._clock_ns())
            self._clock_jumps = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1),
                              min_backward=Duration(nanoseconds=-1)),
                post_callback=self._on_clock_change)
        else:
            self.create_timer(period_s, self._on_control_timer)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self._watchdog = self.create_timer(
                values['lockstep_wait_timeout_s'] / _WATCHDOG_CHECKS_PER_TIMEOUT,
                self._on_watchdog, clock=steady)
        self.create_timer(values['diagnostics_period_s'], self._on_diagnostics_timer,
                          clock=steady)
        c = self.loop.supervisor.config
        self.get_logger().info(
            f'{self.loop.switcher.active.name} from {values["sensing"]} sensing every '
            f'{period_s:g} s, {"lockstep (sim time)" if self.lockstep else "realtime"}; '
            f'supervisor: {"auto-arm" if c.auto_arm else "arm on request"} below '
            f'{c.arm_tilt_limit_deg:g} deg, stale after {c.stale_timeout_s:g} s, solve budget '
            f'{c.solve_budget_s * 1e3:.2f} ms, fall beyond {c.fall_tilt_limit_deg:g} deg for '
            f'{c.fall_time_s:g} s')

    # --- parameters, logging -----------------------------------------------------------------
    def _apply_parameters(self, changed) -> None:
        """Post-set callback: the change was validated; hand it to the loop."""
        changes = params.changed(changed)
        self.loop.apply(changes, params.rules(self).values())
        if 'lockstep_wait_timeout_s' in changes and self.lockstep:
            self._watchdog.timer_period_ns = int(
                changes['lockstep_wait_timeout_s'] / _WATCHDOG_CHECKS_PER_TIMEOUT * 1e9)

    def _log(self, level: str, text: str) -> None:
        # (rclpy wants one severity per logging call site)
        if level == 'warning':
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def _on_input_matched(self, topic: str, info) -> None:
        if info.current_count >= 1 and topic in self._waiting_for:
            self._waiting_for.discard(topic)
            if not self._waiting_for and self._voltage_pub is None:
                self.get_logger().info(f'{topic} connected: offering {contract.VOLTAGE_TOPIC}')
                self._offer_command_topic()

    def _offer_command_topic(self) -> None:
        self._voltage_pub = FirstMatchPublisher(
            self, Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS, hold=self.lockstep,
            on_sent_held=lambda n: self.get_logger().info(
                f'{contract.VOLTAGE_TOPIC} connected: sending the {n} command(s) held until '
                'then'))
        self.loop.publishing = True

    def _clock_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # --- samples -----------------------------------------------------------------------------
    def _on_imu(self, msg: Imu) -> None:
        # A filter still calibrating flags its estimates not valid: kept (a lockstep tick
        # waits for it) but not acted on (not_ready:imu).
        self._offer(IMU, msg, convert.imu_roll, convert.imu_estimate_valid(msg))

    def _on_wheel(self, msg: JointState) -> None:
        self._offer(WHEEL, msg, convert.joint_state_to_wheel)

    def _on_true_state(self, msg: JointState) -> None:
        self._offer(TRUE_STATE, msg, convert.joint_state_to_state)

    def _offer(self, source: str, msg, read, valid: bool = True) -> None:
        """Decode one sample and hand it to the loop; publish the ticks it completes."""
        values, problem = (), NO_PROBLEM
        try:
            values = tuple(float(v) for v in read(msg))
        except convert.NonFiniteError as exc:
            problem = (REASON_NON_FINITE, f'not usable: {exc}')
        except (ValueError, TypeError) as exc:
            problem = (REASON_DECODE, f'not usable: {exc}')
        header = msg.header
        self._publish_ticks(self.loop.on_sample(
            source, convert.stamp_to_ns(header.stamp), values, self._clock_ns(),
            frame_id=header.frame_id, valid=valid, problem=problem))

    # --- services ----------------------------------------------------------------------------
    def _on_arm(self, request, response):
        response.success, response.message = self.loop.request_arm(self._clock_ns())
        if response.success:
            self.get_logger().info(f'~/arm: {response.message}')
        else:
            self.get_logger().warning(f'~/arm: {response.message}')
        return response

    def _on_disarm(self, request, response):
        response.success, response.message = self.loop.request_disarm(self._clock_ns())
        self.get_logger().warning(f'~/disarm: {response.message}')
        return response

    # --- ticks -------------------------------------------------------------------------------
    def _on_control_timer(self) -> None:
        self._publish_ticks(self.loop.on_tick(self._clock_ns(), time.monotonic()))

    def _on_clock_change(self, _jump) -> None:
        # (called by rcl while the /clock callback sets the clock, on the executor's thread)
        if self._grid.on_clock(self._clock_ns()):
            self._on_control_timer()

    def _on_watchdog(self) -> None:
        self._publish_ticks(self.loop.on_wall_time(time.monotonic()))

    def _publish_ticks(self, ticks: list[TickOutput]) -> None:
        for tick in ticks:
            # The command first: in lockstep the plant is waiting for it. (Without the
            # command topic no plant has started yet: there is nobody to send it to.)
            if self._voltage_pub is not None:
                self._voltage_pub.publish(convert.voltage_msg(tick.voltage))
            if tick.state is not None and self._estimate_pub.get_subscription_count():
                self._estimate_pub.publish(convert.state_to_joint_state(tick.state, tick.t_ns))
            if tick.ready is not None:
                self._ready_pub.publish(Bool(data=tick.ready))
                self.get_logger().info(f'tick at {convert.exact_s(tick.t_ns)} s: '
                                       f'{contract.CONTROLLER_READY_TOPIC} '
                                       f'{str(tick.ready).lower()} ({tick.note})')
            if tick.report:
                self._publish_diagnostics('change', tick.t_ns)

    # --- diagnostics -------------------------------------------------------------------------
    def _on_diagnostics_timer(self) -> None:
        self._publish_diagnostics('periodic')

    def _publish_diagnostics(self, report: str, stamp_ns: int | None = None) -> None:
        status = self.loop.diagnostics(report, self._clock_ns(), stamp_ns)
        values: dict = {'report': report}
        out = self.loop.last_output
        if out is not None:   # no strategy or fault to report before the first tick
            values[contract.DIAG_KEY_STRATEGY] = out.active
            values[contract.DIAG_KEY_FAULT] = out.fault_text
        values.update(status.values)
        values.update({contract.diag_key_publishers(topic): sub.get_publisher_count()
                       for topic, sub in self._input_subs.items()})
        array = DiagnosticArray(status=[convert.diagnostic_status(
            f'{self.get_name()}: control loop', self.get_fully_qualified_name(), status.level,
            status.message, values)])
        array.header.stamp = convert.ns_to_stamp(status.stamp_ns)
        self._diag_pub.publish(array)

    def destroy_node(self) -> None:
        self.loop.close()
        super().destroy_node()


def main(args=None) -> int:
    """``ros2 run rwbike_control controller``: :func:`rwbike_msgs_py.entry.run_node`."""
    return entry.run_node(ControllerNode, args, events_executor=True)


if __name__ == '__main__':
    sys.exit(main())
