"""The controller node: ``ros2 run rwbike_control controller`` (node name ``controller``).

It runs the selected strategy (LQR, LMPC or NMPC) at ``rate_hz`` on the node clock, from
``imu/data`` + ``wheel/joint_states`` (``sensing:=imu``) or ``state/true``
(``sensing:=ideal``), and publishes ``motor/voltage_cmd``, ``state/estimate`` (the state it
used) and ``/diagnostics``. With ``use_sim_time:=true`` it takes the controller's half of
the lockstep protocol (``docs/architecture.md``): a tick waits until the samples stamped at
its time have arrived (at most ``lockstep_wait_timeout_s`` of wall time), and every tick
publishes exactly one command.

Every command goes through the safety supervisor (:mod:`rwbike_control.supervisor`): the
motor is driven only while armed (``auto_arm`` near upright, or the ``~/arm`` service;
``~/disarm``), stale input (``stale_timeout_s`` on the node clock) gives 0 V and a fault
that clears by itself, a failing or overrunning MPC solve is replaced by the LQR command of
the same tick (latched after 3 in a row, released after 50 good shadow solves), a fall
(``fall_tilt_limit_deg`` for ``fall_time_s``) latches FALLEN at 0 V until re-armed upright,
and the published voltage is always finite and within ``voltage_limit_v``. A sample that is
not finite, impossible, in the wrong frame or out of order is dropped, counted and logged
once per burst; time going back (a replayed bag with ``--loop``) forgets the held samples
and restarts the strategies' warm starts. In lockstep a solve's deadline is judged on its
CPU time (:mod:`rwbike_control.fault_injection`), so the host's load cannot make a
deterministic run fall back. ``fault_injection`` (``fail``, ``slow``) is a test and
diagnostic tool that makes the strategy's solves fail or overrun.

``controller/ready`` (``std_msgs/Bool``, latched: ``contract.READY_QOS``) is True while the
controller acts — the supervisor is armed, so every required input is fresh and valid, and
a command goes out every tick — and False otherwise; it is published False at start and on
every change (evaluated at each tick). The plant holds the bike until it has seen True and
a command after it. An ``imu/data`` estimate flagged not yet valid (the filter calibrates,
``convert.imu_estimate_valid``) is kept — it completes a pending lockstep tick, so the
loop goes on with 0 V — but not acted on: ``not_ready:imu``, no arming, ready False.

``/diagnostics`` carries one status ``controller: control loop``: every
``diagnostics_period_s`` of wall time (``report: periodic``), and at each tick whose
supervisor outcome differs from the tick before (``report: change``, stamped with the
tick's time), so each transition is in a recorded bag at the tick it happened.

The node only maps messages and parameters: sample checks and the tick rule are
:mod:`rwbike_control.sensing`, strategy switching and rebuilds :mod:`rwbike_control.switching`,
the safety rules :mod:`rwbike_control.supervisor`, the parameters
:mod:`rwbike_control.controller_params`. Topics, QoS, frames and conversions come
from :mod:`rwbike_msgs_py`; parameters are declared and validated with
:mod:`rwbike_msgs_py.params`. ``docs/nodes.md`` lists them all.
"""

from __future__ import annotations

import sys
import time
from functools import partial

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger

from rwbike_msgs_py import contract, convert, entry, params

from . import controller_params
from . import supervisor as sup
from .fault_injection import FaultInjectingStrategy
from .sensing import (
    FRAME,
    IMU,
    INVALID,
    OLD_STAMP,
    REJECTION_REASONS,
    TRUE_STATE,
    WHEEL,
    StateAssembler,
    Tick,
    TickScheduler,
)
from .strategies import SOLVERS, Strategy
from .strategies.base import PAPER_VOLTAGE_LIMIT_V
from .switching import SETTING_NAMES, StrategySettings, StrategySwitcher

#: How often, per wait timeout, a pending lockstep tick is checked against it (wall clock).
_WATCHDOG_CHECKS_PER_TIMEOUT = 5
#: Events of one kind less than this far apart (node clock, s) are one burst: logged once.
_BURST_QUIET_S = 1.0
#: The injected ``slow`` solve takes this many times the solve budget.
_SLOW_FACTOR = 1.5
#: Why the supervisor refused a sample, in the coarser words of the node's own counters
#: (``rejected_<reason>``): unusable values, the wrong frame, or out of order.
_REJECTION_KIND = {
    sup.REASON_DECODE: INVALID, sup.REASON_NON_FINITE: INVALID,
    sup.REASON_OUT_OF_RANGE: INVALID, sup.REASON_INVALID: INVALID,
    sup.REASON_STAMP_NOT_FINITE: INVALID, sup.REASON_STAMP_OUT_OF_RANGE: INVALID,
    FRAME: FRAME,
    sup.REASON_STAMP_REPEATED: OLD_STAMP, sup.REASON_STAMP_BACKWARDS: OLD_STAMP,
}


