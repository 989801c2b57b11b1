"""
Per-append cost of ``smoothing`` (compiled window refit and its numpy reference) beside linear.

Protocol: EuRoC V1_02 ground truth decimated to about 30 Hz with 2 mm / 0.2 deg of noise per
axis (as ``bench_noisy.py``), appended one by one to a ``PoseSpline`` as the node does; the
wall time of each ``append`` (``time.perf_counter``) and the process CPU time of each (their
medians; the CPU time is less inflated by the other processes on a shared machine). Flatness:
the median over each quarter of the run (samples held grow from 1 to N). The load average is
printed beside the figures; the anchor is ``linear`` in the same run.

``--paced R [R ...]``: the appends instead paced at R samples a second (as a source publishes;
the loop above appends as fast as it can, faster than any source), ``smoothing`` only: the
median, p99 and max append from sample ``STEADY_FROM`` on, where a penalty choice made on the
worker thread has had its ``PENALTY_DELAY`` samples' time.

Usage::

    .venv/bin/python benchmarks/bench_smoothing_append.py [--data ../shared/data] [--repeat 2]
    .venv/bin/python benchmarks/bench_smoothing_append.py --paced 200 500
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

import numpy as np

from pose_interp.core import so3
from pose_interp.core.methods import smoothing
from pose_interp.core.spline import PoseSpline

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_noisy import DEFAULT_DATA, RECORDINGS, load, noisy_samples  # noqa: E402

# The start-up refits (spacings at 100 samples, the first penalty choice at 128) are behind
# this sample; from it on, the longest append is a steady source's worst pause.
STEADY_FROM = 200


def run(t_ns, p, q, method, compiled=True):
    smoothing.SmoothingSegment.compiled = compiled
    try:
        spline = PoseSpline(t_ns[:1], p[:1], q[:1], method=method)
        wall = np.empty(t_ns.shape[0] - 1)
        cpu = np.empty_like(wall)
        for k in range(1, t_ns.shape[0]):
            c0 = time.process_time()
            w0 = time.perf_counter()
            spline.append(int(t_ns[k]), p[k], q[k])
            wall[k - 1] = time.perf_counter() - w0
            cpu[k - 1] = time.process_time() - c0
    finally:
        smoothing.SmoothingSegment.compiled = True
    return spline, wall, cpu


def paced(t_ns, p, q, rate_hz: float) -> np.ndarray:
    spline = PoseSpline(t_ns[:1], p[:1], q[:1], method='smoothing')
    wall = np.empty(t_ns.shape[0] - 1)
    start = time.perf_counter()
    for k in range(1, t_ns.shape[0]):
        due = start + k / rate_hz
        while (left := due - time.perf_counter()) > 0:
            time.sleep(left * 0.5)
        w0 = time.perf_counter()
        spline.append(int(t_ns[k]), p[k], q[k])
        wall[k - 1] = time.perf_counter() - w0
    return wall[STEADY_FROM:]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA)
    parser.add_argument('--repeat', type=int, default=1)
    parser.add_argument('--paced', type=float, nargs='+', default=None)
    args = parser.parse_args(argv)
    title, rel, _ = RECORDINGS[0]
    tr = load(args.data / rel)
    _, t_ns, p, q = noisy_samples(tr)
    if args.paced:
        for rate in args.paced:
            wall = paced(t_ns, p, q, rate)
            print(f'smoothing paced at {rate:.0f}/s, from sample {STEADY_FROM} on: median '
                  f'{np.median(wall) * 1e6:.0f} us, p99 {np.percentile(wall, 99) * 1e3:.2f} ms, '
                  f'max {np.max(wall) * 1e3:.1f} ms; load '
                  f'{open("/proc/loadavg").read().split()[:3]}')
        return 0
    print(f'{title}: {t_ns.shape[0]} noisy samples; load average at start: '
          f'{open("/proc/loadavg").read().split()[:3]}\n')
    print('| method | wall median (us) | wall p99 (us) | wall max (us) | wall max from sample '
          f'{STEADY_FROM} on (ms) | CPU median (us) | wall median per quarter of the run (us) |')
    print('|---|---:|---:|---:|---:|---:|---|')
    splines = {}
    for _ in range(args.repeat):
        for label, method, compiled in (('linear', 'linear', True),
                                        ('smoothing (compiled)', 'smoothing', True),
                                        ('smoothing (numpy reference)', 'smoothing', False)):
            spline, wall, cpu = run(t_ns, p, q, method, compiled)
            splines[label] = spline
            quarters = ' / '.join(f'{np.median(x) * 1e6:.0f}' for x in np.array_split(wall, 4))
            print(f'| {label} | {np.median(wall) * 1e6:.0f} | '
                  f'{np.percentile(wall, 99) * 1e6:.0f} | {np.max(wall) * 1e6:.0f} | '
                  f'{np.max(wall[STEADY_FROM:]) * 1e3:.1f} | '
                  f'{np.median(cpu) * 1e6:.0f} | {quarters} |')
            sys.stdout.flush()
    x = np.linspace(t_ns[0], t_ns[-1], 20000).astype(np.int64)
    pc, qc = splines['smoothing (compiled)'](x)
    pn, qn = splines['smoothing (numpy reference)'](x)

    print(f'\ncompiled against numpy reference over the whole run: max |dp| '
          f'{np.max(np.linalg.norm(pc - pn, axis=1)):.3g} m, max rotation '
          f'{np.max(so3.angle_between(qc, qn)):.3g} rad')
    print(f'load average at end: {open("/proc/loadavg").read().split()[:3]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
