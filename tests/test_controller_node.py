"""The controller node as a real process (``ros2 run rwbike_control controller``).

The test process plays the plant: it publishes ``state/true`` (or ``imu/data`` and
``wheel/joint_states``) and, for lockstep, ``/clock``; it reads ``motor/voltage_cmd``,
``state/estimate`` and ``/diagnostics``, and sets parameters through the node's parameter
services (``rclpy.parameter_client.AsyncParameterClient``, what ``ros2 param set`` uses).
"""

from __future__ import annotations

import array
import copy
import math
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64

from rwbike_bringup.probe import Probe
from rwbike_bringup.processes import ProcessGroup, executable
from rwbike_control.strategies import (
    DEFAULT_LMPC_SOLVER,
    DEFAULT_NMPC_SOLVER,
    STRATEGIES,
    StrategyConfig,
    make_strategy,
)
from rwbike_control.strategies.compiled import compiler_problem
from rwbike_msgs_py import contract, convert

WAIT_S = 30.0
#: A state the paper's LQR answers without saturating: 0.5° of tilt, a little rate.
STATE = np.array([math.radians(0.5), 0.02, 0.3, 1.5])


def config_file() -> str:
    from ament_index_python.packages import get_package_share_directory
    return f'{get_package_share_directory("rwbike_bringup")}/config/controller.yaml'


class Plant:
    """The test process's side: publishers of the controller's inputs, its outputs."""

    def __init__(self, probe, sim_time: bool = False):
        node = probe.node
        self.probe = probe
        deep = copy.copy(contract.STREAM_QOS)
        deep.depth = 1000
        self.truth = node.create_publisher(JointState, contract.TRUE_STATE_TOPIC,
                                           contract.STREAM_QOS)
        self.imu = node.create_publisher(Imu, contract.IMU_TOPIC, contract.STREAM_QOS)
        self.wheel = node.create_publisher(JointState, contract.WHEEL_TOPIC, contract.STREAM_QOS)
        self.clock = (node.create_publisher(Clock, contract.CLOCK_TOPIC, contract.CLOCK_QOS)
                      if sim_time else None)
        self.voltages: list[float] = []
        self.estimates: list = []
        self.diag: dict = {}
        self.voltage_sub = node.create_subscription(Float64, contract.VOLTAGE_TOPIC,
                                                    lambda m: self.voltages.append(m.data),
                                                    deep)
        node.create_subscription(JointState, contract.ESTIMATE_TOPIC, lambda m: self.estimates
                                 .append((convert.stamp_to_ns(m.header.stamp),
                                          convert.joint_state_to_state(m))), deep)
        node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._on_diag,
                                 contract.DIAGNOSTICS_QOS)

    def _on_diag(self, msg):
        for status in msg.status:
            if 'control loop' in status.name:
                self.diag = convert.diagnostic_values(status)

    def now_ns(self) -> int:
        return self.probe.node.get_clock().now().nanoseconds

    def wait_connected(self, *publishers):
        self.probe.spin_until(
            # Matched, not only seen on the graph: a command sent before the controller's
            # writer knows this reader is lost (volatile).
            lambda: all(p.get_subscription_count() >= 1 for p in publishers)
            and self.voltage_sub.get_publisher_count() >= 1,
            timeout=WAIT_S, what='the controller connected')

    def send_state(self, x, stamp_ns: int | None = None):
        self.truth.publish(convert.state_to_joint_state(x, self.now_ns() if stamp_ns is None
                                                        else stamp_ns))

    def send_clock(self, t_ns: int):
        self.clock.publish(Clock(clock=convert.ns_to_stamp(t_ns)))

    def wait_diag(self, predicate, what: str):
        self.probe.spin_until(lambda: bool(self.diag) and predicate(self.diag), timeout=WAIT_S,
                              what=what)

    def feed_until(self, predicate, x=STATE, what: str = 'condition', period_s: float = 0.02):
        """Publish ``x`` (stamped now) every ``period_s`` until ``predicate()`` holds."""
        def step():
            self.send_state(x)
            self.probe.spin_for(period_s)
            return predicate()
        self.probe.spin_until(step, timeout=WAIT_S, what=what)


