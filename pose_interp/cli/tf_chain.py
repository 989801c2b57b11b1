"""
``interpolate`` over a bag's TF tree: ``--parent A --child B`` follows the chain from A to B.

A bag input with both ``--parent`` and ``--child`` (and no ``--topic``, or ``--topic`` naming
``/tf`` or ``/tf_static``) is answered from the whole tree: the edges between the two frames
(up to their common ancestor, down to B) are each interpolated with the run's method and
options, or the method ``--tf-edge-method PARENT->CHILD:METHOD`` gives that edge, and composed
at every stamp (``pose_interp.core.frames``). A direct edge is the one-edge chain.
"""

from __future__ import annotations

import argparse

import numpy as np

from pose_interp.cli import common
from pose_interp.io.errors import InputFileError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--tf-edge-method``, repeatable."""
    parser.add_argument('--tf-edge-method', action='append', default=[],
                        metavar='PARENT->CHILD:METHOD',
                        help='TF chains: interpolate this edge with METHOD instead of --method '
                             "(repeatable; quote it for the shell: 'map->odom:linear' for a "
                             "localiser's staircase)")


def node_edge_methods(args: argparse.Namespace, source):
    """
    A ``--config`` TF source with the node's edge methods, as the node interpolates its edges.

    Without ``--method`` the edges take the file's ``tf_method``; its ``tf_edge_methods`` come
    before ``--tf-edge-method``, which overrides them edge by edge.
    """
    import dataclasses

    from pose_interp.config import load_parameter_file
    from pose_interp.core.frames import parse_edge_name

    node_config = load_parameter_file(args.config, warn=common.warn)
    if args.method is None:
        source = dataclasses.replace(source, method=node_config.tf_method)
    flags = list(getattr(args, 'tf_edge_method', None) or [])
    given = {parse_edge_name(item.rpartition(':')[0]) for item in flags if ':' in item}
    from_file = [item for item in node_config.tf_edge_methods
                 if parse_edge_name(item.rpartition(':')[0]) not in given]
    args.tf_edge_method = from_file + flags
    return source


def applies(args: argparse.Namespace) -> bool:
    """Whether the run is a TF frame query: a bag, ``--parent`` and ``--child``, TF topic."""
    from pose_interp.io import bags
    from pose_interp.io.tf_tree import TF_NAMES

    topic = getattr(args, 'topic', None)
    return (bool(args.parent) and bool(args.child) and bags.is_bag_path(args.input)
            and (topic is None or topic.lstrip('/') in TF_NAMES))


class TfChain:
    """
    The chain ``parent -> ... -> child`` of a bag's TF tree, shaped like the input trajectory.

    ``t_ns`` (what ``--rate`` spans and the summary counts) holds the stamps of the chain's
    dynamic edges inside the time every one of them covers; for an all-static chain, the newest
    static stamp.
    """

    def __init__(self, graph, target: str, source: str) -> None:
        self.graph = graph
        self.frame_id = target.lstrip('/')
        self.child_frame_id = source.lstrip('/')
        edges = graph.edges_between(target, source)
        self.edges = edges
        splines = [e.spline for e in edges if not e.static]
        self.static = not splines
        if self.static:
            stamps = [e.stamp_ns for e in edges if e.stamp_ns is not None]
            self.t_ns = np.array(stamps[-1:] or [0], dtype=np.int64)
        else:
            start = max(s.start_ns for s in splines)
            end = min(s.end_ns for s in splines)
            held = np.unique(np.concatenate([s.t_ns for s in splines]))
            self.t_ns = held[(held >= start) & (held <= end)]
        self._limits: dict[tuple[str, int], int] = {}

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def describe_span(self) -> str:
        """Each dynamic edge's first and last stamp (for errors about the span)."""
        return '; '.join(f'{e.name} {e.spline.start_ns} .. {e.spline.end_ns} ns'
                         for e in self.edges if not e.static)

    def evaluate(self, t_query: np.ndarray, chunk: int, progress: common.Progress):
        """Poses and statuses at ``t_query``, ``chunk`` stamps a call; counts limiting edges."""
        n = t_query.shape[0]
        p = np.empty((n, 3))
        q = np.empty((n, 4))
        status = np.empty(n, dtype=np.int8)
        for start in range(0, n, chunk):
            stop = min(start + chunk, n)
            got = self.graph.lookup(self.frame_id, self.child_frame_id, t_query[start:stop])
            p[start:stop], q[start:stop], status[start:stop] = got.p_xyz, got.q_xyzw, got.status
            for k, s in zip(got.limiting[got.limiting >= 0].tolist(),
                            got.status[got.limiting >= 0].tolist()):
                key = (got.steps[k].edge.name, int(s))
                self._limits[key] = self._limits.get(key, 0) + 1
            progress.update(stop)
        return p, q, status

    def limits_text(self) -> str:
        """``'edge odom -> base_link OUT_OF_RANGE 12; ...'`` for stamps not OK (empty if none)."""
        from pose_interp.core.status import status_name

        return '; '.join(f'edge {name} {status_name(s)} {n}'
                         for (name, s), n in sorted(self._limits.items()))


def load(args: argparse.Namespace, source) -> TfChain:
    """
    The chain the arguments ask for, with the run's method and options on each edge.

    Raises
    ------
    TopicError, InputFileError, FrameError, ConfigError
        No TF in the bag, unreadable samples, unknown or disconnected frames, a frame with two
        parents, a bad ``--tf-edge-method``; each names what is at fault.
    """
    from pose_interp.core.frames import parse_edge_methods
    from pose_interp.io.tf_tree import read_tf_tree

    edge_methods = parse_edge_methods(getattr(args, 'tf_edge_method', None) or [])
    with common.warnings_reported():
        tree = read_tf_tree(args.input)
        graph = tree.graph(source.method, source.spline_options,
                           lookup=(args.parent, args.child), edge_methods=edge_methods,
                           skip_invalid=args.skip_invalid)
    chain = TfChain(graph, args.parent, args.child)
    if not len(chain) and getattr(args, 'rate', None) is not None:
        raise InputFileError(f'{args.input}: the edges from {chain.frame_id} to '
                             f'{chain.child_frame_id} share no time for --rate to span '
                             f'({chain.describe_span()}); use --at')
    return chain
