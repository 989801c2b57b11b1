"""
The ``smoothing`` method: least-squares splines for noisy sources (SLAM, odometry).

It does not pass through the samples by design. Rotation and translation have their own knot
spacing (options ``knot_spacing_r_s`` and ``knot_spacing_p_s``, seconds):

- R(t): a cumulative cubic B-spline on SO(3) (Kim-Kim-Shin form) whose control rotations minimise
  ``sum_k |log(R(t_k)^-1 q_k)|^2`` by Gauss-Newton in the tangent space (right perturbations
  ``c_j exp(d_j)``, Levenberg-Marquardt damping). The Jacobian is banded (a sample sees four
  controls) and analytic (``_RotationFit``); the normal equations are solved as a banded
  system.
- p(t): a cubic B-spline on R^3 by linear least squares (banded normal equations).

Both add a penalty, weighted per row (below), times the samples per knot interval, on second
differences of the controls (of the rotation increments on SO(3)): a P-spline, whose penalty
makes the curve's ends go straight as a natural smoothing spline's do. Near zero (1e-6, before)
the newest bracket was held by a few samples only and swung with their noise: live at 30 Hz with
2 mm / 0.2 deg noise on EuRoC V1_02 the newest answer was 5-16 deg off. The differences are
divided by the gaps between the controls' Greville abscissae (rates, not index differences), so
a straight line, and a rotation at a constant rate about a fixed axis, cost nothing on the
non-uniform greedy knots; the position solve is damped towards the samples' least-squares line.
Both curves are then reproduced to rounding from two samples up (``test/test_numerics_bounds.py``,
``test/test_methods_smoothing.py``).

Knots are placed at sample stamps, greedily one spacing apart (the first at the first stamp, each
next one at the first stamp at least one spacing after it): never inside a dropout (runs are split
at gaps anyway, and within a run no knot falls inside a bracket). Beyond the first and the last
knot the knot vector continues with the spacing (phantom knots), so the curve covers the run.

Spacings chosen from the data: when a spacing is not given, positions pick theirs from
``SPACING_GRID_FACTORS`` (1.5, 2, 3) and rotations from ``ROTATION_SPACING_FACTORS`` (1.5) times
the median interval of the first ``SPACING_SAMPLES`` (32) samples, by 5-fold cross-validation on
the first ``CV_MIN_SAMPLES`` (100) samples; until
then it is ``SPACING_FACTOR`` (3) intervals, never longer than the run. Both are functions of
the first samples only, so a segment built by appends has the knots of a batch build of the
same samples at every moment (up to 32 samples every append refits the few it holds; at 100 it
refits once on the chosen knots, a one-time O(100) cost). The grid is capped at 3 intervals:
the defaults chose up to 12 before, whose newest bracket the end of a curve cannot hold (the
live defect), and a robot standing still at start, where the longest spacing always wins, can
only choose the provisional one (on clean 10 Hz motion capture 3 intervals cost 5.4 mm / 0.98
deg on EuRoC against 0.88 mm / 0.27 deg with the 1.5 the cross-validation picks).

Online update: ``append`` adds a knot when the new stamp is a spacing past the last one (its
control carried on at the last two controls' rate), then re-fits the last
``SMOOTHING_WINDOW_CONTROLS`` position and ``SMOOTHING_WINDOW_CONTROLS_R`` rotation controls
(earlier controls fixed) from the samples
that touch them: the positions exactly (a small linear system), the rotations by Gauss-Newton
warm-started from the previous solution until a step is below ``WINDOW_STEP_TOLERANCE_RAD``
(usually one step). The answer at every stamp then equals the batch fit of the samples held, on
the same knots and penalty weights, within 0.1 x the noise (0.2 mm and 0.02 deg;
``test_live_answers_equal_the_batch_fit_at_every_moment``; 1e-6 m on the nav2 sim's /odom,
``test_replay_smoothing_odom``). O(window) per append, independent of the number of samples
held. The window refit is compiled (``core/_ext/smoothing.c``: the same normal equations solved
by a banded Cholesky, equal to this file's numpy reference to 1e-15 over a run,
``test_compiled_window_refit_equals_the_numpy_reference``): 63-92 us median per append against
54-57 us for the 8-control windows before, ``linear`` 5 us (EuRoC V1_02 at 30 Hz, alternated
runs at load 0.4-0.8; ``benchmarks/bench_smoothing_append.py``).

Penalty weights chosen from the data, one per penalty row. Until ``PENALTY_FIRST_CHOICE`` (128)
samples have arrived the rows weigh ``SMOOTHING_REGULARIZATION`` (rotations, 0.01) and
``SMOOTHING_REGULARIZATION_P`` (positions, 0.03). At 128, 256 and 512 samples, then every
``PENALTY_BLOCK_MAX`` (256), ``choose_penalty`` picks each group's weight on ``PENALTY_GRID``
(0.002 to 8, ten per decade) by generalised cross-validation of the group's fit to the newest
block of samples (``penalty_block``: those since the previous choice, from sample 64 on). A row
takes the weight in force when its knot is created and keeps it, so a choice never moves an
answer already given; the first choice also holds for the rows before it (everything held is
refitted on it once, at 128 samples, as at ``CV_MIN_SAMPLES``). Every choice is a function of
the samples up to its count, so a batch build replays the schedule exactly and a segment grown
by appends still equals the batch fit of what it holds (``penalty_choices`` lists the choices).
Why: the best fixed weight differs by source (offline against scipy GCV, positions 0.03 gave
EuRoC V1_02 0.995x / fr1_xyz 1.071x, 0.065 1.004x / 1.018x; rotations 0.01 0.997x / 1.082x, 0.1
1.48x / 1.007x), and cross-validation on the first 100 samples could not choose it (EuRoC starts
slowly). GCV picks 0.02-0.13 for EuRoC's positions and 0.05-0.16 for fr1_xyz's, which is where
their offline optima are; for the rotations at 3 intervals it picked 0.005 on both, right for
EuRoC and 1.07x for fr1_xyz, hence the rotation's 1.5 intervals (with GCV's weights: EuRoC
0.968x, fr1_xyz 1.014x). A choice costs one fit of the block and one generalised eigen-
decomposition per group (about 0.1 s single-threaded for 256 samples; a multi-threaded BLAS on a
loaded machine made it 0.7 s), once per 256 samples. A start-up stretch unlike the rest (a
robot standing still, then starting with a step in velocity) weighs on the first choice only,
i.e. on the rows until 256 samples (``test_a_standing_start_does_not_spoil_the_motion``).

Derivatives are analytic (chain rule of the cumulative form; the B-spline's derivatives on
R^3), continuous (C2) in both groups.
"""

from __future__ import annotations

import bisect
from concurrent.futures import ThreadPoolExecutor
import threading

import numpy as np
from scipy.linalg import eigh, solveh_banded

from pose_interp.core import so3
from pose_interp.core.covariance import nan_covariances
from pose_interp.core.errors import (
    ConfigError,
    ConvergenceError,
    NotEnoughDataError,
)
from pose_interp.core.methods.base import Segment
from pose_interp.core.methods.bspline_basis import basis_derivatives, cumulative_from_basis
from pose_interp.core.methods.cumulative import SampleStore, check_option_keys, cumulative_rotation

try:    # the compiled window refit (setup.py builds it); the numpy reference otherwise
    from pose_interp.core._ext import _smoothing as _smoothing_ext
except ImportError:   # pragma: no cover - a source tree without the build
    _smoothing_ext = None

