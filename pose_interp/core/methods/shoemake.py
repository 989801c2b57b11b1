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
brackets; the non-uniform ones measured 1.13x scipy across dropouts.

Positions use the C1 cubic Hermite with the same three-point tangents (non-uniform
Catmull-Rom); they coincide with ``kernel-cubic``'s positions.

Derivatives: velocities are analytic (chain rule through each slerp, with the right Jacobian of
SO(3) and its inverse). The linear acceleration is analytic and piecewise (it jumps at the
samples: the curve is C1 only). The angular acceleration is the central difference (step
``ALPHA_STEP_FRACTION`` of the bracket) of the analytic angular velocity, kept inside the
bracket, so it is also piecewise. Local (samples ``i-1 .. i+2``): append and trim are O(1).
"""

from __future__ import annotations

import numpy as np

from pose_interp.core import so3
from pose_interp.core.errors import NonMonotonicTimeError, NotEnoughDataError
from pose_interp.core.methods.base import Segment
from pose_interp.core.methods.cumulative import SampleStore, check_option_keys
from pose_interp.core.methods.kernel import _tangent_rows, hermite_weights

#: Central-difference step for the angular acceleration, as a fraction of the bracket length.
ALPHA_STEP_FRACTION = 1e-4


def _right_jacobian_apply(phi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``J_r(phi) v`` with ``exp(phi + d) = exp(phi) exp(J_r(phi) d)`` to first order."""
    return np.einsum('...ij,...j->...i', so3.right_jacobian(phi), v)


def _right_jacobian_inv_apply(phi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``J_r(phi)^-1 v``."""
    return np.einsum('...ij,...j->...i', so3.right_jacobian_inv(phi), v)


def _slerp_moving(a, wa, b, wb, u, du, with_rate=True):
    """
    ``s = slerp(a, b, u)`` and its body angular velocity when ``a``, ``b``, ``u`` move.

    ``wa``, ``wb`` are the body angular velocities of ``a`` and ``b`` (None when constant) and
    ``du`` the rate of ``u``; without ``with_rate`` only ``s`` is computed (rate None).
    """
    d = so3.between(a, b)
    big_l = so3.log(d)
    e = so3.exp(u[:, None] * big_l)
    s = so3.compose(a, e)
    if not with_rate:
        return s, None
    rate = du[:, None] * big_l
    omega = np.zeros_like(rate)
    if wa is not None or wb is not None:
        wd = (wb if wb is not None else 0.0) - (
            so3.rotate(so3.inverse(d), wa) if wa is not None else 0.0)
        rate = rate + u[:, None] * _right_jacobian_inv_apply(big_l, wd)
        if wa is not None:
            omega = so3.rotate(so3.inverse(e), wa)
    omega = omega + _right_jacobian_apply(u[:, None] * big_l, rate)
    return s, omega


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

    def _rotation(self, x, with_rate: bool):
        st = self._store
        t = st.t
        n = t.shape[0]
        i = np.clip(np.searchsorted(t, x, side='right') - 1, 0, n - 2)
        m_i, m_i1, h = _tangent_rows(t, i)
        # Tangent = sum_j C_j (increment j of the window), C_j the tail sums of the coefficients.
        idx = np.clip(i[:, None] + np.arange(3)[None, :], 0, n - 1)
        incr = st.w[idx]
        tail_i = np.flip(np.cumsum(np.flip(m_i, 1), 1), 1)[:, 1:]
        tail_i1 = np.flip(np.cumsum(np.flip(m_i1, 1), 1), 1)[:, 1:]
        w_i = np.einsum('mj,mjc->mc', tail_i, incr)
        w_i1 = np.einsum('mj,mjc->mc', tail_i1, incr)
        q0 = st.q[i]
        q3 = st.q[i + 1]
        q1 = so3.compose(q0, so3.exp(w_i * (h[:, None] / 3.0)))
        q2 = so3.compose(q3, so3.exp(-w_i1 * (h[:, None] / 3.0)))
        u = (x - t[i]) / h
        du = 1.0 / h
        k = with_rate
        s01, r01 = _slerp_moving(q0, None, q1, None, u, du, k)
        s12, r12 = _slerp_moving(q1, None, q2, None, u, du, k)
        s23, r23 = _slerp_moving(q2, None, q3, None, u, du, k)
        s012, r012 = _slerp_moving(s01, r01, s12, r12, u, du, k)
        s123, r123 = _slerp_moving(s12, r12, s23, r23, u, du, k)
        s, r = _slerp_moving(s012, r012, s123, r123, u, du, k)
        return s, r, i, h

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

    def evaluate(self, t_s):
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if len(self._store) == 1:
            p, q, _ = self._single(x.shape[0])
            return p, q
        q, _, _, _ = self._rotation(x, False)
        return self._positions(x, 0)[0], q

    def velocity(self, t_s):
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if len(self._store) == 1:
            _, _, z = self._single(x.shape[0])
            return z, z.copy()
        _, omega, _, _ = self._rotation(x, True)
        return self._positions(x, 1)[1], omega

    def acceleration(self, t_s):
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if len(self._store) == 1:
            _, _, z = self._single(x.shape[0])
            return z, z.copy()
        t = self._store.t
        _, _, i, h = self._rotation(x, False)
        step = ALPHA_STEP_FRACTION * h
        # Stay inside the query's own bracket: the curve is only C1 across samples.
        lo = np.maximum(x - step, t[i])
        hi = np.minimum(x + step, t[i + 1])
        _, w_hi, _, _ = self._rotation(hi, True)
        _, w_lo, _, _ = self._rotation(lo, True)
        alpha = (w_hi - w_lo) / (hi - lo)[:, None]
        return self._positions(x, 2)[2], alpha

    def append(self, t_s, p_xyz, q_xyzw):
        t = float(t_s)
        if not t > float(self._store.t[-1]):
            raise NonMonotonicTimeError(
                f'shoemake: appended t_s={t!r} is not after the last sample '
                f't_s={float(self._store.t[-1])!r}')
        self._store.append(t, p_xyz, q_xyzw)

    def trim(self, before_s):
        k = int(np.searchsorted(self._store.t, float(before_s), side='right')) - 1
        self._store.drop_front(k - 2)
