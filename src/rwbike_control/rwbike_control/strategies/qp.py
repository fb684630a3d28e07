"""A dense QP with box bounds, set up once and solved by DAQP each tick (no ROS).

``min ½ uᵀ H u + fᵀ u  s.t.  lower ≤ u ≤ upper``: the condensed LMPC of eqs. (21)–(25)
(fixed H, a new f each tick) and the Gauss–Newton QP of the real-time-iteration NMPC (a new
H and f each tick). DAQP (a dual active-set method) keeps its workspace and its active set
between solves, so a tick whose active set is the previous one takes a single iteration.
"""

from __future__ import annotations

import daqp
import numpy as np

#: DAQP's exit flags (its documentation), as status words.
EXIT_STATUS = {
    1: 'solved', 2: 'solved (soft constraints)', -1: 'infeasible', -2: 'cycling',
    -3: 'unbounded', -4: 'iteration limit', -5: 'not convex',
    -6: 'overdetermined initial active set',
}


def exit_status(flag: int) -> str:
    """DAQP's exit flag as a word (``'solved'`` for 1)."""
    return EXIT_STATUS.get(int(flag), f'DAQP exit flag {int(flag)}')


class BoxQp:
    """A DAQP workspace for one QP size.

    Parameters
    ----------
    H : numpy.ndarray, shape (n, n)
        A positive definite Hessian (the first one; :meth:`solve` may change it).
    lower, upper : numpy.ndarray, shape (n,)
        The bounds (fixed).
    iter_limit : int
        DAQP's iteration limit (≥ 1); a solve that reaches it fails (``'iteration limit'``).

    Raises
    ------
    ValueError
        If DAQP refuses the problem (e.g. H is not positive definite).
    """

    def __init__(self, H: np.ndarray, lower: np.ndarray, upper: np.ndarray, iter_limit: int):
        self.size = int(H.shape[0])
        self._model = daqp.Model()
        flag, _ = self._model.setup(np.ascontiguousarray(H, dtype=float), np.zeros(self.size),
                                    np.zeros((0, self.size)), np.asarray(upper, dtype=float),
                                    np.asarray(lower, dtype=float))
        if flag < 0:
            raise ValueError(f'DAQP refused the QP ({self.size} variables): {exit_status(flag)}')
        self._model.settings = {'iter_limit': int(iter_limit)}
        self._cold = np.zeros(self.size, dtype=np.int32)

    def solve(self, f: np.ndarray, H: np.ndarray | None = None) -> tuple[np.ndarray, int, int]:
        """Solve with linear term ``f`` (and a new Hessian ``H`` if given).

        Returns
        -------
        u : numpy.ndarray, shape (n,)
            The minimiser (meaningful when ``flag`` ≥ 1).
        flag : int
            DAQP's exit flag (:func:`exit_status`).
        iterations : int
        """
        if H is None:
            self._model.update(f=f)
        else:
            self._model.update(H=H, f=f)
        u, _, flag, info = self._model.solve()
        return u, int(flag), int(info['iterations'])

    def cold_start(self) -> None:
        """Forget the active set: the next solve starts with no bound active."""
        self._model.update(sense=self._cold)
