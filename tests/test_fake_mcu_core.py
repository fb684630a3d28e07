"""The fake microcontroller's firmware in virtual time (rwbike_plant.fake_mcu_core), and the
closed loop through the link against the simulated plant's path
(rwbike_bringup.hardware_loop): deterministic, no pty, no ROS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwbike_bringup import hardware_loop
from rwbike_control.strategies import STRATEGIES
from rwbike_plant import model, protocol, sensors
from rwbike_plant import protocol_units as units
from rwbike_plant.fake_mcu_core import FakeMcu, FaultPlan

MS = 1_000_000


def make(tilt_deg=2.0, **kwargs) -> FakeMcu:
    params = model.preset('paper')
    imu = sensors.ImuModel(0.25, params.gravity_m_s2, 0.01, 0.0, 0.0,
                           np.random.default_rng(0))
    return FakeMcu(params, [math.radians(tilt_deg), 0, 0, 0], 0, imu=imu,
                   encoder=sensors.EncoderModel(1600, 0.01), **kwargs)


def decode(mcu: FakeMcu) -> list:
    return protocol.StreamDecoder().feed(mcu.take_output())


def send(mcu: FakeMcu, t_ns: int, *messages) -> None:
    mcu.receive(b''.join(protocol.encode_frame(m, i) for i, m in enumerate(messages)), t_ns)


def test_the_held_bike_gives_the_samples_of_a_bike_at_rest():
    mcu = make(3.0)
    mcu.advance(1000 * MS)
    frames = [f.message for f in decode(mcu)]
    imu = [m for m in frames if isinstance(m, protocol.ImuSample)]
    enc = [m for m in frames if isinstance(m, protocol.EncoderSample)]
    status = [m for m in frames if isinstance(m, protocol.Status)]
    assert len(imu) == 201 and len(enc) == 101 and len(status) == 11   # 200, 100, 10 Hz
    assert [m.t_us for m in imu[:3]] == [0, 5000, 10000]
    g = model.preset('paper').gravity_m_s2
    expected = units.accel_counts((0.0, g * math.sin(math.radians(3.0)),
                                      g * math.cos(math.radians(3.0))))
    assert all(m.accel == expected for m in imu)           # no noise here, at rest
    assert all(m.gyro == units.gyro_counts((0.01, 0, 0)) for m in imu)   # the bias
    assert all(m.count == 0 for m in enc)
    assert not any(m.armed for m in status) and mcu.held
    rows = mcu.take_rows()
    assert all(r.held and r.state[0] == math.radians(3.0) for r in rows)


def test_arming_lets_go_and_duties_drive_the_motor():
    mcu = make(2.0)
    mcu.advance(100 * MS)
    send(mcu, 100 * MS, protocol.Arm(True), protocol.MotorCommand(5000, 12000))
    assert not mcu.held and mcu.armed and mcu.applied_v == 6.0
    mcu.advance(150 * MS)
    send(mcu, 150 * MS, protocol.MotorCommand(-2500, 12000))
    mcu.advance(200 * MS)   # the next periodic STATUS has the duty applied
    statuses = [f.message for f in decode(mcu) if isinstance(f.message, protocol.Status)]
    assert statuses[-1].t_us == 200_000 and statuses[-1].armed and statuses[-1].duty == -2500
    assert statuses[-1].faults == 0


def test_the_motor_watchdog_gives_zero_volts_exactly_after_its_timeout():
    mcu = make(0.0)
    send(mcu, 0, protocol.Arm(True))
    for k in range(5):   # commands every 10 ms, then none
        mcu.advance(k * 10 * MS)
        send(mcu, k * 10 * MS + 1, protocol.MotorCommand(1000, 12000))
    last = 40 * MS + 1
    for t in range(41, 400):
        mcu.advance(t * MS)
        send(mcu, t * MS, protocol.Heartbeat(t))   # the link is alive, the commands are not
    rows = [r for r in mcu.take_rows() if not r.held]
    timeout_ns = int(protocol.MOTOR_WATCHDOG_S * 1e9)
    assert all(r.applied_v == pytest.approx(1.2) for r in rows if r.t_ns < last + timeout_ns)
    assert all(r.applied_v == 0.0 and r.watchdog for r in rows if r.t_ns >= last + timeout_ns)
    statuses = [f.message for f in decode(mcu) if isinstance(f.message, protocol.Status)]
    assert statuses[-1].faults & protocol.FAULT_MOTOR_WATCHDOG and statuses[-1].armed


def test_a_silent_host_disarms_the_mcu():
    mcu = make(0.0)
    send(mcu, 0, protocol.Arm(True), protocol.MotorCommand(1000, 12000))
    mcu.advance(499 * MS)
    assert mcu.armed
    mcu.advance(501 * MS)
    assert not mcu.armed and mcu.applied_v == 0.0
    statuses = [f.message for f in decode(mcu) if isinstance(f.message, protocol.Status)]
    assert statuses[-1].faults & protocol.FAULT_LINK_TIMEOUT and not statuses[-1].armed
    send(mcu, 600 * MS, protocol.MotorCommand(1000, 12000))   # ignored while disarmed
    assert mcu.applied_v == 0.0 and mcu.stats['commands_while_disarmed'] == 1


def test_heartbeats_are_echoed():
    mcu = make()
    send(mcu, 7 * MS, protocol.Heartbeat(123456))
    replies = [f.message for f in decode(mcu) if isinstance(f.message, protocol.HeartbeatReply)]
    assert replies == [protocol.HeartbeatReply(7000, 123456, 0)]


def test_a_supply_below_the_mcus_own_limit_keeps_the_motor_off():
    mcu = make(0.0, supply_v=5.0)
    send(mcu, 0, protocol.Arm(True), protocol.MotorCommand(10000, 5000))
    assert mcu.applied_v == 0.0
    mcu.advance(100 * MS)
    statuses = [f.message for f in decode(mcu) if isinstance(f.message, protocol.Status)]
    assert statuses[-1].faults & protocol.FAULT_UNDERVOLTAGE and statuses[-1].supply_mv == 5000


@pytest.mark.parametrize('drift_ppm, start_us', [(0.0, 0), (250.0, 2 ** 32 - 100_000)])
def test_the_mcu_clock_drifts_and_wraps(drift_ppm, start_us):
    mcu = make(clock_drift_ppm=drift_ppm, clock_start_us=start_us)
    assert mcu.mcu_us(0) == start_us
    assert mcu.mcu_us(1_000_000_000) == (start_us + 1_000_000 + int(drift_ppm)) % 2 ** 32


def test_injected_faults_are_dropped_frames_crc_errors_and_garbage():
    log = []
    mcu = make(faults=FaultPlan(drop_fraction=0.1, corrupt_fraction=0.1, garbage_hz=50,
                                seed=1), frame_log=lambda *a: log.append(a))
    mcu.advance(2000 * MS)
    items = decode(mcu)
    good = [i for i in items if isinstance(i, protocol.Frame)]
    errors = [i for i in items if isinstance(i, protocol.FrameError)]
    s = mcu.stats
    assert s['dropped'] > 0 and s['corrupted'] > 0 and s['garbage_bursts'] > 0
    assert len(good) == s['frames'] - s['dropped'] - s['corrupted']
    assert sum(e.kind == 'crc' for e in errors) >= s['corrupted']
    # Every sample that came through is one the fake logged as sent, unchanged.
    sent = {(fate, seq) for fate, seq, _ in log}
    for f in good:
        if isinstance(f.message, (protocol.ImuSample, protocol.EncoderSample)):
            assert ('sent', f.seq) in sent


def test_frames_of_another_version():
    mcu = make(faults=FaultPlan(version=2))
    mcu.advance(10 * MS)
    items = decode(mcu)
    assert items and all(isinstance(i, protocol.FrameError) and i.version == 2 for i in items)


@pytest.mark.parametrize('kwargs, match', [
    ({'drop_fraction': 1.5}, r'drop_fraction must be in \[0, 1\], got 1.5'),
    ({'garbage_hz': -1.0}, 'garbage_hz must be a finite number >= 0'),
    ({'version': 300}, r'version must be a byte \(0-255\), got 300'),
])
def test_bad_fault_plans_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FaultPlan(**kwargs)


# --- the closed loop through the link, in virtual time ----------------------------------------

@pytest.mark.parametrize('strategy', STRATEGIES)
@pytest.mark.parametrize('tilt_deg', [2.0, 3.0])
def test_the_link_keeps_the_criteria_of_the_simulated_plant_within_10_percent(strategy,
                                                                               tilt_deg):
    # The same physics, sensors, filter and strategy, in one virtual clock: through the
    # protocol (MinIMU-9 and encoder resolution, frames, clock mapping, duty, 0.5 ms each
    # way) and straight as the simulated plant publishes. Deterministic, so it cannot fail
    # by chance; the realtime runs of the processes are in test_hardware_stack.py.
    through = hardware_loop.run(strategy, tilt_deg, link=True)
    straight = hardware_loop.run(strategy, tilt_deg, link=False)
    assert through.link_errors == 0
    assert abs(through.release_s - straight.release_s) < 0.02   # both after calibration
    a, b = through.criteria().as_dict(), straight.criteria().as_dict()
    for key in a:
        assert math.isfinite(a[key]) and a[key] == pytest.approx(b[key], rel=0.10), (key, a, b)
    # Balanced: settled near upright at the end of 3 s.
    assert np.degrees(np.abs(through.x[through.t_s >= 2.5, 0])).max() < 0.2
