"""The fake microcontroller's firmware: protocol, watchdogs, hold and physics (pure, no ROS).

:class:`FakeMcu` is what ``fake_mcu`` runs behind its pseudo-terminal, with the time
handed in (integer nanoseconds of the host's monotonic clock: the physical world's time):

- the bike is the simulated plant's physics (:class:`rwbike_plant.plant_core.PlantCore`
  and :class:`~rwbike_plant.plant_drivers.RealtimePlant`, the sensor models of
  :mod:`rwbike_plant.sensors`); until the host first arms the MCU it is held still at
  its initial state, as a hand would hold it: the samples are those of a bike at rest
  there (tilt acceleration 0), so a filter can calibrate on them;
- samples go out as the MinIMU-9 and the encoder give them (the counts of
  :mod:`rwbike_plant.protocol_units`, the encoder count), stamped with the MCU's own clock
  (``clock_drift_ppm`` fast, starting at ``clock_start_us``, wrapping at 2^32 µs);
- MOTOR_COMMAND duties are applied as ``duty · supply`` while armed; the motor watchdog
  (:data:`protocol.MOTOR_WATCHDOG_S`, the plant's command watchdog) gives 0 V when they
  stop; the link watchdog (:data:`protocol.LINK_TIMEOUT_S`) disarms when the host goes
  quiet; STATUS every :data:`protocol.STATUS_PERIOD_S` and on every change;
- :class:`FaultPlan` injects link faults into what it sends: frames dropped, frames with
  a burst error of at most 16 bits (always caught by the CRC), bursts of random bytes
  between delimiters, or frames of another protocol version.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rwbike_plant import protocol
from rwbike_plant import protocol_units as units
from rwbike_plant.model import BikeParameters
from rwbike_plant.plant_core import PlantCore, Samples, period_ns
from rwbike_plant.plant_drivers import RealtimePlant
from rwbike_plant.sensors import EncoderModel, ImuModel

_U32 = 1 << 32
#: The MCU's own absolute supply limit: below it the motor is off whatever the host says.
MCU_MIN_SUPPLY_V = 6.0
#: Longest stretch the physics integrates at once (a stalled process skips the rest).
MAX_CATCH_UP_S = 0.5


@dataclass(frozen=True)
class FaultPlan:
    """Link faults the fake MCU injects into the frames it sends.

    Attributes
    ----------
    drop_fraction : float
        Share of frames not sent at all (their sequence numbers are lost).
    corrupt_fraction : float
        Share of frames sent with a burst error of at most 16 bits in the frame (before
        COBS): a CRC-16 detects every such burst, so each is refused as ``crc``.
    garbage_hz : float
        Mean rate of bursts of 1-40 random bytes, each between two delimiters.
    seed : int
        Seed of the three random streams (one per kind of fault, so that the garbage is
        the same sequence of bytes whatever the timing).
    version : int
        The protocol version byte of every frame sent (another than
        :data:`protocol.VERSION` makes a host refuse them all).
    """

    drop_fraction: float = 0.0
    corrupt_fraction: float = 0.0
    garbage_hz: float = 0.0
    seed: int = 0
    version: int = protocol.VERSION

    def __post_init__(self):
        for name in ('drop_fraction', 'corrupt_fraction'):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f'{name} must be in [0, 1], got {v!r}')
        if not (math.isfinite(self.garbage_hz) and self.garbage_hz >= 0):
            raise ValueError(f'garbage_hz must be a finite number >= 0, got {self.garbage_hz!r}')
        if not 0 <= self.version <= 255:
            raise ValueError(f'version must be a byte (0-255), got {self.version!r}')


def garbage_bursts(seed: int):
    """The fake's garbage: an endless sequence of ``0x00 + 1-40 random bytes + 0x00``."""
    rng = np.random.default_rng([seed, 3])
    while True:
        n = int(rng.integers(1, 41))
        yield b'\x00' + bytes(rng.integers(0, 256, n, dtype=np.uint8)) + b'\x00'


def corrupt(raw: bytes, rng: np.random.Generator) -> bytes:
    """``raw`` with a burst error: a random non-zero 16-bit pattern XORed at a random bit."""
    bits = 8 * len(raw)
    start = int(rng.integers(0, bits - 15))
    pattern = int(rng.integers(1, 1 << 16))
    value = int.from_bytes(raw, 'big') ^ (pattern << (bits - 16 - start))
    return value.to_bytes(len(raw), 'big')


@dataclass(frozen=True)
class TruthRow:
    """The true state at one instant, with what the motor got (for ``--log-csv``)."""

    t_ns: int
    mcu_us: int
    state: np.ndarray
    applied_v: float
    armed: bool
    held: bool
    watchdog: bool
    last_command_ns: int | None


