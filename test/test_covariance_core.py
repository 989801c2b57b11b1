"""
Covariances in the core: check_covariance, the SampleBuffer column, PoseSpline in and out.

The first-order formula of lerp + slerp (``pose_interp.core.covariance``) is checked against
finite differences and against a Monte Carlo of 10 000 draws; the left-perturbation convention
(``[p_true - p, log(R_true R^T)]``) is checked on its own.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pose_interp.core import methods as methods_registry
from pose_interp.core import so3
from pose_interp.core.covariance import (
    bracket_covariance,
    bracket_jacobians,
    slerp_rotation_jacobian,
)
from pose_interp.core.errors import ConfigError, InvalidCovarianceError, ShapeError
from pose_interp.core.methods.linear import LinearSegment
from pose_interp.core.samples import (
    COVARIANCE_INVALID,
    COVARIANCE_UNKNOWN,
    check_covariance,
)
from pose_interp.core.spline import PoseSpline
from pose_interp.core.status import EXTRAPOLATED, IN_GAP, NO_DATA, OK, OUT_OF_RANGE

INTERPOLATING = ('linear', 'spline', 'shoemake', 'cumulative', 'kernel-cubic', 'kernel-quartic',
                 'se3')
# The methods whose curve passes through every sample (cumulative approximates: at an inner
# sample's stamp its covariance is the curve's, test_covariance_methods.py).
THROUGH_SAMPLES = tuple(m for m in INTERPOLATING if m != 'cumulative')
STEP_NS = 100_000_000
# Monte Carlo: draws, and the agreement asked of the first-order covariance.
MC_DRAWS = 10_000
MC_RTOL = 0.05


@pytest.fixture
def rng():
    return np.random.default_rng(20261224)


def random_cov(rng, n, sigma_p=0.01, sigma_r=0.01):
    """``n`` random SPD covariances with position/rotation scales ``sigma_p``, ``sigma_r``."""
    scale = np.array([sigma_p] * 3 + [sigma_r] * 3)
    a = rng.normal(size=(n, 6, 6))
    corr = a @ np.swapaxes(a, 1, 2) / 6.0 + 0.2 * np.eye(6)
    return corr * scale[:, None] * scale[None, :]


def samples(rng, n, step_ns=STEP_NS):
    t = np.arange(n, dtype=np.int64) * step_ns + 1_700_000_000_000_000_000
    p = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    # rotations far from identity, moving by ~0.3 rad a sample
    rv = np.array([1.0, -0.7, 0.4]) + np.cumsum(rng.normal(scale=0.18, size=(n, 3)), axis=0)
    return t, p, so3.make_continuous(so3.exp(rv))


def left_error(p_true, q_true, p, q):
    """``[p_true - p, log(R_true R^T)]``, shape (..., 6)."""
    return np.concatenate([p_true - p, so3.log(so3.compose(q_true, so3.inverse(q)))], axis=-1)


def perturb(rng, p, q, cov, draws):
    """``draws`` samples of ``(p + dp, Exp(e) R)`` with ``[dp, e] ~ N(0, cov)``."""
    d = rng.multivariate_normal(np.zeros(6), cov, size=draws)
    return p + d[:, :3], so3.compose(so3.exp(d[:, 3:]), np.broadcast_to(q, (draws, 4)))


# ---------------------------------------------------------------------------------- check

def test_check_covariance_accepts_and_symmetrises(rng):
    c = random_cov(rng, 1)[0]
    c[0, 1] += 1e-12  # rounding at the sender
    out, reason = check_covariance(c)
    assert reason is None
    np.testing.assert_array_equal(out, out.T)
    np.testing.assert_allclose(out, c, atol=1e-12)
    flat, reason = check_covariance(c.reshape(36).tolist())
    assert reason is None and flat.shape == (6, 6)
    # PSD but singular (an axis known exactly) is fine
    d = np.diag([1e-4, 1e-4, 0.0, 0.0, 0.0, 1e-3])
    assert check_covariance(d)[1] is None
    assert check_covariance(None) == (None, None)


@pytest.mark.parametrize('name, make, reason', [
    ('nan', lambda c: c.__setitem__((2, 2), math.nan), COVARIANCE_INVALID),
    ('inf', lambda c: c.__setitem__((4, 4), math.inf), COVARIANCE_INVALID),
    ('asymmetric', lambda c: c.__setitem__((0, 5), c[0, 5] + 1e-3), COVARIANCE_INVALID),
    ('not_psd', lambda c: c.__setitem__((3, 3), -1e-3), COVARIANCE_INVALID),
    ('not_psd_offdiag', lambda c: (c.__setitem__((0, 1), 1.0), c.__setitem__((1, 0), 1.0)),
     COVARIANCE_INVALID),
    ('zeros', lambda c: c.__setitem__(slice(None), 0.0), COVARIANCE_UNKNOWN),
    ('ignore', lambda c: c.__setitem__((0, 0), -1.0), COVARIANCE_UNKNOWN),
    ('ignore_nan', lambda c: (c.__setitem__((0, 0), -1.0), c.__setitem__((5, 5), math.nan)),
     COVARIANCE_UNKNOWN),
])
def test_check_covariance_reasons(rng, name, make, reason):
    c = np.diag([1e-4, 2e-4, 3e-4, 1e-5, 2e-5, 3e-5])
    make(c)
    out, got = check_covariance(c)
    assert out is None
    assert got == reason, name


def test_check_covariance_shape():
    with pytest.raises(ShapeError, match=r'covariance\[7\].*shape \(5,\)'):
        check_covariance(np.zeros(5), 7)


# ---------------------------------------------------------------------------------- formula

def test_slerp_jacobian_matches_finite_differences(rng):
    q0 = so3.exp(np.array([0.9, -1.1, 0.5]))
    q1 = so3.compose(so3.exp(np.array([0.4, 0.6, -0.8])), q0)
    eps = 1e-6
    for s in (0.0, 0.2, 0.5, 0.77, 1.0):
        m = slerp_rotation_jacobian(q0[None], q1[None], np.array([s]))[0]
        base = so3.slerp(q0, q1, s)
        num0 = np.zeros((3, 3))
        num1 = np.zeros((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = eps
            out0 = so3.slerp(so3.compose(so3.exp(e), q0), q1, s)
            out1 = so3.slerp(q0, so3.compose(so3.exp(e), q1), s)
            num0[:, k] = so3.log(so3.compose(out0, so3.inverse(base))) / eps
            num1[:, k] = so3.log(so3.compose(out1, so3.inverse(base))) / eps
        np.testing.assert_allclose(m, num1, atol=1e-5)
        np.testing.assert_allclose(np.eye(3) - m, num0, atol=1e-5)


def test_bracket_covariance_exact_at_ends(rng):
    q = so3.exp(rng.normal(size=(2, 3)))
    c = random_cov(rng, 2)
    out = bracket_covariance(q[:1].repeat(2, 0), q[1:].repeat(2, 0), np.array([0.0, 1.0]),
                             c[:1].repeat(2, 0), c[1:].repeat(2, 0))
    np.testing.assert_array_equal(out[0], c[0])
    np.testing.assert_array_equal(out[1], c[1])
    j0, j1 = bracket_jacobians(q[:1], q[1:], np.array([1.0]))
    np.testing.assert_allclose(j1[0], np.eye(6), atol=1e-12)
    np.testing.assert_allclose(j0[0], np.zeros((6, 6)), atol=1e-12)


def test_left_perturbation_convention(rng):
    """``R_true = Exp(e) R`` with ``e ~ N(0, C)``: ``cov(log(R_true R^T)) = C``, not R^T C R."""
    q = so3.exp(np.array([1.2, -0.8, 0.9]))  # about 1.7 rad from the identity
    c = np.zeros((6, 6))
    c[3:, 3:] = np.array([[4e-4, 1e-4, 0.0], [1e-4, 1e-4, 0.0], [0.0, 0.0, 2.5e-5]])
    c[:3, :3] = np.diag([1e-4, 4e-4, 9e-4])
    p = np.array([1.0, 2.0, 3.0])
    p_true, q_true = perturb(rng, p, q, c, MC_DRAWS)
    err = left_error(p_true, q_true, p, q)
    got = np.cov(err.T)
    assert _rel_diag(got, c) < MC_RTOL
    assert np.linalg.norm(got - c) < MC_RTOL * np.linalg.norm(c)
    # The right perturbation (body axes) is a different covariance here: the test tells them
    # apart.
    r = so3.matrix_from_xyzw(q)
    right = np.cov(so3.log(so3.compose(so3.inverse(q), q_true)).T)
    np.testing.assert_allclose(right, r.T @ c[3:, 3:] @ r, rtol=0.1, atol=2e-6)
    assert np.linalg.norm(right - c[3:, 3:]) > 0.3 * np.linalg.norm(c[3:, 3:])


def _rel_diag(got, want):
    d = np.sqrt(np.diagonal(want))
    return float(np.max(np.abs(got - want) / np.outer(d, d)))


@pytest.mark.parametrize('sigma_p, sigma_r', [(0.002, 0.003), (0.05, 0.08)])
def test_linear_first_order_against_monte_carlo(rng, sigma_p, sigma_r):
    """10 000 draws of both samples, each through ``linear``: covariances within 5 %."""
    t = np.array([0, 200_000_000], dtype=np.int64)
    p = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1]])
    q = so3.make_continuous(so3.exp(np.array([[1.0, -0.6, 0.5], [1.4, -0.2, 0.9]])))
    c = random_cov(rng, 2, sigma_p, sigma_r)
    s_values = (0.1, 0.35, 0.5, 0.8)
    stamps = np.array([int(s * t[1]) for s in s_values], dtype=np.int64)
    nominal = PoseSpline(t, p, q, method='linear', covariance=c)
    p_nom, q_nom, want = nominal(stamps, with_covariance=True)
    p0, q0 = perturb(rng, p[0], q[0], c[0], MC_DRAWS)
    p1, q1 = perturb(rng, p[1], q[1], c[1], MC_DRAWS)
    # the interpolation itself, draw by draw, as the method computes it
    seg_s = (stamps - t[0]) / (t[1] - t[0])
    for k, s in enumerate(seg_s):
        pk = (1.0 - s) * p0 + s * p1
        qk = so3.slerp(q0, q1, np.full(MC_DRAWS, s))
        got = np.cov(left_error(pk, qk, p_nom[k], q_nom[k]).T)
        assert np.linalg.norm(got - want[k]) < MC_RTOL * np.linalg.norm(want[k]), s
        assert _rel_diag(got, want[k]) < MC_RTOL, s


def test_linear_monte_carlo_through_pose_spline(rng):
    """The same with the draws built into PoseSplines (the method's own code path)."""
    t = np.array([0, 100_000_000], dtype=np.int64)
    p = np.array([[1.0, 0.0, 0.0], [1.2, 0.1, 0.0]])
    q = so3.make_continuous(so3.exp(np.array([[0.0, 1.5, 0.0], [0.3, 1.8, -0.2]])))
    c = random_cov(rng, 2, 0.01, 0.02)
    stamp = np.array([37_000_000], dtype=np.int64)
    p_nom, q_nom, want = PoseSpline(t, p, q, method='linear', covariance=c)(
        stamp, with_covariance=True)
    draws = 2_000  # a PoseSpline each: kept smaller, and the bound wider
    p0, q0 = perturb(rng, p[0], q[0], c[0], draws)
    p1, q1 = perturb(rng, p[1], q[1], c[1], draws)
    err = np.empty((draws, 6))
    for k in range(draws):
        pk, qk = PoseSpline(t, np.stack([p0[k], p1[k]]), np.stack([q0[k], q1[k]]),
                            method='linear')(stamp)
        err[k] = left_error(pk[0], qk[0], p_nom[0], q_nom[0])
    got = np.cov(err.T)
    assert np.linalg.norm(got - want[0]) < 0.1 * np.linalg.norm(want[0])


# ---------------------------------------------------------------------------------- spline

@pytest.mark.parametrize('method', THROUGH_SAMPLES)
def test_interpolating_methods_give_sample_covariance_at_stamps(rng, method):
    t, p, q = samples(rng, 30)
    c = random_cov(rng, 30)
    spline = PoseSpline(t, p, q, method=method, covariance=c)
    _, _, got = spline(t, with_covariance=True)
    np.testing.assert_allclose(got, c, rtol=0, atol=1e-12)
    for i in (0, 7, 29):
        _, _, one = spline(int(t[i]), with_covariance=True)
        assert one.shape == (6, 6)
        np.testing.assert_allclose(one, c[i], rtol=0, atol=1e-12)
    # between samples: symmetric, PSD, and NaN-free
    mid = t[:-1] + STEP_NS // 3
    _, _, between = spline(mid, with_covariance=True)
    assert np.all(np.isfinite(between))
    np.testing.assert_allclose(between, np.swapaxes(between, 1, 2), atol=1e-15)
    assert np.min(np.linalg.eigvalsh(between)) > -1e-12


@pytest.mark.parametrize('method', ('linear',))
def test_bracket_propagation_between_samples(rng, method):
    """``linear`` is the bracket's lerp + slerp propagation (the others: their own weights)."""
    t, p, q = samples(rng, 12)
    c = random_cov(rng, 12)
    spline = PoseSpline(t, p, q, method=method, covariance=c)
    stamps = t[3] + np.array([10_000_000, 50_000_000, 90_000_000])
    _, _, got = spline(stamps, with_covariance=True)
    s = (stamps - t[3]) / STEP_NS
    # the curve's own rotations at the two samples (the samples' for an interpolating method;
    # cumulative's control points are the samples, its curve passes near them)
    _, sample_q = spline(t)
    if spline._segment_cls.interpolating:
        np.testing.assert_allclose(sample_q, spline.q_xyzw, atol=1e-9)
    want = bracket_covariance(np.repeat(sample_q[3:4], 3, 0), np.repeat(sample_q[4:5], 3, 0), s,
                              np.repeat(c[3:4], 3, 0), np.repeat(c[4:5], 3, 0))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-14)


