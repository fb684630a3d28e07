"""The held bike: the release rule (rwbike_plant.hold) and the plant core holding the bike
(rwbike_plant.plant_core), in both modes."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rwbike_imu.complementary import FilterConfig, accel_roll
from rwbike_plant import model, sensors
from rwbike_plant.hold import DEFAULT_MIN_HOLD_S, HoldRelease
from rwbike_plant.plant_core import PlantCore
from rwbike_plant.plant_drivers import LockstepPlant, RealtimePlant

START = 1_000_000_000
MS = 1_000_000
RATES = {'imu': 200.0, 'encoder': 100.0, 'truth': 100.0}
G = 9.81
BIAS = 0.01
TILT_2DEG = (math.radians(2.0), 0.0, 0.0, 0.0)


def _core(x0=TILT_2DEG, noise=0.0):
    imu = sensors.ImuModel(0.25, G, BIAS, noise, noise, np.random.default_rng(0))
    return PlantCore(model.preset('paper'), x0, START, imu=imu,
                     encoder=sensors.EncoderModel(1600), rates_hz=RATES)


# --- the release rule ---------------------------------------------------------------------

def test_release_needs_ready_then_a_command_then_the_minimum_hold():
    hold = HoldRelease(START, min_hold_s=1.5)
    assert hold.holding and hold.earliest_ns == START + 1500 * MS
    assert 'never received' in hold.waiting_for(START)
    hold.on_command()                        # a command before ready: does not count
    hold.on_ready(False, START + 100 * MS)   # the controller's latched False at start
    assert not hold.may_release(START + 2000 * MS)
    assert 'false' in hold.waiting_for(START)
    hold.on_ready(True, START + 200 * MS)
    assert not hold.may_release(START + 2000 * MS)   # no command since True
    assert 'command after' in hold.waiting_for(START)
    hold.on_command()
    assert not hold.may_release(START + 1490 * MS)   # not held long enough
    assert 'minimum hold' in hold.waiting_for(START + 1490 * MS)
    assert hold.may_release(START + 1500 * MS)
    hold.release(START + 1500 * MS)
    assert not hold.holding and hold.released_ns == START + 1500 * MS
    assert hold.held_s(START + 9000 * MS) == pytest.approx(1.5)
    assert not hold.may_release(START + 1600 * MS) and hold.waiting_for(0) == ''


def test_ready_going_false_starts_the_wait_again():
    hold = HoldRelease(START, min_hold_s=0.0)
    hold.on_ready(True, START)
    hold.on_command()
    hold.on_ready(False, START + 10 * MS)    # the controller lost its inputs
    hold.on_command()
    assert not hold.may_release(START + 20 * MS)
    hold.on_ready(True, START + 30 * MS)
    assert not hold.may_release(START + 30 * MS)  # a command after the new True is needed
    hold.on_command()
    assert hold.may_release(START + 40 * MS)


def test_a_repeated_true_keeps_the_command_seen_after_it():
    hold = HoldRelease(START, min_hold_s=0.0)
    hold.on_ready(True, START)
    hold.on_command()
    hold.on_ready(True, START + 5 * MS)      # the same value again (a re-delivery)
    assert hold.may_release(START + 5 * MS)


def test_a_new_subscriber_delays_the_release_until_the_graph_has_settled():
    # Realtime: an observer that matched late gets settle_s of held samples first.
    hold = HoldRelease(START, min_hold_s=0.5, settle_s=1.0)
    hold.on_ready(True, START)
    hold.on_command()
    assert hold.may_release(START + 600 * MS)        # nobody new: as without settle_s
    hold.on_subscriber(START + 700 * MS)             # a recorder discovered the plant late
    assert not hold.may_release(START + 1600 * MS)
    assert 'without a new subscriber' in hold.waiting_for(START + 1600 * MS)
    assert hold.may_release(START + 1700 * MS)


@pytest.mark.parametrize('name', ['min_hold_s', 'settle_s'])
@pytest.mark.parametrize('value', [-1.0, math.nan, math.inf, True, '1'])
def test_hold_times_must_be_finite_numbers_not_below_zero(name, value):
    with pytest.raises(ValueError, match=name):
        HoldRelease(START, **{name: value})


_event = st.one_of(st.tuples(st.just('ready'), st.booleans()),
                   st.tuples(st.just('command'), st.none()),
                   st.tuples(st.just('time'), st.integers(0, 50)))


@given(events=st.lists(_event, max_size=60), min_hold_ms=st.integers(0, 500))
def test_property_released_only_after_ready_then_a_command_and_the_minimum(events,
                                                                           min_hold_ms):
    hold = HoldRelease(START, min_hold_ms * 1e-3)
    now = START
    ready = False
    command_since_ready = False
    for kind, value in events:
        if kind == 'ready':
            if value and not ready:
                command_since_ready = False
            ready = value
            command_since_ready = command_since_ready and value
            hold.on_ready(value, now)
        elif kind == 'command':
            command_since_ready = command_since_ready or ready
            hold.on_command()
        else:
            now += value * 10 * MS
        expected = ready and command_since_ready and now >= START + min_hold_ms * MS
        assert hold.may_release(now) == expected


# --- the plant core holding the bike ---------------------------------------------------------

def test_lockstep_holds_the_bike_at_rest_then_lets_go_at_a_boundary():
    x0 = (math.radians(2.0), 0.0, 0.0, 0.0)
    plant = LockstepPlant(_core(x0), 0.01, duration_s=0.2, hold=True)
    held = [plant.start()]
    for _ in range(150):                     # 1.5 s held: commands answered, time goes on
        held += plant.step(12.0)
    assert plant.core.t_ns == START + 1500 * MS and not plant.finished
    assert plant.released_ns is None and plant.core.applied_v == 0.0
    tilt = math.radians(2.0)
    for s in held:                           # a bike at rest at its initial angles
        if s.truth is not None:
            np.testing.assert_array_equal(s.truth, [tilt, 0.0, 0.0, 0.0])
        if s.encoder is not None:
            assert s.encoder.angle == 0.0 and s.encoder.speed == 0.0
        if s.imu is not None:
            assert accel_roll(s.imu.accel) == pytest.approx(tilt, abs=1e-12)
            np.testing.assert_allclose(s.imu.gyro, [BIAS, 0.0, 0.0], atol=1e-15)
    assert [s.stamp_ns for s in held if s.truth is not None] == [
        START + 10 * MS * k for k in range(151)]
    plant.release()
    assert plant.released_ns == START + 1500 * MS
    voltages = [6.0 * math.sin(0.5 * k) for k in range(20)]
    truth = [plant.step(v)[-1].truth for v in voltages]
    assert plant.finished and plant.core.t_ns == plant.released_ns + 200 * MS
    # From the release on, exactly the bike let go from its initial state.
    x, expected = np.array(x0), []
    for v in voltages:
        x = model.integrate(model.preset('paper'), x, v, 0.01, 0.001)
        expected.append(x)
    np.testing.assert_allclose(truth, expected, rtol=0, atol=1e-12)


def test_realtime_holds_the_bike_and_duration_counts_from_the_release():
    rt = RealtimePlant(_core(), command_timeout_s=0.1, duration_s=0.5, hold=True)
    samples = []
    for k in range(1, 31):                   # 3 s held, the samples at their rates
        samples += rt.tick(START + k * 100 * MS)
    assert len([s for s in samples if s.imu]) == 601 and not rt.finished  # 0 s .. 3 s
    assert rt.core.counters.skipped_s == 0.0
    assert all(s.truth is None or s.truth[1] == 0.0 for s in samples)
    rt.command(12.0, START + 3100 * MS)      # (+12 V drives a positive tilt back)
    assert rt.core.state[0] == math.radians(2.0) and rt.core.applied_v == 0.0
    rt.release(START + 3100 * MS)
    assert rt.released_ns == START + 3100 * MS and rt.core.applied_v == 12.0
    rt.tick(START + 3150 * MS)
    assert rt.core.state[1] < 0.0 and not rt.finished   # 12 V since the release
    rt.tick(START + 3600 * MS)
    assert rt.finished


def test_a_push_while_held_has_no_effect():
    plant = LockstepPlant(_core((0.0, 0.0, 0.0, 0.0)), 0.01, hold=True)
    plant.start()
    plant.core.push(5.0)
    for _ in range(20):
        out = plant.step(0.0)
    np.testing.assert_array_equal(out[-1].truth, np.zeros(4))
    assert plant.core.pushes == ()


def test_without_hold_the_bike_is_let_go_at_the_start():
    plant = LockstepPlant(_core(), 0.01, hold=False)
    assert plant.released_ns == START and not plant.core.held
    rt = RealtimePlant(_core(), hold=False)
    assert rt.released_ns == START


def test_default_minimum_hold_covers_the_filters_calibration():
    assert DEFAULT_MIN_HOLD_S > FilterConfig().calibration_duration_s
