"""Conversions between rwbike's ROS messages and plain numbers / numpy arrays.

Every node converts through these functions, so a field's meaning (which joint is where,
which axis is the tilt, which unit) is decided once. Readers raise ``ValueError`` with a
message naming the bad field; they never return a non-finite number.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64

from rwbike_msgs_py.contract import BASE_FRAME, IMU_FRAME, STATE_JOINTS, TILT_JOINT, WHEEL_JOINT
from rwbike_msgs_py.times import exact_s, exact_s_to_ns  # noqa: F401 (part of this API)

# --- time -----------------------------------------------------------------------------------

def stamp_to_s(stamp: Time) -> float:
    """``builtin_interfaces/Time`` to seconds (float)."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(t_ns: int) -> Time:
    """Integer nanoseconds (≥ 0) to ``builtin_interfaces/Time``."""
    t_ns = int(t_ns)
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def s_to_ns(t_s: float) -> int:
    """Seconds to integer nanoseconds, rounded to the nearest nanosecond."""
    return int(round(t_s * 1e9))


class NonFiniteError(ValueError):
    """A message could not be converted because a value in it is NaN or infinite."""


def _finite(values, what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise NonFiniteError(f'{what} is not finite: {list(values)}')


# --- full state: state/true and state/estimate -----------------------------------------------

def state_to_joint_state(x, stamp_ns: int, frame_id: str = '') -> JointState:
    """State ``[tilt, tilt_rate, wheel_angle, wheel_speed]`` to ``sensor_msgs/JointState``.

    The message has the joints ``(tilt_joint, reaction_wheel_joint)``: position ``[θ, φ]``,
    velocity ``[θ̇, φ̇]`` (rad, rad/s).
    """
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(STATE_JOINTS)
    msg.position = [float(x[0]), float(x[2])]
    msg.velocity = [float(x[1]), float(x[3])]
    return msg


def joint_state_to_state(msg: JointState) -> np.ndarray:
    """``sensor_msgs/JointState`` with the tilt and wheel joints to the state array.

    Raises
    ------
    ValueError
        If a joint is missing, the arrays are short, or a value is not finite.
    """
    names = list(msg.name)
    try:
        i_tilt, i_wheel = names.index(TILT_JOINT), names.index(WHEEL_JOINT)
    except ValueError:
        raise ValueError(f'joint state must name {list(STATE_JOINTS)}, got {names}') from None
    if len(msg.position) < len(names) or len(msg.velocity) < len(names):
        raise ValueError(f'joint state has {len(names)} names but {len(msg.position)} '
                         f'positions and {len(msg.velocity)} velocities')
    x = np.array([msg.position[i_tilt], msg.velocity[i_tilt],
                  msg.position[i_wheel], msg.velocity[i_wheel]], dtype=float)
    _finite(x, 'state')
    return x


# --- wheel encoder: wheel/joint_states -------------------------------------------------------

def wheel_to_joint_state(angle: float, speed: float, stamp_ns: int) -> JointState:
    """Wheel angle φ (rad) and speed φ̇ (rad/s) to the encoder's ``JointState``."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [WHEEL_JOINT]
    msg.position = [float(angle)]
    msg.velocity = [float(speed)]
    return msg


def joint_state_to_wheel(msg: JointState) -> tuple[float, float]:
    """The encoder's ``JointState`` to ``(wheel_angle, wheel_speed)``; ValueError if bad."""
    names = list(msg.name)
    if WHEEL_JOINT not in names:
        raise ValueError(f'joint state must name {WHEEL_JOINT!r}, got {names}')
    i = names.index(WHEEL_JOINT)
    if len(msg.position) <= i or len(msg.velocity) <= i:
        raise ValueError(f'joint state lacks position/velocity for {WHEEL_JOINT!r}')
    angle, speed = float(msg.position[i]), float(msg.velocity[i])
    _finite((angle, speed), 'wheel joint state')
    return angle, speed


# --- IMU: imu/data_raw and imu/data ----------------------------------------------------------

def raw_imu(accel, gyro, stamp_ns: int, frame_id: str = IMU_FRAME,
            accel_variance: float = 0.0, gyro_variance: float = 0.0) -> Imu:
    """Accelerometer (m/s²) and gyro (rad/s) vectors in the IMU frame to ``imu/data_raw``.

    The orientation is unknown: ``orientation_covariance[0] = -1`` (REP-145).
    """
    msg = Imu()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.orientation_covariance[0] = -1.0
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (
        float(accel[0]), float(accel[1]), float(accel[2]))
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (
        float(gyro[0]), float(gyro[1]), float(gyro[2]))
    for i in (0, 4, 8):
        msg.linear_acceleration_covariance[i] = accel_variance
        msg.angular_velocity_covariance[i] = gyro_variance
    return msg


def imu_vectors(msg: Imu) -> tuple[np.ndarray, np.ndarray]:
    """``sensor_msgs/Imu`` to ``(accel, gyro)`` arrays of shape (3,); ValueError if not finite."""
    a = msg.linear_acceleration
    w = msg.angular_velocity
    accel = np.array([a.x, a.y, a.z], dtype=float)
    gyro = np.array([w.x, w.y, w.z], dtype=float)
    _finite(accel, 'linear_acceleration')
    _finite(gyro, 'angular_velocity')
    return accel, gyro


#: ``orientation_covariance[0]`` of an ``imu/data`` estimate that is *not yet valid* (the
#: filter is still calibrating): the estimate is published, so that a reader sees the
#: filter run, but must not be used to act on. A valid estimate has a variance in
#: ``[0, CALIBRATING_ROLL_VARIANCE_RAD2)``; -1 (REP-145) means no orientation at all.
CALIBRATING_ROLL_VARIANCE_RAD2 = 1.0


def roll_imu(roll: float, roll_rate: float, stamp_ns: int, frame_id: str = IMU_FRAME,
             roll_variance: float = 0.0, valid: bool = True) -> Imu:
    """Filtered tilt (roll θ, rad) and its rate (rad/s) to ``imu/data``.

    The orientation is the rotation by ``roll`` about x; the angular velocity is
    ``(roll_rate, 0, 0)``; the linear acceleration is marked unknown (covariance[0] = -1).
    ``orientation_covariance[0]`` is ``roll_variance`` (rad², below
    :data:`CALIBRATING_ROLL_VARIANCE_RAD2`), or that constant when ``valid`` is False.

    Raises
    ------
    ValueError
        If a valid estimate's ``roll_variance`` is not in ``[0, CALIBRATING_ROLL_VARIANCE_RAD2)``
        (it would read as "not yet valid", or as no orientation).
    """
    if valid and not 0.0 <= roll_variance < CALIBRATING_ROLL_VARIANCE_RAD2:
        raise ValueError(f'roll_variance must be in [0, {CALIBRATING_ROLL_VARIANCE_RAD2:g}) '
                         f'rad^2 for a valid estimate, got {roll_variance!r}')
    msg = Imu()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    half = 0.5 * float(roll)
    msg.orientation.w = math.cos(half)
    msg.orientation.x = math.sin(half)
    msg.orientation.y = 0.0
    msg.orientation.z = 0.0
    msg.orientation_covariance[0] = (float(roll_variance) if valid
                                     else CALIBRATING_ROLL_VARIANCE_RAD2)
    msg.angular_velocity.x = float(roll_rate)
    msg.linear_acceleration_covariance[0] = -1.0
    return msg


def imu_estimate_valid(msg: Imu) -> bool:
    """Whether an ``imu/data`` estimate may be acted on: not flagged "not yet valid".

    False while the filter calibrates (``orientation_covariance[0] >=``
    :data:`CALIBRATING_ROLL_VARIANCE_RAD2`, see :func:`roll_imu`); a message without an
    orientation (covariance -1) is refused by :func:`imu_roll` instead.
    """
    return float(msg.orientation_covariance[0]) < CALIBRATING_ROLL_VARIANCE_RAD2


def imu_roll(msg: Imu) -> tuple[float, float]:
    """``imu/data`` to ``(roll, roll_rate)`` (rad, rad/s); ValueError if not usable.

    The roll is the rotation about x of the orientation quaternion (ZYX Euler roll).
    """
    q = msg.orientation
    quat = (q.w, q.x, q.y, q.z)
    _finite(quat, 'orientation')
    if msg.orientation_covariance[0] < 0:
        raise ValueError('imu message has no orientation (orientation_covariance[0] < 0)')
    norm = math.sqrt(sum(c * c for c in quat))
    if not 0.5 < norm < 1.5:
        raise ValueError(f'orientation quaternion is not a unit quaternion (norm {norm:.3g})')
    w, x, y, z = (c / norm for c in quat)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    rate = float(msg.angular_velocity.x)
    _finite((rate,), 'angular_velocity.x')
    return roll, rate


# --- motor command -------------------------------------------------------------------------------

def voltage_msg(voltage: float) -> Float64:
    """Motor voltage (V) to ``std_msgs/Float64``."""
    return Float64(data=float(voltage))


def voltage_from_msg(msg: Float64) -> float:
    """``std_msgs/Float64`` to a finite voltage (V); ValueError if not finite."""
    v = float(msg.data)
    _finite((v,), 'voltage command')
    return v


# --- disturbance: disturbance/push --------------------------------------------------------------

def push_msg(torque_nm: float, start_ns: int = 0, frame_id: str = BASE_FRAME) -> WrenchStamped:
    """A push on the simulated bike: ``torque.x`` = torque about the ground line (N m).

    Positive torque acts in the direction of positive tilt. ``header.stamp`` is when the
    push starts: 0 (the default) means "as soon as the plant receives it"; a stamp in the
    future schedules it (lockstep runs can push at an exact simulated time). How long it
    lasts is the plant's ``push_duration_s`` parameter. Forces and the other torques are 0.
    """
    msg = WrenchStamped()
    msg.header.stamp = ns_to_stamp(start_ns)
    msg.header.frame_id = frame_id
    msg.wrench.torque.x = float(torque_nm)
    return msg


def push_from_msg(msg: WrenchStamped) -> tuple[float, int | None]:
    """``disturbance/push`` to ``(torque_nm, start_ns)``; ``start_ns`` is None for "now".

    Raises
    ------
    ValueError
        If ``torque.x`` is not finite.
    """
    torque = float(msg.wrench.torque.x)
    _finite((torque,), 'push torque.x')
    start = stamp_to_ns(msg.header.stamp)
    return torque, (start if start > 0 else None)


# --- simulation time: /clock ----------------------------------------------------------------

def clock_msg(t_ns: int) -> Clock:
    """Integer nanoseconds to ``rosgraph_msgs/Clock``."""
    return Clock(clock=ns_to_stamp(t_ns))


# --- diagnostics ---------------------------------------------------------------------------------

LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR, 'STALE': DiagnosticStatus.STALE}


def diagnostic_status(name: str, hardware_id: str, level: str, message: str,
                      values: Mapping[str, object]) -> DiagnosticStatus:
    """Build a ``diagnostic_msgs/DiagnosticStatus``; ``level`` is OK, WARN, ERROR or STALE."""
    status = DiagnosticStatus()
    status.level = LEVELS[level]
    status.name = name
    status.hardware_id = hardware_id
    status.message = message
    status.values = [KeyValue(key=str(k), value=_format_value(v)) for k, v in values.items()]
    return status


def _format_value(v) -> str:
    if isinstance(v, float):
        return f'{v:.6g}'
    return str(v)


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of a ``DiagnosticStatus`` as a dict."""
    return {kv.key: kv.value for kv in status.values}
