"""TF chains offline: ``interpolate --parent A --child B`` over a bag's tree; ``info``'s tree."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from pose_interp.core.errors import FrameParentConflictError, UnknownFrameError
from pose_interp.core.frames import compose_poses
from pose_interp.core.spline import PoseSpline
from pose_interp.core.status import IN_GAP, OK
from pose_interp.io import bags
from pose_interp.io.stamps import NS_PER_S
from pose_interp.io.tf_tree import read_tf_tree
from pose_interp.io.trajectory_files import read_tum

from helpers import cli_exe, write_stamps_file

NAV2 = 'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap'
TF_BAGS = ('nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap', 'evo_tf_bag/tf_example.bag',
           'evo_tf_bag/tf_example')
RUN_TIMEOUT_S = 120


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), *map(str, args)], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)


def _error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if 'error' in line]
    assert len(lines) == 1, proc.stderr
    return lines[0]


def _edge(path, parent, child):
    return bags.read_bag_poses(path, parent=parent, child=child)


def _inside_stamps(rng, *trajs, n=80):
    """Stamps inside every trajectory's span, off the samples."""
    lo = max(int(t.t_ns[0]) for t in trajs)
    hi = min(int(t.t_ns[-1]) for t in trajs)
    return np.unique(rng.integers(lo, hi, size=n))


def _tf2_lerp_slerp(traj, t):
    """tf2's per-edge interpolation at ``t``, written independently (scipy's Slerp)."""
    i = int(np.searchsorted(traj.t_ns, t, side='right')) - 1
    i = min(max(i, 0), len(traj) - 2)
    r = (t - int(traj.t_ns[i])) / (int(traj.t_ns[i + 1]) - int(traj.t_ns[i]))
    p = traj.p_xyz[i] + r * (traj.p_xyz[i + 1] - traj.p_xyz[i])
    q = Slerp([0.0, 1.0], Rotation.from_quat(traj.q_xyzw[i:i + 2]))([r])[0]
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = q.as_matrix(), p
    return m


def _static_matrix(traj):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(traj.q_xyzw[-1]).as_matrix()
    m[:3, 3] = traj.p_xyz[-1]
    return m


def test_nav2_odom_to_base_footprint(shared_data, tmp_path, rng):
    """The issue's failing command: odom -> base_link (dynamic), base_link -> base_footprint."""
    bag = shared_data / NAV2
    odom = _edge(bag, 'odom', 'base_link')
    foot = _edge(bag, 'base_link', 'base_footprint')
    assert foot.static
    with pytest.raises(bags.TopicError):
        _edge(bag, 'odom', 'base_footprint')  # no direct edge: the chain is needed
    spline = PoseSpline(odom.t_ns, odom.p_xyz, odom.q_xyzw, method='spline')
    t = _inside_stamps(rng, odom)
    t = t[spline.status(t) == OK]
    out = tmp_path / 'foot.txt'
    proc = cli('interpolate', bag, '--parent', 'odom', '--child', 'base_footprint',
               '--at', write_stamps_file(tmp_path / 'at.txt', t), '-o', out)
    assert proc.returncode == 0, proc.stderr
    got = read_tum(out)
    np.testing.assert_array_equal(got.t_ns, t)
    p_ob, q_ob = spline.evaluate(t)
    want_p, want_q = compose_poses(p_ob, q_ob, foot.p_xyz[-1], foot.q_xyzw[-1])
    np.testing.assert_allclose(got.p_xyz, want_p, rtol=0, atol=1e-12)
    angle = (Rotation.from_quat(got.q_xyzw).inv() * Rotation.from_quat(want_q)).magnitude()
    assert angle.max() < 1e-12


def test_nav2_rate_reports_the_limiting_edge(shared_data, tmp_path):
    out = tmp_path / 'rate.txt'
    status = tmp_path / 'status.txt'
    proc = cli('interpolate', shared_data / NAV2, '--parent', 'odom', '--child',
               'base_footprint', '--rate', '20', '-o', out, '--status-out', status)
    # The odometry has a 1.76 s dropout: those stamps are IN_GAP, the edge is named.
    assert proc.returncode == 1, proc.stderr
    assert 'edge odom -> base_link IN_GAP' in proc.stderr
    codes = np.array([int(line.split()[1]) for line in status.read_text().splitlines()[1:]])
    assert set(codes.tolist()) == {OK, IN_GAP}
    assert len(read_tum(out)) == int(np.count_nonzero(codes == OK))


