"""
A tree of frames joined by edges, and lookups that walk it as tf2 does.

Edges
    An edge ``parent -> child`` holds the pose of the child in the parent
    (``p_parent_child``, ``q_parent_child``), either *static* (one exact transform, valid at every
    stamp, zero velocity) or *dynamic* (a ``PoseSpline`` with its own method and policies, owned
    by the caller: appends and trims to it are seen by the next lookup). Every frame has at most
    one parent, and no frame is its own ancestor: an edge that would break either is refused
    (``FrameParentConflictError``, ``FrameCycleError``). Frame names lose a leading ``'/'`` as in
    tf2. Setting an edge that exists (same parent and child) replaces it.

Lookups
    ``lookup(target_frame, source_frame, t_ns)`` has tf2's ``lookupTransform(target, source)``
    argument order and meaning: it gives the pose of ``source_frame`` in ``target_frame``
    (``p_target_source``, ``q_target_source``: it takes source-frame quantities into the target
    frame). The chain runs from the target up to the common ancestor (each of those edges is
    inverted) and down to the source, and the steps' poses are composed at each stamp.

Statuses (``pose_interp.core.status``), per stamp
    The worst of the chain's edges, ranked ``OK < EXTRAPOLATED < OUT_OF_RANGE = IN_GAP <
    NO_DATA`` (``STATUS_RANK``); on a tie the edge nearest the target limits. Static edges are
    always OK. The lookup says which edge limited each stamp (``FrameLookup.limiting``) and
    ``FrameLookup.message`` names it. Only OK and EXTRAPOLATED stamps get a pose; the others are
    NaN rows.

Velocities (``with_twist=True``)
    ``v`` is the time derivative of ``p_target_source`` (the velocity of the source origin
    relative to the target frame) and ``omega`` the angular velocity of the source relative to
    the target (``dR_target_source/dt = hat(omega) R_target_source``), both in target-frame
    coordinates: the convention of ``PoseSpline.velocity(frame='parent')``, to which a
    one-edge chain reduces. For source-frame coordinates rotate both by ``R_target_source^T``.
    Each edge contributes its spline's velocity (static edges zero); ``compose_twists`` and
    ``invert_twists`` carry them along the chain (their docstrings derive the rules).
"""

from __future__ import annotations

import dataclasses
import heapq
import math

import numpy as np

from pose_interp.core import so3
from pose_interp.core.errors import (
    ConfigError,
    DisconnectedFramesError,
    FrameCycleError,
    FrameError,
    FrameParentConflictError,
    InvalidPositionError,
    ShapeError,
    UnknownFrameError,
)
from pose_interp.core.methods import known_methods
from pose_interp.core.spline import PoseSpline, _stamps
from pose_interp.core.status import EXTRAPOLATED, IN_GAP, NO_DATA, OK, OUT_OF_RANGE, status_name

#: Severity of each status when a chain's edges disagree (higher is worse).
STATUS_RANK = {OK: 0, EXTRAPOLATED: 1, OUT_OF_RANGE: 2, IN_GAP: 2, NO_DATA: 3}
#: How ``edge_name`` joins the two frames in messages; ``parse_edge_name`` accepts it too.
EDGE_ARROW = '->'
#: ``lookup`` answers up to this many stamps (without the twist) one by one on the plain-float
#: path of ``pose_at``: for a few stamps numpy's per-call overhead costs more than the arithmetic
#: (``benchmarks/bench_frames.py``).
SCALAR_LOOKUP_MAX_STAMPS = 8
#: Error messages list at most this many known frames.
LISTED_FRAMES = 12

_NS_PER_S = 1_000_000_000
# Status code -> rank as a lookup table over the codes (0..NO_DATA).
_RANK_TABLE = np.array([STATUS_RANK[c] for c in range(NO_DATA + 1)], dtype=np.int8)


# ---------------------------------------------------------------------------- pose algebra

def compose_poses(p_a_b, q_a_b, p_b_c, q_b_c):
    """
    ``X_a_c = X_a_b * X_b_c``: ``q_a_c = q_a_b q_b_c``, ``p_a_c = p_a_b + R_a_b p_b_c``.

    Arrays ``(..., 3)`` and ``(..., 4)`` (xyzw); they broadcast.
    """
    return (np.asarray(p_a_b, dtype=np.float64) + so3.rotate(q_a_b, p_b_c),
            so3.compose(q_a_b, q_b_c))


