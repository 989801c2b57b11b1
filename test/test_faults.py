"""
Faults, with real processes (issue 9): killed publishers, clients, the node, and the CLI.

Every process here is started the way a user starts it (``pose_interp_node --ros-args
--params-file``, ``pose-interp interpolate``) or is a small rclpy program of
``tools/load_procs.py``; every wait is bounded and no assertion is on timing. The processes
inherit the run's ROS_DOMAIN_ID and LOCALHOST discovery (conftest).
"""

from __future__ import annotations

from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from pose_interp.core import status as st  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, ServiceTimeoutError, wait_for  # noqa: E402

from helpers import (  # noqa: E402
    NS_PER_S,
    POLL_STEP_S,
    cli_exe,
    client_node,
    helix_samples,
    start_node_process,
    stop_process,
    wait_until_held,
)

REPO = Path(__file__).resolve().parents[1]
PROCS = REPO / 'tools' / 'load_procs.py'
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
# Liveness bounds (a loaded machine): how long a step may take before the test fails.
SERVE_TIMEOUT_S = 60.0
# A helper process exits by itself after this long, whatever happens to the test.
PROC_BOUND_S = 240
PUB_RATE_HZ = 100.0
# Asked this far behind the wall clock: the publisher's newest samples have arrived by then.
BEHIND_NS = 200_000_000
# The publisher stays away this long before it is restarted (a gap the node must not bridge).
RESTART_PAUSE_S = 1.5
BIG_STAMPS = 100_000
HELD_SAMPLES = 3000
# The samples are published in one burst: the node's queue holds them all (a keep-last queue
# shorter than a burst loses its oldest, reliable or not).
BURST_DEPTH = 2 * HELD_SAMPLES


def _params(tmp_path: Path, name: str, topic: str, window_s: float = 60.0,
            qos_depth: int = 1000) -> Path:
    path = tmp_path / f'{name}.yaml'
    path.write_text('pose_interp:\n  ros__parameters:\n'
                    f'    sources: [{name}]\n    diagnostics_rate_hz: 1.0\n'
                    f'    {name}:\n      topic: {topic}\n      window_s: {window_s}\n'
                    f'      qos_depth: {qos_depth}\n')
    return path


