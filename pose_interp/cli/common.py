"""
What the commands share: loading poses from files or bags, messages on stderr, progress.

Exit codes: ``EXIT_OK`` (0) everything served, ``EXIT_PARTIAL`` (1) output written but some
stamps not served, ``EXIT_BAD_INPUT`` (2) bad input or usage, nothing written; defined once in
``pose_interp.core.errors`` (the rule: ``docs/errors.md``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import sys
import warnings

from pose_interp.core.errors import (  # noqa: F401  (the commands take them from here)
    EXIT_BAD_INPUT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_PARTIAL,
    ConfigError,
    PoseInterpError,
)
from pose_interp.io.errors import InputFileError
from pose_interp.io.trajectory_files import FORMATS, Trajectory

PROG = 'pose-interp'
# A progress bar is drawn only for runs at least this long (stamps), and only on a terminal.
PROGRESS_MIN_ITEMS = 200_000
PROGRESS_MIN_INTERVAL_S = 0.2
PROGRESS_WIDTH = 30


def say(message: str) -> None:
    """One line on stderr, prefixed with the program name."""
    print(f'{PROG}: {message}', file=sys.stderr, flush=True)


def one_line(err: BaseException) -> str:
    """An error as the one line the tool prints: whitespace folded, an OSError with its path."""
    text = ' '.join(str(err).split())
    if isinstance(err, OSError) and not isinstance(err, PoseInterpError):
        name = f' {err.filename}' if err.filename else ''
        return f'{name.strip()}: {err.strerror or text}' if name else text
    return text



def _finite_or_none(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def json_text(record) -> str:
    """
    ``record`` as indented JSON, a NaN or infinity as ``null``.

    Bare ``NaN`` (what ``json.dumps`` writes by default, for a stamp without a pose) is no JSON:
    strict parsers (``jq``, JavaScript) refuse the whole document.
    """
    return json.dumps(_finite_or_none(record), indent=2, allow_nan=False)


def warn(message: str) -> None:
    """A warning line on stderr."""
    say(f'warning: {message}')


@contextlib.contextmanager
def warnings_reported():
    """
    Catch every warning raised in the block and print each as a warning line when it ends.

    When the block raises, the caught warnings are not printed: the error is the message.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        yield
    for item in caught:
        warn(str(item.message))


def add_command_parser(subparsers, name: str, help_text: str,
                       epilog: str) -> argparse.ArgumentParser:
    """A command's parser: ``help_text`` as help and description, ``epilog`` kept as written."""
    return subparsers.add_parser(name, help=help_text, description=help_text + '.',
                                 epilog=epilog,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)


def add_input_arguments(parser: argparse.ArgumentParser, many: bool = False) -> None:
    """INPUT (or, with ``many``, INPUT...: see pose_interp.cli.batch) and its source options."""
    parser.add_argument('input', metavar='INPUT', nargs='+' if many else None,
                        help='TUM or KITTI text, EuRoC CSV, rosbag2 (directory, .mcap, .db3) or '
                             'ROS 1 .bag' + ('; several, globs or folders of them: one output '
                                             'each in -o DIR' if many else ''))
    parser.add_argument('--topic', help='bag topic of the poses (default: the only pose topic)')
    parser.add_argument('--parent', help='TF topics: parent frame of the transform to follow')
    parser.add_argument('--child', help='TF topics: child frame of the transform to follow')
    parser.add_argument('--times', metavar='FILE', help='KITTI: the times file (seconds a line)')
    parser.add_argument('--format', choices=FORMATS,
                        help='trajectory file format (default: detected)')
    parser.add_argument('--skip-invalid', action='store_true',
                        help='drop rows or messages that cannot be a pose (counted on stderr) '
                             'instead of refusing the input')


def load_poses(args: argparse.Namespace) -> Trajectory:
    """
    The poses named by the input arguments, with warnings and skipped rows reported on stderr.

    Raises
    ------
    InputFileError, TopicError
        Exit 2 in ``main``.
    """
    from pose_interp.io import bags
    from pose_interp.io.trajectory_files import read_trajectory

    with warnings_reported():
        if bags.is_bag_path(args.input):
            if args.format or args.times:
                raise InputFileError(f'{args.input}: --format and --times are for trajectory '
                                     f'files, not bags')
            traj = bags.read_bag_poses(args.input, args.topic, parent=args.parent,
                                       child=args.child, skip_invalid=args.skip_invalid)
        else:
            for flag in ('topic', 'parent', 'child'):
                if getattr(args, flag):
                    raise InputFileError(f'{args.input}: --{flag} is for bags, not trajectory '
                                         f'files')
            traj = read_trajectory(args.input, args.format, args.times,
                                   skip_invalid=args.skip_invalid)
    if traj.skipped_invalid:
        warn(f'{args.input}: skipped {traj.skipped_invalid} invalid rows (--skip-invalid)')
    return traj


