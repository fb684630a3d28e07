"""``rwbike simulate``: one offline closed-loop run, with the paper's criteria.

The run is :func:`rwbike_control.closed_loop.simulate`: nonlinear plant (RK4, 1 ms), the
strategy at 100 Hz with its command held (zero-order hold) and saturated to ±12 V, from
``[tilt, 0, 0, 0]``. With ``--sensing imu`` it is
:func:`rwbike_control.sensed_loop.simulate_sensed` instead: the strategy sees a tilt
estimator's output (``--estimator``) fed by the simulated IMU (the plant node's noise, bias
and mount height; ``--seed``) and the encoder, after the bike was held still for ``--hold``
seconds; the criteria are those of the true tilt, and the estimator's error is reported.
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np

from rwbike_bringup.commands import _args
from rwbike_bringup.errors import CommandError
from rwbike_bringup.output import format_table, print_json
from rwbike_control import closed_loop, sensed_loop
from rwbike_control.sensing import SENSING_MODES
from rwbike_control.strategies import (
    LMPC_SOLVERS,
    NMPC_SOLVERS,
    SOLVERS,
    STRATEGIES,
    StrategyConfig,
    check_solver,
    make_strategy,
)
from rwbike_control.strategies.base import PAPER_HORIZON, PAPER_VOLTAGE_LIMIT_V
from rwbike_imu.estimators import ESTIMATORS
from rwbike_msgs_py.timing import CONTROL_PERIOD_S

#: Longest run the command accepts (s): a guard against typing 3000 for 3.
MAX_DURATION_S = 600.0
#: RK4 step of the plant (s).
PHYSICS_STEP_S = 0.001


def _duration(text: str) -> float:
    value = _args.positive_float(text)
    if value > MAX_DURATION_S:
        raise argparse.ArgumentTypeError(
            f'must be at most {MAX_DURATION_S:g} s, got {text!r}')
    return value


def run_simulation(strategy: str, tilt_deg: float, duration_s: float, preset: str = 'paper',
                   horizon: int = PAPER_HORIZON, solver: str | None = None,
                   sensing: str = 'ideal', estimator: str = 'kalman', seed: int = 0,
                   hold_s: float = sensed_loop.DEFAULT_HOLD_S):
    """Build the strategy and run the closed loop.

    Parameters
    ----------
    strategy : {'lqr', 'lmpc', 'nmpc'}
    tilt_deg : float
        Initial tilt (deg).
    duration_s : float
        Length of the run (s).
    preset : str
        Model preset, for the design and the plant.
    horizon : int
        MPC horizon N (ignored by LQR).
    solver : str or None
        The MPC's solver (:data:`rwbike_control.strategies.SOLVERS`); ``None`` is the
        strategy's default.
    sensing : {'ideal', 'imu'}
        The true state, or the estimator's with the simulated sensors.
    estimator : str
        Tilt estimator for imu sensing (:data:`rwbike_imu.estimators.ESTIMATORS`).
    seed : int
        Seed of the sensor noise (imu sensing).
    hold_s : float
        How long the bike is held before release (imu sensing, s).

    Returns
    -------
    rwbike_control.closed_loop.Trajectory or rwbike_control.sensed_loop.SensedRun
        The trajectory (ideal sensing) or the sensed run, whose ``trajectory`` is the true
        one (imu sensing).
    """
    config = StrategyConfig(preset=preset, horizon=horizon, dt_s=CONTROL_PERIOD_S,
                            voltage_limit_v=PAPER_VOLTAGE_LIMIT_V)
    options = {} if solver is None else {'solver': solver}
    controller = make_strategy(strategy, config, **options)
    x0 = closed_loop.initial_state(tilt_deg)
    timing = dict(duration_s=duration_s, params=config.params, control_period_s=CONTROL_PERIOD_S,
                  physics_step_s=PHYSICS_STEP_S, voltage_limit_v=PAPER_VOLTAGE_LIMIT_V)
    if sensing == 'ideal':
        return closed_loop.simulate(controller, x0, **timing)
    return sensed_loop.simulate_sensed(
        controller, x0, sensing=sensing, estimator=estimator,
        sensor_setup=sensed_loop.SensorSetup(noise_seed=seed), hold_s=hold_s, **timing)


def estimate_summary(run) -> dict:
    """The estimator's error over a sensed run (rad), for the report."""
    error = run.tilt_error_rad[run.t_estimate_s >= 0]
    end = run.t_estimate_s[-1]
    return {
        'estimator': run.estimator,
        'hold_s': run.hold_s,
        'mean_error_0_0.5s_rad': run.mean_tilt_error_rad(0.0, min(0.5, end)),
        'mean_error_1_3s_rad': (run.mean_tilt_error_rad(1.0, 3.0) if end >= 1.0 else None),
        'mean_abs_error_rad': float(np.mean(np.abs(error))),
        'max_abs_error_rad': float(np.max(np.abs(error))),
        'gyro_bias_estimate_at_release_rad_s': float(
            run.gyro_bias_estimate_rad_s[np.flatnonzero(run.t_estimate_s >= 0)[0]]),
        'gyro_bias_estimate_at_end_rad_s': float(run.gyro_bias_estimate_rad_s[-1]),
        'rejected_samples': run.rejected_samples,
    }