def invert_poses(p_a_b, q_a_b):
    """``X_b_a = X_a_b^-1``: ``q_b_a = q_a_b^*``, ``p_b_a = -R_b_a p_a_b``."""
    q_b_a = so3.inverse(q_a_b)
    return -so3.rotate(q_b_a, p_a_b), q_b_a


def compose_twists(p_a_b, q_a_b, v_a_b, w_a_b, p_b_c, v_b_c, w_b_c):
    """
    Velocity of ``X_a_c = X_a_b * X_b_c`` from the velocities of its two factors.

    Each twist is in the coordinates of its pose's first frame: ``v_a_b = d p_a_b / dt`` and
    ``dR_a_b/dt = hat(w_a_b) R_a_b`` (in a); ``v_b_c``, ``w_b_c`` likewise in b. From
    ``R_a_c = R_a_b R_b_c``::

        dR_a_c/dt = hat(w_a_b) R_a_b R_b_c + R_a_b hat(w_b_c) R_b_c
                  = hat(w_a_b + R_a_b w_b_c) R_a_c

    and from ``p_a_c = p_a_b + R_a_b p_b_c``::

        v_a_c = v_a_b + w_a_b x (R_a_b p_b_c) + R_a_b v_b_c

    Returns
    -------
    v_a_c, w_a_c : numpy.ndarray, shape (..., 3)
        In a coordinates.
    """
    r = so3.rotate(q_a_b, p_b_c)
    v = np.asarray(v_a_b, dtype=np.float64) + so3.cross(w_a_b, r) + so3.rotate(q_a_b, v_b_c)
    w = np.asarray(w_a_b, dtype=np.float64) + so3.rotate(q_a_b, w_b_c)
    return v, w


def invert_twists(p_a_b, q_a_b, v_a_b, w_a_b):
    """
    Velocity of ``X_b_a = X_a_b^-1`` (in b coordinates) from that of ``X_a_b`` (in a).

    ``R_b_a = R_a_b^T`` gives ``dR_b_a/dt = -R_b_a hat(w_a_b) = hat(-R_b_a w_a_b) R_b_a``, so
    ``w_b_a = -R_b_a w_a_b``; differentiating ``p_b_a = -R_b_a p_a_b`` gives
    ``v_b_a = w_b_a x p_b_a - R_b_a v_a_b``.

    Returns
    -------
    v_b_a, w_b_a : numpy.ndarray, shape (..., 3)
    """
    p_b_a, q_b_a = invert_poses(p_a_b, q_a_b)
    w = -so3.rotate(q_b_a, w_a_b)
    v = so3.cross(w, p_b_a) - so3.rotate(q_b_a, v_a_b)
    return v, w


# Plain-float steps for one stamp (numpy's per-call overhead dwarfs 4-vector arithmetic).

def _invert(p, q):
    qi = (-q[0], -q[1], -q[2], q[3])
    r = so3.rotate_tuple(qi, p)
    return (-r[0], -r[1], -r[2]), qi


def _pose_one(steps, t: int):
    """``(p, q, status, k)`` at one stamp in plain floats; ``k``: the limiting step or -1."""
    p, q = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    worst, worst_rank, worst_k = OK, 0, -1
    for k, step in enumerate(steps):
        edge = step.edge
        if edge.static:
            ps, qs = edge.p_xyz, edge.q_xyzw
        else:
            ps, qs, s = edge.spline.pose_at(t)
            rank = STATUS_RANK[s]
            if rank > worst_rank:
                worst, worst_rank, worst_k = s, rank, k
        if step.inverted:
            ps, qs = _invert(ps, qs)
        r = so3.rotate_tuple(q, ps)
        p = (p[0] + r[0], p[1] + r[1], p[2] + r[2])
        q = so3.compose_tuple(q, qs)
    if worst_k >= 0 and worst != EXTRAPOLATED:
        p, q = (math.nan,) * 3, (math.nan,) * 4
    return p, q, worst, worst_k


# ---------------------------------------------------------------------------- names

