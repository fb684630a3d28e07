"""``ros2 run rwbike_bag record``: record topics to an MCAP bag in rosbag2's layout, say on
``~/ready`` when every topic asked for is recorded, and count what was lost.

    ros2 run rwbike_bag record -o DIR [TOPIC ...] [--all] [--overwrite] [--queue-depth N]

Every option, ``~/ready``, the ``/diagnostics`` and ``recorder_stats.yaml``: docs/nodes.md
("recorder"); the bag layout and the loss counts: docs/bags.md.
"""

from __future__ import annotations

import argparse
import collections
import functools
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rclpy.utilities import remove_ros_args
from rosbags.interfaces import Qos, QosDurability, QosReliability
from std_msgs.msg import Bool

from rwbike_bag.endpoints import message_class, qos_from_bag, qos_to_bag
from rwbike_bag.errors import BagError
from rwbike_bag.qos import subscription_qos
from rwbike_bag.stats import RECORDER_STATS_FILE, RecordingStats, write_stats
from rwbike_bag.writer import COMPRESSIONS, BagWriter
from rwbike_msgs_py import contract, entry
from rwbike_msgs_py.argtypes import nonnegative_float, positive_float, positive_int
from rwbike_msgs_py.convert import diagnostic_status

#: History depth of the recorder's subscriptions: deep, so that a busy recorder queues.
SUBSCRIPTION_DEPTH = 1000
DEFAULT_DIAGNOSTICS_PERIOD_S = 1.0
#: How many of its own latest reports the recorder recognises (and leaves out of the bag).
OWN_REPORTS = 256


def _is_hidden(topic: str) -> bool:
    return any(part.startswith('_') for part in topic.split('/') if part)


