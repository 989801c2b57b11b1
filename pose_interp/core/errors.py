"""
The one error hierarchy of pose_interp.

Every error the core raises is a ``PoseInterpError``. Errors caused by the caller's input also
subclass ``ValueError`` so that generic handlers keep working. Messages name the offending value.
"""

from __future__ import annotations


class PoseInterpError(Exception):
    """Base class of every error raised by pose_interp."""


class InvalidQuaternionError(PoseInterpError, ValueError):
    """A quaternion is NaN, infinite, zero or too far from unit length to be normalised."""


class InvalidPositionError(PoseInterpError, ValueError):
    """A position (or another real-valued sample) is NaN or infinite."""


class NonMonotonicTimeError(PoseInterpError, ValueError):
    """Stamps are not strictly increasing where they must be."""


class OutOfRangeError(PoseInterpError, ValueError):
    """A requested stamp lies where no pose may be given."""


class NotEnoughDataError(PoseInterpError, ValueError):
    """Too few samples for the requested operation."""


class ConfigError(PoseInterpError, ValueError):
    """An option or parameter has a wrong type or value."""


class ShapeError(PoseInterpError, ValueError):
    """An array has the wrong shape or dtype."""


class ConvergenceError(PoseInterpError):
    """An iterative solver did not converge within its iteration budget."""


class OffsetNotDeterminedError(PoseInterpError, ValueError):
    """The data cannot determine a time offset (too little rotation, too short an overlap)."""
