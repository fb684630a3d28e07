"""Timing figures of the workspace (``make bench``): printed, never asserted.

``python -m rwbike_bringup.bench [--only core,ros,bags] [--quick] [--json]``

The figures are a list of *sections* (:data:`SECTIONS`); each is a function that takes the
parsed options and returns a :class:`Section` (a titled table) or a list of them. This
module has the core section; the ROS loop and bag benchmarks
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
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rwbike_bringup.bench_ros import BenchError
from rwbike_bringup.output import format_table, print_json
from rwbike_control import closed_loop
from rwbike_control.strategies import STRATEGIES, Strategy, StrategyConfig, make_strategy
from rwbike_plant.model import linear_model, preset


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


# --- timing helpers ----------------------------------------------------------------------

def percentile_stats(samples_s) -> dict:
    """Median, p99 and max of time samples (s), as microseconds."""
    arr = np.asarray(samples_s, dtype=float)
    return {
        'median_us': float(np.median(arr) * 1e6),
        'p99_us': float(np.percentile(arr, 99) * 1e6),
        'max_us': float(np.max(arr) * 1e6),
    }


def time_calls(func: Callable[[], object], count: int) -> np.ndarray:
    """Time ``count`` calls of ``func`` one by one with a ``perf_counter`` pair each (s)."""
    samples = np.empty(count)
    clock = time.perf_counter
    for i in range(count):
        start = clock()
        func()
        samples[i] = clock() - start
    return samples


class TimedStrategy(Strategy):
    """Wraps a strategy and records the wall time of each ``compute`` call.

    Only ``compute`` is timed (a ``perf_counter`` pair around it); the closed loop and the
    plant integration around it are not.
    """

    def __init__(self, inner: Strategy):
        super().__init__(inner.config)
        self.inner = inner
        self.name = inner.name
        self.samples_s: list[float] = []
        self.failures = 0

    def compute(self, state):
        start = time.perf_counter()
        result = self.inner.compute(state)
        self.samples_s.append(time.perf_counter() - start)
        if not result.success:
            self.failures += 1
        return result

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        self.inner.reset(state, last_voltage)


# --- the core section --------------------------------------------------------------------

def _references(count: int) -> list[dict]:
    """Plain operations timed like the strategies, as the yardstick of this run."""
    A, _ = linear_model(preset('paper'))
    x = np.array([0.05, 0.0, 0.0, 0.0])
    rows = []
    # The empty call is the floor of every figure (a perf_counter pair and a Python call).
    for name, func in (('empty Python call', lambda: None),
                       ('numpy 4x4 mat-vec', lambda: A @ x)):
        samples = time_calls(func, count)
        rows.append({'item': f'reference: {name}', 'ticks': count, **percentile_stats(samples),
                     'failures': 0})
    return rows


def core_section(options: argparse.Namespace) -> Section:
    """Time ``strategy.compute`` in the offline closed loop, per strategy.

    Each strategy runs ``options.ticks`` control ticks (100 Hz) of
    :func:`rwbike_control.closed_loop.simulate` from ``options.tilt_deg`` on the nonlinear
    plant with the paper's settings; only ``compute`` is timed.
    """
    ticks = options.ticks or (QUICK_TICKS if options.quick else DEFAULT_TICKS)
    config = StrategyConfig(preset='paper')
    rows = _references(ticks)
    matvec = next(r for r in rows if 'mat-vec' in r['item'])['median_us']
    for name in options.strategy or STRATEGIES:
        timed = TimedStrategy(make_strategy(name, config))
        duration_s = ticks * config.dt_s
        closed_loop.simulate(timed, closed_loop.initial_state(options.tilt_deg),
                             duration_s=duration_s, params=config.params,
                             control_period_s=config.dt_s, physics_step_s=0.001,
                             voltage_limit_v=config.voltage_limit_v)
        stats = percentile_stats(timed.samples_s)
        rows.append({'item': f'{name}.compute', 'ticks': len(timed.samples_s), **stats,
                     'failures': timed.failures})
    for row in rows:
        row['median_x_matvec'] = row['median_us'] / matvec if matvec > 0 else math.inf
    notes = [
        f'closed loop from {options.tilt_deg:g} deg, {ticks} ticks at 100 Hz, nonlinear '
        f'plant (RK4 1 ms), +-12 V; only strategy.compute is timed (a perf_counter pair).',
        'median_x_matvec: the median divided by that of one numpy 4x4 mat-vec timed the '
        'same way in this run.',
    ]
    return Section(name='core', title='core: one control computation (offline closed loop)',
                   columns=['item', 'ticks', 'median_us', 'p99_us', 'max_us',
                            'median_x_matvec', 'failures'],
                   rows=rows, notes=notes)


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
    parser.add_argument('--json', action='store_true', help='print strict JSON')
    return parser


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
                        'platform': platform.platform()},
            'sections': [r.as_dict() for r in results],
        })
    else:
        print('\n\n'.join(r.text() for r in results))
    return 0


if __name__ == '__main__':
    sys.exit(main())
