"""Control strategies (LQR, linear MPC, nonlinear MPC) behind one interface and a factory.

``make_strategy('lqr' | 'lmpc' | 'nmpc', config, **options)`` builds one; the MPCs take a
``solver`` option whose choices are :data:`LMPC_SOLVERS` and :data:`NMPC_SOLVERS`
(:mod:`.solvers`, the one place they are defined).
"""

from __future__ import annotations

import inspect

from .base import ControlResult, Strategy, StrategyConfig
from .lmpc import LmpcStrategy
from .lqr import LqrStrategy
from .nmpc import NmpcStrategy
from .solvers import (
    COMPILED_SOLVERS,
    DEFAULT_LMPC_SOLVER,
    DEFAULT_NMPC_SOLVER,
    LMPC_SOLVERS,
    NMPC_SOLVERS,
    SOLVERS,
    check_solver,
    solver_problem,
)

#: Names accepted by the ``strategy`` parameter, the CLI and :func:`make_strategy`.
STRATEGIES = ('lqr', 'lmpc', 'nmpc')

_CLASSES: dict[str, type[Strategy]] = {
    'lqr': LqrStrategy, 'lmpc': LmpcStrategy, 'nmpc': NmpcStrategy}


def strategy_class(name: str) -> type[Strategy]:
    """Return the class implementing strategy ``name``.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`STRATEGIES`.
    """
    if name not in _CLASSES:
        raise ValueError(f'unknown strategy {name!r}; allowed: {list(STRATEGIES)}')
    return _CLASSES[name]


def strategy_options(name: str) -> tuple[str, ...]:
    """Names of the keyword options strategy ``name`` accepts besides ``config``."""
    params = inspect.signature(strategy_class(name).__init__).parameters
    return tuple(p for p in params if p not in ('self', 'config'))


def make_strategy(name: str, config: StrategyConfig | None = None, **options) -> Strategy:
    """Build a strategy by name.

    Parameters
    ----------
    name : {'lqr', 'lmpc', 'nmpc'}
        The strategy.
    config : StrategyConfig, optional
        Weights, horizon, sampling time, voltage limit and model; the paper's values when
        omitted.
    **options
        Strategy-specific options, e.g. ``continuous=True`` or ``discretisation='zoh'`` for
        LQR, ``solver='osqp'`` for LMPC, ``solver='ipopt'`` for NMPC (see
        :func:`strategy_options`).

    Returns
    -------
    Strategy

    Raises
    ------
    ValueError
        Unknown name, unknown option, or a configuration the strategy cannot use.
    """
    cls = strategy_class(name)
    allowed = strategy_options(name)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f'unknown option(s) {unknown} for strategy {name!r}; allowed: '
                         f'{list(allowed)}')
    return cls(StrategyConfig() if config is None else config, **options)


__all__ = ['COMPILED_SOLVERS', 'DEFAULT_LMPC_SOLVER', 'DEFAULT_NMPC_SOLVER', 'LMPC_SOLVERS',
           'NMPC_SOLVERS', 'SOLVERS', 'STRATEGIES', 'ControlResult', 'Strategy',
           'StrategyConfig', 'check_solver', 'make_strategy', 'solver_problem',
           'strategy_class', 'strategy_options']
