"""The ROS 2 loop in ``make bench`` (section ``ros``): printed figures, never asserted.

Every figure comes from the installed executables in their own processes
(:mod:`rwbike_bringup.loop`) and from real messages that a probe node in the bench process
receives. Start-up and DDS discovery are left out of every figure.

**Lockstep real-time factor** (:func:`lockstep_run`): the plant (``mode:=lockstep``), the
controller and, for imu sensing, the filter run ``duration_s`` simulated seconds. The run
starts when the plant publishes its first ``/clock`` (``t_0``) and ends with the plant's
``finished`` report on ``/diagnostics`` (its simulated time ``sim_time_s`` at the end);
the factor is the simulated time between them over the wall time between their arrivals
at the probe (DDS reception stamps). The probe unsubscribes from ``/clock`` after the first
message, so it does not load the machine it measures. The plant's own figure
(``real_time_factor``, one per 0.2 s report window while running) and the controller's
solve times (its ``/diagnostics``) are given beside it.

**Realtime** (:func:`realtime_run`): the plant (``mode:=realtime``, holding the bike until
the controller is ready) and the controller with ``sensing:=ideal`` (the command is then
computed from exactly one ``state/true`` sample). The probe receives ``state/true``,
``state/estimate`` and ``motor/voltage_cmd`` with their DDS message info: the source stamp
(the publisher's clock when it wrote the message) and the reception stamp (the probe's,
when the sample arrived). Both are the system clock of this one machine.

- *Sensor-to-command latency*: reception of a command at the probe minus the source stamp
  of the ``state/true`` sample it was computed from. The sample is found by its values: the
  controller publishes the state it used on ``state/estimate`` (stamped with its tick time)
  right after the command, and with ideal sensing that state is the sample's, bit for bit.
  It splits into *wait for the tick* (the controller's 100 Hz timer is not synchronised
  with the plant's 100 Hz samples, so this is uniform over 0..10 ms), *tick to publish*
  (the computation) and *transport* (publish to reception).
- *Period jitter*: the intervals between the controller's commands (their source stamps)
  and between its ticks (the ``state/estimate`` stamps): median, p99 and the deviation
  ``|interval - 10 ms|``. Beside them, measured over the same wall-clock window, two plain
  100 Hz loops in processes of their own (:func:`reference_main`): ``time.sleep`` to the
  next slot of a fixed 10 ms grid, and an rclpy timer (``create_timer(0.01)``) on a
  single-threaded executor; each records ``time.time_ns()`` at every wake-up. ``missed``
  counts the 10 ms slots with no wake-up at all.

Only the window from 0.5 s after the probe had the first sample, tick and command to the
last sample counts. In both modes the plant starts first and the other nodes once the probe
is connected to it, so the probe sees each run from its start.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rwbike_msgs_py.timing import CONTROL_PERIOD_S

#: The control period of the loop (plant.yaml, controller.yaml), s.
PERIOD_S = CONTROL_PERIOD_S
#: ROS domain of the bench's processes when ``ROS_DOMAIN_ID`` is not set.
DEFAULT_DOMAIN_ID = 91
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
#: Kinds of plain reference loops (:func:`reference_main`).
REFERENCE_KINDS = ('sleep', 'timer')


class BenchError(RuntimeError):
    """A bench run could not be measured (a process failed, a run never started); the
    message says what. ``python -m rwbike_bringup.bench`` prints it, no traceback."""


def ensure_isolation() -> str:
    """This process's and its children's DDS isolation: the domain id in use (a string).

    ``ROS_DOMAIN_ID`` is kept when set, else :data:`DEFAULT_DOMAIN_ID`; discovery stays on
    this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless set otherwise. Must run
    before rclpy is initialised.
    """
    os.environ.setdefault('ROS_DOMAIN_ID', str(DEFAULT_DOMAIN_ID))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return os.environ['ROS_DOMAIN_ID']


# --- statistics (pure) -------------------------------------------------------------------

def interval_stats(stamps_ns: Sequence[int], period_s: float = PERIOD_S) -> dict:
    """Intervals between successive stamps and their deviation from ``period_s``.

    Parameters
    ----------
    stamps_ns : sequence of int
        Increasing times (ns).
    period_s : float
        The nominal period (s).

    Returns
    -------
    dict
        ``intervals``; ``missed``: periods with no stamp (an interval of about k periods
        misses k - 1); ``median_ms``, ``p99_ms``, ``max_ms`` of the intervals;
        ``dev_median_us``, ``dev_p99_us``, ``dev_max_us`` of ``|interval - period_s|``; NaN
        with fewer than two stamps.

    Raises
    ------
    ValueError
        If ``period_s`` is not a positive finite number or the stamps decrease.
    """
    if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and period_s > 0):
        raise ValueError(f'period_s must be a positive finite number of seconds, got '
                         f'{period_s!r}')
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    intervals_s = np.diff(stamps) * 1e-9
    if np.any(intervals_s < 0):
        raise ValueError('stamps_ns must not decrease')
    if intervals_s.size == 0:
        return {'intervals': 0, 'missed': 0, **{k: math.nan for k in (
            'median_ms', 'p99_ms', 'max_ms', 'dev_median_us', 'dev_p99_us', 'dev_max_us')}}
    dev_s = np.abs(intervals_s - period_s)
    missed = np.maximum(np.rint(intervals_s / period_s) - 1, 0)
    return {'intervals': int(intervals_s.size), 'missed': int(missed.sum()),
            'median_ms': float(np.median(intervals_s) * 1e3),
            'p99_ms': float(np.percentile(intervals_s, 99) * 1e3),
            'max_ms': float(intervals_s.max() * 1e3),
            'dev_median_us': float(np.median(dev_s) * 1e6),
            'dev_p99_us': float(np.percentile(dev_s, 99) * 1e6),
            'dev_max_us': float(dev_s.max() * 1e6)}


def latency_stats(samples_ns: Sequence[int]) -> dict:
    """Median, p99 and max of latencies (ns in, ms out); NaN when there are none."""
    arr = np.asarray(samples_ns, dtype=float) * 1e-6
    if arr.size == 0:
        return {'samples': 0, 'median_ms': math.nan, 'p99_ms': math.nan, 'max_ms': math.nan}
    return {'samples': int(arr.size), 'median_ms': float(np.median(arr)),
            'p99_ms': float(np.percentile(arr, 99)), 'max_ms': float(arr.max())}


@dataclass
class Chain:
    """The stages of sensor-to-command latencies, one entry per matched tick (ns)."""

    total: list = field(default_factory=list)
    tick_wait: list = field(default_factory=list)
    compute: list = field(default_factory=list)
    transport: list = field(default_factory=list)
    unmatched: int = 0


def match_commands(samples: dict, estimates: Sequence[tuple], commands: Sequence[tuple]
                   ) -> Chain:
    """Pair each tick's state with its sample and its command; the latency of each stage.

    Parameters
    ----------
    samples : dict
        ``{state values (tuple): source stamps of the samples with these values (ns)}``;
        the newest one published before the tick is the one the tick used.
    estimates : sequence of (source_ns, tick_ns, values)
        The controller's ``state/estimate`` messages: when it published them, its tick time
        (the header stamp) and the state (same tuple layout as ``samples``).
    commands : sequence of (source_ns, received_ns)
        The commands: when the controller published them and when they arrived.

    Returns
    -------
    Chain
        For each estimate whose values are those of a sample published before its tick
        and that follows a command published at or after its tick time: total = command
        received - sample source; tick_wait = tick - sample source; compute = command
        source - tick; transport = command received - command source. The rest are
        counted in ``unmatched``.
    """
    commands = sorted(commands)
    sources = [c[0] for c in commands]
    chain = Chain()
    for est_source, tick_ns, values in estimates:
        candidates = sorted(samples.get(values, ()))
        k = bisect.bisect_right(candidates, tick_ns) - 1
        # The command of this tick: the last one published before its estimate, and not
        # before its tick (published in the same callback, command first).
        i = bisect.bisect_right(sources, est_source) - 1
        if k < 0 or i < 0 or sources[i] < tick_ns:
            chain.unmatched += 1
            continue
        sample_ns = candidates[k]
        cmd_source, cmd_received = commands[i]
        chain.total.append(cmd_received - sample_ns)
        chain.tick_wait.append(tick_ns - sample_ns)
        chain.compute.append(cmd_source - tick_ns)
        chain.transport.append(cmd_received - cmd_source)
    return chain


def in_window(stamps_ns: Sequence[int], start_ns: int, end_ns: int) -> list[int]:
    """The stamps within ``[start_ns, end_ns]``, sorted."""
    return sorted(s for s in stamps_ns if start_ns <= s <= end_ns)


# --- probe -------------------------------------------------------------------------------

def _info_ns(info, key: str) -> int:
    """A stamp of a message's DDS info (ns); the local clock if the middleware gave none."""
    value = info.get(key, 0) if isinstance(info, dict) else 0
    return int(value) if value else time.time_ns()


