"""
Launch the pose_interp node with the package's parameter file (for ROS 2 Jazzy installs).

    ros2 launch pose_interp pose_interp.launch.py [params_file:=/path/to/params.yaml]
"""

# ruff takes the launch/ folder beside this file for first-party; the imports are in ROS order.
from __future__ import annotations  # noqa: I001

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    """The node ``pose_interp`` with ``params_file`` (default: the package's own)."""
    default_params = os.path.join(get_package_share_directory('pose_interp'), 'config',
                                  'pose_interp.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='parameter file of the pose_interp node'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='follow /clock (bags played with --clock)'),
        Node(
            package='pose_interp',
            executable='pose_interp_node',
            name='pose_interp',
            output='screen',
            parameters=[LaunchConfiguration('params_file'),
                        {'use_sim_time': LaunchConfiguration('use_sim_time')}],
        ),
    ])
