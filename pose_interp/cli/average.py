"""``pose-interp average``: the mean pose of a source over a time window, with its spread."""

from __future__ import annotations

import argparse
import math

import numpy as np

from pose_interp.cli import common
from pose_interp.core.errors import NotEnoughDataError
from pose_interp.io.errors import InputFileError

HELP = 'mean pose, dispersion and outliers of a source over a time window'
EPILOG = """\
examples:
  pose-interp average V102_groundtruth.csv --start 1403715530.0 --end 1403715531.0
  pose-interp average ROS_example.bag --topic groundtruth --method l1 --json

--start/--end: a token with a decimal point or an exponent is seconds, a bare integer is
nanoseconds (inclusive bounds). Rotation methods: quaternion (Markley eigenvector), chordal,
geodesic (Karcher), l1 (robust; flags outliers).
"""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add this command's parser to ``subparsers``; returns it."""
    from pose_interp.core.averaging import DEFAULT_METHOD, METHODS

    parser = common.add_command_parser(subparsers, 'average', HELP, EPILOG)
    common.add_input_arguments(parser)
    parser.add_argument('--start', metavar='STAMP', help='first stamp of the window')
    parser.add_argument('--end', metavar='STAMP', help='last stamp of the window')
    parser.add_argument('--method', choices=METHODS, default=DEFAULT_METHOD,
                        help=f'rotation averaging method (default: {DEFAULT_METHOD})')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.set_defaults(run=run)
    return parser


def _stamp(flag: str, text: str | None) -> int | None:
    from pose_interp.io.stamps import ns_from_stamp_token

    if text is None:
        return None
    try:
        return ns_from_stamp_token(text)
    except ValueError as err:
        raise InputFileError(f'{flag}: {err}') from err


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    from pose_interp.core.averaging import average_poses

    start = _stamp('--start', args.start)
    end = _stamp('--end', args.end)
    if start is not None and end is not None and end < start:
        raise InputFileError(f'--end {args.end} is before --start {args.start}')
    traj = common.load_poses(args)
    keep = np.ones(len(traj), dtype=bool)
    if start is not None:
        keep &= traj.t_ns >= start
    if end is not None:
        keep &= traj.t_ns <= end
    if not np.any(keep):
        raise NotEnoughDataError(
            f'{args.input}: no pose between {args.start or "the start"} and '
            f'{args.end or "the end"} (data spans {traj.t_ns[0]} .. {traj.t_ns[-1]} ns)')
    t = traj.t_ns[keep]
    avg = average_poses(t, traj.p_xyz[keep], traj.q_xyzw[keep], method=args.method)
    outlier_stamps = t[~avg.inlier_mask].tolist()
    record = {
        'input': str(args.input), 'method': avg.method, 'samples': int(t.shape[0]),
        'first_ns': int(t[0]), 'last_ns': int(t[-1]),
        'p_xyz': avg.p_xyz.tolist(), 'q_xyzw': avg.q_xyzw.tolist(),
        'dispersion_m': avg.dispersion_m, 'dispersion_rad': avg.dispersion_rad,
        'samples_used': avg.samples_used, 'outliers': avg.outliers,
        'outlier_t_ns': outlier_stamps,
        'covariance': avg.covariance.tolist(),
    }
    if args.json:
        print(common.json_text(record))
        return common.EXIT_OK
    p, q = avg.p_xyz, avg.q_xyzw
    print(f'samples:    {t.shape[0]} ({t[0]} .. {t[-1]} ns), method {avg.method}')
    print(f'mean p_xyz: {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} m')
    print(f'mean q_xyzw: {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}')
    print(f'dispersion: {avg.dispersion_m:.6f} m RMS, '
          f'{math.degrees(avg.dispersion_rad):.6f} deg RMS')
    std = np.sqrt(np.clip(np.diag(avg.covariance), 0.0, None))
    print('std (x y z m, rx ry rz rad): ' + ' '.join(f'{s:.3g}' for s in std))
    print(f'outliers:   {avg.outliers} of {t.shape[0]}'
          + (f' (first at {outlier_stamps[0]} ns)' if outlier_stamps else ''))
    return common.EXIT_OK
