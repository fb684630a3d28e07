"""The complementary filter core (rwbike_imu.complementary)."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rwbike_imu.complementary import (
    ComplementaryFilter,
    FilterConfig,
    accel_roll,
    adaptive_weight,
    wrap_angle,
)
from rwbike_imu.estimate import REJECT_REASONS, RejectedSampleError
from rwbike_plant import sensors

G = 9.81
DT_NS = 5_000_000  # 200 Hz
T0 = 1_000_000_000


def at_rest(tilt, bias=0.0):
    """Accelerometer and gyro of an IMU resting at ``tilt``, gyro biased by ``bias``."""
    return (np.array([0.0, G * math.sin(tilt), G * math.cos(tilt)]),
            np.array([bias, 0.0, 0.0]))


def feed(f, samples, t0=T0, dt_ns=DT_NS):
    """Feed ``(accel, gyro)`` pairs at a fixed rate; return the estimates."""
    return [f.update(t0 + i * dt_ns, a, w) for i, (a, w) in enumerate(samples)]


@pytest.mark.parametrize('tilt_deg', [-30.0, -2.0, 0.0, 2.0, 3.0, 45.0])
def test_without_calibration_the_first_sample_passes_straight_through(tilt_deg):
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0))
    a, w = at_rest(math.radians(tilt_deg), bias=0.02)
    est = f.update(T0, a, w)
    assert est.roll == pytest.approx(math.radians(tilt_deg), abs=1e-12)
    assert est.roll_rate == pytest.approx(0.02)
    assert est.calibrated and f.calibration.state == 'skipped'
    assert est.stamp_ns == T0


@pytest.mark.parametrize('tau', [0.2, 1.0])
def test_roll_converges_to_a_static_tilt_with_the_time_constant(tau):
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0, time_constant_s=tau,
                                         estimate_bias=False))
    f.update(T0, *at_rest(0.0))  # starts believing upright
    target = math.radians(3.0)
    n = int(5 * tau / 0.005)
    est = feed(f, [at_rest(target)] * n, t0=T0 + DT_NS)
    # After 5 τ of samples the error is e^-5 of the step (discrete filter: to within 10 %).
    assert abs(est[-1].roll - target) < 1.1 * math.exp(-5) * target
    after_one_tau = est[int(tau / 0.005) - 1].roll
    assert (target - after_one_tau) / target == pytest.approx(math.exp(-1), rel=0.05)


@pytest.mark.parametrize('tilt_deg', [0.0, 2.0, -3.0])
def test_calibration_at_rest_removes_the_gyro_bias_at_any_tilt(tilt_deg):
    rng = np.random.default_rng(1)
    tilt = math.radians(tilt_deg)
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=1.0, estimate_bias=False))
    samples = []
    for _ in range(400):
        a, w = at_rest(tilt, bias=0.02)
        samples.append((a + rng.normal(0, 0.03, 3), w + rng.normal(0, 0.005, 3)))
    est = feed(f, samples)
    assert not est[0].calibrated and not est[150].calibrated
    assert est[-1].calibrated and f.calibration.state == 'done'
    assert f.gyro_bias[0] == pytest.approx(0.02, abs=0.001)
    assert abs(np.mean([e.roll_rate for e in est[250:]])) < 0.001
    assert np.mean([e.roll for e in est[250:]]) == pytest.approx(tilt, abs=math.radians(0.1))


def falling(n, tilt_deg=2.0, rate=0.0):
    """Samples of a bike falling from ``tilt_deg`` without control (the gyro ramps)."""
    tilt, out = math.radians(tilt_deg), []
    for _ in range(n):
        acc = 22.0 * math.sin(tilt)
        out.append((sensors.specific_force(tilt, rate, acc, 0.25, G), np.array([rate, 0.0, 0.0])))
        rate += acc * 0.005
        tilt += rate * 0.005
    return out


def drifting(n, rate=0.02, bias=0.0):
    """Samples of a bike tipping over slowly and steadily at ``rate`` (a steady gyro)."""
    out = []
    for k in range(n):
        a, _ = at_rest(0.01 + rate * k * 0.005)
        out.append((a, np.array([rate + bias, 0.0, 0.0])))
    return out


def resting(n, tilt_deg=2.0, bias=0.02, seed=1):
    """Noisy samples of a bike held still at ``tilt_deg``, the gyro biased by ``bias``."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a, w = at_rest(math.radians(tilt_deg), bias=bias)
        out.append((a + rng.normal(0, 0.03, 3), w + rng.normal(0, 0.005, 3)))
    return out


