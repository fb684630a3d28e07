"""The checks of a study's run: is its bag the whole, clean, lockstep run?

After each attempt the bag is read (:func:`rwbike_bringup.analysis.analyze_bag`) and
checked: the first tilt sample at the start time, the release of the held bike at the end
of the minimum hold (:func:`check_complete`), one command per period from t_0 on, no
control tick that the controller had to compute without its samples (its diagnostics
count them, :func:`check_clean`) and, for IMU sensing, a filter that had finished its
calibration when the bike was let go (:func:`check_calibrated`). A run that fails a check
raises :class:`RunError` and is run again (:mod:`.runner`); what is reported is always a
clean lockstep run, the same whenever it is run. :func:`outcome` names what the bike did.

docs/reproduction.md (The study over ROS 2).
"""

from __future__ import annotations

import math

import numpy as np

from rwbike_bag.reader import read_messages
from rwbike_bringup.study.spec import (
    MIN_HOLD_S,
    START_TIME_S,
    TRUTH_RATE_HZ,
    RunSpec,
)
from rwbike_control.supervisor_config import SupervisorConfig
from rwbike_control.supervisor_output import FAULT_FALLEN
from rwbike_msgs_py import contract, convert


class RunError(Exception):
    """An attempt of a run did not give a complete, clean bag (the message says why)."""


#: A run fell when its tilt went beyond the supervisor's fall limit (rad).
FALL_TILT_RAD = math.radians(SupervisorConfig().fall_tilt_limit_deg)


def outcome(analysis: dict, max_abs_tilt_rad: float) -> str:
    """'fell', 'settled' (within the ±2 % band) or 'upright' (balanced, not in the band)."""
    if max_abs_tilt_rad > FALL_TILT_RAD or any(f['fault'] == FAULT_FALLEN
                                               for f in analysis['faults']):
        return 'fell'
    settling = analysis['criteria']['settling_time_s']
    return 'settled' if settling is not None and math.isfinite(settling) else 'upright'


def check_complete(spec: RunSpec, series) -> None:
    """Raise :class:`RunError` unless the bag holds the whole run.

    The first tilt sample (the held bike) must be stamped at the start time, the plant must
    have let go at the start time + the minimum hold (t_0: the controller was ready by
    then), and from t_0 on there must be a sample every truth period up to the end and a
    command for every control period.
    """
    start_ns = int(round(START_TIME_S * 1e9))
    release_ns = int(round((START_TIME_S + MIN_HOLD_S) * 1e9))
    expected_samples = int(round(spec.duration_s * TRUTH_RATE_HZ)) + 1
    if series.first_ns != start_ns:
        raise RunError(f'incomplete recording: the first tilt sample is stamped '
                        f'{series.first_ns / 1e9:.3f} s, the run started at {START_TIME_S:g} s')
    if series.t0_source != 'release' or series.t0_ns != release_ns:
        raise RunError(f'the plant let go of the bike at {series.t0_ns / 1e9:.3f} s '
                       f'({series.t0_source}), expected {release_ns / 1e9:g} s: the '
                       f'controller was not ready by the end of the minimum hold')
    if series.t_tilt_s.size < expected_samples:
        raise RunError(f'incomplete recording: {series.t_tilt_s.size} tilt samples, '
                        f'expected {expected_samples}')
    if series.voltage_v.size < spec.periods or series.t_voltage_s[0] > 1e-9:
        first = f'{series.t_voltage_s[0]:.3f} s' if series.voltage_v.size else '-'
        raise RunError(f'incomplete recording: {series.voltage_v.size} commands (the first '
                        f'at {first}), expected {spec.periods} from 0 s')


