"""
The sources' inputs: pose topics, ``/tf`` and ``/tf_static`` into the TF tree, clock jumps.

Each message is read into plain numbers (:mod:`pose_interp.ros.conversions`) and handed to the
store, which keeps or drops the sample; a drop is counted there and logged here (throttled). A
backward jump of the node's clock clears every source, as tf2 clears its buffer.
"""

from __future__ import annotations

from collections import deque
import math
import time
from typing import Callable

from rclpy.clock import Clock, ClockChange, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks

from pose_interp.config import VIEW_SOURCE_TYPES
from pose_interp.core.errors import FrameError
from pose_interp.ros import conversions as conv
from pose_interp.ros.accounting import LostCounter
from pose_interp.ros.callbacks import guarded
from pose_interp.ros.cdr import RAW_MESSAGE_TYPES, MalformedMessageError, TfMessageReader
from pose_interp.ros.qos import qos_profile, tf_profile, tf_static_profile
from pose_interp.store import AddResult, SourceState, SourceStore
from pose_interp.time_policy import SETTLE_AFTER_S

# A backward jump of the node's clock larger than this clears every source (tf2 does the same).
CLOCK_JUMP_BACK_S = 1.0
# How often the sources' held-back samples are looked at (steady clock: a node on use_sim_time
# has no clock once the player stops, which is when a stream's last samples wait).
SETTLE_CHECK_S = SETTLE_AFTER_S / 4
# A reading of the node's clock serves the ahead-of-clock check of the samples of this long
# (steady s): reading it costs 4 us a sample. Its only use is as a lower bound (a sample that
# looks ahead of it is checked again against a fresh reading), which it stays unless the clock
# steps back: a step of more than CLOCK_JUMP_BACK_S clears the sources and the reading; a
# smaller one within those 5 ms lets through a sample that far beyond max_ahead_s at most.
CLOCK_REUSE_S = 0.005
# A step of a /tf message, taken under one hold of the node's lock: at most TF_STEP transforms
# and about TF_STEP_S of work (checked after each TF_CHUNK transforms): a transform of a known
# edge, or one the budgets drop, costs a few us, a new frame tens. Between two steps the
# others take the lock and the GIL: the samples' loop waits TF_PAUSE_S on its wait set (the
# pose topics taken meanwhile), or the thread sleeps that long. A service thread that asks for
# the GIL during a step gets it at the step's end, not after the interpreter's 5 ms switch
# interval.
TF_STEP = 256
TF_CHUNK = 16
TF_STEP_S = 0.0005
TF_PAUSE_S = 0.0005
# A message that adds this many new frames or more is reported (a warning, throttled).
TF_STORM_FRAMES = 100
# How often stale TF edges are looked for (steady s); each look forgets a bounded step of them.
TF_FORGET_CHECK_S = 1.0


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