def test_no_covariance_no_column_and_nan(rng):
    t, p, q = samples(rng, 10)
    plain = PoseSpline(t, p, q, method='linear')
    assert 'c' not in plain._buf.arrays
    assert not plain.has_covariance
    _, _, cov, status = plain(t + 1, with_covariance=True, with_status=True)
    assert cov.shape == (10, 6, 6) and np.all(np.isnan(cov))
    assert status[0] == OK
    # all-NaN and "unknown" covariances are none: still no column
    c = np.full((10, 6, 6), np.nan)
    c[3] = 0.0
    c[4, 0, 0] = -1.0
    assert 'c' not in PoseSpline(t, p, q, method='linear', covariance=c)._buf.arrays
    withc = PoseSpline(t, p, q, method='linear', covariance=random_cov(rng, 10))
    fresh = PoseSpline(t, p, q, method='linear')
    assert withc.nbytes - fresh.nbytes == withc.capacity * 36 * 8
    # appends without a covariance to a spline that has none: no column either
    plain.append(int(t[-1]) + STEP_NS, p[-1], q[-1])
    assert 'c' not in plain._buf.arrays


def test_mixed_samples_nan_where_a_bracket_sample_has_none(rng):
    t, p, q = samples(rng, 6)
    c = random_cov(rng, 6)
    c[2] = np.nan
    spline = PoseSpline(t, p, q, method='spline', covariance=c)
    _, _, got = spline(t, with_covariance=True)
    assert np.all(np.isnan(got[2]))
    np.testing.assert_allclose(got[[0, 1, 3, 4, 5]], c[[0, 1, 3, 4, 5]], atol=1e-12)
    _, _, mid = spline(t[1:3] + STEP_NS // 2, with_covariance=True)
    assert np.all(np.isnan(mid))  # brackets 1-2 and 2-3 both need sample 2
    np.testing.assert_array_equal(spline.covariance[2], np.full((6, 6), np.nan))


def test_invalid_covariance_refused_with_index(rng):
    t, p, q = samples(rng, 5)
    c = random_cov(rng, 5)
    c[3, 1, 1] = -1.0
    with pytest.raises(InvalidCovarianceError, match=r'covariance\[3\].*positive semi'):
        PoseSpline(t, p, q, covariance=c)
    c = random_cov(rng, 5)
    c[2, 0, 4] += 1.0
    with pytest.raises(InvalidCovarianceError, match=r'covariance\[2\].*not symmetric'):
        PoseSpline(t, p, q, covariance=c)
    with pytest.raises(ShapeError, match=r'\(5, 6, 6\)'):
        PoseSpline(t, p, q, covariance=np.zeros((4, 6, 6)))
    spline = PoseSpline(t, p, q, method='linear')
    bad = np.eye(6)
    bad[5, 5] = math.inf
    with pytest.raises(InvalidCovarianceError, match=r'covariance\[5\].*NaN or inf'):
        spline.append(int(t[-1]) + STEP_NS, p[-1], q[-1], bad)
    assert spline.n_samples == 5  # nothing added
    # flat 36-vectors are accepted
    spline.append(int(t[-1]) + STEP_NS, p[-1], q[-1], (np.eye(6) * 1e-4).reshape(36).tolist())
    np.testing.assert_array_equal(spline.covariance[-1], np.eye(6) * 1e-4)


def test_with_covariance_needs_order_zero(rng):
    t, p, q = samples(rng, 5)
    spline = PoseSpline(t, p, q, covariance=random_cov(rng, 5))
    with pytest.raises(ConfigError, match='order=0'):
        spline(t, 1, with_covariance=True)
    with pytest.raises(ConfigError, match='order=0'):
        spline(int(t[1]), 2, with_covariance=True)


@pytest.mark.parametrize('method', ('linear', 'spline', 'shoemake', 'cumulative'))
def test_appends_equal_batch_and_trims_keep_covariance(rng, method):
    n = 80
    t, p, q = samples(rng, n)
    c = random_cov(rng, n)
    c[10] = np.nan
    batch = PoseSpline(t, p, q, method=method, covariance=c)
    grown = PoseSpline(t[:5], p[:5], q[:5], method=method)  # none at first
    for i in range(5, 40):
        grown.append(int(t[i]), p[i], q[i], c[i])
    grown.append(t[40:], p[40:], q[40:], c[40:])  # a batch (rebuild path)
    stamps = t[20:-1] + STEP_NS // 4
    _, _, want = batch(stamps, with_covariance=True)
    _, _, got = grown(stamps, with_covariance=True)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-14)
    assert np.all(np.isnan(grown.covariance[:5]))
    before = int(t[50]) + 1
    grown.trim(before)
    _, _, trimmed = grown(t[51:], with_covariance=True)
    if method == 'cumulative':
        # its curve just after the trim still uses samples before it, whose covariances the
        # spline dropped: NaN there (one stamp here); after that, the curve's (the batch's)
        _, _, whole = batch(t[51:], with_covariance=True)
        lead = int(np.argmax(np.all(np.isfinite(trimmed), axis=(1, 2))))
        assert 1 <= lead <= 2 and np.all(np.isnan(trimmed[:lead]))
        np.testing.assert_allclose(trimmed[lead:], whole[lead:], rtol=1e-6, atol=1e-14)
    else:
        np.testing.assert_allclose(trimmed, c[51:], atol=1e-12)
    _, _, mid = grown(stamps[-20:], with_covariance=True)
    np.testing.assert_allclose(mid, want[-20:], rtol=1e-6, atol=1e-14)
    t_held, _, _, c_held = grown.samples(with_covariance=True)
    np.testing.assert_array_equal(c_held, c[50:])
    assert t_held[0] == t[50]


