"""Command watchdog of a motor driver: 0 V when the commands stop (pure core, no ROS).

A plant or hardware driver in realtime applies the newest voltage command (zero-order
hold). If the controller dies, hangs or loses its link, the newest command would be held
for ever; the watchdog replaces it by 0 V once no command has come for
``command_timeout_s`` and says so in its status, until the next command arrives.

Times are integer nanoseconds on the driver's clock, as in :mod:`rwbike_plant.plant_core`.

How to plug it in (driver or realtime plant)::

    self.watchdog = CommandWatchdog(command_timeout_s, voltage_limit_v)
    # motor/voltage_cmd callback
    if not self.watchdog.command(msg.data, now_ns):
        ...  # counted in the status; log once per burst
    # wherever the motor voltage is applied (each integration step / driver write)
    volts = self.watchdog.output(now_ns)
    # an integrator that wants to switch to 0 V at the exact instant
    deadline = self.watchdog.deadline_ns()      # None: no trip pending
    # /diagnostics
    s = self.watchdog.status(now_ns)
    convert.diagnostic_status(name, hw_id, s.level, s.message, s.values())
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class WatchdogStatus:
    """What the watchdog reports for diagnostics at one instant.

    Attributes
    ----------
    voltage : float
        The voltage to apply now (V): the newest command, or 0.
    tripped : bool
        True while 0 V is applied because the commands stopped.
    commanded : bool
        True once a command has been received.
    command_age_s : float or None
        Time since the newest accepted command (s); None before the first.
    timeout_s : float
        The configured timeout (s); 0 means the watchdog is disabled.
    trips : int
        How many times the commands stopped for longer than the timeout.
    accepted, rejected, clipped : int
        Commands accepted, refused (not finite), and clipped to the voltage limit.
    last_command_ns : int or None
        When the newest accepted command arrived (ns, the driver's clock); None before it.
    tripped_at_ns : int or None
        When the last trip took effect (ns): the newest command's time plus the timeout
        (or the instant the clock was seen to go back); None before the first trip.
    """

    voltage: float
    tripped: bool
    commanded: bool
    command_age_s: float | None
    timeout_s: float
    trips: int
    accepted: int
    rejected: int
    clipped: int
    last_command_ns: int | None = None
    tripped_at_ns: int | None = None

    @property
    def level(self) -> str:
        """'OK', or 'WARN' while tripped or before the first command."""
        return 'WARN' if self.tripped or not self.commanded else 'OK'

    @property
    def message(self) -> str:
        """A one-line summary for ``DiagnosticStatus.message``."""
        if not self.commanded:
            return 'watchdog: no command received yet, motor at 0 V'
        if self.tripped:
            return (f'watchdog: no command for {self.timeout_s:g} s (last one '
                    f'{self.command_age_s:.3f} s ago), motor at 0 V')
        return 'commands arriving'

    def values(self) -> dict[str, object]:
        """Key/value pairs for ``/diagnostics``."""
        return {
            'watchdog_active': 'true' if self.tripped else 'false',
            'watchdog_timeout_s': self.timeout_s,
            'watchdog_trips': self.trips,
            'command_age_s': '' if self.command_age_s is None else self.command_age_s,
            'applied_voltage_v': self.voltage,
            'commands_accepted': self.accepted,
            'commands_rejected': self.rejected,
            'commands_clipped': self.clipped,
            'last_command_time_s': _seconds(self.last_command_ns),
            'watchdog_tripped_at_s': _seconds(self.tripped_at_ns),
        }


def _seconds(t_ns: int | None) -> str:
    # Exact, as text: on a realtime clock these are epoch times (1.7e9 s), which a float
    # holds only to about 0.2 us.
    if t_ns is None:
        return ''
    sign, t_ns = ('-', -int(t_ns)) if t_ns < 0 else ('', int(t_ns))
    return f'{sign}{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}'


class CommandWatchdog:
    """Hold the newest voltage command; 0 V when none came for ``command_timeout_s``.

    Parameters
    ----------
    command_timeout_s : float
        Timeout (s), finite and >= 0; 0 disables the watchdog (the newest command is held
        for ever). Before the first command the output is 0 V in any case.
    voltage_limit_v : float or None
        When set, commands are clipped to ±this (V) and the clipping is counted.

    Raises
    ------
    ValueError
        If the timeout or the limit is not a valid number.
    """

    def __init__(self, command_timeout_s: float = 0.1, voltage_limit_v: float | None = None):
        self.command_timeout_s = _timeout(command_timeout_s)
        if voltage_limit_v is not None:
            try:
                limit = float(voltage_limit_v)
            except (TypeError, ValueError):
                limit = math.nan
            if not math.isfinite(limit) or limit <= 0:
                raise ValueError(f'voltage_limit_v must be None or a finite number > 0 (V), '
                                 f'got {voltage_limit_v!r}')
            voltage_limit_v = limit
        self.voltage_limit_v = voltage_limit_v
        self._voltage = 0.0
        self._last_ns: int | None = None
        self._tripped = False
        self._trips = 0
        self._tripped_at_ns: int | None = None
        self._accepted = 0
        self._rejected = 0
        self._clipped = 0

    @property
    def timeout_ns(self) -> int:
        """The timeout in integer nanoseconds (0: disabled)."""
        return int(round(self.command_timeout_s * 1e9))

    def set_timeout(self, command_timeout_s: float) -> None:
        """Change the timeout (a parameter update); the next query applies it.

        Raises
        ------
        ValueError
            If it is not a finite number >= 0.
        """
        self.command_timeout_s = _timeout(command_timeout_s)

    def command(self, voltage: float, now_ns: int) -> bool:
        """Take a new command received at ``now_ns``.

        Returns
        -------
        bool
            True when accepted. A non-finite voltage is refused and counted: it neither
            replaces the held command nor feeds the watchdog.
        """
        try:
            v = float(voltage)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v):
            self._rejected += 1
            return False
        limit = self.voltage_limit_v
        if limit is not None and abs(v) > limit:
            v = math.copysign(limit, v)
            self._clipped += 1
        self._accepted += 1
        self._voltage = v
        self._last_ns = int(now_ns)
        self._tripped = False
        return True

    def deadline_ns(self) -> int | None:
        """When the held command expires (ns); None when nothing is pending.

        None before the first command, while tripped, and when the watchdog is disabled.
        """
        if self._last_ns is None or self._tripped or self.timeout_ns == 0:
            return None
        return self._last_ns + self.timeout_ns

    def _update(self, now_ns: int) -> None:
        now_ns = int(now_ns)
        deadline = self.deadline_ns()
        # A clock behind the newest command (it jumped back) cannot vouch for it: trip.
        late = deadline is not None and now_ns >= deadline
        if late or (self._last_ns is not None and not self._tripped and now_ns < self._last_ns):
            self._tripped = True
            self._trips += 1
            self._tripped_at_ns = deadline if late else now_ns

    def output(self, now_ns: int) -> float:
        """The voltage to apply at ``now_ns`` (V): the held command, or 0 V."""
        self._update(now_ns)
        if self._last_ns is None or self._tripped:
            return 0.0
        return self._voltage

    def status(self, now_ns: int) -> WatchdogStatus:
        """The watchdog's state at ``now_ns`` for diagnostics."""
        voltage = self.output(now_ns)
        age = None if self._last_ns is None else (int(now_ns) - self._last_ns) * 1e-9
        return WatchdogStatus(
            voltage=voltage, tripped=self._tripped, commanded=self._last_ns is not None,
            command_age_s=age, timeout_s=self.command_timeout_s, trips=self._trips,
            accepted=self._accepted, rejected=self._rejected, clipped=self._clipped,
            last_command_ns=self._last_ns, tripped_at_ns=self._tripped_at_ns)

    @property
    def last_command_ns(self) -> int | None:
        """When the newest accepted command arrived (ns); None before the first."""
        return self._last_ns

    @property
    def tripped(self) -> bool:
        """True while 0 V is applied because the commands stopped (as of the last query)."""
        return self._tripped

    @property
    def trips(self) -> int:
        """How many times the commands stopped for longer than the timeout."""
        return self._trips

    @property
    def tripped_at_ns(self) -> int | None:
        """When the last trip took effect (ns); None before the first trip."""
        return self._tripped_at_ns


def _timeout(value) -> float:
    try:
        t = float(value)
    except (TypeError, ValueError):
        t = math.nan
    if not math.isfinite(t) or t < 0:
        raise ValueError(f'command_timeout_s must be a finite number >= 0 (s; 0 disables '
                         f'the watchdog), got {value!r}')
    return t
