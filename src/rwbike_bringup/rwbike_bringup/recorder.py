"""Starting the recorder and waiting until it records: its command line, its ready topic.

The recorder is the table's ``recorder`` (:data:`rwbike_bringup.nodes.NODES`: which
package's ``record`` it is is said there and only there). A staged start (the study's runs,
the fault tests; ``docs/architecture.md``, Starting the processes) must know when the
recorder has subscribed to a stage's topics before it lets the run go on. A probe
(:class:`rwbike_bringup.probe.Probe`) learns it from the ROS graph and from the recorder
itself, never from its log:

- :meth:`RecorderWatch.subscribed`: the topics on which a node of the recorder's name has a
  subscription (the graph: ``get_subscriptions_info_by_topic``);
- :meth:`RecorderWatch.ready`: the recorder's own word, ``<recorder node>/ready``
  (``std_msgs/Bool``, :data:`rwbike_msgs_py.contract.READY_QOS`), True once it has a
  subscription for every topic it was asked for (:func:`ready_topic`).

A recorder that does not publish ``ready`` (an older one) is judged by the graph alone.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Sequence

from std_msgs.msg import Bool

from rwbike_bringup.nodes import NODES
from rwbike_bringup.probe import Probe
from rwbike_bringup.processes import node_command
from rwbike_msgs_py import contract

#: The recorder of the table.
RECORDER = NODES['recorder']


def ready_topic(node_name: str = RECORDER.node_name) -> str:
    """The recorder's ready topic: ``/<node name>/ready`` (its private ``~/ready``)."""
    return f'/{node_name}/ready'


def absolute(topic: str) -> str:
    """A topic name with its leading slash."""
    return topic if topic.startswith('/') else '/' + topic


def record_command(bag_dir: str | os.PathLike, topics: Sequence[str], *args: str,
                   discovery_interval_s: float | None = None) -> list[str]:
    """The recorder's command line: ``record -o <bag_dir> [options] TOPIC...``.

    Parameters
    ----------
    bag_dir : path
        The bag folder to write.
    topics : sequence of str
        What to record.
    *args : str
        Further options of the recorder (e.g. ``--max-chunk-duration 0.2``).
    discovery_interval_s : float, optional
        ``--discovery-interval``: how often it looks for the topics (s).
    """
    options = list(args)
    if discovery_interval_s is not None:
        options += ['--discovery-interval', repr(float(discovery_interval_s))]
    return node_command(RECORDER, '-o', str(bag_dir), *options, *topics)


class RecorderWatch:
    """What a probe sees of a recorder: its subscriptions on the graph, its ready topic.

    Parameters
    ----------
    probe : Probe
        The observing node (in the recorder's domain).
    node_name : str
        The recorder's node name.
    """

    def __init__(self, probe: Probe, node_name: str = RECORDER.node_name):
        self.probe = probe
        self.node_name = node_name
        self.topic = ready_topic(node_name)
        self.values: list[bool] = []
        self._sub = probe.node.create_subscription(
            Bool, self.topic, lambda msg: self.values.append(bool(msg.data)),
            contract.READY_QOS)

    def subscribed(self, topics: Iterable[str]) -> set[str]:
        """Those of ``topics`` on which the recorder has a subscription (on the graph)."""
        node = self.probe.node
        return {absolute(t) for t in topics
                if any(info.node_name == self.node_name
                       for info in node.get_subscriptions_info_by_topic(absolute(t)))}

    def publishes_ready(self) -> bool:
        """Whether the recorder publishes its ready topic (an older one does not)."""
        return any(info.node_name == self.node_name
                   for info in self.probe.node.get_publishers_info_by_topic(self.topic))

    def ready(self) -> bool:
        """The recorder's latest word: True once it subscribed to all it was asked for."""
        return bool(self.values) and self.values[-1]

    def missing(self, topics: Iterable[str], final: bool = False) -> set[str]:
        """Those of ``topics`` the recorder has not subscribed to yet (empty: go on).

        With ``final`` (``topics`` is all it was asked for), its ready topic decides when
        it publishes one: True is nothing missing, anything else the graph's answer.
        """
        wanted = {absolute(t) for t in topics}
        if final and self.ready():
            return set()
        missing = wanted - self.subscribed(wanted)
        if final and not missing and self.publishes_ready():
            return {self.topic}   # it says it is not ready yet: its word counts
        return missing

    def wait(self, topics: Iterable[str], timeout_s: float, final: bool = False,
             check: Callable[[], None] | None = None) -> set[str]:
        """Spin the probe until the recorder has ``topics`` (:meth:`missing` is empty) or
        ``timeout_s`` passes; what is still missing.

        ``check()`` is called between the steps: it raises to end the wait early (a
        process that ended, a cancelled study).
        """
        topics = list(topics)
        end = time.monotonic() + timeout_s
        while True:
            missing = self.missing(topics, final)
            if not missing or time.monotonic() > end:
                return missing
            if check is not None:
                check()
            self.probe.spin_once()

    def close(self) -> None:
        """Stop listening to the ready topic."""
        self.probe.node.destroy_subscription(self._sub)