class Recorder(Node):
    """Subscribes (raw) to the wanted topics as they appear and writes them to a bag.

    Parameters
    ----------
    writer : rwbike_bag.writer.BagWriter
        The open bag.
    topics : list of str or None
        Topics to record (relative names are resolved in the node's namespace); ``None``
        records every topic (``--all``).
    discovery_interval_s : float
        How often the graph is searched for new topics and publishers (s).
    include_hidden : bool
        With ``--all``, also topics with a component starting with ``_``.
    use_sim_time : bool
        Log times from the node's clock on ``/clock`` instead of reception stamps.
    node_name : str
    queue_depth : int
        History depth of each subscription (messages a busy recorder can queue), ≥ 1.
    diagnostics_period_s : float
        Period of the ``/diagnostics`` report (s); 0 reports only on changes.
    """

    def __init__(self, writer: BagWriter, topics: list[str] | None,
                 discovery_interval_s: float = 0.5, include_hidden: bool = False,
                 use_sim_time: bool = False, node_name: str = contract.RECORDER_NODE,
                 queue_depth: int = SUBSCRIPTION_DEPTH,
                 diagnostics_period_s: float = DEFAULT_DIAGNOSTICS_PERIOD_S):
        overrides = [Parameter('use_sim_time', Parameter.Type.BOOL, True)] if use_sim_time \
            else []
        super().__init__(node_name, parameter_overrides=overrides)
        self.writer = writer
        self.wanted = None if topics is None else {self.resolve_topic_name(t) for t in topics}
        self.include_hidden = include_hidden
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self.queue_depth = int(queue_depth)
        self.stats = RecordingStats()
        self.ready = False
        self._bag_subs: dict[str, object] = {}
        self._sub_qos: dict[str, Qos] = {}
        self._skipped: dict[str, str] = {}
        self._own: dict[str, int] = {}   # topic -> this node's own publishers on it
        self._events = True
        # What ready waits for: the named topics; with --all, those of the first timed pass.
        self._awaited: set[str] | None = None if self.wanted is None else set(self.wanted)
        self._ready_pub = self.create_publisher(Bool, f'~/{contract.RECORDER_READY_SUFFIX}',
                                                contract.READY_QOS)
        self._ready_topic = self._ready_pub.topic_name
        self._diag_topic = self.resolve_topic_name(contract.DIAGNOSTICS_TOPIC)
        # Its own reports are about the bag, not part of it: the serialized reports it sent
        # last, to recognise them (byte for byte) when they come back on /diagnostics.
        self._own_reports: collections.deque[bytes] = collections.deque(maxlen=OWN_REPORTS)
        self._ready_pub.publish(Bool(data=False))
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                               contract.DIAGNOSTICS_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Every timer runs on the steady clock: on sim time they must not wait for /clock.
        self._discovery_timer = self.create_timer(discovery_interval_s, self._discovery_pass,
                                                  clock=steady)
        period = max(0.01, min(writer.max_chunk_duration_s, 1.0) / 2.0)
        self._flush_timer = self.create_timer(period, self.writer.flush_if_due, clock=steady)
        if diagnostics_period_s > 0:
            self._diag_timer = self.create_timer(diagnostics_period_s,
                                                 self.publish_diagnostics, clock=steady)
        where = 'every topic' if self.wanted is None else ', '.join(sorted(self.wanted))
        self.get_logger().info(f'recording {where} to {writer.path}')
        self.discover()
        self._update_ready()

    # -- topics

    def _wants(self, topic: str) -> bool:
        if self.wanted is not None:
            return topic in self.wanted
        if topic == self._ready_topic:
            return False
        return self.include_hidden or not _is_hidden(topic)

    def _skip(self, topic: str, reason: str) -> None:
        if topic not in self._skipped:
            self._skipped[topic] = reason
            self.get_logger().warning(f'not recording {topic}: {reason}')

    def _discovery_pass(self) -> None:
        self.discover()
        if self._awaited is None:
            self._awaited = set(self._bag_subs)
        self._update_ready()

    def discover(self) -> None:
        """Subscribe to wanted topics that now have publishers; adapt QoS to new ones.

        A topic is subscribed once a publisher other than this node's own is on the graph,
        so the new subscription knows that publisher from its start.
        """
        me = (self.get_name(), self.get_namespace())
        for topic, types in self.get_topic_names_and_types():
            if not self._wants(topic) or topic in self._skipped:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            self._own[topic] = sum((i.node_name, i.node_namespace) == me for i in infos)
            if len(infos) == self._own[topic]:
                continue
            offered = list(dict.fromkeys(qos_to_bag(i.qos_profile) for i in infos))
            if topic in self._bag_subs:
                self._adapt(topic, offered)
                continue
            if len(types) != 1:
                self._skip(topic, f'it has several types on the graph: {types}')
                continue
            msgtype = types[0]
            try:
                cls = message_class(msgtype)
                if not self.writer.has_topic(topic):
                    self.writer.add_topic(topic, msgtype, offered)
            except ValueError as exc:  # BagError is a ValueError
                self._skip(topic, str(exc))
                continue
            self._subscribe(topic, cls, subscription_qos(offered, self.queue_depth))
            self.stats.topic(topic)
            self.get_logger().info(f'subscribed to {topic} ({msgtype}, '
                                   f'{self._sub_qos[topic].reliability.name.lower()}, '
                                   f'{self._sub_qos[topic].durability.name.lower()})')
            self.publish_diagnostics()

    def _subscribe(self, topic: str, cls, qos: Qos) -> None:
        callback = functools.partial(self._on_message, topic)
        profile = qos_from_bag(qos, self.queue_depth)
        events = SubscriptionEventCallbacks(
            message_lost=functools.partial(self._on_lost, topic),
            matched=functools.partial(self._on_matched, topic)) if self._events else None
        try:
            sub = self.create_subscription(cls, topic, callback, profile, raw=True,
                                           event_callbacks=events)
        except UnsupportedEventTypeError:
            self._events = False
            self.get_logger().warning('the middleware reports no lost messages or matches: '
                                      'only gaps in sequence numbers are counted')
            sub = self.create_subscription(cls, topic, callback, profile, raw=True)
        self._bag_subs[topic] = sub
        self._sub_qos[topic] = qos

    def _adapt(self, topic: str, offered: list) -> None:
        """Re-subscribe, weaker, if a new publisher would not match the subscription."""
        have = self._sub_qos[topic]
        need = subscription_qos(offered, self.queue_depth)
        weaker = (
            (have.reliability == QosReliability.RELIABLE
             and need.reliability != QosReliability.RELIABLE)
            or (have.durability == QosDurability.TRANSIENT_LOCAL
                and need.durability != QosDurability.TRANSIENT_LOCAL))
        if not weaker:
            return
        old = self._bag_subs.pop(topic)
        cls = old.msg_type
        self.destroy_subscription(old)
        self._subscribe(topic, cls, need)
        self.get_logger().warning(
            f'{topic}: a new publisher offers {need.reliability.name.lower()}/'
            f'{need.durability.name.lower()}; re-subscribed with that QoS')

    def _matched_publishers(self, topic: str) -> int:
        """Publishers the subscription of ``topic`` has matched, not counting this node's."""
        sub = self._bag_subs.get(topic)
        return 0 if sub is None else max(0, sub.get_publisher_count() - self._own.get(topic, 0))

    def _update_ready(self) -> None:
        """Say ready once every awaited topic has a subscription matched with a publisher."""
        if self.ready or self._awaited is None:
            return
        if all(self._matched_publishers(t) > 0 for t in self._awaited):
            self.ready = True
            self._ready_pub.publish(Bool(data=True))
            self.get_logger().info(f'ready: recording {len(self._awaited)} topics')
            self.publish_diagnostics()

    # -- messages and middleware events

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        if topic == self._diag_topic and data in self._own_reports:
            return
        if self.use_sim_time:
            log_ns = self.get_clock().now().nanoseconds
        else:
            log_ns = info.get('received_timestamp') or time.time_ns()
        source_ns = info.get('source_timestamp')
        self.writer.write(topic, log_ns, data, source_ns or log_ns)
        self.stats.on_message(topic, sequence=info.get('publication_sequence_number'),
                              source_ns=source_ns,
                              single_publisher=self._matched_publishers(topic) == 1)

    def _on_lost(self, topic: str, event) -> None:
        self.stats.on_lost(topic, event.total_count_change)
        self.get_logger().warning(f'{topic}: the middleware lost {event.total_count_change} '
                                  f'messages ({event.total_count} in all)')

    def _on_matched(self, topic: str, event) -> None:
        self._update_ready()
        self.publish_diagnostics()

    # -- reports

    def publish_diagnostics(self) -> None:
        """Publish the recorder's status and one status per topic on ``/diagnostics``."""
        name = self.get_name()
        stats = self.stats
        level = 'WARN' if stats.lost else 'OK'
        message = (f'{stats.lost} messages lost' if stats.lost
                   else 'recording' if self.ready else 'waiting for topics')
        statuses = [diagnostic_status(f'{name}: recorder', '', level, message, {
            'ready': 'true' if self.ready else 'false', 'bag': str(self.writer.path),
            'topics': len(self._bag_subs), 'recorded': stats.recorded, 'lost': stats.lost,
            'out_of_order': stats.out_of_order, 'queue_depth': self.queue_depth})]
        for topic in sorted(set(self._awaited or ()) | set(stats.topics)):
            counts = stats.topic(topic)
            statuses.append(diagnostic_status(
                f'{name}: {topic}', '', 'WARN' if counts.lost else 'OK',
                f'{counts.lost} lost' if counts.lost else 'ok', {
                    'subscribed': 'true' if topic in self._bag_subs else 'false',
                    'publishers': self._matched_publishers(topic), **counts.as_dict()}))
        msg = DiagnosticArray(status=statuses)
        msg.header.stamp = self.get_clock().now().to_msg()
        data = serialize_message(msg)
        self._own_reports.append(data)
        self._diag_pub.publish(data)

    def destroy_node(self) -> None:
        """Close the bag, write ``recorder_stats.yaml``, log both, destroy the node."""
        try:
            if not self.writer.closed:
                self.publish_diagnostics()   # the final counts, for whoever still listens
                counts = self.writer.close()
                write_stats(self.writer.path, self.stats, node=self.get_fully_qualified_name())
                per_topic = ', '.join(f'{topic}: {n}' for topic, n in sorted(counts.items()))
                self.get_logger().info(
                    f'wrote {sum(counts.values())} messages on {len(counts)} topics to '
                    f'{self.writer.path} ({per_topic})')
                lost = ', '.join(f'{t}: {s.lost}' for t, s in sorted(self.stats.topics.items())
                                 if s.lost)
                self.get_logger().info(
                    f'lost {self.stats.lost} messages{f" ({lost})" if lost else ""}, '
                    f'{self.stats.out_of_order} out of order (in {RECORDER_STATS_FILE})')
        finally:
            super().destroy_node()

    @property
    def skipped(self) -> dict[str, str]:
        """Topics not recorded, with the reason."""
        return dict(self._skipped)


