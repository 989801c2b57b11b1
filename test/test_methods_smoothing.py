"""
``smoothing``: least-squares splines for noisy sources.

Spacings from the sample interval, knots at stamps, online appends equal to the batch fit on
the same knots, short runs.
"""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.methods import smoothing
from pose_interp.core.methods.smoothing import SmoothingSegment

RATE_HZ = 30.0
SIGMA_P_M = 0.002
SIGMA_R_RAD = np.deg2rad(0.2)


def _truth(x):
    p = np.stack([0.5 * np.sin(0.9 * x), 0.4 * np.cos(0.6 * x), 0.1 * x], axis=1)
    q = so3.exp(np.stack([0.4 * np.sin(0.8 * x), 0.3 * x, 0.2 * np.cos(1.3 * x)], axis=1))
    return p, q


def _noisy(rng, duration_s=10.0):
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ) + rng.uniform(-2e-3, 2e-3)
    p, q = _truth(t)
    p_n = p + rng.normal(scale=SIGMA_P_M, size=p.shape)
    q_n = so3.make_continuous(
        so3.compose(q, so3.exp(rng.normal(scale=SIGMA_R_RAD, size=(t.shape[0], 3)))))
    return t, p_n, q_n


def _errors(seg, x):
    p, q = seg.evaluate(x)
    pt, qt = _truth(x)
    return (float(np.sqrt(np.mean(np.sum((p - pt) ** 2, axis=1)))),
            float(np.sqrt(np.mean(so3.angle_between(q, qt) ** 2))))


def test_reduces_noise_with_self_chosen_spacings(rng):
    t, p, q = _noisy(rng)
    seg = SmoothingSegment(t, p, q)
    assert seg.spacings_chosen
    assert seg.knot_spacing_r_s in seg.cv_scores['r']
    assert seg.knot_spacing_p_s in seg.cv_scores['p']
    largest = max(smoothing.SPACING_GRID_FACTORS) * np.median(np.diff(t[:32]))
    assert max(seg.knot_spacing_r_s, seg.knot_spacing_p_s) <= largest * (1 + 1e-12)
    x = np.linspace(t[0], t[-1], 700)
    err_p, err_r = _errors(seg, x)
    pt, qt = _truth(t)
    raw_p = float(np.sqrt(np.mean(np.sum((p - pt) ** 2, axis=1))))
    raw_r = float(np.sqrt(np.mean(so3.angle_between(q, qt) ** 2)))
    assert err_p < 0.5 * raw_p
    assert err_r < 0.5 * raw_r
    # It approximates: it does not pass through the noisy samples.
    pe, _ = seg.evaluate(t)
    assert np.median(np.linalg.norm(pe - p, axis=1)) > 0.5 * SIGMA_P_M


def test_explicit_spacings_override_and_place_knots_at_stamps(rng):
    t, p, q = _noisy(rng, 4.0)
    # A hole shorter than any gap threshold, inside the run: no knot may fall inside it.
    keep = (t < 1.5) | (t > 2.2)
    t, p, q = t[keep], p[keep], q[keep]
    seg = SmoothingSegment(t, p, q, knot_spacing_r_s=0.15, knot_spacing_p_s=0.3)
    assert seg.knot_spacing_r_s == 0.15 and seg.knot_spacing_p_s == 0.3
    assert seg.cv_scores is None
    for tau in (seg._tau_r.a, seg._tau_p.a):
        real = tau[smoothing._DEGREE:-smoothing._DEGREE]
        assert np.all(np.isin(real, t))
        assert not np.any((real > 1.5) & (real < 2.2))
    n_r = seg._c_r.a.shape[0]
    n_p = seg._c_p.a.shape[0]
    assert n_r > 1.5 * n_p


