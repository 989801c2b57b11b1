"""
The cumulative form shared by several methods, and the ``cumulative`` method.

The form is Kim, Kim and Shin's (1995); ``cumulative`` is a non-uniform B-spline with the samples
as control points.

Cumulative form. With basis functions ``B_k`` (any partition of unity) and cumulative weights
``B~_k = sum_{l >= k} B_l``, a curve over control rotations ``q_k`` and positions ``p_k`` is

    q(t) = q_b * prod_{j=1..K} exp(B~_b+j(t) w_b+j),   w_k = log(q_k-1^-1 q_k),
    p(t) = p_b + sum_{j=1..K} B~_b+j(t) (p_b+j - p_b+j-1),

where ``b`` is the first control whose basis function is nonzero at ``t``. The derivatives follow
from the chain rule (``cumulative_rotation``); the curve is C^n where the ``B_k`` are.

``cumulative`` (this module's method) uses the samples themselves as control points of a
B-spline of order ``order`` (degree ``order - 1``): order 3 is quadratic (C1), order 4 is cubic
(C2, the default), order 5 is quartic (C3). Knots are de Boor's averages of ``order - 1``
consecutive stamps (Piegl and Tiller eq. 9.8), so each sample's basis function is centred near
its own stamp. It *approximates*: it misses the samples (it stays inside the convex hull of its
controls in R^3) and is shown to make the difference with interpolating methods visible.

End conditions: beyond the first and the last sample the controls continue with phantoms that
carry the first and the last interval on (stamps a step apart, positions on the end line,
rotations at the end rate; the first two samples ever held are kept for the start, through
trims). A constant velocity and a constant rate about a fixed axis are then reproduced at the
ends as in the middle, from two samples up (exact to rounding on uniform samples; the clamped
ends used before gave ``2 d / (d + 1)`` times the velocity, 1.5x for the cubic, and ran ahead of
a line by up to half a sample interval). On uniform samples the curve still passes through the
first and last sample of a line; on noisy samples the ends approximate as the middle does.
``test/test_numerics_bounds.py`` and ``test/test_methods_cumulative.py`` check it.

Append is O(1): the knots are computed from at most ``order`` stamps at evaluation time, so a
new sample changes only the last ``order`` spans (and the phantoms after it); trim drops samples
no longer needed.
"""

from __future__ import annotations

import numpy as np

from pose_interp.core import so3
from pose_interp.core._ext import _covariance
from pose_interp.core.covariance import (
    chunked,
    cumulative_rotation_jacobians,
    nan_covariances,
    propagate,
    split_window_covariance,
    window_covariance,
)
from pose_interp.core.errors import ConfigError, NonMonotonicTimeError, NotEnoughDataError
from pose_interp.core.methods.base import Segment
from pose_interp.core.methods.bspline_basis import basis_derivatives, cumulative_from_basis
from pose_interp.core.samples import SampleBuffer

#: Accepted values of the ``order`` option of ``cumulative`` (order = degree + 1).
CUMULATIVE_ORDERS = (3, 4, 5)
#: Default order: cubic B-spline (C2).
DEFAULT_CUMULATIVE_ORDER = 4
# Initial capacity of the sample store.
_INITIAL_CAPACITY = 64
# The columns of the sample store: stamps (s), positions, quaternions, rotation increments.
_STORE_COLUMNS = {'t': ((), np.float64), 'p': ((3,), np.float64), 'q': ((4,), np.float64),
                  'w': ((3,), np.float64)}


def check_option_keys(method: str, options: dict, allowed: tuple[str, ...]) -> None:
    """Raise ``ConfigError`` naming any option the method does not know."""
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        known = ', '.join(allowed) if allowed else 'none'
        raise ConfigError(
            f'method {method} does not take option(s) {unknown} '
            f'(values {[options[k] for k in unknown]}); known: {known}')


