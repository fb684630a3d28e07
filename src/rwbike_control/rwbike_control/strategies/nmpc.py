"""Nonlinear MPC with CasADi: direct multiple shooting on eqs. (6) + (10) (no ROS dependency).

The optimal control problem over N intervals of δ (paper: N = 5, δ = 0.01 s):

    min  Σ_{k<N} (x_kᵀ Q x_k + u_kᵀ R u_k) + x_Nᵀ Q_N x_N
    s.t. x_0 = x(t),  x_{k+1} = Φ(x_k, u_k),  |u_k| ≤ voltage_limit_v,

with Φ classical RK4 over δ on the nonlinear model (``substeps`` RK4 steps per interval)
and ``Q_N`` the same discrete Riccati solution as the LMPC. The NLP is built once, with the
measured state as its parameter, and solved by SQP (``sqpmethod`` with the active-set QP
solver ``qrqp``, the paper's choice of method) or IPOPT. Each tick warm-starts from the
previous solution shifted by one interval.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from rwbike_plant.model import N_STATES, BikeParameters, linear_model

from .base import ControlResult, Strategy, StrategyConfig
from .lqr import design_lqr, solve_riccati

#: NLP solvers this strategy can use.
SOLVERS = ('sqpmethod', 'ipopt')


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


def _solver_options(solver: str, max_iter: int) -> dict:
    if solver == 'sqpmethod':
        return {
            'qpsol': 'qrqp',
            'qpsol_options': {'print_iter': False, 'print_header': False,
                              'print_info': False, 'error_on_fail': False},
            'print_header': False, 'print_iteration': False, 'print_status': False,
            'print_time': False, 'error_on_fail': False, 'max_iter': max_iter,
            'tol_pr': 1e-9, 'tol_du': 1e-9,
        }
    return {
        'print_time': False, 'error_on_fail': False,
        'ipopt': {'print_level': 0, 'sb': 'yes', 'max_iter': max_iter, 'tol': 1e-10,
                  'warm_start_init_point': 'yes'},
    }


class NmpcStrategy(Strategy):
    """Nonlinear MPC, multiple shooting, SQP (qrqp) or IPOPT via CasADi.

    Parameters
    ----------
    config : StrategyConfig
        Weights, horizon N, sampling time δ, voltage limit and model (the model of the
        predictions is ``config.params``).
    solver : {'sqpmethod', 'ipopt'}, optional
        NLP solver; default ``'sqpmethod'`` with ``qrqp``.
    substeps : int, optional
        RK4 steps per shooting interval (≥ 1), default 2.
    max_iter : int, optional
        Iteration limit of the NLP solver (≥ 1), default 50.

    Attributes
    ----------
    Q_N : numpy.ndarray
        Terminal weight (the discrete Riccati solution of the Euler-discretised linear model).
    K : numpy.ndarray
        The discrete LQR gain, used as the fallback law when a solve fails.
    """

    name = 'nmpc'

    def __init__(self, config: StrategyConfig | None = None, solver: str = 'sqpmethod',
                 substeps: int = 2, max_iter: int = 50):
        config = StrategyConfig() if config is None else config
        if not isinstance(config, StrategyConfig):
            raise ValueError(f'config must be a StrategyConfig, got {type(config).__name__}')
        if solver not in SOLVERS:
            raise ValueError(f'unknown NMPC solver {solver!r}; allowed: {list(SOLVERS)}')
        for name, value in (('substeps', substeps), ('max_iter', max_iter)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
        super().__init__(config)
        self.solver_name = solver
        self.substeps = int(substeps)
        self.horizon = config.horizon
        A, B = linear_model(config.params)
        self.Q_N = solve_riccati(A, B, config.Q, config.R, config.dt_s, 'euler')
        self.K = design_lqr(A, B, config.Q, config.R, config.dt_s, 'euler')
        try:
            self._build(int(max_iter))
        except Exception as exc:  # noqa: BLE001 - report CasADi's refusal as a config error
            raise ValueError(f'CasADi could not build the NMPC problem (solver {solver!r}, '
                             f'horizon {self.horizon}, dt_s {config.dt_s}): {exc}') from None
        self.reset()

    # --- set-up -------------------------------------------------------------------------
    def _build(self, max_iter: int) -> None:
        cfg, n, N = self.config, N_STATES, self.horizon
        step = rk4_map(cfg.params, cfg.dt_s, self.substeps)
        Q, R, Q_N = (ca.DM(m) for m in (cfg.Q, cfg.R, self.Q_N))
        # Cost scale: divide by the terminal weight's size so the SQP's tolerances are
        # meaningful (Q_N has entries of ~1e7 with the paper's weights).
        self._cost_scale = float(max(1.0, np.max(np.abs(self.Q_N))))
        x0 = ca.SX.sym('x0', n)
        xs = [ca.SX.sym(f'x_{k}', n) for k in range(N + 1)]
        us = [ca.SX.sym(f'u_{k}') for k in range(N)]
        cost = 0
        constraints = [xs[0] - x0]
        for k in range(N):
            cost += ca.bilin(Q, xs[k], xs[k]) + R[0, 0] * us[k] ** 2
            constraints.append(xs[k + 1] - step(xs[k], us[k]))
        cost += ca.bilin(Q_N, xs[N], xs[N])
        # Decision vector ordered [x_0, u_0, x_1, u_1, …, u_{N-1}, x_N].
        w = []
        for k in range(N):
            w += [xs[k], us[k]]
        w.append(xs[N])
        nlp = {'x': ca.vertcat(*w), 'p': x0, 'f': cost / self._cost_scale,
               'g': ca.vertcat(*constraints)}
        self._solver = ca.nlpsol('nmpc', self.solver_name, nlp,
                                 _solver_options(self.solver_name, max_iter))
        lim = cfg.voltage_limit_v
        n_w = (n + 1) * N + n
        self._n_w, self._n_g = n_w, n * (N + 1)
        self._u_index = np.array([k * (n + 1) + n for k in range(N)])
        lbw, ubw = np.full(n_w, -np.inf), np.full(n_w, np.inf)
        lbw[self._u_index], ubw[self._u_index] = -lim, lim
        self._lbw, self._ubw = lbw, ubw
        self._zeros_g = np.zeros(self._n_g)

    # --- warm start ---------------------------------------------------------------------
    def _lqr_law(self, x: np.ndarray) -> float:
        return self._clip(float(-(self.K @ x)[0]))

    def _rollout(self, x: np.ndarray, last_voltage: float | None) -> np.ndarray:
        """A feasible initial guess: the saturated LQR (or a constant voltage) rolled out on
        the linear Euler model."""
        A, B = linear_model(self.config.params)
        Ad = np.eye(N_STATES) + self.config.dt_s * A
        Bd = self.config.dt_s * B[:, 0]
        w = np.empty(self._n_w)
        xk = x.copy()
        for k in range(self.horizon):
            u = self._lqr_law(xk) if last_voltage is None else self._clip(last_voltage)
            base = k * (N_STATES + 1)
            w[base:base + N_STATES] = xk
            w[base + N_STATES] = u
            xk = Ad @ xk + Bd * u
        w[-N_STATES:] = xk
        return w

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        """Re-seed the warm start from ``state``: the LQR law rolled out on the linear model
        (or, without a state, the upright state with a constant ``last_voltage``); duals 0."""
        if state is None:
            self._w = self._rollout(np.zeros(N_STATES), float(last_voltage))
        else:
            self._w = self._rollout(self._checked(state), None)
        self._lam_w = np.zeros(self._n_w)
        self._lam_g = np.zeros(self._n_g)

    def _shift(self, w: np.ndarray) -> np.ndarray:
        """Drop the first interval and repeat the last one."""
        stride = N_STATES + 1
        return np.concatenate([w[stride:], w[-stride:]])

    # --- the law ------------------------------------------------------------------------
    def compute(self, state) -> ControlResult:
        """Solve the NLP at ``state``; return its first input (or the LQR law on failure)."""
        start = time.perf_counter()
        x = self._checked(state)
        w0 = self._w.copy()
        w0[:N_STATES] = x
        try:
            sol = self._solver(x0=w0, p=x, lbx=self._lbw, ubx=self._ubw, lbg=self._zeros_g,
                               ubg=self._zeros_g, lam_x0=self._lam_w, lam_g0=self._lam_g)
            stats = self._solver.stats()
            success = bool(stats.get('success', False))
            status = str(stats.get('return_status', 'unknown'))
            iterations = int(stats.get('iter_count', 0))
            w = np.asarray(sol['x'], dtype=float).reshape(-1)
            voltage = float(w[self._u_index[0]])
            if not (np.all(np.isfinite(w)) and np.isfinite(voltage)):
                success, status = False, f'{status} (non-finite solution)'
        except Exception as exc:  # noqa: BLE001 - a CasADi failure must never propagate
            success, status, iterations = False, f'error: {exc}', 0
        if success:
            self._w = self._shift(w)
            self._lam_w = self._shift(np.asarray(sol['lam_x'], dtype=float).reshape(-1))
            lam_g = np.asarray(sol['lam_g'], dtype=float).reshape(-1)
            self._lam_g = np.concatenate([lam_g[N_STATES:], lam_g[-N_STATES:]])
            voltage = self._clip(voltage)
        else:
            voltage = self._lqr_law(x)
            self.reset(x)
        return ControlResult(voltage=voltage, success=success, status=status,
                             solve_time_s=time.perf_counter() - start, iterations=iterations)
