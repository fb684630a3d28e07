"""Core bag I/O (``rwbike_bag``'s writer, reader, qos, cdr and series): round trips, outside
readers, every bad input.

No ROS graph here: bags are written by the two writers (rosbags' and the streaming MCAP
writer the recorder uses) and read back with rosbags' AnyReader and the mcap library, as an
outside tool would.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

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
from rwbike_bag.qos import make_qos, playback_qos, subscription_qos
from rwbike_bag.reader import bag_info, read_messages, readable_messages, resolve_topic
from rwbike_bag.series import (
    DiagnosticEvent,
    RunTopics,
    fault_events,
    run_series,
    strategies_seen,
    strategy_switches,
    time_at_limit,
)
from rwbike_bag.writer import BagWriter, TopicSpec, write_bag

JOINTS = ('tilt_joint', 'reaction_wheel_joint')
#: The modules of rwbike_bag that must work without ROS (everything but the nodes, their
#: rclpy helpers, the contract's names and the benchmarks).
PURE_MODULES = ('errors', 'cdr', 'qos', 'metadata', 'writer', 'reader', 'series', 'stats',
                'playback', 'recover_scan', 'recover')
TOPICS = RunTopics(
    true_state='state/true', estimate='state/estimate', wheel='wheel/joint_states',
    voltage='motor/voltage_cmd', diagnostics='/diagnostics', clock='/clock',
    tilt_joint=JOINTS[0], wheel_joint=JOINTS[1], diag_key_strategy='strategy',
    diag_key_fault='fault')
RELIABLE = make_qos('reliable', 'volatile', 10)
LATCHED = make_qos('reliable', 'transient_local', 1)
BEST_EFFORT = make_qos('best_effort', 'volatile', 5)


def _records(n: int):
    """A mixed run: n joint states, n voltages, a diagnostics array, an IMU sample."""
    out = []
    for i in range(n):
        t = 1_000_000_000 + i * 10_000_000
        out.append(('/state/true', t, joint_state_cdr(t, JOINTS, (0.01 * i, 0.1 * i),
                                                          (-0.2 * i, 3.0 * i))))
        out.append(('/motor/voltage_cmd', t + 1, float64_cdr(0.5 * i)))
    out.append(('/diagnostics', 1_000_000_500, diagnostics_cdr(1_000_000_500, [
        StatusSpec('ctl', 1, 'warn', 'hw', {'strategy': 'lmpc', 'fault': ''})])))
    out.append(('/imu/data_raw', 1_000_000_700, imu_cdr(1_000_000_700)))
    return out


SPECS = [TopicSpec('/state/true', JOINT_STATE, (RELIABLE,)),
         TopicSpec('/motor/voltage_cmd', FLOAT64, (RELIABLE, BEST_EFFORT)),
         TopicSpec('/diagnostics', DIAGNOSTIC_ARRAY, (LATCHED,)),
         TopicSpec('/imu/data_raw', IMU, ())]


def _write_with_rosbags(path, specs, records):
    return write_bag(path, specs, records)


def _write_streaming(path, specs, records, compression='none'):
    with BagWriter(path, compression=compression) as writer:
        for spec in specs:
            writer.add_topic(spec.name, spec.msgtype, spec.offered_qos_profiles)
        for topic, t, data in records:
            writer.write(topic, t, data)
    return bag_info(path)


def _write_streaming_lz4(path, specs, records):
    return _write_streaming(path, specs, records, compression='lz4')


WRITERS = pytest.mark.parametrize(
    'write', [_write_with_rosbags, _write_streaming, _write_streaming_lz4],
    ids=['rosbags_writer', 'streaming_writer', 'streaming_writer_lz4'])


# --- round trips and outside readers ---------------------------------------------------------

@WRITERS
def test_round_trip_keeps_bytes_times_and_order(tmp_path, write):
    records = _records(20)
    info = write(tmp_path / 'run', SPECS, records)
    assert info.message_count == len(records)
    got = [(m.topic, m.log_time_ns, m.data) for m in read_messages(tmp_path / 'run')]
    assert got == sorted(records, key=lambda r: r[1])
    decoded = [m.message for m in read_messages(tmp_path / 'run', ['/state/true'],
                                                    decode=True)]
    assert [float(m.position[0]) for m in decoded] == pytest.approx([0.01 * i for i in
                                                                     range(20)])
    assert list(decoded[3].name) == list(JOINTS)


@WRITERS
def test_outside_readers_agree_with_metadata_yaml(tmp_path, write):
    records = _records(30)
    info = write(tmp_path / 'run', SPECS, records)
    meta = yaml.safe_load((tmp_path / 'run' / 'metadata.yaml').read_text())
    meta = meta['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    meta_counts = {t['topic_metadata']['name']: t['message_count']
                   for t in meta['topics_with_message_count']}
    with open(info.files[0], 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    mcap_counts = {summary.channels[c].topic: n
                   for c, n in summary.statistics.channel_message_counts.items()}
    assert mcap_counts == meta_counts == {'/state/true': 30, '/motor/voltage_cmd': 30,
                                         '/diagnostics': 1, '/imu/data_raw': 1}
    assert summary.statistics.message_count == meta['message_count'] == len(records)
    with AnyReader([tmp_path / 'run']) as reader:  # no default type store: the bag's own
        assert sum(1 for _ in reader.messages()) == len(records)


@WRITERS
def test_qos_profiles_are_in_metadata_and_channels(tmp_path, write):
    info = write(tmp_path / 'run', SPECS, _records(2))
    meta = yaml.safe_load((tmp_path / 'run' / 'metadata.yaml').read_text())
    by_topic = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
                for t in meta['rosbag2_bagfile_information']['topics_with_message_count']}
    assert [p['reliability'] for p in by_topic['/motor/voltage_cmd']] == ['reliable',
                                                                         'best_effort']
    assert by_topic['/diagnostics'][0]['durability'] == 'transient_local'
    assert by_topic['/diagnostics'][0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert by_topic['/imu/data_raw'] == []
    assert info.topics['/motor/voltage_cmd'].offered_qos_profiles == (RELIABLE, BEST_EFFORT)
    with open(info.files[0], 'rb') as f:
        summary = make_reader(f).get_summary()
    channel = next(c for c in summary.channels.values() if c.topic == '/diagnostics')
    assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == by_topic['/diagnostics']


@WRITERS
def test_schemas_are_the_jazzy_definitions(tmp_path, write):
    """Decode with a type store built only from the bag's schemas; hashes match Jazzy."""
    info = write(tmp_path / 'run', SPECS, _records(3))
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    with open(info.files[0], 'rb') as f:
        summary = make_reader(f).get_summary()
    fresh = get_typestore(Stores.EMPTY)
    for schema in summary.schemas.values():
        assert schema.encoding == 'ros2msg'
        fresh.register(get_types_from_msg(schema.data.decode(), schema.name))
    for spec in SPECS:
        assert fresh.hash_rihs01(spec.msgtype) == jazzy.hash_rihs01(spec.msgtype)
        assert info.topics[spec.name].type_hash == jazzy.hash_rihs01(spec.msgtype)
    with open(info.files[0], 'rb') as f:
        for schema, _channel, message in make_reader(f).iter_messages(topics=['/state/true']):
            msg = fresh.deserialize_cdr(message.data, schema.name)
            assert list(msg.name) == list(JOINTS)


