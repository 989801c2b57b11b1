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
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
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
