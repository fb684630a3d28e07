"""One offline closed-loop run and its summary: what ``rwbike simulate`` computes.

The run is :func:`rwbike_control.closed_loop.simulate`: nonlinear plant (RK4, 1 ms), the
strategy at 100 Hz with its command held (zero-order hold) and saturated to ±12 V, from
``[tilt, 0, 0, 0]``. With imu sensing it is
:func:`rwbike_control.sensed_loop.simulate_sensed` instead: the strategy sees a tilt
estimator's output fed by the simulated IMU (the plant node's noise, bias and mount
height) and the encoder, after the bike was held still; the criteria are those of the true
tilt, and the estimator's error is reported (:func:`estimate_summary`). The estimators:
``docs/estimation.md``.
"""

from __future__ import annotations

import math

import numpy as np

from rwbike_control import closed_loop, sensed_loop
from rwbike_control.strategies import StrategyConfig, make_strategy
from rwbike_control.strategies.base import PAPER_HORIZON, PAPER_VOLTAGE_LIMIT_V
from rwbike_msgs_py.timing import CONTROL_PERIOD_S

#: RK4 step of the plant (s).
PHYSICS_STEP_S = 0.001


def run_simulation(strategy: str, tilt_deg: float, duration_s: float, preset: str = 'paper',
                   horizon: int = PAPER_HORIZON, solver: str | None = None,
                   sensing: str = 'ideal', estimator: str = 'kalman', seed: int = 0,
                   hold_s: float = sensed_loop.DEFAULT_HOLD_S):
    """Build the strategy and run the closed loop.

    Parameters
    ----------
    strategy : {'lqr', 'lmpc', 'nmpc'}
    tilt_deg : float
        Initial tilt (deg).
    duration_s : float
        Length of the run (s).
    preset : str
        Model preset, for the design and the plant.
    horizon : int
        MPC horizon N (ignored by LQR).
    solver : str or None
        The MPC's solver (:data:`rwbike_control.strategies.SOLVERS`); ``None`` is the
        strategy's default.
    sensing : {'ideal', 'imu'}
        The true state, or the estimator's with the simulated sensors.
    estimator : str
        Tilt estimator for imu sensing (:data:`rwbike_imu.estimators.ESTIMATORS`).
    seed : int
        Seed of the sensor noise (imu sensing).
    hold_s : float
        How long the bike is held before release (imu sensing, s).

    Returns
    -------
    rwbike_control.closed_loop.Trajectory or rwbike_control.sensed_loop.SensedRun
        The trajectory (ideal sensing) or the sensed run, whose ``trajectory`` is the true
        one (imu sensing).
    """
    config = StrategyConfig(preset=preset, horizon=horizon, dt_s=CONTROL_PERIOD_S,
                            voltage_limit_v=PAPER_VOLTAGE_LIMIT_V)
    options = {} if solver is None else {'solver': solver}
    controller = make_strategy(strategy, config, **options)
    x0 = closed_loop.initial_state(tilt_deg)
    timing = dict(duration_s=duration_s, params=config.params, control_period_s=CONTROL_PERIOD_S,
                  physics_step_s=PHYSICS_STEP_S, voltage_limit_v=PAPER_VOLTAGE_LIMIT_V)
    if sensing == 'ideal':
        return closed_loop.simulate(controller, x0, **timing)
    return sensed_loop.simulate_sensed(
        controller, x0, sensing=sensing, estimator=estimator,
        sensor_setup=sensed_loop.SensorSetup(noise_seed=seed), hold_s=hold_s, **timing)


def estimate_summary(run) -> dict:
    """The estimator's error over a sensed run (rad), for the report."""
    error = run.tilt_error_rad[run.t_estimate_s >= 0]
    end = run.t_estimate_s[-1]
    return {
        'estimator': run.estimator,
        'hold_s': run.hold_s,
        'mean_error_0_0.5s_rad': run.mean_tilt_error_rad(0.0, min(0.5, end)),
        'mean_error_1_3s_rad': (run.mean_tilt_error_rad(1.0, 3.0) if end >= 1.0 else None),
        'mean_abs_error_rad': float(np.mean(np.abs(error))),
        'max_abs_error_rad': float(np.max(np.abs(error))),
        'gyro_bias_estimate_at_release_rad_s': float(
            run.gyro_bias_estimate_rad_s[np.flatnonzero(run.t_estimate_s >= 0)[0]]),
        'gyro_bias_estimate_at_end_rad_s': float(run.gyro_bias_estimate_rad_s[-1]),
        'rejected_samples': run.rejected_samples,
    }


def summary(trajectory, strategy: str, sensing: str, preset: str, tilt_deg: float,
            horizon: int, solver: str | None, sensed=None) -> dict:
    """What ``rwbike simulate`` reports about a run (plain numbers).

    Parameters
    ----------
    trajectory : rwbike_control.closed_loop.Trajectory
        The true trajectory.
    strategy, sensing, preset, tilt_deg, horizon, solver
        What was run (:func:`run_simulation`'s arguments).
    sensed : rwbike_control.sensed_loop.SensedRun, optional
        The sensed run (imu sensing), for the estimator's error.
    """
    failures = int((~trajectory.success).sum())
    return {
        'strategy': strategy,
        'sensing': sensing,
        'estimate': None if sensed is None else estimate_summary(sensed),
        'preset': preset,
        'tilt_deg': tilt_deg,
        'duration_s': float(trajectory.t[-1]),
        'horizon': horizon if strategy != 'lqr' else None,
        'solver': solver,
        'criteria': trajectory.criteria().as_dict(),
        'max_abs_voltage_v': trajectory.max_abs_voltage(),
        'max_abs_tilt_rad': float(np.max(np.abs(trajectory.tilt))),
        'fell': bool(np.max(np.abs(trajectory.tilt)) >= math.pi / 2),
        'voltage_limit_v': PAPER_VOLTAGE_LIMIT_V,
        'control_ticks': int(trajectory.t_control.size),
        'solver_failures': failures,
        'median_solve_time_s': trajectory.median_solve_time_s(),
        'final_state': trajectory.x[-1],
    }
