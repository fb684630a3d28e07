"""The bench's ``ros`` section: the ROS 2 loop's figures, printed, never asserted.

Every figure comes from the installed executables in their own processes
(:mod:`rwbike_bringup.loop`, on the one process starter) and from real messages that a
probe node in the bench process (:class:`rwbike_bringup.probe.Probe`) receives, with their
DDS source and reception stamps; the statistics are :mod:`rwbike_bringup.bench.stats`.
Start-up and DDS discovery are left out of every figure; in both modes the plant starts
first and the other nodes once the probe is connected to it, so the probe sees each run
from its start.

- :func:`lockstep_run`: the real-time factor of a lockstep run (the plant's first
  ``/clock`` to its ``finished`` report), beside the plant's own figure and the controller's
  solve times.
- :func:`realtime_run`: what the probe receives of a realtime run with ideal sensing: the
  sensor-to-command latency (each command paired with the ``state/true`` sample it was
  computed from, split into the wait for the tick, the computation and the transport) and
  the period jitter of the commands and the ticks, beside two plain 100 Hz loops
  (:mod:`rwbike_bringup.bench.references`) over the same window.

How each figure is measured and read: docs/benchmarks.md (ros).
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from rwbike_bringup.bench.framework import BenchError, Section, ensure_isolation
from rwbike_bringup.bench.references import References
from rwbike_bringup.bench.stats import (
    in_window,
    interval_stats,
    latency_stats,
    match_commands,
)
from rwbike_bringup.loop import prepare_loop
from rwbike_bringup.probe import Probe, deep
from rwbike_msgs_py import contract, convert
from rwbike_msgs_py.timing import CONTROL_PERIOD_S

#: The control period of the loop (plant.yaml, controller.yaml), s.
PERIOD_S = CONTROL_PERIOD_S
#: (strategy, sensing) of the lockstep runs.
LOCKSTEP_CASES = (('lqr', 'ideal'), ('lmpc', 'ideal'), ('nmpc', 'ideal'), ('lqr', 'imu'))
#: Strategies of the realtime runs (ideal sensing).
REALTIME_STRATEGIES = ('lqr', 'lmpc', 'nmpc')
#: Initial tilt of every run (deg): the bike balances and the strategies have work to do.
TILT_DEG = 2.0
#: Realtime: the first part of the run left out (the controller's first ticks), s.
WARMUP_S = 0.5
#: Longest wait (wall) for the processes to start and find each other, s.
START_TIMEOUT_S = 60.0
#: Longest wait (wall) after the plant's end for the controller's report of the whole run, s.
LAST_REPORT_WAIT_S = 5.0


def _info_ns(info, key: str) -> int:
    """A stamp of a message's DDS info (ns); the local clock if the middleware gave none."""
    value = info.get(key, 0) if isinstance(info, dict) else 0
    return int(value) if value else time.time_ns()


def _run_loop(loop, probe: Probe, duration_s: float, what: str, plant_subs=(),
              last_report=lambda: True) -> dict:
    """Start the loop, spin the probe until the plant ends, stop everything; exit codes.

    The plant starts first; the other nodes only once each of ``plant_subs`` (the probe's
    subscriptions to the plant) is connected to it. The plant waits for the controller, so
    the probe then sees the run from its start (DDS discovery between two processes takes
    from milliseconds to seconds here). After the plant's end the probe goes on until
    ``last_report()`` holds (at most :data:`LAST_REPORT_WAIT_S`).
    """
    try:
        loop.start('plant')
        if not probe.wait(lambda: all(s.get_publisher_count() >= 1 for s in plant_subs)
                          or loop.processes['plant'].poll() is not None, START_TIMEOUT_S):
            raise BenchError(f'{what}: the probe did not connect to the plant within '
                             f'{START_TIMEOUT_S:.0f} s')
        loop.start()
        # Start-up and discovery take seconds here (two shared cores); the run itself at
        # least a fraction of its simulated time.
        timeout_s = START_TIMEOUT_S + 5.0 * duration_s
        # The run is over when the plant ends; a node that dies ends it too (no point in
        # waiting for a plant that waits for it).
        probe.wait(lambda: any(p.poll() is not None for p in loop.processes.values()),
                   timeout_s)
        died = [n for n, p in loop.processes.items() if n != 'plant' and p.poll() is not None]
        ended = loop.processes['plant'].poll() is not None
        # Whatever the nodes published last is still on its way to the probe.
        probe.spin_for(0.3)
        if ended and not died:
            probe.wait(last_report, LAST_REPORT_WAIT_S)
    finally:
        codes = loop.stop()
    if died or not ended or codes.get('plant') != 0:
        tails = loop.log_tails(1500)
        if died:
            state = f'{", ".join(died)} ended before the plant'
        elif not ended:
            state = f'the plant did not end within {timeout_s:.0f} s'
        else:
            state = f'the plant ended with status {codes.get("plant")}'
        raise BenchError(f'{what}: {state} (exit codes {codes}); the last lines of each '
                         f'process:\n{tails}')
    return codes


