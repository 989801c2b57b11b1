"""
Property-based fuzzing of the core API (issue 9).

Whatever arrays a caller passes, only the project's errors (``PoseInterpError``) escape, and a
refused call leaves the object as it was: a ``PoseSpline`` whose ``append`` was refused holds
the same samples and evaluates to the same poses as before.
"""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import numpy as np

from pose_interp.core.averaging import METHODS as AVERAGE_METHODS
from pose_interp.core.averaging import average_poses
from pose_interp.core.errors import PoseInterpError
from pose_interp.core.methods import METHODS
from pose_interp.core.spline import PoseSpline

FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
# Methods cheap enough to build many times (smoothing's cross-validation is slow: fewer runs).
SPLINE_METHODS = tuple(sorted(METHODS))

# Floats a caller may really pass: ordinary, huge, tiny, zero, NaN and infinities.
REAL = st.one_of(st.floats(-10.0, 10.0), st.sampled_from(
    [0.0, -0.0, 1e-300, 1e300, -1e300, float('nan'), float('inf'), -float('inf'), 1.0]))
STAMP = st.one_of(st.integers(-2**63, 2**63 - 1), st.integers(0, 10**10))


@st.composite
def samples(draw, min_n=0, max_n=12):
    n = draw(st.integers(min_n, max_n))
    sorted_stamps = draw(st.booleans())
    t = draw(st.lists(STAMP, min_size=n, max_size=n))
    if sorted_stamps:
        t = sorted(t)
    p = draw(st.lists(st.lists(REAL, min_size=3, max_size=3), min_size=n, max_size=n))
    q = draw(st.lists(st.lists(REAL, min_size=4, max_size=4), min_size=n, max_size=n))
    # Sometimes a wrong shape.
    shape = draw(st.sampled_from(['ok', 'ok', 'ok', 'p2', 'q3', 'short']))
    p = np.array(p, dtype=np.float64).reshape(n, 3)
    q = np.array(q, dtype=np.float64).reshape(n, 4)
    if shape == 'p2':
        p = p[:, :2]
    elif shape == 'q3':
        q = q[:, :3]
    elif shape == 'short' and n:
        p = p[:-1]
    return np.array(t, dtype=np.int64), p, q


@st.composite
def good_samples(draw, min_n=2, max_n=10):
    n = draw(st.integers(min_n, max_n))
    steps = draw(st.lists(st.integers(1_000_000, 100_000_000), min_size=n, max_size=n))
    t = 1_700_000_000_000_000_000 + np.cumsum(steps).astype(np.int64)
    p = np.array(draw(st.lists(st.lists(st.floats(-5, 5), min_size=3, max_size=3),
                               min_size=n, max_size=n)))
    angles = np.array(draw(st.lists(st.floats(-3, 3), min_size=n, max_size=n)))
    q = np.c_[np.sin(angles / 2), np.zeros(n), np.zeros(n), np.cos(angles / 2)]
    return t, p.reshape(n, 3), q


def _state(spline: PoseSpline, probe):
    p, q = spline.evaluate(probe) if len(spline) else (np.zeros((0, 3)), np.zeros((0, 4)))
    return (spline.t_ns.copy(), spline.p_xyz.copy(), spline.q_xyzw.copy(), spline.runs_ns,
            p, q)


def _same(a, b) -> bool:
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))


@FUZZ
@given(data=samples(), method=st.sampled_from(SPLINE_METHODS))
def test_pose_spline_build_raises_only_project_errors(data, method):
    t, p, q = data
    try:
        spline = PoseSpline(t, p, q, method=method)
    except PoseInterpError:
        return
    # Built: it evaluates (or refuses) inside the hierarchy too.
    try:
        spline.evaluate(t[:3])
    except PoseInterpError:
        pass


@FUZZ
@given(base=good_samples(), extra=samples(min_n=1, max_n=3),
       method=st.sampled_from(SPLINE_METHODS))
def test_refused_append_leaves_the_spline_unchanged(base, extra, method):
    t, p, q = base
    spline = PoseSpline(t, p, q, method=method)
    probe = np.linspace(t[0], t[-1], 7).astype(np.int64)
    before = _state(spline, probe)
    try:
        spline.append(*extra)
    except PoseInterpError:
        assert _same(before, _state(spline, probe))


@FUZZ
@given(data=samples(min_n=0, max_n=10), method=st.sampled_from(AVERAGE_METHODS),
       weights=st.one_of(st.none(), st.lists(REAL, min_size=0, max_size=10)),
       with_stamps=st.booleans())
def test_average_poses_raises_only_project_errors(data, method, weights, with_stamps):
    t, p, q = data
    try:
        avg = average_poses(t if with_stamps else None, p, q, method=method, weights=weights)
    except PoseInterpError:
        return
    assert np.all(np.isfinite(avg.p_xyz)) and np.all(np.isfinite(avg.q_xyzw))
