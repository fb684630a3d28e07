"""Stamps for the microcontroller's samples: its clock mapped to the host's (pure, no ROS).

The MCU stamps each sample with its own microsecond counter (``uint32``, wrapping every
71.6 min, running at its crystal's rate: tens of ppm off). The host knows when each frame
arrived; the arrival is the sample instant plus a transport delay that is never negative
and sometimes large (USB polling, the host's scheduler). :class:`ClockMapper` fits

    host_time ≈ offset + rate · mcu_time

so that the line runs along the *lower envelope* of the arrivals, i.e. at the sample
instants plus the smallest delay seen (on a USB CDC link well under a millisecond; it
cannot be told apart from a constant clock offset by one-way timing, docs/protocol.md):

- the MCU time is unwrapped (:class:`McuClockUnwrapper`); a step back means the MCU
  restarted: the mapping starts again;
- the arrivals are put into bins of ``bin_s`` of MCU time, keeping each bin's earliest
  arrival relative to the nominal rate (the least delayed sample);
- ``rate`` is the least-squares slope through those minima over the last ``window_s``
  (the drift, clipped to ``±max_drift_ppm``; the nominal rate until two bins ``min_fit_s``
  apart exist), leaving out the bins more than 1 ms above the lower convex hull of the
  minima (a host that stalled for a whole bin), and ``offset`` puts the line under every
  minimum of the window;
- samples of one MCU instant (the IMU and the encoder) get one stamp;
- a stamp is always later than the stamp before it and never later than its arrival,
  unless the stamp before it already was (a sample that came late before the envelope was
  known: increasing stamps come first, a filter refuses anything else).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

#: Nanoseconds of host time per microsecond of MCU time at the nominal rate.
NOMINAL_NS_PER_US = 1000.0
#: A bin whose earliest arrival is this far above the lower hull (ns) was stalled through:
#: left out of the drift fit.
OUTLIER_NS = 1_000_000
_WRAP = 1 << 32


class McuClockUnwrapper:
    """Turn the MCU's wrapping ``uint32`` microsecond counter into a monotonic count."""

    def __init__(self):
        self._last_raw: int | None = None
        self._ext = 0

    def reset(self) -> None:
        """Forget the counter (a new connection: the MCU may have restarted)."""
        self._last_raw = None
        self._ext = 0

    def unwrap(self, raw_us: int) -> int | None:
        """The unwrapped time (µs) of a raw reading; None if the counter went back.

        A step back of less than half the counter's range is a restart of the MCU (or a
        frame out of order): the caller resets the mapping. Every reading of the same
        connection after a reset counts from the first one after it.
        """
        raw_us = int(raw_us) % _WRAP
        if self._last_raw is None:
            self._last_raw = raw_us
            self._ext = raw_us
            return self._ext
        delta = (raw_us - self._last_raw) % _WRAP
        if delta >= _WRAP // 2:
            return None
        self._last_raw = raw_us
        self._ext += delta
        return self._ext


@dataclass(frozen=True)
class ClockEstimate:
    """What the mapping knows now, for diagnostics."""

    drift_ppm: float          # (rate / nominal - 1) · 1e6: > 0 when the MCU clock runs slow
    points: int               # bins in the window
    span_s: float             # MCU time covered by the window
    delay_mean_s: float       # mean of (arrival - stamp) over the samples since the reset
    delay_max_s: float
    resets: int


