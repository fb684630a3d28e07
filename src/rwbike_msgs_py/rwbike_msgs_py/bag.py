"""rwbike's MCAP bags: write, read, validate, and turn a recorded run into time series.

A bag is a rosbag2 (format version 9) directory laid out as ROS 2 Jazzy's rosbag2 writes
it: ``metadata.yaml`` plus one ``.mcap`` file with the ``ros2`` profile, ``ros2msg`` schemas
(the Jazzy definitions), CDR messages and the offered QoS profiles of each topic, for
``ros2 bag``, rosbags, the mcap tools, Foxglove and PlotJuggler.

Two writers produce that layout:

- :func:`write_bag` writes a whole bag at once with rosbags' ``Writer`` (offline runs,
  tests, benchmarks);
- :class:`BagWriter` streams with the ``mcap`` library's writer, closing a chunk and
  flushing it to the file at least every ``max_chunk_duration_s``, so a recorder killed
  hard loses at most that much; it writes ``metadata.yaml`` itself on :meth:`close`.

Readers: :func:`bag_info` (validates and describes), :func:`read_messages` (raw or decoded,
in log-time order), :func:`run_series` (tilt, wheel speed, voltage, diagnostics events of
one run). Every problem with a bag is a :class:`BagError` naming the file and what is wrong.

No ROS dependency: this module does not import rclpy. Topic names are passed in
(:class:`RunTopics`); the ROS contract's names live in :mod:`rwbike_msgs_py.contract`.
"""

from __future__ import annotations

import functools
import math
import os
import shutil
import struct
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel as McapChannel
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapStreamWriter
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError, WriterError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from rwbike_msgs_py.times import exact_s_to_ns

#: rosbag2 metadata format written by both writers (ROS 2 Jazzy's).
BAG_VERSION = 9
#: What the bags claim as their distribution in ``metadata.yaml``.
ROS_DISTRO = 'jazzy'
MCAP_MAGIC = b'\x89MCAP0\r\n'
#: Files a bag directory may hold; ``--overwrite`` removes only directories made of these.
_BAG_FILE_SUFFIXES = ('.mcap', '.yaml', '.yaml.tmp', '.mcap.damaged')
#: ``offered_qos_profiles`` durations that mean "infinite" (rmw's RMW_DURATION_INFINITE).
INFINITE_NS = 2**63 - 1
#: Values of a diagnostics ``fault`` key that mean "no fault".
NO_FAULT_VALUES = frozenset({'', 'none', 'ok', 'false', '0', 'no'})
COMPRESSIONS = {'none': CompressionType.NONE, 'lz4': CompressionType.LZ4}

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'
CLOCK = 'rosgraph_msgs/msg/Clock'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
IMU = 'sensor_msgs/msg/Imu'


class BagError(ValueError):
    """A bag that cannot be read or written as asked; the message names the file."""


# --- message definitions ---------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def jazzy_typestore() -> Typestore:
    """The ROS 2 Jazzy message definitions as a rosbags type store (built once)."""
    return get_typestore(Stores.ROS2_JAZZY)


def message_definition(msgtype: str) -> tuple[str, str]:
    """The ``ros2msg`` definition and the RIHS01 type hash of a ROS 2 Jazzy message type.

    Parameters
    ----------
    msgtype : str
        Type name such as ``'sensor_msgs/msg/Imu'``.

    Returns
    -------
    (str, str)
        The concatenated ``.msg`` text (with its dependencies, as rosbag2 writes it in MCAP
        schemas) and the ``RIHS01_…`` hash that rclpy reports for the type.

    Raises
    ------
    BagError
        If the type is not a ROS 2 Jazzy message type.
    """
    store = jazzy_typestore()
    if msgtype not in store.fielddefs:
        raise BagError(f'message type {msgtype!r} is not defined in ROS 2 Jazzy '
                       f'(expected a name like "sensor_msgs/msg/Imu")')
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
    return msgdef, store.hash_rihs01(msgtype)


# --- QoS ---------------------------------------------------------------------------------------

def _qos_time(ns: int) -> QosTime:
    ns = int(ns)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def make_qos(reliability: str = 'reliable', durability: str = 'volatile', depth: int = 10,
             history: str = 'keep_last', liveliness: str = 'automatic') -> Qos:
    """A QoS profile in the representation the bag metadata uses (rosbags ``Qos``).

    Names are rosbag2's (``'reliable'``, ``'best_effort'``, ``'transient_local'``,
    ``'volatile'``, ``'keep_last'``, ``'keep_all'``, ...); deadline, lifespan and lease
    duration are infinite.

    Raises
    ------
    BagError
        For a name that is not a policy of that kind.
    """
    def policy(enum, name, what):
        try:
            return enum.__members__[str(name).upper()]
        except KeyError:
            allowed = ', '.join(m.lower() for m in enum.__members__)
            raise BagError(f'{what} must be one of {allowed}; got {name!r}') from None

    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 0:
        raise BagError(f'QoS depth must be an integer >= 0, got {depth!r}')
    infinite = _qos_time(INFINITE_NS)
    return Qos(policy(QosHistory, history, 'history'), int(depth),
               policy(QosReliability, reliability, 'reliability'),
               policy(QosDurability, durability, 'durability'),
               infinite, infinite, policy(QosLiveliness, liveliness, 'liveliness'),
               infinite, False)


