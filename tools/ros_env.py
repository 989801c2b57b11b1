"""
Run a command with DDS kept on this machine and a ROS domain of its own.

usage: python tools/ros_env.py COMMAND [ARGS...]

Used by ``make demo`` and ``make bench``; the test session (test/conftest.py) loads this file and
calls ``isolate`` on its own environment, so that both claim from one pool of lock files. It claims
a free ``ROS_DOMAIN_ID`` with an ``fcntl.flock`` held while the command runs, and sets
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a private ``ROS_LOG_DIR`` unless one is set, so
that a demo, a benchmark and a test run on one host never see each other's nodes. Set
``POSE_INTERP_KEEP_DOMAIN=1`` to keep the caller's ``ROS_DOMAIN_ID``.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile

# Domain ids whose Fast DDS ports stay below 65535 (the RTPS port formula allows 0..232).
DOMAIN_ID_RANGE = range(101, 233)
LOCK_DIR = Path(tempfile.gettempdir()) / 'pose_interp_ros_domains'


def claim_domain_id():
    """
    Lock the first free domain id of ``DOMAIN_ID_RANGE``.

    Returns
    -------
    tuple of (int, file)
        The id and the open lock file; the claim lasts while the file stays open.
    """
    LOCK_DIR.mkdir(exist_ok=True)
    for domain_id in DOMAIN_ID_RANGE:
        handle = open(LOCK_DIR / f'{domain_id}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        return domain_id, handle
    raise RuntimeError(f'no free ROS_DOMAIN_ID in {DOMAIN_ID_RANGE} (lock files in {LOCK_DIR})')


def isolate(env):
    """
    Keep DDS on this machine and in a domain of its own: set the variables in ``env``.

    Sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a claimed ``ROS_DOMAIN_ID`` (unless
    ``POSE_INTERP_KEEP_DOMAIN`` is set) and a private ``ROS_LOG_DIR`` (unless one is set).

    Parameters
    ----------
    env : MutableMapping[str, str]
        The environment to change (``os.environ`` or a copy).

    Returns
    -------
    file or None
        The open lock file of the claimed id (the claim lasts while it stays open), or None when
        the caller's id is kept.

    Raises
    ------
    RuntimeError
        No free domain id.
    """
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    lock = None
    if 'POSE_INTERP_KEEP_DOMAIN' not in env:
        domain_id, lock = claim_domain_id()
        env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='pose_interp_roslog_'))
    return lock


def main(argv: list[str]) -> int:
    if not argv:
        print('usage: python tools/ros_env.py COMMAND [ARGS...]', file=sys.stderr)
        return 2
    env = dict(os.environ)
    try:
        lock = isolate(env)
    except RuntimeError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    try:
        child = subprocess.Popen(argv, env=env)
    except OSError as err:
        print(f'error: cannot run {argv[0]!r}: {err}', file=sys.stderr)
        return 127
    # Ctrl-C reaches the child from the terminal; keep waiting for it to stop by itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: child.send_signal(signum))
    try:
        return child.wait()
    finally:
        if lock is not None:
            lock.close()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