def test_online_appends_stay_close_to_the_batch_fit(rng):
    t, p, q = _noisy(rng, 8.0)
    spacing = {'knot_spacing_r_s': 0.12, 'knot_spacing_p_s': 0.2}
    batch = SmoothingSegment(t, p, q, **spacing)
    grown = SmoothingSegment(t[:30], p[:30], q[:30], **spacing)
    for k in range(30, t.shape[0]):
        grown.append(t[k], p[k], q[k])
    x = np.linspace(t[0], t[-1], 500)
    pb, qb = batch.evaluate(x)
    pg, qg = grown.evaluate(x)
    assert np.max(np.linalg.norm(pb - pg, axis=1)) < 0.5 * SIGMA_P_M
    assert np.max(so3.angle_between(qb, qg)) < 0.5 * SIGMA_R_RAD
    cut = t[150]
    grown.trim(cut)
    assert grown.t_s.shape[0] < t.shape[0]
    later = x[x >= cut]
    pt, qt = grown.evaluate(later)
    pl, ql = pg[x >= cut], qg[x >= cut]
    assert np.max(np.abs(pt - pl)) < 1e-12
    assert np.max(so3.angle_between(qt, ql)) < 1e-12
    grown.append(t[-1] + 1.0 / RATE_HZ, p[-1], q[-1])


def test_spacings_are_chosen_once_enough_samples_arrived(rng):
    t, p, q = _noisy(rng, 6.0)
    seg = SmoothingSegment(t[:1], p[:1], q[:1])
    assert not seg.spacings_chosen
    for k in range(1, smoothing.CV_MIN_SAMPLES - 1):
        seg.append(t[k], p[k], q[k])
    assert not seg.spacings_chosen
    for k in range(smoothing.CV_MIN_SAMPLES - 1, t.shape[0]):
        seg.append(t[k], p[k], q[k])
    assert seg.spacings_chosen
    # The knots are those of a batch build of the same samples.
    batch = SmoothingSegment(t, p, q)
    assert np.array_equal(seg._tau_r.a, batch._tau_r.a)
    assert np.array_equal(seg._tau_p.a, batch._tau_p.a)
    x = np.linspace(t[0], t[-1], 400)
    err_p, err_r = _errors(seg, x)
    assert err_p < SIGMA_P_M and err_r < SIGMA_R_RAD


def _batch_on_knots(seg, t, p, q):
    """The batch fit of these samples on ``seg``'s knot vectors (a copy of ``seg`` refitted)."""
    # The penalty rows' weights as the batch build of these samples chooses them (the same
    # causal schedule), not copied from the live segment.
    ref = SmoothingSegment(t, p, q)
    assert ref.penalty_choices == seg.penalty_choices
    np.testing.assert_array_equal(ref._lamc_p.a, seg._lamc_p.a)
    np.testing.assert_array_equal(ref._lamc_r.a, seg._lamc_r.a)
    _, c_p = smoothing._fit_position(t, p, seg.knot_spacing_p_s, ref._lamc_p.a[2:],
                                     seg._tau_p.a.copy())
    _, c_r = smoothing._fit_rotation(t, q, seg.knot_spacing_r_s, ref._lamc_r.a[2:],
                                     seg._tau_r.a.copy())
    batch = SmoothingSegment.__new__(SmoothingSegment)
    batch.__dict__.update(seg.__dict__)
    batch._c_p = smoothing._Rows(c_p)
    batch._c_r = smoothing._Rows(c_r)
    batch._w_r = smoothing._Rows(smoothing._control_increments(c_r))
    return batch


def test_live_answers_equal_the_batch_fit_at_every_moment(rng):
    # The contract: at any moment the answer at any served stamp (the newest bracket included)
    # equals the batch fit of the samples held then, on the same knots, within 0.1 x noise.
    t, p, q = _noisy(rng, 14.0)
    seg = SmoothingSegment(t[:2], p[:2], q[:2])
    moments = {40, 97, 151, 233, 302, t.shape[0] - 1}
    checked = 0
    for k in range(2, t.shape[0]):
        seg.append(t[k], p[k], q[k])
        if k not in moments:
            continue
        x = np.concatenate([np.linspace(t[0], t[k], 300), t[k - 3:k + 1]])
        pl, ql = seg.evaluate(x)
        pb, qb = _batch_on_knots(seg, t[:k + 1], p[:k + 1], q[:k + 1]).evaluate(x)
        assert np.max(np.linalg.norm(pl - pb, axis=1)) < 0.1 * SIGMA_P_M, k
        assert np.max(so3.angle_between(ql, qb)) < 0.1 * SIGMA_R_RAD, k
        checked += 1
    assert checked == len(moments)


