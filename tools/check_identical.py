"""
Check that a change leaves the core's outputs bit-identical on the shared recordings.

For every shared recording and every interpolation method, a ``PoseSpline`` is built on every
other sample (the rest are held out), then asked for poses, statuses, velocities and
accelerations at the held-out stamps, at a few stamps past the ends (linear extrapolation), one
stamp at a time through the scalar path, and again after being grown by appends (the node's
path); a ``SourceState`` (the node's store) is fed the same samples one by one and queried.

Usage::

    .venv/bin/python tools/check_identical.py --save /tmp/core_ref.npz     # before the change
    .venv/bin/python tools/check_identical.py --compare /tmp/core_ref.npz  # after it

``--compare`` exits 1 and names every array that differs (by bits, NaNs equal to NaNs).
Keep the reference outside the repository.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
import warnings

import numpy as np

# Long recordings are cut to this many samples, so that the check finishes in minutes.
MAX_SAMPLES = 600
# Methods whose appends re-solve a window are checked on fewer samples.
METHOD_MAX_SAMPLES = {'smoothing': 160}
# Stamps asked through the scalar path per recording and method.
SCALAR_STAMPS = 40
# Linear extrapolation reach (s) and the stamps asked past each end.
EXTRAPOLATION_S = 0.2
EXTRAPOLATION_STAMPS = 5


def _recordings(root: Path):
    from pose_interp.io.bags import read_bag_poses
    from pose_interp.io.trajectory_files import read_trajectory

    files = [
        ('tum_fr1xyz', lambda: read_trajectory(
            root / 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt')),
        ('tum_fr1xyz_rgbdslam', lambda: read_trajectory(
            root / 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-rgbdslam.txt')),
        ('tum_fr2desk', lambda: read_trajectory(
            root / 'tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt')),
        ('euroc_v102_gt', lambda: read_trajectory(root / 'euroc_v102/V102_groundtruth.csv')),
        ('euroc_v102_est', lambda: read_trajectory(root / 'euroc_v102/V102.txt')),
        ('kitti_00', lambda: read_trajectory(root / 'kitti_00/KITTI_00_gt.txt', 'kitti',
                                             root / 'kitti_00/KITTI_00_gt_times.txt')),
        ('evo_ros_bag', lambda: read_bag_poses(root / 'evo_ros_example_bag/ROS_example.bag',
                                               'groundtruth')),
        ('evo_ros_mcap', lambda: read_bag_poses(
            root / 'evo_ros_example_bag/derived/ROS_example_mcap', 'S-PTAM')),
        ('evo_tf_bag', lambda: read_bag_poses(root / 'evo_tf_bag/tf_example', parent='odom',
                                              child='base_footprint')),
        ('nav2_mcap', lambda: read_bag_poses(
            root / 'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap', '/odom')),
    ]
    for name, load in files:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')
                traj = load()
        except Exception as err:  # a recording the readers refuse is reported, not skipped
            print(f'{name}: not read ({type(err).__name__}: {err})', file=sys.stderr)
            yield name, None
            continue
        yield name, traj


def _spline(t, p, q, method, **kw):
    from pose_interp.core.spline import PoseSpline
    return PoseSpline(t, p, q, method=method, **kw)


def _one_recording(out: dict, name: str, traj, methods) -> None:
    t = np.asarray(traj.t_ns, dtype=np.int64)[:MAX_SAMPLES]
    p = np.asarray(traj.p_xyz)[:MAX_SAMPLES]
    q = np.asarray(traj.q_xyzw)[:MAX_SAMPLES]
    out[f'{name}/samples_t'] = t[::2]
    reach = int(EXTRAPOLATION_S * 1e9)
    for method in methods:
        key = f'{name}/{method}'
        cap = METHOD_MAX_SAMPLES.get(method)
        tk, pk, qk = t[:cap:2], p[:cap:2], q[:cap:2]
        held = t[1:cap:2]
        scalar = held[np.linspace(0, held.size - 1, SCALAR_STAMPS).astype(int)]
        outside = np.concatenate([
            tk[0] - np.linspace(1, reach, EXTRAPOLATION_STAMPS).astype(np.int64),
            tk[-1] + np.linspace(1, reach, EXTRAPOLATION_STAMPS).astype(np.int64)])
        spline = _spline(tk, pk, qk, method)
        p_h, q_h, s_h = spline.evaluate_with_status(held)
        out[f'{key}/p'], out[f'{key}/q'], out[f'{key}/status'] = p_h, q_h, s_h
        out[f'{key}/v'], out[f'{key}/w'] = spline.velocity(held)
        out[f'{key}/v_child'], out[f'{key}/w_child'] = spline.velocity(held, frame='child')
        out[f'{key}/a'], out[f'{key}/alpha'] = spline.acceleration(held)
        rows = [spline.pose_at(int(x)) for x in scalar]
        out[f'{key}/scalar_p'] = np.array([r[0] for r in rows])
        out[f'{key}/scalar_q'] = np.array([r[1] for r in rows])
        out[f'{key}/scalar_status'] = np.array([r[2] for r in rows])
        one = [spline.evaluate(int(x)) for x in scalar]
        out[f'{key}/evaluate_one_p'] = np.array([r[0] for r in one])
        out[f'{key}/evaluate_one_q'] = np.array([r[1] for r in one])
        ext = _spline(tk, pk, qk, method, extrapolation='linear',
                      max_extrapolation_s=EXTRAPOLATION_S)
        p_x, q_x, s_x = ext.evaluate_with_status(outside)
        out[f'{key}/ext_p'], out[f'{key}/ext_q'], out[f'{key}/ext_status'] = p_x, q_x, s_x
        out[f'{key}/ext_v'], out[f'{key}/ext_w'] = ext.velocity(outside)
        # The node's path: a small spline grown by single appends, then a batch.
        head = min(8, tk.size)
        grown = _spline(tk[:head], pk[:head], qk[:head], method)
        mid = head + (tk.size - head) // 2
        for i in range(head, mid):
            grown.append(int(tk[i]), pk[i], qk[i])
        grown.append(tk[mid:], pk[mid:], qk[mid:])
        p_g, q_g, s_g = grown.evaluate_with_status(held)
        out[f'{key}/grown_p'], out[f'{key}/grown_q'], out[f'{key}/grown_status'] = p_g, q_g, s_g
        out[f'{key}/grown_v'], out[f'{key}/grown_w'] = grown.velocity(held)
        _store(out, f'{key}/store', tk, pk, qk, held, scalar, method)


def _store(out, key, tk, pk, qk, held, scalar, method) -> None:
    """The node's store, fed one sample at a time, queried as the services query it."""
    from pose_interp.config import SourceConfig
    from pose_interp.store import SourceState

    span_s = (int(tk[-1]) - int(tk[0])) * 1e-9
    state = SourceState(SourceConfig(name='s', method=method, window_s=max(span_s / 3, 1.0)))
    queried = []
    step = max(1, tk.size // 20)
    for i in range(tk.size):
        state.add(int(tk[i]), tuple(pk[i].tolist()), tuple(qk[i].tolist()))
        if i % step == step - 1:
            # one stamp inside the newest held bracket, as a live consumer asks
            r = state.query(np.array([int(tk[i]) - 1]), with_twist=True)
            queried.append(np.concatenate([r.p[0], r.q[0], r.v[0], r.w[0], [r.status[0]]]))
    out[f'{key}/live'] = np.array(queried)
    r = state.query(held, with_twist=True)
    out[f'{key}/p'], out[f'{key}/q'], out[f'{key}/status'] = r.p, r.q, r.status
    out[f'{key}/v'], out[f'{key}/w'] = r.v, r.w
    r = state.query(scalar[:3])
    out[f'{key}/few_p'], out[f'{key}/few_q'], out[f'{key}/few_status'] = r.p, r.q, r.status


def collect(root: Path, methods) -> dict:
    out: dict[str, np.ndarray] = {}
    for name, traj in _recordings(root):
        if traj is None:
            out[f'{name}/unread'] = np.array([1])
            continue
        print(f'{name}: {min(len(traj.t_ns), MAX_SAMPLES)} samples', file=sys.stderr)
        _one_recording(out, name, traj, methods)
    return out


def compare(out: dict, ref_path: Path) -> int:
    ref = dict(np.load(ref_path))
    differ = []
    for key in sorted(set(ref) | set(out)):
        if key not in ref or key not in out:
            differ.append(f'{key}: only in {"the reference" if key in ref else "this run"}')
            continue
        a, b = np.asarray(out[key]), np.asarray(ref[key])
        if a.shape != b.shape:
            differ.append(f'{key}: shape {a.shape} against {b.shape}')
        elif a.dtype.kind == 'f':
            same = (a.view(np.uint64 if a.itemsize == 8 else np.uint32)
                    == b.astype(a.dtype).view(np.uint64 if a.itemsize == 8 else np.uint32))
            same |= np.isnan(a) & np.isnan(b)
            if not np.all(same):
                diff = np.nanmax(np.abs(a - b))
                differ.append(f'{key}: {int(np.count_nonzero(~same))} values differ '
                              f'(max {diff:.3g})')
        elif not np.array_equal(a, b):
            differ.append(f'{key}: {int(np.count_nonzero(a != b))} values differ')
    print(f'{len(out)} arrays compared with {ref_path}: {len(differ)} differ')
    for line in differ:
        print('  ' + line)
    return 1 if differ else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument('--save', type=Path, help='write the outputs to this .npz')
    action.add_argument('--compare', type=Path, help='compare the outputs with this .npz')
    parser.add_argument('--data', type=Path,
                        default=Path(os.environ.get('POSE_INTERP_DATA', '/work/shared/data')))
    parser.add_argument('--methods', nargs='*', default=None,
                        help='methods to check (default: every registered method)')
    args = parser.parse_args(argv)
    from pose_interp.core.methods import known_methods

    out = collect(args.data, args.methods or known_methods())
    if args.save:
        np.savez_compressed(args.save, **out)
        print(f'{len(out)} arrays written to {args.save}')
        return 0
    return compare(out, args.compare)


if __name__ == '__main__':
    sys.exit(main())