#: Candidate spacings for the cross-validation, as multiples of the median sample interval.
#: Capped at the provisional factor: the end of a curve whose knots are farther apart cannot
#: hold the newest bracket (up to 12 intervals, chosen before, put it 5-16 deg off live), and
#: a stretch standing still, where the longest spacing always wins, can only choose that one.
SPACING_GRID_FACTORS = (1.5, 2.0, 3.0)
#: The rotation's candidates (the same cross-validation). With its penalty weight chosen from
#: the data (``choose_penalty``) the penalty does the smoothing and the finest spacing comes
#: closest to a smoothing spline, GCV's own model: offline on the 30 Hz noisy recordings
#: rotation against scipy GCV is EuRoC 0.968x / fr1_xyz 1.014x at 1.5 intervals, 0.975x /
#: 1.027x at 2, 0.998x / 1.068x at 3 (which the cross-validation chose on both).
ROTATION_SPACING_FACTORS = (1.5,)
#: The search walks the grid upwards and stops once both groups' CV error has risen this many
#: candidates in a row past their best (the error is unimodal in the spacing in practice).
CV_PATIENCE = 2
#: Folds of the cross-validation.
CV_FOLDS = 5
#: The spacings are chosen by cross-validation on the first this many samples (then frozen).
CV_MIN_SAMPLES = 100
#: Provisional knot spacing until then: this many median sample intervals.
SPACING_FACTOR = 3.0
#: The median interval is that of the first this many samples (then frozen).
SPACING_SAMPLES = 32
#: Position controls re-fitted per append; earlier ones stay fixed. 16, not 8 as before the
#: weights were chosen from the data: a heavy weight (GCV chooses up to 8 on the nav2 sim's
#: smooth /odom) carries a sample's influence further along the controls, and with 8 the node
#: was 0.35 mm off the batch fit there (4e-5 m with 12, 1e-6 m with 16; the position window
#: is the cheap one).
SMOOTHING_WINDOW_CONTROLS = 16
#: Rotation controls re-fitted per append: 12 at 1.5 intervals (18 samples; 8 were 0.027 deg
#: off the batch fit in ``test_live_answers_equal_the_batch_fit_at_every_moment``, 16 took the
#: append's median from 68 to 112 us).
SMOOTHING_WINDOW_CONTROLS_R = 12
#: Gauss-Newton steps at most per append on the rotation window, warm-started.
WINDOW_GN_STEPS = 8
#: A window step below this (rad) ends the append's iterations: one step from the warm start
#: is the usual case, and what remains after it is far below the contract's 0.1 x noise. (The
#: first step passes it on 94 % of the appends on EuRoC V1_02, so most appends take two; at 0.1
#: rad the live answers of the EuRoC 10 Hz estimate moved by up to 0.078 in a quaternion
#: component against this, tools/check_identical.py: kept.)
WINDOW_STEP_TOLERANCE_RAD = 1e-2
#: Weight of the second-difference penalty on the controls, relative to one sample's residual
#: and multiplied by the samples per knot interval.
SMOOTHING_REGULARIZATION = 1e-2
#: The same for the positions.
SMOOTHING_REGULARIZATION_P = 0.03
#: The penalty weights are re-chosen from the data (``choose_penalty``: GCV) when the samples
#: seen reach this count, and at each doubling of it up to ``2 * PENALTY_BLOCK_MAX``, then every
#: ``PENALTY_BLOCK_MAX`` samples: each time from the newest ``min(n / 2, PENALTY_BLOCK_MAX)``
#: samples (so the blocks tile the run from sample 64 on, and a start-up stretch only weighs on
#: the first rows). A penalty row takes the weight in force when its knot is created and keeps
#: it, so answers already given do not move and a batch fit replays the schedule exactly.
PENALTY_FIRST_CHOICE = 128
#: Samples between the block a choice is made from and the sample whose arrival applies it,
#: for every choice after the first (the first comes with a refit of everything held, once, at
#: start-up, and holds at once). The choice (GCV over ``PENALTY_GRID``, 40-60 ms for 256
#: samples on one core, 0.1-0.3 s with a loaded machine's threaded BLAS) runs on a worker
#: thread meanwhile, so a steady source's append does not wait for it unless 64 samples come
#: faster than that (1 kHz and up); a batch build applies each choice at the same sample, so
#: appends still equal a batch fit.
PENALTY_DELAY = 64


def penalty_due(n_seen: int) -> int:
    """The sample whose arrival applies the choice made at ``n_seen`` samples."""
    return n_seen if n_seen == PENALTY_FIRST_CHOICE else n_seen + PENALTY_DELAY
#: Largest block a penalty weight is chosen from (bounds the one-off cost at a choice).
PENALTY_BLOCK_MAX = 256
#: Candidate weights for the choice, relative like ``SMOOTHING_REGULARIZATION`` (0.002 to 0.8,
#: five per decade).
PENALTY_GRID = tuple(0.002 * 10.0 ** (k / 10.0) for k in range(37))
#: Gauss-Newton steps at most, and the step that ends them (rad), for the rotation fit a
#: penalty choice linearises at.
CHOICE_GN_STEPS = 3
CHOICE_STEP_TOLERANCE_RAD = 1e-4
#: Covariance: controls on each side of a stamp's span in the local fit it is computed from
#: (the influence of a sample on the curve decays by about 3x per knot: 10 knots, 1e-5).
COVARIANCE_MARGIN_CONTROLS = 10
#: Gauss-Newton: stop when the largest control update is below this (rad).
GN_STEP_TOLERANCE_RAD = 1e-8
#: Gauss-Newton: or stop when the cost no longer decreases by more than this fraction.
GN_COST_TOLERANCE = 1e-10
#: Gauss-Newton: iteration budget (ConvergenceError beyond it).
GN_MAX_ITERATIONS = 30
#: Levenberg-Marquardt damping, relative to the mean diagonal of the normal matrix.
LM_DAMPING = 1e-9

_DEGREE = 3
_N_CONTEXT = _DEGREE


class _Rows:
    """Growable ``(n, width)`` float array with amortised O(1) append and front drop."""

    def __init__(self, rows: np.ndarray):
        rows = np.asarray(rows, dtype=np.float64)
        self._buf = np.zeros((max(64, 2 * rows.shape[0]),) + rows.shape[1:])
        self._lo = 0
        self._hi = rows.shape[0]
        self._buf[:self._hi] = rows

    @property
    def a(self) -> np.ndarray:
        return self._buf[self._lo:self._hi]

    def __len__(self):
        return self._hi - self._lo

    def extend(self, rows) -> None:
        rows = np.asarray(rows, dtype=np.float64)
        n = rows.shape[0]
        if self._hi + n > self._buf.shape[0]:
            keep = self.a.copy()
            self._buf = np.zeros((max(64, 2 * (len(keep) + n)),) + self._buf.shape[1:])
            self._lo, self._hi = 0, len(keep)
            self._buf[:self._hi] = keep
        self._buf[self._hi:self._hi + n] = rows
        self._hi += n

    def extend_empty(self, n: int) -> np.ndarray:
        """Add ``n`` rows and return them (a writable view) for the caller to fill."""
        self.extend(np.zeros((n,) + self._buf.shape[1:]))
        return self._buf[self._hi - n:self._hi]

    def drop_back(self, n: int) -> None:
        self._hi -= n

    def drop_front(self, n: int) -> None:
        self._lo += n


def _knot_stamps(t: np.ndarray, spacing: float) -> list[float]:
    """Greedy real knots: the first stamp, then the first stamp a spacing past the last knot."""
    knots = [float(t[0])]
    k = 0
    n = t.shape[0]
    while True:
        k = int(np.searchsorted(t, knots[-1] + spacing, side='left'))
        if k >= n:
            return knots
        knots.append(float(t[k]))


def _knot_vector(real: list[float], spacing: float) -> np.ndarray:
    before = [real[0] - (_DEGREE - j) * spacing for j in range(_DEGREE)]
    after = [real[-1] + (j + 1) * spacing for j in range(_DEGREE)]
    return np.array(before + list(real) + after)


def _n_controls(tau: np.ndarray) -> int:
    # Three phantom knots follow the last real one; the last span [k_L, k_L + spacing) uses
    # the local knots up to the third of them, so there is one control per knot but 3.
    return tau.shape[0] - _DEGREE


def _spans(tau: np.ndarray, x: np.ndarray) -> np.ndarray:
    n_ctrl = _n_controls(tau)
    s = np.searchsorted(tau, x, side='right') - 1
    return np.clip(s, _DEGREE, n_ctrl - 1)


def _basis(tau: np.ndarray, x: np.ndarray, n_derivatives: int):
    s = _spans(tau, x)
    local = tau[s[:, None] - _DEGREE + 1 + np.arange(2 * _DEGREE)[None, :]]
    return s - _DEGREE, basis_derivatives(local, x, _DEGREE, n_derivatives)


