"""``rwbike analyze BAG``: the paper's criteria and the voltage/diagnostics summary of a run.

The analysis is :func:`rwbike_bringup.analysis.analyze_bag` (what it reads and how t_0 is
found is said there); this module parses the arguments and prints the report.

How the criteria are read: docs/reproduction.md.
"""

from __future__ import annotations

import math
from pathlib import Path

from rwbike_bringup import arguments, plots
from rwbike_bringup.analysis import SOURCES, analyze_bag
from rwbike_bringup.output import print_json
from rwbike_control.criteria import DEFAULT_WINDOW_S
from rwbike_control.strategies.base import PAPER_VOLTAGE_LIMIT_V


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
    parser.add_argument('--window', type=arguments.positive_float, default=DEFAULT_WINDOW_S,
                        metavar='S', help='MAE window, s (default: %(default)s)')
    parser.add_argument('--voltage-limit', type=arguments.positive_float,
                        default=PAPER_VOLTAGE_LIMIT_V, metavar='V',
                        help='voltage limit for the time-at-limit figure (default: '
                             '%(default)s)')
    parser.add_argument('--namespace', default=None, metavar='NS',
                        help='robot namespace, when the bag holds several robots')
    parser.add_argument('--plot', metavar='DIR', default=None,
                        help='write PNG figures (tilt, wheel speed, voltage) into DIR')
    arguments.add_json(parser)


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
        name = Path(series.bag).name.removesuffix('.mcap') or 'run'
        path = plots.plot_runs([(name, series)], Path(args.plot) / f'{name}.png',
                               args.voltage_limit, title=name)
        report['plots'] = [str(path)]
    if args.json:
        print_json(report)
    else:
        print(format_report(report))
    return 0
