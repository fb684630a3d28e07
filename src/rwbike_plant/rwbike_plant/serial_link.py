"""The serial port of the hardware driver: open, read, write, reconnect (no ROS).

:class:`SerialLink` owns one port (pyserial) and a thread that opens it, reads it and,
when the device disappears or cannot be opened (missing, busy, no permission), closes it
and tries again with exponential back-off. Everything it sees is handed to a callback as a
:class:`LinkEvent` — bytes with their arrival time, "connected", "disconnected", "open
failed" with a message naming the cause — so the driver node can process them on its own
executor thread. Writes come from the caller's thread; a failed write ends the connection
and the thread reconnects.
"""

from __future__ import annotations

import errno
import threading
from collections.abc import Callable
from dataclasses import dataclass

import serial

#: Read timeout of the reader thread (s): how soon it notices a stop request.
READ_TIMEOUT_S = 0.05
#: A write that cannot finish within this long (the device stopped reading) is dropped.
WRITE_TIMEOUT_S = 0.1

_MISSING = {errno.ENOENT, errno.ENODEV, errno.ENXIO}
_BUSY = {errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK}


@dataclass(frozen=True)
class LinkEvent:
    """What the link saw: ``kind`` is ``data``, ``connected``, ``disconnected`` or
    ``open_failed``; ``data`` the bytes read; ``message`` a sentence for the log;
    ``retry_s`` the back-off before the next attempt; ``t_ns`` when it happened."""

    kind: str
    t_ns: int
    data: bytes = b''
    message: str = ''
    retry_s: float = 0.0


def describe_open_error(port: str, err: Exception) -> str:
    """A one-line reason why ``port`` could not be opened, with what to do about it."""
    code = getattr(err, 'errno', None)
    if code in _MISSING:
        return (f'serial port {port} does not exist (is the microcontroller plugged in and '
                'is the port name right? set it with -p port:=/dev/ttyACM0)')
    if code in _BUSY:
        return f'serial port {port} is busy: another program has it open'
    if code == errno.EACCES:
        return (f'no permission to open serial port {port} (add the user to the dialout '
                'group, then log in again)')
    if code == errno.EISDIR or code == errno.ENOTTY:
        return f'{port} is not a serial port'
    return f'serial port {port} could not be opened: {err}'


class SerialLink:
    """A serial port kept open by a thread, with reconnection and back-off.

    Parameters
    ----------
    port : str
        Device path (``/dev/ttyACM0``; a pty link made by ``fake_mcu`` works the same).
    baud_rate : int
        Line speed (a USB CDC device ignores it).
    on_event : callable
        ``on_event(LinkEvent)``, called on the link's thread.
    clock_ns : callable
        The time source of the events (the node's ROS clock, ns).
    retry_initial_s, retry_max_s : float
        The back-off doubles from the first to at most the second after each failed
        attempt and starts again from the first after a connection.
    """

    def __init__(self, port: str, baud_rate: int, on_event: Callable[[LinkEvent], None],
                 clock_ns: Callable[[], int], retry_initial_s: float = 0.2,
                 retry_max_s: float = 5.0):
        self.port = port
        self.baud_rate = int(baud_rate)
        self._on_event = on_event
        self._clock_ns = clock_ns
        self.retry_initial_s = float(retry_initial_s)
        self.retry_max_s = float(retry_max_s)
        self._serial: serial.Serial | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._drop = threading.Event()   # the caller asks for a reconnect
        self._drop_reason = ''
        self._thread = threading.Thread(target=self._run, name='rwbike-serial', daemon=True)

    def start(self) -> None:
        """Start the thread (it opens the port and keeps it open)."""
        self._thread.start()

    def stop(self) -> None:
        """Close the port and end the thread."""
        self._stop.set()
        with self._lock:
            if self._serial is not None:
                try:
                    self._serial.cancel_read()
                except (OSError, serial.SerialException):
                    pass
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    @property
    def is_open(self) -> bool:
        """True while a connection is up."""
        return self._serial is not None

    def write(self, data: bytes) -> bool:
        """Send ``data``; False when not connected or the write failed (then reconnect)."""
        if not data:
            return True
        with self._lock:
            port = self._serial
            if port is None:
                return False
            try:
                port.write(data)
                return True
            except serial.SerialTimeoutException:
                return False   # the device is not reading: this frame is lost
            except (serial.SerialException, OSError) as err:
                self.reconnect(f'write failed: {err}')
                return False

    def reconnect(self, reason: str) -> None:
        """Close the connection and open the port again (e.g. the device went silent)."""
        self._drop_reason = reason
        self._drop.set()

    def _emit(self, kind: str, **fields) -> None:
        self._on_event(LinkEvent(kind, self._clock_ns(), **fields))

    def _run(self) -> None:
        delay = self.retry_initial_s
        while not self._stop.is_set():
            try:
                port = serial.Serial(self.port, self.baud_rate, timeout=READ_TIMEOUT_S,
                                     write_timeout=WRITE_TIMEOUT_S, exclusive=True)
            except (serial.SerialException, OSError, ValueError) as err:
                self._emit('open_failed', message=describe_open_error(self.port, err),
                           retry_s=delay)
                if self._stop.wait(delay):
                    return
                delay = min(2.0 * delay, self.retry_max_s)
                continue
            delay = self.retry_initial_s
            self._drop.clear()
            port.reset_input_buffer()   # bytes queued before we came are old samples
            with self._lock:
                self._serial = port
            self._emit('connected', message=f'serial port {self.port} open')
            reason = self._read(port)
            with self._lock:
                self._serial = None
                try:
                    port.close()
                except (serial.SerialException, OSError):
                    pass
            self._emit('disconnected', message=reason, retry_s=delay)
            if self._stop.wait(delay):
                return

    def _read(self, port: serial.Serial) -> str:
        """Read until the port fails, a reconnect is asked for, or stop; the reason."""
        while not self._stop.is_set():
            if self._drop.is_set():
                return self._drop_reason
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError) as err:
                return f'the device disappeared ({err})'
            if data:
                self._emit('data', data=data)
        return 'stopped'
