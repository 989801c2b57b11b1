"""
The ``gp`` method (issue 18 #2): batch = online, constant velocity, consistency, covariance.

Synthetic, seeded: a smooth trajectory at 30 Hz with 2 mm / 0.2 deg of noise per axis.
"""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.errors import ConfigError, NotEnoughDataError
from pose_interp.core.methods import gp as gp_module
from pose_interp.core.methods.gp import (
    GP_LAG,
    GP_LIVE_INTERVALS,
    GPSegment,
    estimate_count,
    live_start,
)
from pose_interp.core.spline import PoseSpline
from pose_interp.core.status import EXTRAPOLATED, IN_GAP, OK

RATE_HZ = 30.0
SIGMA_P_M = 2e-3
SIGMA_R_RAD = np.radians(0.2)
T0_NS = 1_700_000_000_000_000_000


def _truth(t):
    p = np.stack([np.sin(t), np.cos(0.7 * t), 0.3 * t + 0.1 * np.sin(2.0 * t)], axis=1)
    rv = np.stack([0.5 * np.sin(0.8 * t), 0.3 * t, 0.2 * np.cos(1.3 * t)], axis=1)
    return p, so3.exp(rv)


def _noisy(rng, n, sigma_p=SIGMA_P_M, sigma_r=SIGMA_R_RAD):
    t = np.arange(n) / RATE_HZ
    p, q = _truth(t)
    p = p + rng.normal(0.0, sigma_p, p.shape)
    q = so3.compose(so3.exp(rng.normal(0.0, sigma_r, (n, 3))), q)
    return t, p, so3.make_continuous(q)


def _online(t, p, q, start=2, **opts):
    seg = GPSegment(t[:start], p[:start], q[:start], **opts)
    for k in range(start, t.shape[0]):
        seg.append(float(t[k]), tuple(p[k]), tuple(q[k]))
    return seg


@pytest.fixture
def rng():
    return np.random.default_rng(18)


@pytest.mark.parametrize('opts', [{}, {'gp_noise': (SIGMA_P_M, SIGMA_R_RAD),
                                       'gp_qc': (1.0, 0.5)}])
def test_batch_equals_online(rng, opts):
    """Online (appends) against the batch MAP of the same samples, at stamps between them."""
    n = 300
    t, p, q = _noisy(rng, n)
    batch = GPSegment(t, p, q, **opts)
    online = _online(t, p, q, **opts)
    assert batch.noise_var == online.noise_var and batch.qc == online.qc
    x = np.linspace(t[0], t[-1], 3001)
    pb, qb = batch.evaluate(x)
    po, qo = online.evaluate(x)
    dp = np.abs(pb - po).max(axis=1)
    dr = so3.angle_between(qb, qo)
    tail = x >= t[n - GP_LAG]
    # Positions: the tail is the same smoother to rounding (the batch solves it banded, the
    # appends by a filter and its backward pass); finalised states miss the
    # pull of samples more than GP_LAG newer, far below a nanometre.
    assert dp[tail].max() < 1e-11
    assert dp.max() < 1e-9
    # Rotations: the newest states are relinearised after each append (the iterated smoother,
    # module notes): measured 3e-7 rad (estimated density) and 1e-8 (given) over the whole
    # run, where the plain filter step was 1e-5 to 3e-5 off; the 1e-6 rad holds.
    assert dr.max() < 1e-6


@pytest.mark.parametrize('opts', [{}, {'gp_noise': (SIGMA_P_M, SIGMA_R_RAD),
                                       'gp_qc': (1.0, 0.5)}])
def test_batch_equals_online_relinearized(rng, opts):
    """With gp_relinearize the unfinalised rotations are the window's Gauss-Newton solution."""
    n = 300
    t, p, q = _noisy(rng, n)
    batch = GPSegment(t, p, q, **opts)
    online = _online(t, p, q, gp_relinearize=True, **opts)
    x = np.linspace(t[0], t[-1], 3001)
    pb, qb = batch.evaluate(x)
    po, qo = online.evaluate(x)
    dr = so3.angle_between(qb, qo)
    tail = x >= t[n - GP_LAG]
    # Measured: 1e-12 rad with the given (rough) density; 2e-8 with the estimated one (the
    # window's start carries the filter's once-linearised distribution).
    assert dr[tail].max() < 1e-6
    # Finalised states miss the samples more than GP_LAG newer: measured up to 1.3e-6 rad with
    # the estimated density (its kernel is about 5 samples wide), 1e-12 with the given one.
    assert dr.max() < 5e-6
    assert np.abs(pb - po).max() < 1e-9


