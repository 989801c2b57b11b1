"""
The node's ``TF`` and ``chain`` sources: views of a frame tree whose edges are kept once.

No rclpy here (like :mod:`pose_interp.store`): the subscriptions hand plain numbers to
:class:`FrameViews`, the services ask it through the store.

The TF tree
    Every transform seen on ``/tf`` and ``/tf_static`` is an edge ``parent -> child`` of one
    core ``FrameGraph``. A static edge holds its transform. A dynamic edge keeps its samples in a
    :class:`~pose_interp.store.SourceState` (the node's admission rules, its own window counted
    from its own newest sample) only once some source needs it; until then it keeps its newest
    ``TF_PENDING_SAMPLES`` raw samples, which seed the edge when a source comes to need it (the
    tree fills in any order, so the edge a chain needs may arrive before the edges that connect
    it). One edge is shared by every source that needs it.

Views
    A ``TF`` source ``parent_frame -> child_frame`` is the chain between the two frames in the TF
    tree; a ``chain`` source is the chain in the graph of every configured topic source's edge
    (its ``parent_frame -> child_frame``) plus the TF edges (a configured edge wins over the same
    edge on ``/tf``). A view adds no edge. It answers ``FrameGraph.lookup(parent, child)``: the
    pose of ``child_frame`` in ``parent_frame``, each edge interpolated by its own spline, the
    worst edge's status per stamp, messages naming the edge.

Edge methods and options
    A dynamic TF edge takes ``tf_method`` unless ``tf_edge_methods`` names it; a request (or an
    output, a trigger) that names a method uses it on every dynamic edge of the chain. The other
    options (gap, bridge, extrapolation) come from the first source in the configuration that
    needs the edge, the window is the longest of theirs.

Budgets and forgetting (``TfLimits``)
    Anyone can publish ``/tf``: a transform whose edge would take the tree beyond ``max_frames``
    frames, or its message beyond ``max_new_frames_per_message`` new ones, is dropped and
    counted (``DROP_FRAME_BUDGET``, ``DROP_MESSAGE_BUDGET``). A dynamic edge no source needs is
    forgotten after ``forget_after_s`` without a transform (``FrameViews.forget_stale``), and
    ``clear`` (reset, a clock jump) forgets every such edge at once; static edges stay.

Errors
    An edge that would give a frame a second parent, or close a cycle, is refused, counted
    (``tree_conflict``) and noted under the frames it concerns: a view whose chain touches such a
    frame answers from the edges kept, its message naming the refused edge. Only two configured
    sources that disagree stop the chains through the frame (the node does not choose between
    two settings of its own configuration: the core's ``FrameParentConflictError``,
    ``FrameCycleError``); unknown and disconnected frames are errors too.
"""

from __future__ import annotations

from array import array
from collections import ChainMap, Counter, OrderedDict
from collections.abc import Iterable
from dataclasses import replace
import math
import time

import numpy as np

from pose_interp.config import SourceConfig
from pose_interp.core import status as st
from pose_interp.core.covariance import chain_covariance
from pose_interp.core.errors import FrameError, FrameParentConflictError, PoseInterpError
from pose_interp.core.frames import FrameGraph, edge_name, frame_name, parse_edge_methods
from pose_interp.core.samples import NS_PER_S, check_pose
from pose_interp.core.spline import PoseSpline
from pose_interp.store import (
    MIN_SPLINE_SAMPLES,
    SCALAR_PATH_MAX_STAMPS,
    AddResult,
    QueryResult,
    SourceState,
)

VIEW_TYPES = ('TF', 'chain')
# Raw samples kept of a dynamic TF edge that no source needs (yet): enough to bridge the moment
# between its first sample and the arrival of the edges that put it on a source's chain.
TF_PENDING_SAMPLES = 64
DROP_ALSO_STATIC = 'also_static'
DROP_TREE_CONFLICT = 'tree_conflict'
# A transform whose edge would take the tree beyond tf_max_frames, or its message beyond
# tf_max_new_frames_per_message.
DROP_FRAME_BUDGET = 'frame_budget'
DROP_MESSAGE_BUDGET = 'message_frame_budget'
#: What the tree drops before an edge takes a transform (diagnostics lists them even at 0).
TREE_DROP_REASONS = (DROP_TREE_CONFLICT, DROP_FRAME_BUDGET, DROP_MESSAGE_BUDGET, 'bad_transform')
# The budgets' defaults: a large real robot (a humanoid's or a mobile manipulator's URDF, its
# sensors, a few maps) names a few hundred frames, and its robot_state_publisher sends them all in
# one /tf_static message.
DEFAULT_TF_MAX_FRAMES = 1000
DEFAULT_TF_MAX_NEW_FRAMES = 500
# An unused dynamic edge silent this long is forgotten (steady s).
DEFAULT_TF_FORGET_AFTER_S = 60.0
# Changes of the TF tree waiting for the chains' graph beyond this: it starts afresh instead.
CHANGES_MAX = 4 * DEFAULT_TF_MAX_FRAMES
# Stale edges forgotten per sweep at most (a bounded step under the node's lock).
FORGET_STEP = 256
TF_TOPICS = ('/tf', '/tf_static')
#: What a budget's drop within a message returns (one object per reason: the message's summary,
#: ``TfBatch.first_drop`` and the counts, says the rest).
BUDGET_DROPS = (DROP_MESSAGE_BUDGET, DROP_FRAME_BUDGET)
_BUDGET_RESULTS = {reason: AddResult(False, reason, detail='the summary of its message says it')
                   for reason in BUDGET_DROPS}


class TfLimits:
    """
    The TF tree's budgets and how long an unused edge is remembered (the node's ``tf_*``).

    Attributes
    ----------
    max_frames : int
        Frames the tree holds at most; a transform that would name more is dropped
        (``DROP_FRAME_BUDGET``).
    max_new_frames_per_message : int
        New frames one ``/tf`` or ``/tf_static`` message may add; the rest of that message's
        new frames are dropped (``DROP_MESSAGE_BUDGET``), its transforms of known edges kept.
    forget_after_s : float
        A dynamic edge that no source needs and that got no transform for this long (steady
        clock) is forgotten, and so are the frames only it named.
    """

    __slots__ = ('max_frames', 'max_new_frames_per_message', 'forget_after_s')

    def __init__(self, max_frames: int = DEFAULT_TF_MAX_FRAMES,
                 max_new_frames_per_message: int = DEFAULT_TF_MAX_NEW_FRAMES,
                 forget_after_s: float = DEFAULT_TF_FORGET_AFTER_S) -> None:
        self.max_frames = int(max_frames)
        self.max_new_frames_per_message = int(max_new_frames_per_message)
        self.forget_after_s = float(forget_after_s)


