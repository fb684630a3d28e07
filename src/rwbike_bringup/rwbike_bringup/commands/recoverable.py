"""``rwbike recoverable``: how far the bike can recover, and how far each strategy does.

By default: the physical limit from rest (bisection of a rest problem, CasADi), each
strategy's recoverable tilt from rest in the offline closed loop (ideal and IMU sensing)
and its cost of input delay (0-5 ticks). ``--plot DIR`` adds the regions of attraction and
the design view and draws them; ``--ros-loop`` measures the ROS loop in lockstep. The
computation is :mod:`rwbike_bringup.recoverability` (on ``--workers`` local processes or a
Dask ``--scheduler``) and :mod:`rwbike_bringup.recover_ros`; docs/recoverability.md says
how each figure is made.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

from rwbike_bringup import arguments, recover_ros, recoverability, recoverability_plots
from rwbike_bringup.commands.sweep import add_executor_options
from rwbike_bringup.errors import CommandError
from rwbike_bringup.output import format_table, print_json
from rwbike_bringup.sweep.executor import make_executor
from rwbike_control.recovery.tasks import ModelSpec
from rwbike_control.sensing import SENSING_MODES
from rwbike_control.strategies import STRATEGIES


def _override(text: str) -> tuple[str, float]:
    name, sep, value = text.partition('=')
    if not sep:
        raise argparse.ArgumentTypeError(f'must be NAME=VALUE (a model parameter), got '
                                         f'{text!r}')
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{name}: expected a number, got {value!r}') from None
    return name.strip(), number


def _strategies(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(',') if n.strip())
    bad = [n for n in names if n not in STRATEGIES]
    if not names or bad:
        raise argparse.ArgumentTypeError(f'must be a comma-separated list of '
                                         f'{", ".join(STRATEGIES)}, got {text!r}')
    return names


def _fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    return f'{value:.{digits}f}'


def _pct(value) -> str:
    return '-' if value is None else f'{100.0 * value:.2f} %'


@contextmanager
def _stdout_to_stderr():
    """Send what native code prints to stdout (Fast DDS's errors) to stderr meanwhile, so
    that ``--json`` output stays clean JSON."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def print_text(report: dict) -> None:
    """The report as text."""
    limit = report.get('physical_limit_deg')
    print(f'preset {report["preset"]}, |V| <= {report["voltage_limit_v"]:g} V'
          + (f', model changes {report["model_overrides"]}' if report['model_overrides']
             else ''))
    if limit is not None:
        lo, hi = report['physical_limit_bracket_deg']
        print(f'physical limit from rest: {lo:.4f} deg (recoverable at {lo:.5f}, not at '
              f'{hi:.5f}; rest problem over {report["horizon_s"]:g} s; the stalled motor '
              f'cannot hold beyond {report["static_bound_deg"]:.2f} deg)')
    rows = [[name, _fmt(e.get('recoverable_deg')), _pct(e.get('fraction_of_limit')),
             _fmt(e.get('imu_recoverable_deg')), _pct(e.get('imu_fraction_of_limit'))]
            for name, e in report['strategies'].items()]
    if rows:
        print(format_table(['strategy', 'ideal (deg)', 'of limit', 'imu (deg)', 'of limit'],
                           rows))
    for name, entry in report.get('delay', {}).items():
        points = ', '.join(f'{p["ticks"]}: {p["recoverable_deg"]:.3f}' for p in entry['points'])
        loss = entry.get('loss_per_tick_pct')
        print(f'delay {name} (ticks: deg): {points}'
              + ('' if loss is None else f'; {loss:.1f} % of the figure per tick'))
    for quantity, points in report.get('design', {}).items():
        print(f'design {quantity}: ' + ', '.join(
            f'{p["value"]:g} -> {p["physical_limit_deg"]:.3f}' for p in points))
    ros = report.get('ros_loop')
    if ros:
        for sensing in SENSING_MODES:
            if sensing in ros:
                e = ros[sensing]
                print(f'ROS loop (lockstep) {ros["strategy"]}/{sensing}: '
                      f'{e["recoverable_deg"]:.4f} deg ({_pct(e["fraction_of_limit"])} of the '
                      f'limit; not at {e["bracket_deg"][1]:.4f})')
    for path in report.get('figures', []):
        print(f'figure: {path}')


def run(args) -> int:
    """Compute and print the report of the parsed arguments."""
    model = ModelSpec.of(args.preset, **dict(args.set or []))
    sections = list(recoverability.DEFAULT_SECTIONS)
    if args.plot is not None:
        sections += ['regions', 'design']
    settings = recoverability.Settings(
        model=model, voltage_limit_v=args.voltage_limit, sections=tuple(sections),
        strategies=args.strategies,
        resolution_deg=1e-3 if args.quick else recoverability.RESOLUTION_DEG,
        coarse_resolution_deg=0.05 if args.quick else recoverability.COARSE_RESOLUTION_DEG,
        region_rows=5 if args.quick else recoverability.REGION_ROWS)
    tasks = recoverability.plan(settings)
    with make_executor(args.workers if args.scheduler is None else None,
                       args.scheduler) as executor:
        print(f'recoverable: {len(tasks)} bisections on {executor.description}',
              file=sys.stderr)
        computed = recoverability.compute(tasks, executor)
    report = recoverability.report(settings, computed)
    if args.ros_loop:
        if args.ros_strategy not in report['strategies']:
            raise ValueError(f'--ros-strategy {args.ros_strategy} is not among --strategies')
        log_dir = Path(args.ros_logs or tempfile.mkdtemp(prefix='rwbike-recoverable-'))
        with _stdout_to_stderr():
            report['ros_loop'] = recover_ros.ros_section(
                report, args.ros_strategy, SENSING_MODES, log_dir,
                progress=lambda text: print(text, file=sys.stderr))
        report['ros_loop']['logs'] = str(log_dir)
    if args.plot is not None:
        report['figures'] = [str(p) for p in recoverability_plots.draw(report, args.plot)]
    if args.json:
        print_json(report)
    else:
        print_text(report)
    if report['lost']:
        raise CommandError(f'{len(report["lost"])} bisections were lost: '
                           f'{report["lost"]}', code=1)
    return 0


def register(subparsers) -> None:
    """Add ``rwbike recoverable`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'recoverable', help='how far the bike can recover, and each strategy',
        description='The physical limit from rest (a rest problem over a long horizon, '
                    'bisected), each strategy\'s recoverable tilt in the offline closed loop '
                    '(ideal and IMU sensing), the cost of input delay; with --plot also the '
                    'regions of attraction and the design view, with --ros-loop the ROS '
                    'loop in lockstep (docs/recoverability.md).')
    arguments.add_preset(parser)
    parser.add_argument('--voltage-limit', type=arguments.positive_float, default=12.0,
                        help='supply voltage: |V| <= this (V, default: %(default)s)')
    parser.add_argument('--set', type=_override, action='append', metavar='NAME=VALUE',
                        help='change a model parameter, e.g. --set gear_ratio=30 '
                             '(repeatable; the names of rwbike_plant.model.BikeParameters)')
    parser.add_argument('--strategies', type=_strategies, default=STRATEGIES,
                        metavar='S[,S...]', help='strategies (default: lqr,lmpc,nmpc)')
    parser.add_argument('--plot', metavar='DIR', default=None,
                        help='also compute the regions of attraction and the design view, '
                             'and draw every figure into DIR')
    parser.add_argument('--ros-loop', action='store_true',
                        help='also measure the ROS loop in lockstep (ideal and imu sensing; '
                             'uses ROS_DOMAIN_ID; about a minute per sensing)')
    parser.add_argument('--ros-strategy', choices=STRATEGIES, default='lqr',
                        help='strategy of the ROS loop (default: %(default)s)')
    parser.add_argument('--ros-logs', metavar='DIR', default=None,
                        help='where the ROS runs\' process logs go (default: a temporary '
                             'folder)')
    add_executor_options(parser, 1, 'bisections')
    parser.add_argument('--quick', action='store_true',
                        help='coarser bisections (1e-3 deg) and fewer region rows')
    arguments.add_json(parser)
    parser.set_defaults(func=run)