def start_controller(processes, params: dict | None = None, **kwargs):
    return processes.start('rwbike_control', 'controller', params_file=config_file(),
                           params={'sensing': 'ideal', **(params or {})}, **kwargs)


def set_params(probe, values: dict, node: str = contract.CONTROLLER_NODE):
    client = AsyncParameterClient(probe.node, node)
    assert client.wait_for_services(timeout_sec=WAIT_S)
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    probe.spin_until(future.done, timeout=WAIT_S, what=f'setting {values}')
    return future.result().results


def get_params(probe, names, node: str = contract.CONTROLLER_NODE) -> dict:
    client = AsyncParameterClient(probe.node, node)
    assert client.wait_for_services(timeout_sec=WAIT_S)
    future = client.get_parameters(list(names))
    probe.spin_until(future.done, timeout=WAIT_S, what=f'getting {names}')
    values = {n: parameter_value_to_python(v) for n, v in zip(names, future.result().values)}
    return {n: list(v) if isinstance(v, array.array) else v for n, v in values.items()}


def expected_voltage(name: str, x, solver: str | None = None, **config) -> float:
    """What strategy ``name`` commands at a held state ``x`` (after a few ticks there)."""
    strategy = make_strategy(name, StrategyConfig(**config),
                             **({} if solver is None else {'solver': solver}))
    strategy.reset(x, 0.0)
    for _ in range(20):
        v = strategy.compute(x).voltage
    return v


# --- parameters ---------------------------------------------------------------------------------

@pytest.mark.parametrize('strategy', STRATEGIES)
def test_strategy_parameter_switches_at_run_time(processes, ros_node, strategy):
    start_controller(processes, {'strategy': 'lqr' if strategy != 'lqr' else 'nmpc'})
    plant = Plant(ros_node)
    plant.wait_connected(plant.truth)
    result, = set_params(ros_node, {'strategy': strategy})
    assert result.successful, result.reason
    want = expected_voltage(strategy, STATE)
    plant.feed_until(lambda: plant.voltages and abs(plant.voltages[-1] - want) < 1e-3,
                     what=f'{strategy} commanding {want:.4f} V')
    # (Fed on: without fresh input the supervisor stops the motor, and no strategy is active.)
    plant.feed_until(lambda: plant.diag.get(contract.DIAG_KEY_STRATEGY) == strategy,
                     what=f'{strategy} active')
    assert get_params(ros_node, ['strategy']) == {'strategy': strategy}
    # Its one input (ideal sensing) is matched with one publisher, the test's.
    assert plant.diag[contract.diag_key_publishers(contract.TRUE_STATE_TOPIC)] == '1', plant.diag


def test_rebuild_parameters_apply(processes, ros_node):
    start_controller(processes)
    plant = Plant(ros_node)
    plant.wait_connected(plant.truth)
    big = np.array([math.radians(2.0), 0.0, 0.0, 0.0])   # the paper's LQR saturates here
    plant.feed_until(lambda: plant.voltages and abs(plant.voltages[-1]) == 12.0, x=big,
                     what='the command saturated at 12 V')
    assert all(r.successful for r in set_params(ros_node, {'voltage_limit_v': 5.0}))
    plant.feed_until(lambda: plant.voltages and abs(plant.voltages[-1]) == 5.0, x=big,
                     what='the command saturated at the new 5 V limit')
    # New weights (and a new horizon for the MPCs): a new design, built off the control path.
    q = [2000.0, 1.0, 0.01, 0.1]
    results = set_params(ros_node, {'q_diag': q, 'r': 20.0, 'horizon': 10})
    assert all(r.successful for r in results), [r.reason for r in results]
    want = expected_voltage('lqr', STATE, q_diag=tuple(q), r=20.0, voltage_limit_v=5.0)
    plant.feed_until(lambda: plant.voltages and abs(plant.voltages[-1] - want) < 1e-9,
                     what=f'the new design commanding {want:.4f} V')
    plant.wait_diag(lambda d: int(d['rebuilds']) >= 2 and d['rebuild_pending'] == 'False',
                    'the rebuilds reported')
    assert get_params(ros_node, ['q_diag', 'r', 'horizon']) == {
        'q_diag': q, 'r': 20.0, 'horizon': 10}


