"""The driver node and the fake MCU as processes, talking over a real pty: what the driver
publishes, link faults, a missing/busy/lost port, the MCU's watchdog, a low supply.

Nothing here measures a wall-clock time: the tests wait for conditions, and judge the
motor's voltage on the fake MCU's own record of it (its truth CSV, on its clock).
"""

from __future__ import annotations

import csv
import math
import os
import re
import signal
import subprocess

import numpy as np
import pytest
import serial
from diagnostic_msgs.msg import DiagnosticStatus
from hardware_support import WAIT_S, Watcher
from std_msgs.msg import Float64
from test_system import set_parameter

from rwbike_bringup.processes import executable
from rwbike_msgs_py import contract, convert
from rwbike_plant import protocol
from rwbike_plant import protocol_units as units
from rwbike_plant.driver_core import map_axes
from rwbike_plant.fake_mcu import read_truth_csv, released_rows

pytestmark = pytest.mark.system


@pytest.fixture
def watcher(ros_node):
    return Watcher(ros_node)


def start_fake(processes, watcher, link, *args):
    """Start fake_mcu on ``link`` and wait until the link is there."""
    proc = processes.start('rwbike_plant', 'fake_mcu', '--link', str(link), *args)
    watcher.wait(lambda: link.is_symlink() or proc.poll() is not None, 'the fake MCU\'s link')
    assert proc.poll() is None, processes.log_text(proc)
    return proc


def start_driver(processes, link, **params):
    return processes.start('rwbike_plant', 'driver', params={'port': str(link),
                                                              'diagnostics_period_s': 0.2,
                                                              **params})


def test_driver_publishes_what_the_simulated_plant_publishes(processes, watcher, tmp_path):
    link = tmp_path / 'tty'
    start_fake(processes, watcher, link, '--tilt-deg', '2.0')
    start_driver(processes, link)
    watcher.wait(lambda: len(watcher.imu) >= 200 and len(watcher.wheel) >= 100, 'samples')
    m = watcher.imu[-1]
    assert m.header.frame_id == contract.IMU_FRAME and m.orientation_covariance[0] == -1.0
    assert m.linear_acceleration_covariance[0] == pytest.approx(0.03 ** 2)
    assert m.angular_velocity_covariance[4] == pytest.approx(0.005 ** 2)
    # The held bike at 2°: the accelerometer's roll is the tilt (to its noise and 12 bits).
    accel = np.array([[s.linear_acceleration.y, s.linear_acceleration.z] for s in watcher.imu])
    roll = np.degrees(np.arctan2(accel[:, 0].mean(), accel[:, 1].mean()))
    assert roll == pytest.approx(2.0, abs=0.05)
    gyro_x = np.mean([s.angular_velocity.x for s in watcher.imu])
    assert gyro_x == pytest.approx(0.01, abs=0.002)   # the gyro's bias, at rest
    angle, speed = convert.joint_state_to_wheel(watcher.wheel[-1])
    assert angle == 0.0 and speed == 0.0 and watcher.wheel[-1].name == [contract.WHEEL_JOINT]
    # Stamps: increasing, 5 ms apart (the MCU's sample grid, mapped to ROS time).
    stamps = np.array([convert.stamp_to_ns(s.header.stamp) for s in watcher.imu[-100:]])
    assert np.all(np.diff(stamps) > 0)
    assert np.median(np.diff(stamps)) == pytest.approx(5e6, rel=0.01)
    watcher.wait(lambda: watcher.driver() is not None
                 and watcher.driver_value('imu_samples') not in ('', '0'), 'diagnostics')
    level, message, values = watcher.driver()
    assert message.startswith('connected, waiting for the controller')
    assert values['crc_errors'] == '0' and values['lost_frames'] == '0'
    assert values['supply_v'] == '12' and values['mcu_armed'] == 'False'


