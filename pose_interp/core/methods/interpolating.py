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
    The state of a run (stamps, positions, quaternions and the solved differences: 14 doubles
    per sample) and every hot path (build, append, trim, evaluation, derivatives) are the
    compiled ``pose_interp.core._ext._spline.State`` (C, built by ``setup.py``; see
    ``docs/speed.md`` for why C and how fast). The per-interval basis, relative rotations and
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

from pose_interp.core._ext import _spline
from pose_interp.core.errors import ConfigError, ConvergenceError, NotEnoughDataError
from pose_interp.core.methods.base import Segment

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
#: so memory stays near ``1 + 1 / SLACK_DIV`` (1.06) times the 112 bytes a sample needs.
COMPACT_MIN = _spline.COMPACT_MIN
SLACK_DIV = _spline.SLACK_DIV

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

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        window = options.pop('append_window', APPEND_WINDOW)
        chord_steps = options.pop('_chord_steps', CHORD_MAX_STEPS)
        if options:
            raise ConfigError(f'method spline takes only append_window, got {sorted(options)}')
        if not isinstance(window, (int, np.integer)) or window < 8:
            raise ConfigError(f'append_window must be an int >= 8, got {window!r}')
        self._window = int(window)
        t = np.ascontiguousarray(t_s, dtype=np.float64)
        n = t.shape[0]
        if n < 2:
            raise NotEnoughDataError(f'method spline needs at least 2 samples, got {n}')
        self._state = _spline.State(t, np.ascontiguousarray(p_xyz, dtype=np.float64),
                                    np.ascontiguousarray(q_xyzw, dtype=np.float64), self._window)
        self.batch_resolves = 0
        self._settle(self._state.build(chord_steps))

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
    def nbytes(self) -> int:
        """Bytes the compiled state holds (samples, differences, window scratch)."""
        return self._state.nbytes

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
        code = self._state.append(t_s, p_xyz, q_xyzw)
        if code != _DONE_WINDOW:
            if self._state.n > self._window + 2:
                self.batch_resolves += 1
            self._settle(code)

    def trim(self, before_s):
        self._state.trim(before_s)
