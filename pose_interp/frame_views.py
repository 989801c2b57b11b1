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

Errors
    An edge that would give a frame a second parent, or close a cycle, is refused and remembered;
    a view whose chain touches that frame answers with the error instead of choosing (the core's
    ``FrameParentConflictError``, ``FrameCycleError``), and so do unknown and disconnected frames.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import replace
import math
import time

import numpy as np

from pose_interp.config import SourceConfig
from pose_interp.core import status as st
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
TF_TOPICS = ('/tf', '/tf_static')


class TfEdge:
    """One edge of the TF tree: its kind, its samples once needed, what arrived and was dropped."""

    def __init__(self, parent: str, child: str) -> None:
        self.parent = parent
        self.child = child
        self.name = edge_name(parent, child)
        self.static = False
        self.static_stamp_ns: int | None = None
        self.state: SourceState | None = None
        self.pending: deque = deque(maxlen=TF_PENDING_SAMPLES)
        # What the graph holds for a dynamic edge nobody needs: a spline with no sample.
        self.placeholder = PoseSpline((), (), ())
        self.in_graph = None  # the spline the graph holds for it, once kept
        self.received = 0
        self.drops: Counter[str] = Counter()
        self.last_sample_s: float | None = None
        self.users: list[str] = []

    @property
    def curve(self):
        """The spline the graph should hold for this dynamic edge."""
        return self.placeholder if self.state is None else self.state.curve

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

    def _steps(self):
        """The chain's steps in its graph (synced), or raise the FrameError that stops it."""
        graph, refused = self._views.graph_for(self)
        try:
            steps = graph.chain(self.parent_frame, self.child_frame)
        except FrameError as err:
            raise type(err)(f'{self.config.type} {self.parent_frame} -> {self.child_frame}: '
                            f'{err}' + self._views.notes(refused, (self.parent_frame,
                                                          self.child_frame))) from err
        for step in steps:
            for frame in (step.edge.parent, step.edge.child):
                entry = refused.get(frame)
                # a second parent matters where the chain uses the frame's (kept) parent edge;
                # a cycle wherever the chain touches one of its frames
                if entry is not None and (entry[0] is not FrameParentConflictError
                                          or frame == step.edge.child):
                    cls, text = entry
                    raise cls(f'{self.config.type} {self.parent_frame} -> {self.child_frame}: '
                              f'{text}; the node does not choose, so no chain passes through '
                              f'frame {frame!r}')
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

    def query(self, t_ns, method: str | None = None, with_twist: bool = False) -> QueryResult:
        """
        The pose of ``child_frame`` in ``parent_frame`` at ``t_ns``, worst edge's status.

        Raises
        ------
        FrameError
            Unknown or disconnected frames, a frame with two parents or a cycle on the chain.
        PoseInterpError
            The core refused to build an edge's spline for ``method``.
        """
        graph, steps = self._steps()
        if method:
            graph = self._views.graph_with_method(steps, method)
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        if 0 < t.shape[0] <= SCALAR_PATH_MAX_STAMPS and not with_twist:
            # the plain-float path, as SourceState.query takes for a few stamps
            rows = [graph.pose_at(self.parent_frame, self.child_frame, stamp)[:3] + (None, None)
                    for stamp in t.tolist()]
            if all(row[2] == st.OK for row in rows):
                return QueryResult.from_rows(rows)
        found = graph.lookup(self.parent_frame, self.child_frame, t, with_twist=with_twist)
        result = QueryResult(found.p_xyz, found.q_xyzw, found.status.astype(np.uint8),
                             found.v_xyz, found.omega_xyz)
        result.message = found.summary()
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

    def __init__(self, tf_method: str, edge_methods: dict[tuple[str, str], str]) -> None:
        self.graph = FrameGraph()
        self.edges: dict[tuple[str, str], TfEdge] = {}
        self.refused: dict[str, tuple[type, str]] = {}
        self.refused_count = 0
        self._kept: list[TfEdge] = []  # the edges with samples, which ``sync`` looks after
        self.tf_method = tf_method
        self.edge_methods = edge_methods

    def method_of(self, key: tuple[str, str]) -> str:
        return self.edge_methods.get(key, self.tf_method)

    def sync(self) -> None:
        """Point the graph at each kept edge's current spline (a clear or rebuild makes one)."""
        for edge in self._kept:
            if edge.state is not None and edge.in_graph is not edge.state.curve:
                self.graph.set_dynamic(edge.parent, edge.child, edge.state.curve)
                edge.in_graph = edge.state.curve

    def add(self, parent: str, child: str, t_ns: int, p, q, static: bool):
        """
        One transform from ``/tf`` (``static`` False) or ``/tf_static``.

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
        if edge is None:
            edge = TfEdge(parent, child)
            try:
                if static:
                    p_ok, q_ok = check_pose(p, q, f' on edge {edge.name}')
                    self.graph.set_static(parent, child, p_ok, q_ok, stamp_ns=t_ns)
                else:
                    self.graph.set_dynamic(parent, child, edge.placeholder)
            except FrameError as err:
                self.refused_count += 1
                if isinstance(err, FrameParentConflictError):
                    text = (f'frame {child!r} has two parents on /tf: '
                            f'{self.graph.parent_of(child)!r} (kept) and {parent!r} (the edge '
                            f'{edge.name}, refused)')
                else:
                    text = f'/tf refused the edge {edge.name}: {err}'
                _remember(self.refused, self.graph, parent, child, err, text)
                return None, AddResult(False, DROP_TREE_CONFLICT, detail=str(err)), False
            except PoseInterpError as err:
                return None, AddResult(False, 'bad_transform', detail=str(err)), False
            self.edges[key] = edge
            changed = True
            if static:
                edge.static, edge.static_stamp_ns = True, int(t_ns)
                edge.received += 1
                return edge, AddResult(True), changed
        edge.received += 1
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
            edge.static_stamp_ns = int(t_ns)
            return edge, AddResult(True), changed
        if edge.static:
            edge.static, edge.static_stamp_ns = False, None
            self.graph.set_dynamic(parent, child, edge.placeholder)
            edge.in_graph = None
            changed = True
        if edge.state is None:
            edge.pending.append((int(t_ns), tuple(p), tuple(q)))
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
        edge.pending.clear()
        self.graph.set_dynamic(edge.parent, edge.child, edge.state.curve)
        edge.in_graph = edge.state.curve
        self._kept.append(edge)

    def release(self, edge: TfEdge) -> None:
        """Stop keeping ``edge``'s samples (no source needs it any more)."""
        edge.state = None
        edge.in_graph = None
        self.graph.set_dynamic(edge.parent, edge.child, edge.placeholder)
        self._kept.remove(edge)

    def clear(self) -> None:
        """Forget every dynamic edge's samples; static edges stay (as in tf2)."""
        for edge in self.edges.values():
            edge.pending.clear()
            if edge.state is not None:
                edge.state.clear()


