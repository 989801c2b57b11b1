"""
The ``spline`` method reads its samples in ``PoseSpline``'s buffer (issue 19 #7).

Each sample is held once, the answers are those of a segment holding its own copy, and the
buffer's moves and trims never leave the compiled state reading rows that are gone.
"""

from __future__ import annotations

import gc
import weakref

import numpy as np

from pose_interp.core import so3
from pose_interp.core.methods.interpolating import InterpolatingSplineSegment
from pose_interp.core.samples import NS_PER_S
from pose_interp.core.spline import PoseSpline

T0_NS = 1_700_000_000 * NS_PER_S
#: What a sliding window of the default method holds per sample, as a multiple of the 64 bytes
#: of the sample itself: 64 of sample and 48 of solved differences (1.75x) with the 1/16 of room
#: the buffer and the differences each keep (so that appends and trims stay O(1) amortised) and
#: the rows the state still reads behind the first sample held, and its fixed window scratch
#: (31 KB: 0.05x of this test's 10 s window at 1 kHz): 1.91 to 1.95 measured here, 2.9 before
#: (bench_trust_memory.py's 30 s window: 1.79 to 1.81, 2.82 to 2.84 before).
SHARED_RATIO = 1.98


def motion(n: int, rate_hz: float):
    s = np.arange(n) / rate_hz
    p = np.stack([np.sin(0.3 * s), np.cos(0.2 * s), 0.1 * np.sin(0.7 * s)], axis=1)
    q = so3.make_continuous(so3.exp(np.stack(
        [0.4 * np.sin(0.5 * s), 0.3 * np.cos(0.4 * s), 0.8 * s], axis=1)))
    return T0_NS + np.round(s * NS_PER_S).astype(np.int64), p, q


def test_bytes_per_sample_stay_under_the_shared_ratio_over_a_long_sliding_window():
    # 1 kHz through a 10 s window for 40 s, trimmed every 0.1 s as the node's store trims
    rate_hz, window_s, feed_s = 1000.0, 10.0, 40.0
    n = int(rate_hz * feed_s)
    t, p, q = motion(n, rate_hz)
    spline = PoseSpline(t[:100], p[:100], q[:100])
    t_l, p_l, q_l = t.tolist(), p.tolist(), q.tolist()
    ratios = []
    for i in range(100, n):
        spline.append(t_l[i], p_l[i], q_l[i])
        if i % 100 == 0:
            spline.trim(t_l[i] - int(window_s * NS_PER_S))
            if i >= 2 * window_s * rate_hz:
                ratios.append(spline.nbytes / (spline.n_samples * 64))
    assert len(ratios) > 100
    # the node's default kept two copies of every sample: 2.82x measured (bench_trust_memory)
    assert max(ratios) < SHARED_RATIO, max(ratios)
    # and a window of its length really is held
    assert abs(spline.n_samples - window_s * rate_hz) <= 101


def test_shared_samples_answer_as_a_segment_with_its_own_copy():
    # The same appends and trims, through PoseSpline (samples in its buffer, int64 stamps) and
    # through a segment built from arrays (its own float-seconds copy): the same bits, after
    # many buffer moves and compactions of the state.
    rate_hz, n = 200.0, 6000
    t, p, q = motion(n, rate_hz)
    spline = PoseSpline(t[:50], p[:50], q[:50], max_gap_s=1.0, bridge_gap_s=1.0)
    t_s = (t - t[0]) / NS_PER_S
    # the samples as the spline holds them (normalised quaternions), so that both get the same
    seg = InterpolatingSplineSegment(t_s[:50], spline.p_xyz, spline.q_xyzw)
    moved = []
    for i in range(50, n):
        before = spline._buf.arrays['p']
        spline.append(int(t[i]), p[i], q[i])
        held_p, held_q = spline.samples(int(t[i]), int(t[i]))[1:]
        seg.append(float(t_s[i]), tuple(held_p[0]), tuple(held_q[0]))
        if spline._buf.arrays['p'] is not before:
            moved.append(weakref.ref(before))
        if i % 37 == 0:
            # every other trim close to the end: the state keeps its append window there
            cut = i - 5 if i % 2 else max(i - 400, 0)
            spline.trim(int(t[cut]))
            seg.trim(float(t_s[cut]))
        if i % 500 == 0 or i == n - 1:
            inside = spline.runs_ns[0]
            x = inside[0] + np.arange(301, dtype=np.int64) * ((inside[1] - inside[0]) // 300)
            p1, q1, status = spline(x, with_status=True)
            assert np.all(status == 0)
            xs = (x - t[0]) / NS_PER_S
            keep = xs >= seg.t_s[seg.t_s.shape[0] - spline.n_samples]
            p2, q2 = seg.evaluate(xs[keep])
            np.testing.assert_array_equal(p1[keep], p2)
            np.testing.assert_array_equal(q1[keep], q2)
            for order in (1, 2):
                lin, _ = spline(x[keep], order=order)
                _, ang = spline(x[keep], order=order, frame='child')
                d2 = (seg.velocity if order == 1 else seg.acceleration)(xs[keep])
                np.testing.assert_array_equal(lin, d2[0])
                np.testing.assert_array_equal(ang, d2[1])
    assert len(moved) > 5
    # every array the buffer left behind is freed: the compiled state let go of its views
    gc.collect()
    assert all(ref() is None for ref in moved)
    # the state reads no row the buffer dropped: its first row is still in the buffer
    run = spline._runs[0]
    assert spline._buf.lo <= run.seg.first_row <= run.lo
