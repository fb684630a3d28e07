"""The bench's ``core`` section: one control computation per strategy, solver and horizon.

What ``make bench`` prints in its core section (:func:`core_section`; the rows are
:func:`core_rows`). For each horizon N (5, 20, 50 by default):

1. **The reference**: the NMPC solved by IPOPT to a tight tolerance (1e-14, bounds not
   relaxed) runs the offline closed
   loop (:func:`rwbike_control.closed_loop.simulate`: nonlinear plant, RK4 1 ms, 100 Hz
   zero-order hold, ±12 V) from the initial tilt (3° by default). Its states at the control
   instants are *the states* of every row of this N; its first inputs are the NMPC
   reference. The LMPC reference is the LMPC's QP solved by IPOPT on the same states.
2. **Every variant** (``lmpc/osqp``, ``lmpc/daqp``, ``nmpc/sqp``, ``nmpc/rti``,
   ``nmpc/rti_c``, ``nmpc/ipopt`` with its own default tolerance) is built once, reset from
   the first state and fed the states in order, as in the closed loop; each
   ``strategy.compute`` call is timed with a ``perf_counter`` pair. ``max_diff_v`` is the
   largest |ΔV| between its first input and its strategy's reference on the same state;
   ``failures`` the solves that reported failure. LQR (one row, ``lqr``) is timed on the
   states of the first horizon, its ``max_diff_v`` against the LMPC reference (whose
   unconstrained law it is).

Ratios to LQR (``median_x_lqr``) are the figures to read: the machine is shared, so the LQR
is timed beside every row, by turns of :data:`BLOCK_TICKS` ticks on the same states, and
each row's median is divided by the median of the LQR calls beside it.
``docs/benchmarks.md`` has a table and how to read it.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from rwbike_bringup.bench.framework import Section
from rwbike_control import closed_loop
from rwbike_control.strategies import (
    SOLVERS,
    STRATEGIES,
    Strategy,
    StrategyConfig,
    make_strategy,
    solver_problem,
)
from rwbike_control.strategies.compiled import BuildError
from rwbike_control.strategies.lmpc import LmpcStrategy
from rwbike_plant.model import linear_model, preset

#: The horizons of the core section.
HORIZONS = (5, 20, 50)
#: Control ticks per strategy of the core section (``--ticks``), and with ``--quick``.
DEFAULT_TICKS = 1000
QUICK_TICKS = 100
#: The columns of a row, in print order.
COLUMNS = ('item', 'ticks', 'median_us', 'p99_us', 'max_us', 'median_x_lqr', 'failures',
           'max_diff_v')
#: The NMPC solver whose tightly converged run is the reference, and its tolerance (the
#: ``ipopt`` variant's default is 1e-10; at that the first input can be 1e-4 V off).
REFERENCE_SOLVER = 'ipopt'
REFERENCE_TOL = 1e-14
#: IPOPT's tolerance on the LMPC reference QP (its cost scaled to O(1)).
LMPC_REFERENCE_TOL = 1e-12
#: The plant's RK4 step in the closed loop (s).
PHYSICS_STEP_S = 0.001


def item_name(strategy: str, solver: str | None = None, horizon: int | None = None) -> str:
    """The ``item`` of a row: ``'<strategy>/<solver> N=<horizon>'``, or ``'lqr'``."""
    return strategy if solver is None else f'{strategy}/{solver} N={horizon}'


def percentile_stats(samples_s) -> dict:
    """Median, p99 and max of time samples (s), as microseconds."""
    arr = np.asarray(samples_s, dtype=float)
    return {
        'median_us': float(np.median(arr) * 1e6),
        'p99_us': float(np.percentile(arr, 99) * 1e6),
        'max_us': float(np.max(arr) * 1e6),
    }


def time_calls(func: Callable[[], object], count: int) -> np.ndarray:
    """Time ``count`` calls of ``func`` one by one with a ``perf_counter`` pair each (s)."""
    samples = np.empty(count)
    clock = time.perf_counter
    for i in range(count):
        start = clock()
        func()
        samples[i] = clock() - start
    return samples


class TimedStrategy(Strategy):
    """Wraps a strategy and records the wall time of each ``compute`` call and its input.

    Only ``compute`` is timed (a ``perf_counter`` pair around it); the closed loop and the
    plant integration around it are not.
    """

    def __init__(self, inner: Strategy):
        super().__init__(inner.config)
        self.inner = inner
        self.name = inner.name
        self.samples_s: list[float] = []
        self.voltages: list[float] = []
        self.failures = 0

    def compute(self, state):
        start = time.perf_counter()
        result = self.inner.compute(state)
        self.samples_s.append(time.perf_counter() - start)
        self.voltages.append(result.voltage)
        if not result.success:
            self.failures += 1
        return result

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        self.inner.reset(state, last_voltage)


@dataclass(frozen=True)
class Reference:
    """The states of one horizon and the reference first inputs on them.

    Attributes
    ----------
    horizon : int
    states : numpy.ndarray, shape (K, 4)
        The reference closed loop's states at its control instants.
    nmpc_v : numpy.ndarray, shape (K,)
        The tightly converged NMPC's first inputs (V).
    lmpc_v : numpy.ndarray, shape (K,)
        The tightly converged LMPC's first inputs (V).
    failures : int
        Reference solves that reported failure (NMPC and LMPC).
    """

    horizon: int
    states: np.ndarray
    nmpc_v: np.ndarray
    lmpc_v: np.ndarray
    failures: int


def lmpc_reference(lmpc: LmpcStrategy, states: np.ndarray) -> tuple[np.ndarray, int]:
    """The LMPC's QP (25) solved by IPOPT, tightly, at each state; (first inputs, failures)."""
    N = lmpc.horizon
    scale = float(np.max(np.abs(lmpc.H)))
    U, x = ca.SX.sym('U', N), ca.SX.sym('x', 4)
    cost = (0.5 * ca.bilin(ca.DM(lmpc.H), U, U) + ca.dot(ca.mtimes(ca.DM(lmpc.F.T), x), U))
    solver = ca.nlpsol('lmpc_reference', 'ipopt', {'x': U, 'p': x, 'f': cost / scale},
                       {'print_time': False, 'error_on_fail': False,
                        'ipopt': {'print_level': 0, 'sb': 'yes', 'tol': LMPC_REFERENCE_TOL,
                                  'bound_relax_factor': 0.0, 'max_iter': 500}})
    lim = lmpc.config.voltage_limit_v
    firsts, failures = np.empty(len(states)), 0
    for k, state in enumerate(states):
        sol = solver(x0=np.zeros(N), p=state, lbx=-lim, ubx=lim)
        failures += not solver.stats()['success']
        firsts[k] = float(sol['x'][0])
    return firsts, failures