def test_gaps_bridges_single_samples_and_extrapolation(rng):
    t, p, q = samples(rng, 40)
    # a dropout after sample 19 (IN_GAP), a bridged bracket after sample 29, a lone sample 35
    t = t.copy()
    t[20:] += 3 * STEP_NS * 10
    t[30:] += 5 * STEP_NS
    t[35:] += 20 * STEP_NS
    t[36:] += 20 * STEP_NS
    c = random_cov(rng, 40)
    spline = PoseSpline(t, p, q, method='spline', covariance=c, extrapolation='hold',
                        max_gap_s=1.0, bridge_gap_s=0.25)
    gap = np.array([t[19] + STEP_NS], dtype=np.int64)
    _, _, cov, status = spline(gap, with_covariance=True, with_status=True)
    assert status[0] == IN_GAP and np.all(np.isnan(cov))
    bridge = t[29] + np.array([STEP_NS, 3 * STEP_NS], dtype=np.int64)
    _, _, cov, status = spline(bridge, with_covariance=True, with_status=True)
    assert np.all(status == OK)
    u = (bridge - t[29]) / (t[30] - t[29])
    want = bracket_covariance(np.repeat(spline.q_xyzw[29:30], 2, 0),
                              np.repeat(spline.q_xyzw[30:31], 2, 0), u,
                              np.repeat(c[29:30], 2, 0), np.repeat(c[30:31], 2, 0))
    np.testing.assert_allclose(cov, want, rtol=1e-12)
    _, _, cov, status = spline(int(t[35]), with_covariance=True, with_status=True)
    assert status == OK
    np.testing.assert_array_equal(cov, c[35])
    ends = np.array([t[0] - 50_000_000, t[-1] + 50_000_000, t[-1] + 500_000_000])
    _, _, cov, status = spline(ends, with_covariance=True, with_status=True)
    assert status.tolist() == [EXTRAPOLATED, EXTRAPOLATED, OUT_OF_RANGE]
    np.testing.assert_allclose(cov[0], c[0], atol=1e-12)
    np.testing.assert_allclose(cov[1], c[-1], atol=1e-12)
    assert np.all(np.isnan(cov[2]))
    lin = PoseSpline(t, p, q, method='spline', covariance=c, extrapolation='linear',
                     max_gap_s=1.0, bridge_gap_s=0.25)
    _, _, cov = lin(ends[:2], with_covariance=True)
    np.testing.assert_allclose(cov, c[[0, -1]], atol=1e-12)


