"""The frame tree of pose_interp.core.frames: tf2 parity, statuses, errors, composed twists."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from pose_interp.core.errors import (
    ConfigError,
    DisconnectedFramesError,
    FrameCycleError,
    FrameError,
    FrameParentConflictError,
    InvalidPositionError,
    InvalidQuaternionError,
    UnknownFrameError,
)
from pose_interp.core.frames import (
    STATUS_RANK,
    FrameGraph,
    parse_edge_methods,
    parse_edge_name,
)
from pose_interp.core.spline import PoseSpline
from pose_interp.core.status import EXTRAPOLATED, IN_GAP, NO_DATA, OK, OUT_OF_RANGE

T0_NS = 1_700_000_000_000_000_000  # epoch-sized stamps, as on a robot
S = 1_000_000_000


def _random_samples(rng, n, dt_ns, jitter=0.3):
    """Stamps with jittered spacing, positions of a random walk, rotations of a random walk."""
    steps = (dt_ns * (1.0 + jitter * rng.uniform(-1.0, 1.0, n))).astype(np.int64)
    t = T0_NS + np.cumsum(steps) - steps[0]
    p = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    rotvec = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)
    return t, p, Rotation.from_rotvec(rotvec).as_quat()


def _smooth_samples(n, dt_ns, phase):
    """Samples of a smooth motion (for derivatives)."""
    t = T0_NS + np.arange(n, dtype=np.int64) * dt_ns
    s = (t - T0_NS) / S
    p = np.stack([np.sin(0.7 * s + phase), 0.5 * np.cos(0.4 * s), 0.2 * s], axis=1)
    rotvec = np.stack([0.3 * np.sin(0.5 * s + phase), 0.2 * s, 0.4 * np.cos(0.3 * s)], axis=1)
    return t, p, Rotation.from_rotvec(rotvec).as_quat()


# ------------------------------------------------------------------ an independent tf2 oracle

def _tf2_edge_matrix(t_s, p_s, q_s, t):
    """tf2's TimeCache interpolation at ``t``: lerp + slerp in the bracket, as a 4x4 matrix."""
    i = int(np.searchsorted(t_s, t, side='right')) - 1
    i = min(max(i, 0), len(t_s) - 2)
    r = (t - t_s[i]) / (t_s[i + 1] - t_s[i])
    p = p_s[i] + r * (p_s[i + 1] - p_s[i])
    rot = Slerp([0.0, 1.0], Rotation.from_quat(q_s[i:i + 2]))([r])[0]
    m = np.eye(4)
    m[:3, :3] = rot.as_matrix()
    m[:3, 3] = p
    return m


def _static_matrix(p, q):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(q).as_matrix()
    m[:3, 3] = p
    return m


