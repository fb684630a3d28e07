"""Recovering a bag whose recorder was killed before it closed the file: :func:`recover_bag`
rewrites each damaged MCAP file complete and its ``metadata.yaml``, keeps the damaged
original, and reports what was kept and lost (docs/bags.md, "Recovery").
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Header
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from rwbike_bag.cdr import message_definition
from rwbike_bag.errors import BagError
from rwbike_bag.metadata import (
    METADATA_FILE,
    ROS_DISTRO,
    ROSBAG2_RECORD,
    FileEntry,
    TopicEntry,
    bag_metadata,
    mcap_record,
    metadata_text,
    read_metadata,
    write_metadata,
    write_text_atomic,
)
from rwbike_bag.qos import qos_list_from_yaml
from rwbike_bag.recover_scan import BagRecoveryError, McapScan, scan_mcap

#: Suffix of a damaged original kept next to its recovered file.
DAMAGED_SUFFIX = '.damaged'
_COMPRESSIONS = {'': CompressionType.NONE, 'lz4': CompressionType.LZ4,
                 'zstd': CompressionType.ZSTD}


# --- the bag and its files ----------------------------------------------------------------------

_SPLIT = re.compile(r'_(\d+)$')


def _split_index(path: Path) -> tuple[int, str]:
    m = _SPLIT.search(path.stem)
    return (int(m.group(1)) if m else -1, path.name)


def _looks_like_bag_dir(file: Path) -> bool:
    parent = file.parent
    if (parent / METADATA_FILE).exists():
        return True
    stem = file.stem
    return stem == parent.name or _SPLIT.sub('', stem) == parent.name


def _existing_metadata(bag_dir: Path) -> dict | None:
    """The bag's ``metadata.yaml`` mapping, or None: a missing or damaged one is rebuilt,
    not trusted."""
    if not (bag_dir / METADATA_FILE).exists():
        return None
    try:
        return read_metadata(bag_dir)
    except BagError:
        return None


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

def _type_hash(channel: Channel, msgtype: str, existing: Mapping[str, str]) -> str:
    if channel.metadata.get('topic_type_hash'):
        return channel.metadata['topic_type_hash']
    if existing.get(channel.topic):
        return existing[channel.topic]
    try:
        return message_definition(msgtype)[1]
    except BagError:
        return ''   # a type ROS 2 Jazzy does not define: no hash to give


def _bag_metadata(files: Sequence[tuple[Path, McapScan]], existing: dict | None) -> dict:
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
    topics: dict[str, dict] = {}
    file_entries = []
    for name, scan in files:
        counts = scan.topic_counts()
        for channel in scan.channels.values():
            schema = scan.schemas.get(channel.schema_id)
            msgtype = schema.name if schema is not None else old_types.get(channel.topic, '')
            topics.setdefault(channel.topic, {
                'name': channel.topic, 'msgtype': msgtype,
                'offered_qos_profiles': qos_list_from_yaml(
                    channel.metadata.get('offered_qos_profiles', '')),
                'type_hash': _type_hash(channel, msgtype, old_hashes), 'message_count': 0})
        for topic, n in counts.items():
            topics[topic]['message_count'] += n
        times = scan.message_times()
        file_entries.append(FileEntry(name.name, times[0] if times else None,
                                      times[1] if times else None, sum(counts.values())))
    return bag_metadata([TopicEntry(**t) for t in topics.values()], file_entries,
                        custom_data=old.get('custom_data') or {},
                        ros_distro=old.get('ros_distro') or ROS_DISTRO)


# --- writing -----------------------------------------------------------------------------------

def _write_mcap(scan: McapScan, target: Path, info: dict | None) -> None:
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
            if info is None or record.name != ROSBAG2_RECORD:
                writer.add_metadata(record.name, dict(record.metadata))
        if info is not None:
            writer.add_metadata(ROSBAG2_RECORD, mcap_record(info))
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())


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
    expected_meta = metadata_text(info) if info is not None else None
    meta_path = bag_dir / METADATA_FILE if bag_dir is not None else None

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
        write_text_atomic(meta_path, expected_meta)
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
    meta_path = write_metadata(out_dir, info)
    return RecoveryReport(source, out_dir, tuple(reports), meta_path, None, True)


def _file_report(path: Path, scan: McapScan, damaged: Path | None, rewritten: bool
                 ) -> FileRecovery:
    return FileRecovery(path=path, damaged=damaged, rewritten=rewritten,
                        complete_before=scan.complete, messages_per_topic=scan.topic_counts(),
                        chunks_kept=scan.chunks, lost=tuple(scan.lost),
                        orphan_messages=scan.orphans)
