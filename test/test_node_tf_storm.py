"""
Nothing one ``/tf`` message does stops the node (issue 20, items 1 and 2), over real DDS.

- A storm: one message naming 4000 new frames (the default budgets), with a ``chain`` source
  configured, into the node
  as a process (the message taken in steps that let go of the lock): the 200 Hz pose
  source beside it loses nothing, and one-stamp ``get_pose`` calls made meanwhile are answered
  (their latencies are printed, not asserted: the machine is shared).
- The budgets: new frames beyond ``tf_max_new_frames_per_message`` and ``tf_max_frames`` are
  dropped and counted, in ``/diagnostics`` too; transforms of known edges still pass.
- Stale edges that no source needs are forgotten after ``tf_forget_after_s``; ``/reset`` frees
  every dynamic edge no source needs at once, and static edges stay.
- A refused edge (a cycle, a second parent) leaves its TF source answering at once from the edges
  kept, the answer's message and ``/diagnostics`` naming the refusal.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from test_node import SPIN_TIMEOUT_S  # noqa: E402

from pose_interp.core import status as st  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402
from pose_interp.ros.qos import publisher_profile, tf_profile, tf_static_profile  # noqa: E402

from helpers import (  # noqa: E402
    NS_PER_S,
    T0_NS,
    client_node,
    helix_samples,
    start_node_process,
    stop_process,
)

STORM_FRAMES = 4000
DEFAULT_NEW_FRAMES = 500  # tf_max_new_frames_per_message
STREAM_HZ = 200.0
STREAM_SAMPLES = 1200  # 6 s at 200 Hz
IDENTITY = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def tf_message(t_ns: int, edges, static_p=IDENTITY[0], static_q=IDENTITY[1]):
    from tf2_msgs.msg import TFMessage
    return TFMessage(transforms=[conv.transform_stamped(t_ns, a, b, static_p, static_q)
                                 for a, b in edges])


def statuses(msg) -> dict:
    """``{name after the node's: (level, message, {key: value})}`` of one DiagnosticArray."""
    return {s.name.split(': ', 1)[1]: (s.level, s.message, {kv.key: kv.value for kv in s.values})
            for s in msg.status}


def percentile_ms(values_s, q: float) -> float:
    return float(np.percentile(np.asarray(values_s) * 1e3, q)) if values_s else float('nan')


# ---------------------------------------------------------------------------------------------
# The storm (the node as a process, as a user starts it)


@pytest.mark.parametrize('raised', [False, True], ids=['default_budgets', 'budgets_raised'])
def test_a_storm_of_4000_new_frames_loses_no_sample_of_another_source(tmp_path, raised):
    params = tmp_path / 'params.yaml'
    params.write_text(
        'pose_interp:\n  ros__parameters:\n    sources: [odom, cam]\n'
        # the default budgets, as shipped: 500 of the storm's frames are taken, the rest dropped;
        # raised, all 4000 are taken (the pose topic is taken between the message's steps)
        + ('    tf_max_frames: 20000\n    tf_max_new_frames_per_message: 20000\n' if raised
           else '') +
        '    diagnostics_rate_hz: 2.0\n'
        '    odom:\n      topic: /storm/odom\n      method: linear\n      window_s: 600.0\n'
        '      parent_frame: odom\n      child_frame: base_link\n'
        '    cam:\n      type: chain\n      parent_frame: odom\n      child_frame: camera\n')
    proc = start_node_process(params)
    try:
        with client_node('pose_interp_tf_storm') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(SPIN_TIMEOUT_S)
            reports = []
            node.create_subscription(DiagnosticArray, '/diagnostics', reports.append, 10)
            odom = node.create_publisher(
                PoseStamped, '/storm/odom',
                QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
            tf = node.create_publisher(type(tf_message(0, [])), '/tf', tf_profile(100))
            static = node.create_publisher(type(tf_message(0, [])), '/tf_static',
                                           tf_static_profile())
            wait_for(executor, lambda: odom.get_subscription_count() > 0
                     and tf.get_subscription_count() > 0
                     and static.get_subscription_count() > 0, SPIN_TIMEOUT_S, 'the node')
            static.publish(tf_message(T0_NS, [('base_link', 'camera')]))
            t_ns, p, q = helix_samples(STREAM_SAMPLES, rate_hz=STREAM_HZ)
            started = threading.Event()

            def stream():
                for i in range(STREAM_SAMPLES):
                    odom.publish(conv.pose_stamped(int(t_ns[i]), 'odom', p[i], q[i]))
                    if i == 200:
                        started.set()
                    time.sleep(1.0 / STREAM_HZ)
            thread = threading.Thread(target=stream)
            thread.start()
            assert started.wait(SPIN_TIMEOUT_S)
            t_ask = int(t_ns[100]) + 1_000_000
            wait_for(executor, lambda: client.get_pose('cam', [t_ask]).success,
                     SPIN_TIMEOUT_S, 'the chain answering')
            storm = tf_message(int(t_ns[200]), [('base_link', f'storm_{i}')
                                                for i in range(STORM_FRAMES)])
            tf.publish(storm)
            latencies, answers = [], []
            while thread.is_alive():
                t0 = time.perf_counter()
                response = client.get_pose('cam', [t_ask])
                latencies.append(time.perf_counter() - t0)
                answers.append((response.success, response.message))
                time.sleep(0.01)
            thread.join()
            # every one-stamp request made during the storm was answered, with the pose
            assert answers and all(ok for ok, _ in answers), answers[:3]
            last = int(t_ns[-1])
            wait_for(executor, lambda: client.get_pose('odom', [last]).status[0] == st.OK,
                     SPIN_TIMEOUT_S, 'the last odom sample')
            now_ns = node.get_clock().now().nanoseconds
            wait_for(executor, lambda: reports
                     and conv.stamp_to_ns(reports[-1].header.stamp) > now_ns,
                     SPIN_TIMEOUT_S, 'a report after the stream')
            report = statuses(reports[-1])
            _, _, source = report['source odom']
            _, _, tree = report['tf tree']
            with open('/proc/loadavg') as f:
                load = f.read().split()[:3]
            print(f'\ntf storm ({"budgets raised" if raised else "default budgets"}): '
                  f'{STORM_FRAMES} new frames in one message; odom '
                  f'{source["samples_held"]} of {STREAM_SAMPLES} held, {source["lost"]} lost; '
                  f'get_pose one stamp during the storm: {len(latencies)} calls, p50 '
                  f'{percentile_ms(latencies, 50):.1f} ms, p99 {percentile_ms(latencies, 99):.1f} '
                  f'ms, max {max(latencies) * 1e3:.1f} ms; tree {tree["frames"]} frames; '
                  f'load {" ".join(load)}')
            assert source['lost'] == '0', source
            assert source['samples_held'] == str(STREAM_SAMPLES), source
            assert sum(int(v) for k, v in source.items() if k.startswith('drops_')) == 0
            if raised:  # every frame taken
                assert tree['frames'] == str(STORM_FRAMES + 2), tree
                assert tree['drops_message_frame_budget'] == '0', tree
                return
            # base_link, camera and the 500 frames the message may add; the rest counted
            assert tree['frames'] == str(DEFAULT_NEW_FRAMES + 2), tree
            assert tree['drops_message_frame_budget'] == str(STORM_FRAMES - DEFAULT_NEW_FRAMES)
    finally:
        stop_process(proc, 20.0)


# ---------------------------------------------------------------------------------------------
# In-process: budgets, forgetting, reset, refused edges

def tf_params(**extra) -> dict:
    params = {'sources': ['robot'], 'robot.type': 'TF', 'robot.parent_frame': 'odom',
              'robot.child_frame': 'base_link', 'diagnostics_rate_hz': 0.0}
    params.update(extra)
    return params


def report_now(h) -> dict:
    got = []
    sub = h.driver.create_subscription(DiagnosticArray, '/diagnostics', got.append,
                                       publisher_profile())
    wait_for(h.executor, lambda: h.node.diagnostics._pub.get_subscription_count() > 0,
             SPIN_TIMEOUT_S, 'a /diagnostics subscriber')
    with h.node.lock:
        h.node.diagnostics.publish()
    wait_for(h.executor, lambda: got, SPIN_TIMEOUT_S, 'diagnostics')
    h.driver.destroy_subscription(sub)
    return statuses(got[0])


def feed_robot(h, pub, n: int = 10, extra_edges=()):
    """Publish n transforms odom -> base_link (a helix), each message naming ``extra_edges``."""
    t_ns, p, q = helix_samples(n)
    tree = h.node.sources.frames.tf
    start = tree.edges[('odom', 'base_link')].received if ('odom', 'base_link') in tree.edges \
        else 0
    for i in range(n):
        msg = tf_message(int(t_ns[i]), extra_edges)
        msg.transforms.insert(0, conv.transform_stamped(int(t_ns[i]), 'odom', 'base_link',
                                                        p[i], q[i]))
        pub.publish(msg)
    wait_for(h.executor, lambda: ('odom', 'base_link') in tree.edges
             and tree.edges[('odom', 'base_link')].received >= start + n, SPIN_TIMEOUT_S,
             'odom -> base_link')
    return t_ns


def test_new_frames_beyond_the_budgets_are_dropped_and_counted(make_harness):
    h = make_harness(tf_params(tf_max_new_frames_per_message=50, tf_max_frames=80))
    pub = h.publisher('/tf', type(tf_message(0, [])))
    tree = h.node.sources.frames.tf
    # one message: odom -> base_link (2 new frames) then 100 new children, 48 of which fit
    t_ns = feed_robot(h, pub, 1, [('base_link', f'a{i}') for i in range(100)])
    assert tree.graph.n_frames == 50
    assert tree.drops['message_frame_budget'] == 52 and tree.drops['frame_budget'] == 0
    # the next: 30 more fit the tree's 80, the other 70 are beyond it; odom -> base_link passes
    t_ns = feed_robot(h, pub, 1, [('base_link', f'b{i}') for i in range(100)])
    assert tree.graph.n_frames == 80
    assert tree.drops['frame_budget'] == 70 and tree.drops['message_frame_budget'] == 52
    assert ('base_link', 'b29') in tree.edges and ('base_link', 'b30') not in tree.edges
    # the known edges keep flowing: the source answers
    t_ns = feed_robot(h, pub, 10, [('base_link', f'c{i}') for i in range(5)])
    _, _, status, response = h.client.get_pose_arrays('robot', [int(t_ns[5]) + 1000])
    assert response.success and status[0] == st.OK, response.message
    report = report_now(h)
    level, message, values = report['tf tree']
    assert values['drops_frame_budget'] == str(70 + 10 * 5) and values['frames'] == '80'
    assert values['drops_message_frame_budget'] == '52'
    assert 'tf_max_frames = 80' in values['last_drop']
    _, _, source = report['source robot']
    assert source['drops_frame_budget'] == str(70 + 10 * 5)


def test_stale_edges_are_forgotten_and_reset_frees_all_but_static(make_harness):
    h = make_harness(tf_params(tf_forget_after_s=1.0))
    pub = h.publisher('/tf', type(tf_message(0, [])))
    static = h.driver.create_publisher(type(tf_message(0, [])), '/tf_static',
                                       tf_static_profile())
    tree = h.node.sources.frames.tf
    static.publish(tf_message(T0_NS, [('base_link', 'camera')]))
    wait_for(h.executor, lambda: ('base_link', 'camera') in tree.edges, SPIN_TIMEOUT_S,
             'the static edge')
    junk = [('base_link', f'junk_{i}') for i in range(200)]
    feed_robot(h, pub, 2, junk)
    assert tree.graph.n_frames == 3 + 200
    # only odom -> base_link keeps coming: the junk goes after tf_forget_after_s
    t_ns, p, q = helix_samples(400, rate_hz=50.0, t0_ns=T0_NS + 10 * NS_PER_S)
    i = 0

    def still_junk():
        nonlocal i
        if i < len(t_ns):
            pub.publish(conv_tf(int(t_ns[i]), p[i], q[i]))
            i += 1
        return tree.graph.n_frames > 3
    wait_for(h.executor, lambda: not still_junk(), SPIN_TIMEOUT_S, 'the junk forgotten')
    assert tree.forgotten == 200
    assert set(tree.edges) == {('odom', 'base_link'), ('base_link', 'camera')}
    assert tree.graph.frames == ('base_link', 'camera', 'odom')
    _, _, status, response = h.client.get_pose_arrays('robot', [int(t_ns[1]) + 1000])
    assert response.success and status[0] == st.OK, response.message
    # reset: new junk goes at once; the static edge stays, the needed edge loses its samples
    feed_robot(h, pub, 2, [('base_link', f'more_{i}') for i in range(300)])
    assert tree.graph.n_frames == 303
    assert h.client.reset().success
    assert tree.graph.n_frames == 3 and tree.n_unused == 0
    assert tree.edges[('base_link', 'camera')].static
    assert tree.edges[('odom', 'base_link')].state.curve.n_samples == 0


def conv_tf(t_ns: int, p, q):
    from tf2_msgs.msg import TFMessage
    return TFMessage(transforms=[conv.transform_stamped(t_ns, 'odom', 'base_link', p, q)])


@pytest.mark.parametrize('bad_edge, named', [
    (('base_link', 'odom'), 'cycle'),
    (('intruder', 'base_link'), "'odom' (kept) and 'intruder'"),
])
def test_a_refused_edge_leaves_the_source_answering_and_says_so(make_harness, bad_edge, named):
    h = make_harness(tf_params())
    pub = h.publisher('/tf', type(tf_message(0, [])))
    t_ns = feed_robot(h, pub, 10)
    t_mid = int(t_ns[4]) + 1000
    p_before, _, status, response = h.client.get_pose_arrays('robot', [t_mid])
    assert response.success and status[0] == st.OK and response.message == ''
    tree = h.node.sources.frames.tf
    pub.publish(tf_message(int(t_ns[-1]), [bad_edge]))
    wait_for(h.executor, lambda: tree.drops['tree_conflict'] == 1, SPIN_TIMEOUT_S,
             'the bad edge')
    # at once: the same pose, and the message says which edge was refused and why
    p_after, _, status, response = h.client.get_pose_arrays('robot', [t_mid])
    assert response.success and status[0] == st.OK, response.message
    assert np.array_equal(p_before, p_after)
    assert f'rejected the edge {bad_edge[0]} -> {bad_edge[1]}' in response.message, \
        response.message
    assert named in response.message and 'tree_conflict' in response.message
    # many stamps (the array path) say it too
    _, _, status, response = h.client.get_pose_arrays('robot', list(range(
        int(t_ns[1]), int(t_ns[8]), 10_000_000)))
    assert response.success and all(s == st.OK for s in status)
    assert 'rejected the edge' in response.message
    report = report_now(h)
    _, _, source = report['source robot']
    assert source['drops_tree_conflict'] == '1'
    level, message, values = report['tf tree']
    assert values['drops_tree_conflict'] == '1' and 'tree_conflict' in message
    # after a reset the refusal is no longer noted
    assert h.client.reset().success
    t_more = feed_robot(h, pub, 5)
    _, _, status, response = h.client.get_pose_arrays('robot', [int(t_more[2]) + 1000])
    assert response.success and status[0] == st.OK and response.message == '', \
        response.message


def test_the_budgets_have_upper_limits_and_cannot_be_raised_while_running(make_harness, context):
    from rclpy.parameter import Parameter

    from pose_interp.core.errors import ConfigError
    from pose_interp.ros.node import PoseInterpNode

    h = make_harness(tf_params())
    limits = {d.name: d for d in h.node.describe_parameters(
        ['tf_max_frames', 'tf_max_new_frames_per_message', 'tf_forget_after_s'])}
    assert limits['tf_max_frames'].integer_range[0].to_value == 20000
    assert limits['tf_max_new_frames_per_message'].integer_range[0].to_value == 20000
    assert limits['tf_forget_after_s'].floating_point_range[0].to_value == 86400.0
    assert h.node.get_parameter('tf_max_frames').value == 1000
    assert h.node.get_parameter('tf_max_new_frames_per_message').value == 500
    # read at start only: no participant raises them while the node runs
    result = h.node.set_parameters([Parameter('tf_max_frames', value=20000)])[0]
    assert not result.successful and 'tf_max_frames' in result.reason
    assert h.node.sources.frames.tf.limits.max_frames == 1000
    with pytest.raises(ConfigError, match='tf_max_frames'):
        PoseInterpNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in tf_params(tf_max_frames=30000).items()])


