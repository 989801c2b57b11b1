"""
Trigger outputs: a pose at the stamp of every message on a topic (camera images, IMU, ...).

A trigger's stamp is served as soon as its source covers it (a ``PoseStamped``, and with
``publish_covariance`` also a ``PoseWithCovarianceStamped``); until then it waits in a bounded
queue, at most ``max_wait_s``. Whatever cannot be served is dropped and counted by reason
(``/diagnostics`` reports the counts).
"""

from __future__ import annotations

from collections import Counter, deque
import time

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped

from pose_interp.config import TriggerOutputConfig
from pose_interp.core import status as st
from pose_interp.ros import conversions as conv
from pose_interp.ros.callbacks import guarded
from pose_interp.ros.outputs import covariance_topic
from pose_interp.ros.qos import publisher_profile, qos_profile
from pose_interp.store import SourceStore

TRIGGER_DROP_QUEUE_FULL = 'queue_full'
TRIGGER_DROP_BEFORE_DATA = 'before_held_samples'
TRIGGER_DROP_TIMEOUT = 'timeout'
TRIGGER_DROP_NO_POSE = 'no_pose'


def _trigger_types() -> dict[str, type]:
    from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2
    from std_msgs.msg import Header
    return {'Header': Header, 'Image': Image, 'CameraInfo': CameraInfo,
            'PointCloud2': PointCloud2, 'Imu': Imu}


class Trigger:
    """A trigger output's pending stamps and drop counts."""

    def __init__(self, config: TriggerOutputConfig, publisher, cov_publisher=None) -> None:
        self.config = config
        self.publisher = publisher
        self.cov_publisher = cov_publisher
        self.pending: deque[tuple[int, float]] = deque()
        self.drops: Counter[str] = Counter()
        self.received = 0
        self.published = 0


class Triggers:
    """
    The node's trigger outputs (``node.config.triggers``): subscriptions, queues, publishers.

    Parameters
    ----------
    store : SourceStore
        The sources the triggers ask for poses.
    node : PoseInterpNode
        Creates the subscriptions and publishers; gives the lock and the throttle.
    """

    def __init__(self, store: SourceStore, node) -> None:
        self._store = store
        self._node = node
        self._by_source: dict[str, list[Trigger]] = {name: [] for name in store}
        self._subscriptions = []
        self.items: list[Trigger] = [self._add(t) for t in node.config.triggers]

    def _add(self, config: TriggerOutputConfig) -> Trigger:
        node = self._node
        msg_type = _trigger_types()[config.type]
        pose_topic = config.output_topic or f'~/{config.name}/pose'
        pub = node.create_publisher(PoseStamped, pose_topic, publisher_profile())
        cov_pub = None
        if config.publish_covariance:
            cov_pub = node.create_publisher(
                PoseWithCovarianceStamped, config.covariance_topic or covariance_topic(pose_topic),
                publisher_profile())
        trig = Trigger(config, pub, cov_pub)
        self._by_source[config.source].append(trig)
        self._subscriptions.append(node.create_subscription(
            msg_type, config.topic,
            guarded(node, f'{config.name}:error', f'trigger {config.name!r} failed',
                    lambda msg: self._on_message(trig, msg)),
            qos_profile(config.qos, config.qos_depth)))
        return trig

    def _on_message(self, trig: Trigger, msg) -> None:
        header = msg if trig.config.type == 'Header' else msg.header
        t_ns = conv.stamp_to_ns(header.stamp)
        trig.received += 1
        if len(trig.pending) >= trig.config.queue_size:
            trig.pending.popleft()
            trig.drops[TRIGGER_DROP_QUEUE_FULL] += 1
            self._node.throttle.warn(f'{trig.config.name}:queue',
                                     f'trigger {trig.config.name!r}: queue of '
                                     f'{trig.config.queue_size} full, dropped the oldest')
        trig.pending.append((t_ns, time.monotonic()))
        self._serve(trig)

    def source_updated(self, name: str, cleared: bool) -> None:
        """A sample of source ``name`` was kept (``cleared``: after a backward jump)."""
        triggers = self._by_source[name]
        if cleared:
            for trig in triggers:
                _drop_all_pending(trig, TRIGGER_DROP_BEFORE_DATA)
        for trig in triggers:
            if trig.pending:
                self._serve(trig)

    def serve_pending(self) -> None:
        """Serve or expire every waiting stamp (expiry needs no new sample)."""
        for trig in self.items:
            if trig.pending:
                self._serve(trig)

    def drop_pending(self) -> None:
        """Drop every waiting stamp (the sources were reset): counted as before the samples."""
        for trig in self.items:
            _drop_all_pending(trig, TRIGGER_DROP_BEFORE_DATA)

    def _serve(self, trig: Trigger) -> None:
        name = trig.config.source
        state = self._store[name]
        warn = self._node.throttle.warn
        now = time.monotonic()
        keep: deque[tuple[int, float]] = deque()
        for t_ns, arrived in trig.pending:
            oldest = state.oldest_ns
            if state.covers(t_ns):
                extra = {'with_covariance': True} if trig.cov_publisher is not None else {}
                result = self._store.query(name, [t_ns], trig.config.method or None, **extra)
                p, q, code, _, _ = result.rows()[0]
                if code in (st.OK, st.EXTRAPOLATED):
                    trig.publisher.publish(conv.pose_stamped(t_ns, state.parent_frame, p, q))
                    if trig.cov_publisher is not None:
                        trig.cov_publisher.publish(conv.pose_with_covariance_stamped(
                            t_ns, state.parent_frame, p, q, conv.covariance_field(result.cov[0])))
                    trig.published += 1
                else:
                    trig.drops[TRIGGER_DROP_NO_POSE] += 1
                    warn(f'{trig.config.name}:nopose',
                         f'trigger {trig.config.name!r}: no pose at t_ns={t_ns} '
                         f'({st.status_name(code)}), dropped')
            elif oldest is not None and t_ns < oldest:
                trig.drops[TRIGGER_DROP_BEFORE_DATA] += 1
                warn(f'{trig.config.name}:before',
                     f'trigger {trig.config.name!r}: t_ns={t_ns} is before the '
                     f'held samples (from {oldest}), dropped')
            elif now - arrived > trig.config.max_wait_s:
                trig.drops[TRIGGER_DROP_TIMEOUT] += 1
                warn(f'{trig.config.name}:timeout',
                     f'trigger {trig.config.name!r}: t_ns={t_ns} not covered '
                     f'after {trig.config.max_wait_s} s, dropped')
            else:
                keep.append((t_ns, arrived))
        trig.pending = keep


def _drop_all_pending(trig: Trigger, reason: str) -> None:
    if trig.pending:
        trig.drops[reason] += len(trig.pending)
        trig.pending.clear()
