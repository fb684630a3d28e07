"""The offline closed loop with IMU sensing (rwbike_control.sensed_loop)."""

import math

import numpy as np
import pytest

from rwbike_control import closed_loop
from rwbike_control.sensed_loop import DEFAULT_HOLD_S, SensorSetup, simulate_sensed
from rwbike_control.strategies import STRATEGIES

#: The demo's targets (issue 13): imu-sensing MAE from 1° within this factor of the ideal.
MAE_RATIO_TARGET = 1.3


@pytest.mark.parametrize('strategy', ['lqr', 'lmpc'])
def test_ideal_sensing_reproduces_the_offline_closed_loop_exactly(strategy):
    x0 = closed_loop.initial_state(2.0)
    reference = closed_loop.simulate(strategy, x0)
    run = simulate_sensed(strategy, x0, sensing='ideal')
    assert np.array_equal(run.trajectory.t, reference.t)
    assert np.array_equal(run.trajectory.x, reference.x)
    assert np.array_equal(run.trajectory.voltage, reference.voltage)
    assert np.array_equal(run.trajectory.v_control, reference.v_control)
    assert run.estimator == '' and run.t_estimate_s.size == 0


@pytest.mark.parametrize('strategy', STRATEGIES)
def test_kalman_sensing_from_1deg_is_within_the_target_of_ideal_sensing(strategy):
    x0 = closed_loop.initial_state(1.0)
    ideal = closed_loop.simulate(strategy, x0).criteria().mae_rad
    run = simulate_sensed(strategy, x0, estimator='kalman')
    assert run.criteria().mae_rad <= MAE_RATIO_TARGET * ideal
    assert run.rejected_samples == 0


@pytest.mark.parametrize('strategy', STRATEGIES)
def test_kalman_sensing_from_3deg_settles(strategy):
    run = simulate_sensed(strategy, closed_loop.initial_state(3.0), estimator='kalman')
    assert math.isfinite(run.criteria().settling_time_s)


def test_the_complementary_filter_without_calibration_misses_the_target():
    # Today's demo set-up (issue 13 measured 2.3x): the test above is not one that cannot fail.
    x0 = closed_loop.initial_state(1.0)
    ideal = closed_loop.simulate('lqr', x0).criteria().mae_rad
    run = simulate_sensed('lqr', x0, estimator='complementary',
                          estimator_settings={'calibration_duration_s': 0.0})
    assert run.criteria().mae_rad > 2.0 * ideal
    assert not math.isfinite(run.criteria().settling_time_s)


@pytest.mark.parametrize('estimator, settings, early_max, late_max', [
    ('kalman', {}, 5e-4, 5e-4),
    ('complementary', {'calibration_duration_s': 0.0}, None, None),
])
def test_the_estimators_error_over_time(estimator, settings, early_max, late_max):
    # The two errors issue 13 measured: at the motor's kick (first 0.5 s) the tangential
    # acceleration; later the gyro bias times the filter's time constant.
    run = simulate_sensed('lqr', closed_loop.initial_state(1.0), estimator=estimator,
                          estimator_settings=settings)
    early = run.mean_tilt_error_rad(0.0, 0.5)
    late = run.mean_tilt_error_rad(1.0, 3.0)
    if early_max is None:
        assert abs(early) > 2e-3 and abs(late) > 2e-3
    else:
        assert abs(early) < early_max and abs(late) < late_max


def test_the_bike_is_held_before_release_and_the_estimator_calibrates_meanwhile():
    x0 = closed_loop.initial_state(2.0)
    run = simulate_sensed('lqr', x0, estimator='kalman')
    held = run.t_estimate_s < 0
    assert run.hold_s == pytest.approx(DEFAULT_HOLD_S)
    assert run.t_estimate_s[0] == pytest.approx(-DEFAULT_HOLD_S)
    assert np.all(run.tilt_true_rad[held] == x0[0])
    assert not run.calibrated[0] and run.calibrated[np.flatnonzero(~held)[0]]
    assert np.array_equal(run.trajectory.x[0], x0) and run.trajectory.t[0] == 0.0
    assert run.gyro_bias_estimate_rad_s[~held][0] == pytest.approx(
        SensorSetup().gyro_bias_rad_s, abs=2e-3)


def test_without_a_hold_the_estimator_starts_at_release():
    run = simulate_sensed('lqr', closed_loop.initial_state(1.0), hold_s=0.0)
    assert run.hold_s == 0.0 and run.t_estimate_s[0] == 0.0
    assert run.t_estimate_s.size == run.tilt_error_rad.size == 601   # 200 Hz over 3 s


def test_the_sensors_follow_their_setup():
    x0 = closed_loop.initial_state(1.0)
    exact = SensorSetup(gyro_bias_rad_s=0.0, gyro_noise_std_rad_s=0.0, accel_noise_std_m_s2=0.0)
    a = simulate_sensed('lqr', x0, sensor_setup=exact)
    b = simulate_sensed('lqr', x0, sensor_setup=SensorSetup(noise_seed=1))
    c = simulate_sensed('lqr', x0, sensor_setup=SensorSetup(noise_seed=1))
    assert np.max(np.abs(a.tilt_error_rad)) < np.max(np.abs(b.tilt_error_rad))
    assert np.array_equal(b.trajectory.x, c.trajectory.x)   # same seed, same run


@pytest.mark.parametrize('kwargs, message', [
    ({'sensing': 'gps'}, r"unknown sensing 'gps'; allowed: \['imu', 'ideal'\]"),
    ({'estimator': 'ekf'}, r"unknown estimator 'ekf'"),
    ({'estimator_settings': {'imu_height_m': -1.0}}, r'imu_height_m must be a number in'),
    ({'hold_s': -1.0}, r'hold_s must be a finite number >= 0, got -1.0'),
    ({'hold_s': math.nan}, r'hold_s must be a finite number >= 0, got nan'),
    ({'sensor_setup': SensorSetup(imu_rate_hz=400.0)},
     r'IMU period \(2500000 ns at imu_rate_hz 400\) must be a whole number of physics steps'),
    ({'sensor_setup': SensorSetup(encoder_rate_hz=300.0)}, r'does not divide the control period'),
    ({'sensor_setup': SensorSetup(imu_height_m=-0.5)}, r'imu_height_m must be a finite number'),
    ({'duration_s': 0.0}, r'duration_s must be a finite number > 0'),
])
def test_bad_arguments_are_refused_with_the_reason(kwargs, message):
    with pytest.raises(ValueError, match=message):
        simulate_sensed('lqr', closed_loop.initial_state(1.0), **kwargs)
