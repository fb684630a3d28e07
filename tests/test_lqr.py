"""LQR design (Section 3.1, 4.1) and the saturated LQR strategy (eq. (29))."""

import math

import numpy as np
import pytest

from rwbike_control.strategies import STRATEGIES, StrategyConfig, make_strategy
from rwbike_control.strategies.lqr import LqrStrategy, design_lqr, solve_riccati
from rwbike_plant.model import PRESETS, discretise, linear_model, preset

PAPER_K = np.array([-435.5414, -92.4958, -0.0095, -1.1245])


def test_discrete_euler_design_gives_the_papers_gain():
    A, B = linear_model(preset('paper'))
    cfg = StrategyConfig()
    K = design_lqr(A, B, cfg.Q, cfg.R, dt=0.01, method='euler')
    assert K.shape == (1, 4)
    # Within 0.5 % per entry, or half a unit of the printed 4th decimal (K[2] = -0.00955 is
    # printed as -0.0095, 0.52 % away).
    np.testing.assert_allclose(K[0], PAPER_K, rtol=5e-3, atol=5e-5)
    # Rounded to the paper's four decimals, every entry is the printed one.
    np.testing.assert_array_equal(np.round(K[0], 4), PAPER_K)


def test_strategy_default_is_the_papers_design():
    lqr = make_strategy('lqr')
    np.testing.assert_allclose(lqr.K[0], PAPER_K, rtol=5e-3, atol=5e-5)


@pytest.mark.parametrize('name', sorted(PRESETS))
@pytest.mark.parametrize('dt, method', [(None, 'euler'), (0.01, 'euler'), (0.01, 'zoh')])
def test_design_stabilises_the_model(name, dt, method):
    A, B = linear_model(preset(name))
    cfg = StrategyConfig(preset=name)
    K = design_lqr(A, B, cfg.Q, cfg.R, dt=dt, method=method)
    if dt is None:
        assert np.max(np.linalg.eigvals(A - B @ K).real) < 0
    else:
        Ad, Bd = discretise(A, B, dt, method)
        assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K))) < 1


@pytest.mark.parametrize('name', sorted(PRESETS))
def test_riccati_solutions_are_the_riccati_equations(name):
    A, B = linear_model(preset(name))
    cfg = StrategyConfig(preset=name)
    Q, R = cfg.Q, cfg.R
    S = solve_riccati(A, B, Q, R)
    care = A.T @ S + S @ A - S @ B @ np.linalg.solve(R, B.T @ S) + Q
    assert np.max(np.abs(care)) < 1e-6 * np.max(np.abs(S))
    Ad, Bd = discretise(A, B, 0.01, 'euler')
    P = solve_riccati(A, B, Q, R, dt=0.01)
    dare = Ad.T @ P @ Ad - P - Ad.T @ P @ Bd @ np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad) + Q
    assert np.max(np.abs(dare)) < 1e-6 * np.max(np.abs(P))
    np.testing.assert_allclose(P, P.T, rtol=1e-9)
    assert np.min(np.linalg.eigvalsh(P)) > 0


def test_discrete_design_tends_to_the_continuous_one_as_dt_shrinks():
    A, B = linear_model(preset('paper'))
    cfg = StrategyConfig()
    K_c = design_lqr(A, B, cfg.Q, cfg.R)
    gaps = [np.max(np.abs(design_lqr(A, B, cfg.Q, cfg.R, dt=dt) - K_c) / np.abs(K_c))
            for dt in (0.01, 0.001, 0.0001)]
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 1e-3


def test_continuous_option_uses_the_care_design():
    cfg = StrategyConfig()
    lqr = LqrStrategy(cfg, continuous=True)
    A, B = linear_model(cfg.params)
    np.testing.assert_allclose(lqr.K, design_lqr(A, B, cfg.Q, cfg.R), rtol=1e-12)
    np.testing.assert_allclose(lqr.P, solve_riccati(A, B, cfg.Q, cfg.R), rtol=1e-12)


@pytest.mark.parametrize('tilt_rad, expect_status', [(0.01, 'ok'), (0.05, 'saturated'),
                                                      (-0.05, 'saturated')])
