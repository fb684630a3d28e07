"""Running a study: each run's processes in stages, its attempts, the runs in parallel.

:func:`run_study` runs every :class:`~.spec.RunSpec` (``jobs`` at a time, each in a ROS
domain of its own, so parallel runs never see each other), analyses each bag
(:func:`rwbike_bringup.analysis.analyze_bag`), checks it (:mod:`.checks`) and runs a failed
run again (``retries``); then it writes ``results.json`` (:mod:`.results`) and
``report.md`` with the figures (:mod:`.report`). Layout of a study ``<out>/<name>/``::

    study.json               what was asked (written first: marks the folder as a study)
    <run>/                   the run's bag (metadata.yaml + <run>_0.mcap), e.g. lqr-ideal-1deg
    logs/<run>/<node>.log    what each process printed
    figures/*.png            Figs. 6/8/9 (one strategy, every tilt) and 10/11 (every strategy)
    results.json             per run: status, outcome, the analysis of its bag (criteria ...)
    report.md                the tables, the runs, the figures, the environment

The processes of an attempt (:func:`run_attempt`) are started by the one process starter
(:class:`rwbike_bringup.processes.ProcessGroup`) in stages: the recorder, the plant (and the
filter); once the recorder has subscribed to their topics the plant is held (``SIGSTOP``)
and the controller started; once the recorder has the controller's topics too, the plant
goes on. A probe in the run's domain (:class:`rwbike_bringup.recorder.RecorderWatch`) sees
the recorder's subscriptions on the graph and its ready topic. Why it is staged:
docs/architecture.md (Starting the processes).
"""

from __future__ import annotations

import concurrent.futures
import json
import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from pathlib import Path

from rwbike_bringup.analysis import analyze_bag
from rwbike_bringup.output import to_jsonable
from rwbike_bringup.probe import Probe
from rwbike_bringup.processes import ProcessGroup
from rwbike_bringup.recorder import RecorderWatch, absolute
from rwbike_bringup.study.checks import (
    RunError,
    check_calibrated,
    check_clean,
    check_complete,
    estimator_error,
    outcome,
)
from rwbike_bringup.study.report import draw_figures, write_report
from rwbike_bringup.study.results import (
    RunResult,
    StudyResult,
    build_tables,
    environment,
    offline_values,
    write_results,
)
from rwbike_bringup.study.spec import (
    PUBLISHER,
    RunSpec,
    StudySettings,
    node_commands,
    record_command,
    recorded_topics,
    settings_dict,
)

#: Wall-clock limit (s) for the recorder to subscribe to a stage's topics.
DISCOVERY_TIMEOUT_S = 30.0
#: How long a process gets to end after SIGINT before SIGKILL (s).
STOP_TIMEOUT_S = 10.0
#: Lines of each process's log shown for a failed run.
LOG_TAIL_LINES = 12
#: The name of the recorder's process (and log) in a run.
RECORD = 'record'


class RunCancelledError(Exception):
    """The study was interrupted (Ctrl-C, SIGTERM) while this run was going."""


def _remove_bag_dir(path: Path) -> None:
    """Remove a run's bag folder left by an earlier attempt (only bag files in it)."""
    if not path.exists():
        return
    if not path.is_dir() or any(not (p.is_file() and p.suffix in ('.mcap', '.yaml', '.tmp'))
                                for p in path.iterdir()):
        raise RunError(f'{path} exists and is not a bag of this study; not removing it')
    shutil.rmtree(path)


def _checker(procs: ProcessGroup, cancel: threading.Event,
             ignore: Sequence[str] = ()) -> Callable[[], None]:
    """A check that raises when the study is cancelled or a process ended early."""
    def check() -> None:
        if cancel.is_set():
            raise RunCancelledError()
        for name, code in procs.ended(ignore).items():
            raise RunError(f'{name} ended early with exit code {code}')
    return check


def _wait_recorder(watch: RecorderWatch, topics: set[str], stage: str, check,
                   final: bool = False) -> None:
    """Until the recorder has ``topics`` (RunError naming what it lacks after a while)."""
    missing = watch.wait(topics, DISCOVERY_TIMEOUT_S, final=final, check=check)
    if missing:
        raise RunError(f'the recorder did not subscribe to {sorted(missing)} within '
                       f'{DISCOVERY_TIMEOUT_S:g} s of starting the {stage}')


