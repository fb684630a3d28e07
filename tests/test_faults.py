"""Fault-injection tests (issue 5): each fault is injected into the real processes of the loop
(the installed executables, started as ``ros2 run`` would) and its outcome checked.

Times are judged on the clocks of the nodes, never on the test's wall clock: in lockstep on
sim time (the controller's diagnostics are stamped with the tick they describe; command k of
a lockstep run is the command of period k), in realtime on the plant's own clock (its
watchdog reports when the last command came and when it tripped). The test only *waits* on
the wall clock, with generous timeouts.

The controller publishes ``/diagnostics`` every ``diagnostics_period_s`` and, besides, at
every tick whose supervisor outcome (state, active strategy, faults, fallback, injected
fault) differs from the tick before (``report: change``): so each transition is in the bag
with the stamp of its tick.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import signal
import struct
import subprocess
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from rwbike_bag.cdr import jazzy_typestore
from rwbike_bag.reader import BagMessage, bag_info, read_messages, readable_messages
from rwbike_bag.recover import recover_bag
from rwbike_bag.recover_scan import scan_mcap
from rwbike_bringup.loop import prepare_loop
from rwbike_bringup.recorder import RecorderWatch, record_command
from rwbike_control.strategies import StrategyConfig, make_strategy
from rwbike_control.strategies.lqr import LqrStrategy
from rwbike_msgs_py import contract, convert
from rwbike_plant import model
from rwbike_plant.hold import DEFAULT_MIN_HOLD_S

pytestmark = pytest.mark.system

START_NS = 1_000_000_000      # the plant's default start_time_s (plant.yaml)
PERIOD_NS = 10_000_000        # control period of plant.yaml / controller.yaml
#: The plant holds the bike for its minimum hold and lets go at t_0 = RELEASE_NS (lockstep:
#: the controller is ready by then); tick k (from START_NS) is period k, held ones included.
HELD_PERIODS = int(round(DEFAULT_MIN_HOLD_S * 1e9)) // PERIOD_NS
RELEASE_NS = START_NS + HELD_PERIODS * PERIOD_NS
PERIOD_S = PERIOD_NS * 1e-9
STALE_TIMEOUT_S = 0.05        # the controller's default stale_timeout_s
IMU_PERIOD_S = 0.005          # the plant's default imu_rate_hz: 200 Hz
COMMAND_TIMEOUT_S = 0.1       # the plant's default command_timeout_s
LIMIT_V = 12.0
SETTLED_DEG = 0.2
WAIT_S = 30.0                 # wall-clock patience for things that take a second or two
#: Topics of the contract the recorder takes in these runs (analysis + commands).
ANALYSIS_TOPICS = (contract.TRUE_STATE_TOPIC, contract.ESTIMATE_TOPIC, contract.VOLTAGE_TOPIC,
                   contract.DIAGNOSTICS_TOPIC, contract.CLOCK_TOPIC)


def _abs(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def seconds_to_ns(text: str) -> int:
    """A time the plant reports as exact decimal text (``'1765530000.123456789'``), in ns."""
    sec, _, frac = text.partition('.')
    return int(sec) * 1_000_000_000 + int(frac.ljust(9, '0'))


def tick_index(t_ns: int) -> int:
    """The lockstep period k of the time t_k (ns)."""
    k, rest = divmod(t_ns - START_NS, PERIOD_NS)
    assert rest == 0, f'{t_ns} ns is not on the control grid'
    return int(k)


# --- what the test process sees ------------------------------------------------------------------

class Observer:
    """Subscriptions of the test process on the loop's topics (deep queues: nothing lost)."""

    def __init__(self, probe, imu: bool = False, raw: tuple = ()):
        self.probe = probe
        node = probe.node
        self.truth: list = []          # (t_ns, state)
        self.estimates: list = []      # (t_ns, state)
        self.voltages: list = []       # volts, in order: command k is for period k
        self.imu_stamps: list = []     # imu/data stamps (ns)
        self.controller: list = []     # (stamp_ns, values, level, message) of every status
        self.plant: list = []
        self.filter: list = []
        #: Per node: when each of its statuses above was published (DDS source stamp, ns
        #: of the system clock), to tell reports sent after a moment from earlier ones.
        self.sent_ns: dict = {'controller': [], 'plant': [], 'filter': []}
        self.raw: dict = {t: [] for t in raw}   # topic -> serialized messages
        self.matched: dict = {}
        deep = copy.copy(contract.STREAM_QOS)
        deep.depth = 1000

        def watch(topic):
            self.matched[topic] = 0

            def on_matched(info):
                self.matched[topic] = info.current_count
            return SubscriptionEventCallbacks(matched=on_matched)

        node.create_subscription(JointState, contract.TRUE_STATE_TOPIC, self._on_truth, deep,
                                 event_callbacks=watch(contract.TRUE_STATE_TOPIC))
        node.create_subscription(JointState, contract.ESTIMATE_TOPIC, lambda m: self.estimates
                                 .append((convert.stamp_to_ns(m.header.stamp),
                                          convert.joint_state_to_state(m))), deep,
                                 event_callbacks=watch(contract.ESTIMATE_TOPIC))
        node.create_subscription(Float64, contract.VOLTAGE_TOPIC,
                                 lambda m: self.voltages.append(m.data), deep,
                                 event_callbacks=watch(contract.VOLTAGE_TOPIC))
        if imu:
            node.create_subscription(Imu, contract.IMU_TOPIC, lambda m: self.imu_stamps
                                     .append(convert.stamp_to_ns(m.header.stamp)), deep)
        # Deep too: every node publishes on /diagnostics, and the controller's change reports
        # can come at every tick; with the contract's depth 10, a burst of them while the
        # test is busy overwrites another node's report (the plant's final one was lost so).
        diag_qos = copy.copy(contract.DIAGNOSTICS_QOS)
        diag_qos.depth = 1000
        node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._on_diag,
                                 diag_qos)
        types = {contract.TRUE_STATE_TOPIC: JointState, contract.ESTIMATE_TOPIC: JointState,
                 contract.VOLTAGE_TOPIC: Float64}
        for topic in raw:
            node.create_subscription(types[topic], topic, self.raw[topic].append, deep,
                                     raw=True)

    def _on_truth(self, msg):
        self.truth.append((convert.stamp_to_ns(msg.header.stamp),
                           convert.joint_state_to_state(msg)))

    def _on_diag(self, msg, info):
        stamp = convert.stamp_to_ns(msg.header.stamp)
        for status in msg.status:
            level = status.level
            level = level[0] if isinstance(level, bytes) else int(level)   # a byte in rclpy
            entry = (stamp, convert.diagnostic_values(status), level, status.message)
            for who, name in (('controller', 'control loop'), ('plant', 'simulated plant'),
                              ('filter', 'complementary filter')):
                if name in status.name:
                    getattr(self, who).append(entry)
                    self.sent_ns[who].append(info['source_timestamp'])

    def t_ns(self) -> int:
        """Stamp of the newest state/true sample (0 before the first)."""
        return self.truth[-1][0] if self.truth else 0

    def changes(self) -> list:
        """The controller's change reports: (tick index, values), in order."""
        return [(tick_index(t), v) for t, v, _, _ in self.controller
                if v.get('report') == 'change']

    def sent_after(self, who: str, t_ns: int) -> list:
        """The values of the statuses of ``who`` published after ``t_ns`` (system clock)."""
        return [v for (_, v, _, _), sent in zip(getattr(self, who), self.sent_ns[who])
                if sent > t_ns]

    def last(self, who: str = 'controller') -> dict:
        entries = getattr(self, who)
        return entries[-1][1] if entries else {}


