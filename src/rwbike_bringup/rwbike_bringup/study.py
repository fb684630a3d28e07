"""The paper's study over ROS 2: every scenario as real processes, one bag per run, a report.

A *study* runs each (strategy, initial tilt, sensing) of the paper's Section 4 as the real
loop in lockstep (``docs/architecture.md``): the plant, the IMU filter (IMU sensing only)
and the controller are the installed executables with the default params files
(:func:`rwbike_bringup.loop.loop_commands`), and the recorder
(``ros2 run rwbike_msgs_py record``) writes the run's bag. Each run has a ROS domain of
its own, so ``jobs`` runs go in parallel without seeing each other. Every bag is then
analysed as ``rwbike analyze`` does (:func:`rwbike_bringup.commands.analyze.analyze_bag`);
the criteria go beside the paper's Tables 2 and 3 and beside the offline closed loop
(:mod:`rwbike_bringup.reproduction`), and the figures are drawn from the bags
(:mod:`rwbike_bringup.plots`).

Layout of a study ``<out>/<name>/``::

    study.json               what was asked (written first: marks the folder as a study)
    <run>/                   the run's bag (metadata.yaml + <run>_0.mcap), e.g. lqr-ideal-1deg
    logs/<run>/<node>.log    what each process printed
    figures/*.png            Figs. 6/8/9 (one strategy, every tilt) and 10/11 (every strategy)
    results.json             per run: status, outcome, the analysis of its bag (criteria ...)
    report.md                the tables, the runs, the figures, the environment

Why the processes start in stages. DDS discovery between two processes takes anything from
milliseconds to about 3 s here, and each pair discovers each other on its own. The plant
starts the run once *it* is matched with the controller, so a recorder started beside them
may join only after the first samples and commands are gone. The study therefore starts
the recorder, the plant (and the filter) first; once the recorder has subscribed to their
topics it holds the plant (``SIGSTOP``: it cannot start the run, and nothing it would
publish is lost) and starts the controller; once the recorder has subscribed to the
controller's topics it lets the plant go on (``SIGCONT``), which then starts the run as
usual. The plant counts subscribers to decide that the controller is there, and the
recorder counts as one; so IMU runs leave out the topics of that count
(:data:`IMU_START_TOPICS`). After the run the bag is checked: the first tilt sample at the
start time, one command per period from the first on, and no control tick that the
controller had to compute without its samples (its diagnostics count them). A run that
fails a check is run again (``retries``); what is reported is always a clean lockstep run,
the same whenever it is run.

No rclpy node lives in this process; it only starts, watches and stops processes, by pid.
"""

from __future__ import annotations

import concurrent.futures
import importlib.metadata
import json
import math
import os
import platform
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from rwbike_bringup import loop, reproduction
from rwbike_bringup.output import format_table, to_jsonable
from rwbike_control.sensing import SENSING_MODES
from rwbike_control.strategies import STRATEGIES
from rwbike_control.supervisor import FAULT_FALLEN, SupervisorConfig
from rwbike_msgs_py import contract
from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.hold import DEFAULT_MIN_HOLD_S
from rwbike_plant.sensors import DEFAULT_GYRO_BIAS_RAD_S

# --- what a study runs ---------------------------------------------------------------------

#: The paper's scenarios: initial tilts (deg), sensing modes (the paper assumes ideal
#: sensing; the robot has an IMU), duration (s) of its figures.
PAPER_TILTS_DEG = (1.0, 2.0, 3.0)
SENSINGS = ('ideal', 'imu')
DEFAULT_DURATION_S = reproduction.DURATION_S
#: Lockstep timing of the plant (the defaults of config/plant.yaml, passed explicitly so the
#: bag checks below know them): start time, minimum hold (the bike is let go, t_0, at
#: START_TIME_S + MIN_HOLD_S), truth rate; the control period is the loop's
#: (``rwbike_msgs_py.timing``), passed to plant and controller alike.
START_TIME_S = 1.0
MIN_HOLD_S = DEFAULT_MIN_HOLD_S
#: The simulated IMU's gyro bias (the plant's default), for the report.
PLANT_GYRO_BIAS_RAD_S = DEFAULT_GYRO_BIAS_RAD_S
TRUTH_RATE_HZ = 100.0
VOLTAGE_LIMIT_V = reproduction.VOLTAGE_LIMIT_V
#: ROS domain ids Fast DDS can use (its port formula allows 0..232).
MAX_DOMAIN_ID = 232
DEFAULT_DOMAIN_ID = 60

#: Topics recorded: ``full`` is every stream of the contract the run's start allows (see
#: :func:`recorded_topics`), ``analysis`` only what the analysis and the figures read (the
#: reference bags in ``bags/`` use it).
TOPIC_SETS = {
    'full': (contract.TRUE_STATE_TOPIC, contract.ESTIMATE_TOPIC, contract.VOLTAGE_TOPIC,
             contract.WHEEL_TOPIC, contract.IMU_RAW_TOPIC, contract.IMU_TOPIC,
             contract.DIAGNOSTICS_TOPIC, contract.CLOCK_TOPIC),
    'analysis': (contract.TRUE_STATE_TOPIC, contract.ESTIMATE_TOPIC, contract.VOLTAGE_TOPIC,
                 contract.DIAGNOSTICS_TOPIC, contract.CLOCK_TOPIC),
}
#: Topics whose subscribers the plant counts before it starts a run with IMU sensing
#: (``wait_for:=imu``): a recorder on them would stand in for the filter or the controller,
#: and the run could start before those are connected, so IMU runs do not record them.
IMU_START_TOPICS = (contract.IMU_RAW_TOPIC, contract.WHEEL_TOPIC, contract.IMU_TOPIC)
#: Controller parameters of the study: in lockstep a tick waits for its samples; on a
#: loaded machine they can take longer than the default 0.5 s of wall time, and a tick
#: computed without them would make the run depend on the load. Diagnostics more often, so
#: the bag has the controller's counters near the end of even a short run.
STUDY_CONTROLLER_PARAMS = {'lockstep_wait_timeout_s': 5.0, 'diagnostics_period_s': 0.5}
#: Who publishes each recorded topic (the stage after which the recorder must have it).
_PUBLISHER = {
    contract.TRUE_STATE_TOPIC: 'plant', contract.WHEEL_TOPIC: 'plant',
    contract.IMU_RAW_TOPIC: 'plant', contract.CLOCK_TOPIC: 'plant',
    contract.DIAGNOSTICS_TOPIC: 'plant', contract.IMU_TOPIC: 'imu_filter',
    contract.VOLTAGE_TOPIC: 'controller', contract.ESTIMATE_TOPIC: 'controller',
}