def reference(horizon: int, tilt_deg: float, ticks: int) -> Reference:
    """Run the reference closed loop of ``horizon`` and solve both references on its states."""
    config = StrategyConfig(preset='paper', horizon=horizon)
    timed = TimedStrategy(make_strategy('nmpc', config, solver=REFERENCE_SOLVER,
                                        max_iter=500, tol=REFERENCE_TOL))
    trajectory = closed_loop.simulate(
        timed, closed_loop.initial_state(tilt_deg), duration_s=ticks * config.dt_s,
        params=config.params, control_period_s=config.dt_s, physics_step_s=PHYSICS_STEP_S,
        voltage_limit_v=config.voltage_limit_v)
    index = np.rint(trajectory.t_control / PHYSICS_STEP_S).astype(int)
    states = trajectory.x[index]
    lmpc_v, lmpc_failures = lmpc_reference(make_strategy('lmpc', config), states)
    return Reference(horizon=horizon, states=states, nmpc_v=np.array(timed.voltages),
                     lmpc_v=lmpc_v, failures=timed.failures + lmpc_failures)


#: Ticks per block of :func:`measure`: a row and its LQR yardstick take turns by blocks.
BLOCK_TICKS = 50


def measure(strategy: Strategy, states: np.ndarray, expected_v: np.ndarray, item: str,
            yardstick: Strategy) -> dict:
    """Time ``strategy.compute`` over ``states`` in order; its row against ``expected_v``.

    The states go by blocks of :data:`BLOCK_TICKS`: the strategy computes a block, then
    ``yardstick`` (the LQR) computes the same block, each call timed. The yardstick thus
    runs under the load of the same seconds of the machine, with its caches as warm as in
    a loop of its own (one call beside each call would time it after the heavy solver had
    evicted them); ``median_x_lqr`` is the ratio of the two medians.
    """
    strategy.reset(states[0], 0.0)
    count = len(states)
    samples, beside, voltages, failures = np.empty(count), np.empty(count), np.empty(count), 0
    clock = time.perf_counter
    for first in range(0, count, BLOCK_TICKS):
        block = range(first, min(count, first + BLOCK_TICKS))
        for k in block:
            start = clock()
            result = strategy.compute(states[k])
            samples[k] = clock() - start
            voltages[k] = result.voltage
            failures += not result.success
        for k in block:
            start = clock()
            yardstick.compute(states[k])
            beside[k] = clock() - start
    stats = percentile_stats(samples)
    return {'item': item, 'ticks': count, **stats,
            'median_x_lqr': stats['median_us'] / (float(np.median(beside)) * 1e6),
            'failures': failures, 'max_diff_v': float(np.max(np.abs(voltages - expected_v)))}


