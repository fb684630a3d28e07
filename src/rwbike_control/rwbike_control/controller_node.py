"""The controller node: ``ros2 run rwbike_control controller`` (node name ``controller``).

It runs the selected strategy (LQR, LMPC or NMPC) at ``rate_hz`` on the node clock, from
``imu/data`` + ``wheel/joint_states`` (``sensing:=imu``) or ``state/true``
(``sensing:=ideal``), and publishes ``motor/voltage_cmd``, ``state/estimate`` (the state it
used) and ``/diagnostics``. With ``use_sim_time:=true`` it takes the controller's half of
the lockstep protocol (``docs/architecture.md``): a tick waits until the samples stamped at
its time have arrived, and every tick publishes exactly one command.

The node only maps messages and parameters: sample checks and the tick rule are
:mod:`rwbike_control.sensing`, strategy switching and rebuilds :mod:`rwbike_control.switching`.
Topics, QoS, frames and conversions come from :mod:`rwbike_msgs_py`; parameters are declared
and validated with :mod:`rwbike_msgs_py.params`. ``docs/nodes.md`` lists them all.
"""

from __future__ import annotations

import math
import sys
import time
from functools import partial

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64

from rwbike_msgs_py import contract, convert, params, shutdown
from rwbike_plant.model import PRESETS

from .sensing import (
    IMU,
    REJECTION_REASONS,
    SENSING_MODES,
    TRUE_STATE,
    WHEEL,
    StateAssembler,
    Tick,
    TickScheduler,
)
from .strategies import STRATEGIES
from .strategies.base import PAPER_HORIZON, PAPER_Q_DIAG, PAPER_R, PAPER_VOLTAGE_LIMIT_V
from .switching import (
    HORIZON_RANGE,
    MAX_VOLTAGE_LIMIT_V,
    NMPC_SOLVERS,
    SETTING_NAMES,
    StrategySettings,
    StrategySwitcher,
)

#: How often, per stale timeout, a pending lockstep tick is checked against it (wall clock).
_WATCHDOG_CHECKS_PER_TIMEOUT = 5
#: Minimum wall time (s) between two log lines about refused samples (one per burst).
_REJECTION_LOG_PERIOD_S = 2.0


def _check_q_diag(value) -> str | None:
    return None if len(value) == 4 else f'needs 4 entries (Q = diag(q_diag)), got {len(value)}'


