"""``rwbike model``: the linear model of eq. (11)/(12) for a preset.

Prints A and B, the open-loop eigenvalues, the rank of the controllability matrix and the
lumped constants ``a`` and ``b`` of eq. (8).
"""

from __future__ import annotations

from rwbike_bringup.commands import _args
from rwbike_bringup.output import format_matrix, print_json
from rwbike_plant import model


def describe(preset_name: str) -> dict:
    """The linear model of a preset as a dictionary of plain numbers.

    Parameters
    ----------
    preset_name : str
        A preset of :data:`rwbike_plant.model.PRESETS`.

    Returns
    -------
    dict
        ``preset``, ``a_kgm2``, ``a_set_by_preset`` (``a`` is the preset's
        ``pivot_inertia_kgm2``, not computed from the masses), ``b_nm``,
        ``torque_per_volt_nm_per_v``, ``damping_nm_s``,
        ``A`` (4×4), ``B`` (4 entries, the single input column), ``eigenvalues``,
        ``controllability_rank`` and ``controllable``.
    """
    params = model.preset(preset_name)
    A, B = model.linear_model(params)
    rank = model.controllability_rank(A, B)
    return {
        'preset': preset_name,
        'a_kgm2': params.a,
        'a_set_by_preset': params.pivot_inertia_kgm2 is not None,
        'b_nm': params.b,
        'torque_per_volt_nm_per_v': params.torque_per_volt,
        'damping_nm_s': params.damping_nm_s,
        'A': A,
        'B': B[:, 0],
        'eigenvalues': model.eigenvalues(A),
        'controllability_rank': rank,
        'controllable': rank == model.N_STATES,
    }


def run(args) -> int:
    """Print the model of ``args.preset``."""
    info = describe(args.preset)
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
    _args.add_preset(parser)
    _args.add_json(parser)
    parser.set_defaults(func=run)
