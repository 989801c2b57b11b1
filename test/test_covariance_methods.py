"""
The interpolating methods' covariances through their own weights, against a Monte Carlo.

Every method but ``linear`` (exact with the bracket formula, ``test_covariance_core.py``),
``smoothing`` and ``gp`` (their own) propagates the samples' covariances through its own weights
over the samples that shape the bracket (``Segment.covariance`` overrides; docs/methods.md).
Checked here: against 10 000 draws of every sample from its covariance, pushed through the
method itself (rotations far from the identity, full 6x6 covariances, non-uniform stamps), every
diagonal entry within 5 % and the Frobenius norm within 5 %; a sample's covariance as given at
its stamp (1e-12); the Jacobians' structure (a common rotation of every sample rotates the
curve); and a sample without a covariance where it counts gives NaN.

The draws are vectorised: one segment over ``DRAWS`` copies of a periodic trajectory laid end to
end in time, each copy perturbed by its own draw. The copies join smoothly (the trajectory is
periodic over a copy), and the stamps asked are in the middle of each copy, ``N // 2`` samples
from its ends: the local methods see none of the other copies there, and ``spline``'s weights
of samples that far are below 0.27^12 (1e-7), so the spread of each copy's answer is that of a
spline of its own samples (and ``spline``'s window of 12 samples is tested against the whole).
"""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.covariance import cumulative_rotation_jacobians, has_covariance
from pose_interp.core.methods import segment_class
from pose_interp.core.spline import PoseSpline

DRAWS = 10_000
N = 24
FRACTIONS = (0.1, 0.25, 0.5, 0.8)
BOUND = 0.05
CASES = [('spline', {}), ('shoemake', {}), ('kernel-cubic', {}), ('kernel-quartic', {}),
         ('cumulative', {}), ('cumulative', {'order': 5}), ('se3', {}),
         ('se3', {'basis': 'bspline'})]


def _cov6(rng, sigma_p, sigma_r):
    scale = np.array([sigma_p] * 3 + [sigma_r] * 3)
    a = rng.normal(size=(6, 6))
    corr = a @ a.T / 6.0 + 0.2 * np.eye(6)
    return corr * np.outer(scale, scale)


def _trajectory(seed=3):
    """One copy: ``N`` jittered stamps over one period of a smooth motion, far from identity."""
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.08, 0.12, size=N)
    t = np.concatenate([[0.0], np.cumsum(dt[:-1])])
    period = float(np.sum(dt))
    phase = 2.0 * np.pi * t / period
    # about 0.2 rad between samples at most (rougher motion sends spline's build of the copies
    # to its slow Newton fallback)
    rv = np.array([1.0, -0.7, 0.4]) + np.stack(
        [0.3 * np.sin(phase), 0.15 * (np.cos(2 * phase) - 1.0), 0.1 * np.sin(3 * phase + 0.3)],
        axis=1)
    q = so3.make_continuous(so3.exp(rv))
    p = np.array([3.0, -2.0, 1.0]) + 0.4 * np.stack(
        [np.cos(phase), np.sin(2 * phase), np.sin(phase + 1.0)], axis=1)
    c = np.stack([_cov6(rng, rng.uniform(0.005, 0.02), rng.uniform(0.005, 0.02))
                  for _ in range(N)])
    return rng, t, period, p, q, c


def _stamps(t):
    mid = N // 2
    return np.array([t[b] + f * (t[b + 1] - t[b]) for b in (mid - 1, mid) for f in FRACTIONS])