def filter_calibration(series) -> dict | None:
    """The IMU filter's last report at or before t_0: its calibration and gyro bias.

    ``{'state', 'gyro_bias_x_rad_s', 'gyro_bias_std_rad_s', 't_s'}`` (``t_s`` ≤ 0, from
    t_0; the standard deviation is NaN for an estimator that reports none), or None when the
    bag has no report of the filter before t_0.
    """
    before = [e for e in series.diagnostics if e.t_s <= 1e-9 and 'calibration' in e.values]
    if not before:
        return None
    last = before[-1]
    return {'state': last.values['calibration'], 't_s': last.t_s,
            'gyro_bias_x_rad_s': float(last.values.get('gyro_bias_x_rad_s', 'nan')),
            'gyro_bias_std_rad_s': float(last.values.get('gyro_bias_std_rad_s', 'nan'))}


def check_calibrated(spec: RunSpec, series) -> dict | None:
    """For an IMU run, the filter's calibration at t_0 (:func:`filter_calibration`);
    :class:`RunError` unless it was done by then (None for ideal sensing)."""
    if spec.sensing != 'imu':
        return None
    cal = filter_calibration(series)
    if cal is None or cal['state'] != 'done':
        raise RunError(f'the IMU filter was not calibrated when the plant let go of the bike '
                       f'(its last report before t_0: {cal})')
    return cal


#: Counters of the controller's diagnostics that say a tick was computed without its
#: samples (``rwbike_control.controller_node``); any of them > 0 spoils a lockstep run.
STALE_COUNTERS = ('stale_ticks', 'fault_no_input', 'fault_stale_input')


def check_clean(series) -> None:
    """Raise :class:`RunError` if the controller reported a tick without its samples.

    In lockstep every tick is computed from the samples stamped at its time; a tick that
    ran on the stale timeout instead (a sample lost at the start, or delivered later than
    the timeout on a loaded machine) gives a run that depends on the timing, not a
    reproduction.
    """
    worst: dict[str, int] = {}
    last_fault = ''
    for event in series.diagnostics:
        for key in STALE_COUNTERS:
            try:
                value = int(float(event.values.get(key, '0')))
            except ValueError:
                continue
            if value > worst.get(key, 0):
                worst[key] = value
                last_fault = event.values.get('last_fault', '') or last_fault
    if worst:
        counts = ', '.join(f'{k} {v}' for k, v in worst.items())
        raise RunError(f'not a clean lockstep run: the controller computed ticks without '
                       f'their samples ({counts}; last fault: {last_fault or "-"})')


#: Windows of the estimator's tilt error in the report (s from t_0).
ERROR_WINDOWS_S = ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 3.0))


def _tilts_by_stamp(messages) -> dict[int, float]:
    # The contract's conversions read the decoded bag messages as they read rclpy's.
    tilts = {}
    for m in messages:
        tilts.setdefault(convert.stamp_to_ns(m.message.header.stamp),
                         float(convert.joint_state_to_state(m.message)[0]))
    return tilts


def estimator_error(bag_dir, t0_ns: int) -> list[dict]:
    """The tilt estimator's error over the run: ``state/estimate`` − ``state/true`` at the
    same stamps, per window of :data:`ERROR_WINDOWS_S` (from t_0, ``t0_ns``).

    Returns
    -------
    list of dict
        ``{'from_s', 'to_s', 'samples', 'mean_rad', 'max_abs_rad'}`` per window (NaN
        figures for a window without samples).
    """
    true_topic, est_topic = (f'/{contract.TRUE_STATE_TOPIC}', f'/{contract.ESTIMATE_TOPIC}')
    truth = _tilts_by_stamp(read_messages(bag_dir, [true_topic], decode=True))
    estimate = _tilts_by_stamp(read_messages(bag_dir, [est_topic], decode=True))
    stamps = sorted(set(truth) & set(estimate))
    t_s = (np.array(stamps, dtype=np.int64) - t0_ns) * 1e-9
    error = np.array([estimate[k] - truth[k] for k in stamps])
    rows = []
    for lo, hi in ERROR_WINDOWS_S:
        e = error[(t_s >= lo) & (t_s < hi)] if stamps else np.array([])
        rows.append({'from_s': lo, 'to_s': hi, 'samples': int(e.size),
                     'mean_rad': float(e.mean()) if e.size else math.nan,
                     'max_abs_rad': float(np.abs(e).max()) if e.size else math.nan})
    return rows