class TfBatch:
    """
    What one ``/tf`` message has done so far: new frames (its budget), and shape changes.

    ``budget_drops`` counts the message's transforms dropped by the budgets; ``first_drop`` is
    the first one's text: the rest cost a counter each (no text, no result object), so the
    thousands of new frames of a storm beyond the budget cost little, and the caller reports
    them once for the whole message.
    """

    __slots__ = ('new_frames', 'changed', 'now_s', 'budget_drops', 'first_drop')

    def __init__(self) -> None:
        self.new_frames = 0
        self.changed = False
        self.now_s = time.monotonic()
        self.budget_drops: Counter[str] = Counter()
        self.first_drop = ''


class RefusedEdge:
    """A refused edge as noted under a frame: why, how often, when last (steady s)."""

    __slots__ = ('cls', 'text', 'count', 'last_s', 'blocking')

    def __init__(self, cls: type, text: str, now_s: float, blocking: bool) -> None:
        self.cls = cls
        self.text = text
        self.count = 0
        self.last_s = now_s
        # configured sources that disagree block the chains through the frame (the node does
        # not choose between two settings of its own configuration); a /tf edge never does
        self.blocking = blocking

    def note(self, now_s: float) -> str:
        """The text for an answer's message."""
        times = f'{self.count} time{"s" if self.count != 1 else ""}'
        return (f'{self.text} ({DROP_TREE_CONFLICT}, {times}, last {now_s - self.last_s:.1f} s '
                f'ago; the answer uses the edges kept)')


def _placeholder() -> PoseSpline:
    """The spline with no sample that the graph holds for every dynamic edge nobody needs."""
    global _PLACEHOLDER
    if _PLACEHOLDER is None:
        _PLACEHOLDER = PoseSpline((), (), ())
    return _PLACEHOLDER


_PLACEHOLDER: PoseSpline | None = None


class TfEdge:
    """One edge of the TF tree: its kind, its samples once needed, what arrived and was dropped."""

    # many edges may exist at once (a tree of hundreds of frames): no per-edge dict, and what
    # an unused edge keeps stays small
    __slots__ = ('parent', 'child', 'name', 'static', 'static_stamp_ns', 'state', '_pending_t',
                 '_pending_v', 'in_graph', 'received', '_drops', 'last_sample_s', 'arrived_s',
                 'users')

    def __init__(self, parent: str, child: str) -> None:
        self.parent = parent
        self.child = child
        self.name = edge_name(parent, child)
        self.static = False
        self.static_stamp_ns: int | None = None
        self.state: SourceState | None = None
        # the newest TF_PENDING_SAMPLES raw samples while no source needs the edge (flat arrays,
        # trimmed in halves: O(1) amortised, a few bytes a sample)
        self._pending_t = None
        self._pending_v = None
        self.in_graph = None  # the spline the graph holds for it, once kept
        self.received = 0
        # made when first needed, as ``users`` is a list only once a source needs the edge:
        # each object the collector tracks per frame lengthens its full passes (a tree of
        # thousands of frames after a storm: each pass a stall of milliseconds, GIL held)
        self._drops: Counter[str] | None = None
        self.last_sample_s: float | None = None
        self.arrived_s = 0.0
        self.users: list[str] | tuple = ()

    @property
    def drops(self) -> Counter[str]:
        """What the edge dropped, by reason."""
        if self._drops is None:
            self._drops = Counter()
        return self._drops

    @property
    def placeholder(self) -> PoseSpline:
        return _placeholder()

    @property
    def curve(self):
        """The spline the graph should hold for this dynamic edge."""
        return _placeholder() if self.state is None else self.state.curve

    def add_pending(self, t_ns: int, p, q) -> None:
        """Keep a raw sample while no source needs the edge (the newest ones only)."""
        if self._pending_t is None:
            self._pending_t, self._pending_v = array('q'), array('d')
        self._pending_t.append(t_ns)
        self._pending_v.extend(p)
        self._pending_v.extend(q)
        n = len(self._pending_t)
        if n >= 2 * TF_PENDING_SAMPLES:
            del self._pending_t[:n - TF_PENDING_SAMPLES]
            del self._pending_v[:7 * (n - TF_PENDING_SAMPLES)]

    @property
    def pending(self) -> list[tuple[int, tuple, tuple]]:
        """The kept raw samples, oldest first: ``(t_ns, p, q)``."""
        if self._pending_t is None:
            return []
        t, v = self._pending_t, self._pending_v
        first = max(0, len(t) - TF_PENDING_SAMPLES)
        return [(t[i], tuple(v[7 * i:7 * i + 3]), tuple(v[7 * i + 3:7 * i + 7]))
                for i in range(first, len(t))]

    def clear_pending(self) -> None:
        self._pending_t = self._pending_v = None

    def describe(self) -> str:
        """``'map -> odom (linear, 120 samples)'`` or ``'... (static)'``."""
        if self.static:
            return f'{self.name} (static)'
        if self.state is None:
            return f'{self.name} (not kept)'
        return f'{self.name} ({self.state.config.method}, {self.state.curve.n_samples} samples)'


