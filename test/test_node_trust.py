"""
Trust on a robot (issue 9), over real DDS: the node's behaviour and the bad-input catalogue.

Lost samples counted, ingest not starved by a large request, reset as a fresh start, bag loops,
the clock-jump log.

The node runs in-process (a private Context, the node and a driver on one executor, as in
``test_node.py``) except where the service thread of the real process matters (a large request
during ingest), where it is started the way a user starts it. Every case of the catalogue in
``docs/trust-node.md`` is one parameter set of :func:`test_catalogue_sample` or
:func:`test_catalogue_request`, named by its id.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import re
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from test_node import Harness  # noqa: E402

from pose_interp import time_policy as tp  # noqa: E402
from pose_interp.core import status as st  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402

from helpers import (  # noqa: E402
    NS_PER_S,
    T0_NS,
    client_node,
    helix_samples,
    start_node_process,
    stop_process,
)

SPIN_TIMEOUT_S = 30.0
STEP_NS = NS_PER_S // 10  # the base stream: 10 Hz
BASE_SAMPLES = 50
WINDOW_S = 30.0
INT32_MAX = 2 ** 31 - 1


def rosout(h: Harness) -> list[str]:
    """The node's log lines, as they arrive on /rosout (the list fills while spinning)."""
    lines: list[str] = []
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    h.driver.create_subscription(
        Log, '/rosout', lambda m: lines.append(m.msg) if m.name == 'pose_interp' else None, qos)
    return lines


def diagnostics(h: Harness) -> list[DiagnosticArray]:
    """Every /diagnostics report (the list fills while spinning)."""
    got: list[DiagnosticArray] = []
    h.driver.create_subscription(DiagnosticArray, '/diagnostics', got.append, 10)
    return got


def report_after(h: Harness, got: list, t_ns: int) -> dict:
    """``{status name: (level, message, values)}`` of the first report stamped after ``t_ns``."""
    wait_for(h.executor, lambda: got and conv.stamp_to_ns(got[-1].header.stamp) > t_ns,
             SPIN_TIMEOUT_S, 'a diagnostics report')
    return {s.name: (s.level, s.message, {kv.key: kv.value for kv in s.values})
            for s in got[-1].status}


def publish(pub, t_ns: int, p, q, frame: str = 'world') -> None:
    pub.publish(conv.pose_stamped(int(t_ns), frame, p, q))


def feed_and_wait(h: Harness, source: str, topic: str, msgs) -> None:
    """Publish ``(t_ns, p, q, frame)`` messages and spin until the node received them all."""
    pub = h.publisher(topic)
    state = h.node.sources[source]
    target = state.received + len(msgs)
    for i, (t, p, q, frame) in enumerate(msgs):
        publish(pub, t, p, q, frame)
        if i % 50 == 49:
            done = target - len(msgs) + i + 1
            wait_for(h.executor, lambda: state.received >= done, SPIN_TIMEOUT_S, f'sample {i}')
    wait_for(h.executor, lambda: state.received >= target, SPIN_TIMEOUT_S,
             f'{len(msgs)} samples on {topic}')


def stream(t0_ns: int, n: int, frame: str = 'world', step_ns: int = STEP_NS):
    t, p, q = helix_samples(n, NS_PER_S / step_ns, t0_ns)
    return [(int(ti), tuple(pi), tuple(qi), frame) for ti, pi, qi in
            zip(t.tolist(), p.tolist(), q.tolist())]


# ---------------------------------------------------------------------------------------------
# Lost samples


