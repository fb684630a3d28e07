"""The simulated plant: ``ros2 run rwbike_plant sim`` (node ``plant``).

It integrates the nonlinear model (:mod:`rwbike_plant.plant_core`, stepped by
:mod:`rwbike_plant.plant_drivers`) and publishes what the robot's sensors would:
``imu/data_raw`` (:mod:`rwbike_plant.sensors`), ``wheel/joint_states`` (the encoder),
``state/true`` (ground truth) and ``/diagnostics``; it applies ``motor/voltage_cmd``
(clipped to ``supply_voltage_v``, zero-order hold) and pushes from ``disturbance/push``; the
``~/reset`` service puts the bike back into its initial state. Topics, parameters,
diagnostics and the rules below in full: ``docs/nodes.md`` ("plant").

The held bike: by default the plant starts with the bike held still at its initial state
(a hand on the robot, :mod:`rwbike_plant.hold`), publishing the samples of a bike at rest
with time going on, and lets go once the controller is ready (``controller/ready`` True and
a command after it) and it has held for ``min_hold_s``; the release is logged and reported
on ``/diagnostics`` at that instant (``released_at_s``).

``mode:=realtime`` (default): the model follows the wall clock; a steady timer at the IMU
rate integrates the elapsed time, a command is applied from its receipt, and the command
watchdog (:class:`rwbike_plant.watchdog.CommandWatchdog`) applies 0 V once no command has
come for ``command_timeout_s``.

``mode:=lockstep``: the plant owns time and publishes ``/clock`` (docs/architecture.md): it
waits for the controller on the graph (``wait_for``) and checks that it runs on the same
``control_period_s`` (:mod:`rwbike_plant.period_check`; it does not start otherwise),
publishes the samples stamped ``t_k`` then ``/clock = t_k``, waits for one voltage command
(re-publishing ``/clock`` every 50 ms of wall time), integrates the period publishing the
samples inside it (each followed by its ``/clock``), and repeats; ``duration_s > 0`` ends
the run cleanly after that much simulated time from the release.

Design: everything runs in callbacks of one executor (rclpy's ``EventsExecutor``) on the main
thread —
steady-clock timers (immune to ``use_sim_time``: the plant drives sim time, it must not wait
on it) and the command subscription, which integrates a period when the command arrives.
Nothing blocks, so a stop request is served within
:data:`rwbike_msgs_py.entry.EVENTS_POLL_S` (:func:`rwbike_msgs_py.entry.run_node`).
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger

from rwbike_msgs_py import contract, convert, entry, params
from rwbike_plant import sensors, sim_params
from rwbike_plant.hold import HoldRelease
from rwbike_plant.period_check import PeriodCheck
from rwbike_plant.plant_core import PlantCore, Samples
from rwbike_plant.plant_drivers import LockstepPlant, RealtimePlant
from rwbike_plant.sim_params import MODEL_FIELDS, bike_parameters

#: Wall time between re-published /clock messages while a lockstep period waits (s).
CLOCK_REPUBLISH_S = 0.05
#: Once the controller is matched, wait this long (wall) before t_0, so the first samples
#: find every link connected: the plant sees only its own matches, and the links between
#: the other nodes (filter -> controller) may take a few hundred ms more to match under
#: load (a t_0 sample lost there stalls the controller's first tick).
SETTLE_S = 1.0
#: Lockstep: how often (wall clock, s) the plant logs what it is still waiting for.
WAITING_LOG_S = 10.0
#: At the end of a run, wait at most this long (wall) for subscribers to acknowledge: an
#: observer still working through a lockstep run's backlog gets its last samples (it returns
#: at once when every subscriber has them; only a reader that stopped costs the whole wait).
FINAL_LINGER_S = 3.0
#: In realtime, a longer stall of this process is skipped over (the state held, the time
#: counted in skipped_s) rather than integrated: a simulator that could not run for a while
#: (a loaded machine) must not move the bike open-loop over a stretch nobody could observe
#: or control. 50 ms (5 control periods) is about the longest stall that a balancing
#: controller rides out with the command it held.
MAX_CATCH_UP_S = 0.05
#: While the bike is held longer than min_hold_s, log what the hold waits for this often (s).
HOLD_LOG_PERIOD_S = 10.0


class PlantNode(Node):
    """The simulated plant node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(contract.PLANT_NODE, **kwargs)
        self._declare_parameters()
        p = params.rules(self).values()
        self.mode = p['mode']
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

        imu = sensors.ImuModel(p['imu_height_m'], p['gravity_m_s2'], p['gyro_bias_rad_s'],
                               p['gyro_noise_std_rad_s'], p['accel_noise_std_m_s2'],
                               *sensors.noise_sources(p['noise_seed'], p['noise_from_release']))
        encoder = sensors.EncoderModel(p['encoder_counts_per_rev'],
                                       nominal_period_s=1.0 / p['encoder_rate_hz'])
        x0 = [math.radians(p['initial_tilt_deg']), p['initial_tilt_rate_rad_s'],
              p['initial_wheel_angle_rad'], p['initial_wheel_speed_rad_s']]
        self._initial_state = x0
        self.resets = 0
        if self.mode == 'lockstep':
            start_ns = convert.s_to_ns(p['start_time_s'])
        else:
            start_ns = self.get_clock().now().nanoseconds
        self.core = PlantCore(
            bike_parameters(p), x0, start_ns, imu=imu, encoder=encoder,
            rates_hz={'imu': p['imu_rate_hz'], 'encoder': p['encoder_rate_hz'],
                      'truth': p['truth_rate_hz']},
            physics_step_s=p['physics_step_s'], voltage_limit_v=p['supply_voltage_v'],
            push_duration_s=p['push_duration_s'])
        hold = p['hold_until_controller']
        # Realtime: the release also waits until the graph has settled (SETTLE_S without a
        # new subscriber), so an observer started first still gets held samples; lockstep
        # must not depend on such wall-clock events (it waits for the graph before t_0).
        self.hold = HoldRelease(start_ns, p['min_hold_s'],
                                settle_s=SETTLE_S if self.mode == 'realtime' else 0.0)
        if self.mode == 'lockstep':
            self.lockstep = LockstepPlant(self.core, p[contract.CONTROL_PERIOD_PARAM],
                                          p['duration_s'], hold=hold)
            self.realtime = None
        else:
            self.lockstep = None
            self.realtime = RealtimePlant(self.core, p['command_timeout_s'], MAX_CATCH_UP_S,
                                          p['duration_s'], hold=hold)
        if not hold:
            self.hold.release(start_ns)
        self._accel_var = p['accel_noise_std_m_s2'] ** 2
        self._gyro_var = p['gyro_noise_std_rad_s'] ** 2
        self._wait_for = p['wait_for']

        self._imu_pub, self._wheel_pub, self._truth_pub = (
            self.create_publisher(msg_type, topic, contract.stream_qos(rate_hz),
                                  event_callbacks=PublisherEventCallbacks(
                                      matched=self._on_subscriber))
            for msg_type, topic, rate_hz in (
                (Imu, contract.IMU_RAW_TOPIC, p['imu_rate_hz']),
                (JointState, contract.WHEEL_TOPIC, p['encoder_rate_hz']),
                (JointState, contract.TRUE_STATE_TOPIC, p['truth_rate_hz'])))
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                               contract.DIAGNOSTICS_QOS)
        self._clock_pub = (self.create_publisher(ClockMsg, contract.CLOCK_TOPIC,
                                                 contract.CLOCK_QOS)
                           if self.mode == 'lockstep' else None)
        self._voltage_sub = self.create_subscription(Float64, contract.VOLTAGE_TOPIC,
                                                     self._on_voltage, contract.COMMAND_QOS)
        self._period_check = PeriodCheck(self, self._voltage_sub.topic_name,
                                         p[contract.CONTROL_PERIOD_PARAM])
        self._refusal = ''   # why the lockstep run does not start ('' if it may)
        self._missing: list[str] = []   # what it waits for on the graph (lockstep)
        self._waiting_logged = time.monotonic()   # (logged every WAITING_LOG_S)
        self.create_subscription(WrenchStamped, contract.DISTURBANCE_TOPIC, self._on_push,
                                 contract.STREAM_QOS)
        self.create_subscription(Bool, contract.CONTROLLER_READY_TOPIC, self._on_ready,
                                 contract.READY_QOS)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.add_post_set_parameters_callback(self._apply_parameters)

        #: Done when a run with ``duration_s > 0`` is over; ``main`` spins until then.
        self.finished = Future()
        self._running = 'holding' if hold else 'running'   # the phase once started
        self.phase = 'waiting for controller' if self.mode == 'lockstep' else self._running
        self.commands_ignored = 0
        self._matched_since: float | None = None
        self._clock_ns: int | None = None
        self._last_clock_wall = 0.0
        self._diag_last = (time.monotonic(), self.core.t_ns)
        self._rtf = math.nan

        if self.mode == 'lockstep':
            self.create_timer(CLOCK_REPUBLISH_S, self._on_lockstep_timer, clock=self._steady)
        else:
            self._publish(self.realtime.start())
            self.create_timer(1.0 / p['imu_rate_hz'], self._on_realtime_timer,
                              clock=self._steady)
            self._publish_diagnostics('start' if hold else 'release')
        self.create_timer(p['diagnostics_period_s'], self._publish_diagnostics,
                          clock=self._steady)
        self.get_logger().info(
            f'plant: {self.mode}, preset {p["preset"]}, tilt {p["initial_tilt_deg"]:g} deg, '
            f'IMU {p["imu_rate_hz"]:g} Hz, encoder {p["encoder_rate_hz"]:g} Hz'
            + (f', period {p[contract.CONTROL_PERIOD_PARAM]:g} s from t = {p["start_time_s"]:g} s'
               if self.mode == 'lockstep' else '')
            + ('; holding the bike until the controller is ready (controller/ready, then a '
               f'command) and for at least {p["min_hold_s"]:g} s' if hold else
               '; the bike is not held (hold_until_controller false)'))

    # --- parameters -------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        sim_params.declare(params.rules(self))

    def _apply_parameters(self, changed) -> None:
        values = params.changed(changed)
        if not hasattr(self, 'core'):  # declaration time: the constructor reads them
            return
        if set(values) & set(MODEL_FIELDS):
            self.core.params = bike_parameters(params.rules(self).values())
        imu = self.core.imu
        for name in ('imu_height_m', 'gyro_bias_rad_s', 'gyro_noise_std_rad_s',
                     'accel_noise_std_m_s2'):
            if name in values:
                setattr(imu, name, float(values[name]))
        if 'gravity_m_s2' in values:
            imu.gravity_m_s2 = float(values['gravity_m_s2'])
        self._accel_var = imu.accel_noise_std_m_s2 ** 2
        self._gyro_var = imu.gyro_noise_std_rad_s ** 2
        if 'supply_voltage_v' in values:
            self.core.voltage_limit_v = float(values['supply_voltage_v'])
        if 'push_duration_s' in values:
            self.core.push_duration_s = float(values['push_duration_s'])
        if 'command_timeout_s' in values and self.realtime is not None:
            self.realtime.command_timeout_s = float(values['command_timeout_s'])
        self.get_logger().info(f'parameters changed: {values}')

    # --- publishing -------------------------------------------------------------------------

    def _publish(self, samples: Samples) -> None:
        # A stream nobody reads is not built (its QoS is volatile: a reader matched later
        # could not get these samples anyway); in lockstep, with ideal sensing, that is
        # three of the four messages of a period.
        t = samples.stamp_ns
        if samples.imu is not None and self._imu_pub.get_subscription_count():
            self._imu_pub.publish(convert.raw_imu(
                samples.imu.accel, samples.imu.gyro, t, contract.IMU_FRAME,
                accel_variance=self._accel_var, gyro_variance=self._gyro_var))
        if samples.encoder is not None and self._wheel_pub.get_subscription_count():
            self._wheel_pub.publish(convert.wheel_to_joint_state(
                samples.encoder.angle, samples.encoder.speed, t))
        if samples.truth is not None and self._truth_pub.get_subscription_count():
            self._truth_pub.publish(convert.state_to_joint_state(samples.truth, t))
        if self._clock_pub is not None:
            self._publish_clock(t)

    def _publish_clock(self, t_ns: int) -> None:
        self._clock_pub.publish(convert.clock_msg(t_ns))
        self._clock_ns = t_ns
        self._last_clock_wall = time.monotonic()

    # --- lockstep ---------------------------------------------------------------------------

    def _start_missing(self) -> list[str]:
        """What the lockstep run still waits for on the graph (empty: the controller is
        there), as the diagnostics say it."""
        missing = [] if self._voltage_sub.get_publisher_count() >= 1 else [
            f'no publisher of {contract.VOLTAGE_TOPIC}']
        ideal = [] if self._truth_pub.get_subscription_count() >= 1 else [
            f'no subscriber of {contract.TRUE_STATE_TOPIC}']
        # imu sensing: the filter takes imu/data_raw, the controller wheel/joint_states, and
        # the filter -> controller link (imu/data) must be on the graph too, else the
        # filtered t_0 sample could be lost.
        imu = [what for what, there in (
            (f'no subscriber of {contract.IMU_RAW_TOPIC}',
             self._imu_pub.get_subscription_count() >= 1),
            (f'no subscriber of {contract.WHEEL_TOPIC}',
             self._wheel_pub.get_subscription_count() >= 1),
            (f'no publisher of {contract.IMU_TOPIC}',
             self.count_publishers(contract.IMU_TOPIC) >= 1),
            (f'no subscriber of {contract.IMU_TOPIC}',
             self.count_subscribers(contract.IMU_TOPIC) >= 1)) if not there]
        if self._wait_for == 'auto':
            return missing + ([f'neither ideal sensing ({", ".join(ideal)}) nor imu sensing '
                               f'({", ".join(imu)})'] if ideal and imu else [])
        return missing + (ideal if self._wait_for == 'ideal' else imu)

    def _controller_present(self) -> bool:
        self._missing = self._start_missing()
        return not self._missing

    def _controller_settled(self, now: float) -> bool:
        """Whether the controller has been on the graph for ``SETTLE_S`` (wall clock) and
        runs on this plant's control period."""
        if not self._controller_present():
            self._matched_since = None
            self._period_check.forget()
            return False
        if self._matched_since is None:
            self._matched_since = now
        refusal = self._period_check.poll(now)
        if refusal is not None and refusal != self._refusal:
            self._refusal = refusal
            if refusal:
                self.get_logger().error(f'not starting the run: {refusal}')
                self._publish_diagnostics()
        return refusal == '' and now - self._matched_since >= SETTLE_S

    def _on_lockstep_timer(self) -> None:
        now = time.monotonic()
        if self.phase == 'waiting for controller':
            if self._missing and now - self._waiting_logged >= WAITING_LOG_S:
                self._waiting_logged = now
                self.get_logger().info(f'waiting for the controller: {", ".join(self._missing)}')
            if self._controller_settled(now):
                self.phase = self._running
                self._publish(self.lockstep.start())
                self._publish_diagnostics('start' if self._running == 'holding' else 'release')
        elif self.phase in ('holding', 'running'):
            if now - self._last_clock_wall >= CLOCK_REPUBLISH_S:
                self._publish_clock(self._clock_ns)

    def _step_lockstep(self, voltage: float) -> None:
        if self.phase not in ('holding', 'running'):
            self.commands_ignored += 1  # before t_0 or after the end: not an answer
            return
        if self.phase == 'holding' and math.isfinite(voltage):
            self._hold_command(self.lockstep.t_k_ns)
        try:
            samples = self.lockstep.step(voltage)
        except ValueError as err:
            self.get_logger().warning(f'command refused: {err}', throttle_duration_sec=1.0)
            return
        for s in samples:
            self._publish(s)
        if self.lockstep.finished:
            self._finish()

    # --- the held bike ----------------------------------------------------------------------

    def _on_ready(self, msg: Bool) -> None:
        if self.hold.holding:
            self.hold.on_ready(msg.data, self.core.t_ns)
            self.get_logger().info(f'{contract.CONTROLLER_READY_TOPIC}: '
                                   f'{str(bool(msg.data)).lower()} (holding the bike)')

    def _on_subscriber(self, info) -> None:
        if info.current_count_change > 0 and self.hold.holding:
            self.hold.on_subscriber(self.core.t_ns)

    def _hold_command(self, t_ns: int) -> None:
        """A finite command arrived while the bike is held: let go at ``t_ns`` if due."""
        self.hold.on_command()
        if not self.hold.may_release(t_ns):
            return
        if self.lockstep is not None:
            self.lockstep.release()
        else:
            for s in self.realtime.release(t_ns):
                self._publish(s)
        self.hold.release(self.core.t_ns)
        self.phase = 'running'
        ready = self.hold.ready_since_ns
        self.get_logger().info(
            f'let go of the bike at t = {convert.exact_s(self.core.t_ns)} s, held for '
            f'{self.hold.held_s(self.core.t_ns):.3f} s (controller ready since '
            f'{convert.exact_s(ready) if ready is not None else "?"} s)')
        self._publish_diagnostics('release')

    # --- realtime ---------------------------------------------------------------------------

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_realtime_timer(self) -> None:
        if self.phase not in ('holding', 'running'):
            return
        for s in self.realtime.tick(self._now_ns()):
            self._publish(s)
        if self.phase == 'holding' and self.hold.held_s(self.core.t_ns) > self.hold.min_hold_ns \
                * 1e-9 + HOLD_LOG_PERIOD_S:
            self.get_logger().info(f'holding the bike, waiting for '
                                   f'{self.hold.waiting_for(self.core.t_ns)}',
                                   throttle_duration_sec=HOLD_LOG_PERIOD_S)
        if self.realtime.finished:
            self._finish()

    # --- inputs -----------------------------------------------------------------------------

    def _on_voltage(self, msg: Float64) -> None:
        if self.lockstep is not None:
            self._step_lockstep(msg.data)
            return
        if self.phase not in ('holding', 'running'):
            self.commands_ignored += 1
            return
        now = self._now_ns()
        rejected = self.core.counters.commands_rejected
        for s in self.realtime.command(msg.data, now):
            self._publish(s)
        if self.core.counters.commands_rejected > rejected:
            self.get_logger().warning(f'command refused: {self.core.counters.last_rejection}',
                                      throttle_duration_sec=1.0)
        elif self.phase == 'holding':
            self._hold_command(max(now, self.core.t_ns))

    def _on_reset(self, request, response):
        """``~/reset``: the initial state from now on (time goes on)."""
        if self.phase == 'finished':
            response.success, response.message = False, 'refused: the run is over'
            return response
        if self.realtime is not None and self.phase in ('holding', 'running'):
            for s in self.realtime.tick(self._now_ns()):
                self._publish(s)
        self.core.reset_state(self._initial_state)
        self.resets += 1
        tilt_deg = math.degrees(self._initial_state[0])
        response.success = True
        response.message = (f'reset to the initial state (tilt {tilt_deg:g} deg) at t = '
                            f'{self.core.t_ns * 1e-9:.3f} s')
        self.get_logger().info(response.message)
        return response

    def _on_push(self, msg: WrenchStamped) -> None:
        try:
            torque, start = convert.push_from_msg(msg)
        except ValueError as err:
            self.core.counters.pushes_received += 1
            self.core.counters.pushes_rejected += 1
            self.core.counters.last_rejection = str(err)
            self.get_logger().warning(f'push refused: {err}', throttle_duration_sec=1.0)
            return
        if self.realtime is not None:
            for s in self.realtime.push(torque, start, self._now_ns()):
                self._publish(s)
        else:
            self.core.push(torque, start)
        self.get_logger().info(f'push of {torque:g} N m at t = '
                               f'{max(start or 0, self.core.t_ns) * 1e-9:.3f} s')

    # --- end and diagnostics ----------------------------------------------------------------

    def _finish(self) -> None:
        self.phase = 'finished'
        self._publish_diagnostics('finished')
        # Let the last samples reach their (reliable) subscribers before the process ends.
        # Acknowledgements may only come with the writer's next heartbeat, so the wait is
        # bounded as a whole: the data itself has been sent by then.
        deadline = time.monotonic() + FINAL_LINGER_S
        for pub in (self._truth_pub, self._wheel_pub, self._imu_pub, self._diag_pub):
            left = deadline - time.monotonic()
            if left <= 0 or not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                break
        self.get_logger().info(f'finished at t = {self.core.t_ns * 1e-9:.3f} s '
                               f'({self._elapsed_s():.3f} s simulated since the release)')
        self.finished.set_result(True)

    def _elapsed_s(self) -> float:
        """Simulated time since the release (s); 0 while the bike is held."""
        released = self.hold.released_ns
        return 0.0 if released is None else (self.core.t_ns - released) * 1e-9

    def _publish_diagnostics(self, report: str = 'periodic') -> None:
        """The plant's status: ``report`` is 'periodic', 'start' (the first sample, the bike
        held), 'release' (at the release instant, stamped with it) or 'finished'."""
        now = time.monotonic()
        wall0, sim0 = self._diag_last
        if report == 'periodic':
            if now > wall0:
                self._rtf = (self.core.t_ns - sim0) * 1e-9 / (now - wall0)
            self._diag_last = (now, self.core.t_ns)
        c = self.core.counters
        x = self.core.state
        status = self.realtime.watchdog_status() if self.realtime is not None else None
        watchdog = self.realtime is not None and self.realtime.watchdog_active
        level, message = 'OK', self.phase
        if self.phase == 'waiting for controller' and self._missing:
            message = f'{self.phase}: {", ".join(self._missing)} yet'
        if self.phase == 'waiting for controller' and self._refusal:
            level, message = 'ERROR', f'not starting the run: {self._refusal}'
        if self.mode == 'lockstep' and self.phase == 'running':
            message = f'running, waiting for the command at t = {self.core.t_ns * 1e-9:.3f} s'
        if watchdog and status.tripped:
            level = 'WARN'
            message = status.message
        elif watchdog and self.phase == 'running':
            message = 'running, no command yet (0 V applied)'
        if self.phase == 'holding':
            held_s = self.hold.held_s(self.core.t_ns)
            level = 'WARN' if self.core.t_ns > self.hold.earliest_ns else 'OK'
            message = (f'holding the bike at its initial state for {held_s:.1f} s, waiting '
                       f'for {self.hold.waiting_for(self.core.t_ns)}')
        elif report == 'release':
            message = (f'let go of the bike at t = {convert.exact_s(self.core.t_ns)} s after '
                       f'holding it {self.hold.held_s(self.core.t_ns):.3f} s')
        released = self.hold.released_ns
        values = {
            'report': report, 'mode': self.mode, 'phase': self.phase,
            # Full precision as text (in realtime this is the wall clock's epoch time).
            'sim_time_s': f'{self.core.t_ns * 1e-9:.6f}',
            contract.DIAG_KEY_RELEASED_AT: '' if released is None else convert.exact_s(released),
            'held_s': self.hold.held_s(self.core.t_ns),
            'min_hold_s': self.hold.min_hold_ns * 1e-9,
            'controller_ready': ('never received' if self.hold.ready is None
                                 else str(self.hold.ready).lower()),
            'elapsed_s': self._elapsed_s(),
            'real_time_factor': self._rtf,
            'commands_received': c.commands_received, 'commands_rejected': c.commands_rejected,
            'commands_ignored': self.commands_ignored,
            'commanded_voltage_v': self.core.commanded_v,
            'applied_voltage_v': self.core.applied_v,
            'watchdog_active': watchdog, 'watchdog_trips': c.watchdog_trips,
            'pushes_received': c.pushes_received, 'pushes_rejected': c.pushes_rejected,
            'disturbance_torque_nm': self.core.disturbance_nm(),
            'skipped_s': c.skipped_s, 'last_rejection': c.last_rejection,
            'tilt_rad': x[0], 'tilt_rate_rad_s': x[1], 'wheel_angle_rad': x[2],
            'wheel_speed_rad_s': x[3],
        }
        if self.lockstep is not None:
            values['period'] = self.lockstep.k
        else:
            wd = status.values()
            values.update({k: wd[k] for k in ('watchdog_timeout_s', 'command_age_s',
                                              'last_command_time_s', 'watchdog_tripped_at_s')})
        values['resets'] = self.resets
        diag = convert.diagnostic_status(f'{self.get_name()}: simulated plant', 'rwbike_sim',
                                         level, message, values)
        array = DiagnosticArray(status=[diag])
        array.header.stamp = convert.ns_to_stamp(self.core.t_ns)
        self._diag_pub.publish(array)


def main(args=None) -> int:
    """``ros2 run rwbike_plant sim``: :func:`rwbike_msgs_py.entry.run_node`."""
    return entry.run_node(PlantNode, args, events_executor=True)


if __name__ == '__main__':
    raise SystemExit(main())