class ViewState:
    """
    A ``TF`` or ``chain`` source, answered from the chain between its two frames.

    It offers the node what a :class:`~pose_interp.store.SourceState` offers (``query``,
    ``newest_ns``, ``covers``, counts), so that services, outputs and triggers take it as any
    source.
    """

    def __init__(self, config: SourceConfig, views: FrameViews) -> None:
        self.config = config
        self._views = views
        self.parent_frame = frame_name(config.parent_frame)
        self.child_frame = frame_name(config.child_frame)
        self.tf_needed: tuple[tuple[str, str], ...] = ()

    # ---------------------------------------------------------------- the chain

    @property
    def is_chain(self) -> bool:
        return self.config.type == 'chain'

    def _steps(self, notes: list | None = None):
        """
        The chain's steps in its graph (synced), or raise the FrameError that stops it.

        An edge that ``/tf`` refused on the way (a second parent, a cycle) does not stop it:
        the chain runs through the edges kept, and ``notes`` (a list) gets the refusals' texts
        for the answer's message. Only two configured sources that disagree stop it.
        """
        graph, refused = self._views.graph_for(self)
        try:
            steps = graph.chain(self.parent_frame, self.child_frame)
        except FrameError as err:
            raise type(err)(f'{self.config.type} {self.parent_frame} -> {self.child_frame}: '
                            f'{err}' + self._views.notes(refused, (self.parent_frame,
                                                          self.child_frame))) from err
        if not refused:
            return graph, steps
        now_s = time.monotonic()
        seen = set()
        for step in steps:
            for frame in (step.edge.parent, step.edge.child):
                entry = refused.get(frame)
                # a second parent matters where the chain uses the frame's (kept) parent edge;
                # a cycle wherever the chain touches one of its frames
                if entry is None or (entry.cls is FrameParentConflictError
                                     and frame != step.edge.child):
                    continue
                if entry.blocking:
                    raise entry.cls(f'{self.config.type} {self.parent_frame} -> '
                                    f'{self.child_frame}: {entry.text}; the node does not '
                                    f'choose, so no chain passes through frame {frame!r}')
                if notes is not None and id(entry) not in seen:
                    seen.add(id(entry))
                    notes.append(entry.note(now_s))
        return graph, steps

    def _steps_or_none(self):
        try:
            return self._steps()
        except FrameError:
            return None, None

    def edges(self):
        """The chain's edges, or () when it does not resolve now."""
        _, steps = self._steps_or_none()
        return () if steps is None else tuple(s.edge for s in steps)

    def _dynamic(self):
        return [e.spline for e in self.edges() if not e.static]

    # ---------------------------------------------------------------- what SourceState offers

    @property
    def is_static(self) -> bool:
        """True when the chain resolves and every edge of it is static."""
        edges = self.edges()
        return bool(edges) and all(e.static for e in edges)

    def _span(self):
        splines = self._dynamic()
        if not splines or any(s.n_samples == 0 for s in splines):
            return None
        return max(s.start_ns for s in splines), min(s.end_ns for s in splines)

    @property
    def newest_ns(self) -> int | None:
        """The newest stamp every dynamic edge of the chain has reached (None: not yet)."""
        span = self._span()
        return None if span is None else span[1]

    @property
    def oldest_ns(self) -> int | None:
        """The oldest stamp every dynamic edge of the chain holds."""
        span = self._span()
        return None if span is None else span[0]

    def covers(self, t_ns: int) -> bool:
        """True when every dynamic edge holds samples on both sides of ``t_ns``."""
        edges = self.edges()
        if not edges:
            return False
        for edge in edges:
            if edge.static:
                continue
            s = edge.spline
            if not (s.n_samples >= MIN_SPLINE_SAMPLES and s.start_ns <= t_ns <= s.end_ns):
                return False
        return True

    def window_span_s(self) -> float:
        span = self._span()
        return 0.0 if span is None or span[1] < span[0] else (span[1] - span[0]) / NS_PER_S

    def __len__(self) -> int:
        return sum(1 if e.static else e.spline.n_samples for e in self.edges())

    def _parts(self):
        """What feeds the view: the TF edges it needs and the configured sources on its chain."""
        parts = [self._views.tf.edges[key] for key in self.tf_needed
                 if key in self._views.tf.edges]
        if self.is_chain:
            on_chain = {id(e.spline) for e in self.edges() if not e.static}
            parts += [s for s in self._views.configured_states if id(s.curve) in on_chain]
        return parts

    @property
    def received(self) -> int:
        return sum(p.received for p in self._parts())

    @property
    def drops(self) -> Counter:
        total: Counter[str] = Counter()
        if self._views.uses_tf(self):
            total.update(self._views.tf.drops)  # the tree's own: budgets, refused edges
        for part in self._parts():
            total.update(part.drops)
            if isinstance(part, TfEdge) and part.state is not None:
                total.update(part.state.drops)
        return total

    @property
    def clears(self) -> int:
        states = [p.state if isinstance(p, TfEdge) else p for p in self._parts()]
        return sum(s.clears for s in states if s is not None)

    @property
    def core_error(self) -> str:
        errors = []
        for part in self._parts():
            state = part.state if isinstance(part, TfEdge) else part
            if state is not None and state.core_error:
                errors.append(f'{state.config.name}: {state.core_error}')
        return '; '.join(errors)

    def seconds_since_sample(self, store) -> float:
        """Steady-clock seconds since any edge of the view last kept a sample."""
        now = time.monotonic()
        best = math.inf
        for part in self._parts():
            if isinstance(part, TfEdge):
                if part.static:
                    continue
                if part.last_sample_s is not None:
                    best = min(best, now - part.last_sample_s)
            else:
                best = min(best, store.seconds_since_sample(part.config.name))
        return best

    def edges_text(self) -> str:
        """The chain's edges for diagnostics, or why it does not resolve."""
        try:
            _, steps = self._steps()
        except FrameError as err:
            return f'(not resolved: {err})'
        parts = []
        for step in steps:
            kind = 'static' if step.edge.static else step.edge.spline.method
            walked = ' inverted' if step.inverted else ''
            parts.append(f'{step.edge.name} ({kind}){walked}')
        return ', '.join(parts)

    def status_text(self) -> str:
        what = 'TF chain' if self.config.type == 'TF' else 'chain'
        return f'{self.config.name}: {what} {self.parent_frame} -> {self.child_frame}'

    def clear(self) -> None:
        """Nothing of its own to forget (the store clears the edges)."""

    def rebuild(self) -> None:
        """Its configuration changed: the TF edges it owns take the new options."""
        self._views.reconfigure()

    def reconfigure(self, config: SourceConfig) -> int:
        """Take a changed configuration (validated); returns 0 (no samples of its own move)."""
        self.config = config
        self.rebuild()
        return 0

    def time_offset_problem(self, time_offset_ns: int) -> str:
        """A view has no clock of its own (each edge has its own): never a change to check."""
        return ''

    # ---------------------------------------------------------------- queries

    def query(self, t_ns, method: str | None = None, with_twist: bool = False,
              with_covariance: bool = False) -> QueryResult:
        """
        The pose of ``child_frame`` in ``parent_frame`` at ``t_ns``, worst edge's status.

        With ``with_covariance`` the result's ``cov`` is the chain's first-order covariance
        (``core.covariance.chain_covariance``: the links that carry covariances composed, the
        others exact; NaN where none does).

        Raises
        ------
        FrameError
            Unknown or disconnected frames, a frame with two parents or a cycle on the chain.
        PoseInterpError
            The core refused to build an edge's spline for ``method``.
        """
        notes: list[str] = []
        graph, steps = self._steps(notes)
        if method:
            graph = self._views.graph_with_method(steps, method)
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        result = None
        if 0 < t.shape[0] <= SCALAR_PATH_MAX_STAMPS and not with_twist:
            # the plain-float path, as SourceState.query takes for a few stamps
            rows = [graph.pose_at(self.parent_frame, self.child_frame, stamp)[:3] + (None, None)
                    for stamp in t.tolist()]
            if all(row[2] == st.OK for row in rows):
                result = QueryResult.from_rows(rows, '; '.join(notes))
        if result is None:
            found = graph.lookup(self.parent_frame, self.child_frame, t, with_twist=with_twist)
            result = QueryResult(found.p_xyz, found.q_xyzw, found.status.astype(np.uint8),
                                 found.v_xyz, found.omega_xyz)
            result.message = '; '.join(filter(None, [found.summary(), *notes]))
        if with_covariance:
            result.cov = chain_covariance(graph.chain(self.parent_frame, self.child_frame), t)
        return result

    def samples_between(self, start_ns: int, end_ns: int):
        """
        The chain at the stamps of its dynamic edges' samples within ``[start_ns, end_ns]``.

        Where every edge has a pose (a one-edge chain gives that edge's samples).
        """
        splines = self._dynamic()
        empty = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 4)))
        span = self._span()
        if span is None:
            return empty
        lo, hi = max(span[0], start_ns), min(span[1], end_ns)
        stamps = [s.samples(lo, hi)[0] for s in splines]
        t = np.unique(np.concatenate(stamps)) if stamps else np.zeros(0, dtype=np.int64)
        if not t.size:
            return empty
        found = self.query(t)
        ok = found.status == st.OK
        return t[ok], found.p[ok], found.q[ok]