# ---------------------------------------------------------------------------------------------
# In-process, no DDS: the chains' graph and the order in which a tree arrives

def chain_views():
    from pose_interp.config import SourceConfig
    from pose_interp.frame_views import FrameViews, TfLimits
    from pose_interp.store import SourceState

    configs = [SourceConfig(name='odom', topic='/odom', type='PoseStamped', parent_frame='odom',
                            child_frame='base_link', method='linear'),
               SourceConfig(name='cam', type='chain', parent_frame='odom',
                            child_frame='camera')]
    state = SourceState(configs[0])
    for k in range(5):
        assert state.add(T0_NS + k * NS_PER_S, (float(k), 0.0, 0.0),
                         (0.0, 0.0, 0.0, 1.0)).accepted
    return FrameViews(configs, {'odom': state}, 'spline', tf_limits=TfLimits(5000, 5000))


# base_link -> a -> b -> camera, static, each a different translation and rotation
CHAIN_EDGES = {('base_link', 'a'): ((0.1, 0.0, 0.0), (0.0, 0.0, 0.38268343, 0.92387953)),
               ('a', 'b'): ((0.0, 0.2, 0.0), (0.38268343, 0.0, 0.0, 0.92387953)),
               ('b', 'camera'): ((0.0, 0.0, 0.3), (0.0, 0.38268343, 0.0, 0.92387953))}


