"""The hardware driver's logic: MCU frames in, samples and motor frames out (pure, no ROS).

:class:`DriverCore` is everything :mod:`rwbike_plant.driver_node` does between the serial
port and the ROS topics, with the times handed in (integer nanoseconds of the host's ROS
clock), so it is tested without a port or a ROS graph:

- bytes from the MCU (:meth:`DriverCore.receive`) are cut into frames and checked
  (:mod:`rwbike_plant.protocol`); a refused frame is counted by kind and never turns into
  a sample; lost sequence numbers are counted; a frame of another protocol version is
  refused and its version kept for the log and ``/diagnostics``;
- IMU samples become :class:`ImuReading` (m/s², rad/s, in ``imu_link`` after the axis
  map ``imu_axes``), encoder samples :class:`WheelReading` (rad, rad/s: the count
  difference over the MCU-time difference, as the simulated encoder does); both are
  stamped by :class:`rwbike_plant.clock_map.ClockMapper` (MCU clock -> host clock);
- a voltage command becomes a MOTOR_COMMAND with ``duty = volts / measured supply``
  (:meth:`DriverCore.voltage_command`), duty 0 while the supply is below
  ``min_supply_voltage_v`` (until it is back above it by ``supply_hysteresis_v``);
- arming follows the controller: the MCU is armed once ``controller/ready`` has said true
  *during this connection* and a command has arrived after it, disarmed when ready goes
  false or the link is lost; :meth:`DriverCore.poll` sends the heartbeat and re-sends the
  arm state until the MCU's STATUS shows it. (A ready from before a reconnection is not
  enough: the controller it came from was acting on the old connection's samples; it
  goes stale and says ready again once it has the new ones.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rwbike_plant import protocol
from rwbike_plant import protocol_units as units
from rwbike_plant.clock_map import ClockMapper

_U32 = 1 << 32
_HALF_U16 = 1 << 15


@dataclass(frozen=True)
class ImuReading:
    """One IMU sample for ``imu/data_raw``: accel (m/s²), gyro (rad/s), in ``imu_link``."""

    stamp_ns: int
    accel: tuple[float, float, float]
    gyro: tuple[float, float, float]


@dataclass(frozen=True)
class WheelReading:
    """One encoder sample for ``wheel/joint_states``: angle (rad) and speed (rad/s)."""

    stamp_ns: int
    angle: float
    speed: float


def check_axes(axes) -> tuple[int, int, int]:
    """Validate an axis map: ``imu_link`` axis i is ``sign · sensor axis |axes[i]|``.

    Raises
    ------
    ValueError
        Unless it is three of ±1, ±2, ±3 naming each sensor axis once.
    """
    axes = tuple(axes)
    if len(axes) != 3 or any(isinstance(a, bool) or not isinstance(a, int) for a in axes) \
            or sorted(abs(a) for a in axes) != [1, 2, 3]:
        raise ValueError(f'imu_axes must name each sensor axis once as ±1, ±2, ±3 (x, y, z), '
                         f'e.g. [1, 2, 3] or [-2, 1, 3]; got {list(axes)}')
    return axes


def map_axes(values, axes) -> tuple[float, float, float]:
    """The vector in ``imu_link``: component i is ``sign(axes[i]) · values[|axes[i]| - 1]``."""
    return tuple(math.copysign(1.0, a) * values[abs(a) - 1] for a in axes)


@dataclass(frozen=True)
class DriverConfig:
    """Settings of the driver (the node's parameters of the same names)."""

    encoder_counts_per_rev: int = 1600
    imu_axes: tuple[int, int, int] = (1, 2, 3)
    min_supply_voltage_v: float = 10.0
    supply_hysteresis_v: float = 0.3
    link_timeout_s: float = 0.5
    heartbeat_period_s: float = protocol.HEARTBEAT_PERIOD_S

    def __post_init__(self):
        check_axes(self.imu_axes)
        if isinstance(self.encoder_counts_per_rev, bool) or not isinstance(
                self.encoder_counts_per_rev, int) or self.encoder_counts_per_rev < 1:
            raise ValueError(f'encoder_counts_per_rev must be an integer >= 1, got '
                             f'{self.encoder_counts_per_rev!r}')
        for name in ('min_supply_voltage_v', 'supply_hysteresis_v', 'link_timeout_s',
                     'heartbeat_period_s'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be a finite number >= 0, got {v!r}')


@dataclass
class LinkCounters:
    """What the driver counts about the link (since the node started)."""

    connections: int = 0
    disconnects: int = 0
    bytes_received: int = 0
    frames_ok: int = 0
    errors: dict = field(default_factory=lambda: dict.fromkeys(protocol.FrameError.KINDS, 0))
    lost_frames: int = 0
    sequence_restarts: int = 0
    imu_samples: int = 0
    encoder_samples: int = 0
    samples_refused: int = 0
    commands_received: int = 0
    commands_rejected: int = 0
    commands_sent: int = 0
    commands_held: int = 0       # arrived while the MCU was not armed: not sent
    commands_cut: int = 0        # sent as duty 0 because the supply was low
    frames_sent: int = 0
    rtt_count: int = 0
    rtt_sum_s: float = 0.0
    rtt_max_s: float = 0.0
    rtt_last_s: float = math.nan


class DriverCore:
    """The driver between frames and samples (see the module docstring).

    Parameters
    ----------
    config : DriverConfig
    clock : ClockMapper, optional
        The MCU-to-host clock mapping (a default one otherwise).
    """

    def __init__(self, config: DriverConfig, clock: ClockMapper | None = None):
        self.config = config
        self.clock = clock if clock is not None else ClockMapper()
        self.counters = LinkCounters()
        self._decoder = protocol.StreamDecoder()
        self._events: list[tuple[str, str]] = []
        self.connected = False
        self.refused_version: int | None = None
        self.last_disconnect = ''
        self._ready = False
        self._command_after_ready = False
        self._volts = 0.0
        #: The duty of the newest MOTOR_COMMAND sent.
        self.sent_duty = 0
        self._reset_connection(restart_clock=False)

    # --- connection ----------------------------------------------------------------------------

    def _reset_connection(self, restart_clock: bool = True) -> None:
        self._decoder.reset()
        self._tx_seq = 0
        self._rx_seq: int | None = None
        self._last_rx_ns: int | None = None
        self._connected_ns: int | None = None
        self._encoder_last: tuple[int, int] | None = None   # (t_us raw, unwrapped count)
        self._count_wraps = 0
        self._last_raw_count: int | None = None
        self.status: protocol.Status | None = None
        self.supply_v: float | None = None
        self._supply_low = False
        self._arm_sent: bool | None = None
        self._arm_sent_ns: int | None = None
        self._last_heartbeat_ns: int | None = None
        self._command_after_ready = False
        self._ready_this_connection = False
        if restart_clock:
            self.clock.reset()

    def connect(self, now_ns: int) -> bytes:
        """The port is open: start a connection; returns the bytes to send first.

        A delimiter (so the MCU drops whatever partial frame it holds), DISARM (whatever
        the MCU was left in) and a heartbeat.
        """
        self._reset_connection()
        self.connected = True
        self._connected_ns = int(now_ns)
        self.counters.connections += 1
        out = bytes([protocol.DELIMITER]) + self._send(protocol.Arm(False))
        self._arm_sent, self._arm_sent_ns = False, int(now_ns)
        return out + self._heartbeat(now_ns)

    def disconnect(self, reason: str) -> None:
        """The port was lost or closed (``reason`` for the diagnostics)."""
        if self.connected:
            self.counters.disconnects += 1
        self.connected = False
        self.last_disconnect = reason
        self._reset_connection()

    def silent(self, now_ns: int) -> bool:
        """True when a connected MCU has sent nothing for ``link_timeout_s``."""
        if not self.connected or self.config.link_timeout_s == 0:
            return False
        last = self._last_rx_ns if self._last_rx_ns is not None else self._connected_ns
        return int(now_ns) - last > self.config.link_timeout_s * 1e9

    # --- what comes from the MCU -----------------------------------------------------------------

    def receive(self, data: bytes, arrival_ns: int) -> list[ImuReading | WheelReading]:
        """Bytes read from the port at ``arrival_ns``: the samples they complete."""
        out = []
        self.counters.bytes_received += len(data)
        for item in self._decoder.feed(data):
            if isinstance(item, protocol.FrameError):
                self._refused(item)
                if item.kind == 'version':   # a sound frame: the MCU is there, not silent
                    self._last_rx_ns = int(arrival_ns)
                continue
            self._last_rx_ns = int(arrival_ns)
            self.counters.frames_ok += 1
            self._sequence(item.seq)
            reading = self._message(item.message, int(arrival_ns))
            if reading is not None:
                out.append(reading)
        return out

    def _refused(self, err: protocol.FrameError) -> None:
        self.counters.errors[err.kind] += 1
        if err.kind == 'version':
            if self.refused_version != err.version:
                self._event('error', f'refused a frame of protocol version {err.version}: this '
                            f'driver speaks version {protocol.VERSION} (update the driver or '
                            'the firmware; docs/protocol.md, "Versions")')
            self.refused_version = err.version

    def _sequence(self, seq: int) -> None:
        if self._rx_seq is not None:
            gap = (seq - self._rx_seq - 1) % 0x10000
            if gap < _HALF_U16:
                self.counters.lost_frames += gap
            else:   # a sequence number from the past: the MCU restarted its count
                self.counters.sequence_restarts += 1
        self._rx_seq = seq

    def _message(self, msg, arrival_ns: int):
        if isinstance(msg, protocol.ImuSample):
            return self._imu(msg, arrival_ns)
        if isinstance(msg, protocol.EncoderSample):
            return self._encoder(msg, arrival_ns)
        if isinstance(msg, protocol.Status):
            self._status(msg)
        elif isinstance(msg, protocol.HeartbeatReply):
            rtt = ((arrival_ns // 1000 - msg.echo_us) % _U32) * 1e-6
            c = self.counters
            c.rtt_last_s, c.rtt_count = rtt, c.rtt_count + 1
            c.rtt_sum_s += rtt
            c.rtt_max_s = max(c.rtt_max_s, rtt)
        return None   # host -> MCU types from the MCU are ignored (counted as frames)

    def _imu(self, msg: protocol.ImuSample, arrival_ns: int) -> ImuReading | None:
        try:
            accel = units.accel_m_s2(msg.accel, msg.accel_range)
            gyro = units.gyro_rad_s(msg.gyro, msg.gyro_range)
        except ValueError as err:
            self.counters.samples_refused += 1
            self._event('warning', f'IMU sample refused: {err}')
            return None
        self.counters.imu_samples += 1
        stamp = self.clock.stamp(msg.t_us, arrival_ns)
        axes = self.config.imu_axes
        return ImuReading(stamp, map_axes(accel, axes), map_axes(gyro, axes))

    def _encoder(self, msg: protocol.EncoderSample, arrival_ns: int) -> WheelReading | None:
        # The MCU's int32 count wraps; track the wraps so that the angle goes on.
        if self._last_raw_count is not None:
            step = msg.count - self._last_raw_count
            if step > 2 ** 31:
                self._count_wraps -= 1
            elif step < -2 ** 31:
                self._count_wraps += 1
        self._last_raw_count = msg.count
        count = msg.count + self._count_wraps * _U32
        stamp = self.clock.stamp(msg.t_us, arrival_ns)
        resolution = 2.0 * math.pi / self.config.encoder_counts_per_rev
        previous, self._encoder_last = self._encoder_last, (msg.t_us, count)
        if previous is None:
            return None   # no speed without a previous count: the next sample has one
        dt_us = (msg.t_us - previous[0]) % _U32
        if dt_us == 0 or dt_us >= _U32 // 2:
            self.counters.samples_refused += 1
            return None
        self.counters.encoder_samples += 1
        speed = (count - previous[1]) * resolution / (dt_us * 1e-6)
        return WheelReading(stamp, count * resolution, speed)

    def _status(self, msg: protocol.Status) -> None:
        before = self.status
        self.status = msg
        self.supply_v = msg.supply_mv * 1e-3
        low = self._supply_low
        limit = self.config.min_supply_voltage_v
        if not low and self.supply_v < limit:
            self._supply_low = True
            self._event('error', f'supply {self.supply_v:.2f} V is below min_supply_voltage_v '
                        f'= {limit:g} V: motor cut (duty 0) until it is back above '
                        f'{limit + self.config.supply_hysteresis_v:g} V')
        elif low and self.supply_v >= limit + self.config.supply_hysteresis_v:
            self._supply_low = False
            self._event('info', f'supply {self.supply_v:.2f} V: motor commands applied again')
        if before is None or before.faults != msg.faults:
            new = msg.faults & ~(before.faults if before is not None else 0)
            if new:
                self._event('warning', f'MCU reports {", ".join(protocol.fault_names(new))}')
        if before is None or before.armed != msg.armed:
            self._event('info', f'MCU {"armed" if msg.armed else "disarmed"}')

    # --- what goes to the MCU ------------------------------------------------------------------

    def _send(self, message) -> bytes:
        frame = protocol.encode_frame(message, self._tx_seq)
        self._tx_seq = (self._tx_seq + 1) % 0x10000
        self.counters.frames_sent += 1
        return frame

    def _heartbeat(self, now_ns: int) -> bytes:
        self._last_heartbeat_ns = int(now_ns)
        return self._send(protocol.Heartbeat((int(now_ns) // 1000) % _U32))

    @property
    def supply_low(self) -> bool:
        """True while the motor is cut for a low supply (or no usable supply reading yet)."""
        return self._supply_low or self.supply_v is None or self.supply_v <= 0

    @property
    def want_armed(self) -> bool:
        """Whether the MCU should be armed: connected, controller ready, commanding."""
        return (self.connected and self._ready and self._ready_this_connection
                and self._command_after_ready)

    def set_ready(self, ready: bool, now_ns: int) -> bytes:
        """``controller/ready`` changed (or was received again); returns bytes to send."""
        ready = bool(ready)
        if ready and not (self._ready and self._ready_this_connection):
            self._command_after_ready = False   # wait for a command after it
        self._ready = ready
        if ready and self.connected:
            self._ready_this_connection = True
        return self._sync_arm(now_ns, force=False)

    def voltage_command(self, volts: float, now_ns: int) -> bytes:
        """A ``motor/voltage_cmd``: the bytes to send (none while not armed).

        A voltage that is not finite is counted and dropped.
        """
        self.counters.commands_received += 1
        try:
            v = float(volts)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v):
            self.counters.commands_rejected += 1
            self._event('warning', f'voltage command {volts!r} is not finite: dropped')
            return b''
        self._volts = v
        if self._ready and self._ready_this_connection:
            self._command_after_ready = True
        out = self._sync_arm(now_ns, force=False)
        if not self.want_armed:
            self.counters.commands_held += 1
            return out
        if self.supply_low:
            self.counters.commands_cut += 1
            duty = 0
        else:
            duty = units.duty_from_voltage(v, self.supply_v)
        supply_mv = 0 if self.supply_v is None else min(0xFFFF, round(self.supply_v * 1000))
        self.counters.commands_sent += 1
        self.sent_duty = duty
        return out + self._send(protocol.MotorCommand(duty, supply_mv))

    def _sync_arm(self, now_ns: int, force: bool) -> bytes:
        """ARM/DISARM when the wanted state changed, or (``force``) the MCU does not show it."""
        if not self.connected:
            return b''
        want = self.want_armed
        shown = self.status is not None and self.status.armed == want
        if want != self._arm_sent or (force and not shown):
            self._arm_sent, self._arm_sent_ns = want, int(now_ns)
            return self._send(protocol.Arm(want))
        return b''

    def shutdown(self) -> bytes:
        """The bytes to send before the port is closed: DISARM."""
        if not self.connected:
            return b''
        self._ready = False
        self._arm_sent = False
        return self._send(protocol.Arm(False))

    def poll(self, now_ns: int) -> bytes:
        """Periodic work (every heartbeat period): the heartbeat and the arm state."""
        if not self.connected:
            return b''
        out = b''
        last = self._last_heartbeat_ns
        if last is None or now_ns - last >= self.config.heartbeat_period_s * 1e9 * 0.9:
            out += self._heartbeat(now_ns)
        return out + self._sync_arm(now_ns, force=True)

    # --- events and diagnostics ------------------------------------------------------------------

    def _event(self, severity: str, text: str) -> None:
        self._events.append((severity, text))

    def take_events(self) -> list[tuple[str, str]]:
        """The ``(severity, text)`` log events since the last call (info/warning/error)."""
        events, self._events = self._events, []
        return events

    def values(self) -> dict[str, object]:
        """Key/value pairs for ``/diagnostics`` (counters since start, the state now)."""
        c = self.counters
        est = self.clock.estimate()
        status = self.status
        values = {
            'connected': self.connected, 'connections': c.connections,
            'disconnects': c.disconnects, 'last_disconnect': self.last_disconnect,
            'bytes_received': c.bytes_received, 'frames_ok': c.frames_ok,
            **{f'{kind}_errors': n for kind, n in c.errors.items()},
            'refused_version': '' if self.refused_version is None else self.refused_version,
            'protocol_version': protocol.VERSION,
            'lost_frames': c.lost_frames, 'sequence_restarts': c.sequence_restarts,
            'imu_samples': c.imu_samples, 'encoder_samples': c.encoder_samples,
            'samples_refused': c.samples_refused,
            'rtt_last_s': c.rtt_last_s,
            'rtt_mean_s': c.rtt_sum_s / c.rtt_count if c.rtt_count else math.nan,
            'rtt_max_s': c.rtt_max_s if c.rtt_count else math.nan,
            'clock_drift_ppm': est.drift_ppm, 'clock_resets': est.resets,
            'stamp_delay_mean_s': est.delay_mean_s, 'stamp_delay_max_s': est.delay_max_s,
            'supply_v': '' if self.supply_v is None else self.supply_v,
            'min_supply_voltage_v': self.config.min_supply_voltage_v,
            'motor_cut': self.supply_low,
            'controller_ready': self._ready, 'armed_wanted': self.want_armed,
            'mcu_armed': '' if status is None else status.armed,
            'mcu_faults': '' if status is None else ','.join(protocol.fault_names(status.faults)),
            'mcu_duty': '' if status is None else status.duty,
            'commands_received': c.commands_received, 'commands_rejected': c.commands_rejected,
            'commands_sent': c.commands_sent, 'commands_held': c.commands_held,
            'commands_cut': c.commands_cut, 'commanded_voltage_v': self._volts,
            'sent_duty': self.sent_duty,
        }
        return values

    def level(self) -> tuple[str, str]:
        """Diagnostic level and one-line message for the state now."""
        if self.refused_version is not None:
            return 'ERROR', (f'MCU speaks protocol version {self.refused_version}, this driver '
                             f'{protocol.VERSION}: its frames are refused')
        if not self.connected:
            return 'ERROR', f'not connected ({self.last_disconnect or "opening the port"})'
        if self.supply_v is None:
            return 'WARN', 'connected, no STATUS from the MCU yet: motor off'
        if self._supply_low:
            return 'ERROR', (f'supply {self.supply_v:.2f} V below min_supply_voltage_v '
                             f'{self.config.min_supply_voltage_v:g} V: motor cut')
        if self.status is not None and self.status.faults:
            return 'WARN', 'MCU faults: ' + ', '.join(protocol.fault_names(self.status.faults))
        if not self.want_armed:
            return 'OK', 'connected, waiting for the controller to be ready (MCU disarmed)'
        return 'OK', 'connected, armed' if self.status and self.status.armed else 'arming'
