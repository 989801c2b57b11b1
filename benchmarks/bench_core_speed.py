#!/usr/bin/env python3
"""
Speed of the core ``spline`` method beside scipy (and today's code), measured in the same run.

Prints the issue's speed targets, each beside its anchor measured in the same run:

1. the node's cycle (append one sample, then one pose at a scalar stamp in the newest bracket)
   at 1e3 and 2e4 held samples, on smooth 100 Hz motion and on rough motion (random-walk
   rotation of 0.05 rad per 0.1 s step, stamps jittered +-5 ms, position steps of 2 cm), with
   the pose asked as a scalar and as a 1-element array; target median <= 50 us, flat, and the
   array query <= 2x the scalar one;
2. building from 1e4 samples against scipy ``RotationSpline`` + ``CubicSpline`` (target >= 3x):
   on EuRoC V1_02, on six seeds of two rough cases (``rough``: 0.05 rad per step exactly;
   ``rough_axes``: 0.05 rad normal per axis per step, the issue's case where the chord stalls
   on 4 of 6 seeds and Newton finishes), and on every shared recording at its own rate and
   decimated to 10 Hz (``--recordings``, or ``--only-build`` for sections 2 only);
3. batch evaluation of 2e5 stamps against the same pair (target >= 5x), on EuRoC V1_02;
4. one pose at a scalar stamp (target <= 3 us);
5. memory over a long feed: one source at 200 Hz through a 30 s window (the node's default),
   appended and trimmed as the node does: the spline segment's bytes per held sample, beside
   the 64 bytes of a sample (stamp, position, quaternion) and the process's RSS growth;
6. every registered method on the recording decimated to 10 Hz.

With ``--before REF`` (a git ref, e.g. ``main``) sections 1 to 4 are also measured on that
revision's code (extracted with ``git archive`` into a temporary folder and run in a child
process), so that "before" and "after" come from the same run. Timings are the best (batch,
build) or the median (per call) of several repeats; the machine may be shared, so compare the
columns of one run rather than runs. Usage::

    python3 benchmarks/bench_core_speed.py [--data ../shared/data] [--quick] [--before main]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

# The tree whose pose_interp is measured (this one, or an extracted revision for --before).
TREE = Path(os.environ.get('POSE_INTERP_BENCH_TREE', Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(TREE))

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


def best_pair(ours, theirs, repeats: int) -> tuple[float, float, float, float]:
    """
    Best wall and best thread-CPU seconds of two callables, timed in turn (s).

    Interleaved so that both see the same load; the thread's CPU time (``time.thread_time``)
    does not count the time the process waits for a core, so its ratio survives a loaded
    machine better than the wall one (it leaves out helper threads; scipy's build uses none).
    """
    wall = [float('inf')] * 2
    cpu = [float('inf')] * 2
    for _ in range(repeats):
        for k, fn in enumerate((ours, theirs)):
            w0, c0 = time.perf_counter(), time.thread_time()
            fn()
            cpu[k] = min(cpu[k], time.thread_time() - c0)
            wall[k] = min(wall[k], time.perf_counter() - w0)
    return wall[0], wall[1], cpu[0], cpu[1]


def median_per_call(fn, calls: int) -> float:
    return per_call(fn, calls)[0]


def per_call(fn, calls: int) -> tuple[float, float, float, float, float]:
    """
    Median, p99.9 and max wall time of ``calls`` calls, then p99.9 and max thread CPU (us).

    On a shared machine the wall tail is the scheduler's (a time slice of another process);
    the thread's CPU time is what the call itself cost.
    """
    wall, cpu = [], []
    for _ in range(calls):
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        fn()
        wall.append(time.perf_counter_ns() - t0)
        cpu.append(time.thread_time_ns() - c0)
    wall.sort()
    cpu.sort()
    k = min(calls - 1, int(round(0.999 * (calls - 1))))
    return (statistics.median(wall) / 1e3, wall[k] / 1e3, wall[-1] / 1e3, cpu[k] / 1e3,
            cpu[-1] / 1e3)


# The cycle's query: one pose this far behind the sample just appended (the newest bracket).
QUERY_BACK_NS = 3_000_000


def appender(spline, t, p, q, start: int, query: str | None = 'scalar'):
    """
    A callable that appends the next sample (from index ``start`` on) to ``spline``.

    With ``query`` ('scalar' or 'array') it then asks for one pose in the newest bracket, as a
    scalar stamp or a 1-element array: the node's cycle.
    """
    cursor = [start]

    def step():
        i = cursor[0]
        spline.append(int(t[i]), p[i], q[i])
        if query == 'scalar':
            spline.evaluate(int(t[i]) - QUERY_BACK_NS)
        elif query == 'array':
            spline.evaluate(np.array([int(t[i]) - QUERY_BACK_NS]))
        cursor[0] = i + 1
    return step


def rough(n: int, seed: int = 0):
    """Random-walk rotation 0.05 rad per 0.1 s step, stamps jittered +-5 ms, 2 cm steps."""
    rng = np.random.default_rng(seed)
    t = (1_700_000_000 * NS + np.arange(n) * (NS // 10)
         + rng.integers(-5_000_000, 5_000_001, n)).astype(np.int64)
    step = rng.normal(size=(n, 3))
    step *= 0.05 / np.linalg.norm(step, axis=1, keepdims=True)
    q = np.empty((n, 4))
    q[0] = (0.0, 0.0, 0.0, 1.0)
    for i in range(1, n):
        q[i] = so3.compose(q[i - 1], so3.exp(step[i]))
    p = np.cumsum(rng.normal(scale=0.02 / np.sqrt(3.0), size=(n, 3)), axis=0)
    return t, p, q


def rough_axes(n: int, seed: int = 0):
    """
    The issue's rough build case: 0.05 rad normal per axis per 0.1 s step (about 0.087 rad).

    Stamps jittered +-5 ms and 2 cm position steps as ``rough``; on seeds 0, 1, 4 and 5 of
    1e4 samples the batch chord contracts by about 0.13 a step (Newton finishes it).
    """
    rng = np.random.default_rng(seed)
    t = (1_700_000_000 * NS + np.arange(n) * (NS // 10)
         + rng.integers(-5_000_000, 5_000_001, n)).astype(np.int64)
    steps = so3.exp(rng.normal(scale=0.05, size=(n, 3)))
    q = np.empty((n, 4))
    q[0] = (0.0, 0.0, 0.0, 1.0)
    for i in range(1, n):
        q[i] = so3.compose(q[i - 1], steps[i])
    p = np.cumsum(rng.normal(scale=0.02 / np.sqrt(3.0), size=(n, 3)), axis=0)
    return t, p, q


def scipy_splines(t_ns, p, q):
    ts = (t_ns - t_ns[0]) / NS
    return RotationSpline(ts, Rotation.from_quat(q)), CubicSpline(ts, p)


def load(data: Path):
    path = data / 'euroc_v102' / 'V102_groundtruth.csv'
    if path.is_file():
        trajectory = read_euroc(path)
        t, p, q = trajectory.t_ns, trajectory.p_xyz, so3.make_continuous(trajectory.q_xyzw)
        return t, p, q, f'EuRoC V1_02 ({t.shape[0]} samples)'
    t, p, q = synthetic(16000, 200.0)
    return t, p, q, f'synthetic ({t.shape[0]} samples; {path} not found)'


HELD = (1_000, 20_000)
CASES = ('smooth', 'rough', 'rough_axes')
ROUGH_SEEDS = range(6)
ROUGH_BUILD_SAMPLES = 10_000


def measure(data: Path, quick: bool) -> dict:
    """Sections 1 to 4 on the tree in sys.path: our figures and scipy's, in one dict."""
    reps = 2 if quick else 5
    calls = 300 if quick else 2000
    cycles = 200 if quick else 2000
    t, p, q, source = load(data)
    out = {'source': source}
    out.update(measure_cycles(cycles, max(2, reps // 2)))
    n_build = 10_000
    tb, pb, qb = t[:n_build], p[:n_build], q[:n_build]
    out['build'] = best(lambda: PoseSpline(tb, pb, qb, method='spline', max_gap_s=1.0), reps)
    out['build scipy'] = best(lambda: scipy_splines(tb, pb, qb), reps)
    out.update(measure_rough_builds(reps))
    rng = np.random.default_rng(0)
    stamps = np.sort(rng.integers(int(t[0]), int(t[-1]), 200_000)).astype(np.int64)
    ours = PoseSpline(t, p, q, method='spline', max_gap_s=1.0)
    rs, cs = scipy_splines(t, p, q)
    xs = (stamps - t[0]) / NS
    out['batch'] = best(lambda: ours.evaluate(stamps), reps)
    out['batch scipy'] = best(lambda: (rs(xs), cs(xs)), reps)
    one = int(stamps[1234])
    x1 = float(xs[1234])
    out['one'] = median_per_call(lambda: ours.evaluate(one), calls)
    out['one scipy'] = median_per_call(lambda: (rs(x1), cs(x1)), calls // 4)
    # A twist for one stamp (get_pose with_twist): velocities exist on the array path only.
    # velocity(): the name older trees have too (--before), the same as ours(one, 1)
    out['velocity'] = median_per_call(lambda: ours.velocity(one), calls)
    out['velocity scipy'] = median_per_call(lambda: (rs(x1, 1), cs(x1, 1)), calls // 4)
    out.update(measure_memory(120.0 if quick else 600.0))
    return out


def newton_solves(spline) -> int:
    """Batch solves of a PoseSpline's segments that Newton finished (-1: not counted there)."""
    counts = [getattr(r.seg, 'newton_solves', None) for r in spline._runs if r.seg is not None]
    return -1 if any(c is None for c in counts) else int(sum(counts))


def measure_rough_builds(reps: int) -> dict:
    """Builds from 1e4 samples of both rough cases, six seeds each, beside scipy (best, s)."""
    out = {}
    for case, gen in (('rough', rough), ('rough_axes', rough_axes)):
        for seed in ROUGH_SEEDS:
            t, p, q = gen(ROUGH_BUILD_SAMPLES, seed)
            q = so3.make_continuous(q)
            key = f'rough build {case} {seed}'
            out[key], out[key + ' scipy'], out[key + ' cpu'], out[key + ' scipy cpu'] = best_pair(
                lambda: PoseSpline(t, p, q, method='spline'), lambda: scipy_splines(t, p, q),
                reps)
            out[key + ' newton'] = newton_solves(PoseSpline(t, p, q, method='spline'))
    return out


def report_rough_builds(now: dict) -> None:
    print(f'\n## 2b. build from {ROUGH_BUILD_SAMPLES} samples of rough motion, per seed (best '
          'wall ms; cpu: best thread CPU; newton: batch solves Newton finished)')
    print(f'{"case":>10} {"seed":>4} {"ours":>8} {"scipy":>8} {"scipy/ours":>10} '
          f'{"cpu ours":>8} {"cpu scipy":>9} {"cpu ratio":>9} {"newton":>6}')
    worst = worst_cpu = float('inf')
    for case in ('rough', 'rough_axes'):
        for seed in ROUGH_SEEDS:
            key = f'rough build {case} {seed}'
            if key not in now:
                continue
            ratio = now[key + ' scipy'] / now[key]
            cpu_ratio = now[key + ' scipy cpu'] / now[key + ' cpu']
            worst = min(worst, ratio)
            worst_cpu = min(worst_cpu, cpu_ratio)
            print(f'{case:>10} {seed:4d} {now[key] * 1e3:8.2f} {now[key + " scipy"] * 1e3:8.2f} '
                  f'{ratio:9.2f}x {now[key + " cpu"] * 1e3:8.2f} '
                  f'{now[key + " scipy cpu"] * 1e3:9.2f} {cpu_ratio:8.2f}x '
                  f'{now[key + " newton"]:6d}')
    print(f'target: >= 3x scipy on every seed: worst {worst:.2f}x wall, {worst_cpu:.2f}x cpu -> '
          f'{verdict(worst >= 3.0)}')


def recordings(data: Path):
    """Every shared recording's poses: (name, t_ns, p, q), sign-continuous, sorted."""
    import warnings

    from pose_interp.io.bags import read_bag_poses
    from pose_interp.io.trajectory_files import read_trajectory

    files = [
        ('euroc_v102 gt', lambda: read_trajectory(data / 'euroc_v102/V102_groundtruth.csv')),
        ('euroc_v102 est', lambda: read_trajectory(data / 'euroc_v102/V102.txt')),
        ('tum fr1xyz gt', lambda: read_trajectory(
            data / 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt')),
        ('tum fr1xyz slam', lambda: read_trajectory(
            data / 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-rgbdslam.txt')),
        ('tum fr2desk gt', lambda: read_trajectory(
            data / 'tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt')),
        ('kitti_00', lambda: read_trajectory(data / 'kitti_00/KITTI_00_gt.txt', 'kitti',
                                             data / 'kitti_00/KITTI_00_gt_times.txt')),
        ('evo ros bag', lambda: read_bag_poses(data / 'evo_ros_example_bag/ROS_example.bag',
                                               'groundtruth')),
        ('evo ros mcap', lambda: read_bag_poses(
            data / 'evo_ros_example_bag/derived/ROS_example_mcap', 'S-PTAM')),
        ('evo tf bag', lambda: read_bag_poses(data / 'evo_tf_bag/tf_example', parent='odom',
                                              child='base_footprint')),
        ('nav2 mcap odom', lambda: read_bag_poses(
            data / 'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap', '/odom')),
    ]
    for name, read in files:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')
                tr = read()
        except Exception as err:  # a recording that cannot be read is named, not hidden
            print(f'({name}: not read: {type(err).__name__}: {err})')
            continue
        q = so3.make_continuous(so3.normalize_xyzw(np.asarray(tr.q_xyzw)))
        yield name, np.asarray(tr.t_ns, dtype=np.int64), np.asarray(tr.p_xyz), q


def measure_recording_builds(data: Path, reps: int) -> list:
    """Build of every shared recording at its own rate and at 10 Hz, beside scipy (best, s)."""
    rows = []
    for name, t, p, q in recordings(data):
        step = max(1, int(round(0.1 * NS / float(np.median(np.diff(t))))))
        for rate, sl in (('own', slice(None)), ('10 Hz', slice(None, None, step))):
            tk, pk, qk = t[sl], p[sl], q[sl]
            if tk.shape[0] < 4:
                continue
            timed = best_pair(lambda: PoseSpline(tk, pk, qk, method='spline'),
                              lambda: scipy_splines(tk, pk, qk), reps)
            count = newton_solves(PoseSpline(tk, pk, qk, method='spline'))
            rows.append((name, rate, int(tk.shape[0]), *timed, count))
    return rows


def report_recording_builds(rows: list) -> None:
    print('\n## 2c. build of every shared recording, own rate and decimated to 10 Hz (best wall '
          'ms; cpu: best thread CPU)')
    print(f'{"recording":>16} {"rate":>6} {"samples":>7} {"ours":>8} {"scipy":>8} '
          f'{"scipy/ours":>10} {"cpu ratio":>9} {"newton":>6}')
    worst = worst_cpu = float('inf')
    for name, rate, n, ours, theirs, cpu_ours, cpu_theirs, count in rows:
        worst = min(worst, theirs / ours)
        worst_cpu = min(worst_cpu, cpu_theirs / cpu_ours)
        print(f'{name:>16} {rate:>6} {n:7d} {ours * 1e3:8.2f} {theirs * 1e3:8.2f} '
              f'{theirs / ours:9.2f}x {cpu_theirs / cpu_ours:8.2f}x {count:6d}')
    print(f'target: >= 3x scipy on every recording and rate: worst {worst:.2f}x wall, '
          f'{worst_cpu:.2f}x cpu -> {verdict(worst >= 3.0)}')


def measure_cycles(cycles: int, rebuild_reps: int = 2) -> dict:
    """Section 1: the node's cycle on every case and held count, with scipy's rebuild."""
    out = {}
    for case in CASES:
        for held in HELD:
            gen = {'smooth': synthetic, 'rough': rough, 'rough_axes': rough_axes}[case]
            ts_, ps_, qs_ = gen(held + cycles + 1)
            for query in ('scalar', 'array'):
                s = PoseSpline(ts_[:held], ps_[:held], qs_[:held], method='spline')
                med, *tail = per_call(appender(s, ts_, ps_, qs_, held, query), cycles)
                out[f'cycle {case} {held} {query}'] = med
                out[f'cycle tail {case} {held} {query}'] = tail
            out[f'rebuild scipy {case} {held}'] = best(
                lambda: scipy_splines(ts_[:held + 1], ps_[:held + 1], qs_[:held + 1]),
                rebuild_reps)
    return out


def report_cycles(now: dict) -> None:
    """Section 1 alone (``--only-cycle``)."""
    print('## 1. node cycle: append one sample, then one pose in the newest bracket '
          '(median, p99.9 and max us wall; p99.9 and max of the thread CPU)')
    print(f'{"case":>10} {"held":>6} {"query":>7} {"ours":>9} {"p99.9":>9} {"max":>9} '
          f'{"cpu p99.9":>9} {"cpu max":>9} {"scipy rebuild":>14}')
    for case in CASES:
        for held in HELD:
            for query in ('scalar', 'array'):
                key = f'cycle {case} {held} {query}'
                tail = now[f'cycle tail {case} {held} {query}']
                print(f'{case:>10} {held:6d} {query:>7} {now[key]:9.1f} {tail[0]:9.1f} '
                      f'{tail[1]:9.0f} {tail[2]:9.1f} {tail[3]:9.0f} '
                      f'{now[f"rebuild scipy {case} {held}"] * 1e6:12.0f} us')


def measure_before(ref: str, data: Path, quick: bool) -> dict | None:
    """``measure`` on revision ``ref`` of this repository, in a child process."""
    repo = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix='bench-before-') as tmp:
        archive = subprocess.run(['git', '-C', str(repo), 'archive', ref], capture_output=True)
        if archive.returncode != 0:
            print(f'(--before {ref}: git archive failed: {archive.stderr.decode().strip()})')
            return None
        subprocess.run(['tar', '-x', '-C', tmp], input=archive.stdout, check=True)
        if (Path(tmp) / 'pose_interp' / 'core' / '_ext').is_dir():
            # git archive holds the C source, not the built module: build it in place.
            built = subprocess.run([sys.executable, 'setup.py', 'build_ext', '--inplace'],
                                   cwd=tmp, capture_output=True, text=True)
            if built.returncode != 0:
                print(f'(--before {ref}: build_ext failed: {built.stderr.strip()[-400:]})')
                return None
        env = dict(os.environ, POSE_INTERP_BENCH_TREE=tmp)
        cmd = [sys.executable, str(Path(__file__).resolve()), '--data', str(data), '--json']
        if quick:
            cmd.append('--quick')
        run = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if run.returncode != 0:
            print(f'(--before {ref}: the child failed: {run.stderr.strip()[-400:]})')
            return None
        return json.loads(run.stdout.strip().splitlines()[-1])


def segment_bytes(seg) -> int:
    """Bytes a segment holds: its own count, else the numpy arrays and lists it keeps."""
    if hasattr(seg, 'nbytes'):
        return int(seg.nbytes)
    total = 0
    for value in vars(seg).values():
        if isinstance(value, np.ndarray):
            total += value.nbytes
        elif isinstance(value, list):
            total += 8 * len(value) + sum(24 for v in value if isinstance(v, float))
    return total


def rss_bytes() -> int:
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')


def measure_memory(feed_s: float) -> dict:
    """A PoseSpline fed at 200 Hz through a 30 s window, trimmed every 0.5 s."""
    rate, window_s = 200, 30.0
    n = int(rate * feed_s)
    s = np.arange(n) / rate
    t_ns = 1_700_000_000 * NS + (s * NS).astype(np.int64)
    p = np.stack([np.sin(0.3 * s), np.cos(0.2 * s), 0.1 * np.sin(0.7 * s)], axis=1)
    q = so3.make_continuous(so3.exp(np.stack([0.4 * np.sin(0.5 * s), 0.3 * np.cos(0.4 * s),
                                              0.8 * s], axis=1)))
    spline = PoseSpline(t_ns[:100], p[:100], q[:100], method='spline')
    rss0 = rss_bytes()
    samples = []
    for i in range(100, n):
        spline.append(int(t_ns[i]), p[i], q[i])
        if i % (rate // 2) == 0:
            spline.trim(int(t_ns[i] - window_s * NS))
        if i % (rate * 30) == 0:
            seg = next(r.seg for r in spline._runs if r.seg is not None)
            samples.append((i / rate, segment_bytes(seg), spline.n_samples, rss_bytes() - rss0))
    return {'memory': samples}


def verdict(ok: bool) -> str:
    return 'met' if ok else 'NOT MET'


def report(now: dict, before: dict | None, ref: str) -> None:
    def was(key, scale=1.0, fmt='{:10.1f}'):
        if before is None or key not in before:
            return ' ' * 10
        return fmt.format(before[key] * scale)

    label = f'before ({ref})' if before else ''
    print(f"# pose_interp core speed, spline method vs scipy, same run; data: {now['source']}")
    print('# load average at the end (1, 5, 15 min): %.2f %.2f %.2f on %d CPUs'
          % (*os.getloadavg(), os.cpu_count()))
    print('\n## 1. node cycle: append one sample, then one pose in the newest bracket '
          '(median, p99.9 and max us wall; p99.9 and max of the thread CPU)')
    print(f'{"case":>10} {"held":>6} {"query":>7} {"ours":>9} {"p99.9":>9} {"max":>9} '
          f'{"cpu p99.9":>9} {"cpu max":>9} {label:>14} {"scipy rebuild":>14}')
    worst = 0.0
    flat = True
    array_ratio = 0.0
    for case in CASES:
        if f'cycle {case} {HELD[0]} scalar' not in now:
            continue
        for held in HELD:
            for query in ('scalar', 'array'):
                key = f'cycle {case} {held} {query}'
                rebuild = now[f'rebuild scipy {case} {held}'] * 1e6
                tail = now.get(f'cycle tail {case} {held} {query}', (float('nan'),) * 4)
                print(f'{case:>10} {held:6d} {query:>7} {now[key]:9.1f} {tail[0]:9.1f} '
                      f'{tail[1]:9.0f} {tail[2]:9.1f} {tail[3]:9.0f} {was(key):>14} '
                      f'{rebuild:12.0f} us')
                if query == 'scalar':
                    worst = max(worst, now[key])
            array_ratio = max(array_ratio, *(
                now[f'cycle {case} {h} array'] / now[f'cycle {case} {h} scalar'] for h in HELD))
            lo, hi = (now[f'cycle {case} {h} scalar'] for h in HELD)
            flat = flat and hi <= 1.5 * lo
    print(f'target: median <= 50 us, flat (2e4 within 1.5x of 1e3): worst {worst:.1f} us, '
          f'{"flat" if flat else "not flat"} -> {verdict(worst <= 50.0 and flat)}')
    print(f'target: 1-element array <= 2x scalar: worst {array_ratio:.2f}x -> '
          f'{verdict(array_ratio <= 2.0)}')
    ratio = now['build scipy'] / now['build']
    print('\n## 2. build from 10000 samples (best, ms)')
    print(f'ours {now["build"] * 1e3:9.2f}   {label} {was("build", 1e3, "{:.2f}")}   scipy '
          f'RotationSpline + CubicSpline {now["build scipy"] * 1e3:9.2f}   scipy/ours '
          f'{ratio:.2f}x (target >= 3x) -> {verdict(ratio >= 3.0)}')
    report_rough_builds(now)
    ratio = now['batch scipy'] / now['batch']
    print('\n## 3. batch evaluation of 200000 stamps (best, ms)')
    print(f'ours {now["batch"] * 1e3:9.2f}   {label} {was("batch", 1e3, "{:.2f}")}   scipy '
          f'RotationSpline + CubicSpline {now["batch scipy"] * 1e3:9.2f}   scipy/ours '
          f'{ratio:.2f}x (target >= 5x) -> {verdict(ratio >= 5.0)}')
    print('\n## 4. one pose at a scalar stamp (median, us)')
    print(f'ours {now["one"]:7.2f}   {label} {was("one", 1.0, "{:.2f}")}   scipy pair '
          f'{now["one scipy"]:7.2f}   (target <= 3 us) -> {verdict(now["one"] <= 3.0)}')
    print('\n## 4b. velocity (linear and angular) at one scalar stamp (median, us; no target)')
    print(f'ours {now["velocity"]:7.2f}   {label} {was("velocity", 1.0, "{:.2f}")}   scipy pair '
          f'{now["velocity scipy"]:7.2f}')
    print('\n## 5. memory: one source at 200 Hz, 30 s window, appended and trimmed')
    print(f'{"fed s":>6} {"held":>6} {"segment B/sample":>17} {label + " B/sample":>22} '
          f'{"x 64 B sample":>14} {"RSS growth MiB":>15}')
    old = {row[0]: row for row in before['memory']} if before and 'memory' in before else {}
    for fed, nbytes, held, rss in now['memory']:
        prev = old.get(fed)
        prev_txt = f'{prev[1] / prev[2]:22.0f}' if prev else ' ' * 22
        print(f'{fed:6.0f} {held:6d} {nbytes / held:17.0f} {prev_txt} {nbytes / held / 64:14.2f} '
              f'{rss / 2 ** 20:15.1f}')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    default_data = Path(os.environ.get(
        'POSE_INTERP_DATA', Path(__file__).resolve().parents[2] / 'shared' / 'data'))
    parser.add_argument('--data', type=Path, default=default_data)
    parser.add_argument('--quick', action='store_true', help='fewer repeats')
    parser.add_argument('--before', metavar='REF', default=None,
                        help='also measure this git revision (e.g. main) in the same run')
    parser.add_argument('--recordings', action='store_true',
                        help='also build every shared recording (own rate and 10 Hz)')
    parser.add_argument('--only-build', action='store_true',
                        help='only the build sections (2b, 2c): rough seeds and recordings')
    parser.add_argument('--only-cycle', action='store_true',
                        help='only section 1 (the node cycle, with its tail)')
    parser.add_argument('--json', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.only_cycle:
        report_cycles(measure_cycles(200 if args.quick else 2000))
        print('# load average at the end (1, 5, 15 min): %.2f %.2f %.2f on %d CPUs'
              % (*os.getloadavg(), os.cpu_count()))
        return 0
    if args.only_build:
        reps = 3 if args.quick else 9
        print('# pose_interp spline build vs scipy RotationSpline + CubicSpline, same run')
        report_rough_builds(measure_rough_builds(reps))
        report_recording_builds(measure_recording_builds(args.data, reps))
        print('# load average at the end (1, 5, 15 min): %.2f %.2f %.2f on %d CPUs'
              % (*os.getloadavg(), os.cpu_count()))
        return 0
    if args.json:
        print(json.dumps(measure(args.data, args.quick)))
        return 0
    before = measure_before(args.before, args.data, args.quick) if args.before else None
    now = measure(args.data, args.quick)
    report(now, before, args.before or '')
    if args.recordings:
        report_recording_builds(measure_recording_builds(args.data, 2 if args.quick else 5))
    t, p, q, _ = load(args.data)
    reps = 2 if args.quick else 5
    calls = 300 if args.quick else 2000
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
