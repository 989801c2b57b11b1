"""
The node's services: ``~/get_pose``, ``~/get_poses``, ``~/get_average``, ``~/reset``.

``get_pose`` is GetPose, ``get_poses`` GetPoses (the same answer as flat arrays),
``get_average`` GetAverage, ``reset`` std_srvs/Trigger.

A callback checks the request, asks the store and turns the answer into the response: a refused
request is ``success = False`` with a message naming the value at fault, never an exception into
the executor. Every request is bounded before it takes the lock: its stamps counted before they
are built (:mod:`pose_interp.ros.request_size`, in the node's service loop), a ``get_average``'s
sources merged and its samples counted, its averaging done outside the lock. Each service's
answers and refusals are counted (:mod:`pose_interp.ros.requests`, in ``/diagnostics``).
"""

from __future__ import annotations

import array
import contextlib
import functools
import threading
import time
from typing import Callable

from builtin_interfaces.msg import Time
import numpy as np
from pose_interp_interfaces.srv import GetAverage, GetPose, GetPoses
from std_srvs.srv import Trigger

from pose_interp.config import METHODS
from pose_interp.core import status as st
from pose_interp.core.averaging import DEFAULT_METHOD as DEFAULT_AVERAGE_METHOD
from pose_interp.core.averaging import METHODS as AVERAGE_METHODS
from pose_interp.core.averaging import average_poses
from pose_interp.core.errors import PoseInterpError
from pose_interp.ros import conversions as conv
from pose_interp.ros.qos import service_profile
from pose_interp.ros.request_size import StampsFirst, TakenStamps
from pose_interp.ros.requests import ServiceCounts
from pose_interp.ros.response_fill import PosesFill, PosesToFill
from pose_interp.serving import RESPONSE_CHUNK, Pacer, query_in_chunks
from pose_interp.store import SourceState, SourceStore


class _Refused(Exception):
    """
    A request the node answers with ``success = False`` and this message.

    Not a fault and never raised out of this module: it ends a callback early, and ``_service``
    turns it into the response.
    """


#: The services, by the short name that ``/diagnostics`` and the ledger use.
SERVICE_NAMES = ('get_pose', 'get_poses', 'get_average', 'reset')
#: A request with more stamps than this is large: the node's service loop serves it on a lane of
#: its own (ros/service_loop.py), so that a one-stamp request never waits behind it.
LARGE_REQUEST_STAMPS = RESPONSE_CHUNK


def _service(label: str, locked: bool = True):
    """
    Make ``fill(self, request, response)`` a service callback that returns the response.

    It runs under the node's lock (``locked=False``: ``fill`` takes it itself, for the parts of
    its work that touch the sources). ``_Refused`` becomes a failed response with its message; any
    other exception a failed response (``internal error:``) and a throttled warning, instead of
    escaping into the executor. The answer is counted in the service's ledger.
    """
    def decorate(fill):
        @functools.wraps(fill)
        def callback(self, request, response):
            node = self._node
            with node.lock if locked else contextlib.nullcontext():
                try:
                    fill(self, request, response)
                except _Refused as refusal:
                    response.success = False
                    response.message = str(refusal)
                except Exception as err:
                    response.success = False
                    response.message = f'internal error: {err!r}'
                    node.throttle.warn(f'{label}:error', f'{label} failed: {err!r}')
            self.ledger[label].on_answer(bool(response.success))
            replacement = getattr(self._local, 'replacement', None)
            if replacement is not None:  # a large answer written from arrays (PosesFill)
                self._local.replacement = None
                return replacement if response.success else response
            return response
        return callback
    return decorate


def _never_called(request, response):  # pragma: no cover - the second servers are never spun
    return response


def _covariances(result) -> array.array:
    """``result.cov`` (M, 6, 6) as GetPose's ``covariances``: 36 per stamp, row-major."""
    cov = np.asarray(result.cov, dtype=np.float64)
    return conv.float64_sequence(cov.reshape(len(result) * 36))