def _monte_carlo(method, options):
    rng, t, period, p, q, c = _trajectory()
    x = _stamps(t)
    # the formula, through the public API (int nanosecond stamps, one run of one copy)
    t_ns = np.round(t * 1e9).astype(np.int64)
    x_ns = np.round(x * 1e9).astype(np.int64)
    spline = PoseSpline(t_ns, p, q, method=method, covariance=c, **options)
    p_nom, q_nom, want = spline(x_ns, with_covariance=True)
    # the draws: DRAWS perturbed copies end to end, one segment, evaluated at each copy's stamps
    chol = np.linalg.cholesky(c)
    d = np.einsum('kij,dkj->dki', chol, rng.normal(size=(DRAWS, N, 6)))
    offsets = np.arange(DRAWS)[:, None] * period
    tt = (offsets + t[None]).reshape(-1)
    pp = (p[None] + d[:, :, :3]).reshape(-1, 3)
    qq = so3.make_continuous(so3.compose(so3.exp(d[:, :, 3:]), q[None]).reshape(-1, 4))
    seg = segment_class(method)(tt, pp, qq, **options)
    pe, qe = seg.evaluate((offsets + ((x_ns * 1e-9) - 0.0)[None]).reshape(-1))
    pe = pe.reshape(DRAWS, x.size, 3)
    qe = qe.reshape(DRAWS, x.size, 4)
    err = np.concatenate([pe - p_nom[None], so3.log(so3.compose(qe, so3.inverse(q_nom)[None]))],
                         axis=-1)
    return want, err


@pytest.mark.parametrize('method,options', CASES, ids=[
    f'{m}{"-" + "-".join(map(str, o.values())) if o else ""}' for m, o in CASES])
def test_first_order_matches_monte_carlo(method, options):
    want, err = _monte_carlo(method, options)
    for j in range(want.shape[0]):
        got = np.cov(err[:, j].T)
        diag = np.abs(np.diag(got) / np.diag(want[j]) - 1.0)
        fro = np.linalg.norm(got - want[j]) / np.linalg.norm(want[j])
        assert diag.max() < BOUND, (method, j, diag)
        assert fro < BOUND, (method, j, fro)


@pytest.mark.parametrize('method', ['spline', 'shoemake', 'kernel-cubic', 'kernel-quartic',
                                    'se3'])
def test_sample_stamp_returns_the_sample_covariance(method):
    _, t, _, p, q, c = _trajectory()
    t_ns = np.round(t * 1e9).astype(np.int64)
    spline = PoseSpline(t_ns, p, q, method=method, covariance=c)
    *_, cov = spline(t_ns, with_covariance=True)
    np.testing.assert_allclose(cov, c, rtol=0, atol=1e-12 * np.abs(c).max())
    for k in (0, 5, N - 1):
        np.testing.assert_allclose(spline(int(t_ns[k]), with_covariance=True)[2], c[k],
                                   rtol=0, atol=1e-12 * np.abs(c).max())


def test_cumulative_is_the_curves_covariance_at_a_sample_stamp():
    # cumulative misses its inner samples: there the answer is the curve's, not the sample's;
    # at the first and the last stamp the first-order truth (a numerical Jacobian through
    # rebuilds of the whole run), whether the end conditions pass through the end samples or not
    _, t, _, p, q, c = _trajectory()
    t_ns = np.round(t * 1e9).astype(np.int64)
    *_, cov = PoseSpline(t_ns, p, q, method='cumulative', covariance=c)(t_ns,
                                                                         with_covariance=True)
    inner = np.trace(cov[1:-1], axis1=1, axis2=2) / np.trace(c[1:-1], axis1=1, axis2=2)
    assert np.all(inner < 0.9)
    cls = segment_class('cumulative')
    x = t[[0, -1]]
    jac = np.zeros((2, N, 6, 6))
    h = 1e-6
    for k in range(N):
        for a in range(6):
            res = []
            for sign in (h, -h):
                pp, qq = p.copy(), q.copy()
                if a < 3:
                    pp[k, a] += sign
                else:
                    qq[k] = so3.compose(so3.exp(sign * np.eye(3)[a - 3]), q[k])
                res.append(cls(t, pp, so3.make_continuous(qq)).evaluate(x))
            jac[:, k, :3, a] = (res[0][0] - res[1][0]) / (2.0 * h)
            jac[:, k, 3:, a] = so3.log(so3.compose(res[0][1], so3.inverse(res[1][1]))) / (2 * h)
    want = np.einsum('mkij,kjl,mkhl->mih', jac, c, jac)
    np.testing.assert_allclose(cov[[0, -1]], want, atol=1e-7 * np.abs(c).max())


