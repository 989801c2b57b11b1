"""
``se3``: the joint SE(3) construction.

And the artifact that makes split R/p the default.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.core.methods.cumulative import CumulativeSegment
from pose_interp.core.methods.kernel import KernelCubicSegment
from pose_interp.core.methods.se3 import SE3Segment, _se3_exp, _se3_log

PLOT_SCRIPT = Path(__file__).resolve().parents[1] / 'benchmarks' / 'plot_se3_artifact.py'


def _straight_while_turning(yaw_rate_rad_s, spacing_s=0.5, duration_s=4.0):
    t = np.arange(0.0, duration_s + 1e-9, spacing_s)
    p = np.stack([t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    q = so3.exp(np.stack([np.zeros_like(t), np.zeros_like(t), yaw_rate_rad_s * t], axis=1))
    return t, p, q


def test_exp_log_round_trip_including_small_angles(rng):
    rho = rng.normal(size=(50, 3))
    phi = rng.normal(size=(50, 3)) * np.r_[np.full(25, 1.0), np.full(25, 1e-7)][:, None]
    q, t = _se3_exp(rho, phi)
    rho2, phi2 = _se3_log(q, t)
    assert np.max(np.abs(rho2 - rho)) < 1e-12
    assert np.max(np.abs(phi2 - phi)) < 1e-12


@pytest.mark.parametrize('basis, split_cls', [('kernel-cubic', KernelCubicSegment),
                                              ('bspline', CumulativeSegment)])
def test_translation_bends_with_the_rotation_only_on_se3(basis, split_cls):
    x = np.linspace(0.0, 4.0, 801)
    t, p, q = _straight_while_turning(2.0)
    split_p, split_q = split_cls(t, p, q).evaluate(x)
    se3_p, se3_q = SE3Segment(t, p, q, basis=basis).evaluate(x)
    # Split R/p keeps a straight-line translation straight ...
    assert np.max(np.abs(split_p[:, 1:])) < 1e-12
    # ... the joint SE(3) curve leaves the line between the samples (millimetres to decimetres),
    assert np.max(np.abs(se3_p[:, 1])) > 5e-3
    # while the rotation parts agree (same weights, same SO(3) increments).
    assert np.max(so3.angle_between(split_q, se3_q)) < 1e-9
    # Without rotation SE(3) degenerates to the split curve: the bend comes from the rotation.
    t0, p0, q0 = _straight_while_turning(0.0)
    flat, _ = SE3Segment(t0, p0, q0, basis=basis).evaluate(x)
    assert np.max(np.abs(flat[:, 1:])) < 1e-12


def test_bend_grows_with_the_turn_rate():
    x = np.linspace(0.0, 4.0, 801)
    bends = []
    for rate in (0.5, 1.0, 2.0):
        t, p, q = _straight_while_turning(rate)
        pos, _ = SE3Segment(t, p, q).evaluate(x)
        bends.append(np.max(np.abs(pos[:, 1])))
    assert bends[0] < bends[1] < bends[2]


def test_kernel_basis_interpolates_and_bspline_basis_does_not(rng):
    t = np.cumsum(rng.uniform(0.05, 0.3, 20))
    p = rng.normal(size=(20, 3))
    q = so3.make_continuous(so3.exp(np.cumsum(rng.normal(scale=0.3, size=(20, 3)), axis=0)))
    pk, qk = SE3Segment(t, p, q).evaluate(t)
    assert np.max(np.abs(pk - p)) < 1e-9 and np.max(so3.angle_between(qk, q)) < 1e-9
    assert SE3Segment(t, p, q).interpolating
    bs = SE3Segment(t, p, q, basis='bspline')
    pb, _ = bs.evaluate(t)
    assert not bs.interpolating
    assert np.max(np.linalg.norm(pb - p, axis=1)) > 1e-2


def test_plot_script_writes_the_figure(tmp_path):
    pytest.importorskip('matplotlib', reason='matplotlib is needed only for the plot')
    spec = importlib.util.spec_from_file_location('plot_se3_artifact', PLOT_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / 'se3.png'
    assert module.main([str(out)]) == 0
    assert out.stat().st_size > 10_000
    _, curves = module.artifact_curves()
    split_y = curves['split R/p, kernel-cubic'][1]
    se3_y = curves['se3, kernel-cubic basis'][1]
    assert np.max(np.abs(split_y)) < 1e-12 < np.max(np.abs(se3_y))
