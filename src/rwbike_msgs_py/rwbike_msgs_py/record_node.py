"""``ros2 run rwbike_msgs_py record``: record topics to an MCAP bag in rosbag2's layout.

    ros2 run rwbike_msgs_py record -o DIR [TOPIC ...] [--all] [--overwrite]
        [--max-chunk-duration S] [--discovery-interval S] [--use-sim-time]

The recorder subscribes with ``raw=True``: it writes the serialized bytes it receives, never
deserializing and serializing again. Each topic is subscribed with a QoS adapted to its
publishers (reliable / transient-local only if all of them are), and their offered profiles
go into ``metadata.yaml`` and the MCAP channel. Topics are discovered while it runs, so a
named topic not published yet, or (with ``--all``) any new topic, is recorded from its first
publisher on. The log time of a message is its receive time: the middleware's reception
stamp on the system clock, or the node's clock (``/clock``) with ``--use-sim-time``.

Ctrl-C and SIGTERM close the bag properly (summary, ``metadata.yaml``; exit 0). A hard kill
loses at most the last ``--max-chunk-duration`` seconds: the writer
(:class:`rwbike_msgs_py.bag.BagWriter`) flushes a chunk at least that often.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import math
import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.utilities import remove_ros_args
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from rwbike_msgs_py import bag, entry

#: History depth of the recorder's subscriptions: deep, so that a busy recorder queues.
SUBSCRIPTION_DEPTH = 1000
DEFAULT_NODE_NAME = 'rwbike_recorder'


# --- QoS between rclpy and the bag's representation -----------------------------------------

def _enum_by_name(enum, name: str, fallback):
    return enum.__members__.get(name, fallback)


def _qos_time(duration: Duration) -> QosTime:
    ns = int(duration.nanoseconds)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def qos_to_bag(profile: QoSProfile) -> Qos:
    """An rclpy ``QoSProfile`` (e.g. a publisher's, from the graph) as the bag's ``Qos``."""
    return Qos(
        _enum_by_name(QosHistory, profile.history.name, QosHistory.UNKNOWN),
        int(profile.depth),
        _enum_by_name(QosReliability, profile.reliability.name, QosReliability.UNKNOWN),
        _enum_by_name(QosDurability, profile.durability.name, QosDurability.UNKNOWN),
        _qos_time(profile.deadline), _qos_time(profile.lifespan),
        _enum_by_name(QosLiveliness, profile.liveliness.name, QosLiveliness.UNKNOWN),
        _qos_time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions))


def _finite_duration(t: QosTime) -> Duration | None:
    ns = t.sec * 1_000_000_000 + t.nsec
    return None if ns <= 0 or ns >= bag.INFINITE_NS else Duration(nanoseconds=ns)


def qos_from_bag(qos: Qos, default_depth: int = 10) -> QoSProfile:
    """The bag's ``Qos`` as an rclpy ``QoSProfile`` to create an endpoint with.

    Keep-all stays keep-all; anything else becomes keep-last with the recorded depth (or
    ``default_depth`` when unknown). Reliability and durability carry over (unknown becomes
    reliable / volatile); finite deadline, lifespan and lease duration carry over.
    """
    if qos.history == QosHistory.KEEP_ALL:
        profile = QoSProfile(history=HistoryPolicy.KEEP_ALL)
    else:
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                             depth=qos.depth if qos.depth > 0 else default_depth)
    profile.reliability = _enum_by_name(ReliabilityPolicy, qos.reliability.name,
                                        ReliabilityPolicy.RELIABLE)
    if profile.reliability in (ReliabilityPolicy.UNKNOWN, ReliabilityPolicy.SYSTEM_DEFAULT):
        profile.reliability = ReliabilityPolicy.RELIABLE
    profile.durability = _enum_by_name(DurabilityPolicy, qos.durability.name,
                                       DurabilityPolicy.VOLATILE)
    if profile.durability in (DurabilityPolicy.UNKNOWN, DurabilityPolicy.SYSTEM_DEFAULT):
        profile.durability = DurabilityPolicy.VOLATILE
    liveliness = _enum_by_name(LivelinessPolicy, qos.liveliness.name, None)
    if liveliness in (LivelinessPolicy.AUTOMATIC, LivelinessPolicy.MANUAL_BY_TOPIC):
        profile.liveliness = liveliness
    for attr in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        duration = _finite_duration(getattr(qos, attr))
        if duration is not None:
            setattr(profile, attr, duration)
    return profile


def message_class(msgtype: str):
    """The Python class of a ROS message type name such as ``'sensor_msgs/msg/Imu'``.

    Raises
    ------
    ValueError
        If the name is malformed or its package is not importable here.
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise ValueError(f'{msgtype!r} is not a message type name like "sensor_msgs/msg/Imu"')
    try:
        module = importlib.import_module(f'{parts[0]}.msg')
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f'message type {msgtype!r} is not installed for Python here') from None


def _is_hidden(topic: str) -> bool:
    return any(part.startswith('_') for part in topic.split('/') if part)


# --- the node --------------------------------------------------------------------------------

