"""Tests of pose_interp.core.averaging: the four rotation means and pose averaging."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pose_interp.core import so3
from pose_interp.core.averaging import (
    GEODESIC_MAX_ITERATIONS,
    METHODS,
    PoseAverage,
    average_poses,
    average_rotations,
)
from pose_interp.core.errors import (
    ConfigError,
    ConvergenceError,
    InvalidPositionError,
    InvalidQuaternionError,
    NotEnoughDataError,
    PoseInterpError,
    ShapeError,
)

# "0.5 deg noise": a right-multiplied rotation vector whose RMS angle is 0.5 deg (per-axis
# sigma 0.5 / sqrt(3) deg).
NOISE_RMS_RAD = np.deg2rad(0.5)
N_CLEAN = 20
N_OUTLIERS = 3
L1_GATE_RAD = np.deg2rad(0.3)
AGREEMENT_GATE_RAD = np.deg2rad(0.05)
SEEDS = range(20)


def _noisy_set(seed: int, n_outliers: int = N_OUTLIERS):
    rng = np.random.default_rng(seed)
    truth = Rotation.random(random_state=rng)
    noise = Rotation.from_rotvec(rng.normal(0.0, NOISE_RMS_RAD / np.sqrt(3.0), (N_CLEAN, 3)))
    q = (truth * noise).as_quat()
    if n_outliers:
        q = np.vstack([q, Rotation.random(n_outliers, random_state=rng).as_quat()])
    order = rng.permutation(q.shape[0])
    return truth.as_quat(), q[order], order


def _angle(a, b) -> float:
    return float(so3.angle_between(a, b))


@pytest.mark.parametrize('seed', SEEDS)
def test_l1_rejects_outliers(seed):
    truth, q, order = _noisy_set(seed)
    mean, stats = average_rotations(q, method='l1', return_stats=True)
    assert _angle(mean, truth) < L1_GATE_RAD
    is_outlier = order >= N_CLEAN
    # Every true outlier is flagged; a clean sample is flagged at most rarely.
    assert not np.any(stats.inlier_mask[is_outlier])
    assert stats.outliers >= N_OUTLIERS
    assert stats.converged and stats.iterations > 0


def test_l2_means_are_pulled_by_outliers():
    # The gate above is meaningful: the non-robust means fail it on the same sets.
    failures = 0
    for seed in SEEDS:
        truth, q, _ = _noisy_set(seed)
        failures += _angle(average_rotations(q, method='chordal'), truth) > L1_GATE_RAD
    assert failures >= len(SEEDS) // 2


@pytest.mark.parametrize('seed', SEEDS)
def test_methods_agree_without_outliers(seed):
    truth, q, _ = _noisy_set(seed, n_outliers=0)
    means = {m: average_rotations(q, method=m) for m in METHODS}
    for a in METHODS:
        for b in METHODS:
            assert _angle(means[a], means[b]) < AGREEMENT_GATE_RAD, (a, b)
    assert _angle(means['geodesic'], truth) < np.deg2rad(0.5)


@pytest.mark.parametrize('method', METHODS)
def test_result_is_canonical_unit_quaternion(method, rng):
    q = Rotation.random(7, random_state=1).as_quat()
    mean = average_rotations(q, method=method)
    assert mean.shape == (4,)
    assert abs(np.linalg.norm(mean) - 1.0) < 1e-12
    assert mean[3] >= 0.0


@pytest.mark.parametrize('method', METHODS)
def test_sign_flips_do_not_matter(method, rng):
    _, q, _ = _noisy_set(3)
    flipped = q * np.where(rng.random(q.shape[0]) < 0.5, -1.0, 1.0)[:, None]
    assert _angle(average_rotations(q, method=method),
                  average_rotations(flipped, method=method)) < 1e-9


@pytest.mark.parametrize('method', METHODS)
def test_invariant_to_global_rotation_left_and_right(method):
    _, q, _ = _noisy_set(5)
    g = Rotation.random(random_state=11).as_quat()
    mean = average_rotations(q, method=method)
    left = average_rotations(so3.compose(g, q), method=method)
    right = average_rotations(so3.compose(q, g), method=method)
    assert _angle(left, so3.compose(g, mean)) < 1e-8
    assert _angle(right, so3.compose(mean, g)) < 1e-8


@pytest.mark.parametrize('method', METHODS)
def test_single_sample_and_identical_samples(method):
    q = Rotation.random(random_state=2).as_quat()
    assert _angle(average_rotations(q[None], method=method), q) < 1e-12
    mean, stats = average_rotations(np.tile(q, (5, 1)), method=method, return_stats=True)
    assert _angle(mean, q) < 1e-12
    assert stats.dispersion_rad < 1e-10
    assert stats.converged


def test_two_rotations_mean_is_the_midpoint():
    a = Rotation.random(random_state=4).as_quat()
    b = so3.compose(a, so3.exp(np.array([0.3, -0.2, 0.5])))
    mid = so3.slerp(a, b, 0.5)
    for method in ('quaternion', 'chordal', 'geodesic'):
        assert _angle(average_rotations(np.stack([a, b]), method=method), mid) < 1e-9


@pytest.mark.parametrize('method', METHODS)
def test_weights(method):
    a = Rotation.random(random_state=6).as_quat()
    b = so3.compose(a, so3.exp(np.array([0.0, 0.0, 0.4])))
    q = np.stack([a, b])
    # Weight concentrated on one sample gives that sample.
    assert _angle(average_rotations(q, method=method, weights=[1.0, 0.0]), a) < 1e-9
    # Integer weights equal repetition.
    c = so3.compose(a, so3.exp(np.array([0.2, 0.1, -0.1])))
    q3 = np.stack([a, b, c])
    rep = np.stack([a, b, b, b, c])
    assert _angle(average_rotations(q3, method=method, weights=[1, 3, 1]),
                  average_rotations(rep, method=method)) < 1e-9
    # Scaling the weights changes nothing.
    assert _angle(average_rotations(q3, method=method, weights=[1, 3, 1]),
                  average_rotations(q3, method=method, weights=[10, 30, 10])) < 1e-12
    if method in ('chordal', 'geodesic'):
        # On one axis the weighted geodesic mean is the weighted mean angle.
        mean = average_rotations(q, method=method, weights=[3.0, 1.0])
        assert _angle(mean, so3.compose(a, so3.exp(np.array([0.0, 0.0, 0.1])))) < (
            1e-9 if method == 'geodesic' else 1e-2)


def test_chordal_matches_scipy_mean(rng):
    # scipy's Rotation.mean is the chordal L2 mean. Since |R(p) - R(q)|_F^2 = 8 (1 - (p.q)^2),
    # our SVD projection (chordal) and the eigenvector (quaternion) solve that same problem by
    # different routes: all three agree to rounding, on spread-out sets too.
    for seed in range(5):
        q = Rotation.random(30, random_state=seed).as_quat()
        w = rng.random(30)
        theirs = Rotation.from_quat(q).mean(weights=w).as_quat()
        assert _angle(average_rotations(q, method='chordal', weights=w), theirs) < 1e-7
        assert _angle(average_rotations(q, method='quaternion', weights=w), theirs) < 1e-7
    _, q, _ = _noisy_set(8, n_outliers=0)
    assert _angle(average_rotations(q, method='chordal'),
                  Rotation.from_quat(q).mean().as_quat()) < 1e-10


def test_chordal_minimises_frobenius_distance():
    q = Rotation.random(12, random_state=9).as_quat()
    mats = so3.matrix_from_xyzw(q)
    mean = average_rotations(q, method='chordal')

    def cost(qm):
        return float(np.sum((so3.matrix_from_xyzw(qm) - mats) ** 2))

    best = cost(mean)
    for delta in np.random.default_rng(0).normal(0.0, 1e-3, (50, 3)):
        assert cost(so3.compose(mean, so3.exp(delta))) >= best - 1e-12


def test_geodesic_zero_mean_tangent_residual():
    # The Karcher mean is where the mean of the log residuals vanishes (first-order condition).
    base = Rotation.random(random_state=1).as_quat()
    q = so3.compose(base, so3.exp(np.random.default_rng(10).normal(0.0, 0.4, (15, 3))))
    mean = average_rotations(q, method='geodesic')
    residual = np.mean(so3.log(so3.between(mean, q)), axis=0)
    assert np.linalg.norm(residual) < 1e-10
    # ...which the chordal mean only approximates on such a spread.
    chordal = average_rotations(q, method='chordal')
    assert np.linalg.norm(np.mean(so3.log(so3.between(chordal, q)), axis=0)) > 1e-6


def test_geodesic_reports_non_convergence(monkeypatch):
    from pose_interp.core import averaging
    q = Rotation.random(10, random_state=12).as_quat()
    monkeypatch.setattr(averaging, 'GEODESIC_MAX_ITERATIONS', 1)
    with pytest.raises(ConvergenceError, match='did not converge in 1 iterations'):
        average_rotations(q, method='geodesic')
    mean, stats = average_rotations(q, method='geodesic', return_stats=True)
    assert not stats.converged
    assert stats.iterations == 1
    assert GEODESIC_MAX_ITERATIONS > 1


def test_stats_fields():
    _, q, order = _noisy_set(1)
    mean, stats = average_rotations(q, method='l1', return_stats=True)
    assert stats.residuals_rad.shape == (q.shape[0],)
    np.testing.assert_allclose(stats.residuals_rad, so3.angle_between(mean, q), atol=1e-12)
    inl = stats.inlier_mask
    assert stats.dispersion_rad == pytest.approx(np.sqrt(np.mean(stats.residuals_rad[inl] ** 2)))
    assert 0.5 * NOISE_RMS_RAD < stats.dispersion_rad < 2.0 * NOISE_RMS_RAD
    with pytest.raises(AttributeError):
        stats.converged = False
    _, chordal_stats = average_rotations(q, method='chordal', return_stats=True)
    assert chordal_stats.inlier_mask.all() and chordal_stats.iterations == 0


def test_rotation_validation_errors():
    with pytest.raises(NotEnoughDataError, match='0 rows'):
        average_rotations(np.zeros((0, 4)))
    with pytest.raises(InvalidQuaternionError, match=r'q_xyzw\[1\]'):
        average_rotations([[0, 0, 0, 1], [np.nan, 0, 0, 1]])
    with pytest.raises(InvalidQuaternionError, match=r'q_xyzw\[0\]'):
        average_rotations([[0, 0, 0, 0]])
    with pytest.raises(ShapeError, match=r'\(N, 4\)'):
        average_rotations(np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="'median'.*quaternion, chordal, geodesic, l1"):
        average_rotations([[0, 0, 0, 1]], method='median')
    with pytest.raises(ConfigError, match=r'weights\[1\] = -1.0'):
        average_rotations([[0, 0, 0, 1], [0, 0, 0, 1]], weights=[1.0, -1.0])
    with pytest.raises(ConfigError, match=r'weights\[0\] = nan'):
        average_rotations([[0, 0, 0, 1]], weights=[np.nan])
    with pytest.raises(ConfigError, match='sum to 0.0'):
        average_rotations([[0, 0, 0, 1], [0, 0, 0, 1]], weights=[0.0, 0.0])
    with pytest.raises(ShapeError, match=r'weights must have shape \(2,\)'):
        average_rotations([[0, 0, 0, 1], [0, 0, 0, 1]], weights=[1.0])
    # Input errors are ValueErrors and PoseInterpErrors.
    with pytest.raises(ValueError):
        average_rotations(np.zeros((0, 4)))
    with pytest.raises(PoseInterpError):
        average_rotations([[0, 0, 0, 1]], method='nope')


def _pose_set(seed: int, n: int = 40, sigma_m: float = 0.01):
    rng = np.random.default_rng(seed)
    p0 = rng.normal(0.0, 5.0, 3)
    truth, q, _ = _noisy_set(seed, n_outliers=0)
    q = q[:n]
    p = p0 + rng.normal(0.0, sigma_m, (q.shape[0], 3))
    return p0, truth, p, q


@pytest.mark.parametrize('method', METHODS)
def test_average_poses_basic(method):
    p0, truth, p, q = _pose_set(2)
    avg = average_poses(p, q, method=method)
    assert isinstance(avg, PoseAverage)
    assert avg.p_xyz.shape == (3,) and avg.q_xyzw.shape == (4,)
    assert np.linalg.norm(avg.p_xyz - p0) < 0.01
    assert _angle(avg.q_xyzw, truth) < np.deg2rad(0.5)
    assert _angle(avg.q_xyzw, average_rotations(q, method=method)) < 1e-12
    if method != 'l1':
        np.testing.assert_allclose(avg.p_xyz, p.mean(axis=0), atol=1e-12)
    assert avg.samples_used + avg.outliers == p.shape[0]
    assert avg.inlier_mask.shape == (p.shape[0],)


def test_average_poses_covariance():
    p0, truth, p, q = _pose_set(4, sigma_m=0.02)
    avg = average_poses(p, q, method='chordal')
    cov = avg.covariance
    assert cov.shape == (6, 6)
    np.testing.assert_allclose(cov, cov.T, atol=0.0)
    assert np.all(np.linalg.eigvalsh(cov) >= -1e-15)
    # Translation block: the (biased, weighted) sample covariance about the mean.
    np.testing.assert_allclose(cov[:3, :3], np.cov(p.T, bias=True), rtol=1e-9, atol=1e-15)
    # Rotation block: per-axis variance of isotropic noise, RMS angle^2 / 3 each.
    rot_var = np.diag(cov)[3:]
    per_axis = NOISE_RMS_RAD ** 2 / 3
    assert np.all((0.3 * per_axis < rot_var) & (rot_var < 3 * per_axis))
    # Dispersions match the covariance traces.
    assert avg.dispersion_m == pytest.approx(np.sqrt(np.trace(cov[:3, :3])), rel=1e-9)
    assert avg.dispersion_rad == pytest.approx(np.sqrt(np.trace(cov[3:, 3:])), rel=1e-3)
    # Rotation axes are those of the parent frame: a deviation about world z shows up in rot_z
    # whatever the mean orientation.
    base = Rotation.random(random_state=3).as_quat()
    qz = so3.compose(so3.exp(np.array([[0, 0, 0.01], [0, 0, -0.01]])), base)
    cz = average_poses(np.zeros((2, 3)), qz, method='geodesic').covariance
    assert cz[5, 5] == pytest.approx(1e-4, rel=1e-6)
    assert abs(cz[3, 3]) < 1e-12 and abs(cz[4, 4]) < 1e-12
    # A single pose has zero covariance.
    one = average_poses(p[:1], q[:1])
    np.testing.assert_allclose(one.covariance, np.zeros((6, 6)), atol=1e-30)


def test_average_poses_l1_robust_translation():
    p0, truth, p, q = _pose_set(6, n=20, sigma_m=0.005)
    p_bad = p.copy()
    p_bad[[3, 11]] += np.array([[2.0, 0.0, 0.0], [0.0, -3.0, 1.0]])
    avg = average_poses(p_bad, q, method='l1')
    assert np.linalg.norm(avg.p_xyz - p0) < 0.005
    assert not avg.inlier_mask[3] and not avg.inlier_mask[11]
    assert avg.outliers >= 2 and avg.samples_used == int(avg.inlier_mask.sum())
    assert avg.dispersion_m < 0.02
    mean_avg = average_poses(p_bad, q, method='chordal')
    assert np.linalg.norm(mean_avg.p_xyz - p0) > 0.1
    assert mean_avg.outliers == 0


def test_average_poses_contract_form_and_weights():
    p0, truth, p, q = _pose_set(7, n=5)
    t_ns = np.arange(5, dtype=np.int64) * 10_000_000
    a = average_poses(p, q, method='geodesic', weights=[1, 2, 3, 4, 5])
    b = average_poses(t_ns, p, q, method='geodesic', weights=[1, 2, 3, 4, 5])
    c = average_poses(None, p, q, method='geodesic', weights=[1, 2, 3, 4, 5])
    for other in (b, c):
        np.testing.assert_array_equal(a.p_xyz, other.p_xyz)
        np.testing.assert_array_equal(a.q_xyzw, other.q_xyzw)
    np.testing.assert_allclose(a.p_xyz, np.average(p, axis=0, weights=[1, 2, 3, 4, 5]))


def test_average_poses_validation_errors():
    p = np.zeros((3, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    bad_p = p.copy()
    bad_p[2, 1] = np.inf
    with pytest.raises(InvalidPositionError, match=r'p_xyz\[2\]'):
        average_poses(bad_p, q)
    with pytest.raises(ShapeError, match='3 rows but q_xyzw has 2'):
        average_poses(p, q[:2])
    with pytest.raises(ShapeError, match=r'\(N, 3\)'):
        average_poses(np.zeros((3, 2)), q)
    with pytest.raises(ShapeError, match=r't_ns must have shape \(3,\)'):
        average_poses(np.arange(2), p, q)
    with pytest.raises(NotEnoughDataError):
        average_poses(np.zeros((0, 3)), np.zeros((0, 4)))
    with pytest.raises(ConfigError, match='known methods'):
        average_poses(p, q, method='mean')
    with pytest.raises(ConfigError, match='got 1 arrays'):
        average_poses(p)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.integers(2, 25), st.floats(0.0, 0.5),
       st.sampled_from(METHODS))
def test_invariance_property(seed, n, spread, method):
    # Any set concentrated enough for a unique mean (up to 0.5 rad per axis), any global
    # rotation on either side, any signs: the mean moves with the rotation and ignores signs.
    rng = np.random.default_rng(seed)
    base = Rotation.random(random_state=rng).as_quat()
    q = so3.compose(base, so3.exp(rng.normal(0.0, spread, (n, 3))))
    g = Rotation.random(random_state=rng).as_quat()
    signs = np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]
    mean = average_rotations(q, method=method)
    assert _angle(average_rotations(q * signs, method=method), mean) < 1e-8
    assert _angle(average_rotations(so3.compose(g, q), method=method),
                  so3.compose(g, mean)) < 1e-7
    assert _angle(average_rotations(so3.compose(q, g), method=method),
                  so3.compose(mean, g)) < 1e-7


def test_l1_reports_non_convergence(monkeypatch):
    from pose_interp.core import averaging
    _, q, _ = _noisy_set(2)
    monkeypatch.setattr(averaging, 'L1_MAX_ITERATIONS', 1)
    with pytest.raises(ConvergenceError, match='l1 rotation average did not converge'):
        average_rotations(q, method='l1')
    _, stats = average_rotations(q, method='l1', return_stats=True)
    assert not stats.converged
    with pytest.raises(ConvergenceError):
        average_poses(np.zeros((q.shape[0], 3)), q, method='l1')
