"""``rwbike analyze BAG``: the paper's criteria and the voltage/diagnostics summary of a run.

Reads the bag directly (no ROS graph): the tilt from ``state/true`` (or ``state/estimate``),
the wheel speed, the motor voltage commands and ``/diagnostics``
(:func:`rwbike_bag.series.run_series`). The run starts at t_0, when the plant let go of the
held bike (the release in its ``/diagnostics``; in a bag without one, the first tilt
sample): the tilt criteria are :func:`rwbike_control.criteria.evaluate` on the time axis
"seconds since t_0", the held bike before it is left out; besides them: the largest
``|V|``, the time at the voltage limit, the strategy switches and the faults the controller
reported.
"""

from __future__ import annotations

import math
from pathlib import Path

from rwbike_bag.run_topics import CONTRACT_RUN_TOPICS
from rwbike_bag.series import (
    RunSeries,
    RunTopics,
    fault_events,
    run_series,
    strategies_seen,
    strategy_switches,
    time_at_limit,
)
from rwbike_bringup.commands import _args
from rwbike_bringup.output import print_json
from rwbike_control.criteria import DEFAULT_WINDOW_S, evaluate
from rwbike_control.strategies.base import PAPER_VOLTAGE_LIMIT_V

#: Where the tilt may come from (``--source``).
SOURCES = ('auto', 'true', 'estimate')


def analyze_series(series: RunSeries, window_s: float = DEFAULT_WINDOW_S,
                   voltage_limit_v: float = PAPER_VOLTAGE_LIMIT_V,
                   topics: RunTopics | None = None) -> dict:
    """The analysis report of one run's series.

    Parameters
    ----------
    series : rwbike_bag.series.RunSeries
    window_s : float
        Window of the MAE (s).
    voltage_limit_v : float
        The limit for "time at the voltage limit" (V).
    topics : RunTopics, optional
        For the diagnostics keys; the contract's by default.

    Returns
    -------
    dict
        ``criteria`` (mae_rad, max_overshoot_rad, settling_time_s), ``voltage`` (max_abs_v,
        time_at_limit_s, ... or None without commands), ``strategies``,
        ``strategy_switches``, ``faults`` (from t_0 on: what the controller reported while
        the bike was held is not the run's), what the series were taken from, and where
        t_0 came from (``t0_source``: 'release' or 'first sample', ``t0_s``, ``held_s``).

    Raises
    ------
    ValueError
        From the criteria (e.g. no tilt sample inside the window), naming the bag.
    """
    topics = topics or CONTRACT_RUN_TOPICS
    try:
        criteria = evaluate(series.t_tilt_s, series.tilt_rad, window_s=window_s)
    except ValueError as exc:
        raise ValueError(f'{series.bag}: cannot compute the criteria of the tilt on '
                         f'{series.tilt_topic}: {exc}') from None
    voltage = None
    if series.voltage_v.size:
        voltage = {
            'samples': int(series.voltage_v.size),
            'max_abs_v': float(max(abs(series.voltage_v.min()), abs(series.voltage_v.max()))),
            'limit_v': float(voltage_limit_v),
            'time_at_limit_s': time_at_limit(series.t_voltage_s, series.voltage_v,
                                             voltage_limit_v),
        }
    # The run's strategies, switches and faults are those from t_0 on (before it the bike
    # was held: the filter calibrating, the controller not yet armed); the events before
    # t_0 still set what each status said when the run started.
    events = series.diagnostics
    at_t0 = {e.name: e for e in events if e.t_s < 0.0}          # each status's last before
    from_t0 = list(at_t0.values()) + [e for e in events if e.t_s >= 0.0]
    return {
        'bag': series.bag,
        'tilt_topic': series.tilt_topic,
        'samples': int(series.t_tilt_s.size),
        't0_source': series.t0_source,
        't0_s': series.t0_ns / 1e9,
        'held_s': series.held_s,
        'duration_s': float(series.t_tilt_s[-1]),
        'initial_tilt_rad': float(series.tilt_rad[0]),
        'window_s': float(window_s),
        'criteria': criteria.as_dict(),
        'voltage': voltage,
        'wheel_speed_max_abs_rad_s': (float(abs(series.wheel_speed_rad_s).max())
                                      if series.wheel_speed_rad_s.size else None),
        'diagnostics_statuses': len(events),
        'strategies': strategies_seen(from_t0, topics.diag_key_strategy),
        'strategy_switches': [s for s in strategy_switches(events, topics.diag_key_strategy)
                              if s['t_s'] >= 0.0],
        'faults': [f for f in fault_events(events, topics.diag_key_fault)
                   if f['t_s'] >= 0.0],
        'duplicate_stamps': series.duplicate_stamps,
    }