def set_parameter(probe, name: str, value, node: str = contract.CONTROLLER_NODE):
    client = AsyncParameterClient(probe.node, node)
    assert client.wait_for_services(timeout_sec=WAIT_S), f'{node} parameter services'
    future = client.set_parameters([Parameter(name, value=value)])
    probe.spin_until(future.done, timeout=WAIT_S, what=f'setting {name}')
    result = future.result().results[0]
    assert result.successful, result.reason
    return result


def call_trigger(probe, service: str) -> Trigger.Response:
    client = probe.node.create_client(Trigger, service)
    try:
        assert client.wait_for_service(timeout_sec=WAIT_S), f'{service} not offered'
        future = client.call_async(Trigger.Request())
        probe.spin_until(future.done, timeout=WAIT_S, what=f'{service}')
        return future.result()
    finally:
        probe.node.destroy_client(client)


def publish_push(probe, obs, pub, msg, count: int) -> None:
    """Publish a push until the plant's /diagnostics count ``count`` pushes received.

    The writer sees the match a moment before the plant's reader does, and a sample sent in
    between is dropped; so it is sent again if the plant has not counted it after a while.
    """
    for _ in range(3):
        pub.publish(msg)
        if probe.wait(lambda: int(obs.last('plant').get('pushes_received', 0)) >= count,
                      timeout=5.0):
            return
    raise AssertionError(f'the plant did not count push {count} in /diagnostics')


def wait_recorder(watch: RecorderWatch, processes, recorder, topics, what: str) -> None:
    """Until the recorder has subscribed to every topic in ``topics`` (the ROS graph says)."""
    def alive():
        assert recorder.poll() is None, processes.log_tails()
    missing = watch.wait(topics, WAIT_S, check=alive)
    assert not missing, f'recorder after {what}: no {sorted(missing)}\n{processes.log_tails()}'


class LockstepRun:
    """A lockstep loop started in stages, so the test (and the recorder) see it from t_0."""

    def __init__(self, tmp_path, probe, processes, obs, strategy, sensing, tilt_deg,
                 duration_s, *, record=None, record_options=(), controller_params=None,
                 plant_params=None, filter_params=None):
        self.probe, self.processes, self.obs = probe, processes, obs
        self.loop = prepare_loop('lockstep', sensing, strategy, tilt_deg, duration_s,
                                 log_dir=tmp_path, controller_params=controller_params,
                                 plant_params=plant_params, filter_params=filter_params)
        self.duration_s = duration_s
        self.bag_dir = tmp_path / 'run'
        self.mcap_file = self.bag_dir / f'{self.bag_dir.name}_0.mcap'
        self.record = record
        self.record_options = tuple(record_options)
        self.recorder = None

    def start(self):
        first = [n for n in self.loop.commands if n != 'controller']
        watch = RecorderWatch(self.probe)
        if self.record:
            self.recorder = self.processes.start_command('recorder', record_command(
                self.bag_dir, self.record, *self.record_options, discovery_interval_s=0.05))
        self.loop.start(*first)
        self.probe.spin_until(lambda: self.obs.matched[contract.TRUE_STATE_TOPIC] >= 1,
                              timeout=WAIT_S, what='the test connected to the plant')
        if self.recorder is not None:
            wait_recorder(watch, self.processes, self.recorder,
                          [t for t in self.record if t not in (contract.VOLTAGE_TOPIC,
                                                               contract.ESTIMATE_TOPIC)],
                          'plant and filter')
        self.loop.pause('plant')   # frozen: it cannot start the run meanwhile
        self.loop.start('controller')
        self.probe.spin_until(lambda: self.obs.matched[contract.ESTIMATE_TOPIC] >= 1
                              and self.obs.matched[contract.VOLTAGE_TOPIC] >= 1,
                              timeout=WAIT_S, what='the test connected to the controller')
        if self.recorder is not None:
            wait_recorder(watch, self.processes, self.recorder,
                          [t for t in self.record if t in (contract.VOLTAGE_TOPIC,
                                                           contract.ESTIMATE_TOPIC)],
                          'controller')
        watch.close()
        self.loop.resume('plant')
        return self

    def over(self) -> bool:
        end = RELEASE_NS + int(round(self.duration_s * 1e9))
        return self.obs.t_ns() >= end or self.loop.processes['plant'].poll() is not None

    def wait_end(self, during=None) -> None:
        def done():
            if during is not None:
                during()
            return self.over()
        self.probe.spin_until(done, timeout=WAIT_S + 20 * self.duration_s, what='the run')
        assert self.loop.wait_plant(timeout_s=WAIT_S) == 0, self.logs()
        # The nodes' last words come after the plant has ended, later on a loaded machine:
        # the plant's final report, a command for every period it counted, and a periodic
        # report (wall clock) of the controller and of a running filter sent after the
        # end, whose counters therefore cover the whole run.
        obs, filt = self.obs, self.loop.processes.get('imu_filter')
        ended_ns = time.time_ns()

        def missing():
            plant = obs.last('plant')
            ticks = [int(v['ticks']) for v in obs.sent_after('controller', ended_ns)
                     if v.get('report') == 'periodic']
            return [what for what, ok in (
                (f'the plant\'s final report (last: {plant})', plant.get('phase') == 'finished'),
                (f'a command for every period ({len(obs.voltages)})',
                 len(obs.voltages) >= int(plant.get('commands_received', 1 << 62))),
                ('a periodic controller report after the end', ticks),
                (f'a command for every tick ({len(obs.voltages)} of {ticks})',
                 ticks and len(obs.voltages) >= ticks[-1]),
                ('a filter report after the end', filt is None or filt.poll() is not None
                 or obs.sent_after('filter', ended_ns))) if not ok]
        self.probe.wait(lambda: not missing(), timeout=WAIT_S)
        assert not missing(), f'after the end, missing: {missing()}\n{self.logs()}'
        if self.recorder is not None and self.recorder.poll() is None:
            self.wait_recorded()

    def wait_recorded(self) -> None:
        """Until the recorder's file holds what the test saw (a recorder stopped while it
        still has messages queued does not write them; on a loaded machine it lags)."""
        seen = {contract.TRUE_STATE_TOPIC: self.obs.truth, contract.VOLTAGE_TOPIC:
                self.obs.voltages, contract.ESTIMATE_TOPIC: self.obs.estimates}
        want = {_abs(t): len(seen[t]) for t in self.record if t in seen}
        mcap_file = self.mcap_file
        have, size = {}, [0]

        def written():   # (the file is read again only when it grew)
            if mcap_file.exists() and mcap_file.stat().st_size != size[0]:
                size[0] = mcap_file.stat().st_size
                have.update(readable_messages(mcap_file))
            return all(have.get(t, 0) >= n for t, n in want.items())
        self.probe.wait(written, timeout=WAIT_S)   # (what is missing, the test then says)

    def pause_quietly(self) -> None:
        """Freeze simulated time and wait until every tick so far has reached the test."""
        self.loop.pause('plant')
        counts = []

        def quiet():
            counts.append((len(self.obs.truth), len(self.obs.voltages),
                           len(self.obs.estimates)))
            return (len(counts) > 10 and len(set(counts[-10:])) == 1
                    and len(self.obs.voltages) == len(self.obs.estimates))
        self.probe.spin_until(quiet, timeout=WAIT_S, what='the ticks before the pause')

    def stop(self) -> dict:
        codes = self.loop.stop()
        if self.recorder is not None:
            codes['recorder'] = self.processes.stop(self.recorder)
        return codes

    def logs(self) -> str:
        return '\n'.join(f'--- {n} ---\n{self.loop.log_text(n)[-3000:]}'
                         for n in self.loop.processes) + self.processes.log_tails()


