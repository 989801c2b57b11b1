"""
The sources' inputs: pose topics, ``/tf`` and ``/tf_static`` routed by frame pair, clock jumps.

Each message is read into plain numbers (:mod:`pose_interp.ros.conversions`) and handed to the
store, which keeps or drops the sample; a drop is counted there and logged here (throttled). A
backward jump of the node's clock clears every source, as tf2 clears its buffer.
"""

from __future__ import annotations

from typing import Callable

from rclpy.clock import ClockChange, JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks

from pose_interp.ros import conversions as conv
from pose_interp.ros.accounting import LostCounter
from pose_interp.ros.callbacks import guarded
from pose_interp.ros.qos import qos_profile, tf_profile, tf_static_profile
from pose_interp.store import AddResult, SourceState, SourceStore

# A backward jump of the node's clock larger than this clears every source (tf2 does the same).
CLOCK_JUMP_BACK_S = 1.0


def clock_jump_text(clock_change, delta_ns: int) -> str:
    """
    Why the sources are cleared, from a jump's ``clock_change`` and its size.

    ``ROS_TIME_NO_CHANGE`` (1) and ``SYSTEM_TIME_NO_CHANGE`` (4) are plain jumps;
    ``ROS_TIME_ACTIVATED`` (2) and ``ROS_TIME_DEACTIVATED`` (3) switch the clock's source.
    """
    size = f'{delta_ns * 1e-9:+.3f} s'
    if clock_change is not None and int(clock_change) in (
            int(ClockChange.ROS_TIME_ACTIVATED), int(ClockChange.ROS_TIME_DEACTIVATED)):
        return f'the clock changed type ({ClockChange(int(clock_change)).name}, jump {size})'
    return f'the clock jumped back ({size})'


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
        self._tf_routes: dict[tuple[str, str], list[SourceState]] = {}
        self._subscriptions = []
        #: per source, the samples that never reached a callback (see ros/accounting.py)
        self.lost: dict[str, LostCounter] = {name: LostCounter() for name in store}
        self._tf_lost: dict[str, list[LostCounter]] = {}
        tf_depths: dict[str, int] = {}
        for source in node.config.sources:
            state = store[source.name]
            if source.type == 'TF':
                key = (conv.strip_frame(source.parent_frame), conv.strip_frame(source.child_frame))
                self._tf_routes.setdefault(key, []).append(state)
                for topic in source.topics:
                    tf_depths[topic] = max(tf_depths.get(topic, 0), source.qos_depth)
                    self._tf_lost.setdefault(topic, []).append(self.lost[source.name])
                continue
            msg_type, reader = conv.MESSAGE_TYPES[source.type]
            self._subscriptions.append(node.create_subscription(
                msg_type, source.topic, self._sample_callback(state, reader),
                qos_profile(source.qos, source.qos_depth),
                event_callbacks=self._lost_events([self.lost[source.name]])))
        # One subscription per TF topic, as deep as the deepest TF source asks (a bag played
        # fast into a busy node must not lose transforms behind tf2's usual 100).
        if tf_depths:
            tf_type = conv.tf_message_type()
            for topic, depth in tf_depths.items():
                static = topic.endswith('tf_static')
                profile = tf_static_profile() if static else tf_profile(depth)
                counters = self._tf_lost.get(topic, [])
                self._subscriptions.append(node.create_subscription(
                    tf_type, topic, guarded(node, 'tf:error', 'TF message refused',
                                            lambda msg, info, s=static, c=counters:
                                            self._on_tf(msg, s, info, c)),
                    profile, event_callbacks=self._lost_events(counters)))
        self._jump_handler = node.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(seconds=-CLOCK_JUMP_BACK_S),
                          on_clock_change=True),
            post_callback=guarded(node, 'jump:error', 'clock jump handling failed',
                                  self._on_clock_jump))

    def _lost_events(self, counters: list[LostCounter]) -> SubscriptionEventCallbacks:
        def on_lost(event) -> None:
            with self._node.lock:
                for counter in counters:
                    counter.on_lost_event(event.total_count_change)
        return SubscriptionEventCallbacks(message_lost=guarded(
            self._node, 'lost:error', 'message-lost event failed', on_lost, locked=False))

    def reset_accounting(self) -> None:
        """A fresh start of the lost-sample counting (call under the lock, on reset)."""
        for counter in self.lost.values():
            counter.reset()

    def _count_lost(self, name: str, counter: LostCounter, info, t_ns: int) -> None:
        found = counter.on_message(info, t_ns)
        if found:
            self._node.throttle.warn(
                f'{name}:lost', f'source {name!r}: {counter.lost} sample(s) lost before the '
                f'callback so far ({counter.method}); the node or the network cannot keep up')

    def _sample_callback(self, state: SourceState, reader):
        name = state.config.name
        counter = self.lost[name]

        def read_and_add(msg, info) -> None:
            t_ns, p, q, frame_id, child = reader(msg)  # outside the lock: no shared state
            with self._node.lock:
                self._count_lost(name, counter, info, t_ns)
                self._add(state, t_ns, p, q, frame_id, child)
        return guarded(self._node, f'{name}:error', f'source {name!r}: sample refused',
                       read_and_add, locked=False)

    def _on_tf(self, msg, static: bool, info=None, counters=()) -> None:
        if not static and counters and msg.transforms:
            t_ns = conv.stamp_to_ns(msg.transforms[0].header.stamp)
            for counter in counters:
                counter.on_message(info, t_ns)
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
                    self._add(state, t_ns, p, q, None, None)

    def _add(self, state: SourceState, t_ns: int, p, q, frame_id, child) -> None:
        name = state.config.name
        result = self._store.add(name, t_ns, p, q, frame_id, child,
                                 self._node.get_clock().now().nanoseconds)
        if not result.accepted:
            if not result.held:
                self._report_drop(state, result)
            return
        if result.cleared:
            self._node.get_logger().warning(
                f'source {name!r}: {result.detail}; cleared the source '
                '(bag loop or simulation reset?)')
        if self._on_sample is not None:
            self._on_sample(name, result.cleared)

    def _report_drop(self, state: SourceState, result: AddResult) -> None:
        name = state.config.name
        self._node.throttle.warn(f'{name}:{result.reason}',
                                 f'source {name!r}: dropped a sample ({result.reason}): '
                                 f'{result.detail}')

    def _on_clock_jump(self, jump) -> None:
        reason = clock_jump_text(jump.clock_change, jump.delta.nanoseconds)
        self._store.clear()
        self._node.get_logger().warning(f'{reason}: cleared every source')
