#!/usr/bin/env python3
"""
The node's ``TF`` and ``chain`` sources (``pose_interp.frame_views``) beside a plain source.

The nav2 bag's ``/tf`` and ``/tf_static`` are fed to the node's store in stamp order, as its
subscriptions would (``FrameViews.add_tf``), and ``/odom`` to an Odometry source
(``SourceStore.add``); no DDS, so the figures are the store's own cost, which every service call
and sample pays on top of the transport. Printed side by side, one run:

1. input: microseconds per transform into the TF tree against per sample into a topic source;
2. queries, 1 and 100 stamps, and 1 with the twist (``SourceStore.query``): the Odometry source
   (the anchor), the TF source ``odom -> base_link`` (one edge), ``odom -> base_footprint`` (one
   dynamic edge and a static one), ``map -> left_wheel`` (three dynamic edges), and a ``chain``
   source ``map -> base_footprint`` over a configured ``map -> odom`` source, the Odometry
   source and the static edge.

Medians of many calls; the machine may be shared, so compare the columns of one run. Usage::

    python3 benchmarks/bench_node_frames.py [--data ../shared/data] [--calls 5000]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pose_interp.config import config_from_parameters  # noqa: E402
from pose_interp.frame_views import views_factory  # noqa: E402
from pose_interp.io.bags import read_bag_poses  # noqa: E402
from pose_interp.io.tf_tree import read_tf_tree  # noqa: E402
from pose_interp.store import SourceStore  # noqa: E402

NAV2 = 'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap'
WINDOW_S = 600.0
SOURCES = {
    'odo': {'topic': '/odom', 'type': 'Odometry', 'parent_frame': 'odom',
            'child_frame': 'base_link'},
    'loc': {'topic': '/loc', 'type': 'PoseStamped', 'parent_frame': 'map', 'child_frame': 'odom'},
    'tf_one': {'type': 'TF', 'parent_frame': 'odom', 'child_frame': 'base_link'},
    'tf_foot': {'type': 'TF', 'parent_frame': 'odom', 'child_frame': 'base_footprint'},
    'tf_wheel': {'type': 'TF', 'parent_frame': 'map', 'child_frame': 'left_wheel'},
    'chain': {'type': 'chain', 'parent_frame': 'map', 'child_frame': 'base_footprint'},
}
ROWS = [('odo', 'Odometry source (anchor)'), ('tf_one', 'TF odom -> base_link (1 edge)'),
        ('tf_foot', 'TF odom -> base_footprint (1 + static)'),
        ('tf_wheel', 'TF map -> left_wheel (3 edges)'),
        ('chain', 'chain map -> base_footprint (2 + static)')]


def median_us(fn, calls: int) -> float:
    out = []
    for k in range(calls):
        t0 = time.perf_counter_ns()
        fn(k)
        out.append(time.perf_counter_ns() - t0)
    return statistics.median(out) / 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--data', type=Path,
                        default=Path(__file__).resolve().parents[1].parent / 'shared' / 'data')
    parser.add_argument('--calls', type=int, default=5000)
    args = parser.parse_args()
    bag = args.data / NAV2
    params = {'sources': list(SOURCES)}
    for name, fields in SOURCES.items():
        params.update({f'{name}.{k}': v for k, v in fields.items()})
        params[f'{name}.window_s'] = WINDOW_S
    config = config_from_parameters(params)
    store = SourceStore(config.sources, views=views_factory(config.tf_method))

    tree = read_tf_tree(bag)
    rows = []
    for edge in tree.edges:
        for i in range(edge.t_ns.shape[0]):
            rows.append((int(edge.t_ns[i]), edge.parent, edge.child, edge.static,
                         tuple(edge.p_xyz[i].tolist()), tuple(edge.q_xyzw[i].tolist())))
    rows.sort(key=lambda r: (not r[3], r[0]))   # static first, as latched /tf_static arrives
    odom = read_bag_poses(bag, topic='/odom')
    map_odom = next(e for e in tree.edges if (e.parent, e.child) == ('map', 'odom'))

    t0 = time.perf_counter_ns()
    for t, parent, child, static, p, q in rows:
        store.frames.add_tf(parent, child, t, p, q, static)
    tf_us = (time.perf_counter_ns() - t0) / 1e3 / len(rows)
    t0 = time.perf_counter_ns()
    for i in range(odom.t_ns.shape[0]):
        store.add('odo', int(odom.t_ns[i]), tuple(odom.p_xyz[i].tolist()),
                  tuple(odom.q_xyzw[i].tolist()), 'odom', 'base_link')
    topic_us = (time.perf_counter_ns() - t0) / 1e3 / odom.t_ns.shape[0]
    order = np.argsort(map_odom.t_ns, kind='stable')
    for i in order.tolist():
        store.add('loc', int(map_odom.t_ns[i]), tuple(map_odom.p_xyz[i].tolist()),
                  tuple(map_odom.q_xyzw[i].tolist()), 'map', None)

    load = os.getloadavg()
    print(f'nav2 bag: {len(rows)} transforms, {odom.t_ns.shape[0]} odometry samples; load '
          f'average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores')
    print('1. input, us per message (one pass over the bag, mean)')
    print(f'   {"TF transform into the tree":<42} {tf_us:9.1f}')
    print(f'   {"Odometry sample into its source":<42} {topic_us:9.1f}')
    print(f'   kept: {", ".join(e.describe() for e in store.frames.kept_edges())}')

    lo = max(store[name].oldest_ns for name, _ in ROWS)
    hi = min(store[name].newest_ns for name, _ in ROWS)
    rng = np.random.default_rng(7)
    stamps = np.sort(rng.integers(lo, hi, 1000))
    print(f'2. SourceStore.query, median us per call over {args.calls} calls (100 stamps and '
          f'the twist: {max(args.calls // 10, 50)} calls)')
    print(f'   {"source":<42} {"1 stamp":>9} {"x anchor":>9} {"100 stamps":>11} {"x anchor":>9}'
          f' {"1 + twist":>10} {"x anchor":>9}')
    anchor = None
    few = max(args.calls // 10, 50)
    for name, label in ROWS:
        one = median_us(lambda k: store.query(name, [int(stamps[k % 1000])]), args.calls)
        many = median_us(lambda k: store.query(name, stamps[(k % 9) * 100:(k % 9) * 100 + 100]),
                         few)
        twist = median_us(lambda k: store.query(name, [int(stamps[k % 1000])], with_twist=True),
                          few)
        result = store.query(name, stamps[:100])
        ok = int(np.sum(result.status == 0))
        if anchor is None:
            anchor = (one, many, twist)
        print(f'   {label:<42} {one:9.1f} {one / anchor[0]:9.2f} {many:11.1f} '
              f'{many / anchor[1]:9.2f} {twist:10.1f} {twist / anchor[2]:9.2f}   ({ok}/100 OK)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
