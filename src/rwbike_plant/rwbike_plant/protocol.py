"""The serial protocol between the host and the robot's microcontroller (pure, no ROS).

``docs/protocol.md`` is the specification (byte layouts, CRC, framing, timing, versions);
this module implements it for the host driver (:mod:`rwbike_plant.driver_node`) and the
fake microcontroller (:mod:`rwbike_plant.fake_mcu`), and converts the sensor counts to SI
units. In short: each frame is ``COBS(header + payload + CRC-16/XMODEM) + 0x00``; the header
is ``version, type, payload length, sequence number (uint16)``; every field is
little-endian.

- :func:`encode_frame` builds the bytes of one message, :func:`decode_frame` checks and
  parses one frame (the bytes between two delimiters) and raises :class:`FrameError` with
  the kind of fault (``framing``, ``length``, ``crc``, ``version``, ``type``).
- :mod:`rwbike_plant.protocol_units` turns the counts and duties into SI units.
- :class:`StreamDecoder` cuts a byte stream into frames at the delimiters, whatever the
  chunks it is fed, decodes them, and drops runs too long to be a frame.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, fields

#: The protocol version this module speaks (byte 0 of every frame).
VERSION = 1
#: Frame delimiter: every encoded frame ends with it, and COBS keeps it out of the frame.
DELIMITER = 0
#: version, type, payload length, sequence number (uint16 LE).
HEADER = struct.Struct('<BBBH')
CRC_SIZE = 2
#: The largest payload a frame may carry (bytes); also bounds the decoder's buffer.
MAX_PAYLOAD = 64
#: The longest run of bytes without a delimiter that can still be one frame (COBS adds one
#: byte per 254 plus one).
MAX_ENCODED = HEADER.size + MAX_PAYLOAD + CRC_SIZE + 2

#: The MCU's command watchdog: with no MOTOR_COMMAND for this long the motor gets duty 0.
MOTOR_WATCHDOG_S = 0.1
#: The MCU's link watchdog: with no frame at all from the host for this long it disarms.
LINK_TIMEOUT_S = 0.5
#: How often the host sends a HEARTBEAT (s), and the MCU a STATUS.
HEARTBEAT_PERIOD_S = 0.1
STATUS_PERIOD_S = 0.1
#: Sample rates of the MCU's streams (Hz): the simulated plant's defaults.
IMU_RATE_HZ = 200.0
ENCODER_RATE_HZ = 100.0
#: Fault bits of STATUS.faults (docs/protocol.md, "Fault flags").
FAULT_MOTOR_WATCHDOG = 1 << 0
FAULT_LINK_TIMEOUT = 1 << 1
FAULT_UNDERVOLTAGE = 1 << 2
FAULT_IMU = 1 << 3
FAULT_ENCODER = 1 << 4
FAULT_RX_FRAME = 1 << 5
FAULT_COMMAND_WHILE_DISARMED = 1 << 6
FAULT_MOTOR_DRIVER = 1 << 7
FAULT_NAMES = {
    FAULT_MOTOR_WATCHDOG: 'motor_watchdog', FAULT_LINK_TIMEOUT: 'link_timeout',
    FAULT_UNDERVOLTAGE: 'undervoltage', FAULT_IMU: 'imu', FAULT_ENCODER: 'encoder',
    FAULT_RX_FRAME: 'rx_frame', FAULT_COMMAND_WHILE_DISARMED: 'command_while_disarmed',
    FAULT_MOTOR_DRIVER: 'motor_driver',
}


def fault_names(faults: int) -> list[str]:
    """The names of the bits set in a STATUS ``faults`` word (unknown bits as ``bitN``)."""
    names = [name for bit, name in FAULT_NAMES.items() if faults & bit]
    names += [f'bit{i}' for i in range(8, 16) if faults & (1 << i)]
    return names


# --- messages --------------------------------------------------------------------------------

@dataclass(frozen=True)
class ImuSample:
    """MCU -> host: one accelerometer + gyro reading, raw counts in the sensor's axes."""

    TYPE = 0x01
    FORMAT = '<I3h3hBB'
    t_us: int
    accel: tuple[int, int, int]
    gyro: tuple[int, int, int]
    accel_range: int = 0
    gyro_range: int = 0


@dataclass(frozen=True)
class EncoderSample:
    """MCU -> host: the wheel encoder's count (quadrature edges since start, wraps)."""

    TYPE = 0x02
    FORMAT = '<Ii'
    t_us: int
    count: int


@dataclass(frozen=True)
class Status:
    """MCU -> host: supply voltage, fault flags, armed state and the duty applied now."""

    TYPE = 0x03
    FORMAT = '<IHHBh'
    t_us: int
    supply_mv: int
    faults: int
    armed: bool
    duty: int


