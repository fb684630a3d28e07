"""The driver's logic without a port (rwbike_plant.driver_core): frames -> samples, arming,
supply cut, link statistics."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_protocol import MESSAGES

from rwbike_plant import protocol
from rwbike_plant import protocol_units as units
from rwbike_plant.driver_core import DriverConfig, DriverCore, ImuReading, WheelReading, map_axes

T0 = 1_797_000_000_000_000_000   # host ROS time of the connection (ns)


def frames(*messages, seq0: int = 0) -> bytes:
    return b''.join(protocol.encode_frame(m, seq0 + i) for i, m in enumerate(messages))


def sent(data: bytes) -> list:
    """The messages in bytes the driver sent."""
    return [f.message for f in protocol.StreamDecoder().feed(data)]


def status(armed=False, supply_mv=12000, faults=0, t_us=0):
    return protocol.Status(t_us, supply_mv, faults, armed, 0)


@pytest.fixture
def core():
    c = DriverCore(DriverConfig())
    out = c.connect(T0)
    assert sent(out) == [protocol.Arm(False), protocol.Heartbeat((T0 // 1000) % 2 ** 32)]
    return c


def test_imu_counts_become_si_units_in_imu_link(core):
    msg = protocol.ImuSample(1000, (0, 16 * 100, 16 * 1000), (100, -200, 0))
    readings = core.receive(frames(msg), T0 + 1_000_000)
    assert len(readings) == 1 and isinstance(readings[0], ImuReading)
    r = readings[0]
    g = units.STANDARD_GRAVITY_M_S2
    assert r.accel == pytest.approx((0.0, 0.1 * g, 1.0 * g))
    assert r.gyro == pytest.approx(tuple(math.radians(c * 8.75e-3) for c in (100, -200, 0)))
    assert r.stamp_ns == T0 + 1_000_000   # the first sample: its arrival


@pytest.mark.parametrize('axes, expected', [((1, 2, 3), (1.0, 2.0, 3.0)),
                                            ((-2, 1, 3), (-2.0, 1.0, 3.0)),
                                            ((3, -1, -2), (3.0, -1.0, -2.0))])
def test_axis_map(axes, expected):
    assert map_axes((1.0, 2.0, 3.0), axes) == expected
    DriverConfig(imu_axes=axes)


@pytest.mark.parametrize('axes', [(1, 1, 3), (1, 2), (0, 2, 3), (1, 2, 4)])
def test_axis_maps_that_do_not_name_each_axis_once_are_refused(axes):
    with pytest.raises(ValueError, match='imu_axes must name each sensor axis once'):
        DriverConfig(imu_axes=axes)


def test_an_unknown_range_code_is_refused_not_published(core):
    readings = core.receive(frames(protocol.ImuSample(0, (0, 0, 0), (0, 0, 0), 7, 0)), T0)
    assert readings == [] and core.counters.samples_refused == 1
    assert any('accelerometer range code 7 is unknown' in t for _, t in core.take_events())


def test_encoder_speed_is_the_count_difference_over_the_mcu_time(core):
    res = 2 * math.pi / 1600
    data = frames(protocol.EncoderSample(2 ** 32 - 5000, 2 ** 31 - 10),
                  protocol.EncoderSample(5000, -2 ** 31 + 10))   # both counters wrap
    readings = core.receive(data, T0)
    # The first count has no speed: it is not published.
    assert len(readings) == 1 and isinstance(readings[0], WheelReading)
    assert readings[0].angle == pytest.approx((2 ** 31 + 10) * res)
    assert readings[0].speed == pytest.approx(20 * res / 0.01)


def test_lost_sequence_numbers_are_counted(core):
    data = frames(status(), seq0=65535) + frames(status(), seq0=1)  # 65535, then 1: 0 lost
    core.receive(data[:len(data) // 2], T0)
    core.receive(data[len(data) // 2:], T0)
    assert core.counters.lost_frames == 1 and core.counters.frames_ok == 2


def test_refused_frames_are_counted_by_kind_and_give_no_sample(core):
    good = protocol.raw_frame(protocol.ImuSample(0, (0, 0, 16000), (0, 0, 0)), 0)
    bad_crc = protocol.cobs_encode(good[:-1] + bytes([good[-1] ^ 1])) + b'\0'
    v2 = protocol.cobs_encode(protocol.raw_frame(protocol.EncoderSample(0, 5), 1, 2)) + b'\0'
    out = core.receive(bad_crc + b'\x07\x07\x00' + v2 + b'\xff' * 200 + b'\0', T0)
    assert out == []
    e = core.counters.errors
    assert (e['crc'], e['framing'], e['version']) == (1, 2, 1)
    assert core.refused_version == 2
    level, message = core.level()
    assert level == 'ERROR' and 'protocol version 2' in message
    assert ('error', 'refused a frame of protocol version 2: this driver speaks version 1 '
            '(update the driver or the firmware; docs/protocol.md, "Versions")') \
        in core.take_events()


def test_the_mcu_is_armed_only_once_ready_and_a_command_came_after_it(core):
    core.receive(frames(status()), T0)
    # Commands before ready are held, not sent.
    assert core.voltage_command(3.0, T0) == b'' and core.counters.commands_held == 1
    assert core.set_ready(True, T0) == b''
    out = sent(core.voltage_command(6.0, T0))
    assert out == [protocol.Arm(True), protocol.MotorCommand(5000, 12000)]
    # While the MCU's STATUS does not show it armed, each poll sends ARM again.
    assert protocol.Arm(True) in sent(core.poll(T0 + 200_000_000))
    core.receive(frames(status(armed=True), seq0=1), T0)
    assert protocol.Arm(True) not in sent(core.poll(T0 + 400_000_000))
    # Ready false: disarm at once; true again: only after the next command.
    assert sent(core.set_ready(False, T0)) == [protocol.Arm(False)]
    assert sent(core.set_ready(True, T0)) == []
    assert sent(core.voltage_command(-1.2, T0)) == [protocol.Arm(True),
                                                    protocol.MotorCommand(-1000, 12000)]


def test_a_new_connection_needs_ready_again_and_a_command_after_it(core):
    core.receive(frames(status()), T0)
    core.set_ready(True, T0)
    core.voltage_command(1.0, T0)
    assert core.want_armed
    core.disconnect('the device disappeared')
    assert not core.want_armed and core.level() == ('ERROR', 'not connected (the device '
                                                             'disappeared)')
    assert sent(core.connect(T0))[0] == protocol.Arm(False)
    core.receive(frames(status()), T0)
    # The ready of the old connection does not arm the new one, whatever is commanded.
    assert sent(core.voltage_command(1.0, T0)) == [] and not core.want_armed
    core.set_ready(True, T0)
    assert not core.want_armed
    assert protocol.Arm(True) in sent(core.voltage_command(1.0, T0))


def test_a_ready_received_before_the_connection_does_not_arm():
    core = DriverCore(DriverConfig())
    core.set_ready(True, T0)
    core.connect(T0)
    core.receive(frames(status()), T0)
    assert sent(core.voltage_command(1.0, T0)) == [] and not core.want_armed


def test_no_supply_reading_or_a_low_supply_cuts_the_motor(core):
    core.set_ready(True, T0)
    # Armed before any STATUS: the duty is 0 (the supply is not known yet).
    assert sent(core.voltage_command(6.0, T0))[-1] == protocol.MotorCommand(0, 0)
    core.receive(frames(status(supply_mv=9500)), T0)
    assert sent(core.voltage_command(6.0, T0))[-1] == protocol.MotorCommand(0, 9500)
    assert core.counters.commands_cut == 2 and core.level()[0] == 'ERROR'
    assert any('supply 9.50 V is below min_supply_voltage_v = 10 V: motor cut' in t
               for _, t in core.take_events())
    # Back above the limit but within the hysteresis: still cut; above it: applied.
    core.receive(frames(status(supply_mv=10200), seq0=1), T0)
    assert sent(core.voltage_command(6.0, T0))[-1].duty == 0
    core.receive(frames(status(supply_mv=11000), seq0=2), T0)
    assert sent(core.voltage_command(5.5, T0))[-1] == protocol.MotorCommand(5000, 11000)
    assert core.values()['motor_cut'] is False


def test_non_finite_commands_are_dropped(core):
    assert core.voltage_command(math.nan, T0) == b''
    assert core.counters.commands_rejected == 1


def test_heartbeats_measure_the_round_trip(core):
    hb = sent(core.poll(T0 + 100_000_000))[0]
    assert isinstance(hb, protocol.Heartbeat)
    core.receive(frames(protocol.HeartbeatReply(5, hb.host_us, 1)), T0 + 102_500_000)
    assert core.counters.rtt_last_s == pytest.approx(0.0025)
    assert core.values()['rtt_max_s'] == pytest.approx(0.0025)


def test_a_silent_mcu_is_noticed(core):
    assert not core.silent(T0 + 400_000_000)
    core.receive(frames(status()), T0 + 400_000_000)
    assert not core.silent(T0 + 800_000_000)
    assert core.silent(T0 + 901_000_000)


def test_mcu_faults_are_reported(core):
    core.receive(frames(status(faults=protocol.FAULT_MOTOR_WATCHDOG)), T0)
    assert core.level() == ('WARN', 'MCU faults: motor_watchdog')
    assert ('warning', 'MCU reports motor_watchdog') in core.take_events()


@settings(max_examples=150, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=80), MESSAGES.map(lambda m: protocol.encode_frame(
    m, 0))), max_size=30), st.floats(allow_nan=True, allow_infinity=True),
    st.floats(0.0, 100.0))
def test_nothing_the_mcu_sends_makes_the_driver_raise_or_publish_a_non_finite_value(
        chunks, volts, min_supply):
    core = DriverCore(DriverConfig(min_supply_voltage_v=min_supply))
    core.connect(T0)
    core.set_ready(True, T0)
    for i, chunk in enumerate(chunks):
        for r in core.receive(chunk, T0 + i * 1_000_000):
            values = r.accel + r.gyro if isinstance(r, ImuReading) else (r.angle, r.speed)
            assert all(math.isfinite(v) for v in values)
        core.voltage_command(volts, T0 + i * 1_000_000)
        core.poll(T0 + i * 100_000_000)
    core.values()
    core.level()
