"""
Helpers shared by the node tests: synthetic samples, the node as a separate process, a client.

rclpy is imported inside the functions that need it, so that a test module can
``pytest.importorskip('rclpy')`` first, and the tests without ROS can use the rest.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core import status as st

NS_PER_S = 1_000_000_000
T0_NS = 1_700_000_000 * NS_PER_S  # epoch-sized stamps, as real recordings have
NODE_EXE = Path(sys.executable).parent / 'pose_interp_node'
REPO_ROOT = Path(__file__).resolve().parents[1]
# Pause between two get_pose polls while waiting for a node process to catch up.
POLL_STEP_S = 0.05


def helix_samples(n: int, rate_hz: float = 10.0, t0_ns: int = T0_NS):
    """``(t_ns, p, q)``: a smooth helix with a turning orientation, sampled at ``rate_hz``."""
    t_ns = t0_ns + (np.arange(n) * (NS_PER_S / rate_hz)).astype(np.int64)
    s = (t_ns - t0_ns) / NS_PER_S
    p = np.stack([np.cos(s), np.sin(s), 0.1 * s], axis=1)
    q = so3.exp(np.stack([0.2 * np.sin(s), 0.1 * s, 0.5 * s], axis=1))
    return t_ns, p, q


def cli_exe() -> Path:
    """The ``pose-interp`` console script beside this Python or in .venv; skip when absent."""
    for folder in (Path(sys.executable).parent, REPO_ROOT / '.venv' / 'bin'):
        if (folder / 'pose-interp').is_file():
            return folder / 'pose-interp'
    pytest.skip('the pose-interp console script is not installed (make .venv)')


def write_stamps_file(path: Path, t_ns) -> Path:
    """An ``--at`` file: one stamp a line, in exact decimal seconds."""
    from pose_interp.io.stamps import seconds_text_from_ns

    path.write_text(''.join(seconds_text_from_ns(int(t)) + '\n' for t in t_ns))
    return path


def run_on_a_terminal(args, timeout_s: float) -> tuple[int, bytes]:
    """Run ``args`` with stderr on a pseudo-terminal; returns (exit code, what it drew there)."""
    import pty

    master, slave = pty.openpty()
    try:
        proc = subprocess.run(args, stdout=subprocess.PIPE, stderr=slave, timeout=timeout_s)
        os.close(slave)
        seen = b''
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO once the child side is closed and drained
                break
            if not chunk:
                break
            seen += chunk
    finally:
        os.close(master)
    return proc.returncode, seen


def start_node_process(params_file: Path, *ros_args: str) -> subprocess.Popen:
    """
    Start ``pose_interp_node --ros-args --params-file <file> [ros_args]`` with piped output.

    The child inherits this run's environment (conftest's ROS_DOMAIN_ID and LOCALHOST
    discovery). The test is skipped, with the reason, when the executable is not installed.
    """
    if not NODE_EXE.exists():
        pytest.skip(f'{NODE_EXE} not installed (run make setup)')
    return subprocess.Popen(
        [str(NODE_EXE), '--ros-args', '--params-file', str(params_file), *ros_args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))


def stop_process(proc: subprocess.Popen, timeout_s: float,
                 sig=signal.SIGINT) -> tuple[int, str, str, bool]:
    """
    Send ``sig`` (unless the process has ended) and wait up to ``timeout_s``; kill after that.

    Returns
    -------
    tuple of (int, str, str, bool)
        Exit code, stdout, stderr, and whether the process stopped by itself in time.
    """
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=timeout_s)
        return proc.returncode, out, err, False
    return proc.returncode, out, err, True


@contextlib.contextmanager
def client_node(name: str):
    """
    A node and its executor in a private rclpy context, shut down on the way out.

    Yields
    ------
    tuple of (rclpy.node.Node, rclpy.executors.SingleThreadedExecutor)
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def diagnostics_by_source(client, clock_ns: int | None, timeout_s: float) -> dict:
    """
    One ``/diagnostics`` report of the node, as ``{source: {key: value}}`` (``{}`` if none came).

    A node on ``use_sim_time`` runs its diagnostics timer on ``/clock``, which stops with the
    player: with ``clock_ns`` this publishes ``/clock`` a second further each step (no sample
    comes any more, so nothing else changes) until a report arrives. For failure messages.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock

    from pose_interp.ros.conversions import ns_to_stamp

    node, executor = client.node, client.executor
    got = []
    sub = node.create_subscription(DiagnosticArray, '/diagnostics', got.append, 10)
    pub = node.create_publisher(Clock, '/clock', 10) if clock_ns is not None else None
    try:
        deadline = time.monotonic() + timeout_s
        step = 0
        while not got and time.monotonic() < deadline:
            if pub is not None:
                step += 1
                pub.publish(Clock(clock=ns_to_stamp(clock_ns + step * NS_PER_S)))
            end = time.monotonic() + 0.2
            while not got and time.monotonic() < end:
                executor.spin_once(timeout_sec=POLL_STEP_S)
    finally:
        node.destroy_subscription(sub)
        if pub is not None:
            node.destroy_publisher(pub)
    if not got:
        return {}
    prefix = 'source '
    return {s.name.split(': ', 1)[1][len(prefix):]: {kv.key: kv.value for kv in s.values}
            for s in got[-1].status if s.name.split(': ', 1)[-1].startswith(prefix)}


def wait_until_held(client, source: str, t_ns: int, timeout_s: float, explain=None) -> None:
    """
    Poll ``get_pose(source, [t_ns])`` until it is OK; fail the test after ``timeout_s``.

    For a node in another process, whose subscription may still be draining a burst of samples.
    ``explain``: called on failure, its text (the node's counters, the player's output) is
    added to the failure message.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        _, _, status, response = client.get_pose_arrays(source, [t_ns])
        if status[0] == st.OK:
            return
        if time.monotonic() > deadline:
            why = explain() if explain is not None else ''
            pytest.fail(f'the node never held the last sample of {source} ({t_ns} ns); '
                        f'status {st.status_name(status[0])} ({response.message}){why}')
        time.sleep(POLL_STEP_S)
