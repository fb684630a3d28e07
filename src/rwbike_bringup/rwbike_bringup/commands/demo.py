"""``rwbike demo`` (``make demo``): the paper's study over ROS 2, with bags and a report.

Runs LQR, LMPC and NMPC from 1°, 2° and 3° with ideal sensing (the paper's assumption) and
with IMU sensing (the robot's), each run as the real loop in lockstep with the recorder,
one bag per run under ``<out>/<name>/``; then analyses the bags and writes
``report.md`` (the paper's Tables 2 and 3 beside this project's values, the runs, the
figures, the environment) and ``results.json``. The study is :mod:`rwbike_bringup.study`;
this module parses the arguments and prints.

Exit code 0 when every run gave a complete bag and every required entry with ideal sensing
is within 10 % of the paper; 1 otherwise (the failed runs are reported with their logs).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from rwbike_bringup import arguments, reproduction
from rwbike_bringup.study import results, runner, spec
from rwbike_control.sensing import SENSING_MODES
from rwbike_control.strategies import STRATEGIES

#: What ``--reference-bags`` runs: the reference bags kept in ``bags/`` (ideal sensing,
#: only the topics the analysis reads, no figures).
REFERENCE = {'name': 'reference', 'out': 'bags', 'sensing': ('ideal',), 'topics': 'analysis',
             'figures': False, 'keep_logs': False}


def _choices(allowed):
    def parse(text: str) -> tuple[str, ...]:
        values = tuple(v.strip() for v in text.split(',') if v.strip())
        bad = [v for v in values if v not in allowed]
        if not values or bad:
            raise argparse.ArgumentTypeError(
                f'must be a comma-separated list of {", ".join(allowed)}, got {text!r}')
        if len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f'lists an entry twice: {text!r}')
        return values
    return parse


def _tilts(text: str) -> tuple[float, ...]:
    values = tuple(arguments.tilt_deg(v.strip()) for v in text.split(',') if v.strip())
    if not values:
        raise argparse.ArgumentTypeError(f'must be a comma-separated list of tilts (deg), '
                                         f'got {text!r}')
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f'lists a tilt twice: {text!r}')
    return values


def _domain_default() -> int:
    text = os.environ.get('ROS_DOMAIN_ID', '')
    return int(text) if text.isdigit() else spec.DEFAULT_DOMAIN_ID


def settings_from(args) -> tuple[list[spec.RunSpec], spec.StudySettings]:
    """The runs and settings the parsed arguments ask for (``--reference-bags`` applied)."""
    name, out, sensing = args.name, args.out, args.sensing
    topics, figures, keep_logs = args.topics, not args.no_figures, True
    if args.reference_bags:
        name = name if args.name_given else REFERENCE['name']
        out = out if args.out_given else REFERENCE['out']
        sensing = sensing if args.sensing_given else REFERENCE['sensing']
        topics = topics if args.topics_given else REFERENCE['topics']
        figures = figures and REFERENCE['figures']
        keep_logs = REFERENCE['keep_logs']
    runs = spec.study_runs(args.strategies, args.tilts, sensing, args.duration)
    settings = spec.StudySettings(
        name=name, out=Path(out), jobs=args.jobs, domain_id=args.domain_id, topics=topics,
        retries=args.retries, run_timeout_s=args.run_timeout, figures=figures,
        offline=not args.no_offline, keep_logs=keep_logs)
    return runs, settings


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt()


def run(args) -> int:
    """``rwbike demo``: run the study, print the tables and where the report is."""
    runs, settings = settings_from(args)
    print(f'rwbike demo: {len(runs)} runs ({", ".join(args.strategies)} x '
          f'{", ".join(f"{t:g}" for t in args.tilts)} deg x '
          f'{", ".join(sorted({r.sensing for r in runs}))} sensing, {args.duration:g} s '
          f'each), {settings.jobs} at a time, into {settings.folder}', file=sys.stderr,
          flush=True)
    # SIGTERM stops the study like Ctrl-C: every process of the runs is stopped by pid.
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        result = runner.run_study(runs, settings, runner.Progress(len(runs)))
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(results.summary_text(result))
    print(f'report: {result.report_path}')
    print(f'results: {result.report_path.with_name("results.json")}')
    code = 0
    if result.failed:
        print(f'rwbike demo: {len(result.failed)} of {len(result.runs)} runs failed: '
              + ', '.join(r.spec.name for r in result.failed)
              + f' (logs in {settings.folder / "logs"}, tails in the report)',
              file=sys.stderr)
        code = 1
    if not result.required_ok:
        print('rwbike demo: with ideal sensing some required entries are outside '
              f'{reproduction.TOLERANCE_PCT:g} % of the paper (FAIL in the tables)',
              file=sys.stderr)
        code = 1
    print(f'rwbike demo: {len(result.runs)} runs in {result.wall_s:.0f} s', file=sys.stderr)
    return code


class _Given(argparse.Action):
    """Store the value and remember that it was given (``--reference-bags`` defaults)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        setattr(namespace, f'{self.dest}_given', True)