@pytest.mark.parametrize('module', PURE_MODULES)
def test_bag_core_modules_do_not_import_rclpy(module):
    code = (f'import sys, rwbike_bag.{module}; '
            'sys.exit(1 if "rclpy" in sys.modules else 0)')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tilts=st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=1, max_size=40),
       gaps=st.lists(st.integers(1, 10**9), min_size=40, max_size=40),
       streaming=st.booleans())
def test_property_series_round_trip(tmp_path_factory, tilts, gaps, streaming):
    """Any tilt sequence with increasing stamps comes back exactly, on the same times."""
    stamps = list(np.cumsum([5] + gaps[:len(tilts) - 1]))
    records = [('/state/true', int(t), joint_state_cdr(int(t), JOINTS, (v, 0.0),
                                                          (0.0, 2 * v)))
               for t, v in zip(stamps, tilts)]
    path = tmp_path_factory.mktemp('prop') / 'run'
    spec = [TopicSpec('/state/true', JOINT_STATE, (RELIABLE,))]
    (_write_streaming if streaming else _write_with_rosbags)(path, spec, records)
    series = run_series(path, TOPICS)
    assert series.tilt_rad.tolist() == tilts
    assert series.wheel_speed_rad_s.tolist() == [2 * v for v in tilts]
    assert series.t_tilt_s.tolist() == [(t - stamps[0]) / 1e9 for t in stamps]