def test_cumulative_form_jacobians_sum_to_identity():
    # rotating every control by the same G rotates the curve by G: sum_k W_k = I
    rng = np.random.default_rng(4)
    m, k = 50, 3
    q_c = so3.make_continuous(so3.exp(rng.normal(scale=1.0, size=(m * (k + 1), 3)))
                              ).reshape(m, k + 1, 4)
    q_c = np.stack([so3.make_continuous(row) for row in q_c])
    incr = so3.log(so3.between(q_c[:, :-1], q_c[:, 1:]))
    cum = rng.uniform(-0.2, 1.2, size=(m, k))
    w = cumulative_rotation_jacobians(q_c, incr, cum, np.ones((m, k), dtype=bool))
    np.testing.assert_allclose(np.sum(w, axis=1), np.broadcast_to(np.eye(3), (m, 3, 3)),
                               atol=1e-12)


@pytest.mark.parametrize('method', ['spline', 'kernel-cubic', 'cumulative', 'se3'])
def test_a_sample_without_covariance_that_counts_gives_nan(method):
    _, t, _, p, q, c = _trajectory()
    c = c.copy()
    c[12] = np.nan
    t_ns = np.round(t * 1e9).astype(np.int64)
    spline = PoseSpline(t_ns, p, q, method=method, covariance=c)
    near = np.array([(t_ns[11] + t_ns[12]) // 2, (t_ns[12] + t_ns[13]) // 2])
    far = np.array([(t_ns[1] + t_ns[2]) // 2, (t_ns[21] + t_ns[22]) // 2])
    *_, cov_near = spline(near, with_covariance=True)
    *_, cov_far = spline(far, with_covariance=True)
    assert not np.any(has_covariance(cov_near))
    assert np.all(has_covariance(cov_far)) and np.all(np.isfinite(cov_far))


@pytest.mark.parametrize('n', [2, 3, 4, 5, 8, 12])
def test_spline_window_weights_are_the_splines_own(n):
    # the direct not-a-knot weights equal the compiled spline's positions on impulse data
    from pose_interp.core.methods.interpolating import not_a_knot_weights
    rng = np.random.default_rng(n)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 0.15, size=n - 1))])
    cls = segment_class('spline')
    ident = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    for b in range(n - 1):
        x = t[b] + np.array([0.0, 0.2, 0.5, 0.9]) * (t[b + 1] - t[b])
        coef = not_a_knot_weights(t[None], np.array([b]))[0]
        dx = (x - t[b])[:, None]
        got = ((coef[0] * dx + coef[1]) * dx + coef[2]) * dx + coef[3]
        want = np.empty_like(got)
        for k in range(n):
            p = np.zeros((n, 3))
            p[k, 0] = 1.0
            want[:, k] = cls(t, p, ident).evaluate(x)[0][:, 0]
        np.testing.assert_allclose(got, want, atol=1e-12)


@pytest.mark.parametrize('method,bound', [('spline', 0.01), ('shoemake', 0.005)])
def test_transported_rotation_block_matches_numerical_jacobian(method, bound):
    # the rotation block against the first-order truth: central differences of the method
    # rebuilt over the whole run (no Monte Carlo noise), 0.19 rad between samples on average;
    # the plain w_k I is 3.8 % off here (docs/methods.md)
    rng = np.random.default_rng(3)
    n = 24
    t = np.cumsum(rng.uniform(0.08, 0.12, size=n))
    t -= t[0]
    q = so3.make_continuous(so3.exp(np.array([1.0, -0.7, 0.4])
                                    + np.cumsum(rng.normal(scale=0.12, size=(n, 3)), axis=0)))
    p = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    c = np.stack([_cov6(rng, 0.01, rng.uniform(0.005, 0.03)) for _ in range(n)])
    cls = segment_class(method)
    x = np.array([t[b] + f * (t[b + 1] - t[b]) for b in (11, 12) for f in FRACTIONS])
    jac = np.zeros((x.size, n, 3, 3))
    h = 1e-6
    for k in range(n):
        for a in range(3):
            out = []
            for sign in (1.0, -1.0):
                qq = q.copy()
                qq[k] = so3.compose(so3.exp(sign * h * np.eye(3)[a]), q[k])
                out.append(cls(t, p, so3.make_continuous(qq)).evaluate(x)[1])
            jac[:, k, :, a] = so3.log(so3.compose(out[0], so3.inverse(out[1]))) / (2.0 * h)
    want = np.einsum('mkij,kjl,mkhl->mih', jac, c[:, 3:, 3:], jac)
    got = cls(t, p, q).covariance(x, c)[:, 3:, 3:]
    for j in range(x.size):
        assert np.linalg.norm(got[j] - want[j]) < bound * np.linalg.norm(want[j]), j


