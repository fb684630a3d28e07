"""Lockstep links that lose nothing to discovery.

In lockstep every period waits for the messages of the period, so a message lost can be a
run that waits for ever. DDS discovery is per side: a node can see a peer on its view of
the graph seconds before the peer's endpoint has matched its own, and a sample published
by a VOLATILE writer that has not matched its reader yet never reaches that reader
(``docs/nodes.md``, the controller's lockstep paragraph). The filter subscribes its input
only once its output is connected, the controller offers its command topic only once
``imu/data`` is connected, and the controller's commands go through
:class:`FirstMatchPublisher`: what is published before its first match is held and sent,
in order and none repeated, when it comes.
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node


class FirstMatchPublisher:
    """A publisher that, with ``hold``, keeps what it is given until it first matches.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the publisher.
    msg_type, topic, qos
        As for ``Node.create_publisher``.
    hold : bool
        True in lockstep: messages published before the first match are held and sent, in
        order, when it comes. False: a plain publisher (a message nobody reads is dropped).
    on_sent_held : callable, optional
        Called with the number of held messages once they are sent (for the node's log).

    Notes
    -----
    Only the first match is waited for: afterwards a message nobody reads is dropped as
    usual. A publisher that first matched some other reader (a recorder) counts as
    connected.
    """

    def __init__(self, node: Node, msg_type, topic: str, qos, hold: bool,
                 on_sent_held: Callable[[int], None] | None = None):
        self._held: list = []
        self.connected = not hold
        self._on_sent_held = on_sent_held
        self.publisher = node.create_publisher(
            msg_type, topic, qos,
            event_callbacks=PublisherEventCallbacks(matched=self._on_matched))

    @property
    def held(self) -> int:
        """Messages held, waiting for the first match."""
        return len(self._held)

    def publish(self, msg) -> None:
        """Publish ``msg``, or hold it until the first match (see the class)."""
        if not self.connected:
            if not self.publisher.get_subscription_count():
                self._held.append(msg)
                return
            self._connect()   # matched, its event not handled yet
        self.publisher.publish(msg)

    def _on_matched(self, info) -> None:
        if info.current_count >= 1:
            self._connect()

    def _connect(self) -> None:
        if self.connected:
            return
        self.connected = True
        held, self._held = self._held, []
        for msg in held:
            self.publisher.publish(msg)
        if held and self._on_sent_held is not None:
            self._on_sent_held(len(held))