def _remember(refused: dict, graph: FrameGraph, parent: str, child: str, err: FrameError,
              text: str) -> None:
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
        refused.setdefault(frame, (type(err), text))


def _needed(graph: FrameGraph, a: str, b: str):
    """The chain's edges; when it does not resolve yet, the edges above either frame."""
    try:
        return graph.edges_between(a, b)
    except FrameError:
        found = []
        for frame in (a, b):
            while frame in graph and graph.parent_of(frame) is not None:
                parent = graph.parent_of(frame)
                found.append(graph.edge(parent, frame))
                frame = parent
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
    """

    def __init__(self, configs: Iterable[SourceConfig], states, tf_method: str,
                 tf_edge_methods: Iterable[str] = ()) -> None:
        configs = list(configs)
        self.tf = TfTree(tf_method, parse_edge_methods(tf_edge_methods))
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
        self._chain_key = None
        self._chain_graph: FrameGraph | None = None
        self._chain_refused: dict[str, tuple[type, str]] = {}
        self._state_of_spline: dict[int, SourceState] = {}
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
        self._chain_views = [v for v in self.views.values() if v.is_chain]

    # ---------------------------------------------------------------- graphs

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
        refused: dict[str, tuple[type, str]] = {}
        given: dict[str, str] = {}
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
                _remember(refused, graph, parent, child, err, text)
        if tf:
            for edge in self.tf.graph.edges:
                have = graph.parent_of(edge.child) if edge.child in graph else None
                if have == edge.parent:
                    continue  # the configured source gives this edge: it wins over /tf
                try:
                    if edge.static:
                        graph.set_static(edge.parent, edge.child, edge.p_xyz, edge.q_xyzw,
                                         stamp_ns=edge.stamp_ns)
                    else:
                        graph.set_dynamic(edge.parent, edge.child, edge.spline)
                except FrameError as err:
                    if isinstance(err, FrameParentConflictError):
                        text = (f'frame {edge.child!r} has two parents: '
                                f'{graph.parent_of(edge.child)!r} '
                                f'({given.get(edge.child, "/tf")}) and {edge.parent!r} (/tf)')
                    else:
                        text = f'the /tf edge {edge.name} is left out of the chains: {err}'
                    _remember(refused, graph, edge.parent, edge.child, err, text)
            for child, item in self.tf.refused.items():
                refused.setdefault(child, item)
        return graph, refused

    def graph_for(self, view: ViewState):
        """``(graph, refused)`` for ``view``: the TF tree, or the chains' graph (synced)."""
        self.tf.sync()
        if view.config.type == 'TF':
            return self.tf.graph, self.tf.refused
        key = (self.tf.graph.version,) + tuple(id(s.curve) for s in self.configured_states)
        if key != self._chain_key:
            self._chain_graph, self._chain_refused = self._build_chain_graph()
            self._chain_key = key
        return self._chain_graph, self._chain_refused

    def graph_with_method(self, steps, method: str) -> FrameGraph:
        """A graph of just ``steps``' edges, each dynamic one interpolated with ``method``."""
        owners = {id(e.state.curve): e.state for e in self.tf.edges.values()
                  if e.state is not None}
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
        extra = [refused[f][1] for f in frames if f in refused]
        if self.without_frames and any(v.is_chain for v in self.views.values()):
            extra.append('sources without parent_frame and child_frame join no chain: '
                         + ', '.join(self.without_frames))
        return ''.join(f'; {text}' for text in extra)

    # ---------------------------------------------------------------- input

    def add_tf(self, parent: str, child: str, t_ns: int, p, q, static: bool):
        """
        One transform of ``/tf`` or ``/tf_static``.

        Returns
        -------
        tuple of (TfEdge or None, AddResult, list of str)
            The edge, what became of the sample, and the views it changed (for the triggers).
        """
        edge, result, changed = self.tf.add(parent, child, t_ns, p, q, static)
        if changed:
            self.resolve()
        if edge is None or not result.accepted or (not edge.static and edge.state is None):
            return edge, result, []
        return edge, result, list(edge.users)

    def views_using_source(self, name: str) -> list[str]:
        """The chain views whose chain has source ``name`` as an edge (for the triggers)."""
        return [view.config.name for view in self._chain_views
                if any(isinstance(part, SourceState) and part.config.name == name
                       for part in view._parts())]

    def resolve(self) -> None:
        """Recompute which TF edges each view needs; start keeping the newly needed ones."""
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
        for key, edge in self.tf.edges.items():
            edge.users = [v.config.name for v in users.get(key, ())]
            if edge.static:
                continue
            if key not in users:
                if edge.state is not None:  # needed only while the tree was filling in
                    self.tf.release(edge)
                continue
            config = self._edge_config(key, users[key])
            if edge.state is None:
                self.tf.keep(edge, config)
            elif edge.state.config != config:  # its users changed as the tree filled in
                edge.state.config = config
                edge.state.rebuild()

    def _edge_config(self, key, users: list[ViewState]) -> SourceConfig:
        owner = users[0].config
        # A TF edge is on the clock of its own header stamps: no source's time offset applies.
        return replace(owner, name=edge_name(*key), method=self.tf.method_of(key),
                       window_s=max(v.config.window_s for v in users), time_offset_s=0.0)

    def reconfigure(self) -> None:
        """A view's options changed: every kept edge takes its owners' options again."""
        for key, edge in self.tf.edges.items():
            users = [self.views[n] for n in edge.users if n in self.views]
            if edge.state is None or not users:
                continue
            edge.state.config = self._edge_config(key, users)
            edge.state.rebuild()

    def clear(self) -> None:
        """Forget every TF edge's samples (static edges stay)."""
        self.tf.clear()

    def kept_edges(self) -> list[TfEdge]:
        """The TF edges some view needs, for diagnostics."""
        return [e for e in self.tf.edges.values() if e.users]


def views_factory(tf_method: str = 'spline', tf_edge_methods: Iterable[str] = ()):
    """The ``views`` argument of ``SourceStore``: ``FrameViews`` with these TF edge methods."""
    def make(configs, states) -> FrameViews:
        return FrameViews(configs, states, tf_method, tf_edge_methods)
    return make