def test_nav2_linear_chain_is_tf2(shared_data, tmp_path, rng):
    """The chain map -> odom -> base_link -> base_footprint, all linear, against tf2's rule."""
    bag = shared_data / NAV2
    map_odom = _edge(bag, 'map', 'odom')
    odom = _edge(bag, 'odom', 'base_link')
    foot = _edge(bag, 'base_link', 'base_footprint')
    t = _inside_stamps(rng, map_odom, odom)
    # Keep stamps in brackets shorter than the default gap thresholds (10x median spacing).
    ok = np.ones(t.shape[0], bool)
    for traj in (map_odom, odom):
        i = np.searchsorted(traj.t_ns, t, side='right') - 1
        step = traj.t_ns[i + 1] - traj.t_ns[i]
        ok &= step <= 3 * np.median(np.diff(traj.t_ns))
    t = t[ok]
    for frames, name in ((('map', 'base_footprint'), 'down.txt'),
                         (('base_footprint', 'map'), 'up.txt')):
        out = tmp_path / name
        proc = cli('interpolate', bag, '--parent', frames[0], '--child', frames[1], '--at',
                   write_stamps_file(tmp_path / 'at.txt', t), '-o', out, '--method', 'linear',
                   '--force')
        assert proc.returncode == 0, proc.stderr
        got = read_tum(out)
        np.testing.assert_array_equal(got.t_ns, t)
        for k, stamp in enumerate(t.tolist()):
            m = (_tf2_lerp_slerp(map_odom, stamp) @ _tf2_lerp_slerp(odom, stamp)
                 @ _static_matrix(foot))
            if frames[0] == 'base_footprint':
                m = np.linalg.inv(m)
            np.testing.assert_allclose(got.p_xyz[k], m[:3, 3], rtol=0, atol=1e-12)
            np.testing.assert_allclose(Rotation.from_quat(got.q_xyzw[k]).as_matrix(), m[:3, :3],
                                       rtol=0, atol=1e-12)


def test_edge_method_override(shared_data, tmp_path, rng):
    bag = shared_data / NAV2
    map_odom = _edge(bag, 'map', 'odom')
    t = _inside_stamps(rng, map_odom, n=20)
    at = write_stamps_file(tmp_path / 'at.txt', t)
    outs = {}
    mixed = ['--method', 'spline', '--tf-edge-method', 'map->odom:linear']
    for label, extra in (('lin', ['--method', 'linear']), ('mixed', mixed)):
        outs[label] = tmp_path / f'{label}.txt'
        proc = cli('interpolate', bag, '--parent', 'map', '--child', 'odom', '--at', at,
                   '-o', outs[label], *extra)
        assert proc.returncode in (0, 1), proc.stderr
    np.testing.assert_array_equal(read_tum(outs['lin']).p_xyz, read_tum(outs['mixed']).p_xyz)
    err = _error_line(cli('interpolate', bag, '--parent', 'map', '--child', 'odom', '--at', at,
                          '-o', tmp_path / 'x.txt', '--tf-edge-method', 'map->odom:wiggly'))
    assert "'wiggly'" in err
    assert not (tmp_path / 'x.txt').exists()


