"""``rwbike model``: the linear model of eq. (11)/(12) for a preset.

Prints A and B, the open-loop eigenvalues, the rank of the controllability matrix and the
lumped constants ``a`` and ``b`` of eq. (8): :func:`rwbike_bringup.design.describe_model`;
this module parses the arguments and prints.

docs/reproduction.md (Eq. (12) and the eigenvalues).
"""

from __future__ import annotations

from rwbike_bringup import arguments, design
from rwbike_bringup.output import format_matrix, print_json


def run(args) -> int:
    """Print the model of ``args.preset``."""
    info = design.describe_model(args.preset)
    if args.json:
        print_json(info)
        return 0
    how = ('set by the preset' if info['a_set_by_preset'] else 'from m1 L1^2 + m2 L2^2 + I1')
    print(f'preset {info["preset"]}: a = {info["a_kgm2"]:.4f} kg m^2 ({how}), '
          f'b = (m1 L1 + m2 L2) g = {info["b_nm"]:.4f} N m')
    print('x = [tilt, tilt_rate, wheel_angle, wheel_speed], u = V (eq. 11)')
    print('A =')
    print(format_matrix(info['A']))
    print('B^T =')
    print(format_matrix(info['B']))
    print('eigenvalues of A: ' + ', '.join(f'{v:.4f}' for v in info['eigenvalues']))
    state = 'controllable' if info['controllable'] else 'NOT controllable'
    print(f'rank [B, AB, A^2 B, A^3 B] = {info["controllability_rank"]} ({state})')
    return 0


def register(subparsers) -> None:
    """Add ``rwbike model`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'model', help='linear model (eq. 11/12), eigenvalues, controllability',
        description='The linear model of eq. (11) for a parameter preset: A, B, the open-loop '
                    'eigenvalues, the controllability rank and the lumped constants a, b.')
    arguments.add_preset(parser)
    arguments.add_json(parser)
    parser.set_defaults(func=run)