def qos_to_dict(qos: Qos) -> dict:
    """One profile as rosbag2 v9 writes it in ``offered_qos_profiles`` (policy names)."""
    return {
        'history': qos.history.name.lower(),
        'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': {'sec': qos.deadline.sec, 'nsec': qos.deadline.nsec},
        'lifespan': {'sec': qos.lifespan.sec, 'nsec': qos.lifespan.nsec},
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': {'sec': qos.liveliness_lease_duration.sec,
                                      'nsec': qos.liveliness_lease_duration.nsec},
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def _qos_yaml(profiles: Sequence[Qos]) -> str:
    """The MCAP channel metadata value: the v9 profile list as a YAML string."""
    if not profiles:
        return ''
    return yaml.safe_dump([qos_to_dict(q) for q in profiles], sort_keys=False).strip()


def subscription_qos(offered: Sequence[Qos], depth: int = 1000) -> Qos:
    """The QoS a recorder subscribes with so that it matches every offered profile.

    Reliable only if every publisher is reliable (a reliable subscription does not match a
    best-effort publisher); transient-local only if every publisher is (it does not match a
    volatile one). History keep-last with ``depth``, large so that a busy recorder queues
    rather than drops.

    Parameters
    ----------
    offered : sequence of Qos
        The publishers' profiles (empty: no publisher known yet).
    depth : int
        History depth of the subscription, ≥ 1.
    """
    if depth < 1:
        raise BagError(f'subscription depth must be >= 1, got {depth}')
    reliable = bool(offered) and all(q.reliability == QosReliability.RELIABLE for q in offered)
    transient = bool(offered) and all(
        q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return make_qos('reliable' if reliable else 'best_effort',
                    'transient_local' if transient else 'volatile', depth)


def playback_qos(offered: Sequence[Qos], default_depth: int = 10) -> Qos:
    """The QoS a player publishes a topic with, from the profiles recorded for it.

    Reliable if any recorded publisher was reliable (a reliable publisher also serves
    best-effort subscribers), best effort only when all were; transient-local likewise.
    The depth is the largest recorded keep-last depth, or ``default_depth`` when none is
    known (history ``unknown`` or no profile recorded).
    """
    reliable = not offered or any(q.reliability == QosReliability.RELIABLE for q in offered)
    transient = any(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    depths = [q.depth for q in offered if q.history == QosHistory.KEEP_LAST and q.depth > 0]
    return make_qos('reliable' if reliable else 'best_effort',
                    'transient_local' if transient else 'volatile',
                    max(depths) if depths else default_depth)


# --- writing -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class TopicSpec:
    """A topic to write: its (fully qualified) name, message type and offered QoS profiles."""

    name: str
    msgtype: str
    offered_qos_profiles: tuple = ()

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.startswith('/'):
            raise BagError(f'topic names in a bag are fully qualified (start with "/"); '
                           f'got {self.name!r}')
        object.__setattr__(self, 'offered_qos_profiles', tuple(self.offered_qos_profiles))


def _prepare_output(path: Path, overwrite: bool) -> None:
    """Refuse an existing output unless ``overwrite``; then remove only a bag's own files."""
    if not path.exists():
        return
    if not overwrite:
        raise BagError(f'{path} exists already; pass overwrite (--overwrite) to replace it')
    if not path.is_dir():
        raise BagError(f'{path} exists and is not a directory; not overwriting it')
    others = [p.name for p in path.iterdir()
              if not (p.is_file() and p.name.endswith(_BAG_FILE_SUFFIXES))]
    if others:
        raise BagError(f'{path} holds files that are not part of a bag ({", ".join(others)}); '
                       f'not overwriting it')
    shutil.rmtree(path)


def _as_bytes(msgtype: str, message) -> bytes:
    if isinstance(message, (bytes, bytearray, memoryview)):
        return bytes(message)
    return bytes(jazzy_typestore().serialize_cdr(message, msgtype))


def write_bag(path, topics: Sequence[TopicSpec], records: Iterable[tuple], *,
              overwrite: bool = False) -> BagInfo:
    """Write a complete bag with rosbags' writer (rosbag2 v9, MCAP storage, Jazzy types).

    Parameters
    ----------
    path : path-like
        Bag directory to create.
    topics : sequence of TopicSpec
        The topics; their QoS profiles go into ``metadata.yaml`` and the MCAP channels.
    records : iterable of (topic, log_time_ns, message)
        ``message`` is CDR bytes or a message of :func:`jazzy_typestore` (serialized here).
        Log times are integer nanoseconds, ≥ 0.
    overwrite : bool
        Replace an existing bag directory (only one made of bag files).

    Returns
    -------
    BagInfo
        The validated result (:func:`bag_info` of the new bag, which may be empty).

    Raises
    ------
    BagError
        Existing output, a record on an undeclared topic, a negative or non-integer log
        time, a type that ROS 2 Jazzy does not define.
    """
    path = Path(path)
    _prepare_output(path, overwrite)
    store = jazzy_typestore()
    specs = {t.name: t for t in topics}
    if len(specs) != len(topics):
        raise BagError(f'{path}: a topic is declared twice in {[t.name for t in topics]}')
    for spec in specs.values():
        message_definition(spec.msgtype)  # fail early on an unknown type
    writer = Writer(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
    try:
        writer.open()
    except WriterError as exc:
        raise BagError(f'{path}: {exc}') from None
    try:
        connections = {
            name: writer.add_connection(name, spec.msgtype, typestore=store,
                                        offered_qos_profiles=list(spec.offered_qos_profiles))
            for name, spec in specs.items()}
        for topic, log_time_ns, message in records:
            if topic not in connections:
                raise BagError(f'{path}: record on topic {topic!r}, which is not declared '
                               f'(declared: {sorted(connections)})')
            stamp = _check_time_ns(log_time_ns, 'log time')
            writer.write(connections[topic], stamp, _as_bytes(specs[topic].msgtype, message))
        writer.close()
    except BaseException:
        # A half-written bag is of no use: leave nothing behind.
        writer.abort()
        shutil.rmtree(path, ignore_errors=True)
        raise
    return bag_info(path, allow_empty=True)


def _check_time_ns(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise BagError(f'{what} must be integer nanoseconds, got {value!r}')
    if value < 0:
        raise BagError(f'{what} must be >= 0 ns, got {value}')
    return int(value)


@dataclass
class _Channel:
    spec: TopicSpec
    channel_id: int
    type_hash: str
    count: int = 0


class BagWriter:
    """Streaming writer of a rosbag2 MCAP bag with bounded loss on a hard kill.

    Messages are collected in an MCAP chunk; the chunk is closed and written to the file
    (flushed to the operating system) when it exceeds ``chunk_size_bytes``, and at least
    every ``max_chunk_duration_s`` of wall time: on any :meth:`write` that finds the last
    flush older than that, and on :meth:`flush_if_due`, which a recorder calls from a timer.
    So a process killed with SIGKILL leaves a file whose complete chunks hold every
    message but those of the last ``max_chunk_duration_s``. :meth:`close` writes the
    summary (statistics, chunk indexes), the ``rosbag2`` metadata record and
    ``metadata.yaml``.

    Parameters
    ----------
    path : path-like
        Bag directory to create; the file is ``<dir>/<dirname>_0.mcap`` as rosbag2 names it.
    max_chunk_duration_s : float
        Longest wall time a message stays in memory before it is written (s), > 0.
    chunk_size_bytes : int
        Chunk size that closes a chunk early (bytes), ≥ 1024.
    compression : {'none', 'lz4'}
        Chunk compression.
    overwrite : bool
        Replace an existing bag directory (only one made of bag files).
    monotonic : callable
        Clock for the flush deadline (s); ``time.monotonic`` unless testing.

    Raises
    ------
    BagError
        Bad settings, or an existing output without ``overwrite``.
    """

    def __init__(self, path, *, max_chunk_duration_s: float = 1.0,
                 chunk_size_bytes: int = 1 << 20, compression: str = 'none',
                 overwrite: bool = False, monotonic: Callable[[], float] = time.monotonic):
        if not (isinstance(max_chunk_duration_s, (int, float))
                and math.isfinite(max_chunk_duration_s) and max_chunk_duration_s > 0):
            raise BagError(f'max_chunk_duration_s must be a finite number > 0, got '
                           f'{max_chunk_duration_s!r}')
        if isinstance(chunk_size_bytes, bool) or not isinstance(chunk_size_bytes, int) \
                or chunk_size_bytes < 1024:
            raise BagError(f'chunk_size_bytes must be an integer >= 1024, got '
                           f'{chunk_size_bytes!r}')
        if compression not in COMPRESSIONS:
            raise BagError(f'compression must be one of {sorted(COMPRESSIONS)}, got '
                           f'{compression!r}')
        self.path = Path(path)
        _prepare_output(self.path, overwrite)
        self.max_chunk_duration_s = float(max_chunk_duration_s)
        self.compression = compression
        self._monotonic = monotonic
        self.path.mkdir(parents=True)
        self.file = self.path / f'{self.path.name}_0.mcap'
        self._stream = open(self.file, 'wb')
        self._writer = McapStreamWriter(self._stream, chunk_size=chunk_size_bytes,
                                        compression=COMPRESSIONS[compression])
        self._writer.start(profile='ros2', library='rwbike BagWriter (mcap python)')
        self._stream.flush()  # the file is an MCAP prefix from the start
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._pending = 0
        self._last_flush = monotonic()
        self._closed = False
        self.flush_count = 0

    # -- topics and messages

    def add_topic(self, name: str, msgtype: str, offered_qos_profiles: Sequence[Qos] = ()
                  ) -> None:
        """Declare a topic (once); its schema is the ROS 2 Jazzy definition of ``msgtype``.

        Raises
        ------
        BagError
            Topic declared before, or a type that ROS 2 Jazzy does not define.
        """
        self._check_open()
        spec = TopicSpec(name, msgtype, tuple(offered_qos_profiles))
        if name in self._channels:
            raise BagError(f'{self.file}: topic {name!r} is declared already')
        msgdef, type_hash = message_definition(msgtype)
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding='ros2msg', data=msgdef.encode())
        metadata = {'offered_qos_profiles': _qos_yaml(spec.offered_qos_profiles),
                    'topic_type_hash': type_hash}
        channel_id = self._writer.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schemas[msgtype],
            metadata=metadata)
        self._channels[name] = _Channel(spec, channel_id, type_hash)

    def has_topic(self, name: str) -> bool:
        """Whether ``name`` is declared."""
        return name in self._channels

    def write(self, topic: str, log_time_ns: int, data, publish_time_ns: int | None = None
              ) -> None:
        """Append one serialized (CDR) message.

        Parameters
        ----------
        topic : str
            A declared topic.
        log_time_ns : int
            When the message was received (ns) — the bag's time axis.
        data : bytes-like
            The CDR bytes, written as they are.
        publish_time_ns : int, optional
            When it was published (ns); the log time if unknown.
        """
        self._check_open()
        try:
            channel = self._channels[topic]
        except KeyError:
            raise BagError(f'{self.file}: topic {topic!r} is not declared') from None
        log_ns = _check_time_ns(log_time_ns, 'log time')
        pub_ns = log_ns if publish_time_ns is None else _check_time_ns(publish_time_ns,
                                                                      'publish time')
        self._writer.add_message(channel_id=channel.channel_id, log_time=log_ns,
                                 data=bytes(data), publish_time=pub_ns,
                                 sequence=channel.count & 0xFFFFFFFF)
        channel.count += 1
        self._first_ns = log_ns if self._first_ns is None else min(self._first_ns, log_ns)
        self._last_ns = log_ns if self._last_ns is None else max(self._last_ns, log_ns)
        self._pending += 1
        self.flush_if_due()

    # -- flushing

    def flush(self) -> None:
        """Close the current chunk and hand everything written so far to the OS."""
        self._check_open()
        self._writer.flush()
        self._pending = 0
        self._last_flush = self._monotonic()
        self.flush_count += 1

    def flush_if_due(self) -> bool:
        """Flush if messages have waited ``max_chunk_duration_s`` or more; True if it did."""
        if self._closed or not self._pending:
            return False
        if self._monotonic() - self._last_flush < self.max_chunk_duration_s:
            return False
        self.flush()
        return True

    # -- state

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(c.count for c in self._channels.values())

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {name: c.count for name, c in self._channels.items()}

    @property
    def pending(self) -> int:
        """Messages not yet flushed to the file."""
        return self._pending

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'{self.file} is closed')

    # -- closing

    def _metadata(self) -> dict:
        start = self._first_ns or 0
        duration = 0 if self._first_ns is None else self._last_ns - self._first_ns
        count = self.message_count
        return {
            'version': BAG_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': c.spec.name,
                    'type': c.spec.msgtype,
                    'serialization_format': 'cdr',
                    'offered_qos_profiles': [qos_to_dict(q)
                                             for q in c.spec.offered_qos_profiles],
                    'type_description_hash': c.type_hash},
                 'message_count': c.count}
                for c in self._channels.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file.name],
            'files': [{'path': self.file.name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': count}],
            'custom_data': {},
            'ros_distro': ROS_DISTRO,
        }

    def close(self) -> dict[str, int]:
        """Finish the MCAP file (summary, indexes) and write ``metadata.yaml``.

        Returns
        -------
        dict
            Messages written per topic.
        """
        if self._closed:
            return self.counts
        info = self._metadata()
        self._writer.add_metadata('rosbag2', {
            'serialized_metadata': yaml.safe_dump(info, sort_keys=False),
            'ROS_DISTRO': ROS_DISTRO})
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._closed = True
        text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(text, encoding='utf-8')
        tmp.replace(self.path / 'metadata.yaml')
        return self.counts

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close()
        return False


# --- reading and validation --------------------------------------------------------------------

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
    meta_path = bag_dir / 'metadata.yaml'
    if not meta_path.exists():
        if any(bag_dir.glob('*.mcap')):
            raise BagError(f'{bag_dir} has an .mcap file but no metadata.yaml: the recording '
                           f'was not closed (killed?); `rwbike bag recover` can rebuild it')
        raise BagError(f'{bag_dir} is not a rosbag2 bag: it has no metadata.yaml and no '
                       f'.mcap file')
    try:
        doc = yaml.safe_load(meta_path.read_text(encoding='utf-8'))
        meta = doc['rosbag2_bagfile_information']
        files = [bag_dir / Path(p).name for p in meta['relative_file_paths']]
        storage = meta['storage_identifier']
        topics = meta['topics_with_message_count']
        counts = {t['topic_metadata']['name']: int(t['message_count']) for t in topics}
    except yaml.YAMLError as exc:
        raise BagError(f'{meta_path} is not valid YAML: {exc}') from None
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


# --- message builders for offline bags (rosbags types, no rclpy) -------------------------------

def _time(t_ns: int):
    t_ns = _check_time_ns(t_ns, 'stamp')
    return jazzy_typestore().types['builtin_interfaces/msg/Time'](
        sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def _header(stamp_ns: int, frame_id: str = ''):
    return jazzy_typestore().types['std_msgs/msg/Header'](stamp=_time(stamp_ns),
                                                          frame_id=frame_id)


def joint_state_cdr(stamp_ns: int, names: Sequence[str], position: Sequence[float],
                    velocity: Sequence[float], frame_id: str = '') -> bytes:
    """A ``sensor_msgs/JointState`` (stamp in ns, rad and rad/s) as CDR bytes."""
    if not len(names) == len(position) == len(velocity):
        raise BagError(f'joint state needs as many positions and velocities as names, got '
                       f'{len(names)}, {len(position)}, {len(velocity)}')
    msg = jazzy_typestore().types[JOINT_STATE](
        header=_header(stamp_ns, frame_id), name=[str(n) for n in names],
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64), effort=np.zeros(0, dtype=np.float64))
    return _as_bytes(JOINT_STATE, msg)


def float64_cdr(value: float) -> bytes:
    """A ``std_msgs/Float64`` as CDR bytes."""
    return _as_bytes(FLOAT64, jazzy_typestore().types[FLOAT64](data=float(value)))


def clock_cdr(t_ns: int) -> bytes:
    """A ``rosgraph_msgs/Clock`` (time in ns) as CDR bytes."""
    return _as_bytes(CLOCK, jazzy_typestore().types[CLOCK](clock=_time(t_ns)))


@dataclass(frozen=True)
class StatusSpec:
    """One ``diagnostic_msgs/DiagnosticStatus`` for :func:`diagnostics_cdr`."""

    name: str
    level: int = 0
    message: str = ''
    hardware_id: str = ''
    values: Mapping[str, str] = field(default_factory=dict)


def diagnostics_cdr(stamp_ns: int, statuses: Sequence[StatusSpec]) -> bytes:
    """A ``diagnostic_msgs/DiagnosticArray`` as CDR bytes."""
    types = jazzy_typestore().types
    status_cls = types['diagnostic_msgs/msg/DiagnosticStatus']
    kv_cls = types['diagnostic_msgs/msg/KeyValue']
    status = [status_cls(level=int(s.level), name=s.name, message=s.message,
                         hardware_id=s.hardware_id,
                         values=[kv_cls(key=str(k), value=str(v)) for k, v in s.values.items()])
              for s in statuses]
    return _as_bytes(DIAGNOSTIC_ARRAY, types[DIAGNOSTIC_ARRAY](header=_header(stamp_ns),
                                                               status=status))


def imu_cdr(stamp_ns: int, orientation_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
            angular_velocity: Sequence[float] = (0.0, 0.0, 0.0),
            linear_acceleration: Sequence[float] = (0.0, 0.0, 9.81),
            frame_id: str = 'imu_link') -> bytes:
    """A ``sensor_msgs/Imu`` as CDR bytes (covariances zero)."""
    types = jazzy_typestore().types
    quat = types['geometry_msgs/msg/Quaternion'](*[float(v) for v in orientation_xyzw])
    vec = types['geometry_msgs/msg/Vector3']
    msg = types[IMU](header=_header(stamp_ns, frame_id), orientation=quat,
                     orientation_covariance=np.zeros(9),
                     angular_velocity=vec(*[float(v) for v in angular_velocity]),
                     angular_velocity_covariance=np.zeros(9),
                     linear_acceleration=vec(*[float(v) for v in linear_acceleration]),
                     linear_acceleration_covariance=np.zeros(9))
    return _as_bytes(IMU, msg)


# --- a run as time series ----------------------------------------------------------------------

@dataclass(frozen=True)
class RunTopics:
    """Names a run's analysis needs (pass :mod:`rwbike_msgs_py.contract`'s).

    Topic names may be relative (``'state/true'``, resolved with :func:`resolve_topic`) or
    absolute. ``tilt_joint`` and ``wheel_joint`` are the joint names of the state messages;
    ``diag_key_strategy`` / ``diag_key_fault`` the keys of the controller's diagnostics;
    ``diag_key_released_at`` the key of the plant's diagnostics that holds when it let go of
    the held bike (exact decimal seconds; '' or no key: the start is the first sample).
    """

    true_state: str
    estimate: str
    wheel: str
    voltage: str
    diagnostics: str
    clock: str
    tilt_joint: str
    wheel_joint: str
    diag_key_strategy: str
    diag_key_fault: str
    diag_key_released_at: str = ''


@dataclass(frozen=True)
class DiagnosticEvent:
    """One ``DiagnosticStatus`` of ``/diagnostics``: time (s from the run's start) and content."""

    t_s: float
    name: str
    level: int
    message: str
    values: dict


@dataclass(frozen=True)
class RunSeries:
    """A recorded run as arrays, all on one time axis: seconds since the run's start t_0.

    t_0 is when the plant let go of the held bike (its diagnostics' release time, see
    :class:`RunTopics`), or, in a bag without it (older bags, another plant), the first
    tilt sample. The tilt, wheel speed and voltage series start at t_0 — the held bike
    before it is not part of the run's criteria (``held_s`` says how long the bag has it);
    the diagnostics events are all kept (those before t_0 at negative times).

    Stamped messages (``JointState``, ``DiagnosticArray``) are placed at their header
    stamp. Unstamped ones (the ``Float64`` voltage) at the ``/clock`` time current when
    they were logged if the bag has ``/clock`` (what a node on sim time saw), else at their
    log time.

    Attributes
    ----------
    bag : str
    tilt_topic : str
        Where the tilt came from (``…/state/true`` or ``…/state/estimate``).
    t0_ns : int
        The origin (ns): the release, or the first tilt sample.
    t_tilt_s, tilt_rad : numpy.ndarray
        Tilt θ samples from t_0 on, strictly increasing times (duplicated stamps keep the
        first).
    t_wheel_s, wheel_speed_rad_s : numpy.ndarray
        Wheel speed φ̇ (from the tilt topic, else the encoder topic; empty if neither).
    t_voltage_s, voltage_v : numpy.ndarray
        Motor voltage commands (empty if the bag has none).
    diagnostics : tuple of DiagnosticEvent
        Every status of ``/diagnostics`` in time order.
    duplicate_stamps : int
        Tilt samples dropped because their stamp repeated an earlier one.
    t0_source : str
        ``'release'`` (the plant's diagnostics) or ``'first sample'``.
    first_ns : int
        Stamp of the first tilt sample in the bag (ns), held or not.
    held_s : float
        How much of the held bike the bag has before t_0 (s): ``t0 - first`` (0 without a
        release).
    """

    bag: str
    tilt_topic: str
    t0_ns: int
    t_tilt_s: np.ndarray
    tilt_rad: np.ndarray
    t_wheel_s: np.ndarray
    wheel_speed_rad_s: np.ndarray
    t_voltage_s: np.ndarray
    voltage_v: np.ndarray
    diagnostics: tuple
    duplicate_stamps: int = 0
    t0_source: str = 'first sample'
    first_ns: int = 0
    held_s: float = 0.0


def _stamp_ns(msg) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class _ClockMap:
    """Maps a log time to the ``/clock`` value current at that log time."""

    def __init__(self, log_ns: list[int], clock_ns: list[int]):
        order = np.argsort(np.asarray(log_ns, dtype=np.int64), kind='stable')
        self.log_ns = np.asarray(log_ns, dtype=np.int64)[order]
        self.clock_ns = np.asarray(clock_ns, dtype=np.int64)[order]

    def __call__(self, log_ns: int) -> int:
        if self.log_ns.size == 0:
            return log_ns
        i = int(np.searchsorted(self.log_ns, log_ns, side='right')) - 1
        return int(self.clock_ns[max(i, 0)])


def run_series(path, topics: RunTopics, source: str = 'auto',
               namespace: str | None = None) -> RunSeries:
    """Turn a recorded run into time series for analysis and plots.

    Parameters
    ----------
    path : path-like
        The bag.
    topics : RunTopics
        Topic names, joint names and diagnostics keys.
    source : {'auto', 'true', 'estimate'}
        Tilt from the simulated ground truth, from the controller's estimate, or ``auto``:
        the truth if the bag has it with messages, else the estimate.
    namespace : str, optional
        Namespace of the robot when the bag holds several.

    Returns
    -------
    RunSeries

    Raises
    ------
    BagError
        An invalid bag, no tilt topic with messages, state messages without the tilt
        joint, or a non-finite tilt.
    """
    if source not in ('auto', 'true', 'estimate'):
        raise BagError(f"source must be 'auto', 'true' or 'estimate', got {source!r}")
    info = bag_info(path)

    def find(name):
        return resolve_topic(info, name, namespace, required=False)

    true_t, est_t = find(topics.true_state), find(topics.estimate)
    if source == 'true' or (source == 'auto' and true_t and info.topics[true_t].message_count):
        tilt_topic = true_t
        wanted = topics.true_state
    else:
        tilt_topic = est_t
        wanted = topics.estimate if source == 'estimate' else (
            f'{topics.true_state} or {topics.estimate}')
    if tilt_topic is None:
        raise BagError(f'{info.path} has no topic {wanted!r} to take the tilt from '
                       f'(topics: {sorted(info.topics)})')
    if info.topics[tilt_topic].message_count == 0:
        raise BagError(f'{info.path}: topic {tilt_topic!r} has no messages')
    wheel_t, volt_t = find(topics.wheel), find(topics.voltage)
    diag_t, clock_t = find(topics.diagnostics), find(topics.clock)
    wanted_topics = [t for t in (tilt_topic, wheel_t, volt_t, diag_t, clock_t)
                     if t is not None and info.topics[t].message_count > 0]

    state: list[tuple[int, float, float | None]] = []
    wheel: list[tuple[int, float]] = []
    volt_log: list[tuple[int, float]] = []
    diag_raw: list[tuple[int | None, int, object]] = []
    clock_log: list[int] = []
    clock_val: list[int] = []
    for m in read_messages(info.path, wanted_topics, decode=True, info=info):
        msg = m.message
        if m.topic == tilt_topic:
            names = list(msg.name)
            if topics.tilt_joint not in names:
                raise BagError(f'{info.path}: a message on {tilt_topic!r} has no joint '
                               f'{topics.tilt_joint!r} (joints: {names})')
            i = names.index(topics.tilt_joint)
            tilt = float(msg.position[i])
            if not math.isfinite(tilt):
                raise BagError(f'{info.path}: tilt on {tilt_topic!r} at log time '
                               f'{m.log_time_ns} ns is not finite ({tilt})')
            speed = None
            if topics.wheel_joint in names:
                j = names.index(topics.wheel_joint)
                if j < len(msg.velocity):
                    speed = float(msg.velocity[j])
            state.append((_stamp_ns(msg) or m.log_time_ns, tilt, speed))
        elif m.topic == wheel_t:
            names = list(msg.name)
            if topics.wheel_joint in names:
                j = names.index(topics.wheel_joint)
                if j < len(msg.velocity):
                    wheel.append((_stamp_ns(msg) or m.log_time_ns, float(msg.velocity[j])))
        elif m.topic == volt_t:
            volt_log.append((m.log_time_ns, float(msg.data)))
        elif m.topic == diag_t:
            diag_raw.append((_stamp_ns(msg) or None, m.log_time_ns, msg))
        elif m.topic == clock_t:
            clock_log.append(m.log_time_ns)
            clock_val.append(int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec))

    unstamped = _ClockMap(clock_log, clock_val)
    state.sort(key=lambda s: s[0])
    stamps = np.array([s[0] for s in state], dtype=np.int64)
    keep = np.concatenate(([True], np.diff(stamps) > 0)) if stamps.size else np.zeros(0, bool)
    state = [s for s, k in zip(state, keep) if k]
    first = state[0][0]
    release = _release_ns(diag_raw, topics.diag_key_released_at)
    t0 = first if release is None else release
    state = [s for s in state if s[0] >= t0]
    if not state:
        raise BagError(f'{info.path}: no tilt sample on {tilt_topic!r} at or after the '
                       f'release of the bike at {release} ns')

    def rel(ns) -> np.ndarray:
        return (np.asarray(ns, dtype=np.int64) - t0) / 1e9

    speeds = [(s[0], s[2]) for s in state if s[2] is not None]
    if not speeds:
        speeds = sorted(w for w in wheel if w[0] >= t0)
    volt = sorted(((unstamped(log), v) for log, v in volt_log), key=lambda p: p[0])
    volt = [p for p in volt if p[0] >= t0]
    events = []
    for stamp, log, msg in diag_raw:
        when = stamp if stamp is not None else unstamped(log)
        for status in msg.status:
            events.append(DiagnosticEvent(
                float(rel(when)), str(status.name), int(status.level), str(status.message),
                {str(kv.key): str(kv.value) for kv in status.values}))
    events.sort(key=lambda e: e.t_s)
    return RunSeries(
        bag=str(info.path), tilt_topic=tilt_topic, t0_ns=int(t0),
        t_tilt_s=rel([s[0] for s in state]), tilt_rad=np.array([s[1] for s in state]),
        t_wheel_s=rel([s[0] for s in speeds]),
        wheel_speed_rad_s=np.array([s[1] for s in speeds], dtype=float),
        t_voltage_s=rel([p[0] for p in volt]),
        voltage_v=np.array([p[1] for p in volt], dtype=float),
        diagnostics=tuple(events), duplicate_stamps=int(np.size(keep) - np.count_nonzero(keep)),
        t0_source='first sample' if release is None else 'release', first_ns=int(first),
        held_s=max(0, t0 - first) / 1e9)