# --- command line ----------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    """The recorder's command line."""
    parser = argparse.ArgumentParser(
        prog='ros2 run rwbike_bag record',
        description='Record topics to an MCAP bag (rosbag2 layout, readable by ros2 bag, '
                    'rosbags, mcap, Foxglove).')
    parser.add_argument('topics', nargs='*', metavar='TOPIC',
                        help='topics to record (relative names are resolved in the '
                             'recorder\'s namespace); recorded from their first publisher on')
    parser.add_argument('-a', '--all', action='store_true',
                        help='record every topic, also those that appear later')
    parser.add_argument('-o', '--output', required=True, metavar='DIR',
                        help='bag directory to create')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace DIR if it is an existing bag')
    parser.add_argument('--max-chunk-duration', type=positive_float, default=1.0,
                        metavar='S', help='write a chunk to the file at least every S '
                        'seconds: the most a hard kill loses (default: %(default)s)')
    parser.add_argument('--max-chunk-size', type=int, default=1 << 20, metavar='BYTES',
                        help='close a chunk once it is this big (default: %(default)s)')
    parser.add_argument('--compression', choices=sorted(COMPRESSIONS), default='none',
                        help='chunk compression (default: %(default)s)')
    parser.add_argument('--discovery-interval', type=positive_float, default=0.5,
                        metavar='S', help='how often to look for new topics and '
                        'publishers (default: %(default)s s)')
    parser.add_argument('--queue-depth', type=positive_int, default=SUBSCRIPTION_DEPTH,
                        metavar='N', help='messages each subscription can queue while the '
                        'recorder is busy (default: %(default)s)')
    parser.add_argument('--diagnostics-period', type=nonnegative_float,
                        default=DEFAULT_DIAGNOSTICS_PERIOD_S, metavar='S',
                        help='report on /diagnostics every S seconds, and on every change '
                             '(0: on changes only; default: %(default)s)')
    parser.add_argument('--include-hidden', action='store_true',
                        help='with --all, also record hidden topics (a part starting with _)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='log times from /clock instead of the reception time')
    return parser


def open_recorder(args: argparse.Namespace) -> Recorder:
    """Create the bag ``args.output`` and the recorder writing it (:func:`build_parser`).

    Raises
    ------
    rwbike_bag.errors.BagError
        If the bag cannot be created (it exists, it is not a bag, the disk refuses).
    """
    try:
        writer = BagWriter(args.output, max_chunk_duration_s=args.max_chunk_duration,
                           chunk_size_bytes=args.max_chunk_size,
                           compression=args.compression, overwrite=args.overwrite)
    except OSError as exc:
        raise BagError(str(exc)) from None
    try:
        return Recorder(writer, None if args.all else args.topics,
                        discovery_interval_s=args.discovery_interval,
                        include_hidden=args.include_hidden, use_sim_time=args.use_sim_time,
                        queue_depth=args.queue_depth,
                        diagnostics_period_s=args.diagnostics_period)
    except BaseException:
        writer.close()
        raise


def main(argv: list[str] | None = None) -> int:
    """``ros2 run rwbike_bag record``: :func:`rwbike_msgs_py.entry.run_node`."""
    argv = list(sys.argv if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(remove_ros_args(argv)[1:])
    if not args.all and not args.topics:
        parser.error('name the topics to record, or pass --all')
    if args.all and args.topics:
        parser.error('pass either topics or --all, not both')
    return entry.run_node(functools.partial(open_recorder, args), argv, prog='record')


if __name__ == '__main__':
    sys.exit(main())
