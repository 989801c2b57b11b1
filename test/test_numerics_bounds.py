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
    # Documented behaviour (docs/trust.md): with the samples as control points of a clamped
    # B-spline of degree d, the end velocity is 2d / (d + 1) times the true one on uniform
    # samples (1.5 for the default cubic), and the middle is exact.
    d = order - 1
    t, seg = _cumulative_line(order)
    v, omega = seg.velocity(np.array([t[0], t[len(t) // 2], t[-1]]))
    factor = 2.0 * d / (d + 1)
    assert np.allclose(v[[0, 2]], factor * VELOCITY, rtol=1e-9)
    assert np.allclose(v[1], VELOCITY, rtol=1e-9)
    assert np.allclose(omega[[0, 2]], factor * OMEGA, rtol=1e-9)


@pytest.mark.parametrize('order', CUMULATIVE_ORDERS)
def test_cumulative_end_lag_bound(order):
    # The position error on a straight line stays below 0.5 sample intervals of travel, and is
    # confined to the first and last 2 d intervals; elsewhere it is exact.
    d = order - 1
    dt = 0.01
    t, seg = _cumulative_line(order, dt=dt)
    x = np.linspace(t[0], t[-1], 2001)
    p, _ = seg.evaluate(x)
    err = np.linalg.norm(p - x[:, None] * VELOCITY, axis=1)
    travel = np.linalg.norm(VELOCITY) * dt
    assert np.max(err) < 0.5 * travel
    middle = (x > t[0] + 2 * d * dt) & (x < t[-1] - 2 * d * dt)
    assert np.max(err[middle]) < 1e-12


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


# ------------------------------------------------------------------ int64 stamp arithmetic

FAR_STAMPS = [-8 * 10**18, -(2**63), 2**63 - 1, 8 * 10**18]


@pytest.mark.parametrize('extrapolation', ['hold', 'linear'])
def test_far_stamps_are_out_of_range_not_extrapolated(extrapolation):
    from pose_interp.core.status import EXTRAPOLATED, OUT_OF_RANGE

    t_ns = EPOCH_NS + np.arange(20) * 100_000_000
    s = (t_ns - t_ns[0]) * 1e-9
    p = P0 + s[:, None] * VELOCITY
    q = Rotation.from_rotvec(s[:, None] * OMEGA).as_quat()
    spline = PoseSpline(t_ns, p, q, method='linear', extrapolation=extrapolation,
                        max_extrapolation_s=1.0)
    # -8e18 - 1.7e18 wraps int64 to a small distance: it came back EXTRAPOLATED, x = 4.37e9 m
    asked = np.array([*FAR_STAMPS, int(t_ns[-1]) + 500_000_000], dtype=np.int64)
    p_out, q_out, status = spline.evaluate_with_status(asked)
    assert status.tolist() == [OUT_OF_RANGE] * len(FAR_STAMPS) + [EXTRAPOLATED]
    assert np.all(np.isnan(p_out[:-1])) and np.all(np.isfinite(p_out[-1]))
    for stamp in FAR_STAMPS:
        p_one, _, code = spline.pose_at(stamp)
        assert code == OUT_OF_RANGE and all(np.isnan(p_one))
        assert spline.status(stamp) == OUT_OF_RANGE


def test_spans_that_would_wrap_are_refused():
    from pose_interp.core.errors import ConfigError, OutOfRangeError
    from pose_interp.core.time_offset import shift_stamps

    p = np.zeros((2, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    with pytest.raises(OutOfRangeError, match='-8000000000000000000 and 1700000000000000000'):
        PoseSpline(np.array([-8 * 10**18, EPOCH_NS]), p, q, method='linear')
    spline = PoseSpline(np.array([-8 * 10**18]), p[:1], q[:1], method='linear')
    with pytest.raises(OutOfRangeError, match='more than'):
        spline.append(EPOCH_NS, p[1], q[1])
    assert len(spline) == 1
    with pytest.raises(ConfigError, match='max_extrapolation_s must be at most'):
        PoseSpline(np.array([0, 1]), p, q, max_extrapolation_s=1e10)
    # a gap threshold beyond any span is no gap (1e300 s was an OverflowError traceback)
    wide = PoseSpline(np.array([0, 10**9]), p, q, max_gap_s=1e300, bridge_gap_s=1e300)
    assert wide.status(np.array([5 * 10**8])).tolist() == [0]
    # --time-offset 8e9 wrapped the stamps silently; 1e10 and up raised OverflowError
    for offset_s in (8e9, 1e10, -2e10, 1e300):
        with pytest.raises(ConfigError, match='int64 nanosecond range'):
            shift_stamps(np.array([EPOCH_NS, EPOCH_NS + 1]), offset_s)
    assert shift_stamps(np.array([EPOCH_NS]), -1.5).tolist() == [EPOCH_NS - 1_500_000_000]
