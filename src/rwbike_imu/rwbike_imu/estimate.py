"""What every tilt estimator of ``rwbike_imu`` shares (pure core, no ROS).

The reasons a raw sample is refused and the error that says so, the estimate returned for
an accepted sample, the state one estimator hands to the one replacing it at run time
(:mod:`rwbike_imu.estimators`), and the accelerometer's adaptive weight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: The adaptive weight is 1 below this fraction of g of magnitude error, 0 above the next.
ADAPTIVE_FULL_TRUST = 0.1
ADAPTIVE_NO_TRUST = 0.2
#: Initialising needs an accelerometer magnitude within this fraction of g.
INIT_ACCEL_TOLERANCE = 0.5

#: Reasons a sample can be refused (the keys of an estimator's ``rejected`` counts).
REJECT_REASONS = ('non_finite', 'out_of_range', 'stamp_not_increasing', 'accel_unusable')


class RejectedSampleError(ValueError):
    """A sample an estimator refused; ``reason`` is one of :data:`REJECT_REASONS`."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Estimate:
    """An estimator's output for one accepted sample."""

    stamp_ns: int
    roll: float          #: tilt θ (rad), in (−π, π]
    roll_rate: float     #: bias-corrected gyro x (rad/s)
    calibrated: bool     #: False while calibrating or learning the bias: not yet valid
    accel_weight: float  #: the adaptive weight w used for this update (0..1)


@dataclass(frozen=True)
class Handover:
    """An estimator's state, for the estimator that replaces it at run time."""

    stamp_ns: int | None          #: last accepted sample (None before any)
    roll: float | None            #: tilt estimate (rad), None before any sample
    gyro_bias_rad_s: float        #: gyro x bias estimate (rad/s)
    gyro_x_rad_s: float | None    #: the last gyro x reading (rad/s)
    calibrated: bool              #: its estimate was valid


def adaptive_weight(accel_norm: float, gravity_m_s2: float,
                    full_trust: float = ADAPTIVE_FULL_TRUST,
                    no_trust: float = ADAPTIVE_NO_TRUST) -> float:
    """Weight of the accelerometer for a reading of magnitude ``accel_norm``, in [0, 1].

    Parameters
    ----------
    accel_norm : float
        ``|a|`` (m/s²).
    gravity_m_s2 : float
        g (m/s²), > 0.
    full_trust, no_trust : float, optional
        ``| |a| − g |`` as a fraction of g up to which the weight is 1, and from which it is
        0 (linear in between); ``0 ≤ full_trust < no_trust``. Defaults 0.1 and 0.2.
    """
    err = abs(accel_norm - gravity_m_s2) / gravity_m_s2
    if err <= full_trust:
        return 1.0
    if err >= no_trust:
        return 0.0
    return (no_trust - err) / (no_trust - full_trust)


def check_adaptive_thresholds(full_trust, no_trust) -> None:
    """ValueError naming the values unless ``0 ≤ full_trust < no_trust ≤ 1`` (in g)."""
    if not (all(_is_number(v) and math.isfinite(v) for v in (full_trust, no_trust))
            and 0 <= full_trust < no_trust <= 1):
        raise ValueError(f'adaptive thresholds must satisfy 0 <= adaptive_full_trust_g < '
                         f'adaptive_no_trust_g <= 1 (in g), got {full_trust!r} and '
                         f'{no_trust!r}')


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to (−π, π]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)