def frame_name(name) -> str:
    """
    A frame name as the tree keys it: a leading ``'/'`` dropped (tf2 does the same).

    Raises
    ------
    FrameError
        The name is not a string or is empty.
    """
    if not isinstance(name, str):
        raise FrameError(f'a frame name must be a string, got {name!r}')
    stripped = name.lstrip('/')
    if not stripped:
        raise FrameError(f'a frame name must not be empty, got {name!r}')
    return stripped


def edge_name(parent: str, child: str) -> str:
    """``'parent -> child'``, as messages name an edge."""
    return f'{parent} {EDGE_ARROW} {child}'


def parse_edge_name(text: str) -> tuple[str, str]:
    """
    ``(parent, child)`` from ``'parent->child'`` (spaces around the arrow allowed).

    Raises
    ------
    ConfigError
        No arrow, or an empty side (the text is quoted).
    """
    if not isinstance(text, str) or EDGE_ARROW not in text:
        raise ConfigError(f'an edge is written parent{EDGE_ARROW}child, got {text!r}')
    parent, _, child = text.partition(EDGE_ARROW)
    parent, child = parent.strip().lstrip('/'), child.strip().lstrip('/')
    if not parent or not child or EDGE_ARROW in child:
        raise ConfigError(f'an edge is written parent{EDGE_ARROW}child, got {text!r}')
    return parent, child


def parse_edge_methods(items) -> dict[tuple[str, str], str]:
    """
    Per-edge methods from strings ``'parent->child:method'`` (``map->odom:linear``).

    Returns
    -------
    dict
        ``(parent, child) -> method``.

    Raises
    ------
    ConfigError
        An item without ``':'``, a bad edge, an unknown method, or an edge named twice; the
        message quotes the item.
    """
    out: dict[tuple[str, str], str] = {}
    for item in items:
        if not isinstance(item, str) or ':' not in item:
            raise ConfigError(f'an edge method is written parent{EDGE_ARROW}child:method, '
                              f'got {item!r}')
        edge_text, _, method = item.rpartition(':')
        key = parse_edge_name(edge_text)
        method = method.strip()
        if method not in known_methods():
            raise ConfigError(f'edge method {item!r}: unknown method {method!r}; known '
                              f'methods: {", ".join(known_methods())}')
        if key in out:
            raise ConfigError(f'edge method {item!r}: edge {edge_name(*key)} already has '
                              f'method {out[key]!r}')
        out[key] = method
    return out


# ---------------------------------------------------------------------------- edges

@dataclasses.dataclass(frozen=True, eq=False)
class Edge:
    """
    One edge ``parent -> child`` of a ``FrameGraph``.

    Attributes
    ----------
    parent, child : str
    spline : PoseSpline or None
        The dynamic edge's poses; None for a static edge.
    p_xyz, q_xyzw : tuple of float or None
        The static edge's transform (unit quaternion); None for a dynamic edge.
    stamp_ns : int or None
        The static transform's stamp as published (kept for display; it holds at every stamp).
    """

    parent: str
    child: str
    spline: PoseSpline | None = None
    p_xyz: tuple[float, float, float] | None = None
    q_xyzw: tuple[float, float, float, float] | None = None
    stamp_ns: int | None = None

    @property
    def static(self) -> bool:
        """True for a static edge."""
        return self.spline is None

    @property
    def name(self) -> str:
        """``'parent -> child'``."""
        return edge_name(self.parent, self.child)

    def __repr__(self) -> str:
        kind = 'static' if self.static else f'dynamic, {self.spline!r}'
        return f'Edge({self.name}, {kind})'

    def evaluate_with_status(self, t: np.ndarray):
        """``(p (M, 3), q (M, 4), status (M,))`` at int64 stamps ``t`` (shape (M,))."""
        m = t.shape[0]
        if self.static:
            return (np.tile(self.p_xyz, (m, 1)), np.tile(self.q_xyzw, (m, 1)),
                    np.full(m, OK, dtype=np.int8))
        return self.spline.evaluate_with_status(t)

    def velocity(self, t: np.ndarray):
        """``(v, omega)`` in parent coordinates, shape (M, 3) each (zeros for a static edge)."""
        if self.static:
            return np.zeros((t.shape[0], 3)), np.zeros((t.shape[0], 3))
        return self.spline.velocity(t, frame='parent')

    def explain(self, status: int, t_ns: int) -> str:
        """Why this edge gives ``status`` at ``t_ns`` (one clause for messages)."""
        name = f'edge {self.name}'
        if self.static or status == OK:
            return f'{name}: {status_name(status)}'
        spline = self.spline
        if status == NO_DATA or spline.n_samples == 0:
            return f'{name}: {status_name(status)} (it holds no sample)'
        start, end = spline.start_ns, spline.end_ns
        where = ''
        if t_ns > end:
            where = f', {(t_ns - end) / _NS_PER_S:.6g} s after its newest sample'
        elif t_ns < start:
            where = f', {(start - t_ns) / _NS_PER_S:.6g} s before its oldest sample'
        elif status == IN_GAP:
            where = ', in a gap between its samples'
        return (f'{name}: {status_name(status)} at {t_ns} ns (samples {start} .. {end} ns'
                f'{where})')


