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

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rclpy.task import Future
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from rwbike_bag.endpoints import message_class, qos_from_bag
from rwbike_bag.errors import BagError
from rwbike_bag.playback import PlaybackSchedule
from rwbike_bag.qos import playback_qos
from rwbike_bag.reader import BagInfo, bag_info, read_messages, resolve_topic
from rwbike_msgs_py import contract, entry
from rwbike_msgs_py.argtypes import nonnegative_float, positive_float, positive_int
from rwbike_msgs_py.contract import CLOCK_QOS, CLOCK_TOPIC
from rwbike_msgs_py.convert import ns_to_stamp

DEFAULT_CLOCK_HZ = 40.0
#: Longest the timer sleeps (s): how often the wait for subscribers looks again.
MAX_WAIT_S = 0.05
#: Most messages published in one timer callback, so a stop signal is seen between batches.
MAX_BATCH = 200
#: How long the player waits at the end for reliable subscribers to acknowledge (s).
ACK_TIMEOUT_S = 2.0


class Player(Node):
    """Publishes the messages of a bag in log-time order at ``rate`` times their pace.

    Driven by one steady-clock timer, re-armed for the next due message or ``/clock``
    instant, so the node is spun like any other (:func:`rwbike_msgs_py.entry.run_node`);
    its :attr:`finished` future completes after the last pass.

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
    loop : bool
        Play the bag again and again (until stopped).
    wait_for_subscribers_s : float
        Before playing, wait up to this long (s, wall clock) until every topic has
        ``min_subscribers`` subscribers; 0: do not wait.
    min_subscribers : int
        How many subscribers per topic that wait is for, ≥ 1.
    """

    def __init__(self, info: BagInfo, topics: list[str], rate: float = 1.0,
                 start_offset_s: float = 0.0, clock_hz: float | None = None,
                 loop: bool = False, wait_for_subscribers_s: float = 0.0,
                 min_subscribers: int = 1, node_name: str = contract.PLAYER_NODE):
        super().__init__(node_name)
        self.info = info
        self.topics = list(topics)
        self.rate = float(rate)
        self.loop = bool(loop)
        self.start_ns = info.start_time_ns + int(round(start_offset_s * 1e9))
        self.clock_hz = clock_hz
        self.schedule = PlaybackSchedule(self.start_ns, self.rate, clock_hz)
        self.published = 0
        #: Completes (True) once the last pass has been published and acknowledged.
        self.finished = Future()
        self._min_subscribers = int(min_subscribers)
        self._bag_pubs = {}
        for topic in self.topics:
            meta = info.topics[topic]
            qos = qos_from_bag(playback_qos(meta.offered_qos_profiles))
            self._bag_pubs[topic] = self.create_publisher(message_class(meta.msgtype), topic,
                                                          qos)
        self._clock_pub = (self.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
                           if clock_hz else None)
        self._messages = None            # the pass's message iterator
        self._next = None                # the next message to publish (read ahead)
        self._wall0 = self._next_clock = 0.0
        self._last_ns = self.start_ns
        self._wait_until = (time.monotonic() + wait_for_subscribers_s
                            if wait_for_subscribers_s > 0 else None)
        self._timer = self.create_timer(0.0, self._on_timer,
                                        clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def _subscribers_short(self) -> list[str]:
        return [t for t, p in self._bag_pubs.items()
                if p.get_subscription_count() < self._min_subscribers]

    def _on_timer(self) -> None:
        now = time.monotonic()
        if self._wait_until is not None:
            short = self._subscribers_short()
            if short and now < self._wait_until:
                self._arm(MAX_WAIT_S)
                return
            if short:
                self.get_logger().warning(
                    f'fewer than {self._min_subscribers} subscribers after waiting on: {short}')
            self._wait_until = None
        if self._messages is None:
            now = self._begin_pass()
        wake = self._publish_due(now)
        if wake is None:
            self._end_pass()
        else:
            self._arm(min(max(0.0, wake - time.monotonic()), MAX_WAIT_S))

    def _begin_pass(self) -> float:
        """Open the bag at the start offset; the pass begins now (returned, monotonic s),
        after the first pass's log line."""
        if self.published == 0:
            self.get_logger().info(f'playing {self.info.path} at rate {self.rate:g}'
                                   f'{" in a loop" if self.loop else ""}: '
                                   f'{", ".join(self.topics)}')
        self._messages = read_messages(self.info.path, self.topics, info=self.info,
                                       start_time_ns=self.start_ns)
        self._next = next(self._messages, None)
        self._wall0 = now = time.monotonic()
        self._next_clock = now if self._clock_pub is not None else math.inf
        self._last_ns = self.start_ns
        return now

    def _publish_due(self, now: float) -> float | None:
        """Publish ``/clock`` if due and every message due by ``now`` (at most
        :data:`MAX_BATCH`, so a stop signal is seen between batches); when to wake next
        (monotonic s), or None at the end of the pass."""
        schedule, clock = self.schedule, self._clock_pub is not None
        for _ in range(MAX_BATCH):
            if clock and now >= self._next_clock:
                pending = self._last_ns if self._next is None else self._next.log_time_ns
                self._publish_clock(schedule.clock_ns(now - self._wall0, pending))
                self._next_clock = max(self._next_clock + schedule.clock_period_s, now)
            if self._next is None:
                return None
            due = self._wall0 + schedule.due_s(self._next.log_time_ns)
            if now < due:
                return min(due, self._next_clock)
            self._bag_pubs[self._next.topic].publish(self._next.data)
            self.published += 1
            self._last_ns = self._next.log_time_ns
            self._next = next(self._messages, None)
        return now

    def _end_pass(self) -> None:
        if self._clock_pub is not None:
            self._publish_clock(self._last_ns)
        self._messages = None
        if self.loop:
            self._arm(0.0)
            return
        self._timer.cancel()
        self.wait_for_acks()
        self.get_logger().info(f'published {self.published} messages from {self.info.path}')
        self.finished.set_result(True)

    def _arm(self, delay_s: float) -> None:
        self._timer.timer_period_ns = max(1, int(delay_s * 1e9))
        self._timer.reset()

    def _publish_clock(self, bag_ns: int) -> None:
        self._clock_pub.publish(Clock(clock=ns_to_stamp(max(0, bag_ns))))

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
                  clock_hz=args.clock, loop=args.loop,
                  wait_for_subscribers_s=args.wait_for_subscribers,
                  min_subscribers=args.min_subscribers)


def main(argv: list[str] | None = None) -> int:
    """``ros2 run rwbike_bag play``: :func:`rwbike_msgs_py.entry.run_node`."""
    argv = list(sys.argv if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    return entry.run_node(functools.partial(open_player, args), argv, prog='play')


if __name__ == '__main__':
    sys.exit(main())