def _release_ns(diag_raw, key: str) -> int | None:
    """The first release time (ns) a status of ``/diagnostics`` reports under ``key``."""
    if not key:
        return None
    found = []
    for _, _, msg in diag_raw:
        for status in msg.status:
            for kv in status.values:
                if str(kv.key) == key and str(kv.value).strip():
                    try:
                        found.append(exact_s_to_ns(str(kv.value)))
                    except ValueError:
                        pass   # not a time: not a release
    return min(found) if found else None


# --- summaries of a run's series ---------------------------------------------------------------

def time_at_limit(t_s, voltage_v, voltage_limit_v: float, rel_tol: float = 1e-6) -> float:
    """Time the command spent at the voltage limit (s).

    Each command is held until the next one (zero-order hold); the last is held for the
    median command period. A command is at the limit when ``|V| ≥ (1 − rel_tol)·limit``.

    Raises
    ------
    BagError
        A limit that is not a finite number > 0, or unequal lengths.
    """
    if not (math.isfinite(voltage_limit_v) and voltage_limit_v > 0):
        raise BagError(f'voltage_limit_v must be a finite number > 0, got {voltage_limit_v}')
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(voltage_v, dtype=float)
    if t.shape != v.shape:
        raise BagError(f'times and voltages differ in length: {t.size} and {v.size}')
    if t.size == 0:
        return 0.0
    dt = np.diff(t)
    last = float(np.median(dt)) if dt.size else 0.0
    hold = np.append(dt, last)
    at = np.abs(v) >= (1.0 - rel_tol) * voltage_limit_v
    return float(np.sum(hold[at]))