class Recorder(Node):
    """Subscribes (raw) to the wanted topics as they appear and writes them to a bag.

    Parameters
    ----------
    writer : rwbike_msgs_py.bag.BagWriter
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
    """

    def __init__(self, writer: bag.BagWriter, topics: list[str] | None,
                 discovery_interval_s: float = 0.5, include_hidden: bool = False,
                 use_sim_time: bool = False, node_name: str = DEFAULT_NODE_NAME):
        overrides = [Parameter('use_sim_time', Parameter.Type.BOOL, True)] if use_sim_time \
            else []
        super().__init__(node_name, parameter_overrides=overrides)
        self.writer = writer
        self.wanted = None if topics is None else {self.resolve_topic_name(t) for t in topics}
        self.include_hidden = include_hidden
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._bag_subs: dict[str, object] = {}
        self._sub_qos: dict[str, Qos] = {}
        self._skipped: dict[str, str] = {}
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        # Both timers run on the steady clock: on sim time they must not wait for /clock.
        self._discovery_timer = self.create_timer(discovery_interval_s, self.discover,
                                                  clock=steady)
        period = max(0.01, min(writer.max_chunk_duration_s, 1.0) / 2.0)
        self._flush_timer = self.create_timer(period, self.writer.flush_if_due, clock=steady)
        where = 'every topic' if self.wanted is None else ', '.join(sorted(self.wanted))
        self.get_logger().info(f'recording {where} to {writer.path}')
        self.discover()

    def _wants(self, topic: str) -> bool:
        if self.wanted is not None:
            return topic in self.wanted
        return self.include_hidden or not _is_hidden(topic)

    def _skip(self, topic: str, reason: str) -> None:
        if topic not in self._skipped:
            self._skipped[topic] = reason
            self.get_logger().warning(f'not recording {topic}: {reason}')

    def discover(self) -> None:
        """Subscribe to wanted topics that now have publishers; adapt QoS to new ones."""
        for topic, types in self.get_topic_names_and_types():
            if not self._wants(topic) or topic in self._skipped:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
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
            self._subscribe(topic, cls, bag.subscription_qos(offered, SUBSCRIPTION_DEPTH))
            self.get_logger().info(f'subscribed to {topic} ({msgtype}, '
                                   f'{self._sub_qos[topic].reliability.name.lower()}, '
                                   f'{self._sub_qos[topic].durability.name.lower()})')

    def _subscribe(self, topic: str, cls, qos: Qos) -> None:
        self._bag_subs[topic] = self.create_subscription(
            cls, topic, functools.partial(self._on_message, topic),
            qos_from_bag(qos, SUBSCRIPTION_DEPTH), raw=True)
        self._sub_qos[topic] = qos

    def _adapt(self, topic: str, offered: list) -> None:
        """Re-subscribe, weaker, if a new publisher would not match the subscription."""
        have = self._sub_qos[topic]
        need = bag.subscription_qos(offered, SUBSCRIPTION_DEPTH)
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

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        if self.use_sim_time:
            log_ns = self.get_clock().now().nanoseconds
        else:
            log_ns = info.get('received_timestamp') or time.time_ns()
        publish_ns = info.get('source_timestamp') or log_ns
        self.writer.write(topic, log_ns, data, publish_ns)

    def destroy_node(self) -> None:
        """Close the bag (``metadata.yaml``), log what it holds, destroy the node."""
        try:
            counts = self.writer.close()
            per_topic = ', '.join(f'{topic}: {n}' for topic, n in sorted(counts.items()))
            self.get_logger().info(f'wrote {sum(counts.values())} messages on {len(counts)} '
                                   f'topics to {self.writer.path} ({per_topic})')
        finally:
            super().destroy_node()

    @property
    def skipped(self) -> dict[str, str]:
        """Topics not recorded, with the reason."""
        return dict(self._skipped)


# --- command line ----------------------------------------------------------------------------

def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}')
    return value


def build_parser() -> argparse.ArgumentParser:
    """The recorder's command line."""
    parser = argparse.ArgumentParser(
        prog='ros2 run rwbike_msgs_py record',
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
    parser.add_argument('--max-chunk-duration', type=_positive_float, default=1.0,
                        metavar='S', help='write a chunk to the file at least every S '
                        'seconds: the most a hard kill loses (default: %(default)s)')
    parser.add_argument('--max-chunk-size', type=int, default=1 << 20, metavar='BYTES',
                        help='close a chunk once it is this big (default: %(default)s)')
    parser.add_argument('--compression', choices=sorted(bag.COMPRESSIONS), default='none',
                        help='chunk compression (default: %(default)s)')
    parser.add_argument('--discovery-interval', type=_positive_float, default=0.5,
                        metavar='S', help='how often to look for new topics and '
                        'publishers (default: %(default)s s)')
    parser.add_argument('--include-hidden', action='store_true',
                        help='with --all, also record hidden topics (a part starting with _)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='log times from /clock instead of the reception time')
    return parser


def open_recorder(args: argparse.Namespace) -> Recorder:
    """Create the bag ``args.output`` and the recorder writing it (:func:`build_parser`).

    Raises
    ------
    rwbike_msgs_py.bag.BagError
        If the bag cannot be created (it exists, it is not a bag, the disk refuses).
    """
    try:
        writer = bag.BagWriter(args.output, max_chunk_duration_s=args.max_chunk_duration,
                               chunk_size_bytes=args.max_chunk_size,
                               compression=args.compression, overwrite=args.overwrite)
    except OSError as exc:
        raise bag.BagError(str(exc)) from None
    try:
        return Recorder(writer, None if args.all else args.topics,
                        discovery_interval_s=args.discovery_interval,
                        include_hidden=args.include_hidden, use_sim_time=args.use_sim_time)
    except BaseException:
        writer.close()
        raise


def main(argv: list[str] | None = None) -> int:
    """``ros2 run rwbike_msgs_py record``: :func:`rwbike_msgs_py.entry.run_node`."""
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
