"""
No careless caller stops the node (issue 20).

Bounded requests, overload said out loud, parameters with hard limits, ``use_sim_time`` without
``/clock``, malformed messages.

Real rclpy over real DDS. The node runs in-process (a private Context, as in ``test_node.py``)
where its own executor is enough, and as a process (the way a user starts it) where its service
thread matters: the request queue, the lane for large requests, the load of several clients.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from pose_interp.config import MAX_STAMPS_LIMIT  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import wait_for  # noqa: E402

from helpers import (  # noqa: E402
    NS_PER_S,
    T0_NS,
    helix_samples,
)

SPIN_TIMEOUT_S = 30.0


def diagnostics(h) -> list[DiagnosticArray]:
    """Every /diagnostics report (the list fills while spinning)."""
    got: list[DiagnosticArray] = []
    h.driver.create_subscription(DiagnosticArray, '/diagnostics', got.append, 10)
    return got


def status_values(report: DiagnosticArray, suffix: str) -> dict:
    """``{key: value}`` of the status whose name ends with ``suffix``."""
    for status in report.status:
        if status.name.endswith(suffix):
            return {kv.key: kv.value for kv in status.values} | {'_message': status.message,
                                                                  '_level': status.level}
    raise AssertionError(f'no status {suffix!r} in {[s.name for s in report.status]}')


# ---------------------------------------------------------------------------------------------
# The counting, without ROS


def test_dropped_requests_are_counted_per_client_from_their_numbers():
    from pose_interp.ros.requests import ServiceCounts
    counts = ServiceCounts()
    for client, numbers in ((b'A' * 16, [1, 2, 5, 6]), (b'B' * 16, [3, 4, 9])):
        for seq in numbers:
            counts.on_taken(seq, client)
    counts.on_answer(True)
    counts.on_answer(False, busy=True)
    # A: 3 and 4 missing; B: 1, 2 (before its first), 5 to 8
    assert counts.snapshot() == {'answered': 1, 'refused': 1, 'busy': 1, 'dropped': 8,
                                 'taken': 7}


def test_a_malformed_message_leaves_no_gap_in_the_numbers():
    from pose_interp.ros.accounting import LostCounter
    counter = LostCounter()
    counter.on_message({'publication_sequence_number': 1}, 10)
    counter.on_malformed({'publication_sequence_number': 2})
    counter.on_message({'publication_sequence_number': 3}, 30)
    counter.on_message({'publication_sequence_number': 5}, 50)
    assert (counter.malformed, counter.lost) == (1, 1)


# ---------------------------------------------------------------------------------------------
# Malformed messages


def test_malformed_messages_are_counted_malformed_not_lost(make_harness):
    params = {'sources': ['a', 'tf'], 'a.topic': '/req/mal', 'a.method': 'linear',
              'tf.type': 'TF', 'tf.parent_frame': 'odom', 'tf.child_frame': 'base',
              'diagnostics_rate_hz': 0.0}
    h = make_harness(params)
    got = diagnostics(h)
    pub = h.publisher('/req/mal')
    good = serialize_message(conv.pose_stamped(T0_NS, 'world', (1.0, 2.0, 3.0),
                                               (0.0, 0.0, 0.0, 1.0)))
    header_only = good[:4 + 8 + 4 + len(b'world\x00')]
    bad_string = good[:12] + (10 ** 6).to_bytes(4, 'little') + good[16:]
    bad = [good[:40], header_only, bad_string, b'\x00\x01\x00\x00' + b'\xff' * 7, b'garbage']
    state = h.node.sources['a']
    counter = h.node.inputs.lost['a']
    stamps = [T0_NS + i * NS_PER_S // 10 for i in range(len(bad) + 1)]
    # good, bad, good, bad...: every bad message sits between two good ones (a gap if missed)
    for i, raw in enumerate(bad):
        pub.publish(serialize_message(conv.pose_stamped(stamps[i], 'world', (i, 0.0, 0.0),
                                                        (0.0, 0.0, 0.0, 1.0))))
        pub.publish(raw)
    pub.publish(serialize_message(conv.pose_stamped(stamps[-1], 'world', (9.0, 0.0, 0.0),
                                                    (0.0, 0.0, 0.0, 1.0))))
    wait_for(h.executor, lambda: state.received >= len(stamps) and
             counter.malformed >= len(bad), SPIN_TIMEOUT_S,
             lambda: f'{len(stamps)} good and {len(bad)} malformed ({state.received}, '
             f'{counter.malformed})')
    assert counter.malformed == len(bad)
    assert counter.lost == 0, 'a malformed message was counted as lost'
    assert state.received == len(stamps)
    # an empty TFMessage and garbage on /tf: malformed on the TF topic, not lost
    tf_type = conv.tf_message_type()
    tf_pub = h.publisher('/tf', tf_type)
    tf_counter = h.node.inputs.lost['tf']
    for i in range(4):
        tf_pub.publish(tf_type(transforms=[conv.transform_stamped(
            stamps[i], 'odom', 'base', (i, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))]))
        if i < 3:
            tf_pub.publish(tf_type() if i % 2 == 0 else b'\x00\x01\x00\x00\x05\x00')
    wait_for(h.executor, lambda: tf_counter.malformed >= 3, SPIN_TIMEOUT_S,
             lambda: f'3 malformed on /tf, got {tf_counter.malformed}')
    h.spin_for(0.2)
    assert tf_counter.malformed == 3 and tf_counter.lost == 0
    with h.node.lock:
        h.node.diagnostics.publish()
    wait_for(h.executor, lambda: len(got) >= 1, SPIN_TIMEOUT_S, 'a diagnostics report')
    values = status_values(got[-1], 'source a')
    assert values['drops_malformed'] == str(len(bad)) and values['lost'] == '0'
    assert status_values(got[-1], 'source tf')['drops_malformed'] == '3'


# ---------------------------------------------------------------------------------------------
# Parameters with hard limits (any participant can set them)


@pytest.mark.parametrize('name, value', [('max_stamps', 10_000_000), ('max_request_s', 3600.0),
                                         ('max_stamps', MAX_STAMPS_LIMIT + 1)])
def test_a_resource_bound_over_its_hard_limit_is_refused(make_harness, name, value):
    h = make_harness({'sources': ['a'], 'a.topic': '/req/limit', 'diagnostics_rate_hz': 0.0})
    before = h.node.get_parameter(name).value
    result = h.node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert h.node.get_parameter(name).value == before
    assert getattr(h.node.config, name) == before
    desc = h.node.describe_parameter(name)
    ranges = desc.integer_range or desc.floating_point_range
    assert ranges and ranges[0].to_value < value  # the limit is in the descriptor, for clients


# ---------------------------------------------------------------------------------------------
# get_average bounded


def test_get_average_with_400_repeats_is_merged_and_bounded(make_harness):
    n = 3000
    h = make_harness({'sources': ['s0', 's1'], 's0.topic': '/req/avg0', 's1.topic': '/req/avg1',
                      's0.window_s': 600.0, 's0.qos_depth': 5000, 'diagnostics_rate_hz': 0.0})
    t, p, q = helix_samples(n, rate_hz=100.0)
    h.feed('s0', '/req/avg0', t, p, q)
    for method in ('chordal', 'l1'):
        start = time.perf_counter()
        response = h.client.get_average(['s0'] * 400, int(t[0]), int(t[-1]), method=method)
        took_s = time.perf_counter() - start
        print(f'get_average s0 x 400 ({method}) over {n} samples: {took_s:.3f} s, '
              f'samples_used {response.samples_used}, load {os.getloadavg()[0]:.2f}')
        assert response.success, response.message
        assert response.samples_used == n  # once per source, not 400 times
    # a window over max_stamps samples is refused, naming the bound
    assert h.node.set_parameters([Parameter('max_stamps', value=n - 1)])[0].successful
    response = h.client.get_average(['s0'], int(t[0]), int(t[-1]))
    assert not response.success and 'max_stamps' in response.message


# ---------------------------------------------------------------------------------------------
# The node as a process: overload, large requests, use_sim_time

CLIENT_SCRIPT = os.path.join(os.path.dirname(__file__), 'request_load_client.py')


def node_params(tmp_path, extra: str = '') -> 'os.PathLike':
    params = tmp_path / 'params.yaml'
    params.write_text(
        'pose_interp:\n  ros__parameters:\n    sources: [a]\n    diagnostics_rate_hz: 2.0\n'
        + extra +
        '    a:\n      topic: /req/a\n      method: linear\n      window_s: 600.0\n'
        '      qos_depth: 1000\n')
    return params


# One poll of feed_process; a lost answer is asked again (SPIN_TIMEOUT_S bounds the whole).
FEED_CALL_TIMEOUT_S = 3.0


def feed_process(node, executor, client, n: int = 200) -> np.ndarray:
    """Publish ``n`` samples at 10 Hz stamps to the node process; returns their stamps."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    pub = node.create_publisher(PoseStamped, '/req/a', QoSProfile(
        depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    wait_for(executor, lambda: pub.get_subscription_count() > 0, SPIN_TIMEOUT_S,
             'the node subscribed')
    t, p, q = helix_samples(n)
    for i in range(n):
        pub.publish(conv.pose_stamped(int(t[i]), 'world', p[i], q[i]))
    from pose_interp.ros.client import ServiceTimeoutError
    deadline = time.monotonic() + SPIN_TIMEOUT_S
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        try:
            _, _, status, response = client.get_pose_arrays('a', [int(t[-1])],
                                                            timeout_s=FEED_CALL_TIMEOUT_S)
        except ServiceTimeoutError:
            # a fresh client's first answer can be lost before DDS has matched its response
            # reader (seen once in a clean-clone CI run): ask again, as a user would
            continue
        if response.success and status[0] == 0:
            return t
    raise AssertionError('the node process did not take the samples')


