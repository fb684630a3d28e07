"""The two drivers of the simulated plant's core: lockstep and realtime (pure core, no ROS).

Both step a :class:`rwbike_plant.plant_core.PlantCore`:

- :class:`LockstepPlant` — the plant owns time (docs/architecture.md, "Lockstep protocol").
  ``start()`` gives the samples at ``t_0``; each ``step(voltage)`` holds the voltage over one
  control period ``[t_k, t_{k+1})`` and returns the samples inside the period followed by
  the samples at ``t_{k+1}``. Every stream (IMU, encoder, truth) has a sample at every
  period boundary, so a controller ticking at ``t_k`` always finds samples stamped exactly
  ``t_k``; a stream's period must divide the control period (a slower stream is sampled at
  every boundary all the same). Deterministic: the same parameters, seed and commands
  give the same samples.
- :class:`RealtimePlant` — the plant follows a clock it is given (the wall clock in the
  node): ``tick(now_ns)`` integrates up to ``now_ns`` and returns the samples that fell
  due; the newest command is held; the command watchdog
  (:class:`rwbike_plant.watchdog.CommandWatchdog`) applies 0 V from the instant no command
  has come for ``command_timeout_s``.

Both start with the bike *held* when asked (a hand on the bike, ``PlantCore.held``);
``release`` lets go (the bike then moves from its initial state, initial rates included) and
``duration_s`` counts from the release (:mod:`rwbike_plant.hold` decides when).
"""

from __future__ import annotations

import math

from rwbike_plant import model
from rwbike_plant.plant_core import STREAMS, PlantCore, Samples
from rwbike_plant.watchdog import CommandWatchdog


class LockstepPlant:
    """The plant in lockstep: one control period per command.

    Parameters
    ----------
    core : PlantCore
        Its ``t_ns`` is ``t_0``.
    control_period_s : float
        δ (s).
    duration_s : float
        Simulated time from the release after which :attr:`finished` becomes true
        (0: never).
    hold : bool
        Start with the bike held (:meth:`release` lets go); otherwise it is let go at
        ``t_0``.
    """

    def __init__(self, core: PlantCore, control_period_s: float, duration_s: float = 0.0,
                 hold: bool = False):
        self.core = core
        self.period_ns = int(round(model.check_positive(control_period_s,
                                                        'control_period_s') * 1e9))
        if self.period_ns < 1:
            raise ValueError(f'control_period_s must be at least 1 ns, got {control_period_s!r}')
        if not math.isfinite(duration_s) or duration_s < 0:
            raise ValueError(f'duration_s must be a finite number >= 0, got {duration_s!r}')
        for name, stream_ns in core.stream_periods_ns().items():
            if self.period_ns % stream_ns and stream_ns % self.period_ns:
                raise ValueError(
                    f'{name}_rate_hz gives a sample period of {stream_ns} ns that does '
                    f'not divide the control period ({self.period_ns} ns) nor is a multiple '
                    f'of it; in lockstep choose a rate of n / control_period_s')
        self.t0_ns = core.t_ns
        self.duration_ns = int(round(duration_s * 1e9))
        self.end_ns: int | None = None
        #: When the bike was let go (ns); None while held.
        self.released_ns: int | None = None
        self.k = 0
        core.held = bool(hold)
        if not hold:
            self.release()

    def release(self) -> None:
        """Let go of the held bike at the current period boundary ``t_k``."""
        if self.released_ns is None:
            self.core.let_go()
            self.released_ns = self.t_k_ns
            self.end_ns = None if self.duration_ns == 0 else self.released_ns + self.duration_ns

    @property
    def t_k_ns(self) -> int:
        """Start of the current period, ``t_0 + k δ`` (ns)."""
        return self.t0_ns + self.k * self.period_ns

    @property
    def finished(self) -> bool:
        """True once the simulated time has reached ``duration_s`` after the release."""
        return self.end_ns is not None and self.core.t_ns >= self.end_ns

    def start(self) -> Samples:
        """The samples of every stream at ``t_0``."""
        return self.core.sample(STREAMS)

    def step(self, voltage: float) -> list[Samples]:
        """Hold ``voltage`` over ``[t_k, t_{k+1})``; return the samples in it and at ``t_{k+1}``.

        Raises
        ------
        ValueError
            If the voltage is not finite (counted; time does not advance).
        """
        self.core.command(voltage)
        t_next = self.t_k_ns + self.period_ns
        out = self.core.advance(t_next, include_end=False)
        self.k += 1
        out.append(self.core.sample(STREAMS))
        return out


