"""
Interpolating methods: ``kernel-cubic``, ``kernel-quartic``, ``shoemake``, ``se3``.

Sample hits, continuity by central differences across the samples, reproduction properties, the
uniform kernels of the issue.
"""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.methods.kernel import (
    KernelCubicSegment,
    KernelQuarticSegment,
    hermite_weights,
)
from pose_interp.core.methods.se3 import SE3Segment
from pose_interp.core.methods.shoemake import ShoemakeSegment

INTERPOLATING = (ShoemakeSegment, KernelCubicSegment, KernelQuarticSegment, SE3Segment)


def _keys(x):
    x = np.abs(x)
    a = -0.5
    return np.where(x <= 1, (a + 2) * x ** 3 - (a + 3) * x ** 2 + 1,
                    np.where(x < 2, a * x ** 3 - 5 * a * x ** 2 + 8 * a * x - 4 * a, 0.0))


def _quartic(x):
    # The C2 kernel with support 4.
    x = np.abs(x)
    return np.where(x <= 1, 1 - 3 * x ** 2 + 2.5 * x ** 3 - 0.5 * x ** 4,
                    np.where(x < 2, 4 - 10 * x + 9 * x ** 2 - 3.5 * x ** 3 + 0.5 * x ** 4, 0.0))


def _samples(rng, n=30, jitter=(0.03, 0.3)):
    t = np.cumsum(rng.uniform(*jitter, n))
    p = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    q = so3.make_continuous(so3.exp(np.cumsum(rng.normal(scale=0.2, size=(n, 3)), axis=0)))
    return t, p, q


@pytest.mark.parametrize('quartic, kernel', [(False, _keys), (True, _quartic)])
def test_uniform_stamps_give_the_classical_kernels(quartic, kernel):
    t = np.arange(12.0)
    x = np.linspace(5.0, 6.0, 41)[:-1]
    i, w = hermite_weights(t, x, quartic)
    expected = np.stack([kernel(x - (i + c - 1)) for c in range(4)], axis=1)
    assert np.max(np.abs(w[0] - expected)) < 1e-12


@pytest.mark.parametrize('cls', INTERPOLATING)
def test_hits_every_sample(cls, rng):
    t, p, q = _samples(rng)
    pe, qe = cls(t, p, q).evaluate(t)
    assert np.max(np.abs(pe - p)) < 1e-9
    assert np.max(so3.angle_between(qe, q)) < 1e-9


def _jumps(seg, t, what, e):
    a_plus = getattr(seg, what)(t + e)
    a_minus = getattr(seg, what)(t - e)
    return [float(np.max(np.abs(a_plus[k] - a_minus[k]))) for k in (0, 1)]


@pytest.mark.parametrize('cls', INTERPOLATING)
def test_velocity_is_continuous_across_samples(cls, rng):
    t, p, q = _samples(rng)
    seg = cls(t, p, q)
    inner = t[1:-1]
    coarse = _jumps(seg, inner, 'velocity', 1e-5)
    fine = _jumps(seg, inner, 'velocity', 1e-7)
    # A jump that shrinks with the step is the acceleration's, not a discontinuity.
    for c, f in zip(coarse, fine):
        assert f < 0.05 * c + 1e-9


def test_quartic_acceleration_is_continuous_and_cubic_is_not(rng):
    t, p, q = _samples(rng)
    inner = t[1:-1]
    quartic = KernelQuarticSegment(t, p, q)
    coarse = _jumps(quartic, inner, 'acceleration', 1e-5)
    fine = _jumps(quartic, inner, 'acceleration', 1e-7)
    for c, f in zip(coarse, fine):
        assert f < 0.05 * c + 1e-7
    cubic = KernelCubicSegment(t, p, q)
    fine_cubic = _jumps(cubic, inner, 'acceleration', 1e-7)
    assert min(fine_cubic) > 1e-2


@pytest.mark.parametrize('cls', INTERPOLATING)
def test_constant_angular_velocity_is_reproduced(cls, rng):
    t, p, _ = _samples(rng)
    omega = np.array([0.4, -0.7, 1.1])
    q = so3.make_continuous(so3.exp(t[:, None] * omega))
    seg = cls(t, p, q)
    x = np.linspace(t[0], t[-1], 400)
    _, qe = seg.evaluate(x)
    _, w = seg.velocity(x)
    assert np.max(so3.angle_between(qe, so3.exp(x[:, None] * omega))) < 1e-9
    assert np.max(np.abs(w - omega)) < 1e-9


