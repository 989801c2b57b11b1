#!/usr/bin/env python3
"""
Speed of the core ``spline`` method beside scipy, measured in the same run on the same machine.

Prints four comparisons (the issue's speed gates):

1. batch evaluation of 200k stamps: ``PoseSpline.evaluate`` against scipy ``RotationSpline``
   (and ``RotationSpline`` + ``CubicSpline``, the same work as ours) on EuRoC V1_02;
2. one pose: ``PoseSpline.evaluate(int)`` against one scipy call of each;
3. the node's cycle (append one sample, then one pose in the newest bracket) at 1e3 .. 2e4 held
   samples, beside what scipy must do instead (rebuild both splines), and on the recording
   decimated to 200, 20 and 10 Hz;
4. building from 1e4 samples against building scipy's splines;
5. every registered method on the recording decimated to 10 Hz: build, 200k-stamp batch, one
   pose, and the node's cycle, beside scipy's build, batch and single call.

Timings are the best (batch, build) or the median (per call) of several repeats; the machine is
shared, so compare the columns of one run rather than runs. Usage::

    python3 benchmarks/bench_core_speed.py [--data ../shared/data] [--quick]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import statistics
import sys
import time

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pose_interp.core import so3  # noqa: E402
from pose_interp.core.methods import known_methods  # noqa: E402
from pose_interp.core.spline import PoseSpline  # noqa: E402
from pose_interp.io.trajectory_files import read_euroc  # noqa: E402

NS = 1_000_000_000


def synthetic(n: int, rate_hz: float = 100.0):
    """Smooth 6-DoF motion (for held-sample counts beyond the recording)."""
    t = 1_700_000_000 * NS + (np.arange(n) * (NS / rate_hz)).astype(np.int64)
    s = np.arange(n) / rate_hz
    p = np.stack([np.sin(0.3 * s), np.cos(0.21 * s), 0.1 * np.sin(0.7 * s)], axis=1)
    rv = np.stack([0.4 * np.sin(0.5 * s), 0.3 * np.cos(0.37 * s), 0.8 * s], axis=1)
    q = so3.make_continuous(so3.exp(rv))
    return t, p, q


def best(fn, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def median_per_call(fn, calls: int) -> float:
    out = []
    for _ in range(calls):
        t0 = time.perf_counter_ns()
        fn()
        out.append(time.perf_counter_ns() - t0)
    return statistics.median(out) / 1e3  # us


# The cycle's query: one pose this far behind the sample just appended (the newest bracket).
QUERY_BACK_NS = 3_000_000


def appender(spline, t, p, q, start: int, query: bool = True):
    """
    A callable that appends the next sample (from index ``start`` on) to ``spline``.

    With ``query`` it then asks for one pose in the newest bracket: the node's cycle.
    """
    cursor = [start]

    def step():
        i = cursor[0]
        spline.append(int(t[i]), p[i], q[i])
        if query:
            spline.evaluate(int(t[i]) - QUERY_BACK_NS)
        cursor[0] = i + 1
    return step


def scipy_splines(t_ns, p, q):
    ts = (t_ns - t_ns[0]) / NS
    return RotationSpline(ts, Rotation.from_quat(q)), CubicSpline(ts, p)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    default_data = Path(os.environ.get(
        'POSE_INTERP_DATA', Path(__file__).resolve().parents[2] / 'shared' / 'data'))
    parser.add_argument('--data', type=Path, default=default_data)
    parser.add_argument('--quick', action='store_true', help='fewer repeats')
    args = parser.parse_args(argv)
    reps = 2 if args.quick else 5
    calls = 300 if args.quick else 2000

    path = args.data / 'euroc_v102' / 'V102_groundtruth.csv'
    if path.is_file():
        trajectory = read_euroc(path)
        t, p, q = trajectory.t_ns, trajectory.p_xyz, so3.make_continuous(trajectory.q_xyzw)
        source = f'EuRoC V1_02 ({t.shape[0]} samples)'
    else:
        t, p, q = synthetic(16000, 200.0)
        source = f'synthetic ({t.shape[0]} samples; {path} not found)'
    print(f'# pose_interp core speed, spline method vs scipy, same run; data: {source}')

    # 1. batch evaluation
    rng = np.random.default_rng(0)
    stamps = np.sort(rng.integers(int(t[0]), int(t[-1]), 200_000)).astype(np.int64)
    ours = PoseSpline(t, p, q, method='spline', max_gap_s=1.0)
    rs, cs = scipy_splines(t, p, q)
    xs = (stamps - t[0]) / NS
    t_ours = best(lambda: ours.evaluate(stamps), reps)
    t_rot = best(lambda: rs(xs), reps)
    t_both = best(lambda: (rs(xs), cs(xs)), reps)
    print('\n## batch evaluation, 200k stamps (best of %d)' % reps)
    print(f'ours (pose, statuses, NaN rows)     {t_ours * 1e3:8.1f} ms')
    print(f'scipy RotationSpline                {t_rot * 1e3:8.1f} ms   ours is '
          f'{t_rot / t_ours:4.2f}x faster (gate >= 2x)')
    print(f'scipy RotationSpline + CubicSpline  {t_both * 1e3:8.1f} ms   ours is '
          f'{t_both / t_ours:4.2f}x faster')

    # 2. one pose
    one = int(stamps[1234])
    x1 = float(xs[1234])
    u_ours = median_per_call(lambda: ours.evaluate(one), calls)
    u_rot = median_per_call(lambda: rs(x1), calls // 4)
    u_both = median_per_call(lambda: (rs(x1), cs(x1)), calls // 4)
    print('\n## one pose (median per call)')
    print(f'ours                                {u_ours:8.2f} us   (gate <= 10 us)')
    print(f'scipy RotationSpline                {u_rot:8.2f} us   ours is '
          f'{u_rot / u_ours:4.1f}x faster (gate >= 4x)')
    print(f'scipy RotationSpline + CubicSpline  {u_both:8.2f} us   ours is '
          f'{u_both / u_ours:4.1f}x faster')

    # 3. node cycle
    print('\n## node cycle: append one sample, then one pose in the newest bracket (median)')
    print(f'{"held":>7} {"ours cycle us":>14} {"ours append us":>15} {"scipy rebuild ms":>17}')
    cycles = 200 if args.quick else 600
    for held in (1_000, 5_000, 10_000, 20_000):
        ts_, ps_, qs_ = synthetic(held + cycles + 1)
        s = PoseSpline(ts_[:held], ps_[:held], qs_[:held], method='spline')
        cyc = median_per_call(appender(s, ts_, ps_, qs_, held), cycles)
        s2 = PoseSpline(ts_[:held], ps_[:held], qs_[:held], method='spline')
        app = median_per_call(appender(s2, ts_, ps_, qs_, held, query=False), cycles)
        rebuild = best(lambda: scipy_splines(ts_[:held + 1], ps_[:held + 1], qs_[:held + 1]),
                       max(2, reps // 2))
        print(f'{held:7d} {cyc:14.1f} {app:15.1f} {rebuild * 1e3:17.1f}')
    print('(gate: ours <= 250 us and flat in the held count)')
    # The same cycle on the recording at lower rates: slower motion per interval converges in
    # fewer chord steps, so the synthetic 100 Hz rows above are not the worst case.
    if path.is_file():
        print(f'{"recording":>18} {"cycles":>7} {"ours cycle us":>14}')
        for step, label in ((1, '200 Hz'), (10, '20 Hz'), (20, '10 Hz')):
            tr, pr, qr = t[::step], p[::step], q[::step]
            held = 200
            count = min(tr.shape[0] - held, cycles)
            s = PoseSpline(tr[:held], pr[:held], qr[:held], method='spline')
            cycle_us = median_per_call(appender(s, tr, pr, qr, held), count)
            print(f'{"EuRoC V1_02 " + label:>18} {count:7d} {cycle_us:14.1f}')

    # 4. build
    n_build = 10_000
    tb, pb, qb = t[:n_build], p[:n_build], q[:n_build]
    t_build = best(lambda: PoseSpline(tb, pb, qb, method='spline', max_gap_s=1.0), reps)
    ts_b = (tb - tb[0]) / NS
    t_srot = best(lambda: RotationSpline(ts_b, Rotation.from_quat(qb)), reps)
    t_scub = best(lambda: CubicSpline(ts_b, pb), reps)
    print(f'\n## build from {n_build} samples (best of {reps})')
    print(f'ours (rotation + translation)       {t_build * 1e3:8.1f} ms')
    print(f'scipy RotationSpline                {t_srot * 1e3:8.1f} ms   ratio scipy/ours '
          f'{t_srot / t_build:4.2f} (gate >= 1)')
    print(f'scipy CubicSpline                   {t_scub * 1e3:8.1f} ms')

    methods_table(t, p, q, reps, calls)
    return 0


def methods_table(t, p, q, reps: int, calls: int) -> None:
    """Every method on the recording at 10 Hz, beside scipy, in one table."""
    step = max(1, int(round(0.1 * NS / float(np.median(np.diff(t))))))
    td, pd, qd = t[::step], p[::step], q[::step]
    n = td.shape[0]
    stamps = np.sort(np.random.default_rng(0).integers(td[0], td[-1], 200_000))
    one = int(td[n // 2]) + 1_234_567
    head = n - min(200, n // 4)
    print(f'\n## every method, {n} samples at ~10 Hz (build: best of {reps}; batch: 200k '
          f'stamps; one pose: median of {calls}; cycle: append + one pose in the newest bracket, '
          f'median of {n - head})')
    print(f'{"method":>16} {"build ms":>10} {"batch ms":>10} {"one pose us":>12} '
          f'{"cycle us":>10}')
    for method in known_methods():
        build_s = best(lambda: PoseSpline(td, pd, qd, method=method), min(reps, 2))
        spline = PoseSpline(td, pd, qd, method=method)
        batch_s = best(lambda: spline.evaluate(stamps), min(reps, 2))
        one_us = median_per_call(lambda: spline.evaluate(one), calls)
        grown = PoseSpline(td[:head], pd[:head], qd[:head], method=method)
        cycle_us = median_per_call(appender(grown, td, pd, qd, head), n - head)
        print(f'{method:>16} {build_s * 1e3:10.2f} {batch_s * 1e3:10.1f} {one_us:12.1f} '
              f'{cycle_us:10.1f}')
    build_s = best(lambda: scipy_splines(td, pd, qd), min(reps, 2))
    rot, cub = scipy_splines(td, pd, qd)
    rel = (stamps - td[0]) / NS
    batch_s = best(lambda: (rot(rel), cub(rel)), min(reps, 2))
    x = (one - int(td[0])) / NS
    one_us = median_per_call(lambda: (rot(x), cub(x)), calls)
    print(f'{"scipy":>16} {build_s * 1e3:10.2f} {batch_s * 1e3:10.1f} {one_us:12.1f} '
          f'{"(rebuild)":>10}')


if __name__ == '__main__':
    sys.exit(main())
