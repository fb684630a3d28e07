"""How far each strategy recovers in the offline closed loop (pure, no ROS).

A *case* is one closed-loop run: a strategy designed on the controller's model, a plant
(possibly another model: model errors), an initial state, a sensing (``ideal``: the true
state, :func:`rwbike_control.closed_loop.simulate`; ``imu``: the filtered IMU and the
encoder, :func:`rwbike_control.recovery.sensed.simulate_imu`) and an input delay in
control ticks (:class:`DelayedStrategy`). Its outcome is judged by :class:`RecoveryCriterion`.
:func:`strategy_limit` bisects the initial tilt from rest of a case, over the same bracket
as :func:`rwbike_control.recovery.physical.physical_limit`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from rwbike_plant.model import BikeParameters

from .. import closed_loop
from ..sensing import check_sensing
from ..strategies import ControlResult, Strategy
from .bisection import DEFAULT_RESOLUTION_DEG, Bracket, bisect
from .physical import rest_state, static_tilt_bound_deg
from .sensed import SensorSetup, simulate_imu

#: Outcomes of a run.
RECOVERED = 'recovered'
FELL = 'fell'
UNSETTLED = 'unsettled'
OUTCOMES = (RECOVERED, FELL, UNSETTLED)

#: Default length of a recovery run (s): near the limit the bike spends about 2 s close to
#: upright with the wheel fast before it is brought to rest, and settles within 5 s.
DEFAULT_DURATION_S = 6.0


@dataclass(frozen=True)
class RecoveryCriterion:
    """When a run counts as recovered.

    Attributes
    ----------
    settle_tilt_deg : float
        Over the last ``window_s`` of the run ``|tilt|`` stays within this (°).
    window_s : float
        The final window (s).
    fall_tilt_deg : float
        A run whose ``|tilt|`` ever exceeds this fell (°): the supervisor's fall limit.
    """

    settle_tilt_deg: float = 0.25
    window_s: float = 1.0
    fall_tilt_deg: float = 25.0

    def __post_init__(self):
        for name in ('settle_tilt_deg', 'window_s', 'fall_tilt_deg'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')

    def outcome(self, t, tilt) -> str:
        """``'fell'``, ``'recovered'`` or ``'unsettled'`` for a tilt signal (rad) at ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        tilt = np.abs(np.asarray(tilt, dtype=float))
        if not np.all(np.isfinite(tilt)) or np.max(tilt) > math.radians(self.fall_tilt_deg):
            return FELL
        tail = tilt[t >= t[-1] - self.window_s]
        return RECOVERED if np.max(tail) <= math.radians(self.settle_tilt_deg) else UNSETTLED


class DelayedStrategy(Strategy):
    """``inner`` with its command applied ``ticks`` control periods late.

    The command computed at ``t_k`` is returned at ``t_{k+ticks}``; before that the
    strategy returns 0 V (a motor not yet driven). ``reset`` empties the queue.
    """

    def __init__(self, inner: Strategy, ticks: int):
        if isinstance(ticks, bool) or not isinstance(ticks, (int, np.integer)) or ticks < 0:
            raise ValueError(f'delay ticks must be an integer >= 0, got {ticks!r}')
        super().__init__(inner.config)
        self.inner = inner
        self.name = inner.name
        self.ticks = int(ticks)
        self._queue: deque = deque()

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        self.inner.reset(state, last_voltage)
        self._queue = deque(ControlResult(voltage=0.0, status='delayed')
                            for _ in range(self.ticks))

    def compute(self, state) -> ControlResult:
        self._queue.append(self.inner.compute(state))
        return self._queue.popleft()


