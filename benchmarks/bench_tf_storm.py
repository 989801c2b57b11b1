"""
TF storms: one ``/tf`` message naming many new frames, and many names over time (issue 20).

Run: ``.venv/bin/python benchmarks/bench_tf_storm.py`` (LOCALHOST discovery, a claimed
``ROS_DOMAIN_ID`` as in ``make bench``). Run with another checkout's venv to measure that
checkout (``/work/main/.venv/bin/python benchmarks/bench_tf_storm.py``): the node, the package
and the in-process part are that venv's; options the older node lacks are left out. Prints:

- take: the time the TF tree takes to take N new frames (500, 1000, 2000, 4000) in one message,
  in-process, with a ``chain`` source configured: the work the node does under its lock (before
  issue 20 in one hold; after it in steps of 64 transforms; since the compiled reader in chunks
  of 16, ``FrameViews.add_tf_chunk``), the same calls the TF callback makes;
- read: reading one serialized message of N transforms into the tuples the tree takes (the
  struct reader of ros/cdr.py, or the compiled one where the checkout has it);
- storm: the node as a process (sources: an Odometry-like 200 Hz PoseStamped ``odom``,
  ``odom -> base_link``, and a chain ``cam`` ``odom -> camera`` through a static
  ``base_link -> camera``), ``--storms`` messages of N new frames each (new names), 3 s apart
  from 2 s into the stream; the
  samples of ``odom`` lost (published minus held, after the node drained), and the latency of
  one-stamp ``get_pose`` calls on ``cam`` made every 10 ms: in the first second from the storm
  on, and (the anchors) before the storm and after that second; with the budgets raised to take
  every frame, and (after issue 20) with the default budgets; the node's own "taken in" log line
  where it has one;
- names: 6000 new names in 30 s (200 messages of 30), the node's RSS before, after, after
  ``/reset``, and after as many other names again (memory freed by the reset is reused), and
  the frames its tree holds.

Each figure comes with ``/proc/loadavg``: the machine is shared, compare within one run.
"""

from __future__ import annotations

import argparse
import gc
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

from _dds import isolate_dds  # noqa: E402  (benchmarks/_dds.py)
import numpy as np

_DOMAIN_LOCK = isolate_dds()

NS = 1_000_000_000
T0_NS = 1_700_000_000 * NS
SIZES = (500, 1000, 2000, 4000)
STREAM_HZ = 200.0
STORM_AT_S = 2.0
STORM_EVERY_S = 3.0
CALL_EVERY_S = 0.01
NODE_EXE = Path(sys.executable).parent / 'pose_interp_node'
PROCESS_TIMEOUT_S = 600
TARGET_P99_MS = 10.0
RAISED = 20000


def load() -> str:
    with open('/proc/loadavg') as f:
        return ' '.join(f.read().split()[:3])


def has_budgets() -> bool:
    from pose_interp.config import NodeConfig
    return hasattr(NodeConfig, 'tf_max_frames')


# ---------------------------------------------------------------------------------------------
# take: in-process

def take_seconds(n: int) -> float:
    from pose_interp.config import SourceConfig
    from pose_interp.frame_views import FrameViews
    from pose_interp.store import SourceState

    configs = [SourceConfig(name='odom', topic='/odom', type='PoseStamped', parent_frame='odom',
                            child_frame='base_link'),
               SourceConfig(name='cam', type='chain', parent_frame='odom', child_frame='camera')]
    states = {'odom': SourceState(configs[0])}
    kwargs = {}
    if has_budgets():
        from pose_interp.frame_views import TfLimits
        kwargs['tf_limits'] = TfLimits(RAISED, RAISED)
    views = FrameViews(configs, states, 'spline', **kwargs)
    views.add_tf('base_link', 'camera', T0_NS, (0.1, 0.0, 0.2), (0.0, 0.0, 0.0, 1.0), True)
    p, q = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    gc.collect()  # the previous size's garbage is not this one's time
    start = time.perf_counter()
    if hasattr(views, 'add_tf_chunk'):  # the TF callback's calls since the chunks
        batch = views.tf_batch()
        rows = [(T0_NS, p, q, 'base_link', f'storm_{i}') for i in range(n)]
        for i in range(0, n, 16):
            views.add_tf_chunk(rows[i:i + 16], False, batch)
            views.end_tf_step(batch)
        views.end_tf_message(batch)
        return time.perf_counter() - start
    if hasattr(views, 'tf_batch'):
        batch = views.tf_batch()
        for i in range(n):
            views.add_tf('base_link', f'storm_{i}', T0_NS, p, q, False, batch)
            if i % 64 == 63:
                views.end_tf_step(batch)
        views.end_tf_step(batch)
    else:
        for i in range(n):
            views.add_tf('base_link', f'storm_{i}', T0_NS, p, q, False)
    return time.perf_counter() - start


