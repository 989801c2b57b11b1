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

Through a method's own weights
    The other methods shape a bracket from a window of samples: ``C(t) = sum_k J_k C_k J_k^T``
    (``window_covariance``, ``split_window_covariance``), with exact position weights, exact
    cumulative-form rotation Jacobians (``cumulative_rotation_jacobians``) or the position
    weights transported between the samples' tangent spaces
    (``transported_rotation_jacobians``); docs/methods.md has the formula per method and its
    Monte Carlo check.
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


# ---------------------------------------------------------------- through a method's own weights
#
# The methods other than ``linear`` shape a bracket from more samples than its two: a window of
# ``K`` samples per stamp. For independent samples the first-order covariance at ``t`` is
# ``C(t) = sum_k J_k C_k J_k^T`` with ``J_k`` the 6x6 Jacobian of the pose at ``t`` in sample
# ``k``'s left error. Split methods (positions a weighted sum ``p(t) = sum_k w_k(t) p_k``) have
# ``J_k = diag(w_k I, W_k)``: the position weights exact, ``W_k`` the rotation's (no cross terms
# between the position of one and the rotation of the other, so the cross blocks follow the
# same rule: ``w_k C_pr,k W_k^T``).


def window_covariance(jac: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """
    ``sum_k J_k C_k J_k^T`` over a window: ``jac`` ``(M, K, 6, 6)``, ``cov`` ``(M, K, 6, 6)``.

    A sample whose Jacobian is all zero does not count (its covariance may be NaN: none); one
    that counts and has none makes the answer NaN. Symmetrised.
    """
    used = np.any(jac != 0.0, axis=(-1, -2))
    c = np.where(used[..., None, None], cov, 0.0)
    out = np.sum(jac @ c @ np.swapaxes(jac, -1, -2), axis=1)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


#: Stamps per batch of the window propagation (bounds the work arrays to a few MB).
CHUNK = 2048


def chunked(m: int, fn) -> np.ndarray:
    """``(m, 6, 6)`` filled by ``fn(slice)`` over batches of ``CHUNK`` stamps."""
    out = np.empty((m, 6, 6))
    for a in range(0, m, CHUNK):
        z = slice(a, min(a + CHUNK, m))
        out[z] = fn(z)
    return out


def split_window_covariance(w: np.ndarray, rot: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """
    ``window_covariance`` for ``J_k = diag(w_k I, W_k)``, by blocks (a third of the work).

    ``w`` ``(M, K)``, ``rot`` ``(M, K, 3, 3)``, ``cov`` ``(M, K, 6, 6)``: positions
    ``sum w_k^2 C_pp,k``, cross ``sum w_k C_pr,k W_k^T``, rotations ``sum W_k C_rr,k W_k^T``.
    """
    used = (w != 0.0) | np.any(rot != 0.0, axis=(-1, -2))
    c = np.where(used[..., None, None], cov, 0.0)
    rot_t = np.swapaxes(rot, -1, -2)
    out = np.empty((w.shape[0], 6, 6))
    out[:, :3, :3] = np.einsum('mk,mkij->mij', w * w, c[:, :, :3, :3])
    pr = np.einsum('mk,mkij->mij', w, c[:, :, :3, 3:] @ rot_t)
    out[:, :3, 3:] = pr
    out[:, 3:, :3] = np.swapaxes(pr, -1, -2)
    out[:, 3:, 3:] = np.sum(rot @ c[:, :, 3:, 3:] @ rot_t, axis=1)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def split_jacobians(w: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """``J_k = diag(w_k I, W_k)`` (M, K, 6, 6) from weights (M, K) and rotation blocks."""
    m, k = w.shape
    jac = np.zeros((m, k, 6, 6))
    for a in range(3):
        jac[:, :, a, a] = w
    jac[:, :, 3:, 3:] = rot
    return jac


def propagate(seg, t_s, sample_cov, per_stamp) -> np.ndarray:
    """
    The frame of a window method's ``Segment.covariance``, shared by the methods.

    NaN without sample covariances; one sample: its covariance everywhere; else
    ``per_stamp(x, cov)`` (float times ``(M,)``, the samples' ``(N, 6, 6)``, contiguous) gives
    the ``(M, 6, 6)``, and an interpolating method returns a sample's covariance as given at its
    stamp. ``seg`` has ``_store`` (``cumulative.SampleStore``) and ``interpolating``.
    """
    x = np.ascontiguousarray(t_s, dtype=np.float64).reshape(-1)
    m = x.shape[0]
    if sample_cov is None:
        return nan_covariances(m)
    cov = np.ascontiguousarray(sample_cov, dtype=np.float64)
    t = seg._store.t
    if t.shape[0] == 1 or m == 0:
        return np.repeat(cov[:1], m, 0)
    out = per_stamp(x, cov)
    if seg.interpolating:
        at_sample_stamps(x, t, cov, out)
    return out


def cumulative_rotation_jacobians(q_c: np.ndarray, incr: np.ndarray, cum: np.ndarray,
                                  valid: np.ndarray) -> np.ndarray:
    """
    Exact first-order Jacobians of the cumulative form on SO(3) in its controls' left errors.

    Parameters
    ----------
    q_c : numpy.ndarray, shape (M, K + 1, 4)
        The active controls ``R_0 .. R_K`` of each stamp (``R_0`` the base).
    incr : numpy.ndarray, shape (M, K, 3)
        ``w_j = log(R_j-1^T R_j)`` (zero where ``valid`` is False).
    cum : numpy.ndarray, shape (M, K)
        Cumulative weights ``c_j`` of ``w_1 .. w_K``.
    valid : numpy.ndarray, shape (M, K)
        Whether control ``j`` exists (a missing one has a zero increment whatever the samples).

    Returns
    -------
    numpy.ndarray, shape (M, K + 1, 3, 3)
        ``W_k`` with ``log(R'(t) R(t)^T) = sum_k W_k e_k`` for ``R_k' = Exp(e_k) R_k``.

    Notes
    -----
    ``R(t) = R_0 A_1 .. A_K``, ``A_j = Exp(c_j w_j)``. In body errors ``R_k' = R_k Exp(f_k)``:
    ``dw_j = Jr^-1(w_j) (f_j - D_j^T f_j-1)`` (``D_j = Exp(w_j)``), ``A_j' = A_j Exp(c_j
    Jr(c_j w_j) dw_j)``, so the output's body error is ``Q_0^T f_0 + sum_j G_j (f_j - D_j^T
    f_j-1)`` with ``Q_j = A_j+1 .. A_K`` and ``G_j = c_j Q_j^T Jr(c_j w_j) Jr^-1(w_j)``. Then
    ``E_0 = Q_0^T - G_1 D_1^T``, ``E_j = G_j - G_j+1 D_j+1^T``, ``E_K = G_K`` and in the parent
    frame ``W_k = R(t) E_k R_k^T``. ``sum_k W_k = I`` (a rotation of every sample rotates the
    curve), which the tests check.
    """
    m, k = cum.shape
    cw = cum[..., None] * incr
    a = so3.matrix_from_xyzw_direct(so3.exp(cw))
    d = so3.matrix_from_xyzw_direct(so3.exp(incr))
    jr = so3.right_jacobian(cw) @ so3.right_jacobian_inv(incr)
    g = np.empty((m, k, 3, 3))
    q = np.broadcast_to(np.eye(3), (m, 3, 3)).copy()
    for j in range(k - 1, -1, -1):
        g[:, j] = (cum[:, j, None, None] * valid[:, j, None, None]) * (
            np.swapaxes(q, -1, -2) @ jr[:, j])
        q = a[:, j] @ q
    dt = np.swapaxes(d, -1, -2)
    e = np.empty((m, k + 1, 3, 3))
    e[:, 0] = np.swapaxes(q, -1, -2) - g[:, 0] @ dt[:, 0]
    e[:, 1:k] = g[:, :k - 1] - g[:, 1:] @ dt[:, 1:]
    e[:, k] = g[:, k - 1]
    r_c = so3.matrix_from_xyzw_direct(q_c)
    r_t = r_c[:, 0] @ q
    return r_t[:, None] @ e @ np.swapaxes(r_c, -1, -2)


def transported_rotation_jacobians(w: np.ndarray, q_samples: np.ndarray, q_curve: np.ndarray,
                                   ref: np.ndarray) -> np.ndarray:
    """
    Rotation Jacobians from a method's position weights, transported between tangent spaces.

    Parameters
    ----------
    w : numpy.ndarray, shape (M, K)
        The position weights of the window's samples (they sum to one).
    q_samples : numpy.ndarray, shape (M, K, 4)
        The window's sample rotations.
    q_curve : numpy.ndarray, shape (M, 4)
        The curve's rotation at each stamp.
    ref : numpy.ndarray, shape (M,)
        The window column of the anchor sample (the bracket's first).

    Returns
    -------
    numpy.ndarray, shape (M, K, 3, 3)

    Notes
    -----
    For a rotation curve that is the SO(3) analogue of the position scheme written at an anchor
    ``R_a``, ``R(t) = Exp(xi(t)) R_a`` with ``xi = sum_k w_k xi_k``, ``xi_k = Log(R_k R_a^T)``:
    ``W_k = w_k Jl(xi) Jl^-1(xi_k)`` for ``k != a`` and ``W_a = I - sum_k!=a W_k`` (a common
    rotation of every sample rotates the curve). ``xi`` is taken from the curve itself. For
    lerp + slerp this is exact (``M(s)`` of the module notes); for the others it is exact at
    first order in the rotation between samples and is measured against a Monte Carlo.
    """
    m, k = w.shape
    rows = np.arange(m)
    q_ref = q_samples[rows, ref]
    xi_k = so3.log(so3.compose(q_samples, so3.inverse(q_ref)[:, None]))
    xi = so3.log(so3.compose(q_curve, so3.inverse(q_ref)))
    jl = so3.right_jacobian(-xi)
    jl_inv_k = so3.right_jacobian_inv(-xi_k)
    out = w[..., None, None] * (jl[:, None] @ jl_inv_k)
    out[rows, ref] = 0.0
    out[rows, ref] = np.eye(3) - np.sum(out, axis=1)
    return out


def at_sample_stamps(x: np.ndarray, t: np.ndarray, sample_cov: np.ndarray,
                     out: np.ndarray) -> np.ndarray:
    """Put each sample's covariance, as given, at the stamps that are its own (interpolating)."""
    j = np.clip(np.searchsorted(t, x), 0, t.shape[0] - 1)
    hit = t[j] == x
    out[hit] = sample_cov[j[hit]]
    return out


# ------------------------------------------------------------------- one stamp, in plain Python
#
# A node answers one pose at a time (``PoseSpline.__call__`` with a scalar stamp goes through
# ``Segment.covariance_one``): for a window of a dozen samples numpy's per-call overheads cost
# ten times the arithmetic, so these are the window functions above for one stamp, in floats.
# 3x3 matrices are row-major 9-tuples; covariances rows of 36 floats. They give the numpy
# functions' values to rounding (``test/test_covariance_methods.py`` holds them to 1e-12).


def _log_one(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """``so3.log`` of one xyzw quaternion given as four floats."""
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 0.5 * so3.SMALL_ANGLE_RAD:
        k = 2.0 / w * (1.0 + s * s / (3.0 * w * w))
    else:
        k = 2.0 * math.atan2(s, w) / s
    return x * k, y * k, z * k


def transported_rotation_jacobians_one(w, q_samples, q_curve, ref: int) -> list:
    """
    ``transported_rotation_jacobians`` at one stamp: ``K`` row-major 9-tuples.

    ``w``: ``K`` floats; ``q_samples``: ``K`` xyzw 4-sequences; ``q_curve``: 4 floats; ``ref``:
    the anchor's index. ``W_k = w_k Jl(xi) Jl^-1(xi_k)`` in closed form (``Jl(x) = I + a K +
    b K^2``, ``Jl^-1(x) = I - K / 2 + c K^2`` with ``K = hat(x)``, ``K^2`` from the vector's
    products), ``W_ref = I - sum_k!=ref W_k``.
    """
    xr, yr, zr, wr = q_samples[ref]

    def rel_log(q):
        # log(q q_ref^-1): so3.compose with the conjugate, in its order of operations
        x1, y1, z1, w1 = q
        return _log_one(w1 * -xr + x1 * wr + y1 * -zr - z1 * -yr,
                        w1 * -yr - x1 * -zr + y1 * wr + z1 * -xr,
                        w1 * -zr + x1 * -yr - y1 * -xr + z1 * wr,
                        w1 * wr - x1 * -xr - y1 * -yr - z1 * -zr)

    x, y, z = rel_log(q_curve)
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    a, b, _ = _coefficients_one(math.sqrt(xx + yy + zz))
    l00, l01, l02 = 1.0 - b * (yy + zz), -a * z + b * xy, a * y + b * xz
    l10, l11, l12 = a * z + b * xy, 1.0 - b * (xx + zz), -a * x + b * yz
    l20, l21, l22 = -a * y + b * xz, a * x + b * yz, 1.0 - b * (xx + yy)
    out = []
    s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
    for k, (wk, q) in enumerate(zip(w, q_samples)):
        if k == ref:
            out.append(None)
            continue
        x, y, z = rel_log(q)
        xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
        _, _, c = _coefficients_one(math.sqrt(xx + yy + zz))
        g00, g01, g02 = 1.0 - c * (yy + zz), 0.5 * z + c * xy, -0.5 * y + c * xz
        g10, g11, g12 = -0.5 * z + c * xy, 1.0 - c * (xx + zz), 0.5 * x + c * yz
        g20, g21, g22 = 0.5 * y + c * xz, -0.5 * x + c * yz, 1.0 - c * (xx + yy)
        m = (wk * (l00 * g00 + l01 * g10 + l02 * g20), wk * (l00 * g01 + l01 * g11 + l02 * g21),
             wk * (l00 * g02 + l01 * g12 + l02 * g22),
             wk * (l10 * g00 + l11 * g10 + l12 * g20), wk * (l10 * g01 + l11 * g11 + l12 * g21),
             wk * (l10 * g02 + l11 * g12 + l12 * g22),
             wk * (l20 * g00 + l21 * g10 + l22 * g20), wk * (l20 * g01 + l21 * g11 + l22 * g21),
             wk * (l20 * g02 + l21 * g12 + l22 * g22))
        s00 += m[0]
        s01 += m[1]
        s02 += m[2]
        s10 += m[3]
        s11 += m[4]
        s12 += m[5]
        s20 += m[6]
        s21 += m[7]
        s22 += m[8]
        out.append(m)
    out[ref] = (1.0 - s00, -s01, -s02, -s10, 1.0 - s11, -s12, -s20, -s21, 1.0 - s22)
    return out


def split_window_covariance_one(w, rot, cov) -> np.ndarray:
    """
    ``split_window_covariance`` at one stamp: ``(6, 6)``.

    ``w``: ``K`` floats; ``rot``: ``K`` row-major 9-tuples, or None for a sample left out;
    ``cov``: ``K`` rows of 36 floats. A sample whose weight and Jacobian are all zero does not
    count (its covariance may be NaN); one that counts and has none makes the answer NaN.
    """
    p00 = p01 = p02 = p11 = p12 = p22 = 0.0
    x00 = x01 = x02 = x10 = x11 = x12 = x20 = x21 = x22 = 0.0
    r00 = r01 = r02 = r11 = r12 = r22 = 0.0
    for wk, m, c in zip(w, rot, cov):
        if m is None or (wk == 0.0 and not any(m)):
            continue
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
        w2 = wk * wk
        p00 += w2 * c[0]
        p01 += w2 * c[1]
        p02 += w2 * c[2]
        p11 += w2 * c[7]
        p12 += w2 * c[8]
        p22 += w2 * c[14]
        # cross block w C_pr W^T
        a0, a1, a2 = c[3:6]
        b0, b1, b2 = c[9:12]
        e0, e1, e2 = c[15:18]
        x00 += wk * (a0 * m00 + a1 * m01 + a2 * m02)
        x01 += wk * (a0 * m10 + a1 * m11 + a2 * m12)
        x02 += wk * (a0 * m20 + a1 * m21 + a2 * m22)
        x10 += wk * (b0 * m00 + b1 * m01 + b2 * m02)
        x11 += wk * (b0 * m10 + b1 * m11 + b2 * m12)
        x12 += wk * (b0 * m20 + b1 * m21 + b2 * m22)
        x20 += wk * (e0 * m00 + e1 * m01 + e2 * m02)
        x21 += wk * (e0 * m10 + e1 * m11 + e2 * m12)
        x22 += wk * (e0 * m20 + e1 * m21 + e2 * m22)
        # rotation block W C_rr W^T through T = W C_rr
        c33, c34, c35 = c[21:24]
        c43, c44, c45 = c[27:30]
        c53, c54, c55 = c[33:36]
        t00 = m00 * c33 + m01 * c43 + m02 * c53
        t01 = m00 * c34 + m01 * c44 + m02 * c54
        t02 = m00 * c35 + m01 * c45 + m02 * c55
        t10 = m10 * c33 + m11 * c43 + m12 * c53
        t11 = m10 * c34 + m11 * c44 + m12 * c54
        t12 = m10 * c35 + m11 * c45 + m12 * c55
        t20 = m20 * c33 + m21 * c43 + m22 * c53
        t21 = m20 * c34 + m21 * c44 + m22 * c54
        t22 = m20 * c35 + m21 * c45 + m22 * c55
        r00 += t00 * m00 + t01 * m01 + t02 * m02
        r01 += t00 * m10 + t01 * m11 + t02 * m12
        r02 += t00 * m20 + t01 * m21 + t02 * m22
        r11 += t10 * m10 + t11 * m11 + t12 * m12
        r12 += t10 * m20 + t11 * m21 + t12 * m22
        r22 += t20 * m20 + t21 * m21 + t22 * m22
    return np.array([[p00, p01, p02, x00, x01, x02],
                     [p01, p11, p12, x10, x11, x12],
                     [p02, p12, p22, x20, x21, x22],
                     [x00, x10, x20, r00, r01, r02],
                     [x01, x11, x21, r01, r11, r12],
                     [x02, x12, x22, r02, r12, r22]])


# ------------------------------------------------------------------- composition along a chain
#
# A chain composes poses ``X_a_c = X_a_b X_b_c`` (``p_a_c = p_a_b + R_a_b p_b_c``,
# ``R_a_c = R_a_b R_b_c``). With the left errors of the convention (``p' = p + dp``,
# ``R' = Exp(dth) R``):
#   of the first factor: ``p_a_c' = p_a_c + dp - hat(R_a_b p_b_c) dth`` (to first order) and
#     ``R_a_c' = Exp(dth) R_a_c``, so ``J_a = [[I, -hat(R_a_b p_b_c)], [0, I]]``;
#   of the second: ``p_a_c' = p_a_c + R_a_b dp`` and ``R_a_b Exp(dth) R_b_c =
#     Exp(R_a_b dth) R_a_c``, so ``J_b = diag(R_a_b, R_a_b)``.
# Inverting ``X_b_a = X_a_b^-1`` (``p_b_a = -R^T p``, ``R_b_a = R^T``): ``R^T Exp(-dth) =
# Exp(-R^T dth) R^T`` and ``-R^T Exp(-dth) (p + dp) = p_b_a - R^T dp - R^T hat(p) dth``, so
# ``J = [[-R^T, -R^T hat(p)], [0, -R^T]]``. With independent factors
# ``C_a_c = J_a C_a_b J_a^T + J_b C_b_c J_b^T``: first order, exact for the rotation block when
# the errors are small against 1 rad (``test/test_covariance_chain.py``: a Monte Carlo).


def _hat(v: np.ndarray) -> np.ndarray:
    """``hat(v)`` ``(..., 3, 3)`` of vectors ``(..., 3)``."""
    k = np.zeros(v.shape[:-1] + (3, 3))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -z, y, -x
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = z, -y, x
    return k


def _sandwich(j: np.ndarray, c: np.ndarray) -> np.ndarray:
    return j @ c @ np.swapaxes(j, -1, -2)


def compose_covariance(p_a_b, q_a_b, cov_a_b, p_b_c, cov_b_c) -> np.ndarray:
    """
    First-order covariance ``(M, 6, 6)`` of ``X_a_c = X_a_b X_b_c`` (independent factors).

    Parameters
    ----------
    p_a_b, q_a_b : array_like, shape (M, 3), (M, 4)
        The first factor's pose.
    cov_a_b : array_like, shape (M, 6, 6), or None
        Its covariance; None: exact (no error, contributes nothing).
    p_b_c : array_like, shape (M, 3)
        The second factor's position (its rotation does not enter).
    cov_b_c : array_like, shape (M, 6, 6), or None
        Its covariance; None: exact.

    Returns
    -------
    numpy.ndarray, shape (M, 6, 6)
        Symmetrised; zeros when both are None. NaN where a given covariance is NaN.
    """
    p_a_b = np.asarray(p_a_b, dtype=np.float64).reshape(-1, 3)
    m = p_a_b.shape[0]
    r = so3.matrix_from_xyzw_direct(np.asarray(q_a_b, dtype=np.float64).reshape(m, 4))
    out = np.zeros((m, 6, 6))
    if cov_a_b is not None:
        ja = np.broadcast_to(np.eye(6), (m, 6, 6)).copy()
        ja[:, :3, 3:] = -_hat(np.einsum('mij,mj->mi', r, np.asarray(p_b_c, dtype=np.float64)
                                        .reshape(m, 3)))
        out += _sandwich(ja, np.asarray(cov_a_b, dtype=np.float64).reshape(m, 6, 6))
    if cov_b_c is not None:
        jb = np.zeros((m, 6, 6))
        jb[:, :3, :3] = r
        jb[:, 3:, 3:] = r
        out += _sandwich(jb, np.asarray(cov_b_c, dtype=np.float64).reshape(m, 6, 6))
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def invert_covariance(p_a_b, q_a_b, cov_a_b) -> np.ndarray:
    """First-order covariance ``(M, 6, 6)`` of ``X_b_a = X_a_b^-1`` (module notes)."""
    p = np.asarray(p_a_b, dtype=np.float64).reshape(-1, 3)
    m = p.shape[0]
    rt = np.swapaxes(so3.matrix_from_xyzw_direct(
        np.asarray(q_a_b, dtype=np.float64).reshape(m, 4)), -1, -2)
    j = np.zeros((m, 6, 6))
    j[:, :3, :3] = -rt
    j[:, :3, 3:] = -rt @ _hat(p)
    j[:, 3:, 3:] = -rt
    out = _sandwich(j, np.asarray(cov_a_b, dtype=np.float64).reshape(m, 6, 6))
    return 0.5 * (out + np.swapaxes(out, -1, -2))


#: Up to this many stamps ``chain_covariance`` takes them one by one (scalar paths).
CHAIN_SCALAR_MAX_STAMPS = 8


def chain_covariance(steps, t_ns: np.ndarray) -> np.ndarray:
    """
    First-order covariance ``(M, 6, 6)`` of a chain's pose at int64 stamps ``t_ns`` (M,).

    ``steps``: a chain's steps (``core.frames.ChainStep``: ``edge`` and ``inverted``), in the
    order ``FrameGraph.lookup`` composes them. A link carries a covariance when its edge is
    dynamic and its spline was given covariances (``PoseSpline.has_covariance``); a static edge
    or a spline without any (a TF edge) is exact and adds nothing; a link that carries
    covariances but has none at a stamp (NaN) makes that stamp NaN, as the source itself
    answers. Where no link carries any, or the chain has no pose, NaN.
    """
    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    m = t.shape[0]
    if 0 < m <= CHAIN_SCALAR_MAX_STAMPS:
        # stamp by stamp: the splines' scalar paths and 6x6 products cost less than numpy's
        # batched calls here (the same formulas)
        return np.stack([_chain_covariance_one(steps, int(x)) for x in t.tolist()])
    p = q = cov = None
    carried = False
    for step in steps:
        ps, qs, c = _link(step.edge, t)
        carried = carried or c is not None
        if step.edge.static:
            ps = np.broadcast_to(np.asarray(ps, dtype=np.float64), (m, 3))
            qs = np.broadcast_to(np.asarray(qs, dtype=np.float64), (m, 4))
        if step.inverted:
            if c is not None:
                c = invert_covariance(ps, qs, c)
            qi = so3.inverse(qs)
            ps, qs = -so3.rotate(qi, ps), qi
        if p is None:
            p, q, cov = ps, qs, c
            continue
        cov = (None if cov is None and c is None
               else compose_covariance(p, q, cov, ps, c))
        p, q = p + so3.rotate(q, ps), so3.compose(q, qs)
    if not carried or cov is None:
        return nan_covariances(m)
    out = np.array(cov, dtype=np.float64)
    out[np.isnan(p).any(axis=1) | np.isnan(q).any(axis=1)] = np.nan
    return out


def _link(edge, t):
    """
    One link's pose and covariance at int64 stamps ``t`` (M,) or one int stamp.

    A static edge gives its transform (tuples) and None; a dynamic one its spline's poses (the
    scalar path for an int) and covariances, None when the spline holds none (exact).
    """
    if edge.static:
        return tuple(edge.p_xyz), tuple(edge.q_xyzw), None
    spline = edge.spline
    ps, qs = spline.pose_at(t)[:2] if isinstance(t, int) else spline(t)
    return ps, qs, spline.covariance_at(t) if spline.has_covariance else None


def _matrix_one(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
                     [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
                     [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]])


def _hat_one(v) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _chain_covariance_one(steps, t: int) -> np.ndarray:
    """``chain_covariance`` at one stamp ``(6, 6)``: scalar poses, single 6x6 products."""
    p = q = cov = None
    carried = False
    for step in steps:
        ps, qs, c = _link(step.edge, t)
        carried = carried or c is not None
        if step.inverted:
            qi = (-qs[0], -qs[1], -qs[2], qs[3])
            if c is not None:
                rt = _matrix_one(qs).T
                j = np.zeros((6, 6))
                j[:3, :3] = j[3:, 3:] = -rt
                j[:3, 3:] = -rt @ _hat_one(ps)
                c = j @ c @ j.T
            r = so3.rotate_tuple(qi, ps)
            ps, qs = (-r[0], -r[1], -r[2]), qi
        if p is None:
            p, q, cov = ps, qs, c
            continue
        r_mat = _matrix_one(q)
        if cov is not None:
            ja = np.eye(6)
            ja[:3, 3:] = -_hat_one(r_mat @ np.array(ps))
            cov = ja @ cov @ ja.T
        if c is not None:
            jb = np.zeros((6, 6))
            jb[:3, :3] = jb[3:, 3:] = r_mat
            cov = jb @ c @ jb.T if cov is None else cov + jb @ c @ jb.T
        r = so3.rotate_tuple(q, ps)
        p, q = (p[0] + r[0], p[1] + r[1], p[2] + r[2]), so3.compose_tuple(q, qs)
    if not carried or cov is None or any(v != v for v in p + q):
        return nan_covariances(1)[0]
    return 0.5 * (cov + cov.T)
