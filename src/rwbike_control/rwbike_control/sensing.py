"""What the controller measures: its input sources, the state, and the lockstep tick rule.

A pure core (no ROS). The sources and which of them each ``sensing`` mode needs are defined
here for the whole controller (the sample checks of :mod:`rwbike_control.samples`, the
supervisor's freshness rules). :class:`StateAssembler` keeps the newest *accepted* sample of
each source (:class:`rwbike_control.control_loop.ControlLoop` judges every sample first).
:class:`TickScheduler` implements the controller's half of the lockstep protocol of
``docs/architecture.md``: a tick at ``t_k`` is *pending* until every source the sensing needs
holds a sample stamped ``≥ t_k``; the arrival of the missing sample completes it, and a tick
pending for longer than the stale timeout (wall clock) is computed with what is there and
marked stale. Once one tick has run, the next one, ``t_k + δ``, is computed as soon as its
samples are all there, without waiting for the timer: in lockstep the plant publishes them
before the ``/clock`` that fires it, so this takes a ``/clock`` delivery and a timer wake-up
off every period, and the timer then finds its tick done. Without lockstep (realtime), a
tick runs at once on the newest samples and is stale when they are older than the timeout.
:class:`GridTimer` says when the lockstep timer of the ticks fires, from the changes of the
sim-time clock.

Times: sample stamps and ticks are integer nanoseconds (compared exactly); wall-clock
arguments are float seconds from a monotonic clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Values of the ``sensing`` parameter.
SENSING_MODES = ('imu', 'ideal')

#: Sample sources and what each carries.
IMU = 'imu'                # filtered tilt and tilt rate (imu/data)
WHEEL = 'wheel'            # wheel angle and wheel speed (wheel/joint_states)
TRUE_STATE = 'true_state'  # the full state from the simulated plant (state/true)
SOURCES = (IMU, WHEEL, TRUE_STATE)
#: How many numbers a sample of each source carries.
WIDTH = {IMU: 2, WHEEL: 2, TRUE_STATE: 4}

#: The sources each sensing mode needs.
REQUIRED_SOURCES = {'imu': (IMU, WHEEL), 'ideal': (TRUE_STATE,)}


def check_sensing(sensing: str) -> str:
    """Return ``sensing`` if it is one of :data:`SENSING_MODES`; ValueError otherwise."""
    if sensing not in SENSING_MODES:
        raise ValueError(f'unknown sensing {sensing!r}; allowed: {list(SENSING_MODES)}')
    return sensing


def sources_for_sensing(sensing: str) -> tuple[str, ...]:
    """The required input sources of a sensing mode (:data:`REQUIRED_SOURCES`).

    Raises
    ------
    ValueError
        If ``sensing`` is not a known mode.
    """
    return REQUIRED_SOURCES[check_sensing(sensing)]


@dataclass(frozen=True)
class Sample:
    """An accepted sample: its values, its stamp (integer ns), and whether it may be acted
    on (an ``imu/data`` estimate of a filter still calibrating is accepted, so that the
    lockstep tick it completes is computed, but not valid)."""

    values: tuple
    stamp_ns: int
    valid: bool = True


class StateAssembler:
    """The newest accepted sample of each source.

    Parameters
    ----------
    sensing : {'imu', 'ideal'}
        Which sources make up the state: the filtered IMU (tilt, tilt rate) with the wheel
        encoder (wheel angle, wheel speed), or the plant's true state.
    """

    def __init__(self, sensing: str = 'imu'):
        self.sensing = check_sensing(sensing)
        self.required: tuple[str, ...] = REQUIRED_SOURCES[self.sensing]
        self.latest: dict[str, Sample] = {}

    def store(self, source: str, stamp_ns: int, values: tuple, valid: bool = True) -> None:
        """Keep an accepted sample as the newest of ``source``.

        Parameters
        ----------
        source : {'imu', 'wheel', 'true_state'}
        stamp_ns : int
            Its header stamp (ns).
        values : tuple of float
            :data:`WIDTH` finite numbers (checked by the caller).
        valid : bool
            False for a sample that is usable but not to be acted on yet (see
            :meth:`not_ready`).
        """
        self.latest[source] = Sample(values, stamp_ns, valid)

    def has_all(self, since_ns: int | None = None) -> bool:
        """Whether every required source has a sample (stamped ``≥ since_ns`` if given)."""
        for source in self.required:
            sample = self.latest.get(source)
            if sample is None or (since_ns is not None and sample.stamp_ns < since_ns):
                return False
        return True

    def not_ready(self) -> tuple[str, ...]:
        """The required sources whose newest sample is flagged not valid (in order)."""
        return tuple(s for s in self.required
                     if s in self.latest and not self.latest[s].valid)

    def oldest_stamp_ns(self) -> int | None:
        """The oldest stamp among the required sources' samples; ``None`` if one is missing."""
        if not self.has_all():
            return None
        return min(self.latest[s].stamp_ns for s in self.required)

    def state(self) -> np.ndarray | None:
        """The state ``[tilt, tilt_rate, wheel_angle, wheel_speed]`` from the newest samples.

        ``None`` while a required source has no sample yet.
        """
        if not self.has_all():
            return None
        if self.sensing == 'ideal':
            return np.array(self.latest[TRUE_STATE].values, dtype=float)
        tilt, tilt_rate = self.latest[IMU].values
        wheel_angle, wheel_speed = self.latest[WHEEL].values
        return np.array([tilt, tilt_rate, wheel_angle, wheel_speed], dtype=float)

    def forget_samples(self) -> None:
        """Drop the held samples (time went backwards: a new run)."""
        self.latest.clear()