#: Wall-clock period of /diagnostics of the plant (lockstep) and the controller in the runs
#: (s): the run's start and end are then known to this, and the last report is recent.
DIAG_PERIOD_S = 0.2


def lockstep_run(probe: Probe, strategy: str, sensing: str, duration_s: float,
                 log_dir: Path) -> dict:
    """Run the loop in lockstep and measure its real-time factor (see the module doc).

    Returns
    -------
    dict
        ``item``, ``sim_s`` and ``wall_s`` of the measured window, ``rtf`` (simulated s per
        wall s), ``wall_per_period_ms``, ``plant_rtf_median`` (the plant's own reports),
        ``solve_mean_us`` / ``solve_max_us`` (controller diagnostics), ``ticks``.

    Raises
    ------
    BenchError
        If the run does not start or end, or the plant's diagnostics lack its times.
    """
    plant_reports: list[tuple[int, dict]] = []   # (received_ns, values)
    controller: dict = {}
    first_clock: list[tuple[int, int]] = []     # (received_ns, t_0 ns)

    def on_clock(msg, info):
        # The plant publishes /clock = t_0 when the run starts; that one is all the probe
        # needs (the rest would only load the machine that it measures).
        if not first_clock:
            first_clock.append((_info_ns(info, 'received_timestamp'),
                                convert.stamp_to_ns(msg.clock)))
            probe.drop(clock)

    def on_diag(msg, info):
        received = _info_ns(info, 'received_timestamp')
        for status in msg.status:
            values = convert.diagnostic_values(status)
            if 'simulated plant' in status.name:
                plant_reports.append((received, values))
            elif 'control loop' in status.name:
                controller.update(values)

    diag = probe.subscribe(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, on_diag,
                           deep(contract.DIAGNOSTICS_QOS, 100))
    clock = probe.subscribe(Clock, contract.CLOCK_TOPIC, on_clock, contract.CLOCK_QOS)
    label = f'{strategy}/{sensing}'
    fast_diag = {'diagnostics_period_s': DIAG_PERIOD_S}
    loop = prepare_loop('lockstep', sensing, strategy, TILT_DEG, duration_s, log_dir=log_dir,
                        plant_params=fast_diag, controller_params=fast_diag)
    try:
        # The controller's report that counts every tick of the run (its first is at t_0).
        periods = int(round(duration_s / PERIOD_S))
        _run_loop(loop, probe, duration_s, f'lockstep {label}', plant_subs=[diag, clock],
                  last_report=lambda: _float(controller.get('ticks'), 0.0) >= periods)
    finally:
        probe.unsubscribe_all()
    try:
        running = [(t, float(v['sim_time_s']), float(v['real_time_factor']))
                   for t, v in plant_reports if v.get('phase') == 'running']
        finished = [(t, float(v['sim_time_s'])) for t, v in plant_reports
                    if v.get('phase') == 'finished']
    except (KeyError, ValueError) as err:
        raise BenchError(f'lockstep {label}: the plant\'s /diagnostics lack sim_time_s, '
                         f'real_time_factor or phase ({err})') from None
    if not first_clock or not finished:
        raise BenchError(f'lockstep {label}: the probe saw {len(first_clock)} /clock and '
                         f'{len(finished)} "finished" reports of the plant (needs both)')
    (wall0, sim0_ns), (wall1, sim1) = first_clock[0], finished[-1]
    wall_s, sim_s = (wall1 - wall0) * 1e-9, sim1 - sim0_ns * 1e-9
    # The first running report's window began before the run did: leave it out.
    plant_rtf = [r for _, _, r in running[1:] if math.isfinite(r)]
    rtf = sim_s / wall_s if wall_s > 0 else math.nan
    return {'item': label, 'sim_s': sim_s, 'wall_s': wall_s, 'rtf': rtf,
            'wall_per_period_ms': PERIOD_S / rtf * 1e3 if rtf > 0 else math.nan,
            'plant_rtf_median': float(np.median(plant_rtf)) if plant_rtf else math.nan,
            'solve_mean_us': _float(controller.get('solve_time_mean_s')) * 1e6,
            'solve_max_us': _float(controller.get('solve_time_max_s')) * 1e6,
            'ticks': int(_float(controller.get('ticks'), 0.0))}


def _float(text, default: float = math.nan) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return default


