"""The tilt estimators by name, for a node parameter, the offline loop and the CLI (pure core).

- ``complementary``: :class:`rwbike_imu.complementary.ComplementaryFilter` (fixed-gain blend,
  start-up calibration at rest, bias tracking at rest).
- ``kalman``: :class:`rwbike_imu.kalman.TiltKalmanFilter` (tilt and gyro bias as states,
  the accelerometer corrected for the frame's rotation).

Both take raw samples through ``update(stamp_ns, accel, gyro)`` and return an
:class:`rwbike_imu.complementary.Estimate` (``roll``, ``roll_rate``, ``calibrated``,
``accel_weight``), refusing bad samples with a
:class:`rwbike_imu.complementary.RejectedSampleError`.
"""

from __future__ import annotations

from rwbike_imu.complementary import ComplementaryFilter, FilterConfig
from rwbike_imu.kalman import KalmanConfig, TiltKalmanFilter

#: Names accepted by :func:`make_estimator`.
ESTIMATORS = ('complementary', 'kalman')

_CLASSES = {
    'complementary': (ComplementaryFilter, FilterConfig),
    'kalman': (TiltKalmanFilter, KalmanConfig),
}


def check_estimator(name: str) -> str:
    """Return ``name`` if it is one of :data:`ESTIMATORS`; ValueError naming them otherwise."""
    if name not in _CLASSES:
        raise ValueError(f'unknown estimator {name!r}; allowed: {list(ESTIMATORS)}')
    return name


def estimator_config(name: str, **settings):
    """The settings object of estimator ``name`` with ``settings`` changed from its defaults.

    Raises
    ------
    ValueError
        An unknown estimator, an unknown setting, or a value out of range (the reason is
        named).
    """
    return _CLASSES[check_estimator(name)][1]().replace(**settings)


def make_estimator(name: str, **settings):
    """Build estimator ``name`` (:data:`ESTIMATORS`) with ``settings`` changed from its defaults.

    Raises
    ------
    ValueError
        As :func:`estimator_config`.
    """
    cls = _CLASSES[check_estimator(name)][0]
    return cls(estimator_config(name, **settings))
