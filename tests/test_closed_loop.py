"""The offline closed loop against the paper's Tables 2 and 3, and its timing semantics."""

import csv
import functools
import math

import numpy as np
import pytest

from rwbike_control.closed_loop import Trajectory, initial_state, simulate
from rwbike_control.strategies import (
    LMPC_SOLVERS,
    NMPC_SOLVERS,
    STRATEGIES,
    StrategyConfig,
    make_strategy,
)
from rwbike_plant.model import integrate, preset

# Table 2 (initial tilt 1°) and Table 3 (3°): MAE (rad), max overshoot (rad), settling (s).
TABLE2 = {'lqr': (0.0017, 0.0043, 1.42), 'lmpc': (0.0017, 0.0043, 1.42),
          'nmpc': (0.0018, 0.0043, 1.45)}
TABLE3_OVERSHOOT = {'lqr': 0.0205, 'lmpc': 0.0205, 'nmpc': 0.0202}


#: Every strategy with every solver it has: (strategy, solver or None).
VARIANTS = ([('lqr', None)] + [('lmpc', s) for s in LMPC_SOLVERS]
            + [('nmpc', s) for s in NMPC_SOLVERS])


@functools.cache
def run(name: str, tilt_deg: float, preset_name: str = 'paper',
        solver: str | None = None) -> Trajectory:
    options = {} if solver is None else {'solver': solver}
    strategy = make_strategy(name, StrategyConfig(preset=preset_name), **options)
    return simulate(strategy, initial_state(tilt_deg))


@pytest.mark.parametrize('name, solver', VARIANTS)
def test_table2_at_one_degree(name, solver):
    traj = run(name, 1.0, solver=solver)
    c = traj.criteria()
    mae, overshoot, settling = TABLE2[name]
    assert c.mae_rad == pytest.approx(mae, rel=0.10)
    assert c.max_overshoot_rad == pytest.approx(overshoot, rel=0.10)
    assert c.settling_time_s == pytest.approx(settling, rel=0.10)
    assert traj.success.all()


@pytest.mark.parametrize('name, solver', VARIANTS)
def test_table3_overshoot_at_three_degrees(name, solver):
    traj = run(name, 3.0, solver=solver)
    c = traj.criteria()
    assert c.max_overshoot_rad == pytest.approx(TABLE3_OVERSHOOT[name], rel=0.10)
    assert math.isfinite(c.settling_time_s), 'the bike must recover from 3°'
    assert traj.success.all()


@pytest.mark.parametrize('tilt_deg', [1.0, 3.0])
@pytest.mark.parametrize('solver', ['rti', 'rti_c'])
def test_real_time_iteration_follows_the_converged_sqp(solver, tilt_deg):
    """One Gauss–Newton iteration per tick commands what SQP iterated to convergence does,
    to well within the 1e-3 V the solver choice allows, through the saturated start."""
    rti, sqp = run('nmpc', tilt_deg, solver=solver), run('nmpc', tilt_deg, solver='sqp')
    assert np.max(np.abs(rti.v_control - sqp.v_control)) < 1e-5
    np.testing.assert_allclose(rti.x, sqp.x, atol=1e-7)


@pytest.mark.parametrize('tilt_deg', [1.0, 3.0])
def test_lmpc_solvers_agree_in_the_loop(tilt_deg):
    daqp, osqp = run('lmpc', tilt_deg, solver='daqp'), run('lmpc', tilt_deg, solver='osqp')
    assert np.max(np.abs(daqp.v_control - osqp.v_control)) < 1e-6


@pytest.mark.parametrize('name, tolerance', [('lmpc', 0.01), ('nmpc', 0.05)])
def test_mpc_matches_lqr_when_no_constraint_is_active(name, tolerance):
    lqr, mpc = run('lqr', 1.0), run(name, 1.0)
    assert lqr.max_abs_voltage() < 12.0 and mpc.max_abs_voltage() < 12.0
    for field in ('mae_rad', 'max_overshoot_rad', 'settling_time_s'):
        assert getattr(mpc.criteria(), field) == pytest.approx(
            getattr(lqr.criteria(), field), rel=tolerance), field


def test_unconstrained_lmpc_trajectory_is_the_lqr_trajectory():
    np.testing.assert_allclose(run('lmpc', 1.0).v_control, run('lqr', 1.0).v_control,
                               atol=1e-6)


@pytest.mark.parametrize('name', STRATEGIES)
def test_voltage_limit_holds_at_every_control_tick(name):
    traj = run(name, 3.0)
    assert np.all(np.abs(traj.v_control) <= 12.0)
    assert np.all(np.abs(traj.voltage) <= 12.0)
    assert traj.max_abs_voltage() == pytest.approx(12.0), 'the 3° case saturates'
    assert traj.success.all()


@pytest.mark.parametrize('name', STRATEGIES)
def test_table1_preset_balances_from_one_degree(name):
    traj = run(name, 1.0, 'table1')
    c = traj.criteria()
    assert c.settling_time_s < 2.0
    assert abs(traj.tilt[-1]) < 0.02 * math.radians(1.0)


def test_beyond_the_physical_limit_the_bike_falls():
    # With ±12 V the saturated LQR recovers up to about 3.1° (DESIGN.md); 3.3° is lost.
    traj = simulate('lqr', initial_state(3.3))
    assert abs(traj.tilt[-1]) > 0.5
    assert traj.criteria().settling_time_s == math.inf


