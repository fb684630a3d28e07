"""The controller's loop without ROS (rwbike_control.control_loop), driven directly.

Every rule of the node between a message and a publish — which samples are refused and how
they are counted, the lockstep pending-tick rule, readiness, the supervisor's fallback (the
switcher's LQR), the diagnostics — with explicit times and real strategies. The same rules
over a real process are in ``test_controller_node.py``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rwbike_control.control_loop import (
    SUPERVISOR_PARAMS,
    ControlLoop,
    check_parameters,
    strategy_settings,
    supervisor_config,
)
from rwbike_control.samples import (
    KIND_FRAME,
    KIND_INVALID,
    KIND_OF_REASON,
    KIND_OLD_STAMP,
    REASON_DECODE,
    REASON_FRAME,
    REASON_NON_FINITE,
    REASON_OUT_OF_RANGE,
    REASONS,
    REJECTION_KINDS,
)
from rwbike_control.sensing import IMU, TRUE_STATE, WHEEL
from rwbike_control.strategies import ControlResult, Strategy, StrategyConfig
from rwbike_control.strategies.lqr import LqrStrategy
from rwbike_control.supervisor_config import SupervisorConfig
from rwbike_control.supervisor_output import SupervisorState
from rwbike_control.switching import StrategySettings, build_generation
from rwbike_msgs_py.timing import CONTROL_PERIOD_S

FRAME_ID = 'imu_link'
MS = 1_000_000
T0 = 1000 * MS                    # the first tick's time (ns)
DT = round(CONTROL_PERIOD_S * 1e9)
X = (math.radians(0.5), 0.02, 0.3, 1.5)


def parameter_values(**changes) -> dict:
    """The controller's parameters at their defaults (the cores' own), with ``changes``."""
    supervisor = SupervisorConfig()
    values = {**dataclasses.asdict(StrategySettings()), 'strategy': 'lqr', 'sensing': 'ideal',
              'lockstep_wait_timeout_s': 0.5, 'solve_budget_fraction': 0.7,
              'fault_injection': 'none',
              **{name: getattr(supervisor, name) for name in SUPERVISOR_PARAMS}}
    values.update(changes)
    return values


class Failing(Strategy):
    """An MPC stand-in whose every solve reports failure (what the fallback must catch)."""

    def __init__(self, config, name):
        super().__init__(config)
        self.name = name

    def compute(self, state) -> ControlResult:
        return ControlResult(voltage=1.0, success=False, status='infeasible')


def quick_build(settings: StrategySettings) -> dict:
    """A generation without MPC set-up: the real LQR, and MPCs that always fail."""
    config = settings.config()
    return {'lqr': LqrStrategy(config), 'lmpc': Failing(config, 'lmpc'),
            'nmpc': Failing(config, 'nmpc')}


def make_loop(lockstep=True, publishing=True, build=quick_build, **changes):
    logs = []
    loop = ControlLoop(parameter_values(**changes), lockstep, FRAME_ID,
                       log=lambda level, text: logs.append((level, text)), build=build)
    loop.publishing = publishing
    return loop, logs


def lqr_voltage(x, **config) -> float:
    return LqrStrategy(StrategyConfig(**config)).compute(np.asarray(x)).voltage


# --- refused samples: one vocabulary ---------------------------------------------------------

def test_every_reason_has_one_kind():
    assert set(KIND_OF_REASON) == set(REASONS)
    assert set(KIND_OF_REASON.values()) == set(REJECTION_KINDS)


@pytest.mark.parametrize('source,values,frame,reason', [
    (IMU, (math.nan, 0.0), FRAME_ID, REASON_NON_FINITE),
    (IMU, (0.0, math.inf), FRAME_ID, REASON_NON_FINITE),
    (IMU, (0.0, 0.0), 'camera_link', REASON_FRAME),
    (IMU, (0.0,), FRAME_ID, REASON_DECODE),
    (IMU, (4.0, 0.0), FRAME_ID, REASON_OUT_OF_RANGE),
    (WHEEL, (0.0, -math.inf), None, REASON_NON_FINITE),
    (WHEEL, (0.0, 1e4), None, REASON_OUT_OF_RANGE),
    (TRUE_STATE, (0.0, 0.0, math.nan, 0.0), None, REASON_NON_FINITE),
])
def test_bad_samples_are_refused_and_counted_by_reason_and_kind(source, values, frame,
                                                                 reason):
    loop, logs = make_loop(sensing='imu' if source != TRUE_STATE else 'ideal')
    assert loop.on_sample(source, T0, values, T0, frame_id=frame) == []
    kind = KIND_OF_REASON[reason]
    assert loop.rejected[kind] == 1 and sum(loop.rejected.values()) == 1
    assert loop.supervisor.counters()[f'input_rejected:{source}:{reason}'] == 1
    assert loop.assembler.latest == {}
    d = loop.diagnostics('periodic', T0).values
    assert d[f'rejected_{kind}'] == 1 and d['rejected_total'] == 1
    assert d['last_rejection'].startswith(f'{source} sample')
    assert [level for level, _ in logs] == ['warning']


def test_an_unreadable_message_is_refused_with_the_reason_it_was_given():
    loop, _ = make_loop()
    why = "not usable: joint state must name ['tilt_joint', 'reaction_wheel_joint']"
    assert loop.on_sample(TRUE_STATE, T0, (), T0, problem=(REASON_DECODE, why)) == []
    assert loop.rejected[KIND_INVALID] == 1
    assert 'tilt_joint' in loop.diagnostics('periodic', T0).values['last_rejection']


def test_a_wrong_frame_is_the_reason_even_when_the_message_is_unreadable_too():
    loop, _ = make_loop(sensing='imu')
    loop.on_sample(IMU, T0, (), T0, frame_id='camera_link', problem=(REASON_DECODE, 'x'))
    assert loop.rejected[KIND_FRAME] == 1


@pytest.mark.parametrize('stamp_ns', [T0, T0 - 1])   # repeated, a little back
def test_a_stamp_not_after_the_last_accepted_one_is_refused_and_not_used(stamp_ns):
    loop, _ = make_loop(lockstep=False)
    loop.on_sample(TRUE_STATE, T0, X, T0)
    loop.on_sample(TRUE_STATE, stamp_ns, (0.3, 0.0, 0.0, 0.0), T0)
    assert loop.rejected[KIND_OLD_STAMP] == 1
    assert 'older than or the same' in loop.diagnostics('periodic', T0).values['last_rejection']
    tick, = loop.on_tick(T0, wall_s=0.0)
    np.testing.assert_array_equal(tick.state, X)


def test_refusals_are_logged_once_per_burst_then_summed_up():
    loop, logs = make_loop()
    for k in range(10):
        loop.on_sample(TRUE_STATE, T0 + k, (math.nan,) * 4, T0 + k * MS)
    assert len(logs) == 1 and 'refused a sample' in logs[0][1]
    loop.diagnostics('periodic', T0 + 3000 * MS)   # the burst is over: one summary
    assert len(logs) == 2 and 'sample refusals: 10 in' in logs[1][1]


def test_time_going_back_forgets_the_held_samples_and_is_logged():
    loop, logs = make_loop(lockstep=False)
    loop.on_sample(TRUE_STATE, 5000 * MS, X, 5000 * MS)
    loop.on_sample(TRUE_STATE, 1000 * MS, X, 1000 * MS)   # a replay started again
    assert sum(loop.rejected.values()) == 0
    assert any('time went back' in text for _, text in logs)
    assert loop.assembler.latest[TRUE_STATE].stamp_ns == 1000 * MS


@given(st.lists(st.tuples(st.integers(0, 1000), st.floats(allow_nan=True,
                                                          allow_infinity=True)), max_size=40))
def test_property_a_used_state_is_finite_and_accepted_stamps_only_go_forward(samples):
    loop, _ = make_loop(lockstep=False)
    accepted = []
    for k, (stamp, value) in enumerate(samples):   # stamps up to 1 s apart: never a restart
        before = sum(loop.rejected.values())
        loop.on_sample(TRUE_STATE, T0 + stamp * MS, (value, 0.0, 0.0, 0.0), T0 + k * MS)
        if sum(loop.rejected.values()) == before:
            accepted.append(stamp)
        state = loop.assembler.state()
        assert state is None or np.all(np.isfinite(state))
    assert accepted == sorted(set(accepted))
    assert len(accepted) + sum(loop.rejected.values()) == len(samples)


# --- the lockstep tick rule and readiness ----------------------------------------------------

def test_lockstep_tick_waits_for_its_samples_and_gives_one_command():
    loop, _ = make_loop()
    assert loop.on_tick(T0, wall_s=0.0) == []       # its sample is not there yet
    tick, = loop.on_sample(TRUE_STATE, T0, X, T0)   # ... it completes the tick
    assert (tick.t_ns, tick.voltage) == (T0, lqr_voltage(X))
    np.testing.assert_array_equal(tick.state, X)
    assert loop.on_sample(TRUE_STATE, T0 + DT // 2, X, T0) == []   # no tick pending
    x1 = tuple(1.1 * v for v in X)
    # The plant publishes the samples of t_1 before /clock = t_1: they make the tick at once
    # (the node clock still reads t_0 + DT/2), and its timer then finds it done.
    tick, = loop.on_sample(TRUE_STATE, T0 + DT, x1, T0 + DT // 2)
    assert (tick.t_ns, tick.voltage) == (T0 + DT, lqr_voltage(x1))
    assert loop.on_tick(T0 + DT, wall_s=0.1) == []
    assert loop.stats.ticks == 2 and loop.scheduler.stale_ticks == 0
    assert loop.scheduler.ticks_before_timer == 1
    # A sample that arrives while the clock still lags behind that tick is not time going
    # back: nothing is reset.
    loop.on_sample(TRUE_STATE, T0 + DT + DT // 2, x1, T0 + DT // 2)
    assert loop.supervisor.counters().get('time_resets', 0) == 0
    assert loop.diagnostics('periodic', T0 + DT // 2).values['ticks_before_timer'] == 1


def test_a_pending_tick_times_out_on_the_wall_clock_and_is_counted():
    loop, _ = make_loop(lockstep_wait_timeout_s=0.5)
    loop.on_sample(TRUE_STATE, T0, X, T0)
    assert len(loop.on_tick(T0, wall_s=10.0)) == 1
    assert loop.on_tick(T0 + DT, wall_s=10.0) == []
    assert loop.on_wall_time(10.4) == []
    tick, = loop.on_wall_time(10.6)                 # computed with what is there
    assert tick.t_ns == T0 + DT and tick.voltage == lqr_voltage(X)
    assert loop.diagnostics('periodic', T0 + DT).values['stale_ticks'] == 1


def test_ready_once_armed_and_publishing_and_reported_on_change_only():
    loop, _ = make_loop()
    loop.on_sample(TRUE_STATE, T0, X, T0)
    first, = loop.on_tick(T0, wall_s=0.0)
    assert first.ready is True and first.report and first.note == 'armed, lqr'
    second, = loop.on_sample(TRUE_STATE, T0 + DT, X, T0)
    assert second.ready is None and not second.report and loop.ready


def test_not_ready_without_the_command_topic():
    loop, _ = make_loop(publishing=False)
    loop.on_sample(TRUE_STATE, T0, X, T0)
    tick, = loop.on_tick(T0, wall_s=0.0)
    assert tick.ready is None and not loop.ready
    assert loop.last_output.state is SupervisorState.ARMED


def test_an_imu_not_yet_valid_completes_the_tick_but_nothing_arms():
    loop, _ = make_loop(sensing='imu')
    loop.on_sample(WHEEL, T0, (0.0, 0.0), T0)
    assert loop.on_tick(T0, wall_s=0.0) == []
    tick, = loop.on_sample(IMU, T0, (0.01, 0.0), T0, frame_id=FRAME_ID, valid=False)
    assert tick.voltage == 0.0 and tick.ready is None and not loop.ready
    assert 'not_ready:imu' in loop.last_output.faults
    assert loop.on_sample(WHEEL, T0 + DT, (0.0, 0.0), T0) == []   # the imu is missing
    tick, = loop.on_sample(IMU, T0 + DT, (0.01, 0.0), T0, frame_id=FRAME_ID)
    assert tick.ready is True and tick.voltage == lqr_voltage((0.01, 0.0, 0.0, 0.0))


def test_before_the_first_clock_a_sample_arrives_at_its_stamp():
    # Lockstep: the plant's t_0 samples come before the first /clock (node clock 0).
    loop, _ = make_loop()
    assert loop.on_sample(TRUE_STATE, T0, X, clock_ns=0) == []
    assert loop.diagnostics('periodic', 0).values['age_true_state_s'] == 0.0


# --- the supervisor's fallback is the switcher's LQR -------------------------------------------

def test_one_lqr_per_configuration_shared_by_switcher_and_supervisor():
    built = []

    def counting_build(settings):
        generation = build_generation(settings)
        built.append(generation['lqr'])
        return generation

    loop, _ = make_loop(build=counting_build, strategy='lmpc')
    assert loop.supervisor.fallback is loop.switcher.fallback() is built[0]
    loop.apply({'r': 20.0}, parameter_values(strategy='lmpc', r=20.0))
    assert loop.switcher.wait_idle()
    loop.on_sample(TRUE_STATE, T0, X, T0)
    loop.on_tick(T0, wall_s=0.0)                    # the rebuilt generation swaps in
    assert len(built) == 2 and loop.supervisor.fallback is built[1]
    assert loop.supervisor.fallback.config.r == 20.0
    loop.close()


def test_a_failing_mpc_falls_back_to_the_lqr_of_its_design():
    loop, logs = make_loop(strategy='lmpc')
    loop.on_sample(TRUE_STATE, T0, X, T0)
    tick, = loop.on_tick(T0, wall_s=0.0)
    out = loop.last_output
    assert out.fallback and out.active == 'lqr' and tick.voltage == lqr_voltage(X)
    assert 'strategy_failure:failed' in out.faults
    assert any('lmpc reported failure' in text for _, text in logs)
    report = loop.diagnostics('periodic', T0)
    assert report.level == 'WARN' and 'lqr fallback for lmpc' in report.message


def test_parameter_changes_reach_the_cores():
    loop, logs = make_loop()
    loop.apply({'strategy': 'nmpc', 'fault_injection': 'fail'},
               parameter_values(strategy='nmpc', fault_injection='fail'))
    assert loop.switcher.wanted == 'nmpc' and loop.supervisor.strategy.mode == 'fail'
    assert ('warning', 'fault injection: fail') in logs
    loop.apply({'lockstep_wait_timeout_s': 2.0}, parameter_values(lockstep_wait_timeout_s=2.0))
    assert loop.scheduler.stale_timeout_s == 2.0


# --- parameters and diagnostics --------------------------------------------------------------

@pytest.mark.parametrize('changes,match', [
    ({'horizon': 99}, r'horizon must be an integer in \[1, 50\], got 99'),
    ({'horizon': 0}, 'horizon .* got 0'),
    ({'arm_tilt_limit_deg': 30.0}, 'arm_tilt_limit_deg .* below fall_tilt_limit_deg'),
    ({'sensing': 'lidar'}, "unknown sensing 'lidar'"),
    ({'q_diag': [1.0, -1.0, 0.0, 0.0]}, 'q_diag'),
    ({'lmpc_solver': 'qpoases'}, "unknown lmpc_solver 'qpoases'"),
])
def test_parameters_that_do_not_fit_are_refused(changes, match):
    with pytest.raises(ValueError, match=match):
        check_parameters(parameter_values(**changes))


def test_the_control_period_sets_design_budget_and_diagnostics():
    values = parameter_values(control_period_s=0.02)
    assert strategy_settings(values).config().dt_s == 0.02
    assert supervisor_config(values).solve_budget_s == pytest.approx(0.7 * 0.02)
    loop, _ = make_loop(control_period_s=0.02)
    assert loop.diagnostics('periodic', T0).values['control_period_s'] == 0.02


def test_diagnostics_before_and_after_the_first_tick():
    loop, _ = make_loop()
    report = loop.diagnostics('periodic', T0)
    assert (report.level, report.message, report.stamp_ns) == \
        ('OK', 'waiting for the first tick', T0)
    assert report.values['supervisor_state'] == 'DISARMED' and report.values['ticks'] == 0
    loop.on_sample(TRUE_STATE, T0, X, T0)
    loop.on_tick(T0, wall_s=0.0)
    values = loop.diagnostics('change', T0 + 5 * MS, stamp_ns=T0).values
    assert values['tick_time_s'] == '1.000000000' and values['ready'] == 'true'
    assert values['mode'] == 'lockstep' and values['sensing'] == 'ideal'
    assert values['voltage_last_v'] == lqr_voltage(X) and 'measured_rate_hz' not in values
