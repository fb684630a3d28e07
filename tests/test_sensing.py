"""The controller's sensing core: sources, the state, the lockstep tick rule.

The checks of the samples (what is refused, and why) are tested through the loop that
makes them, in ``test_control_loop.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rwbike_control.sensing import (
    IMU,
    TRUE_STATE,
    WHEEL,
    GridTimer,
    StateAssembler,
    TickScheduler,
    check_sensing,
    sources_for_sensing,
)

MS = 1_000_000


def assembler(sensing='ideal'):
    return StateAssembler(sensing)


def test_imu_sensing_assembles_the_state_from_imu_and_encoder():
    a = assembler('imu')
    assert a.state() is None
    a.store(IMU, 10, (0.1, 0.2))
    assert a.state() is None  # the wheel is still missing
    a.store(WHEEL, 12, (3.0, 4.0))
    np.testing.assert_array_equal(a.state(), [0.1, 0.2, 3.0, 4.0])
    assert a.oldest_stamp_ns() == 10


def test_unknown_sensing_is_refused():
    with pytest.raises(ValueError, match="unknown sensing 'lidar'.*imu.*ideal"):
        check_sensing('lidar')
    with pytest.raises(ValueError, match="unknown sensing 'lidar'"):
        sources_for_sensing('lidar')
    with pytest.raises(ValueError, match="unknown sensing 'lidar'"):
        StateAssembler('lidar')


def test_forgetting_the_samples_leaves_no_state():
    a = assembler()
    a.store(TRUE_STATE, 5, (0.1, 0.0, 0.0, 0.0))
    a.forget_samples()
    assert a.state() is None and a.latest == {}


# --- the tick rule ----------------------------------------------------------------------------

def test_lockstep_tick_is_pending_until_its_samples_arrive():
    a = assembler('imu')
    s = TickScheduler(a, lockstep=True, stale_timeout_s=0.5)
    a.store(IMU, 0, (0.1, 0.0))
    a.store(WHEEL, 0, (0.0, 0.0))
    assert s.on_tick(10 * MS, wall_s=0.0) == [] and s.pending
    a.store(IMU, 10 * MS, (0.2, 0.0))
    assert s.on_sample() == []  # the wheel sample stamped t_k is still missing
    a.store(WHEEL, 10 * MS, (1.0, 2.0))
    tick, = s.on_sample()
    assert tick.t_ns == 10 * MS and not tick.stale and tick.input_age_s == 0.0
    np.testing.assert_array_equal(tick.state, [0.2, 0.0, 1.0, 2.0])
    assert not s.pending and s.on_sample() == []  # one command per tick


def test_lockstep_tick_with_its_samples_already_there_runs_at_once():
    a = assembler()
    s = TickScheduler(a, lockstep=True, stale_timeout_s=0.5)
    a.store(TRUE_STATE, 10 * MS, (0.1, 0.0, 0.0, 0.0))
    tick, = s.on_tick(10 * MS, wall_s=0.0)
    assert not tick.stale


def test_a_sample_not_yet_valid_completes_the_tick_and_marks_it_not_ready():
    # imu/data of a filter still calibrating: the lockstep tick must still be computed (the
    # loop goes on), but the tick says the imu is not ready, until a valid sample comes.
    a = assembler('imu')
    s = TickScheduler(a, lockstep=True, stale_timeout_s=0.5)
    a.store(WHEEL, 10 * MS, (0.0, 0.0))
    assert s.on_tick(10 * MS, wall_s=0.0) == []
    a.store(IMU, 10 * MS, (0.03, 0.0), valid=False)
    tick, = s.on_sample()
    assert tick.t_ns == 10 * MS and not tick.stale and tick.not_ready == (IMU,)
    np.testing.assert_array_equal(tick.state, [0.03, 0.0, 0.0, 0.0])
    a.store(IMU, 20 * MS, (0.03, 0.0))
    a.store(WHEEL, 20 * MS, (0.0, 0.0))
    tick, = s.on_tick(20 * MS, wall_s=0.0)
    assert tick.not_ready == ()


def test_pending_tick_times_out_on_the_wall_clock_and_is_stale():
    a = assembler()
    s = TickScheduler(a, lockstep=True, stale_timeout_s=0.5)
    a.store(TRUE_STATE, 0, (0.1, 0.0, 0.0, 0.0))
    assert s.on_tick(10 * MS, wall_s=100.0) == []
    assert s.on_wall_time(100.4) == []
    tick, = s.on_wall_time(100.6)
    assert tick.stale and tick.input_age_s == pytest.approx(0.01)
    np.testing.assert_array_equal(tick.state, [0.1, 0.0, 0.0, 0.0])
    assert s.stale_ticks == 1


def test_without_any_sample_the_timed_out_tick_has_no_state():
    s = TickScheduler(assembler(), lockstep=True, stale_timeout_s=0.1)
    s.on_tick(0, wall_s=0.0)
    tick, = s.on_wall_time(1.0)
    assert tick.state is None and tick.stale and math.isinf(tick.input_age_s)


def test_a_new_tick_first_completes_the_pending_one():
    a = assembler()
    s = TickScheduler(a, lockstep=True, stale_timeout_s=10.0)
    a.store(TRUE_STATE, 0, (0.1, 0.0, 0.0, 0.0))
    assert s.on_tick(10 * MS, 0.0) == []
    ticks = s.on_tick(20 * MS, 0.01)
    assert [t.t_ns for t in ticks] == [10 * MS] and ticks[0].stale and s.pending


def test_time_going_back_forgets_the_old_run():
    a = assembler()
    s = TickScheduler(a, lockstep=True, stale_timeout_s=10.0)
    a.store(TRUE_STATE, 3000 * MS, (0.3, 0.0, 0.0, 0.0))
    assert len(s.on_tick(3000 * MS, 0.0)) == 1
    assert s.on_tick(1000 * MS, 1.0) == []  # a new run from t = 1 s: wait for its samples
    assert s.time_jumps_back == 1 and a.state() is None
    a.store(TRUE_STATE, 1000 * MS, (0.1, 0.0, 0.0, 0.0))
    tick, = s.on_sample()
    assert tick.state[0] == 0.1


@pytest.mark.parametrize('age_s,stale', [(0.05, False), (0.3, True)])
def test_realtime_tick_runs_at_once_and_is_stale_when_samples_are_old(age_s, stale):
    a = assembler()
    s = TickScheduler(a, lockstep=False, stale_timeout_s=0.2)
    a.store(TRUE_STATE, 0, (0.1, 0.0, 0.0, 0.0))
    tick, = s.on_tick(int(age_s * 1e9), wall_s=0.0)
    assert tick.stale is stale and not s.pending


@pytest.mark.parametrize('timeout', [0.0, -1.0, math.nan, math.inf])
def test_stale_timeout_must_be_positive_and_finite(timeout):
    with pytest.raises(ValueError, match='stale_timeout_s must be a finite number > 0'):
        TickScheduler(assembler(), lockstep=True, stale_timeout_s=timeout)


@given(st.lists(st.sampled_from(['tick', 'sample', 'wait']), max_size=60))
def test_property_every_tick_is_computed_exactly_once_and_in_order(events):
    a = assembler()
    s = TickScheduler(a, lockstep=True, stale_timeout_s=0.5)
    t_ns, wall, stamp, ticks, computed = 0, 0.0, 0, [], []
    for event in events:
        if event == 'tick':
            t_ns += 10 * MS
            ticks.append(t_ns)
            computed += s.on_tick(t_ns, wall)
        elif event == 'sample':
            stamp = t_ns
            a.store(TRUE_STATE, stamp, (0.01, 0.0, 0.0, 0.0))
            computed += s.on_sample()
        else:
            wall += 0.3
            computed += s.on_wall_time(wall)
    computed += s.on_wall_time(wall + 1.0)
    assert [t.t_ns for t in computed] == ticks
    for tick in computed:  # a tick is stale exactly when it ran without its samples
        assert tick.stale == (tick.state is None or tick.input_age_s > 0)


# --- lockstep: a tick from its samples, before its timer ------------------------------------

def test_lockstep_after_the_first_tick_the_samples_of_the_next_make_it_at_once():
    a = assembler()
    s = TickScheduler(a, lockstep=True, stale_timeout_s=0.5, period_ns=10 * MS)
    a.store(TRUE_STATE, 10 * MS, (0.1, 0.0, 0.0, 0.0))
    assert s.on_sample() == []                  # the first tick waits for its timer
    assert len(s.on_tick(10 * MS, wall_s=0.0)) == 1
    a.store(TRUE_STATE, 15 * MS, (0.2, 0.0, 0.0, 0.0))
    assert s.on_sample() == []                  # inside the period: not a tick's sample
    a.store(TRUE_STATE, 20 * MS, (0.3, 0.0, 0.0, 0.0))
    tick, = s.on_sample()                       # before /clock = 20 ms
    assert tick.t_ns == 20 * MS and not tick.stale and tick.state[0] == 0.3
    assert s.on_tick(15 * MS, wall_s=0.0) == []  # a timer that ran late, the clock behind
    assert s.on_tick(20 * MS, wall_s=0.0) == []  # the tick's own timer: done already
    assert s.ticks_before_timer == 1 and s.time_jumps_back == 0 and not s.pending
    # A restart of time is still one: the timer goes back by more than time_reset_ns.
    assert s.on_tick(0, wall_s=0.0) == [] and s.time_jumps_back == 1


def test_lockstep_a_timer_far_behind_the_ticks_ran_late_unless_beyond_the_reset():
    a = assembler()
    s = TickScheduler(a, lockstep=True, stale_timeout_s=0.5, period_ns=10 * MS,
                      time_reset_ns=1000 * MS)
    a.store(TRUE_STATE, 2000 * MS, (0.1, 0.0, 0.0, 0.0))
    assert len(s.on_tick(2000 * MS, wall_s=0.0)) == 1
    for k in range(1, 4):
        a.store(TRUE_STATE, (2000 + 10 * k) * MS, (0.1, 0.0, 0.0, 0.0))
        assert len(s.on_sample()) == 1
    assert s.on_tick(2010 * MS, wall_s=0.0) == []   # three periods late: nothing to do
    assert s.time_jumps_back == 0
    assert s.on_tick(1000 * MS, wall_s=0.0) == []   # a new run from 1 s
    assert s.time_jumps_back == 1 and a.state() is None


def test_realtime_ticks_never_run_before_their_timer():
    a = assembler()
    s = TickScheduler(a, lockstep=False, stale_timeout_s=0.2, period_ns=10 * MS)
    a.store(TRUE_STATE, 10 * MS, (0.1, 0.0, 0.0, 0.0))
    assert len(s.on_tick(10 * MS, wall_s=0.0)) == 1
    a.store(TRUE_STATE, 20 * MS, (0.1, 0.0, 0.0, 0.0))
    assert s.on_sample() == [] and s.period_ns is None


@pytest.mark.parametrize('period_ns', [0, -1, 0.01, 10.0 * MS])
def test_the_period_must_be_a_positive_integer_of_ns(period_ns):
    with pytest.raises(ValueError, match='period_ns must be an integer > 0'):
        TickScheduler(assembler(), lockstep=True, stale_timeout_s=0.5, period_ns=period_ns)


@given(st.data())
def test_property_lockstep_ticks_do_not_depend_on_the_delivery_order(data):
    """The plant of docs/architecture.md against the scheduler, delivered in any order.

    Period k: the plant publishes the IMU and wheel samples at t_k - 5 ms and t_k, each
    followed by its /clock, then waits for one command. Each topic arrives in order, the
    topics interleave as they may; /clock is best effort (any may be lost; the waiting plant
    publishes it again) and the timer (deadlines n·δ) runs its callback whenever the
    executor gets to it, reading the clock then. Every tick must be computed once, in order,
    from the samples stamped at its time, and never wait for a timeout.
    """
    period, t0, periods = 10 * MS, 1000 * MS, 8
    a = assembler('imu')
    s = TickScheduler(a, lockstep=True, stale_timeout_s=0.5, period_ns=period,
                      time_reset_ns=1000 * MS)
    queues = {IMU: [], WHEEL: [], 'clock': []}
    clock, deadline, timer_ready, computed = 0, period, False, []

    def publish(k):
        t_k = t0 + k * period
        for stamp in ((t_k - 5 * MS, t_k) if k else (t_k,)):
            queues[IMU].append(stamp)
            queues[WHEEL].append(stamp)
            if not data.draw(st.booleans(), 'clock lost'):
                queues['clock'].append(stamp)

    publish(0)
    for _ in range(periods * 20):
        if len(computed) == periods:
            break
        choices = [q for q, items in queues.items() if items] + (['timer'] if timer_ready else [])
        if not choices:   # the plant waits at t_k: /clock = t_k again (the same time)
            queues['clock'].append(t0 + len(computed) * period)
            continue
        what = data.draw(st.sampled_from(sorted(choices)), 'delivered')
        new = []
        if what == 'timer':
            timer_ready = False
            new = s.on_tick(clock, wall_s=0.0)
        elif what == 'clock':
            clock = queues['clock'].pop(0)
            if clock >= deadline:
                timer_ready, deadline = True, (clock // period + 1) * period
        else:
            stamp = queues[what].pop(0)
            a.store(what, stamp, (stamp * 1e-9, 0.0))
            new = s.on_sample()
        for tick in new:
            computed.append(tick)
            if len(computed) < periods:
                publish(len(computed))
    t_ks = [t0 + k * period for k in range(periods)]
    assert [tick.t_ns for tick in computed] == t_ks
    for tick, t_k in zip(computed, t_ks):
        assert not tick.stale and tick.input_age_s == 0.0
        assert tuple(tick.state) == (t_k * 1e-9, 0.0, t_k * 1e-9, 0.0)
    assert s.stale_ticks == 0 and s.time_jumps_back == 0 and not s.pending


# --- the lockstep control timer on sim time ------------------------------------------------------

PERIOD_NS = 10 * MS


def test_the_grid_timer_fires_once_per_period_on_the_plants_two_clocks_a_period():
    # The plant's /clock: t_k, then t_k + 5 ms (the IMU grid), one period after another (the
    # pattern rclpy's EventsExecutor fired twice at t_k and then skipped t_k + δ).
    timer = GridTimer(PERIOD_NS, 0)
    fired = [t for k in range(100, 200) for t in (k * PERIOD_NS, k * PERIOD_NS + 5 * MS)
             if timer.on_clock(t)]
    assert fired == [k * PERIOD_NS for k in range(100, 200)]


@given(steps=st.lists(st.integers(0, 3 * PERIOD_NS), max_size=60),
       start=st.integers(0, 10 * PERIOD_NS))
def test_the_grid_timer_fires_on_the_first_change_into_each_new_period(steps, start):
    # A clock that only goes forward: a firing exactly when the clock enters a later period
    # of the grid start + k δ than the last firing (periods jumped over are skipped).
    timer = GridTimer(PERIOD_NS, start)
    now, last_slot = start, 0
    for step in steps:
        now += step
        slot = (now - start) // PERIOD_NS
        assert timer.on_clock(now) == (slot > last_slot), (now, slot, last_slot)
        if slot > last_slot:
            last_slot = slot
            assert timer.due_ns == start + (slot + 1) * PERIOD_NS


@given(back_ns=st.integers(1, 50 * PERIOD_NS), later_ns=st.integers(0, 3 * PERIOD_NS))
def test_a_clock_set_back_restarts_the_timer_a_period_after_the_new_time(back_ns, later_ns):
    timer = GridTimer(PERIOD_NS, 0)
    assert timer.on_clock(100 * PERIOD_NS)
    restart = 100 * PERIOD_NS - back_ns
    assert not timer.on_clock(restart)
    assert timer.due_ns == restart + PERIOD_NS
    assert timer.on_clock(restart + later_ns) == (later_ns >= PERIOD_NS)


@pytest.mark.parametrize('period', [0, -1, 1.5e7, None])
def test_the_grid_timer_refuses_a_period_that_is_not_a_positive_integer(period):
    match = rf'period_ns must be an integer > 0 \(ns\), got {period!r}'
    with pytest.raises(ValueError, match=match):
        GridTimer(period)
