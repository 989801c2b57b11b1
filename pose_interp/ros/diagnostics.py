"""
``/diagnostics``: one status per source, per TF edge that a source needs, and per trigger.

A source's status gives its rate, held samples, staleness and drops; a ``TF`` or ``chain``
source's also names its chain's edges (``edges``). A TF edge's (``tf edge map -> odom``) gives its
method, samples, drops and the sources using it.

A source's level follows its arrivals on the steady clock, so that a bag played without
``use_sim_time`` is not an error; the age of its newest stamp (node clock) is reported beside.

Each service has a status too (``service get_pose``): its requests answered, refused (``busy``
among them) and dropped by DDS before the node took them (ros/requests.py); WARN when any was
refused busy or dropped since the last report.

The reports run on the steady clock, not the node's: any participant can set ``use_sim_time``,
and with no ``/clock`` the node's clock stands still (its timers with it). A ``clock`` status
then says so (WARN, with a throttled log line), and the reports go on.
"""

from __future__ import annotations

from collections import Counter
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType

from pose_interp.core.samples import COVARIANCE_REASONS
from pose_interp.frame_views import TREE_DROP_REASONS, TfEdge
from pose_interp.ros import conversions as conv
from pose_interp.ros.callbacks import guarded
from pose_interp.ros.qos import publisher_profile
from pose_interp.ros.triggers import Trigger, Triggers
from pose_interp.store import DROP_REASONS, SourceState, SourceStore

# A source with no sample for stale_after_s is WARN, for this many times that an ERROR.
ERROR_STALE_FACTOR = 10.0
# Lost samples since the last report beyond this fraction of those published: ERROR (saturated).
LOST_ERROR_FRACTION = 0.01
# A rate output's ticks skipped for these reasons are reported even at 0 (statuses besides).
OUTPUT_SKIP_REASONS = ('no_data', 'no_new_sample')
# On simulated time, a node clock that has not moved for this long (steady s): no /clock.
CLOCK_STILL_S = 2.0


