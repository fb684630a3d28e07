"""The filter node's estimator parameters: descriptions, ranges, configs (pure core, no ROS).

Every setting of :class:`rwbike_imu.complementary.FilterConfig` and of
:class:`rwbike_imu.kalman.KalmanConfig` is a parameter of the same name; a setting both
have (``adaptive_gain``, the adaptive weight's thresholds, ``gravity_m_s2``,
``initial_gyro_bias_rad_s``, the sample checks) is one parameter for both. Every change is
checked against both configs, so a value is refused with the core's reason whichever
estimator runs, and switching the ``estimator`` never meets a value it cannot take.
"""

from __future__ import annotations

import dataclasses
import math

from rwbike_imu.complementary import FilterConfig
from rwbike_imu.estimators import ESTIMATORS
from rwbike_imu.kalman import KalmanConfig

#: The filter node's default estimator: the Kalman filter halves the complementary filter's
#: excess MAE over ideal sensing offline (docs/estimation.md).
DEFAULT_ESTIMATOR = 'kalman'

ESTIMATOR_DESCRIPTION = (
    f'Tilt estimator, one of {", ".join(ESTIMATORS)}: kalman (tilt and gyro bias as states, '
    'the accelerometer corrected for the frame rotation; the default) or complementary '
    '(fixed-gain blend, start-up calibration at rest). Switched at run time from the next '
    'sample, going on from the current tilt and bias')

#: name -> (description, (lo, hi) or None for a bool, lower bound exclusive).
#: "complementary:" / "kalman:" says which estimator uses a setting; the others both do.
PARAMETERS = {
    'time_constant_s': ('complementary: crossover time constant between gyro and '
                        'accelerometer (s); the accelerometer weight per update is '
                        'dt / (tau + dt)', (0.0, 100.0), True),
    'adaptive_gain': ('Lower the accelerometer weight when |a| departs from g (1 within '
                      'adaptive_full_trust_g, 0 beyond adaptive_no_trust_g; kalman: |a| '
                      'corrected for the rotation)', None, False),
    'adaptive_full_trust_g': ('Accelerometer weight 1 while | |a| - g | is within this '
                              'fraction of g', (0.0, 1.0), False),
    'adaptive_no_trust_g': ('Accelerometer weight 0 from this | |a| - g | (fraction of g) '
                            'on; above adaptive_full_trust_g', (0.0, 1.0), True),
    'gravity_m_s2': ('g (m/s^2)', (0.0, 100.0), True),
    'calibration_duration_s': ('complementary: start-up calibration window at rest (s), '
                               'repeated until the robot is still; 0 = none, the first '
                               'sample passes straight through', (0.0, 60.0), False),
    'initial_gyro_bias_rad_s': ('Gyro x bias assumed until calibrated or learnt (rad/s); '
                                'setting it at run time replaces the bias estimate',
                                (-1.0, 1.0), False),
    'estimate_bias': ('complementary: track the gyro bias while the robot is at rest', None,
                      False),
    'bias_time_constant_s': ('complementary: time constant of the bias tracking (s)',
                             (0.0, 1000.0), True),
    'rest_gyro_threshold_rad_s': ('complementary: rest test: bias-corrected gyro below this '
                                  '(rad/s)', (0.0, 10.0), True),
    'rest_accel_threshold_m_s2': ('complementary: rest test: | |a| - g | below this (m/s^2)',
                                  (0.0, 50.0), True),
    'rest_duration_s': ('complementary: rest test must hold this long before the bias moves '
                        '(s)', (0.0, 60.0), False),
    'rest_tilt_drift_rad_s': ('complementary: calibration: the accelerometer tilt may drift '
                              'by at most this rate over a window (rad/s), else the robot '
                              'moved and the window is refused', (0.0, 10.0), True),
    'gyro_noise_rad_s_rthz': ('kalman: gyro white-noise density (rad/s/sqrt(Hz))',
                              (0.0, 1.0), True),
    'accel_noise_m_s2_rthz': ('kalman: accelerometer white-noise density (m/s^2/sqrt(Hz))',
                              (0.0, 10.0), True),
    'bias_drift_rad_s2_rthz': ('kalman: random walk of the gyro bias (rad/s^2/sqrt(Hz)); 0 '
                               'holds the bias once learnt', (0.0, 1.0), False),
    'initial_bias_std_rad_s': ('kalman: standard deviation of initial_gyro_bias_rad_s '
                               '(rad/s); setting it at run time restarts the bias estimate',
                               (0.0, 10.0), True),
    'initial_tilt_std_rad': ('kalman: standard deviation of the first tilt, taken from the '
                             'accelerometer (rad)', (0.0, math.pi), True),
    'calibrated_bias_std_rad_s': ('kalman: estimates are valid once the bias standard '
                                  'deviation is below this (rad/s)', (0.0, 1.0), True),
    'imu_height_m': ('kalman: height of the IMU above the ground line (m), for the rotation '
                     'correction of the accelerometer; 0 = none', (0.0, 10.0), False),
    'max_gap_s': ('A longer gap between stamps re-initialises the tilt (s)', (0.0, 10.0),
                  True),
    'max_accel_m_s2': ('Readings beyond this (per axis) are absurd and refused (m/s^2)',
                       (0.0, 10000.0), True),
    'max_gyro_rad_s': ('Readings beyond this (per axis) are absurd and refused (rad/s)',
                       (0.0, 1000.0), True),
    'stamp_reset_s': ('A stamp more than this before the previous sample is a restart of '
                      'time (looped replay): the filter resets and starts again from it (s); '
                      'a smaller step back is refused', (0.0, 3600.0), True),
}

_FIELDS = {'complementary': [f.name for f in dataclasses.fields(FilterConfig)],
           'kalman': [f.name for f in dataclasses.fields(KalmanConfig)]}
_DEFAULTS = {**dataclasses.asdict(KalmanConfig()), **dataclasses.asdict(FilterConfig())}


def default(name: str):
    """The default of estimator parameter ``name`` (the cores' defaults, equal where shared)."""
    return _DEFAULTS[name]


def config_fields(estimator: str) -> list[str]:
    """Names of the settings (parameters) estimator ``estimator`` uses."""
    return _FIELDS[estimator]


def estimator_config(estimator: str, values: dict):
    """The config of ``estimator`` from the node's parameter values.

    Raises
    ------
    ValueError
        A value the core refuses (its reason).
    """
    config_class = FilterConfig if estimator == 'complementary' else KalmanConfig
    return config_class(**{name: values[name] for name in _FIELDS[estimator]})


def check(values: dict) -> None:
    """Cross-parameter rule of the node: both estimators' configs must accept ``values``.

    Raises
    ------
    ValueError
        The first refusal, with the core's reason.
    """
    for estimator in _FIELDS:
        estimator_config(estimator, values)
