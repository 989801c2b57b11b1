"""
Properties every method of the METHODS set shares.

Derivatives against finite differences, append and trim, tiny runs, option validation, and the
same results through ``PoseSpline``.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.errors import ConfigError, NonMonotonicTimeError
from pose_interp.core.methods import segment_class
from pose_interp.core.spline import PoseSpline

METHODS = ('shoemake', 'cumulative', 'kernel-cubic', 'kernel-quartic', 'smoothing', 'se3')
# Methods whose append rebuilds exactly what a batch build gives (smoothing re-fits a window).
EXACT_APPEND = ('shoemake', 'cumulative', 'kernel-cubic', 'kernel-quartic', 'se3')
FD_STEP_S = 1e-6


def _samples(rng, n=40):
    t = np.cumsum(rng.uniform(0.05, 0.25, n))
    p = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    q = so3.make_continuous(so3.exp(np.cumsum(rng.normal(scale=0.15, size=(n, 3)), axis=0)))
    return t, p, q


def _inner_times(t, rng, m=200):
    # Away from the samples: several methods are only C1 there.
    x = rng.uniform(t[0], t[-1], m)
    near = np.min(np.abs(x[:, None] - t[None, :]), axis=1) < 1e-4
    return np.sort(x[~near])


def _body_rate_fd(seg, x, h=FD_STEP_S):
    _, q0 = seg.evaluate(x)
    _, qp = seg.evaluate(x + h)
    _, qm = seg.evaluate(x - h)
    return (so3.log(so3.between(q0, qp)) - so3.log(so3.between(q0, qm))) / (2 * h)


@pytest.mark.parametrize('method', METHODS)
def test_velocity_matches_finite_differences(method, rng):
    t, p, q = _samples(rng)
    seg = segment_class(method)(t, p, q)
    x = _inner_times(t, rng)
    v, w = seg.velocity(x)
    p_plus, _ = seg.evaluate(x + FD_STEP_S)
    p_minus, _ = seg.evaluate(x - FD_STEP_S)
    v_fd = (p_plus - p_minus) / (2 * FD_STEP_S)
    w_fd = _body_rate_fd(seg, x)
    assert np.max(np.abs(v - v_fd)) < 1e-6 * (1 + np.max(np.abs(v)))
    assert np.max(np.abs(w - w_fd)) < 1e-6 * (1 + np.max(np.abs(w)))


@pytest.mark.parametrize('method', METHODS)
def test_acceleration_matches_finite_differences(method, rng):
    t, p, q = _samples(rng)
    seg = segment_class(method)(t, p, q)
    x = _inner_times(t, rng)
    a, alpha = seg.acceleration(x)
    v_plus, w_plus = seg.velocity(x + FD_STEP_S)
    v_minus, w_minus = seg.velocity(x - FD_STEP_S)
    a_fd = (v_plus - v_minus) / (2 * FD_STEP_S)
    alpha_fd = (w_plus - w_minus) / (2 * FD_STEP_S)
    assert np.max(np.abs(a - a_fd)) < 1e-5 * (1 + np.max(np.abs(a)))
    assert np.max(np.abs(alpha - alpha_fd)) < 1e-4 * (1 + np.max(np.abs(alpha)))


@pytest.mark.parametrize('method', EXACT_APPEND)
def test_append_equals_batch_and_trim_keeps_the_rest(method, rng):
    t, p, q = _samples(rng)
    cls = segment_class(method)
    batch = cls(t, p, q)
    grown = cls(t[:1], p[:1], q[:1])
    for k in range(1, t.shape[0]):
        grown.append(t[k], p[k], q[k])
    x = np.linspace(t[0], t[-1], 500)
    pb, qb = batch.evaluate(x)
    pg, qg = grown.evaluate(x)
    assert np.max(np.abs(pb - pg)) < 1e-9
    assert np.max(so3.angle_between(qb, qg)) < 1e-9
    cut = t[25]
    grown.trim(cut)
    assert grown.t_s.shape[0] < t.shape[0]
    later = x[x >= cut]
    pt, qt = grown.evaluate(later)
    pl, ql = batch.evaluate(later)
    assert np.max(np.abs(pt - pl)) < 1e-9
    assert np.max(so3.angle_between(qt, ql)) < 1e-9


@pytest.mark.parametrize('method', METHODS)
def test_append_refuses_an_older_stamp(method, rng):
    t, p, q = _samples(rng, 12)
    seg = segment_class(method)(t, p, q)
    with pytest.raises(NonMonotonicTimeError, match=repr(float(t[-1]))):
        seg.append(float(t[-1]), p[-1], q[-1])


@pytest.mark.parametrize('method', METHODS)
def test_one_and_two_samples(method):
    cls = segment_class(method)
    q0 = so3.exp(np.array([0.1, -0.2, 0.3]))
    one = cls(np.array([1.0]), np.array([[1.0, 2.0, 3.0]]), q0[None])
    p, q = one.evaluate(np.array([1.0]))
    assert np.allclose(p, [[1.0, 2.0, 3.0]]) and so3.angle_between(q[0], q0) < 1e-12
    v, w = one.velocity(np.array([1.0]))
    assert np.max(np.abs(v)) < 1e-12 and np.max(np.abs(w)) < 1e-12
    q1 = so3.compose(q0, so3.exp(np.array([0.0, 0.0, 0.4])))
    two = cls(np.array([0.0, 2.0]), np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]),
              np.stack([q0, q1]))
    p, q = two.evaluate(np.array([0.0, 1.0, 2.0]))
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(q))
    if cls.interpolating:
        # Two samples: slerp, and lerp for the split methods (se3 follows the screw instead).
        assert so3.angle_between(q[1], so3.slerp(q0, q1, 0.5)) < 1e-12
        if method != 'se3':
            assert np.allclose(p[1], [1.0, 0.0, 0.0], atol=1e-12)
        else:
            assert abs(p[1][0] - 1.0) < 1e-12 and np.linalg.norm(p[1][1:]) > 1e-3


@pytest.mark.parametrize('method, options, named', [
    ('shoemake', {'order': 4}, 'order'),
    ('kernel-cubic', {'tension': 0.5}, 'tension'),
    ('kernel-quartic', {'order': 4}, 'order'),
    ('cumulative', {'order': 6}, 'order=6'),
    ('cumulative', {'order': 2}, 'order=2'),
    ('cumulative', {'order': 4.0}, 'order=4.0'),
    ('cumulative', {'order': True}, 'order=True'),
    ('cumulative', {'knots': 3}, 'knots'),
    ('smoothing', {'knot_spacing_r_s': -0.1}, 'knot_spacing_r_s=-0.1'),
    ('smoothing', {'knot_spacing_p_s': 0.0}, 'knot_spacing_p_s=0.0'),
    ('smoothing', {'knot_spacing_p_s': 'fast'}, "knot_spacing_p_s='fast'"),
    ('smoothing', {'knot_spacing_p_s': float('nan')}, 'knot_spacing_p_s=nan'),
    ('smoothing', {'order': 4}, 'order'),
    ('se3', {'basis': 'quintic'}, "basis='quintic'"),
    ('se3', {'order': 4}, 'order'),
])
def test_bad_options_raise_config_error_naming_them(method, options, named, rng):
    t, p, q = _samples(rng, 10)
    with pytest.raises(ConfigError, match=named.replace('.', r'\.').replace('(', r'\(')):
        segment_class(method)(t, p, q, **options)
    with pytest.raises(ConfigError):
        PoseSpline((t * 1e9).astype(np.int64), p, q, method=method, **options)


@pytest.mark.parametrize('method', METHODS)
def test_through_pose_spline_matches_the_segment(method, rng):
    t, p, q = _samples(rng)
    t_ns = (1_700_000_000 * 10**9 + np.round(t * 1e9)).astype(np.int64)
    spline = PoseSpline(t_ns, p, q, method=method, max_gap_s=1.0)
    seg = segment_class(method)((t_ns - t_ns[0]) / 1e9, p, q)
    x_ns = np.linspace(t_ns[0], t_ns[-1], 300).astype(np.int64)
    ps, qs = spline.evaluate(x_ns)
    pg, qg = seg.evaluate((x_ns - t_ns[0]) / 1e9)
    assert np.max(np.abs(ps - pg)) < 1e-9
    assert np.max(so3.angle_between(qs, qg)) < 1e-9
    v, w = spline.velocity(x_ns, frame='child')
    vg, wg = seg.velocity((x_ns - t_ns[0]) / 1e9)
    assert np.max(np.abs(w - wg)) < 1e-9
    if segment_class(method).interpolating:
        p_hit, q_hit = spline.evaluate(t_ns)
        assert np.max(np.abs(p_hit - p)) < 1e-9
        assert np.max(so3.angle_between(q_hit, q)) < 1e-9


@settings(max_examples=40, deadline=None)
@given(
    spacing=st.lists(st.floats(1e-3, 2.0), min_size=1, max_size=12),
    steps=st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1),
                             st.floats(0.0, 3.1)), min_size=13, max_size=13),
    method=st.sampled_from(('shoemake', 'kernel-cubic', 'kernel-quartic', 'se3')),
)
def test_interpolating_methods_hit_uneven_samples_and_big_turns(spacing, steps, method):
    n = len(spacing) + 1
    t = np.concatenate([[0.0], np.cumsum(spacing)])
    rotvec = []
    for x, y, z, angle in steps[:n]:
        axis = np.array([x, y, z]) + np.array([0.0, 0.0, 1e-3])
        rotvec.append(axis / np.linalg.norm(axis) * angle)
    # Each step turns by up to 3.1 rad: the increments log(q_k-1^-1 q_k) stay below pi.
    q = np.empty((n, 4))
    q[0] = so3.exp(np.zeros(3))
    for k in range(1, n):
        q[k] = so3.compose(q[k - 1], so3.exp(rotvec[k]))
    q = so3.make_continuous(q)
    p = np.cumsum(np.array([s[:3] for s in steps[:n]]), axis=0)
    seg = segment_class(method)(t, p, q)
    pe, qe = seg.evaluate(t)
    assert np.max(np.abs(pe - p)) < 1e-9 * (1 + np.max(np.abs(p)))
    assert np.max(so3.angle_between(qe, q)) < 1e-9
    x = np.linspace(t[0], t[-1], 50)
    for arr in (*seg.evaluate(x), *seg.velocity(x), *seg.acceleration(x)):
        assert np.all(np.isfinite(arr))
