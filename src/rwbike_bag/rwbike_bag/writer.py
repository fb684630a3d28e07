"""The two bag writers: :func:`write_bag` (a whole bag at once, rosbags) and
:class:`BagWriter` (streaming, bounded loss on a hard kill, the mcap library); both write
rosbag2 v9 MCAP bags with Jazzy definitions (docs/bags.md).
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType
from mcap.writer import Writer as McapStreamWriter
from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError

from rwbike_bag.cdr import check_time_ns, jazzy_typestore, message_definition, to_cdr
from rwbike_bag.errors import BagError
from rwbike_bag.metadata import (
    BAG_FILE_SUFFIXES,
    BAG_VERSION,
    ROS_DISTRO,
    ROSBAG2_RECORD,
    FileEntry,
    TopicEntry,
    bag_metadata,
    mcap_record,
    write_metadata,
)
from rwbike_bag.qos import qos_to_dict, qos_yaml
from rwbike_bag.reader import BagInfo, bag_info

COMPRESSIONS = {'none': CompressionType.NONE, 'lz4': CompressionType.LZ4}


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


def prepare_output(path: Path, overwrite: bool) -> None:
    """Refuse an existing output unless ``overwrite``; then remove only a bag's own files."""
    if not path.exists():
        return
    if not overwrite:
        raise BagError(f'{path} exists already; pass overwrite (--overwrite) to replace it')
    if not path.is_dir():
        raise BagError(f'{path} exists and is not a directory; not overwriting it')
    others = [p.name for p in path.iterdir()
              if not (p.is_file() and p.name.endswith(BAG_FILE_SUFFIXES))]
    if others:
        raise BagError(f'{path} holds files that are not part of a bag ({", ".join(others)}); '
                       f'not overwriting it')
    shutil.rmtree(path)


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
    prepare_output(path, overwrite)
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
            stamp = check_time_ns(log_time_ns, 'log time')
            writer.write(connections[topic], stamp, to_cdr(specs[topic].msgtype, message))
        writer.close()
    except BaseException:
        # A half-written bag is of no use: leave nothing behind.
        writer.abort()
        shutil.rmtree(path, ignore_errors=True)
        raise
    return bag_info(path, allow_empty=True)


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
    :meth:`close` writes the summary, the ``rosbag2`` metadata record and ``metadata.yaml``.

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
        prepare_output(self.path, overwrite)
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
        metadata = {'offered_qos_profiles': qos_yaml(spec.offered_qos_profiles),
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
        log_ns = check_time_ns(log_time_ns, 'log time')
        pub_ns = log_ns if publish_time_ns is None else check_time_ns(publish_time_ns,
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

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'{self.file} is closed')

    # -- closing

    def _metadata(self) -> dict:
        topics = [TopicEntry(c.spec.name, c.spec.msgtype,
                             [qos_to_dict(q) for q in c.spec.offered_qos_profiles],
                             c.type_hash, c.count)
                  for c in self._channels.values()]
        files = [FileEntry(self.file.name, self._first_ns, self._last_ns, self.message_count)]
        return bag_metadata(topics, files, ros_distro=ROS_DISTRO)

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
        self._writer.add_metadata(ROSBAG2_RECORD, mcap_record(info))
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._closed = True
        write_metadata(self.path, info)
        return self.counts

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close()
        return False

