"""
The node's service latency and input rate, between two processes on this machine.

Run: ``.venv/bin/python benchmarks/bench_node.py`` (LOCALHOST discovery; without
``$ROS_DOMAIN_ID`` it claims a free id the way ``make bench`` and the tests do, through
tools/ros_env.py). Prints, in one run:

- ``get_pose`` with 1 stamp: p50 / p90 / p99 over many calls after a warm-up (targets p50 <=
  0.5 ms, p99 <= 2 ms), beside anchors in a separate process, all called in turn, call by call:
  a trivial ``std_srvs/Trigger`` and a trivial GetPose (a constant pose), through the usual
  executor-loop client; the node and the trivial GetPose also through ``call_direct``;
- ``get_pose`` with 1000 stamps in one call, beside the trivial GetPose;
- the packed ``get_poses`` with 1000 and 100000 stamps (targets p50 <= 2 ms and <= 100 ms round
  trip), timed end to end through ``PoseInterpClient.get_poses`` (stamps packed from an int64
  array, answer unpacked into numpy arrays), called in turn with ``get_pose`` at the same stamps;
- the same calls from a C client on rcl (``c_client/``, built into a temporary folder; skipped
  with the reason when it cannot be built), to the node, to the trivial rclpy GetPose and to a
  trivial GetPose server in C: what the node costs without a Python client, and the transport's
  floor;
- the node's own handling time and rclpy's message conversions around it (in-process);
- samples published at 1 kHz on one source: how many the node holds (diagnostics) and its drops;
- the time from SIGINT to the node's exit.

The Python client waits with an ``executor.spin_once`` loop (rclpy 7.1.6's
``spin_until_future_complete`` is slow, see ``../shared/ROS_ON_PIP.md``) or with ``call_direct``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

from _dds import isolate_dds  # noqa: E402  (benchmarks/_dds.py)
import numpy as np

# Before rclpy is imported (in the functions below); held for the life of the process.
_DOMAIN_LOCK = isolate_dds()

NS = 1_000_000_000
T0_NS = 1_700_000_000 * NS
WARMUP_CALLS = 300
TIMED_CALLS = 3000
BATCH_CALLS = 50
BATCH_STAMPS = 1000
FAST_RATE_HZ = 1000.0
FAST_SAMPLES = 5000
# the whole run is bounded by this; the 100000-stamp get_pose calls alone take ~20 s loaded
PROCESS_TIMEOUT_S = 300
TARGET_P50_MS = 0.5
# get_poses: (stamps, warm-up calls, timed calls per client, get_pose calls at the same stamps)
PACKED_RUNS = ((BATCH_STAMPS, 20, 200, BATCH_CALLS), (100_000, 2, 20, 3))
PACKED_TARGET_MS = {BATCH_STAMPS: 2.0, 100_000: 100.0}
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


def time_call(executor, client, request, direct: bool = False) -> float:
    """
    One call's round trip (s); the request is built before the clock starts.

    ``direct``: wait with ``call_direct`` (on the client alone) instead of an executor loop.
    """
    from pose_interp.ros.client import call, call_direct
    start = time.perf_counter()
    if direct:
        response = call_direct(client, request, timeout_s=10.0)
    else:
        response = call(executor, client, request, timeout_s=10.0)
    elapsed = time.perf_counter() - start
    if hasattr(response, 'success') and not response.success:
        raise RuntimeError(f'{client.srv_name} failed: {response.message}')
    return elapsed


def time_calls(executor, client, make_request, calls: int) -> list[float]:
    return [time_call(executor, client, make_request()) for _ in range(calls)]


def node_side_ms(t_ns, p, q, stamps_1000, packed_stamps) -> dict[str, float]:
    """
    The node's own handling time of get_pose and get_poses (in-process, no transport), in ms.

    Also, for the 1000-stamp call, rclpy's message conversions around it: the request from bytes
    to Python and the response back (in the node), and the response from bytes to Python
    messages (what a Python client pays); for get_poses the same at each of ``packed_stamps``
    (stamp count -> int64 stamps).
    """
    from pose_interp_interfaces.srv import GetPose, GetPoses
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message, serialize_message

    from pose_interp.ros import conversions as conv
    from pose_interp.ros.node import PoseInterpNode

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
            node.pose_services.get_pose(one, GetPose.Response())
        times_1 = []
        for _ in range(2000):
            start = time.perf_counter()
            node.pose_services.get_pose(one, GetPose.Response())
            times_1.append(time.perf_counter() - start)
        times_many = []
        for _ in range(30):
            start = time.perf_counter()
            response = node.pose_services.get_pose(many, GetPose.Response())
            times_many.append(time.perf_counter() - start)
        raw_request = serialize_message(many)
        raw = serialize_message(response)
        packed = {}
        for m, stamps in packed_stamps.items():
            request = GetPoses.Request(source='a', stamps_ns=conv.int64_sequence(stamps))
            times = []
            for _ in range(5 if m > BATCH_STAMPS else 30):
                start = time.perf_counter()
                answer = node.pose_services.get_poses(request, GetPoses.Response())
                times.append(time.perf_counter() - start)
            if not answer.success:
                raise RuntimeError(f'get_poses in-process failed: {answer.message}')
            packed[m] = (float(np.median(times)) * 1e3, serialize_message(request), answer)
        del conv
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)

    def median_ms(work, repeats=10):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            work()
            times.append(time.perf_counter() - start)
        return float(np.median(times)) * 1e3
    out = {}
    for m, (handling_ms, raw_packed_request, answer) in packed.items():
        raw_answer = serialize_message(answer)
        out[f'packed_{m}'] = (
            handling_ms,
            median_ms(lambda: deserialize_message(raw_packed_request, GetPoses.Request)),
            median_ms(lambda: serialize_message(answer)),
            median_ms(lambda: deserialize_message(raw_answer, GetPoses.Response)))
    return out | {
        'one': float(np.median(times_1)) * 1e3,
        'many': float(np.median(times_many)) * 1e3,
        # what rclpy does in the node around the handling of a 1000-stamp call
        'request_in': median_ms(lambda: deserialize_message(raw_request, GetPose.Request)),
        'response_out': median_ms(lambda: serialize_message(response)),
        # what a Python client then pays to read the answer
        'response_in': median_ms(lambda: deserialize_message(raw, GetPose.Response)),
    }


def time_packed(client, t_ns: np.ndarray) -> float:
    """One ``get_poses`` round trip (s) through the client, packing and unpacking included."""
    start = time.perf_counter()
    answer = client.get_poses('bench', t_ns, timeout_s=30.0)
    elapsed = time.perf_counter() - start
    if not answer.response.success or not np.all(answer.status == 0):
        raise RuntimeError(f'get_poses failed: {answer.response.message}')
    return elapsed


def packed_runs(executor, client, direct_client, rng, lo: int, hi: int):
    """
    get_poses beside get_pose at the same stamps, call by call, per ``PACKED_RUNS`` entry.

    Returns ``{stamps: (executor-loop times, call_direct times, get_pose times, largest
    difference of the two services' positions and orientations)}`` and the stamps used.
    """
    from pose_interp_interfaces.srv import GetPose

    from pose_interp.ros import conversions as conv
    from pose_interp.ros.client import call

    results, used = {}, {}
    for m, warmup, calls, pose_calls in PACKED_RUNS:
        t = np.sort(rng.integers(lo, hi, m))
        used[m] = t
        for _ in range(warmup):
            time_packed(client, t)
            time_packed(direct_client, t)
        request = GetPose.Request(source='bench')
        request.stamps = [conv.ns_to_stamp(x) for x in t.tolist()]
        loop_s, direct_s, pose_s = [], [], []
        for i in range(calls):
            loop_s.append(time_packed(client, t))
            direct_s.append(time_packed(direct_client, t))
            if i < pose_calls:
                pose_s.append(time_call(executor, client.get_pose_client, request))
        # the two services agree (the tests hold them to 1e-12)
        packed = client.get_poses('bench', t, timeout_s=30.0)
        poses = call(executor, client.get_pose_client, request, 60.0).poses
        rows = [conv.pose_tuple(msg.pose) for msg in poses]
        diff = max(float(np.max(np.abs(packed.p - np.array([r[0] for r in rows])))),
                   float(np.max(np.abs(packed.q - np.array([r[1] for r in rows])))))
        results[m] = (loop_s, direct_s, pose_s, diff)
    return results, used


C_DIR = Path(__file__).resolve().parent / 'c_client'
C_ROUNDS = 2
C_ONE = (300, 2000)      # warm-up, timed calls with 1 stamp
C_MANY = (20, 100)       # with BATCH_STAMPS stamps
C_TRIVIAL_SERVICE = '/bench_c_trivial/get_pose'


def build_c_programs(out_dir: Path) -> tuple[dict[str, Path], list[str]]:
    """Build the C client (and the C trivial server, when its source is there) into out_dir."""
    built, notes = {}, []
    for program in ('get_pose_client', 'trivial_server'):
        if not (C_DIR / f'{program}.c').exists():
            continue
        out = out_dir / program
        run = subprocess.run(['bash', str(C_DIR / 'build.sh'), sys.prefix, str(out), program],
                             capture_output=True, text=True, timeout=120)
        if run.returncode == 0:
            built[program] = out
        else:
            notes.append(f'{program} not built: {run.stderr.strip().splitlines()[-1:]}')
    return built, notes


def run_c_client(exe: Path, service: str, lo: int, hi: int, stamps: int,
                 calls: tuple[int, int]) -> dict[str, float] | str:
    """The C client's figures (``p50_ms`` ...), or the reason it gave none."""
    cmd = ['timeout', '-k', '5', '120', str(exe), service, 'bench', str(lo), str(hi),
           str(stamps), str(calls[0]), str(calls[1])]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        return f'exit {run.returncode}: {run.stderr.strip().splitlines()[-1:]}'
    fields = dict(kv.split('=') for kv in run.stdout.split())
    out = {k: float(v) for k, v in fields.items()}
    if out['ok_statuses'] != out['calls'] * out['stamps']:
        return f'only {out["ok_statuses"]:.0f} OK statuses of {out["calls"] * out["stamps"]:.0f}'
    return out


def start_c_server(built: dict[str, Path]) -> subprocess.Popen | None:
    """The trivial GetPose server in C, when it was built."""
    if 'trivial_server' not in built:
        return None
    return subprocess.Popen(['timeout', '-k', '5', str(PROCESS_TIMEOUT_S),
                             str(built['trivial_server']), C_TRIVIAL_SERVICE],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def c_client_table(built: dict[str, Path], with_c_server: bool, lo: int, hi: int) -> list[str]:
    """
    get_pose from the C client (no Python on the client side), in rounds.

    Beside the same calls to the trivial rclpy GetPose and, when built, to the trivial GetPose
    server in C (the transport's floor); in rounds so that all see about the same load.
    """
    targets = [('node', '/pose_interp/get_pose'), ('trivial rclpy', '/bench_trivial/get_pose')]
    if with_c_server:
        targets.append(('trivial C server', C_TRIVIAL_SERVICE))
    rows: dict[tuple[str, int], list] = {}
    for _ in range(C_ROUNDS):
        for name, service in targets:
            for stamps, calls in ((1, C_ONE), (BATCH_STAMPS, C_MANY)):
                rows.setdefault((name, stamps), []).append(
                    run_c_client(built['get_pose_client'], service, lo, hi, stamps, calls))
    lines = [f'  C client on rcl, {C_ROUNDS} rounds (p50 / p99 ms per round; '
             f'{C_ONE[1]} calls of 1 stamp, {C_MANY[1]} of {BATCH_STAMPS}):']
    for (name, stamps), results in rows.items():
        text = ', '.join(r if isinstance(r, str) else f'{r["p50_ms"]:.3f} / {r["p99_ms"]:.3f}'
                         for r in results)
        lines.append(f'    {name:18s} {stamps:5d} stamp{"s" if stamps > 1 else " "}  {text}')
    node_one = rows[('node', 1)]
    if all(isinstance(r, dict) for r in node_one):
        met = all(r['p50_ms'] <= TARGET_P50_MS and r['p99_ms'] <= TARGET_P99_MS
                  for r in node_one)
        lines.append(f'    targets p50 <= {TARGET_P50_MS} ms, p99 <= {TARGET_P99_MS} ms from '
                     f'the C client, every round: {"met" if met else "NOT met"}')
    return lines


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

    load_start = os.getloadavg()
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
    built, c_notes = build_c_programs(Path(tempfile.mkdtemp(prefix='bench_node_c_')))
    c_server = start_c_server(built)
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
        c_pose = None
        if c_server is not None:
            c_pose = node.create_client(GetPose, C_TRIVIAL_SERVICE)
            wait_for(executor, lambda: c_pose.service_is_ready() or c_server.poll() is not None,
                     30.0, 'the trivial C GetPose server')
            if c_server.poll() is not None:
                raise RuntimeError(f'the trivial C server stopped ({c_server.returncode}): '
                                   f'{c_server.stderr.read().strip()}')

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

        # Every configuration is called in turn, call by call, so that all see the same machine
        # load (this VM's latency drifts by tens of percent within a minute).
        rotation = [
            ('node', client.get_pose_client, one_stamp, False),
            ('trivial', trivial_pose, one_stamp, False),
            ('trigger', trigger, trigger_request, False),
            ('node_direct', client.get_pose_client, one_stamp, True),
            ('trivial_direct', trivial_pose, one_stamp, True),
        ]
        if c_pose is not None:  # what the Python client alone costs
            rotation.append(('c_server_direct', c_pose, one_stamp, True))
        timed = {name: [] for name, *_ in rotation}
        for i in range(WARMUP_CALLS + args.calls):
            for name, service, make_request, direct in rotation:
                elapsed = time_call(executor, service, make_request(), direct)
                if i >= WARMUP_CALLS:
                    timed[name].append(elapsed)
        pose_s, trivial_s = timed['node'], timed['trivial']
        batch_s, trivial_batch_s, c_batch_s = [], [], []
        for _ in range(BATCH_CALLS):
            batch_s.append(time_call(executor, client.get_pose_client, batch()))
            trivial_batch_s.append(time_call(executor, trivial_pose, batch()))
            if c_pose is not None:
                c_batch_s.append(time_call(executor, c_pose, batch()))

        direct_client = PoseInterpClient(node, executor, direct=True)
        direct_client.wait_for_services(30.0)
        packed, packed_stamps = packed_runs(executor, client, direct_client, rng, lo, hi)

        c_lines = (c_client_table(built, c_server is not None, lo, hi)
                   if 'get_pose_client' in built else [])
        c_lines += [f'  ({note})' for note in c_notes]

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
        if c_server is not None:
            stop(c_server)
        err = node_proc.stderr.read().decode(errors='replace') if node_proc.stderr else ''
    side = node_side_ms(t_ns, p, q, batch_stamps, packed_stamps)
    p50, p99 = percentiles_ms(pose_s)
    c50, _ = percentiles_ms(trivial_s)
    b50, b99 = percentiles_ms(batch_s)
    print(f'pose_interp node benchmark ({len(pose_s)} timed calls of each kind after '
          f'{WARMUP_CALLS} warm-up, taken in turn; two processes, LOCALHOST)')
    # the machine is shared: ratios within this run are what to read
    print('  load average (1, 5, 15 min) at start ' + ' '.join(f'{x:.2f}' for x in load_start)
          + ', at end ' + ' '.join(f'{x:.2f}' for x in os.getloadavg())
          + f' ({os.cpu_count()} cores)')
    print('  1 stamp per call (ms)                p50     p90     p99   vs trivial GetPose p50')
    labels = {
        'node': 'get_pose, executor-loop client',
        'trivial': 'trivial GetPose (anchor), same',
        'trigger': 'std_srvs/Trigger (anchor), same',
        'node_direct': 'get_pose, call_direct client',
        'trivial_direct': 'trivial GetPose, call_direct',
        'c_server_direct': 'trivial C server, call_direct',
    }
    for name, label in labels.items():
        if name not in timed:
            continue
        a = np.asarray(timed[name]) * 1e3
        k50, k90, k99 = (float(np.percentile(a, x)) for x in (50, 90, 99))
        print(f'  {label:34s} {k50:6.3f}  {k90:6.3f}  {k99:6.3f}   {k50 / c50:.2f}x')
    r50, r99 = percentiles_ms(reset_s)
    print(f'  node reset (its own Trigger)       {r50:6.3f}           {r99:6.3f}')
    met = p50 <= TARGET_P50_MS and p99 <= TARGET_P99_MS
    print(f'  targets p50 <= {TARGET_P50_MS} ms, p99 <= {TARGET_P99_MS} ms with the Python '
          f'executor-loop client: {"met" if met else "NOT met"}')
    tb50, tb99 = percentiles_ms(trivial_batch_s)
    print(f'  {BATCH_STAMPS} stamps per call, Python client: get_pose p50 {b50:.2f} ms  p99 '
          f'{b99:.2f} ms; trivial GetPose p50 {tb50:.2f} ms  p99 {tb99:.2f} ms'
          + (f'; trivial C server p50 {percentiles_ms(c_batch_s)[0]:.2f} ms' if c_batch_s else '')
          + ' (target well under 10 ms)')
    print('  get_poses (packed arrays), Python client, end to end (ms)   p50      p99   '
          'get_pose p50 at the same stamps')
    for m, (loop_s, direct_s, pose_s, diff) in packed.items():
        target = PACKED_TARGET_MS[m]
        l50, l99 = percentiles_ms(loop_s)
        d50, d99 = percentiles_ms(direct_s)
        g50, _ = percentiles_ms(pose_s)
        print(f'    {m:6d} stamps, executor-loop client ({len(loop_s):3d} calls) {l50:8.2f} '
              f'{l99:8.2f}   {g50:8.2f} ({len(pose_s)} calls, {g50 / l50:.0f}x)')
        print(f'    {m:6d} stamps, call_direct client   ({len(direct_s):3d} calls) {d50:8.2f} '
              f'{d99:8.2f}')
        print(f'    {m:6d} stamps: target p50 <= {target:g} ms: executor-loop client '
              f'{"met" if l50 <= target else "NOT met"}, call_direct '
              f'{"met" if d50 <= target else "NOT met"}; largest |get_poses - get_pose| '
              f'{diff:.1e}')
    for line in c_lines:
        print(line)
    print(f'  node-side handling (in-process, no transport): 1 stamp {side["one"]:.3f} ms, '
          f'{BATCH_STAMPS} stamps {side["many"]:.3f} ms')
    print(f'  rclpy message conversion for {BATCH_STAMPS} stamps: in the node, request '
          f'{side["request_in"]:.2f} ms + response {side["response_out"]:.2f} ms; in a Python '
          f'client, response {side["response_in"]:.2f} ms')
    for m in packed_stamps:
        handling, req_in, resp_out, resp_in = side[f'packed_{m}']
        print(f'  get_poses {m} stamps, in-process: handling {handling:.2f} ms; rclpy '
              f'conversions: request in {req_in:.3f} ms, response out {resp_out:.3f} ms, '
              f'response in (client) {resp_in:.3f} ms')
    print(f'  {FAST_SAMPLES} samples at {FAST_RATE_HZ:.0f} Hz (published in {publish_s:.2f} s): '
          f'node holds {held}, drops {dropped} ({"no loss" if held == FAST_SAMPLES else "LOSS"})')
    print(f'  SIGINT to exit: {stop_s:.3f} s, exit code {node_proc.returncode}'
          + ('' if 'Traceback' not in err else ' (TRACEBACK on stderr)'))
    if 'Traceback' in err:
        print('    ' + '\n    '.join(err[err.index('Traceback'):].splitlines()[-12:]))
    print(f'  {ANCHOR_NOTE}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
