"""Timing figures of the workspace (``make bench``): printed, never asserted.

``python -m rwbike_bringup.bench [--only core,ros,bags] [--quick] [--json]``

The figures are a list of *sections* (:data:`SECTIONS`); each is a function that takes the
parsed options and returns a :class:`Section` (a titled table) or a list of them. The core
section's figures come from :mod:`rwbike_bringup.bench_core`; the ROS loop and bag benchmarks
(:mod:`rwbike_bringup.bench_ros`) add theirs as entries of the list, naming the function
as ``'module:function'`` so that it is imported only when it runs (rclpy stays out of the
core section)::

    BenchSection('ros', 'the three-process loop ...', 'rwbike_bringup.bench_ros:ros_section')

A section that needs options of its own adds them in :func:`build_parser`.

This machine is noisy (two shared cores), so every section measures a plain reference in
the same run and gives the figures also as ratios to it.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rwbike_bringup import bench_core
from rwbike_bringup.bench_ros import BenchError
from rwbike_bringup.commands import _args
from rwbike_bringup.output import format_table, print_json
from rwbike_control.strategies import NMPC_SOLVERS, SOLVERS, STRATEGIES


@dataclass
class Section:
    """The result of one bench section: a table with a title, and notes.

    Attributes
    ----------
    name : str
        Short name (``--section`` selects by it).
    title : str
        One line saying what was measured.
    columns : list of str
        Keys of each row, in print order.
    rows : list of dict
        One dict per measured item (numbers in SI units; names say the unit).
    notes : list of str
        Remarks printed under the table (reference, conditions).
    """

    name: str
    title: str
    columns: list
    rows: list
    notes: list = field(default_factory=list)

    def as_dict(self) -> dict:
        """Plain data for JSON output."""
        return {'name': self.name, 'title': self.title, 'columns': list(self.columns),
                'rows': list(self.rows), 'notes': list(self.notes)}

    def text(self) -> str:
        """The section as printed text."""
        def cell(value):
            if isinstance(value, float):
                return f'{value:.4g}' if math.isfinite(value) else str(value)
            return str(value)
        body = [[cell(row.get(c, '')) for c in self.columns] for row in self.rows]
        lines = [f'== {self.title}', format_table(self.columns, body)]
        lines += [f'   {note}' for note in self.notes]
        return '\n'.join(lines)


@dataclass(frozen=True)
class BenchSection:
    """A registered bench section.

    Attributes
    ----------
    name : str
        Name for ``--section``.
    description : str
        One line for ``--help``.
    function : callable or str
        ``function(options) -> Section``, or its ``'module:function'`` path (imported when
        the section runs).
    """

    name: str
    description: str
    function: Callable[[argparse.Namespace], Section] | str

    def run(self, options: argparse.Namespace) -> list[Section]:
        """Run the section with the parsed options; its tables."""
        func = self.function
        if isinstance(func, str):
            module, _, attr = func.partition(':')
            func = getattr(importlib.import_module(module), attr)
        result = func(options)
        return [result] if isinstance(result, Section) else list(result)


# --- the core section --------------------------------------------------------------------

def core_section(options: argparse.Namespace) -> Section:
    """One control computation per strategy, solver and horizon (:mod:`.bench_core`)."""
    ticks = options.ticks or (QUICK_TICKS if options.quick else DEFAULT_TICKS)
    rows, notes = bench_core.core_rows(ticks, tilt_deg=options.tilt_deg,
                                       horizons=options.horizon or bench_core.HORIZONS,
                                       strategies=options.strategy or STRATEGIES,
                                       solvers=options.solver)
    return Section(name='core', title=f'core: one control computation per strategy, solver '
                   f'and horizon (states of the {options.tilt_deg:g} deg closed loop)',
                   columns=list(bench_core.COLUMNS), rows=rows, notes=notes)


#: Control ticks per strategy of the core section (``--ticks``), and with ``--quick``.
DEFAULT_TICKS = 1000
QUICK_TICKS = 100

#: The bench sections, in the order they run. Others append theirs (see the module doc).
SECTIONS: list[BenchSection] = [
    BenchSection('core', 'strategy.compute in the offline closed loop', core_section),
    BenchSection('ros', 'the three-process loop: lockstep real-time factor, realtime '
                 'latency and period jitter', 'rwbike_bringup.bench_ros:ros_section'),
    BenchSection('bags', 'recorder sustained rate, analysis time per recorded minute',
                 'rwbike_bringup.bench_ros:bags_section'),
    BenchSection('sweep', 'the robustness sweep on 1 and 2 local workers and a 2-worker '
                 'Dask cluster: speed-up, identical results.csv',
                 'rwbike_bringup.bench_sweep:sweep_section'),
]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'must be an integer >= 1, got {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be an integer >= 1, got {text!r}')
    return value


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or not 0.5 <= value <= 600.0:
        raise argparse.ArgumentTypeError(
            f'must be a number of seconds from 0.5 to 600, got {text!r}')
    return value


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(',') if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f'needs section names separated by commas, '
                                         f'got {text!r}')
    return names


def _tilt(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or not -90.0 < value < 90.0:
        raise argparse.ArgumentTypeError(
            f'must be a finite angle in degrees strictly between -90 and 90, got {text!r}')
    return value


def build_parser() -> argparse.ArgumentParser:
    """Options of ``python -m rwbike_bringup.bench``."""
    parser = argparse.ArgumentParser(
        prog='python -m rwbike_bringup.bench',
        description='Timing figures (printed, never asserted). Sections: '
                    + ', '.join(f'{s.name} ({s.description})' for s in SECTIONS))
    parser.add_argument('--only', type=_names, action='append', default=None,
                        metavar='NAME[,NAME...]',
                        help='run only these sections, e.g. --only core,bags (default: all)')
    parser.add_argument('--section', action='append', default=None, metavar='NAME',
                        help='run only this section (repeatable; same as --only)')
    parser.add_argument('--quick', action='store_true',
                        help='a fast smoke run: fewer ticks, one strategy per ROS mode, short '
                             'runs, fewer recorder rates (figures are rougher)')
    parser.add_argument('--ticks', type=_positive_int, default=None,
                        help=f'control ticks per strategy in the core section (default: '
                             f'{DEFAULT_TICKS}, {QUICK_TICKS} with --quick)')
    parser.add_argument('--lockstep-duration-s', type=_duration, default=None,
                        help='simulated seconds of each lockstep run in the ros section '
                             '(default: 10, 2 with --quick)')
    parser.add_argument('--realtime-duration-s', type=_duration, default=None,
                        help='seconds of each realtime run in the ros section '
                             '(default: 8, 3 with --quick)')
    parser.add_argument('--tilt-deg', type=_tilt, default=3.0,
                        help='initial tilt of the core closed loop, deg (default: %(default)s)')
    parser.add_argument('--strategy', action='append', choices=STRATEGIES, default=None,
                        help='only this strategy in the core section (repeatable)')
    parser.add_argument('--solver', action='append', default=None,
                        choices=sorted({s for names in SOLVERS.values() for s in names}),
                        help='only this MPC solver in the core section (repeatable; '
                             f'NMPC: {", ".join(NMPC_SOLVERS)}; LMPC: '
                             f'{", ".join(SOLVERS["lmpc"])})')
    parser.add_argument('--horizon', action='append', type=_args.horizon, default=None,
                        help='only this MPC horizon N in the core section (repeatable; '
                             f'default: {", ".join(map(str, bench_core.HORIZONS))})')
    parser.add_argument('--json', action='store_true', help='print strict JSON')
    return parser


def _cpu_model() -> str:
    """The processor's name as Linux reports it ('' elsewhere)."""
    try:
        with open('/proc/cpuinfo') as info:
            for line in info:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main(argv: list[str] | None = None) -> int:
    """Run the selected sections and print them."""
    parser = build_parser()
    options = parser.parse_args(argv)
    if options.lockstep_duration_s is None:
        options.lockstep_duration_s = 2.0 if options.quick else 10.0
    if options.realtime_duration_s is None:
        options.realtime_duration_s = 3.0 if options.quick else 8.0
    known = [s.name for s in SECTIONS]
    chosen = [n for group in options.only or [] for n in group] + (options.section or [])
    chosen = chosen or known
    unknown = [name for name in chosen if name not in known]
    if unknown:
        parser.error(f'unknown section(s) {unknown}; allowed: {known}')
    results = []
    for section in SECTIONS:
        if section.name not in chosen:
            continue
        try:
            start = time.perf_counter()
            tables = section.run(options)
            took = time.perf_counter() - start
            tables[-1].notes.append(f'(section {section.name} took {took:.1f} s)')
            results += tables
        except (ValueError, BenchError) as exc:
            print(f'bench {section.name}: error: {exc}', file=sys.stderr)
            return 2
    if options.json:
        print_json({
            'machine': {'python': platform.python_version(), 'numpy': np.__version__,
                        'platform': platform.platform(), 'cpu': _cpu_model(),
                        'cpus': os.cpu_count(), 'load_average': list(os.getloadavg())},
            'sections': [r.as_dict() for r in results],
        })
    else:
        print('\n\n'.join(r.text() for r in results))
    return 0


if __name__ == '__main__':
    sys.exit(main())
