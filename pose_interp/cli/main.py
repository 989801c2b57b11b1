"""
Entry point of the ``pose-interp`` console script.

Known errors (bad input, a missing topic, an output that exists) are one line on stderr and exit
status ``EXIT_BAD_INPUT`` (2), never a traceback; an unexpected exception is a bug and keeps its
traceback (``docs/errors.md``).
"""

from __future__ import annotations

import argparse
import sys

from pose_interp.cli import (
    average,
    batch,
    call,
    common,
    evaluate,
    info,
    interpolate,
    offset,
    play,
)
from pose_interp.core.errors import PoseInterpError

COMMANDS = (interpolate, average, evaluate, play, info, offset, call)
DESCRIPTION = """\
Poses at any timestamp from trajectory files and ROS bags, with the same core as the
pose_interp node.

examples:
  pose-interp info run.mcap
  pose-interp interpolate gt.csv --at camera_stamps.txt -o poses.txt
  pose-interp average run.bag --topic groundtruth --start 1502792600.0 --end 1502792610.0
  pose-interp evaluate gt.csv --every 20 --methods linear spline --plot errors.png
  pose-interp play run.mcap --clock --rate 2.0
  pose-interp offset V102_groundtruth.csv V102_vio.txt --json
  pose-interp interpolate bags/*.mcap --topic /odom --rate 100 -o poses/ --jobs 2
  pose-interp call get_pose --source odom --at 1502792600.5 --json
"""


def build_parser() -> argparse.ArgumentParser:
    """The ``pose-interp`` parser with every command."""
    parser = argparse.ArgumentParser(
        prog=common.PROG, description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    from pose_interp import __version__
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for module in COMMANDS:
        module.add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns (and, as a console script, exits with) its status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        # interpolate, evaluate and info take many inputs (pose_interp.cli.batch).
        return batch.dispatch(args) if getattr(args, 'many', False) else args.run(args)
    except (PoseInterpError, OSError) as err:
        if isinstance(err, BrokenPipeError):
            return common.EXIT_OK
        common.say(f'error: {common.one_line(err)}')
        return common.EXIT_BAD_INPUT
    except KeyboardInterrupt:
        common.say('interrupted')
        return common.EXIT_INTERRUPTED


if __name__ == '__main__':
    sys.exit(main())
