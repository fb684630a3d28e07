"""The recorder and the player as real processes (``ros2 run rwbike_msgs_py record|play``).

A probe node in the test process publishes real messages of the contract's types; the
bags are then read as outside tools would (rosbags' AnyReader with only the bag's own
definitions, the mcap library) and compared with what was published.
"""

from __future__ import annotations

import signal
import time

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64

from rwbike_msgs_py import bag, contract, convert

pytestmark = pytest.mark.timeout(120)

#: Recorder options that keep the tests quick: fast discovery, small chunks in time.
FAST = ('--discovery-interval', '0.2', '--max-chunk-duration', '0.2')
MATCH_TIMEOUT_S = 30.0
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
BEST_EFFORT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                             reliability=ReliabilityPolicy.BEST_EFFORT)


def _record(processes, out, *args):
    return processes.start('rwbike_msgs_py', 'record', '-o', str(out), *FAST, *args)


def _play(processes, bag_path, *args):
    return processes.start('rwbike_msgs_py', 'play', str(bag_path), *args)


def _mcap_file(bag_dir):
    return bag_dir / f'{bag_dir.name}_0.mcap'


def _wait_matched(probe, publishers, what='the recorder to subscribe'):
    probe.spin_until(lambda: all(p.get_subscription_count() > 0 for p in publishers),
                     timeout=MATCH_TIMEOUT_S, what=what)


def _wait_recorded(probe, bag_dir, expected: dict, proc=None, processes=None):
    """Spin until the recorder's (unclosed) file holds at least ``expected`` per topic."""
    def done():
        if proc is not None and proc.poll() is not None:
            raise AssertionError('recorder ended early:\n' + processes.log_text(proc))
        have = bag.readable_messages(_mcap_file(bag_dir))
        return all(have.get(t, 0) >= n for t, n in expected.items())
    probe.spin_until(done, timeout=MATCH_TIMEOUT_S, what=f'{expected} in {bag_dir}')


def _wait_ready(processes, proc, timeout_s=MATCH_TIMEOUT_S):
    """Wait (wall clock) until the recorder says it is recording."""
    end = time.monotonic() + timeout_s
    while 'recording ' not in processes.log_text(proc):
        assert proc.poll() is None, processes.log_text(proc)
        assert time.monotonic() < end, 'the recorder did not start:\n' + processes.log_text(proc)
        time.sleep(0.05)


def _stop_cleanly(processes, proc, sig=signal.SIGINT):
    rc = processes.stop(proc, sig)
    log = processes.log_text(proc)
    assert rc == 0, log
    assert 'Traceback' not in log, log
    return log


def _joint_state(i: int) -> JointState:
    return convert.state_to_joint_state([0.001 * i, 0.0, 0.01 * i, -0.5 * i],
                                        1_000_000_000 + i * 10_000_000)


def _diagnostics(i: int) -> DiagnosticArray:
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name='probe', message=f'n{i}',
                              values=[KeyValue(key=contract.DIAG_KEY_STRATEGY, value='lqr')])
    return DiagnosticArray(status=[status])


