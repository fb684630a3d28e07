"""The controller's loop without ROS: samples in, one supervised command per tick out.

:class:`ControlLoop` is everything the controller node (``ros2 run rwbike_control
controller``, :mod:`rwbike_control.controller_node`) does between a message and a publish:
it judges each sample (:mod:`rwbike_control.samples`, the supervisor's stamp rules) and keeps
the accepted ones (:class:`~rwbike_control.sensing.StateAssembler`), decides when a tick
runs (the lockstep pending-tick rule, :class:`~rwbike_control.sensing.TickScheduler`), runs
the switched strategy (:mod:`rwbike_control.switching`) under the supervisor
(:mod:`rwbike_control.supervisor`, whose fallback is the switcher's LQR), decides readiness
(``controller/ready``), what is logged (once per burst, :mod:`rwbike_control.burst_log`)
and what ``/diagnostics`` says, and counts the ticks and solve times. The node only maps
messages and parameters onto it and publishes what it returns (``docs/nodes.md``,
"controller"; the lockstep protocol: ``docs/architecture.md``).

Times: ``clock_ns`` is the node clock (sim time in lockstep; 0 before the first ``/clock``),
``wall_s`` a monotonic wall clock in seconds, stamps and ticks integer nanoseconds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from rwbike_msgs_py.times import exact_s

from .burst_log import BurstLog
from .fault_injection import FaultInjectingStrategy
from .samples import (
    KIND_INVALID,
    KIND_OF_REASON,
    MAX_TIME_S,
    REASON_FRAME,
    REASON_STAMP_BACKWARDS,
    REASON_STAMP_REPEATED,
    REJECTION_KINDS,
    values_problem,
)
from .sensing import IMU, StateAssembler, Tick, TickScheduler, sources_for_sensing
from .strategies import SOLVERS, Strategy
from .supervisor import Supervisor
from .supervisor_config import SupervisorConfig
from .supervisor_output import SupervisorOutput, SupervisorState
from .switching import SETTING_NAMES, StrategySettings, StrategySwitcher, build_generation

#: Events of one kind less than this far apart (node clock, s) are one burst: logged once.
BURST_QUIET_S = 1.0
#: The injected ``slow`` solve takes this many times the solve budget.
SLOW_FACTOR = 1.5
#: Supervisor settings that are node parameters (name = SupervisorConfig field).
SUPERVISOR_PARAMS = ('auto_arm', 'arm_tilt_limit_deg', 'recoverable_tilt_deg',
                     'stale_timeout_s', 'fall_tilt_limit_deg', 'fall_time_s')
_MAX_TIME_NS = int(MAX_TIME_S * 1e9)
#: A decoded sample without a problem (the default of :meth:`ControlLoop.on_sample`).
NO_PROBLEM = ('', '')


def strategy_settings(values: Mapping[str, object]) -> StrategySettings:
    """The strategy settings among the controller's parameter values (others are ignored)."""
    return StrategySettings().with_changes(values)


def supervisor_config(values: Mapping[str, object]) -> SupervisorConfig:
    """The supervisor's settings from the controller's parameter values.

    Raises
    ------
    ValueError
        Naming the setting that does not fit (e.g. an arm limit beyond the fall limit).
    """
    period = float(values['control_period_s'])
    return SupervisorConfig(
        required_sources=sources_for_sensing(values['sensing']), control_period_s=period,
        voltage_limit_v=values['voltage_limit_v'],
        solve_budget_s=values['solve_budget_fraction'] * period,
        **{name: values[name] for name in SUPERVISOR_PARAMS})


def check_parameters(values: Mapping[str, object]) -> None:
    """The rules across parameters: a strategy that can be designed, limits that fit.

    Raises
    ------
    ValueError
        Naming the bad setting (the on-set callback turns it into the refusal's reason).
    """
    strategy_settings(values).validate()
    supervisor_config(values)


