"""
A lean loop that serves one node's services from its own thread.

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set from every entity of its nodes and walks
a generator of handlers and a task per callback on each wake-up; for a service that answers in
tens of microseconds that bookkeeping is most of the time the request spends in the node
(``benchmarks/bench_node.py`` prints the node's answers beside a trivial GetPose served by an
executor). This loop keeps a wait set sized once for the node's services and
a stop guard, and per ready service takes the request, runs its callback and sends the response,
which is all the executor does for a service. rclpy has no public API for this; the loop uses the
same ``WaitSet`` calls as rclpy's executor (``rclpy.impl.implementation_singleton``). When that
module is missing or differs, ``available()`` is false and :class:`ServiceThread` falls back to
an executor.

:class:`LeanLoop` and :class:`LoopThread` are what this loop shares with the samples' loop
(:mod:`~pose_interp.ros.sample_loop`): the stop, and a host node spun from a thread of its own.
"""

from __future__ import annotations

from contextlib import ExitStack
import threading

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

try:  # the executor's own binding; absent or different in another rclpy, then not available
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
except ImportError:  # pragma: no cover - depends on the rclpy build
    _rclpy = None

#: Wake-up period (ns) when no request comes, to notice a shut-down context.
IDLE_WAIT_NS = 100_000_000


def available() -> bool:
    """True when this rclpy has the wait-set calls the loop needs."""
    return _rclpy is not None and hasattr(_rclpy, 'WaitSet')


def new_wait_set(subscriptions: int, guards: int, services: int, events: int, context):
    """An rcl wait set of that many entities (no timers or clients), from rclpy's binding."""
    return _rclpy.WaitSet(subscriptions, guards, 0, 0, services, events, context.handle)


class LeanLoop:
    """
    What the lean loops share: the node they spin, an error report, and a stop that wakes them.

    Parameters
    ----------
    node : rclpy.node.Node
        A node that is in no executor.
    on_error : callable, optional
        Called with what failed (a service or topic name) and the exception.
    """

    def __init__(self, node, on_error=None) -> None:
        self._node = node
        self._on_error = on_error
        self._stop = threading.Event()
        self._guard = node.create_guard_condition(lambda: None)

    def shutdown(self, timeout_sec: float | None = None) -> None:
        """Ask the loop to return (wakes it at once; ``timeout_sec`` as an executor's, unused)."""
        self._stop.set()
        try:
            self._guard.trigger()
        except InvalidHandle:
            pass


class ServiceLoop(LeanLoop):
    """
    Serve ``node``'s services (those it has when ``spin`` starts) until ``shutdown``.

    The callbacks must not raise (the node's service callbacks turn every error into a failed
    response); an exception that still escapes one is reported by ``on_error`` and the loop
    goes on serving.

    Parameters
    ----------
    node : rclpy.node.Node
        A node that is in no executor.
    on_error : callable, optional
        Called with the service name and the exception.
    """

    def spin(self) -> None:
        """Serve until ``shutdown`` or until the node's context is shut down."""
        context = self._node.context
        services = list(self._node.services)
        wait_set = new_wait_set(0, 1, len(services), 0, context)
        while not self._stop.is_set() and context.ok():
            try:
                with ExitStack() as held:  # nothing is destroyed while the wait set holds it
                    held.enter_context(context.handle)
                    held.enter_context(self._guard.handle)
                    wait_set.clear_entities()
                    for srv in services:
                        held.enter_context(srv.handle)
                        wait_set.add_service(srv.handle)
                    wait_set.add_guard_condition(self._guard.handle)
                    wait_set.wait(IDLE_WAIT_NS)
                    ready = wait_set.get_ready_entities('service')
            except InvalidHandle:
                return  # the node or the context went away
            if self._stop.is_set():
                return
            for srv in services:
                if srv.handle.pointer in ready:
                    self._serve_one(srv)

    def _serve_one(self, srv) -> None:
        try:
            with srv.handle:
                taken = srv.handle.service_take_request(srv.srv_type.Request)
        except InvalidHandle:
            return
        if taken is None:
            return
        request, header = taken
        if header is None:
            return
        try:
            response = srv.callback(request, srv.srv_type.Response())
            srv.send_response(response, header)
        except InvalidHandle:
            return
        except Exception as err:  # a callback never takes the loop down
            if self._on_error is not None:
                self._on_error(srv.srv_name, err)


class LoopThread:
    """
    Some of a node's entities on a node of their own (the host), spun from a thread of their own.

    Parameters
    ----------
    node : PoseInterpNode
        The node the host serves; names it (``<node>_<suffix>``, in the node's namespace).
    suffix : str
        The host's name after the node's.
    populate : callable
        ``populate(host)`` creates the entities on the host.
    loop : type
        The lean loop that spins the host (``ServiceLoop``, ``SampleLoop``); an executor where
        the wait-set binding is not available.
    """

    def __init__(self, node, suffix: str, populate, loop) -> None:
        # not subject to the command line's remappings (a __node:= rename would give both
        # nodes one name); the node names and resolves what the host offers
        self._host = rclpy.create_node(f'{node.get_name()}_{suffix}',
                                       namespace=node.get_namespace(), context=node.context,
                                       use_global_arguments=False,
                                       start_parameter_services=False)
        populate(self._host)
        if available():
            self._spinner = loop(self._host, on_error=lambda name, err: (
                node.get_logger().error(f'{name}: {err!r}')))
        else:  # pragma: no cover - an rclpy without the wait-set binding
            self._spinner = SingleThreadedExecutor(context=node.context)
            self._spinner.add_node(self._host)
        self._thread = threading.Thread(target=self._spin, name=f'pose_interp_{suffix}',
                                        daemon=True)

    def start(self) -> None:
        """Start spinning."""
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop, join the thread and destroy the host (before shutdown)."""
        self._spinner.shutdown(timeout_sec=1.0)
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        self._host.destroy_node()

    def _spin(self) -> None:
        try:
            self._spinner.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:
            if self._host.context.ok():  # a stop racing the wait set is not a crash
                raise


class ServiceThread(LoopThread):
    """
    The node's services on a node of their own, served from a thread of their own.

    That node holds only the services, so a request never waits in line behind the main node's
    subscriptions and timers, and :class:`ServiceLoop` serves it (an executor where the loop is
    not available). Every service callback takes the node's lock.

    Parameters
    ----------
    node : PoseInterpNode
        Created with ``own_services=False``; its ``serve_on`` creates the services.
    """

    def __init__(self, node) -> None:
        super().__init__(node, 'services', node.serve_on, ServiceLoop)
