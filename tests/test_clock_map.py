"""The MCU-to-host clock mapping (rwbike_plant.clock_map): envelope, drift, wrap, resets."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwbike_plant.clock_map import ClockMapper, McuClockUnwrapper

EPOCH_NS = 1_797_000_000_000_000_000   # a realistic ROS time (epoch ns)


def run(drift_ppm: float, start_us: int, delays_s, period_us: int = 5000):
    """Samples every ``period_us`` of MCU time; returns (true host ns, arrival ns, stamps)."""
    mapper = ClockMapper()
    true, arrivals, stamps = [], [], []
    for k, delay in enumerate(delays_s):
        mcu_us = start_us + k * period_us
        t_ns = EPOCH_NS + int(k * period_us * 1000 / (1 + drift_ppm * 1e-6))
        arrival = t_ns + int(delay * 1e9)
        true.append(t_ns)
        arrivals.append(arrival)
        stamps.append(mapper.stamp(mcu_us % 2 ** 32, arrival))
    return np.array(true), np.array(arrivals), np.array(stamps), mapper


@settings(max_examples=60, deadline=None)
@given(st.floats(-2000, 2000), st.integers(0, 2 ** 32 - 1),
       st.lists(st.floats(0.0, 0.2), min_size=2, max_size=400))
def test_stamps_increase_and_never_follow_their_arrival(drift_ppm, start_us, delays):
    # (Unless the stamp before was already later: an early sample that came late, before
    # the envelope was known; increasing stamps come first, the filter needs them.)
    _, arrivals, stamps, _ = run(drift_ppm, start_us, delays)
    assert np.all(np.diff(stamps) > 0)
    assert np.all(stamps <= np.maximum(arrivals, np.r_[0, stamps[:-1] + 1]))


@settings(max_examples=15, deadline=None)
@given(st.floats(-500, 500), st.integers(0, 2 ** 32 - 1), st.floats(0.0, 0.002),
       st.integers(0, 2 ** 31))
def test_the_envelope_recovers_sample_time_plus_the_smallest_delay(drift_ppm, start_us,
                                                                    base_delay_s, seed):
    # Delays: the base plus heavy-tailed jitter, with every 10th sample at the base (a
    # link at rest between bursts).
    rng = np.random.default_rng(seed)
    n = 3000   # 15 s
    delays = base_delay_s + rng.exponential(0.002, n)
    delays[::10] = base_delay_s
    true, _, stamps, mapper = run(drift_ppm, start_us, delays)
    settled = slice(n // 2, None)   # past the 10 s window
    error_s = (stamps[settled] - (true[settled] + base_delay_s * 1e9)) * 1e-9
    assert np.abs(error_s).max() < 20e-6, np.abs(error_s).max()
    assert mapper.estimate().drift_ppm == pytest.approx(
        (1 / (1 + drift_ppm * 1e-6) - 1) * 1e6, abs=2.0)


def test_a_counter_that_wraps_goes_on():
    true, arrivals, stamps, mapper = run(0.0, 2 ** 32 - 20_000, [0.0005] * 100)
    assert mapper.resets == 0
    np.testing.assert_allclose(np.diff(stamps), 5_000_000, atol=1)


def test_a_counter_that_goes_back_restarts_the_mapping():
    mapper = ClockMapper()
    first = [mapper.stamp(1_000_000 + k * 5000, EPOCH_NS + k * 5_000_000) for k in range(10)]
    # The MCU restarted: its clock is near 0 again; the stamps go on from the arrivals.
    later = mapper.stamp(100, EPOCH_NS + 60_000_000)
    assert mapper.resets == 1 and later == EPOCH_NS + 60_000_000 and later > first[-1]


def test_samples_of_one_instant_share_their_stamp():
    mapper = ClockMapper()
    imu = mapper.stamp(10_000, EPOCH_NS)
    encoder = mapper.stamp(10_000, EPOCH_NS + 200_000)
    assert encoder == imu and mapper.stamp(15_000, EPOCH_NS + 5_000_000) > imu


def test_unwrapper():
    u = McuClockUnwrapper()
    assert [u.unwrap(v) for v in (2 ** 32 - 2, 2 ** 32 - 1, 0, 3)] == \
        [2 ** 32 - 2, 2 ** 32 - 1, 2 ** 32, 2 ** 32 + 3]
    assert u.unwrap(1) is None   # back by 2 µs: a restart, not a wrap


@pytest.mark.parametrize('kwargs, match', [
    ({'window_s': 0.0}, 'window_s must be a finite number > 0'),
    ({'bin_s': 20.0}, r'bin_s \(20.0\) and min_fit_s \(2.0\) must not exceed window_s'),
    ({'max_drift_ppm': float('nan')}, 'max_drift_ppm must be a finite number > 0'),
])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ClockMapper(**kwargs)


@pytest.mark.parametrize('seed', range(3))
def test_bins_the_host_stalled_through_do_not_tilt_the_drift(seed):
    # 10 % of the 0.25 s bins entirely late by 20-300 ms (a stalled host), the others with
    # small jitter: the drift is still found, the stamps still follow the sample instants.
    rng = np.random.default_rng(seed)
    n = 4000   # 20 s
    delays = 0.0003 + rng.exponential(0.0005, n)
    for b in np.flatnonzero(rng.random(n // 50) < 0.1):
        delays[b * 50:(b + 1) * 50] += rng.uniform(0.02, 0.3)
    true, _, stamps, mapper = run(300.0, 0, delays)
    settled = slice(n // 2, None)
    good = delays[settled] < 0.01
    error_s = (stamps[settled] - true[settled]) * 1e-9 - 0.0003
    assert np.abs(error_s[good]).max() < 100e-6, np.abs(error_s[good]).max()
    assert mapper.estimate().drift_ppm == pytest.approx((1 / 1.0003 - 1) * 1e6, abs=5.0)
