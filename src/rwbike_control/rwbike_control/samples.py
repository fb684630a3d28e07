"""Why the controller refuses a sample: the one vocabulary of reasons, and the value checks.

A pure core (no ROS). Every refused sample of the controller is counted under one of the
``REASON_*`` words below — by the supervisor as ``input_rejected:<source>:<reason>`` and,
in the coarser :data:`KIND_OF_REASON` (unusable values, the wrong frame, out of order), as
the controller's ``rejected_<kind>`` diagnostics (``docs/nodes.md``, "The supervisor").
The checks of the numbers themselves (finite, plausible for this robot's sensors) are here
too; the checks of the stamps are the supervisor's
(:meth:`rwbike_control.supervisor.Supervisor.input_sample`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from .sensing import IMU, WHEEL, WIDTH

REASON_DECODE = 'decode'                    # the message could not be converted
REASON_NON_FINITE = 'non_finite'            # NaN or Inf in a value
REASON_OUT_OF_RANGE = 'out_of_range'        # a value no sensor of this robot can produce
REASON_INVALID = 'invalid'                  # refused without a more precise reason
REASON_FRAME = 'frame'                      # an IMU sample not in the expected frame
REASON_STAMP_NOT_FINITE = 'stamp_not_finite'
REASON_STAMP_OUT_OF_RANGE = 'stamp_out_of_range'   # negative, or beyond builtin_interfaces/Time
REASON_STAMP_REPEATED = 'stamp_repeated'    # the same stamp as the last accepted sample
REASON_STAMP_BACKWARDS = 'stamp_backwards'  # older than the last accepted sample

#: The coarse kinds of refusal (``rejected_<kind>`` in the controller's diagnostics).
KIND_INVALID = 'invalid'       # the values are unusable (or so is the stamp)
KIND_FRAME = 'frame'           # the wrong frame
KIND_OLD_STAMP = 'old_stamp'   # out of order
REJECTION_KINDS = (KIND_INVALID, KIND_FRAME, KIND_OLD_STAMP)
#: Every reason and its kind: the one table of the vocabulary.
KIND_OF_REASON = {
    REASON_DECODE: KIND_INVALID, REASON_NON_FINITE: KIND_INVALID,
    REASON_OUT_OF_RANGE: KIND_INVALID, REASON_INVALID: KIND_INVALID,
    REASON_STAMP_NOT_FINITE: KIND_INVALID, REASON_STAMP_OUT_OF_RANGE: KIND_INVALID,
    REASON_FRAME: KIND_FRAME,
    REASON_STAMP_REPEATED: KIND_OLD_STAMP, REASON_STAMP_BACKWARDS: KIND_OLD_STAMP,
}
REASONS = tuple(KIND_OF_REASON)

# Plausibility limits: beyond these a value is a glitch, not a measurement.
#: Accelerometer: ±16 g, the largest range of common MEMS IMUs (m/s²).
ACCEL_LIMIT_MPS2 = 16 * 9.80665
#: Gyro and tilt rate: ±2000 °/s, the largest common gyro range (rad/s).
RATE_LIMIT_RAD_S = math.radians(2000.0)
#: Tilt: an angle beyond ±π is not an angle (rad).
TILT_LIMIT_RAD = math.pi
#: Wheel speed: about 20× the motor's no-load speed at 12 V (≈ 21 rad/s) (rad/s).
WHEEL_SPEED_LIMIT_RAD_S = 500.0

#: Times are within ``[0, 2**31)`` s: ``builtin_interfaces/Time.sec`` is an int32.
MAX_TIME_S = float(2 ** 31)


def sample_problem(values: Mapping[str, object], limits: Mapping[str, float]
                   ) -> tuple[str, str]:
    """Check named values for finiteness and plausibility.

    Parameters
    ----------
    values : mapping of str to float or array_like
        E.g. ``{'linear_acceleration': accel, 'angular_velocity': gyro}``.
    limits : mapping of str to float
        Largest allowed absolute value per name; a name without a limit is only checked
        for finiteness.

    Returns
    -------
    (reason, detail) : tuple of str
        ``('', '')`` when every value is fine, else :data:`REASON_NON_FINITE` or
        :data:`REASON_OUT_OF_RANGE` and a sentence naming the value and what is allowed.
    """
    for name, value in values.items():
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return REASON_NON_FINITE, f'{name} is not a number: {value!r}'
        if not np.all(np.isfinite(arr)):
            return REASON_NON_FINITE, f'{name} is not finite: {arr.tolist()}'
        limit = limits.get(name)
        if limit is not None and arr.size and float(np.max(np.abs(arr))) > limit:
            return REASON_OUT_OF_RANGE, (f'{name} = {arr.tolist()} is beyond ±{limit:g}, '
                                         f'which no sensor of this robot produces')
    return '', ''


def state_problem(state) -> tuple[str, str]:
    """:func:`sample_problem` for a state ``[tilt, tilt_rate, wheel_angle, wheel_speed]``.

    The wheel angle is only checked for finiteness (it accumulates without bound).
    """
    arr = np.asarray(state, dtype=float).reshape(-1)
    if arr.shape != (4,):
        return REASON_DECODE, f'state must have 4 entries, got {arr.size}'
    return sample_problem(
        {'tilt': arr[0], 'tilt_rate': arr[1], 'wheel_angle': arr[2], 'wheel_speed': arr[3]},
        {'tilt': TILT_LIMIT_RAD, 'tilt_rate': RATE_LIMIT_RAD_S,
         'wheel_speed': WHEEL_SPEED_LIMIT_RAD_S})


def imu_raw_problem(accel, gyro) -> tuple[str, str]:
    """:func:`sample_problem` for a raw IMU sample (accelerometer m/s², gyro rad/s)."""
    return sample_problem({'linear_acceleration': accel, 'angular_velocity': gyro},
                          {'linear_acceleration': ACCEL_LIMIT_MPS2,
                           'angular_velocity': RATE_LIMIT_RAD_S})


def values_problem(source: str, values) -> tuple[str, str]:
    """(reason, detail) for the decoded numbers of a sample of ``source``; ('', '') if usable.

    Parameters
    ----------
    source : {'imu', 'wheel', 'true_state'}
    values : sequence of float
        Tilt and tilt rate (``imu``), wheel angle and speed (``wheel``), or the state.

    Returns
    -------
    (reason, detail) : tuple of str
        :data:`REASON_DECODE` for the wrong number of values, else as
        :func:`sample_problem`.
    """
    if len(values) != WIDTH[source]:
        return REASON_DECODE, f'has {len(values)} values, expected {WIDTH[source]}'
    if source == IMU:
        return sample_problem({'tilt': values[0], 'tilt_rate': values[1]},
                              {'tilt': TILT_LIMIT_RAD, 'tilt_rate': RATE_LIMIT_RAD_S})
    if source == WHEEL:
        return sample_problem({'wheel_angle': values[0], 'wheel_speed': values[1]},
                              {'wheel_speed': WHEEL_SPEED_LIMIT_RAD_S})
    return state_problem(values)