@pytest.fixture
def tree(rng):
    """
    Map -> odom -> base_link -> camera (static), base_link -> wheel, all dynamic edges linear.

    Returns the graph and the raw edge data the oracle uses.
    """
    g = FrameGraph()
    raw = {}
    for parent, child, n, dt in (('map', 'odom', 40, S // 10),
                                 ('odom', 'base_link', 400, S // 100),
                                 ('base_link', 'wheel', 200, S // 50)):
        t, p, q = _random_samples(rng, n, dt)
        g.set_dynamic(parent, child, PoseSpline(t, p, q, method='linear', max_gap_s=10.0))
        raw[(parent, child)] = ('dynamic', t, p, q)
    p_cam, q_cam = np.array([0.1, -0.05, 0.3]), Rotation.from_rotvec([0.3, -1.2, 0.4]).as_quat()
    g.set_static('base_link', 'camera', p_cam, q_cam)
    raw[('base_link', 'camera')] = ('static', None, p_cam, q_cam)
    return g, raw


def _oracle(raw, path, t):
    """Compose 4x4 matrices along ``path`` (list of (parent, child, inverted))."""
    out = np.eye(4)
    for parent, child, inverted in path:
        kind, ts, p, q = raw[(parent, child)]
        m = _static_matrix(p, q) if kind == 'static' else _tf2_edge_matrix(
            (ts - T0_NS) / S, p, q, (t - T0_NS) / S)
        out = out @ (np.linalg.inv(m) if inverted else m)
    return out


@pytest.mark.parametrize('target,source,path', [
    ('map', 'camera', [('map', 'odom', False), ('odom', 'base_link', False),
                       ('base_link', 'camera', False)]),
    ('camera', 'map', [('base_link', 'camera', True), ('odom', 'base_link', True),
                       ('map', 'odom', True)]),
    ('camera', 'wheel', [('base_link', 'camera', True), ('base_link', 'wheel', False)]),
    ('wheel', 'odom', [('base_link', 'wheel', True), ('odom', 'base_link', True)]),
    ('odom', 'base_link', [('odom', 'base_link', False)]),
])
def test_linear_chain_matches_tf2(tree, rng, target, source, path):
    g, raw = tree
    ends = [raw[k][1] for k in raw if raw[k][0] == 'dynamic']
    lo, hi = max(int(t[0]) for t in ends), min(int(t[-1]) for t in ends)
    t_query = np.sort(rng.integers(lo, hi, size=60))
    got = g.lookup(target, source, t_query)
    assert np.all(got.status == OK) and np.all(got.limiting == -1)
    assert [(s.edge.parent, s.edge.child, s.inverted) for s in got.steps] == path
    for i, t in enumerate(t_query.tolist()):
        want = _oracle(raw, path, t)
        np.testing.assert_allclose(got.p_xyz[i], want[:3, 3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(Rotation.from_quat(got.q_xyzw[i]).as_matrix(), want[:3, :3],
                                   rtol=0, atol=1e-12)
        p1, q1, s1, msg = g.pose_at(target, source, t)
        assert s1 == OK and msg == ''
        np.testing.assert_allclose(p1, got.p_xyz[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(q1, got.q_xyzw[i], rtol=0, atol=1e-12)


def test_same_frame_is_identity(tree):
    g, _ = tree
    got = g.lookup('base_link', '/base_link', [T0_NS, T0_NS + S], with_twist=True)
    assert got.steps == ()
    np.testing.assert_array_equal(got.p_xyz, 0.0)
    np.testing.assert_array_equal(got.q_xyzw, [[0, 0, 0, 1]] * 2)
    np.testing.assert_array_equal(got.status, OK)
    np.testing.assert_array_equal(got.v_xyz, 0.0)


def test_leading_slash_and_scalar_stamp(tree):
    g, raw = tree
    t = int(raw[('odom', 'base_link')][1][10]) + 1234
    a = g.lookup('/map', '/camera', t)
    b = g.lookup('map', 'camera', np.array([t]))
    assert len(a) == 1 and a.target_frame == 'map'
    np.testing.assert_array_equal(a.p_xyz, b.p_xyz)


def test_spline_appends_are_seen(rng):
    t, p, q = _random_samples(rng, 20, S // 10)
    spline = PoseSpline(t[:10], p[:10], q[:10], method='linear')
    g = FrameGraph()
    g.set_dynamic('odom', 'base_link', spline)
    late = int(t[15])
    assert g.lookup('odom', 'base_link', late).status[0] == OUT_OF_RANGE
    for i in range(10, 20):
        spline.append(int(t[i]), p[i], q[i])
    got = g.lookup('odom', 'base_link', late)
    assert got.status[0] == OK
    np.testing.assert_allclose(got.p_xyz[0], p[15], atol=1e-12)


def test_a_leaf_added_without_checks_is_the_edge_set_dynamic_makes(rng):
    t, p, q = _random_samples(rng, 20, S // 10)
    spline = PoseSpline(t, p, q, method='linear')
    checked, fast = FrameGraph(), FrameGraph()
    for g in (checked, fast):
        g.set_dynamic('map', 'odom', spline)
    checked.set_dynamic('odom', 'base_link', spline)
    fast.add_leaf('odom', 'base_link', spline)
    for g in (checked, fast):
        g.set_dynamic('base_link', 'camera', spline)  # the leaf takes a child of its own
    assert fast.frames == checked.frames and fast.n_frames == checked.n_frames == 4
    assert fast.parent_of('base_link') == 'odom' and fast.children_of('odom') == ('base_link',)
    a, b = (g.lookup('map', 'camera', t[5:15]) for g in (checked, fast))
    np.testing.assert_array_equal(a.p_xyz, b.p_xyz)
    np.testing.assert_array_equal(a.status, b.status)
    fast.remove_edge('odom', 'base_link')
    assert fast.n_frames == 4 and 'base_link' in fast  # still the parent of camera


def test_replace_and_remove_edges(rng):
    g = FrameGraph()
    g.set_static('a', 'b', (1.0, 0.0, 0.0), (0, 0, 0, 1))
    v0 = g.version
    np.testing.assert_allclose(g.lookup('a', 'b', 0).p_xyz[0], [1, 0, 0])
    g.set_static('a', 'b', (2.0, 0.0, 0.0), (0, 0, 0, 1))  # same edge: replaced
    assert g.version > v0 and len(g) == 1
    np.testing.assert_allclose(g.lookup('a', 'b', 0).p_xyz[0], [2, 0, 0])
    g.remove_edge('a', 'b')
    with pytest.raises(UnknownFrameError, match="'a'"):
        g.lookup('a', 'b', 0)
    # With the edge gone, b may take another parent.
    g.set_static('c', 'b', (0.0, 3.0, 0.0), (0, 0, 0, 1))
    assert g.parent_of('b') == 'c' and g.roots == ('c',)


# ------------------------------------------------------------------ statuses

def _two_edge_graph(rng, *, extrapolation='none'):
    """Edges a -> b over [0, 10] s and b -> c over [5, 15] s, both 10 Hz, linear."""
    g = FrameGraph()
    for parent, child, start in (('a', 'b', 0), ('b', 'c', 5 * S)):
        t = T0_NS + start + np.arange(101, dtype=np.int64) * (S // 10)
        p = rng.normal(size=(101, 3))
        q = Rotation.random(101, random_state=int(rng.integers(1 << 31))).as_quat()
        g.set_dynamic(parent, child, PoseSpline(t, p, q, method='linear', max_gap_s=1.0,
                                                extrapolation=extrapolation,
                                                max_extrapolation_s=0.5))
    return g


def test_status_is_the_worst_edge_and_names_it(rng):
    g = _two_edge_graph(rng)
    t = T0_NS + np.array([7 * S, 2 * S, 12 * S, 20 * S])
    got = g.lookup('a', 'c', t)
    np.testing.assert_array_equal(got.status, [OK, OUT_OF_RANGE, OUT_OF_RANGE, OUT_OF_RANGE])
    # a -> b is step 0 and b -> c step 1; at 20 s both are out of range: the one nearer the
    # target (a) is named.
    np.testing.assert_array_equal(got.limiting, [-1, 1, 0, 0])
    assert np.all(np.isnan(got.p_xyz[1:])) and np.all(np.isfinite(got.p_xyz[0]))
    assert got.message(0) == ''
    assert 'edge b -> c' in got.message(1) and 'before its oldest sample' in got.message(1)
    assert 'edge a -> b' in got.message(2) and 'after its newest sample' in got.message(2)
    assert 'OUT_OF_RANGE' in got.message(2)
    assert got.limiting_edge(1).name == 'b -> c'
    summary = got.summary()
    assert '3 of 4 stamps not OK' in summary and 'edge a -> b OUT_OF_RANGE 2' in summary
    # Seen from c, the steps run c -> b first.
    back = g.lookup('c', 'a', t)
    np.testing.assert_array_equal(back.limiting, [-1, 0, 1, 0])


def test_extrapolated_edge_gives_a_pose_and_is_named(rng):
    g = _two_edge_graph(rng, extrapolation='hold')
    t = T0_NS + 10 * S + S // 4  # a -> b is 0.25 s past its newest sample, b -> c is inside
    got = g.lookup('a', 'c', t)
    assert got.status[0] == EXTRAPOLATED and got.limiting[0] == 0
    assert np.all(np.isfinite(got.p_xyz[0]))
    p, q, s, msg = g.pose_at('a', 'c', t)
    assert s == EXTRAPOLATED and 'edge a -> b: EXTRAPOLATED' in msg
    np.testing.assert_allclose(p, got.p_xyz[0], atol=1e-12)


def test_gap_no_data_ranking(rng):
    g = FrameGraph()
    t = T0_NS + np.array([0, 1, 2, 10, 11, 12], dtype=np.int64) * S
    p = rng.normal(size=(6, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (6, 1))
    g.set_dynamic('a', 'b', PoseSpline(t, p, q, method='linear', max_gap_s=2.0))
    g.set_dynamic('b', 'c', PoseSpline(method='linear'))  # no sample yet
    g.set_dynamic('c', 'd', PoseSpline(t[:3], p[:3], q[:3], method='linear'))
    mid = T0_NS + 5 * S
    assert g.lookup('a', 'b', mid).status[0] == IN_GAP
    # NO_DATA outranks IN_GAP; IN_GAP (step 0) ties with OUT_OF_RANGE (step 2): nearest wins.
    assert g.lookup('a', 'd', mid).status[0] == NO_DATA
    assert 'holds no sample' in g.lookup('a', 'd', mid).message(0)
    g.remove_edge('b', 'c')
    g.set_static('b', 'c', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    got = g.lookup('a', 'd', mid)
    assert got.status[0] == IN_GAP and got.limiting[0] == 0
    assert 'in a gap' in got.message(0)
    got = g.lookup('d', 'a', mid)
    assert got.status[0] == OUT_OF_RANGE and got.steps[got.limiting[0]].edge.name == 'c -> d'
    assert g.pose_at('d', 'a', mid)[2] == OUT_OF_RANGE
    assert STATUS_RANK[IN_GAP] == STATUS_RANK[OUT_OF_RANGE] < STATUS_RANK[NO_DATA]


# ------------------------------------------------------------------ errors

def test_unknown_frame_names_it_and_lists_known(tree):
    g, _ = tree
    with pytest.raises(UnknownFrameError) as info:
        g.lookup('map', 'lidar', T0_NS)
    text = str(info.value)
    assert "'lidar'" in text and 'base_link' in text and 'camera' in text
    with pytest.raises(UnknownFrameError, match="'nowhere'"):
        g.pose_at('nowhere', 'map', T0_NS)
    with pytest.raises(UnknownFrameError, match='no edge map -> camera'):
        g.edge('map', 'camera')


def test_disconnected_trees_name_both_frames_and_roots(tree):
    g, _ = tree
    g.set_static('world', 'marker', (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    with pytest.raises(DisconnectedFramesError) as info:
        g.lookup('camera', 'marker', T0_NS)
    text = str(info.value)
    assert "'camera'" in text and "'marker'" in text and "'map'" in text and "'world'" in text
    assert isinstance(info.value, ValueError)


def test_second_parent_is_refused(tree):
    g, _ = tree
    with pytest.raises(FrameParentConflictError) as info:
        g.set_static('map', 'base_link', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    text = str(info.value)
    assert "'base_link'" in text and "'odom'" in text and 'map -> base_link' in text
    assert g.parent_of('base_link') == 'odom'  # unchanged


def test_cycles_are_refused(tree):
    g, _ = tree
    with pytest.raises(FrameCycleError) as info:
        g.set_static('camera', 'map', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    assert 'map -> odom -> base_link -> camera -> map' in str(info.value)
    with pytest.raises(FrameCycleError, match='own parent'):
        g.set_static('odom', '/odom', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    assert 'map' not in g.children_of('camera')


def test_bad_names_and_transforms():
    g = FrameGraph()
    with pytest.raises(FrameError, match='empty'):
        g.set_static('/', 'b', (0, 0, 0), (0, 0, 0, 1))
    with pytest.raises(FrameError, match='string'):
        g.set_static(None, 'b', (0, 0, 0), (0, 0, 0, 1))
    with pytest.raises(InvalidPositionError, match='a -> b'):
        g.set_static('a', 'b', (0, math.nan, 0), (0, 0, 0, 1))
    with pytest.raises(InvalidQuaternionError, match='a -> b'):
        g.set_static('a', 'b', (0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(FrameError, match='PoseSpline'):
        g.set_dynamic('a', 'b', [(0, 0, 0)])
    assert len(g) == 0
    with pytest.raises(UnknownFrameError, match='no edges'):
        g.lookup('a', 'b', 0)


def test_edge_method_strings():
    assert parse_edge_name(' map -> /odom ') == ('map', 'odom')
    assert parse_edge_methods(['map->odom:linear', 'odom->base_link: spline']) == {
        ('map', 'odom'): 'linear', ('odom', 'base_link'): 'spline'}
    for bad, match in (('map->odom', 'parent->child:method'), ('map:linear', 'parent->child'),
                       ('->odom:linear', 'parent->child'), ('map->odom:wiggly', "'wiggly'")):
        with pytest.raises(ConfigError, match=match):
            parse_edge_methods([bad])
    with pytest.raises(ConfigError, match='already has'):
        parse_edge_methods(['a->b:linear', 'a -> b:spline'])


# ------------------------------------------------------------------ twists

@pytest.fixture
def smooth_tree():
    """Spline edges of smooth motions: map -> odom -> base_link -> camera (static), -> wheel."""
    g = FrameGraph()
    for k, (parent, child, dt) in enumerate((('map', 'odom', S // 20),
                                             ('odom', 'base_link', S // 50),
                                             ('base_link', 'wheel', S // 30))):
        t, p, q = _smooth_samples(400, dt, phase=0.7 * k)
        g.set_dynamic(parent, child, PoseSpline(t, p, q, method='spline'))
    g.set_static('base_link', 'camera', (0.2, 0.1, 0.5),
                 Rotation.from_rotvec([0.4, 0.1, -0.9]).as_quat())
    return g


@pytest.mark.parametrize('target,source', [('map', 'camera'), ('camera', 'map'),
                                           ('camera', 'wheel'), ('wheel', 'odom')])
def test_twist_matches_finite_differences(smooth_tree, target, source):
    g = smooth_tree
    h = 100_000  # 0.1 ms
    t = T0_NS + np.array([2, 3, 5, 6], dtype=np.int64) * S + 12_345_678
    mid = g.lookup(target, source, t, with_twist=True)
    ahead = g.lookup(target, source, t + h)
    behind = g.lookup(target, source, t - h)
    assert np.all(mid.status == OK)
    v_fd = (ahead.p_xyz - behind.p_xyz) / (2 * h / S)
    # Spatial (target-frame) angular velocity: R(t + h) R(t - h)^T = exp(hat(omega) 2h).
    r_rel = Rotation.from_quat(ahead.q_xyzw) * Rotation.from_quat(behind.q_xyzw).inv()
    w_fd = r_rel.as_rotvec() / (2 * h / S)
    scale = 1.0 + np.abs(mid.v_xyz).max()
    np.testing.assert_allclose(mid.v_xyz, v_fd, rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(mid.omega_xyz, w_fd, rtol=0, atol=1e-5 * scale)
    # Not only the last edge's: the chain's twist differs from every single edge's.
    for step in mid.steps:
        if not step.edge.static:
            assert not np.allclose(step.edge.spline.velocity(t)[0], mid.v_xyz, atol=1e-3)


def test_one_edge_twist_is_the_splines(smooth_tree):
    g = smooth_tree
    t = T0_NS + np.array([2, 4], dtype=np.int64) * S
    got = g.lookup('odom', 'base_link', t, with_twist=True)
    v, w = g.edge('odom', 'base_link').spline.velocity(t, frame='parent')
    np.testing.assert_allclose(got.v_xyz, v, atol=1e-12)
    np.testing.assert_allclose(got.omega_xyz, w, atol=1e-12)


def test_twist_nan_where_no_pose(smooth_tree):
    g = smooth_tree
    got = g.lookup('map', 'camera', [T0_NS - S, T0_NS + 2 * S], with_twist=True)
    assert got.status[0] == OUT_OF_RANGE
    assert np.all(np.isnan(got.v_xyz[0])) and np.all(np.isfinite(got.v_xyz[1]))


@pytest.mark.parametrize('extrapolation', ['none', 'hold', 'linear'])
def test_few_stamp_path_equals_the_array_path(rng, extrapolation):
    """Up to SCALAR_LOOKUP_MAX_STAMPS stamps take the plain-float path; the answers agree."""
    from pose_interp.core.frames import SCALAR_LOOKUP_MAX_STAMPS

    g = _two_edge_graph(rng, extrapolation=extrapolation)
    t = T0_NS + np.array([7 * S + 123, 2 * S, 12 * S, 20 * S, 10 * S + S // 4, 4 * S + S // 3])
    assert t.shape[0] <= SCALAR_LOOKUP_MAX_STAMPS
    for target, source in (('a', 'c'), ('c', 'a'), ('b', 'a')):
        few = g.lookup(target, source, t)
        many = g.lookup(target, source, np.tile(t, 3))
        assert len(many) > SCALAR_LOOKUP_MAX_STAMPS
        n = t.shape[0]
        np.testing.assert_array_equal(few.status, many.status[:n])
        np.testing.assert_array_equal(few.limiting, many.limiting[:n])
        np.testing.assert_allclose(few.p_xyz, many.p_xyz[:n], rtol=0, atol=1e-12)
        np.testing.assert_allclose(few.q_xyzw, many.q_xyzw[:n], rtol=0, atol=1e-12)
        assert [few.message(i) for i in range(n)] == [many.message(i) for i in range(n)]
