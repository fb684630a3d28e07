"""The table of the workspace's executables: package, executable, node name, params file.

Everything that starts a node takes it from here: the loop (:mod:`rwbike_bringup.loop`),
the study's runs, the bench, the ROS recoverability loop and the tests (through
:mod:`rwbike_bringup.processes`); the launch file (``launch/rwbike.launch.py``) builds its
nodes from :data:`LOOP` (its choices are ``rwbike_bringup.loop.LOOP_CHOICES``).
``tests/test_nodes.py`` checks that the launch file and ``docs/nodes.md`` agree with this
table. How each node is started by hand: ``docs/nodes.md`` (Starting the loop).
"""

from __future__ import annotations

from dataclasses import dataclass

from rwbike_msgs_py import contract


@dataclass(frozen=True)
class NodeSpec:
    """One installed executable (``ros2 run <package> <executable>``).

    Attributes
    ----------
    key : str
        Its name in this table (and the default name of its process and log file).
    package, executable : str
        What ``ros2 run`` takes: the file is ``lib/<package>/<executable>``.
    node_name : str or None
        The name its node has by default (None: a plain program, no node).
    params_file : str or None
        Its default params file in ``share/rwbike_bringup/config`` (None: none).
    """

    key: str
    package: str
    executable: str
    node_name: str | None
    params_file: str | None = None

    @property
    def ros2_run(self) -> str:
        """``ros2 run <package> <executable>``."""
        return f'ros2 run {self.package} {self.executable}'


#: Every executable of the workspace, by key.
NODES: dict[str, NodeSpec] = {spec.key: spec for spec in (
    NodeSpec('plant', 'rwbike_plant', 'sim', contract.PLANT_NODE, 'plant.yaml'),
    NodeSpec('imu_filter', 'rwbike_imu', 'complementary_filter', contract.FILTER_NODE,
             'imu_filter.yaml'),
    NodeSpec('controller', 'rwbike_control', 'controller', contract.CONTROLLER_NODE,
             'controller.yaml'),
    NodeSpec('driver', 'rwbike_plant', 'driver', contract.DRIVER_NODE),
    NodeSpec('fake_mcu', 'rwbike_plant', 'fake_mcu', None),
    NodeSpec('recorder', 'rwbike_msgs_py', 'record', 'rwbike_recorder'),
    NodeSpec('player', 'rwbike_msgs_py', 'play', 'rwbike_player'),
)}

#: The nodes of the simulated loop, in start order (the filter for IMU sensing only).
LOOP = tuple(NODES[key] for key in ('controller', 'imu_filter', 'plant'))


def node(key: str) -> NodeSpec:
    """The table's entry ``key``; ValueError naming the keys for another."""
    try:
        return NODES[key]
    except KeyError:
        raise ValueError(f'no executable {key!r} in the table; it has '
                         f'{", ".join(NODES)}') from None