@pytest.mark.parametrize('name, strategy, solver', [
    ('lmpc_solver', 'lmpc', 'osqp'),
    ('nmpc_solver', 'nmpc', 'sqp'),
    pytest.param('nmpc_solver', 'nmpc', 'rti_c', marks=pytest.mark.skipif(
        bool(compiler_problem()), reason=compiler_problem())),
])
def test_solver_parameters_switch_at_run_time(processes, ros_node, tmp_path, name, strategy,
                                              solver):
    # What is judged is the command of the new solver, not timing: the test's own samples
    # may come late and an sqp solve may take longer than the budget on a loaded machine
    # (realtime), and a stale fault or the LQR fallback would hide the command.
    start_controller(processes, {'strategy': strategy, 'stale_timeout_s': 2.0,
                                 'solve_budget_fraction': 0.99},
                     env={'RWBIKE_CACHE_DIR': str(tmp_path / 'cache')})
    plant = Plant(ros_node)
    plant.wait_connected(plant.truth)
    default = DEFAULT_LMPC_SOLVER if name == 'lmpc_solver' else DEFAULT_NMPC_SOLVER
    plant.feed_until(lambda: plant.diag.get(name) == default
                     and plant.diag.get(contract.DIAG_KEY_STRATEGY) == strategy,
                     what=f'{strategy} on {default} active')
    result, = set_params(ros_node, {name: solver})
    assert result.successful, result.reason
    # Rebuilt off the control path, then swapped in: the diagnostics name the new solver.
    plant.feed_until(lambda: plant.diag.get(name) == solver and plant.diag['build_error'] == ''
                     and plant.diag['rebuild_pending'] == 'False', what=f'{solver} in use')
    want = expected_voltage(strategy, STATE, solver=solver)
    plant.feed_until(lambda: plant.voltages and abs(plant.voltages[-1] - want) < 1e-6,
                     what=f'{strategy}/{solver} commanding {want:.4f} V')
    assert plant.diag.get(contract.DIAG_KEY_STRATEGY) == strategy
    assert get_params(ros_node, [name]) == {name: solver}
    if solver == 'rti_c':
        assert list((tmp_path / 'cache' / 'compiled').glob('*/lib*.so')), \
            'the compiled library is in the cache the node was given'


def test_compiled_solver_without_a_compiler_is_refused_and_nothing_changes(processes, ros_node):
    start_controller(processes, {'strategy': 'nmpc'}, env={'CC': '/nonexistent/bin/cc'})
    plant = Plant(ros_node)
    plant.wait_connected(plant.truth)
    result, = set_params(ros_node, {'nmpc_solver': 'rti_c'})
    assert not result.successful
    for word in ('nmpc_solver', 'rti_c', 'no C compiler', '/nonexistent/bin/cc'):
        assert word in result.reason, (word, result.reason)
    assert get_params(ros_node, ['nmpc_solver']) == {'nmpc_solver': DEFAULT_NMPC_SOLVER}
    want = expected_voltage('nmpc', STATE)
    plant.feed_until(lambda: plant.voltages and abs(plant.voltages[-1] - want) < 1e-6
                     and plant.diag.get('nmpc_solver') == DEFAULT_NMPC_SOLVER,
                     what='the nmpc still commanding on its solver')


