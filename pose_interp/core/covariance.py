"""
Pose covariances: first-order propagation through the interpolation of a bracket.

Convention (as ``geometry_msgs/PoseWithCovariance``): a pose covariance is 6x6 in the order
``[x, y, z, rot_x, rot_y, rot_z]`` of the error ``[p_true - p, log(R_true R^T)]``: a left
perturbation, a rotation about the parent frame's axes. ``N`` covariances are ``(N, 6, 6)``; a
sample without one is an all-NaN 6x6.

Lerp + slerp of a bracket
    For ``s`` in ``[0, 1]``: ``p(s) = (1 - s) p0 + s p1`` and ``R(s) = R0 Exp(s phi)`` with
    ``phi = Log(R0^T R1)``. Perturb the samples on the left, ``R0' = Exp(a) R0`` and
    ``R1' = Exp(b) R1``. Then ``R0'^T R1' = Exp(-R0^T a) Exp(phi)`` and
    ``R0^T R1' = Exp(R0^T b) Exp(phi)``, so to first order
    ``phi' = phi + Jl^-1(phi) R0^T (b - a)``; and ``Exp(s phi + s dphi) = Exp(s phi)
    Exp(s Jr(s phi) dphi)``, so the error of the output is
    ``log(R' R^T) = a + s R(s) Jr(s phi) dphi = a + M (b - a)`` with
    ``M(s) = s R0 Jl(s phi) Jl^-1(phi) R0^T`` (``Exp(x) Jr(x) = Jl(x)``). The rotation error is
    ``(I - M) a + M b`` and the position error ``(1 - s) da + s db``, so with independent
    samples ``C(s) = J0 C0 J0^T + J1 C1 J1^T`` with ``J0 = diag((1 - s) I, I - M)`` and
    ``J1 = diag(s I, M)``. ``M(0) = 0`` and ``M(1) = I``: at a sample's stamp the result is that
    sample's covariance (returned as given there, not recomputed).
"""

from __future__ import annotations

import numpy as np

from pose_interp.core import so3

#: Shape of one pose covariance.
COV_SHAPE = (6, 6)


def nan_covariances(m: int) -> np.ndarray:
    """``m`` all-NaN covariances ``(m, 6, 6)``: no covariance."""
    return np.full((m, 6, 6), np.nan)


def has_covariance(cov: np.ndarray) -> np.ndarray:
    """Mask ``(N,)`` of the covariances ``(N, 6, 6)`` that are not all-NaN ("none")."""
    c = np.asarray(cov, dtype=np.float64).reshape(-1, 36)
    return ~np.all(np.isnan(c), axis=1)


def slerp_rotation_jacobian(q0_xyzw: np.ndarray, q1_xyzw: np.ndarray,
                            s: np.ndarray) -> np.ndarray:
    """
    ``M(s) = s R0 Jl(s phi) Jl^-1(phi) R0^T``: the slerp's Jacobian in ``R1``'s left error.

    ``(I - M)`` is the Jacobian in ``R0``'s (module notes). Shapes ``(M, 4)``, ``(M, 4)``,
    ``(M,)`` give ``(M, 3, 3)``.
    """
    q0 = np.asarray(q0_xyzw, dtype=np.float64).reshape(-1, 4)
    q1 = np.asarray(q1_xyzw, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    phi = so3.log(so3.between(q0, q1))
    # Jl(x) = Jr(x)^T and Jl^-1(x) = Jr^-1(x)^T.
    jl_s = np.swapaxes(so3.right_jacobian(s[:, None] * phi), -1, -2)
    jl_inv = np.swapaxes(so3.right_jacobian_inv(phi), -1, -2)
    r0 = so3.matrix_from_xyzw_direct(q0)
    return s[:, None, None] * (r0 @ jl_s @ jl_inv @ np.swapaxes(r0, -1, -2))


def bracket_jacobians(q0_xyzw, q1_xyzw, s) -> tuple[np.ndarray, np.ndarray]:
    """
    ``(J0, J1)``, each ``(M, 6, 6)``: lerp + slerp's Jacobians in the two samples' errors.

    Position rows ``(1 - s) I`` and ``s I``; rotation rows ``I - M`` and ``M``
    (``slerp_rotation_jacobian``); no cross terms between position and rotation.
    """
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    rot = slerp_rotation_jacobian(q0_xyzw, q1_xyzw, s)
    m = s.shape[0]
    eye3 = np.eye(3)
    j0 = np.zeros((m, 6, 6))
    j1 = np.zeros((m, 6, 6))
    j0[:, :3, :3] = (1.0 - s)[:, None, None] * eye3
    j1[:, :3, :3] = s[:, None, None] * eye3
    j0[:, 3:, 3:] = eye3 - rot
    j1[:, 3:, 3:] = rot
    return j0, j1


def bracket_covariance(q0_xyzw, q1_xyzw, s, cov0, cov1) -> np.ndarray:
    """
    First-order covariance of lerp + slerp at fractions ``s`` of brackets (module notes).

    Parameters
    ----------
    q0_xyzw, q1_xyzw : array_like, shape (M, 4)
        The bracket's two sample rotations, sign-continuous.
    s : array_like, shape (M,)
        Fractions in ``[0, 1]``.
    cov0, cov1 : array_like, shape (M, 6, 6)
        The two samples' covariances (independent), NaN where none.

    Returns
    -------
    numpy.ndarray, shape (M, 6, 6)
        Symmetric; ``cov0`` where ``s == 0``, ``cov1`` where ``s == 1`` (exactly), NaN where a
        sample that matters has none.
    """
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    c0 = np.asarray(cov0, dtype=np.float64).reshape(-1, 6, 6)
    c1 = np.asarray(cov1, dtype=np.float64).reshape(-1, 6, 6)
    j0, j1 = bracket_jacobians(q0_xyzw, q1_xyzw, s)
    out = j0 @ c0 @ np.swapaxes(j0, -1, -2) + j1 @ c1 @ np.swapaxes(j1, -1, -2)
    out = 0.5 * (out + np.swapaxes(out, -1, -2))
    at0, at1 = s == 0.0, s == 1.0
    out[at0] = c0[at0]
    out[at1] = c1[at1]
    return out
