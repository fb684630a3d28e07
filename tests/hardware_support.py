"""Helpers of the hardware-driver tests: the fake MCU's files, and the test's own view of
the driver's topics."""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from loop_support import StaleTickLog
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64

from rwbike_msgs_py import contract, convert

#: How long the tests wait (wall clock) for things that normally take a second or two.
WAIT_S = 30.0
DRIVER_STATUS = 'driver: hardware link'


class Watcher:
    """The test's subscriptions on the driver's and the loop's topics."""

    def __init__(self, probe, raw: bool = True):
        node = probe.node
        self.probe = probe
        self.imu: list = []
        self.wheel: list = []
        self.filtered: list = []
        self.voltages: list = []
        self.diagnostics: dict = {}
        self.changes: list = []     # (stamp_ns, values) of the controller's 'change' reports
        self.stale_ticks = StaleTickLog()   # a loop behind real time (loop_support)
        if raw:   # (the stack tests leave them out: the test's own load, 300 messages/s)
            node.create_subscription(Imu, contract.IMU_RAW_TOPIC, self.imu.append,
                                     contract.STREAM_QOS)
            node.create_subscription(JointState, contract.WHEEL_TOPIC, self.wheel.append,
                                     contract.STREAM_QOS)
        node.create_subscription(Imu, contract.IMU_TOPIC, self.filtered.append,
                                 contract.STREAM_QOS)
        self.voltage_wall: list = []   # when each arrived (monotonic s): to see stalls
        node.create_subscription(Float64, contract.VOLTAGE_TOPIC, self._on_voltage,
                                 contract.STREAM_QOS)
        node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, self._on_diag,
                                 contract.DIAGNOSTICS_QOS)
        self._ready_pub = None

    def close(self) -> None:
        """Stop listening (the next attempt of a test has its own watcher)."""
        node = self.probe.node
        for sub in list(node.subscriptions):
            node.destroy_subscription(sub)
        if self._ready_pub is not None:
            node.destroy_publisher(self._ready_pub)
            self._ready_pub = None

    def _on_voltage(self, msg):
        self.voltages.append(msg.data)
        self.voltage_wall.append(time.monotonic())

    def _on_diag(self, msg):
        for status in msg.status:
            values = convert.diagnostic_values(status)
            self.diagnostics[status.name] = (status.level, status.message, values)
            if 'control loop' in status.name and values.get('report') == 'change':
                self.changes.append((convert.stamp_to_ns(msg.header.stamp), values))
        self.stale_ticks.add(msg)

    def driver(self) -> tuple[int, str, dict] | None:
        """The driver's latest (level, message, values), None before the first."""
        return self.diagnostics.get(DRIVER_STATUS)

    def driver_value(self, key: str, default: str = '') -> str:
        d = self.driver()
        return default if d is None else d[2].get(key, default)

    def wait(self, predicate, what: str, timeout: float = WAIT_S) -> None:
        self.probe.spin_until(predicate, timeout=timeout, what=what)

    def publish_ready(self, value: bool = True) -> None:
        """Say ``controller/ready`` from the test (a stand-in for the controller)."""
        if self._ready_pub is None:
            self._ready_pub = self.probe.node.create_publisher(
                Bool, contract.CONTROLLER_READY_TOPIC, contract.READY_QOS)
        self._ready_pub.publish(Bool(data=value))

    def imu_values(self) -> list[tuple]:
        return [(m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z,
                 m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z)
                for m in self.imu]


def tilt_deg(row: dict) -> float:
    return math.degrees(float(row['tilt_rad']))