def test_recorder_writes_what_was_published(processes, ros_node, tmp_path):
    """Named topics (one appears later), adapted QoS, a publisher that vanishes and returns."""
    node = ros_node.node
    latched = node.create_publisher(Float64, 'test/latched', LATCHED_QOS)
    latched.publish(Float64(data=42.0))  # before the recorder exists: transient local
    out = tmp_path / 'run'
    topics = [contract.TRUE_STATE_TOPIC, contract.IMU_RAW_TOPIC, contract.VOLTAGE_TOPIC,
              contract.DIAGNOSTICS_TOPIC, contract.CLOCK_TOPIC, contract.ESTIMATE_TOPIC,
              'test/latched', 'test/best_effort']
    t_start = time.time_ns()
    rec = _record(processes, out, *topics)
    pubs = {
        'state': node.create_publisher(JointState, contract.TRUE_STATE_TOPIC,
                                       contract.STREAM_QOS),
        'imu': node.create_publisher(Imu, contract.IMU_RAW_TOPIC, contract.STREAM_QOS),
        'volt': node.create_publisher(Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS),
        'diag': node.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                      contract.DIAGNOSTICS_QOS),
        'clock': node.create_publisher(Clock, contract.CLOCK_TOPIC, contract.CLOCK_QOS),
        'be': node.create_publisher(Float64, 'test/best_effort', BEST_EFFORT_QOS),
    }
    _wait_matched(ros_node, [*pubs.values(), latched])
    n = 20
    for i in range(n):
        pubs['state'].publish(_joint_state(i))
        pubs['imu'].publish(convert.raw_imu([0.0, 0.1 * i, 9.81], [0.01 * i, 0.0, 0.0],
                                            1_000_000_000 + i * 5_000_000))
        pubs['volt'].publish(convert.voltage_msg(0.5 * i))
        pubs['diag'].publish(_diagnostics(i))
        pubs['clock'].publish(Clock(clock=convert.ns_to_stamp(1_000_000_000 + i)))
        pubs['be'].publish(Float64(data=float(i)))
        ros_node.spin_for(0.005)
    # The state publisher vanishes and comes back; a named topic appears only now.
    node.destroy_publisher(pubs['state'])
    ros_node.spin_for(0.5)
    pubs['state'] = node.create_publisher(JointState, contract.TRUE_STATE_TOPIC,
                                          contract.STREAM_QOS)
    estimate = node.create_publisher(JointState, contract.ESTIMATE_TOPIC, contract.STREAM_QOS)
    _wait_matched(ros_node, [pubs['state'], estimate], 'the returning and the late topic')
    for i in range(n, n + 5):
        pubs['state'].publish(_joint_state(i))
        estimate.publish(_joint_state(i))
    expected = {'/state/true': n + 5, '/imu/data_raw': n, '/motor/voltage_cmd': n,
                '/diagnostics': n, '/clock': n, '/state/estimate': 5, '/test/latched': 1}
    _wait_recorded(ros_node, out, expected, rec, processes)

    # The recorder adapted its subscriptions to the publishers.
    sub_be = node.get_subscriptions_info_by_topic('/test/best_effort')
    sub_latched = node.get_subscriptions_info_by_topic('/test/latched')
    assert sub_be[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert sub_latched[0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    type_hashes = {t: str(node.get_publishers_info_by_topic(t)[0].topic_type_hash)
                   for t in expected}
    _stop_cleanly(processes, rec)
    t_end = time.time_ns()

    info = bag.bag_info(out)
    counts = {t: i.message_count for t, i in info.topics.items()}
    assert {t: counts[t] for t in expected} == expected
    assert 1 <= counts['/test/best_effort'] <= n

    # metadata.yaml, the MCAP summary and AnyReader agree.
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    meta_counts = {t['topic_metadata']['name']: t['message_count']
                   for t in meta['topics_with_message_count']}
    with open(_mcap_file(out), 'rb') as f:
        summary = make_reader(f).get_summary()
    assert {summary.channels[c].topic: k
            for c, k in summary.statistics.channel_message_counts.items()} == meta_counts
    assert meta_counts == counts
    qos_by_topic = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
                    for t in meta['topics_with_message_count']}
    assert qos_by_topic['/test/latched'][0]['durability'] == 'transient_local'
    assert qos_by_topic['/test/best_effort'][0]['reliability'] == 'best_effort'
    assert qos_by_topic['/state/true'][0]['reliability'] == 'reliable'

    # The definitions are the Jazzy ones: a type store built only from the bag's schemas
    # decodes everything and hashes every type as rclpy does.
    fresh = get_typestore(Stores.EMPTY)
    for schema in summary.schemas.values():
        fresh.register(get_types_from_msg(schema.data.decode(), schema.name))
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    for topic, type_hash in type_hashes.items():
        msgtype = info.topics[topic].msgtype
        assert fresh.hash_rihs01(msgtype) == type_hash == jazzy.hash_rihs01(msgtype)
    decoded: dict[str, list] = {}
    with AnyReader([out]) as reader:
        for conn, stamp, raw in reader.messages():
            decoded.setdefault(conn.topic, []).append(
                (stamp, fresh.deserialize_cdr(raw, conn.msgtype)))
    assert [m.position[0] for _, m in decoded['/state/true']] == pytest.approx(
        [0.001 * i for i in range(n + 5)])
    assert [m.data for _, m in decoded['/motor/voltage_cmd']] == [0.5 * i for i in range(n)]
    assert [m.status[0].message for _, m in decoded['/diagnostics']] == [
        f'n{i}' for i in range(n)]
    assert decoded['/test/latched'][0][1].data == 42.0
    assert [m.linear_acceleration.y for _, m in decoded['/imu/data_raw']] == pytest.approx(
        [0.1 * i for i in range(n)])
    # Log times are receive times: on the system clock, in order.
    stamps = [s for s, _ in decoded['/state/true']]
    assert stamps == sorted(stamps) and t_start <= stamps[0] and stamps[-1] <= t_end


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_closes_the_bag_and_all_finds_new_topics(processes, ros_node, tmp_path, sig):
    out = tmp_path / 'all'
    rec = _record(processes, out, '--all')
    ros_node.spin_for(0.5)  # the topic below appears after the recorder started
    pub = ros_node.node.create_publisher(Float64, 'test/late', contract.COMMAND_QOS)
    _wait_matched(ros_node, [pub])
    for i in range(10):
        pub.publish(Float64(data=float(i)))
    _wait_recorded(ros_node, out, {'/test/late': 10}, rec, processes)
    log = _stop_cleanly(processes, rec, sig)
    assert 'wrote' in log
    info = bag.bag_info(out)
    assert info.topics['/test/late'].message_count == 10
    data = [m.message.data for m in bag.read_messages(out, ['/test/late'], decode=True)]
    assert data == [float(i) for i in range(10)]


def test_existing_output_is_refused_unless_overwrite(processes, tmp_path):
    out = tmp_path / 'old'
    bag.write_bag(out, [bag.TopicSpec('/x', bag.FLOAT64)], [('/x', 1, bag.float64_cdr(1.0))])
    rec = _record(processes, out, '--all')
    assert rec.wait(timeout=30) == 2
    log = processes.log_text(rec)
    assert f'{out} exists already' in log and '--overwrite' in log and 'Traceback' not in log
    assert bag.bag_info(out).message_count == 1  # untouched

    rec = _record(processes, out, '/nothing/here', '--overwrite')
    _wait_ready(processes, rec)
    _stop_cleanly(processes, rec)
    info = bag.bag_info(out, allow_empty=True)
    assert '/x' not in info.topics and info.message_count == 0

    (out / 'notes.txt').write_text('mine')
    rec = _record(processes, out, '--all', '--overwrite')
    assert rec.wait(timeout=30) == 2
    assert 'not part of a bag' in processes.log_text(rec)
    assert (out / 'notes.txt').exists()


@pytest.mark.parametrize('args, message', [
    ((), 'name the topics to record, or pass --all'),
    (('/a', '--all'), 'either topics or --all'),
    (('--all', '--max-chunk-duration', '0'), 'must be a finite number > 0'),
])
def test_recorder_usage_errors(processes, tmp_path, args, message):
    rec = _record(processes, tmp_path / 'x', *args)
    assert rec.wait(timeout=30) == 2
    assert message in processes.log_text(rec)
    assert not (tmp_path / 'x').exists()


def test_hard_kill_loses_at_most_the_last_chunk(processes, ros_node, tmp_path):
    """30 small messages are far below the chunk size: only the time bound writes them."""
    out = tmp_path / 'killed'
    rec = _record(processes, out, 'test/kill')
    pub = ros_node.node.create_publisher(Float64, 'test/kill', contract.COMMAND_QOS)
    _wait_matched(ros_node, [pub])
    for i in range(30):
        pub.publish(Float64(data=float(i)))
    _wait_recorded(ros_node, out, {'/test/kill': 30}, rec, processes)
    processes.stop(rec, signal.SIGKILL)
    assert not (out / 'metadata.yaml').exists()
    with pytest.raises(bag.BagError, match='was not closed'):
        bag.bag_info(out)
    assert bag.readable_messages(_mcap_file(out)) == {'/test/kill': 30}


def test_record_play_record_gives_the_same_messages(processes, ros_node, tmp_path):
    node = ros_node.node
    first, second = tmp_path / 'first', tmp_path / 'second'
    topics = (contract.TRUE_STATE_TOPIC, contract.VOLTAGE_TOPIC, contract.DIAGNOSTICS_TOPIC)
    rec = _record(processes, first, *topics)
    state = node.create_publisher(JointState, contract.TRUE_STATE_TOPIC, contract.STREAM_QOS)
    volt = node.create_publisher(Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS)
    diag = node.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                 contract.DIAGNOSTICS_QOS)
    _wait_matched(ros_node, [state, volt, diag])
    for i in range(15):  # interleaved, spaced: an order the replay must keep
        state.publish(_joint_state(i))
        ros_node.spin_for(0.015)
        volt.publish(convert.voltage_msg(-0.25 * i))
        ros_node.spin_for(0.015)
        if i % 5 == 0:
            diag.publish(_diagnostics(i))
            ros_node.spin_for(0.015)
    expected = {'/state/true': 15, '/motor/voltage_cmd': 15, '/diagnostics': 3}
    _wait_recorded(ros_node, first, expected, rec, processes)
    _stop_cleanly(processes, rec)
    for p in (state, volt, diag):  # only the player publishes from now on
        node.destroy_publisher(p)

    rec = _record(processes, second, *topics)
    player = _play(processes, first, '--wait-for-subscribers', str(MATCH_TIMEOUT_S))
    assert player.wait(timeout=60) == 0, processes.log_text(player)
    _wait_recorded(ros_node, second, expected, rec, processes)
    _stop_cleanly(processes, rec)
    original = [(m.topic, m.data) for m in bag.read_messages(first)]
    replayed = [(m.topic, m.data) for m in bag.read_messages(second)]
    assert replayed == original
    assert len(original) == 33


