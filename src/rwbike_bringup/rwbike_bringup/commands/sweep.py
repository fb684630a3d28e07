"""``rwbike sweep CONFIG``: a grid or Monte-Carlo study of the offline closed loop.

``CONFIG`` is a YAML file or the name of a bundled example (``robustness``). The cases run
on local worker processes (``--workers N``, default: one per CPU) or on a Dask cluster
(``--scheduler tcp://host:port``); ``--out DIR`` gets ``results.csv`` and the figures
(:mod:`rwbike_bringup.sweep`). Exit code 0 when every case has its row, 1 when some were
lost (they are listed; ``--resume`` runs just those), 2 for bad input.

docs/recoverability.md (Sweeps).
"""

from __future__ import annotations

import argparse
import sys

from rwbike_bringup.errors import CommandError
from rwbike_bringup.output import print_json
from rwbike_bringup.sweep.config import case_count, load
from rwbike_bringup.sweep.executor import check_scheduler_address, make_executor
from rwbike_bringup.sweep.progress import format_duration
from rwbike_bringup.sweep.runner import run_sweep
from rwbike_bringup.sweep.table import LOST_FILE, RESULTS_FILE

#: Lost cases listed one by one in the message (the rest are in lost.json).
LOST_SHOWN = 10


def workers_arg(text: str) -> int:
    """``--workers``: an integer from 1 to 256."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1 or value > 256:
        raise argparse.ArgumentTypeError(f'must be an integer from 1 to 256, got {text!r}')
    return value


def scheduler_arg(text: str) -> str:
    """``--scheduler``: a Dask scheduler address (``tcp://host:port``)."""
    try:
        return check_scheduler_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_executor_options(parser, workers_default: int | None, what: str) -> None:
    """``--workers N`` or ``--scheduler tcp://HOST:PORT`` (one of them): where ``what`` runs."""
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--workers', type=workers_arg, default=workers_default,
                       help=f'local worker processes for the {what} (default: '
                            f'{workers_default or "one per CPU"})')
    where.add_argument('--scheduler', type=scheduler_arg, default=None,
                       metavar='tcp://HOST:PORT',
                       help=f'run the {what} on the Dask cluster of this scheduler instead')


def run(args) -> int:
    """Run the sweep of the parsed arguments."""
    config = load(args.config)
    total = case_count(config)
    if args.dry_run:
        print(f'sweep {config.name}: {total} cases ({config.mode}, strategies '
              f'{", ".join(config.strategies)}, sensing {", ".join(config.sensing)})')
        return 0
    if args.out is None:
        raise ValueError('--out DIR is needed (where results.csv and the figures go)')
    with make_executor(args.workers, args.scheduler) as executor:
        print(f'sweep {config.name}: {total} cases on {executor.description}, into '
              f'{args.out}', file=sys.stderr)
        result = run_sweep(config, args.out, executor, resume=args.resume,
                           plot=not args.no_plots)
    summary = {'name': config.name, 'folder': str(result.folder), 'cases': result.cases,
               'ran': result.ran, 'skipped': result.skipped, 'lost': len(result.lost),
               'wall_s': result.wall_s, 'executor': result.executor,
               'results': str(result.folder / RESULTS_FILE),
               'figures': [str(p) for p in result.figures]}
    if args.json:
        print_json(summary)
    else:
        print(f'{result.ran} cases run, {result.skipped} already done, {len(result.lost)} '
              f'lost, in {format_duration(result.wall_s)}: {summary["results"]}')
    if result.lost:
        shown = sorted(result.lost.items())[:LOST_SHOWN]
        lines = '\n'.join(f'  case {i}: {reason}' for i, reason in shown)
        more = len(result.lost) - len(shown)
        raise CommandError(
            f'{len(result.lost)} of {result.cases} cases were lost:\n{lines}'
            + (f'\n  ... and {more} more' if more > 0 else '')
            + f'\n(all in {result.folder / LOST_FILE}); `rwbike sweep {args.config} --out '
              f'{args.out} --resume` runs just those', code=1)
    return 0


def register(subparsers) -> None:
    """Add ``rwbike sweep`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'sweep', help='grid or Monte-Carlo study of the offline closed loop (local or Dask)',
        description='Run a sweep of the offline closed loop over initial states, strategies, '
                    'sensing, delay and model errors (docs/recoverability.md), on local '
                    'processes or a Dask cluster, into results.csv and figures.')
    parser.add_argument('config', help='a sweep YAML file, or a bundled example name '
                                       '(robustness)')
    parser.add_argument('--out', default=None, metavar='DIR',
                        help='folder of the results (new or empty; or the same with --resume)')
    add_executor_options(parser, None, 'cases')
    parser.add_argument('--resume', action='store_true',
                        help='continue the sweep in --out: run only the cases it lacks')
    parser.add_argument('--no-plots', action='store_true', help='write results.csv only')
    parser.add_argument('--dry-run', action='store_true',
                        help='check the configuration and print the number of cases')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')
    parser.set_defaults(func=run)