def test_law_and_saturation(tilt_rad, expect_status):
    lqr = make_strategy('lqr')
    x = np.array([tilt_rad, 0.0, 0.0, 0.0])
    result = lqr.compute(x)
    raw = float(-(lqr.K @ x)[0])
    assert result.status == expect_status
    assert result.success
    assert result.voltage == pytest.approx(float(np.clip(raw, -12.0, 12.0)))
    assert result.iterations == 0
    assert 0.0 <= result.solve_time_s < 1.0


def test_voltage_limit_comes_from_the_config():
    lqr = make_strategy('lqr', StrategyConfig(voltage_limit_v=6.0))
    assert lqr.compute([0.05, 0, 0, 0]).voltage == 6.0
    assert lqr.compute([-0.05, 0, 0, 0]).voltage == -6.0


@pytest.mark.parametrize('state, match', [
    ([math.nan, 0, 0, 0], 'tilt=nan'),
    ([0, 0, 0, math.inf], 'wheel_speed=inf'),
    ([0, 0], 'must have 4 entries'),
])
def test_non_finite_state_is_refused(state, match):
    with pytest.raises(ValueError, match=match):
        make_strategy('lqr').compute(state)


@pytest.mark.parametrize('kwargs, match', [
    ({'preset': 'moon'}, "unknown preset 'moon'"),
    ({'r': 0.0}, 'r must be a finite number > 0'),
    ({'r': -1.0}, 'r must be a finite number > 0'),
    ({'q_diag': (math.nan, 0, 0, 0)}, 'q_diag must be 4 finite numbers'),
    ({'q_diag': (1.0, 0, 0)}, 'q_diag must be 4 finite numbers'),
    ({'dt_s': 0.0}, 'dt_s must be a finite number > 0'),
    ({'voltage_limit_v': -12.0}, 'voltage_limit_v must be a finite number > 0'),
    ({'horizon': 0}, r'horizon must be an integer in \[1, 50\], got 0'),
    ({'horizon': 51}, r'horizon must be an integer in \[1, 50\], got 51'),
])
def test_bad_config_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StrategyConfig(**kwargs)


def test_weights_without_a_stabilising_solution_are_refused_clearly():
    # Two unstable, unweighted modes: the DARE has no finite stabilising solution.
    with pytest.raises(ValueError, match='no stabilising solution'):
        design_lqr(np.eye(2), np.ones(2), np.zeros((2, 2)), 1.0)


@pytest.mark.parametrize('args, match', [
    ((np.eye(3), np.ones(3), np.eye(2), 1.0), r'Q must have shape \(3, 3\)'),
    ((np.eye(2), np.ones(2), np.eye(2), -1.0), 'R must be symmetric positive definite'),
    ((np.eye(2), np.ones(2), -np.eye(2), 1.0), 'Q must be symmetric positive semi-definite'),
    ((np.eye(2), np.ones(2), np.eye(2) * np.nan, 1.0), 'Q must be finite'),
    ((np.zeros(3), np.ones(3), np.eye(3), 1.0), 'A must be a square matrix'),
])
def test_design_refuses_bad_matrices(args, match):
    with pytest.raises(ValueError, match=match):
        design_lqr(*args)


def test_design_refuses_bad_discretisation():
    A, B = linear_model(preset('paper'))
    with pytest.raises(ValueError, match="unknown discretisation 'bilinear'"):
        design_lqr(A, B, np.eye(4), 1.0, dt=0.01, method='bilinear')
    with pytest.raises(ValueError, match='dt must be a finite number > 0'):
        design_lqr(A, B, np.eye(4), 1.0, dt=-0.01)


def test_factory_names_and_errors():
    assert STRATEGIES == ('lqr', 'lmpc', 'nmpc')
    with pytest.raises(ValueError, match=r"unknown strategy 'pid'; allowed: \['lqr', 'lmpc', "
                                         r"'nmpc'\]"):
        make_strategy('pid')
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['horizon'\] for strategy 'lqr'"):
        make_strategy('lqr', horizon=3)
    with pytest.raises(ValueError, match="unknown discretisation 'exact'"):
        make_strategy('lqr', discretisation='exact')
    for name in STRATEGIES:
        strategy = make_strategy(name)
        assert strategy.name == name
