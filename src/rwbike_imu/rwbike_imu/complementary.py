"""Complementary filter for the tilt of the bike (the paper's Section 2.1), pure core.

The filter blends the gyro's tilt rate (good at high frequency, drifts) with the
accelerometer's tilt (unbiased at rest, disturbed by the frame's own acceleration)::

    rate   = ω_x − b                       (gyro x minus the bias estimate)
    pred   = roll + rate · dt
    k      = dt / (τ + dt) · w(|a|)         (τ = time_constant_s; w = adaptive weight)
    roll   = pred + k · wrap(roll_acc − pred),   roll_acc = atan2(a_y, a_z)

``τ`` is the filter's crossover time constant: below ``1/(2πτ)`` Hz the accelerometer wins,
above it the gyro. (The per-update "gain" of imu_tools-style filters is ``k``; a time
constant keeps the same filter when the sample rate changes.) The sign conventions are
those of ``rwbike_plant.sensors``: with the IMU frame rolled by θ about x, a resting
accelerometer reads ``(0, g sin θ, g cos θ)``.

- **Adaptive weight** ``w``: the accelerometer is trusted fully while its magnitude is
  within ``adaptive_full_trust_g`` (10 %) of g, not at all beyond ``adaptive_no_trust_g``
  (20 %), linearly in between (off with ``adaptive_gain=False``: ``w = 1``).
- **Start-up calibration** over ``calibration_duration_s`` of samples (by their stamps),
  meant for a robot held still (the simulated plant holds the bike until the controller is
  ready, as a hand would). The filter runs normally meanwhile, but its estimates are flagged
  ``calibrated=False``: not yet valid (``imu/data`` says so, ``rwbike_msgs_py.convert``).
  At the end of a window the robot was at rest if the gyro's standard deviation is below
  ``rest_gyro_threshold_rad_s``, the mean ``| |a| − g |`` below
  ``rest_accel_threshold_m_s2`` and the accelerometer's tilt drifted by less than
  ``rest_tilt_drift_rad_s`` (the slope of a line fitted to it: a bike tipping over slowly
  and steadily has a steady gyro too, and its mean rate must not be taken for a bias). Then
  the gyro bias becomes the mean gyro reading and the roll the mean accelerometer's roll —
  at whatever tilt the robot rests: nothing assumes it upright — and the calibration is
  ``done``. Otherwise the window is *refused* (counted in
  :attr:`Calibration.refusals`, the reason in :attr:`Calibration.last_refusal`) and a new
  one starts with the next sample, until the robot is still: a filter never finishes its
  calibration on a moving robot. With ``calibration_duration_s = 0`` there is none
  (``skipped``): the first sample initialises the roll from the accelerometer and is
  returned at once, valid.
- **Bias tracking at rest** (``estimate_bias``): while the bias-corrected gyro, smoothed over
  0.1 s, stays below ``rest_gyro_threshold_rad_s`` and ``| |a| − g |`` below
  ``rest_accel_threshold_m_s2`` for ``rest_duration_s``, the bias follows the gyro with time
  constant ``bias_time_constant_s``. (A balanced bike's mean tilt rate is 0, so this also
  works while it balances.)
- **Bad samples** raise :class:`RejectedSampleError` (a ``ValueError``), are counted in
  :attr:`ComplementaryFilter.rejected` and leave the state untouched: non-finite values,
  readings beyond the sensor's range, stamps not after the previous sample, an
  accelerometer too far from g to initialise from. A stamp more than ``max_gap_s`` after the
  previous sample re-initialises the roll from the accelerometer (counted in
  :attr:`ComplementaryFilter.reinitialisations`).
- **Time restarts**: a stamp more than ``stamp_reset_s`` *before* the previous sample (a bag
  replayed with ``--loop``, a simulation started again) is not an error: the filter resets
  to its initial state (:meth:`ComplementaryFilter.reset`; counted in
  :attr:`ComplementaryFilter.resets`) and starts again from that sample, so a replayed run
  is filtered exactly as the first time. A sample it could not start from (an unusable
  accelerometer reading) is refused like any other, with the state untouched: the reset
  comes with the first usable one. A smaller step back is an out-of-order sample and
  refused.
- **Taking over** from another estimator at run time (:meth:`ComplementaryFilter.take_over`,
  :mod:`rwbike_imu.estimators`): the tilt, the x bias and the last stamp carry on; a valid
  estimate stays valid (calibration ``handed_over``), else a calibration window starts.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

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

#: Smoothing of the gyro for the rest test (s).
REST_SMOOTHING_S = 0.1
#: A calibration window with fewer samples is refused (its statistics mean nothing).
MIN_CALIBRATION_SAMPLES = 10


@dataclass(frozen=True)
class FilterConfig:
    """Settings of the complementary filter (validated on construction).

    Attributes
    ----------
    time_constant_s : float
        τ > 0: crossover time constant between gyro and accelerometer (s).
    adaptive_gain : bool
        Lower the accelerometer's weight when ``|a|`` departs from g.
    adaptive_full_trust_g, adaptive_no_trust_g : float
        ``| |a| − g |`` (in g) up to which the weight is 1 and from which it is 0;
        ``0 ≤ full < no ≤ 1``.
    gravity_m_s2 : float
        g (m/s²), > 0.
    calibration_duration_s : float
        Length of a start-up calibration window (s, ≥ 0; 0 = none).
    initial_gyro_bias_rad_s : float
        Gyro x bias assumed before any calibration or tracking (rad/s).
    estimate_bias : bool
        Track the gyro bias while at rest.
    bias_time_constant_s : float
        Time constant of the bias tracking (s), > 0.
    rest_gyro_threshold_rad_s : float
        Rest test on the bias-corrected gyro (rad/s), > 0.
    rest_accel_threshold_m_s2 : float
        Rest test on ``| |a| − g |`` (m/s²), > 0.
    rest_duration_s : float
        How long the rest test must hold before the bias moves (s), ≥ 0.
    rest_tilt_drift_rad_s : float
        Calibration: the accelerometer's tilt may drift by at most this rate over a window
        (rad/s), > 0. The default is about 7 standard deviations of that slope's noise
        with the default accelerometer noise (0.03 m/s², 200 Hz, 1 s).
    max_gap_s : float
        A longer gap between stamps re-initialises the filter (s), > 0.
    max_accel_m_s2, max_gyro_rad_s : float
        Readings beyond these (per axis) are rejected as absurd; defaults are the largest
        full scales of an LSM303/L3GD20-class part (16 g, 2000 °/s).
    stamp_reset_s : float
        A stamp more than this before the previous sample restarts the filter (s), > 0;
        the default 1 s is the supervisor's ``stamp_reset_s`` too.
    """

    time_constant_s: float = 1.0
    adaptive_gain: bool = True
    adaptive_full_trust_g: float = ADAPTIVE_FULL_TRUST
    adaptive_no_trust_g: float = ADAPTIVE_NO_TRUST
    gravity_m_s2: float = 9.81
    calibration_duration_s: float = 1.0
    initial_gyro_bias_rad_s: float = 0.0
    estimate_bias: bool = True
    bias_time_constant_s: float = 2.0
    rest_gyro_threshold_rad_s: float = 0.03
    rest_accel_threshold_m_s2: float = 0.5
    rest_duration_s: float = 0.5
    rest_tilt_drift_rad_s: float = 0.005
    max_gap_s: float = 0.1
    max_accel_m_s2: float = 16 * 9.81
    max_gyro_rad_s: float = math.radians(2000.0)
    stamp_reset_s: float = 1.0

    def __post_init__(self):
        positive = ('time_constant_s', 'gravity_m_s2', 'bias_time_constant_s',
                    'rest_gyro_threshold_rad_s', 'rest_accel_threshold_m_s2',
                    'rest_tilt_drift_rad_s', 'max_gap_s',
                    'max_accel_m_s2', 'max_gyro_rad_s', 'stamp_reset_s')
        for name in positive:
            v = getattr(self, name)
            if not _is_number(v) or not math.isfinite(v) or v <= 0:
                raise ValueError(f'{name} must be a finite number > 0, got {v!r}')
        for name in ('calibration_duration_s', 'rest_duration_s'):
            v = getattr(self, name)
            if not _is_number(v) or not math.isfinite(v) or v < 0:
                raise ValueError(f'{name} must be a finite number >= 0, got {v!r}')
        v = self.initial_gyro_bias_rad_s
        if not _is_number(v) or not math.isfinite(v) or abs(v) > self.max_gyro_rad_s:
            raise ValueError(f'initial_gyro_bias_rad_s must be finite and within '
                             f'±{self.max_gyro_rad_s:g} rad/s, got {v!r}')
        check_adaptive_thresholds(self.adaptive_full_trust_g, self.adaptive_no_trust_g)

    def replace(self, **changes) -> FilterConfig:
        """A copy with some fields changed (validated; unknown names refused)."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(f'unknown filter setting(s) {unknown}; allowed: {sorted(names)}')
        return dataclasses.replace(self, **changes)


