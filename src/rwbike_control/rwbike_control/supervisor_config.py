"""The supervisor's limits and timeouts: :class:`SupervisorConfig` (a pure core, no ROS).

The controller node builds it from its read-only parameters
(:func:`rwbike_control.control_loop.supervisor_config`); what each limit does is
:mod:`rwbike_control.supervisor` and ``docs/nodes.md`` ("The supervisor").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.model import check_positive

from .sensing import REQUIRED_SOURCES, SOURCES
from .strategies.base import PAPER_VOLTAGE_LIMIT_V


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
    return int(value)


@dataclass(frozen=True)
class SupervisorConfig:
    """Limits and timeouts of the supervisor.

    Attributes
    ----------
    required_sources : tuple of str
        Inputs that must be fresh to drive the motor
        (:data:`rwbike_control.sensing.REQUIRED_SOURCES`).
    control_period_s : float
        The control period δ (s), > 0.
    voltage_limit_v : float
        Output bound: ``|V| <= voltage_limit_v`` (V), > 0.
    auto_arm : bool
        Arm by itself at start-up once the data is fresh and the bike is near upright.
    arm_tilt_limit_deg : float
        Arming needs ``|tilt| < arm_tilt_limit_deg`` (°). Default 5°: the paper's cases
        start at up to 3°.
    recoverable_tilt_deg : float
        A fault clears by itself only while ``|tilt| <= recoverable_tilt_deg`` (°);
        default 3.5°. Not the physical limit: from rest that is 3.10° (``rwbike
        recoverable``), but a bike moving back towards upright is recoverable from further
        out (the recoverable states are a strip around the stable manifold, not a tilt
        band), and resuming control of a lost bike costs no more than the 0 V it gets
        otherwise, so the threshold is kept generous (docs/recoverability.md).
    stale_timeout_s : float
        A required source whose last accepted sample arrived longer ago than this is
        stale (s).
    fall_tilt_limit_deg : float
        Tilt beyond which the bike is falling (°).
    fall_time_s : float
        The tilt must stay beyond ``fall_tilt_limit_deg`` longer than this to count as a
        fall (s).
    solve_budget_s : float or None
        A solve reporting a longer ``solve_time_s`` is a deadline overrun (s); ``None``:
        70 % of ``control_period_s``.
    latch_after_failures : int
        Consecutive failures after which the LQR fallback is latched.
    resume_after_good : int
        Consecutive good shadow solves after which the selected strategy takes over again.
    stamp_reset_s : float
        A sample stamped more than this before the previous one of its source is a
        restart of time (a looped replay): kept, and a reset is reported (s). A smaller
        step back is an out-of-order sample and dropped.
    """

    required_sources: tuple = REQUIRED_SOURCES['ideal']
    control_period_s: float = CONTROL_PERIOD_S
    voltage_limit_v: float = PAPER_VOLTAGE_LIMIT_V
    auto_arm: bool = True
    arm_tilt_limit_deg: float = 5.0
    recoverable_tilt_deg: float = 3.5
    stale_timeout_s: float = 0.05
    fall_tilt_limit_deg: float = 25.0
    fall_time_s: float = 0.1
    solve_budget_s: float | None = None
    latch_after_failures: int = 3
    resume_after_good: int = 50
    stamp_reset_s: float = 1.0

    def __post_init__(self):
        sources = self.required_sources
        if isinstance(sources, str):
            sources = (sources,)
        sources = tuple(sources)
        unknown = [s for s in sources if s not in SOURCES]
        if not sources or unknown or len(set(sources)) != len(sources):
            raise ValueError(f'required_sources must be distinct names from {list(SOURCES)}, '
                             f'got {self.required_sources!r}')
        object.__setattr__(self, 'required_sources', sources)
        for name in ('control_period_s', 'voltage_limit_v', 'arm_tilt_limit_deg',
                     'recoverable_tilt_deg', 'stale_timeout_s', 'fall_tilt_limit_deg',
                     'fall_time_s', 'stamp_reset_s'):
            object.__setattr__(self, name, check_positive(getattr(self, name), name))
        if not isinstance(self.auto_arm, (bool, np.bool_)):
            raise ValueError(f'auto_arm must be true or false, got {self.auto_arm!r}')
        object.__setattr__(self, 'auto_arm', bool(self.auto_arm))
        if self.fall_tilt_limit_deg >= 90.0:
            raise ValueError(f'fall_tilt_limit_deg must be < 90, got {self.fall_tilt_limit_deg}')
        for name in ('arm_tilt_limit_deg', 'recoverable_tilt_deg'):
            if getattr(self, name) >= self.fall_tilt_limit_deg:
                raise ValueError(f'{name} ({getattr(self, name)}) must be below '
                                 f'fall_tilt_limit_deg ({self.fall_tilt_limit_deg})')
        budget = self.solve_budget_s
        budget = 0.7 * self.control_period_s if budget is None else \
            check_positive(budget, 'solve_budget_s')
        object.__setattr__(self, 'solve_budget_s', budget)
        object.__setattr__(self, 'latch_after_failures',
                           _count(self.latch_after_failures, 'latch_after_failures'))
        object.__setattr__(self, 'resume_after_good',
                           _count(self.resume_after_good, 'resume_after_good'))