@pytest.mark.parametrize('qos', ['reliable', 'best_effort'])
def test_samples_overwritten_in_the_queue_are_counted_lost_in_diagnostics_and_the_log(
        make_harness, qos):
    params = {'sources': ['a'], 'a.topic': '/trust/lost', 'a.method': 'linear',
              'a.qos': qos, 'a.qos_depth': 5, 'a.window_s': 600.0,
              'diagnostics_rate_hz': 2.0}
    h = make_harness(params)
    log = rosout(h)
    got = diagnostics(h)
    pub = h.publisher('/trust/lost')
    state = h.node.sources['a']
    counter = h.node.inputs.lost['a']
    msgs = stream(T0_NS, 400)
    # The first message of a publisher is the count's baseline (a subscriber that joins late
    # cannot tell what it missed before); then the node does not spin while the rest go out,
    # and its reader keeps the last 5 of them.
    feed_and_wait(h, 'a', '/trust/lost', msgs[:1])
    for t, p, q, frame in msgs[1:]:
        publish(pub, t, p, q, frame)
    wait_for(h.executor, lambda: state.received + counter.lost >= len(msgs), SPIN_TIMEOUT_S,
             lambda: f'every sample held or counted ({state.received} + {counter.lost})')
    h.spin_for(0.5)
    assert counter.lost > 0 and counter.method == 'sequence_numbers'
    # every sample published is either received or counted lost, exactly
    assert state.received + counter.lost == len(msgs)
    assert len(state) == state.received
    report = report_after(h, got, h.node.get_clock().now().nanoseconds)
    level, message, values = report['pose_interp: source a']
    assert values['lost'] == str(counter.lost)
    assert values['lost_method'] == 'sequence_numbers'
    assert 'lost_event' in values
    # the first report after the burst says ERROR (saturated); a later one may have calmed down
    burst = [s for arr in got for s in arr.status if s.name == 'pose_interp: source a'
             and s.level == DiagnosticStatus.ERROR and 'saturated' in s.message]
    assert burst, [(s.level, s.message) for arr in got for s in arr.status]
    assert level in (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)
    wait_for(h.executor, lambda: any('lost before the callback' in line for line in log),
             SPIN_TIMEOUT_S, lambda: f'the lost-samples log line, got {log}')
    line = next(line for line in log if 'lost before the callback' in line)
    assert "source 'a'" in line and 'sequence_numbers' in line