def test_start_up_on_a_compiled_solver_without_a_compiler_exits_with_the_reason(processes):
    proc = start_controller(processes, {'strategy': 'nmpc', 'nmpc_solver': 'rti_c'},
                            env={'CC': '/nonexistent/bin/cc'})
    assert proc.wait(timeout=WAIT_S) == 2
    out = processes.log_text(proc)
    assert 'Traceback' not in out, out
    assert "no C compiler: '/nonexistent/bin/cc' not found" in out, out


def test_a_failed_compiled_build_keeps_the_running_strategy(processes, ros_node, tmp_path):
    # ``false`` is a compiler that is found but fails: only the build can tell.
    proc = start_controller(processes, {'strategy': 'nmpc'},
                            env={'CC': 'false', 'RWBIKE_CACHE_DIR': str(tmp_path / 'cache')})
    plant = Plant(ros_node)
    plant.wait_connected(plant.truth)
    result, = set_params(ros_node, {'nmpc_solver': 'rti_c'})
    assert result.successful, result.reason
    plant.feed_until(lambda: 'the C compiler failed' in plant.diag.get('build_error', ''),
                     what='the failed build reported')
    assert plant.diag['nmpc_solver'] == DEFAULT_NMPC_SOLVER
    assert "nmpc_solver='rti_c'" in plant.diag['build_error']
    n = len(plant.voltages)
    want = expected_voltage('nmpc', STATE)
    plant.feed_until(lambda: len(plant.voltages) > n + 5
                     and abs(plant.voltages[-1] - want) < 1e-6
                     and plant.diag.get(contract.DIAG_KEY_STRATEGY) == 'nmpc',
                     what='the nmpc still balancing on its old solver')
    assert proc.poll() is None


#: Refused changes: (parameter, value, words the reason must contain).
REFUSED = [
    ('strategy', 'foo', ["'foo'", "'lqr'", "'lmpc'", "'nmpc'"]),
    ('horizon', 99, ['horizon', '99']),
    ('horizon', 0, ['horizon', '0']),
    ('horizon', 'ten', ['type', 'INTEGER']),
    ('voltage_limit_v', 0.0, ['voltage_limit_v', '0']),
    ('voltage_limit_v', 30.0, ['voltage_limit_v', '30']),
    ('voltage_limit_v', 12, ['type', 'DOUBLE']),
    ('r', 0.0, ['r', '0']),
    ('r', math.nan, ['r', 'nan']),
    ('q_diag', [1.0, 2.0, 3.0], ['q_diag', '4 entries']),
    ('q_diag', [1.0, 0.0, -1.0, 0.0], ['q_diag', '-1']),
    ('preset', 'mars', ['preset', "'mars'", 'paper', 'table1']),
    ('nmpc_solver', 'qpoases', ['nmpc_solver', "'qpoases'", 'sqp', 'rti', 'rti_c', 'ipopt']),
    ('lmpc_solver', 'qpoases', ['lmpc_solver', "'qpoases'", 'osqp', 'daqp']),
    ('sensing', 'imu', ['sensing', 'read-only']),
    ('control_period_s', 0.02, ['control_period_s', 'read-only']),
    ('stale_timeout_s', 0.5, ['stale_timeout_s', 'read-only']),
    ('fall_tilt_limit_deg', 60.0, ['fall_tilt_limit_deg', 'read-only']),
    ('fault_injection', 'explode', ['fault_injection', "'explode'", 'fail', 'slow']),
    ('lockstep_wait_timeout_s', 0.0, ['lockstep_wait_timeout_s', '0']),
]


REFUSAL_NS = '/refusals'