@pytest.mark.parametrize('motion, why', [
    (falling(150), 'gyro std'),                 # a bike falling from 2°
    (drifting(150), 'tilt drift'),              # a steady drift: the gyro alone looks still
])
def test_calibration_on_a_moving_bike_is_refused_and_retried(motion, why):
    # The calibration must not take the mean rate of a moving bike for a bias: the window
    # is refused, the estimates stay not valid, and the next window starts.
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.5,
                                         initial_gyro_bias_rad_s=0.004))
    est = feed(f, motion)
    assert f.calibration.state == 'running' and f.calibration.refusals == 1
    assert why in f.calibration.last_refusal, f.calibration.last_refusal
    assert not any(e.calibrated for e in est) and not f.calibrated
    assert f.gyro_bias[0] == 0.004
    # Then held still: the next window that is all at rest is accepted, with the true bias.
    est = feed(f, resting(400, tilt_deg=2.0, bias=0.02), t0=T0 + len(motion) * DT_NS)
    assert f.calibration.state == 'done' and est[-1].calibrated
    assert f.gyro_bias[0] == pytest.approx(0.02, abs=0.001)
    assert f.calibration.windows == f.calibration.refusals + 1


def test_a_window_that_spans_the_motion_and_the_rest_is_refused_too():
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=1.0))
    est = feed(f, drifting(100) + resting(400))     # 0.5 s of drift, then at rest
    assert f.calibration.refusals == 1 and f.calibration.state == 'done'
    first_valid = next(i for i, e in enumerate(est) if e.calibrated)
    assert first_valid > 200 + 100, 'the accepted window is all at rest'


def test_bias_is_tracked_at_rest_after_start_up():
    rng = np.random.default_rng(2)
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0, bias_time_constant_s=2.0))
    tilt = math.radians(2.0)
    samples = []
    for _ in range(200 * 20):
        a, w = at_rest(tilt, bias=0.01)
        samples.append((a + rng.normal(0, 0.03, 3), w + rng.normal(0, 0.005, 3)))
    est = feed(f, samples)
    assert f.gyro_bias[0] == pytest.approx(0.01, abs=0.001)
    # Uncorrected, the bias would hold the roll off by b τ = 0.01 rad; tracked, far less.
    assert abs(est[-1].roll - tilt) < 0.002


def test_bias_is_not_tracked_while_the_robot_moves():
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0))
    samples = []
    for i in range(2000):
        t = i * 0.005
        tilt, rate = 0.05 * math.sin(3 * t), 0.15 * math.cos(3 * t)
        samples.append((sensors.specific_force(tilt, rate, -0.45 * math.sin(3 * t), 0.25, G),
                        np.array([rate, 0.0, 0.0])))
    feed(f, samples)
    assert f.gyro_bias[0] == 0.0


def test_tracks_a_moving_tilt_despite_the_frames_acceleration_and_noise():
    rng = np.random.default_rng(3)
    imu = sensors.ImuModel(0.25, G, 0.0, 0.005, 0.03, rng)
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0, time_constant_s=1.0))
    errors = []
    for i in range(1000):
        t = i * 0.005
        w = 2 * math.pi * 1.0
        tilt = math.radians(2.0) * math.sin(w * t)
        rate = math.radians(2.0) * w * math.cos(w * t)
        acc = -math.radians(2.0) * w * w * math.sin(w * t)
        s = imu.sample(tilt, rate, acc)
        errors.append(f.update(T0 + i * DT_NS, s.accel, s.gyro).roll - tilt)
    # The accelerometer alone is off by r θ̈ / g (0.035 rad here); the filter passes that
    # error at 1 Hz attenuated by |1 + jωτ| ≈ 6.4, and the gyro noise integrates little.
    accel_only = math.radians(2.0) * (2 * math.pi) ** 2 * 0.25 / G
    worst = max(abs(e) for e in errors[200:])
    assert worst < 0.2 * accel_only
    assert worst < math.radians(0.4)


@pytest.mark.parametrize('norm_g, weight', [(1.0, 1.0), (1.05, 1.0), (0.9, 1.0), (1.15, 0.5),
                                            (0.85, 0.5), (1.2, 0.0), (2.0, 0.0), (0.0, 0.0)])