class ClockMapper:
    """Map MCU sample times to host times along the lower envelope of the arrivals.

    Parameters
    ----------
    window_s : float
        MCU time over which the fit runs (s).
    bin_s : float
        Width of a bin (s): one minimum per bin enters the fit.
    min_fit_s : float
        The drift is fitted once the bins span this much (s); the nominal rate before.
    max_drift_ppm : float
        Bound on the fitted drift (ppm); a crystal is within ±100 ppm, a resonator ±0.5 %.
    """

    def __init__(self, window_s: float = 10.0, bin_s: float = 0.25, min_fit_s: float = 2.0,
                 max_drift_ppm: float = 5000.0):
        for name, value in (('window_s', window_s), ('bin_s', bin_s),
                            ('min_fit_s', min_fit_s), ('max_drift_ppm', max_drift_ppm)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
        if bin_s > window_s or min_fit_s > window_s:
            raise ValueError(f'bin_s ({bin_s}) and min_fit_s ({min_fit_s}) must not exceed '
                             f'window_s ({window_s})')
        self.window_us = int(window_s * 1e6)
        self.bin_us = int(bin_s * 1e6)
        self.min_fit_us = int(min_fit_s * 1e6)
        self.max_drift = max_drift_ppm * 1e-6
        self.resets = 0
        self._clock = McuClockUnwrapper()
        self._restart()

    def _restart(self) -> None:
        self._clock.reset()
        self._bins: deque[tuple[int, int, int]] = deque()  # (bin index, mcu_us, host_ns)
        self.rate = NOMINAL_NS_PER_US
        self._offset: float | None = None
        self._last_stamp: int | None = None
        self._last_mcu_us: int | None = None
        # Times relative to the first sample, so that the float arithmetic stays exact to
        # well under a microsecond (epoch nanoseconds do not fit a float's 53 bits).
        self._base: tuple[int, int] | None = None   # (mcu_us, host_ns)
        self._delay_sum = 0.0
        self._delay_max = 0.0
        self._count = 0

    def reset(self) -> None:
        """Start again (a new connection, or the MCU restarted)."""
        self.resets += 1
        self._restart()

    def stamp(self, raw_us: int, arrival_ns: int) -> int:
        """The host time (ns) of a sample stamped ``raw_us`` by the MCU, arrived at ``arrival_ns``.

        A counter that went back restarts the mapping first (counted in ``resets``).
        """
        arrival_ns = int(arrival_ns)
        mcu_us = self._clock.unwrap(raw_us)
        if mcu_us is None:
            self.reset()
            mcu_us = self._clock.unwrap(raw_us)
        if self._last_stamp is not None and mcu_us == self._last_mcu_us:
            return self._last_stamp   # two streams sampled at one instant: one stamp
        self._last_mcu_us = mcu_us
        if self._base is None:
            self._base = (mcu_us, arrival_ns)
        m, h = mcu_us - self._base[0], arrival_ns - self._base[1]
        self._add(m, h)
        stamp = self._base[1] + int(math.floor(self._offset + self.rate * m))
        stamp = min(stamp, arrival_ns)
        if self._last_stamp is not None and stamp <= self._last_stamp:
            stamp = self._last_stamp + 1
        self._last_stamp = stamp
        delay = (arrival_ns - stamp) * 1e-9
        self._count += 1
        self._delay_sum += delay
        self._delay_max = max(self._delay_max, delay)
        return stamp

    def _add(self, mcu_us: int, host_ns: int) -> None:
        index = mcu_us // self.bin_us
        residual = host_ns - NOMINAL_NS_PER_US * mcu_us
        if self._bins and self._bins[-1][0] == index:
            _, m, h = self._bins[-1]
            if residual < h - NOMINAL_NS_PER_US * m:
                self._bins[-1] = (index, mcu_us, host_ns)
        elif not self._bins or index > self._bins[-1][0]:
            self._bins.append((index, mcu_us, host_ns))
        while self._bins and self._bins[0][0] * self.bin_us < mcu_us - self.window_us:
            self._bins.popleft()
        self._fit()
        # The current sample bounds the line too: it cannot have arrived before its stamp.
        lowest = host_ns - self.rate * mcu_us
        self._offset = lowest if self._offset is None else min(self._offset, lowest)

    def _fit(self) -> None:
        pts = [(m, h) for _, m, h in self._bins]
        if len(pts) >= 2 and pts[-1][0] - pts[0][0] >= self.min_fit_us:
            # Bins the host stalled through (every sample in them late) sit far above the
            # envelope and would tilt a least-squares line: the line along the lower hull
            # finds them, and the fit runs on the bins within OUTLIER_NS of it.
            rate, offset = _hull_line(pts)
            kept = [(m, h) for m, h in pts if h - (offset + rate * m) <= OUTLIER_NS]
            if len(kept) >= 2 and kept[-1][0] - kept[0][0] >= self.min_fit_us:
                rate = _slope(kept)
            lo = NOMINAL_NS_PER_US * (1 - self.max_drift)
            hi = NOMINAL_NS_PER_US * (1 + self.max_drift)
            self.rate = min(hi, max(lo, rate))
        # The line under every bin's minimum (with the current rate).
        self._offset = min(h - self.rate * m for m, h in pts) if pts else None

    def estimate(self) -> ClockEstimate:
        """The current rate, window and delays."""
        pts = self._bins
        return ClockEstimate(
            drift_ppm=(self.rate / NOMINAL_NS_PER_US - 1.0) * 1e6, points=len(pts),
            span_s=(pts[-1][1] - pts[0][1]) * 1e-6 if pts else 0.0,
            delay_mean_s=self._delay_sum / self._count if self._count else 0.0,
            delay_max_s=self._delay_max, resets=self.resets)


def _slope(points) -> float:
    """Least-squares slope of ``[(x, y), ...]`` (at least two distinct x)."""
    n = len(points)
    mx = sum(x for x, _ in points) / n
    my = sum(y for _, y in points) / n
    sxx = sum((x - mx) ** 2 for x, _ in points)
    return sum((x - mx) * (y - my) for x, y in points) / sxx


def _hull_line(points) -> tuple[float, float]:
    """``(slope, offset)`` of the lower convex hull's edge over the middle of ``points``.

    ``points`` are sorted by x. The line is under every point and touches two of them.
    """
    hull: list = []
    for p in points:   # Andrew's monotone chain, lower half
        while len(hull) >= 2 and _cross(hull[-2], hull[-1], p) <= 0:
            hull.pop()
        hull.append(p)
    middle = 0.5 * (points[0][0] + points[-1][0])
    i = next(i for i in range(1, len(hull)) if hull[i][0] >= middle or i == len(hull) - 1)
    a, b = hull[i - 1], hull[i]
    slope = (b[1] - a[1]) / (b[0] - a[0])
    return slope, a[1] - slope * a[0]


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
