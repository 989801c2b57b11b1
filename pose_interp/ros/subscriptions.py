"""
The sources' inputs: pose topics, ``/tf`` and ``/tf_static`` into the TF tree, clock jumps.

Each message is read into plain numbers (:mod:`pose_interp.ros.conversions`) and handed to the
store, which keeps or drops the sample; a drop is counted there and logged here (throttled). A
backward jump of the node's clock clears every source, as tf2 clears its buffer.
"""

from __future__ import annotations

from typing import Callable

from rclpy.clock import JumpThreshold
from rclpy.duration import Duration

from pose_interp.config import VIEW_SOURCE_TYPES
from pose_interp.core.errors import FrameError
from pose_interp.ros import conversions as conv
from pose_interp.ros.callbacks import guarded
from pose_interp.ros.qos import qos_profile, tf_profile, tf_static_profile
from pose_interp.store import AddResult, SourceState, SourceStore

# A backward jump of the node's clock larger than this clears every source (tf2 does the same).
CLOCK_JUMP_BACK_S = 1.0


class SampleSubscriptions:
    """
    Subscribe every configured source and feed its samples to the store.

    Parameters
    ----------
    store : SourceStore
        Where the samples go.
    node : PoseInterpNode
        Creates the subscriptions; gives the lock, the throttle and the clock.
    on_sample : callable, optional
        Called under the lock as ``on_sample(source_name, cleared)`` after each kept sample
        (``cleared``: the sample jumped back and restarted the source); the triggers wait on it.
    """

    def __init__(self, store: SourceStore, node,
                 on_sample: Callable[[str, bool], None] | None = None) -> None:
        self._store = store
        self._node = node
        self._on_sample = on_sample
        self._frames = store.frames
        self._subscriptions = []
        # TF and chain sources: the topics of the one TF tree, each as deep as its deepest user
        tf_depths = store.frames.tf_topics
        for source in node.config.sources:
            if source.type in VIEW_SOURCE_TYPES:
                continue
            state = store[source.name]
            msg_type, reader = conv.MESSAGE_TYPES[source.type]
            self._subscriptions.append(node.create_subscription(
                msg_type, source.topic, self._sample_callback(state, reader),
                qos_profile(source.qos, source.qos_depth)))
        # One subscription per TF topic, as deep as the deepest TF or chain source asks (a bag
        # played fast into a busy node must not lose transforms behind tf2's usual 100).
        if tf_depths:
            tf_type = conv.tf_message_type()
            for topic, depth in tf_depths.items():
                static = topic.endswith('tf_static')
                profile = tf_static_profile() if static else tf_profile(depth)
                self._subscriptions.append(node.create_subscription(
                    tf_type, topic, guarded(node, 'tf:error', 'TF message refused',
                                            lambda msg, s=static: self._on_tf(msg, s)),
                    profile))
        self._jump_handler = node.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(seconds=-CLOCK_JUMP_BACK_S),
                          on_clock_change=True),
            post_callback=guarded(node, 'jump:error', 'clock jump handling failed',
                                  self._on_clock_jump))

    def _sample_callback(self, state: SourceState, reader):
        def read_and_add(msg) -> None:
            t_ns, p, q, frame_id, child = reader(msg)  # outside the lock: no shared state
            with self._node.lock:
                self._add(state, t_ns, p, q, frame_id, child)
        name = state.config.name
        return guarded(self._node, f'{name}:error', f'source {name!r}: sample refused',
                       read_and_add, locked=False)

    def _on_tf(self, msg, static: bool) -> None:
        for tf in msg.transforms:
            t_ns, p, q, _, _ = conv.read_transform_stamped(tf)
            try:
                edge, result, views = self._frames.add_tf(tf.header.frame_id, tf.child_frame_id,
                                                          t_ns, p, q, static)
            except FrameError as err:  # an empty frame name: this transform only
                self._node.throttle.warn('tf:frame', f'TF transform refused: {err}')
                continue
            if not result.accepted:
                what = edge.name if edge is not None else (
                    f'{tf.header.frame_id} -> {tf.child_frame_id}')
                self._node.throttle.warn(f'tf:{what}:{result.reason}',
                                         f'TF edge {what}: dropped a transform '
                                         f'({result.reason}): {result.detail}')
                continue
            if result.cleared:
                self._node.get_logger().warning(
                    f'TF edge {edge.name}: {result.detail}; cleared the edge '
                    '(bag loop or simulation reset?)')
            if self._on_sample is not None:
                for name in views:
                    self._on_sample(name, result.cleared)

    def _add(self, state: SourceState, t_ns: int, p, q, frame_id, child) -> None:
        name = state.config.name
        result = self._store.add(name, t_ns, p, q, frame_id, child)
        if not result.accepted:
            self._report_drop(state, result)
            return
        if result.cleared:
            self._node.get_logger().warning(
                f'source {name!r}: {result.detail}; cleared the source '
                '(bag loop or simulation reset?)')
        if self._on_sample is not None:
            self._on_sample(name, result.cleared)
            for view in self._frames.views_using_source(name):
                self._on_sample(view, result.cleared)

    def _report_drop(self, state: SourceState, result: AddResult) -> None:
        name = state.config.name
        self._node.throttle.warn(f'{name}:{result.reason}',
                                 f'source {name!r}: dropped a sample ({result.reason}): '
                                 f'{result.detail}')

    def _on_clock_jump(self, jump) -> None:
        if jump.clock_change is not None and int(jump.clock_change) != 0:
            reason = 'the clock changed type (use_sim_time switched?)'
        else:
            reason = f'the clock jumped back by {-jump.delta.nanoseconds * 1e-9:.3f} s'
        self._store.clear()
        self._node.get_logger().warning(f'{reason}: cleared every source')