def test_adaptive_weight(norm_g, weight):
    assert adaptive_weight(norm_g * G, G) == pytest.approx(weight)


def test_accelerometer_far_from_g_does_not_pull_the_roll():
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0, estimate_bias=False))
    f.update(T0, *at_rest(0.0))
    shaken = np.array([0.0, 2 * G * math.sin(0.5), 2 * G * math.cos(0.5)])
    est = feed(f, [(shaken, np.zeros(3))] * 100, t0=T0 + DT_NS)
    assert est[-1].roll == 0.0 and est[-1].accel_weight == 0.0
    f.config = f.config.replace(adaptive_gain=False)
    est = feed(f, [(shaken, np.zeros(3))] * 100, t0=T0 + 101 * DT_NS)
    assert est[-1].roll > 0.1


@pytest.mark.parametrize('accel, gyro, reason', [
    ((math.nan, 0.0, G), (0.0, 0.0, 0.0), 'non_finite'),
    ((0.0, 0.0, G), (0.0, math.inf, 0.0), 'non_finite'),
    ((0.0, 0.0, 1e300), (0.0, 0.0, 0.0), 'out_of_range'),
    ((0.0, 0.0, G), (100.0, 0.0, 0.0), 'out_of_range'),
    (('x', 0.0, G), (0.0, 0.0, 0.0), 'non_finite'),
])
def test_bad_samples_are_rejected_counted_and_change_nothing(accel, gyro, reason):
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0))
    first = f.update(T0, *at_rest(0.1))
    with pytest.raises(RejectedSampleError, match='accel|sample') as info:
        f.update(T0 + DT_NS, accel, gyro)
    assert info.value.reason == reason
    assert f.rejected[reason] == 1 and sum(f.rejected.values()) == 1
    est = f.update(T0 + DT_NS, *at_rest(0.1))
    assert est.roll == pytest.approx(first.roll)


@pytest.mark.parametrize('stamp', [T0, T0 - 1, 0])
def test_repeated_or_backward_stamps_are_rejected(stamp):
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0))
    f.update(T0, *at_rest(0.1))
    with pytest.raises(RejectedSampleError, match='not after the previous sample'):
        f.update(stamp, *at_rest(0.3))
    assert f.rejected['stamp_not_increasing'] == 1
    assert f.roll == pytest.approx(0.1)


@pytest.mark.parametrize('calibration_s', [0.0, 0.05])
def test_time_going_back_resets_the_filter_and_a_replay_repeats_exactly(calibration_s):
    rng = np.random.default_rng(3)
    samples = [(a + rng.normal(0, 0.05, 3), w + rng.normal(0, 0.01, 3))
               for a, w in (at_rest(0.02 * math.sin(0.1 * k), bias=0.01) for k in range(60))]
    # 60 samples are 0.3 s: going back to the first one is a restart with stamp_reset_s 0.2.
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=calibration_s,
                                         stamp_reset_s=0.2))
    first = feed(f, samples)
    again = feed(f, samples)          # the same stamps again: a bag replayed with --loop
    assert f.resets == 1 and sum(f.rejected.values()) == 0
    assert again == first


@pytest.mark.parametrize('back_s, resets', [(1.0, 0), (1.0 + 1e-9, 1), (0.5, 0), (0.3, 1)])
def test_only_a_step_back_beyond_stamp_reset_s_is_a_restart(back_s, resets):
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0,
                                         stamp_reset_s=1.0 if back_s >= 0.5 else 0.25))
    t = 5 * T0
    f.update(t, *at_rest(0.1))
    back_ns = int(round(back_s * 1e9))
    if resets:
        assert f.update(t - back_ns, *at_rest(0.3)).roll == pytest.approx(0.3)
    else:
        with pytest.raises(RejectedSampleError, match='not after the previous sample'):
            f.update(t - back_ns, *at_rest(0.3))
        assert f.roll == pytest.approx(0.1)
    assert f.resets == resets


def test_cannot_initialise_from_an_accelerometer_far_from_g():
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0))
    with pytest.raises(RejectedSampleError, match='cannot initialise'):
        f.update(T0, np.zeros(3), np.zeros(3))
    assert not f.initialised and f.rejected['accel_unusable'] == 1
    assert f.update(T0 + DT_NS, *at_rest(0.2)).roll == pytest.approx(0.2)


