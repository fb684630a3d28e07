"""The nodes' own defaults are a working system: the three executables, started by hand with
no params file, in any order and seconds apart, balance the bike in realtime.

Exactly what a user types (``ros2 run`` starts these installed executables)::

    sim --ros-args -p mode:=realtime -p initial_tilt_deg:=2.0
    complementary_filter
    controller                      (or: controller --ros-args -p sensing:=ideal)

The plant holds the bike until the controller is ready; the outcome is judged from
``state/true`` (the true state, on the plant's clock): upright and within 0.5° at the end
of 20 s after the release. No wall-clock time is asserted; the waits are for conditions
(with generous bounds, so a loaded machine only makes them slower). Also here: a plant
restarted under a running controller, and a recorder started before the plant (the
controller once the bag holds the held bike).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from loop_support import StaleTickLog
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from rwbike_bag.reader import read_messages, readable_messages
from rwbike_bringup.analysis import analyze_bag
from rwbike_bringup.recorder import record_command
from rwbike_msgs_py import contract, convert
from rwbike_plant.hold import DEFAULT_MIN_HOLD_S

pytestmark = pytest.mark.system

#: How the user starts each node: (package, executable, arguments).
PLANT = ('rwbike_plant', 'sim', ['--ros-args', '-p', 'mode:=realtime',
                                 '-p', 'initial_tilt_deg:=2.0'])
FILTER = ('rwbike_imu', 'complementary_filter', [])
CONTROLLER = {'imu': ('rwbike_control', 'controller', []),
              'ideal': ('rwbike_control', 'controller', ['--ros-args', '-p', 'sensing:=ideal'])}
#: Start orders, with GAP_S (wall clock) between two starts.
ORDERS = {'plant first': ('plant', 'filter', 'controller'),
          'controller first': ('controller', 'filter', 'plant'),
          'filter last': ('plant', 'controller', 'filter')}
GAP_S = 2.0
BALANCE_S = 20.0            # judged this long after the release (plant clock)
UPRIGHT_DEG = 0.5
#: Bounds of the waits (wall clock): how long discovery, start-up and 20 s of realtime may
#: take on a loaded machine before the test gives up.
START_WAIT_S = 90.0
RUN_WAIT_S = BALANCE_S + 60.0
TILT0 = math.radians(2.0)
#: Runs of one case, when the earlier ones fell on a stalled host (:func:`stall`).
ATTEMPTS = 3
#: The controller's log line of a stale-input fault while it was driving the motor.
STALE_FAULT = 'fault: motor off (stale:'


class Watch:
    """The test's view of the loop: state/true, the plant's release, controller/ready."""

    def __init__(self, probe):
        self.probe = probe
        node = probe.node
        self.truth: list[tuple[int, np.ndarray]] = []
        self.releases: list[int] = []        # release times (ns) the plant reported
        self.held_s: list[float] = []        # how long it held the bike before each
        self.ready: list[bool] = []
        self.stale_ticks = StaleTickLog()    # the controller's (loop_support)
        deep = contract.STREAM_QOS
        self._subs = [
            node.create_subscription(JointState, contract.TRUE_STATE_TOPIC, self._on_truth,
                                     deep),
            node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                     self._on_diag, 100),
            node.create_subscription(Bool, contract.CONTROLLER_READY_TOPIC,
                                     lambda m: self.ready.append(m.data), contract.READY_QOS),
        ]

    def _on_truth(self, msg):
        self.truth.append((convert.stamp_to_ns(msg.header.stamp),
                           convert.joint_state_to_state(msg)))

    def _on_diag(self, msg):
        self.stale_ticks.add(msg)
        for status in msg.status:
            if 'simulated plant' not in status.name:
                continue
            values = convert.diagnostic_values(status)
            released = values.get(contract.DIAG_KEY_RELEASED_AT)
            if released:
                t = convert.exact_s_to_ns(released)
                if t not in self.releases:
                    self.releases.append(t)
                    self.held_s.append(float(values['held_s']))

    def latest_ns(self) -> int:
        return self.truth[-1][0] if self.truth else 0

    def tilt_deg(self, since_ns: int, until_ns: int) -> np.ndarray:
        return np.degrees([x[0] for t, x in self.truth if since_ns <= t <= until_ns])

    def close(self):
        for sub in self._subs:
            self.probe.node.destroy_subscription(sub)


def start(processes, which: str, sensing: str = 'imu'):
    package, exe, args = {'plant': PLANT, 'filter': FILTER,
                          'controller': CONTROLLER[sensing]}[which]
    return processes.start(package, exe, *args)


def wait_balanced(processes, probe, watch: Watch, release_ns: int) -> np.ndarray:
    """Spin until state/true covers ``BALANCE_S`` after ``release_ns``; the tilt (deg) of
    the last second of it."""
    end_ns = release_ns + convert.s_to_ns(BALANCE_S)
    probe.spin_until(lambda: watch.latest_ns() >= end_ns, timeout=RUN_WAIT_S,
                     what=f'{BALANCE_S:g} s of state/true after the release\n'
                          + processes.log_tails())
    return watch.tilt_deg(end_ns - convert.s_to_ns(1.0), end_ns)


def stall(processes, controller, watch: Watch, release_ns: int) -> str | None:
    """Why a run that fell is no evidence against the nodes, or None: the host stopped the
    loop for more than the stale timeout while the controller drove the motor. Either its
    inputs stopped coming (:data:`STALE_FAULT` in its log; seen with a second ``make test``
    on the same two cores: faults every second, the bike down), or they came but late: it
    computed ticks from samples older than the timeout by their stamps (its ``stale_ticks``;
    seen the same way: the estimates half a second behind, the bike down, no fault)."""
    count = processes.log_text(controller).count(STALE_FAULT)
    if count:
        return f'{count} stale-input faults while armed'
    late = watch.stale_ticks.between(release_ns,
                                     release_ns + convert.s_to_ns(BALANCE_S))
    return f'{late} ticks computed from samples older than the stale timeout' if late else None


def attempt(processes, probe, sensing: str, order: str):
    """Start the three nodes in ``order``; (nodes, watch, tilt of the last second, tilt
    since the release, the release in ns) once ``BALANCE_S`` after the release is on
    ``state/true``."""
    watch = Watch(probe)
    nodes = {}
    for i, which in enumerate(ORDERS[order]):
        if i:
            probe.spin_for(GAP_S)
        nodes[which] = start(processes, which, sensing)
    probe.spin_until(lambda: watch.releases, timeout=START_WAIT_S,
                     what='the plant letting go of the bike\n' + processes.log_tails())
    release = watch.releases[0]
    held = [x for t, x in watch.truth if t < release]
    # The held bike: at its initial state until the release (the first samples seen). The
    # test may discover a plant started last only after the release, and then has none: the
    # held samples themselves are judged by the recorder-first test, which waits for them.
    assert all(np.array_equal(x, [TILT0, 0.0, 0.0, 0.0]) for x in held), (
        f'{len(held)} held samples before the release at {release} ns (releases seen: '
        f'{watch.releases}); first state/true samples: {watch.truth[:2]}\n'
        + processes.log_tails())
    end = wait_balanced(processes, probe, watch, release)
    return (nodes, watch, end, watch.tilt_deg(release, release + convert.s_to_ns(BALANCE_S)),
            release)


def stop_cleanly(processes, nodes: dict, order: str) -> None:
    for which in reversed(ORDERS[order]):
        assert processes.stop(nodes[which]) == 0, processes.log_tails()
    assert 'Traceback' not in processes.log_tails()


@pytest.mark.parametrize('order', sorted(ORDERS))
@pytest.mark.parametrize('sensing', ['imu', 'ideal'])
def test_the_nodes_defaults_balance_the_bike_in_any_order(processes, ros_node, sensing, order):
    """Upright within 0.5° at the end of 20 s. A run that fell while the host stalled the
    loop (:func:`stall`) is made again with new processes, up to ``ATTEMPTS`` times; a fall
    without a stall fails at once. When every attempt fell on a stalled host (two suites on
    two cores, each running this realtime test at the same moment: the controller saw its
    input stale several times a second), the test is skipped with that evidence, as
    test_hardware_stack does: such a run says nothing about the defaults."""
    stalls = []
    for _ in range(ATTEMPTS):
        nodes, watch, end, after, release = attempt(processes, ros_node, sensing, order)
        upright = end.size > 50 and np.abs(end).max() < UPRIGHT_DEG
        why = None if upright else stall(processes, nodes['controller'], watch, release)
        if why is None:
            break
        stalls.append(why)
        stop_cleanly(processes, nodes, order)
        watch.close()
    if len(stalls) == ATTEMPTS:
        pytest.skip(f'every one of {ATTEMPTS} attempts fell while the host stalled the loop: '
                    f'{stalls}')
    assert upright, (
        f'|tilt| up to {np.abs(end).max():.3f}° at the end of {BALANCE_S:g} s (max '
        f'{np.abs(after).max():.2f}° after the release); earlier attempts that fell on a '
        f'stalled host: {stalls}\n{processes.log_tails()}')
    assert watch.ready and watch.ready[-1] is True
    stop_cleanly(processes, nodes, order)
    watch.close()


def test_a_plant_restarted_under_a_running_controller_is_balanced_again(processes,
                                                                         ros_node):
    watch = Watch(ros_node)
    start(processes, 'controller')
    start(processes, 'filter')
    plant = start(processes, 'plant')
    ros_node.spin_until(lambda: watch.releases, timeout=START_WAIT_S,
                        what='the first release\n' + processes.log_tails())
    first = watch.releases[0]
    ros_node.spin_until(lambda: watch.latest_ns() >= first + convert.s_to_ns(3.0),
                        timeout=RUN_WAIT_S, what='3 s balanced')
    assert processes.stop(plant) == 0
    # The controller loses its inputs: it stops driving and says it is not ready.
    ros_node.spin_until(lambda: watch.ready and watch.ready[-1] is False, timeout=RUN_WAIT_S,
                        what='controller/ready false after the plant went away')
    restarted_ns = time.time_ns()   # the new plant's clock (realtime: the system clock)
    start(processes, 'plant')
    ros_node.spin_until(lambda: len(watch.releases) >= 2, timeout=START_WAIT_S,
                        what='the second plant letting go\n' + processes.log_tails())
    second = watch.releases[1]
    assert second > first and watch.held_s[1] >= DEFAULT_MIN_HOLD_S
    # Held samples of the new plant that reached the test (discovery of the new process may
    # take longer than the hold) are the bike at rest at its initial state. (Told by their
    # stamps: the old plant's last samples may still have been queued in the test.)
    restarted = [x for t, x in watch.truth if restarted_ns <= t < second]
    assert all(np.array_equal(x, [TILT0, 0.0, 0.0, 0.0]) for x in restarted)
    end = wait_balanced(processes, ros_node, watch, second)
    if np.abs(end).max() >= UPRIGHT_DEG:
        # (Only the count of late ticks: the restart itself gave stale-input faults.)
        late = watch.stale_ticks.between(second, second + convert.s_to_ns(BALANCE_S))
        if late:
            pytest.skip(f'fell while the host stalled the loop: {late} ticks computed from '
                        f'samples older than the stale timeout')
    assert np.abs(end).max() < UPRIGHT_DEG, processes.log_tails()
    watch.close()


def test_a_recorder_started_before_the_plant_has_the_held_bike_first(processes, ros_node,
                                                                     tmp_path):
    # The plant holds the bike until the controller is ready, so the controller comes last,
    # once the recorder's file holds held samples: the recorder discovers the plant on its
    # own, which can take longer than the plant's minimum hold (it does under load).
    out = tmp_path / 'run'
    recorder = processes.start_command('recorder', record_command(out, [], '--all',
                                                                  discovery_interval_s=0.2))
    watch = Watch(ros_node)
    plant = start(processes, 'plant')
    mcap_file = out / f'{out.name}_0.mcap'
    truth_topic = '/' + contract.TRUE_STATE_TOPIC

    def recorded_held():
        assert recorder.poll() is None and plant.poll() is None, processes.log_tails()
        return (mcap_file.exists()
                and readable_messages(mcap_file).get(truth_topic, 0) > 0)
    ros_node.spin_until(recorded_held, timeout=START_WAIT_S,
                        what='held state/true samples in the bag\n' + processes.log_tails())
    assert not watch.releases       # still held: nobody said controller/ready
    controller = start(processes, 'controller', 'ideal')
    ros_node.spin_until(lambda: watch.releases, timeout=START_WAIT_S,
                        what='the release\n' + processes.log_tails())
    release = watch.releases[0]
    ros_node.spin_until(lambda: watch.latest_ns() >= release + convert.s_to_ns(3.0),
                        timeout=RUN_WAIT_S, what='3 s after the release')
    for proc in (plant, controller, recorder):
        assert processes.stop(proc) == 0, processes.log_tails()
    truth = [m for m in read_messages(out, ['/' + contract.TRUE_STATE_TOPIC], decode=True)]
    first = truth[0].message
    # The first sample in the bag is the held bike at its initial state, wheel at rest.
    assert list(first.position) == [TILT0, 0.0] and list(first.velocity) == [0.0, 0.0]
    assert convert.stamp_to_ns(first.header.stamp) < release
    # The release is in the bag, and the analysis starts there.
    report, series = analyze_bag(out)
    assert report['t0_source'] == 'release' and series.t0_ns == release
    # (Realtime: the first sample after the release can come tens of ms after it on a loaded
    # machine, the bike already moving; 1e-3 rad is what it falls in 50 ms uncontrolled.)
    assert report["held_s"] > 0.0 and series.tilt_rad[0] == pytest.approx(TILT0, abs=1e-3)
    watch.close()
