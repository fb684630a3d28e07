"""The serial protocol (rwbike_plant.protocol, docs/protocol.md): framing, CRC, messages."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_plant import protocol
from rwbike_plant import protocol_units as units
from rwbike_plant.fake_mcu_core import corrupt, garbage_bursts

U32 = st.integers(0, 2 ** 32 - 1)
I16 = st.integers(-2 ** 15, 2 ** 15 - 1)
U16 = st.integers(0, 2 ** 16 - 1)

MESSAGES = st.one_of(
    st.builds(protocol.ImuSample, U32, st.tuples(I16, I16, I16), st.tuples(I16, I16, I16),
              st.sampled_from(sorted(units.ACCEL_RANGES)),
              st.sampled_from(sorted(units.GYRO_RANGES))),
    st.builds(protocol.EncoderSample, U32, st.integers(-2 ** 31, 2 ** 31 - 1)),
    st.builds(protocol.Status, U32, U16, U16, st.booleans(), I16),
    st.builds(protocol.HeartbeatReply, U32, U32, U16),
    st.builds(protocol.MotorCommand, st.integers(-units.DUTY_FULL_SCALE,
                                                 units.DUTY_FULL_SCALE), U16),
    st.builds(protocol.Arm, st.booleans()),
    st.builds(protocol.Heartbeat, U32),
)


def test_crc_is_crc16_xmodem_and_the_layout_is_the_documented_one():
    # The catalogue's check value of CRC-16/XMODEM.
    assert protocol.crc16(b'123456789') == 0x31C3
    # docs/protocol.md's example: HEARTBEAT host_us = 0x01020304, seq 7.
    raw = protocol.raw_frame(protocol.Heartbeat(0x01020304), 7)
    body = bytes.fromhex('01 83 04 0700 04030201')
    assert raw == body + struct.pack('<H', protocol.crc16(body))
    assert protocol.encode_frame(protocol.Heartbeat(0x01020304), 7) == \
        protocol.cobs_encode(raw) + b'\x00'


@given(st.binary(max_size=600))
def test_cobs_round_trips_and_leaves_no_zero(data):
    encoded = protocol.cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + len(data) // 254 + 1
    assert protocol.cobs_decode(encoded) == data


@given(MESSAGES, U16, st.lists(st.integers(1, 40), max_size=8))
def test_any_valid_message_round_trips_through_the_stream(message, seq, cuts):
    data = protocol.encode_frame(message, seq) * 2
    decoder = protocol.StreamDecoder()
    out, start = [], 0
    for n in cuts:   # fed in chunks of any size
        out += decoder.feed(data[start:start + n])
        start += n
    out += decoder.feed(data[start:])
    assert out == [protocol.Frame(seq, message)] * 2


@given(MESSAGES, U16, st.data())
def test_a_burst_error_of_up_to_16_bits_is_always_a_crc_error(message, seq, data):
    raw = protocol.raw_frame(message, seq)
    start = data.draw(st.integers(0, 8 * len(raw) - 16))
    pattern = data.draw(st.integers(1, 2 ** 16 - 1))
    bad = (int.from_bytes(raw, 'big') ^ (pattern << (8 * len(raw) - 16 - start))).to_bytes(
        len(raw), 'big')
    with pytest.raises(protocol.FrameError, match='CRC mismatch') as err:
        protocol.decode_frame(protocol.cobs_encode(bad))
    assert err.value.kind == 'crc'


def _with_crc(body: bytes) -> bytes:
    return protocol.cobs_encode(body + struct.pack('<H', protocol.crc16(body)))


@given(MESSAGES, U16, st.integers(1, 8))
def test_a_payload_shorter_than_its_type_is_a_length_error(message, seq, cut):
    raw = protocol.raw_frame(message, seq)
    payload = raw[protocol.HEADER.size:-2]
    short = payload[:max(0, len(payload) - cut)]
    if len(short) == len(payload):
        return
    body = protocol.HEADER.pack(protocol.VERSION, message.TYPE, len(short), seq) + short
    with pytest.raises(protocol.FrameError, match='payload bytes, the frame') as err:
        protocol.decode_frame(_with_crc(body))
    assert err.value.kind == 'length'


@given(MESSAGES, U16, st.integers(1, 255))
def test_a_length_field_that_disagrees_with_the_frame_is_a_length_error(message, seq, delta):
    raw = protocol.raw_frame(message, seq)
    body = bytearray(raw[:-2])
    body[2] = (body[2] + delta) % 256
    with pytest.raises(protocol.FrameError, match='length field says') as err:
        protocol.decode_frame(_with_crc(bytes(body)))
    assert err.value.kind == 'length'


@pytest.mark.parametrize('raw, match', [(b'', 'too short'), (b'\x01\x02', 'too short')])
def test_too_short_frames_are_length_errors(raw, match):
    with pytest.raises(protocol.FrameError, match=match):
        protocol.check_raw(raw)


@given(MESSAGES, U16, st.integers(0, 255).filter(lambda v: v != protocol.VERSION))
def test_another_protocol_version_is_refused_naming_it(message, seq, version):
    frame = protocol.cobs_encode(protocol.raw_frame(message, seq, version))
    with pytest.raises(protocol.FrameError, match=f'protocol version {version} is') as err:
        protocol.decode_frame(frame)
    assert err.value.kind == 'version' and err.value.version == version
    if version > protocol.VERSION:
        assert 'newer than the version this host speaks (1)' in str(err.value)


def test_unknown_type_and_oversized_runs_are_refused():
    body = protocol.HEADER.pack(protocol.VERSION, 0x7E, 0, 0)
    with pytest.raises(protocol.FrameError, match='unknown message type 0x7E'):
        protocol.decode_frame(_with_crc(body))
    decoder = protocol.StreamDecoder()
    out = decoder.feed(b'\x01' * 500) + decoder.feed(b'\x01' * 500 + b'\x00')
    assert len(out) == 1 and out[0].kind == 'framing' and '1000 bytes' in str(out[0])
    good = protocol.encode_frame(protocol.Arm(True), 3)
    assert decoder.feed(good) == [protocol.Frame(3, protocol.Arm(True))]


@pytest.mark.parametrize('chunk, match', [
    (b'\x05\x01\x02', 'points past the end'),
    (b'\x03\x01\x00\x01', 'zero byte'),
])
def test_invalid_cobs_is_a_framing_error(chunk, match):
    with pytest.raises(protocol.FrameError, match=match) as err:
        protocol.cobs_decode(chunk)
    assert err.value.kind == 'framing'


@pytest.mark.parametrize('message, match', [
    (protocol.ImuSample(0, (40000, 0, 0), (0, 0, 0)), 'ImuSample: a field is out of range'),
    (protocol.MotorCommand(0, -1), 'MotorCommand: a field is out of range'),
    (protocol.Heartbeat(2 ** 32), 'Heartbeat: a field is out of range'),
])
def test_encoding_refuses_fields_out_of_range(message, match):
    with pytest.raises(ValueError, match=match):
        protocol.encode_frame(message, 0)


def test_seq_must_be_uint16():
    with pytest.raises(ValueError, match=r'seq must be an integer in \[0, 65535\], got 65536'):
        protocol.encode_frame(protocol.Arm(True), 65536)


def test_garbage_of_the_test_seeds_never_decodes_to_a_frame():
    # The fault-injection tests use these seeds: none of their garbage (far more bursts than
    # any test sends) passes as a frame, so a value published there came from a real frame.
    for seed in (0, 1, 7):
        decoder = protocol.StreamDecoder()
        bursts = garbage_bursts(seed)
        out = decoder.feed(b''.join(next(bursts) for _ in range(20000)))
        assert out and all(isinstance(item, protocol.FrameError) for item in out)


@given(MESSAGES, U16, st.integers(0, 2 ** 32 - 1))
def test_the_fakes_corruption_is_always_caught(message, seq, seed):
    raw = protocol.raw_frame(message, seq)
    bad = corrupt(raw, np.random.default_rng(seed))
    assert bad != raw
    with pytest.raises(protocol.FrameError, match='CRC mismatch'):
        protocol.check_raw(bad)


# --- units -------------------------------------------------------------------------------------

@settings(max_examples=200)
@given(st.tuples(*[st.floats(-19.0, 19.0)] * 3), st.sampled_from(sorted(units.ACCEL_RANGES)))
def test_accel_counts_round_trip_within_the_12_bit_resolution(accel, code):
    counts = units.accel_counts(accel, code)
    assert all(c % 16 == 0 for c in counts)
    back = units.accel_m_s2(counts, code)
    step = 16 * units.ACCEL_RANGES[code][1] * 1e-3 * units.STANDARD_GRAVITY_M_S2
    for a, b in zip(accel, back):
        assert abs(a - b) <= step / 2 + 1e-12


@given(st.tuples(*[st.floats(-4.0, 4.0)] * 3), st.sampled_from(sorted(units.GYRO_RANGES)))
def test_gyro_counts_round_trip_within_one_count(gyro, code):
    back = units.gyro_rad_s(units.gyro_counts(gyro, code), code)
    step = math.radians(units.GYRO_RANGES[code][1] * 1e-3)
    for w, b in zip(gyro, back):
        assert abs(w - b) <= step / 2 + 1e-12


def test_sensor_readings_saturate_at_full_scale():
    assert units.accel_counts((100.0, -100.0, 0.0), 0) == (32752, -32768, 0)
    assert units.gyro_counts((100.0, -100.0, 0.0), 0) == (32767, -32768, 0)


@pytest.mark.parametrize('convert, code, match', [
    (units.accel_m_s2, 9, 'accelerometer range code 9 is unknown'),
    (units.gyro_rad_s, 3, 'gyro range code 3 is unknown'),
])
def test_unknown_range_codes_are_refused(convert, code, match):
    with pytest.raises(ValueError, match=match):
        convert((0, 0, 0), code)


@pytest.mark.parametrize('volts, supply, duty', [(6.0, 12.0, 5000), (-12.0, 12.0, -10000),
                                                 (30.0, 12.0, 10000), (1.0, 11.1, 901)])
def test_duty_is_voltage_over_supply_saturated(volts, supply, duty):
    assert units.duty_from_voltage(volts, supply) == duty


@pytest.mark.parametrize('volts, supply, match', [
    (math.nan, 12.0, 'voltage must be finite'),
    (1.0, 0.0, 'supply voltage must be a finite number > 0'),
])
def test_duty_refuses_bad_numbers(volts, supply, match):
    with pytest.raises(ValueError, match=match):
        units.duty_from_voltage(volts, supply)


def test_fault_names():
    assert protocol.fault_names(protocol.FAULT_MOTOR_WATCHDOG | protocol.FAULT_IMU | 1 << 9) \
        == ['motor_watchdog', 'imu', 'bit9']


@pytest.mark.parametrize('message, seq, wire', [
    (protocol.Heartbeat(0x01020304), 7, '05 01 83 04 07 07 04 03 02 01 b2 32 00'),
    (protocol.MotorCommand(-2500, 12000), 0, '04 01 81 04 01 07 3c f6 e0 2e 80 77 00'),
    (protocol.ImuSample(1000, (0, 560, 16032), (66, 0, -3), 0, 0), 258,
     '08 01 01 12 02 01 e8 03 01 01 01 06 30 02 a0 3e 42 01 01 03 fd ff 01 03 6d 12 00'),
])
def test_the_examples_of_the_specification(message, seq, wire):
    # docs/protocol.md, "Examples": the bytes a firmware author compares with.
    assert protocol.encode_frame(message, seq) == bytes.fromhex(wire)
    assert protocol.StreamDecoder().feed(bytes.fromhex(wire)) == [protocol.Frame(seq, message)]


def test_the_documented_sizes_and_limits():
    sizes = {cls.__name__: protocol.payload_size(cls) for cls in protocol.MESSAGE_TYPES.values()}
    assert sizes == {'ImuSample': 18, 'EncoderSample': 8, 'Status': 11, 'HeartbeatReply': 10,
                     'MotorCommand': 4, 'Arm': 1, 'Heartbeat': 4}
    assert protocol.MAX_ENCODED == 73
    assert (protocol.MOTOR_WATCHDOG_S, protocol.LINK_TIMEOUT_S) == (0.1, 0.5)
