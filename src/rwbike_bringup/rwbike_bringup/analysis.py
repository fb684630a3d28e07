"""The analysis of a recorded run: the paper's criteria and a summary, from its bag.

What ``rwbike analyze`` prints, the study tabulates (:mod:`rwbike_bringup.study`) and the
bench times (``make bench``, section ``bags``). Reads the bag directly (no ROS graph): the
tilt from ``state/true`` (or ``state/estimate``), the wheel speed, the motor voltage
commands and ``/diagnostics`` (:func:`rwbike_msgs_py.bag.run_series`). The run starts at
t_0, when the plant let go of the held bike (the release in its ``/diagnostics``; in a bag
without one, the first tilt sample): the tilt criteria are
:func:`rwbike_control.criteria.evaluate` on the time axis "seconds since t_0", the held bike
before it is left out; besides them: the largest ``|V|``, the time at the voltage limit,
the strategy switches and the faults the controller reported. ``docs/reproduction.md``
says how the criteria are read.
"""

from __future__ import annotations

from rwbike_control.criteria import DEFAULT_WINDOW_S, evaluate
from rwbike_control.strategies.base import PAPER_VOLTAGE_LIMIT_V
from rwbike_msgs_py import bag, contract

#: Where the tilt may come from (``rwbike analyze --source``).
SOURCES = ('auto', 'true', 'estimate')


def contract_run_topics() -> bag.RunTopics:
    """The interface contract's topic, joint and diagnostics-key names for the analysis."""
    return bag.RunTopics(
        true_state=contract.TRUE_STATE_TOPIC, estimate=contract.ESTIMATE_TOPIC,
        wheel=contract.WHEEL_TOPIC, voltage=contract.VOLTAGE_TOPIC,
        diagnostics=contract.DIAGNOSTICS_TOPIC, clock=contract.CLOCK_TOPIC,
        tilt_joint=contract.TILT_JOINT, wheel_joint=contract.WHEEL_JOINT,
        diag_key_strategy=contract.DIAG_KEY_STRATEGY, diag_key_fault=contract.DIAG_KEY_FAULT,
        diag_key_released_at=contract.DIAG_KEY_RELEASED_AT)


def analyze_series(series: bag.RunSeries, window_s: float = DEFAULT_WINDOW_S,
                   voltage_limit_v: float = PAPER_VOLTAGE_LIMIT_V,
                   topics: bag.RunTopics | None = None) -> dict:
    """The analysis report of one run's series.

    Parameters
    ----------
    series : rwbike_msgs_py.bag.RunSeries
    window_s : float
        Window of the MAE (s).
    voltage_limit_v : float
        The limit for "time at the voltage limit" (V).
    topics : RunTopics, optional
        For the diagnostics keys; the contract's by default.

    Returns
    -------
    dict
        ``criteria`` (mae_rad, max_overshoot_rad, settling_time_s), ``voltage`` (max_abs_v,
        time_at_limit_s, ... or None without commands), ``strategies``,
        ``strategy_switches``, ``faults`` (from t_0 on: what the controller reported while
        the bike was held is not the run's), what the series were taken from, and where
        t_0 came from (``t0_source``: 'release' or 'first sample', ``t0_s``, ``held_s``).

    Raises
    ------
    ValueError
        From the criteria (e.g. no tilt sample inside the window), naming the bag.
    """
    topics = topics or contract_run_topics()
    try:
        criteria = evaluate(series.t_tilt_s, series.tilt_rad, window_s=window_s)
    except ValueError as exc:
        raise ValueError(f'{series.bag}: cannot compute the criteria of the tilt on '
                         f'{series.tilt_topic}: {exc}') from None
    voltage = None
    if series.voltage_v.size:
        voltage = {
            'samples': int(series.voltage_v.size),
            'max_abs_v': float(max(abs(series.voltage_v.min()), abs(series.voltage_v.max()))),
            'limit_v': float(voltage_limit_v),
            'time_at_limit_s': bag.time_at_limit(series.t_voltage_s, series.voltage_v,
                                                 voltage_limit_v),
        }
    # The run's strategies, switches and faults are those from t_0 on (before it the bike
    # was held: the filter calibrating, the controller not yet armed); the events before
    # t_0 still set what each status said when the run started.
    events = series.diagnostics
    at_t0 = {e.name: e for e in events if e.t_s < 0.0}          # each status's last before
    from_t0 = list(at_t0.values()) + [e for e in events if e.t_s >= 0.0]
    return {
        'bag': series.bag,
        'tilt_topic': series.tilt_topic,
        'samples': int(series.t_tilt_s.size),
        't0_source': series.t0_source,
        't0_s': series.t0_ns / 1e9,
        'held_s': series.held_s,
        'duration_s': float(series.t_tilt_s[-1]),
        'initial_tilt_rad': float(series.tilt_rad[0]),
        'window_s': float(window_s),
        'criteria': criteria.as_dict(),
        'voltage': voltage,
        'wheel_speed_max_abs_rad_s': (float(abs(series.wheel_speed_rad_s).max())
                                      if series.wheel_speed_rad_s.size else None),
        'diagnostics_statuses': len(events),
        'strategies': bag.strategies_seen(from_t0, topics.diag_key_strategy),
        'strategy_switches': [s for s in bag.strategy_switches(events, topics.diag_key_strategy)
                              if s['t_s'] >= 0.0],
        'faults': [f for f in bag.fault_events(events, topics.diag_key_fault)
                   if f['t_s'] >= 0.0],
        'duplicate_stamps': series.duplicate_stamps,
    }


def analyze_bag(path, source: str = 'auto', window_s: float = DEFAULT_WINDOW_S,
                voltage_limit_v: float = PAPER_VOLTAGE_LIMIT_V,
                namespace: str | None = None) -> tuple[dict, bag.RunSeries]:
    """Read a bag and analyse it: ``(report, series)`` (see :func:`analyze_series`)."""
    topics = contract_run_topics()
    series = bag.run_series(path, topics, source=source, namespace=namespace)
    return analyze_series(series, window_s, voltage_limit_v, topics), series
