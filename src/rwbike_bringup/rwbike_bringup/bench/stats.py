"""The statistics behind the bench's ROS figures (pure: no ROS, no clock).

Periods and their jitter (:func:`interval_stats`), latencies (:func:`latency_stats`), and the
pairing of each control tick with the sample it was computed from and the command it gave
(:func:`match_commands`): what :mod:`rwbike_bringup.bench.ros` makes of the stamps its
probe received. ``docs/benchmarks.md`` (ros) says how the figures are read.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


def interval_stats(stamps_ns: Sequence[int], period_s: float) -> dict:
    """Intervals between successive stamps and their deviation from ``period_s``.

    Parameters
    ----------
    stamps_ns : sequence of int
        Increasing times (ns).
    period_s : float
        The nominal period (s).

    Returns
    -------
    dict
        ``intervals``; ``missed``: periods with no stamp (an interval of about k periods
        misses k - 1); ``median_ms``, ``p99_ms``, ``max_ms`` of the intervals;
        ``dev_median_us``, ``dev_p99_us``, ``dev_max_us`` of ``|interval - period_s|``; NaN
        with fewer than two stamps.

    Raises
    ------
    ValueError
        If ``period_s`` is not a positive finite number or the stamps decrease.
    """
    if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and period_s > 0):
        raise ValueError(f'period_s must be a positive finite number of seconds, got '
                         f'{period_s!r}')
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    intervals_s = np.diff(stamps) * 1e-9
    if np.any(intervals_s < 0):
        raise ValueError('stamps_ns must not decrease')
    if intervals_s.size == 0:
        return {'intervals': 0, 'missed': 0, **{k: math.nan for k in (
            'median_ms', 'p99_ms', 'max_ms', 'dev_median_us', 'dev_p99_us', 'dev_max_us')}}
    dev_s = np.abs(intervals_s - period_s)
    missed = np.maximum(np.rint(intervals_s / period_s) - 1, 0)
    return {'intervals': int(intervals_s.size), 'missed': int(missed.sum()),
            'median_ms': float(np.median(intervals_s) * 1e3),
            'p99_ms': float(np.percentile(intervals_s, 99) * 1e3),
            'max_ms': float(intervals_s.max() * 1e3),
            'dev_median_us': float(np.median(dev_s) * 1e6),
            'dev_p99_us': float(np.percentile(dev_s, 99) * 1e6),
            'dev_max_us': float(dev_s.max() * 1e6)}


def latency_stats(samples_ns: Sequence[int]) -> dict:
    """Median, p99 and max of latencies (ns in, ms out); NaN when there are none."""
    arr = np.asarray(samples_ns, dtype=float) * 1e-6
    if arr.size == 0:
        return {'samples': 0, 'median_ms': math.nan, 'p99_ms': math.nan, 'max_ms': math.nan}
    return {'samples': int(arr.size), 'median_ms': float(np.median(arr)),
            'p99_ms': float(np.percentile(arr, 99)), 'max_ms': float(arr.max())}


@dataclass
class Chain:
    """The stages of sensor-to-command latencies, one entry per matched tick (ns)."""

    total: list = field(default_factory=list)
    tick_wait: list = field(default_factory=list)
    compute: list = field(default_factory=list)
    transport: list = field(default_factory=list)
    unmatched: int = 0


def match_commands(samples: dict, estimates: Sequence[tuple], commands: Sequence[tuple]
                   ) -> Chain:
    """Pair each tick's state with its sample and its command; the latency of each stage.

    Parameters
    ----------
    samples : dict
        ``{state values (tuple): source stamps of the samples with these values (ns)}``;
        the newest one published before the tick is the one the tick used.
    estimates : sequence of (source_ns, tick_ns, values)
        The controller's ``state/estimate`` messages: when it published them, its tick time
        (the header stamp) and the state (same tuple layout as ``samples``).
    commands : sequence of (source_ns, received_ns)
        The commands: when the controller published them and when they arrived.

    Returns
    -------
    Chain
        For each estimate whose values are those of a sample published before its tick
        and that follows a command published at or after its tick time: total = command
        received - sample source; tick_wait = tick - sample source; compute = command
        source - tick; transport = command received - command source. The rest are
        counted in ``unmatched``.
    """
    commands = sorted(commands)
    sources = [c[0] for c in commands]
    chain = Chain()
    for est_source, tick_ns, values in estimates:
        candidates = sorted(samples.get(values, ()))
        k = bisect.bisect_right(candidates, tick_ns) - 1
        # The command of this tick: the last one published before its estimate, and not
        # before its tick (published in the same callback, command first).
        i = bisect.bisect_right(sources, est_source) - 1
        if k < 0 or i < 0 or sources[i] < tick_ns:
            chain.unmatched += 1
            continue
        sample_ns = candidates[k]
        cmd_source, cmd_received = commands[i]
        chain.total.append(cmd_received - sample_ns)
        chain.tick_wait.append(tick_ns - sample_ns)
        chain.compute.append(cmd_source - tick_ns)
        chain.transport.append(cmd_received - cmd_source)
    return chain


def in_window(stamps_ns: Sequence[int], start_ns: int, end_ns: int) -> list[int]:
    """The stamps within ``[start_ns, end_ns]``, sorted."""
    return sorted(s for s in stamps_ns if start_ns <= s <= end_ns)
