"""
The pose_interp node: sparse pose topics in, poses and averages at any stamp out.

Started as ``ros2 run pose_interp pose_interp_node --ros-args --params-file <file>`` (or
``.venv/bin/pose_interp_node`` in a pip environment). The node is a thin adapter: it converts
messages to numbers, keeps one :class:`~pose_interp.store.SourceState` per configured source
(which holds a core ``PoseSpline``), and maps the core's answers and errors onto services, topics
and log lines. No error escapes a callback.

Interfaces (``~`` is the node's name, ``/pose_interp`` by default):

- services ``~/get_pose`` (GetPose), ``~/get_average`` (GetAverage), ``~/reset``
  (std_srvs/Trigger);
- subscriptions: each source's topic (``TF`` sources: ``/tf`` and ``/tf_static``), each trigger's
  topic;
- publications: each rate output's ``PoseStamped`` (``~/<output>/pose``), optional
  ``TwistStamped`` (``~/<output>/twist``) and ``/tf``; each trigger's ``~/<trigger>/pose``;
  ``/diagnostics``.
"""

from __future__ import annotations

import array
from collections import Counter, deque
from dataclasses import replace
import functools
import gc
import sys
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
import numpy as np
from pose_interp_interfaces.srv import GetAverage, GetPose
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from pose_interp.config import (
    DEFAULT_NODE_NAME,
    METHODS,
    NodeConfig,
    RateOutputConfig,
    TriggerOutputConfig,
)
from pose_interp.core import status as st
from pose_interp.core.averaging import DEFAULT_METHOD as DEFAULT_AVERAGE_METHOD
from pose_interp.core.averaging import METHODS as AVERAGE_METHODS
from pose_interp.core.averaging import average_poses
from pose_interp.core.errors import ConfigError, PoseInterpError
from pose_interp.ros import conversions as conv
from pose_interp.ros import service_loop
from pose_interp.ros.parameters import check_runtime_change, declare_parameters
from pose_interp.ros.qos import (
    publisher_profile,
    qos_profile,
    service_profile,
    tf_profile,
    tf_static_profile,
)
from pose_interp.store import DROP_REASONS, SCALAR_PATH_MAX_STAMPS, SourceState

# A backward jump of the node's clock larger than this clears every source (tf2 does the same).
CLOCK_JUMP_BACK_S = 1.0
# Diagnostics levels: a source with no sample for stale_after_s is WARN, for this many times
# that an ERROR.
ERROR_STALE_FACTOR = 10.0
TRIGGER_DROP_QUEUE_FULL = 'queue_full'
TRIGGER_DROP_BEFORE_DATA = 'before_held_samples'
TRIGGER_DROP_TIMEOUT = 'timeout'
TRIGGER_DROP_NO_POSE = 'no_pose'


def _trigger_types() -> dict[str, type]:
    from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2
    from std_msgs.msg import Header
    return {'Header': Header, 'Image': Image, 'CameraInfo': CameraInfo,
            'PointCloud2': PointCloud2, 'Imu': Imu}


def _tf_message_type():
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError as err:
        raise ConfigError('TF sources and TF outputs need tf2_msgs, which is not installed '
                          '(make setup builds a fallback into .venv)') from err
    return TFMessage


def _locked(method):
    """Run ``method`` under the node's lock: the services may run in their own thread."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)
    return wrapper


class _Refused(Exception):
    """A request the node answers with ``success = False`` and this message (not a fault)."""


def _service(label: str):
    """
    Make ``fill(self, request, response)`` a service callback that returns the response.

    It runs under the node's lock. ``_Refused`` becomes a failed response with its message; any
    other exception a failed response (``internal error:``) and a throttled warning, instead of
    escaping into the executor.
    """
    def decorate(fill):
        @functools.wraps(fill)
        def callback(self, request, response):
            with self._lock:
                try:
                    fill(self, request, response)
                except _Refused as refusal:
                    response.success = False
                    response.message = str(refusal)
                except Exception as err:
                    response.success = False
                    response.message = f'internal error: {err!r}'
                    self._throttle.warn(f'{label}:error', f'{label} failed: {err!r}')
                return response
        return callback
    return decorate


class _Throttle:
    """At most one log line per key per period; counts what it held back."""

    def __init__(self, logger, period_s: float) -> None:
        self._logger = logger
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._held: Counter[str] = Counter()

    def warn(self, key: str, text: str) -> None:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._held[key] += 1
            return
        held = self._held.pop(key, 0)
        self._last[key] = now
        suffix = f' ({held} more like this since the last report)' if held else ''
        self._logger.warning(text + suffix)


class _Trigger:
    """A trigger output's pending stamps and drop counts."""

    def __init__(self, config: TriggerOutputConfig, publisher) -> None:
        self.config = config
        self.publisher = publisher
        self.pending: deque[tuple[int, float]] = deque()
        self.drops: Counter[str] = Counter()
        self.received = 0
        self.published = 0


