"""
Shared test fixtures, and the test run's isolation from other DDS participants.

Before anything imports rclpy, the run claims a free ``ROS_DOMAIN_ID`` (an ``fcntl.flock`` on a
per-id lock file, held for the life of the process) and keeps discovery on this machine, so two
runs on one host never see each other's nodes and nothing leaves the machine. The claim is
tools/ros_env.py's, which ``make demo`` and ``make bench`` use too (one pool of ids).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _load_ros_env():
    """tools/ros_env.py as a module (tools/ is not a package): the one domain-id claim."""
    spec = importlib.util.spec_from_file_location(
        'pose_interp_tools_ros_env', REPO_ROOT / 'tools' / 'ros_env.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_ros_env = _load_ros_env()
# The claimed id's lock file, held open for the life of the test process.
_DOMAIN_LOCK = None


def pytest_configure(config):
    global _DOMAIN_LOCK
    _DOMAIN_LOCK = _ros_env.isolate(os.environ)


def pytest_unconfigure(config):
    # Release the claim at the end of the session (not left to the interpreter's exit, which
    # warns about an unclosed file).
    if _DOMAIN_LOCK is not None:
        _DOMAIN_LOCK.close()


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


# The in-process node tests (test_node*.py) share these: a context of their own per test, and
# node harnesses (test_node.Harness) closed after it. Imports are deferred so that the core
# tests run where rclpy is missing.
@pytest.fixture
def context():
    rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def make_harness(context):
    from test_node import Harness

    made = []

    def make(params: dict) -> Harness:
        h = Harness(context, params)
        made.append(h)
        return h
    yield make
    for h in made:
        h.close()
