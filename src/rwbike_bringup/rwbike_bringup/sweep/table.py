"""The folder of a sweep: its description, the journal of finished cases, ``results.csv``.

Layout of ``--out DIR``::

    sweep.json      what was asked: the checked configuration and its fingerprint
    journal.jsonl   one line per finished case, in the order they finished
    results.csv     one row per finished case, in case order (rewritten from the journal)
    lost.json       the cases that could not be computed and why (only while some are)
    workers.json    the local workers' pids and the case each one runs (while running)
    timing.json     wall time and who ran it (not part of the results)

The values of a row depend only on its case, so ``results.csv`` is the same whatever ran
it and in what order; ``--resume`` reads the journal and runs only the missing cases.

docs/recoverability.md (Sweeps).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from .config import Case, SweepConfig

#: Columns that the worker's result fills, in table order.
RESULT_COLUMNS = ('outcome', 'recovered', 'max_abs_tilt_deg', 'final_tilt_deg',
                  'final_wheel_speed_rad_s', 'max_abs_voltage_v', 'solver_failures')
SWEEP_FILE = 'sweep.json'
JOURNAL_FILE = 'journal.jsonl'
RESULTS_FILE = 'results.csv'
LOST_FILE = 'lost.json'
WORKERS_FILE = 'workers.json'
TIMING_FILE = 'timing.json'


def axis_column(key: str) -> str:
    """The column of an axis: ``tilt_deg``, ``error_bike_mass_kg``, ..."""
    group, name = key.split('.', 1)
    return name if group == 'initial_state' else f'error_{name}'


def columns(config: SweepConfig) -> list[str]:
    """The header of ``results.csv``."""
    return (['case', 'sample', 'strategy', 'sensing', 'delay_ticks']
            + [axis_column(a.key) for a in config.axes] + ['noise_seed', *RESULT_COLUMNS])


def _cell(value) -> str:
    if isinstance(value, bool):
        return '1' if value else '0'
    if isinstance(value, float):
        return repr(value)
    return str(value)


def row(case: Case, result: dict) -> list[str]:
    """The table row of a finished case."""
    task = case.task
    cells = [case.index, case.sample, task.strategy, task.sensing, task.delay_ticks]
    cells += [value for _, value in case.values]
    cells.append(task.noise_seed)
    cells += [result['outcome'], result['outcome'] == 'recovered']
    cells += [result[c] for c in RESULT_COLUMNS[2:]]
    return [_cell(c) for c in cells]


class SweepFolder:
    """The output folder of one sweep (see the module docstring).

    Parameters
    ----------
    path : path
    config : SweepConfig
    resume : bool
        Continue the sweep already in ``path`` (it must be the same sweep) instead of
        starting one in an empty or new folder.

    Raises
    ------
    ValueError
        When ``path`` holds files but no sweep, another sweep, or a sweep and ``resume``
        was not asked for; or ``resume`` is asked for a folder without a sweep.
    """

    def __init__(self, path, config: SweepConfig, resume: bool = False):
        self.path = Path(path)
        self.config = config
        described = self.path / SWEEP_FILE
        if resume:
            if not described.is_file():
                raise ValueError(f'--resume: {self.path} holds no sweep ({SWEEP_FILE} is '
                                 f'missing); run without --resume to start one')
            saved = json.loads(described.read_text())
            if saved.get('fingerprint') != config.fingerprint():
                raise ValueError(f'--resume: {self.path} holds another sweep '
                                 f'({saved.get("name")!r}, fingerprint '
                                 f'{saved.get("fingerprint")}); this one is '
                                 f'{config.fingerprint()}')
        else:
            if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
                what = ('a sweep; add --resume to finish it' if described.is_file()
                        else 'other files')
                raise ValueError(f'--out {self.path} already holds {what}, or choose a new '
                                 f'folder')
            self.path.mkdir(parents=True, exist_ok=True)
            described.write_text(json.dumps({
                'name': config.name, 'fingerprint': config.fingerprint(),
                'columns': columns(config), 'config': config.as_dict()}, indent=2) + '\n')

    def finished(self) -> dict[int, dict]:
        """The results in the journal, by case index (a torn last line is ignored)."""
        path = self.path / JOURNAL_FILE
        results = {}
        if not path.exists():
            return results
        for line in path.read_text().splitlines():
            try:
                entry = json.loads(line)
                results[int(entry['case'])] = entry['result']
            except (ValueError, KeyError, TypeError):
                continue
        return results

    def record(self, index: int, result: dict) -> None:
        """Add a finished case to the journal (written at once: a killed sweep keeps it)."""
        with open(self.path / JOURNAL_FILE, 'a') as handle:
            handle.write(json.dumps({'case': index, 'result': result}) + '\n')

    def write_results(self, cases: list[Case]) -> Path:
        """Write ``results.csv`` from the journal: one row per finished case, case order."""
        results = self.finished()
        path = self.path / RESULTS_FILE
        tmp = path.with_suffix('.csv.tmp')
        with open(tmp, 'w', newline='') as handle:
            writer = csv.writer(handle, lineterminator='\n')
            writer.writerow(columns(self.config))
            for case in cases:
                if case.index in results:
                    writer.writerow(row(case, results[case.index]))
        tmp.replace(path)
        return path

    def write_lost(self, lost: dict[int, str]) -> Path | None:
        """Write (or, when nothing is lost, remove) ``lost.json``."""
        path = self.path / LOST_FILE
        if not lost:
            path.unlink(missing_ok=True)
            return None
        path.write_text(json.dumps([{'case': i, 'reason': r} for i, r in sorted(lost.items())],
                                   indent=2) + '\n')
        return path

    def write_workers(self, assignment: dict[int, int | None]) -> None:
        """Write ``workers.json``: ``{pid: case or null}`` of the local workers."""
        tmp = self.path / (WORKERS_FILE + '.tmp')
        tmp.write_text(json.dumps({str(pid): case for pid, case in assignment.items()}))
        tmp.replace(self.path / WORKERS_FILE)

    def write_json(self, name: str, data: dict) -> Path:
        """Write a JSON file of the folder."""
        path = self.path / name
        path.write_text(json.dumps(data, indent=2) + '\n')
        return path


def read_results(path) -> list[dict]:
    """The rows of a ``results.csv`` as dictionaries of strings."""
    with open(path, newline='') as handle:
        return list(csv.DictReader(handle))
