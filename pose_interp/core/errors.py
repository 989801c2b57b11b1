"""
The one error hierarchy of pose_interp.

Every error the package raises is a ``PoseInterpError``: the core's below, the file and bag
adapters' in ``pose_interp.io.errors`` (subclasses of these), the node's and the client's in
``pose_interp.ros``. Errors caused by the caller's input also subclass ``ValueError`` so that
generic handlers keep working. Messages name the offending value.

The exit statuses below are the one rule for every process the package starts (the
``pose-interp`` commands and the node; ``docs/errors.md``).
"""

from __future__ import annotations


class PoseInterpError(Exception):
    """Base class of every error raised by pose_interp."""


class InvalidQuaternionError(PoseInterpError, ValueError):
    """A quaternion is NaN, infinite, zero or too far from unit length to be normalised."""


class InvalidPositionError(PoseInterpError, ValueError):
    """A position (or another real-valued sample) is NaN or infinite."""


class InvalidCovarianceError(PoseInterpError, ValueError):
    """A pose covariance is NaN, infinite, not symmetric or not positive semi-definite."""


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


#: Exit status: everything asked for was done.
EXIT_OK = 0
#: Exit status: the output was written, but some of what was asked could not be served (stamps
#: out of range or in gaps); the output says which.
EXIT_PARTIAL = 1
#: Exit status: bad input, configuration or usage (argparse's own code); one line on stderr,
#: nothing written.
EXIT_BAD_INPUT = 2
#: Exit status: interrupted (SIGINT), as shells report 128 + 2.
EXIT_INTERRUPTED = 130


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
