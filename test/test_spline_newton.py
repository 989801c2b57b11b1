"""The ``spline`` build on rough motion: the compiled Newton, never the numpy reference."""

from __future__ import annotations

import inspect
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.methods.interpolating import InterpolatingSplineSegment
from pose_interp.core.methods.interpolating_reference import ReferenceSpline, solve_rotation

#: Poses (rad) and rates (rad, times the spacing) of the compiled Newton against the reference's.
POSE_TOL = 1e-12
RATE_TOL = 1e-10


def rough_axes(seed: int, n: int, scale: float = 0.05):
    """Random-walk rotation, ``scale`` rad normal per axis per 0.1 s step (the issue's case)."""
    gen = np.random.default_rng(seed)
    t = np.arange(n) * 0.1 + gen.uniform(-0.005, 0.005, n)
    steps = so3.exp(gen.normal(scale=scale, size=(n, 3)))
    q = np.empty((n, 4))
    q[0] = (0.0, 0.0, 0.0, 1.0)
    for i in range(1, n):
        q[i] = so3.compose(q[i - 1], steps[i])
    p = np.cumsum(gen.normal(scale=0.02, size=(n, 3)), axis=0)
    return t, p, so3.make_continuous(q)


def _agree(seg, ref, t):
    x = np.linspace(t[0], t[-1], 4000)
    pa, qa = seg.evaluate(x)
    pr, qr = ref.evaluate(x)
    assert np.max(np.abs(pa - pr)) < POSE_TOL
    assert np.max(so3.angle_between(qa, qr)) < POSE_TOL
    _, wa = seg.velocity(x)
    _, wr = ref.velocity(x)
    assert np.max(np.abs(wa - wr)) * 0.1 < RATE_TOL


@pytest.mark.parametrize('seed', [0, 1])
def test_slow_chord_is_finished_by_the_compiled_newton_as_the_reference(seed):
    # 0.087 rad a step: the chord contracts by about 0.13 a step, Newton takes over.
    t, p, q = rough_axes(seed, 600)
    seg = InterpolatingSplineSegment(t, p, q)
    assert seg.newton_solves == 1  # the case this test is about happened
    _agree(seg, ReferenceSpline(t, p, q), t)


def test_stalled_chord_is_finished_by_the_compiled_newton_as_the_reference():
    # 0.35 rad a step: a chord step grows (ratio above CHORD_MAX_RATIO) and is not taken.
    t, p, q = rough_axes(3, 300, scale=0.2)
    seg = InterpolatingSplineSegment(t, p, q)
    assert seg.newton_solves == 1
    _agree(seg, ReferenceSpline(t, p, q), t)


def test_newton_from_the_linear_start_matches_the_reference_solve():
    t, p, q = rough_axes(4, 400)
    seg = InterpolatingSplineSegment(t, p, q, _chord_steps=0)
    assert seg.newton_solves == 1
    n = t.shape[0]
    dr = np.empty((n + 1, 3))
    seg._state.read('dr', 0, dr)
    # The reference's Newton from the compiled solution stays there (to its step tolerance).
    again = solve_rotation(t, q, dr)
    assert np.max(np.abs(again - dr)) < POSE_TOL


def test_rough_build_runs_without_the_reference():
    # The reference cannot even be imported in this process: the build must not need it.
    code = textwrap.dedent("""
        import importlib.abc
        import sys

        class Refuse(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.endswith('interpolating_reference'):
                    raise ImportError('the numpy reference is off the user path: ' + name)
                return None

        sys.meta_path.insert(0, Refuse())
        import numpy as np
        from pose_interp.core import so3
        from pose_interp.core.spline import PoseSpline
        {generator}
        t, p, q = rough_axes(0, 3000)
        t_ns = (1_700_000_000_000_000_000 + np.round(t * 1e9)).astype(np.int64)
        spline = PoseSpline(t_ns, p, q, method='spline')
        solves = sum(r.seg.newton_solves for r in spline._runs if r.seg is not None)
        grown = PoseSpline(t_ns[:2000], p[:2000], q[:2000], method='spline')
        for k in range(2000, 2100):
            grown.append(int(t_ns[k]), p[k], q[k])
        print(solves, 'interpolating_reference' in ' '.join(sys.modules))
    """).replace('{generator}', inspect.getsource(rough_axes))
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    solves, imported = run.stdout.split()
    assert int(solves) >= 1
    assert imported == 'False'


def test_appends_on_rough_motion_match_a_batch_build():
    t, p, q = rough_axes(5, 260)
    seg = InterpolatingSplineSegment(t[:30], p[:30], q[:30])
    for i in range(30, t.shape[0]):
        seg.append(float(t[i]), p[i], q[i])
    batch = InterpolatingSplineSegment(t, p, q)
    assert batch.newton_solves == 1
    x = np.linspace(t[0], t[-1], 3000)
    assert np.max(so3.angle_between(seg.evaluate(x)[1], batch.evaluate(x)[1])) < 1e-9


@pytest.mark.parametrize('n', [2, 3, 4, 5, 8, 23])
def test_newton_on_few_samples_matches_the_reference(n):
    # The band's edges (end rows of 4 blocks, a system smaller than the band) through Newton.
    t, p, q = rough_axes(n, n, scale=0.2)
    seg = InterpolatingSplineSegment(t, p, q, _chord_steps=0)
    assert seg.newton_solves == 1
    _agree(seg, ReferenceSpline(t, p, q), t)
