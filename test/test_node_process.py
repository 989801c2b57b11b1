"""
The node as a separate process, started the way a user starts it.

``.venv/bin/pose_interp_node --ros-args --params-file <file>``; every process is bounded (a
wait with a timeout, then kill) and runs with the run's ROS_DOMAIN_ID and LOCALHOST discovery
(inherited from conftest's environment).
"""

from __future__ import annotations

from pathlib import Path
import signal
import subprocess
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from pose_interp_interfaces.srv import GetPose  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from pose_interp.core import so3  # noqa: E402
from pose_interp.core import status as st  # noqa: E402
from pose_interp.demo import lerp_slerp  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402

from helpers import client_node, start_node_process, stop_process, wait_until_held  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHIPPED_YAML = REPO / 'config' / 'pose_interp.yaml'
START_TIMEOUT_S = 30.0
# How long a node under another name is watched for a wrong refusal beside the first.
OTHER_NAME_WATCH_S = 5.0
# A liveness bound, not a speed claim (the 2 s is measured by benchmarks/bench_node.py).
STOP_TIMEOUT_S = 5.0
BURST_REQUESTS = 40
EXPECTED_SERVICES = {
    '/pose_interp/get_pose': 'pose_interp_interfaces/srv/GetPose',
    '/pose_interp/get_average': 'pose_interp_interfaces/srv/GetAverage',
    '/pose_interp/reset': 'std_srvs/srv/Trigger',
}


def stop(proc: subprocess.Popen, sig=signal.SIGINT) -> tuple[int, str, str]:
    """Send ``sig`` and wait (bounded); kill on timeout. Returns (code, stdout, stderr)."""
    code, out, err, stopped = stop_process(proc, STOP_TIMEOUT_S, sig)
    if not stopped:
        pytest.fail(f'the node did not stop within {STOP_TIMEOUT_S} s of {sig!r}:\n{err}')
    return code, out, err


@pytest.fixture
def ros():
    with client_node('pose_interp_process_test') as (node, executor):
        yield node, executor


def service_types(node) -> dict[str, str]:
    return {name: types[0] for name, types in node.get_service_names_and_types()}


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_starts_from_the_shipped_yaml_offers_three_services_and_stops_cleanly(ros, sig):
    node, executor = ros
    proc = start_node_process(SHIPPED_YAML)
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        wait_for(executor, lambda: all(service_types(node).get(k) == v
                                       for k, v in EXPECTED_SERVICES.items()),
                 START_TIMEOUT_S, lambda: f'service types, got {service_types(node)}')
        response = client.get_pose('pose', [1])
        assert response.success and list(response.status) == [st.NO_DATA]
        assert client.reset().success
        assert proc.poll() is None
    finally:
        code, out, err = stop(proc, sig)
    assert code == 0, err
    assert 'Traceback' not in err and 'Traceback' not in out


def test_a_burst_of_requests_in_flight_is_answered_in_full(ros):
    """More get_pose requests at once than rclpy's default service queue (10) holds."""
    node, executor = ros
    proc = start_node_process(SHIPPED_YAML)
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        requests = []
        for k in range(BURST_REQUESTS):
            request = GetPose.Request(source='pose')
            request.stamps = [conv.ns_to_stamp(k + 1)]
            requests.append(request)
        futures = [client.get_pose_client.call_async(r) for r in requests]
        wait_for(executor, lambda: all(f.done() for f in futures), START_TIMEOUT_S,
                 lambda: f'{sum(f.done() for f in futures)} of {BURST_REQUESTS} answers')
        answers = [f.result() for f in futures]
        assert all(a.success and list(a.status) == [st.NO_DATA] for a in answers)
        assert [a.poses[0].header.stamp.nanosec for a in answers] == list(
            range(1, BURST_REQUESTS + 1))
    finally:
        code, _, err = stop(proc)
    assert code == 0, err