def _helper(*args: str) -> subprocess.Popen:
    """A ``tools/load_procs.py`` role, bounded by ``timeout -k`` and by its own ``--max-s``."""
    return subprocess.Popen(['timeout', '-k', '5', str(PROC_BOUND_S), sys.executable, str(PROCS),
                             *args, '--max-s', str(PROC_BOUND_S - 10)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL the helper (the program under ``timeout``, then ``timeout`` itself)."""
    for pid in _children(proc.pid):
        try:
            import os
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.kill()
    proc.communicate(timeout=STOP_TIMEOUT_S)


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f'/proc/{pid}/task/{pid}/children').read_text().split()]
    except OSError:
        return []


def _wait_line(proc: subprocess.Popen, marker: str, timeout_s: float,
               also: tuple[str, ...] = ()) -> str:
    """
    Read the helper's stdout until ``marker`` or one of ``also``, and return the line.

    Fail when the helper ends first or after ``timeout_s``.
    """
    import selectors
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if sel.select(timeout=0.2):
            line = proc.stdout.readline()
            if line.strip() in (marker, *also):
                return line.strip()
            if not line:
                break
    pytest.fail(f'the helper never printed {marker!r} (exit {proc.poll()}): '
                f'{proc.stderr.read() if proc.poll() is not None else ""}')


def _serves(client, source: str, t_ns: int, timeout_s: float = SERVE_TIMEOUT_S) -> int:
    """
    The status of ``get_pose(source, [t_ns])`` once the node answers (retrying unanswered calls).

    A node that has just started (or restarted) may miss a request sent before it matched the
    client: such a call is sent again, up to ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            response = client.get_pose(source, [t_ns], timeout_s=5.0)
            return int(response.status[0])
        except ServiceTimeoutError:
            if time.monotonic() > deadline:
                raise


def _wait_ok_after(client, source: str, after_ns: int, timeout_s: float) -> int:
    """Poll a stamp just behind the wall clock until it is OK and later than ``after_ns``."""
    deadline = time.monotonic() + timeout_s
    while True:
        t_ns = time.time_ns() - BEHIND_NS
        if t_ns > after_ns and _serves(client, source, t_ns) == st.OK:
            return t_ns
        if time.monotonic() > deadline:
            pytest.fail(f'{source}: no OK pose after {after_ns} ns within {timeout_s} s')
        time.sleep(POLL_STEP_S)


@pytest.fixture
def ros():
    with client_node('pose_interp_fault_test') as (node, executor):
        yield node, executor


def _stop_node(proc: subprocess.Popen) -> tuple[int, str]:
    code, _, err, stopped = stop_process(proc, STOP_TIMEOUT_S)
    assert stopped, f'the node did not stop within {STOP_TIMEOUT_S} s of SIGINT:\n{err}'
    return code, err


def test_a_publisher_killed_and_restarted_is_accepted_again(ros, tmp_path):
    node, executor = ros
    topic = '/fault/restarted'
    proc = start_node_process(_params(tmp_path, 'mocap', topic))
    pub = None
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        pub = _helper('publish', '--name', 'fault_pub', '--topics', topic,
                      '--rate', str(PUB_RATE_HZ), '--duration', '0')
        _wait_line(pub, '# publishing', START_TIMEOUT_S)
        first_ok = _wait_ok_after(client, 'mocap', 0, SERVE_TIMEOUT_S)

        _kill(pub)
        killed_ns = time.time_ns()
        assert proc.poll() is None, 'the node stopped when its publisher was killed'
        assert _serves(client, 'mocap', first_ok) == st.OK
        time.sleep(RESTART_PAUSE_S)
        pub = _helper('publish', '--name', 'fault_pub', '--topics', topic,
                      '--rate', str(PUB_RATE_HZ), '--duration', '0')
        _wait_line(pub, '# publishing', START_TIMEOUT_S)
        restarted_ns = time.time_ns()
        after = _wait_ok_after(client, 'mocap', restarted_ns, SERVE_TIMEOUT_S)
        assert after > restarted_ns
        # The pause is a hole, not a bridge: no pose is invented in the middle of it.
        hole_ns = (killed_ns + restarted_ns) // 2
        assert _serves(client, 'mocap', hole_ns) != st.OK
        assert _serves(client, 'mocap', first_ok) == st.OK
    finally:
        if pub is not None:
            _kill(pub)
        code, err = _stop_node(proc)
    assert code == 0, err
    assert 'Traceback' not in err


def _publish_held(node, executor, client, topic: str, source: str):
    """Publish HELD_SAMPLES samples of a helix from this process and wait until all are held."""
    t_ns, p, q = helix_samples(HELD_SAMPLES, rate_hz=100.0)
    pub = node.create_publisher(PoseStamped, topic,
                                QoSProfile(depth=HELD_SAMPLES,
                                           reliability=ReliabilityPolicy.RELIABLE))
    wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
             'the node subscribing')
    for i in range(len(t_ns)):
        pub.publish(conv.pose_stamped(int(t_ns[i]), 'world', p[i], q[i]))
    wait_until_held(client, source, int(t_ns[-1]), SERVE_TIMEOUT_S)
    return pub, t_ns


def test_a_client_killed_mid_call_leaves_the_node_serving_the_next(ros, tmp_path):
    node, executor = ros
    topic = '/fault/big'
    proc = start_node_process(_params(tmp_path, 'big', topic, window_s=120.0,
                                      qos_depth=BURST_DEPTH))
    big = None
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        _, t_ns = _publish_held(node, executor, client, topic, 'big')
        big = _helper('bigcall', '--name', 'fault_bigcall', '--sources', 'big',
                      '--stamps', str(BIG_STAMPS), '--from-ns', str(int(t_ns[1])),
                      '--to-ns', str(int(t_ns[-2])))
        # '# answered': the node was quicker than the helper's spin; the client still vanishes
        # with its answer in flight, which is the weaker case of the same fault
        said = _wait_line(big, '# sent', START_TIMEOUT_S, also=('# answered',))
        print(f'bigcall said {said!r} before it was killed')
        _kill(big)
        big = None
        assert proc.poll() is None, 'the node stopped when a client was killed mid-call'
        mid = int(t_ns[len(t_ns) // 2])
        assert _serves(client, 'big', mid) == st.OK
        p, _, status, response = client.get_pose_arrays('big', t_ns[10:20],
                                                        timeout_s=SERVE_TIMEOUT_S)
        assert response.success and list(status) == [st.OK] * 10, response.message
    finally:
        if big is not None:
            _kill(big)
        code, err = _stop_node(proc)
    assert code == 0, err
    assert 'Traceback' not in err


def test_the_node_killed_with_sigkill_serves_again_after_a_restart(ros, tmp_path):
    node, executor = ros
    topic = '/fault/node_killed'
    params = _params(tmp_path, 'gt', topic, qos_depth=BURST_DEPTH)
    proc = start_node_process(params)
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        pub, t_ns = _publish_held(node, executor, client, topic, 'gt')
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=STOP_TIMEOUT_S)
        assert proc.returncode == -signal.SIGKILL

        proc = start_node_process(params)
        # A fresh start: nothing held, the answer is NO_DATA, not the killed node's poses.
        assert _serves(client, 'gt', int(t_ns[100])) == st.NO_DATA
        wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
                 'the restarted node subscribing')
        later = t_ns + 100 * NS_PER_S
        _, p, q = helix_samples(len(t_ns), rate_hz=100.0)
        for i in range(len(later)):
            pub.publish(conv.pose_stamped(int(later[i]), 'world', p[i], q[i]))
        wait_until_held(client, 'gt', int(later[-1]), SERVE_TIMEOUT_S)
        _, _, status, response = client.get_pose_arrays('gt', later[5:15])
        assert response.success and list(status) == [st.OK] * 10, response.message
    finally:
        code, err = _stop_node(proc)
    assert code == 0, err
    assert 'Traceback' not in err


# The CLI on a real bag: ROS_example.bag's ORB-SLAM poses (no gaps) at a high --rate, so that the
# run is still writing when the signal comes.
BAG = 'evo_ros_example_bag/ROS_example.bag'
BAG_TOPIC = 'ORB-SLAM'
BAG_RATE_HZ = '2000'
STAGING_WAIT_S = 180


def _staging_entries(folder: Path, name: str) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.startswith(f'.{name}.')
            and p.name.endswith('.tmp')]


