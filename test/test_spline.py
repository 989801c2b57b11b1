"""PoseSpline: validation, statuses, gaps, extrapolation, shapes, appends, trims, frames."""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.errors import (
    ConfigError,
    InvalidPositionError,
    InvalidQuaternionError,
    NonMonotonicTimeError,
    ShapeError,
)
from pose_interp.core.spline import GAP_ESTIMATE_SAMPLES, PoseSpline
from pose_interp.core.status import EXTRAPOLATED, IN_GAP, NO_DATA, OK, OUT_OF_RANGE

EPOCH_NS = 1_700_000_000_000_000_000
STEP_NS = 100_000_000


def _grid(first_ns, last_ns, count):
    """Integer stamps from first to last inclusive (float linspace loses ns at epoch times)."""
    first_ns, last_ns = int(first_ns), int(last_ns)
    return first_ns + (np.arange(count, dtype=np.int64) * (last_ns - first_ns)) // (count - 1)


def _samples(rng, n=60, gap_at=None, gap_ns=3_000_000_000, rot_scale=0.2):
    t = EPOCH_NS + np.cumsum(rng.integers(STEP_NS - 20_000_000, STEP_NS + 20_000_000, n))
    if gap_at is not None:
        t[gap_at:] += gap_ns
    p = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    q = so3.exp(np.cumsum(rng.normal(scale=rot_scale, size=(n, 3)), axis=0))
    return t.astype(np.int64), p, q


@pytest.mark.parametrize('method', ['linear', 'spline'])
def test_statuses_inside_gap_and_outside(rng, method):
    t, p, q = _samples(rng, gap_at=30)
    s = PoseSpline(t, p, q, method=method)
    assert len(s.runs_ns) == 2
    stamps = np.array([t[0] - 1, t[0], (t[3] + t[4]) // 2, (t[29] + t[30]) // 2, t[45],
                       t[-1], t[-1] + 1])
    status = s.status(stamps)
    assert status.tolist() == [OUT_OF_RANGE, OK, OK, IN_GAP, OK, OK, OUT_OF_RANGE]
    pos, rot = s.evaluate(stamps)
    bad = status != OK
    assert np.all(np.isnan(pos[bad])) and np.all(np.isnan(rot[bad]))
    assert np.all(np.isfinite(pos[~bad])) and np.all(np.isfinite(rot[~bad]))
    v, w = s.velocity(stamps)
    assert np.all(np.isnan(v[bad])) and np.all(np.isfinite(w[~bad]))


def test_empty_spline_is_no_data_and_fills_by_append(rng):
    s = PoseSpline(method='spline')
    assert s.n_samples == 0 and s.span_ns == 0
    assert s.status(123) == NO_DATA
    pos, rot = s.evaluate(np.array([1, 2], dtype=np.int64))
    assert pos.shape == (2, 3) and np.all(np.isnan(pos)) and np.all(np.isnan(rot))
    t, p, q = _samples(rng, n=5)
    for i in range(5):
        s.append(t[i], p[i], q[i])
    assert s.n_samples == 5 and s.status(int(t[2])) == OK
    assert s.origin_ns == int(t[0]) and s.span_ns == int(t[-1] - t[0])


def test_extrapolation_policies(rng):
    t, p, q = _samples(rng, n=20)
    dt_ns = 50_000_000
    after = np.array([t[-1] + dt_ns, t[-1] + 300_000_000], dtype=np.int64)
    none = PoseSpline(t, p, q, method='linear')
    assert none.status(after).tolist() == [OUT_OF_RANGE, OUT_OF_RANGE]
    hold = PoseSpline(t, p, q, method='linear', extrapolation='hold', max_extrapolation_s=0.1)
    assert hold.status(after).tolist() == [EXTRAPOLATED, OUT_OF_RANGE]
    pos, rot = hold.evaluate(int(after[0]))
    np.testing.assert_allclose(pos, p[-1])
    assert so3.angle_between(rot, q[-1]) < 1e-12
    v, w = hold.velocity(int(after[0]))
    np.testing.assert_array_equal(v, 0.0)
    lin = PoseSpline(t, p, q, method='linear', extrapolation='linear', max_extrapolation_s=0.1)
    pos, rot = lin.evaluate(int(after[0]))
    h = (t[-1] - t[-2]) / 1e9
    v_last = (p[-1] - p[-2]) / h
    np.testing.assert_allclose(pos, p[-1] + v_last * dt_ns / 1e9, atol=1e-12)
    w_body = so3.log(so3.between(q[-2], q[-1])) / h
    expected = so3.compose(q[-1], so3.exp(w_body * dt_ns / 1e9))
    assert so3.angle_between(rot, expected) < 1e-12
    before = lin.status(int(t[0]) - dt_ns)
    assert before == EXTRAPOLATED