class _RateOutput:
    """A rate output's publishers and its last published stamp."""

    def __init__(self, config: RateOutputConfig, pose_pub, twist_pub) -> None:
        self.config = config
        self.pose_pub = pose_pub
        self.twist_pub = twist_pub
        self.last_t_ns: int | None = None
        self.published = 0
        self.skipped: Counter[str] = Counter()


class PoseInterpNode(Node):
    """
    The node.

    Parameters
    ----------
    node_name : str
        Defaults to ``pose_interp``.
    **kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ``namespace``, ...).

    Raises
    ------
    ConfigError
        When a parameter has a wrong type or value (the message names it).
    """

    def __init__(self, node_name: str = DEFAULT_NODE_NAME, *, own_services: bool = True,
                 **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._lock = threading.RLock()
        self.config: NodeConfig = declare_parameters(self)
        self._throttle = _Throttle(self.get_logger(), self.config.warn_throttle_s)
        self.sources: dict[str, SourceState] = {
            s.name: SourceState(s) for s in self.config.sources}
        self._received_at_last_diag = {name: 0 for name in self.sources}
        self._last_arrival: dict[str, float] = {}
        self._drops_at_last_diag = {name: 0 for name in self.sources}
        self._last_diag_steady = time.monotonic()
        self._tf_pub = None
        self._tf_type = None  # TFMessage, bound with the /tf publisher
        self._tf_routes: dict[tuple[str, str], list[SourceState]] = {}
        self._triggers_by_source: dict[str, list[_Trigger]] = {n: [] for n in self.sources}
        self._subscriptions_keep = []
        self._setup_sources()
        self._outputs = [self._setup_output(o) for o in self.config.outputs]
        self._triggers = [self._setup_trigger(t) for t in self.config.triggers]
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               publisher_profile())
        if self.config.diagnostics_rate_hz > 0.0:
            self.create_timer(1.0 / self.config.diagnostics_rate_hz, self._publish_diagnostics)
        if own_services:
            self.serve_on(self)
        self._jump_handler = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(seconds=-CLOCK_JUMP_BACK_S),
                          on_clock_change=True),
            post_callback=self._on_clock_jump)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f'sources: {", ".join(s.status_text() for s in self.sources.values()) or "(none)"}; '
            f'services {self.get_fully_qualified_name()}/get_pose, get_average, reset')

    def serve_on(self, host: Node) -> None:
        """
        Create the three services on ``host``, named under this node (``<node>/get_pose``...).

        ``main`` puts them on a node of their own, spun in its own thread: that wait set holds
        only the services, which measured faster answers than sharing the executor with every
        subscription and timer. Every callback takes the node's lock.
        """
        prefix = '~' if host is self else self.get_fully_qualified_name()
        profile = service_profile()
        host.create_service(GetPose, f'{prefix}/get_pose', self._on_get_pose,
                            qos_profile=profile)
        host.create_service(GetAverage, f'{prefix}/get_average', self._on_get_average,
                            qos_profile=profile)
        host.create_service(Trigger, f'{prefix}/reset', self._on_reset, qos_profile=profile)

    # ----------------------------------------------------------------------------------------
    # Set-up

    def _setup_sources(self) -> None:
        for source in self.config.sources:
            state = self.sources[source.name]
            if source.type == 'TF':
                key = (conv.strip_frame(source.parent_frame), conv.strip_frame(source.child_frame))
                self._tf_routes.setdefault(key, []).append(state)
                continue
            msg_type, reader = conv.MESSAGE_TYPES[source.type]
            self._subscriptions_keep.append(self.create_subscription(
                msg_type, source.topic, self._make_sample_callback(state, reader),
                qos_profile(source.qos, source.qos_depth)))
        # One subscription per TF topic, as deep as the deepest TF source asks (a bag played
        # fast into a busy node must not lose transforms behind tf2's usual 100).
        tf_depths: dict[str, int] = {}
        for source in self.config.sources:
            if source.type == 'TF':
                for topic in source.topics:
                    tf_depths[topic] = max(tf_depths.get(topic, 0), source.qos_depth)
        if tf_depths:
            tf_type = _tf_message_type()
            for topic, depth in tf_depths.items():
                static = topic.endswith('tf_static')
                profile = tf_static_profile() if static else tf_profile(depth)
                self._subscriptions_keep.append(self.create_subscription(
                    tf_type, topic, self._make_tf_callback(static), profile))

    def _setup_output(self, output: RateOutputConfig) -> _RateOutput:
        pose_topic = output.topic or f'~/{output.name}/pose'
        pose_pub = self.create_publisher(PoseStamped, pose_topic, publisher_profile())
        twist_pub = None
        if output.publish_twist:
            twist_pub = self.create_publisher(
                TwistStamped, output.twist_topic or f'~/{output.name}/twist', publisher_profile())
        if output.publish_tf and self._tf_pub is None:
            self._tf_type = _tf_message_type()
            self._tf_pub = self.create_publisher(self._tf_type, '/tf', tf_profile())
        out = _RateOutput(output, pose_pub, twist_pub)
        self.create_timer(1.0 / output.rate_hz, lambda: self._publish_output(out))
        return out

    def _setup_trigger(self, trigger: TriggerOutputConfig) -> _Trigger:
        msg_type = _trigger_types()[trigger.type]
        pub = self.create_publisher(PoseStamped, trigger.output_topic or f'~/{trigger.name}/pose',
                                    publisher_profile())
        trig = _Trigger(trigger, pub)
        self._triggers_by_source[trigger.source].append(trig)
        self._subscriptions_keep.append(self.create_subscription(
            msg_type, trigger.topic, lambda msg: self._on_trigger(trig, msg),
            qos_profile(trigger.qos, trigger.qos_depth)))
        return trig

    # ----------------------------------------------------------------------------------------
    # Input

    def _make_sample_callback(self, state: SourceState, reader):
        def callback(msg) -> None:
            try:
                t_ns, p, q, frame_id, child = reader(msg)
                with self._lock:
                    self._add_sample(state, t_ns, p, q, frame_id, child)
            except Exception as err:  # a callback never lets an error into the executor
                self._throttle.warn(f'{state.config.name}:error',
                                    f'source {state.config.name!r}: sample refused: {err!r}')
        return callback

    def _make_tf_callback(self, static: bool):
        def callback(msg) -> None:
            try:
                with self._lock:
                    self._on_tf(msg, static)
            except Exception as err:  # a callback never lets an error into the executor
                self._throttle.warn('tf:error', f'TF message refused: {err!r}')
        return callback

    def _on_tf(self, msg, static: bool) -> None:
        for tf in msg.transforms:
            key = (conv.strip_frame(tf.header.frame_id), conv.strip_frame(tf.child_frame_id))
            states = self._tf_routes.get(key)
            if not states:
                continue
            t_ns, p, q, _, _ = conv.read_transform_stamped(tf)
            for state in states:
                if static:
                    result = state.set_static(t_ns, p, q)
                    if not result.accepted:
                        self._report_drop(state, result)
                else:
                    self._add_sample(state, t_ns, p, q, None, None)

    def _add_sample(self, state: SourceState, t_ns: int, p, q, frame_id, child) -> None:
        result = state.add(t_ns, p, q, frame_id, child)
        if not result.accepted:
            self._report_drop(state, result)
            return
        self._last_arrival[state.config.name] = time.monotonic()
        if result.cleared:
            self.get_logger().warning(
                f'source {state.config.name!r}: {result.detail}; cleared the source '
                '(bag loop or simulation reset?)')
        triggers = self._triggers_by_source[state.config.name]
        if result.cleared:
            for trig in triggers:
                self._drop_all_pending(trig, TRIGGER_DROP_BEFORE_DATA)
        for trig in triggers:
            if trig.pending:
                self._serve_trigger(trig)

    def _report_drop(self, state: SourceState, result) -> None:
        name = state.config.name
        self._throttle.warn(f'{name}:{result.reason}',
                            f'source {name!r}: dropped a sample ({result.reason}): '
                            f'{result.detail}')

    @_locked
    def _on_clock_jump(self, jump) -> None:
        try:
            if jump.clock_change is not None and int(jump.clock_change) != 0:
                reason = 'the clock changed type (use_sim_time switched?)'
            else:
                reason = f'the clock jumped back by {-jump.delta.nanoseconds * 1e-9:.3f} s'
            for state in self.sources.values():
                state.clear()
            self.get_logger().warning(f'{reason}: cleared every source')
        except Exception as err:
            self._throttle.warn('jump:error', f'clock jump handling failed: {err!r}')

    # ----------------------------------------------------------------------------------------
    # Services

    def _unknown_source_message(self, name: str) -> str:
        return (f'unknown source {name!r}; configured: '
                f'{", ".join(self.sources) or "(none)"}')

    @_service('get_pose')
    def _on_get_pose(self, request, response) -> None:
        state = self.sources.get(request.source)
        if state is None:
            raise _Refused(self._unknown_source_message(request.source))
        method = request.method or state.config.method
        if method not in METHODS:
            raise _Refused(f'unknown method {request.method!r}; available: '
                           f'{", ".join(METHODS)} (source {state.config.name!r} is '
                           f'configured with {state.config.method!r})')
        n = len(request.stamps)
        if n > self.config.max_stamps:
            raise _Refused(f'{n} stamps requested; at most max_stamps='
                           f'{self.config.max_stamps} per call')
        if n <= SCALAR_PATH_MAX_STAMPS:
            self._fill_few_poses(state, method, request, response)
            return
        t_ns = conv.stamps_to_ns(request.stamps)
        try:
            result = state.query(t_ns, method, request.with_twist)
        except PoseInterpError as err:
            raise _Refused(f'source {state.config.name!r}: {err}') from err
        response.poses = conv.poses_stamped(t_ns, state.parent_frame, result.p, result.q,
                                            stamps=request.stamps)
        response.status = array.array('B', result.status.tobytes())
        if request.with_twist:
            response.twists = conv.twists(result.v, result.w)
        response.success = True
        not_ok = result.status != st.OK
        if np.any(not_ok):
            response.message = self._status_message(state, result.status[not_ok].tolist(), n,
                                                    result.message)

    def _fill_few_poses(self, state: SourceState, method: str, request, response) -> None:
        """get_pose for a few stamps, in plain Python from the stamps to the messages."""
        stamps = request.stamps
        try:
            rows, note = state.pose_rows([conv.stamp_to_ns(s) for s in stamps], method,
                                         request.with_twist)
        except PoseInterpError as err:
            raise _Refused(f'source {state.config.name!r}: {err}') from err
        frame = state.parent_frame
        response.poses = [conv.pose_stamped_row(stamps[i], frame, row[0], row[1])
                          for i, row in enumerate(rows)]
        codes = [row[2] for row in rows]
        response.status = array.array('B', codes)
        if request.with_twist:
            response.twists = [conv.twist(row[3], row[4]) for row in rows]
        response.success = True
        if any(code != st.OK for code in codes):
            response.message = self._status_message(
                state, [code for code in codes if code != st.OK], len(codes), note)

    @staticmethod
    def _status_message(state: SourceState, not_ok: list[int], n: int, note: str) -> str:
        """``'IN_GAP: 2 of 5 stamps; held samples cover ...'`` for the stamps that are not OK."""
        counts = Counter(st.status_name(c) for c in not_ok)
        held = (f'held samples cover t_ns {state.oldest_ns}..{state.newest_ns}'
                if state.newest_ns is not None else 'no samples held')
        message = (', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))
                   + f' of {n} stamps; {held}')
        return f'{message}; {note}' if note else message

    @_service('get_average')
    def _on_get_average(self, request, response) -> None:
        names = list(request.sources)
        if not names:
            raise _Refused('no sources given; configured: '
                           f'{", ".join(self.sources) or "(none)"}')
        for name in names:
            if name not in self.sources:
                raise _Refused(self._unknown_source_message(name))
        method = request.method or DEFAULT_AVERAGE_METHOD
        if method not in AVERAGE_METHODS:
            raise _Refused(f'unknown averaging method {request.method!r}; available: '
                           f'{", ".join(AVERAGE_METHODS)}')
        start_ns = conv.stamp_to_ns(request.start)
        end_ns = conv.stamp_to_ns(request.end)
        if end_ns < start_ns:
            raise _Refused(f'end ({end_ns} ns) is before start ({start_ns} ns)')
        states = [self.sources[n] for n in names]
        frames = {s.parent_frame for s in states}
        if len(frames) > 1:
            raise _Refused('the sources have different parent frames: '
                           + ', '.join(f'{s.config.name}: {s.parent_frame!r}'
                                       for s in states))
        ps, qs, skipped = [], [], []
        if start_ns == end_ns:
            for state in states:
                rows, _ = state.pose_rows([start_ns])
                p, q, code, _, _ = rows[0]
                if code in (st.OK, st.EXTRAPOLATED):
                    ps.append(np.array([p]))
                    qs.append(np.array([q]))
                else:
                    skipped.append(f'{state.config.name}: {st.status_name(code)}')
        else:
            for state in states:
                _, p, q = state.samples_between(start_ns, end_ns)
                if len(p):
                    ps.append(p)
                    qs.append(q)
                else:
                    skipped.append(f'{state.config.name}: no samples in the window')
        if not ps:
            raise _Refused('nothing to average (' + '; '.join(skipped) + ')')
        try:
            avg = average_poses(np.concatenate(ps), np.concatenate(qs), method=method)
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
    def _on_reset(self, request, response) -> None:
        for state in self.sources.values():
            state.clear()
        for trig in self._triggers:
            self._drop_all_pending(trig, TRIGGER_DROP_BEFORE_DATA)
        response.success = True
        response.message = f'cleared {len(self.sources)} source(s)'

    # ----------------------------------------------------------------------------------------
    # Outputs

    @_locked
    def _publish_output(self, out: _RateOutput) -> None:
        try:
            config = out.config
            state = self.sources[config.source]
            newest = state.newest_ns
            if newest is None:
                out.skipped['no_data'] += 1
                return
            t_ns = newest - config.delay_ns
            if out.last_t_ns is not None and t_ns <= out.last_t_ns:
                out.skipped['no_new_sample'] += 1
                return
            rows, _ = state.pose_rows([t_ns], config.method or None,
                                      with_twist=config.publish_twist)
            p, q, code, v, w = rows[0]
            if code not in (st.OK, st.EXTRAPOLATED):
                out.skipped[st.status_name(code)] += 1
                return
            frame = config.frame_id or state.parent_frame
            out.pose_pub.publish(conv.pose_stamped(t_ns, frame, p, q))
            if out.twist_pub is not None:
                out.twist_pub.publish(conv.twist_stamped(t_ns, frame, v, w))
            if config.publish_tf and self._tf_pub is not None:
                child = config.tf_child_frame or state.child_frame or config.name
                tf_msg = self._tf_type()
                tf_msg.transforms = [conv.transform_stamped(t_ns, frame, child, p, q)]
                self._tf_pub.publish(tf_msg)
            out.last_t_ns = t_ns
            out.published += 1
        except Exception as err:
            self._throttle.warn(f'{out.config.name}:error',
                                f'output {out.config.name!r} failed: {err!r}')

    @_locked
    def _on_trigger(self, trig: _Trigger, msg) -> None:
        try:
            header = msg if trig.config.type == 'Header' else msg.header
            t_ns = conv.stamp_to_ns(header.stamp)
            trig.received += 1
            if len(trig.pending) >= trig.config.queue_size:
                trig.pending.popleft()
                trig.drops[TRIGGER_DROP_QUEUE_FULL] += 1
                self._throttle.warn(f'{trig.config.name}:queue',
                                    f'trigger {trig.config.name!r}: queue of '
                                    f'{trig.config.queue_size} full, dropped the oldest')
            trig.pending.append((t_ns, time.monotonic()))
            self._serve_trigger(trig)
        except Exception as err:
            self._throttle.warn(f'{trig.config.name}:error',
                                f'trigger {trig.config.name!r} failed: {err!r}')

    def _drop_all_pending(self, trig: _Trigger, reason: str) -> None:
        if trig.pending:
            trig.drops[reason] += len(trig.pending)
            trig.pending.clear()

    def _serve_trigger(self, trig: _Trigger) -> None:
        state = self.sources[trig.config.source]
        now = time.monotonic()
        keep: deque[tuple[int, float]] = deque()
        for t_ns, arrived in trig.pending:
            oldest = state.oldest_ns
            if state.covers(t_ns):
                rows, _ = state.pose_rows([t_ns], trig.config.method or None)
                p, q, code, _, _ = rows[0]
                if code in (st.OK, st.EXTRAPOLATED):
                    trig.publisher.publish(conv.pose_stamped(t_ns, state.parent_frame, p, q))
                    trig.published += 1
                else:
                    trig.drops[TRIGGER_DROP_NO_POSE] += 1
                    self._throttle.warn(f'{trig.config.name}:nopose',
                                        f'trigger {trig.config.name!r}: no pose at t_ns={t_ns} '
                                        f'({st.status_name(code)}), dropped')
            elif oldest is not None and t_ns < oldest:
                trig.drops[TRIGGER_DROP_BEFORE_DATA] += 1
                self._throttle.warn(f'{trig.config.name}:before',
                                    f'trigger {trig.config.name!r}: t_ns={t_ns} is before the '
                                    f'held samples (from {oldest}), dropped')
            elif now - arrived > trig.config.max_wait_s:
                trig.drops[TRIGGER_DROP_TIMEOUT] += 1
                self._throttle.warn(f'{trig.config.name}:timeout',
                                    f'trigger {trig.config.name!r}: t_ns={t_ns} not covered '
                                    f'after {trig.config.max_wait_s} s, dropped')
            else:
                keep.append((t_ns, arrived))
        trig.pending = keep

    # ----------------------------------------------------------------------------------------
    # Diagnostics

    @_locked
    def _publish_diagnostics(self) -> None:
        try:
            now_steady = time.monotonic()
            elapsed = max(now_steady - self._last_diag_steady, 1e-9)
            self._last_diag_steady = now_steady
            now_ns = self.get_clock().now().nanoseconds
            msg = DiagnosticArray()
            msg.header.stamp = conv.ns_to_stamp(now_ns)
            for name, state in self.sources.items():
                msg.status.append(self._source_status(name, state, elapsed, now_ns))
            for trig in self._triggers:
                # expire what waited too long even when no sample arrives
                if trig.pending:
                    self._serve_trigger(trig)
                msg.status.append(self._trigger_status(trig))
            self._diag_pub.publish(msg)
        except Exception as err:
            self._throttle.warn('diagnostics:error', f'diagnostics failed: {err!r}')

    def _source_status(self, name: str, state: SourceState, elapsed_s: float,
                       now_ns: int) -> DiagnosticStatus:
        received = state.received - self._received_at_last_diag.get(name, 0)
        self._received_at_last_diag[name] = state.received
        rate_hz = received / elapsed_s
        newest = state.newest_ns
        # the stamp's age (node clock) is reported; the level follows the arrivals (steady
        # clock), so that a bag played without use_sim_time is not an error
        age_s = (now_ns - newest) * 1e-9 if newest is not None else float('nan')
        arrival = self._last_arrival.get(name)
        silent_s = time.monotonic() - arrival if arrival is not None else float('inf')
        stale = self.config.stale_after_s
        if state.is_static:
            level, text = DiagnosticStatus.OK, 'static transform'
        elif len(state) == 0:
            level, text = DiagnosticStatus.WARN, 'no samples held'
        elif state.core_error:
            level, text = DiagnosticStatus.ERROR, f'core error: {state.core_error}'
        elif silent_s > ERROR_STALE_FACTOR * stale:
            level, text = DiagnosticStatus.ERROR, f'no sample for {silent_s:.1f} s'
        elif silent_s > stale:
            level, text = DiagnosticStatus.WARN, f'no sample for {silent_s:.1f} s'
        elif received == 0 and elapsed_s > stale:
            level, text = DiagnosticStatus.WARN, 'no sample since the last report'
        else:
            level, text = DiagnosticStatus.OK, 'receiving'
        new_drops = sum(state.drops.values()) - self._drops_at_last_diag.get(name, 0)
        self._drops_at_last_diag[name] = sum(state.drops.values())
        if new_drops and level == DiagnosticStatus.OK:
            level = DiagnosticStatus.WARN
            text = f'{new_drops} sample(s) dropped since the last report'
        values = [
            ('input_rate_hz', f'{rate_hz:.2f}'),
            ('samples_held', str(len(state))),
            ('window_span_s', f'{state.window_span_s():.3f}'),
            ('last_stamp_age_s', f'{age_s:.3f}'),
            ('seconds_since_last_sample', f'{silent_s:.3f}'),
            ('method', state.config.method),
            ('parent_frame', state.parent_frame),
            ('child_frame', state.child_frame),
            ('clears', str(state.clears)),
        ] + [(f'drops_{reason}', str(state.drops.get(reason, 0))) for reason in DROP_REASONS]
        return DiagnosticStatus(
            level=level, name=f'{self.get_name()}: source {name}', message=text,
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values])

    def _trigger_status(self, trig: _Trigger) -> DiagnosticStatus:
        drops = sum(trig.drops.values())
        level = DiagnosticStatus.WARN if drops else DiagnosticStatus.OK
        values = [('received', str(trig.received)), ('published', str(trig.published)),
                  ('pending', str(len(trig.pending)))]
        values += [(f'drops_{k}', str(v)) for k, v in sorted(trig.drops.items())]
        return DiagnosticStatus(
            level=level, name=f'{self.get_name()}: trigger {trig.config.name}',
            message=f'{trig.published} published, {drops} dropped',
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values])

    # ----------------------------------------------------------------------------------------
    # Runtime parameter changes

    @_locked
    def _on_set_parameters(self, params) -> SetParametersResult:
        try:
            changes = []
            for param in params:
                reason, value = check_runtime_change(self.config, param.name, param.value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
                changes.append((param.name, value))
            for name, value in changes:
                self._apply_parameter(name, value)
            return SetParametersResult(successful=True)
        except Exception as err:
            return SetParametersResult(successful=False, reason=f'internal error: {err!r}')

    def _replace_item(self, group: str, new):
        """Put ``new`` in place of its namesake in ``self.config.<group>``; returns ``new``."""
        items = getattr(self.config, group)
        self.config = replace(self.config, **{group: tuple(
            new if item.name == new.name else item for item in items)})
        return new

    def _apply_parameter(self, name: str, value: Any) -> None:
        """Put a checked value (``check_runtime_change``'s) into the running configuration."""
        if name == 'use_sim_time':
            return
        prefix, _, field_name = name.rpartition('.')
        if not prefix:
            self.config = replace(self.config, **{name: value})
            self._throttle.period_s = self.config.warn_throttle_s
        elif prefix in self.sources:
            state = self.sources[prefix]
            state.config = self._replace_item(
                'sources', replace(state.config, **{field_name: value}).validate())
            state.rebuild()
        else:
            for group, live in (('outputs', self._outputs), ('triggers', self._triggers)):
                for item in live:
                    if item.config.name == prefix:
                        item.config = self._replace_item(
                            group, replace(item.config, **{field_name: value}))
        self.get_logger().info(f'parameter {name} set to {value!r}')


def _spin_services(spinner) -> None:
    try:
        spinner.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():  # see main: a stop racing the wait set is not a crash
            raise


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM; exit code 1 with one line for a bad configuration."""
    rclpy.init(args=args)
    node = service_node = service_spinner = thread = None
    code = 0
    try:
        node = PoseInterpNode(own_services=False)
        # not subject to the command line's remappings (a __node:= rename would give both
        # nodes one name); the services are named under the main node anyway
        service_node = rclpy.create_node(f'{node.get_name()}_services',
                                         namespace=node.get_namespace(),
                                         use_global_arguments=False,
                                         start_parameter_services=False)
        node.serve_on(service_node)
        if service_loop.available():
            # measured ~0.1 ms a call less than an executor (see pose_interp/ros/service_loop.py)
            service_spinner = service_loop.ServiceLoop(
                service_node, on_error=lambda name, err: node.get_logger().error(
                    f'{name}: {err!r}'))
        else:  # pragma: no cover - an rclpy without the wait-set binding
            service_spinner = SingleThreadedExecutor()
            service_spinner.add_node(service_node)
        thread = threading.Thread(target=_spin_services, args=(service_spinner,),
                                  name='pose_interp_services', daemon=True)
        # Everything made so far (imported modules, the node) lives as long as the process:
        # frozen, the collector's full passes skip it. Without this, full passes over the ~60k
        # start-up objects took up to 140 ms (measured), inside whichever service call
        # triggered them.
        gc.freeze()
        thread.start()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as err:
        print(f'pose_interp_node: configuration error: {err}', file=sys.stderr)
        code = 1
    except Exception:
        # A signal can shut the context down while the executor builds its wait set (rclpy
        # 7.1.6 then raises RCLError): that is a normal stop, not a crash.
        if rclpy.ok():
            raise
    finally:
        # stop and join the service thread before the shutdown (an occasional abort otherwise)
        if service_spinner is not None:
            service_spinner.shutdown(timeout_sec=1.0)
        if thread is not None:
            thread.join(timeout=1.0)
        if service_node is not None:
            service_node.destroy_node()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
