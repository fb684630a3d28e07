"""QoS profiles as a bag records them (rosbags ``Qos``), and the profiles a recorder and a
player choose from the offered ones, without rclpy (docs/bags.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import yaml
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from rwbike_bag.errors import BagError

#: ``offered_qos_profiles`` durations that mean "infinite" (rmw's RMW_DURATION_INFINITE).
INFINITE_NS = 2**63 - 1


def qos_time(ns: int) -> QosTime:
    """A duration in ns as the bag's ``QosTime`` (sec, nsec)."""
    ns = int(ns)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def make_qos(reliability: str = 'reliable', durability: str = 'volatile', depth: int = 10,
             history: str = 'keep_last', liveliness: str = 'automatic') -> Qos:
    """A QoS profile in the representation the bag metadata uses (rosbags ``Qos``).

    Names are rosbag2's (``'reliable'``, ``'best_effort'``, ``'transient_local'``,
    ``'volatile'``, ``'keep_last'``, ``'keep_all'``, ...); deadline, lifespan and lease
    duration are infinite.

    Raises
    ------
    BagError
        For a name that is not a policy of that kind.
    """
    def policy(enum, name, what):
        try:
            return enum.__members__[str(name).upper()]
        except KeyError:
            allowed = ', '.join(m.lower() for m in enum.__members__)
            raise BagError(f'{what} must be one of {allowed}; got {name!r}') from None

    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 0:
        raise BagError(f'QoS depth must be an integer >= 0, got {depth!r}')
    infinite = qos_time(INFINITE_NS)
    return Qos(policy(QosHistory, history, 'history'), int(depth),
               policy(QosReliability, reliability, 'reliability'),
               policy(QosDurability, durability, 'durability'),
               infinite, infinite, policy(QosLiveliness, liveliness, 'liveliness'),
               infinite, False)


def qos_to_dict(qos: Qos) -> dict:
    """One profile as rosbag2 v9 writes it in ``offered_qos_profiles`` (policy names)."""
    return {
        'history': qos.history.name.lower(),
        'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': {'sec': qos.deadline.sec, 'nsec': qos.deadline.nsec},
        'lifespan': {'sec': qos.lifespan.sec, 'nsec': qos.lifespan.nsec},
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': {'sec': qos.liveliness_lease_duration.sec,
                                      'nsec': qos.liveliness_lease_duration.nsec},
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def qos_yaml(profiles: Sequence[Qos]) -> str:
    """The MCAP channel metadata value: the v9 profile list as a YAML string."""
    if not profiles:
        return ''
    return yaml.safe_dump([qos_to_dict(q) for q in profiles], sort_keys=False).strip()


def qos_list_from_yaml(text: str) -> list:
    """The profile list of an MCAP channel's ``offered_qos_profiles`` (``[]`` if unreadable)."""
    if not text:
        return []
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


def subscription_qos(offered: Sequence[Qos], depth: int = 1000) -> Qos:
    """The QoS a recorder subscribes with so that it matches every offered profile.

    Reliable only if every publisher is reliable (a reliable subscription does not match a
    best-effort publisher); transient-local only if every publisher is (it does not match a
    volatile one). History keep-last with ``depth``, large so that a busy recorder queues
    rather than drops.

    Parameters
    ----------
    offered : sequence of Qos
        The publishers' profiles (empty: no publisher known yet).
    depth : int
        History depth of the subscription, ≥ 1.
    """
    if depth < 1:
        raise BagError(f'subscription depth must be >= 1, got {depth}')
    reliable = bool(offered) and all(q.reliability == QosReliability.RELIABLE for q in offered)
    transient = bool(offered) and all(
        q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return make_qos('reliable' if reliable else 'best_effort',
                    'transient_local' if transient else 'volatile', depth)


def playback_qos(offered: Sequence[Qos], default_depth: int = 10) -> Qos:
    """The QoS a player publishes a topic with, from the profiles recorded for it.

    Reliable if any recorded publisher was reliable (a reliable publisher also serves
    best-effort subscribers), best effort only when all were; transient-local likewise.
    The depth is the largest recorded keep-last depth, or ``default_depth`` when none is
    known (history ``unknown`` or no profile recorded).
    """
    reliable = not offered or any(q.reliability == QosReliability.RELIABLE for q in offered)
    transient = any(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    depths = [q.depth for q in offered if q.history == QosHistory.KEEP_LAST and q.depth > 0]
    return make_qos('reliable' if reliable else 'best_effort',
                    'transient_local' if transient else 'volatile',
                    max(depths) if depths else default_depth)
