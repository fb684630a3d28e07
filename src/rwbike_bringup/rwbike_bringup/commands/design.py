"""``rwbike design lqr``: the LQR gain K of Section 4.1 and its closed-loop eigenvalues.

By default this is the paper's discrete design (DARE on the Euler-discretised eq. (12),
δ = 0.01 s, Q = diag(1000, 0, 0.001, 0), R = 10), whose gain is the printed
K = [-435.5414, -92.4958, -0.0095, -1.1245]. ``--continuous`` gives the CARE design of
eqs. (14)–(16) instead. The design is :func:`rwbike_bringup.design.lqr_design`; this module
parses the arguments and prints.

docs/reproduction.md (The LQR gain).
"""

from __future__ import annotations

from rwbike_bringup import arguments, design
from rwbike_bringup.output import format_matrix, format_table, print_json
from rwbike_control.strategies.base import PAPER_Q_DIAG, PAPER_R
from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant import model


def _eig_text(values) -> str:
    def one(v):
        if v['imag'] == 0:
            return f'{v["real"]:.4f}'
        return f'{v["real"]:.4f}{v["imag"]:+.4f}j'
    return ', '.join(one(v) for v in values)


def run(args) -> int:
    """Print the LQR design for the parsed arguments."""
    info = design.lqr_design(args.preset, args.q, args.r, args.continuous, args.dt,
                             args.discretisation)
    if args.json:
        print_json(info)
        return 0
    if args.continuous:
        how = 'continuous design (CARE, eqs. 14-16)'
    else:
        how = f'discrete design (DARE, {args.discretisation}, dt = {args.dt:g} s)'
    print(f'LQR, preset {args.preset}, Q = diag({", ".join(f"{v:g}" for v in args.q)}), '
          f'R = {args.r:g}: {how}')
    print('K =')
    print(format_matrix(info['K']))
    where = 'A - B K' if args.continuous else 'Ad - Bd K (z-plane)'
    print(f'closed-loop eigenvalues of {where}: {_eig_text(info["closed_loop_eigenvalues"])}'
          f' ({"stable" if info["closed_loop_stable"] else "NOT stable"})')
    rows = [[c['state'], f'{c["value"]:.4f}', f'{c["paper_value"]:.4f}',
             f'{c["difference_pct"]:+.2f}'] for c in info['paper_comparison']]
    print(format_table(['gain of', 'K', 'paper K', 'diff %'], rows))
    return 0


def register(subparsers) -> None:
    """Add ``rwbike design`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'design', help='controller design: the LQR gain K',
        description='Design the LQR of Section 4.1. The default is the paper\'s discrete '
                    'design (DARE, Euler eq. (18), dt = 0.01 s), which gives its printed K.')
    parser.add_argument('controller', choices=('lqr',), help='what to design')
    arguments.add_preset(parser)
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument('--continuous', action='store_true',
                        help='continuous-time design (CARE) instead of the discrete one')
    timing.add_argument('--dt', type=arguments.positive_float, default=CONTROL_PERIOD_S,
                        help='sampling time of the discrete design, s (default: %(default)s)')
    parser.add_argument('--discretisation', choices=model.DISCRETISATIONS, default='euler',
                        help='discretisation of the discrete design: "euler" is eq. (18), '
                             '"zoh" the exact zero-order hold (default: %(default)s)')
    parser.add_argument('--q', type=arguments.q_diag, default=PAPER_Q_DIAG, metavar='Q1,Q2,Q3,Q4',
                        help='diagonal of Q (default: 1000,0,0.001,0)')
    parser.add_argument('--r', type=arguments.positive_float, default=PAPER_R,
                        help='input weight R (default: %(default)s)')
    arguments.add_json(parser)
    parser.set_defaults(func=run)
