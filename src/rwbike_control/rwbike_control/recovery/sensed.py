"""The offline closed loop with IMU sensing: the lockstep loop's cores in one process (no ROS).

What the ROS loop does in lockstep with ``sensing:=imu``, composed from the same pure cores
the nodes wrap: the plant (:class:`rwbike_plant.plant_drivers.LockstepPlant` with its IMU and
encoder models and seeded noise), the complementary filter
(:class:`rwbike_imu.complementary.ComplementaryFilter`), and the controller's state
(filtered tilt and tilt rate, encoder wheel angle and speed, all stamped ``t_k``). The
strategy sees that estimate at each control instant; the plant holds its voltage over the
period. The defaults are those of the loop's params files (``config/plant.yaml``,
``config/imu_filter.yaml``) and of the plant node: the same seed gives the same noise as
a lockstep run of the nodes.

The supervisor is not in this loop (nothing in a clean lockstep run makes it act).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rwbike_imu.complementary import ComplementaryFilter, FilterConfig
from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant import sensors
from rwbike_plant.model import BikeParameters, check_positive, check_state
from rwbike_plant.plant_core import PlantCore, Samples
from rwbike_plant.plant_drivers import LockstepPlant

from ..strategies import Strategy

#: The loop's sensor set-up (config/plant.yaml, config/imu_filter.yaml, the plant node's
#: defaults): rates (Hz), IMU height (m), start time of a lockstep run (ns), and the
#: filter's time constant (s) without start-up calibration.
IMU_RATE_HZ = 200.0
ENCODER_RATE_HZ = 100.0
TRUTH_RATE_HZ = 100.0
IMU_HEIGHT_M = 0.25
START_NS = 1_000_000_000
FILTER_TIME_CONSTANT_S = 1.0


@dataclass(frozen=True)
class SensorSetup:
    """The IMU's bias and noise (the plant node's defaults), and the encoder's resolution.

    Attributes
    ----------
    gyro_bias_rad_s, gyro_noise_std_rad_s, accel_noise_std_m_s2 : float
    encoder_counts_per_rev : int
    filter_time_constant_s : float
        τ of the complementary filter (s).
    held_s : float
        The bike is held still at its initial state for this long before it is let go
        (a start with a hand on the bike): the filter sees the IMU at rest meanwhile,
        stamped before the run. 0 (today's loop): let go at once.
    calibration_s : float
        The filter's start-up calibration (``calibration_duration_s``); the loop's 0.
    """

    gyro_bias_rad_s: float = sensors.DEFAULT_GYRO_BIAS_RAD_S
    gyro_noise_std_rad_s: float = sensors.DEFAULT_GYRO_NOISE_STD_RAD_S
    accel_noise_std_m_s2: float = sensors.DEFAULT_ACCEL_NOISE_STD_M_S2
    encoder_counts_per_rev: int = sensors.DEFAULT_ENCODER_COUNTS_PER_REV
    filter_time_constant_s: float = FILTER_TIME_CONSTANT_S
    held_s: float = 0.0
    calibration_s: float = 0.0


@dataclass(frozen=True)
class SensedRun:
    """A closed-loop run with IMU sensing, sampled at the control instants.

    Attributes
    ----------
    t : numpy.ndarray, shape (K + 1,)
        Times from the start of the run (s): every control instant and the end.
    x : numpy.ndarray, shape (K + 1, 4)
        True state at ``t``.
    estimate : numpy.ndarray, shape (K, 4)
        What the strategy saw at each control instant.
    v_control : numpy.ndarray, shape (K,)
        The voltage applied over each period (V, saturated).
    failures : int
        Control instants at which the strategy reported a failure.
    """

    t: np.ndarray
    x: np.ndarray
    estimate: np.ndarray
    v_control: np.ndarray
    failures: int

    @property
    def tilt(self) -> np.ndarray:
        """True tilt (rad) at ``t``."""
        return self.x[:, 0]


def simulate_imu(strategy: Strategy, x0, duration_s: float, params: BikeParameters,
                 control_period_s: float = CONTROL_PERIOD_S, voltage_limit_v: float = 12.0,
                 noise_seed: int = 0, sensors_setup: SensorSetup | None = None,
                 physics_step_s: float = 0.001) -> SensedRun:
    """Run ``strategy`` on the plant ``params`` with IMU sensing, as the lockstep loop does.

    Parameters
    ----------
    strategy : Strategy
        Reset (no state, 0 V) before the run.
    x0 : array_like, shape (4,)
        Initial true state.
    duration_s : float
        Simulated time (s), > 0.
    params : BikeParameters
        The plant (the strategy keeps its own design model).
    control_period_s, voltage_limit_v, physics_step_s : float
        As the plant node's ``control_period_s``, ``supply_voltage_v``, ``physics_step_s``.
    noise_seed : int
        Seed of the IMU noise (the plant node's ``noise_seed``).
    sensors_setup : SensorSetup, optional
        Bias, noise, encoder and filter settings; the loop's defaults.

    Returns
    -------
    SensedRun
    """
    setup = SensorSetup() if sensors_setup is None else sensors_setup
    x0 = check_state(x0, 'x0')
    duration_s = check_positive(duration_s, 'duration_s')
    rng = np.random.default_rng(int(noise_seed))
    imu = sensors.ImuModel(IMU_HEIGHT_M, params.gravity_m_s2, setup.gyro_bias_rad_s,
                           setup.gyro_noise_std_rad_s, setup.accel_noise_std_m_s2, rng)
    encoder = sensors.EncoderModel(setup.encoder_counts_per_rev,
                                   nominal_period_s=1.0 / ENCODER_RATE_HZ)
    core = PlantCore(params, x0, START_NS, imu=imu, encoder=encoder,
                     rates_hz={'imu': IMU_RATE_HZ, 'encoder': ENCODER_RATE_HZ,
                               'truth': TRUTH_RATE_HZ},
                     physics_step_s=physics_step_s, voltage_limit_v=voltage_limit_v)
    plant = LockstepPlant(core, control_period_s, duration_s)
    estimator = ComplementaryFilter(FilterConfig(
        calibration_duration_s=setup.calibration_s,
        time_constant_s=setup.filter_time_constant_s, gravity_m_s2=params.gravity_m_s2))
    latest = {}
    # Held still: the IMU at rest at the initial tilt, before the run's first sample.
    period_ns = int(round(1e9 / IMU_RATE_HZ))
    held = int(round(setup.held_s * IMU_RATE_HZ))
    for k in range(held, 0, -1):
        sample = imu.sample(x0[0], 0.0, 0.0)
        estimator.update(START_NS - k * period_ns, sample.accel, sample.gyro)

    def take(samples: Samples) -> None:
        if samples.imu is not None:
            est = estimator.update(samples.stamp_ns, samples.imu.accel, samples.imu.gyro)
            latest['imu'] = (est.roll, est.roll_rate)
        if samples.encoder is not None:
            latest['wheel'] = (samples.encoder.angle, samples.encoder.speed)

    take(plant.start())
    strategy.reset(None, 0.0)
    times, states, estimates, volts = [0.0], [core.state], [], []
    failures = 0
    while not plant.finished:
        seen = np.array([*latest['imu'], *latest['wheel']], dtype=float)
        result = strategy.compute(seen)
        failures += 0 if result.success else 1
        voltage = min(voltage_limit_v, max(-voltage_limit_v, float(result.voltage)))
        for samples in plant.step(voltage):
            take(samples)
        estimates.append(seen)
        volts.append(voltage)
        times.append((core.t_ns - START_NS) * 1e-9)
        states.append(core.state)
    return SensedRun(t=np.array(times), x=np.array(states), estimate=np.array(estimates),
                     v_control=np.array(volts), failures=failures)


def estimation_error_deg(run: SensedRun) -> float:
    """Largest ``|estimated tilt - true tilt|`` at the control instants (°)."""
    if run.estimate.size == 0:
        return 0.0
    return math.degrees(float(np.max(np.abs(run.estimate[:, 0] - run.x[:-1, 0]))))
