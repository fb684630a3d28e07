"""The MPC solver cores: solver names, the DAQP box QP, the real-time iteration's QP data and
the compiled variant's build cache.

The closed-loop checks of every variant against the paper are in tests/test_closed_loop.py
and tests/test_cli.py; the node's run-time switch in tests/test_controller_node.py.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_control.strategies import (
    COMPILED_SOLVERS,
    LMPC_SOLVERS,
    NMPC_SOLVERS,
    StrategyConfig,
    check_solver,
    make_strategy,
    solver_problem,
)
from rwbike_control.strategies.compiled import BuildError, cache_root, compiler_problem
from rwbike_control.strategies.nmpc_model import rk4_map
from rwbike_control.strategies.qp import BoxQp
from rwbike_control.strategies.rti import compiled_qp_data, qp_data_function

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A build cache of the test's own (the user's is left alone)."""
    monkeypatch.setenv('RWBIKE_CACHE_DIR', str(tmp_path / 'cache'))
    return tmp_path / 'cache' / 'compiled'


def nmpc_parts(horizon: int, preset: str = 'paper'):
    nmpc = make_strategy('nmpc', StrategyConfig(preset=preset, horizon=horizon), solver='sqp')
    return nmpc.config, nmpc.Q_N, nmpc.substeps, nmpc._cost_scale


def evaluate(function, x0, U):
    H, f = function(x0, U)
    return np.array(H), np.array(f).ravel()


# --- names ---------------------------------------------------------------------------------

def test_solver_names_are_defined_once_with_available_defaults():
    assert LMPC_SOLVERS == ('osqp', 'daqp') and NMPC_SOLVERS == ('sqp', 'rti', 'rti_c',
                                                                 'ipopt')
    assert COMPILED_SOLVERS == ('rti_c',)
    for solver in ('osqp', 'daqp', 'sqp', 'rti', 'ipopt'):
        assert solver_problem(solver) == ''


@pytest.mark.parametrize('strategy, solver, match', [
    ('lmpc', 'gurobi', r"unknown LMPC solver 'gurobi'; allowed: \['osqp', 'daqp'\]"),
    ('nmpc', 'osqp', r"unknown NMPC solver 'osqp'; allowed: \['sqp', 'rti', 'rti_c', 'ipopt'\]"),
    ('nmpc', '', r"unknown NMPC solver ''"),
    ('lqr', 'daqp', r"strategy 'lqr' has no solver choice; those that have one: \['lmpc', "
                    r"'nmpc'\]"),
])
def test_unknown_solver_names_are_refused(strategy, solver, match):
    with pytest.raises(ValueError, match=match):
        check_solver(strategy, solver)
    if strategy != 'lqr':
        with pytest.raises(ValueError, match=match):
            make_strategy(strategy, solver=solver)


# --- the box QP ------------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 12))
def test_box_qp_solution_satisfies_the_optimality_conditions(seed, n):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.5 * np.eye(n)
    lower, upper = -rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, n)
    qp = BoxQp(H, lower, upper, iter_limit=1000)
    for _ in range(3):   # warm-started from the previous active set each time
        f = rng.normal(size=n) * 5.0
        u, flag, iterations = qp.solve(f)
        assert flag == 1 and iterations >= 1
        assert np.all(u >= lower - 1e-9) and np.all(u <= upper + 1e-9)
        grad = H @ u + f
        # Free variables: zero gradient; at a bound: the gradient pushes outwards.
        at_lower, at_upper = np.isclose(u, lower, atol=1e-9), np.isclose(u, upper, atol=1e-9)
        free = ~(at_lower | at_upper)
        scale = 1.0 + np.max(np.abs(f))
        assert np.all(np.abs(grad[free]) <= 1e-7 * scale)
        assert np.all(grad[at_lower] >= -1e-7 * scale)
        assert np.all(grad[at_upper] <= 1e-7 * scale)


def test_box_qp_refuses_a_hessian_that_is_not_positive_definite():
    with pytest.raises(ValueError, match='DAQP refused the QP'):
        BoxQp(-np.eye(3), -np.ones(3), np.ones(3), iter_limit=100)


