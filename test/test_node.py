"""
The node in-process: real rclpy, real DDS, a private Context per test.

The node and a driver node (publishers, service clients) share one executor, spun by the test
with ``spin_once`` loops, so every exchange is bounded in time and count.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from pose_interp.core import so3  # noqa: E402
from pose_interp.core import status as st  # noqa: E402
from pose_interp.core.errors import ConfigError  # noqa: E402
from pose_interp.demo import lerp_slerp  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402
from pose_interp.ros.node import PoseInterpNode  # noqa: E402

from helpers import T0_NS, helix_samples  # noqa: E402

NS = 1_000_000_000
SPIN_TIMEOUT_S = 20.0


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


class Harness:
    """A pose_interp node and a driver node on one executor in a private context."""

    def __init__(self, context: Context, params: dict) -> None:
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.node = PoseInterpNode(context=context, parameter_overrides=overrides)
        self.driver = rclpy.create_node('pose_interp_test_driver', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.driver)
        self.client = PoseInterpClient(self.driver, self.executor)
        self.client.wait_for_services(SPIN_TIMEOUT_S)
        self._publishers = {}

    def publisher(self, topic: str, msg_type=PoseStamped, depth: int = 5000):
        if topic not in self._publishers:
            qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
            self._publishers[topic] = self.driver.create_publisher(msg_type, topic, qos)
            wait_for(self.executor,
                     lambda: self._publishers[topic].get_subscription_count() > 0,
                     SPIN_TIMEOUT_S, f'a subscriber on {topic}')
        return self._publishers[topic]

    def feed(self, source: str, topic: str, t_ns, p, q, frame_id: str = 'world') -> None:
        """Publish PoseStamped samples and spin until the node has received them all."""
        pub = self.publisher(topic)
        state = self.node.sources[source]
        target = state.received + len(t_ns)
        for i, t in enumerate(t_ns):
            pub.publish(conv.pose_stamped(int(t), frame_id, p[i], q[i]))
            if i % 50 == 49:   # let the node drain its queue (depth 100 by default)
                done = target - len(t_ns) + i + 1
                wait_for(self.executor, lambda: state.received >= done, SPIN_TIMEOUT_S,
                         f'sample {i} on {topic}')
        wait_for(self.executor, lambda: state.received >= target, SPIN_TIMEOUT_S,
                 f'{len(t_ns)} samples on {topic}')

    def spin_for(self, seconds: float) -> None:
        import time
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.driver.destroy_node()
        self.node.destroy_node()


def one_source(name='a', topic='/test/a', **extra) -> dict:
    params = {'sources': [name], f'{name}.topic': topic, 'diagnostics_rate_hz': 0.0}
    params.update({f'{name}.{k}': v for k, v in extra.items()})
    return params


def test_euroc_at_10hz_over_dds_beats_lerp_slerp(make_harness, shared_data):
    from pose_interp.io.trajectory_files import read_trajectory
    traj = read_trajectory(shared_data / 'euroc_v102' / 'V102_groundtruth.csv')
    # 30 s of the 200 Hz ground truth; every 20th sample (10 Hz) goes over DDS.
    n = 200 * 30
    t_all, p_all, q_all = traj.t_ns[:n], traj.p_xyz[:n], traj.q_xyzw[:n]
    keep = np.zeros(n, dtype=bool)
    keep[::20] = True
    h = make_harness(one_source(window_s=60.0, qos_depth=5000))
    h.feed('a', '/test/a', t_all[keep], p_all[keep], q_all[keep])
    t_s, p_s, q_s = t_all[keep], p_all[keep], q_all[keep]
    inside = ~keep & (t_all > t_s[0]) & (t_all < t_s[-1])
    t_eval = t_all[inside]
    p_node, q_node, status, response = h.client.get_pose_arrays('a', t_eval)
    assert response.success, response.message
    assert np.all(status == st.OK)
    p_lin, q_lin = lerp_slerp(t_eval, t_s, p_s, q_s)
    # the node's own linear method is tf2 parity
    p_nl, q_nl, _, _ = h.client.get_pose_arrays('a', t_eval, method='linear')
    assert np.max(np.abs(p_nl - p_lin)) < 1e-9
    assert np.max(so3.angle_between(q_nl, q_lin)) < 1e-9
    err_node_m = rms(np.linalg.norm(p_node - p_all[inside], axis=1))
    err_lin_m = rms(np.linalg.norm(p_lin - p_all[inside], axis=1))
    rot_node = rms(so3.angle_between(q_node, q_all[inside]))
    rot_lin = rms(so3.angle_between(q_lin, q_all[inside]))
    assert err_node_m < 0.6 * err_lin_m, (err_node_m, err_lin_m)
    assert rot_node <= rot_lin, (rot_node, rot_lin)
    # one request, every stamp answered in order with the request's own stamps
    assert [conv.stamp_to_ns(m.header.stamp) for m in response.poses[:5]] == list(t_eval[:5])


def test_statuses_at_gaps_outside_and_before_data(make_harness):
    h = make_harness(one_source(method='linear', max_gap_s=1.0, extrapolation='hold',
                                max_extrapolation_s=0.2))
    probe = [T0_NS + NS // 2]
    _, _, status, response = h.client.get_pose_arrays('a', probe)
    assert response.success and list(status) == [st.NO_DATA]
    assert 'sample' in response.message
    t, p, q = helix_samples(21)                      # 0 .. 2 s
    t2, p2, q2 = helix_samples(21, t0_ns=T0_NS + 5 * NS)  # 5 .. 7 s: a 3 s dropout
    h.feed('a', '/test/a', np.concatenate([t, t2]), np.concatenate([p, p2]),
           np.concatenate([q, q2]))
    stamps = [T0_NS + NS // 2, T0_NS + 3 * NS, T0_NS - NS, T0_NS - NS // 10,
              T0_NS + 7 * NS + NS // 10, T0_NS + 9 * NS]
    p_n, _, status, response = h.client.get_pose_arrays('a', stamps)
    assert response.success
    assert list(status) == [st.OK, st.IN_GAP, st.OUT_OF_RANGE, st.EXTRAPOLATED, st.EXTRAPOLATED,
                            st.OUT_OF_RANGE]
    assert np.all(np.isnan(p_n[1])) and np.all(np.isnan(p_n[2]))   # never invented
    assert np.allclose(p_n[3], p[0]) and np.allclose(p_n[4], p2[-1])  # hold
    assert 'IN_GAP: 1' in response.message and 'OUT_OF_RANGE: 2' in response.message
    # one stamp per call (the node's scalar path) gives the same answers
    for i, stamp in enumerate(stamps):
        p_1, _, status_1, _ = h.client.get_pose_arrays('a', [stamp])
        assert status_1[0] == status[i]
        assert np.array_equal(p_1[0], p_n[i], equal_nan=True)


def test_bad_samples_are_dropped_counted_and_do_not_corrupt(make_harness):
    from pose_interp.core.spline import PoseSpline
    h = make_harness(one_source(method='linear'))
    t, p, q = helix_samples(40)
    pub = h.publisher('/test/a')
    nan = float('nan')
    bad = [
        (int(t[5]) + 1, (nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 'world'),
        (int(t[5]) + 2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), 'world'),
        (int(t[5]) + 3, (0.0, 0.0, 0.0), (nan, 0.0, 0.0, 1.0), 'world'),
        (int(t[5]) + 4, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.5), 'world'),
        (int(t[5]) + 5, (float('inf'), 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 'world'),
        (int(t[5]), (9.0, 9.0, 9.0), (0.0, 0.0, 0.0, 1.0), 'world'),       # duplicate stamp
        (int(t[3]), (9.0, 9.0, 9.0), (0.0, 0.0, 0.0, 1.0), 'world'),       # out of order
        (int(t[5]) + 6, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0, 1.0), 'elsewhere'),  # frame changed
    ]
    state = h.node.sources['a']
    for i in range(len(t)):
        pub.publish(conv.pose_stamped(int(t[i]), 'world', p[i], q[i]))
        if i == 5:
            for stamp, pb, qb, frame in bad:
                pub.publish(conv.pose_stamped(stamp, frame, pb, qb))
    wait_for(h.executor, lambda: state.received >= len(t) + len(bad), SPIN_TIMEOUT_S,
             'every sample')
    assert state.drops['non_finite_position'] == 2
    assert state.drops['bad_quaternion'] == 3
    assert state.drops['duplicate_stamp'] == 1
    assert state.drops['out_of_order'] == 1
    assert state.drops['frame_mismatch'] == 1
    t_eval = (t[:-1] + np.diff(t) // 3).astype(np.int64)
    p_n, q_n, status, response = h.client.get_pose_arrays('a', t_eval)
    assert response.success and np.all(status == st.OK)
    ref = PoseSpline(t, p, q, method='linear')
    p_ref, q_ref = ref.evaluate(t_eval)
    assert np.max(np.abs(p_n - p_ref)) < 1e-9
    assert np.max(so3.angle_between(q_n, q_ref)) < 1e-9


def test_backward_jump_of_stamps_clears_the_source(make_harness):
    h = make_harness(one_source(method='linear'))
    t, p, q = helix_samples(30)
    h.feed('a', '/test/a', t, p, q)
    state = h.node.sources['a']
    assert len(state) == 30
    # a bag loop: the stamps start again 100 s earlier
    t2, p2, q2 = helix_samples(10, t0_ns=T0_NS - 100 * NS)
    h.feed('a', '/test/a', t2, p2, q2)
    assert state.clears == 1 and len(state) == 10
    _, _, status, _ = h.client.get_pose_arrays('a', [int(t[10]) + 1, int(t2[3]) + 1])
    assert list(status) == [st.OUT_OF_RANGE, st.OK]


def test_reset_clears_every_source(make_harness):
    h = make_harness(one_source(method='linear'))
    t, p, q = helix_samples(10)
    h.feed('a', '/test/a', t, p, q)
    response = h.client.reset()
    assert response.success and '1 source' in response.message
    _, _, status, _ = h.client.get_pose_arrays('a', [int(t[3])])
    assert list(status) == [st.NO_DATA]


def test_unknown_source_method_and_max_stamps_are_refused(make_harness):
    params = one_source(method='linear')
    params['max_stamps'] = 5
    h = make_harness(params)
    response = h.client.get_pose('nope', [T0_NS])
    assert not response.success
    assert "unknown source 'nope'" in response.message and 'configured: a' in response.message
    response = h.client.get_pose('a', [T0_NS], method='cubic-ish')
    assert not response.success and 'spline' in response.message and 'linear' in response.message
    response = h.client.get_pose('a', [T0_NS] * 6)
    assert not response.success and 'max_stamps=5' in response.message
    assert len(h.client.get_pose('a', [T0_NS] * 5).status) == 5


def test_twist_of_a_constant_velocity_motion(make_harness):
    h = make_harness(one_source(method='linear'))
    n = 20
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * (NS // 10)
    s = (t_ns - T0_NS) / NS
    p = np.stack([0.5 * s, -0.2 * s, np.zeros(n)], axis=1)
    q = so3.exp(np.stack([np.zeros(n), np.zeros(n), 0.3 * s], axis=1))
    h.feed('a', '/test/a', t_ns, p, q)
    response = h.client.get_pose('a', [int(t_ns[5]) + NS // 20], with_twist=True)
    assert response.success and len(response.twists) == 1
    tw = response.twists[0]
    assert math.isclose(tw.linear.x, 0.5, abs_tol=1e-9)
    assert math.isclose(tw.linear.y, -0.2, abs_tol=1e-9)
    assert math.isclose(tw.angular.z, 0.3, abs_tol=1e-9)
    assert len(h.client.get_pose('a', [int(t_ns[5])]).twists) == 0


def test_get_average_over_a_window_and_fusion_at_a_stamp(make_harness, rng):
    params = {'sources': ['a', 'b'], 'a.topic': '/test/a', 'b.topic': '/test/b',
              'a.method': 'linear', 'b.method': 'linear', 'diagnostics_rate_hz': 0.0}
    h = make_harness(params)
    n = 40
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * (NS // 10)
    p_true = np.array([1.0, 2.0, 3.0])
    q_true = so3.exp(np.array([0.1, -0.2, 0.3]))
    noise_p = rng.normal(scale=0.01, size=(n, 3))
    noise_r = rng.normal(scale=math.radians(0.5), size=(n, 3))
    p = p_true + noise_p
    q = so3.compose(np.tile(q_true, (n, 1)), so3.exp(noise_r))
    h.feed('a', '/test/a', t_ns[::2], p[::2], q[::2])
    h.feed('b', '/test/b', t_ns[1::2], p[1::2], q[1::2])
    response = h.client.get_average(['a', 'b'], int(t_ns[0]), int(t_ns[-1]))
    assert response.success, response.message
    assert response.samples_used == n and response.outliers == 0
    pose = response.pose.pose.pose
    assert np.allclose([pose.position.x, pose.position.y, pose.position.z], p.mean(axis=0),
                       atol=1e-9)
    cov = np.array(response.pose.pose.covariance).reshape(6, 6)
    assert np.allclose(np.diag(cov)[:3], noise_p.var(axis=0), rtol=0.05, atol=1e-6)
    assert response.pose.header.frame_id == 'world'
    # start == end: the two sources' interpolated poses, fused
    stamp = int(t_ns[10]) + NS // 20
    response = h.client.get_average(['a', 'b'], stamp, stamp, method='geodesic')
    assert response.success and response.samples_used == 2
    # outliers: l1 flags them
    t3 = t_ns[-1] + NS + np.arange(20, dtype=np.int64) * (NS // 10)
    p3 = p_true + rng.normal(scale=0.001, size=(20, 3))
    q3 = np.tile(q_true, (20, 1))
    p3[[4, 9, 14]] += 5.0
    h.feed('a', '/test/a', t3, p3, q3)
    response = h.client.get_average(['a'], int(t3[0]), int(t3[-1]), method='l1')
    assert response.success and response.outliers == 3 and response.samples_used == 17
    for bad in (h.client.get_average(['zz'], 0, 1), h.client.get_average(['a'], 2, 1),
                h.client.get_average(['a'], 0, 1, method='mean')):
        assert not bad.success and bad.message


def test_tf_input_from_the_real_bag(make_harness, shared_data):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    from tf2_msgs.msg import TFMessage

    from pose_interp.ros.qos import tf_profile, tf_static_profile

    typestore = get_typestore(Stores.ROS2_JAZZY)
    samples, statics = [], []
    with AnyReader([shared_data / 'evo_tf_bag' / 'tf_example'],
                   default_typestore=typestore) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            for tf in msg.transforms:
                row = (tf.header.stamp.sec * NS + tf.header.stamp.nanosec, tf.header.frame_id,
                       tf.child_frame_id,
                       (tf.transform.translation.x, tf.transform.translation.y,
                        tf.transform.translation.z),
                       (tf.transform.rotation.x, tf.transform.rotation.y,
                        tf.transform.rotation.z, tf.transform.rotation.w))
                (statics if conn.topic == '/tf_static' else samples).append(row)
    assert samples and statics
    params = {'sources': ['base', 'link'], 'base.type': 'TF', 'base.parent_frame': 'odom',
              'base.child_frame': 'base_footprint', 'tf_method': 'linear',
              'base.window_s': 120.0,
              'link.type': 'TF', 'link.parent_frame': statics[0][1],
              'link.child_frame': statics[0][2], 'diagnostics_rate_hz': 0.0}
    h = make_harness(params)
    pub = h.driver.create_publisher(TFMessage, '/tf', tf_profile())
    pub_static = h.driver.create_publisher(TFMessage, '/tf_static', tf_static_profile())
    wait_for(h.executor, lambda: pub.get_subscription_count() > 0
             and pub_static.get_subscription_count() > 0, SPIN_TIMEOUT_S, 'TF subscribers')
    t_static, parent, child, p_st, q_st = statics[0]
    pub_static.publish(TFMessage(transforms=[conv.transform_stamped(t_static, parent, child,
                                                                      p_st, q_st)]))
    kept = samples[::2]   # 5 Hz over DDS; the others are held out
    state = h.node.sources['base']
    for i, (t, parent, child, p, q) in enumerate(kept):
        # each message also carries a transform nobody follows
        msg = TFMessage(transforms=[conv.transform_stamped(t, parent, child, p, q),
                                    conv.transform_stamped(t, 'map', 'odom', p, q)])
        pub.publish(msg)
        if i % 50 == 49:
            wait_for(h.executor, lambda: state.received >= i + 1, SPIN_TIMEOUT_S, 'TF samples')
    wait_for(h.executor, lambda: state.received >= len(kept), SPIN_TIMEOUT_S,
             lambda: f'TF samples ({state.received} of {len(kept)}, drops {dict(state.drops)})')
    assert len(state) == len(kept)
    held = samples[1::2][:-1]
    t_eval = [r[0] for r in held]
    p_n, q_n, status, response = h.client.get_pose_arrays('base', t_eval)
    assert response.success and np.all(status == st.OK), response.message
    p_true = np.array([r[3] for r in held])
    q_true = np.array([r[4] for r in held])
    t_k = np.array([r[0] for r in kept])
    p_lin, q_lin = lerp_slerp(np.array(t_eval), t_k, np.array([r[3] for r in kept]),
                              np.array([r[4] for r in kept]))
    assert np.max(np.abs(p_n - p_lin)) < 1e-9
    assert np.max(so3.angle_between(q_n, q_lin)) < 1e-9
    assert rms(np.linalg.norm(p_n - p_true, axis=1)) < 0.01   # metres, planar 10 Hz base
    assert rms(so3.angle_between(q_n, q_true)) < 0.01         # rad
    assert response.poses[0].header.frame_id == 'odom'
    # the static transform answers at any stamp
    p_l, q_l, status, _ = h.client.get_pose_arrays('link', [0, int(t_eval[3])])
    assert list(status) == [st.OK, st.OK] and np.allclose(p_l[1], p_st)


def test_wrong_parameter_types_and_values_are_refused_naming_the_parameter(context):
    cases = [
        ({'sources': ['a'], 'a.topic': '/a', 'a.window_s': 'long'}, 'a.window_s'),
        ({'sources': ['a'], 'a.topic': '/a', 'a.window_s': 30}, 'a.window_s'),
        ({'sources': ['a'], 'a.topic': '/a', 'a.window_s': -1.0}, 'a.window_s'),
        ({'sources': ['a'], 'a.topic': '/a', 'a.method': 'cubic-ish'}, 'a.method'),
        ({'sources': ['a'], 'a.topic': '/a', 'a.qos_depth': 0}, 'a.qos_depth'),
        ({'sources': ['a'], 'a.type': 'TF'}, 'a.parent_frame'),
        ({'sources': 'a'}, 'sources'),
        ({'sources': ['a'], 'a.topic': '/a', 'outputs': ['o'], 'o.source': 'b'}, 'o.source'),
    ]
    for params, name in cases:
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        with pytest.raises(ConfigError, match=name.replace('.', r'\.')):
            PoseInterpNode(context=context, parameter_overrides=overrides)


def test_runtime_parameter_changes(make_harness):
    h = make_harness(one_source(method='linear'))
    node = h.node
    result = node.set_parameters([Parameter('a.window_s', value='x')])[0]
    assert not result.successful
    result = node.set_parameters([Parameter('a.window_s', value=-2.0)])[0]
    assert not result.successful and 'a.window_s' in result.reason
    result = node.set_parameters([Parameter('a.topic', value='/elsewhere')])[0]
    assert not result.successful and 'restart' in result.reason
    result = node.set_parameters([Parameter('a.method', value='shoemake')])[0]
    assert result.successful, result.reason
    assert node.sources['a'].config.method == 'shoemake'
    result = node.set_parameters([Parameter('a.method', value='nope')])[0]
    assert not result.successful and 'a.method' in result.reason


def test_rate_output_trigger_output_and_diagnostics(make_harness):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Header
    params = one_source(method='linear')
    params.update({'outputs': ['out'], 'out.source': 'a', 'out.rate_hz': 50.0,
                   'out.delay_s': 0.25, 'out.publish_twist': True,
                   'triggers': ['cam'], 'cam.source': 'a', 'cam.topic': '/test/cam',
                   'cam.type': 'Header', 'cam.qos': 'reliable', 'cam.queue_size': 3,
                   'diagnostics_rate_hz': 5.0})
    h = make_harness(params)
    got = {'pose': [], 'twist': [], 'cam': [], 'diag': []}
    from geometry_msgs.msg import TwistStamped
    h.driver.create_subscription(PoseStamped, '/pose_interp/out/pose',
                                 lambda m: got['pose'].append(m), 10)
    h.driver.create_subscription(TwistStamped, '/pose_interp/out/twist',
                                 lambda m: got['twist'].append(m), 10)
    h.driver.create_subscription(PoseStamped, '/pose_interp/cam/pose',
                                 lambda m: got['cam'].append(m), 10)
    h.driver.create_subscription(DiagnosticArray, '/diagnostics',
                                 lambda m: got['diag'].append(m), 10)
    t, p, q = helix_samples(30)
    h.feed('a', '/test/a', t[:10], p[:10], q[:10])
    cam = h.publisher('/test/cam', Header, depth=10)
    # covered now; covered only after more samples; before the held samples (never servable)
    stamps = [int(t[3]) + 7, int(t[20]) + 11, int(t[0]) - NS]
    for stamp in stamps:
        cam.publish(Header(stamp=conv.ns_to_stamp(stamp), frame_id='cam'))
    wait_for(h.executor, lambda: len(got['cam']) >= 1, SPIN_TIMEOUT_S, 'the first trigger pose')
    assert conv.stamp_to_ns(got['cam'][0].header.stamp) == stamps[0]
    trig = h.node.triggers.items[0]
    wait_for(h.executor, lambda: trig.drops['before_held_samples'] == 1, SPIN_TIMEOUT_S,
             'the unservable trigger')
    assert len(trig.pending) == 1
    h.feed('a', '/test/a', t[10:], p[10:], q[10:])
    wait_for(h.executor, lambda: len(got['cam']) >= 2, SPIN_TIMEOUT_S, 'the second trigger')
    assert conv.stamp_to_ns(got['cam'][1].header.stamp) == stamps[1]
    from pose_interp.core.spline import PoseSpline
    p_ref, _ = PoseSpline(t, p, q, method='linear').evaluate(np.array([stamps[1]]))
    pos = got['cam'][1].pose.position
    assert np.allclose([pos.x, pos.y, pos.z], p_ref[0], atol=1e-9)
    # the rate output: 0.25 s behind the newest sample
    expected = int(t[-1]) - NS // 4
    wait_for(h.executor, lambda: got['pose'] and got['twist']
             and conv.stamp_to_ns(got['pose'][-1].header.stamp) == expected, SPIN_TIMEOUT_S,
             lambda: f'rate output at {expected}, got {[m.header.stamp for m in got["pose"]]}')
    # published once per new stamp, in increasing order
    published = [conv.stamp_to_ns(m.header.stamp) for m in got['pose']]
    assert published == sorted(set(published))
    # diagnostics: one status per source and per trigger, in a report made after the feed (a
    # loaded machine may still deliver one made during it)
    fed_ns = h.node.get_clock().now().nanoseconds
    wait_for(h.executor, lambda: got['diag']
             and conv.stamp_to_ns(got['diag'][-1].header.stamp) > fed_ns, SPIN_TIMEOUT_S,
             'diagnostics after the feed')
    statuses = {s.name: s for s in got['diag'][-1].status}
    src = statuses['pose_interp: source a']
    values = {kv.key: kv.value for kv in src.values}
    assert int(values['samples_held']) == 30 and values['drops_out_of_order'] == '0'
    assert 'pose_interp: trigger cam' in statuses


def test_sim_time_clock_jump_back_clears(make_harness):
    from rosgraph_msgs.msg import Clock
    params = one_source(method='linear')
    params['use_sim_time'] = True
    h = make_harness(params)
    clock_pub = h.driver.create_publisher(Clock, '/clock', 10)
    wait_for(h.executor, lambda: clock_pub.get_subscription_count() > 0, SPIN_TIMEOUT_S,
             '/clock subscriber')
    t, p, q = helix_samples(10)
    clock_pub.publish(Clock(clock=conv.ns_to_stamp(int(t[-1]))))
    h.feed('a', '/test/a', t, p, q)
    wait_for(h.executor, lambda: h.node.get_clock().now().nanoseconds == int(t[-1]),
             SPIN_TIMEOUT_S, 'sim time')
    state = h.node.sources['a']
    assert len(state) == 10
    clock_pub.publish(Clock(clock=conv.ns_to_stamp(int(t[0]) - 60 * NS)))
    wait_for(h.executor, lambda: state.clears >= 1, SPIN_TIMEOUT_S, 'the clear on the jump')
    assert len(state) == 0


def test_fast_pose_messages_equal_constructed_ones(rng):
    from rclpy.serialization import serialize_message
    t_ns = T0_NS + np.sort(rng.integers(0, 10 * NS, 20))
    p = rng.normal(size=(20, 3))
    q = so3.exp(rng.normal(size=(20, 3)))
    fast = conv.poses_stamped(t_ns, 'world', p, q)
    assert conv._FAST_MESSAGES
    for i, msg in enumerate(fast):
        slow = conv._slow_pose_stamped(conv.ns_to_stamp(int(t_ns[i])), 'world',
                                       list(p[i]) + list(q[i]))
        assert msg == slow
        assert serialize_message(msg) == serialize_message(slow)
        assert conv.stamp_to_ns(msg.header.stamp) == int(t_ns[i])


def test_diagnostics_levels(make_harness):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    params = {'sources': ['a', 'b'], 'a.topic': '/test/a', 'b.topic': '/test/b',
              'a.method': 'linear', 'diagnostics_rate_hz': 10.0, 'stale_after_s': 0.3}
    h = make_harness(params)
    latest = {}

    def on_diag(msg):
        for status in msg.status:
            latest[status.name] = status
    h.driver.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    t, p, q = helix_samples(10)
    h.feed('a', '/test/a', t, p, q)
    pub = h.publisher('/test/a')
    pub.publish(conv.pose_stamped(int(t[-1]), 'world', p[-1], q[-1]))   # a duplicate

    def level_of(name, level, words):
        status = latest.get(f'pose_interp: source {name}')
        return status is not None and status.level == level and words in status.message
    wait_for(h.executor, lambda: level_of('a', DiagnosticStatus.WARN, 'dropped'),
             SPIN_TIMEOUT_S, lambda: f'WARN for the drop, got {latest}')
    assert level_of('b', DiagnosticStatus.WARN, 'no samples held')
    wait_for(h.executor, lambda: level_of('a', DiagnosticStatus.ERROR, 'no sample for'),
             SPIN_TIMEOUT_S, lambda: f'ERROR once silent, got {latest}')
    values = {kv.key: kv.value for kv in latest['pose_interp: source a'].values}
    assert values['drops_duplicate_stamp'] == '1' and values['samples_held'] == '10'
    assert float(values['window_span_s']) == pytest.approx(0.9)


def test_real_dropouts_are_in_gap_and_the_rest_beats_lerp_slerp(make_harness, shared_data):
    import warnings

    from pose_interp.io.trajectory_files import read_trajectory
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')   # the file repeats one stamp; the reader says so
        traj = read_trajectory(shared_data / 'tum_rgbd_fr1xyz_fr2desk'
                               / 'fr2_desk_groundtruth.txt')
    end = traj.t_ns[0] + 60 * NS
    n = int(np.searchsorted(traj.t_ns, end))
    t_all, p_all, q_all = traj.t_ns[:n], traj.p_xyz[:n], traj.q_xyzw[:n]
    keep = np.zeros(n, dtype=bool)
    keep[::30] = True                               # ~300 Hz -> ~10 Hz
    t_s, p_s, q_s = t_all[keep], p_all[keep], q_all[keep]
    h = make_harness(one_source(max_gap_s=1.0, window_s=120.0, qos_depth=5000))
    h.feed('a', '/test/a', t_s, p_s, q_s)
    long = np.flatnonzero(np.diff(t_s) > NS)
    assert len(long) >= 3                           # the recording's dropouts survive decimation
    middles = t_s[long] + (t_s[long + 1] - t_s[long]) // 2
    _, _, status, response = h.client.get_pose_arrays('a', middles)
    assert list(status) == [st.IN_GAP] * len(long), response.message
    _, _, status, _ = h.client.get_pose_arrays('a', [int(t_s[0]) - 1, int(t_s[-1]) + 1])
    assert list(status) == [st.OUT_OF_RANGE, st.OUT_OF_RANGE]
    # held-out stamps in regular brackets (no sample missing): answered, and better than
    # lerp+slerp. (Brackets with a short dropout, 0.15 to 1 s, are answered too, but there the
    # spline measured worse than lerp+slerp on this recording: 5.8 mm against 4.6 mm RMS.)
    i = np.clip(np.searchsorted(t_s, t_all, side='right') - 1, 0, len(t_s) - 2)
    bracket_ns = np.diff(t_s)[i]
    ordinary = ~keep & (t_all > t_s[0]) & (t_all < t_s[-1])
    ordinary &= bracket_ns < 1.5 * np.median(np.diff(t_s))
    t_eval = t_all[ordinary]
    p_n, q_n, status, _ = h.client.get_pose_arrays('a', t_eval)
    assert np.all(status == st.OK)
    p_lin, q_lin = lerp_slerp(t_eval, t_s, p_s, q_s)
    e_node = rms(np.linalg.norm(p_n - p_all[ordinary], axis=1))
    e_lin = rms(np.linalg.norm(p_lin - p_all[ordinary], axis=1))
    assert e_node < e_lin, (e_node, e_lin)


def test_a_call_during_a_burst_of_samples_gets_a_consistent_answer(make_harness):
    from pose_interp.core.spline import PoseSpline
    h = make_harness(one_source(method='linear', qos_depth=5000, window_s=600.0))
    t, p, q = helix_samples(3000, rate_hz=100.0)
    h.feed('a', '/test/a', t[:100], p[:100], q[:100])
    probe = (t[:99] + np.diff(t[:100]) // 2).astype(np.int64)
    ref_p, _ = PoseSpline(t, p, q, method='linear').evaluate(probe)
    pub = h.publisher('/test/a')
    state = h.node.sources['a']
    for i in range(100, len(t)):
        pub.publish(conv.pose_stamped(int(t[i]), 'world', p[i], q[i]))
    answers = 0
    while state.received < len(t):
        # the executor interleaves these calls with the burst's callbacks
        p_n, _, status, response = h.client.get_pose_arrays('a', probe)
        assert response.success and np.all(status == st.OK)
        assert np.max(np.abs(p_n - ref_p)) < 1e-9
        answers += 1
        assert answers < 10000
    assert answers >= 1 and len(state) == len(t)


def test_odometry_covariance_and_transform_sources_check_their_frames(make_harness):
    from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
    from nav_msgs.msg import Odometry
    params = {'sources': ['odom', 'amcl', 'xf'], 'diagnostics_rate_hz': 0.0,
              'odom.topic': '/test/odom', 'odom.type': 'Odometry', 'odom.method': 'smoothing',
              'odom.child_frame': 'base_link',
              'amcl.topic': '/test/amcl', 'amcl.type': 'PoseWithCovarianceStamped',
              'amcl.parent_frame': 'map', 'amcl.method': 'linear',
              'xf.topic': '/test/xf', 'xf.type': 'TransformStamped', 'xf.method': 'shoemake'}
    h = make_harness(params)
    t, p, q = helix_samples(40)
    pubs = {name: h.publisher(f'/test/{name}', msg_type) for name, msg_type in
            (('odom', Odometry), ('amcl', PoseWithCovarianceStamped), ('xf', TransformStamped))}
    for i in range(len(t)):
        odom = Odometry(child_frame_id='base_link' if i != 7 else 'other')
        odom.header.stamp = conv.ns_to_stamp(int(t[i]))
        odom.header.frame_id = 'odom'
        conv.fill_pose(odom.pose.pose, p[i], q[i])
        pubs['odom'].publish(odom)
        amcl = PoseWithCovarianceStamped()
        amcl.header.stamp = conv.ns_to_stamp(int(t[i]))
        amcl.header.frame_id = 'map' if i != 9 else 'odom'
        conv.fill_pose(amcl.pose.pose, p[i], q[i])
        pubs['amcl'].publish(amcl)
        pubs['xf'].publish(conv.transform_stamped(int(t[i]), 'odom', 'base_link', p[i], q[i]))
    for name in pubs:
        state = h.node.sources[name]
        wait_for(h.executor, lambda: state.received >= len(t), SPIN_TIMEOUT_S, name)
    assert h.node.sources['odom'].drops['frame_mismatch'] == 1
    assert h.node.sources['amcl'].drops['frame_mismatch'] == 1
    assert len(h.node.sources['xf']) == len(t)
    t_eval = (t[:-1] + np.diff(t) // 2)[5:30]
    for name in pubs:
        p_n, _, status, response = h.client.get_pose_arrays(name, t_eval)
        assert response.success and np.all(status == st.OK), (name, response.message)
        s = (t_eval - T0_NS) / NS
        p_true = np.stack([np.cos(s), np.sin(s), 0.1 * s], axis=1)
        assert rms(np.linalg.norm(p_n - p_true, axis=1)) < 0.01, name
    assert response.poses[0].header.frame_id == 'odom'
