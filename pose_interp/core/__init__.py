"""
The math core: pure functions and small classes on numpy arrays (standard library, numpy, scipy).

What it offers, and where each part lives:

- ``PoseSpline`` (``spline``): poses, velocities, accelerations and statuses at any int64
  nanosecond stamp from timestamped samples; appends and trims (the node's sample store).
- the methods (``methods``): one ``Segment`` class per ``method=`` name, behind a registry.
- ``samples``: validation, sorting and de-duplication of raw samples (``clean_samples``),
  spacing thresholds, ``NS_PER_S``, the judge of a pose covariance (``check_covariance``).
- ``covariance``: pose covariances through the interpolation (first order, lerp + slerp).
- ``so3``: the rotation vocabulary (``exp``, ``log``, ``compose``, ``between``, ``slerp``, ...),
  on arrays and, for scalar paths, on plain tuples.
- ``average_rotations`` / ``average_poses`` (``averaging``); ``evaluation``: accuracy studies.
- ``status``: the per-stamp status codes; ``errors``: the one error hierarchy of the package.

Nothing here imports ROS, message packages or bag libraries; ``test/test_core_purity.py`` checks.
The names below load their modules on first use, so ``import pose_interp.core`` stays cheap.
"""

from __future__ import annotations

import importlib

from pose_interp.core.errors import (
    ConfigError,
    ConvergenceError,
    InvalidCovarianceError,
    InvalidPositionError,
    InvalidQuaternionError,
    NonMonotonicTimeError,
    NotEnoughDataError,
    OutOfRangeError,
    PoseInterpError,
    ShapeError,
)
from pose_interp.core.status import (
    EXTRAPOLATED,
    IN_GAP,
    NO_DATA,
    OK,
    OUT_OF_RANGE,
    STATUS_NAMES,
    status_name,
)

# name -> module (within pose_interp.core) of the names loaded on first use (numpy, scipy).
_LAZY = {
    'PoseSpline': 'spline',
    'average_rotations': 'averaging',
    'average_poses': 'averaging',
    'clean_samples': 'samples',
    'check_covariance': 'samples',
    'known_methods': 'methods',
    'NS_PER_S': 'samples',
}

__all__ = [
    'PoseSpline', 'average_rotations', 'average_poses', 'clean_samples', 'check_covariance',
    'known_methods',
    'NS_PER_S', 'OK', 'EXTRAPOLATED', 'OUT_OF_RANGE', 'IN_GAP', 'NO_DATA', 'STATUS_NAMES',
    'status_name', 'PoseInterpError', 'ConfigError', 'ConvergenceError', 'InvalidCovarianceError',
    'InvalidPositionError',
    'InvalidQuaternionError', 'NonMonotonicTimeError', 'NotEnoughDataError', 'OutOfRangeError',
    'ShapeError',
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{module}'), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
