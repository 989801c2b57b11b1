"""
``cumulative``: the Kim-Kim-Shin B-spline with the samples as control points.

It approximates: these tests check that it misses the samples and what it keeps.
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


@pytest.mark.parametrize('order', [3, 4, 5])
def test_positions_are_the_clamped_bspline_of_the_samples(order, rng):
    t, p, q = _samples(rng)
    d = order - 1
    averages = [t[j:j + d].mean() for j in range(1, t.shape[0] - d)]
    tau = np.concatenate([[t[0]] * (d + 1), averages, [t[-1]] * (d + 1)])
    ref = BSpline(tau, p, d)
    seg = CumulativeSegment(t, p, q, order=order)
    x = np.linspace(t[0], t[-1], 400)
    pe, _ = seg.evaluate(x)
    v, _ = seg.velocity(x)
    assert np.max(np.abs(pe - ref(x))) < 1e-9
    assert np.max(np.abs(v - ref(x, nu=1))) < 1e-8


@pytest.mark.parametrize('order', [3, 4, 5])
def test_approximates_misses_samples_but_keeps_ends_and_hull(order, rng):
    t, p, q = _samples(rng)
    seg = CumulativeSegment(t, p, q, order=order)
    pe, qe = seg.evaluate(t)
    assert np.max(np.abs(pe[[0, -1]] - p[[0, -1]])) < 1e-12
    assert so3.angle_between(qe[-1], q[-1]) < 1e-9
    assert np.max(np.linalg.norm(pe[1:-1] - p[1:-1], axis=1)) > 1e-2
    # Convex hull: each point of the curve is a convex combination of order samples, so it
    # stays inside the bounding box of those samples.
    x = np.linspace(t[0], t[-1], 600)
    px, _ = seg.evaluate(x)
    lo, hi = p.min(axis=0), p.max(axis=0)
    assert np.all(px >= lo - 1e-12) and np.all(px <= hi + 1e-12)
    # On SO(3): never further from the nearest sample than the widest step between samples.
    _, qx = seg.evaluate(x)
    near = np.min(so3.angle_between(qx[:, None], q[None]), axis=1)
    assert np.max(near) < np.max(so3.angle_between(q[:-1], q[1:]))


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
