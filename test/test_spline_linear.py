"""The ``linear`` method against an independent tf2-style lerp + slerp written here."""

from __future__ import annotations

import math

import numpy as np

from pose_interp.core import so3
from pose_interp.core.methods.linear import LinearSegment
from pose_interp.core.spline import PoseSpline


def _tf2_reference(t_ns, p, q, stamp_ns):
    """What tf2 does: bracket, ratio in seconds, lerp, shortest-arc slerp (sine formula)."""
    i = int(np.searchsorted(t_ns, stamp_ns, side='right')) - 1
    i = min(max(i, 0), len(t_ns) - 2)
    ratio = (stamp_ns - int(t_ns[i])) * 1e-9 / ((int(t_ns[i + 1]) - int(t_ns[i])) * 1e-9)
    pos = p[i] + ratio * (p[i + 1] - p[i])
    q0, q1 = q[i], q[i + 1].copy()
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    theta = math.acos(min(1.0, dot))
    if theta < 1e-9:
        rot = q0 + ratio * (q1 - q0)
    else:
        rot = (math.sin((1 - ratio) * theta) * q0 + math.sin(ratio * theta) * q1) / math.sin(theta)
    return pos, rot / np.linalg.norm(rot)


def test_linear_matches_tf2_reference(rng):
    n = 40
    t = 1_600_000_000_000_000_000 + np.cumsum(rng.integers(5_000_000, 50_000_000, n))
    p = rng.normal(size=(n, 3))
    q = so3.exp(rng.normal(size=(n, 3)))
    q[rng.random(n) < 0.5] *= -1.0          # random signs: the shortest arc must be taken
    s = PoseSpline(t, p, q, method='linear')
    stamps = t[0] + np.sort(rng.integers(0, int(t[-1] - t[0]), 300))
    pos, rot = s.evaluate(stamps)
    for k, stamp in enumerate(stamps):
        ref_p, ref_q = _tf2_reference(t, p, q, int(stamp))
        np.testing.assert_allclose(pos[k], ref_p, atol=1e-9)
        assert so3.angle_between(rot[k], ref_q) < 1e-7
        one_p, one_q = s.evaluate(int(stamp))
        np.testing.assert_allclose(one_p, ref_p, atol=1e-9)
        assert so3.angle_between(one_q, ref_q) < 1e-7


def test_linear_velocity_is_piecewise_constant(rng):
    t = np.cumsum(rng.uniform(0.05, 0.2, 10))
    p = rng.normal(size=(10, 3))
    q = so3.make_continuous(so3.exp(rng.normal(size=(10, 3))))
    seg = LinearSegment(t, p, q)
    x = np.array([t[3], 0.5 * (t[3] + t[4]), t[4] - 1e-9])
    v, w = seg.velocity(x)
    h = t[4] - t[3]
    np.testing.assert_allclose(v, np.broadcast_to((p[4] - p[3]) / h, (3, 3)), atol=1e-12)
    np.testing.assert_allclose(w, np.broadcast_to(so3.log(so3.between(q[3], q[4])) / h, (3, 3)),
                               atol=1e-12)
    a, alpha = seg.acceleration(x)
    assert np.all(a == 0.0) and np.all(alpha == 0.0)


def _linear_run(rng, n):
    t = np.cumsum(rng.uniform(0.005, 0.02, n))
    p = np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0)
    q = so3.make_continuous(so3.exp(np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)))
    return t, p, q


def test_query_after_an_append_computes_only_the_new_bracket(rng, monkeypatch):
    t, p, q = _linear_run(rng, 1600)
    seg = LinearSegment(t[:1500], p[:1500], q[:1500])
    seg.evaluate(t[:3])
    rows = []
    real_log = so3.log

    def counting_log(x):
        rows.append(np.asarray(x).reshape(-1, 4).shape[0])
        return real_log(x)

    monkeypatch.setattr(so3, 'log', counting_log)
    for i in range(1500, 1600):
        seg.append(t[i], p[i], q[i])
        seg.evaluate(np.array([t[i] - 0.001]))
        if i % 10 == 0:
            seg.trim(t[i - 1400])
    # One relative rotation per append (rebuilding the tables took 1500 per query), bar the
    # compactions' rebuilds.
    assert sum(r == 1 for r in rows) >= 95
    assert len(rows) <= 100


def test_grown_tables_give_the_same_bits_as_a_fresh_build(rng):
    t, p, q = _linear_run(rng, 3000)
    seg = LinearSegment(t[:100], p[:100], q[:100])
    x = None
    for i in range(100, 3000):
        seg.append(t[i], p[i], q[i])
        if i % 7 == 0:
            seg.evaluate(np.array([t[i] - 0.001]))
        if i % 50 == 0:
            seg.trim(t[i - 500])
    held = seg.t_s
    k0 = int(np.searchsorted(t, held[0]))
    fresh = LinearSegment(t[k0:], p[k0:], q[k0:])
    x = np.sort(rng.uniform(held[0], held[-1], 2000))
    for a, b in zip(seg.evaluate(x) + seg.velocity(x), fresh.evaluate(x) + fresh.velocity(x)):
        np.testing.assert_array_equal(a, b)
