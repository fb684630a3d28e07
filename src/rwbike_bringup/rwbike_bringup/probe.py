"""The probe: an rclpy node in this process that watches processes started elsewhere.

The tests (``tests/conftest.py``'s ``ros_node`` fixture), the bench's ROS sections, the
ROS recoverability loop and the study's wait for the recorder all observe the real nodes
through one :class:`Probe`. It is, besides the node entry helper
(:func:`rwbike_msgs_py.entry.run_node`), the one module that spins a node itself, and for a
reason: an observer must interleave spinning with its own checks (has the recorder
subscribed yet? did the plant end?), so it spins in short steps until a condition holds,
instead of handing its thread to an executor until a stop signal.

A probe has a context of its own (its ROS domain can differ from this process's: the study
runs each scenario in its own domain) and installs no signal handlers (a Ctrl-C stays the
program's). Subscriptions made with :meth:`Probe.subscribe` are the current observation's:
:meth:`Probe.unsubscribe_all` ends them, so one probe serves run after run.

docs/nodes.md (The executables), docs/architecture.md (Starting the processes).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile

#: Longest single step of spinning (s): conditions are checked at least this often.
SPIN_STEP_S = 0.05


class ProbeTimeoutError(AssertionError):
    """A condition did not hold in time (:meth:`Probe.spin_until`). An AssertionError, so
    that a test fails with the message rather than errors."""


def deep(qos: QoSProfile, depth: int = 1000) -> QoSProfile:
    """``qos`` with a deeper history: an observer must not lose a sample when it lags."""
    profile = copy.copy(qos)
    profile.depth = depth
    return profile


class Probe:
    """An rclpy node with its own context and executor, spun in steps by its user.

    Parameters
    ----------
    name : str
        The node's name.
    domain_id : int, optional
        Its ROS domain; ``ROS_DOMAIN_ID`` of this process by default.

    Attributes
    ----------
    node : rclpy.node.Node
    context : rclpy.context.Context
    executor : rclpy.executors.SingleThreadedExecutor
    """

    __test__ = False  # not a pytest test class

    def __init__(self, name: str = 'probe', domain_id: int | None = None):
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        try:
            self.node = Node(name, context=self.context)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            rclpy.try_shutdown(context=self.context)
            raise
        self._subscriptions: list = []
        self._dropped: list = []

    # --- subscriptions ---------------------------------------------------------------------

    def subscribe(self, msg_type, topic: str, callback: Callable, qos):
        """Subscribe for the current observation (:meth:`unsubscribe_all` ends it); the
        subscription."""
        sub = self.node.create_subscription(msg_type, topic, callback, qos)
        self._subscriptions.append(sub)
        return sub

    def collect(self, msg_type, topic: str, qos=10) -> list:
        """Subscribe and append every message received on ``topic`` to the returned list."""
        received: list = []
        self.subscribe(msg_type, topic, received.append, qos)
        return received

    def drop(self, sub) -> None:
        """Unsubscribe ``sub`` after the callback that calls this (it has seen enough)."""
        self._dropped.append(sub)

    def unsubscribe_all(self) -> None:
        """End every subscription made with :meth:`subscribe` or :meth:`collect`."""
        for sub in self._subscriptions:
            self.node.destroy_subscription(sub)
        self._subscriptions, self._dropped = [], []

    def _destroy_dropped(self) -> None:
        while self._dropped:
            sub = self._dropped.pop()
            if sub in self._subscriptions:
                self._subscriptions.remove(sub)
                self.node.destroy_subscription(sub)

    # --- spinning --------------------------------------------------------------------------

    def spin_once(self, timeout_s: float = SPIN_STEP_S) -> None:
        """Process the callbacks that are ready, waiting at most ``timeout_s`` for one."""
        self.executor.spin_once(timeout_sec=max(0.0, timeout_s))
        self._destroy_dropped()

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.spin_once(min(SPIN_STEP_S, left))

    def wait(self, predicate: Callable[[], object], timeout: float = 20.0) -> bool:
        """Process callbacks until ``predicate()`` is true or ``timeout`` (s) passes; whether
        it became true.

        For waits whose outcome the caller judges itself (a timeout is not a failure in
        itself: what follows says what is missing).
        """
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                return False
            self.spin_once()
        return True

    def spin_until(self, predicate: Callable[[], object], timeout: float = 20.0,
                   what: str = 'condition') -> None:
        """Process callbacks until ``predicate()`` is true.

        Raises
        ------
        ProbeTimeoutError
            After ``timeout`` (s), naming ``what`` it waited for.
        """
        if not self.wait(predicate, timeout):
            raise ProbeTimeoutError(f'timed out after {timeout:.0f} s waiting for {what}')

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        try:
            self.unsubscribe_all()
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> Probe:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
