"""Test-session set-up: DDS isolation and the process helpers every node test uses.

Every test session gets a ROS domain id of its own and LOCALHOST discovery, so parallel
runs and other machines never see its traffic. Processes started through the
``processes`` fixture are stopped by the test (by pid) whatever the outcome.
"""

import os

import pytest

# Before anything imports rclpy: this session's own DDS domain, discovery on this host only.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))

from support import ProcessGroup  # noqa: E402


@pytest.fixture
def processes(tmp_path):
    """Start installed executables as separate processes; all are stopped at teardown."""
    group = ProcessGroup(tmp_path)
    try:
        yield group
    finally:
        group.stop_all()


@pytest.fixture
def ros_node():
    """An rclpy node in the test process (``support.TestNode``), shut down afterwards."""
    import rclpy
    from support import TestNode
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = TestNode(context)
    try:
        yield node
    finally:
        node.close()
        rclpy.try_shutdown(context=context)
