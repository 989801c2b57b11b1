"""
A small client of the node's services, for the demo, the benchmark and the tests.

It waits on futures with an ``executor.spin_once`` loop: in rclpy 7.1.6
``spin_until_future_complete`` adds a done callback per iteration, which makes every call many
times slower (``../shared/ROS_ON_PIP.md`` gives the measured round trips). ``call_direct``
(``PoseInterpClient(..., direct=True)``) waits on the one client instead of spinning the
executor: faster, with the limits its docstring gives.
"""

from __future__ import annotations

from contextlib import ExitStack
import time
from typing import Iterable, NamedTuple, Sequence

import numpy as np
from pose_interp_interfaces.srv import GetAverage, GetPose, GetPoses
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from std_srvs.srv import Trigger

from pose_interp.core.errors import PoseInterpError
from pose_interp.ros import conversions as conv
from pose_interp.ros.qos import service_profile

SPIN_STEP_S = 0.005


class ServiceTimeoutError(PoseInterpError, RuntimeError):
    """A service did not appear, or did not answer, in time."""


def wait_for(executor, condition, timeout_s: float, what: str) -> None:
    """
    Spin ``executor`` until ``condition()`` is true.

    Raises
    ------
    ServiceTimeoutError
        After ``timeout_s`` seconds, naming ``what``.
    """
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise ServiceTimeoutError(
                f'timed out after {timeout_s} s waiting for {what() if callable(what) else what}')
        executor.spin_once(timeout_sec=SPIN_STEP_S)


def call(executor, client, request, timeout_s: float = 10.0):
    """Call a service and spin until its answer (``spin_once`` loop)."""
    future = client.call_async(request)
    deadline = time.monotonic() + timeout_s
    while not future.done():
        if time.monotonic() > deadline:
            client.remove_pending_request(future)
            raise ServiceTimeoutError(f'{client.srv_name} did not answer within {timeout_s} s')
        executor.spin_once(timeout_sec=SPIN_STEP_S)
    return future.result()


def call_direct(client, request, timeout_s: float = 10.0):
    """
    Call a service and wait on its client alone, without an executor, until the answer.

    rclpy's executor rebuilds a wait set from every entity of its nodes and runs a task per
    callback on each spin; waiting on a wait set that holds only this client is faster
    (benchmarks/bench_node.py prints both clients side by side). The price: the node's other
    callbacks (subscriptions, timers) do not run while it waits (they run at the caller's next
    spin), and no other thread may spin the executor of the client's node meanwhile. Answers to
    this client's other pending requests (``call_async``) are handed to their futures.

    Raises
    ------
    ServiceTimeoutError
        When no answer comes within ``timeout_s``.
    """
    future = client.call_async(request)
    context = client.context
    wait_set = _rclpy.WaitSet(0, 0, 0, 1, 0, 0, context.handle)
    deadline = time.monotonic() + timeout_s
    step_ns = int(SPIN_STEP_S * 1e9)
    while not future.done():
        if time.monotonic() > deadline or not context.ok():
            client.remove_pending_request(future)
            raise ServiceTimeoutError(f'{client.srv_name} did not answer within {timeout_s} s')
        with ExitStack() as held:
            held.enter_context(context.handle)
            held.enter_context(client.handle)
            wait_set.clear_entities()
            wait_set.add_client(client.handle)
            wait_set.wait(step_ns)
            if client.handle.pointer not in wait_set.get_ready_entities('client'):
                continue
            header, response = client.handle.take_response(client.srv_type.Response)
        if header is None:
            continue
        try:
            pending = client.get_pending_request(header.request_id.sequence_number)
        except KeyError:  # a request given up on (timed out, cancelled)
            continue
        pending.set_result(response)
    return future.result()


class PackedPoses(NamedTuple):
    """
    A ``get_poses`` answer as numpy arrays (read-only views of the response's fields).

    ``p`` (M, 3), ``q`` (M, 4) (x, y, z, w), NaN where the status gives no pose; ``status``
    (M,) uint8 (``pose_interp.core.status``); ``v``, ``w`` (M, 3) in the parent frame
    (``response.frame_id``), or None without ``with_twist``; ``response`` the GetPoses
    response itself (``success``, ``message``, ``frame_id``); ``cov`` (M, 6, 6) in ROS order
    (x, y, z, rotation about the parent frame's x, y, z), NaN where none, or None without
    ``with_covariance``. A refused request (``response.success`` false) has M = 0.
    """

    p: np.ndarray
    q: np.ndarray
    status: np.ndarray
    v: np.ndarray | None
    w: np.ndarray | None
    response: object
    cov: np.ndarray | None = None


def covariance_rows(values) -> np.ndarray:
    """A response's ``covariances`` (36 per stamp) as a (M, 6, 6) array (a read-only view)."""
    return conv.float64_rows(values, 36).reshape(-1, 6, 6)


