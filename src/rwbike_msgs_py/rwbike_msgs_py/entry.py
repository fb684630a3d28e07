"""The one entry helper of every node executable: :func:`run_node`.

``main`` of an executable is its node class and a line::

    def main(args=None) -> int:
        return entry.run_node(MyNode, args)

Ctrl-C and SIGTERM, once or many times, at any moment after ``main`` has begun: exit status
0, no traceback (:mod:`rwbike_msgs_py.shutdown`). A start-up parameter the node refuses (a
``ValueError`` from its constructor) or ``--ros-args`` rcl cannot parse: one line
``<executable>: error: <why>``, status 2. The nodes of the control loop (plant, filter,
controller) pass ``events_executor=True``: rclpy's ``EventsExecutor`` dispatches each event
without rebuilding a wait set, which was most of a lockstep period's wall time
(``docs/benchmarks.md``); the other nodes keep the ``SingleThreadedExecutor``.
Why it is done this way: ``docs/nodes.md`` (Stopping a node).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.task import Future

from rwbike_msgs_py import shutdown

#: Exit status of a node refused at start-up (as argparse's usage errors).
REFUSED_STATUS = 2
#: Put before the command line's own ``--ros-args`` (which can override it): the nodes
#: start without rclpy's ``~/get_type_description`` service (one destroy less at exit, where
#: Fast DDS 2.14 can deadlock: ``docs/nodes.md``); every message type here is a standard
#: interface, known to any ROS 2 install.
DEFAULT_ROS_ARGS = ('--ros-args', '-p', 'start_type_description_service:=false', '--')
#: Longest spin of an ``EventsExecutor`` between two looks at the stop signals (s): how late
#: at most a Ctrl-C is served on the nodes that run on it.
EVENTS_POLL_S = 0.1


def run_node(make_node: Callable[[], Node], args: list[str] | None = None, *,
             prog: str | None = None, events_executor: bool = False) -> int:
    """Run a node in this process until a stop signal or its own end; the exit status.

    Stop signals are caught first, then rclpy is initialised without its own signal
    handlers, the node is built and spun until SIGINT or SIGTERM arrives or the node's
    optional ``finished`` future (e.g. the plant's ``duration_s``) completes. Then, with
    every further stop signal ignored, the node is destroyed and rclpy shut down.

    Parameters
    ----------
    make_node : callable
        Builds the node (called after ``rclpy.init``). A ``ValueError`` it raises is a
        refused start-up input: its message is printed on one line, no traceback.
    args : list of str, optional
        Command line for ``rclpy.init`` (``--ros-args ...``); ``sys.argv`` by default.
        :data:`DEFAULT_ROS_ARGS` go in before it (after the program name), so that it can
        override them. Arguments rcl cannot parse are refused the same way.
    prog : str, optional
        Name in the refusal message; the executable's file name by default.
    events_executor : bool, optional
        Spin on rclpy's ``EventsExecutor`` (``rclpy.experimental``) instead of the
        ``SingleThreadedExecutor``. Only for a node that creates no guard condition (that
        executor refuses them), whose subscriptions take deserialized messages and which
        has no timer on sim time (that executor can fire one twice on a ``/clock`` and
        skip the next period: ``rwbike_control.sensing.GridTimer``). A stop signal is
        served within :data:`EVENTS_POLL_S` there.

    Returns
    -------
    int
        0 after a stop signal or the node's end; 2 for refused arguments or parameters.
    """
    name = prog or os.path.basename(sys.argv[0]) or 'node'
    node = executor = None
    try:
        argv = list(sys.argv if args is None else args)
        try:
            shutdown.init(argv[:1] + list(DEFAULT_ROS_ARGS) + argv[1:])
        except _rclpy.RCLError as err:  # --ros-args that rcl cannot parse
            return _refuse(name, err)
        executor = EventsExecutor() if events_executor else SingleThreadedExecutor()
        try:
            node = make_node()
        except ValueError as err:
            return _refuse(name, err)
        executor.add_node(node)
        finished = getattr(node, 'finished', None)
        if events_executor:
            _spin_in_slices(executor, finished)
        else:
            executor.spin_until_future_complete(shutdown.stop_on_signals(node, finished))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        shutdown.ignore_stop_signals()  # the node ends now: no signal may cut that short
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _spin_in_slices(executor, finished: Future | None) -> None:
    # The EventsExecutor refuses the guard condition of shutdown.stop_on_signals, and in
    # rclpy 7.1 its spin_until_future_complete without a timeout dispatches nothing at all;
    # so slices of EVENTS_POLL_S, the stop signals looked at between two (on this thread:
    # between two callbacks, as with the guard).
    stop = finished if finished is not None else Future()
    while not stop.done() and not shutdown.stop_requested():
        executor.spin_until_future_complete(stop, timeout_sec=EVENTS_POLL_S)


def _refuse(name: str, err: Exception) -> int:
    print(f'{name}: error: {err}', file=sys.stderr, flush=True)
    return REFUSED_STATUS