def test_empty_spline_no_data(rng):
    spline = PoseSpline(method='linear')
    _, _, cov, status = spline(np.array([5], dtype=np.int64), with_covariance=True,
                               with_status=True)
    assert status[0] == NO_DATA and np.all(np.isnan(cov))


class _RecordingSegment(LinearSegment):
    """A ``linear`` that asks for the covariances (``uses_covariance``) and records them."""

    name = 'test-uses-covariance'
    uses_covariance = True
    built: list = []
    appended: list = []

    def __init__(self, t_s, p_xyz, q_xyzw, covariance=None, **options):
        super().__init__(t_s, p_xyz, q_xyzw, **options)
        _RecordingSegment.built.append(None if covariance is None else covariance.copy())

    def append(self, t_s, p_xyz, q_xyzw, covariance=None):
        super().append(t_s, p_xyz, q_xyzw)
        _RecordingSegment.appended.append(covariance)


def test_uses_covariance_hook(rng, monkeypatch):
    monkeypatch.setitem(methods_registry.METHODS, _RecordingSegment.name, 'unused:Unused')
    monkeypatch.setitem(methods_registry._CACHE, _RecordingSegment.name, _RecordingSegment)
    _RecordingSegment.built.clear()
    _RecordingSegment.appended.clear()
    t, p, q = samples(rng, 6)
    c = random_cov(rng, 6)
    spline = PoseSpline(t[:4], p[:4], q[:4], method=_RecordingSegment.name,
                        covariance=c[:4])
    np.testing.assert_allclose(_RecordingSegment.built[-1], c[:4], atol=1e-15)
    spline.append(int(t[4]), p[4], q[4], c[4])
    spline.append(int(t[5]), p[5], q[5])
    np.testing.assert_allclose(_RecordingSegment.appended[0], c[4], atol=1e-15)
    assert _RecordingSegment.appended[1] is None
    PoseSpline(t, p, q, method=_RecordingSegment.name)
    assert _RecordingSegment.built[-1] is None