def test_a_long_gap_reinitialises_from_the_accelerometer():
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0, max_gap_s=0.1))
    f.update(T0, *at_rest(0.0))
    f.update(T0 + DT_NS, *at_rest(0.0))
    est = f.update(T0 + DT_NS + 200_000_000, *at_rest(0.3))
    assert est.roll == pytest.approx(0.3) and f.reinitialisations == 1


def test_roll_wraps_at_pi():
    assert wrap_angle(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert wrap_angle(-math.pi) == math.pi
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0))
    f.update(T0, *at_rest(math.pi - 0.01))
    est = feed(f, [(at_rest(math.pi - 0.01)[0], np.array([4.0, 0, 0]))] * 3, t0=T0 + DT_NS)
    assert all(-math.pi < e.roll <= math.pi for e in est)
    assert est[-1].roll < 0  # went over the top


def test_accel_roll_is_the_plants_convention():
    for tilt in np.linspace(-1.5, 1.5, 13):
        a = sensors.ImuModel(0.25, G, 0.0, 0.0, 0.0, np.random.default_rng()).sample(
            tilt, 0.0, 0.0).accel
        assert accel_roll(a) == pytest.approx(tilt)


@pytest.mark.parametrize('changes, match', [
    ({'time_constant_s': 0.0}, 'time_constant_s'),
    ({'time_constant_s': math.nan}, 'time_constant_s'),
    ({'calibration_duration_s': -1.0}, 'calibration_duration_s'),
    ({'max_gap_s': math.inf}, 'max_gap_s'),
    ({'stamp_reset_s': 0.0}, 'stamp_reset_s'),
    ({'initial_gyro_bias_rad_s': 1e9}, 'initial_gyro_bias_rad_s'),
    ({'gain': 0.5}, 'unknown filter setting'),
])
def test_bad_settings_are_refused(changes, match):
    with pytest.raises(ValueError, match=match):
        FilterConfig().replace(**changes)


def test_changing_the_prior_bias_sets_the_estimate():
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0))
    f.update(T0, *at_rest(0.0, bias=0.05))
    f.config = f.config.replace(initial_gyro_bias_rad_s=0.05)
    assert f.update(T0 + DT_NS, *at_rest(0.0, bias=0.05)).roll_rate == pytest.approx(0.0)


_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-20.0, 20.0), st.sampled_from([0.0, G, -G, 1e308, -1e308]))
_sample = st.tuples(
    st.one_of(st.integers(0, 3 * 10 ** 9), st.sampled_from([0, T0, T0 + DT_NS])),
    st.tuples(_value, _value, _value), st.tuples(_value, _value, _value))


@settings(max_examples=300, deadline=None)
@given(samples=st.lists(_sample, max_size=40),
       calibration=st.sampled_from([0.0, 0.01, 1.0]), adaptive=st.booleans())
# Time goes back, but the first sample after it cannot start the filter: it is refused with
# the state untouched, and the next (usable) one is the restart (found with a seed).
@example(samples=[(2 * T0, (0.0, 0.0, G), (0.0, 0.0, 0.0)), (0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                  (0, (0.0, 0.0, G), (0.0, 0.0, 0.0))], calibration=0.0, adaptive=False)
def test_output_is_finite_for_any_input_sequence(samples, calibration, adaptive):
    f = ComplementaryFilter(FilterConfig(calibration_duration_s=calibration,
                                         adaptive_gain=adaptive))
    rejected = 0
    last_stamp = None
    for stamp, accel, gyro in samples:
        resets = f.resets
        try:
            est = f.update(stamp, accel, gyro)
        except RejectedSampleError as err:
            assert err.reason in REJECT_REASONS
            rejected += 1
            continue
        # Stamps increase, unless time restarted (more than stamp_reset_s back): a reset.
        assert last_stamp is None or est.stamp_ns > last_stamp or (
            f.resets == resets + 1 and (last_stamp - est.stamp_ns) * 1e-9 > 1.0)
        last_stamp = est.stamp_ns
        assert math.isfinite(est.roll) and -math.pi < est.roll <= math.pi
        assert math.isfinite(est.roll_rate)
        assert 0.0 <= est.accel_weight <= 1.0
        assert np.all(np.isfinite(f.gyro_bias))
    assert sum(f.rejected.values()) == rejected
    assert f.accepted + rejected == len(samples)
