"""Tests of ``rwbike bag recover`` (rwbike_msgs_py.bag_recover): bags left unclosed by a
killed recorder, truncated or corrupted, are rebuilt and read back with rosbags' AnyReader
and the mcap reader, as an outside tool would.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.highlevel import AnyReader

from rwbike_msgs_py import bag
from rwbike_msgs_py.bag_recover import (
    DAMAGED_SUFFIX,
    BagRecoveryError,
    recover_bag,
    scan_mcap,
)

STATE = '/state/true'
VOLTAGE = '/motor/voltage_cmd'
JOINTS = ('tilt_joint', 'reaction_wheel_joint')
T0_NS = 1_000_000_000
DT_NS = 10_000_000


def state_cdr(k: int) -> bytes:
    t = T0_NS + k * DT_NS
    return bag.joint_state_cdr(t, JOINTS, (0.001 * k, 0.1 * k), (0.0, 1.0))


def write_bag_in_chunks(path: Path, chunks: int, per_chunk: int, pending: int = 0,
                        compression: str = 'none') -> bag.BagWriter:
    """A BagWriter bag with ``chunks`` flushed chunks and ``pending`` unflushed messages.

    Each step writes one state and one voltage message; the writer is returned open.
    """
    writer = bag.BagWriter(path, max_chunk_duration_s=3600.0, compression=compression)
    writer.add_topic(STATE, bag.JOINT_STATE, [bag.make_qos()])
    writer.add_topic(VOLTAGE, bag.FLOAT64, [bag.make_qos('best_effort', depth=1)])
    k = 0
    for c in range(chunks + 1):
        n = per_chunk if c < chunks else pending
        for _ in range(n):
            t = T0_NS + k * DT_NS
            writer.write(STATE, t, state_cdr(k))
            writer.write(VOLTAGE, t, bag.float64_cdr(0.5 * k))
            k += 1
        if c < chunks:
            writer.flush()
    return writer


def unclosed_copy(writer: bag.BagWriter, dest: Path) -> Path:
    """The bag directory as a kill would leave it now (the writer is still open)."""
    shutil.copytree(writer.path, dest)
    return dest


def mcap_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of every message, read with the mcap library's reader."""
    with open(path, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None, f'{path} has no summary'
        return [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in reader.iter_messages()]


def anyreader_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of every message, read with rosbags' AnyReader (decoded)."""
    out = []
    with AnyReader([path], default_typestore=bag.jazzy_typestore()) as reader:
        for conn, t, data in reader.messages():
            reader.deserialize(data, conn.msgtype)   # every message decodes
            out.append((conn.topic, t, bytes(data)))
    return out


def chunk_indexes(path: Path):
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


@pytest.fixture
def closed_bag(tmp_path):
    """A complete bag of 4 chunks x 25 steps, and its messages (the reference)."""
    writer = write_bag_in_chunks(tmp_path / 'ref', chunks=4, per_chunk=25)
    writer.close()
    return writer.file, mcap_messages(writer.file)


def copy_bag(src_file: Path, dest_dir: Path) -> Path:
    dest_dir.mkdir()
    target = dest_dir / f'{dest_dir.name}_0.mcap'
    shutil.copyfile(src_file, target)
    return target


# --- a bag left unclosed -------------------------------------------------------------------

@pytest.mark.parametrize('compression', ['none', 'lz4'])
def test_unclosed_bag_is_recovered_with_every_flushed_message(tmp_path, compression):
    writer = write_bag_in_chunks(tmp_path / 'live', chunks=3, per_chunk=20, pending=7,
                                 compression=compression)
    damaged = unclosed_copy(writer, tmp_path / 'run')
    writer.close()   # the complete reference, with the pending messages too
    reference = mcap_messages(writer.file)
    original_bytes = (damaged / 'live_0.mcap').read_bytes()
    (damaged / 'live_0.mcap').rename(damaged / 'run_0.mcap')
    with pytest.raises(bag.BagError, match='no metadata.yaml'):
        bag.bag_info(damaged)

    report = recover_bag(damaged)

    assert report.changed and report.lost == ()
    assert report.messages_per_topic == {STATE: 60, VOLTAGE: 60}
    (f,) = report.files
    assert f.rewritten and not f.complete_before and f.chunks_kept == 3
    assert f.damaged == damaged / f'run_0.mcap{DAMAGED_SUFFIX}'
    assert f.damaged.read_bytes() == original_bytes          # the original is kept as it was
    # Everything but the messages still in memory at the kill is there, byte for byte.
    expected = reference[:120]
    assert mcap_messages(damaged / 'run_0.mcap') == expected
    assert sorted(anyreader_messages(damaged)) == sorted(expected)
    info = bag.bag_info(damaged)   # metadata.yaml agrees with the MCAP summary
    assert {t: i.message_count for t, i in info.topics.items()} == {STATE: 60, VOLTAGE: 60}
    assert info.topics[VOLTAGE].offered_qos_profiles == (bag.make_qos('best_effort',
                                                                      depth=1),)
    assert info.topics[STATE].type_hash == bag.message_definition(bag.JOINT_STATE)[1]
    # Compression and chunk boundaries are kept.
    chunks = chunk_indexes(damaged / 'run_0.mcap')
    assert len(chunks) == 3
    assert {c.compression for c in chunks} == {'' if compression == 'none' else compression}


def test_recovering_twice_changes_nothing(tmp_path):
    writer = write_bag_in_chunks(tmp_path / 'live', chunks=2, per_chunk=10)
    damaged = unclosed_copy(writer, tmp_path / 'live2')
    writer.close()
    recover_bag(damaged)
    before = {p.name: p.read_bytes() for p in damaged.iterdir()}
    again = recover_bag(damaged)
    assert not again.changed and again.message_count == 40
    assert {p.name: p.read_bytes() for p in damaged.iterdir()} == before


def test_unclosed_bag_with_only_the_header(tmp_path, closed_bag):
    ref_file, _ = closed_bag
    data = ref_file.read_bytes()
    header_end = 8 + 9 + int.from_bytes(data[9:17], 'little')   # magic + header record
    target = copy_bag(ref_file, tmp_path / 'bare')
    target.write_bytes(data[:header_end])
    report = recover_bag(tmp_path / 'bare')
    assert report.message_count == 0 and report.lost == ()
    assert mcap_messages(target) == []
    with AnyReader([tmp_path / 'bare'], default_typestore=bag.jazzy_typestore()) as reader:
        assert reader.message_count == 0


# --- truncated and corrupt files ------------------------------------------------------------

@pytest.mark.parametrize('where', ['chunk_header', 'mid_chunk', 'chunk_end'])
def test_truncated_last_chunk_is_dropped_and_reported(tmp_path, closed_bag, where):
    ref_file, reference = closed_bag
    chunks = chunk_indexes(ref_file)
    last = chunks[-1]
    cut = {'chunk_header': last.chunk_start_offset + 20,
           'mid_chunk': last.chunk_start_offset + last.chunk_length // 2,
           'chunk_end': last.chunk_start_offset + last.chunk_length + 5}[where]
    target = copy_bag(ref_file, tmp_path / 'cut')
    with open(target, 'r+b') as f:
        f.truncate(cut)

    report = recover_bag(tmp_path / 'cut')

    (part,) = report.lost
    assert part.reason == 'truncated' and part.offset == (
        last.chunk_start_offset if where != 'chunk_end'
        else last.chunk_start_offset + last.chunk_length)
    kept = mcap_messages(target)
    if where == 'chunk_end':
        # Cut inside the message index after the chunk: nothing is lost.
        assert part.record == 'MESSAGE_INDEX' and 'no data is lost' in part.detail
        assert kept == reference
    else:
        assert part.record == 'CHUNK'
        assert kept == reference[:150]          # all but the last chunk's 50 messages
        if where == 'mid_chunk':
            assert (part.start_ns, part.end_ns) == (last.message_start_time,
                                                    last.message_end_time)
    assert sorted(anyreader_messages(tmp_path / 'cut')) == sorted(kept)
    bag.bag_info(tmp_path / 'cut')


def test_corrupt_chunk_in_the_middle_is_dropped(tmp_path, closed_bag):
    ref_file, reference = closed_bag
    second = chunk_indexes(ref_file)[1]
    target = copy_bag(ref_file, tmp_path / 'flipped')
    with open(target, 'r+b') as f:
        f.truncate(chunk_indexes(ref_file)[-1].chunk_start_offset
                   + chunk_indexes(ref_file)[-1].chunk_length)     # also unclosed
        f.seek(second.chunk_start_offset + second.chunk_length - 40)
        byte = f.read(1)
        f.seek(-1, os.SEEK_CUR)
        f.write(bytes([byte[0] ^ 0xFF]))

    report = recover_bag(tmp_path / 'flipped')

    (part,) = report.lost
    assert part.record == 'CHUNK' and part.reason == 'corrupt' and 'crc' in part.detail
    assert part.offset == second.chunk_start_offset
    assert mcap_messages(target) == reference[:50] + reference[100:]
    assert report.message_count == 150


def test_zstd_file_from_the_mcap_writer(tmp_path):
    """An unclosed ros2-profile file written by the mcap library itself, zstd chunks."""
    bag_dir = tmp_path / 'zbag'
    bag_dir.mkdir()
    path = bag_dir / 'zbag_0.mcap'
    stream = open(path, 'wb')
    writer = McapWriter(stream, compression=CompressionType.ZSTD)
    writer.start(profile='ros2', library='test')
    msgdef, _ = bag.message_definition(bag.FLOAT64)
    schema = writer.register_schema(bag.FLOAT64, 'ros2msg', msgdef.encode())
    channel = writer.register_channel(VOLTAGE, 'cdr', schema,
                                      {'offered_qos_profiles': ''})   # no hash: computed
    expected = []
    for k in range(30):
        data = bag.float64_cdr(float(k))
        writer.add_message(channel, T0_NS + k * DT_NS, data, T0_NS + k * DT_NS)
        expected.append((VOLTAGE, T0_NS + k * DT_NS, data))
        if k % 10 == 9:
            writer.flush()
    stream.flush()   # the process dies here: no finish()

    report = recover_bag(bag_dir)

    assert report.messages_per_topic == {VOLTAGE: 30}
    assert mcap_messages(path) == expected
    assert anyreader_messages(bag_dir) == expected
    assert {c.compression for c in chunk_indexes(path)} == {'zstd'}
    info = bag.bag_info(bag_dir)
    assert info.topics[VOLTAGE].type_hash == bag.message_definition(bag.FLOAT64)[1]
    stream.close()


# --- intact bags, outputs, refusals ---------------------------------------------------------

def test_intact_bag_is_left_alone(tmp_path):
    writer = write_bag_in_chunks(tmp_path / 'ok', chunks=2, per_chunk=5)
    writer.close()
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in writer.path.iterdir()}
    report = recover_bag(writer.path)
    assert not report.changed and report.message_count == 20
    after = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in writer.path.iterdir()}
    assert after == before


