"""What the supervisor decides: its states, the verdict on a sample, the output of a tick.

Pure data (no ROS): :class:`SupervisorState`, :class:`SampleVerdict` (from
:meth:`rwbike_control.supervisor.Supervisor.input_sample`), :class:`SupervisorOutput` (from
:meth:`~rwbike_control.supervisor.Supervisor.tick`) with the level, message and values the
controller's ``/diagnostics`` carry (``docs/nodes.md``), and the names of the faults.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field

from .strategies.base import ControlResult

# Faults reported in SupervisorOutput.faults (besides 'stale:<source>' and
# 'strategy_failure:<reason>').
FAULT_INVALID_STATE = 'invalid_state'
FAULT_NOT_READY = 'not_ready'       # 'not_ready:<source>': a fresh sample, not yet valid
FAULT_TILT_UNRECOVERABLE = 'tilt_beyond_recoverable'
FAULT_FALLEN = 'fallen'
FAULT_FALLBACK_LATCHED = 'fallback_latched'
FAULT_FALLBACK_FAILED = 'fallback_failed'


class SupervisorState(str, enum.Enum):
    """What the supervisor lets the motor do."""

    DISARMED = 'DISARMED'   # 0 V; waiting for auto-arm or an arm request
    ARMED = 'ARMED'         # the strategy (or its LQR fallback) drives the motor
    FAULT = 'FAULT'         # 0 V; stale or invalid input; clears by itself
    FALLEN = 'FALLEN'       # 0 V; latched until an arm request while upright


@dataclass(frozen=True)
class SampleVerdict:
    """What :meth:`Supervisor.input_sample` decided about one sample.

    Attributes
    ----------
    accepted : bool
        True: use the sample. False: drop it (it was counted).
    reason : str
        Why it was dropped ('' when accepted).
    reset : bool
        Time jumped back (looped replay): reset the filter before using the sample.
    counter : str
        The counter the rejection was counted in, ``input_rejected:<source>:<reason>``
        ('' when accepted); a good key for :class:`BurstLog`.
    """

    accepted: bool
    reason: str = ''
    reset: bool = False
    counter: str = ''


@dataclass(frozen=True)
class SupervisorOutput:
    """The result of one :meth:`Supervisor.tick`.

    Attributes
    ----------
    voltage : float
        The command to publish (V): finite, within ±voltage_limit_v, 0 unless ARMED.
    state : SupervisorState
    active : str
        The strategy whose command is applied ('lqr', 'lmpc', 'nmpc'), or 'none'.
    selected : str
        The strategy chosen by the ``strategy`` parameter (active unless falling back).
    fallback : bool
        True when the LQR fallback's command is applied instead of the selected one.
    faults : tuple of str
        The conditions present at this tick, e.g. ``('stale:imu',)``; empty when all is well.
    reset : bool
        Time jumped back since the last tick (the strategies' warm starts were reset).
    result : ControlResult or None
        What the selected strategy returned this tick (also as a shadow), or None.
    detail : str
        A sentence about this tick's failure, if any (e.g. the exception), for the log.
    counters : mapping of str to int
        Totals since start: ``input_rejected:<source>:<reason>``,
        ``strategy_failure:<name>:<reason>``, ``shadow_failure:<name>:<reason>``,
        ``fallback_ticks``, ``fallback_latched``, ``fallback_released``, ``arms``,
        ``arm_refused``, ``faults``, ``recoveries``, ``falls``, ``time_resets``,
        ``output_guard:non_finite``, ``output_guard:clamped``.
    """

    voltage: float
    state: SupervisorState
    active: str
    selected: str
    fallback: bool
    faults: tuple = ()
    reset: bool = False
    result: ControlResult | None = None
    detail: str = ''
    counters: Mapping[str, int] = field(default_factory=dict, hash=False, compare=False)

    @property
    def fault_text(self) -> str:
        """The faults as one comma-separated string ('' when none)."""
        return ','.join(self.faults)

    @property
    def level(self) -> str:
        """Diagnostic level: 'OK', 'WARN' (falling back, or disarmed with faults) or 'ERROR'."""
        if self.state in (SupervisorState.FAULT, SupervisorState.FALLEN):
            return 'ERROR'
        if self.fallback or self.faults:
            return 'WARN'
        return 'OK'

    @property
    def message(self) -> str:
        """A one-line summary for ``DiagnosticStatus.message``."""
        if self.state is SupervisorState.ARMED:
            text = f'armed, {self.active}'
            if self.fallback:
                text += f' fallback for {self.selected}'
        elif self.state is SupervisorState.FALLEN:
            text = 'fallen: motor off until re-armed upright'
        elif self.state is SupervisorState.FAULT:
            text = 'fault: motor off'
        else:
            text = 'disarmed: motor off'
        return f'{text} ({self.fault_text})' if self.faults else text

    def diagnostic_values(self) -> dict[str, object]:
        """Key/value pairs for ``/diagnostics`` besides the strategy and fault keys.

        The node adds ``DIAG_KEY_STRATEGY: active`` and ``DIAG_KEY_FAULT: fault_text`` from
        ``rwbike_msgs_py.contract`` (this core does not import ROS).
        """
        values: dict[str, object] = {
            'supervisor_state': self.state.value,
            'selected_strategy': self.selected,
            'fallback': 'true' if self.fallback else 'false',
            'voltage_v': self.voltage,
        }
        if self.result is not None:
            values['solve_time_s'] = self.result.solve_time_s
            values['solver_status'] = self.result.status
            values['solver_iterations'] = self.result.iterations
        values.update(sorted(self.counters.items()))
        return values