# --- the streaming writer's bounded loss -------------------------------------------------------

class _FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _messages_in_partial_file(path: Path) -> int:
    """Messages a reader finds in an unclosed MCAP file (it stops at the cut)."""
    return sum(readable_messages(path).values())


def test_streaming_writer_flushes_a_chunk_by_time(tmp_path):
    clock = _FakeClock()
    writer = BagWriter(tmp_path / 'run', max_chunk_duration_s=1.0, monotonic=clock)
    writer.add_topic('/motor/voltage_cmd', FLOAT64, (RELIABLE,))
    for i in range(5):
        writer.write('/motor/voltage_cmd', 1000 + i, float64_cdr(i))
    assert writer.pending == 5 and _messages_in_partial_file(writer.file) == 0
    assert not writer.flush_if_due()  # not yet due
    clock.t = 1.0
    assert writer.flush_if_due()
    assert writer.pending == 0 and _messages_in_partial_file(writer.file) == 5
    clock.t = 1.5
    writer.write('/motor/voltage_cmd', 2000, float64_cdr(9.0))
    assert _messages_in_partial_file(writer.file) == 5
    clock.t = 2.0
    writer.write('/motor/voltage_cmd', 2001, float64_cdr(9.5))  # a write past due flushes
    assert _messages_in_partial_file(writer.file) == 7
    writer.close()
    assert bag_info(tmp_path / 'run').message_count == 7


def test_streaming_writer_closes_a_chunk_by_size(tmp_path):
    writer = BagWriter(tmp_path / 'run', chunk_size_bytes=4096, monotonic=_FakeClock())
    writer.add_topic('/imu/data_raw', IMU)
    for i in range(100):  # ~300 bytes each: several chunks without any time passing
        writer.write('/imu/data_raw', 1000 + i, imu_cdr(1000 + i))
    assert _messages_in_partial_file(writer.file) >= 80
    writer.close()
    with open(writer.file, 'rb') as f:
        assert make_reader(f).get_summary().statistics.chunk_count >= 5


# --- QoS adaptation ----------------------------------------------------------------------------

qos_lists = st.lists(st.builds(
    make_qos, st.sampled_from(['reliable', 'best_effort']),
    st.sampled_from(['volatile', 'transient_local']), st.integers(0, 100),
    st.sampled_from(['keep_last', 'keep_all', 'unknown'])), max_size=6)


@given(qos_lists)
def test_property_subscription_matches_every_publisher(offered):
    sub = subscription_qos(offered, depth=50)
    for pub in offered:  # DDS matching rules for reliability and durability
        assert not (sub.reliability == QosReliability.RELIABLE
                    and pub.reliability == QosReliability.BEST_EFFORT)
        assert not (sub.durability == QosDurability.TRANSIENT_LOCAL
                    and pub.durability == QosDurability.VOLATILE)
    if offered and all(q.reliability == QosReliability.RELIABLE for q in offered):
        assert sub.reliability == QosReliability.RELIABLE
    assert sub.history == QosHistory.KEEP_LAST and sub.depth == 50


@given(qos_lists)
def test_property_playback_serves_what_was_offered(offered):
    pub = playback_qos(offered)
    if any(q.reliability == QosReliability.RELIABLE for q in offered) or not offered:
        assert pub.reliability == QosReliability.RELIABLE
    if any(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered):
        assert pub.durability == QosDurability.TRANSIENT_LOCAL
    assert pub.depth >= 1


@pytest.mark.parametrize('kwargs, match', [
    ({'reliability': 'sometimes'}, 'reliability must be one of'),
    ({'durability': 'forever'}, 'durability must be one of'),
    ({'depth': -1}, 'depth must be an integer >= 0'),
])
def test_make_qos_rejects_bad_policies(kwargs, match):
    with pytest.raises(BagError, match=match):
        make_qos(**kwargs)


# --- bad input ---------------------------------------------------------------------------------

def _records_on(specs, n):
    names = {s.name for s in specs}
    return [r for r in _records(n) if r[0] in names]