def test_intact_file_without_metadata_gets_metadata_only(tmp_path, closed_bag):
    ref_file, reference = closed_bag
    target = copy_bag(ref_file, tmp_path / 'nometa')
    data = target.read_bytes()
    report = recover_bag(tmp_path / 'nometa')
    assert report.changed and not report.files[0].rewritten
    assert target.read_bytes() == data
    assert not (tmp_path / 'nometa' / f'nometa_0.mcap{DAMAGED_SUFFIX}').exists()
    assert sorted(anyreader_messages(tmp_path / 'nometa')) == sorted(reference)


def test_output_directory_leaves_the_original_untouched(tmp_path):
    writer = write_bag_in_chunks(tmp_path / 'live', chunks=2, per_chunk=10, pending=3)
    damaged = unclosed_copy(writer, tmp_path / 'orig')
    before = {p.name: p.read_bytes() for p in damaged.iterdir()}
    report = recover_bag(damaged, tmp_path / 'fixed')
    assert {p.name: p.read_bytes() for p in damaged.iterdir()} == before
    assert report.output == tmp_path / 'fixed'
    assert len(anyreader_messages(tmp_path / 'fixed')) == 40
    bag.bag_info(tmp_path / 'fixed')
    with pytest.raises(BagRecoveryError, match='not an empty directory'):
        recover_bag(damaged, tmp_path / 'fixed')


