"""
Time offset benchmark: ``estimate_time_offset`` on copies of the shared recordings.

Two tables, measured in one run:

1. Accuracy. For each recording, OTHER is a 30 Hz copy on other stamps, moved by known
   offsets (-100..+100 ms), in another world frame and body orientation, with 2 mm / 0.2 deg
   noise (``pose_interp.core.offset_study``). Printed: the estimate's error and its reported
   sigma, and the position error of OTHER against REF after an SE(3) Umeyama alignment, evo
   style (each OTHER stamp matched to REF's nearest stamp within ``EVO_MAX_DIFF_S``, as
   ``evo_ape --align``) without the offset and with the estimated offset applied, and with the
   offset applied and REF interpolated by its spline instead of matched.
2. Speed. Seconds to estimate the offset of two 5-minute trajectories (KITTI 00's first 300 s
   at ~10 Hz against its 30 Hz copy, and 300 s of the evo ground truth at 16.7 Hz), beside the
   time to build the two splines (what any use of them pays).

Usage::

    .venv/bin/python benchmarks/bench_time_offset.py [--data ../shared/data] [--quick]
"""

from __future__ import annotations

import argparse
from pathlib import Path
import time
import warnings

import numpy as np

from pose_interp.core.alignment import align_positions
from pose_interp.core.errors import PoseInterpError
from pose_interp.core.offset_study import shifted_copy
from pose_interp.core.spline import PoseSpline
from pose_interp.core.time_offset import estimate_time_offset, shift_stamps

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data'
OFFSETS_S = (-0.0873, -0.0314, 0.0061, 0.0537, 0.0968)
MAX_OFFSET_S = 0.5
# evo's default --t_max_diff for associating stamps.
EVO_MAX_DIFF_S = 0.01
SPEED_SPAN_S = 300.0
# Where the 5-minute stretch starts (s): the evo ground truth's first minutes hardly turn.
SPEED_START_S = {'KITTI 00 gt': 0.0, 'evo ROS gt': 200.0}
# name: (path, reader options); every recording is used whole.
RECORDINGS = {
    'EuRoC V1_02 gt': ('euroc_v102/V102_groundtruth.csv', {}),
    'TUM fr1_xyz gt': ('tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt', {}),
    'TUM fr2_desk gt': ('tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt', {}),
    'KITTI 00 gt': ('kitti_00/KITTI_00_gt.txt', {'times': 'kitti_00/KITTI_00_gt_times.txt'}),
    'evo tf odom': ('evo_tf_bag/tf_example.bag', {'parent': 'odom', 'child': 'base_footprint'}),
    'evo ROS gt': ('evo_ros_example_bag/ROS_example.bag', {'topic': 'groundtruth'}),
    'nav2 odom (sim)': ('nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap', {'topic': '/odom'}),
}


def load(data: Path, path: str, options: dict) -> PoseSpline:
    from pose_interp.io.bags import is_bag_path, read_bag_poses
    from pose_interp.io.trajectory_files import read_trajectory

    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        if is_bag_path(data / path):
            traj = read_bag_poses(data / path, options.get('topic'),
                                  parent=options.get('parent'), child=options.get('child'))
        else:
            times = data / options['times'] if 'times' in options else None
            traj = read_trajectory(data / path, times_path=times)
    return PoseSpline(traj.t_ns, traj.p_xyz, traj.q_xyzw)


def evo_style_ate(ref: PoseSpline, t_ns, p_xyz, offset_s: float) -> float:
    """RMS (m) after SE(3) alignment, OTHER matched to REF's nearest stamp (evo's association)."""
    t = shift_stamps(t_ns, offset_s)
    ref_t = ref.t_ns
    j = np.clip(np.searchsorted(ref_t, t), 1, ref_t.size - 1)
    nearest = np.where(np.abs(ref_t[j - 1] - t) <= np.abs(ref_t[j] - t), j - 1, j)
    ok = np.abs(ref_t[nearest] - t) <= EVO_MAX_DIFF_S * 1e9
    return align_positions(p_xyz[ok], ref.p_xyz[nearest[ok]], 'se3').rms_m


def spline_ate(ref: PoseSpline, t_ns, p_xyz, offset_s: float) -> float:
    p_ref, _ = ref.evaluate(shift_stamps(t_ns, offset_s))
    ok = np.all(np.isfinite(p_ref), axis=1)
    return align_positions(p_xyz[ok], p_ref[ok], 'se3').rms_m


