"""The NMPC's prediction model in CasADi: eqs. (6) + (10) and their RK4 map (no ROS).

Shared by the NLP formulation (:mod:`.nmpc`) and the real-time iteration (:mod:`.rti`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from rwbike_plant.model import N_STATES, BikeParameters, linear_model


def symbolic_dynamics(params: BikeParameters, x, voltage):
    """The nonlinear model ``ẋ = f(x, V)`` of eqs. (6) + (10) as a CasADi expression.

    The same equations as :func:`rwbike_plant.model.dynamics`: ``a θ̈ = b sin θ − T_r``,
    ``φ̈ = T_r / I₂ − θ̈`` with ``T_r = (N_g K_t / R_m) V − (N_g² K_t K_e / R_m) φ̇``.

    Parameters
    ----------
    params : BikeParameters
    x : casadi.SX or casadi.MX, shape (4, 1)
        State [tilt, tilt_rate, wheel_angle, wheel_speed].
    voltage : casadi.SX or casadi.MX, scalar
        Motor voltage (V).

    Returns
    -------
    casadi expression, shape (4, 1)
    """
    torque = params.torque_per_volt * voltage - params.damping_nm_s * x[3]
    tilt_acc = (params.b * ca.sin(x[0]) - torque) / params.a
    wheel_acc = torque / params.wheel_inertia_kgm2 - tilt_acc
    return ca.vertcat(x[1], tilt_acc, x[3], wheel_acc)


def rk4_map(params: BikeParameters, dt_s: float, substeps: int = 1) -> ca.Function:
    """``Φ(x, V)``: the state after ``dt_s`` with V held, by ``substeps`` RK4 steps."""
    x = ca.SX.sym('x', N_STATES)
    v = ca.SX.sym('v')
    h = dt_s / substeps
    xk = x
    for _ in range(substeps):
        k1 = symbolic_dynamics(params, xk, v)
        k2 = symbolic_dynamics(params, xk + 0.5 * h * k1, v)
        k3 = symbolic_dynamics(params, xk + 0.5 * h * k2, v)
        k4 = symbolic_dynamics(params, xk + h * k3, v)
        xk = xk + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function('rk4', [x, v], [xk], ['x', 'v'], ['x_next'])


def linearised_step(step: ca.Function) -> ca.Function:
    """``(x, V) -> (Φ(x, V), ∂Φ/∂x, ∂Φ/∂V)`` of a step map like :func:`rk4_map`'s."""
    x = ca.SX.sym('x', N_STATES)
    v = ca.SX.sym('v')
    x_next = step(x, v)
    return ca.Function('linearised_step', [x, v],
                       [x_next, ca.jacobian(x_next, x), ca.jacobian(x_next, v)],
                       ['x', 'v'], ['x_next', 'A', 'B'])


def lqr_rollout(params: BikeParameters, dt_s: float, gain: np.ndarray, limit_v: float,
                x: np.ndarray, horizon: int, voltage: float | None = None) -> np.ndarray:
    """A feasible initial guess: states and inputs of the saturated LQR law ``sat(-K x)``
    (or the constant ``voltage``) rolled out on the Euler-discretised linear model.

    Returns
    -------
    numpy.ndarray, shape (horizon + 1, 5)
        Row k: ``[x_k, u_k]`` (the last row's input repeats the one before).
    """
    A, B = linear_model(params)
    Ad = np.eye(N_STATES) + dt_s * A
    Bd = dt_s * B[:, 0]
    out = np.empty((horizon + 1, N_STATES + 1))
    xk = np.asarray(x, dtype=float).copy()
    u = 0.0
    for k in range(horizon):
        u = float(-(gain @ xk)[0]) if voltage is None else float(voltage)
        u = min(limit_v, max(-limit_v, u))
        out[k, :N_STATES], out[k, N_STATES] = xk, u
        xk = Ad @ xk + Bd * u
    out[horizon, :N_STATES], out[horizon, N_STATES] = xk, u
    return out
