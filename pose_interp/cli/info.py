"""``pose-interp info``: topics, types, counts, rates and gaps of a bag (or a trajectory file)."""

from __future__ import annotations

import argparse

import numpy as np

from pose_interp.cli import batch, common, progress
from pose_interp.io.stamps import NS_PER_S

HELP = 'topics, types, counts, rates and gaps of a bag or trajectory file'
EPILOG = """\
examples:
  pose-interp info nav2_turtlebot.mcap
  pose-interp info ROS_example.bag --json
  pose-interp info V102_groundtruth.csv

Times are header stamps (the stamps every other command and the node work on; a TF message's
latest transform), with the bag's receive times on a second line where they differ by more than
1 ms; a topic whose type has no header shows receive times. A gap is a step longer than 5x the
topic's median step.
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


#: Receive times are shown beside header stamps when they differ by more than this (s).
SHOWN_DIFFERENCE_S = 1e-3


def _seconds(t_ns: int | None) -> str:
    from pose_interp.io.stamps import seconds_text_from_ns

    if t_ns is None:
        return '-'
    text = seconds_text_from_ns(t_ns)
    return text[:text.index('.') + 4]  # milliseconds, truncated (a stamp, not a measurement)


def _span(topics, header: bool) -> tuple[int | None, int | None]:
    """First and last stamp over the topics: header stamps (None without any) or receive."""
    firsts, lasts = [], []
    for t in topics:
        if t.topic.lstrip('/') == 'tf_static':
            continue  # static transforms are stamped once, often 0: no part of the recording
        first, last = ((t.header.first_ns, t.header.last_ns) if t.header is not None
                       else (None, None)) if header else (t.first_ns, t.last_ns)
        if first is not None:
            firsts.append(first)
            lasts.append(last)
    return (min(firsts), max(lasts)) if firsts else (None, None)


def _differs(a, b) -> bool:
    if a is None or b is None:
        return a is not b
    return abs(a - b) > SHOWN_DIFFERENCE_S


def _row(t) -> tuple:
    """``(kind, first_ns, last_ns, rate, median, gaps, max)`` of a topic, header first."""
    if t.header is not None and t.header.first_ns is not None:
        h = t.header
        return ('header', h.first_ns, h.last_ns, h.stats.rate_hz, h.stats.median_dt_s,
                h.stats.gaps, h.stats.max_gap_s)
    return ('receive', t.first_ns, t.last_ns, t.rate_hz, t.median_dt_s, t.gaps, t.max_gap_s)


def _receive_differs(t) -> bool:
    h = t.header
    if h is None or h.first_ns is None:
        return False
    return (_differs(h.first_ns / NS_PER_S, t.first_ns / NS_PER_S)
            or _differs(h.last_ns / NS_PER_S, t.last_ns / NS_PER_S)
            or _differs(h.stats.max_gap_s, t.max_gap_s))


def _json_record(args, start, end, topics, tree) -> dict:
    from pose_interp.io import tf_tree

    h_start, h_end = _span(topics, header=True)
    return {
        'path': str(args.input), 'start_ns': start, 'end_ns': end,
        'duration_s': None if start is None else (end - start) / NS_PER_S,
        'stamp_start_ns': h_start, 'stamp_end_ns': h_end,
        'stamp_duration_s': None if h_start is None else (h_end - h_start) / NS_PER_S,
        'topics': [{
            'topic': t.topic, 'type': t.msgtype, 'count': t.count, 'first_ns': t.first_ns,
            'last_ns': t.last_ns, 'rate_hz': None if t.rate_hz is None else float(t.rate_hz),
            'median_dt_s': t.median_dt_s, 'gaps': t.gaps, 'max_gap_s': t.max_gap_s,
            'header': None if t.header is None else {
                'first_ns': t.header.first_ns, 'last_ns': t.header.last_ns,
                'rate_hz': t.header.stats.rate_hz, 'median_dt_s': t.header.stats.median_dt_s,
                'gaps': t.header.stats.gaps, 'max_gap_s': t.header.stats.max_gap_s},
            'transforms': [{'parent': a, 'child': b, 'count': n} for a, b, n in t.edges],
        } for t in topics],
        **({} if tree is None else {'tf_tree': tf_tree.tree_records(tree)})}


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    from pose_interp.io import bags, tf_tree

    if not bags.is_bag_path(args.input):
        return _file_info(args)
    start, end, topics = bags.bag_summary(args.input)
    tree = _tf_tree(args.input, topics)
    if args.json:
        print(common.json_text(_json_record(args, start, end, topics, tree)))
        return common.EXIT_OK
    print(f'bag:      {args.input}')
    h_start, h_end = _span(topics, header=True)
    if start is None:
        print('duration: 0 s (no messages)')
    elif h_start is None:
        print(f'duration: {(end - start) / NS_PER_S:.3f} s  ({_seconds(start)} .. '
              f'{_seconds(end)} s receive times; no topic has header stamps)')
    else:
        print(f'stamps:   {_seconds(h_start)} .. {_seconds(h_end)} s header stamps  '
              f'({(h_end - h_start) / NS_PER_S:.3f} s; {h_start} .. {h_end} ns)')
        if _differs(h_start / NS_PER_S, start / NS_PER_S) or _differs(h_end / NS_PER_S,
                                                                       end / NS_PER_S):
            print(f'received: {_seconds(start)} .. {_seconds(end)} s receive times  '
                  f'({(end - start) / NS_PER_S:.3f} s)')
    print(f'messages: {sum(t.count for t in topics)}')
    width = max([len(t.topic) for t in topics] + [5])
    type_width = max([len(t.msgtype) for t in topics] + [4])
    print(f'{"topic":<{width}}  {"type":<{type_width}}  {"count":>7}  {"stamps":<7}  '
          f'{"first s":>15}  {"last s":>15}  {"rate Hz":>8}  {"median dt s":>11}  {"gaps":>4}  '
          f'{"max dt s":>8}')
    for t in topics:
        kind, first, last, rate, median, gaps, max_gap = _row(t)
        print(f'{t.topic:<{width}}  {t.msgtype:<{type_width}}  {t.count:>7}  {kind:<7}  '
              f'{_seconds(first):>15}  {_seconds(last):>15}  {_fmt(rate, "8.3f"):>8}  '
              f'{_fmt(median, "11.4f"):>11}  {gaps:>4}  {_fmt(max_gap, "8.3f"):>8}')
        if _receive_differs(t):
            print(f'{"":<{width}}  {"":<{type_width}}  {"":>7}  {"receive":<7}  '
                  f'{_seconds(t.first_ns):>15}  {_seconds(t.last_ns):>15}  '
                  f'{_fmt(t.rate_hz, "8.3f"):>8}  {_fmt(t.median_dt_s, "11.4f"):>11}  '
                  f'{t.gaps:>4}  {_fmt(t.max_gap_s, "8.3f"):>8}')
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
        print(common.json_text(record))
        return common.EXIT_OK
    for key, value in record.items():
        spec = _FILE_FORMATS.get(key)
        print(f'{key + ":":<20}{_fmt(value, spec) if spec else value}')
    return common.EXIT_OK