def test_one_and_batch_judge_alike_near_the_psd_bound(rng):
    """check_covariance (the node's path) and PoseSpline's batch path agree, full matrices."""
    from pose_interp.core.samples import COVARIANCE_PSD_RTOL
    t, p, q = samples(rng, 2)
    for k in range(40):
        basis, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        eig = np.abs(rng.normal(size=6)) * 1e-3
        eig[:k % 3] = 0.0  # singular (some axes known exactly) ...
        trace = eig.sum()
        # ... or a smallest eigenvalue just inside or well outside the tolerance
        eig[0] = -trace * COVARIANCE_PSD_RTOL * (0.01 if k % 2 else 100.0)
        c = basis @ np.diag(eig) @ basis.T
        c = 0.5 * (c + c.T)
        one = check_covariance(c)[1]
        try:
            PoseSpline(t, p, q, method='linear', covariance=np.stack([c, np.eye(6)]))
            batch = None
        except InvalidCovarianceError:
            batch = COVARIANCE_INVALID
        assert one == batch, (k, eig)
        assert (one is None) == bool(k % 2), (k, eig)


@pytest.mark.parametrize('method', INTERPOLATING + ('smoothing',))
def test_scalar_stamp_equals_array_path(rng, method):
    """A scalar stamp's covariance (the plain-Python path) is the array path's to rounding."""
    t, p, q = samples(rng, 40)
    c = random_cov(rng, 40)
    c[17] = np.nan
    spline = PoseSpline(t, p, q, method=method, covariance=c, extrapolation='hold')
    stamps = np.concatenate([t[:-1] + rng.integers(1, STEP_NS, size=39), t[[0, 5, 39]],
                             [t[0] - 1000, t[-1] + 1000, t[-1] + 10 * STEP_NS]])
    _, _, many = spline(stamps, with_covariance=True)
    for k, stamp in enumerate(stamps.tolist()):
        _, _, one = spline(stamp, with_covariance=True)
        # se3: central differences amplify the one-stamp weights' rounding (1e-16) to ~1e-11
        # of the matrix's size, which the small entries show
        atol = 1e-10 * np.nanmax(np.abs(many[k]), initial=0.0) if method == 'se3' else 1e-18
        np.testing.assert_allclose(one, many[k], rtol=1e-9, atol=atol, err_msg=str(k))
    trimmed = PoseSpline(t, p, q, method=method, covariance=c)
    trimmed.trim(int(t[20]) + 5)
    stamps = t[21:-1] + STEP_NS // 3
    _, _, many = trimmed(stamps, with_covariance=True)
    for k, stamp in enumerate(stamps.tolist()):
        np.testing.assert_allclose(trimmed(stamp, with_covariance=True)[2], many[k], rtol=1e-9,
                                   atol=1e-18)
