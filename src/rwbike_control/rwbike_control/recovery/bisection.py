"""Bisection on a yes/no question about the initial tilt (pure, no ROS).

Every recoverable-tilt figure of ``rwbike recoverable`` is the edge of a monotone
predicate ("is the bike brought back from this tilt?") found by bisection. All of them
bisect the same bracket with the same resolution by default, so they test the same
dyadic points: when two predicates have their edges in the same order, their brackets
are in the same order too, and "strategy ≤ physical limit" is checked exactly rather than
up to a tolerance (docs/recoverability.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

#: Default resolution of a bisection (degrees).
DEFAULT_RESOLUTION_DEG = 1e-4


@dataclass(frozen=True)
class Bracket:
    """Where a predicate changes from true to false.

    Attributes
    ----------
    lo : float
        The largest value tested true (or the bracket's low end, assumed true).
    hi : float
        The smallest value tested false (or the bracket's high end, assumed false).
    tests : int
        How many values were tested.
    lo_tested, hi_tested : bool
        Whether ``lo`` / ``hi`` were tested (False: they are the bracket's ends, assumed).
    history : tuple of (float, bool)
        Each tested value and its answer, in order.
    """

    lo: float
    hi: float
    tests: int
    lo_tested: bool = False
    hi_tested: bool = False
    history: tuple = field(default=(), compare=False)

    @property
    def width(self) -> float:
        """``hi - lo``."""
        return self.hi - self.lo

    def as_dict(self) -> dict:
        """Plain numbers for JSON."""
        return {'lo': self.lo, 'hi': self.hi, 'tests': self.tests,
                'lo_tested': self.lo_tested, 'hi_tested': self.hi_tested}


def _check_bracket(lo: float, hi: float, resolution: float) -> tuple[float, float, float]:
    values = []
    for name, value in (('lo', lo), ('hi', hi), ('resolution', resolution)):
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f'{name} must be a number, got {value!r}') from None
        if not math.isfinite(v):
            raise ValueError(f'{name} must be finite, got {value!r}')
        values.append(v)
    lo, hi, resolution = values
    if not lo < hi:
        raise ValueError(f'the bracket must have lo < hi, got lo={lo}, hi={hi}')
    if resolution <= 0:
        raise ValueError(f'resolution must be > 0, got {resolution}')
    return lo, hi, resolution


def bisect(predicate: Callable[[float], bool], lo: float, hi: float,
           resolution: float = DEFAULT_RESOLUTION_DEG, check_ends: bool = False) -> Bracket:
    """The edge of a predicate that is true below it and false above it.

    Parameters
    ----------
    predicate : callable
        ``predicate(value) -> bool``; assumed true at ``lo`` and false at ``hi``.
    lo, hi : float
        The bracket, ``lo < hi``.
    resolution : float
        Stop when ``hi - lo <= resolution`` (> 0).
    check_ends : bool
        Test both ends first. If ``lo`` is false the result is ``Bracket(lo, lo)`` (the
        edge is at or below ``lo``); if ``hi`` is true, ``Bracket(hi, hi)`` (at or above).

    Returns
    -------
    Bracket
        The values are tested at the midpoints of the bracket, so two bisections with the
        same ``lo``, ``hi`` and ``resolution`` test the same points.

    Raises
    ------
    ValueError
        For a bracket that is not finite with ``lo < hi`` or a resolution <= 0.
    """
    lo, hi, resolution = _check_bracket(lo, hi, resolution)
    history = []
    lo_tested = hi_tested = False

    def ask(value: float) -> bool:
        answer = bool(predicate(value))
        history.append((value, answer))
        return answer

    if check_ends:
        if not ask(lo):
            return Bracket(lo, lo, len(history), False, True, tuple(history))
        lo_tested = True
        if ask(hi):
            return Bracket(hi, hi, len(history), True, False, tuple(history))
        hi_tested = True
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        if ask(mid):
            lo, lo_tested = mid, True
        else:
            hi, hi_tested = mid, True
    return Bracket(lo, hi, len(history), lo_tested, hi_tested, tuple(history))


def bisect_near(predicate: Callable[[float], bool], centre: float, half_width: float,
                floor: float, ceiling: float,
                resolution: float = DEFAULT_RESOLUTION_DEG) -> Bracket:
    """:func:`bisect` (ends tested) in ``centre ± half_width``, moved once if the edge is
    outside it: up to ``ceiling`` when the top is still true, down to ``floor`` when the
    bottom is already false. For an expensive predicate whose edge is usually near a
    cheaper estimate (the ROS loop near the offline figure), but need not be.

    Parameters
    ----------
    predicate : callable
        ``predicate(value) -> bool``, true below its edge and false above it.
    centre, half_width : float
        The first bracket, ``half_width > 0``; it is clipped to ``[floor, ceiling]``.
    floor, ceiling : float
        Where the edge can be at all, ``floor < ceiling`` (e.g. 0 and just beyond the
        physical limit).
    resolution : float
        As :func:`bisect`.

    Returns
    -------
    Bracket
        Tests and history of both bisections; ``lo == hi`` with ``hi_tested`` false (or
        ``lo_tested`` false) when the edge is at or beyond ``ceiling`` (``floor``).

    Raises
    ------
    ValueError
        For a bracket that is not finite or empty, or a resolution <= 0.
    """
    floor, ceiling, resolution = _check_bracket(floor, ceiling, resolution)
    if not (math.isfinite(half_width) and half_width > 0 and math.isfinite(centre)):
        raise ValueError(f'the centre must be finite and half_width > 0, got {centre!r} and '
                         f'{half_width!r}')
    lo, hi = max(floor, centre - half_width), min(ceiling, centre + half_width)
    if hi - lo <= resolution:  # the first bracket is outside [floor, ceiling]
        lo, hi = floor, ceiling
    answers: dict[float, bool] = {}   # a value is asked once (the moved bracket's end)

    def ask(value: float) -> bool:
        if value not in answers:
            answers[value] = bool(predicate(value))
        return answers[value]

    found = bisect(ask, lo, hi, resolution, check_ends=True)
    if found.lo == found.hi and not found.hi_tested and hi < ceiling:
        found = bisect(ask, hi, ceiling, resolution, check_ends=True)
    elif found.lo == found.hi and not found.lo_tested and lo > floor:
        found = bisect(ask, floor, lo, resolution, check_ends=True)
    return Bracket(found.lo, found.hi, len(answers), found.lo_tested, found.hi_tested,
                   tuple(answers.items()))
