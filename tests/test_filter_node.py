"""The IMU filter node as a real process (``ros2 run rwbike_imu complementary_filter``).

A probe in the test process publishes synthetic ``imu/data_raw`` samples (stamps chosen by
the test: the filter runs on message stamps, not on any clock) and reads ``imu/data`` and
``/diagnostics``. The tests that hold for any tilt estimator run with each (the node's
``estimator`` parameter); those of the complementary filter's calibration and time constant
with it.
"""

import math
import signal

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64

from rwbike_imu.estimators import ESTIMATORS
from rwbike_msgs_py import contract, convert

G = 9.81
T0_NS = 1_000_000_000
DT_NS = 5_000_000
#: Keys of the filter's /diagnostics for every estimator, and those of each one.
DIAG_KEYS = {'report', 'estimator', 'accepted', 'rejected', 'rejected_wrong_frame',
             'rejected_non_finite', 'rejected_out_of_range', 'rejected_stamp_not_increasing',
             'rejected_accel_unusable', 'reinitialisations', 'resets',
             'dropped_non_finite_output', 'calibrated', 'calibration', 'gyro_bias_x_rad_s',
             'accel_weight', 'roll_rad', 'last_rejection',
             contract.diag_key_publishers(contract.IMU_RAW_TOPIC)}
ESTIMATOR_DIAG_KEYS = {
    'complementary': {'gyro_bias_y_rad_s', 'gyro_bias_z_rad_s', 'calibration_samples',
                      'calibration_windows', 'calibration_refusals', 'calibration_last_refusal',
                      'calibration_gyro_std_rad_s', 'calibration_tilt_drift_rad_s', 'at_rest'},
    'kalman': {'gyro_bias_std_rad_s', 'roll_std_rad'},
}


class RawImu:
    """The probe's side: publishes raw samples, collects the filter's output and diagnostics."""

    def __init__(self, probe):
        self.probe = probe
        node = probe.node
        self.pub = node.create_publisher(Imu, contract.IMU_RAW_TOPIC, contract.STREAM_QOS)
        self.out: list[Imu] = []
        self.sub = node.create_subscription(Imu, contract.IMU_TOPIC, self.out.append,
                                            contract.STREAM_QOS)
        self.diag: dict = {}
        node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._on_diag,
                                 contract.DIAGNOSTICS_QOS)

        self.changes: list[tuple[int, dict]] = []   # (stamp, values) of 'change' reports

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name.startswith(contract.FILTER_NODE):
                self.diag.clear()
                self.diag.update(convert.diagnostic_values(status))
                self.diag['message'] = status.message
                if self.diag.get('report') == 'change':
                    self.changes.append((convert.stamp_to_ns(msg.header.stamp),
                                         dict(self.diag)))

    def start(self, processes, **params):
        """Start the filter node (diagnostics every 0.1 s unless given) and wait for it."""
        proc = processes.start('rwbike_imu', 'complementary_filter',
                               params={'diagnostics_period_s': 0.1, **params})
        self.wait_for_filter()
        return proc

    def wait_for_filter(self):
        self.probe.spin_until(lambda: self.pub.get_subscription_count() >= 1
                              and self.sub.get_publisher_count() >= 1
                              and self.diag, timeout=20, what='the filter node')

    def send(self, stamp_ns, accel, gyro, frame=contract.IMU_FRAME):
        self.pub.publish(convert.raw_imu(accel, gyro, stamp_ns, frame))

    def send_static(self, tilt, n, bias=0.0, noise=0.0, t0=T0_NS, seed=0):
        """``n`` samples of an IMU at rest at ``tilt``, 200 Hz stamps from ``t0``."""
        rng = np.random.default_rng(seed)
        expected = len(self.out) + n
        for i in range(n):
            accel = np.array([0.0, G * math.sin(tilt), G * math.cos(tilt)])
            gyro = np.array([bias, 0.0, 0.0])
            self.send(t0 + i * DT_NS, accel + rng.normal(0, noise, 3),
                      gyro + rng.normal(0, noise / 6, 3))
            if i % 5 == 4:  # let the filter keep up (the stream has depth 10)
                self.probe.spin_until(lambda i=i: len(self.out) >= expected - n + i - 4,
                                      timeout=10, what='filter output')
        self.probe.spin_until(lambda: len(self.out) >= expected, timeout=10,
                              what=f'{n} filtered samples')
        return t0 + n * DT_NS


