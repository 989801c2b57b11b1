"""
The node's services: ``~/get_pose``, ``~/get_poses``, ``~/get_average``, ``~/reset``.

``get_pose`` is GetPose, ``get_poses`` GetPoses (the same answer as flat arrays),
``get_average`` GetAverage, ``reset`` std_srvs/Trigger.

A callback checks the request, asks the store and turns the answer into the response: a refused
request is ``success = False`` with a message naming the value at fault, never an exception into
the executor.
"""

from __future__ import annotations

import array
import contextlib
import functools
from typing import Callable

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
from pose_interp.serving import RESPONSE_CHUNK, Pacer, query_in_chunks
from pose_interp.store import SourceState, SourceStore


class _Refused(Exception):
    """
    A request the node answers with ``success = False`` and this message.

    Not a fault and never raised out of this module: it ends a callback early, and ``_service``
    turns it into the response.
    """


def _service(label: str, locked: bool = True):
    """
    Make ``fill(self, request, response)`` a service callback that returns the response.

    It runs under the node's lock (``locked=False``: ``fill`` takes it itself, for the parts of
    its work that touch the sources). ``_Refused`` becomes a failed response with its message; any
    other exception a failed response (``internal error:``) and a throttled warning, instead of
    escaping into the executor.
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
                return response
        return callback
    return decorate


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
        if len(t_ns) > max_stamps:
            raise _Refused(f'{len(t_ns)} stamps requested; at most max_stamps='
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
        stamps = request.stamps
        t_ns = conv.stamps_to_ns(stamps)
        if t_ns and min(t_ns) < 0:  # no ROS time: a caller's wrapped stamp, refused by name
            raise _Refused(conv.negative_stamp_problem(stamps))
        state, result = self._query(request, t_ns)
        rows = result.rows()
        frame = state.parent_frame
        # the request's own stamps go into the answer as they are; built in chunks with a pause
        # now and then, as the samples' thread needs the GIL too (see pose_interp.serving)
        poses = []
        pacer = Pacer()
        for i0 in range(0, len(rows), RESPONSE_CHUNK):
            if i0:
                pacer.tick()
            poses += [conv.pose_stamped_row(stamps[i], frame, row[0], row[1])
                      for i, row in enumerate(rows[i0:i0 + RESPONSE_CHUNK], i0)]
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

    @_service('get_average')
    def get_average(self, request, response) -> None:
        """The average pose of sources at one stamp, or of their samples in a window."""
        names = list(request.sources)
        if not names:
            raise _Refused('no sources given; configured: '
                           f'{self._store.names_text()}')
        states = [self._source(name) for name in names]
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
        # a topic source without samples says so (a TF or chain source names its frames below)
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
        for state in states:
            name = state.config.name
            if start_ns == end_ns:
                try:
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
                    t, p, q = state.samples_between(start_ns, end_ns)
                except PoseInterpError as err:
                    skipped.append(f'{name}: {err}')
                    continue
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
