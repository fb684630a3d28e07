"""``rwbike simulate``: one offline closed-loop run, with the paper's criteria.

The run and its summary are :mod:`rwbike_bringup.simulation` (what is simulated is said
there); this module parses the arguments, writes ``--csv`` and prints.

docs/reproduction.md (one run), docs/estimation.md (imu sensing).
"""

from __future__ import annotations

import argparse
import os

from rwbike_bringup import arguments, simulation
from rwbike_bringup.errors import CommandError
from rwbike_bringup.output import format_table, print_json
from rwbike_control import sensed_loop
from rwbike_control.sensing import SENSING_MODES
from rwbike_control.strategies import (
    LMPC_SOLVERS,
    NMPC_SOLVERS,
    SOLVERS,
    STRATEGIES,
    check_solver,
)
from rwbike_control.strategies.base import PAPER_HORIZON
from rwbike_imu.estimators import ESTIMATORS

#: Longest run the command accepts (s): a guard against typing 3000 for 3.
MAX_DURATION_S = 600.0


def _duration(text: str) -> float:
    value = arguments.positive_float(text)
    if value > MAX_DURATION_S:
        raise argparse.ArgumentTypeError(
            f'must be at most {MAX_DURATION_S:g} s, got {text!r}')
    return value


def _check_csv_target(path: str, force: bool) -> None:
    if os.path.isdir(path):
        raise CommandError(f'--csv {path!r} is a directory; give a file name', 2)
    if os.path.exists(path) and not force:
        raise CommandError(f'--csv {path!r} exists; pass --force to overwrite it', 2)
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise CommandError(f'--csv {path!r}: directory {parent!r} does not exist', 2)


def run(args) -> int:
    """Run the simulation described by the parsed arguments and print its summary."""
    if args.solver is not None:
        if args.strategy not in SOLVERS:
            raise ValueError(f'--solver {args.solver} applies to --strategy '
                             f'{" or ".join(SOLVERS)} only, not to {args.strategy!r}')
        check_solver(args.strategy, args.solver)
    if args.sensing == 'ideal' and args.imu_options:
        raise ValueError(f'{", ".join(sorted(args.imu_options))} appl'
                         f'{"ies" if len(args.imu_options) == 1 else "y"} to --sensing imu only')
    if args.csv is not None:
        _check_csv_target(args.csv, args.force)
    result = simulation.run_simulation(args.strategy, args.tilt_deg, args.duration, args.preset,
                                       args.horizon, args.solver, args.sensing,
                                       args.estimator or 'kalman', args.seed or 0,
                                       sensed_loop.DEFAULT_HOLD_S if args.hold is None
                                       else args.hold)
    sensed = None if args.sensing == 'ideal' else result
    trajectory = result if sensed is None else sensed.trajectory
    if args.csv is not None:
        try:
            trajectory.to_csv(args.csv)
        except OSError as exc:
            raise CommandError(f'cannot write --csv {args.csv!r}: {exc.strerror}') from None
    info = simulation.summary(trajectory, args.strategy, args.sensing, args.preset,
                              args.tilt_deg, args.horizon, args.solver, sensed)
    info['csv'] = args.csv
    if args.json:
        print_json(info)
        return 0
    c = info['criteria']
    settle = c['settling_time_s']
    settle_text = f'{settle:.3f}' if settle != float('inf') else 'not settled'
    extra = '' if args.strategy == 'lqr' else f', N = {args.horizon}'
    sensing = ('ideal sensing' if sensed is None else
               f'imu sensing, {sensed.estimator} estimator, held {sensed.hold_s:g} s')
    print(f'{args.strategy} from {args.tilt_deg:g} deg, {info["duration_s"]:g} s, preset '
          f'{args.preset}{extra} (nonlinear plant, 100 Hz ZOH, +-12 V, {sensing})')
    print(format_table(['criterion', 'value'], [
        ['MAE (rad)', f'{c["mae_rad"]:.5f}'],
        ['max overshoot (rad)', f'{c["max_overshoot_rad"]:.5f}'],
        ['settling time (s)', settle_text],
        ['max |V| (V)', f'{info["max_abs_voltage_v"]:.3f}'],
        ['solver failures', f'{info["solver_failures"]} of {info["control_ticks"]}'],
        ['median solve (ms)', f'{1e3 * info["median_solve_time_s"]:.3f}'],
    ]))
    if sensed is not None:
        e = info['estimate']
        late = e['mean_error_1_3s_rad']
        print(format_table(['estimator error (estimate - truth)', 'value'], [
            ['mean 0-0.5 s (rad)', f'{e["mean_error_0_0.5s_rad"]:+.5f}'],
            ['mean 1-3 s (rad)', 'n/a' if late is None else f'{late:+.5f}'],
            ['mean |error| (rad)', f'{e["mean_abs_error_rad"]:.5f}'],
            ['gyro bias at release / end (rad/s)',
             f'{e["gyro_bias_estimate_at_release_rad_s"]:.5f} / '
             f'{e["gyro_bias_estimate_at_end_rad_s"]:.5f}'],
        ]))
    if info['fell']:
        print(f'the bike fell: |tilt| reached {info["max_abs_tilt_rad"]:.3f} rad (> pi/2)')
    if args.csv is not None:
        print(f'trajectory written to {args.csv}')
    return 0


