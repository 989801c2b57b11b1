"""
The TF tree of a bag: every ``parent -> child`` edge on ``/tf`` and ``/tf_static``.

``read_tf_tree`` reads the two topics once (header stamps in int nanoseconds, frame names without
a leading ``'/'``, as tf2 keys them) and keeps each edge's samples. An edge seen on ``/tf`` is
dynamic (its ``/tf`` samples); one seen only on ``/tf_static`` is static, and, as a latched
static broadcaster's newest message replaces the older ones, the last one in the bag holds.
``TfTree.graph`` turns the edges into a ``pose_interp.core.frames.FrameGraph``, building splines
only for the dynamic edges a lookup needs.
"""

from __future__ import annotations

from collections.abc import Sequence
import dataclasses
import functools
import os
from pathlib import Path
import warnings

import numpy as np

from pose_interp.core.errors import FrameError, FrameParentConflictError, PoseInterpError
from pose_interp.core.frames import FrameGraph, edge_name
from pose_interp.core.samples import clean_samples
from pose_interp.core.spline import PoseSpline
from pose_interp.io import bags
from pose_interp.io.errors import InputFileError, StampOrderWarning, TopicError
from pose_interp.io.stamps import NS_PER_S

# Topic names (without the leading '/') that carry the TF tree; converted ROS 1 bags often
# drop the slash.
TF_NAMES = ('tf', 'tf_static')


@dataclasses.dataclass(frozen=True, eq=False)
class TfEdge:
    """
    One edge of a bag's TF tree with its samples.

    Attributes
    ----------
    parent, child : str
    static : bool
        Seen only on ``/tf_static``: ``t_ns`` etc. then hold the one transform in force.
    t_ns : numpy.ndarray, int64, shape (N,)
        Header stamps in bag order (not yet sorted or deduplicated).
    p_xyz, q_xyzw : numpy.ndarray, shapes (N, 3), (N, 4)
        As published.
    count : int
        Messages seen for the edge (both topics).
    also_static : bool
        A dynamic edge that ``/tf_static`` carried too (its static samples are not used).
    """

    parent: str
    child: str
    static: bool
    t_ns: np.ndarray
    p_xyz: np.ndarray
    q_xyzw: np.ndarray
    count: int
    also_static: bool = False

    @property
    def name(self) -> str:
        """``'parent -> child'``."""
        return edge_name(self.parent, self.child)

    @property
    def first_ns(self) -> int:
        return int(self.t_ns.min())

    @property
    def last_ns(self) -> int:
        return int(self.t_ns.max())

    @property
    def rate_hz(self) -> float | None:
        """Distinct header stamps per second over their span (None: static or one stamp)."""
        if self.static:
            return None
        n = np.unique(self.t_ns).shape[0]
        span = (self.last_ns - self.first_ns) / NS_PER_S
        return (n - 1) / span if n > 1 and span > 0 else None


