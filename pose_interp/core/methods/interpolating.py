"""
The ``spline`` method (the default): interpolating C2 splines on SO(3) and on R^3.

An interpolating cumulative cubic B-spline on SO(3) and an interpolating cubic spline on R^3,
both C2, both through every sample.

Basis
    A cubic B-spline with knots at the sample stamps ``t_0 < ... < t_{N-1}`` (non-uniform, de
    Boor; the end knots repeated four times), so ``N + 2`` control points ``c_0 .. c_{N+1}`` and
    ``N - 1`` intervals. Interval ``i = [t_i, t_{i+1}]`` touches ``c_i .. c_{i+3}``. Written
    cumulatively (Kim, Kim & Shin), with ``Bt_j = sum_{l >= j} B_l`` and differences
    ``d_j = c_j - c_{j-1}`` (``j = 1 .. N+1``), on interval ``i`` with ``u = (t - t_i)/h_i``::

        p(t) = c_i + Bt_{i+1}(u) d_{i+1} + Bt_{i+2}(u) d_{i+2} + Bt_{i+3}(u) d_{i+3}
        R(t) = R_i exp(Bt_{i+1}(u) w_{i+1}) exp(Bt_{i+2}(u) w_{i+2}) exp(Bt_{i+3}(u) w_{i+3})

    where ``w_j = log(R_{j-1}^T R_j)``. The three cumulative basis functions of every interval are
    stored as cubic polynomials in ``u`` (computed by the Cox-de Boor recursion and an exact cubic
    fit), so evaluation and derivatives are Horner steps and the chain rule.

Interpolation (the dual-knot prefilter, made nonlinear on SO(3))
    The unknowns are the differences ``d_1 .. d_{N+1}`` (``c_0 = p_0``, ``R_0 = q_0``). Rows:
    one per interval, the relative condition between its two samples,
    ``p_{i+1} - p_i = (Bt_{i+1}(1) - Bt_{i+1}(0)) d_{i+1} + (Bt_{i+2}(1) - Bt_{i+2}(0)) d_{i+2}
    + Bt_{i+3}(1) d_{i+3}`` and on SO(3)
    ``log(D_i^-1 exp(-a2 w_{i+2}) exp((e1 - a1) w_{i+1}) exp(e2 w_{i+2}) exp(e3 w_{i+3})) = 0``
    (``D_i = q_i^-1 q_{i+1}``, ``a``/``e`` the basis values at ``u = 0``/``1``); plus two end
    rows, not-a-knot (no jump of the third derivative at ``t_1`` and ``t_{N-2}``), applied to the
    ``d_j`` and, for rotations, to the ``w_j`` (linear rows, exact for a curve of constant
    angular acceleration about a fixed axis). Translation is one banded solve; it equals scipy's
    ``CubicSpline(bc_type='not-a-knot')``. Rotation starts from that linear solve on the
    relative rotation vectors (the Jacobian at ``w = 0``) and takes chord steps with the same
    band factorisation (one LAPACK ``gbtrf``, then ``gbtrs`` per step on a residual computed by
    contiguous components); they contract by about the rotation per interval (0.005 at 200 Hz,
    0.05 at 20 Hz), so 3 to 5 steps on high-rate recordings. When a step shrinks by less than
    ``CHORD_MAX_RATIO`` it falls back to Gauss-Newton from the linear start with the exact
    3x3-block Jacobian (right Jacobians of the factors), banded (8 sub- and super-diagonals),
    steps checked and halved; it converges quadratically in 2 to 4 steps.

Evaluation is anchored at the samples: interval ``i`` evaluates
``q_i exp(-a2 w_{i+2}) exp((Bt_{i+1} - a1) w_{i+1}) exp(Bt_{i+2} w_{i+2}) exp(Bt_{i+3} w_{i+3})``
(the same curve, with ``R_i`` replaced by what the conditions make it), so every sample but the
last is hit to rounding (1e-15), whatever the solver's residual, which only appears as a
continuity defect at the knots (and the last sample's miss) of the size of the residual (below
1e-12).

Few samples
    ``N = 2``: the end rows are ``p'' = p''' = 0`` on the one interval: lerp and slerp at
    constant speed. ``N = 3``: ``p''' = 0`` on both intervals (one quadratic through the three
    samples, as scipy's not-a-knot does; on SO(3) the ``w_j`` follow the same rule).

Appends
    A new sample changes the last three intervals' basis and the end row. Its influence on the
    control points decays by about ``2 - sqrt(3) = 0.27`` per control point back, so an append
    re-solves only the last ``APPEND_WINDOW`` (20) differences, with the earlier ones fixed and
    the relative row of the window's oldest interval dropped (the square system of the window).
    Translation is one dense LAPACK solve. Rotation: Jacobian blocks by forward differences,
    the nine probes of the last ``WINDOW_FRESH_ROWS`` rows and the residual in one vectorised
    evaluation, the older rows' blocks kept from earlier appends (their point has moved by less
    than ~1e-4 rad since); band LU; chord steps from a warm start (the previous correction), 2
    steps on 100-200 Hz motion, 3 to 5 at 10 Hz. On ~20 rows numpy's per-call overhead, not
    arithmetic, is the cost, so everything is batched into few calls and the per-interval
    scalar work (basis in closed form, end row, relative rotation) is pure Python. A window
    iteration that leaves its basin (rotations near pi between samples) falls back to the batch
    solve. Measured against a batch build: below 1e-11 on real recordings (5e-11 on random
    0.4 rad steps). With fewer than ``APPEND_WINDOW + 3`` samples an append re-solves
    everything (exactly the batch result).

Derivatives (chain rule of the cumulative form): ``v = dp/dt`` in the parent frame; with
``R = A E_1 E_2 E_3``, ``E_k = exp(b_k(t) w_k)``, body angular velocity
``omega = E_3^T (E_2^T b1' w_1 + b2' w_2) + b3' w_3`` and its derivative, term by term
``alpha_k = E_k^T alpha_{k-1} - (b_k' w_k) x (E_k^T omega_{k-1}) + b_k'' w_k``.
"""

from __future__ import annotations

from bisect import bisect_right
import math

import numpy as np
from scipy.linalg import solve_banded
from scipy.linalg.lapack import dgbtrf, dgbtrs, dgesv

from pose_interp.core import so3
from pose_interp.core.errors import ConfigError, ConvergenceError, NotEnoughDataError
from pose_interp.core.methods.base import Segment