def roll_of(msg):
    return convert.imu_roll(msg)[0]


@pytest.mark.parametrize('estimator', ESTIMATORS)
def test_static_tilt_converges_and_the_gyro_bias_is_removed(processes, ros_node, estimator):
    raw = RawImu(ros_node)
    processes.start('rwbike_imu', 'complementary_filter',
                    params={'estimator': estimator, 'calibration_duration_s': 0.5,
                            'time_constant_s': 0.5, 'diagnostics_period_s': 0.1})
    raw.wait_for_filter()
    tilt = math.radians(3.0)
    raw.send_static(tilt, 400, bias=0.02, noise=0.03, seed=1)

    stamps = [convert.stamp_to_ns(m.header.stamp) for m in raw.out]
    assert stamps == [T0_NS + i * DT_NS for i in range(400)]  # stamps copied, none lost
    assert all(m.header.frame_id == contract.IMU_FRAME for m in raw.out)
    variances = [m.orientation_covariance[0] for m in raw.out]
    assert variances[0] == 1.0 and variances[50] == 1.0  # calibrating: not yet valid
    assert variances[-1] == pytest.approx(1e-4)
    first_valid = variances.index(1e-4)
    assert set(variances[first_valid:]) == {1e-4}          # valid from then on
    late = raw.out[200:]
    assert np.mean([roll_of(m) for m in late]) == pytest.approx(tilt, abs=math.radians(0.1))
    rates = [convert.imu_roll(m)[1] for m in late]
    assert abs(np.mean(rates)) < 0.002  # the 0.02 rad/s bias is gone
    raw.probe.spin_until(lambda: raw.diag.get('calibration') == 'done'
                         and raw.diag.get('accepted') == '400', timeout=10,
                         what='the calibration in /diagnostics')
    assert float(raw.diag['gyro_bias_x_rad_s']) == pytest.approx(0.02, abs=0.002)
    assert raw.diag['rejected'] == '0'
    assert raw.diag[contract.diag_key_publishers(contract.IMU_RAW_TOPIC)] == '1'  # the test's
    assert raw.diag['estimator'] == estimator and raw.diag['calibrated'] == 'True'
    assert 0.0 <= float(raw.diag['accel_weight']) <= 1.0
    keys = set(raw.diag) - {'message'}
    assert keys == DIAG_KEYS | ESTIMATOR_DIAG_KEYS[estimator], keys


def test_without_calibration_the_first_sample_passes_straight_through(processes, ros_node):
    raw = RawImu(ros_node)
    processes.start('rwbike_imu', 'complementary_filter',
                    params={'estimator': 'complementary', 'calibration_duration_s': 0.0,
                            'diagnostics_period_s': 0.1})
    raw.wait_for_filter()
    tilt = math.radians(2.0)
    raw.send(T0_NS, [0.0, G * math.sin(tilt), G * math.cos(tilt)], [0.05, 0.0, 0.0])
    ros_node.spin_until(lambda: raw.out, timeout=10, what='the first output')
    roll, rate = convert.imu_roll(raw.out[0])
    assert roll == pytest.approx(tilt, abs=1e-9) and rate == pytest.approx(0.05)
    assert convert.stamp_to_ns(raw.out[0].header.stamp) == T0_NS
    assert raw.out[0].orientation_covariance[0] == pytest.approx(1e-4)


