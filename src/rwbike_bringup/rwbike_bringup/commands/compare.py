"""``rwbike compare BAG...``: several recorded runs side by side (as the paper's Tables 2–3).

Each bag is analysed as ``rwbike analyze`` does; the result is one row per run, and with
``--plot DIR`` one figure with every run overlaid (Figs. 10 and 11 of the paper).

The analysis is :func:`rwbike_bringup.analysis.analyze_bag`; docs/reproduction.md.
"""

from __future__ import annotations

import math
from pathlib import Path

from rwbike_bringup import plots
from rwbike_bringup.analysis import analyze_bag
from rwbike_bringup.commands.analyze import add_analysis_options
from rwbike_bringup.output import format_table, print_json

#: File name of the overlay figure inside ``--plot DIR``.
FIGURE_NAME = 'compare.png'


def _labels(bags: list[str], text: str | None) -> list[str]:
    if text is None:
        return [Path(b).name.removesuffix('.mcap') or b for b in bags]
    labels = [s.strip() for s in text.split(',')]
    if len(labels) != len(bags) or not all(labels):
        raise ValueError(f'--labels needs {len(bags)} non-empty comma-separated names (one '
                         f'per bag), got {text!r}')
    return labels


def _num(value, fmt: str) -> str:
    if value is None:
        return '-'
    return 'inf' if not math.isfinite(value) else fmt.format(value)


def format_comparison(runs: list[dict]) -> str:
    """One table row per run."""
    headers = ['run', 'MAE (rad)', 'max overshoot (rad)', 'settling (s)', 'max |V| (V)',
               'at limit (s)', 'switches', 'faults']
    rows = []
    for r in runs:
        c, v = r['criteria'], r['voltage'] or {}
        rows.append([r['label'], _num(c['mae_rad'], '{:.4f}'),
                     _num(c['max_overshoot_rad'], '{:.4f}'),
                     _num(c['settling_time_s'], '{:.2f}'), _num(v.get('max_abs_v'), '{:.3f}'),
                     _num(v.get('time_at_limit_s'), '{:.3f}'),
                     str(len(r['strategy_switches'])), str(len(r['faults']))])
    return format_table(headers, rows)


def register(subparsers) -> None:
    """Add ``rwbike compare`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'compare', help='several recorded runs side by side',
        description='Analyse several bags as `rwbike analyze` does and show them side by '
                    'side; --plot overlays them in one figure (tilt, wheel speed, voltage).')
    parser.add_argument('bags', nargs='+', metavar='BAG', help='bag directories')
    parser.add_argument('--labels', default=None, metavar='A,B,...',
                        help='names of the runs in the table and legend (default: the bag '
                             'directory names)')
    add_analysis_options(parser)
    parser.set_defaults(func=run)


def run(args) -> int:
    """``rwbike compare``."""
    labels = _labels(args.bags, args.labels)
    runs, series = [], []
    for label, path in zip(labels, args.bags):
        report, s = analyze_bag(path, args.source, args.window, args.voltage_limit,
                                args.namespace)
        report['label'] = label
        runs.append(report)
        series.append((label, s))
    result = {'runs': runs}
    if args.plot:
        path = plots.plot_runs(series, Path(args.plot) / FIGURE_NAME, args.voltage_limit,
                               title=' vs '.join(labels))
        result['plots'] = [str(path)]
    if args.json:
        print_json(result)
    else:
        print(format_comparison(runs))
        for p in result.get('plots', []):
            print(f'plot: {p}')
    return 0
