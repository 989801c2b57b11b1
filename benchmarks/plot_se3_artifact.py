"""
Plot the SE(3) artifact: a straight-line translation with a simultaneous rotation.

The samples move along x at 1 m/s while yawing at ``YAW_RATE_RAD_S``, every ``SPACING_S``.
Split R/p (``kernel-cubic``, and ``cumulative`` for the B-spline) keeps the path on the line;
the joint SE(3) construction (``se3`` with either basis) bends it between the samples, because the
SE(3) increments are screws. Writes ``docs/img/se3_artifact.png`` and prints the deviations.

Usage: ``python3 benchmarks/plot_se3_artifact.py [output.png]``
"""

from __future__ import annotations

from pathlib import Path
import sys

import numpy as np

from pose_interp.core import so3
from pose_interp.core.methods.cumulative import CumulativeSegment
from pose_interp.core.methods.kernel import KernelCubicSegment
from pose_interp.core.methods.se3 import SE3Segment

YAW_RATE_RAD_S = 2.0
SPACING_S = 0.5
DURATION_S = 4.0
DEFAULT_OUTPUT = Path(__file__).resolve().parents[1] / 'docs' / 'img' / 'se3_artifact.png'


def artifact_curves():
    """Samples and the curves of each construction, ``{label: (x, y)}`` in metres."""
    t = np.arange(0.0, DURATION_S + 1e-9, SPACING_S)
    p = np.stack([t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    q = so3.exp(np.stack([np.zeros_like(t), np.zeros_like(t), YAW_RATE_RAD_S * t], axis=1))
    x = np.linspace(0.0, DURATION_S, 801)
    curves = {
        'split R/p, kernel-cubic': KernelCubicSegment(t, p, q),
        'split R/p, cumulative B-spline': CumulativeSegment(t, p, q),
        'se3, kernel-cubic basis': SE3Segment(t, p, q),
        'se3, B-spline basis (Lovegrove et al.)': SE3Segment(t, p, q, basis='bspline'),
    }
    out = {}
    for label, seg in curves.items():
        pos, _ = seg.evaluate(x)
        out[label] = (pos[:, 0], pos[:, 1])
    return (t, p, q), out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    output = Path(argv[0]) if argv else DEFAULT_OUTPUT
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    (t, p, q), curves = artifact_curves()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    styles = ['-', '--', '-', '-']
    for (label, (x, y)), style in zip(curves.items(), styles):
        dev_mm = 1e3 * np.max(np.abs(y))
        ax.plot(x, 1e3 * y, style, label=f'{label}: max {dev_mm:.1f} mm off the line')
        print(f'{label:45s} max deviation from the straight line {dev_mm:8.3f} mm')
    ax.plot(p[:, 0], 1e3 * p[:, 1], 'ko', label='samples (straight line, yaw 2 rad/s)')
    heading = so3.rotate(q, np.array([1.0, 0.0, 0.0]))
    ax.quiver(p[:, 0], 1e3 * p[:, 1], heading[:, 0], heading[:, 1], angles='xy',
              scale=25, width=0.003, color='0.5')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (mm)')
    ax.set_title('Straight translation while turning: split R/p stays straight, SE(3) bends')
    ax.legend(fontsize=7, loc='lower left')
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=120)
    print(f'wrote {output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
