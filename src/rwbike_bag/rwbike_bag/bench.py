"""Benchmarks of the bag tools; each function returns numbers, none asserts anything.

- :func:`analysis_time_per_minute`: reading one recorded minute of a run at the contract's
  rates and turning it into series (plus an optional analysis step), seconds per minute.
- :func:`writer_throughput`: the streaming MCAP writer alone (no ROS), msgs/s.

``make bench`` prints them, beside the recorder's sustained rate (the recorder process and
a publisher: ``rwbike_bringup/bench/bags.py``; docs/benchmarks.md). The machine is noisy:
compare numbers from one run side by side.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from rwbike_bag.cdr import (
    CLOCK,
    DIAGNOSTIC_ARRAY,
    FLOAT64,
    IMU,
    JOINT_STATE,
    StatusSpec,
    clock_cdr,
    diagnostics_cdr,
    float64_cdr,
    imu_cdr,
    joint_state_cdr,
)
from rwbike_bag.qos import make_qos
from rwbike_bag.reader import BagInfo
from rwbike_bag.run_topics import CONTRACT_RUN_TOPICS
from rwbike_bag.series import run_series
from rwbike_bag.writer import BagWriter, TopicSpec, write_bag
from rwbike_msgs_py import contract

#: The topic of the benchmarks' messages.
BENCH_TOPIC = '/bench/imu'


def write_run_like_bag(path, minutes: float = 1.0) -> BagInfo:
    """A synthetic recorded run at the contract's rates, for timing the analysis.

    ``state/true``, ``state/estimate``, ``wheel/joint_states`` and ``motor/voltage_cmd`` at
    100 Hz, ``imu/data_raw`` and ``imu/data`` at 200 Hz, ``/clock`` with every IMU sample,
    ``/diagnostics`` at 1 Hz; a damped tilt oscillation.
    """
    joints = (contract.TILT_JOINT, contract.WHEEL_JOINT)
    n_imu = int(minutes * 60 * 200)
    t0 = 1_000_000_000
    specs = [TopicSpec('/' + t, m, (make_qos(),)) for t, m in (
        (contract.TRUE_STATE_TOPIC, JOINT_STATE), (contract.ESTIMATE_TOPIC, JOINT_STATE),
        (contract.WHEEL_TOPIC, JOINT_STATE), (contract.VOLTAGE_TOPIC, FLOAT64),
        (contract.IMU_RAW_TOPIC, IMU), (contract.IMU_TOPIC, IMU))]
    specs += [TopicSpec(contract.CLOCK_TOPIC, CLOCK),
              TopicSpec(contract.DIAGNOSTICS_TOPIC, DIAGNOSTIC_ARRAY)]

    def records():
        for i in range(n_imu):
            t = t0 + i * 5_000_000
            yield '/' + contract.IMU_RAW_TOPIC, t, imu_cdr(t)
            yield '/' + contract.IMU_TOPIC, t, imu_cdr(t)
            yield contract.CLOCK_TOPIC, t, clock_cdr(t)
            if i % 2 == 0:
                s = i * 0.005
                tilt = 0.05 * math.exp(-s) * math.cos(5 * s)
                state = joint_state_cdr(t, joints, (tilt, 0.0), (0.0, 10 * tilt))
                yield '/' + contract.TRUE_STATE_TOPIC, t, state
                yield '/' + contract.ESTIMATE_TOPIC, t, state
                yield '/' + contract.WHEEL_TOPIC, t, joint_state_cdr(
                    t, joints[1:], (0.0,), (10 * tilt,))
                yield '/' + contract.VOLTAGE_TOPIC, t + 1, float64_cdr(-100 * tilt)
            if i % 200 == 0:
                yield contract.DIAGNOSTICS_TOPIC, t, diagnostics_cdr(t, [StatusSpec(
                    'controller', 0, 'ok', 'c', {contract.DIAG_KEY_STRATEGY: 'lqr',
                                                 contract.DIAG_KEY_FAULT: ''})])

    return write_bag(path, specs, records())


def analysis_time_per_minute(minutes: float = 1.0, repeats: int = 3,
                             analyze: Callable[[Path], object] | None = None) -> dict:
    """Time to analyse one recorded minute (s per minute of run).

    Parameters
    ----------
    minutes : float
        Length of the synthetic run (min).
    repeats : int
        Timed repetitions; the best is reported.
    analyze : callable, optional
        ``analyze(path)`` to time, e.g. ``rwbike analyze``'s ``analyze_bag``; by default
        :func:`rwbike_bag.series.run_series` with the contract's names (reading + series).

    Returns
    -------
    dict
        ``s_per_minute`` (best), ``all_s`` (every repetition, s), ``messages``,
        ``bag_bytes``.
    """
    step = analyze or (lambda p: run_series(p, CONTRACT_RUN_TOPICS))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'minute'
        info = write_run_like_bag(path, minutes)
        times = []
        for _ in range(max(1, repeats)):
            start = time.perf_counter()
            step(path)
            times.append(time.perf_counter() - start)
        size = sum(f.stat().st_size for f in info.files)
    return {'s_per_minute': min(times) / minutes, 'all_s': times,
            'messages': info.message_count, 'bag_bytes': size}


def writer_throughput(messages: int = 50_000) -> dict:
    """Messages per second the streaming writer takes (IMU-sized, no ROS)."""
    data = imu_cdr(1)
    with tempfile.TemporaryDirectory() as tmp:
        writer = BagWriter(Path(tmp) / 'w')
        writer.add_topic(BENCH_TOPIC, IMU)
        start = time.perf_counter()
        for i in range(messages):
            writer.write(BENCH_TOPIC, 1_000 + i, data)
        writer.close()
        took = time.perf_counter() - start
    return {'msgs_per_s': messages / took, 'messages': messages, 'message_bytes': len(data)}


if __name__ == '__main__':
    print('writer:', writer_throughput())
    print('analysis:', analysis_time_per_minute())