def recorded_statuses(mcap_file, name: str, sent_after_ns: int) -> list:
    """The statuses named like ``name`` in the /diagnostics of a bag being recorded
    (its complete chunks) that were published after ``sent_after_ns`` (system clock)."""
    if not mcap_file.exists():
        return []
    topic, channels, found = _abs(contract.DIAGNOSTICS_TOPIC), set(), []
    with open(mcap_file, 'rb') as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel) and record.topic == topic:
                    channels.add(record.id)
                elif (isinstance(record, Message) and record.channel_id in channels
                      and record.publish_time > sent_after_ns):
                    found += [s for s in deserialize_message(record.data, DiagnosticArray)
                              .status if name in s.name]
        except (McapError, ValueError, EOFError, struct.error):
            pass   # the chunk being written: what came before it counts
    return found


def read_bag(path, topics=None) -> list[BagMessage]:
    return list(read_messages(path, topics, decode=True))


def check_clean_run(run: LockstepRun, periods: int) -> None:
    """One command per period from the plant's start (the held periods, then ``periods``
    from t_0), every state/true sample, the plant content.

    (The tick at the very end, after the plant's last period, may or may not come: its
    /clock is the plant's last message, sent best effort as it exits.)
    """
    obs = run.obs
    periods += HELD_PERIODS
    grid = START_NS + np.arange(periods + 1) * PERIOD_NS
    assert np.array_equal([t for t, _ in obs.truth], grid), run.logs()
    assert len(obs.voltages) in (periods, periods + 1), (len(obs.voltages), periods + 1)
    plant = obs.last('plant')
    assert plant['phase'] == 'finished' and plant['commands_received'] == str(periods)
    assert plant['commands_rejected'] == '0', plant


# --- the filter dies and comes back ------------------------------------------------------------

def test_filter_killed_gives_zero_volts_within_a_period_plus_the_stale_timeout(
        tmp_path, processes, ros_node):
    # Lockstep: the plant keeps time while the filter is gone, since every tick is still
    # answered (after lockstep_wait_timeout_s of wall time, from what the controller has), and
    # "within one period plus the stale timeout" is judged on sim time.
    obs = Observer(ros_node, imu=True)
    duration = 10.0
    # The recorder takes imu/data too: its publisher vanishes and comes back.
    run = LockstepRun(tmp_path, ros_node, processes, obs, 'lqr', 'imu', 1.0, duration,
                      record=ANALYSIS_TOPICS + (contract.IMU_TOPIC,),
                      controller_params={'lockstep_wait_timeout_s': 0.25,
                                         'diagnostics_period_s': 0.5}).start()
    try:
        ros_node.spin_until(lambda: obs.t_ns() >= RELEASE_NS + 2_500_000_000, timeout=WAIT_S,
                            what='2.5 s of balancing')
        filt = run.loop.processes['imu_filter']
        os.kill(filt.pid, signal.SIGKILL)
        filt.wait(timeout=WAIT_S)

        def fault():
            return [k for k, v in obs.changes() if v['supervisor_state'] == 'FAULT']
        ros_node.spin_until(fault, timeout=WAIT_S, what='the stale fault')
        # Restarted under a balancing bike, the filter must be valid at once: the controller
        # does not act on a filter still learning its bias (docs/nodes.md). So, as a user
        # would, the complementary filter without its calibration. The plant runs on
        # meanwhile, slowly (each tick waits lockstep_wait_timeout_s for the filter): a
        # process frozen while a new one discovers it can stay deaf to it (seen once: the
        # plant, frozen while this filter started, never matched it, and the run stood still
        # in FAULT for 60 s). Once the filter reports (its /diagnostics, a wall-clock timer)
        # that it has the plant's samples, the plant is frozen until the recorder hears the
        # filter too: each pair of processes discovers each other on its own (milliseconds
        # to seconds here), and a recorder that found the new filter only after the run had
        # ended would not have its samples.
        restarted_ns = time.time_ns()
        filter_reports = ros_node.collect(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                          contract.DIAGNOSTICS_QOS)
        processes.start_command('imu_filter_restarted', run.loop.commands['imu_filter']
                                + ['-p', 'estimator:=complementary',
                                   '-p', 'calibration_duration_s:=0.0',
                                   '-p', 'diagnostics_period_s:=0.1'])
        raw_publishers = contract.diag_key_publishers(contract.IMU_RAW_TOPIC)

        def filter_has_the_plant():
            return any('complementary filter' in status.name
                       and int(convert.diagnostic_values(status).get(raw_publishers, 0)) >= 1
                       for msg in filter_reports for status in msg.status)
        ros_node.spin_until(filter_has_the_plant, timeout=2 * WAIT_S,
                            what='the restarted filter matched with the plant')
        run.loop.pause('plant')
        size = [0]

        def restarted_in_bag():   # (the file is read again only when it grew)
            grown = run.mcap_file.exists() and run.mcap_file.stat().st_size != size[0]
            if grown:
                size[0] = run.mcap_file.stat().st_size
            return grown and recorded_statuses(run.mcap_file, 'complementary filter',
                                               restarted_ns)
        ros_node.spin_until(restarted_in_bag, timeout=2 * WAIT_S,
                            what='the restarted filter in the bag')
        run.loop.resume('plant')

        def rearmed():
            k_f = fault()[0]
            return [k for k, v in obs.changes() if k > k_f and v['supervisor_state'] == 'ARMED']
        ros_node.spin_until(rearmed, timeout=2 * WAIT_S, what='the controller to re-arm')
        run.wait_end()
    finally:
        codes = run.stop()
    assert codes['plant'] == 0 and codes['controller'] == 0, f'{codes}\n{run.logs()}'
    assert codes['recorder'] == 0, codes
    periods = HELD_PERIODS + int(round(duration / PERIOD_S))
    assert len(obs.voltages) >= periods              # every tick answered, also while stale
    k_f, v_f = next((k, v) for k, v in obs.changes() if v['supervisor_state'] == 'FAULT')
    k_r = next(k for k, v in obs.changes() if k > k_f and v['supervisor_state'] == 'ARMED')
    # The tick that found the IMU stale: its sample was older than the timeout, by less than
    # one period more; 0 V from that tick until re-armed, the motor driven before.
    assert v_f[contract.DIAG_KEY_FAULT] == 'stale:imu' and v_f['voltage_v'] == '0'
    age = float(v_f['age_imu_s'])
    assert STALE_TIMEOUT_S < age <= STALE_TIMEOUT_S + PERIOD_S + 1e-9, age
    # From the last sample of the dead filter on (stamp, as the test saw it): the same, plus
    # at most one IMU period by which that sample can reach the controller after its stamp
    # (the plant may publish the next raw sample and its /clock meanwhile), and one more if
    # the test missed the sample the filter sent as it died. (Taken at the end: the test's
    # queue may still hold the dead filter's samples when it sees the fault. The restarted
    # filter's samples come after the plant resumed, past t_f.)
    t_f = START_NS + k_f * PERIOD_NS
    t_last_imu = max(t for t in obs.imu_stamps if t <= t_f)
    assert 0 < (t_f - t_last_imu) * 1e-9 <= STALE_TIMEOUT_S + PERIOD_S + 2 * IMU_PERIOD_S
    assert all(v == 0.0 for v in obs.voltages[k_f:k_r]), obs.voltages[k_f:k_r]
    assert obs.voltages[k_f - 1] != 0.0
    # Re-armed by itself once the filter's data was fresh again, and balancing after it.
    end = obs.last()
    assert end['supervisor_state'] == 'ARMED' and end[contract.DIAG_KEY_FAULT] == ''
    assert end['recoveries'] == '1' and end['faults'] == '1'
    tilt = np.degrees([x[0] for t, x in obs.truth if t >= obs.t_ns() - 500_000_000])
    assert np.abs(tilt).max() < SETTLED_DEG, (np.abs(tilt).max(), k_f, k_r)
    # The recorder went on through it: the bag has the first filter's samples and the
    # restarted one's, every command, and the fault as `rwbike analyze` reads it.
    messages = read_bag(run.bag_dir)
    imu = [convert.stamp_to_ns(m.message.header.stamp) for m in messages
           if m.topic == _abs(contract.IMU_TOPIC)]
    assert imu == sorted(imu) and min(imu) < t_f and max(imu) > START_NS + k_r * PERIOD_NS
    assert [m.message.data for m in messages if m.topic == _abs(contract.VOLTAGE_TOPIC)] == \
        obs.voltages
    out = _rwbike('analyze', run.bag_dir, '--json')
    assert out.returncode == 0, out.stderr
    faults = [(HELD_PERIODS + round(f['t_s'] / PERIOD_S), f['fault'])
              for f in json.loads(out.stdout)['faults']]
    assert faults == [(k_f, 'stale:imu')], faults   # (the analysis counts from t_0)


