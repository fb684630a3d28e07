"""Linear MPC: the paper's condensed QP, eqs. (19)–(25), solved by DAQP or OSQP (no ROS).

The linear model (eq. (11)) is discretised with Euler (eq. (18)); the terminal weight
``Q_N`` is the discrete Riccati solution of the same model and weights, so that without
active constraints the LMPC law *is* the discrete LQR (the finite-horizon cost with the
infinite-horizon cost-to-go as terminal cost). The QP is set up once; each tick updates
only its linear term ``q = Fᵀx``. DAQP (the default, :mod:`.qp`) starts from the previous
active set; OSQP warm-starts from the shifted previous solution.
"""

from __future__ import annotations

import math
import time

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from rwbike_plant.model import DISCRETISATIONS, discretise, linear_model

from .base import ControlResult, Strategy, StrategyConfig
from .lqr import design_lqr, solve_riccati
from .qp import BoxQp, exit_status
from .solvers import DEFAULT_LMPC_SOLVER, check_solver

#: OSQP settings: tight tolerances (the unconstrained LMPC must equal the LQR to ~1e-8 V),
#: quiet (polishing is off: it prints a line whenever no bound is active, even with
#: verbose off, and the tight tolerances make it unnecessary), and rho adapted by iteration
#: count (never by wall time) so that runs are repeatable.
OSQP_SETTINGS = {
    'verbose': False,
    'eps_abs': 1e-9,
    'eps_rel': 1e-9,
    'polishing': False,
    'max_iter': 4000,
    'warm_starting': True,
    'rho': 0.1,
    'adaptive_rho': 1,
    'adaptive_rho_interval': 50,
}