class FakeMcu:
    """The firmware of the robot's microcontroller, simulated (see the module docstring).

    Parameters
    ----------
    params : BikeParameters
    initial_state : array_like, shape (4,)
        Where the bike is held until the first ARM.
    boot_ns : int
        The MCU's start (ns, the caller's clock); its grids are anchored here.
    imu, encoder : ImuModel, EncoderModel
    supply_v : float
        The supply voltage the motor driver gets (V), reported in STATUS.
    clock_drift_ppm : float
        How much faster than the caller's clock the MCU's clock runs (ppm).
    clock_start_us : int
        The MCU clock's reading at ``boot_ns``.
    faults : FaultPlan, optional
    frame_log : callable, optional
        ``frame_log(fate, seq, message)`` for every sample frame sent, with ``fate``
        ``sent``, ``dropped`` or ``corrupted`` (tests check what the host published
        against it).
    sample_log : callable, optional
        ``sample_log(samples)`` with every :class:`~rwbike_plant.plant_core.Samples` in SI
        units before they are turned into counts: what the simulated plant would publish.
    """

    def __init__(self, params: BikeParameters, initial_state, boot_ns: int, *,
                 imu: ImuModel, encoder: EncoderModel, supply_v: float = 12.0,
                 imu_rate_hz: float = protocol.IMU_RATE_HZ,
                 encoder_rate_hz: float = protocol.ENCODER_RATE_HZ,
                 truth_rate_hz: float = 100.0, physics_step_s: float = 0.001,
                 clock_drift_ppm: float = 0.0, clock_start_us: int = 0,
                 faults: FaultPlan | None = None,
                 frame_log: Callable[[str, int, object], None] | None = None,
                 sample_log: Callable[[Samples], None] | None = None):
        if not (math.isfinite(supply_v) and supply_v > 0):
            raise ValueError(f'supply_v must be a finite number > 0 (V), got {supply_v!r}')
        if not (math.isfinite(clock_drift_ppm) and abs(clock_drift_ppm) < 1e5):
            raise ValueError(f'clock_drift_ppm must be finite and within ±1e5, got '
                             f'{clock_drift_ppm!r}')
        self.boot_ns = int(boot_ns)
        self.supply_v = float(supply_v)
        self.core = PlantCore(params, initial_state, self.boot_ns, imu=imu, encoder=encoder,
                              rates_hz={'imu': imu_rate_hz, 'encoder': encoder_rate_hz,
                                        'truth': truth_rate_hz},
                              physics_step_s=physics_step_s, voltage_limit_v=self.supply_v)
        self._x0 = self.core.state
        self._periods = {'imu': period_ns(imu_rate_hz), 'encoder': period_ns(encoder_rate_hz),
                         'truth': period_ns(truth_rate_hz),
                         'status': period_ns(1.0 / protocol.STATUS_PERIOD_S)}
        self._next = dict.fromkeys(self._periods, self.boot_ns)
        self._drift = clock_drift_ppm * 1e-6
        self._clock_start_us = int(clock_start_us)
        self.faults = faults if faults is not None else FaultPlan()
        self._rng_drop = np.random.default_rng([self.faults.seed, 1])
        self._rng_corrupt = np.random.default_rng([self.faults.seed, 2])
        self._rng_garbage_time = np.random.default_rng([self.faults.seed, 4])
        self._garbage = garbage_bursts(self.faults.seed)
        self._next_garbage_ns = self._garbage_after(self.boot_ns)
        self._frame_log = frame_log
        self._sample_log = sample_log
        self._decoder = protocol.StreamDecoder()
        self._out = bytearray()
        self._rows: list[TruthRow] = []
        self._seq = 0
        self.rt: RealtimePlant | None = None   # None while the bike is held
        self.armed = False
        self._rx_faults = 0          # sticky bits, reported once by the next STATUS
        self._last_rx_ns: int | None = None
        self._last_status: tuple | None = None
        self.last_command_ns: int | None = None
        #: What the fake sent and refused, for its summary.
        self.stats = {'frames': 0, 'dropped': 0, 'corrupted': 0, 'garbage_bursts': 0,
                      'rx_frames': 0, 'rx_errors': 0, 'commands': 0,
                      'commands_while_disarmed': 0}

    # --- clocks ---------------------------------------------------------------------------------

    def mcu_us(self, t_ns: int) -> int:
        """The MCU clock's reading (µs, wrapping) at ``t_ns``."""
        elapsed_us = (int(t_ns) - self.boot_ns) * (1.0 + self._drift) / 1000.0
        return (self._clock_start_us + int(math.floor(elapsed_us))) % _U32

    def _garbage_after(self, t_ns: int) -> int | None:
        if self.faults.garbage_hz == 0:
            return None
        gap_s = self._rng_garbage_time.exponential(1.0 / self.faults.garbage_hz)
        return int(t_ns) + int(gap_s * 1e9)

    @property
    def held(self) -> bool:
        """True until the first ARM: the bike is held still at its initial state."""
        return self.rt is None

    def next_due_ns(self) -> int:
        """The next instant something is due (a sample, a STATUS, a watchdog, garbage)."""
        due = self._next['status']
        if self.rt is None:
            due = min(due, self._next['imu'], self._next['encoder'], self._next['truth'])
        else:
            due = min(due, self.core.next_sample_ns())
            deadline = self.rt.watchdog.deadline_ns()
            if deadline is not None:
                due = min(due, deadline)
        if self._next_garbage_ns is not None:
            due = min(due, self._next_garbage_ns)
        if self.armed and self._last_rx_ns is not None:
            due = min(due, self._last_rx_ns + int(protocol.LINK_TIMEOUT_S * 1e9) + 1)
        return due

    # --- sending --------------------------------------------------------------------------------

    def _emit(self, message, sample: bool = False) -> None:
        seq, self._seq = self._seq, (self._seq + 1) % 0x10000
        self.stats['frames'] += 1
        f = self.faults
        if f.drop_fraction and self._rng_drop.random() < f.drop_fraction:
            self.stats['dropped'] += 1
            fate = 'dropped'
        else:
            raw = protocol.raw_frame(message, seq, f.version)
            fate = 'sent'
            if f.corrupt_fraction and self._rng_corrupt.random() < f.corrupt_fraction:
                raw = corrupt(raw, self._rng_corrupt)
                self.stats['corrupted'] += 1
                fate = 'corrupted'
            self._out += protocol.cobs_encode(raw) + bytes([protocol.DELIMITER])
        if sample and self._frame_log is not None:
            self._frame_log(fate, seq, message)

    def take_output(self) -> bytes:
        """The bytes to write to the host since the last call."""
        out, self._out = bytes(self._out), bytearray()
        return out

    def take_rows(self) -> list[TruthRow]:
        """The truth rows since the last call."""
        rows, self._rows = self._rows, []
        return rows

    def _send_samples(self, s: Samples) -> None:
        if self._sample_log is not None:
            self._sample_log(s)
        t_us = self.mcu_us(s.stamp_ns)
        if s.imu is not None:
            self._emit(protocol.ImuSample(t_us, units.accel_counts(s.imu.accel),
                                          units.gyro_counts(s.imu.gyro)), sample=True)
        if s.encoder is not None:
            self._emit(protocol.EncoderSample(t_us, _int32(s.encoder.count)), sample=True)
        if s.truth is not None:
            self._row(s.stamp_ns, s.truth)

    def _row(self, t_ns: int, state) -> None:
        watchdog = self.rt is not None and self.armed and self.rt.watchdog.tripped
        self._rows.append(TruthRow(t_ns, self.mcu_us(t_ns), np.array(state, dtype=float),
                                   self.applied_v, self.armed, self.held, watchdog,
                                   self.last_command_ns))

    @property
    def applied_v(self) -> float:
        """The voltage the motor gets now (V)."""
        if self.rt is None or not self.armed:
            return 0.0
        return self.core.applied_v

    def faults_now(self) -> int:
        """The fault word of the next STATUS (sticky bits included)."""
        bits = self._rx_faults
        if self.rt is not None and self.armed and self.rt.watchdog.tripped:
            bits |= protocol.FAULT_MOTOR_WATCHDOG
        if self.supply_v < MCU_MIN_SUPPLY_V:
            bits |= protocol.FAULT_UNDERVOLTAGE
        return bits

    def _status(self, now_ns: int) -> None:
        duty = round(self.applied_v / self.supply_v * units.DUTY_FULL_SCALE)
        faults = self.faults_now()
        self._emit(protocol.Status(self.mcu_us(now_ns), min(0xFFFF, round(self.supply_v * 1e3)),
                                   faults, self.armed, int(duty)))
        self._rx_faults &= protocol.FAULT_LINK_TIMEOUT   # the other sticky bits: reported
        self._last_status = (faults, self.armed)

    # --- time -----------------------------------------------------------------------------------

    def advance(self, now_ns: int) -> None:
        """Everything due up to ``now_ns``: samples, STATUS, watchdogs, injected garbage."""
        now_ns = int(now_ns)
        if self.armed and self._last_rx_ns is not None \
                and now_ns - self._last_rx_ns > protocol.LINK_TIMEOUT_S * 1e9:
            self._rx_faults |= protocol.FAULT_LINK_TIMEOUT
            self.disarm(now_ns)
        if self.rt is None:
            self._held_samples(now_ns)
        else:
            self._run_to(now_ns)
        while self._next['status'] <= now_ns:
            self._status(self._next['status'])
            self._next['status'] += self._periods['status']
        if self._last_status is not None and self._last_status != (self.faults_now(),
                                                                   self.armed):
            self._status(now_ns)
        while self._next_garbage_ns is not None and self._next_garbage_ns <= now_ns:
            self._out += next(self._garbage)
            self.stats['garbage_bursts'] += 1
            self._next_garbage_ns = self._garbage_after(self._next_garbage_ns)

    def _run_to(self, now_ns: int) -> None:
        # One sample instant at a time, so that each truth row has the voltage applied
        # from its instant on (the watchdog may switch between two samples).
        if now_ns - self.core.t_ns > MAX_CATCH_UP_S * 1e9:
            self.core.skip_to(now_ns - int(MAX_CATCH_UP_S * 1e9))
        while (t := self.core.next_sample_ns()) <= now_ns:
            for s in self.rt.tick(t):
                self._send_samples(s)
        self.rt.tick(now_ns)

    def _held_samples(self, now_ns: int) -> None:
        x = self._x0
        while True:
            t = min(self._next[k] for k in ('imu', 'encoder', 'truth'))
            if t > now_ns:
                return
            imu = enc = truth = None
            if self._next['imu'] == t:
                imu = self.core.imu.sample(x[0], 0.0, 0.0)   # at rest: no tilt acceleration
                self._next['imu'] += self._periods['imu']
            if self._next['encoder'] == t:
                enc = self.core.encoder.sample(t, x[2], 0.0)
                self._next['encoder'] += self._periods['encoder']
            if self._next['truth'] == t:
                truth = x
                self._next['truth'] += self._periods['truth']
            self._send_samples(Samples(t, imu, enc, truth))

    # --- receiving ------------------------------------------------------------------------------

    def receive(self, data: bytes, now_ns: int) -> None:
        """Bytes from the host, all taken to have arrived at ``now_ns``."""
        now_ns = int(now_ns)
        for item in self._decoder.feed(data):
            if isinstance(item, protocol.FrameError):
                self.stats['rx_errors'] += 1
                self._rx_faults |= protocol.FAULT_RX_FRAME
                continue
            self.stats['rx_frames'] += 1
            self._last_rx_ns = now_ns
            self._handle(item, now_ns)

    def _handle(self, frame: protocol.Frame, now_ns: int) -> None:
        msg = frame.message
        if isinstance(msg, protocol.Heartbeat):
            self._emit(protocol.HeartbeatReply(self.mcu_us(now_ns), msg.host_us, frame.seq))
        elif isinstance(msg, protocol.Arm):
            if msg.arm:
                self.arm(now_ns)
            else:
                self.disarm(now_ns)
        elif isinstance(msg, protocol.MotorCommand):
            duty = max(-units.DUTY_FULL_SCALE, min(units.DUTY_FULL_SCALE, msg.duty))
            self.apply_voltage(units.voltage_from_duty(duty, self.supply_v), now_ns)

    def apply_voltage(self, volts: float, now_ns: int) -> None:
        """What a MOTOR_COMMAND does once its duty is turned into volts: apply it while
        armed (and the supply is above the MCU's own limit), from ``now_ns`` on."""
        self.stats['commands'] += 1
        if not self.armed:
            self.stats['commands_while_disarmed'] += 1
            self._rx_faults |= protocol.FAULT_COMMAND_WHILE_DISARMED
            return
        self._command(0.0 if self.supply_v < MCU_MIN_SUPPLY_V else volts, now_ns)
        self.last_command_ns = now_ns

    def _command(self, volts: float, now_ns: int) -> None:
        self._run_to(now_ns)
        for s in self.rt.command(volts, now_ns):
            self._send_samples(s)

    def arm(self, now_ns: int) -> None:
        """What ARM does: motor commands are applied from now on; the held bike is let go."""
        if self.armed:
            return
        self.armed = True
        self._rx_faults &= ~protocol.FAULT_LINK_TIMEOUT
        if self.rt is None:
            # Let go of the held bike: the physics starts now, from the initial state.
            # (1 ns on: the samples at now_ns, if any, were sent as held ones.)
            self._held_samples(now_ns)
            self.core.skip_to(now_ns + 1)
            self.rt = RealtimePlant(self.core, protocol.MOTOR_WATCHDOG_S, MAX_CATCH_UP_S)
        self._status(now_ns)

    def disarm(self, now_ns: int) -> None:
        """What DISARM does (and the link watchdog): 0 V, commands ignored."""
        if not self.armed:
            return
        if self.rt is not None:
            self._command(0.0, now_ns)
        self.armed = False
        self._status(now_ns)


def _int32(count: int) -> int:
    """A count as the MCU's int32 counter holds it (wrapping)."""
    return (int(count) + 2 ** 31) % _U32 - 2 ** 31
