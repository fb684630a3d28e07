"""The paper's performance criteria (Section 4.4, Tables 2 and 3), defined once.

The paper names three criteria for the controlled variable (the tilt θ) without formulas:
mean absolute error, absolute maximum overshoot and the settling time "using a band of ±2 %
of the total change". The definitions below are the ones this project uses everywhere (the
CLI, the bag analysis, the tests); with the discrete LQR from 1°, 1 ms samples over 3 s,
they give 0.00168 rad, 0.0041 rad and 1.422 s against the paper's 0.0017, 0.0043 and 1.42.
No ROS dependency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Window of the mean absolute error by default (s): the paper's figures span 3 s.
DEFAULT_WINDOW_S = 3.0
#: Settling band by default: ±2 % of the total change.
DEFAULT_BAND = 0.02
#: A deviation no larger than this fraction of the run's largest deviation counts as a
#: start *at* the reference (for the side of the start and the size of the change): far
#: inside any settling band, and too small for its sign to mean anything.
AT_REFERENCE_FRACTION = 1e-9


def _check_signal(t, y) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float).reshape(-1)
    y = np.asarray(y, dtype=float).reshape(-1)
    if t.size == 0 or y.size == 0:
        raise ValueError('the signal is empty: t and y need at least one sample')
    if t.size != y.size:
        raise ValueError(f't and y must have the same length, got {t.size} and {y.size}')
    if not np.all(np.isfinite(t)):
        raise ValueError(f't must be finite; sample {int(np.argmin(np.isfinite(t)))} is '
                         f'{t[~np.isfinite(t)][0]}')
    if not np.all(np.isfinite(y)):
        raise ValueError(f'y must be finite; sample {int(np.argmin(np.isfinite(y)))} is '
                         f'{y[~np.isfinite(y)][0]}')
    if t.size > 1 and not np.all(np.diff(t) > 0):
        i = int(np.argmin(np.diff(t) > 0))
        raise ValueError(f't must be strictly increasing; t[{i}]={t[i]} is followed by '
                         f't[{i + 1}]={t[i + 1]}')
    return t, y


def _check_reference(reference: float) -> float:
    try:
        ref = float(reference)
    except (TypeError, ValueError):
        raise ValueError(f'reference must be a number, got {reference!r}') from None
    if not math.isfinite(ref):
        raise ValueError(f'reference must be finite, got {reference!r}')
    return ref


def _off_reference(deviation: np.ndarray) -> np.ndarray:
    """Which samples are away from the reference (``deviation = y - reference``).

    A deviation is *at* the reference when it is no larger than :data:`AT_REFERENCE_FRACTION`
    of the largest one of the run: 0 and −0 always, a subnormal or rounding noise in any run
    of a sensible size. Being relative to the run, the rule gives the same answer for the
    signal scaled (as long as the scaled values stay normal floats).
    """
    magnitude = np.abs(deviation)
    return magnitude > AT_REFERENCE_FRACTION * np.max(magnitude)


def _initial_side(y: np.ndarray, ref: float) -> float:
    """The side of the start: the sign of the first deviation away from the reference.

    That is the sign of ``y[0] - ref`` unless the run starts at the reference (then the
    first excursion, e.g. a push, sets it); 0 for a signal that never leaves the reference.
    """
    deviation = y - ref
    away = np.flatnonzero(_off_reference(deviation))
    return 0.0 if away.size == 0 else float(np.sign(deviation[away[0]]))


def mean_absolute_error(t, y, window_s: float = DEFAULT_WINDOW_S,
                        reference: float = 0.0) -> float:
    """Mean absolute error of ``y`` against ``reference`` over the first ``window_s``.

    MAE = mean of ``|y_i - reference|`` over the samples with ``0 ≤ t_i ≤ window_s``: a plain
    sample mean (not a time integral), so the samples should be uniform in time. Times are
    measured from the start of the run (``t = 0`` at the initial state). Like the exact mean,
    the result is never below the smallest nor above the largest ``|y_i - reference|``.

    Parameters
    ----------
    t : array_like
        Sample times (s), strictly increasing.
    y : array_like
        Controlled variable (the tilt, rad), same length as ``t``.
    window_s : float, optional
        End of the window (s), > 0. Default 3 s, the span of the paper's figures.
    reference : float, optional
        Set point (rad), default 0 (upright).

    Returns
    -------
    float
        The MAE in the unit of ``y``.

    Raises
    ------
    ValueError
        Empty or unequal-length input, non-finite values, non-increasing ``t``, a window
        ≤ 0, or no sample inside the window.
    """
    t, y = _check_signal(t, y)
    ref = _check_reference(reference)
    try:
        window = float(window_s)
    except (TypeError, ValueError):
        raise ValueError(f'window_s must be a number > 0, got {window_s!r}') from None
    if not math.isfinite(window) or window <= 0:
        raise ValueError(f'window_s must be a finite number > 0, got {window_s!r}')
    inside = (t >= 0.0) & (t <= window + 1e-9)
    if not np.any(inside):
        raise ValueError(f'no sample with 0 <= t <= {window} s (t spans {t[0]} .. {t[-1]} s)')
    error = np.abs(y[inside] - ref)
    # The rounded sum can put the mean an ulp outside the samples (three samples of 0.2
    # give 0.20000000000000004); the exact mean is inside, so clipping only brings it closer.
    return float(np.clip(np.mean(error), np.min(error), np.max(error)))


def max_overshoot(t, y, reference: float = 0.0) -> float:
    """Absolute maximum overshoot: the largest excursion past the reference.

    Only the side opposite to the initial deviation counts: for a run that starts at
    ``y(0) > reference`` it is ``max(reference - y)``, for ``y(0) < reference`` it is
    ``max(y - reference)``, and 0 when ``y`` never crosses the reference. The whole signal
    counts.

    A run that starts *at* the reference (a push from rest) has no side of its own: its
    initial side is that of its first excursion, and the overshoot is the swing back past
    the reference. A start counts as at the reference when ``|y(0) − reference|`` is at
    most :data:`AT_REFERENCE_FRACTION` (1e-9) of the run's largest deviation: 0 and −0,
    a subnormal, the rounding noise of a bike at rest. Its sign is then meaningless (scaling
    the signal can turn a subnormal into −0, and a start of +1e-12 rad before a push to
    −0.05 rad would make the push itself the "overshoot"), and it is far inside any band
    the criteria use. Being relative, the rule makes the overshoot scale with the signal
    and change sign with it. A signal that never leaves the reference has overshoot 0.

    Parameters
    ----------
    t : array_like
        Sample times (s), strictly increasing (checked, for consistency with the others).
    y : array_like
        Controlled variable (rad).
    reference : float, optional
        Set point, default 0.

    Returns
    -------
    float
        The overshoot, ≥ 0, in the unit of ``y``.

    Raises
    ------
    ValueError
        Empty or unequal-length input, non-finite values, non-increasing ``t``.
    """
    _, y = _check_signal(t, y)
    ref = _check_reference(reference)
    side = _initial_side(y, ref)
    if side == 0.0:
        return 0.0
    return float(max(0.0, np.max(-side * (y - ref))))


def settling_time(t, y, band: float = DEFAULT_BAND, reference: float = 0.0) -> float:
    """Settling time: when ``y`` enters, for good, a band around the reference.

    The band is ``±band·|y(0) − reference|`` (±2 % of the total change by default, the
    change being from the initial value to the reference). The settling time is the time of
    the first sample from which on every sample satisfies ``|y − reference| ≤`` that band
    (sample resolution, no interpolation), measured from ``t = 0``. It is ``t[0]`` when the
    signal never leaves the band, and ``math.inf`` when the last sample is still outside it
    (the signal does not settle within the data). When the run starts at the reference
    (``|y(0) − reference|`` at most :data:`AT_REFERENCE_FRACTION` of the largest deviation,
    as for :func:`max_overshoot`), there is no initial change to take 2 % of: the band is
    taken relative to the largest deviation ``max|y − reference|`` instead. A signal that
    never leaves the reference settles at ``t[0]``.

    Parameters
    ----------
    t : array_like
        Sample times (s), strictly increasing.
    y : array_like
        Controlled variable (rad).
    band : float, optional
        Relative half-width of the band, > 0 and < 1 (default 0.02).
    reference : float, optional
        Set point, default 0.

    Returns
    -------
    float
        Settling time (s), or ``inf`` if not settled within the data.

    Raises
    ------
    ValueError
        Empty or unequal-length input, non-finite values, non-increasing ``t``, a band
        outside (0, 1).
    """
    t, y = _check_signal(t, y)
    ref = _check_reference(reference)
    try:
        band = float(band)
    except (TypeError, ValueError):
        raise ValueError(f'band must be a number in (0, 1), got {band!r}') from None
    if not (0.0 < band < 1.0):
        raise ValueError(f'band must be in (0, 1) (a fraction of the total change), got {band}')
    deviation = np.abs(y - ref)
    if deviation.max() == 0.0:
        return float(t[0])
    scale = deviation[0] if _off_reference(deviation)[0] else deviation.max()
    outside = np.flatnonzero(deviation > band * scale)
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    if last == t.size - 1:
        return math.inf
    return float(t[last + 1])


@dataclass(frozen=True)
class Criteria:
    """The paper's three criteria for one run (Tables 2 and 3).

    Attributes
    ----------
    mae_rad : float
        Mean absolute error of the tilt over the window (rad), :func:`mean_absolute_error`.
    max_overshoot_rad : float
        Absolute maximum overshoot of the tilt (rad), :func:`max_overshoot`.
    settling_time_s : float
        Settling time into ±2 % of the initial tilt (s), :func:`settling_time`; ``inf`` when
        the run does not settle within the data.
    """

    mae_rad: float
    max_overshoot_rad: float
    settling_time_s: float

    def as_dict(self) -> dict:
        """The criteria as a plain dict (for JSON output)."""
        return {'mae_rad': self.mae_rad, 'max_overshoot_rad': self.max_overshoot_rad,
                'settling_time_s': self.settling_time_s}


def evaluate(t, tilt, window_s: float = DEFAULT_WINDOW_S, band: float = DEFAULT_BAND,
             reference: float = 0.0) -> Criteria:
    """Compute all three criteria of a tilt trajectory.

    Parameters
    ----------
    t : array_like
        Sample times (s) from the start of the run, strictly increasing, uniform for the MAE.
    tilt : array_like
        Tilt θ (rad).
    window_s : float, optional
        Window of the MAE (s), default 3 s. Overshoot and settling time use all samples.
    band : float, optional
        Settling band as a fraction of the total change, default 0.02.
    reference : float, optional
        Set point (rad), default 0.

    Returns
    -------
    Criteria

    Raises
    ------
    ValueError
        As the three functions.
    """
    return Criteria(
        mae_rad=mean_absolute_error(t, tilt, window_s, reference),
        max_overshoot_rad=max_overshoot(t, tilt, reference),
        settling_time_s=settling_time(t, tilt, band, reference),
    )
