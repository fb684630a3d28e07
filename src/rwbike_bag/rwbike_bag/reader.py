"""Reading bags: :func:`bag_info` validates and describes one, :func:`read_messages` reads
it in log-time order, :func:`readable_messages` counts what an unclosed file holds
(docs/bags.md). Every problem is a :class:`~rwbike_bag.errors.BagError` naming the file.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel as McapChannel
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2.errors import ReaderError

from rwbike_bag.cdr import jazzy_typestore
from rwbike_bag.errors import BagError
from rwbike_bag.metadata import MCAP_MAGIC, METADATA_FILE, read_metadata
from rwbike_bag.qos import qos_to_dict


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    name: str
    msgtype: str
    message_count: int
    offered_qos_profiles: tuple
    type_hash: str


@dataclass(frozen=True)
class BagInfo:
    """What :func:`bag_info` found in a valid bag.

    Attributes
    ----------
    path : Path
        The bag (directory, or a lone ``.mcap`` file).
    files : tuple of Path
        Its storage files.
    topics : dict of str to TopicInfo
        By fully qualified name.
    message_count : int
    start_time_ns, end_time_ns : int
        Log times of the first and last message (ns).
    """

    path: Path
    files: tuple
    topics: dict
    message_count: int
    start_time_ns: int
    end_time_ns: int

    @property
    def duration_s(self) -> float:
        """Span of the log times (s)."""
        return (self.end_time_ns - self.start_time_ns) / 1e9

    def as_dict(self) -> dict:
        """Plain data for JSON output."""
        return {
            'path': str(self.path), 'files': [str(f) for f in self.files],
            'message_count': self.message_count, 'start_time_ns': self.start_time_ns,
            'end_time_ns': self.end_time_ns, 'duration_s': self.duration_s,
            'topics': [{'name': t.name, 'type': t.msgtype, 'message_count': t.message_count,
                        'offered_qos_profiles': [qos_to_dict(q)
                                                 for q in t.offered_qos_profiles]}
                       for t in self.topics.values()]}


def _load_metadata(bag_dir: Path) -> dict:
    """Storage files and per-topic counts named by a bag directory's ``metadata.yaml``."""
    meta = read_metadata(bag_dir)
    meta_path = bag_dir / METADATA_FILE
    try:
        files = [bag_dir / Path(p).name for p in meta['relative_file_paths']]
        storage = meta['storage_identifier']
        topics = meta['topics_with_message_count']
        counts = {t['topic_metadata']['name']: int(t['message_count']) for t in topics}
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f'{meta_path} is not rosbag2 metadata (missing or bad {exc})') from None
    if storage != 'mcap':
        raise BagError(f'{bag_dir} uses storage {storage!r}; rwbike reads MCAP bags only')
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise BagError(f'{meta_path} names storage files that are missing: {missing}')
    return {'files': files, 'counts': counts, 'path': meta_path}


def _check_mcap(path: Path) -> dict[str, int]:
    """Structural checks of one MCAP file; returns its message count per topic."""
    size = path.stat().st_size
    if size == 0:
        raise BagError(f'{path} is empty (0 bytes)')
    with open(path, 'rb') as f:
        head = f.read(8)
        if head != MCAP_MAGIC:
            raise BagError(f'{path} is not an MCAP file (it does not start with the MCAP '
                           f'magic)')
        f.seek(max(0, size - 8))
        if size < 16 + 29 or f.read(8) != MCAP_MAGIC:
            raise BagError(f'{path} is truncated: it ends without the MCAP footer (the '
                           f'recording was not closed; `rwbike bag recover` can rebuild it)')
        f.seek(0)
        try:
            summary = make_reader(f).get_summary()
        except (McapError, ValueError, EOFError, OSError, KeyError) as exc:
            raise BagError(f'{path} is corrupt: its summary cannot be read ({exc})') from None
        if summary is None or summary.statistics is None:
            raise BagError(f'{path} has no MCAP summary with statistics; it was not '
                           f'closed by a rosbag2 writer')
        counts: dict[str, int] = {}
        for cid, channel in summary.channels.items():
            counts[channel.topic] = counts.get(channel.topic, 0) + int(
                summary.statistics.channel_message_counts.get(cid, 0))
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            if schema is None or schema.encoding not in ('ros2msg', 'ros2idl'):
                raise BagError(f'{path}: topic {channel.topic!r} has no ROS 2 message '
                               f'definition (schema), so its type is unknown')
        return counts


def readable_messages(path) -> dict[str, int]:
    """Messages per topic that can be read from an MCAP file, closed or not.

    Scans the records from the start and stops at the first one that is cut off, so for
    the file of a recording that was killed it tells what survived (complete chunks).

    Parameters
    ----------
    path : path-like
        An ``.mcap`` file.

    Raises
    ------
    BagError
        If the file does not exist or is not an MCAP file.
    """
    path = Path(path)
    if not path.is_file():
        raise BagError(f'{path}: no such MCAP file')
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    with open(path, 'rb') as f:
        head = f.read(8)
        if len(head) < 8:
            return counts  # killed before anything reached the file
        if head != MCAP_MAGIC:
            raise BagError(f'{path} is not an MCAP file (it does not start with the MCAP '
                           f'magic)')
        f.seek(0)
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, McapChannel):
                    topics[record.id] = record.topic
                    counts.setdefault(record.topic, 0)
                elif isinstance(record, McapMessage):
                    topic = topics.get(record.channel_id, f'<channel {record.channel_id}>')
                    counts[topic] = counts.get(topic, 0) + 1
        except (McapError, ValueError, EOFError, struct.error):
            pass  # the cut: everything before it has been counted
    return counts


