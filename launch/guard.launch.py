"""Launch the fpm_guard node with a params file and topic remaps.

ros2 launch fpm_guard guard.launch.py params_file:=my.yaml \
    pose_cmd:=/planner/pose pose_safe:=/controller/pose
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """Params file and the two pose topics as launch arguments."""
    default_params = os.path.join(get_package_share_directory('fpm_guard'),
                                  'config', 'guard.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='fpm_guard parameters file'),
        DeclareLaunchArgument('pose_cmd', default_value='pose_cmd',
                              description='topic of incoming pose commands'),
        DeclareLaunchArgument('pose_safe', default_value='pose_safe',
                              description='topic of accepted pose commands'),
        Node(package='fpm_guard', executable='guard', name='fpm_guard',
             output='screen',
             parameters=[LaunchConfiguration('params_file')],
             remappings=[('pose_cmd', LaunchConfiguration('pose_cmd')),
                         ('pose_safe', LaunchConfiguration('pose_safe'))]),
    ])
