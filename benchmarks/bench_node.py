"""
The node's service latency and input rate, between two processes on this machine.

Run: ``.venv/bin/python benchmarks/bench_node.py`` (LOCALHOST discovery; without
``$ROS_DOMAIN_ID`` it claims a free id the way ``make bench`` and the tests do, through
tools/ros_env.py). Prints, in one run:

- ``get_pose`` with 1 stamp: p50 / p99 over many calls after a warm-up (targets p50 <= 0.5 ms,
  p99 <= 2 ms), beside two anchors in a separate process measured in the same run, interleaved
  in blocks: a trivial ``std_srvs/Trigger`` and a trivial GetPose (a constant pose);
- ``get_pose`` with 1000 stamps in one call;
- samples published at 1 kHz on one source: how many the node holds (diagnostics) and its drops;
- the time from SIGINT to the node's exit.

The client waits with an ``executor.spin_once`` loop (rclpy 7.1.6's
``spin_until_future_complete`` is slow, see ``../shared/ROS_ON_PIP.md``).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np


def _isolate_dds():
    """Keep DDS local and, unless the caller chose a ROS_DOMAIN_ID, claim one (lock returned)."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'ROS_DOMAIN_ID' in os.environ:
        return None
    spec = importlib.util.spec_from_file_location(
        'pose_interp_tools_ros_env', Path(__file__).resolve().parents[1] / 'tools' / 'ros_env.py')
    ros_env = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ros_env)
    return ros_env.isolate(os.environ)


# Before rclpy is imported (in the functions below); held for the life of the process.
_DOMAIN_LOCK = _isolate_dds()

NS = 1_000_000_000
T0_NS = 1_700_000_000 * NS
WARMUP_CALLS = 300
TIMED_CALLS = 3000
BATCH_CALLS = 50
BATCH_STAMPS = 1000
FAST_RATE_HZ = 1000.0
FAST_SAMPLES = 5000
PROCESS_TIMEOUT_S = 120
TARGET_P50_MS = 0.5
TARGET_P99_MS = 2.0
ANCHOR_NOTE = ('anchor measured on this machine type (ROS_ON_PIP.md): custom service 0.28 ms '
               'p50 / 0.7-2.7 ms p99, Trigger 0.21 / 0.68 ms')

PARAMS = """pose_interp:
  ros__parameters:
    sources: [bench, fast]
    diagnostics_rate_hz: 2.0
    bench:
      topic: /bench/pose
      window_s: 60.0
      qos_depth: 5000
    fast:
      topic: /bench/fast
      window_s: 60.0
      qos_depth: 1000
"""


def serve_anchors() -> None:
    """
    The anchors, in their own process: a trivial Trigger service, and a trivial GetPose service.

    The trivial GetPose answers every stamp with one constant pose (no interpolation): the
    cost of the interface itself through rclpy, to set the node's figure beside.
    """
    from geometry_msgs.msg import PoseStamped
    from pose_interp_interfaces.srv import GetPose
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_srvs.srv import Trigger

    def answer(request, response):
        response.success = True
        return response

    def constant_pose(request, response):
        response.poses = [PoseStamped() for _ in request.stamps]
        response.status = [0] * len(request.stamps)
        response.success = True
        return response
    rclpy.init()
    node = rclpy.create_node('bench_trivial_anchors')
    node.create_service(Trigger, '/bench_trivial/trigger', answer)
    node.create_service(GetPose, '/bench_trivial/get_pose', constant_pose)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            node.destroy_node()
            rclpy.try_shutdown()
        except KeyboardInterrupt:
            pass


def percentiles_ms(samples_s) -> tuple[float, float]:
    a = np.asarray(samples_s) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def time_calls(executor, client, make_request, calls: int) -> list[float]:
    from pose_interp.ros.client import call
    out = []
    for _ in range(calls):
        request = make_request()
        start = time.perf_counter()
        response = call(executor, client, request, timeout_s=10.0)
        out.append(time.perf_counter() - start)
        if hasattr(response, 'success') and not response.success:
            raise RuntimeError(f'{client.srv_name} failed: {response.message}')
    return out