class SampleStore:
    """
    The samples of a cumulative-form segment, in the core's ``SampleBuffer``.

    Keeps ``t`` (N,), ``p`` (N, 3), ``q`` (N, 4) and the rotation increments
    ``w[k] = log(q[k-1]^-1 q[k])`` (``w[0] = 0``), all as views of the buffer.
    ``first`` is the global index (counted from the first sample ever held) of row 0.
    """

    def __init__(self, t_s, p_xyz, q_xyzw):
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        n = t.shape[0]
        self._buf = SampleBuffer(_STORE_COLUMNS, capacity=2 * n, min_capacity=_INITIAL_CAPACITY)
        w = np.zeros((n, 3))
        q = np.asarray(q_xyzw, dtype=np.float64).reshape(n, 4)
        if n > 1:
            w[1:n] = so3.log(so3.between(q[:n - 1], q[1:n]))
        self._buf.extend(t=t, p=np.asarray(p_xyz, dtype=np.float64).reshape(n, 3), q=q, w=w)
        self.first = 0

    def __len__(self) -> int:
        return len(self._buf)

    @property
    def t(self) -> np.ndarray:
        return self._buf.view('t')

    @property
    def p(self) -> np.ndarray:
        return self._buf.view('p')

    @property
    def q(self) -> np.ndarray:
        return self._buf.view('q')

    @property
    def w(self) -> np.ndarray:
        return self._buf.view('w')

    def append(self, t_s: float, p_xyz, q_xyzw) -> None:
        buf = self._buf
        q = np.asarray(q_xyzw, dtype=np.float64).reshape(4)
        if len(buf):
            # In plain floats: numpy's per-call overheads were most of an append's cost.
            x, y, z, qw = buf.arrays['q'][buf.hi - 1].tolist()
            w = so3.log_tuple(so3.compose_tuple((-x, -y, -z, qw), q.tolist()))
        else:
            w = 0.0
        buf.append(t=float(t_s), p=np.asarray(p_xyz, dtype=np.float64).reshape(3), q=q, w=w)

    def append_after_last(self, method: str, t_s: float, p_xyz, q_xyzw) -> None:
        """
        Append one sample of a method's ``append``; it must come after the last one.

        Raises
        ------
        NonMonotonicTimeError
            ``t_s`` is not after the last stamp held (both named, with ``method``).
        """
        t = float(t_s)
        if not t > float(self.t[-1]):
            raise NonMonotonicTimeError(
                f'{method}: appended t_s={t!r} is not after the last sample '
                f't_s={float(self.t[-1])!r}')
        self.append(t, p_xyz, q_xyzw)

    def drop_front(self, count: int) -> None:
        """Forget the first ``count`` rows (clamped so that at least one row stays)."""
        count = int(min(max(count, 0), len(self) - 1))
        self._buf.drop_front(count)
        self.first += count
        if self._buf.lo > self._buf.capacity // 2:
            self._buf.compact()


