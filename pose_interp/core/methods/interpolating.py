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
    band factorisation; they contract by about the rotation per interval (0.005 at 200 Hz, 0.05
    at 20 Hz), so 3 to 5 steps on high-rate recordings. Where a step shrinks by less than
    ``CHORD_NEWTON_RATIO`` (0.08: rough motion, e.g. 0.09 rad between samples contracts by 0.13
    a step and needed 14 steps), grows by more than ``CHORD_MAX_RATIO`` or the
    ``CHORD_MAX_STEPS`` run out, the compiled Newton finishes the solve from where the chord
    stopped: fresh Jacobians of every row in closed form (the SO(3) right Jacobian of each
    factor, no finite differences), a band LU of the whole run (kl = ku = 8 on the scalar
    unknowns), chord steps on that factorisation while they contract by ``CHORD_MAX_RATIO``,
    large steps checked and halved as the reference's; two or three steps on the rough case.
    The numpy reference (``interpolating_reference.solve_rotation``) is on no user path; the
    tests hold the compiled Newton to it (``test/test_spline_newton.py``).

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
    Translation is one dense solve. Rotation: Jacobian blocks by forward differences, fresh for
    the last ``WINDOW_FRESH_ROWS`` rows and kept from earlier appends for the older ones (their
    point has moved by less than ~1e-4 rad since), band LU, chord steps from a warm start (the
    previous correction): 2 steps on 100-200 Hz motion, 3 to 5 at 10 Hz. A window iteration that
    leaves its basin (rotations near pi between samples) falls back to the batch solve. With
    fewer than ``APPEND_WINDOW + 3`` samples an append re-solves everything (exactly the batch
    result). How far an appended spline is from a batch build of the same samples is measured
    by ``test/test_spline_interpolating.py``.

Where the work is done
    The state of a run (the solved differences: 6 doubles per sample) and every hot path (build,
    append, trim, evaluation, derivatives) are the compiled ``pose_interp.core._ext._spline.
    State`` (C, built by ``setup.py``; see ``docs/speed.md`` for why C and how fast). It reads
    the samples from columns it does not own: inside a ``PoseSpline`` those of the spline's
    ``SampleBuffer`` (``on_samples``: int64 stamps, read as the spline converts them, so each
    sample is held once: 64 bytes of sample and 48 of differences), for a segment built from
    arrays a buffer of its own. The per-interval basis, relative rotations and
    evaluation coefficients are recomputed from the knots when needed rather than stored, so
    memory follows the samples held. ``interpolating_reference`` is the plain numpy version of
    the same method that the tests hold the compiled one to.

