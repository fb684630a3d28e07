"""When the simulated plant lets go of the bike it holds at start (pure core, no ROS).

The plant starts with the bike held still at its initial state, as a hand would hold the
real robot: it publishes the samples of a bike at rest (so a recorder has the run from its
first sample and the IMU filter can learn its gyro bias) and lets go only when the
controller is ready to act. :class:`HoldRelease` is that rule:

- the controller said it is ready (``controller/ready`` True, the newest value), and
- a motor command has arrived *after* that True (so the controller is alive and
  commanding now, not a stale latched value of an earlier run), and
- the bike has been held for at least ``min_hold_s`` (long enough for the filter's start-up
  calibration, and a fixed release time for a deterministic lockstep run), and
- (realtime: ``settle_s`` > 0) no new subscriber has matched the plant's sensor topics for
  ``settle_s``: a recorder or viewer started before the plant that discovers it late (DDS
  discovery takes up to a few seconds here) still gets held samples before the release.

The plant asks :meth:`HoldRelease.may_release` when a command arrives (realtime: at its
arrival; lockstep: at the start ``t_k`` of the period the command is for, so the release is
on a period boundary — ``start + min_hold_s`` when the controller was ready by then) and
lets go with :meth:`HoldRelease.release`. A ready signal that goes False starts the wait
again. Times are integer nanoseconds on the plant's clock.
"""

from __future__ import annotations

import math

#: Default of the plant's ``min_hold_s``: the IMU filter's start-up calibration (1 s window)
#: plus a margin for the controller to see a valid estimate and arm.
DEFAULT_MIN_HOLD_S = 1.5


class HoldRelease:
    """The release rule of the held bike (see the module docstring).

    Parameters
    ----------
    start_ns : int
        When the hold began (the plant's first sample), ns.
    min_hold_s : float
        Shortest hold (s), ≥ 0.
    settle_s : float
        The release waits until no new subscriber matched for this long (s), ≥ 0; 0: no
        such wait (lockstep, where the release must not depend on wall-clock events).

    Raises
    ------
    ValueError
        If ``min_hold_s`` or ``settle_s`` is not a finite number ≥ 0.
    """

    def __init__(self, start_ns: int, min_hold_s: float = DEFAULT_MIN_HOLD_S,
                 settle_s: float = 0.0):
        for name, value in (('min_hold_s', min_hold_s), ('settle_s', settle_s)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value < 0:
                raise ValueError(f'{name} must be a finite number >= 0, got {value!r}')
        self.start_ns = int(start_ns)
        self.min_hold_ns = int(round(min_hold_s * 1e9))
        self.settle_ns = int(round(settle_s * 1e9))
        #: When a new subscriber last matched (ns); None if none has.
        self.last_subscriber_ns: int | None = None
        #: The newest controller/ready value; None before any was received.
        self.ready: bool | None = None
        #: When the newest True arrived (plant clock, ns); None unless ready.
        self.ready_since_ns: int | None = None
        #: Whether a command has arrived since the newest True.
        self.command_after_ready = False
        #: When the bike was let go (ns); None while it is held.
        self.released_ns: int | None = None

    @property
    def holding(self) -> bool:
        """True until :meth:`release`."""
        return self.released_ns is None

    @property
    def earliest_ns(self) -> int:
        """The earliest release time, ``start + min_hold_s`` (ns)."""
        return self.start_ns + self.min_hold_ns

    def on_ready(self, ready: bool, now_ns: int) -> None:
        """A ``controller/ready`` value arrived at ``now_ns``."""
        ready = bool(ready)
        if ready and not self.ready:
            self.ready_since_ns = int(now_ns)
            self.command_after_ready = False
        elif not ready:
            self.ready_since_ns = None
            self.command_after_ready = False
        self.ready = ready

    def on_subscriber(self, now_ns: int) -> None:
        """A new subscriber matched one of the plant's sensor topics at ``now_ns``."""
        self.last_subscriber_ns = int(now_ns)

    def _settled(self, t_ns: int) -> bool:
        return (self.settle_ns == 0 or self.last_subscriber_ns is None
                or int(t_ns) >= self.last_subscriber_ns + self.settle_ns)

    def on_command(self) -> None:
        """A (finite) motor command arrived."""
        if self.ready:
            self.command_after_ready = True

    def may_release(self, t_ns: int) -> bool:
        """Whether the bike may be let go at ``t_ns``."""
        return (self.holding and bool(self.ready) and self.command_after_ready
                and int(t_ns) >= self.earliest_ns and self._settled(t_ns))

    def release(self, t_ns: int) -> None:
        """Let go at ``t_ns`` (ns); later calls change nothing."""
        if self.holding:
            self.released_ns = int(t_ns)

    def held_s(self, now_ns: int) -> float:
        """How long the bike has been (or was) held at ``now_ns`` (s)."""
        end = now_ns if self.released_ns is None else self.released_ns
        return max(0, int(end) - self.start_ns) * 1e-9

    def waiting_for(self, now_ns: int) -> str:
        """What the hold still waits for, in words ('' once released)."""
        if not self.holding:
            return ''
        if not self.ready:
            return ('the controller to be ready (controller/ready: '
                    + ('never received' if self.ready is None else 'false') + ')')
        if not self.command_after_ready:
            return 'a motor command after controller/ready went true'
        if now_ns < self.earliest_ns:
            return f'the minimum hold ({self.min_hold_ns * 1e-9:g} s)'
        if not self._settled(now_ns):
            return (f'{self.settle_ns * 1e-9:g} s without a new subscriber (one matched '
                    'just now: it gets held samples first)')
        return 'the next motor command'