@pytest.mark.parametrize('estimator', ESTIMATORS)
def test_bad_samples_are_refused_counted_and_the_node_keeps_running(processes, ros_node,
                                                                    estimator):
    raw = RawImu(ros_node)
    proc = raw.start(processes, estimator=estimator, calibration_duration_s=0.0)
    t = raw.send_static(0.1, 10)
    raw.send(t, [math.nan, 0.0, G], [0.0, 0.0, 0.0])                  # not finite
    raw.send(t + DT_NS, [0.0, 0.0, G], [0.0, 0.0, 0.0], frame='camera')  # wrong frame
    raw.send(t - 3 * DT_NS, [0.0, 0.0, G], [0.0, 0.0, 0.0])            # backward stamp
    raw.send(t + 2 * DT_NS, [0.0, 1e9, G], [0.0, 0.0, 0.0])            # absurd
    raw.send(t + 3 * DT_NS, [0.0, G * math.sin(0.1), G * math.cos(0.1)], [0.0, 0.0, 0.0])
    ros_node.spin_until(lambda: len(raw.out) == 11, timeout=10, what='the good sample')
    assert convert.stamp_to_ns(raw.out[-1].header.stamp) == t + 3 * DT_NS
    ros_node.spin_until(lambda: raw.diag.get('rejected') == '4', timeout=10,
                        what='four refusals in /diagnostics')
    d = raw.diag
    assert (d['rejected_non_finite'], d['rejected_wrong_frame'],
            d['rejected_stamp_not_increasing'], d['rejected_out_of_range']) == ('1',) * 4
    assert d['accepted'] == '11'
    ros_node.spin_for(0.3)
    assert len(raw.out) == 11 and proc.poll() is None
    assert 'sample refused' in processes.log_text(proc)


@pytest.mark.parametrize('estimator', ESTIMATORS)
def test_time_going_back_resets_the_filter_and_a_replay_is_filtered_again(processes,
                                                                          ros_node, estimator):
    raw = RawImu(ros_node)
    proc = raw.start(processes, estimator=estimator, calibration_duration_s=0.0)
    t0, n = 5 * T0_NS, 250    # 1.25 s of samples: going back to t0 is beyond stamp_reset_s
    raw.send_static(0.05, n, bias=0.01, noise=0.02, t0=t0, seed=4)
    first = [(convert.stamp_to_ns(m.header.stamp), convert.imu_roll(m)) for m in raw.out]
    raw.send_static(0.05, n, bias=0.01, noise=0.02, t0=t0, seed=4)  # the same, looped
    again = [(convert.stamp_to_ns(m.header.stamp), convert.imu_roll(m))
             for m in raw.out[n:]]
    assert again == first      # reset, then filtered exactly as the first time
    ros_node.spin_until(lambda: raw.diag.get('accepted') == str(2 * n), timeout=10,
                        what='the replay in /diagnostics')
    assert raw.diag['resets'] == '1' and raw.diag['rejected'] == '0'
    assert raw.diag['dropped_non_finite_output'] == '0'
    assert 'filter reset' in processes.log_text(proc)


def _set(probe, client, name, value):
    future = client.set_parameters([Parameter(name, value=value)])
    probe.spin_until(future.done, timeout=10, what=f'setting {name}')
    return future.result().results[0]


def test_parameters_are_validated_and_change_the_filter_at_run_time(processes, ros_node):
    raw = RawImu(ros_node)
    processes.start('rwbike_imu', 'complementary_filter',
                    params={'estimator': 'complementary', 'calibration_duration_s': 0.0,
                            'diagnostics_period_s': 0.1, 'estimate_bias': False})
    raw.wait_for_filter()
    client = AsyncParameterClient(ros_node.node, contract.FILTER_NODE)
    assert client.wait_for_services(timeout_sec=20)

    refusals = [
        ('time_constant_s', -1.0, 'time_constant_s'),
        ('time_constant_s', 0.0, 'time_constant_s: 0.0 is outside (0, 100]'),
        ('time_constant_s', math.inf, 'time_constant_s'),
        ('calibration_duration_s', 100.0, 'calibration_duration_s'),
        ('diagnostics_period_s', 0.5, 'read-only'),
        ('adaptive_gain', 1.0, 'type'),
    ]
    for name, value, reason in refusals:
        result = _set(ros_node, client, name, value)
        assert not result.successful, (name, value)
        assert reason in result.reason, (name, value, result.reason)
    # A rule across settings: the prior bias must lie within the gyro's range.
    assert _set(ros_node, client, 'max_gyro_rad_s', 0.1).successful
    result = _set(ros_node, client, 'initial_gyro_bias_rad_s', 0.5)
    assert not result.successful and 'initial_gyro_bias_rad_s' in result.reason

    # Accepted changes act on the next sample: a new prior bias, another frame.
    t = raw.send_static(0.0, 3, bias=0.05)
    assert convert.imu_roll(raw.out[-1])[1] == pytest.approx(0.05)
    assert _set(ros_node, client, 'initial_gyro_bias_rad_s', 0.05).successful
    assert _set(ros_node, client, 'expected_frame_id', 'imu_top').successful
    raw.send(t, [0.0, 0.0, G], [0.05, 0.0, 0.0], frame='imu_top')
    ros_node.spin_until(lambda: len(raw.out) == 4, timeout=10, what='output in the new frame')
    assert raw.out[-1].header.frame_id == 'imu_top'
    assert convert.imu_roll(raw.out[-1])[1] == pytest.approx(0.0)
    # A smaller time constant follows the accelerometer faster.
    assert _set(ros_node, client, 'time_constant_s', 0.05).successful
    raw.send(t + DT_NS, [0.0, G * math.sin(0.2), G * math.cos(0.2)], [0.05, 0.0, 0.0],
             frame='imu_top')
    ros_node.spin_until(lambda: len(raw.out) == 5, timeout=10, what='output after the change')
    before, k = roll_of(raw.out[-2]), 0.005 / (0.05 + 0.005)  # weight dt / (tau + dt)
    assert roll_of(raw.out[-1]) == pytest.approx(before + k * (0.2 - before), rel=1e-9)