def test_link_faults_are_dropped_and_counted_never_published(processes, watcher, tmp_path):
    link, frames_log = tmp_path / 'tty', tmp_path / 'frames.csv'
    fake = start_fake(processes, watcher, link, '--tilt-deg', '1.0', '--garbage-hz', '40',
                      '--corrupt-fraction', '0.05', '--drop-fraction', '0.05',
                      '--fault-seed', '1', '--log-frames', str(frames_log))
    driver = start_driver(processes, link)

    def counted():
        return all(watcher.driver_value(k, '0') != '0' for k in
                   ('crc_errors', 'framing_errors', 'lost_frames')) and len(watcher.imu) > 300
    watcher.wait(counted, 'faults counted by the driver')
    processes.stop(fake, signal.SIGTERM)   # flushes the frame log
    assert driver.poll() is None, processes.log_text(driver)
    sent_imu, sent_wheel = set(), set()
    with open(frames_log) as f:
        for row in csv.DictReader(f):
            if row['fate'] != 'sent':
                continue
            c = [int(row[f'c{i}']) for i in range(6)] if row['type'] == 'imu' else \
                [int(row['c0'])]
            if row['type'] == 'imu':
                sent_imu.add(tuple(map_axes(units.accel_m_s2(c[:3], 0), (1, 2, 3)))
                             + tuple(map_axes(units.gyro_rad_s(c[3:], 0), (1, 2, 3))))
            else:
                sent_wheel.add(c[0] * 2 * math.pi / 1600)
    published = watcher.imu_values()
    assert published and all(v in sent_imu for v in published)
    assert watcher.wheel and all(convert.joint_state_to_wheel(m)[0] in sent_wheel
                                 for m in watcher.wheel)
    stamps = [convert.stamp_to_ns(m.header.stamp) for m in watcher.imu]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert 'Traceback' not in processes.log_text(driver)


def test_a_newer_protocol_version_is_refused_and_named(processes, watcher, tmp_path):
    link = tmp_path / 'tty'
    start_fake(processes, watcher, link, '--protocol-version', '2')
    driver = start_driver(processes, link)
    watcher.wait(lambda: watcher.driver_value('refused_version') == '2'
                 and watcher.driver_value('version_errors', '0') != '0', 'the refusal')
    level, message, _ = watcher.driver()
    assert level == DiagnosticStatus.ERROR and 'protocol version 2' in message
    watcher.probe.spin_for(0.2)
    assert watcher.imu == [] and watcher.wheel == []
    assert watcher.driver_value('connections') == '1'   # refused, but not silent
    assert 'refused a frame of protocol version 2: this driver speaks version 1' in \
        processes.log_text(driver)


def test_a_missing_port_is_retried_until_the_device_comes(processes, watcher, tmp_path):
    link = tmp_path / 'tty'
    driver = start_driver(processes, link, reconnect_max_s=0.5)
    watcher.wait(lambda: 'does not exist' in processes.log_text(driver)
                 and watcher.driver() is not None, 'the driver saying the port is missing')
    assert watcher.driver()[1].startswith('not connected')
    start_fake(processes, watcher, link)
    watcher.wait(lambda: len(watcher.imu) >= 10, 'samples once the device is there')
    log = processes.log_text(driver)
    assert f'serial port {link} does not exist' in log and 'retrying in' in log
    assert 'Traceback' not in log and driver.poll() is None


def test_a_busy_port_is_retried_until_it_is_free(processes, watcher, tmp_path):
    link = tmp_path / 'tty'
    start_fake(processes, watcher, link)
    other = serial.Serial(str(link), exclusive=True)   # another program has it
    try:
        driver = start_driver(processes, link, reconnect_max_s=0.5)
        watcher.wait(lambda: 'is busy: another program has it open' in
                     processes.log_text(driver), 'the driver saying the port is busy')
        assert watcher.imu == []
    finally:
        other.close()
    watcher.wait(lambda: len(watcher.imu) >= 10, 'samples once the port is free')
    assert 'Traceback' not in processes.log_text(driver)