@pytest.mark.parametrize('name', TF_BAGS)
def test_info_lists_the_tf_tree(shared_data, name):
    bag = shared_data / name
    tree = read_tf_tree(bag)
    proc = cli('info', bag)
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    assert f'TF tree: {len(tree.frames)} frames, {len(tree.edges)} edges, 1 root' in text
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith('TF tree:'))
    listed = lines[start + 1:]
    # Every frame once, indented under its parent (one level deeper).
    depth = {line.split()[0]: (len(line) - len(line.lstrip())) // 2 for line in listed}
    assert set(depth) == set(tree.frames)
    for e in tree.edges:
        assert depth[e.child] == depth[e.parent] + 1
        line = next(x for x in listed if x.split()[0] == e.child)
        assert ('(static)' in line) == e.static
        if not e.static:
            assert f'{e.count} transforms' in line and 'Hz' in line
    record = json.loads(cli('info', bag, '--json').stdout)['tf_tree']
    assert [(r['parent'], r['child'], r['static']) for r in record] == [
        (e.parent, e.child, e.static) for e in tree.edges]


def test_nav2_tree_shape(shared_data):
    tree = read_tf_tree(shared_data / NAV2)
    assert len(tree.frames) == 34 and len(tree.edges) == 33 and not tree.conflicts
    kinds = {(e.parent, e.child): e.static for e in tree.edges}
    assert kinds[('map', 'odom')] is False and kinds[('odom', 'base_link')] is False
    assert kinds[('base_link', 'base_footprint')] is True
    assert tree.edge('map', 'odom').count == 921
    assert 9.0 < tree.edge('map', 'odom').rate_hz < 10.5
    graph = tree.graph('linear', lookup=('map', 'base_footprint'))
    # Only the chain's dynamic edges get samples; the wheels stay empty.
    assert graph.edge('odom', 'base_link').spline.n_samples == 2639
    assert graph.edge('base_link', 'left_wheel').spline.n_samples == 0
    with pytest.raises(UnknownFrameError, match="'lidar'"):
        tree.graph('linear', lookup=('map', 'lidar'))


# ------------------------------------------------------------------ bags written here

def _write_tf_bag(path, transforms, static=()):
    """A rosbag2 (MCAP) bag of /tf and /tf_static: rows ``(t_ns, parent, child, p, q)``."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types

    def tf_message(rows):
        out = []
        for t, parent, child, p, q in rows:
            sec, nanosec = divmod(int(t), NS_PER_S)
            out.append(T['geometry_msgs/msg/TransformStamped'](
                header=T['std_msgs/msg/Header'](
                    stamp=T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec),
                    frame_id=parent),
                child_frame_id=child,
                transform=T['geometry_msgs/msg/Transform'](
                    translation=T['geometry_msgs/msg/Vector3'](x=p[0], y=p[1], z=p[2]),
                    rotation=T['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2],
                                                                w=q[3]))))
        return T['tf2_msgs/msg/TFMessage'](transforms=out)

    with Writer(path, version=bags.ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP) as w:
        tf = w.add_connection('/tf', bags.TF_MESSAGE, typestore=store)
        for row in transforms:
            w.write(tf, int(row[0]), store.serialize_cdr(tf_message([row]), bags.TF_MESSAGE))
        if static:
            st = w.add_connection('/tf_static', bags.TF_MESSAGE, typestore=store)
            w.write(st, int(static[0][0]), store.serialize_cdr(tf_message(static),
                                                               bags.TF_MESSAGE))
    return path


def _rows(parent, child, n=20, t0=10 * NS_PER_S, dx=0.1):
    return [(t0 + k * NS_PER_S // 10, parent, child, (dx * k, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
            for k in range(n)]


def _query(bag, tmp_path, parent, child, *extra):
    return cli('interpolate', bag, '--parent', parent, '--child', child, '--rate', '10',
               '-o', tmp_path / 'out.txt', *extra)


def test_disconnected_frames(tmp_path):
    bag = _write_tf_bag(tmp_path / 'two_trees', _rows('odom', 'base') + _rows('world', 'tag'))
    err = _error_line(_query(bag, tmp_path, 'base', 'tag'))
    for name in ("'base'", "'tag'", "'odom'", "'world'", 'not connected'):
        assert name in err
    assert not (tmp_path / 'out.txt').exists()


def test_frame_with_two_parents(tmp_path):
    bag = _write_tf_bag(tmp_path / 'two_parents', _rows('odom', 'base') + _rows('map', 'base'),
                        static=[(0, 'base', 'camera', (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))])
    err = _error_line(_query(bag, tmp_path, 'odom', 'camera'))
    assert "'base'" in err and "'map'" in err and "'odom'" in err and 'parent' in err
    with pytest.raises(FrameParentConflictError):
        read_tf_tree(bag).graph('linear')
    info = cli('info', bag)
    assert info.returncode == 0 and "frame 'base' has 2 parents (map, odom)" in info.stdout


def test_cycle(tmp_path):
    bag = _write_tf_bag(tmp_path / 'cycle', _rows('a', 'b') + _rows('b', 'c') + _rows('c', 'a'))
    err = _error_line(_query(bag, tmp_path, 'a', 'c'))
    assert 'cycle' in err and 'a -> b -> c -> a' in err
    info = cli('info', bag)
    assert info.returncode == 0 and 'TF tree: 3 frames, 3 edges, 0 roots' in info.stdout


def test_unknown_frame(shared_data, tmp_path):
    err = _error_line(_query(shared_data / NAV2, tmp_path, 'map', 'lidar'))
    assert "'lidar'" in err and 'known frames' in err and str(shared_data / NAV2) in err


def test_invalid_sample_on_the_chain(tmp_path):
    rows = _rows('odom', 'base')
    rows[5] = rows[5][:3] + ((float('nan'), 0.0, 0.0), rows[5][4])
    bag = _write_tf_bag(tmp_path / 'nan', rows,
                        static=[(0, 'base', 'camera', (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))])
    err = _error_line(_query(bag, tmp_path, 'odom', 'camera'))
    assert 'odom -> base' in err and '--skip-invalid' in err
    proc = _query(bag, tmp_path, 'odom', 'camera', '--skip-invalid', '--method', 'linear')
    assert proc.returncode == 0, proc.stderr
    assert 'dropped 1 samples' in proc.stderr
    got = read_tum(tmp_path / 'out.txt')
    np.testing.assert_allclose(got.p_xyz[:, 0], 0.1 * np.arange(20), atol=1e-12)
    np.testing.assert_allclose(got.p_xyz[:, 2], 0.1, atol=1e-12)
