"""``pose-interp evaluate``: decimate a recording, interpolate it back, tabulate the errors."""

from __future__ import annotations

import argparse
import math

from pose_interp.cli import batch, common, offset, progress
from pose_interp.io.inputs import check_outputs

HELP = 'decimate-and-reinterpolate study: errors per method beside lerp+slerp and scipy'
EPILOG = """\
examples:
  pose-interp evaluate V102_groundtruth.csv --every 20
  pose-interp evaluate fr2_desk_groundtruth.txt --rate 10 --methods linear spline cumulative \\
      --plot fr2_errors.png

Every K-th sample is kept (or the rate closest to --rate HZ); each method is built from the kept
samples and scored at the held-out ones (pose_interp.core.evaluation.decimate_study). The linear
method is tf2's lerp+slerp; scipy is CubicSpline + RotationSpline, always included.
"""
DEFAULT_EVERY = 20


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add this command's parser to ``subparsers``; returns it."""
    from pose_interp.config import METHODS

    parser = common.add_command_parser(subparsers, 'evaluate', HELP, EPILOG)
    common.add_input_arguments(parser, many=True)
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--every', type=int, metavar='K',
                       help=f'keep every K-th sample (default {DEFAULT_EVERY})')
    group.add_argument('--rate', type=float, metavar='HZ', help='decimate to about HZ')
    parser.add_argument('--methods', nargs='+', choices=METHODS, default=['linear', 'spline'],
                        metavar='M', help=f'methods to compare (default: linear spline; '
                                          f'choices: {", ".join(METHODS)})')
    parser.add_argument('--plot', metavar='FILE',
                        help='write a figure: errors over time, and R(t) in log space (several '
                             'inputs: a folder of <input name>.png)')
    parser.add_argument('--force', action='store_true', help='overwrite an existing --plot')
    parser.add_argument('--json', action='store_true', help='print JSON (several inputs: a list)')
    offset.add_offset_arguments(parser, align=True)
    batch.add_arguments(parser)
    progress.add_arguments(parser)
    parser.set_defaults(run=run, many=True)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    from pose_interp.core.evaluation import decimate_study, decimation_split

    if args.plot:
        # the plot is checked before any work, as interpolate's outputs (never an input)
        check_outputs({'--plot': args.plot},
                      {'INPUT': args.input, '--times': getattr(args, 'times', None),
                       '--reference': getattr(args, 'reference', None)}, force=args.force)
    offset.check_reference_options(args)
    traj = common.load_poses(args)
    if args.reference:
        return offset.evaluate_against_reference(args, traj)
    every = args.every if args.every is not None or args.rate is not None else DEFAULT_EVERY
    # One study per method, so that the bar moves; each method is scored on its own anyway.
    bar = common.Progress(len(args.methods) + 1, 'evaluate', args=args, unit='method',
                          work=len(traj))
    results = []
    for k, method in enumerate(args.methods):
        results.extend(decimate_study(traj.t_ns, traj.p_xyz, traj.q_xyzw, every=every,
                                      rate_hz=args.rate, methods=[method], include_scipy=False))
        bar.update(k + 1)
    results.extend(decimate_study(traj.t_ns, traj.p_xyz, traj.q_xyzw, every=every,
                                  rate_hz=args.rate, methods=[], include_scipy=True))
    bar.close()
    split = decimation_split(traj.t_ns, every=every, rate_hz=args.rate)
    if args.json:
        print(common.json_text({
            'input': str(args.input), 'every': split.every, 'kept': int(split.kept.size),
            'held_out': int(split.held_out.size), 'excluded': split.excluded,
            'results': [{
                'method': r.method, 'rms_translation_m': r.rms_translation_m,
                'max_translation_m': r.max_translation_m,
                'rms_rotation_rad': r.rms_rotation_rad, 'max_rotation_rad': r.max_rotation_rad,
                'evaluated': r.evaluated, 'missing': r.missing} for r in results]}))
    else:
        print(f'{args.input}: {len(traj)} poses, every {split.every}: {split.kept.size} kept, '
              f'{split.held_out.size} held out, {split.excluded} excluded (dropouts)')
        print(f'{"method":<16}{"rms mm":>10}{"max mm":>10}{"rms deg":>10}{"max deg":>10}'
              f'{"scored":>8}{"missing":>8}')
        for r in results:
            print(f'{r.method:<16}{r.rms_translation_m * 1e3:>10.3f}'
                  f'{r.max_translation_m * 1e3:>10.3f}{math.degrees(r.rms_rotation_rad):>10.4f}'
                  f'{math.degrees(r.max_rotation_rad):>10.4f}{r.evaluated:>8}{r.missing:>8}')
    if args.plot:
        _plot(args.plot, traj, results)
        common.say(f'{args.plot}: written')
    return common.EXIT_OK


