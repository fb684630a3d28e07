"""The offline closed loop with the robot's sensing: IMU, encoder and a tilt estimator (no ROS).

:func:`rwbike_control.closed_loop.simulate` gives the strategy the true state (the paper's
assumption). This loop gives it what the controller node sees with ``sensing:=imu``: the
tilt and tilt rate of a tilt estimator (:mod:`rwbike_imu.estimators`) fed by the simulated
IMU (:class:`rwbike_plant.sensors.ImuModel`: noise, gyro bias, mount height), and the wheel
angle and speed of the encoder model — with the plant node's defaults. The timing is the
lockstep protocol's, through :class:`rwbike_plant.plant_drivers.LockstepPlant`: at each
control instant ``t_k`` every stream has a sample stamped ``t_k``; the estimator has seen
every IMU sample up to it; the command is held over ``[t_k, t_k + δ)``.

**The held start.** Before ``t = 0`` the bike is held still at ``x0`` for ``hold_s``
(default 1.5 s, as the plant node holds it until the controller is ready): the IMU
reports a bike at rest at tilt ``θ0`` (noise and bias included) and the estimator
calibrates on it; the strategy acts from ``t = 0``. The returned trajectory starts at
``t = 0`` like the ideal loop's, so the two compare sample for sample; the estimates keep
their times from ``−hold_s``.

With ``sensing='ideal'`` the same loop feeds the strategy the true state at ``t_k``; it then
reproduces :func:`rwbike_control.closed_loop.simulate` (the check that the plumbing is
right).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rwbike_imu.estimate import RejectedSampleError
from rwbike_imu.estimators import make_estimator
from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant import sensors
from rwbike_plant.model import BikeParameters
from rwbike_plant.plant_core import PlantCore, Samples, period_ns
from rwbike_plant.plant_drivers import LockstepPlant

from .closed_loop import Trajectory, prepare_run
from .criteria import DEFAULT_WINDOW_S, Criteria
from .sensing import check_sensing
from .strategies import Strategy

#: How long the bike is held at its initial state before the strategy acts (s).
DEFAULT_HOLD_S = 1.5


@dataclass(frozen=True)
class SensorSetup:
    """The simulated sensors, by default those of the plant node (``rwbike_plant sim``).

    Attributes
    ----------
    imu_height_m : float
        Height of the IMU above the ground line (m).
    gyro_bias_rad_s : float
        Constant bias of the gyro x axis (rad/s).
    gyro_noise_std_rad_s, accel_noise_std_m_s2 : float
        White noise per sample on each axis.
    imu_rate_hz, encoder_rate_hz : float
        Sample rates; each period must divide the control period.
    encoder_counts_per_rev : int
    noise_seed : int
        Seed of the sensor noise (the plant node's default 0).
    """

    imu_height_m: float = sensors.DEFAULT_IMU_HEIGHT_M
    gyro_bias_rad_s: float = sensors.DEFAULT_GYRO_BIAS_RAD_S
    gyro_noise_std_rad_s: float = sensors.DEFAULT_GYRO_NOISE_STD_RAD_S
    accel_noise_std_m_s2: float = sensors.DEFAULT_ACCEL_NOISE_STD_M_S2
    imu_rate_hz: float = sensors.DEFAULT_IMU_RATE_HZ
    encoder_rate_hz: float = sensors.DEFAULT_ENCODER_RATE_HZ
    encoder_counts_per_rev: int = sensors.DEFAULT_ENCODER_COUNTS_PER_REV
    noise_seed: int = 0


@dataclass(frozen=True)
class SensedRun:
    """A closed-loop run with sensing, and what the estimator made of it.

    Attributes
    ----------
    trajectory : Trajectory
        The true run from ``t = 0`` (release) at physics-step resolution.
    sensing : str
        ``'imu'`` or ``'ideal'``.
    estimator : str
        The estimator's name ('' with ideal sensing).
    t_estimate_s : numpy.ndarray, shape (N,)
        Times of the estimates (s from release; negative while held).
    tilt_estimate_rad, tilt_rate_estimate_rad_s : numpy.ndarray, shape (N,)
        The estimator's tilt and (bias-corrected) tilt rate.
    tilt_true_rad : numpy.ndarray, shape (N,)
        The true tilt at the same instants.
    gyro_bias_estimate_rad_s : numpy.ndarray, shape (N,)
        The bias the estimator subtracted (gyro x minus its tilt rate).
    accel_weight : numpy.ndarray, shape (N,)
        The accelerometer's adaptive weight at each estimate.
    calibrated : numpy.ndarray of bool, shape (N,)
        Whether the estimator called its estimate calibrated.
    rejected_samples : int
        IMU samples the estimator refused.
    hold_s : float
        How long the bike was held before release (s).
    """

    trajectory: Trajectory
    sensing: str
    estimator: str
    t_estimate_s: np.ndarray = field(repr=False)
    tilt_estimate_rad: np.ndarray = field(repr=False)
    tilt_rate_estimate_rad_s: np.ndarray = field(repr=False)
    tilt_true_rad: np.ndarray = field(repr=False)
    gyro_bias_estimate_rad_s: np.ndarray = field(repr=False)
    accel_weight: np.ndarray = field(repr=False)
    calibrated: np.ndarray = field(repr=False)
    rejected_samples: int = 0
    hold_s: float = 0.0

    def criteria(self, window_s: float = DEFAULT_WINDOW_S) -> Criteria:
        """The paper's criteria of the *true* tilt from release."""
        return self.trajectory.criteria(window_s)

    @property
    def tilt_error_rad(self) -> np.ndarray:
        """Estimate minus truth at each estimate (rad)."""
        return self.tilt_estimate_rad - self.tilt_true_rad

    def mean_tilt_error_rad(self, start_s: float, end_s: float) -> float:
        """Mean of the estimate's error over ``start_s ≤ t < end_s`` (s from release)."""
        inside = (self.t_estimate_s >= start_s) & (self.t_estimate_s < end_s)
        if not np.any(inside):
            raise ValueError(f'no estimate in [{start_s}, {end_s}) s (estimates span '
                             f'{self.t_estimate_s[0]} .. {self.t_estimate_s[-1]} s)')
        return float(np.mean(self.tilt_error_rad[inside]))


class _Recorder:
    """Collects the estimates and the truth of a run."""

    def __init__(self, t0_ns: int):
        self.t0_ns = t0_ns
        self.estimates: list[tuple] = []
        self.truth: dict[int, np.ndarray] = {}
        self.rejected = 0


def _feed(estimator, rec: _Recorder, stamp_ns: int, imu: sensors.ImuSample, true_tilt: float):
    try:
        est = estimator.update(stamp_ns, imu.accel, imu.gyro)
    except RejectedSampleError:
        rec.rejected += 1
        return
    rec.estimates.append(((stamp_ns - rec.t0_ns) * 1e-9, est.roll, est.roll_rate, true_tilt,
                          float(imu.gyro[0]) - est.roll_rate, est.accel_weight,
                          est.calibrated))


def simulate_sensed(strategy: Strategy | str, x0, sensing: str = 'imu',
                    estimator: str = 'kalman', estimator_settings: dict | None = None,
                    duration_s: float = 3.0, params: BikeParameters | None = None,
                    control_period_s: float = CONTROL_PERIOD_S, physics_step_s: float = 0.001,
                    voltage_limit_v: float = 12.0, sensor_setup: SensorSetup | None = None,
                    hold_s: float = DEFAULT_HOLD_S) -> SensedRun:
    """Run the closed loop of a strategy on the nonlinear plant through the robot's sensors.

    Parameters
    ----------
    strategy : Strategy or str
        As :func:`rwbike_control.closed_loop.simulate`; reset from ``x0`` before the run.
    x0 : array_like, shape (4,)
        The state the bike is held at and released from.
    sensing : {'imu', 'ideal'}
        The estimator's state or the true state.
    estimator : str
        A name of :data:`rwbike_imu.estimators.ESTIMATORS` (imu sensing).
    estimator_settings : dict, optional
        Settings of the estimator changed from its defaults (validated by it).
    duration_s, params, control_period_s, physics_step_s, voltage_limit_v
        As :func:`rwbike_control.closed_loop.simulate`.
    sensor_setup : SensorSetup, optional
        The sensors; the plant node's defaults when omitted.
    hold_s : float, optional
        How long the bike is held at ``x0`` before release (s), ≥ 0; rounded to whole IMU
        periods. Imu sensing only (the strategy does not act while the bike is held).

    Returns
    -------
    SensedRun

    Raises
    ------
    ValueError
        Anything :func:`rwbike_control.closed_loop.simulate` refuses, an unknown sensing or
        estimator, a bad estimator setting or sensor value, a sensor period that does not
        divide the control period, a negative ``hold_s``, or an estimator that never gives
        an estimate.
    """
    sensing = check_sensing(sensing)
    run = prepare_run(strategy, x0, duration_s, params, control_period_s, physics_step_s,
                      voltage_limit_v)
    if isinstance(hold_s, bool) or not (isinstance(hold_s, (int, float))
                                        and math.isfinite(hold_s) and hold_s >= 0):
        raise ValueError(f'hold_s must be a finite number >= 0, got {hold_s!r}')
    setup = sensor_setup or SensorSetup()
    filt = make_estimator(estimator, **(estimator_settings or {})) if sensing == 'imu' else None
    rng = np.random.default_rng(setup.noise_seed)
    imu = sensors.ImuModel(setup.imu_height_m, run.plant.gravity_m_s2, setup.gyro_bias_rad_s,
                           setup.gyro_noise_std_rad_s, setup.accel_noise_std_m_s2, rng)
    encoder = sensors.EncoderModel(setup.encoder_counts_per_rev,
                                   nominal_period_s=1.0 / setup.encoder_rate_hz)
    x0 = run.x0
    imu_period_ns = period_ns(setup.imu_rate_hz, 'imu_rate_hz')
    step_ns = int(round(run.physics_step_s * 1e9))
    if imu_period_ns % step_ns:
        raise ValueError(f'the IMU period ({imu_period_ns} ns at imu_rate_hz '
                         f'{setup.imu_rate_hz:g}) must be a whole number of physics steps '
                         f'({step_ns} ns): the truth is compared at every IMU sample')
    t0_ns = int(round(hold_s * 1e9 / imu_period_ns)) * imu_period_ns if filt else 0
    rec = _Recorder(t0_ns)
    for stamp in range(0, t0_ns, imu_period_ns):   # held: a bike at rest at x0
        _feed(filt, rec, stamp, imu.sample(float(x0[0]), 0.0, 0.0), float(x0[0]))

    core = PlantCore(run.plant, x0, t0_ns, imu=imu, encoder=encoder,
                     rates_hz={'imu': setup.imu_rate_hz, 'encoder': setup.encoder_rate_hz,
                               'truth': 1.0 / run.physics_step_s},
                     physics_step_s=run.physics_step_s, voltage_limit_v=run.voltage_limit_v)
    plant = LockstepPlant(core, run.control_period_s)
    n_ticks = -(-run.n_steps // run.steps_per_tick)
    strategy = run.strategy
    strategy.reset(x0, 0.0)
    latest = {}

    def take(batch: list[Samples]) -> None:
        for s in batch:
            if s.truth is not None:
                rec.truth[s.stamp_ns] = s.truth
            if s.encoder is not None:
                latest['encoder'] = s.encoder
            if s.imu is not None and filt is not None:
                _feed(filt, rec, s.stamp_ns, s.imu, float(rec.truth[s.stamp_ns][0]))

    take([plant.start()])
    ticks = []
    for _ in range(n_ticks):
        if filt is None:
            state = rec.truth[plant.t_k_ns]
        else:
            if not rec.estimates:
                raise ValueError(f'the {estimator} estimator gave no estimate by '
                                 f't = {(plant.t_k_ns - t0_ns) * 1e-9:g} s')
            _, tilt, tilt_rate, *_ = rec.estimates[-1]
            enc = latest['encoder']
            state = np.array([tilt, tilt_rate, enc.angle, enc.speed])
        result = strategy.compute(state)
        voltage = min(run.voltage_limit_v, max(-run.voltage_limit_v, float(result.voltage)))
        ticks.append((plant.t_k_ns, voltage, result))
        take(plant.step(voltage))
    return _result(run, sensing, estimator if filt else '', rec, ticks, t0_ns)


def _result(run, sensing: str, estimator: str, rec: _Recorder, ticks: list,
            t0_ns: int) -> SensedRun:
    step_ns = int(round(run.physics_step_s * 1e9))
    xs = np.array([rec.truth[t0_ns + i * step_ns] for i in range(run.n_steps + 1)])
    t = np.arange(run.n_steps + 1) * run.physics_step_s
    v_control = np.array([v for _, v, _ in ticks])
    # The command held from each sample on; the last sample repeats the last command.
    tick_index = np.minimum(np.arange(run.n_steps + 1) // run.steps_per_tick, len(ticks) - 1)
    results = [r for _, _, r in ticks]
    trajectory = Trajectory(
        t=t, x=xs, voltage=v_control[tick_index],
        t_control=np.array([(k - t0_ns) * 1e-9 for k, _, _ in ticks]), v_control=v_control,
        solve_time_s=np.array([r.solve_time_s for r in results]),
        success=np.array([bool(r.success) for r in results], dtype=bool),
        status=tuple(r.status for r in results),
        iterations=np.array([int(r.iterations) for r in results], dtype=int),
        strategy=run.strategy.name or type(run.strategy).__name__,
        disturbance_torque=np.zeros(run.n_steps + 1))
    est = np.array(rec.estimates, dtype=float).reshape(-1, 7)
    return SensedRun(
        trajectory=trajectory, sensing=sensing, estimator=estimator,
        t_estimate_s=est[:, 0], tilt_estimate_rad=est[:, 1], tilt_rate_estimate_rad_s=est[:, 2],
        tilt_true_rad=est[:, 3], gyro_bias_estimate_rad_s=est[:, 4], accel_weight=est[:, 5],
        calibrated=est[:, 6].astype(bool), rejected_samples=rec.rejected,
        hold_s=t0_ns * 1e-9)