@pytest.mark.parametrize('method,options', [('cumulative', {}), ('cumulative', {'order': 3}),
                                            ('kernel-quartic', {})])
def test_local_rebuild_near_the_ends_equals_the_exact_jacobians(method, options):
    # the path a subclass with phantom controls past the ends takes there (a numerical
    # Jacobian through rebuilds of the samples at the nearer end), forced on every stamp
    _, t, _, p, q, c = _trajectory()
    seg = segment_class(method)(t, p, q, **options)
    x = np.array([t[b] + f * (t[b + 1] - t[b]) for b in (0, 1, 3, N - 4, N - 2)
                  for f in (0.3, 0.7)])
    want = seg.covariance(x, c)
    seg._cov_rebuild_all = True
    got = seg.covariance(x, c)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-7 * np.abs(want).max())


def test_a_subclass_with_its_own_controls_is_checked_against_the_stored_samples():
    # a cumulative whose _controls is its own: where they are the stored samples (here all of
    # them, also after a trim), the analytic path and the same answer as the parent's
    from pose_interp.core.methods.cumulative import CumulativeSegment

    class OwnControls(CumulativeSegment):
        def _controls(self, b, k):
            return super()._controls(b, k)

    _, t, _, p, q, c = _trajectory()
    x = np.array([t[b] + 0.4 * (t[b + 1] - t[b]) for b in range(N - 1)])
    for seg_a, seg_b in ((CumulativeSegment(t, p, q), OwnControls(t, p, q)),):
        np.testing.assert_array_equal(OwnControls(t, p, q).covariance(x, c),
                                      CumulativeSegment(t, p, q).covariance(x, c))
        for seg in (seg_a, seg_b):
            seg.trim(t[15])
        kept = seg_a.t_s.shape[0]
        assert kept < N
        xs = x[x > t[16]]
        want = seg_a.covariance(xs, c[N - kept:])
        got = seg_b.covariance(xs, c[N - kept:])
        assert np.all(np.isfinite(want))
        np.testing.assert_array_equal(got, want)


# ------------------------------------------------------------------ one stamp against the array
#
# A scalar stamp goes through ``Segment.covariance_one`` (``spline``: compiled, with its plain-
# Python reference; ``linear``: plain Python; the others: their array path), an array through
# ``Segment.covariance``: the same numbers to 1e-12 of the covariance's size, on random stamps,
# the samples' own stamps, both ends of every run, bridged brackets and extrapolated stamps.

SCALAR_METHODS = [('linear', {}), ('spline', {}), ('shoemake', {}), ('kernel-cubic', {}),
                  ('kernel-quartic', {}), ('cumulative', {}), ('se3', {})]


