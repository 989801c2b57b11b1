"""
Memory of the node's sources over a long feed (issue 9): bytes per source against the samples held.

Feeds ``SourceState`` (the node's store, no ROS) the way the node's callbacks do, one sample at
a time at ``--rate-hz`` through its window, for ``--feed-s`` of simulated time, and prints every
``--every-s``: samples held, the buffer's capacity, the bytes the source holds
(``SourceState.nbytes``: the buffer at its whole capacity, the method's segments) and, as the
anchor in the same run, the bytes of the held samples themselves (64 per sample: stamp,
position, quaternion), with their ratio; and the process's RSS growth per source. ``--sources``
feeds several sources round robin (RSS is per process, so more sources make it readable).
``--covariance`` gives every sample a covariance (36 doubles more: the anchor is then 352 bytes
a sample).

Usage: ``python3 benchmarks/bench_trust_memory.py [--rate-hz 1000] [--feed-s 300] ...``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pose_interp.config import SourceConfig
from pose_interp.core import so3
from pose_interp.store import SourceState

NS_PER_S = 1_000_000_000
T0_NS = 1_700_000_000 * NS_PER_S
BYTES_PER_SAMPLE = 8 + 3 * 8 + 4 * 8  # stamp, position, quaternion


def rss_bytes() -> int:
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')


def motion(k: np.ndarray, rate_hz: float):
    s = k / rate_hz
    p = np.stack([np.sin(0.3 * s), np.cos(0.2 * s), 0.1 * np.sin(0.7 * s)], axis=1)
    q = so3.exp(np.stack([0.4 * np.sin(0.5 * s), 0.3 * np.cos(0.4 * s), 0.8 * s], axis=1))
    return p.tolist(), q.tolist()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--rate-hz', type=float, default=1000.0)
    parser.add_argument('--feed-s', type=float, default=300.0)
    parser.add_argument('--every-s', type=float, default=30.0)
    parser.add_argument('--window-s', type=float, default=30.0)
    parser.add_argument('--sources', type=int, default=1)
    parser.add_argument('--method', default='spline')
    parser.add_argument('--covariance', action='store_true',
                        help='every sample with a (diagonal) covariance')
    args = parser.parse_args()
    cov = tuple(np.diag([1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5]).ravel().tolist()) \
        if args.covariance else None
    per_sample = BYTES_PER_SAMPLE + (36 * 8 if cov else 0)
    config = SourceConfig(name='a', topic='/a', window_s=args.window_s,
                          method=args.method).validate()
    states = [SourceState(config) for _ in range(args.sources)]
    step_ns = int(round(NS_PER_S / args.rate_hz))
    n = int(args.feed_s * args.rate_hz)
    every = int(args.every_s * args.rate_hz)
    block = 10_000
    rss0 = rss_bytes()
    wall0 = time.perf_counter()
    print(f'# {args.sources} source(s), {args.method}, {args.rate_hz:g} Hz, window '
          f'{args.window_s:g} s, {args.feed_s:g} s fed{", covariances" if cov else ""}; '
          f'{per_sample} bytes a sample; load average '
          f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    print(f'{"fed_s":>7} {"held":>7} {"capacity":>8} {"bytes/src":>10} {"samples B":>10} '
          f'{"ratio":>6} {"buffer":>7} {"segment":>8} {"rss/src MiB":>11}')
    worst = 0.0
    for b0 in range(0, n, block):
        k = np.arange(b0, min(b0 + block, n))
        p, q = motion(k, args.rate_hz)
        t = (T0_NS + k * step_ns).tolist()
        for i in range(len(t)):
            for state in states:
                state.add(t[i], p[i], q[i], 'world', covariance=cov)
            done = b0 + i + 1
            if done % every == 0:
                state = states[0]
                held = len(state)
                samples_b = held * per_sample
                total = state.nbytes
                spline = state.spline()
                buffer_b = spline.capacity * per_sample
                ratio = total / samples_b
                if done >= int(2 * args.window_s * args.rate_hz):
                    worst = max(worst, ratio)
                rss = (rss_bytes() - rss0) / args.sources / 2 ** 20
                print(f'{done / args.rate_hz:7.0f} {held:7d} {spline.capacity:8d} {total:10d} '
                      f'{samples_b:10d} {ratio:6.2f} {buffer_b / samples_b:7.2f} '
                      f'{(total - buffer_b) / samples_b:8.2f} {rss:11.1f}', flush=True)
    print(f'# worst bytes / samples held after two windows: {worst:.2f} (target ~1.5); '
          f'{n * args.sources / (time.perf_counter() - wall0):.0f} samples/s fed')


if __name__ == '__main__':
    main()