@pytest.fixture(scope='module')
def running_controller(tmp_path_factory):
    """One controller for the refusal tests (refusals change nothing, so they can share).

    In a namespace of its own, so that the other tests of the module do not hear it.
    """
    group = ProcessGroup(tmp_path_factory.mktemp('controller'))
    probe = Probe('refusal_probe')
    try:
        start_controller(group, remaps={'__ns': REFUSAL_NS})
        # Up before the first test runs: the leftover check of conftest snapshots the
        # processes then, and one still in exec (no command line yet) would count as left.
        client = AsyncParameterClient(probe.node, f'{REFUSAL_NS}/{contract.CONTROLLER_NODE}')
        assert client.wait_for_services(timeout_sec=WAIT_S)
        yield probe
    finally:
        probe.close()
        group.stop_all()


@pytest.mark.parametrize('name,value,words', REFUSED, ids=[f'{n}={v}' for n, v, _ in REFUSED])
def test_invalid_parameter_is_refused_with_a_reason(running_controller, name, value, words):
    probe = running_controller
    node = f'{REFUSAL_NS}/{contract.CONTROLLER_NODE}'
    names = ['strategy', 'horizon', 'voltage_limit_v', 'r', 'q_diag', 'preset', 'nmpc_solver',
             'lmpc_solver', 'sensing', 'control_period_s']
    before = get_params(probe, names, node)
    result, = set_params(probe, {name: value}, node)
    assert not result.successful
    for word in words:
        assert word.lower() in result.reason.lower(), (word, result.reason)
    assert get_params(probe, names, node) == before


@pytest.mark.parametrize('params,words', [
    ({'strategy': 'foo'}, ['strategy', 'foo', 'lqr']),
    ({'horizon': 99}, ['horizon', '99']),
    ({'control_period_s': 2}, ['control_period_s', '2', 'DOUBLE']),
    ({'q_diag': [1.0, 2.0]}, ['q_diag', '4 entries']),
    ({'voltage_limit_v': -1.0}, ['voltage_limit_v', '-1']),
    ({'sensing': 'lidar'}, ['sensing', 'lidar', 'imu', 'ideal']),
    ({'arm_tilt_limit_deg': 30.0}, ['arm_tilt_limit_deg', '30', 'fall_tilt_limit_deg']),
    ({'solve_budget_fraction': 1.5}, ['solve_budget_fraction', '1.5']),
    ({'stale_timeout_s': -0.05}, ['stale_timeout_s', '-0.05']),
])
def test_bad_params_file_exits_with_a_message(processes, tmp_path, params, words):
    lines = ['/**:', '  ros__parameters:'] + [f'    {k}: {v}' for k, v in params.items()]
    bad = tmp_path / 'bad.yaml'
    bad.write_text('\n'.join(lines) + '\n')
    proc = processes.start('rwbike_control', 'controller', params_file=bad)
    assert proc.wait(timeout=WAIT_S) == 2
    out = processes.log_text(proc)
    assert 'Traceback' not in out, out
    for word in words:
        assert word in out, (word, out)


# --- bad samples ---------------------------------------------------------------------------------