def test_constant_velocity_reproduced_without_noise():
    t = np.linspace(0.0, 2.0, 41)
    v = np.array([0.3, -1.2, 0.05])
    p = np.array([1.0, 2.0, -0.5]) + t[:, None] * v
    w = np.array([0.2, -0.4, 0.9])
    q0 = so3.exp(np.array([0.1, 0.2, 0.3]))
    q = so3.make_continuous(so3.compose(so3.exp(t[:, None] * w), np.broadcast_to(q0, (41, 4))))
    x = np.linspace(0.0, 2.0, 997)
    for seg in (GPSegment(t, p, q), _online(t, p, q), GPSegment(t[:2], p[:2], q[:2])):
        hi = seg.t_s[-1]
        xs = x[x <= hi]
        pe, qe = seg.evaluate(xs)
        assert np.abs(pe - (np.array([1.0, 2.0, -0.5]) + xs[:, None] * v)).max() < 1e-9
        qt = so3.compose(so3.exp(xs[:, None] * w), np.broadcast_to(q0, (xs.size, 4)))
        assert so3.angle_between(qe, qt).max() < 1e-9
        lin, ang = seg.velocity(xs)
        assert np.abs(lin - v).max() < 1e-6
        # The body-frame angular velocity of exp(t w) q0 is R0^T w.
        assert np.abs(ang - so3.rotate(so3.inverse(q0), w)).max() < 1e-6


def _nees(rng, given_cov: bool):
    """Mean NEES of held-out stamps (every 4th sample's truth, that sample not given)."""
    n = 600
    t = np.arange(n) / RATE_HZ
    p_true, q_true = _truth(t)
    # Anisotropic known noise when the covariance is given, isotropic otherwise.
    sig = np.array([2e-3, 3e-3, 1.5e-3, 0.003, 0.004, 0.002]) if given_cov else np.array(
        [SIGMA_P_M] * 3 + [SIGMA_R_RAD] * 3)
    cov = np.diag(sig ** 2)
    e = rng.normal(0.0, 1.0, (n, 6)) * sig
    p = p_true + e[:, :3]
    # The contract's error [p_true - p, log(R_true R^T)]: R = exp(-e_r) R_true.
    q = so3.make_continuous(so3.compose(so3.exp(-e[:, 3:]), q_true))
    keep = np.arange(n) % 4 != 0
    covs = np.broadcast_to(cov, (int(keep.sum()), 6, 6)) if given_cov else None
    seg = GPSegment(t[keep], p[keep], q[keep], covariance=covs)
    held = np.flatnonzero(~keep)
    held = held[(t[held] > t[keep][0]) & (t[held] < t[keep][-1])]
    pe, qe = seg.evaluate(t[held])
    c = seg.covariance(t[held])
    err = np.concatenate([p_true[held] - pe,
                          so3.log(so3.compose(q_true[held], so3.inverse(qe)))], axis=1)
    return float(np.mean(np.einsum('ni,nij,nj->n', err, np.linalg.inv(c), err)))


@pytest.mark.parametrize('given_cov', [True, False])
def test_nees_of_held_out_stamps(rng, given_cov):
    nees = _nees(rng, given_cov)
    assert 0.7 * 6 <= nees <= 1.4 * 6, nees


def test_covariance_symmetric_psd_and_continuous(rng):
    t, p, q = _noisy(rng, 200)
    seg = _online(t, p, q)
    x = np.concatenate([np.linspace(t[0] - 0.05, t[-1] + 0.05, 2001), t])
    c = seg.covariance(x)
    assert c.shape == (x.size, 6, 6)
    assert np.all(np.isfinite(c))
    assert np.abs(c - np.swapaxes(c, -1, -2)).max() == 0.0
    assert np.linalg.eigvalsh(c).min() > 0.0
    # Continuous across a sample stamp (the interpolation meets the state's posterior).
    k = 100
    eps = 1e-7
    c_lo, c_at, c_hi = seg.covariance(np.array([t[k] - eps, t[k], t[k] + eps]))
    assert np.abs(c_lo - c_at).max() < 1e-6 * np.abs(c_at).max()
    assert np.abs(c_hi - c_at).max() < 1e-6 * np.abs(c_at).max()
    # Smaller than the measurement noise at a sample, larger between samples than at them.
    assert c_at[0, 0] < SIGMA_P_M ** 2
    mid = seg.covariance(np.array([0.5 * (t[k] + t[k + 1])]))[0]
    assert mid[0, 0] > c_at[0, 0]