def test_two_publishers_on_one_topic_are_told_apart_by_their_number_streams(context):
    h = Harness(context, {'sources': ['a'], 'a.topic': '/trust/two', 'a.qos_depth': 5,
                          'a.window_s': 600.0, 'diagnostics_rate_hz': 0.0})
    other = rclpy.create_node('pose_interp_test_other', context=context)
    h.executor.add_node(other)
    try:
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        pub_b = other.create_publisher(PoseStamped, '/trust/two', qos)
        pub_a = h.publisher('/trust/two')
        wait_for(h.executor, lambda: pub_b.get_subscription_count() > 0, SPIN_TIMEOUT_S,
                 'the second publisher matched')
        state = h.node.sources['a']
        counter = h.node.inputs.lost['a']
        # two interleaved streams of one source: their stamps interleave too (even / odd)
        msgs = stream(T0_NS, 400, step_ns=STEP_NS // 2)
        for k, (t, p, q, frame) in enumerate(msgs[:2]):  # each publisher's baseline
            publish(pub_a if k % 2 else pub_b, t, p, q, frame)
        wait_for(h.executor, lambda: state.received >= 2, SPIN_TIMEOUT_S, 'the baselines')
        for k, (t, p, q, frame) in enumerate(msgs[2:]):
            publish(pub_a if k % 2 else pub_b, t, p, q, frame)
        wait_for(h.executor, lambda: state.received + counter.lost >= len(msgs),
                 SPIN_TIMEOUT_S, 'every sample held or counted')
        h.spin_for(0.5)
        assert counter.method == 'sequence_numbers_interleaved' and counter.streams == 2
        assert state.received + counter.lost == len(msgs)
    finally:
        h.close()
        other.destroy_node()


def test_transforms_lost_on_tf_are_counted_for_every_source_on_it(make_harness):
    from pose_interp.ros.qos import tf_profile
    tf_type = conv.tf_message_type()
    params = {'sources': ['base', 'arm'], 'diagnostics_rate_hz': 0.0,
              'base.type': 'TF', 'base.parent_frame': 'odom', 'base.child_frame': 'base_link',
              'base.qos_depth': 5,
              'arm.type': 'TF', 'arm.parent_frame': 'base_link', 'arm.child_frame': 'arm',
              'arm.qos_depth': 5}
    h = make_harness(params)
    pub = h.driver.create_publisher(tf_type, '/tf', tf_profile(5000))
    wait_for(h.executor, lambda: pub.get_subscription_count() > 0, SPIN_TIMEOUT_S,
             'a /tf subscriber')
    msgs = stream(T0_NS, 300)

    def tf_msg(t, p, q):
        return tf_type(transforms=[conv.transform_stamped(t, 'odom', 'base_link', p, q),
                                   conv.transform_stamped(t, 'base_link', 'arm', p, q)])
    base, arm = h.node.sources['base'], h.node.sources['arm']
    pub.publish(tf_msg(*msgs[0][:3]))
    wait_for(h.executor, lambda: base.received >= 1, SPIN_TIMEOUT_S, 'the baseline')
    for t, p, q, _ in msgs[1:]:
        pub.publish(tf_msg(t, p, q))
    lost = h.node.inputs.lost
    wait_for(h.executor, lambda: base.received + lost['base'].lost >= len(msgs),
             SPIN_TIMEOUT_S, 'every transform held or counted')
    assert lost['base'].lost > 0 and lost['base'].method == 'sequence_numbers'
    for state, name in ((base, 'base'), (arm, 'arm')):
        assert state.received + lost[name].lost == len(msgs)


# ---------------------------------------------------------------------------------------------
# Serving does not starve ingest (the node as a process: its services have their own thread)


def test_samples_arriving_during_a_100k_stamp_request_are_all_kept(tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text(
        'pose_interp:\n  ros__parameters:\n    sources: [a]\n    max_request_s: 60.0\n'
        '    diagnostics_rate_hz: 2.0\n'
        '    a:\n      topic: /trust/ingest\n      method: spline\n      window_s: 600.0\n'
        '      qos_depth: 200\n')
    proc = start_node_process(params)
    try:
        with client_node('pose_interp_trust_ingest') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            got = []
            node.create_subscription(DiagnosticArray, '/diagnostics', got.append, 10)
            qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
            pub = node.create_publisher(PoseStamped, '/trust/ingest', qos)
            wait_for(executor, lambda: pub.get_subscription_count() > 0, SPIN_TIMEOUT_S,
                     'the node subscribed')
            msgs = stream(T0_NS, 2200, step_ns=NS_PER_S // 500)
            first, rest = msgs[:200], msgs[200:]
            for t, p, q, frame in first:
                publish(pub, t, p, q, frame)
                time.sleep(0.001)
            wait_until_ok(client, 'a', first[-1][0])
            published_during = [0]
            in_flight = threading.Event()

            def keep_publishing():
                for t, p, q, frame in rest:
                    publish(pub, t, p, q, frame)
                    if in_flight.is_set():
                        published_during[0] += 1
                    time.sleep(0.002)  # about 500 Hz
            thread = threading.Thread(target=keep_publishing)
            thread.start()
            stamps = np.linspace(first[5][0], first[-1][0], 100_000).astype(np.int64)
            in_flight.set()
            response = client.get_pose('a', stamps.tolist(), timeout_s=300.0)
            in_flight.clear()
            thread.join()
            assert response.success, response.message
            assert len(response.poses) == 100_000
            assert all(code == st.OK for code in response.status), response.message
            assert published_during[0] > 0  # the request was in flight while samples came
            wait_until_ok(client, 'a', msgs[-1][0])
            now_ns = node.get_clock().now().nanoseconds
            wait_for(executor, lambda: got and conv.stamp_to_ns(got[-1].header.stamp) > now_ns,
                     SPIN_TIMEOUT_S, 'a report after the feed')
            values = {kv.key: kv.value for s in got[-1].status if s.name.endswith('source a')
                      for kv in s.values}
            assert values['samples_held'] == str(len(msgs)), values
            assert values['lost'] == '0'
            assert sum(int(v) for k, v in values.items() if k.startswith('drops_')) == 0
    finally:
        stop_process(proc, 20.0)


def wait_until_ok(client, source: str, t_ns: int) -> None:
    deadline = time.monotonic() + SPIN_TIMEOUT_S
    while True:
        _, _, status, _ = client.get_pose_arrays(source, [t_ns])
        if status[0] == st.OK:
            return
        assert time.monotonic() < deadline, f'{source} never held {t_ns}'
        time.sleep(0.05)


# ---------------------------------------------------------------------------------------------
# Reset, bag loops, the clock


def output_params() -> dict:
    return {'sources': ['a'], 'a.topic': '/trust/a', 'a.method': 'linear',
            'outputs': ['out'], 'out.source': 'a', 'out.rate_hz': 50.0, 'out.delay_s': 0.0,
            'diagnostics_rate_hz': 5.0}


def test_reset_is_a_fresh_start_another_frame_is_accepted_and_outputs_publish_again(
        make_harness):
    h = make_harness(output_params())
    got = diagnostics(h)
    poses = []
    h.driver.create_subscription(PoseStamped, '/pose_interp/out/pose', poses.append, 100)
    first = stream(T0_NS, 30)
    feed_and_wait(h, 'a', '/trust/a', first)
    wait_for(h.executor, lambda: poses and conv.stamp_to_ns(poses[-1].header.stamp)
             == first[-1][0], SPIN_TIMEOUT_S, 'the output at the first bag')
    state = h.node.sources['a']
    assert state.parent_frame == 'world'
    assert h.client.reset().success
    # a second bag, in another frame and earlier: taken whole, and the output follows it
    second = stream(T0_NS - 100 * NS_PER_S, 30, frame='map')
    feed_and_wait(h, 'a', '/trust/a', second)
    assert sum(state.drops.values()) == 0 and len(state) == 30
    assert state.parent_frame == 'map'
    wait_for(h.executor, lambda: conv.stamp_to_ns(poses[-1].header.stamp) == second[-1][0],
             SPIN_TIMEOUT_S, 'the output at the second bag')
    assert poses[-1].header.frame_id == 'map'
    _, _, status, _ = h.client.get_pose_arrays('a', [second[5][0] + 1, first[5][0] + 1])
    assert list(status) == [st.OK, st.OUT_OF_RANGE]
    report = report_after(h, got, h.node.get_clock().now().nanoseconds)
    level, message, values = report['pose_interp: output out']
    assert int(values['published']) >= 2 and 'skipped_no_new_sample' in values
    assert 'published' in message


def test_a_bag_loop_clears_keeps_serving_and_the_output_publishes_the_second_pass(make_harness):
    h = make_harness(output_params())
    log = rosout(h)
    poses = []
    h.driver.create_subscription(PoseStamped, '/pose_interp/out/pose', poses.append, 100)
    bag = stream(T0_NS, 40)
    feed_and_wait(h, 'a', '/trust/a', bag)
    wait_for(h.executor, lambda: poses and conv.stamp_to_ns(poses[-1].header.stamp)
             == bag[-1][0], SPIN_TIMEOUT_S, 'the output at the first pass')
    seen = len(poses)
    feed_and_wait(h, 'a', '/trust/a', bag)  # the same bag again: a loop
    state = h.node.sources['a']
    assert state.clears == 1 and len(state) == len(bag) and sum(state.drops.values()) == 0
    wait_for(h.executor, lambda: len(poses) > seen and conv.stamp_to_ns(
        poses[-1].header.stamp) == bag[-1][0], SPIN_TIMEOUT_S, 'the output at the second pass')
    second_pass = [conv.stamp_to_ns(m.header.stamp) for m in poses[seen:]]
    assert second_pass[-1] == bag[-1][0]
    p, _, status, _ = h.client.get_pose_arrays('a', [bag[10][0], bag[30][0]])
    assert list(status) == [st.OK, st.OK]
    np.testing.assert_allclose(p, [bag[10][1], bag[30][1]], atol=1e-9)
    wait_for(h.executor, lambda: any('restarted' in line for line in log), SPIN_TIMEOUT_S,
             lambda: f'the restart log line, got {log}')


def test_the_last_samples_after_a_pause_are_served_once_the_stream_is_quiet(make_harness):
    # use_sim_time and no /clock, as after a player stopped: only a steady clock goes on.
    h = make_harness({'sources': ['a'], 'a.topic': '/trust/end', 'a.method': 'linear',
                      'use_sim_time': True, 'diagnostics_rate_hz': 0.0})
    log = rosout(h)
    base = stream(T0_NS, BASE_SAMPLES)
    tail = stream(base[-1][0] + 3 * NS_PER_S, tp.RESUME_RUN_SAMPLES - 1)
    feed_and_wait(h, 'a', '/trust/end', base + tail)
    state = h.node.sources['a']
    assert state.policy.held == len(tail) and state.newest_ns == base[-1][0]
    wait_for(h.executor, lambda: state.newest_ns == tail[-1][0], SPIN_TIMEOUT_S,
             'the held samples kept')
    _, _, status, _ = h.client.get_pose_arrays('a', [t for t, _, _, _ in tail])
    assert list(status) == [st.OK] * len(tail)
    assert state.policy.held == 0 and sum(state.drops.values()) == 0
    assert len(state) == BASE_SAMPLES + len(tail)
    wait_for(h.executor, lambda: any('kept 2 sample(s) held back' in m for m in log),
             SPIN_TIMEOUT_S, 'the log line')


def test_a_clock_jump_back_logs_its_size_and_clears(make_harness):
    from rosgraph_msgs.msg import Clock
    params = {'sources': ['a'], 'a.topic': '/trust/a', 'a.method': 'linear',
              'use_sim_time': True, 'diagnostics_rate_hz': 0.0}
    h = make_harness(params)
    log = rosout(h)
    clock_pub = h.driver.create_publisher(Clock, '/clock', 10)
    wait_for(h.executor, lambda: clock_pub.get_subscription_count() > 0, SPIN_TIMEOUT_S,
             '/clock subscriber')
    msgs = stream(T0_NS, 10)
    clock_pub.publish(Clock(clock=conv.ns_to_stamp(msgs[-1][0])))
    wait_for(h.executor, lambda: h.node.get_clock().now().nanoseconds == msgs[-1][0],
             SPIN_TIMEOUT_S, 'sim time')
    feed_and_wait(h, 'a', '/trust/a', msgs)
    state = h.node.sources['a']
    assert len(state) == 10
    clock_pub.publish(Clock(clock=conv.ns_to_stamp(msgs[-1][0] - 60 * NS_PER_S)))
    wait_for(h.executor, lambda: state.clears >= 1, SPIN_TIMEOUT_S, 'the clear on the jump')
    wait_for(h.executor, lambda: any('cleared every source' in line for line in log),
             SPIN_TIMEOUT_S, lambda: f'the jump log line, got {log}')
    line = next(line for line in log if 'cleared every source' in line)
    assert 'the clock jumped back (-60.000 s)' in line, line
    assert 'changed type' not in line


def test_pose_interp_play_loop_into_a_node_process_clears_once_per_pass_and_keeps_serving(
        tmp_path):
    import subprocess

    from pose_interp.io.bags import write_pose_bag

    from helpers import cli_exe
    # a short bag (3 s at 50 Hz), played twice: the second pass restarts 3 s earlier
    t, p, q = helix_samples(150, 50.0)
    bag = write_pose_bag(tmp_path / 'loop.mcap', t, p, q, topic='/loop/pose', frame_id='map')
    params = tmp_path / 'params.yaml'
    params.write_text(
        'pose_interp:\n  ros__parameters:\n    sources: [a]\n    diagnostics_rate_hz: 2.0\n'
        '    a:\n      topic: /loop/pose\n      method: linear\n      window_s: 600.0\n'
        '      qos_depth: 5000\n')
    proc = start_node_process(params)
    try:
        with client_node('pose_interp_trust_loop') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            got = []
            node.create_subscription(DiagnosticArray, '/diagnostics', got.append, 10)
            run = subprocess.run(
                ['timeout', '-k', '5', '120', str(cli_exe()), 'play', str(bag), '--loop',
                 '--max-loops', '2', '--rate', '2', '--wait-subscribers', '20',
                 '--start-delay', '0.5', '--quiet'],
                capture_output=True, text=True, timeout=130)
            assert run.returncode == 0, run.stderr
            wait_until_ok(client, 'a', int(t[-1]))
            now_ns = node.get_clock().now().nanoseconds

            def settled():
                if not got or conv.stamp_to_ns(got[-1].header.stamp) <= now_ns:
                    return False
                values = {kv.key: kv.value for s in got[-1].status
                          if s.name.endswith('source a') for kv in s.values}
                return values.get('samples_held') == str(len(t))
            wait_for(executor, settled, SPIN_TIMEOUT_S, lambda: f'150 held, got {got[-1:]}')
            values = {kv.key: kv.value for s in got[-1].status if s.name.endswith('source a')
                      for kv in s.values}
            assert values['clears'] == '1' and values['lost'] == '0'
            assert sum(int(v) for k, v in values.items() if k.startswith('drops_')) == 0
            mids = (t[:-1] + np.diff(t) // 2)[::10]
            p_n, _, status, _ = client.get_pose_arrays('a', mids.tolist())
            assert list(status) == [st.OK] * len(mids)
            p_ref = (p[:-1] + p[1:])[::10] / 2  # linear, at the middle of each bracket
            assert np.max(np.abs(p_n - p_ref)) < 1e-9
    finally:
        stop_process(proc, 20.0)


# ---------------------------------------------------------------------------------------------
# The bad-input catalogue: samples


@dataclass(frozen=True)
class SampleCase:
    """
    A catalogue case: messages after a base stream, and what the source must hold after them.

    ``bad(base, now_ns)`` gives the ``(t_ns, p, q, frame)`` messages; ``after`` good samples
    continuing the base stream follow (from ``after_from_s`` past its newest). ``drops``:
    the counters expected; ``kept``: samples held beyond the base and the ``after`` ones.
    """

    id: str
    outcome: str
    bad: object
    drops: dict = field(default_factory=dict)
    kept: int = 0
    clears: int = 0
    after: int = 3
    after_from_s: float = 0.1
    intact: bool = True


Q1 = (0.0, 0.0, 0.0, 1.0)
NAN = math.nan
INF = math.inf


def newest(base):
    return base[-1][0]


def one(t, p=(0.0, 0.0, 0.0), q=Q1, frame='world'):
    return [(int(t), p, q, frame)]


SAMPLE_CASES = [
    SampleCase('nan_position', 'dropped: non_finite_position',
               lambda b, now: one(newest(b) + 1, (NAN, 0.0, 0.0)),
               {'non_finite_position': 1}),
    SampleCase('inf_position', 'dropped: non_finite_position',
               lambda b, now: one(newest(b) + 1, (0.0, INF, 0.0)),
               {'non_finite_position': 1}),
    SampleCase('minus_inf_position', 'dropped: non_finite_position',
               lambda b, now: one(newest(b) + 1, (0.0, 0.0, -INF)),
               {'non_finite_position': 1}),
    SampleCase('zero_quaternion', 'dropped: bad_quaternion',
               lambda b, now: one(newest(b) + 1, q=(0.0, 0.0, 0.0, 0.0)),
               {'bad_quaternion': 1}),
    SampleCase('nan_quaternion', 'dropped: bad_quaternion',
               lambda b, now: one(newest(b) + 1, q=(NAN, 0.0, 0.0, 1.0)),
               {'bad_quaternion': 1}),
    SampleCase('half_norm_quaternion', 'dropped: bad_quaternion',
               lambda b, now: one(newest(b) + 1, q=(0.0, 0.0, 0.0, 0.5)),
               {'bad_quaternion': 1}),
    SampleCase('norm_1_02_quaternion', 'dropped: bad_quaternion (beyond the 1e-2 tolerance)',
               lambda b, now: one(newest(b) + 1, q=(0.0, 0.0, 0.0, 1.02)),
               {'bad_quaternion': 1}),
    SampleCase('norm_1_0001_quaternion', 'kept, normalised (within tolerance)',
               lambda b, now: one(newest(b) + STEP_NS // 2, q=(0.0, 0.0, 0.0, 1.0001)),
               kept=1),
    SampleCase('negative_w_quaternion', 'kept (the same rotation)',
               lambda b, now: one(newest(b) + STEP_NS // 2, q=(0.0, 0.0, 0.0, -1.0)),
               kept=1),
    SampleCase('stamp_zero', 'dropped: bad_stamp', lambda b, now: one(0), {'bad_stamp': 1}),
    SampleCase('stamp_negative', 'dropped: bad_stamp',
               lambda b, now: one(-5 * NS_PER_S), {'bad_stamp': 1}),
    SampleCase('stamp_int32_max', 'dropped: ahead_of_clock',
               lambda b, now: one(INT32_MAX * NS_PER_S), {'ahead_of_clock': 1}),
    SampleCase('stamp_2s_ahead_of_clock', 'dropped: ahead_of_clock (max_ahead_s 1)',
               lambda b, now: one(now + 2 * NS_PER_S), {'ahead_of_clock': 1}),
    SampleCase('stamp_newest_plus_10s', 'held, then dropped: jump_ahead (not continued)',
               lambda b, now: one(newest(b) + 10 * NS_PER_S), {'jump_ahead': 1}),
    SampleCase('two_stamps_far_ahead', 'held, then dropped: jump_ahead x2 (not a resume)',
               lambda b, now: one(newest(b) + 10 * NS_PER_S) + one(newest(b) + 11 * NS_PER_S),
               {'jump_ahead': 2}),
    SampleCase('three_stamps_far_ahead', 'taken as a resume (3 in a row); the real stream '
               'returns as a restart run and clears the source (5 samples)',
               lambda b, now: [(newest(b) + (10 + k) * NS_PER_S, (0.0, 0.0, 0.0), Q1, 'world')
                               for k in range(tp.RESUME_RUN_SAMPLES)],
               kept=-BASE_SAMPLES, clears=1, after=tp.RESTART_RUN_SAMPLES, intact=False),
    SampleCase('duplicate_stamp', 'dropped: duplicate_stamp',
               lambda b, now: one(newest(b), (9.0, 9.0, 9.0)), {'duplicate_stamp': 1}),
    SampleCase('out_of_order', 'dropped: out_of_order (0.15 s back)',
               lambda b, now: one(newest(b) - 3 * STEP_NS // 2, (9.0, 9.0, 9.0)),
               {'out_of_order': 1}),
    SampleCase('older_than_window', 'held, then dropped: too_old (40 s back, window 30 s)',
               lambda b, now: one(newest(b) - 40 * NS_PER_S), {'too_old': 1}),
    SampleCase('three_late_samples_5s_back', 'held, then dropped: out_of_order x3 (no clear)',
               lambda b, now: [(newest(b) - 5 * NS_PER_S + k, (0.0, 0.0, 0.0), Q1, 'world')
                               for k in range(3)],
               {'out_of_order': 3}),
    SampleCase('frame_mismatch', 'dropped: frame_mismatch',
               lambda b, now: one(newest(b) + 1, frame='elsewhere'), {'frame_mismatch': 1}),
    SampleCase('empty_frame', 'dropped: frame_mismatch',
               lambda b, now: one(newest(b) + 1, frame=''), {'frame_mismatch': 1}),
    SampleCase('second_bag_other_frame_no_reset', 'dropped: frame_mismatch x5 (/reset first)',
               lambda b, now: [(t, p, q, 'map') for t, p, q, _ in b[:5]],
               {'frame_mismatch': 5}),
    SampleCase('position_1e200', 'dropped: absurd_position',
               lambda b, now: one(newest(b) + 1, (1e200, 0.0, 0.0)), {'absurd_position': 1}),
    SampleCase('position_2e8', 'dropped: absurd_position (max_position_m 1e8)',
               lambda b, now: one(newest(b) + 1, (0.0, -2e8, 0.0)), {'absurd_position': 1}),
    SampleCase('resume_after_2s_pause', 'held, then kept with the next (a publisher restart)',
               lambda b, now: [], after_from_s=2.0),
    SampleCase('bag_loop', 'cleared, the loop kept (5 samples in a row restart earlier)',
               lambda b, now: b[:10], kept=10 - BASE_SAMPLES, clears=1, after=0,
               intact=False),
]


@pytest.fixture(scope='module')
def catalogue_node():
    ctx = Context()
    rclpy.init(context=ctx)
    params = {'sources': [c.id for c in SAMPLE_CASES] + ['empty'],
              'diagnostics_rate_hz': 0.0, 'max_stamps': 1000}
    for c in SAMPLE_CASES + [SampleCase('empty', '', None)]:
        params.update({f'{c.id}.topic': f'/catalogue/{c.id}', f'{c.id}.method': 'linear',
                       f'{c.id}.window_s': WINDOW_S})
    h = Harness(ctx, params)
    yield h
    h.close()
    rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize('case', SAMPLE_CASES, ids=lambda c: c.id)
def test_catalogue_sample(catalogue_node, case):
    h = catalogue_node
    now = h.node.get_clock().now().nanoseconds
    base = stream(now - 60 * NS_PER_S, BASE_SAMPLES)
    topic = f'/catalogue/{case.id}'
    feed_and_wait(h, case.id, topic, base)
    state = h.node.sources[case.id]
    assert len(state) == BASE_SAMPLES
    start = newest(base) + int(case.after_from_s * NS_PER_S)
    after = stream(start, case.after) if case.after else []
    now = h.node.get_clock().now().nanoseconds  # the feed may have taken seconds
    feed_and_wait(h, case.id, topic, case.bad(base, now) + after)
    drops = {k: v for k, v in state.drops.items() if v}
    assert drops == case.drops
    assert state.clears == case.clears
    assert len(state) == BASE_SAMPLES + case.after + case.kept
    assert state.policy.held == 0
    # the history is intact and served; the newest is the last good sample
    if case.intact:
        probe = [t + STEP_NS // 2 for t, _, _, _ in base[:-1:7]]
        p, _, status, response = h.client.get_pose_arrays(case.id, probe)
        assert response.success and list(status) == [st.OK] * len(probe)
        assert np.all(np.isfinite(p)) and np.max(np.abs(p)) < 10.0
    last = after[-1][0] if after else base[9][0]
    assert state.newest_ns == last


# ---------------------------------------------------------------------------------------------
# The bad-input catalogue: requests and parameters


def _fed(h: Harness, source: str) -> list:
    state = h.node.sources[source]
    if len(state) < BASE_SAMPLES:
        now = h.node.get_clock().now().nanoseconds
        feed_and_wait(h, source, f'/catalogue/{source}', stream(now - 60 * NS_PER_S,
                                                                BASE_SAMPLES))
    t, _, _ = state.samples()
    return t.tolist()


REQUEST_CASES = [
    ('get_pose_unknown_source', 'refused, naming it and the configured sources',
     lambda h, t: h.client.get_pose('nope', [t[5]]), "unknown source 'nope'"),
    ('get_pose_unknown_method', 'refused, naming the methods',
     lambda h, t: h.client.get_pose('nan_position', [t[5]], method='cubic'),
     "unknown method 'cubic'"),
    ('get_pose_too_many_stamps', 'refused, naming max_stamps',
     lambda h, t: h.client.get_pose('nan_position', [t[5]] * 1001), 'max_stamps=1000'),
    ('get_pose_no_stamps', 'answered: no poses', lambda h, t: h.client.get_pose(
        'nan_position', []), ''),
    ('get_pose_before_the_data', 'answered: OUT_OF_RANGE, NaN pose',
     lambda h, t: h.client.get_pose('nan_position', [t[0] - 10 * NS_PER_S]), 'OUT_OF_RANGE'),
    ('get_pose_no_samples', 'answered: NO_DATA', lambda h, t: h.client.get_pose(
        'empty', [t[5]]), 'NO_DATA'),
    ('get_pose_stamp_zero', 'answered: OUT_OF_RANGE', lambda h, t: h.client.get_pose(
        'nan_position', [0]), 'OUT_OF_RANGE'),
    ('get_average_no_sources', 'refused, naming the configured sources',
     lambda h, t: h.client.get_average([], t[0], t[5]), 'no sources given'),
    ('get_average_end_before_start', 'refused, naming both',
     lambda h, t: h.client.get_average(['nan_position'], t[5], t[0]), 'is before start'),
    ('get_average_no_samples', "refused: 'no samples'",
     lambda h, t: h.client.get_average(['empty'], t[0], t[5]), 'empty: no samples'),
    ('get_average_unknown_method', 'refused, naming the methods',
     lambda h, t: h.client.get_average(['nan_position'], t[0], t[5], method='mode'),
     "unknown averaging method 'mode'"),
    ('get_average_unknown_source', 'refused, naming it',
     lambda h, t: h.client.get_average(['nope'], t[0], t[5]), "unknown source 'nope'"),
]


@pytest.mark.parametrize('case_id, outcome, call, words', REQUEST_CASES,
                         ids=[c[0] for c in REQUEST_CASES])
def test_catalogue_request(catalogue_node, case_id, outcome, call, words):
    h = catalogue_node
    t = _fed(h, 'nan_position')
    before = {name: len(s) for name, s in h.node.sources.items()}
    response = call(h, t)
    assert response.success == outcome.startswith('answered'), response.message
    assert words in response.message
    if case_id.startswith('get_pose') and response.success:
        if words in ('OUT_OF_RANGE', 'NO_DATA'):
            assert response.status[0] == getattr(st, words)
            assert math.isnan(response.poses[0].pose.position.x)
        else:
            assert len(response.poses) == 0
    # a refused or empty request changes nothing
    assert {name: len(s) for name, s in h.node.sources.items()} == before


PARAMETER_CASES = [
    ('max_ahead_s_negative', 'max_ahead_s', -1.0),
    ('max_position_m_zero', 'max_position_m', 0.0),
    ('max_request_s_zero', 'max_request_s', 0.0),
]


@pytest.mark.parametrize('case_id, name, value', PARAMETER_CASES,
                         ids=[c[0] for c in PARAMETER_CASES])
def test_catalogue_parameter_refused(catalogue_node, case_id, name, value):
    h = catalogue_node
    before = getattr(h.node.config, name)
    result = h.node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful and name in result.reason
    assert getattr(h.node.config, name) == before


def test_catalogue_a_lowered_position_bound_and_a_short_request_bound_apply_at_once(
        catalogue_node):
    h = catalogue_node
    t = _fed(h, 'nan_position')
    state = h.node.sources['nan_position']
    try:
        assert h.node.set_parameters([Parameter('max_position_m', value=5.0)])[0].successful
        before = state.drops['absurd_position']
        feed_and_wait(h, 'nan_position', '/catalogue/nan_position',
                      one(state.newest_ns + STEP_NS, (6.0, 0.0, 0.0)))
        assert state.drops['absurd_position'] == before + 1
        # a request still being evaluated after max_request_s is refused between chunks
        assert h.node.set_parameters([Parameter('max_request_s', value=1e-6)])[0].successful
        h.node.set_parameters([Parameter('max_stamps', value=100_000)])
        stamps = np.linspace(t[0], t[-1], 20_000).astype(np.int64).tolist()
        response = h.client.get_pose('nan_position', stamps, timeout_s=60.0)
        assert not response.success and 'max_request_s=1e-06' in response.message
    finally:
        h.node.set_parameters([Parameter('max_position_m', value=1e8),
                               Parameter('max_request_s', value=5.0),
                               Parameter('max_stamps', value=1000)])


# ---------------------------------------------------------------------------------------------
# The node as a process: start-up refusals


def test_catalogue_a_missing_params_file_is_one_line_and_exit_1(tmp_path):
    proc = start_node_process(tmp_path / 'nope.yaml')
    code, out, err, _ = _wait(proc)
    assert code == 1
    assert 'nope.yaml' in err and 'no such file' in err
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1


def test_catalogue_a_node_without_sources_says_so_at_warn(tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    diagnostics_rate_hz: 0.0\n')
    # its own name: the catalogue's in-process node offers /pose_interp/... too
    proc = start_node_process(params, '-r', '__node:=pose_interp_nosources')
    try:
        with client_node('pose_interp_trust_nosources') as (node, executor):
            client = PoseInterpClient(node, executor, '/pose_interp_nosources')
            client.wait_for_services(SPIN_TIMEOUT_S)
    finally:
        code, out, err, _ = stop_process(proc, 20.0)
    text = out + err
    assert re.search(r'WARN.*no sources configured', text), text


def _wait(proc):
    try:
        out, err = proc.communicate(timeout=SPIN_TIMEOUT_S)
    except Exception:
        proc.kill()
        out, err = proc.communicate(timeout=SPIN_TIMEOUT_S)
    return proc.returncode, out, err, True
