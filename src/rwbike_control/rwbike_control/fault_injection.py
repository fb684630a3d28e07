"""The controller's wrapper around its strategy: solve timing and injected faults (no ROS).

:class:`FaultInjectingStrategy` wraps a real strategy (LQR, LMPC, NMPC). It does two things:

**Solve timing** (``solve_clock``). The supervisor judges a deadline overrun on
``ControlResult.solve_time_s``. ``'wall'`` keeps the strategy's own wall-clock measurement
(``time.perf_counter``): right in realtime, where the motor waits for the command. ``'cpu'``
reports the CPU time of the calling thread over the solve (``time.thread_time``): right in
lockstep, where the simulation waits for the command and a solve that the host's load merely
pre-empted has not overrun anything. (On this 2-core VM a 0.3 ms NMPC solve measures over
7 ms of wall time about once in 3000 solves; judged on the wall clock, that would make a
lockstep run fall back to LQR at random and no longer repeat exactly.)

**Fault injection** (``mode``), a test and diagnostic tool that makes every solve look like
one of the faults the supervisor (:mod:`rwbike_control.supervisor`) must handle:

- ``'none'``: the wrapped strategy's result, unchanged (apart from the timing above).
- ``'fail'``: the wrapped strategy really solves, then its result reports failure
  (``success=False``, status ``injected_failure (<status>)``), as an MPC whose solver did
  not converge.
- ``'slow'``: the wrapped strategy really solves, then the wrapper keeps the thread busy for
  ``slow_s`` more (a busy wait, not a sleep, so that the delay counts on both clocks, as a
  solver that computes for too long); the reported ``solve_time_s`` includes it, so the
  solve overruns any budget shorter than ``slow_s``.

The controller node exposes the mode as its ``fault_injection`` parameter, so that fault
tests and an operator can check the fallback path on a running loop. It is never meant for
normal operation.
"""

from __future__ import annotations

import dataclasses
import math
import time

from rwbike_control.strategies.base import ControlResult, Strategy

#: Values of :attr:`FaultInjectingStrategy.mode` (and of the node's ``fault_injection``).
FAULT_INJECTION_MODES = ('none', 'fail', 'slow')
#: Values of ``solve_clock``: how ``solve_time_s`` is measured.
SOLVE_CLOCKS = ('wall', 'cpu')


def check_mode(mode: str) -> str:
    """Return ``mode`` if it is one of :data:`FAULT_INJECTION_MODES`; ValueError otherwise."""
    if mode not in FAULT_INJECTION_MODES:
        raise ValueError(f'unknown fault injection {mode!r}; allowed: '
                         f'{list(FAULT_INJECTION_MODES)}')
    return mode


class FaultInjectingStrategy(Strategy):
    """A real strategy whose results can be made to fail or to overrun.

    Parameters
    ----------
    inner : Strategy
        The strategy that really computes the command.
    mode : {'none', 'fail', 'slow'}
        The fault to inject (changeable at any time through :attr:`mode`).
    slow_s : float, optional
        How long ``'slow'`` keeps busy after the solve (s), > 0; by default the control
        period ``inner.config.dt_s`` (beyond the supervisor's default budget of 70 % of it).
    solve_clock : {'wall', 'cpu'}
        How ``solve_time_s`` is measured (see the module docstring).

    Raises
    ------
    ValueError
        If ``inner`` is not a Strategy, or ``mode``, ``slow_s`` or ``solve_clock`` is not
        allowed.
    """

    def __init__(self, inner: Strategy, mode: str = 'none', slow_s: float | None = None,
                 solve_clock: str = 'wall'):
        if not isinstance(inner, Strategy):
            raise ValueError(f'inner must be a Strategy, got {type(inner).__name__}')
        if solve_clock not in SOLVE_CLOCKS:
            raise ValueError(f'unknown solve_clock {solve_clock!r}; allowed: '
                             f'{list(SOLVE_CLOCKS)}')
        super().__init__(inner.config)
        self.inner = inner
        self.mode = mode
        self.slow_s = inner.config.dt_s if slow_s is None else slow_s
        self.solve_clock = solve_clock
        #: Solves whose result was made to fail or to overrun.
        self.injected = 0

    @property
    def name(self) -> str:  # the wrapped strategy's name: diagnostics show 'lmpc', not a wrapper
        return self.inner.name

    @property
    def mode(self) -> str:
        """The injected fault: 'none', 'fail' or 'slow'."""
        return self._mode

    @mode.setter
    def mode(self, mode: str) -> None:
        self._mode = check_mode(mode)

    @property
    def slow_s(self) -> float:
        """The sleep of ``'slow'`` (s)."""
        return self._slow_s

    @slow_s.setter
    def slow_s(self, value: float) -> None:
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = math.nan
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f'slow_s must be a finite number > 0 (s), got {value!r}')
        self._slow_s = v

    def compute(self, state) -> ControlResult:
        """The wrapped strategy's result, timed on ``solve_clock``, with the fault applied."""
        mode = self._mode
        cpu = self.solve_clock == 'cpu'
        clock = time.thread_time if cpu else time.perf_counter
        start = clock()
        result = self.inner.compute(state)
        changes = {}
        if mode == 'fail':
            changes = {'success': False, 'status': f'injected_failure ({result.status})'}
        elif mode == 'slow':
            busy_start = clock()
            while clock() - busy_start < self._slow_s:
                pass   # busy, not asleep: the delay counts in CPU time too
            changes = {'status': f'injected_delay ({result.status})',
                       'solve_time_s': clock() - start}
        if mode != 'none':
            self.injected += 1
        if cpu and 'solve_time_s' not in changes:
            changes['solve_time_s'] = clock() - start
        return dataclasses.replace(result, **changes) if changes else result

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        """Reset the wrapped strategy's warm start."""
        self.inner.reset(state, last_voltage)