class TfTree:
    """The edges of ``/tf`` and ``/tf_static``, as one ``FrameGraph``; see the module notes."""

    def __init__(self, tf_method: str, edge_methods: dict[tuple[str, str], str],
                 limits: TfLimits | None = None) -> None:
        self.graph = FrameGraph()
        self.edges: dict[tuple[str, str], TfEdge] = {}
        self.refused: dict[str, RefusedEdge] = {}
        self.refused_count = 0
        #: transforms the tree dropped before any edge took them (a refused edge, a budget)
        self.drops: Counter[str] = Counter()
        #: the last of those drops, for diagnostics
        self.last_drop = ''
        #: dynamic edges forgotten since the start (stale, or freed by a reset)
        self.forgotten = 0
        #: static edges (counted as they come: diagnostics asks twice a second, and a count
        #: over the edges was O(frames) under the lock)
        self.n_static = 0
        self.limits = limits or TfLimits()
        self._kept: dict[TfEdge, None] = {}  # the edges with samples, which ``sync`` looks after
        # the dynamic edges nobody needs, least recently arrived first: the stale ones to forget
        self._unused: OrderedDict[tuple[str, str], TfEdge] = OrderedDict()
        #: children whose edge the graph changed since ``FrameViews`` last took them, and how
        #: many edges were removed in all (a removal makes the chains' graph start afresh)
        self.changes: list[str] = []
        self.removed = 0
        self.track_changes = True
        self.tf_method = tf_method
        self.edge_methods = edge_methods
        # made now, not inside the first /tf message's first step (it imports the methods)
        _placeholder()

    def method_of(self, key: tuple[str, str]) -> str:
        return self.edge_methods.get(key, self.tf_method)

    def sync(self) -> None:
        """Point the graph at each kept edge's current spline (a clear or rebuild makes one)."""
        for edge in self._kept:
            if edge.state is not None and edge.in_graph is not edge.state.curve:
                self.graph.set_dynamic(edge.parent, edge.child, edge.state.curve)
                edge.in_graph = edge.state.curve
                self._changed(edge.child)

    def _changed(self, child: str) -> None:
        if not self.track_changes:
            return
        self.changes.append(child)
        if len(self.changes) > CHANGES_MAX:
            # nobody asked for the chains' graph for long: it starts afresh when asked
            self.changes.clear()
            self.removed += 1

    def _drop(self, reason: str, text: str) -> AddResult:
        self.drops[reason] += 1
        self.last_drop = f'{reason}: {text}'
        return AddResult(False, reason, detail=text)

    def _budget_drop(self, reason: str, batch: TfBatch | None, text) -> AddResult:
        """A budget's drop; within a message, only the first one's ``text()`` is built."""
        if batch is None:
            return self._drop(reason, text())
        self.drops[reason] += 1
        batch.budget_drops[reason] += 1
        if not batch.first_drop:
            batch.first_drop = self.last_drop = f'{reason}: {text()}'
        return _BUDGET_RESULTS[reason]

    def add(self, parent: str, child: str, t_ns: int, p, q, static: bool,
            batch: TfBatch | None = None):
        """
        One transform from ``/tf`` (``static`` False) or ``/tf_static``.

        O(1) for a known edge; a new edge costs O(1) too unless its child is already in the
        tree (then a walk up the parent's ancestry checks for a cycle).

        Returns
        -------
        tuple of (TfEdge or None, AddResult, bool)
            The edge (None when refused), what became of the sample, and whether the tree's
            shape changed (a new edge, or one turned static).
        """
        parent, child = frame_name(parent), frame_name(child)
        key = (parent, child)
        edge = self.edges.get(key)
        changed = False
        now_s = batch.now_s if batch is not None else time.monotonic()
        if edge is None:
            graph = self.graph
            new = (not graph.has_frame(parent)) + (not graph.has_frame(child))
            if new:
                limits = self.limits
                if batch is not None and (batch.new_frames + new
                                          > limits.max_new_frames_per_message):
                    return None, self._budget_drop(DROP_MESSAGE_BUDGET, batch, lambda: (
                        f'the edge {edge_name(parent, child)} would add {new} frame(s) beyond '
                        f'the {limits.max_new_frames_per_message} new frames one message may '
                        f'add (tf_max_new_frames_per_message)')), False
                if graph.n_frames + new > limits.max_frames:
                    return None, self._budget_drop(DROP_FRAME_BUDGET, batch, lambda: (
                        f'the edge {edge_name(parent, child)} would add {new} frame(s) to the '
                        f'{graph.n_frames} the tree holds, beyond tf_max_frames = '
                        f'{limits.max_frames}')), False
            edge = TfEdge(parent, child)
            try:
                if static:
                    p_ok, q_ok = check_pose(p, q, f' on edge {edge.name}')
                    graph.set_static(parent, child, p_ok, q_ok, stamp_ns=t_ns)
                else:
                    graph.set_dynamic(parent, child, _placeholder())
            except FrameError as err:
                self.refused_count += 1
                if isinstance(err, FrameParentConflictError):
                    text = (f'/tf rejected the edge {edge.name}: frame {child!r} has two parents '
                            f'on /tf: {graph.parent_of(child)!r} (kept) and {parent!r} '
                            f'(refused)')
                else:
                    text = f'/tf rejected the edge {edge.name}: {err}'
                _remember(self.refused, graph, parent, child, err, text, now_s, False)
                return None, self._drop(DROP_TREE_CONFLICT, str(err)), False
            except PoseInterpError as err:
                return None, self._drop('bad_transform', str(err)), False
            if batch is not None:
                batch.new_frames += new
            self.edges[key] = edge
            self._changed(child)
            changed = True
            if static:
                edge.static, edge.static_stamp_ns = True, int(t_ns)
                self.n_static += 1
                edge.received += 1
                return edge, AddResult(True), changed
        edge.received += 1
        edge.arrived_s = now_s
        if static:
            if not edge.static:
                # As offline (io.tf_tree): an edge seen on /tf is dynamic, whatever
                # /tf_static also says about it.
                edge.drops[DROP_ALSO_STATIC] += 1
                return edge, AddResult(False, DROP_ALSO_STATIC,
                                       detail=f'edge {edge.name} is dynamic (/tf); its '
                                              f'/tf_static transform at t_ns={t_ns} is '
                                              f'ignored'), changed
            try:
                p_ok, q_ok = check_pose(p, q, f' on edge {edge.name}')
            except PoseInterpError as err:
                edge.drops['bad_transform'] += 1
                return edge, AddResult(False, 'bad_transform', detail=str(err)), changed
            self.graph.set_static(parent, child, p_ok, q_ok, stamp_ns=t_ns)
            self._changed(child)
            edge.static_stamp_ns = int(t_ns)
            return edge, AddResult(True), changed
        if edge.static:
            edge.static, edge.static_stamp_ns = False, None
            self.n_static -= 1
            self.graph.set_dynamic(parent, child, _placeholder())
            self._changed(child)
            edge.in_graph = None
            changed = True
        if edge.state is None:
            unused = self._unused
            if key in unused:
                unused.move_to_end(key)
            else:
                unused[key] = edge
            edge.add_pending(int(t_ns), p, q)
            return edge, AddResult(True), changed
        result = edge.state.add(t_ns, p, q)
        if result.accepted:
            edge.last_sample_s = time.monotonic()
        return edge, result, changed

    def keep(self, edge: TfEdge, config: SourceConfig) -> None:
        """Start keeping ``edge``'s samples with ``config``, seeded from its pending tail."""
        edge.state = SourceState(config)
        for t_ns, p, q in edge.pending:
            if edge.state.add(t_ns, p, q).accepted:
                edge.last_sample_s = time.monotonic()
        edge.clear_pending()
        self._unused.pop((edge.parent, edge.child), None)
        self.graph.set_dynamic(edge.parent, edge.child, edge.state.curve)
        self._changed(edge.child)
        edge.in_graph = edge.state.curve
        self._kept[edge] = None

    def release(self, edge: TfEdge) -> None:
        """Stop keeping ``edge``'s samples (no source needs it any more)."""
        edge.state = None
        edge.in_graph = None
        self.graph.set_dynamic(edge.parent, edge.child, _placeholder())
        self._changed(edge.child)
        self._kept.pop(edge, None)
        # forgotten counting from now: until now a source needed it
        edge.arrived_s = time.monotonic()
        self._unused[(edge.parent, edge.child)] = edge

    def remove(self, edge: TfEdge) -> None:
        """Forget ``edge``, and the frames only it named."""
        key = (edge.parent, edge.child)
        self.graph.remove_edge(edge.parent, edge.child)
        del self.edges[key]
        if edge.static:  # (the tree forgets dynamic edges only: defensive)
            self.n_static -= 1
        self._unused.pop(key, None)
        self._kept.pop(edge, None)
        for frame in key:
            if frame in self.refused and not self.graph.has_frame(frame):
                del self.refused[frame]
        self.removed += 1
        self.forgotten += 1

    def forget_stale(self, now_s: float | None = None, max_edges: int = FORGET_STEP) -> int:
        """
        Forget up to ``max_edges`` dynamic edges unused and silent for ``forget_after_s``.

        The unused edges are kept in order of their last transform, so the sweep looks at the
        stale ones only: O(1) per edge forgotten. Refusal notes as old are dropped too.

        Returns
        -------
        int
            How many edges were forgotten.
        """
        now_s = time.monotonic() if now_s is None else now_s
        limit = now_s - self.limits.forget_after_s
        gone = 0
        unused = self._unused
        while unused and gone < max_edges:
            key, edge = next(iter(unused.items()))
            if edge.arrived_s > limit:
                break
            if edge.users or edge.state is not None:  # needed again: not stale (defensive)
                del unused[key]
                continue
            self.remove(edge)
            gone += 1
        if self.refused:
            for frame in [f for f, r in self.refused.items() if r.last_s <= limit]:
                del self.refused[frame]
        return gone

    def clear(self) -> None:
        """
        Forget every dynamic edge that no source needs, and the needed ones' samples.

        Static edges stay (as in tf2: a latched ``/tf_static`` would not come again); so do the
        dynamic edges a source needs, without samples (they are a handful, the chains').
        """
        for edge in list(self._unused.values()):
            self.remove(edge)
        for edge in self.edges.values():
            edge.clear_pending()
            if edge.state is not None:
                edge.state.clear()
        self.refused.clear()

    @property
    def n_unused(self) -> int:
        """Dynamic edges that no source needs (they go when stale)."""
        return len(self._unused)