def cumulative_rotation(q_base: np.ndarray, incr: np.ndarray, weights: np.ndarray,
                        n_derivatives: int = 0):
    """
    Evaluate the cumulative form on SO(3) and its body-frame derivatives.

    Parameters
    ----------
    q_base : numpy.ndarray, shape (M, 4)
        First active control rotation per query.
    incr : numpy.ndarray, shape (M, K, 3)
        Increments ``w_j = log(q_j-1^-1 q_j)`` of the active controls.
    weights : numpy.ndarray, shape (n_derivatives + 1, M, K)
        Cumulative weights ``B~_j`` and their first time derivatives.
    n_derivatives : int
        0, 1 or 2.

    Returns
    -------
    q : numpy.ndarray, shape (M, 4)
    omega : numpy.ndarray, shape (M, 3) or None
        Body angular velocity (``R^T dR/dt = hat(omega)``), if ``n_derivatives >= 1``.
    alpha : numpy.ndarray, shape (M, 3) or None
        Its time derivative, if ``n_derivatives >= 2``.

    Notes
    -----
    With ``A_j = exp(B~_j w_j)`` and ``R_j = R_j-1 A_j``, ``d A_j/dt = A_j hat(B~'_j w_j)`` (the
    axis is fixed), so ``omega_j = A_j^T omega_j-1 + B~'_j w_j`` and
    ``alpha_j = A_j^T alpha_j-1 + (A_j^T omega_j-1) x (B~'_j w_j) + B~''_j w_j``.
    """
    q = np.array(q_base, dtype=np.float64, copy=True)
    m = q.shape[0]
    omega = np.zeros((m, 3)) if n_derivatives >= 1 else None
    alpha = np.zeros((m, 3)) if n_derivatives >= 2 else None
    for j in range(incr.shape[1]):
        a = so3.exp(weights[0, :, j, None] * incr[:, j])
        q = so3.compose(q, a)
        if n_derivatives >= 1:
            a_inv = so3.inverse(a)
            delta = weights[1, :, j, None] * incr[:, j]
            rotated = so3.rotate(a_inv, omega)
            if n_derivatives >= 2:
                alpha = (so3.rotate(a_inv, alpha) + so3.cross(rotated, delta)
                         + weights[2, :, j, None] * incr[:, j])
            omega = rotated + delta
    return q, omega, alpha


