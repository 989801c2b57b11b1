"""
Poses at any timestamp from sparse pose sources: splines on SO(3) x R^3, for ROS 2 Jazzy.

The public API of the library (no ROS needed)::

    from pose_interp import PoseSpline, average_rotations, average_poses, OK, status_name

``import pose_interp`` stays cheap and free of rclpy: every name below is the core's
(``pose_interp.core``), loaded on first use. The node lives in ``pose_interp.ros``, the file and
bag readers in ``pose_interp.io``, the offline tool in ``pose_interp.cli``.
"""

from __future__ import annotations

import importlib

__version__ = '0.1.0'

__all__ = [
    'PoseSpline', 'average_rotations', 'average_poses', 'PoseInterpError', 'OK',
    'EXTRAPOLATED', 'OUT_OF_RANGE', 'IN_GAP', 'NO_DATA', 'STATUS_NAMES', 'status_name',
]


def __getattr__(name: str):
    if name in __all__:
        value = getattr(importlib.import_module('pose_interp.core'), name)
        globals()[name] = value
        return value
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def __dir__():
    return sorted(set(globals()) | set(__all__))
