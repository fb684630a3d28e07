"""The simulated plant node as a real process (``ros2 run rwbike_plant sim``).

The test process holds a probe node that plays the controller: in lockstep it answers every
``state/true`` sample with a voltage, which is what lets the plant advance. The tests of the
dynamics, the watchdog and the parameters start the plant with
``hold_until_controller:=false`` (the bike let go at once); the held bike has tests of its
own (the probe then also says ``controller/ready``).
"""

import math
import signal

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64

from rwbike_msgs_py import contract, convert
from rwbike_plant import model

T0_NS = 1_000_000_000
PERIOD_NS = 10_000_000
#: The paper's discrete LQR gain (DESIGN.md), V = -K x: keeps the bike up in these runs.
K_PAPER = np.array([-435.5, -92.50, -0.0095, -1.1245])


def lqr_law(k, x):
    return float(-K_PAPER @ x)


def sine_law(k, x):
    return 14.0 * math.sin(0.7 * k)  # beyond ±12 V now and then: the plant must clip


class Controller:
    """The probe as a controller: answers each ``state/true`` with ``law(k, x)``."""

    def __init__(self, probe, law, nan_at=None):
        self.probe, self.law, self.nan_at = probe, law, nan_at
        self.truth: list[tuple[int, np.ndarray]] = []
        self.commands: list[float] = []
        self.held: float | None = None  # a valid answer held back after a NaN
        node = probe.node
        self.pub = node.create_publisher(Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS)
        self.sub = node.create_subscription(JointState, contract.TRUE_STATE_TOPIC,
                                            self._on_truth, contract.STREAM_QOS)

    def close(self):
        self.probe.node.destroy_subscription(self.sub)
        self.probe.node.destroy_publisher(self.pub)

    def _on_truth(self, msg):
        k = len(self.truth)
        x = convert.joint_state_to_state(msg)
        self.truth.append((convert.stamp_to_ns(msg.header.stamp), x))
        v = self.law(k, x)
        self.commands.append(v)
        if k == self.nan_at:
            self.pub.publish(convert.voltage_msg(math.nan))
            self.held = v
        else:
            self.pub.publish(convert.voltage_msg(v))

    def release(self):
        self.pub.publish(convert.voltage_msg(self.held))
        self.held = None


def latest_diagnostics(probe):
    """A dict that always holds the plant's newest /diagnostics values (plus ``level``)."""
    latest: dict = {}

    def on_diag(msg):
        for status in msg.status:
            if status.name.startswith('plant'):
                latest.clear()
                latest.update(convert.diagnostic_values(status))
                latest['level'] = int.from_bytes(status.level, 'little') \
                    if isinstance(status.level, bytes) else int(status.level)
                latest['message'] = status.message

    probe.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, on_diag,
                                   contract.DIAGNOSTICS_QOS)
    return latest


def lockstep_params(**extra):
    p = {'mode': 'lockstep', 'duration_s': 0.3, 'diagnostics_period_s': 0.1,
         'hold_until_controller': False}
    p.update(extra)
    return p


def run_to_end(processes, probe, proc, ctrl, periods, timeout=20.0):
    probe.spin_until(lambda: proc.poll() is not None and len(ctrl.truth) >= periods + 1,
                     timeout=timeout, what=f'{periods} lockstep periods and the plant exit')
    assert proc.returncode == 0, processes.log_tails()
    assert 'Traceback' not in processes.log_text(proc)


def offline(preset, x0, voltages, disturbance=lambda k: 0.0):
    params = model.preset(preset)
    xs = [np.asarray(x0, dtype=float)]
    for k, v in enumerate(voltages):
        xs.append(model.integrate(params, xs[-1], float(np.clip(v, -12.0, 12.0)), 0.01, 0.001,
                                  disturbance_torque=disturbance(k)))
    return np.array(xs)


