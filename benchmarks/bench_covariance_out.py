"""
What ``with_covariance`` costs an answer: ``get_poses`` and ``get_pose``, with and without.

Both services of the node, with and without covariances, in one run.

A node in-process (real rclpy, no transport) holds one PoseWithCovarianceStamped source of
1000 samples (10 s at 100 Hz, a helix, a distinct covariance each, the default method); the
services' callbacks are timed directly (``PoseServices.get_poses``), then rclpy's serialisation
of each answer, and its size. The anchor is the same request without covariances, in the same
run: read the ratios (the machine is shared). Prints the load average at start and end.

With ``--before REF`` revision ``REF`` (e.g. ``main``, extracted and built by
``benchmarks/_before.py``) is measured first in a child process, then this tree: before and
after in the same run.

usage: .venv/bin/python tools/ros_env.py .venv/bin/python benchmarks/bench_covariance_out.py
    [--before main]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from _before import bench_tree, extracted, run_child
import numpy as np

# the tree measured: this one, or --before's revision (in a child process)
sys.path.insert(0, str(bench_tree()))

NS_PER_S = 1_000_000_000
T0_NS = 1_700_000_000 * NS_PER_S
SAMPLES = 1000
RATE_HZ = 100.0
STAMP_COUNTS = (1, 1000, 100_000)
REPEATS = {1: 2000, 1000: 50, 100_000: 5}


def helix(n: int, rate_hz: float, rng):
    from pose_interp.core import so3

    t_ns = T0_NS + (np.arange(n) * (NS_PER_S / rate_hz)).astype(np.int64)
    s = (t_ns - T0_NS) / NS_PER_S
    p = np.stack([np.cos(s), np.sin(s), 0.1 * s], axis=1)
    q = so3.exp(np.stack([0.2 * np.sin(s), 0.1 * s, 0.5 * s], axis=1))
    a = rng.normal(size=(n, 6, 6))
    cov = 1e-3 * a @ np.swapaxes(a, 1, 2) + 1e-4 * np.eye(6)
    return t_ns, p, q, 0.5 * (cov + np.swapaxes(cov, 1, 2))


def median_ms(work, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e3


def main() -> None:
    from pose_interp_interfaces.srv import GetPose, GetPoses
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from pose_interp.core.methods.base import Segment
    from pose_interp.ros import conversions as conv
    from pose_interp.ros.node import PoseInterpNode

    rng = np.random.default_rng(7)
    t_ns, p, q, cov = helix(SAMPLES, RATE_HZ, rng)
    import pose_interp

    print(f'load average (1, 5, 15 min) at start {" ".join(map(str, os.getloadavg()))} '
          f'({os.cpu_count()} cores); pose_interp from {os.path.dirname(pose_interp.__file__)}')
    ctx = Context()
    rclpy.init(context=ctx)
    node = PoseInterpNode(context=ctx, parameter_overrides=[
        Parameter('sources', value=['a']), Parameter('a.topic', value='/bench/cov'),
        Parameter('a.type', value='PoseWithCovarianceStamped'),
        Parameter('a.window_s', value=60.0), Parameter('diagnostics_rate_hz', value=0.0)])
    rows = []
    try:
        state = node.sources['a']
        for i in range(SAMPLES):
            state.add(int(t_ns[i]), tuple(p[i]), tuple(q[i]), 'world', None,
                      covariance=cov[i])
        services = node.pose_services
        for m in STAMP_COUNTS:
            stamps = np.sort(rng.integers(int(t_ns[0]), int(t_ns[-1]), m)).astype(np.int64)
            for with_cov in (False, True):
                packed = GetPoses.Request(source='a', stamps_ns=conv.int64_sequence(stamps),
                                          with_covariance=with_cov)
                answer = services.get_poses(packed, GetPoses.Response())
                if not answer.success:
                    # refused (max_request_s on a loaded machine): say so, keep measuring
                    print(f'{m} stamps, with_covariance={with_cov}: refused: {answer.message}')
                    rows.append((m, with_cov, float('nan'), float('nan'), 0, float('nan')))
                    continue
                handling = median_ms(lambda: services.get_poses(packed, GetPoses.Response()),
                                     REPEATS[m])
                out = median_ms(lambda: serialize_message(answer), max(3, REPEATS[m] // 10))
                size = len(serialize_message(answer))
                single_ms = float('nan')
                if m <= 1000:
                    one = GetPose.Request(source='a', with_covariance=with_cov)
                    one.stamps = [conv.ns_to_stamp(int(v)) for v in stamps]
                    single_ms = median_ms(lambda: services.get_pose(one, GetPose.Response()),
                                          max(3, REPEATS[m] // 5))
                rows.append((m, with_cov, handling, out, size, single_ms))
        # the code before: a scalar stamp's covariance through the segment's array path
        one = GetPose.Request(source='a', with_covariance=True)
        one.stamps = [conv.ns_to_stamp(int(rng.integers(int(t_ns[0]), int(t_ns[-1]))))]
        without = GetPose.Request(source='a', stamps=one.stamps)
        after_ms = median_ms(lambda: services.get_pose(one, GetPose.Response()), 2000)
        none_ms = median_ms(lambda: services.get_pose(without, GetPose.Response()), 2000)
        cls = type(state.spline()._live[0].seg)
        own = cls.__dict__.get('covariance_one')
        cls.covariance_one = Segment.covariance_one
        try:
            before_ms = median_ms(lambda: services.get_pose(one, GetPose.Response()), 2000)
        finally:
            if own is None:
                del cls.covariance_one
            else:
                cls.covariance_one = own
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    print(f'{"stamps":>7} {"cov":>5} {"get_poses ms":>13} {"x anchor":>9} {"serialise ms":>13} '
          f'{"bytes":>10} {"get_pose ms":>12} {"x anchor":>9}')
    base = {}
    for m, with_cov, handling, out, size, single_ms in rows:
        if not with_cov:
            base[m] = (handling, single_ms)
        ratio = handling / base[m][0]
        single_ratio = single_ms / base[m][1] if m in base and base[m][1] == base[m][1] else 0
        single = f'{single_ms:>12.3f} {single_ratio:>8.2f}x' if single_ms == single_ms else ''
        print(f'{m:>7} {"yes" if with_cov else "no":>5} {handling:>13.3f} {ratio:>8.2f}x '
              f'{out:>13.3f} {size:>10} {single}')
    print(f'one-stamp get_pose handling, ms: without covariance {none_ms:.4f}, with '
          f'{after_ms:.4f}, with through the array path (before) {before_ms:.4f}')
    print(f'load average (1, 5, 15 min) at end {" ".join(map(str, os.getloadavg()))}')


def cli() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--before', metavar='REF', default=None,
                        help='first measure revision REF (e.g. main) in a child process')
    args = parser.parse_args()
    if args.before:
        with extracted(args.before) as tree:
            out = run_child(__file__, [], tree) if tree is not None else None
            if out is not None:
                print(f'--- before: {args.before} ---')
                print(out.rstrip())
                print(f'--- after: {bench_tree()} ---')
    main()


if __name__ == '__main__':
    cli()
