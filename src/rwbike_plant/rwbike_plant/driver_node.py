"""The hardware driver: ``ros2 run rwbike_plant driver --ros-args -p port:=/dev/ttyACM0``.

Node ``driver``: the simulated plant's place in the loop, on the real robot. It speaks the
serial protocol of ``docs/protocol.md`` with the microcontroller that reads the MinIMU-9
and the wheel encoder and drives the motor, and publishes what the simulated plant
publishes — ``imu/data_raw`` (sensor_msgs/Imu in ``imu_link``, m/s² and rad/s, the
covariances of the noise parameters) and ``wheel/joint_states`` (``reaction_wheel_joint``,
rad and rad/s) — stamped with the MCU's sample times mapped to the ROS clock
(:mod:`rwbike_plant.clock_map`). ``motor/voltage_cmd`` becomes a duty for the measured
supply voltage; below ``min_supply_voltage_v`` the duty is 0 (motor cut, ``/diagnostics``
ERROR). The MCU is armed once ``controller/ready`` is true and a command has come after
it; it is disarmed when ready goes false, on shutdown, and by itself when the link or the
commands stop (its watchdogs, docs/protocol.md).

The port is opened by a thread (:mod:`rwbike_plant.serial_link`) that retries with
back-off while the device is missing or busy (one log line per attempt, no traceback) and
reconnects when it disappears or goes silent for ``link_timeout_s``; nothing else
restarts. ``/diagnostics`` (``driver: hardware link``) has the link's quality: frames per
second, CRC / framing / length / version errors, lost sequence numbers, the round-trip
time, the clock drift, the supply, the MCU's faults. The logic is
:mod:`rwbike_plant.driver_core`; this module maps it onto topics, parameters and the
port's thread (whose events are handled here, on the executor thread).
"""

from __future__ import annotations

import dataclasses
import queue
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64

from rwbike_msgs_py import contract, convert, entry, params
from rwbike_plant import protocol, sensors
from rwbike_plant.driver_core import DriverConfig, DriverCore, ImuReading, check_axes
from rwbike_plant.serial_link import LinkEvent, SerialLink

#: Parameters that are DriverConfig fields, changeable at run time.
_LIVE = ('min_supply_voltage_v', 'supply_hysteresis_v')


