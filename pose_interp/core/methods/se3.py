"""
The ``se3`` method (opt-in): the joint SE(3) cumulative construction.

After Lovegrove, Patron-Perez and Sibley (Spline Fusion, BMVC 2013).

The poses ``T_k = (R_k, p_k)`` are the control points of one curve on SE(3):

    T(t) = T_b * prod_{j=1..K} exp(B~_b+j(t) xi_b+j),   xi_k = log(T_k-1^-1 T_k)  (twists),

with the cumulative weights of ``basis``: ``'kernel-cubic'`` (default; the non-uniform Keys
kernel, so the curve passes through every sample and compares like for like with the split
methods) or ``'bspline'`` (the clamped non-uniform cubic B-spline with the samples as control
poses, approximating, as in the paper).

Why split R/p is the default. ``log(T_k-1^-1 T_k)`` couples translation to rotation: its
translational part is ``V(phi)^-1 R_k-1^T (p_k - p_k-1)``, and ``exp`` of a scaled twist moves
along a screw. A body that translates along a straight line while it turns is therefore given a
curved (helical) path between the samples, which it never took; with split R/p any method whose
weights sum to one keeps such a path straight. The knot density also cannot differ between
rotation and translation on SE(3). ``test_methods_se3.py`` and
``benchmarks/plot_se3_artifact.py`` (``docs/img/se3_artifact.png``) show the bend.

Derivatives (body twist ``(v_b, w_b)`` with ``T^-1 dT/dt = hat(v_b, w_b)``): with
``A_j = exp(B~_j xi_j)``, ``eta = Ad(A_j^-1) zeta_j-1``,
``zeta_j = eta + B~'_j xi_j`` and ``gamma_j = Ad(A_j^-1) gamma_j-1 + ad(eta) B~'_j xi_j +
B~''_j xi_j``. Reported: ``v = R v_b`` and ``a = R (w_b x v_b + dv_b/dt)`` in the parent frame,
``w_b`` and ``dw_b/dt`` in the body frame; all analytic. Continuity is that of the basis (C1 for
``kernel-cubic``, whose acceleration jumps at the samples; C2 for ``bspline``). Local: append and
trim are O(1).
"""

from __future__ import annotations

import numpy as np

from pose_interp.core import so3
from pose_interp.core._ext import _covariance
from pose_interp.core.covariance import window_covariance
from pose_interp.core.errors import ConfigError
from pose_interp.core.methods.cumulative import (
    CumulativeFormSegment,
    CumulativeSegment,
    check_option_keys,
)
from pose_interp.core.methods.kernel import KernelCubicSegment

#: Step of the central differences of ``SE3Segment.covariance`` (m and rad): their truncation
#: error is ~step^2 (1e-10 relative), their rounding ~1e-16 |p| / step.
COVARIANCE_STEP = 1e-5

#: Stamps per batch of ``SE3Segment.covariance`` (bounds its memory to ~30 MB).
COVARIANCE_CHUNK = 2048

#: Accepted values of the ``basis`` option.
SE3_BASES = ('kernel-cubic', 'bspline')
# Below this rotation angle (rad) the V-matrix coefficients use their series.
_SERIES_BELOW_RAD = 1e-4


def _v_coefficients(theta):
    small = theta < _SERIES_BELOW_RAD
    th = np.where(small, 1.0, theta)
    c1 = np.where(small, 0.5 - theta ** 2 / 24.0, (1.0 - np.cos(th)) / th ** 2)
    c2 = np.where(small, 1.0 / 6.0 - theta ** 2 / 120.0, (th - np.sin(th)) / th ** 3)
    return c1, c2


def _se3_exp(rho, phi):
    """Twist ``(rho, phi)`` (..., 3) each -> ``(q (..., 4), t (..., 3))``."""
    c1, c2 = _v_coefficients(np.linalg.norm(phi, axis=-1))
    pxr = so3.cross(phi, rho)
    t = rho + c1[..., None] * pxr + c2[..., None] * so3.cross(phi, pxr)
    return so3.exp(phi), t