def _banded_add(ab: np.ndarray, first_param: np.ndarray, blocks: np.ndarray) -> None:
    """Add square blocks ``(M, w, w)`` at diagonal offsets ``first_param`` to upper banded ab."""
    w = blocks.shape[1]
    u = ab.shape[0] - 1
    a_idx, b_idx = np.triu_indices(w)
    rows = first_param[:, None] + a_idx[None, :]
    cols = first_param[:, None] + b_idx[None, :]
    np.add.at(ab, (u + rows - cols, cols), blocks[:, a_idx, b_idx])


def _jr_matrices(phi: np.ndarray):
    """Right Jacobian ``J_r``, its inverse, and ``J_l^-1 = J_r^-1(-phi)``, shapes (M, 3, 3)."""
    jr_inv = so3.right_jacobian_inv(phi)
    # J_r^-1(-phi) differs from J_r^-1(phi) only in the sign of the hat(phi) term.
    jl_inv = jr_inv - so3.hat(phi)
    return so3.right_jacobian(phi), jr_inv, jl_inv


class _RotationFit:
    """
    Cumulative cubic B-spline on SO(3) fitted to unit quaternions by Gauss-Newton.

    Residual of sample k: ``r_k = log(R(t_k)^-1 q_k)``; controls move by ``c_j exp(d_j)``. The
    analytic Jacobian: with ``R = c_b A_1 A_2 A_3``, ``A_j = exp(l_j w_j)``,
    ``w_j = log(c_b+j-1^-1 c_b+j)``, a body perturbation ``e`` of R is
    ``sum_j (A_j+1 .. A_3)^T l_j J_r(l_j w_j) dw_j`` plus ``(A_1 A_2 A_3)^T d_b``, where
    ``dw_j = J_r^-1(w_j) d_b+j - J_l^-1(w_j) d_b+j-1``, and ``dr = -J_l^-1(r) e``.
    """

    def __init__(self, spacing: float):
        self.spacing = float(spacing)

    @staticmethod
    def _increment_terms(c):
        """Control increments ``w_j = log(c_j^-1 c_j+1)`` (n-1, 3), ``J_r^-1`` and ``J_l^-1``."""
        w = _control_increments(c)
        _, jr_inv, jl_inv = _jr_matrices(w)
        return w, jr_inv, jl_inv

    @staticmethod
    def _sample_terms(c, base, cum, q_obs, with_jacobian, incr_terms):
        w_c, jr_inv_c, jl_inv_c = incr_terms
        idx = base[:, None] + np.arange(_DEGREE)[None, :]
        incr = w_c[idx]
        scaled = cum[:, :, None] * incr
        a = so3.exp(scaled)
        r = c[base]
        for j in range(_DEGREE):
            r = so3.compose(r, a[:, j])
        res = so3.log(so3.between(r, q_obs))
        if not with_jacobian:
            return res, None
        m = base.shape[0]
        mats_a = so3.matrix_from_xyzw_direct(a)
        # tail[j] = (A_j+1 ... A_3)^T, tail[3] = I.
        tail = [None] * (_DEGREE + 1)
        tail[_DEGREE] = np.broadcast_to(np.eye(3), (m, 3, 3))
        for j in range(_DEGREE - 1, -1, -1):
            # tail[j] = (A_j A_j+1 ... A_last)^T (0-based A index j).
            tail[j] = tail[j + 1] @ np.swapaxes(mats_a[:, j], 1, 2)
        jr_s, _, _ = _jr_matrices(scaled)
        jr_inv_w = jr_inv_c[idx]
        jl_inv_w = jl_inv_c[idx]
        _, _, jl_inv_r = _jr_matrices(res)
        de = np.zeros((m, _DEGREE + 1, 3, 3))
        de[:, 0] += tail[0]
        for j in range(_DEGREE):
            # Increment j (0-based) sits between controls j and j+1; after it come A_j+1..A_3.
            g = tail[j + 1] @ (cum[:, j, None, None] * jr_s[:, j])
            de[:, j + 1] += g @ jr_inv_w[:, j]
            de[:, j] -= g @ jl_inv_w[:, j]
        jac = -np.einsum('mab,mkbc->makc', jl_inv_r, de)
        return res, jac

    @staticmethod
    def _penalty_terms(reg_w, incr_terms, rate):
        # rate[j] = spacing / (Greville gap of increment j): the penalty is on differences of
        # the angular rates, so a constant-rate rotation on non-uniform knots costs nothing.
        # reg_w: the square root of each row's weight (a scalar or one per row).
        incr, jr_inv, jl_inv = incr_terms
        r0, r1 = rate[:-1, None], rate[1:, None]
        reg_w = np.broadcast_to(np.asarray(reg_w, dtype=np.float64), (incr.shape[0] - 1,))
        res = reg_w[:, None] * (r1 * incr[1:] - r0 * incr[:-1])
        jac = np.zeros((res.shape[0], 3, 4, 3))
        w3 = reg_w[:, None, None]
        jac[:, :, 0] = w3 * r0[:, :, None] * jl_inv[:-1]
        jac[:, :, 1] = -w3 * (r0[:, :, None] * jr_inv[:-1] + r1[:, :, None] * jl_inv[1:])
        jac[:, :, 2] = w3 * r1[:, :, None] * jr_inv[1:]
        return res, jac

    def solve(self, tau, c, t_obs, q_obs, lam, n_fixed: int = 0,
              max_steps: int | None = None, step_tol: float = GN_STEP_TOLERANCE_RAD):
        """
        Gauss-Newton on controls ``c[n_fixed:]`` (``c`` is updated in place).

        ``lam`` is the penalty rows' weight: a scalar, or one per row (``n_ctrl - 2``).

        With ``max_steps`` it takes at most that many steps from the given controls (a warm
        start after one new sample) and returns; without it it iterates to convergence or raises
        ``ConvergenceError``.
        """
        n_ctrl = c.shape[0]
        base, basis = _basis(tau, t_obs, 0)
        cum = cumulative_from_basis(basis[0])[:, 1:]
        n_reg = max(0, n_ctrl - 2)
        reg_w = np.sqrt(np.broadcast_to(np.asarray(lam, dtype=np.float64), (n_reg,)))
        pen_base = np.arange(n_reg)
        rate = self.spacing / np.diff(_greville(tau))
        n_par = 3 * n_ctrl
        free = np.arange(n_ctrl) >= n_fixed
        fixed_par = np.repeat(~free, 3)
        prev_cost = np.inf
        step = np.zeros(n_par)
        for iteration in range(GN_MAX_ITERATIONS if max_steps is None else max_steps):
            # The increments and their Jacobians, shared by the sample and penalty terms.
            incr_terms = self._increment_terms(c)
            r_s, j_s = self._sample_terms(c, base, cum, q_obs, True, incr_terms)
            blocks_base = [base]
            res = [r_s]
            jacs = [j_s]
            if n_reg:
                r_p, j_p = self._penalty_terms(reg_w, incr_terms, rate)
                res.append(r_p)
                jacs.append(j_p)
                blocks_base.append(pen_base)
            r0 = np.concatenate(res)
            cost = float(np.sum(r0 * r0))
            if iteration > 0 and prev_cost - cost <= GN_COST_TOLERANCE * cost:
                return c
            prev_cost = cost
            blk = np.concatenate(blocks_base)
            jac = np.concatenate(jacs)
            # Blocks whose window runs past the last control (penalty near the end): clamp the
            # window and shift the columns.
            shift = np.maximum(blk + 4 - n_ctrl, 0)
            if np.any(shift):
                for sh in np.unique(shift[shift > 0]):
                    rows = shift == sh
                    jac[rows] = np.roll(jac[rows], sh, axis=2)
                blk = blk - shift
            ctrl_of_col = blk[:, None] + np.arange(4)[None, :]
            jac = jac * free[ctrl_of_col][:, None, :, None]
            jflat = jac.reshape(jac.shape[0], 3, 12)
            ab = np.zeros((12, n_par))
            first = 3 * blk
            _banded_add(ab, first, np.einsum('kai,kaj->kij', jflat, jflat))
            grad = np.zeros(n_par)
            np.add.at(grad, first[:, None] + np.arange(12)[None, :],
                      np.einsum('kai,ka->ki', jflat, r0))
            diag = ab[-1]
            scale = float(np.mean(diag[~fixed_par])) if np.any(~fixed_par) else 1.0
            diag += LM_DAMPING * max(scale, 1e-12)
            diag[fixed_par] = 1.0
            grad[fixed_par] = 0.0
            step = -solveh_banded(ab, grad, check_finite=False)
            c[:] = so3.compose(c, so3.exp(step.reshape(n_ctrl, 3)))
            if np.max(np.abs(step)) < step_tol:
                return c
        if max_steps is not None:
            return c
        raise ConvergenceError(
            f'smoothing: rotation Gauss-Newton did not converge in {GN_MAX_ITERATIONS} '
            f'iterations (last step {np.max(np.abs(step)):.3g} rad, {t_obs.shape[0]} samples, '
            f'{n_ctrl} controls, knot_spacing_r_s={self.spacing:.6g})')


