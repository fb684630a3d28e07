"""Linear MPC (eqs. (19)-(25), DAQP or OSQP) and nonlinear MPC (CasADi) strategy cores.

Every solver variant (:data:`LMPC_SOLVERS`, :data:`NMPC_SOLVERS`) goes through the same
checks; ``rti_c`` compiles its QP data into the user's cache once (tests/test_solvers.py
checks the cache itself).
"""

import functools
import math

import casadi as ca
import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_control.strategies import (
    LMPC_SOLVERS,
    NMPC_SOLVERS,
    STRATEGIES,
    StrategyConfig,
    make_strategy,
)
from rwbike_control.strategies.lmpc import LmpcStrategy, condensed_qp, prediction_matrices
from rwbike_control.strategies.nmpc_model import rk4_map, symbolic_dynamics
from rwbike_plant.model import PRESETS, discretise, dynamics, integrate, linear_model, preset

PRESET_NAMES = sorted(PRESETS)


@functools.cache
def cached(name, preset_name='paper', solver=None):
    """One strategy per (name, preset, solver) for the property tests (built once)."""
    options = {} if solver is None else {'solver': solver}
    return make_strategy(name, StrategyConfig(preset=preset_name), **options)


#: What each NMPC solver calls a converged solve.
NMPC_SOLVED = {'sqp': 'Solve_Succeeded', 'ipopt': 'Solve_Succeeded', 'rti': 'solved',
               'rti_c': 'solved'}


def lqr_voltage(lqr, x, limit=12.0):
    return float(np.clip(-(lqr.K @ x)[0], -limit, limit))


# --- the condensed QP -------------------------------------------------------------------

def test_prediction_matrices_roll_out_the_model():
    A, B = linear_model(preset('paper'))
    Ad, Bd = discretise(A, B, 0.01)
    N = 5
    G, S = prediction_matrices(Ad, Bd, N)
    assert G.shape == (20, 4) and S.shape == (20, 5)
    rng = np.random.default_rng(1)
    x, U = rng.normal(size=4), rng.normal(size=N)
    xk, rollout = x, []
    for k in range(N):
        xk = Ad @ xk + Bd[:, 0] * U[k]
        rollout.append(xk)
    np.testing.assert_allclose(G @ x + S @ U, np.concatenate(rollout), rtol=1e-12)


@pytest.mark.parametrize('horizon', [1, 5, 12])
def test_condensed_cost_equals_the_sum_of_eq19(horizon):
    cfg = StrategyConfig(horizon=horizon)
    lmpc = LmpcStrategy(cfg)
    H, F = lmpc.H, lmpc.F
    assert np.min(np.linalg.eigvalsh(H)) > 0, 'H must be positive definite'
    G, S = prediction_matrices(lmpc.Ad, lmpc.Bd, horizon)
    rng = np.random.default_rng(horizon)
    for _ in range(3):
        x, U = rng.normal(size=4) * 0.05, rng.normal(size=horizon)
        cost, xk = 0.0, x
        for k in range(horizon):
            cost += xk @ cfg.Q @ xk + cfg.r * U[k] ** 2
            xk = lmpc.Ad @ xk + lmpc.Bd[:, 0] * U[k]
        cost += xk @ lmpc.Q_N @ xk
        Q_bar = np.kron(np.eye(horizon), cfg.Q)
        Q_bar[-4:, -4:] = lmpc.Q_N
        Y = 2 * (cfg.Q + G.T @ Q_bar @ G)
        condensed = 0.5 * U @ H @ U + x @ F @ U + 0.5 * x @ Y @ x
        assert condensed == pytest.approx(cost, rel=1e-9)


def test_condensed_qp_is_the_module_function():
    lmpc = make_strategy('lmpc')
    H, F = condensed_qp(lmpc.Ad, lmpc.Bd, lmpc.config.Q, lmpc.config.R, lmpc.Q_N, 5)
    np.testing.assert_array_equal(H, lmpc.H)
    np.testing.assert_array_equal(F, lmpc.F)


# --- LMPC -------------------------------------------------------------------------------

@pytest.mark.parametrize('solver', LMPC_SOLVERS)
@pytest.mark.parametrize('preset_name', PRESET_NAMES)
@pytest.mark.parametrize('discretisation', ['euler', 'zoh'])
def test_unconstrained_lmpc_is_the_lqr(preset_name, discretisation, solver):
    cfg = StrategyConfig(preset=preset_name)
    lmpc = make_strategy('lmpc', cfg, discretisation=discretisation, solver=solver)
    lqr = make_strategy('lqr', cfg, discretisation=discretisation)
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = rng.uniform(-1, 1, 4) * np.array([0.01, 0.05, 1.0, 1.0])
        result = lmpc.compute(x)
        expected = float(-(lqr.K @ x)[0])
        assert abs(expected) < 12.0
        assert result.success and result.status == 'solved'
        assert result.voltage == pytest.approx(expected, rel=1e-6, abs=1e-7)