def _good_bag(tmp_path, name='run'):
    path = tmp_path / name
    write_bag(path, SPECS[:2], _records_on(SPECS[:2], 5))
    return path


def _case_missing(tmp_path):
    return tmp_path / 'nowhere', 'no such bag'


def _case_not_a_bag(tmp_path):
    (tmp_path / 'dir').mkdir()
    return tmp_path / 'dir', 'not a rosbag2 bag'


def _case_killed(tmp_path):
    path = _good_bag(tmp_path)
    (path / 'metadata.yaml').unlink()
    return path, 'no metadata.yaml: the recording was not closed'


def _case_empty_bag(tmp_path):
    path = tmp_path / 'empty'
    write_bag(path, SPECS[:1], [])
    return path, 'holds no messages'


def _case_truncated(tmp_path):
    path = _good_bag(tmp_path)
    mcap = next(path.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:-200])
    return path, 'is truncated'


def _case_zero_bytes(tmp_path):
    path = _good_bag(tmp_path)
    next(path.glob('*.mcap')).write_bytes(b'')
    return path, r'is empty \(0 bytes\)'


def _case_not_mcap(tmp_path):
    path = _good_bag(tmp_path)
    next(path.glob('*.mcap')).write_bytes(b'SQLite format 3\x00' + bytes(100))
    return path, 'is not an MCAP file'


def _case_missing_storage(tmp_path):
    path = _good_bag(tmp_path)
    next(path.glob('*.mcap')).unlink()
    return path, 'storage files that are missing'


