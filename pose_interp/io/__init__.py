"""
File and bag adapters: trajectory files (TUM, EuRoC, KITTI) and ROS bags in and out.

They turn inputs into int64-nanosecond stamp arrays and pose arrays for the core, and never hold
math of their own.
"""