# --- the real-time iteration's QP data ------------------------------------------------------

def independent_gauss_newton(config, Q_N, substeps, scale, x0, U):
    """H and f computed without the condensing recursion: the single-shooting states as
    CasADi expressions of U, their Jacobians, and the cost's exact gradient."""
    step = rk4_map(config.params, config.dt_s, substeps)
    Us = ca.SX.sym('U', config.horizon)
    xs, cost = [ca.DM(x0)], 0
    for k in range(config.horizon):
        cost += ca.bilin(ca.DM(config.Q), xs[k], xs[k]) + config.r * Us[k] ** 2
        xs.append(step(xs[k], Us[k]))
    cost += ca.bilin(ca.DM(Q_N), xs[-1], xs[-1])
    H = 2 * config.r * ca.SX.eye(config.horizon)
    for k in range(1, config.horizon + 1):
        J = ca.jacobian(xs[k], Us)
        H += 2 * ca.mtimes([J.T, ca.DM(config.Q if k < config.horizon else Q_N), J])
    grad = ca.gradient(cost, Us)
    f = ca.Function('gn', [Us], [H / scale, grad / scale - ca.mtimes(H / scale, Us)])
    H_val, f_val = f(U)
    return np.array(H_val), np.array(f_val).ravel()


@pytest.mark.parametrize('horizon', [1, 3, 7])
@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_qp_data_is_the_gauss_newton_qp_in_both_forms(horizon, seed):
    rng = np.random.default_rng(seed)
    config, Q_N, substeps, scale = nmpc_parts(horizon)
    x0 = rng.uniform(-1, 1, 4) * np.array([0.2, 1.0, 5.0, 50.0])
    U = rng.uniform(-12, 12, horizon)
    H_ref, f_ref = independent_gauss_newton(config, Q_N, substeps, scale, x0, U)
    for form in ('flat', 'loop'):
        H, f = evaluate(qp_data_function(config, Q_N, substeps, scale, form=form), x0, U)
        np.testing.assert_allclose(H, H_ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(H_ref)))
        np.testing.assert_allclose(f, f_ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(f_ref)))
        np.testing.assert_array_equal(H, H.T)


def test_unknown_form_is_refused():
    config, Q_N, substeps, scale = nmpc_parts(3)
    with pytest.raises(ValueError, match=r"unknown form 'tree'; allowed: \['flat', 'loop'\]"):
        qp_data_function(config, Q_N, substeps, scale, form='tree')


# --- the compiled variant's cache ------------------------------------------------------------

needs_compiler = pytest.mark.skipif(bool(compiler_problem()), reason=compiler_problem())


def tree_files() -> set[str]:
    """Files of the source tree that git does not ignore (what a build must not add to)."""
    done = subprocess.run(['git', 'ls-files', '--others', '--exclude-standard', '--cached'],
                          cwd=REPO, capture_output=True, text=True, check=True)
    return set(done.stdout.splitlines())


@needs_compiler
def test_compiled_qp_data_is_built_into_the_cache_and_equals_the_interpreted(cache):
    before = tree_files()
    config, Q_N, substeps, scale = nmpc_parts(4)
    compiled, library = compiled_qp_data(config, Q_N, substeps, scale)
    assert library.built and library.path.is_file()
    assert library.path.parent.parent == cache and cache_root() == cache
    assert not library.path.resolve().is_relative_to(REPO)
    assert tree_files() == before, 'the build wrote into the source tree'
    folder = library.path.parent
    assert (folder / f'{library.path.stem[3:]}.c').is_file()
    manifest = json.loads((folder / 'manifest.json').read_text())
    assert manifest['horizon'] == 4 and manifest['casadi_version'] == ca.__version__
    assert manifest['model_parameters']['pivot_inertia_kgm2'] == config.params.pivot_inertia_kgm2
    x0, U = np.array([0.05, -0.1, 1.0, 10.0]), np.linspace(-12, 12, 4)
    H_vm, f_vm = evaluate(qp_data_function(config, Q_N, substeps, scale), x0, U)
    H_c, f_c = evaluate(compiled, x0, U)
    np.testing.assert_allclose(H_c, H_vm, rtol=1e-12)
    np.testing.assert_allclose(f_c, f_vm, rtol=1e-12, atol=1e-15)


