"""When the simulated plant lets go of the bike it holds at start (pure core, no ROS).

The plant starts with the bike held still at its initial state, as a hand would hold the
real robot: it publishes the samples of a bike at rest (so a recorder has the run from its
first sample and the IMU filter can learn its gyro bias) and lets go only when the
controller is ready to act. :class:`HoldRelease` is that rule:

- the controller said it is ready (``controller/ready`` True, the newest value), and
- a motor command has arrived *after* that True (so the controller is alive and
  commanding now, not a stale latched value of an earlier run), and
- the bike has been held for at least ``min_hold_s`` (long enough for the filter's start-up
  calibration, and a fixed release time for a deterministic lockstep run).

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

    Raises
    ------
    ValueError
        If ``min_hold_s`` is not a finite number ≥ 0.
    """

    def __init__(self, start_ns: int, min_hold_s: float = DEFAULT_MIN_HOLD_S):
        if isinstance(min_hold_s, bool) or not isinstance(min_hold_s, (int, float)) \
                or not math.isfinite(min_hold_s) or min_hold_s < 0:
            raise ValueError(f'min_hold_s must be a finite number >= 0, got {min_hold_s!r}')
        self.start_ns = int(start_ns)
        self.min_hold_ns = int(round(min_hold_s * 1e9))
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

    def on_command(self) -> None:
        """A (finite) motor command arrived."""
        if self.ready:
            self.command_after_ready = True

    def may_release(self, t_ns: int) -> bool:
        """Whether the bike may be let go at ``t_ns``."""
        return (self.holding and bool(self.ready) and self.command_after_ready
                and int(t_ns) >= self.earliest_ns)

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
        return 'the next motor command'