@pytest.mark.parametrize('preset', sorted(model.PRESETS))
def test_lockstep_trajectory_equals_offline_integration(processes, ros_node, preset):
    ctrl = Controller(ros_node, sine_law)
    clocks = ros_node.collect(Clock, contract.CLOCK_TOPIC, 100)
    proc = processes.start('rwbike_plant', 'sim', params=lockstep_params(
        preset=preset, initial_tilt_deg=1.0))
    run_to_end(processes, ros_node, proc, ctrl, periods=30)

    stamps = [t for t, _ in ctrl.truth]
    assert stamps == [T0_NS + k * PERIOD_NS for k in range(31)]
    truth = np.array([x for _, x in ctrl.truth])
    expected = offline(preset, [math.radians(1.0), 0, 0, 0], ctrl.commands[:30])
    np.testing.assert_allclose(truth, expected, rtol=0, atol=1e-9)

    # /clock: t_0 first, never backwards, only at sample instants (the 5 ms IMU grid), and
    # every t_k among them: the plant waits at t_k, so that /clock is the newest one until
    # the controller answers (the ones in between may be overwritten: /clock has depth 1).
    ticks = [convert.stamp_to_ns(c.clock) for c in clocks]
    assert ticks[0] == T0_NS and ticks[-1] == T0_NS + 30 * PERIOD_NS
    assert all(b >= a for a, b in zip(ticks, ticks[1:]))
    assert set(ticks) <= {T0_NS + i * 5_000_000 for i in range(61)}
    assert set(ticks) >= set(stamps)


def test_lockstep_runs_are_deterministic(processes, ros_node):
    def run(seed):
        node = ros_node.node
        imu, wheel = [], []
        subs = [node.create_subscription(Imu, contract.IMU_RAW_TOPIC, imu.append,
                                         contract.STREAM_QOS),
                node.create_subscription(JointState, contract.WHEEL_TOPIC, wheel.append,
                                         contract.STREAM_QOS)]
        proc = processes.start('rwbike_plant', 'sim', params=lockstep_params(
            noise_seed=seed, duration_s=0.2))
        # The sensor subscriptions are matched before the "controller" appears, and the
        # plant learns of them first (endpoints are announced in creation order): so it
        # cannot start the run before they get every sample from t_0.
        ros_node.spin_until(lambda: all(s.get_publisher_count() >= 1 for s in subs),
                            timeout=20, what='the sensor topics matched')
        ctrl = Controller(ros_node, lqr_law)
        run_to_end(processes, ros_node, proc, ctrl, periods=20)
        # The last samples may be taken after the last state/true: wait for them too.
        ros_node.spin_until(lambda: len(imu) >= 41 and len(wheel) >= 21, timeout=20,
                            what='every sensor sample (41 imu, 21 wheel)')
        ctrl.close()
        for sub in subs:
            node.destroy_subscription(sub)
        raw = np.array([[convert.stamp_to_ns(m.header.stamp), *convert.imu_vectors(m)[0],
                         *convert.imu_vectors(m)[1]] for m in imu])
        enc = np.array([[convert.stamp_to_ns(m.header.stamp), *convert.joint_state_to_wheel(m)]
                        for m in wheel])
        return raw, enc, np.array([x for _, x in ctrl.truth])

    first, second, other = run(5), run(5), run(6)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    assert first[0].shape == (41, 7) and first[1].shape == (21, 3)
    np.testing.assert_array_equal(first[0][:, 0], [T0_NS + i * 5_000_000 for i in range(41)])
    assert not np.array_equal(first[0][:, 1:], other[0][:, 1:])  # the seed matters
    # The encoder reads the truth quantised to 1600 counts/rev.
    step = 2 * math.pi / 1600
    assert np.all(np.abs(first[1][:, 1] - first[2][:, 2]) <= step / 2 + 1e-12)


def test_lockstep_push_matches_offline_integration(processes, ros_node):
    push_pub = ros_node.node.create_publisher(
        WrenchStamped, contract.DISTURBANCE_TOPIC, contract.STREAM_QOS)

    def law(k, x):
        if k == 1:  # scheduled ahead: starts at t = 1.05 s exactly, lasts push_duration_s
            push_pub.publish(convert.push_msg(3.0, T0_NS + 5 * PERIOD_NS))
        return lqr_law(k, x)

    ctrl = Controller(ros_node, law)
    diag = latest_diagnostics(ros_node)
    proc = processes.start('rwbike_plant', 'sim', params=lockstep_params(
        initial_tilt_deg=0.0, push_duration_s=0.1))
    run_to_end(processes, ros_node, proc, ctrl, periods=30)
    truth = np.array([x for _, x in ctrl.truth])
    expected = offline('paper', [0, 0, 0, 0], ctrl.commands[:30],
                       disturbance=lambda k: 3.0 if 5 <= k < 15 else 0.0)
    np.testing.assert_allclose(truth, expected, rtol=0, atol=1e-9)
    assert np.max(np.abs(truth[:, 0])) > 1e-3  # the push did move the bike
    assert diag.get('pushes_received') == '1'