#: Differences re-solved per append (the rest stay fixed); 20 matched batch builds to 5e-12.
APPEND_WINDOW = 20
#: Gauss-Newton stops after a step whose largest component (rad) is below this: the error left
#: after it is of the order of its square.
GN_STEP_TOL_RAD = 1e-10
#: Gauss-Newton steps larger than this (rad) must reduce the largest residual, else are halved
#: (at most GN_MAX_HALVINGS times).
GN_CHECK_STEP_RAD = 0.05
GN_MAX_HALVINGS = 8
#: A fresh-Jacobian step below this (rad) ends the batch solve: the error left is about
#: ``C * step**2`` with C measured at 0.02 to 0.05 on real recordings (10 and 200 Hz), so at
#: most ~1e-13 rad.
GN_QUADRATIC_STOP_RAD = 1e-6
#: Chord iterations stop once the error they leave, estimated from the contraction of the last
#: two steps, is below this (rad). An append's leftover is corrected by the next appends while
#: its differences stay in the window; measured against batch builds: <= 5e-11 (1e-13 gave the
#: same figures at one chord step more on 10 Hz recordings).
GN_CHORD_STOP = 1e-12
#: An append's chord step that shrinks by less than this takes a fresh Jacobian of every row
#: (large rotations per interval, where the chord contracts slowly).
CHORD_REFRESH_RATIO = 0.1
#: An append window step larger than this (rad) means the window iteration left the basin (a
#: rotation difference is an angle below pi): the append re-solves the whole run instead.
WINDOW_DIVERGED_RAD = 2.0 * math.pi
#: Gauss-Newton gives up (ConvergenceError) after this many steps.
GN_MAX_ITERATIONS = 30
#: The batch rotation solve first takes chord steps with the factorisation of the linear
#: system (the Jacobian at w = 0, scalar band); they contract by about the rotation per
#: interval (measured 0.005 at 200 Hz, 0.05 at 20 Hz). A step that does not shrink by this
#: ratio, or more than CHORD_MAX_STEPS of them, hands over to Gauss-Newton from the linear start.
CHORD_MAX_RATIO = 0.2
CHORD_MAX_STEPS = 12
#: Forward-difference step (rad) of the append window's Jacobian: a power of two near
#: sqrt(eps), so ``w + h`` is exact for |w| < 2 and the blocks carry ~1e-8 relative error,
#: which only sets the chord's contraction (the residual itself is exact).
WINDOW_FD_STEP_RAD = 2.0 ** -26
#: Rows of the window whose Jacobian blocks an append recomputes; the older rows reuse the
#: blocks of earlier appends, whose point has since moved by less than ~1e-4 rad (the
#: correction decays by 0.27 per difference back), which only slows the chord a little.
WINDOW_FRESH_ROWS = 3
# The window Jacobian in LAPACK band storage: lower band 9 (the end row reaches back three
# blocks), upper band 5 (a relative row reaches one block ahead).
_WIN_KL, _WIN_KU = 9, 5
#: Evaluate at most this many stamps per vectorised chunk (bounds the gathered tables' memory).
EVAL_CHUNK = 8192
# Rows of the packed per-interval table: t_i, 1/h_i, translation cubic (4 x 3), rotation basis
# (3 x 4), the three differences (3 x 3), the anchored base rotation (4).
_C_T0, _C_IH, _C_PC, _C_RB, _C_DW, _C_QB = 0, 1, 2, 14, 26, 35
_N_COLS = 39
_DIAG = np.arange(3)
_CLEAN = 1 << 62
#: ``trim`` compacts the buffers once this many samples (and half the held ones) are dead.
COMPACT_MIN = 256

# Cubic fit of the cumulative basis from its values at u = 0, 1/3, 2/3, 1.
_U_FIT = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
_VANDER_INV = np.linalg.inv(np.vander(_U_FIT, 4, increasing=True))
_TINY = 1e-300
# Above this many elements the explicit component product beats the einsum call.
_QM_EINSUM_MAX = 4096


def cumulative_basis(t: np.ndarray, i0: int, i1: int) -> np.ndarray:
    """
    Cumulative cubic B-spline basis on intervals ``i0 .. i1-1`` of clamped knots at ``t``.

    Parameters
    ----------
    t : numpy.ndarray, shape (N,)
        Strictly increasing knot stamps (s), ``N >= 2``; the end knots are taken four times.
    i0, i1 : int
        Interval range, ``0 <= i0 < i1 <= N - 1``.

    Returns
    -------
    numpy.ndarray, shape (i1 - i0, 3, 4)
        For interval ``i`` and ``k = 0, 1, 2``, the power coefficients (``u^0 .. u^3``, with
        ``u = (t - t_i)/h_i``) of ``Bt_{i+1+k}``.
    """
    n = t.shape[0]
    idx = np.arange(i0, i1)
    # Local knots k[m-2 .. m+3] (m the span index i + 3 in the clamped vector).
    kn = t[np.clip(idx[:, None] + np.arange(-2, 4)[None, :], 0, n - 1)]
    h = kn[:, 3] - kn[:, 2]
    x = kn[:, 2:3] + h[:, None] * _U_FIT[None, :]
    nb = [np.ones_like(x)]
    left = [None]
    right = [None]
    for j in range(1, 4):
        left.append(x - kn[:, 3 - j, None])
        right.append(kn[:, 2 + j, None] - x)
        saved = np.zeros_like(x)
        new = []
        for r in range(j):
            temp = nb[r] / (right[r + 1] + left[j - r])
            new.append(saved + right[r + 1] * temp)
            saved = left[j - r] * temp
        new.append(saved)
        nb = new
    # nb[0..3] = B_i .. B_{i+3} at the fit points; cumulative sums from the top.
    cum = np.stack([nb[1] + nb[2] + nb[3], nb[2] + nb[3], nb[3]], axis=1)
    return cum @ _VANDER_INV.T


def _basis_one(kn):
    """
    ``cumulative_basis`` of one interval in closed form, pure Python (the append path).

    From its six local knots ``k0 .. k5`` (``k[m-2] .. k[m+3]``, interval ``[k2, k3]``, width
    ``h``); returns a (3, 4) list. With ``x = k2 + h u``, the Cox-de Boor pieces give
    ``B_i = h^2 (1 - u)^3 / ((k3 - k0)(k3 - k1))``, ``B_{i+3} = h^2 u^3 / ((k4 - k2)(k5 - k2))``
    and ``B_{i+2} + B_{i+3} = (x - k1)/(k4 - k1) N_{m-1,2} + (x - k2)^2 / ((k4 - k2) h)``, where
    ``N_{m-1,2} = (x - k1)(k3 - x)/((k3 - k1) h) + (k4 - x)(x - k2)/((k4 - k2) h)``; every
    denominator spans the interval, so clamped (repeated) end knots need no special case.
    """
    k0, k1, k2, k3, k4, k5 = kn
    h = k3 - k2
    d1 = k2 - k1
    a = 1.0 / (k3 - k1)
    r = h / (k4 - k2)
    c = h * h * a / (k3 - k0)
    # N_{m-1,2} = n0 + n1 u + n2 u^2, times (x - k1)/(k4 - k1) = dd (d1 + h u).
    n0 = a * d1
    n1 = a * (h - d1) + 1.0
    n2 = -a * h - r
    dd = 1.0 / (k4 - k1)
    return [[1.0 - c, 3.0 * c, -3.0 * c, c],
            [dd * d1 * n0, dd * (d1 * n1 + h * n0), dd * (d1 * n2 + h * n1) + r, dd * h * n2],
            [0.0, 0.0, 0.0, r * h / (k5 - k2)]]


def _quat_exp(r):
    """
    Exp of rotation vectors ``(..., 3)`` (no validation).

    ``sin(t/2)/t`` has no cancellation for small ``t``; only ``t = 0`` needs care, and there the
    vector part is zero whatever the factor, so a tiny offset in the denominator is enough.
    """
    theta = np.sqrt(np.einsum('...i,...i->...', r, r))
    out = np.empty(r.shape[:-1] + (4,))
    half = 0.5 * theta
    np.multiply(r, (np.sin(half) / (theta + _TINY))[..., None], out=out[..., :3])
    np.cos(half, out=out[..., 3])
    return out


def _qmul(a, b):
    """Hamilton product of ``(..., 4)`` xyzw arrays (no validation)."""
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def _rot_t(q, v):
    """Rotate ``v`` by the inverse of unit quaternions ``q`` (``R(q)^T v``)."""
    u = -q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


# Structure tensors, so that each product below is one einsum call (the append path runs on
# a window of ~20 rows, where numpy's per-call overhead, not arithmetic, is the cost).
_QT = np.zeros((4, 4, 4))  # (a * b)_i = QT[i, j, k] a_j b_k (xyzw Hamilton product)
for _i, _j, _k, _s in ((0, 3, 0, 1), (0, 0, 3, 1), (0, 1, 2, 1), (0, 2, 1, -1),
                       (1, 3, 1, 1), (1, 0, 2, -1), (1, 1, 3, 1), (1, 2, 0, 1),
                       (2, 3, 2, 1), (2, 0, 1, 1), (2, 1, 0, -1), (2, 2, 3, 1),
                       (3, 3, 3, 1), (3, 0, 0, -1), (3, 1, 1, -1), (3, 2, 2, -1)):
    _QT[_i, _j, _k] = _s
