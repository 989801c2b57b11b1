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
  pose-interp interpolate amcl.mcap --topic /amcl_pose --rate 10 -o amcl.txt --covariance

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
--covariance: each pose's 6x6 covariance, from a bag topic of PoseWithCovarianceStamped or
Odometry (other inputs carry none: NaN). A bag output holds PoseWithCovarianceStamped (all zeros,
ROS's "unknown", where there is none); a text output gets a CSV beside it, -o poses.txt ->
poses.cov.csv (or --covariance-out FILE): stamp_s then the 36 values row-major, nan where none.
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
#: ``--covariance`` with a text output: ``poses.txt`` -> ``poses.cov.csv``.
COVARIANCE_SUFFIX = '.cov.csv'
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
    parser.add_argument('--covariance', action='store_true',
                        help="also each pose's covariance (bag output: PoseWithCovarianceStamped; "
                             'text output: a CSV beside it, see --covariance-out)')
    parser.add_argument('--covariance-out', metavar='FILE',
                        help='text output with --covariance: the covariance CSV (default: the '
                             'output with its suffix replaced by .cov.csv)')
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


def covariance_path(args: argparse.Namespace, out: Path, fmt: str) -> Path | None:
    """
    Where ``--covariance`` writes a text output's covariances (None: not asked, or a bag).

    ``-o poses.txt`` -> ``poses.cov.csv`` beside it, unless ``--covariance-out FILE``.
    """
    explicit = getattr(args, 'covariance_out', None)
    if explicit and not args.covariance:
        args.covariance = True  # naming the file asks for it
    if not getattr(args, 'covariance', False):
        return None
    if fmt == 'bag':
        if explicit:
            raise InputFileError(f'--covariance-out {explicit}: a bag output carries the '
                                 'covariances in its PoseWithCovarianceStamped messages')
        return None
    if explicit:
        return Path(explicit)
    return out.with_name(out.stem + COVARIANCE_SUFFIX if out.suffix else out.name +
                         COVARIANCE_SUFFIX)


def evaluate(traj, source, t_query: np.ndarray, progress: common.Progress,
             with_covariance: bool = False):
    """
    Poses and statuses at ``t_query`` (a static transform holds at every stamp).

    With ``with_covariance`` also the covariances (M, 6, 6), NaN where there is none (the
    input carries none, a static transform, a stamp without pose): ``(p, q, status, cov)``.
    """
    from pose_interp.core.spline import PoseSpline
    from pose_interp.core.status import OK

    n = t_query.shape[0]
    if traj.static:
        p = np.repeat(traj.p_xyz[-1:], n, axis=0)
        q = np.repeat(traj.q_xyzw[-1:], n, axis=0)
        status = np.full(n, OK, dtype=np.int8)
        return (p, q, status, np.full((n, 6, 6), np.nan)) if with_covariance else (p, q, status)
    sample_cov = traj.covariance if with_covariance else None
    if sample_cov is not None and np.isnan(sample_cov).all():
        sample_cov = None  # no message had a usable one: the spline holds none
    options = source.spline_options()
    if sample_cov is not None:
        options['covariance'] = sample_cov
    spline = PoseSpline(traj.t_ns, traj.p_xyz, traj.q_xyzw, method=source.method, **options)
    p = np.empty((n, 3))
    q = np.empty((n, 4))
    status = np.empty(n, dtype=np.int8)
    cov = np.empty((n, 6, 6)) if with_covariance else None
    for start in range(0, n, CHUNK_STAMPS):
        stop = min(start + CHUNK_STAMPS, n)
        if with_covariance:
            p[start:stop], q[start:stop], cov[start:stop], status[start:stop] = spline(
                t_query[start:stop], with_covariance=True, with_status=True)
        else:
            p[start:stop], q[start:stop], status[start:stop] = spline.evaluate_with_status(
                t_query[start:stop])
        progress.update(stop)
    return (p, q, status, cov) if with_covariance else (p, q, status)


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


def write_all(writes: list) -> None:
    """
    Run each ``(path, write)`` in turn; when one fails, remove what the earlier ones wrote.

    Each writer is atomic on its own; this makes the set of outputs so (a pose file without
    its covariance CSV or status file would look complete), then the error goes on.
    """
    import shutil

    done: list[Path] = []
    try:
        for path, write in writes:
            write()
            done.append(path)
    except BaseException:
        for path in done:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
        raise


def _say_covariance_source(args: argparse.Namespace, traj, chain: bool) -> None:
    """One line on stderr when the covariances asked for cannot all come from the input."""
    if chain:
        common.say(f'{args.input}: a TF chain carries no covariance: every covariance is NaN')
        return
    if traj.covariance is None:
        common.say(f'{args.input}: the input carries no covariance '
                   f'({traj.fmt or "no covariance type"}; '
                   'PoseWithCovarianceStamped and Odometry do): every covariance is NaN')
        return
    dropped = traj.covariance_dropped
    if dropped:
        counts = ', '.join(f'{n} {reason}' for reason, n in sorted(dropped.items()))
        common.say(f'{args.input}: covariances left out of {sum(dropped.values())} '
                   f'messages ({counts}); their poses are kept')


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    from pose_interp.core.status import EXTRAPOLATED, OK
    from pose_interp.io import bags
    from pose_interp.io.trajectory_files import write_covariance_csv, write_tum

    out = Path(args.output)
    fmt = output_format(out, args.output_format)
    cov_out = covariance_path(args, out, fmt)
    status_out = Path(args.status_out) if args.status_out else None
    # Every output checked before any work: exit 2 leaves nothing written, whatever the flags.
    check_outputs({'-o': out, '--status-out': args.status_out, '--covariance-out': cov_out},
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
    cov = None
    if chain is not None:
        p, q, status = chain.evaluate(t_query, CHUNK_STAMPS, progress)
        if args.covariance:  # a TF edge carries no covariance
            cov = np.full((t_query.shape[0], 6, 6), np.nan)
    elif args.covariance:
        p, q, status, cov = evaluate(traj, source, t_query, progress, with_covariance=True)
    else:
        p, q, status = evaluate(traj, source, t_query, progress)
    progress.close()
    if args.covariance:
        _say_covariance_source(args, traj, chain is not None)
    if chain is not None and chain.limits_text():
        common.say(f'{chain.frame_id} -> {chain.child_frame_id}: stamps not OK by the edge '
                   f'that limited them: {chain.limits_text()}')
    served = (status == OK) | (status == EXTRAPOLATED)
    writes = []
    if fmt == 'bag':
        writes.append((out, lambda: bags.write_pose_bag(
            out, t_query[served], p[served], q[served], topic=args.output_topic,
            frame_id=args.frame_id or traj.frame_id or 'map', force=args.force,
            covariance=None if cov is None else cov[served])))
    else:
        writes.append((out, lambda: write_tum(out, t_query[served], p[served], q[served],
                                              force=args.force)))
    if cov_out is not None:
        writes.append((cov_out, lambda: write_covariance_csv(cov_out, t_query[served],
                                                             cov[served], force=args.force)))
    if status_out is not None:
        writes.append((status_out, lambda: write_status(status_out, t_query, status,
                                                        force=args.force)))
    write_all(writes)
    n_served = int(np.count_nonzero(served))
    common.say(f'{out}: {n_served} of {t_query.shape[0]} stamps served '
               f'({status_counts(status)}; {len(traj)} input poses, method {source.method})')
    args.served = (n_served, int(t_query.shape[0]))
    if n_served == t_query.shape[0] or (args.allow_partial and n_served > 0):
        return common.EXIT_OK
    return common.EXIT_PARTIAL
