"""Models of the robot's sensors: the IMU on the frame and the reaction-wheel encoder.

Pure core (no ROS). The simulated plant samples these models; the values are what the real
sensors would report, in their own frames.

Frames and signs (REP-103)
--------------------------
World: x along the ground contact line (forward), y left, z up. The frame rotates about x by
the tilt θ (the paper's θ, positive in the direction in which gravity's torque
``b sin θ`` pushes it, eq. (6)); the IMU is fixed to the frame at height ``r`` above the
ground line, its axes equal to the world axes when θ = 0. A rotation by +θ about +x turns
+y towards +z, so the IMU axes in world coordinates are::

    x_imu = (1, 0, 0),  y_imu = (0, cos θ, sin θ),  z_imu = (0, -sin θ, cos θ)

(with θ > 0 the top of the frame moves towards -y, the robot leans to its right).

Accelerometer. It measures the specific force ``f = p̈ - g⃗`` with ``g⃗ = (0, 0, -g)``. The
IMU sits at ``p = r z_imu``; since ``d(y_imu)/dt = θ̇ z_imu`` and ``d(z_imu)/dt = -θ̇ y_imu``,
``p̈ = -r θ̈ y_imu - r θ̇² z_imu``. In the IMU frame::

    f_x = 0
    f_y = g sin θ - r θ̈      (gravity, and the tangential acceleration of the tilting frame)
    f_z = g cos θ - r θ̇²     (gravity, and the centripetal acceleration towards the axis)

At rest ``atan2(f_y, f_z) = θ``: the accelerometer's roll is the tilt. The IMU filters read
it so (``rwbike_imu.complementary.accel_roll``).

Gyro. The frame's angular velocity is ``θ̇ x_imu``, so ``ω = (θ̇, 0, 0)`` plus a constant bias
on x and white noise on every axis. The reaction wheel spins about an axis parallel to x but
is not what the IMU is fixed to, so its speed does not appear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Default noise of an LSM303/L3GD20-class IMU (Pololu MinIMU-9, as in the paper) at a
#: 200 Hz output rate. L3GD20: rate noise density 0.03 °/s/√Hz → ≈ 0.3 °/s rms over its
#: ~100 Hz bandwidth ≈ 0.005 rad/s. LSM303: a few mg rms → ≈ 0.03 m/s².
DEFAULT_GYRO_NOISE_STD_RAD_S = 0.005
DEFAULT_ACCEL_NOISE_STD_M_S2 = 0.03
#: A residual gyro zero-rate offset after factory trimming (0.57 °/s).
DEFAULT_GYRO_BIAS_RAD_S = 0.01
#: Height of the IMU above the ground line (m): on the frame, near the bike's centre of mass
#: (L1 = 0.25 m in Table 1).
DEFAULT_IMU_HEIGHT_M = 0.25
#: Sample rates of the simulated sensors (Hz): IMU output data rate, encoder read-out.
DEFAULT_IMU_RATE_HZ = 200.0
DEFAULT_ENCODER_RATE_HZ = 100.0
#: Encoder counts per wheel revolution: a 64-count/rev quadrature encoder on the motor shaft
#: (Pololu 37D-class metal gearmotor) times the 25:1 gear of Table 1.
DEFAULT_ENCODER_COUNTS_PER_REV = 64 * 25


def _check_nonnegative(value, name: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f'{name} must be a finite number >= 0, got {value!r}')
    return v


def specific_force(tilt: float, tilt_rate: float, tilt_acc: float, imu_height_m: float,
                   gravity_m_s2: float) -> np.ndarray:
    """Specific force measured by the accelerometer on the tilting frame, IMU frame (m/s²).

    Parameters
    ----------
    tilt, tilt_rate, tilt_acc : float
        θ (rad), θ̇ (rad/s), θ̈ (rad/s²).
    imu_height_m : float
        Height ``r`` of the IMU above the ground contact line (m).
    gravity_m_s2 : float
        g (m/s²).

    Returns
    -------
    numpy.ndarray, shape (3,)
        ``(0, g sin θ - r θ̈, g cos θ - r θ̇²)`` (see the module docstring for the derivation).
    """
    return np.array([
        0.0,
        gravity_m_s2 * math.sin(tilt) - imu_height_m * tilt_acc,
        gravity_m_s2 * math.cos(tilt) - imu_height_m * tilt_rate ** 2,
    ])


#: The stream of a seed (``default_rng([seed, stream])``) the noise of the free run comes
#: from when it restarts at the release (:func:`noise_sources`).
RELEASE_NOISE_STREAM = 1


def noise_sources(seed: int, from_release: bool = False
                  ) -> tuple[np.random.Generator, np.random.Generator | None]:
    """The ``rng`` and ``release_rng`` of an :class:`ImuModel` for a noise seed.

    With ``from_release`` the free run's noise has a stream of its own (the seed's stream
    ``RELEASE_NOISE_STREAM``), so two plants given the same seed, however long each held the
    bike, read the same noise from the release on: a paired comparison of realtime runs.
    """
    rng = np.random.default_rng(seed)
    return rng, (np.random.default_rng([seed, RELEASE_NOISE_STREAM]) if from_release else None)


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading in the IMU frame: accelerometer (m/s²) and gyro (rad/s), shape (3,)."""

    accel: np.ndarray
    gyro: np.ndarray


