"""The bench's ``bags`` section: the recorder's sustained rate, analysis time, the writer.

- :func:`recorder_sustained_rate`: the real recorder process (started by the one process
  starter, :class:`rwbike_bringup.processes.ProcessGroup`) records IMU messages that a
  probe in this process (:class:`rwbike_bringup.probe.Probe`) publishes at increasing
  rates; the highest rate with no message lost is the sustained rate (msgs/s).
- the analysis time per recorded minute: ``rwbike analyze``'s
  (:func:`rwbike_bringup.analysis.analyze_bag`) and the reading alone, on a synthetic run
  at the contract's rates (:func:`rwbike_msgs_py.bag_bench.analysis_time_per_minute`);
- the streaming MCAP writer alone (:func:`rwbike_msgs_py.bag_bench.writer_throughput`).

``docs/benchmarks.md`` (bags) says how to read them.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from rwbike_bringup.analysis import analyze_bag
from rwbike_bringup.bench.framework import Section, ensure_isolation
from rwbike_bringup.probe import Probe
from rwbike_bringup.processes import ProcessGroup
from rwbike_bringup.recorder import record_command
from rwbike_msgs_py import bag, bag_bench, contract, convert

#: The topic the recorder's benchmark publishes on.
BENCH_TOPIC = bag_bench.BENCH_TOPIC
#: Rates tried by default (msgs/s).
DEFAULT_RATES_HZ = (500.0, 1000.0, 2000.0, 4000.0, 8000.0)
#: The recorder's discovery period in the benchmark (s).
RECORDER_DISCOVERY_S = 0.2
#: Longest wait (wall) for the recorder to subscribe, and for it to end after SIGINT (s).
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 20.0


def _publish_at(pub, msg, rate_hz: float, duration_s: float) -> tuple[int, float]:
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
        Where the bags and the recorder's logs go (a temporary folder by default).

    Returns
    -------
    dict
        ``runs``: per rate ``{rate_hz, published, recorded, dropped, publish_rate_hz}``;
        ``sustained_rate_hz``: the highest rate with nothing dropped and the publisher
        keeping up (≥ 95 % of the rate), 0 if none; ``message_bytes``.
    """
    tmp = tempfile.TemporaryDirectory() if workdir is None else None
    base = Path(tmp.name if tmp else workdir)
    probe = Probe('bag_bench_publisher')
    msg = convert.raw_imu([0.1, 0.2, 9.81], [0.01, 0.02, 0.03], 1, accel_variance=1e-3,
                          gyro_variance=1e-4)
    pub = probe.node.create_publisher(type(msg), BENCH_TOPIC, contract.STREAM_QOS)
    runs = []
    try:
        for k, rate in enumerate(rates_hz):
            out = base / f'rate_{k}'
            group = ProcessGroup(base / 'logs')
            group.start_command(f'record-{k}', record_command(
                out, [BENCH_TOPIC], discovery_interval_s=RECORDER_DISCOVERY_S))
            try:
                probe.wait(lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S)
                published, took = _publish_at(pub, msg, rate, duration_s)
                mcap = out / f'{out.name}_0.mcap'
                probe.wait(lambda m=mcap, n=published:
                           bag.readable_messages(m).get(BENCH_TOPIC, 0) >= n, drain_timeout_s)
            finally:
                group.stop_all(timeout_s=STOP_TIMEOUT_S)
            try:
                recorded = bag.bag_info(out).topics[BENCH_TOPIC].message_count
            except (bag.BagError, KeyError):
                recorded = 0
            runs.append({'rate_hz': float(rate), 'published': published, 'recorded': recorded,
                         'dropped': published - recorded,
                         'publish_rate_hz': published / took if took > 0 else 0.0})
    finally:
        probe.close()
        if tmp is not None:
            tmp.cleanup()
    ok = [r['rate_hz'] for r in runs
          if r['dropped'] == 0 and r['publish_rate_hz'] >= 0.95 * r['rate_hz']]
    return {'runs': runs, 'sustained_rate_hz': max(ok) if ok else 0.0,
            'message_bytes': len(bag.imu_cdr(1))}


def bags_section(options: argparse.Namespace) -> list:
    """The ``bags`` bench section: recorder sustained rate, analysis time, writer throughput.

    ``options.quick`` tries fewer rates for less time.
    """
    domain = ensure_isolation()
    if options.quick:
        rates, hold_s, minutes, repeats, messages = (500.0, 2000.0), 0.5, 0.25, 1, 10_000
    else:
        rates, hold_s, minutes, repeats = DEFAULT_RATES_HZ, 2.0, 1.0, 3
        messages = 50_000
    recorder = recorder_sustained_rate(rates_hz=rates, duration_s=hold_s)
    analysis = bag_bench.analysis_time_per_minute(minutes=minutes, repeats=repeats,
                                                  analyze=analyze_bag)
    reading = bag_bench.analysis_time_per_minute(minutes=minutes, repeats=repeats)
    writer = bag_bench.writer_throughput(messages)
    sustained = recorder['sustained_rate_hz']
    top = sustained >= max(rates)
    summary = Section(
        name='bags', title='bags: recorder, analysis, writer',
        columns=['item', 'value', 'unit'],
        rows=[
            {'item': 'recorder sustained rate (no drops)' + (' >=' if top else ''),
             'value': float(sustained), 'unit': 'msgs/s'},
            {'item': 'rwbike analyze per recorded minute', 'value': analysis['s_per_minute'],
             'unit': 's/min'},
            {'item': 'reading + series alone (bag.run_series)', 'value': reading['s_per_minute'],
             'unit': 's/min'},
            {'item': 'bag writer alone (no ROS)', 'value': writer['msgs_per_s'],
             'unit': 'msgs/s'},
        ],
        notes=[
            f'recorder: the real recorder process records sensor_msgs/Imu '
            f'({recorder["message_bytes"]} B serialized) that a publisher sends at each '
            f'rate for {hold_s:g} s; the highest rate with every message in the bag and the '
            'publisher keeping up (>= 95 %) counts' + (' (it is the highest tried: the '
                                                       'sustained rate is at least that)'
                                                       if top else '') + '.',
            f'analysis: {minutes:g} min of a run at the contract\'s rates '
            f'({analysis["messages"]} messages, {analysis["bag_bytes"] / 1e6:.2f} MB), best '
            f'of {repeats}, divided by its length; reading + series is the bag reading part '
            'alone (rwbike_msgs_py.bag.run_series).',
            f'writer: {writer["messages"]} IMU-sized messages through the MCAP writer.',
            f'ROS_DOMAIN_ID {domain}.',
        ])
    runs = Section(
        name='bags', title='bags: recorder runs (one recorder process per rate)',
        columns=['rate_hz', 'published', 'recorded', 'dropped', 'publish_rate_hz'],
        rows=recorder['runs'])
    return [summary, runs]