@dataclass(frozen=True)
class HeartbeatReply:
    """MCU -> host: answer to a HEARTBEAT (the host measures the round trip with it)."""

    TYPE = 0x04
    FORMAT = '<IIH'
    t_us: int
    echo_us: int
    echo_seq: int


@dataclass(frozen=True)
class MotorCommand:
    """Host -> MCU: the PWM duty (±10000 = ±100 %) and the supply it was computed for."""

    TYPE = 0x81
    FORMAT = '<hH'
    duty: int
    assumed_supply_mv: int


@dataclass(frozen=True)
class Arm:
    """Host -> MCU: arm (motor commands are applied) or disarm (motor off)."""

    TYPE = 0x82
    FORMAT = '<B'
    arm: bool


@dataclass(frozen=True)
class Heartbeat:
    """Host -> MCU: the host's time (µs, wraps); the MCU echoes it in a HEARTBEAT_REPLY."""

    TYPE = 0x83
    FORMAT = '<I'
    host_us: int


MCU_MESSAGES = (ImuSample, EncoderSample, Status, HeartbeatReply)
HOST_MESSAGES = (MotorCommand, Arm, Heartbeat)
MESSAGE_TYPES = {cls.TYPE: cls for cls in MCU_MESSAGES + HOST_MESSAGES}
Message = ImuSample | EncoderSample | Status | HeartbeatReply | MotorCommand | Arm | Heartbeat


def payload_size(cls) -> int:
    """Payload length of a message class (bytes)."""
    return struct.calcsize(cls.FORMAT)


@dataclass(frozen=True)
class Frame:
    """A decoded frame: the sender's sequence number and the message."""

    seq: int
    message: Message


class FrameError(ValueError):
    """A frame that is refused; ``kind`` says why.

    Kinds: ``framing`` (not valid COBS, or too long), ``length`` (too short, or the
    length field or the type's length does not match), ``crc``, ``version`` (``version``
    holds the frame's version byte), ``type`` (unknown message type).
    """

    KINDS = ('framing', 'length', 'crc', 'version', 'type')

    def __init__(self, kind: str, message: str, version: int | None = None):
        super().__init__(message)
        self.kind = kind
        self.version = version


# --- CRC and COBS -------------------------------------------------------------------------------