def test_a_standing_start_does_not_spoil_the_motion(rng):
    # Standing still for 3 s, then moving for 13 s. The stop (and the step in velocity that
    # ends it) is in the block the first penalty choice is made from (samples 64-127), and that
    # weight holds for the rows created until the next choice applies (256 + PENALTY_DELAY samples,
    # 10.7 s); the rows
    # after it take weights chosen from the motion alone, so from there on the motion is
    # fitted as well as without the stop, live. (Inside the first block's reach, 4-8 s, the
    # positions were 1.35-1.59x and the rotations 1.18-1.32x over three seeds: bounded below by
    # the noise only.)
    t, p, q = _noisy(rng, 16.0)
    still = t < 3.0
    # Standing where the motion starts (no jump; it starts with a step in velocity).
    p_start, q_start = _truth(np.array([3.0]))
    p[still] = p_start + rng.normal(scale=SIGMA_P_M, size=p[still].shape)
    q[still] = so3.compose(np.repeat(q_start, still.sum(), 0),
                           so3.exp(rng.normal(scale=SIGMA_R_RAD, size=(still.sum(), 3))))
    q = so3.make_continuous(q)
    seg = SmoothingSegment(t[:1], p[:1], q[:1])
    for k in range(1, t.shape[0]):
        seg.append(t[k], p[k], q[k])
    largest = max(smoothing.SPACING_GRID_FACTORS) * np.median(np.diff(t[:32]))
    assert max(seg.knot_spacing_r_s, seg.knot_spacing_p_s) <= largest * (1 + 1e-12)
    delay = smoothing.PENALTY_DELAY
    assert [n for n, _, _ in seg.penalty_choices] == [128, 256 + delay]
    moving = SmoothingSegment(t[~still], p[~still], q[~still])
    errors = []
    for lo in (4.0, t[256 + delay] + 1.0):
        x = np.linspace(lo, t[-1] if lo > 4.0 else 8.0, 300)
        pt, qt = _truth(x)
        for fit in (seg, moving):
            pe, qe = fit.evaluate(x)
            errors.append((np.sqrt(np.mean(np.sum((pe - pt) ** 2, 1))),
                           np.sqrt(np.mean(so3.angle_between(qe, qt) ** 2))))
    (p_first, r_first), _, (p_still, r_still), (p_moving, r_moving) = errors
    assert p_still < 1.25 * p_moving and r_still < 1.25 * r_moving
    assert p_first < SIGMA_P_M and r_first < SIGMA_R_RAD


def test_penalty_schedule_tiles_the_run():
    points = [n for n in range(1, 2000) if smoothing.is_penalty_choice(n)]
    assert points[:4] == [128, 256, 512, 768]
    assert np.all(np.diff(points[2:]) == smoothing.PENALTY_BLOCK_MAX)
    # Each choice sees the samples since the previous one (from sample 64 on): no overlap.
    starts = [n - smoothing.penalty_block(n) for n in points]
    assert starts[0] == 64 and starts[1:] == points[:-1]


def test_penalty_weights_follow_the_motion(rng):
    # The same path run through at two speeds, 2x and 8x (256 samples at 30 Hz, the same
    # noise): GCV asks for a heavier penalty on the slower one in both groups.
    t = np.arange(256) / RATE_HZ
    chosen = []
    for speed in (2.0, 8.0):
        p, q = _truth(speed * t)
        p = p + rng.normal(scale=SIGMA_P_M, size=p.shape)
        q = so3.make_continuous(
            so3.compose(q, so3.exp(rng.normal(scale=SIGMA_R_RAD, size=(t.shape[0], 3)))))
        dt = 1.0 / RATE_HZ
        reg_r, reg_p, scores = smoothing.choose_penalty(t, p, q, 1.5 * dt, 3 * dt, dt)
        assert set(scores['r']) == set(smoothing.PENALTY_GRID)
        assert scores['p'][reg_p] == min(scores['p'].values())
        chosen.append((reg_r, reg_p))
    (slow_r, slow_p), (fast_r, fast_p) = chosen
    assert slow_r > 3 * fast_r and slow_p > 3 * fast_p


