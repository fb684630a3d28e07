"""The rosbag2 layout of a bag directory: format constants and ``metadata.yaml``, built,
written and read in one place for the writers, the reader and recovery (docs/bags.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml

from rwbike_bag.errors import BagError

#: rosbag2 metadata format written here (ROS 2 Jazzy's).
BAG_VERSION = 9
#: What the bags claim as their distribution in ``metadata.yaml``.
ROS_DISTRO = 'jazzy'
MCAP_MAGIC = b'\x89MCAP0\r\n'
METADATA_FILE = 'metadata.yaml'
#: The top-level key of ``metadata.yaml``.
METADATA_KEY = 'rosbag2_bagfile_information'
#: The MCAP metadata record rosbag2 keeps a copy of its bag metadata in.
ROSBAG2_RECORD = 'rosbag2'
#: Files a bag directory may hold; ``--overwrite`` removes only directories made of these.
BAG_FILE_SUFFIXES = ('.mcap', '.yaml', '.yaml.tmp', '.mcap.damaged')


@dataclass(frozen=True)
class TopicEntry:
    """One topic of ``topics_with_message_count``.

    ``offered_qos_profiles`` are plain dicts as rosbag2 v9 writes them
    (:func:`rwbike_bag.qos.qos_to_dict`).
    """

    name: str
    msgtype: str
    offered_qos_profiles: Sequence[Mapping]
    type_hash: str
    message_count: int


@dataclass(frozen=True)
class FileEntry:
    """One storage file: its name in the bag directory, first and last log time (ns; None
    without messages) and message count."""

    path: str
    first_ns: int | None
    last_ns: int | None
    message_count: int


def _span(first_ns: int | None, last_ns: int | None) -> tuple[int, int]:
    """(starting time, duration) in ns as rosbag2 writes them (0, 0 without messages)."""
    if first_ns is None:
        return 0, 0
    return first_ns, last_ns - first_ns


def bag_metadata(topics: Sequence[TopicEntry], files: Sequence[FileEntry], *,
                 custom_data: Mapping[str, str] | None = None,
                 ros_distro: str = ROS_DISTRO) -> dict:
    """The content of ``metadata.yaml`` (under :data:`METADATA_KEY`), rosbag2 format 9.

    The bag's starting time and duration span all files; its message count is theirs.
    """
    firsts = [f.first_ns for f in files if f.first_ns is not None]
    lasts = [f.last_ns for f in files if f.last_ns is not None]
    start, duration = _span(min(firsts) if firsts else None, max(lasts) if lasts else None)
    file_entries = []
    for f in files:
        f_start, f_duration = _span(f.first_ns, f.last_ns)
        file_entries.append({'path': f.path,
                             'starting_time': {'nanoseconds_since_epoch': f_start},
                             'duration': {'nanoseconds': f_duration},
                             'message_count': int(f.message_count)})
    return {
        'version': BAG_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(int(f.message_count) for f in files),
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.msgtype,
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': list(t.offered_qos_profiles),
                                'type_description_hash': t.type_hash},
             'message_count': int(t.message_count)}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': file_entries,
        'custom_data': dict(custom_data or {}),
        'ros_distro': ros_distro,
    }


def metadata_text(info: Mapping) -> str:
    """``metadata.yaml`` as text."""
    return yaml.safe_dump({METADATA_KEY: dict(info)}, sort_keys=False)


def mcap_record(info: Mapping) -> dict[str, str]:
    """The ``rosbag2`` MCAP metadata record of a bag (:data:`ROSBAG2_RECORD`)."""
    return {'serialized_metadata': yaml.safe_dump(dict(info), sort_keys=False),
            'ROS_DISTRO': str(info['ros_distro'])}


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a ``.tmp`` file, so a reader never sees half."""
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text, encoding='utf-8')
    tmp.replace(path)


def write_metadata(bag_dir, info: Mapping) -> Path:
    """Write ``<bag_dir>/metadata.yaml`` atomically; its path."""
    path = Path(bag_dir) / METADATA_FILE
    write_text_atomic(path, metadata_text(info))
    return path


def read_metadata(bag_dir) -> dict:
    """The ``metadata.yaml`` mapping of a bag directory, as written.

    Raises
    ------
    BagError
        No ``metadata.yaml`` (naming whether an unclosed ``.mcap`` is there), text that is
        not YAML, or YAML without a :data:`METADATA_KEY` mapping.
    """
    bag_dir = Path(bag_dir)
    path = bag_dir / METADATA_FILE
    if not path.exists():
        if any(bag_dir.glob('*.mcap')):
            raise BagError(f'{bag_dir} has an .mcap file but no metadata.yaml: the recording '
                           f'was not closed (killed?); `rwbike bag recover` can rebuild it')
        raise BagError(f'{bag_dir} is not a rosbag2 bag: it has no metadata.yaml and no '
                       f'.mcap file')
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.YAMLError as exc:
        raise BagError(f'{path} is not valid YAML: {exc}') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f'{path} cannot be read: {exc}') from None
    info = doc.get(METADATA_KEY) if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{path} is not rosbag2 metadata (missing or bad '
                       f'{METADATA_KEY!r})')
    return info
