"""Times as exact decimal seconds, without ROS (used by :mod:`rwbike_msgs_py.convert` and
:mod:`rwbike_bag.series`).

A float holds an epoch time to about 0.2 µs only; diagnostics values that are compared with
message stamps (the plant's release time, a controller tick's time) are written as exact
decimal seconds instead.
"""

from __future__ import annotations


def exact_s(t_ns: int) -> str:
    """A time in ns (≥ 0) as exact decimal seconds, ``'12.000000000'``."""
    t_ns = int(t_ns)
    return f'{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}'


def exact_s_to_ns(text: str) -> int:
    """The inverse of :func:`exact_s`: decimal seconds (up to 9 decimals) to integer ns.

    Raises
    ------
    ValueError
        If ``text`` is not a non-negative decimal number with at most 9 decimals.
    """
    sec, _, frac = str(text).strip().partition('.')
    if not sec.isdigit() or (frac and not frac.isdigit()) or len(frac) > 9:
        raise ValueError(f'not a time in decimal seconds (at most 9 decimals): {text!r}')
    return int(sec) * 1_000_000_000 + int(frac.ljust(9, '0') or 0)
