"""
Shared test fixtures, and the test run's isolation from other DDS participants.

Before anything imports rclpy, the run claims a free ``ROS_DOMAIN_ID`` (an ``fcntl.flock`` on a
per-id lock file, held for the life of the process) and keeps discovery on this machine, so two
runs on one host never see each other's nodes and nothing leaves the machine.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
import tempfile

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
# Domain ids whose Fast DDS ports stay below 65535 (the RTPS port formula allows 0..232).
DOMAIN_ID_RANGE = range(101, 233)
_DOMAIN_LOCK = None


def _claim_domain_id() -> int:
    global _DOMAIN_LOCK
    lock_dir = Path(tempfile.gettempdir()) / 'pose_interp_ros_domains'
    lock_dir.mkdir(exist_ok=True)
    for domain_id in DOMAIN_ID_RANGE:
        handle = open(lock_dir / f'{domain_id}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _DOMAIN_LOCK = handle
        return domain_id
    raise RuntimeError(f'no free ROS_DOMAIN_ID in {DOMAIN_ID_RANGE} (lock files in {lock_dir})')


def pytest_configure(config):
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if 'POSE_INTERP_KEEP_DOMAIN' not in os.environ:
        os.environ['ROS_DOMAIN_ID'] = str(_claim_domain_id())
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='pose_interp_roslog_'))


def data_root() -> Path:
    """Folder of the shared recordings: ``$POSE_INTERP_DATA`` or ``../shared/data``."""
    return Path(os.environ.get('POSE_INTERP_DATA', REPO_ROOT.parent / 'shared' / 'data'))


@pytest.fixture
def shared_data() -> Path:
    """The shared recordings folder; the test is skipped, with the reason, when it is absent."""
    root = data_root()
    if not root.is_dir():
        pytest.skip(f'shared recordings not found at {root} (set POSE_INTERP_DATA)')
    return root


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator, so that every random test is reproducible."""
    return np.random.default_rng(20261212)
