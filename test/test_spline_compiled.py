"""The compiled ``spline`` path against its plain numpy reference, and its memory bound."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.methods.interpolating import (
    APPEND_WINDOW,
    SLACK_DIV,
    InterpolatingSplineSegment,
)
from pose_interp.core.methods.interpolating_reference import ReferenceSpline

#: Poses (m, rad) of the compiled path against the reference.
POSE_TOL = 1e-12
#: Velocities scale with 1 / spacing: the same agreement, relative to the rates involved.
RATE_TOL = 1e-10
#: Samples of a recording compared in batch (the reference's sparse Newton is slow), and appends.
BATCH_SAMPLES = 600
APPENDS = 40

# Trajectory files of the shared recordings (bags hold the same kinds of motion; they are read
# by test_io_bags.py): path, reader.
RECORDINGS = {
    'euroc_v102': 'euroc_v102/V102_groundtruth.csv',
    'euroc_v102_estimate': 'euroc_v102/V102.txt',
    'tum_fr1_xyz': 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt',
    'tum_fr2_desk': 'tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt',
    'tum_fr1_rgbdslam': 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-rgbdslam.txt',
    'kitti_00': 'kitti_00/KITTI_00_gt.txt',
}


def rough_trajectory(rng, n: int = 300):
    """Random-walk rotation 0.05 rad per 0.1 s step, stamps jittered +-5 ms, 2 cm steps."""
    t = np.arange(n) * 0.1 + rng.uniform(-0.005, 0.005, n)
    step = rng.normal(size=(n, 3))
    step *= 0.05 / np.linalg.norm(step, axis=1, keepdims=True)
    q = np.empty((n, 4))
    q[0] = (0.0, 0.0, 0.0, 1.0)
    for i in range(1, n):
        q[i] = so3.compose(q[i - 1], so3.exp(step[i]))
    p = np.cumsum(rng.normal(scale=0.02 / np.sqrt(3.0), size=(n, 3)), axis=0)
    return t, p, so3.make_continuous(q)


def _recording(shared_data, name):
    from pose_interp.io.trajectory_files import read_kitti, read_trajectory
    path = shared_data / RECORDINGS[name]
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # duplicate stamps dropped by the reader
        if name == 'kitti_00':
            tr = read_kitti(path, shared_data / 'kitti_00' / 'KITTI_00_gt_times.txt')
        else:
            tr = read_trajectory(path)
    t = (tr.t_ns - tr.t_ns[0]) / 1e9
    return t, tr.p_xyz, so3.make_continuous(so3.normalize_xyzw(tr.q_xyzw))


def _runs(t):
    """Index ranges without dropouts (10x the median spacing), as PoseSpline would cut."""
    cuts = np.flatnonzero(np.diff(t) > 10.0 * np.median(np.diff(t))) + 1
    bounds = [0, *cuts.tolist(), t.shape[0]]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b - a >= APPEND_WINDOW + 10]


def _compare(seg, ref, t_lo, t_hi, rng, spacing):
    x = np.sort(rng.uniform(t_lo, t_hi, 2000))
    pa, qa = seg.evaluate(x)
    pr, qr = ref.evaluate(x)
    assert np.max(np.abs(pa - pr)) < POSE_TOL
    assert np.max(so3.angle_between(qa, qr)) < POSE_TOL
    va, wa = seg.velocity(x)
    vr, wr = ref.velocity(x)
    assert np.max(np.abs(va - vr)) * spacing < RATE_TOL
    assert np.max(np.abs(wa - wr)) * spacing < RATE_TOL
    for k in range(0, x.shape[0], 97):
        p1, q1 = seg.evaluate_one(float(x[k]))
        np.testing.assert_array_equal(np.array(p1), pa[k])
        np.testing.assert_array_equal(np.array(q1), qa[k])


def _check_case(t, p, q, rng):
    spacing = float(np.median(np.diff(t)))
    seg = InterpolatingSplineSegment(t, p, q)
    ref = ReferenceSpline(t, p, q)
    _compare(seg, ref, t[0], t[-1], rng, spacing)
    # Appends: a start of 30 samples, then one at a time (the node's path).
    m = min(t.shape[0], 30 + APPENDS)
    seg = InterpolatingSplineSegment(t[:30], p[:30], q[:30])
    ref = ReferenceSpline(t[:30], p[:30], q[:30])
    for i in range(30, m):
        seg.append(float(t[i]), p[i], q[i])
        ref.append(float(t[i]), p[i], q[i])
    _compare(seg, ref, t[0], t[m - 1], rng, spacing)


@pytest.mark.parametrize('name', sorted(RECORDINGS))
def test_compiled_matches_reference_on_recordings(shared_data, name, rng):
    t, p, q = _recording(shared_data, name)
    runs = _runs(t)
    assert runs
    a, b = max(runs, key=lambda r: r[1] - r[0])
    b = min(b, a + BATCH_SAMPLES)
    _check_case(t[a:b], p[a:b], q[a:b], rng)


@pytest.mark.parametrize('seed', range(4))
def test_compiled_matches_reference_on_rough_trajectories(seed):
    gen = np.random.default_rng(seed)
    t, p, q = rough_trajectory(gen)
    _check_case(t, p, q, gen)


@pytest.mark.parametrize('n', [2, 3, 4, 5, 8, 23])
def test_few_samples_match_reference(rng, n):
    t, p, q = rough_trajectory(rng, n)
    seg = InterpolatingSplineSegment(t, p, q)
    ref = ReferenceSpline(t, p, q)
    _compare(seg, ref, t[0], t[-1], rng, 0.1)


def test_one_element_array_equals_scalar_path(rng):
    t, p, q = rough_trajectory(rng, 100)
    seg = InterpolatingSplineSegment(t, p, q)
    for x in (t[0], t[17] + 0.03, t[-1]):
        p1, q1 = seg.evaluate_one(float(x))
        p2, q2 = seg.evaluate(np.array([x]))
        np.testing.assert_array_equal(p2[0], p1)
        np.testing.assert_array_equal(q2[0], q1)


def test_memory_follows_the_samples_held_over_a_long_feed():
    # 200 Hz for 3 minutes through a 30 s window (the node's default), trimmed every 0.5 s as
    # a source is: the segment (built from arrays, so holding its samples in a buffer of its
    # own: 8 doubles each, and the compiled state's 6 of differences) stays near 1.06 x the
    # bytes its samples need (14 doubles each) plus its fixed window scratch, and stops growing
    # once the window is full.
    rate, window_s = 200, 30.0
    n_total = rate * 180
    s = np.arange(n_total) / rate
    p = np.stack([np.sin(0.3 * s), np.cos(0.2 * s), 0.1 * s], axis=1)
    q = so3.make_continuous(so3.exp(np.stack([0.4 * np.sin(0.5 * s), 0.3 * np.cos(0.4 * s),
                                              0.8 * s], axis=1)))
    seg = InterpolatingSplineSegment(s[:100], p[:100], q[:100])
    fixed = seg.nbytes - 6 * 8 * (100 + 100 // SLACK_DIV + 64 + 1) - 8 * 8 * seg._buf.capacity
    seen = []
    for i in range(100, n_total):
        seg.append(float(s[i]), p[i], q[i])
        if i % (rate // 2) == 0:
            seg.trim(float(s[i]) - window_s)
            seen.append((seg.nbytes, seg.t_s.shape[0]))
    held = rate * window_s
    late = seen[len(seen) // 2:]
    assert all(abs(n - held) <= APPEND_WINDOW + rate for _, n in late)
    worst = max(nbytes for nbytes, _ in late)
    # 1.08 measured (1.04 when the state held its own copy, 1.22 with a quarter of slack)
    assert worst - fixed < 1.1 * 14 * 8 * held
    # Flat: the second half of the feed holds no more than the first half did (but for the
    # few rows by which the buffer's capacity after a move follows the rows held then).
    assert worst <= max(nbytes for nbytes, _ in seen[:len(seen) // 2]) + 8 * 8 * 16


def test_a_long_evaluation_lets_the_other_threads_run(rng):
    """
    Over many stamps the kernel lets the GIL go: another thread runs while it evaluates.

    (Issue 20: a 100k-stamp request kept a one-stamp one waiting.)

    With a switch interval of 100 s the GIL passes only where its holder lets it go: the main
    thread, woken by the worker's ``started``, runs inside the worker's first evaluation when
    the kernel lets go, and only after the worker's last one (``finished`` set) when it does not.
    """
    import sys
    import threading

    t, p, q = rough_trajectory(rng, 300)
    seg = InterpolatingSplineSegment(t, p, q)
    x = np.ascontiguousarray(np.linspace(t[0], t[-1], 20000))
    expected = seg.evaluate(x)
    ran_inside: list[bool] = []
    started, finished = threading.Event(), threading.Event()
    results = []

    def evaluate() -> None:
        started.set()
        for _ in range(2000):  # until the main thread has run (2000 calls: it never did)
            results.append(seg.evaluate(x))
            if ran_inside:
                break
        finished.set()

    old = sys.getswitchinterval()
    sys.setswitchinterval(100.0)
    try:
        worker = threading.Thread(target=evaluate)
        worker.start()
        started.wait()
        ran_inside.append(not finished.is_set())
        worker.join()
    finally:
        sys.setswitchinterval(old)
    assert ran_inside == [True], 'the evaluation kept the GIL to its end'
    for got in results:  # and the answers are the same as with the GIL held
        np.testing.assert_array_equal(got[0], expected[0])
        np.testing.assert_array_equal(got[1], expected[1])


def test_appends_from_another_thread_wait_for_a_long_evaluation(rng):
    """
    Appends made while the kernel evaluates without the GIL wait for it (the state's lock).

    Nothing moves its arrays under it: the stamps before the append window keep their poses.
    """
    import threading

    t, p, q = rough_trajectory(rng, 2400)
    seg = InterpolatingSplineSegment(t[:400], p[:400], q[:400])
    x = np.ascontiguousarray(np.linspace(t[0], t[200], 50000))
    expected = seg.evaluate(x)
    stop = threading.Event()
    got = []

    def evaluate() -> None:
        while not stop.is_set():
            got.append(seg.evaluate(x))

    worker = threading.Thread(target=evaluate)
    worker.start()
    try:
        for i in range(400, 2400):  # the buffers grow and compact meanwhile
            seg.append(t[i], p[i], q[i])
    finally:
        stop.set()
        worker.join()
    assert got
    for p_got, q_got in got:
        np.testing.assert_allclose(p_got, expected[0], rtol=0, atol=POSE_TOL)
        np.testing.assert_allclose(q_got, expected[1], rtol=0, atol=POSE_TOL)
