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


class FrameError(PoseInterpError, ValueError):
    """A frame tree cannot hold an edge, or cannot answer a lookup between two frames."""


class UnknownFrameError(FrameError):
    """A frame named in a lookup is in no edge of the tree."""


class DisconnectedFramesError(FrameError):
    """Two frames are in different trees: no chain of edges joins them."""


class FrameParentConflictError(FrameError):
    """An edge would give a frame a second parent (tf2 keeps one parent per frame)."""


class FrameCycleError(FrameError):
    """An edge would close a cycle (a frame would be its own ancestor)."""