# --- non-finite input ----------------------------------------------------------------------------

def _bad_raw_imu(stamp_ns: int, kind: int) -> Imu:
    msg = convert.raw_imu([0.0, 0.0, 9.81], [0.0, 0.0, 0.0], stamp_ns)
    if kind == 0:
        msg.linear_acceleration.y = math.nan
    elif kind == 1:
        msg.angular_velocity.x = math.inf
    else:
        msg.linear_acceleration.z = 1e300
    return msg


def _bad_imu(stamp_ns: int, kind: int) -> Imu:
    msg = convert.roll_imu(0.0, 0.0, stamp_ns)
    if kind == 0:
        msg.orientation.x = math.nan
    elif kind == 1:
        msg.angular_velocity.x = -math.inf
    else:
        msg.angular_velocity.x = 1e300
    return msg


def _bad_wheel(stamp_ns: int, kind: int) -> JointState:
    msg = convert.wheel_to_joint_state(0.0, 0.0, stamp_ns)
    if kind == 0:
        msg.position = [math.nan]
    elif kind == 1:
        msg.velocity = [math.inf]
    else:
        msg.velocity = [1e300]
    return msg


#: Least wall time between two bad messages on a topic (s): a 100-deep input queue would need
#: its node stalled for a whole second to overflow.
BAD_INPUT_SPACING_S = 0.01
#: Bad messages of each kind sent while the plant is frozen, before the run goes on.
FROZEN_BAD_INPUTS = 30


