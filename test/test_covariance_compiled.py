"""
The compiled covariance paths (``core/_ext/covariance.c``) against the numpy they replaced.

Every method's array path (``Segment.covariance``) runs its per-stamp work in C over all the
stamps at once; the numpy it replaced stays as each method's reference
(``covariance_reference`` for ``spline``, ``_covariance_reference`` for ``shoemake``,
``_cov_numpy`` for the cumulative form and ``se3``). Checked here on rough motion far from the
identity and near it, non-uniform stamps, full covariances, stamps at and near the samples and
at both ends of a run, with samples that have no covariance: the same answers (1e-12 of the
largest entry, 1e-9 for ``se3``'s central differences, whose rounding is ~1e-16 / step), NaN
in the same places. The one-stamp paths (``covariance_one``) against the array path. And the
node's other threads run while a batch is computed (the loops release the GIL).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core._ext import _covariance
from pose_interp.core.spline import PoseSpline

NS = 1_000_000_000
METHODS = [('spline', {}), ('shoemake', {}), ('kernel-cubic', {}), ('kernel-quartic', {}),
           ('cumulative', {}), ('cumulative', {'order': 3}), ('cumulative', {'order': 5}),
           ('se3', {}), ('se3', {'basis': 'bspline'})]
IDS = [m + ''.join(f'-{v}' for v in o.values()) for m, o in METHODS]


def _cov6(rng, n):
    a = rng.normal(size=(n, 6, 6))
    scale = rng.uniform(0.002, 0.03, size=(n, 6))
    c = a @ np.swapaxes(a, 1, 2) / 6.0 + 0.2 * np.eye(6)
    return c * scale[:, :, None] * scale[:, None, :]


def _run(rng, n, spread):
    """``n`` jittered stamps, a rough rotation ``spread`` rad a step, full covariances."""
    t_ns = np.cumsum(rng.integers(60_000_000, 140_000_000, size=n)).astype(np.int64)
    rv = np.array([1.2, -0.8, 0.5]) + np.cumsum(rng.normal(scale=spread, size=(n, 3)), axis=0)
    q = so3.make_continuous(so3.exp(rv))
    p = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)
    return t_ns, p, q, _cov6(rng, n)


def _stamps(rng, t_ns):
    inside = rng.integers(int(t_ns[0]), int(t_ns[-1]), size=400)
    near = t_ns[rng.integers(0, t_ns.shape[0], size=20)] + rng.integers(-3, 4, size=20)
    x = np.concatenate([inside, t_ns, near, t_ns[:2] + 1, t_ns[-2:] - 1])
    return np.sort(np.clip(x, t_ns[0], t_ns[-1]))


def _reference(seg, x, cov):
    if seg.name == 'spline':
        return seg.covariance_reference(x, cov)
    if seg.name == 'shoemake':
        return seg._covariance_reference(x, cov)
    seg._cov_numpy = True
    try:
        return seg.covariance(x, cov)
    finally:
        del seg._cov_numpy


def _assert_same(got, want, rtol):
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    scale = np.nanmax(np.abs(want))
    np.testing.assert_allclose(np.nan_to_num(got), np.nan_to_num(want), rtol=0,
                               atol=rtol * scale)


@pytest.mark.parametrize('spread', [0.25, 1e-7])
@pytest.mark.parametrize('method,options', METHODS, ids=IDS)
def test_compiled_array_path_is_the_numpy_one(method, options, spread):
    rng = np.random.default_rng(21)
    t_ns, p, q, c = _run(rng, 40, spread)
    c[[3, 17]] = np.nan  # two samples without a covariance
    spline = PoseSpline(t_ns, p, q, method=method, covariance=c, **options)
    run = spline._live[0]
    x = spline._seconds(_stamps(rng, t_ns))
    cov = spline._segment_cov(run)
    got = run.seg.covariance(x, cov)
    want = _reference(run.seg, x, cov)
    _assert_same(got, want, 1e-9 if method == 'se3' else 1e-12)
    if not run.seg.interpolating:
        return
    # and a sample's covariance as held (symmetrised when given) at its stamp
    at = np.searchsorted(x, spline._seconds(t_ns))
    ok = ~np.isnan(c[:, 0, 0])
    np.testing.assert_array_equal(got[at[ok]], spline.covariance[ok])


@pytest.mark.parametrize('method,options', METHODS, ids=IDS)
def test_one_stamp_is_the_array_path(method, options):
    rng = np.random.default_rng(5)
    t_ns, p, q, c = _run(rng, 30, 0.2)
    spline = PoseSpline(t_ns, p, q, method=method, covariance=c, **options)
    stamps = _stamps(rng, t_ns)[::9]
    many = spline(stamps, with_covariance=True)[2]
    for k, stamp in enumerate(stamps.tolist()):
        one = spline(stamp, with_covariance=True)[2]
        _assert_same(one, many[k], 1e-9 if method == 'se3' else 1e-12)


def test_spline_batch_on_short_runs():
    rng = np.random.default_rng(8)
    for n in (2, 3, 4, 5, 12, 13):
        t_ns, p, q, c = _run(rng, n, 0.2)
        spline = PoseSpline(t_ns, p, q, method='spline', covariance=c)
        run = spline._live[0]
        x = spline._seconds(_stamps(rng, t_ns))
        cov = spline._segment_cov(run)
        _assert_same(run.seg.covariance(x, cov), run.seg.covariance_reference(x, cov), 1e-12)


def test_bad_arguments_are_refused_naming_them():
    out = np.empty((1, 6, 6))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    cov = np.zeros((4, 6, 6))
    with pytest.raises(ValueError, match='row 7 out of range'):
        _covariance.transported_rows(np.full((1, 4), 0.25), np.array([[0, 1, 2, 7]]),
                                     np.array([1]), q, q[:1], cov, 0.0, out)
    with pytest.raises(ValueError, match='control row -1'):
        _covariance.cumulative_many(q, np.zeros((4, 3)), cov, np.array([[-1, 0, 1, 2]]),
                                    np.ones((1, 4), dtype=np.int64), np.full((1, 3), 0.5), out)
    with pytest.raises(TypeError, match='rows must be an int64 buffer'):
        _covariance.se3_many(q, np.zeros((4, 3)), cov, np.zeros((1, 4)),
                             np.ones((1, 4), dtype=np.int64), np.full((1, 3), 0.5), 1e-5, out)


def _se3_batch(rng):
    t_ns, p, q, c = _run(rng, 400, 0.1)
    spline = PoseSpline(t_ns, p, q, method='se3', covariance=c)
    run = spline._live[0]
    seg = run.seg
    x = spline._seconds(np.sort(rng.integers(int(t_ns[0]), int(t_ns[-1]), size=60_000)))
    b, cum = seg._window(x, 0)
    k = cum.shape[2]
    idx = np.minimum(b[:, None] + np.arange(k + 1)[None, :], len(seg._store) - 1)
    out = np.full((x.shape[0], 6, 6), np.nan)

    def batch():
        _covariance.se3_many(seg._store.q, seg._store.p,
                             np.ascontiguousarray(spline._segment_cov(run)),
                             idx.astype(np.int64), np.ones(idx.shape, dtype=np.int64),
                             np.ascontiguousarray(cum[0]), 1e-5, out)
    return batch, out


def _spline_batch(rng):
    # the default method's array path (InterpolatingSegment.covariance), its two C calls
    t_ns, p, q, c = _run(rng, 2000, 0.1)
    spline = PoseSpline(t_ns, p, q, method='spline', covariance=c)
    run = spline._live[0]
    seg = run.seg
    x = spline._seconds(np.sort(rng.integers(int(t_ns[0]), int(t_ns[-1]), size=400_000)))
    t, cov, i, lo, width, brackets, inverse, b_lo, first, q_s = seg._windows(
        x, spline._segment_cov(run))
    coef = np.empty((brackets.shape[0], 4, width))
    _covariance.not_a_knot_many(t, width, b_lo.astype(np.int64),
                                (brackets - b_lo).astype(np.int64), coef)
    _, q_curve = seg.evaluate(x)
    out = np.full((x.shape[0], 6, 6), np.nan)

    def batch():
        _covariance.transported_many(
            coef, width, inverse.astype(np.int64).reshape(-1), x - t[i], q_s,
            (lo - first).astype(np.int64), (i - lo).astype(np.int64), q_curve,
            np.ascontiguousarray(cov[first:first + q_s.shape[0]]), 0.02, out)
    return batch, out


@pytest.mark.parametrize('make', [_se3_batch, _spline_batch], ids=['se3', 'spline'])
def test_a_batch_lets_other_threads_run(make):
    # Another thread watches the output of a long compiled batch: it can see it half filled
    # (the first stamp written, the last not yet) only if it runs while the loop does, which
    # under the GIL it never could (the batch would hold it from start to end).
    batch, out = make(np.random.default_rng(2))
    seen = {'half': False, 'done': False}

    def watch():
        while not seen['done'] and not seen['half']:
            seen['half'] = not np.isnan(out[0, 0, 0]) and np.isnan(out[-1, 0, 0])

    thread = threading.Thread(target=watch)
    thread.start()
    try:
        batch()
    finally:
        seen['done'] = True
        thread.join()
    assert not np.isnan(out).any()
    assert seen['half']