def crc16(data: bytes) -> int:
    """CRC-16/XMODEM of ``data``: poly 0x1021, init 0, not reflected, no final XOR.

    ``crc16(b'123456789') == 0x31C3`` (the catalogue's check value).
    """
    return binascii.crc_hqx(data, 0)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` without any zero byte (no delimiter)."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`.

    Raises
    ------
    FrameError
        ``framing``: a zero byte inside, or a code byte pointing past the end.
    """
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise FrameError('framing', f'zero byte at {i} inside a COBS block')
        end = i + code
        if end > n:
            raise FrameError('framing', f'COBS code {code} at {i} points past the end '
                             f'({n} bytes)')
        block = data[i + 1:end]
        if 0 in block:
            raise FrameError('framing', 'zero byte inside a COBS block')
        out += block
        i = end
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


# --- frames ------------------------------------------------------------------------------------

def _check_int(name: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f'{name} must be an integer in [{lo}, {hi}], got {value!r}')
    return value


def _flat_values(message) -> list[int]:
    values = []
    for f in fields(message):
        v = getattr(message, f.name)
        if isinstance(v, (tuple, list)):
            values.extend(v)
        elif isinstance(v, bool):
            values.append(int(v))
        else:
            values.append(v)
    return values


def encode_payload(message: Message) -> bytes:
    """The payload bytes of a message.

    Raises
    ------
    ValueError
        If a field is out of its type's range (the message names the field).
    """
    try:
        return struct.pack(message.FORMAT, *_flat_values(message))
    except struct.error as err:
        raise ValueError(f'{type(message).__name__}: a field is out of range ({err}): '
                         f'{message!r}') from None


def raw_frame(message: Message, seq: int, version: int = VERSION) -> bytes:
    """Header + payload + CRC of a message, before COBS (what the CRC covers, plus it)."""
    _check_int('seq', seq, 0, 0xFFFF)
    _check_int('version', version, 0, 0xFF)
    payload = encode_payload(message)
    body = HEADER.pack(version, message.TYPE, len(payload), seq) + payload
    return body + struct.pack('<H', crc16(body))


def encode_frame(message: Message, seq: int) -> bytes:
    """The bytes to send for ``message`` with sequence number ``seq``: COBS + delimiter."""
    return cobs_encode(raw_frame(message, seq)) + bytes([DELIMITER])


def check_raw(raw: bytes) -> tuple[int, int, bytes]:
    """Check a frame (after COBS): ``(type, seq, payload)``.

    The checks, in order: long enough for a version byte and the CRC; the CRC; the
    version; long enough for the header; the length field against the frame's size.

    Raises
    ------
    FrameError
    """
    if len(raw) < 1 + CRC_SIZE:
        raise FrameError('length', f'frame of {len(raw)} bytes is too short to be a frame')
    body, (crc,) = raw[:-CRC_SIZE], struct.unpack('<H', raw[-CRC_SIZE:])
    if crc16(body) != crc:
        raise FrameError('crc', f'CRC mismatch: frame says 0x{crc:04X}, computed '
                         f'0x{crc16(body):04X}')
    version = body[0]
    if version != VERSION:
        newer = 'newer than' if version > VERSION else 'not'
        raise FrameError('version', f'protocol version {version} is {newer} the version this '
                         f'host speaks ({VERSION}): frame refused', version=version)
    if len(body) < HEADER.size:
        raise FrameError('length', f'frame of {len(raw)} bytes is shorter than the header')
    _, msg_type, length, seq = HEADER.unpack_from(body)
    if length != len(body) - HEADER.size:
        raise FrameError('length', f'length field says {length} payload bytes, the frame '
                         f'has {len(body) - HEADER.size}')
    return msg_type, seq, body[HEADER.size:]


def parse_payload(msg_type: int, payload: bytes) -> Message:
    """The message of a type and its payload.

    Raises
    ------
    FrameError
        ``type`` for an unknown type, ``length`` for a payload of the wrong size.
    """
    cls = MESSAGE_TYPES.get(msg_type)
    if cls is None:
        raise FrameError('type', f'unknown message type 0x{msg_type:02X}')
    size = payload_size(cls)
    if len(payload) != size:
        raise FrameError('length', f'{cls.__name__} has {size} payload bytes, the frame '
                         f'{len(payload)}')
    values = struct.unpack(cls.FORMAT, payload)
    if cls is ImuSample:
        return ImuSample(values[0], tuple(values[1:4]), tuple(values[4:7]), values[7],
                         values[8])
    if cls is Status:
        return Status(values[0], values[1], values[2], bool(values[3]), values[4])
    if cls is Arm:
        return Arm(bool(values[0]))
    return cls(*values)


def decode_frame(chunk: bytes) -> Frame:
    """Decode one frame: the bytes between two delimiters (without them).

    Raises
    ------
    FrameError
        Naming the fault (see :class:`FrameError`).
    """
    if len(chunk) > MAX_ENCODED:
        raise FrameError('framing', f'{len(chunk)} bytes without a delimiter: longer than '
                         f'any frame ({MAX_ENCODED})')
    msg_type, seq, payload = check_raw(cobs_decode(chunk))
    return Frame(seq, parse_payload(msg_type, payload))


class StreamDecoder:
    """Cut a byte stream into frames at the delimiters and decode them.

    :meth:`feed` takes bytes in chunks of any size and returns, in order, a
    :class:`Frame` for each good frame and a :class:`FrameError` for each refused one
    (empty runs between two delimiters are skipped: a sender may send a delimiter to
    resynchronise). A run longer than :data:`MAX_ENCODED` without a delimiter cannot be a
    frame: it is dropped as it grows, so the buffer stays bounded, and reported once, as a
    ``framing`` error, when its delimiter comes.
    """

    def __init__(self):
        self._buf = bytearray()
        self._oversized = 0

    def feed(self, data: bytes) -> list[Frame | FrameError]:
        """The frames completed by ``data``, decoded or refused."""
        out: list[Frame | FrameError] = []
        start = 0
        while True:
            end = data.find(DELIMITER, start)
            if end < 0:
                self._append(data[start:])
                return out
            self._append(data[start:end])
            if self._oversized:
                out.append(FrameError('framing', f'{self._oversized} bytes without a '
                                      f'delimiter: longer than any frame ({MAX_ENCODED})'))
            elif self._buf:
                try:
                    out.append(decode_frame(bytes(self._buf)))
                except FrameError as err:
                    out.append(err)
            self._buf.clear()
            self._oversized = 0
            start = end + 1

    def _append(self, part: bytes) -> None:
        if self._oversized:
            self._oversized += len(part)
            return
        self._buf += part
        if len(self._buf) > MAX_ENCODED:
            self._oversized = len(self._buf)
            self._buf.clear()

    def reset(self) -> None:
        """Forget a partial frame (a new connection starts at a delimiter)."""
        self._buf.clear()
        self._oversized = 0
