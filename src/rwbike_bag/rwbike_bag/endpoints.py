"""What the recorder and the player share with rclpy: QoS between rclpy and the bag's
representation, and message classes by type name (docs/bags.md).
"""

from __future__ import annotations

import importlib

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from rwbike_bag.qos import INFINITE_NS, qos_time


def _enum_by_name(enum, name: str, fallback):
    return enum.__members__.get(name, fallback)


def qos_to_bag(profile: QoSProfile) -> Qos:
    """An rclpy ``QoSProfile`` (e.g. a publisher's, from the graph) as the bag's ``Qos``."""
    return Qos(
        _enum_by_name(QosHistory, profile.history.name, QosHistory.UNKNOWN),
        int(profile.depth),
        _enum_by_name(QosReliability, profile.reliability.name, QosReliability.UNKNOWN),
        _enum_by_name(QosDurability, profile.durability.name, QosDurability.UNKNOWN),
        qos_time(profile.deadline.nanoseconds), qos_time(profile.lifespan.nanoseconds),
        _enum_by_name(QosLiveliness, profile.liveliness.name, QosLiveliness.UNKNOWN),
        qos_time(profile.liveliness_lease_duration.nanoseconds),
        bool(profile.avoid_ros_namespace_conventions))


def _finite_duration(t: QosTime) -> Duration | None:
    ns = t.sec * 1_000_000_000 + t.nsec
    return None if ns <= 0 or ns >= INFINITE_NS else Duration(nanoseconds=ns)


def qos_from_bag(qos: Qos, default_depth: int = 10) -> QoSProfile:
    """The bag's ``Qos`` as an rclpy ``QoSProfile`` to create an endpoint with.

    Keep-all stays keep-all; anything else becomes keep-last with the recorded depth (or
    ``default_depth`` when unknown). Reliability and durability carry over (unknown becomes
    reliable / volatile); finite deadline, lifespan and lease duration carry over.
    """
    if qos.history == QosHistory.KEEP_ALL:
        profile = QoSProfile(history=HistoryPolicy.KEEP_ALL)
    else:
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                             depth=qos.depth if qos.depth > 0 else default_depth)
    profile.reliability = _enum_by_name(ReliabilityPolicy, qos.reliability.name,
                                        ReliabilityPolicy.RELIABLE)
    if profile.reliability in (ReliabilityPolicy.UNKNOWN, ReliabilityPolicy.SYSTEM_DEFAULT):
        profile.reliability = ReliabilityPolicy.RELIABLE
    profile.durability = _enum_by_name(DurabilityPolicy, qos.durability.name,
                                       DurabilityPolicy.VOLATILE)
    if profile.durability in (DurabilityPolicy.UNKNOWN, DurabilityPolicy.SYSTEM_DEFAULT):
        profile.durability = DurabilityPolicy.VOLATILE
    liveliness = _enum_by_name(LivelinessPolicy, qos.liveliness.name, None)
    if liveliness in (LivelinessPolicy.AUTOMATIC, LivelinessPolicy.MANUAL_BY_TOPIC):
        profile.liveliness = liveliness
    for attr in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        duration = _finite_duration(getattr(qos, attr))
        if duration is not None:
            setattr(profile, attr, duration)
    return profile


def message_class(msgtype: str):
    """The Python class of a ROS message type name such as ``'sensor_msgs/msg/Imu'``.

    Raises
    ------
    ValueError
        If the name is malformed or its package is not importable here.
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise ValueError(f'{msgtype!r} is not a message type name like "sensor_msgs/msg/Imu"')
    try:
        module = importlib.import_module(f'{parts[0]}.msg')
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f'message type {msgtype!r} is not installed for Python here') from None
