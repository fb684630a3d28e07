"""Recover a rosbag2 MCAP bag whose recorder was killed before it closed the file.

A recorder killed hard (SIGKILL, power loss) leaves an MCAP file with no summary section
and no footer, possibly ending in the middle of a record, and no ``metadata.yaml``:
rosbags' ``AnyReader`` and the seeking readers refuse it. :func:`recover_bag` reads what is
there record by record (the ``mcap`` library parses every record; this module only finds
where the complete records end), keeps the header, schemas, channels (with their QoS and
type-hash metadata), messages, metadata records and attachments of every complete, valid
record, drops a truncated last record (usually the chunk being written) and any chunk
whose CRC does not match, and writes

- a complete MCAP file with the ``mcap`` library's writer (summary, statistics, chunk and
  message indexes, the original chunk boundaries and compression, the ``rosbag2`` metadata
  record), and
- a rosbag2 ``metadata.yaml`` (format 9) consistent with it, laid out as
  :class:`rwbike_msgs_py.bag.BagWriter` writes it,

and reports what was kept (messages per topic) and what was lost.

The damaged original is never overwritten: in place, ``<name>.mcap`` is written fresh and
the original is moved to ``<name>.mcap.damaged`` (an old ``metadata.yaml`` that is
replaced becomes ``metadata.yaml.damaged``); with ``output`` the bag is written to a new
directory and the original is left untouched. No ROS dependency.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from rwbike_msgs_py.bag import BAG_VERSION, MCAP_MAGIC, ROS_DISTRO, BagError, message_definition

#: Suffix of a damaged original kept next to its recovered file.
DAMAGED_SUFFIX = '.damaged'
#: The MCAP metadata record rosbag2 keeps its bag metadata in.
ROSBAG2_METADATA = 'rosbag2'
_COMPRESSIONS = {'': CompressionType.NONE, 'lz4': CompressionType.LZ4,
                 'zstd': CompressionType.ZSTD}
_RECORD_HEADER = 9          # opcode (1 byte) + length (8 bytes)
_CHUNK_TIMES = 16           # message_start_time, message_end_time at the start of a chunk
# Exceptions the mcap record parsers raise on malformed bytes.
_PARSE_ERRORS = (McapError, struct.error, UnicodeDecodeError, ValueError, EOFError,
                 KeyError, IndexError, MemoryError, OverflowError)


class BagRecoveryError(BagError):
    """A bag that cannot be recovered as asked; the message names the file and why."""


# --- what was found and lost --------------------------------------------------------------------

@dataclass(frozen=True)
class LostPart:
    """A part of an MCAP file that could not be kept.

    Attributes
    ----------
    offset : int
        Byte offset of the record in the damaged file.
    size : int
        Bytes of it present in the file.
    record : str
        The record type ('CHUNK', 'MESSAGE_INDEX', …, from its opcode).
    reason : str
        'truncated' (the file ends inside it) or 'corrupt' (CRC or parse failure).
    detail : str
        A sentence for the user.
    start_ns, end_ns : int or None
        Log-time range of the messages in a lost chunk, when its header was readable.
    """

    offset: int
    size: int
    record: str
    reason: str
    detail: str
    start_ns: int | None = None
    end_ns: int | None = None

    def as_dict(self) -> dict:
        """Plain data for JSON output."""
        return {'offset': self.offset, 'size_bytes': self.size, 'record': self.record,
                'reason': self.reason, 'detail': self.detail, 'start_ns': self.start_ns,
                'end_ns': self.end_ns}


@dataclass
class _Scan:
    """The readable contents of one MCAP file, in file order."""

    path: Path
    size: int
    header: Header | None = None
    schemas: dict = field(default_factory=dict)       # id -> Schema
    channels: dict = field(default_factory=dict)      # id -> Channel
    groups: list = field(default_factory=list)        # lists of Message: one per chunk
    metadata: list = field(default_factory=list)      # Metadata records
    attachments: list = field(default_factory=list)   # Attachment records
    compression: str | None = None
    chunks: int = 0
    complete: bool = False                            # footer and closing magic present
    lost: list = field(default_factory=list)          # LostPart
    orphans: int = 0                                  # messages of an unknown channel

    @property
    def intact(self) -> bool:
        return self.complete and not self.lost

    def topic_counts(self) -> dict[str, int]:
        counts = {c.topic: 0 for c in self.channels.values()}
        for group in self.groups:
            for m in group:
                topic = self.channels[m.channel_id].topic
                counts[topic] += 1
        return counts

    def message_times(self) -> tuple[int, int] | None:
        times = [m.log_time for g in self.groups for m in g]
        return (min(times), max(times)) if times else None


def _record_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f'opcode 0x{opcode:02x}'


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def scan_mcap(path) -> _Scan:
    """Read every complete, valid record of an MCAP file (with or without a summary).

    Raises
    ------
    BagRecoveryError
        If the file is empty or not an MCAP file.
    """
    path = Path(path)
    data = path.read_bytes()
    if not data:
        raise BagRecoveryError(f'{path} is empty (0 bytes): there is nothing to recover')
    if not data.startswith(MCAP_MAGIC):
        raise BagRecoveryError(f'{path} is not an MCAP file: it starts with {data[:8]!r}, '
                               f'an MCAP file starts with {MCAP_MAGIC!r}')
    scan = _Scan(path=path, size=len(data))
    loose: list[Message] = []   # messages outside chunks, grouped as they come
    pos = len(MCAP_MAGIC)
    while pos < len(data):
        opcode = data[pos]
        if len(data) - pos < _RECORD_HEADER:
            scan.lost.append(_truncated(data, pos, opcode, _record_name(opcode)))
            break
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        end = pos + _RECORD_HEADER + length
        name = _record_name(opcode)
        if end > len(data):
            scan.lost.append(_truncated(data, pos, opcode, name))
            break
        body = data[pos + _RECORD_HEADER:end]
        if opcode == Opcode.FOOTER:
            scan.complete = data[end:] == MCAP_MAGIC
            if not scan.complete:
                scan.lost.append(LostPart(end, len(data) - end, 'FOOTER', 'corrupt',
                                          'the footer is not followed by the closing magic'))
            break
        try:
            _take(scan, opcode, body, pos, loose)
        except _PARSE_ERRORS as exc:
            scan.lost.append(LostPart(pos, end - pos, name, 'corrupt',
                                      f'{name} record at byte {pos} cannot be parsed: {exc}'))
        pos = end
    if loose:
        scan.groups.append(loose)
    # Messages must refer to a known channel; others cannot be written back.
    for i, group in enumerate(scan.groups):
        kept = [m for m in group if m.channel_id in scan.channels]
        scan.orphans += len(group) - len(kept)
        scan.groups[i] = kept
    scan.groups = [g for g in scan.groups if g]
    return scan


def _truncated(data: bytes, pos: int, opcode: int, name: str) -> LostPart:
    present = len(data) - pos
    if opcode == Opcode.CHUNK and present >= _RECORD_HEADER + _CHUNK_TIMES:
        start, stop = struct.unpack_from('<QQ', data, pos + _RECORD_HEADER)
        return LostPart(pos, present, name, 'truncated',
                        f'the last chunk is cut off ({present} bytes present): its messages '
                        f'(log times {start} to {stop} ns) are dropped', start, stop)
    if opcode == Opcode.CHUNK:
        return LostPart(pos, present, name, 'truncated',
                        f'the last chunk is cut off ({present} bytes present): dropped')
    if opcode in (Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.STATISTICS,
                  Opcode.SUMMARY_OFFSET, Opcode.METADATA_INDEX, Opcode.ATTACHMENT_INDEX,
                  Opcode.DATA_END):
        return LostPart(pos, present, name, 'truncated',
                        f'the file ends inside an index record ({name}); no data is lost, '
                        f'the index is rebuilt')
    return LostPart(pos, present, name, 'truncated',
                    f'the file ends inside a {name} record ({present} bytes present): dropped')


def _take(scan: _Scan, opcode: int, body: bytes, pos: int, loose: list) -> None:
    """Parse one complete record and add what it holds to ``scan``."""
    if opcode == Opcode.HEADER:
        scan.header = Header.read(_stream(body))
    elif opcode == Opcode.SCHEMA:
        schema = Schema.read(_stream(body))
        scan.schemas.setdefault(schema.id, schema)
    elif opcode == Opcode.CHANNEL:
        channel = Channel.read(_stream(body))
        scan.channels.setdefault(channel.id, channel)
    elif opcode == Opcode.MESSAGE:
        loose.append(Message.read(_stream(body), len(body)))
    elif opcode == Opcode.CHUNK:
        chunk = Chunk.read(_stream(body))
        # Layout: start, end, uncompressed size (8 bytes each), CRC (4), compression
        # (length-prefixed string), data length (8), data.
        (name_length,) = struct.unpack_from('<I', body, 28)
        (data_length,) = struct.unpack_from('<Q', body, 32 + name_length)
        if len(chunk.data) != data_length:
            raise ValueError(f'chunk holds {len(chunk.data)} data bytes, its length field '
                             f'says {data_length}')
        try:
            records = breakup_chunk(chunk, validate_crc=True)
        except _PARSE_ERRORS as exc:
            scan.lost.append(LostPart(
                pos, _RECORD_HEADER + len(body), 'CHUNK', 'corrupt',
                f'the chunk at byte {pos} is corrupt ({exc}): its messages (log times '
                f'{chunk.message_start_time} to {chunk.message_end_time} ns) are dropped',
                chunk.message_start_time, chunk.message_end_time))
            return
        if scan.compression is None:
            scan.compression = chunk.compression
        scan.chunks += 1
        messages = []
        for record in records:
            if isinstance(record, Schema):
                scan.schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                scan.channels.setdefault(record.id, record)
            elif isinstance(record, Message):
                messages.append(record)
        if loose:
            scan.groups.append(list(loose))
            loose.clear()
        if messages:
            scan.groups.append(messages)
    elif opcode == Opcode.METADATA:
        scan.metadata.append(Metadata.read(_stream(body)))
    elif opcode == Opcode.ATTACHMENT:
        scan.attachments.append(Attachment.read(_stream(body)))
    # Indexes, statistics, data end and summary offsets are rebuilt by the writer.


# --- the bag and its files ----------------------------------------------------------------------

_SPLIT = re.compile(r'_(\d+)$')


def _split_index(path: Path) -> tuple[int, str]:
    m = _SPLIT.search(path.stem)
    return (int(m.group(1)) if m else -1, path.name)


def _looks_like_bag_dir(file: Path) -> bool:
    parent = file.parent
    if (parent / 'metadata.yaml').exists():
        return True
    stem = file.stem
    return stem == parent.name or _SPLIT.sub('', stem) == parent.name


def _existing_metadata(bag_dir: Path) -> dict | None:
    path = bag_dir / 'metadata.yaml'
    if not path.exists():
        return None
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
        info = doc['rosbag2_bagfile_information']
        if not isinstance(info, dict):
            return None
        return info
    except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError, OSError):
        return None   # a damaged metadata.yaml is rebuilt, not trusted


def _bag_files(bag_dir: Path, existing: dict | None) -> list[Path]:
    files: list[Path] = []
    if existing is not None:
        try:
            files = [bag_dir / Path(str(p)).name for p in existing['relative_file_paths']]
        except (KeyError, TypeError):
            files = []
        if not files or not all(f.exists() and f.suffix == '.mcap' for f in files):
            files = []
    if not files:
        files = sorted(bag_dir.glob('*.mcap'), key=_split_index)
    return files


def _resolve(path: Path) -> tuple[Path | None, list[Path]]:
    """(bag directory or None for a lone file, its MCAP files)."""
    if not path.exists():
        raise BagRecoveryError(f'{path}: no such bag (the path does not exist)')
    if path.is_dir():
        files = _bag_files(path, _existing_metadata(path))
        if not files:
            if any(path.glob('*.db3')):
                raise BagRecoveryError(f'{path} is a sqlite3 bag; only MCAP bags can be '
                                       f'recovered')
            raise BagRecoveryError(f'{path} holds no .mcap file: it is not an MCAP bag')
        return path, files
    if not path.is_file():
        raise BagRecoveryError(f'{path} is neither a bag directory nor a file')
    if _looks_like_bag_dir(path):
        bag_dir = path.parent
        files = _bag_files(bag_dir, _existing_metadata(bag_dir))
        if path not in files:
            files.append(path)
        return bag_dir, files
    return None, [path]


# --- metadata ------------------------------------------------------------------------------------

@dataclass
class _TopicMeta:
    name: str
    msgtype: str
    qos: list
    type_hash: str
    count: int = 0


def _qos_list(text: str) -> list:
    if not text:
        return []
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


def _type_hash(channel: Channel, msgtype: str, existing: Mapping[str, str]) -> str:
    if channel.metadata.get('topic_type_hash'):
        return channel.metadata['topic_type_hash']
    if existing.get(channel.topic):
        return existing[channel.topic]
    try:
        return message_definition(msgtype)[1]
    except BagError:
        return ''   # a type ROS 2 Jazzy does not define: no hash to give


def _bag_metadata(files: Sequence[tuple[Path, _Scan]], existing: dict | None) -> dict:
    """rosbag2 ``metadata.yaml`` content (format 9) for the recovered files."""
    old = existing or {}
    old_types: dict[str, str] = {}
    old_hashes: dict[str, str] = {}
    for entry in old.get('topics_with_message_count') or []:
        try:
            meta = entry['topic_metadata']
            old_types[meta['name']] = meta.get('type', '')
            old_hashes[meta['name']] = meta.get('type_description_hash', '')
        except (KeyError, TypeError):
            continue
    topics: dict[str, _TopicMeta] = {}
    file_entries = []
    first, last, total = None, None, 0
    for name, scan in files:
        counts = scan.topic_counts()
        for channel in scan.channels.values():
            schema = scan.schemas.get(channel.schema_id)
            msgtype = schema.name if schema is not None else old_types.get(channel.topic, '')
            if channel.topic not in topics:
                topics[channel.topic] = _TopicMeta(
                    channel.topic, msgtype,
                    _qos_list(channel.metadata.get('offered_qos_profiles', '')),
                    _type_hash(channel, msgtype, old_hashes))
        for topic, n in counts.items():
            topics[topic].count += n
        times = scan.message_times()
        n_file = sum(counts.values())
        total += n_file
        if times is not None:
            first = times[0] if first is None else min(first, times[0])
            last = times[1] if last is None else max(last, times[1])
        file_entries.append({
            'path': name.name,
            'starting_time': {'nanoseconds_since_epoch': times[0] if times else 0},
            'duration': {'nanoseconds': times[1] - times[0] if times else 0},
            'message_count': n_file})
    start = first or 0
    duration = 0 if first is None else last - first
    return {
        'version': BAG_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': total,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.msgtype,
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': t.qos,
                                'type_description_hash': t.type_hash},
             'message_count': t.count}
            for t in topics.values()],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [name.name for name, _ in files],
        'files': file_entries,
        'custom_data': old.get('custom_data') or {},
        'ros_distro': old.get('ros_distro') or ROS_DISTRO,
    }


def _metadata_text(info: dict) -> str:
    return yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)


# --- writing -----------------------------------------------------------------------------------

def _write_mcap(scan: _Scan, target: Path, info: dict | None) -> None:
    """Write the records of ``scan`` as a complete MCAP file at ``target``."""
    compression = _COMPRESSIONS.get(scan.compression or '', CompressionType.NONE)
    header = scan.header or Header(profile='ros2', library='')
    library = (header.library + ' + ' if header.library else '') + 'rwbike bag recover'
    with open(target, 'wb') as stream:
        writer = McapWriter(stream, compression=compression)
        writer.start(profile=header.profile, library=library)
        schema_ids = {0: 0}
        for old_id, schema in sorted(scan.schemas.items()):
            schema_ids[old_id] = writer.register_schema(schema.name, schema.encoding,
                                                        schema.data)
        channel_ids = {}
        for old_id, channel in sorted(scan.channels.items()):
            channel_ids[old_id] = writer.register_channel(
                channel.topic, channel.message_encoding,
                schema_ids.get(channel.schema_id, 0), dict(channel.metadata))
        for group in scan.groups:
            for m in group:
                writer.add_message(channel_ids[m.channel_id], m.log_time, m.data,
                                   m.publish_time, m.sequence)
            writer.flush()   # keep the original chunk boundaries
        for a in scan.attachments:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for record in scan.metadata:
            # The rosbag2 record is rebuilt for a bag; a lone file keeps its own.
            if info is None or record.name != ROSBAG2_METADATA:
                writer.add_metadata(record.name, dict(record.metadata))
        if info is not None:
            writer.add_metadata(ROSBAG2_METADATA, {
                'serialized_metadata': yaml.safe_dump(info, sort_keys=False),
                'ROS_DISTRO': info['ros_distro']})
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text, encoding='utf-8')
    tmp.replace(path)


# --- the report --------------------------------------------------------------------------------

@dataclass(frozen=True)
class FileRecovery:
    """What happened to one MCAP file of the bag.

    Attributes
    ----------
    path : Path
        The file as it is now (recovered, or untouched when it was intact).
    damaged : Path or None
        Where the damaged original was kept (None when it was not rewritten in place).
    rewritten : bool
        True when a new file was written for it.
    complete_before : bool
        The original had its summary and footer (it was closed).
    messages_per_topic : dict of str to int
        Messages kept, by topic.
    chunks_kept : int
    lost : tuple of LostPart
    orphan_messages : int
        Messages dropped because their channel record was lost.
    """

    path: Path
    damaged: Path | None
    rewritten: bool
    complete_before: bool
    messages_per_topic: dict
    chunks_kept: int
    lost: tuple
    orphan_messages: int

    @property
    def message_count(self) -> int:
        """Messages kept in this file."""
        return sum(self.messages_per_topic.values())

    def as_dict(self) -> dict:
        """Plain data for JSON output."""
        return {'path': str(self.path),
                'damaged': None if self.damaged is None else str(self.damaged),
                'rewritten': self.rewritten, 'complete_before': self.complete_before,
                'messages_per_topic': dict(self.messages_per_topic),
                'message_count': self.message_count, 'chunks_kept': self.chunks_kept,
                'lost': [p.as_dict() for p in self.lost],
                'orphan_messages': self.orphan_messages}


@dataclass(frozen=True)
class RecoveryReport:
    """The outcome of :func:`recover_bag`.

    Attributes
    ----------
    source : Path
        The bag (or file) that was given.
    output : Path
        Where the readable bag is now: the bag directory, or the lone file.
    files : tuple of FileRecovery
    metadata : Path or None
        The ``metadata.yaml`` written (None for a lone file).
    metadata_backup : Path or None
        Where a replaced ``metadata.yaml`` was kept.
    changed : bool
        False when the bag was intact and nothing was written.
    """

    source: Path
    output: Path
    files: tuple
    metadata: Path | None
    metadata_backup: Path | None
    changed: bool

    @property
    def messages_per_topic(self) -> dict[str, int]:
        """Messages kept, by topic, over all files."""
        total: dict[str, int] = {}
        for f in self.files:
            for topic, n in f.messages_per_topic.items():
                total[topic] = total.get(topic, 0) + n
        return total

    @property
    def message_count(self) -> int:
        """Messages kept in the whole bag."""
        return sum(f.message_count for f in self.files)

    @property
    def lost(self) -> tuple:
        """Every part that was dropped, over all files."""
        return tuple(p for f in self.files for p in f.lost)

    def as_dict(self) -> dict:
        """Plain data for JSON output."""
        return {'source': str(self.source), 'output': str(self.output),
                'changed': self.changed, 'message_count': self.message_count,
                'messages_per_topic': self.messages_per_topic,
                'metadata': None if self.metadata is None else str(self.metadata),
                'metadata_backup': (None if self.metadata_backup is None
                                    else str(self.metadata_backup)),
                'files': [f.as_dict() for f in self.files]}


# --- recovery ------------------------------------------------------------------------------------

def recover_bag(path, output=None) -> RecoveryReport:
    """Rebuild the summary, indexes and ``metadata.yaml`` of an unclosed MCAP bag.

    Parameters
    ----------
    path : path-like
        A rosbag2 bag directory, one of its ``.mcap`` files, or a lone ``.mcap`` file.
    output : path-like, optional
        A new directory to write the recovered bag to (it must not exist, or be empty);
        the original is left untouched. By default the bag is recovered in place: each
        damaged ``<name>.mcap`` is written fresh and the original is kept as
        ``<name>.mcap.damaged``.

    Returns
    -------
    RecoveryReport
        With ``changed=False`` (and nothing written) when every file was complete and the
        bag's ``metadata.yaml`` already matched them.

    Raises
    ------
    BagRecoveryError
        (a ``ValueError``) The path does not exist, holds no MCAP file, a file is not MCAP
        at all, or a file to be written exists already (a ``.damaged`` copy from an earlier
        recovery, a non-empty ``output``).
    """
    source = Path(path)
    bag_dir, files = _resolve(source)
    scans = [(f, scan_mcap(f)) for f in files]
    existing = _existing_metadata(bag_dir) if bag_dir is not None else None
    info = _bag_metadata(scans, existing) if bag_dir is not None else None
    expected_meta = _metadata_text(info) if info is not None else None
    meta_path = bag_dir / 'metadata.yaml' if bag_dir is not None else None

    all_intact = all(scan.intact for _, scan in scans)
    meta_ok = meta_path is None or _metadata_matches(existing, info)
    if output is None and all_intact and meta_ok:
        reports = tuple(_file_report(f, scan, None, False) for f, scan in scans)
        return RecoveryReport(source, bag_dir or files[0], reports, meta_path, None, False)

    if output is not None:
        return _recover_to(source, Path(output), bag_dir, scans, info)

    # In place: check every target first, then write.
    damaged = {f: f.with_name(f.name + DAMAGED_SUFFIX) for f, scan in scans if not scan.intact}
    for keep in damaged.values():
        if keep.exists():
            raise BagRecoveryError(
                f'{keep} exists already (an earlier recovery?); move it away or recover '
                f'to a new directory with --output')
    reports = []
    for f, scan in scans:
        if f not in damaged:
            reports.append(_file_report(f, scan, None, False))
            continue
        tmp = f.with_name(f.name + '.recovering')
        _write_mcap(scan, tmp, info)
        os.replace(f, damaged[f])
        os.replace(tmp, f)
        reports.append(_file_report(f, scan, damaged[f], True))
    backup = None
    if meta_path is not None:
        if meta_path.exists() and meta_path.read_text(encoding='utf-8',
                                                      errors='replace') != expected_meta:
            backup = meta_path.with_name(meta_path.name + DAMAGED_SUFFIX)
            if backup.exists():
                backup = meta_path.with_name(meta_path.name + '.before-recover')
            shutil.copy2(meta_path, backup)
        _write_text(meta_path, expected_meta)
    return RecoveryReport(source, bag_dir or files[0], tuple(reports), meta_path, backup,
                          True)


def _metadata_matches(existing: dict | None, info: dict | None) -> bool:
    """Whether an existing metadata.yaml describes the same files, counts and times."""
    if existing is None or info is None:
        return False
    try:
        counts = {t['topic_metadata']['name']: int(t['message_count'])
                  for t in existing['topics_with_message_count']}
        return (counts == {t['topic_metadata']['name']: t['message_count']
                           for t in info['topics_with_message_count']}
                and int(existing['message_count']) == info['message_count']
                and [Path(str(p)).name for p in existing['relative_file_paths']]
                == info['relative_file_paths']
                and existing.get('storage_identifier') == 'mcap')
    except (KeyError, TypeError, ValueError):
        return False


def _recover_to(source: Path, out_dir: Path, bag_dir: Path | None, scans, info
                ) -> RecoveryReport:
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise BagRecoveryError(f'{out_dir} exists already and is not an empty directory; '
                               f'choose a new output directory')
    if bag_dir is None:
        # A lone file: the output directory becomes a bag named after it.
        names = [(out_dir / f'{out_dir.name}.mcap', scan) for _, scan in scans]
        info = _bag_metadata(names, None)
    else:
        names = [(out_dir / f.name, scan) for f, scan in scans]
    out_dir.mkdir(parents=True, exist_ok=True)
    reports = []
    for (target, scan), (original, _) in zip(names, scans):
        if scan.intact and bag_dir is not None:
            shutil.copy2(original, target)
            reports.append(_file_report(target, scan, None, False))
        else:
            _write_mcap(scan, target, info)
            reports.append(_file_report(target, scan, None, True))
    meta_path = out_dir / 'metadata.yaml'
    _write_text(meta_path, _metadata_text(info))
    return RecoveryReport(source, out_dir, tuple(reports), meta_path, None, True)


def _file_report(path: Path, scan: _Scan, damaged: Path | None, rewritten: bool
                 ) -> FileRecovery:
    return FileRecovery(path=path, damaged=damaged, rewritten=rewritten,
                        complete_before=scan.complete, messages_per_topic=scan.topic_counts(),
                        chunks_kept=scan.chunks, lost=tuple(scan.lost),
                        orphan_messages=scan.orphans)


__all__ = ['BagRecoveryError', 'DAMAGED_SUFFIX', 'FileRecovery', 'LostPart',
           'RecoveryReport', 'recover_bag', 'scan_mcap']
