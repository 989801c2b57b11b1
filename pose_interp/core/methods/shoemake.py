"""
The ``shoemake`` method: Shoemake's quaternion Bezier curve and a C1 cubic Hermite.

Recursive slerp (Shoemake, SIGGRAPH 1985) on rotations, a cubic Hermite on positions, both with
non-uniform tangents.

On the bracket ``[t_i, t_i+1]`` (``h = t_i+1 - t_i``, ``u = (t - t_i) / h``) the rotation is the
cubic Bezier curve of control rotations

    q_i,  a_i = q_i exp(h w_i / 3),  b_i = q_i+1 exp(-h w_i+1 / 3),  q_i+1

evaluated by de Casteljau's construction with slerp in place of the affine combination (three
levels of slerp). Its body angular velocity at ``u = 0`` is ``3 log(q_i^-1 a_i) / h = w_i``, and
at ``u = 1`` it is ``w_i+1``: the curve is C1 if the tangent ``w_i`` is shared by the two brackets
of sample ``i``. The tangents are non-uniform: ``w_i`` is the derivative of the parabola through
the rotation increments of samples ``i-1, i, i+1`` weighted by the real spacings (the same
three-point rule as the positions; at the ends the parabola through the first or last three).
With the uniform, index-based tangents of the original paper the curve overshoots across uneven
brackets; the non-uniform ones stay close to scipy's spline across dropouts
(``benchmarks/bench_accuracy.py`` measures both).

Positions use the C1 cubic Hermite with the same three-point tangents (non-uniform
Catmull-Rom); they coincide with ``kernel-cubic``'s positions.

Derivatives are analytic: the chain rule through each slerp of the construction, with the right
Jacobian of SO(3), its inverse and their time derivatives (``_slerp_moving``). The curve is C1
only: both accelerations are piecewise (continuous inside a bracket, they jump at the samples).
Local (samples ``i-1 .. i+2``): append and trim are O(1).
"""

from __future__ import annotations

import numpy as np

from pose_interp.core import so3
from pose_interp.core._ext import _covariance
from pose_interp.core.covariance import (
    nan_covariances,
    propagate,
    split_window_covariance,
    transported_rotation_jacobians,
)
from pose_interp.core.errors import NotEnoughDataError
from pose_interp.core.methods.base import Segment
from pose_interp.core.methods.bspline_basis import cumulative_from_basis
from pose_interp.core.methods.cumulative import SampleStore, check_option_keys
from pose_interp.core.methods.kernel import (
    _weights_one,
    hermite_weights,
    tangent_rows,
    tangents_one,
)

# Below this angle (rad) the Jacobian coefficients and their slopes use their series.
_SERIES_BELOW_RAD = 0.1


def _coefficients(theta):
    """
    Coefficients of the right Jacobian and its inverse, and their slopes divided by the angle.

    ``a = (1 - cos)/t^2``, ``b = (t - sin)/t^3``, ``c = 1/t^2 - (1 + cos)/(2 t sin)`` with
    ``J_r = I - a K + b K^2`` and ``J_r^-1 = I + K/2 + c K^2``, then ``a'/t``, ``b'/t``, ``c'/t``.
    """
    small = theta < _SERIES_BELOW_RAD
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    t4 = t2 * t2
    sn, cs = np.sin(t), np.cos(t)
    a = np.where(small, 0.5 - t2 / 24.0 + t4 / 720.0 - t4 * t2 / 40320.0, (1.0 - cs) / t ** 2)
    b = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0 - t4 * t2 / 362880.0,
                 (t - sn) / t ** 3)
    c = np.where(small, 1.0 / 12.0 + t2 / 720.0 + t4 / 30240.0 + t4 * t2 / 1209600.0,
                 1.0 / t ** 2 - (1.0 + cs) / (2.0 * t * sn))
    da = np.where(small, -1.0 / 12.0 + t2 / 180.0 - t4 / 6720.0 + t4 * t2 / 453600.0,
                  sn / t ** 3 - 2.0 * (1.0 - cs) / t ** 4)
    db = np.where(small, -1.0 / 60.0 + t2 / 1260.0 - t4 / 60480.0 + t4 * t2 / 4989600.0,
                  (1.0 - cs) / t ** 4 - 3.0 * (t - sn) / t ** 5)
    dc = np.where(small, 1.0 / 360.0 + t2 / 7560.0 + t4 / 201600.0 + t4 * t2 / 5987520.0,
                  -2.0 / t ** 4 + (t * sn * sn + (1.0 + cs) * (sn + t * cs))
                  / (2.0 * t ** 3 * sn * sn))
    return a, b, c, da, db, dc