class CumulativeFormSegment(Segment):
    """
    Base of the methods written in cumulative form over a window of ``K + 1`` controls.

    Subclasses set ``self._store`` (a ``SampleStore`` of the control points) and implement
    ``_window(x, n_derivatives)`` returning the stored index of each query's first active control
    ``b`` (M,) and the cumulative weights ``(n_derivatives + 1, M, K)`` of controls
    ``b+1 .. b+K``; controls past the last stored one must get weight zero.
    """

    def _controls(self, b: np.ndarray, k: int):
        n = len(self._store)
        idx = b[:, None] + np.arange(k + 1)[None, :]
        valid = idx < n
        idx = np.minimum(idx, n - 1)
        p = self._store.p[idx]
        incr_q = self._store.w[idx[:, 1:]] * valid[:, 1:, None]
        incr_p = (p[:, 1:] - p[:, :-1]) * valid[:, 1:, None]
        return self._store.q[idx[:, 0]], incr_q, p[:, 0], incr_p

    def _eval(self, t_s, n_derivatives: int):
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if len(self._store) == 1:
            m = x.shape[0]
            zeros = np.zeros((m, 3))
            return (np.repeat(self._store.p[:1], m, 0), np.repeat(self._store.q[:1], m, 0),
                    zeros, zeros, zeros, zeros.copy())
        b, weights = self._window(x, n_derivatives)
        q_base, incr_q, p_base, incr_p = self._controls(b, weights.shape[2])
        q, omega, alpha = cumulative_rotation(q_base, incr_q, weights, n_derivatives)
        p = p_base + np.einsum('mk,mkc->mc', weights[0], incr_p)
        v = np.einsum('mk,mkc->mc', weights[1], incr_p) if n_derivatives >= 1 else None
        a = np.einsum('mk,mkc->mc', weights[2], incr_p) if n_derivatives >= 2 else None
        return p, q, v, omega, a, alpha

    @property
    def t_s(self) -> np.ndarray:
        return self._store.t.copy()

    def evaluate(self, t_s):
        p, q, *_ = self._eval(t_s, 0)
        return p, q

    def velocity(self, t_s):
        _, _, v, omega, _, _ = self._eval(t_s, 1)
        return v, omega

    def acceleration(self, t_s):
        _, _, _, _, a, alpha = self._eval(t_s, 2)
        return a, alpha

    def append(self, t_s, p_xyz, q_xyzw):
        self._store.append_after_last(self.name, t_s, p_xyz, q_xyzw)

    def covariance(self, t_s, sample_cov):
        """
        First order through the method's own weights over its active controls.

        ``sum_k J_k C_k J_k^T`` (``core.covariance``), exact Jacobians of the cumulative form
        (no truncation: the controls outside the window have no influence).

        Positions ``p(t) = sum_k B_k p_k`` (``B_k`` the basis weights: the differences of the
        cumulative ones); rotations ``cumulative_rotation_jacobians``. An interpolating method
        returns a sample's covariance as given at its stamp.
        """
        return propagate(self, t_s, sample_cov, self._covariance_at)

    def _checks_controls(self) -> bool:
        """Whether the controls may not be the stored samples (a subclass's own controls)."""
        return type(self)._controls is not CumulativeFormSegment._controls

    def _covariance_at(self, x: np.ndarray, cov: np.ndarray) -> np.ndarray:
        st = self._store
        n = len(st)
        m = x.shape[0]
        b, cum = self._window(x, 0)
        cum = cum[0]
        k = cum.shape[1]
        idx = b[:, None] + np.arange(k + 1)[None, :]
        valid = idx < n
        idx = np.minimum(idx, n - 1)
        odd = np.zeros(m, dtype=bool)
        if self._checks_controls():
            # A subclass with controls of its own (phantom controls past the ends, a window
            # index counted from the first sample ever held): the analytic path holds where its
            # controls are stored samples (checked, with either count of the index); the
            # stamps near an end whose controls are not go through a local rebuild, any other
            # gets NaN rather than a wrong answer.
            idx, valid, odd = self._stored_controls(b, k)
        if getattr(self, '_cov_rebuild_all', False):  # the tests of the rebuild path
            odd = np.ones(m, dtype=bool)
        fine = np.flatnonzero(~odd)
        out = nan_covariances(m)
        if fine.size:
            numpy = getattr(self, '_cov_numpy', False)  # the tests of the compiled path
            part = self._controls_covariance_reference if numpy else self._controls_covariance
            out[fine] = part(cum[fine], valid[fine], idx[fine], cov)
        width = min(self._cov_rebuild_samples, n) - 4
        near = odd & ((x <= st.t[width]) | (x >= st.t[n - 1 - width]))
        if np.any(near):
            out[near] = self._rebuilt_covariance(x[near], cov)
        return out

    def _controls_covariance(self, cum, valid, idx, cov) -> np.ndarray:
        """
        ``sum_k J_k C_k J_k^T`` over stored controls, compiled (``_ext/covariance.c``, no GIL).

        ``cum`` ``(M, K)`` cumulative weights, ``valid`` ``(M, K + 1)`` whether each control
        exists, ``idx`` ``(M, K + 1)`` their rows, ``cov`` ``(N, 6, 6)``.
        """
        st = self._store
        out = np.empty((cum.shape[0], 6, 6))
        _covariance.cumulative_many(st.q, st.w, cov, idx.astype(np.int64),
                                    valid.astype(np.int64), np.ascontiguousarray(cum), out)
        return out

    def _controls_covariance_reference(self, cum, valid, idx, cov) -> np.ndarray:
        """``_controls_covariance`` in numpy, as before it was compiled (the tests compare)."""
        st = self._store
        k = cum.shape[1]

        def part(z):
            cz, vz, iz = cum[z], valid[z], idx[z]
            w = np.empty((cz.shape[0], k + 1))
            w[:, 0] = 1.0 - cz[:, 0]
            w[:, 1:k] = cz[:, :k - 1] - cz[:, 1:]
            w[:, k] = cz[:, k - 1]
            incr = st.w[iz[:, 1:]] * vz[:, 1:, None]
            rot = cumulative_rotation_jacobians(st.q[iz], incr, cz, vz[:, 1:])
            rot[~vz] = 0.0
            return split_window_covariance(w * vz, rot, cov[iz])

        return chunked(cum.shape[0], part)

    def _stored_controls(self, b: np.ndarray, k: int):
        """
        Rows ``(M, K + 1)`` of each stamp's controls among the stored samples.

        With their validity and the stamps whose controls are not stored samples (as the
        subclass's ``_controls`` gives them, compared exactly).
        """
        st = self._store
        n = len(st)
        q_base, incr_q, p_base, incr_p = self._controls(b, k)
        best = None
        for start in (b, b - st.first):
            rows = start[:, None] + np.arange(k + 1)[None, :]
            valid = rows < n
            inside = rows[:, 0] >= 0
            idx = np.clip(rows, 0, n - 1)
            pc = st.p[idx]
            same = (inside & np.all(st.q[idx[:, 0]] == q_base, axis=1)
                    & np.all(pc[:, 0] == p_base, axis=1)
                    & np.all(st.w[idx[:, 1:]] * valid[:, 1:, None] == incr_q, axis=(1, 2))
                    & np.all((pc[:, 1:] - pc[:, :-1]) * valid[:, 1:, None] == incr_p,
                             axis=(1, 2)))
            if best is None or np.sum(same) > np.sum(best[2]):
                best = (idx, valid, same)
        idx, valid, same = best
        return idx, valid, ~same

    #: Samples a local rebuild takes for ``_rebuilt_covariance`` (from the nearer end).
    _cov_rebuild_samples = 16

    def _rebuild_options(self) -> dict:
        """The options that rebuild this segment's curve from its samples (``order``)."""
        order = getattr(self, 'order', None)
        return {} if order is None else {'order': order}

    def _rebuilt_covariance(self, x: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """
        First order through a local rebuild: a numerical Jacobian near the run's ends.

        For stamps whose active controls are not all stored samples: the curve is rebuilt from
        the ``_cov_rebuild_samples`` samples at the nearer end (the ends' construction sees
        only those) with each coordinate of each sample perturbed by +-1e-6 (central
        differences), ``12 K`` rebuilds per call and end.
        """
        st = self._store
        n = len(st)
        width = min(self._cov_rebuild_samples, n)
        out = np.empty((x.shape[0], 6, 6))
        at_end = x > 0.5 * (st.t[0] + st.t[-1])
        for end in (False, True):
            sel = np.flatnonzero(at_end == end)
            if not sel.size:
                continue
            lo = n - width if end else 0
            t, p, q = st.t[lo:lo + width], st.p[lo:lo + width], st.q[lo:lo + width]
            xs = x[sel]
            _, q_nom = type(self)(t, p, q, **self._rebuild_options()).evaluate(xs)
            jac = np.zeros((sel.size, width, 6, 6))
            h = 1e-6
            for j in range(width):
                for a in range(6):
                    res = []
                    for sign in (h, -h):
                        pp, qq = p.copy(), q.copy()
                        if a < 3:
                            pp[j, a] += sign
                        else:
                            qq[j] = so3.compose(so3.exp(sign * np.eye(3)[a - 3]), q[j])
                            qq = so3.make_continuous(qq)
                        res.append(type(self)(t, pp, qq, **self._rebuild_options()).evaluate(xs))
                    jac[:, j, :3, a] = (res[0][0] - res[1][0]) / (2.0 * h)
                    jac[:, j, 3:, a] = so3.log(so3.compose(res[0][1], so3.inverse(res[1][1]))
                                               ) / (2.0 * h)
            out[sel] = window_covariance(
                jac, np.broadcast_to(cov[lo:lo + width], (sel.size, width, 6, 6)))
        return out

    #: Samples kept before the span of ``before_s`` on trim (subclasses widen it if needed).
    _trim_margin = 4

    def trim(self, before_s):
        t = self._store.t
        k = int(np.searchsorted(t, float(before_s), side='right')) - 1
        self._store.drop_front(k - self._trim_margin)


class CumulativeSegment(CumulativeFormSegment):
    """
    Clamped non-uniform B-spline in cumulative form with the samples as control points.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing float seconds, ``N >= 1``.
    p_xyz : numpy.ndarray, shape (N, 3)
    q_xyzw : numpy.ndarray, shape (N, 4)
        Unit, sign-continuous quaternions.
    order : int, optional
        B-spline order 3, 4 or 5 (degree 2, 3, 4; continuity C1, C2, C3). Default 4.

    Notes
    -----
    Approximating: the curve passes through the first and the last sample only. Velocity and
    acceleration are analytic (chain rule of the cumulative form), continuous for order >= 4;
    for order 3 the acceleration is piecewise (it jumps at the knots).
    """

    name = 'cumulative'
    interpolating = False

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        check_option_keys(self.name, options, ('order',))
        order = options.get('order', DEFAULT_CUMULATIVE_ORDER)
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) \
                or int(order) not in CUMULATIVE_ORDERS:
            raise ConfigError(
                f'method cumulative: option order={order!r} must be one of {CUMULATIVE_ORDERS} '
                '(B-spline order = degree + 1: 3 quadratic, 4 cubic, 5 quartic)')
        self.order = int(order)
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if t.shape[0] < 1:
            raise NotEnoughDataError('method cumulative needs at least 1 sample, got 0')
        self._store = SampleStore(t, p_xyz, q_xyzw)
        self._trim_margin = 2 * self.order + 1
        # The first two samples ever held carry the phantom controls before the start (kept
        # through trims; set once a second sample is there).
        self._head = None
        self._set_head()

    def _set_head(self) -> None:
        st = self._store
        if self._head is None and st.first == 0 and len(st) >= 2:
            self._head = (float(st.t[0]), float(st.t[1] - st.t[0]), st.p[0].copy(),
                          st.p[1] - st.p[0], st.q[0].copy(), st.w[1].copy())

    def append(self, t_s, p_xyz, q_xyzw):
        self._store.append_after_last(self.name, t_s, p_xyz, q_xyzw)
        self._set_head()

    def _stamps(self, g: np.ndarray) -> np.ndarray:
        """Stamps at global indices ``g``, phantoms continuing the end intervals beyond."""
        st = self._store
        last = st.first + len(st) - 1
        t0, h0 = self._head[0], self._head[1]
        out = st.t[np.clip(g - st.first, 0, len(st) - 1)]
        out = np.where(g < 0, t0 + g * h0, out)
        return np.where(g > last, st.t[-1] + (g - last) * (st.t[-1] - st.t[-2]), out)

    def _knots(self, g: np.ndarray, degree: int) -> np.ndarray:
        """Knot ``g``: de Boor's average of the stamps ``g - degree .. g - 1`` (phantoms too)."""
        cols = g[..., None] - degree + np.arange(degree)
        return self._stamps(cols).mean(axis=-1)

    def _window(self, x, n_derivatives):
        store = self._store
        degree = self.order - 1
        # Span s (global) with tau_s <= x < tau_s+1. For x in the sample bracket
        # [t_i, t_i+1) the averaging knots give tau_i+1 <= x < tau_i+d+1, so counting the
        # candidates tau_i+2 .. tau_i+d that are <= x finds s without touching the others.
        i = np.clip(np.searchsorted(store.t, x, side='right') - 1, 0, len(store) - 1)
        gi = i + store.first
        s = gi + 1
        for c in range(2, degree + 1):
            s = s + (self._knots(gi + c, degree) <= x)
        cols = s[:, None] - degree + 1 + np.arange(2 * degree)[None, :]
        local = self._knots(cols, degree)
        basis = basis_derivatives(local, x, degree, n_derivatives)
        cum = cumulative_from_basis(basis)[:, :, 1:]
        return s - degree, cum

    def covariance_one(self, t_s: float, sample_cov):
        """
        ``covariance`` at one time: the window in plain Python where it can be.

        Inside the run (controls that are stored samples) ``_window_one`` and the compiled sum;
        near the ends (phantom controls) through the array path.
        """
        st = self._store
        if sample_cov is None or len(st) < 2 or self._head is None:
            return super().covariance_one(t_s, sample_cov)
        x = float(t_s)
        b, cum = self._window_one(x)
        k = len(cum)
        lo = b - st.first
        if b < 0 or lo < 0 or lo + k > len(st) - 1:
            return super().covariance_one(t_s, sample_cov)
        out = np.empty((1, 6, 6))
        _covariance.cumulative_many(st.q, st.w, np.ascontiguousarray(sample_cov, np.float64),
                                    lo + np.arange(k + 1, dtype=np.int64)[None],
                                    np.ones((1, k + 1), dtype=np.int64), np.array([cum]), out)
        return out[0]

    def _window_one(self, x: float) -> tuple[int, list]:
        """``_window`` at one time, order 0, in plain Python (the same operations)."""
        st = self._store
        t = st.t
        n = len(st)
        degree = self.order - 1
        first, last = st.first, st.first + n - 1
        t0, h0 = self._head[0], self._head[1]
        t_last, h_last = float(t[-1]), float(t[-1] - t[-2])

        def stamp(g):
            if g < 0:
                return t0 + g * h0
            if g > last:
                return t_last + (g - last) * h_last
            return float(t[min(max(g - first, 0), n - 1)])

        def knot(g):
            total = 0.0
            for c in range(degree):
                total += stamp(g - degree + c)
            return total / degree

        i = min(max(int(np.searchsorted(t, x, side='right')) - 1, 0), n - 1)
        gi = i + first
        s = gi + 1
        for c in range(2, degree + 1):
            s += knot(gi + c) <= x
        kn = [knot(s - degree + 1 + j) for j in range(2 * degree)]
        # Cox-de Boor (bspline_basis.basis_derivatives' values, in its order of operations)
        left = [None] + [x - kn[degree - j] for j in range(1, degree + 1)]
        right = [None] + [kn[degree - 1 + j] - x for j in range(1, degree + 1)]
        ndu = [[0.0] * (degree + 1) for _ in range(degree + 1)]
        ndu[0][0] = 1.0
        for j in range(1, degree + 1):
            saved = 0.0
            for r in range(j):
                ndu[j][r] = right[r + 1] + left[j - r]
                temp = ndu[r][j - 1] / ndu[j][r] if ndu[j][r] != 0.0 else 0.0
                ndu[r][j] = saved + right[r + 1] * temp
                saved = left[j - r] * temp
            ndu[j][j] = saved
        basis = [ndu[j][degree] for j in range(degree + 1)]
        cum = []
        tail = 0.0
        for j in range(degree, 0, -1):
            tail += basis[j]
            cum.append(tail)
        return s - degree, cum[::-1]

    def _controls(self, b: np.ndarray, k: int):
        # b: global index of the first active control, negative before the start. Phantom
        # controls continue the first and the last interval at their rate (positions on the
        # line, rotations at the constant rate), so a constant velocity is one at the ends too.
        st = self._store
        last = st.first + len(st) - 1
        _, _, p0, dp0, q0, w0 = self._head
        g = b[:, None] + np.arange(k + 1)[None, :]
        idx = np.clip(g - st.first, 0, len(st) - 1)
        before, after = g < 0, g > last
        p = st.p[idx]
        p = np.where(before[..., None], p0 + g[..., None] * dp0, p)
        dp_end = st.p[-1] - st.p[-2]
        p = np.where(after[..., None], st.p[-1] + (g - last)[..., None] * dp_end, p)
        w = st.w[idx]
        w = np.where((g <= 0)[..., None], w0, w)
        w = np.where(after[..., None], st.w[-1], w)
        gb = g[:, 0]
        q_base = st.q[idx[:, 0]]
        lead = gb < 0
        if np.any(lead):
            q_base[lead] = so3.compose(np.repeat(q0[None], int(lead.sum()), 0),
                                       so3.exp(gb[lead, None] * w0))
        tail = gb > last
        if np.any(tail):
            q_base[tail] = so3.compose(np.repeat(st.q[-1:], int(tail.sum()), 0),
                                       so3.exp((gb[tail] - last)[:, None] * st.w[-1]))
        return q_base, w[:, 1:], p[:, 0], p[:, 1:] - p[:, :-1]
