"""
``estimate_time_offset`` and ``align_positions`` on copies of the shared recordings.

Each recording is the reference; OTHER is its curve sampled at 30 Hz on other stamps, moved by a
known offset, put in another world frame and body orientation, with 2 mm / 0.2 deg noise
(``pose_interp.core.offset_study``). A window of each recording keeps the run short.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.alignment import align_positions
from pose_interp.core.errors import ConfigError, NotEnoughDataError, OffsetNotDeterminedError
from pose_interp.core.offset_study import shifted_copy
from pose_interp.core.spline import PoseSpline
from pose_interp.core.time_offset import estimate_time_offset, shift_stamps

# Offsets (s) in -100..+100 ms, none a multiple of any recording's spacing.
OFFSETS_S = (-0.0873, -0.0314, 0.0061, 0.0537, 0.0968)
WINDOW_S = 40.0
MAX_OFFSET_S = 0.15
NOISY_TOLERANCE_S = 0.5e-3
CLEAN_TOLERANCE_S = 0.1e-3
SIGMA_FACTOR = 4.0
# name: (reader arguments, window (start after the first stamp, length) in s). The windows keep
# the run short; slow robots get longer ones (the offset's information grows with the rotation
# seen).
RECORDINGS = {
    'euroc_v102': (('euroc_v102/V102_groundtruth.csv',), {}, (20.0, WINDOW_S)),
    'tum_fr1_xyz': (('tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt',), {},
                    (0.0, WINDOW_S)),
    'tum_fr2_desk': (('tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt',), {},
                     (30.0, WINDOW_S)),
    'kitti_00': (('kitti_00/KITTI_00_gt.txt',), {'times': 'kitti_00/KITTI_00_gt_times.txt'},
                 (0.0, WINDOW_S)),
    'evo_tf_bag': (('evo_tf_bag/tf_example.bag',),
                   {'parent': 'odom', 'child': 'base_footprint'}, (0.0, WINDOW_S)),
    'evo_ros_groundtruth': (('evo_ros_example_bag/ROS_example.bag',), {'topic': 'groundtruth'},
                            (700.0, 180.0)),
    'nav2_odom': (('nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap',), {'topic': '/odom'},
                  (0.0, 100.0)),
}
# Slow ground robots: the evo ROS example's ground truth at 16.7 Hz (0.065 rad/s RMS in its
# liveliest stretch) and the evo TF odometry at 10 Hz (51 s in all): a rotation-only estimate
# has a sigma of about 0.8 ms and 1.4 ms there, so the 0.5 ms target is not met on them (see
# docs/offset.md); only the 4-sigma check holds.
TOO_SLOW_FOR_TARGET = {'evo_ros_groundtruth', 'evo_tf_bag'}
_CACHE: dict[str, PoseSpline] = {}


def recording(shared_data, name: str) -> PoseSpline:
    """The named recording as a spline, read once per session with pose_interp.io."""
    if name not in _CACHE:
        from pose_interp.io.bags import is_bag_path, read_bag_poses
        from pose_interp.io.trajectory_files import read_trajectory

        (path,), options, _ = RECORDINGS[name]
        path = shared_data / path
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')  # fr2_desk's duplicate stamp is dropped, as known
            if is_bag_path(path):
                traj = read_bag_poses(path, options.get('topic'), parent=options.get('parent'),
                                      child=options.get('child'))
            else:
                traj = read_trajectory(path, times_path=shared_data / options['times']
                                       if 'times' in options else None)
        _CACHE[name] = PoseSpline(traj.t_ns, traj.p_xyz, traj.q_xyzw)
    return _CACHE[name]


def _case(shared_data, name, offset_s, seed, noise=True):
    ref = recording(shared_data, name)
    first_s, length_s = RECORDINGS[name][2]
    start = ref.start_ns + int(first_s * 1e9)
    rng = np.random.default_rng(seed)
    options = {} if noise else {'sigma_p_m': 0.0, 'sigma_r_rad': 0.0}
    copy = shifted_copy(ref, offset_s, rng, start_ns=start, end_ns=start + int(length_s * 1e9),
                        **options)
    other = PoseSpline(copy.t_ns, copy.p_xyz, copy.q_xyzw)
    return ref, copy, estimate_time_offset(ref, other, MAX_OFFSET_S)


@pytest.mark.parametrize('k, name', list(enumerate(RECORDINGS)))
def test_offset_of_a_noisy_copy_of_each_recording(shared_data, k, name):
    for j in (k, k + 2):
        offset = OFFSETS_S[j % len(OFFSETS_S)]
        _, copy, found = _case(shared_data, name, offset, seed=100 + j)
        err = found.offset_s - offset
        if name not in TOO_SLOW_FOR_TARGET:
            assert abs(err) <= NOISY_TOLERANCE_S, (name, offset, err, found)
        assert abs(err) <= SIGMA_FACTOR * found.offset_std_s, (name, offset, err, found)
        # The noise is 0.2 deg per axis: the residual is its norm, about 0.35 deg.
        assert math.degrees(found.residual) < 0.5, found


@pytest.mark.parametrize('k, name', list(enumerate(RECORDINGS)))
def test_offset_of_a_clean_copy_is_within_a_tenth_of_a_millisecond(shared_data, k, name):
    offset = OFFSETS_S[(k + 1) % len(OFFSETS_S)]
    _, copy, found = _case(shared_data, name, offset, seed=200 + k, noise=False)
    assert abs(found.offset_s - offset) <= CLEAN_TOLERANCE_S, (name, offset, found)
    # Dropouts of REF (fr2_desk) and its end (fr1_xyz lasts 30 s) shorten the overlap.
    assert found.overlap_s > 20.0, found


def test_the_frames_are_found_with_the_offset(shared_data):
    _, copy, found = _case(shared_data, 'euroc_v102', 0.0537, seed=7)
    assert so3.angle_between(found.world_rotation_xyzw, copy.world_rotation_xyzw) < 0.01
    assert so3.angle_between(found.body_rotation_xyzw, copy.body_rotation_xyzw) < 0.01
    assert found.n_samples > 0.9 * WINDOW_S * 30


def test_spikes_do_not_move_the_estimate(shared_data):
    ref = recording(shared_data, 'euroc_v102')
    rng = np.random.default_rng(3)
    start = ref.start_ns + int(20e9)
    copy = shifted_copy(ref, -0.0314, rng, start_ns=start, end_ns=start + int(WINDOW_S * 1e9))
    q = copy.q_xyzw.copy()
    spikes = rng.choice(q.shape[0], q.shape[0] // 50, replace=False)
    q[spikes] = so3.compose(q[spikes], so3.exp(rng.normal(0.0, 0.3, (spikes.size, 3))))
    found = estimate_time_offset(ref, PoseSpline(copy.t_ns, copy.p_xyz, q), MAX_OFFSET_S)
    assert abs(found.offset_s + 0.0314) <= NOISY_TOLERANCE_S, found
    assert found.n_outliers >= 0.8 * spikes.size


def test_a_slow_stretch_of_a_real_recording_is_refused(shared_data):
    ref = recording(shared_data, 'evo_ros_groundtruth')
    start = ref.start_ns + int(80e9)
    copy = shifted_copy(ref, 0.0537, np.random.default_rng(5), start_ns=start,
                        end_ns=start + int(WINDOW_S * 1e9))
    with pytest.raises(OffsetNotDeterminedError, match=r'angular rate 0\.0\d+ rad/s .* 0\.05'):
        estimate_time_offset(ref, PoseSpline(copy.t_ns, copy.p_xyz, copy.q_xyzw), MAX_OFFSET_S)


def _line(n, rate_hz=100.0, turning=0.0):
    t = np.arange(n, dtype=np.int64) * int(1e9 / rate_hz) + 1_700_000_000_000_000_000
    s = np.arange(n) / rate_hz
    p = np.stack([np.sin(s), np.cos(0.7 * s), 0.1 * s], axis=1)
    q = so3.exp(np.stack([turning * np.sin(s), np.zeros(n), np.zeros(n)], axis=1))
    return t, p, q


def test_pure_translation_is_refused():
    t, p, q = _line(6000)
    ref = PoseSpline(t, p, q)
    other = PoseSpline(t[::3] - 20_000_000, p[::3], q[::3])
    with pytest.raises(OffsetNotDeterminedError, match='angular rate 0.0000 rad/s'):
        estimate_time_offset(ref, other)


def test_too_short_an_overlap_is_refused():
    t, p, q = _line(6000, turning=1.0)
    ref = PoseSpline(t, p, q)
    # OTHER covers 8 s, of which the whole search range keeps about 7 s.
    other = PoseSpline(t[:800:3], p[:800:3], q[:800:3])
    with pytest.raises(OffsetNotDeterminedError, match=r'overlap for 7\.\d+ s .* minimum 10'):
        estimate_time_offset(ref, other)
    found = estimate_time_offset(ref, other, min_overlap_s=5.0)
    assert abs(found.offset_s) < 1e-4


def test_options_are_checked():
    t, p, q = _line(100)
    spline = PoseSpline(t, p, q)
    with pytest.raises(ConfigError, match='max_offset_s .* got -1'):
        estimate_time_offset(spline, spline, -1)
    with pytest.raises(ConfigError, match='finite'):
        shift_stamps(t, math.nan)


def test_shift_stamps_adds_the_offset_in_nanoseconds():
    t = np.array([1_700_000_000_123_456_789], dtype=np.int64)
    assert shift_stamps(t, 0.0125)[0] == 1_700_000_000_135_956_789
    assert shift_stamps(t, -1e-9)[0] == 1_700_000_000_123_456_788


@pytest.mark.parametrize('mode', ['se3', 'sim3'])
def test_umeyama_recovers_a_known_transform(rng, mode):
    p = rng.normal(0.0, 3.0, (200, 3))
    q = so3.exp(rng.normal(0.0, 1.0, 3))
    scale = 0.37 if mode == 'sim3' else 1.0
    moved = scale * so3.rotate(q, p) + np.array([1.0, -2.0, 0.5])
    found = align_positions(p, moved, mode)
    assert found.rms_m < 1e-9
    assert so3.angle_between(found.rotation_xyzw, q) < 1e-9
    assert found.scale == pytest.approx(scale, rel=1e-12)
    np.testing.assert_allclose(found.apply(p), moved, atol=1e-9)
    if mode == 'se3':
        # The rigid fit cannot absorb a scale: it is left in the residual.
        assert align_positions(p, 0.5 * moved, 'se3').rms_m > 0.5


def test_alignment_none_and_bad_input(rng):
    p = rng.normal(0.0, 1.0, (10, 3))
    found = align_positions(p, p + 1.0, 'none')
    assert found.rms_m == pytest.approx(math.sqrt(3.0))
    with pytest.raises(ConfigError, match="'affine'"):
        align_positions(p, p, 'affine')
    with pytest.raises(NotEnoughDataError, match='got 2'):
        align_positions(p[:2], p[:2], 'se3')
