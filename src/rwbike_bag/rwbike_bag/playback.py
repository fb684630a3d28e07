"""When a player publishes each message and what ``/clock`` says meanwhile: the pure
:class:`PlaybackSchedule` (docs/bags.md, "Playing"); the player node only follows it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PlaybackSchedule:
    """The timing of one pass over a bag, from its start offset, at ``rate`` times its pace.

    Parameters
    ----------
    start_ns : int
        The bag's log time at which the pass starts (ns), ≥ 0.
    rate : float
        Playback speed factor, finite and > 0.
    clock_hz : float or None
        Rate of ``/clock`` (Hz, > 0), or None for no clock.

    Raises
    ------
    ValueError
        A start, rate or clock rate outside those ranges.
    """

    start_ns: int
    rate: float = 1.0
    clock_hz: float | None = None

    def __post_init__(self):
        if isinstance(self.start_ns, bool) or not isinstance(self.start_ns, int) \
                or self.start_ns < 0:
            raise ValueError(f'start_ns must be an integer >= 0, got {self.start_ns!r}')
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f'rate must be a finite number > 0, got {self.rate!r}')
        if self.clock_hz is not None and not (math.isfinite(self.clock_hz)
                                              and self.clock_hz > 0):
            raise ValueError(f'clock_hz must be a finite number > 0 or None, got '
                             f'{self.clock_hz!r}')

    def due_s(self, log_time_ns: int) -> float:
        """When the message logged at ``log_time_ns`` is due: seconds after the pass began,
        ``(log_time − start) / rate``; never before it is due, the player publishes it then
        or, when late, at once."""
        return (int(log_time_ns) - self.start_ns) / (self.rate * 1e9)

    def bag_time_ns(self, elapsed_s: float) -> int:
        """The bag's log time ``elapsed_s`` seconds into the pass: ``start + elapsed · rate``."""
        return self.start_ns + int(elapsed_s * self.rate * 1e9)

    def clock_ns(self, elapsed_s: float, next_log_ns: int) -> int:
        """The ``/clock`` value ``elapsed_s`` into the pass: the bag's time then, but never past
        the next message to publish (logged at ``next_log_ns``), so a node on sim time never
        sees a time the bag has not reached yet."""
        return max(0, min(self.bag_time_ns(elapsed_s), int(next_log_ns)))

    @property
    def clock_period_s(self) -> float:
        """Seconds between two ``/clock`` messages (infinite without a clock)."""
        return math.inf if self.clock_hz is None else 1.0 / self.clock_hz
