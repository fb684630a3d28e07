"""The physical limit: can any admissible voltage bring the bike back to rest? (pure, no ROS)

:class:`RestOcp` is the optimal-control problem behind every "physically recoverable"
figure (docs/recoverability.md). From an initial state ``x0`` over a horizon of ``T``
seconds, with the voltage held over each control period δ (as the loop does) and
``|V| ≤ voltage_limit_v``::

    min  (θ_N / 1°)² + (θ̇_N / (1°/s))² + (φ̇_N / (1 rad/s))²
    s.t. x_0 = x0,  x_{k+1} = Φ(x_k, V_k)  (RK4 on eqs. (6) + (10), 1 ms steps by default),
         |V_k| ≤ voltage_limit_v

The bike can be brought back to rest upright (wheel angle free) exactly when the minimum
is 0; the problem is always feasible, so "not recoverable" is a positive residual rather
than a solver's infeasibility verdict. Direct multiple shooting with IPOPT; the NLP is
built once per model, voltage limit and horizon, with ``x0`` as its parameter.

:func:`physical_limit` bisects the initial tilt from rest between 0 and
:func:`static_tilt_bound_deg` (beyond it the stalled motor cannot even hold the bike).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.model import N_STATES, BikeParameters, check_positive, check_state

from ..strategies.nmpc import rk4_map
from .bisection import DEFAULT_RESOLUTION_DEG, Bracket, bisect

#: Default horizon of the rest problem (s): long enough that a longer one moves the limit
#: of the ``paper`` preset by less than 1e-4° (4 s: 3.09940°, 6 s: 3.09942°).
DEFAULT_HORIZON_S = 6.0
#: RK4 steps per control period of the problem (the loop's period, CONTROL_PERIOD_S): the
#: plant's 1 ms physics step.
DEFAULT_SUBSTEPS = 10
#: The terminal residual below which the bike is at rest (dimensionless, see the cost).
REST_RESIDUAL = 1e-12
#: IPOPT iteration limit per solve: an edge case that has not converged by then is counted
#: as not recoverable (conservative).
MAX_ITER = 200

# Terminal scales: 1°, 1°/s, 1 rad/s.
_TERMINAL_SCALE = (1.0 / math.radians(1.0), 1.0 / math.radians(1.0), 1.0)


def static_tilt_bound_deg(params: BikeParameters, voltage_limit_v: float) -> float:
    """The tilt (°) beyond which the bike cannot be held even for an instant from rest.

    The largest wheel torque is the stalled motor's, ``N_g K_t V / R_m``; the gravity torque
    is ``b sin θ``. From rest beyond ``asin(min(1, torque / b))`` the bike accelerates away
    whatever the voltage (any wheel speed only lowers the torque), so it is an upper end
    for every bisection of the tilt from rest.
    """
    limit = check_positive(voltage_limit_v, 'voltage_limit_v')
    return math.degrees(math.asin(min(1.0, params.torque_per_volt * limit / params.b)))


@dataclass(frozen=True)
class RestSolve:
    """The outcome of one rest problem.

    Attributes
    ----------
    recoverable : bool
        The solver converged and the terminal residual is below :data:`REST_RESIDUAL`.
    residual : float
        The minimum found (dimensionless).
    status : str
        IPOPT's return status.
    iterations : int
    solve_time_s : float
    voltage : numpy.ndarray
        The voltage sequence found (V), one per control period.
    """

    recoverable: bool
    residual: float
    status: str
    iterations: int
    solve_time_s: float
    voltage: np.ndarray


class RestOcp:
    """The rest problem for one model, voltage limit and horizon (built once, solved often).

    Parameters
    ----------
    params : BikeParameters
        The plant.
    voltage_limit_v : float
        ``|V| ≤ voltage_limit_v`` (V), > 0.
    horizon_s : float
        T (s), a whole number of control periods.
    control_period_s : float
        δ (s): the voltage is held over each period.
    substeps : int
        RK4 steps per period (≥ 1).
    max_iter : int
        IPOPT's iteration limit per solve (≥ 1); a solve that reaches it counts as not
        recoverable.
    """

    def __init__(self, params: BikeParameters, voltage_limit_v: float = 12.0,
                 horizon_s: float = DEFAULT_HORIZON_S,
                 control_period_s: float = CONTROL_PERIOD_S,
                 substeps: int = DEFAULT_SUBSTEPS, max_iter: int = MAX_ITER):
        if not isinstance(params, BikeParameters):
            raise ValueError(f'params must be BikeParameters, got {type(params).__name__}')
        self.params = params
        self.voltage_limit_v = check_positive(voltage_limit_v, 'voltage_limit_v')
        self.horizon_s = check_positive(horizon_s, 'horizon_s')
        self.control_period_s = check_positive(control_period_s, 'control_period_s')
        for name, value in (('substeps', substeps), ('max_iter', max_iter)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
        self.substeps = int(substeps)
        self.max_iter = int(max_iter)
        periods = self.horizon_s / self.control_period_s
        self.periods = int(round(periods))
        if self.periods < 1 or abs(periods - self.periods) > 1e-6 * periods:
            raise ValueError(f'horizon_s ({horizon_s}) must be a whole number of control '
                             f'periods ({control_period_s} s)')
        self._build()

    def _build(self) -> None:
        n, N = N_STATES, self.periods
        step = rk4_map(self.params, self.control_period_s, self.substeps)
        X = ca.MX.sym('X', n, N + 1)
        U = ca.MX.sym('U', 1, N)
        x0 = ca.MX.sym('x0', n)
        defects = step.map(N)(X[:, :N], U) - X[:, 1:]
        g = ca.vertcat(X[:, 0] - x0, ca.vec(defects))
        terminal = ca.vertcat(X[0, N], X[1, N], X[3, N]) * ca.DM(_TERMINAL_SCALE)
        nlp = {'x': ca.vertcat(ca.vec(X), ca.vec(U)), 'p': x0, 'f': ca.sumsqr(terminal),
               'g': g}
        options = {'print_time': False, 'error_on_fail': False,
                   'ipopt': {'print_level': 0, 'sb': 'yes', 'max_iter': self.max_iter,
                             'tol': 1e-12, 'constr_viol_tol': 1e-10}}
        self._solver = ca.nlpsol('rest_ocp', 'ipopt', nlp, options)
        n_x = n * (N + 1)
        self._n_x = n_x
        self._lbw = np.concatenate([np.full(n_x, -np.inf), np.full(N, -self.voltage_limit_v)])
        self._ubw = np.concatenate([np.full(n_x, np.inf), np.full(N, self.voltage_limit_v)])
        self._zeros_g = np.zeros(n * (N + 1))

    def solve(self, x0) -> RestSolve:
        """Solve the rest problem from ``x0`` (shape (4,), finite).

        The initial guess is the state ``x0`` at the first node and 0 elsewhere, and 0 V.
        """
        x0 = check_state(x0, 'x0')
        guess = np.zeros(self._n_x + self.periods)
        guess[:N_STATES] = x0
        start = time.perf_counter()
        sol = self._solver(x0=guess, p=x0, lbx=self._lbw, ubx=self._ubw, lbg=self._zeros_g,
                           ubg=self._zeros_g)
        took = time.perf_counter() - start
        stats = self._solver.stats()
        residual = float(sol['f'])
        success = bool(stats.get('success', False))
        w = np.asarray(sol['x'], dtype=float).reshape(-1)
        return RestSolve(
            recoverable=success and math.isfinite(residual) and residual <= REST_RESIDUAL,
            residual=residual, status=str(stats.get('return_status', 'unknown')),
            iterations=int(stats.get('iter_count', 0)), solve_time_s=took,
            voltage=w[self._n_x:].copy())

    def recoverable(self, x0) -> bool:
        """Whether the bike can be brought back to rest from ``x0``."""
        return self.solve(x0).recoverable


def rest_state(tilt_deg: float) -> np.ndarray:
    """``[radians(tilt_deg), 0, 0, 0]``: tilted, at rest."""
    return np.array([math.radians(float(tilt_deg)), 0.0, 0.0, 0.0])


def physical_limit(ocp: RestOcp, resolution_deg: float = DEFAULT_RESOLUTION_DEG,
                   upper_deg: float | None = None) -> Bracket:
    """The largest tilt from rest (°) from which the bike can be brought back to rest.

    Bisection of :meth:`RestOcp.recoverable` over ``[0, upper_deg]``; by default the upper
    end is :func:`static_tilt_bound_deg` of the problem's model and voltage limit.
    """
    upper = (static_tilt_bound_deg(ocp.params, ocp.voltage_limit_v) if upper_deg is None
             else float(upper_deg))
    return bisect(lambda tilt: ocp.recoverable(rest_state(tilt)), 0.0, upper, resolution_deg)
