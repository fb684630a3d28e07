"""Stop signals (SIGINT, SIGTERM) as a request served between callbacks, absorbed after.

A signal never raises in a node process: it is recorded, wakes the executor through a guard
condition and completes the future the node spins on (:func:`stop_on_signals`); a further
one is recorded again, harmlessly (an ``EventsExecutor``, which refuses guard conditions, is
spun in slices by the entry helper instead, :func:`stop_requested` looked at between two).
From :func:`ignore_stop_signals`, which the entry helper
calls as soon as the spin ends, both are ignored until the process has exited.
Executables use :func:`rwbike_msgs_py.entry.run_node`; why it is done this way (rclpy's own
handlers, CPython's finalization, ``ros2 launch``'s second SIGINT): ``docs/nodes.md``.
"""

from __future__ import annotations

import ctypes
import os
import re
import signal
import sys
import threading

import rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

#: The signals that stop a node.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received: list[int] = []     # signals seen so far (in arrival order)
_guards: list = []            # guard conditions to wake when one arrives
_installed = False

_libc_signal = ctypes.CDLL(None).signal  # signal(2), to set SIG_IGN without Python's table
_libc_signal.argtypes = (ctypes.c_int, ctypes.c_void_p)
_libc_signal.restype = ctypes.c_void_p
_SIG_IGN = 1  # the C constant (void (*)(int)) 1
#: What CPython writes (as an unraisable OSError) for a signal whose C handler ran after its
#: entry in :mod:`signal`'s table became ``SIG_IGN``.
_RACE_REPORT = re.compile(r'Signal (\d+) ignored due to race condition')
_hook_installed = False


def init(args=None, context=None) -> None:
    """Catch the stop signals from now on, then ``rclpy.init`` without rclpy's handlers.

    A signal that arrives before :func:`stop_on_signals` (while the node is being built) is
    remembered and stops the node as soon as it spins. Main thread only.
    """
    _install()
    rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)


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


def ignore_stop_signals() -> None:
    """Ignore SIGINT and SIGTERM from now until the process has exited (main thread only).

    ``SIG_IGN`` in :mod:`signal`'s table is the one disposition that CPython's finalization
    leaves in place (a Python handler is reset to ``SIG_DFL`` there, so a signal arriving
    then kills the process: status -2). The kernel is told first, and ``signal.signal``
    runs the handler for any signal pending before. One race is left: a signal delivered
    to another thread just before, whose C handler marks it pending only after the table
    changed. CPython then reports it as an ``OSError`` "Signal 2 ignored due to race
    condition" through :data:`sys.unraisablehook`, with a traceback on stderr; ignoring it
    is what was asked, so that report (for these two signals only) is dropped.
    """
    _absorb_race_reports()
    for sig in STOP_SIGNALS:
        _libc_signal(sig, _SIG_IGN)
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def _absorb_race_reports() -> None:
    global _hook_installed
    if _hook_installed:
        return
    previous = sys.unraisablehook

    def hook(unraisable):
        exc = unraisable.exc_value
        match = _RACE_REPORT.fullmatch(str(exc)) if isinstance(exc, OSError) else None
        if match is None or int(match.group(1)) not in STOP_SIGNALS:
            previous(unraisable)

    sys.unraisablehook = hook
    _hook_installed = True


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
