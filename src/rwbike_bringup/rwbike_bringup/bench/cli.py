"""``python -m rwbike_bringup.bench`` (``make bench``): the options, the sections, main.

``python -m rwbike_bringup.bench [--only core,ros,bags,sweep] [--quick] [--json] ...``
runs the sections of :data:`SECTIONS` in order and prints their tables (or strict JSON:
``machine``, then ``sections``). A section is registered here with its function
(:class:`rwbike_bringup.bench.framework.BenchSection`); one that needs options of its own
adds them in :func:`build_parser`. The options and the figures: ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time

import numpy as np

from rwbike_bringup import arguments
from rwbike_bringup.bench import bags, core, ros, sweep
from rwbike_bringup.bench.framework import BenchError, BenchSection
from rwbike_bringup.output import print_json
from rwbike_control.strategies import NMPC_SOLVERS, SOLVERS, STRATEGIES

#: The bench sections, in the order they run.
SECTIONS: list[BenchSection] = [
    BenchSection('core', 'strategy.compute in the offline closed loop', core.core_section),
    BenchSection('ros', 'the three-process loop: lockstep real-time factor, realtime '
                 'latency and period jitter', ros.ros_section),
    BenchSection('bags', 'recorder sustained rate, analysis time per recorded minute',
                 bags.bags_section),
    BenchSection('sweep', 'the robustness sweep on 1 and 2 local workers and a 2-worker '
                 'Dask cluster: speed-up, identical results.csv', sweep.sweep_section),
]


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
    parser.add_argument('--ticks', type=arguments.positive_int, default=None,
                        help=f'control ticks per strategy in the core section (default: '
                             f'{core.DEFAULT_TICKS}, {core.QUICK_TICKS} with --quick)')
    parser.add_argument('--lockstep-duration-s', type=_duration, default=None,
                        help='simulated seconds of each lockstep run in the ros section '
                             '(default: 10, 2 with --quick)')
    parser.add_argument('--realtime-duration-s', type=_duration, default=None,
                        help='seconds of each realtime run in the ros section '
                             '(default: 8, 3 with --quick)')
    parser.add_argument('--tilt-deg', type=arguments.tilt_deg, default=3.0,
                        help='initial tilt of the core closed loop, deg (default: %(default)s)')
    parser.add_argument('--strategy', action='append', choices=STRATEGIES, default=None,
                        help='only this strategy in the core section (repeatable)')
    parser.add_argument('--solver', action='append', default=None,
                        choices=sorted({s for names in SOLVERS.values() for s in names}),
                        help='only this MPC solver in the core section (repeatable; '
                             f'NMPC: {", ".join(NMPC_SOLVERS)}; LMPC: '
                             f'{", ".join(SOLVERS["lmpc"])})')
    parser.add_argument('--horizon', action='append', type=arguments.horizon, default=None,
                        help='only this MPC horizon N in the core section (repeatable; '
                             f'default: {", ".join(map(str, core.HORIZONS))})')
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
    json_out = sys.stdout
    if options.json:
        # Native libraries of the ROS sections (Fast DDS's transport errors) print on file
        # descriptor 1: send all of that to stderr, and keep the real stdout for the JSON.
        sys.stdout.flush()
        json_out = os.fdopen(os.dup(1), 'w')
        os.dup2(2, 1)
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
        print_json(out=json_out, data={
            'machine': {'python': platform.python_version(), 'numpy': np.__version__,
                        'platform': platform.platform(), 'cpu': _cpu_model(),
                        'cpus': os.cpu_count(), 'load_average': list(os.getloadavg())},
            'sections': [r.as_dict() for r in results],
        })
    else:
        print('\n\n'.join(r.text() for r in results))
    return 0