def _case_bad_yaml(tmp_path):
    path = _good_bag(tmp_path)
    (path / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    return path, 'is not valid YAML'


def _case_not_metadata(tmp_path):
    path = _good_bag(tmp_path)
    (path / 'metadata.yaml').write_text('something_else: 1\n')
    return path, 'is not rosbag2 metadata'


def _case_count_mismatch(tmp_path):
    path = _good_bag(tmp_path)
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())
    meta['rosbag2_bagfile_information']['topics_with_message_count'][0]['message_count'] = 99
    (path / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    return path, "says 99 messages on '/state/true' but the MCAP file holds 5"


def _case_unknown_type(tmp_path):
    """A lone MCAP file whose channel has no schema: nobody can decode it."""
    path = tmp_path / 'lone.mcap'
    with open(path, 'wb') as f:
        writer = McapWriter(f)
        writer.start(profile='ros2', library='test')
        channel = writer.register_channel('/mystery', 'cdr', schema_id=0)
        writer.add_message(channel, log_time=1, data=b'\x00\x01\x00\x00', publish_time=1)
        writer.finish()
    return path, "'/mystery' has no ROS 2 message definition"


def _case_wrong_suffix(tmp_path):
    path = tmp_path / 'run.db3'
    path.write_bytes(b'x')
    return path, 'neither a bag directory nor an .mcap file'


BAD_BAGS = [_case_missing, _case_not_a_bag, _case_killed, _case_empty_bag, _case_truncated,
            _case_zero_bytes, _case_not_mcap, _case_missing_storage, _case_bad_yaml,
            _case_not_metadata, _case_count_mismatch, _case_unknown_type, _case_wrong_suffix]


@pytest.mark.parametrize('case', BAD_BAGS, ids=[c.__name__[6:] for c in BAD_BAGS])
def test_bad_bag_is_a_clear_error(tmp_path, case):
    path, match = case(tmp_path)
    with pytest.raises(BagError, match=match) as err:
        bag_info(path)
    assert str(path) in str(err.value)
    assert isinstance(err.value, ValueError)


def test_topic_with_no_messages_and_unknown_topic(tmp_path):
    path = tmp_path / 'run'
    specs = SPECS[:2] + [TopicSpec('/state/estimate', JOINT_STATE, (RELIABLE,))]
    write_bag(path, specs, _records_on(specs, 3))
    with pytest.raises(BagError, match="topic '/state/estimate' has no messages"):
        list(read_messages(path, ['/state/estimate']))
    with pytest.raises(BagError, match="has no topic '/nope'"):
        list(read_messages(path, ['/nope']))
    with pytest.raises(BagError, match="topic '/state/estimate' has no messages"):
        run_series(path, TOPICS, source='estimate')


def test_unknown_message_type_is_refused_when_writing(tmp_path):
    with pytest.raises(BagError, match="'rwbike_test/msg/Nothing' is not defined in ROS 2"):
        write_bag(tmp_path / 'a', [TopicSpec('/x', 'rwbike_test/msg/Nothing')], [])
    writer = BagWriter(tmp_path / 'b')
    with pytest.raises(BagError, match='is not defined in ROS 2 Jazzy'):
        writer.add_topic('/x', 'rwbike_test/msg/Nothing')
    writer.close()


@pytest.mark.parametrize('records, match', [
    ([('/undeclared', 5, b'')], "record on topic '/undeclared', which is not declared"),
    ([('/motor/voltage_cmd', -1, float64_cdr(1.0))], 'log time must be >= 0'),
    ([('/motor/voltage_cmd', 1.5, float64_cdr(1.0))], 'log time must be integer'),
])
def test_write_bag_rejects_bad_records_and_leaves_nothing(tmp_path, records, match):
    with pytest.raises(BagError, match=match):
        write_bag(tmp_path / 'run', SPECS[1:2], records)
    assert not (tmp_path / 'run').exists()


@pytest.mark.parametrize('make', ['write_bag', 'BagWriter'])
def test_existing_output_needs_overwrite(tmp_path, make):
    path = _good_bag(tmp_path)

    def create(**kw):
        if make == 'write_bag':
            return write_bag(path, SPECS[:2], _records_on(SPECS[:2], 1), **kw)
        writer = BagWriter(path, **kw)
        writer.add_topic('/state/true', JOINT_STATE)
        writer.write('/state/true', 7, joint_state_cdr(7, JOINTS, (0, 0), (0, 0)))
        writer.close()

    with pytest.raises(BagError, match='exists already; pass overwrite'):
        create()
    create(overwrite=True)
    assert bag_info(path).message_count in (2, 1)
    (path / 'notes.txt').write_text('mine')
    with pytest.raises(BagError, match=r'holds files that are not part of a bag \(notes'):
        create(overwrite=True)
    assert (path / 'notes.txt').exists()


@pytest.mark.parametrize('kwargs, match', [
    ({'max_chunk_duration_s': 0}, 'max_chunk_duration_s must be a finite number > 0'),
    ({'max_chunk_duration_s': float('nan')}, 'max_chunk_duration_s must be a finite'),
    ({'chunk_size_bytes': 10}, 'chunk_size_bytes must be an integer >= 1024'),
    ({'compression': 'zip'}, 'compression must be one of'),
])
def test_streaming_writer_rejects_bad_settings(tmp_path, kwargs, match):
    with pytest.raises(BagError, match=match):
        BagWriter(tmp_path / 'run', **kwargs)
    assert not (tmp_path / 'run').exists()


def test_streaming_writer_rejects_misuse(tmp_path):
    writer = BagWriter(tmp_path / 'run')
    writer.add_topic('/a', FLOAT64)
    with pytest.raises(BagError, match="topic '/a' is declared already"):
        writer.add_topic('/a', FLOAT64)
    with pytest.raises(BagError, match="topic '/b' is not declared"):
        writer.write('/b', 1, b'')
    with pytest.raises(BagError, match='fully qualified'):
        writer.add_topic('relative', FLOAT64)
    writer.write('/a', 1, float64_cdr(1.0))
    writer.close()
    with pytest.raises(BagError, match='is closed'):
        writer.write('/a', 2, float64_cdr(1.0))


# --- a run as time series ----------------------------------------------------------------------

def test_unstamped_voltage_takes_the_clock_of_its_log_time(tmp_path):
    """Recorded on wall time while the plant ran on sim time: /clock places the commands."""
    wall0, sim0 = 1_700_000_000_000_000_000, 1_000_000_000
    records = []
    for k in range(5):
        wall = wall0 + k * 3_000_000  # lockstep: faster than real time
        sim = sim0 + k * 10_000_000
        records += [('/state/true', wall, joint_state_cdr(sim, JOINTS, (0.1, 0), (0, 0))),
                    ('/clock', wall + 1, clock_cdr(sim)),
                    ('/motor/voltage_cmd', wall + 2, float64_cdr(float(k)))]
    specs = [TopicSpec('/state/true', JOINT_STATE), TopicSpec('/clock', CLOCK),
             TopicSpec('/motor/voltage_cmd', FLOAT64)]
    write_bag(tmp_path / 'run', specs, records)
    series = run_series(tmp_path / 'run', TOPICS)
    assert series.t_tilt_s.tolist() == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04])
    assert series.t_voltage_s.tolist() == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04])
    assert series.voltage_v.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_duplicate_stamps_keep_the_first_and_estimate_is_the_fallback(tmp_path):
    records = [('/bike/state/estimate', t, joint_state_cdr(s, JOINTS, (v, 0), (0, 0)))
               for t, s, v in [(10, 100, 0.3), (11, 100, 0.9), (12, 200, 0.2)]]
    write_bag(tmp_path / 'run', [TopicSpec('/bike/state/estimate', JOINT_STATE)],
                  records)
    series = run_series(tmp_path / 'run', TOPICS)
    assert series.tilt_topic == '/bike/state/estimate'
    assert series.tilt_rad.tolist() == [0.3, 0.2]
    assert series.duplicate_stamps == 1
    assert series.t_wheel_s.size == 2
    with pytest.raises(BagError, match="has no topic 'state/true'"):
        run_series(tmp_path / 'run', TOPICS, source='true')
    with pytest.raises(BagError, match="source must be 'auto'"):
        run_series(tmp_path / 'run', TOPICS, source='guess')


