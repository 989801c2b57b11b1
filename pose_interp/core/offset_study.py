"""
The protocol that measures ``estimate_time_offset``: a copy of a recording on another clock.

A recording is the reference; the copy is the reference's curve sampled at ``rate_hz`` on
stamps that are not the reference's, moved by a known offset, expressed in another world frame
and another body orientation, with Gaussian pose noise. The tests and
``benchmarks/bench_time_offset.py`` both use it, so their figures are the same experiment.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from pose_interp.core import so3
from pose_interp.core.evaluation import add_pose_noise
from pose_interp.core.time_offset import NS_PER_S, shift_stamps

STUDY_RATE_HZ = 30.0
STUDY_SIGMA_P_M = 0.002
STUDY_SIGMA_R_RAD = math.radians(0.2)
#: The copy's stamps start this fraction of its spacing after the reference's first stamp, so
#: that they are never the reference's own stamps.
STAMP_PHASE = 0.37


@dataclass(frozen=True, eq=False)
class ShiftedCopy:
    """
    OTHER's samples and the truth they were made from.

    Attributes
    ----------
    t_ns, p_xyz, q_xyzw : numpy.ndarray
        OTHER's samples on its own clock.
    offset_s : float
        The true offset (OTHER's stamp + offset = REF's clock).
    world_rotation_xyzw, body_rotation_xyzw : numpy.ndarray, shape (4,)
        The true ``q_wr_wo`` and ``q_bo_br``.
    world_translation_m : numpy.ndarray, shape (3,)
        OTHER's world origin in REF's world.
    """

    t_ns: np.ndarray
    p_xyz: np.ndarray
    q_xyzw: np.ndarray
    offset_s: float
    world_rotation_xyzw: np.ndarray
    body_rotation_xyzw: np.ndarray
    world_translation_m: np.ndarray


def shifted_copy(ref, offset_s: float, rng: np.random.Generator, *,
                 rate_hz: float = STUDY_RATE_HZ, sigma_p_m: float = STUDY_SIGMA_P_M,
                 sigma_r_rad: float = STUDY_SIGMA_R_RAD, start_ns: int | None = None,
                 end_ns: int | None = None) -> ShiftedCopy:
    """
    ``ref`` (a ``PoseSpline``) sampled on another clock, in other frames, with noise.

    The world and body rotations and the world translation are drawn from ``rng``; stamps where
    ``ref`` has no pose (its gaps, beyond its ends) are left out, as a real source would lack
    them. ``start_ns``/``end_ns`` (REF's clock) restrict the copy to a window.
    """
    step_ns = NS_PER_S / rate_hz
    first = ref.start_ns if start_ns is None else max(int(start_ns), ref.start_ns)
    last = ref.end_ns if end_ns is None else min(int(end_ns), ref.end_ns)
    count = int((last - first) / step_ns)
    t_ref = first + np.round((np.arange(count) + STAMP_PHASE) * step_ns).astype(np.int64)
    p, q = ref.evaluate(t_ref)
    ok = np.all(np.isfinite(p), axis=1)
    t_ref, p, q = t_ref[ok], p[ok], q[ok]
    q_world = so3.exp(rng.normal(0.0, 1.0, 3))
    q_body = so3.exp(rng.normal(0.0, 1.0, 3))
    t_world = rng.normal(0.0, 5.0, 3)
    # p_ref = R_wr_wo p_other + t  and  q_ref = q_wr_wo q_other q_bo_br.
    q_wo_wr = so3.inverse(q_world)
    p_other = so3.rotate(q_wo_wr, p - t_world)
    q_other = so3.compose(so3.compose(q_wo_wr, q), so3.inverse(q_body))
    if sigma_p_m or sigma_r_rad:
        p_other, q_other = add_pose_noise(p_other, q_other, sigma_p_m, sigma_r_rad, rng)
    return ShiftedCopy(t_ns=shift_stamps(t_ref, -offset_s), p_xyz=p_other, q_xyzw=q_other,
                       offset_s=float(offset_s), world_rotation_xyzw=q_world,
                       body_rotation_xyzw=q_body, world_translation_m=t_world)