def test_lockstep_nan_command_is_refused_and_the_plant_keeps_waiting(processes, ros_node):
    ctrl = Controller(ros_node, lqr_law, nan_at=3)
    clocks = ros_node.collect(Clock, contract.CLOCK_TOPIC, contract.CLOCK_QOS)
    diag = latest_diagnostics(ros_node)
    proc = processes.start('rwbike_plant', 'sim', params=lockstep_params(duration_s=0.1))
    t3 = T0_NS + 3 * PERIOD_NS
    # The plant holds t_3: /clock = t_3 is re-published (every 50 ms) and no new sample comes.
    ros_node.spin_until(lambda: sum(convert.stamp_to_ns(c.clock) == t3 for c in clocks) >= 4,
                        timeout=20, what='/clock re-published while waiting')
    assert len(ctrl.truth) == 4
    ros_node.spin_until(lambda: diag.get('commands_rejected') == '1', timeout=10,
                        what='the refused command in /diagnostics')
    assert float(diag['sim_time_s']) == pytest.approx(1.03) and diag['period'] == '3'
    assert float(diag['elapsed_s']) == pytest.approx(0.03)
    ctrl.release()
    run_to_end(processes, ros_node, proc, ctrl, periods=10)
    expected = offline('paper', [math.radians(2.0), 0, 0, 0], ctrl.commands[:10])
    np.testing.assert_allclose(np.array([x for _, x in ctrl.truth]), expected, atol=1e-9)
    assert 'command refused' in processes.log_text(proc)


def test_realtime_watchdog_clipping_and_rejection_in_diagnostics(processes, ros_node):
    diag = latest_diagnostics(ros_node)
    imu = ros_node.collect(Imu, contract.IMU_RAW_TOPIC, contract.STREAM_QOS)
    pub = ros_node.node.create_publisher(Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS)
    proc = processes.start('rwbike_plant', 'sim', params={
        'mode': 'realtime', 'diagnostics_period_s': 0.1, 'command_timeout_s': 0.1,
        'initial_tilt_deg': 0.0, 'hold_until_controller': False})

    ros_node.spin_until(lambda: diag.get('watchdog_active') == 'True', timeout=20,
                        what='diagnostics before any command')
    assert diag['applied_voltage_v'] == '0' and diag['mode'] == 'realtime'

    def command_until(voltage, predicate, what):
        def step():
            pub.publish(convert.voltage_msg(voltage))
            ros_node.spin_for(0.02)
            return predicate()
        ros_node.spin_until(step, timeout=10, what=what)

    command_until(3.0, lambda: diag.get('applied_voltage_v') == '3'
                  and diag.get('watchdog_active') == 'False', '3 V applied')
    command_until(30.0, lambda: diag.get('applied_voltage_v') == '12', '30 V clipped to 12 V')
    assert diag['commanded_voltage_v'] == '30'
    pub.publish(convert.voltage_msg(math.inf))
    ros_node.spin_until(lambda: diag.get('commands_rejected') == '1', timeout=10,
                        what='the refused command')
    # No more commands: after command_timeout_s the watchdog applies 0 V and warns.
    ros_node.spin_until(lambda: diag.get('watchdog_active') == 'True'
                        and diag.get('applied_voltage_v') == '0', timeout=10,
                        what='the watchdog')
    assert int(diag['watchdog_trips']) >= 1 and diag['level'] == 1
    assert 'watchdog' in diag['message']
    assert proc.poll() is None
    stamps = [convert.stamp_to_ns(m.header.stamp) for m in imu]
    assert len(stamps) > 10 and all(b > a for a, b in zip(stamps, stamps[1:]))
    assert all((b - a) % 5_000_000 == 0 for a, b in zip(stamps, stamps[1:]))