@pytest.mark.parametrize('estimator', ESTIMATORS)
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_signals_end_the_filter_cleanly(processes, ros_node, sig, estimator):
    raw = RawImu(ros_node)
    proc = raw.start(processes, estimator=estimator, calibration_duration_s=0.0)
    raw.send_static(0.05, 20)
    assert processes.stop(proc, sig) == 0
    log = processes.log_text(proc)
    assert 'Traceback' not in log, log


@pytest.mark.parametrize('given, said', [
    ({'time_constant_s': -2.0}, 'time_constant_s refused at start-up'),
    ({'estimator': 'ukf'}, "estimator refused at start-up: estimator: 'ukf' is not allowed; "
                           "choose one of 'complementary', 'kalman'"),
    ({'imu_height_m': 20.0}, 'imu_height_m refused at start-up'),
    ({'estimator': 'complementary', 'adaptive_no_trust_g': 0.05},
     'adaptive_full_trust_g < adaptive_no_trust_g <= 1 (in g), got 0.1 and 0.05'),
])
def test_bad_start_up_parameter_ends_with_a_clear_message(processes, given, said):
    proc = processes.start('rwbike_imu', 'complementary_filter', params=given)
    assert proc.wait(timeout=20) == 2
    log = processes.log_text(proc)
    assert said in log and 'Traceback' not in log, log


def test_calibration_on_a_moving_imu_is_refused_logged_and_retried(processes, ros_node):
    raw = RawImu(ros_node)
    proc = processes.start('rwbike_imu', 'complementary_filter',
                           params={'estimator': 'complementary', 'calibration_duration_s': 0.5})
    raw.wait_for_filter()
    # 0.5 s of an IMU turning steadily at 0.2 rad/s (a bike tipping over), then at rest.
    for i in range(100):
        tilt = 0.2 * i * DT_NS * 1e-9
        raw.send(T0_NS + i * DT_NS, [0.0, G * math.sin(tilt), G * math.cos(tilt)],
                 [0.2 + 0.01, 0.0, 0.0])
        if i % 5 == 4:
            raw.probe.spin_until(lambda i=i: len(raw.out) >= i - 4, timeout=10,
                                 what='filter output')
    raw.send_static(math.radians(2.0), 300, bias=0.01, noise=0.03, seed=2,
                    t0=T0_NS + 100 * DT_NS)
    valid = [convert.imu_estimate_valid(m) for m in raw.out]
    first_valid = valid.index(True)
    assert not any(valid[:first_valid]) and all(valid[first_valid:])
    assert first_valid >= 100 + 100      # a whole window at rest after the refused one
    raw.probe.spin_until(lambda: any(v['calibration'] == 'done' for _, v in raw.changes),
                         timeout=10, what='the calibration reported done')
    refused = [(t, v) for t, v in raw.changes if v['calibration_refusals'] == '1'
               and v['calibration'] == 'running']
    assert refused and refused[0][0] == T0_NS + 100 * DT_NS   # stamped with its sample
    assert 'gyro std' in refused[0][1]['calibration_last_refusal'] \
        or 'tilt drift' in refused[0][1]['calibration_last_refusal']
    done = next(v for _, v in raw.changes if v['calibration'] == 'done')
    assert float(done['gyro_bias_x_rad_s']) == pytest.approx(0.01, abs=0.002)
    log = processes.log_text(proc)
    assert 'calibration window 1 refused' in log and 'trying again' in log, log
    assert 'calibrated at' in log