def _remember(refused: dict, graph: FrameGraph, parent: str, child: str, err: FrameError,
              text: str, now_s: float, blocking: bool) -> None:
    """Note a refused edge under the frames it concerns: the child, or every frame of a cycle."""
    frames = [child]
    if not isinstance(err, FrameParentConflictError) and parent in graph:
        frame = parent  # the cycle: from the edge's parent up to its child
        while frame != child and frame not in frames:
            frames.append(frame)
            frame = graph.parent_of(frame)
            if frame is None:
                break
    for frame in frames:
        entry = refused.get(frame)
        if entry is None or entry.text != text:
            if entry is not None and entry.blocking and not blocking:
                continue  # a configuration conflict stays the frame's note
            entry = refused[frame] = RefusedEdge(type(err), text, now_s, blocking)
        entry.count += 1
        entry.last_s = now_s


def _needed(graph: FrameGraph, a: str, b: str):
    """The chain's edges; when it does not resolve yet, the edges above either frame."""
    try:
        # an unknown frame's error lists the tree's frames: not worth building here
        if graph.has_frame(a) and graph.has_frame(b):
            return graph.edges_between(a, b)
    except FrameError:
        pass
    found = []
    for frame in (a, b):
        edge = graph.parent_edge(frame)
        while edge is not None and len(found) <= len(graph):
            found.append(edge)
            edge = graph.parent_edge(edge.parent)
    return tuple(found)


