"""The paper's criteria on hand-made signals with known answers, and their edge cases."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rwbike_control.criteria import (
    Criteria,
    evaluate,
    max_overshoot,
    mean_absolute_error,
    settling_time,
)

DT = 0.001
T = np.round(np.arange(0, 3001) * DT, 9)   # 0 .. 3 s, 1 ms


@pytest.mark.parametrize('y0', [0.0175, -0.05, 2.0])
@pytest.mark.parametrize('tau', [0.1, 0.4])
def test_exponential_decay(y0, tau):
    y = y0 * np.exp(-T / tau)
    # MAE: the sample mean of a geometric sequence, in closed form.
    r = math.exp(-DT / tau)
    expected_mae = abs(y0) * (1 - r ** T.size) / (1 - r) / T.size
    assert mean_absolute_error(T, y) == pytest.approx(expected_mae, rel=1e-12)
    assert max_overshoot(T, y) == 0.0
    # |y| ≤ 2 % of |y0| from t = τ ln 50 on: the first sample at or after it.
    t_settle = tau * math.log(50.0)
    assert settling_time(T, y) == pytest.approx(math.ceil(t_settle / DT - 1e-9) * DT, abs=1e-12)
    c = evaluate(T, y)
    assert c == Criteria(mean_absolute_error(T, y), 0.0, settling_time(T, y))


@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_damped_oscillation_overshoot_on_the_opposite_side(sign):
    a, w = 2.0, 6.0
    y = sign * 0.03 * np.exp(-a * T) * np.cos(w * T)
    # First extremum past zero: tan(w t) = -a / w  ->  t* = (π - atan(a / w)) / w.
    t_star = (math.pi - math.atan(a / w)) / w
    expected = 0.03 * math.exp(-a * t_star) * abs(math.cos(w * t_star))
    assert max_overshoot(T, y) == pytest.approx(expected, rel=1e-4)
    # The overshoot is measured on the side opposite to y(0), so flipping the sign does not
    # change it, and the excursion on the initial side is not counted.
    assert max_overshoot(T, -y) == pytest.approx(max_overshoot(T, y))


def test_step_down():
    y = np.where(T < 1.0, 0.02, 0.0)
    assert settling_time(T, y) == pytest.approx(1.0)
    assert max_overshoot(T, y) == 0.0
    # 1000 of the 3001 samples are 0.02.
    assert mean_absolute_error(T, y) == pytest.approx(0.02 * 1000 / 3001)


def test_window_selects_samples():
    y = np.where(T < 1.0, 0.02, 0.0)
    assert mean_absolute_error(T, y, window_s=1.0) == pytest.approx(0.02 * 1000 / 1001)
    assert mean_absolute_error(T, y, window_s=0.5) == pytest.approx(0.02)
    # Samples before t = 0 are outside the window.
    assert mean_absolute_error(T - 1.0, y, window_s=1.0) == pytest.approx(0.0)


def test_never_settles_is_inf():
    y = 0.01 * np.cos(2 * math.pi * T)
    assert settling_time(T, y) == math.inf
    assert evaluate(T, y).settling_time_s == math.inf


def test_settles_at_the_last_sample_but_not_before():
    y = np.full(T.size, 0.01)
    y[-1] = 0.0
    assert settling_time(T, y) == pytest.approx(T[-1])


def test_band_and_reference():
    reference = 0.5
    y = reference + 0.1 * np.exp(-T / 0.2)
    assert settling_time(T, y, reference=reference) == pytest.approx(
        math.ceil(0.2 * math.log(50) / DT - 1e-9) * DT)
    assert settling_time(T, y, band=0.05, reference=reference) == pytest.approx(
        math.ceil(0.2 * math.log(20) / DT - 1e-9) * DT)
    assert max_overshoot(T, y, reference=reference) == 0.0
    assert mean_absolute_error(T, y, reference=reference) < mean_absolute_error(T, y)


def test_signal_starting_at_the_reference_uses_the_first_deviation():
    # A push: the tilt starts at 0, goes positive, then swings back negative.
    y = 0.02 * np.sin(4 * T) * np.exp(-2.0 * T)
    assert y[0] == 0.0
    assert max_overshoot(T, y) == pytest.approx(float(-np.min(y)))
    # The band is 2 % of the largest deviation.
    limit = 0.02 * np.max(np.abs(y))
    last_out = np.flatnonzero(np.abs(y) > limit)[-1]
    assert settling_time(T, y) == pytest.approx(T[last_out + 1])


@pytest.mark.parametrize('start', [0.0, -0.0, 5e-324, -5e-324, 1e-12, -1e-12])
def test_a_start_within_rounding_of_the_reference_is_a_start_at_the_reference(start):
    # A bike at rest pushed towards negative tilt: whatever the sign of the rounding noise
    # it starts with, the push is its first excursion and the swing back the overshoot.
    y = -0.02 * np.sin(4 * T) * np.exp(-2.0 * T)
    y[0] = start
    assert max_overshoot(T, y) == pytest.approx(float(np.max(y)))
    limit = 0.02 * np.max(np.abs(y))
    last_out = np.flatnonzero(np.abs(y) > limit)[-1]
    assert settling_time(T, y) == pytest.approx(T[last_out + 1])


@pytest.mark.parametrize('start', [1e-3, -1e-3])
def test_a_small_start_off_the_reference_keeps_its_side(start):
    # 1e-3 of the largest deviation is a start of its own: its side, its 2 % band.
    y = np.where(T < 0.5, start, 0.0) + np.where((T >= 1.0) & (T < 1.1), 1.0, 0.0)
    assert max_overshoot(T, y) == (1.0 if start < 0 else 0.0)
    assert settling_time(T, y) == pytest.approx(1.1)


def test_constant_reference_signal():
    y = np.zeros(T.size)
    assert evaluate(T, y) == Criteria(0.0, 0.0, 0.0)


def test_single_sample():
    assert evaluate([0.0], [0.01]) == Criteria(0.01, 0.0, math.inf)


def test_criteria_is_frozen_and_serialisable():
    c = evaluate(T, 0.01 * np.exp(-T))
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.mae_rad = 0.0
    assert c.as_dict() == {'mae_rad': c.mae_rad, 'max_overshoot_rad': c.max_overshoot_rad,
                           'settling_time_s': c.settling_time_s}


@pytest.mark.parametrize('function', [mean_absolute_error, max_overshoot, settling_time,
                                      evaluate])
@pytest.mark.parametrize('t, y, match', [
    ([], [], 'the signal is empty'),
    ([0.0, 0.1], [1.0], 'same length, got 2 and 1'),
    ([0.0, 0.2, 0.1], [1.0, 0.5, 0.2], r'strictly increasing; t\[1\]=0.2'),
    ([0.0, 0.0], [1.0, 0.5], 'strictly increasing'),
    ([0.0, 0.1], [1.0, math.nan], 'y must be finite; sample 1 is nan'),
    ([0.0, math.inf], [1.0, 0.5], 't must be finite; sample 1 is inf'),
])
def test_bad_signals_are_refused(function, t, y, match):
    with pytest.raises(ValueError, match=match):
        function(t, y)


@pytest.mark.parametrize('window, match', [
    (0.0, 'window_s must be a finite number > 0'),
    (-1.0, 'window_s must be a finite number > 0'),
    (math.nan, 'window_s must be a finite number > 0'),
    ('long', 'window_s must be a number > 0'),
])
def test_bad_window_is_refused(window, match):
    with pytest.raises(ValueError, match=match):
        mean_absolute_error(T, np.zeros(T.size), window_s=window)


def test_window_without_samples_is_refused():
    with pytest.raises(ValueError, match='no sample with 0 <= t <= 3.0 s'):
        mean_absolute_error(T + 10.0, np.zeros(T.size))


@pytest.mark.parametrize('band', [0.0, 1.0, -0.02, math.nan])
def test_bad_band_is_refused(band):
    with pytest.raises(ValueError, match='band must be in'):
        settling_time(T, np.exp(-T), band=band)


def test_bad_reference_is_refused():
    with pytest.raises(ValueError, match='reference must be finite'):
        max_overshoot(T, np.exp(-T), reference=math.inf)


signals = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=2, max_size=200)


@settings(max_examples=200, deadline=None)
@given(values=signals, scale=st.floats(0.01, 100.0))
@example(values=[-5e-324, 1.0], scale=0.5)    # a subnormal start: scaled, it becomes -0
@example(values=[0.2, 0.2, 0.2], scale=1.0)   # np.mean gives 0.20000000000000004
def test_properties_scaling_and_sign(values, scale):
    y = np.array(values)
    t = np.arange(y.size) * 0.01
    base = evaluate(t, y)
    scaled = evaluate(t, scale * y)
    flipped = evaluate(t, -y)
    assert base.mae_rad >= 0 and base.max_overshoot_rad >= 0
    assert scaled.mae_rad == pytest.approx(scale * base.mae_rad, rel=1e-9, abs=1e-300)
    assert scaled.max_overshoot_rad == pytest.approx(scale * base.max_overshoot_rad, rel=1e-9)
    assert flipped.settling_time_s == base.settling_time_s
    assert flipped.mae_rad == pytest.approx(base.mae_rad)
    assert flipped.max_overshoot_rad == pytest.approx(base.max_overshoot_rad)
    assert base.settling_time_s == math.inf or base.settling_time_s in set(t.tolist())
    assert base.max_overshoot_rad <= np.max(np.abs(y))
    assert base.mae_rad <= np.max(np.abs(y))


#: Signals whose values and their scaled copies are normal floats (or 0): scaling them by a
#: power of two is exact, so every criterion must scale exactly.
normal_signals = st.lists(st.one_of(st.just(0.0), st.floats(1e-300, 1.0),
                                    st.floats(-1.0, -1e-300)), min_size=2, max_size=200)


@settings(max_examples=200, deadline=None)
@given(values=normal_signals, exponent=st.integers(-20, 20))
@example(values=[1e-12, -1.0, 0.5], exponent=-3)   # a start at the reference, then a swing
def test_criteria_scale_exactly_by_a_power_of_two(values, exponent):
    scale = 2.0 ** exponent
    y = np.array(values)
    t = np.arange(y.size) * 0.01
    base = evaluate(t, y)
    scaled = evaluate(t, scale * y)
    assert scaled.settling_time_s == base.settling_time_s
    assert scaled.max_overshoot_rad == scale * base.max_overshoot_rad
    assert scaled.mae_rad == scale * base.mae_rad
