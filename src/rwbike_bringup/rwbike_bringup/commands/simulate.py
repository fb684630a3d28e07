"""``rwbike simulate``: one offline closed-loop run, with the paper's criteria.

The run is :func:`rwbike_control.closed_loop.simulate`: nonlinear plant (RK4, 1 ms), the
strategy at 100 Hz with its command held (zero-order hold) and saturated to ±12 V, from
``[tilt, 0, 0, 0]``.
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np

from rwbike_bringup.commands import _args
from rwbike_bringup.errors import CommandError
from rwbike_bringup.output import format_table, print_json
from rwbike_control import closed_loop
from rwbike_control.strategies import (
    LMPC_SOLVERS,
    NMPC_SOLVERS,
    SOLVERS,
    STRATEGIES,
    StrategyConfig,
    check_solver,
    make_strategy,
)
from rwbike_control.strategies.base import PAPER_DT_S, PAPER_HORIZON, PAPER_VOLTAGE_LIMIT_V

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
                   horizon: int = PAPER_HORIZON, solver: str | None = None):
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

    Returns
    -------
    rwbike_control.closed_loop.Trajectory
    """
    config = StrategyConfig(preset=preset, horizon=horizon, dt_s=PAPER_DT_S,
                            voltage_limit_v=PAPER_VOLTAGE_LIMIT_V)
    options = {} if solver is None else {'solver': solver}
    controller = make_strategy(strategy, config, **options)
    return closed_loop.simulate(
        controller, closed_loop.initial_state(tilt_deg), duration_s=duration_s,
        params=config.params, control_period_s=PAPER_DT_S, physics_step_s=PHYSICS_STEP_S,
        voltage_limit_v=PAPER_VOLTAGE_LIMIT_V)


def summary(trajectory, args) -> dict:
    """What ``rwbike simulate`` reports about a run (plain numbers)."""
    failures = int((~trajectory.success).sum())
    return {
        'strategy': args.strategy,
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
    if args.csv is not None:
        _check_csv_target(args.csv, args.force)
    trajectory = run_simulation(args.strategy, args.tilt_deg, args.duration, args.preset,
                                args.horizon, args.solver)
    if args.csv is not None:
        try:
            trajectory.to_csv(args.csv)
        except OSError as exc:
            raise CommandError(f'cannot write --csv {args.csv!r}: {exc.strerror}') from None
    info = summary(trajectory, args)
    if args.json:
        print_json(info)
        return 0
    c = info['criteria']
    settle = c['settling_time_s']
    settle_text = f'{settle:.3f}' if settle != float('inf') else 'not settled'
    extra = '' if args.strategy == 'lqr' else f', N = {args.horizon}'
    print(f'{args.strategy} from {args.tilt_deg:g} deg, {info["duration_s"]:g} s, preset '
          f'{args.preset}{extra} (nonlinear plant, 100 Hz ZOH, +-12 V)')
    print(format_table(['criterion', 'value'], [
        ['MAE (rad)', f'{c["mae_rad"]:.5f}'],
        ['max overshoot (rad)', f'{c["max_overshoot_rad"]:.5f}'],
        ['settling time (s)', settle_text],
        ['max |V| (V)', f'{info["max_abs_voltage_v"]:.3f}'],
        ['solver failures', f'{info["solver_failures"]} of {info["control_ticks"]}'],
        ['median solve (ms)', f'{1e3 * info["median_solve_time_s"]:.3f}'],
    ]))
    if info['fell']:
        print(f'the bike fell: |tilt| reached {info["max_abs_tilt_rad"]:.3f} rad (> pi/2)')
    if args.csv is not None:
        print(f'trajectory written to {args.csv}')
    return 0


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
    parser.add_argument('--csv', metavar='FILE', default=None,
                        help='write the trajectory (1 ms samples) to FILE')
    parser.add_argument('--force', action='store_true',
                        help='overwrite the --csv file if it exists')
    _args.add_json(parser)
    parser.set_defaults(func=run)