@dataclass
class RealtimeRecord:
    """What the probe saw of one realtime run (stamps in ns, system clock)."""

    samples: dict = field(default_factory=dict)       # state values -> sample sources
    sample_sources: list = field(default_factory=list)
    estimates: list = field(default_factory=list)     # (source, tick, values)
    commands: list = field(default_factory=list)      # (source, received)
    max_tilt_rad: float = 0.0                         # largest |tilt| of the samples

    def window(self, warmup_s: float = WARMUP_S) -> tuple[int, int]:
        """From ``warmup_s`` after the probe had the first sample, tick and command, to
        the last sample (ns)."""
        counts = {'state/true samples': len(self.sample_sources),
                  'state/estimate messages': len(self.estimates),
                  'commands': len(self.commands)}
        if min(counts.values()) < 2:
            raise BenchError(f'the probe received {counts}: the run did not start')
        first = max(self.sample_sources[0], min(e[0] for e in self.estimates),
                    min(c[0] for c in self.commands))
        start, end = first + int(warmup_s * 1e9), self.sample_sources[-1]
        if end <= start:
            raise BenchError('the realtime run was too short to measure: '
                             f'{(end - first) * 1e-9:.2f} s from the first sample, tick and '
                             f'command to the last sample (needs more than {warmup_s:g} s)')
        return start, end


def _state_key(msg) -> tuple:
    return tuple(msg.position) + tuple(msg.velocity)


def realtime_run(probe: Probe, strategy: str, duration_s: float,
                 log_dir: Path) -> RealtimeRecord:
    """Run the loop in realtime with ideal sensing; what the probe received.

    Raises
    ------
    BenchError
        If the run does not start or end.
    """
    rec = RealtimeRecord()

    def on_truth(msg, info):
        source = _info_ns(info, 'source_timestamp')
        rec.samples.setdefault(_state_key(msg), []).append(source)
        rec.sample_sources.append(source)
        rec.max_tilt_rad = max(rec.max_tilt_rad, abs(msg.position[0]))

    def on_estimate(msg, info):
        rec.estimates.append((_info_ns(info, 'source_timestamp'),
                              convert.stamp_to_ns(msg.header.stamp), _state_key(msg)))

    def on_command(msg, info):
        rec.commands.append((_info_ns(info, 'source_timestamp'),
                             _info_ns(info, 'received_timestamp')))

    qos = deep(contract.STREAM_QOS)
    truth = probe.subscribe(JointState, contract.TRUE_STATE_TOPIC, on_truth, qos)
    probe.subscribe(JointState, contract.ESTIMATE_TOPIC, on_estimate, qos)
    probe.subscribe(Float64, contract.VOLTAGE_TOPIC, on_command, deep(contract.COMMAND_QOS))
    loop = prepare_loop('realtime', 'ideal', strategy, TILT_DEG, duration_s, log_dir=log_dir,
                        plant_params={'hold_until_controller': True})
    try:
        _run_loop(loop, probe, duration_s, f'realtime {strategy}', plant_subs=[truth])
    finally:
        probe.unsubscribe_all()
    rec.sample_sources.sort()
    return rec


# --- the section ----------------------------------------------------------------------

def _lockstep_section(probe: Probe, options, log_dir: Path):
    duration_s = options.lockstep_duration_s
    cases = LOCKSTEP_CASES[:1] if options.quick else LOCKSTEP_CASES
    rows = [lockstep_run(probe, strategy, sensing, duration_s, log_dir)
            for strategy, sensing in cases]
    notes = [
        f'{duration_s:g} simulated s from {TILT_DEG:g} deg per run; plant, controller (and '
        'for imu the filter) as separate processes.',
        'rtf: simulated s from the plant\'s first /clock (t_0, the run\'s start) to its '
        '"finished" /diagnostics report, over the wall time between their arrivals at a '
        'probe (DDS reception stamps): start-up and discovery excluded.',
        'wall_per_period_ms: wall time of one 10 ms control period (= 10 ms / rtf): '
        'samples -> (filter ->) controller -> command -> integration of the period, all in '
        'Python.',
        f'plant_rtf_median: the plant\'s own real_time_factor reports (one per '
        f'{DIAG_PERIOD_S:g} s window while running); solve_*: the controller\'s /diagnostics '
        '(strategy.compute over the whole run); ticks: its control ticks.',
    ]
    return Section(name='ros', title='ros: lockstep real-time factor (simulated s per wall s)',
                   columns=['item', 'sim_s', 'wall_s', 'rtf', 'wall_per_period_ms',
                            'plant_rtf_median', 'solve_mean_us', 'solve_max_us', 'ticks'],
                   rows=rows, notes=notes)


