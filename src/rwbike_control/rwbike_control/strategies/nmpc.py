"""Nonlinear MPC with CasADi: the paper's problem on eqs. (6) + (10) (no ROS dependency).

The optimal control problem over N intervals of δ (paper: N = 5, δ = 0.01 s):

    min  Σ_{k<N} (x_kᵀ Q x_k + u_kᵀ R u_k) + x_Nᵀ Q_N x_N
    s.t. x_0 = x(t),  x_{k+1} = Φ(x_k, u_k),  |u_k| ≤ voltage_limit_v,

with Φ classical RK4 over δ on the nonlinear model (``substeps`` RK4 steps per interval,
:mod:`.nmpc_model`) and ``Q_N`` the same discrete Riccati solution as the LMPC. The solver
(:data:`.solvers.NMPC_SOLVERS`) is chosen when the strategy is built, and set up once:

* ``sqp``, ``ipopt``: direct multiple shooting, the NLP built once with the measured state
  as its parameter and solved to convergence each tick by ``sqpmethod`` with the
  active-set QP solver ``qrqp`` (the paper's method) or by IPOPT, warm-started from the
  previous solution shifted by one interval;
* ``rti``, ``rti_c``: the real-time iteration of :mod:`.rti`, one Gauss–Newton SQP step per
  tick from the shifted previous plan (``rti_c`` with its QP data compiled to C).
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from rwbike_plant.model import N_STATES, linear_model

from .base import ControlResult, Strategy, StrategyConfig
from .compiled import BuildError
from .lqr import design_lqr, solve_riccati
from .nmpc_model import lqr_rollout, rk4_map
from .qp import exit_status
from .rti import RtiSolver, compiled_qp_data, qp_data_function
from .solvers import DEFAULT_NMPC_SOLVER, check_solver

#: The CasADi NLP solver of each converged variant.
_NLP_SOLVERS = {'sqp': 'sqpmethod', 'ipopt': 'ipopt'}
#: DAQP's iteration limit per QP of the real-time iteration (default of ``qp_max_iter``).
RTI_QP_MAX_ITER = 1000


#: Default convergence tolerance of each converged solver (``tol``).
DEFAULT_TOL = {'sqp': 1e-9, 'ipopt': 1e-10}


def _solver_options(solver: str, max_iter: int, tol: float) -> dict:
    if solver == 'sqp':
        return {
            'qpsol': 'qrqp',
            'qpsol_options': {'print_iter': False, 'print_header': False,
                              'print_info': False, 'error_on_fail': False},
            'print_header': False, 'print_iteration': False, 'print_status': False,
            'print_time': False, 'error_on_fail': False, 'max_iter': max_iter,
            'tol_pr': tol, 'tol_du': tol,
        }
    # IPOPT relaxes bounds by 1e-8 (relative) unless told not to: ±12 V would be ±(12 +
    # 1.2e-7) V.
    return {
        'print_time': False, 'error_on_fail': False,
        'ipopt': {'print_level': 0, 'sb': 'yes', 'max_iter': max_iter, 'tol': tol,
                  'bound_relax_factor': 0.0, 'warm_start_init_point': 'yes'},
    }


class NmpcStrategy(Strategy):
    """Nonlinear MPC: converged SQP or IPOPT, or a real-time iteration, via CasADi.

    Parameters
    ----------
    config : StrategyConfig
        Weights, horizon N, sampling time δ, voltage limit and model (the model of the
        predictions is ``config.params``).
    solver : {'sqp', 'rti', 'rti_c', 'ipopt'}, optional
        See the module doc; default :data:`.solvers.DEFAULT_NMPC_SOLVER`.
    substeps : int, optional
        RK4 steps per shooting interval (≥ 1), default 2.
    max_iter : int, optional
        Iteration limit of the NLP solver of ``sqp``/``ipopt`` (≥ 1), default 50.
    tol : float, optional
        Convergence tolerance of ``sqp``/``ipopt`` (> 0) on the scaled problem; default
        :data:`DEFAULT_TOL` (the bench's reference is IPOPT at 1e-14).
    qp_max_iter : int, optional
        DAQP's iteration limit per QP of ``rti``/``rti_c`` (≥ 1), default
        :data:`RTI_QP_MAX_ITER`.

    Raises
    ------
    ValueError
        A bad option or configuration; for ``rti_c`` without a C compiler or when the build
        fails, a :class:`.compiled.BuildError` naming the cause.

    Attributes
    ----------
    Q_N : numpy.ndarray
        Terminal weight (the discrete Riccati solution of the Euler-discretised linear model).
    K : numpy.ndarray
        The discrete LQR gain, used as the fallback law when a solve fails.
    library : SharedLibrary or None
        ``rti_c`` only: the compiled QP data in the cache.
    """

    name = 'nmpc'

    def __init__(self, config: StrategyConfig | None = None, solver: str = DEFAULT_NMPC_SOLVER,
                 substeps: int = 2, max_iter: int = 50, qp_max_iter: int = RTI_QP_MAX_ITER,
                 tol: float | None = None):
        config = StrategyConfig() if config is None else config
        if not isinstance(config, StrategyConfig):
            raise ValueError(f'config must be a StrategyConfig, got {type(config).__name__}')
        self.solver_name = check_solver('nmpc', solver)
        for name, value in (('substeps', substeps), ('max_iter', max_iter),
                            ('qp_max_iter', qp_max_iter)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
        if tol is not None and not (isinstance(tol, (int, float)) and not isinstance(tol, bool)
                                    and math.isfinite(tol) and tol > 0):
            raise ValueError(f'tol must be a finite number > 0, got {tol!r}')
        super().__init__(config)
        self.tol = float(tol) if tol is not None else DEFAULT_TOL.get(solver)
        self.substeps = int(substeps)
        self.horizon = config.horizon
        self.library = None
        A, B = linear_model(config.params)
        self.Q_N = solve_riccati(A, B, config.Q, config.R, config.dt_s, 'euler')
        self.K = design_lqr(A, B, config.Q, config.R, config.dt_s, 'euler')
        # Cost scale: divide by the terminal weight's size so the solvers' tolerances are
        # meaningful (Q_N has entries of ~1e7 with the paper's weights).
        self._cost_scale = float(max(1.0, np.max(np.abs(self.Q_N))))
        try:
            if solver in _NLP_SOLVERS:
                self._build_nlp(int(max_iter))
                self._solve = self._solve_nlp
            else:
                self._build_rti(int(qp_max_iter))
                self._solve = self._solve_rti
        except BuildError:
            raise
        except Exception as exc:  # noqa: BLE001 - report CasADi's refusal as a config error
            raise ValueError(f'CasADi could not build the NMPC problem (solver {solver!r}, '
                             f'horizon {self.horizon}, dt_s {config.dt_s}): {exc}') from None
        self.reset()

    # --- set-up -------------------------------------------------------------------------
    def _build_nlp(self, max_iter: int) -> None:
        cfg, n, N = self.config, N_STATES, self.horizon
        step = rk4_map(cfg.params, cfg.dt_s, self.substeps)
        Q, R, Q_N = (ca.DM(m) for m in (cfg.Q, cfg.R, self.Q_N))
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
        self._solver = ca.nlpsol('nmpc', _NLP_SOLVERS[self.solver_name], nlp,
                                 _solver_options(self.solver_name, max_iter, self.tol))
        lim = cfg.voltage_limit_v
        n_w = (n + 1) * N + n
        self._n_w, self._n_g = n_w, n * (N + 1)
        self._u_index = np.array([k * (n + 1) + n for k in range(N)])
        lbw, ubw = np.full(n_w, -np.inf), np.full(n_w, np.inf)
        lbw[self._u_index], ubw[self._u_index] = -lim, lim
        self._lbw, self._ubw = lbw, ubw
        self._zeros_g = np.zeros(self._n_g)

    def _build_rti(self, qp_max_iter: int) -> None:
        if self.solver_name == 'rti_c':
            qp_data, self.library = compiled_qp_data(self.config, self.Q_N, self.substeps,
                                                     self._cost_scale)
        else:
            qp_data = qp_data_function(self.config, self.Q_N, self.substeps,
                                       self._cost_scale, form='flat')
        self._rti = RtiSolver(qp_data, self.horizon, self.config.voltage_limit_v,
                              qp_max_iter)

    # --- warm start ---------------------------------------------------------------------
    def _lqr_law(self, x: np.ndarray) -> float:
        return self._clip(float(-(self.K @ x)[0]))

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        """Re-seed the warm start from ``state``: the LQR law rolled out on the linear model
        (or, without a state, the upright state with a constant ``last_voltage``); duals 0,
        and for the real-time iteration an empty active set."""
        x = np.zeros(N_STATES) if state is None else self._checked(state)
        rollout = lqr_rollout(self.config.params, self.config.dt_s, self.K,
                              self.config.voltage_limit_v, x, self.horizon,
                              None if state is not None else self._clip(float(last_voltage)))
        if self.solver_name in _NLP_SOLVERS:
            self._w = np.append(rollout[:-1].reshape(-1), rollout[-1, :N_STATES])
            self._lam_w = np.zeros(self._n_w)
            self._lam_g = np.zeros(self._n_g)
        else:
            self._rti.seed(rollout[:-1, N_STATES])

    def _shift(self, w: np.ndarray) -> np.ndarray:
        """Drop the first interval and repeat the last one."""
        stride = N_STATES + 1
        return np.concatenate([w[stride:], w[-stride:]])

    # --- the law ------------------------------------------------------------------------
    def compute(self, state) -> ControlResult:
        """Solve at ``state``; return the first input (or the LQR law on failure)."""
        start = time.perf_counter()
        x = self._checked(state)
        try:
            voltage, success, status, iterations = self._solve(x)
        except Exception as exc:  # noqa: BLE001 - a CasADi failure must never propagate
            success, status, iterations = False, f'error: {exc}', 0
        if success:
            voltage = self._clip(voltage)
        else:
            voltage = self._lqr_law(x)
            self.reset(x)
        return ControlResult(voltage=voltage, success=success, status=status,
                             solve_time_s=time.perf_counter() - start, iterations=iterations)

    def _solve_rti(self, x: np.ndarray) -> tuple[float, bool, str, int]:
        U, flag, _ = self._rti.step(x)
        voltage = float(U[0])
        success = flag >= 1 and math.isfinite(voltage)
        # One SQP iteration by construction: the QP's own iterations are not the NLP's.
        return voltage, success, 'solved' if flag == 1 else exit_status(flag), 1

    def _solve_nlp(self, x: np.ndarray) -> tuple[float, bool, str, int]:
        w0 = self._w.copy()
        w0[:N_STATES] = x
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
        if success:
            self._w = self._shift(w)
            self._lam_w = self._shift(np.asarray(sol['lam_x'], dtype=float).reshape(-1))
            lam_g = np.asarray(sol['lam_g'], dtype=float).reshape(-1)
            self._lam_g = np.concatenate([lam_g[N_STATES:], lam_g[-N_STATES:]])
        return voltage, success, status, iterations