@pytest.mark.parametrize('solver', LMPC_SOLVERS)
@pytest.mark.parametrize('tilt_rad', [0.05, -0.05, 0.2])
def test_constrained_lmpc_matches_a_reference_qp_solution(tilt_rad, solver):
    lmpc = make_strategy('lmpc', solver=solver)
    x = np.array([tilt_rad, 0.0, 0.0, 0.0])
    result = lmpc.compute(x)
    assert result.success
    assert abs(result.voltage) == pytest.approx(12.0)
    # The same QP (25) solved independently (scaled so that L-BFGS-B converges tightly).
    scale = np.max(np.abs(lmpc.H))
    q = lmpc.F.T @ x
    ref = scipy.optimize.minimize(
        lambda u: (0.5 * u @ lmpc.H @ u + q @ u) / scale, np.zeros(5),
        jac=lambda u: (lmpc.H @ u + q) / scale, bounds=[(-12.0, 12.0)] * 5, method='L-BFGS-B',
        options={'ftol': 1e-15, 'gtol': 1e-12, 'maxiter': 10000})
    assert result.voltage == pytest.approx(ref.x[0], abs=1e-4)


@pytest.mark.parametrize('solver', LMPC_SOLVERS)
def test_lmpc_solution_does_not_depend_on_the_warm_start(solver):
    lmpc = make_strategy('lmpc', solver=solver)
    x = np.array([0.04, 0.1, 0.0, -2.0])
    answers = []
    for seed in (-12.0, 0.0, 12.0):
        lmpc.reset(None, seed)
        answers.append(lmpc.compute(x).voltage)
    lmpc.reset(x)
    answers.append(lmpc.compute(x).voltage)
    assert max(answers) - min(answers) < 1e-6


@pytest.mark.parametrize('solver, status, states', [
    ('osqp', 'maximum iterations reached', ([0.01, 0, 0, 0], [0.3, 1.0, 0, 50.0])),
    # DAQP needs one iteration per active bound: a saturated plan needs several.
    ('daqp', 'iteration limit', ([0.3, 1.0, 0, 50.0], [-0.3, -1.0, 0, -50.0])),
])
def test_lmpc_solver_failure_falls_back_to_the_clipped_lqr(solver, status, states):
    lmpc = make_strategy('lmpc', max_iter=1, solver=solver)
    lqr = make_strategy('lqr')
    for x in states:
        result = lmpc.compute(x)
        assert not result.success
        assert result.status == status
        assert result.voltage == pytest.approx(lqr_voltage(lqr, np.array(x)))


@pytest.mark.parametrize('solver', LMPC_SOLVERS)
def test_lmpc_is_quiet(capfd, solver):
    lmpc = make_strategy('lmpc', solver=solver)
    for tilt in (0.001, 0.05):
        lmpc.compute([tilt, 0, 0, 0])
    out, err = capfd.readouterr()
    assert out == '' and err == ''


@pytest.mark.parametrize('kwargs, match', [
    ({'discretisation': 'tustin'}, "unknown discretisation 'tustin'"),
    ({'max_iter': 0}, 'max_iter must be an integer >= 1'),
    ({'solver': 'gurobi'}, r"unknown LMPC solver 'gurobi'; allowed: \['osqp', 'daqp'\]"),
    ({'tol': 1e-6}, r"unknown option\(s\) \['tol'\] for strategy 'lmpc'"),
])
def test_lmpc_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_strategy('lmpc', **kwargs)


# --- NMPC -------------------------------------------------------------------------------

@settings(max_examples=50, deadline=None)
@given(x=st.tuples(st.floats(-1.5, 1.5), st.floats(-10, 10), st.floats(-100, 100),
                   st.floats(-500, 500)),
       voltage=st.floats(-12, 12))
