"""A recorded run as time series (:func:`run_series`), the summaries the analysis takes from
them, and a run given as arrays written as a bag (:func:`write_trajectory_bag`); no rclpy,
the topic names come in a :class:`RunTopics` (docs/bags.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rosbags.interfaces import Qos

from rwbike_bag.cdr import (
    CLOCK,
    DIAGNOSTIC_ARRAY,
    FLOAT64,
    JOINT_STATE,
    StatusSpec,
    clock_cdr,
    diagnostics_cdr,
    float64_cdr,
    joint_state_cdr,
)
from rwbike_bag.errors import BagError
from rwbike_bag.qos import make_qos
from rwbike_bag.reader import BagInfo, bag_info, read_messages, resolve_topic
from rwbike_bag.writer import TopicSpec, write_bag
from rwbike_msgs_py.times import exact_s_to_ns

#: Values of a diagnostics ``fault`` key that mean "no fault".
NO_FAULT_VALUES = frozenset({'', 'none', 'ok', 'false', '0', 'no'})


@dataclass(frozen=True)
class RunTopics:
    """Names a run's analysis needs (the contract's: :mod:`rwbike_bag.run_topics`).

    Topic names may be relative (``'state/true'``, resolved with :func:`resolve_topic`) or
    absolute. ``tilt_joint`` and ``wheel_joint`` are the joint names of the state messages;
    ``diag_key_strategy`` / ``diag_key_fault`` the keys of the controller's diagnostics;
    ``diag_key_released_at`` the key of the plant's diagnostics that holds when it let go of
    the held bike (exact decimal seconds; '' or no key: the start is the first sample).
    """

    true_state: str
    estimate: str
    wheel: str
    voltage: str
    diagnostics: str
    clock: str
    tilt_joint: str
    wheel_joint: str
    diag_key_strategy: str
    diag_key_fault: str
    diag_key_released_at: str = ''


@dataclass(frozen=True)
class DiagnosticEvent:
    """One ``DiagnosticStatus`` of ``/diagnostics``: time (s from the run's start) and content."""

    t_s: float
    name: str
    level: int
    message: str
    values: dict


@dataclass(frozen=True)
class RunSeries:
    """A recorded run as arrays, all on one time axis: seconds since the run's start t_0.

    t_0 is when the plant let go of the held bike (its diagnostics' release time, see
    :class:`RunTopics`), or, in a bag without it (older bags, another plant), the first
    tilt sample. The tilt, wheel speed and voltage series start at t_0 — the held bike
    before it is not part of the run's criteria (``held_s`` says how long the bag has it);
    the diagnostics events are all kept (those before t_0 at negative times).

    Stamped messages (``JointState``, ``DiagnosticArray``) are placed at their header
    stamp. Unstamped ones (the ``Float64`` voltage) at the ``/clock`` time current when
    they were logged if the bag has ``/clock`` (what a node on sim time saw), else at their
    log time.

    Attributes
    ----------
    bag : str
    tilt_topic : str
        Where the tilt came from (``…/state/true`` or ``…/state/estimate``).
    t0_ns : int
        The origin (ns): the release, or the first tilt sample.
    t_tilt_s, tilt_rad : numpy.ndarray
        Tilt θ samples from t_0 on, strictly increasing times (duplicated stamps keep the
        first).
    t_wheel_s, wheel_speed_rad_s : numpy.ndarray
        Wheel speed φ̇ (from the tilt topic, else the encoder topic; empty if neither).
    t_voltage_s, voltage_v : numpy.ndarray
        Motor voltage commands (empty if the bag has none).
    diagnostics : tuple of DiagnosticEvent
        Every status of ``/diagnostics`` in time order.
    duplicate_stamps : int
        Tilt samples dropped because their stamp repeated an earlier one.
    t0_source : str
        ``'release'`` (the plant's diagnostics) or ``'first sample'``.
    first_ns : int
        Stamp of the first tilt sample in the bag (ns), held or not.
    held_s : float
        How much of the held bike the bag has before t_0 (s): ``t0 - first`` (0 without a
        release).
    """

    bag: str
    tilt_topic: str
    t0_ns: int
    t_tilt_s: np.ndarray
    tilt_rad: np.ndarray
    t_wheel_s: np.ndarray
    wheel_speed_rad_s: np.ndarray
    t_voltage_s: np.ndarray
    voltage_v: np.ndarray
    diagnostics: tuple
    duplicate_stamps: int = 0
    t0_source: str = 'first sample'
    first_ns: int = 0
    held_s: float = 0.0


def _stamp_ns(msg) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class _ClockMap:
    """Maps a log time to the ``/clock`` value current at that log time."""

    def __init__(self, log_ns: list[int], clock_ns: list[int]):
        order = np.argsort(np.asarray(log_ns, dtype=np.int64), kind='stable')
        self.log_ns = np.asarray(log_ns, dtype=np.int64)[order]
        self.clock_ns = np.asarray(clock_ns, dtype=np.int64)[order]

    def __call__(self, log_ns: int) -> int:
        if self.log_ns.size == 0:
            return log_ns
        i = int(np.searchsorted(self.log_ns, log_ns, side='right')) - 1
        return int(self.clock_ns[max(i, 0)])


def run_series(path, topics: RunTopics, source: str = 'auto',
               namespace: str | None = None) -> RunSeries:
    """Turn a recorded run into time series for analysis and plots.

    Parameters
    ----------
    path : path-like
        The bag.
    topics : RunTopics
        Topic names, joint names and diagnostics keys.
    source : {'auto', 'true', 'estimate'}
        Tilt from the simulated ground truth, from the controller's estimate, or ``auto``:
        the truth if the bag has it with messages, else the estimate.
    namespace : str, optional
        Namespace of the robot when the bag holds several.

    Returns
    -------
    RunSeries

    Raises
    ------
    BagError
        An invalid bag, no tilt topic with messages, state messages without the tilt
        joint, or a non-finite tilt.
    """
    if source not in ('auto', 'true', 'estimate'):
        raise BagError(f"source must be 'auto', 'true' or 'estimate', got {source!r}")
    info = bag_info(path)

    def find(name):
        return resolve_topic(info, name, namespace, required=False)

    true_t, est_t = find(topics.true_state), find(topics.estimate)
    if source == 'true' or (source == 'auto' and true_t and info.topics[true_t].message_count):
        tilt_topic = true_t
        wanted = topics.true_state
    else:
        tilt_topic = est_t
        wanted = topics.estimate if source == 'estimate' else (
            f'{topics.true_state} or {topics.estimate}')
    if tilt_topic is None:
        raise BagError(f'{info.path} has no topic {wanted!r} to take the tilt from '
                       f'(topics: {sorted(info.topics)})')
    if info.topics[tilt_topic].message_count == 0:
        raise BagError(f'{info.path}: topic {tilt_topic!r} has no messages')
    wheel_t, volt_t = find(topics.wheel), find(topics.voltage)
    diag_t, clock_t = find(topics.diagnostics), find(topics.clock)
    wanted_topics = [t for t in (tilt_topic, wheel_t, volt_t, diag_t, clock_t)
                     if t is not None and info.topics[t].message_count > 0]

    state: list[tuple[int, float, float | None]] = []
    wheel: list[tuple[int, float]] = []
    volt_log: list[tuple[int, float]] = []
    diag_raw: list[tuple[int | None, int, object]] = []
    clock_log: list[int] = []
    clock_val: list[int] = []
    for m in read_messages(info.path, wanted_topics, decode=True, info=info):
        msg = m.message
        if m.topic == tilt_topic:
            names = list(msg.name)
            if topics.tilt_joint not in names:
                raise BagError(f'{info.path}: a message on {tilt_topic!r} has no joint '
                               f'{topics.tilt_joint!r} (joints: {names})')
            i = names.index(topics.tilt_joint)
            tilt = float(msg.position[i])
            if not math.isfinite(tilt):
                raise BagError(f'{info.path}: tilt on {tilt_topic!r} at log time '
                               f'{m.log_time_ns} ns is not finite ({tilt})')
            speed = None
            if topics.wheel_joint in names:
                j = names.index(topics.wheel_joint)
                if j < len(msg.velocity):
                    speed = float(msg.velocity[j])
            state.append((_stamp_ns(msg) or m.log_time_ns, tilt, speed))
        elif m.topic == wheel_t:
            names = list(msg.name)
            if topics.wheel_joint in names:
                j = names.index(topics.wheel_joint)
                if j < len(msg.velocity):
                    wheel.append((_stamp_ns(msg) or m.log_time_ns, float(msg.velocity[j])))
        elif m.topic == volt_t:
            volt_log.append((m.log_time_ns, float(msg.data)))
        elif m.topic == diag_t:
            diag_raw.append((_stamp_ns(msg) or None, m.log_time_ns, msg))
        elif m.topic == clock_t:
            clock_log.append(m.log_time_ns)
            clock_val.append(int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec))

    unstamped = _ClockMap(clock_log, clock_val)
    state.sort(key=lambda s: s[0])
    stamps = np.array([s[0] for s in state], dtype=np.int64)
    keep = np.concatenate(([True], np.diff(stamps) > 0)) if stamps.size else np.zeros(0, bool)
    state = [s for s, k in zip(state, keep) if k]
    first = state[0][0]
    release = _release_ns(diag_raw, topics.diag_key_released_at)
    t0 = first if release is None else release
    state = [s for s in state if s[0] >= t0]
    if not state:
        raise BagError(f'{info.path}: no tilt sample on {tilt_topic!r} at or after the '
                       f'release of the bike at {release} ns')

    def rel(ns) -> np.ndarray:
        return (np.asarray(ns, dtype=np.int64) - t0) / 1e9

    speeds = [(s[0], s[2]) for s in state if s[2] is not None]
    if not speeds:
        speeds = sorted(w for w in wheel if w[0] >= t0)
    volt = sorted(((unstamped(log), v) for log, v in volt_log), key=lambda p: p[0])
    volt = [p for p in volt if p[0] >= t0]
    events = []
    for stamp, log, msg in diag_raw:
        when = stamp if stamp is not None else unstamped(log)
        for status in msg.status:
            events.append(DiagnosticEvent(
                float(rel(when)), str(status.name), int(status.level), str(status.message),
                {str(kv.key): str(kv.value) for kv in status.values}))
    events.sort(key=lambda e: e.t_s)
    return RunSeries(
        bag=str(info.path), tilt_topic=tilt_topic, t0_ns=int(t0),
        t_tilt_s=rel([s[0] for s in state]), tilt_rad=np.array([s[1] for s in state]),
        t_wheel_s=rel([s[0] for s in speeds]),
        wheel_speed_rad_s=np.array([s[1] for s in speeds], dtype=float),
        t_voltage_s=rel([p[0] for p in volt]),
        voltage_v=np.array([p[1] for p in volt], dtype=float),
        diagnostics=tuple(events), duplicate_stamps=int(np.size(keep) - np.count_nonzero(keep)),
        t0_source='first sample' if release is None else 'release', first_ns=int(first),
        held_s=max(0, t0 - first) / 1e9)