def source_config(args: argparse.Namespace):
    """
    The ``SourceConfig`` of the run: ``--config``/``--source`` if given, then the flags on top.

    Raises
    ------
    ConfigError
        A bad value (named) or an unknown source.
    """
    from pose_interp.config import SourceConfig, load_parameter_file

    if getattr(args, 'config', None):
        node_config = load_parameter_file(args.config, warn=warn)
        names = node_config.source_names
        name = args.source or (names[0] if len(names) == 1 else None)
        if name is None:
            raise ConfigError(f'{args.config}: several sources ({", ".join(names)}); choose one '
                              f'with --source')
        base = node_config.source(name)
    else:
        if getattr(args, 'source', None):
            raise ConfigError('--source needs --config FILE')
        # Only the interpolation policy is taken from it; the input topic is read by name from
        # the bag, where ROS 1 names such as 'ORB-SLAM' are valid, so it is not put here.
        base = SourceConfig(name='offline', topic='input')
    changes = {}
    for flag, field in (('method', 'method'), ('max_gap', 'max_gap_s'),
                        ('bridge_gap', 'bridge_gap_s'),
                        ('extrapolation', 'extrapolation'),
                        ('max_extrapolation', 'max_extrapolation_s'),
                        ('knot_spacing_r', 'knot_spacing_r_s'),
                        ('knot_spacing_p', 'knot_spacing_p_s'), ('order', 'order')):
        value = getattr(args, flag, None)
        if value is not None:
            changes[field] = value
    return dataclasses.replace(base, **changes).validate()


def add_spline_arguments(parser: argparse.ArgumentParser) -> None:
    """Interpolation options; unset ones come from ``SourceConfig`` (or ``--config``)."""
    from pose_interp.config import EXTRAPOLATIONS, METHODS, SourceConfig
    from pose_interp.core.spline import DEFAULT_BRIDGE_TEXT, DEFAULT_GAP_TEXT

    # The help shows SourceConfig's defaults (the values an unset flag leaves).
    defaults = {f.name: f.default for f in dataclasses.fields(SourceConfig)}
    group = parser.add_argument_group('interpolation (defaults: pose_interp.config.SourceConfig)')
    group.add_argument('--method', choices=METHODS,
                       help=f'interpolation method (default: {defaults["method"]})')
    group.add_argument('--max-gap', type=float, metavar='S',
                       help=f'a sample bracket longer than S seconds is a gap (default: '
                            f'{DEFAULT_GAP_TEXT})')
    group.add_argument('--bridge-gap', type=float, metavar='S',
                       help='a shorter bracket longer than S seconds is bridged by lerp+slerp '
                            f'instead of the curve (default: {DEFAULT_BRIDGE_TEXT}; a value '
                            '>= --max-gap: never)')
    group.add_argument('--extrapolation', choices=EXTRAPOLATIONS,
                       help=f'beyond the data (default: {defaults["extrapolation"]})')
    group.add_argument('--max-extrapolation', type=float, metavar='S',
                       help='how far hold/linear may go beyond the data (default: '
                            f'{defaults["max_extrapolation_s"]})')
    group.add_argument('--knot-spacing-r', type=float, metavar='S',
                       help='smoothing: rotation knot spacing')
    group.add_argument('--knot-spacing-p', type=float, metavar='S',
                       help='smoothing: position knot spacing')
    group.add_argument('--order', type=int, help='cumulative: B-spline order (3 to 5)')
    group.add_argument('--config', metavar='YAML',
                       help='take the source options from a node parameter file')
    group.add_argument('--source', metavar='NAME', help='the source of --config to use')


# The bar itself lives in pose_interp.cli.progress (tqdm, with the thresholds it uses); the name
# stays here for the commands. Imported last: progress needs nothing from this module.
from pose_interp.cli.progress import Progress  # noqa: E402,F401
