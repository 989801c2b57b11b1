"""
``pose-interp offset``: the time offset between two pose sources; the offset options of others.

Sign: OTHER's stamp + offset = REF's clock (``pose_interp.core.time_offset``). The helpers
below give ``interpolate`` ``--time-offset``/``--estimate-offset`` and ``evaluate`` the same plus
``--reference`` and ``--align``, so those commands take one call each.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from pose_interp.cli import common
from pose_interp.core.errors import ConfigError

HELP = 'time offset between two pose sources (OTHER stamp + offset = REF clock)'
EPILOG = """\
examples:
  pose-interp offset V102_groundtruth.csv V102_vio.txt
  pose-interp offset run.bag run.bag --topic groundtruth ORB-SLAM --max-offset 1.0 --json

The offset is found from the orientations alone, whatever the two world frames and the fixed
rotation between the two bodies (both are estimated and printed). It is refused (exit 2, one
line) when the sources overlap for less than --min-overlap seconds or rotate too little.
exit status: 0 offset found, 2 bad input or not determined
"""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add this command's parser to ``subparsers``; returns it."""
    from pose_interp.core import time_offset as to

    parser = common.add_command_parser(subparsers, 'offset', HELP, EPILOG)
    parser.add_argument('ref', metavar='REF', help='the reference source (file or bag)')
    parser.add_argument('other', metavar='OTHER', help='the source whose clock is offset')
    parser.add_argument('--topic', nargs='+', metavar='T',
                        help='bag topic(s): one for both inputs, or REF topic then OTHER topic')
    parser.add_argument('--max-offset', type=float, default=to.DEFAULT_MAX_OFFSET_S,
                        metavar='S', help='search [-S, S] (default %(default)s)')
    parser.add_argument('--min-overlap', type=float, default=to.DEFAULT_MIN_OVERLAP_S,
                        metavar='S', help='refuse below S seconds of overlap '
                                          '(default %(default)s)')
    parser.add_argument('--skip-invalid', action='store_true',
                        help='drop rows or messages that cannot be a pose (counted on stderr)')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.set_defaults(run=run)
    return parser


def _load(path: str, topic: str | None, skip_invalid: bool):
    args = argparse.Namespace(input=path, topic=topic, parent=None, child=None, times=None,
                              format=None, skip_invalid=skip_invalid)
    traj = common.load_poses(args)
    if traj.static:
        raise ConfigError(f'{path}: a static transform has no motion to find an offset from')
    return traj


def _spline(traj):
    from pose_interp.core.spline import PoseSpline

    return PoseSpline(traj.t_ns, traj.p_xyz, traj.q_xyzw)


def estimate(ref_traj, other_traj, max_offset_s: float, min_overlap_s: float | None = None):
    """``estimate_time_offset`` of two loaded trajectories (default spline curves)."""
    from pose_interp.core import time_offset as to

    return to.estimate_time_offset(
        _spline(ref_traj), _spline(other_traj), max_offset_s,
        min_overlap_s=to.DEFAULT_MIN_OVERLAP_S if min_overlap_s is None else min_overlap_s)


def describe(result) -> str:
    """The text report of a ``TimeOffset``."""
    body = ' '.join(f'{v:+.6f}' for v in result.body_rotation_xyzw)
    world = ' '.join(f'{v:+.6f}' for v in result.world_rotation_xyzw)
    return (f'offset_s: {result.offset_s:+.9f} (OTHER stamp + offset = REF clock)\n'
            f'offset_std_s: {result.offset_std_s:.9f}\n'
            f'body_rotation_xyzw: {body}\n'
            f'world_rotation_xyzw: {world}\n'
            f'residual: {result.residual:.6f} rad ({math.degrees(result.residual):.4f} deg) '
            f'RMS over {result.n_samples - result.n_outliers} samples, '
            f'{result.n_outliers} outliers\n'
            f'overlap_s: {result.overlap_s:.3f}')


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    topics = args.topic or [None]
    if len(topics) > 2:
        raise ConfigError(f'--topic takes one or two topics, got {len(topics)}')
    ref = _load(args.ref, topics[0], args.skip_invalid)
    other = _load(args.other, topics[-1], args.skip_invalid)
    result = estimate(ref, other, args.max_offset, args.min_overlap)
    if args.json:
        print(common.json_text({'ref': args.ref, 'other': args.other, **result.as_dict()}))
    else:
        print(describe(result))
    return common.EXIT_OK


# ---------------------------------------------------------------- options of other commands

