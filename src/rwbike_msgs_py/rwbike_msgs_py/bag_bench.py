"""Benchmarks of the bag tools; each function returns numbers, none asserts anything.

- :func:`analysis_time_per_minute`: reading one recorded minute of a run at the contract's
  rates and turning it into series (plus an optional analysis step), seconds per minute.
- :func:`writer_throughput`: the streaming MCAP writer alone (no ROS), msgs/s.

``make bench`` prints them, beside the recorder's sustained rate (the recorder process and
a publisher: ``rwbike_bringup/bench/bags.py``). The machine is noisy: compare numbers from
one run side by side.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from rwbike_msgs_py import bag, contract

#: The topic of the benchmarks' messages.
BENCH_TOPIC = '/bench/imu'


def _contract_topics() -> bag.RunTopics:
    return bag.RunTopics(
        true_state=contract.TRUE_STATE_TOPIC, estimate=contract.ESTIMATE_TOPIC,
        wheel=contract.WHEEL_TOPIC, voltage=contract.VOLTAGE_TOPIC,
        diagnostics=contract.DIAGNOSTICS_TOPIC, clock=contract.CLOCK_TOPIC,
        tilt_joint=contract.TILT_JOINT, wheel_joint=contract.WHEEL_JOINT,
        diag_key_strategy=contract.DIAG_KEY_STRATEGY, diag_key_fault=contract.DIAG_KEY_FAULT)


def write_run_like_bag(path, minutes: float = 1.0) -> bag.BagInfo:
    """A synthetic recorded run at the contract's rates, for timing the analysis.

    ``state/true``, ``state/estimate``, ``wheel/joint_states`` and ``motor/voltage_cmd`` at
    100 Hz, ``imu/data_raw`` and ``imu/data`` at 200 Hz, ``/clock`` with every IMU sample,
    ``/diagnostics`` at 1 Hz; a damped tilt oscillation.
    """
    import math

    joints = (contract.TILT_JOINT, contract.WHEEL_JOINT)
    n_imu = int(minutes * 60 * 200)
    t0 = 1_000_000_000
    specs = [bag.TopicSpec('/' + t, m, (bag.make_qos(),)) for t, m in (
        (contract.TRUE_STATE_TOPIC, bag.JOINT_STATE), (contract.ESTIMATE_TOPIC, bag.JOINT_STATE),
        (contract.WHEEL_TOPIC, bag.JOINT_STATE), (contract.VOLTAGE_TOPIC, bag.FLOAT64),
        (contract.IMU_RAW_TOPIC, bag.IMU), (contract.IMU_TOPIC, bag.IMU))]
    specs += [bag.TopicSpec(contract.CLOCK_TOPIC, bag.CLOCK),
              bag.TopicSpec(contract.DIAGNOSTICS_TOPIC, bag.DIAGNOSTIC_ARRAY)]

    def records():
        for i in range(n_imu):
            t = t0 + i * 5_000_000
            yield '/' + contract.IMU_RAW_TOPIC, t, bag.imu_cdr(t)
            yield '/' + contract.IMU_TOPIC, t, bag.imu_cdr(t)
            yield contract.CLOCK_TOPIC, t, bag.clock_cdr(t)
            if i % 2 == 0:
                s = i * 0.005
                tilt = 0.05 * math.exp(-s) * math.cos(5 * s)
                state = bag.joint_state_cdr(t, joints, (tilt, 0.0), (0.0, 10 * tilt))
                yield '/' + contract.TRUE_STATE_TOPIC, t, state
                yield '/' + contract.ESTIMATE_TOPIC, t, state
                yield '/' + contract.WHEEL_TOPIC, t, bag.joint_state_cdr(
                    t, joints[1:], (0.0,), (10 * tilt,))
                yield '/' + contract.VOLTAGE_TOPIC, t + 1, bag.float64_cdr(-100 * tilt)
            if i % 200 == 0:
                yield contract.DIAGNOSTICS_TOPIC, t, bag.diagnostics_cdr(t, [bag.StatusSpec(
                    'controller', 0, 'ok', 'c', {contract.DIAG_KEY_STRATEGY: 'lqr',
                                                 contract.DIAG_KEY_FAULT: ''})])

    return bag.write_bag(path, specs, records())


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
        :func:`rwbike_msgs_py.bag.run_series` with the contract's names (reading + series).

    Returns
    -------
    dict
        ``s_per_minute`` (best), ``all_s`` (every repetition, s), ``messages``,
        ``bag_bytes``.
    """
    topics = _contract_topics()
    step = analyze or (lambda p: bag.run_series(p, topics))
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
    data = bag.imu_cdr(1)
    with tempfile.TemporaryDirectory() as tmp:
        writer = bag.BagWriter(Path(tmp) / 'w')
        writer.add_topic(BENCH_TOPIC, bag.IMU)
        start = time.perf_counter()
        for i in range(messages):
            writer.write(BENCH_TOPIC, 1_000 + i, data)
        writer.close()
        took = time.perf_counter() - start
    return {'msgs_per_s': messages / took, 'messages': messages, 'message_bytes': len(data)}


if __name__ == '__main__':
    print('writer:', writer_throughput())
    print('analysis:', analysis_time_per_minute())
