"""The linear model and the LQR design of the paper, as plain numbers.

What ``rwbike model`` (:func:`describe_model`: A, B of eq. (11)/(12), the eigenvalues, the
controllability, the lumped constants of eq. (8)) and ``rwbike design lqr``
(:func:`lqr_design`: the gain of Section 4.1, its closed-loop eigenvalues, beside the
paper's K) compute. ``docs/reproduction.md`` (Eq. (12), The LQR gain) compares them with the
paper.
"""

from __future__ import annotations

import numpy as np

from rwbike_bringup import reproduction
from rwbike_control.strategies.base import PAPER_Q_DIAG, PAPER_R
from rwbike_control.strategies.lqr import design_lqr
from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant import model


def describe_model(preset_name: str) -> dict:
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


def lqr_design(preset_name: str = 'paper', q_diag=PAPER_Q_DIAG, r: float = PAPER_R,
               continuous: bool = False, dt_s: float = CONTROL_PERIOD_S,
               discretisation: str = 'euler') -> dict:
    """Design the LQR and describe it as plain numbers.

    Parameters
    ----------
    preset_name : str
        Model preset.
    q_diag : sequence of 4 floats
        Diagonal of Q.
    r : float
        Input weight R (> 0).
    continuous : bool
        ``True``: CARE design; ``False``: DARE design at ``dt_s`` with ``discretisation``.
    dt_s : float
        Sampling time δ of the discrete design (s).
    discretisation : {'euler', 'zoh'}
        Discretisation of the discrete design.

    Returns
    -------
    dict
        The settings, ``K`` (4 entries), ``closed_loop_eigenvalues`` (``{'real', 'imag'}``
        each; of ``A - B K`` for the continuous design, of ``Ad - Bd K`` for the discrete
        one: ``eigenvalue_domain`` says which, ``'s'`` or ``'z'``), ``closed_loop_stable``,
        and ``K`` beside the paper's with the difference in %.
    """
    A, B = model.linear_model(model.preset(preset_name))
    Q = np.diag(np.asarray(q_diag, dtype=float))
    R = np.array([[float(r)]])
    if continuous:
        K = design_lqr(A, B, Q, R, dt=None)
        closed = np.linalg.eigvals(A - B @ K)
        domain = 's'
        # A tolerance, so that a marginal mode (e.g. the wheel angle with q3 = 0) is not
        # called stable because of rounding.
        stable = bool(np.all(closed.real < -1e-9))
    else:
        K = design_lqr(A, B, Q, R, dt=dt_s, method=discretisation)
        Ad, Bd = model.discretise(A, B, dt_s, discretisation)
        closed = np.linalg.eigvals(Ad - Bd @ K)
        domain = 'z'
        stable = bool(np.all(np.abs(closed) < 1 - 1e-12))
    closed = closed[np.argsort(-np.abs(closed) if domain == 'z' else -closed.real)]
    gain = K[0]
    comparison = [
        {'state': name, 'value': float(k), 'paper_value': p,
         'difference_pct': reproduction.difference_pct(float(k), p)}
        for name, k, p in zip(model.STATE_NAMES, gain, reproduction.PAPER_LQR_GAIN)
    ]
    return {
        'preset': preset_name,
        'q_diag': [float(v) for v in q_diag],
        'r': float(r),
        'design': 'continuous' if continuous else 'discrete',
        'dt_s': None if continuous else float(dt_s),
        'discretisation': None if continuous else discretisation,
        'K': gain,
        'eigenvalue_domain': domain,
        'closed_loop_eigenvalues': [{'real': float(v.real), 'imag': float(v.imag)}
                                    for v in closed],
        'closed_loop_stable': stable,
        'paper_comparison': comparison,
    }
