"""
The processes around the node in the load benchmark and the fault tests, one role a process.

usage: python tools/load_procs.py ROLE [OPTIONS]   (ROLE: publish, client, anchor, bigcall)

- ``publish``: PoseStamped on each of ``--topics`` at ``--rate`` Hz (reliable), stamped with the
  wall clock, as a motion-capture driver does; waits for a subscriber on every topic first.
- ``client``: ``get_pose`` calls (1 stamp, just behind the wall clock) at ``--rate`` calls/s,
  open loop (a call at every tick, answered or not).
- ``anchor``: the benchmark's anchor, a trivial rclpy node: one callback per topic that only
  counts, its counts on ``/diagnostics`` (key ``received``), and a GetPose that answers a constant.
- ``bigcall``: sends one large ``get_pose`` and waits for ever (a test kills it mid-call).

Every role is bounded by ``--max-s`` (it exits by itself after that long). ``publish`` and
``client`` print one JSON line with their figures on stdout when they end; lines starting with
``#`` mark events (``# publishing``, ``# sent``) that the caller waits for. The environment (the
ROS domain, LOCALHOST discovery) is the caller's: benchmarks/bench_load.py and the tests set it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time

NS_PER_S = 1_000_000_000
# How long a publisher waits for a subscriber on every topic before giving up (exit 3).
MATCH_WAIT_S = 60.0
# After its last sample a reliable publisher waits this long for every sample to be acked.
ACK_WAIT_S = 20.0
# The pacing loop sleeps this long when nothing is due (finer sleeps cost CPU for no gain).
PACE_SLEEP_S = 0.0005
# At most this many samples per topic in one catch-up burst (a publisher that fell behind).
MAX_BURST = 50
EXIT_NO_MATCH = 3
# bigcall spins this long after sending before it says '# sent' (the node now takes and answers
# a 100k-stamp get_pose within 0.3 s: the kill came after the answer and the marker never).
BIGCALL_SPIN_S = 0.05
# The anchor reports its counts at this rate.
ANCHOR_REPORT_HZ = 1.0


def _bound(max_s: float) -> None:
    """Exit the process after ``max_s`` seconds whatever it is doing (a bound, not a timeout)."""
    def leave():
        time.sleep(max_s)
        print(f'# bound of {max_s} s reached', file=sys.stderr, flush=True)
        sys.stdout.flush()
        import os
        os._exit(4)
    threading.Thread(target=leave, daemon=True).start()


def _wait_until(start_at: float) -> float:
    """Sleep until the wall-clock time ``start_at`` (0: now); returns how late it is then (s)."""
    if start_at > 0:
        time.sleep(max(0.0, start_at - time.time()))
        return max(0.0, time.time() - start_at)
    return 0.0


def _pose_at(msg, t_ns: int, phase: float) -> None:
    """Fill ``msg`` with a slow helix at ``t_ns`` (a smooth motion, a turning yaw)."""
    s = (t_ns % (3600 * NS_PER_S)) / NS_PER_S + phase
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, NS_PER_S)
    pos = msg.pose.position
    pos.x, pos.y, pos.z = math.cos(0.5 * s), math.sin(0.5 * s), 0.01 * (s % 100.0)
    half = 0.25 * s
    ori = msg.pose.orientation
    ori.x, ori.y, ori.z, ori.w = 0.0, 0.0, math.sin(half), math.cos(half)


def publish(args) -> int:
    from geometry_msgs.msg import PoseStamped
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    topics = [t for t in args.topics.split(',') if t]
    rclpy.init()
    node = rclpy.create_node(args.name)
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
    pubs = [node.create_publisher(PoseStamped, t, profile) for t in topics]
    deadline = time.monotonic() + MATCH_WAIT_S
    while not all(p.get_subscription_count() > 0 for p in pubs):
        if time.monotonic() > deadline:
            missing = [t for t, p in zip(topics, pubs) if p.get_subscription_count() == 0]
            print(f'no subscriber on {missing} after {MATCH_WAIT_S} s', file=sys.stderr)
            return EXIT_NO_MATCH
        time.sleep(0.05)
    msgs = [PoseStamped() for _ in topics]
    for m in msgs:
        m.header.frame_id = 'world'
    counts = [0] * len(topics)
    period_s = 1.0 / args.rate
    late_s = _wait_until(args.start_at)
    print('# publishing', flush=True)
    start = time.perf_counter()
    end = start + args.duration if args.duration > 0 else math.inf
    behind_max = 0
    while True:
        now = time.perf_counter()
        if now >= end:
            break
        due = int((now - start) / period_s) + 1
        behind = due - counts[0]
        if behind <= 0:
            time.sleep(PACE_SLEEP_S)
            continue
        behind_max = max(behind_max, behind)
        for _ in range(min(behind, MAX_BURST)):
            t_ns = time.time_ns()
            for k, (pub, msg) in enumerate(zip(pubs, msgs)):
                _pose_at(msg, t_ns, 0.1 * k)
                pub.publish(msg)
                counts[k] += 1
    elapsed = time.perf_counter() - start
    print('# published', flush=True)
    acked = all(p.wait_for_all_acked(Duration(seconds=ACK_WAIT_S)) for p in pubs)
    print(json.dumps({'published': dict(zip(topics, counts)), 'elapsed_s': elapsed,
                      'rate_hz': args.rate, 'achieved_hz': counts[0] / elapsed,
                      'max_behind': behind_max, 'acked': acked, 'late_s': late_s}),
          flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def client(args) -> int:
    from pose_interp_interfaces.srv import GetPose
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from pose_interp.ros import conversions as conv
    from pose_interp.ros.client import SPIN_STEP_S, wait_for
    from pose_interp.ros.qos import service_profile

    sources = [s for s in args.sources.split(',') if s]
    rclpy.init()
    node = rclpy.create_node(args.name)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    service = node.create_client(GetPose, args.service, qos_profile=service_profile())
    wait_for(executor, service.service_is_ready, MATCH_WAIT_S, args.service)
    behind_ns = int(args.behind_s * NS_PER_S)
    latencies_s, statuses, timeouts, failures = [], {}, 0, 0
    period_s = 1.0 / args.rate
    # Open loop: a call goes out at every tick whether or not the ones before were answered
    # (a caller on a timer does this), so the offered rate does not sag when answers are slow.
    pending = {}

    def answered(future):
        nonlocal failures
        t0 = pending.pop(id(future), None)
        if t0 is None or future.cancelled():
            return
        latencies_s.append(time.perf_counter() - t0)
        response = future.result()
        if not response.success:
            failures += 1
        for code in response.status:
            statuses[int(code)] = statuses.get(int(code), 0) + 1
    futures = []
    late_s = _wait_until(args.start_at)
    print('# calling', flush=True)
    start = time.perf_counter()
    n = 0
    while True:
        now = time.perf_counter()
        if now - start >= args.duration:
            break
        due = start + n * period_s
        if now < due:
            executor.spin_once(timeout_sec=min(PACE_SLEEP_S, due - now))
            continue
        request = GetPose.Request(source=sources[n % len(sources)])
        request.stamps = [conv.ns_to_stamp(time.time_ns() - behind_ns)]
        n += 1
        future = service.call_async(request)
        pending[id(future)] = time.perf_counter()
        future.add_done_callback(answered)
        futures.append(future)
    deadline = time.monotonic() + args.call_timeout_s
    while pending and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=SPIN_STEP_S)
    for future in futures:
        if not future.done():
            service.remove_pending_request(future)
            timeouts += 1
    elapsed = time.perf_counter() - start
    ms = sorted(x * 1e3 for x in latencies_s)

    def pct(q):
        return ms[min(len(ms) - 1, int(q * len(ms)))] if ms else float('nan')
    print(json.dumps({'calls': n, 'answered': len(ms), 'timeouts': timeouts,
                      'failures': failures, 'statuses': statuses, 'elapsed_s': elapsed,
                      'p50_ms': pct(0.50), 'p99_ms': pct(0.99),
                      'max_ms': ms[-1] if ms else float('nan'), 'late_s': late_s}), flush=True)
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def anchor(args) -> int:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped
    from pose_interp_interfaces.srv import GetPose
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from pose_interp.ros.qos import service_profile

    topics = [t for t in args.topics.split(',') if t]
    rclpy.init()
    node = rclpy.create_node(args.name)
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
    counts = {t: 0 for t in topics}

    def counter(topic):
        def count(msg):
            counts[topic] += 1
        return count
    for t in topics:
        node.create_subscription(PoseStamped, t, counter(t), profile)

    def constant_pose(request, response):
        response.poses = [PoseStamped() for _ in request.stamps]
        response.status = [0] * len(request.stamps)
        response.success = True
        return response
    node.create_service(GetPose, f'/{args.name}/get_pose', constant_pose,
                        qos_profile=service_profile())
    diag = node.create_publisher(DiagnosticArray, '/diagnostics', 10)

    def report():
        msg = DiagnosticArray()
        msg.header.stamp = node.get_clock().now().to_msg()
        for t in topics:
            msg.status.append(DiagnosticStatus(
                level=DiagnosticStatus.OK, name=f'{args.name}: source {t.rsplit("/", 1)[-1]}',
                message='counting', values=[KeyValue(key='received', value=str(counts[t]))]))
        diag.publish(msg)
    node.create_timer(1.0 / ANCHOR_REPORT_HZ, report)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def bigcall(args) -> int:
    from pose_interp_interfaces.srv import GetPose
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from pose_interp.ros import conversions as conv
    from pose_interp.ros.client import wait_for
    from pose_interp.ros.qos import service_profile

    rclpy.init()
    node = rclpy.create_node(args.name)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    service = node.create_client(GetPose, args.service, qos_profile=service_profile())
    wait_for(executor, service.service_is_ready, MATCH_WAIT_S, args.service)
    request = GetPose.Request(source=args.sources)
    step = max(1, (args.to_ns - args.from_ns) // max(1, args.stamps))
    request.stamps = [conv.ns_to_stamp(args.from_ns + k * step) for k in range(args.stamps)]
    future = service.call_async(request)
    # Spin a little before saying so, so that every fragment of the request has gone out and
    # the node is at work on it when the caller kills this process.
    end = time.monotonic() + BIGCALL_SPIN_S
    while time.monotonic() < end and not future.done():
        executor.spin_once(timeout_sec=0.05)
    print('# sent' if not future.done() else '# answered', flush=True)
    while True:
        executor.spin_once(timeout_sec=0.1)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('role', choices=('publish', 'client', 'anchor', 'bigcall'))
    parser.add_argument('--name', default='load_proc', help='node name')
    parser.add_argument('--topics', default='', help='comma-separated topics')
    parser.add_argument('--sources', default='', help='comma-separated source names')
    parser.add_argument('--service', default='/pose_interp/get_pose')
    parser.add_argument('--rate', type=float, default=100.0, help='Hz (samples or calls)')
    parser.add_argument('--duration', type=float, default=10.0, help='s (0: until the bound)')
    parser.add_argument('--depth', type=int, default=1000, help='QoS keep-last depth')
    parser.add_argument('--behind-s', type=float, default=0.05,
                        help='client: ask for the pose this long before now')
    parser.add_argument('--call-timeout-s', type=float, default=5.0)
    parser.add_argument('--stamps', type=int, default=100000, help='bigcall: stamps')
    parser.add_argument('--from-ns', type=int, default=0)
    parser.add_argument('--to-ns', type=int, default=0)
    parser.add_argument('--start-at', type=float, default=0.0,
                        help='publish, client: start at this wall-clock time (s since epoch)')
    parser.add_argument('--max-s', type=float, default=600.0, help='exit after this long')
    args = parser.parse_args(argv)
    _bound(args.max_s)
    role = {'publish': publish, 'client': client, 'anchor': anchor, 'bigcall': bigcall}
    try:
        return role[args.role](args)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