_EPS = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _EPS[_i, _j, _k] = 1.0
    _EPS[_i, _k, _j] = -1.0


def _homogeneous_matrix(q):
    v, w = q[:3], q[3]
    hv = -np.einsum('ijk,k->ij', _EPS, v)
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * w * hv


_MT = np.zeros((3, 3, 4, 4))  # R(q)_ij = MT[i, j, a, b] q_a q_b for unit q
for _a in range(4):
    for _b in range(4):
        ea, eb = np.eye(4)[_a], np.eye(4)[_b]
        if _a == _b:
            _MT[:, :, _a, _a] = _homogeneous_matrix(ea)
        else:
            _MT[:, :, _a, _b] = 0.5 * (_homogeneous_matrix(ea + eb) - _homogeneous_matrix(ea)
                                       - _homogeneous_matrix(eb))


_MT16 = _MT.reshape(9, 16).T.copy()


def _right_jacobian_fast(rv, f):
    """
    Right Jacobian of rotation vectors ``(..., 3)`` in few numpy calls, for Newton steps.

    ``Jr = (1 - b t^2) I - a hat(rv) + b rv rv^T`` with ``a = (1 - cos t)/t^2``, computed as
    ``2 sin^2(t/2)/t^2`` (no cancellation), and ``b = (t - sin t)/t^3``, which loses relative
    precision below ~1e-5 rad where it multiplies ``t^2`` and so cannot move the result by more
    than rounding. ``f``, the quaternions ``exp(rv)`` (already computed by the caller), supplies
    ``sin(t/2)`` and ``cos(t/2)``.
    """
    th2 = np.einsum('...i,...i->...', rv, rv)
    th = np.sqrt(th2)
    # |vector part| / t = sin(t/2)/t; sin t = 2 sin(t/2) cos(t/2).
    sh = np.sqrt(np.einsum('...i,...i->...', f[..., :3], f[..., :3])) / (th + _TINY)
    a = 2.0 * sh * sh
    b = (th - 2.0 * sh * th * f[..., 3]) / (th2 * th + _TINY)
    out = (b[..., None, None] * rv[..., :, None]) * rv[..., None, :]
    out += np.einsum('ijk,...k->...ij', _EPS, a[..., None] * rv)   # -a hat(rv)
    diag = 1.0 - b * th2
    out[..., _DIAG, _DIAG] += diag[..., None]
    return out


def _qm(a, b):
    """Hamilton product: one einsum call for small arrays, component arithmetic for large."""
    if a.size > _QM_EINSUM_MAX or b.size > _QM_EINSUM_MAX:
        return _qmul(a, b)
    return np.einsum('ijk,...j,...k->...i', _QT, a, b)


def _relative_rows(c, w, d_inv):
    """
    Vector-part residuals and Jacobian blocks of the SO(3) relative rows.

    Parameters
    ----------
    c : (R, 4) factor coefficients ``(-a2, e1 - a1, e2, e3)``
    w : (R, 4, 3) the differences they multiply ``(w_{i+2}, w_{i+1}, w_{i+2}, w_{i+3})``
    d_inv : (R, 4) ``q_{i+1}^-1 q_i``

    Returns
    -------
    err : (R, 3)
        Twice the vector part of ``D^-1 F1 F2 F3 F4`` (sign of w made positive): the zeros of
        its ``log``, no trigonometry, ``log`` to second order.
    blocks : (R, 3, 3, 3)
        d err / d (w_{i+1}, w_{i+2}, w_{i+3}).
    """
    rv = c[:, :, None] * w
    f = _quat_exp(rv)
    s3 = f[:, 3]
    s2 = _qm(f[:, 2], s3)
    s1 = _qm(f[:, 1], s2)
    qe = _qm(d_inv, _qm(f[:, 0], s1))
    sign = np.where(qe[:, 3:4] < 0.0, -2.0, 2.0)
    err = qe[:, :3] * sign
    jr = _right_jacobian_fast(rv, f) * c[:, :, None, None]                 # (R, 4, 3, 3)
    ss = np.stack([s1, s2, s3], axis=1)                                  # (R, 3, 4)
    m = ((ss[..., :, None] * ss[..., None, :]).reshape(-1, 3, 16) @ _MT16).reshape(-1, 3, 3, 3)
    x = np.swapaxes(m, -1, -2) @ jr[:, :3]                               # R(S_k)^T Jr_k
    jb = np.stack([x[:, 1], x[:, 0] + x[:, 2], jr[:, 3]], axis=1)
    # d(2 v)/d zeta of Q exp(zeta) is w I + hat(v) (times the sign used above).
    left = -np.einsum('ijk,rk->rij', _EPS, qe[:, :3])
    left[:, 0, 0] += qe[:, 3]
    left[:, 1, 1] += qe[:, 3]
    left[:, 2, 2] += qe[:, 3]
    left *= 0.5 * sign[:, :, None]
    blocks = left[:, None] @ jb
    return err, blocks


# Left-multiplication matrices: L(q) p = q p, with L(q) flattened (i, k) = _QT_LEFT.T q.
_QT_LEFT = np.ascontiguousarray(_QT.transpose(1, 0, 2).reshape(4, 16))


def _left_matrices(q):
    """``L(q)`` (..., 4, 4) of xyzw quaternions (..., 4), so that ``q p = L(q) @ p``."""
    return (q @ _QT_LEFT).reshape(q.shape[:-1] + (4, 4))


def _vector_rows(c, w, d_left):
    """
    Vector-part residuals of the SO(3) relative rows (the append window).

    ``c`` (R, 4) and ``w`` (R, 4, 3) as in ``_relative_rows``, ``d_left`` (R, 4, 4) the left
    matrices of ``D^-1 = q_{i+1}^-1 q_i``; returns ``2 sign(w) vec(D^-1 F1 F2 F3 F4)``, shape
    (R, 3). The products are batched 4x4 matrix-vector steps (fewer, cheaper numpy calls than
    component or einsum products on ~20 to 70 rows).
    """
    f = _quat_exp(c[:, :, None] * w)
    lf = _left_matrices(f[:, :3])
    v = lf[:, 2] @ f[:, 3, :, None]
    v = lf[:, 0] @ (lf[:, 1] @ v)
    qe = (d_left @ v)[:, :, 0]
    return qe[:, :3] * np.copysign(2.0, qe[:, 3:])


def _log_py(x, y, z, w):
    """``so3.log`` of one unit quaternion, in pure Python floats (the append path)."""
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 0.5 * so3.SMALL_ANGLE_RAD:
        scale = 2.0 / w * (1.0 + s * s / (3.0 * w * w))
    else:
        scale = 2.0 * math.atan2(s, w) / s
    return x * scale, y * scale, z * scale