def test_symbolic_model_equals_the_numeric_model(x, voltage):
    params = preset('paper')
    xs, vs = ca.SX.sym('x', 4), ca.SX.sym('v')
    f = ca.Function('f', [xs, vs], [symbolic_dynamics(params, xs, vs)])
    np.testing.assert_allclose(np.asarray(f(x, voltage)).ravel(),
                               dynamics(params, np.array(x), voltage), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize('preset_name', PRESET_NAMES)
@pytest.mark.parametrize('substeps', [1, 3])
def test_rk4_map_is_the_plants_rk4(preset_name, substeps):
    params = preset(preset_name)
    step = rk4_map(params, 0.01, substeps)
    x = np.array([0.05, -0.3, 1.0, 20.0])
    np.testing.assert_allclose(np.asarray(step(x, 7.0)).ravel(),
                               integrate(params, x, 7.0, 0.01, step=0.01 / substeps),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('solver', NMPC_SOLVERS)
@pytest.mark.parametrize('preset_name', PRESET_NAMES)
def test_nmpc_near_upright_is_close_to_the_lqr(preset_name, solver):
    cfg = StrategyConfig(preset=preset_name)
    nmpc, lqr = make_strategy('nmpc', cfg, solver=solver), make_strategy('lqr', cfg)
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = rng.uniform(-1, 1, 4) * np.array([0.005, 0.02, 0.5, 0.5])
        nmpc.reset(x)
        result = nmpc.compute(x)
        expected = float(-(lqr.K @ x)[0])
        assert result.success and result.status == NMPC_SOLVED[solver]
        assert result.iterations >= 1
        # The NMPC predicts with RK4 on the nonlinear model, the LQR with Euler: close, not equal.
        assert result.voltage == pytest.approx(expected, rel=0.03, abs=1e-3)


@pytest.mark.parametrize('solver', NMPC_SOLVERS)
def test_nmpc_respects_the_bound_when_it_is_active(solver):
    nmpc = make_strategy('nmpc', solver=solver)
    assert nmpc.compute([0.0524, 0, 0, 0]).voltage == pytest.approx(12.0)
    assert nmpc.compute([-0.0524, 0, 0, 0]).voltage == pytest.approx(-12.0)
    limited = make_strategy('nmpc', StrategyConfig(voltage_limit_v=5.0), solver=solver)
    assert limited.compute([0.02, 0, 0, 0]).voltage == pytest.approx(5.0)


@pytest.mark.parametrize('solver', [s for s in NMPC_SOLVERS if s != 'ipopt'])
def test_every_nmpc_solver_agrees_with_a_tight_ipopt(solver):
    """Converged or one iteration from a guess already near the answer (ticks at one state:
    the real-time iteration converges over them), they find the same first input."""
    reference = make_strategy('nmpc', solver='ipopt', tol=1e-14, max_iter=200)
    nmpc = make_strategy('nmpc', solver=solver)
    for x in ([0.01, 0, 0, 0], [0.05, -0.1, 0.0, 3.0], [-0.002, 0.05, 2.0, -10.0]):
        nmpc.reset(x)
        for _ in range(5):
            a = nmpc.compute(x)
        b = reference.compute(x)
        assert a.success and b.success and b.status == 'Solve_Succeeded'
        assert a.voltage == pytest.approx(b.voltage, abs=1e-6)


@pytest.mark.parametrize('solver', NMPC_SOLVERS)
def test_nmpc_is_quiet(capfd, solver):
    nmpc = make_strategy('nmpc', solver=solver)
    for tilt in (0.001, 0.05):
        nmpc.compute([tilt, 0, 0, 0])
    failing = make_strategy('nmpc', solver=solver, max_iter=1, qp_max_iter=1)
    failing.reset(None, 12.0)
    failing.compute([0.5, 5.0, 0, 300.0])
    out, err = capfd.readouterr()
    assert out == '' and err == ''


@pytest.mark.parametrize('solver, options, status', [
    ('sqp', {'max_iter': 1}, 'Maximum_Iterations_Exceeded'),
    ('ipopt', {'max_iter': 1}, 'Maximum_Iterations_Exceeded'),
    # One SQP iteration per tick by design: what can fail is its QP.
    ('rti', {'qp_max_iter': 1}, 'iteration limit'),
    ('rti_c', {'qp_max_iter': 1}, 'iteration limit'),
])
def test_nmpc_solver_failure_falls_back_to_the_lqr(solver, options, status):
    nmpc = make_strategy('nmpc', solver=solver, **options)
    lqr = make_strategy('lqr')
    for x in ([0.5, 5.0, 0.0, 300.0], [-0.3, -2.0, 10.0, -100.0]):
        nmpc.reset(None, -float(np.sign(x[0])) * 12.0)   # a deliberately bad initial guess
        result = nmpc.compute(x)
        assert not result.success
        assert result.status == status
        assert result.voltage == pytest.approx(lqr_voltage(lqr, np.array(x)))


@pytest.mark.parametrize('solver', ['rti', 'rti_c'])
def test_rti_warm_start_is_the_shifted_plan(solver):
    nmpc = make_strategy('nmpc', solver=solver)
    x = np.array([0.03, 0.0, 0.0, 0.0])
    nmpc.reset(x)
    seeded = nmpc._rti.plan.copy()
    first = nmpc.compute(x)
    plan = nmpc._rti.plan.copy()
    assert plan.shape == (5,) and plan[0] == pytest.approx(first.voltage)
    assert not np.allclose(plan, seeded)
    nmpc.compute(x)
    # The second iteration started from the first plan shifted by one interval.
    np.testing.assert_array_equal(nmpc._rti._guess, np.append(plan[1:], plan[-1]))
    nmpc.reset(x)
    np.testing.assert_array_equal(nmpc._rti.plan, seeded)
    assert nmpc.compute(x).voltage == first.voltage


def test_nmpc_warm_start_shift_and_reset():
    nmpc = make_strategy('nmpc', solver='sqp')
    x = np.array([0.02, 0.0, 0.0, 0.0])
    first = nmpc.compute(x)
    # The stored guess is the solution shifted by one interval (5 inputs, 6 states).
    assert nmpc._w.size == 6 * 4 + 5
    again = nmpc.compute(x)
    assert again.voltage == pytest.approx(first.voltage, abs=1e-6)
    nmpc.reset(x, 3.0)
    assert nmpc.compute(x).voltage == pytest.approx(first.voltage, abs=1e-6)
    nmpc.reset()
    assert nmpc.compute(x).voltage == pytest.approx(first.voltage, abs=1e-6)


@pytest.mark.parametrize('kwargs, match', [
    ({'solver': 'snopt'},
     r"unknown NMPC solver 'snopt'; allowed: \['sqp', 'rti', 'rti_c', 'ipopt'\]"),
    ({'solver': 'sqpmethod'}, r"unknown NMPC solver 'sqpmethod'"),
    ({'substeps': 0}, 'substeps must be an integer >= 1'),
    ({'max_iter': 2.5}, 'max_iter must be an integer >= 1'),
    ({'qp_max_iter': 0}, 'qp_max_iter must be an integer >= 1'),
    ({'tol': -1e-9}, 'tol must be a finite number > 0, got -1e-09'),
    ({'horizon': 5}, r"unknown option\(s\) \['horizon'\] for strategy 'nmpc'"),
])
def test_nmpc_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_strategy('nmpc', **kwargs)


VARIANTS = [('lmpc', s) for s in LMPC_SOLVERS] + [('nmpc', s) for s in NMPC_SOLVERS]


@pytest.mark.parametrize('name, solver', VARIANTS)
@pytest.mark.parametrize('horizon', [1, 10])
def test_other_horizons_work(name, solver, horizon):
    strategy = make_strategy(name, StrategyConfig(horizon=horizon), solver=solver)
    result = strategy.compute([0.01, 0, 0, 0])
    assert result.success
    assert 0 < result.voltage < 12


# --- every strategy ---------------------------------------------------------------------

@pytest.mark.parametrize('name', STRATEGIES)
@pytest.mark.parametrize('state, match', [
    ([math.nan, 0, 0, 0], 'tilt=nan'),
    ([0, -math.inf, 0, 0], 'tilt_rate=-inf'),
    ([0, 0, 0, 0, 0], 'must have 4 entries'),
])
def test_non_finite_states_are_refused(name, state, match):
    with pytest.raises(ValueError, match=match):
        cached(name).compute(state)


@pytest.mark.parametrize('name', STRATEGIES)
@pytest.mark.parametrize('kwargs, match', [
    ({'preset': 'mars'}, "unknown preset 'mars'"),
    ({'horizon': 0}, r'horizon must be an integer in \[1, 50\], got 0'),
    ({'horizon': 51}, r'horizon must be an integer in \[1, 50\], got 51'),
    ({'r': math.nan}, 'r must be a finite number > 0'),
    ({'q_diag': (1.0, math.nan, 0.0, 0.0)}, 'q_diag must be 4 finite numbers'),
])
def test_bad_configs_are_refused_for_every_strategy(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_strategy(name, StrategyConfig(**kwargs))


wide_states = st.tuples(st.floats(-0.6, 0.6), st.floats(-10, 10), st.floats(-1e3, 1e3),
                        st.floats(-500, 500))


@pytest.mark.parametrize('preset_name', PRESET_NAMES)
@pytest.mark.parametrize('name, solver', [('lqr', None)] + [('lmpc', s) for s in LMPC_SOLVERS])
@settings(max_examples=100, deadline=None)
@given(x=wide_states)
def test_any_finite_state_gives_a_bounded_voltage(name, solver, preset_name, x):
    result = cached(name, preset_name, solver).compute(x)
    assert math.isfinite(result.voltage) and abs(result.voltage) <= 12.0
    assert math.isfinite(result.solve_time_s) and result.solve_time_s >= 0


@pytest.mark.parametrize('preset_name', PRESET_NAMES)
@pytest.mark.parametrize('solver', NMPC_SOLVERS)
@settings(max_examples=30, deadline=None)
@given(x=wide_states)
def test_any_finite_state_gives_a_bounded_voltage_nmpc(preset_name, solver, x):
    result = cached('nmpc', preset_name, solver).compute(x)
    assert math.isfinite(result.voltage) and abs(result.voltage) <= 12.0
    if not result.success:
        lqr = cached('lqr', preset_name)
        assert result.voltage == pytest.approx(lqr_voltage(lqr, np.array(x)))