def test_lone_mcap_file_is_recovered_in_place(tmp_path, closed_bag):
    ref_file, reference = closed_bag
    lone = tmp_path / 'capture.mcap'
    last = chunk_indexes(ref_file)[-1]
    lone.write_bytes(ref_file.read_bytes()[:last.chunk_start_offset + 100])
    report = recover_bag(lone)
    assert report.metadata is None and not (tmp_path / 'metadata.yaml').exists()
    assert mcap_messages(lone) == reference[:150]
    assert (tmp_path / f'capture.mcap{DAMAGED_SUFFIX}').exists()
    assert sorted(anyreader_messages(lone)) == sorted(reference[:150])


def test_refuses_to_overwrite_an_earlier_damaged_copy(tmp_path):
    writer = write_bag_in_chunks(tmp_path / 'live', chunks=1, per_chunk=5)
    damaged = unclosed_copy(writer, tmp_path / 'again')
    keep = damaged / f'live_0.mcap{DAMAGED_SUFFIX}'
    keep.write_bytes(b'from before')
    with pytest.raises(BagRecoveryError, match='exists already'):
        recover_bag(damaged)
    assert keep.read_bytes() == b'from before'


@pytest.mark.parametrize('make, match', [
    (lambda d: (d / 'notes.mcap').write_text('hello'), 'is not an MCAP file'),
    (lambda d: (d / 'zero.mcap').write_bytes(b''), 'is empty'),
    (lambda d: (d / 'x.db3').write_bytes(b'SQLite format 3\x00'), 'sqlite3 bag'),
    (lambda d: (d / 'readme.txt').write_text('hi'), 'holds no .mcap file'),
])
def test_refuses_what_is_not_an_mcap_bag(tmp_path, make, match):
    bag_dir = tmp_path / 'thing'
    bag_dir.mkdir()
    make(bag_dir)
    with pytest.raises(BagRecoveryError, match=match):
        recover_bag(bag_dir)