def _realtime_sections(probe: Probe, options, log_dir: Path):
    duration_s = options.realtime_duration_s
    strategies = REALTIME_STRATEGIES[:1] if options.quick else REALTIME_STRATEGIES
    refs = References(log_dir, PERIOD_S)
    records = {}
    try:
        for strategy in strategies:
            records[strategy] = realtime_run(probe, strategy, duration_s, log_dir)
    finally:
        ref_stamps = refs.stop()
    latency_rows, jitter_rows = [], []
    for strategy, rec in records.items():
        start, end = rec.window()
        estimates = [e for e in rec.estimates if start <= e[0] <= end]
        chain = match_commands(rec.samples, estimates, rec.commands)
        for stage, values in (('sample -> command received', chain.total),
                              ('  wait for the tick', chain.tick_wait),
                              ('  tick -> command published', chain.compute),
                              ('  command transport', chain.transport)):
            latency_rows.append({'item': f'{strategy}: {stage}', **latency_stats(values)})
        latency_rows[-4].update(unmatched=chain.unmatched,
                                max_tilt_deg=math.degrees(rec.max_tilt_rad))
        commands = in_window([c[0] for c in rec.commands], start, end)
        ticks = in_window([e[1] for e in rec.estimates], start, end)
        cmd_stats = interval_stats(commands, PERIOD_S)
        jitter_rows.append({'item': f'{strategy}: controller commands (publish)', **cmd_stats})
        jitter_rows.append({'item': f'{strategy}: controller ticks (estimate stamp)',
                            **interval_stats(ticks, PERIOD_S)})
        for kind, label in (('sleep', 'time.sleep loop'), ('timer', 'rclpy timer')):
            ref = interval_stats(in_window(ref_stamps[kind], start, end), PERIOD_S)
            ratio = (cmd_stats['dev_p99_us'] / ref['dev_p99_us']
                     if ref['dev_p99_us'] > 0 else math.nan)
            jitter_rows.append({'item': f'{strategy}: reference {label}', **ref,
                                'cmd_dev_p99_x_ref': ratio})
    latency = Section(
        name='ros', title='ros: realtime sensor-to-command latency (ideal sensing)',
        columns=['item', 'samples', 'median_ms', 'p99_ms', 'max_ms', 'unmatched',
                 'max_tilt_deg'],
        rows=latency_rows, notes=[
            f'{duration_s:g} s realtime runs from {TILT_DEG:g} deg (plant + controller '
            f'processes); window: {WARMUP_S:g} s after the probe had the first sample, tick '
            'and command, to the last sample.',
            'sample -> command received: DDS reception stamp of the command at a probe minus '
            'the DDS source stamp (publish time) of the state/true sample it was computed '
            'from (found by its values in state/estimate); same system clock.',
            'its stages: wait for the tick (sample published -> the controller\'s timer '
            'fires: the plant\'s 100 Hz samples and the 100 Hz timer run free of each other, '
            'so this is their phase, 0..10 ms, about constant in a run and different between '
            'runs; above 10 ms a newer sample had not reached the controller yet), tick -> '
            'command published (supervisor, strategy, node code), command transport '
            '(publish -> reception).',
            'unmatched: ticks whose state or command the probe could not pair; max_tilt_deg: '
            'the largest |tilt| of the run (the bike stayed up: small).',
        ])
    jitter = Section(
        name='ros', title='ros: realtime period jitter at 100 Hz (same window, same run)',
        columns=['item', 'intervals', 'missed', 'median_ms', 'p99_ms', 'max_ms',
                 'dev_median_us', 'dev_p99_us', 'dev_max_us', 'cmd_dev_p99_x_ref'],
        rows=jitter_rows, notes=[
            'controller commands: intervals between the DDS source stamps of successive '
            'motor/voltage_cmd; controller ticks: between its state/estimate stamps (timer '
            'callback time).',
            'references, in processes of their own running through the same windows: '
            'time.sleep to the next slot of a fixed 10 ms grid (past slots skipped, as an '
            'rcl timer does), and an rclpy create_timer(0.01) on a single-threaded '
            'executor; time.time_ns() at each wake-up.',
            'missed: 10 ms slots with no wake-up (the process was not running then).',
            'dev_*: |interval - 10 ms|; cmd_dev_p99_x_ref: the controller commands\' '
            'dev_p99 over the reference\'s (same run; the ratio is what to read).',
        ])
    return [latency, jitter]


def ros_section(options: argparse.Namespace) -> list:
    """The ``ros`` bench section: lockstep real-time factor, realtime latency and jitter.

    Options used: ``lockstep_duration_s``, ``realtime_duration_s``, ``quick`` (one
    strategy each) — see :func:`rwbike_bringup.bench.cli.build_parser`.
    """
    domain = ensure_isolation()
    probe = Probe('bench_probe')
    try:
        with tempfile.TemporaryDirectory(prefix='rwbike-bench-') as tmp:
            sections = [_lockstep_section(probe, options, Path(tmp))]
            sections += _realtime_sections(probe, options, Path(tmp))
    finally:
        probe.close()
    sections[0].notes.append(f'ROS_DOMAIN_ID {domain}, '
                             f'{os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")} discovery.')
    return sections