@pytest.mark.parametrize('order', [('base_link', 'a', 'b'), ('a', 'b', 'base_link'),
                                   ('b', 'a', 'base_link'), ('a', 'base_link', 'b')])
def test_a_chain_through_tf_resolves_whatever_order_its_edges_arrive_in(order):
    """
    The chain is the same whichever order the tree fills in, leaves in between.

    The chains' graph leaves out a TF edge into a frame no chain reaches yet (a storm's leaves
    cost it nothing) and takes it once an edge from that frame is taken.
    """
    by_parent = {parent: (parent, child) for parent, child in CHAIN_EDGES}
    answers = {}
    for arrival in [('base_link', 'a', 'b'), order]:
        views = chain_views()
        batch = views.tf_batch()
        for i, parent in enumerate(arrival):
            key = by_parent[parent]
            views.add_tf(*key, T0_NS, *CHAIN_EDGES[key], True, batch)
            # leaves under every frame of the chain between its edges
            for j in range(300):
                views.add_tf(parent, f'leaf_{i}_{j}', T0_NS, (0.0, 0.0, 0.0),
                             (0.0, 0.0, 0.0, 1.0), False, batch)
            views.end_tf_step(batch)
        result = views.views['cam'].query(np.array([T0_NS + 2 * NS_PER_S + 500_000_000]))
        p, q, status, _, _ = result.rows()[0]
        assert status == st.OK, result.message
        answers[arrival] = (p, q)
        graph, _ = views.graph_for(views.views['cam'])
        assert [s.edge.child for s in graph.chain('odom', 'camera')] == [
            'base_link', 'a', 'b', 'camera']
    p_ref, q_ref = answers[('base_link', 'a', 'b')]
    p, q = answers[order]
    assert np.allclose(p, p_ref, atol=1e-12) and np.allclose(q, q_ref, atol=1e-12)
    assert not np.allclose(p_ref, (2.5, 0.0, 0.0))  # the TF edges are in the answer


