"""
The packed service ``get_poses`` (GetPoses) beside ``get_pose``: the same answer as flat arrays.

In-process (real rclpy and DDS, a private Context per test, the node and a driver on one
executor) and against the node started as a process. Every comparison is against ``get_pose``
answering the same request in the same state: statuses and messages equal, poses and twists
within 1e-12, refusals word for word.
"""

from __future__ import annotations

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from pose_interp_interfaces.srv import GetPose, GetPoses  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from test_node import one_source  # noqa: E402

from pose_interp.core import status as st  # noqa: E402
from pose_interp.core.spline import PoseSpline  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402

from helpers import (  # noqa: E402
    NS_PER_S,
    T0_NS,
    client_node,
    helix_samples,
    start_node_process,
    stop_process,
    wait_until_held,
)

TOLERANCE = 1e-12
START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 5.0


def pose_answer(client: PoseInterpClient, source: str, t_ns, method: str = '',
                with_twist: bool = False):
    """get_pose's answer as arrays: ``(p, q, status, v, w, frame_ids, response)``."""
    response = client.get_pose(source, t_ns, method, with_twist)
    rows = [conv.pose_tuple(m.pose) for m in response.poses]
    p = np.array([r[0] for r in rows], dtype=float).reshape(-1, 3)
    q = np.array([r[1] for r in rows], dtype=float).reshape(-1, 4)
    v = w = None
    if with_twist:
        v = np.array([(t.linear.x, t.linear.y, t.linear.z) for t in response.twists],
                     dtype=float).reshape(-1, 3)
        w = np.array([(t.angular.x, t.angular.y, t.angular.z) for t in response.twists],
                     dtype=float).reshape(-1, 3)
    frames = {m.header.frame_id for m in response.poses}
    return p, q, np.asarray(response.status, dtype=np.uint8), v, w, frames, response


def assert_same_answer(client: PoseInterpClient, source: str, t_ns, method: str = '',
                       with_twist: bool = False):
    """get_poses and get_pose agree on ``t_ns``; returns the packed answer."""
    p, q, status, v, w, frames, response = pose_answer(client, source, t_ns, method,
                                                       with_twist)
    packed = client.get_poses(source, t_ns, method, with_twist)
    assert packed.response.success == response.success
    assert packed.response.message == response.message
    assert packed.status.dtype == np.uint8
    np.testing.assert_array_equal(packed.status, status)
    assert packed.p.shape == p.shape and packed.q.shape == q.shape
    np.testing.assert_allclose(packed.p, p, rtol=0, atol=TOLERANCE, equal_nan=True)
    np.testing.assert_allclose(packed.q, q, rtol=0, atol=TOLERANCE, equal_nan=True)
    if with_twist:
        np.testing.assert_allclose(packed.v, v, rtol=0, atol=TOLERANCE, equal_nan=True)
        np.testing.assert_allclose(packed.w, w, rtol=0, atol=TOLERANCE, equal_nan=True)
    else:
        assert packed.v is None and packed.w is None
        assert len(packed.response.linear) == 0 and len(packed.response.angular) == 0
    if len(status):
        assert frames == {packed.response.frame_id}
    return packed