#: Wall-clock limits (s): for the recorder to subscribe after a stage, for the plant to end.
DISCOVERY_TIMEOUT_S = 30.0
DEFAULT_RUN_TIMEOUT_S = 120.0
#: How long a process gets to end after SIGINT before SIGKILL (s).
STOP_TIMEOUT_S = 10.0
#: Lines of each process's log shown for a failed run.
LOG_TAIL_LINES = 12
#: The recorder's discovery period (s); short, so each stage is not longer than needed.
RECORDER_DISCOVERY_S = 0.05
_SUBSCRIBED = re.compile(r'subscribed to (\S+) \(')
_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9._-]*$')


def _fmt_tilt(tilt_deg: float) -> str:
    return f'{tilt_deg:g}'


@dataclass(frozen=True)
class RunSpec:
    """One scenario of the study.

    Attributes
    ----------
    strategy : str
        'lqr', 'lmpc' or 'nmpc'.
    tilt_deg : float
        Initial tilt (°).
    sensing : str
        'ideal' (the controller reads ``state/true``) or 'imu' (IMU + filter + encoder).
    duration_s : float
        Simulated time of the run (s).
    """

    strategy: str
    tilt_deg: float
    sensing: str
    duration_s: float = DEFAULT_DURATION_S

    @property
    def name(self) -> str:
        """The run's folder name, e.g. ``lqr-ideal-1deg``."""
        return f'{self.strategy}-{self.sensing}-{_fmt_tilt(self.tilt_deg)}deg'

    @property
    def periods(self) -> int:
        """Control periods in the run (one command each)."""
        return int(round(self.duration_s / CONTROL_PERIOD_S))


def study_runs(strategies: Sequence[str] = STRATEGIES,
               tilts_deg: Sequence[float] = PAPER_TILTS_DEG,
               sensings: Sequence[str] = SENSINGS,
               duration_s: float = DEFAULT_DURATION_S) -> list[RunSpec]:
    """The runs of a study, ideal sensing first, then by tilt and strategy.

    Raises
    ------
    ValueError
        An unknown strategy or sensing, a tilt outside (-90°, 90°), a duration that is not
        a positive multiple of the control period, a repeated entry, or nothing to run.
    """
    def check(values, allowed, what):
        values = list(values)
        for v in values:
            if v not in allowed:
                raise ValueError(f'unknown {what} {v!r}; allowed: {", ".join(allowed)}')
        if len(set(values)) != len(values):
            raise ValueError(f'{what} {values} lists an entry twice')
        if not values:
            raise ValueError(f'no {what} to run')
        return values

    strategies = check(strategies, STRATEGIES, 'strategy')
    sensings = check(sensings, SENSING_MODES, 'sensing')
    tilts = [float(t) for t in tilts_deg]
    for t in tilts:
        if not (math.isfinite(t) and -90.0 < t < 90.0):
            raise ValueError(f'initial tilt {t!r}° is not a finite angle strictly between '
                             f'-90 and 90')
    if len(set(tilts)) != len(tilts) or not tilts:
        raise ValueError(f'tilts {tilts} must be distinct and at least one')
    periods = duration_s / CONTROL_PERIOD_S
    if not (math.isfinite(duration_s) and duration_s > 0
            and abs(periods - round(periods)) < 1e-9):
        raise ValueError(f'duration_s must be a positive multiple of the control period '
                         f'({CONTROL_PERIOD_S:g} s), got {duration_s!r}')
    order = {s: i for i, s in enumerate(SENSINGS)}
    return [RunSpec(strategy, tilt, sensing, float(duration_s))
            for sensing in sorted(sensings, key=lambda s: order.get(s, len(order)))
            for tilt in tilts for strategy in strategies]


@dataclass
class StudySettings:
    """Everything a study needs besides its runs.

    Attributes
    ----------
    name : str
        Folder name of the study (one path component).
    out : Path
        Parent folder (``runs``; ``bags`` for the reference bags).
    jobs : int
        Runs at a time, each in its own ROS domain.
    domain_id : int
        The first ROS domain id; runs use ``domain_id .. domain_id + jobs - 1``.
    topics : str
        Key of :data:`TOPIC_SETS`.
    retries : int
        How often a failed run is tried again.
    run_timeout_s : float
        Wall-clock limit of one attempt (s).
    figures : bool
        Draw the figures.
    offline : bool
        Compute the offline closed loop for comparison.
    keep_logs : bool
        Keep the process logs of runs that succeeded (those of failed runs are always
        kept).
    """

    name: str = 'study'
    out: Path = Path('runs')
    jobs: int = 2
    domain_id: int = DEFAULT_DOMAIN_ID
    topics: str = 'full'
    retries: int = 2
    run_timeout_s: float = DEFAULT_RUN_TIMEOUT_S
    figures: bool = True
    offline: bool = True
    keep_logs: bool = True

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f'study name must be one folder name of letters, digits, ".", '
                             f'"_" or "-" (not starting with "." or "-"), got {self.name!r}')
        self.out = Path(self.out)
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ValueError(f'jobs must be an integer >= 1, got {self.jobs!r}')
        if (isinstance(self.domain_id, bool) or not isinstance(self.domain_id, int)
                or not 0 <= self.domain_id <= MAX_DOMAIN_ID - self.jobs + 1):
            raise ValueError(f'domain_id must be an integer from 0 to '
                             f'{MAX_DOMAIN_ID - self.jobs + 1} (runs use domain_id .. '
                             f'domain_id + jobs - 1 <= {MAX_DOMAIN_ID}), got '
                             f'{self.domain_id!r}')
        if self.topics not in TOPIC_SETS:
            raise ValueError(f'topics must be one of {", ".join(TOPIC_SETS)}, got '
                             f'{self.topics!r}')
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) \
                or self.retries < 0:
            raise ValueError(f'retries must be an integer >= 0, got {self.retries!r}')
        if not (math.isfinite(self.run_timeout_s) and self.run_timeout_s > 0):
            raise ValueError(f'run_timeout_s must be a finite number > 0, got '
                             f'{self.run_timeout_s!r}')

    @property
    def folder(self) -> Path:
        """``<out>/<name>``."""
        return self.out / self.name


# --- processes -----------------------------------------------------------------------------

class RunError(Exception):
    """An attempt of a run did not give a complete bag (the message says why)."""


class RunCancelledError(Exception):
    """The study was interrupted (Ctrl-C, SIGTERM) while this run was going."""