def test_estimated_noise_near_truth(rng):
    t, p, q = _noisy(rng, 600)
    seg = GPSegment(t, p, q)
    assert seg.n_estimated == estimate_count(600) == 512
    sig_p, sig_r = np.sqrt(seg.noise_var)
    assert abs(sig_p / SIGMA_P_M - 1.0) < 0.15
    assert abs(sig_r / SIGMA_R_RAD - 1.0) < 0.15


def test_reestimate_moves_answers_less_than_noise(rng):
    """
    The schedule's largest re-choice (at 256 samples the density's provisional cap goes).

    The answers already given move by less than the noise (3D: sqrt(3) sigma per axis): RMS
    over the run; the maximum away from the run's first samples (its edge, smoothed from one
    side, moves most: measured 3.7 mm there, 2.3 mm from the tenth sample on).
    """
    t, p, q = _noisy(rng, 260)
    before = GPSegment(t[:255], p[:255], q[:255])
    after = _online(t, p, q, start=255)
    assert before.n_estimated == 128 and after.n_estimated == 256
    noise_p, noise_r = np.sqrt(3.0) * SIGMA_P_M, np.sqrt(3.0) * SIGMA_R_RAD
    x = np.linspace(t[0], t[200], 1001)
    pb, qb = before.evaluate(x)
    pa, qa = after.evaluate(x)
    dp = np.linalg.norm(pb - pa, axis=1)
    dr = so3.angle_between(qb, qa)
    assert np.sqrt(np.mean(dp ** 2)) < 0.5 * noise_p
    assert np.sqrt(np.mean(dr ** 2)) < 0.5 * noise_r
    inner = x >= t[10]
    assert dp[inner].max() < noise_p and dr[inner].max() < noise_r


def test_evaluate_one_matches_evaluate(rng):
    t, p, q = _noisy(rng, 120)
    seg = _online(t, p, q)
    xs = np.concatenate([np.linspace(t[0], t[-1], 37), [t[0] - 0.01, t[-1] + 0.01]])
    for x in xs:
        # The compiled path and the plain Python one, each against the vectorised evaluate.
        for one in (seg.evaluate_one, seg._evaluate_one_py):
            p1, q1 = one(float(x))
            p2, q2 = seg.evaluate(np.array([x]))
            assert np.abs(np.array(p1) - p2[0]).max() < 1e-12
            assert so3.angle_between(np.array(q1), q2[0]) < 1e-12
    # The first query after an append makes its bracket current first (lazy smoothing).
    t2, p2_, q2_ = _noisy(rng, 130)
    seg.append(float(t2[-1] + 10.0), tuple(p2_[-1]), tuple(q2_[-1]))
    x = float(t[-5])
    p1, q1 = seg.evaluate_one(x)
    p2, q2 = seg.evaluate(np.array([x]))
    assert np.abs(np.array(p1) - p2[0]).max() < 1e-12


