"""The default ``spline`` method: interpolation, scipy parity, continuity, derivatives, gates."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from pose_interp.core import so3
from pose_interp.core.methods.interpolating import InterpolatingSplineSegment
from pose_interp.core.methods.interpolating_reference import basis_one, cumulative_basis
from pose_interp.core.methods.linear import LinearSegment
from pose_interp.core.spline import PoseSpline


def _run(rng, n, rot_scale=0.3):
    t = np.cumsum(rng.uniform(0.05, 0.15, n))
    p = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)
    q = so3.make_continuous(so3.exp(np.cumsum(rng.normal(scale=rot_scale, size=(n, 3)), axis=0)))
    return t, p, q


def test_cumulative_basis_is_a_partition_of_unity_and_clamped(rng):
    t = np.cumsum(rng.uniform(0.05, 0.2, 12))
    b = cumulative_basis(t, 0, 11)
    u = np.linspace(0.0, 1.0, 7)
    powers = np.vander(u, 4, increasing=True)
    values = np.einsum('ikj,uj->iuk', b, powers)       # (interval, u, k)
    assert np.all(values > -1e-12) and np.all(values < 1.0 + 1e-12)
    # Cumulative functions are non-increasing in k and continuous across knots.
    assert np.all(np.diff(values, axis=2) <= 1e-12)
    end = values[:-1, -1, :]
    start = values[1:, 0, :]
    np.testing.assert_allclose(end[:, 1:], start[:, :2], atol=1e-12)
    np.testing.assert_allclose(values[0, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(values[-1, -1], 1.0, atol=1e-12)


@pytest.mark.parametrize('n', [2, 3, 4, 5, 7, 12])
def test_closed_form_basis_of_one_interval_matches_the_recursion(rng, n):
    # The append path's closed form against Cox-de Boor, with clamped knots at both ends.
    t = np.cumsum(rng.uniform(0.01, 1.0, n))
    ref = cumulative_basis(t, 0, n - 1)
    for i in range(n - 1):
        kn = [float(t[min(max(j, 0), n - 1)]) for j in range(i - 2, i + 4)]
        np.testing.assert_allclose(np.array(basis_one(kn)), ref[i], rtol=0, atol=1e-12)


@pytest.mark.parametrize('n', [2, 3, 4, 5, 9, 60])
def test_hits_every_sample_and_matches_scipy_translation(rng, n):
    t, p, q = _run(rng, n)
    seg = InterpolatingSplineSegment(t, p, q)
    pk, qk = seg.evaluate(t)
    assert np.max(np.abs(pk - p)) < 1e-9
    assert np.max(so3.angle_between(qk, q)) < 1e-9
    x = np.linspace(t[0], t[-1], 500)
    ps, _ = seg.evaluate(x)
    if n >= 3:
        np.testing.assert_allclose(ps, CubicSpline(t, p, bc_type='not-a-knot')(x), atol=1e-9)
    else:
        lin = LinearSegment(t, p, q)
        pl, ql = lin.evaluate(x)
        np.testing.assert_allclose(ps, pl, atol=1e-12)
        assert np.max(so3.angle_between(seg.evaluate(x)[1], ql)) < 1e-12


def test_three_samples_rotate_about_one_axis_as_a_quadratic(rng):
    # About a fixed axis the SO(3) spline is the scalar not-a-knot spline of the angle.
    t = np.array([0.0, 0.13, 0.31])
    angle = np.array([0.1, 0.5, 0.7])
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    q = so3.exp(angle[:, None] * axis)
    seg = InterpolatingSplineSegment(t, np.zeros((3, 3)), q)
    x = np.linspace(0.0, 0.31, 50)
    expected = so3.exp(CubicSpline(t, angle)(x)[:, None] * axis)
    assert np.max(so3.angle_between(seg.evaluate(x)[1], expected)) < 1e-9


def _jump(fn, knots, eps):
    a_l, b_l = fn(knots - eps)
    a_r, b_r = fn(knots + eps)
    return np.max(np.abs(a_r - a_l)), np.max(np.abs(b_r - b_l))


@pytest.mark.parametrize('method', ['spline', 'linear'])
def test_continuity_across_knots(rng, method):
    t, p, q = _run(rng, 25)
    cls = InterpolatingSplineSegment if method == 'spline' else LinearSegment
    seg = cls(t, p, q)
    knots = t[1:-1]
    v6 = _jump(seg.velocity, knots, 1e-6)
    v8 = _jump(seg.velocity, knots, 1e-8)
    if method == 'linear':
        # C0 only: the velocity jump does not shrink with the probe distance.
        assert v8[0] > 0.5 * v6[0] > 1e-3
        return
    # C1: jumps shrink in proportion to the probe distance; C2 likewise for accelerations.
    assert v8[0] < 0.05 * v6[0] + 1e-9 and v8[1] < 0.05 * v6[1] + 1e-9
    a6 = _jump(seg.acceleration, knots, 1e-6)
    a8 = _jump(seg.acceleration, knots, 1e-8)
    assert a8[0] < 0.05 * a6[0] + 1e-7 and a8[1] < 0.05 * a6[1] + 1e-7
    # and the values themselves are continuous.
    p6 = _jump(seg.evaluate, knots, 1e-9)
    assert p6[0] < 1e-7 and p6[1] < 1e-7


def test_derivatives_match_central_differences(rng):
    t, p, q = _run(rng, 30)
    seg = InterpolatingSplineSegment(t, p, q)
    x = np.sort(rng.uniform(t[0] + 0.01, t[-1] - 0.01, 200))
    h = 1e-5
    v, w = seg.velocity(x)
    a, alpha = seg.acceleration(x)
    pp, qp = seg.evaluate(x + h)
    pm, qm = seg.evaluate(x - h)
    p0, _ = seg.evaluate(x)
    w_fd = so3.log(so3.between(qm, qp)) / (2 * h)   # body frame
    np.testing.assert_allclose(v, (pp - pm) / (2 * h), rtol=0, atol=1e-6 * np.max(np.abs(v)))
    np.testing.assert_allclose(w, w_fd, rtol=0, atol=1e-6 * np.max(np.abs(w)))
    np.testing.assert_allclose(a, (pp - 2 * p0 + pm) / h ** 2, rtol=0,
                               atol=1e-4 * np.max(np.abs(a)))
    _, wp = seg.velocity(x + h)
    _, wm = seg.velocity(x - h)
    np.testing.assert_allclose(alpha, (wp - wm) / (2 * h), rtol=0,
                               atol=1e-6 * np.max(np.abs(alpha)))


def test_append_window_matches_batch_on_fast_rotation(rng):
    t, p, q = _run(rng, 200, rot_scale=0.4)
    batch = InterpolatingSplineSegment(t, p, q)
    seg = InterpolatingSplineSegment(t[:2], p[:2], q[:2])
    for i in range(2, 200):
        seg.append(t[i], p[i], q[i])
    x = np.linspace(t[0], t[-1], 5000)
    pa, qa = seg.evaluate(x)
    pb, qb = batch.evaluate(x)
    assert np.max(np.abs(pa - pb)) < 1e-9
    assert np.max(so3.angle_between(qa, qb)) < 1e-9


def _decimated(shared_data):
    path = shared_data / 'euroc_v102' / 'V102_groundtruth.csv'
    rows = [line.split(',') for line in path.read_text().splitlines()
            if line and not line.startswith('#')]
    t = np.array([int(r[0]) for r in rows], dtype=np.int64)
    values = np.array([[float(x) for x in r[1:8]] for r in rows])
    return t, values[:, :3], so3.xyzw_from_wxyz(values[:, 3:7])


def test_accuracy_on_euroc_at_10_hz(shared_data):
    t, p, q = _decimated(shared_data)
    keep = np.zeros(t.shape[0], dtype=bool)
    keep[::20] = True
    last = np.flatnonzero(keep)[-1]
    held = ~keep
    held[last:] = False
    tk, pk, qk = t[keep], p[keep], q[keep]
    errors = {}
    for method in ('linear', 'spline'):
        s = PoseSpline(tk, pk, qk, method=method)
        pe, qe, status = s.evaluate_with_status(t[held])
        ok = status == 0
        errors[method] = (np.sqrt(np.mean(np.sum((pe[ok] - p[held][ok]) ** 2, axis=1))),
                          np.sqrt(np.mean(so3.angle_between(qe[ok], q[held][ok]) ** 2)))
        if method == 'spline':
            pk2, qk2 = s.evaluate(tk)
            assert np.max(np.abs(pk2 - pk)) < 1e-9
            assert np.max(so3.angle_between(qk2, qk)) < 1e-9
    ts = (tk - tk[0]) / 1e9
    xs = (t[held][ok] - tk[0]) / 1e9
    ref_p = CubicSpline(ts, pk)(xs)
    ref_q = RotationSpline(ts, Rotation.from_quat(qk))(xs).as_quat()
    scipy_err = (np.sqrt(np.mean(np.sum((ref_p - p[held][ok]) ** 2, axis=1))),
                 np.sqrt(np.mean(so3.angle_between(ref_q, q[held][ok]) ** 2)))
    assert errors['spline'][0] <= 0.6 * errors['linear'][0]
    assert errors['spline'][1] <= errors['linear'][1]
    assert errors['spline'][0] <= 1.1 * scipy_err[0]
    assert errors['spline'][1] <= 1.1 * scipy_err[1]


def test_scalar_path_after_appends_matches_array_path(rng):
    # Appends defer the packed tables; the scalar path must compute its interval itself.
    t, p, q = _run(rng, 60)
    seg = InterpolatingSplineSegment(t[:30], p[:30], q[:30])
    for i in range(30, 60):
        seg.append(t[i], p[i], q[i])
        for x in (0.5 * (t[i - 1] + t[i]), 0.3 * t[i - 12] + 0.7 * t[i - 11]):
            p1, q1 = seg.evaluate_one(x)
            p2, q2 = seg.evaluate(np.array([x]))
            np.testing.assert_allclose(p1, p2[0], atol=1e-12)
            assert so3.angle_between(np.array(q1), q2[0]) < 1e-12


def test_batch_chord_steps_reach_the_gauss_newton_solution(rng):
    t, p, q = _run(rng, 300, rot_scale=0.05)
    fast = InterpolatingSplineSegment(t, p, q)
    # No chord step allowed: the build hands the rotation to the compiled Newton at once.
    exact = InterpolatingSplineSegment(t, p, q, _chord_steps=0)
    x = np.linspace(t[0], t[-1], 3000)
    assert np.max(so3.angle_between(fast.evaluate(x)[1], exact.evaluate(x)[1])) < 1e-10


def test_append_window_that_diverges_falls_back_to_the_batch_solve():
    # Random-walk rotations of up to 1.3 rad between samples throw the window iteration out of
    # its basin at one append (measured); the append then re-solves the run like a batch.
    gen = np.random.default_rng(3)
    n = 400
    t = np.cumsum(gen.uniform(0.05, 0.15, n))
    p = np.cumsum(gen.normal(scale=0.1, size=(n, 3)), axis=0)
    q = so3.make_continuous(so3.exp(np.cumsum(gen.normal(scale=0.4, size=(n, 3)), axis=0)))
    seg = InterpolatingSplineSegment(t[:30], p[:30], q[:30])
    for i in range(30, n):
        seg.append(t[i], p[i], q[i])
    assert seg.batch_resolves  # the case this test is about happened
    batch = InterpolatingSplineSegment(t, p, q)
    x = np.linspace(t[0], t[-1], 5000)
    pa, qa = seg.evaluate(x)
    pb, qb = batch.evaluate(x)
    assert np.max(np.abs(pa - pb)) < 1e-9
    assert np.max(so3.angle_between(qa, qb)) < 1e-9