# --- the held bike ----------------------------------------------------------------------------

class ReadyController(Controller):
    """The probe as a controller that also publishes ``controller/ready``: False at start,
    True from its ``ready_at``-th answer on (``None``: never)."""

    def __init__(self, probe, law, ready_at=None):
        super().__init__(probe, law)
        self.ready_at = ready_at
        self.ready_pub = probe.node.create_publisher(Bool, contract.CONTROLLER_READY_TOPIC,
                                                     contract.READY_QOS)
        self.ready_pub.publish(Bool(data=False))

    def _on_truth(self, msg):
        if self.ready_at is not None and len(self.truth) == self.ready_at:
            self.ready_pub.publish(Bool(data=True))
        super()._on_truth(msg)


def diagnostics_log(probe):
    """Every status of the plant on /diagnostics, in arrival order: (stamp_ns, level,
    message, values)."""
    seen: list = []

    def on_diag(msg):
        for status in msg.status:
            if status.name.startswith('plant'):
                level = int.from_bytes(status.level, 'little') \
                    if isinstance(status.level, bytes) else int(status.level)
                seen.append((convert.stamp_to_ns(msg.header.stamp), level, status.message,
                             convert.diagnostic_values(status)))

    probe.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, on_diag, 100)
    return seen


@pytest.mark.parametrize('ready_at', [5, 30])
def test_lockstep_holds_the_bike_until_ready_and_lets_go_on_a_boundary(processes, ros_node,
                                                                        ready_at):
    # min_hold_s 0.2 s: the earliest release is at period 20. Ready at period 5: let go
    # exactly there (deterministic). Ready at period 30, after the minimum: let go at the
    # first command the plant receives after the ready signal (30, or later if DDS delivers
    # the ready after that command: the two topics are not ordered).
    ctrl = ReadyController(ros_node, lqr_law, ready_at=ready_at)
    diags = diagnostics_log(ros_node)
    proc = processes.start('rwbike_plant', 'sim', params=lockstep_params(
        hold_until_controller=True, min_hold_s=0.2, duration_s=0.2, noise_seed=4))
    ros_node.spin_until(lambda: proc.poll() is not None, timeout=30, what='the plant exit')
    ros_node.spin_for(0.2)
    assert proc.returncode == 0 and 'Traceback' not in processes.log_text(proc)
    report = [d for d in diags if d[3].get('report') == 'release']
    assert len(report) == 1, diags
    stamp, level, message, values = report[0]
    release_ns = convert.exact_s_to_ns(values[contract.DIAG_KEY_RELEASED_AT])
    release_k = (release_ns - T0_NS) // PERIOD_NS
    assert stamp == release_ns == T0_NS + release_k * PERIOD_NS   # stamped at the release
    if ready_at < 20:
        assert release_k == 20
    else:
        assert ready_at <= release_k <= ready_at + 5
    stamps = [t for t, _ in ctrl.truth]
    assert stamps == [T0_NS + k * PERIOD_NS for k in range(release_k + 21)]
    truth = np.array([x for _, x in ctrl.truth])
    x0 = [math.radians(2.0), 0.0, 0.0, 0.0]
    # Held: the bike at rest at its initial state, every period answered.
    np.testing.assert_array_equal(truth[:release_k + 1], [x0] * (release_k + 1))
    # Let go at t_release: from there exactly the free bike under the commands.
    expected = offline('paper', x0, ctrl.commands[release_k:release_k + 20])
    np.testing.assert_allclose(truth[release_k:], expected, rtol=0, atol=1e-9)
    assert np.abs(truth[release_k + 1:, 1]).min() > 0   # it moves
    assert 'let go of the bike' in message and values['phase'] == 'running'
    held = [d for d in diags if d[3]['phase'] == 'holding']
    assert held and all(d[3][contract.DIAG_KEY_RELEASED_AT] == '' for d in held)
    assert diags[-1][3]['phase'] == 'finished' and float(diags[-1][3]['elapsed_s']) == \
        pytest.approx(0.2)
    assert int(diags[-1][3]['period']) == release_k + 20
    assert 'let go of the bike at t = ' in processes.log_text(proc)