def test_through_posespline_gaps_statuses_extrapolation(rng):
    t, p, q = _noisy(rng, 120)
    t_ns = T0_NS + np.round(t * 1e9).astype(np.int64)
    # A dropout of 1 s after sample 60.
    t_ns[60:] += 1_000_000_000
    spline = PoseSpline(t_ns, p, q, method='gp', extrapolation='linear',
                        max_extrapolation_s=0.05)
    stamps = np.array([t_ns[10] + 5_000_000, t_ns[59] + 500_000_000, t_ns[-1] + 20_000_000,
                       t_ns[-1] + 200_000_000])
    pe, qe, status = spline(stamps, with_status=True)
    assert list(status[:3]) == [OK, IN_GAP, EXTRAPOLATED]
    assert np.all(np.isfinite(pe[[0, 2]])) and np.all(np.isnan(pe[1]))
    assert np.abs(pe[0] - _truth(np.array([t[10] + 0.005]))[0][0]).max() < 3 * SIGMA_P_M
    # Appends through PoseSpline give what a batch build gives.
    grown = PoseSpline(t_ns[:30], p[:30], q[:30], method='gp')
    for k in range(30, 120):
        grown.append(int(t_ns[k]), p[k], q[k])
    whole = PoseSpline(t_ns, p, q, method='gp')
    x = np.linspace(t_ns[0], t_ns[-1], 500).astype(np.int64)
    pg, qg = grown.evaluate(x)
    pw, qw = whole.evaluate(x)
    ok = np.isfinite(pw[:, 0])
    assert np.array_equal(ok, np.isfinite(pg[:, 0]))
    assert np.abs(pg[ok] - pw[ok]).max() < 1e-9
    assert so3.angle_between(qg[ok], qw[ok]).max() < 1e-6