@pytest.mark.parametrize('output', ['out.txt', 'out.mcap'])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGKILL], ids=['SIGINT', 'SIGKILL'])
def test_a_signal_during_interpolate_on_a_bag_leaves_no_output_that_looks_complete(
        shared_data, tmp_path, sig, output):
    out = tmp_path / output
    args = [str(cli_exe()), 'interpolate', str(shared_data / BAG), '--topic', BAG_TOPIC,
            '--rate', BAG_RATE_HZ, '-o', str(out), '--quiet']
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + STAGING_WAIT_S
        while not _staging_entries(tmp_path, output) and proc.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None, f'interpolate ended before it was signalled: {proc.stderr}'
        assert _staging_entries(tmp_path, output), 'the writer never started staging'
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=STAGING_WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert not out.exists(), 'a partial output sits at the output path'
    if sig == signal.SIGINT:
        assert proc.returncode == 130, err
        assert 'Traceback' not in err and 'interrupted' in err
        assert not _staging_entries(tmp_path, output), 'SIGINT left staging behind'
    else:
        assert proc.returncode == -signal.SIGKILL
    # The next run of the same output cleans what a killed run left, and writes in full.
    again = subprocess.run(args[:6] + ['1', '-o', str(out), '--quiet'], capture_output=True,
                           text=True, timeout=STAGING_WAIT_S)
    assert again.returncode == 0, again.stderr
    assert out.is_file() and out.stat().st_size > 0
    assert not _staging_entries(tmp_path, output)
