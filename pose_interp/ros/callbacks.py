"""
What the node's callbacks share: its lock, throttled warnings, and no error into the executor.

The services run on a thread of their own (see :mod:`pose_interp.ros.service_loop`), so every
callback that reads or changes the sources takes the node's lock. A callback never lets an
exception escape: :func:`guarded` turns one into a throttled warning, and the node keeps serving.
"""

from __future__ import annotations

from collections import Counter
import functools
import time
from typing import Any, Callable


class Throttle:
    """At most one log line per key per period; counts what it held back."""

    def __init__(self, logger, period_s: float) -> None:
        self._logger = logger
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._held: Counter[str] = Counter()

    def warn(self, key: str, text: str) -> None:
        """Log ``text`` as a warning unless ``key`` was logged less than ``period_s`` ago."""
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._held[key] += 1
            return
        held = self._held.pop(key, 0)
        self._last[key] = now
        suffix = f' ({held} more like this since the last report)' if held else ''
        self._logger.warning(text + suffix)


def guarded(node, key: str, text: str, fn: Callable[..., Any], *,
            locked: bool = True) -> Callable[..., None]:
    """
    ``fn`` as a callback that never raises: an exception becomes ``'<text>: <error>'``.

    Parameters
    ----------
    node : PoseInterpNode
        Gives ``lock`` and ``throttle``.
    key : str
        Throttle key of the warning.
    text : str
        What failed, for the warning (``"output 'cam' failed"``).
    fn : callable
        The work; its return value is dropped.
    locked : bool
        Run ``fn`` under the node's lock (False: ``fn`` takes it itself, for the part of its
        work that touches the sources).
    """
    @functools.wraps(fn)
    def callback(*args: Any) -> None:
        try:
            if locked:
                with node.lock:
                    fn(*args)
            else:
                fn(*args)
        except Exception as err:  # a callback never lets an error into the executor
            node.throttle.warn(key, f'{text}: {err!r}')
    return callback
