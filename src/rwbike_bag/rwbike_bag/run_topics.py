"""The interface contract's names for a run's analysis, defined once:
:data:`CONTRACT_RUN_TOPICS` (docs/bags.md).
"""

from __future__ import annotations

from rwbike_bag.series import RunTopics
from rwbike_msgs_py import contract

#: Topics, joints and diagnostics keys of :mod:`rwbike_msgs_py.contract`, for
#: :func:`rwbike_bag.series.run_series` and everything that analyses a run's bag.
CONTRACT_RUN_TOPICS = RunTopics(
    true_state=contract.TRUE_STATE_TOPIC, estimate=contract.ESTIMATE_TOPIC,
    wheel=contract.WHEEL_TOPIC, voltage=contract.VOLTAGE_TOPIC,
    diagnostics=contract.DIAGNOSTICS_TOPIC, clock=contract.CLOCK_TOPIC,
    tilt_joint=contract.TILT_JOINT, wheel_joint=contract.WHEEL_JOINT,
    diag_key_strategy=contract.DIAG_KEY_STRATEGY, diag_key_fault=contract.DIAG_KEY_FAULT,
    diag_key_released_at=contract.DIAG_KEY_RELEASED_AT)
