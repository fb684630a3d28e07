"""The simulated plant's physics and sensor grids, for both modes (pure core, no ROS).

:class:`PlantCore` holds the state, the held motor voltage and the pending pushes, integrates
the nonlinear model (:func:`rwbike_plant.model.integrate`, RK4) between *breakpoints* (sample
instants, push start/end) and samples the sensors on their grids. The two drivers that step
it — lockstep (one control period per command) and realtime (following a clock) — are
:mod:`rwbike_plant.plant_drivers`; the node is :mod:`rwbike_plant.sim_node`
(``docs/nodes.md``, "plant"; the lockstep protocol: ``docs/architecture.md``).

The bike can be *held* (``PlantCore.held``, a hand on the bike): time goes on and every
stream keeps its rate, but the state does not change and the sensors read a bike at rest at
its initial angles (IMU: gravity at the tilt, gyro = bias + noise; encoder constant, speed 0;
``state/true`` the held angles with rates 0). A push or a command while held has no effect.

Times are integer nanoseconds (compared for equality); the sample grid of each stream is
``start + n · period`` with ``period = round(1e9 / rate_hz)`` ns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rwbike_plant import model
from rwbike_plant.model import BikeParameters
from rwbike_plant.sensors import EncoderModel, EncoderSample, ImuModel, ImuSample

#: Names of the sample streams, in the order their samples are published at one instant.
STREAMS = ('imu', 'encoder', 'truth')


def period_ns(rate_hz: float, name: str = 'rate_hz') -> int:
    """Sample period in integer nanoseconds for a rate in Hz (rounded to 1 ns)."""
    rate = model.check_positive(rate_hz, name)
    period = int(round(1e9 / rate))
    if period < 1:
        raise ValueError(f'{name} must be at most 1e9 Hz, got {rate_hz!r}')
    return period


def clamp_voltage(voltage: float, limit_v: float) -> float:
    """``voltage`` clipped to ``[-limit_v, limit_v]``."""
    return max(-limit_v, min(limit_v, voltage))


@dataclass(frozen=True)
class Push:
    """An external torque about the ground line, ``torque_nm`` over ``[start_ns, end_ns)``."""

    start_ns: int
    end_ns: int
    torque_nm: float


@dataclass(frozen=True)
class Samples:
    """The sensor readings at one instant; a stream that has no sample then is ``None``."""

    stamp_ns: int
    imu: ImuSample | None = None
    encoder: EncoderSample | None = None
    truth: np.ndarray | None = None


@dataclass
class PlantCounters:
    """What the plant counts for its diagnostics."""

    commands_received: int = 0
    commands_rejected: int = 0
    pushes_received: int = 0
    pushes_rejected: int = 0
    watchdog_trips: int = 0
    skipped_s: float = 0.0
    last_rejection: str = ''


@dataclass
class _Stream:
    period_ns: int
    anchor_ns: int
    next_ns: int = field(default=0)

    def after(self, t_ns: int) -> int:
        """The first grid instant strictly after ``t_ns``."""
        n = (t_ns - self.anchor_ns) // self.period_ns + 1
        return self.anchor_ns + n * self.period_ns


class PlantCore:
    """State, held voltage, pushes and sensor grids of the simulated plant.

    Parameters
    ----------
    params : BikeParameters
    initial_state : array_like, shape (4,)
        ``[tilt, tilt_rate, wheel_angle, wheel_speed]`` at ``start_ns``.
    start_ns : int
        Time of the initial state (ns); the sample grids are anchored here.
    imu : ImuModel
    encoder : EncoderModel
    rates_hz : dict
        Sample rate of each stream of :data:`STREAMS` (Hz).
    physics_step_s : float
        Largest RK4 step (s); each interval between breakpoints is split into equal steps
        no longer than this (as :func:`rwbike_plant.model.integrate` does).
    voltage_limit_v : float
        Supply voltage: the applied voltage is the command clipped to ±this.
    push_duration_s : float
        How long a push lasts (s).
    """

    def __init__(self, params: BikeParameters, initial_state, start_ns: int, *,
                 imu: ImuModel, encoder: EncoderModel, rates_hz: dict,
                 physics_step_s: float = 0.001, voltage_limit_v: float = 12.0,
                 push_duration_s: float = 0.1):
        self.params = params
        self._x = model.check_state(initial_state, 'initial state').copy()
        self._t_ns = int(start_ns)
        self.imu = imu
        self.encoder = encoder
        missing = set(STREAMS) - set(rates_hz)
        if missing:
            raise ValueError(f'rates_hz lacks {sorted(missing)}; needs {list(STREAMS)}')
        self._streams = {name: _Stream(period_ns(rates_hz[name], f'{name}_rate_hz'),
                                       self._t_ns, self._t_ns) for name in STREAMS}
        self.physics_step_s = model.check_positive(physics_step_s, 'physics_step_s')
        self.voltage_limit_v = model.check_positive(voltage_limit_v, 'voltage_limit_v')
        self.push_duration_s = model.check_positive(push_duration_s, 'push_duration_s')
        self.commanded_v = 0.0
        self.forced_zero = False  # the watchdog's 0 V
        #: True while the bike is held still (see the module docstring).
        self.held = False
        self._pushes: list[Push] = []
        self.counters = PlantCounters()

    # --- what the plant is doing now -------------------------------------------------------

    @property
    def t_ns(self) -> int:
        """Current simulated time (ns)."""
        return self._t_ns

    @property
    def state(self) -> np.ndarray:
        """Current state (a copy)."""
        return self._x.copy()

    @property
    def applied_v(self) -> float:
        """Voltage applied to the motor now (V): the command clipped; 0 on watchdog or held."""
        if self.forced_zero or self.held:
            return 0.0
        return clamp_voltage(self.commanded_v, self.voltage_limit_v)

    def disturbance_nm(self, t_ns: int | None = None) -> float:
        """Sum of the pushes active at ``t_ns`` (default now), N m."""
        t = self._t_ns if t_ns is None else t_ns
        return float(sum(p.torque_nm for p in self._pushes if p.start_ns <= t < p.end_ns))

    @property
    def pushes(self) -> tuple[Push, ...]:
        """Pushes not yet over."""
        return tuple(self._pushes)

    def let_go(self) -> None:
        """The hand lets go of the held bike: it moves from now on, and the IMU's noise goes
        on from its release stream if it has one (:meth:`ImuModel.on_release`)."""
        self.held = False
        self.imu.on_release()

    def reset_state(self, state) -> None:
        """Put the bike into ``state`` now (a hand setting it upright): time goes on.

        Pending pushes are dropped and the encoder forgets its previous reading (the speed
        of its next sample is not a difference across the jump). The held command stays.

        Raises
        ------
        ValueError
            If ``state`` is not 4 finite numbers.
        """
        self._x = model.check_state(state, 'state').copy()
        self._pushes = []
        self.encoder.restart()

    # --- inputs -----------------------------------------------------------------------------

    def command(self, voltage: float) -> float:
        """Hold a new motor voltage command from now on; return the voltage applied.

        Raises
        ------
        ValueError
            If the command is not a finite number (it is counted and not applied).
        """
        self.counters.commands_received += 1
        try:
            v = float(voltage)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v):
            self.counters.commands_rejected += 1
            self.counters.last_rejection = f'voltage command {voltage!r} is not finite'
            raise ValueError(f'voltage command must be a finite number (V), got {voltage!r}')
        self.commanded_v = v
        return self.applied_v

    def push(self, torque_nm: float, start_ns: int | None = None) -> Push:
        """Schedule a push of ``torque_nm`` (N m, positive in the tilt direction).

        It starts at ``start_ns`` or now, whichever is later, and lasts ``push_duration_s``.

        Raises
        ------
        ValueError
            If the torque is not finite (counted, not applied).
        """
        self.counters.pushes_received += 1
        tq = float(torque_nm)
        if not math.isfinite(tq):
            self.counters.pushes_rejected += 1
            self.counters.last_rejection = f'push torque {torque_nm!r} is not finite'
            raise ValueError(f'push torque must be a finite number (N m), got {torque_nm!r}')
        start = self._t_ns if start_ns is None else max(int(start_ns), self._t_ns)
        p = Push(start, start + int(round(self.push_duration_s * 1e9)), tq)
        self._pushes.append(p)
        return p

    # --- time -------------------------------------------------------------------------------

    def sample(self, streams=None) -> Samples:
        """Read the streams due now (or those named in ``streams``, due or not).

        Each stream read moves its next sample to the first grid instant after now.
        """
        t = self._t_ns
        names = [n for n in STREAMS if (streams is not None and n in streams)
                 or (streams is None and self._streams[n].next_ns == t)]
        readings = {}
        for name in names:
            stream = self._streams[name]
            stream.next_ns = stream.after(t)
            readings[name] = self._read(name)
        return Samples(stamp_ns=t, **readings)

    def _read(self, name: str):
        x = self._x
        if self.held:  # at rest at the held angles
            if name == 'imu':
                return self.imu.sample(x[0], 0.0, 0.0)
            if name == 'encoder':
                return self.encoder.sample(self._t_ns, x[2], 0.0)
            return np.array([x[0], 0.0, x[2], 0.0])
        if name == 'imu':
            tilt_acc = model.dynamics(self.params, x, self.applied_v, self.disturbance_nm())[1]
            return self.imu.sample(x[0], x[1], tilt_acc)
        if name == 'encoder':
            return self.encoder.sample(self._t_ns, x[2], x[3])
        return x.copy()

    def stream_periods_ns(self) -> dict[str, int]:
        """The sample period of each stream of :data:`STREAMS` (ns)."""
        return {name: stream.period_ns for name, stream in self._streams.items()}

    def next_sample_ns(self) -> int:
        """The earliest instant at which a stream is due."""
        return min(s.next_ns for s in self._streams.values())

    def advance(self, t_end_ns: int, include_end: bool = True) -> list[Samples]:
        """Integrate to ``t_end_ns``; return the samples that fell due on the way.

        Samples due at ``t_end_ns`` itself are taken only when ``include_end``.
        """
        t_end_ns = int(t_end_ns)
        if t_end_ns < self._t_ns:
            raise ValueError(f'cannot advance backwards from {self._t_ns} ns to {t_end_ns} ns')
        out = []
        while True:
            t_next = self.next_sample_ns()
            if t_next < t_end_ns or (include_end and t_next == t_end_ns):
                self._integrate_to(t_next)
                out.append(self.sample())
            else:
                break
        self._integrate_to(t_end_ns)
        return out

    def skip_to(self, t_ns: int) -> None:
        """Move time to ``t_ns`` without integrating (the state is held; samples are lost)."""
        t_ns = int(t_ns)
        if t_ns <= self._t_ns:
            return
        self.counters.skipped_s += (t_ns - self._t_ns) * 1e-9
        self._t_ns = t_ns
        for stream in self._streams.values():
            if stream.next_ns <= t_ns:
                stream.next_ns = stream.after(t_ns - 1)
        self._pushes = [p for p in self._pushes if p.end_ns > t_ns]

    def _integrate_to(self, t_end_ns: int) -> None:
        if self.held:  # time goes on, the bike does not move; pushes over meanwhile are lost
            self._t_ns = max(self._t_ns, int(t_end_ns))
            self._pushes = [p for p in self._pushes if p.end_ns > self._t_ns]
            return
        # Split at push start/end so the torque is constant over each RK4 interval.
        while self._t_ns < t_end_ns:
            t = self._t_ns
            edges = [e for p in self._pushes for e in (p.start_ns, p.end_ns) if t < e < t_end_ns]
            t_next = min(edges, default=t_end_ns)
            self._x = model.integrate(self.params, self._x, self.applied_v, (t_next - t) * 1e-9,
                                      self.physics_step_s, self.disturbance_nm(t))
            self._t_ns = t_next
            self._pushes = [p for p in self._pushes if p.end_ns > t_next]
