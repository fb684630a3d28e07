"""The solver choices of the MPC strategies: their names and defaults, defined once.

The ``lmpc_solver``/``nmpc_solver`` node parameters, the ``rwbike`` options and the bench
all take their choices from here. ``docs/benchmarks.md`` has the measurements behind the
defaults: the fastest variant whose first input is within 1e-3 V of a tightly converged
IPOPT answer and that needs nothing beyond the pinned packages (so not ``rti_c``, which
needs a C compiler).

No heavy imports (this module is read by parameter validation and argument parsing).
"""

from __future__ import annotations

from .compiled import compiler_problem

#: QP solvers of the linear MPC: OSQP (ADMM, warm-started) or DAQP (dual active set).
LMPC_SOLVERS = ('osqp', 'daqp')
#: Solvers of the nonlinear MPC: ``sqp`` (CasADi sqpmethod + qrqp, iterated to
#: convergence), ``rti`` (one Gauss–Newton SQP iteration per tick, QP data from CasADi's
#: virtual machine, QP by DAQP), ``rti_c`` (the same with the QP data compiled to C),
#: ``ipopt`` (interior point, to convergence).
NMPC_SOLVERS = ('sqp', 'rti', 'rti_c', 'ipopt')
#: Solvers that compile generated C code when they are set up (they need a C compiler).
COMPILED_SOLVERS = ('rti_c',)
DEFAULT_LMPC_SOLVER = 'daqp'
DEFAULT_NMPC_SOLVER = 'rti'

#: strategy -> its solver names (strategies without a choice are absent).
SOLVERS = {'lmpc': LMPC_SOLVERS, 'nmpc': NMPC_SOLVERS}

#: What the choices mean, in one sentence each (parameter descriptions, ``--help``).
LMPC_SOLVER_HELP = ('QP solver of the LMPC: daqp (dual active set, from the last active set) '
                    'or osqp (ADMM, from the shifted plan).')
NMPC_SOLVER_HELP = ('Solver of the NMPC: rti (one Gauss-Newton SQP iteration per tick from '
                    'the shifted plan), rti_c (the same, its QP data compiled to C once and '
                    'cached; needs a C compiler), sqp (CasADi sqpmethod + qrqp to '
                    'convergence, the paper\'s method) or ipopt.')
#: strategy -> its default solver, and the sentence about its choices.
DEFAULT_SOLVERS = {'lmpc': DEFAULT_LMPC_SOLVER, 'nmpc': DEFAULT_NMPC_SOLVER}
SOLVER_HELP = {'lmpc': LMPC_SOLVER_HELP, 'nmpc': NMPC_SOLVER_HELP}


def check_solver(strategy: str, solver: str) -> str:
    """Return ``solver`` if strategy ``strategy`` has it; ValueError naming the choices.

    Parameters
    ----------
    strategy : {'lmpc', 'nmpc'}
    solver : str

    Raises
    ------
    ValueError
        An unknown strategy, or a solver name that is not one of its :data:`SOLVERS`.
    """
    if strategy not in SOLVERS:
        raise ValueError(f'strategy {strategy!r} has no solver choice; those that have one: '
                         f'{list(SOLVERS)}')
    if solver not in SOLVERS[strategy]:
        raise ValueError(f'unknown {strategy.upper()} solver {solver!r}; allowed: '
                         f'{list(SOLVERS[strategy])}')
    return solver


def solver_problem(solver: str) -> str:
    """Why ``solver`` cannot be set up on this machine, found cheaply; '' when it can.

    Only the compiled solvers can be missing something (a C compiler); whether their build
    then succeeds is known only by building.
    """
    if solver in COMPILED_SOLVERS:
        problem = compiler_problem()
        return f'{solver} needs a C compiler: {problem}' if problem else ''
    return ''
