"""
TF chains and ``chain`` sources in the node, over real DDS.

- The shared nav2 MCAP played into ``pose_interp_node`` (a process, ``use_sim_time``): TF sources
  that are chains (``odom -> base_footprint`` through the static ``base_link -> base_footprint``,
  ``map -> base_link`` with ``map->odom:linear``) answer as ``pose-interp interpolate --parent
  --child`` does on the same bag.
- A ``chain`` source over configured sources (PoseStamped ``map -> odom``, Odometry
  ``odom -> base_link``) and a static ``/tf_static`` ``base_link -> camera``, in-process: equal to
  the composition of the three answers asked one by one; with ``linear`` on every edge equal to
  a lerp + slerp composition written here; a rate output, a trigger and ``get_average`` on it.
- The error cases (unknown and disconnected frames) are service answers naming the frames; an
  edge /tf gives that the tree refuses (a second parent, a cycle) leaves the source answering
  from the edges kept, its message naming the refused edge; the node keeps serving.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from std_msgs.msg import Header  # noqa: E402
from test_node import SPIN_TIMEOUT_S, Harness  # noqa: E402
from test_replay import (  # noqa: E402
    START_TIMEOUT_S,
    STOP_TIMEOUT_S,
    compare,
    offline,
    play,
    write_params,
)

from pose_interp.core import status as st  # noqa: E402
from pose_interp.core.errors import ConfigError  # noqa: E402
from pose_interp.io.tf_tree import read_tf_tree  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402
from pose_interp.ros.qos import publisher_profile, tf_profile, tf_static_profile  # noqa: E402

from helpers import (  # noqa: E402
    T0_NS,
    client_node,
    helix_samples,
    start_node_process,
    stop_process,
)

NAV2_BAG = Path('nav2_turtlebot_sim_mcap') / 'nav2_turtlebot.mcap'
NS = 1_000_000_000
# Poses composed along a chain: the same floats in another order of operations.
CHAIN_TOLERANCE = 1e-9
# Held-out stamps per replayed chain.
HELD_OUT = 300
SETTLE_TIMEOUT_S = 30.0


# ------------------------------------------------------------------------------- fixtures

@pytest.fixture
def make_harness():
    """In-process node and driver (``test_node.Harness``) in a private context."""
    context = Context()
    rclpy.init(context=context)
    made, closed = [], []

    def make(params: dict) -> Harness:
        made.append(Harness(context, params))
        return made[-1]
    make.close = lambda h: (h.close(), closed.append(h))
    yield make
    for h in made:
        if h not in closed:
            h.close()
    rclpy.try_shutdown(context=context)


@pytest.fixture
def ros_client():
    with client_node('frames_test_client') as (node, executor):
        client = PoseInterpClient(node, executor)
        try:
            yield client
        finally:
            client.destroy()


# ------------------------------------------------------------------------------- helpers

def compose(p_ab, q_ab, p_bc, q_bc):
    """``X_a_c = X_a_b X_b_c`` with scipy (an oracle apart from the core's so3)."""
    r_ab = Rotation.from_quat(q_ab)
    return p_ab + r_ab.apply(p_bc), (r_ab * Rotation.from_quat(q_bc)).as_quat()


def lerp_slerp_edge(t_query, t_s, p_s, q_s):
    """tf2's interpolation of one edge: lerp and scipy's Slerp between the bracketing samples."""
    # seconds from the first sample: epoch nanoseconds as floats would lose ~100 ns
    x_s = (t_s - t_s[0]) / NS
    x = (np.asarray(t_query) - t_s[0]) / NS
    p = np.stack([np.interp(x, x_s, p_s[:, k]) for k in range(3)], axis=1)
    return p, Slerp(x_s, Rotation.from_quat(q_s))(x).as_quat()


def angle_rad(q_a, q_b):
    return (Rotation.from_quat(q_a).inv() * Rotation.from_quat(q_b)).magnitude()


def edge_stamps(bag: Path, parent: str, child: str) -> np.ndarray:
    for edge in read_tf_tree(bag).edges:
        if (edge.parent, edge.child) == (parent, child):
            return np.unique(edge.t_ns)
    raise AssertionError(f'no edge {parent} -> {child} in {bag}')


def held_out(t_ns: np.ndarray, rng, n: int = HELD_OUT) -> np.ndarray:
    """Stamps strictly inside brackets of ``t_ns``, and a few outside the data."""
    mids = t_ns[:-1] + (np.diff(t_ns) * rng.uniform(0.1, 0.9, t_ns.size - 1)).astype(np.int64)
    pick = np.sort(rng.choice(mids.size, size=min(n, mids.size), replace=False))
    extra = np.array([t_ns[0] - 5 * NS, t_ns[-1] + 5 * NS], dtype=np.int64)
    return np.unique(np.concatenate([mids[pick], extra]))


def wait_until_ok(client, source: str, t_ns: int, timeout_s: float) -> None:
    import time
    deadline = time.monotonic() + timeout_s
    while True:
        _, _, status, response = client.get_pose_arrays(source, [t_ns])
        if status.size and status[0] == st.OK:
            return
        if time.monotonic() > deadline:
            pytest.fail(f'{source} never answered OK at {t_ns} ns: {response.message}')
        time.sleep(0.05)


# ------------------------------------------------------------------------------- replay

def test_replayed_nav2_tf_chains_answer_as_the_offline_tool(shared_data, tmp_path, rng,
                                                            ros_client):
    bag = shared_data / NAV2_BAG
    odom_base = edge_stamps(bag, 'odom', 'base_link')
    map_odom = edge_stamps(bag, 'map', 'odom')
    sources = {
        'foot': {'type': 'TF', 'topic': '', 'parent_frame': 'odom',
                 'child_frame': 'base_footprint'},
        'robot': {'type': 'TF', 'topic': '', 'parent_frame': 'map', 'child_frame': 'base_link'},
    }
    params = write_params(tmp_path / 'params.yaml', sources)
    params.write_text(params.read_text().replace(
        '    sources:', "    tf_edge_methods: ['map->odom:linear']\n    sources:"))
    cases = {
        'foot': (held_out(odom_base, rng), ['--parent', 'odom', '--child', 'base_footprint']),
        'robot': (np.unique(np.concatenate([held_out(odom_base, rng, HELD_OUT // 2),
                                            held_out(map_odom, rng, HELD_OUT // 2)])),
                  ['--parent', 'map', '--child', 'base_link',
                   '--tf-edge-method', 'map->odom:linear']),
    }
    proc = start_node_process(params, '-p', 'use_sim_time:=true')
    try:
        ros_client.wait_for_services(START_TIMEOUT_S)
        play(bag, ['/tf', '/tf_static'], 5.0, [])
        last = min(int(odom_base[-1]), int(map_odom[-1]))
        for name in sources:
            wait_until_ok(ros_client, name, last - 1, SETTLE_TIMEOUT_S)
        for name, (stamps, read_args) in cases.items():
            off_traj, off_status = offline(bag, stamps, tmp_path, name, read_args)
            compared = compare(ros_client, name, stamps, off_traj, off_status)
            assert compared >= stamps.size // 2, (name, compared, stamps.size)
            assert np.any(off_status != st.OK)   # the outside stamps, at least
        # a stamp past the data: the answer names the edge that limited it
        _, _, _, response = ros_client.get_pose_arrays('robot', [last + 60 * NS])
        assert 'edge map -> odom' in response.message or 'edge odom -> base_link' in \
            response.message, response.message
    finally:
        _, _, err, _ = stop_process(proc, STOP_TIMEOUT_S)
        assert 'Traceback' not in err, err


# ------------------------------------------------------------------------------- chains

def chain_params(**extra) -> dict:
    params = {
        'sources': ['loc', 'odo', 'mount', 'cam'],
        'loc.topic': '/frames_test/loc', 'loc.type': 'PoseStamped',
        'loc.parent_frame': 'map', 'loc.child_frame': 'odom', 'loc.window_s': 600.0,
        'odo.topic': '/frames_test/odom', 'odo.type': 'Odometry',
        'odo.parent_frame': 'odom', 'odo.child_frame': 'base_link', 'odo.window_s': 600.0,
        'mount.type': 'TF', 'mount.parent_frame': 'base_link', 'mount.child_frame': 'camera',
        'cam.type': 'chain', 'cam.parent_frame': 'map', 'cam.child_frame': 'camera',
        'cam.window_s': 600.0,
        'diagnostics_rate_hz': 0.0,
    }
    params.update(extra)
    return params


P_MOUNT = (0.12, -0.03, 0.25)
Q_MOUNT = tuple(Rotation.from_euler('xyz', [-90.0, 0.0, -90.0], degrees=True).as_quat())


def feed_chain(h, n_loc: int = 20, n_odo: int = 150):
    """Localiser at 2 Hz, odometry at 15 Hz, one static mount; returns the samples."""
    from tf2_msgs.msg import TFMessage

    t_loc, p_loc, q_loc = helix_samples(n_loc, rate_hz=2.0)
    p_loc = 0.2 * p_loc
    t_odo, p_odo, q_odo = helix_samples(n_odo, rate_hz=15.0, t0_ns=T0_NS + 13_000_000)
    static = h.driver.create_publisher(TFMessage, '/tf_static', tf_static_profile())
    wait_for(h.executor, lambda: static.get_subscription_count() > 0, SPIN_TIMEOUT_S,
             '/tf_static subscriber')
    static.publish(TFMessage(transforms=[conv.transform_stamped(T0_NS, 'base_link', 'camera',
                                                                P_MOUNT, Q_MOUNT)]))
    h.feed('loc', '/frames_test/loc', t_loc, p_loc, q_loc, frame_id='map')
    odo = h.publisher('/frames_test/odom', Odometry)
    state = h.node.sources['odo']
    for i in range(n_odo):
        msg = Odometry()
        msg.header.stamp = conv.ns_to_stamp(int(t_odo[i]))
        msg.header.frame_id = 'odom'
        msg.child_frame_id = 'base_link'
        msg.pose.pose = conv.pose_stamped(int(t_odo[i]), 'odom', p_odo[i], q_odo[i]).pose
        odo.publish(msg)
        if i % 50 == 49:
            wait_for(h.executor, lambda: state.received >= i + 1, SPIN_TIMEOUT_S, 'odometry')
    wait_for(h.executor, lambda: state.received >= n_odo, SPIN_TIMEOUT_S, 'odometry')
    wait_for(h.executor, lambda: h.node.sources['mount'].is_static, SPIN_TIMEOUT_S,
             'the static mount')
    return (t_loc, p_loc, q_loc), (t_odo, p_odo, q_odo)


def test_a_chain_of_configured_sources_equals_its_answers_composed(make_harness, rng):
    h = make_harness(chain_params())
    (t_loc, p_loc, q_loc), (t_odo, p_odo, q_odo) = feed_chain(h)
    lo, hi = max(t_loc[0], t_odo[0]), min(t_loc[-1], t_odo[-1])
    inside = np.sort(rng.integers(lo, hi, 200))
    stamps = np.concatenate([inside, [lo - NS, hi + NS]])   # two outside: not OK, no pose
    p_c, q_c, s_c, resp = h.client.get_pose_arrays('cam', stamps)
    assert resp.success, resp.message
    assert resp.poses[0].header.frame_id == 'map'
    parts = [h.client.get_pose_arrays(name, stamps) for name in ('loc', 'odo', 'mount')]
    for name, (_, _, _, r) in zip(('loc', 'odo', 'mount'), parts):
        assert r.success, (name, r.message)
    (p1, q1, s1, _), (p2, q2, s2, _), (p3, q3, s3, _) = parts
    ok = (s1 == st.OK) & (s2 == st.OK) & (s3 == st.OK)
    assert ok.sum() == inside.size
    np.testing.assert_array_equal(s_c == st.OK, ok)
    p12, q12 = compose(p1[ok], q1[ok], p2[ok], q2[ok])
    p_ref, q_ref = compose(p12, q12, p3[ok], q3[ok])
    assert np.abs(p_c[ok] - p_ref).max() <= CHAIN_TOLERANCE
    assert angle_rad(q_c[ok], q_ref).max() <= CHAIN_TOLERANCE
    # the stamps after the localiser's last sample: its edge is named
    assert s_c[-1] == st.OUT_OF_RANGE and 'edge map -> odom' in resp.message, resp.message
    # the chain moved: the composition is not one of its factors
    assert np.abs(p_c[ok] - p2[ok]).max() > 0.05

    # linear on every edge (the request's method): tf2's lerp + slerp per edge, composed
    p_l, q_l, s_l, resp = h.client.get_pose_arrays('cam', inside, method='linear')
    assert resp.success and np.all(s_l == st.OK), resp.message
    pa, qa = lerp_slerp_edge(inside, t_loc, p_loc, q_loc)
    pb, qb = lerp_slerp_edge(inside, t_odo, p_odo, q_odo)
    pab, qab = compose(pa, qa, pb, qb)
    p_ref, q_ref = compose(pab, qab, np.tile(P_MOUNT, (inside.size, 1)),
                           np.tile(Q_MOUNT, (inside.size, 1)))
    assert np.abs(p_l - p_ref).max() <= CHAIN_TOLERANCE
    assert angle_rad(q_l, q_ref).max() <= CHAIN_TOLERANCE
    assert np.abs(p_l - p_c[:inside.size]).max() > 1e-6   # linear is not the spline

    # the packed service answers a chain the same way
    packed = h.client.get_poses('cam', stamps)
    assert packed.response.success, packed.response.message
    np.testing.assert_array_equal(packed.status, s_c)
    assert np.abs(packed.p[ok] - p_c[ok]).max() == 0.0

    # the chain's twist (composed, parent frame): central differences of its own poses
    t_tw = inside[10:13]
    response = h.client.get_pose('cam', t_tw, with_twist=True)
    assert response.success and len(response.twists) == 3, response.message
    v = np.array([[tw.linear.x, tw.linear.y, tw.linear.z] for tw in response.twists])
    step_ns = 1_000_000
    p_plus, _, _, _ = h.client.get_pose_arrays('cam', t_tw + step_ns)
    p_minus, _, _, _ = h.client.get_pose_arrays('cam', t_tw - step_ns)
    v_fd = (p_plus - p_minus) / (2 * step_ns / NS)
    assert np.abs(v - v_fd).max() < 1e-3 * max(1.0, np.abs(v).max()), (v, v_fd)

    state = h.node.sources['cam']
    assert len(state.edges()) == 3 and 'base_link -> camera (static)' in state.edges_text()
    assert state.covers(int(inside[0])) and not state.covers(int(hi + NS))


def test_rate_output_trigger_and_average_take_a_chain(make_harness, rng):
    params = chain_params(**{
        'outputs': ['cam_rate'], 'cam_rate.source': 'cam', 'cam_rate.rate_hz': 20.0,
        'cam_rate.delay_s': 0.2, 'cam_rate.topic': '/frames_test/cam_pose',
        'triggers': ['shot'], 'shot.source': 'cam', 'shot.topic': '/frames_test/shot',
        'shot.output_topic': '/frames_test/shot_pose', 'shot.qos': 'reliable',
    })
    h = make_harness(params)
    got: dict[str, list] = {'rate': [], 'shot': []}
    h.driver.create_subscription(PoseStamped, '/frames_test/cam_pose',
                                 lambda m: got['rate'].append(m), publisher_profile())
    h.driver.create_subscription(PoseStamped, '/frames_test/shot_pose',
                                 lambda m: got['shot'].append(m), publisher_profile())
    (t_loc, _, _), (t_odo, _, _) = feed_chain(h)
    lo, hi = max(t_loc[0], t_odo[0]), min(t_loc[-1], t_odo[-1])
    assert h.node.sources['cam'].newest_ns == hi
    # the output runs delay_s behind the newest stamp that every edge of the chain reached
    t_pub = int(hi) - 200_000_000
    wait_for(h.executor, lambda: any(conv.stamp_to_ns(m.header.stamp) == t_pub
                                     for m in got['rate']), SPIN_TIMEOUT_S,
             lambda: f'a rate output pose at {t_pub} (got {len(got["rate"])} others)')
    msg = next(m for m in got['rate'] if conv.stamp_to_ns(m.header.stamp) == t_pub)
    assert msg.header.frame_id == 'map'
    p, q, s, _ = h.client.get_pose_arrays('cam', [t_pub])
    assert s[0] == st.OK
    assert np.allclose(conv.pose_tuple(msg.pose)[0], p[0], atol=1e-12)

    shot = h.publisher('/frames_test/shot', Header)
    t_shot = int(rng.integers(lo, hi))
    shot.publish(Header(stamp=conv.ns_to_stamp(t_shot), frame_id='camera'))
    wait_for(h.executor, lambda: got['shot'], SPIN_TIMEOUT_S, 'a trigger pose')
    assert conv.stamp_to_ns(got['shot'][0].header.stamp) == t_shot
    p, q, s, _ = h.client.get_pose_arrays('cam', [t_shot])
    assert np.allclose(conv.pose_tuple(got['shot'][0].pose)[0], p[0], atol=1e-12)

    # get_average: at one stamp it is that pose; over a window, the chain at its edges' stamps
    avg = h.client.get_average(['cam'], t_shot, t_shot)
    assert avg.success and avg.samples_used == 1, avg.message
    assert np.allclose(conv.pose_tuple(avg.pose.pose.pose)[0], p[0], atol=1e-9)
    avg = h.client.get_average(['cam'], int(lo), int(lo + NS))
    n_edge_stamps = int(((t_odo >= lo) & (t_odo <= lo + NS)).sum()
                        + ((t_loc >= lo) & (t_loc <= lo + NS)).sum())
    assert avg.success, avg.message
    assert avg.samples_used + avg.outliers == n_edge_stamps, (avg.samples_used, n_edge_stamps)


# ------------------------------------------------------------------------------- errors

def test_frame_errors_are_answers_naming_the_frames_and_the_node_keeps_serving(make_harness):
    from tf2_msgs.msg import TFMessage

    params = {
        'sources': ['ok', 'unknown', 'apart', 'twice', 'loop'],
        'ok.type': 'TF', 'ok.parent_frame': 'a', 'ok.child_frame': 'b',
        'unknown.type': 'TF', 'unknown.parent_frame': 'a', 'unknown.child_frame': 'nowhere',
        'apart.type': 'TF', 'apart.parent_frame': 'a', 'apart.child_frame': 'd',
        'twice.type': 'TF', 'twice.parent_frame': 'a', 'twice.child_frame': 'k',
        'loop.type': 'TF', 'loop.parent_frame': 'x', 'loop.child_frame': 'z',
        'inloop.type': 'TF', 'inloop.parent_frame': 'y', 'inloop.child_frame': 'z',
        'below.type': 'TF', 'below.parent_frame': 'k', 'below.child_frame': 'kk',
        'diagnostics_rate_hz': 0.0,
    }
    params['sources'] += ['inloop', 'below']
    h = make_harness(params)
    pub = h.driver.create_publisher(TFMessage, '/tf', tf_profile())
    wait_for(h.executor, lambda: pub.get_subscription_count() > 0, SPIN_TIMEOUT_S, '/tf')
    edges = [('a', 'b'), ('c', 'd'), ('a', 'k'), ('other', 'k'), ('x', 'y'), ('y', 'z'),
             ('z', 'x'), ('k', 'kk')]
    t_ns, p, q = helix_samples(10)
    for i in range(10):
        pub.publish(TFMessage(transforms=[conv.transform_stamped(int(t_ns[i]), a, b, p[i], q[i])
                                          for a, b in edges]))
    ok_state = h.node.sources['ok']
    wait_for(h.executor, lambda: ok_state.received >= 10, SPIN_TIMEOUT_S, 'TF samples')
    t_mid = int(t_ns[4] + 10_000_000)

    def answer(name):
        response = h.client.get_pose(name, [t_mid])
        return response.success, response.message

    success, message = answer('unknown')
    assert not success and "'nowhere'" in message and 'known frames' in message, message
    success, message = answer('apart')
    assert not success and "'a'" in message and "'d'" in message and "'c'" in message, message
    # a refused /tf edge does not stop the source: the answer comes from the edges kept
    # (a -> k, not other -> k; x -> y -> z without z -> x) and its message says what was refused
    for name in ('twice', 'loop', 'inloop'):
        _, _, status, response = h.client.get_pose_arrays(name, [t_mid])
        assert response.success and status[0] == st.OK, (name, response.message)
    success, message = answer('twice')
    assert success and 'rejected the edge other -> k' in message and "'a' (kept)" in message, \
        message
    success, message = answer('loop')
    assert success and 'cycle' in message and 'x -> y -> z -> x' in message, message
    success, message = answer('inloop')   # any frame of the cycle
    assert success and 'x -> y -> z -> x' in message, message
    # below the frame with two parents nothing is ambiguous: k -> kk answers
    _, _, status, response = h.client.get_pose_arrays('below', [t_mid])
    assert response.success and status[0] == st.OK, response.message
    # the node keeps serving: the good source answers, and so does get_average without it
    p_ok, _, status, response = h.client.get_pose_arrays('ok', [t_mid])
    assert response.success and status[0] == st.OK, response.message
    avg = h.client.get_average(['ok', 'unknown'], t_mid, t_mid)
    assert avg.success and 'unknown' in avg.message and "'nowhere'" in avg.message, avg.message
    assert h.node.sources.frames.tf.refused_count >= 10 * 2   # 'other -> k', 'z -> x' each time


def test_configured_sources_with_two_parents_refuse_the_chain_through_them(make_harness):
    params = {
        'sources': ['m1', 'm2', 'c'],
        'm1.topic': '/frames_test/m1', 'm1.parent_frame': 'map', 'm1.child_frame': 'robot',
        'm2.topic': '/frames_test/m2', 'm2.parent_frame': 'world', 'm2.child_frame': 'robot',
        'c.type': 'chain', 'c.parent_frame': 'map', 'c.child_frame': 'robot',
        'diagnostics_rate_hz': 0.0,
    }
    h = make_harness(params)
    t_ns, p, q = helix_samples(5)
    h.feed('m1', '/frames_test/m1', t_ns, p, q, frame_id='map')
    response = h.client.get_pose('c', [int(t_ns[2])])
    assert not response.success
    assert "'robot'" in response.message and "'world'" in response.message \
        and "'m2'" in response.message, response.message
    response = h.client.get_pose('m1', [int(t_ns[2])])
    assert response.success


@pytest.mark.parametrize('extra, named', [
    ({'c.topic': '/x'}, 'c.topic'),
    ({'odo.child_frame': ''}, 'odo.child_frame'),
    ({'mount.method': 'linear'}, 'mount.method'),
    ({'c.time_offset_s': 0.5}, 'c.time_offset_s'),
    ({'c.child_frame': ''}, 'c.child_frame'),
    ({'tf_edge_methods': ['map-odom:linear']}, 'map-odom'),
    ({'tf_edge_methods': ['map->odom:cubic-ish']}, 'cubic-ish'),
])
def test_bad_chain_parameters_are_config_errors_naming_them(extra, named):
    from pose_interp.config import config_from_parameters

    params = {
        'sources': ['odo', 'mount', 'c'],
        'odo.topic': '/odom', 'odo.type': 'Odometry', 'odo.parent_frame': 'odom',
        'odo.child_frame': 'base_link',
        'mount.type': 'TF', 'mount.parent_frame': 'base_link', 'mount.child_frame': 'camera',
        'c.type': 'chain', 'c.parent_frame': 'odom', 'c.child_frame': 'camera',
    }
    config_from_parameters(params)   # the base is good
    params.update(extra)
    with pytest.raises(ConfigError, match=named.replace('.', r'\.')):
        config_from_parameters(params)


# ------------------------------------------------------------------------------- the tree

def test_tf_sources_share_edges_diagnostics_name_them_and_reset_keeps_static(make_harness):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter
    from tf2_msgs.msg import TFMessage

    params = {
        'sources': ['foot', 'robot'],
        'foot.type': 'TF', 'foot.parent_frame': 'odom', 'foot.child_frame': 'base_footprint',
        'robot.type': 'TF', 'robot.parent_frame': 'map', 'robot.child_frame': 'base_link',
        'robot.window_s': 90.0,
        'tf_edge_methods': ['map->odom:linear'], 'diagnostics_rate_hz': 0.0,
        'triggers': ['shot'], 'shot.source': 'robot', 'shot.topic': '/frames_test/shot',
        'shot.output_topic': '/frames_test/shot_pose', 'shot.qos': 'reliable',
        'shot.max_wait_s': 60.0,
    }
    h = make_harness(params)
    shots = []
    h.driver.create_subscription(PoseStamped, '/frames_test/shot_pose', shots.append,
                                 publisher_profile())
    pub = h.driver.create_publisher(TFMessage, '/tf', tf_profile())
    static = h.driver.create_publisher(TFMessage, '/tf_static', tf_static_profile())
    wait_for(h.executor, lambda: pub.get_subscription_count() > 0
             and static.get_subscription_count() > 0, SPIN_TIMEOUT_S, 'TF subscribers')
    t_ns, p, q = helix_samples(30, rate_hz=10.0)
    # map -> odom first: no source needs it until odom -> base_link arrives (kept pending)
    for i in range(30):
        pub.publish(TFMessage(transforms=[
            conv.transform_stamped(int(t_ns[i]), 'map', 'odom', 0.1 * p[i], q[i]),
            conv.transform_stamped(int(t_ns[i]) + 1000, 'base_link', 'wheel', p[i], q[i])]))
    tree = h.node.sources.frames.tf
    wait_for(h.executor, lambda: ('map', 'odom') in tree.edges
             and tree.edges[('map', 'odom')].received >= 30, SPIN_TIMEOUT_S, 'map -> odom')
    # a trigger on the chain waits until odom -> base_link arrives: a TF sample serves it
    t_shot = int(t_ns[12]) + 30_000_000
    h.publisher('/frames_test/shot', Header).publish(Header(stamp=conv.ns_to_stamp(t_shot)))
    trig = h.node.triggers.items[0]
    wait_for(h.executor, lambda: trig.received == 1, SPIN_TIMEOUT_S, 'the trigger')
    assert trig.pending and not shots
    for i in range(30):
        pub.publish(TFMessage(transforms=[
            conv.transform_stamped(int(t_ns[i]) + 5_000_000, 'odom', 'base_link', p[i], q[i])]))
    static.publish(TFMessage(transforms=[conv.transform_stamped(
        T0_NS, 'base_link', 'base_footprint', (0.0, 0.0, -0.01), (0.0, 0.0, 0.0, 1.0))]))
    wait_for(h.executor, lambda: tree.edges.get(('odom', 'base_link')) is not None
             and tree.edges[('odom', 'base_link')].received >= 30
             and ('base_link', 'base_footprint') in tree.edges, SPIN_TIMEOUT_S, 'the tree')
    edges = tree.edges
    shared = edges[('odom', 'base_link')]
    # one spline for odom -> base_link, used by both; the wheel is known but not kept
    assert shared.users == ['foot', 'robot'] and shared.state.curve.n_samples == 30
    assert shared.state.config.window_s == 90.0 and shared.state.config.method == 'spline'
    assert edges[('map', 'odom')].state.config.method == 'linear'
    assert edges[('map', 'odom')].state.curve.n_samples == 30   # the pending tail kept them
    assert edges[('base_link', 'wheel')].state is None
    assert not edges[('base_link', 'wheel')].users  # no source needs it
    t_mid = int(t_ns[10]) + 20_000_000
    _, _, status, response = h.client.get_pose_arrays('robot', [t_mid])
    assert response.success and status[0] == st.OK, response.message
    wait_for(h.executor, lambda: shots, SPIN_TIMEOUT_S, 'the trigger pose')
    p_shot, _, _, _ = h.client.get_pose_arrays('robot', [t_shot])
    assert conv.stamp_to_ns(shots[0].header.stamp) == t_shot and shots[0].header.frame_id == 'map'
    assert np.allclose(conv.pose_tuple(shots[0].pose)[0], p_shot[0], atol=1e-12)

    got = []
    h.driver.create_subscription(DiagnosticArray, '/diagnostics', got.append,
                                 publisher_profile())
    wait_for(h.executor, lambda: h.node.diagnostics._pub.get_subscription_count() > 0,
             SPIN_TIMEOUT_S, 'a /diagnostics subscriber')
    with h.node.lock:
        h.node.diagnostics.publish()
    wait_for(h.executor, lambda: got, SPIN_TIMEOUT_S, 'diagnostics')
    by_name = {s.name.split(': ', 1)[1]: {kv.key: kv.value for kv in s.values}
               for s in got[0].status}
    assert by_name['source foot']['edges'] == (
        'odom -> base_link (spline), base_link -> base_footprint (static)')
    assert 'map -> odom (linear)' in by_name['source robot']['edges']
    assert by_name['tf edge odom -> base_link']['used_by'] == 'foot, robot'
    assert by_name['tf edge map -> odom']['method'] == 'linear'
    assert by_name['tf edge base_link -> base_footprint']['static'] == 'true'
    assert 'tf edge base_link -> wheel' not in by_name

    # a TF source has no method of its own: a runtime change is refused with the reason
    result = h.node.set_parameters([Parameter('foot.method', value='linear')])[0]
    assert not result.successful and 'tf_method' in result.reason
    result = h.node.set_parameters([Parameter('foot.time_offset_s', value=0.5)])[0]
    assert not result.successful and 'no clock of its own' in result.reason
    # a window change reaches the edges the source owns
    assert h.node.set_parameters([Parameter('robot.window_s', value=120.0)])[0].successful
    assert shared.state.config.window_s == 120.0

    # reset: the dynamic edges are cleared, the static one stays (latched, it would not return)
    assert h.client.reset().success
    _, _, status, _ = h.client.get_pose_arrays('foot', [t_mid])
    assert status[0] == st.NO_DATA
    assert h.node.sources['robot'].newest_ns is None
    assert edges[('base_link', 'base_footprint')].static
    assert ('base_link', 'base_footprint') in {(e.parent, e.child) for e in tree.graph.edges}


def test_offline_config_of_a_tf_source_takes_the_node_edge_methods(shared_data, tmp_path):
    import subprocess

    from helpers import cli_exe

    bag = shared_data / NAV2_BAG
    params = tmp_path / 'params.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [robot, cam]\n'
                      "    tf_edge_methods: ['map->odom:linear']\n"
                      '    robot: {type: TF, parent_frame: map, child_frame: base_link}\n'
                      '    cam: {type: chain, parent_frame: map, child_frame: base_link}\n')

    def run(*args):
        return subprocess.run(['timeout', '-k', '5', '120', str(cli_exe()), 'interpolate',
                               str(bag), '--rate', '5', *map(str, args)],
                              capture_output=True, text=True, timeout=130)

    from_file = run('--config', params, '--source', 'robot', '-o', tmp_path / 'file.txt')
    by_flags = run('--parent', 'map', '--child', 'base_link', '--tf-edge-method',
                   'map->odom:linear', '-o', tmp_path / 'flags.txt')
    spline = run('--parent', 'map', '--child', 'base_link', '-o', tmp_path / 'spline.txt')
    assert from_file.returncode == by_flags.returncode == spline.returncode == 1  # gaps
    assert (tmp_path / 'file.txt').read_text() == (tmp_path / 'flags.txt').read_text()
    assert (tmp_path / 'file.txt').read_text() != (tmp_path / 'spline.txt').read_text()
    # a flag overrides the file's method for its edge
    flag = run('--config', params, '--source', 'robot', '--tf-edge-method', 'map->odom:spline',
               '-o', tmp_path / 'flag.txt')
    assert flag.returncode == 1, flag.stderr
    assert (tmp_path / 'flag.txt').read_text() == (tmp_path / 'spline.txt').read_text()
    chain = run('--config', params, '--source', 'cam', '-o', tmp_path / 'cam.txt')
    assert chain.returncode == 2 and "'cam' is a chain" in chain.stderr, chain.stderr


def test_a_chain_subscribes_to_tf_only_when_it_needs_it(make_harness, rng):
    from tf2_msgs.msg import TFMessage

    # configured edges connect map -> base_link: no TF subscription at all
    params = chain_params()
    params['sources'] = ['loc', 'odo', 'cam']
    h = make_harness({**params, 'cam.child_frame': 'base_link'})
    assert h.node.sources.frames.tf_topics == {}
    assert h.node.count_subscribers('/tf') == 0 and h.node.count_subscribers('/tf_static') == 0
    make_harness.close(h)
    # the camera needs the static base_link -> camera: the chain subscribes, with no TF source
    h = make_harness(params)
    assert set(h.node.sources.frames.tf_topics) == {'/tf', '/tf_static'}
    static = h.driver.create_publisher(TFMessage, '/tf_static', tf_static_profile())
    wait_for(h.executor, lambda: static.get_subscription_count() > 0, SPIN_TIMEOUT_S,
             'the chain subscribing to /tf_static')
    static.publish(TFMessage(transforms=[conv.transform_stamped(T0_NS, 'base_link', 'camera',
                                                                P_MOUNT, Q_MOUNT)]))
    t_ns, p, q = helix_samples(10)
    h.feed('loc', '/frames_test/loc', t_ns, p, q, frame_id='map')
    wait_for(h.executor, lambda: ('base_link', 'camera') in h.node.sources.frames.tf.edges,
             SPIN_TIMEOUT_S, 'the static edge')
    response = h.client.get_pose('cam', [int(t_ns[3])])
    # the odometry has no sample yet: the chain resolves and names the edge it waits for
    assert response.success and list(response.status) == [st.NO_DATA], response.message
    assert 'edge odom -> base_link' in response.message, response.message