def prediction_matrices(Ad: np.ndarray, Bd: np.ndarray,
                        horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Prediction matrices of eq. (20): ``X = G x + S U``.

    Parameters
    ----------
    Ad, Bd : numpy.ndarray
        Discrete model, shapes (n, n) and (n, m).
    horizon : int
        N ≥ 1.

    Returns
    -------
    G : numpy.ndarray, shape (n N, n)
        ``[A; A²; …; A^N]``.
    S : numpy.ndarray, shape (n N, m N)
        Block lower-triangular, block (i, j) = ``A^(i-j) B`` for j ≤ i.
    """
    n, m = Bd.shape
    powers = [np.eye(n)]
    for _ in range(horizon):
        powers.append(Ad @ powers[-1])
    G = np.vstack(powers[1:])
    S = np.zeros((n * horizon, m * horizon))
    for i in range(horizon):
        for j in range(i + 1):
            S[i * n:(i + 1) * n, j * m:(j + 1) * m] = powers[i - j] @ Bd
    return G, S


def condensed_qp(Ad, Bd, Q, R, Q_N, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """The Hessian and linear-term matrix of eqs. (21)–(22).

    Returns
    -------
    H : numpy.ndarray, shape (m N, m N)
        ``2 (R̄ + Sᵀ Q̄ S)`` with ``Q̄ = blkdiag(Q, …, Q, Q_N)``, ``R̄ = blkdiag(R, …, R)``.
    F : numpy.ndarray, shape (n, m N)
        ``2 Gᵀ Q̄ S``; the QP's linear term for state ``x`` is ``Fᵀ x``.
    """
    G, S = prediction_matrices(Ad, Bd, horizon)
    Q_bar = scipy.linalg.block_diag(*([Q] * (horizon - 1) + [Q_N]))
    R_bar = scipy.linalg.block_diag(*([np.atleast_2d(R)] * horizon))
    H = 2.0 * (R_bar + S.T @ Q_bar @ S)
    H = 0.5 * (H + H.T)
    F = 2.0 * G.T @ Q_bar @ S
    return H, F


class LmpcStrategy(Strategy):
    """Linear MPC with the input bounds of eq. (24), solved by DAQP or OSQP.

    Parameters
    ----------
    config : StrategyConfig
        Weights Q, R, horizon N, sampling time δ, voltage limit and design model.
    discretisation : {'euler', 'zoh'}, optional
        Discretisation of the prediction model; ``'euler'`` (default) is eq. (18).
    max_iter : int, optional
        The QP solver's iteration limit (≥ 1), default 4000. A solve that hits it is
        reported as a failure (``success=False``) and the clipped LQR law is returned.
    solver : {'osqp', 'daqp'}, optional
        The QP solver (:data:`.solvers.LMPC_SOLVERS`); default
        :data:`.solvers.DEFAULT_LMPC_SOLVER`.

    Attributes
    ----------
    H, F : numpy.ndarray
        The condensed QP of eq. (22).
    Q_N : numpy.ndarray
        Terminal weight (discrete Riccati solution).
    K : numpy.ndarray
        The discrete LQR gain of the same design (the fallback law).
    """

    name = 'lmpc'

    def __init__(self, config: StrategyConfig | None = None, discretisation: str = 'euler',
                 max_iter: int = OSQP_SETTINGS['max_iter'], solver: str = DEFAULT_LMPC_SOLVER):
        config = StrategyConfig() if config is None else config
        if not isinstance(config, StrategyConfig):
            raise ValueError(f'config must be a StrategyConfig, got {type(config).__name__}')
        if discretisation not in DISCRETISATIONS:
            raise ValueError(f'unknown discretisation {discretisation!r}; allowed: '
                             f'{list(DISCRETISATIONS)}')
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) \
                or max_iter < 1:
            raise ValueError(f'max_iter must be an integer >= 1, got {max_iter!r}')
        self.solver_name = check_solver('lmpc', solver)
        super().__init__(config)
        self.discretisation = discretisation
        A, B = linear_model(config.params)
        self.Ad, self.Bd = discretise(A, B, config.dt_s, discretisation)
        self.Q_N = solve_riccati(A, B, config.Q, config.R, config.dt_s, discretisation)
        self.K = design_lqr(A, B, config.Q, config.R, config.dt_s, discretisation)
        self.horizon = config.horizon
        self.H, self.F = condensed_qp(self.Ad, self.Bd, config.Q, config.R, self.Q_N,
                                      self.horizon)
        self._Ft = np.ascontiguousarray(self.F.T)   # q = Fᵀx each tick
        # The unconstrained minimiser U = -H⁻¹Fᵀx, to seed warm starts.
        self._unconstrained = -np.linalg.solve(self.H, self.F.T)
        lim = config.voltage_limit_v
        n_u = self.horizon
        if not (np.all(np.isfinite(self.H)) and np.all(np.isfinite(self.F))):
            raise ValueError('the LMPC QP is not finite for this configuration (check the '
                             'weights and dt_s)')
        if self.solver_name == 'daqp':
            self._qp = BoxQp(self.H, np.full(n_u, -lim), np.full(n_u, lim), int(max_iter))
            self._solve = self._solve_daqp
        else:
            self._solver = osqp.OSQP()
            try:
                self._solver.setup(sp.csc_matrix(np.triu(self.H)), np.zeros(n_u),
                                   sp.identity(n_u, format='csc'), np.full(n_u, -lim),
                                   np.full(n_u, lim),
                                   **{**OSQP_SETTINGS, 'max_iter': int(max_iter)})
            except Exception as exc:  # noqa: BLE001 - report OSQP's refusal as a config error
                raise ValueError(f'OSQP refused the LMPC problem (horizon {self.horizon}, '
                                 f'dt_s {config.dt_s}): {exc!r}') from None
            self._solve = self._solve_osqp
        self._u_prev = np.zeros(n_u)
        self._y_prev = np.zeros(n_u)

    def _fallback(self, x: np.ndarray) -> float:
        return self._clip(float(-(self.K @ x)[0]))

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        """Re-seed the warm start.

        DAQP forgets its active set. OSQP is seeded, with a ``state``, from the
        unconstrained solution at that state clipped to the limit, otherwise from a
        constant sequence at ``last_voltage`` (clipped); its duals are zeroed and its step
        size ``rho`` returns to its initial value. Either way a run after a reset repeats
        exactly.
        """
        if self.solver_name == 'daqp':
            self._qp.cold_start()
            return
        self._solver.update_settings(rho=OSQP_SETTINGS['rho'])
        if state is not None:
            x = self._checked(state)
            seed = np.clip(self._unconstrained @ x, -self.config.voltage_limit_v,
                           self.config.voltage_limit_v)
        else:
            seed = np.full(self.horizon, self._clip(float(last_voltage)))
        self._u_prev = seed
        self._y_prev = np.zeros(self.horizon)

    def _solve_daqp(self, q: np.ndarray) -> tuple[float, str, int, bool]:
        u, flag, iterations = self._qp.solve(q)
        return float(u[0]), 'solved' if flag == 1 else exit_status(flag), iterations, flag >= 1

    def _solve_osqp(self, q: np.ndarray) -> tuple[float, str, int, bool]:
        self._solver.update(q=q)
        # Shift: the tail of the previous plan, its last input repeated.
        self._solver.warm_start(x=np.append(self._u_prev[1:], self._u_prev[-1]),
                                y=np.append(self._y_prev[1:], self._y_prev[-1]))
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        solved = status == 'solved' and bool(np.all(np.isfinite(res.x)))
        if solved:
            self._u_prev = np.array(res.x, dtype=float)
            self._y_prev = np.array(res.y, dtype=float)
        return float(res.x[0]), status, int(res.info.iter), solved

    def compute(self, state) -> ControlResult:
        """Solve the QP (25) at ``state`` and return its first input."""
        start = time.perf_counter()
        x = self._checked(state)
        try:
            voltage, status, iterations, solved = self._solve(self._Ft @ x)
            solved = solved and math.isfinite(voltage)
        except Exception as exc:  # noqa: BLE001 - a solver failure must never propagate
            status, iterations, solved = f'error: {exc}', 0, False
        if solved:
            voltage = self._clip(voltage)
        else:
            voltage = self._fallback(x)
            self.reset(x)
        return ControlResult(voltage=voltage, success=bool(solved), status=status,
                             solve_time_s=time.perf_counter() - start, iterations=iterations)