@dataclass(frozen=True)
class Tick:
    """A control tick ready to be computed.

    Attributes
    ----------
    t_ns : int
        The tick's time ``t_k`` on the node clock (ns).
    state : numpy.ndarray or None
        The state to control from; ``None`` if a required source never sent a sample.
    stale : bool
        ``True`` when the state is not from samples stamped at (lockstep) or recently
        before (realtime) ``t_k``: the pending tick timed out, or the samples are older than
        the stale timeout.
    input_age_s : float
        ``t_k`` minus the oldest stamp used (s); ``inf`` without a state.
    not_ready : tuple of str
        Required sources whose sample is not valid yet (:meth:`StateAssembler.not_ready`):
        the tick is computed (lockstep goes on) but must not drive the motor.
    """

    t_ns: int
    state: np.ndarray | None = field(compare=False)
    stale: bool
    input_age_s: float
    not_ready: tuple = ()


class TickScheduler:
    """When a control tick may be computed.

    Parameters
    ----------
    assembler : StateAssembler
        Where the samples are.
    lockstep : bool
        ``True``: the pending-tick rule (wait for samples stamped ``≥ t_k``). ``False``:
        compute at once from the newest samples.
    stale_timeout_s : float
        Lockstep: how long (wall clock) a tick may stay pending. Realtime: how old (node
        clock) the samples may be before the tick is marked stale. > 0.
    period_ns : int, optional
        Lockstep: the control period δ (ns, > 0). With it, the tick after a computed one
        runs as soon as its samples are there (see the module doc); without it every tick
        waits for the timer. Not used in realtime.
    time_reset_ns : int, optional
        With ``period_ns``: a timer firing more than this (ns) before the last tick is a
        restart of time; one less far behind ran late, behind the ticks its samples made
        (its ``/clock`` came late). Default: ``period_ns``.
    """

    def __init__(self, assembler: StateAssembler, lockstep: bool, stale_timeout_s: float,
                 period_ns: int | None = None, time_reset_ns: int | None = None):
        if not (isinstance(stale_timeout_s, (int, float)) and math.isfinite(stale_timeout_s)
                and stale_timeout_s > 0):
            raise ValueError(f'stale_timeout_s must be a finite number > 0, '
                             f'got {stale_timeout_s!r}')
        if period_ns is not None and not (isinstance(period_ns, int) and period_ns > 0):
            raise ValueError(f'period_ns must be an integer > 0 (ns), got {period_ns!r}')
        self.assembler = assembler
        self.lockstep = bool(lockstep)
        self.stale_timeout_s = float(stale_timeout_s)
        self.period_ns = period_ns if self.lockstep else None
        self.time_reset_ns = period_ns if time_reset_ns is None else int(time_reset_ns)
        self._pending_ns: int | None = None
        self._pending_since_s = 0.0
        self._last_tick_ns: int | None = None
        #: Ticks computed after a timeout (lockstep) or from old samples (realtime).
        self.stale_ticks = 0
        #: Times the clock went backwards (each resets the held samples).
        self.time_jumps_back = 0
        #: Lockstep ticks computed on the arrival of their samples, before their timer.
        self.ticks_before_timer = 0

    @property
    def pending(self) -> bool:
        """Whether a tick is waiting for its samples."""
        return self._pending_ns is not None

    def on_tick(self, t_ns: int, wall_s: float) -> list[Tick]:
        """The control timer fired at ``t_ns``: the ticks to compute now, in order.

        Usually one (realtime, or lockstep with the samples already there) or none (the
        tick is now pending). If a previous tick was still pending, it is computed first
        with what is there (stale), so every tick gets exactly one command.
        """
        ready: list[Tick] = []
        last = self._last_tick_ns
        if self.period_ns is not None and last is not None and \
                last - self.time_reset_ns <= t_ns < last + self.period_ns:
            # The timer of a tick that its samples already ran (its /clock came after them,
            # or came late): nothing to do. A new tick's timer fires at last + δ or later.
            return ready
        if last is not None and t_ns < last:
            # A new run restarted the clock: samples of the old run must not be used.
            self.time_jumps_back += 1
            self._pending_ns = None
            self.assembler.forget_samples()
        elif self._pending_ns is not None:
            ready.append(self._complete(stale=True))
        self._last_tick_ns = int(t_ns)
        if self.lockstep and not self.assembler.has_all(since_ns=t_ns):
            self._pending_ns = int(t_ns)
            self._pending_since_s = float(wall_s)
            return ready
        self._pending_ns = int(t_ns)
        ready.append(self._complete(stale=None))
        return ready

    def on_sample(self) -> list[Tick]:
        """A sample was accepted: the ticks it completes (none or one).

        The pending tick if its samples are now all there; with ``period_ns`` and no tick
        pending, the tick after the last one computed if its samples are all there.
        """
        if self._pending_ns is not None:
            if self.assembler.has_all(since_ns=self._pending_ns):
                return [self._complete(stale=False)]
            return []
        if self.period_ns is not None and self._last_tick_ns is not None:
            next_ns = self._last_tick_ns + self.period_ns
            if self.assembler.has_all(since_ns=next_ns):
                # Lockstep: the plant published the samples of t_k + δ, so it is there.
                self._last_tick_ns = self._pending_ns = next_ns
                self.ticks_before_timer += 1
                return [self._complete(stale=False)]
        return []

    def on_wall_time(self, wall_s: float) -> list[Tick]:
        """Periodic check: the pending tick if it has waited longer than the timeout."""
        if self._pending_ns is not None and wall_s - self._pending_since_s > self.stale_timeout_s:
            return [self._complete(stale=True)]
        return []

    def _complete(self, stale: bool | None) -> Tick:
        t_ns, self._pending_ns = self._pending_ns, None
        state = self.assembler.state()
        oldest = self.assembler.oldest_stamp_ns()
        age_s = math.inf if oldest is None else (t_ns - oldest) * 1e-9
        if stale is None:  # decided by the age of the samples (realtime, or already there)
            stale = age_s > self.stale_timeout_s
        stale = bool(stale or state is None)
        if stale:
            self.stale_ticks += 1
        return Tick(t_ns=t_ns, state=state, stale=stale, input_age_s=age_s,
                    not_ready=self.assembler.not_ready())