class Probe:
    """An rclpy node in the bench process that observes a run (own context and executor)."""

    def __init__(self, name: str = 'bench_probe'):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._subscriptions: list = []
        self._dropped: list = []

    def subscribe(self, msg_type, topic: str, callback, qos):
        """Subscribe for the current run (:meth:`unsubscribe_all` ends it); the
        subscription."""
        sub = self.node.create_subscription(msg_type, topic, callback, qos)
        self._subscriptions.append(sub)
        return sub

    def drop(self, sub) -> None:
        """Unsubscribe ``sub`` after the callback that calls this (it has seen enough)."""
        self._dropped.append(sub)

    def unsubscribe_all(self) -> None:
        for sub in self._subscriptions:
            self.node.destroy_subscription(sub)
        self._subscriptions, self._dropped = [], []

    def spin_until(self, predicate, timeout_s: float) -> bool:
        """Process callbacks until ``predicate()`` holds; ``False`` after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.05)
            while self._dropped:
                sub = self._dropped.pop()
                if sub in self._subscriptions:
                    self._subscriptions.remove(sub)
                    self.node.destroy_subscription(sub)
        return True

    def close(self) -> None:
        import rclpy
        self.unsubscribe_all()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _deep(qos, depth: int = 1000):
    """``qos`` with a deeper history: the probe must not lose a sample when it lags."""
    import copy
    deep = copy.copy(qos)
    deep.depth = depth
    return deep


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
        if not probe.spin_until(lambda: all(s.get_publisher_count() >= 1 for s in plant_subs)
                                or loop.processes['plant'].poll() is not None,
                                START_TIMEOUT_S):
            raise BenchError(f'{what}: the probe did not connect to the plant within '
                             f'{START_TIMEOUT_S:.0f} s')
        loop.start()
        # Start-up and discovery take seconds here (two shared cores); the run itself at
        # least a fraction of its simulated time.
        timeout_s = START_TIMEOUT_S + 5.0 * duration_s
        # The run is over when the plant ends; a node that dies ends it too (no point in
        # waiting for a plant that waits for it).
        probe.spin_until(lambda: any(p.poll() is not None for p in loop.processes.values()),
                         timeout_s)
        died = [n for n, p in loop.processes.items() if n != 'plant' and p.poll() is not None]
        ended = loop.processes['plant'].poll() is not None
        # Whatever the nodes published last is still on its way to the probe.
        end = time.monotonic() + 0.3
        probe.spin_until(lambda: time.monotonic() > end, 1.0)
        if ended and not died:
            probe.spin_until(last_report, LAST_REPORT_WAIT_S)
    finally:
        codes = loop.stop()
    if died or not ended or codes.get('plant') != 0:
        tails = '\n'.join(f'--- {n} ---\n{loop.log_text(n)[-1500:]}' for n in loop.processes)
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


# --- lockstep ----------------------------------------------------------------------------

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
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock

    from rwbike_bringup.loop import prepare_loop
    from rwbike_msgs_py import contract, convert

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
                           _deep(contract.DIAGNOSTICS_QOS, 100))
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


# --- realtime ----------------------------------------------------------------------------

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
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from rwbike_bringup.loop import prepare_loop
    from rwbike_msgs_py import contract, convert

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

    qos = _deep(contract.STREAM_QOS)
    truth = probe.subscribe(JointState, contract.TRUE_STATE_TOPIC, on_truth, qos)
    probe.subscribe(JointState, contract.ESTIMATE_TOPIC, on_estimate, qos)
    probe.subscribe(Float64, contract.VOLTAGE_TOPIC, on_command, _deep(contract.COMMAND_QOS))
    loop = prepare_loop('realtime', 'ideal', strategy, TILT_DEG, duration_s, log_dir=log_dir,
                        plant_params={'hold_until_controller': True})
    try:
        _run_loop(loop, probe, duration_s, f'realtime {strategy}', plant_subs=[truth])
    finally:
        probe.unsubscribe_all()
    rec.sample_sources.sort()
    return rec


# --- plain reference loops -----------------------------------------------------------------

class References:
    """The plain 100 Hz loops (:func:`reference_main`), one process each, while runs go on."""

    def __init__(self, period_s: float = PERIOD_S, kinds: Sequence[str] = REFERENCE_KINDS):
        self.procs = {
            kind: subprocess.Popen(
                [sys.executable, '-m', 'rwbike_bringup.bench_ros', 'reference', kind,
                 '--period-s', repr(period_s)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for kind in kinds}
        self.stamps: dict[str, list[int]] = {}

    def stop(self) -> dict[str, list[int]]:
        """Stop every loop (SIGINT by pid) and read its stamps; ``{kind: stamps_ns}``."""
        for proc in self.procs.values():
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGINT)
        errors = []
        for kind, proc in self.procs.items():
            try:
                out, err = proc.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
            try:
                self.stamps[kind] = [int(s) for s in json.loads(out)['stamps_ns']]
            except (ValueError, KeyError, TypeError):
                errors.append(f'{kind} (status {proc.returncode}): {err.strip()[-800:]}')
        if errors:
            raise BenchError('a reference loop gave no stamps: ' + '; '.join(errors))
        return self.stamps


def _sleep_loop(period_s: float, stop: list) -> list[int]:
    """``time.sleep`` to the next slot of a fixed grid (monotonic); wake-up stamps.

    Slots already past are skipped, as an rcl timer does, so that a stall of the process
    shows as one long interval in both references.
    """
    stamps = []
    deadline = time.monotonic()
    while not stop:
        deadline += period_s
        now = time.monotonic()
        if deadline < now:
            deadline += math.ceil((now - deadline) / period_s) * period_s
        time.sleep(deadline - now)
        stamps.append(time.time_ns())
    return stamps


def _timer_loop(period_s: float) -> list[int]:
    """An rclpy timer at ``period_s`` on a single-threaded executor; callback stamps."""
    from rclpy.node import Node

    from rwbike_msgs_py import entry

    stamps: list[int] = []

    def make_node() -> Node:
        node = Node('bench_reference_timer')
        node.create_timer(period_s, lambda: stamps.append(time.time_ns()))
        return node

    entry.run_node(make_node)
    return stamps


def reference_main(argv: Sequence[str] | None = None) -> int:
    """``python -m rwbike_bringup.bench_ros reference {sleep,timer}``: a plain 100 Hz loop.

    Runs until SIGINT or SIGTERM, then prints ``{"kind", "period_s", "stamps_ns"}`` (JSON)
    with ``time.time_ns()`` at every wake-up.
    """
    parser = argparse.ArgumentParser(prog='python -m rwbike_bringup.bench_ros reference')
    parser.add_argument('kind', choices=REFERENCE_KINDS)
    parser.add_argument('--period-s', type=float, default=PERIOD_S)
    args = parser.parse_args(argv)
    if not (math.isfinite(args.period_s) and 0 < args.period_s <= 1.0):
        parser.error(f'--period-s must be in (0, 1] s, got {args.period_s!r}')
    if args.kind == 'sleep':
        stop: list = []

        def on_signal(signum, frame):
            stop.append(signum)
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        stamps = _sleep_loop(args.period_s, stop)
    else:
        ensure_isolation()
        stamps = _timer_loop(args.period_s)
    json.dump({'kind': args.kind, 'period_s': args.period_s, 'stamps_ns': stamps}, sys.stdout)
    sys.stdout.write('\n')
    return 0


# --- the section -------------------------------------------------------------------------

def _lockstep_section(probe: Probe, options, log_dir: Path):
    from rwbike_bringup.bench import Section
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
    from rwbike_bringup.bench import Section
    duration_s = options.realtime_duration_s
    strategies = REALTIME_STRATEGIES[:1] if options.quick else REALTIME_STRATEGIES
    refs = References()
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
        cmd_stats = interval_stats(commands)
        jitter_rows.append({'item': f'{strategy}: controller commands (publish)', **cmd_stats})
        jitter_rows.append({'item': f'{strategy}: controller ticks (estimate stamp)',
                            **interval_stats(ticks)})
        for kind, label in (('sleep', 'time.sleep loop'), ('timer', 'rclpy timer')):
            ref = interval_stats(in_window(ref_stamps[kind], start, end))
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
    strategy each) — see :func:`rwbike_bringup.bench.build_parser`.
    """
    domain = ensure_isolation()
    probe = Probe()
    try:
        with tempfile.TemporaryDirectory(prefix='rwbike-bench-') as tmp:
            sections = [_lockstep_section(probe, options, Path(tmp))]
            sections += _realtime_sections(probe, options, Path(tmp))
    finally:
        probe.close()
    sections[0].notes.append(f'ROS_DOMAIN_ID {domain}, '
                             f'{os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")} discovery.')
    return sections


