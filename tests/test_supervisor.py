"""Tests of the safety supervisor core (rwbike_control.supervisor): every rule with explicit
times, property tests over hostile input sequences, and closed loops with the real strategies.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_control.burst_log import BurstLog
from rwbike_control.samples import (
    REASON_DECODE,
    REASON_NON_FINITE,
    REASON_OUT_OF_RANGE,
    REASON_STAMP_BACKWARDS,
    REASON_STAMP_NOT_FINITE,
    REASON_STAMP_OUT_OF_RANGE,
    REASON_STAMP_REPEATED,
    imu_raw_problem,
    sample_problem,
    state_problem,
)
from rwbike_control.sensing import IMU as SOURCE_IMU
from rwbike_control.sensing import TRUE_STATE as SOURCE_TRUE_STATE
from rwbike_control.sensing import WHEEL as SOURCE_WHEEL
from rwbike_control.sensing import sources_for_sensing
from rwbike_control.strategies import ControlResult, Strategy, StrategyConfig, make_strategy
from rwbike_control.strategies.lqr import LqrStrategy
from rwbike_control.supervisor import Supervisor
from rwbike_control.supervisor_config import SupervisorConfig
from rwbike_control.supervisor_output import (
    FAULT_FALLBACK_FAILED,
    FAULT_FALLBACK_LATCHED,
    FAULT_FALLEN,
    FAULT_INVALID_STATE,
    FAULT_NOT_READY,
    FAULT_TILT_UNRECOVERABLE,
    SupervisorState,
)
from rwbike_plant.model import integrate, preset

DT = 0.01
T0 = 1.0
LIMIT = 12.0
SCRIPTED_VOLTAGE = 1.25   # what the scripted strategy returns when it succeeds


class ScriptedStrategy(Strategy):
    """A strategy of our own interface that misbehaves on chosen calls.

    ``plan`` maps the call number (0-based) to one of 'raise', 'fail', 'slow', 'nan',
    'huge'; other calls return :data:`SCRIPTED_VOLTAGE` successfully. ``default`` is the
    behaviour of calls not in the plan.
    """

    def __init__(self, config=None, plan=None, default='ok', name='lmpc'):
        super().__init__(config or StrategyConfig())
        self.plan = dict(plan or {})
        self.default = default
        self.name = name
        self.calls = 0
        self.resets: list[tuple[np.ndarray | None, float]] = []

    def compute(self, state) -> ControlResult:
        x = self._checked(state)
        kind = self.plan.get(self.calls, self.default)
        self.calls += 1
        if kind == 'raise':
            raise RuntimeError(f'scripted failure at x={x[0]:.3f}')
        if kind == 'fail':
            return ControlResult(voltage=SCRIPTED_VOLTAGE, success=False, status='infeasible')
        if kind == 'slow':
            return ControlResult(voltage=SCRIPTED_VOLTAGE, success=True, status='solved',
                                 solve_time_s=0.5)
        if kind == 'nan':
            return ControlResult(voltage=math.nan, success=True, status='solved')
        if kind == 'huge':
            return ControlResult(voltage=1e6, success=True, status='solved')
        return ControlResult(voltage=SCRIPTED_VOLTAGE, success=True, status='solved',
                             solve_time_s=1e-4, iterations=3)

    def reset(self, state=None, last_voltage: float = 0.0) -> None:
        self.resets.append((None if state is None else np.array(state), last_voltage))


#: The fallback of the default configuration (the controller gives the switcher's LQR).
LQR = LqrStrategy(StrategyConfig())


def make(strategy=None, **config) -> Supervisor:
    return Supervisor(SupervisorConfig(**config), strategy or ScriptedStrategy(), LQR)


def upright(tilt_deg=1.0):
    return np.array([math.radians(tilt_deg), 0.0, 0.0, 0.0])


def feed(sup: Supervisor, t: float, sources=None):
    """One accepted sample of every required source, stamped and arriving at ``t``."""
    for source in sup.config.required_sources if sources is None else sources:
        verdict = sup.input_sample(source, t, t)
        assert verdict.accepted, verdict


def step(sup: Supervisor, t: float, x, sources=None):
    feed(sup, t, sources)
    return sup.tick(t, x)


def lqr_voltage(x) -> float:
    return LqrStrategy(StrategyConfig()).compute(x).voltage


def times(n, start=T0):
    return [start + k * DT for k in range(n)]


# --- configuration and helpers -------------------------------------------------------------

@pytest.mark.parametrize('field, value, match', [
    ('required_sources', ('imu', 'gps'), 'required_sources'),
    ('required_sources', (), 'required_sources'),
    ('control_period_s', 0.0, 'control_period_s'),
    ('voltage_limit_v', -1.0, 'voltage_limit_v'),
    ('stale_timeout_s', math.nan, 'stale_timeout_s'),
    ('arm_tilt_limit_deg', 30.0, 'arm_tilt_limit_deg'),
    ('recoverable_tilt_deg', 26.0, 'recoverable_tilt_deg'),
    ('fall_tilt_limit_deg', 95.0, 'fall_tilt_limit_deg'),
    ('solve_budget_s', 0.0, 'solve_budget_s'),
    ('latch_after_failures', 0, 'latch_after_failures'),
    ('resume_after_good', 2.5, 'resume_after_good'),
    ('auto_arm', 'yes', 'auto_arm'),
])
def test_config_rejects_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        SupervisorConfig(**{field: value})


def test_config_defaults():
    cfg = SupervisorConfig()
    assert cfg.solve_budget_s == pytest.approx(0.7 * DT)
    assert cfg.required_sources == (SOURCE_TRUE_STATE,)
    assert cfg.arm_tilt_limit_deg > 3.0   # the paper's cases start at 3 deg


@pytest.mark.parametrize('sensing, sources', [
    ('ideal', (SOURCE_TRUE_STATE,)), ('imu', (SOURCE_IMU, SOURCE_WHEEL))])
def test_sources_for_sensing(sensing, sources):
    assert sources_for_sensing(sensing) == sources


def test_sources_for_unknown_sensing():
    with pytest.raises(ValueError, match="unknown sensing 'gps'"):
        sources_for_sensing('gps')


def test_constructor_rejects_non_strategies():
    with pytest.raises(ValueError, match='strategy must be a Strategy'):
        Supervisor(SupervisorConfig(), 'lqr', LQR)
    with pytest.raises(ValueError, match='fallback must be a Strategy'):
        Supervisor(SupervisorConfig(), ScriptedStrategy(), None)
    with pytest.raises(ValueError, match='config must be a SupervisorConfig'):
        Supervisor({}, ScriptedStrategy(), LQR)


def test_unknown_source_and_bad_clock_are_programming_errors():
    sup = make()
    with pytest.raises(ValueError, match="unknown input source 'gps'"):
        sup.input_sample('gps', T0, T0)
    with pytest.raises(ValueError, match='now_s must be finite'):
        sup.tick(math.nan, upright())
    with pytest.raises(ValueError, match=r'within \[0, 2\*\*31\)'):
        sup.tick(-1.0, upright())


@pytest.mark.parametrize('values, limits, reason', [
    ({'a': [0.0, 1.0]}, {'a': 2.0}, ''),
    ({'a': [0.0, math.nan]}, {'a': 2.0}, REASON_NON_FINITE),
    ({'a': math.inf}, {}, REASON_NON_FINITE),
    ({'a': [0.0, -3.0]}, {'a': 2.0}, REASON_OUT_OF_RANGE),
    ({'a': 'x'}, {}, REASON_NON_FINITE),
])
def test_sample_problem(values, limits, reason):
    got, detail = sample_problem(values, limits)
    assert got == reason
    assert bool(detail) == bool(reason)
    if reason:
        assert 'a' in detail


@pytest.mark.parametrize('accel, gyro, reason', [
    ([0.0, 0.0, 9.81], [0.0, 0.0, 0.0], ''),
    ([0.0, 0.0, 1e4], [0.0, 0.0, 0.0], REASON_OUT_OF_RANGE),   # |a| absurd
    ([0.0, math.nan, 9.81], [0.0, 0.0, 0.0], REASON_NON_FINITE),
    ([0.0, 0.0, 9.81], [100.0, 0.0, 0.0], REASON_OUT_OF_RANGE),
])
def test_imu_raw_problem(accel, gyro, reason):
    assert imu_raw_problem(accel, gyro)[0] == reason


@pytest.mark.parametrize('state, reason', [
    ([0.05, 0.1, 1e6, 20.0], ''),            # the wheel angle accumulates: no limit
    ([4.0, 0.0, 0.0, 0.0], REASON_OUT_OF_RANGE),
    ([0.0, 0.0, 0.0, 1e4], REASON_OUT_OF_RANGE),
    ([0.0, math.inf, 0.0, 0.0], REASON_NON_FINITE),
    ([0.0, 0.0], REASON_DECODE),
])
def test_state_problem(state, reason):
    assert state_problem(state)[0] == reason


@pytest.mark.parametrize('module', ['supervisor', 'control_loop'])
def test_core_does_not_import_rclpy(module):
    code = (f'import sys, rwbike_control.{module}; '
            'sys.exit(1 if "rclpy" in sys.modules else 0)')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


# --- arming -------------------------------------------------------------------------------

@pytest.mark.parametrize('tilt_deg', [0.0, 1.0, 2.0, 3.0, -3.0, 4.9])
def test_auto_arms_near_upright(tilt_deg):
    out = step(make(), T0, upright(tilt_deg))
    assert out.state is SupervisorState.ARMED
    assert out.active == 'lmpc' and not out.fallback
    assert out.voltage == SCRIPTED_VOLTAGE
    assert out.counters['arms'] == 1
    assert out.level == 'OK'


@pytest.mark.parametrize('tilt_deg', [5.0, -6.0, 20.0])
def test_does_not_auto_arm_when_tilted(tilt_deg):
    sup = make()
    for t in times(5):
        out = step(sup, t, upright(tilt_deg))
        assert out.state is SupervisorState.DISARMED
        assert out.voltage == 0.0 and out.active == 'none'
    assert out.level == 'OK'


def test_does_not_arm_without_data():
    sup = make()
    out = sup.tick(T0, upright())
    assert out.state is SupervisorState.DISARMED
    assert out.voltage == 0.0
    assert out.faults == ('stale:true_state',)
    assert out.level == 'WARN'


def test_arm_request_when_auto_arm_is_off():
    sup = make(auto_arm=False)
    out = step(sup, T0, upright(2.0))
    assert out.state is SupervisorState.DISARMED and out.voltage == 0.0
    ok, message = sup.request_arm(T0 + 0.005)
    assert ok and message == 'armed (was disarmed)'
    out = step(sup, T0 + DT, upright(2.0))
    assert out.state is SupervisorState.ARMED and out.voltage == SCRIPTED_VOLTAGE
    assert sup.request_arm(T0 + 0.015) == (True, 'already armed')


def test_arm_request_refusals():
    sup = make(auto_arm=False)
    ok, message = sup.request_arm(T0)
    assert not ok and 'no fresh data from true_state' in message
    feed(sup, T0)
    ok, message = sup.request_arm(T0)
    assert not ok and message == 'refused: no valid state received yet'
    sup.tick(T0, upright(7.5))
    ok, message = sup.request_arm(T0)
    assert not ok and 'tilt 7.50 deg is not near upright' in message and '< 5 deg' in message
    ok, message = sup.request_arm(T0 + 0.2)   # the data has gone stale meanwhile
    assert not ok and 'no fresh data' in message
    assert sup.counters()['arm_refused'] == 4
    assert sup.state is SupervisorState.DISARMED


def test_disarm_stops_the_motor_and_inhibits_auto_arm():
    sup = make()
    assert step(sup, T0, upright()).state is SupervisorState.ARMED
    assert sup.request_disarm(T0 + 0.005) == (True, 'disarmed')
    for t in times(5, T0 + DT):
        out = step(sup, t, upright())
        assert out.state is SupervisorState.DISARMED and out.voltage == 0.0
    assert sup.request_arm(t)[0]
    assert step(sup, t + DT, upright()).state is SupervisorState.ARMED


def test_arming_resets_the_strategy_from_the_state_and_zero_volts():
    strategy = ScriptedStrategy()
    sup = make(strategy)
    x = upright(2.0)
    step(sup, T0, x)
    assert len(strategy.resets) == 1
    np.testing.assert_array_equal(strategy.resets[0][0], x)
    assert strategy.resets[0][1] == 0.0


# --- stale input ----------------------------------------------------------------------------

@pytest.mark.parametrize('sensing', ['ideal', 'imu'])
def test_stale_source_faults_within_one_period_and_recovers(sensing):
    required = sources_for_sensing(sensing)
    sup = make(required_sources=required)
    for t in times(10):
        assert step(sup, t, upright()).state is SupervisorState.ARMED
    last = t
    dead = required[-1]
    alive = [s for s in required if s != dead]
    ticks = times(10, last + DT)
    for t in ticks:
        out = step(sup, t, upright(), sources=alive)
        age = t - last
        if age <= 0.05 + 1e-9:
            assert out.state is SupervisorState.ARMED, age
        else:
            assert out.state is SupervisorState.FAULT, age
            assert out.voltage == 0.0 and out.active == 'none'
            assert out.faults == (f'stale:{dead}',)
            assert out.level == 'ERROR'
            break
    # The first faulted tick is the first one after the timeout: within one period.
    assert t - last == pytest.approx(0.06)
    assert out.counters['faults'] == 1
    # Fresh again, near upright: recovers by itself, strategy restarted from 0 V.
    out = step(sup, t + DT, upright(2.0))
    assert out.state is SupervisorState.ARMED and out.voltage == SCRIPTED_VOLTAGE
    assert out.counters['recoveries'] == 1
    assert sup.strategy.resets[-1][1] == 0.0


def test_inputs_not_ready_give_zero_volts_no_arming_and_a_fault_that_clears():
    # A filter calibrating (imu/data flagged not valid): fresh data, but not to act on.
    sup = make(required_sources=sources_for_sensing('imu'))
    for t in times(5):
        feed(sup, t)
        out = sup.tick(t, upright(), not_ready=(SOURCE_IMU,))
        assert out.state is SupervisorState.DISARMED and out.voltage == 0.0
        assert out.faults == (f'{FAULT_NOT_READY}:{SOURCE_IMU}',) and out.level == 'WARN'
    ok, message = sup.request_arm(t)
    assert not ok and 'imu not valid yet' in message
    out = step(sup, t + DT, upright())          # valid from now on: arms by itself
    assert out.state is SupervisorState.ARMED and out.voltage == SCRIPTED_VOLTAGE
    # A filter restarted while armed: FAULT at 0 V, recovered once valid again.
    feed(sup, t + 2 * DT)
    out = sup.tick(t + 2 * DT, upright(), not_ready=(SOURCE_IMU,))
    assert out.state is SupervisorState.FAULT and out.voltage == 0.0
    out = step(sup, t + 3 * DT, upright())
    assert out.state is SupervisorState.ARMED and out.counters['recoveries'] == 1


def test_stale_timeout_is_exact_in_nanoseconds():
    sup = make()
    step(sup, 1.0, upright())
    assert sup.tick(1.05, upright()).state is SupervisorState.ARMED   # age exactly 50 ms
    assert sup.tick(1.0500001, upright()).state is SupervisorState.FAULT


def test_fault_does_not_clear_beyond_the_recoverable_tilt():
    sup = make()
    step(sup, T0, upright())
    out = sup.tick(T0 + 0.1, upright())
    assert out.state is SupervisorState.FAULT
    out = step(sup, T0 + 0.11, upright(4.0))   # fresh, but beyond 3.5 deg
    assert out.state is SupervisorState.FAULT and out.voltage == 0.0
    assert out.faults == (FAULT_TILT_UNRECOVERABLE,)
    out = step(sup, T0 + 0.12, upright(3.4))
    assert out.state is SupervisorState.ARMED


def test_invalid_state_is_a_fault_not_an_exception():
    sup = make()
    step(sup, T0, upright())
    for k, bad in enumerate([None, [math.nan, 0, 0, 0], [0.0, 0.0], 'upright',
                             [0, math.inf, 0, 0]]):
        out = step(sup, T0 + (k + 1) * DT, bad)
        assert out.state is SupervisorState.FAULT
        assert out.voltage == 0.0
        assert FAULT_INVALID_STATE in out.faults
    assert step(sup, T0 + 0.1, upright()).state is SupervisorState.ARMED


# --- bad samples and time jumps -------------------------------------------------------------

def test_rejected_samples_are_counted_and_do_not_refresh():
    sup = make()
    feed(sup, T0)
    verdicts = [
        sup.input_sample(SOURCE_TRUE_STATE, T0 + 0.01, T0 + 0.01, ok=False,
                         reason=REASON_NON_FINITE),
        sup.input_sample(SOURCE_TRUE_STATE, T0 + 0.02, T0 + 0.02, ok=False),
        sup.input_sample(SOURCE_TRUE_STATE, math.nan, T0 + 0.03),
        sup.input_sample(SOURCE_TRUE_STATE, T0, T0 + 0.04),            # repeated stamp
        sup.input_sample(SOURCE_TRUE_STATE, T0 - 0.5, T0 + 0.05),      # out of order
        sup.input_sample(SOURCE_TRUE_STATE, 'soon', T0 + 0.055),
        sup.input_sample(SOURCE_TRUE_STATE, 1e300, T0 + 0.056),
        sup.input_sample(SOURCE_TRUE_STATE, -2.0, T0 + 0.057),
    ]
    reasons = [v.reason for v in verdicts]
    assert reasons == [REASON_NON_FINITE, 'invalid', REASON_STAMP_NOT_FINITE,
                       REASON_STAMP_REPEATED, REASON_STAMP_BACKWARDS, REASON_STAMP_NOT_FINITE,
                       REASON_STAMP_OUT_OF_RANGE, REASON_STAMP_OUT_OF_RANGE]
    assert not any(v.accepted or v.reset for v in verdicts)
    assert verdicts[0].counter == 'input_rejected:true_state:non_finite'
    counters = sup.counters()
    assert counters['input_rejected:true_state:stamp_not_finite'] == 2
    assert counters['input_rejected:true_state:stamp_backwards'] == 1
    # Only the first sample was good: by T0 + 0.06 the source is stale.
    out = sup.tick(T0 + 0.06, upright())
    assert out.faults == ('stale:true_state',)


def test_clock_jump_back_is_a_reset_not_a_fault():
    strategy = ScriptedStrategy()
    sup = make(strategy)
    for t in times(20, 5.0):
        out = step(sup, t, upright())
    resets = len(strategy.resets)
    # A looped replay with --clock: the clock and the stamps restart at 1.0 s.
    verdict = sup.input_sample(SOURCE_TRUE_STATE, 1.0, 1.0)
    assert verdict.accepted and verdict.reset
    out = sup.tick(1.0, upright(2.0))
    assert out.reset and out.state is SupervisorState.ARMED and out.faults == ()
    assert out.counters['time_resets'] == 1
    assert len(strategy.resets) == resets + 1   # reset once, at this tick
    np.testing.assert_array_equal(strategy.resets[-1][0], upright(2.0))
    # The next tick is normal again.
    out = step(sup, 1.01, upright())
    assert not out.reset and out.counters['time_resets'] == 1


def test_clock_jump_back_keeps_ages():
    sup = make()
    step(sup, 5.0, upright())
    sup.tick(5.04, upright())
    out = sup.tick(1.0, upright())           # clock jumped back by 4.04 s
    assert out.reset and out.state is SupervisorState.ARMED   # age 40 ms, still fresh
    assert sup.tick(1.02, upright()).state is SupervisorState.FAULT   # age 60 ms


def test_stamp_loop_without_clock_jump_is_a_reset():
    sup = make(required_sources=sources_for_sensing('imu'))
    for t in times(10):
        for source in sup.config.required_sources:
            assert sup.input_sample(source, t + 20.0, t).accepted   # bag stamps 21.0 s on
    now = T0 + 0.1
    # The replay loops: stamps restart 10 s back while the node's clock goes on.
    v_imu = sup.input_sample(SOURCE_IMU, 11.0, now)
    v_wheel = sup.input_sample(SOURCE_WHEEL, 11.0, now)
    assert v_imu.accepted and v_imu.reset
    assert v_wheel.accepted and not v_wheel.reset   # one reset for the whole loop
    out = sup.tick(now, upright())
    assert out.reset and out.faults == ()
    assert out.counters['time_resets'] == 1


# --- solver failures and the LQR fallback ---------------------------------------------------

@pytest.mark.parametrize('kind, reason', [
    ('raise', 'exception'), ('fail', 'failed'), ('slow', 'overrun'), ('nan', 'non_finite')])
def test_single_failure_uses_lqr_for_that_tick(kind, reason):
    strategy = ScriptedStrategy(plan={2: kind})
    sup = make(strategy)
    ts = times(5)
    outs = [step(sup, t, upright(1.0)) for t in ts]
    assert [o.fallback for o in outs] == [False, False, True, False, False]
    failed = outs[2]
    assert failed.state is SupervisorState.ARMED
    assert failed.active == 'lqr' and failed.selected == 'lmpc'
    assert failed.voltage == pytest.approx(lqr_voltage(upright(1.0)))
    assert failed.faults == (f'strategy_failure:{reason}',)
    assert failed.counters[f'strategy_failure:lmpc:{reason}'] == 1
    assert failed.level == 'WARN' and 'fallback for lmpc' in failed.message
    assert failed.detail
    assert outs[3].voltage == SCRIPTED_VOLTAGE


def test_exception_detail_is_reported():
    sup = make(ScriptedStrategy(plan={0: 'raise'}))
    out = step(sup, T0, upright())
    assert 'lmpc raised RuntimeError: scripted failure' in out.detail


def test_latch_after_three_failures_and_resume_after_fifty_good_shadows():
    # Calls 0..2 fail -> latched; shadow call 20 fails -> the good count restarts.
    strategy = ScriptedStrategy(plan={0: 'fail', 1: 'raise', 2: 'slow', 20: 'nan'})
    sup = make(strategy)
    outs = [step(sup, t, upright()) for t in times(80)]
    assert [o.fallback for o in outs[:3]] == [True, True, True]
    assert FAULT_FALLBACK_LATCHED not in outs[1].faults
    assert FAULT_FALLBACK_LATCHED in outs[2].faults
    assert outs[2].counters['fallback_latched'] == 1
    # While latched the strategy is solved every tick as a shadow.
    assert strategy.calls == 80
    # Good shadow solves: calls 3..19 (17), then 21..70 (50): released on call 70.
    for k in range(3, 71):
        assert outs[k].fallback and outs[k].active == 'lqr', k
        assert outs[k].result is not None
    assert outs[70].counters['fallback_released'] == 1
    assert FAULT_FALLBACK_LATCHED not in outs[70].faults
    assert not outs[71].fallback and outs[71].voltage == SCRIPTED_VOLTAGE
    assert outs[79].counters['shadow_failure:lmpc:non_finite'] == 1
    assert outs[79].counters['fallback_ticks'] == 71
    # On latching the shadow got a fresh start from the LQR command.
    assert strategy.resets[-1][1] == pytest.approx(outs[2].voltage)


def test_failures_that_are_not_consecutive_do_not_latch():
    strategy = ScriptedStrategy(plan={0: 'fail', 1: 'fail', 3: 'fail', 4: 'fail'})
    sup = make(strategy)
    outs = [step(sup, t, upright()) for t in times(6)]
    assert [o.fallback for o in outs] == [True, True, False, True, True, False]
    assert 'fallback_latched' not in outs[-1].counters


def test_lqr_as_selected_strategy_runs_without_fallback():
    sup = make(make_strategy('lqr'))
    out = step(sup, T0, upright(1.0))
    assert out.active == 'lqr' and not out.fallback
    assert out.voltage == pytest.approx(lqr_voltage(upright(1.0)))


def test_failing_fallback_gives_zero_volts():
    sup = Supervisor(SupervisorConfig(), ScriptedStrategy(default='raise'),
                     ScriptedStrategy(default='raise', name='lqr'))
    out = step(sup, T0, upright())
    assert out.voltage == 0.0 and out.active == 'none' and out.fallback
    assert FAULT_FALLBACK_FAILED in out.faults
    assert out.counters['strategy_failure:lqr:exception'] == 1


def test_strategy_whose_reset_raises_does_not_propagate():
    class BadReset(ScriptedStrategy):
        def reset(self, state=None, last_voltage=0.0):
            raise ValueError('cannot reset')

    out = step(make(BadReset()), T0, upright())
    assert out.state is SupervisorState.ARMED and out.voltage == SCRIPTED_VOLTAGE
    assert 'cannot reset' in out.detail
    assert out.counters['strategy_failure:lmpc:reset_exception'] == 1


# --- strategy switching ---------------------------------------------------------------------

def test_set_strategy_is_bumpless_and_clears_the_latch():
    first = ScriptedStrategy(default='fail')
    sup = make(first)
    for t in times(4):
        out = step(sup, t, upright(1.0))
    assert FAULT_FALLBACK_LATCHED in out.faults
    second = ScriptedStrategy(name='nmpc')
    sup.set_strategy(second, LQR)
    x = upright(1.5)
    out = step(sup, t + DT, x)
    assert out.active == 'nmpc' and not out.fallback and out.voltage == SCRIPTED_VOLTAGE
    reset_state, reset_voltage = second.resets[-1]
    np.testing.assert_array_equal(reset_state, x)
    assert reset_voltage == pytest.approx(lqr_voltage(upright(1.0)))   # the last command


def test_the_fallback_is_the_one_given_and_of_the_strategy_configuration():
    # The supervisor designs no LQR of its own: it applies the one it is given (the
    # switcher's), which must be of the selected strategy's configuration.
    sup = make(make_strategy('lqr'))
    assert sup.fallback is LQR
    config = StrategyConfig(q_diag=(100.0, 0.0, 0.001, 0.0))
    other = LqrStrategy(config)
    sup.set_strategy(ScriptedStrategy(config=config, plan={0: 'fail'}), other)
    assert sup.fallback is other
    out = step(sup, T0, upright(1.0))
    assert out.fallback and out.voltage == other.compute(upright(1.0)).voltage
    with pytest.raises(ValueError, match='must be designed with the configuration'):
        sup.set_strategy(ScriptedStrategy(), other)
    with pytest.raises(ValueError, match='must be designed with the configuration'):
        Supervisor(SupervisorConfig(), ScriptedStrategy(config=config), LQR)
    with pytest.raises(ValueError, match='strategy must be a Strategy'):
        sup.set_strategy(None, LQR)


# --- falls ----------------------------------------------------------------------------------

def test_fall_latches_and_needs_an_upright_rearm():
    sup = make()
    for t in times(5):
        step(sup, t, upright())
    over = times(20, t + DT)
    for t in over:
        out = step(sup, t, upright(30.0))
        if t - over[0] <= 0.1 + 1e-9:
            assert out.state is SupervisorState.ARMED, t
        else:
            break
    assert out.state is SupervisorState.FALLEN and out.voltage == 0.0
    assert out.faults == (FAULT_FALLEN,) and out.counters['falls'] == 1
    assert t - over[0] == pytest.approx(0.11)
    ok, message = sup.request_arm(t)
    assert not ok and 'not near upright' in message
    # Lifted upright: still FALLEN (latched, no auto-arm) until a request.
    lifted = t + DT
    for t in times(5, lifted):
        out = step(sup, t, upright(1.0))
        assert out.state is SupervisorState.FALLEN and out.voltage == 0.0
    ok, message = sup.request_arm(t)
    assert ok and message == 'armed (was fallen)'
    assert step(sup, t + DT, upright(1.0)).state is SupervisorState.ARMED


def test_short_excursion_beyond_the_fall_limit_is_not_a_fall():
    sup = make()
    step(sup, T0, upright())
    start = T0 + DT
    # 80 ms beyond -25 deg, 200 ms upright, 80 ms beyond +25 deg: no fall.
    for tilt_deg, n in ((-26.0, 8), (2.0, 20), (26.0, 8)):
        for t in times(n, start):
            assert step(sup, t, upright(tilt_deg)).state is SupervisorState.ARMED
        start = t + DT


def test_fall_is_detected_during_a_fault():
    sup = make()
    step(sup, T0, upright())
    assert sup.tick(T0 + 0.2, upright()).state is SupervisorState.FAULT
    for t in times(15, T0 + 0.21):
        out = step(sup, t, upright(40.0))
    assert out.state is SupervisorState.FALLEN


# --- output guard ---------------------------------------------------------------------------

def test_output_is_clamped_to_the_voltage_limit():
    sup = make(ScriptedStrategy(default='huge'), voltage_limit_v=6.0)
    out = step(sup, T0, upright())
    assert out.voltage == 6.0
    assert out.counters['output_guard:clamped'] == 1


def test_set_voltage_limit_moves_the_output_guard():
    sup = make(ScriptedStrategy(default='huge'))
    assert step(sup, T0, upright()).voltage == LIMIT
    sup.set_voltage_limit(5.0)
    assert step(sup, T0 + DT, upright()).voltage == 5.0
    assert sup.config.voltage_limit_v == 5.0
    with pytest.raises(ValueError, match='voltage_limit_v must be a finite number > 0'):
        sup.set_voltage_limit(math.inf)


# --- property tests -------------------------------------------------------------------------

floats = st.floats(allow_nan=True, allow_infinity=True)
behaviours = st.sampled_from(['ok', 'raise', 'fail', 'slow', 'nan', 'huge'])
states = st.one_of(
    st.none(),
    st.lists(floats, min_size=4, max_size=4),
    st.lists(st.floats(-0.2, 0.2), min_size=4, max_size=4),
    st.lists(floats, min_size=0, max_size=6),
)
operations = st.one_of(
    st.tuples(st.just('sample'), st.sampled_from(['imu', 'wheel', 'true_state']), floats,
              st.booleans()),
    st.tuples(st.just('tick'), states),
    st.tuples(st.just('arm')),
    st.tuples(st.just('disarm')),
)
clock_steps = st.one_of(st.just(DT), st.just(0.0), st.floats(-5.0, 5.0))


@settings(max_examples=150, deadline=None)
@given(ops=st.lists(st.tuples(operations, clock_steps), max_size=60),
       plan=st.dictionaries(st.integers(0, 60), behaviours),
       limit=st.floats(0.5, 24.0),
       sensing=st.sampled_from(['ideal', 'imu']))
def test_output_is_always_finite_and_within_the_limit(ops, plan, limit, sensing):
    strategy = ScriptedStrategy(plan=plan)
    sup = Supervisor(SupervisorConfig(required_sources=sources_for_sensing(sensing),
                                      voltage_limit_v=limit), strategy, LQR)
    now = T0
    for op, dt in ops:
        now = max(0.0, now + dt)
        kind = op[0]
        if kind == 'sample':
            _, source, stamp, ok = op
            verdict = sup.input_sample(source, stamp, now, ok=ok, reason='test')
            assert verdict.accepted == (not verdict.counter)
        elif kind == 'tick':
            out = sup.tick(now, op[1])
            assert math.isfinite(out.voltage) and abs(out.voltage) <= limit
            assert isinstance(out.state, SupervisorState)
            if out.state is not SupervisorState.ARMED:
                assert out.voltage == 0.0 and out.active == 'none'
            assert out.level in ('OK', 'WARN', 'ERROR')
            assert all(isinstance(f, str) for f in out.faults)
        elif kind == 'arm':
            ok, message = sup.request_arm(now)
            assert isinstance(ok, bool) and message
        else:
            assert sup.request_disarm(now)[0]


@settings(max_examples=100, deadline=None)
@given(tilts=st.lists(st.floats(-0.3, 0.3), min_size=1, max_size=40),
       plan=st.dictionaries(st.integers(0, 40), behaviours))
def test_armed_output_is_the_strategy_or_the_lqr_law(tilts, plan):
    sup = make(ScriptedStrategy(plan=plan))
    lqr = LqrStrategy(StrategyConfig())
    for k, tilt in enumerate(tilts):
        x = np.array([tilt, 0.0, 0.0, 0.0])
        out = step(sup, T0 + k * DT, x)
        if out.state is not SupervisorState.ARMED:
            continue
        if out.fallback:
            assert out.voltage == pytest.approx(lqr.compute(x).voltage)
        else:   # the strategy's own command, clamped by the output guard
            assert out.voltage in (SCRIPTED_VOLTAGE, LIMIT)


# --- burst logging --------------------------------------------------------------------------

def test_burst_log_logs_the_first_then_a_summary():
    log = BurstLog(quiet_s=1.0)
    key = 'input_rejected:imu:non_finite'
    assert log.event(key, 10.0)
    assert not any(log.event(key, 10.0 + 0.01 * k) for k in range(1, 50))
    assert log.poll(10.9) == ()                      # the burst goes on
    (summary,) = log.poll(11.6)
    assert summary.key == key and summary.count == 50
    assert summary.first_s == 10.0 and summary.last_s == pytest.approx(10.49)
    assert '49 not logged' in summary.message
    assert log.poll(20.0) == ()
    assert log.event(key, 30.0)                      # a new burst is logged again


def test_burst_log_single_event_has_no_summary_and_keys_are_separate():
    log = BurstLog(quiet_s=0.5)
    assert log.event('a', 1.0)
    assert log.event('b', 1.1)
    assert not log.event('b', 1.2)
    assert log.event('a', 2.0)                       # 'a' burst ended silently (one event)
    summaries = log.poll(3.0)
    assert [(s.key, s.count) for s in summaries] == [('b', 2)]


def test_burst_log_clock_back_ends_a_burst():
    log = BurstLog()
    assert log.event('k', 5.0)
    assert not log.event('k', 5.1)
    assert log.event('k', 1.0)
    assert [s.count for s in log.poll(1.0)] == [2]


def test_burst_log_rejects_bad_quiet_time():
    with pytest.raises(ValueError, match='quiet_s'):
        BurstLog(quiet_s=0)


# --- with the real strategies on the nonlinear model ----------------------------------------

@pytest.mark.parametrize('name', ['lqr', 'lmpc', 'nmpc'])
def test_real_strategies_balance_from_three_degrees(name):
    params = preset('paper')
    sup = Supervisor(SupervisorConfig(), make_strategy(name, StrategyConfig()), LQR)
    x = upright(3.0)
    t = T0
    for _ in range(300):
        out = step(sup, t, x)
        assert out.state is SupervisorState.ARMED
        assert abs(out.voltage) <= LIMIT
        x = integrate(params, x, out.voltage, DT)
        t += DT
    assert abs(math.degrees(x[0])) < 0.2
    assert out.selected == name