@dataclass(frozen=True)
class TickOutput:
    """What one computed tick gives the node to publish.

    Attributes
    ----------
    t_ns : int
        The tick's time t_k (ns): the stamp of the state estimate.
    voltage : float
        The command (V): finite, within the limit, 0 unless armed.
    state : numpy.ndarray or None
        The state the tick used (``state/estimate``), None without one.
    ready : bool or None
        The new ``controller/ready`` when it changed at this tick, else None.
    note : str
        With a change of ``ready``: the supervisor's message (for the log).
    report : bool
        The supervisor's outcome differs from the tick before: publish a ``change`` report.
    """

    t_ns: int
    voltage: float
    state: np.ndarray | None
    ready: bool | None = None
    note: str = ''
    report: bool = False


@dataclass(frozen=True)
class LoopReport:
    """A ``/diagnostics`` status of the loop: level, message, values, stamp (ns).

    The values are those of ``docs/nodes.md`` but for ``report``, ``strategy`` and ``fault``,
    whose keys the node takes from the contract.
    """

    level: str
    message: str
    values: dict
    stamp_ns: int


def _no_log(level: str, text: str) -> None:
    """The default log of :class:`ControlLoop`: nothing."""


class ControlLoop:
    """The controller's loop: samples → supervised strategy → one command per tick.

    Parameters
    ----------
    values : mapping
        Every parameter of the controller (``controller_params``) by name.
    lockstep : bool
        Sim time: a tick waits for its samples (``lockstep_wait_timeout_s`` of wall time at
        most), and a solve's deadline is judged on its CPU time.
    imu_frame : str
        The ``frame_id`` of an acceptable IMU sample.
    log : callable, optional
        ``log(level, text)`` with level ``'info'`` or ``'warning'``: what to log, when.
    build : callable, optional
        Builds a generation of strategies (:func:`rwbike_control.switching.build_generation`).

    Raises
    ------
    ValueError
        A setting that is not allowed (the message names it) or a strategy that cannot be
        built.
    """

    def __init__(self, values: Mapping[str, object], lockstep: bool, imu_frame: str,
                 log: Callable[[str, str], None] = _no_log,
                 build: Callable = build_generation):
        self.lockstep = bool(lockstep)
        self.imu_frame = imu_frame
        self._log = log
        config = supervisor_config(values)   # cheap: before the (slow) strategy build
        self._slow_s = SLOW_FACTOR * config.solve_budget_s
        self.assembler = StateAssembler(values['sensing'])
        # How long a lockstep tick waits (wall clock) for its samples; in realtime, how old
        # (node clock) the samples of a tick may be.
        # Lockstep: a tick computed from its samples runs ahead of the node clock (its
        # /clock is still on the way); a clock up to this far behind the latest time seen is
        # that lag, not time going back (the supervisor's rule for stamps).
        self._clock_lag_ns = round(config.stamp_reset_s * 1e9) if self.lockstep else 0
        self.scheduler = TickScheduler(
            self.assembler, self.lockstep, values['lockstep_wait_timeout_s'] if self.lockstep
            else values['stale_timeout_s'], period_ns=round(config.control_period_s * 1e9),
            time_reset_ns=self._clock_lag_ns)
        self.switcher = StrategySwitcher(values['strategy'], strategy_settings(values), build)
        self.supervisor = Supervisor(config,
                                     self._wrap(self.switcher.active, values['fault_injection']),
                                     self.switcher.fallback())
        #: Whether the node publishes the commands (readiness needs it).
        self.publishing = False
        #: What ``controller/ready`` says.
        self.ready = False
        self.last_output: SupervisorOutput | None = None
        #: Refused samples by kind (``rejected_<kind>``), since start.
        self.rejected = dict.fromkeys(REJECTION_KINDS, 0)
        self.stats = TickStats()
        self._last_voltage = 0.0
        self._last_key = None
        self._last_seen_ns = 0          # the latest node-clock time the supervisor was given
        self._last_fault = ''
        self._last_rejection = ''
        self._reported_rejections = 0
        self._bursts = BurstLog(quiet_s=BURST_QUIET_S)

    # --- parameters ----------------------------------------------------------------------
    def _wrap(self, strategy: Strategy, mode: str) -> FaultInjectingStrategy:
        """The strategy as the supervisor runs it: timed on the right clock, faults injected."""
        return FaultInjectingStrategy(strategy, mode=mode, slow_s=self._slow_s,
                                      solve_clock='cpu' if self.lockstep else 'wall')

    def apply(self, changes: Mapping[str, object], values: Mapping[str, object]) -> None:
        """Apply validated parameter changes (``values``: every parameter, changes included)."""
        if 'strategy' in changes:
            self.switcher.request_strategy(changes['strategy'])
        if 'lockstep_wait_timeout_s' in changes and self.lockstep:
            self.scheduler.stale_timeout_s = float(changes['lockstep_wait_timeout_s'])
        if 'fault_injection' in changes:
            self.supervisor.strategy.mode = changes['fault_injection']
            self._log('warning', f'fault injection: {changes["fault_injection"]}')
        if any(name in SETTING_NAMES for name in changes):
            self.switcher.request_settings(strategy_settings(values))

    def close(self) -> None:
        """Stop the switcher's build worker."""
        self.switcher.close()

    # --- time ----------------------------------------------------------------------------
    def _now_ns(self, clock_ns: int) -> int:
        """The loop's time: the node clock, but the latest time seen before the first
        ``/clock`` and, in lockstep, while the clock lags behind a tick that ran ahead of it."""
        if clock_ns <= 0 or 0 < self._last_seen_ns - clock_ns <= self._clock_lag_ns:
            return self._last_seen_ns
        return clock_ns

    def _seen(self, t_ns: int) -> float:
        self._last_seen_ns = t_ns
        return t_ns * 1e-9

    # --- inputs --------------------------------------------------------------------------
    def on_sample(self, source: str, stamp_ns: int, values, clock_ns: int, *,
                  frame_id: str | None = None, valid: bool = True,
                  problem: tuple[str, str] = NO_PROBLEM) -> list[TickOutput]:
        """Judge one sample, keep it if it may be used; the ticks it completes.

        Parameters
        ----------
        source : {'imu', 'wheel', 'true_state'}
        stamp_ns : int
            Its header stamp (ns).
        values : sequence of float
            Its numbers (tilt, tilt rate; wheel angle, speed; or the state).
        clock_ns : int
            The node clock at its arrival (0 before the first ``/clock``: its stamp is
            then the only time there is).
        frame_id : str, optional
            Its header frame (an IMU sample must be in ``imu_frame``).
        valid : bool
            False for a usable sample not to be acted on yet (a filter still calibrating):
            kept, so a pending tick completes, but the tick is ``not_ready``.
        problem : (reason, detail)
            Why the message could not be decoded (a ``REASON_*`` of
            :mod:`rwbike_control.samples`); ``('', '')`` when it could.
        """
        arrival_ns = self._now_ns(clock_ns) if clock_ns > 0 else \
            max(self._last_seen_ns, min(stamp_ns, _MAX_TIME_NS - 1))
        if source == IMU and frame_id != self.imu_frame:
            reason, detail = REASON_FRAME, f'frame {frame_id!r}, expected {self.imu_frame!r}'
        elif problem[0]:
            reason, detail = problem
        else:
            reason, detail = values_problem(source, values)
        verdict = self.supervisor.input_sample(source, stamp_ns * 1e-9, self._seen(arrival_ns),
                                               ok=not reason, reason=reason)
        if verdict.reset:
            # Time went back (a replay started again): the held samples are of another run.
            self.assembler.forget_samples()
            self._log('info', f'{source} sample stamped {exact_s(stamp_ns)} s: time went '
                              'back, held samples forgotten, warm starts reset')
        if not verdict.accepted:
            if verdict.reason in (REASON_STAMP_BACKWARDS, REASON_STAMP_REPEATED):
                detail = f'stamped {stamp_ns} ns, older than or the same as the last accepted one'
            self._refuse(verdict.reason, f'{source} sample {detail or verdict.reason}',
                         arrival_ns)
            return []
        self.assembler.store(source, stamp_ns, tuple(values), valid)
        return [self._run(tick) for tick in self.scheduler.on_sample()]

    def _refuse(self, reason: str, message: str, now_ns: int) -> None:
        self.rejected[KIND_OF_REASON.get(reason, KIND_INVALID)] += 1
        self._last_rejection = message
        if self._bursts.event('sample refusals', now_ns * 1e-9):
            counts = ', '.join(f'{k} {v}' for k, v in self.rejected.items())
            self._log('warning', f'refused a sample: {message} (refused so far: {counts}; '
                                 'more of them are summed up, not logged)')

    def request_arm(self, clock_ns: int) -> tuple[bool, str]:
        """The ``~/arm`` service: (success, message)."""
        return self.supervisor.request_arm(self._seen(self._now_ns(clock_ns)))

    def request_disarm(self, clock_ns: int) -> tuple[bool, str]:
        """The ``~/disarm`` service: (success, message)."""
        return self.supervisor.request_disarm(self._seen(self._now_ns(clock_ns)))

    # --- ticks ---------------------------------------------------------------------------
    def on_tick(self, t_ns: int, wall_s: float) -> list[TickOutput]:
        """The control timer fired at ``t_ns``: the ticks computed now (none while pending)."""
        return [self._run(tick) for tick in self.scheduler.on_tick(t_ns, wall_s)]

    def on_wall_time(self, wall_s: float) -> list[TickOutput]:
        """The lockstep watchdog: the pending tick, if it has waited too long."""
        return [self._run(tick) for tick in self.scheduler.on_wall_time(wall_s)]

    def _run(self, tick: Tick) -> TickOutput:
        out = self._command(tick)
        self._last_voltage = out.voltage
        # Ready: acting (armed: every input fresh and valid) and publishing each command.
        ready = out.state is SupervisorState.ARMED and self.publishing
        changed, note = None, ''
        if ready != self.ready:
            self.ready = changed = ready
            note = out.message
        key = (out.state, out.active, out.fault_text, out.fallback, self.supervisor.strategy.mode)
        report, self._last_key = key != self._last_key, key
        return TickOutput(tick.t_ns, out.voltage, tick.state, changed, note, report)

    def _command(self, tick: Tick) -> SupervisorOutput:
        """The one place where a command is decided: the supervisor around the strategy."""
        strategy = self.switcher.at_tick(tick.state, self._last_voltage)
        if strategy is not self.supervisor.strategy.inner:  # switched, or a rebuild swapped in
            if strategy.config.voltage_limit_v != self.supervisor.config.voltage_limit_v:
                self.supervisor.set_voltage_limit(strategy.config.voltage_limit_v)
            self.supervisor.set_strategy(self._wrap(strategy, self.supervisor.strategy.mode),
                                         self.switcher.fallback())
        self.stats.begin_tick(tick.t_ns)
        previous = self.last_output
        now_ns = tick.t_ns
        if 0 < self._last_seen_ns - now_ns <= self.supervisor.config.stamp_reset_s * 1e9:
            # A tick completed late, after a newer time was seen: judge it at that time (a
            # clock going back by more is a restart of time, which the supervisor handles).
            now_ns = self._last_seen_ns
        out = self.supervisor.tick(self._seen(now_ns), tick.state, tick.not_ready)
        self.last_output = out
        if out.result is not None:
            self.stats.solve(out.result.solve_time_s)
        now_s = tick.t_ns * 1e-9
        if out.detail and self._bursts.event('strategy failures', now_s):
            self._log('warning', f'tick at {now_s:.3f} s: {out.detail}')
        before = previous.fault_text if previous is not None else ''
        if out.fault_text != before:
            if out.fault_text:
                self._last_fault = f'{now_s:.3f} s: {out.message}'
                self.stats.new_faults += 1
                self._log('warning', f'tick at {now_s:.3f} s: {out.message}')
            else:
                self._log('info', f'tick at {now_s:.3f} s: faults cleared, {out.message}')
        return out

    # --- diagnostics ---------------------------------------------------------------------
    def diagnostics(self, report: str, clock_ns: int, stamp_ns: int | None = None
                    ) -> LoopReport:
        """The loop's status: ``report`` is ``'periodic'`` (which also logs the bursts that
        ended, and starts a new window for the rate and the counts since the last report) or
        ``'change'`` (stamped with the tick, ``stamp_ns``)."""
        now_ns = self._now_ns(clock_ns)
        if report == 'periodic':
            for burst in self._bursts.poll(now_ns * 1e-9):
                self._log('warning', burst.message)
        stats, out, switcher = self.stats, self.last_output, self.switcher
        rejected_total = sum(self.rejected.values())
        if out is not None:   # no strategy or fault to report before the first tick
            values = out.diagnostic_values()
        else:
            values = {'supervisor_state': self.supervisor.state.value}
        # The counters as they are now (samples refused since the last tick included).
        values.update(sorted(self.supervisor.counters().items()))
        values.update({
            'tick': stats.ticks,
            'tick_time_s': '' if stats.last_tick_ns is None else exact_s(stats.last_tick_ns),
            'ready': 'true' if self.ready else 'false',
            'fault_injection': self.supervisor.strategy.mode,
            'strategy_requested': switcher.wanted,
            **{f'{n}_solver': getattr(switcher.settings, f'{n}_solver') for n in SOLVERS},
            'sensing': self.assembler.sensing,
            'mode': 'lockstep' if self.lockstep else 'realtime',
            'control_period_s': self.supervisor.config.control_period_s,
            'ticks': stats.ticks,
            'solve_time_last_s': stats.solve_last_s,
            'solve_time_mean_s': stats.solve_mean_s(),
            'solve_time_max_s': stats.solve_max_s,
            'last_fault': self._last_fault,
            'stale_ticks': self.scheduler.stale_ticks,
            'ticks_before_timer': self.scheduler.ticks_before_timer,
            'rejected_total': rejected_total,
            **{f'rejected_{k}': v for k, v in self.rejected.items()},
            'last_rejection': self._last_rejection,
            'rebuild_pending': switcher.rebuild_pending,
            'rebuilds': switcher.rebuilds,
            'build_error': switcher.build_error,
            'voltage_last_v': self._last_voltage,
        })
        ages = self.supervisor.source_ages_s(self._seen(max(now_ns, self._last_seen_ns)))
        for source, age in ages.items():
            values[f'age_{source}_s'] = '' if age is None else age
        new_faults = new_rejections = 0
        if report == 'periodic':
            values['measured_rate_hz'] = stats.rate_hz()
            new_faults, stats.new_faults = stats.new_faults, 0
            new_rejections = rejected_total - self._reported_rejections
            self._reported_rejections = rejected_total
        if switcher.build_error:
            level, message = 'ERROR', 'strategy rebuild failed: ' + switcher.build_error
        elif out is None:
            level, message = 'OK', 'waiting for the first tick'
        else:
            level, message = out.level, out.message
            if level == 'OK' and (new_faults or new_rejections):
                level = 'WARN'
                message += (f'; {new_faults} faults, {new_rejections} refused samples since the '
                            'last report')
        return LoopReport(level, message, values, now_ns if stamp_ns is None else stamp_ns)


