"""Launch the rwbike loop: simulated plant, IMU filter (IMU sensing) and controller.

For full ROS 2 installs (``ros2 launch`` needs ``launch`` and ``launch_ros``)::

    ros2 launch rwbike_bringup rwbike.launch.py
    ros2 launch rwbike_bringup rwbike.launch.py mode:=lockstep sensing:=ideal \\
        strategy:=nmpc initial_tilt_deg:=2.0 duration_s:=5.0

Each node gets its default params file from ``share/rwbike_bringup/config`` and the launch
arguments on top, exactly as ``rwbike_bringup.loop`` (the same thing without ``ros2``) does.
In lockstep the filter and the controller run on sim time (``use_sim_time``), driven by the
plant's ``/clock``. When the plant ends (``duration_s`` > 0) the whole launch ends.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    mode = LaunchConfiguration('mode')
    sensing = LaunchConfiguration('sensing')
    strategy = LaunchConfiguration('strategy')
    namespace = LaunchConfiguration('namespace')
    config = PathJoinSubstitution([FindPackageShare('rwbike_bringup'), 'config'])
    sim_time = ParameterValue(PythonExpression(["'", mode, "' == 'lockstep'"]), value_type=bool)

    arguments = [
        DeclareLaunchArgument('mode', default_value='realtime',
                              choices=['realtime', 'lockstep'],
                              description='realtime: the plant follows the wall clock; '
                                          'lockstep: it owns time (/clock), one control '
                                          'period per command, deterministic'),
        DeclareLaunchArgument('sensing', default_value='imu', choices=['imu', 'ideal'],
                              description='imu: IMU + complementary filter + encoder; '
                                          'ideal: the controller reads state/true'),
        DeclareLaunchArgument('strategy', default_value='lqr',
                              choices=['lqr', 'lmpc', 'nmpc'],
                              description='initial control strategy (switch it at run time '
                                          'with ros2 param set /controller strategy ...)'),
        DeclareLaunchArgument('initial_tilt_deg', default_value='2.0',
                              description='initial tilt of the simulated bike (deg)'),
        DeclareLaunchArgument('duration_s', default_value='0.0',
                              description='simulated seconds after which the plant ends the '
                                          'run (0: until stopped)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of all three nodes (e.g. bike1)'),
    ]

    plant = Node(
        package='rwbike_plant', executable='sim', name='plant', namespace=namespace,
        output='screen', on_exit=Shutdown(reason='the plant ended the run'),
        parameters=[
            PathJoinSubstitution([config, 'plant.yaml']),
            {'mode': mode,
             'initial_tilt_deg': ParameterValue(LaunchConfiguration('initial_tilt_deg'),
                                                value_type=float),
             'duration_s': ParameterValue(LaunchConfiguration('duration_s'), value_type=float),
             'wait_for': sensing},
        ])
    imu_filter = Node(
        package='rwbike_imu', executable='complementary_filter', name='imu_filter',
        namespace=namespace, output='screen',
        condition=IfCondition(PythonExpression(["'", sensing, "' == 'imu'"])),
        parameters=[PathJoinSubstitution([config, 'imu_filter.yaml']),
                    {'use_sim_time': sim_time}])
    controller = Node(
        package='rwbike_control', executable='controller', name='controller',
        namespace=namespace, output='screen',
        parameters=[PathJoinSubstitution([config, 'controller.yaml']),
                    {'use_sim_time': sim_time, 'sensing': sensing, 'strategy': strategy}])

    return LaunchDescription([*arguments, controller, imu_filter, plant])
