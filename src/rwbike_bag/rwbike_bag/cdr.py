"""ROS 2 Jazzy message types without rclpy: definitions, type hashes and CDR builders.

The builders make the messages of offline bags (tests, benchmarks, offline runs) with
rosbags' type store; see docs/bags.md.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from rwbike_bag.errors import BagError

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'
CLOCK = 'rosgraph_msgs/msg/Clock'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
IMU = 'sensor_msgs/msg/Imu'


@functools.lru_cache(maxsize=1)
def jazzy_typestore() -> Typestore:
    """The ROS 2 Jazzy message definitions as a rosbags type store (built once)."""
    return get_typestore(Stores.ROS2_JAZZY)


def message_definition(msgtype: str) -> tuple[str, str]:
    """The ``ros2msg`` definition and the RIHS01 type hash of a ROS 2 Jazzy message type.

    Parameters
    ----------
    msgtype : str
        Type name such as ``'sensor_msgs/msg/Imu'``.

    Returns
    -------
    (str, str)
        The concatenated ``.msg`` text (with its dependencies, as rosbag2 writes it in MCAP
        schemas) and the ``RIHS01_…`` hash that rclpy reports for the type.

    Raises
    ------
    BagError
        If the type is not a ROS 2 Jazzy message type.
    """
    store = jazzy_typestore()
    if msgtype not in store.fielddefs:
        raise BagError(f'message type {msgtype!r} is not defined in ROS 2 Jazzy '
                       f'(expected a name like "sensor_msgs/msg/Imu")')
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
    return msgdef, store.hash_rihs01(msgtype)


def check_time_ns(value, what: str) -> int:
    """``value`` as integer nanoseconds ≥ 0; :class:`BagError` naming ``what`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise BagError(f'{what} must be integer nanoseconds, got {value!r}')
    if value < 0:
        raise BagError(f'{what} must be >= 0 ns, got {value}')
    return int(value)


def to_cdr(msgtype: str, message) -> bytes:
    """CDR bytes of ``message`` (a :func:`jazzy_typestore` message); bytes pass through."""
    if isinstance(message, (bytes, bytearray, memoryview)):
        return bytes(message)
    return bytes(jazzy_typestore().serialize_cdr(message, msgtype))


def _time(t_ns: int):
    t_ns = check_time_ns(t_ns, 'stamp')
    return jazzy_typestore().types['builtin_interfaces/msg/Time'](
        sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def _header(stamp_ns: int, frame_id: str = ''):
    return jazzy_typestore().types['std_msgs/msg/Header'](stamp=_time(stamp_ns),
                                                          frame_id=frame_id)


def joint_state_cdr(stamp_ns: int, names: Sequence[str], position: Sequence[float],
                    velocity: Sequence[float], frame_id: str = '') -> bytes:
    """A ``sensor_msgs/JointState`` (stamp in ns, rad and rad/s) as CDR bytes."""
    if not len(names) == len(position) == len(velocity):
        raise BagError(f'joint state needs as many positions and velocities as names, got '
                       f'{len(names)}, {len(position)}, {len(velocity)}')
    msg = jazzy_typestore().types[JOINT_STATE](
        header=_header(stamp_ns, frame_id), name=[str(n) for n in names],
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64), effort=np.zeros(0, dtype=np.float64))
    return to_cdr(JOINT_STATE, msg)


def float64_cdr(value: float) -> bytes:
    """A ``std_msgs/Float64`` as CDR bytes."""
    return to_cdr(FLOAT64, jazzy_typestore().types[FLOAT64](data=float(value)))


def clock_cdr(t_ns: int) -> bytes:
    """A ``rosgraph_msgs/Clock`` (time in ns) as CDR bytes."""
    return to_cdr(CLOCK, jazzy_typestore().types[CLOCK](clock=_time(t_ns)))


@dataclass(frozen=True)
class StatusSpec:
    """One ``diagnostic_msgs/DiagnosticStatus`` for :func:`diagnostics_cdr`."""

    name: str
    level: int = 0
    message: str = ''
    hardware_id: str = ''
    values: Mapping[str, str] = field(default_factory=dict)


def diagnostics_cdr(stamp_ns: int, statuses: Sequence[StatusSpec]) -> bytes:
    """A ``diagnostic_msgs/DiagnosticArray`` as CDR bytes."""
    types = jazzy_typestore().types
    status_cls = types['diagnostic_msgs/msg/DiagnosticStatus']
    kv_cls = types['diagnostic_msgs/msg/KeyValue']
    status = [status_cls(level=int(s.level), name=s.name, message=s.message,
                         hardware_id=s.hardware_id,
                         values=[kv_cls(key=str(k), value=str(v)) for k, v in s.values.items()])
              for s in statuses]
    return to_cdr(DIAGNOSTIC_ARRAY, types[DIAGNOSTIC_ARRAY](header=_header(stamp_ns),
                                                           status=status))


def imu_cdr(stamp_ns: int, orientation_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
            angular_velocity: Sequence[float] = (0.0, 0.0, 0.0),
            linear_acceleration: Sequence[float] = (0.0, 0.0, 9.81),
            frame_id: str = 'imu_link') -> bytes:
    """A ``sensor_msgs/Imu`` as CDR bytes (covariances zero)."""
    types = jazzy_typestore().types
    quat = types['geometry_msgs/msg/Quaternion'](*[float(v) for v in orientation_xyzw])
    vec = types['geometry_msgs/msg/Vector3']
    msg = types[IMU](header=_header(stamp_ns, frame_id), orientation=quat,
                     orientation_covariance=np.zeros(9),
                     angular_velocity=vec(*[float(v) for v in angular_velocity]),
                     angular_velocity_covariance=np.zeros(9),
                     linear_acceleration=vec(*[float(v) for v in linear_acceleration]),
                     linear_acceleration_covariance=np.zeros(9))
    return to_cdr(IMU, msg)
