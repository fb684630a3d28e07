"""Switching tilt estimators while they run, and what they report (rwbike_imu.estimators)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_imu.complementary import ComplementaryFilter, FilterConfig, adaptive_weight
from rwbike_imu.estimators import (
    ESTIMATORS,
    estimator_config,
    estimator_name,
    estimator_status,
    make_estimator,
    switch_estimator,
)
from rwbike_imu.kalman import KalmanConfig, TiltKalmanFilter

G = 9.81
DT_NS = 5_000_000
PAIRS = [(a, b) for a in ESTIMATORS for b in ESTIMATORS]


def samples(tilt, bias, n, seed, t0_ns=1_000_000_000, noise=0.03):
    """A resting IMU at ``tilt`` with gyro x ``bias``, 200 Hz, white noise."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        accel = np.array([0.0, G * math.sin(tilt), G * math.cos(tilt)]) + rng.normal(0, noise, 3)
        gyro = np.array([bias, 0.0, 0.0]) + rng.normal(0, noise / 6, 3)
        yield t0_ns + i * DT_NS, accel, gyro


def fed(name, stream, calibration_duration_s=0.0):
    """Estimator ``name`` fed ``stream`` (the calibration window: the complementary's)."""
    f = make_estimator(name, **({'calibration_duration_s': calibration_duration_s}
                                if name == 'complementary' else {}))
    est = [f.update(*s) for s in stream]
    return f, est


@pytest.mark.parametrize('first, then', PAIRS)
@settings(max_examples=15, deadline=None)
@given(tilt=st.floats(-0.2, 0.2), bias=st.floats(-0.05, 0.05), n=st.integers(250, 400),
       seed=st.integers(0, 1000))
def test_a_valid_estimate_goes_on_without_a_jump_and_stays_valid(first, then, tilt, bias, n,
                                                                 seed):
    stream = list(samples(tilt, bias, n + 200, seed))
    old, est = fed(first, stream[:n], calibration_duration_s=0.5)
    assert est[-1].calibrated
    new = switch_estimator(old, then, estimator_config(then, calibration_duration_s=0.5)
                           if then == 'complementary' else None)
    assert estimator_name(new) == then
    assert new.roll == old.roll and new.gyro_bias_rad_s == old.gyro_bias_rad_s
    assert new.calibrated and new.accepted == old.accepted == n
    after = [new.update(*s) for s in stream[n:]]
    assert abs(after[0].roll - est[-1].roll) < 0.001          # no jump
    assert all(e.calibrated for e in after)                   # valid throughout
    assert np.mean([e.roll for e in after[100:]]) == pytest.approx(tilt, abs=0.002)
    assert new.gyro_bias_rad_s == pytest.approx(bias, abs=0.003)
    assert new.accepted == n + 200


@pytest.mark.parametrize('first, then', PAIRS)
def test_an_estimate_not_yet_valid_goes_on_learning_the_bias(first, then):
    stream = list(samples(0.05, 0.02, 600, seed=3))
    old, est = fed(first, stream[:20], calibration_duration_s=1.0)
    assert not est[-1].calibrated
    config = (estimator_config(then, calibration_duration_s=0.5) if then == 'complementary'
              else None)
    new = switch_estimator(old, then, config)
    assert not new.calibrated and new.roll == old.roll
    after = [new.update(*s) for s in stream[20:]]
    valid = [e.calibrated for e in after]
    assert not valid[0] and valid[-1]
    assert all(valid[valid.index(True):])
    assert new.gyro_bias_rad_s == pytest.approx(0.02, abs=0.003)