@dataclasses.dataclass(frozen=True)
class TfTree:
    """
    The edges of a bag's TF tree, sorted by ``(parent, child)``.

    ``conflicts`` lists the frames with more than one parent in the bag (frame, parents): such a
    tree has no ``graph`` (tf2 would switch parents at each message; a ``FrameGraph`` keeps one).
    """

    path: Path
    edges: tuple[TfEdge, ...]
    skipped_unnamed: int = 0

    @property
    def frames(self) -> tuple[str, ...]:
        """Every frame named by an edge, sorted."""
        return tuple(sorted({e.parent for e in self.edges} | {e.child for e in self.edges}))

    @property
    def conflicts(self) -> tuple[tuple[str, tuple[str, ...]], ...]:
        parents: dict[str, list[str]] = {}
        for e in self.edges:
            parents.setdefault(e.child, []).append(e.parent)
        return tuple((c, tuple(p)) for c, p in sorted(parents.items()) if len(p) > 1)

    @functools.cached_property
    def _by_key(self) -> dict[tuple[str, str], TfEdge]:
        # ``graph`` asks for each needed edge: a scan each time was O(edges^2) for a whole tree
        return {(e.parent, e.child): e for e in self.edges}

    def edge(self, parent: str, child: str) -> TfEdge | None:
        """The edge ``parent -> child``, or None."""
        return self._by_key.get((parent.lstrip('/'), child.lstrip('/')))

    def graph(self, method: str, spline_options=None, *,
              lookup: tuple[str, str] | None = None,
              edge_methods: dict[tuple[str, str], str] | None = None,
              skip_invalid: bool = False) -> FrameGraph:
        """
        The tree as a ``FrameGraph``.

        Parameters
        ----------
        method : str
            The method of every dynamic edge ...
        spline_options : dict or callable, optional
            ... and its ``PoseSpline`` options: a dict, or a function of the edge's method
            giving them (``SourceConfig.spline_options``, since options depend on the method).
        lookup : (target_frame, source_frame), optional
            Build splines only for the edges between these two frames; the other dynamic edges
            are empty splines (the tree's shape without its cost). None: every edge.
        edge_methods : dict, optional
            ``(parent, child) -> method`` overriding ``method`` for those edges.
        skip_invalid : bool
            Drop samples that cannot be a pose (with a warning) instead of refusing the bag.

        Raises
        ------
        FrameError
            A frame with two parents, or a cycle (names the frames; the bag is in the message);
            with ``lookup``, an unknown frame or disconnected frames.
        InputFileError
            A sample of a needed edge cannot be a pose.
        """
        if spline_options is None or not callable(spline_options):
            fixed = dict(spline_options or {})

            def options(_method: str) -> dict:
                return fixed
        else:
            options = spline_options
        methods = dict(edge_methods or {})
        if self.conflicts:
            child, parents = self.conflicts[0]
            named = ', '.join(f'{p!r} (edge {edge_name(p, child)}, '
                              f'{self.edge(p, child).count} transforms)' for p in parents)
            raise FrameParentConflictError(
                f'{self.path}: TF tree: frame {child!r} has {len(parents)} parents in the bag: '
                f'{named}; a frame tree keeps one parent per frame, so no lookup is made')
        graph = FrameGraph()
        try:
            for e in self.edges:
                if e.static:
                    graph.set_static(e.parent, e.child, e.p_xyz[-1], e.q_xyzw[-1],
                                     stamp_ns=int(e.t_ns[-1]))
                else:
                    graph.set_dynamic(e.parent, e.child,
                                      PoseSpline(method=methods.get((e.parent, e.child), method)))
            needed = (graph.edges_between(*lookup) if lookup is not None else graph.edges)
        except FrameError as err:
            raise type(err)(f'{self.path}: TF tree: {err}') from err
        for edge in needed:
            if edge.static:
                continue
            e = self.edge(edge.parent, edge.child)
            method_e = edge.spline.method
            graph.set_dynamic(e.parent, e.child,
                              self._spline(e, method_e, options(method_e), skip_invalid))
        return graph

    def _spline(self, e: TfEdge, method: str, options: dict, skip_invalid: bool) -> PoseSpline:
        where = f'{self.path}: TF edge {e.name}'
        try:
            t, p, q, report = clean_samples(e.t_ns, e.p_xyz, e.q_xyzw, drop_invalid=skip_invalid)
        except PoseInterpError as err:
            raise InputFileError(f'{where}: {err} (pass --skip-invalid to drop such samples)'
                                 ) from err
        if report.invalid_indices:
            warnings.warn(f'{where}: dropped {len(report.invalid_indices)} samples that cannot '
                          f'be a pose', stacklevel=2)
        if report.duplicate_indices or not report.was_sorted:
            warnings.warn(StampOrderWarning(
                f'{where}: {"sorted the samples by stamp; " if not report.was_sorted else ""}'
                f'dropped {len(report.duplicate_indices)} repeated stamps '
                f'({len(report.conflicting_duplicate_indices)} with a different pose), keeping '
                f'the first of each'), stacklevel=2)
        if t.shape[0] == 0:
            raise InputFileError(f'{where}: no valid samples')
        try:
            return PoseSpline(t, p, q, method=method, **options)
        except PoseInterpError as err:
            raise type(err)(f'{where}: {err}') from err


