"""
The node's lean sample loop (pose_interp/ros/sample_loop.py), over real DDS in one process.

Subscriptions on a node of their own are taken by ``SampleLoop`` in a thread; a publisher node
in another context feeds them. The node as a process (``main``) runs it for every pose source
on wall-clock time: test_node_process.py and test_node_trust.py go through it (test_replay.py
runs on simulated time, where the samples stay on the executor beside ``/clock``).
"""

from __future__ import annotations

import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from pose_interp.ros import sample_loop, service_loop  # noqa: E402
from pose_interp.ros.cdr import RAW_MESSAGE_TYPES  # noqa: E402
from pose_interp.ros.client import wait_for  # noqa: E402

from helpers import client_node  # noqa: E402

DISCOVERY_TIMEOUT_S = 20.0
JOIN_TIMEOUT_S = 5.0
TOPICS = 3
# more than TAKES_PER_WAKE a topic, published before the loop takes any: several rounds
MESSAGES = 3 * sample_loop.TAKES_PER_WAKE + 5
QOS = QoSProfile(depth=2 * MESSAGES, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def taker():
    """Raw PoseStamped subscriptions (one raising on x = 13) taken by a SampleLoop thread."""
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node('sample_loop_test_host', context=context,
                             start_parameter_services=False)
    _, read = RAW_MESSAGE_TYPES['PoseStamped']
    got = {k: [] for k in range(TOPICS)}
    infos = []
    threads = set()

    def callback(k):
        def take(msg, info):
            threads.add(threading.current_thread().name)
            t_ns, p, q, frame, *_ = read(msg)
            if p[0] == 13.0 and k == 0:
                raise RuntimeError('sample 13 fails')
            got[k].append((t_ns, p[0], frame))
            infos.append(info)
        return take
    for k in range(TOPICS):
        node.create_subscription(PoseStamped, f'/sample_loop_test/s{k}', callback(k), QOS,
                                 raw=True, event_callbacks=SubscriptionEventCallbacks(
                                     message_lost=lambda event: None))
    errors = []
    loop = sample_loop.SampleLoop(node, on_error=lambda what, err: errors.append((what, err)))
    thread = threading.Thread(target=loop.spin, name='sample-loop-under-test', daemon=True)
    try:
        yield thread, got, infos, errors, threads
    finally:
        loop.shutdown()
        thread.join(JOIN_TIMEOUT_S)
        alive = thread.is_alive()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        assert not alive, 'SampleLoop.spin did not return after shutdown()'


def test_the_loop_takes_every_sample_in_order_and_survives_a_raising_callback(taker):
    assert service_loop.available()
    thread, got, infos, errors, threads = taker
    with client_node('sample_loop_test_pub') as (node, executor):
        pubs = [node.create_publisher(PoseStamped, f'/sample_loop_test/s{k}', QOS)
                for k in range(TOPICS)]
        wait_for(executor, lambda: all(p.get_subscription_count() for p in pubs),
                 DISCOVERY_TIMEOUT_S, 'the subscriptions')
        time.sleep(0.5)  # the readers match the writers too (reliable: nothing published is lost)
        for i in range(MESSAGES):
            for k, pub in enumerate(pubs):
                msg = PoseStamped()
                msg.header.frame_id = f'f{k}'
                msg.header.stamp.sec = 100 + i
                msg.pose.position.x = float(i)
                pub.publish(msg)
        thread.start()  # everything is waiting in the queues: taken in rounds
        deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
        while sum(len(v) for v in got.values()) < TOPICS * MESSAGES - 1:
            assert time.monotonic() < deadline, {k: len(v) for k, v in got.items()}
            time.sleep(0.05)
    for k in range(TOPICS):
        expected = [(int((100 + i) * 1e9), float(i), f'f{k}') for i in range(MESSAGES)
                    if not (k == 0 and i == 13)]
        assert got[k] == expected
    assert len(errors) == 1 and errors[0][0] == '/sample_loop_test/s0'
    assert 'sample 13 fails' in repr(errors[0][1])
    # the message info the lost-sample counting reads
    assert all(info['publication_sequence_number'] > 0 for info in infos)
    assert threads == {'sample-loop-under-test'}


def test_the_loop_returns_on_shutdown_when_nothing_comes(taker):
    thread, *_ = taker
    thread.start()
    time.sleep(0.3)
    assert thread.is_alive()  # waiting, not returned (the fixture checks it stops)