@pytest.mark.parametrize('first, then', PAIRS)
def test_counts_carry_over_and_a_switch_before_any_sample_is_a_fresh_start(first, then):
    old, _ = fed(first, [])
    with pytest.raises(ValueError):
        old.update(0, [math.nan, 0.0, G], [0.0, 0.0, 0.0])
    new = switch_estimator(old, then)
    assert new.roll is None and not new.initialised
    assert new.rejected == old.rejected and new.rejected['non_finite'] == 1
    assert new.last_rejection == old.last_rejection != ''
    stream = list(samples(0.1, 0.0, 3, seed=1))
    new.update(*stream[0])
    for _ in range(2):
        new.update(stream[-1][0] + 10 * 1_000_000_000, *stream[-1][1:])   # a gap ...
        new.update(1, *stream[-1][1:])                                     # ... time back
    again = switch_estimator(new, first)
    assert (again.accepted, again.reinitialisations, again.resets) == (
        new.accepted, new.reinitialisations, new.resets) == (5, 2, 2)


def test_a_switch_is_refused_for_an_unknown_name_or_the_other_estimators_config():
    f = make_estimator('kalman')
    with pytest.raises(ValueError, match=r"unknown estimator 'ukf'; allowed: "
                                         r"\['complementary', 'kalman'\]"):
        switch_estimator(f, 'ukf')
    with pytest.raises(ValueError, match='the complementary estimator takes a FilterConfig, '
                                         'got KalmanConfig'):
        switch_estimator(f, 'complementary', KalmanConfig())


def test_the_steady_covariance_is_where_the_kalman_filter_settles():
    cfg = KalmanConfig()
    f = TiltKalmanFilter(cfg)
    for s in samples(0.0, 0.0, 4000, seed=0, noise=0.0):
        f.update(*s)
    p = cfg.steady_covariance()
    assert f.roll_std_rad == pytest.approx(math.sqrt(p[0, 0]), rel=0.02)
    assert f.bias_std_rad_s == pytest.approx(math.sqrt(p[1, 1]), rel=0.02)
    assert np.all(np.linalg.eigvalsh(p) > 0)
    assert math.sqrt(p[1, 1]) < cfg.calibrated_bias_std_rad_s   # valid in steady state


@pytest.mark.parametrize('full, none, norm, weight', [
    (0.1, 0.2, 1.15 * G, 0.5), (0.2, 0.3, 1.15 * G, 1.0), (0.0, 0.05, 1.025 * G, 0.5)])
def test_the_complementary_filters_adaptive_thresholds_are_settings(full, none, norm, weight):
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0, adaptive_full_trust_g=full,
                                         adaptive_no_trust_g=none))
    f.update(0, [0.0, 0.0, G], [0.0, 0.0, 0.0])
    est = f.update(DT_NS, [0.0, 0.0, norm], [0.0, 0.0, 0.0])
    assert est.accel_weight == f.accel_weight == pytest.approx(weight)
    assert adaptive_weight(norm, G, full, none) == pytest.approx(weight)


@pytest.mark.parametrize('changes', [
    {'adaptive_full_trust_g': 0.3, 'adaptive_no_trust_g': 0.2},
    {'adaptive_no_trust_g': 1.5}, {'adaptive_full_trust_g': math.nan}])
def test_bad_adaptive_thresholds_are_refused_by_both_estimators(changes):
    for name in ESTIMATORS:
        with pytest.raises(ValueError, match='adaptive_full_trust_g < adaptive_no_trust_g'):
            estimator_config(name, **changes)


@pytest.mark.parametrize('name, own', [
    ('complementary', {'gyro_bias_y_rad_s', 'calibration_windows', 'at_rest'}),
    ('kalman', {'gyro_bias_std_rad_s', 'roll_std_rad'})])
def test_the_status_names_the_estimator_its_bias_and_weight(name, own):
    f, est = fed(name, samples(0.05, 0.02, 300, seed=2), calibration_duration_s=0.5)
    status = estimator_status(f)
    assert status['estimator'] == name and status['calibrated'] is True
    assert status['calibration'] == 'done'
    assert status['gyro_bias_x_rad_s'] == pytest.approx(0.02, abs=0.003)
    assert status['accel_weight'] == est[-1].accel_weight
    assert status['roll_rad'] == est[-1].roll
    assert own <= set(status)
    fresh = estimator_status(make_estimator(name))
    assert math.isnan(fresh['roll_rad']) and fresh['calibrated'] is False
    assert fresh['calibration'] == 'pending'
