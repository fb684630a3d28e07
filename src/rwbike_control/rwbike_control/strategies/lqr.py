"""Linear quadratic regulator, the paper's Section 3.1 and 4.1 (no ROS dependency).

The paper's printed gain ``K = [-435.5414, -92.4958, -0.0095, -1.1245]`` is the *discrete*
design: the DARE on the Euler-discretised model (eq. (18), δ = 0.01 s) with
``Q = diag(1000, 0, 0.001, 0)``, ``R = 10`` and the ``paper`` preset. The continuous design
of eqs. (14)–(16) (CARE) is available too (``dt=None``).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg

from rwbike_plant.model import DISCRETISATIONS, N_INPUTS, N_STATES, discretise, linear_model

from .base import ControlResult, Strategy, StrategyConfig


def _check_weights(A, B, Q, R):
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    Q = np.asarray(Q, dtype=float)
    R = np.atleast_2d(np.asarray(R, dtype=float))
    n = A.shape[0] if A.ndim == 2 else -1
    if A.ndim != 2 or A.shape != (n, n):
        raise ValueError(f'A must be a square matrix, got shape {A.shape}')
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f'B must have {n} rows, got shape {B.shape}')
    m = B.shape[1]
    if Q.shape != (n, n):
        raise ValueError(f'Q must have shape {(n, n)}, got {Q.shape}')
    if R.shape != (m, m):
        raise ValueError(f'R must have shape {(m, m)}, got {R.shape}')
    for name, mat in (('A', A), ('B', B), ('Q', Q), ('R', R)):
        if not np.all(np.isfinite(mat)):
            raise ValueError(f'{name} must be finite, got {mat.tolist()}')
    if not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) < -1e-12 * max(1.0, abs(Q).max()):
        raise ValueError(f'Q must be symmetric positive semi-definite, got {Q.tolist()}')
    if not np.allclose(R, R.T) or np.min(np.linalg.eigvalsh(R)) <= 0:
        raise ValueError(f'R must be symmetric positive definite, got {R.tolist()}')
    return A, B, Q, R


def solve_riccati(A, B, Q, R, dt: float | None = None,
                  method: str = 'euler') -> np.ndarray:
    """Solve the LQR Riccati equation: continuous (CARE, eq. (16)) or discrete (DARE).

    Parameters
    ----------
    A, B : array_like
        Continuous-time model ``ẋ = A x + B u``, shapes (n, n) and (n, m).
    Q : array_like, shape (n, n)
        State weight, symmetric positive semi-definite.
    R : array_like, shape (m, m) or scalar
        Input weight, symmetric positive definite.
    dt : float or None
        ``None``: continuous design. Otherwise the sampling time δ (s) of a discrete design
        on the model discretised with ``method``.
    method : {'euler', 'zoh'}
        Discretisation for the discrete design (``'euler'`` is the paper's eq. (18)).

    Returns
    -------
    numpy.ndarray, shape (n, n)
        The stabilising solution: ``S`` of eq. (16), or the discrete ``P`` (which is also the
        MPC terminal weight ``Q_N`` of eq. (19)).

    Raises
    ------
    ValueError
        Bad shapes, non-finite or indefinite weights, unknown method, non-positive ``dt``, or
        no stabilising solution.
    """
    A, B, Q, R = _check_weights(A, B, Q, R)
    try:
        if dt is None:
            P = scipy.linalg.solve_continuous_are(A, B, Q, R)
        else:
            Ad, Bd = discretise(A, B, dt, method)
            P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith(('dt ', 'unknown discretisation')):
            raise
        raise ValueError(f'the Riccati equation has no stabilising solution for these '
                         f'weights (Q={np.diag(Q).tolist()}, R={R.tolist()}): {exc}') from None
    if not np.all(np.isfinite(P)):
        raise ValueError('the Riccati solution is not finite for these weights')
    return P


def design_lqr(A, B, Q, R, dt: float | None = None, method: str = 'euler') -> np.ndarray:
    """LQR gain ``K`` for the control law ``u = -K x``.

    Parameters
    ----------
    A, B : array_like
        Continuous-time model ``ẋ = A x + B u`` (eq. (11)).
    Q, R : array_like
        Weights of eq. (14) (no cross term: ``M = 0``).
    dt : float or None
        ``None``: continuous design, ``K = R⁻¹ Bᵀ S`` (eqs. (15)–(16)). Otherwise a discrete
        design at sampling time δ = ``dt`` (s): ``K = (R + BdᵀPBd)⁻¹ BdᵀPAd`` with ``P`` the
        DARE solution on the discretised model.
    method : {'euler', 'zoh'}
        Discretisation of the discrete design (``'euler'`` = eq. (18)).

    Returns
    -------
    numpy.ndarray, shape (m, n)
        The gain; shape (1, 4) for the bike.

    Raises
    ------
    ValueError
        As :func:`solve_riccati`.
    """
    A, B, Q, R = _check_weights(A, B, Q, R)
    P = solve_riccati(A, B, Q, R, dt, method)
    if dt is None:
        return np.linalg.solve(R, B.T @ P)
    Ad, Bd = discretise(A, B, dt, method)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


class LqrStrategy(Strategy):
    """Saturated state feedback ``V = sat(-K x)`` (eq. (29)).

    Parameters
    ----------
    config : StrategyConfig
        Weights, sampling time ``dt_s`` (for the discrete design), voltage limit, model.
    continuous : bool, optional
        ``True``: the continuous (CARE) design; ``False`` (default): the discrete DARE design
        at ``config.dt_s``, which gives the paper's K.
    discretisation : {'euler', 'zoh'}, optional
        Discretisation of the discrete design; ``'euler'`` is the paper's eq. (18).

    Attributes
    ----------
    K : numpy.ndarray, shape (1, 4)
        The gain.
    P : numpy.ndarray, shape (4, 4)
        The Riccati solution of the design (the discrete one is the MPC terminal weight).
    """

    name = 'lqr'

    def __init__(self, config: StrategyConfig | None = None, continuous: bool = False,
                 discretisation: str = 'euler'):
        config = StrategyConfig() if config is None else config
        if not isinstance(config, StrategyConfig):
            raise ValueError(f'config must be a StrategyConfig, got {type(config).__name__}')
        if discretisation not in DISCRETISATIONS:
            raise ValueError(f'unknown discretisation {discretisation!r}; allowed: '
                             f'{list(DISCRETISATIONS)}')
        super().__init__(config)
        self.continuous = bool(continuous)
        self.discretisation = discretisation
        A, B = linear_model(config.params)
        dt = None if self.continuous else config.dt_s
        self.P = solve_riccati(A, B, config.Q, config.R, dt, discretisation)
        self.K = design_lqr(A, B, config.Q, config.R, dt, discretisation)
        assert self.K.shape == (N_INPUTS, N_STATES)

    def unsaturated(self, state) -> float:
        """The linear law ``-K x`` without saturation (V), for a checked state."""
        return float(-(self.K @ np.asarray(state, dtype=float))[0])

    def compute(self, state) -> ControlResult:
        """Return ``sat(-K x)``; status ``'saturated'`` when the limit clipped it."""
        start = time.perf_counter()
        x = self._checked(state)
        raw = self.unsaturated(x)
        voltage = self._clip(raw)
        status = 'saturated' if voltage != raw else 'ok'
        return ControlResult(voltage=voltage, success=True, status=status,
                             solve_time_s=time.perf_counter() - start, iterations=0)
