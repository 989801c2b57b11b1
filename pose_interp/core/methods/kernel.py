"""
Interpolating kernels in cumulative form: ``kernel-cubic`` (C1) and ``kernel-quartic`` (C2).

On uniform stamps these are the classical convolution kernels with support 4 used in the
cumulative form (the lecture's "cumulative form for interpolation": weights not in [0, 1]):

- Keys' cubic (a = -1/2): C1, interpolating, reproduces quadratics.
- The quartic of Ringaby and Forssén (ICCP 2014):
  ``1 - 3x^2 + 2.5|x|^3 - 0.5x^4`` on ``|x| <= 1``, ``4 - 10|x| + 9x^2 - 3.5|x|^3 + 0.5x^4`` on
  ``1 <= |x| <= 2``: C2 with the same support, interpolating, reproduces straight lines only.

Real stamps are not uniform, and the kernel evaluated on the sample index (a uniform parameter)
loses C1 in time and is several times worse than scipy's spline across dropouts
(``benchmarks/bench_accuracy.py``). Both kernels are therefore written in
the non-uniform form they are the uniform case of. On the bracket ``[t_i, t_i+1]``, with
``h = t_i+1 - t_i``, ``u = (t - t_i) / h`` and the cubic Hermite basis ``H``:

    x(t) = H(u; x_i, h m_i, x_i+1, h m_i+1)              (cubic)
    x(t) = H(u; ...) + h (m_i+1 - m_i) u^2 (1 - u)^2     (quartic)

with the tangent ``m_i`` the derivative at ``t_i`` of the parabola through samples
``i-1, i, i+1`` (at the first and last sample, of the parabola through the first or last three).
For uniform stamps these are exactly Keys' kernel and the quartic above (a test checks it). The
quartic term makes the second derivative ``3 x 2 (s_i - s_i-1) / (h_i-1 + h_i)`` from both sides
of every interior sample (``s`` the chord slopes), hence C2; C1 needs only the shared tangent.

The weights are linear in the samples and sum to one, so they are used in cumulative form on
SO(3) with increments ``log(q_k-1^-1 q_k)`` (``cumulative.cumulative_rotation``) and as a plain
weighted sum on R^3. A bracket uses samples ``i-1 .. i+2`` only: append and trim are O(1).
``evaluate_one`` is a plain-Python scalar path (faster than ``evaluate`` for one pose; see
``benchmarks/bench_core_speed.py``) giving the same values as ``evaluate`` to rounding. Velocity
and acceleration are analytic. For ``kernel-cubic`` the acceleration is piecewise (continuous
inside brackets, it jumps at the samples); for ``kernel-quartic`` it is continuous.
"""

from __future__ import annotations

import numpy as np

from pose_interp.core import so3
from pose_interp.core._ext import _covariance
from pose_interp.core.covariance import nan_covariances
from pose_interp.core.errors import NotEnoughDataError
from pose_interp.core.methods.bspline_basis import cumulative_from_basis
from pose_interp.core.methods.cumulative import (
    CumulativeFormSegment,
    SampleStore,
    check_option_keys,
)


def tangent_rows(t: np.ndarray, i: np.ndarray):
    """
    Coefficients of the tangents ``m_i`` and ``m_i+1`` over samples ``i-1, i, i+1, i+2``.

    Returns two ``(M, 4)`` arrays; columns for samples that do not exist are zero.
    """
    n = t.shape[0]
    m = i.shape[0]
    has_left = i >= 1
    has_right = i + 2 <= n - 1
    t0 = t[i]
    t1 = t[i + 1]
    h = t1 - t0
    hm = np.where(has_left, t0 - t[np.maximum(i - 1, 0)], h)
    hp = np.where(has_right, t[np.minimum(i + 2, n - 1)] - t1, h)
    slope = np.zeros((m, 4))
    slope[:, 1] = -1.0 / h
    slope[:, 2] = 1.0 / h
    # Three-point (parabola) derivative at t_i from samples i-1, i, i+1.
    left = np.zeros((m, 4))
    left[:, 0] = -h / (hm * (hm + h))
    left[:, 1] = h / (hm * (hm + h)) - hm / (h * (hm + h))
    left[:, 2] = hm / (h * (hm + h))
    # ... and at t_i+1 from samples i, i+1, i+2.
    right = np.zeros((m, 4))
    right[:, 1] = -hp / (h * (h + hp))
    right[:, 2] = hp / (h * (h + hp)) - h / (hp * (h + hp))
    right[:, 3] = h / (hp * (h + hp))
    # Ends: the parabola's derivative is linear in t, and the chord slope is its value at the
    # bracket's midpoint, so m_end = 2 s - m_other.
    m_i = np.where(has_left[:, None], left,
                   np.where(has_right[:, None], 2.0 * slope - right, slope))
    m_i1 = np.where(has_right[:, None], right,
                    np.where(has_left[:, None], 2.0 * slope - left, slope))
    return m_i, m_i1, h