def test_in_lockstep_the_raw_input_is_taken_only_once_the_output_is_connected(processes,
                                                                             ros_node):
    """Lockstep: an estimate published before imu/data has matched its reader would be lost
    (the chain would wait for it for ever), so imu/data_raw is subscribed only afterwards."""
    node = ros_node.node
    raw = node.create_publisher(Imu, contract.IMU_RAW_TOPIC, contract.STREAM_QOS)
    diag: dict = {}

    def on_diag(msg):
        for status in msg.status:
            if status.name.startswith(contract.FILTER_NODE):
                diag.update(convert.diagnostic_values(status), message=status.message)

    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, on_diag,
                             contract.DIAGNOSTICS_QOS)
    proc = processes.start('rwbike_imu', 'complementary_filter',
                           params={'use_sim_time': True, 'diagnostics_period_s': 0.1})
    ros_node.spin_until(lambda: 'message' in diag, timeout=30, what='the filter reporting')
    assert diag['message'].startswith('lockstep: waiting for a subscriber of imu/data'), diag
    assert raw.get_subscription_count() == 0
    out: list[Imu] = []
    node.create_subscription(Imu, contract.IMU_TOPIC, out.append, contract.STREAM_QOS)
    ros_node.spin_until(lambda: raw.get_subscription_count() >= 1, timeout=30,
                        what='the filter subscribing imu/data_raw')
    raw.publish(convert.raw_imu([0.0, 0.0, G], [0.0, 0.0, 0.0], T0_NS, contract.IMU_FRAME))
    ros_node.spin_until(lambda: out, timeout=30, what='the estimate of the first sample')
    assert convert.stamp_to_ns(out[0].header.stamp) == T0_NS
    assert 'imu/data connected: subscribing imu/data_raw' in processes.log_text(proc)


