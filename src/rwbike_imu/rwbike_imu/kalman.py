"""Tilt and gyro bias estimated together: a Kalman filter on the IMU alone (pure core).

Two errors of :class:`rwbike_imu.complementary.ComplementaryFilter` on the balancing bike
(issue 13) are removed here:

- **The gyro bias is a state.** The filter estimates ``x = [θ, b]`` (tilt, gyro x bias)
  from the gyro (the input: ``θ̇ = ω_x − b``) and the accelerometer's tilt (the
  measurement), so the bias is learnt from the first samples on — at rest or moving — and
  followed as it drifts; no start-up calibration or rest test is needed. A complementary
  filter with a fixed bias is off by ``bias error × τ`` for as long as the bias is wrong.
- **The accelerometer is corrected for the frame's rotation.** An IMU at height ``r``
  above the ground line reads ``f_y = g sin θ − r θ̈`` and ``f_z = g cos θ − r θ̇²``
  (:func:`rwbike_plant.sensors.specific_force`). When the motor kicks, ``r θ̈`` tilts the
  accelerometer's roll by up to several degrees, and the adaptive weight does not see it:
  near upright the tangential term is orthogonal to gravity and hardly changes ``|a|``.
  With the gyro rate ``θ̇ = ω_x − b`` and its rate of change ``θ̈ ≈ Δω_x / Δt`` (the bias
  cancels in the difference), both terms are added back before the roll is taken
  (:func:`gravity_tilt`). No smoothing is applied (a smoothed difference lags the kick).
- **The correction's noise is in the model.** The difference carries the white noise of
  two gyro readings, ``(n_{k+1} − n_k) / Δt``: times ``r / g`` it is about 12 times the
  accelerometer's own tilt noise per sample at the defaults, and it is correlated with the
  gyro noise the prediction integrates. A filter that leaves it out claims half its real
  error: on the held bike, when it first called itself calibrated (0.002 rad/s), its bias
  error was 0.0046 rad/s rms (300 noise seeds). So the last reading's noise ``n`` is a
  state too; the filter's standard deviations are then its errors' (within 6 % over 300
  seeds from 0.3 s on) and both errors are smaller.

The filter (per accepted sample, ``Δt`` from the stamps; ``x = [θ, b, n]``)::

    predict  [θ, b, n_k] → [θ + (ω̄ − b − n_k/2) Δt, b, 0, n_k],  P ← F P Fᵀ + Q
             (F, Q: :func:`prediction_model`; the new noise has variance N_ω² / Δt)
    measure  z = gravity_tilt(a, ω − b, Δω / Δt, r) ≈ θ + h (n_{k+1} − n_k) + v,
             h = ∂z/∂θ̈ / Δt,  R = (N_a / g)² / (Δt w²)
    update   K = P Hᵀ / (H P Hᵀ + R),  x ← x + K wrap(z − ẑ),  P ← P − K H P,  H = [1, 0, h, −h]
             then n_k is dropped: it is in no later prediction or measurement

with ``ω`` the gyro's x reading and ``ω̄`` the mean of this and the previous one (the
trapezoidal rule; with the newest reading alone the tilt runs ahead by ``θ̈ Δt / 2`` per
step while the motor accelerates the frame). ``N_ω`` (``gyro_noise_rad_s_rthz``), ``N_a``
(``accel_noise_m_s2_rthz``) and ``N_b`` (``bias_drift_rad_s2_rthz``) are noise densities,
so the filter is the same at any sample rate: white noise of standard deviation σ per
sample at rate f has density ``σ / √f``. ``w`` is the accelerometer's adaptive weight (1
while ``| |f| − g |`` is within ``adaptive_full_trust_g`` of g, 0 beyond
``adaptive_no_trust_g``, linear in between; no update at 0), computed on the corrected
specific force. In steady state this is close to a complementary filter with an integral
(PI) correction of the bias (:meth:`KalmanConfig.steady_gains`, the continuous-time filter
without the correction's noise).

The tilt rate returned is ``ω − b``, the newest reading: any smoothing would delay it, and
a delayed rate changes the controller's damping (it even lowers the MAE of a run below the
ideal sensing's, which is not better estimation).

Bad samples are refused and counted as by the complementary filter
(:class:`rwbike_imu.samples.SampleGate`); a gap longer than ``max_gap_s`` re-initialises the
tilt from the accelerometer (the bias and its variance are kept); a restart of time resets
the filter. The estimate is ``calibrated`` once the bias's standard deviation is below
``calibrated_bias_std_rad_s``. Switched to at run time (:mod:`rwbike_imu.estimators`), the
filter goes on from the other estimator's tilt, bias and stamp (:meth:`TiltKalmanFilter.take_over`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from rwbike_imu.estimate import (
    ADAPTIVE_FULL_TRUST,
    ADAPTIVE_NO_TRUST,
    INIT_ACCEL_TOLERANCE,
    Estimate,
    Handover,
    adaptive_weight,
    check_adaptive_thresholds,
    wrap_angle,
)
from rwbike_imu.samples import GatedEstimator, SampleGate

#: White noise of the simulated plant's IMU (``rwbike_plant.sensors`` defaults: 0.005 rad/s
#: and 0.03 m/s² per sample at 200 Hz) as densities (σ / √f).
DEFAULT_GYRO_NOISE_RAD_S_RTHZ = 0.005 / math.sqrt(200.0)
DEFAULT_ACCEL_NOISE_M_S2_RTHZ = 0.03 / math.sqrt(200.0)


def gravity_components(accel, tilt_rate: float, tilt_acc: float, imu_height_m: float
                       ) -> tuple[float, float]:
    """Gravity's part of the specific force in the tilt plane, the frame's own acceleration removed.

    Parameters
    ----------
    accel : array_like, shape (3,)
        Specific force in the IMU frame (m/s²).
    tilt_rate, tilt_acc : float
        The frame's θ̇ (rad/s) and θ̈ (rad/s²).
    imu_height_m : float
        Height ``r`` of the IMU above the ground line (m).

    Returns
    -------
    tuple of float
        ``(a_y + r θ̈, a_z + r θ̇²)`` (m/s²): the tangential and centripetal terms of a point at
        ``r`` on the rotating frame, the model of :func:`rwbike_plant.sensors.specific_force`.
    """
    return (float(accel[1]) + imu_height_m * tilt_acc,
            float(accel[2]) + imu_height_m * tilt_rate ** 2)


def gravity_tilt(accel, tilt_rate: float, tilt_acc: float, imu_height_m: float) -> float:
    """Tilt from an accelerometer on the rotating frame, its own acceleration removed (rad).

    Parameters
    ----------
    accel : array_like, shape (3,)
        Specific force in the IMU frame (m/s²).
    tilt_rate, tilt_acc : float
        The frame's θ̇ (rad/s) and θ̈ (rad/s²).
    imu_height_m : float
        Height ``r`` of the IMU above the ground line (m); 0 gives ``atan2(a_y, a_z)``.

    Returns
    -------
    float
        ``atan2`` of :func:`gravity_components`: exact for the model of
        :func:`rwbike_plant.sensors.specific_force`.
    """
    return math.atan2(*gravity_components(accel, tilt_rate, tilt_acc, imu_height_m))


def prediction_model(dt: float, gyro_noise_rad_s_rthz: float, bias_drift_rad_s2_rthz: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The filter's prediction from ``[θ, b, n_k]`` to ``[θ, b, n_{k+1}, n_k]`` over ``Δt``.

    ``n_k`` is the white noise of gyro x reading k (variance ``N_ω² / Δt``). The true tilt
    moves by the mean of the two true rates, ``ω̄ − b − (n_k + n_{k+1}) / 2``, so the new
    reading's noise enters the tilt as well as its own state.

    Returns
    -------
    F : numpy.ndarray, shape (4, 3)
        The transition of the state (the measured ``ω̄`` is the input).
    Q : numpy.ndarray, shape (4, 4)
        The covariance the new noise and the bias drift add.
    """
    F = np.array([[1.0, -dt, -0.5 * dt], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    new_noise = np.array([-0.5 * dt, 0.0, 1.0, 0.0])
    Q = gyro_noise_rad_s_rthz ** 2 / dt * np.outer(new_noise, new_noise)
    Q[1, 1] += bias_drift_rad_s2_rthz ** 2 * dt
    return F, Q


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class KalmanConfig:
    """Settings of the tilt Kalman filter (validated on construction; the reason is named).

    Attributes
    ----------
    gyro_noise_rad_s_rthz : float
        Gyro white-noise density N_ω (rad/s/√Hz), > 0; default: the simulated IMU's.
    accel_noise_m_s2_rthz : float
        Accelerometer white-noise density N_a (m/s²/√Hz), > 0; default: the simulated IMU's.
    bias_drift_rad_s2_rthz : float
        Random walk of the gyro bias N_b (rad/s²/√Hz = rad/s per √s), ≥ 0; 0 holds the bias
        constant once learnt.
    initial_gyro_bias_rad_s : float
        Bias assumed at the start (rad/s).
    initial_bias_std_rad_s : float
        Standard deviation of that assumption (rad/s), > 0.
    initial_tilt_std_rad : float
        Standard deviation of the first tilt (taken from the accelerometer), > 0.
    calibrated_bias_std_rad_s : float
        The estimate is ``calibrated`` once the bias's standard deviation is below this
        (rad/s), > 0.
    imu_height_m : float
        Height of the IMU above the ground line (m), in [0, 10]; 0 turns the rotation
        correction off (an IMU on the axis feels no tangential acceleration).
    adaptive_gain : bool
        Weigh the accelerometer down when ``| |f| − g |`` grows (``w = 1`` when off).
    adaptive_full_trust_g, adaptive_no_trust_g : float
        ``| |f| − g |`` (in g) up to which the weight is 1 and from which it is 0;
        ``0 ≤ full < no ≤ 1``.
    gravity_m_s2 : float
        g (m/s²), > 0.
    max_gap_s : float
        A longer gap between stamps re-initialises the tilt (s), > 0.
    max_accel_m_s2, max_gyro_rad_s : float
        Readings beyond these (per axis) are refused, > 0.
    stamp_reset_s : float
        A stamp more than this before the previous sample restarts the filter (s), > 0.
    """

    gyro_noise_rad_s_rthz: float = DEFAULT_GYRO_NOISE_RAD_S_RTHZ
    accel_noise_m_s2_rthz: float = DEFAULT_ACCEL_NOISE_M_S2_RTHZ
    bias_drift_rad_s2_rthz: float = 1e-4
    initial_gyro_bias_rad_s: float = 0.0
    initial_bias_std_rad_s: float = 0.05
    initial_tilt_std_rad: float = 0.05
    calibrated_bias_std_rad_s: float = 0.002
    imu_height_m: float = 0.25
    adaptive_gain: bool = True
    adaptive_full_trust_g: float = ADAPTIVE_FULL_TRUST
    adaptive_no_trust_g: float = ADAPTIVE_NO_TRUST
    gravity_m_s2: float = 9.81
    max_gap_s: float = 0.1
    max_accel_m_s2: float = 16 * 9.81
    max_gyro_rad_s: float = math.radians(2000.0)
    stamp_reset_s: float = 1.0

    def __post_init__(self):
        positive = ('gyro_noise_rad_s_rthz', 'accel_noise_m_s2_rthz', 'initial_bias_std_rad_s',
                    'initial_tilt_std_rad', 'calibrated_bias_std_rad_s', 'gravity_m_s2',
                    'max_gap_s', 'max_accel_m_s2', 'max_gyro_rad_s', 'stamp_reset_s')
        for name in positive:
            v = getattr(self, name)
            if not _number(v) or v <= 0:
                raise ValueError(f'{name} must be a finite number > 0, got {v!r}')
        v = self.bias_drift_rad_s2_rthz
        if not _number(v) or v < 0:
            raise ValueError(f'bias_drift_rad_s2_rthz must be a finite number >= 0, got {v!r}')
        v = self.imu_height_m
        if not _number(v) or not 0 <= v <= 10:
            raise ValueError(f'imu_height_m must be a number in [0, 10] m, got {v!r}')
        v = self.initial_gyro_bias_rad_s
        if not _number(v) or abs(v) > self.max_gyro_rad_s:
            raise ValueError(f'initial_gyro_bias_rad_s must be finite and within '
                             f'±{self.max_gyro_rad_s:g} rad/s, got {v!r}')
        if not isinstance(self.adaptive_gain, bool):
            raise ValueError(f'adaptive_gain must be true or false, got '
                             f'{self.adaptive_gain!r}')
        check_adaptive_thresholds(self.adaptive_full_trust_g, self.adaptive_no_trust_g)

    def replace(self, **changes) -> KalmanConfig:
        """A copy with some fields changed (validated; unknown names refused)."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(f'unknown Kalman filter setting(s) {unknown}; allowed: '
                             f'{sorted(names)}')
        return dataclasses.replace(self, **changes)

    def steady_gains(self) -> tuple[float, float]:
        """Gains ``(k₁, k₂)`` of the steady-state filter in continuous time.

        With ``e = θ̂ − θ``, the filter is ``θ̂' = ω − b̂ + k₁ (z − θ̂)``, ``b̂' = −k₂ (z − θ̂)``:
        its error obeys ``s² + k₁ s + k₂``, with ``k₂ = N_b / N_θ``,
        ``k₁ = √(2 k₂ + (N_ω / N_θ)²)`` and ``N_θ = N_a / g`` (the accelerometer's tilt
        noise density). A bias drifting at β rad/s² leaves a steady tilt error ``β / k₂``
        and a bias lag ``k₁ β / k₂``.
        """
        n_theta = self.accel_noise_m_s2_rthz / self.gravity_m_s2
        k2 = self.bias_drift_rad_s2_rthz / n_theta
        k1 = math.sqrt(2.0 * k2 + (self.gyro_noise_rad_s_rthz / n_theta) ** 2)
        return k1, k2

    def steady_covariance(self, rate_hz: float = 200.0) -> np.ndarray:
        """Covariance of ``[θ, b]`` the filter settles to at rest, the accelerometer trusted.

        The discrete Riccati solution of the filter's own model (:func:`prediction_model`,
        the rotation correction's noise included) at ``rate_hz`` samples per second (default:
        the simulated IMU's). With ``N_b = 0`` the bias variance tends to 0; a drift of
        ``10⁻⁶ N_ω`` stands for it.
        """
        if not (_number(rate_hz) and rate_hz > 0):
            raise ValueError(f'rate_hz must be a finite number > 0, got {rate_hz!r}')
        dt = 1.0 / rate_hz
        # A drift of a millionth of the gyro noise stands for N_b = 0: the solver needs every
        # mode driven, and the bias variance it gives is then negligible.
        drift = max(self.bias_drift_rad_s2_rthz, 1e-6 * self.gyro_noise_rad_s_rthz)
        F, Q = prediction_model(dt, self.gyro_noise_rad_s_rthz, drift)
        h = self.imu_height_m / self.gravity_m_s2 / dt   # upright: ∂z/∂θ̈ = r / g
        H = np.array([[1.0, 0.0, h, -h]])
        R = np.array([[(self.accel_noise_m_s2_rthz / self.gravity_m_s2) ** 2 / dt]])
        # The prior of one sample to the next: the update keeps [θ, b, n_{k+1}] (n_k dropped).
        A = F @ np.eye(3, 4)

        def updated(prior):
            gain = prior @ H.T / (H @ prior @ H.T + R)
            return prior - gain @ H @ prior

        try:
            with warnings.catch_warnings(), np.errstate(all='ignore'):
                warnings.simplefilter('ignore')
                posterior = updated(scipy.linalg.solve_discrete_are(A.T, H.T, Q, R))
            if not (np.all(np.isfinite(posterior)) and posterior[0, 0] > 0
                    and np.all(np.linalg.eigvalsh(posterior[:2, :2]) >= 0)):
                raise np.linalg.LinAlgError('no covariance')
        except (np.linalg.LinAlgError, ValueError):
            # Noise settings far apart defeat the solver: run the recursion itself (20 s).
            posterior = np.diag([self.initial_tilt_std_rad ** 2,
                                 self.initial_bias_std_rad_s ** 2, 0.0, 0.0])
            for _ in range(min(int(20.0 * rate_hz), 20_000)):
                posterior = updated(A @ posterior @ A.T + Q)
        return 0.5 * (posterior[:2, :2] + posterior[:2, :2].T)

    def steady_time_constants_s(self) -> tuple[float, float]:
        """Time constants of the steady-state filter's error (s), fast then slow.

        The roots of ``s² + k₁ s + k₂`` (:meth:`steady_gains`); with ``N_b = 0`` the bias is
        not followed once learnt and the slow one is infinite.
        """
        k1, k2 = self.steady_gains()
        rates = sorted((-r.real for r in np.roots([1.0, k1, k2])), reverse=True)
        return tuple(math.inf if r <= 0 else float(1.0 / r) for r in rates)


@dataclass(frozen=True)
class KalmanEstimate(Estimate):
    """The Kalman filter's output for one accepted sample (an :class:`Estimate` and more)."""

    gyro_bias_rad_s: float   #: bias estimate b (rad/s)
    roll_std_rad: float      #: standard deviation of the tilt (rad)
    bias_std_rad_s: float    #: standard deviation of the bias (rad/s)
    tilt_acc_rad_s2: float   #: θ̈ used in the rotation correction (rad/s²)


class TiltKalmanFilter(GatedEstimator):
    """Tilt and gyro bias from raw IMU samples in stamp order (see the module docstring).

    Parameters
    ----------
    config : KalmanConfig, optional
        May be replaced at any time through :attr:`config` (the state is kept).
    """

    def __init__(self, config: KalmanConfig | None = None):
        self._config = config or KalmanConfig()
        self._gate = SampleGate()
        self.accepted = 0
        self.reinitialisations = 0
        #: Restarts of time (a stamp more than ``stamp_reset_s`` back), each a :meth:`reset`.
        self.resets = 0
        self._start()

    def _start(self) -> None:
        cfg = self._config
        # x = [θ, b, n]: n is the white noise of the last gyro x reading (0 before any).
        self._x = np.array([0.0, cfg.initial_gyro_bias_rad_s, 0.0])
        self._P = np.diag([cfg.initial_tilt_std_rad ** 2, cfg.initial_bias_std_rad_s ** 2, 0.0])
        # The last reading's noise variance N_ω² / Δt needs the interval: set on the next
        # prediction (an estimate taken over from another estimator does not carry it).
        self._noise_variance_unset = True
        self._initialised = False
        self._t_ns: int | None = None
        self._last_gyro_x: float | None = None
        self._weight = 1.0

    def reset(self) -> None:
        """Forget the tilt, the bias and the last stamp (counts are kept)."""
        self._start()

    # --- settings and state -----------------------------------------------------------------

    @property
    def config(self) -> KalmanConfig:
        """The settings; assigning a new :class:`KalmanConfig` keeps the state.

        A changed ``initial_gyro_bias_rad_s`` or ``initial_bias_std_rad_s`` restarts the bias
        estimate from them (the user knows better now).
        """
        return self._config

    @config.setter
    def config(self, config: KalmanConfig) -> None:
        if not isinstance(config, KalmanConfig):
            raise ValueError(f'config must be a KalmanConfig, got {type(config).__name__}')
        old = self._config
        self._config = config
        if (config.initial_gyro_bias_rad_s, config.initial_bias_std_rad_s) != \
                (old.initial_gyro_bias_rad_s, old.initial_bias_std_rad_s):
            self._x[1] = config.initial_gyro_bias_rad_s
            self._P[1, :] = self._P[:, 1] = 0.0
            self._P[1, 1] = config.initial_bias_std_rad_s ** 2

    def handover(self) -> Handover:
        """The state another estimator takes over (:meth:`take_over`)."""
        return Handover(self._t_ns, self.roll, self.gyro_bias_rad_s, self._last_gyro_x,
                        self.calibrated)

    def take_over(self, state: Handover) -> None:
        """Go on from another estimator's state: tilt, bias and last stamp (counts kept).

        A valid estimate goes on with the steady-state covariance
        (:meth:`KalmanConfig.steady_covariance`), so the next updates do not jump to the
        accelerometer and the output stays valid; an estimate not yet valid with the initial
        one (the bias is learnt as from a fresh start).
        """
        self._start()
        if state.stamp_ns is None or state.roll is None:
            return
        self._x[:2] = (wrap_angle(state.roll), state.gyro_bias_rad_s)
        if state.calibrated:
            self._P[:2, :2] = self._config.steady_covariance()
        self._initialised = True
        self._t_ns = int(state.stamp_ns)
        self._last_gyro_x = (state.gyro_x_rad_s if state.gyro_x_rad_s is not None
                             else state.gyro_bias_rad_s)

    @property
    def initialised(self) -> bool:
        """True once a sample has set the tilt."""
        return self._initialised

    @property
    def roll(self) -> float | None:
        """Current tilt estimate (rad), None before the first sample."""
        return float(self._x[0]) if self._initialised else None

    @property
    def gyro_bias_rad_s(self) -> float:
        """Current gyro x bias estimate (rad/s)."""
        return float(self._x[1])

    @property
    def roll_std_rad(self) -> float:
        """Standard deviation of the tilt estimate (rad)."""
        return math.sqrt(max(0.0, self._P[0, 0]))

    @property
    def bias_std_rad_s(self) -> float:
        """Standard deviation of the bias estimate (rad/s)."""
        return math.sqrt(max(0.0, self._P[1, 1]))

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of the state ``[θ, b, n]`` (a copy): tilt, bias and the last gyro x
        reading's noise, whose variance is 0 until the next sample gives the interval."""
        return self._P.copy()

    @property
    def accel_weight(self) -> float:
        """The adaptive weight of the latest update (0..1)."""
        return self._weight

    @property
    def calibrated(self) -> bool:
        """True once the bias is known to within ``calibrated_bias_std_rad_s``."""
        return self._initialised and self.bias_std_rad_s <= self._config.calibrated_bias_std_rad_s

    # --- the update ------------------------------------------------------------------------

    def update(self, stamp_ns: int, accel, gyro) -> KalmanEstimate:
        """Process one raw sample: accelerometer (m/s²) and gyro (rad/s) in the IMU frame.

        Parameters
        ----------
        stamp_ns : int
            Sample time (ns); must be after the previous accepted sample's.
        accel, gyro : array_like, shape (3,)

        Returns
        -------
        KalmanEstimate

        Raises
        ------
        RejectedSampleError
            If the sample is refused (the state is untouched and the reason counted).
        """
        cfg = self._config
        s = self._gate.check(stamp_ns, accel, gyro, self._t_ns,
                             max_accel_m_s2=cfg.max_accel_m_s2,
                             max_gyro_rad_s=cfg.max_gyro_rad_s, stamp_reset_s=cfg.stamp_reset_s)
        if s.restart:
            self.resets += 1   # time restarted (a looped replay): start again from here
            self.reset()
        gap = self._t_ns is not None and (s.stamp_ns - self._t_ns) * 1e-9 > cfg.max_gap_s
        if not self._initialised or gap:
            norm = float(np.linalg.norm(s.accel))
            if abs(norm - cfg.gravity_m_s2) > INIT_ACCEL_TOLERANCE * cfg.gravity_m_s2:
                self._gate.reject('accel_unusable',
                                  f'cannot initialise the tilt from an accelerometer reading '
                                  f'of {norm:.3g} m/s² (needs g ± {INIT_ACCEL_TOLERANCE:.0%})')
            if gap:
                self.reinitialisations += 1
            return self._initialise(s.stamp_ns, s.accel, s.gyro)

        dt = (s.stamp_ns - self._t_ns) * 1e-9
        gyro_x = float(s.gyro[0])
        tilt_acc = (gyro_x - self._last_gyro_x) / dt
        # Trapezoidal rule: exact while the rate changes linearly over the interval.
        x, P = self._predict(0.5 * (gyro_x + self._last_gyro_x), dt)
        self._correct(x, P, s.accel, gyro_x - x[1], tilt_acc, dt)
        self._t_ns = s.stamp_ns
        self._last_gyro_x = gyro_x
        self.accepted += 1
        return self._estimate(gyro_x, tilt_acc)

    def _initialise(self, t: int, a: np.ndarray, w: np.ndarray) -> KalmanEstimate:
        cfg = self._config
        gyro_x = float(w[0])
        rate = gyro_x - self._x[1]
        # No previous gyro reading: θ̈ unknown, taken as 0; the centripetal term is known.
        self._x[0] = wrap_angle(gravity_tilt(a, rate, 0.0, cfg.imu_height_m))
        self._x[2] = 0.0
        self._P[0, :] = self._P[:, 0] = 0.0
        self._P[2, :] = self._P[:, 2] = 0.0
        self._P[0, 0] = cfg.initial_tilt_std_rad ** 2
        self._noise_variance_unset = True
        self._initialised = True
        self._t_ns = t
        self._last_gyro_x = gyro_x
        self._weight = self._weight_of(a, rate, 0.0)
        self.accepted += 1
        return self._estimate(gyro_x, 0.0)

    def _predict(self, gyro_x: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The state and covariance at the new reading (:func:`prediction_model`); the new
        reading's noise ``n_{k+1}`` has no estimate yet (0)."""
        cfg = self._config
        if self._noise_variance_unset:
            self._P[2, 2] = cfg.gyro_noise_rad_s_rthz ** 2 / dt
            self._noise_variance_unset = False
        theta, bias, noise = self._x
        x = np.array([wrap_angle(theta + (gyro_x - bias - 0.5 * noise) * dt), bias, 0.0, noise])
        F, Q = prediction_model(dt, cfg.gyro_noise_rad_s_rthz, cfg.bias_drift_rad_s2_rthz)
        return x, F @ self._P @ F.T + Q

    def _weight_of(self, a: np.ndarray, rate: float, tilt_acc: float) -> float:
        cfg = self._config
        if not cfg.adaptive_gain:
            return 1.0
        norm = math.hypot(float(a[0]),
                          math.hypot(*gravity_components(a, rate, tilt_acc, cfg.imu_height_m)))
        return adaptive_weight(norm, cfg.gravity_m_s2, cfg.adaptive_full_trust_g,
                               cfg.adaptive_no_trust_g)

    def _correct(self, x: np.ndarray, P: np.ndarray, a: np.ndarray, rate: float,
                 tilt_acc: float, dt: float) -> None:
        """Update the predicted ``x``, ``P`` (:meth:`_predict`) with the accelerometer's tilt.

        The tilt acceleration of the rotation correction is the gyro's difference, so the
        measurement carries both readings' noise: ``z = θ + h (n_{k+1} − n_k) + v`` with
        ``h = ∂z/∂θ̈ / Δt``. Both are states; then ``n_k`` is dropped (not used again).
        """
        cfg = self._config
        self._weight = self._weight_of(a, rate, tilt_acc)
        if self._weight > 0.0:
            r = cfg.imu_height_m
            y, z_axis = gravity_components(a, rate, tilt_acc, r)
            h = r * z_axis / (y * y + z_axis * z_axis) / dt
            H = np.array([1.0, 0.0, h, -h])
            z = math.atan2(y, z_axis)
            innovation = wrap_angle(z - (x[0] + h * (x[2] - x[3])))
            variance = (cfg.accel_noise_m_s2_rthz / cfg.gravity_m_s2) ** 2 / dt \
                / self._weight ** 2
            PH = P @ H
            gain = PH / (H @ PH + variance)
            x = x + gain * innovation
            x[0] = wrap_angle(x[0])
            P = P - np.outer(gain, PH)
        self._x = x[:3]
        self._P = 0.5 * (P[:3, :3] + P[:3, :3].T)   # keep it symmetric against rounding

    def _estimate(self, gyro_x: float, tilt_acc: float) -> KalmanEstimate:
        return KalmanEstimate(
            stamp_ns=self._t_ns, roll=float(self._x[0]), roll_rate=gyro_x - float(self._x[1]),
            calibrated=self.calibrated, accel_weight=self._weight,
            gyro_bias_rad_s=float(self._x[1]), roll_std_rad=self.roll_std_rad,
            bias_std_rad_s=self.bias_std_rad_s, tilt_acc_rad_s2=float(tilt_acc))
