"""``ros2 run rwbike_bag play``: publish a bag's messages with their original timing.

    ros2 run rwbike_bag play BAG [--rate R] [--loop] [--topics T ...]
        [--start-offset S] [--clock [HZ]] [--wait-for-subscribers S [--min-subscribers N]]

Options and behaviour: docs/nodes.md ("player"); the timing is :mod:`rwbike_bag.playback`'s.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time

from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from rwbike_bag.endpoints import message_class, qos_from_bag
from rwbike_bag.errors import BagError
from rwbike_bag.playback import PlaybackSchedule
from rwbike_bag.qos import playback_qos
from rwbike_bag.reader import BagInfo, bag_info, read_messages, resolve_topic
from rwbike_msgs_py import contract, entry, shutdown
from rwbike_msgs_py.argtypes import nonnegative_float, positive_float, positive_int
from rwbike_msgs_py.contract import CLOCK_QOS, CLOCK_TOPIC
from rwbike_msgs_py.convert import ns_to_stamp

DEFAULT_CLOCK_HZ = 40.0
#: Longest single wait (s): how quickly the loop notices Ctrl-C and /clock deadlines.
MAX_WAIT_S = 0.05
#: How long the player waits at the end for reliable subscribers to acknowledge (s).
ACK_TIMEOUT_S = 2.0


class Player(Node):
    """Publishes the messages of a bag in log-time order at ``rate`` times their pace.

    Parameters
    ----------
    info : rwbike_bag.reader.BagInfo
        The (validated) bag.
    topics : list of str
        Fully qualified topics of the bag to play.
    rate : float
        Playback speed factor, > 0.
    start_offset_s : float
        Skip the first seconds of the bag (s), ≥ 0.
    clock_hz : float or None
        Publish ``/clock`` at this rate; ``None`` for no clock.
    """

    def __init__(self, info: BagInfo, topics: list[str], rate: float = 1.0,
                 start_offset_s: float = 0.0, clock_hz: float | None = None,
                 node_name: str = contract.PLAYER_NODE):
        super().__init__(node_name)
        self.info = info
        self.topics = list(topics)
        self.rate = float(rate)
        self.start_ns = info.start_time_ns + int(round(start_offset_s * 1e9))
        self.clock_hz = clock_hz
        self.schedule = PlaybackSchedule(self.start_ns, self.rate, clock_hz)
        self.published = 0
        self._bag_pubs = {}
        for topic in self.topics:
            meta = info.topics[topic]
            qos = qos_from_bag(playback_qos(meta.offered_qos_profiles))
            self._bag_pubs[topic] = self.create_publisher(message_class(meta.msgtype), topic,
                                                          qos)
        self._clock_pub = (self.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
                           if clock_hz else None)

    def wait_for_subscribers(self, executor, timeout_s: float, count: int = 1) -> bool:
        """Spin until every publisher has ``count`` subscribers, at most ``timeout_s``.

        Returns True if they came; otherwise warns (naming the topics) and returns False.
        """
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if all(p.get_subscription_count() >= count for p in self._bag_pubs.values()):
                return True
            if shutdown.stop_requested():
                raise ExternalShutdownException()
            executor.spin_once(timeout_sec=MAX_WAIT_S)
        short = [t for t, p in self._bag_pubs.items() if p.get_subscription_count() < count]
        self.get_logger().warning(f'fewer than {count} subscribers after {timeout_s:g} s on: '
                                  f'{short}')
        return False

    def _publish_clock(self, bag_ns: int) -> None:
        self._clock_pub.publish(Clock(clock=ns_to_stamp(max(0, bag_ns))))

    def play_once(self, executor) -> None:
        """Play the bag from the start offset to its end once, as :attr:`schedule` says."""
        schedule = self.schedule
        wall0 = time.monotonic()
        clock = self._clock_pub is not None
        next_clock = wall0 if clock else math.inf
        last_ns = self.start_ns
        for m in read_messages(self.info.path, self.topics, info=self.info,
                               start_time_ns=self.start_ns):
            due = wall0 + schedule.due_s(m.log_time_ns)
            while True:
                now = time.monotonic()
                if now >= next_clock:
                    self._publish_clock(schedule.clock_ns(now - wall0, m.log_time_ns))
                    next_clock = max(next_clock + schedule.clock_period_s, now)
                if now >= due:
                    break
                if shutdown.stop_requested() or not self.context.ok():
                    raise ExternalShutdownException()
                executor.spin_once(timeout_sec=max(0.0, min(due - now, next_clock - now,
                                                            MAX_WAIT_S)))
            if shutdown.stop_requested():
                raise ExternalShutdownException()
            self._bag_pubs[m.topic].publish(m.data)
            self.published += 1
            last_ns = m.log_time_ns
        if clock:
            self._publish_clock(last_ns)

    def wait_for_acks(self) -> None:
        """Give reliable subscribers the chance to receive the last messages."""
        for pub in self._bag_pubs.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))


def build_parser() -> argparse.ArgumentParser:
    """The player's command line."""
    parser = argparse.ArgumentParser(
        prog='ros2 run rwbike_bag play',
        description='Publish the messages of an MCAP bag with their original timing.')
    parser.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    parser.add_argument('-r', '--rate', type=positive_float, default=1.0, metavar='R',
                        help='playback speed factor (default: %(default)s)')
    parser.add_argument('-l', '--loop', action='store_true', help='play again and again')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='play only these topics (default: all)')
    parser.add_argument('--start-offset', type=nonnegative_float, default=0.0,
                        metavar='S', help='skip the first S seconds of the bag')
    parser.add_argument('--clock', type=positive_float, nargs='?', const=DEFAULT_CLOCK_HZ,
                        default=None, metavar='HZ',
                        help=f'publish /clock from the bag\'s time at HZ '
                             f'(default {DEFAULT_CLOCK_HZ:g} Hz when given without a value)')
    parser.add_argument('--wait-for-subscribers', type=nonnegative_float, default=0.0,
                        metavar='S', help='before playing, wait up to S seconds until every '
                        'topic has a subscriber (default: do not wait)')
    parser.add_argument('--min-subscribers', type=positive_int, default=1, metavar='N',
                        help='with --wait-for-subscribers, wait for N subscribers per topic '
                             '(default: %(default)s)')
    return parser