def _jacobians(phi, phi_dot=None):
    """``J_r(phi)``, ``J_r^-1(phi)`` and, with ``phi_dot``, their time derivatives (M, 3, 3)."""
    theta = np.linalg.norm(phi, axis=-1)
    a, b, c, da, db, dc = (x[:, None, None] for x in _coefficients(theta))
    k = so3.hat(phi)
    k2 = k @ k
    eye = np.eye(3)
    jr = eye - a * k + b * k2
    jr_inv = eye + 0.5 * k + c * k2
    if phi_dot is None:
        return jr, jr_inv, None, None
    kd = so3.hat(phi_dot)
    sym = kd @ k + k @ kd
    # d theta/dt = phi . phi_dot / theta; the slopes above are already divided by theta.
    rate = np.einsum('mi,mi->m', phi, phi_dot)[:, None, None]
    jr_dot = -da * rate * k - a * kd + db * rate * k2 + b * sym
    jr_inv_dot = 0.5 * kd + dc * rate * k2 + c * sym
    return jr, jr_inv, jr_dot, jr_inv_dot


def _mv(m, v):
    return np.einsum('mij,mj->mi', m, v)


def _slerp_moving(a, wa, aa, b, wb, ab, u, du, order):
    """
    ``s = slerp(a, b, u) = a exp(u log(a^-1 b))`` with its body rate and its derivative.

    ``wa``, ``aa`` (``wb``, ``ab``) are the body angular velocity and acceleration of ``a``
    (``b``); ``u`` moves at the constant rate ``du``. ``order`` 0, 1, 2 says how much is computed.
    With ``d = a^-1 b``, ``L = log d``, ``E = exp(u L)``: ``w_d = w_b - R_d^T w_a``,
    ``dL/dt = J_r^-1(L) w_d``, ``w_E = J_r(u L) (du L + u dL/dt)``, ``w_s = R_E^T w_a + w_E``, and
    ``d/dt (A^T v) = A^T dv/dt + (A^T v) x w_A`` for the accelerations.
    """
    d = so3.between(a, b)
    big_l = so3.log(d)
    phi = u[:, None] * big_l
    e = so3.exp(phi)
    s = so3.compose(a, e)
    if order == 0:
        return s, None, None
    d_inv = so3.inverse(d)
    e_inv = so3.inverse(e)
    rd_wa = so3.rotate(d_inv, wa)
    w_d = wb - rd_wa
    _, jl_inv, _, _ = _jacobians(big_l)
    l_dot = _mv(jl_inv, w_d)
    rho = du[:, None] * big_l + u[:, None] * l_dot
    jr, _, jr_dot, _ = _jacobians(phi, rho if order >= 2 else None)
    w_e = _mv(jr, rho)
    re_wa = so3.rotate(e_inv, wa)
    w_s = re_wa + w_e
    if order == 1:
        return s, w_s, None
    w_d_dot = ab - (so3.rotate(d_inv, aa) + np.cross(rd_wa, w_d))
    _, jl_inv, _, jl_inv_dot = _jacobians(big_l, l_dot)
    l_ddot = _mv(jl_inv, w_d_dot) + _mv(jl_inv_dot, w_d)
    rho_dot = 2.0 * du[:, None] * l_dot + u[:, None] * l_ddot
    w_e_dot = _mv(jr, rho_dot) + _mv(jr_dot, rho)
    a_s = so3.rotate(e_inv, aa) + np.cross(re_wa, w_e) + w_e_dot
    return s, w_s, a_s


