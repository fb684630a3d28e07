"""The offline closed loop: nonlinear plant + a strategy at the control rate (no ROS).

This is the reference every other path is compared with (``rwbike simulate``, ``rwbike
paper``, the benchmarks, the ROS lockstep tests). Its timing is the lockstep protocol's:
at each control instant ``t_k = k·δ`` (starting at ``t_0 = 0`` from ``x0``) the strategy
sees the true state, its voltage is saturated and held over ``[t_k, t_k + δ)`` (zero-order
hold), and the nonlinear model (eqs. (6) + (10)) is integrated with classical RK4 at the
physics step (1 ms by default).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rwbike_msgs_py.timing import CONTROL_PERIOD_S
from rwbike_plant.model import (
    N_STATES,
    BikeParameters,
    check_positive,
    check_state,
    dynamics,
    rk4_step,
)

from .criteria import DEFAULT_WINDOW_S, Criteria, evaluate
from .strategies import Strategy, StrategyConfig, make_strategy


def initial_state(tilt_deg: float) -> np.ndarray:
    """The paper's initial condition: tilted by ``tilt_deg`` degrees, everything else 0.

    Parameters
    ----------
    tilt_deg : float
        Initial tilt (degrees), finite.

    Returns
    -------
    numpy.ndarray, shape (4,)
        ``[radians(tilt_deg), 0, 0, 0]``.
    """
    try:
        value = float(tilt_deg)
    except (TypeError, ValueError):
        raise ValueError(f'tilt_deg must be a number, got {tilt_deg!r}') from None
    if not math.isfinite(value):
        raise ValueError(f'tilt_deg must be finite, got {tilt_deg!r}')
    return np.array([math.radians(value), 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class Trajectory:
    """A closed-loop run.

    Attributes
    ----------
    t : numpy.ndarray, shape (M,)
        Sample times (s) at physics-step resolution, from 0 to the duration.
    x : numpy.ndarray, shape (M, 4)
        True state [tilt, tilt_rate, wheel_angle, wheel_speed] (rad, rad/s) at ``t``.
    voltage : numpy.ndarray, shape (M,)
        Voltage applied from ``t[i]`` on (V): the held command of the control period that
        contains ``t[i]`` (the last sample repeats the last command).
    t_control : numpy.ndarray, shape (K,)
        Control instants ``t_k`` (s).
    v_control : numpy.ndarray, shape (K,)
        Command computed at each control instant (V, saturated).
    solve_time_s : numpy.ndarray, shape (K,)
        Computation time the strategy reported at each instant (s).
    success : numpy.ndarray of bool, shape (K,)
        Whether the strategy's solver reported success at each instant.
    status : tuple of str
        The strategy's status word at each instant.
    iterations : numpy.ndarray of int, shape (K,)
        Solver iterations at each instant.
    strategy : str
        Name of the strategy.
    disturbance_torque : numpy.ndarray, shape (M,)
        External torque applied from ``t[i]`` on (N m).
    """

    t: np.ndarray
    x: np.ndarray
    voltage: np.ndarray
    t_control: np.ndarray
    v_control: np.ndarray
    solve_time_s: np.ndarray
    success: np.ndarray
    status: tuple
    iterations: np.ndarray
    strategy: str
    disturbance_torque: np.ndarray

    @property
    def tilt(self) -> np.ndarray:
        """Tilt θ (rad) at ``t``."""
        return self.x[:, 0]

    @property
    def wheel_speed(self) -> np.ndarray:
        """Wheel speed φ̇ (rad/s) at ``t``."""
        return self.x[:, 3]

    def criteria(self, window_s: float = DEFAULT_WINDOW_S) -> Criteria:
        """The paper's criteria of the tilt (:func:`rwbike_control.criteria.evaluate`)."""
        return evaluate(self.t, self.tilt, window_s=window_s)

    def max_abs_voltage(self) -> float:
        """Largest ``|V|`` commanded at any control instant (V)."""
        return float(np.max(np.abs(self.v_control))) if self.v_control.size else 0.0

    def median_solve_time_s(self) -> float:
        """Median of the reported solve times (s)."""
        return float(np.median(self.solve_time_s)) if self.solve_time_s.size else 0.0

    def to_csv(self, path) -> None:
        """Write the physics-resolution samples to a CSV file.

        Columns: ``t_s, tilt_rad, tilt_rate_rad_s, wheel_angle_rad, wheel_speed_rad_s,
        voltage_v, disturbance_torque_nm``; one row per sample of ``t``.
        """
        with open(os.fspath(path), 'w', newline='') as handle:
            writer = csv.writer(handle)
            writer.writerow(['t_s', 'tilt_rad', 'tilt_rate_rad_s', 'wheel_angle_rad',
                             'wheel_speed_rad_s', 'voltage_v', 'disturbance_torque_nm'])
            for i in range(self.t.size):
                writer.writerow([repr(float(self.t[i])), *(repr(float(v)) for v in self.x[i]),
                                 repr(float(self.voltage[i])),
                                 repr(float(self.disturbance_torque[i]))])