class Diagnostics:
    """
    Publish the sources' and triggers' statuses at ``diagnostics_rate_hz`` (0: never).

    Each report also serves or expires the triggers' waiting stamps, which must expire even
    when no sample arrives.

    Parameters
    ----------
    store : SourceStore
    node : PoseInterpNode
        Creates the publisher and the timer; gives the configuration, lock and throttle.
    triggers : Triggers
    lost : mapping of source name to LostCounter, optional
        The samples that never reached a callback (``SampleSubscriptions.lost``).
    outputs : list of RateOutput, optional
        The rate outputs, whose published and skipped ticks are reported.
    """

    def __init__(self, store: SourceStore, node, triggers: Triggers, lost=None,
                 outputs=()) -> None:
        self._store = store
        self._node = node
        self._triggers = triggers
        self._lost = lost or {}
        self._lost_at_last = {name: 0 for name in store}
        self._malformed_at_last = {name: 0 for name in store}
        self._outputs = outputs
        self._received_at_last = {name: 0 for name in store}
        self._drops_at_last = {name: 0 for name in store}
        self._tree_drops_at_last = 0
        self._last_steady = time.monotonic()
        #: the services' ledgers (``PoseServices.ledger``), set once the services exist
        self.requests: dict = {}
        self._requests_at_last: dict[str, dict[str, int]] = {}
        self._clock_seen = (None, time.monotonic())  # (node clock ns, steady s when it moved)
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', publisher_profile())
        if node.config.diagnostics_rate_hz > 0.0:
            # steady: a node on use_sim_time with no /clock still reports (and says why)
            node.create_timer(1.0 / node.config.diagnostics_rate_hz,
                              guarded(node, 'diagnostics:error', 'diagnostics failed',
                                      self.publish),
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

    def publish(self) -> None:
        """One ``DiagnosticArray`` (call under the node's lock)."""
        now_steady = time.monotonic()
        elapsed = max(now_steady - self._last_steady, 1e-9)
        self._last_steady = now_steady
        now_ns = self._node.get_clock().now().nanoseconds
        msg = DiagnosticArray()
        msg.header.stamp = conv.ns_to_stamp(now_ns)
        for name, state in self._store.items():
            msg.status.append(self._source_status(name, state, elapsed, now_ns))
        for edge in self._store.frames.kept_edges():
            msg.status.append(self._edge_status(edge))
        if self._store.frames.tf_topics:
            msg.status.append(self._tree_status())
        self._triggers.serve_pending()
        for trig in self._triggers.items:
            msg.status.append(self._trigger_status(trig))
        for out in self._outputs:
            msg.status.append(self._output_status(out))
        for name, counts in self.requests.items():
            msg.status.append(self._service_status(name, counts.snapshot()))
        msg.status.append(self._clock_status(now_ns, now_steady))
        self._pub.publish(msg)

    def _service_status(self, name: str, now: dict[str, int]) -> DiagnosticStatus:
        last = self._requests_at_last.get(name, {})
        self._requests_at_last[name] = now
        busy = now['busy'] - last.get('busy', 0)
        dropped = now['dropped'] - last.get('dropped', 0)
        level = DiagnosticStatus.WARN if busy or dropped else DiagnosticStatus.OK
        text = (f"{now['answered']} answered, {now['refused']} refused ({now['busy']} busy), "
                f"{now['dropped']} dropped")
        if busy or dropped:
            text = (f'overloaded: {busy} refused busy and {dropped} dropped since the last '
                    f'report; ' + text)
        return self._status(level, f'service {name}', text,
                            [(k, str(now[k])) for k in ('answered', 'refused', 'busy',
                                                        'dropped', 'taken')])

    def _clock_status(self, now_ns: int, now_steady: float) -> DiagnosticStatus:
        node = self._node
        sim = bool(node.get_parameter('use_sim_time').value)
        last_ns, moved_at = self._clock_seen
        if now_ns != last_ns:
            self._clock_seen = (now_ns, now_steady)
            moved_at = now_steady
        still_s = now_steady - moved_at
        level, text = DiagnosticStatus.OK, 'simulated time (/clock)' if sim else 'system time'
        if sim and still_s > CLOCK_STILL_S:
            level = DiagnosticStatus.WARN
            text = (f'use_sim_time is set but the clock has not moved for {still_s:.1f} s (no '
                    '/clock?): diagnostics go on on the steady clock; rate outputs wait for '
                    '/clock')
            node.throttle.warn('clock:still', text)
        return self._status(level, 'clock', text, [
            ('use_sim_time', str(sim).lower()), ('now_ns', str(now_ns)),
            ('seconds_without_clock_change', f'{still_s:.3f}')])

    def _source_status(self, name: str, state: SourceState, elapsed_s: float,
                       now_ns: int) -> DiagnosticStatus:
        received = state.received - self._received_at_last.get(name, 0)
        self._received_at_last[name] = state.received
        rate_hz = received / elapsed_s
        newest = state.newest_ns
        age_s = (now_ns - newest) * 1e-9 if newest is not None else float('nan')
        silent_s = self._store.seconds_since_sample(name)
        stale = self._node.config.stale_after_s
        view = name in self._store.frames.views
        if state.is_static:
            level, text = DiagnosticStatus.OK, 'static transform'
        elif view and not state.edges():
            level, text = DiagnosticStatus.WARN, f'chain {state.edges_text()}'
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
        drops = sum(state.drops.values())
        new_drops = drops - self._drops_at_last.get(name, 0)
        self._drops_at_last[name] = drops
        if new_drops and level == DiagnosticStatus.OK:
            level = DiagnosticStatus.WARN
            text = f'{new_drops} sample(s) dropped since the last report'
        counter = self._lost.get(name)
        malformed = counter.malformed if counter is not None else 0
        new_malformed = malformed - self._malformed_at_last.get(name, 0)
        self._malformed_at_last[name] = malformed
        if new_malformed and level == DiagnosticStatus.OK:
            level = DiagnosticStatus.WARN
            text = f'{new_malformed} malformed message(s) dropped since the last report'
        lost = counter.lost if counter is not None else 0
        new_lost = lost - self._lost_at_last.get(name, 0)
        self._lost_at_last[name] = lost
        if new_lost > LOST_ERROR_FRACTION * (new_lost + received):
            level = DiagnosticStatus.ERROR
            text = (f'saturated: {new_lost} of {new_lost + received} sample(s) lost before the '
                    'callback since the last report')
        elif new_lost and level < DiagnosticStatus.WARN:
            level = DiagnosticStatus.WARN
            text = f'{new_lost} sample(s) lost before the callback since the last report'
        values = [
            ('lost', str(lost)),
            ('lost_method', counter.method if counter is not None else 'none'),
            ('lost_event', str(counter.lost_event if counter is not None else 0)),
            # a TF or chain source's samples are its edges' (their own statuses)
            ('held_back', str(state.policy.held if not view else 0)),
            ('input_rate_hz', f'{rate_hz:.2f}'),
            ('samples_held', str(len(state))),
            ('bytes_held', str(state.nbytes if not view else 0)),
            ('window_span_s', f'{state.window_span_s():.3f}'),
            ('last_stamp_age_s', f'{age_s:.3f}'),
            ('seconds_since_last_sample', f'{silent_s:.3f}'),
            ('method', 'per edge' if view else state.config.method),
            ('parent_frame', state.parent_frame),
            ('child_frame', state.child_frame),
            ('clears', str(state.clears)),
        ] + [(f'drops_{reason}', str(state.drops.get(reason, 0))) for reason in DROP_REASONS]
        # unreadable messages never reach the source: counted where they arrive (a TF or chain
        # source shows its TF topic's)
        values.append(('drops_malformed', str(malformed)))
        # covariances not kept (their samples were: not drops); a view holds none
        refused = getattr(state, 'covariance_refused', {})
        values += [(reason, str(refused.get(reason, 0))) for reason in COVARIANCE_REASONS]
        if view:
            values.append(('edges', state.edges_text()))
            if self._store.frames.uses_tf(state):
                # what the TF tree dropped before an edge took it (refused edges, budgets)
                values += [(f'drops_{reason}', str(state.drops.get(reason, 0)))
                           for reason in TREE_DROP_REASONS]
        return self._status(level, f'source {name}', text, values)

    def _tree_status(self) -> DiagnosticStatus:
        """The TF tree as a whole: its size against its budgets, what it dropped and forgot."""
        tree = self._store.frames.tf
        limits = tree.limits
        drops = sum(tree.drops.values())
        new_drops = drops - self._tree_drops_at_last
        self._tree_drops_at_last = drops
        level, text = DiagnosticStatus.OK, f'{tree.graph.n_frames} frames'
        if new_drops:
            level = DiagnosticStatus.WARN
            text = f'{new_drops} transform(s) dropped since the last report: {tree.last_drop}'
        values = [
            ('frames', str(tree.graph.n_frames)),
            ('max_frames', str(limits.max_frames)),
            ('max_new_frames_per_message', str(limits.max_new_frames_per_message)),
            ('edges', str(len(tree.edges))),
            ('edges_static', str(tree.n_static)),
            ('edges_unused', str(tree.n_unused)),
            ('forget_after_s', f'{limits.forget_after_s:g}'),
            ('forgotten', str(tree.forgotten)),
            ('refused_edges', str(tree.refused_count)),
            ('last_drop', tree.last_drop),
        ] + [(f'drops_{reason}', str(tree.drops.get(reason, 0))) for reason in TREE_DROP_REASONS]
        return self._status(level, 'tf tree', text, values)

    def _edge_status(self, edge: TfEdge) -> DiagnosticStatus:
        state = edge.state
        drops = Counter(edge.drops)
        if state is not None:
            drops.update(state.drops)
        level = DiagnosticStatus.WARN if drops else DiagnosticStatus.OK
        if state is not None and state.core_error:
            level = DiagnosticStatus.ERROR
        values = [
            ('static', str(edge.static).lower()),
            ('method', 'static' if edge.static else state.config.method),
            ('received', str(edge.received)),
            ('samples_held', '1' if edge.static else str(state.curve.n_samples)),
            ('window_span_s', '0.000' if edge.static else f'{state.window_span_s():.3f}'),
            ('newest_ns', str(edge.static_stamp_ns if edge.static else state.newest_ns)),
            ('used_by', ', '.join(edge.users)),
        ] + [(f'drops_{k}', str(v)) for k, v in sorted(drops.items())]
        return self._status(level, f'tf edge {edge.name}', edge.describe(), values)

    def _trigger_status(self, trig: Trigger) -> DiagnosticStatus:
        drops = sum(trig.drops.values())
        level = DiagnosticStatus.WARN if drops else DiagnosticStatus.OK
        values = [('received', str(trig.received)), ('published', str(trig.published)),
                  ('pending', str(len(trig.pending)))]
        values += [(f'drops_{k}', str(v)) for k, v in sorted(trig.drops.items())]
        return self._status(level, f'trigger {trig.config.name}',
                            f'{trig.published} published, {drops} dropped', values)

    def _output_status(self, out) -> DiagnosticStatus:
        values = [('published', str(out.published))]
        # the usual reasons always, so that a monitor finds the keys; statuses as they occur
        skipped = {reason: 0 for reason in OUTPUT_SKIP_REASONS} | dict(out.skipped)
        values += [(f'skipped_{k}', str(v)) for k, v in sorted(skipped.items())]
        return self._status(DiagnosticStatus.OK, f'output {out.config.name}',
                            f'{out.published} published, {sum(out.skipped.values())} ticks '
                            'skipped', values)

    def _status(self, level, what: str, text: str, values) -> DiagnosticStatus:
        node = self._node
        return DiagnosticStatus(
            level=level, name=f'{node.get_name()}: {what}', message=text,
            hardware_id=node.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values])
