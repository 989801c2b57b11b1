"""
A one-stamp caller beside a 100k-stamp caller (issue 20 #5): the one-stamp round trips.

Run: ``.venv/bin/python benchmarks/bench_big_caller.py`` (LOCALHOST discovery, a claimed
``ROS_DOMAIN_ID`` as in ``make bench``). ``--checkouts /work/main .`` measures the node of each
checkout in turn (``<checkout>/.venv/bin/pose_interp_node``), with the same clients from this
venv, ``--rounds`` times alternating, so that a pair of figures shares the machine's load.

Per node and per big caller (``get_pose`` of 100k ``Time`` stamps, ``get_poses`` of 100k int64
stamps, back to back, from a process of its own: ``test/request_load_client.py``), the node as a
process with one ``linear`` source of 200 samples (as
``test_a_one_stamp_caller_beside_a_100k_stamp_caller``), 2 s after the big caller started:
``--calls`` one-stamp ``get_pose`` calls at 20 Hz from this process. Prints, with
``/proc/loadavg``: the one-stamp round trips' p50, p99 and max (the caller, a
``PoseInterpClient``, holds a ``get_pose`` client only; ``--all-clients``: one of every
service, so that every big answer reaches it too); the big caller's round trips
(p50: mostly the client deserialising 100k ``PoseStamped``); the node's CPU time per big answer
(user + system over the run / answers: the node's share of the big caller's round trip). The
target is p99 <= 10 ms.

``--shm-segment-mb N``: every process of the run (node, clients) on a Fast DDS profile whose
shared-memory transport has an N MiB segment (default 0.5 MiB), with UDPv4 on 127.0.0.1 beside
it (``FASTRTPS_DEFAULT_PROFILES_FILE``; set before this process starts rclpy).

``--gil``: in-process, no ROS: what a thread that takes the GIL back five times (five ctypes
calls, as a one-stamp request's wake-up, takes and send do) and the store's lock waits, every
20 ms, beside a thread that loops a 100k-stamp ``query_in_chunks`` and a fill of its rows in
chunks of 2000 (one ctypes call a row, as ``response_fill`` writes frames), at several switch
intervals (``sys.setswitchinterval``; the node sets ``service_loop.SWITCH_INTERVAL_S``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

from _dds import isolate_dds  # noqa: E402  (benchmarks/_dds.py)

_DOMAIN_LOCK = isolate_dds()

REPO = Path(__file__).resolve().parents[1]
CLIENT = REPO / 'test' / 'request_load_client.py'
NS = 1_000_000_000
T0_NS = 1_700_000_000 * NS
SAMPLES = 200
BIG_STAMPS = 100_000
CALL_HZ = 20.0
TARGET_P99_MS = 10.0
PARAMS = ('pose_interp:\n  ros__parameters:\n    sources: [a]\n    diagnostics_rate_hz: 2.0\n'
          '    a:\n      topic: /req/a\n      method: linear\n      window_s: 600.0\n'
          '      qos_depth: 1000\n')


def load() -> str:
    with open('/proc/loadavg') as f:
        return ' '.join(f.read().split()[:3])


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (its threads included)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def percentile(sorted_ms: list[float], frac: float) -> float:
    """The test's: of 100 calls, p99 is the second longest, p50 the 51st."""
    return sorted_ms[max(0, min(len(sorted_ms) - 1, math.ceil(frac * len(sorted_ms)) - 1))]


