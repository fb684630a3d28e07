"""Log once per burst: the first event of a burst, then one summary when it is over.

A pure core (no ROS, no clock reads): the controller's refused samples and failing solves
are logged through it (:mod:`rwbike_control.control_loop`), so a stream of bad input
gives two log lines, not one per sample (``docs/nodes.md``, "The supervisor").
"""

from __future__ import annotations

from dataclasses import dataclass

from rwbike_plant.model import check_positive


@dataclass(frozen=True)
class BurstSummary:
    """A burst of events of one key that has ended.

    Attributes
    ----------
    key : str
    count : int
        Events in the burst (the first one was logged when it happened).
    first_s, last_s : float
        Times of the first and last event (s).
    """

    key: str
    count: int
    first_s: float
    last_s: float

    @property
    def message(self) -> str:
        """A log line for the burst."""
        return (f'{self.key}: {self.count} in {self.last_s - self.first_s:.3f} s '
                f'(from t={self.first_s:.3f} s); {self.count - 1} not logged')


class BurstLog:
    """Log the first event of a burst, then one summary when the burst is over.

    Events of the same key less than ``quiet_s`` apart form one burst. Pure: the caller
    passes the time.

    Parameters
    ----------
    quiet_s : float
        A burst ends after this long without an event of its key (s), > 0.
    """

    def __init__(self, quiet_s: float = 1.0):
        self.quiet_s = check_positive(quiet_s, 'quiet_s')
        self._bursts: dict[str, list[float]] = {}   # key -> [first_s, last_s, count]
        self._ended: list[BurstSummary] = []

    def event(self, key: str, now_s: float) -> bool:
        """Record one event; True when it should be logged now (the first of a burst)."""
        burst = self._bursts.get(key)
        if burst is not None and self._over(burst, now_s):
            self._end(key)
            burst = None
        if burst is None:
            self._bursts[key] = [now_s, now_s, 1]
            return True
        burst[1] = now_s
        burst[2] += 1
        return False

    def poll(self, now_s: float) -> tuple[BurstSummary, ...]:
        """The bursts that have ended by ``now_s`` and had more than one event."""
        for key in [k for k, b in self._bursts.items() if self._over(b, now_s)]:
            self._end(key)
        ended, self._ended = tuple(self._ended), []
        return ended

    def _over(self, burst: list[float], now_s: float) -> bool:
        gap = now_s - burst[1]
        return gap > self.quiet_s or gap < 0   # a clock that went back ends a burst too

    def _end(self, key: str) -> None:
        first, last, count = self._bursts.pop(key)
        if count > 1:
            self._ended.append(BurstSummary(key, int(count), first, last))