class _ImuOption(argparse.Action):
    """Stores the value and notes that an option of imu sensing was given."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        namespace.imu_options = getattr(namespace, 'imu_options', set()) | {option_string}


def register(subparsers) -> None:
    """Add ``rwbike simulate`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'simulate', help='one offline closed-loop run and its criteria',
        description='Simulate the closed loop offline: nonlinear plant, the strategy at '
                    '100 Hz with zero-order hold, +-12 V saturation; print the paper\'s '
                    'criteria (MAE, maximum overshoot, settling time) and the largest |V|.')
    parser.add_argument('--strategy', choices=STRATEGIES, default='lqr',
                        help='control strategy (default: %(default)s)')
    parser.add_argument('--tilt-deg', type=arguments.tilt_deg, default=1.0,
                        help='initial tilt, degrees (default: %(default)s)')
    parser.add_argument('--duration', type=_duration, default=3.0,
                        help='length of the run, s (default: %(default)s)')
    arguments.add_preset(parser)
    parser.add_argument('--horizon', type=arguments.horizon, default=PAPER_HORIZON,
                        help='MPC prediction horizon N (default: %(default)s)')
    parser.add_argument('--solver', choices=sorted(set(LMPC_SOLVERS) | set(NMPC_SOLVERS)),
                        default=None,
                        help=f'the MPC\'s solver: lmpc {", ".join(LMPC_SOLVERS)}; nmpc '
                             f'{", ".join(NMPC_SOLVERS)} (default: the strategy\'s)')
    parser.add_argument('--sensing', choices=SENSING_MODES[::-1], default='ideal',
                        help='what the strategy sees: the true state, or a tilt estimator fed '
                             'by the simulated IMU and the encoder (default: %(default)s)')
    parser.add_argument('--estimator', choices=ESTIMATORS, default=None,
                        action=_ImuOption, help='tilt estimator (imu sensing; default: kalman)')
    parser.add_argument('--seed', type=arguments.seed, default=None, action=_ImuOption,
                        help='seed of the sensor noise (imu sensing; default: 0, the plant '
                             'node\'s)')
    parser.add_argument('--hold', type=arguments.nonnegative_float, default=None,
                        action=_ImuOption, metavar='S',
                        help='seconds the bike is held still before release (imu sensing; '
                             f'default: {sensed_loop.DEFAULT_HOLD_S:g})')
    parser.add_argument('--csv', metavar='FILE', default=None,
                        help='write the trajectory (1 ms samples) to FILE')
    parser.add_argument('--force', action='store_true',
                        help='overwrite the --csv file if it exists')
    arguments.add_json(parser)
    parser.set_defaults(func=run, imu_options=set())