def accuracy(data: Path, offsets) -> None:
    print('accuracy: 30 Hz copies, 2 mm / 0.2 deg noise, other world and body frames; '
          f'search +-{MAX_OFFSET_S} s')
    print(f'{"recording":<17}{"true ms":>9}{"err ms":>9}{"sigma ms":>9}{"err/sig":>8}'
          f'{"clean err ms":>13}{"s":>6} | ATE mm: {"evo no offset":>13}{"evo offset":>11}'
          f'{"spline offset":>14}')
    worst = {}
    for k, (name, (path, options)) in enumerate(RECORDINGS.items()):
        ref = load(data, path, options)
        for j, offset in enumerate(offsets):
            rng = np.random.default_rng(1000 * k + j)
            copy = shifted_copy(ref, offset, rng)
            other = PoseSpline(copy.t_ns, copy.p_xyz, copy.q_xyzw)
            clean = shifted_copy(ref, offset, np.random.default_rng(1000 * k + j),
                                 sigma_p_m=0.0, sigma_r_rad=0.0)
            start = time.perf_counter()
            try:
                found = estimate_time_offset(ref, other, MAX_OFFSET_S)
            except PoseInterpError as err:
                print(f'{name:<17}{offset * 1e3:>9.1f}  refused: {err}')
                continue
            seconds = time.perf_counter() - start
            clean_found = estimate_time_offset(
                ref, PoseSpline(clean.t_ns, clean.p_xyz, clean.q_xyzw), MAX_OFFSET_S)
            err = found.offset_s - offset
            worst[name] = max(worst.get(name, 0.0), abs(err))
            print(f'{name:<17}{offset * 1e3:>9.1f}{err * 1e3:>9.3f}'
                  f'{found.offset_std_s * 1e3:>9.3f}{abs(err) / found.offset_std_s:>8.2f}'
                  f'{(clean_found.offset_s - offset) * 1e3:>13.4f}{seconds:>6.1f} |        '
                  f'{evo_style_ate(ref, copy.t_ns, copy.p_xyz, 0.0) * 1e3:>13.2f}'
                  f'{evo_style_ate(ref, copy.t_ns, copy.p_xyz, found.offset_s) * 1e3:>11.2f}'
                  f'{spline_ate(ref, copy.t_ns, copy.p_xyz, found.offset_s) * 1e3:>14.2f}')
    print('largest |error| per recording (ms): '
          + ', '.join(f'{n} {v * 1e3:.3f}' for n, v in worst.items()))


def speed(data: Path) -> None:
    print(f'\nspeed: two {SPEED_SPAN_S:.0f} s trajectories (REF as recorded, OTHER its 30 Hz '
          f'copy)')
    for name in ('KITTI 00 gt', 'evo ROS gt'):
        path, options = RECORDINGS[name]
        full = load(data, path, options)
        first = full.start_ns + int(SPEED_START_S[name] * 1e9)
        keep = (full.t_ns >= first) & (full.t_ns <= first + int(SPEED_SPAN_S * 1e9))
        ref = PoseSpline(full.t_ns[keep], full.p_xyz[keep], full.q_xyzw[keep])
        copy = shifted_copy(ref, 0.0314, np.random.default_rng(1))
        build_start = time.perf_counter()
        other = PoseSpline(copy.t_ns, copy.p_xyz, copy.q_xyzw)
        build = time.perf_counter() - build_start
        start = time.perf_counter()
        try:
            found = estimate_time_offset(ref, other, MAX_OFFSET_S)
            what = f'error {(found.offset_s - 0.0314) * 1e3:+.3f} ms'
        except PoseInterpError as err:
            what = f'refused: {err}'
        seconds = time.perf_counter() - start
        print(f'{name:<17} REF {ref.n_samples} samples, OTHER {other.n_samples}: estimate '
              f'{seconds:.2f} s (OTHER spline build {build:.3f} s); {what}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA)
    parser.add_argument('--quick', action='store_true', help='two offsets per recording')
    parser.add_argument('--speed-only', action='store_true', help='only the speed table')
    args = parser.parse_args()
    if not args.speed_only:
        accuracy(args.data, OFFSETS_S[1::2] if args.quick else OFFSETS_S)
    speed(args.data)


if __name__ == '__main__':
    main()