def test_bad_samples_are_dropped_counted_and_logged_once_per_burst(processes, ros_node):
    proc = start_controller(processes, {'sensing': 'imu', 'diagnostics_period_s': 0.2})
    plant = Plant(ros_node)
    plant.wait_connected(plant.imu, plant.wheel)

    def good(stamp_ns, tilt=0.01):
        plant.imu.publish(convert.roll_imu(tilt, 0.0, stamp_ns, contract.IMU_FRAME))
        plant.wheel.publish(convert.wheel_to_joint_state(0.0, 0.0, stamp_ns))

    t = plant.now_ns()
    good(t)
    plant.probe.spin_until(lambda: plant.estimates, timeout=WAIT_S, what='a state estimate')
    nan_imu = convert.roll_imu(0.0, 0.0, t + 1, contract.IMU_FRAME)
    nan_imu.angular_velocity.x = math.nan
    inf_imu = convert.roll_imu(0.0, 0.0, t + 2, contract.IMU_FRAME)
    inf_imu.orientation.x = math.inf
    nan_wheel = convert.wheel_to_joint_state(0.0, math.nan, t + 3)
    wrong_frame = convert.roll_imu(0.3, 0.0, t + 4, 'camera_link')
    old = convert.roll_imu(0.3, 0.0, t - 1_000_000, contract.IMU_FRAME)
    for _ in range(10):  # a burst, paced (a writer keeps only its last `depth` samples)
        for msg, pub in ((nan_imu, plant.imu), (inf_imu, plant.imu), (nan_wheel, plant.wheel),
                         (wrong_frame, plant.imu), (old, plant.imu)):
            pub.publish(msg)
        plant.probe.spin_for(0.02)
    plant.wait_diag(lambda d: d['rejected_total'] == '50', '50 refused samples reported')
    d = plant.diag
    assert (d['rejected_invalid'], d['rejected_frame'], d['rejected_old_stamp']) == \
        ('30', '10', '10'), d
    assert 'camera_link' in d['last_rejection'] or 'older' in d['last_rejection'], d
    # None of them was used: the estimate is still the good sample's tilt, finite.
    plant.probe.spin_for(0.3)
    assert all(np.all(np.isfinite(x)) for _, x in plant.estimates)
    assert plant.estimates[-1][1][0] == pytest.approx(0.01)
    assert all(math.isfinite(v) for v in plant.voltages)
    assert proc.poll() is None
    log = processes.log_text(proc)
    assert log.count('refused a sample') == 1, log


# --- lockstep ------------------------------------------------------------------------------------