def test_validation_errors_name_the_values(rng):
    t, p, q = _samples(rng, n=6)
    t_bad = t.copy()
    t_bad[3] = t_bad[2]
    with pytest.raises(NonMonotonicTimeError, match=rf't_ns\[3\] = {t_bad[3]}.*t_ns\[2\]'):
        PoseSpline(t_bad, p, q)
    p_bad = p.copy()
    p_bad[4, 1] = np.nan
    with pytest.raises(InvalidPositionError, match=r'p_xyz\[4\]'):
        PoseSpline(t, p_bad, q)
    q_bad = q.copy()
    q_bad[2] = 0.0
    with pytest.raises(InvalidQuaternionError, match=r'q_xyzw\[2\]'):
        PoseSpline(t, p, q_bad)
    with pytest.raises(ShapeError, match='integer nanoseconds'):
        PoseSpline(t.astype(float), p, q)
    with pytest.raises(ShapeError, match=r'\(6, 3\)'):
        PoseSpline(t, p[:, :2], q)
    with pytest.raises(ConfigError, match='known methods: linear, spline'):
        PoseSpline(t, p, q, method='cubic-magic')
    with pytest.raises(ConfigError, match='extrapolation'):
        PoseSpline(t, p, q, extrapolation='far')
    with pytest.raises(ConfigError, match='max_gap_s'):
        PoseSpline(t, p, q, max_gap_s=-1.0)
    s = PoseSpline(t, p, q, method='linear')
    with pytest.raises(NonMonotonicTimeError, match=rf'not later than t_ns\[5\] = {t[-1]}'):
        s.append(int(t[-1]), p[-1], q[-1])
    assert s.n_samples == 6
    with pytest.raises(InvalidQuaternionError, match=r'q_xyzw\[6\]'):
        s.append(int(t[-1]) + 1, p[-1], [0.0, 0.0, 0.0, 2.0])
    assert s.n_samples == 6


