"""
Names of the temporary files and folders our writers stage an output in, and their cleanup.

A writer stages ``out.txt`` as ``.out.txt.pid<PID>.<random>.tmp`` beside it (same file system,
so the final ``os.replace`` is atomic). A process killed with SIGKILL cannot remove its staging
file; the next writer of the same output removes every staging entry of that output whose
process is gone. Entries of a live process (a writer still running) are left alone, and nothing
outside this exact pattern is touched.
"""

from __future__ import annotations

import os
from pathlib import Path
import re
import shutil

STAGING_SUFFIX = '.tmp'


def staging_prefix(path: Path) -> str:
    """The ``mkstemp``/``mkdtemp`` prefix for staging ``path`` in this process."""
    return f'.{path.name}.pid{os.getpid()}.'


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_staging(path: Path) -> list[Path]:
    """Remove the staging entries of ``path`` left by dead processes; returns what was removed."""
    folder = path.parent if str(path.parent) else Path('.')
    pattern = re.compile(rf'^\.{re.escape(path.name)}\.pid(\d+)\..+{re.escape(STAGING_SUFFIX)}$')
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        match = pattern.match(entry.name)
        if match is None or _alive(int(match.group(1))):
            continue
        stale = Path(entry.path)
        try:
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(stale)
            else:
                stale.unlink()
        except OSError:
            continue
        removed.append(stale)
    return removed