def _offline_bag(path, topic: str, count: int, period_ns: int, start_ns: int) -> list[int]:
    times = [start_ns + k * period_ns for k in range(count)]
    bag.write_bag(path, [bag.TopicSpec(topic, bag.FLOAT64, (bag.make_qos(),))],
                  [(topic, t, bag.float64_cdr(float(k))) for k, t in enumerate(times)])
    return times


def test_rate_two_halves_the_span_of_log_times(processes, ros_node, tmp_path):
    source, replay = tmp_path / 'source', tmp_path / 'replay'
    _offline_bag(source, '/motor/voltage_cmd', 41, 50_000_000, 1_000_000_000)  # 2 s span
    rec = _record(processes, replay, contract.VOLTAGE_TOPIC)
    player = _play(processes, source, '--rate', '2', '--wait-for-subscribers',
                   str(MATCH_TIMEOUT_S))
    assert player.wait(timeout=60) == 0, processes.log_text(player)
    _wait_recorded(ros_node, replay, {'/motor/voltage_cmd': 41}, rec, processes)
    _stop_cleanly(processes, rec)
    info = bag.bag_info(replay)
    span_s = (info.end_time_ns - info.start_time_ns) / 1e9
    assert span_s == pytest.approx(1.0, abs=0.2)  # 2 s of bag at rate 2; jitter allowed
    data = [m.message.data for m in bag.read_messages(replay, decode=True)]
    assert data == [float(k) for k in range(41)]