def run_one(checkout: Path, kind: str, calls: int, node_args: list[str],
            all_clients: bool = False) -> dict:
    from geometry_msgs.msg import PoseStamped
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from pose_interp.ros import conversions as conv
    from pose_interp.ros.client import PoseInterpClient, ServiceTimeoutError

    exe = checkout / '.venv' / 'bin' / 'pose_interp_node'
    path = Path(tempfile.mkdtemp(prefix='bench_big_caller_')) / 'params.yaml'
    path.write_text(PARAMS)
    log = open(path.with_suffix('.log'), 'w')
    node = subprocess.Popen([str(exe), '--ros-args', '--params-file', str(path), *node_args],
                            stdout=log, stderr=subprocess.STDOUT)
    context = Context()
    rclpy.init(context=context)
    host = rclpy.create_node('bench_big_caller_small', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(host)
    big = None
    try:
        client = PoseInterpClient(host, executor)
        client.wait_for_services(30.0)
        pub = host.create_publisher(PoseStamped, '/req/a', QoSProfile(
            depth=5000, reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        t = [T0_NS + i * NS // 10 for i in range(SAMPLES)]
        for i, stamp in enumerate(t):
            pub.publish(conv.pose_stamped(stamp, 'world', (0.01 * i, 0.0, 1.0),
                                          (0.0, 0.0, 0.0, 1.0)))
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            try:
                _, _, status, response = client.get_pose_arrays('a', [t[-1]], timeout_s=3.0)
            except ServiceTimeoutError:
                continue
            if response.success and status[0] == 0:
                break
        else:
            raise RuntimeError('the node did not take the samples')
        seconds = 2.0 + calls / CALL_HZ + 1.0
        cpu0 = cpu_s(node.pid)
        if kind != 'alone':
            big = subprocess.Popen([sys.executable, str(CLIENT),
                                    'packed_big' if kind == 'get_poses' else 'big', '0',
                                    f'{seconds:.1f}', str(BIG_STAMPS), str(t[10])],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            time.sleep(2.0)
        rtt = []
        if all_clients:  # a client of every service, as PoseInterpClient made before
            for name in PoseInterpClient.SERVICES:
                client._client(name)
        for _ in range(calls):
            start = time.perf_counter()
            _, _, status, response = client.get_pose_arrays('a', [t[50]], timeout_s=30.0)
            rtt.append((time.perf_counter() - start) * 1e3)
            if not (response.success and status[0] == 0):
                raise RuntimeError(response.message)
            time.sleep(1.0 / CALL_HZ)
        big_out = {'answered': 0, 'refused': 0, 'p50_ms': None}
        if big is not None:
            out, err = big.communicate(timeout=300)
            if big.returncode != 0:
                raise RuntimeError(err[-2000:])
            big_out = json.loads(out.strip().splitlines()[-1])
        cpu1 = cpu_s(node.pid)
    finally:
        if big is not None and big.poll() is None:
            big.kill()
        executor.shutdown(timeout_sec=1.0)
        host.destroy_node()
        rclpy.try_shutdown(context=context)
        node.send_signal(2)
        try:
            node.wait(timeout=20)
        except subprocess.TimeoutExpired:
            node.kill()
        log.close()
    rtt.sort()
    answers = max(1, big_out['answered'] + big_out['refused'])
    return {'p50_ms': rtt[len(rtt) // 2], 'p99_ms': percentile(rtt, 0.99), 'max_ms': rtt[-1],
            'big': big_out, 'node_cpu_ms_per_big': (cpu1 - cpu0) * 1e3 / answers,
            'load': load()}


def gil_waits(interval_s: float, calls: int = 150) -> list[float]:
    """The waits (ms, sorted) of ``--gil`` at one switch interval."""
    import ctypes
    import threading

    import numpy as np

    from pose_interp.config import SourceConfig
    from pose_interp.serving import query_in_chunks
    from pose_interp.store import SourceStore

    getpid = ctypes.CDLL(None).getpid  # a foreign call: ctypes lets the GIL go around it
    old = sys.getswitchinterval()
    sys.setswitchinterval(interval_s)
    store = SourceStore([SourceConfig(name='a', topic='/a', type='PoseStamped',
                                      parent_frame='world', child_frame='b', method='linear',
                                      window_s=600.0)])
    for i in range(SAMPLES):
        store.add('a', T0_NS + i * NS // 10, (0.01 * i, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    lock = threading.Lock()
    stamps = np.arange(T0_NS + NS, T0_NS + NS + BIG_STAMPS, dtype=np.int64)
    stop = threading.Event()

    def lane() -> None:
        rows = np.zeros(BIG_STAMPS, dtype=[('p', '<f8', (3,)), ('q', '<f8', (4,))])
        while not stop.is_set():
            result = query_in_chunks(store, lock, 'a', stamps)
            for i0 in range(0, BIG_STAMPS, 2000):
                time.sleep(0.0005)
                rows['p'][i0:i0 + 2000] = result.p[i0:i0 + 2000]
                rows['q'][i0:i0 + 2000] = result.q[i0:i0 + 2000]
                for _ in range(2000):
                    getpid()

    worker = threading.Thread(target=lane)
    worker.start()
    waits = []
    try:
        for _ in range(calls):
            time.sleep(1.0 / CALL_HZ)
            start = time.perf_counter()
            for _ in range(5):
                getpid()
            with lock:
                pass
            waits.append((time.perf_counter() - start) * 1e3)
    finally:
        stop.set()
        worker.join()
        sys.setswitchinterval(old)
    return sorted(waits)


SHM_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm</transport_id>
      <type>SHM</type>
      <segment_size>{segment}</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="bench_big_caller" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm</transport_id>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--checkouts', nargs='+', type=Path, default=[REPO],
                        help='checkouts whose node to measure, in turn (each with its .venv)')
    parser.add_argument('--rounds', type=int, default=1)
    parser.add_argument('--calls', type=int, default=100)
    parser.add_argument('--kinds', nargs='+', default=['get_pose', 'get_poses'],
                        choices=['alone', 'get_pose', 'get_poses'],
                        help='the big caller (alone: none, the anchor)')
    parser.add_argument('--all-clients', action='store_true',
                        help='the one-stamp caller holds a client of every service (as '
                        'PoseInterpClient did before issue 20), not of get_pose only')
    parser.add_argument('--node-args', nargs='*', default=[],
                        help='more --ros-args for the node')
    parser.add_argument('--gil', action='store_true',
                        help='in-process: the GIL waits at several switch intervals, then stop')
    parser.add_argument('--shm-segment-mb', type=float, default=0.0,
                        help='a Fast DDS profile with this shared-memory segment for every '
                        'process of the run (0: Fast DDS defaults)')
    args = parser.parse_args()
    if args.shm_segment_mb > 0:
        profile = Path(tempfile.mkdtemp(prefix='bench_big_caller_dds_')) / 'profile.xml'
        profile.write_text(SHM_PROFILE.format(segment=int(args.shm_segment_mb * 2 ** 20)))
        os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    if args.gil:
        for interval in (0.005, 0.001, 0.0005, 0.0002, 0.005):
            waits = gil_waits(interval)
            print(f'switch interval {interval * 1e3:.1f} ms: five GIL takes and the lock beside '
                  f'a 100k-stamp query and fill: p50 {waits[len(waits) // 2]:.2f} ms, p99 '
                  f'{percentile(waits, 0.99):.2f} ms, max {waits[-1]:.2f} ms | load {load()}',
                  flush=True)
        return 0
    print(f'one-stamp get_pose at {CALL_HZ:g} Hz, {args.calls} calls, beside back-to-back '
          f'{BIG_STAMPS}-stamp calls; target p99 <= {TARGET_P99_MS:g} ms; shared-memory '
          f'segment {args.shm_segment_mb or 0.5:g} MiB')
    for r in range(args.rounds):
        for kind in args.kinds:
            for checkout in args.checkouts:
                res = run_one(checkout.resolve(), kind, args.calls, args.node_args,
                              args.all_clients)
                big = res['big']
                print(f'round {r + 1} | {kind:9} | {str(checkout):24} | p50 {res["p50_ms"]:7.2f} '
                      f'ms | p99 {res["p99_ms"]:7.2f} ms | max {res["max_ms"]:7.2f} ms | big: '
                      f'{big["answered"]} answered, p50 {big["p50_ms"] or 0:.0f} ms, node CPU '
                      f'{res["node_cpu_ms_per_big"]:.0f} ms per big answer | load '
                      f'{res["load"]}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