def test_refuses_a_missing_path(tmp_path):
    with pytest.raises(BagRecoveryError, match='does not exist'):
        recover_bag(tmp_path / 'nowhere')


def test_scan_reports_an_unclosed_file(tmp_path):
    writer = write_bag_in_chunks(tmp_path / 'live', chunks=2, per_chunk=4)
    scan = scan_mcap(writer.file)
    assert not scan.complete and scan.chunks == 2 and scan.lost == []
    assert scan.topic_counts() == {STATE: 8, VOLTAGE: 8}


# --- the command ----------------------------------------------------------------------------

def rwbike(*args) -> subprocess.CompletedProcess:
    exe = shutil.which('rwbike')
    assert exe, 'run the tests in the sourced workspace (bash scripts/ws.sh ...)'
    return subprocess.run([exe, *map(str, args)], capture_output=True, text=True, timeout=60)


def test_cli_recover_json_and_text(tmp_path):
    writer = write_bag_in_chunks(tmp_path / 'live', chunks=2, per_chunk=10, pending=2)
    damaged = unclosed_copy(writer, tmp_path / 'cli')
    out = rwbike('bag', 'recover', damaged, '--json')
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report['changed'] and report['messages_per_topic'] == {STATE: 20, VOLTAGE: 20}
    out = rwbike('bag', 'recover', damaged)
    assert out.returncode == 0 and 'intact, nothing to recover (40 messages)' in out.stdout
    info = rwbike('bag', 'info', damaged, '--json')
    assert info.returncode == 0 and json.loads(info.stdout)['message_count'] == 40