def _plot(path: str, traj, results) -> None:
    import os
    import tempfile

    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    from pose_interp.core import so3

    t0 = int(traj.t_ns[0])
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for r, (label, style) in zip(results, curve_styles(results)):
        ts = (r.t_ns - t0) / 1e9
        axes[0].plot(ts, r.translation_error_m * 1e3, lw=0.7, label=label, **style)
        axes[1].plot(ts, np.degrees(r.rotation_error_rad), lw=0.7, label=label, **style)
    axes[0].set_ylabel('translation error (mm)')
    axes[1].set_ylabel('rotation error (deg)')
    axes[0].legend(loc='upper right')
    q = so3.make_continuous(so3.normalize_xyzw(traj.q_xyzw))
    rotvec = so3.log(so3.between(q[:1], q))
    ts, rotvec = break_at_wraps((traj.t_ns - t0) / 1e9, rotvec)
    for k, axis in enumerate('xyz'):
        axes[2].plot(ts, rotvec[:, k], lw=0.7, label=f'log(R0^-1 R(t))_{axis}')
    axes[2].set_ylabel('rotation vector (rad)')
    axes[2].set_xlabel('time since first sample (s)')
    axes[2].legend(loc='upper right')
    fig.tight_layout()
    folder = os.path.dirname(os.path.abspath(path))
    suffix = os.path.splitext(path)[1] or '.png'
    fd, tmp = tempfile.mkstemp(prefix='.plot.', suffix=suffix, dir=folder)
    os.close(fd)
    try:
        fig.savefig(tmp)
        # mkstemp makes the file 0600; a plot is as readable as the other outputs (0666 & ~umask).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        plt.close(fig)


# Line styles cycled over curves that coincide with an earlier one, so that both stay visible.
_DUPLICATE_STYLES = ({'ls': '--'}, {'ls': ':'}, {'ls': '-.'})


def curve_styles(results) -> list[tuple[str, dict]]:
    """
    A legend label and line style per result; a curve equal to an earlier one says so.

    Drawn plainly, a method whose errors equal another's (linear and scipy on some inputs, a
    method asked twice) lies exactly over it and vanishes from the figure.
    """
    import numpy as np

    out = []
    for k, r in enumerate(results):
        same = [e.method for e in results[:k]
                if e.t_ns.shape == r.t_ns.shape and np.array_equal(e.t_ns, r.t_ns)
                and np.array_equal(e.translation_error_m, r.translation_error_m, equal_nan=True)
                and np.array_equal(e.rotation_error_rad, r.rotation_error_rad, equal_nan=True)]
        if same:
            style = dict(_DUPLICATE_STYLES[(len(same) - 1) % len(_DUPLICATE_STYLES)])
            out.append((f'{r.method} (= {same[0]})', style))
        else:
            out.append((r.method, {}))
    return out


def break_at_wraps(ts, rotvec):
    """
    ``(ts, rotvec)`` with a NaN row between two samples where the rotation vector wraps at pi.

    Past an angle of pi the logarithm jumps to the opposite vector; a line drawn across the jump
    is a vertical stroke that no motion made, so the curve is cut there instead.
    """
    import math

    import numpy as np

    rotvec = np.asarray(rotvec, dtype=np.float64)
    jumps = np.flatnonzero(np.linalg.norm(np.diff(rotvec, axis=0), axis=1) > math.pi) + 1
    if jumps.size == 0:
        return np.asarray(ts, dtype=np.float64), rotvec
    return (np.insert(np.asarray(ts, dtype=np.float64), jumps, np.nan),
            np.insert(rotvec, jumps, np.nan, axis=0))
