"""
Numerical bounds of the methods (issue 9), measured, not assumed.

- ``smoothing`` reproduces a straight line (and a constant-rate rotation) to rounding, on any
  knots, from two samples 100 ns apart up to long runs, in a batch fit and by appends.
- ``cumulative``'s end conditions: the documented bound on its end velocity and lag.
- ``spline``: the true bound of its knot defect (the value jump at interior samples).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pose_interp.core import so3
from pose_interp.core.methods.cumulative import CUMULATIVE_ORDERS, CumulativeSegment
from pose_interp.core.spline import PoseSpline

LINE_TOLERANCE_M = 1e-9
RATE_TOLERANCE_RAD = 1e-9
#: The knot defect of ``spline`` measured below (rad): docs/trust.md states it.
SPLINE_KNOT_DEFECT_BOUND_RAD = 5e-11

EPOCH_NS = 1_700_000_000_000_000_000
P0 = np.array([1.0, 2.0, 3.0])
VELOCITY = np.array([3.0, -1.0, 0.5])
OMEGA = np.array([0.2, 0.1, -0.3])


def _line_case(kind: str, rng):
    if kind == 'two_100ns':
        return EPOCH_NS + np.array([0, 100])
    if kind == 'two_100ns_fast':
        return EPOCH_NS + np.array([0, 100])
    if kind == 'uniform_150':
        return EPOCH_NS + np.arange(150) * 10_000_000
    # Non-uniform stamps, 5 to 40 ms apart: no gap splits the run.
    return EPOCH_NS + np.cumsum(rng.integers(5_000_000, 40_000_000, 150))


@pytest.mark.parametrize('appends', [False, True])
@pytest.mark.parametrize('kind', ['two_100ns', 'two_100ns_fast', 'uniform_150', 'random_150'])
def test_smoothing_reproduces_a_line(kind, appends, rng):
    t_ns = _line_case(kind, rng)
    t_s = (t_ns - t_ns[0]) * 1e-9
    # 'fast': a 1 m step between the two samples (1e7 m/s), where damping did most harm.
    velocity = VELOCITY * (1e7 if kind.endswith('fast') else 1.0)
    p = P0 + t_s[:, None] * velocity
    q = Rotation.from_rotvec(t_s[:, None] * OMEGA).as_quat()
    if appends:
        spline = PoseSpline(t_ns[:1], p[:1], q[:1], method='smoothing')
        for k in range(1, t_ns.shape[0]):
            spline.append(t_ns[k:k + 1], p[k:k + 1], q[k:k + 1])
    else:
        spline = PoseSpline(t_ns, p, q, method='smoothing')
    # Integer stamps across the run (a float linspace of epoch stamps rounds past the end).
    x = t_ns[0] + (t_ns[-1] - t_ns[0]) * np.arange(301) // 300
    p_eval, q_eval = spline.evaluate(x)
    x_s = (x - t_ns[0]) * 1e-9
    miss_m = np.max(np.linalg.norm(p_eval - (P0 + x_s[:, None] * velocity), axis=1))
    assert miss_m < LINE_TOLERANCE_M * max(1.0, float(np.max(np.abs(p))))
    miss_rad = np.max(so3.angle_between(q_eval, Rotation.from_rotvec(x_s[:, None] * OMEGA)
                                        .as_quat()))
    assert miss_rad < RATE_TOLERANCE_RAD


def _cumulative_line(order: int, n: int = 100, dt: float = 0.01):
    t = np.arange(n) * dt
    p = t[:, None] * VELOCITY
    q = Rotation.from_rotvec(t[:, None] * OMEGA).as_quat()
    return t, CumulativeSegment(t, p, q, order=order)


@pytest.mark.parametrize('order', CUMULATIVE_ORDERS)
def test_cumulative_end_velocity_bound(order):
    # docs/trust.md: the ends continue the first and last interval with phantom controls, so on
    # uniform samples the end velocity is the true one (clamped ends gave 2d / (d + 1) times it).
    t, seg = _cumulative_line(order)
    v, omega = seg.velocity(np.array([t[0], t[len(t) // 2], t[-1]]))
    assert np.allclose(v, VELOCITY, rtol=1e-9)
    assert np.allclose(omega, OMEGA, rtol=1e-9)


@pytest.mark.parametrize('order', CUMULATIVE_ORDERS)
def test_cumulative_end_lag_bound(order):
    # A uniformly sampled straight line is reproduced everywhere, the ends included (the
    # clamped ends ran ahead and lagged by up to half a sample interval of travel).
    t, seg = _cumulative_line(order)
    x = np.linspace(t[0], t[-1], 2001)
    p, _ = seg.evaluate(x)
    err = np.linalg.norm(p - x[:, None] * VELOCITY, axis=1)
    assert np.max(err) < 1e-12


@pytest.mark.parametrize('step_rad', [0.003, 0.03, 0.1])
def test_spline_knot_defect_bound(step_rad):
    # The value jump at interior samples: left limit (the previous interval's end) against the
    # sample, on 100 seeded random runs per rotation step size (per-axis sigma of a random
    # walk); the figures are in docs/trust.md. The defect is the relative-row residual the
    # rotation solve leaves, largest in the chord regime (about 0.05 rad per interval).
    rng = np.random.default_rng(7)
    from pose_interp.core.methods.interpolating import InterpolatingSplineSegment

    worst = []
    for _ in range(100):
        n = int(rng.integers(4, 40))
        t = np.cumsum(rng.uniform(0.005, 0.1, n))
        t -= t[0]
        q = so3.make_continuous(Rotation.from_rotvec(
            np.cumsum(rng.normal(0.0, step_rad, (n, 3)), axis=0)).as_quat())
        seg = InterpolatingSplineSegment(t, rng.normal(size=(n, 3)), q)
        _, q_left = seg.evaluate(np.nextafter(t[1:-1], -np.inf))
        _, q_knot = seg.evaluate(t[1:-1])
        worst.append(float(np.max(so3.angle_between(q_left, q_knot))))
    assert max(worst) < SPLINE_KNOT_DEFECT_BOUND_RAD
