"""The recoverability cores that need no long computation: bisection, the recovery
criterion, input delay, the offline IMU loop, model specs, regions' geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_control.recovery import regions
from rwbike_control.recovery.bisection import bisect, bisect_near
from rwbike_control.recovery.closed import (
    FELL,
    RECOVERED,
    UNSETTLED,
    DelayedStrategy,
    RecoveryCriterion,
    run_case,
)
from rwbike_control.recovery.physical import RestOcp, static_tilt_bound_deg
from rwbike_control.recovery.sensed import SensorSetup, simulate_imu
from rwbike_control.recovery.tasks import LimitTask, ModelSpec
from rwbike_control.strategies import StrategyConfig, make_strategy
from rwbike_plant.model import preset


@settings(max_examples=60, deadline=None)
@given(edge=st.floats(0.001, 8.999), resolution=st.sampled_from([1e-4, 1e-3, 0.05]))
def test_bisection_brackets_the_edge_to_its_resolution(edge, resolution):
    bracket = bisect(lambda v: v <= edge, 0.0, 9.0, resolution)
    assert bracket.lo <= edge < bracket.hi
    assert bracket.width <= resolution
    assert bracket.tests == math.ceil(math.log2(9.0 / resolution))


@settings(max_examples=40, deadline=None)
@given(edge_a=st.floats(0.01, 8.99), edge_b=st.floats(0.01, 8.99))
def test_bisections_of_the_same_bracket_keep_the_order_of_their_edges(edge_a, edge_b):
    # Why "strategy <= physical limit" is an exact comparison of the reported figures.
    a = bisect(lambda v: v <= edge_a, 0.0, 9.0, 1e-3)
    b = bisect(lambda v: v <= edge_b, 0.0, 9.0, 1e-3)
    assert (a.lo <= b.lo) if edge_a <= edge_b else (a.lo >= b.lo)


@pytest.mark.parametrize('lo,hi,resolution,match', [
    (1.0, 1.0, 0.1, 'lo < hi'), (2.0, 1.0, 0.1, 'lo < hi'), (0.0, math.inf, 0.1, 'finite'),
    (0.0, 1.0, 0.0, 'resolution must be > 0'), ('a', 1.0, 0.1, 'lo must be a number')])
def test_bad_brackets_are_refused(lo, hi, resolution, match):
    with pytest.raises(ValueError, match=match):
        bisect(lambda v: True, lo, hi, resolution)


def test_checked_ends_report_an_edge_outside_the_bracket():
    assert bisect(lambda v: False, 1.0, 2.0, 0.1, check_ends=True).hi == 1.0
    assert bisect(lambda v: True, 1.0, 2.0, 0.1, check_ends=True).lo == 2.0


@settings(max_examples=80, deadline=None)
@given(edge=st.floats(0.01, 3.14), centre=st.floats(0.0, 3.2))
def test_a_bracket_near_a_guess_finds_the_edge_wherever_it_is(edge, centre):
    """The ROS loop's bisection: the edge is found inside [floor, ceiling] even when the
    guess it starts from (the offline figure) is off by more than the half-width."""
    asked = []

    def recovers(v):
        asked.append(v)
        return v <= edge
    b = bisect_near(recovers, centre, 0.05, 0.0, 3.15, 2e-3)
    assert b.lo <= edge < b.hi and b.width <= 2e-3
    assert b.lo_tested and b.hi_tested
    assert len(asked) == len(set(asked)) == b.tests  # no tilt run twice


@pytest.mark.parametrize('always, lo, hi', [(True, 3.15, 3.15), (False, 0.0, 0.0)])
def test_a_bracket_near_a_guess_says_when_the_edge_is_beyond_its_range(always, lo, hi):
    b = bisect_near(lambda v: always, 1.0, 0.05, 0.0, 3.15, 2e-3)
    assert (b.lo, b.hi) == (lo, hi) and not (b.hi_tested if always else b.lo_tested)


@pytest.mark.parametrize('centre, half_width, match', [
    (math.nan, 0.05, 'centre must be finite'), (1.0, 0.0, 'half_width > 0')])
def test_a_bracket_near_a_bad_guess_is_refused(centre, half_width, match):
    with pytest.raises(ValueError, match=match):
        bisect_near(lambda v: True, centre, half_width, 0.0, 3.15)


T = np.linspace(0.0, 6.0, 601)


@pytest.mark.parametrize('tilt_deg,expected', [
    (np.exp(-T) * 3.0, RECOVERED),                    # settles
    (np.where(T < 5.5, 0.0, 0.3), UNSETTLED),          # off the band in the last second
    (np.where(T < 2.0, 0.0, 30.0), FELL),              # beyond the fall limit
    (np.full_like(T, np.nan), FELL),
])
def test_the_criterion_judges_a_tilt_signal(tilt_deg, expected):
    assert RecoveryCriterion().outcome(T, np.radians(tilt_deg)) == expected


def test_the_criterion_refuses_non_positive_settings():
    with pytest.raises(ValueError, match='window_s must be a finite number > 0'):
        RecoveryCriterion(window_s=0.0)


@pytest.mark.parametrize('ticks', [0, 1, 3])
def test_a_delayed_strategy_applies_each_command_ticks_later(ticks):
    inner = make_strategy('lqr', StrategyConfig())
    delayed = DelayedStrategy(make_strategy('lqr', StrategyConfig()), ticks)
    delayed.reset()
    states = [np.array([0.01 * k, 0.0, 0.0, 0.0]) for k in range(1, 8)]
    got = [delayed.compute(x).voltage for x in states]
    want = [0.0] * ticks + [inner.compute(x).voltage for x in states][:len(states) - ticks]
    assert got == want


def test_delay_must_be_a_whole_number_of_ticks():
    with pytest.raises(ValueError, match='delay ticks must be an integer >= 0'):
        DelayedStrategy(make_strategy('lqr'), -1)


def test_the_static_bound_is_where_the_stalled_motor_matches_gravity():
    p = preset('paper')
    bound = static_tilt_bound_deg(p, 12.0)
    assert p.b * math.sin(math.radians(bound)) == pytest.approx(p.torque_per_volt * 12.0)
    assert static_tilt_bound_deg(p, 1000.0) == 90.0


def test_the_imu_loop_is_repeatable_and_noise_changes_it():
    lqr = make_strategy('lqr', StrategyConfig())
    x0 = np.radians([2.0, 0.0, 0.0, 0.0])
    first = simulate_imu(lqr, x0, 1.0, preset('paper'), noise_seed=4)
    again = simulate_imu(lqr, x0, 1.0, preset('paper'), noise_seed=4)
    other = simulate_imu(lqr, x0, 1.0, preset('paper'), noise_seed=5)
    assert np.array_equal(first.x, again.x)
    assert not np.array_equal(first.x, other.x)
    assert first.t[-1] == pytest.approx(1.0)
    assert first.estimate.shape == (100, 4)


def test_a_held_start_lets_the_filter_start_from_the_true_tilt():
    x0 = np.radians([2.0, 0.0, 0.0, 0.0])
    quiet = dict(gyro_bias_rad_s=0.0, gyro_noise_std_rad_s=0.0, accel_noise_std_m_s2=0.0)
    released = simulate_imu(make_strategy('lqr'), x0, 0.05, preset('paper'),
                            sensors_setup=SensorSetup(**quiet))
    held = simulate_imu(make_strategy('lqr'), x0, 0.05, preset('paper'),
                        sensors_setup=SensorSetup(held_s=0.5, **quiet))
    # Let go at once, the accelerometer also sees the frame's angular acceleration.
    assert released.estimate[0, 0] == pytest.approx(0.43 * x0[0], rel=0.02)
    assert held.estimate[0, 0] == pytest.approx(x0[0], rel=0.01)  # one 5 ms update


def test_without_noise_or_bias_the_imu_loop_keeps_an_upright_bike_upright():
    quiet = SensorSetup(gyro_bias_rad_s=0.0, gyro_noise_std_rad_s=0.0,
                        accel_noise_std_m_s2=0.0)
    run = simulate_imu(make_strategy('lqr'), np.zeros(4), 1.0, preset('paper'),
                       sensors_setup=quiet)
    assert np.all(run.x == 0.0)


@pytest.mark.parametrize('sensing', ['ideal', 'imu'])
def test_a_case_recovers_from_one_degree_and_falls_from_four(sensing):
    lqr = make_strategy('lqr', StrategyConfig())
    for tilt, outcome in ((1.0, RECOVERED), (4.0, FELL)):
        run = run_case(lqr, np.radians([tilt, 0, 0, 0]), preset('paper'), sensing, 4.0)
        assert run.outcome == outcome, (tilt, sensing, run)


def test_model_specs_scale_parameters_and_refuse_unknown_names():
    spec = ModelSpec('paper').scaled(bike_mass_kg=1.2, pivot_inertia_kgm2=0.8)
    p = spec.params()
    assert p.bike_mass_kg == pytest.approx(20.1 * 1.2)
    assert p.a == pytest.approx(2.7635 * 0.8)
    assert ModelSpec('table1').scaled(pivot_inertia_kgm2=1.0).params().a == \
        pytest.approx(preset('table1').a)
    with pytest.raises(ValueError, match="unknown model parameter 'mass'"):
        ModelSpec('paper').scaled(mass=1.1)
    with pytest.raises(ValueError, match='gear_ratio must be a finite number > 0'):
        ModelSpec.of('paper', gear_ratio=-2.0)


def test_a_limit_task_names_a_bad_kind_or_strategy():
    with pytest.raises(ValueError, match="unknown task kind 'guess'"):
        LimitTask('guess')
    with pytest.raises(ValueError, match="unknown strategy 'pid'"):
        LimitTask('strategy', strategy='pid')


def test_region_rows_are_symmetric_and_centred_on_the_stable_manifold():
    p = preset('paper')
    values = regions.row_values('tilt_rate', 5)
    assert values == (-20.0, -10.0, 0.0, 10.0, 20.0)
    left = regions.unstable_mode(p)
    for v in values:
        centre = math.radians(regions.centre_tilt_deg(p, 'tilt_rate', v))
        assert centre + left[1] * math.radians(v) == pytest.approx(0.0, abs=1e-12)
    boundary = regions.region_boundary('tilt_rate', 5, {0: 7.0, 1: 5.0, 2: 3.0, 4: 1.0})
    assert boundary['lower_deg'] == [-1.0, None, -3.0, -5.0, -7.0]
    with pytest.raises(ValueError, match='rows must be an odd integer >= 3'):
        regions.row_values('tilt_rate', 4)


def test_the_rest_problem_refuses_a_horizon_off_the_control_grid():
    with pytest.raises(ValueError, match='whole number of control periods'):
        RestOcp(preset('paper'), horizon_s=1.005)


def test_the_rest_problem_can_bring_the_bike_back_from_one_degree_and_not_from_five():
    ocp = RestOcp(preset('paper'), horizon_s=2.0, substeps=2)
    near = ocp.solve(np.radians([1.0, 0, 0, 0]))
    assert near.recoverable and near.residual < 1e-12
    assert np.max(np.abs(near.voltage)) <= 12.0 + 1e-9
    assert not ocp.recoverable(np.radians([5.0, 0, 0, 0]))