class ImuModel:
    """Accelerometer and gyro on the frame, with a constant gyro bias and white noise.

    Parameters
    ----------
    imu_height_m : float
        Height of the IMU above the ground line (m), ≥ 0.
    gravity_m_s2 : float
        g (m/s²), > 0.
    gyro_bias_rad_s : float
        Constant offset added to the gyro's x axis (the tilt axis), rad/s.
    gyro_noise_std_rad_s, accel_noise_std_m_s2 : float
        Standard deviation of the white noise on each gyro / accelerometer axis, ≥ 0
        (0 gives exact readings).
    rng : numpy.random.Generator
        Source of the noise; a seeded generator makes runs reproducible. Six normal draws
        are taken per sample, whatever the standard deviations, so the sequence does not
        depend on which noise is switched off.
    release_rng : numpy.random.Generator, optional
        Source of the noise from :meth:`on_release` on (the bike let go), instead of going
        on with ``rng``: the noise of the free run is then the same however many samples the
        hold took (:func:`noise_sources`).
    """

    def __init__(self, imu_height_m: float, gravity_m_s2: float, gyro_bias_rad_s: float,
                 gyro_noise_std_rad_s: float, accel_noise_std_m_s2: float,
                 rng: np.random.Generator, release_rng: np.random.Generator | None = None):
        self.imu_height_m = _check_nonnegative(imu_height_m, 'imu_height_m')
        if not (math.isfinite(gravity_m_s2) and gravity_m_s2 > 0):
            raise ValueError(f'gravity_m_s2 must be a finite number > 0, got {gravity_m_s2!r}')
        self.gravity_m_s2 = float(gravity_m_s2)
        if not math.isfinite(gyro_bias_rad_s):
            raise ValueError(f'gyro_bias_rad_s must be finite, got {gyro_bias_rad_s!r}')
        self.gyro_bias_rad_s = float(gyro_bias_rad_s)
        self.gyro_noise_std_rad_s = _check_nonnegative(gyro_noise_std_rad_s,
                                                       'gyro_noise_std_rad_s')
        self.accel_noise_std_m_s2 = _check_nonnegative(accel_noise_std_m_s2,
                                                       'accel_noise_std_m_s2')
        self.rng = rng
        self.release_rng = release_rng

    def on_release(self) -> None:
        """The bike is let go: the noise goes on from ``release_rng`` when there is one."""
        if self.release_rng is not None:
            self.rng, self.release_rng = self.release_rng, None

    def sample(self, tilt: float, tilt_rate: float, tilt_acc: float) -> ImuSample:
        """Read the IMU for the frame's tilt, tilt rate and tilt acceleration."""
        noise = self.rng.standard_normal(6)
        accel = specific_force(tilt, tilt_rate, tilt_acc, self.imu_height_m,
                               self.gravity_m_s2) + self.accel_noise_std_m_s2 * noise[:3]
        gyro = np.array([tilt_rate + self.gyro_bias_rad_s, 0.0, 0.0]) \
            + self.gyro_noise_std_rad_s * noise[3:]
        return ImuSample(accel=accel, gyro=gyro)