def hermite_weights(t: np.ndarray, x: np.ndarray, quartic: bool, n_derivatives: int = 2):
    """
    Weights of samples ``i-1 .. i+2`` (i the bracket of each query) and their time derivatives.

    Parameters
    ----------
    t : numpy.ndarray, shape (N,)
        Sample times, ``N >= 2``.
    x : numpy.ndarray, shape (M,)
        Query times in ``[t_0, t_N-1]``.
    quartic : bool
        Add the C2 quartic term.
    n_derivatives : int
        Highest derivative returned (0, 1, 2).

    Returns
    -------
    i : numpy.ndarray, shape (M,)
        Bracket index per query.
    weights : numpy.ndarray, shape (n_derivatives + 1, M, 4)
        Weights (row 0), d/dt (row 1), d2/dt2 (row 2) of samples ``i-1, i, i+1, i+2``.
    """
    n = t.shape[0]
    i = np.clip(np.searchsorted(t, x, side='right') - 1, 0, n - 2)
    m_i, m_i1, h = tangent_rows(t, i)
    u = (x - t[i]) / h
    u2 = u * u
    u3 = u2 * u
    hh = h[:, None]
    # Hermite basis h00, h10, h01, h11 and their u-derivatives.
    basis = [
        (2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2),
        (6 * u2 - 6 * u, 3 * u2 - 4 * u + 1, -6 * u2 + 6 * u, 3 * u2 - 2 * u),
        (12 * u - 6, 6 * u - 4, -12 * u + 6, 6 * u - 2),
    ]
    # u^2 (1 - u)^2 and its derivatives.
    bump = [u2 - 2 * u3 + u2 * u2, 2 * u - 6 * u2 + 4 * u3, 2 - 12 * u + 12 * u2]
    unit1 = np.zeros((1, 4))
    unit1[0, 1] = 1.0
    unit2 = np.zeros((1, 4))
    unit2[0, 2] = 1.0
    out = np.empty((n_derivatives + 1, x.shape[0], 4))
    for k in range(n_derivatives + 1):
        b00, b10, b01, b11 = (c[:, None] for c in basis[k])
        w = b00 * unit1 + b10 * hh * m_i + b01 * unit2 + b11 * hh * m_i1
        if quartic:
            w = w + bump[k][:, None] * hh * (m_i1 - m_i)
        out[k] = w / hh ** k
    return i, out


def tangents_one(t, n, i):
    """Scalar ``tangent_rows``: ``(m_i, m_i+1, h)``, 4-tuples over samples ``i-1 .. i+2``."""
    t0 = t[i]
    t1 = t[i + 1]
    h = t1 - t0
    has_left = i >= 1
    has_right = i + 2 <= n - 1
    hm = t0 - t[i - 1] if has_left else h
    hp = t[i + 2] - t1 if has_right else h
    slope = (0.0, -1.0 / h, 1.0 / h, 0.0)
    left = (-h / (hm * (hm + h)), h / (hm * (hm + h)) - hm / (h * (hm + h)),
            hm / (h * (hm + h)), 0.0)
    right = (0.0, -hp / (h * (h + hp)), hp / (h * (h + hp)) - h / (hp * (h + hp)),
             h / (hp * (h + hp)))
    if has_left:
        m0 = left
    elif has_right:
        m0 = tuple(2.0 * a - b for a, b in zip(slope, right))
    else:
        m0 = slope
    if has_right:
        m1 = right
    elif has_left:
        m1 = tuple(2.0 * a - b for a, b in zip(slope, left))
    else:
        m1 = slope
    return m0, m1, h


def _weights_one(t, n, i, x, quartic):
    """Scalar ``hermite_weights``: the four weights of samples ``i-1 .. i+2`` at ``x``."""
    m0, m1, h = tangents_one(t, n, i)
    t0 = t[i]
    u = (x - t0) / h
    u2 = u * u
    u3 = u2 * u
    b00 = 2 * u3 - 3 * u2 + 1
    b10 = (u3 - 2 * u2 + u) * h
    b01 = -2 * u3 + 3 * u2
    b11 = (u3 - u2) * h
    bump = (u2 - 2 * u3 + u2 * u2) * h if quartic else 0.0
    w = [b10 * m0[c] + b11 * m1[c] + bump * (m1[c] - m0[c]) for c in range(4)]
    w[1] += b00
    w[2] += b01
    return w


