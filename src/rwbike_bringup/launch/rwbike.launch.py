"""Launch the rwbike loop: simulated plant, IMU filter (IMU sensing) and controller.

For full ROS 2 installs (``ros2 launch`` needs ``launch`` and ``launch_ros``)::

    ros2 launch rwbike_bringup rwbike.launch.py
    ros2 launch rwbike_bringup rwbike.launch.py mode:=lockstep sensing:=ideal \\
        strategy:=nmpc initial_tilt_deg:=2.0 duration_s:=5.0

The nodes (package, executable, name, default params file) are those of the table
``rwbike_bringup.nodes.LOOP`` and the choices of ``mode``, ``sensing`` and ``strategy``
those of ``rwbike_bringup.loop.LOOP_CHOICES``, the same that ``rwbike_bringup.loop`` (this
launch without ``ros2``) starts from; ``tests/test_nodes.py`` checks that this file takes
them from there. Each node gets its default params file from ``share/rwbike_bringup/config``
and the launch arguments on top. In lockstep the filter and the controller run on sim time
(``use_sim_time``), driven by the plant's ``/clock``. When the plant ends (``duration_s`` >
0) the whole launch ends.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from rwbike_bringup.loop import LOOP_CHOICES
from rwbike_bringup.nodes import LOOP

#: What each choice means (``ros2 launch ... --show-args``).
CHOICE_HELP = {
    'mode': 'realtime: the plant follows the wall clock; lockstep: it owns time (/clock), '
            'one control period per command, deterministic',
    'sensing': 'imu: IMU + complementary filter + encoder; ideal: the controller reads '
               'state/true',
    'strategy': 'initial control strategy (switch it at run time with ros2 param set '
                '/controller strategy ...)',
}


def generate_launch_description():
    mode = LaunchConfiguration('mode')
    sensing = LaunchConfiguration('sensing')
    strategy = LaunchConfiguration('strategy')
    namespace = LaunchConfiguration('namespace')
    config = PathJoinSubstitution([FindPackageShare('rwbike_bringup'), 'config'])
    sim_time = ParameterValue(PythonExpression(["'", mode, "' == 'lockstep'"]), value_type=bool)

    arguments = [DeclareLaunchArgument(name, default_value=choices[0], choices=list(choices),
                                       description=CHOICE_HELP[name])
                 for name, choices in LOOP_CHOICES.items()]
    arguments += [
        DeclareLaunchArgument('initial_tilt_deg', default_value='2.0',
                              description='initial tilt of the simulated bike (deg)'),
        DeclareLaunchArgument('duration_s', default_value='0.0',
                              description='simulated seconds after which the plant ends the '
                                          'run (0: until stopped)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of all three nodes (e.g. bike1)'),
    ]

    # The run's choices on top of each node's params file (as rwbike_bringup.loop does).
    overrides = {
        'plant': {'mode': mode,
                  'initial_tilt_deg': ParameterValue(LaunchConfiguration('initial_tilt_deg'),
                                                     value_type=float),
                  'duration_s': ParameterValue(LaunchConfiguration('duration_s'),
                                               value_type=float),
                  'wait_for': sensing},
        'imu_filter': {'use_sim_time': sim_time},
        'controller': {'use_sim_time': sim_time, 'sensing': sensing, 'strategy': strategy},
    }
    options = {
        'plant': {'on_exit': Shutdown(reason='the plant ended the run')},
        'imu_filter': {'condition': IfCondition(PythonExpression(["'", sensing,
                                                                  "' == 'imu'"]))},
        'controller': {},
    }
    nodes = [Node(package=spec.package, executable=spec.executable, name=spec.node_name,
                  namespace=namespace, output='screen',
                  parameters=[PathJoinSubstitution([config, spec.params_file]),
                              overrides[spec.key]],
                  **options[spec.key])
             for spec in LOOP]
    return LaunchDescription([*arguments, *nodes])
