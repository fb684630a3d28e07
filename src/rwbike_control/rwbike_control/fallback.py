"""The fallback rule of the supervisor: the selected strategy, or the LQR, at an armed tick.

A pure core (no ROS). Each armed tick the selected strategy is solved; a solve that raises,
returns no :class:`~rwbike_control.strategies.base.ControlResult`, a non-finite voltage,
reports failure or takes longer than the solve budget is replaced by the fallback's command
(the LQR of the same design, the switcher's). After ``latch_after_failures`` failures in a
row the fallback is latched: the selected strategy is still solved as a shadow (its output
unused) and takes over again after ``resume_after_good`` good shadow solves in a row
(``docs/nodes.md``, "The supervisor"). Used by :class:`rwbike_control.supervisor.Supervisor`,
which owns the counters it adds to.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from .strategies.base import ControlResult, Strategy
from .supervisor_config import SupervisorConfig
from .supervisor_output import FAULT_FALLBACK_FAILED, FAULT_FALLBACK_LATCHED


def _checked_pair(strategy: Strategy, fallback: Strategy) -> tuple[Strategy, Strategy]:
    for name, value in (('strategy', strategy), ('fallback', fallback)):
        if not isinstance(value, Strategy):
            raise ValueError(f'{name} must be a Strategy, got {type(value).__name__}')
    if fallback.config != strategy.config:
        raise ValueError(f'the fallback ({fallback.name}) must be designed with the '
                         f'configuration of the strategy ({strategy.name})')
    return strategy, fallback


class FallbackRule:
    """The selected strategy, its fallback, and the latch between them.

    Parameters
    ----------
    strategy, fallback : Strategy
        The selected strategy and the LQR of its configuration.
    config : SupervisorConfig
        ``solve_budget_s``, ``latch_after_failures``, ``resume_after_good``.
    counters : collections.Counter
        Where ``strategy_failure:*``, ``shadow_failure:*`` and ``fallback_*`` are counted.

    Raises
    ------
    ValueError
        As :meth:`select`.
    """

    def __init__(self, strategy: Strategy, fallback: Strategy, config: SupervisorConfig,
                 counters: Counter):
        self._budget_s = config.solve_budget_s
        self._latch_after = config.latch_after_failures
        self._resume_after = config.resume_after_good
        self._counters = counters
        self.select(strategy, fallback)

    def select(self, strategy: Strategy, fallback: Strategy) -> None:
        """Use ``strategy`` with ``fallback`` from now on; failure counts and latch cleared.

        Raises
        ------
        ValueError
            If either is not a Strategy, or the fallback is of another configuration.
        """
        self.strategy, self.fallback = _checked_pair(strategy, fallback)
        self._consecutive_failures = 0
        self._latched = False
        self._shadow_good = 0

    def _solve(self, strategy: Strategy, x: np.ndarray
               ) -> tuple[ControlResult | None, str, str]:
        """Run ``strategy`` at ``x``: (result, failure reason or '', detail)."""
        name = strategy.name or type(strategy).__name__
        try:
            result = strategy.compute(x.copy())
        except Exception as exc:  # noqa: BLE001 - a strategy's exception must never propagate
            return None, 'exception', f'{name} raised {type(exc).__name__}: {exc}'
        if not isinstance(result, ControlResult):
            return None, 'bad_result', f'{name} returned {type(result).__name__}'
        try:
            v = float(result.voltage)
            solve_time = float(result.solve_time_s)
        except (TypeError, ValueError):
            return result, 'bad_result', f'{name} returned a non-numeric voltage or time'
        if not math.isfinite(v):
            return result, 'non_finite', f'{name} returned voltage {v}'
        if not result.success:
            return result, 'failed', f'{name} reported failure ({result.status})'
        if not math.isfinite(solve_time) or solve_time > self._budget_s:
            return result, 'overrun', (f'{name} took {solve_time * 1e3:.2f} ms, budget '
                                       f'{self._budget_s * 1e3:.2f} ms')
        return result, '', ''

    def _reset_strategy(self, strategy: Strategy, x: np.ndarray, voltage: float) -> str:
        try:
            strategy.reset(x.copy(), float(voltage))
        except Exception as exc:  # noqa: BLE001 - never propagate
            self._counters[f'strategy_failure:{strategy.name}:reset_exception'] += 1
            return f'{strategy.name}.reset raised {type(exc).__name__}: {exc}'
        return ''

    def _fallback_command(self, x: np.ndarray) -> tuple[float, str]:
        result, why, detail = self._solve(self.fallback, x)
        if why:
            self._counters[f'strategy_failure:{self.fallback.name}:{why}'] += 1
        if why and why != 'overrun':   # a slow LQR command is still the best there is
            return 0.0, detail
        return float(result.voltage), ''

    def command(self, x: np.ndarray, reset_voltage: float | None = None):
        """The command of an armed tick: the selected strategy's, or the fallback's.

        Parameters
        ----------
        x : numpy.ndarray, shape (4,)
            The (valid) measured state.
        reset_voltage : float or None
            Not None: reset both strategies' warm starts from ``x`` and this last applied
            voltage first (the motor was off, or time went back).

        Returns
        -------
        (voltage, active, fallback, result, detail, faults)
            The command (V, not yet guarded), the name of the strategy whose command it is
            (``'none'`` when the fallback failed too), whether it is the fallback's, the
            selected strategy's :class:`ControlResult` (or None), a sentence about this
            tick's failures ('' if none) and the faults to report.
        """
        details = []
        if reset_voltage is not None:
            for strategy in (self.strategy, self.fallback):
                note = self._reset_strategy(strategy, x, reset_voltage)
                if note:
                    details.append(note)
        name = self.strategy.name
        result, why, detail = self._solve(self.strategy, x)
        if detail:
            details.append(detail)
        faults = []
        if not self._latched and not why:
            self._consecutive_failures = 0
            return float(result.voltage), name, False, result, '; '.join(details), faults

        voltage, fb_detail = self._fallback_command(x)
        if fb_detail:
            details.append(fb_detail)
            faults.append(FAULT_FALLBACK_FAILED)
        self._counters['fallback_ticks'] += 1
        if not self._latched:
            self._counters[f'strategy_failure:{name}:{why}'] += 1
            faults.append(f'strategy_failure:{why}')
            self._consecutive_failures += 1
            if self._consecutive_failures >= self._latch_after:
                self._latched = True
                self._shadow_good = 0
                self._counters['fallback_latched'] += 1
                # Give the shadow a fresh start from here rather than the warm start that
                # kept failing.
                note = self._reset_strategy(self.strategy, x, voltage)
                if note:
                    details.append(note)
        elif why:
            self._counters[f'shadow_failure:{name}:{why}'] += 1
            self._shadow_good = 0
        else:
            self._shadow_good += 1
            if self._shadow_good >= self._resume_after:
                self._latched = False   # the selected strategy is applied from next tick
                self._consecutive_failures = 0
                self._counters['fallback_released'] += 1
        if self._latched:
            faults.append(FAULT_FALLBACK_LATCHED)
        active = 'none' if fb_detail else self.fallback.name
        return voltage, active, True, result, '; '.join(details), faults
