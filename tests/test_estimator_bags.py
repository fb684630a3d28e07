"""The tilt estimators on the reference bags' true runs (bags/reference, ideal sensing).

Each bag holds the true state (``state/true``, 100 Hz) and the commands of a run of the
ROS loop. The IMU the robot would have carried is rebuilt from them — the specific force at
the mount height with the tilt acceleration of the model under the recorded command, the
plant node's noise and gyro bias — and fed to the estimators; their tilt is compared with
the bag's truth. The bags begin with the held bike (the plant holds it at its initial state
until the controller is ready) and the run starts at the release the plant's diagnostics
report: the estimators are fed from the release on, so the Kalman filter has to learn the
bias on the moving bike (the held samples would give it a bike at rest to calibrate on).
"""

import math
from pathlib import Path

import numpy as np
import pytest

from rwbike_bringup.commands.analyze import contract_run_topics
from rwbike_imu.complementary import ComplementaryFilter, FilterConfig
from rwbike_imu.kalman import KalmanConfig, TiltKalmanFilter
from rwbike_msgs_py import bag, contract
from rwbike_plant import model, sensors

REFERENCE = Path(__file__).resolve().parent.parent / 'bags' / 'reference'
BAGS = sorted(p.name for p in REFERENCE.glob('*-ideal-*deg'))
TOPICS = contract_run_topics()
TRUTH_RATE_HZ = 100.0


def true_run(name: str):
    """The bag's true states ``(stamp_ns, x)`` from the release on and its commands
    ``(t_s, V)`` on one axis (seconds since the release)."""
    path = REFERENCE / name
    stamps, states = [], []
    for m in bag.read_messages(path, ['/' + contract.TRUE_STATE_TOPIC], decode=True):
        msg = m.message
        names = list(msg.name)
        i, j = names.index(contract.TILT_JOINT), names.index(contract.WHEEL_JOINT)
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        states.append([msg.position[i], msg.velocity[i], msg.position[j], msg.velocity[j]])
    series = bag.run_series(path, TOPICS, source='true')
    stamps, states = np.array(stamps), np.array(states)
    assert series.t0_source == 'release', f'{name}: no release in the plant\'s diagnostics'
    assert stamps[0] == series.first_ns < series.t0_ns, (
        f'{name}: first sample at {stamps[0]} ns, release at {series.t0_ns} ns')
    held = stamps < series.t0_ns
    # Held: the bike at rest at its initial state, up to a sample at the release itself.
    assert np.all(states[held] == states[0]) and np.all(states[0, [1, 3]] == 0.0), (
        f'{name}: the held samples are not a bike at rest: {states[held][:3]} ...')
    assert series.t0_ns in stamps, f'{name}: no sample at the release ({series.t0_ns} ns)'
    return stamps[~held], states[~held], series.t_voltage_s, series.voltage_v


def held_command(t_s: float, t_voltage, voltage) -> float:
    """The command applied just before ``t_s`` (a sample at a period boundary reads the old
    command, as the plant's do); 0 V before the first."""
    earlier = np.flatnonzero(t_voltage < t_s - 1e-9)
    return float(voltage[earlier[-1]]) if earlier.size else 0.0


def test_every_scenario_has_a_reference_bag():
    assert len(BAGS) == 9, f'reference bags found: {BAGS}'


@pytest.mark.parametrize('name', BAGS)
def test_the_rebuilt_tilt_acceleration_is_the_bags_own(name):
    # The model under the recorded command gives the change of the recorded tilt rate: the
    # command timing is right, so the rebuilt accelerometer is the robot's.
    stamps, x, t_v, v = true_run(name)
    t = (stamps - stamps[0]) * 1e-9   # since the release
    params = model.preset('paper')
    predicted = [model.dynamics(params, 0.5 * (x[k] + x[k + 1]),
                                held_command(t[k + 1], t_v, v))[1] for k in range(len(t) - 1)]
    measured = np.diff(x[:, 1]) / np.diff(t)
    assert np.sqrt(np.mean((np.array(predicted) - measured) ** 2)) < 0.01   # rad/s², of ~2


@pytest.mark.parametrize('name', BAGS)
def test_the_kalman_filter_follows_the_true_tilt_of_a_recorded_run(name):
    stamps, x, t_v, v = true_run(name)
    t = (stamps - stamps[0]) * 1e-9   # since the release
    params = model.preset('paper')
    imu = sensors.ImuModel(sensors.DEFAULT_IMU_HEIGHT_M, params.gravity_m_s2,
                           sensors.DEFAULT_GYRO_BIAS_RAD_S, sensors.DEFAULT_GYRO_NOISE_STD_RAD_S,
                           sensors.DEFAULT_ACCEL_NOISE_STD_M_S2, np.random.default_rng(0))
    per_rt_hz = 1.0 / math.sqrt(TRUTH_RATE_HZ)   # the noise per sample as densities
    kalman = TiltKalmanFilter(KalmanConfig(
        gyro_noise_rad_s_rthz=sensors.DEFAULT_GYRO_NOISE_STD_RAD_S * per_rt_hz,
        accel_noise_m_s2_rthz=sensors.DEFAULT_ACCEL_NOISE_STD_M_S2 * per_rt_hz))
    complementary = ComplementaryFilter(FilterConfig(calibration_duration_s=0.0))
    errors, old_errors, bias_errors = [], [], []
    for k, stamp in enumerate(stamps):
        tilt_acc = model.dynamics(params, x[k], held_command(t[k], t_v, v))[1]
        s = imu.sample(x[k, 0], x[k, 1], tilt_acc)
        est = kalman.update(int(stamp), s.accel, s.gyro)
        errors.append(est.roll - x[k, 0])
        bias_errors.append(est.gyro_bias_rad_s - sensors.DEFAULT_GYRO_BIAS_RAD_S)
        old_errors.append(complementary.update(int(stamp), s.accel, s.gyro).roll - x[k, 0])
    settled = t >= 1.0
    new, old = np.abs(errors)[settled], np.abs(old_errors)[settled]
    assert np.mean(new) < 1e-3                       # rad, against a start of 1-3°
    assert np.mean(new) < np.mean(old) / 3           # the old filter (no calibration possible)
    assert abs(bias_errors[-1]) < 1e-3               # learnt on the moving bike
    # The first sample cannot be corrected (no gyro difference yet: the tilt acceleration
    # at release is unknown); within half a second the filter has caught up.
    assert np.max(np.abs(errors)[t >= 0.5]) < math.radians(0.25)