class TickStats:
    """Counters behind /diagnostics (what the loop did since start / since the last report)."""

    def __init__(self):
        self.ticks = 0
        self.last_tick_ns: int | None = None
        self.new_faults = 0   # fault onsets since the last periodic report
        self.solve_last_s = 0.0
        self.solve_max_s = 0.0
        self._solve_sum_s = 0.0
        self._solves = 0
        self._period_ticks = 0
        self._period_start_ns: int | None = None

    def begin_tick(self, t_ns: int) -> None:
        """A tick at ``t_ns`` is computed."""
        self.ticks += 1
        self.last_tick_ns = t_ns

    def solve(self, solve_time_s: float) -> None:
        """The selected strategy solved (also as a shadow) in ``solve_time_s``."""
        self.solve_last_s = solve_time_s
        self.solve_max_s = max(self.solve_max_s, solve_time_s)
        self._solve_sum_s += solve_time_s
        self._solves += 1

    def solve_mean_s(self) -> float:
        """The mean solve time since start (s); 0 before the first."""
        return self._solve_sum_s / self._solves if self._solves else 0.0

    def rate_hz(self) -> float:
        """Ticks per second of node-clock time since the last call (0 if unknown)."""
        start_ticks, start_ns = self._period_ticks, self._period_start_ns
        self._period_ticks, self._period_start_ns = self.ticks, self.last_tick_ns
        if start_ns is None or self.last_tick_ns is None or self.last_tick_ns <= start_ns:
            return 0.0
        return (self.ticks - start_ticks) / ((self.last_tick_ns - start_ns) * 1e-9)