def test_a_renamed_node_offers_its_services_under_its_new_name(ros, tmp_path):
    node, executor = ros
    params = tmp_path / 'renamed.yaml'
    params.write_text('/robot1/left_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      '    gt:\n      topic: /gt\n')
    proc = start_node_process(params, '-r', '__node:=left_interp', '-r', '__ns:=/robot1')
    try:
        client = PoseInterpClient(node, executor, node_name='/robot1/left_interp')
        client.wait_for_services(START_TIMEOUT_S)
        response = client.get_pose('gt', [1])
        assert response.success and list(response.status) == [st.NO_DATA]
        # The graph (node names) is discovered separately from the services: wait for it.
        wait_for(executor, lambda: ('left_interp', '/robot1') in set(
            node.get_node_names_and_namespaces()), START_TIMEOUT_S,
            lambda: f'node /robot1/left_interp in the graph, got '
                    f'{node.get_node_names_and_namespaces()}')
    finally:
        code, _, err = stop(proc)
    assert code == 0, err


def test_a_remapped_source_topic_is_followed_by_the_samples_own_node(ros, tmp_path):
    # main() subscribes on a node of its own (ros/sample_loop.py); the node's namespace and the
    # command line's remappings must still decide the topic
    node, executor = ros
    params = tmp_path / 'remapped.yaml'
    params.write_text('/robot2/pose_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      '    gt:\n      topic: mocap/pose\n')
    proc = start_node_process(params, '-r', '__ns:=/robot2', '-r',
                              'mocap/pose:=/remapped/pose')
    try:
        client = PoseInterpClient(node, executor, node_name='/robot2/pose_interp')
        client.wait_for_services(START_TIMEOUT_S)
        pub = node.create_publisher(PoseStamped, '/remapped/pose',
                                    QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
                 'the node subscribed to /remapped/pose')
        wait_for(executor, lambda: ('pose_interp_samples', '/robot2') in set(
            node.get_node_names_and_namespaces()), START_TIMEOUT_S, 'the samples node')
        t0 = 1_700_000_000 * 10 ** 9
        for i in range(20):
            pub.publish(conv.pose_stamped(t0 + i * 10 ** 8, 'world', (0.1 * i, 0.0, 0.0),
                                          (0.0, 0.0, 0.0, 1.0)))
        wait_until_held(client, 'gt', t0 + 19 * 10 ** 8, START_TIMEOUT_S)
        p, _, status, _ = client.get_pose_arrays('gt', [t0 + 15 * 10 ** 8 + 5 * 10 ** 7])
        assert status[0] == st.OK and abs(p[0][0] - 1.55) < 1e-9
    finally:
        code, _, err = stop(proc)
    assert code == 0, err


def test_a_bad_parameter_file_refuses_to_start_naming_the_parameter(tmp_path):
    params = tmp_path / 'bad.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      '    gt:\n      topic: /gt\n      window_s: 30\n')
    proc = start_node_process(params)
    try:
        out, err = proc.communicate(timeout=START_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail('the node with a bad parameter file did not exit')
    assert proc.returncode == 1
    assert 'gt.window_s' in err and 'Traceback' not in err


def test_fr1_xyz_at_10hz_into_a_node_process_beats_lerp_slerp(ros, tmp_path, shared_data):
    from pose_interp.io.trajectory_files import read_trajectory
    node, executor = ros
    traj = read_trajectory(shared_data / 'tum_rgbd_fr1xyz_fr2desk'
                           / 'freiburg1_xyz-groundtruth.txt')
    t_all, p_all, q_all = traj.t_ns, traj.p_xyz, traj.q_xyzw
    keep = np.zeros(len(t_all), dtype=bool)
    keep[::10] = True   # 100 Hz ground truth -> 10 Hz
    t_s, p_s, q_s = t_all[keep], p_all[keep], q_all[keep]
    params = tmp_path / 'fr1.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      '    diagnostics_rate_hz: 0.0\n'
                      '    gt:\n      topic: /test/fr1_xyz\n      window_s: 120.0\n'
                      '      qos_depth: 10000\n')
    proc = start_node_process(params)
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        pub = node.create_publisher(PoseStamped, '/test/fr1_xyz',
                                    QoSProfile(depth=10000,
                                               reliability=ReliabilityPolicy.RELIABLE))
        wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
                 'the node subscribing')
        for i in range(len(t_s)):
            pub.publish(conv.pose_stamped(int(t_s[i]), 'world', p_s[i], q_s[i]))

        wait_until_held(client, 'gt', int(t_s[-1]), START_TIMEOUT_S)
        inside = ~keep & (t_all > t_s[0]) & (t_all < t_s[-1])
        t_eval = t_all[inside]
        p_n, q_n, status, response = client.get_pose_arrays('gt', t_eval)
        assert response.success and np.all(status == st.OK), response.message
        p_lin, q_lin = lerp_slerp(t_eval, t_s, p_s, q_s)
        e_node = np.sqrt(np.mean(np.sum((p_n - p_all[inside]) ** 2, axis=1)))
        e_lin = np.sqrt(np.mean(np.sum((p_lin - p_all[inside]) ** 2, axis=1)))
        r_node = np.sqrt(np.mean(so3.angle_between(q_n, q_all[inside]) ** 2))
        r_lin = np.sqrt(np.mean(so3.angle_between(q_lin, q_all[inside]) ** 2))
        assert e_node < 0.6 * e_lin, (e_node, e_lin)
        assert r_node <= r_lin, (r_node, r_lin)
    finally:
        code, _, err = stop(proc)
    assert code == 0, err


def test_a_second_node_of_the_same_name_refuses_to_start_and_the_first_keeps_serving(ros):
    """Two nodes of one name would answer get_pose in turn: the newcomer exits 1, one line."""
    node, executor = ros
    first = start_node_process(SHIPPED_YAML)
    second = None
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        second = start_node_process(SHIPPED_YAML)
        try:
            _, err2 = second.communicate(timeout=START_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            second.kill()
            _, err2 = second.communicate(timeout=STOP_TIMEOUT_S)
            _, _, err1 = stop(first)
            pytest.fail(f'the second node of the same name kept running:\n{err2}\nthe first:\n'
                        f'{err1}')
        assert second.returncode == 1, err2
        assert "another node named '/pose_interp' is already running" in err2
        assert 'Traceback' not in err2
        assert first.poll() is None
        assert client.get_pose('pose', [1]).success
    finally:
        code, _, err = stop(first)
    assert code == 0, err
    assert "another node named '/pose_interp' started after this one" in err  # the elder warned


def test_a_node_under_another_name_beside_it_starts(ros):
    node, executor = ros
    first = start_node_process(SHIPPED_YAML)
    second = None
    try:
        PoseInterpClient(node, executor).wait_for_services(START_TIMEOUT_S)
        second = start_node_process(SHIPPED_YAML, '-r', '__node:=other_interp')
        PoseInterpClient(node, executor, node_name='/other_interp').wait_for_services(
            START_TIMEOUT_S)
        # a while later both still run: only a namesake is refused
        deadline = time.monotonic() + OTHER_NAME_WATCH_S
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert second.poll() is None and first.poll() is None
    finally:
        if second is not None:
            code2, _, err2 = stop(second)
            assert code2 == 0, err2
        code, _, err = stop(first)
    assert code == 0, err


def _refused_at_start(proc: subprocess.Popen, what: str) -> str:
    """Wait (bounded) for a node process that must stop by itself with exit 1; its stderr."""
    try:
        _, err = proc.communicate(timeout=START_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate(timeout=STOP_TIMEOUT_S)
        pytest.fail(f'the node started with {what}:\n{err}')
    assert proc.returncode == 1, err
    assert 'Traceback' not in err
    return err


def _yaml_with(tmp_path: Path, old: str, new: str) -> Path:
    text = SHIPPED_YAML.read_text()
    assert old in text, old
    path = tmp_path / 'edited.yaml'
    path.write_text(text.replace(old, new, 1))
    return path


def test_a_misspelled_key_in_a_sources_block_is_refused_by_node_and_tool_alike(tmp_path):
    from pose_interp.config import load_parameter_file
    from pose_interp.core.errors import ConfigError

    params = _yaml_with(tmp_path, '      method: smoothing', '      methd: linear')
    err = _refused_at_start(start_node_process(params), 'odom.methd')
    assert "odom.methd (did you mean 'odom.method'?)" in err
    with pytest.raises(ConfigError, match=r"odom\.methd \(did you mean 'odom\.method'\?\)"):
        load_parameter_file(params)


def test_an_integer_for_a_double_is_refused_by_node_and_tool_alike(tmp_path):
    from pose_interp.config import load_parameter_file
    from pose_interp.core.errors import ConfigError

    text = SHIPPED_YAML.read_text()
    old = next(line for line in text.splitlines() if line.strip().startswith('window_s:'))
    params = _yaml_with(tmp_path, old, old.split(':')[0] + ': 30')
    err = _refused_at_start(start_node_process(params), 'an integer window_s')
    assert 'window_s' in err
    with pytest.raises(ConfigError, match=r'window_s must be a double: write 30\.0, not 30'):
        load_parameter_file(params)


def test_an_unknown_top_level_key_is_warned_about_by_node_and_tool_alike(ros, tmp_path):
    from pose_interp.config import load_parameter_file

    node, executor = ros
    params = _yaml_with(tmp_path, '    max_stamps:', '    max_stampz: 5\n    max_stamps:')
    warned = []
    load_parameter_file(params, warn=warned.append)
    assert len(warned) == 1 and "max_stampz (did you mean 'max_stamps'?)" in warned[0]
    proc = start_node_process(params)
    try:
        PoseInterpClient(node, executor).wait_for_services(START_TIMEOUT_S)
    finally:
        code, out, err = stop(proc)
    assert code == 0, err
    assert "max_stampz (did you mean 'max_stamps'?)" in out + err
