"""The fault-injection wrapper (rwbike_control.fault_injection) around the real strategies,
alone and under the real supervisor in a closed loop with the nonlinear model (no ROS).

The system-level version of the same faults, over the running processes, is in
``test_faults.py``.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_control.fault_injection import (
    FAULT_INJECTION_MODES,
    SOLVE_CLOCKS,
    FaultInjectingStrategy,
    check_mode,
)
from rwbike_control.samples import state_problem
from rwbike_control.sensing import TRUE_STATE as SOURCE_TRUE_STATE
from rwbike_control.strategies import STRATEGIES, StrategyConfig, make_strategy
from rwbike_control.strategies.lqr import LqrStrategy
from rwbike_control.supervisor import Supervisor
from rwbike_control.supervisor_config import SupervisorConfig
from rwbike_control.supervisor_output import FAULT_FALLBACK_LATCHED, SupervisorState
from rwbike_plant.model import integrate, preset

DT = 0.01
X = np.array([math.radians(2.0), 0.05, 0.3, -1.0])
MPCS = ('lmpc', 'nmpc')


@pytest.mark.parametrize('name', STRATEGIES)
def test_none_passes_the_strategy_through_unchanged(name):
    wrapped = FaultInjectingStrategy(make_strategy(name, StrategyConfig()))
    reference = make_strategy(name, StrategyConfig())
    assert wrapped.name == name and wrapped.config == reference.config
    for k in range(5):
        x = X * (1.0 - 0.1 * k)
        got, want = wrapped.compute(x), reference.compute(x)
        assert (got.voltage, got.success, got.status) == (want.voltage, want.success,
                                                          want.status)
    assert wrapped.injected == 0


@pytest.mark.parametrize('name', STRATEGIES)
def test_fail_reports_failure_of_a_real_solve(name):
    wrapped = FaultInjectingStrategy(make_strategy(name, StrategyConfig()), mode='fail')
    reference = make_strategy(name, StrategyConfig())
    got, want = wrapped.compute(X), reference.compute(X)
    assert not got.success and got.status == f'injected_failure ({want.status})'
    assert got.voltage == want.voltage and math.isfinite(got.voltage)
    assert wrapped.injected == 1


@pytest.mark.parametrize('clock', SOLVE_CLOCKS)
@pytest.mark.parametrize('name', STRATEGIES)
def test_slow_measures_the_solve_and_the_delay_on_either_clock(name, clock):
    wrapped = FaultInjectingStrategy(make_strategy(name, StrategyConfig()), mode='slow',
                                     slow_s=0.1, solve_clock=clock)
    wall = time.perf_counter()
    got = wrapped.compute(X)
    wall = time.perf_counter() - wall
    assert got.success and got.status.startswith('injected_delay')
    assert 0.1 <= got.solve_time_s <= wall     # measured: at least the delay
    wrapped.mode = 'none'
    # Without the delay the solve is far shorter: the best of three, since on the wall
    # clock a loaded machine can deschedule one solve for as long as the delay.
    assert min(wrapped.compute(X).solve_time_s for _ in range(3)) < got.solve_time_s


def test_cpu_clock_does_not_count_time_the_thread_was_not_running():
    class Napping(LqrStrategy):   # a real LQR law that waits (not computing) for 20 ms
        def compute(self, state):
            start = time.perf_counter()
            time.sleep(0.02)
            result = super().compute(state)
            return dataclasses.replace(result, solve_time_s=time.perf_counter() - start)

    wall = FaultInjectingStrategy(Napping(StrategyConfig()), solve_clock='wall')
    cpu = FaultInjectingStrategy(Napping(StrategyConfig()), solve_clock='cpu')
    assert cpu.compute(X).voltage == wall.compute(X).voltage
    assert wall.compute(X).solve_time_s >= 0.02   # the strategy's own (wall) measurement
    assert cpu.compute(X).solve_time_s < 0.01     # the sleep is not CPU time


def test_default_sleep_is_the_control_period_beyond_the_default_budget():
    wrapped = FaultInjectingStrategy(LqrStrategy(StrategyConfig(dt_s=0.02)), mode='slow')
    assert wrapped.slow_s == 0.02 > SupervisorConfig(control_period_s=0.02).solve_budget_s


@pytest.mark.parametrize('kwargs, match', [
    ({'mode': 'explode'}, "unknown fault injection 'explode'"),
    ({'slow_s': 0.0}, 'slow_s must be a finite number > 0'),
    ({'slow_s': math.inf}, 'slow_s'),
    ({'solve_clock': 'sundial'}, "unknown solve_clock 'sundial'"),
])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FaultInjectingStrategy(LqrStrategy(StrategyConfig()), **kwargs)


def test_check_mode_and_wrapping_a_non_strategy():
    assert [check_mode(m) for m in FAULT_INJECTION_MODES] == list(FAULT_INJECTION_MODES)
    with pytest.raises(ValueError, match='inner must be a Strategy'):
        FaultInjectingStrategy(object())


def test_reset_reaches_the_wrapped_strategy():
    inner = make_strategy('lmpc', StrategyConfig())
    wrapped = FaultInjectingStrategy(inner)
    reference = make_strategy('lmpc', StrategyConfig())
    for s in (wrapped, reference):
        s.compute(X)
        s.reset(X * 0.5, 3.0)
    assert wrapped.compute(X).voltage == reference.compute(X).voltage


# --- under the supervisor, in a closed loop ----------------------------------------------------

@pytest.mark.parametrize('mode', ['fail', 'slow'])
@pytest.mark.parametrize('name', MPCS)
def test_supervised_loop_falls_back_latches_and_resumes(name, mode):
    """The rule of issue 5 on a real MPC: LQR the same tick, latch after 3, back after 50."""
    config = StrategyConfig()
    # CPU time, as the node in lockstep: the host's load cannot make a solve overrun.
    wrapped = FaultInjectingStrategy(make_strategy(name, config), slow_s=0.008,
                                     solve_clock='cpu')
    lqr = LqrStrategy(config)
    sup = Supervisor(SupervisorConfig(required_sources=(SOURCE_TRUE_STATE,)), wrapped, lqr)
    params = preset('paper')
    x = np.array([math.radians(2.0), 0.0, 0.0, 0.0])
    fault_from, fault_until = 100, 110           # ticks with the fault injected
    outs = []
    for k in range(260):
        t = 1.0 + k * DT
        wrapped.mode = mode if fault_from <= k < fault_until else 'none'
        assert sup.input_sample(SOURCE_TRUE_STATE, t, t).accepted
        out = sup.tick(t, x)
        outs.append(out)
        if fault_from <= k < fault_until + 50:   # the fallback's ticks: the LQR law exactly
            assert out.fallback and out.active == 'lqr', k
            assert out.voltage == lqr.compute(x).voltage, k
        else:
            assert not out.fallback and out.active == name, k
        x = integrate(params, x, out.voltage, DT, 0.001)
    latched = [k for k, o in enumerate(outs) if FAULT_FALLBACK_LATCHED in o.faults]
    assert latched == list(range(fault_from + 2, fault_until + 49))
    why = 'failed' if mode == 'fail' else 'overrun'
    assert [k for k, o in enumerate(outs) if f'strategy_failure:{why}' in o.faults] == \
        [fault_from, fault_from + 1, fault_from + 2]
    counters = outs[-1].counters
    assert counters['fallback_latched'] == counters['fallback_released'] == 1
    assert counters[f'shadow_failure:{name}:{why}'] == fault_until - fault_from - 3
    assert all(o.state is SupervisorState.ARMED for o in outs)
    assert abs(math.degrees(x[0])) < 0.2       # and the bike is balanced at the end


# --- property: any input sequence, real strategies ----------------------------------------------

_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0.0, 0.01, -0.05, 1e300, -1e300, math.pi, 4.0]),
                    st.floats(-0.2, 0.2))
_stamps = st.one_of(st.sampled_from([1.0, 1.0, 1.01, 0.5, 0.0]),   # repeats, steps back
                    st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(0.0, 5.0))
_steps = st.lists(st.tuples(
    st.lists(st.tuples(_values, _values, _values, _values), max_size=4),   # states of the step
    _stamps, st.sampled_from(FAULT_INJECTION_MODES),
    st.sampled_from([0.0, DT, DT, -0.5, 2.0])), min_size=1, max_size=25)


# A state of 1e300 overflows the strategies' own arithmetic (K @ x, and inf - inf in the
# NMPC's warm start): numpy warns, the supervisor turns the non-finite result into its
# fallback or 0 V. That is the point here.
@pytest.mark.filterwarnings('ignore:overflow encountered:RuntimeWarning')
@pytest.mark.filterwarnings('ignore:invalid value encountered:RuntimeWarning')
@settings(max_examples=40, deadline=None)
@given(steps=_steps, limit=st.floats(0.5, 24.0))
@pytest.mark.parametrize('name', STRATEGIES)
def test_supervised_real_strategy_output_is_finite_and_within_the_limit(name, steps, limit):
    """NaN, Inf, huge values, repeated and backward stamps, failing and slow solves: the
    supervised command of a real strategy is finite and within the limit, at every tick."""
    wrapped = FaultInjectingStrategy(
        make_strategy(name, StrategyConfig(voltage_limit_v=min(limit, 12.0))), slow_s=1e-4,
        solve_clock='cpu')
    sup = Supervisor(SupervisorConfig(required_sources=(SOURCE_TRUE_STATE,),
                                      voltage_limit_v=limit, solve_budget_s=5e-5), wrapped,
                     LqrStrategy(wrapped.config))
    now = 1.0
    for states, stamp, mode, dt in steps:
        now = max(0.0, now + dt)
        wrapped.mode = mode
        for x in states:
            reason, _ = state_problem(x)
            verdict = sup.input_sample(SOURCE_TRUE_STATE, stamp, now, ok=not reason,
                                       reason=reason)
            assert verdict.accepted == (verdict.counter == '')
        x = states[-1] if states else None
        out = sup.tick(now, x)
        assert math.isfinite(out.voltage) and abs(out.voltage) <= limit
        if out.state is not SupervisorState.ARMED:
            assert out.voltage == 0.0
        assert all(v >= 0 for v in out.counters.values())