def node_side_ms(t_ns, p, q, stamps_1000) -> tuple[float, float, float]:
    """
    The node's own handling time of get_pose (in-process, no transport).

    Also the cost of turning a 1000-pose response from bytes into Python messages (what a
    Python client pays).
    """
    from pose_interp_interfaces.srv import GetPose
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message, serialize_message

    from pose_interp.node import PoseInterpNode
    from pose_interp.ros import conversions as conv

    ctx = Context()
    rclpy.init(context=ctx)
    node = PoseInterpNode(context=ctx, parameter_overrides=[
        Parameter('sources', value=['a']), Parameter('a.topic', value='/bench/in_process'),
        Parameter('a.window_s', value=60.0), Parameter('diagnostics_rate_hz', value=0.0)])
    try:
        state = node.sources['a']
        for i in range(len(t_ns)):
            state.add(int(t_ns[i]), tuple(p[i]), tuple(q[i]), 'world', None)
        one = GetPose.Request(source='a')
        one.stamps = [stamps_1000[len(stamps_1000) // 2]]
        many = GetPose.Request(source='a')
        many.stamps = stamps_1000
        for _ in range(50):
            node._on_get_pose(one, GetPose.Response())
        times_1 = []
        for _ in range(2000):
            start = time.perf_counter()
            node._on_get_pose(one, GetPose.Response())
            times_1.append(time.perf_counter() - start)
        times_many = []
        for _ in range(30):
            start = time.perf_counter()
            response = node._on_get_pose(many, GetPose.Response())
            times_many.append(time.perf_counter() - start)
        raw = serialize_message(response)
        times_de = []
        for _ in range(10):
            start = time.perf_counter()
            deserialize_message(raw, GetPose.Response)
            times_de.append(time.perf_counter() - start)
        del conv
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return (float(np.median(times_1)) * 1e3, float(np.median(times_many)) * 1e3,
            float(np.median(times_de)) * 1e3)


def stop(proc: subprocess.Popen) -> float:
    start = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return float('nan')
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--serve-trigger', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--calls', type=int, default=TIMED_CALLS)
    args = parser.parse_args()
    if args.serve_trigger:
        serve_anchors()
        return 0

    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from pose_interp_interfaces.srv import GetPose
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger

    from pose_interp.core import so3
    from pose_interp.ros import conversions as conv
    from pose_interp.ros.client import PoseInterpClient, wait_for

    node_exe = Path(sys.executable).parent / 'pose_interp_node'
    params = Path(tempfile.mkdtemp(prefix='bench_node_')) / 'bench.yaml'
    params.write_text(PARAMS)
    env = dict(os.environ)
    node_proc = subprocess.Popen(['timeout', '-k', '5', str(PROCESS_TIMEOUT_S), str(node_exe),
                                  '--ros-args', '--params-file', str(params)], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    trig_proc = subprocess.Popen(['timeout', '-k', '5', str(PROCESS_TIMEOUT_S), sys.executable,
                                  __file__, '--serve-trigger'], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    node = rclpy.create_node('bench_node_client')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(30.0)
        trigger = node.create_client(Trigger, '/bench_trivial/trigger')
        wait_for(executor, trigger.service_is_ready, 30.0, 'the trivial Trigger service')
        trivial_pose = node.create_client(GetPose, '/bench_trivial/get_pose')
        wait_for(executor, trivial_pose.service_is_ready, 30.0, 'the trivial GetPose service')

        # the node's own Trigger service (reset), before there is data to clear
        time_calls(executor, client.reset_client, Trigger.Request, WARMUP_CALLS)
        reset_s = time_calls(executor, client.reset_client, Trigger.Request, args.calls // 3)

        # 10 s of a smooth motion at 100 Hz into source 'bench'
        n = 1000
        t_ns = T0_NS + np.arange(n, dtype=np.int64) * (NS // 100)
        s = (t_ns - T0_NS) / NS
        p = np.stack([np.cos(s), np.sin(s), 0.1 * s], axis=1)
        q = so3.exp(np.stack([0.2 * np.sin(s), 0.1 * s, 0.5 * s], axis=1))
        pub = node.create_publisher(PoseStamped, '/bench/pose',
                                    QoSProfile(depth=5000,
                                               reliability=ReliabilityPolicy.RELIABLE))
        wait_for(executor, lambda: pub.get_subscription_count() > 0, 30.0, 'subscription')
        for i in range(n):
            pub.publish(conv.pose_stamped(int(t_ns[i]), 'world', p[i], q[i]))
        deadline = time.monotonic() + 30.0
        while list(client.get_pose('bench', [int(t_ns[-1])]).status) != [0]:
            if time.monotonic() > deadline:
                raise RuntimeError('the node did not receive the samples')
            executor.spin_once(timeout_sec=0.05)

        rng = np.random.default_rng(1)
        lo, hi = int(t_ns[n // 10]), int(t_ns[-n // 10])

        def one_stamp():
            request = GetPose.Request(source='bench')
            request.stamps = [conv.ns_to_stamp(int(rng.integers(lo, hi)))]
            return request

        def trigger_request():
            return Trigger.Request()

        batch_stamps = [conv.ns_to_stamp(int(x)) for x in np.sort(rng.integers(lo, hi,
                                                                               BATCH_STAMPS))]

        def batch():
            request = GetPose.Request(source='bench')
            request.stamps = batch_stamps
            return request

        time_calls(executor, client.get_pose_client, one_stamp, WARMUP_CALLS)
        time_calls(executor, trigger, trigger_request, WARMUP_CALLS)
        # interleave the two in blocks so that both see the same machine load
        time_calls(executor, trivial_pose, one_stamp, WARMUP_CALLS)
        pose_s, trig_s, trivial_s = [], [], []
        block = 250
        for _ in range(max(1, args.calls // block)):
            pose_s += time_calls(executor, client.get_pose_client, one_stamp, block)
            trig_s += time_calls(executor, trigger, trigger_request, block)
            trivial_s += time_calls(executor, trivial_pose, one_stamp, block)
        batch_s = time_calls(executor, client.get_pose_client, batch, BATCH_CALLS)

        # 1 kHz samples on one source, paced
        fast_pub = node.create_publisher(PoseStamped, '/bench/fast',
                                         QoSProfile(depth=1000,
                                                    reliability=ReliabilityPolicy.RELIABLE))
        wait_for(executor, lambda: fast_pub.get_subscription_count() > 0, 30.0, 'subscription')
        diag = []
        node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 10)
        period = 1.0 / FAST_RATE_HZ
        start = time.perf_counter()
        for i in range(FAST_SAMPLES):
            target = start + i * period
            while True:
                now = time.perf_counter()
                if now >= target:
                    break
                if target - now > 0.002:
                    executor.spin_once(timeout_sec=0.0)
                    time.sleep(0.0005)
            t = T0_NS + i * NS // 1000
            pub_p = (np.cos(i * 1e-3), np.sin(i * 1e-3), 0.0)
            fast_pub.publish(conv.pose_stamped(t, 'world', pub_p, (0.0, 0.0, 0.0, 1.0)))
        publish_s = time.perf_counter() - start
        held = dropped = None
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            for msg in diag[-3:]:
                for status in msg.status:
                    if status.name.endswith('source fast'):
                        values = {kv.key: kv.value for kv in status.values}
                        held = int(values['samples_held'])
                        dropped = sum(int(v) for k, v in values.items()
                                      if k.startswith('drops_'))
            if held == FAST_SAMPLES:
                break
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
        stop_s = stop(node_proc)
        stop(trig_proc)
        err = node_proc.stderr.read().decode(errors='replace') if node_proc.stderr else ''
    side_1, side_many, deser = node_side_ms(t_ns, p, q, batch_stamps)
    p50, p99 = percentiles_ms(pose_s)
    t50, t99 = percentiles_ms(trig_s)
    b50, b99 = percentiles_ms(batch_s)
    print(f'pose_interp node benchmark ({len(pose_s)} timed calls after {WARMUP_CALLS} warm-up, '
          'two processes, LOCALHOST)')
    print(f'  get_pose, 1 stamp        p50 {p50:.3f} ms  p99 {p99:.3f} ms   '
          f'(targets p50 <= {TARGET_P50_MS} ms, p99 <= {TARGET_P99_MS} ms: '
          f'{"met" if p50 <= TARGET_P50_MS and p99 <= TARGET_P99_MS else "NOT met"})')
    print(f'  std_srvs/Trigger (anchor) p50 {t50:.3f} ms  p99 {t99:.3f} ms   '
          f'(get_pose / Trigger p50: {p50 / t50:.2f}x)')
    c50, c99 = percentiles_ms(trivial_s)
    print(f'  trivial GetPose (anchor)  p50 {c50:.3f} ms  p99 {c99:.3f} ms   '
          f'(constant pose, same interface; node / trivial p50: {p50 / c50:.2f}x)')
    r50, r99 = percentiles_ms(reset_s)
    print(f'  node reset (its own Trigger) p50 {r50:.3f} ms  p99 {r99:.3f} ms')
    print(f'  get_pose, {BATCH_STAMPS} stamps     p50 {b50:.3f} ms  p99 {b99:.3f} ms   '
          '(target well under 10 ms)')
    print(f'  node-side handling (in-process, no transport): 1 stamp {side_1:.3f} ms, '
          f'{BATCH_STAMPS} stamps {side_many:.3f} ms; a Python client turning the '
          f'{BATCH_STAMPS}-pose answer into messages: {deser:.3f} ms')
    print(f'  {FAST_SAMPLES} samples at {FAST_RATE_HZ:.0f} Hz (published in {publish_s:.2f} s): '
          f'node holds {held}, drops {dropped} ({"no loss" if held == FAST_SAMPLES else "LOSS"})')
    print(f'  SIGINT to exit: {stop_s:.3f} s, exit code {node_proc.returncode}'
          + ('' if 'Traceback' not in err else ' (TRACEBACK on stderr)'))
    print(f'  {ANCHOR_NOTE}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