def _release_ns(diag_raw, key: str) -> int | None:
    """The first release time (ns) a status of ``/diagnostics`` reports under ``key``."""
    if not key:
        return None
    found = []
    for _, _, msg in diag_raw:
        for status in msg.status:
            for kv in status.values:
                if str(kv.key) == key and str(kv.value).strip():
                    try:
                        found.append(exact_s_to_ns(str(kv.value)))
                    except ValueError:
                        pass   # not a time: not a release
    return min(found) if found else None


def time_at_limit(t_s, voltage_v, voltage_limit_v: float, rel_tol: float = 1e-6) -> float:
    """Time the command spent at the voltage limit (s).

    Each command is held until the next one (zero-order hold); the last is held for the
    median command period. A command is at the limit when ``|V| ≥ (1 − rel_tol)·limit``.

    Raises
    ------
    BagError
        A limit that is not a finite number > 0, or unequal lengths.
    """
    if not (math.isfinite(voltage_limit_v) and voltage_limit_v > 0):
        raise BagError(f'voltage_limit_v must be a finite number > 0, got {voltage_limit_v}')
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(voltage_v, dtype=float)
    if t.shape != v.shape:
        raise BagError(f'times and voltages differ in length: {t.size} and {v.size}')
    if t.size == 0:
        return 0.0
    dt = np.diff(t)
    last = float(np.median(dt)) if dt.size else 0.0
    hold = np.append(dt, last)
    at = np.abs(v) >= (1.0 - rel_tol) * voltage_limit_v
    return float(np.sum(hold[at]))