def test_state_without_the_tilt_joint_is_refused(tmp_path):
    records = [('/state/true', 5, joint_state_cdr(5, ['other'], (0.0,), (0.0,)))]
    write_bag(tmp_path / 'run', [TopicSpec('/state/true', JOINT_STATE)], records)
    with pytest.raises(BagError, match="has no joint 'tilt_joint'"):
        run_series(tmp_path / 'run', TOPICS)


def test_resolve_topic_with_several_robots(tmp_path):
    specs = [TopicSpec(f'/{ns}/state/true', JOINT_STATE) for ns in ('a', 'b')]
    records = [(s.name, 1, joint_state_cdr(1, JOINTS, (0, 0), (0, 0))) for s in specs]
    info = write_bag(tmp_path / 'run', specs, records)
    with pytest.raises(BagError, match='several topics named'):
        resolve_topic(info, 'state/true')
    assert resolve_topic(info, 'state/true', namespace='/b') == '/b/state/true'
    assert resolve_topic(info, '/a/state/true') == '/a/state/true'
    assert resolve_topic(info, 'state/estimate', required=False) is None


@pytest.mark.parametrize('t, v, limit, expected', [
    ([0.0, 0.01, 0.02, 0.03], [12.0, 12.0, 3.0, -12.0], 12.0, 0.03),
    ([0.0, 0.01, 0.02], [1.0, 2.0, 3.0], 12.0, 0.0),
    ([0.0], [-5.0], 5.0, 0.0),
    ([], [], 12.0, 0.0),
])
def test_time_at_limit(t, v, limit, expected):
    assert time_at_limit(t, v, limit) == pytest.approx(expected)


def test_time_at_limit_rejects_bad_limit():
    with pytest.raises(BagError, match='voltage_limit_v must be a finite number > 0'):
        time_at_limit([0.0], [1.0], 0.0)


def test_switches_and_faults_from_events():
    def event(t, strategy, fault, name='ctl'):
        return DiagnosticEvent(t, name, 0, '', {'strategy': strategy, 'fault': fault})

    events = [event(0.0, 'lqr', ''), event(1.0, 'lqr', 'none'), event(2.0, 'nmpc', ''),
              event(2.5, 'nmpc', 'solver_failure'), event(3.0, 'nmpc', 'solver_failure'),
              event(3.5, 'lmpc', 'stale_input'), event(4.0, 'lqr', '', name='other')]
    assert strategy_switches(events, 'strategy') == [
        {'t_s': 2.0, 'name': 'ctl', 'from': 'lqr', 'to': 'nmpc'},
        {'t_s': 3.5, 'name': 'ctl', 'from': 'nmpc', 'to': 'lmpc'}]
    assert [(f['t_s'], f['fault']) for f in fault_events(events, 'fault')] == [
        (2.5, 'solver_failure'), (3.5, 'stale_input')]
    assert strategies_seen(events, 'strategy') == ['lqr', 'nmpc', 'lmpc']