@pytest.mark.parametrize('n', [2, 3, 4, 7, 40])
@pytest.mark.parametrize('appended', [False, True])
def test_constant_rate_rotation_from_two_samples_up(n, appended):
    # Yaw 0 then 90 deg over 10 s: the midpoint is 45 deg, and every stamp on the turn is right.
    t = np.linspace(0.0, 10.0, n)
    rate = np.deg2rad(90.0) / 10.0
    axis = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    q = so3.exp(rate * t[:, None] * axis)
    p = np.zeros((n, 3))
    if appended:
        seg = SmoothingSegment(t[:1], p[:1], q[:1])
        for k in range(1, n):
            seg.append(t[k], p[k], q[k])
    else:
        seg = SmoothingSegment(t, p, q)
    x = np.linspace(0.0, 10.0, 101)
    _, qe = seg.evaluate(x)
    assert np.max(so3.angle_between(qe, so3.exp(rate * x[:, None] * axis))) < 1e-9
    assert np.linalg.norm(so3.log(qe[50:51])[0]) == pytest.approx(np.deg2rad(45.0), abs=1e-9)


def test_cross_validation_prefers_long_spacing_on_slow_smooth_motion(rng):
    t, p, q = _noisy(rng, 6.0)
    best_r, best_p, scores = smoothing.choose_spacings(t, p, q)
    grid = sorted(scores['p'])
    assert best_p >= grid[len(grid) // 2]
    assert scores['p'][best_p] < scores['p'][grid[0]]
    assert scores['r'][best_r] < scores['r'][grid[0]]


@pytest.mark.parametrize('bad', [float('inf'), -1.0, 'auto', True])
def test_spacing_validation_names_the_value(bad, rng):
    t, p, q = _noisy(rng, 1.0)
    with pytest.raises(smoothing.ConfigError, match='knot_spacing_r_s'):
        SmoothingSegment(t, p, q, knot_spacing_r_s=bad)


def test_covariance_of_the_fit_matches_a_monte_carlo(rng):
    # Samples with a known, correlated 6x6 covariance (left perturbation, ROS order): the
    # covariance smoothing gives at a stamp (between samples, at a sample, at the newest) is
    # that of the batch fit's answers over 300 noisy draws (sampling error of a variance over
    # 300 draws: about 8 %, so 30 % per entry and 15 % on each block's trace).
    n = 60
    t = np.arange(n) / 30.0
    p_true = np.stack([np.sin(t), 0.5 * t, np.cos(2 * t)], 1)
    q_true = so3.exp(np.stack([0.3 * np.sin(2 * t), 0.8 * t, 0.1 * t], 1))
    chol = np.diag([2e-3, 3e-3, 1e-3, 3e-3, 2e-3, 4e-3])
    chol[3, 0], chol[4, 1] = 1e-3, -1e-3
    cov = np.repeat((chol @ chol.T)[None], n, 0)
    stamps = np.array([0.55, 1.0 + 1.0 / 60.0, t[30], t[-1]])
    seg = SmoothingSegment(t, p_true, q_true)
    predicted = seg.covariance(stamps, cov)
    p0, q0 = seg.evaluate(stamps)
    errors = []
    for _ in range(300):
        e = rng.normal(size=(n, 6)) @ chol.T
        draw = SmoothingSegment(t, p_true + e[:, :3], so3.compose(so3.exp(e[:, 3:]), q_true))
        pe, qe = draw.evaluate(stamps)
        errors.append(np.concatenate([pe - p0, so3.log(so3.compose(qe, so3.inverse(q0)))], 1))
    errors = np.array(errors)
    for j in range(stamps.shape[0]):
        empirical = np.cov(errors[:, j].T)
        ratio = np.diag(empirical) / np.diag(predicted[j])
        assert np.all((ratio > 0.7) & (ratio < 1.3)), (stamps[j], ratio)
        for block in (slice(0, 3), slice(3, 6)):
            assert np.trace(empirical[block, block]) == pytest.approx(
                np.trace(predicted[j][block, block]), rel=0.15)
        # Smoothing: far below a sample's own covariance.
        assert np.trace(predicted[j]) < 0.7 * np.trace(cov[0])
    # A sample without covariance that shapes the stamp: none; far from the stamp: no matter.
    cov[-1] = np.nan
    assert np.all(np.isnan(seg.covariance(np.array([t[-2]]), cov)))
    assert not np.any(np.isnan(seg.covariance(np.array([t[1]]), cov)))


def test_covariance_through_pose_spline(rng):
    t, p, q = _noisy(rng, 3.0)
    t_ns = (t * 1e9).astype(np.int64) + 10**18
    cov = np.repeat(np.diag([SIGMA_P_M ** 2] * 3 + [SIGMA_R_RAD ** 2] * 3)[None], t.shape[0], 0)
    from pose_interp.core.spline import PoseSpline

    spline = PoseSpline(t_ns, p, q, method='smoothing', covariance=cov)
    stamps = t_ns[10:14] + 7_000_000
    _, _, c = spline(stamps, with_covariance=True)
    assert c.shape == (4, 6, 6) and np.all(np.isfinite(c))
    np.testing.assert_allclose(c, np.transpose(c, (0, 2, 1)), atol=1e-18)
    assert np.all(np.linalg.eigvalsh(c) > 0)
    assert np.all(np.diagonal(c, axis1=1, axis2=2)[:, :3] < SIGMA_P_M ** 2)


@pytest.mark.skipif(smoothing._smoothing_ext is None, reason='the compiled kernel is not built')
def test_compiled_window_refit_equals_the_numpy_reference(rng, monkeypatch):
    # The per-append window refit in C (core/_ext/smoothing.c) against its numpy reference:
    # the same normal equations, solved dense there and banded here, so equal to rounding
    # after hundreds of appends (the provisional spacing, the chosen one, knots added).
    t, p, q = _noisy(rng, 12.0)
    grown = {}
    for compiled in (True, False):
        monkeypatch.setattr(SmoothingSegment, 'compiled', compiled)
        seg = SmoothingSegment(t[:2], p[:2], q[:2])
        for k in range(2, t.shape[0]):
            seg.append(t[k], p[k], q[k])
        grown[compiled] = seg
    assert grown[True].spacings_chosen
    x = np.linspace(t[0], t[-1], 2000)
    pc, qc = grown[True].evaluate(x)
    pn, qn = grown[False].evaluate(x)
    assert np.max(np.linalg.norm(pc - pn, axis=1)) < 1e-9
    assert np.max(so3.angle_between(qc, qn)) < 1e-9
    assert np.max(np.abs(grown[True]._w_r.a - grown[False]._w_r.a)) < 1e-9


def test_a_choice_pending_at_a_batch_build_is_applied_by_the_appends_as_in_a_batch(rng):
    # Built from 300 samples: the choice made at 256 is due at 256 + PENALTY_DELAY, after the
    # build's last sample, so it waits (not started until an append comes); the appends after
    # it apply it at that sample, where a batch build of all the samples applies it too.
    t, p, q = _noisy(rng, 14.0)
    due = 256 + smoothing.PENALTY_DELAY
    assert 300 < due < t.shape[0]
    grown = SmoothingSegment(t[:300], p[:300], q[:300])
    assert [c[0] for c in grown.penalty_choices] == [128]
    assert [c[0] for c in grown._pending_choices] == [due]
    for k in range(300, t.shape[0]):
        grown.append(t[k], p[k], q[k])
    batch = SmoothingSegment(t, p, q)
    assert grown.penalty_choices == batch.penalty_choices
    assert [c[0] for c in batch.penalty_choices] == [128, due]
    np.testing.assert_array_equal(grown._lamc_p.a, batch._lamc_p.a)
    np.testing.assert_array_equal(grown._lamc_r.a, batch._lamc_r.a)