def _se3_log(q, t):
    """Pose ``(q (..., 4), t (..., 3))`` -> twist ``(rho, phi)``."""
    phi = so3.log(q)
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < _SERIES_BELOW_RAD
    th = np.where(small, 1.0, theta)
    c = np.where(small, 1.0 / 12.0 + theta ** 2 / 720.0,
                 (1.0 - th * np.sin(th) / (2.0 * (1.0 - np.cos(th)))) / th ** 2)
    pxt = so3.cross(phi, t)
    rho = t - 0.5 * pxt + c[..., None] * so3.cross(phi, pxt)
    return rho, phi


def _ad_inv(q, t, v, w):
    """``Ad(A^-1)`` applied to twists ``(v, w)`` for ``A = (q, t)``."""
    q_inv = so3.inverse(q)
    return so3.rotate(q_inv, v - so3.cross(t, w)), so3.rotate(q_inv, w)


class SE3Segment(CumulativeFormSegment):
    """
    Joint SE(3) cumulative curve over the sample poses (opt-in; split R/p is the default).

    Parameters
    ----------
    t_s, p_xyz, q_xyzw
        Samples, ``N >= 1``.
    basis : str, optional
        ``'kernel-cubic'`` (default, interpolating, C1) or ``'bspline'`` (cubic B-spline with the
        samples as control poses, approximating, C2).
    """

    name = 'se3'

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        check_option_keys(self.name, options, ('basis',))
        basis = options.get('basis', 'kernel-cubic')
        if basis not in SE3_BASES:
            raise ConfigError(f'method se3: option basis={basis!r} must be one of {SE3_BASES}')
        self.basis = basis
        if basis == 'bspline':
            self._weights_from = CumulativeSegment(t_s, p_xyz, q_xyzw, order=4)
        else:
            self._weights_from = KernelCubicSegment(t_s, p_xyz, q_xyzw)
        self.interpolating = basis == 'kernel-cubic'
        self._store = self._weights_from._store
        self._trim_margin = self._weights_from._trim_margin

    def _window(self, x, n_derivatives):
        return self._weights_from._window(x, n_derivatives)

    def _controls(self, b, k):
        # The weights' own controls: for 'bspline' those of cumulative, with its phantom
        # controls past the ends (its window counts from the first sample ever held).
        return self._weights_from._controls(b, k)

    def append(self, t_s, p_xyz, q_xyzw):
        # Through the weights' segment: cumulative notes its first two samples (the phantoms).
        self._weights_from.append(t_s, p_xyz, q_xyzw)

    def _rebuild_options(self) -> dict:
        return {'basis': self.basis}

    def _control_poses(self, b, k):
        """
        The active controls: poses ``(M, K + 1, 4)``, ``(M, K + 1, 3)``, validity ``(M, K, 1)``.

        A control past the last stored one has no weight. ``kernel-cubic`` reads the stored
        samples; ``bspline`` composes cumulative's controls (phantoms past the ends included,
        all valid): reading the stored rows at cumulative's window index put the rotation
        0.45 rad off its own B-spline once cumulative's ends gained phantoms (test_methods_se3).
        """
        st = self._store
        n = len(st)
        if self.basis != 'bspline':
            idx = b[:, None] + np.arange(k + 1)[None, :]
            valid = (idx < n)[:, 1:, None]
            idx = np.minimum(idx, n - 1)
            return st.q[idx], st.p[idx], valid
        q_base, incr_q, p_base, incr_p = self._controls(b, k)
        m = b.shape[0]
        q_c = np.empty((m, k + 1, 4))
        q_c[:, 0] = q_base
        for j in range(k):
            q_c[:, j + 1] = so3.compose(q_c[:, j], so3.exp(incr_q[:, j]))
        p_c = np.concatenate([p_base[:, None], p_base[:, None] + np.cumsum(incr_p, axis=1)],
                             axis=1)
        return q_c, p_c, np.ones((m, k, 1), dtype=bool)

    def _checks_controls(self) -> bool:
        # cumulative's controls (phantoms past the ends) for 'bspline'; the samples for kernel
        return self.basis == 'bspline'

    def covariance_one(self, t_s: float, sample_cov):
        """
        ``covariance`` at one time; with the ``kernel-cubic`` basis its window in plain Python.

        (``KernelCubicSegment.window_one``), then ``se3_many`` on that one stamp; the
        ``bspline`` basis (phantom controls at the ends) through the array path.
        """
        st = self._store
        if self.basis != 'kernel-cubic' or sample_cov is None or len(st) == 1:
            return super().covariance_one(t_s, sample_cov)
        at, rows, valid, cum = self._weights_from.window_one(float(t_s))
        if at is not None:
            return np.array(sample_cov[at], dtype=np.float64)
        return self._controls_covariance(cum, valid, rows,
                                         np.ascontiguousarray(sample_cov, np.float64))[0]

    def _controls_covariance(self, cum, valid, idx, cov):
        """
        First order through the joint construction: a numerical Jacobian in every control.

        ``log(T_k-1^-1 T_k)`` couples each control's position with its rotation, so the
        Jacobian of the pose at ``t`` in control ``k``'s left error ``[dp, dtheta]`` is a full
        6x6; it is taken by central differences (``COVARIANCE_STEP``) of the curve rebuilt
        locally from the ``K + 1`` (4) active controls with one coordinate perturbed:
        ``12 (K + 1)`` poses per stamp, compiled (``_ext/covariance.c``'s ``se3_many``, no GIL;
        ``_controls_covariance_reference`` is the numpy it is held to). Then
        ``sum_k J_k C_k J_k^T``.
        """
        st = self._store
        out = np.empty((cum.shape[0], 6, 6))
        _covariance.se3_many(st.q, st.p, cov, idx.astype(np.int64), valid.astype(np.int64),
                             np.ascontiguousarray(cum), COVARIANCE_STEP, out)
        return out

    def _controls_covariance_reference(self, cum, valid, idx, cov):
        st = self._store
        out = np.empty((cum.shape[0], 6, 6))
        # in chunks: the batch holds 48 perturbed windows a stamp
        for a in range(0, cum.shape[0], COVARIANCE_CHUNK):
            z = slice(a, a + COVARIANCE_CHUNK)
            jac = _se3_jacobians(st.q[idx[z]], st.p[idx[z]], valid[z], cum[z])
            out[z] = window_covariance(jac, cov[idx[z]])
        return out

    def _eval(self, t_s, n_derivatives: int):
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        st = self._store
        n = len(st)
        if n == 1:
            return super()._eval(x, n_derivatives)
        b, weights = self._window(x, n_derivatives)
        k = weights.shape[2]
        q_c, p_c, valid = self._control_poses(b, k)
        rel_q = so3.between(q_c[:, :-1], q_c[:, 1:])
        rel_t = so3.rotate(so3.inverse(q_c[:, :-1]), p_c[:, 1:] - p_c[:, :-1])
        rho, phi = _se3_log(rel_q, rel_t)
        rho = rho * valid
        phi = phi * valid
        q = q_c[:, 0].copy()
        p = p_c[:, 0].copy()
        m = x.shape[0]
        zv = np.zeros((m, 3))
        zw = np.zeros((m, 3))
        gv = np.zeros((m, 3))
        gw = np.zeros((m, 3))
        for j in range(k):
            wj = weights[0, :, j, None]
            qa, ta = _se3_exp(wj * rho[:, j], wj * phi[:, j])
            p = p + so3.rotate(q, ta)
            q = so3.compose(q, qa)
            if n_derivatives >= 1:
                dv = weights[1, :, j, None] * rho[:, j]
                dw = weights[1, :, j, None] * phi[:, j]
                ev, ew = _ad_inv(qa, ta, zv, zw)
                if n_derivatives >= 2:
                    gv, gw = _ad_inv(qa, ta, gv, gw)
                    # ad(eta) delta = (w_eta x v_d + v_eta x w_d, w_eta x w_d)
                    gv = gv + so3.cross(ew, dv) + so3.cross(ev, dw) \
                        + weights[2, :, j, None] * rho[:, j]
                    gw = gw + so3.cross(ew, dw) + weights[2, :, j, None] * phi[:, j]
                zv = ev + dv
                zw = ew + dw
        v = so3.rotate(q, zv) if n_derivatives >= 1 else None
        a = so3.rotate(q, so3.cross(zw, zv) + gv) if n_derivatives >= 2 else None
        return (p, q, v, zw if n_derivatives >= 1 else None, a,
                gw if n_derivatives >= 2 else None)