def bags_section(options: argparse.Namespace) -> list:
    """The ``bags`` bench section: recorder sustained rate, analysis time, writer throughput.

    The figures are :mod:`rwbike_msgs_py.bag_bench`'s; the analysis timed is ``rwbike
    analyze``'s (:func:`rwbike_bringup.commands.analyze.analyze_bag`: reading the bag,
    the series, the criteria). ``options.quick`` tries fewer rates for less time.
    """
    from rwbike_bringup.bench import Section
    from rwbike_bringup.commands.analyze import analyze_bag
    from rwbike_msgs_py import bag_bench

    domain = ensure_isolation()
    if options.quick:
        rates, hold_s, minutes, repeats, messages = (500.0, 2000.0), 0.5, 0.25, 1, 10_000
    else:
        rates, hold_s, minutes, repeats = bag_bench.DEFAULT_RATES_HZ, 2.0, 1.0, 3
        messages = 50_000
    recorder = bag_bench.recorder_sustained_rate(rates_hz=rates, duration_s=hold_s)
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


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rwbike_bringup.bench_ros reference ...`` (the plain loops)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['reference']:
        return reference_main(argv[1:])
    print('usage: python -m rwbike_bringup.bench_ros reference {sleep,timer} [--period-s S]\n'
          '(the ROS benchmarks themselves: python -m rwbike_bringup.bench --only ros)',
          file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
