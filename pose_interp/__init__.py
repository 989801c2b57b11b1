"""
Poses at any timestamp from sparse pose sources: splines on SO(3) x R^3, for ROS 2 Jazzy.

The public API of the library (no ROS needed)::

    from pose_interp import PoseSpline, average_rotations, average_poses, OK, status_name

``import pose_interp`` stays cheap and free of rclpy: ``PoseSpline`` and the averaging functions
load numpy and scipy on first use. The node lives in ``pose_interp.ros``, the file and bag
readers in ``pose_interp.io``, the offline tool in ``pose_interp.cli``.
"""

from __future__ import annotations

from pose_interp.core.errors import PoseInterpError
from pose_interp.core.status import (
    EXTRAPOLATED,
    IN_GAP,
    NO_DATA,
    OK,
    OUT_OF_RANGE,
    STATUS_NAMES,
    status_name,
)

__version__ = '0.1.0'

_LAZY = ('PoseSpline', 'average_rotations', 'average_poses')

__all__ = [
    'PoseSpline', 'average_rotations', 'average_poses', 'PoseInterpError', 'OK',
    'EXTRAPOLATED', 'OUT_OF_RANGE', 'IN_GAP', 'NO_DATA', 'STATUS_NAMES', 'status_name',
    '__version__',
]


def __getattr__(name: str):
    if name in _LAZY:
        import pose_interp.core as core

        value = getattr(core, name)
        globals()[name] = value
        return value
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def __dir__():
    return sorted(set(globals()) | set(__all__))
