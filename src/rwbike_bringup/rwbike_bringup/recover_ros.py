"""How far the ROS loop recovers: lockstep runs of the real nodes, bisected on the tilt.

:func:`lockstep_run` starts the loop through :func:`rwbike_bringup.loop.prepare_loop`
(:mod:`rwbike_bringup.processes`, the one process starter): the plant
(``mode:=lockstep``), the controller and, for imu sensing, the filter, as installed
executables. A probe node in this process (:class:`rwbike_bringup.probe.Probe`) listens to
``/diagnostics`` only, so it cannot stand in for the controller when the plant counts
subscribers before it starts the run (``wait_for``). The plant (and the filter) start first
and the controller once the probe has heard the plant, so that the probe sees the run to
its end. The plant reports its state every :data:`PLANT_DIAG_PERIOD_S` of wall time and at
the end (``phase: finished``); the controller its counters. A run is *recovered* when the
plant's reported ``|tilt|`` stays within the offline criterion's band (0.25°) over the
run's last second and at its end, and the controller counted no fall; a run is stopped as
soon as a report shows the bike beyond the fall limit (25°). A run in which the controller
computed a tick without its samples (``stale_ticks``) is not a clean lockstep run and is run again.

:func:`ros_limit` bisects :func:`lockstep_run` over a bracket (first near the offline figure, so
that few runs are needed: each takes several seconds of wall time); :func:`ros_section` is
the ``ros_loop`` entry of ``rwbike recoverable --ros-loop`` (docs/recoverability.md).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray

from rwbike_bringup.loop import prepare_loop
from rwbike_bringup.probe import Probe, deep
from rwbike_bringup.processes import isolate_dds
from rwbike_control.recovery.bisection import Bracket, bisect_near
from rwbike_control.recovery.closed import RecoveryCriterion
from rwbike_msgs_py import contract, convert
from rwbike_msgs_py.timing import CONTROL_PERIOD_S

#: The plant's /diagnostics period in these runs (wall s; the node's smallest).
PLANT_DIAG_PERIOD_S = 0.05
#: Controller parameters: a tick may wait long for its samples on a loaded machine (as in
#: the study), and reports often.
CONTROLLER_PARAMS = {'lockstep_wait_timeout_s': 5.0, 'diagnostics_period_s': 0.2}
#: Wall-clock limits (s): the whole run, and the controller's last report after the plant.
RUN_TIMEOUT_S = 180.0
LAST_REPORT_WAIT_S = 5.0
#: Attempts per tilt when a run is not clean.
ATTEMPTS = 3
#: The ROS loop's bisection: half-width of its bracket around the offline figure (°), its
#: resolution (°), and the length of each run (s).
ROS_BRACKET_DEG = 0.05
ROS_RESOLUTION_DEG = 0.002
ROS_DURATION_S = 6.0


class RosLoopError(RuntimeError):
    """A lockstep run could not be judged (a process failed, no report); says why."""


@dataclass
class LoopRun:
    """One lockstep run of the ROS loop.

    Attributes
    ----------
    recovered : bool
    clean : bool
        No tick was computed without its samples.
    final_tilt_deg, max_abs_tilt_deg, tail_abs_tilt_deg : float
        From the plant's reports: at the end, over the run, over its last second.
    falls, stale_ticks, ticks : int
        The controller's counters.
    wall_s : float
    """

    recovered: bool = False
    clean: bool = False
    final_tilt_deg: float = math.nan
    max_abs_tilt_deg: float = math.nan
    tail_abs_tilt_deg: float = math.nan
    falls: int = 0
    stale_ticks: int = 0
    ticks: int = 0
    wall_s: float = 0.0
    notes: list = field(default_factory=list)


def _int(values: dict, key: str) -> int:
    try:
        return int(float(values.get(key, 0)))
    except ValueError:
        return 0


def lockstep_run(probe: Probe, strategy: str, sensing: str, tilt_deg: float,
                 duration_s: float, log_dir: Path,
                 criterion: RecoveryCriterion | None = None) -> LoopRun:
    """Run the ROS loop once in lockstep from ``tilt_deg`` at rest and judge it.

    Parameters
    ----------
    probe : Probe
        The observing node (its own rclpy context).
    strategy : {'lqr', 'lmpc', 'nmpc'}
    sensing : {'ideal', 'imu'}
    tilt_deg, duration_s : float
    log_dir : Path
        Where each process's output goes.
    criterion : RecoveryCriterion, optional

    Raises
    ------
    RosLoopError
        If the run does not end or the plant's final report never arrives.
    """
    criterion = RecoveryCriterion() if criterion is None else criterion
    plant_reports: list[dict] = []
    controller: dict = {}

    def on_diag(msg, _info=None):
        for status in msg.status:
            values = convert.diagnostic_values(status)
            if 'simulated plant' in status.name:
                plant_reports.append(values)
            elif 'control loop' in status.name:
                controller.update(values)

    probe.subscribe(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, on_diag,
                    deep(contract.DIAGNOSTICS_QOS))
    log_dir.mkdir(parents=True, exist_ok=True)
    loop = prepare_loop('lockstep', sensing, strategy, float(tilt_deg), float(duration_s),
                        log_dir=log_dir,
                        plant_params={'diagnostics_period_s': PLANT_DIAG_PERIOD_S},
                        controller_params=CONTROLLER_PARAMS)
    start = time.monotonic()
    periods = int(round(duration_s / CONTROL_PERIOD_S))
    fall_rad = math.radians(criterion.fall_tilt_deg)

    def fallen() -> bool:
        # Once fallen the run is decided; the model has no ground, so the bike would swing
        # on beyond ±180°, whose samples the controller refuses (and lockstep then waits).
        return any(abs(float(r['tilt_rad'])) > fall_rad for r in plant_reports
                   if 'tilt_rad' in r)

    try:
        # The plant first: it cannot start the run without the controller, and the probe
        # must hear it before the run, since each pair of processes discovers each other on
        # its own (from milliseconds to seconds here): a plant whose /diagnostics never
        # matched the probe runs and ends unheard (no final report).
        loop.start(*[name for name in loop.commands if name != 'controller'])
        heard = probe.wait(lambda: plant_reports or any(p.poll() is not None
                                                        for p in loop.processes.values()),
                           RUN_TIMEOUT_S)
        if not plant_reports:
            tails = loop.log_tails(800)
            raise RosLoopError(f'lockstep {strategy}/{sensing} from {tilt_deg:g} deg: the '
                               f'plant\'s /diagnostics never reached the probe '
                               f'({"a process ended" if heard else "timed out"}); the last '
                               f'lines of each process:\n{tails}')
        loop.start('controller')
        ended = probe.wait(lambda: fallen() or any(p.poll() is not None
                                                   for p in loop.processes.values()),
                           RUN_TIMEOUT_S)
        if not fallen():
            probe.wait(lambda: any(r.get('phase') == 'finished' for r in plant_reports)
                       and _int(controller, 'ticks') >= periods, LAST_REPORT_WAIT_S)
    finally:
        codes = loop.stop()
        probe.unsubscribe_all()
    run = LoopRun(wall_s=time.monotonic() - start, falls=_int(controller, 'falls'),
                  stale_ticks=_int(controller, 'stale_ticks'), ticks=_int(controller, 'ticks'))
    finished = [r for r in plant_reports if r.get('phase') == 'finished']
    try:
        samples = [(float(r['elapsed_s']), float(r['tilt_rad'])) for r in plant_reports
                   if r.get('phase') in ('running', 'finished') and 'tilt_rad' in r]
    except (KeyError, ValueError) as exc:
        raise RosLoopError(f'the plant\'s reports lack elapsed_s or tilt_rad ({exc})') from None
    if fallen():
        run.final_tilt_deg = math.degrees(samples[-1][1])
        run.max_abs_tilt_deg = math.degrees(max(abs(v) for _, v in samples))
        run.clean = run.stale_ticks == 0
        run.notes.append('stopped once the bike had fallen')
        return run
    if not ended or not finished:
        tails = loop.log_tails(800)
        raise RosLoopError(f'lockstep {strategy}/{sensing} from {tilt_deg:g} deg: '
                           f'{"no final report of the plant" if ended else "did not end"} '
                           f'(exit codes {codes}); the last lines of each process:\n{tails}')
    end = max(t for t, _ in samples)
    tail = [abs(v) for t, v in samples if t >= end - criterion.window_s]
    run.final_tilt_deg = math.degrees(float(finished[-1]['tilt_rad']))
    run.max_abs_tilt_deg = math.degrees(max(abs(v) for _, v in samples))
    run.tail_abs_tilt_deg = math.degrees(max(tail))
    run.clean = run.stale_ticks == 0 and run.ticks >= periods
    run.recovered = (run.falls == 0 and run.max_abs_tilt_deg <= criterion.fall_tilt_deg
                     and run.tail_abs_tilt_deg <= criterion.settle_tilt_deg)
    return run


@dataclass
class RosLimit:
    """The ROS loop's recoverable tilt for one strategy and sensing.

    Attributes
    ----------
    bracket : Bracket
    runs : list of (tilt_deg, LoopRun)
        The signed initial tilts.
    direction : {1, -1}
    """

    strategy: str
    sensing: str
    bracket: Bracket
    runs: list
    direction: int = 1

    def as_dict(self) -> dict:
        """Plain data for JSON."""
        return {'strategy': self.strategy, 'sensing': self.sensing,
                'direction': self.direction,
                'recoverable_deg': self.bracket.lo, 'bracket_deg': [self.bracket.lo,
                                                                     self.bracket.hi],
                'lo_tested': self.bracket.lo_tested, 'hi_tested': self.bracket.hi_tested,
                'runs': [{'tilt_deg': t, 'recovered': r.recovered, 'clean': r.clean,
                          'final_tilt_deg': r.final_tilt_deg,
                          'tail_abs_tilt_deg': r.tail_abs_tilt_deg,
                          'max_abs_tilt_deg': r.max_abs_tilt_deg, 'falls': r.falls,
                          'stale_ticks': r.stale_ticks, 'wall_s': r.wall_s}
                         for t, r in self.runs]}


def ros_limit(strategy: str, sensing: str, centre_deg: float, ceiling_deg: float,
              resolution_deg: float, duration_s: float, log_dir: Path,
              progress=None, direction: int = 1) -> RosLimit:
    """Bisect the ROS loop's recovery in ``centre_deg ± ROS_BRACKET_DEG`` (both ends tested
    first), moved up to ``ceiling_deg`` or down to 0 when the edge is outside it
    (:func:`rwbike_control.recovery.bisection.bisect_near`): the offline figure is only the
    first guess (the ROS loop holds the bike before it lets go; the offline IMU loop does not).

    The bisected value is the tilt's magnitude; ``direction`` (1 or -1) its sign.

    ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` of this process are the runs'
    (set them for isolation). ``progress(text)`` is told about each run.

    Raises
    ------
    RosLoopError
        When a tilt gives no clean run in :data:`ATTEMPTS` attempts, or a run fails.
    """
    isolate_dds()
    probe = Probe('recoverable_probe')
    runs: list = []

    def recovers(tilt_deg: float) -> bool:
        for attempt in range(ATTEMPTS):
            tilt = direction * tilt_deg
            folder = Path(log_dir) / f'{strategy}-{sensing}-{tilt:.5f}-{attempt}'
            run = lockstep_run(probe, strategy, sensing, tilt, duration_s, folder)
            if progress is not None:
                progress(f'ROS lockstep {strategy}/{sensing} from {tilt:.4f} deg: '
                         f'{"recovered" if run.recovered else "not recovered"}'
                         f'{"" if run.clean else " (not clean, again)"} '
                         f'[{run.wall_s:.0f} s]')
            if run.clean:
                runs.append((tilt, run))
                return run.recovered
        raise RosLoopError(f'no clean lockstep run of {strategy}/{sensing} from '
                           f'{tilt_deg:g} deg in {ATTEMPTS} attempts (stale ticks: '
                           f'{run.stale_ticks})')

    try:
        bracket = bisect_near(recovers, centre_deg, ROS_BRACKET_DEG, 0.0, ceiling_deg,
                              resolution_deg)
    finally:
        probe.close()
    return RosLimit(strategy, sensing, bracket, runs, direction)


def ros_section(report: dict, strategy: str, sensings, log_dir: Path,
                progress=None) -> dict:
    """Bisect the ROS loop around the offline figures; the ``ros_loop`` entry of the report.

    Ideal sensing is bisected with the bike tilted one way (the model is odd), IMU sensing
    both ways (the gyro's bias is not); the smaller is the figure.

    Parameters
    ----------
    report : dict
        :func:`rwbike_bringup.recoverability.report` (its offline figures centre the
        brackets).
    strategy : str
    sensings : sequence of str
    log_dir : Path
        Where the runs' process logs go.
    progress : callable, optional
        ``progress(text)`` is told about each run.
    """
    entry = report['strategies'].get(strategy, {})
    out = {'strategy': strategy, 'duration_s': ROS_DURATION_S}
    limit = report.get('physical_limit_deg')
    for sensing in sensings:
        if sensing == 'ideal':
            centres = {'positive': entry.get('recoverable_deg')}
        else:
            centres = dict(entry.get('imu_by_direction_deg', {}))
        found = {}
        for way, centre in centres.items():
            centre = centre or limit or 3.0
            ceiling = max(limit or centre, centre) + ROS_BRACKET_DEG
            found[way] = ros_limit(
                strategy, sensing, centre, ceiling, ROS_RESOLUTION_DEG, ROS_DURATION_S,
                log_dir, progress=progress,
                direction=1 if way == 'positive' else -1).as_dict()
        worst = min(found.values(), key=lambda d: d['recoverable_deg'])
        data = {'recoverable_deg': worst['recoverable_deg'],
                'bracket_deg': worst['bracket_deg'],
                'fraction_of_limit': (worst['recoverable_deg'] / limit) if limit else None,
                'by_direction': found}
        out[sensing] = data
    return out
