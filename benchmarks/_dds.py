"""DDS isolation for the benchmarks that start ROS processes (imported before rclpy)."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path


def isolate_dds():
    """Keep DDS local and, unless the caller chose a ROS_DOMAIN_ID, claim one (lock returned)."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'ROS_DOMAIN_ID' in os.environ:
        return None
    spec = importlib.util.spec_from_file_location(
        'pose_interp_tools_ros_env', Path(__file__).resolve().parents[1] / 'tools' / 'ros_env.py')
    ros_env = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ros_env)
    return ros_env.isolate(os.environ)