@dataclasses.dataclass(frozen=True)
class ChainStep:
    """
    One step of a chain: an edge walked down (``parent -> child``) or up (inverted).

    The step's transform takes ``to_frame`` quantities into ``from_frame``: ``X_parent_child``
    walked down, ``X_child_parent`` walked up.
    """

    edge: Edge
    inverted: bool

    @property
    def from_frame(self) -> str:
        return self.edge.child if self.inverted else self.edge.parent

    @property
    def to_frame(self) -> str:
        return self.edge.parent if self.inverted else self.edge.child


# ---------------------------------------------------------------------------- results

@dataclasses.dataclass(frozen=True)
class FrameLookup:
    """
    The answer to ``FrameGraph.lookup``: the pose of the source in the target at M stamps.

    Attributes
    ----------
    target_frame, source_frame : str
    steps : tuple of ChainStep
        From the target to the source (empty when the two frames are the same).
    t_ns : numpy.ndarray, int64, shape (M,)
    p_xyz : numpy.ndarray, shape (M, 3)
        ``p_target_source``; NaN rows where the status gives no pose.
    q_xyzw : numpy.ndarray, shape (M, 4)
        ``q_target_source``.
    status : numpy.ndarray, int8, shape (M,)
        The worst of the steps' statuses (module notes).
    limiting : numpy.ndarray, int, shape (M,)
        Index into ``steps`` of the edge that set a non-OK status; -1 where OK.
    v_xyz, omega_xyz : numpy.ndarray or None, shape (M, 3)
        With ``with_twist``: the chain's linear and angular velocity in target coordinates.
    """

    target_frame: str
    source_frame: str
    steps: tuple[ChainStep, ...]
    t_ns: np.ndarray
    p_xyz: np.ndarray
    q_xyzw: np.ndarray
    status: np.ndarray
    limiting: np.ndarray
    v_xyz: np.ndarray | None = None
    omega_xyz: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def edges(self) -> tuple[Edge, ...]:
        """The chain's edges, target side first."""
        return tuple(step.edge for step in self.steps)

    def limiting_edge(self, i: int) -> Edge | None:
        """The edge that limited stamp ``i``, or None where it is OK."""
        k = int(self.limiting[i])
        return None if k < 0 else self.steps[k].edge

    def message(self, i: int = 0) -> str:
        """Why stamp ``i`` is not OK, naming the edge (empty when OK)."""
        edge = self.limiting_edge(i)
        if edge is None:
            return ''
        return (f'{self.target_frame} <- {self.source_frame}: '
                f'{edge.explain(int(self.status[i]), int(self.t_ns[i]))}')

    def summary(self) -> str:
        """
        One line for every stamp that is not OK, grouped by edge and status (empty if all OK).

        For example ``'2 of 5 stamps not OK: edge map -> odom OUT_OF_RANGE 2 (first at 12 ns)'``.
        """
        bad = np.flatnonzero(self.limiting >= 0)
        if not bad.size:
            return ''
        groups: dict[tuple[int, int], list[int]] = {}
        for i in bad.tolist():
            groups.setdefault((int(self.limiting[i]), int(self.status[i])), []).append(i)
        parts = [f'edge {self.steps[k].edge.name} {status_name(s)} {len(idx)} '
                 f'(first at {int(self.t_ns[idx[0]])} ns)'
                 for (k, s), idx in sorted(groups.items())]
        return (f'{self.target_frame} <- {self.source_frame}: {bad.size} of {len(self)} stamps '
                f'not OK: ' + '; '.join(parts))