@dataclass
class Calibration:
    """Progress of the start-up calibration.

    ``state`` is 'pending' (no sample yet), 'running' (a window is being collected; after a
    refusal the next one), 'done', 'skipped' (``calibration_duration_s = 0``) or
    'handed_over' (a valid estimate taken over from another estimator). The
    statistics are those of the last window that ended.
    """

    state: str = 'pending'   # or 'handed_over': valid, from the estimator it replaced
    samples: int = 0                 #: samples in the current (or the accepted) window
    windows: int = 0                 #: windows started
    refusals: int = 0                #: windows refused because the robot moved
    last_refusal: str = ''           #: why the last window was refused
    gyro_std_rad_s: float = math.nan
    accel_error_m_s2: float = math.nan
    tilt_drift_rad_s: float = math.nan


def accel_roll(accel) -> float:
    """Roll seen by the accelerometer alone, ``atan2(a_y, a_z)`` (rad): the tilt.

    Exact at rest (any tilt in (-π, π]); off by the frame's own acceleration when moving
    (``rwbike_plant.sensors``, the specific force).
    """
    return math.atan2(float(accel[1]), float(accel[2]))



class ComplementaryFilter(GatedEstimator):
    """The tilt estimator: feed it raw IMU samples in stamp order with :meth:`update`.

    Parameters
    ----------
    config : FilterConfig, optional
        May be replaced at any time through :attr:`config` (the state is kept).
    """

    def __init__(self, config: FilterConfig | None = None):
        self._config = config or FilterConfig()
        self._gate = SampleGate()
        self.accepted = 0
        self.reinitialisations = 0
        #: Restarts of time (a stamp more than ``stamp_reset_s`` back), each a :meth:`reset`.
        self.resets = 0
        self._start()

    def _start(self) -> None:
        """The estimation state of a filter that has seen no sample (counters apart)."""
        self._bias = np.array([self._config.initial_gyro_bias_rad_s, 0.0, 0.0])
        self._roll: float | None = None
        self._t_ns: int | None = None
        self._rest_ema = np.zeros(3)
        self._rest_time_s = 0.0
        self._weight = 1.0
        self._last_gyro_x: float | None = None
        self.calibration = Calibration()
        self._cal_start_ns: int | None = None
        self._cal_sums: dict[str, np.ndarray | float] = {}

    def reset(self) -> None:
        """Forget everything learnt (roll, bias, calibration, last stamp); keep the counts.

        The next sample is treated as the first one, with the current settings.
        """
        self._start()

    # --- settings and state -----------------------------------------------------------------

    @property
    def config(self) -> FilterConfig:
        """The settings; assigning a new :class:`FilterConfig` keeps the state.

        A changed ``initial_gyro_bias_rad_s`` replaces the current x bias estimate.
        """
        return self._config

    @config.setter
    def config(self, config: FilterConfig) -> None:
        if not isinstance(config, FilterConfig):
            raise ValueError(f'config must be a FilterConfig, got {type(config).__name__}')
        # A new prior bias is taken as the current estimate (the user knows better now).
        if config.initial_gyro_bias_rad_s != self._config.initial_gyro_bias_rad_s:
            self._bias[0] = config.initial_gyro_bias_rad_s
        self._config = config

    @property
    def initialised(self) -> bool:
        """True once a sample has set the roll."""
        return self._roll is not None

    @property
    def roll(self) -> float | None:
        """Current roll estimate (rad), None before the first sample."""
        return self._roll

    @property
    def gyro_bias(self) -> np.ndarray:
        """Current gyro bias estimate (rad/s), shape (3,)."""
        return self._bias.copy()

    @property
    def gyro_bias_rad_s(self) -> float:
        """Current gyro x bias estimate (rad/s)."""
        return float(self._bias[0])

    @property
    def accel_weight(self) -> float:
        """The adaptive weight of the latest update (0..1)."""
        return self._weight

    @property
    def at_rest(self) -> bool:
        """True while the rest test has held for ``rest_duration_s``."""
        return self._rest_time_s >= self._config.rest_duration_s and self._rest_time_s > 0

    @property
    def calibrated(self) -> bool:
        """True once the start-up calibration is over (done or skipped): estimates valid."""
        return self.calibration.state in ('done', 'skipped', 'handed_over')

    def handover(self) -> Handover:
        """The state another estimator takes over (:meth:`take_over`)."""
        return Handover(self._t_ns, self._roll, float(self._bias[0]), self._last_gyro_x,
                        self.calibrated)

    def take_over(self, state: Handover) -> None:
        """Go on from another estimator's state: tilt, x bias and last stamp (counts kept).

        A valid estimate stays valid (calibration ``handed_over``); otherwise a calibration
        window starts with the next sample (or ``skipped`` without calibration).
        """
        self._start()
        if state.stamp_ns is None or state.roll is None:
            return
        self._roll, self._t_ns = wrap_angle(state.roll), int(state.stamp_ns)
        self._bias[0], self._last_gyro_x = state.gyro_bias_rad_s, state.gyro_x_rad_s
        if state.calibrated:
            self.calibration.state = 'handed_over'
        else:
            self.calibration.state = ('skipped' if self._config.calibration_duration_s == 0
                                      else 'running')

    # --- the update ------------------------------------------------------------------------

    def update(self, stamp_ns: int, accel, gyro) -> Estimate:
        """Process one raw sample: accelerometer (m/s²) and gyro (rad/s) in the IMU frame.

        Parameters
        ----------
        stamp_ns : int
            Sample time (ns); must be after the previous accepted sample's.
        accel, gyro : array_like, shape (3,)

        Returns
        -------
        Estimate

        Raises
        ------
        RejectedSampleError
            If the sample is refused (the state is untouched and the reason counted).
        """
        cfg = self._config
        checked = self._gate.check(stamp_ns, accel, gyro, self._t_ns,
                                   max_accel_m_s2=cfg.max_accel_m_s2,
                                   max_gyro_rad_s=cfg.max_gyro_rad_s,
                                   stamp_reset_s=cfg.stamp_reset_s)
        # A restart of time (a looped replay) starts again from this sample, once it is one
        # the filter can start from (a refused sample leaves the state untouched).
        t, a, w, restart = checked.stamp_ns, checked.accel, checked.gyro, checked.restart
        norm = float(np.linalg.norm(a))
        gap = not restart and self._t_ns is not None and (t - self._t_ns) * 1e-9 > cfg.max_gap_s
        if restart or self._roll is None or gap:
            if abs(norm - cfg.gravity_m_s2) > INIT_ACCEL_TOLERANCE * cfg.gravity_m_s2:
                self._gate.reject('accel_unusable',
                                  f'cannot initialise the roll from an accelerometer reading '
                                  f'of {norm:.3g} m/s² (needs g ± {INIT_ACCEL_TOLERANCE:.0%})')
            if restart:
                self.resets += 1
                self.reset()
            if gap:
                self.reinitialisations += 1
            return self._initialise(t, a, w, norm)

        dt = (t - self._t_ns) * 1e-9
        weight = self._weight = self._weight_of(norm)
        rate = w[0] - self._bias[0]
        pred = self._roll + rate * dt
        k = dt / (cfg.time_constant_s + dt) * weight
        self._roll = wrap_angle(pred + k * wrap_angle(accel_roll(a) - pred))
        self._t_ns = t
        self._last_gyro_x = float(w[0])
        self.accepted += 1
        self._calibrate(t, a, w, norm)
        self._track_bias(dt, a, w, norm)
        return Estimate(t, self._roll, float(w[0] - self._bias[0]), self.calibrated, weight)

    def _initialise(self, t: int, a: np.ndarray, w: np.ndarray, norm: float) -> Estimate:
        cfg = self._config
        self._roll = wrap_angle(accel_roll(a))  # atan2 gives -π for (-0, -z)
        self._t_ns = t
        self._last_gyro_x = float(w[0])
        self.accepted += 1
        self._rest_ema[:] = 0.0
        self._rest_time_s = 0.0
        if not self.calibrated:  # first sample, or a gap during the calibration: (re)start
            if cfg.calibration_duration_s == 0:
                self.calibration.state = 'skipped'
            else:
                self.calibration.state = 'running'
                self._cal_start_ns = None
                self._calibrate(t, a, w, norm)
        weight = self._weight = self._weight_of(norm)
        return Estimate(t, self._roll, float(w[0] - self._bias[0]), self.calibrated, weight)

    def _weight_of(self, norm: float) -> float:
        cfg = self._config
        if not cfg.adaptive_gain:
            return 1.0
        return adaptive_weight(norm, cfg.gravity_m_s2, cfg.adaptive_full_trust_g,
                               cfg.adaptive_no_trust_g)

    def _calibrate(self, t: int, a: np.ndarray, w: np.ndarray, norm: float) -> None:
        if self.calibration.state != 'running':
            return
        cfg = self._config
        if cfg.calibration_duration_s == 0:   # switched off while it ran
            self.calibration.state = 'skipped'
            return
        if self._cal_start_ns is None:         # a new window starts with this sample
            self._cal_start_ns = t
            self._cal_sums = {'n': 0.0, 'w': np.zeros(3), 'w2': np.zeros(3), 'a': np.zeros(3),
                              'err': 0.0, 't': 0.0, 't2': 0.0, 'r': 0.0, 'tr': 0.0}
            self.calibration.windows += 1
        s = self._cal_sums
        tau = (t - self._cal_start_ns) * 1e-9
        roll = accel_roll(a)
        s['n'] += 1
        s['w'] += w
        s['w2'] += w * w
        s['a'] += a
        s['err'] += abs(norm - cfg.gravity_m_s2)
        s['t'] += tau
        s['t2'] += tau * tau
        s['r'] += roll
        s['tr'] += tau * roll
        n = s['n']
        self.calibration.samples = int(n)
        if tau < cfg.calibration_duration_s:
            return
        mean_w = s['w'] / n
        std_w = float(np.sqrt(max(0.0, float(np.max(s['w2'] / n - mean_w ** 2)))))
        err = s['err'] / n
        spread = n * s['t2'] - s['t'] ** 2
        drift = abs((n * s['tr'] - s['t'] * s['r']) / spread) if spread > 0 else math.inf
        cal = self.calibration
        cal.gyro_std_rad_s, cal.accel_error_m_s2, cal.tilt_drift_rad_s = std_w, err, drift
        why = []
        if n < MIN_CALIBRATION_SAMPLES:
            why.append(f'{int(n)} samples (needs {MIN_CALIBRATION_SAMPLES})')
        if std_w > cfg.rest_gyro_threshold_rad_s:
            why.append(f'gyro std {std_w:.4f} rad/s > {cfg.rest_gyro_threshold_rad_s:g}')
        if err > cfg.rest_accel_threshold_m_s2:
            why.append(f'| |a| - g | {err:.3f} m/s^2 > {cfg.rest_accel_threshold_m_s2:g}')
        if drift > cfg.rest_tilt_drift_rad_s:
            why.append(f'tilt drift {drift:.4f} rad/s > {cfg.rest_tilt_drift_rad_s:g}')
        if not why and np.all(np.abs(mean_w) <= cfg.max_gyro_rad_s):
            self._bias = mean_w.copy()
            self._roll = wrap_angle(accel_roll(s['a'] / n))
            cal.state = 'done'
        else:
            cal.refusals += 1
            cal.last_refusal = ('the robot moved during the calibration window: '
                                + ', '.join(why or ['mean gyro out of range']))
            self._cal_start_ns = None   # the next sample starts a new window

    def _track_bias(self, dt: float, a: np.ndarray, w: np.ndarray, norm: float) -> None:
        cfg = self._config
        alpha = min(1.0, dt / REST_SMOOTHING_S)
        self._rest_ema += alpha * ((w - self._bias) - self._rest_ema)
        resting = (float(np.linalg.norm(self._rest_ema)) < cfg.rest_gyro_threshold_rad_s
                   and abs(norm - cfg.gravity_m_s2) < cfg.rest_accel_threshold_m_s2)
        self._rest_time_s = self._rest_time_s + dt if resting else 0.0
        if cfg.estimate_bias and self.calibrated and self.at_rest:
            beta = min(1.0, dt / cfg.bias_time_constant_s)
            self._bias += beta * (w - self._bias)

def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)