def read_tf_tree(path: str | os.PathLike[str]) -> TfTree:
    """
    Every TF edge of a bag with its samples.

    Raises
    ------
    TopicError
        The bag has neither ``/tf`` nor ``/tf_static`` (the topics present are listed).
    InputFileError
        The bag cannot be read.
    """
    path = Path(path)
    with bags.open_bag(path) as reader:
        cons = [c for c in reader.connections
                if c.msgtype == bags.TF_MESSAGE and c.topic.lstrip('/') in TF_NAMES]
        if not cons:
            topics = bags.list_topics(path)
            listed = ', '.join(f'{t.topic} ({t.msgtype})' for t in topics) or 'none'
            raise TopicError(f'{path}: no /tf or /tf_static topic (tf2_msgs/msg/TFMessage); '
                             f'topics present: {listed}')
        rows: dict[tuple[str, str, bool], tuple[list[int], list[tuple[float, ...]]]] = {}
        unnamed = 0
        for con, _, raw in reader.messages(connections=cons):
            static = con.topic.lstrip('/') == 'tf_static'
            for tf in reader.deserialize(raw, con.msgtype).transforms:
                parent, child = tf.header.frame_id.lstrip('/'), tf.child_frame_id.lstrip('/')
                if not parent or not child:
                    unnamed += 1
                    continue
                stamps, values = rows.setdefault((parent, child, static), ([], []))
                s, tr, rot = tf.header.stamp, tf.transform.translation, tf.transform.rotation
                stamps.append(int(s.sec) * NS_PER_S + int(s.nanosec))
                values.append((tr.x, tr.y, tr.z, rot.x, rot.y, rot.z, rot.w))
    if unnamed:
        warnings.warn(f'{path}: skipped {unnamed} TF transforms with an empty frame_id or '
                      f'child_frame_id', stacklevel=2)
    return TfTree(path, _edges(rows), unnamed)


def _edges(rows) -> tuple[TfEdge, ...]:
    out = []
    for parent, child in sorted({(a, b) for a, b, _ in rows}):
        dynamic = rows.get((parent, child, False))
        static = rows.get((parent, child, True))
        stamps, values = dynamic if dynamic is not None else static
        v = np.array(values, dtype=np.float64).reshape(-1, 7)
        count = sum(len(r[0]) for r in (dynamic, static) if r is not None)
        out.append(TfEdge(parent, child, dynamic is None, np.array(stamps, dtype=np.int64),
                          v[:, :3], v[:, 3:], count, dynamic is not None and static is not None))
    return tuple(out)


def tree_lines(tree: TfTree) -> list[str]:
    """
    The tree as indented text for ``info``: one frame a line under its parent.

    Each line after a root reads ``frame  (dynamic, 27.8 Hz, 2639 transforms)`` or
    ``frame  (static)``; frames with two parents are listed under each with a warning line.
    """
    kids: dict[str, list[TfEdge]] = {}
    for e in tree.edges:
        kids.setdefault(e.parent, []).append(e)
    children = {e.child for e in tree.edges}
    roots = sorted(f for f in kids if f not in children)
    lines = [f'TF tree: {len(tree.frames)} frames, {len(tree.edges)} edges, '
             f'{len(roots)} root{"s" if len(roots) != 1 else ""}']
    seen: set[str] = set()

    def walk(frame: str, depth: int, edge: TfEdge | None) -> None:
        lines.append('  ' * depth + frame + ('' if edge is None else f'  ({_edge_note(edge)})'))
        if frame in seen:
            return
        seen.add(frame)
        for e in kids.get(frame, ()):
            walk(e.child, depth + 1, e)

    for root in roots:
        walk(root, 1, None)
    # Frames only on cycles have no root to hang from.
    for e in tree.edges:
        if e.parent not in seen:
            walk(e.parent, 1, None)
    for child, parents in tree.conflicts:
        lines.append(f'  warning: frame {child!r} has {len(parents)} parents '
                     f'({", ".join(parents)}); lookups through it are refused')
    return lines


def _edge_note(e: TfEdge) -> str:
    if e.static:
        return 'static'
    rate = e.rate_hz
    extra = ', also on /tf_static' if e.also_static else ''
    return (f'dynamic, {rate:.3g} Hz' if rate is not None else 'dynamic') + \
        f', {e.count} transforms{extra}'


def tree_records(tree: TfTree) -> list[dict]:
    """The edges for ``info --json``: parent, child, static, count, rate, first/last stamp."""
    return [{'parent': e.parent, 'child': e.child, 'static': e.static, 'count': e.count,
             'rate_hz': e.rate_hz, 'first_ns': e.first_ns, 'last_ns': e.last_ns}
            for e in tree.edges]


def has_tf(topics: Sequence[bags.TopicInfo]) -> bool:
    """Whether a bag's topics include ``/tf`` or ``/tf_static``."""
    return any(t.msgtype == bags.TF_MESSAGE and t.topic.lstrip('/') in TF_NAMES for t in topics)
