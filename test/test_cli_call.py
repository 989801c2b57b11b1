"""
``pose-interp call`` against the real node started as a process, and against no node.

Every process runs in this test run's ROS domain with LOCALHOST discovery (conftest), and is
bounded (subprocess timeouts; the node is stopped by SIGINT, killed after a timeout).
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402

from pose_interp.core import status as st  # noqa: E402
from pose_interp.io.stamps import seconds_text_from_ns  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402
from pose_interp.ros.qos import publisher_profile  # noqa: E402

from helpers import (  # noqa: E402
    cli_exe,
    client_node,
    helix_samples,
    start_node_process,
    stop_process,
    wait_until_held,
)

START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 5.0
# The call's own wait for the node; the subprocess bound is above it.
CALL_TIMEOUT_S = 10.0
RUN_TIMEOUT_S = 60
SAMPLES = 50


def call(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), 'call', *map(str, args)], capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S)


def _one_error_line(proc: subprocess.CompletedProcess, code: int) -> str:
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert 'Traceback' not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_no_node_is_one_line_and_bounded():
    proc = call('get_pose', '--source', 'pose', '--at', '1.5', '--timeout', '1')
    line = _one_error_line(proc, 3)
    assert 'no pose_interp node answers at /pose_interp within 1.0 s' in line
    assert 'ROS_DOMAIN_ID=' in line


@pytest.mark.parametrize('args, what', [
    (('get_pose', '--at', '1.5'), 'needs one --source'),
    (('get_pose', '--source', 'pose'), 'needs --at'),
    (('get_pose', '--source', 'pose', '--at', '1.5x'), "--at '1.5x'"),
    (('get_average', '--source', 'pose', '--at', '1', '2', '3'), 'START END'),
    (('reset', '--source', 'pose'), 'reset takes no'),
])
def test_bad_arguments_exit_2_before_any_wait(args, what):
    line = _one_error_line(call(*args), 2)
    assert what in line


@pytest.fixture
def fed_node(tmp_path):
    """The node as a process with one PoseStamped source fed a helix; yields (t_ns, client)."""
    params = tmp_path / 'call.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [pose]\n'
                      '    pose:\n      topic: /call_test/pose\n      window_s: 1000.0\n'
                      f'      qos_depth: {SAMPLES + 10}\n')
    proc = start_node_process(params)
    try:
        with client_node('pose_interp_call_test') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(START_TIMEOUT_S)
            pub = node.create_publisher(PoseStamped, '/call_test/pose',
                                        publisher_profile(SAMPLES + 10))
            wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
                     'the node to subscribe')
            t_ns, p, q = helix_samples(SAMPLES)
            for k in range(SAMPLES):
                pub.publish(conv.pose_stamped(int(t_ns[k]), 'map', p[k], q[k]))
            wait_until_held(client, 'pose', int(t_ns[-1]), START_TIMEOUT_S)
            yield t_ns, client
    finally:
        code, _, err, stopped = stop_process(proc, STOP_TIMEOUT_S)
        assert stopped and code == 0, err


def test_get_pose_json_and_table_match_the_client(fed_node):
    t_ns, client = fed_node
    asked = [int(t_ns[3]) + 12_345, int(t_ns[20]) + 50_000_000, int(t_ns[-1]) + 10**10]
    p, q, status, _ = client.get_pose_arrays('pose', asked)
    # Seconds for two stamps, nanoseconds for the third: both forms are read exactly.
    tokens = [seconds_text_from_ns(asked[0]), seconds_text_from_ns(asked[1]), str(asked[2])]
    proc = call('get_pose', '--source', 'pose', '--at', *tokens, '--json', '--timeout',
                CALL_TIMEOUT_S)
    assert proc.returncode == 1, proc.stderr  # the last stamp is past the data
    answer = json.loads(proc.stdout)
    assert [r['t_ns'] for r in answer['poses']] == asked
    assert [r['status'] for r in answer['poses']] == status.tolist()
    assert answer['poses'][2]['status_name'] == 'OUT_OF_RANGE'
    np.testing.assert_array_equal([r['position_m'] for r in answer['poses'][:2]], p[:2])
    np.testing.assert_array_equal([r['orientation_xyzw'] for r in answer['poses'][:2]], q[:2])
    table = call('get_pose', '--source', 'pose', '--at', tokens[0], '--timeout', CALL_TIMEOUT_S)
    assert table.returncode == 0, table.stderr
    row = table.stdout.splitlines()[1].split()
    assert row[0] == tokens[0] and row[1] == 'OK'
    assert float(row[2]) == pytest.approx(p[0, 0], abs=1e-4)


def test_get_poses_prints_what_get_pose_prints(fed_node):
    t_ns, client = fed_node
    asked = [int(t_ns[3]) + 12_345, int(t_ns[20]) + 50_000_000, int(t_ns[-1]) + 10**10]
    tokens = [seconds_text_from_ns(asked[0]), seconds_text_from_ns(asked[1]), str(asked[2])]
    answers = {}
    for op in ('get_pose', 'get_poses'):
        proc = call(op, '--source', 'pose', '--at', *tokens, '--twist', '--json', '--timeout',
                    CALL_TIMEOUT_S)
        assert proc.returncode == 1, proc.stderr  # the last stamp is past the data
        answers[op] = json.loads(proc.stdout)
    packed, single = answers['get_poses'], answers['get_pose']
    assert packed['service'] == '/pose_interp/get_poses'
    assert packed['message'] == single['message'] and 'OUT_OF_RANGE: 1' in packed['message']
    assert [r['t_ns'] for r in packed['poses']] == asked
    direct = client.get_poses('pose', asked, with_twist=True)
    assert [r['status'] for r in packed['poses']] == direct.status.tolist()
    for key in ('stamp', 'status', 'status_name', 'frame_id'):
        assert [r[key] for r in packed['poses']] == [r[key] for r in single['poses']], key
    for key in ('position_m', 'orientation_xyzw', 'linear_mps', 'angular_radps'):
        np.testing.assert_allclose([r[key] for r in packed['poses']],
                                   [r[key] for r in single['poses']], rtol=0, atol=1e-12,
                                   equal_nan=True)
    np.testing.assert_array_equal([r['position_m'] for r in packed['poses']], direct.p)
    table = call('get_poses', '--source', 'pose', '--at', tokens[0], '--timeout',
                 CALL_TIMEOUT_S)
    assert table.returncode == 0, table.stderr
    row = table.stdout.splitlines()[1].split()
    assert row[0] == tokens[0] and row[1] == 'OK'
    assert float(row[2]) == pytest.approx(direct.p[0, 0], abs=1e-4)


def test_unknown_source_get_average_get_poses_and_reset(fed_node):
    t_ns, client = fed_node
    line = _one_error_line(call('get_pose', '--source', 'nope', '--at', '1.5', '--timeout',
                                CALL_TIMEOUT_S), 2)
    assert '/pose_interp/get_pose' in line and 'nope' in line
    start, end = seconds_text_from_ns(int(t_ns[10])), seconds_text_from_ns(int(t_ns[20]))
    avg = call('get_average', '--source', 'pose', '--at', start, end, '--json', '--timeout',
               CALL_TIMEOUT_S)
    assert avg.returncode == 0, avg.stderr
    record = json.loads(avg.stdout)
    direct = client.get_average(['pose'], int(t_ns[10]), int(t_ns[20]))
    assert record['samples_used'] == direct.samples_used == 11
    assert record['position_m'] == pytest.approx(
        [direct.pose.pose.pose.position.x, direct.pose.pose.pose.position.y,
         direct.pose.pose.pose.position.z], abs=0.0)
    line = _one_error_line(call('get_poses', '--source', 'nope', '--at', start, '--timeout',
                                CALL_TIMEOUT_S), 2)
    assert '/pose_interp/get_poses' in line and "unknown source 'nope'" in line
    reset = call('reset', '--timeout', CALL_TIMEOUT_S)
    assert reset.returncode == 0, reset.stderr
    assert client.get_pose('pose', [int(t_ns[5])]).status.tolist() == [st.NO_DATA]
