"""What a recorder received, lost and got out of order, per topic (:class:`RecordingStats`),
and the ``recorder_stats.yaml`` kept beside a bag; no rclpy (docs/bags.md, "What the
recorder lost").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from rwbike_bag.errors import BagError
from rwbike_bag.metadata import write_text_atomic

#: The file beside ``metadata.yaml`` that the recorder writes when it closes the bag.
RECORDER_STATS_FILE = 'recorder_stats.yaml'
#: Its top-level key and format version.
STATS_KEY = 'rwbike_recorder_stats'
STATS_VERSION = 1
#: Publication sequence numbers from here on mean "not known" (rmw's
#: RMW_MESSAGE_INFO_SEQUENCE_NUMBER_UNSUPPORTED is the largest uint64); 0 is never one.
_UNKNOWN_SEQUENCE = 2**63


@dataclass
class TopicStats:
    """Counts of one recorded topic.

    Attributes
    ----------
    recorded : int
        Messages received and written.
    lost_by_middleware : int
        Messages the middleware reported lost (rclpy's ``message_lost`` event).
    lost_in_sequence : int
        Messages missing between two recorded ones in the publisher's sequence numbers
        (counted while the topic has one publisher).
    out_of_order : int
        Messages published (source timestamp) before one recorded earlier on the topic.
    """

    recorded: int = 0
    lost_by_middleware: int = 0
    lost_in_sequence: int = 0
    out_of_order: int = 0
    _last_sequence: int | None = field(default=None, repr=False)
    _newest_source_ns: int | None = field(default=None, repr=False)

    @property
    def lost(self) -> int:
        """Messages lost, at least: the larger of the two counts (they see the same losses
        from two sides; docs/bags.md)."""
        return max(self.lost_by_middleware, self.lost_in_sequence)

    def as_dict(self) -> dict[str, int]:
        """The counts as plain data."""
        return {'recorded': self.recorded, 'lost': self.lost,
                'lost_by_middleware': self.lost_by_middleware,
                'lost_in_sequence': self.lost_in_sequence, 'out_of_order': self.out_of_order}


def _known(value) -> bool:
    return value is not None and 0 < int(value) < _UNKNOWN_SEQUENCE


class RecordingStats:
    """The per-topic counts of a recording, fed by the recorder's callbacks."""

    def __init__(self):
        self.topics: dict[str, TopicStats] = {}

    def topic(self, name: str) -> TopicStats:
        """The counts of ``name`` (created at zero)."""
        return self.topics.setdefault(name, TopicStats())

    def on_message(self, topic: str, *, sequence: int | None = None,
                   source_ns: int | None = None, single_publisher: bool = False) -> None:
        """Count one recorded message.

        Parameters
        ----------
        topic : str
        sequence : int, optional
            Its publication sequence number (rmw message info); ``None``, 0 or rmw's
            "unsupported" value when not known.
        source_ns : int, optional
            When it was published (ns, the publisher's clock); ``None`` or 0 when not known.
        single_publisher : bool
            Whether the topic had exactly one publisher when it was taken: only then are the
            sequence numbers one numbering, in which a gap is a lost message.
        """
        t = self.topic(topic)
        t.recorded += 1
        late = False
        if _known(source_ns):
            source_ns = int(source_ns)
            late = t._newest_source_ns is not None and source_ns < t._newest_source_ns
            if late:
                t.out_of_order += 1
            else:
                t._newest_source_ns = source_ns
        if not (single_publisher and _known(sequence)):
            t._last_sequence = None   # several numberings interleave: no gap is known
            return
        sequence = int(sequence)
        last = t._last_sequence
        if last is None:
            t._last_sequence = sequence
        elif sequence > last:
            t.lost_in_sequence += sequence - last - 1
            t._last_sequence = sequence
        elif sequence < last and late:
            # A late message of this numbering: one counted missing has come after all.
            t.lost_in_sequence = max(0, t.lost_in_sequence - 1)
        else:
            t._last_sequence = sequence   # a new publisher, numbering from its own start

    def on_lost(self, topic: str, count: int) -> None:
        """Count ``count`` messages the middleware reported lost on ``topic``."""
        if count > 0:
            self.topic(topic).lost_by_middleware += int(count)

    @property
    def recorded(self) -> int:
        """Messages recorded, over all topics."""
        return sum(t.recorded for t in self.topics.values())

    @property
    def lost(self) -> int:
        """Messages lost (at least), over all topics."""
        return sum(t.lost for t in self.topics.values())

    @property
    def out_of_order(self) -> int:
        """Messages out of order, over all topics."""
        return sum(t.out_of_order for t in self.topics.values())

    def as_dict(self, **about: str) -> dict:
        """Totals and per-topic counts as plain data, with ``about`` (e.g. the node name)."""
        return {'version': STATS_VERSION, **about, 'recorded': self.recorded,
                'lost': self.lost, 'out_of_order': self.out_of_order,
                'topics': {name: t.as_dict() for name, t in sorted(self.topics.items())}}


def write_stats(bag_dir, stats: RecordingStats, **about: str) -> Path:
    """Write ``<bag_dir>/recorder_stats.yaml`` atomically; its path."""
    path = Path(bag_dir) / RECORDER_STATS_FILE
    write_text_atomic(path, yaml.safe_dump({STATS_KEY: stats.as_dict(**about)},
                                           sort_keys=False))
    return path


def read_stats(bag_dir) -> dict | None:
    """The ``recorder_stats.yaml`` of a bag directory (:meth:`RecordingStats.as_dict`), or
    None when it has none (a bag not written by the recorder, or one killed before it closed).

    Raises
    ------
    BagError
        A file that is not the recorder's statistics.
    """
    path = Path(bag_dir) / RECORDER_STATS_FILE
    if not path.exists():
        return None
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (yaml.YAMLError, OSError, UnicodeDecodeError) as exc:
        raise BagError(f'{path} cannot be read as YAML: {exc}') from None
    stats = doc.get(STATS_KEY) if isinstance(doc, Mapping) else None
    if not isinstance(stats, Mapping) or not isinstance(stats.get('topics'), Mapping):
        raise BagError(f'{path} is not a recorder\'s statistics (no {STATS_KEY!r} with '
                       f'topics)')
    return dict(stats)