def test_cli_text_report_names_what_was_lost(tmp_path, closed_bag):
    ref_file, _ = closed_bag
    last = chunk_indexes(ref_file)[-1]
    target = copy_bag(ref_file, tmp_path / 'cut')
    with open(target, 'r+b') as f:
        f.truncate(last.chunk_start_offset + last.chunk_length // 2)
    out = rwbike('bag', 'recover', tmp_path / 'cut')
    assert out.returncode == 0, out.stderr
    assert 'lost: the last chunk is cut off' in out.stdout
    assert re.search(rf'^{STATE}\s+75\s*$', out.stdout, re.MULTILINE), out.stdout
    assert re.search(rf'^{VOLTAGE}\s+75\s*$', out.stdout, re.MULTILINE), out.stdout
    assert 'damaged original kept as' in out.stdout


def test_cli_refuses_a_file_that_is_not_mcap(tmp_path):
    junk = tmp_path / 'junk.mcap'
    junk.write_text('not a bag')
    out = rwbike('bag', 'recover', junk)
    assert out.returncode == 2
    assert out.stderr.startswith('rwbike bag: error:') and 'is not an MCAP file' in out.stderr
    assert 'Traceback' not in out.stderr
    assert junk.read_text() == 'not a bag'


# --- a real recorder, killed ----------------------------------------------------------------

def test_sigkilled_recorder_bag_is_recovered(tmp_path, processes, ros_node):
    from sensor_msgs.msg import JointState

    from rwbike_msgs_py import contract, convert

    topic = '/recover_test/state'
    out_dir = tmp_path / 'killed'
    recorder = processes.start('rwbike_msgs_py', 'record', '-o', str(out_dir),
                               '--max-chunk-duration', '0.2', '--discovery-interval', '0.1',
                               topic)
    pub = ros_node.node.create_publisher(JointState, topic, contract.STREAM_QOS)
    ros_node.spin_until(lambda: pub.get_subscription_count() > 0, timeout=30,
                        what='the recorder to subscribe')
    mcap_file = out_dir / 'killed_0.mcap'
    published = 0

    def publish(n):
        nonlocal published
        for _ in range(n):
            pub.publish(convert.state_to_joint_state([0.0, 0.0, float(published), 0.0],
                                                     T0_NS + published * DT_NS))
            published += 1
            ros_node.spin_for(0.002)

    def chunks_on_disk():   # the file stays empty until the recorder's first flush
        return scan_mcap(mcap_file).chunks if mcap_file.stat().st_size else 0

    deadline = time.monotonic() + 30
    while chunks_on_disk() < 3:
        assert time.monotonic() < deadline, processes.log_tails()
        assert recorder.poll() is None, processes.log_tails()
        publish(20)
    on_disk = sum(scan_mcap(mcap_file).topic_counts().values())
    publish(5)    # some more that may still be in the recorder's memory
    processes.stop(recorder, signal.SIGKILL)
    assert recorder.returncode == -signal.SIGKILL
    assert not (out_dir / 'metadata.yaml').exists()

    report = recover_bag(out_dir)

    kept = anyreader_messages(out_dir)
    assert report.message_count == len(kept) >= on_disk > 0
    assert report.lost == () or report.lost[0].reason == 'truncated'
    # The kept messages are the first ones published, none missing in between.
    store = bag.jazzy_typestore()
    wheel_angles = [store.deserialize_cdr(data, bag.JOINT_STATE).position[1]
                    for _, _, data in kept]
    assert wheel_angles == [float(k) for k in range(len(kept))]
    assert len(kept) <= published
    assert [m[2] for m in mcap_messages(mcap_file)] == [m[2] for m in kept]