class GridTimer:
    """When a timer of period δ fires on a clock set from outside (sim time, ``/clock``).

    The controller's lockstep tick: rcl's rule for a timer on the ROS clock, evaluated at
    each change of the clock instead of by an executor (rclpy's ``EventsExecutor`` runs a
    sim-time timer twice on one ``/clock`` and then skips a period when two ``/clock``
    messages come in a row, as the plant's IMU grid sends them: a tick that only its timer
    could start, with its samples lost, then never came and the loop stood still). It
    fires at most once per change, when the clock has reached the next due time; the due
    time then moves on by whole periods past the clock, so periods the clock jumped over
    are skipped. A clock set back behind the last firing makes the next one due a period
    after the new time, as rcl does.

    Parameters
    ----------
    period_ns : int
        δ in ns, > 0.
    start_ns : int
        The clock when the timer is created; the first firing is due at ``start_ns + δ``.
    """

    def __init__(self, period_ns: int, start_ns: int = 0):
        if not (isinstance(period_ns, int) and period_ns > 0):
            raise ValueError(f'period_ns must be an integer > 0 (ns), got {period_ns!r}')
        self.period_ns = period_ns
        self._last_ns = int(start_ns)
        self._due_ns = self._last_ns + period_ns

    @property
    def due_ns(self) -> int:
        """The clock time (ns) at which it fires next."""
        return self._due_ns

    def on_clock(self, now_ns: int) -> bool:
        """The clock is now ``now_ns``: whether the timer fires."""
        now_ns = int(now_ns)
        if now_ns < self._last_ns:
            self._last_ns, self._due_ns = now_ns, now_ns + self.period_ns
            return False
        if now_ns < self._due_ns:
            return False
        self._due_ns += ((now_ns - self._due_ns) // self.period_ns + 1) * self.period_ns
        self._last_ns = now_ns
        return True
