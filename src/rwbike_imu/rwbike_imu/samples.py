"""Checks of raw IMU samples before a tilt estimator uses them (pure core, no ROS).

:class:`SampleGate` refuses what no estimator may use and counts it by reason (the reasons
of :data:`rwbike_imu.estimate.REJECT_REASONS`): values that are not numbers or not
finite, readings beyond the sensor's range, stamps not after the previous sample. It also
recognises a restart of time — a stamp more than ``stamp_reset_s`` *before* the previous
one (a bag replayed with ``--loop``, a simulation started again) — which is not an error:
the estimator starts again from that sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NoReturn

import numpy as np

from rwbike_imu.estimate import REJECT_REASONS, RejectedSampleError


@dataclass(frozen=True)
class CheckedSample:
    """A sample that passed the gate: integer stamp, accelerometer and gyro as arrays."""

    stamp_ns: int
    accel: np.ndarray
    gyro: np.ndarray
    #: True when time restarted with this sample: the estimator must start again.
    restart: bool


class SampleGate:
    """Refuses unusable raw samples and counts them.

    Attributes
    ----------
    rejected : dict
        Refused samples per reason of :data:`REJECT_REASONS`.
    last_rejection : str
        Why the most recent sample was refused ('' before any).
    """

    def __init__(self):
        self.rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.last_rejection = ''

    def check(self, stamp_ns, accel, gyro, last_stamp_ns: int | None, *,
              max_accel_m_s2: float, max_gyro_rad_s: float,
              stamp_reset_s: float) -> CheckedSample:
        """Check one sample against the sensor's range and the previous accepted stamp.

        Parameters
        ----------
        stamp_ns : int
            The sample's stamp (ns).
        accel, gyro : array_like, shape (3,)
            Accelerometer (m/s²) and gyro (rad/s) in the IMU frame.
        last_stamp_ns : int or None
            Stamp of the previous accepted sample (None before the first).
        max_accel_m_s2, max_gyro_rad_s : float
            Largest plausible reading per axis.
        stamp_reset_s : float
            A stamp more than this before ``last_stamp_ns`` is a restart of time.

        Returns
        -------
        CheckedSample

        Raises
        ------
        RejectedSampleError
            If the sample must not be used (counted in :attr:`rejected`).
        """
        try:
            a = np.asarray(accel, dtype=float).reshape(3)
            w = np.asarray(gyro, dtype=float).reshape(3)
            t = int(stamp_ns)
        except (TypeError, ValueError, OverflowError):
            self.reject('non_finite', f'sample is not three accelerometer and three gyro '
                                      f'numbers and an integer stamp: {accel!r}, {gyro!r}, '
                                      f'{stamp_ns!r}')
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(w))):
            self.reject('non_finite', f'sample is not finite: accel {a.tolist()}, '
                                      f'gyro {w.tolist()}')
        if np.max(np.abs(a)) > max_accel_m_s2 or np.max(np.abs(w)) > max_gyro_rad_s:
            self.reject('out_of_range',
                        f'sample beyond the sensor range (±{max_accel_m_s2:g} m/s², '
                        f'±{max_gyro_rad_s:g} rad/s): accel {a.tolist()}, gyro {w.tolist()}')
        restart = last_stamp_ns is not None and (last_stamp_ns - t) * 1e-9 > stamp_reset_s
        if not restart and last_stamp_ns is not None and t <= last_stamp_ns:
            self.reject('stamp_not_increasing',
                        f'stamp {t} ns is not after the previous sample ({last_stamp_ns} ns)')
        return CheckedSample(t, a, w, restart)

    def reject(self, reason: str, message: str) -> NoReturn:
        """Count a refusal for ``reason`` and raise it as a :class:`RejectedSampleError`."""
        self.rejected[reason] += 1
        self.last_rejection = message
        raise RejectedSampleError(reason, message)


class GatedEstimator:
    """What every estimator exposes of its :class:`SampleGate` (``self._gate``): the refusal
    counts and the latest refusal's message (settable, e.g. by a node for a wrong frame)."""

    _gate: SampleGate

    @property
    def rejected(self) -> dict:
        """Refused samples per reason of :data:`REJECT_REASONS`."""
        return self._gate.rejected

    @property
    def last_rejection(self) -> str:
        """Why the most recent sample was refused ('' before any)."""
        return self._gate.last_rejection

    @last_rejection.setter
    def last_rejection(self, message: str) -> None:
        self._gate.last_rejection = str(message)
