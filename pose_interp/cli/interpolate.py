"""``pose-interp interpolate``: poses of one source at given stamps, to TUM text or a bag."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pose_interp.cli import batch, common, offset, progress, tf_chain
from pose_interp.core.errors import ConfigError
from pose_interp.io.at_units import AT_UNITS
from pose_interp.io.errors import InputFileError
from pose_interp.io.inputs import check_outputs

HELP = 'poses at given stamps (--at FILE, --rate HZ or --stamps-topic T)'
EPILOG = """\
examples:
  pose-interp interpolate groundtruth.csv --at camera_stamps.txt -o poses.txt
  pose-interp interpolate run.mcap --topic /odom --rate 100 -o odom_100hz.txt
  pose-interp interpolate run.bag --topic groundtruth --stamps-topic /camera/image_raw -o gt.mcap
  pose-interp interpolate tf.bag --parent odom --child base_footprint --rate 50 -o out_bag/ \\
      --output-format bag --method linear --max-gap 0.5
  pose-interp interpolate nav2.mcap --parent map --child base_footprint --rate 20 -o chain.txt \\
      --tf-edge-method 'map->odom:linear'
  pose-interp interpolate fleet/*.mcap --topic /odom --rate 100 -o poses/ --jobs 2

--parent A --child B on a bag follow the TF tree from A to B (/tf and /tf_static), through
their common ancestor, as tf2's lookupTransform(A, B): the output is the pose of B in A.

--at FILE: one stamp a line; a token with a decimal point or an exponent is seconds, a bare
integer is nanoseconds (1305031102.160407 and 1305031102160407000 are the same stamp), unless
nanoseconds miss the input's time range and another unit fits: then it refuses, naming the
--at-unit {s,ms,us} to pass.
Stamps that get no pose (out of range, in a gap) are left out of the output and counted by
status on stderr. --rate is refused (exit 2) above 1e9 Hz or beyond 50,000,000 stamps.
Several inputs (paths, globs, folders; a rosbag2 folder is one input) write one output each
into -o DIR; --jobs N runs them on a local Dask cluster (docs/fleet.md).
exit status: 0 every stamp served (or, with --allow-partial, at least one),
             1 output written but some stamps not served,
             2 bad input or usage (nothing written); several inputs: the worst of theirs
"""
# Stamps evaluated per call, so that the progress bar moves and memory stays flat.
CHUNK_STAMPS = 65536
#: --rate makes at most this many stamps (the stamps, poses and statuses alone take about
#: 80 bytes each in memory, 4 GB here; a longer output is a mistyped rate or wants --at).
MAX_RATE_STAMPS = 50_000_000
#: --rate above this would make stamps closer than 1 ns (time is integer nanoseconds).
MAX_RATE_HZ = 1e9
OUTPUT_FORMATS = ('tum', 'bag')
DEFAULT_OUTPUT_TOPIC = '/pose_interp/pose'


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add this command's parser to ``subparsers``; returns it."""
    parser = common.add_command_parser(subparsers, 'interpolate', HELP, EPILOG)
    common.add_input_arguments(parser, many=True)
    parser.add_argument('-o', '--output', required=True, metavar='OUTPUT',
                        help='TUM text (default), or a bag: a path ending in .mcap, or a '
                             'directory with --output-format bag; with several inputs a folder '
                             '(made if missing) of <input name>.txt (or .mcap)')
    stamps = parser.add_mutually_exclusive_group(required=True)
    stamps.add_argument('--at', metavar='FILE', help='stamps, one a line')
    parser.add_argument('--at-unit', choices=AT_UNITS, default='auto',
                        help='unit of the --at stamps (default auto: decimal text is seconds, '
                             "integers nanoseconds unless that misses the input's time range)")
    stamps.add_argument('--rate', type=float, metavar='HZ',
                        help='evenly spaced stamps over the span of the input')
    stamps.add_argument('--stamps-topic', metavar='T',
                        help='header stamps of another topic of the same bag')
    parser.add_argument('--output-format', choices=OUTPUT_FORMATS,
                        help='default: bag for *.mcap, else tum')
    parser.add_argument('--output-topic', default=DEFAULT_OUTPUT_TOPIC,
                        help=f'bag output: topic of the PoseStamped messages '
                             f'(default {DEFAULT_OUTPUT_TOPIC})')
    parser.add_argument('--frame-id', help="bag output: header.frame_id (default: the input's)")
    parser.add_argument('--status-out', metavar='FILE',
                        help='also write every asked stamp with its status code and name '
                             '(``<seconds> <code> <NAME>`` a line), served or not')
    parser.add_argument('--force', action='store_true', help='overwrite existing outputs')
    parser.add_argument('--allow-partial', action='store_true',
                        help='exit 0 when at least one stamp was served (the status file and '
                             'the summary still say which were not)')
    common.add_spline_arguments(parser)
    offset.add_offset_arguments(parser)
    tf_chain.add_arguments(parser)
    batch.add_arguments(parser)
    progress.add_arguments(parser)
    parser.set_defaults(run=run, many=True)
    return parser


def output_format(path: Path, asked: str | None) -> str:
    """``'bag'`` or ``'tum'`` for an output path and an optional ``--output-format``."""
    if asked is not None:
        return asked
    if path.suffix == '.mcap' or (path.is_dir() and (path / 'metadata.yaml').is_file()):
        return 'bag'
    return 'tum'


def rate_stamps(start_ns: int, end_ns: int, rate_hz: float) -> np.ndarray:
    """
    Stamps ``start + round(k * 1e9 / rate_hz)`` ns for every ``k`` that stays within ``end``.

    Raises
    ------
    InputFileError
        ``rate_hz`` is not a positive finite number, is above ``MAX_RATE_HZ``, or makes more
        than ``MAX_RATE_STAMPS`` stamps.
    """
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise InputFileError(f'--rate must be a positive number of Hz, got {rate_hz}')
    if rate_hz > MAX_RATE_HZ:
        raise InputFileError(f'--rate {rate_hz:g} Hz is above {MAX_RATE_HZ:g} Hz: stamps are '
                             'integer nanoseconds')
    step_ns = 1e9 / rate_hz
    count = int(np.floor((end_ns - start_ns) / step_ns)) + 1
    if count > MAX_RATE_STAMPS:
        raise InputFileError(
            f'--rate {rate_hz:g} Hz over the input span of {(end_ns - start_ns) / 1e9:.9g} s '
            f'makes {count} stamps, more than {MAX_RATE_STAMPS}; lower the rate or give '
            '--at FILE')
    offsets = np.round(np.arange(count, dtype=np.float64) * step_ns).astype(np.int64)
    return start_ns + offsets[offsets <= end_ns - start_ns]


def query_stamps(args: argparse.Namespace, traj) -> np.ndarray:
    """The stamps asked for: ``--at`` file, ``--rate`` over the input span, ``--stamps-topic``."""
    from pose_interp.io import bags
    from pose_interp.io.at_units import read_at_file

    if args.at is not None:
        return read_at_file(args.at, getattr(args, 'at_unit', 'auto'), traj.t_ns)
    if args.rate is not None:
        return rate_stamps(int(traj.t_ns[0]), int(traj.t_ns[-1]), args.rate)
    if not bags.is_bag_path(args.input):
        raise InputFileError(f'{args.input}: --stamps-topic needs a bag input')
    return bags.read_bag_stamps(args.input, args.stamps_topic)


def evaluate(traj, source, t_query: np.ndarray, progress: common.Progress):
    """Poses and statuses at ``t_query`` (a static transform holds at every stamp)."""
    from pose_interp.core.spline import PoseSpline
    from pose_interp.core.status import OK

    n = t_query.shape[0]
    if traj.static:
        p = np.repeat(traj.p_xyz[-1:], n, axis=0)
        q = np.repeat(traj.q_xyzw[-1:], n, axis=0)
        return p, q, np.full(n, OK, dtype=np.int8)
    spline = PoseSpline(traj.t_ns, traj.p_xyz, traj.q_xyzw, method=source.method,
                        **source.spline_options())
    p = np.empty((n, 3))
    q = np.empty((n, 4))
    status = np.empty(n, dtype=np.int8)
    for start in range(0, n, CHUNK_STAMPS):
        stop = min(start + CHUNK_STAMPS, n)
        p[start:stop], q[start:stop], status[start:stop] = spline.evaluate_with_status(
            t_query[start:stop])
        progress.update(stop)
    return p, q, status


def status_counts(status: np.ndarray) -> str:
    """``'5 OK, 2 IN_GAP'`` for an array of status codes."""
    from pose_interp.core.status import status_name

    codes, counts = np.unique(status, return_counts=True)
    return ', '.join(f'{c} {status_name(s)}' for s, c in zip(codes.tolist(), counts.tolist()))


def write_status(path: Path, t_ns: np.ndarray, status: np.ndarray, force: bool) -> None:
    """Every stamp with its status, atomically (``<seconds> <code> <NAME>`` a line)."""
    from pose_interp.core.status import status_name
    from pose_interp.io.stamps import seconds_text_from_ns
    from pose_interp.io.trajectory_files import atomic_write_text

    names = {int(c): status_name(int(c)) for c in np.unique(status)}
    lines = (f'{seconds_text_from_ns(t)} {s} {names[s]}\n'
             for t, s in zip(t_ns.tolist(), status.tolist()))
    atomic_write_text(path, ['# t status name\n', *lines], force=force)


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    from pose_interp.core.status import EXTRAPOLATED, OK
    from pose_interp.io import bags
    from pose_interp.io.trajectory_files import write_tum

    out = Path(args.output)
    fmt = output_format(out, args.output_format)
    # Every output checked before any work: exit 2 leaves nothing written, whatever the flags.
    check_outputs({'-o': out, '--status-out': args.status_out},
                  {'INPUT': args.input, '--at': args.at, '--config': getattr(args, 'config', None),
                   '--times': getattr(args, 'times', None),
                   '--reference': getattr(args, 'reference', None)}, force=args.force)
    source = common.source_config(args)
    if getattr(args, 'config', None):
        # The parameter file names the topic and frames when the flags do not.
        if args.topic is None and bags.is_bag_path(args.input):
            args.topic = source.topic or None
        if source.type == 'chain':
            raise ConfigError(f'{args.config}: source {source.name!r} is a chain over the '
                              f'sources of a running node; offline, follow a bag through its '
                              f'TF tree with --parent and --child')
        if source.type == 'TF':
            args.parent = args.parent or source.parent_frame
            args.child = args.child or source.child_frame
            source = tf_chain.node_edge_methods(args, source)
    # --parent/--child over a bag's TF follow the tree (tf_chain); the rest reads one source.
    chain = tf_chain.load(args, source) if tf_chain.applies(args) else None
    if chain is not None and (args.time_offset is not None or args.estimate_offset):
        raise ConfigError('--time-offset/--estimate-offset apply to one source; a TF chain '
                          f'({args.parent} -> {args.child}) has one clock per edge')
    if source.time_offset_s and args.time_offset is None and not args.estimate_offset:
        # The node puts this source's stamps on its clock with it: so does the offline run (a
        # --time-offset or --estimate-offset flag replaces it).
        if chain is not None:
            raise ConfigError(f'{args.config}: {source.name}.time_offset_s='
                              f'{source.time_offset_s!r} applies to one source; a TF chain '
                              f'({args.parent} -> {args.child}) has one clock per edge')
        args.time_offset = source.time_offset_s
    traj = chain if chain is not None else offset.apply_time_offset(args, common.load_poses(args))
    t_query = query_stamps(args, traj)
    progress = common.Progress(t_query.shape[0], 'interpolate', args=args)
    if chain is not None:
        p, q, status = chain.evaluate(t_query, CHUNK_STAMPS, progress)
    else:
        p, q, status = evaluate(traj, source, t_query, progress)
    progress.close()
    if chain is not None and chain.limits_text():
        common.say(f'{chain.frame_id} -> {chain.child_frame_id}: stamps not OK by the edge '
                   f'that limited them: {chain.limits_text()}')
    served = (status == OK) | (status == EXTRAPOLATED)
    if args.status_out:
        # the statuses first: a failure there leaves the poses unwritten (a status file alone
        # does not look like the run's output)
        write_status(Path(args.status_out), t_query, status, force=args.force)
    try:
        if fmt == 'bag':
            bags.write_pose_bag(out, t_query[served], p[served], q[served],
                                topic=args.output_topic,
                                frame_id=args.frame_id or traj.frame_id or 'map', force=args.force)
        else:
            write_tum(out, t_query[served], p[served], q[served], force=args.force)
    except BaseException:
        if args.status_out:
            Path(args.status_out).unlink(missing_ok=True)
        raise
    n_served = int(np.count_nonzero(served))
    common.say(f'{out}: {n_served} of {t_query.shape[0]} stamps served '
               f'({status_counts(status)}; {len(traj)} input poses, method {source.method})')
    args.served = (n_served, int(t_query.shape[0]))
    if n_served == t_query.shape[0] or (args.allow_partial and n_served > 0):
        return common.EXIT_OK
    return common.EXIT_PARTIAL