class _KernelSegment(CumulativeFormSegment):
    _quartic = False

    def evaluate_one(self, t_s: float):
        """Scalar fast path: ``(p (3-tuple), q (4-tuple))`` in plain Python, same values."""
        st = self._store
        n = len(st)
        if n == 1:
            return tuple(st.p[0].tolist()), tuple(st.q[0].tolist())
        t = st.t
        x = float(t_s)
        i = min(max(int(np.searchsorted(t, x, side='right')) - 1, 0), n - 2)
        lo = max(i - 2, 0)
        tt = t[lo:i + 3].tolist()
        w = _weights_one(tt, min(n, lo + len(tt)) - lo, i - lo, x, self._quartic)
        if i == 0:
            w = w[1:] + [0.0]
        b = max(i - 1, 0)
        hi = min(b + 4, n)
        pp = st.p[b:hi].tolist()
        ww = st.w[b:hi].tolist()
        qq = st.q[b].tolist()
        px = py = pz = 0.0
        for c in range(hi - b):
            px += w[c] * pp[c][0]
            py += w[c] * pp[c][1]
            pz += w[c] * pp[c][2]
        q = tuple(qq)
        tail = 0.0
        cum = [0.0] * 4
        for c in range(3, -1, -1):
            tail += w[c]
            cum[c] = tail
        for j in range(1, hi - b):
            wx, wy, wz = ww[j]
            k = cum[j]
            q = so3.compose_tuple(q, so3.exp_tuple(k * wx, k * wy, k * wz))
        return (px, py, pz), q

    def covariance_one(self, t_s: float, sample_cov):
        """
        ``covariance`` at one time: the window's weights in plain Python, the rest compiled.

        The weights as ``evaluate_one`` takes them, the cumulative form's Jacobians and the sum
        by ``_ext/covariance.c`` (``cumulative_many``, what the array path runs per stamp).
        """
        st = self._store
        n = len(st)
        if sample_cov is None or n == 1:
            return (nan_covariances(1)[0] if sample_cov is None
                    else np.array(sample_cov[0], dtype=np.float64))
        x = float(t_s)
        at, rows, valid, cum = self.window_one(x)
        if at is not None:
            return np.array(sample_cov[at], dtype=np.float64)
        out = np.empty((1, 6, 6))
        _covariance.cumulative_many(st.q, st.w, np.ascontiguousarray(sample_cov, np.float64),
                                    rows, valid, cum, out)
        return out[0]

    def window_one(self, x: float):
        """
        ``_window`` at one time (``N >= 2``), in plain Python: ``(at, rows, valid, cum)``.

        ``at``: the sample whose stamp ``x`` is (or None); ``rows`` ``(1, 4)`` the stored rows
        of the window's controls (clipped), ``valid`` ``(1, 4)`` whether each exists (int64),
        ``cum`` ``(1, 3)`` their cumulative weights, as ``evaluate_one`` takes them.
        """
        st = self._store
        n = len(st)
        t = st.t
        i = min(max(int(np.searchsorted(t, x, side='right')) - 1, 0), n - 2)
        if x == t[i] or x == t[i + 1]:
            return (i if x == t[i] else i + 1), None, None, None
        lo = max(i - 2, 0)
        tt = t[lo:i + 3].tolist()
        w = _weights_one(tt, min(n, lo + len(tt)) - lo, i - lo, x, self._quartic)
        if i == 0:
            w = w[1:] + [0.0]
        rows = max(i - 1, 0) + np.arange(4, dtype=np.int64)
        valid = (rows < n).astype(np.int64)
        cum = np.array([[w[1] + w[2] + w[3], w[2] + w[3], w[3]]])
        return None, np.minimum(rows, n - 1)[None], valid[None], cum

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        check_option_keys(self.name, options, ())
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if t.shape[0] < 1:
            raise NotEnoughDataError(f'method {self.name} needs at least 1 sample, got 0')
        self._store = SampleStore(t, p_xyz, q_xyzw)

    def _window(self, x, n_derivatives):
        i, w = hermite_weights(self._store.t, x, self._quartic, n_derivatives)
        # At the first bracket sample i-1 does not exist (its weight is zero): shift the window
        # so that it starts at sample 0; its last column then has weight zero.
        first = i == 0
        if np.any(first):
            w[:, first, :3] = w[:, first, 1:]
            w[:, first, 3] = 0.0
        b = np.maximum(i - 1, 0)
        cum = cumulative_from_basis(w)[:, :, 1:]
        return b, cum


class KernelCubicSegment(_KernelSegment):
    """
    Non-uniform Keys cubic kernel in cumulative form: interpolating, C1, local (support 4).

    Parameters
    ----------
    t_s, p_xyz, q_xyzw
        Samples, ``N >= 1`` (``N = 1`` is a constant pose, ``N = 2`` a straight segment).
    **options
        None.
    """

    name = 'kernel-cubic'
    interpolating = True
    _quartic = False


class KernelQuarticSegment(_KernelSegment):
    """
    Non-uniform quartic (Ringaby-Forssén) kernel in cumulative form: interpolating, C2, local.

    Parameters
    ----------
    t_s, p_xyz, q_xyzw
        Samples, ``N >= 1``.
    **options
        None.
    """

    name = 'kernel-quartic'
    interpolating = True
    _quartic = True