def test_held_samples_are_a_bike_at_rest_and_the_filter_can_calibrate(processes, ros_node):
    # IMU: gravity at the initial tilt + bias + noise; gyro: bias + noise; encoder constant.
    ctrl = ReadyController(ros_node, lqr_law, ready_at=None)
    imu = ros_node.collect(Imu, contract.IMU_RAW_TOPIC, contract.STREAM_QOS)
    wheel = ros_node.collect(JointState, contract.WHEEL_TOPIC, contract.STREAM_QOS)
    processes.start('rwbike_plant', 'sim', params=lockstep_params(
        hold_until_controller=True, duration_s=0.0, initial_tilt_deg=3.0,
        gyro_bias_rad_s=0.02))
    ros_node.spin_until(lambda: len(imu) >= 401, timeout=60, what='2 s of held samples')
    accel, gyro = (np.array([convert.imu_vectors(m)[i] for m in imu[:401]]) for i in (0, 1))
    assert math.atan2(accel[:, 1].mean(), accel[:, 2].mean()) == pytest.approx(
        math.radians(3.0), abs=math.radians(0.05))
    assert gyro[:, 0].mean() == pytest.approx(0.02, abs=0.002)
    assert gyro[:, 0].std() == pytest.approx(0.005, rel=0.2)   # the default noise
    assert {convert.joint_state_to_wheel(m) for m in wheel} == {(0.0, 0.0)}
    assert all(np.array_equal(x, [math.radians(3.0), 0, 0, 0]) for _, x in ctrl.truth)


def test_a_plant_without_a_ready_controller_holds_for_ever_and_says_so(processes, ros_node):
    # Realtime, no controller at all: the bike is never dropped, and the diagnostics say
    # why once a second (WARN once the minimum hold is over).
    diags = diagnostics_log(ros_node)
    truth = ros_node.collect(JointState, contract.TRUE_STATE_TOPIC, contract.STREAM_QOS)
    proc = processes.start('rwbike_plant', 'sim', params={'min_hold_s': 0.5})
    ros_node.spin_until(lambda: len([d for d in diags if d[3]['report'] == 'periodic']) >= 4,
                        timeout=60, what='four periodic reports')
    periodic = [d for d in diags if d[3]['report'] == 'periodic']
    assert all(d[3]['phase'] == 'holding' and d[3][contract.DIAG_KEY_RELEASED_AT] == ''
               for d in periodic), periodic
    held = [float(d[3]['held_s']) for d in periodic]
    assert all(b > a for a, b in zip(held, held[1:]))
    late = [d for d in periodic if float(d[3]['held_s']) > 0.5]
    assert late and all(d[1] == 1 for d in late)          # WARN
    assert all('waiting for the controller to be ready (controller/ready: never received)'
               in d[2] for d in late), late[-1][2]
    x0 = [math.radians(2.0), 0.0, 0.0, 0.0]
    assert len(truth) > 100
    assert all(np.array_equal(convert.joint_state_to_state(m), x0) for m in truth)
    assert proc.poll() is None


def _set(probe, client, name, value):
    future = client.set_parameters([Parameter(name, value=value)])
    probe.spin_until(future.done, timeout=10, what=f'setting {name}')
    return future.result().results[0]


