"""
Progress bars on stderr for long work, drawn with tqdm.

tqdm rather than rich: one pure-Python package with no dependencies, cheap to import (the CLI
starts once per bag in users' scripts), plain carriage-return lines that survive ``ssh`` and
``tee``, and rate and ETA out of the box; rich's live display would bring markdown-it-py along for
a single bar.

A bar is drawn when stderr is a terminal and the work is long enough (``auto``), always with
``--progress``, never with ``--quiet``; inside a multi-input run the per-input bars stay off (the
run draws one bar over the inputs).
"""

from __future__ import annotations

import argparse
import sys

# In auto mode a bar over stamps is drawn only for runs at least this long: shorter ones end
# before a bar would tell anything.
PROGRESS_MIN_ITEMS = 200_000
PROGRESS_MIN_INTERVAL_S = 0.2
# Counts from this size are shown as 65.5k/251k; below it as they are (3/16 inputs).
UNIT_SCALE_FROM = 10_000


def add_arguments(parser: argparse.ArgumentParser, *, quiet: bool = True) -> None:
    """``--progress`` and (unless the command has its own) ``--quiet``."""
    parser.add_argument('--progress', action='store_true',
                        help='draw a progress bar on stderr even when it is not a terminal')
    if quiet:
        parser.add_argument('--quiet', action='store_true', help='no progress bar')


def wanted(args: argparse.Namespace | None, stream, total: int, min_items: int) -> bool:
    """Whether to draw: ``--quiet`` wins, then ``--progress``, then a terminal and a long run."""
    if args is not None:
        if getattr(args, 'in_batch', False) or getattr(args, 'quiet', False):
            return False
        if getattr(args, 'progress', False):
            return True
    isatty = getattr(stream, 'isatty', None)
    return bool(isatty and isatty()) and total >= min_items


class Progress:
    """
    A bar of ``total`` items with rate and ETA, or nothing when not wanted.

    ``update(done)`` takes the number finished so far (not an increment), as the chunked loops
    of the commands count.
    """

    def __init__(self, total: int, label: str, stream=None, *, args=None, unit: str = 'stamp',
                 min_items: int = PROGRESS_MIN_ITEMS, work: int | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.total = max(int(total), 1)
        # ``work``: how big the run is, when the items counted are few but each is long.
        self.enabled = wanted(args, self.stream, int(total if work is None else work),
                              min_items)
        self._bar = None
        if self.enabled:
            import shutil

            from tqdm import tqdm

            # A terminal that reports no size (a bare pty, `script`, some CI consoles) gives
            # tqdm 0 rows, and it then hides every bar as off-screen: fall back to 80x24.
            size = shutil.get_terminal_size((80, 24))
            self._bar = tqdm(total=self.total, desc=label, unit=unit,
                             unit_scale=self.total >= UNIT_SCALE_FROM,
                             file=self.stream, mininterval=PROGRESS_MIN_INTERVAL_S,
                             ncols=size.columns, nrows=size.lines, leave=True)

    @property
    def done(self) -> int:
        """Items finished so far (0 when no bar is drawn)."""
        return self._bar.n if self._bar is not None else 0

    def update(self, done: int) -> None:
        """Move the bar to ``done`` items finished."""
        if self._bar is not None:
            self._bar.update(max(int(done) - self._bar.n, 0))

    def write(self, text: str, file=None) -> None:
        """Print ``text`` (no newline added) above the bar, or plainly when there is none."""
        target = file if file is not None else self.stream
        if self._bar is not None and text:
            self._bar.clear()
            target.write(text)
            target.flush()
            self._bar.refresh()
        else:
            target.write(text)
            target.flush()

    def close(self) -> None:
        """Finish the bar at its total."""
        if self._bar is not None:
            self.update(self.total)
            self._bar.close()
            self._bar = None