def add_offset_arguments(parser: argparse.ArgumentParser, *, align: bool = False) -> None:
    """``--time-offset``/``--estimate-offset``, ``--reference`` and (``align``) ``--align``."""
    from pose_interp.core import time_offset as to
    from pose_interp.core.alignment import ALIGNMENTS

    group = parser.add_argument_group('time offset (OTHER stamp + offset = REF clock; '
                                      'see pose-interp offset)')
    which = group.add_mutually_exclusive_group()
    which.add_argument('--time-offset', type=float, metavar='S',
                       help="add S seconds to the input's stamps (a known offset)")
    which.add_argument('--estimate-offset', action='store_true',
                       help='estimate the offset of the input against --reference, print it, '
                            'apply it')
    group.add_argument('--reference', metavar='REF',
                       help='the reference source (file or bag) whose clock the input is put on')
    group.add_argument('--reference-topic', metavar='T', help='bag topic of --reference')
    group.add_argument('--max-offset', type=float, default=to.DEFAULT_MAX_OFFSET_S,
                       metavar='S', help='--estimate-offset searches [-S, S] '
                                         '(default %(default)s)')
    if align:
        group.add_argument('--align', choices=ALIGNMENTS, default='se3',
                           help='with --reference: align the input positions onto the '
                                "reference's before the error (default %(default)s)")


def _reference(args: argparse.Namespace):
    if not getattr(args, 'reference', None):
        raise ConfigError('--estimate-offset needs --reference REF')
    return _load(args.reference, args.reference_topic, args.skip_invalid)


def time_offset(args: argparse.Namespace, traj, ref=None) -> float:
    """The offset asked for: ``--time-offset``, estimated (and printed on stderr), or 0."""
    if args.time_offset is not None:
        return args.time_offset
    if not args.estimate_offset:
        return 0.0
    result = estimate(ref if ref is not None else _reference(args), traj, args.max_offset)
    common.say(f'{args.input}: estimated time offset {result.offset_s:+.6f} s '
               f'+- {result.offset_std_s:.6f} s against {args.reference}')
    return result.offset_s


def apply_time_offset(args: argparse.Namespace, traj):
    """``traj`` with ``--time-offset``/``--estimate-offset`` applied to its stamps."""
    from pose_interp.core.time_offset import shift_stamps

    if args.reference and not args.estimate_offset:
        raise ConfigError('--reference is for --estimate-offset in interpolate')
    offset = time_offset(args, traj)
    if offset == 0.0:
        return traj
    return dataclasses.replace(traj, t_ns=shift_stamps(traj.t_ns, offset))


def check_reference_options(args: argparse.Namespace) -> None:
    """``--time-offset``, ``--estimate-offset`` and ``--align`` mean something only with REF."""
    if args.reference:
        return
    for flag, unset in (('time_offset', None), ('estimate_offset', False)):
        if getattr(args, flag) != unset:
            raise ConfigError(f'--{flag.replace("_", "-")} needs --reference REF in evaluate')


def evaluate_against_reference(args: argparse.Namespace, traj) -> int:
    """``evaluate --reference``: the input's position error on REF's clock, after alignment."""
    from pose_interp.core.alignment import align_positions
    from pose_interp.core.errors import NotEnoughDataError
    from pose_interp.core.time_offset import shift_stamps

    ref = _reference(args)
    offset = time_offset(args, traj, ref)
    p_ref, _ = _spline(ref).evaluate(shift_stamps(traj.t_ns, offset))
    ok = np.all(np.isfinite(p_ref), axis=1)
    if not np.any(ok):
        raise NotEnoughDataError(f'{args.input}: no stamp inside {args.reference} after the '
                                 f'time offset {offset:+.6f} s')
    aligned = align_positions(traj.p_xyz[ok], p_ref[ok], args.align)
    summary = {'input': str(args.input), 'reference': str(args.reference), 'offset_s': offset,
               'align': args.align, 'scale': aligned.scale,
               'rms_translation_m': aligned.rms_m, 'max_translation_m': aligned.max_m,
               'matched': aligned.n_points, 'unmatched': int(np.count_nonzero(~ok))}
    if args.json:
        print(common.json_text(summary))
    else:
        print(f'{args.input} against {args.reference}: offset {offset:+.6f} s, align '
              f'{args.align} (scale {aligned.scale:.6f}): {aligned.n_points} matched, '
              f'{summary["unmatched"]} outside the reference\n'
              f'rms {aligned.rms_m * 1e3:.3f} mm, max {aligned.max_m * 1e3:.3f} mm')
    return common.EXIT_OK