def test_the_driver_reconnects_when_the_device_disappears_and_returns(processes, watcher,
                                                                     tmp_path):
    link = tmp_path / 'tty'
    fake = start_fake(processes, watcher, link)
    driver = start_driver(processes, link, reconnect_max_s=0.5)
    watcher.wait(lambda: len(watcher.imu) >= 50, 'samples')
    os.kill(fake.pid, signal.SIGKILL)     # pulled out: no goodbye
    fake.wait(timeout=10)
    link.unlink()                          # and its device node goes with it
    watcher.wait(lambda: watcher.driver_value('disconnects') == '1'
                 and watcher.driver_value('connected') == 'False', 'the loss noticed')
    before = len(watcher.imu)
    start_fake(processes, watcher, link)
    watcher.wait(lambda: len(watcher.imu) >= before + 50, 'samples from the new device')
    assert driver.poll() is None and watcher.driver_value('connections') == '2'
    stamps = [convert.stamp_to_ns(m.header.stamp) for m in watcher.imu]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    log = processes.log_text(driver)
    assert 'lost: the device disappeared' in log and 'Traceback' not in log


def command(watcher, volts: float, n: int) -> None:
    """Act as the controller: ready, then ``n`` commands of ``volts``, one per 10 ms spin."""
    pub = getattr(watcher, '_cmd_pub', None)
    if pub is None:
        pub = watcher._cmd_pub = watcher.probe.node.create_publisher(
            Float64, contract.VOLTAGE_TOPIC, contract.COMMAND_QOS)
        watcher.wait(lambda: pub.get_subscription_count() >= 1, 'the driver subscribed')
        # The writer sees the match a moment before the reader does: let both ends match.
        watcher.probe.spin_for(0.5)
    for _ in range(n):
        pub.publish(Float64(data=volts))
        watcher.probe.spin_for(0.01)


def test_the_mcu_watchdog_stops_the_motor_when_commands_stop(processes, watcher, tmp_path):
    link, truth = tmp_path / 'tty', tmp_path / 'truth.csv'
    fake = start_fake(processes, watcher, link, '--tilt-deg', '0.0', '--log-csv', str(truth))
    start_driver(processes, link)
    watcher.wait(lambda: watcher.driver_value('supply_v') == '12', 'the driver connected')
    watcher.publish_ready(True)
    watcher.wait(lambda: watcher.driver_value('controller_ready') == 'True', 'ready seen')
    command(watcher, 0.6, 50)   # the MCU is armed by the first of them
    watcher.wait(lambda: 'motor_watchdog' in watcher.driver_value('mcu_faults'),
                 'the MCU reporting its watchdog')
    processes.stop(fake, signal.SIGTERM)
    rows = [r for r in released_rows(truth) if r['armed'] == '1' and r['last_command_s']]
    timeout = protocol.MOTOR_WATCHDOG_S
    # Each row against the newest command before it, on the MCU's own clock: the command
    # applied (0.6 V of 12 V) while it is younger than the timeout, 0 V from then on.
    # (Judged row by row, a command that came late on a loaded host is judged alike.)
    def age_ns(r):   # (the CSV has 9 decimals: whole nanoseconds)
        return round(float(r['time_s']) * 1e9) - round(float(r['last_command_s']) * 1e9)
    on = [r for r in rows if age_ns(r) < round(timeout * 1e9)]
    off = [r for r in rows if age_ns(r) >= round(timeout * 1e9)]
    assert on and off
    assert all(round(float(r['applied_voltage_v']), 3) == 0.6 for r in on)
    assert all(float(r['applied_voltage_v']) == 0.0 and r['watchdog_tripped'] == '1'
               for r in off)
    last = float(rows[-1]['last_command_s'])
    assert float(off[-1]['time_s']) > last + timeout   # the commands did stop


def test_a_supply_below_the_limit_cuts_the_motor(processes, watcher, tmp_path):
    link, truth = tmp_path / 'tty', tmp_path / 'truth.csv'
    fake = start_fake(processes, watcher, link, '--tilt-deg', '0.0', '--supply-v', '9.5',
                      '--log-csv', str(truth))
    start_driver(processes, link)
    watcher.wait(lambda: watcher.driver_value('supply_v') == '9.5', 'the supply reading')
    watcher.publish_ready(True)
    watcher.wait(lambda: watcher.driver_value('controller_ready') == 'True', 'ready seen')
    command(watcher, 3.0, 30)
    watcher.wait(lambda: watcher.driver_value('commands_cut', '0') != '0'
                 and watcher.driver_value('mcu_armed') == 'True', 'commands cut')
    level, message, values = watcher.driver()
    assert level == DiagnosticStatus.ERROR and values['motor_cut'] == 'True'
    assert message == 'supply 9.50 V below min_supply_voltage_v 10 V: motor cut'
    # Lower the limit at run time: the same commands drive the motor.
    result = set_parameter(watcher.probe, 'min_supply_voltage_v', 9.0, node='driver')
    assert result.successful, result.reason
    command(watcher, 3.0, 30)
    processes.stop(fake, signal.SIGTERM)
    armed = [r for r in released_rows(truth) if r['armed'] == '1']
    applied = [float(r['applied_voltage_v']) for r in armed]
    assert applied[0] == 0.0 and max(applied) == pytest.approx(3.0, abs=0.002)
    first_on = next(i for i, v in enumerate(applied) if v != 0.0)
    assert all(v == 0.0 for v in applied[:first_on])