def _staged_start(procs: ProcessGroup, commands: dict, topics: Sequence[str],
                  bag_dir: Path, domain_id: int, check, on_pids) -> None:
    """Recorder, plant and filter; hold the plant; the controller; let the plant go."""
    by_stage = {stage: {absolute(t) for t in topics if PUBLISHER[t] == stage}
                for stage in ('plant', 'imu_filter', 'controller')}
    with Probe(f'study_probe_{domain_id}', domain_id=domain_id) as probe:
        watch = RecorderWatch(probe)
        procs.start_command(RECORD, record_command(bag_dir, topics))
        procs.start_command('plant', commands['plant'])
        if 'imu_filter' in commands:
            procs.start_command('imu_filter', commands['imu_filter'])
        on_pids(procs.pids())
        _wait_recorder(watch, by_stage['plant'] | by_stage['imu_filter'],
                       'plant and the filter', check)
        # Hold the plant: it must not start the run before the recorder has the
        # controller's topics too (see the module docstring).
        procs.pause('plant')
        procs.start_command('controller', commands['controller'])
        on_pids(procs.pids())
        _wait_recorder(watch, set(map(absolute, topics)), 'controller', check, final=True)
        procs.resume('plant')


def run_attempt(spec: RunSpec, bag_dir: Path, log_dir: Path, topics: Sequence[str],
                domain_id: int, timeout_s: float, cancel: threading.Event,
                on_pids: Callable[[dict], None]) -> None:
    """Run the processes of one attempt; the bag is in ``bag_dir`` when it returns.

    Raises
    ------
    RunError
        Why the attempt gave no bag, with the end of each process's log.
    RunCancelledError
        When ``cancel`` is set meanwhile (every process is stopped first).
    """
    env = {'ROS_DOMAIN_ID': str(domain_id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    commands = node_commands(spec)
    procs = ProcessGroup(log_dir, env, echo_commands=True)
    start = time.monotonic()
    try:
        _staged_start(procs, commands, topics, bag_dir, domain_id,
                      _checker(procs, cancel), on_pids)
        check = _checker(procs, cancel, ignore=('plant',))
        plant = procs['plant']
        while plant.poll() is None:
            check()
            if time.monotonic() - start > timeout_s:
                raise RunError(f'the plant did not finish the run within {timeout_s:g} s '
                               f'(wall clock)')
            time.sleep(0.02)
        if plant.returncode != 0:
            raise RunError(f'plant ended with exit code {plant.returncode}')
    except RunError as exc:
        procs.stop_all(last=[RECORD], timeout_s=STOP_TIMEOUT_S)
        raise RunError(f'{exc}\n{procs.log_tails(lines=LOG_TAIL_LINES)}') from None
    except BaseException:
        procs.stop_all(last=[RECORD], timeout_s=STOP_TIMEOUT_S)
        raise
    codes = procs.stop_all(last=[RECORD], timeout_s=STOP_TIMEOUT_S)
    if codes.get(RECORD) != 0:
        raise RunError(f'the recorder ended with exit code {codes.get(RECORD)}\n'
                       f'{procs.log_tails(lines=LOG_TAIL_LINES)}')
    if not (bag_dir / 'metadata.yaml').exists():
        raise RunError(f'no bag was written to {bag_dir}\n'
                       f'{procs.log_tails(lines=LOG_TAIL_LINES)}')


def run_one(spec: RunSpec, settings: StudySettings, domain_id: int,
            cancel: threading.Event) -> RunResult:
    """Run one scenario (with retries) and analyse its bag; never raises but for Ctrl-C."""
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
                run_attempt(spec, bag_dir, log_dir, topics, domain_id,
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
            if spec.sensing == 'imu':
                result.estimator_error = estimator_error(bag_dir, series.t0_ns)
            result.outcome = outcome(analysis, result.max_abs_tilt_rad)
            result.attempts.append('')
            break
    finally:
        result.wall_s = time.monotonic() - begin
    return result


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


def prepare_folder(settings: StudySettings, runs: Sequence[RunSpec]) -> None:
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
        'settings': settings_dict(settings)}), indent=2) + '\n')


def _run_all(runs: Sequence[RunSpec], settings: StudySettings,
             progress: Progress | None) -> tuple[dict, dict]:
    """Every run on ``jobs`` threads (the offline values meanwhile); (results, offline)."""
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
    return results, offline


def run_study(runs: Sequence[RunSpec], settings: StudySettings,
              progress: Progress | None = None) -> StudyResult:
    """Run every scenario, analyse the bags, write ``results.json`` and ``report.md``.

    Parameters
    ----------
    runs : sequence of RunSpec
        From :func:`.spec.study_runs`.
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
    prepare_folder(settings, runs)
    created = datetime.now(timezone.utc).isoformat(timespec='seconds')
    env = environment()
    begin = time.monotonic()
    results, offline = _run_all(runs, settings, progress)
    ordered = [results[spec.name] for spec in runs]
    study = StudyResult(settings, ordered, offline, build_tables(ordered, offline), env, 0.0,
                        created=created)
    if settings.figures:
        study.figures = draw_figures(settings, ordered)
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