@pytest.mark.parametrize('method', ['linear', 'spline'])
def test_scalar_and_array_shapes(rng, method):
    t, p, q = _samples(rng, n=10)
    s = PoseSpline(t, p, q, method=method)
    stamp = int((t[4] + t[5]) // 2)
    pos, rot = s.evaluate(stamp)
    assert pos.shape == (3,) and rot.shape == (4,)
    pos_a, rot_a = s.evaluate(np.array([stamp]))
    assert pos_a.shape == (1, 3) and rot_a.shape == (1, 4)
    np.testing.assert_allclose(pos, pos_a[0], atol=1e-13)
    np.testing.assert_allclose(rot, rot_a[0], atol=1e-13)
    assert isinstance(s.status(stamp), int)
    assert s.status(np.array([stamp])).shape == (1,)
    for fn in (s.velocity, s.acceleration):
        lin, ang = fn(stamp)
        assert lin.shape == (3,) and ang.shape == (3,)
        lin, ang = fn(np.array([stamp, stamp]))
        assert lin.shape == (2, 3)
    # The scalar fast path agrees with the array path off the sample stamps, too.
    many = _grid(t[0], t[-1], 37)
    pos_a, rot_a = s.evaluate(many)
    for k, stamp in enumerate(many):
        pos, rot = s.evaluate(int(stamp))
        np.testing.assert_allclose(pos, pos_a[k], atol=1e-12)
        assert so3.angle_between(rot, rot_a[k]) < 1e-12


@pytest.mark.parametrize('method', ['linear', 'spline'])
def test_append_equals_batch(rng, method):
    t, p, q = _samples(rng, n=140, gap_at=100)
    # Give some quaternions the other sign: appends must make them continuous like the batch.
    q[::7] *= -1.0
    batch = PoseSpline(t, p, q, method=method)
    one = PoseSpline(method=method)
    for i in range(t.shape[0]):
        one.append(int(t[i]), p[i], q[i])
    chunks = PoseSpline(t[:30], p[:30], q[:30], method=method)
    chunks.append(t[30:33], p[30:33], q[30:33])
    chunks.append(t[33:], p[33:], q[33:])
    assert one.runs_ns == batch.runs_ns == chunks.runs_ns
    stamps = _grid(t[0], t[-1], 3001)
    pb, qb = batch.evaluate(stamps)
    ok = batch.status(stamps) == OK
    for other in (one, chunks):
        po, qo = other.evaluate(stamps)
        np.testing.assert_array_equal(other.status(stamps), batch.status(stamps))
        assert np.max(np.abs(po[ok] - pb[ok])) < 1e-9
        assert np.max(so3.angle_between(qo[ok], qb[ok])) < 1e-9
        vo, wo = other.velocity(stamps[ok])
        vb, wb = batch.velocity(stamps[ok])
        assert np.max(np.abs(wo - wb)) < 1e-6 * max(1.0, np.max(np.abs(wb)))


def test_default_gap_threshold_is_frozen_after_the_first_samples(rng):
    t, p, q = _samples(rng, n=GAP_ESTIMATE_SAMPLES + 40)
    head = t[:GAP_ESTIMATE_SAMPLES]
    expected_ns = round(10.0 * float(np.median(np.diff(head))))
    s = PoseSpline(t, p, q, method='linear')
    assert s.max_gap_s == pytest.approx(expected_ns / 1e9, abs=1e-9)
    # Later, sparser samples do not move it: a 2 s bracket is a gap.
    s.append(int(t[-1]) + 2_000_000_000, p[-1], q[-1])
    assert s.max_gap_s == pytest.approx(expected_ns / 1e9, abs=1e-9)
    assert len(s.runs_ns) == 2
    explicit = PoseSpline(t, p, q, method='linear', max_gap_s=5.0)
    explicit.append(int(t[-1]) + 2_000_000_000, p[-1], q[-1])
    assert len(explicit.runs_ns) == 1


@pytest.mark.parametrize('method', ['linear', 'spline'])
def test_trim_keeps_later_poses(rng, method):
    t, p, q = _samples(rng, n=120)
    full = PoseSpline(t, p, q, method=method)
    s = PoseSpline(t, p, q, method=method)
    cut = int(t[70]) + 5
    s.trim(cut)
    assert s.start_ns == int(t[70]) and s.n_samples == 50
    assert s.status(int(t[69])) == OUT_OF_RANGE
    stamps = _grid(t[70], t[-1], 501)
    p1, q1 = s.evaluate(stamps)
    p0, q0 = full.evaluate(stamps)
    assert np.max(np.abs(p1 - p0)) < 1e-12
    assert np.max(so3.angle_between(q1, q0)) < 1e-12
    # Appends after a trim still match a batch built over everything.
    t2, p2, q2 = _samples(rng, n=20)
    t2 = t2 - t2[0] + t[-1] + STEP_NS
    p2 += p[-1]
    q2 = so3.compose(q[-1], so3.between(q2[0], q2))
    for i in range(20):
        s.append(int(t2[i]), p2[i], q2[i])
    ref = PoseSpline(np.concatenate([t, t2]), np.concatenate([p, p2]),
                     np.concatenate([q, q2]), method=method)
    stamps = _grid(t[80], t2[-1], 501)
    pa, qa = s.evaluate(stamps)
    pr, qr = ref.evaluate(stamps)
    assert np.max(np.abs(pa - pr)) < 1e-9
    assert np.max(so3.angle_between(qa, qr)) < 1e-9


def test_antipodal_inputs_give_the_same_curve(rng):
    t, p, q = _samples(rng, n=30)
    flipped = q.copy()
    flipped[rng.random(30) < 0.5] *= -1.0
    a = PoseSpline(t, p, q)
    b = PoseSpline(t, p, flipped)
    stamps = _grid(t[0], t[-1], 400)
    assert np.max(so3.angle_between(a.evaluate(stamps)[1], b.evaluate(stamps)[1])) < 1e-12


@pytest.mark.parametrize('method', ['linear', 'spline'])
def test_near_pi_steps(rng, method):
    # Consecutive samples almost half a turn apart about changing axes.
    n = 12
    t = EPOCH_NS + np.arange(n, dtype=np.int64) * STEP_NS
    axes = rng.normal(size=(n, 3)) * 0.05 + np.array([0.0, 0.0, 1.0])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    steps = so3.exp(axes * (np.pi - 1e-3))
    q = np.empty((n, 4))
    q[0] = [0.0, 0.0, 0.0, 1.0]
    for i in range(1, n):
        q[i] = so3.compose(q[i - 1], steps[i])
    p = np.zeros((n, 3))
    s = PoseSpline(t, p, q, method=method)
    _, qk = s.evaluate(t)
    assert np.max(so3.angle_between(qk, q)) < 1e-9
    stamps = _grid(t[0], t[-1], 200)
    _, qs = s.evaluate(stamps)
    assert np.all(np.isfinite(qs))
    np.testing.assert_allclose(np.linalg.norm(qs, axis=1), 1.0, atol=1e-12)


def test_velocity_frames(rng):
    t, p, q = _samples(rng, n=30)
    s = PoseSpline(t, p, q)
    stamps = _grid(t[2], t[-3], 50)
    v_par, w_par = s.velocity(stamps)
    v_ch, w_ch = s.velocity(stamps, frame='child')
    _, rot = s.evaluate(stamps)
    np.testing.assert_allclose(so3.rotate(rot, v_ch), v_par, atol=1e-10)
    np.testing.assert_allclose(so3.rotate(rot, w_ch), w_par, atol=1e-10)
    a_par, al_par = s.acceleration(stamps)
    a_ch, al_ch = s.acceleration(stamps, frame='child')
    np.testing.assert_allclose(so3.rotate(rot, a_ch), a_par, atol=1e-9)
    np.testing.assert_allclose(so3.rotate(rot, al_ch), al_par, atol=1e-9)
    with pytest.raises(ConfigError, match='frame'):
        s.velocity(stamps, frame='world')


def test_single_sample_runs(rng):
    t, p, q = _samples(rng, n=20)
    t[10:] += 5_000_000_000
    t[11:] += 5_000_000_000  # sample 10 alone between two gaps
    exact = PoseSpline(t, p, q, method='linear')
    assert exact.status(int(t[10])) == OK
    assert exact.status(int(t[10]) + 1) == IN_GAP
    np.testing.assert_allclose(exact.evaluate(int(t[10]))[0], p[10])
    dropped = PoseSpline(t, p, q, method='linear', single_sample_runs='drop')
    assert dropped.status(int(t[10])) == IN_GAP
    with pytest.raises(ConfigError, match='single_sample_runs'):
        PoseSpline(t, p, q, single_sample_runs='keep')


def _bridged_samples(rng, n=60, at=30, extra_ns=500_000_000):
    """Samples ~0.1 s apart with one 0.6 s bracket: over 3x the spacing, under 10x."""
    return _samples(rng, n=n, gap_at=at, gap_ns=extra_ns)


def test_short_dropout_is_bridged_by_lerp_slerp_and_served_ok(rng):
    t, p, q = _bridged_samples(rng)
    s = PoseSpline(t, p, q)
    assert s.bridge_gap_s < (t[30] - t[29]) / 1e9 < s.max_gap_s
    inside = _grid(t[29] + 1, t[30] - 1, 9)
    assert np.all(s.status(inside) == OK)
    pe, qe = s.evaluate(inside)
    u = (inside - t[29]) / (t[30] - t[29])
    p_ref = p[29] + u[:, None] * (p[30] - p[29])
    q_ref = so3.slerp(q[29], q[30], u)
    assert np.max(np.abs(pe - p_ref)) < 1e-12
    assert np.max(so3.angle_between(qe, q_ref)) < 1e-9
    v, w = s.velocity(inside, frame='child')
    dt_s = (t[30] - t[29]) / 1e9
    w_ref = so3.log(so3.between(q[29], q[30])) / dt_s
    assert np.max(np.abs(w - w_ref)) < 1e-9
    assert np.max(np.abs(so3.rotate(qe, v) - (p[30] - p[29]) / dt_s)) < 1e-9
    a, alpha = s.acceleration(inside)
    assert np.all(a == 0.0) and np.all(alpha == 0.0)
    # One covered stretch: the bridge joins the curves on its two sides.
    assert s.runs_ns == [(int(t[0]), int(t[-1]))]


def test_bridge_is_continuous_with_the_curves_and_they_still_hit_the_samples(rng):
    t, p, q = _bridged_samples(rng)
    s = PoseSpline(t, p, q)
    pk, qk = s.evaluate(t)
    assert np.max(np.abs(pk - p)) < 1e-9
    assert np.max(so3.angle_between(qk, q)) < 1e-9
    for edge in (int(t[29]), int(t[30])):
        around = np.array([edge - 1, edge, edge + 1], dtype=np.int64)
        pa, qa = s.evaluate(around)
        assert np.max(np.abs(np.diff(pa, axis=0))) < 1e-6
        assert np.max(so3.angle_between(qa[:-1], qa[1:])) < 1e-6


def test_bridging_off_spans_the_bracket_with_the_spline(rng):
    t, p, q = _bridged_samples(rng)
    mid = np.array([(int(t[29]) + int(t[30])) // 2], dtype=np.int64)
    bridged = PoseSpline(t, p, q)
    spanned = PoseSpline(t, p, q, bridge_gap_s=float('inf'))
    assert spanned.bridge_gap_s == float('inf')
    assert spanned.status(mid)[0] == OK
    assert np.max(np.abs(spanned.evaluate(mid)[0] - bridged.evaluate(mid)[0])) > 1e-4
    with pytest.raises(ConfigError, match='bridge_gap_s'):
        PoseSpline(t, p, q, bridge_gap_s=-1.0)


def test_bridge_append_equals_batch(rng):
    t, p, q = _bridged_samples(rng, n=90, at=70)
    batch = PoseSpline(t, p, q)
    grown = PoseSpline(t[:3], p[:3], q[:3])
    for i in range(3, t.shape[0]):
        grown.append(int(t[i]), p[i], q[i])
    probe = _grid(t[0], t[-1], 2001)
    pb, qb, sb = batch.evaluate_with_status(probe)
    pg, qg, sg = grown.evaluate_with_status(probe)
    assert np.array_equal(sb, sg) and np.all(sb == OK)
    assert np.max(np.abs(pb - pg)) < 1e-9
    assert np.max(so3.angle_between(qb, qg)) < 1e-9


@pytest.mark.parametrize('method', ['linear', 'spline', 'shoemake', 'cumulative', 'kernel-cubic',
                                    'kernel-quartic', 'se3'])
@pytest.mark.parametrize('extrapolation', ['none', 'hold', 'linear'])
def test_pose_at_equals_the_vectorised_answer_at_every_kind_of_stamp(rng, method,
                                                                     extrapolation):
    t, p, q = _samples(rng, n=40, gap_at=20)          # a 3 s gap: two runs, IN_GAP between
    t[30:] += 500_000_000                            # a 0.6 s dropout: bridged, OK
    t[35:] += 5_000_000_000
    t[36:] += 5_000_000_000                          # sample 35 alone: a single-sample run
    s = PoseSpline(t, p, q, method=method, extrapolation=extrapolation,
                   max_extrapolation_s=0.5)
    stamps = np.concatenate([
        [t[0] - 1_000_000_000, t[0] - 100_000_000, t[0], t[-1], t[-1] + 100_000_000,
         t[-1] + 1_000_000_000, (t[19] + t[20]) // 2, (t[29] + t[30]) // 2, t[35], t[35] + 1],
        rng.integers(t[0], t[-1], 40)]).astype(np.int64)
    p_all, q_all, s_all = s.evaluate_with_status(stamps)
    seen = set()
    for i, stamp in enumerate(stamps.tolist()):
        p_one, q_one, status = s.pose_at(stamp)
        assert type(status) is int and status == s_all[i], stamp
        assert all(type(x) is float for x in p_one + q_one)
        np.testing.assert_allclose(p_one, p_all[i], atol=1e-12, rtol=0)
        np.testing.assert_allclose(q_one, q_all[i], atol=1e-12, rtol=0)
        seen.add(status)
    assert {OK, IN_GAP} <= seen
    assert (EXTRAPOLATED if extrapolation != 'none' else OUT_OF_RANGE) in seen
    with pytest.raises(ShapeError, match='t_ns'):
        s.pose_at('soon')


@pytest.mark.parametrize('method', ['linear', 'spline', 'shoemake', 'kernel-cubic', 'se3'])
def test_call_is_the_one_entry_point_and_the_wrappers_agree(rng, method):
    """``spline(t, order, with_status=...)`` gives what evaluate/velocity/... give, bit for bit."""
    t, p, q = _samples(rng, gap_at=30)
    s = PoseSpline(t, p, q, method=method, extrapolation='linear')
    stamps = np.concatenate([[t[0] - 5_000_000, (t[29] + t[30]) // 2, t[-1] + 5_000_000],
                             _grid(t[0], t[-1], 41)])
    p0, q0, s0 = s(stamps, with_status=True)
    for got, want in zip(s.evaluate_with_status(stamps), (p0, q0, s0)):
        assert np.array_equal(got, want, equal_nan=True)
    for got, want in zip(s.evaluate(stamps), s(stamps)):
        assert np.array_equal(got, want, equal_nan=True)
    assert np.array_equal(s.status(stamps), s0)
    for order, wrapper in ((1, s.velocity), (2, s.acceleration)):
        for frame in ('parent', 'child'):
            lin, ang, st_d = s(stamps, order, with_status=True, frame=frame)
            assert np.array_equal(st_d, s0)
            for got, want in zip(wrapper(stamps, frame=frame), (lin, ang)):
                assert np.array_equal(got, want, equal_nan=True)
    # a scalar stamp takes the scalar path: pose_at's tuples, the same values as the arrays
    for x in stamps[::7].tolist():
        ps, qs, ss = s(x, with_status=True)
        pt, qt, st_t = s.pose_at(x)
        assert ss == st_t and np.array_equal(ps, pt, equal_nan=True)
        assert np.array_equal(qs, qt, equal_nan=True)
        i = int(np.flatnonzero(stamps == x)[0])
        np.testing.assert_allclose(ps, p0[i], atol=1e-12, rtol=0)
        np.testing.assert_allclose(qs, q0[i], atol=1e-12, rtol=0)
    with pytest.raises(ConfigError, match='order must be one of'):
        s(stamps, 3)


def test_segment_default_scalar_path_goes_through_evaluate(rng):
    """A method without its own ``evaluate_one`` answers a scalar through its ``evaluate``."""
    from pose_interp.core.methods import segment_class
    from pose_interp.core.methods.base import Segment

    cls = segment_class('cumulative')  # shoemake has had its own since its covariance did
    assert cls.evaluate_one is Segment.evaluate_one
    t, p, q = _samples(rng)
    seg = cls((t - t[0]) / 1e9, p, q)
    for x in np.linspace(0.0, (t[-1] - t[0]) / 1e9, 9):
        p1, q1 = seg.evaluate_one(float(x))
        p2, q2 = seg.evaluate(np.array([x]))
        assert p1 == tuple(p2[0].tolist()) and q1 == tuple(q2[0].tolist())


def test_samples_between_and_the_buffer_across_growth_and_trims(rng):
    """The spline as a store: appends past the buffer's capacity and trims keep every row."""
    t, p, q = _samples(rng, n=300)
    s = PoseSpline(t[:3], p[:3], q[:3], method='linear')
    for i in range(3, 300):
        s.append(int(t[i]), p[i], q[i])
        if i % 50 == 0:
            s.trim(int(t[i - 40]))
    held_t, held_p, held_q = s.samples()
    first = int(np.flatnonzero(t == held_t[0])[0])
    assert np.array_equal(held_t, t[first:]) and np.array_equal(held_p, p[first:])
    assert np.allclose(np.abs(np.sum(held_q * q[first:], axis=1)), 1.0)
    part_t, _, _ = s.samples(int(t[first + 5]), int(t[first + 9]))
    assert np.array_equal(part_t, t[first + 5:first + 10])
    assert s.samples(int(t[-1]) + 1)[0].shape == (0,)
