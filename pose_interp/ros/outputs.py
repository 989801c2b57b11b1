"""
Rate outputs: a source's pose published at a fixed rate, ``delay_s`` behind its newest sample.

Each output publishes a ``PoseStamped`` and, when configured, a ``TwistStamped``, a
``PoseWithCovarianceStamped`` (``publish_covariance``) and the transform on ``/tf``. A tick that
has nothing new to publish is skipped and counted by reason.
"""

from __future__ import annotations

from collections import Counter

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped

from pose_interp.config import RateOutputConfig
from pose_interp.core import status as st
from pose_interp.ros import conversions as conv
from pose_interp.ros.callbacks import guarded
from pose_interp.ros.qos import publisher_profile, tf_profile
from pose_interp.store import SourceStore


def covariance_topic(pose_topic: str) -> str:
    """The default ``PoseWithCovarianceStamped`` topic beside a pose topic."""
    return f'{pose_topic.rstrip("/")}/with_covariance'


class RateOutput:
    """A rate output's publishers and its last published stamp."""

    def __init__(self, config: RateOutputConfig, pose_pub, twist_pub, cov_pub=None) -> None:
        self.config = config
        self.pose_pub = pose_pub
        self.twist_pub = twist_pub
        self.cov_pub = cov_pub
        self.last_t_ns: int | None = None
        self.clears_seen = 0  # the source's clears when last published
        self.published = 0
        self.skipped: Counter[str] = Counter()


class RateOutputs:
    """
    The node's rate outputs (``node.config.outputs``): publishers and one timer each.

    Parameters
    ----------
    store : SourceStore
        The sources the outputs ask for poses.
    node : PoseInterpNode
        Creates the publishers and timers; gives the lock and the throttle.
    """

    def __init__(self, store: SourceStore, node) -> None:
        self._store = store
        self._node = node
        self._tf_pub = None
        self._tf_type = None  # TFMessage, bound with the /tf publisher
        self.items: list[RateOutput] = [self._add(o) for o in node.config.outputs]

    def reset(self) -> None:
        """A fresh start (reset, or a source cleared): the next tick publishes whatever is new."""
        for out in self.items:
            out.last_t_ns = None

    def _add(self, config: RateOutputConfig) -> RateOutput:
        node = self._node
        pose_topic = config.topic or f'~/{config.name}/pose'
        pose_pub = node.create_publisher(PoseStamped, pose_topic, publisher_profile())
        twist_pub = None
        if config.publish_twist:
            twist_pub = node.create_publisher(
                TwistStamped, config.twist_topic or f'~/{config.name}/twist', publisher_profile())
        if config.publish_tf and self._tf_pub is None:
            self._tf_type = conv.tf_message_type()
            self._tf_pub = node.create_publisher(self._tf_type, '/tf', tf_profile())
        cov_pub = None
        if config.publish_covariance:
            cov_pub = node.create_publisher(
                PoseWithCovarianceStamped, config.covariance_topic or covariance_topic(pose_topic),
                publisher_profile())
        out = RateOutput(config, pose_pub, twist_pub, cov_pub)
        node.create_timer(1.0 / config.rate_hz, guarded(
            node, f'{config.name}:error', f'output {config.name!r} failed',
            lambda: self._publish(out)))
        return out

    def _publish(self, out: RateOutput) -> None:
        config = out.config
        state = self._store[config.source]
        newest = state.newest_ns
        if newest is None:
            out.skipped['no_data'] += 1
            return
        t_ns = newest - config.delay_ns
        if out.last_t_ns is not None and state.clears != out.clears_seen:
            out.last_t_ns = None  # the source restarted (bag loop, clock jump): start over
        out.clears_seen = state.clears
        if out.last_t_ns is not None and t_ns <= out.last_t_ns:
            out.skipped['no_new_sample'] += 1
            return
        extra = {'with_covariance': True} if config.publish_covariance else {}
        result = self._store.query(config.source, [t_ns], config.method or None,
                                   with_twist=config.publish_twist, **extra)
        p, q, code, v, w = result.rows()[0]
        if code not in (st.OK, st.EXTRAPOLATED):
            out.skipped[st.status_name(code)] += 1
            return
        frame = config.frame_id or state.parent_frame
        out.pose_pub.publish(conv.pose_stamped(t_ns, frame, p, q))
        if out.twist_pub is not None:
            out.twist_pub.publish(conv.twist_stamped(t_ns, frame, v, w))
        if out.cov_pub is not None:
            out.cov_pub.publish(conv.pose_with_covariance_stamped(
                t_ns, frame, p, q, conv.covariance_field(result.cov[0])))
        if config.publish_tf and self._tf_pub is not None:
            child = config.tf_child_frame or state.child_frame or config.name
            tf_msg = self._tf_type()
            tf_msg.transforms = [conv.transform_stamped(t_ns, frame, child, p, q)]
            self._tf_pub.publish(tf_msg)
        out.last_t_ns = t_ns
        out.published += 1
