"""
A GetPose client for the node's load tests: ``rate`` calls a second for ``seconds``, then one last.

Run as a process of its own (``python request_load_client.py NAME RATE SECONDS STAMPS T_NS``;
a NAME that starts with ``packed`` calls ``get_poses`` instead; RATE 0: back to back),
so that several of them load the node as several robots' clients would. It does not wait for an
answer before the next call (``call_async``). After the run it waits for the answers still due,
then, after a pause, sends one last call and waits for it: the node then has each client's last
sequence number, which its count of dropped requests needs. Prints one JSON line: ``sent``,
``answered``, ``refused``, ``busy``, ``unanswered`` and the round trips' ``p50_ms``, ``p99_ms``,
``max_ms`` of the answered calls.
"""

from __future__ import annotations

import array
import json
import sys
import time

from builtin_interfaces.msg import Time
from pose_interp_interfaces.srv import GetPose, GetPoses
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

NS_PER_S = 1_000_000_000
# After the run: how long answers may still come (s), the pause before the last call (s).
DRAIN_S = 10.0
PAUSE_S = 0.5


def main(argv) -> int:
    name, rate, seconds, stamps, t_ns = argv[1], float(argv[2]), float(argv[3]), int(argv[4]), \
        int(argv[5])
    rclpy.init()
    node = rclpy.create_node(name)
    # deep enough for every answer: a response lost in this client's own queue is not the node's
    packed = name.startswith('packed')  # the packed service (GetPoses) instead
    srv_type = GetPoses if packed else GetPose
    client = node.create_client(srv_type, '/pose_interp/get_poses' if packed else
                                '/pose_interp/get_pose', qos_profile=QoSProfile(
                                    depth=10000, reliability=ReliabilityPolicy.RELIABLE))
    if not client.wait_for_service(timeout_sec=30.0):
        print(json.dumps({'error': 'no service'}))
        return 1
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    if packed:
        request = GetPoses.Request(source='a', stamps_ns=array.array(
            'q', range(t_ns, t_ns + stamps)))
    else:
        request = GetPose.Request(source='a', stamps=[
            Time(sec=(t_ns + i) // NS_PER_S, nanosec=(t_ns + i) % NS_PER_S)
            for i in range(stamps)])
    calls = []  # (future, sent at)
    period = 1.0 / rate if rate > 0 else 0.0
    start = time.monotonic()
    due = start
    while time.monotonic() - start < seconds:
        now = time.monotonic()
        if now >= due:
            calls.append((client.call_async(request), now, [None]))
            due += period
            if rate <= 0:  # back to back: the next once this one is answered
                future = calls[-1][0]
                while not future.done() and time.monotonic() - start < seconds + DRAIN_S:
                    executor.spin_once(timeout_sec=0.01)
                calls[-1][2][0] = time.monotonic()
                continue
        executor.spin_once(timeout_sec=max(0.0, min(due - time.monotonic(), 0.01)))
        for future, _, done_at in calls[-64:]:
            if future.done() and done_at[0] is None:
                done_at[0] = time.monotonic()
    end = time.monotonic() + DRAIN_S
    while time.monotonic() < end and not all(f.done() for f, _, _ in calls):
        executor.spin_once(timeout_sec=0.01)
        for future, _, done_at in calls:
            if future.done() and done_at[0] is None:
                done_at[0] = time.monotonic()
    time.sleep(PAUSE_S)
    last = client.call_async(request)
    calls.append((last, time.monotonic(), [None]))
    end = time.monotonic() + DRAIN_S
    while time.monotonic() < end and not last.done():
        executor.spin_once(timeout_sec=0.01)
    done = [(f.result(), t0, d[0] or time.monotonic()) for f, t0, d in calls if f.done()]
    rtt = sorted((d - t0) * 1e3 for r, t0, d in done if r.success)
    out = {
        'sent': len(calls),
        'answered': sum(1 for r, _, _ in done if r.success),
        'refused': sum(1 for r, _, _ in done if not r.success),
        'busy': sum(1 for r, _, _ in done if not r.success and r.message.startswith('busy')),
        'unanswered': len(calls) - len(done),
        'p50_ms': rtt[len(rtt) // 2] if rtt else None,
        'p99_ms': rtt[min(len(rtt) - 1, int(0.99 * len(rtt)))] if rtt else None,
        'max_ms': rtt[-1] if rtt else None,
    }
    print(json.dumps(out), flush=True)
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