class _Rows:
    """
    The rows of one (batch or window) system: relative rows of intervals ``rel`` and end rows.

    ``cols`` (R, 4) absolute difference indices (0-based: column ``j - 1`` is ``d_j``), ``coef``
    (R, 4) linear coefficients; relative rows use slots 0..2 (slot 3 repeats slot 2 with a zero
    coefficient). ``kind`` is True for relative rows. Rows are ordered for a narrow band.
    """

    def __init__(self, seg, rel_lo, rel_hi, end_rows, free_lo, free_hi):
        rel = np.arange(rel_lo, rel_hi)
        nrel = rel.shape[0]
        rel_cols = np.stack([rel, rel + 1, rel + 2, rel + 2], axis=1)
        rel_coef = np.zeros((nrel, 4))
        rel_coef[:, :3] = seg._lin[rel_lo:rel_hi]
        cols = [rel_cols]
        coef = [rel_coef]
        for c, k in end_rows:
            cols.append(np.asarray(c)[None, :])
            coef.append(np.asarray(k)[None, :])
        cols = np.concatenate(cols)
        coef = np.concatenate(coef)
        kind = np.zeros(cols.shape[0], dtype=bool)
        kind[:nrel] = True
        # Order rows by the centre of their free columns: block band of width 2 on each side.
        lo = np.maximum(cols[:, 0], free_lo)
        hi = np.minimum(cols[:, 3], free_hi - 1)
        order = np.argsort(lo + hi, kind='stable')
        self.cols = cols[order]
        self.coef = coef[order]
        self.kind = kind[order]
        self.interval = np.where(self.kind, self.cols[:, 0], -1)
        self.free_lo = free_lo
        self.free_hi = free_hi
        nfree = free_hi - free_lo
        if self.cols.shape[0] != nfree:
            raise AssertionError(f'{self.cols.shape[0]} rows for {nfree} unknowns')
        r = np.arange(self.cols.shape[0])
        self.free = (self.cols >= free_lo) & (self.cols < free_hi)
        # Slot 3 of relative rows (and of the short end rows of N = 2, 3) is padding.
        self.free[:, 3] &= self.cols[:, 3] != self.cols[:, 2]
        local = self.cols - free_lo
        off_lo = np.where(self.free, r[:, None] - local, -10**9).max()
        off_hi = np.where(self.free, local - r[:, None], -10**9).max()
        self.lower = max(int(off_lo), 0)
        self.upper = max(int(off_hi), 0)
        self.local = local
        self.rows = r


def _banded(rows: _Rows, blocks: np.ndarray, bs: int) -> tuple[np.ndarray, int, int]:
    """
    Banded storage of a block system, free columns only.

    Row r has blocks ``blocks[r, k]`` (bs x bs) at columns ``rows.cols[r, k]``. The scatter
    indices are cached on ``rows``.
    """
    lower = bs * rows.lower + bs - 1
    upper = bs * rows.upper + bs - 1
    n = rows.cols.shape[0] * bs
    cache = rows.__dict__.setdefault('_flat', {})
    if bs not in cache:
        ii = np.arange(bs)
        r = rows.rows[:, None, None, None]
        c = rows.local[:, :, None, None]
        gi = bs * r + ii[None, None, :, None]
        gj = bs * c + ii[None, None, None, :]
        gi, gj = np.broadcast_arrays(gi, gj)
        mask = np.broadcast_to(rows.free[:, :, None, None], gi.shape)
        cache[bs] = (((upper + gi - gj) * n + gj)[mask], np.flatnonzero(mask), mask.shape)
    flat, take, shape = cache[bs]
    ab = np.zeros((lower + upper + 1, n))
    ab.flat[flat] = np.broadcast_to(blocks, shape).reshape(-1)[take]
    return ab, lower, upper


