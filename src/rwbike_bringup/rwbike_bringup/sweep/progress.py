"""A progress bar on stderr: cases done, lost, elapsed time and an estimate of the time left.

On a terminal the bar is redrawn in place; otherwise (a log, CI) a line is printed at every
tenth of the work and at the end.

docs/recoverability.md (Sweeps).
"""

from __future__ import annotations

import sys
import time

#: Width of the bar (characters).
BAR_WIDTH = 30


def format_duration(seconds: float) -> str:
    """``'42 s'``, ``'3 min 5 s'`` or ``'1 h 2 min'``."""
    s = int(round(max(0.0, seconds)))
    if s < 60:
        return f'{s} s'
    if s < 3600:
        return f'{s // 60} min {s % 60} s'
    return f'{s // 3600} h {(s % 3600) // 60} min'


class Progress:
    """Counts finished and lost tasks of ``total`` and draws the bar.

    Parameters
    ----------
    total : int
        Tasks to run in this session.
    what : str
        What is counted ('cases').
    stream : file, optional
        Default ``sys.stderr``.
    clock : callable, optional
        Seconds (monotonic); ``time.monotonic`` by default.
    """

    def __init__(self, total: int, what: str = 'cases', stream=None, clock=time.monotonic):
        self.total = int(total)
        self.what = what
        self.stream = sys.stderr if stream is None else stream
        self.clock = clock
        self.start = clock()
        self.done = 0
        self.lost = 0
        self._tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self._last_tenth = -1

    def remaining_s(self) -> float | None:
        """The time left at the rate so far (s); None before the first task is done."""
        finished = self.done + self.lost
        if finished == 0:
            return None
        return (self.clock() - self.start) / finished * (self.total - finished)

    def text(self) -> str:
        """The bar as one line."""
        finished = self.done + self.lost
        fraction = finished / self.total if self.total else 1.0
        filled = int(round(BAR_WIDTH * fraction))
        left = self.remaining_s()
        eta = 'estimating' if left is None else f'~{format_duration(left)} left'
        lost = f', {self.lost} lost' if self.lost else ''
        return (f'[{"#" * filled}{"." * (BAR_WIDTH - filled)}] {finished}/{self.total} '
                f'{self.what}{lost}, {format_duration(self.clock() - self.start)} elapsed, '
                f'{eta}')

    def update(self, done: int = 0, lost: int = 0) -> None:
        """Count ``done`` finished and ``lost`` lost tasks more and redraw."""
        self.done += done
        self.lost += lost
        finished = self.done + self.lost
        if self._tty:
            self.stream.write('\r' + self.text())
            if finished >= self.total:
                self.stream.write('\n')
        else:
            tenth = int(10 * finished / self.total) if self.total else 10
            if tenth != self._last_tenth or finished >= self.total:
                self._last_tenth = tenth
                self.stream.write(self.text() + '\n')
        self.stream.flush()