def register(subparsers) -> None:
    """Add ``rwbike demo`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'demo', help='the paper\'s study over ROS 2: bags, tables, figures, report',
        description='Run every strategy from every initial tilt with ideal and with IMU '
                    'sensing as the real ROS 2 loop in lockstep, recording one MCAP bag per '
                    'run; then write <out>/<name>/report.md: the paper\'s Tables 2 and 3 '
                    'beside the values computed from the bags (and the offline closed '
                    'loop), every run, the figures (as the paper\'s Figs. 6-11) and the '
                    'environment. Exit code 1 if a run failed or a required entry with '
                    'ideal sensing is outside 10 %% of the paper.')
    parser.add_argument('--name', action=_Given, default='study',
                        help='folder of the study under --out (default: %(default)s; an '
                             'earlier study of that name is replaced)')
    parser.add_argument('--out', action=_Given, default='runs',
                        help='where the study folder goes (default: %(default)s)')
    parser.add_argument('--strategies', type=_choices(STRATEGIES), default=STRATEGIES,
                        metavar='S,...', help='strategies (default: lqr,lmpc,nmpc)')
    parser.add_argument('--tilts', type=_tilts, default=spec.PAPER_TILTS_DEG,
                        metavar='DEG,...', help='initial tilts in degrees (default: 1,2,3)')
    parser.add_argument('--sensing', action=_Given, type=_choices(SENSING_MODES),
                        default=spec.SENSINGS, metavar='S,...',
                        help='ideal (the true state, the paper\'s assumption) and/or imu '
                             '(IMU + filter + encoder) (default: ideal,imu)')
    parser.add_argument('--duration', type=arguments.positive_float,
                        default=spec.DEFAULT_DURATION_S, metavar='S',
                        help='simulated seconds per run (default: %(default)s)')
    parser.add_argument('--jobs', type=arguments.positive_int, default=2, metavar='N',
                        help='runs at a time, each in its own ROS domain (default: '
                             '%(default)s)')
    parser.add_argument('--domain-id', type=arguments.nonnegative_int, default=_domain_default(),
                        metavar='N', help='first ROS domain id; the runs use N..N+jobs-1 '
                                          '(default: $ROS_DOMAIN_ID, else 60)')
    parser.add_argument('--topics', action=_Given, choices=sorted(spec.TOPIC_SETS),
                        default='full', help='what to record: every stream of the contract, '
                                             'or only what the analysis reads (default: '
                                             '%(default)s)')
    parser.add_argument('--retries', type=arguments.nonnegative_int, default=2, metavar='N',
                        help='run a failed run again up to N times (default: %(default)s)')
    parser.add_argument('--run-timeout', type=arguments.positive_float,
                        default=spec.DEFAULT_RUN_TIMEOUT_S, metavar='S',
                        help='wall-clock limit of one run, s (default: %(default)s)')
    parser.add_argument('--no-figures', action='store_true', help='do not draw the figures')
    parser.add_argument('--no-offline', action='store_true',
                        help='leave out the offline closed loop column')
    parser.add_argument('--reference-bags', action='store_true',
                        help='write the reference bags kept in the repository: --name '
                             'reference --out bags --sensing ideal --topics analysis, no '
                             'figures, logs of failed runs only (options given explicitly '
                             'win)')
    parser.set_defaults(func=run, name_given=False, out_given=False, sensing_given=False,
                        topics_given=False)