def _initial_rotations(tau: np.ndarray, t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """
    Controls at their Greville abscissae, slerped from the samples.

    Beyond the first and the last sample the end bracket's rate is carried on (not held): the
    phantom controls of a short run then start on the constant-rate rotation, which costs
    nothing, and Gauss-Newton has nothing to undo (held ends took two samples 90 deg apart to
    a minimum 15 deg off the right side of the turn).
    """
    x = _greville(tau)
    if t.shape[0] == 1:
        return np.repeat(q[:1], x.shape[0], 0)
    i = np.clip(np.searchsorted(t, x, side='right') - 1, 0, t.shape[0] - 2)
    u = (x - t[i]) / (t[i + 1] - t[i])
    w = so3.log(so3.between(q[i], q[i + 1]))
    return so3.make_continuous(so3.compose(q[i], so3.exp(u[:, None] * w)))


def _greville(tau: np.ndarray) -> np.ndarray:
    """Greville abscissae of the controls: a line's controls sit on the line at these stamps."""
    n_ctrl = _n_controls(tau)
    cols = np.arange(n_ctrl)[:, None] + 1 + np.arange(_DEGREE)[None, :]
    return tau[cols].mean(axis=1)


def second_difference_rows(tau: np.ndarray, spacing: float) -> np.ndarray:
    """
    Weights ``(n_ctrl - 2, 3)`` of the second divided differences of the controls.

    Row ``j`` combines controls ``j, j+1, j+2`` as ``spacing * ((c2 - c1) / h2 - (c1 - c0) / h1)``
    with ``h`` the gaps between their Greville abscissae: ``[1, -2, 1]`` on uniform knots, and
    zero on the controls of a straight line on any knots (the greedy knots are not uniform, and
    plain index differences there pulled a straight line off itself).
    """
    g = _greville(tau)
    h = np.diff(g)
    h1, h2 = h[:-1], h[1:]
    return spacing * np.stack([1.0 / h1, -(1.0 / h1 + 1.0 / h2), 1.0 / h2], axis=1)


def _line_fit(t_obs: np.ndarray, p_obs: np.ndarray):
    """Least-squares straight line ``a + b t`` through the samples (constant for one stamp)."""
    t0 = float(np.mean(t_obs))
    x = t_obs - t0
    a = np.mean(p_obs, axis=0)
    sxx = float(np.dot(x, x))
    b = (x @ (p_obs - a)) / sxx if sxx > 0.0 else np.zeros(3)
    return lambda t: a + (np.asarray(t)[..., None] - t0) * b


def _solve_positions(tau, c, t_obs, p_obs, spacing: float, lam, n_fixed: int = 0):
    """
    Linear least squares for the position controls ``c[n_fixed:]``; returns all controls.

    ``lam``: the penalty rows' weight, a scalar or one per row (``n_ctrl - 2``).
    """
    n_ctrl = c.shape[0]
    base, basis = _basis(tau, t_obs, 0)
    b = basis[0]
    # Solve for offsets from the samples' least-squares line (controls at the Greville
    # abscissae), so that the damping, and directions the few samples of a short run leave
    # free, pull towards that line rather than towards a point: a straight line stays exact.
    line = _line_fit(t_obs, p_obs)(_greville(tau))
    p_obs = p_obs - np.einsum('ki,kic->kc', b, line[base[:, None] + np.arange(4)[None, :]])
    c = c - line
    ab = np.zeros((4, n_ctrl))
    _banded_add(ab, base, np.einsum('ki,kj->kij', b, b))
    rhs = np.zeros((n_ctrl, 3))
    np.add.at(rhs, base[:, None] + np.arange(4)[None, :], b[:, :, None] * p_obs[:, None, :])
    if n_ctrl >= 3:
        d2 = second_difference_rows(tau, spacing)
        lam = np.broadcast_to(np.asarray(lam, dtype=np.float64), (n_ctrl - 2,))
        # Only 3x3 blocks: pad into the 4-wide band at offsets j.
        _banded_add(ab[1:], np.arange(n_ctrl - 2),
                    lam[:, None, None] * d2[:, :, None] * d2[:, None, :])
    free = np.arange(n_ctrl) >= n_fixed
    if n_fixed:
        # Move the fixed controls' contribution to the right-hand side, then decouple them.
        full = np.zeros((n_ctrl, n_ctrl))
        for k in range(4):
            diag_idx = np.arange(k, n_ctrl)
            full[diag_idx - k, diag_idx] = ab[3 - k, k:]
        full = np.triu(full) + np.triu(full, 1).T
        rhs = rhs - full[:, ~free] @ c[~free]
        for k in range(4):
            cols = np.arange(k, n_ctrl)
            ab[3 - k, k:] = np.where(free[cols] & free[cols - k], ab[3 - k, k:], 0.0)
        ab[3, ~free] = 1.0
        rhs[~free] = c[~free]
    ab[3] += LM_DAMPING * max(float(np.mean(ab[3])), 1e-12)
    return solveh_banded(ab, rhs, check_finite=False) + line


def _median_dt(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) if t.shape[0] > 1 else 1.0


def _check_spacing(name: str, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not np.isfinite(value) or value <= 0.0:
        raise ConfigError(f'method smoothing: option {name}={value!r} must be a positive '
                          'number of seconds (or None to choose it from the data)')
    return float(value)


def penalty_weight(spacing: float, median_dt: float, group: str = 'r') -> float:
    """Weight of one penalty row: the group's regularization times the samples per knot."""
    reg = SMOOTHING_REGULARIZATION if group == 'r' else SMOOTHING_REGULARIZATION_P
    return reg * max(1.0, spacing / median_dt)


_CHOICE_POOL = None
_CHOICE_POOL_LOCK = threading.Lock()


def _choice_pool() -> ThreadPoolExecutor:
    # One worker for every segment of the process: choices are rare (one per 256 samples a
    # source) and a second one waiting behind the first still has PENALTY_DELAY samples' time.
    global _CHOICE_POOL
    with _CHOICE_POOL_LOCK:
        if _CHOICE_POOL is None:
            _CHOICE_POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix='smoothing-gcv')
        return _CHOICE_POOL


def is_penalty_choice(n_seen: int) -> bool:
    """Whether the penalty weights are re-chosen when the ``n_seen``-th sample arrives."""
    n = PENALTY_FIRST_CHOICE
    while n < 2 * PENALTY_BLOCK_MAX:
        if n_seen == n:
            return True
        n *= 2
    return n_seen >= n and (n_seen - n) % PENALTY_BLOCK_MAX == 0


def penalty_block(n_seen: int) -> int:
    """Samples (the newest) the choice at ``n_seen`` samples is made from."""
    return min(n_seen // 2, PENALTY_BLOCK_MAX)


def _gcv_scores(g, p_mat, rhs, rhs_pen, res0, lams, n_obs):
    """
    GCV ``n_obs RSS / (n_obs - tr H)^2`` of ``min |res0 + W x|^2 + lam |e0 + Jp x|^2`` per lam.

    ``g = W^T W`` (damped), ``p_mat = Jp^T Jp``, ``rhs = -W^T res0``, ``rhs_pen = Jp^T e0``:
    one generalised eigendecomposition ``p_mat v = s g v`` (``V^T g V = I``) serves every
    candidate, as the normal matrix ``g + lam p_mat`` is ``V^-T (I + lam S) V^-1``; then
    ``x = V c`` with ``c = (a - lam b) / (1 + lam s)`` and ``RSS = |res0|^2 - 2 a.c + |c|^2``.
    ``rhs`` may have several columns (axes sharing the weight).
    """
    s_vals, basis = eigh(p_mat, g, check_finite=False)
    s_vals = np.maximum(s_vals, 0.0)
    a = basis.T @ rhs
    b = basis.T @ rhs_pen
    cols = rhs.shape[1] if rhs.ndim == 2 else 1
    base_rss = float(np.sum(res0 * res0))
    scores = []
    for lam in lams:
        shrink = 1.0 / (1.0 + lam * s_vals)
        coef = (a - lam * b) * (shrink[:, None] if a.ndim == 2 else shrink)
        rss = max(base_rss - 2.0 * float(np.sum(a * coef)) + float(np.sum(coef * coef)), 0.0)
        dof = float(np.sum(shrink)) * cols
        scores.append(n_obs * rss / max(n_obs - dof, 1.0) ** 2)
    return scores


def _design(tau, t):
    """Dense basis matrix ``(m, n_ctrl)`` of the samples at ``t``."""
    base, basis = _basis(tau, t, 0)
    out = np.zeros((t.shape[0], _n_controls(tau)))
    out[np.arange(t.shape[0])[:, None], base[:, None] + np.arange(_DEGREE + 1)[None, :]] = basis[0]
    return out


def _penalty_matrix(tau, spacing):
    """Dense second-divided-difference rows ``(n_ctrl - 2, n_ctrl)``."""
    n = _n_controls(tau)
    d = np.zeros((n - 2, n))
    d[np.arange(n - 2)[:, None], np.arange(n - 2)[:, None] + np.arange(3)[None, :]] = \
        second_difference_rows(tau, spacing)
    return d


def choose_penalty(t_s, p_xyz, q_xyzw, spacing_r: float, spacing_p: float, median_dt: float):
    """
    Penalty weights (relative, as ``SMOOTHING_REGULARIZATION``) for R and p chosen by GCV.

    Each group is fitted to the samples on their own greedy knots and scored by generalised
    cross-validation over ``PENALTY_GRID`` (positions: the three axes share the weight; the
    model is linear, so the score is exact. Rotations: the fit linearised at its optimum for
    the default weight, one Gauss-Newton step from it per candidate; the residuals are 0.2 deg
    there, so the linearisation is far more accurate than the grid is fine).

    Returns
    -------
    (float, float, dict)
        Weight for R, weight for p, and the GCV scores per candidate (``{'r': {...}, 'p': ...}``).
    """
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(p_xyz, dtype=np.float64)
    q = np.asarray(q_xyzw, dtype=np.float64)
    m = t.shape[0]
    scores = {}
    # Positions: min |p - B c|^2 + lam |D c|^2 per axis.
    tau = _knot_vector(_knot_stamps(t, spacing_p), spacing_p)
    b_mat = _design(tau, t)
    d_mat = _penalty_matrix(tau, spacing_p)
    g = b_mat.T @ b_mat
    g[np.diag_indices_from(g)] += LM_DAMPING * max(float(np.mean(np.diag(g))), 1e-12)
    scale = max(1.0, spacing_p / median_dt)
    lams = [reg * scale for reg in PENALTY_GRID]
    sc = _gcv_scores(g, d_mat.T @ d_mat, b_mat.T @ p, np.zeros((g.shape[0], 3)), -p, lams, 3 * m)
    scores['p'] = dict(zip(PENALTY_GRID, sc))
    # Rotations: linearised at the fit with the default weight.
    tau = _knot_vector(_knot_stamps(t, spacing_r), spacing_r)
    lam0 = penalty_weight(spacing_r, median_dt)
    c = _initial_rotations(tau, t, q)
    # A few steps are enough: the scores come from the model linearised at c (exact for its
    # linear part wherever c is), and the residuals there are of the noise's size.
    _RotationFit(spacing_r).solve(tau, c, t, q, lam0, max_steps=CHOICE_GN_STEPS,
                                  step_tol=CHOICE_STEP_TOLERANCE_RAD)
    n = c.shape[0]
    base, basis = _basis(tau, t, 0)
    cum = cumulative_from_basis(basis[0])[:, 1:]
    incr_terms = _RotationFit._increment_terms(c)
    res, jac = _RotationFit._sample_terms(c, base, cum, q, True, incr_terms)
    j_mat = np.zeros((3 * m, 3 * n))
    rows = 3 * np.arange(m)[:, None, None] + np.arange(3)[None, :, None]
    cols = 3 * base[:, None, None] + np.arange(12)[None, None, :]
    j_mat[rows, cols] = jac.reshape(m, 3, 12)
    rate = spacing_r / np.diff(_greville(tau))
    e0, jp = _RotationFit._penalty_terms(1.0, incr_terms, rate)
    n_reg = e0.shape[0]
    jp_mat = np.zeros((3 * n_reg, 3 * n))
    rows = 3 * np.arange(n_reg)[:, None, None] + np.arange(3)[None, :, None]
    cols = 3 * np.arange(n_reg)[:, None, None] + np.arange(9)[None, None, :]
    jp_mat[rows, cols] = jp[:, :, :3].reshape(n_reg, 3, 9)
    g = j_mat.T @ j_mat
    g[np.diag_indices_from(g)] += LM_DAMPING * max(float(np.mean(np.diag(g))), 1e-12)
    r0 = res.reshape(-1)
    scale = max(1.0, spacing_r / median_dt)
    lams = [reg * scale for reg in PENALTY_GRID]
    sc = _gcv_scores(g, jp_mat.T @ jp_mat, -j_mat.T @ r0, jp_mat.T @ e0.reshape(-1), r0, lams,
                     3 * m)
    scores['r'] = dict(zip(PENALTY_GRID, sc))
    best_r = min(scores['r'], key=scores['r'].get)
    best_p = min(scores['p'], key=scores['p'].get)
    return best_r, best_p, scores


def _fit_rotation(t, q, spacing, lam=None, tau=None):
    if tau is None:
        tau = _knot_vector(_knot_stamps(t, spacing), spacing)
    if lam is None:
        lam = penalty_weight(spacing, _median_dt(t))
    c = _initial_rotations(tau, t, q)
    _RotationFit(spacing).solve(tau, c, t, q, lam)
    return tau, c


def _fit_position(t, p, spacing, lam=None, tau=None):
    if tau is None:
        tau = _knot_vector(_knot_stamps(t, spacing), spacing)
    if lam is None:
        lam = penalty_weight(spacing, _median_dt(t), 'p')
    c = np.zeros((_n_controls(tau), 3))
    return tau, _solve_positions(tau, c, t, p, spacing, lam)


def _control_increments(c: np.ndarray) -> np.ndarray:
    """Increments ``log(c_j^-1 c_j+1)`` (n-1, 3) of the rotation controls ``c`` (n, 4)."""
    return so3.log(so3.between(c[:-1], c[1:]))


def _past_best(scores: dict) -> bool:
    values = [scores[k] for k in sorted(scores)]
    if len(values) <= CV_PATIENCE:
        return False
    best = int(np.argmin(values))
    return len(values) - 1 - best >= CV_PATIENCE


def choose_spacings(t_s, p_xyz, q_xyzw, grid=None, grid_r=None):
    """
    Knot spacings for R and p chosen by ``CV_FOLDS``-fold cross-validation over a grid.

    Parameters
    ----------
    t_s, p_xyz, q_xyzw
        Samples (at least ``2 * CV_FOLDS``).
    grid : sequence of float, optional
        Candidate spacings (s); default ``SPACING_GRID_FACTORS`` times the median interval,
        searched upwards until both errors have risen ``CV_PATIENCE`` times past their best.
    grid_r : sequence of float, optional
        The rotation's candidates when they differ (default: ``grid``).

    Returns
    -------
    (float, float, dict)
        Spacing for R, spacing for p, and the CV RMS errors per candidate
        (``{'r': {spacing: rad}, 'p': {spacing: m}}``).
    """
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(p_xyz, dtype=np.float64)
    q = np.asarray(q_xyzw, dtype=np.float64)
    if grid is None:
        grid = [f * _median_dt(t) for f in SPACING_GRID_FACTORS]
    grid_r = grid if grid_r is None else grid_r
    fold = np.arange(t.shape[0]) % CV_FOLDS
    scores = {'r': {}, 'p': {}}
    for spacing in sorted(set(grid) | set(grid_r)):
        todo_r = spacing in grid_r and not _past_best(scores['r'])
        todo_p = spacing in grid and not _past_best(scores['p'])
        if not (todo_r or todo_p):
            continue
        err_r = []
        err_p = []
        for f in range(CV_FOLDS):
            train = fold != f
            test = (fold == f) & (t > t[train][0]) & (t < t[train][-1])
            if not test.any():
                continue
            if todo_p:
                tau_p, c_p = _fit_position(t[train], p[train], spacing)
                base, basis = _basis(tau_p, t[test], 0)
                pp = np.einsum('mk,mkc->mc', basis[0],
                               c_p[base[:, None] + np.arange(4)[None, :]])
                err_p.append(np.sum((pp - p[test]) ** 2, axis=1))
            if not todo_r:
                continue
            tau_r, c_r = _fit_rotation(t[train], q[train], spacing)
            base, basis = _basis(tau_r, t[test], 0)
            w_c = _control_increments(c_r)
            incr = w_c[base[:, None] + np.arange(_DEGREE)[None, :]]
            r, _, _ = cumulative_rotation(c_r[base], incr,
                                          cumulative_from_basis(basis)[:, :, 1:], 0)
            err_r.append(so3.angle_between(r, q[test]) ** 2)
        if todo_r:
            scores['r'][spacing] = float(np.sqrt(np.mean(np.concatenate(err_r))))
        if todo_p:
            scores['p'][spacing] = float(np.sqrt(np.mean(np.concatenate(err_p))))
    best_r = min(scores['r'], key=scores['r'].get)
    best_p = min(scores['p'], key=scores['p'].get)
    return best_r, best_p, scores


class SmoothingSegment(Segment):
    """
    Penalised least-squares cumulative cubic B-spline on SO(3) and cubic B-spline on R^3.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing float seconds, ``N >= 1``.
    p_xyz : numpy.ndarray, shape (N, 3)
    q_xyzw : numpy.ndarray, shape (N, 4)
        Unit, sign-continuous quaternions.
    knot_spacing_r_s : float, optional
        Knot spacing of the rotation spline (s). Default: ``SPACING_FACTOR`` times the median
        interval of the first ``SPACING_SAMPLES`` samples.
    knot_spacing_p_s : float, optional
        Knot spacing of the translation spline (s). Default: as for rotation.

    Attributes
    ----------
    knot_spacing_r_s, knot_spacing_p_s : float
        The spacings in use. ``spacings_chosen`` says whether they are final (given, or
        estimated from ``SPACING_SAMPLES`` samples).
    """

    name = 'smoothing'
    interpolating = False
    #: Per-append window refit by the compiled kernel (``core/_ext/smoothing.c``) when built;
    #: False: by the numpy reference (the tests compare the two).
    compiled = True

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        check_option_keys(self.name, options, ('knot_spacing_r_s', 'knot_spacing_p_s'))
        self._given_r = _check_spacing('knot_spacing_r_s', options.get('knot_spacing_r_s'))
        self._given_p = _check_spacing('knot_spacing_p_s', options.get('knot_spacing_p_s'))
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if t.shape[0] < 1:
            raise NotEnoughDataError('method smoothing needs at least 1 sample, got 0')
        self._store = SampleStore(t, p_xyz, q_xyzw)
        self.cv_scores = None
        #: The penalty choices made so far: ``(n_seen, reg_r, reg_p)`` (``choose_penalty``).
        self.penalty_choices = []
        #: Choices not due yet, oldest first: ``[n_seen due, arguments, None]`` until started on
        #: the worker, then ``[n_seen due, None, Future]``.
        self._pending_choices = []
        self._n_seen = t.shape[0]
        self._refit_all()

    # --- fitting -------------------------------------------------------------------------
    def _refit_all(self) -> None:
        st = self._store
        t, p, q = st.t, st.p, st.q
        # The spacing and the penalty weight are functions of the first CV_MIN_SAMPLES
        # samples only, so that a segment built by appends has the knots of a batch build.
        head = t[:SPACING_SAMPLES]
        self._dt = _median_dt(head)
        estimated_r = estimated_p = SPACING_FACTOR * self._dt
        if t.shape[0] > 1:
            # Not longer than the run: on a run of two or three samples three intervals put
            # the controls so far apart that a turn between them passed pi and wrapped (two
            # samples 90 deg apart came out 15 deg the wrong way at the midpoint).
            estimated_r = estimated_p = min(estimated_r, float(t[-1] - t[0]))
        need_cv = self._given_r is None or self._given_p is None
        if need_cv and len(st) >= CV_MIN_SAMPLES:
            n = CV_MIN_SAMPLES
            grid = [f * self._dt for f in SPACING_GRID_FACTORS]
            grid_r = [f * self._dt for f in ROTATION_SPACING_FACTORS]
            estimated_r, estimated_p, self.cv_scores = choose_spacings(t[:n], p[:n], q[:n], grid,
                                                                       grid_r)
        self.spacings_chosen = not need_cv or len(st) >= CV_MIN_SAMPLES
        self.knot_spacing_r_s = self._given_r if self._given_r is not None else estimated_r
        self.knot_spacing_p_s = self._given_p if self._given_p is not None else estimated_p
        # The penalty schedule a segment grown by appends goes through (the choices not made
        # yet: all of them in a batch build, none in the refits-all of append).
        # A choice made from the first n samples holds from the penalty_due(n)-th on; one
        # whose sample has not come yet is started on the worker, as append would have.
        done = {c[0] for c in self.penalty_choices} | {c[0] for c in self._pending_choices}
        for n in range(PENALTY_FIRST_CHOICE, t.shape[0] + 1):
            if is_penalty_choice(n) and penalty_due(n) not in done:
                self._choose_penalty(n, t[:n], p[:n], q[:n], now=penalty_due(n) <= t.shape[0],
                                     start=False)
        tau_r = _knot_vector(_knot_stamps(t, self.knot_spacing_r_s), self.knot_spacing_r_s)
        tau_p = _knot_vector(_knot_stamps(t, self.knot_spacing_p_s), self.knot_spacing_p_s)
        self._lamc_r = _Rows(self._control_weights(tau_r, t, 'r'))
        self._lamc_p = _Rows(self._control_weights(tau_p, t, 'p'))
        tau_r, c_r = _fit_rotation(t, q, self.knot_spacing_r_s, self._lamc_r.a[2:], tau_r)
        tau_p, c_p = _fit_position(t, p, self.knot_spacing_p_s, self._lamc_p.a[2:], tau_p)
        self._tau_r, self._c_r = _Rows(tau_r), _Rows(c_r)
        # The rotation controls' increments, kept in step with _c_r for evaluation.
        self._w_r = _Rows(_control_increments(c_r))
        self._tau_p, self._c_p = _Rows(tau_p), _Rows(c_p)

    def _choose_penalty(self, n_seen: int, t, p, q, now: bool = True, start: bool = True) -> None:
        """
        Re-choose the weights from the newest samples of ``t, p, q`` (``n_seen`` seen).

        The choice holds from the ``penalty_due(n_seen)``-th sample on: made here when ``now``,
        else put on the worker thread (``_apply_pending`` takes it then): at once when
        ``start``, else at the next append (a batch build that no append follows, as offline,
        computes nothing it will not use).
        """
        k = penalty_block(n_seen)
        args = (np.array(t[-k:]), np.array(p[-k:]), np.array(q[-k:]), self.knot_spacing_r_s,
                self.knot_spacing_p_s, self._dt)
        when = penalty_due(n_seen)
        if now:
            reg_r, reg_p, _ = choose_penalty(*args)
            self.penalty_choices.append((when, reg_r, reg_p))
        else:
            self._pending_choices.append([when, args, None])
            if start:
                self._start_pending()

    def _start_pending(self) -> None:
        for entry in self._pending_choices:
            if entry[2] is None:
                entry[2] = _choice_pool().submit(choose_penalty, *entry[1])
                entry[1] = None

    def _apply_pending(self) -> bool:
        """Take the choice due at this sample (waiting for the worker if need be)."""
        pending = self._pending_choices
        if not pending or pending[0][0] != self._n_seen:
            return False
        when, _, future = pending.pop(0)
        reg_r, reg_p, _ = future.result()
        self.penalty_choices.append((when, reg_r, reg_p))
        return True

    def _weight_now(self, group: str, n_seen: int | None = None) -> float:
        """The penalty row weight in force when the ``n_seen``-th sample arrives (default: now)."""
        choices = self.penalty_choices
        if not choices:
            reg = SMOOTHING_REGULARIZATION if group == 'r' else SMOOTHING_REGULARIZATION_P
        else:
            # The last choice made by then; the first also holds for the rows before it
            # (refitted then, once). Counts are increasing: a bisection, so an append's cost
            # does not grow with the choices made.
            i = len(choices) if n_seen is None else bisect.bisect_right(
                choices, n_seen, key=lambda c: c[0])
            _, reg_r, reg_p = choices[max(i - 1, 0)]
            reg = reg_r if group == 'r' else reg_p
        spacing = self.knot_spacing_r_s if group == 'r' else self.knot_spacing_p_s
        return reg * max(1.0, spacing / self._dt)

    def _control_weights(self, tau: np.ndarray, t: np.ndarray, group: str) -> np.ndarray:
        """
        Weight of the penalty row ending at each control (``[2:]`` are the rows' weights).

        The first four controls come with the first knot; each later one with a knot at a
        sample stamp, and takes the weight in force when that sample arrived (as in append).
        """
        real = tau[_DEGREE:-_DEGREE]
        idx = np.searchsorted(t, real, side='left')
        n_ctrl = _n_controls(tau)
        out = np.empty(n_ctrl)
        out[:_DEGREE + 1] = self._weight_now(group, 1)
        for j in range(_DEGREE + 1, n_ctrl):
            out[j] = self._weight_now(group, int(idx[j - _DEGREE]) + 1)
        return out

    @staticmethod
    def _add_knot(tau: _Rows, ctrl: _Rows, t_new: float, spacing: float, rotation: bool):
        # The new control starts where the last two controls' rate carries it (a constant rate
        # is already the answer; a copy of the last control was a jump of one knot's rotation
        # for the Gauss-Newton steps to undo).
        c = ctrl.a
        tau.drop_back(_DEGREE)
        tau.extend(np.array([t_new + j * spacing for j in range(_DEGREE + 1)]))
        if c.shape[0] < 2:
            init = c[-1]
        elif rotation:
            # c_L exp(log(c_L-1^-1 c_L)) in plain floats (numpy's overheads cost more here).
            x, y, z, w = c[-2].tolist()
            last = c[-1].tolist()
            init = so3.compose_tuple(last, so3.exp_tuple(
                *so3.log_tuple(so3.compose_tuple((-x, -y, -z, w), last))))
        else:
            init = 2.0 * c[-1] - c[-2]
        ctrl.extend(np.asarray(init)[None])

    def _refit_window(self) -> None:
        st = self._store
        t, p, q = st.t, st.p, st.q
        compiled = _smoothing_ext is not None and self.compiled
        for group in ('r', 'p'):
            tau_rows = self._tau_r if group == 'r' else self._tau_p
            c_rows = self._c_r if group == 'r' else self._c_p
            spacing = self.knot_spacing_r_s if group == 'r' else self.knot_spacing_p_s
            lam_rows = self._lamc_r if group == 'r' else self._lamc_p
            tau = tau_rows.a
            if t[-1] >= tau[-_DEGREE - 1] + spacing:
                self._add_knot(tau_rows, c_rows, float(t[-1]), spacing, group == 'r')
                lam_rows.extend(np.array([self._weight_now(group)]))
                tau = tau_rows.a
            c_all = c_rows.a
            n_ctrl = c_all.shape[0]
            window = SMOOTHING_WINDOW_CONTROLS_R if group == 'r' else SMOOTHING_WINDOW_CONTROLS
            j0 = max(0, n_ctrl - window - _N_CONTEXT)
            n_fixed = (n_ctrl - window - j0) if j0 > 0 else 0
            n_fixed = max(0, min(n_fixed, _N_CONTEXT))
            first_free = j0 + n_fixed
            k0 = int(np.searchsorted(t, tau[first_free], side='left'))
            sub_tau = tau[j0:]
            # The window's penalty rows (controls j0 + i .. j0 + i + 2), each with its weight.
            lam = lam_rows.a[j0 + 2:]
            if compiled and n_ctrl - j0 >= _DEGREE + 1:
                # In place on the controls' own rows (C-contiguous views of their buffers).
                if group == 'r':
                    _smoothing_ext.rotation_window(sub_tau, c_all[j0:], t[k0:], q[k0:], lam,
                                                   spacing, n_fixed, WINDOW_GN_STEPS,
                                                   WINDOW_STEP_TOLERANCE_RAD)
                else:
                    _smoothing_ext.position_window(sub_tau, c_all[j0:], t[k0:], p[k0:], lam,
                                                   spacing, n_fixed)
            else:
                sub_c = c_all[j0:].copy()
                if group == 'r':
                    _RotationFit(spacing).solve(sub_tau, sub_c, t[k0:], q[k0:], lam, n_fixed,
                                                max_steps=WINDOW_GN_STEPS,
                                                step_tol=WINDOW_STEP_TOLERANCE_RAD)
                else:
                    sub_c = _solve_positions(sub_tau, sub_c, t[k0:], p[k0:], spacing, lam,
                                             n_fixed)
                c_all[j0:] = sub_c
            if group == 'r':
                # Increments from j0 - 1 on involve a rewritten (or new) control.
                w_rows = self._w_r
                k = max(j0 - 1, 0)
                w_rows.drop_back(len(w_rows) - k)
                if compiled:
                    _smoothing_ext.increments(c_all[k:], w_rows.extend_empty(len(c_all) - k - 1))
                else:
                    w_rows.extend(_control_increments(c_all[k:]))

    # --- covariance ------------------------------------------------------------------------
    def _window_of(self, tau_rows, c_rows, x: float):
        """Controls ``[j0, j1)`` around the span of ``x`` and the window's knots and controls."""
        tau, c = tau_rows.a, c_rows.a
        n_ctrl = c.shape[0]
        base = int(_spans(tau, np.array([x]))[0]) - _DEGREE
        j0 = max(0, base - COVARIANCE_MARGIN_CONTROLS)
        j1 = min(n_ctrl, base + _DEGREE + 1 + COVARIANCE_MARGIN_CONTROLS)
        return j0, j1, tau[j0:j1 + _DEGREE], c[j0:j1]

    def _samples_in(self, sub_tau, j0: int, n_all: int, n_sub: int):
        """Sample rows ``[k0, k1)`` whose four controls all lie in the window."""
        t = self._store.t
        lo = -np.inf if j0 == 0 else sub_tau[_DEGREE]
        hi = np.inf if j0 + n_sub == n_all else sub_tau[n_sub]
        return int(np.searchsorted(t, lo, side='left')), int(np.searchsorted(t, hi, side='left'))

    def _position_gains(self, x: float):
        """``(K, 3, 3)`` gains of the samples ``[k0, k1)`` on p(x): ``dp(x) = sum_k L_k dp_k``."""
        j0, j1, sub_tau, _ = self._window_of(self._tau_p, self._c_p, x)
        n = j1 - j0
        k0, k1 = self._samples_in(sub_tau, j0, len(self._c_p), n)
        t = self._store.t[k0:k1]
        base, basis = _basis(sub_tau, t, 0)
        b = basis[0]
        a = np.zeros((n, n))
        idx = base[:, None] + np.arange(_DEGREE + 1)[None, :]
        np.add.at(a, (idx[:, :, None], idx[:, None, :]), b[:, :, None] * b[:, None, :])
        if n >= 3:
            d2 = second_difference_rows(sub_tau, self.knot_spacing_p_s)
            rows = np.arange(n - 2)[:, None] + np.arange(3)[None, :]
            lam = self._lamc_p.a[j0 + 2:j1][:, None, None]
            np.add.at(a, (rows[:, :, None], rows[:, None, :]),
                      lam * d2[:, :, None] * d2[:, None, :])
        a[np.diag_indices(n)] += LM_DAMPING * max(float(np.mean(np.diag(a))), 1e-12)
        bx_base, bx = _basis(sub_tau, np.array([x]), 0)
        row = np.zeros(n)
        row[bx_base[0] + np.arange(_DEGREE + 1)] = bx[0][0]
        # p(x) = row . A^-1 B^T y per axis: the gain of sample k is a scalar times I3.
        g = np.linalg.solve(a, row)
        gain = np.einsum('ki,ki->k', b, g[idx])
        return k0, k1, gain[:, None, None] * np.eye(3)

    def _rotation_gains(self, x: float):
        """``(K, 3, 3)`` gains of the samples' left rotation errors on R(x)'s left error."""
        j0, j1, sub_tau, sub_c = self._window_of(self._tau_r, self._c_r, x)
        n = j1 - j0
        k0, k1 = self._samples_in(sub_tau, j0, len(self._c_r), n)
        st = self._store
        t, q = st.t[k0:k1], st.q[k0:k1]
        base, basis = _basis(sub_tau, t, 0)
        cum = cumulative_from_basis(basis[0])[:, 1:]
        incr_terms = _RotationFit._increment_terms(sub_c)
        res, jac = _RotationFit._sample_terms(sub_c, base, cum, q, True, incr_terms)
        jflat = jac.reshape(jac.shape[0], 3, 12)
        cols = 3 * base[:, None] + np.arange(12)[None, :]
        h = np.zeros((3 * n, 3 * n))
        np.add.at(h, (cols[:, :, None], cols[:, None, :]),
                  np.einsum('kai,kaj->kij', jflat, jflat))
        if n >= 3:
            rate = self.knot_spacing_r_s / np.diff(_greville(sub_tau))
            _, jp = _RotationFit._penalty_terms(np.sqrt(self._lamc_r.a[j0 + 2:j1]), incr_terms,
                                                rate)
            jp = jp[:, :, :3].reshape(jp.shape[0], 3, 9)
            pc = 3 * np.arange(jp.shape[0])[:, None] + np.arange(9)[None, :]
            np.add.at(h, (pc[:, :, None], pc[:, None, :]), np.einsum('kai,kaj->kij', jp, jp))
        h[np.diag_indices(3 * n)] += LM_DAMPING * max(float(np.mean(np.diag(h))), 1e-12)
        # The curve's body perturbation at x from the controls' (the sample Jacobian of a
        # sample that sits on the curve, negated), and its rotation to the parent frame.
        bx_base, bx = _basis(sub_tau, np.array([x]), 0)
        cum_x = cumulative_from_basis(bx[0])[:, 1:]
        r_x, _, _ = cumulative_rotation(
            sub_c[bx_base], incr_terms[0][bx_base[:, None] + np.arange(_DEGREE)[None, :]],
            cumulative_from_basis(bx)[:, :, 1:], 0)
        _, jx = _RotationFit._sample_terms(sub_c, bx_base, cum_x, r_x, True, incr_terms)
        gx = np.zeros((3, 3 * n))
        gx[:, 3 * bx_base[0] + np.arange(12)] = -jx[0].reshape(3, 12)
        gx = so3.matrix_from_xyzw(r_x)[0] @ gx
        # A left error e_k of sample k moves its residual by J_r^-1(r_k) R_k^T e_k; the
        # controls move by -H^-1 J^T dr (Gauss-Newton at its optimum).
        m = so3.right_jacobian_inv(res) @ np.swapaxes(so3.matrix_from_xyzw(q), 1, 2)
        sol = np.linalg.solve(h, gx.T).T  # gx H^-1, (3, 3n)
        sol_k = sol[:, cols]  # (3, K, 12)
        gain = -np.einsum('akj,kjb->kab', sol_k, np.einsum('kaj,kab->kjb', jflat, m))
        return k0, k1, gain

    def covariance(self, t_s, sample_cov):
        """
        Covariance of the fit: the samples' covariances through the fit's linear response.

        The fit is a linear smoother in positions (``p(x) = sum_k g_k(x) p_k``) and, to first
        order at its optimum, in the rotations' left errors; each sample's 6x6 covariance goes
        through its two 3x3 gains (``sum_k L_k C_k L_k^T``, the samples independent). Computed on
        the ``2 COVARIANCE_MARGIN_CONTROLS`` controls around the stamp's span. NaN where a
        sample that shapes the stamp has no covariance.
        """
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        out = nan_covariances(x.shape[0])
        if sample_cov is None:
            return out
        cov = np.asarray(sample_cov, dtype=np.float64)
        for j, xj in enumerate(x):
            kp0, kp1, gp = self._position_gains(float(xj))
            kr0, kr1, gr = self._rotation_gains(float(xj))
            k0, k1 = min(kp0, kr0), max(kp1, kr1)
            gains = np.zeros((k1 - k0, 6, 6))
            gains[kp0 - k0:kp1 - k0, :3, :3] = gp
            gains[kr0 - k0:kr1 - k0, 3:, 3:] = gr
            out[j] = np.einsum('kab,kbc,kdc->ad', gains, cov[k0:k1], gains)
        return out

    # --- Segment interface ---------------------------------------------------------------
    @property
    def t_s(self) -> np.ndarray:
        return self._store.t.copy()

    def _eval(self, t_s, n_derivatives: int):
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        tau_r, c_r = self._tau_r.a, self._c_r.a
        base, basis = _basis(tau_r, x, n_derivatives)
        incr = self._w_r.a[base[:, None] + np.arange(_DEGREE)[None, :]]
        q, omega, alpha = cumulative_rotation(
            c_r[base], incr, cumulative_from_basis(basis)[:, :, 1:], n_derivatives)
        tau_p, c_p = self._tau_p.a, self._c_p.a
        base, basis = _basis(tau_p, x, n_derivatives)
        cp = c_p[base[:, None] + np.arange(_DEGREE + 1)[None, :]]
        pos = [np.einsum('mk,mkc->mc', basis[k], cp) for k in range(n_derivatives + 1)]
        return pos, q, omega, alpha

    def evaluate(self, t_s):
        pos, q, _, _ = self._eval(t_s, 0)
        return pos[0], q

    def velocity(self, t_s):
        pos, _, omega, _ = self._eval(t_s, 1)
        return pos[1], omega

    def acceleration(self, t_s):
        pos, _, _, alpha = self._eval(t_s, 2)
        return pos[2], alpha

    def append(self, t_s, p_xyz, q_xyzw):
        self._store.append_after_last(self.name, t_s, p_xyz, q_xyzw)
        n = len(self._store)
        self._n_seen += 1
        if self._pending_choices:
            self._start_pending()
        applied = False
        if is_penalty_choice(self._n_seen):
            st = self._store
            applied = penalty_due(self._n_seen) == self._n_seen
            self._choose_penalty(self._n_seen, st.t, st.p, st.q, now=applied)
        if self._apply_pending() or applied:
            if len(self.penalty_choices) == 1 and n == self._n_seen:
                # The first choice holds for the rows before it too: everything held is
                # refitted once on it (as at CV_MIN_SAMPLES), so a batch build agrees.
                self._refit_all()
                return
        if not self.spacings_chosen and (n <= SPACING_SAMPLES or n >= CV_MIN_SAMPLES):
            # Up to SPACING_SAMPLES samples the median interval still changes (a batch fit of
            # so few is cheap); at CV_MIN_SAMPLES the spacings are chosen and everything held
            # is refitted once on their knots: then a batch build has the same knots.
            self._refit_all()
        else:
            self._refit_window()

    def trim(self, before_s):
        st = self._store
        # Controls whose support ends before before_s are no longer needed.
        for tau_rows, c_rows, w_rows, lam_rows, window in (
                (self._tau_r, self._c_r, self._w_r, self._lamc_r, SMOOTHING_WINDOW_CONTROLS_R),
                (self._tau_p, self._c_p, None, self._lamc_p, SMOOTHING_WINDOW_CONTROLS)):
            tau = tau_rows.a
            s = int(_spans(tau, np.array([float(before_s)]))[0])
            # Keep the window and its context intact for later appends.
            n_keep_from = min(s - _DEGREE, len(c_rows) - window - _N_CONTEXT)
            drop = max(0, n_keep_from)
            tau_rows.drop_front(drop)
            c_rows.drop_front(drop)
            lam_rows.drop_front(drop)
            if w_rows is not None:
                w_rows.drop_front(drop)
        first_tau = min(self._tau_r.a[0], self._tau_p.a[0])
        k = int(np.searchsorted(st.t, first_tau, side='left'))
        st.drop_front(k - 1)