def test_lockstep_tick_waits_for_its_samples(processes, ros_node):
    # The wait timeout is far longer than the test's own steps (the 0.3 s below, and the
    # test's latency on a loaded machine): only tick 2 ever reaches it.
    controller = start_controller(processes, {'use_sim_time': True,
                                              'lockstep_wait_timeout_s': 5.0,
                                              'diagnostics_period_s': 0.1})
    plant = Plant(ros_node, sim_time=True)
    plant.wait_connected(plant.truth, plant.clock)
    lqr = make_strategy('lqr')
    t0 = convert.s_to_ns(1.0)
    dt = convert.s_to_ns(0.01)
    x = [STATE * (1 + 0.1 * k) for k in range(4)]

    def hold_clock(t_ns, seconds=None, until=None, what=''):
        """Publish /clock = t_ns every 50 ms (as the plant does while it waits: the
        controller's /clock subscription is best effort) for ``seconds`` or ``until``."""
        end = time.monotonic() + (seconds if seconds is not None else WAIT_S)
        while time.monotonic() < end:
            plant.send_clock(t_ns)
            plant.probe.spin_for(0.05)
            if until is not None and until():
                return
        assert until is None, (f'timed out waiting for {what}; commands {plant.voltages}; '
                               f'controller log:\n{processes.log_text(controller)}')

    # Tick 0: the clock reaches t_0 before the sample stamped t_0: the tick waits for it.
    hold_clock(t0, seconds=0.3)
    assert plant.voltages == []
    plant.send_state(x[0], t0)
    hold_clock(t0, until=lambda: len(plant.voltages) == 1, what='tick 0')
    assert plant.voltages[0] == pytest.approx(lqr.compute(x[0]).voltage, abs=1e-12)

    # Tick 1: the sample first, then the clock (the plant's own order); a sample between two
    # ticks does not make a tick, nor does the same /clock again.
    plant.send_state(x[1], t0 + dt // 2)
    hold_clock(t0 + dt // 2, seconds=0.2)
    assert len(plant.voltages) == 1
    plant.send_state(x[2], t0 + dt)
    hold_clock(t0 + dt, until=lambda: len(plant.voltages) == 2, what='tick 1')
    assert plant.voltages[1] == pytest.approx(lqr.compute(x[2]).voltage, abs=1e-12)
    hold_clock(t0 + dt, seconds=0.2)
    assert len(plant.voltages) == 2

    # Tick 2: no sample comes; after the stale timeout the tick is computed with what is
    # there (the last sample) and counted.
    hold_clock(t0 + 2 * dt, until=lambda: len(plant.voltages) == 3, what='tick 2')
    assert plant.voltages[2] == pytest.approx(lqr.compute(x[2]).voltage, abs=1e-12)
    plant.wait_diag(lambda d: d['stale_ticks'] == '1', 'the stale tick counted')
    assert [t for t, _ in plant.estimates] == [t0, t0 + dt, t0 + 2 * dt]
    assert plant.diag['mode'] == 'lockstep' and plant.diag['ticks'] == '3'


def test_lockstep_commands_wait_for_the_command_topic_to_connect(processes, ros_node):
    # The plant may see the command publisher before that publisher has matched the plant's
    # subscription; a lockstep command sent then would be lost. Two ticks are computed with
    # nobody reading motor/voltage_cmd; once a reader connects it gets both, in order.
    controller = start_controller(processes, {'use_sim_time': True,
                                              'lockstep_wait_timeout_s': 5.0,
                                              'diagnostics_period_s': 0.1})
    node = ros_node.node
    truth = node.create_publisher(JointState, contract.TRUE_STATE_TOPIC, contract.STREAM_QOS)
    clock = node.create_publisher(Clock, contract.CLOCK_TOPIC, contract.CLOCK_QOS)
    diag: dict = {}

    def on_diag(msg):
        for status in msg.status:
            if 'control loop' in status.name:
                diag.update(convert.diagnostic_values(status))

    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, on_diag,
                             contract.DIAGNOSTICS_QOS)
    # Both sides of the state/true link matched (this writer's count, and the controller's
    # reader's count from its diagnostics), or the sample stamped t_0 could be missed.
    ros_node.spin_until(lambda: truth.get_subscription_count() >= 1
                        and clock.get_subscription_count() >= 1
                        and node.count_publishers(contract.VOLTAGE_TOPIC) >= 1
                        and int(diag.get(contract.diag_key_publishers(
                            contract.TRUE_STATE_TOPIC), 0)) >= 1,
                        timeout=WAIT_S, what='the controller connected')
    lqr = make_strategy('lqr')
    t0, dt = convert.s_to_ns(1.0), convert.s_to_ns(0.01)
    xs = [STATE, STATE * 1.1]
    for k, x in enumerate(xs):
        truth.publish(convert.state_to_joint_state(x, t0 + k * dt))

        def ticked(k=k):
            clock.publish(Clock(clock=convert.ns_to_stamp(t0 + k * dt)))
            ros_node.spin_for(0.05)
            return int(diag.get('ticks', 0)) > k
        ros_node.spin_until(ticked, timeout=WAIT_S, what=f'tick {k}')
    deep = copy.copy(contract.STREAM_QOS)
    deep.depth = 1000
    voltages: list[float] = []
    node.create_subscription(Float64, contract.VOLTAGE_TOPIC,
                             lambda m: voltages.append(m.data), deep)
    ros_node.spin_until(lambda: len(voltages) >= 2, timeout=WAIT_S,
                        what='the held commands')
    ros_node.spin_for(0.2)
    assert voltages == pytest.approx([lqr.compute(x).voltage for x in xs], abs=1e-12)
    assert 'sending the 2 command(s) held until then' in processes.log_text(controller)


def test_ready_waits_for_a_valid_imu_and_the_ticks_go_on_meanwhile(processes, ros_node):
    # Lockstep, IMU sensing. While the filter calibrates (imu/data flagged not valid) every
    # tick is computed — the loop must not stall — with 0 V, nothing arms, and
    # controller/ready stays False; the first valid estimate arms it, ready goes True.
    start_controller(processes, {'use_sim_time': True, 'sensing': 'imu',
                                 'lockstep_wait_timeout_s': 5.0, 'diagnostics_period_s': 0.1})
    plant = Plant(ros_node, sim_time=True)
    ready: list[bool] = []
    ros_node.node.create_subscription(Bool, contract.CONTROLLER_READY_TOPIC,
                                      lambda m: ready.append(m.data), contract.READY_QOS)
    plant.wait_connected(plant.imu, plant.wheel, plant.clock)
    ros_node.spin_until(lambda: ready == [False], timeout=WAIT_S,
                        what='the latched controller/ready False')
    t0, dt = convert.s_to_ns(1.0), convert.s_to_ns(0.01)
    tilt = math.radians(0.5)
    calibrating = convert.CALIBRATING_ROLL_VARIANCE_RAD2

    def tick(k, valid):
        t = t0 + k * dt
        msg = convert.roll_imu(tilt, 0.0, t, contract.IMU_FRAME, roll_variance=1e-4,
                               valid=valid)
        assert (msg.orientation_covariance[0] == calibrating) != valid
        plant.imu.publish(msg)
        plant.wheel.publish(convert.wheel_to_joint_state(0.0, 0.0, t))

        def answered():   # /clock = t_k until the command comes (as the plant does)
            plant.send_clock(t)
            plant.probe.spin_for(0.02)
            return len(plant.voltages) > k
        plant.probe.spin_until(answered, timeout=WAIT_S, what=f'the command of tick {k}')

    for k in range(10):
        tick(k, valid=False)
    assert plant.voltages == [0.0] * 10 and ready == [False]
    plant.wait_diag(lambda d: 'not_ready:imu' in d[contract.DIAG_KEY_FAULT]
                    and d['supervisor_state'] == 'DISARMED' and d['ready'] == 'false',
                    'not_ready:imu in the diagnostics')
    for k in range(10, 15):
        tick(k, valid=True)
    lqr = make_strategy('lqr')
    assert plant.voltages[10] == pytest.approx(lqr.compute([tilt, 0, 0, 0]).voltage)
    ros_node.spin_until(lambda: ready == [False, True], timeout=WAIT_S,
                        what='controller/ready True')
    plant.wait_diag(lambda d: d['supervisor_state'] == 'ARMED' and d['ready'] == 'true',
                    'armed in the diagnostics')
    assert plant.diag['stale_ticks'] == '0'


# --- process behaviour ---------------------------------------------------------------------------

@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signals_end_the_node_cleanly(processes, ros_node, sig):
    proc = start_controller(processes)
    plant = Plant(ros_node)
    plant.wait_connected(plant.truth)
    plant.feed_until(lambda: len(plant.voltages) > 5, what='commands')
    assert processes.stop(proc, sig=sig) == 0
    log = processes.log_text(proc)
    assert 'Traceback' not in log, log


def test_namespace_and_remapping_move_the_topics(processes, ros_node):
    start_controller(processes, {'sensing': 'imu', 'use_sim_time': True},
                     remaps={'__ns': '/bike1', 'motor/voltage_cmd': 'motor/cmd'})
    node = ros_node.node
    # In lockstep the command topic is offered once imu/data (the filter's) is connected.
    node.create_publisher(Imu, '/bike1/' + contract.IMU_TOPIC, contract.STREAM_QOS)

    def names():
        try:
            pubs = node.get_publisher_names_and_types_by_node('controller', '/bike1')
            subs = node.get_subscriber_names_and_types_by_node('controller', '/bike1')
        except Exception:  # noqa: BLE001 - not discovered yet
            return set(), set()
        return {n for n, _ in pubs}, {n for n, _ in subs}

    ros_node.spin_until(lambda: '/bike1/motor/cmd' in names()[0], timeout=WAIT_S,
                        what='the namespaced node')
    pubs, subs = names()
    assert {'/bike1/motor/cmd', '/bike1/state/estimate', '/diagnostics'} <= pubs, pubs
    assert {'/bike1/imu/data', '/bike1/wheel/joint_states', '/clock'} <= subs, subs
    assert '/motor/voltage_cmd' not in pubs


def test_executable_is_installed():
    assert executable('rwbike_control', 'controller').exists()