def service_report(node, executor, after_s: float) -> dict:
    """``{status suffix: values}`` of the first /diagnostics report ``after_s`` from now."""
    got: list = []
    sub = node.create_subscription(DiagnosticArray, '/diagnostics', got.append, 10)
    start = time.monotonic()
    wait_for(executor, lambda: got and time.monotonic() - start > after_s, SPIN_TIMEOUT_S,
             'a diagnostics report')
    got.clear()
    wait_for(executor, lambda: got, SPIN_TIMEOUT_S, 'a diagnostics report')
    node.destroy_subscription(sub)
    report = got[-1]
    return {s.name.split(': ', 1)[-1]: {kv.key: kv.value for kv in s.values} | {
        '_message': s.message, '_level': s.level} for s in report.status}


def vm_kib(pid: int, key: str) -> int:
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith(key + ':'):
                return int(line.split()[1])
    raise AssertionError(f'no {key} in /proc/{pid}/status')


def loadavg() -> str:
    with open('/proc/loadavg') as f:
        return ' '.join(f.read().split()[:3])


def test_overload_every_request_is_answered_refused_or_counted_dropped(tmp_path):
    """4 clients x 500 get_pose/s: answered + refused + dropped == sent, from /diagnostics."""
    import json
    import subprocess
    import sys

    from pose_interp.ros.client import PoseInterpClient

    from helpers import client_node, start_node_process, stop_process
    proc = start_node_process(node_params(tmp_path))
    try:
        with client_node('pose_interp_req_overload') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            t = feed_process(node, executor, client)
            before = service_report(node, executor, 0.0)['service get_pose']
            clients = [subprocess.Popen(
                [sys.executable, CLIENT_SCRIPT, f'load_{i}', '500', '3', '1', str(int(t[50]))],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                for i in range(4)]
            outs = []
            for c in clients:
                out, err = c.communicate(timeout=120)
                assert c.returncode == 0, err[-2000:]
                outs.append(json.loads(out.strip().splitlines()[-1]))
            after = service_report(node, executor, 0.6)['service get_pose']
    finally:
        stop_process(proc, 20.0)
    sent = sum(o['sent'] for o in outs)
    answered = int(after['answered']) - int(before['answered'])
    refused = int(after['refused']) - int(before['refused'])
    busy = int(after['busy']) - int(before['busy'])
    dropped = int(after['dropped']) - int(before['dropped'])
    print(f'4 x 500 get_pose/s for 3 s (load {loadavg()}): sent {sent}; node: answered '
          f'{answered}, refused {refused} (busy {busy}), dropped {dropped}; clients: '
          f'answered {sum(o["answered"] for o in outs)}, refused '
          f'{sum(o["refused"] for o in outs)}, unanswered {sum(o["unanswered"] for o in outs)}')
    # what the clients saw agrees with the node's counts, exactly for what the node answered
    assert sum(o['answered'] for o in outs) == answered
    assert sum(o['refused'] for o in outs) == refused
    # every request is accounted for: the node takes through librcl (ros/rcl_direct.py), which
    # gives each request's client, so the dropped ones are counted per client, exactly
    assert answered + refused + dropped == sent
    assert sum(o['unanswered'] for o in outs) == dropped


def test_a_request_over_max_stamps_is_refused_before_it_is_built(tmp_path):
    from builtin_interfaces.msg import Time
    from pose_interp_interfaces.srv import GetPose

    from pose_interp.ros.client import PoseInterpClient

    from helpers import client_node, start_node_process, stop_process
    proc = start_node_process(node_params(tmp_path))
    try:
        with client_node('pose_interp_req_big') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            t = feed_process(node, executor, client, 20)
            rss_before = vm_kib(proc.pid, 'VmRSS')
            request = GetPose.Request(source='a', stamps=[
                Time(sec=int(t[0]) // NS_PER_S, nanosec=i) for i in range(1_000_000)])
            start = time.perf_counter()
            response = client._call(client.get_pose_client, request, 60.0)
            took_s = time.perf_counter() - start
            rss_peak = vm_kib(proc.pid, 'VmHWM')
            rss_after = vm_kib(proc.pid, 'VmRSS')
    finally:
        stop_process(proc, 20.0)
    print(f'1M-stamp get_pose over max_stamps: refused in {took_s:.3f} s (client side, with '
          f'DDS), node RSS {rss_before / 1024:.0f} MiB before, peak {rss_peak / 1024:.0f} MiB, '
          f'{rss_after / 1024:.0f} MiB after (load {loadavg()})')
    assert not response.success
    assert '1000000 stamps requested; at most max_stamps=100000' in response.message
    # the C message (8 bytes a stamp) and DDS's buffers, not 1M Python Time objects (136 MiB)
    assert rss_peak - rss_before < 100 * 1024


def test_a_one_stamp_caller_beside_a_100k_stamp_caller(tmp_path):
    """Prints the one-stamp caller's p99 (target <= 10 ms); asserts only that it is served."""
    import json
    import subprocess
    import sys

    from pose_interp.ros.client import PoseInterpClient

    from helpers import client_node, start_node_process, stop_process
    proc = start_node_process(node_params(tmp_path))
    try:
        with client_node('pose_interp_req_small') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            t = feed_process(node, executor, client)
            big = subprocess.Popen(
                [sys.executable, CLIENT_SCRIPT, 'big', '0', '8', '100000', str(int(t[10]))],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            time.sleep(2.0)  # the big caller has started its loop
            rtt_ms = []
            for _ in range(100):
                start = time.perf_counter()
                _, _, status, response = client.get_pose_arrays('a', [int(t[50])])
                rtt_ms.append((time.perf_counter() - start) * 1e3)
                assert response.success and status[0] == 0, response.message
                time.sleep(0.05)  # 20 Hz
            out, err = big.communicate(timeout=120)
            assert big.returncode == 0, err[-2000:]
            big_out = json.loads(out.strip().splitlines()[-1])
    finally:
        stop_process(proc, 20.0)
    rtt_ms.sort()
    print(f'one-stamp get_pose at 20 Hz beside back-to-back 100k-stamp get_pose '
          f'(load {loadavg()}): p50 {rtt_ms[50]:.2f} ms, p99 {rtt_ms[98]:.2f} ms, max '
          f'{rtt_ms[-1]:.2f} ms; big caller: {big_out}')
    assert big_out['answered'] >= 1


def test_use_sim_time_without_clock_keeps_diagnostics_and_clears_once(tmp_path):
    from rcl_interfaces.srv import SetParameters

    from pose_interp.ros.client import PoseInterpClient

    from helpers import client_node, start_node_process, stop_process
    proc = start_node_process(node_params(tmp_path))
    try:
        with client_node('pose_interp_req_sim') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            feed_process(node, executor, client, 20)
            params = node.create_client(SetParameters, '/pose_interp/set_parameters')
            assert params.wait_for_service(timeout_sec=SPIN_TIMEOUT_S)
            future = params.call_async(SetParameters.Request(parameters=[
                Parameter('use_sim_time', value=True).to_parameter_msg()]))
            wait_for(executor, future.done, SPIN_TIMEOUT_S, 'set use_sim_time')
            assert future.result().results[0].successful
            # no /clock: the node's clock stands still; the reports go on and say so
            report = service_report(node, executor, 3.0)
    finally:
        code, out, err, _ = stop_process(proc, 20.0)
    clock = report['clock']
    assert clock['use_sim_time'] == 'true' and 'no /clock' in clock['_message']
    assert report['source a']['clears'] == '1'  # the switch of clock type, once
    assert err.count('cleared every source') == 1, err[-3000:]


def test_a_large_get_pose_answer_written_from_arrays_is_the_same_answer(tmp_path):
    """Over 500 stamps the poses go from arrays into the C message: the same as get_poses."""
    from builtin_interfaces.msg import Time
    from pose_interp_interfaces.srv import GetPose

    from pose_interp.ros.client import PoseInterpClient

    from helpers import client_node, start_node_process, stop_process
    proc = start_node_process(node_params(tmp_path))
    try:
        with client_node('pose_interp_req_fill') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            t = feed_process(node, executor, client, 50)
            # inside, outside (NO_DATA-like statuses, NaN poses) and an odd nanosec
            t_ns = np.linspace(int(t[0]) - NS_PER_S, int(t[-1]) + NS_PER_S, 1200).astype(
                np.int64)
            request = GetPose.Request(source='a', with_twist=True, with_covariance=True, stamps=[
                Time(sec=int(x) // NS_PER_S, nanosec=int(x) % NS_PER_S) for x in t_ns])
            response = client._call(client.get_pose_client, request, SPIN_TIMEOUT_S)
            packed_answer = client.get_poses('a', t_ns, with_twist=True, with_covariance=True)
            p, q, status, v, packed = (packed_answer.p, packed_answer.q, packed_answer.status,
                                       packed_answer.v, packed_answer.response)
    finally:
        stop_process(proc, 20.0)
    assert response.success and packed.success, (response.message, packed.message)
    assert len(response.poses) == len(t_ns) == len(response.twists)
    assert [s for s in response.status] == status.tolist()
    assert {pose.header.frame_id for pose in response.poses} == {'world'}
    assert [(pose.header.stamp.sec, pose.header.stamp.nanosec) for pose in response.poses] == \
        [(s.sec, s.nanosec) for s in request.stamps]
    got_p = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                      for m in response.poses])
    got_q = np.array([[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                       m.pose.orientation.w] for m in response.poses])
    assert np.array_equal(got_p, p, equal_nan=True) and np.array_equal(got_q, q, equal_nan=True)
    assert np.isnan(p).any() and not np.isnan(p).all()  # both kinds of stamp were asked
    assert np.array_equal(np.array([[tw.linear.x, tw.linear.y, tw.linear.z]
                                    for tw in response.twists]), v, equal_nan=True)
    assert len(response.covariances) == 36 * len(t_ns)  # set on the answer beside the fill
    assert np.array_equal(np.asarray(response.covariances), np.asarray(packed.covariances),
                          equal_nan=True)


def test_get_average_with_400_repeats_loses_nothing_on_another_source(tmp_path):
    """The node as a process: 400 x one source, l1, while another source streams at 200 Hz."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from pose_interp.ros.client import PoseInterpClient

    from helpers import client_node, start_node_process, stop_process
    params = tmp_path / 'params.yaml'
    params.write_text(
        'pose_interp:\n  ros__parameters:\n    sources: [a, s0]\n    diagnostics_rate_hz: 2.0\n'
        '    a:\n      topic: /req/a\n      method: linear\n      window_s: 600.0\n'
        '      qos_depth: 200\n'
        '    s0:\n      topic: /req/s0\n      method: linear\n      window_s: 600.0\n'
        '      qos_depth: 1000\n')
    n = 10000
    proc = start_node_process(params)
    try:
        with client_node('pose_interp_req_avg') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
            pub_s0 = node.create_publisher(PoseStamped, '/req/s0', qos)
            pub_a = node.create_publisher(PoseStamped, '/req/a', qos)
            wait_for(executor, lambda: pub_s0.get_subscription_count() > 0 and
                     pub_a.get_subscription_count() > 0, SPIN_TIMEOUT_S, 'the node subscribed')
            t, p, q = helix_samples(n, rate_hz=100.0)
            for i0 in range(0, n, 500):  # in bursts the node's 1000-deep queue holds
                for i in range(i0, min(i0 + 500, n)):
                    pub_s0.publish(conv.pose_stamped(int(t[i]), 'world', p[i], q[i]))
                last = int(t[min(i0 + 499, n - 1)])
                wait_for(executor, lambda last=last: client.get_pose_arrays(
                    's0', [last])[2][0] == 0, SPIN_TIMEOUT_S, f'sample {i0 + 499} held')
            ta, pa, qa = helix_samples(4000, rate_hz=200.0)
            sent = [0]
            done = threading.Event()

            def stream_a():  # 200 Hz on the other source while get_average runs
                for i in range(len(ta)):
                    if done.is_set() and i > 400:
                        break
                    pub_a.publish(conv.pose_stamped(int(ta[i]), 'world', pa[i], qa[i]))
                    sent[0] += 1
                    time.sleep(0.005)
            streamer = threading.Thread(target=stream_a)
            streamer.start()
            time.sleep(0.5)
            took = []
            for method in ('chordal', 'l1'):
                start = time.perf_counter()
                response = client.get_average(['s0'] * 400, int(t[0]), int(t[-1]),
                                              method=method, timeout_s=60.0)
                took.append(time.perf_counter() - start)
                assert response.success, response.message
                assert response.samples_used == n
            done.set()
            streamer.join()
            report = service_report(node, executor, 1.0)
            rss_peak = vm_kib(proc.pid, 'VmHWM')
    finally:
        stop_process(proc, 20.0)
    a = report['source a']
    print(f'get_average s0 x 400 over {n} samples (node process, load {loadavg()}): chordal '
          f'{took[0]:.3f} s, l1 {took[1]:.3f} s; node RSS peak {rss_peak / 1024:.0f} MiB; '
          f"source a: {sent[0]} sent, lost {a['lost']}, held {a['samples_held']}")
    assert a['lost'] == '0'
    assert int(a['samples_held']) == sent[0]