Derivatives (chain rule of the cumulative form): ``v = dp/dt`` in the parent frame; with
``R = A E_1 E_2 E_3``, ``E_k = exp(b_k(t) w_k)``, body angular velocity
``omega = E_3^T (E_2^T b1' w_1 + b2' w_2) + b3' w_3`` and its derivative, term by term
``alpha_k = E_k^T alpha_{k-1} - (b_k' w_k) x (E_k^T omega_{k-1}) + b_k'' w_k``.
"""

from __future__ import annotations

import numpy as np

from pose_interp.core._ext import _covariance, _spline
from pose_interp.core.covariance import (
    at_sample_stamps,
    chunked,
    has_covariance,
    nan_covariances,
    split_window_covariance,
    split_window_covariance_one,
    transported_rotation_jacobians,
    transported_rotation_jacobians_one,
)
from pose_interp.core.errors import ConfigError, ConvergenceError, NotEnoughDataError
from pose_interp.core.methods.base import Segment
from pose_interp.core.samples import SampleBuffer

#: Differences re-solved per append (the rest stay fixed); 20 matched batch builds to 5e-12.
APPEND_WINDOW = 20
#: The compiled solver's constants (defined once, in ``_ext/spline.c``):
#: chord and window steps below ``GN_STEP_TOL_RAD`` (rad) end the iteration; chord iterations
#: also stop once the error they leave, estimated from the contraction of the last two steps, is
#: below ``GN_CHORD_STOP`` (rad); an append's chord step that shrinks by less than
#: ``CHORD_REFRESH_RATIO`` takes a fresh Jacobian of every row; a window step larger than
#: ``WINDOW_DIVERGED_RAD`` means the iteration left its basin (the append re-solves the run);
#: the batch chord hands over to Newton after a step that grows by more than
#: ``CHORD_MAX_RATIO`` of the previous one, shrinks by less than ``CHORD_NEWTON_RATIO``, or after
#: ``CHORD_MAX_STEPS`` steps; ``WINDOW_FD_STEP_RAD`` is the forward
#: difference step of the window's Jacobian (a power of two near sqrt(eps)); the last
#: ``WINDOW_FRESH_ROWS`` rows of the window get fresh Jacobian blocks on every append.
GN_STEP_TOL_RAD = _spline.GN_STEP_TOL_RAD
GN_CHORD_STOP = _spline.GN_CHORD_STOP
CHORD_REFRESH_RATIO = _spline.CHORD_REFRESH_RATIO
WINDOW_DIVERGED_RAD = _spline.WINDOW_DIVERGED_RAD
GN_MAX_ITERATIONS = _spline.GN_MAX_ITERATIONS
CHORD_MAX_RATIO = _spline.CHORD_MAX_RATIO
CHORD_MAX_STEPS = _spline.CHORD_MAX_STEPS
CHORD_NEWTON_RATIO = _spline.CHORD_NEWTON_RATIO
WINDOW_FD_STEP_RAD = _spline.WINDOW_FD_STEP_RAD
WINDOW_FRESH_ROWS = _spline.WINDOW_FRESH_ROWS
#: Where the batch chord stalls, Newton (fresh forward-difference Jacobians of the whole run,
#: band LU) finishes it: at most ``NEWTON_MAX_STEPS`` steps; a step larger than
#: ``NEWTON_CHECK_STEP_RAD`` (rad) must lower the largest residual, else it is halved (at most
#: ``NEWTON_MAX_HALVINGS`` times), as the reference's Newton does.
NEWTON_MAX_STEPS = _spline.NEWTON_MAX_STEPS
NEWTON_CHECK_STEP_RAD = _spline.NEWTON_CHECK_STEP_RAD
NEWTON_MAX_HALVINGS = _spline.NEWTON_MAX_HALVINGS
#: ``trim`` compacts the state once the dead samples reach ``1 / SLACK_DIV`` of the held ones
#: (and at least a quarter of ``COMPACT_MIN``), and its arrays grow and shrink by that fraction,
#: so memory stays near ``1 + 1 / SLACK_DIV`` (1.06) times the 48 bytes of a sample's
#: differences (the samples themselves are the owner's columns').
COMPACT_MIN = _spline.COMPACT_MIN
SLACK_DIV = _spline.SLACK_DIV

# The columns of a segment built from arrays (float seconds: what it is given).
_OWN_COLUMNS = {'t': ((), np.float64), 'p': ((3,), np.float64), 'q': ((4,), np.float64)}

#: Samples on each side of a bracket whose weights ``covariance`` takes (a window of
#: ``2 COVARIANCE_HALF_WINDOW``): a not-a-knot spline's weight of sample ``i + j`` in bracket
#: ``[t_i, t_i+1]`` decays by ``2 - sqrt(3) = 0.27`` per sample, so the samples left out weigh
#: below 0.27^6 = 4e-4; measured against the whole run's weights the variance changes by 1.2e-4
#: (uniform stamps) to 2.5e-4 (spacings jittered by 30 %) of itself (docs/methods.md).
COVARIANCE_HALF_WINDOW = 6
#: A sample without a covariance inside the window is left out if its weight is below this
#: (its share of the variance below 4e-4 of one sample's); a larger one makes the answer NaN.
COVARIANCE_SKIP_WEIGHT = 0.02
#: Brackets whose weight polynomials ``covariance`` keeps (least recently used dropped).
COVARIANCE_CACHE = 256

def not_a_knot_weights(tw: np.ndarray, j: np.ndarray) -> np.ndarray:
    """
    The not-a-knot cubic spline's weights on interval ``j`` of windows of stamps ``tw``.

    Parameters
    ----------
    tw : numpy.ndarray, shape (B, K)
        Strictly increasing stamps per window, ``K >= 2``.
    j : numpy.ndarray, shape (B,)
        The interval ``[tw_j, tw_j+1]`` asked, per window.

    Returns
    -------
    numpy.ndarray, shape (B, 4, K)
        ``c`` with the weight of sample ``k`` at ``t`` ``sum_m c[m, k] (t - tw_j)^(3 - m)``.

    Notes
    -----
    The slopes ``s`` at the knots solve, for the data ``y = I``, the C2 rows
    ``h_k s_k-1 + 2 (h_k-1 + h_k) s_k + h_k-1 s_k+1 = 3 (h_k d_k-1 + h_k-1 d_k)`` (``d`` the
    chord slopes) and the not-a-knot end rows (a third derivative without jump at the second
    and the last-but-one knot), as scipy's ``CubicSpline``; ``K = 2`` is the chord and ``K = 3``
    the parabola. One batched dense solve for all the windows.
    """
    b, k = tw.shape
    rows = np.arange(b)
    h = np.diff(tw, axis=1)
    eye = np.eye(k)
    d = (eye[None, 1:] - eye[None, :-1]) / h[:, :, None]  # chord slopes (B, K-1, K)
    if k == 2:
        s = np.broadcast_to(d[:, :1], (b, 2, 2))
    elif k == 3:
        # the parabola: s_0 = d_0 - h_0 c, s_1 = d_0 + h_0 c, s_2 = d_1 + h_1 c, c its curvature
        c = (d[:, 1] - d[:, 0]) / (h[:, :1] + h[:, 1:])
        s = np.stack([d[:, 0] - h[:, :1] * c, d[:, 0] + h[:, :1] * c, d[:, 1] + h[:, 1:] * c],
                     axis=1)
    else:
        a = np.zeros((b, k, k))
        r = np.zeros((b, k, k))
        ix = np.arange(1, k - 1)
        a[:, ix, ix - 1] = h[:, 1:]
        a[:, ix, ix] = 2.0 * (h[:, :-1] + h[:, 1:])
        a[:, ix, ix + 1] = h[:, :-1]
        r[:, 1:-1] = 3.0 * (h[:, 1:, None] * d[:, :-1] + h[:, :-1, None] * d[:, 1:])
        h0, h1 = h[:, 0], h[:, 1]
        a[:, 0, 0] = h1
        a[:, 0, 1] = h0 + h1
        r[:, 0] = (((h0 + 2.0 * (h0 + h1)) * h1)[:, None] * d[:, 0]
                   + (h0 * h0)[:, None] * d[:, 1]) / (h0 + h1)[:, None]
        hn, hm = h[:, -1], h[:, -2]
        a[:, -1, -1] = hm
        a[:, -1, -2] = hn + hm
        r[:, -1] = ((hn * hn)[:, None] * d[:, -2]
                    + ((2.0 * (hn + hm) + hn) * hm)[:, None] * d[:, -1]) / (hn + hm)[:, None]
        s = np.linalg.solve(a, r)
    hj = h[rows, j][:, None]
    s0, s1 = s[rows, j], s[rows, j + 1]
    dj = d[rows, j]
    out = np.empty((b, 4, k))
    out[:, 3] = eye[j]
    out[:, 2] = s0
    out[:, 1] = (3.0 * dj - 2.0 * s0 - s1) / hj
    out[:, 0] = (s0 + s1 - 2.0 * dj) / (hj * hj)
    return out



def not_a_knot_weights_one(tw, j: int) -> list:
    """
    ``not_a_knot_weights`` of one window in plain floats: 4 lists of ``K`` coefficients.

    ``tw``: ``K >= 2`` increasing floats; ``j``: the interval. The same rows as the batched
    solve, but only the two slopes the interval needs: row ``r`` of ``S = A^-1 R`` is
    ``y^T R`` with ``A^T y = e_r`` (``A`` tridiagonal, the not-a-knot rows included; ``R``
    three entries a row), two O(K) solves on one elimination of ``A^T`` instead of a dense
    solve for ``K`` right-hand sides.
    """
    k = len(tw)
    h = [b - a for a, b in zip(tw, tw[1:])]
    ih = [1.0 / v for v in h]
    if k == 2:
        s0 = s1 = [-ih[0], ih[0]]
    elif k == 3:
        h0, h1 = h
        c0 = (0.0 - -ih[0]) / (h0 + h1)
        c1 = (-ih[1] - ih[0]) / (h0 + h1)
        c2 = (ih[1] - 0.0) / (h0 + h1)
        rows = ([-ih[0] - h0 * c0, ih[0] - h0 * c1, 0.0 - h0 * c2],
                [-ih[0] + h0 * c0, ih[0] + h0 * c1, 0.0 + h0 * c2],
                [0.0 + h1 * c0, -ih[1] + h1 * c1, ih[1] + h1 * c2])
        s0, s1 = rows[j], rows[j + 1]
    else:
        # R's rows as (first column, three values): the C2 rows 3 (h_m d_m-1 + h_m-1 d_m) and
        # the not-a-knot end rows, with d_m = (e_m+1 - e_m) / h_m as the batched solve has it
        h0, h1, hm, hn = h[0], h[1], h[-2], h[-1]
        a0, b0, g0 = (h0 + 2.0 * (h0 + h1)) * h1, h0 * h0, h0 + h1
        an, bn, gn = hn * hn, (2.0 * (hn + hm) + hn) * hm, hn + hm
        r_rows = [(0, (a0 * -ih[0]) / g0, (a0 * ih[0] + b0 * -ih[1]) / g0, (b0 * ih[1]) / g0)]
        for m in range(1, k - 1):
            r_rows.append((m - 1, 3.0 * (h[m] * -ih[m - 1]),
                           3.0 * (h[m] * ih[m - 1] + h[m - 1] * -ih[m]),
                           3.0 * (h[m - 1] * ih[m])))
        r_rows.append((k - 3, (an * -ih[-2]) / gn, (an * ih[-2] + bn * -ih[-1]) / gn,
                       (bn * ih[-1]) / gn))
        # A^T: sub[m] = A[m-1, m], diag[m] = A[m, m], sup[m] = A[m+1, m]
        diag = [h1] + [2.0 * (h[m - 1] + h[m]) for m in range(1, k - 1)] + [hm]
        sub = [0.0, h0 + h1] + [h[m - 2] for m in range(2, k)]
        sup = [h[m + 1] for m in range(0, k - 2)] + [hn + hm, 0.0]
        # elimination (Thomas): the pivots and the multipliers, once for both solves
        piv = [diag[0]]
        mul = [0.0]
        for m in range(1, k):
            f = sub[m] / piv[m - 1]
            mul.append(f)
            piv.append(diag[m] - f * sup[m - 1])
        out_rows = []
        for r in (j, j + 1):
            z = [0.0] * k
            z[r] = 1.0
            for m in range(r + 1, k):
                z[m] = -mul[m] * z[m - 1]
            y = [0.0] * k
            y[k - 1] = z[k - 1] / piv[k - 1]
            for m in range(k - 2, -1, -1):
                y[m] = (z[m] - sup[m] * y[m + 1]) / piv[m]
            srow = [0.0] * k
            for ym, (c, v0, v1, v2) in zip(y, r_rows):
                srow[c] += ym * v0
                srow[c + 1] += ym * v1
                srow[c + 2] += ym * v2
            out_rows.append(srow)
        s0, s1 = out_rows
    hj, ij = h[j], ih[j]
    dj = [0.0] * k
    dj[j], dj[j + 1] = -ij, ij
    e = [0.0] * k
    e[j] = 1.0
    return [[(a + b - 2.0 * d) / (hj * hj) for a, b, d in zip(s0, s1, dj)],
            [(3.0 * d - 2.0 * a - b) / hj for a, b, d in zip(s0, s1, dj)],
            list(s0), e]

# Result codes of ``State.build`` and ``State.append``.
_DONE_WINDOW, _NEEDS_GN, _SINGULAR = _spline.DONE_WINDOW, _spline.NEEDS_GN, _spline.SINGULAR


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

    Attributes
    ----------
    batch_resolves : int
        Appends whose window iteration failed (rotations near pi between samples) and that
        re-solved the whole run instead.
    """

    name = 'spline'
    interpolating = True
    #: ``PoseSpline`` builds it with ``on_samples`` (the run's rows of its own buffer), tells it
    #: with ``rebind`` when that buffer moved its rows, and keeps the rows before ``first_row``.
    shares_samples = True

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        t = np.ascontiguousarray(t_s, dtype=np.float64)
        n = t.shape[0]
        if n < 2:
            raise NotEnoughDataError(f'method spline needs at least 2 samples, got {n}')
        buf = SampleBuffer(_OWN_COLUMNS, capacity=n + n // SLACK_DIV + 16)
        buf.extend(t=t, p=p_xyz, q=q_xyzw)
        self._own = True
        self._start(buf, buf.lo, n, 0, options)

    @classmethod
    def on_samples(cls, buf: SampleBuffer, lo: int, hi: int, origin_ns: int, **options):
        """
        The segment of rows ``lo .. hi - 1`` of ``buf`` (a ``PoseSpline``'s: int64 ``'t'``).

        It reads them there (stamps as ``(t - origin_ns) / 1e9``) and holds no copy: the buffer
        must keep them (from ``first_row`` on) and ``rebind`` must follow its moves. ``append``
        then takes the buffer's next row.
        """
        if hi - lo < 2:
            raise NotEnoughDataError(f'method spline needs at least 2 samples, got {hi - lo}')
        self = cls.__new__(cls)
        self._own = False
        self._start(buf, lo, hi - lo, int(origin_ns), options)
        return self

    def _start(self, buf, row0, n, origin_ns, options):
        window = options.pop('append_window', APPEND_WINDOW)
        chord_steps = options.pop('_chord_steps', CHORD_MAX_STEPS)
        if options:
            raise ConfigError(f'method spline takes only append_window, got {sorted(options)}')
        if not isinstance(window, (int, np.integer)) or window < 8:
            raise ConfigError(f'append_window must be an int >= 8, got {window!r}')
        self._window = int(window)
        self._buf = buf
        self._origin_ns = origin_ns
        a = buf.arrays
        self._bound = a['p']
        self._state = _spline.State(a['t'], a['p'], a['q'], row0, n, origin_ns, self._window)
        self.batch_resolves = 0
        self._settle(self._state.build(chord_steps))

    @property
    def first_row(self) -> int:
        """The buffer row of the oldest sample the state still reads (older ones may go)."""
        return self._state.row0

    def rebind(self, shift: int) -> None:
        """The buffer's rows moved ``shift`` rows to the front (into new arrays, maybe)."""
        a = self._buf.arrays
        if a['p'] is not self._bound:
            self._state.bind(a['t'], a['p'], a['q'], self._state.row0 - shift)
            self._bound = a['p']

    def _settle(self, code: int) -> None:
        """Turn a batch solve's failure into an error naming it."""
        state = self._state
        if code == _SINGULAR:
            raise ConvergenceError(
                f'spline linear system is singular (samples {state.n})')
        if code == _NEEDS_GN:
            raise ConvergenceError(
                f'spline rotation solve: Newton did not converge in {NEWTON_MAX_STEPS} steps '
                f'(samples {state.n})')

    @property
    def newton_solves(self) -> int:
        """Batch solves (build or re-solve) whose chord stalled and that Newton finished."""
        return self._state.newton[0]

    # ------------------------------------------------------------------ Segment API

    @property
    def t_s(self) -> np.ndarray:
        state = self._state
        out = np.empty(state.n - state.lo)
        state.read('t', state.lo, out)
        return out

    @property
    def n_samples(self) -> int:
        return self._state.n - self._state.lo

    @property
    def nbytes(self) -> int:
        """
        Bytes the compiled state holds (differences, window scratch).

        With its own buffer (built from arrays) that buffer too; on a ``PoseSpline``'s the
        samples are the spline's (it counts them).
        """
        own = sum(a.nbytes for a in self._buf.arrays.values()) if self._own else 0
        return self._state.nbytes + own

    def _eval(self, t_s, order):
        x = np.ascontiguousarray(t_s, dtype=np.float64)
        m = x.shape[0]
        outs = [np.empty((m, 3)), np.empty((m, 4))]
        outs += [np.empty((m, 3)) for _ in range(2 * order)]
        self._state.evaluate(x, order, *outs, *([None] * (6 - len(outs))))
        return outs

    def evaluate(self, t_s):
        x = np.ascontiguousarray(t_s, dtype=np.float64)
        p = np.empty((x.shape[0], 3))
        q = np.empty((x.shape[0], 4))
        self._state.evaluate(x, 0, p, q, None, None, None, None)
        return p, q

    def velocity(self, t_s):
        _, _, v, w = self._eval(t_s, 1)
        return v, w

    def acceleration(self, t_s):
        *_, a, al = self._eval(t_s, 2)
        return a, al

    def evaluate_one(self, t_s: float):
        """Scalar fast path: ``(p (3-tuple), q (4-tuple))``."""
        return self._state.one(t_s)

    def append(self, t_s, p_xyz, q_xyzw):
        if self._own:
            self.rebind(self._buf.append(t=t_s, p=p_xyz, q=q_xyzw))
        # else: PoseSpline wrote the row into its buffer (and rebound us) before this call
        code = self._state.append()
        if code != _DONE_WINDOW:
            if self._state.n > self._window + 2:
                self.batch_resolves += 1
            self._settle(code)

    def trim(self, before_s):
        self._state.trim(before_s)
        if self._own:
            buf = self._buf
            buf.drop_front(self._state.row0 - buf.lo)

    def _bracket_weights(self, t, brackets: np.ndarray, lo: np.ndarray,
                         width: int) -> np.ndarray:
        """
        Weight polynomials ``(B, 4, width)`` of samples ``lo .. lo + width - 1`` on brackets.

        ``w_k(t) = sum_m c[m, k] (t - t_i)^(3 - m)``: the not-a-knot cubic through the window's
        stamps with the identity as data (the translation is linear in the samples,
        ``p(t) = sum_k w_k(t) p_k``, and it is scipy's not-a-knot ``CubicSpline``). Cached per
        window (its stamps never change), so a bracket asked again pays nothing.
        """
        cache = self.__dict__.setdefault('_cov_cache', {})
        keys = [(float(t[a]), float(t[a + width - 1]), width, int(b) - int(a))
                for a, b in zip(lo.tolist(), brackets.tolist())]
        out = np.empty((len(keys), 4, width))
        todo = []
        for j, key in enumerate(keys):
            coef = cache.get(key)
            if coef is None:
                todo.append(j)
            else:
                out[j] = coef
        if todo:
            rows = np.array(todo)
            out[rows] = not_a_knot_weights(t[lo[rows, None] + np.arange(width)[None, :]],
                                           brackets[rows] - lo[rows])
            if len(todo) <= COVARIANCE_CACHE:
                while len(cache) + len(todo) > COVARIANCE_CACHE:
                    cache.pop(next(iter(cache)))
                for j in todo:
                    cache[keys[j]] = out[j].copy()  # not a view pinning the batch
        return out

    def _bracket_one(self, x: float) -> int:
        """``searchsorted(t_s, x, 'right') - 1`` clipped to ``[0, n - 2]``, by bisection."""
        state = self._state
        lo, n, row0 = state.lo, state.n, state.row0
        k = _covariance.bisect(self._buf.arrays['t'], x, row0 + lo, row0 + n, self._origin_ns)
        return min(max(k - row0 - lo - 1, 0), n - lo - 2)

    def _window_one(self, x: float):
        """
        One time's covariance window: ``(at, lo, width, tw, j)``.

        ``at`` the sample whose stamp ``x`` is (None otherwise), the window's first row ``lo``,
        its ``width`` and stamps ``tw``, the bracket's column ``j`` in it.
        """
        state = self._state
        n = state.n - state.lo
        i = self._bracket_one(x)
        width = min(2 * COVARIANCE_HALF_WINDOW, n)
        lo = min(max(i - COVARIANCE_HALF_WINDOW + 1, 0), n - width)
        tw = np.empty(width)
        state.read('t', state.lo + lo, tw)
        j = i - lo
        t0, t1 = float(tw[j]), float(tw[j + 1])
        at = (i if x == t0 else i + 1) if x == t0 or x == t1 else None
        return at, lo, width, tw, j

    def covariance_one(self, t_s, sample_cov):
        """
        ``covariance`` at one time: the same window, weights and Jacobians, compiled.

        The window's weights come from the cache the array path fills (and fill it), solved
        on a miss by two O(K) tridiagonal solves (``not_a_knot_weights_one``); the transported
        rotation Jacobians and the sum by ``_ext/covariance.c`` (the plain-Python
        ``core.covariance.*_one`` are its reference: 120-145 us a stamp, against 10-20 us).
        """
        if sample_cov is None:
            return nan_covariances(1)[0]
        x = float(t_s)
        state = self._state
        at, lo, width, tw, j = self._window_one(x)
        if at is not None:
            return np.array(sample_cov[at], dtype=np.float64)
        t0 = float(tw[j])
        cache = self.__dict__.setdefault('_cov_cache', {})
        key = (float(tw[0]), float(tw[-1]), width, j)
        coef = cache.get(key)
        if coef is None:
            coef = np.empty((4, width))
            _covariance.not_a_knot(tw, j, coef)
            if len(cache) >= COVARIANCE_CACHE:
                cache.pop(next(iter(cache)))
            cache[key] = coef
        q_s = np.empty((width, 4))
        state.read('q', state.lo + lo, q_s)
        out = np.empty((6, 6))
        _covariance.transported(coef, x - t0, q_s, state.one(x)[1], j,
                                np.ascontiguousarray(sample_cov[lo:lo + width], dtype=np.float64),
                                COVARIANCE_SKIP_WEIGHT, out)
        return out

    def covariance_one_reference(self, t_s, sample_cov):
        """``covariance_one`` in plain Python (what the compiled one is tested against)."""
        if sample_cov is None:
            return nan_covariances(1)[0]
        x = float(t_s)
        state = self._state
        at, lo, width, tw, j = self._window_one(x)
        if at is not None:
            return np.array(sample_cov[at], dtype=np.float64)
        tw = tw.tolist()
        t0 = tw[j]
        coef = not_a_knot_weights_one(tw, j)
        dx = x - t0
        w = [((c0 * dx + c1) * dx + c2) * dx + c3 for c0, c1, c2, c3 in zip(*coef)]
        q_s = np.empty((width, 4))
        state.read('q', state.lo + lo, q_s)
        rot = transported_rotation_jacobians_one(w, q_s.tolist(), state.one(x)[1], j)
        cw = np.asarray(sample_cov[lo:lo + width], dtype=np.float64).reshape(width, 36).tolist()
        for k, (wk, c) in enumerate(zip(w, cw)):
            # a sample without a covariance (all NaN) whose weight is small is left out
            if c[0] != c[0] and abs(wk) < COVARIANCE_SKIP_WEIGHT and all(v != v for v in c):
                rot[k] = None
        return split_window_covariance_one(w, rot, cw)

    def covariance(self, t_s, sample_cov):
        """
        First order through the spline's own weights over a window of samples.

        Positions: ``sum_k w_k^2``-type propagation with the exact weights of the window's
        not-a-knot spline (``_bracket_weights``, ``COVARIANCE_HALF_WINDOW`` samples each side).
        Rotations: the cumulative B-spline through the samples is the SO(3) analogue of that
        spline, so the same weights transported between the samples' tangent spaces
        (``core.covariance.transported_rotation_jacobians``, anchored at the bracket's first
        sample). A sample's covariance as given at its stamp.
        """
        x = np.ascontiguousarray(t_s, dtype=np.float64).reshape(-1)
        m = x.shape[0]
        if sample_cov is None or m == 0:
            return nan_covariances(m)
        t, cov, i, lo, width, brackets, inverse, b_lo, first, q_s = self._windows(x, sample_cov)
        rows = q_s.shape[0]
        # one weight solve per bracket asked (compiled, O(K) each), then every stamp in C
        coef = np.empty((brackets.shape[0], 4, width))
        _covariance.not_a_knot_many(t, width, b_lo.astype(np.int64),
                                    (brackets - b_lo).astype(np.int64), coef)
        _, q_curve = self.evaluate(x)
        out = np.empty((m, 6, 6))
        _covariance.transported_many(
            coef, width, inverse.astype(np.int64).reshape(-1), x - t[i], q_s,
            (lo - first).astype(np.int64), (i - lo).astype(np.int64), q_curve,
            np.ascontiguousarray(cov[first:first + rows]), COVARIANCE_SKIP_WEIGHT, out)
        # the last sample's own stamp (the only one at a bracket's right end)
        end = x == t[i + 1]
        out[end] = cov[i[end] + 1]
        return out

    def _windows(self, x, sample_cov):
        """
        Each stamp's window of samples: the stamps ``t``, ``cov``, bracket ``i``, first row ``lo``.

        With the window's ``width``, the brackets asked (``brackets``, ``inverse``: each
        stamp's), their windows' first rows ``b_lo``, and the rotations ``q_s`` of the rows
        ``first ..`` that the windows span.
        """
        t = self.t_s
        n = t.shape[0]
        cov = np.asarray(sample_cov, dtype=np.float64)
        i = np.clip(np.searchsorted(t, x, side='right') - 1, 0, n - 2)
        half = COVARIANCE_HALF_WINDOW
        width = min(2 * half, n)
        lo = np.clip(i - half + 1, 0, n - width)
        brackets, inverse = np.unique(i, return_inverse=True)
        b_lo = np.clip(brackets - half + 1, 0, n - width)
        first = int(lo.min())
        q_s = np.empty((int(lo.max()) + width - first, 4))
        self._state.read('q', self._state.lo + first, q_s)
        return t, cov, i, lo, width, brackets, inverse, b_lo, first, q_s

    def covariance_reference(self, t_s, sample_cov):
        """``covariance`` in numpy (what the compiled batch is tested against)."""
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        m = x.shape[0]
        if sample_cov is None or m == 0:
            return nan_covariances(m)
        t, cov, i, lo, width, brackets, inverse, b_lo, first, q_s = self._windows(x, sample_cov)
        coef = self._bracket_weights(t, brackets, b_lo, width)
        cols = np.arange(width)[None, :]

        def part(z):
            xz, iz, lz = x[z], i[z], lo[z]
            cz = coef[inverse[z]]
            dx = (xz - t[iz])[:, None]
            w = ((cz[:, 0] * dx + cz[:, 1]) * dx + cz[:, 2]) * dx + cz[:, 3]
            idx = lz[:, None] + cols
            _, q_curve = self.evaluate(xz)
            rot = transported_rotation_jacobians(w, q_s[idx - first], q_curve, iz - lz)
            cw = cov[idx]
            skip = ~has_covariance(cw.reshape(-1, 36)).reshape(w.shape) & (
                np.abs(w) < COVARIANCE_SKIP_WEIGHT)
            w = np.where(skip, 0.0, w)
            rot[skip] = 0.0
            return split_window_covariance(w, rot, cw)

        out = chunked(m, part)
        return at_sample_stamps(x, t, cov, out)