def _se3_pose(q_c, p_c, valid, w0):
    """
    The pose of the SE(3) cumulative form from its controls (``SE3Segment._eval``'s order 0).

    ``q_c`` ``(M, K + 1, 4)``, ``p_c`` ``(M, K + 1, 3)``, ``valid`` ``(M, K, 1)``, ``w0``
    ``(M, K)``: the same operations in the same order as ``_eval``, for the covariance's
    perturbed controls.
    """
    rel_q = so3.between(q_c[:, :-1], q_c[:, 1:])
    rel_t = so3.rotate(so3.inverse(q_c[:, :-1]), p_c[:, 1:] - p_c[:, :-1])
    rho, phi = _se3_log(rel_q, rel_t)
    rho = rho * valid
    phi = phi * valid
    q = q_c[:, 0].copy()
    p = p_c[:, 0].copy()
    for j in range(w0.shape[1]):
        wj = w0[:, j, None]
        qa, ta = _se3_exp(wj * rho[:, j], wj * phi[:, j])
        p = p + so3.rotate(q, ta)
        q = so3.compose(q, qa)
    return p, q


def _se3_jacobians(q_c, p_c, valid, w0):
    """Central-difference Jacobians ``(M, K + 1, 6, 6)`` of the pose in the controls' errors."""
    m, c = q_c.shape[:2]
    k = c - 1
    steps = np.concatenate([np.eye(6), -np.eye(6)]) * COVARIANCE_STEP
    n_pert = c * 12
    qb = np.repeat(q_c[None], n_pert, 0)
    pb = np.repeat(p_c[None], n_pert, 0)
    for kk in range(c):
        for r in range(12):
            row = kk * 12 + r
            pb[row, :, kk] += steps[r, :3]
            qb[row, :, kk] = so3.compose(so3.exp(np.broadcast_to(steps[r, 3:], (m, 3))),
                                         q_c[:, kk])
    vb = np.broadcast_to(valid[None, :, 1:, None], (n_pert, m, k, 1)).reshape(-1, k, 1)
    wb = np.broadcast_to(w0[None], (n_pert, m, k)).reshape(-1, k)
    p_out, q_out = _se3_pose(qb.reshape(-1, c, 4), pb.reshape(-1, c, 3), vb, wb)
    p_out = p_out.reshape(c, 2, 6, m, 3)
    q_out = q_out.reshape(c, 2, 6, m, 4)
    dp = (p_out[:, 0] - p_out[:, 1]) / (2.0 * COVARIANCE_STEP)
    dr = so3.log(so3.compose(q_out[:, 0], so3.inverse(q_out[:, 1]))) / (2.0 * COVARIANCE_STEP)
    # (control, input coordinate, stamp, output) -> (stamp, control, output, input)
    jac = np.concatenate([dp, dr], axis=-1).transpose(2, 0, 3, 1)
    return np.where(valid[:, :, None, None], jac, 0.0)