def _disturbance_function(disturbance) -> Callable[[float], float]:
    if disturbance is None:
        return lambda _t: 0.0
    if callable(disturbance):
        return disturbance
    try:
        value = float(disturbance)
    except (TypeError, ValueError):
        raise ValueError(f'disturbance must be None, a torque in N m or a function of t_s, '
                         f'got {disturbance!r}') from None
    if not math.isfinite(value):
        raise ValueError(f'disturbance torque must be finite, got {disturbance!r}')
    return lambda _t: value


@dataclass(frozen=True)
class RunSetup:
    """A closed-loop run's checked inputs (:func:`prepare_run`).

    Attributes
    ----------
    strategy : Strategy
        Built if a name was given.
    plant : BikeParameters
        The plant's parameters (the strategy's when none were given).
    x0 : numpy.ndarray, shape (4,)
    n_steps : int
        Physics steps in the run.
    steps_per_tick : int
        Physics steps per control period.
    physics_step_s, control_period_s, voltage_limit_v : float
    """

    strategy: Strategy
    plant: BikeParameters
    x0: np.ndarray
    n_steps: int
    steps_per_tick: int
    physics_step_s: float
    control_period_s: float
    voltage_limit_v: float


def prepare_run(strategy: Strategy | str, x0, duration_s: float,
                params: BikeParameters | None, control_period_s: float,
                physics_step_s: float, voltage_limit_v: float) -> RunSetup:
    """Check a closed-loop run's inputs and build the strategy if it is given by name.

    The arguments are those of :func:`simulate`.

    Raises
    ------
    ValueError
        Bad state, non-positive durations or limit, a control period that is not a whole
        number of physics steps, or an unknown strategy name.
    """
    x = check_state(x0, 'x0')
    duration_s = check_positive(duration_s, 'duration_s')
    control_period_s = check_positive(control_period_s, 'control_period_s')
    physics_step_s = check_positive(physics_step_s, 'physics_step_s')
    voltage_limit_v = check_positive(voltage_limit_v, 'voltage_limit_v')
    ratio = control_period_s / physics_step_s
    steps_per_tick = int(round(ratio))
    if steps_per_tick < 1 or abs(ratio - steps_per_tick) > 1e-6 * ratio:
        raise ValueError(f'control_period_s ({control_period_s}) must be a whole multiple of '
                         f'physics_step_s ({physics_step_s})')
    n_steps = max(1, int(round(duration_s / physics_step_s)))
    if isinstance(strategy, str):
        config = StrategyConfig(dt_s=control_period_s, voltage_limit_v=voltage_limit_v,
                                **({'params': params} if params is not None else {}))
        strategy = make_strategy(strategy, config)
    if not isinstance(strategy, Strategy):
        raise ValueError(f'strategy must be a Strategy or one of its names, got {strategy!r}')
    plant = strategy.config.params if params is None else params
    return RunSetup(strategy, plant, x, n_steps, steps_per_tick, physics_step_s,
                    control_period_s, voltage_limit_v)