def summary(trajectory, args, sensed=None) -> dict:
    """What ``rwbike simulate`` reports about a run (plain numbers)."""
    failures = int((~trajectory.success).sum())
    return {
        'strategy': args.strategy,
        'sensing': args.sensing,
        'estimate': None if sensed is None else estimate_summary(sensed),
        'preset': args.preset,
        'tilt_deg': args.tilt_deg,
        'duration_s': float(trajectory.t[-1]),
        'horizon': args.horizon if args.strategy != 'lqr' else None,
        'solver': args.solver,
        'criteria': trajectory.criteria().as_dict(),
        'max_abs_voltage_v': trajectory.max_abs_voltage(),
        'max_abs_tilt_rad': float(np.max(np.abs(trajectory.tilt))),
        'fell': bool(np.max(np.abs(trajectory.tilt)) >= math.pi / 2),
        'voltage_limit_v': PAPER_VOLTAGE_LIMIT_V,
        'control_ticks': int(trajectory.t_control.size),
        'solver_failures': failures,
        'median_solve_time_s': trajectory.median_solve_time_s(),
        'final_state': trajectory.x[-1],
        'csv': args.csv,
    }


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
    result = run_simulation(args.strategy, args.tilt_deg, args.duration, args.preset,
                            args.horizon, args.solver, args.sensing, args.estimator or 'kalman',
                            args.seed or 0, sensed_loop.DEFAULT_HOLD_S if args.hold is None
                            else args.hold)
    sensed = None if args.sensing == 'ideal' else result
    trajectory = result if sensed is None else sensed.trajectory
    if args.csv is not None:
        try:
            trajectory.to_csv(args.csv)
        except OSError as exc:
            raise CommandError(f'cannot write --csv {args.csv!r}: {exc.strerror}') from None
    info = summary(trajectory, args, sensed)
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
    parser.add_argument('--tilt-deg', type=_args.tilt_deg, default=1.0,
                        help='initial tilt, degrees (default: %(default)s)')
    parser.add_argument('--duration', type=_duration, default=3.0,
                        help='length of the run, s (default: %(default)s)')
    _args.add_preset(parser)
    parser.add_argument('--horizon', type=_args.horizon, default=PAPER_HORIZON,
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
    parser.add_argument('--seed', type=_args.seed, default=None, action=_ImuOption,
                        help='seed of the sensor noise (imu sensing; default: 0, the plant '
                             'node\'s)')
    parser.add_argument('--hold', type=_args.nonnegative_float, default=None,
                        action=_ImuOption, metavar='S',
                        help='seconds the bike is held still before release (imu sensing; '
                             f'default: {sensed_loop.DEFAULT_HOLD_S:g})')
    parser.add_argument('--csv', metavar='FILE', default=None,
                        help='write the trajectory (1 ms samples) to FILE')
    parser.add_argument('--force', action='store_true',
                        help='overwrite the --csv file if it exists')
    _args.add_json(parser)
    parser.set_defaults(func=run, imu_options=set())
