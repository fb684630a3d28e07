"""The tilt estimators by name, for a node parameter, the offline loop and the CLI (pure core).

- ``complementary``: :class:`rwbike_imu.complementary.ComplementaryFilter` (fixed-gain blend,
  start-up calibration at rest, bias tracking at rest).
- ``kalman``: :class:`rwbike_imu.kalman.TiltKalmanFilter` (tilt and gyro bias as states,
  the accelerometer corrected for the frame's rotation).

Both take raw samples through ``update(stamp_ns, accel, gyro)`` and return an
:class:`rwbike_imu.complementary.Estimate` (``roll``, ``roll_rate``, ``calibrated``,
``accel_weight``), refusing bad samples with a
:class:`rwbike_imu.complementary.RejectedSampleError`. :func:`switch_estimator` replaces one
by another while it runs (the filter node's ``estimator`` parameter): the new one goes on
from the old one's tilt, bias and last stamp, so the output does not jump, and keeps its
counts. :func:`estimator_status` is what the node reports of either on ``/diagnostics``.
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


def estimator_name(estimator) -> str:
    """The name (:data:`ESTIMATORS`) of an estimator object."""
    return next(name for name, (cls, _) in _CLASSES.items() if type(estimator) is cls)


def switch_estimator(old, name: str, config=None):
    """Estimator ``name`` going on from ``old``: its tilt, bias, last stamp and counts.

    Parameters
    ----------
    old : ComplementaryFilter or TiltKalmanFilter
        The estimator in use (left as it is).
    name : str
        One of :data:`ESTIMATORS` (``old``'s own name gives a copy of it going on).
    config : FilterConfig or KalmanConfig, optional
        The new estimator's settings (default: its defaults).

    Returns
    -------
    ComplementaryFilter or TiltKalmanFilter
        A valid estimate stays valid: the Kalman filter takes its steady-state covariance,
        the complementary filter skips its calibration (``handed_over``); one not yet valid
        goes on learning the bias (a calibration window, or the initial covariance).

    Raises
    ------
    ValueError
        An unknown name, or a config of the other estimator.
    """
    cls, config_cls = _CLASSES[check_estimator(name)]
    config = config_cls() if config is None else config
    if not isinstance(config, config_cls):
        raise ValueError(f'the {name} estimator takes a {config_cls.__name__}, got '
                         f'{type(config).__name__}')
    new = cls(config)
    new.take_over(old.handover())
    new.accepted, new.reinitialisations, new.resets = (old.accepted, old.reinitialisations,
                                                        old.resets)
    new.rejected.update(old.rejected)
    new.last_rejection = old.last_rejection
    return new


def estimator_status(estimator) -> dict:
    """What an estimator reports on ``/diagnostics``: ``{key: value}``, units in the keys.

    Both: ``estimator``, ``calibrated``, ``calibration`` (the Kalman filter: ``running``
    until the bias's standard deviation is below ``calibrated_bias_std_rad_s``, then
    ``done``), ``gyro_bias_x_rad_s``, ``accel_weight``, ``roll_rad``. The complementary
    filter adds its other bias axes, its calibration's statistics and ``at_rest``; the Kalman
    filter the standard deviations ``gyro_bias_std_rad_s`` and ``roll_std_rad``.
    """
    f = estimator
    values = {'estimator': estimator_name(f), 'calibrated': f.calibrated,
              'gyro_bias_x_rad_s': f.gyro_bias_rad_s, 'accel_weight': f.accel_weight,
              'roll_rad': f.roll if f.roll is not None else float('nan')}
    if isinstance(f, TiltKalmanFilter):
        values.update({'calibration': ('pending' if not f.initialised else
                                       'done' if f.calibrated else 'running'),
                       'gyro_bias_std_rad_s': f.bias_std_rad_s,
                       'roll_std_rad': f.roll_std_rad})
        return values
    cal, bias = f.calibration, f.gyro_bias
    values.update({
        'gyro_bias_y_rad_s': float(bias[1]), 'gyro_bias_z_rad_s': float(bias[2]),
        'calibration': cal.state, 'calibration_samples': cal.samples,
        'calibration_windows': cal.windows, 'calibration_refusals': cal.refusals,
        'calibration_last_refusal': cal.last_refusal,
        'calibration_gyro_std_rad_s': cal.gyro_std_rad_s,
        'calibration_tilt_drift_rad_s': cal.tilt_drift_rad_s, 'at_rest': f.at_rest})
    return values