def test_clock_drives_a_timer_on_sim_time(processes, ros_node, tmp_path):
    """Nodes on sim time follow the bag's log time (5 s .. 7 s) published on /clock: a timer
    in a probe node, and a recorder with ``--use-sim-time`` (its log times are sim times)."""
    source, replay = tmp_path / 'sim', tmp_path / 'replay'
    _offline_bag(source, '/motor/voltage_cmd', 21, 100_000_000, 5_000_000_000)
    rec = _record(processes, replay, contract.VOLTAGE_TOPIC, '--use-sim-time')
    sim_node = Node('sim_probe', context=ros_node.context,
                    parameter_overrides=[Parameter('use_sim_time', value=True)])
    ros_node.executor.add_node(sim_node)
    fired: list[int] = []
    received: list[float] = []
    sim_node.create_timer(0.1, lambda: fired.append(sim_node.get_clock().now().nanoseconds))
    sim_node.create_subscription(Float64, contract.VOLTAGE_TOPIC,
                                 lambda m: received.append(m.data), contract.COMMAND_QOS)
    try:
        player = _play(processes, source, '--clock', '50', '--wait-for-subscribers',
                       str(MATCH_TIMEOUT_S), '--min-subscribers', '2')
        ros_node.spin_until(lambda: player.poll() is not None, timeout=60, what='the player')
        assert player.returncode == 0, processes.log_text(player)
        # What the player sent last can be taken a while after it ended (a loaded machine).
        ros_node.wait(lambda: len(received) >= 21 and fired and fired[-1] >= 6_500_000_000,
                      timeout=MATCH_TIMEOUT_S)
    finally:
        ros_node.executor.remove_node(sim_node)
        sim_node.destroy_node()
    _wait_recorded(ros_node, replay, {'/motor/voltage_cmd': 21}, rec, processes)
    _stop_cleanly(processes, rec)
    log_times = [m.log_time_ns for m in bag.read_messages(replay)]
    assert len(log_times) == 21 and log_times == sorted(log_times)
    assert 5_000_000_000 <= log_times[0] and log_times[-1] <= 7_000_000_000
    assert received == [float(k) for k in range(21)]
    assert len(fired) >= 10, fired
    assert all(5_000_000_000 <= t <= 7_000_000_000 for t in fired), fired
    assert fired == sorted(fired)
    assert fired[-1] >= 6_500_000_000