@pytest.mark.parametrize('estimator', ESTIMATORS)
def test_filter_calibrates_on_the_held_bike_and_tracks_the_plant_in_lockstep(processes,
                                                                              ros_node,
                                                                              estimator):
    """Plant (lockstep, sensor noise and gyro bias) → filter (sim time) → probe controller.

    The plant holds the bike for its minimum hold (1.5 s); the filter calibrates on it (the
    complementary filter over its 1 s window, the Kalman filter as its bias is learnt). The
    probe says ``controller/ready`` once the filter's output is valid, as the controller
    does, and balances the bike with the paper's LQR on the *filtered* tilt and tilt rate
    (wheel state from the truth), answering each period only once it holds the filter's
    output stamped t_k.
    """
    k_lqr = np.array([-435.5, -92.50, -0.0095, -1.1245])
    node = ros_node.node
    truth, est, valid, answered, held = {}, {}, {}, set(), []
    ready = node.create_publisher(Bool, contract.CONTROLLER_READY_TOPIC, contract.READY_QOS)
    ready.publish(Bool(data=False))

    def send_held():
        # As the controller does in lockstep: no command is sent before the command
        # publisher has matched the plant (a command sent earlier would be lost).
        if held and pub.get_subscription_count():
            for voltage in held:
                pub.publish(convert.voltage_msg(voltage))
            held.clear()

    def answer():
        for stamp in sorted(set(truth) & set(est) - answered):
            answered.add(stamp)
            x = truth[stamp].copy()
            x[0], x[1] = est[stamp]
            if valid[stamp] and not any(valid[s] for s in answered - {stamp}):
                ready.publish(Bool(data=True))
            held.append(float(np.clip(-k_lqr @ x, -12.0, 12.0)))
        send_held()

    def on_truth(msg):
        truth[convert.stamp_to_ns(msg.header.stamp)] = convert.joint_state_to_state(msg)
        answer()

    def on_est(msg):
        stamp = convert.stamp_to_ns(msg.header.stamp)
        est[stamp] = convert.imu_roll(msg)
        valid[stamp] = convert.imu_estimate_valid(msg)
        answer()

    node.create_subscription(JointState, contract.TRUE_STATE_TOPIC, on_truth,
                             contract.STREAM_QOS)
    node.create_subscription(JointState, contract.WHEEL_TOPIC, lambda _: None,
                             contract.STREAM_QOS)
    est_sub = node.create_subscription(Imu, contract.IMU_TOPIC, on_est, contract.STREAM_QOS)
    processes.start('rwbike_imu', 'complementary_filter',
                    params={'use_sim_time': True, 'estimator': estimator})
    # The controller's half of the start: the command topic is offered only once imu/data
    # is connected to this node.
    ros_node.spin_until(lambda: est_sub.get_publisher_count() >= 1, timeout=30,
                        what='the filter publishing imu/data')
    pub = node.create_publisher(Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS)
    plant = processes.start('rwbike_plant', 'sim', params={
        'mode': 'lockstep', 'duration_s': 2.0, 'wait_for': 'imu', 'noise_seed': 3})
    # (The plant's log says what it still waits for, every 10 s.)
    assert ros_node.wait(lambda: send_held() or plant.poll() is not None, timeout=90), \
        f'the lockstep run did not end within 90 s\n{processes.log_tails()}'
    assert plant.returncode == 0, processes.log_tails()

    release = 150                     # the default minimum hold, 1.5 s
    boundaries = [T0_NS + k * 10_000_000 for k in range(release + 201)]
    assert sorted(truth) == boundaries and set(boundaries) <= set(est)
    # Not valid while calibrating (the complementary filter: the first 1 s of samples), valid
    # from then on, and before the release.
    flags = [valid[s] for s in boundaries]
    first_valid = flags.index(True)
    assert not any(flags[:first_valid]) and all(flags[first_valid:])
    assert first_valid in (100, 101) if estimator == 'complementary' else \
        0 < first_valid < release
    err = np.array([est[s][0] - truth[s][0] for s in boundaries])
    # Calibrated at rest: the tilt is right when the bike is let go (over the last 0.5 s of
    # the hold), and stays right while it balances (the bias, 0.01 rad/s, was learnt before).
    settled = max(first_valid, release - 50)
    assert np.max(np.abs(err[settled:release + 1])) < math.radians(0.1), err[first_valid:]
    assert np.max(np.abs(err[release:])) < math.radians(0.3)
    rates = np.array([est[s][1] - truth[s][1] for s in boundaries[first_valid:release + 1]])
    assert abs(rates.mean()) < 0.002
    assert abs(truth[boundaries[-1]][0]) < math.radians(0.5)  # balanced on the estimate


# --- the estimator parameter ----------------------------------------------------------------

@pytest.mark.parametrize('first, then', [('kalman', 'complementary'),
                                         ('complementary', 'kalman')])