class ShoemakeSegment(Segment):
    """
    Quaternion Bezier (recursive slerp) rotations and cubic Hermite positions, C1.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing float seconds, ``N >= 1`` (``N = 1``: constant pose; ``N = 2``:
        slerp and lerp).
    p_xyz : numpy.ndarray, shape (N, 3)
    q_xyzw : numpy.ndarray, shape (N, 4)
        Unit, sign-continuous quaternions.
    **options
        None.
    """

    name = 'shoemake'
    interpolating = True

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        check_option_keys(self.name, options, ())
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if t.shape[0] < 1:
            raise NotEnoughDataError('method shoemake needs at least 1 sample, got 0')
        self._store = SampleStore(t, p_xyz, q_xyzw)

    @property
    def t_s(self) -> np.ndarray:
        return self._store.t.copy()

    def _rotation(self, x, order: int):
        """Rotation, body rate and its derivative (as far as ``order``) at times ``x``."""
        st = self._store
        t = st.t
        n = t.shape[0]
        i = np.clip(np.searchsorted(t, x, side='right') - 1, 0, n - 2)
        m_i, m_i1, h = tangent_rows(t, i)
        # Tangent = sum_j C_j (increment j of the window), C_j the tail sums of the coefficients.
        idx = np.clip(i[:, None] + np.arange(3)[None, :], 0, n - 1)
        incr = st.w[idx]
        tail_i = cumulative_from_basis(m_i)[:, 1:]
        tail_i1 = cumulative_from_basis(m_i1)[:, 1:]
        w_i = np.einsum('mj,mjc->mc', tail_i, incr)
        w_i1 = np.einsum('mj,mjc->mc', tail_i1, incr)
        q0 = st.q[i]
        q3 = st.q[i + 1]
        q1 = so3.compose(q0, so3.exp(w_i * (h[:, None] / 3.0)))
        q2 = so3.compose(q3, so3.exp(-w_i1 * (h[:, None] / 3.0)))
        u = (x - t[i]) / h
        du = 1.0 / h
        zero = np.zeros((x.shape[0], 3))
        c01 = _slerp_moving(q0, zero, zero, q1, zero, zero, u, du, order)
        c12 = _slerp_moving(q1, zero, zero, q2, zero, zero, u, du, order)
        c23 = _slerp_moving(q2, zero, zero, q3, zero, zero, u, du, order)
        # _slerp_moving reads the rates only as far as order asks (None and zeros alike).
        c012 = _slerp_moving(*c01, *c12, u, du, order)
        c123 = _slerp_moving(*c12, *c23, u, du, order)
        return _slerp_moving(*c012, *c123, u, du, order)

    def _bracket_one(self, x: float):
        """One time's bracket ``i``, its rows ``i-1 .. i+2`` (clipped) and local stamps."""
        st = self._store
        n = len(st)
        t = st.t
        i = min(max(int(np.searchsorted(t, x, side='right')) - 1, 0), n - 2)
        lo = max(i - 2, 0)
        tt = t[lo:i + 3].tolist()
        rows = [min(max(i - 1 + c, 0), n - 1) for c in range(4)]
        return i, rows, tt, min(n, lo + len(tt)) - lo, i - lo

    def evaluate_one(self, t_s: float):
        """
        Scalar fast path: ``(p (3-tuple), q (4-tuple))`` in plain Python, same values.

        ``_rotation`` and ``_positions`` for one time, in the same order of operations.
        """
        st = self._store
        if len(st) == 1:
            return tuple(st.p[0].tolist()), tuple(st.q[0].tolist())
        x = float(t_s)
        i, rows, tt, n_local, j = self._bracket_one(x)
        w = _weights_one(tt, n_local, j, x, False)
        pp = st.p[rows].tolist()
        p = tuple(sum(w[c] * pp[c][a] for c in range(4)) for a in range(3))
        m_i, m_i1, h = tangents_one(tt, n_local, j)
        n = len(st)
        incr = st.w[[min(i + c, n - 1) for c in range(3)]].tolist()
        tangent = []
        for m in (m_i, m_i1):
            tails = (m[1] + m[2] + m[3], m[2] + m[3], m[3])
            tangent.append([sum(tails[c] * incr[c][a] for c in range(3)) for a in range(3)])
        q0 = tuple(st.q[i].tolist())
        q3 = tuple(st.q[i + 1].tolist())
        k = h / 3.0
        q1 = so3.compose_tuple(q0, so3.exp_tuple(*(v * k for v in tangent[0])))
        q2 = so3.compose_tuple(q3, so3.exp_tuple(*(-v * k for v in tangent[1])))
        u = (x - tt[j]) / h

        def slerp(a, b):
            ax, ay, az, aw = a
            lx, ly, lz = so3.log_tuple(so3.compose_tuple((-ax, -ay, -az, aw), b))
            return so3.compose_tuple(a, so3.exp_tuple(u * lx, u * ly, u * lz))

        c12 = slerp(q1, q2)
        return p, slerp(slerp(slerp(q0, q1), c12), slerp(c12, slerp(q2, q3)))

    def covariance_one(self, t_s: float, sample_cov):
        """
        ``covariance`` at one time: weights and the curve's rotation in plain Python.

        Then the transported Jacobians and the sum compiled (``_ext/covariance.c``, the same
        function as ``spline``'s one stamp).
        """
        st = self._store
        if sample_cov is None or len(st) == 1:
            return (nan_covariances(1)[0] if sample_cov is None
                    else np.array(sample_cov[0], dtype=np.float64))
        x = float(t_s)
        i, rows, tt, n_local, j = self._bracket_one(x)
        if x == tt[j] or x == tt[j + 1]:
            return np.array(sample_cov[i if x == tt[j] else i + 1], dtype=np.float64)
        w = np.array(_weights_one(tt, n_local, j, x, False))
        out = np.empty((6, 6))
        _covariance.transported(w, None, st.q[rows], self.evaluate_one(x)[1], 1,
                                np.ascontiguousarray(sample_cov[rows], dtype=np.float64), 0.0,
                                out)
        return out

    def _single(self, n_samples):
        st = self._store
        zeros = np.zeros((n_samples, 3))
        return np.repeat(st.p[:1], n_samples, 0), np.repeat(st.q[:1], n_samples, 0), zeros

    def _positions(self, x, n_derivatives):
        st = self._store
        i, w = hermite_weights(st.t, x, False, n_derivatives)
        n = st.t.shape[0]
        idx = np.clip(i[:, None] - 1 + np.arange(4)[None, :], 0, n - 1)
        p = st.p[idx]
        return [np.einsum('mk,mkc->mc', w[k], p) for k in range(n_derivatives + 1)]

    def _at(self, t_s, order: int):
        """Position and rotation derivative ``order`` (0: pose, 1: rates, 2: accelerations)."""
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if len(self._store) == 1:
            p, q, z = self._single(x.shape[0])
            return (p, q) if order == 0 else (z, z.copy())
        rot = self._rotation(x, order)[order]
        return self._positions(x, order)[order], rot

    def evaluate(self, t_s):
        return self._at(t_s, 0)

    def velocity(self, t_s):
        return self._at(t_s, 1)

    def acceleration(self, t_s):
        return self._at(t_s, 2)

    def covariance(self, t_s, sample_cov):
        """
        First order through the method's weights over samples ``i-1 .. i+2``.

        Positions: the cubic Hermite's weights (exact). Rotations: the Bezier of recursive
        slerps is the SO(3) analogue of that Hermite, so the same weights, transported between
        the samples' tangent spaces (``core.covariance.transported_rotation_jacobians``,
        anchored at the bracket's first sample); docs/methods.md gives its Monte Carlo check.
        A sample's covariance as given at its stamp.
        """
        return propagate(self, t_s, sample_cov, self._covariance_at)

    def _covariance_at(self, x, cov):
        st = self._store
        i, w = hermite_weights(st.t, x, False, 0)
        idx = np.clip(i[:, None] - 1 + np.arange(4)[None, :], 0, len(st) - 1)
        _, q_curve = self.evaluate(x)
        out = np.empty((x.shape[0], 6, 6))
        # compiled (_ext/covariance.c, no GIL); _covariance_reference the numpy it is held to
        _covariance.transported_rows(np.ascontiguousarray(w[0]), idx.astype(np.int64),
                                     np.ones(x.shape[0], dtype=np.int64), st.q,
                                     np.ascontiguousarray(q_curve), cov, 0.0, out)
        return out

    def _covariance_reference(self, t_s, sample_cov):
        """``covariance`` in numpy, as before it was compiled (the tests compare them)."""

        def at(x, cov):
            st = self._store
            i, w = hermite_weights(st.t, x, False, 0)
            idx = np.clip(i[:, None] - 1 + np.arange(4)[None, :], 0, len(st) - 1)
            _, q_curve = self.evaluate(x)
            rot = transported_rotation_jacobians(w[0], st.q[idx], q_curve,
                                                 np.ones(x.shape[0], dtype=np.intp))
            return split_window_covariance(w[0], rot, cov[idx])

        return propagate(self, t_s, sample_cov, at)

    def append(self, t_s, p_xyz, q_xyzw):
        self._store.append_after_last(self.name, t_s, p_xyz, q_xyzw)

    def trim(self, before_s):
        k = int(np.searchsorted(self._store.t, float(before_s), side='right')) - 1
        self._store.drop_front(k - 2)