class DriverNode(Node):
    """The hardware driver node (see the module docstring)."""

    def __init__(self):
        super().__init__(contract.DRIVER_NODE)
        self._declare_parameters()
        p = params.rules(self).values()
        self.core = DriverCore(DriverConfig(
            encoder_counts_per_rev=p['encoder_counts_per_rev'],
            imu_axes=tuple(p['imu_axes']),
            min_supply_voltage_v=p['min_supply_voltage_v'],
            supply_hysteresis_v=p['supply_hysteresis_v'],
            link_timeout_s=p['link_timeout_s']))
        self._accel_var = p['accel_noise_std_m_s2'] ** 2
        self._gyro_var = p['gyro_noise_std_rad_s'] ** 2
        self._port = p['port']
        self._diag_period_s = p['diagnostics_period_s']
        self._rates_last = (time.monotonic(), 0, 0, 0)

        qos = contract.STREAM_QOS
        self._imu_pub = self.create_publisher(Imu, contract.IMU_RAW_TOPIC, qos)
        self._wheel_pub = self.create_publisher(JointState, contract.WHEEL_TOPIC, qos)
        self._diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC,
                                               contract.DIAGNOSTICS_QOS)
        self.create_subscription(Float64, contract.VOLTAGE_TOPIC, self._on_voltage,
                                 contract.COMMAND_QOS)
        self.create_subscription(Bool, contract.CONTROLLER_READY_TOPIC, self._on_ready,
                                 contract.READY_QOS)
        self.add_post_set_parameters_callback(self._apply_parameters)

        # The port's thread hands its events over through a queue and a guard condition:
        # the core, the publishers and the log are used on the executor thread only.
        self._events: queue.SimpleQueue[LinkEvent] = queue.SimpleQueue()
        self._wake = self.create_guard_condition(self._drain)
        ros_clock = self.get_clock()
        self.link = SerialLink(self._port, p['baud_rate'], self._on_link_event,
                               lambda: ros_clock.now().nanoseconds,
                               p['reconnect_initial_s'], p['reconnect_max_s'])
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(protocol.HEARTBEAT_PERIOD_S, self._on_poll, clock=steady)
        self.create_timer(self._diag_period_s, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'driver on {self._port} at {p["baud_rate"]} baud, protocol version '
            f'{protocol.VERSION}; encoder {p["encoder_counts_per_rev"]} counts/rev, IMU axes '
            f'{list(p["imu_axes"])}, motor cut below {p["min_supply_voltage_v"]:g} V')
        self.link.start()

    # --- parameters -----------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        r = params.rules(self)
        r.declare('port', '/dev/ttyACM0', 'Serial device of the microcontroller', read_only=True)
        r.declare('baud_rate', 460800, 'Line speed (baud); USB CDC devices ignore it',
                  range=(1200, 12_000_000), read_only=True)
        r.declare('encoder_counts_per_rev', sensors.DEFAULT_ENCODER_COUNTS_PER_REV,
                  'Encoder counts per wheel revolution (counts per motor revolution x gear '
                  'ratio; docs/hardware.md says how to measure it)', range=(1, 100_000_000),
                  read_only=True)
        r.declare('imu_axes', [1, 2, 3], 'imu_link axis i is sign * sensor axis |imu_axes[i]| '
                  '(1 = x, 2 = y, 3 = z): how the MinIMU-9 is mounted', read_only=True,
                  check=lambda v: _axes_problem(v))
        r.declare('min_supply_voltage_v', 10.0, 'Below this measured supply (V) the motor is '
                  'cut (duty 0) until it is back above it by supply_hysteresis_v',
                  range=(0.0, 100.0))
        r.declare('supply_hysteresis_v', 0.3, 'How far above min_supply_voltage_v the supply '
                  'must come back before the motor runs again (V)', range=(0.0, 10.0))
        r.declare('link_timeout_s', 0.5, 'No frame from the MCU for this long (s): close the '
                  'port and reconnect; 0 = only when the device disappears',
                  range=(0.0, 60.0), read_only=True)
        r.declare('reconnect_initial_s', 0.2, 'First wait before opening the port again (s); '
                  'doubles after each failed attempt', range=(0.01, 60.0), read_only=True)
        r.declare('reconnect_max_s', 5.0, 'Longest wait between attempts to open the port (s)',
                  range=(0.01, 600.0), read_only=True)
        r.add_check(lambda v: None if v['reconnect_initial_s'] <= v['reconnect_max_s'] else
                    f'reconnect_initial_s ({v["reconnect_initial_s"]:g}) must not exceed '
                    f'reconnect_max_s ({v["reconnect_max_s"]:g})')
        r.declare('accel_noise_std_m_s2', sensors.DEFAULT_ACCEL_NOISE_STD_M_S2,
                  'Accelerometer noise, standard deviation (m/s^2): the covariance published',
                  range=(0.0, 10.0))
        r.declare('gyro_noise_std_rad_s', sensors.DEFAULT_GYRO_NOISE_STD_RAD_S,
                  'Gyro noise, standard deviation (rad/s): the covariance published',
                  range=(0.0, 1.0))
        r.declare('diagnostics_period_s', 1.0, 'Period of /diagnostics (wall clock, s)',
                  range=(0.05, 60.0), read_only=True)

    def _apply_parameters(self, changed) -> None:
        values = params.changed(changed)
        if not hasattr(self, 'core'):   # declaration time: the constructor reads them
            return
        live = {k: float(v) for k, v in values.items() if k in _LIVE}
        if live:
            self.core.config = dataclasses.replace(self.core.config, **live)
        if 'accel_noise_std_m_s2' in values:
            self._accel_var = float(values['accel_noise_std_m_s2']) ** 2
        if 'gyro_noise_std_rad_s' in values:
            self._gyro_var = float(values['gyro_noise_std_rad_s']) ** 2
        self.get_logger().info(f'parameters changed: {values}')

    # --- the port's events ----------------------------------------------------------------

    def _on_link_event(self, event: LinkEvent) -> None:
        """On the port's thread: queue the event and wake the executor."""
        self._events.put(event)
        try:
            self._wake.trigger()
        except Exception:   # the node is being destroyed: nobody to wake
            pass

    def _drain(self) -> None:
        while True:
            try:
                event = self._events.get_nowait()
            except queue.Empty:
                break
            if event.kind == 'data':
                for reading in self.core.receive(event.data, event.t_ns):
                    self._publish(reading)
            elif event.kind == 'connected':
                self.get_logger().info(event.message)
                self.link.write(self.core.connect(event.t_ns))
            elif event.kind == 'disconnected':
                self.core.disconnect(event.message)
                self.get_logger().warning(f'serial port {self._port} lost: {event.message}; '
                                          f'reconnecting in {event.retry_s:g} s')
            elif event.kind == 'open_failed':
                self.get_logger().warning(f'{event.message}; retrying in {event.retry_s:g} s')
        self._log_core_events()

    def _log_core_events(self) -> None:
        log = self.get_logger()
        for severity, text in self.core.take_events():
            # (rclpy wants one severity per logging call site: three of them.)
            if severity == 'error':
                log.error(text)
            elif severity == 'warning':
                log.warning(text)
            else:
                log.info(text)

    def _publish(self, reading) -> None:
        if isinstance(reading, ImuReading):
            self._imu_pub.publish(convert.raw_imu(
                reading.accel, reading.gyro, reading.stamp_ns, contract.IMU_FRAME,
                accel_variance=self._accel_var, gyro_variance=self._gyro_var))
        else:
            self._wheel_pub.publish(convert.wheel_to_joint_state(
                reading.angle, reading.speed, reading.stamp_ns))

    # --- commands -------------------------------------------------------------------------

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_voltage(self, msg: Float64) -> None:
        self.link.write(self.core.voltage_command(msg.data, self._now_ns()))
        self._log_core_events()

    def _on_ready(self, msg: Bool) -> None:
        self.link.write(self.core.set_ready(msg.data, self._now_ns()))

    def _on_poll(self) -> None:
        now = self._now_ns()
        if self.core.silent(now):
            self.link.reconnect(f'no frame from the MCU for '
                                f'{self.core.config.link_timeout_s:g} s')
        self.link.write(self.core.poll(now))
        self._log_core_events()

    # --- diagnostics ----------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        values = {'port': self._port, **self.core.values()}
        now = time.monotonic()
        c = self.core.counters
        wall0, frames0, imu0, enc0 = self._rates_last
        span = max(now - wall0, 1e-9)
        values['frames_per_s'] = (c.frames_ok - frames0) / span
        values['imu_rate_hz'] = (c.imu_samples - imu0) / span
        values['encoder_rate_hz'] = (c.encoder_samples - enc0) / span
        self._rates_last = (now, c.frames_ok, c.imu_samples, c.encoder_samples)
        level, message = self.core.level()
        status = convert.diagnostic_status(f'{self.get_name()}: hardware link', self._port,
                                           level, message, values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = convert.ns_to_stamp(self._now_ns())
        self._diag_pub.publish(array)

    def destroy_node(self) -> None:
        # Disarm before letting go of the port (the MCU's link watchdog would, 0.5 s later).
        if self.core.connected:
            self.link.write(self.core.shutdown())
        self.link.stop()
        super().destroy_node()


def _axes_problem(value) -> str | None:
    try:
        check_axes(value)
    except ValueError as err:
        return str(err)
    return None


def main(args=None) -> int:
    """``ros2 run rwbike_plant driver``: :func:`rwbike_msgs_py.entry.run_node`."""
    return entry.run_node(DriverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