class InterpolatingSplineSegment(Segment):
    """
    Interpolating C2 cumulative cubic B-spline (SO(3)) plus not-a-knot cubic spline (R^3).

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing float seconds, ``N >= 2``.
    p_xyz : numpy.ndarray, shape (N, 3)
    q_xyzw : numpy.ndarray, shape (N, 4)
        Unit, sign-continuous quaternions ``q_parent_child``.
    **options
        ``append_window`` (int >= 8, default ``APPEND_WINDOW``).
    """

    name = 'spline'
    interpolating = True

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        window = options.pop('append_window', APPEND_WINDOW)
        if options:
            raise ConfigError(f'method spline takes only append_window, got {sorted(options)}')
        if not isinstance(window, (int, np.integer)) or window < 8:
            raise ConfigError(f'append_window must be an int >= 8, got {window!r}')
        self._window = int(window)
        t = np.asarray(t_s, dtype=np.float64)
        n = t.shape[0]
        if n < 2:
            raise NotEnoughDataError(f'method spline needs at least 2 samples, got {n}')
        cap = max(64, 2 * n)
        self._cap = cap
        self._n = n
        self._lo = 0  # first interval still served (trim)
        self._t = np.zeros(cap)
        self._p = np.zeros((cap, 3))
        self._q = np.zeros((cap, 4))
        self._t[:n] = t
        self._p[:n] = p_xyz
        self._q[:n] = q_xyzw
        self._tl = t.tolist()
        self._basis = np.zeros((cap, 3, 4))  # per interval
        self._a = np.zeros((cap, 3))         # basis at u = 0
        self._e = np.zeros((cap, 3))         # basis at u = 1
        self._dp = np.zeros((cap + 1, 3))    # translation differences d_1 .. d_{N+1}
        self._dr = np.zeros((cap + 1, 3))    # rotation differences w_1 .. w_{N+1}
        self._qb = np.zeros((cap, 4))        # anchored base rotation per interval
        self._rb = np.zeros((cap, 3, 4))     # rotation basis with Bt_{i+1}(0) removed
        self._pc = np.zeros((cap, 4, 3))     # translation polynomial per interval (in u)
        self._dinv = np.zeros((cap, 4))      # q_{i+1}^-1 q_i per interval
        # Jacobian blocks of the relative rows from the latest appends (intervals
        # _jb_lo .. _jb_hi-1), reused by the next append's window.
        self._jb = np.zeros((cap, 3, 3, 3))
        self._jb_lo = self._jb_hi = -1
        self._dinv[:n - 1] = _qmul(so3.inverse(self._q[1:n]), self._q[:n - 1])
        # Per interval, for the append window: the relative rows' factor coefficients
        # (-a2, e1 - a1, e2, e3), their linear coefficients (e1 - a1, e2 - a2, e3), and the
        # left matrix of q_{i+1}^-1 q_i.
        self._c4 = np.zeros((cap, 4))
        self._lin = np.zeros((cap, 3))
        self._dleft = np.zeros((cap, 4, 4))
        self._dleft[:n - 1] = _left_matrices(self._dinv[:n - 1])
        self._cols = np.zeros((_N_COLS, cap))  # packed per-interval evaluation table, by column
        # Intervals from this index on have stale packed tables (appends defer the refresh to
        # the next vectorised evaluation; the scalar path computes its one interval itself).
        self._dirty = _CLEAN
        self._set_basis(0, n - 1)
        self._solve_all()
        self._tables(0, n - 1)

    # ------------------------------------------------------------------ storage

    def _grow(self):
        cap = 2 * self._cap
        for name in ('_t', '_p', '_q', '_basis', '_a', '_e', '_qb', '_rb', '_pc', '_dinv',
                     '_jb', '_c4', '_lin', '_dleft'):
            old = getattr(self, name)
            new = np.zeros((cap,) + old.shape[1:])
            new[:old.shape[0]] = old
            setattr(self, name, new)
        for name in ('_dp', '_dr'):
            old = getattr(self, name)
            new = np.zeros((cap + 1, 3))
            new[:old.shape[0]] = old
            setattr(self, name, new)
        cols = np.zeros((_N_COLS, cap))
        cols[:, :self._cols.shape[1]] = self._cols
        self._cols = cols
        self._cap = cap

    def _set_basis(self, i0, i1):
        if i1 <= i0:
            return
        b = cumulative_basis(self._t[:self._n], i0, i1)
        self._basis[i0:i1] = b
        a = self._a[i0:i1] = b[:, :, 0]
        e = self._e[i0:i1] = b.sum(axis=2)
        self._lin[i0:i1] = e - a
        self._lin[i0:i1, 2] = e[:, 2]
        self._c4[i0:i1, 0] = -a[:, 1]
        self._c4[i0:i1, 1] = e[:, 0] - a[:, 0]
        self._c4[i0:i1, 2:] = e[:, 1:]

    def _third(self, i):
        """Third derivatives (per unit time cubed) of interval i's basis, shape (3,)."""
        h = self._t[i + 1] - self._t[i]
        return 6.0 * self._basis[i, :, 3] / h ** 3

    def _end_rows(self, n, start: bool, end: bool):
        """End rows (columns, coefficients) for N = n samples."""
        rows = []
        if n == 2:
            b = self._basis[0]
            rows.append((np.array([0, 1, 2, 2]), np.array([b[0, 2], b[1, 2], b[2, 2], 0.0])))
            rows.append((np.array([0, 1, 2, 2]), np.array([b[0, 3], b[1, 3], b[2, 3], 0.0])))
            return rows
        if n == 3:
            for i in (0, 1):
                b = self._basis[i]
                rows.append((np.array([i, i + 1, i + 2, i + 2]),
                             np.array([b[0, 3], b[1, 3], b[2, 3], 0.0])))
            return rows
        knots = ([1] if start else []) + ([n - 2] if end else [])
        for k in knots:
            left = self._third(k - 1)
            right = self._third(k)
            hm = 0.5 * (self._t[k + 1] - self._t[k - 1])
            scale = hm ** 3 / 6.0
            coef = np.array([-left[0], right[0] - left[1], right[1] - left[2], right[2]]) * scale
            rows.append((np.arange(k - 1, k + 3), coef))
        return rows

    # ------------------------------------------------------------------ solves

    def _solve_all(self):
        n = self._n
        rows = _Rows(self, 0, n - 1, self._end_rows(n, True, True), 0, n + 1)
        self._dp[:n + 1] = 0.0
        self._dr[:n + 1] = 0.0
        self._solve(rows, n)

    def _solve(self, rows: _Rows, n: int):
        """Solve translation (one banded step) and rotation (Gauss-Newton) over ``rows``."""
        f0, f1 = rows.free_lo, rows.free_hi
        # Translation, and the rotation's starting point: the same linear system (the
        # Jacobian at w = 0), right-hand sides p_{i+1} - p_i and log(q_i^-1 q_{i+1}).
        ab, lo, up = _banded(rows, rows.coef[:, :, None, None], 1)
        nr = rows.cols.shape[0]
        rhs = np.zeros((nr, 6))
        i = rows.interval[rows.kind]
        rhs[rows.kind, :3] = self._p[i + 1] - self._p[i]
        rhs[rows.kind, 3:] = -so3.log(self._dinv[i])
        abx = np.zeros((2 * lo + up + 1, nr))
        abx[lo:] = ab
        lu, piv, info = dgbtrf(abx, lo, up)
        if info != 0:
            raise ConvergenceError(
                f'spline linear system is singular (LAPACK info {info}, samples {n})')
        sol = dgbtrs(lu, lo, up, rhs, piv)[0]
        self._dp[f0:f1] = sol[:, :3]
        self._dr[f0:f1] = sol[:, 3:]
        # Rotation: chord steps with that factorisation while they contract fast (high-rate
        # samples), else Gauss-Newton from the linear start.
        if self._chord(rows, lu, piv, lo, up):
            return 0
        res, blocks = self._residual_r(rows)
        for it in range(GN_MAX_ITERATIONS):
            ab, lo, up = _banded(rows, blocks, 3)
            step = solve_banded((lo, up), ab, res.reshape(-1), check_finite=False)
            step = step.reshape(-1, 3)
            size = float(np.max(np.abs(step)))
            if not math.isfinite(size):
                break
            if size < GN_QUADRATIC_STOP_RAD:
                # A full Gauss-Newton step this small leaves an error of order its square.
                self._dr[f0:f1] -= step
                return it + 1
            # Large steps are checked (and halved) so the solver cannot jump to another root.
            start = self._dr[f0:f1].copy()
            before = float(np.max(np.abs(res)))
            scale = 1.0
            for _ in range(GN_MAX_HALVINGS + 1):
                self._dr[f0:f1] = start - scale * step
                res, blocks = self._residual_r(rows)
                if size * scale < GN_CHECK_STEP_RAD or float(np.max(np.abs(res))) < before:
                    break
                scale *= 0.5
        raise ConvergenceError(
            f'spline rotation solve did not converge in {GN_MAX_ITERATIONS} Gauss-Newton steps '
            f'(last step {size:.3g} rad, samples {n}, window columns {f0}..{f1 - 1})')

    def _chord(self, rows: _Rows, lu, piv, lo: int, up: int) -> bool:
        """Chord iteration on the rotation rows; True if converged (else ``_dr`` is restored)."""
        f0, f1 = rows.free_lo, rows.free_hi
        start = self._dr[f0:f1].copy()
        last = math.inf
        for _ in range(CHORD_MAX_STEPS):
            step = dgbtrs(lu, lo, up, self._residual_fast(rows), piv)[0]
            size = float(np.max(np.abs(step)))
            if not math.isfinite(size) or size > CHORD_MAX_RATIO * last:
                break
            self._dr[f0:f1] -= step
            # What is left after a step is about size * (size / last).
            if size < GN_STEP_TOL_RAD or (last < math.inf and size * size < GN_CHORD_STOP * last):
                return True
            last = size
        self._dr[f0:f1] = start
        return False

    def _residual_fast(self, rows: _Rows):
        """Vector-part rotation residuals of ``rows`` (no Jacobian), by components."""
        cache = rows.__dict__.get('_fast')
        if cache is None:
            kind = rows.kind
            i = rows.interval[kind]
            if i.shape[0] and i[-1] - i[0] != i.shape[0] - 1:
                raise AssertionError('relative rows are not consecutive intervals')
            cc = np.ascontiguousarray(self._c4[i].T)
            dq = np.ascontiguousarray(self._dinv[i].T)
            end = np.flatnonzero(~kind)
            cache = rows._fast = (np.flatnonzero(kind), int(i[0]) if i.shape[0] else 0,
                                  i.shape[0], cc, dq, end, rows.coef[end], rows.cols[end])
        rel, i0, m, cc, dq, end, end_coef, end_cols = cache
        res = np.empty((rows.cols.shape[0], 3))
        dr = self._dr
        res[end] = np.einsum('rk,rkx->rx', end_coef, dr[end_cols])
        d = np.ascontiguousarray(dr[i0:i0 + m + 2].T)
        x, y, z, w = dq
        for k, off in ((0, 1), (1, 0), (2, 1), (3, 2)):
            r = cc[k] * d[:, off:off + m]
            th = np.sqrt(np.einsum('ij,ij->j', r, r))
            half = 0.5 * th
            bx, by, bz = r * (np.sin(half) / (th + _TINY))
            bw = np.cos(half)
            x, y, z, w = (w * bx + x * bw + y * bz - z * by,
                          w * by - x * bz + y * bw + z * bx,
                          w * bz + x * by - y * bx + z * bw,
                          w * bw - x * bx - y * by - z * bz)
        sign = np.where(w < 0.0, -2.0, 2.0)
        res[rel] = np.stack([x * sign, y * sign, z * sign], axis=1)
        return res

    def _residual_r(self, rows: _Rows):
        kind = rows.kind
        nr = rows.cols.shape[0]
        res = np.zeros((nr, 3))
        blocks = np.zeros((nr, 4, 3, 3))
        # End rows: linear in w.
        end = ~kind
        if np.any(end):
            res[end] = np.einsum('rk,rkx->rx', rows.coef[end], self._dr[rows.cols[end]])
            blocks[end] = rows.coef[end][:, :, None, None] * np.eye(3)
        i = rows.interval[kind]
        c = self._c4[i]
        w = self._dr[np.stack([i + 1, i, i + 1, i + 2], axis=1)]
        err, rel_blocks = _relative_rows(c, w, self._dinv[i])
        res[kind] = err
        blocks[kind, :3] = rel_blocks
        return res, blocks

    # ------------------------------------------------------------------ tables

    def _tables(self, i0, i1):
        """Evaluation tables of intervals ``i0 .. i1-1`` from the current differences."""
        if i1 <= i0:
            return
        i = np.arange(i0, i1)
        b = self._basis[i0:i1]
        # Translation: p_i + sum_k (Bt_k(u) - a_k) d_k, as a cubic in u.
        d = np.stack([self._dp[i], self._dp[i + 1], self._dp[i + 2]], axis=1)  # (M, 3, 3)
        pc = np.einsum('mkj,mkx->mjx', b, d)
        pc[:, 0] = self._p[i0:i1]
        self._pc[i0:i1] = pc
        rb = b.copy()
        rb[:, 0, 0] = 0.0
        self._rb[i0:i1] = rb
        qb = _qmul(self._q[i0:i1], _quat_exp(-self._a[i0:i1, 1, None] * self._dr[i + 1]))
        self._qb[i0:i1] = qb
        cols = self._cols
        cols[_C_T0, i0:i1] = self._t[i0:i1]
        cols[_C_IH, i0:i1] = 1.0 / (self._t[i0 + 1:i1 + 1] - self._t[i0:i1])
        cols[_C_PC:_C_PC + 12, i0:i1] = pc.reshape(-1, 12).T
        cols[_C_RB:_C_RB + 12, i0:i1] = rb.reshape(-1, 12).T
        cols[_C_DW:_C_DW + 9, i0:i1] = self._dr[i0:i1 + 2].reshape(-1)[
            (3 * np.arange(i1 - i0))[:, None] + np.arange(9)].T
        cols[_C_QB:_C_QB + 4, i0:i1] = qb.T

    # ------------------------------------------------------------------ Segment API

    @property
    def t_s(self) -> np.ndarray:
        return self._t[self._lo:self._n].copy()

    def _interval(self, x):
        t = self._t[self._lo:self._n]
        i = np.searchsorted(t, x, side='right') - 1 + self._lo
        return np.clip(i, self._lo, self._n - 2)

    def _flush(self):
        if self._dirty < self._n - 1:
            self._tables(self._dirty, self._n - 1)
        self._dirty = _CLEAN

    def _state(self, x, order):
        """Pose (and derivatives up to ``order``) at times ``x`` (M,), chunked."""
        self._flush()
        x = np.asarray(x, dtype=np.float64)
        m = x.shape[0]
        p = np.empty((m, 3))
        q = np.empty((m, 4))
        v = np.empty((m, 3)) if order >= 1 else None
        w = np.empty((m, 3)) if order >= 1 else None
        acc = np.empty((m, 3)) if order >= 2 else None
        alp = np.empty((m, 3)) if order >= 2 else None
        for s in range(0, m, EVAL_CHUNK):
            sl = slice(s, min(m, s + EVAL_CHUNK))
            out = self._state_chunk(x[sl], order)
            p[sl], q[sl] = out[0], out[1]
            if order >= 1:
                v[sl], w[sl] = out[2], out[3]
            if order >= 2:
                acc[sl], alp[sl] = out[4], out[5]
        return p, q, v, w, acc, alp

    def _pose_chunk(self, x):
        """Poses only, on the packed column table (contiguous component arrays)."""
        c = np.take(self._cols, self._interval(x), axis=1)
        u = (x - c[_C_T0]) * c[_C_IH]
        pc = c[_C_PC:_C_PC + 12]
        p = np.empty((x.shape[0], 3))
        for k in range(3):
            p[:, k] = ((pc[9 + k] * u + pc[6 + k]) * u + pc[3 + k]) * u + pc[k]
        rb = c[_C_RB:_C_RB + 12]
        dw = c[_C_DW:_C_DW + 9]
        qx, qy, qz, qw = c[_C_QB], c[_C_QB + 1], c[_C_QB + 2], c[_C_QB + 3]
        for k in range(3):
            beta = ((rb[4 * k + 3] * u + rb[4 * k + 2]) * u + rb[4 * k + 1]) * u + rb[4 * k]
            rx = beta * dw[3 * k]
            ry = beta * dw[3 * k + 1]
            rz = beta * dw[3 * k + 2]
            th = np.sqrt(rx * rx + ry * ry + rz * rz)
            half = 0.5 * th
            sc = np.sin(half) / (th + _TINY)
            bw = np.cos(half)
            bx, by, bz = rx * sc, ry * sc, rz * sc
            qx, qy, qz, qw = (qw * bx + qx * bw + qy * bz - qz * by,
                              qw * by - qx * bz + qy * bw + qz * bx,
                              qw * bz + qx * by - qy * bx + qz * bw,
                              qw * bw - qx * bx - qy * by - qz * bz)
        return p, np.stack([qx, qy, qz, qw], axis=1)

    def _state_chunk(self, x, order):
        i = self._interval(x)
        t0 = self._t[i]
        h = self._t[i + 1] - t0
        u = (x - t0) / h
        pc = self._pc[i]
        rb = self._rb[i]
        dw = np.stack([self._dr[i], self._dr[i + 1], self._dr[i + 2]], axis=1)  # (M, 3, 3)
        up = np.stack([np.ones_like(u), u, u * u, u * u * u], axis=1)          # (M, 4)
        p = np.einsum('mj,mjx->mx', up, pc)
        beta = np.einsum('mkj,mj->mk', rb, up)                                   # (M, 3)
        f = _quat_exp(beta[:, :, None] * dw)                                     # (M, 3, 4)
        q = _qmul(_qmul(_qmul(self._qb[i], f[:, 0]), f[:, 1]), f[:, 2])
        out = [p, q]
        if order >= 1:
            ih = 1.0 / h
            du = np.stack([np.zeros_like(u), np.ones_like(u), 2.0 * u, 3.0 * u * u], axis=1)
            v = np.einsum('mj,mjx->mx', du, pc) * ih[:, None]
            bd = np.einsum('mkj,mj->mk', rb, du) * ih[:, None]                   # b'
            g = bd[:, :, None] * dw                                              # b' w
            om1 = g[:, 0]
            om2 = _rot_t(f[:, 1], om1) + g[:, 1]
            om3 = _rot_t(f[:, 2], om2) + g[:, 2]
            out += [v, om3]
            if order >= 2:
                dd = np.stack([np.zeros_like(u), np.zeros_like(u), 2.0 * np.ones_like(u),
                               6.0 * u], axis=1)
                ih2 = (ih * ih)[:, None]
                a = np.einsum('mj,mjx->mx', dd, pc) * ih2
                bdd = np.einsum('mkj,mj->mk', rb, dd) * ih2
                gg = bdd[:, :, None] * dw
                al1 = gg[:, 0]
                r1 = _rot_t(f[:, 1], om1)
                al2 = _rot_t(f[:, 1], al1) - np.cross(g[:, 1], r1) + gg[:, 1]
                r2 = _rot_t(f[:, 2], om2)
                al3 = _rot_t(f[:, 2], al2) - np.cross(g[:, 2], r2) + gg[:, 2]
                out += [a, al3]
        return out

    def evaluate(self, t_s):
        self._flush()
        x = np.asarray(t_s, dtype=np.float64)
        m = x.shape[0]
        if m <= EVAL_CHUNK:
            return self._pose_chunk(x)
        p = np.empty((m, 3))
        q = np.empty((m, 4))
        for s in range(0, m, EVAL_CHUNK):
            sl = slice(s, min(m, s + EVAL_CHUNK))
            p[sl], q[sl] = self._pose_chunk(x[sl])
        return p, q

    def velocity(self, t_s):
        _, _, v, w, _, _ = self._state(t_s, 1)
        return v, w

    def acceleration(self, t_s):
        *_, a, al = self._state(t_s, 2)
        return a, al

    def evaluate_one(self, t_s: float):
        """Scalar fast path: ``(p (3-tuple), q (4-tuple))`` in pure Python."""
        tl = self._tl
        i = bisect_right(tl, t_s) - 1
        if i < self._lo:
            i = self._lo
        elif i > self._n - 2:
            i = self._n - 2
        (t0, ih, p0x, p0y, p0z, p1x, p1y, p1z, p2x, p2y, p2z, p3x, p3y, p3z,
         a0, a1, a2, a3, b0, b1, b2, b3, c0, c1, c2, c3,
         w1x, w1y, w1z, w2x, w2y, w2z, w3x, w3y, w3z, x, y, z, w) = (
            self._cols[:, i].tolist() if i < self._dirty else self._table_row(i))
        u = (t_s - t0) * ih
        p = (((p3x * u + p2x) * u + p1x) * u + p0x, ((p3y * u + p2y) * u + p1y) * u + p0y,
             ((p3z * u + p2z) * u + p1z) * u + p0z)
        for beta, wx, wy, wz in ((((a3 * u + a2) * u + a1) * u + a0, w1x, w1y, w1z),
                                 (((b3 * u + b2) * u + b1) * u + b0, w2x, w2y, w2z),
                                 (((c3 * u + c2) * u + c1) * u + c0, w3x, w3y, w3z)):
            rx, ry, rz = beta * wx, beta * wy, beta * wz
            th = math.sqrt(rx * rx + ry * ry + rz * rz)
            s = math.sin(0.5 * th) / th if th > 0.0 else 0.5
            bx, by, bz, bw = rx * s, ry * s, rz * s, math.cos(0.5 * th)
            x, y, z, w = (w * bx + x * bw + y * bz - z * by,
                          w * by - x * bz + y * bw + z * bx,
                          w * bz + x * by - y * bx + z * bw,
                          w * bw - x * bx - y * by - z * bz)
        return p, (x, y, z, w)

    def _table_row(self, i):
        """The packed table column of interval i, computed in pure Python (see ``_tables``)."""
        (b0, b1, b2) = self._basis[i].tolist()
        d0, d1, d2 = self._dp[i:i + 3].tolist()
        w0, w1, w2 = self._dr[i:i + 3].tolist()
        row = [self._tl[i], 1.0 / (self._tl[i + 1] - self._tl[i])]
        row += self._p[i].tolist()
        for j in (1, 2, 3):
            row += [b0[j] * d0[c] + b1[j] * d1[c] + b2[j] * d2[c] for c in range(3)]
        row += [0.0, b0[1], b0[2], b0[3]] + b1 + b2 + w0 + w1 + w2
        # Base rotation q_i exp(-a2 w_{i+2}).
        a2 = b1[0]
        rx, ry, rz = -a2 * w1[0], -a2 * w1[1], -a2 * w1[2]
        th = math.sqrt(rx * rx + ry * ry + rz * rz)
        sc = math.sin(0.5 * th) / th if th > 0.0 else 0.5
        bx, by, bz, bw = rx * sc, ry * sc, rz * sc, math.cos(0.5 * th)
        x, y, z, w = self._q[i].tolist()
        row += [w * bx + x * bw + y * bz - z * by, w * by - x * bz + y * bw + z * bx,
                w * bz + x * by - y * bx + z * bw, w * bw - x * bx - y * by - z * bz]
        return row

    def append(self, t_s, p_xyz, q_xyzw):
        n = self._n
        if n + 1 > self._cap:
            self._grow()
        self._t[n] = t_s
        self._p[n] = p_xyz
        self._q[n] = q_xyzw
        self._tl.append(float(t_s))
        # q_n^-1 q_{n-1}, and the log of its inverse, in pure Python (one quaternion each).
        bx, by, bz, bw = self._q[n - 1].tolist()
        ax, ay, az, aw = self._q[n].tolist()
        ax, ay, az = -ax, -ay, -az
        dix, diy, diz, diw = (aw * bx + ax * bw + ay * bz - az * by,
                              aw * by - ax * bz + ay * bw + az * bx,
                              aw * bz + ax * by - ay * bx + az * bw,
                              aw * bw - ax * bx - ay * by - az * bz)
        self._dinv[n - 1] = (dix, diy, diz, diw)
        self._dleft[n - 1] = ((diw, -diz, diy, dix), (diz, diw, -dix, diy),
                              (-diy, dix, diw, diz), (-dix, -diy, -diz, diw))
        self._n = n = n + 1
        # Basis of the last three intervals changes (the end knot is no longer clamped).
        tl = self._tl
        i0 = max(0, n - 4)
        bs = [_basis_one([tl[min(max(j, 0), n - 1)] for j in range(i - 2, i + 4)])
              for i in range(i0, n - 1)]
        av = [[b[0][0], b[1][0], b[2][0]] for b in bs]
        ev = [[sum(b[0]), sum(b[1]), sum(b[2])] for b in bs]
        self._basis[i0:n - 1] = bs
        self._a[i0:n - 1] = av
        self._e[i0:n - 1] = ev
        self._c4[i0:n - 1] = [(-a[1], e[0] - a[0], e[1], e[2]) for a, e in zip(av, ev)]
        self._lin[i0:n - 1] = [(e[0] - a[0], e[1] - a[1], e[2]) for a, e in zip(av, ev)]
        self._dp[n] = self._dp[n - 1]
        # Start the new rotation difference where the last relative row, linearised, puts it:
        # a copy of its neighbour can sit in another basin of the nonlinear system.
        i = n - 2
        a, e = av[-1], ev[-1]
        d = np.array(_log_py(-dix, -diy, -diz, diw))
        guess = d - (e[0] - a[0]) * self._dr[i] - (e[1] - a[1]) * self._dr[i + 1]
        self._dr[n] = guess / e[2] if e[2] > 0.0 else self._dr[n - 1]
        first_free = n + 1 - self._window  # 0-based column of d_f
        if first_free < 4:
            self._solve_everything(n)
            return
        # The end row (not-a-knot at t_{n-2}, as ``_end_rows``) from the two new bases.
        left, right = bs[-2], bs[-1]
        hm = 0.5 * (tl[n - 1] - tl[n - 3])
        sl = (hm / (tl[n - 2] - tl[n - 3])) ** 3
        sr = (hm / (tl[n - 1] - tl[n - 2])) ** 3
        end = np.array([-left[0][3] * sl, right[0][3] * sr - left[1][3] * sl,
                        right[1][3] * sr - left[2][3] * sl, right[2][3] * sr])
        try:
            self._solve_window(n, first_free, end)
        except ConvergenceError:
            # Rotations near pi between samples can throw the window iteration out of its
            # basin; the batch solve (linear start, checked steps) is the safe fallback.
            self._solve_everything(n)
            return
        self._dirty = min(self._dirty, max(0, first_free - 2))

    def _solve_everything(self, n):
        """Re-solve all ``n`` samples as a batch build would (appends' fallback)."""
        self._dp[:n + 1] = 0.0
        self._dr[:n + 1] = 0.0
        rows = _Rows(self, 0, n - 1, self._end_rows(n, True, True), 0, n + 1)
        self._solve(rows, n)
        self._tables(0, n - 1)
        self._dirty = _CLEAN
        self._jb_lo = self._jb_hi = -1
        self._last_correction = None

    def _window_layout(self):
        """Index arrays of the window's systems (the layout is fixed by W)."""
        lay = getattr(self, '_layout', None)
        if lay is not None:
            return lay
        w = self._window
        r, k, a, b = np.meshgrid(np.arange(w - 1), np.arange(3), np.arange(3), np.arange(3),
                                 indexing='ij')
        col = r - 1 + k
        valid = col >= 0
        # Band storage (LAPACK gb): A[i, j] at ab[kl + ku + i - j, j].
        n3 = 3 * w
        row_i = (3 * r + a)[valid]
        col_j = (3 * col + b)[valid]
        rot_flat = (_WIN_KL + _WIN_KU + row_i - col_j) * n3 + col_j
        r1, k1 = np.meshgrid(np.arange(w - 1), np.arange(3), indexing='ij')
        col1 = r1 - 1 + k1
        valid1 = col1 >= 0
        lin_flat = (r1 * w + col1)[valid1]
        # The end row's four diagonal blocks, ordered (block, component).
        end_i = 3 * (w - 1) + np.arange(3)[None, :] + np.zeros((4, 1), dtype=int)
        end_j = 3 * (w - 4) + 3 * np.arange(4)[:, None] + np.arange(3)[None, :]
        eye_flat = ((_WIN_KL + _WIN_KU + end_i - end_j) * n3 + end_j).ravel()
        rel = np.arange(w - 1)
        gather = np.stack([rel + 1, rel, rel + 1, rel + 2], axis=1)
        # Forward-difference probes: probe 1 + 3 k + b moves component b of the row's k-th
        # difference, which fills slot 1 (k = 0), slots 0 and 2 (k = 1) or slot 3 (k = 2).
        probe = np.zeros((10, 1, 4, 3))
        for kk, slots in ((0, (1,)), (1, (0, 2)), (2, (3,))):
            for bb in range(3):
                for sl in slots:
                    probe[1 + 3 * kk + bb, 0, sl, bb] = WINDOW_FD_STEP_RAD
        # The partial evaluation: every row once, then the nine probes of the last F rows.
        nf = WINDOW_FRESH_ROWS
        part_rows = np.concatenate([rel, np.tile(rel[-nf:], 9)])
        part_probe = np.concatenate([np.zeros((w - 1, 4, 3)),
                                     np.repeat(probe[1:, 0], nf, axis=0)])
        self._layout = lay = (valid, rot_flat, valid1, lin_flat, eye_flat, gather, probe,
                              part_rows, part_probe)
        return lay

    def _solve_window(self, n, first, end):
        """Re-solve the last W differences (columns ``first .. n``), the rest fixed."""
        w = self._window
        (valid, rot_flat, valid1, lin_flat, eye_flat, gather0, probe, part_rows,
         part_probe) = self._window_layout()
        lo, hi = first - 1, n - 1  # intervals of the window's relative rows
        lin = self._lin[lo:hi]
        # Translation: one dense solve for the free values.
        mat = np.zeros((w, w))
        mat.flat[lin_flat] = lin[valid1]
        mat[w - 1, w - 4:] = end
        rhs = np.zeros((w, 3))
        rhs[:w - 1] = self._p[lo + 1:hi + 1] - self._p[lo:hi]
        rhs[0] -= lin[0, 0] * self._dp[lo]
        self._dp[first:n + 1] = dgesv(mat, rhs)[2]
        # Rotation: Jacobian blocks by forward differences (the probes and the residual in one
        # vectorised evaluation: on ~20 rows numpy's per-call overhead, not arithmetic, is the
        # cost), fresh for the last rows and kept from earlier appends for the older ones, band
        # LU, then chord steps with that factorisation (they contract by about the size of the
        # first step); a stalled chord takes a fully fresh Jacobian.
        c = self._c4[lo:hi]
        gather = gather0 + lo
        d_left = self._dleft[lo:hi]
        end3 = np.repeat(end, 3)
        dr = self._dr
        # Warm start: the previous append's correction, aligned at the end, predicts this one
        # (the same end-condition change on smooth motion); it only moves the starting point.
        start = dr[first:n + 1].copy()
        prev = getattr(self, '_last_correction', None)
        if prev is not None and prev.shape == start.shape:
            dr[first:n + 1] += prev
        lu = None
        last = math.inf
        res = np.empty((w, 3))
        n3 = 3 * w
        nf = WINDOW_FRESH_ROWS
        inv_h = 1.0 / WINDOW_FD_STEP_RAD
        jb = self._jb
        partial = self._jb_lo >= 0 and self._jb_lo <= lo and self._jb_hi >= hi - nf
        for it in range(GN_MAX_ITERATIONS):
            fresh = lu is None
            if fresh:
                if partial:
                    probed = _vector_rows(c[part_rows], dr[gather[part_rows]] + part_probe,
                                          d_left[part_rows])
                    res[:w - 1] = probed[:w - 1]
                    diff = (probed[w - 1:].reshape(9, nf, 3) - probed[w - 1 - nf:w - 1]) * inv_h
                    jb[hi - nf:hi] = diff.reshape(3, 3, nf, 3).transpose(2, 0, 3, 1)
                else:
                    probed = _vector_rows(np.tile(c, (10, 1)),
                                          (dr[gather] + probe).reshape(-1, 4, 3),
                                          np.tile(d_left, (10, 1, 1))).reshape(10, w - 1, 3)
                    res[:w - 1] = probed[0]
                    diff = (probed[1:] - probed[0]) * inv_h
                    jb[lo:hi] = diff.reshape(3, 3, w - 1, 3).transpose(2, 0, 3, 1)
                    self._jb_lo = lo
                self._jb_hi = hi
                partial = False  # a stalled chord refreshes every row
                ab = np.zeros((2 * _WIN_KL + _WIN_KU + 1, n3))
                ab.flat[rot_flat] = jb[lo:hi][valid]
                ab.flat[eye_flat] = end3
                lu, piv, info = dgbtrf(ab, _WIN_KL, _WIN_KU)
                if info != 0:
                    raise ConvergenceError(
                        f'spline append window Jacobian is singular (LAPACK info {info}, '
                        f'samples {n})')
            else:
                res[:w - 1] = _vector_rows(c, dr[gather], d_left)
            np.dot(end, dr[n - 3:n + 1], out=res[w - 1])
            step = dgbtrs(lu, _WIN_KL, _WIN_KU, res.reshape(-1), piv)[0]
            size = float(np.abs(step).max())
            if not size < WINDOW_DIVERGED_RAD:  # also NaN
                break
            dr[first:n + 1] -= step.reshape(w, 3)
            # What is left after this step is about size * (size / last) for chord steps.
            if size < GN_STEP_TOL_RAD or (not fresh and size * size < GN_CHORD_STOP * last):
                self._last_correction = dr[first:n + 1] - start
                return it + 1
            if not fresh and size > CHORD_REFRESH_RATIO * last:
                lu = None
            last = size
        raise ConvergenceError(
            f'spline rotation append did not converge in {GN_MAX_ITERATIONS} steps (last step '
            f'{size:.3g} rad, samples {n}, window columns {first}..{n})')

    def trim(self, before_s):
        # Keep the bracket holding before_s, and enough history for the append window.
        k = bisect_right(self._tl, before_s) - 1
        k = max(self._lo, min(k, self._n - 2, self._n - self._window - 8))
        self._lo = max(self._lo, k)
        if self._lo > COMPACT_MIN and self._lo > self._n // 2:
            self._compact()

    def _compact(self):
        # Shift every per-sample, per-interval and per-difference table down by lo; all indices
        # are relative, and the shifted-out intervals' basis is never recomputed.
        self._flush()
        s, n = self._lo, self._n
        for name in ('_t', '_p', '_q', '_basis', '_a', '_e', '_qb', '_rb', '_pc', '_dinv', '_jb',
                     '_c4', '_lin', '_dleft', '_dp', '_dr'):
            arr = getattr(self, name)
            m = n + 1 if name in ('_dp', '_dr') else n
            arr[:m - s] = arr[s:m].copy()
        del self._tl[:s]
        self._cols[:, :n - s] = self._cols[:, s:n].copy()
        if self._jb_lo >= s:
            self._jb_lo -= s
            self._jb_hi -= s
        else:
            self._jb_lo = self._jb_hi = -1
        self._n = n - s
        self._lo = 0