def test_a_chunk_takes_what_the_transforms_one_by_one_take():
    """``add_tf_chunk`` (the TF callback's path) leaves the tree as ``add_tf`` does."""
    import random

    from pose_interp.config import SourceConfig
    from pose_interp.core.errors import FrameError
    from pose_interp.frame_views import FrameViews, TfLimits

    rng = random.Random(20)
    names = ['odom', 'base_link', '/base_link', 'camera', '', 'x', 'y'] + [
        f'n{i}' for i in range(60)]
    configs = [SourceConfig(name='robot', type='TF', parent_frame='odom',
                            child_frame='base_link')]
    one, chunked = (FrameViews(configs, {}, 'linear', tf_limits=TfLimits(40, 5))
                    for _ in range(2))
    for k in range(30):  # messages
        static = rng.random() < 0.2
        chunk = [(T0_NS + k * NS_PER_S, (rng.random(), 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                  rng.choice(names[:6]) if rng.random() < 0.5 else rng.choice(names),
                  rng.choice(names)) for _ in range(rng.randint(1, 40))]
        batch = one.tf_batch()
        for i, (t_ns, p, q, parent, child) in enumerate(chunk):
            try:
                one.add_tf(parent, child, t_ns, p, q, static, batch)
            except FrameError:
                pass
            if i % 16 == 15:
                one.end_tf_step(batch)
        one.end_tf_step(batch)
        one.end_tf_message(batch)
        batch = chunked.tf_batch()
        for i in range(0, len(chunk), 16):
            chunked.add_tf_chunk(chunk[i:i + 16], static, batch)
            chunked.end_tf_step(batch)
        chunked.end_tf_message(batch)
        a, b = one.tf, chunked.tf
        assert a.drops == b.drops and a.last_drop == b.last_drop, k
        assert a.edges.keys() == b.edges.keys() and a.graph.n_frames == b.graph.n_frames, k
        for key, edge in a.edges.items():
            other = b.edges[key]
            assert (edge.received, edge.static, edge.pending, edge.users) == (
                other.received, other.static, other.pending, other.users), key
            assert edge.drops == other.drops, key
        assert a.refused.keys() == b.refused.keys() and list(a._unused) == list(b._unused)
        assert a.n_static == b.n_static == sum(1 for e in a.graph.edges if e.static)
    drops = one.tf.drops  # every kind of drop happened, and a source's edges were kept
    assert min(drops[r] for r in ('message_frame_budget', 'frame_budget', 'tree_conflict')) > 0
    assert one.tf.graph.n_frames == 40 and one.tf._kept


def test_a_step_takes_many_small_messages_and_a_large_one_a_step_at_a_time(make_harness,
                                                                            monkeypatch):
    """
    The samples' loop's ``tf_step``: small messages at once, a storm in bounded steps.

    The bounds made count-only here (``TF_STEP_S`` a minute): what a step takes is then
    exact, not a matter of this machine's speed.
    """
    from rclpy.serialization import serialize_message

    from pose_interp.ros import subscriptions

    monkeypatch.setattr(subscriptions, 'TF_STEP_S', 60.0)
    monkeypatch.setattr(subscriptions, 'TF_STEP', 16)
    h = make_harness(tf_params())
    inputs, tree = h.node.inputs, h.node.sources.frames.tf
    monkeypatch.setattr(inputs, 'defer_tf', True)  # as the samples' loop sets it
    for k in range(20):
        inputs._on_tf(serialize_message(tf_message(T0_NS + k, [('odom', 'base_link')])), False)
    assert inputs.tf_busy and ('odom', 'base_link') not in tree.edges  # nothing taken yet
    assert not inputs.tf_step()  # the 20 in one step
    assert tree.edges[('odom', 'base_link')].received == 20
    inputs._on_tf(serialize_message(tf_message(T0_NS, [('base_link', f'f{i}')
                                                       for i in range(400)])), False)
    steps = 1
    while inputs.tf_step():
        steps += 1
        assert 2 < tree.graph.n_frames < 402  # taken in part, between the steps
    assert steps == 400 // 16 and tree.graph.n_frames == 402