def test_player_refuses_bad_input(processes, tmp_path):
    source = tmp_path / 'short'
    _offline_bag(source, '/motor/voltage_cmd', 3, 100_000_000, 1_000_000_000)
    cases = [((str(tmp_path / 'missing'),), 'no such bag'),
             ((str(source), '--topics', 'nothing/here'), "has no topic 'nothing/here'"),
             ((str(source), '--start-offset', '5'), 'is beyond the end'),
             ((str(source), '--rate', '0'), 'must be a finite number > 0')]
    for args, message in cases:
        player = processes.start('rwbike_msgs_py', 'play', *args)
        assert player.wait(timeout=30) == 2
        log = processes.log_text(player)
        assert message in log and 'Traceback' not in log, log


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_player_loops_until_stopped(processes, ros_node, tmp_path, sig):
    source = tmp_path / 'loop'
    _offline_bag(source, '/motor/voltage_cmd', 5, 50_000_000, 1_000_000_000)
    received = ros_node.collect(Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS)
    player = _play(processes, source, '--loop', '--wait-for-subscribers',
                   str(MATCH_TIMEOUT_S))
    ros_node.spin_until(lambda: len(received) >= 12, timeout=MATCH_TIMEOUT_S,
                        what='the second pass of the loop')
    assert [m.data for m in received[:10]] == [0.0, 1.0, 2.0, 3.0, 4.0] * 2
    _stop_cleanly(processes, player, sig)


def test_player_topics_and_start_offset(processes, ros_node, tmp_path):
    source = tmp_path / 'two'
    times = [1_000_000_000 + k * 50_000_000 for k in range(6)]
    records = []
    for k, t in enumerate(times):
        records.append(('/motor/voltage_cmd', t, bag.float64_cdr(float(k))))
        records.append(('/state/true', t + 1, bag.joint_state_cdr(
            t, contract.STATE_JOINTS, (0.0, 0.0), (0.0, 0.0))))
    bag.write_bag(source, [bag.TopicSpec('/motor/voltage_cmd', bag.FLOAT64),
                           bag.TopicSpec('/state/true', bag.JOINT_STATE)], records)
    volts = ros_node.collect(Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS)
    states = ros_node.collect(JointState, contract.TRUE_STATE_TOPIC, contract.STREAM_QOS)
    player = _play(processes, source, '--topics', contract.VOLTAGE_TOPIC, '--start-offset',
                   '0.1', '--wait-for-subscribers', str(MATCH_TIMEOUT_S))
    ros_node.spin_until(lambda: player.poll() is not None, timeout=60, what='the player')
    assert player.returncode == 0, processes.log_text(player)
    ros_node.wait(lambda: len(volts) >= 4, timeout=MATCH_TIMEOUT_S)   # taken after its end
    assert [m.data for m in volts] == [2.0, 3.0, 4.0, 5.0]  # from 0.1 s into the bag on
    assert states == []
