#!/usr/bin/env python3
"""
Frame chains (``pose_interp.core.frames``) on the shared nav2 bag, beside their anchors.

1. Speed: one stamp through the chain ``map -> odom -> base_link -> left_wheel`` (three dynamic
   edges) with ``FrameGraph.pose_at`` (the one-stamp path) and ``FrameGraph.lookup`` (arrays,
   with and without the twist), beside the same three edges queried one by one with
   ``PoseSpline.pose_at`` in the same run; for each of ``linear`` and ``spline`` on every edge.
2. The staircase: ``map -> odom`` from AMCL is the same value republished at ~10 Hz, then a
   jump. The default ``spline`` against ``linear`` (tf2) on that edge at 1 kHz: how far the
   spline strays from lerp + slerp, and how far it leaves each bracket (its overshoot: the
   distance from the bracket's segment ``[p_i, p_i+1]``, which lerp never leaves), and the same
   for the whole chain ``map -> base_footprint``.

Per-call figures are medians over many calls; the machine may be shared, so compare the columns
of one run. Usage::

    python3 benchmarks/bench_frames.py [--data ../shared/data] [--calls 20000]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pose_interp.core import so3  # noqa: E402
from pose_interp.io.tf_tree import read_tf_tree  # noqa: E402

NAV2 = 'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap'
CHAIN = ('map', 'left_wheel')
DENSE_HZ = 1000.0
TWIST_MIN_CALLS = 100
NS = 1_000_000_000


def per_call_us(fn, stamps: list[int], calls: int) -> float:
    """Median wall time of ``fn(t)`` over ``calls`` calls cycling through ``stamps`` (us)."""
    out = []
    n = len(stamps)
    for k in range(calls):
        t = stamps[k % n]
        t0 = time.perf_counter_ns()
        fn(t)
        out.append(time.perf_counter_ns() - t0)
    return statistics.median(out) / 1e3


def speed(tree, calls: int, rng) -> None:
    print('1. one stamp through map -> odom -> base_link -> left_wheel (3 dynamic edges)')
    print(f'   median of {calls} calls ({max(TWIST_MIN_CALLS, calls // 40)} with the twist), '
          f'us per stamp')
    print(f'   {"method":<8} {"3 x PoseSpline.pose_at":>23} {"FrameGraph.pose_at":>19} '
          f'{"lookup (1 stamp)":>17} {"lookup + twist":>15} {"pose_at overhead":>17}')
    for method in ('linear', 'spline'):
        graph = tree.graph(method, lookup=CHAIN)
        edges = graph.edges_between(*CHAIN)
        splines = [e.spline for e in edges]
        lo = max(s.start_ns for s in splines)
        hi = min(s.end_ns for s in splines)
        stamps = rng.integers(lo, hi, size=4096).tolist()
        # The same stamps must be answered by every path (the check keeps the rows honest).
        t = stamps[0]
        p1, _, s1, _ = graph.pose_at(*CHAIN, t)
        p2 = graph.lookup(*CHAIN, t).p_xyz[0]
        assert s1 == graph.lookup(*CHAIN, t).status[0]
        assert s1 != 0 or np.allclose(p1, p2, atol=1e-12)
        a, b, c = splines

        def singles(t, a=a, b=b, c=c):
            a.pose_at(t)
            b.pose_at(t)
            c.pose_at(t)

        one = per_call_us(singles, stamps, calls)
        chain = per_call_us(lambda t: graph.pose_at(*CHAIN, t), stamps, calls)
        arr = per_call_us(lambda t: graph.lookup(*CHAIN, t), stamps, calls)
        # The twist takes the array path (velocities are vectorised only): fewer calls.
        tw = per_call_us(lambda t: graph.lookup(*CHAIN, t, with_twist=True), stamps,
                         max(TWIST_MIN_CALLS, calls // 40))
        print(f'   {method:<8} {one:>23.1f} {chain:>19.1f} {arr:>17.1f} {tw:>15.1f} '
              f'{chain - one:>+17.1f}')


def _segment_distance(p, a, b):
    """Distance from points ``p`` to the segments ``[a, b]`` (rows)."""
    d = b - a
    dd = np.einsum('ij,ij->i', d, d)
    u = np.where(dd > 0, np.einsum('ij,ij->i', p - a, d) / np.where(dd > 0, dd, 1.0), 0.0)
    u = np.clip(u, 0.0, 1.0)
    return np.linalg.norm(p - (a + u[:, None] * d), axis=1)


def staircase(tree) -> None:
    e = tree.edge('map', 'odom')
    t_u, first = np.unique(e.t_ns, return_index=True)
    moved = np.linalg.norm(np.diff(e.p_xyz[first], axis=0), axis=1) > 0
    print('\n2. the map -> odom staircase (AMCL): '
          f'{t_u.shape[0]} samples, {int(moved.sum())} steps with a change, '
          f'{int((~moved).sum())} repeats of the same value; largest jump '
          f'{1e3 * np.linalg.norm(np.diff(e.p_xyz[first], axis=0), axis=1).max():.1f} mm')
    graphs = {m: tree.graph(m, lookup=('map', 'base_footprint')) for m in ('linear', 'spline')}
    lin = graphs['linear'].edge('map', 'odom').spline
    spl = graphs['spline'].edge('map', 'odom').spline
    t_s = lin.t_ns
    dense = np.arange(int(t_s[0]), int(t_s[-1]), int(NS / DENSE_HZ), dtype=np.int64)
    pl, ql, sl = lin.evaluate_with_status(dense)
    ps, qs, ss = spl.evaluate_with_status(dense)
    ok = (sl == 0) & (ss == 0)
    i = np.searchsorted(t_s, dense[ok], side='right') - 1
    i = np.clip(i, 0, t_s.shape[0] - 2)
    held_p = lin.p_xyz
    flat = np.all(held_p[i] == held_p[i + 1], axis=1)
    dev = np.linalg.norm(ps[ok] - pl[ok], axis=1)
    out = _segment_distance(ps[ok], held_p[i], held_p[i + 1])
    ang = np.degrees(so3.angle_between(qs[ok], ql[ok]))
    print(f"   at {DENSE_HZ:.0f} Hz over the edge's {(t_s[-1] - t_s[0]) / NS:.1f} s "
          f'({int(ok.sum())} stamps where both give a pose):')
    print(f'   {"":<44} {"max":>8} {"p99":>8} {"mean":>8}')
    for label, x, unit in (('spline - linear, position (mm)', 1e3 * dev, 'mm'),
                           ('spline outside its bracket (overshoot, mm)', 1e3 * out, 'mm'),
                           ('  ... in brackets with no change (mm)', 1e3 * out[flat], 'mm'),
                           ('spline - linear, rotation (deg)', ang, 'deg')):
        if x.size:
            print(f'   {label:<44} {x.max():>8.2f} {np.percentile(x, 99):>8.2f} '
                  f'{x.mean():>8.3f}')
    worst = int(np.argmax(out))
    print(f'   worst overshoot at t = {int(dense[ok][worst])} ns, bracket {int(i[worst])} '
          f'({"no change" if flat[worst] else "a jump"} between its samples)')
    # The chain a user asks for: map -> base_footprint with spline everywhere, against the same
    # chain with map -> odom linear (--tf-edge-method 'map->odom:linear').
    mixed = tree.graph('spline', lookup=('map', 'base_footprint'),
                       edge_methods={('map', 'odom'): 'linear'})
    a = graphs['spline'].lookup('map', 'base_footprint', dense)
    b = mixed.lookup('map', 'base_footprint', dense)
    both = (a.status == 0) & (b.status == 0)
    d = 1e3 * np.linalg.norm(a.p_xyz[both] - b.p_xyz[both], axis=1)
    print(f'   chain map -> base_footprint, spline on every edge vs map->odom:linear: '
          f'max {d.max():.2f} mm, p99 {np.percentile(d, 99):.2f} mm over {int(both.sum())} '
          f'stamps')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    default = Path(os.environ.get('POSE_INTERP_DATA',
                                  Path(__file__).resolve().parents[2] / 'shared' / 'data'))
    parser.add_argument('--data', type=Path, default=default)
    parser.add_argument('--calls', type=int, default=20000)
    args = parser.parse_args()
    bag = args.data / NAV2
    if not bag.exists():
        print(f'bench_frames: {bag} not found (--data)', file=sys.stderr)
        return 2
    tree = read_tf_tree(bag)
    rng = np.random.default_rng(12)
    print(f'bench_frames: {bag}')
    speed(tree, args.calls, rng)
    staircase(tree)
    return 0


if __name__ == '__main__':
    sys.exit(main())