@needs_compiler
def test_the_cache_is_reused_and_rebuilt_when_the_horizon_or_model_changes(cache):
    first = make_strategy('nmpc', StrategyConfig(horizon=3), solver='rti_c').library
    assert first.built
    built_at = first.path.stat().st_mtime_ns
    again = make_strategy('nmpc', StrategyConfig(horizon=3), solver='rti_c').library
    assert not again.built and again.path == first.path
    assert first.path.stat().st_mtime_ns == built_at
    longer = make_strategy('nmpc', StrategyConfig(horizon=4), solver='rti_c').library
    other_model = make_strategy('nmpc', StrategyConfig(horizon=3, preset='table1'),
                                solver='rti_c').library
    other_weights = make_strategy('nmpc', StrategyConfig(horizon=3, r=20.0),
                                  solver='rti_c').library
    keys = {first.key, longer.key, other_model.key, other_weights.key}
    assert len(keys) == 4 and longer.built and other_model.built and other_weights.built
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        p.path.parent.name for p in (first, longer, other_model, other_weights))


def test_the_cache_follows_xdg_and_home(monkeypatch, tmp_path):
    monkeypatch.delenv('RWBIKE_CACHE_DIR', raising=False)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert cache_root() == tmp_path / 'xdg' / 'rwbike' / 'compiled'
    monkeypatch.delenv('XDG_CACHE_HOME')
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    assert cache_root() == tmp_path / 'home' / '.cache' / 'rwbike' / 'compiled'


@pytest.mark.parametrize('env, match', [
    ({'CC': '/nonexistent/bin/cc'},
     r"no C compiler: '/nonexistent/bin/cc' not found \(from CC='/nonexistent/bin/cc'"),
    ({'CC': None, 'PATH': 'EMPTY'}, r"no C compiler: 'cc' not found \(CC is not set; PATH="),
])
def test_without_a_compiler_the_compiled_variant_is_refused_with_the_reason(
        cache, monkeypatch, tmp_path, env, match):
    for name, value in env.items():
        if value is None:
            monkeypatch.delenv(name, raising=False)
        else:
            monkeypatch.setenv(name, str(tmp_path / 'empty') if value == 'EMPTY' else value)
    (tmp_path / 'empty').mkdir()
    assert solver_problem('rti_c').startswith('rti_c needs a C compiler: no C compiler')
    with pytest.raises(BuildError, match=match):
        make_strategy('nmpc', StrategyConfig(horizon=3), solver='rti_c')
    assert not cache.exists(), 'nothing is written without a compiler'
    # Everything else still works.
    assert make_strategy('nmpc', StrategyConfig(horizon=3), solver='rti').compute(
        [0.01, 0, 0, 0]).success


@pytest.mark.parametrize('cc, match', [
    ('false', r'the C compiler failed \(exit status 1\): false -O2 -shared -fPIC -o '),
    ('true', r'the C compiler wrote no library: true -O2'),
])
def test_a_compiler_that_fails_is_refused_with_the_reason(cache, monkeypatch, cc, match):
    monkeypatch.setenv('CC', cc)
    assert solver_problem('rti_c') == ''   # found: only building tells
    with pytest.raises(BuildError, match=match):
        make_strategy('nmpc', StrategyConfig(horizon=3), solver='rti_c')
    assert list(cache.rglob('*.so')) == [], 'a failed build leaves no library behind'


@needs_compiler
def test_a_compiler_command_with_flags_is_split_like_a_shell(cache, monkeypatch):
    monkeypatch.setenv('CC', f'{os.environ.get("CC") or "cc"} -Wall')
    library = make_strategy('nmpc', StrategyConfig(horizon=2), solver='rti_c').library
    assert library.built and library.path.is_file()
