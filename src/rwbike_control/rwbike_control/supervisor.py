"""Safety supervisor around a control strategy: arming, faults, fallback, output guard.

A pure core: no ROS, and no clock reads. Every method takes the node's current time
``now_s`` (seconds on the node's clock: sim time in lockstep, system time in realtime), so
a run is deterministic and every rule can be tested with explicit times. Internally times
are integer nanoseconds, so ``1.05 - 1.00`` is exactly 50 ms. The rules in short (in full,
with the parameters that set them: ``docs/nodes.md``, "The supervisor"):

- **Arming.** The motor is driven only while ``ARMED`` (else 0 V): by itself (``auto_arm``)
  on the first tick with fresh data and ``|tilt| < arm_tilt_limit_deg``, or on
  :meth:`Supervisor.request_arm`; after :meth:`Supervisor.request_disarm` or a fall only a
  request arms again.
- **Stale input, inputs not ready, an invalid state**: 0 V and ``FAULT``, which clears by
  itself once the data is fresh and valid and ``|tilt| <= recoverable_tilt_deg``.
- **Bad samples** (:meth:`Supervisor.input_sample`): refused and counted under the reasons
  of :mod:`rwbike_control.samples`; a restart of time (a looped replay) is not an error:
  the sample is kept, a reset reported and the strategies' warm starts reset.
- **Solver failure or deadline overrun**: that tick applies the fallback, the LQR of the
  same design (the switcher's: :mod:`rwbike_control.switching`); latched after
  ``latch_after_failures`` in a row, released after ``resume_after_good`` good shadow
  solves. Exceptions from a strategy never propagate.
- **Fall**: ``|tilt| > fall_tilt_limit_deg`` for ``fall_time_s`` latches ``FALLEN``.
- **Output guard**: the voltage is always finite and within ``±voltage_limit_v``.

The controller drives it from :mod:`rwbike_control.control_loop`; its settings are
:mod:`rwbike_control.supervisor_config`, its outputs :mod:`rwbike_control.supervisor_output`.
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections import Counter

import numpy as np

from rwbike_plant.model import check_positive

from .fallback import FallbackRule
from .samples import (
    MAX_TIME_S,
    REASON_INVALID,
    REASON_STAMP_BACKWARDS,
    REASON_STAMP_NOT_FINITE,
    REASON_STAMP_OUT_OF_RANGE,
    REASON_STAMP_REPEATED,
)
from .sensing import SOURCES
from .strategies.base import Strategy
from .supervisor_config import SupervisorConfig
from .supervisor_output import (
    FAULT_FALLEN,
    FAULT_INVALID_STATE,
    FAULT_NOT_READY,
    FAULT_TILT_UNRECOVERABLE,
    SampleVerdict,
    SupervisorOutput,
    SupervisorState,
)


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


class Supervisor:
    """Arming, fault handling, LQR fallback and output guard around a strategy.

    Parameters
    ----------
    config : SupervisorConfig
        Limits and timeouts.
    strategy : Strategy
        The selected strategy (LQR, LMPC or NMPC).
    fallback : Strategy
        The fallback law: the LQR designed with ``strategy.config`` (the controller gives
        the switcher's, :meth:`rwbike_control.switching.StrategySwitcher.fallback`).

    Raises
    ------
    ValueError
        If ``config`` or a strategy has the wrong type, or the fallback is designed for
        another configuration than the strategy.
    """

    def __init__(self, config: SupervisorConfig, strategy: Strategy, fallback: Strategy):
        if not isinstance(config, SupervisorConfig):
            raise ValueError(f'config must be a SupervisorConfig, got {type(config).__name__}')
        self.config = config
        self._limit = config.voltage_limit_v
        self._stale_ns = _ns(config.stale_timeout_s)
        self._fall_ns = _ns(config.fall_time_s)
        self._stamp_reset_ns = _ns(config.stamp_reset_s)
        self._arm_rad = math.radians(config.arm_tilt_limit_deg)
        self._recoverable_rad = math.radians(config.recoverable_tilt_deg)
        self._fall_rad = math.radians(config.fall_tilt_limit_deg)
        self._counters: Counter[str] = Counter()
        self._rule = FallbackRule(strategy, fallback, config, self._counters)

        self._mode = SupervisorState.DISARMED
        self._arm_inhibited = not config.auto_arm
        self._last_now_ns: int | None = None
        self._fresh_ns: dict[str, int] = {}      # arrival time of the last accepted sample
        self._stamp_ns: dict[str, int] = {}      # stamp of the last accepted sample
        self._pending_reset = False              # reported by the next tick
        self._need_strategy_reset = True         # reset warm starts before the next solve
        self._last_voltage = 0.0
        self._last_state: np.ndarray | None = None   # the last tick's state, if valid
        self._not_ready: tuple = ()                  # the last tick's sources not ready
        self._over_since_ns: int | None = None

    # -- strategy selection --

    @property
    def strategy(self) -> Strategy:
        """The selected strategy."""
        return self._rule.strategy

    @property
    def fallback(self) -> Strategy:
        """The fallback strategy (LQR)."""
        return self._rule.fallback

    @property
    def state(self) -> SupervisorState:
        """The current supervisor state."""
        return self._mode

    def counters(self) -> dict[str, int]:
        """A copy of the counters (see :class:`SupervisorOutput`)."""
        return dict(self._counters)

    def set_strategy(self, strategy: Strategy, fallback: Strategy) -> None:
        """Select another strategy (and its fallback); it takes over at the next tick, bumpless.

        Before its first solve it is reset from that tick's measured state and the last
        applied voltage; failure counts and a latched fallback are cleared.

        Raises
        ------
        ValueError
            As the constructor: not Strategies, or the fallback of another configuration.
        """
        self._rule.select(strategy, fallback)
        self._need_strategy_reset = True

    def set_voltage_limit(self, voltage_limit_v: float) -> None:
        """Change the output bound (the controller's ``voltage_limit_v`` was changed).

        Raises
        ------
        ValueError
            If it is not a finite number > 0.
        """
        limit = check_positive(voltage_limit_v, 'voltage_limit_v')
        self.config = dataclasses.replace(self.config, voltage_limit_v=limit)
        self._limit = limit

    # -- time --

    def _observe_now(self, now_s: float) -> int:
        try:
            now = float(now_s)
        except (TypeError, ValueError):
            raise ValueError(f'now_s must be a number of seconds, got {now_s!r}') from None
        if not math.isfinite(now) or not 0.0 <= now < MAX_TIME_S:
            raise ValueError(f'now_s must be finite, within [0, 2**31) s, got {now_s!r}')
        now_ns = _ns(now)
        last = self._last_now_ns
        if last is not None and now_ns < last:
            # The clock went back (a looped replay with --clock): keep the ages of the
            # samples, forget the stamps, restart warm starts and the fall timer.
            shift = now_ns - last
            self._fresh_ns = {k: v + shift for k, v in self._fresh_ns.items()}
            self._time_reset()
        self._last_now_ns = now_ns
        return now_ns

    def _time_reset(self) -> None:
        self._stamp_ns.clear()
        self._pending_reset = True
        self._need_strategy_reset = True
        self._over_since_ns = None
        self._counters['time_resets'] += 1

    # -- inputs --

    def input_sample(self, source: str, stamp_s: float, now_s: float, ok: bool = True,
                     reason: str = '') -> SampleVerdict:
        """Judge one sample of ``source`` and remember when the last good one arrived.

        Parameters
        ----------
        source : str
            One of :data:`rwbike_control.sensing.SOURCES`.
        stamp_s : float
            The sample's header stamp (s).
        now_s : float
            The node's clock at arrival (s).
        ok : bool
            False when the values are bad (:func:`rwbike_control.samples.values_problem`).
        reason : str
            Why not ok (a ``REASON_*`` of :mod:`rwbike_control.samples`); counted as
            ``input_rejected:<source>:<reason>``.

        Returns
        -------
        SampleVerdict

        Raises
        ------
        ValueError
            Unknown ``source`` or non-finite ``now_s`` (programming errors, not data).
        """
        if source not in SOURCES:
            raise ValueError(f'unknown input source {source!r}; allowed: {list(SOURCES)}')
        resets_before = self._counters['time_resets']
        now_ns = self._observe_now(now_s)
        why = ''
        stamp_ns = None
        if not ok:
            why = str(reason) if reason else REASON_INVALID
        else:
            try:
                stamp = float(stamp_s)
            except (TypeError, ValueError):
                stamp = math.nan
            if not math.isfinite(stamp):
                why = REASON_STAMP_NOT_FINITE
            elif not 0.0 <= stamp < MAX_TIME_S:
                why = REASON_STAMP_OUT_OF_RANGE
            else:
                stamp_ns = _ns(stamp)
                last = self._stamp_ns.get(source)
                if last is not None and stamp_ns == last:
                    why = REASON_STAMP_REPEATED
                elif last is not None and last - stamp_ns > self._stamp_reset_ns:
                    self._time_reset()   # the source restarted its time: keep the sample
                elif last is not None and stamp_ns < last:
                    why = REASON_STAMP_BACKWARDS
        reset = self._counters['time_resets'] != resets_before
        if why:
            counter = f'input_rejected:{source}:{why}'
            self._counters[counter] += 1
            return SampleVerdict(accepted=False, reason=why, reset=reset, counter=counter)
        self._stamp_ns[source] = stamp_ns
        self._fresh_ns[source] = now_ns
        return SampleVerdict(accepted=True, reset=reset)

    def _stale_sources(self, now_ns: int) -> list[str]:
        stale = []
        for source in self.config.required_sources:
            fresh = self._fresh_ns.get(source)
            if fresh is None or now_ns - fresh > self._stale_ns:
                stale.append(source)
        return stale

    def source_ages_s(self, now_s: float) -> dict[str, float | None]:
        """Age (s) of the last accepted sample of each required source (None: never)."""
        now_ns = self._observe_now(now_s)
        return {s: (None if s not in self._fresh_ns else (now_ns - self._fresh_ns[s]) * 1e-9)
                for s in self.config.required_sources}

    # -- arming --

    def request_arm(self, now_s: float) -> tuple[bool, str]:
        """Arm on request (the ``arm`` service); also clears a latched FALLEN.

        Parameters
        ----------
        now_s : float
            The node's clock (s).

        Returns
        -------
        (success, message) : tuple of (bool, str)
            Refused, with the reason, when a required source is stale, no valid state has
            been seen, or ``|tilt| >= arm_tilt_limit_deg``.
        """
        now_ns = self._observe_now(now_s)
        stale = self._stale_sources(now_ns)
        refusal = ''
        if stale:
            refusal = (f'refused: no fresh data from {", ".join(stale)} (needed within '
                       f'{self.config.stale_timeout_s:g} s)')
        elif self._not_ready:
            refusal = (f'refused: {", ".join(self._not_ready)} not valid yet (the filter is '
                       'still calibrating)')
        elif self._last_state is None:
            refusal = 'refused: no valid state received yet'
        else:
            tilt_deg = math.degrees(abs(float(self._last_state[0])))
            if tilt_deg >= self.config.arm_tilt_limit_deg:
                refusal = (f'refused: tilt {tilt_deg:.2f} deg is not near upright (arming '
                           f'needs |tilt| < {self.config.arm_tilt_limit_deg:g} deg)')
        if refusal:
            self._counters['arm_refused'] += 1
            return False, refusal
        self._arm_inhibited = False
        if self._mode is SupervisorState.ARMED:
            return True, 'already armed'
        previous = self._mode
        self._arm()
        return True, f'armed (was {previous.value.lower()})'

    def request_disarm(self, now_s: float) -> tuple[bool, str]:
        """Disarm (0 V) until the next arm request; auto-arm does not re-arm.

        Returns
        -------
        (success, message) : tuple of (bool, str)
        """
        self._observe_now(now_s)
        self._arm_inhibited = True
        if self._mode is SupervisorState.DISARMED:
            return True, 'already disarmed'
        self._mode = SupervisorState.DISARMED
        self._last_voltage = 0.0
        return True, 'disarmed'

    def _arm(self) -> None:
        self._mode = SupervisorState.ARMED
        self._counters['arms'] += 1
        self._after_motor_off()

    def _after_motor_off(self) -> None:
        # The motor was off: the strategies restart from the state and 0 V.
        self._last_voltage = 0.0
        self._need_strategy_reset = True
        self._over_since_ns = None

    # -- the tick --

    def tick(self, now_s: float, state, not_ready=()) -> SupervisorOutput:
        """Decide the command for this control period.

        Parameters
        ----------
        now_s : float
            The node's clock (s).
        state : array_like, shape (4,), or None
            The measured state ``[tilt, tilt_rate, wheel_angle, wheel_speed]``; None or a
            non-finite state is a fault, never an exception.
        not_ready : iterable of str
            Required sources whose newest sample is not yet valid (``not_ready:<source>``
            faults: 0 V, no arming).

        Returns
        -------
        SupervisorOutput

        Raises
        ------
        ValueError
            Only for a non-finite ``now_s`` (a programming error).
        """
        now_ns = self._observe_now(now_s)
        reset, self._pending_reset = self._pending_reset, False
        faults = [f'stale:{s}' for s in self._stale_sources(now_ns)]
        self._not_ready = tuple(str(s) for s in not_ready)
        faults += [f'{FAULT_NOT_READY}:{s}' for s in self._not_ready]
        x = self._valid_state(state)
        if x is None:
            faults.append(FAULT_INVALID_STATE)
        self._last_state = x
        data_ok = not faults

        voltage, active, fallback, result, detail = 0.0, 'none', False, None, ''
        if self._mode is SupervisorState.FALLEN:
            faults.append(FAULT_FALLEN)
        elif not data_ok:
            self._over_since_ns = None
            if self._mode is SupervisorState.ARMED:
                self._mode = SupervisorState.FAULT
                self._counters['faults'] += 1
        else:
            tilt = abs(float(x[0]))
            if self._mode is SupervisorState.DISARMED:
                self._over_since_ns = None
                if not self._arm_inhibited and tilt < self._arm_rad:
                    self._arm()
            elif self._falling(now_ns, tilt):
                self._mode = SupervisorState.FALLEN
                self._counters['falls'] += 1
                faults.append(FAULT_FALLEN)
            elif self._mode is SupervisorState.FAULT:
                if tilt <= self._recoverable_rad:
                    self._mode = SupervisorState.ARMED
                    self._counters['recoveries'] += 1
                    self._after_motor_off()
                else:
                    faults.append(FAULT_TILT_UNRECOVERABLE)
            if self._mode is SupervisorState.ARMED:
                reset_v, self._need_strategy_reset = (
                    self._last_voltage if self._need_strategy_reset else None), False
                voltage, active, fallback, result, detail, more = self._rule.command(x, reset_v)
                faults.extend(more)

        voltage = self._guard(voltage)
        self._last_voltage = voltage
        return SupervisorOutput(
            voltage=voltage, state=self._mode, active=active, selected=self._rule.strategy.name,
            fallback=fallback, faults=tuple(faults), reset=reset, result=result,
            detail=detail, counters=types.MappingProxyType(dict(self._counters)))

    @staticmethod
    def _valid_state(state) -> np.ndarray | None:
        if state is None:
            return None
        try:
            x = np.array(state, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return None
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            return None
        return x

    def _falling(self, now_ns: int, tilt: float) -> bool:
        if tilt <= self._fall_rad:
            self._over_since_ns = None
            return False
        if self._over_since_ns is None:
            self._over_since_ns = now_ns
        return now_ns - self._over_since_ns > self._fall_ns

    def _guard(self, voltage) -> float:
        try:
            v = float(voltage)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v):
            self._counters['output_guard:non_finite'] += 1
            return 0.0
        if v > self._limit or v < -self._limit:
            self._counters['output_guard:clamped'] += 1
            return math.copysign(self._limit, v)
        return v