class PoseInterpClient:
    """
    Clients of ``<node>/get_pose``, ``get_poses``, ``get_average`` and ``reset``.

    Parameters
    ----------
    node : rclpy.node.Node
        The caller's node (added to ``executor``).
    executor : rclpy.executors.Executor
    node_name : str
        Fully qualified name of the pose_interp node.
    direct : bool
        Wait with ``call_direct`` instead of spinning ``executor`` (faster; see its limits).
    """

    #: The node's services and their types; a client of one is made when first used.
    SERVICES = {'get_pose': GetPose, 'get_poses': GetPoses, 'get_average': GetAverage,
                'reset': Trigger}

    def __init__(self, node, executor, node_name: str = '/pose_interp',
                 direct: bool = False) -> None:
        self.node = node
        self.executor = executor
        self.direct = direct
        self._node_name = node_name
        self._made: dict = {}

    def _client(self, name: str, timeout_s: float = 10.0):
        """
        The client of service ``name``, made (and matched) the first time it is asked for.

        Only then: DDS sends every answer of a service to every client of it, whoever asked,
        so a client held and never used still receives each 5.6 MB ``get_poses`` answer that
        another caller gets; beside a 100k-stamp caller that cost a one-stamp ``get_pose``
        caller answers delayed by up to seconds (issue 20, benchmarks/bench_big_caller.py).
        """
        client = self._made.get(name)
        if client is None:
            # answers to many requests in flight are not dropped
            client = self.node.create_client(self.SERVICES[name], f'{self._node_name}/{name}',
                                             qos_profile=service_profile())
            self._made[name] = client
            if self.node.count_services(f'{self._node_name}/{name}') > 0:
                # the service is there: a request sent before this client matched it is lost.
                # Matching is the middleware's: polled, not spun (another thread may spin)
                deadline = time.monotonic() + timeout_s
                while not client.service_is_ready() and time.monotonic() < deadline:
                    time.sleep(SPIN_STEP_S)
        return client

    get_pose_client = property(lambda self: self._client('get_pose'))
    get_poses_client = property(lambda self: self._client('get_poses'))
    get_average_client = property(lambda self: self._client('get_average'))
    reset_client = property(lambda self: self._client('reset'))

    @property
    def _clients(self) -> tuple:
        return tuple(self._made.values())

    def wait_for_services(self, timeout_s: float = 10.0) -> None:
        """Spin until the four services are available (seen in the graph; clients as made)."""
        names = [f'{self._node_name}/{name}' for name in self.SERVICES]
        wait_for(self.executor, lambda: all(self.node.count_services(n) > 0 for n in names)
                 and all(c.service_is_ready() for c in self._made.values()), timeout_s,
                 'the pose_interp services')

    def get_pose(self, source: str, t_ns: Iterable[int], method: str = '',
                 with_twist: bool = False, timeout_s: float = 10.0,
                 with_covariance: bool = False):
        """
        The raw GetPose response for ``t_ns``.

        With ``with_covariance`` its ``covariances`` hold 36 values per stamp
        (:func:`covariance_rows` makes them (M, 6, 6)).

        Raises
        ------
        OutOfRangeError
            A stamp that a ``builtin_interfaces/Time`` cannot carry (negative, or past its int32
            seconds), before anything is sent: it would wrap to another stamp. ``get_poses``
            takes int64 stamps.
        """
        request = GetPose.Request(source=source, method=method, with_twist=with_twist,
                                  with_covariance=with_covariance)
        request.stamps = [conv.ns_to_request_stamp(int(t)) for t in t_ns]
        return self._call(self.get_pose_client, request, timeout_s)

    def get_pose_arrays(self, source: str, t_ns: Sequence[int], method: str = '',
                        timeout_s: float = 10.0):
        """``(p (M,3), q (M,4), status (M,), response)`` for ``t_ns``."""
        response = self.get_pose(source, t_ns, method, timeout_s=timeout_s)
        rows = [conv.pose_tuple(m.pose) for m in response.poses]
        p = np.array([r[0] for r in rows], dtype=np.float64).reshape(-1, 3)
        q = np.array([r[1] for r in rows], dtype=np.float64).reshape(-1, 4)
        return p, q, np.asarray(response.status, dtype=np.uint8), response

    def get_poses(self, source: str, t_ns, method: str = '', with_twist: bool = False,
                  timeout_s: float = 10.0, with_covariance: bool = False) -> PackedPoses:
        """
        Poses at ``t_ns`` from the packed service ``get_poses``, as numpy arrays.

        Parameters
        ----------
        source : str
        t_ns : array_like of int, shape (M,)
            Stamps (ns), any order; sent as they are (an int64 array is not copied per element).
        method : str
            Empty: the source's configured method.
        with_twist : bool
            Also the linear and angular velocities.
        timeout_s : float
        with_covariance : bool
            Also the covariances (``cov``).

        Returns
        -------
        PackedPoses
            ``(p, q, status, v, w, response, cov)``; check ``response.success``.
        """
        request = GetPoses.Request(source=source, method=method, with_twist=with_twist,
                                   with_covariance=with_covariance)
        request.stamps_ns = conv.int64_sequence(t_ns)
        response = self._call(self.get_poses_client, request, timeout_s)
        status = conv.uint8_values(response.status)
        v = w = None
        if with_twist:
            v = conv.float64_rows(response.linear, 3)
            w = conv.float64_rows(response.angular, 3)
        cov = covariance_rows(response.covariances) if with_covariance else None
        return PackedPoses(conv.float64_rows(response.positions, 3),
                           conv.float64_rows(response.orientations, 4), status, v, w, response,
                           cov)

    def get_average(self, sources: Sequence[str], start_ns: int, end_ns: int,
                    method: str = '', timeout_s: float = 10.0):
        """The raw GetAverage response."""
        request = GetAverage.Request(sources=list(sources), method=method)
        request.start = conv.ns_to_request_stamp(start_ns)
        request.end = conv.ns_to_request_stamp(end_ns)
        return self._call(self.get_average_client, request, timeout_s)

    def reset(self, timeout_s: float = 10.0):
        """The raw Trigger response of ``reset``."""
        return self._call(self.reset_client, Trigger.Request(), timeout_s)

    def _call(self, client, request, timeout_s: float):
        if self.direct:
            return call_direct(client, request, timeout_s)
        return call(self.executor, client, request, timeout_s)

    def destroy(self) -> None:
        """Destroy the clients made."""
        for c in self._clients:
            self.node.destroy_client(c)
        self._made.clear()

