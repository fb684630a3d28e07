"""The tilt Kalman filter core (rwbike_imu.kalman) against ground truth."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_imu.complementary import ComplementaryFilter, FilterConfig
from rwbike_imu.estimate import REJECT_REASONS, Estimate, RejectedSampleError
from rwbike_imu.estimators import ESTIMATORS, estimator_config, make_estimator
from rwbike_imu.kalman import KalmanConfig, KalmanEstimate, TiltKalmanFilter, gravity_tilt
from rwbike_plant import sensors

G = 9.81
DT_S = 0.005
DT_NS = 5_000_000  # 200 Hz, the simulated IMU's rate
T0 = 1_000_000_000
HEIGHT_M = sensors.DEFAULT_IMU_HEIGHT_M


def at_rest(tilt: float):
    """A tilt trajectory: resting at ``tilt``."""
    return lambda t: (tilt, 0.0, 0.0)


def sine(amplitude_deg: float, frequency_hz: float):
    """A tilt trajectory ``A sin(2π f t)`` with its exact rate and acceleration."""
    a, w = math.radians(amplitude_deg), 2.0 * math.pi * frequency_hz
    return lambda t: (a * math.sin(w * t), a * w * math.cos(w * t), -a * w * w * math.sin(w * t))


def run(estimator, trajectory, duration_s, bias=lambda t: 0.0, noise=True, seed=1,
        imu_height_m=HEIGHT_M, dt_ns=DT_NS):
    """Feed the simulated IMU on ``trajectory`` to ``estimator``; return the errors.

    Returns an array of rows ``(t_s, tilt error, tilt-rate error, bias error)``: estimate
    minus truth, the bias estimate taken as gyro x minus the estimator's tilt rate.
    """
    rng = np.random.default_rng(seed)
    imu = sensors.ImuModel(imu_height_m, G, 0.0, sensors.DEFAULT_GYRO_NOISE_STD_RAD_S * noise,
                           sensors.DEFAULT_ACCEL_NOISE_STD_M_S2 * noise, rng)
    rows = []
    for i in range(int(round(duration_s * 1e9 / dt_ns))):
        t = i * dt_ns * 1e-9
        tilt, rate, acc = trajectory(t)
        s = imu.sample(tilt, rate, acc)
        gyro = s.gyro.copy()
        gyro[0] += bias(t)
        est = estimator.update(T0 + i * dt_ns, s.accel, gyro)
        rows.append((t, est.roll - tilt, est.roll_rate - rate,
                     (gyro[0] - est.roll_rate) - bias(t)))
    return np.array(rows)


def after(rows, t_s):
    return rows[rows[:, 0] >= t_s]


# --- the rotation correction ----------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(tilt=st.floats(-1.5, 1.5), rate=st.floats(-5.0, 5.0), acc=st.floats(-50.0, 50.0),
       height=st.floats(0.0, 1.0))
def test_gravity_tilt_inverts_the_specific_force_of_the_rotating_frame(tilt, rate, acc,
                                                                        height):
    f = sensors.specific_force(tilt, rate, acc, height, G)
    assert gravity_tilt(f, rate, acc, height) == pytest.approx(tilt, abs=1e-9)


@pytest.mark.parametrize('amplitude_deg, frequency_hz', [(3.0, 1.0), (1.0, 2.0), (5.0, 0.5)])
def test_a_known_rotation_is_removed(amplitude_deg, frequency_hz):
    # Noise-free IMU at the mount height on a swinging frame: the tangential and centripetal
    # accelerations bias the accelerometer's tilt by up to r θ̈ / g; corrected, what is left
    # is the backward difference's half-sample lag.
    swing = sine(amplitude_deg, frequency_hz)
    corrected = after(run(TiltKalmanFilter(), swing, 6.0, noise=False), 3.0)
    uncorrected = after(run(TiltKalmanFilter(KalmanConfig(imu_height_m=0.0)), swing, 6.0,
                            noise=False), 3.0)
    worst = np.max(np.abs(corrected[:, 1]))
    assert worst < np.max(np.abs(uncorrected[:, 1])) / 20
    assert worst < 1e-3
    assert np.max(np.abs(corrected[:, 3])) < 1e-3   # nor does it leak into the bias


def test_the_rotation_residual_shrinks_with_the_sample_period():
    swing = sine(3.0, 1.0)
    residual = [np.max(np.abs(after(run(TiltKalmanFilter(), swing, 6.0, noise=False,
                                        dt_ns=dt), 3.0)[:, 1]))
                for dt in (5_000_000, 1_000_000)]
    assert residual[1] < residual[0] / 3   # first order in the period


def test_the_complementary_filter_passes_the_rotation_the_kalman_filter_removes():
    swing = sine(3.0, 1.0)
    old = after(run(ComplementaryFilter(FilterConfig(calibration_duration_s=0.0,
                                                     estimate_bias=False)), swing, 6.0), 3.0)
    new = after(run(TiltKalmanFilter(), swing, 6.0), 3.0)
    assert np.mean(np.abs(new[:, 1])) < np.mean(np.abs(old[:, 1])) / 5


# --- the bias ----------------------------------------------------------------------------

@pytest.mark.parametrize('bias', [-0.05, -0.01, 0.0, 0.01, 0.03])
@pytest.mark.parametrize('trajectory', [at_rest(0.03), at_rest(-0.5), sine(2.0, 1.0)],
                         ids=['rest', 'rest_tilted', 'swinging'])
def test_a_constant_bias_is_recovered(bias, trajectory):
    rows = after(run(TiltKalmanFilter(), trajectory, 10.0, bias=lambda t: bias), 5.0)
    assert abs(np.mean(rows[:, 3])) < 5e-4              # 1/20 of the simulated bias, 0.01
    assert abs(np.mean(rows[:, 2])) < 5e-4              # so the tilt rate is unbiased
    assert np.mean(np.abs(rows[:, 1])) < 1e-3           # and the tilt is right


def held_bike_errors(seeds, duration_s: float, imu_height_m: float, tilt: float = 0.02,
                     bias: float = 0.01):
    """The filter on the held bike, one noise seed per row: ``(bias error, bias std, tilt
    error, tilt std)`` at each sample, shape (seeds, samples, 4)."""
    out = []
    for seed in seeds:
        imu = sensors.ImuModel(HEIGHT_M, G, bias, sensors.DEFAULT_GYRO_NOISE_STD_RAD_S,
                               sensors.DEFAULT_ACCEL_NOISE_STD_M_S2,
                               np.random.default_rng(seed))
        f = TiltKalmanFilter(KalmanConfig(imu_height_m=imu_height_m))
        rows = []
        for i in range(int(round(duration_s * 1e9 / DT_NS))):
            s = imu.sample(tilt, 0.0, 0.0)
            est = f.update(T0 + i * DT_NS, s.accel, s.gyro)
            rows.append((est.gyro_bias_rad_s - bias, est.bias_std_rad_s, est.roll - tilt,
                         est.roll_std_rad))
        out.append(rows)
    return np.array(out)


@pytest.mark.parametrize('imu_height_m', [HEIGHT_M, 0.0], ids=['rotation_corrected', 'on_axis'])
def test_the_standard_deviations_it_reports_are_its_errors(imu_height_m):
    # The rotation correction's gyro difference puts two readings' noise in the measurement;
    # a filter that leaves it out reported half its bias error (the error over the reported
    # standard deviation had an rms of 2.2 at 0.5 s over these seeds, 1.6 at 1 s), and a test
    # holding it to 3 of them failed. Over 100 noise seeds the rms of that ratio is 1, ±15 %.
    rows = held_bike_errors(range(100), 1.5, imu_height_m)
    for t_s in (0.5, 1.0, 1.5):
        k = int(round(t_s * 1e9 / DT_NS)) - 1
        for error, std in ((0, 1), (2, 3)):   # the bias, the tilt
            ratio = rows[:, k, error] / rows[:, k, std]
            assert np.sqrt(np.mean(ratio ** 2)) == pytest.approx(1.0, abs=0.15), (t_s, error)
    # When it first calls itself calibrated the bias is within 3 of its standard deviations
    # (≤ calibrated_bias_std_rad_s) but in the odd seed (1 in 370 for a normal error).
    first = np.argmax(rows[:, :, 1] <= KalmanConfig().calibrated_bias_std_rad_s, axis=1)
    at_first = rows[np.arange(rows.shape[0]), first]
    assert np.all(at_first[:, 1] <= KalmanConfig().calibrated_bias_std_rad_s)
    assert np.sum(np.abs(at_first[:, 0]) > 3.0 * at_first[:, 1]) <= 2


def test_the_bias_is_learnt_while_held_before_release():
    # 1.5 s at rest, as the plant holds the bike: the estimate says it is calibrated.
    f = TiltKalmanFilter()
    rows = run(f, at_rest(math.radians(2.0)), 1.5, bias=lambda t: 0.01)
    assert f.calibrated and f.bias_std_rad_s < f.config.calibrated_bias_std_rad_s
    assert abs(rows[-1, 3]) < 3 * f.bias_std_rad_s + 1e-4


def test_a_slow_drift_is_followed_with_the_predicted_lag():
    # A ramp of β rad/s² leaves a steady tilt error β / k₂ and bias lag k₁ β / k₂.
    beta = 0.02 / 60.0
    f = TiltKalmanFilter()
    rows = after(run(f, at_rest(0.03), 60.0, bias=lambda t: 0.005 + beta * t), 40.0)
    k1, k2 = f.config.steady_gains()
    assert np.mean(rows[:, 1]) == pytest.approx(beta / k2, rel=0.2)
    assert np.mean(rows[:, 3]) == pytest.approx(-k1 * beta / k2, rel=0.2)


def test_without_bias_drift_the_bias_stays_put_once_learnt():
    f = TiltKalmanFilter(KalmanConfig(bias_drift_rad_s2_rthz=0.0))
    run(f, at_rest(0.0), 5.0, bias=lambda t: 0.01)
    assert f.config.steady_time_constants_s()[1] == math.inf
    assert f.gyro_bias_rad_s == pytest.approx(0.01, abs=1e-3)


# --- the estimate's shape and the filter's invariants ------------------------------------------

def test_estimates_are_complementary_estimates_with_the_bias_and_its_uncertainty():
    f = TiltKalmanFilter()
    est = f.update(T0, [0.0, 0.0, G], [0.02, 0.0, 0.0])
    assert isinstance(est, KalmanEstimate) and isinstance(est, Estimate)
    assert est.roll == pytest.approx(0.0) and est.roll_rate == pytest.approx(0.02)
    assert est.gyro_bias_rad_s == 0.0 and est.bias_std_rad_s == pytest.approx(0.05)
    assert not est.calibrated and est.accel_weight == 1.0


@settings(max_examples=100, deadline=None)
@given(samples=st.lists(st.tuples(st.floats(-30.0, 30.0), st.floats(-30.0, 30.0),
                                  st.floats(-30.0, 30.0), st.floats(-5.0, 5.0),
                                  st.integers(1_000_000, 50_000_000)),
                        min_size=1, max_size=60))
def test_any_finite_samples_keep_the_state_finite_and_the_covariance_positive(samples):
    f = TiltKalmanFilter()
    t = T0
    for ay, az, ax, wx, dt in samples:
        t += dt
        try:
            est = f.update(t, [ax, ay, az], [wx, 0.0, 0.0])
        except RejectedSampleError as err:
            assert err.reason == 'accel_unusable'
            continue
        assert -math.pi < est.roll <= math.pi
        assert all(math.isfinite(v) for v in (est.roll, est.roll_rate, est.gyro_bias_rad_s))
        assert 0.0 <= est.accel_weight <= 1.0
        P = f.covariance   # [θ, b, n]: n's variance is 0 until the next interval is known
        assert np.allclose(P, P.T) and np.all(np.linalg.eigvalsh(P[:2, :2]) > 0)
        assert np.all(np.linalg.eigvalsh(P) >= -1e-12 * np.trace(P))


@settings(max_examples=60, deadline=None)
@given(gyro=st.floats(-9.0, 0.0), accel=st.floats(-9.0, 1.0), drift=st.floats(-12.0, 0.0),
       height=st.floats(0.0, 10.0), rate_hz=st.floats(10.0, 2000.0))
def test_the_steady_covariance_is_a_covariance_for_any_noise_settings(gyro, accel, drift,
                                                                      height, rate_hz):
    # An estimator switch starts the filter from it, whatever the user set within the
    # parameters' ranges (log10 of the densities).
    cfg = KalmanConfig(gyro_noise_rad_s_rthz=10.0 ** gyro, accel_noise_m_s2_rthz=10.0 ** accel,
                       bias_drift_rad_s2_rthz=10.0 ** drift if drift > -12.0 else 0.0,
                       imu_height_m=height)
    p = cfg.steady_covariance(rate_hz)
    assert p.shape == (2, 2) and np.all(np.isfinite(p)) and np.allclose(p, p.T)
    # (a tilt variance can round to 0: accelerometer noise of 1e-9 m/s²/√Hz at 10 Hz)
    assert np.all(np.linalg.eigvalsh(p) >= -1e-12 * np.trace(p)) and p[0, 0] >= 0.0


def test_the_steady_covariance_refuses_a_rate_that_is_not_positive():
    with pytest.raises(ValueError, match=r'rate_hz must be a finite number > 0, got 0\.0'):
        KalmanConfig().steady_covariance(0.0)


# --- bad samples, gaps, restarts ----------------------------------------------------------------

@pytest.mark.parametrize('accel, gyro, reason', [
    ([0.0, math.nan, G], [0.0, 0.0, 0.0], 'non_finite'),
    ([0.0, 0.0, G], [math.inf, 0.0, 0.0], 'non_finite'),
    (['a', 0.0, G], [0.0, 0.0, 0.0], 'non_finite'),
    ([0.0, 0.0, 1e4], [0.0, 0.0, 0.0], 'out_of_range'),
    ([0.0, 0.0, G], [100.0, 0.0, 0.0], 'out_of_range'),
])
def test_bad_samples_are_refused_counted_and_change_nothing(accel, gyro, reason):
    f = TiltKalmanFilter()
    f.update(T0, [0.0, 0.0, G], [0.01, 0.0, 0.0])
    before, covariance = (f.roll, f.gyro_bias_rad_s, f.accepted), f.covariance
    with pytest.raises(RejectedSampleError, match='sample') as err:
        f.update(T0 + DT_NS, accel, gyro)
    assert err.value.reason == reason and f.rejected[reason] == 1
    assert sum(f.rejected.values()) == 1 and set(f.rejected) == set(REJECT_REASONS)
    assert (f.roll, f.gyro_bias_rad_s, f.accepted) == before
    assert np.array_equal(f.covariance, covariance) and f.last_rejection


def test_stamps_must_increase_and_the_first_sample_needs_gravity():
    f = TiltKalmanFilter()
    with pytest.raises(RejectedSampleError, match='cannot initialise'):
        f.update(T0, [0.0, 0.0, 2.0], [0.0, 0.0, 0.0])
    f.update(T0, [0.0, 0.0, G], [0.0, 0.0, 0.0])
    with pytest.raises(RejectedSampleError, match='not after the previous'):
        f.update(T0, [0.0, 0.0, G], [0.0, 0.0, 0.0])
    assert f.rejected['accel_unusable'] == 1 and f.rejected['stamp_not_increasing'] == 1


def test_a_gap_reinitialises_the_tilt_and_keeps_the_bias():
    f = TiltKalmanFilter()
    run(f, at_rest(0.0), 3.0, bias=lambda t: 0.01)
    bias = f.gyro_bias_rad_s
    tilt = 0.2
    est = f.update(T0 + 10 * 1_000_000_000, [0.0, G * math.sin(tilt), G * math.cos(tilt)],
                   [0.01, 0.0, 0.0])
    assert f.reinitialisations == 1
    assert est.roll == pytest.approx(tilt) and est.gyro_bias_rad_s == bias


def test_time_going_back_resets_the_filter():
    f = TiltKalmanFilter()
    run(f, at_rest(0.0), 2.0, bias=lambda t: 0.01)
    est = f.update(T0 - 5 * 1_000_000_000, [0.0, 0.0, G], [0.01, 0.0, 0.0])
    assert f.resets == 1 and est.gyro_bias_rad_s == 0.0 and not est.calibrated


def test_a_new_prior_bias_restarts_the_bias_estimate_and_keeps_the_tilt():
    f = TiltKalmanFilter()
    run(f, at_rest(0.1), 2.0, bias=lambda t: 0.01, noise=False)
    f.config = f.config.replace(initial_gyro_bias_rad_s=0.02, initial_bias_std_rad_s=0.001)
    assert f.gyro_bias_rad_s == 0.02 and f.bias_std_rad_s == pytest.approx(0.001)
    assert f.roll == pytest.approx(0.1, abs=1e-4)
    with pytest.raises(ValueError, match='must be a KalmanConfig'):
        f.config = FilterConfig()


# --- settings ------------------------------------------------------------------------------

@pytest.mark.parametrize('changes, message', [
    ({'gyro_noise_rad_s_rthz': 0.0}, r'gyro_noise_rad_s_rthz must be a finite number > 0'),
    ({'accel_noise_m_s2_rthz': -1.0}, r'accel_noise_m_s2_rthz must be a finite number > 0'),
    ({'accel_noise_m_s2_rthz': math.nan}, r'accel_noise_m_s2_rthz .* got nan'),
    ({'bias_drift_rad_s2_rthz': -1e-4}, r'bias_drift_rad_s2_rthz must be a finite number >= 0'),
    ({'initial_bias_std_rad_s': 0.0}, r'initial_bias_std_rad_s must be a finite number > 0'),
    ({'calibrated_bias_std_rad_s': math.inf}, r'calibrated_bias_std_rad_s .* got inf'),
    ({'imu_height_m': -0.1}, r'imu_height_m must be a number in \[0, 10\] m, got -0.1'),
    ({'imu_height_m': 11.0}, r'imu_height_m must be a number in \[0, 10\] m'),
    ({'initial_gyro_bias_rad_s': 100.0}, r'initial_gyro_bias_rad_s must be finite and within'),
    ({'adaptive_gain': 1}, r'adaptive_gain must be true or false, got 1'),
    ({'adaptive_full_trust_g': 0.3}, r'adaptive_full_trust_g < adaptive_no_trust_g'),
    ({'adaptive_full_trust_g': -0.1}, r'0 <= adaptive_full_trust_g'),
    ({'adaptive_no_trust_g': 1.5}, r'adaptive_no_trust_g <= 1 \(in g\), got 0.1 and 1.5'),
    ({'max_gap_s': 0.0}, r'max_gap_s must be a finite number > 0'),
    ({'stamp_reset_s': True}, r'stamp_reset_s must be a finite number > 0, got True'),
])
def test_settings_out_of_range_are_refused_with_the_reason(changes, message):
    with pytest.raises(ValueError, match=message):
        KalmanConfig().replace(**changes)


def test_unknown_settings_and_estimators_are_refused_naming_what_is_allowed():
    with pytest.raises(ValueError, match=r"unknown Kalman filter setting\(s\) \['tau'\]"):
        KalmanConfig().replace(tau=1.0)
    with pytest.raises(ValueError, match=r"unknown estimator 'ekf'; allowed: "
                                         r"\['complementary', 'kalman'\]"):
        make_estimator('ekf')
    with pytest.raises(ValueError, match='time_constant_s must be a finite number > 0'):
        estimator_config('complementary', time_constant_s=0.0)


@pytest.mark.parametrize('name', ESTIMATORS)
def test_every_estimator_takes_raw_samples_and_gives_an_estimate(name):
    f = make_estimator(name)
    est = f.update(T0, [0.0, 0.0, G], [0.0, 0.0, 0.0])
    assert isinstance(est, Estimate) and est.roll == pytest.approx(0.0)


@pytest.mark.parametrize('full, none, norm, weight', [
    (0.1, 0.2, G, 1.0), (0.1, 0.2, 1.15 * G, 0.5), (0.1, 0.2, 1.3 * G, 0.0),
    (0.0, 0.5, 1.25 * G, 0.5), (0.2, 0.4, 1.15 * G, 1.0),
])
def test_the_adaptive_thresholds_are_settings(full, none, norm, weight):
    f = TiltKalmanFilter(KalmanConfig(adaptive_full_trust_g=full, adaptive_no_trust_g=none,
                                      imu_height_m=0.0))
    est = f.update(T0, [0.0, 0.0, norm], [0.0, 0.0, 0.0])
    assert est.accel_weight == pytest.approx(weight)
