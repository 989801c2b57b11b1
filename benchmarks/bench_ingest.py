"""
The node's per-sample ingest cost, in-process: its subscription callback and rclpy's path to it.

Run: ``.venv/bin/python benchmarks/bench_ingest.py`` (about a minute; LOCALHOST discovery, a
ROS domain of its own as in tools/ros_env.py). Prints, in one run, microseconds per sample:

- **callback**: the node's subscription callback as rclpy calls it (``callback(msg, info)``),
  called directly over scenario (a)'s stream (10 PoseStamped sources x 200 Hz, stamps on the
  node's clock, a 30 s window that fills and then trims), beside its parts: the message reader
  alone, and a callback that only counts (the anchor of ``tools/load_procs.py``);
- **read**: one serialized message of each pose type turned into the node's sample: by
  ``rclpy.serialization.deserialize_message`` and the object reader (what rclpy's take does
  when a subscription is not raw), by rosbags' ``deserialize_cdr``, and by ``ros/cdr.py``
  (what the node does: its subscriptions take bytes);
- **delivered**: samples published in bursts on 10 topics by a publisher node and taken by the
  node under the SingleThreadedExecutor it runs with (``spin_once`` until every sample
  arrived), beside the same with a counting node, and the counting node under rclpy's
  EventsExecutor: rclpy's take, deserialisation and wait set included.

The figures are medians of ``--repeats`` passes; the machine is shared, so read the ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from _dds import isolate_dds  # noqa: E402  (benchmarks/_dds.py)

# Before rclpy is imported; held for the life of the process.
_DOMAIN_LOCK = isolate_dds()

from geometry_msgs.msg import PoseStamped  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.node import PoseInterpNode  # noqa: E402

SOURCES = 10
RATE_HZ = 200.0
WINDOW_S = 30.0
NS_PER_S = 1_000_000_000
BURST = 500
DELIVERY_TIMEOUT_S = 60.0


def make_executor(kind: str, context: Context):
    """``'single'``: the SingleThreadedExecutor the node spins with; ``'events'``: rclpy's."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _params(prefix: str) -> list[Parameter]:
    names = [f's{i}' for i in range(SOURCES)]
    params = {'sources': names, 'diagnostics_rate_hz': 0.0}
    for name in names:
        params.update({f'{name}.topic': f'/{prefix}/{name}', f'{name}.type': 'PoseStamped',
                       f'{name}.window_s': WINDOW_S, f'{name}.qos': 'reliable',
                       f'{name}.qos_depth': 1000})
    return [Parameter(k, value=v) for k, v in params.items()]


def _messages(n_per_source: int, t0_ns: int) -> list[list[PoseStamped]]:
    step_ns = int(NS_PER_S / RATE_HZ)
    out = []
    for s in range(SOURCES):
        msgs = []
        for k in range(n_per_source):
            msg = PoseStamped()
            msg.header.frame_id = 'map'
            msg.header.stamp = conv.ns_to_stamp(t0_ns + k * step_ns)
            msg.pose.position.x = 0.01 * k + s
            msg.pose.position.y = 0.5
            msg.pose.orientation.z = 0.0
            msg.pose.orientation.w = 1.0
            msgs.append(msg)
        out.append(msgs)
    return out


def per_sample_us(fn, streams, infos) -> float:
    """Call ``fn(msg, info)`` over the streams interleaved; microseconds per call."""
    n = len(streams[0])
    start = time.perf_counter()
    for k in range(n):
        info = infos[k]
        for s in range(SOURCES):
            fn[s](streams[s][k], info)
    return 1e6 * (time.perf_counter() - start) / (n * SOURCES)


def bench_callback(context: Context, seconds: float, repeats: int) -> dict[str, float]:
    node = PoseInterpNode(context=context, parameter_overrides=_params('cb'))
    try:
        callbacks = [sub.callback for sub in node.inputs._subscriptions]
        n = int(seconds * RATE_HZ)
        figs: dict[str, list[float]] = {'callback': [], 'reader': [], 'counting': []}
        counts = [0]

        def counting(msg, info) -> None:
            counts[0] += 1
        readers = [conv.read_pose_stamped] * SOURCES

        def read(msg, info) -> None:
            conv.read_pose_stamped(msg)
        for r in range(repeats):
            # each pass a fresh stretch of time after the last, behind the node's clock
            now_ns = node.get_clock().now().nanoseconds
            t0_ns = now_ns - int((seconds + 1.0) * NS_PER_S)
            node.sources.clear()
            for counter in node.inputs.lost.values():
                counter.reset()
            streams = _messages(n, t0_ns)
            infos = [{'publication_sequence_number': r * n + k + 1, 'source_timestamp': 0,
                      'received_timestamp': 0, 'reception_sequence_number': k + 1}
                     for k in range(n)]
            figs['callback'].append(per_sample_us(callbacks, streams, infos))
            figs['reader'].append(per_sample_us([read] * SOURCES, streams, infos))
            figs['counting'].append(per_sample_us([counting] * SOURCES, streams, infos))
        del readers
        held = sum(len(state) for state in node.sources.values())
        drops = sum(sum(state.drops.values()) for state in node.sources.values())
        lost = sum(c.lost for c in node.inputs.lost.values())
        print(f'  last pass: held {held}, dropped {drops}, lost {lost} '
              f'({SOURCES} x {n} samples)')
        return {k: statistics.median(v) for k, v in figs.items()}
    finally:
        node.destroy_node()