@pytest.mark.parametrize('cls, degree', [(ShoemakeSegment, 2), (KernelCubicSegment, 2),
                                         (KernelQuarticSegment, 1)])
def test_polynomial_reproduction_on_jittered_stamps(cls, degree, rng):
    t, _, q = _samples(rng)
    x = np.linspace(t[0], t[-1], 300)

    def poly(s):
        return np.stack([s ** degree, 2 * s - 1, np.ones_like(s)], axis=1)
    pe, _ = cls(t, poly(t), q).evaluate(x)
    assert np.max(np.abs(pe - poly(x))) < 1e-9
    if degree == 1:
        # The quartic kernel reproduces straight lines only, not parabolas.
        pq, _ = cls(t, np.stack([t ** 2] * 3, axis=1), q).evaluate(x)
        assert np.max(np.abs(pq[:, 0] - x ** 2)) > 1e-4


def test_non_uniform_tangents_follow_a_dropout_better_than_index_ones():
    # A smooth turn sampled with one long bracket: the time-based tangents keep the curve
    # near the truth; the uniform-index Keys kernel (the same weights on the sample number)
    # overshoots there.
    t = np.concatenate([np.arange(0.0, 1.0, 0.1), [2.0], np.arange(2.1, 3.0, 0.1)])
    omega = np.array([0.0, 0.0, 1.5])
    q = so3.exp(np.sin(t)[:, None] * omega)
    p = np.stack([np.sin(t), np.cos(t), t], axis=1)
    x = np.linspace(1.0, 2.0, 101)
    pe, qe = KernelCubicSegment(t, p, q).evaluate(x)
    err_time = np.max(np.linalg.norm(pe - np.stack([np.sin(x), np.cos(x), x], 1), axis=1))
    idx = np.arange(t.shape[0], dtype=float)
    x_idx = np.interp(x, t, idx)
    pu, _ = KernelCubicSegment(idx, p, q).evaluate(x_idx)
    err_index = np.max(np.linalg.norm(pu - np.stack([np.sin(x), np.cos(x), x], 1), axis=1))
    assert err_time < 0.5 * err_index


@pytest.mark.parametrize('cls', [KernelCubicSegment, KernelQuarticSegment])
@pytest.mark.parametrize('n', [2, 3, 4, 30])
def test_scalar_fast_path_equals_the_vector_path(cls, n, rng):
    t, p, q = _samples(rng, n)
    seg = cls(t, p, q)
    x = np.concatenate([t, rng.uniform(t[0], t[-1], 100)])
    pv, qv = seg.evaluate(x)
    for k, xk in enumerate(x):
        p1, q1 = seg.evaluate_one(float(xk))
        assert np.max(np.abs(np.array(p1) - pv[k])) < 1e-12
        assert np.max(np.abs(np.array(q1) - qv[k])) < 1e-12


def test_shoemake_jacobian_slopes_series_meet_closed_forms_and_match_differences(rng):
    from pose_interp.core.methods.shoemake import _SERIES_BELOW_RAD, _coefficients, _jacobians
    below = _coefficients(np.array([_SERIES_BELOW_RAD * (1 - 1e-9)]))
    above = _coefficients(np.array([_SERIES_BELOW_RAD * (1 + 1e-9)]))
    for lo, hi in zip(below, above):
        assert abs(lo[0] - hi[0]) < 1e-11
    for scale in (1e-3, 0.05, 0.5, 2.5):
        phi = rng.normal(size=(20, 3))
        phi *= scale / np.linalg.norm(phi, axis=1, keepdims=True)
        phi_dot = rng.normal(size=(20, 3))
        jr, jr_inv, jr_dot, jr_inv_dot = _jacobians(phi, phi_dot)
        assert np.allclose(jr @ jr_inv, np.eye(3), atol=1e-12)
        h = 1e-6
        plus = _jacobians(phi + h * phi_dot)
        minus = _jacobians(phi - h * phi_dot)
        assert np.max(np.abs((plus[0] - minus[0]) / (2 * h) - jr_dot)) < 1e-7
        assert np.max(np.abs((plus[1] - minus[1]) / (2 * h) - jr_inv_dot)) < 1e-7
