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
from pose_interp.io.stamps import NS_PER_S, seconds_text_from_ns  # noqa: E402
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


def _strict_json(text: str):
    """JSON as a strict parser reads it: a bare NaN or Infinity fails the test."""
    def refuse(name):
        raise AssertionError(f'not JSON: {name}')
    return json.loads(text, parse_constant=refuse)


def _nan(rows):
    return np.array([[np.nan if v is None else v for v in row] for row in rows], dtype=float)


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
    # past the int32 seconds of builtin_interfaces/Time: it wrapped to 1015.476 s and was OK
    (('get_pose', '--source', 'pose', '--at', '4294968311.476'), 'cannot be sent as a ROS Time'),
    (('get_pose', '--source', 'pose', '--at', '-1.5'), 'negative'),
    (('get_average', '--source', 'pose', '--at', '1.0', '4294968311.476'),
     "'4294968311.476': stamp 4294968311.476000000 s"),
    (('get_pose', '--source', 'pose', '--at', '-3', '--at-unit', 's'), 'negative'),
])
def test_bad_arguments_exit_2_before_any_wait(args, what):
    line = _one_error_line(call(*args), 2)
    assert what in line


@pytest.fixture(params=[''], ids=['none'])
def fed_node(tmp_path, request):
    """The node as a process with one PoseStamped source fed a helix; yields (t_ns, client)."""
    params = tmp_path / 'call.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [pose]\n'
                      '    pose:\n      topic: /call_test/pose\n      window_s: 1000.0\n'
                      f'      qos_depth: {SAMPLES + 10}\n{request.param}')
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
        answers[op] = _strict_json(proc.stdout)
    packed, single = answers['get_poses'], answers['get_pose']
    assert packed['service'] == '/pose_interp/get_poses'
    assert packed['message'] == single['message'] and 'OUT_OF_RANGE: 1' in packed['message']
    assert [r['t_ns'] for r in packed['poses']] == asked
    direct = client.get_poses('pose', asked, with_twist=True)
    assert [r['status'] for r in packed['poses']] == direct.status.tolist()
    for key in ('stamp', 'status', 'status_name', 'frame_id'):
        assert [r[key] for r in packed['poses']] == [r[key] for r in single['poses']], key
    # no pose past the data: null in the JSON (bare NaN is no JSON)
    assert packed['poses'][-1]['position_m'] == [None, None, None]
    for key in ('position_m', 'orientation_xyzw', 'linear_mps', 'angular_radps'):
        np.testing.assert_allclose(_nan([r[key] for r in packed['poses']]),
                                   _nan([r[key] for r in single['poses']]), rtol=0, atol=1e-12,
                                   equal_nan=True)
    np.testing.assert_array_equal(_nan([r['position_m'] for r in packed['poses']]), direct.p)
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


def test_client_refuses_a_stamp_time_cannot_carry(fed_node):
    from pose_interp.core.errors import OutOfRangeError

    t_ns, client = fed_node
    wrapped = 4294968311476000000  # sent as sec=4294968311, it arrived as 1015.476 s, OK
    for stamp in (wrapped, -1):
        with pytest.raises(OutOfRangeError, match='cannot be sent as a ROS Time'):
            client.get_pose('pose', [int(t_ns[3]), stamp])
        with pytest.raises(OutOfRangeError, match='cannot be sent as a ROS Time'):
            client.get_average(['pose'], int(t_ns[3]), stamp)
    # get_poses carries int64: the same stamp is asked and is out of range
    assert client.get_poses('pose', [wrapped]).status.tolist() == [st.OUT_OF_RANGE]


def test_node_refuses_a_negative_time_stamp(fed_node):
    from builtin_interfaces.msg import Time
    from pose_interp_interfaces.srv import GetAverage, GetPose

    from pose_interp.ros.client import call as call_service

    t_ns, client = fed_node
    request = GetPose.Request(source='pose')
    request.stamps = [conv.ns_to_stamp(int(t_ns[3])), Time(sec=-1, nanosec=500_000_000)]
    response = call_service(client.executor, client.get_pose_client, request)
    assert not response.success
    assert 'stamps[1]' in response.message and 'negative' in response.message
    request = GetAverage.Request(sources=['pose'])
    request.start = Time(sec=-5, nanosec=0)
    request.end = conv.ns_to_stamp(int(t_ns[3]))
    response = call_service(client.executor, client.get_average_client, request)
    assert not response.success and response.message.startswith('start: stamp -5.0')


