"""The control period of the loop, defined once, without ROS (part of the contract).

The plant's and the controller's parameter ``control_period_s`` (δ, the paper's sampling
time: one command per period) take their name, default and range from here; so do the
strategies' design default, the offline loops, the study and the reproduction. The
lockstep plant checks the controller's value before the first period
(``docs/architecture.md``, "Lockstep protocol"). :mod:`rwbike_msgs_py.contract` re-exports
these names; the ROS-free cores (the strategies, the supervisor) import them from here, so
that they do not import rclpy.
"""

from __future__ import annotations

#: Name of the parameter, the same on the plant and on the controller.
CONTROL_PERIOD_PARAM = 'control_period_s'
#: The paper's sampling time δ (s): the default of both nodes and of every offline loop.
CONTROL_PERIOD_S = 0.01
#: The allowed values (s): ``(low, high]``.
CONTROL_PERIOD_RANGE_S = (0.0, 1.0)