def strategy_switches(events: Sequence[DiagnosticEvent], key: str) -> list[dict]:
    """Changes of the ``key`` value (the strategy) between consecutive statuses of a name.

    Returns
    -------
    list of dict
        ``{'t_s', 'name', 'from', 'to'}`` per switch, in time order.
    """
    last: dict[str, str] = {}
    switches = []
    for e in events:
        if key not in e.values:
            continue
        value = e.values[key]
        before = last.get(e.name)
        if before is not None and value != before:
            switches.append({'t_s': e.t_s, 'name': e.name, 'from': before, 'to': value})
        last[e.name] = value
    return switches


def fault_events(events: Sequence[DiagnosticEvent], key: str) -> list[dict]:
    """The faults reported under ``key``: each time a status's fault value changes to a
    fault (a value other than :data:`NO_FAULT_VALUES`).

    Returns
    -------
    list of dict
        ``{'t_s', 'name', 'fault', 'level', 'message'}`` per fault, in time order.
    """
    last: dict[str, str] = {}
    faults = []
    for e in events:
        if key not in e.values:
            continue
        value = e.values[key]
        if value.strip().lower() not in NO_FAULT_VALUES and value != last.get(e.name):
            faults.append({'t_s': e.t_s, 'name': e.name, 'fault': value, 'level': e.level,
                           'message': e.message})
        last[e.name] = value
    return faults