class _TfJob:
    """A TF message being taken: its reader, its batch (budget), and how it arrived."""

    __slots__ = ('reader', 'static', 'info', 'counter', 'batch', 'first', 'steps', 'work_s',
                 'longest_s')

    def __init__(self, reader: TfMessageReader, static: bool, info, counter, batch) -> None:
        self.reader = reader
        self.static = static
        self.info = info
        self.counter = counter
        self.batch = batch
        self.first = True
        self.steps = 0
        self.work_s = 0.0  # the steps' time under the lock
        self.longest_s = 0.0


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
                 on_sample: Callable[[str, bool], None] | None = None, *,
                 subscribe: bool = True) -> None:
        self._store = store
        self._node = node
        self._on_sample = on_sample
        self._frames = store.frames
        self._subscriptions = []
        #: the TF subscriptions (the samples' loop leaves them be while a message is taken)
        self.tf_subscriptions = []
        #: the TF messages being taken, oldest first, when ``defer_tf``
        self._tf_jobs: deque[_TfJob] = deque()
        #: set by the samples' loop, which runs the steps of a TF message between its takes
        self.defer_tf = False
        self._clock_read_ns = 0
        self._clock_read_at = -math.inf
        #: the messages lost on each dynamic TF topic (see ros/accounting.py)
        self.tf_lost: dict[str, LostCounter] = {
            topic: LostCounter() for topic in store.frames.tf_topics
            if not topic.endswith('tf_static')}
        #: per source, the samples that never reached a callback; a TF or chain source shows
        #: its first dynamic TF topic's
        self.lost: dict[str, LostCounter] = {}
        for source in node.config.sources:
            if source.type in VIEW_SOURCE_TYPES:
                topics = source.topics if source.type == 'TF' else ('/tf',)
                counter = next((self.tf_lost[t] for t in topics if t in self.tf_lost), None)
                if counter is not None:
                    self.lost[source.name] = counter
                continue
            self.lost[source.name] = LostCounter()
        if subscribe:
            self.subscribe_on(node)
        self._settle_timer = node.create_timer(
            SETTLE_CHECK_S, guarded(node, 'settle:error', 'settling held samples failed',
                                    self._settle_quiet),
            clock=Clock(clock_type=ClockType.STEADY_TIME))
        if store.frames is not None and store.frames.tf_topics:
            self._forget_timer = node.create_timer(
                TF_FORGET_CHECK_S, guarded(node, 'tf:forget:error', 'forgetting stale TF edges '
                                           'failed', self._forget_stale),
                clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._jump_handler = node.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(seconds=-CLOCK_JUMP_BACK_S),
                          on_clock_change=True),
            post_callback=guarded(node, 'jump:error', 'clock jump handling failed',
                                  self._on_clock_jump))

    def subscribe_on(self, host) -> None:
        """
        Create the sources' subscriptions on ``host``, once.

        ``host`` is this node or the node of :class:`~pose_interp.ros.sample_loop.SampleThread`.
        Topics are resolved by this node, so its remappings and namespace hold on any host.
        """
        node = self._node
        resolve = (lambda topic: topic) if host is node else node.resolve_topic_name
        for source in node.config.sources:
            if source.type in VIEW_SOURCE_TYPES:
                continue
            state = self._store[source.name]
            counter = self.lost[source.name]
            # taken as bytes and read by ros/cdr.py: rclpy's own conversion to message objects
            # cost about as much as everything else the node does with a sample
            msg_type, reader = RAW_MESSAGE_TYPES[source.type]
            self._subscriptions.append(host.create_subscription(
                msg_type, resolve(source.topic), self._sample_callback(state, reader, counter),
                qos_profile(source.qos, source.qos_depth),
                event_callbacks=self._lost_events(counter), raw=True))
        # One subscription per TF topic, as deep as the deepest TF or chain source asks (a bag
        # played fast into a busy node must not lose transforms behind tf2's usual 100).
        tf_depths = self._store.frames.tf_topics
        if tf_depths:
            tf_type = conv.tf_message_type()
            for topic, depth in tf_depths.items():
                static = topic.endswith('tf_static')
                profile = tf_static_profile() if static else tf_profile(depth)
                counter = self.tf_lost.get(topic)
                self.tf_subscriptions.append(host.create_subscription(
                    tf_type, resolve(topic), guarded(node, 'tf:error', 'TF message refused',
                                                     lambda msg, info, s=static, c=counter:
                                                     self._on_tf(msg, s, info, c),
                                                     locked=False),
                    profile, event_callbacks=self._lost_events(counter), raw=True))
                self._subscriptions.append(self.tf_subscriptions[-1])

    def _lost_events(self, counter: LostCounter | None) -> SubscriptionEventCallbacks:
        if counter is None:
            return SubscriptionEventCallbacks()

        def on_lost(event) -> None:
            with self._node.lock:
                counter.on_lost_event(event.total_count_change)
        return SubscriptionEventCallbacks(message_lost=guarded(
            self._node, 'lost:error', 'message-lost event failed', on_lost, locked=False))

    def reset_accounting(self) -> None:
        """A fresh start of the lost-sample counting (call under the lock, on reset)."""
        for counter in [*self.lost.values(), *self.tf_lost.values()]:
            counter.reset()

    def _count_lost(self, name: str, counter: LostCounter, info, t_ns: int) -> None:
        if counter.on_message(info, t_ns):
            self._node.throttle.warn(
                f'{name}:lost', f'{name}: {counter.lost} sample(s) lost before the callback so '
                f'far ({counter.method}); the node or the network cannot keep up')

    def _sample_callback(self, state: SourceState, reader, counter: LostCounter):
        name = state.config.name
        what = f'source {name!r}'

        def read_and_add(msg, info) -> None:
            # outside the lock: no shared state; cov: 36 floats or None (PoseStamped, TF)
            try:
                t_ns, p, q, frame_id, child, cov = reader(msg)
            except MalformedMessageError as err:
                self._count_malformed(what, counter, info, err)
                return
            with self._node.lock:
                self._count_lost(what, counter, info, t_ns)
                self._add(state, t_ns, p, q, frame_id, child, cov)
        return guarded(self._node, f'{name}:error', f'{what}: sample refused',
                       read_and_add, locked=False)

    def _count_malformed(self, what: str, counter: LostCounter | None, info, err) -> None:
        """A message that arrived unreadable: counted ``malformed`` (its number noted)."""
        with self._node.lock:
            if counter is not None:
                counter.on_malformed(info)
            self._node.throttle.warn(f'{what}:malformed', f'{what}: dropped a malformed '
                                     f'message ({err})')

    def _on_tf(self, msg, static: bool, info=None, counter: LostCounter | None = None) -> None:
        # checked whole first (a malformed message is taken not at all), then taken in steps
        # that let go of the lock and the GIL between them: a message of thousands of
        # transforms never holds the samples or the services back for longer than one step
        topic = 'TF static' if static else 'TF'
        try:
            reader = TfMessageReader(msg)  # bytes (the subscription is raw) or a TFMessage
        except MalformedMessageError as err:
            self._count_malformed(topic, counter, info, err)
            return
        if not reader.count:  # nothing to read: not a lost message either
            self._count_malformed(topic, counter, info, 'a TFMessage without transforms')
            return
        job = _TfJob(reader, static, info, counter, self._frames.tf_batch())
        if self.defer_tf:  # the samples' loop runs the steps between its takes
            self._tf_jobs.append(job)
            return
        while self._tf_step(job):
            time.sleep(TF_PAUSE_S)  # the others' turn at the lock and the GIL

    @property
    def tf_busy(self) -> bool:
        """A TF message is being taken (the samples' loop then runs :meth:`tf_step`)."""
        return bool(self._tf_jobs)

    def tf_step(self) -> bool:
        """
        A step of the TF messages being taken, oldest first; True while any is left.

        The samples' loop calls it after its takes (``defer_tf``): a step goes on to the next
        message while its time lasts, so a stream of small messages is taken at once, as
        before, and only a large one is spread over steps, the pose topics taken between them;
        meanwhile the loop leaves the TF subscriptions in the middleware's queue (their depth
        bounds what waits).
        """
        jobs = self._tf_jobs
        began = time.perf_counter()
        while jobs:
            try:
                more = self._tf_step(jobs[0], began)
            except Exception as err:  # as guarded(): the message is dropped, the node goes on
                jobs.popleft()
                self._node.throttle.warn('tf:error', f'TF message refused: {err!r}')
                continue
            if more:  # the step's time is spent inside this message
                break
            jobs.popleft()
            if time.perf_counter() - began > TF_STEP_S:
                break
        return bool(jobs)

    def drop_tf_jobs(self) -> None:
        """Forget the messages not taken yet (the samples' loop stops)."""
        self._tf_jobs.clear()

    def _tf_step(self, job: '_TfJob', began: float | None = None) -> bool:
        """
        A step of ``job``: True while it has transforms left.

        At most ``TF_STEP`` transforms, and none begun ``TF_STEP_S`` after ``began`` (the
        step's start, which may be an earlier message's; now when None).
        """
        reader, batch = job.reader, job.batch
        started = time.perf_counter()
        began = started if began is None else began
        with self._node.lock:
            taken = 0
            while reader.left and taken < TF_STEP:
                chunk = reader.take(TF_CHUNK)
                if job.first:
                    job.first = False
                    if job.counter is not None:
                        self._count_lost('TF', job.counter, job.info, chunk[0][0])
                for parent, child, edge, result, views in self._frames.add_tf_chunk(
                        chunk, job.static, batch):
                    self._tf_outcome(parent, child, edge, result, views)
                taken += len(chunk)
                if time.perf_counter() - began > TF_STEP_S:
                    break
            # the views take the tree's new shape once a step (it costs O(views x chain
            # length) and what changed)
            self._frames.end_tf_step(batch)
            if not reader.left:
                summary = self._frames.end_tf_message(batch)
        spent = time.perf_counter() - started
        job.steps += 1
        job.work_s += spent
        job.longest_s = max(job.longest_s, spent)
        if reader.left:
            return True
        name = '/tf_static' if job.static else '/tf'
        if summary:
            self._node.throttle.warn('tf:budget', f'{name}: {summary}')
        if batch.new_frames >= TF_STORM_FRAMES:
            # a robot sends its frames once (robot_state_publisher's /tf_static): many new ones
            # in one message later is unusual enough to say, with what it cost
            self._node.throttle.warn('tf:storm', (
                f'one {name} message of {reader.count} transforms added {batch.new_frames} '
                f'new frames, taken in {(time.monotonic() - batch.now_s) * 1e3:.1f} ms '
                f'({job.steps} steps, {job.work_s * 1e3:.1f} ms under the lock, the longest '
                f'{job.longest_s * 1e3:.2f} ms; {self._frames.tf.graph.n_frames} frames now; '
                f'tf_max_frames = {self._frames.tf.limits.max_frames})'))
        return False

    def _tf_outcome(self, parent, child, edge, result, views) -> None:
        """What a transform of a TF message did that needs saying (``add_tf_chunk``'s list)."""
        if isinstance(result, FrameError):  # an empty frame name: this transform only
            self._node.throttle.warn('tf:frame', f'TF transform refused: {result}')
            return
        if not result.accepted:
            what = edge.name if edge is not None else f'{parent} -> {child}'
            # keyed by the reason only: frame names come from the network, and one key
            # per name would grow the throttle without bound
            self._node.throttle.warn(f'tf:{result.reason}',
                                     f'TF edge {what}: dropped a transform '
                                     f'({result.reason}): {result.detail}')
            return
        if result.cleared:
            self._node.get_logger().warning(
                f'TF edge {edge.name}: {result.detail}; cleared the edge '
                '(bag loop or simulation reset?)')
        if self._on_sample is not None:
            for name in views:
                self._on_sample(name, result.cleared)

    def _forget_stale(self) -> None:
        gone = self._frames.forget_stale()
        if gone:
            tree = self._frames.tf
            self._node.get_logger().info(
                f'TF: forgot {gone} edge(s) no source needs that got no transform for '
                f'{tree.limits.forget_after_s:g} s ({tree.graph.n_frames} frames left)')

    def _clock_ns(self) -> int:
        return self._node.get_clock().now().nanoseconds

    def _recent_clock_ns(self) -> int:
        """The node's clock as read at most ``CLOCK_REUSE_S`` ago (steady time)."""
        mono = time.monotonic()
        if mono - self._clock_read_at > CLOCK_REUSE_S:
            self._clock_read_ns = self._clock_ns()
            self._clock_read_at = mono
        return self._clock_read_ns

    def _add(self, state: SourceState, t_ns: int, p, q, frame_id, child, cov=None) -> None:
        name = state.config.name
        # the ahead-of-clock check gets a recent reading and reads afresh before it drops
        result = self._store.add(name, t_ns, p, q, frame_id, child, self._recent_clock_ns(),
                                 self._clock_ns, cov)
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
            for view in self._frames.views_using_source(name):
                self._on_sample(view, result.cleared)

    def _settle_quiet(self) -> None:
        for name, kept in self._store.settle_quiet():
            self._node.get_logger().info(
                f'source {name!r}: kept {kept} sample(s) held back after a jump ahead: nothing '
                f'came after them for {SETTLE_AFTER_S:g} s (the end of a stream?)')
            if self._on_sample is not None:
                self._on_sample(name, False)
                for view in self._frames.views_using_source(name):
                    self._on_sample(view, False)

    def _report_drop(self, state: SourceState, result: AddResult) -> None:
        name = state.config.name
        self._node.throttle.warn(f'{name}:{result.reason}',
                                 f'source {name!r}: dropped a sample ({result.reason}): '
                                 f'{result.detail}')

    def _on_clock_jump(self, jump) -> None:
        self._clock_read_at = -math.inf
        reason = clock_jump_text(jump.clock_change, jump.delta.nanoseconds)
        self._store.clear()
        self._node.get_logger().warning(f'{reason}: cleared every source')
