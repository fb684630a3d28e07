"""Benchmarks of the bag tools; each function returns numbers, none asserts anything.

- :func:`recorder_sustained_rate`: the real recorder process records IMU messages that a
  publisher in this process sends at increasing rates; the highest rate with no message
  lost is the sustained rate (msgs/s).
- :func:`analysis_time_per_minute`: reading one recorded minute of a run at the contract's
  rates and turning it into series (plus an optional analysis step), seconds per minute.
- :func:`writer_throughput`: the streaming MCAP writer alone (no ROS), msgs/s.

``make bench`` prints them (docs/benchmarks.md). The machine is noisy: compare numbers
from one run side by side.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import rclpy
from ament_index_python.packages import get_package_prefix
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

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
from rwbike_bag.errors import BagError
from rwbike_bag.qos import make_qos
from rwbike_bag.reader import BagInfo, bag_info, readable_messages
from rwbike_bag.run_topics import CONTRACT_RUN_TOPICS
from rwbike_bag.series import run_series
from rwbike_bag.writer import BagWriter, TopicSpec, write_bag
from rwbike_msgs_py import contract, convert

BENCH_TOPIC = '/bench/imu'
#: Rates tried by default (msgs/s).
DEFAULT_RATES_HZ = (500.0, 1000.0, 2000.0, 4000.0, 8000.0)


def _recorder_cmd(out: Path, *args: str) -> list[str]:
    exe = Path(get_package_prefix('rwbike_bag')) / 'lib' / 'rwbike_bag' / 'record'
    return [str(exe), '-o', str(out), '--discovery-interval', '0.2', *args]


def _publish_at(node, pub, msg, rate_hz: float, duration_s: float) -> tuple[int, float]:
    """Publish ``msg`` at ``rate_hz`` for ``duration_s`` (paced by the clock, in bursts of
    what is due); returns (messages sent, seconds taken)."""
    count = int(rate_hz * duration_s)
    start = time.perf_counter()
    for i in range(count):
        due = start + i / rate_hz
        delay = due - time.perf_counter()
        if delay > 0.0005:
            time.sleep(delay)
        msg.header.stamp.nanosec = i % 1_000_000_000
        pub.publish(msg)
    return count, time.perf_counter() - start


def recorder_sustained_rate(rates_hz: Sequence[float] = DEFAULT_RATES_HZ,
                            duration_s: float = 2.0, drain_timeout_s: float = 10.0,
                            workdir: str | os.PathLike | None = None) -> dict:
    """Record ``sensor_msgs/Imu`` at each rate with the real recorder; count what arrives.

    Parameters
    ----------
    rates_hz : sequence of float
        Publishing rates to try, increasing (msgs/s).
    duration_s : float
        How long each rate is held (s).
    drain_timeout_s : float
        How long the recorder may take to write everything after publishing stopped (s).
    workdir : path-like, optional
        Where the bags go (a temporary folder by default).

    Returns
    -------
    dict
        ``runs``: per rate ``{rate_hz, published, recorded, dropped, publish_rate_hz}``;
        ``sustained_rate_hz``: the highest rate with nothing dropped and the publisher
        keeping up (≥ 95 % of the rate), 0 if none; ``message_bytes``.
    """
    tmp = tempfile.TemporaryDirectory() if workdir is None else None
    base = Path(tmp.name if tmp else workdir)
    context = Context()
    rclpy.init(context=context)
    node = Node('bag_bench_publisher', context=context)
    spinner = SingleThreadedExecutor(context=context)
    spinner.add_node(node)
    pub = node.create_publisher(type(convert.raw_imu([0, 0, 9.81], [0, 0, 0], 0)),
                                BENCH_TOPIC, contract.STREAM_QOS)
    msg = convert.raw_imu([0.1, 0.2, 9.81], [0.01, 0.02, 0.03], 1, accel_variance=1e-3,
                          gyro_variance=1e-4)
    runs = []
    try:
        for k, rate in enumerate(rates_hz):
            out = base / f'rate_{k}'
            proc = subprocess.Popen(_recorder_cmd(out, BENCH_TOPIC), stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, start_new_session=True)
            try:
                end = time.monotonic() + 30.0
                while pub.get_subscription_count() == 0 and time.monotonic() < end:
                    spinner.spin_once(timeout_sec=0.05)
                published, took = _publish_at(node, pub, msg, rate, duration_s)
                mcap = out / f'{out.name}_0.mcap'
                end = time.monotonic() + drain_timeout_s
                while time.monotonic() < end:
                    if readable_messages(mcap).get(BENCH_TOPIC, 0) >= published:
                        break
                    spinner.spin_once(timeout_sec=0.1)
            finally:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
            try:
                recorded = bag_info(out).topics[BENCH_TOPIC].message_count
            except (BagError, KeyError):
                recorded = 0
            runs.append({'rate_hz': float(rate), 'published': published, 'recorded': recorded,
                         'dropped': published - recorded,
                         'publish_rate_hz': published / took if took > 0 else 0.0})
    finally:
        spinner.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        if tmp is not None:
            tmp.cleanup()
    ok = [r['rate_hz'] for r in runs
          if r['dropped'] == 0 and r['publish_rate_hz'] >= 0.95 * r['rate_hz']]
    return {'runs': runs, 'sustained_rate_hz': max(ok) if ok else 0.0,
            'message_bytes': len(imu_cdr(1))}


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
    print('recorder:', recorder_sustained_rate())