class FrameViews:
    """
    The TF tree, the configured sources' edges, and the ``TF`` and ``chain`` views over them.

    Parameters
    ----------
    configs : iterable of SourceConfig
        Every configured source (validated).
    states : mapping of str to SourceState
        The topic sources' states (a chain uses their splines as edges).
    tf_method : str
    tf_edge_methods : iterable of str
        ``parent->child:method`` items.
    tf_limits : TfLimits, optional
        The tree's budgets and forgetting.

    Costs
        A transform costs O(1) (a new edge too, see ``TfTree.add``). What follows a change of
        the tree's shape costs O(views x chain length), not O(frames): ``resolve`` looks at the
        views' chains only, and the chains' graph takes the TF tree's changes one by one
        (``TfTree.changes``), starting afresh only after edges were removed (stale edges, a
        reset), which the sweeps bound.
    """

    def __init__(self, configs: Iterable[SourceConfig], states, tf_method: str,
                 tf_edge_methods: Iterable[str] = (), tf_limits: TfLimits | None = None) -> None:
        configs = list(configs)
        self.tf = TfTree(tf_method, parse_edge_methods(tf_edge_methods), tf_limits)
        self.views: dict[str, ViewState] = {c.name: ViewState(c, self) for c in configs
                                            if c.type in VIEW_TYPES}
        self.configured: list[tuple[SourceState, str, str]] = []
        self.without_frames: list[str] = []
        for c in configs:
            if c.type in VIEW_TYPES:
                continue
            if c.parent_frame and c.child_frame:
                self.configured.append((states[c.name], frame_name(c.parent_frame),
                                        frame_name(c.child_frame)))
            else:
                self.without_frames.append(c.name)
        self.configured_states = [s for s, _, _ in self.configured]
        self._chain_graph: FrameGraph | None = None
        self._chain_refused: dict[str, RefusedEdge] = {}
        self._chain_curves: list[int] = []
        self._chain_removed = -1
        self._chain_from_tf: set[str] = set()  # children whose chains' edge is the TF tree's
        # children whose TF edge the chains' graph left out (no chain reaches them yet)
        self._chain_deferred: set[str] = set()
        self._needed_keys: dict[tuple[str, str], list[ViewState]] = {}
        self.tf_topics: dict[str, int] = {}
        for view in self.views.values():
            if view.config.type == 'TF':
                topics = view.config.topics
            elif self._chain_needs_tf(view):
                topics = TF_TOPICS
            else:
                continue
            for topic in topics:
                self.tf_topics[topic] = max(self.tf_topics.get(topic, 0), view.config.qos_depth)
        self._tf_views = [v for v in self.views.values() if v.config.type == 'TF'
                          or self._chain_needs_tf(v)]
        self._tf_view_ids = {id(v) for v in self._tf_views}
        self._chain_views = [v for v in self.views.values() if v.is_chain]
        self._chain_frames = {f for v in self._chain_views for f in (v.parent_frame,
                                                                     v.child_frame)}
        self.tf.track_changes = bool(self._chain_views)  # only the chains' graph takes them
        self._chain_given: dict[str, str] = {}

    # ---------------------------------------------------------------- graphs

    def uses_tf(self, view: ViewState) -> bool:
        """Whether ``view`` reads the TF tree (a TF source, or a chain that needs TF edges)."""
        return id(view) in self._tf_view_ids

    def _chain_needs_tf(self, view: ViewState) -> bool:
        if view.config.type != 'chain':
            return False
        graph, refused = self._build_chain_graph(tf=False)
        try:
            graph.chain(view.parent_frame, view.child_frame)
        except FrameError:
            return True
        return bool(refused)

    def _build_chain_graph(self, tf: bool = True):
        graph = FrameGraph()
        refused: dict[str, RefusedEdge] = {}
        given: dict[str, str] = {}
        now_s = time.monotonic()
        for state, parent, child in self.configured:
            what = f'source {state.config.name!r} ({edge_name(parent, child)})'
            try:
                graph.set_dynamic(parent, child, state.curve)
                given[child] = what
            except FrameError as err:
                if child in given:
                    text = (f'frame {child!r} has two parents: {graph.parent_of(child)!r} '
                            f'({given[child]}) and {parent!r} ({what})')
                else:
                    text = f'{what} is left out of the chains: {err}'
                _remember(refused, graph, parent, child, err, text, now_s, True)
        self._chain_from_tf = set()
        if tf:
            self._chain_deferred = set()
            self._chain_given = given
            for edge in self.tf.graph.edges:
                self._chain_take(graph, refused, edge, now_s)
        return graph, refused

    def _chain_take(self, graph: FrameGraph, refused, edge, now_s: float) -> None:
        """Put the TF tree's ``edge`` into the chains' graph unless a configured edge has it."""
        have = graph.parent_edge(edge.child)
        if have is not None and edge.child not in self._chain_from_tf:
            if have.parent != edge.parent:
                text = (f'frame {edge.child!r} has two parents: {have.parent!r} '
                        f'({self._chain_given.get(edge.child, "/tf")}) and {edge.parent!r} '
                        f'(/tf); the /tf edge {edge.name} is left out of the chains')
                _remember(refused, graph, edge.parent, edge.child, FrameParentConflictError(text),
                          text, now_s, False)
            return  # the configured source gives this edge: it wins over /tf
        try:
            if edge.static:
                graph.set_static(edge.parent, edge.child, edge.p_xyz, edge.q_xyzw,
                                 stamp_ns=edge.stamp_ns)
            else:
                graph.set_dynamic(edge.parent, edge.child, edge.spline)
            self._chain_from_tf.add(edge.child)
        except FrameError as err:
            text = f'the /tf edge {edge.name} is left out of the chains: {err}'
            _remember(refused, graph, edge.parent, edge.child, err, text, now_s, False)
            return
        # the edges above it that were left out while no chain could reach them come in now
        deferred = self._chain_deferred
        while edge.parent in deferred:
            deferred.discard(edge.parent)
            edge = self.tf.graph.parent_edge(edge.parent)
            if edge is None:
                return
            self._chain_take(graph, refused, edge, now_s)

    def _chain_defers(self, graph: FrameGraph, child: str) -> bool:
        """
        Whether the TF edge into ``child`` can wait outside the chains' graph.

        A chain walks up from its two frames; a frame that no edge of the graph names yet is on
        no such walk unless it is a chain's own frame. Its TF edge is taken when an edge from it
        is (``_chain_take``): a storm of new leaf frames costs the chains' graph nothing.
        """
        if graph.has_frame(child) or child in self._chain_frames:
            return False
        self._chain_deferred.add(child)
        return True

    def graph_for(self, view: ViewState):
        """``(graph, refused)`` for ``view``: the TF tree, or the chains' graph (synced)."""
        self.tf.sync()
        if view.config.type == 'TF':
            return self.tf.graph, self.tf.refused
        return self._synced_chain_graph()

    def _synced_chain_graph(self):
        tf = self.tf
        curves = [id(s.curve) for s in self.configured_states]
        if self._chain_graph is None or tf.removed != self._chain_removed:
            self._chain_graph, self._chain_refused = self._build_chain_graph()
            self._chain_removed = tf.removed
            self._chain_curves = curves
            tf.changes.clear()
        else:
            graph = self._chain_graph
            if tf.changes:
                now_s = time.monotonic()
                for child in dict.fromkeys(tf.changes):  # each child once, in order
                    edge = tf.graph.parent_edge(child)
                    if edge is not None and not self._chain_defers(graph, child):
                        self._chain_take(graph, self._chain_refused, edge, now_s)
                tf.changes.clear()
            if curves != self._chain_curves:  # a configured source cleared or rebuilt its spline
                for (state, parent, child), old, new in zip(self.configured, self._chain_curves,
                                                            curves):
                    have = graph.parent_edge(child)
                    if (old != new and have is not None and have.parent == parent
                            and child not in self._chain_from_tf):
                        graph.set_dynamic(parent, child, state.curve)
                self._chain_curves = curves
        return self._chain_graph, ChainMap(self._chain_refused, tf.refused)

    def graph_with_method(self, steps, method: str) -> FrameGraph:
        """A graph of just ``steps``' edges, each dynamic one interpolated with ``method``."""
        owners = {id(e.state.curve): e.state for e in self.tf._kept if e.state is not None}
        owners.update({id(s.curve): s for s in self.configured_states})
        graph = FrameGraph()
        for step in steps:
            edge = step.edge
            if edge.static:
                graph.set_static(edge.parent, edge.child, edge.p_xyz, edge.q_xyzw,
                                 stamp_ns=edge.stamp_ns)
                continue
            owner = owners.get(id(edge.spline))
            spline = owner.spline(method) if owner is not None else None
            graph.set_dynamic(edge.parent, edge.child, spline or edge.spline)
        return graph

    def notes(self, refused, frames) -> str:
        """What the answer about ``frames`` should add: refused edges, sources left out."""
        extra = [refused[f].text for f in frames if f in refused]
        if self.without_frames and any(v.is_chain for v in self.views.values()):
            extra.append('sources without parent_frame and child_frame join no chain: '
                         + ', '.join(self.without_frames))
        return ''.join(f'; {text}' for text in extra)

    # ---------------------------------------------------------------- input

    def tf_batch(self) -> TfBatch:
        """A new message's count of new frames (its budget); pass it to each ``add_tf``."""
        return TfBatch()

    def add_tf(self, parent: str, child: str, t_ns: int, p, q, static: bool,
               batch: TfBatch | None = None):
        """
        One transform of ``/tf`` or ``/tf_static``.

        With ``batch`` (one per message, :meth:`tf_batch`), the message's new frames count
        against ``tf_max_new_frames_per_message`` and the views are brought up to date by
        :meth:`end_tf_step`, once per step of the message; without it, at once.

        Returns
        -------
        tuple of (TfEdge or None, AddResult, list of str)
            The edge, what became of the sample, and the views it changed (for the triggers).
        """
        edge, result, changed = self.tf.add(parent, child, t_ns, p, q, static, batch)
        if changed:
            if batch is None:
                self.resolve()
            else:
                batch.changed = True
        if edge is None or not result.accepted or (not edge.static and edge.state is None):
            return edge, result, []
        return edge, result, list(edge.users)

    def add_tf_chunk(self, chunk, static: bool, batch: TfBatch) -> list:
        """
        ``add_tf`` for each transform of ``chunk``, in one call.

        ``chunk`` holds transforms of one message as read, ``(t_ns, p, q, parent, child)``
        each: a storm's thousands cost a loop, not three calls each.

        Returns
        -------
        list of tuple
            ``(parent, child, edge, result, views)`` for the transforms that need more than
            their count: a drop to report, a cleared edge, views to wake; ``result`` is the
            ``FrameError`` of a transform refused for its names. The budgets' drops (their
            message's summary reports them) and what an edge no source needs takes are not
            listed.
        """
        tf = self.tf
        edges, unused = tf.edges, tf._unused
        graph, limits = tf.graph, tf.limits
        has_frame = graph.has_frame
        placeholder = _placeholder()
        now_s = batch.now_s
        out = []
        for t_ns, p, q, parent, child in chunk:
            key = (parent, child)
            edge = edges.get(key)  # a name with a leading '/' takes the long way
            if edge is None and batch.first_drop and parent[:1] not in ('/', '') \
                    and child[:1] not in ('/', ''):
                # the budgets spent: a storm's further new frames are counted here, as
                # TfTree.add would (the first drop's text is the message's already)
                new = (not has_frame(parent)) + (not has_frame(child))
                if new:
                    if batch.new_frames + new > limits.max_new_frames_per_message:
                        reason = DROP_MESSAGE_BUDGET
                    elif graph.n_frames + new > limits.max_frames:
                        reason = DROP_FRAME_BUDGET
                    else:
                        reason = ''
                    if reason:
                        tf.drops[reason] += 1
                        batch.budget_drops[reason] += 1
                        continue
            if (edge is None and not static and parent[:1] not in ('/', '')
                    and child[:1] not in ('/', '') and parent != child and has_frame(parent)
                    and not has_frame(child)
                    and batch.new_frames < limits.max_new_frames_per_message
                    and graph.n_frames < limits.max_frames):
                # a new leaf under a known frame within the budgets (a storm's frames):
                # TfTree.add's work inline; a new frame closes no cycle and has no parent yet
                edge = TfEdge(parent, child)
                graph.add_leaf(parent, child, placeholder)
                batch.new_frames += 1
                edges[key] = edge
                tf._changed(child)
                batch.changed = True
                edge.received = 1
                edge.arrived_s = now_s
                unused[key] = edge
                edge.add_pending(int(t_ns), p, q)
                continue
            if (edge is not None and edge.state is None and not static and not edge.static):
                # the common case: a transform of a known dynamic edge that no source needs
                edge.received += 1
                edge.arrived_s = now_s
                if key in unused:
                    unused.move_to_end(key)
                else:
                    unused[key] = edge
                edge.add_pending(t_ns, p, q)
                continue
            try:
                edge, result, changed = tf.add(parent, child, t_ns, p, q, static, batch)
            except FrameError as err:  # an empty frame name: this transform only
                out.append((parent, child, None, err, None))
                continue
            if changed:
                batch.changed = True
            if result.accepted:
                if (edge.static or edge.state is not None) and (edge.users or result.cleared):
                    out.append((parent, child, edge, result, list(edge.users)))
            elif not result.held and result.reason not in BUDGET_DROPS:
                out.append((parent, child, edge, result, None))
        return out

    def end_tf_step(self, batch: TfBatch) -> None:
        """After a step of a message's transforms: the views take the tree's new shape."""
        if batch.changed:
            batch.changed = False
            self.resolve()

    def end_tf_message(self, batch: TfBatch) -> str:
        """
        After a message's last step: its budget drops in one line ('' when none).

        The tree's ``last_drop`` (diagnostics) becomes that line.
        """
        if not batch.budget_drops:
            return ''
        counts = ', '.join(f'{reason} {n}' for reason, n in batch.budget_drops.items())
        text = (f'{sum(batch.budget_drops.values())} transform(s) of one message dropped '
                f'({counts}); the first: {batch.first_drop}')
        self.tf.last_drop = text
        return text

    def views_using_source(self, name: str) -> list[str]:
        """The chain views whose chain has source ``name`` as an edge (for the triggers)."""
        return [view.config.name for view in self._chain_views
                if any(isinstance(part, SourceState) and part.config.name == name
                       for part in view._parts())]

    def resolve(self) -> None:
        """
        Recompute which TF edges each view needs; start keeping the newly needed ones.

        O(views x chain length): only the edges some view needed before or needs now are
        looked at.
        """
        self.tf.sync()
        users: dict[tuple[str, str], list[ViewState]] = {}
        for view in self._tf_views:
            graph = self.tf.graph if view.config.type == 'TF' else self.graph_for(view)[0]
            keys = []
            for edge in _needed(graph, view.parent_frame, view.child_frame):
                key = (edge.parent, edge.child)
                tf_edge = self.tf.edges.get(key)
                if tf_edge is not None and ((edge.static and tf_edge.static)
                                            or edge.spline is tf_edge.curve):
                    keys.append(key)
                    users.setdefault(key, []).append(view)
            view.tf_needed = tuple(keys)
        edges = self.tf.edges
        for key in self._needed_keys.keys() - users.keys():
            edge = edges.get(key)
            if edge is None:
                continue
            edge.users = ()
            if edge.state is not None:  # needed only while the tree was filling in
                self.tf.release(edge)
        for key, views in users.items():
            edge = edges[key]
            edge.users = [v.config.name for v in views]
            if edge.static:
                continue
            config = self._edge_config(key, views)
            if edge.state is None:
                self.tf.keep(edge, config)
            elif edge.state.config != config:  # its users changed as the tree filled in
                edge.state.config = config
                edge.state.rebuild()
        self._needed_keys = users

    def _edge_config(self, key, users: list[ViewState]) -> SourceConfig:
        owner = users[0].config
        # A TF edge is on the clock of its own header stamps: no source's time offset applies.
        return replace(owner, name=edge_name(*key), method=self.tf.method_of(key),
                       window_s=max(v.config.window_s for v in users), time_offset_s=0.0)

    def reconfigure(self) -> None:
        """A view's options changed: every kept edge takes its owners' options again."""
        for key, views in self._needed_keys.items():
            edge = self.tf.edges.get(key)
            users = [self.views[n] for n in edge.users if n in self.views] if edge else []
            if edge is None or edge.state is None or not users:
                continue
            edge.state.config = self._edge_config(key, users)
            edge.state.rebuild()

    def forget_stale(self, now_s: float | None = None) -> int:
        """Forget a bounded step of stale unused TF edges (call under the lock, periodically)."""
        gone = self.tf.forget_stale(now_s)
        if gone:
            self.resolve()
        return gone

    def clear(self) -> None:
        """Forget every TF edge no source needs and the needed ones' samples (static stay)."""
        self.tf.clear()
        self.resolve()

    def kept_edges(self) -> list[TfEdge]:
        """The TF edges some view needs, for diagnostics."""
        edges = self.tf.edges
        return [edges[key] for key in self._needed_keys if key in edges]


def views_factory(tf_method: str = 'spline', tf_edge_methods: Iterable[str] = (),
                  tf_limits: TfLimits | None = None):
    """The ``views`` argument of ``SourceStore``: ``FrameViews`` with these TF edge methods."""
    def make(configs, states) -> FrameViews:
        return FrameViews(configs, states, tf_method, tf_edge_methods, tf_limits)
    return make