def strategies_seen(events: Sequence[DiagnosticEvent], key: str) -> list[str]:
    """The distinct ``key`` values (strategies) in order of first appearance."""
    seen: list[str] = []
    for e in events:
        value = e.values.get(key)
        if value is not None and value not in seen:
            seen.append(value)
    return seen


def write_trajectory_bag(path, topics: RunTopics, t_s, states, t_control_s=None,
                         voltages=None, *, start_time_ns: int = 1_000_000_000,
                         diagnostics: Sequence[tuple[float, Sequence[StatusSpec]]] = (),
                         qos: Qos | None = None, overwrite: bool = False) -> BagInfo:
    """Write a run given as arrays (e.g. an offline closed loop) as a bag on the contract.

    ``state/true`` gets one ``JointState`` per sample (tilt and wheel joints, position and
    velocity), the voltage topic one ``Float64`` per command, ``/diagnostics`` the given
    statuses, and ``/clock`` a tick at every state sample; all log times equal the sample
    times (as recorded on sim time). Topic names are taken from ``topics`` (relative names
    are placed in the root namespace).

    Parameters
    ----------
    path : path-like
        Bag directory to create.
    topics : RunTopics
    t_s : array_like, shape (M,)
        Sample times from the start of the run (s), ≥ 0.
    states : array_like, shape (M, 4)
        ``[tilt, tilt_rate, wheel_angle, wheel_speed]`` (rad, rad/s).
    t_control_s, voltages : array_like, shape (K,), optional
        Command times (s) and voltages (V).
    start_time_ns : int
        Time of ``t = 0`` (ns); 1 s by default, as the lockstep plant starts.
    diagnostics : sequence of (t_s, statuses)
        Diagnostic arrays to write.
    qos : Qos, optional
        Offered profile recorded for every topic (reliable, volatile, depth 10 if omitted).
    overwrite : bool

    Returns
    -------
    BagInfo
    """
    def absolute(name):
        return name if name.startswith('/') else '/' + name

    t = np.asarray(t_s, dtype=float).reshape(-1)
    x = np.asarray(states, dtype=float)
    if x.ndim != 2 or x.shape != (t.size, 4):
        raise BagError(f'states must have shape ({t.size}, 4) to match t_s, got {x.shape}')
    if t.size and (not np.all(np.isfinite(t)) or t.min() < 0):
        raise BagError('t_s must be finite and >= 0')
    tc = np.zeros(0) if t_control_s is None else np.asarray(t_control_s, dtype=float)
    vc = np.zeros(0) if voltages is None else np.asarray(voltages, dtype=float)
    if tc.shape != vc.shape:
        raise BagError(f't_control_s and voltages differ in length: {tc.size} and {vc.size}')
    profile = (qos or make_qos(),)
    names = {'state': absolute(topics.true_state), 'volt': absolute(topics.voltage),
             'diag': absolute(topics.diagnostics), 'clock': absolute(topics.clock)}
    specs = [TopicSpec(names['state'], JOINT_STATE, profile),
             TopicSpec(names['clock'], CLOCK, profile)]
    if vc.size:
        specs.append(TopicSpec(names['volt'], FLOAT64, profile))
    if diagnostics:
        specs.append(TopicSpec(names['diag'], DIAGNOSTIC_ARRAY, profile))

    def ns(seconds):
        return start_time_ns + int(round(float(seconds) * 1e9))

    records: list[tuple[int, int, str, bytes]] = []  # (time, order, topic, data)
    joints = (topics.tilt_joint, topics.wheel_joint)
    for i in range(t.size):
        stamp = ns(t[i])
        records.append((stamp, 0, names['state'],
                        joint_state_cdr(stamp, joints, (x[i, 0], x[i, 2]), (x[i, 1], x[i, 3]))))
        records.append((stamp, 1, names['clock'], clock_cdr(stamp)))
    for k in range(vc.size):
        records.append((ns(tc[k]), 2, names['volt'], float64_cdr(vc[k])))
    for when, statuses in diagnostics:
        records.append((ns(when), 3, names['diag'], diagnostics_cdr(ns(when), statuses)))
    records.sort(key=lambda r: (r[0], r[1]))
    return write_bag(path, specs, ((topic, stamp, data) for stamp, _, topic, data in records),
                     overwrite=overwrite)


__all__ = [
    'BagError', 'BagInfo', 'BagMessage', 'BagWriter', 'DiagnosticEvent', 'RunSeries',
    'RunTopics', 'StatusSpec', 'TopicInfo', 'TopicSpec', 'bag_info', 'clock_cdr',
    'diagnostics_cdr', 'fault_events', 'float64_cdr', 'imu_cdr', 'jazzy_typestore',
    'joint_state_cdr', 'make_qos', 'message_definition', 'playback_qos', 'qos_to_dict',
    'read_messages', 'readable_messages', 'resolve_topic', 'run_series', 'strategies_seen',
    'strategy_switches',
    'subscription_qos', 'time_at_limit', 'write_bag', 'write_trajectory_bag',
]