@dataclass(frozen=True)
class CaseRun:
    """What one closed-loop case gave.

    Attributes
    ----------
    outcome : str
        One of :data:`OUTCOMES`.
    max_abs_tilt_deg, final_tilt_deg, final_wheel_speed_rad_s : float
    max_abs_voltage_v : float
    failures : int
        Control instants at which the strategy reported a failure.
    t : numpy.ndarray
    tilt : numpy.ndarray
        The true tilt (rad) at ``t``.
    """

    outcome: str
    max_abs_tilt_deg: float
    final_tilt_deg: float
    final_wheel_speed_rad_s: float
    max_abs_voltage_v: float
    failures: int
    t: np.ndarray
    tilt: np.ndarray

    @property
    def recovered(self) -> bool:
        """``outcome == 'recovered'``."""
        return self.outcome == RECOVERED


def run_case(strategy: Strategy, x0, plant: BikeParameters, sensing: str = 'ideal',
             duration_s: float = DEFAULT_DURATION_S, voltage_limit_v: float = 12.0,
             delay_ticks: int = 0, noise_seed: int = 0,
             criterion: RecoveryCriterion | None = None,
             sensors_setup: SensorSetup | None = None) -> CaseRun:
    """Run one case (see the module docstring) and judge it.

    Parameters
    ----------
    strategy : Strategy
        Designed on the controller's model, at the loop's control period; reset before.
    x0 : array_like, shape (4,)
    plant : BikeParameters
        The plant's model.
    sensing : {'ideal', 'imu'}
    duration_s, voltage_limit_v : float
    delay_ticks : int
        Input delay in control periods (≥ 0).
    noise_seed : int
        IMU noise seed (imu sensing only).
    criterion : RecoveryCriterion, optional
    sensors_setup : SensorSetup, optional
        IMU settings (imu sensing only).
    """
    check_sensing(sensing)
    criterion = RecoveryCriterion() if criterion is None else criterion
    law = DelayedStrategy(strategy, delay_ticks) if delay_ticks else strategy
    dt = strategy.config.dt_s
    if sensing == 'ideal':
        traj = closed_loop.simulate(law, x0, duration_s=duration_s, params=plant,
                                    control_period_s=dt, voltage_limit_v=voltage_limit_v)
        t, x, volts = traj.t, traj.x, traj.v_control
        failures = int(np.count_nonzero(~traj.success))
    else:
        run = simulate_imu(law, x0, duration_s, plant, control_period_s=dt,
                           voltage_limit_v=voltage_limit_v, noise_seed=noise_seed,
                           sensors_setup=sensors_setup)
        t, x, volts, failures = run.t, run.x, run.v_control, run.failures
    tilt = x[:, 0]
    finite = bool(np.all(np.isfinite(x)))
    return CaseRun(
        outcome=criterion.outcome(t, tilt) if finite else FELL,
        max_abs_tilt_deg=math.degrees(float(np.max(np.abs(tilt)))) if finite else math.inf,
        final_tilt_deg=math.degrees(float(tilt[-1])),
        final_wheel_speed_rad_s=float(x[-1, 3]),
        max_abs_voltage_v=float(np.max(np.abs(volts))) if volts.size else 0.0,
        failures=failures, t=t, tilt=tilt)


def strategy_limit(strategy: Strategy, plant: BikeParameters, sensing: str = 'ideal',
                   voltage_limit_v: float = 12.0, delay_ticks: int = 0,
                   duration_s: float = DEFAULT_DURATION_S, noise_seed: int = 0,
                   resolution_deg: float = DEFAULT_RESOLUTION_DEG,
                   upper_deg: float | None = None,
                   criterion: RecoveryCriterion | None = None) -> Bracket:
    """The largest tilt from rest (°) from which ``strategy`` recovers on ``plant``.

    Bisection over ``[0, upper_deg]`` (default: the static bound of the plant and voltage,
    the same bracket as the physical limit) of :func:`run_case` from
    ``[radians(tilt), 0, 0, 0]``.
    """
    upper = (static_tilt_bound_deg(plant, voltage_limit_v) if upper_deg is None
             else float(upper_deg))

    def recovers(tilt_deg: float) -> bool:
        return run_case(strategy, rest_state(tilt_deg), plant, sensing, duration_s,
                        voltage_limit_v, delay_ticks, noise_seed, criterion).recovered

    return bisect(recovers, 0.0, upper, resolution_deg)