def _runs_with_a_gap(n=40, seed=11):
    """``n`` samples at ~10 Hz with one gap of 2 s (two runs and a bridge), full covariances."""
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.08, 0.12, size=n - 1)
    dt[n // 2] = 2.0
    t = np.concatenate([[0.0], np.cumsum(dt)])
    ph = 0.4 * t
    rv = np.array([1.0, -0.7, 0.4]) + np.stack(
        [0.5 * np.sin(ph), 0.3 * np.cos(1.3 * ph), 0.2 * np.sin(0.7 * ph)], axis=1)
    p = np.stack([np.cos(ph), np.sin(2 * ph), 0.1 * t], axis=1)
    c = np.stack([_cov6(rng, rng.uniform(0.005, 0.02), rng.uniform(0.005, 0.02))
                  for _ in range(n)])
    t_ns = 1_700_000_000_000_000_000 + np.round(t * 1e9).astype(np.int64)
    return rng, t_ns, p, so3.make_continuous(so3.exp(rv)), c


def _scalar_stamps(rng, t_ns):
    inner = rng.integers(int(t_ns[0]), int(t_ns[-1]), size=60)
    ends = np.array([t_ns[0], t_ns[-1], t_ns[19], t_ns[20], t_ns[21], t_ns[20] + 1,
                     t_ns[21] - 1, t_ns[1] - 1, t_ns[-2] + 1])
    bridge = np.linspace(int(t_ns[20]) + 1, int(t_ns[21]) - 1, 5).astype(np.int64)
    past = np.array([t_ns[0] - 10_000_000, t_ns[-1] + 10_000_000])
    return np.concatenate([inner, t_ns[::3], ends, bridge, past]).astype(np.int64)


def _assert_scalar_equals_array(spline, stamps, rtol=1e-12):
    many = spline(stamps, with_covariance=True)[2]
    assert np.isfinite(many).any()
    for x, want in zip(stamps.tolist(), many):
        got = spline(x, with_covariance=True)[2]
        assert got.shape == (6, 6)
        assert np.array_equal(np.isnan(got), np.isnan(want)), x
        if np.isfinite(want).all():
            np.testing.assert_allclose(got, want, rtol=0, atol=rtol * np.abs(want).max())


@pytest.mark.parametrize('method,options', SCALAR_METHODS)
def test_one_stamp_equals_the_array_path(method, options):
    rng, t_ns, p, q, c = _runs_with_a_gap()
    spline = PoseSpline(t_ns, p, q, method=method, covariance=c, max_gap_s=0.5,
                        extrapolation='hold', **options)
    # se3's one stamp takes its weights in plain Python (rounding ~1e-16 apart from numpy's),
    # which its central differences (step 1e-5) amplify to ~1e-11
    _assert_scalar_equals_array(spline, _scalar_stamps(rng, t_ns),
                                1e-9 if method == 'se3' else 1e-12)


@pytest.mark.parametrize('n', [2, 3, 4, 5, 11, 12, 13, 30])
def test_spline_one_stamp_on_short_runs_and_after_appends_and_trims(n):
    rng, t_ns, p, q, c = _runs_with_a_gap(n=max(n, 40))
    t_ns, p, q, c = t_ns[:20][:n], p[:20][:n], q[:20][:n], c[:20][:n]
    if n > 20:
        _, t2, p2, q2, c2 = _runs_with_a_gap(n=2 * n)
        t_ns, p, q, c = t2[:n], p2[:n], q2[:n], c2[:n]
    k = max(2, n // 2)
    spline = PoseSpline(t_ns[:k], p[:k], q[:k], method='spline', covariance=c[:k])
    for j in range(k, n):
        spline.append(int(t_ns[j]), p[j], q[j], c[j])
    stamps = np.concatenate([rng.integers(int(t_ns[0]), int(t_ns[-1]), 30), t_ns])
    _assert_scalar_equals_array(spline, stamps)
    if n > 12:
        spline.trim(int(t_ns[n // 3]))
        _assert_scalar_equals_array(spline, np.sort(stamps[stamps >= t_ns[n // 3 + 1]]))


def test_spline_compiled_one_stamp_is_its_plain_python_reference():
    rng, t_ns, p, q, c = _runs_with_a_gap(n=40)
    c[7] = np.nan  # a sample without a covariance: left out where it weighs little, else NaN
    spline = PoseSpline(t_ns[:20], p[:20], q[:20], method='spline', covariance=c[:20])
    seg = spline._live[0].seg
    cov = spline._segment_cov(spline._live[0])
    nan_seen = finite_seen = 0
    for x in np.concatenate([rng.uniform(0.0, seg.t_s[-1], 200), seg.t_s]).tolist():
        got = seg.covariance_one(x, cov)
        want = seg.covariance_one_reference(x, cov)
        assert np.array_equal(np.isnan(got), np.isnan(want))
        if np.isfinite(want).all():
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
        nan_seen += np.isnan(got).all()
        finite_seen += np.isfinite(got).all()
    assert nan_seen and finite_seen