# ---------------------------------------------------------------------------- the graph

class FrameGraph:
    """
    Frames joined by static and dynamic edges; lookups between any two connected frames.

    The graph holds references: a dynamic edge's ``PoseSpline`` stays the caller's, and the
    next lookup sees its appends and trims. Chains are resolved once per pair of frames and
    kept until an edge is set or removed (``version`` counts those changes).

    Setting and removing an edge cost O(1) plus, where the child frame is already in the graph,
    a walk up the parent's ancestry (the cycle check): a new frame can close no cycle, so a tree
    that fills in with new frames, however many, costs O(1) per edge.

    Examples
    --------
    ::

        g = FrameGraph()
        g.set_static('base_link', 'camera', (0.1, 0.0, 0.2), (0.0, 0.0, 0.0, 1.0))
        g.set_dynamic('odom', 'base_link', PoseSpline(t_ns, p_xyz, q_xyzw, method='linear'))
        answer = g.lookup('odom', 'camera', t_query)  # the camera in odom: p_odom_camera
    """

    def __init__(self) -> None:
        self._edges: dict[str, Edge] = {}          # child -> its edge
        # parent -> its children (a dict as an ordered set: removing one is O(1))
        self._children: dict[str, dict[str, None]] = {}
        self._n_frames = 0
        self._version = 0
        self._chains: dict[tuple[str, str], tuple[ChainStep, ...]] = {}

    # ------------------------------------------------------------ structure

    @property
    def version(self) -> int:
        """Incremented by every ``set_*`` and ``remove_edge``."""
        return self._version

    @property
    def edges(self) -> tuple[Edge, ...]:
        """Every edge, in insertion order."""
        return tuple(self._edges.values())

    @property
    def frames(self) -> tuple[str, ...]:
        """Every frame named by an edge, sorted."""
        names = set(self._edges)
        names.update(self._children)
        return tuple(sorted(names))

    @property
    def roots(self) -> tuple[str, ...]:
        """Frames with children and no parent, sorted."""
        return tuple(sorted(f for f in self._children if f not in self._edges))

    def __contains__(self, frame) -> bool:
        return isinstance(frame, str) and (frame.lstrip('/') in self._edges
                                           or frame.lstrip('/') in self._children)

    def __len__(self) -> int:
        return len(self._edges)

    @property
    def n_frames(self) -> int:
        """How many frames the edges name (``len(frames)``, kept as edges come and go)."""
        return self._n_frames

    def has_frame(self, name: str) -> bool:
        """Whether ``name`` (a name as the tree keys it, no leading ``'/'``) is in an edge."""
        return name in self._edges or name in self._children

    def parent_of(self, frame: str) -> str | None:
        """The frame's parent, or None for a root (``UnknownFrameError`` if unknown)."""
        frame = self._known(frame)
        edge = self._edges.get(frame)
        return None if edge is None else edge.parent

    def parent_edge(self, frame: str) -> Edge | None:
        """The edge into ``frame`` (its parent's), or None for a root or an unknown frame."""
        return self._edges.get(frame)

    def children_of(self, frame: str) -> tuple[str, ...]:
        """The frame's children, in insertion order (``UnknownFrameError`` if unknown)."""
        return tuple(self._children.get(self._known(frame), ()))

    def edge(self, parent: str, child: str) -> Edge:
        """
        The edge ``parent -> child``.

        Raises
        ------
        UnknownFrameError
            No such edge (the message says what the child's parent is, if any).
        """
        parent, child = frame_name(parent), frame_name(child)
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent:
            have = '' if edge is None else f'; {child!r} has the parent {edge.parent!r}'
            raise UnknownFrameError(f'no edge {edge_name(parent, child)}{have}')
        return edge

    def set_static(self, parent: str, child: str, p_xyz, q_xyzw, *,
                   stamp_ns: int | None = None) -> Edge:
        """
        Set the static edge ``parent -> child`` (valid at every stamp).

        Parameters
        ----------
        parent, child : str
        p_xyz : array_like, shape (3,)
            ``p_parent_child``, finite.
        q_xyzw : array_like, shape (4,)
            ``q_parent_child``, normalised here (``so3.normalize_xyzw``'s tolerance).
        stamp_ns : int, optional
            The stamp it was published with (display only).

        Raises
        ------
        FrameParentConflictError, FrameCycleError, FrameError
            See ``set_dynamic``.
        InvalidPositionError, InvalidQuaternionError, ShapeError
            A bad transform (the message names the edge).
        """
        parent, child = self._check_new_edge(parent, child)
        p = np.asarray(p_xyz, dtype=np.float64)
        if p.shape != (3,):
            raise ShapeError(f'edge {edge_name(parent, child)}: p_xyz must have shape (3,), got '
                             f'{p.shape}')
        if not np.all(np.isfinite(p)):
            raise InvalidPositionError(f'edge {edge_name(parent, child)}: p_xyz = {p.tolist()} '
                                       f'is not finite')
        q = so3.normalize_xyzw(np.asarray(q_xyzw, dtype=np.float64).reshape(-1, 4),
                               name=f'edge {edge_name(parent, child)} q_xyzw')[0]
        edge = Edge(parent, child, None, tuple(p.tolist()), tuple(q.tolist()),
                    None if stamp_ns is None else int(stamp_ns))
        self._insert(edge)
        return edge

    def set_dynamic(self, parent: str, child: str, spline: PoseSpline) -> Edge:
        """
        Set the dynamic edge ``parent -> child``, whose poses ``spline`` gives.

        Raises
        ------
        FrameParentConflictError
            ``child`` already has another parent (names the frame and both parents).
        FrameCycleError
            ``child`` is ``parent`` or one of its ancestors (names the cycle).
        FrameError
            An empty or non-string frame name, or ``spline`` is not a ``PoseSpline``.
        """
        parent, child = self._check_new_edge(parent, child)
        if not isinstance(spline, PoseSpline):
            raise FrameError(f'edge {edge_name(parent, child)}: a dynamic edge needs a '
                             f'PoseSpline, got {type(spline).__name__}')
        edge = Edge(parent, child, spline)
        self._insert(edge)
        return edge

    def add_leaf(self, parent: str, child: str, spline: PoseSpline) -> Edge:
        """
        ``set_dynamic`` for a ``child`` new to the graph, its checks left to the caller.

        For a tree that takes thousands of new frames at once (the node's TF tree in a storm):
        the caller knows both names are keys as ``frame_name`` gives them, that ``child`` is in
        no edge (so it closes no cycle and has no parent) and differs from ``parent``.
        """
        edge = Edge(parent, child, spline)
        self._insert(edge)
        return edge

    def remove_edge(self, parent: str, child: str) -> Edge:
        """Remove the edge ``parent -> child`` and return it (``UnknownFrameError`` if absent)."""
        edge = self.edge(parent, child)
        del self._edges[edge.child]
        kids = self._children[edge.parent]
        del kids[edge.child]
        if not kids:
            del self._children[edge.parent]
            if edge.parent not in self._edges:
                self._n_frames -= 1  # a root that lost its last child
        if edge.child not in self._children:
            self._n_frames -= 1  # a leaf
        self._changed()
        return edge

    def _check_new_edge(self, parent, child) -> tuple[str, str]:
        parent, child = frame_name(parent), frame_name(child)
        if parent == child:
            raise FrameCycleError(f'edge {edge_name(parent, child)}: a frame cannot be its own '
                                  f'parent')
        old = self._edges.get(child)
        if old is not None and old.parent != parent:
            raise FrameParentConflictError(
                f'edge {edge_name(parent, child)}: frame {child!r} already has the parent '
                f'{old.parent!r} (edge {old.name}); a frame has one parent, so remove that '
                f'edge first')
        if old is None and child not in self._children:
            return parent, child  # a frame new to the graph closes no cycle
        up = [parent]
        while up[-1] in self._edges:
            up.append(self._edges[up[-1]].parent)
            if up[-1] == child:
                loop = ' -> '.join(reversed(up)) + f' -> {child}'
                raise FrameCycleError(f'edge {edge_name(parent, child)} would close the cycle '
                                      f'{loop}')
        return parent, child

    def _insert(self, edge: Edge) -> None:
        if edge.child not in self._edges:
            if edge.child not in self._children:
                self._n_frames += 1
            if edge.parent not in self._edges and edge.parent not in self._children:
                self._n_frames += 1
            self._children.setdefault(edge.parent, {})[edge.child] = None
        self._edges[edge.child] = edge
        self._changed()

    def _changed(self) -> None:
        self._version += 1
        self._chains.clear()

    def _known(self, frame) -> str:
        name = frame_name(frame)
        if name not in self._edges and name not in self._children:
            # the first few names in order without sorting them all (a tree of many frames)
            names = set(self._edges)
            names.update(self._children)
            listed = ', '.join(heapq.nsmallest(LISTED_FRAMES, names))
            extra = len(names) - LISTED_FRAMES
            more = f' and {extra} more' if extra > 0 else ''
            have = f'known frames: {listed}{more}' if names else 'the tree has no edges'
            raise UnknownFrameError(f'frame {name!r} is in no edge of the tree; {have}')
        return name

    def _ancestry(self, frame: str) -> list[str]:
        """``[frame, parent, grandparent, ..., root]``."""
        up = [frame]
        while up[-1] in self._edges:
            up.append(self._edges[up[-1]].parent)
        return up

    # ------------------------------------------------------------ chains

    def chain(self, target_frame: str, source_frame: str) -> tuple[ChainStep, ...]:
        """
        The steps from ``target_frame`` to ``source_frame``, through their common ancestor.

        Raises
        ------
        UnknownFrameError
            Either frame is in no edge (the message lists known frames).
        DisconnectedFramesError
            The frames are in different trees (names both and their roots).
        """
        key = (target_frame, source_frame)
        steps = self._chains.get(key)
        if steps is not None:
            return steps
        target, source = self._known(target_frame), self._known(source_frame)
        up_target = self._ancestry(target)
        up_source = self._ancestry(source)
        on_target = {f: i for i, f in enumerate(up_target)}
        j = next((j for j, f in enumerate(up_source) if f in on_target), None)
        if j is None:
            raise DisconnectedFramesError(
                f'frames {target!r} and {source!r} are not connected: {target!r} is in the tree '
                f'rooted at {up_target[-1]!r}, {source!r} in the tree rooted at '
                f'{up_source[-1]!r}')
        i = on_target[up_source[j]]
        steps = tuple([ChainStep(self._edges[f], True) for f in up_target[:i]]
                      + [ChainStep(self._edges[f], False) for f in reversed(up_source[:j])])
        self._chains[key] = steps
        return steps

    def edges_between(self, target_frame: str, source_frame: str) -> tuple[Edge, ...]:
        """The edges a lookup between the two frames needs (what a caller must keep filled)."""
        return tuple(step.edge for step in self.chain(target_frame, source_frame))

    def lookup(self, target_frame: str, source_frame: str, t_ns,
               with_twist: bool = False) -> FrameLookup:
        """
        The pose of ``source_frame`` in ``target_frame`` at each stamp (tf2's argument order).

        Parameters
        ----------
        target_frame : str
            The frame the answer is expressed in (tf2's ``target_frame``).
        source_frame : str
            The frame whose pose is asked for (tf2's ``source_frame``).
        t_ns : int or array_like of int, shape (M,)
            Stamps, int64 nanoseconds, any order; a scalar gives M = 1.
        with_twist : bool
            Also compose the chain's velocities (module notes).

        Returns
        -------
        FrameLookup
            ``p_xyz`` = ``p_target_source``, ``q_xyzw`` = ``q_target_source``, statuses, the
            limiting edge per stamp, and the twist when asked.

        Raises
        ------
        UnknownFrameError, DisconnectedFramesError
            See ``chain``.
        ShapeError
            ``t_ns`` is not integer nanoseconds, scalar or 1-D.
        """
        steps = self.chain(target_frame, source_frame)
        t = _stamps(t_ns)
        m = t.shape[0]
        if m <= SCALAR_LOOKUP_MAX_STAMPS and not with_twist:
            return self._lookup_few(target_frame, source_frame, steps, t)
        p = np.zeros((m, 3))
        q = np.zeros((m, 4))
        q[:, 3] = 1.0
        v = w = None
        if with_twist:
            v = np.zeros((m, 3))
            w = np.zeros((m, 3))
        ranks = np.zeros((len(steps), m), dtype=np.int8)
        codes = np.zeros((len(steps), m), dtype=np.int8)
        for k, step in enumerate(steps):
            ps, qs, ss = step.edge.evaluate_with_status(t)
            codes[k] = ss
            ranks[k] = _RANK_TABLE[ss]
            if with_twist:
                vs, ws = step.edge.velocity(t)
                if step.inverted:
                    vs, ws = invert_twists(ps, qs, vs, ws)
            if step.inverted:
                ps, qs = invert_poses(ps, qs)
            if k == 0:
                p, q, v, w = (ps, qs, vs, ws) if with_twist else (ps, qs, v, w)
                continue
            if with_twist:
                v, w = compose_twists(p, q, v, w, ps, vs, ws)
            p, q = compose_poses(p, q, ps, qs)
        limiting = np.full(m, -1, dtype=np.intp)
        status = np.zeros(m, dtype=np.int8)
        if steps and m:
            worst_k = np.argmax(ranks, axis=0)  # the first (nearest the target) of the worst
            cols = np.arange(m)
            status = codes[worst_k, cols]
            bad = ranks[worst_k, cols] > 0
            limiting[bad] = worst_k[bad]
            no_pose = (status != OK) & (status != EXTRAPOLATED)
            if np.any(no_pose):
                # Not in place: with one step the arrays are the edge's own answer.
                gone = no_pose[:, None]
                p, q = np.where(gone, np.nan, p), np.where(gone, np.nan, q)
                if with_twist:
                    v, w = np.where(gone, np.nan, v), np.where(gone, np.nan, w)
        return FrameLookup(frame_name(target_frame), frame_name(source_frame), steps, t, p, q,
                           status, limiting, v, w)

    def _lookup_few(self, target_frame, source_frame, steps, t) -> FrameLookup:
        """``lookup`` stamp by stamp on the plain-float path (same values, fewer numpy calls)."""
        rows = [_pose_one(steps, stamp) for stamp in t.tolist()]
        m = len(rows)
        return FrameLookup(
            frame_name(target_frame), frame_name(source_frame), steps, t,
            np.array([r[0] for r in rows], dtype=np.float64).reshape(m, 3),
            np.array([r[1] for r in rows], dtype=np.float64).reshape(m, 4),
            np.array([r[2] for r in rows], dtype=np.int8),
            np.array([r[3] for r in rows], dtype=np.intp))

    def pose_at(self, target_frame: str, source_frame: str, t_ns):
        """
        One stamp's lookup as plain floats: ``((x, y, z), (qx, qy, qz, qw), status, message)``.

        The same values as ``lookup`` at one stamp (``message`` names the limiting edge, empty
        when OK), without numpy on the way where the edges' splines have a scalar path: the
        cost a service answering one stamp pays.
        """
        steps = self.chain(target_frame, source_frame)
        try:
            t = int(t_ns)
        except (TypeError, ValueError) as err:
            raise ShapeError(f't_ns must be an integer stamp, got {t_ns!r}') from err
        p, q, status, k = _pose_one(steps, t)
        if k < 0:
            return p, q, status, ''
        message = (f'{frame_name(target_frame)} <- {frame_name(source_frame)}: '
                   f'{steps[k].edge.explain(status, t)}')
        return p, q, status, message

    def describe(self) -> str:
        """The tree as indented text, one frame a line (``frame  (static)`` or the spline)."""
        lines: list[str] = []

        def walk(frame: str, depth: int) -> None:
            edge = self._edges.get(frame)
            note = '' if edge is None else ('  (static)' if edge.static
                                            else f'  ({edge.spline.method}, '
                                                 f'{edge.spline.n_samples} samples)')
            lines.append('  ' * depth + frame + note)
            for kid in self._children.get(frame, ()):
                walk(kid, depth + 1)

        for root in self.roots:
            walk(root, 0)
        return '\n'.join(lines)