@pytest.mark.parametrize('params, message', [
    ({'imu_axes': [1, 1, 3]}, 'imu_axes must name each sensor axis once'),
    ({'reconnect_initial_s': 10.0, 'reconnect_max_s': 1.0},
     r'reconnect_initial_s \(10\) must not exceed reconnect_max_s \(1\)'),
    ({'min_supply_voltage_v': -1.0}, 'min_supply_voltage_v'),
])
def test_bad_parameters_stop_the_driver_with_a_clear_message(processes, tmp_path, params,
                                                            message):
    proc = start_driver(processes, tmp_path / 'tty', **params)
    assert proc.wait(timeout=WAIT_S) == 2
    log = processes.log_text(proc)
    assert re.search(message, log) and 'Traceback' not in log


@pytest.mark.parametrize('args, message', [
    (['--tilt-deg', '100'], "argument --tilt-deg: 100 is outside"),
    (['--supply-v', '0'], 'argument --supply-v: 0 is outside'),
    (['--link', '/nonexistent/dir/tty'], 'cannot create the link /nonexistent/dir/tty'),
])
def test_fake_mcu_refuses_bad_arguments(tmp_path, args, message):
    cmd = [str(executable('rwbike_plant', 'fake_mcu'))]
    if '--link' not in args:
        cmd += ['--link', str(tmp_path / 'tty')]
    out = subprocess.run(cmd + args, capture_output=True, text=True, timeout=WAIT_S)
    assert out.returncode == 2 and message in out.stderr, out.stderr


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_driver_and_fake_end_cleanly(processes, watcher, tmp_path, sig):
    link = tmp_path / 'tty'
    fake = start_fake(processes, watcher, link)
    driver = start_driver(processes, link)
    watcher.wait(lambda: len(watcher.imu) >= 10, 'samples')
    assert processes.stop(driver, sig) == 0 and processes.stop(fake, sig) == 0
    assert not link.exists()
    for proc in (driver, fake):
        assert 'Traceback' not in processes.log_text(proc)
    assert 'fake_mcu: stopped' in processes.log_text(fake)
    assert read_truth_csv(tmp_path / 'none.csv') == []


def test_a_drifting_wrapping_mcu_clock_is_tracked(processes, watcher, tmp_path):
    # The MCU's clock runs 3000 ppm fast and wraps 1 s after the start.
    link = tmp_path / 'tty'
    start_fake(processes, watcher, link, '--clock-drift-ppm', '3000',
               '--clock-start-us', str(2 ** 32 - 1_000_000))
    start_driver(processes, link)
    expected_ppm = (1 / 1.003 - 1) * 1e6   # host ns per MCU µs, relative to nominal
    watcher.wait(lambda: len(watcher.imu) >= 1000, '5 s of samples')
    watcher.wait(lambda: abs(float(watcher.driver_value('clock_drift_ppm', 'nan'))
                             - expected_ppm) < 100, 'the drift fitted')
    since = len(watcher.imu)
    watcher.wait(lambda: len(watcher.imu) >= since + 200, '1 s more of samples')
    stamps = np.array([convert.stamp_to_ns(m.header.stamp) for m in watcher.imu[since:]])
    # The sample grid is 5 ms of true time: so are the stamps, once the drift is known.
    assert np.median(np.diff(stamps)) == pytest.approx(5e6, rel=2e-4)
    assert np.all(np.diff(stamps) > 0) and watcher.driver_value('clock_resets') == '1'