def test_at_integer_seconds_follow_the_interpolate_rule(fed_node):
    t_ns, client = fed_node
    seconds = str(int(t_ns[25]) // 10**9)  # 1700000002: inside the data as seconds
    for op in ('get_pose', 'get_poses'):
        line = _one_error_line(call(op, '--source', 'pose', '--at', seconds, '--timeout',
                                    CALL_TIMEOUT_S), 2)
        assert 'fit it as s: pass --at-unit s' in line, line
    proc = call('get_pose', '--source', 'pose', '--at', seconds, '--at-unit', 's', '--json',
                '--timeout', CALL_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    assert _strict_json(proc.stdout)['poses'][0]['t_ns'] == int(seconds) * 10**9
    # --at-unit ns keeps nanoseconds: answered, out of range, exit 1
    proc = call('get_pose', '--source', 'pose', '--at', seconds, '--at-unit', 'ns',
                '--timeout', CALL_TIMEOUT_S)
    assert proc.returncode == 1 and 'OUT_OF_RANGE' in proc.stdout, proc.stderr


def test_twist_table_without_json(fed_node):
    t_ns, client = fed_node
    stamp = int(t_ns[10]) + 30_000_000
    proc = call('get_pose', '--source', 'pose', '--at', seconds_text_from_ns(stamp), '--twist',
                '--timeout', CALL_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    header, row = proc.stdout.splitlines()[:2]
    assert header.split()[-6:] == ['vx', 'vy', 'vz', 'wx', 'wy', 'wz']
    response = client.get_pose('pose', [stamp], with_twist=True)
    linear = response.twists[0].linear
    assert [float(v) for v in row.split()[-6:-3]] == pytest.approx(
        [linear.x, linear.y, linear.z], abs=1e-4)


EXTRAPOLATING = '      extrapolation: {}\n      max_extrapolation_s: 1.0\n'


@pytest.mark.parametrize('fed_node', [EXTRAPOLATING.format('hold'),
                                      EXTRAPOLATING.format('linear')],
                         ids=['hold', 'linear'], indirect=True)
def test_node_get_poses_far_stamps_are_out_of_range(fed_node):
    t_ns, client = fed_node
    # -8e18 came back EXTRAPOLATED with a pose (linear: x = 4.37e9 m): the int64 distance wrapped
    far = [-8 * 10**18, -(2**63), 2**63 - 1]
    answer = client.get_poses('pose', [*far, int(t_ns[-1]) + 500_000_000])
    assert answer.response.success, answer.response.message
    assert answer.status.tolist() == [st.OUT_OF_RANGE] * 3 + [st.EXTRAPOLATED]
    assert np.all(np.isnan(answer.p[:3])) and np.all(np.isfinite(answer.p[3]))


def test_node_and_offline_l1_flag_the_same_outliers(fed_node, tmp_path):
    from pose_interp.core import so3
    from pose_interp.io.trajectory_files import write_tum

    t_ns, client = fed_node
    # after the helix, a body speeding up along x: about its median, the fast end's samples
    # look like outliers (2 of 50 without the stamps, 0 about the motion)
    s = np.arange(SAMPLES) * 0.1
    t = int(t_ns[-1]) + NS_PER_S + (s * NS_PER_S).astype(np.int64)
    p = np.stack([s**2, np.zeros_like(s), np.zeros_like(s)], axis=1)
    q = so3.exp(np.stack([np.zeros_like(s), np.zeros_like(s), 0.5 * s], axis=1))
    pub = client.node.create_publisher(PoseStamped, '/call_test/pose',
                                       publisher_profile(SAMPLES + 10))
    wait_for(client.executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
             'the node to subscribe')
    for k in range(SAMPLES):
        pub.publish(conv.pose_stamped(int(t[k]), 'map', p[k], q[k]))
    wait_until_held(client, 'pose', int(t[-1]), START_TIMEOUT_S)
    trajectory = write_tum(tmp_path / 'speeding.txt', t, p, q)
    node = client.get_average(['pose'], int(t[0]), int(t[-1]), method='l1')
    assert node.success, node.message
    proc = subprocess.run([str(cli_exe()), 'average', str(trajectory), '--start', str(t[0]),
                           '--end', str(t[-1]), '--method', 'l1', '--json'], capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    offline = json.loads(proc.stdout)
    assert offline['samples'] == SAMPLES
    # one rule: the window's stamps go with its samples in the node too
    assert (node.samples_used, node.outliers) == (offline['samples_used'], offline['outliers'])
    position = node.pose.pose.pose.position
    assert [position.x, position.y, position.z] == pytest.approx(offline['p_xyz'], abs=1e-6)