def simulate(strategy: Strategy | str, x0, duration_s: float = 3.0,
             params: BikeParameters | None = None, control_period_s: float = CONTROL_PERIOD_S,
             physics_step_s: float = 0.001, voltage_limit_v: float = 12.0,
             disturbance=None) -> Trajectory:
    """Run the closed loop of a strategy on the nonlinear plant.

    Parameters
    ----------
    strategy : Strategy or str
        The strategy, or its name (then built with the paper's weights, ``dt_s =
        control_period_s``, ``voltage_limit_v`` and ``params``). It is ``reset`` from ``x0``
        with last voltage 0 before the run, so repeated runs are identical.
    x0 : array_like, shape (4,)
        Initial state at ``t = 0`` (see :func:`initial_state`).
    duration_s : float, optional
        Length of the run (s), > 0; rounded to a whole number of physics steps.
    params : BikeParameters, optional
        Plant parameters; by default those the strategy was designed with.
    control_period_s : float, optional
        Control period δ (s); a whole multiple of ``physics_step_s``.
    physics_step_s : float, optional
        RK4 step of the plant (s).
    voltage_limit_v : float, optional
        Saturation of the applied voltage (V), eq. (29), applied whatever the strategy says.
    disturbance : None, float or callable, optional
        External torque about the ground line (N m, positive in the tilt direction): a
        constant, or a function ``torque(t_s)`` evaluated at the start of each physics step
        and held over it.

    Returns
    -------
    Trajectory

    Raises
    ------
    ValueError
        Bad state, non-positive durations or limit, a control period that is not a whole
        number of physics steps, an unknown strategy name, or a non-finite disturbance.
    """
    run = prepare_run(strategy, x0, duration_s, params, control_period_s, physics_step_s,
                      voltage_limit_v)
    x, strategy, plant, physics_step_s = run.x0, run.strategy, run.plant, run.physics_step_s
    n_steps, steps_per_tick, voltage_limit_v = run.n_steps, run.steps_per_tick, run.voltage_limit_v
    torque_at = _disturbance_function(disturbance)

    t = np.arange(n_steps + 1) * physics_step_s
    xs = np.empty((n_steps + 1, N_STATES))
    volts = np.empty(n_steps + 1)
    torques = np.empty(n_steps + 1)
    ticks = range(0, n_steps, steps_per_tick)
    t_control, v_control, solve_times, successes, statuses, iterations = [], [], [], [], [], []

    strategy.reset(x, 0.0)
    xs[0] = x
    voltage = 0.0
    for i in range(n_steps):
        if i % steps_per_tick == 0:
            result = strategy.compute(x)
            voltage = min(voltage_limit_v, max(-voltage_limit_v, float(result.voltage)))
            t_control.append(t[i])
            v_control.append(voltage)
            solve_times.append(result.solve_time_s)
            successes.append(bool(result.success))
            statuses.append(result.status)
            iterations.append(int(result.iterations))
        torque = float(torque_at(float(t[i])))
        if not math.isfinite(torque):
            raise ValueError(f'disturbance torque at t={t[i]} s is not finite: {torque}')
        volts[i] = voltage
        torques[i] = torque

        def f(s, v=voltage, d=torque):
            return dynamics(plant, s, v, d)

        x = rk4_step(f, x, physics_step_s)
        xs[i + 1] = x
    volts[-1] = voltage
    torques[-1] = torques[-2] if n_steps else 0.0
    assert len(t_control) == len(ticks)
    return Trajectory(
        t=t, x=xs, voltage=volts, t_control=np.array(t_control), v_control=np.array(v_control),
        solve_time_s=np.array(solve_times), success=np.array(successes, dtype=bool),
        status=tuple(statuses), iterations=np.array(iterations, dtype=int),
        strategy=strategy.name or type(strategy).__name__, disturbance_torque=torques)
