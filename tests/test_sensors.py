"""Sensor models and the plant's stepping core (rwbike_plant.sensors, rwbike_plant.plant_core)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_imu.complementary import accel_roll
from rwbike_plant import model, plant_core, sensors
from rwbike_plant.plant_core import PlantCore
from rwbike_plant.plant_drivers import LockstepPlant, RealtimePlant

G = 9.81
RATES = {'imu': 200.0, 'encoder': 100.0, 'truth': 100.0}
TILT_2DEG = (math.radians(2.0), 0.0, 0.0, 0.0)


def _imu(noise=0.0, bias=0.0, height=0.25, seed=0):
    return sensors.ImuModel(height, G, bias, noise, noise, np.random.default_rng(seed))


def _core(preset='paper', x0=TILT_2DEG, start_ns=1_000_000_000, noise=0.0,
          seed=0, rates=RATES, **kw):
    return PlantCore(model.preset(preset), x0, start_ns, imu=_imu(noise, seed=seed),
                     encoder=sensors.EncoderModel(1600), rates_hz=rates, **kw)


# --- IMU -------------------------------------------------------------------------------------

@pytest.mark.parametrize('tilt_deg', [-60.0, -3.0, -0.5, 0.0, 0.5, 2.0, 3.0, 45.0, 89.0])
def test_accelerometer_at_rest_gives_the_tilt(tilt_deg):
    tilt = math.radians(tilt_deg)
    sample = _imu(height=0.25).sample(tilt, 0.0, 0.0)
    assert accel_roll(sample.accel) == pytest.approx(tilt, abs=1e-12)
    assert np.linalg.norm(sample.accel) == pytest.approx(G)
    assert sample.accel[0] == 0.0


def test_accelerometer_sign_convention_matches_the_model():
    # Positive tilt is the direction gravity's torque pushes (eq. (6): a θ̈ = b sin θ − T_r):
    # tilted by +θ, the +y axis of the IMU points partly up, so f_y = g sin θ > 0.
    params = model.preset('paper')
    x = np.array([math.radians(2.0), 0.0, 0.0, 0.0])
    assert model.dynamics(params, x, 0.0)[1] > 0
    assert _imu().sample(x[0], 0.0, 0.0).accel[1] > 0


@pytest.mark.parametrize('height', [0.0, 0.25, 0.4])
def test_accelerometer_sees_the_frames_own_acceleration(height):
    tilt, rate, acc = 0.1, 2.0, 5.0
    f = sensors.specific_force(tilt, rate, acc, height, G)
    assert f[1] == pytest.approx(G * math.sin(tilt) - height * acc)
    assert f[2] == pytest.approx(G * math.cos(tilt) - height * rate ** 2)


def test_specific_force_matches_a_numerical_derivative_of_the_imu_position():
    # p(t) = r (0, -sin θ, cos θ) along θ(t) = 0.2 + 0.5 t + 1.5 t²; f = R(θ)ᵀ (p̈ + (0, 0, g)).
    r, t, h = 0.3, 0.4, 1e-4

    def theta(s):
        return 0.2 + 0.5 * s + 1.5 * s * s

    def p(s):
        return r * np.array([0.0, -math.sin(theta(s)), math.cos(theta(s))])

    acc_world = (p(t + h) - 2 * p(t) + p(t - h)) / h ** 2 + np.array([0.0, 0.0, G])
    th = theta(t)
    y_imu = np.array([0.0, math.cos(th), math.sin(th)])
    z_imu = np.array([0.0, -math.sin(th), math.cos(th)])
    expected = np.array([0.0, acc_world @ y_imu, acc_world @ z_imu])
    got = sensors.specific_force(th, 0.5 + 3.0 * t, 3.0, r, G)
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_gyro_reads_tilt_rate_plus_bias():
    sample = _imu(bias=0.01).sample(0.1, 0.3, 0.0)
    np.testing.assert_allclose(sample.gyro, [0.31, 0.0, 0.0])


def test_noise_is_reproducible_and_has_the_requested_spread():
    a = [_imu(noise=0.05, seed=3).sample(0.0, 0.0, 0.0) for _ in range(1)]
    b = [_imu(noise=0.05, seed=3).sample(0.0, 0.0, 0.0) for _ in range(1)]
    np.testing.assert_array_equal(a[0].accel, b[0].accel)
    imu = _imu(noise=0.05, seed=4)
    gyros = np.array([imu.sample(0.0, 0.0, 0.0).gyro for _ in range(4000)])
    assert gyros.std(axis=0) == pytest.approx([0.05] * 3, rel=0.08)
    assert np.abs(gyros.mean(axis=0)).max() < 0.005


@pytest.mark.parametrize('kwargs, match', [
    ({'imu_height_m': -1.0}, 'imu_height_m'),
    ({'gyro_noise_std_rad_s': math.nan}, 'gyro_noise_std_rad_s'),
    ({'accel_noise_std_m_s2': -0.1}, 'accel_noise_std_m_s2'),
    ({'gravity_m_s2': 0.0}, 'gravity_m_s2'),
    ({'gyro_bias_rad_s': math.inf}, 'gyro_bias_rad_s'),
])
def test_imu_model_refuses_bad_settings(kwargs, match):
    args = dict(imu_height_m=0.25, gravity_m_s2=G, gyro_bias_rad_s=0.0,
                gyro_noise_std_rad_s=0.0, accel_noise_std_m_s2=0.0,
                rng=np.random.default_rng(0))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        sensors.ImuModel(**args)


# --- encoder ---------------------------------------------------------------------------------

@given(angle=st.floats(-1e4, 1e4))
def test_encoder_angle_error_is_within_half_a_count(angle):
    enc = sensors.EncoderModel(1600)
    reading = enc.sample(0, angle, 0.0)
    assert abs(reading.angle - angle) <= enc.resolution_rad / 2 + 1e-9
    assert reading.angle == reading.count * enc.resolution_rad


def test_encoder_speed_is_the_count_difference_over_the_period():
    enc = sensors.EncoderModel(1600, nominal_period_s=0.01)
    step = enc.resolution_rad
    first = enc.sample(0, 0.0, 10.0)
    assert first.speed == pytest.approx(round(10.0 / (step / 0.01)) * step / 0.01)
    second = enc.sample(10_000_000, 0.1, 10.0)  # 10 ms later, 0.1 rad further
    assert second.speed == pytest.approx(second.count * step / 0.01)
    assert abs(second.speed - 10.0) <= step / 0.01
    with pytest.raises(ValueError, match='not after'):
        enc.sample(10_000_000, 0.2, 10.0)


@pytest.mark.parametrize('counts', [0, -5, 1.5, True])
def test_encoder_refuses_bad_counts(counts):
    with pytest.raises(ValueError, match='counts_per_rev'):
        sensors.EncoderModel(counts)


# --- plant core ----------------------------------------------------------------------------

def _offline(preset, x0, voltages, period_s=0.01, step=0.001, limit=12.0):
    params = model.preset(preset)
    xs = [np.asarray(x0, dtype=float)]
    for v in voltages:
        xs.append(model.integrate(params, xs[-1], float(np.clip(v, -limit, limit)), period_s,
                                  step))
    return np.array(xs)


@pytest.mark.parametrize('preset', sorted(model.PRESETS))
def test_lockstep_core_matches_offline_integration(preset):
    x0 = (math.radians(2.0), 0.0, 0.0, 0.0)
    plant = LockstepPlant(_core(preset, x0), 0.01)
    truth = [plant.start().truth]
    voltages = [14.0 * math.sin(0.7 * k) for k in range(40)]
    for v in voltages:
        truth.append(plant.step(v)[-1].truth)
    np.testing.assert_allclose(np.array(truth), _offline(preset, x0, voltages), rtol=0,
                               atol=1e-12)


def test_lockstep_samples_every_stream_at_every_boundary_and_imu_in_between():
    plant = LockstepPlant(_core(), 0.01, duration_s=0.05)
    first = plant.start()
    assert first.stamp_ns == 1_000_000_000 and first.imu and first.encoder
    stamps = {'imu': [first.stamp_ns], 'encoder': [first.stamp_ns], 'truth': [first.stamp_ns]}
    while not plant.finished:
        out = plant.step(1.0)
        boundary = out[-1]
        assert boundary.stamp_ns == plant.t_k_ns
        assert boundary.imu is not None and boundary.encoder is not None \
            and boundary.truth is not None
        for s in out:
            for name in stamps:
                if getattr(s, name) is not None:
                    stamps[name].append(s.stamp_ns)
    assert plant.k == 5
    assert stamps['imu'] == [1_000_000_000 + 5_000_000 * i for i in range(11)]
    assert stamps['encoder'] == stamps['truth'] == [1_000_000_000 + 10_000_000 * i
                                                   for i in range(6)]


def test_lockstep_samples_slow_streams_at_every_boundary():
    plant = LockstepPlant(_core(rates={'imu': 400.0, 'encoder': 50.0, 'truth': 20.0}), 0.01)
    plant.start()
    for _ in range(3):
        out = plant.step(0.0)
        assert [s.stamp_ns - plant.t_k_ns for s in out] == [-7_500_000, -5_000_000,
                                                             -2_500_000, 0]
        assert out[-1].encoder is not None and out[-1].truth is not None
        assert all(s.encoder is None and s.truth is None for s in out[:-1])


@pytest.mark.parametrize('rates', [{'imu': 300.0, 'encoder': 100.0, 'truth': 100.0},
                                   {'imu': 200.0, 'encoder': 100.0, 'truth': 40.0}])
def test_lockstep_refuses_rates_that_do_not_fit_the_control_period(rates):
    with pytest.raises(ValueError, match='does not divide the control period'):
        LockstepPlant(_core(rates=rates), 0.01)


def test_lockstep_refuses_non_finite_commands_without_advancing():
    plant = LockstepPlant(_core(), 0.01)
    plant.start()
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match='finite'):
            plant.step(bad)
    assert plant.k == 0 and plant.core.t_ns == 1_000_000_000
    assert plant.core.counters.commands_rejected == 3
    assert plant.core.commanded_v == 0.0


def test_voltage_is_clipped_to_the_supply():
    core = _core(voltage_limit_v=6.0)
    assert core.command(20.0) == 6.0
    assert core.command(-7.5) == -6.0
    assert core.command(3.0) == 3.0


def test_push_matches_offline_integration_with_the_disturbance():
    x0 = (0.0, 0.0, 0.0, 0.0)
    plant = LockstepPlant(_core('paper', x0, push_duration_s=0.03), 0.01)
    plant.start()
    plant.core.push(4.0, start_ns=1_000_000_000 + 20_000_000)
    params = model.preset('paper')
    x = np.array(x0)
    for k in range(8):
        out = plant.step(0.0)
        d = 4.0 if 2 <= k < 5 else 0.0
        x = model.integrate(params, x, 0.0, 0.01, 0.001, disturbance_torque=d)
        np.testing.assert_allclose(out[-1].truth, x, atol=1e-12)
    assert plant.core.pushes == ()


def test_push_inside_a_period_splits_the_integration():
    core = _core('paper', (0.0, 0.0, 0.0, 0.0), push_duration_s=0.004)
    core.push(-2.0, start_ns=core.t_ns + 3_000_000)
    core.advance(core.t_ns + 10_000_000)
    params = model.preset('paper')
    x = model.integrate(params, np.zeros(4), 0.0, 0.003, 0.001)
    x = model.integrate(params, x, 0.0, 0.004, 0.001, disturbance_torque=-2.0)
    x = model.integrate(params, x, 0.0, 0.003, 0.001)
    np.testing.assert_allclose(core.state, x, atol=1e-14)
    with pytest.raises(ValueError, match='finite'):
        core.push(math.nan)


def test_imu_in_the_plant_sees_the_tangential_acceleration():
    core = _core('paper', (0.0, 0.0, 0.0, 0.0))
    core.command(12.0)
    s = core.sample(['imu'])
    tilt_acc = model.dynamics(core.params, np.zeros(4), 12.0)[1]
    assert tilt_acc < 0
    assert s.imu.accel[1] == pytest.approx(-0.25 * tilt_acc)


def test_lockstep_runs_are_deterministic_with_the_same_seed():
    def run(seed):
        plant = LockstepPlant(_core(noise=0.05, seed=seed), 0.01)
        out = [plant.start()]
        for k in range(20):
            out += plant.step(5.0 * math.cos(k))
        return np.array([np.concatenate([s.imu.accel, s.imu.gyro]) for s in out if s.imu])

    np.testing.assert_array_equal(run(11), run(11))
    assert not np.array_equal(run(11), run(12))


def test_realtime_watchdog_applies_zero_volts_after_the_timeout():
    rt = RealtimePlant(_core(), command_timeout_s=0.1)
    t0 = rt.core.t_ns
    assert rt.watchdog_active and rt.core.applied_v == 0.0
    rt.command(5.0, t0 + 10_000_000)
    assert not rt.watchdog_active and rt.core.applied_v == 5.0
    rt.tick(t0 + 100_000_000)
    assert not rt.watchdog_active
    samples = rt.tick(t0 + 150_000_000)
    assert rt.watchdog_active and rt.core.applied_v == 0.0
    assert rt.core.counters.watchdog_trips == 1
    assert [s.stamp_ns - t0 for s in samples if s.imu] == [105_000_000, 110_000_000,
                                                          115_000_000, 120_000_000,
                                                          125_000_000, 130_000_000,
                                                          135_000_000, 140_000_000,
                                                          145_000_000, 150_000_000]
    rt.command(math.nan, t0 + 160_000_000)
    assert rt.watchdog_active and rt.core.counters.commands_rejected == 1


def test_realtime_watchdog_switches_at_the_deadline_exactly():
    params = model.preset('paper')
    rt = RealtimePlant(_core('paper', (0.0, 0.0, 0.0, 0.0)), command_timeout_s=0.1)
    t0 = rt.core.t_ns
    rt.command(6.0, t0)
    rt.tick(t0 + 300_000_000)
    x = model.integrate(params, np.zeros(4), 6.0, 0.1, 0.001)
    x = model.integrate(params, x, 0.0, 0.2, 0.001)
    np.testing.assert_allclose(rt.core.state, x, atol=1e-10)


def test_reset_state_puts_the_bike_back_and_time_goes_on():
    params = model.preset('paper')
    plant = LockstepPlant(_core('paper', (0.0, 0.0, 0.0, 0.0), push_duration_s=0.5), 0.01)
    plant.start()
    plant.core.push(3.0)
    for _ in range(30):
        last = plant.step(12.0)[-1]
    assert abs(last.encoder.angle) > 1.0 and plant.core.pushes
    x0 = (math.radians(1.0), 0.0, 0.0, 0.0)
    plant.core.reset_state(x0)
    assert plant.core.pushes == () and plant.core.t_ns == last.stamp_ns
    out = plant.step(2.0)[-1]
    assert out.stamp_ns == last.stamp_ns + 10_000_000
    np.testing.assert_allclose(out.truth, model.integrate(params, np.array(x0), 2.0, 0.01,
                                                          0.001), atol=1e-12)
    # The encoder starts afresh: no speed spike from the angle jumping back to 0.
    assert abs(out.encoder.speed - out.truth[3]) < 0.4
    with pytest.raises(ValueError, match='state'):
        plant.core.reset_state((math.nan, 0.0, 0.0, 0.0))


def test_realtime_watchdog_is_the_command_watchdog():
    rt = RealtimePlant(_core(), command_timeout_s=0.1)
    t0 = rt.core.t_ns
    rt.command(4.0, t0 + 20_000_000)
    rt.tick(t0 + 400_000_000)
    status = rt.watchdog_status()
    assert status.tripped and status.tripped_at_ns == t0 + 120_000_000
    assert status.last_command_ns == t0 + 20_000_000 == rt.last_command_ns
    rt.command_timeout_s = 0.25
    assert rt.watchdog.command_timeout_s == 0.25
    with pytest.raises(ValueError, match='command_timeout_s'):
        rt.command_timeout_s = -1.0


def test_realtime_skips_a_long_stall():
    rt = RealtimePlant(_core(), command_timeout_s=0.0, max_catch_up_s=0.5)
    t0 = rt.core.t_ns
    samples = rt.tick(t0 + 10_000_000_000)
    assert rt.core.t_ns == t0 + 10_000_000_000
    assert rt.core.counters.skipped_s == pytest.approx(9.5)
    assert len([s for s in samples if s.imu]) == 101  # 10.5 s to 11.0 s, both ends


@pytest.mark.parametrize('kwargs, match', [
    ({'physics_step_s': 0.0}, 'physics_step_s'),
    ({'voltage_limit_v': -1.0}, 'voltage_limit_v'),
    ({'rates': {'imu': 200.0, 'encoder': 100.0}}, 'truth'),
    ({'rates': {'imu': 0.0, 'encoder': 100.0, 'truth': 100.0}}, 'imu_rate_hz'),
    ({'x0': (math.nan, 0, 0, 0)}, 'tilt=nan'),
])
def test_plant_core_refuses_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _core(**kwargs)


def test_period_ns_rounds_to_integer_nanoseconds():
    assert plant_core.period_ns(200.0) == 5_000_000
    assert plant_core.period_ns(300.0) == 3_333_333
    with pytest.raises(ValueError, match='rate_hz'):
        plant_core.period_ns(-1.0)


@settings(max_examples=50, deadline=None)
@given(voltages=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32),
                         min_size=1, max_size=15))
def test_lockstep_state_stays_finite_for_any_command_sequence(voltages):
    plant = LockstepPlant(_core(), 0.01)
    plant.start()
    for v in voltages:
        try:
            out = plant.step(v)
        except ValueError:
            assert not math.isfinite(v)
            continue
        assert np.all(np.isfinite(out[-1].truth))
        assert abs(plant.core.applied_v) <= 12.0


# --- the noise from the release (noise_from_release, --noise-from-release) ------------------

def _free_imu_samples(seed: int, from_release: bool, held_periods: int, n: int = 40):
    """The IMU samples of the first ``n`` IMU periods after a hold of ``held_periods``."""
    imu = sensors.ImuModel(0.25, G, 0.01, sensors.DEFAULT_GYRO_NOISE_STD_RAD_S,
                           sensors.DEFAULT_ACCEL_NOISE_STD_M_S2,
                           *sensors.noise_sources(seed, from_release))
    core = PlantCore(model.preset('paper'), TILT_2DEG, 0, imu=imu,
                     encoder=sensors.EncoderModel(1600), rates_hz=RATES)
    core.held = True
    imu_ns = plant_core.period_ns(RATES['imu'])
    core.advance(held_periods * imu_ns, include_end=False)
    core.let_go()
    samples = core.advance(core.t_ns + n * imu_ns, include_end=False)
    return np.array([np.concatenate([s.imu.accel, s.imu.gyro]) for s in samples
                     if s.imu is not None])


@given(seed=st.integers(0, 2 ** 31 - 1), hold_a=st.integers(1, 400),
       hold_b=st.integers(1, 400))
@settings(max_examples=25)
def test_with_noise_from_release_the_free_run_reads_the_same_noise_whatever_the_hold(
        seed, hold_a, hold_b):
    a = _free_imu_samples(seed, True, hold_a)
    b = _free_imu_samples(seed, True, hold_b)
    assert len(a) == len(b) > 0
    np.testing.assert_array_equal(a, b)


def test_without_it_the_noise_goes_on_from_the_hold():
    a = _free_imu_samples(0, False, 100)
    b = _free_imu_samples(0, False, 101)
    assert not np.allclose(a, b)                  # one more held sample: other noise
    assert np.array_equal(a, _free_imu_samples(0, False, 100))   # but still seeded


def test_the_release_stream_is_not_the_held_one():
    rng, release_rng = sensors.noise_sources(7, True)
    assert sensors.noise_sources(7, False)[1] is None
    assert not np.allclose(rng.standard_normal(6), release_rng.standard_normal(6))
