"""What a study runs: the scenarios (:class:`RunSpec`), the settings, the runs' commands.

A *study* runs each (strategy, initial tilt, sensing) of the paper's Section 4 as the real
loop in lockstep and records one bag per run (``rwbike demo``; ``docs/reproduction.md``,
The study over ROS 2). This module says what is run: the scenarios and their order
(:func:`study_runs`), the study's settings (:class:`StudySettings`), the lockstep timing
passed to every run, the topics recorded (:func:`recorded_topics`) and the command lines
of the nodes and the recorder (:func:`node_commands`, :func:`record_command`). How a run is
started is :mod:`.runner`, how its bag is judged :mod:`.checks`, what is made of the bags
:mod:`.results` and :mod:`.report`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rwbike_bringup import loop, recorder, reproduction
from rwbike_bringup.recorder import absolute
from rwbike_control.sensing import SENSING_MODES
from rwbike_control.strategies import STRATEGIES
from rwbike_msgs_py import contract
from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.hold import DEFAULT_MIN_HOLD_S
from rwbike_plant.sensors import DEFAULT_GYRO_BIAS_RAD_S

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
PUBLISHER = {
    contract.TRUE_STATE_TOPIC: 'plant', contract.WHEEL_TOPIC: 'plant',
    contract.IMU_RAW_TOPIC: 'plant', contract.CLOCK_TOPIC: 'plant',
    contract.DIAGNOSTICS_TOPIC: 'plant', contract.IMU_TOPIC: 'imu_filter',
    contract.VOLTAGE_TOPIC: 'controller', contract.ESTIMATE_TOPIC: 'controller',
}

#: Wall-clock limit of one attempt of a run (s).
DEFAULT_RUN_TIMEOUT_S = 120.0
#: The recorder's discovery period (s); short, so each stage is not longer than needed.
RECORDER_DISCOVERY_S = 0.05
_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9._-]*$')


def fmt_tilt(tilt_deg: float) -> str:
    """A tilt as in run names and titles: ``1``, ``2.5``."""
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
        return f'{self.strategy}-{self.sensing}-{fmt_tilt(self.tilt_deg)}deg'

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


def recorded_topics(topic_set: str, sensing: str) -> tuple[str, ...]:
    """The topics a run records: those of the set that the run's nodes publish, without
    :data:`IMU_START_TOPICS` for IMU runs.

    (An ideal run has no filter, so no ``imu/data``: a recorder asked for it would wait for
    it, and never say it is ready.)
    """
    topics = TOPIC_SETS[topic_set]
    if sensing == 'imu':
        return tuple(t for t in topics if t not in IMU_START_TOPICS)
    return tuple(t for t in topics if PUBLISHER[t] != 'imu_filter')


def record_command(bag_dir: Path, topics: Sequence[str]) -> list[str]:
    """The recorder's command line (``ros2 run <recorder> -o DIR TOPIC...``)."""
    return recorder.record_command(bag_dir, topics,
                                   discovery_interval_s=RECORDER_DISCOVERY_S)


def node_commands(spec: RunSpec) -> dict[str, list[str]]:
    """The loop's command lines for a run (lockstep, the default params files)."""
    return loop.loop_commands(
        'lockstep', spec.sensing, spec.strategy, spec.tilt_deg, spec.duration_s,
        plant_params={'start_time_s': START_TIME_S, 'min_hold_s': MIN_HOLD_S,
                      'control_period_s': CONTROL_PERIOD_S,
                      'truth_rate_hz': TRUTH_RATE_HZ, 'supply_voltage_v': VOLTAGE_LIMIT_V},
        controller_params={'control_period_s': CONTROL_PERIOD_S,
                           'voltage_limit_v': VOLTAGE_LIMIT_V, **STUDY_CONTROLLER_PARAMS})


def settings_dict(settings: StudySettings) -> dict:
    """The settings as plain data (``study.json``, ``results.json``)."""
    return {'jobs': settings.jobs, 'domain_ids': list(range(settings.domain_id,
                                                              settings.domain_id
                                                              + settings.jobs)),
            'topics': {sensing: [absolute(t) for t in recorded_topics(settings.topics,
                                                                       sensing)]
                       for sensing in SENSINGS},
            'controller_params': dict(STUDY_CONTROLLER_PARAMS),
            'topic_set': settings.topics, 'retries': settings.retries,
            'run_timeout_s': settings.run_timeout_s, 'start_time_s': START_TIME_S,
            'control_period_s': CONTROL_PERIOD_S, 'truth_rate_hz': TRUTH_RATE_HZ,
            'voltage_limit_v': VOLTAGE_LIMIT_V}