def analyze_bag(path, source: str = 'auto', window_s: float = DEFAULT_WINDOW_S,
                voltage_limit_v: float = PAPER_VOLTAGE_LIMIT_V,
                namespace: str | None = None) -> tuple[dict, RunSeries]:
    """Read a bag and analyse it: ``(report, series)`` (see :func:`analyze_series`)."""
    topics = CONTRACT_RUN_TOPICS
    series = run_series(path, topics, source=source, namespace=namespace)
    return analyze_series(series, window_s, voltage_limit_v, topics), series


def _fmt(value: float, fmt: str) -> str:
    return 'not settled' if value is None or not math.isfinite(value) else fmt.format(value)


def format_report(report: dict) -> str:
    """The report as text lines."""
    c = report['criteria']
    rows = [
        ('bag', report['bag']),
        ('tilt from', f'{report["tilt_topic"]} ({report["samples"]} samples, '
                      f'{report["duration_s"]:.3f} s, initial {report["initial_tilt_rad"]:.4f} '
                      f'rad)'),
        ('t_0', (f'the release of the held bike at {report["t0_s"]:.3f} s (held '
                 f'{report["held_s"]:.3f} s before)' if report['t0_source'] == 'release'
                 else f'the first tilt sample, {report["t0_s"]:.3f} s (no release in the '
                      'plant\'s diagnostics)')),
        (f'MAE (first {report["window_s"]:g} s)', f'{c["mae_rad"]:.4f} rad'),
        ('absolute max overshoot', f'{c["max_overshoot_rad"]:.4f} rad'),
        ('settling time (2 %)', _fmt(c['settling_time_s'], '{:.2f} s')),
    ]
    v = report['voltage']
    if v is None:
        rows.append(('voltage', 'no motor voltage commands in the bag'))
    else:
        rows += [('largest |V|', f'{v["max_abs_v"]:.3f} V'),
                 (f'time at +-{v["limit_v"]:g} V', f'{v["time_at_limit_s"]:.3f} s')]
    rows.append(('strategies', ', '.join(report['strategies']) or '-'))
    rows += [('  switch', f'at {s["t_s"]:.3f} s: {s["from"]} -> {s["to"]}')
             for s in report['strategy_switches']]
    rows.append(('faults', str(len(report['faults']))))
    rows += [('  fault', f'at {f["t_s"]:.3f} s: {f["fault"]} ({f["name"]})')
             for f in report['faults']]
    rows += [('plot', p) for p in report.get('plots', [])]
    width = max(len(k) for k, _ in rows) + 2
    return '\n'.join(f'{k + ":":<{width}}{v}' for k, v in rows)


def add_analysis_options(parser) -> None:
    """``--source``, ``--window``, ``--voltage-limit``, ``--namespace``, ``--json``, ``--plot``."""
    parser.add_argument('--source', choices=SOURCES, default='auto',
                        help='tilt from state/true, state/estimate, or auto: the truth if '
                             'recorded (default: %(default)s)')
    parser.add_argument('--window', type=_args.positive_float, default=DEFAULT_WINDOW_S,
                        metavar='S', help='MAE window, s (default: %(default)s)')
    parser.add_argument('--voltage-limit', type=_args.positive_float,
                        default=PAPER_VOLTAGE_LIMIT_V, metavar='V',
                        help='voltage limit for the time-at-limit figure (default: '
                             '%(default)s)')
    parser.add_argument('--namespace', default=None, metavar='NS',
                        help='robot namespace, when the bag holds several robots')
    parser.add_argument('--plot', metavar='DIR', default=None,
                        help='write PNG figures (tilt, wheel speed, voltage) into DIR')
    _args.add_json(parser)


def register(subparsers) -> None:
    """Add ``rwbike analyze`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'analyze', help='criteria and summary of a recorded run (from its bag)',
        description='Analyse a recorded run from its MCAP bag, without a ROS graph: the '
                    'paper\'s criteria of the tilt (MAE, absolute maximum overshoot, '
                    'settling time), the largest |V|, the time at the voltage limit, the '
                    'strategy switches and faults reported in /diagnostics.')
    parser.add_argument('bag', metavar='BAG', help='bag directory (or .mcap file)')
    add_analysis_options(parser)
    parser.set_defaults(func=run)


def run(args) -> int:
    """``rwbike analyze``."""
    report, series = analyze_bag(args.bag, args.source, args.window, args.voltage_limit,
                                 args.namespace)
    if args.plot:
        from rwbike_bringup import plots  # matplotlib only when asked for
        name = Path(series.bag).name.removesuffix('.mcap') or 'run'
        path = plots.plot_runs([(name, series)], Path(args.plot) / f'{name}.png',
                               args.voltage_limit, title=name)
        report['plots'] = [str(path)]
    if args.json:
        print_json(report)
    else:
        print(format_report(report))
    return 0