def test_parameters_are_validated_and_applied_at_run_time(processes, ros_node):
    diag = latest_diagnostics(ros_node)
    pub = ros_node.node.create_publisher(Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS)
    processes.start('rwbike_plant', 'sim', params={'diagnostics_period_s': 0.1,
                                                   'initial_tilt_deg': 0.0,
                                                   'hold_until_controller': False})
    client = AsyncParameterClient(ros_node.node, contract.PLANT_NODE)
    assert client.wait_for_services(timeout_sec=20)

    assert _set(ros_node, client, 'supply_voltage_v', 6.0).successful
    assert _set(ros_node, client, 'bike_mass_kg', 25.0).successful

    def step():
        pub.publish(convert.voltage_msg(10.0))
        ros_node.spin_for(0.02)
        return diag.get('applied_voltage_v') == '6'
    ros_node.spin_until(step, timeout=10, what='the new supply voltage clipping the command')

    refusals = [
        ('supply_voltage_v', -1.0, 'supply_voltage_v'),
        ('supply_voltage_v', 0.0, 'supply_voltage_v: 0.0 is outside'),
        ('bike_mass_kg', math.nan, 'bike_mass_kg'),
        ('bike_mass_kg', -3.0, 'bike_mass_kg'),
        ('gyro_noise_std_rad_s', 2.0, 'gyro_noise_std_rad_s'),
        ('physics_step_s', 0.002, 'read-only'),
        ('mode', 'lockstep', 'read-only'),
        ('supply_voltage_v', 5, 'type'),
    ]
    for name, value, reason in refusals:
        result = _set(ros_node, client, name, value)
        assert not result.successful, (name, value)
        assert reason in result.reason, (name, value, result.reason)

    future = client.get_parameters(['supply_voltage_v', 'bike_mass_kg', 'physics_step_s'])
    ros_node.spin_until(future.done, timeout=10, what='get_parameters')
    values = [v.double_value for v in future.result().values]
    assert values == [6.0, 25.0, 0.001]

    future = client.describe_parameters(['supply_voltage_v', 'mode', 'noise_seed'])
    ros_node.spin_until(future.done, timeout=10, what='describe_parameters')
    volts, mode, seed = future.result().descriptors
    assert 'V' in volts.description and volts.floating_point_range[0].to_value == 100.0
    assert mode.read_only and 'lockstep' in mode.additional_constraints
    assert seed.type == ParameterType.PARAMETER_INTEGER and seed.integer_range


@pytest.mark.parametrize('mode, sig', [('realtime', signal.SIGTERM),
                                       ('lockstep', signal.SIGTERM),
                                       ('lockstep', signal.SIGINT)])
def test_signals_end_the_plant_cleanly(processes, ros_node, mode, sig):
    ctrl = Controller(ros_node, lqr_law)
    proc = processes.start('rwbike_plant', 'sim', params={'mode': mode})
    ros_node.spin_until(lambda: len(ctrl.truth) >= 5, timeout=20, what='the plant running')
    assert processes.stop(proc, sig) == 0
    log = processes.log_text(proc)
    assert 'Traceback' not in log, log


@pytest.mark.parametrize('params, message', [
    ({'physics_step_s': 0.0}, 'physics_step_s: 0.0 is outside (0, 0.01]'),
    ({'mode': 'fast'}, "mode: 'fast' is not allowed; choose one of 'realtime', 'lockstep'"),
    ({'mode': 'lockstep', 'imu_rate_hz': 300.0}, 'imu_rate_hz gives a sample period'),
    ({'imu_rate_hz': 200}, 'imu_rate_hz refused at start-up: it takes a value of the type'),
])
def test_bad_start_up_parameters_end_with_a_clear_message(processes, params, message):
    proc = processes.start('rwbike_plant', 'sim', params=params)
    assert proc.wait(timeout=20) == 2
    log = processes.log_text(proc)
    assert message in log and 'Traceback' not in log, log


def test_lockstep_plant_does_not_start_with_a_controller_on_another_period(processes,
                                                                            ros_node):
    # One parameter, control_period_s, on both nodes: a lockstep plant asks the controller
    # for its value before the first period and does not start on another one.
    diag = latest_diagnostics(ros_node)
    clocks = ros_node.collect(Clock, contract.CLOCK_TOPIC, 100)
    processes.start('rwbike_control', 'controller',
                    params={'sensing': 'ideal', 'use_sim_time': True, 'control_period_s': 0.02})
    proc = processes.start('rwbike_plant', 'sim', params=lockstep_params(wait_for='ideal'))
    ros_node.spin_until(lambda: 'not starting the run' in diag.get('message', ''), timeout=60,
                        what='the plant refusing the controller')
    assert diag['level'] == 2 and diag['phase'] == 'waiting for controller', diag
    for words in ('/controller runs on control_period_s = 0.02 s', 'this plant on 0.01 s'):
        assert words in diag['message'], diag['message']
    ros_node.spin_for(0.5)
    assert clocks == [] and proc.poll() is None       # not a single period run
    assert 'not starting the run: /controller runs on' in processes.log_text(proc)