@pytest.mark.parametrize('strategy', ['lqr', 'nmpc'])
def test_non_finite_input_never_gives_a_non_finite_command(tmp_path, processes, ros_node,
                                                           strategy):
    obs = Observer(ros_node)
    duration = 4.0
    topics = ANALYSIS_TOPICS + (contract.IMU_RAW_TOPIC, contract.IMU_TOPIC,
                                contract.WHEEL_TOPIC)
    run = LockstepRun(tmp_path, ros_node, processes, obs, strategy, 'imu', 2.0, duration,
                      record=topics, controller_params={'diagnostics_period_s': 0.2,
                                                        'lockstep_wait_timeout_s': 5.0},
                      filter_params={'diagnostics_period_s': 0.2})
    node = ros_node.node
    bad = {}   # topic -> (publisher, builder); only once the run is going (see below)
    sent = {t: 0 for t in (contract.IMU_RAW_TOPIC, contract.IMU_TOPIC, contract.WHEEL_TOPIC)}
    matched = {}
    frozen = []   # the plant, while the first FROZEN_BAD_INPUTS of each kind go out

    def publish_bad():
        for topic, (pub, build) in bad.items():
            pub.publish(build(obs.t_ns(), sent[topic] % 3))   # a plausible stamp
            sent[topic] += 1

    def inject():
        if not obs.truth:
            return
        if not bad:   # not before t_0: a probe publisher must not stand in for the filter
            # As deep as the plant's writers: a sample a loaded reader missed at first is
            # resent from the writer's history, which must still hold it.
            qos = contract.stream_qos(1.0 / contract.CONTROL_PERIOD_S)
            bad[contract.IMU_RAW_TOPIC] = (node.create_publisher(
                Imu, contract.IMU_RAW_TOPIC, qos), _bad_raw_imu)
            bad[contract.IMU_TOPIC] = (node.create_publisher(
                Imu, contract.IMU_TOPIC, qos), _bad_imu)
            bad[contract.WHEEL_TOPIC] = (node.create_publisher(
                JointState, contract.WHEEL_TOPIC, qos), _bad_wheel)
            # Frozen until the first bad messages are out: a lockstep run is over in well
            # under a second of wall time, which the wall-clock spacing below would
            # otherwise turn into however few messages the machine's speed allows.
            run.loop.pause('plant')
            frozen.append('plant')
        # Once the node and the recorder are matched, on the writers' side and on the
        # nodes' own (a reader drops what a writer sends before it has matched that
        # writer), and a moment more for the recorder, publish one bad message each.
        if not all(pub.get_subscription_count() >= 2 for pub, _ in bad.values()):
            return
        ctrl, filt = obs.last(), obs.last('filter')
        if not (int(filt.get(contract.diag_key_publishers(contract.IMU_RAW_TOPIC), 0)) >= 2
                and all(int(ctrl.get(contract.diag_key_publishers(t), 0)) >= 2
                        for t in (contract.IMU_TOPIC, contract.WHEEL_TOPIC))):
            return
        matched.setdefault('since', time.monotonic())
        if time.monotonic() - matched['since'] < 0.5:
            return
        # One of each per period of the run (as often as real samples come; more, at the
        # rate the test spins, floods a loaded machine until the run crawls), and at most one
        # per BAD_INPUT_SPACING_S of wall time: a test that lagged the run catches up on its
        # backlog of samples in a burst, and 250 bad messages in 0.3 s overflowed the
        # controller's 100-deep input queue (it counted 362 of 463).
        now = time.monotonic()
        if now - matched.get('sent_at', -math.inf) < BAD_INPUT_SPACING_S:
            return
        if frozen:
            matched['sent_at'] = now
            publish_bad()
            if sent[contract.IMU_TOPIC] >= FROZEN_BAD_INPUTS:
                run.loop.resume(frozen.pop())
            return
        if matched.get('at_ns') == obs.t_ns():
            return
        matched['at_ns'], matched['sent_at'] = obs.t_ns(), now
        publish_bad()

    def refused(ctrl, source):
        return sum(int(v) for k, v in ctrl.items() if k.startswith(f'input_rejected:{source}:'))

    def all_counted():   # the last bad messages are counted a moment after the end
        ctrl, filt = obs.last(), obs.last('filter')
        return (refused(ctrl, 'imu') == sent[contract.IMU_TOPIC]
                and refused(ctrl, 'wheel') == sent[contract.WHEEL_TOPIC]
                and int(filt.get('rejected_non_finite', 0))
                + int(filt.get('rejected_out_of_range', 0)) == sent[contract.IMU_RAW_TOPIC])

    try:
        run.start()
        run.wait_end(during=inject)
        ros_node.wait(all_counted, timeout=WAIT_S)
    finally:
        if frozen:
            run.loop.resume(frozen.pop())
        codes = run.stop()
    assert all(c == 0 for c in codes.values()), f'{codes}\n{run.logs()}'
    assert all(n >= FROZEN_BAD_INPUTS for n in sent.values()), sent
    periods = int(round(duration / PERIOD_S))
    check_clean_run(run, periods)
    # Every command of the run's bag is finite and within the limit, one per period.
    messages = read_bag(run.bag_dir)
    volts = [m.message.data for m in messages if m.topic == _abs(contract.VOLTAGE_TOPIC)]
    assert len(volts) in (HELD_PERIODS + periods, HELD_PERIODS + periods + 1)
    assert all(math.isfinite(v) and abs(v) <= LIMIT_V for v in volts)
    assert volts == obs.voltages
    # The bad input was on the wire and is in the bag too (no recorded data lost)...
    bad_in_bag = {t: 0 for t in sent}
    for m in messages:
        topic = m.topic.lstrip('/')
        if topic in (contract.IMU_RAW_TOPIC, contract.IMU_TOPIC):
            values = [m.message.linear_acceleration.y, m.message.linear_acceleration.z,
                      m.message.angular_velocity.x, m.message.orientation.x]
        elif topic == contract.WHEEL_TOPIC:
            values = [*m.message.position, *m.message.velocity]
        else:
            continue
        bad_in_bag[topic] += not all(math.isfinite(v) and abs(v) < 1e100 for v in values)
    assert bad_in_bag == sent
    # ... and each node said what it refused; the filter let nothing non-finite through.
    ctrl = obs.last()
    for source in ('imu', 'wheel'):
        assert refused(ctrl, source) == sent[contract.IMU_TOPIC if source == 'imu'
                                             else contract.WHEEL_TOPIC], (source, ctrl, sent)
    assert int(ctrl['input_rejected:imu:non_finite']) > 0
    assert int(ctrl['input_rejected:wheel:out_of_range']) > 0
    filt = obs.last('filter')
    assert int(filt['rejected_non_finite']) + int(filt['rejected_out_of_range']) == \
        sent[contract.IMU_RAW_TOPIC]
    assert filt['dropped_non_finite_output'] == '0'
    assert ctrl['supervisor_state'] == 'ARMED' and ctrl['stale_ticks'] == '0'
    assert all(np.all(np.isfinite(x)) for _, x in obs.estimates)
    tilt = np.degrees([x[0] for _, x in obs.truth[-50:]])
    assert np.abs(tilt).max() < SETTLED_DEG


# --- solver failure and deadline overrun ---------------------------------------------------------

