"""
Averaging over windows of a moving body (issue 9).

``l1`` converges on every window, and its outlier rule measures residuals about the motion when
stamps are given.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from pose_interp.core import so3
from pose_interp.core.averaging import _geometric_median, _l1_mean, average_poses

WINDOW_NS = 10**9
RECORDINGS = ('euroc_v102/V102_groundtruth.csv', 'euroc_v102/V102.txt',
              'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt',
              'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-rgbdslam.txt',
              'tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt')


def _smooth_curve(rate_hz: int, seconds: int = 20):
    t_s = np.arange(seconds * rate_hz) / rate_hz
    p = np.c_[np.cos(0.5 * t_s), np.sin(0.3 * t_s), 0.1 * t_s]
    q = Rotation.from_rotvec(
        np.c_[0.3 * np.sin(0.4 * t_s), 0.2 * t_s, 0.2 * np.cos(0.7 * t_s)]).as_quat()
    return (t_s * 1e9).astype(np.int64), p, q


def _windows(t_ns):
    start = int(t_ns[0])
    while start <= t_ns[-1]:
        sel = (t_ns >= start) & (t_ns < start + WINDOW_NS)
        start += WINDOW_NS
        if np.count_nonzero(sel):
            yield sel


@pytest.mark.parametrize('rate_hz', [10, 30, 100, 200])
def test_l1_converges_on_every_window_of_a_smooth_curve(rate_hz):
    # Today's Weiszfeld stalled on 20, 17, 6 and 4 of these 20 windows.
    t, p, q = _smooth_curve(rate_hz)
    for sel in _windows(t):
        avg = average_poses(t[sel], p[sel], q[sel], method='l1')
        assert avg.samples_used + avg.outliers == np.count_nonzero(sel)


def _check_minimum(p, q):
    n = p.shape[0]
    w = np.full(n, 1.0 / n)
    median, _, converged = _geometric_median(p, w)
    assert converged
    cost = float(w @ np.linalg.norm(p - median, axis=1))
    ref = minimize(lambda x: w @ np.linalg.norm(p - x, axis=1), median + 1e-3,
                   method='Nelder-Mead', options={'xatol': 1e-13, 'fatol': 1e-16,
                                                  'maxiter': 20000})
    assert cost <= ref.fun + 1e-12
    mean, _, converged = _l1_mean(q, w)
    assert converged
    cost = float(w @ so3.angle_between(mean, q))
    ref = minimize(lambda v: w @ so3.angle_between(so3.compose(mean, so3.exp(v)), q),
                   np.full(3, 1e-4), method='Nelder-Mead',
                   options={'xatol': 1e-13, 'fatol': 1e-16, 'maxiter': 20000})
    assert cost <= ref.fun + 1e-12


@pytest.mark.parametrize('name', RECORDINGS)
def test_l1_converges_to_the_minimum_on_every_window_of_the_recordings(shared_data, name):
    from pose_interp.io.trajectory_files import read_trajectory

    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        traj = read_trajectory(shared_data / name)
    windows = list(_windows(traj.t_ns))
    for sel in windows:
        average_poses(traj.t_ns[sel], traj.p_xyz[sel], traj.q_xyzw[sel], method='l1')
    # The cost at the result is the minimum (Nelder-Mead from nearby finds nothing lower), on
    # every 10th window (the oracle is slow).
    for sel in windows[::10]:
        if np.count_nonzero(sel) >= 2:
            _check_minimum(traj.p_xyz[sel], traj.q_xyzw[sel])


def test_geometric_median_on_a_sample_and_on_a_flat_segment():
    # Odd count on a line: the median is the middle sample, exactly.
    p = np.c_[np.arange(7.0), 2.0 * np.arange(7.0), np.zeros(7)]
    w = np.full(7, 1 / 7)
    median, _, converged = _geometric_median(p, w)
    assert converged and np.allclose(median, p[3], atol=1e-12, rtol=0)
    # Even count: any point between the middle two is a minimiser; the cost is the minimum.
    median, _, converged = _geometric_median(p[:6], np.full(6, 1 / 6))
    assert converged
    assert abs(np.sum(np.linalg.norm(p[:6] - median, axis=1))
               - np.sum(np.linalg.norm(p[:6] - p[2], axis=1))) < 1e-12


def test_outlier_rule_follows_the_motion_with_stamps(rng):
    # A body speeding up over 1 s, 0.2 mm / 0.2 mrad noise, no outlier.
    t_s = np.arange(200) / 200
    t = (t_s * 1e9).astype(np.int64)
    p = np.c_[2.0 * t_s ** 2, 0.2 * t_s, 0.0 * t_s] + rng.normal(0.0, 2e-4, (200, 3))
    q = Rotation.from_rotvec(np.c_[0.0 * t_s, t_s ** 2, 0.0 * t_s]
                             + rng.normal(0.0, 2e-4, (200, 3))).as_quat()
    # Without stamps the rule can only measure from the median: the motion itself is flagged
    # (11 clean samples here; the only behaviour before stamps were used).
    assert average_poses(p, q, method='l1').outliers > 0
    assert average_poses(t, p, q, method='l1').outliers == 0
    bad_p = p.copy()
    bad_q = q.copy()
    bad_p[50] += [0.0, 0.02, 0.0]
    bad_q[120] = so3.compose(bad_q[120], so3.exp(np.array([0.05, 0.0, 0.0])))
    flagged = average_poses(t, bad_p, bad_q, method='l1')
    assert not flagged.inlier_mask[50] and not flagged.inlier_mask[120]
    assert flagged.outliers == 2