def _select_topics(info: BagInfo, wanted: list[str] | None, clock: bool) -> list[str]:
    if wanted:
        topics = [resolve_topic(info, t) for t in wanted]
    else:
        topics = [t for t, meta in info.topics.items() if meta.message_count > 0]
    if clock and CLOCK_TOPIC in topics:
        topics.remove(CLOCK_TOPIC)
    for t in topics:
        if info.topics[t].message_count == 0:
            raise BagError(f'{info.path}: topic {t!r} has no messages')
        message_class(info.topics[t].msgtype)
    if not topics:
        raise BagError(f'{info.path}: nothing to play')
    return topics


def open_player(args: argparse.Namespace) -> Player:
    """The player of ``args.bag`` (:func:`build_parser`), the bag checked first.

    Raises
    ------
    ValueError
        If the bag cannot be played as asked (``BagError``, unknown message types).
    """
    info = bag_info(args.bag)
    topics = _select_topics(info, args.topics, args.clock is not None)
    if args.start_offset * 1e9 > info.end_time_ns - info.start_time_ns:
        raise BagError(f'--start-offset {args.start_offset:g} s is beyond the end of '
                           f'{info.path} ({info.duration_s:.3f} s long)')
    return Player(info, topics, rate=args.rate, start_offset_s=args.start_offset,
                  clock_hz=args.clock)


def play(args: argparse.Namespace, node: Player, executor) -> None:
    """Wait for subscribers if asked, play (again and again with ``--loop``), wait for acks.

    A stop signal ends it between two messages (``ExternalShutdownException``).
    """
    if args.wait_for_subscribers > 0:
        node.wait_for_subscribers(executor, args.wait_for_subscribers, args.min_subscribers)
    node.get_logger().info(f'playing {node.info.path} at rate {node.rate:g}'
                           f'{" in a loop" if args.loop else ""}: {", ".join(node.topics)}')
    node.play_once(executor)
    while args.loop:
        node.play_once(executor)
    node.wait_for_acks()
    node.get_logger().info(f'published {node.published} messages from {node.info.path}')


def main(argv: list[str] | None = None) -> int:
    """``ros2 run rwbike_bag play``: :func:`rwbike_msgs_py.entry.run_node`."""
    argv = list(sys.argv if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    return entry.run_node(functools.partial(open_player, args), argv,
                          spin=functools.partial(play, args), prog='play')


if __name__ == '__main__':
    sys.exit(main())
