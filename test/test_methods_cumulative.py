"""
``cumulative``: the Kim-Kim-Shin B-spline with the samples as control points.

It approximates: these tests check that it misses the samples and what it keeps. Its ends
continue the first and the last interval with phantom controls (a constant velocity is one at
the ends too; the clamped ends gave 2d/(d+1) times it).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import BSpline

from pose_interp.core import so3
from pose_interp.core.methods.bspline_basis import basis_derivatives
from pose_interp.core.methods.cumulative import CumulativeSegment


def _samples(rng, n=25):
    t = np.cumsum(rng.uniform(0.05, 0.3, n))
    p = rng.normal(size=(n, 3))
    q = so3.make_continuous(so3.exp(np.cumsum(rng.normal(scale=0.3, size=(n, 3)), axis=0)))
    return t, p, q


@pytest.mark.parametrize('degree', [1, 2, 3, 4])
def test_basis_matches_scipy_bspline_with_derivatives(degree, rng):
    inner = np.sort(rng.uniform(0.0, 5.0, 12))
    tau = np.concatenate([[inner[0]] * degree, inner, [inner[-1]] * degree])
    n_coef = tau.shape[0] - degree - 1
    x = rng.uniform(tau[degree], tau[-degree - 1], 80)
    s = np.minimum(np.searchsorted(tau, x, side='right') - 1, tau.shape[0] - degree - 2)
    local = tau[s[:, None] - degree + 1 + np.arange(2 * degree)[None, :]]
    mine = basis_derivatives(local, x, degree, 2)
    for j in range(n_coef):
        coef = np.zeros(n_coef)
        coef[j] = 1.0
        spline = BSpline(tau, coef, degree)
        col = j - (s - degree)
        active = (col >= 0) & (col <= degree)
        for k in range(3):
            got = np.where(active, mine[k, np.arange(x.shape[0]), np.clip(col, 0, degree)], 0.0)
            assert np.max(np.abs(got - spline(x, nu=k))) < 1e-9 * (1 + np.max(np.abs(got)))


def _extended(t, p, d):
    """Stamps and controls with 2d phantoms on each side, continuing the end intervals."""
    j = np.arange(1, 2 * d + 1)
    t_ext = np.concatenate([t[0] - j[::-1] * (t[1] - t[0]), t, t[-1] + j * (t[-1] - t[-2])])
    p_ext = np.concatenate([p[0] - j[::-1, None] * (p[1] - p[0]), p,
                            p[-1] + j[:, None] * (p[-1] - p[-2])])
    return t_ext, p_ext


@pytest.mark.parametrize('order', [3, 4, 5])
def test_positions_are_the_bspline_of_the_samples_and_phantoms(order, rng):
    t, p, q = _samples(rng)
    d = order - 1
    t_ext, p_ext = _extended(t, p, d)
    # Controls g = -d .. N-1+d (rows d .. N+3d-1 of the extension); knot g is de Boor's average
    # of the stamps g-d .. g-1, for g = -d .. N+2d.
    tau = np.array([t_ext[k:k + d].mean() for k in range(0, t.shape[0] + 3 * d + 1)])
    ref = BSpline(tau, p_ext[d:t.shape[0] + 3 * d], d)
    seg = CumulativeSegment(t, p, q, order=order)
    x = np.linspace(t[0], t[-1], 400)
    pe, _ = seg.evaluate(x)
    v, _ = seg.velocity(x)
    assert np.max(np.abs(pe - ref(x))) < 1e-9
    assert np.max(np.abs(v - ref(x, nu=1))) < 1e-8


@pytest.mark.parametrize('order', [3, 4, 5])
def test_approximates_misses_samples_and_keeps_the_hull(order, rng):
    t, p, q = _samples(rng)
    seg = CumulativeSegment(t, p, q, order=order)
    pe, qe = seg.evaluate(t)
    assert np.max(np.linalg.norm(pe[1:-1] - p[1:-1], axis=1)) > 1e-2
    # Convex hull: each point of the curve is a convex combination of order controls (the
    # samples and, near the ends, the phantoms that continue the end intervals).
    _, p_ext = _extended(t, p, order - 1)
    x = np.linspace(t[0], t[-1], 600)
    px, _ = seg.evaluate(x)
    lo, hi = p_ext.min(axis=0), p_ext.max(axis=0)
    assert np.all(px >= lo - 1e-12) and np.all(px <= hi + 1e-12)
    # On SO(3): never further from the nearest sample than the widest step between samples.
    _, qx = seg.evaluate(x)
    near = np.min(so3.angle_between(qx[:, None], q[None]), axis=1)
    assert np.max(near) < np.max(so3.angle_between(q[:-1], q[1:]))


@pytest.mark.parametrize('order', [3, 4, 5])
@pytest.mark.parametrize('n', [2, 3, 10, 60])
def test_constant_velocity_at_the_ends_from_two_samples(order, n):
    # Uniform samples of a constant velocity and a constant rate: the same at both ends as in
    # the middle (within 1 %: the bound; measured exact to rounding), batch and appended.
    t = np.arange(n) * 0.01
    v = np.array([3.0, -1.0, 0.5])
    w = np.array([0.2, 0.5, -0.3])
    p, q = t[:, None] * v, so3.exp(t[:, None] * w)
    appended = CumulativeSegment(t[:1], p[:1], q[:1], order=order)
    for k in range(1, n):
        appended.append(t[k], p[k], q[k])
    for seg in (CumulativeSegment(t, p, q, order=order), appended):
        vel, omega = seg.velocity(np.array([t[0], t[-1]]))
        assert np.allclose(vel, v, rtol=0.01) and np.allclose(omega, w, rtol=0.01)
        assert np.allclose(vel, v, rtol=1e-9) and np.allclose(omega, w, rtol=1e-9)


def test_order_means_degree_plus_one(rng):
    t, p, q = _samples(rng)
    x = np.linspace(t[1], t[-2], 2000)
    jumps = {}
    for order in (3, 4):
        seg = CumulativeSegment(t, p, q, order=order)
        # Third derivative of positions by differences of the analytic acceleration.
        a, _ = seg.acceleration(x)
        jumps[order] = np.max(np.abs(np.diff(a, axis=0)))
    # Order 3 (quadratic): the acceleration is piecewise constant and jumps; order 4 is C2.
    assert jumps[3] > 10 * jumps[4]


def test_default_order_is_cubic(rng):
    t, p, q = _samples(rng)
    a = CumulativeSegment(t, p, q).evaluate(t)[0]
    b = CumulativeSegment(t, p, q, order=4).evaluate(t)[0]
    assert np.array_equal(a, b)