def _references_rows(count: int) -> list[dict]:
    """Plain operations timed like the strategies, the floor of every figure."""
    A, _ = linear_model(preset('paper'))
    x = np.array([0.05, 0.0, 0.0, 0.0])
    rows = []
    for name, func in (('empty Python call', lambda: None),
                       ('numpy 4x4 mat-vec', lambda: A @ x)):
        rows.append({'item': f'reference: {name}', 'ticks': count,
                     **percentile_stats(time_calls(func, count)), 'failures': 0})
    return rows


def core_rows(ticks: int, tilt_deg: float = 3.0, horizons: Sequence[int] = HORIZONS,
              strategies: Iterable[str] = STRATEGIES,
              solvers: Iterable[str] | None = None) -> tuple[list[dict], list[str]]:
    """The rows and notes of the core section.

    Parameters
    ----------
    ticks : int
        Control ticks of each closed loop (100 Hz), ≥ 1.
    tilt_deg : float
        Initial tilt of the reference closed loops (deg).
    horizons : sequence of int
        The horizons N.
    strategies : iterable of str
        Which MPC strategies get rows (default all); the LQR row, the yardstick of the
        ratios, is always there.
    solvers : iterable of str, optional
        Only these solvers of the MPCs (default all of :data:`SOLVERS`).

    Returns
    -------
    rows : list of dict
        Keys among :data:`COLUMNS`.
    notes : list of str
    """
    strategies = [s for s in STRATEGIES if s in set(strategies)]
    wanted = None if solvers is None else set(solvers)
    rows, notes = _references_rows(ticks), []
    refs: dict[int, Reference] = {}
    # LQR alone needs the states of one horizon only.
    for horizon in horizons if any(s in SOLVERS for s in strategies) else horizons[:1]:
        refs[horizon] = reference(horizon, tilt_deg, ticks)
    first = refs[horizons[0]]
    # LQR is the yardstick of every ratio: always measured, and timed beside every row.
    lqr = make_strategy('lqr', StrategyConfig(preset='paper'))
    rows.append(measure(make_strategy('lqr', StrategyConfig(preset='paper')), first.states,
                        first.lmpc_v, item_name('lqr'), lqr))
    lqr_median = rows[-1]['median_us']
    for strategy in (s for s in strategies if s in SOLVERS):
        for solver in SOLVERS[strategy]:
            if wanted is not None and solver not in wanted:
                continue
            for horizon in horizons:
                ref = refs[horizon]
                item = item_name(strategy, solver, horizon)
                problem = solver_problem(solver)
                try:
                    if problem:
                        raise BuildError(problem)
                    built = make_strategy(strategy, StrategyConfig(preset='paper',
                                                                   horizon=horizon),
                                          solver=solver)
                except BuildError as exc:
                    notes.append(f'{item}: not measured: {exc}')
                    continue
                expected = ref.nmpc_v if strategy == 'nmpc' else ref.lmpc_v
                rows.append(measure(built, ref.states, expected, item, lqr))
    for row in rows[:2]:   # the plain references are timed on their own: against the LQR row
        row['median_x_lqr'] = row['median_us'] / lqr_median
    reference_failures = sum(r.failures for r in refs.values())
    notes[:0] = [
        f'states: the closed loop of the NMPC solved by {REFERENCE_SOLVER} (tol '
        f'{REFERENCE_TOL:g}) from '
        f'{tilt_deg:g} deg, {ticks} ticks at 100 Hz, nonlinear plant (RK4 1 ms), +-12 V, per '
        'horizon; every row is fed those states in order. Only strategy.compute is timed '
        '(a perf_counter pair).',
        'max_diff_v: largest |first input - reference| on those states (V); references: that '
        f'NMPC run and the LMPC QP solved by IPOPT (tol {LMPC_REFERENCE_TOL:g}); lqr against '
        f'the LMPC reference (N = {horizons[0]}).',
        'median_x_lqr: the median over that of the LQR timed beside it (by turns of '
        f'{BLOCK_TICKS} ticks on the same states: both under the load of the same seconds); '
        f'the figure to read. Reference solves that failed: {reference_failures}.',
    ]
    return rows, notes


def core_section(options: argparse.Namespace) -> Section:
    """The ``core`` section: one control computation per strategy, solver and horizon.

    Options used: ``ticks``, ``quick``, ``tilt_deg``, ``horizon``, ``strategy``, ``solver``
    (see :func:`rwbike_bringup.bench.cli.build_parser`).
    """
    ticks = options.ticks or (QUICK_TICKS if options.quick else DEFAULT_TICKS)
    rows, notes = core_rows(ticks, tilt_deg=options.tilt_deg,
                            horizons=options.horizon or HORIZONS,
                            strategies=options.strategy or STRATEGIES,
                            solvers=options.solver)
    return Section(name='core', title=f'core: one control computation per strategy, solver '
                   f'and horizon (states of the {options.tilt_deg:g} deg closed loop)',
                   columns=list(COLUMNS), rows=rows, notes=notes)