def read_seconds(n: int) -> float:
    """Reading one serialized message of ``n`` transforms into the tuples the tree takes."""
    from rclpy.serialization import serialize_message

    from pose_interp.ros import cdr
    from pose_interp.ros import conversions as conv
    data = serialize_message(conv.tf_message_type()(transforms=[
        conv.transform_stamped(T0_NS, 'base_link', f'storm_{i}', (0.0, 0.0, 0.0),
                               (0.0, 0.0, 0.0, 1.0)) for i in range(n)]))
    best = float('inf')
    for _ in range(3):
        start = time.perf_counter()
        if hasattr(cdr, 'TfMessageReader'):  # checked whole, then read a step at a time
            reader = cdr.TfMessageReader(data)
            while reader.left:
                reader.take(16)
        else:
            cdr.read_tf_message(data)
        best = min(best, time.perf_counter() - start)
    return best


# ---------------------------------------------------------------------------------------------
# the node as a process

class Node:
    """``pose_interp_node`` with a parameter file; its stderr lines collected."""

    def __init__(self, params: str) -> None:
        path = Path(tempfile.mkdtemp(prefix='bench_tf_storm_')) / 'params.yaml'
        path.write_text(params)
        self.proc = subprocess.Popen([str(NODE_EXE), '--ros-args', '--params-file', str(path)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True, env=dict(os.environ))
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())

    def rss_mib(self) -> float:
        with open(f'/proc/{self.proc.pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024
        return float('nan')

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def node_params(budgets: tuple[int, int] | None, diagnostics_hz: float = 2.0) -> str:
    text = ('pose_interp:\n  ros__parameters:\n    sources: [odom, cam]\n'
            f'    diagnostics_rate_hz: {diagnostics_hz}\n'
            # each storm's "taken in" line (3 s apart) gets through the throttle
            '    warn_throttle_s: 1.0\n')
    if budgets is not None:
        text += (f'    tf_max_frames: {budgets[0]}\n'
                 f'    tf_max_new_frames_per_message: {budgets[1]}\n')
    return text + ('    odom:\n      topic: /storm/odom\n      method: linear\n'
                   '      window_s: 600.0\n      parent_frame: odom\n'
                   '      child_frame: base_link\n'
                   '    cam:\n      type: chain\n      parent_frame: odom\n'
                   '      child_frame: camera\n')


class Client:
    """The bench's node: publishers, the service client, the diagnostics."""

    def __init__(self, rclpy, name: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from tf2_msgs.msg import TFMessage

        from pose_interp.ros.client import PoseInterpClient, wait_for
        from pose_interp.ros.qos import tf_profile, tf_static_profile

        self.context = Context()
        rclpy.init(context=self.context)
        self.rclpy = rclpy
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.client = PoseInterpClient(self.node, self.executor)
        self.client.wait_for_services(60.0)
        self.reports = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.reports.append, 10)
        self.odom = self.node.create_publisher(
            PoseStamped, '/storm/odom', QoSProfile(depth=20000,
                                                  reliability=ReliabilityPolicy.RELIABLE))
        self.tf = self.node.create_publisher(TFMessage, '/tf', tf_profile(100))
        self.static = self.node.create_publisher(TFMessage, '/tf_static', tf_static_profile())
        wait_for(self.executor, lambda: self.odom.get_subscription_count() > 0
                 and self.tf.get_subscription_count() > 0
                 and self.static.get_subscription_count() > 0, 60.0, 'the node subscribed')
        self.wait_for = wait_for

    def tf_message(self, t_ns: int, edges):
        from tf2_msgs.msg import TFMessage

        from pose_interp.ros import conversions as conv
        return TFMessage(transforms=[conv.transform_stamped(t_ns, a, b, (0.0, 0.0, 0.0),
                                                            (0.0, 0.0, 0.0, 1.0))
                                     for a, b in edges])

    def report(self) -> dict:
        """A ``/diagnostics`` report published after now: ``{status name: {key: value}}``."""
        from pose_interp.ros import conversions as conv
        now_ns = self.node.get_clock().now().nanoseconds
        self.wait_for(self.executor, lambda: self.reports and conv.stamp_to_ns(
            self.reports[-1].header.stamp) > now_ns, 60.0, 'a diagnostics report')
        return {s.name.split(': ', 1)[1]: {kv.key: kv.value for kv in s.values}
                for s in self.reports[-1].status}

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def storm_run(rclpy, n: int, budgets, stream_s: float, storms: int) -> dict:
    from pose_interp.ros import conversions as conv

    node = Node(node_params(budgets))
    bench = None
    try:
        bench = Client(rclpy, f'bench_tf_storm_{n}')
        bench.static.publish(bench.tf_message(T0_NS, [('base_link', 'camera')]))
        stream_s = max(stream_s, STORM_AT_S + STORM_EVERY_S * storms + 2.0)
        samples = int(stream_s * STREAM_HZ)
        t_ns = T0_NS + (np.arange(samples) * (NS / STREAM_HZ)).astype(np.int64)
        sent: list[float] = []

        def stream():
            start = time.perf_counter()
            for i in range(samples):
                due = start + i / STREAM_HZ
                pause = due - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
                bench.odom.publish(conv.pose_stamped(int(t_ns[i]), 'odom',
                                                     (0.01 * i, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
        thread = threading.Thread(target=stream)
        messages = [bench.tf_message(int(t_ns[0]), [('base_link', f'storm_{k}_{i}')
                                                   for i in range(n)]) for k in range(storms)]
        t_ask = int(t_ns[50])
        thread.start()
        calls = []  # (start since the stream began, seconds, success)
        began = time.perf_counter()
        while thread.is_alive():
            now = time.perf_counter() - began
            if len(sent) < storms and now >= STORM_AT_S + STORM_EVERY_S * len(sent):
                sent.append(now)
                bench.tf.publish(messages[len(sent) - 1])
            t0 = time.perf_counter()
            response = bench.client.get_pose('cam', [t_ask], timeout_s=600.0)
            calls.append((t0 - began, time.perf_counter() - t0, response.success))
            time.sleep(CALL_EVERY_S)
        thread.join()
        # drained: the last sample held, or nothing more arriving
        last = int(t_ns[-1])
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            if bench.client.get_pose('odom', [last]).status[0] == 0:
                break
            time.sleep(0.1)
        report = bench.report()
        source = report.get('source odom', {})
        tree = report.get('tf tree', {})
        first = sent[0] if sent else float('inf')
        before = [c[1] for c in calls if 0.5 < c[0] < first]
        # the first second from each storm on (a call that waited behind it started there)
        during = [c[1] for c in calls if any(s <= c[0] < s + 1.0 for s in sent)]
        after = [c[1] for c in calls if c[0] >= first
                 and not any(s <= c[0] < s + 1.0 for s in sent)]
        # "taken in W ms" (wall time in the node); since the steps between the samples also
        # "(N steps, L ms under the lock, the longest S ms": shown as "W (L, S)"
        found = [m for line in node.lines for m in [re.search(
            r'taken in ([0-9.]+) ms(?: \((\d+) steps, ([0-9.]+) ms under the lock, the longest '
            r'([0-9.]+) ms)?', line)] if m]
        taken = ', '.join(m.group(1) + (f' ({m.group(3)}, {m.group(4)})' if m.group(2) else '')
                          for m in found)
        return {
            'n': n, 'published': samples, 'held': int(source.get('samples_held', -1)),
            'lost_counted': source.get('lost', '?'), 'frames': tree.get('frames', '?'),
            'dropped': sum(int(v) for k, v in tree.items() if k.startswith('drops_')
                           and 'budget' in k),
            'anchor_p99_ms': float(np.percentile(before, 99) * 1e3) if before else float('nan'),
            'p50_ms': float(np.percentile(during, 50) * 1e3) if during else float('nan'),
            'p99_ms': float(np.percentile(during, 99) * 1e3) if during else float('nan'),
            'max_ms': max(during) * 1e3 if during else float('nan'), 'calls': len(during),
            'after_p99_ms': float(np.percentile(after, 99) * 1e3) if after else float('nan'),
            'failed': sum(1 for c in calls if not c[2] and c[0] >= first),
            'taken_ms': taken, 'load': load(),
        }
    finally:
        if bench is not None:
            bench.close()
        node.stop()


def names_run(rclpy, budgets, names: int, seconds: float) -> dict:
    node = Node(node_params(budgets))
    bench = None
    try:
        bench = Client(rclpy, 'bench_tf_names')
        time.sleep(1.0)
        rss_start = node.rss_mib()
        per_message = 30
        messages = names // per_message

        def publish_names(prefix: str) -> None:
            start = time.perf_counter()
            for k in range(messages):
                due = start + k * seconds / messages
                while time.perf_counter() < due:
                    bench.executor.spin_once(timeout_sec=0.005)
                bench.tf.publish(bench.tf_message(T0_NS + k * NS // 10, [
                    ('base_link', f'{prefix}_{k}_{j}') for j in range(per_message)]))
            time.sleep(2.0)
        publish_names('name')
        tree = bench.report().get('tf tree', {})
        rss_after = node.rss_mib()
        ok = bench.client.reset().success
        time.sleep(2.0)
        rss_reset = node.rss_mib()
        tree_reset = bench.report().get('tf tree', {})
        # as many other names again: freed memory is reused (RSS stays) or the tree leaks
        publish_names('again')
        rss_again = node.rss_mib()
        return {'rss_start': rss_start, 'rss_after': rss_after, 'rss_reset': rss_reset,
                'rss_again': rss_again, 'reset_ok': ok, 'frames_after': tree.get('frames', '?'),
                'frames_reset': tree_reset.get('frames', '?'), 'load': load()}
    finally:
        if bench is not None:
            bench.close()
        node.stop()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--sizes', type=int, nargs='+', default=list(SIZES))
    parser.add_argument('--stream-s', type=float, default=8.0,
                        help='length of the 200 Hz stream around each storm (s)')
    parser.add_argument('--storms', type=int, default=3,
                        help=f'storms per node run, {STORM_EVERY_S:g} s apart (new names each)')
    parser.add_argument('--names', type=int, default=6000)
    parser.add_argument('--names-s', type=float, default=30.0)
    parser.add_argument('--skip', nargs='*', default=(), choices=('take', 'storm', 'names'))
    args = parser.parse_args()
    budgets = has_budgets()
    import pose_interp
    print(f'pose_interp from {Path(pose_interp.__file__).parents[1]} '
          f'(budgets: {"yes" if budgets else "no"}); load {load()}')
    if 'take' not in args.skip:
        for n in args.sizes:
            seconds = take_seconds(n)
            print(f'take: {n} new frames in one message: {seconds * 1e3:.1f} ms '
                  f'({seconds / n * 1e6:.1f} us a frame); load {load()}')
            seconds = read_seconds(n)
            print(f'read: {n} transforms from the serialized message: {seconds * 1e3:.2f} ms '
                  f'(best of 3; {seconds / n * 1e6:.2f} us a transform); load {load()}')
    if 'storm' in args.skip and 'names' in args.skip:
        return 0
    if not NODE_EXE.exists():
        print(f'error: {NODE_EXE} not installed (run make setup)', file=sys.stderr)
        return 1
    import rclpy
    if 'storm' not in args.skip:
        runs = [('raised' if budgets else 'unbounded', (RAISED, RAISED) if budgets else None)]
        if budgets:
            runs.append(('defaults', None))
        for label, bounds in runs:
            for n in args.sizes:
                r = storm_run(rclpy, n, bounds, args.stream_s, args.storms)
                taken = (f', node: taken in {r["taken_ms"]} ms (wall; where given, in '
                         f'parentheses: under the lock, the longest step)'
                         if r['taken_ms'] else '')
                print(f'storm ({label}): {args.storms} x {n} new frames: odom lost '
                      f'{r["published"] - r["held"]} of {r["published"]} (counted '
                      f'{r["lost_counted"]}); get_pose 1 stamp '
                      f'in the 1 s from each storm on: {r["calls"]} calls, p50 {r["p50_ms"]:.1f} '
                      f'ms, p99 {r["p99_ms"]:.1f} ms (target <= {TARGET_P99_MS:g}), max '
                      f'{r["max_ms"]:.1f} ms; {r["failed"]} failed from the first on; anchors: '
                      f'p99 before the first {r["anchor_p99_ms"]:.1f} ms, outside those seconds '
                      f'{r["after_p99_ms"]:.1f} ms; tree {r["frames"]} frames, '
                      f'{r["dropped"]} dropped by the budgets{taken}; load {r["load"]}')
    if 'names' not in args.skip:
        runs = [('defaults', None)] + ([('raised', (RAISED, RAISED))] if budgets else [])
        for label, bounds in runs:
            r = names_run(rclpy, bounds, args.names, args.names_s)
            print(f'names ({label}): {args.names} new names in {args.names_s:g} s: RSS '
                  f'{r["rss_start"]:.1f} -> {r["rss_after"]:.1f} MiB '
                  f'(+{r["rss_after"] - r["rss_start"]:.1f}), after /reset {r["rss_reset"]:.1f} '
                  f'MiB, after as many other names again {r["rss_again"]:.1f} MiB; tree '
                  f'{r["frames_after"]} frames, {r["frames_reset"]} after /reset; '
                  f'load {r["load"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