def _open_reader(path: Path, files: Sequence[Path]) -> AnyReader:
    reader = AnyReader([path], default_typestore=jazzy_typestore())
    try:
        reader.open()
    except (AnyReaderError, ReaderError, OSError, KeyError, ValueError) as exc:
        raise BagError(f'{path} cannot be read: {exc}') from None
    try:
        for conn in reader.connections:
            if conn.msgtype not in reader.typestore.fielddefs:
                raise BagError(f'{path}: topic {conn.topic!r} has message type '
                               f'{conn.msgtype!r}, which neither the bag\'s definitions nor '
                               f'ROS 2 Jazzy define')
    except BaseException:
        reader.close()
        raise
    return reader


def _resolve(path) -> tuple[Path, list[Path], dict | None]:
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag (the path does not exist)')
    if path.is_dir():
        meta = _load_metadata(path)
        return path, meta['files'], meta
    if path.suffix != '.mcap':
        raise BagError(f'{path} is neither a bag directory nor an .mcap file')
    return path, [path], None


def bag_info(path, *, allow_empty: bool = False) -> BagInfo:
    """Validate a bag and describe it.

    Checks, each failing with a :class:`BagError` that names the file: the path exists;
    a directory has a ``metadata.yaml`` whose storage files exist; every MCAP file is
    complete (header, footer, summary with statistics) and every topic has a message
    definition; the counts in ``metadata.yaml`` equal those of the MCAP summary; rosbags
    opens it and knows every type; it holds at least one message.

    Parameters
    ----------
    path : path-like
        A rosbag2 directory or a single ``.mcap`` file.
    allow_empty : bool
        Accept a bag without messages (the check "holds at least one" is skipped).

    Returns
    -------
    BagInfo
    """
    path, files, meta = _resolve(path)
    mcap_counts: dict[str, int] = {}
    for f in files:
        for topic, n in _check_mcap(f).items():
            mcap_counts[topic] = mcap_counts.get(topic, 0) + n
    if meta is not None:
        for topic, n in meta['counts'].items():
            if mcap_counts.get(topic, 0) != n:
                raise BagError(f'{meta["path"]} says {n} messages on {topic!r} but the MCAP '
                               f'file holds {mcap_counts.get(topic, 0)}')
    reader = _open_reader(path, files)
    try:
        topics: dict[str, TopicInfo] = {}
        for conn in reader.connections:
            old = topics.get(conn.topic)
            qos = tuple(getattr(conn.ext, 'offered_qos_profiles', ()) or ())
            count = conn.msgcount + (old.message_count if old else 0)
            topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count, qos, conn.digest)
        count = reader.message_count
        start, end = (reader.start_time, reader.end_time - 1) if count else (0, 0)
    finally:
        reader.close()
    if count == 0 and not allow_empty:
        raise BagError(f'{path} holds no messages')
    return BagInfo(path, tuple(files), topics, count, start, end)


def resolve_topic(info: BagInfo, name: str, namespace: str | None = None,
                  required: bool = True) -> str | None:
    """The bag's fully qualified topic for a contract name such as ``'state/true'``.

    An absolute name must match exactly. A relative one matches ``<namespace>/<name>``, or
    with no namespace given, the one topic that ends in ``/<name>`` (``/state/true``,
    ``/bike1/state/true``).

    Raises
    ------
    BagError
        No such topic (when ``required``), or several candidates and no namespace.
    """
    if name.startswith('/'):
        candidates = [name] if name in info.topics else []
    elif namespace is not None:
        full = '/' + '/'.join(p for p in (namespace.strip('/'), name) if p)
        candidates = [full] if full in info.topics else []
    else:
        candidates = sorted(t for t in info.topics if t == '/' + name
                            or t.endswith('/' + name))
    if len(candidates) > 1:
        raise BagError(f'{info.path} has several topics named {name!r}: {candidates}; '
                       f'choose one with a namespace')
    if not candidates:
        if required:
            raise BagError(f'{info.path} has no topic {name!r} (topics: '
                           f'{sorted(info.topics)})')
        return None
    return candidates[0]


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: topic, type, log time and CDR bytes (and decoded, if asked)."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    message: object = None


def read_messages(path, topics: Sequence[str] | None = None, *, decode: bool = False,
                  start_time_ns: int | None = None, stop_time_ns: int | None = None,
                  info: BagInfo | None = None) -> Iterator[BagMessage]:
    """The messages of a bag in log-time order.

    Parameters
    ----------
    path : path-like
        The bag (validated with :func:`bag_info` unless ``info`` is given).
    topics : sequence of str, optional
        Fully qualified topics to read; all if omitted. Each must exist and hold messages.
    decode : bool
        Also decode each message (rosbags dataclasses, types from the bag's definitions).
    start_time_ns, stop_time_ns : int, optional
        Only messages with ``start ≤ log time < stop``.
    info : BagInfo, optional
        A :func:`bag_info` result for ``path``, to skip validating again.

    Raises
    ------
    BagError
        An invalid bag, a topic it does not have, or a topic with no messages.
    """
    info = bag_info(path) if info is None else info
    if topics is not None:
        for t in topics:
            if t not in info.topics:
                raise BagError(f'{info.path} has no topic {t!r} (topics: '
                               f'{sorted(info.topics)})')
            if info.topics[t].message_count == 0:
                raise BagError(f'{info.path}: topic {t!r} has no messages')
    reader = _open_reader(info.path, info.files)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, stamp, data in reader.messages(conns, start=start_time_ns,
                                                 stop=stop_time_ns):
            msg = reader.deserialize(data, conn.msgtype) if decode else None
            yield BagMessage(conn.topic, conn.msgtype, stamp, bytes(data), msg)
    except (ReaderError, AnyReaderError) as exc:
        raise BagError(f'{info.path} is corrupt: {exc}') from None
    finally:
        reader.close()


