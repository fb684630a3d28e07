"""Real-time iteration of the NMPC: one Gauss–Newton SQP step per tick (no ROS).

The NMPC's problem (:mod:`.nmpc`) with the states eliminated (single shooting): the inputs
``U = (u_0 … u_{N-1})`` alone, the states rolled out from the measured ``x_0`` by the RK4
map ``x_{k+1} = Φ(x_k, u_k)``. Linearising Φ along the rollout of the current guess ``Ū``
(``A_k = ∂Φ/∂x``, ``B_k = ∂Φ/∂u``) and keeping the quadratic cost exact gives the
Gauss–Newton QP in the new inputs ``U``,

    min ½ Uᵀ H U + fᵀ U   s.t.  |u_k| ≤ voltage_limit_v,   f = g − H Ū,

with ``H`` the condensed Hessian ``2 (R̄ + Sᵀ Q̄ S)`` of the linearised dynamics and ``g``
the exact gradient of the cost at ``Ū``. Its fixed point is the NLP's optimum; each tick
takes one step from the previous solution shifted by one interval, solved by DAQP
(:mod:`.qp`). Condensing is done by a backward recursion in ``O(N² n²)``.

``H`` and ``f`` come from one CasADi function ``qp_data(x0, U) -> (H, f)``, evaluated
through a ``Function.buffer`` (no per-call conversion) in one of two forms:

* ``'flat'``: every operation unrolled into one SX function, for CasADi's virtual machine
  (the ``rti`` solver: always available);
* ``'loop'``: the stage computations as two CasADi ``mapaccum`` loops over small SX
  kernels, compact C, generated and compiled once with the system C compiler into a
  cached shared library (:mod:`.compiled`) and loaded with ``casadi.external`` (the
  ``rti_c`` solver).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import casadi as ca
import numpy as np

from rwbike_plant.model import N_STATES

from .base import StrategyConfig
from .compiled import SharedLibrary, shared_library
from .nmpc_model import linearised_step, rk4_map
from .qp import BoxQp

#: The forms of ``qp_data``.
FORMS = ('flat', 'loop')


def qp_data_function(config: StrategyConfig, Q_N: np.ndarray, substeps: int,
                     cost_scale: float, form: str = 'flat', name: str = 'qp_data') -> ca.Function:
    """``qp_data(x0, U) -> (H, f)``: the Gauss–Newton QP of the real-time iteration.

    Parameters
    ----------
    config : StrategyConfig
        Model, weights, horizon N, period δ.
    Q_N : numpy.ndarray, shape (4, 4)
        Terminal weight.
    substeps : int
        RK4 steps per interval.
    cost_scale : float
        The cost is divided by it (the NLP's scaling).
    form : {'flat', 'loop'}
        See the module doc; both give the same numbers.
    name : str
        Name of the CasADi function (and of its C symbol).

    Returns
    -------
    casadi.Function
        Inputs ``x0`` (4) and ``U`` (N); outputs ``H`` (N × N, dense, symmetric) and ``f``
        (N).
    """
    if form not in FORMS:
        raise ValueError(f'unknown form {form!r}; allowed: {list(FORMS)}')
    lin = linearised_step(rk4_map(config.params, config.dt_s, substeps))
    Q = ca.DM(config.Q) / cost_scale
    R = config.r / cost_scale
    Q_N = ca.DM(Q_N) / cost_scale
    build = _flat if form == 'flat' else _loop
    x0, U, H, g = build(lin, Q, R, Q_N, config.horizon)
    H = ca.densify(H)
    return ca.Function(name, [x0, U], [H, ca.densify(g - ca.mtimes(H, U))],
                       ['x0', 'U'], ['H', 'f'])


def _flat(lin, Q, R, Q_N, N):
    """All stages unrolled (SX). H_ij = 2 B_iᵀ (A_j ⋯ A_{i+1})ᵀ P_j B_j for i ≤ j, with
    P_{N-1} = Q_N, P_{j-1} = Q + A_jᵀ P_j A_j; g_i = 2 (R u_i + B_iᵀ λ_i), λ_{N-1} = Q_N x_N,
    λ_{i-1} = Q x_i + A_iᵀ λ_i."""
    x0, U = ca.SX.sym('x0', N_STATES), ca.SX.sym('U', N)
    xs, As, Bs = [x0], [], []
    for k in range(N):
        x_next, A, B = lin(xs[-1], U[k])
        xs.append(x_next)
        As.append(A)
        Bs.append(B)
    P = [None] * N
    P[N - 1] = Q_N
    for j in range(N - 1, 0, -1):
        P[j - 1] = Q + ca.mtimes([As[j].T, P[j], As[j]])
    H = [[None] * N for _ in range(N)]
    for j in range(N):
        v = ca.mtimes(P[j], Bs[j])
        H[j][j] = 2 * (R + ca.mtimes(Bs[j].T, v))
        for i in range(j - 1, -1, -1):
            v = ca.mtimes(As[i + 1].T, v)
            H[i][j] = H[j][i] = 2 * ca.mtimes(Bs[i].T, v)
    lam = [None] * N
    lam[N - 1] = ca.mtimes(Q_N, xs[N])
    for i in range(N - 1, 0, -1):
        lam[i - 1] = ca.mtimes(Q, xs[i]) + ca.mtimes(As[i].T, lam[i])
    g = ca.vertcat(*[2 * (R * U[i] + ca.mtimes(Bs[i].T, lam[i])) for i in range(N)])
    return x0, U, ca.blockcat(H), g


def _loop(lin, Q, R, Q_N, N):
    """The same recursion as :func:`_flat` as two loops (MX ``mapaccum``).

    Backwards over i, the state ``W`` (n × N) holds in column j ≥ i the vector
    ``(A_j ⋯ A_{i+1})ᵀ P_j B_j``, so row i of the upper triangle of H is ``2 B_iᵀ W``.
    """
    n = N_STATES
    forward = lin.mapaccum('forward', N)   # x_k accumulated; A_k, B_k stacked
    W, P, lam = ca.SX.sym('W', n, N), ca.SX.sym('P', n, n), ca.SX.sym('lam', n)
    B, A = ca.SX.sym('B', n), ca.SX.sym('A', n, n)
    x, u, e = ca.SX.sym('x', n), ca.SX.sym('u'), ca.SX.sym('e', 1, N)
    W_i = W + ca.mtimes(ca.mtimes(P, B), e)
    stage = ca.Function('backward_stage', [W, P, lam, B, A, x, u, e], [
        ca.mtimes(A.T, W_i), Q + ca.mtimes([A.T, P, A]), ca.mtimes(Q, x) + ca.mtimes(A.T, lam),
        2 * ca.mtimes(B.T, W_i) + 2 * R * e, 2 * (R * u + ca.mtimes(B.T, lam))])
    backward = stage.mapaccum('backward', N, 3)
    x0, U = ca.MX.sym('x0', n), ca.MX.sym('U', N)
    X_next, As, Bs = forward(x0, U.T)        # x_1 … x_N; A_0 … A_{N-1}; B_0 … B_{N-1}
    X = ca.horzcat(x0, X_next[:, :N - 1])   # x_0 … x_{N-1}
    rev = list(range(N - 1, -1, -1))
    A_rev = ca.horzcat(*[As[:, n * k:n * (k + 1)] for k in rev])
    unit_rev = ca.DM.eye(N)[rev, :]          # row k: e_{rev[k]}
    x_N = X_next[:, N - 1]
    _, _, _, rows, g_rev = backward(ca.DM.zeros(n, N), Q_N, ca.mtimes(Q_N, x_N), Bs[:, rev],
                                    A_rev, X[:, rev], U.T[:, rev],
                                    ca.reshape(unit_rev.T, 1, N * N))
    upper = ca.reshape(rows, N, N).T[rev, :]
    H = upper + upper.T - ca.diag(ca.diag(upper))
    return x0, U, H, g_rev[0, rev].T


def compiled_qp_data(config: StrategyConfig, Q_N: np.ndarray, substeps: int,
                     cost_scale: float) -> tuple[ca.Function, SharedLibrary]:
    """The ``'loop'`` form of :func:`qp_data_function` compiled to C, from the cache.

    Returns
    -------
    function : casadi.Function
        The compiled function (``casadi.external``).
    library : SharedLibrary
        Where it is and whether this call built it.

    Raises
    ------
    rwbike_control.strategies.compiled.BuildError
        No compiler, or the build failed (the message names the cause).
    """
    manifest = {
        'what': 'rwbike rti_c: Gauss-Newton QP data of the NMPC (qp_data(x0, U) -> H, f)',
        'casadi_version': ca.__version__,
        'model_parameters': dataclasses.asdict(config.params),
        'horizon': config.horizon, 'q_diag': list(config.q_diag), 'r': config.r,
        'terminal_weight': np.asarray(Q_N).tolist(), 'dt_s': config.dt_s,
        'substeps': int(substeps), 'cost_scale': float(cost_scale), 'form': 'loop',
    }
    # A name of its own per manifest: two libraries loaded in one process (a rebuild in
    # the controller) never share a symbol.
    digest = hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()[:16]
    name = f'rwbike_rti_{digest}'
    function = qp_data_function(config, Q_N, substeps, cost_scale, form='loop', name=name)
    generator = ca.CodeGenerator(f'{name}.c', {'with_header': False})
    generator.add(function)
    library = shared_library(name, generator.dump(), manifest)
    return ca.external(name, str(library.path)), library


class RtiSolver:
    """The real-time iteration: one Gauss–Newton QP per :meth:`step`, from the shifted plan.

    Parameters
    ----------
    qp_data : casadi.Function
        From :func:`qp_data_function` or :func:`compiled_qp_data`.
    horizon : int
        N.
    voltage_limit_v : float
        Input bound.
    iter_limit : int
        DAQP's iteration limit per QP.

    Attributes
    ----------
    plan : numpy.ndarray, shape (N,)
        The last solution (the next step starts from it shifted by one interval).
    """

    def __init__(self, qp_data: ca.Function, horizon: int, voltage_limit_v: float,
                 iter_limit: int):
        n = horizon
        self._x0, self._guess = np.zeros(N_STATES), np.zeros(n)
        self._H, self._f = np.zeros((n, n)), np.zeros(n)
        self._buffer, self._evaluate = qp_data.buffer()
        self._buffer.set_arg(0, memoryview(self._x0))
        self._buffer.set_arg(1, memoryview(self._guess))
        self._buffer.set_res(0, memoryview(self._H))
        self._buffer.set_res(1, memoryview(self._f))
        self._function = qp_data   # the buffer needs it alive
        self._evaluate()
        if not np.all(np.isfinite(self._H)):
            raise ValueError('the real-time iteration QP is not finite at the upright state')
        self._qp = BoxQp(self._H, np.full(n, -voltage_limit_v), np.full(n, voltage_limit_v),
                         iter_limit)
        self.plan = np.zeros(n)
        self._seeded = True   # the guess is the plan itself (not shifted)

    def seed(self, plan: np.ndarray) -> None:
        """Start the next step from ``plan`` (not shifted) and an empty active set."""
        self.plan = np.array(plan, dtype=float)
        self._guess[:] = self.plan
        self._qp.cold_start()
        self._seeded = True

    def step(self, x: np.ndarray) -> tuple[np.ndarray, int, int]:
        """One iteration at the measured state ``x``.

        Returns
        -------
        U : numpy.ndarray, shape (N,)
            The new plan (kept in :attr:`plan` when DAQP solved the QP).
        flag : int
            DAQP's exit flag (≥ 1: solved).
        iterations : int
            DAQP's active-set iterations.
        """
        self._x0[:] = x
        if not self._seeded:
            self._guess[:-1] = self.plan[1:]
            self._guess[-1] = self.plan[-1]
        self._seeded = False
        self._evaluate()
        U, flag, iterations = self._qp.solve(self._f, self._H)
        if flag >= 1:
            self.plan = U
        return U, flag, iterations
