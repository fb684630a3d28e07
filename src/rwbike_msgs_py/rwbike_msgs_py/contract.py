"""The rwbike interface contract: topic names, QoS profiles, frames, joints, control period.

Every node takes its names and QoS from here and nowhere else. All topic names are relative
(no leading slash) except the two that ROS 2 defines as global (``/clock`` and
``/diagnostics``), so ``--ros-args -r __ns:=/bike1`` or a remap moves a whole robot.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# The control period δ shared by plant and controller (defined without ROS, for the cores).
from rwbike_msgs_py.timing import (  # noqa: F401 (part of the contract)
    CONTROL_PERIOD_PARAM,
    CONTROL_PERIOD_RANGE_S,
    CONTROL_PERIOD_S,
)

# Topics (see docs/nodes.md and DESIGN.md's table).
IMU_RAW_TOPIC = 'imu/data_raw'          # sensor_msgs/Imu, plant/driver -> filter
IMU_TOPIC = 'imu/data'                  # sensor_msgs/Imu, filter -> controller
WHEEL_TOPIC = 'wheel/joint_states'      # sensor_msgs/JointState, plant/driver -> controller
VOLTAGE_TOPIC = 'motor/voltage_cmd'     # std_msgs/Float64, controller -> plant/driver
TRUE_STATE_TOPIC = 'state/true'         # sensor_msgs/JointState, simulated plant
ESTIMATE_TOPIC = 'state/estimate'       # sensor_msgs/JointState, controller
DISTURBANCE_TOPIC = 'disturbance/push'  # geometry_msgs/WrenchStamped, -> simulated plant
DIAGNOSTICS_TOPIC = '/diagnostics'      # diagnostic_msgs/DiagnosticArray, every node
CLOCK_TOPIC = '/clock'                  # rosgraph_msgs/Clock, simulated plant in lockstep
#: std_msgs/Bool, controller -> plant/driver: True while the controller is acting (armed,
#: every required input fresh and valid, a command published every tick), False otherwise;
#: published on every change and False at start (latched: :data:`READY_QOS`). The plant
#: (and a hardware driver) holds the bike until it has seen True and a command after it.
CONTROLLER_READY_TOPIC = 'controller/ready'
#: rcl_interfaces/ParameterEvent, every node (ROS 2's own): each node's parameters when it
#: declares them, and every change; a bag that has it knows how its nodes were set.
PARAMETER_EVENTS_TOPIC = '/parameter_events'

# Frames and joints (REP-103: x forward, y left, z up; the tilt is the roll about x).
BASE_FRAME = 'base_link'
IMU_FRAME = 'imu_link'
WHEEL_JOINT = 'reaction_wheel_joint'
#: Names of the two joints in ``state/true`` and ``state/estimate``: the frame's roll about
#: the ground line (position = tilt θ) and the wheel relative to the frame (position = φ).
TILT_JOINT = 'tilt_joint'
STATE_JOINTS = (TILT_JOINT, WHEEL_JOINT)

# Keys of the controller's DiagnosticStatus values that the bag analysis reads
# (`rwbike analyze`): the active strategy ('lqr', 'lmpc', 'nmpc') and the current fault(s),
# '' (or 'none') when there is none.
DIAG_KEY_STRATEGY = 'strategy'
DIAG_KEY_FAULT = 'fault'


def diag_key_publishers(topic: str) -> str:
    """Key of a node's DiagnosticStatus value that counts the publishers its subscription
    to ``topic`` is matched with (the reader's side of discovery: what it can receive from),
    ``'publishers:<topic>'``."""
    return f'publishers:{topic}'


#: Key of the plant's DiagnosticStatus value that says when it let go of the held bike
#: (exact decimal seconds on the plant's clock, ``convert.exact_s``; '' while it holds): the
#: bag analysis takes it as t_0. A status is published at that instant, stamped with it.
DIAG_KEY_RELEASED_AT = 'released_at_s'

# Node names used by the executables (the defaults; a user may rename them).
PLANT_NODE = 'plant'
FILTER_NODE = 'imu_filter'
CONTROLLER_NODE = 'controller'
DRIVER_NODE = 'driver'
RECORDER_NODE = 'rwbike_recorder'
PLAYER_NODE = 'rwbike_player'

#: std_msgs/Bool, the bag recorder's ``~/ready`` (:data:`READY_QOS`): False at start, True
#: once it records every topic it was asked for, each subscription matched with a publisher
#: (``docs/nodes.md``, recorder). Relative to the recorder's namespace and name:
#: :func:`recorder_ready_topic`.
RECORDER_READY_SUFFIX = 'ready'


def recorder_ready_topic(node_name: str = RECORDER_NODE) -> str:
    """The relative topic of a recorder's readiness, ``'<node_name>/ready'``: in the
    namespace of whoever subscribes, as the recorder's ``~/ready`` is in its own."""
    return f'{node_name}/{RECORDER_READY_SUFFIX}'


#: Every stream of the control loop is reliable: in lockstep no sample may be lost, and at
#: these rates (≤ 1 kHz, small messages) reliability costs nothing measurable. The depth is
#: the slack a reader has: a reliable keep-last writer drops a sample not yet acknowledged
#: once ``depth`` newer ones are written. An observer (a recorder, a test) descheduled for a
#: moment on a loaded machine can fall that far behind a lockstep run at 5x real time (with
#: depth 10 a system test lost one state/true sample); 100 samples cost nothing.
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: Slack of a stream writer in simulated time: the history holds this much of its samples,
#: whatever the rate. A lockstep run goes at 5-10x real time, so 1 s of samples is only
#: 0.1-0.2 s of wall time for a Python observer to be descheduled on a loaded machine (at
#: 1 kHz with 1 s, a test's observer lost hundreds of state/true samples); 5000 small
#: samples cost well under a megabyte.
STREAM_SLACK_S = 5.0


def stream_qos(rate_hz: float) -> QoSProfile:
    """:data:`STREAM_QOS` with a history of :data:`STREAM_SLACK_S` of samples at ``rate_hz``.

    Parameters
    ----------
    rate_hz : float
        The rate the writer publishes at (Hz); depth is never below ``STREAM_QOS.depth``.
    """
    return QoSProfile(history=STREAM_QOS.history, reliability=STREAM_QOS.reliability,
                      durability=STREAM_QOS.durability,
                      depth=max(STREAM_QOS.depth, int(round(rate_hz * STREAM_SLACK_S))))


#: Commands: only the newest matters, but none may be dropped in lockstep.
COMMAND_QOS = STREAM_QOS
#: /clock as rclpy's TimeSource subscribes to it (best effort, depth 1): a reliable
#: publisher is compatible with it.
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: /diagnostics as diagnostic_updater publishes it.
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: controller/ready and the recorder's ~/ready: reliable and transient local with depth 1,
#: so a subscriber started after the publisher gets its current readiness at once, and a
#: newer value replaces an older one.
READY_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
