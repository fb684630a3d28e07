"""What a study's bags give: each run's result, the paper's tables, results.json.

:class:`RunResult` is one run (its status, outcome, the analysis of its bag), and
:class:`StudyResult` the whole study. :func:`build_tables` puts the runs' criteria beside
the paper's Tables 2 and 3 and the offline closed loop (:func:`offline_values`,
:mod:`rwbike_bringup.reproduction`); :func:`table_rows` and :func:`runs_rows` are those
tables as rows of text, :func:`summary_text` what ``rwbike demo`` prints;
:func:`write_results` writes ``results.json`` with the machine's description
(:func:`environment`). The report is :mod:`.report`.

docs/reproduction.md (The study over ROS 2) reads the tables.
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import platform
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.utilities import get_rmw_implementation_identifier

from rwbike_bringup import reproduction
from rwbike_bringup.output import format_table, to_jsonable
from rwbike_bringup.study.spec import SENSINGS, RunSpec, StudySettings, fmt_tilt, settings_dict
from rwbike_control.strategies import STRATEGIES


@dataclass
class RunResult:
    """What became of one run.

    Attributes
    ----------
    spec : RunSpec
    status : str
        'ok' (a complete bag, analysed) or 'failed'.
    outcome : str or None
        'settled', 'upright' or 'fell' (:func:`.checks.outcome`); None when failed.
    analysis : dict or None
        :func:`rwbike_bringup.analysis.analyze_bag`'s report of the bag (its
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
        IMU runs: the filter's calibration when the plant let go
        (:func:`.checks.filter_calibration`).
    estimator_error : list of dict or None
        IMU runs: the tilt estimator's error per window from t_0
        (:func:`.checks.estimator_error`).
    series : object
        The bag's :class:`rwbike_bag.series.RunSeries` (not saved; for the figures).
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
    estimator_error: list | None = None
    series: object = None

    def as_dict(self) -> dict:
        return {
            'name': self.spec.name, 'strategy': self.spec.strategy,
            'tilt_deg': self.spec.tilt_deg, 'sensing': self.spec.sensing,
            'duration_s': self.spec.duration_s, 'status': self.status,
            'outcome': self.outcome, 'bag': self.spec.name if self.status == 'ok' else None,
            'max_abs_tilt_rad': self.max_abs_tilt_rad, 'analysis': self.analysis,
            'filter_calibration': self.filter_calibration,
            'estimator_error': self.estimator_error,
            'attempts': self.attempts, 'error': self.error, 'wall_s': self.wall_s,
            'domain_id': self.domain_id, 'pids': self.pids,
        }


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


def results_dict(study: StudyResult) -> dict:
    """Plain data of ``results.json``."""
    return {
        'name': study.settings.name, 'created': study.created,
        'wall_time_s': study.wall_s, 'settings': settings_dict(study.settings),
        'environment': study.environment,
        'runs': [r.as_dict() for r in study.runs],
        'offline': [{'strategy': s, 'tilt_deg': t, 'criteria': c}
                    for (s, t), c in study.offline.items()],
        'tables': {fmt_tilt(t): rows for t, rows in study.tables.items()},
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
        std = None if cal is None else cal.get('gyro_bias_std_rad_s')   # None in JSON
        filter_text = '-' if cal is None else (
            f'{cal["state"]}, bias {cal["gyro_bias_x_rad_s"]:.4f}'
            + (f' ± {std:.4f}' if std is not None and math.isfinite(std) else '') + ' rad/s')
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


def summary_text(study: StudyResult) -> str:
    """The tables and the runs as plain text (what ``rwbike demo`` prints)."""
    parts = []
    for tilt, number in ((1.0, 2), (3.0, 3)):
        if tilt in study.tables:
            headers, rows = table_rows(study, tilt)
            parts += [f'Table {number} (initial tilt {fmt_tilt(tilt)} deg)',
                      format_table(headers, rows), '']
    headers, rows = runs_rows(study)
    parts += [format_table(headers, rows), '']
    return '\n'.join(parts)
