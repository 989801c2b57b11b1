"""
The node's lean service loop and the direct client wait, over real DDS in one process.

A server node in its own context is served by ``ServiceLoop`` in a thread; the client node, in
another context, calls it with ``call`` (executor) and ``call_direct`` (no executor).
"""

from __future__ import annotations

import threading

import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from rclpy.context import Context  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from pose_interp.ros import service_loop  # noqa: E402
from pose_interp.ros.client import ServiceTimeoutError, call, call_direct, wait_for  # noqa: E402
from pose_interp.ros.qos import service_profile  # noqa: E402

from helpers import client_node  # noqa: E402

DISCOVERY_TIMEOUT_S = 20.0
JOIN_TIMEOUT_S = 5.0
QUEUED_REQUESTS = 50


@pytest.fixture
def server():
    """A Trigger service (raising while ``fail`` is set) served by a ServiceLoop thread."""
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node('service_loop_test_server', context=context,
                             start_parameter_services=False)
    calls = []
    fail = threading.Event()

    def answer(request, response):
        calls.append(threading.current_thread().name)
        if fail.is_set():
            raise RuntimeError(f'call {len(calls)} fails')
        response.success = True
        response.message = f'call {len(calls)}'
        return response

    node.create_service(Trigger, '/service_loop_test/trigger', answer,
                        qos_profile=service_profile())
    errors = []
    loop = service_loop.ServiceLoop(node, on_error=lambda name, err: errors.append((name, err)))
    thread = threading.Thread(target=loop.spin, name='service-loop-under-test', daemon=True)
    thread.start()
    try:
        yield calls, errors, fail
    finally:
        loop.shutdown()
        thread.join(JOIN_TIMEOUT_S)
        alive = thread.is_alive()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        assert not alive, 'ServiceLoop.spin did not return after shutdown()'


def test_the_loop_serves_survives_a_raising_callback_and_stops(server):
    assert service_loop.available()
    calls, errors, fail = server
    with client_node('service_loop_test_client') as (node, executor):
        client = node.create_client(Trigger, '/service_loop_test/trigger')
        wait_for(executor, client.service_is_ready, DISCOVERY_TIMEOUT_S, 'the trigger service')
        first = call(executor, client, Trigger.Request(), timeout_s=10.0)
        assert first.success and first.message == 'call 1'
        # the callback raises: no answer, the error is reported, the loop goes on
        fail.set()
        with pytest.raises(ServiceTimeoutError, match='trigger did not answer'):
            call_direct(client, Trigger.Request(), timeout_s=1.0)
        fail.clear()
        assert len(errors) == 1 and errors[0][0] == '/service_loop_test/trigger'
        assert 'call 2 fails' in repr(errors[0][1])
        third = call_direct(client, Trigger.Request(), timeout_s=10.0)
        assert third.success and third.message == 'call 3'
        # neither the given-up request nor the answered one left a pending future behind (the
        # executor-served first call's clean-up runs at its executor's next spin)
        executor.spin_once(timeout_sec=0.0)
        assert not client._pending_requests
        fourth = call(executor, client, Trigger.Request(), timeout_s=10.0)
        assert fourth.message == 'call 4'
    assert set(calls) == {'service-loop-under-test'}


def test_call_direct_hands_other_answers_to_their_futures(server):
    with client_node('service_loop_test_client2') as (node, executor):
        client = node.create_client(Trigger, '/service_loop_test/trigger')
        wait_for(executor, client.service_is_ready, DISCOVERY_TIMEOUT_S, 'the trigger service')
        earlier = client.call_async(Trigger.Request())     # answered while call_direct waits
        answer = call_direct(client, Trigger.Request(), timeout_s=10.0)
        assert answer.message == 'call 2'
        wait_for(executor, earlier.done, 10.0, 'the earlier request')
        assert earlier.result().message == 'call 1'
        assert not client._pending_requests


def test_requests_queued_together_are_all_answered_in_order(server):
    # (more than rclpy's default service queue of 10 holds: the profile is the node's)
    calls, _, _ = server
    with client_node('service_loop_test_client3') as (node, executor):
        client = node.create_client(Trigger, '/service_loop_test/trigger',
                                    qos_profile=service_profile())
        wait_for(executor, client.service_is_ready, DISCOVERY_TIMEOUT_S, 'the trigger service')
        futures = [client.call_async(Trigger.Request()) for _ in range(QUEUED_REQUESTS)]
        wait_for(executor, lambda: all(f.done() for f in futures), 10.0, 'every answer')
        assert [f.result().message for f in futures] == [
            f'call {k}' for k in range(1, QUEUED_REQUESTS + 1)]
    assert len(calls) == QUEUED_REQUESTS