class PoseServices:
    """
    ``get_pose``, ``get_poses``, ``get_average`` and ``reset`` over the store.

    Parameters
    ----------
    store : SourceStore
    node : PoseInterpNode
        Names the services and gives the configuration (``max_stamps``), lock and throttle.
    on_reset : callable, optional
        Called (under the lock) after ``reset`` cleared the sources; the triggers drop their
        waiting stamps.
    """

    def __init__(self, store: SourceStore, node, on_reset: Callable[[], None] | None = None
                 ) -> None:
        self._store = store
        self._node = node
        self._on_reset = on_reset
        self._client_count: Callable[[], int] | None = None
        #: answered, refused and dropped requests per service (``/diagnostics`` shows them)
        self.ledger: dict[str, ServiceCounts] = {name: ServiceCounts() for name in SERVICE_NAMES}
        # get_pose's large answers written into the C message from arrays (the service loop's
        # only: it sends what the callback returns); per thread, as the lane has its own
        self._fill: PosesFill | None = None
        self._local = threading.local()
        #: the second servers whose writers carry the large answers (ros/service_loop.py)
        self.answer_services: dict = {}

    def take_type(self, name: str, srv_type):
        """
        What the service loop takes ``name``'s requests as.

        The request class, or for ``get_pose`` a :class:`StampsFirst` that counts the stamps
        before building them.
        """
        if name == 'get_pose':
            view = StampsFirst.for_type(srv_type.Request, 'stamps',
                                        lambda: self._node.config.max_stamps)
            if view is not None:
                self._fill = PosesFill.for_type(srv_type.Response)
                return view
        return srv_type.Request

    @staticmethod
    def is_large(name: str, request) -> bool:
        """
        Whether ``request`` is served on the service loop's lane for large requests.

        Many stamps (over ``LARGE_REQUEST_STAMPS``), or a ``get_average`` over a window (its
        samples are counted under the lock, then averaged).
        """
        if name == 'get_pose':
            count = request.count if isinstance(request, TakenStamps) else len(request.stamps)
            return count > LARGE_REQUEST_STAMPS
        if name == 'get_poses':
            return len(request.stamps_ns) > LARGE_REQUEST_STAMPS
        if name == 'get_average':
            return (request.start.sec, request.start.nanosec) != (request.end.sec,
                                                                  request.end.nanosec)
        return False

    def serve_on(self, host) -> None:
        """
        Create the four services on ``host``, named under the node (``<node>/get_pose``...).

        ``host`` is the node itself, or the node of their own that ``main`` spins on its own
        thread (see :class:`pose_interp.ros.service_loop.ServiceThread`).
        """
        node = self._node
        prefix = '~' if host is node else node.get_fully_qualified_name()
        profile = service_profile()
        host.create_service(GetPose, f'{prefix}/get_pose', self.get_pose, qos_profile=profile)
        host.create_service(GetPoses, f'{prefix}/get_poses', self.get_poses, qos_profile=profile)
        names = [f'{node.get_fully_qualified_name()}/{s}' for s in ('get_pose', 'get_poses')]
        self._client_count = lambda: sum(host.count_clients(name) for name in names)
        host.create_service(GetAverage, f'{prefix}/get_average', self.get_average,
                            qos_profile=profile)
        host.create_service(Trigger, f'{prefix}/reset', self.reset, qos_profile=profile)

    def serve_large_answers_on(self, host) -> None:
        """
        A second ``get_pose`` and ``get_poses`` server on ``host``, never spun.

        Their response writers carry the large answers, so that a one-stamp answer does not go
        out behind a 100k-pose one (:class:`pose_interp.ros.service_loop.LargeAnswers`).
        """
        name = self._node.get_fully_qualified_name()
        profile = service_profile()
        self.answer_services = {
            'get_pose': host.create_service(GetPose, f'{name}/get_pose', _never_called,
                                            qos_profile=profile),
            'get_poses': host.create_service(GetPoses, f'{name}/get_poses', _never_called,
                                             qos_profile=profile)}

    def _source(self, name: str) -> SourceState:
        state = self._store.get(name)
        if state is None:
            raise _Refused(self._store.unknown_source_message(name))
        return state

    def _client_watch(self):
        """
        A ``client_gone`` test for one request, or None when it cannot be known.

        The graph knows whether any client of the services is left, not which one sent this
        request: work stops only when none is left. The graph may not show a client yet when its
        first request arrives (discovery info comes on its own topic), and a direct call has no
        client at all: only a request that has seen a client at an earlier check stops when
        none is left. The graph is asked between chunks only, never for a one-chunk request.
        """
        count = self._client_count
        if count is None:
            return None
        seen = False

        def gone() -> bool:
            nonlocal seen
            clients = count()
            seen = seen or clients > 0
            return seen and clients == 0
        return gone

    def _query(self, request, t_ns):
        """
        The one path of ``get_pose`` and ``get_poses``: check the request, ask the store.

        Refuses an unknown source or method and more than ``max_stamps`` stamps, naming the
        value at fault; returns the source's state and the store's :class:`QueryResult`.
        Evaluated in chunks (:mod:`pose_interp.serving`): the lock is let go between chunks, so
        samples keep coming in during a large request; refused after ``max_request_s``.
        """
        state = self._source(request.source)
        method = request.method or state.config.method
        if method not in METHODS:
            raise _Refused(f'unknown method {request.method!r}; available: '
                           f'{", ".join(METHODS)} (source {state.config.name!r} is '
                           f'configured with {state.config.method!r})')
        max_stamps = self._node.config.max_stamps
        if t_ns is None or len(t_ns) > max_stamps:
            count = request.count if t_ns is None else len(t_ns)
            raise _Refused(f'{count} stamps requested; at most max_stamps='
                           f'{max_stamps} per call')
        try:
            # no method asked: the source's own (a TF or chain source: each edge's own)
            result = query_in_chunks(self._store, self._node.lock, state.config.name, t_ns,
                                     request.method or None, request.with_twist,
                                     max_s=self._node.config.max_request_s,
                                     client_gone=self._client_watch(),
                                     with_covariance=request.with_covariance)
        except PoseInterpError as err:
            raise _Refused(f'source {state.config.name!r}: {err}') from err
        return state, result

    @_service('get_pose', locked=False)
    def get_pose(self, request, response) -> None:
        """Poses (and twists) at the request's stamps, one status each."""
        if isinstance(request, TakenStamps):  # the service loop's: stamps as arrays, or None
            t_ns = request.t_ns() if request.sec is not None else None
            sec, nanosec = request.sec, request.nanosec
            if t_ns is not None and len(t_ns) and int(t_ns.min()) < 0:
                # no ROS time: a caller's wrapped stamp, refused by name
                raise _Refused(conv.negative_stamp_problem(
                    [Time(sec=int(a), nanosec=int(b)) for a, b in zip(sec, nanosec)]))
            state, result = self._query(request, t_ns)
            stamps = None
        else:
            stamps = request.stamps
            t_ns = conv.stamps_to_ns(stamps)
            if t_ns and min(t_ns) < 0:  # no ROS time: a caller's wrapped stamp, refused by name
                raise _Refused(conv.negative_stamp_problem(stamps))
            state, result = self._query(request, t_ns)
        frame = state.parent_frame
        if stamps is None and self._fill is not None and len(sec) > LARGE_REQUEST_STAMPS:
            # no PoseStamped objects: the poses go from the arrays into the C message, in
            # chunks, when the loop sends the answer (ros/response_fill.py); every other field
            # of the answer is set on ``response`` here, before the return
            response.status = conv.uint8_sequence(result.status)
            if request.with_covariance:
                response.covariances = _covariances(result)
            response.success = True
            response.message = result.message
            twist = (result.v, result.w) if request.with_twist else (None, None)
            self._local.replacement = self._fill.wrap(PosesToFill(
                response, sec, nanosec, frame, result.p, result.q, *twist))
            return
        rows = result.rows()
        # the request's own stamps go into the answer as they are; built in chunks with a pause
        # now and then, as the samples' thread needs the GIL too (see pose_interp.serving)
        poses = []
        pacer = Pacer()
        for i0 in range(0, len(rows), RESPONSE_CHUNK):
            if i0:
                pacer.tick()
            part = rows[i0:i0 + RESPONSE_CHUNK]
            if stamps is None:
                own = [Time(sec=s_, nanosec=n_) for s_, n_ in
                       zip(sec[i0:i0 + len(part)].tolist(), nanosec[i0:i0 + len(part)].tolist())]
            else:
                own = stamps[i0:i0 + len(part)]
            poses += [conv.pose_stamped_row(stamp, frame, row[0], row[1])
                      for stamp, row in zip(own, part)]
        response.poses = poses
        response.status = array.array('B', [row[2] for row in rows])
        if request.with_twist:
            response.twists = [conv.twist(row[3], row[4]) for row in rows]
        if request.with_covariance:
            response.covariances = _covariances(result)
        response.success = True
        response.message = result.message

    @_service('get_poses', locked=False)
    def get_poses(self, request, response) -> None:
        """``get_pose`` packed: the same answer as flat arrays (GetPoses)."""
        state, result = self._query(request, conv.int64_values(request.stamps_ns))
        response.frame_id = state.parent_frame
        response.positions = conv.float64_sequence(result.p)
        response.orientations = conv.float64_sequence(result.q)
        response.status = conv.uint8_sequence(result.status)
        if request.with_twist:
            response.linear = conv.float64_sequence(result.v)
            response.angular = conv.float64_sequence(result.w)
        if request.with_covariance:
            response.covariances = _covariances(result)
        response.success = True
        response.message = result.message

    @_service('get_average', locked=False)
    def get_average(self, request, response) -> None:
        """
        The average pose of sources at one stamp, or of their samples in a window.

        Bounded before any work: a source named twice counts once (400 repeats of one source
        were 400 copies of its samples: 10.6 s and 2.5 GiB), a window holding more than
        ``max_stamps`` samples is refused, and so is one whose samples took longer than
        ``max_request_s`` to gather. The node's lock is held while the samples are copied, one
        source at a time, never while they are averaged.
        """
        names = list(dict.fromkeys(request.sources))  # repeats merged, first order kept
        if not names:
            raise _Refused('no sources given; configured: '
                           f'{self._store.names_text()}')
        method = request.method or DEFAULT_AVERAGE_METHOD
        if method not in AVERAGE_METHODS:
            raise _Refused(f'unknown averaging method {request.method!r}; available: '
                           f'{", ".join(AVERAGE_METHODS)}')
        problem = conv.negative_stamp_problem((request.start, request.end))
        if problem:
            raise _Refused(problem.replace('stamps[0]', 'start').replace('stamps[1]', 'end'))
        start_ns = conv.stamp_to_ns(request.start)
        end_ns = conv.stamp_to_ns(request.end)
        if end_ns < start_ns:
            raise _Refused(f'end ({end_ns} ns) is before start ({start_ns} ns)')
        config = self._node.config
        began = time.monotonic()
        with self._node.lock:
            states = [self._source(name) for name in names]
            # a topic source without samples says so (a TF or chain source names its frames)
            views = self._store.frames.views if self._store.frames is not None else {}
            empty = [s for s in states if len(s) == 0 and s.config.name not in views]
            skipped = [f'{s.config.name}: no samples' for s in empty]
            states = [s for s in states if s not in empty]
            if not states:
                raise _Refused('nothing to average (' + '; '.join(skipped) + ')')
            frames = {s.parent_frame for s in states}
            if len(frames) > 1:
                raise _Refused('the sources have different parent frames: '
                               + ', '.join(f'{s.config.name}: {s.parent_frame!r}'
                                           for s in states))
        ps, qs, ts = [], [], []
        held = 0
        for state in states:
            name = state.config.name
            elapsed = time.monotonic() - began
            if elapsed > config.max_request_s:
                raise _Refused(f'{len(states)} sources: {len(ps)} gathered in {elapsed:.3f} s, '
                               f'more than max_request_s={config.max_request_s:g}')
            if start_ns == end_ns:
                try:
                    with self._node.lock:
                        p, q, code, _, _ = self._store.query(name, [start_ns]).rows()[0]
                except PoseInterpError as err:  # a chain that does not resolve, say
                    skipped.append(f'{name}: {err}')
                    continue
                if code in (st.OK, st.EXTRAPOLATED):
                    ps.append(np.array([p]))
                    qs.append(np.array([q]))
                else:
                    skipped.append(f'{name}: {st.status_name(code)}')
            else:
                try:
                    with self._node.lock:
                        t, p, q = state.samples_between(start_ns, end_ns)  # copies
                except PoseInterpError as err:
                    skipped.append(f'{name}: {err}')
                    continue
                held += len(p)
                if held > config.max_stamps:
                    raise _Refused(f'the window holds more than {config.max_stamps} samples '
                                   f'(max_stamps) over {len(states)} source(s); ask for a '
                                   f'shorter window')
                if len(p):
                    ps.append(p)
                    qs.append(q)
                    ts.append(t)
                else:
                    skipped.append(f'{name}: no samples in the window')
        if not ps:
            raise _Refused('nothing to average (' + '; '.join(skipped) + ')')
        try:
            # a window's stamps, as `pose-interp average` passes them: l1 then judges outliers
            # about the motion (without them a moving body's samples far from the median were
            # outliers: issue 19 saw 55 flagged where the offline tool flagged 11)
            avg = average_poses(np.concatenate(ps), np.concatenate(qs), method=method,
                                t_ns=np.concatenate(ts) if ts else None)
        except PoseInterpError as err:
            raise _Refused(f'averaging failed: {err}') from err
        t_mid = start_ns + (end_ns - start_ns) // 2
        response.pose = conv.pose_with_covariance_stamped(t_mid, frames.pop(), avg.p_xyz,
                                                          avg.q_xyzw, avg.covariance)
        response.samples_used = int(avg.samples_used)
        response.outliers = int(avg.outliers)
        response.success = True
        if skipped:
            response.message = 'left out: ' + '; '.join(skipped)

    @_service('reset')
    def reset(self, request, response) -> None:
        """Forget every sample of every source."""
        self._store.clear()
        if self._on_reset is not None:
            self._on_reset()
        response.success = True
        response.message = f'cleared {len(self._store)} source(s)'
