"""A study's report: ``report.md`` and the figures drawn from its bags.

:func:`write_report` writes the paper's Tables 2 and 3 beside this project's values
(:mod:`.results`), every run, the figures, how the runs were made (the commands of one
run, the start order) and the environment; :func:`draw_figures` draws Figs. 6/8/9 (one
strategy from every tilt) and 10/11 (every strategy from 1° and 3°) with
:mod:`rwbike_bringup.plots`. ``docs/reproduction.md`` (The study over ROS 2) reads them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from rwbike_bringup import plots, reproduction
from rwbike_bringup.nodes import NODES
from rwbike_bringup.recorder import RECORDER, absolute, ready_topic
from rwbike_bringup.study.checks import FALL_TILT_RAD
from rwbike_bringup.study.results import RunResult, StudyResult, runs_rows, table_rows
from rwbike_bringup.study.spec import (
    IMU_START_TOPICS,
    MIN_HOLD_S,
    PLANT_GYRO_BIAS_RAD_S,
    SENSINGS,
    START_TIME_S,
    STUDY_CONTROLLER_PARAMS,
    TRUTH_RATE_HZ,
    VOLTAGE_LIMIT_V,
    StudySettings,
    fmt_tilt,
    node_commands,
    record_command,
    recorded_topics,
)
from rwbike_control.strategies import STRATEGIES
from rwbike_msgs_py.timing import CONTROL_PERIOD_S


def _run_name(key: str) -> str:
    """``<package> <executable>`` of a node of the table (as ``ros2 run`` takes them)."""
    return f'{NODES[key].package} {NODES[key].executable}'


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
    recorder_ready = ready_topic()
    n_ok = len(study.runs) - len(study.failed)
    lines = [f'# rwbike study "{s.name}": the paper\'s scenarios over ROS 2', '',
             f'{study.created}: {len(study.runs)} runs ({n_ok} ok, {len(study.failed)} '
             f'failed) in {study.wall_s:.0f} s wall time, {s.jobs} at a time. Each run is '
             f'the real loop in lockstep (plant `{_run_name("plant")}`, filter '
             f'`{_run_name("imu_filter")}` for IMU sensing, controller '
             f'`{_run_name("controller")}`) recorded by `{_run_name(RECORDER.key)}` into one '
             f'MCAP bag; the criteria are computed from the bags as `rwbike analyze` does. '
             f'"offline" is the closed loop without ROS (`rwbike paper`); "ideal" sensing '
             f'is the paper\'s assumption (the controller reads the true state), "imu" the '
             f'robot\'s (IMU with noise and bias, the filter\'s tilt estimator, encoder).', '']
    for tilt, number in ((1.0, 2), (3.0, 3)):
        if tilt not in study.tables:
            continue
        headers, rows = table_rows(study, tilt)
        required = ', '.join(reproduction.CRITERION_LABELS[c]
                             for c in reproduction.REQUIRED[tilt])
        lines += [f'## Table {number}: initial tilt {fmt_tilt(tilt)}°', '',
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
    if any(r.estimator_error for r in imu_runs):
        lines += _estimator_error_lines(imu_runs)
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
                  + ', '.join(absolute(t) for t in recorded_topics(s.topics, sensing))
                  for sensing in SENSINGS) + '. IMU runs do not record '
              + ', '.join(absolute(t) for t in IMU_START_TOPICS) + ': the plant starts '
              'an IMU run once these have the filter and the controller as subscribers, and '
              'a recorder among them would let it start too early.',
              '- Controller parameters besides the params file: '
              + ', '.join(f'`{k}:={v}`' for k, v in STUDY_CONTROLLER_PARAMS.items())
              + ' (a lockstep tick waits for its samples; a run in which the controller '
              'computed a tick without them, as its diagnostics count, is run again).',
              f'- ROS domains {s.domain_id}–{s.domain_id + s.jobs - 1} (one per parallel '
              f'run), `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`.',
              '- Start order: recorder, plant (and filter); once the recorder has subscribed '
              'to their topics (as the ROS graph shows) the plant is held (SIGSTOP) and the '
              'controller started; once the recorder has its topics too (it says so on '
              f'`{recorder_ready}`; the graph, for a recorder without it) the plant is '
              'released; a bag that misses the start is recorded again.',
              ('- Process logs: `logs/<run>/`.' if s.keep_logs else
               '- Process logs: `logs/<run>/` for failed runs only.')
              + f' The commands of {example.spec.name}:', '',
              '```', *command_lines, '```', '']
    env = study.environment
    env_rows = [[k, str(v)] for k, v in env.items()]
    lines += ['## Environment', '', _markdown_table(['', 'value'], env_rows), '']
    return '\n'.join(lines)


def _estimator_error_lines(imu_runs) -> list[str]:
    """The table of the tilt estimator's error over time, one row per IMU run."""
    windows = next(r.estimator_error for r in imu_runs if r.estimator_error)
    headers = ['run'] + [f'{w["from_s"]:g}-{w["to_s"]:g} s mean / max' for w in windows]
    rows = []
    for r in imu_runs:
        cells = [f'{1e3 * w["mean_rad"]:+.2f} / {1e3 * w["max_abs_rad"]:.2f}'
                 if w['samples'] else '-' for w in (r.estimator_error or [])]
        rows.append([r.spec.name] + cells)
    return ['## Tilt estimator error over time (IMU runs)', '',
            _markdown_table(headers, rows), '',
            'state/estimate − state/true at the same stamps, mrad: the mean (signed) and the '
            'largest |error| in each window from t_0 (docs/estimation.md).', '']


def write_report(study: StudyResult) -> Path:
    """Write ``report.md``."""
    path = study.report_path
    path.write_text(report_text(study))
    return path


def _label(text: str, result: RunResult) -> str:
    return f'{text} (fell)' if result.outcome == 'fell' else text


def _plot(runs: Sequence[tuple[str, RunResult]], path: Path, title: str) -> None:
    """One three-panel figure; a run that fell does not set the scale of the others."""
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


def draw_figures(settings: StudySettings, results: Sequence[RunResult]) -> list[dict]:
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
                     + ', '.join(f'{fmt_tilt(r.spec.tilt_deg)}°' for r in runs)
                     + f' (as Fig. {paper_fig[strategy]})')
            _plot([(f'{fmt_tilt(r.spec.tilt_deg)}°', r) for r in runs], out / file, title)
            figures.append({'file': f'figures/{file}', 'title': title, 'kind': 'strategy'})
        for tilt, number in ((1.0, 10), (3.0, 11)):
            runs = sorted((r for r in ok if r.spec.tilt_deg == tilt
                           and r.spec.sensing == sensing),
                          key=lambda r: STRATEGIES.index(r.spec.strategy))
            if not runs:
                continue
            file = f'fig{number}-{fmt_tilt(tilt)}deg-{sensing}.png'
            title = (f'{", ".join(r.spec.strategy.upper() for r in runs)} from '
                     f'{fmt_tilt(tilt)}°, {sensing} sensing (as Fig. {number})')
            _plot([(r.spec.strategy.upper(), r) for r in runs], out / file, title)
            figures.append({'file': f'figures/{file}', 'title': title, 'kind': 'tilt'})
    return figures