@dataclass(frozen=True)
class EncoderSample:
    """One encoder reading: wheel angle (rad, quantised) and wheel speed (rad/s)."""

    angle: float
    speed: float
    count: int


class EncoderModel:
    """Incremental encoder on the reaction wheel (angle relative to the frame).

    The count is ``floor(φ / Δ + 1/2)`` with ``Δ = 2π / counts_per_rev`` (the count is 0 at
    φ = 0 and the angle error is within ±Δ/2); the angle reported is ``count · Δ``. The speed
    is what firmware computes from the counts: the difference of the quantised angle to the
    previous reading over the time between the two readings, so its resolution is
    ``Δ / dt`` (0.39 rad/s at 1600 counts/rev and 100 Hz). The first reading has no
    predecessor: its speed is the true speed rounded to that resolution.

    Parameters
    ----------
    counts_per_rev : int
        Counts per wheel revolution (≥ 1); default :data:`DEFAULT_ENCODER_COUNTS_PER_REV`.
    nominal_period_s : float
        The usual time between readings (s); sets the speed resolution of the first reading.
    """

    def __init__(self, counts_per_rev: int = DEFAULT_ENCODER_COUNTS_PER_REV,
                 nominal_period_s: float = 0.01):
        if isinstance(counts_per_rev, bool) or not isinstance(counts_per_rev, (int, np.integer)) \
                or counts_per_rev < 1:
            raise ValueError(f'counts_per_rev must be an integer >= 1, got {counts_per_rev!r}')
        self.counts_per_rev = int(counts_per_rev)
        self.resolution_rad = 2.0 * math.pi / self.counts_per_rev
        if not (math.isfinite(nominal_period_s) and nominal_period_s > 0):
            raise ValueError(f'nominal_period_s must be a finite number > 0, got '
                             f'{nominal_period_s!r}')
        self.nominal_period_s = float(nominal_period_s)
        self._last: tuple[int, int] | None = None  # (stamp_ns, count)

    def restart(self) -> None:
        """Forget the previous reading: the next speed is not a difference across a jump."""
        self._last = None

    def count(self, angle: float) -> int:
        """Encoder count for the wheel angle ``angle`` (rad)."""
        return int(math.floor(angle / self.resolution_rad + 0.5))

    def sample(self, stamp_ns: int, angle: float, speed: float) -> EncoderSample:
        """Read the encoder at time ``stamp_ns`` for the true angle (rad) and speed (rad/s).

        Raises
        ------
        ValueError
            If ``stamp_ns`` is not after the previous reading's.
        """
        count = self.count(angle)
        if self._last is None:
            step = self.resolution_rad / self.nominal_period_s
            measured = round(speed / step) * step
        else:
            last_ns, last_count = self._last
            if stamp_ns <= last_ns:
                raise ValueError(f'encoder stamp {stamp_ns} ns is not after the previous '
                                 f'reading ({last_ns} ns)')
            measured = (count - last_count) * self.resolution_rad / ((stamp_ns - last_ns) * 1e-9)
        self._last = (int(stamp_ns), count)
        return EncoderSample(angle=count * self.resolution_rad, speed=float(measured),
                             count=count)