class _Counter:
    def __init__(self, context: Context, prefix: str, raw: bool = False) -> None:
        self.node = rclpy.create_node('ingest_anchor', context=context)
        self.count = 0
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.subs = [self.node.create_subscription(PoseStamped, f'/{prefix}/s{i}', self._take,
                                                   qos, raw=raw) for i in range(SOURCES)]

    def _take(self, msg) -> None:
        self.count += 1


def bench_delivery(context: Context, kind: str, executor_kind: str,
                   repeats: int) -> float:
    """Microseconds per sample delivered through an executor, bursts of BURST a topic."""
    prefix = f'dl_{kind}_{executor_kind}'
    if kind == 'node':
        # the bursts' stamps run ahead of the clock
        node = PoseInterpNode(context=context, parameter_overrides=[
            *_params(prefix), Parameter('max_ahead_s', value=0.0)])
        target = node

        def taken() -> int:
            return sum(state.received for state in node.sources.values())
    else:
        counter = _Counter(context, prefix, raw=kind == 'anchor_raw')
        target = counter.node

        def taken() -> int:
            return counter.count
    executor = make_executor(executor_kind, context)
    executor.add_node(target)
    pub_node = rclpy.create_node('ingest_pub', context=context)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [pub_node.create_publisher(PoseStamped, f'/{prefix}/s{i}', qos)
            for i in range(SOURCES)]
    try:
        deadline = time.monotonic() + DELIVERY_TIMEOUT_S
        while any(p.get_subscription_count() == 0 for p in pubs):
            if time.monotonic() > deadline:
                raise RuntimeError('the subscriptions never matched')
            executor.spin_once(timeout_sec=0.05)
        figs = []
        t0_ns = target.get_clock().now().nanoseconds
        for r in range(repeats + 1):
            streams = _messages(BURST, t0_ns + r * BURST * int(NS_PER_S / RATE_HZ))
            before = taken()
            for k in range(BURST):
                for s in range(SOURCES):
                    pubs[s].publish(streams[s][k])
            goal = before + BURST * SOURCES
            start = time.perf_counter()
            deadline = time.monotonic() + DELIVERY_TIMEOUT_S
            while taken() < goal and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            elapsed = time.perf_counter() - start
            if taken() < goal:
                raise RuntimeError(f'{kind}/{executor_kind}: {goal - taken()} samples missing')
            if r:  # the first burst warms up
                figs.append(1e6 * elapsed / (BURST * SOURCES))
        return statistics.median(figs)
    finally:
        executor.shutdown()
        pub_node.destroy_node()
        target.destroy_node()


def bench_read(calls: int) -> list[tuple[str, float, float, float]]:
    """Microseconds to read one serialized message per type: rclpy, rosbags, ros/cdr.py."""
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore

    from pose_interp.ros import cdr
    store = get_typestore(Stores.ROS2_JAZZY)

    def us(fn) -> float:
        best = float('inf')
        for _ in range(3):
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            best = min(best, (time.perf_counter() - start) / calls)
        return best * 1e6
    rows = []
    for name, (msg_type, reader) in conv.MESSAGE_TYPES.items():
        msg = msg_type()
        msg.header.frame_id = 'map'
        if hasattr(msg, 'child_frame_id'):
            msg.child_frame_id = 'base_link'
        data = serialize_message(msg)
        fast = cdr.RAW_MESSAGE_TYPES[name][1]
        package = 'nav_msgs' if name == 'Odometry' else 'geometry_msgs'
        rows.append((name, us(lambda: reader(deserialize_message(data, msg_type))),
                     us(lambda: store.deserialize_cdr(data, f'{package}/msg/{name}')),
                     us(lambda: fast(data))))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seconds', type=float, default=40.0,
                        help='stream length per callback pass (s of 10 x 200 Hz; default 40)')
    parser.add_argument('--repeats', type=int, default=5)
    args = parser.parse_args()
    context = Context()
    rclpy.init(context=context)
    try:
        print(f'pose_interp ingest benchmark (load average '
              f'{" ".join(f"{x:.2f}" for x in os.getloadavg())})')
        cb = bench_callback(context, args.seconds, args.repeats)
        print(f'callback, us per sample (median of {args.repeats}; {SOURCES} x '
              f'{RATE_HZ:g} Hz, window {WINDOW_S:g} s):')
        print(f'  node callback {cb["callback"]:7.2f}   reader alone {cb["reader"]:6.2f}   '
              f'counting callback {cb["counting"]:6.2f}')
        print('read one serialized message into a sample, us (best of 3 x 20000):')
        print(f'  {"type":<26} {"rclpy + reader":>15} {"rosbags":>9} {"ros/cdr.py":>11}')
        for name, slow, rosbags_us, ours in bench_read(20_000):
            print(f'  {name:<26} {slow:15.2f} {rosbags_us:9.2f} {ours:11.2f}')
        print(f'delivered through an executor, us per sample (bursts of {BURST} a topic):')
        # the node's sample callbacks take message info, which the EventsExecutor does not give
        node_us = bench_delivery(context, 'node', 'single', args.repeats)
        anchor_us = bench_delivery(context, 'anchor', 'single', args.repeats)
        raw_us = bench_delivery(context, 'anchor_raw', 'single', args.repeats)
        events_us = bench_delivery(context, 'anchor', 'events', args.repeats)
        print(f'  SingleThreadedExecutor: node {node_us:7.2f}   counting node {anchor_us:7.2f}'
              f'   node - counting {node_us - anchor_us:7.2f}')
        print(f'  SingleThreadedExecutor: counting node taking bytes (raw=True, as the node does) '
              f'{raw_us:7.2f}')
        print(f'  EventsExecutor (spin_once): counting node {events_us:7.2f}')
        print(f'load average {" ".join(f"{x:.2f}" for x in os.getloadavg())} at the end')
    finally:
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
