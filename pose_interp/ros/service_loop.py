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

from collections import OrderedDict, deque
from contextlib import ExitStack
import functools
import threading
import time

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

try:  # the executor's own binding; absent or different in another rclpy, then not available
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
except ImportError:  # pragma: no cover - depends on the rclpy build
    _rclpy = None

from pose_interp.ros.rcl_direct import DirectService, RclError
from pose_interp.ros.requests import BUSY, MAX_CLIENTS

#: Wake-up period (ns) when no request comes, to notice a shut-down context.
IDLE_WAIT_NS = 100_000_000
#: Requests taken from one service per wake-up (more than are served, so that under overload the
#: node's queue fills and refuses, instead of the middleware's dropping in silence).
TAKES_PER_WAKE = 64
#: Requests served from the queue per wake-up, before the loop looks for new ones.
SERVES_PER_WAKE = 32
#: Requests taken and not yet served: beyond, a new one is answered busy at once. Taking and
#: refusing is cheaper than serving, so the middleware's own queue (qos.SERVICE_DEPTH) drains and
#: drops nothing as long as the loop can at least take and refuse as fast as requests come.
MAX_PENDING = 64
#: A request that waited this long (s) in that queue is answered busy: under bench_load's (a) at
#: load 15, a 200-deep queue kept 200 get_pose/s answered at p50 2.5 s (main's: 0.53 s, with
#: half of them timed out instead). Not max_request_s, which bounds the work once begun: set
#: small (the catalogue's 1e-6), it would refuse every request that waited at all.
MAX_QUEUE_WAIT_S = 1.0
#: Large requests on the lane: one served, one waiting.
LARGE_LANE_DEPTH = 2
#: How long a stop waits for the lane's request to end (s).
LANE_JOIN_S = 2.0
#: Requests taken and dropped from each second server (``LargeAnswers``) per drain, and how
#: often the lane drains them when it has nothing to serve (s).
DRAIN_PER_WAKE = 256
DRAIN_EVERY_S = 0.05
#: The node process's switch interval (s; Python's default 5 ms). A thread that wants the GIL
#: while another computes in Python waits that long before the holder is made to let go; a
#: one-stamp request takes it back five times or more (the wake-up, the takes, the lock, the
#: send), so beside the lane's 100k-stamp work it waited up to 5 ms each time. In-process, five
#: such takes beside a 100k-stamp query and fill in a loop, two runs: p99 4.3-12.5 ms at 5 ms,
#: 0.36 ms at 0.5 ms (load 11); 1.9-2.7 ms at 5 ms, 0.72 ms at 0.5 ms (load 9); 0.2 ms was no
#: better than 0.5 (``benchmarks/bench_big_caller.py --gil``).
SWITCH_INTERVAL_S = 0.0005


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

    With ``services`` (the node's :class:`~pose_interp.ros.services.PoseServices`) the loop also
    keeps overload in the open. It takes what the middleware holds (``TAKES_PER_WAKE`` per
    service and wake-up, into a queue of its own), noting each request's sequence number in the
    service's ledger, so that those DDS dropped from a full queue are counted; it answers
    ``busy`` at once when its own queue is full (``MAX_PENDING``) and when a request waited
    longer than ``MAX_QUEUE_WAIT_S``. A large request
    (``services.is_large``) goes to a lane of its own, a second thread: the one-stamp requests
    keep being served beside it, not behind it.
    One large request is served there at a time and one more waits; any more are answered busy.

    Parameters
    ----------
    node : rclpy.node.Node
        A node that is in no executor.
    on_error : callable, optional
        Called with the service name and the exception.
    services : PoseServices, optional
        The ledger, the take types (stamps counted first) and what a large request is.
    """

    def __init__(self, node, on_error=None, services=None) -> None:
        super().__init__(node, on_error)
        self._services = services
        self._pending: deque = deque()
        self._lane = _LargeLane(self) if services is not None else None
        self._direct: dict = {}
        self._names: dict = {}
        self._answers: LargeAnswers | None = None

    def spin(self) -> None:
        """Serve until ``shutdown`` or until the node's context is shut down."""
        context = self._node.context
        services = list(self._node.services)
        short = {srv: srv.srv_name.rsplit('/', 1)[-1] for srv in services}
        if self._services is not None:
            takes = {srv: self._services.take_type(short[srv], srv.srv_type) for srv in services}
        else:
            takes = {srv: srv.srv_type.Request for srv in services}
        # take and send through librcl where it can be loaded (the interpreter let go while rcl
        # serializes and writes; the client's GUID with each request)
        self._direct = {}
        self._names = short
        if self._services is not None:
            self._direct = {srv: DirectService.for_service(srv, takes[srv]) for srv in services}
            second = getattr(self._services, 'answer_services', None)
            if second and all(self._direct.values()):
                self._answers = LargeAnswers(second)
        wait_set = new_wait_set(0, 1, len(services), 0, context)
        if self._lane is not None:
            self._lane.start()
        try:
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
                        wait_set.wait(0 if self._pending else IDLE_WAIT_NS)
                        ready = wait_set.get_ready_entities('service')
                except InvalidHandle:
                    return  # the node or the context went away
                if self._stop.is_set():
                    return
                for srv in services:
                    if srv.handle.pointer in ready:
                        self._take(srv, short[srv], takes[srv])
                self._serve_pending()
        finally:
            if self._lane is not None:
                self._lane.stop()

    def _take(self, srv, name: str, take_type) -> None:
        """Take up to ``TAKES_PER_WAKE`` requests of ``srv`` into the queue."""
        direct = self._direct.get(srv)
        for _ in range(TAKES_PER_WAKE if self._services is not None else 1):
            try:
                if direct is not None:
                    taken = direct.take()
                else:
                    with srv.handle:
                        taken = srv.handle.service_take_request(take_type)
            except InvalidHandle:
                return
            if taken is None:
                return
            request, header = taken
            if header is None or request is None:
                return
            if self._services is None:
                self._answer(srv, request, header)
                continue
            counts = self._services.ledger.get(name)
            if counts is not None:
                counts.on_taken(header.request_id.sequence_number,
                                header.client if direct is not None else None)
            if len(self._pending) >= MAX_PENDING:
                self._busy(srv, name, header, f'{len(self._pending)} requests are waiting '
                           'in the node; try again later')
                continue
            self._pending.append((time.monotonic(), srv, name, request, header))

    def _serve_pending(self) -> None:
        """Serve up to ``SERVES_PER_WAKE`` requests of the queue, oldest first."""
        for _ in range(min(SERVES_PER_WAKE, len(self._pending))):
            taken_at, srv, name, request, header = self._pending.popleft()
            waited = time.monotonic() - taken_at
            limit = MAX_QUEUE_WAIT_S
            if waited > limit:
                self._busy(srv, name, header, f'waited {waited:.3f} s for its turn, more than '
                           f'{limit:g} s; try again later')
            elif self._lane is not None and self._services.is_large(name, request):
                if not self._lane.offer(srv, request, header):
                    self._busy(srv, name, header, 'a large request is being served and '
                               'another waits; large requests are served one at a time')
            else:
                self._answer(srv, request, header)

    def _answer(self, srv, request, header, large: bool = False) -> None:
        try:
            response = srv.callback(request, srv.srv_type.Response())
            self._send(srv, response, header, large)
        except InvalidHandle:
            return
        except Exception as err:  # a callback never takes the loop down
            if self._on_error is not None:
                self._on_error(srv.srv_name, err)

    def _busy(self, srv, name: str, header, why: str) -> None:
        """Refuse a request the node cannot take in time: ``busy: <why>``."""
        response = srv.srv_type.Response()
        response.success = False
        response.message = f'{BUSY}: {why}'
        counts = self._services.ledger.get(name)
        if counts is not None:
            counts.on_answer(False, busy=True)
        try:
            self._send(srv, response, header)
        except InvalidHandle:
            return
        except Exception as err:
            if self._on_error is not None:
                self._on_error(srv.srv_name, err)

    def _send(self, srv, response, header, large: bool = False) -> None:
        direct = self._direct.get(srv) if self._services is not None else None
        if large and direct is not None and self._answers is not None:
            second = self._answers.sender(self._names[srv], header)
            if second is not None:
                try:
                    second.send(response, header)
                    return
                except RclError:  # its writer not matched with the client yet: the service's
                    pass
        if direct is not None:
            direct.send(response, header)
        elif isinstance(response, srv.srv_type.Response):
            srv.send_response(response, header)
        else:  # a stand-in that writes itself into the C message (ros/response_fill.py)
            with srv.handle:
                srv.handle.service_send_response(response, header.request_id)


class LargeAnswers:
    """
    The large answers' own response writers: a second server of ``get_pose`` and ``get_poses``.

    Fast DDS (Jazzy's 2.14) sends every response of a service to every client of it, through
    the service's one response writer, and each client's reader delivers that writer's samples
    in order: a one-stamp answer written after a 100k-pose one (8 MB) reached its caller only
    once the 8 MB had, and its write waited for the big one's (tens of ms; issue 20). A second
    server of the same name has a writer of its own, so the lane's answers go out beside the
    loop's instead of ahead of them. Its requests (every request reaches both servers) are
    taken and dropped unconverted; rmw sends a response only to a client whose request that
    server has taken (else it drops it, returning OK), so a large answer goes this way only for
    a client seen here, else through the service's own writer, as before.

    Parameters
    ----------
    services : dict
        ``{short name: rclpy Service}``, the second servers (never spun).
    """

    def __init__(self, services: dict) -> None:
        self._direct = {}
        for name, srv in services.items():
            direct = DirectService.for_service(srv, srv.srv_type.Request)
            if direct is not None:
                self._direct[name] = direct
        self._seen: dict[str, OrderedDict] = {name: OrderedDict() for name in self._direct}
        self._lock = threading.Lock()  # the lane drains when idle and before a send

    def drain(self) -> None:
        """Take and drop what the second servers hold, noting each request's client."""
        with self._lock:
            for name, direct in self._direct.items():
                seen = self._seen[name]
                for _ in range(DRAIN_PER_WAKE):
                    try:
                        info = direct.discard()
                    except Exception:  # best effort (a handle gone at a stop, say): the
                        break          # large answers then go through the service's writer
                    if info is None:
                        break
                    client = info.client
                    seen[client] = None
                    seen.move_to_end(client)
                    if len(seen) > MAX_CLIENTS:
                        seen.popitem(last=False)

    def sender(self, name: str, header) -> DirectService | None:
        """The second server of ``name`` when it has seen ``header``'s client, else None."""
        direct = self._direct.get(name)
        client = getattr(header, 'client', None)
        if direct is None or client is None:
            return None
        if client not in self._seen[name]:
            self.drain()
            if client not in self._seen[name]:
                return None
        return direct


class _LargeLane:
    """The service loop's second thread: its large requests, one at a time (one more waits)."""

    def __init__(self, loop: ServiceLoop) -> None:
        self._loop = loop
        self._queue: deque = deque()
        self._ready = threading.Condition()
        self._running = False
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name='pose_interp_large_requests',
                                        daemon=True)

    def start(self) -> None:
        self._thread.start()

    def offer(self, srv, request, header) -> bool:
        """Queue a large request; False when one is served and another already waits."""
        with self._ready:
            if len(self._queue) + int(self._running) >= LARGE_LANE_DEPTH:
                return False
            self._queue.append((srv, request, header))
            self._ready.notify()
            return True

    def stop(self) -> None:
        with self._ready:
            self._stopped = True
            self._ready.notify()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=LANE_JOIN_S)

    def _run(self) -> None:
        while True:
            answers = self._loop._answers
            if answers is not None:
                # the second servers' requests are dropped here, not on the loop (a 100k-stamp
                # request's copy taken there would keep a one-stamp request waiting)
                answers.drain()
            with self._ready:
                if not self._queue and not self._stopped:
                    self._ready.wait(DRAIN_EVERY_S)
                if self._stopped:
                    return
                if not self._queue:
                    continue
                srv, request, header = self._queue.popleft()
                self._running = True
            try:
                self._loop._answer(srv, request, header, large=True)
            finally:
                with self._ready:
                    self._running = False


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
    not available). Every service callback takes the node's lock (for as long as it reads
    the sources, not while it builds the answer).

    Parameters
    ----------
    node : PoseInterpNode
        Created with ``own_services=False``; its ``serve_on`` creates the services.
    """

    def __init__(self, node) -> None:
        super().__init__(node, 'services', node.serve_on, functools.partial(
            ServiceLoop, services=node.pose_services))
        # The large answers' own writers (LargeAnswers), on a node that is never spun, in the
        # node's participant and made after the services: a client matches their request
        # readers in the order they were announced, so it never has only the second one. (On
        # a participant of its own, a fresh `pose-interp call` matched the second server
        # first and its request was never answered: test_cli_call.)
        self._answers_host = rclpy.create_node(
            f'{node.get_name()}_large_answers', namespace=node.get_namespace(),
            context=node.context, use_global_arguments=False, start_parameter_services=False)
        node.pose_services.serve_large_answers_on(self._answers_host)

    def stop(self) -> None:
        super().stop()
        self._answers_host.destroy_node()