def _rwbike(*args) -> subprocess.CompletedProcess:
    exe = shutil.which('rwbike')
    assert exe, 'run the tests in the sourced workspace (bash scripts/ws.sh ...)'
    return subprocess.run([exe, *map(str, args)], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize('fault', ['fail', 'slow'])
@pytest.mark.parametrize('strategy', ['lmpc', 'nmpc'])
def test_mpc_failure_falls_back_to_lqr_latches_and_resumes(tmp_path, processes, ros_node,
                                                           strategy, fault):
    obs = Observer(ros_node)
    # The switches happen on the test's view of the run, which can lag the loop by seconds
    # of simulated time on a loaded machine (under a second `make test`, "1 s after the
    # release" as the test saw it was the end of a 3.5 s run, with no period left for the
    # fault): the 7 s after the first switch are that room.
    duration = 8.0
    run = LockstepRun(tmp_path, ros_node, processes, obs, strategy, 'ideal', 1.0, duration,
                      record=ANALYSIS_TOPICS,
                      controller_params={'lockstep_wait_timeout_s': 5.0})
    steps = []   # [(mode, first tick with it)]

    def during():
        t = obs.t_ns()
        if not steps and t >= RELEASE_NS + 1_000_000_000:
            mode, after = fault, None
        elif len(steps) == 1 and len(obs.voltages) >= steps[0][1] + 10:
            mode, after = 'none', None
        else:
            return
        run.pause_quietly()
        after = len(obs.voltages)   # the next command is for this period
        set_parameter(ros_node, 'fault_injection', mode)
        run.loop.resume('plant')
        steps.append((mode, after))

    try:
        run.start()
        run.wait_end(during=during)
    finally:
        codes = run.stop()
    assert all(c == 0 for c in codes.values()), f'{codes}\n{run.logs()}'
    assert [m for m, _ in steps] == [fault, 'none'], steps
    periods = int(round(duration / PERIOD_S))
    check_clean_run(run, periods)
    (_, k_a), (_, k_b) = steps
    why = {'fail': 'failed', 'slow': 'overrun'}[fault]
    # Diagnostics, as the test received them: one change report per transition.
    changes = [(k, v) for k, v in obs.changes() if k >= k_a - 1]
    got = [(k, v[contract.DIAG_KEY_STRATEGY], v[contract.DIAG_KEY_FAULT], v['fallback'],
            v['fault_injection']) for k, v in changes]
    assert got == [
        (k_a, 'lqr', f'strategy_failure:{why}', 'true', fault),       # LQR the same tick
        (k_a + 2, 'lqr', f'strategy_failure:{why},fallback_latched', 'true', fault),  # 3rd
        (k_a + 3, 'lqr', 'fallback_latched', 'true', fault),          # latched: MPC a shadow
        (k_b, 'lqr', 'fallback_latched', 'true', 'none'),             # 1st good shadow solve
        (k_b + 49, 'lqr', '', 'true', 'none'),                        # the 50th: released
        (k_b + 50, strategy, '', 'false', 'none'),                    # MPC applied again
    ], got
    last = obs.last()
    assert last['fallback_latched'] == '1' and last['fallback_released'] == '1'
    assert last[f'strategy_failure:{strategy}:{why}'] == '3'
    assert last[f'shadow_failure:{strategy}:{why}'] == str(k_b - k_a - 3)
    assert last['fallback_ticks'] == str(k_b + 50 - k_a)
    # The commands: the selected MPC up to k_a - 1 (replayed offline from the same states),
    # exactly the LQR law of each state from k_a to k_b + 49.
    states = np.array([x for _, x in obs.estimates])
    np.testing.assert_array_equal(states, np.array([x for _, x in obs.truth]))
    mpc = make_strategy(strategy, StrategyConfig())
    mpc.reset(states[0], 0.0)
    replay = [mpc.compute(x).voltage for x in states[:k_a]]
    np.testing.assert_allclose(obs.voltages[:k_a], replay, rtol=0, atol=1e-9)
    lqr = LqrStrategy(StrategyConfig())
    assert obs.voltages[k_a:k_b + 50] == [lqr.compute(x).voltage for x in states[k_a:k_b + 50]]
    # The same in the bag, as `rwbike analyze` reads it.
    messages = read_bag(run.bag_dir, [_abs(contract.VOLTAGE_TOPIC)])
    assert [m.message.data for m in messages] == obs.voltages
    out = _rwbike('analyze', run.bag_dir, '--json')
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    switches = [(HELD_PERIODS + round(s['t_s'] / PERIOD_S), s['from'], s['to'])
                for s in report['strategy_switches']]   # (the analysis counts from t_0)
    assert switches == [(k_a, strategy, 'lqr'), (k_b + 50, 'lqr', strategy)]
    faults = [(HELD_PERIODS + round(f['t_s'] / PERIOD_S), f['fault']) for f in report['faults']]
    assert faults == [(k_a, f'strategy_failure:{why}'),
                      (k_a + 2, f'strategy_failure:{why},fallback_latched'),
                      (k_a + 3, 'fallback_latched')], faults
    tilt = np.degrees([x[0] for _, x in obs.truth[-50:]])
    assert np.abs(tilt).max() < SETTLED_DEG


# --- the controller dies: the plant's watchdog ----------------------------------------------------

def test_controller_killed_the_plant_watchdog_applies_zero_volts(tmp_path, ros_node):
    obs = Observer(ros_node)
    loop = prepare_loop('realtime', 'ideal', 'lqr', 1.0, 0.0, log_dir=tmp_path,
                        plant_params={'diagnostics_period_s': 0.1,
                                      'command_timeout_s': COMMAND_TIMEOUT_S})
    try:
        loop.start('controller')
        ros_node.spin_until(lambda: ros_node.node.count_publishers(contract.VOLTAGE_TOPIC) >= 1,
                            timeout=WAIT_S, what='the controller')
        loop.start('plant')
        ros_node.spin_until(lambda: obs.last('plant').get('watchdog_active') == 'False'
                            and obs.last('plant').get('phase') == 'running'
                            and int(obs.last('plant').get('commands_received', 0)) > 100,
                            timeout=WAIT_S, what='the loop running (the bike let go)')

        def frozen_while_driving():
            # Frozen (SIGSTOP), every command it sent taken: killed only if the last one
            # drives the motor (on a loaded machine a stale input can make it 0 V a while).
            sent = len(obs.voltages)
            assert ros_node.wait(lambda: len(obs.voltages) >= sent + 5
                                 and all(v != 0.0 for v in obs.voltages[-5:]),
                                 timeout=WAIT_S), f'not driving the motor: {obs.last()}'
            loop.pause('controller')
            counts = []

            def quiet():
                counts.append(len(obs.voltages))
                return len(counts) > 10 and len(set(counts[-10:])) == 1
            ros_node.spin_until(quiet, timeout=WAIT_S, what='the commands before the pause')
            if obs.voltages[-1] != 0.0:
                return True
            loop.resume('controller')
            return False
        ros_node.spin_until(frozen_while_driving, timeout=WAIT_S, what='a driving command')
        os.kill(loop.processes['controller'].pid, signal.SIGKILL)
        loop.processes['controller'].wait(timeout=WAIT_S)
        killed_at, reports_at = len(obs.truth), len(obs.plant)

        def held_a_while():   # three reports (0.1 s apart) and 20 samples since the trip
            held = [v for _, v, _, _ in obs.plant[reports_at:] if v['watchdog_active'] == 'True']
            return len(held) >= 3 and sum(
                t >= seconds_to_ns(held[0]['watchdog_tripped_at_s'])
                for t, _ in obs.truth[killed_at:]) >= 20
        ros_node.spin_until(held_a_while, timeout=WAIT_S, what='the watchdog holding 0 V')
    finally:
        codes = loop.stop()
    assert codes['plant'] == 0 and codes['controller'] == -signal.SIGKILL, codes
    _, plant, level, message = next(r for r in obs.plant[reports_at:]
                                    if r[1]['watchdog_active'] == 'True')
    # On the plant's clock: 0 V exactly the timeout after the last command, and held.
    last_cmd_ns = seconds_to_ns(plant['last_command_time_s'])
    trip_ns = seconds_to_ns(plant['watchdog_tripped_at_s'])
    assert trip_ns - last_cmd_ns == round(COMMAND_TIMEOUT_S * 1e9), (last_cmd_ns, trip_ns)
    assert plant['applied_voltage_v'] == '0' and int(plant['watchdog_trips']) >= 1
    assert level == 1 and 'watchdog' in message
    # (An earlier trip is possible: on a loaded machine a command can come late; each
    # next command clears it.) From this trip on it holds: no command came any more.
    held = [v for _, v, _, _ in obs.plant[reports_at:] if v['watchdog_active'] == 'True']
    assert held[-1] is obs.last('plant') and held[-1]['applied_voltage_v'] == '0'
    assert {v['watchdog_tripped_at_s'] for v in held} == {plant['watchdog_tripped_at_s']}
    assert obs.voltages[-1] != 0.0     # the controller was driving the motor when it died
    # The bike moves as the nonlinear model does with the motor at 0 V from the trip on
    # (consecutive state/true samples one truth period apart: nothing skipped between).
    params = model.preset('paper')
    after = [(t, x) for t, x in obs.truth[killed_at:] if t >= trip_ns]
    pairs = [(a, b) for a, b in zip(after, after[1:]) if b[0] - a[0] == PERIOD_NS]
    assert len(pairs) >= 10, len(pairs)
    for (_, xa), (_, xb) in pairs:
        np.testing.assert_allclose(xb, model.integrate(params, xa, 0.0, PERIOD_S, 0.001),
                                   rtol=0, atol=1e-8)


# --- a fall, and re-arming ------------------------------------------------------------------------

def test_push_beyond_recovery_is_fallen_at_zero_volts_and_rearms_once_upright(
        tmp_path, processes, ros_node):
    obs = Observer(ros_node)
    push_pub = ros_node.node.create_publisher(type(convert.push_msg(0.0)),
                                              contract.DISTURBANCE_TOPIC, contract.STREAM_QOS)
    # Upright at rest (0°): an equilibrium, so the reset bike stays put at 0 V until armed.
    run = LockstepRun(tmp_path, ros_node, processes, obs, 'lqr', 'ideal', 0.0, 0.0,
                      controller_params={'lockstep_wait_timeout_s': 0.2})
    try:
        run.start()
        ros_node.spin_until(lambda: obs.truth and push_pub.get_subscription_count() >= 1,
                            timeout=WAIT_S, what='the run and the push subscription')
        publish_push(ros_node, obs, push_pub, convert.push_msg(40.0, RELEASE_NS + 500_000_000),
                     count=1)   # a hard kick

        def fallen():
            return [k for k, v in obs.changes() if v['supervisor_state'] == 'FALLEN']
        ros_node.spin_until(fallen, timeout=WAIT_S, what='FALLEN')
        refused = call_trigger(ros_node, '/controller/arm')
        reset = call_trigger(ros_node, '/plant/reset')
        assert reset.success, reset.message
        n_reset = len(obs.voltages)

        def arm():   # once a tick has seen the upright bike, the request is granted
            ros_node.spin_for(0.1)
            return call_trigger(ros_node, '/controller/arm').success
        ros_node.spin_until(arm, timeout=WAIT_S, what='arming once upright')
        armed_t = obs.t_ns()
        push_pub.publish(convert.push_msg(4.0, armed_t + 300_000_000))      # a small push

        def balanced():
            return obs.t_ns() > armed_t + 3_000_000_000
        ros_node.spin_until(balanced, timeout=2 * WAIT_S, what='3 s after re-arming')
    finally:
        codes = run.stop()
    assert codes['plant'] == 0 and codes['controller'] == 0, f'{codes}\n{run.logs()}'
    k_fall = fallen()[0]
    v_fall = dict(obs.changes())[k_fall]
    assert v_fall[contract.DIAG_KEY_FAULT] == 'fallen' and v_fall['voltage_v'] == '0'
    truth = dict(obs.truth)
    t_fall = START_NS + k_fall * PERIOD_NS
    # Beyond the fall limit (25°) for more than 0.1 s before FALLEN, and 0 V from then on.
    over = [t for t, x in obs.truth if abs(math.degrees(x[0])) > 25.0 and t < t_fall]
    assert over and t_fall - over[0] > 100_000_000 and t_fall - over[0] <= 110_000_000
    assert all(abs(math.degrees(truth[START_NS + k * PERIOD_NS][0])) > 25.0
               for k in range(k_fall - 10, k_fall + 1))
    k_armed = next(k for k, v in obs.changes() if k > k_fall and v['supervisor_state'] ==
                   'ARMED')
    assert all(v == 0.0 for v in obs.voltages[k_fall:k_armed])
    assert k_armed >= n_reset
    # Re-arming was refused while down, granted once upright; then it balanced a push.
    assert not refused.success and refused.message.startswith('refused'), refused.message
    assert any(v != 0.0 for v in obs.voltages[k_armed:])
    end = obs.last()
    assert end['supervisor_state'] == 'ARMED' and end['falls'] == '1'
    assert int(end['arm_refused']) >= 1 and end['arms'] == '2'
    after = np.degrees([x[0] for t, x in obs.truth if t > armed_t])
    assert np.abs(after).max() > 0.3          # the push moved it ...
    assert np.abs(after[-50:]).max() < SETTLED_DEG   # ... and it was caught


# --- the recorder is killed over the running loop -------------------------------------------------

def test_recorder_killed_mid_run_loses_at_most_the_last_chunk(tmp_path, processes, ros_node):
    compared = (contract.TRUE_STATE_TOPIC, contract.ESTIMATE_TOPIC, contract.VOLTAGE_TOPIC)
    obs = Observer(ros_node, raw=compared)
    duration = 6.0
    # Chunks of 0.25 s (wall clock): a lockstep run goes faster than real time, and the kill
    # must come when part of the run is on disk and part is not.
    chunk_s = 0.25
    run = LockstepRun(tmp_path, ros_node, processes, obs, 'nmpc', 'ideal', 2.0, duration,
                      record=ANALYSIS_TOPICS + (contract.WHEEL_TOPIC, contract.IMU_RAW_TOPIC),
                      record_options=('--max-chunk-duration', str(chunk_s)),
                      controller_params={'lockstep_wait_timeout_s': 5.0})
    mcap_file = run.bag_dir / 'run_0.mcap'
    killed = {}
    scanned = {'size': 0}

    def kill_recorder():
        # Killed once two chunks are on disk holding the state/true samples up to 0.5 s after
        # the release (the recorder has them from the first, with no gap: that is asserted
        # below), so the bag has some of the free run to analyse: conditions on the file,
        # however fast the run goes (it is read again only when it grew). The test's own
        # view is not enough: under load the recorder lagged it, and the bag killed at 0.5 s
        # past the release (as the test saw it) held only the held samples.
        if (killed or not obs.truth or obs.t_ns() < RELEASE_NS + 500_000_000
                or not mcap_file.exists()):
            return
        size = mcap_file.stat().st_size
        if size == scanned['size']:
            return
        scanned['size'] = size
        on_disk = scan_mcap(mcap_file)
        if on_disk.chunks < 2 or on_disk.topic_counts().get(_abs(contract.TRUE_STATE_TOPIC),
                                                             0) <= HELD_PERIODS + 50:
            return
        os.kill(run.recorder.pid, signal.SIGKILL)
        killed['flushed'] = sum(on_disk.topic_counts().values())
        killed['at_ns'] = obs.t_ns()

    try:
        run.start()
        run.wait_end(during=kill_recorder)
        run.recorder.wait(timeout=WAIT_S)
    finally:
        codes = run.stop()
    assert codes['recorder'] == -signal.SIGKILL and killed, codes
    assert codes['plant'] == 0 and codes['controller'] == 0, f'{codes}\n{run.logs()}'
    check_clean_run(run, int(round(duration / PERIOD_S)))   # the loop did not notice
    assert not (run.bag_dir / 'metadata.yaml').exists()

    report = recover_bag(run.bag_dir)

    # Readable by both readers, every message decodes; metadata.yaml agrees.
    with AnyReader([run.bag_dir], default_typestore=jazzy_typestore()) as reader:
        kept = [(c.topic, bytes(d)) for c, _, d in reader.messages()]
        for conn, _, data in reader.messages():
            reader.deserialize(data, conn.msgtype)
    with open(mcap_file, 'rb') as f:
        mcap_reader = make_reader(f)
        summary = mcap_reader.get_summary()
        # In file order: the order the recorder wrote them, i.e. received them. (Sorted by log
        # time, messages received in one batch, with the same receive stamp, may swap.)
        via_mcap = [(ch.topic, bytes(m.data))
                    for _, ch, m in mcap_reader.iter_messages(log_time_order=False)]
    assert sorted(via_mcap) == sorted(kept) and len(kept) == report.message_count
    info = bag_info(run.bag_dir)
    assert sum(t.message_count for t in info.topics.values()) == len(kept)
    # Every flushed chunk is kept (at least what was on disk just before the kill): only
    # the chunk in memory (at most --max-chunk-duration of messages) or one being written
    # when the kill came can be lost.
    what = (killed, report.as_dict())
    assert report.message_count >= killed['flushed'] > 0, what
    assert killed['at_ns'] < RELEASE_NS + int(duration * 1e9), what     # it was mid-run
    assert all(p.reason == 'truncated' for p in report.lost) and len(report.lost) <= 1, what
    assert len(summary.chunk_indexes) >= 2, what
    # What was kept is, topic by topic, the run from its first message with no gap.
    for topic in compared:
        in_bag = [d for t, d in via_mcap if t == _abs(topic)]
        assert 0 < len(in_bag) <= len(obs.raw[topic]), (topic, len(in_bag), what)
        assert in_bag == obs.raw[topic][:len(in_bag)], (topic, what)
    analysis = _rwbike('analyze', run.bag_dir, '--json')
    assert analysis.returncode == 0, analysis.stderr


# --- time going back ------------------------------------------------------------------------------

def test_time_going_back_resets_the_filter_and_the_controller(processes, ros_node):
    """A looped replay: stamps (and here the sensor data) start again from the beginning."""
    node = ros_node.node
    raw = node.create_publisher(Imu, contract.IMU_RAW_TOPIC, contract.STREAM_QOS)
    wheel = node.create_publisher(JointState, contract.WHEEL_TOPIC, contract.STREAM_QOS)
    obs = Observer(ros_node, imu=True)
    processes.start('rwbike_imu', 'complementary_filter',
                    params={'calibration_duration_s': 0.0, 'diagnostics_period_s': 0.2})
    processes.start('rwbike_control', 'controller',
                    params={'sensing': 'imu', 'strategy': 'nmpc', 'diagnostics_period_s': 0.2,
                            'stale_timeout_s': 5.0})
    ros_node.spin_until(lambda: raw.get_subscription_count() >= 1
                        and wheel.get_subscription_count() >= 1
                        and node.count_publishers(contract.IMU_TOPIC) >= 1
                        and obs.matched[contract.VOLTAGE_TOPIC] >= 1,
                        timeout=WAIT_S, what='the filter and the controller')
    tilt = math.radians(1.0)
    accel = [0.0, 9.81 * math.sin(tilt), 9.81 * math.cos(tilt)]

    published = [0]

    def play(t0_ns, n):
        for i in range(n):
            t = t0_ns + i * 5_000_000
            raw.publish(convert.raw_imu(accel, [0.0, 0.0, 0.0], t))
            if i % 2 == 0:
                wheel.publish(convert.wheel_to_joint_state(0.1 * i, 2.0, t))
            published[0] += 1
            ros_node.spin_for(0.004)
            # Never more than 50 samples ahead of the filter's output (the streams keep
            # 100): a filter descheduled on a loaded machine must not lose any.
            ros_node.spin_until(lambda: len(obs.imu_stamps) >= published[0] - 50,
                                timeout=WAIT_S, what='the filter keeping up')

    play(20 * START_NS, 300)       # 1.5 s of data ...
    ros_node.spin_until(lambda: obs.last('filter').get('accepted') == '300',
                        timeout=WAIT_S, what='the first pass')
    play(20 * START_NS, 300)       # ... and the same again: the stamps go back 1.5 s
    ros_node.spin_until(lambda: obs.last('filter').get('accepted') == '600'
                        and int(obs.last().get('time_resets', '0')) >= 1,
                        timeout=WAIT_S, what='the replay')
    filt, ctrl = obs.last('filter'), obs.last()
    assert filt['resets'] == '1' and filt['rejected'] == '0'
    assert not any(k.startswith('input_rejected:') for k in ctrl), ctrl
    assert all(math.isfinite(v) and abs(v) <= LIMIT_V for v in obs.voltages)
    assert len(obs.voltages) > 0


# --- arm and disarm --------------------------------------------------------------------------

def test_disarm_stops_the_motor_until_armed_again(processes, ros_node):
    node = ros_node.node
    truth = node.create_publisher(JointState, contract.TRUE_STATE_TOPIC, contract.STREAM_QOS)
    obs = Observer(ros_node)
    processes.start('rwbike_control', 'controller',
                    params={'sensing': 'ideal', 'diagnostics_period_s': 0.1,
                            'stale_timeout_s': 5.0})
    ros_node.spin_until(lambda: truth.get_subscription_count() >= 1
                        and obs.matched[contract.VOLTAGE_TOPIC] >= 1, timeout=WAIT_S,
                        what='the controller')
    x = np.array([math.radians(0.5), 0.02, 0.3, 1.5])
    want = LqrStrategy(StrategyConfig()).compute(x).voltage

    def feed_until(predicate, what):
        def step():
            truth.publish(convert.state_to_joint_state(x, node.get_clock().now().nanoseconds))
            ros_node.spin_for(0.02)
            return predicate()
        ros_node.spin_until(step, timeout=WAIT_S, what=what)

    feed_until(lambda: obs.voltages and obs.voltages[-1] == want, 'auto-armed, LQR')
    off = call_trigger(ros_node, '/controller/disarm')
    assert off.success and off.message == 'disarmed'
    n = len(obs.voltages)
    # Commands computed before the disarm can still be on their way: 20 in a row at 0 V
    # are waited for (and auto-arm does not re-arm: they would not come).
    feed_until(lambda: len(obs.voltages) > n + 20
               and obs.last().get('supervisor_state') == 'DISARMED'
               and all(v == 0.0 for v in obs.voltages[-20:]), 'disarmed: 20 commands at 0 V')
    on = call_trigger(ros_node, '/controller/arm')
    assert on.success and on.message == 'armed (was disarmed)', on.message
    # (The report that counts the second arming comes with the next diagnostics period.)
    feed_until(lambda: obs.voltages[-1] == want and obs.last().get('arms') == '2',
               'armed again, and reported')
