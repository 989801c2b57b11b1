"""
Errors of the file and bag adapters.

They extend the core hierarchy (``pose_interp.core.errors``, the root of the package's one
hierarchy) so that one ``except PoseInterpError`` catches everything the package raises; input
errors also subclass ``ValueError``. Messages name the file, line or topic at fault.
"""

from __future__ import annotations

from pose_interp.core.errors import PoseInterpError


class InputFileError(PoseInterpError, ValueError):
    """A trajectory file or bag cannot be read: missing, unknown format, a malformed row."""


class OutputExistsError(PoseInterpError, FileExistsError):
    """The output path exists and overwriting was not asked for."""


class TopicError(PoseInterpError, ValueError):
    """A topic is absent from a bag, or its message type cannot give poses or stamps."""


class StampError(PoseInterpError, ValueError):
    """A stamp's text is not a plain decimal number, or lies outside the int64 nanosecond range."""


class StampOrderWarning(UserWarning):
    """Stamps in an input were unsorted or repeated, and were sorted or dropped."""
