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

import math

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

    Notes
    -----
    ``Jl(x) = I + a(|x|) hat(x) + b(|x|) hat(x)^2`` and ``Jl^-1(x) = I - hat(x) / 2 +
    c(|x|) hat(x)^2`` (``so3._jacobian_coefficients``) are polynomials in ``K = hat(phi)``, and
    ``K^3 = -theta^2 K``, so their product is ``I + u K + v K^2`` with two scalars per stamp;
    and ``R0 hat(phi) R0^T = hat(R0 phi) = hat(psi)`` with ``psi = log(R1 R0^T)``. So
    ``M = s (I + u hat(psi) + v hat(psi)^2)``: no 3x3 products, a few numpy calls per batch.
    """
    q0 = np.asarray(q0_xyzw, dtype=np.float64).reshape(-1, 4)
    q1 = np.asarray(q1_xyzw, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    psi = so3.log(so3.compose(q1, so3.inverse(q0)))
    theta = np.sqrt(np.einsum('ij,ij->i', psi, psi))
    a, b, _ = so3._jacobian_coefficients(s * theta)
    _, _, c = so3._jacobian_coefficients(theta)
    alpha, beta, gamma, delta = a * s, b * s * s, -0.5, c
    t2 = theta * theta
    u = alpha + gamma - t2 * (alpha * delta + beta * gamma)
    v = beta + delta + alpha * gamma - t2 * beta * delta
    k = np.zeros((psi.shape[0], 3, 3))
    x, y, z = psi[:, 0], psi[:, 1], psi[:, 2]
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -z, y, -x
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = z, -y, x
    out = u[:, None, None] * k + v[:, None, None] * (k @ k)
    out[:, 0, 0] += 1.0
    out[:, 1, 1] += 1.0
    out[:, 2, 2] += 1.0
    return s[:, None, None] * out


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


def _coefficients_one(theta: float) -> tuple[float, float, float]:
    """``so3._jacobian_coefficients`` for one angle, in plain Python."""
    t2 = theta * theta
    if theta < so3.JACOBIAN_SERIES_BELOW_RAD:
        return 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0, 1.0 / 12.0 + t2 / 720.0
    sin, cos = math.sin(theta), math.cos(theta)
    c = 1.0 / t2 - (1.0 + cos) / (2.0 * theta * sin) if sin != 0.0 else 1.0 / t2
    return (1.0 - cos) / t2, (theta - sin) / (t2 * theta), c


def _block(a: float, m, c, out) -> None:
    """Add ``J C J^T`` for ``J = diag(a I3, M)`` to ``out`` (36 floats, row-major, from 36)."""
    a2 = a * a
    for i in (0, 1, 2, 6, 7, 8, 12, 13, 14):
        out[i] += a2 * c[i]
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    for i in range(3):
        # position-rotation block: a C_pr M^T
        r0, r1, r2 = c[6 * i + 3:6 * i + 6]
        v0 = a * (r0 * m00 + r1 * m01 + r2 * m02)
        v1 = a * (r0 * m10 + r1 * m11 + r2 * m12)
        v2 = a * (r0 * m20 + r1 * m21 + r2 * m22)
        out[6 * i + 3] += v0
        out[6 * i + 4] += v1
        out[6 * i + 5] += v2
        out[18 + i] += v0
        out[24 + i] += v1
        out[30 + i] += v2
    # rotation block: M C_rr M^T, through T = M C_rr
    c33, c34, c35 = c[21:24]
    c43, c44, c45 = c[27:30]
    c53, c54, c55 = c[33:36]
    for i, (x0, x1, x2) in enumerate(m):
        t0 = x0 * c33 + x1 * c43 + x2 * c53
        t1 = x0 * c34 + x1 * c44 + x2 * c54
        t2 = x0 * c35 + x1 * c45 + x2 * c55
        row = 21 + 6 * i
        out[row] += t0 * m00 + t1 * m01 + t2 * m02
        out[row + 1] += t0 * m10 + t1 * m11 + t2 * m12
        out[row + 2] += t0 * m20 + t1 * m21 + t2 * m22


def bracket_covariance_one(q0_xyzw, q1_xyzw, s: float, cov0, cov1) -> np.ndarray:
    """
    ``bracket_covariance`` at one fraction, in plain Python: ``(6, 6)``.

    ``q0_xyzw``, ``q1_xyzw``: 4 floats; ``cov0``, ``cov1``: 36 floats (row-major) or 6x6
    arrays. For a one-stamp query numpy's per-call overheads cost several times the arithmetic.
    """
    if s == 0.0 or s == 1.0:
        return np.array(cov0 if s == 0.0 else cov1, dtype=np.float64).reshape(6, 6).copy()
    c0 = cov0.ravel().tolist() if isinstance(cov0, np.ndarray) else list(cov0)
    c1 = cov1.ravel().tolist() if isinstance(cov1, np.ndarray) else list(cov1)
    x0, y0, z0, w0 = q0_xyzw
    x, y, z, w = so3.compose_tuple(q1_xyzw, (-x0, -y0, -z0, w0))
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    sn = math.sqrt(x * x + y * y + z * z)
    theta = 2.0 * math.atan2(sn, w)
    # angle / sin(angle / 2) with so3.log's series near zero
    k = 2.0 / w * (1.0 + sn * sn / (3.0 * w * w)) if sn < 0.5 * so3.SMALL_ANGLE_RAD else (
        theta / sn)
    px, py, pz = x * k, y * k, z * k
    a, b, _ = _coefficients_one(s * theta)
    _, _, c = _coefficients_one(theta)
    alpha, beta, gamma, delta = a * s, b * s * s, -0.5, c
    t2 = theta * theta
    u = alpha + gamma - t2 * (alpha * delta + beta * gamma)
    v = beta + delta + alpha * gamma - t2 * beta * delta
    # M = s (I + u K + v K^2), K^2 = psi psi^T - theta^2 I
    diag = 1.0 - v * t2
    m1 = ((s * (diag + v * px * px), s * (-u * pz + v * px * py), s * (u * py + v * px * pz)),
          (s * (u * pz + v * py * px), s * (diag + v * py * py), s * (-u * px + v * py * pz)),
          (s * (-u * py + v * pz * px), s * (u * px + v * pz * py), s * (diag + v * pz * pz)))
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = m1
    m0 = ((1.0 - a00, -a01, -a02), (-a10, 1.0 - a11, -a12), (-a20, -a21, 1.0 - a22))
    flat = [0.0] * 36
    _block(1.0 - s, m0, c0, flat)
    _block(s, m1, c1, flat)
    out = np.array(flat).reshape(6, 6)
    return 0.5 * (out + out.T)