class _Processes:
    """The processes of one attempt: started with their own log, stopped by pid."""

    def __init__(self, log_dir: Path, env: dict, cancel: threading.Event):
        self.log_dir = log_dir
        self.env = env
        self.cancel = cancel
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.frozen: set[str] = set()

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        self.logs[name] = self.log_dir / f'{name}.log'
        with open(self.logs[name], 'wb') as out:
            out.write(('$ ' + ' '.join(argv) + '\n').encode())
            out.flush()
            # Own session: a Ctrl-C in the terminal reaches only this process, which then
            # stops the children in order (the recorder must close its bag).
            self.procs[name] = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL, env=self.env,
                                                start_new_session=True)
        return self.procs[name]

    def log(self, name: str) -> str:
        path = self.logs.get(name)
        return path.read_text(errors='replace') if path and path.exists() else ''

    def check_alive(self, except_: Sequence[str] = ()) -> None:
        if self.cancel.is_set():
            raise RunCancelledError()
        for name, proc in self.procs.items():
            if name not in except_ and proc.poll() is not None:
                raise RunError(f'{name} ended early with exit code {proc.returncode}')

    def freeze(self, name: str) -> None:
        os.kill(self.procs[name].pid, signal.SIGSTOP)
        self.frozen.add(name)

    def resume(self, name: str) -> None:
        if name in self.frozen:
            os.kill(self.procs[name].pid, signal.SIGCONT)
            self.frozen.discard(name)

    def pids(self) -> dict[str, int]:
        return {name: proc.pid for name, proc in self.procs.items()}

    def stop_all(self) -> dict[str, int | None]:
        """SIGINT to each running process (the recorder last), SIGKILL if it hangs."""
        order = [n for n in self.procs if n != 'record'] + (
            ['record'] if 'record' in self.procs else [])
        for name in order:
            proc = self.procs[name]
            if proc.poll() is None:
                try:
                    os.kill(proc.pid, signal.SIGINT)
                    if name in self.frozen:  # a stopped process handles SIGINT once continued
                        os.kill(proc.pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
            self.frozen.discard(name)
            if name != 'record':
                self._wait(proc)
        if 'record' in self.procs:
            self._wait(self.procs['record'])
        return {name: proc.returncode for name, proc in self.procs.items()}

    @staticmethod
    def _wait(proc: subprocess.Popen) -> None:
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            try:
                proc.kill()
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass


def _log_tails(procs: _Processes, lines: int = LOG_TAIL_LINES) -> str:
    parts = []
    for name in procs.procs:
        text = procs.log(name).rstrip().splitlines()
        rc = procs.procs[name].returncode
        parts.append(f'--- {name} (exit code {rc}) ---')
        parts.extend(text[-lines:] if text else ['(no output)'])
    return '\n'.join(parts)


def _wait_subscribed(procs: _Processes, topics: set[str], stage: str,
                     timeout_s: float = DISCOVERY_TIMEOUT_S,
                     allow_ended: Sequence[str] = ()) -> None:
    """Wait until the recorder's log says it subscribed to every topic in ``topics``."""
    end = time.monotonic() + timeout_s
    while True:
        have = set(_SUBSCRIBED.findall(procs.log('record')))
        if topics <= have:
            return
        procs.check_alive(allow_ended)
        if time.monotonic() > end:
            raise RunError(f'the recorder did not subscribe to {sorted(topics - have)} '
                            f'within {timeout_s:g} s of starting the {stage}')
        time.sleep(0.02)


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def _remove_bag_dir(path: Path) -> None:
    """Remove a run's bag folder left by an earlier attempt (only bag files in it)."""
    if not path.exists():
        return
    if not path.is_dir() or any(not (p.is_file() and p.suffix in ('.mcap', '.yaml', '.tmp'))
                                for p in path.iterdir()):
        raise RunError(f'{path} exists and is not a bag of this study; not removing it')
    shutil.rmtree(path)


def recorded_topics(topic_set: str, sensing: str) -> tuple[str, ...]:
    """The topics a run records: the set, without :data:`IMU_START_TOPICS` for IMU runs."""
    topics = TOPIC_SETS[topic_set]
    if sensing == 'imu':
        topics = tuple(t for t in topics if t not in IMU_START_TOPICS)
    return topics


def record_command(bag_dir: Path, topics: Sequence[str]) -> list[str]:
    """The recorder's command line (``ros2 run rwbike_msgs_py record -o DIR TOPIC...``)."""
    return [str(loop.executable('rwbike_msgs_py', 'record')), '-o', str(bag_dir),
            '--discovery-interval', str(RECORDER_DISCOVERY_S), *topics]


def node_commands(spec: RunSpec) -> dict[str, list[str]]:
    """The loop's command lines for a run (lockstep, the default params files)."""
    return loop.loop_commands(
        'lockstep', spec.sensing, spec.strategy, spec.tilt_deg, spec.duration_s,
        plant_params={'start_time_s': START_TIME_S, 'min_hold_s': MIN_HOLD_S,
                      'control_period_s': CONTROL_PERIOD_S,
                      'truth_rate_hz': TRUTH_RATE_HZ, 'supply_voltage_v': VOLTAGE_LIMIT_V},
        controller_params={'control_period_s': CONTROL_PERIOD_S,
                           'voltage_limit_v': VOLTAGE_LIMIT_V, **STUDY_CONTROLLER_PARAMS})


def _run_attempt(spec: RunSpec, bag_dir: Path, log_dir: Path, topics: Sequence[str],
                 domain_id: int, timeout_s: float, cancel: threading.Event,
                 on_pids: Callable[[dict], None]) -> None:
    """Run the processes of one attempt; the bag is in ``bag_dir`` when it returns."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
               RCUTILS_COLORIZED_OUTPUT='0')
    commands = node_commands(spec)
    by_stage = {stage: {_absolute(t) for t in topics if _PUBLISHER[t] == stage
                        and (stage in commands)}
                for stage in ('plant', 'imu_filter', 'controller')}
    procs = _Processes(log_dir, env, cancel)
    start = time.monotonic()
    try:
        procs.start('record', record_command(bag_dir, topics))
        procs.start('plant', commands['plant'])
        if 'imu_filter' in commands:
            procs.start('imu_filter', commands['imu_filter'])
        on_pids(procs.pids())
        _wait_subscribed(procs, by_stage['plant'] | by_stage['imu_filter'],
                         'plant and the filter')
        # Hold the plant: it must not start the run before the recorder has the
        # controller's topics too (see the module docstring).
        procs.freeze('plant')
        procs.start('controller', commands['controller'])
        on_pids(procs.pids())
        _wait_subscribed(procs, by_stage['controller'], 'controller')
        procs.resume('plant')
        plant = procs.procs['plant']
        while plant.poll() is None:
            procs.check_alive(('plant',))
            if time.monotonic() - start > timeout_s:
                raise RunError(f'the plant did not finish the run within {timeout_s:g} s '
                                f'(wall clock)')
            time.sleep(0.02)
        if plant.returncode != 0:
            raise RunError(f'plant ended with exit code {plant.returncode}')
    except (RunError, RunCancelledError) as exc:
        procs.stop_all()
        if isinstance(exc, RunError):
            raise RunError(f'{exc}\n{_log_tails(procs)}') from None
        raise
    except BaseException:
        procs.stop_all()
        raise
    codes = procs.stop_all()
    if codes.get('record') != 0:
        raise RunError(f'the recorder ended with exit code {codes.get("record")}\n'
                        f'{_log_tails(procs)}')
    if not (bag_dir / 'metadata.yaml').exists():
        raise RunError(f'no bag was written to {bag_dir}\n{_log_tails(procs)}')


# --- the analysis of a run -------------------------------------------------------------------

#: A run fell when its tilt went beyond the supervisor's fall limit (rad).
FALL_TILT_RAD = math.radians(SupervisorConfig().fall_tilt_limit_deg)


def outcome(analysis: dict, max_abs_tilt_rad: float) -> str:
    """'fell', 'settled' (within the ±2 % band) or 'upright' (balanced, not in the band)."""
    if max_abs_tilt_rad > FALL_TILT_RAD or any(f['fault'] == FAULT_FALLEN
                                               for f in analysis['faults']):
        return 'fell'
    settling = analysis['criteria']['settling_time_s']
    return 'settled' if settling is not None and math.isfinite(settling) else 'upright'


def check_complete(spec: RunSpec, series) -> None:
    """Raise :class:`RunError` unless the bag holds the whole run.

    The first tilt sample (the held bike) must be stamped at the start time, the plant must
    have let go at the start time + the minimum hold (t_0: the controller was ready by
    then), and from t_0 on there must be a sample every truth period up to the end and a
    command for every control period.
    """
    start_ns = int(round(START_TIME_S * 1e9))
    release_ns = int(round((START_TIME_S + MIN_HOLD_S) * 1e9))
    expected_samples = int(round(spec.duration_s * TRUTH_RATE_HZ)) + 1
    if series.first_ns != start_ns:
        raise RunError(f'incomplete recording: the first tilt sample is stamped '
                        f'{series.first_ns / 1e9:.3f} s, the run started at {START_TIME_S:g} s')
    if series.t0_source != 'release' or series.t0_ns != release_ns:
        raise RunError(f'the plant let go of the bike at {series.t0_ns / 1e9:.3f} s '
                       f'({series.t0_source}), expected {release_ns / 1e9:g} s: the '
                       f'controller was not ready by the end of the minimum hold')
    if series.t_tilt_s.size < expected_samples:
        raise RunError(f'incomplete recording: {series.t_tilt_s.size} tilt samples, '
                        f'expected {expected_samples}')
    if series.voltage_v.size < spec.periods or series.t_voltage_s[0] > 1e-9:
        first = f'{series.t_voltage_s[0]:.3f} s' if series.voltage_v.size else '-'
        raise RunError(f'incomplete recording: {series.voltage_v.size} commands (the first '
                        f'at {first}), expected {spec.periods} from 0 s')


def filter_calibration(series) -> dict | None:
    """The IMU filter's last report at or before t_0: its calibration and gyro bias.

    ``{'state', 'gyro_bias_x_rad_s', 't_s'}`` (``t_s`` ≤ 0, from t_0), or None when the bag
    has no report of the filter before t_0.
    """
    before = [e for e in series.diagnostics if e.t_s <= 1e-9 and 'calibration' in e.values]
    if not before:
        return None
    last = before[-1]
    return {'state': last.values['calibration'], 't_s': last.t_s,
            'gyro_bias_x_rad_s': float(last.values.get('gyro_bias_x_rad_s', 'nan'))}


def check_calibrated(spec: RunSpec, series) -> dict | None:
    """For an IMU run, the filter's calibration at t_0 (:func:`filter_calibration`);
    :class:`RunError` unless it was done by then (None for ideal sensing)."""
    if spec.sensing != 'imu':
        return None
    cal = filter_calibration(series)
    if cal is None or cal['state'] != 'done':
        raise RunError(f'the IMU filter was not calibrated when the plant let go of the bike '
                       f'(its last report before t_0: {cal})')
    return cal


#: Counters of the controller's diagnostics that say a tick was computed without its
#: samples (``rwbike_control.controller_node``); any of them > 0 spoils a lockstep run.
STALE_COUNTERS = ('stale_ticks', 'fault_no_input', 'fault_stale_input')


def check_clean(series) -> None:
    """Raise :class:`RunError` if the controller reported a tick without its samples.

    In lockstep every tick is computed from the samples stamped at its time; a tick that
    ran on the stale timeout instead (a sample lost at the start, or delivered later than
    the timeout on a loaded machine) gives a run that depends on the timing, not a
    reproduction.
    """
    worst: dict[str, int] = {}
    last_fault = ''
    for event in series.diagnostics:
        for key in STALE_COUNTERS:
            try:
                value = int(float(event.values.get(key, '0')))
            except ValueError:
                continue
            if value > worst.get(key, 0):
                worst[key] = value
                last_fault = event.values.get('last_fault', '') or last_fault
    if worst:
        counts = ', '.join(f'{k} {v}' for k, v in worst.items())
        raise RunError(f'not a clean lockstep run: the controller computed ticks without '
                       f'their samples ({counts}; last fault: {last_fault or "-"})')


@dataclass
class RunResult:
    """What became of one run.

    Attributes
    ----------
    spec : RunSpec
    status : str
        'ok' (a complete bag, analysed) or 'failed'.
    outcome : str or None
        'settled', 'upright' or 'fell' (see :func:`outcome`); None when failed.
    analysis : dict or None
        :func:`rwbike_bringup.commands.analyze.analyze_bag`'s report of the bag (its
        ``bag`` relative to the study folder).
    attempts : list of str
        Why each earlier attempt failed ('' for the one that succeeded).
    error : str or None
        Why the last attempt failed, with the tail of the processes' logs.
    wall_s : float
        Wall time of all attempts (s).
    pids : dict
        The pids of the last attempt's processes (all stopped when the run is over).
    domain_id : int
    max_abs_tilt_rad : float or None
        Largest |tilt| from t_0 on (rad).
    filter_calibration : dict or None
        IMU runs: the filter's calibration when the plant let go (:func:`filter_calibration`).
    series : object
        The bag's :class:`rwbike_msgs_py.bag.RunSeries` (not saved; for the figures).
    """

    spec: RunSpec
    status: str = 'failed'
    outcome: str | None = None
    analysis: dict | None = None
    attempts: list = field(default_factory=list)
    error: str | None = None
    wall_s: float = 0.0
    pids: dict = field(default_factory=dict)
    domain_id: int = -1
    max_abs_tilt_rad: float | None = None
    filter_calibration: dict | None = None
    series: object = None

    def as_dict(self) -> dict:
        return {
            'name': self.spec.name, 'strategy': self.spec.strategy,
            'tilt_deg': self.spec.tilt_deg, 'sensing': self.spec.sensing,
            'duration_s': self.spec.duration_s, 'status': self.status,
            'outcome': self.outcome, 'bag': self.spec.name if self.status == 'ok' else None,
            'max_abs_tilt_rad': self.max_abs_tilt_rad, 'analysis': self.analysis,
            'filter_calibration': self.filter_calibration,
            'attempts': self.attempts, 'error': self.error, 'wall_s': self.wall_s,
            'domain_id': self.domain_id, 'pids': self.pids,
        }


def run_one(spec: RunSpec, settings: StudySettings, domain_id: int,
            cancel: threading.Event) -> RunResult:
    """Run one scenario (with retries) and analyse its bag; never raises but for Ctrl-C."""
    from rwbike_bringup.commands.analyze import analyze_bag

    result = RunResult(spec, domain_id=domain_id)
    folder = settings.folder
    bag_dir = folder / spec.name
    log_dir = folder / 'logs' / spec.name
    log_dir.mkdir(parents=True, exist_ok=True)
    begin = time.monotonic()
    topics = recorded_topics(settings.topics, spec.sensing)
    try:
        for _ in range(settings.retries + 1):
            try:
                _remove_bag_dir(bag_dir)
                _run_attempt(spec, bag_dir, log_dir, topics, domain_id,
                             settings.run_timeout_s, cancel, result.pids.update)
                try:
                    analysis, series = analyze_bag(bag_dir)
                except ValueError as exc:  # BagError too
                    raise RunError(f'the bag cannot be analysed: {exc}') from None
                check_complete(spec, series)
                check_clean(series)
                calibration = check_calibrated(spec, series)
            except RunError as exc:
                result.error = str(exc)
                result.attempts.append(str(exc).splitlines()[0])
                continue
            analysis['bag'] = spec.name
            result.status, result.error, result.series = 'ok', None, series
            result.analysis = analysis
            result.max_abs_tilt_rad = float(abs(series.tilt_rad).max())
            result.filter_calibration = calibration
            result.outcome = outcome(analysis, result.max_abs_tilt_rad)
            result.attempts.append('')
            break
    finally:
        result.wall_s = time.monotonic() - begin
    return result


# --- progress --------------------------------------------------------------------------------

class Progress:
    """A progress bar on a stream: redrawn in place on a terminal, else a line per run."""

    WIDTH = 24

    def __init__(self, total: int, stream=None):
        self.total = total
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.start = time.monotonic()
        self.lock = threading.Lock()
        self.last = ''
        if self.tty:
            self._draw()

    def _draw(self) -> None:
        filled = self.WIDTH * self.done // max(self.total, 1)
        bar = '#' * filled + '-' * (self.WIDTH - filled)
        elapsed = time.monotonic() - self.start
        self.stream.write(f'\r[{bar}] {self.done}/{self.total} {elapsed:5.0f} s  '
                          f'{self.last}\x1b[K')
        self.stream.flush()

    def tick(self) -> None:
        """Redraw the bar (the elapsed time) on a terminal; nothing otherwise."""
        if self.tty and self.done < self.total:
            with self.lock:
                self._draw()

    def finished(self, result: RunResult) -> None:
        """Count a finished run and show it."""
        with self.lock:
            self.done += 1
            what = result.outcome if result.status == 'ok' else 'FAILED'
            tries = len(result.attempts)
            text = (f'{result.spec.name}: {what} ({result.wall_s:.1f} s'
                    + (f', {tries} attempts' if tries > 1 else '') + ')')
            if self.tty:
                self.last = text
                self._draw()
                if self.done == self.total:
                    self.stream.write('\n')
            else:
                width = len(str(self.total))
                self.stream.write(f'[{self.done:{width}d}/{self.total}] {text}\n')
            self.stream.flush()


# --- the study -------------------------------------------------------------------------------

@dataclass
class StudyResult:
    """A finished study: its runs, the offline values, the tables, where it is."""

    settings: StudySettings
    runs: list
    offline: dict
    tables: dict
    environment: dict
    wall_s: float
    figures: list = field(default_factory=list)
    created: str = ''

    @property
    def failed(self) -> list:
        return [r for r in self.runs if r.status != 'ok']

    @property
    def required_ok(self) -> bool:
        """Every required entry of Tables 2/3 with ideal sensing within the tolerance."""
        return all(row['ok'] for rows in self.tables.values() for row in rows
                   if row['sensing'] == 'ideal')

    @property
    def report_path(self) -> Path:
        return self.settings.folder / 'report.md'


def _prepare_folder(settings: StudySettings, runs: Sequence[RunSpec]) -> None:
    """Create ``<out>/<name>``; replace an earlier study of that name, refuse anything else."""
    folder = settings.folder
    if folder.exists():
        if not folder.is_dir():
            raise ValueError(f'{folder} exists and is not a folder')
        if any(folder.iterdir()) and not (folder / 'study.json').exists():
            raise ValueError(f'{folder} exists and is not a study (no study.json); choose '
                             f'another --name or --out')
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    (folder / 'study.json').write_text(json.dumps(to_jsonable({
        'name': settings.name, 'runs': [r.name for r in runs],
        'settings': _settings_dict(settings)}), indent=2) + '\n')


def _settings_dict(settings: StudySettings) -> dict:
    return {'jobs': settings.jobs, 'domain_ids': list(range(settings.domain_id,
                                                              settings.domain_id
                                                              + settings.jobs)),
            'topics': {sensing: [_absolute(t) for t in recorded_topics(settings.topics,
                                                                        sensing)]
                       for sensing in SENSINGS},
            'controller_params': dict(STUDY_CONTROLLER_PARAMS),
            'topic_set': settings.topics, 'retries': settings.retries,
            'run_timeout_s': settings.run_timeout_s, 'start_time_s': START_TIME_S,
            'control_period_s': CONTROL_PERIOD_S, 'truth_rate_hz': TRUTH_RATE_HZ,
            'voltage_limit_v': VOLTAGE_LIMIT_V}


def offline_values(runs: Sequence[RunSpec]) -> dict:
    """The offline closed loop (``rwbike paper``) for the runs' strategies at 1° and 3°.

    Returns
    -------
    dict
        ``{(strategy, tilt_deg): criteria dict}``.
    """
    strategies = sorted({r.strategy for r in runs}, key=STRATEGIES.index)
    tilts = sorted({r.tilt_deg for r in runs} & set(reproduction.PAPER_TABLES))
    if not strategies or not tilts:
        return {}
    result = reproduction.reproduce(strategies=strategies, tilts_deg=tilts)
    return {(run.strategy, run.tilt_deg): run.criteria for run in result.runs}


def build_tables(results: Sequence[RunResult], offline: dict) -> dict:
    """The paper's Tables 2 and 3 beside the offline values and the runs' values.

    Returns
    -------
    dict
        ``{tilt_deg: [row, ...]}`` for the paper's tilts that were run; a row has
        ``strategy``, ``sensing``, ``criterion``, ``value`` (None when the run failed),
        ``paper``, ``offline``, ``difference_pct``, ``required`` and ``ok``.
    """
    tables: dict[float, list] = {}
    for tilt in reproduction.PAPER_TABLES:
        rows = []
        for r in results:
            if r.spec.tilt_deg != tilt:
                continue
            criteria = r.analysis['criteria'] if r.status == 'ok' else None
            for name in reproduction.CRITERIA:
                paper = reproduction.PAPER_TABLES[tilt][r.spec.strategy][name]
                value = None if criteria is None else criteria[name]
                if value is None and criteria is not None:
                    value = math.inf  # JSON's null: a run that did not settle
                diff = None if value is None else reproduction.difference_pct(value, paper)
                within = diff is not None and math.isfinite(diff) and \
                    abs(diff) <= reproduction.TOLERANCE_PCT
                required = name in reproduction.REQUIRED[tilt]
                off = offline.get((r.spec.strategy, tilt), {}).get(name)
                rows.append({'strategy': r.spec.strategy, 'sensing': r.spec.sensing,
                             'criterion': name, 'value': value, 'paper': paper,
                             'offline': off, 'difference_pct': diff, 'within': within,
                             'required': required, 'ok': within or not required})
        if rows:
            tables[tilt] = rows
    return tables


def environment() -> dict:
    """Versions of the stack and a description of the machine."""
    def version(dist):
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            return None

    env = {'python': platform.python_version(),
           'rclpy': version('ros-jazzy-rclpy') or version('rclpy')}
    for dist in ('numpy', 'scipy', 'osqp', 'casadi', 'rosbags', 'mcap', 'matplotlib'):
        env[dist] = version(dist)
    try:
        from rclpy.utilities import get_rmw_implementation_identifier
        env['rmw'] = get_rmw_implementation_identifier()
    except Exception:  # noqa: BLE001 - the report says what it could find
        env['rmw'] = os.environ.get('RMW_IMPLEMENTATION')
    env['fast_dds'] = version('ros-fastrtps')
    env['ros_distro'] = os.environ.get('ROS_DISTRO') or 'jazzy'
    env['platform'] = platform.platform()
    env['machine'] = platform.machine()
    env['cpu_count'] = os.cpu_count()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                env['cpu'] = line.split(':', 1)[1].strip()
                break
        for line in Path('/proc/meminfo').read_text().splitlines():
            if line.startswith('MemTotal'):
                env['memory_gib'] = round(int(line.split()[1]) / 2**20, 1)
                break
    except OSError:
        pass
    env['load_average'] = [round(v, 2) for v in os.getloadavg()]
    return env


def _label(text: str, result: RunResult) -> str:
    return f'{text} (fell)' if result.outcome == 'fell' else text


def _plot(runs: Sequence[tuple[str, RunResult]], path: Path, title: str) -> None:
    """One three-panel figure; a run that fell does not set the scale of the others."""
    from rwbike_bringup import plots  # matplotlib only here

    fig = plots.run_figure([(_label(label, r), r.series) for label, r in runs],
                           VOLTAGE_LIMIT_V, title)
    kept = [r for _, r in runs if r.outcome != 'fell']
    if kept and len(kept) < len(runs):
        # The fallen bike's tilt and wheel speed grow without bound; keep the axes on the
        # runs that stayed up (the fall itself is plain from the part that is shown).
        for ax, values in ((fig.axes[0], [r.series.tilt_rad for r in kept]),
                           (fig.axes[1], [r.series.wheel_speed_rad_s for r in kept])):
            peak = max((float(abs(v).max()) for v in values if v.size), default=0.0)
            if peak > 0:
                ax.set_ylim(-1.5 * peak, 1.5 * peak)
    plots.save_png(fig, path)


def _figures(settings: StudySettings, results: Sequence[RunResult]) -> list[dict]:
    """Figs. 6/8/9 (per strategy, every tilt) and 10/11 (every strategy at 1° and 3°)."""
    ok = [r for r in results if r.status == 'ok']
    out = settings.folder / 'figures'
    figures = []
    paper_fig = {'lqr': 6, 'lmpc': 8, 'nmpc': 9}
    for sensing in SENSINGS:
        for strategy in STRATEGIES:
            runs = sorted((r for r in ok if r.spec.strategy == strategy
                           and r.spec.sensing == sensing), key=lambda r: r.spec.tilt_deg)
            if not runs:
                continue
            file = f'fig{paper_fig[strategy]}-{strategy}-{sensing}.png'
            title = (f'{strategy.upper()}, {sensing} sensing, from '
                     + ', '.join(f'{_fmt_tilt(r.spec.tilt_deg)}°' for r in runs)
                     + f' (as Fig. {paper_fig[strategy]})')
            _plot([(f'{_fmt_tilt(r.spec.tilt_deg)}°', r) for r in runs], out / file, title)
            figures.append({'file': f'figures/{file}', 'title': title, 'kind': 'strategy'})
        for tilt, number in ((1.0, 10), (3.0, 11)):
            runs = sorted((r for r in ok if r.spec.tilt_deg == tilt
                           and r.spec.sensing == sensing),
                          key=lambda r: STRATEGIES.index(r.spec.strategy))
            if not runs:
                continue
            file = f'fig{number}-{_fmt_tilt(tilt)}deg-{sensing}.png'
            title = (f'{", ".join(r.spec.strategy.upper() for r in runs)} from '
                     f'{_fmt_tilt(tilt)}°, {sensing} sensing (as Fig. {number})')
            _plot([(r.spec.strategy.upper(), r) for r in runs], out / file, title)
            figures.append({'file': f'figures/{file}', 'title': title, 'kind': 'tilt'})
    return figures


def run_study(runs: Sequence[RunSpec], settings: StudySettings,
              progress: Progress | None = None) -> StudyResult:
    """Run every scenario, analyse the bags, write ``results.json`` and ``report.md``.

    Parameters
    ----------
    runs : sequence of RunSpec
        From :func:`study_runs`.
    settings : StudySettings
    progress : Progress, optional
        Told about each finished run.

    Returns
    -------
    StudyResult

    Raises
    ------
    ValueError
        The output folder exists and is not a study.
    KeyboardInterrupt
        On Ctrl-C (or SIGTERM): every process of the runs under way is stopped first.
    """
    runs = list(runs)
    _prepare_folder(settings, runs)
    created = datetime.now(timezone.utc).isoformat(timespec='seconds')
    env = environment()
    begin = time.monotonic()
    cancel = threading.Event()
    free = list(range(settings.domain_id, settings.domain_id + settings.jobs))
    free_lock = threading.Lock()
    results: dict[str, RunResult] = {}

    def work(spec: RunSpec) -> RunResult:
        with free_lock:
            domain = free.pop(0)
        try:
            if cancel.is_set():
                raise RunCancelledError()
            return run_one(spec, settings, domain, cancel)
        finally:
            with free_lock:
                free.append(domain)

    pool = concurrent.futures.ThreadPoolExecutor(max_workers=settings.jobs,
                                                 thread_name_prefix='rwbike-run')
    offline: dict = {}
    try:
        futures = {pool.submit(work, spec): spec for spec in runs}
        if settings.offline:
            offline = offline_values(runs)  # meanwhile, in this thread
        pending = set(futures)
        while pending:
            done, pending = concurrent.futures.wait(
                pending, timeout=1.0, return_when=concurrent.futures.FIRST_COMPLETED)
            for future in done:
                try:
                    result = future.result()
                except RunCancelledError:
                    continue
                results[result.spec.name] = result
                if progress is not None:
                    progress.finished(result)
            if progress is not None:
                progress.tick()
    except BaseException:
        cancel.set()
        pool.shutdown(wait=True, cancel_futures=True)  # the runs stop their processes
        raise
    pool.shutdown(wait=True)
    ordered = [results[spec.name] for spec in runs]
    tables = build_tables(ordered, offline)
    study = StudyResult(settings, ordered, offline, tables, env, 0.0, created=created)
    if settings.figures:
        study.figures = _figures(settings, ordered)
    if not settings.keep_logs:
        for r in ordered:
            if r.status == 'ok':
                shutil.rmtree(settings.folder / 'logs' / r.spec.name, ignore_errors=True)
        logs = settings.folder / 'logs'
        if logs.is_dir() and not any(logs.iterdir()):
            logs.rmdir()
    study.wall_s = time.monotonic() - begin
    write_results(study)
    write_report(study)
    return study


# --- results.json and report.md ------------------------------------------------------------

def results_dict(study: StudyResult) -> dict:
    """Plain data of ``results.json``."""
    return {
        'name': study.settings.name, 'created': study.created,
        'wall_time_s': study.wall_s, 'settings': _settings_dict(study.settings),
        'environment': study.environment,
        'runs': [r.as_dict() for r in study.runs],
        'offline': [{'strategy': s, 'tilt_deg': t, 'criteria': c}
                    for (s, t), c in study.offline.items()],
        'tables': {_fmt_tilt(t): rows for t, rows in study.tables.items()},
        'tolerance_pct': reproduction.TOLERANCE_PCT,
        'required_ok': study.required_ok,
        'failed': [r.spec.name for r in study.failed],
        'figures': study.figures,
    }


def write_results(study: StudyResult) -> Path:
    """Write ``results.json`` (strict JSON: a run that did not settle has ``null``)."""
    path = study.settings.folder / 'results.json'
    path.write_text(json.dumps(to_jsonable(results_dict(study)), indent=2,
                               allow_nan=False) + '\n')
    return path


def _num(value, criterion: str) -> str:
    if value is None:
        return '-'
    if not math.isfinite(value):
        return 'not settled' if criterion == 'settling_time_s' else str(value)
    return f'{value:.3f}' if criterion == 'settling_time_s' else f'{value:.5f}'


def _pct(diff) -> str:
    if diff is None:
        return '-'
    return f'{diff:+.1f}' if math.isfinite(diff) else 'inf'


def table_rows(study: StudyResult, tilt: float) -> tuple[list[str], list[list[str]]]:
    """Headers and rows of one paper table with every sensing side by side."""
    rows_in = study.tables.get(tilt, [])
    sensings = [s for s in SENSINGS if any(r['sensing'] == s for r in rows_in)]
    headers = ['strategy', 'criterion', 'paper', 'offline']
    for s in sensings:
        headers += [f'ROS {s}', 'diff %']
    rows = []
    keys = []
    for r in rows_in:
        key = (r['strategy'], r['criterion'])
        if key not in keys:
            keys.append(key)
    for strategy, criterion in keys:
        same = {r['sensing']: r for r in rows_in
                if r['strategy'] == strategy and r['criterion'] == criterion}
        first = next(iter(same.values()))
        row = [strategy, reproduction.CRITERION_LABELS[criterion],
               _num(first['paper'], criterion), _num(first['offline'], criterion)]
        for s in sensings:
            r = same.get(s)
            if r is None:
                row += ['-', '-']
                continue
            mark = ''
            if r['sensing'] == 'ideal' and r['required'] and not r['within']:
                mark = ' FAIL'
            elif not r['within']:
                mark = ' *'
            row += [_num(r['value'], criterion), _pct(r['difference_pct']) + mark]
        rows.append(row)
    return headers, rows


def runs_rows(study: StudyResult) -> tuple[list[str], list[list[str]]]:
    """Headers and rows of the table of every run (with IMU runs: the filter at t_0)."""
    imu = any(r.spec.sensing == 'imu' for r in study.runs)
    headers = ['run', 'outcome', 'MAE (rad)', 'max overshoot (rad)', 'settling (s)',
               'max |tilt| (rad)', 'max |V| (V)', 'at limit (s)', 'faults',
               *(['filter at t_0'] if imu else []), 'attempts', 'wall (s)']
    rows = []
    for r in study.runs:
        if r.status != 'ok':
            rows.append([r.spec.name, 'FAILED'] + ['-'] * (len(headers) - 4)
                        + [str(len(r.attempts)), f'{r.wall_s:.1f}'])
            continue
        a = r.analysis
        c, v = a['criteria'], a['voltage'] or {}
        faults = sorted({f['fault'] for f in a['faults']})
        cal = r.filter_calibration
        filter_text = '-' if cal is None else (
            f'{cal["state"]}, bias {cal["gyro_bias_x_rad_s"]:.4f} rad/s')
        rows.append([r.spec.name, r.outcome, _num(c['mae_rad'], 'mae_rad'),
                     _num(c['max_overshoot_rad'], 'x'),
                     _num(c['settling_time_s'] if c['settling_time_s'] is not None
                          else math.inf, 'settling_time_s'),
                     f'{r.max_abs_tilt_rad:.4f}',
                     f'{v["max_abs_v"]:.2f}' if v else '-',
                     f'{v["time_at_limit_s"]:.2f}' if v else '-',
                     ', '.join(faults) or '-', *([filter_text] if imu else []),
                     str(len(r.attempts)), f'{r.wall_s:.1f}'])
    return headers, rows


def _markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    def esc(cell):
        return str(cell).replace('|', '\\|')
    lines = ['| ' + ' | '.join(esc(h) for h in headers) + ' |',
             '|' + '|'.join('---' for _ in headers) + '|']
    lines += ['| ' + ' | '.join(esc(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines)


def _sensing_note(study: StudyResult) -> str:
    notes = []
    imu_3 = [r for r in study.runs if r.spec.sensing == 'imu' and r.spec.tilt_deg >= 3.0]
    if imu_3:
        fell = [r.spec.strategy for r in imu_3 if r.outcome == 'fell']
        kept = [r.spec.strategy for r in imu_3 if r.status == 'ok' and r.outcome != 'fell']
        text = ('With IMU sensing from 3°, at the edge of what ±12 V can recover from '
                '(the physical limit from rest is 3.10°, `rwbike recoverable`), the '
                'estimation error of the filter decides: ')
        parts = []
        if fell:
            parts.append(f'{", ".join(s.upper() for s in fell)} fell')
        if kept:
            parts.append(f'{", ".join(s.upper() for s in kept)} stayed up')
        notes.append(text + ('; '.join(parts) or 'no run finished') + '.')
    return '\n\n'.join(notes)


def report_text(study: StudyResult) -> str:
    """The Markdown of ``report.md``."""
    s = study.settings
    n_ok = len(study.runs) - len(study.failed)
    lines = [f'# rwbike study "{s.name}": the paper\'s scenarios over ROS 2', '',
             f'{study.created}: {len(study.runs)} runs ({n_ok} ok, {len(study.failed)} '
             f'failed) in {study.wall_s:.0f} s wall time, {s.jobs} at a time. Each run is '
             f'the real loop in lockstep (plant `rwbike_plant sim`, filter '
             f'`rwbike_imu complementary_filter` for IMU sensing, controller '
             f'`rwbike_control controller`) recorded by `rwbike_msgs_py record` into one MCAP '
             f'bag; the criteria are computed from the bags as `rwbike analyze` does. '
             f'"offline" is the closed loop without ROS (`rwbike paper`); "ideal" sensing '
             f'is the paper\'s assumption (the controller reads the true state), "imu" the '
             f'robot\'s (IMU with noise and bias, complementary filter, encoder).', '']
    for tilt, number in ((1.0, 2), (3.0, 3)):
        if tilt not in study.tables:
            continue
        headers, rows = table_rows(study, tilt)
        required = ', '.join(reproduction.CRITERION_LABELS[c]
                             for c in reproduction.REQUIRED[tilt])
        lines += [f'## Table {number}: initial tilt {_fmt_tilt(tilt)}°', '',
                  _markdown_table(headers, rows), '',
                  f'diff %: against the paper. Required with ideal sensing (within '
                  f'{reproduction.TOLERANCE_PCT:g} %): {required}; FAIL marks a required '
                  f'entry outside, * any other entry outside.', '']
    verdict = ('every required entry is within the tolerance' if study.required_ok
               else 'some required entries are outside the tolerance (FAIL above)')
    lines += [f'With ideal sensing {verdict}.', '']
    note = _sensing_note(study)
    if note:
        lines += [note, '']
    headers, rows = runs_rows(study)
    lines += ['## Every run', '', _markdown_table(headers, rows), '',
              'outcome: "settled" within the ±2 % band; "upright" balanced but not inside '
              'the band by the end; "fell" beyond '
              f'{math.degrees(FALL_TILT_RAD):g}° (the supervisor\'s fall limit). MAE over '
              f'the first {reproduction.MAE_WINDOW_S:g} s from t_0, the release of the '
              'held bike.'
              + (' "filter at t_0": the IMU filter\'s start-up calibration when the plant '
                 'let go (its last report before t_0 in the bag) and the gyro bias it learnt '
                 f'on the held bike (the simulated IMU\'s is {PLANT_GYRO_BIAS_RAD_S:g} rad/s).'
                 if any(r.spec.sensing == 'imu' for r in study.runs) else '')
              + ' Bags: `<run>/` beside this report; `rwbike analyze <run>` recomputes a '
              'row.', '']
    imu_runs = [r for r in study.runs if r.spec.sensing == 'imu' and r.status == 'ok']
    if imu_runs:
        calibrated = all((r.filter_calibration or {}).get('state') == 'done'
                         for r in imu_runs)
        lines += [('Every IMU run started from a calibrated filter: ' if calibrated else
                   'NOT every IMU run started from a calibrated filter: ')
                  + f'{sum((r.filter_calibration or {}).get("state") == "done" for r in imu_runs)}'
                  f' of {len(imu_runs)} had finished the start-up calibration on the held '
                  'bike when it was let go.', '']
    if study.figures:
        lines += ['## Figures', '']
        for fig in study.figures:
            lines += [f'### {fig["title"]}', '', f'![{fig["title"]}]({fig["file"]})', '']
    if study.failed:
        lines += ['## Failed runs', '']
        for r in study.failed:
            lines += [f'### {r.spec.name}', '', 'Attempts: ' + '; '.join(r.attempts), '',
                      '```', r.error or '', '```', '']
    example = next((r for r in study.runs if r.status == 'ok'), study.runs[0])
    commands = node_commands(example.spec)
    command_lines = [' '.join(record_command(
        Path(example.spec.name), recorded_topics(s.topics, example.spec.sensing)))]
    command_lines += [' '.join(argv) for argv in commands.values()]
    lines += ['## How the runs were made', '',
              f'- Lockstep: the plant owns time, one command per control period of '
              f'{CONTROL_PERIOD_S * 1e3:g} ms, from {START_TIME_S:g} s; it holds the bike '
              f'still at its initial tilt for {MIN_HOLD_S:g} s (its minimum hold: the IMU '
              'filter calibrates meanwhile, the controller answers every period) and lets '
              f'go at t_0 = {START_TIME_S + MIN_HOLD_S:g} s, the controller being ready; '
              f'then {example.spec.duration_s:g} s of simulated time; truth sampled at '
              f'{TRUTH_RATE_HZ:g} Hz; ±{VOLTAGE_LIMIT_V:g} V.',
              '- Recorded topics: ' + '; '.join(
                  f'{sensing} sensing: '
                  + ', '.join(_absolute(t) for t in recorded_topics(s.topics, sensing))
                  for sensing in SENSINGS) + '. IMU runs do not record '
              + ', '.join(_absolute(t) for t in IMU_START_TOPICS) + ': the plant starts '
              'an IMU run once these have the filter and the controller as subscribers, and '
              'a recorder among them would let it start too early.',
              '- Controller parameters besides the params file: '
              + ', '.join(f'`{k}:={v}`' for k, v in STUDY_CONTROLLER_PARAMS.items())
              + ' (a lockstep tick waits for its samples; a run in which the controller '
              'computed a tick without them, as its diagnostics count, is run again).',
              f'- ROS domains {s.domain_id}–{s.domain_id + s.jobs - 1} (one per parallel '
              f'run), `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`.',
              '- Start order: recorder, plant (and filter); the plant is held (SIGSTOP) '
              'until the recorder has subscribed to the controller\'s topics too, then '
              'released; a bag that misses the start is recorded again.',
              ('- Process logs: `logs/<run>/`.' if s.keep_logs else
               '- Process logs: `logs/<run>/` for failed runs only.')
              + f' The commands of {example.spec.name}:', '',
              '```', *command_lines, '```', '']
    env = study.environment
    env_rows = [[k, str(v)] for k, v in env.items()]
    lines += ['## Environment', '', _markdown_table(['', 'value'], env_rows), '']
    return '\n'.join(lines)


def write_report(study: StudyResult) -> Path:
    """Write ``report.md``."""
    path = study.report_path
    path.write_text(report_text(study))
    return path


def summary_text(study: StudyResult) -> str:
    """The tables and the runs as plain text (what ``rwbike demo`` prints)."""
    parts = []
    for tilt, number in ((1.0, 2), (3.0, 3)):
        if tilt in study.tables:
            headers, rows = table_rows(study, tilt)
            parts += [f'Table {number} (initial tilt {_fmt_tilt(tilt)} deg)',
                      format_table(headers, rows), '']
    headers, rows = runs_rows(study)
    parts += [format_table(headers, rows), '']
    return '\n'.join(parts)
