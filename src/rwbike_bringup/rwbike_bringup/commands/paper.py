"""``rwbike paper``: the reproduction of the paper's Tables 2 and 3.

For each strategy and initial tilt (1°, 3°) this project's criteria beside the paper's,
with the difference in %, marking the differences above the tolerance (10 %) and whether
the entry is required. Exit code 1 when a required entry is outside the tolerance.

The computation is :func:`rwbike_bringup.reproduction.reproduce`; docs/reproduction.md
(Tables 2 and 3).
"""

from __future__ import annotations

import math
import sys

from rwbike_bringup import arguments, reproduction
from rwbike_bringup.output import format_table, print_json
from rwbike_control.strategies import STRATEGIES
from rwbike_control.strategies.solvers import (
    DEFAULT_LMPC_SOLVER,
    DEFAULT_NMPC_SOLVER,
    LMPC_SOLVER_HELP,
    LMPC_SOLVERS,
    NMPC_SOLVER_HELP,
    NMPC_SOLVERS,
)
from rwbike_plant.model import DISCRETISATIONS, PRESETS


def _value_text(criterion: str, value: float) -> str:
    if not math.isfinite(value):
        return 'not settled' if criterion == 'settling_time_s' else str(value)
    return f'{value:.3f}' if criterion == 'settling_time_s' else f'{value:.5f}'


def _diff_text(diff: float) -> str:
    return f'{diff:+.1f}' if math.isfinite(diff) else str(diff)


def table_text(result: reproduction.Reproduction) -> str:
    """The reproduction as a plain-text table, one row per table entry."""
    rows = []
    for r in result.rows:
        if r.exceeds_tolerance:
            mark = 'FAIL' if r.required else 'over (not required)'
        else:
            mark = 'ok'
        rows.append([f'{r.tilt_deg:g}', r.strategy, r.criterion,
                     _value_text(r.criterion, r.value), _value_text(r.criterion, r.paper_value),
                     _diff_text(r.difference_pct), 'yes' if r.required else 'no', mark])
    headers = ['tilt_deg', 'strategy', 'criterion', 'this project', 'paper', 'diff %',
               'required', f'within {reproduction.TOLERANCE_PCT:g} %']
    return format_table(headers, rows)


def runs_text(result: reproduction.Reproduction) -> str:
    """The largest |V| and |tilt| of each run (the paper's 1° case stays below the limit)."""
    rows = [[f'{run.tilt_deg:g}', run.strategy, f'{run.max_abs_voltage_v:.3f}',
             f'{run.max_abs_tilt_rad:.5f}' + (' (fell)' if run.max_abs_tilt_rad > math.pi / 2
                                              else '')]
            for run in result.runs]
    return format_table(['tilt_deg', 'strategy', 'max |V| (V)', 'max |tilt| (rad)'], rows)


def run_paper(args) -> reproduction.Reproduction:
    """Compute the reproduction for the parsed arguments."""
    strategies = tuple(args.strategy) if args.strategy else STRATEGIES
    options: dict[str, dict] = {'lqr': {}, 'lmpc': {}, 'nmpc': {}}
    if args.nmpc_solver:
        options['nmpc']['solver'] = args.nmpc_solver
    if args.lmpc_solver:
        options['lmpc']['solver'] = args.lmpc_solver
    if args.continuous_lqr:
        options['lqr']['continuous'] = True
    if args.discretisation != 'euler':
        options['lqr']['discretisation'] = args.discretisation
        options['lmpc']['discretisation'] = args.discretisation
    options = {k: v for k, v in options.items() if v and k in strategies}
    return reproduction.reproduce(strategies=strategies, preset=args.preset,
                                  horizon=args.horizon, strategy_options=options,
                                  plant_preset=args.plant_preset,
                                  mae_window_s=args.mae_window_s)


def report(result: reproduction.Reproduction, as_json: bool) -> int:
    """Print the reproduction; 1 when a required entry is outside the tolerance, else 0."""
    if as_json:
        print_json(result.as_dict())
    else:
        s = result.settings
        opts = '; '.join(f'{k}: {v}' for k, v in s['strategy_options'].items())
        print(f'Tables 2 (1 deg) and 3 (3 deg): design preset {s["preset"]}, plant preset '
              f'{s["plant_preset"]}, {s["duration_s"]:g} s, nonlinear plant (RK4 '
              f'{1e3 * s["physics_step_s"]:g} ms), control every '
              f'{1e3 * s["control_period_s"]:g} ms (ZOH), +-{s["voltage_limit_v"]:g} V, '
              f'N = {s["horizon"]}, MAE over {s["mae_window_s"]:g} s'
              + (f'; options {opts}' if opts else ''))
        print(table_text(result))
        print()
        print(runs_text(result))
    if not result.required_ok:
        bad = [f'{r.strategy} {r.tilt_deg:g} deg {r.criterion}' for r in result.rows
               if not r.ok]
        print(f'rwbike paper: required entries outside {reproduction.TOLERANCE_PCT:g} %: '
              + ', '.join(bad), file=sys.stderr)
        return 1
    return 0


def run(args) -> int:
    """``rwbike paper``: compute and print the reproduction."""
    return report(run_paper(args), args.json)


def add_arguments(parser) -> None:
    """The options of ``rwbike paper`` (shared with ``rwbike demo``)."""
    arguments.add_preset(parser)
    parser.add_argument('--strategy', action='append', choices=STRATEGIES, default=None,
                        help='only this strategy (repeatable; default: all three)')
    parser.add_argument('--horizon', type=arguments.horizon, default=None,
                        help='MPC prediction horizon N (default: the paper\'s 5)')
    parser.add_argument('--nmpc-solver', choices=NMPC_SOLVERS, default=None,
                        help=f'{NMPC_SOLVER_HELP} (default: {DEFAULT_NMPC_SOLVER})')
    parser.add_argument('--lmpc-solver', choices=LMPC_SOLVERS, default=None,
                        help=f'{LMPC_SOLVER_HELP} (default: {DEFAULT_LMPC_SOLVER})')
    parser.add_argument('--plant-preset', choices=sorted(PRESETS), default=None,
                        help='preset of the simulated plant (default: the same as --preset)')
    parser.add_argument('--mae-window-s', type=arguments.positive_float,
                        default=reproduction.MAE_WINDOW_S,
                        help='window of the MAE from the start, s; the paper states none '
                             '(default: %(default)s, the span of its figures)')
    parser.add_argument('--continuous-lqr', action='store_true',
                        help='LQR with the continuous (CARE) gain instead of the discrete one')
    parser.add_argument('--discretisation', choices=DISCRETISATIONS, default='euler',
                        help='discretisation of the LQR/LMPC design models (default: '
                             '%(default)s, eq. (18))')
    arguments.add_json(parser)


def register(subparsers) -> None:
    """Add ``rwbike paper`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'paper', help='reproduce the paper\'s Tables 2 and 3',
        description='Run the paper\'s scenarios (LQR, LMPC, NMPC from 1 and 3 deg) offline '
                    'and print each criterion beside the paper\'s value with the difference '
                    'in %. Required: at 1 deg all three criteria, at 3 deg the maximum '
                    'overshoot, within 10 %; exit code 1 if one of them is not.')
    add_arguments(parser)
    parser.set_defaults(func=run)
