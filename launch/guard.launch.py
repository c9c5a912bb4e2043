"""Launch the fpm_guard node with a params file, topic remaps and the usual options.

ros2 launch fpm_guard guard.launch.py params_file:=my.yaml \
    pose_cmd:=/planner/pose pose_safe:=/controller/pose \
    namespace:=platform node_name:=guard use_sim_time:=true log_level:=debug
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Declare the launch arguments and the guard node."""
    default_params = os.path.join(get_package_share_directory('fpm_guard'),
                                  'config', 'guard.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='fpm_guard parameters file'),
        DeclareLaunchArgument('pose_cmd', default_value='pose_cmd',
                              description='topic of incoming pose commands'),
        DeclareLaunchArgument('pose_safe', default_value='pose_safe',
                              description='topic of accepted pose commands'),
        DeclareLaunchArgument('leg_lengths_measured',
                              default_value='leg_lengths_measured',
                              description='topic of the measured leg lengths '
                              '(sensor_msgs/JointState)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node'),
        DeclareLaunchArgument('node_name', default_value='fpm_guard',
                              description='name of the node'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='use /clock (true or false)'),
        DeclareLaunchArgument('log_level', default_value='info',
                              description='debug, info, warn, error or '
                              'fatal'),
        Node(package='fpm_guard', executable='guard',
             name=LaunchConfiguration('node_name'),
             namespace=LaunchConfiguration('namespace'),
             output='screen',
             parameters=[LaunchConfiguration('params_file'),
                         {'use_sim_time': ParameterValue(
                             LaunchConfiguration('use_sim_time'),
                             value_type=bool)}],
             remappings=[('pose_cmd', LaunchConfiguration('pose_cmd')),
                         ('pose_safe', LaunchConfiguration('pose_safe')),
                         ('leg_lengths_measured',
                          LaunchConfiguration('leg_lengths_measured'))],
             arguments=['--ros-args', '--log-level',
                        LaunchConfiguration('log_level')]),
    ])
