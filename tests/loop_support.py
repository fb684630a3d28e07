"""What the realtime tests read from the controller's reports to tell a stalled host from a
failure of the nodes."""

from __future__ import annotations

from rwbike_msgs_py import convert


class StaleTickLog:
    """The controller's ``stale_ticks`` over time, from its /diagnostics reports.

    ``stale_ticks`` counts the ticks computed from samples older than the stale timeout by
    their stamps. The supervisor judges freshness by arrival, so a loop whose samples queue
    up behind real time (a loaded host: the streams hold a second of samples) drives the
    motor from old ones without a stale fault; this count shows it.
    """

    def __init__(self):
        self.counts: list[tuple[int, int]] = []   # (report stamp ns, stale_ticks)

    def add(self, msg) -> None:
        """Take the controller's count from a DiagnosticArray, if it is there."""
        for status in msg.status:
            if 'control loop' not in status.name:
                continue
            values = convert.diagnostic_values(status)
            if 'stale_ticks' in values:
                self.counts.append((convert.stamp_to_ns(msg.header.stamp),
                                    int(values['stale_ticks'])))

    def between(self, start_ns: int, end_ns: int) -> int:
        """Stale ticks counted between the reports stamped in ``[start_ns, end_ns]``."""
        inside = [n for t, n in self.counts if start_ns <= t <= end_ns]
        return inside[-1] - inside[0] if inside else 0
