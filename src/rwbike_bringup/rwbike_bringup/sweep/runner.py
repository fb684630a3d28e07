"""Run a sweep: its cases on an executor, into its folder (``rwbike sweep``).

:func:`run_sweep` sends every case not yet in the folder's journal to the executor as a
:class:`rwbike_control.recovery.tasks.CaseTask` (run by
:func:`rwbike_control.recovery.tasks.run_case_task`), records each result as it comes,
shows the progress, and writes ``results.csv`` (and the plots) at the end, also when cases
were lost or the run was interrupted: a later ``--resume`` runs just the missing ones.

docs/recoverability.md (Sweeps).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from rwbike_control.recovery.tasks import run_case_task

from . import plots
from .config import SweepConfig, build_cases
from .executor import Executor, LocalExecutor
from .progress import Progress
from .table import TIMING_FILE, SweepFolder


@dataclass
class SweepResult:
    """What a sweep session did.

    Attributes
    ----------
    folder : Path
    cases : int
        Cases of the sweep.
    ran : int
        Cases computed in this session.
    skipped : int
        Cases already in the journal (``--resume``).
    lost : dict
        ``{case index: reason}`` of the cases that could not be computed.
    wall_s : float
        Wall time of this session's cases (s).
    executor : str
        What ran them.
    figures : list of Path
    """

    folder: Path
    cases: int
    ran: int = 0
    skipped: int = 0
    lost: dict = field(default_factory=dict)
    wall_s: float = 0.0
    executor: str = ''
    figures: list = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Every case has a row."""
        return not self.lost and self.ran + self.skipped == self.cases


def run_sweep(config: SweepConfig, out, executor: Executor, resume: bool = False,
              progress_stream=None, plot: bool = True) -> SweepResult:
    """Run the cases of ``config`` missing from ``out`` on ``executor``.

    Parameters
    ----------
    config : SweepConfig
    out : path
        The sweep's folder (see :mod:`rwbike_bringup.sweep.table`).
    executor : Executor
    resume : bool
        Continue the sweep in ``out``.
    progress_stream : file, optional
        Where the progress bar goes (default stderr).
    plot : bool
        Draw the figures into ``out`` at the end.

    Raises
    ------
    ValueError
        If ``out`` cannot take this sweep (see :class:`SweepFolder`).
    """
    folder = SweepFolder(out, config, resume=resume)
    cases = build_cases(config)
    done = folder.finished()
    todo = [c for c in cases if c.index not in done]
    result = SweepResult(folder.path, len(cases), skipped=len(cases) - len(todo),
                         executor=executor.description)
    progress = Progress(len(todo), stream=progress_stream)
    local = isinstance(executor, LocalExecutor)
    assignment = {pid: None for pid in executor.pids} if local else {}

    def on_done(index: int, value: dict) -> None:
        folder.record(index, value)
        result.ran += 1
        if local:
            assignment.update({p: None for p, c in assignment.items() if c == index})
            folder.write_workers(assignment)
        progress.update(done=1)

    def on_lost(index: int, reason: str) -> None:
        result.lost[index] = reason
        if local:
            for pid, case in list(assignment.items()):
                if case == index:
                    assignment.pop(pid)
            folder.write_workers(assignment)
        progress.update(lost=1)

    def on_assign(index: int, pid: int) -> None:
        assignment[pid] = index
        folder.write_workers(assignment)

    start = time.monotonic()
    try:
        if local:
            folder.write_workers(assignment)
        if todo:
            executor.run(run_case_task, [(c.index, c.task) for c in todo], on_done, on_lost,
                         on_assign if local else None)
    finally:
        result.wall_s = time.monotonic() - start
        folder.write_results(cases)
        folder.write_lost(result.lost)
        folder.write_json(TIMING_FILE, {'executor': executor.description, 'ran': result.ran,
                                        'skipped': result.skipped, 'lost': len(result.lost),
                                        'wall_s': result.wall_s})
    if plot:
        result.figures = plots.draw(config, cases, folder.finished(), folder.path)
    return result