class RealtimePlant:
    """The plant following a clock it is given (the wall clock in the node).

    Parameters
    ----------
    core : PlantCore
        Its ``t_ns`` is the clock's time at the start.
    command_timeout_s : float
        Watchdog: with no command for this long the motor gets 0 V until the next command
        (0 disables the watchdog). Before the first command the motor gets 0 V too.
    max_catch_up_s : float
        Longest stretch integrated at once; when the clock jumps further (the process was
        stopped, the machine stalled) the state is held over the rest and the time skipped
        is counted.
    duration_s : float
        Time from the release after which :attr:`finished` becomes true (0: never).
    hold : bool
        Start with the bike held (:meth:`release` lets go); otherwise it is let go at once.
    """

    def __init__(self, core: PlantCore, command_timeout_s: float = 0.1,
                 max_catch_up_s: float = 0.5, duration_s: float = 0.0, hold: bool = False):
        self.core = core
        #: The command watchdog (the core clips the voltage itself, so no limit here).
        self.watchdog = CommandWatchdog(command_timeout_s)
        self.max_catch_up_ns = int(round(model.check_positive(max_catch_up_s,
                                                              'max_catch_up_s') * 1e9))
        self.t0_ns = core.t_ns
        self.duration_ns = int(round(duration_s * 1e9))
        self.end_ns: int | None = None
        #: When the bike was let go (ns); None while held.
        self.released_ns: int | None = None
        core.forced_zero = True  # no command yet
        core.held = bool(hold)
        if not hold:
            self.release(core.t_ns)

    def release(self, now_ns: int) -> list[Samples]:
        """Integrate (held) to ``now_ns``, then let go: the bike moves from there on.

        Returns the samples that fell due before.
        """
        if self.released_ns is not None:
            return []
        out = self.tick(now_ns)
        self.core.let_go()
        self.released_ns = self.core.t_ns
        self.end_ns = None if self.duration_ns == 0 else self.released_ns + self.duration_ns
        return out

    @property
    def command_timeout_s(self) -> float:
        """The watchdog's timeout (s); 0 disables it. Settable (validated)."""
        return self.watchdog.command_timeout_s

    @command_timeout_s.setter
    def command_timeout_s(self, value: float) -> None:
        self.watchdog.set_timeout(value)

    @property
    def last_command_ns(self) -> int | None:
        """When the newest accepted command was applied (ns); None before the first."""
        return self.watchdog.last_command_ns

    @property
    def watchdog_active(self) -> bool:
        """True while the motor gets 0 V for want of a recent command."""
        return self.core.forced_zero

    def watchdog_status(self):
        """The watchdog's :class:`~rwbike_plant.watchdog.WatchdogStatus` at the plant's time."""
        status = self.watchdog.status(self.core.t_ns)
        self._sync()
        return status

    def _sync(self) -> None:
        # The core applies 0 V before the first command and while the watchdog is tripped.
        wd = self.watchdog
        self.core.forced_zero = wd.last_command_ns is None or wd.tripped
        self.core.counters.watchdog_trips = wd.trips

    @property
    def finished(self) -> bool:
        """True once ``duration_s`` has passed since the release."""
        return self.end_ns is not None and self.core.t_ns >= self.end_ns

    def start(self) -> Samples:
        """The samples of every stream at the start."""
        return self.core.sample(STREAMS)

    def tick(self, now_ns: int) -> list[Samples]:
        """Integrate up to ``now_ns`` (the watchdog acting on the way); return the samples."""
        now_ns = int(now_ns)
        if now_ns <= self.core.t_ns:
            return []
        if now_ns - self.core.t_ns > self.max_catch_up_ns:
            self.core.skip_to(now_ns - self.max_catch_up_ns)
        out = []
        deadline = self.watchdog.deadline_ns()
        if deadline is not None and deadline <= now_ns:
            # Integrate with the held command up to the deadline, 0 V from there on.
            out += self.core.advance(max(deadline, self.core.t_ns))
            self.watchdog.output(max(deadline, self.core.t_ns))
            self._sync()
        out += self.core.advance(now_ns)
        return out

    def command(self, voltage: float, now_ns: int) -> list[Samples]:
        """Integrate to ``now_ns`` with the old voltage, then hold ``voltage``.

        Returns the samples that fell due. A non-finite voltage is counted and ignored (the
        old voltage stays); it does not feed the watchdog.
        """
        out = self.tick(now_ns)
        try:
            self.core.command(voltage)
        except ValueError:
            return out
        self.watchdog.command(self.core.commanded_v, max(int(now_ns), self.core.t_ns))
        self._sync()
        return out

    def push(self, torque_nm: float, start_ns: int | None, now_ns: int) -> list[Samples]:
        """Integrate to ``now_ns``, then schedule a push from ``start_ns`` or now.

        Raises
        ------
        ValueError
            If the torque is not finite (counted, not applied).
        """
        out = self.tick(now_ns)
        self.core.push(torque_nm, start_ns)
        return out
