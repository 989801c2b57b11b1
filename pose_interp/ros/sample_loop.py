"""
A lean loop that takes the sources' samples from a thread of their own.

Under a motion-capture load (10 sources x 200 Hz, samples spread in time) nearly every sample
wakes the executor on its own, and rclpy's ``SingleThreadedExecutor`` pays per wake-up for its
whole node: it rebuilds the wait set from every entity (the parameter services, timers, guards and
each subscription's event handler), then walks a generator and a task per callback;
``benchmarks/bench_load.py`` measured the node's executor thread at about 365 us of CPU per
sample against 140 us when samples come in bursts. This loop keeps a wait set of the sample
subscriptions, their message-lost event handlers and a stop guard only, and per ready
subscription takes what it holds (up to ``TAKES_PER_WAKE`` messages) and calls the callback,
which is all the executor does for a subscription. Like :mod:`~pose_interp.ros.service_loop` it
uses the executor's own ``WaitSet`` binding; without it, :class:`SampleThread` uses an executor.
"""

from __future__ import annotations

from contextlib import ExitStack
import functools
import time

from rclpy.event_handler import EventHandler
from rclpy.exceptions import InvalidHandle

from pose_interp.ros.service_loop import IDLE_WAIT_NS, LeanLoop, LoopThread, new_wait_set

#: Messages taken from one subscription per wake-up before the others get their turn.
TAKES_PER_WAKE = 32
#: The message-lost events join the wait set at most this often (s): adding them cost a seventh
#: of the loop's time when it was done on every wake-up (a py-spy profile under scenario (a)),
#: and an event waits in the middleware until taken, so it is only seen up to this much later.
EVENT_CHECK_S = IDLE_WAIT_NS / 1e9


#: How long the loop waits between two steps of a TF message (ns): it lets go of the GIL, and
#: a pose sample that arrives meanwhile is taken at once.
TF_PAUSE_NS = 500_000


class SampleLoop(LeanLoop):
    """
    Take the messages of ``node``'s subscriptions (those it has when ``spin`` starts).

    Every subscription's callback takes ``(msg, info)`` (the node's sample callbacks do: the
    lost-sample counting needs the message info) and must not raise; an exception that still
    escapes one is reported by ``on_error`` and the loop goes on.

    Parameters
    ----------
    node : rclpy.node.Node
        A node that is in no executor and holds only subscriptions (and their event handlers).
    on_error : callable, optional
        Called with the topic name and the exception.
    inputs : SampleSubscriptions, optional
        When given, a TF message is taken a step at a time between the loop's waits
        (``inputs.tf_step``), the pose topics taken between the steps; while one is being
        taken, the TF subscriptions stay out of the wait set (their messages wait in the
        middleware's queue, in order).
    """

    def __init__(self, node, on_error=None, inputs=None) -> None:
        super().__init__(node, on_error)
        self._inputs = inputs

    def spin(self) -> None:
        """Take samples until ``shutdown`` or until the node's context is shut down."""
        inputs = self._inputs
        if inputs is not None:
            inputs.defer_tf = True
        try:
            self._spin()
        finally:
            if inputs is not None:
                inputs.defer_tf = False
                inputs.drop_tf_jobs()

    def _spin(self) -> None:
        """Take samples until ``shutdown`` or until the node's context is shut down."""
        context = self._node.context
        subs = list(self._node.subscriptions)
        events = [w for w in self._node.waitables if isinstance(w, EventHandler)]
        wait_set = new_wait_set(len(subs), 1, 0, len(events), context)
        try:
            # held for the loop's life (one enter per entity, not per wake-up): nothing here is
            # destroyed before the loop has returned (SampleThread.stop joins it first)
            with ExitStack() as held:
                held.enter_context(context.handle)
                held.enter_context(self._guard.handle)
                for sub in subs:
                    held.enter_context(sub.handle)
                for event in events:
                    held.enter_context(event)
                sub_handles = [sub.handle for sub in subs]
                pointers = [(sub, handle.pointer) for sub, handle in zip(subs, sub_handles)]
                inputs = self._inputs
                tf_ids = {id(sub) for sub in inputs.tf_subscriptions} if inputs else set()
                other_handles = [sub.handle for sub in subs if id(sub) not in tf_ids]
                guard = self._guard.handle
                events_due = 0.0
                while not self._stop.is_set() and context.ok():
                    busy = inputs is not None and inputs.tf_busy
                    wait_set.clear_entities()
                    for handle in other_handles if busy else sub_handles:
                        wait_set.add_subscription(handle)
                    now = time.monotonic()
                    check_events = events and now >= events_due
                    if check_events:
                        events_due = now + EVENT_CHECK_S
                        for event in events:
                            event.add_to_wait_set(wait_set)
                    wait_set.add_guard_condition(guard)
                    # EVENT_CHECK_S at most: events are not late
                    wait_set.wait(TF_PAUSE_NS if busy else IDLE_WAIT_NS)
                    if self._stop.is_set():
                        return
                    if check_events:
                        for event in events:
                            if event.is_ready(wait_set):
                                self._event(event)
                    ready = wait_set.get_ready_entities('subscription')
                    for sub, pointer in pointers:
                        if pointer in ready:
                            self._take(sub)
                    if inputs is not None and inputs.tf_busy:
                        inputs.tf_step()  # at once: a small message is taken in this step
        except InvalidHandle:
            return  # the node or the context went away

    def _event(self, event) -> None:
        data = event.take_data()
        if data:
            try:
                event.callback(data)
            except Exception as err:  # a callback never takes the loop down
                self._report('event', err)

    def _take(self, sub) -> None:
        handle = sub.handle
        for _ in range(TAKES_PER_WAKE):
            taken = handle.take_message(sub.msg_type, sub.raw)
            if taken is None:
                return
            try:
                sub.callback(*taken)
            except Exception as err:  # a callback never takes the loop down
                self._report(sub.topic_name, err)

    def _report(self, what: str, err: Exception) -> None:
        if self._on_error is not None:
            self._on_error(what, err)


class SampleThread(LoopThread):
    """
    The sources' subscriptions on a node of their own, taken from a thread of their own.

    Parameters
    ----------
    node : PoseInterpNode
        Created with ``own_samples=False``; its ``inputs.subscribe_on`` creates the
        subscriptions (their topics resolved, and so remapped, by ``node``).
    """

    def __init__(self, node) -> None:
        super().__init__(node, 'samples', node.inputs.subscribe_on,
                         functools.partial(SampleLoop, inputs=node.inputs))
