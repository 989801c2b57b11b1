"""
``smoothing``: least-squares splines for noisy sources.

Spacings chosen by cross-validation, knots at stamps, online appends.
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
    x = np.linspace(t[0], t[-1], 400)
    err_p, err_r = _errors(seg, x)
    assert err_p < SIGMA_P_M and err_r < SIGMA_R_RAD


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