def strategy_switches(events: Sequence[DiagnosticEvent], key: str) -> list[dict]:
    """Changes of the ``key`` value (the strategy) between consecutive statuses of a name.

    Returns
    -------
    list of dict
        ``{'t_s', 'name', 'from', 'to'}`` per switch, in time order.
    """
    last: dict[str, str] = {}
    switches = []
    for e in events:
        if key not in e.values:
            continue
        value = e.values[key]
        before = last.get(e.name)
        if before is not None and value != before:
            switches.append({'t_s': e.t_s, 'name': e.name, 'from': before, 'to': value})
        last[e.name] = value
    return switches


def fault_events(events: Sequence[DiagnosticEvent], key: str) -> list[dict]:
    """The faults reported under ``key``: each time a status's fault value changes to a
    fault (a value other than :data:`NO_FAULT_VALUES`).

    Returns
    -------
    list of dict
        ``{'t_s', 'name', 'fault', 'level', 'message'}`` per fault, in time order.
    """
    last: dict[str, str] = {}
    faults = []
    for e in events:
        if key not in e.values:
            continue
        value = e.values[key]
        if value.strip().lower() not in NO_FAULT_VALUES and value != last.get(e.name):
            faults.append({'t_s': e.t_s, 'name': e.name, 'fault': value, 'level': e.level,
                           'message': e.message})
        last[e.name] = value
    return faults


