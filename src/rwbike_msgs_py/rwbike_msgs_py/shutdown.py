"""A clean stop of a node process on Ctrl-C (SIGINT) and SIGTERM.

Why not rclpy's own handlers: ``rclpy.init()`` (7.1, Jazzy) installs C handlers for both
signals (``SignalHandlerOptions.ALL``) that shut the context down *from a separate thread*
and, for SIGINT, raise ``KeyboardInterrupt`` wherever the main thread happens to be. A
callback running at that moment then fails — ``RCLError: publisher's context is invalid`` in
``publish``, or ``RuntimeError`` when the interrupt lands inside a pybind11 call — and the
process ends with a traceback and status 1 (about one stop in ten for a node that publishes
at 200 Hz, measured here).

Instead, a node's ``main`` calls :func:`init` (rclpy without its signal handlers) and
:func:`stop_on_signals`: a signal only writes a byte to a pipe (Python's wake-up fd, done at
C level at once), a small thread turns that into a guard-condition trigger, and the executor
— on the main thread, between callbacks — completes a ``Future``. ``main`` spins until that
future is done, so no callback is ever cut short and the context is shut down only in
``finally``::

    def main(args=None):
        shutdown.init(args)
        node = None
        try:
            node = MyNode()
            rclpy.spin_until_future_complete(node, shutdown.stop_on_signals(node))
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()

The exit status is then 0 for either signal.
"""

from __future__ import annotations

import os
import signal
import threading

import rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

#: The signals that stop a node.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received: list[int] = []     # signals seen so far (in arrival order)
_guards: list = []            # guard conditions to wake when one arrives
_installed = False


def init(args=None, context=None) -> None:
    """``rclpy.init`` without rclpy's signal handlers; catch the stop signals from now on.

    A signal that arrives before :func:`stop_on_signals` (while the node is being built) is
    remembered and stops the node as soon as it spins.
    """
    rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    _install()


def stop_requested() -> bool:
    """True once SIGINT or SIGTERM has arrived."""
    return bool(_received)


def stop_on_signals(node, future: Future | None = None) -> Future:
    """Complete ``future`` (a new one by default) when SIGINT or SIGTERM arrives.

    The result is the signal number. It is set by a guard-condition callback of ``node``, so
    on the thread that spins it, between two callbacks. Call :func:`init` first (or this
    installs the handlers itself; it must then be on the main thread).

    Returns
    -------
    rclpy.task.Future
    """
    _install()
    future = future if future is not None else Future()

    def on_guard():
        if _received and not future.done():
            future.set_result(_received[0])

    guard = node.create_guard_condition(on_guard)
    _guards.append(guard)
    if _received:
        guard.trigger()
    return future


def _install() -> None:
    global _installed
    if _installed:
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)

    def on_signal(signum, _frame):  # the main thread, whenever Python gets there: no raise
        if signum not in _received:
            _received.append(signum)

    def relay():  # wakes the executors as soon as the C-level handler wrote the byte
        while True:
            try:
                data = os.read(read_fd, 16)
            except OSError:
                return
            if not data:
                return
            for b in data:
                if b in STOP_SIGNALS and b not in _received:
                    _received.append(b)
            for guard in list(_guards):
                try:
                    guard.trigger()
                except Exception:  # its node is gone: nothing left to wake there
                    _guards.remove(guard)

    for sig in STOP_SIGNALS:
        signal.signal(sig, on_signal)
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    threading.Thread(target=relay, name='rwbike-signal-relay', daemon=True).start()
    _installed = True
