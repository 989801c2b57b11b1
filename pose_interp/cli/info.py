"""``pose-interp info``: topics, types, counts, rates and gaps of a bag (or a trajectory file)."""

from __future__ import annotations

import argparse
import json

import numpy as np

from pose_interp.cli import batch, common, progress
from pose_interp.io.stamps import NS_PER_S

HELP = 'topics, types, counts, rates and gaps of a bag or trajectory file'
EPILOG = """\
examples:
  pose-interp info nav2_turtlebot.mcap
  pose-interp info ROS_example.bag --json
  pose-interp info V102_groundtruth.csv

Times are the bag's log (receive) times; a gap is a step longer than 5x the topic's median step.
TF topics also list their transforms (parent -> child, count), and the TF tree follows: each
frame under its parent, static or dynamic, with the rate of its header stamps.
"""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add this command's parser to ``subparsers``; returns it."""
    parser = common.add_command_parser(subparsers, 'info', HELP, EPILOG)
    parser.add_argument('input', metavar='BAG', nargs='+',
                        help='rosbag2 (directory, .mcap, .db3), ROS 1 .bag, or a TUM/EuRoC/KITTI '
                             'file; several, globs or folders of them')
    parser.add_argument('--times', metavar='FILE', help='KITTI: the times file')
    parser.add_argument('--json', action='store_true', help='print JSON (several inputs: a list)')
    batch.add_arguments(parser)
    progress.add_arguments(parser)
    parser.set_defaults(run=run, many=True)
    return parser


# Text output of a trajectory file's floats, at the precision the bag table shows (JSON keeps
# every digit).
_FILE_FORMATS = {'duration_s': '.3f', 'rate_hz': '.3f', 'median_dt_s': '.4f',
                 'max_gap_s': '.3f', 'path_length_m': '.3f'}


def _fmt(value, spec: str, none: str = '-') -> str:
    return none if value is None else format(value, spec)


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    from pose_interp.io import bags, tf_tree

    if not bags.is_bag_path(args.input):
        return _file_info(args)
    start, end, topics = bags.bag_summary(args.input)
    tree = _tf_tree(args.input, topics)
    if args.json:
        print(json.dumps({
            'path': str(args.input), 'start_ns': start, 'end_ns': end,
            'duration_s': (end - start) / NS_PER_S,
            'topics': [{
                'topic': t.topic, 'type': t.msgtype, 'count': t.count, 'first_ns': t.first_ns,
                'last_ns': t.last_ns, 'rate_hz': None if t.rate_hz is None else float(t.rate_hz),
                'median_dt_s': t.median_dt_s, 'gaps': t.gaps, 'max_gap_s': t.max_gap_s,
                'transforms': [{'parent': a, 'child': b, 'count': n} for a, b, n in t.edges],
            } for t in topics],
            **({} if tree is None else {'tf_tree': tf_tree.tree_records(tree)})}, indent=2))
        return common.EXIT_OK
    print(f'bag:      {args.input}')
    print(f'duration: {(end - start) / NS_PER_S:.3f} s  ({start} .. {end} ns)')
    print(f'messages: {sum(t.count for t in topics)}')
    width = max([len(t.topic) for t in topics] + [5])
    type_width = max([len(t.msgtype) for t in topics] + [4])
    print(f'{"topic":<{width}}  {"type":<{type_width}}  {"count":>7}  {"rate Hz":>8}  '
          f'{"median dt s":>11}  {"gaps":>4}  {"max dt s":>8}')
    for t in topics:
        print(f'{t.topic:<{width}}  {t.msgtype:<{type_width}}  {t.count:>7}  '
              f'{_fmt(t.rate_hz, "8.3f"):>8}  {_fmt(t.median_dt_s, "11.4f"):>11}  {t.gaps:>4}  '
              f'{_fmt(t.max_gap_s, "8.3f"):>8}')
        for parent, child, n in t.edges:
            print(f'    {parent} -> {child}  ({n})')
    if tree is not None:
        print('\n'.join(tf_tree.tree_lines(tree)))
    return common.EXIT_OK


def _tf_tree(path, topics):
    """The bag's TF tree (frames, parents, static or dynamic, rates), or None without TF."""
    from pose_interp.io import tf_tree

    if not tf_tree.has_tf(topics):
        return None
    with common.warnings_reported():
        return tf_tree.read_tf_tree(path)


def _file_info(args: argparse.Namespace) -> int:
    from pose_interp.io.bags import stamp_stats
    from pose_interp.io.trajectory_files import read_trajectory
    with common.warnings_reported():
        traj = read_trajectory(args.input, None, args.times)
    t = traj.t_ns
    stats = stamp_stats(t)
    step = np.linalg.norm(np.diff(traj.p_xyz, axis=0), axis=1)
    record = {
        'path': str(args.input), 'format': traj.fmt, 'poses': len(traj),
        'first_ns': int(t[0]), 'last_ns': int(t[-1]),
        'duration_s': (int(t[-1]) - int(t[0])) / NS_PER_S, 'rate_hz': stats.rate_hz,
        'median_dt_s': stats.median_dt_s, 'gaps': stats.gaps, 'max_gap_s': stats.max_gap_s,
        'path_length_m': float(step.sum()), 'dropped_duplicates': traj.dropped_duplicates,
        'resorted': traj.resorted,
    }
    if args.json:
        print(json.dumps(record, indent=2))
        return common.EXIT_OK
    for key, value in record.items():
        spec = _FILE_FORMATS.get(key)
        print(f'{key + ":":<20}{_fmt(value, spec) if spec else value}')
    return common.EXIT_OK