@pytest.mark.parametrize('opts, text', [
    ({'gp_noise': (-1.0, 0.1)}, 'gp_noise=(-1.0, 0.1)'),
    ({'gp_noise': (0.1,)}, 'gp_noise=(0.1,)'),
    ({'gp_qc': (1.0, float('nan'))}, 'gp_qc=(1.0, nan)'),
    ({'gp_qc': 'fast'}, "gp_qc='fast'"),
    ({'gp_qc': (0.0, 1.0)}, 'gp_qc=(0.0, 1.0)'),
    ({'knot_spacing_r_s': 0.1}, 'knot_spacing_r_s'),
    ({'gp_relinearize': 'yes'}, "gp_relinearize='yes'"),
])
def test_options_validated(opts, text):
    t = np.arange(5) / RATE_HZ
    p = np.zeros((5, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (5, 1))
    with pytest.raises(ConfigError, match=text.replace('(', r'\(').replace(')', r'\)')):
        GPSegment(t, p, q, **opts)
    with pytest.raises(ConfigError, match='gp'):
        PoseSpline(T0_NS + np.arange(5) * 33_000_000, p, q, method='gp', **opts)


def test_empty_options_mean_estimated(rng):
    t, p, q = _noisy(rng, 100)
    a = GPSegment(t, p, q, gp_noise=(), gp_qc=[])
    b = GPSegment(t, p, q)
    assert a.noise_var == b.noise_var and a.qc == b.qc


def test_needs_two_samples():
    with pytest.raises(NotEnoughDataError, match='got 1'):
        GPSegment(np.zeros(1), np.zeros((1, 3)), np.array([[0.0, 0.0, 0.0, 1.0]]))


def test_trim_keeps_answers(rng):
    t, p, q = _noisy(rng, 400)
    seg = _online(t, p, q)
    x = np.linspace(t[250], t[-1], 300)
    p0, q0 = seg.evaluate(x)
    seg.trim(float(t[250]))
    p1, q1 = seg.evaluate(x)
    assert np.array_equal(p0, p1) and np.array_equal(q0, q1)
    assert seg.t_s[0] <= t[250]


def test_posespline_with_covariance(rng):
    """Through the covariance contract: given covariances reach gp, its posterior comes out."""
    t, p, q = _noisy(rng, 200)
    t_ns = T0_NS + np.round(t * 1e9).astype(np.int64)
    cov = np.broadcast_to(np.diag([SIGMA_P_M ** 2] * 3 + [SIGMA_R_RAD ** 2] * 3), (200, 6, 6))
    given = PoseSpline(t_ns, p, q, method='gp', covariance=cov, extrapolation='hold')
    bare = PoseSpline(t_ns, p, q, method='gp', extrapolation='hold')
    stamps = np.array([t_ns[50], t_ns[50] + 10_000_000, t_ns[-1] + 10_000_000])
    for spline in (given, bare):
        _, _, c, status = spline(stamps, with_covariance=True, with_status=True)
        assert c.shape == (3, 6, 6) and list(status) == [OK, OK, EXTRAPOLATED]
        assert np.all(np.isfinite(c))
        assert np.all(np.linalg.eigvalsh(c) > 0.0)
        # Below the measurement noise at a sample (the smoother averages neighbours).
        assert c[0, 0, 0] < SIGMA_P_M ** 2 and c[0, 3, 3] < SIGMA_R_RAD ** 2
    _, _, c_one = given(int(stamps[1]), with_covariance=True)
    assert c_one.shape == (6, 6)
    # A sample's own covariance wins over the estimate: ten times the noise, wider posterior.
    loose = PoseSpline(t_ns, p, q, method='gp', covariance=100.0 * cov)
    _, _, c_loose = loose(stamps[:2], with_covariance=True)
    _, _, c_given = given(stamps[:2], with_covariance=True)
    assert np.all(np.diagonal(c_loose, axis1=1, axis2=2) > np.diagonal(c_given, axis1=1,
                                                                        axis2=2))
    # Appends with a covariance equal a batch build with it.
    grown = PoseSpline(t_ns[:100], p[:100], q[:100], method='gp', covariance=cov[:100])
    for k in range(100, 200):
        grown.append(int(t_ns[k]), p[k], q[k], covariance=cov[k])
    pg, _ = grown.evaluate(t_ns)
    pw, _ = given.evaluate(t_ns)
    assert np.abs(pg - pw).max() < 1e-9


def test_nbytes_counts_the_state_arrays(rng):
    t, p, q = _noisy(rng, 100)
    seg = GPSegment(t, p, q)
    # Capacity is twice the samples: at least the 415 floats a state holds, per sample.
    assert seg.nbytes >= 100 * 415 * 8
    small = GPSegment(t[:10], p[:10], q[:10])
    assert small.nbytes < seg.nbytes


def test_planar_covariance_with_zero_rows(rng):
    """A localiser's 2D covariance (zero z, roll, pitch rows: PSD, not definite) is usable."""
    t, p, q = _noisy(rng, 80)
    cov = np.zeros((80, 6, 6))
    cov[:, 0, 0] = cov[:, 1, 1] = SIGMA_P_M ** 2
    cov[:, 0, 1] = cov[:, 1, 0] = 0.5 * SIGMA_P_M ** 2
    cov[:, 5, 5] = SIGMA_R_RAD ** 2
    seg = GPSegment(t, p, q, covariance=cov)
    online = GPSegment(t[:40], p[:40], q[:40], covariance=cov[:40])
    for k in range(40, 80):
        online.append(float(t[k]), tuple(p[k]), tuple(q[k]), covariance=cov[k])
    x = np.linspace(t[0], t[-1], 333)
    c = seg.covariance(x)
    assert np.all(np.isfinite(c)) and np.all(np.linalg.eigvalsh(c) > 0.0)
    # The zero-variance axes follow the samples (to the floor), the others are smoothed.
    pb, _ = seg.evaluate(t)
    assert np.abs(pb[:, 2] - p[:, 2]).max() < 0.05 * SIGMA_P_M
    assert np.abs(online.evaluate(x)[0] - seg.evaluate(x)[0]).max() < 1e-9


def test_compiled_step_equals_numpy_reference(rng):
    """The compiled per-append step (_ext/gp.c) against its numpy reference, mixed covariances."""
    n = 200
    t = np.cumsum(rng.uniform(0.025, 0.04, n))
    p, q = _truth(t)
    p = p + rng.normal(0.0, SIGMA_P_M, p.shape)
    q = so3.make_continuous(so3.compose(so3.exp(rng.normal(0.0, SIGMA_R_RAD, (n, 3))), q))
    cov = np.broadcast_to(np.diag([4e-6, 9e-6, 1e-6, 1e-5, 2e-5, 1.2e-5]), (n, 6, 6)).copy()
    cov[::3] = np.nan
    segs = []
    for compiled in (True, False):
        seg = GPSegment(t[:2], p[:2], q[:2], covariance=cov[:2])
        seg._compiled = compiled
        # The filter step itself (the relinearisation passes after it are compiled only; the
        # batch = online tests check them).
        seg._relin_passes = 0
        for k in range(2, n):
            seg.append(float(t[k]), tuple(p[k]), tuple(q[k]), covariance=cov[k])
        segs.append(seg)
    x = np.linspace(t[0], t[-1], 999)
    (pa, qa), (pb, qb) = segs[0].evaluate(x), segs[1].evaluate(x)
    assert np.abs(pa - pb).max() < 1e-12
    assert so3.angle_between(qa, qb).max() < 1e-12
    ca, cb = segs[0].covariance(x), segs[1].covariance(x)
    assert np.abs(ca - cb).max() < 1e-12 * np.abs(cb).max()


def test_scalar_covariance_without_sample_covariances(rng):
    """A scalar stamp's covariance is gp's posterior even when no sample carries one."""
    t, p, q = _noisy(rng, 60)
    t_ns = T0_NS + np.round(t * 1e9).astype(np.int64)
    spline = PoseSpline(t_ns, p, q, method='gp')
    stamp = int(t_ns[30]) + 7_000_000
    _, _, c_one = spline(stamp, with_covariance=True)
    _, _, c_arr = spline(np.array([stamp, stamp]), with_covariance=True)
    assert np.all(np.isfinite(c_one))
    assert np.abs(c_one - c_arr[0]).max() < 1e-15


def test_run_after_gap_carries_estimates(rng):
    """A run after a dropout starts from the previous run's noise and densities (module notes)."""
    t, p, q = _noisy(rng, 400)
    t_ns = T0_NS + np.round(t * 1e9).astype(np.int64)
    t_ns[300:] += 1_000_000_000
    whole = PoseSpline(t_ns, p, q, method='gp')
    first, second = (r.seg for r in whole._runs)
    assert first.n_estimated == 256 and second.n_estimated == 64
    # The second run (100 samples) keeps the first's values: fewer than the 256 they came from.
    assert second.noise_var == first.noise_var and second.qc == first.qc
    assert second.qc_live == first.qc_live
    alone = GPSegment(second.t_s, p[300:], q[300:])
    assert alone.qc != first.qc
    grown = PoseSpline(t_ns[:2], p[:2], q[:2], method='gp')
    for k in range(2, 400):
        grown.append(int(t_ns[k]), p[k], q[k])
    assert [r.seg.qc for r in grown._runs] == [first.qc, second.qc]
    x = np.linspace(t_ns[0], t_ns[-1], 2000).astype(np.int64)
    pg, qg = grown.evaluate(x)
    pw, qw = whole.evaluate(x)
    ok = np.isfinite(pw[:, 0])
    assert np.abs(pg[ok] - pw[ok]).max() < 1e-9
    assert so3.angle_between(qg[ok], qw[ok]).max() < 1e-6


def test_live_intervals_have_their_density(rng):
    """The newest intervals take the live density; ending them moves older answers little."""
    t, p, q = _noisy(rng, 330)
    seg = _online(t, p, q, start=300)
    a = seg._st.a
    n = seg._st.n
    b = live_start(n - seg._st.lo)
    assert n - b >= GP_LIVE_INTERVALS
    assert np.all(a['qp'][b:n] == seg.qc_live) and np.all(a['qp'][1:b] == seg.qc[0])
    assert seg.qc_live != seg.qc[0]
    # The answer just given (the stamp between the two samples before the newest) before and
    # after the next sample: it moves by less than the noise (measured: 2.8 mm at most, 1.7 mm
    # RMS; the noise is 3.5 mm in 3D), the chunk ends and live re-choices included.
    noise_p = np.sqrt(3.0) * SIGMA_P_M
    given = GPSegment(t[:300], p[:300], q[:300])
    moved = []
    for k in range(300, 330):
        x = 0.5 * (t[k - 1] + t[k - 2])
        before = given.evaluate(np.array([x]))[0][0]
        given.append(float(t[k]), tuple(p[k]), tuple(q[k]))
        moved.append(np.linalg.norm(given.evaluate(np.array([x]))[0][0] - before))
    assert max(moved) < noise_p


def test_lag_cv_compiled_equals_numpy_reference(rng):
    t, p, _ = _noisy(rng, 200)
    grid = np.log10((1.0 / RATE_HZ) ** 3) + np.arange(-4.0, 2.01, 0.5)
    y = p / SIGMA_P_M
    compiled = gp_module._lag_cv_pass(t, y, grid)
    reference = gp_module._lag_cv_pass_numpy(t, y, grid)
    assert np.abs(compiled - reference).max() <= 1e-12 * np.abs(reference).max()
    # The criterion has an interior minimum on this grid (a rough and a stiff end both lose).
    j = int(np.argmin(reference))
    assert 0 < j < grid.size - 1