def test_the_estimator_is_switched_at_run_time_and_the_estimate_goes_on(processes, ros_node,
                                                                        first, then):
    raw = RawImu(ros_node)
    proc = raw.start(processes, estimator=first, calibration_duration_s=0.5)
    client = AsyncParameterClient(ros_node.node, contract.FILTER_NODE)
    assert client.wait_for_services(timeout_sec=20)
    tilt, bias = math.radians(2.0), 0.02
    t = raw.send_static(tilt, 300, bias=bias, noise=0.03, seed=5)
    assert convert.imu_estimate_valid(raw.out[-1])
    before = roll_of(raw.out[-1])

    assert _set(ros_node, client, 'estimator', then).successful
    ros_node.spin_until(lambda: any(v['estimator'] == then for _, v in raw.changes),
                        timeout=10, what='the switch reported on /diagnostics')
    switched = next(v for _, v in raw.changes if v['estimator'] == then)
    assert switched['accepted'] == '300' and switched['calibrated'] == 'True'
    assert float(switched['gyro_bias_x_rad_s']) == pytest.approx(bias, abs=0.002)
    assert float(switched['roll_rad']) == pytest.approx(before, abs=1e-6)

    raw.send_static(tilt, 200, bias=bias, noise=0.03, t0=t, seed=6)
    after = raw.out[300:]
    assert [convert.stamp_to_ns(m.header.stamp) for m in after] == [
        t + i * DT_NS for i in range(200)]                   # it goes on, nothing lost
    assert all(convert.imu_estimate_valid(m) for m in after)  # valid throughout
    # No jump: the first update moves the tilt by a fraction of the accelerometer's noise
    # (a filter started afresh would take the accelerometer's tilt, ~0.003 rad off).
    assert abs(roll_of(after[0]) - before) < 0.001
    assert np.mean([roll_of(m) for m in after]) == pytest.approx(tilt, abs=math.radians(0.1))
    assert abs(np.mean([convert.imu_roll(m)[1] for m in after])) < 0.002   # bias kept
    ros_node.spin_until(lambda: raw.diag.get('accepted') == '500', timeout=10,
                        what='the new estimator in /diagnostics')
    assert raw.diag['estimator'] == then and raw.diag['rejected'] == '0'
    assert set(raw.diag) - {'message'} == DIAG_KEYS | ESTIMATOR_DIAG_KEYS[then]
    log = processes.log_text(proc)
    assert f'estimator switched from {first} to {then}' in log, log


def test_bad_estimator_parameters_are_refused_with_the_reason_and_change_nothing(processes,
                                                                              ros_node):
    raw = RawImu(ros_node)
    processes.start('rwbike_imu', 'complementary_filter', params={'diagnostics_period_s': 0.1})
    raw.wait_for_filter()
    client = AsyncParameterClient(ros_node.node, contract.FILTER_NODE)
    assert client.wait_for_services(timeout_sec=20)
    refusals = [
        ('estimator', 'ukf', "estimator: 'ukf' is not allowed; choose one of "
                             "'complementary', 'kalman'"),
        ('estimator', '', "estimator: '' is not allowed"),
        ('imu_height_m', 20.0, 'imu_height_m'),
        ('gyro_noise_rad_s_rthz', 0.0, 'gyro_noise_rad_s_rthz: 0.0 is outside (0, 1]'),
        ('adaptive_no_trust_g', 0.05, 'adaptive_full_trust_g < adaptive_no_trust_g'),
        ('adaptive_full_trust_g', math.nan, 'adaptive_full_trust_g'),   # (rclpy's words)
        ('time_constant_s', -1.0, 'time_constant_s'),    # the other estimator's, refused too
    ]
    for name, value, reason in refusals:
        result = _set(ros_node, client, name, value)
        assert not result.successful, (name, value)
        assert reason in result.reason, (name, value, result.reason)
    names = ['estimator', 'imu_height_m', 'gyro_noise_rad_s_rthz', 'adaptive_no_trust_g',
             'adaptive_full_trust_g', 'time_constant_s']
    future = client.get_parameters(names)
    ros_node.spin_until(future.done, timeout=10, what='the parameters')
    got = [v.string_value or v.double_value for v in future.result().values]
    assert got == ['kalman', 0.25, pytest.approx(0.005 / math.sqrt(200.0)), 0.2, 0.1, 1.0]

    # The thresholds act on the next sample: |a| = 1.15 g weighs 0.5 by default, 1 with the
    # full-trust band widened to 20 %.
    def weight_of(stamp_ns):
        raw.send(stamp_ns, [0.0, 0.0, 1.15 * G], [0.0, 0.0, 0.0])
        ros_node.spin_until(lambda: raw.diag.get('accepted') == str(stamp_ns // DT_NS - 199),
                            timeout=10, what='the sample in /diagnostics')
        return float(raw.diag['accel_weight'])
    raw.send_static(0.0, 2)
    assert weight_of(T0_NS + 2 * DT_NS) == pytest.approx(0.5)
    assert _set(ros_node, client, 'adaptive_no_trust_g', 0.3).successful
    assert _set(ros_node, client, 'adaptive_full_trust_g', 0.2).successful
    assert weight_of(T0_NS + 3 * DT_NS) == pytest.approx(1.0)
    assert raw.diag['estimator'] == 'kalman'
