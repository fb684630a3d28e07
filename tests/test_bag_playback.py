"""The player's timing without ROS: :class:`rwbike_bag.playback.PlaybackSchedule`.

The player node only follows this schedule (``test_record_play.py`` runs the node); here the
schedule is checked exactly: due times, the bag time of a moment of the pass, and ``/clock``
never running ahead of the next message.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rwbike_bag.playback import PlaybackSchedule

starts = st.integers(min_value=0, max_value=10**12)
rates = st.floats(min_value=0.01, max_value=100.0, allow_nan=False)
offsets = st.integers(min_value=0, max_value=10**11)


@pytest.mark.parametrize(('start_ns', 'rate', 'log_ns', 'due_s'), [
    (0, 1.0, 1_000_000_000, 1.0),
    (1_000_000_000, 1.0, 1_500_000_000, 0.5),
    (1_000_000_000, 2.0, 3_000_000_000, 1.0),
    (0, 0.5, 1_000_000_000, 2.0),
])
def test_due_time_is_the_log_time_after_the_start_over_the_rate(start_ns, rate, log_ns, due_s):
    assert PlaybackSchedule(start_ns, rate).due_s(log_ns) == pytest.approx(due_s)


@given(starts, rates, offsets)
def test_property_bag_time_of_a_due_time_is_the_log_time(start_ns, rate, offset_ns):
    schedule = PlaybackSchedule(start_ns, rate)
    log_ns = start_ns + offset_ns
    # float seconds hold these offsets to well under a microsecond at these rates
    assert abs(schedule.bag_time_ns(schedule.due_s(log_ns)) - log_ns) <= 1_000


@given(starts, rates, offsets, st.floats(min_value=0.0, max_value=1e3))
def test_property_clock_never_passes_the_next_message(start_ns, rate, offset_ns, elapsed_s):
    schedule = PlaybackSchedule(start_ns, rate, clock_hz=100.0)
    next_log_ns = start_ns + offset_ns
    clock = schedule.clock_ns(elapsed_s, next_log_ns)
    assert 0 <= clock <= next_log_ns
    assert clock == min(schedule.bag_time_ns(elapsed_s), next_log_ns)


@given(starts, rates, st.floats(min_value=0.0, max_value=1e3),
       st.floats(min_value=0.0, max_value=1e3))
def test_property_clock_does_not_go_back(start_ns, rate, a_s, b_s):
    schedule = PlaybackSchedule(start_ns, rate, clock_hz=10.0)
    never = 2**62
    early, late = sorted((a_s, b_s))
    assert schedule.clock_ns(early, never) <= schedule.clock_ns(late, never)


@pytest.mark.parametrize(('clock_hz', 'period_s'), [(None, math.inf), (10.0, 0.1),
                                                    (250.0, 0.004)])
def test_clock_period(clock_hz, period_s):
    assert PlaybackSchedule(0, 1.0, clock_hz).clock_period_s == pytest.approx(period_s)


@pytest.mark.parametrize(('kwargs', 'message'), [
    ({'start_ns': -1}, 'start_ns must be an integer >= 0, got -1'),
    ({'start_ns': 1.5}, 'start_ns must be an integer >= 0, got 1.5'),
    ({'start_ns': True}, 'start_ns must be an integer >= 0, got True'),
    ({'start_ns': 0, 'rate': 0.0}, 'rate must be a finite number > 0, got 0.0'),
    ({'start_ns': 0, 'rate': math.inf}, 'rate must be a finite number > 0, got inf'),
    ({'start_ns': 0, 'rate': math.nan}, 'rate must be a finite number > 0, got nan'),
    ({'start_ns': 0, 'clock_hz': 0.0}, 'clock_hz must be a finite number > 0 or None'),
    ({'start_ns': 0, 'clock_hz': -5.0}, 'clock_hz must be a finite number > 0 or None'),
])
def test_bad_schedule_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message.replace('.', r'\.')):
        PlaybackSchedule(**kwargs)