@pytest.mark.parametrize('name', STRATEGIES)
def test_zero_order_hold_and_lockstep_timing(name):
    strategy = make_strategy(name)
    x0 = initial_state(2.0)
    traj = simulate(strategy, x0, duration_s=0.5)
    assert traj.t.shape == (501,) and traj.x.shape == (501, 4) and traj.voltage.shape == (501,)
    np.testing.assert_allclose(traj.t_control, np.arange(50) * 0.01, atol=1e-12)
    np.testing.assert_array_equal(traj.x[0], x0)
    # The first command is computed from x0 (a fresh strategy gives the same answer).
    assert traj.v_control[0] == pytest.approx(make_strategy(name).compute(x0).voltage,
                                              abs=1e-9)
    # Held over each period; the last sample repeats the last command.
    np.testing.assert_array_equal(traj.voltage[:-1], np.repeat(traj.v_control, 10))
    assert traj.voltage[-1] == traj.v_control[-1]
    # Each period is the plant's RK4 at 1 ms with the command held.
    params = preset('paper')
    for k in range(50):
        x_next = integrate(params, traj.x[10 * k], traj.v_control[k], 0.01, step=0.001)
        np.testing.assert_allclose(traj.x[10 * (k + 1)], x_next, rtol=1e-12, atol=1e-15)
    assert traj.solve_time_s.shape == (50,) and np.all(traj.solve_time_s >= 0)
    assert len(traj.status) == 50 and traj.iterations.shape == (50,)
    assert traj.strategy == name


@pytest.mark.parametrize('name', STRATEGIES)
def test_runs_are_repeatable(name):
    strategy = make_strategy(name)
    a = simulate(strategy, initial_state(2.5), duration_s=1.0)
    b = simulate(strategy, initial_state(2.5), duration_s=1.0)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.v_control, b.v_control)


def test_strategy_by_name_uses_the_loop_settings():
    traj = simulate('lqr', initial_state(1.0), duration_s=0.2, control_period_s=0.005,
                    voltage_limit_v=6.0)
    assert traj.t_control.size == 40
    assert traj.max_abs_voltage() == pytest.approx(6.0)
    with pytest.raises(ValueError, match="unknown strategy 'pid'"):
        simulate('pid', initial_state(1.0))


def test_loop_saturates_whatever_the_strategy_says():
    lqr = make_strategy('lqr', StrategyConfig(voltage_limit_v=100.0))
    traj = simulate(lqr, initial_state(2.0), duration_s=0.3, voltage_limit_v=12.0)
    assert traj.max_abs_voltage() == pytest.approx(12.0)


def test_plant_parameters_can_differ_from_the_design():
    nominal = simulate('lqr', initial_state(1.0), duration_s=1.0)
    mismatched = simulate(make_strategy('lqr'), initial_state(1.0), duration_s=1.0,
                          params=preset('table1'))
    assert not np.allclose(nominal.tilt, mismatched.tilt)
    assert abs(mismatched.tilt[-1]) < math.radians(1.0)


@pytest.mark.parametrize('disturbance', [0.5, lambda t: 0.5 if t < 0.2 else 0.0])
def test_disturbance_torque_pushes_the_bike(disturbance):
    upright = np.zeros(4)
    quiet = simulate('lqr', upright, duration_s=0.5)
    pushed = simulate('lqr', upright, duration_s=0.5, disturbance=disturbance)
    assert np.all(quiet.tilt == 0.0)
    assert np.max(pushed.tilt) > 1e-4
    assert pushed.disturbance_torque[0] == 0.5


def test_trajectory_to_csv(tmp_path):
    traj = simulate('lqr', initial_state(1.0), duration_s=0.05)
    path = tmp_path / 'run.csv'
    traj.to_csv(path)
    with open(path, newline='') as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ['t_s', 'tilt_rad', 'tilt_rate_rad_s', 'wheel_angle_rad',
                       'wheel_speed_rad_s', 'voltage_v', 'disturbance_torque_nm']
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (51, 7)
    np.testing.assert_array_equal(data[:, 0], traj.t)
    np.testing.assert_array_equal(data[:, 1:5], traj.x)
    np.testing.assert_array_equal(data[:, 5], traj.voltage)


def test_initial_state():
    np.testing.assert_array_equal(initial_state(1.0), [math.radians(1.0), 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='tilt_deg must be finite'):
        initial_state(math.nan)
    with pytest.raises(ValueError, match='tilt_deg must be a number'):
        initial_state('one')


@pytest.mark.parametrize('kwargs, match', [
    ({'x0': [math.nan, 0, 0, 0]}, 'x0 must be finite, got tilt=nan'),
    ({'duration_s': 0.0}, 'duration_s must be a finite number > 0'),
    ({'control_period_s': 0.0105}, 'must be a whole multiple of physics_step_s'),
    ({'physics_step_s': -0.001}, 'physics_step_s must be a finite number > 0'),
    ({'voltage_limit_v': 0.0}, 'voltage_limit_v must be a finite number > 0'),
    ({'disturbance': math.inf}, 'disturbance torque must be finite'),
    ({'disturbance': 'strong'}, 'disturbance must be None, a torque'),
    ({'disturbance': lambda t: math.nan}, r'disturbance torque at t=0.0 s is not finite'),
    ({'strategy': 42}, 'strategy must be a Strategy or one of its names'),
])
def test_bad_arguments_are_refused(kwargs, match):
    arguments = {'strategy': 'lqr', 'x0': initial_state(1.0), 'duration_s': 0.1, **kwargs}
    with pytest.raises(ValueError, match=match):
        simulate(**arguments)