def _value_problem(source: str, values: tuple) -> tuple[str, str]:
    """(reason, detail) for a decoded sample's numbers; ('', '') when they are usable."""
    if source == IMU:
        return sup.sample_problem({'tilt': values[0], 'tilt_rate': values[1]},
                                  {'tilt': sup.TILT_LIMIT_RAD,
                                   'tilt_rate': sup.RATE_LIMIT_RAD_S})
    if source == WHEEL:
        return sup.sample_problem({'wheel_angle': values[0], 'wheel_speed': values[1]},
                                  {'wheel_speed': sup.WHEEL_SPEED_LIMIT_RAD_S})
    return sup.state_problem(values)


class ControllerNode(Node):
    """Balancing controller: sensing → supervised strategy → motor voltage, with diagnostics."""

    def __init__(self, **kwargs):
        super().__init__(contract.CONTROLLER_NODE, **kwargs)
        self._declare_parameters()
        get = self._value
        self.lockstep = bool(get('use_sim_time'))
        settings = self._settings({})
        self.switcher = StrategySwitcher(get('strategy'), settings)
        self.assembler = StateAssembler(get('sensing'), imu_frame=contract.IMU_FRAME)
        # The scheduler's timeout: how long a lockstep tick waits (wall clock) for its
        # samples; in realtime, how old (node clock) the samples of a tick may be.
        self.scheduler = TickScheduler(
            self.assembler, self.lockstep,
            get('lockstep_wait_timeout_s') if self.lockstep else get('stale_timeout_s'))
        self.supervisor = sup.Supervisor(self._supervisor_config(params.rules(self).values()),
                                         self._wrap(self.switcher.active))
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._last_voltage = 0.0
        self._last_output: sup.SupervisorOutput | None = None
        self._last_report_key = None
        self._last_tick_ns: int | None = None
        self._last_seen_ns = 0          # the latest node-clock time the supervisor was given
        self._last_fault = ''
        self._last_rejection = ''
        self._rejected = dict.fromkeys(REJECTION_REASONS, 0)
        self._reported_rejections = 0
        self._bursts = sup.BurstLog(quiet_s=_BURST_QUIET_S)
        self._stats = _TickStats()
        self._estimate_pub = self.create_publisher(JointState, contract.ESTIMATE_TOPIC,
                                                   contract.STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                               contract.DIAGNOSTICS_QOS)
        inputs = ({contract.IMU_TOPIC: (Imu, self._on_imu),
                   contract.WHEEL_TOPIC: (JointState, self._on_wheel)}
                  if self.assembler.sensing == 'imu' else
                  {contract.TRUE_STATE_TOPIC: (JointState, self._on_true_state)})
        # In lockstep the plant starts the run once it sees a subscriber on each of its sensor
        # topics and this node's command publisher. It cannot see whether imu/data, which the
        # filter publishes, is connected to this node: so the command topic is offered only
        # once it is, and the filter's sample stamped t_0 cannot be lost to discovery.
        self._waiting_for = {contract.IMU_TOPIC} & set(inputs) if self.lockstep else set()
        for topic, (msg_type, callback) in inputs.items():
            self.create_subscription(msg_type, topic, callback, contract.STREAM_QOS,
                                     event_callbacks=SubscriptionEventCallbacks(
                                         matched=partial(self._on_input_matched, topic)))
        self._voltage_pub = None
        if not self._waiting_for:
            self._offer_command_topic()
        # controller/ready: False until the supervisor drives the motor (latched, so a plant
        # started later reads it at once).
        self._ready = False
        self._ready_pub = self.create_publisher(Bool, contract.CONTROLLER_READY_TOPIC,
                                                contract.READY_QOS)
        self._ready_pub.publish(Bool(data=False))
        self.create_service(Trigger, '~/arm', self._on_arm)
        self.create_service(Trigger, '~/disarm', self._on_disarm)
        # The control timer is on the node clock (sim time in lockstep: it fires when /clock
        # reaches each t_k); the watchdog and diagnostics run on wall time, so they keep going
        # while the simulation waits.
        self._control_timer = self.create_timer(1.0 / get('rate_hz'), self._on_control_timer)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self._watchdog = self.create_timer(
                get('lockstep_wait_timeout_s') / _WATCHDOG_CHECKS_PER_TIMEOUT,
                self._on_watchdog, clock=steady)
        self.create_timer(get('diagnostics_period_s'), self._on_diagnostics_timer,
                          clock=steady)
        c = self.supervisor.config
        self.get_logger().info(
            f'{self.switcher.active.name} from {self.assembler.sensing} sensing at '
            f'{get("rate_hz"):g} Hz, {"lockstep (sim time)" if self.lockstep else "realtime"}; '
            f'supervisor: {"auto-arm" if c.auto_arm else "arm on request"} below '
            f'{c.arm_tilt_limit_deg:g} deg, stale after {c.stale_timeout_s:g} s, solve budget '
            f'{c.solve_budget_s * 1e3:.2f} ms, fall beyond {c.fall_tilt_limit_deg:g} deg for '
            f'{c.fall_time_s:g} s')

    # --- parameters ------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        p = params.rules(self)
        controller_params.declare(p)
        # Weights, horizon, preset and limit must give a strategy that can be designed; the
        # supervisor's limits must fit together.
        p.add_check(self._check_settings)
        p.add_check(lambda values: self._supervisor_config(values) and None)

    def _check_settings(self, values) -> None:
        self._settings(values).validate()  # raises ValueError naming the bad setting

    def _value(self, name: str):
        return self.get_parameter(name).value

    def _settings(self, values) -> StrategySettings:
        """The strategy settings from parameter values (missing ones: current or default)."""
        current = {n: self._value(n) for n in (*SETTING_NAMES, 'rate_hz') if self.has_parameter(n)}
        current.update(values)
        if 'rate_hz' in current:
            current['dt_s'] = 1.0 / float(current['rate_hz'])
        return StrategySettings().with_changes(current)

    def _supervisor_config(self, values) -> sup.SupervisorConfig:
        """The supervisor's settings from parameter values (missing ones: the defaults).

        Raises
        ------
        ValueError
            Naming the setting that does not fit (e.g. an arm limit beyond the fall limit).
        """
        fields = {n: values[n] for n in controller_params.SUPERVISOR_PARAMS if n in values}
        period = 1.0 / float(values.get('rate_hz', 100.0))
        return sup.SupervisorConfig(
            required_sources=sup.sources_for_sensing(values.get('sensing', 'imu')),
            control_period_s=period,
            voltage_limit_v=values.get('voltage_limit_v', PAPER_VOLTAGE_LIMIT_V),
            solve_budget_s=values.get('solve_budget_fraction', 0.7) * period, **fields)

    def _wrap(self, strategy: Strategy, mode: str | None = None) -> FaultInjectingStrategy:
        """The strategy as the supervisor runs it: timed on the right clock, faults injected."""
        budget = self._supervisor_config(params.rules(self).values()).solve_budget_s
        return FaultInjectingStrategy(
            strategy, mode=self._value('fault_injection') if mode is None else mode,
            slow_s=_SLOW_FACTOR * budget, solve_clock='cpu' if self.lockstep else 'wall')

    def _apply_parameters(self, changed) -> None:
        """Post-set callback: the change was validated; hand it to the cores."""
        values = params.changed(changed)
        if 'strategy' in values:
            self.switcher.request_strategy(values['strategy'])
        if 'lockstep_wait_timeout_s' in values and self.lockstep:
            self.scheduler.stale_timeout_s = float(values['lockstep_wait_timeout_s'])
            self._watchdog.timer_period_ns = int(
                values['lockstep_wait_timeout_s'] / _WATCHDOG_CHECKS_PER_TIMEOUT * 1e9)
        if 'fault_injection' in values:
            self.supervisor.strategy.mode = values['fault_injection']
            self.get_logger().warning(f'fault injection: {values["fault_injection"]}')
        if any(name in SETTING_NAMES for name in values):
            self.switcher.request_settings(self._settings(values))

    def _on_input_matched(self, topic: str, info) -> None:
        if info.current_count >= 1 and topic in self._waiting_for:
            self._waiting_for.discard(topic)
            if not self._waiting_for and self._voltage_pub is None:
                self.get_logger().info(f'{topic} connected: offering {contract.VOLTAGE_TOPIC}')
                self._offer_command_topic()

    def _offer_command_topic(self) -> None:
        self._voltage_pub = self.create_publisher(Float64, contract.VOLTAGE_TOPIC,
                                                  contract.COMMAND_QOS)

    # --- time ------------------------------------------------------------------------------
    def _now_ns(self) -> int:
        """The node clock; before the first /clock (lockstep) the latest time seen."""
        now = self.get_clock().now().nanoseconds
        return now if now > 0 else self._last_seen_ns

    def _seen(self, t_ns: int) -> float:
        self._last_seen_ns = t_ns
        return t_ns * 1e-9

    # --- samples ---------------------------------------------------------------------------
    def _on_imu(self, msg: Imu) -> None:
        # A filter still calibrating flags its estimates not valid: kept (a lockstep tick
        # waits for it) but not acted on (not_ready:imu).
        self._offer(IMU, msg.header, lambda: convert.imu_roll(msg),
                    valid=convert.imu_estimate_valid(msg))

    def _on_wheel(self, msg: JointState) -> None:
        self._offer(WHEEL, msg.header, lambda: convert.joint_state_to_wheel(msg))

    def _on_true_state(self, msg: JointState) -> None:
        self._offer(TRUE_STATE, msg.header, lambda: convert.joint_state_to_state(msg))

    def _offer(self, source: str, header, read, valid: bool = True) -> None:
        """Judge one sample (supervisor), keep it (assembler), complete a pending tick."""
        stamp_ns = convert.stamp_to_ns(header.stamp)
        arrival_ns = self.get_clock().now().nanoseconds
        if arrival_ns == 0:
            # Lockstep before the first /clock: the plant's t_0 samples come just before
            # it, and their stamp is the only time there is.
            arrival_ns = max(self._last_seen_ns, min(stamp_ns, int(sup.MAX_TIME_S * 1e9) - 1))
        reason, detail, values = '', '', ()
        if source == IMU and header.frame_id != contract.IMU_FRAME:
            reason = FRAME
            detail = f'frame {header.frame_id!r}, expected {contract.IMU_FRAME!r}'
        else:
            try:
                values = tuple(float(v) for v in read())
                if len(values) != (4 if source == TRUE_STATE else 2):
                    raise ValueError(f'{len(values)} values')
                reason, detail = _value_problem(source, values)
            except convert.NonFiniteError as exc:
                reason, detail = sup.REASON_NON_FINITE, f'not usable: {exc}'
            except (ValueError, TypeError) as exc:
                reason, detail = sup.REASON_DECODE, f'not usable: {exc}'
        verdict = self.supervisor.input_sample(source, stamp_ns * 1e-9, self._seen(arrival_ns),
                                               ok=not reason, reason=reason)
        if verdict.reset:
            # Time went back (a replay started again): the held samples are of another run.
            self.assembler.forget_samples()
            self.get_logger().info(f'{source} sample stamped {convert.exact_s(stamp_ns)} s: time '
                                   'went back, held samples forgotten, warm starts reset')
        if not verdict.accepted:
            if verdict.reason in (sup.REASON_STAMP_BACKWARDS, sup.REASON_STAMP_REPEATED):
                detail = (f'stamped {stamp_ns} ns, older than or the same as the last '
                          f'accepted one')
            self._refused(source, verdict.reason, f'{source} sample {detail}', arrival_ns)
            return
        rejection = self.assembler.offer(source, stamp_ns, lambda: values, header.frame_id,
                                         valid=valid)
        if rejection is not None:   # the supervisor's checks include the assembler's
            self._refused(source, rejection.reason, rejection.message, arrival_ns)
            return
        for tick in self.scheduler.on_sample():
            self._run(tick)

    def _refused(self, source: str, reason: str, message: str, now_ns: int) -> None:
        self._rejected[_REJECTION_KIND.get(reason, INVALID)] += 1
        self._last_rejection = message
        if self._bursts.event('sample refusals', now_ns * 1e-9):
            counts = ', '.join(f'{k} {v}' for k, v in self._rejected.items())
            self.get_logger().warning(f'refused a sample: {message} (refused so far: {counts}; '
                                      'more of them are summed up, not logged)')

    # --- services ---------------------------------------------------------------------------
    def _on_arm(self, request, response):
        response.success, response.message = self.supervisor.request_arm(
            self._seen(self._now_ns()))
        if response.success:   # (rclpy wants one severity per logging call site)
            self.get_logger().info(f'~/arm: {response.message}')
        else:
            self.get_logger().warning(f'~/arm: {response.message}')
        return response

    def _on_disarm(self, request, response):
        response.success, response.message = self.supervisor.request_disarm(
            self._seen(self._now_ns()))
        self.get_logger().warning(f'~/disarm: {response.message}')
        return response

    # --- ticks -----------------------------------------------------------------------------
    def _on_control_timer(self) -> None:
        t_ns = self.get_clock().now().nanoseconds
        for tick in self.scheduler.on_tick(t_ns, time.monotonic()):
            self._run(tick)

    def _on_watchdog(self) -> None:
        for tick in self.scheduler.on_wall_time(time.monotonic()):
            self._run(tick)

    def _run(self, tick: Tick) -> None:
        out = self._command(tick)
        # The command first: in lockstep the plant is waiting for it. (Without the command
        # topic no plant has started yet: there is nobody to send it to.)
        if self._voltage_pub is not None:
            self._voltage_pub.publish(convert.voltage_msg(out.voltage))
        self._last_voltage = out.voltage
        if tick.state is not None:
            self._estimate_pub.publish(convert.state_to_joint_state(tick.state, tick.t_ns))
        # Ready: acting (armed: every input fresh and valid) and publishing each command.
        ready = out.state is sup.SupervisorState.ARMED and self._voltage_pub is not None
        if ready != self._ready:
            self._ready = ready
            self._ready_pub.publish(Bool(data=ready))
            self.get_logger().info(f'tick at {convert.exact_s(tick.t_ns)} s: '
                                   f'{contract.CONTROLLER_READY_TOPIC} {str(ready).lower()} '
                                   f'({out.message})')
        key = (out.state, out.active, out.fault_text, out.fallback,
               self.supervisor.strategy.mode)
        if key != self._last_report_key:
            self._last_report_key = key
            self._publish_diagnostics('change', tick.t_ns)

    def _command(self, tick: Tick) -> sup.SupervisorOutput:
        """The one place where a command is decided: the supervisor around the strategy."""
        strategy = self.switcher.at_tick(tick.state, self._last_voltage)
        wrapped = self.supervisor.strategy
        if strategy is not wrapped.inner:   # switched, or a rebuilt generation swapped in
            if strategy.config.voltage_limit_v != self.supervisor.config.voltage_limit_v:
                self.supervisor.set_voltage_limit(strategy.config.voltage_limit_v)
            self.supervisor.set_strategy(self._wrap(strategy, wrapped.mode))
        self._stats.begin_tick(tick.t_ns)
        self._last_tick_ns = tick.t_ns
        previous = self._last_output
        now_ns = tick.t_ns
        if 0 < self._last_seen_ns - now_ns <= self.supervisor.config.stamp_reset_s * 1e9:
            # A tick completed late, after a newer time was seen: judge it at that time (a
            # clock going back by more is a restart of time, which the supervisor handles).
            now_ns = self._last_seen_ns
        out = self.supervisor.tick(self._seen(now_ns), tick.state, tick.not_ready)
        self._last_output = out
        if out.result is not None:
            self._stats.solve(out.result.solve_time_s, out.result.status)
        now_s = tick.t_ns * 1e-9
        if out.detail and self._bursts.event('strategy failures', now_s):
            self.get_logger().warning(f'tick at {now_s:.3f} s: {out.detail}')
        before = previous.fault_text if previous is not None else ''
        if out.fault_text != before:
            if out.fault_text:
                self._last_fault = f'{now_s:.3f} s: {out.message}'
                self._stats.new_faults += 1
                self.get_logger().warning(f'tick at {now_s:.3f} s: {out.message}')
            else:
                self.get_logger().info(f'tick at {now_s:.3f} s: faults cleared, {out.message}')
        return out

    # --- diagnostics -----------------------------------------------------------------------
    def _on_diagnostics_timer(self) -> None:
        now_s = self._now_ns() * 1e-9
        for burst in self._bursts.poll(now_s):
            self.get_logger().warning(burst.message)
        self._publish_diagnostics('periodic', self._now_ns())

    def _publish_diagnostics(self, report: str, stamp_ns: int) -> None:
        stats, out = self._stats, self._last_output
        rejected_total = sum(self._rejected.values())
        values: dict = {'report': report}
        if out is not None:   # no strategy or fault to report before the first tick
            values[contract.DIAG_KEY_STRATEGY] = out.active
            values[contract.DIAG_KEY_FAULT] = out.fault_text
            values.update(out.diagnostic_values())
        else:
            values['supervisor_state'] = self.supervisor.state.value
        # The counters as they are now (samples refused since the last tick included).
        values.update(sorted(self.supervisor.counters().items()))
        values.update({
            'tick': stats.ticks,
            'tick_time_s': ('' if self._last_tick_ns is None
                            else convert.exact_s(self._last_tick_ns)),
            'ready': 'true' if self._ready else 'false',
            'fault_injection': self.supervisor.strategy.mode,
            'strategy_requested': self.switcher.wanted,
            **{f'{n}_solver': getattr(self.switcher.settings, f'{n}_solver') for n in SOLVERS},
            'sensing': self.assembler.sensing,
            'mode': 'lockstep' if self.lockstep else 'realtime',
            'rate_hz': self._value('rate_hz'),
            'ticks': stats.ticks,
            'solve_time_last_s': stats.solve_last_s,
            'solve_time_mean_s': stats.solve_mean_s(),
            'solve_time_max_s': stats.solve_max_s,
            'last_fault': self._last_fault,
            'stale_ticks': self.scheduler.stale_ticks,
            'rejected_total': rejected_total,
            **{f'rejected_{k}': v for k, v in self._rejected.items()},
            'last_rejection': self._last_rejection,
            'rebuild_pending': self.switcher.rebuild_pending,
            'rebuilds': self.switcher.rebuilds,
            'build_error': self.switcher.build_error,
            'voltage_last_v': self._last_voltage,
        })
        ages = self.supervisor.source_ages_s(self._seen(max(self._now_ns(),
                                                            self._last_seen_ns)))
        for source, age in ages.items():
            values[f'age_{source}_s'] = '' if age is None else age
        if report == 'periodic':
            values['measured_rate_hz'] = stats.rate_hz()
            new_faults, self._stats.new_faults = stats.new_faults, 0
            new_rejections = rejected_total - self._reported_rejections
            self._reported_rejections = rejected_total
        else:
            new_faults = new_rejections = 0
        if self.switcher.build_error:
            level, message = 'ERROR', 'strategy rebuild failed: ' + self.switcher.build_error
        elif out is None:
            level, message = 'OK', 'waiting for the first tick'
        else:
            level, message = out.level, out.message
            if level == 'OK' and (new_faults or new_rejections):
                level = 'WARN'
                message += (f'; {new_faults} faults, {new_rejections} refused samples since the '
                            'last report')
        status = convert.diagnostic_status(f'{self.get_name()}: control loop',
                                           self.get_fully_qualified_name(), level, message,
                                           values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = convert.ns_to_stamp(stamp_ns)
        self._diag_pub.publish(array)

    def destroy_node(self) -> None:
        self.switcher.close()
        super().destroy_node()


class _TickStats:
    """Counters behind /diagnostics (what the node saw since start / since the last report)."""

    def __init__(self):
        self.ticks = 0
        self.last_tick_ns: int | None = None
        self.new_faults = 0   # fault onsets since the last periodic report
        self.solve_last_s = 0.0
        self.solve_max_s = 0.0
        self.last_status = ''
        self._solve_sum_s = 0.0
        self._solves = 0
        self._period_ticks = 0
        self._period_start_ns: int | None = None

    def begin_tick(self, t_ns: int) -> None:
        self.ticks += 1
        self.last_tick_ns = t_ns

    def solve(self, solve_time_s: float, status: str) -> None:
        self.solve_last_s = solve_time_s
        self.solve_max_s = max(self.solve_max_s, solve_time_s)
        self.last_status = status
        self._solve_sum_s += solve_time_s
        self._solves += 1

    def solve_mean_s(self) -> float:
        return self._solve_sum_s / self._solves if self._solves else 0.0

    def rate_hz(self) -> float:
        """Ticks per second of node-clock time since the last call (0 if unknown)."""
        start_ticks, start_ns = self._period_ticks, self._period_start_ns
        self._period_ticks, self._period_start_ns = self.ticks, self.last_tick_ns
        if start_ns is None or self.last_tick_ns is None or self.last_tick_ns <= start_ns:
            return 0.0
        return (self.ticks - start_ticks) / ((self.last_tick_ns - start_ns) * 1e-9)


def main(args=None) -> int:
    """``ros2 run rwbike_control controller``: :func:`rwbike_msgs_py.entry.run_node`."""
    return entry.run_node(ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
