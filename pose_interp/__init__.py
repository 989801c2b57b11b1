"""Poses at any timestamp from sparse pose sources: splines on SO(3) x R^3, for ROS 2 Jazzy."""

__version__ = '0.1.0'