class ControllerNode(Node):
    """Balancing controller: sensing → strategy → motor voltage, with diagnostics."""

    def __init__(self, **kwargs):
        super().__init__(contract.CONTROLLER_NODE, **kwargs)
        self._declare_parameters()
        get = self._value
        self.lockstep = bool(get('use_sim_time'))
        settings = self._settings({})
        self.switcher = StrategySwitcher(get('strategy'), settings)
        self.assembler = StateAssembler(get('sensing'), imu_frame=contract.IMU_FRAME)
        self.scheduler = TickScheduler(self.assembler, self.lockstep, get('stale_timeout_s'))
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._last_voltage = 0.0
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
        # The control timer is on the node clock (sim time in lockstep: it fires when /clock
        # reaches each t_k); the watchdog and diagnostics run on wall time, so they keep going
        # while the simulation waits.
        self._control_timer = self.create_timer(1.0 / get('rate_hz'), self._on_control_timer)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self._watchdog = self.create_timer(
                get('stale_timeout_s') / _WATCHDOG_CHECKS_PER_TIMEOUT, self._on_watchdog,
                clock=steady)
        self.create_timer(get('diagnostics_period_s'), self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'{self.switcher.active.name} from {self.assembler.sensing} sensing at '
            f'{get("rate_hz"):g} Hz, {"lockstep (sim time)" if self.lockstep else "realtime"}')

    # --- parameters ------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        p = params.rules(self)
        p.declare('strategy', 'lqr', 'Control strategy; switchable at run time (bumpless, '
                  'applied at the next tick).', choices=STRATEGIES)
        p.declare('sensing', 'imu', 'State source: imu = imu/data (tilt, tilt rate) + '
                  'wheel/joint_states (wheel angle, speed); ideal = state/true.',
                  choices=SENSING_MODES, read_only=True)
        p.declare('rate_hz', 100.0, 'Control rate (Hz) on the node clock; the strategies are '
                  'designed for δ = 1/rate_hz, which must equal the plant\'s control period.',
                  range=(0.0, 1000.0), min_exclusive=True, read_only=True)
        p.declare('preset', 'paper', 'Model preset the strategies are designed with.',
                  choices=tuple(PRESETS))
        p.declare('q_diag', [float(v) for v in PAPER_Q_DIAG],
                  'Diagonal of the state weight Q for [tilt, tilt_rate, wheel_angle, '
                  'wheel_speed] (each >= 0).', range=(0.0, None), check=_check_q_diag)
        p.declare('r', PAPER_R, 'Input weight R (> 0, per V²).', range=(0.0, None),
                  min_exclusive=True)
        p.declare('horizon', PAPER_HORIZON, 'MPC prediction horizon N (steps of δ).',
                  range=HORIZON_RANGE)
        p.declare('voltage_limit_v', PAPER_VOLTAGE_LIMIT_V,
                  'Motor voltage bound |V| <= voltage_limit_v (V).',
                  range=(0.0, MAX_VOLTAGE_LIMIT_V), min_exclusive=True)
        p.declare('nmpc_solver', 'sqp', 'NLP solver of the NMPC: sqp (CasADi sqpmethod with '
                  'qrqp, the paper\'s method) or ipopt.', choices=tuple(NMPC_SOLVERS))
        p.declare('stale_timeout_s', 0.5, 'Lockstep: longest wall-clock wait (s) of a tick for '
                  'its samples before it is computed with what is there (stale). Realtime: '
                  'samples older than this (s) make the tick stale.', range=(0.0, 60.0),
                  min_exclusive=True)
        p.declare('diagnostics_period_s', 1.0, 'Period (s, wall clock) of /diagnostics.',
                  range=(0.0, 3600.0), min_exclusive=True, read_only=True)
        # Weights, horizon, preset and limit must give a strategy that can be designed.
        p.add_check(self._check_settings)

    def _check_settings(self, values) -> None:
        self._settings(values).validate()  # raises ValueError naming the bad setting

    def _value(self, name: str):
        return self.get_parameter(name).value

    def _settings(self, values) -> StrategySettings:
        """The strategy settings from parameter values (missing ones: current or default)."""
        current = {n: self._value(n) for n in ('preset', 'q_diag', 'r', 'horizon',
                                               'voltage_limit_v', 'nmpc_solver', 'rate_hz')
                   if self.has_parameter(n)}
        current.update(values)
        if 'rate_hz' in current:
            current['dt_s'] = 1.0 / float(current['rate_hz'])
        return StrategySettings().with_changes(current)

    def _apply_parameters(self, changed) -> None:
        """Post-set callback: the change was validated; hand it to the cores."""
        values = params.changed(changed)
        if 'strategy' in values:
            self.switcher.request_strategy(values['strategy'])
        if 'stale_timeout_s' in values:
            self.scheduler.stale_timeout_s = float(values['stale_timeout_s'])
            if self.lockstep:
                self._watchdog.timer_period_ns = int(
                    values['stale_timeout_s'] / _WATCHDOG_CHECKS_PER_TIMEOUT * 1e9)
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

    # --- samples ---------------------------------------------------------------------------
    def _on_imu(self, msg: Imu) -> None:
        self._offer(IMU, msg.header, lambda: convert.imu_roll(msg))

    def _on_wheel(self, msg: JointState) -> None:
        self._offer(WHEEL, msg.header, lambda: convert.joint_state_to_wheel(msg))

    def _on_true_state(self, msg: JointState) -> None:
        self._offer(TRUE_STATE, msg.header, lambda: convert.joint_state_to_state(msg))

    def _offer(self, source: str, header, read) -> None:
        rejection = self.assembler.offer(source, convert.stamp_to_ns(header.stamp), read,
                                         header.frame_id)
        if rejection is not None:
            counts = ', '.join(f'{k} {v}' for k, v in self.assembler.rejected.items())
            self.get_logger().warning(f'refused a sample: {rejection.message} (refused so '
                                      f'far: {counts})',
                                      throttle_duration_sec=_REJECTION_LOG_PERIOD_S)
            return
        for tick in self.scheduler.on_sample():
            self._run(tick)

    # --- ticks -----------------------------------------------------------------------------
    def _on_control_timer(self) -> None:
        t_ns = self.get_clock().now().nanoseconds
        for tick in self.scheduler.on_tick(t_ns, time.monotonic()):
            self._run(tick)

    def _on_watchdog(self) -> None:
        for tick in self.scheduler.on_wall_time(time.monotonic()):
            self._run(tick)

    def _run(self, tick: Tick) -> None:
        voltage = self._command(tick)
        # The command first: in lockstep the plant is waiting for it. (Without the command
        # topic no plant has started yet: there is nobody to send it to.)
        if self._voltage_pub is not None:
            self._voltage_pub.publish(convert.voltage_msg(voltage))
        self._last_voltage = voltage
        if tick.state is not None:
            self._estimate_pub.publish(convert.state_to_joint_state(tick.state, tick.t_ns))

    def _command(self, tick: Tick) -> float:
        """The one place where a strategy's result becomes the published voltage.

        Faults are counted for diagnostics: no state yet (0 V), stale input (computed
        anyway), a solver that reports failure (the strategy's own fallback is applied), an
        exception in the strategy (the LQR of the same design takes over). The output is
        always finite and within ``voltage_limit_v``.
        """
        stats = self._stats
        strategy = self.switcher.at_tick(tick.state, self._last_voltage)
        stats.begin_tick(tick.t_ns)
        if tick.stale:
            stats.fault('stale_input', f'input {tick.input_age_s:.3g} s old at tick '
                                       f'{tick.t_ns * 1e-9:.3f} s')
        if tick.state is None:
            stats.fault('no_input', 'no sample from ' + ', '.join(self.assembler.required))
            return 0.0
        try:
            result = strategy.compute(tick.state)
        except Exception as exc:  # noqa: BLE001 - a strategy error must not stop the loop
            stats.fault('strategy_error', f'{strategy.name}: {exc}')
            result = self.switcher.fallback().compute(tick.state)
        if not result.success:
            stats.fault('solver_failure', f'{strategy.name}: {result.status}')
        stats.solve(result.solve_time_s, result.status)
        limit = self.switcher.settings.voltage_limit_v
        voltage = result.voltage if math.isfinite(result.voltage) else 0.0
        return min(limit, max(-limit, float(voltage)))

    # --- diagnostics -----------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        stats, rejected = self._stats, self.assembler.rejected
        rate = stats.rate_hz()
        values = {
            contract.DIAG_KEY_STRATEGY: self.switcher.active.name,
            'strategy_requested': self.switcher.wanted,
            'sensing': self.assembler.sensing,
            'mode': 'lockstep' if self.lockstep else 'realtime',
            'rate_hz': self._value('rate_hz'),
            'measured_rate_hz': rate,
            'ticks': stats.ticks,
            'solve_time_last_s': stats.solve_last_s,
            'solve_time_mean_s': stats.solve_mean_s(),
            'solve_time_max_s': stats.solve_max_s,
            'solver_status': stats.last_status,
            contract.DIAG_KEY_FAULT: ','.join(stats.tick_faults),
            'faults': stats.faults_total,
            **{f'fault_{k}': v for k, v in sorted(stats.faults.items())},
            'last_fault': stats.last_fault,
            'stale_ticks': self.scheduler.stale_ticks,
            'rejected_total': sum(rejected.values()),
            **{f'rejected_{k}': rejected[k] for k in REJECTION_REASONS},
            'last_rejection': (self.assembler.last_rejection.message
                               if self.assembler.last_rejection else ''),
            'rebuild_pending': self.switcher.rebuild_pending,
            'rebuilds': self.switcher.rebuilds,
            'build_error': self.switcher.build_error,
            'voltage_last_v': self._last_voltage,
        }
        new_faults, new_rejections = stats.take_period(sum(rejected.values()))
        if self.switcher.build_error:
            level, message = 'ERROR', 'strategy rebuild failed: ' + self.switcher.build_error
        elif new_faults or new_rejections:
            level, message = 'WARN', (f'{new_faults} faults, {new_rejections} refused samples '
                                      'since the last report')
        else:
            level, message = 'OK', f'{self.switcher.active.name} running'
        status = convert.diagnostic_status(f'{self.get_name()}: control loop',
                                           self.get_fully_qualified_name(), level, message,
                                           values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = convert.ns_to_stamp(now_ns)
        self._diag_pub.publish(array)

    def destroy_node(self) -> None:
        self.switcher.close()
        super().destroy_node()


class _TickStats:
    """Counters behind /diagnostics (what the node saw since start / since the last report)."""

    def __init__(self):
        self.ticks = 0
        self.last_tick_ns: int | None = None
        self.faults: dict[str, int] = {}
        self.tick_faults: list[str] = []  # the faults of the last tick
        self.faults_total = 0
        self.last_fault = ''
        self.solve_last_s = 0.0
        self.solve_max_s = 0.0
        self.last_status = ''
        self._solve_sum_s = 0.0
        self._solves = 0
        self._period_ticks = 0
        self._period_start_ns: int | None = None
        self._period_faults = 0
        self._reported_rejections = 0

    def begin_tick(self, t_ns: int) -> None:
        self.ticks += 1
        self.last_tick_ns = t_ns
        self.tick_faults = []

    def fault(self, kind: str, detail: str) -> None:
        self.tick_faults.append(kind)
        self.faults[kind] = self.faults.get(kind, 0) + 1
        self.faults_total += 1
        self.last_fault = f'{kind}: {detail}'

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

    def take_period(self, rejections_total: int) -> tuple[int, int]:
        """New faults and new refused samples since the last report."""
        faults = self.faults_total - self._period_faults
        rejections = rejections_total - self._reported_rejections
        self._period_faults, self._reported_rejections = self.faults_total, rejections_total
        return faults, rejections


def main(args=None) -> int:
    """Entry point of ``ros2 run rwbike_control controller``; returns the exit status.

    Ctrl-C and SIGTERM end the spin between two callbacks (:mod:`rwbike_msgs_py.shutdown`):
    exit status 0, no traceback. A refused start-up parameter: a one-line message, status 2.
    """
    shutdown.init(args)
    node = None
    try:
        try:
            node = ControllerNode()
        except ValueError as exc:  # a start-up parameter was refused: say which
            print(f'controller: error: {exc}', file=sys.stderr)
            return 2
        rclpy.spin_until_future_complete(node, shutdown.stop_on_signals(node))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
