"""Tests of the motor command watchdog core (rwbike_plant.watchdog)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_plant.watchdog import CommandWatchdog

MS = 1_000_000   # ns
T0 = 1_000 * MS


def test_zero_volts_before_the_first_command():
    wd = CommandWatchdog(0.1)
    assert wd.output(T0) == 0.0
    status = wd.status(T0)
    assert not status.commanded and not status.tripped and status.trips == 0
    assert status.level == 'WARN' and 'no command received yet' in status.message
    assert wd.deadline_ns() is None


@pytest.mark.parametrize('timeout_s', [0.05, 0.1, 0.25])
def test_holds_the_command_until_the_timeout_then_zero(timeout_s):
    wd = CommandWatchdog(timeout_s)
    assert wd.command(3.5, T0)
    timeout_ns = int(round(timeout_s * 1e9))
    assert wd.deadline_ns() == T0 + timeout_ns
    assert wd.output(T0 + timeout_ns - 1) == 3.5
    assert wd.status(T0 + timeout_ns - 1).level == 'OK'
    assert wd.output(T0 + timeout_ns) == 0.0
    status = wd.status(T0 + timeout_ns + 5 * MS)
    assert status.tripped and status.trips == 1 and status.voltage == 0.0
    assert status.level == 'WARN'
    assert f'no command for {timeout_s:g} s' in status.message
    assert status.values()['watchdog_active'] == 'true'
    assert wd.deadline_ns() is None
    # The next command clears it.
    assert wd.command(-2.0, T0 + 2 * timeout_ns)
    assert wd.output(T0 + 2 * timeout_ns) == -2.0
    assert not wd.status(T0 + 2 * timeout_ns).tripped
    assert wd.status(T0 + 2 * timeout_ns).trips == 1


def test_regular_commands_never_trip():
    wd = CommandWatchdog(0.1)
    for k in range(100):
        wd.command(1.0, T0 + k * 10 * MS)
        assert wd.output(T0 + k * 10 * MS + 9 * MS) == 1.0
    assert wd.status(T0 + 1000 * MS).trips == 0


def test_one_trip_per_silence():
    wd = CommandWatchdog(0.1)
    wd.command(1.0, T0)
    for k in range(1, 50):
        wd.output(T0 + k * 50 * MS)
    assert wd.status(T0 + 3000 * MS).trips == 1


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf, 'fast', None])
def test_non_finite_commands_are_refused_and_do_not_feed_it(bad):
    wd = CommandWatchdog(0.1)
    wd.command(2.0, T0)
    assert not wd.command(bad, T0 + 50 * MS)
    assert wd.output(T0 + 60 * MS) == 2.0           # the old command is kept
    assert wd.output(T0 + 100 * MS) == 0.0          # and still expires on time
    assert wd.status(T0 + 100 * MS).rejected == 1


def test_clips_to_the_voltage_limit():
    wd = CommandWatchdog(0.1, voltage_limit_v=12.0)
    assert wd.command(30.0, T0)
    assert wd.output(T0) == 12.0
    assert wd.command(-13.0, T0 + MS)
    assert wd.output(T0 + MS) == -12.0
    assert wd.status(T0 + MS).clipped == 2


def test_zero_timeout_disables_it():
    wd = CommandWatchdog(0.0)
    wd.command(4.0, T0)
    assert wd.deadline_ns() is None
    assert wd.output(T0 + 3600 * 1000 * MS) == 4.0


def test_clock_going_back_trips_it():
    wd = CommandWatchdog(0.1)
    wd.command(4.0, T0)
    assert wd.output(T0 - 5 * MS) == 0.0
    assert wd.status(T0 - 5 * MS).trips == 1


def test_status_gives_the_times_of_the_last_command_and_of_the_trip():
    wd = CommandWatchdog(0.1)
    assert wd.status(T0).last_command_ns is None and wd.status(T0).tripped_at_ns is None
    wd.command(1.0, T0 + 7 * MS)
    late = wd.status(T0 + 500 * MS)      # queried long after: the trip is at the deadline
    assert late.last_command_ns == T0 + 7 * MS and late.tripped_at_ns == T0 + 107 * MS
    assert late.values()['watchdog_tripped_at_s'] == '1.107000000'
    assert late.values()['last_command_time_s'] == '1.007000000'
    wd.command(1.0, T0 + 600 * MS)
    assert not wd.tripped and wd.tripped_at_ns == T0 + 107 * MS and wd.trips == 1


def test_set_timeout():
    wd = CommandWatchdog(0.1)
    wd.command(1.0, T0)
    wd.set_timeout(0.02)
    assert wd.output(T0 + 20 * MS) == 0.0
    with pytest.raises(ValueError, match='command_timeout_s must be a finite number >= 0'):
        wd.set_timeout(-1)


@pytest.mark.parametrize('kwargs, match', [
    ({'command_timeout_s': -0.1}, 'command_timeout_s'),
    ({'command_timeout_s': math.nan}, 'command_timeout_s'),
    ({'command_timeout_s': 'soon'}, 'command_timeout_s'),
    ({'voltage_limit_v': 0.0}, 'voltage_limit_v'),
    ({'voltage_limit_v': math.inf}, 'voltage_limit_v'),
])
def test_rejects_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CommandWatchdog(**kwargs)


@settings(max_examples=200, deadline=None)
@given(events=st.lists(st.tuples(st.integers(0, 300 * MS),
                                 st.one_of(st.none(), st.floats(allow_nan=True,
                                                                allow_infinity=True))),
                       max_size=40),
       timeout_ms=st.integers(1, 200))
def test_output_is_the_newest_finite_command_within_the_timeout_or_zero(events, timeout_ms):
    wd = CommandWatchdog(timeout_ms / 1000.0, voltage_limit_v=12.0)
    now = T0
    last_time, last_voltage = None, 0.0
    for dt, voltage in events:
        now += dt
        if voltage is not None and wd.command(voltage, now):
            last_time, last_voltage = now, max(-12.0, min(12.0, voltage))
        out = wd.output(now)
        assert math.isfinite(out) and abs(out) <= 12.0
        fresh = last_time is not None and now - last_time < timeout_ms * MS
        assert out == (last_voltage if fresh else 0.0)