def test_get_poses_answers_as_get_pose_on_every_status_and_path(make_harness, rng):
    h = make_harness(one_source(extrapolation='hold', max_extrapolation_s=0.5, max_gap_s=0.5))
    t_ns, p, q = helix_samples(80)
    gap = (t_ns > T0_NS + 3 * NS_PER_S) & (t_ns < T0_NS + 4 * NS_PER_S)
    h.feed('a', '/test/a', t_ns[~gap], p[~gap], q[~gap])
    inside = rng.integers(int(t_ns[0]), int(t_ns[-1]), 300)
    stamps = np.concatenate([
        inside,
        [T0_NS + int(3.5 * NS_PER_S)] * 3,                        # IN_GAP, repeated
        [int(t_ns[-1]) + NS_PER_S // 10],                         # EXTRAPOLATED (hold)
        [int(t_ns[-1]) + 2 * NS_PER_S, int(t_ns[0]) - NS_PER_S],  # OUT_OF_RANGE both ends
        t_ns[:5],                                                 # on the samples
    ])
    rng.shuffle(stamps)  # any order
    packed = assert_same_answer(h.client, 'a', stamps, with_twist=True)
    codes = set(packed.status.tolist())
    assert codes == {st.OK, st.IN_GAP, st.EXTRAPOLATED, st.OUT_OF_RANGE}, codes
    assert packed.response.frame_id == 'world'
    assert np.all(np.isnan(packed.p[packed.status == st.OUT_OF_RANGE]))
    assert 'IN_GAP: 3' in packed.response.message
    # a few stamps take the store's scalar path, many its array path: both agree
    for count in (1, 2, 4, 5):
        assert_same_answer(h.client, 'a', stamps[:count], with_twist=True)
        assert_same_answer(h.client, 'a', stamps[:count])
    # another method than the source's
    assert_same_answer(h.client, 'a', stamps, method='linear')
    assert_same_answer(h.client, 'a', stamps[:3], method='shoemake', with_twist=True)
    # no stamps: success, empty arrays
    empty = assert_same_answer(h.client, 'a', np.empty(0, dtype=np.int64))
    assert empty.response.success and empty.p.shape == (0, 3) and empty.q.shape == (0, 4)


def test_get_poses_matches_the_core_exactly_on_a_real_recording(make_harness, shared_data):
    from pose_interp.io.trajectory_files import read_trajectory
    traj = read_trajectory(shared_data / 'euroc_v102' / 'V102_groundtruth.csv')
    keep = slice(0, 6000, 20)  # 30 s of the 200 Hz ground truth at 10 Hz
    t_s, p_s, q_s = traj.t_ns[keep], traj.p_xyz[keep], traj.q_xyzw[keep]
    h = make_harness(one_source(window_s=120.0))
    h.feed('a', '/test/a', t_s, p_s, q_s)
    t_eval = traj.t_ns[(traj.t_ns > t_s[0]) & (traj.t_ns < t_s[-1])]
    packed = assert_same_answer(h.client, 'a', t_eval)
    assert np.all(packed.status == st.OK)
    # the node holds what it was sent: its answer is the core's own on those samples
    spline = PoseSpline(t_s, p_s, q_s, method='spline')
    p_ref, q_ref = spline.evaluate(t_eval)
    np.testing.assert_allclose(packed.p, p_ref, rtol=0, atol=1e-9)
    sign = np.sign(np.sum(packed.q * q_ref, axis=1))[:, None]
    np.testing.assert_allclose(packed.q * sign, q_ref, rtol=0, atol=1e-9)


def test_get_poses_refuses_as_get_pose_does(make_harness):
    h = make_harness(dict(one_source(), max_stamps=10))
    t_ns, p, q = helix_samples(20)
    h.feed('a', '/test/a', t_ns, p, q)
    cases = [('nope', t_ns[:2], ''), ('a', t_ns[:2], 'cubic?'), ('a', t_ns[:11], '')]
    for source, stamps, method in cases:
        response = h.client.get_pose(source, stamps, method)
        packed = h.client.get_poses(source, stamps, method)
        assert not response.success and not packed.response.success
        assert packed.response.message == response.message
        assert packed.p.shape == (0, 3) and packed.status.shape == (0,)
    messages = [h.client.get_poses(s, t, m).response.message for s, t, m in cases]
    assert "unknown source 'nope'; configured: a" in messages[0]
    assert "unknown method 'cubic?'" in messages[1]
    assert '11 stamps requested; at most max_stamps=10' in messages[2]
    # exactly max_stamps is served
    assert h.client.get_poses('a', t_ns[:10]).response.success


def test_get_poses_of_a_source_without_data_is_no_data(make_harness):
    h = make_harness(one_source())
    packed = assert_same_answer(h.client, 'a', [T0_NS, T0_NS + 1, T0_NS + 2, T0_NS + 3,
                                                T0_NS + 4], with_twist=True)
    assert packed.response.success and np.all(packed.status == st.NO_DATA)
    assert np.all(np.isnan(packed.p)) and np.all(np.isnan(packed.v))
    assert 'at least 2 are needed' in packed.response.message


def test_get_poses_in_process_handler_takes_a_plain_request(make_harness):
    """The callback itself, as the service loop calls it: the fields are packed arrays."""
    h = make_harness(one_source())
    t_ns, p, q = helix_samples(20)
    h.feed('a', '/test/a', t_ns, p, q)
    request = GetPoses.Request(source='a', stamps_ns=[int(t) for t in t_ns[2:12]],
                               with_twist=True)
    response = h.node.pose_services.get_poses(request, GetPoses.Response())
    assert response.success, response.message
    assert response.positions.typecode == 'd' and len(response.positions) == 30
    assert len(response.orientations) == 40 and len(response.linear) == 30
    assert list(response.status) == [st.OK] * 10
    request = GetPose.Request(source='a', stamps=[conv.ns_to_stamp(int(t)) for t in t_ns[2:12]])
    answer = h.node.pose_services.get_pose(request, GetPose.Response())
    expected = [v for m in answer.poses for v in conv.pose_tuple(m.pose)[0]]
    np.testing.assert_allclose(np.asarray(response.positions), expected, rtol=0,
                               atol=TOLERANCE)


def test_the_node_process_serves_get_poses_as_get_pose(tmp_path, shared_data):
    from pose_interp.io.trajectory_files import read_trajectory
    traj = read_trajectory(shared_data / 'tum_rgbd_fr1xyz_fr2desk'
                           / 'freiburg1_xyz-groundtruth.txt')
    t_s, p_s, q_s = traj.t_ns[::10], traj.p_xyz[::10], traj.q_xyzw[::10]
    params = tmp_path / 'packed.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      '    diagnostics_rate_hz: 0.0\n'
                      '    gt:\n      topic: /test/packed\n      window_s: 120.0\n'
                      '      qos_depth: 10000\n')
    proc = start_node_process(params)
    try:
        with client_node('pose_interp_packed_test') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(START_TIMEOUT_S)
            types = dict(node.get_service_names_and_types())
            assert types['/pose_interp/get_poses'] == ['pose_interp_interfaces/srv/GetPoses']
            pub = node.create_publisher(PoseStamped, '/test/packed', QoSProfile(
                depth=10000, reliability=ReliabilityPolicy.RELIABLE))
            wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
                     'the node subscribing')
            for i in range(len(t_s)):
                pub.publish(conv.pose_stamped(int(t_s[i]), 'world', p_s[i], q_s[i]))
            wait_until_held(client, 'gt', int(t_s[-1]), START_TIMEOUT_S)
            t_eval = np.concatenate([traj.t_ns, [int(t_s[-1]) + NS_PER_S]])
            packed = assert_same_answer(client, 'gt', t_eval, with_twist=True)
            assert np.count_nonzero(packed.status == st.OK) > 0.9 * len(t_eval)
            assert packed.status[-1] == st.OUT_OF_RANGE
            # the client that waits on its one client (call_direct) gets the same answer
            direct = PoseInterpClient(node, executor, direct=True)
            direct.wait_for_services(START_TIMEOUT_S)
            again = direct.get_poses('gt', t_eval)
            np.testing.assert_array_equal(again.status, packed.status)
            np.testing.assert_array_equal(again.p, packed.p)
            direct.destroy()
    finally:
        code, _, err, stopped = stop_process(proc, STOP_TIMEOUT_S)
    assert stopped and code == 0, err
    assert 'Traceback' not in err