def strategies_seen(events: Sequence[DiagnosticEvent], key: str) -> list[str]:
    """The distinct ``key`` values (strategies) in order of first appearance."""
    seen: list[str] = []
    for e in events:
        value = e.values.get(key)
        if value is not None and value not in seen:
            seen.append(value)
    return seen


def write_trajectory_bag(path, topics: RunTopics, t_s, states, t_control_s=None,
                         voltages=None, *, start_time_ns: int = 1_000_000_000,
                         diagnostics: Sequence[tuple[float, Sequence[StatusSpec]]] = (),
                         qos: Qos | None = None, overwrite: bool = False) -> BagInfo:
    """Write a run given as arrays (e.g. an offline closed loop) as a bag on the contract.

    ``state/true`` gets one ``JointState`` per sample (tilt and wheel joints, position and
    velocity), the voltage topic one ``Float64`` per command, ``/diagnostics`` the given
    statuses, and ``/clock`` a tick at every state sample; all log times equal the sample
    times (as recorded on sim time). Topic names are taken from ``topics`` (relative names
    are placed in the root namespace).

    Parameters
    ----------
    path : path-like
        Bag directory to create.
    topics : RunTopics
    t_s : array_like, shape (M,)
        Sample times from the start of the run (s), ≥ 0.
    states : array_like, shape (M, 4)
        ``[tilt, tilt_rate, wheel_angle, wheel_speed]`` (rad, rad/s).
    t_control_s, voltages : array_like, shape (K,), optional
        Command times (s) and voltages (V).
    start_time_ns : int
        Time of ``t = 0`` (ns); 1 s by default, as the lockstep plant starts.
    diagnostics : sequence of (t_s, statuses)
        Diagnostic arrays to write.
    qos : Qos, optional
        Offered profile recorded for every topic (reliable, volatile, depth 10 if omitted).
    overwrite : bool

    Returns
    -------
    BagInfo
    """
    def absolute(name):
        return name if name.startswith('/') else '/' + name

    t = np.asarray(t_s, dtype=float).reshape(-1)
    x = np.asarray(states, dtype=float)
    if x.ndim != 2 or x.shape != (t.size, 4):
        raise BagError(f'states must have shape ({t.size}, 4) to match t_s, got {x.shape}')
    if t.size and (not np.all(np.isfinite(t)) or t.min() < 0):
        raise BagError('t_s must be finite and >= 0')
    tc = np.zeros(0) if t_control_s is None else np.asarray(t_control_s, dtype=float)
    vc = np.zeros(0) if voltages is None else np.asarray(voltages, dtype=float)
    if tc.shape != vc.shape:
        raise BagError(f't_control_s and voltages differ in length: {tc.size} and {vc.size}')
    profile = (qos or make_qos(),)
    names = {'state': absolute(topics.true_state), 'volt': absolute(topics.voltage),
             'diag': absolute(topics.diagnostics), 'clock': absolute(topics.clock)}
    specs = [TopicSpec(names['state'], JOINT_STATE, profile),
             TopicSpec(names['clock'], CLOCK, profile)]
    if vc.size:
        specs.append(TopicSpec(names['volt'], FLOAT64, profile))
    if diagnostics:
        specs.append(TopicSpec(names['diag'], DIAGNOSTIC_ARRAY, profile))

    def ns(seconds):
        return start_time_ns + int(round(float(seconds) * 1e9))

    records: list[tuple[int, int, str, bytes]] = []  # (time, order, topic, data)
    joints = (topics.tilt_joint, topics.wheel_joint)
    for i in range(t.size):
        stamp = ns(t[i])
        records.append((stamp, 0, names['state'],
                        joint_state_cdr(stamp, joints, (x[i, 0], x[i, 2]), (x[i, 1], x[i, 3]))))
        records.append((stamp, 1, names['clock'], clock_cdr(stamp)))
    for k in range(vc.size):
        records.append((ns(tc[k]), 2, names['volt'], float64_cdr(vc[k])))
    for when, statuses in diagnostics:
        records.append((ns(when), 3, names['diag'], diagnostics_cdr(ns(when), statuses)))
    records.sort(key=lambda r: (r[0], r[1]))
    return write_bag(path, specs, ((topic, stamp, data) for stamp, _, topic, data in records),
                     overwrite=overwrite)

