"""
The node process under each value of its ``executor`` parameter (``events``, ``single``).

What the executor spins, checked end to end: the sample subscription (held, served), the
diagnostics timer (reports arrive, with the lost-sample count and how it was counted), the
parameter services (a runtime change is taken, ``executor`` itself is refused while running),
a backward jump of ROS time (the ``/clock`` subscription, then the jump callback clears the
source), and a clean stop on SIGINT.
"""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from pose_interp.core import status as st  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402

from helpers import client_node, helix_samples, start_node_process, stop_process  # noqa: E402

START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0
N_SAMPLES = 100
NS = 1_000_000_000
# Sim time well after the samples (no ahead-of-clock drop), then a jump back far past the 1 s
# that clears the sources.
CLOCK_AFTER_S = 2_000_000_000
CLOCK_BACK_S = 10


def _call(executor, client, request):
    future = client.call_async(request)
    wait_for(executor, future.done, START_TIMEOUT_S, 'a set_parameters answer')
    return future.result()


@pytest.mark.parametrize('kind,method', [('events', 'rate_estimate'),
                                         ('single', 'sequence_numbers')])
def test_the_node_process_serves_under_each_executor(tmp_path, kind, method):
    t_ns, p, q = helix_samples(N_SAMPLES, 100.0)
    params = tmp_path / f'{kind}.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      f'    executor: {kind}\n    diagnostics_rate_hz: 5.0\n'
                      '    max_ahead_s: 0.0\n'
                      '    gt:\n      topic: /test/executor\n      qos_depth: 1000\n'
                      '      window_s: 600.0\n')
    proc = start_node_process(params, '-p', 'use_sim_time:=true')
    try:
        with client_node('pose_interp_executor_test') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(START_TIMEOUT_S)
            reports = []
            node.create_subscription(DiagnosticArray, '/diagnostics', reports.append, 10)
            clock_pub = node.create_publisher(Clock, '/clock', 10)
            pub = node.create_publisher(PoseStamped, '/test/executor', QoSProfile(
                depth=1000, reliability=ReliabilityPolicy.RELIABLE))
            wait_for(executor, lambda: pub.get_subscription_count() > 0
                     and clock_pub.get_subscription_count() > 0, START_TIMEOUT_S,
                     'the node subscribing')
            clock_pub.publish(Clock(clock=conv.ns_to_stamp(CLOCK_AFTER_S * NS)))
            for i in range(N_SAMPLES):
                pub.publish(conv.pose_stamped(int(t_ns[i]), 'world', p[i], q[i]))

            def held_all() -> bool:
                return client.get_pose('gt', [int(t_ns[-1])]).status[0] == st.OK
            wait_for(executor, held_all, START_TIMEOUT_S, 'the last sample held')

            def gt_values() -> dict[str, str] | None:
                for array in reversed(reports):
                    for status in array.status:
                        if status.name == 'pose_interp: source gt':
                            return {kv.key: kv.value for kv in status.values}
                return None
            wait_for(executor, lambda: (gt_values() or {}).get('samples_held') == str(N_SAMPLES),
                     START_TIMEOUT_S, lambda: f'a report holding every sample: {gt_values()}')
            values = gt_values()
            assert values['lost'] == '0' and values['lost_method'] == method, values

            setter = node.create_client(SetParameters, '/pose_interp/set_parameters')
            wait_for(executor, setter.service_is_ready, START_TIMEOUT_S, 'set_parameters')
            answer = _call(executor, setter, SetParameters.Request(parameters=[
                Parameter('gt.window_s', value=300.0).to_parameter_msg()]))
            assert answer.results[0].successful, answer.results[0].reason
            answer = _call(executor, setter, SetParameters.Request(parameters=[
                Parameter('executor', value='single').to_parameter_msg()]))
            assert not answer.results[0].successful
            assert 'executor' in answer.results[0].reason

            # ROS time jumps back: the /clock subscription and the jump callback clear gt
            clock_pub.publish(Clock(clock=conv.ns_to_stamp((CLOCK_AFTER_S - CLOCK_BACK_S) * NS)))
            wait_for(executor, lambda: client.get_pose('gt', [int(t_ns[-1])]).status[0]
                     == st.NO_DATA, START_TIMEOUT_S, 'gt cleared by the jump back')
            assert proc.poll() is None
    finally:
        code, _, err, stopped = stop_process(proc, STOP_TIMEOUT_S)
    assert stopped and code == 0, err
    assert 'Traceback' not in err and 'sample refused' not in err, err
