"""
The ``gp`` method: a continuous-time Gaussian-process smoother on SO(3) x R^3.

Model (Barfoot, Tong and Saerkkae 2014; Anderson and Barfoot 2015, "Full STEAM ahead")
    A white-noise-on-acceleration prior (constant velocity between samples) with power spectral
    densities ``qc_p`` (m^2/s^3) on the linear and ``qc_r`` (rad^2/s^3) on the angular
    acceleration, and Gaussian measurement noise on every sample. The states are
    ``(p_k, v_k)`` and ``(R_k, w_k)`` at the sample stamps (``w_k`` the angular velocity in the
    parent frame). Positions are linear-Gaussian (a Kalman filter and an RTS smoother, exact).
    Rotations use the local variables of Anderson and Barfoot: between states ``k`` and
    ``k + 1``, ``xi(t) = Log(R(t) R_k^T)`` follows the constant-velocity prior with
    ``xi(t_k) = 0``, ``xi'(t_k) = w_k``, ``xi(t_k+1) = Log(R_k+1 R_k^T)`` and
    ``xi'(t_k+1) = J_l^-1(xi) w_k+1``; a sample's residual is ``Log(R_meas R^T)`` (a left
    perturbation, as the covariance contract has it). Perturbations of the states are left ones,
    ``R = exp(d) R_nominal``, so the posterior covariance is already in the contract's order and
    convention. Position and rotation are independent in the model: the off-diagonal 3x3 blocks
    of a sample covariance (position-rotation cross terms) are not used, and the posterior
    covariance has zero cross blocks.

Between states (any stamp, O(1))
    The prior's interpolation between the two neighbouring posterior states: for this prior the
    mean is the cubic Hermite curve of the two states' values and velocities (in ``p`` and in
    ``xi``), and the covariance is ``[Lambda Psi] P_joint [Lambda Psi]^T + Q_interp`` with the
    standard ``Lambda(tau)``, ``Psi(tau)`` of the constant-velocity prior (the rotation part
    linearised with ``J ~ I`` over one bracket). Stamps outside the run get the prior's
    extrapolation of the end state's covariance (``covariance`` only; poses outside are
    ``PoseSpline``'s extrapolation policy).

Batch: the MAP by Gauss-Newton
    The exactly sparse problem: the normal equations of the rotations are block-tridiagonal
    (6x6 blocks), assembled for all states at once and solved as one banded system per step
    (``scipy.linalg.solveh_banded``) until the largest rotation step is below
    ``GN_STEP_TOLERANCE_RAD`` (5 steps on the recordings); positions are one banded solve
    (refined twice). One forward elimination at the solution (the information filter) then
    gives the backward conditionals ``x_k | x_k+1``, the posterior covariances and the newest
    filtered state that appends continue from. 2000 samples: 0.9 s, half of it GCV.

Online (``append``)
    One extended Kalman filter step (O(1), linearised at its own prediction) and the backward
    conditional of the previous state it gives; then ``GP_RELIN_PASSES`` (1) pass of the
    iterated extended Kalman smoother over the newest ``GP_RELIN_WINDOW`` (16) rotations
    (compiled, ``relin_range`` in ``core/_ext/gp.c``): the rotation means are smoothed back,
    and from the first state whose smoothed rotation moved from its linearisation point by more
    than ``GP_RELIN_TOL_RAD`` (5e-5 rad) on, the filter is re-run linearised at the smoothed
    values (the batch's own Jacobians), restarting from the filtered distribution of the state
    before; older states keep their linearisation (its error is second order in the drift). A
    run shorter than the window is re-solved whole. The smoothed states of the newest
    ``GP_LAG`` (64) samples are recomputed lazily (by the first query that needs them, back
    only as far as that query's bracket), and every ``GP_FINAL_CHUNK`` (32) appends the states
    older than ``GP_LAG`` samples are finalised. Positions: the tail is the batch smoother to
    rounding (measured 1e-13 m); a finalised state misses the pull of the samples more than
    ``GP_LAG`` newer (measured 2e-10 m). Rotations against the batch MAP of the same samples,
    at every stamp of the run (synthetic 30 Hz, 2 mm / 0.2 deg, test_methods_gp): 3e-7 rad with
    the estimated density, 1e-8 with a given one, and at most 2.4e-7 over 20 prefixes of a 400
    sample run (the plain filter step, ``_relin_passes = 0``, was 1.4e-5 to 3.2e-5 off); of
    1500 samples, 7.7e-7 at the states finalised by a batch build of 1100 (the fixed lag's
    truncation). EuRoC's noisy 30 Hz samples 1100-1500 appended to a batch of 1100: 7.1e-8 rad
    (the plain filter step 6.3e-5). The numpy path (no build) has no relinearisation.
    The older option ``gp_relinearize=True`` (the relinearisation above is then off): the
    rotations of the unfinalised states (and ``GP_WINDOW_MARGIN`` before them) are re-solved by
    warm-started Gauss-Newton over that window at the first query after an append, the window's
    first state carrying the filter's distribution of it. Measured against the batch: 1e-12 rad
    (given density) and 2e-8 rad (estimated) on the tail; finalised states then differ by the
    fixed lag's truncation, up to 1.3e-6 rad with the estimated density (its kernel is about 5
    samples wide) and 1e-12 with a rougher one. It costs about 3 Gauss-Newton steps over about
    90 states per append.
    Costs (``benchmarks/bench_gp.py --cost-only``: through ``PoseSpline``, EuRoC's noisy 30 Hz
    samples, ``linear`` in the same run): the filter step, the relinearisation and the backward
    pass are compiled (``core/_ext/gp.c``; ``_append_numpy`` and the numpy branch of
    ``_smooth_to`` are the reference of the first and the last, equal to 1e-12 in the tests).
    At load average 6.5 on 2 cores: append median 34 us (linear 4.5 us; the plain filter step
    17-29 us before the relinearisation, 8 states relinearised per append on EuRoC (median));
    the four poses asked 0, 10, 30 and 100 ms behind the newest sample right after it 33 us
    (linear 17 us); one more pose 6.8 us (linear 4.2 us) before ``evaluate_one`` was compiled
    (``eval_one``); compiled, at load 4.9: one pose 2.2 us through ``PoseSpline`` (linear 4.7
    us), 0.87 us from the segment (its plain Python reference 5.4 us). With ``gp_relinearize``
    (now redundant, kept for its window solve): append 67-96 us, the four poses after it 9-12
    ms. A re-estimate (at 32, 64, ..., 1024 samples) re-solves the batch once (O(N)).

Noise and prior density (``gp_noise``, ``gp_qc``)
    Given: ``gp_noise=(sigma_p_m, sigma_r_rad)``, ``gp_qc=(qc_p, qc_r)``. A sample that carries
    a covariance (``covariance=`` rows, ``(6, 6)`` in ROS order, NaN rows for none) uses its
    position and rotation blocks; the others use ``gp_noise``. Not given: estimated per group by
    generalised cross-validation (GCV) of the smoother itself: on a grid of
    ``lambda = sigma^2 / qc`` (then refined) the smoother's ``n RSS / (n - tr H)^2`` is
    minimised (``tr H`` from the smoothed variances), the noise is ``RSS / (n - tr H)`` and
    ``qc = sigma^2 / lambda`` (with a sample's own covariances, ``sigma^2`` is their mean
    variance). Rotations are estimated on their unwrapped rotation vectors
    (``sum Log(R_k R_k-1^T)``). A predictive criterion, not the marginal likelihood: measured in
    issue 18, the marginal likelihood's density gives 1.07-1.25x GCV's error.
    Schedule: from all the samples while fewer than ``GP_ESTIMATE_FIRST`` (32) are held, then
    from the first 32, 64, 128, ... up to ``GP_ESTIMATE_CAP`` (1024), and frozen after. Each
    re-estimate re-runs the filter over the samples held (O(N), at doublings only, so O(1)
    amortised); a spline built by appends and one built in one batch from the same samples
    therefore use the same values. Below ``GP_ESTIMATE_MIN`` samples the provisional
    ``GP_PROVISIONAL_NOISE`` / ``GP_PROVISIONAL_QC`` are used; below ``GP_ESTIMATE_QC_MIN``
    (256) the density's ``lambda`` is capped at ``GP_PROVISIONAL_LAMBDA`` dt^3 (a rough prior):
    a short stretch, a robot standing at start, gives a far too stiff density (EuRoC's first 64
    samples: 1e-6 m^2/s^3 against 0.014 from 1024) and the live answers lagged behind the motion
    (2.1-2.6x the causal anchor in translation; 0.98-1.13x with the cap). The largest re-choice
    is the cap's end at 256: measured, answers already given moved by 1.2 mm RMS (3D; the noise
    is 3.5 mm) and 0.15 deg (noise 0.35 deg), at most 3.7 mm at the run's first sample.

The live position density (``choose_live_density``)
    The positions' density is one per knot interval (``qp``, the interval ending at each state):
    the newest ``GP_LIVE_INTERVALS`` (8) to 15 intervals (``live_start``: they end
    ``GP_LIVE_CHUNK`` (8) at a time) take ``qc_live``, the older ones ``qc_p``. The answers the
    node gives live (at the newest sample and 10, 30, 100 ms behind it at 30 Hz: 0 to 3 samples
    back) lie on the newest intervals, where the posterior is a filter's, and GCV's density (chosen
    for stamps between samples smoothed from both sides) is too stiff there: with one density per
    run the live translation was 1.14 / 1.11 / 1.00 / 1.05x the causal anchor on EuRoC and 1.05 /
    1.03 / 1.08 / 1.15x on fr1_xyz. ``qc_live`` is chosen by the answers' own predictive criterion:
    the leave-one-out residuals of the fixed-lag answers 1, 2 and 3 samples behind each newest
    sample (``_lag_cv_pass``; the newest sample's own leave-one-out residual is the one-step
    prediction error, which asks for a far rougher prior: measured, counting it gave EuRoC 1.07x at
    100 ms). On the recordings it comes out 2.5x (EuRoC) and 1.8x (fr1_xyz) GCV's density. It is
    re-chosen every ``GP_LIVE_EVERY`` (32) samples from the newest ``GP_LIVE_WINDOW`` (256), and
    then all live intervals take it (the positions' filter is re-run from the state before them,
    ``pos_refilter`` in ``core/_ext/gp.c``). A model that is a function of the samples held, so a
    batch build replays it and online == batch stays exact (positions 1e-10 m, the finalised
    states; 3e-13 m on the tail). Offline the whole run but its newest intervals keeps GCV's
    density (offline figures unchanged). Its cost (``bench_gp.py --cost-only``, load 1.9): append
    median 33.1 us (30.0 before), p99 0.77 ms (0.07 before: the re-choice, compiled as ``lag_cv``,
    about 1 ms every 32 appends; its numpy reference ``_lag_cv_pass_numpy`` took 47-62 ms). An
    append moves the answer just given (between the two samples before the newest) by 1.7 mm RMS,
    at most 2.8 mm (noise 3.5 mm in 3D).

A run after a gap (``carried``)
    ``PoseSpline`` starts a new run of the same source (after a dropout) from the previous run's
    noise and densities; the run's own schedule takes over once it holds as many samples as
    they came from. Without it fr1_xyz's second run (after its 0.13 s dropout at sample 339)
    started from provisional values and the live translation there was up to 1.27x the anchor.
"""

from __future__ import annotations

from bisect import bisect_right
import math

import numpy as np
from scipy.linalg import solveh_banded

from pose_interp.core import so3
from pose_interp.core.errors import ConfigError, ConvergenceError, NotEnoughDataError
from pose_interp.core.methods.base import Segment

try:    # the compiled per-append step (setup.py builds it); the numpy reference otherwise
    from pose_interp.core._ext import _gp as _gp_ext
except ImportError:   # pragma: no cover - a source tree without the build
    _gp_ext = None

#: Newest states re-smoothed lazily on query (their answers equal the RTS smoother's).
GP_LAG = 64
#: States older than ``GP_LAG`` are finalised in chunks of this many appends.
GP_FINAL_CHUNK = 32
#: The rotation window starts this many (finalised) states before the first unfinalised one,
#: so that the filter's linearisation at its start has faded out where answers are given.
GP_WINDOW_MARGIN = 16
#: Stopping rule of the window's Gauss-Newton (warm-started: one or two steps).
GN_WINDOW_TOLERANCE_RAD = 1e-10
#: Online relinearisation (module notes): after each append the newest states whose smoothed
#: rotation moved from its linearisation point by more than GP_RELIN_TOL_RAD are relinearised
#: there (the iterated extended Kalman smoother), up to GP_RELIN_PASSES passes (one suffices:
#: measured, a second finds nothing above the tolerance) over at most the
#: newest GP_RELIN_WINDOW states.
GP_RELIN_WINDOW = 16
GP_RELIN_PASSES = 1
GP_RELIN_TOL_RAD = 5e-5
#: Hyper-parameters are estimated from all samples below this count, then at its doublings.
GP_ESTIMATE_FIRST = 32
#: ... up to this many first samples, then frozen.
GP_ESTIMATE_CAP = 1024
#: Below this many samples the provisional values are used.
GP_ESTIMATE_MIN = 8
#: Below this many samples the density's lambda is capped at ``GP_PROVISIONAL_LAMBDA`` dt^3
#: (``choose_hyperparameters`` says why).
GP_ESTIMATE_QC_MIN = 256
GP_PROVISIONAL_LAMBDA = 1.0
#: The newest intervals take the live position density (``choose_live_density``): at least
#: GP_LIVE_INTERVALS of them; they turn to the estimated density GP_LIVE_CHUNK at a time
#: (``live_start``), so that most appends are one plain filter step.
GP_LIVE_INTERVALS = 8
GP_LIVE_CHUNK = 8
#: The live density's criterion: leave-one-out residuals of the fixed-lag answers this many
#: samples behind the newest (module notes); the first samples of the stretch are skipped (the
#: filter's diffuse start).
GP_LIVE_CV_LAGS = (1, 2, 3)
GP_LIVE_CV_SKIP = 8
#: The live density is re-chosen every this many samples from the newest this many (below
#: ``GP_ESTIMATE_FIRST`` samples: at every sample, from all).
GP_LIVE_EVERY = 32
GP_LIVE_WINDOW = 256
#: Provisional noise (m, rad) and densities (m^2/s^3, rad^2/s^3) below ``GP_ESTIMATE_MIN``.
GP_PROVISIONAL_NOISE = (1e-3, 1e-3)
GP_PROVISIONAL_QC = (1.0, 1.0)
#: Floors of the estimated noise (m, rad): a noise-free source must not give 0 variances.
GP_NOISE_FLOOR = (1e-5, 1e-5)
#: GCV grid of log10(lambda / dt^3) (dt the median spacing): coarse, then refined around the
#: best coarse point. The top (an equivalent kernel of about 13 samples, lambda^(1/4)) keeps the
#: normal equations well conditioned on noise-free input, where every lambda fits and GCV picks
#: the top (at 10^6 a noise-free straight line came out 1e-9 m off); a source standing still is
#: smoothed no more than that. Chosen on the recordings: EuRoC 10^0.9 / 10^0.3 (trans / rot).
GCV_COARSE = np.arange(-6.0, 4.51, 0.5)
GCV_FINE = np.arange(-0.5, 0.501, 0.05)
#: The diffuse velocity prior of the GCV's filter, as ``V0 dt^2`` over the noise variance.
GCV_DIFFUSE = 1e4
#: Gauss-Newton (iterated smoother) stopping rule and budget.
GN_STEP_TOLERANCE_RAD = 1e-11
GN_MAX_ITERATIONS = 30
#: Refinement steps of the banded position solve (module notes of ``_information_pass``).
POSITION_REFINEMENTS = 2
#: A last step above this (rad) is a failure (below it, rounding keeps steps from reaching the
#: tolerance; ``gn_last_step_rad`` tells).
GN_FAIL_RAD = 1e-8

_I3 = np.eye(3)
_I6 = np.eye(6)


def _conj(q):
    return (-q[0], -q[1], -q[2], q[3])


def _log_tuple(q):
    """``so3.log`` of one xyzw 4-tuple in plain floats."""
    x, y, z, w = q
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 0.5 * so3.SMALL_ANGLE_RAD:
        k = 2.0 / w * (1.0 + s * s / (3.0 * w * w))
    else:
        k = 2.0 * math.atan2(s, w) / s
    return (x * k, y * k, z * k)


def _jr_inv_matrix(x, y, z):
    """``so3.right_jacobian_inv`` of one rotation vector, as a 3x3 array."""
    th2 = x * x + y * y + z * z
    th = math.sqrt(th2)
    if th < so3.JACOBIAN_SERIES_BELOW_RAD:
        c = 1.0 / 12.0 + th2 / 720.0
    else:
        c = 1.0 / th2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return _I3 + 0.5 * k + c * (k @ k)


# --- small SO(3) helpers on arrays ----------------------------------------------------------
def _jl_inv(xi):
    return so3.right_jacobian_inv(-xi)


def _d_jl_inv_w(xi, w):
    """Derivative of ``J_l^-1(xi) w`` with respect to ``xi`` (the d c / d theta term dropped)."""
    _, _, c = so3._jacobian_coefficients(np.linalg.norm(xi, axis=-1))
    xw = np.einsum('...i,...i->...', xi, w)
    outer = xi[..., :, None] * w[..., None, :] - 2.0 * w[..., :, None] * xi[..., None, :]
    return 0.5 * so3.hat(w) + c[..., None, None] * (xw[..., None, None] * _I3 + outer)


def _q2(h):
    """The constant-velocity prior's covariance over ``h`` for unit density, ``(..., 2, 2)``."""
    h = np.asarray(h, dtype=np.float64)
    return np.stack([np.stack([h ** 3 / 3.0, h ** 2 / 2.0], -1),
                     np.stack([h ** 2 / 2.0, h], -1)], -2)


def _kron3(m2):
    """``(..., 2, 2)`` -> ``(..., 6, 6)``: each entry times the 3x3 identity."""
    return np.einsum('...ij,kl->...ikjl', m2, _I3).reshape(m2.shape[:-2] + (6, 6))


def _rot_factors(q0, w0, q1, w1, h):
    """
    Linearised rotation prior between nominal states 0 and 1 (arrays of ``n`` brackets).

    With ``R = exp(d) R_nominal`` and ``w = w_nominal + dw`` the prior's residual is
    ``e0 + A x0 + B x1`` (``x = [d, dw]``): returns ``e0, A, B``.
    """
    xi = so3.log(so3.compose(q1, so3.inverse(q0)))
    jli = _jl_inv(xi)
    jri = so3.right_jacobian_inv(xi)
    m = _d_jl_inv_w(xi, w1)
    n = xi.shape[0]
    e0 = np.concatenate([xi - h[:, None] * w0, np.einsum('nij,nj->ni', jli, w1) - w0], axis=1)
    b = np.zeros((n, 6, 6))
    b[:, :3, :3] = jli
    b[:, 3:, :3] = m @ jli
    b[:, 3:, 3:] = jli
    a = np.zeros((n, 6, 6))
    a[:, :3, :3] = -jri
    a[:, :3, 3:] = -h[:, None, None] * _I3
    a[:, 3:, :3] = -(m @ jri)
    a[:, 3:, 3:] = -_I3
    return e0, a, b


def _rot_transition(q0, w0, q1, w1, h, qc):
    """``_rot_factors`` in transition form ``x1 = F x0 + u + noise(Qp)``."""
    e0, a, b = _rot_factors(q0, w0, q1, w1, h)
    b_inv = np.linalg.inv(b)
    f = -(b_inv @ a)
    u = -np.einsum('nij,nj->ni', b_inv, e0)
    qp = b_inv @ (qc * _kron3(_q2(h))) @ np.swapaxes(b_inv, -1, -2)
    return f, u, qp


def _pos_transition(h, qc):
    n = h.shape[0]
    f = np.tile(_I6, (n, 1, 1))
    f[:, :3, 3:] = h[:, None, None] * _I3
    # qc: one density, or one per interval ``(n,)`` (the live intervals have their own).
    return f, np.zeros((n, 6)), np.reshape(qc, (-1, 1, 1)) * _kron3(_q2(h))


def _sym(m):
    return 0.5 * (m + np.swapaxes(m, -1, -2))


# Positions in the banded (LAPACK upper) storage of the rotation normal equations: the 6x6
# diagonal blocks' upper triangles and the blocks between neighbours (bandwidth 11).
_BAND_U = 11
_DR, _DC = np.triu_indices(6)
_OR, _OC = np.meshgrid(np.arange(6), np.arange(6), indexing='ij')
_OR, _OC = _OR.ravel(), _OC.ravel()


def _normal_blocks(hm, wm, y, e0, fa, fb, qi):
    """
    Block-tridiagonal normal equations of one group about its nominal.

    Measurements ``y_k = H_k x_k[:3] + noise(W_k^-1)``, priors ``e0 + A x_k + B x_k+1`` with
    information ``qi``. Returns the diagonal blocks ``(N, 6, 6)``, the part of each diagonal
    block that comes from the prior to the next state (``A^T Qi A``, ``(N-1, 6, 6)``), the blocks
    between neighbours ``(N-1, 6, 6)``, the right-hand side ``(N, 6)`` and the part of it that
    comes from the prior to the next state ``(N-1, 6)``.
    """
    n = hm.shape[0]
    diag = np.zeros((n, 6, 6))
    rhs = np.zeros((n, 6))
    htw = np.swapaxes(hm, -1, -2) @ wm
    diag[:, :3, :3] = htw @ hm
    rhs[:, :3] = np.einsum('nij,nj->ni', htw, y)
    at_qi = np.swapaxes(fa, -1, -2) @ qi
    bt_qi = np.swapaxes(fb, -1, -2) @ qi
    ahead = at_qi @ fa
    diag[:-1] += ahead
    diag[1:] += bt_qi @ fb
    off = at_qi @ fb
    rhs_ahead = np.zeros((n - 1, 6))
    if e0 is not None:
        rhs_ahead = -np.einsum('nij,nj->ni', at_qi, e0)
        rhs[:-1] += rhs_ahead
        rhs[1:] -= np.einsum('nij,nj->ni', bt_qi, e0)
    return diag, ahead, off, rhs, rhs_ahead


def _banded_solve(diag, off, rhs):
    """Solve the block-tridiagonal SPD system in one banded LAPACK call: ``(N, 6)``."""
    n = diag.shape[0]
    ab = np.zeros((_BAND_U + 1, 6 * n))
    base = 6 * np.arange(n)[:, None]
    ab[_BAND_U + _DR - _DC, base + _DC] = diag[:, _DR, _DC]
    base = 6 * np.arange(n - 1)[:, None]
    ab[_BAND_U + _OR - _OC - 6, base + 6 + _OC] = off[:, _OR, _OC]
    return solveh_banded(ab, rhs.ravel()).reshape(n, 6)


def _block_matvec(diag, off, x):
    """The block-tridiagonal matrix times ``x`` ``(N, 6)``."""
    y = np.einsum('nij,nj->ni', diag, x)
    y[:-1] += np.einsum('nij,nj->ni', off, x[1:])
    y[1:] += np.einsum('nji,nj->ni', off, x[:-1])
    return y


def _rotation_blocks(nom_q, nom_w, z_q, r_cov, h, qc, weights=None):
    e0, fa, fb = _rot_factors(nom_q[:-1], nom_w[:-1], nom_q[1:], nom_w[1:], h)
    qi = np.linalg.inv(qc * _kron3(_q2(h)))
    eps = so3.log(so3.compose(z_q, so3.inverse(nom_q)))
    wm = np.linalg.inv(r_cov) if weights is None else weights
    return _normal_blocks(so3.right_jacobian_inv(eps), wm, eps, e0, fa, fb, qi)


def _position_blocks(z_p, r_cov, h, qc):
    n = z_p.shape[0]
    f, _, qp = _pos_transition(h, qc)
    hm = np.broadcast_to(_I3, (n, 3, 3))
    eye = np.broadcast_to(_I6, (n - 1, 6, 6))
    return _normal_blocks(hm, np.linalg.inv(r_cov), z_p, None, -f, eye, np.linalg.inv(qp))


# --- the hyper-parameters --------------------------------------------------------------------
def _check_pair(name: str, value):
    """``None`` or an empty sequence (estimated), or two positive finite floats."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise ConfigError(f'{name}={value!r}: must be two positive numbers') from err
    if arr.size == 0:
        return None
    if arr.size != 2 or not np.all(np.isfinite(arr)) or not np.all(arr > 0.0):
        raise ConfigError(f'{name}={value!r}: must be two positive finite numbers '
                          f'(position, rotation), or empty for estimated')
    return float(arr[0]), float(arr[1])


def live_start(n: int) -> int:
    """The first live interval (its end state, from the run's first) of ``n`` held states."""
    return max(1, GP_LIVE_CHUNK * ((n - GP_LIVE_INTERVALS) // GP_LIVE_CHUNK))


def estimate_count(n: int) -> int:
    """How many first samples of ``n`` the hyper-parameters are estimated from (the schedule)."""
    if n < GP_ESTIMATE_FIRST:
        return n
    m = GP_ESTIMATE_FIRST
    while 2 * m <= min(n, GP_ESTIMATE_CAP):
        m *= 2
    return m


def _gcv_pass(t, y, log_lam):
    """
    GCV of the constant-velocity smoother for each ``lambda`` (vectorised over groups and grid).

    ``y`` is ``(g, n, 3)`` (groups, samples, axes; the axes share one covariance recursion),
    ``log_lam`` ``(g, m)``. Unit noise variance, density ``1 / lambda``. Returns the GCV score,
    the residual sum of squares and ``tr H`` (over the three axes), each ``(g, m)``.
    """
    n = t.shape[0]
    qc = 10.0 ** (-log_lam)[..., None]                      # (g, m, 1)
    dt = np.diff(t)
    big = GCV_DIFFUSE / max(float(np.median(dt)), 1e-12) ** 2
    shape = log_lam.shape
    # Filtered mean (p, v per axis) and the shared 2x2 covariance (a, b; b, c).
    mp = np.empty(shape + (n, 3))
    mv = np.empty(shape + (n, 3))
    fa = np.empty(shape + (n,))
    fb = np.empty(shape + (n,))
    fc = np.empty(shape + (n,))
    pa = np.empty(shape + (n,))
    pb = np.empty(shape + (n,))
    pc = np.empty(shape + (n,))
    # First sample: position measured (unit variance), velocity diffuse.
    mp[..., 0, :] = y[:, None, 0, :]
    mv[..., 0, :] = 0.0
    fa[..., 0], fb[..., 0], fc[..., 0] = 1.0, 0.0, big
    for k in range(1, n):
        h = dt[k - 1]
        q = qc[..., 0]
        a0, b0, c0 = fa[..., k - 1], fb[..., k - 1], fc[..., k - 1]
        a = a0 + 2.0 * h * b0 + h * h * c0 + q * h ** 3 / 3.0
        b = b0 + h * c0 + q * h * h / 2.0
        c = c0 + q * h
        pa[..., k], pb[..., k], pc[..., k] = a, b, c
        xp = mp[..., k - 1, :] + h * mv[..., k - 1, :]
        xv = mv[..., k - 1, :]
        s = a + 1.0
        ka, kb = a / s, b / s
        nu = y[:, None, k, :] - xp
        mp[..., k, :] = xp + ka[..., None] * nu
        mv[..., k, :] = xv + kb[..., None] * nu
        fa[..., k] = a - ka * a
        fb[..., k] = b - ka * b
        fc[..., k] = c - kb * b
    # Backward RTS pass: smoothed means and position variances.
    sp = mp[..., n - 1, :].copy()
    sv = mv[..., n - 1, :].copy()
    sa, sb, sc = fa[..., n - 1].copy(), fb[..., n - 1].copy(), fc[..., n - 1].copy()
    rss = np.sum((y[:, None, n - 1, :] - sp) ** 2, axis=-1)
    tr = sa.copy()
    for k in range(n - 2, -1, -1):
        h = dt[k]
        a0, b0, c0 = fa[..., k], fb[..., k], fc[..., k]
        a1, b1, c1 = pa[..., k + 1], pb[..., k + 1], pc[..., k + 1]
        # G = P F^T Pp^-1 with F = [[1, h], [0, 1]].
        pf00, pf01 = a0 + h * b0, b0
        pf10, pf11 = b0 + h * c0, c0
        det = a1 * c1 - b1 * b1
        i00, i01, i11 = c1 / det, -b1 / det, a1 / det
        g00, g01 = pf00 * i00 + pf01 * i01, pf00 * i01 + pf01 * i11
        g10, g11 = pf10 * i00 + pf11 * i01, pf10 * i01 + pf11 * i11
        dp = sp - (mp[..., k, :] + h * mv[..., k, :])
        dv = sv - mv[..., k, :]
        sp = mp[..., k, :] + g00[..., None] * dp + g01[..., None] * dv
        sv = mv[..., k, :] + g10[..., None] * dp + g11[..., None] * dv
        # P_s = P + G (Ps_next - Pp) G^T, position entry only needs the full next matrix.
        da, db, dc = sa - a1, sb - b1, sc - c1
        na = a0 + g00 * (g00 * da + g01 * db) + g01 * (g00 * db + g01 * dc)
        nb = b0 + g00 * (g10 * da + g11 * db) + g01 * (g10 * db + g11 * dc)
        nc = c0 + g10 * (g10 * da + g11 * db) + g11 * (g10 * db + g11 * dc)
        sa, sb, sc = na, nb, nc
        rss += np.sum((y[:, None, k, :] - sp) ** 2, axis=-1)
        tr += sa
    tr3 = 3.0 * tr
    dof = np.maximum(3.0 * n - tr3, 1e-9)
    return 3.0 * n * rss / dof ** 2, rss, tr3


def _gcv_choose(t, y):
    """GCV's ``lambda`` and noise variance per group: ``y`` ``(g, n, 3)`` -> two ``(g,)``."""
    g = y.shape[0]
    dt3 = max(float(np.median(np.diff(t))), 1e-12) ** 3
    base = math.log10(dt3)
    coarse = np.broadcast_to(base + GCV_COARSE, (g, GCV_COARSE.size))
    score, _, _ = _gcv_pass(t, y, coarse)
    best = coarse[np.arange(g), np.argmin(score, axis=1)]
    fine = best[:, None] + GCV_FINE[None, :]
    score, rss, tr = _gcv_pass(t, y, fine)
    j = np.argmin(score, axis=1)
    idx = np.arange(g)
    log_lam = fine[idx, j]
    var = rss[idx, j] / np.maximum(3.0 * t.shape[0] - tr[idx, j], 1e-9)
    return 10.0 ** log_lam, var


def unwrapped_rotvecs(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation vectors ``sum_k Log(R_k R_k-1^T)`` from 0: a locally linear view of a path."""
    rel = so3.log(so3.compose(q_xyzw[1:], so3.inverse(q_xyzw[:-1])))
    return np.concatenate([np.zeros((1, 3)), np.cumsum(rel, axis=0)])


def choose_hyperparameters(t_s, p_xyz, q_xyzw, given_noise=None, given_qc=None,
                           cov_var=(None, None)):
    """
    Noise variances and densities ``((r_p, r_r), (qc_p, qc_r))`` for the samples given.

    ``given_noise`` / ``given_qc`` (pairs or None) win; what is missing is estimated by GCV
    (module notes). ``cov_var`` are the mean variances of the samples' own covariances per group
    (None where they carry none); they set the density's scale when given.
    """
    noise = None if given_noise is None else (given_noise[0] ** 2, given_noise[1] ** 2)
    if noise is not None and given_qc is not None:
        return noise, tuple(given_qc)
    n = len(t_s)
    if n < GP_ESTIMATE_MIN:
        noise = noise or (GP_PROVISIONAL_NOISE[0] ** 2, GP_PROVISIONAL_NOISE[1] ** 2)
        return noise, tuple(given_qc or GP_PROVISIONAL_QC)
    y = np.stack([np.asarray(p_xyz, dtype=np.float64), unwrapped_rotvecs(q_xyzw)])
    lam, var = _gcv_choose(np.asarray(t_s, dtype=np.float64), y)
    floors = (GP_NOISE_FLOOR[0] ** 2, GP_NOISE_FLOOR[1] ** 2)
    est_noise = tuple(max(float(v), f) for v, f in zip(var, floors))
    if noise is None:
        noise = est_noise
    if given_qc is not None:
        return noise, tuple(given_qc)
    scale = [cov_var[i] if cov_var[i] is not None else noise[i] for i in range(2)]
    if n < GP_ESTIMATE_QC_MIN:
        # Too few samples for the density: a short stretch (a robot standing at start) gives a
        # far too stiff prior, and live answers lag badly when it moves (measured on EuRoC:
        # 1e-6 m^2/s^3 from its first 64 samples, 0.014 from 1024). A rough provisional prior
        # costs little live (it tends to lerp), so lambda is capped at GP_PROVISIONAL_LAMBDA.
        cap = GP_PROVISIONAL_LAMBDA * max(float(np.median(np.diff(t_s))), 1e-12) ** 3
        lam = np.minimum(lam, cap)
    return noise, (scale[0] / float(lam[0]), scale[1] / float(lam[1]))


def _lag_cv_pass(t, y, log_lam, compiled: bool = True):
    """``_lag_cv_pass_numpy``, compiled (``lag_cv`` in ``core/_ext/gp.c``) where built."""
    if _gp_ext is None or not compiled:
        return _lag_cv_pass_numpy(t, y, log_lam)
    t = np.ascontiguousarray(t, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    log_lam = np.ascontiguousarray(log_lam, dtype=np.float64)
    score = np.zeros(log_lam.shape[0])
    deepest = max(GP_LIVE_CV_LAGS)
    mask = sum(1 << lag for lag in GP_LIVE_CV_LAGS)
    big = GCV_DIFFUSE / max(float(np.median(np.diff(t))), 1e-12) ** 2
    _gp_ext.lag_cv(t, y, log_lam, score, max(GP_LIVE_CV_SKIP, deepest), deepest, mask, big)
    return score


def _lag_cv_pass_numpy(t, y, log_lam):
    """
    Leave-one-out score of the fixed-lag answers for each ``lambda`` (positions, unit noise).

    ``y`` is ``(n, 3)`` over the noise's standard deviation, ``log_lam`` ``(m,)``. At each
    sample ``k`` the filter's answer at the samples ``k - l`` (``l`` in ``GP_LIVE_CV_LAGS``) is
    smoothed back from ``k``; its leave-one-out residual is ``(y - x) / (1 - P)`` (``P`` the
    answer's variance over the noise's, its leverage). Returns the sum of their squares ``(m,)``.
    """
    n = t.shape[0]
    m = log_lam.shape[0]
    qc = 10.0 ** (-log_lam)
    dt = np.diff(t)
    big = GCV_DIFFUSE / max(float(np.median(dt)), 1e-12) ** 2
    deepest = max(GP_LIVE_CV_LAGS)
    mp = np.empty((n, m, 3))
    mv = np.empty((n, m, 3))
    fa, fb, fc = np.empty((n, m)), np.empty((n, m)), np.empty((n, m))
    pa, pb, pc = np.empty((n, m)), np.empty((n, m)), np.empty((n, m))
    mp[0] = y[0]
    mv[0] = 0.0
    fa[0], fb[0], fc[0] = 1.0, 0.0, big
    for k in range(1, n):
        h = dt[k - 1]
        a0, b0, c0 = fa[k - 1], fb[k - 1], fc[k - 1]
        a = a0 + 2.0 * h * b0 + h * h * c0 + qc * h ** 3 / 3.0
        b = b0 + h * c0 + qc * h * h / 2.0
        c = c0 + qc * h
        pa[k], pb[k], pc[k] = a, b, c
        xp = mp[k - 1] + h * mv[k - 1]
        nu = y[k] - xp
        s = a + 1.0
        ka, kb = a / s, b / s
        mp[k] = xp + ka[:, None] * nu
        mv[k] = mv[k - 1] + kb[:, None] * nu
        fa[k], fb[k], fc[k] = a - ka * a, b - ka * b, c - kb * b
    # The backward steps from every newest sample k at once (they are independent given the
    # filter): after i steps the smoothed state of k - i given the samples up to k.
    ks = np.arange(max(GP_LIVE_CV_SKIP, deepest), n)
    sp, sv = mp[ks], mv[ks]
    sa, sb, sc = fa[ks], fb[ks], fc[ks]
    score = np.zeros(m)
    for lag in range(1, deepest + 1):
        j = ks - lag
        hh = dt[j][:, None]
        a0, b0, c0 = fa[j], fb[j], fc[j]
        a1, b1, c1 = pa[j + 1], pb[j + 1], pc[j + 1]
        pf00, pf01, pf10, pf11 = a0 + hh * b0, b0, b0 + hh * c0, c0
        det = a1 * c1 - b1 * b1
        i00, i01, i11 = c1 / det, -b1 / det, a1 / det
        g00, g01 = pf00 * i00 + pf01 * i01, pf00 * i01 + pf01 * i11
        g10, g11 = pf10 * i00 + pf11 * i01, pf10 * i01 + pf11 * i11
        dp = sp - (mp[j] + hh[..., None] * mv[j])
        dv = sv - mv[j]
        sp = mp[j] + g00[..., None] * dp + g01[..., None] * dv
        sv = mv[j] + g10[..., None] * dp + g11[..., None] * dv
        da, db, dc = sa - a1, sb - b1, sc - c1
        na = a0 + g00 * (g00 * da + g01 * db) + g01 * (g00 * db + g01 * dc)
        nb = b0 + g00 * (g10 * da + g11 * db) + g01 * (g10 * db + g11 * dc)
        nc = c0 + g10 * (g10 * da + g11 * db) + g11 * (g10 * db + g11 * dc)
        sa, sb, sc = na, nb, nc
        if lag in GP_LIVE_CV_LAGS:
            res = (y[j][:, None, :] - sp) / np.maximum(1.0 - sa, 1e-9)[..., None]
            score += np.sum(res * res, axis=(0, 2))
    return score


def choose_live_density(t_s, p_xyz, scale_p: float) -> float:
    """
    The live position density ``qc_p`` of the newest ``GP_LIVE_INTERVALS`` intervals.

    ``lambda`` minimises the leave-one-out residuals of the fixed-lag answers 1 to 3 samples
    behind the newest (``_lag_cv_pass``; the same grids as GCV) on the samples given over
    ``sqrt(scale_p)`` (the noise variance, or the samples' own mean variance), and the density
    is ``scale_p / lambda`` (module notes). Below ``GP_ESTIMATE_QC_MIN`` samples
    ``lambda`` has the same cap as GCV's.
    """
    t = np.asarray(t_s, dtype=np.float64)
    y = np.asarray(p_xyz, dtype=np.float64) / math.sqrt(scale_p)
    base = math.log10(max(float(np.median(np.diff(t))), 1e-12) ** 3)
    coarse = base + GCV_COARSE
    best = coarse[int(np.argmin(_lag_cv_pass(t, y, coarse)))]
    fine = best + GCV_FINE
    lam = 10.0 ** float(fine[int(np.argmin(_lag_cv_pass(t, y, fine)))])
    if t.shape[0] < GP_ESTIMATE_QC_MIN:
        lam = min(lam, GP_PROVISIONAL_LAMBDA * max(float(np.median(np.diff(t))), 1e-12) ** 3)
    return scale_p / lam


# --- storage ----------------------------------------------------------------------------------
_FIELDS = {
    't': (), 'zp': (3,), 'zq': (4,), 'rm': (2, 3, 3),
    'ain_q': (4,), 'ain_w': (3,),          # anchor of x_k in the conditional of k - 1
    'a_q': (4,), 'a_w': (3,),              # anchor of x_k in its own conditional
    'c': (2, 6), 'g': (2, 6, 6), 'sc': (2, 6, 6),   # x_k | x_k+1
    'sp': (6,), 'sq': (4,), 'sw': (3,), 'ps': (2, 6, 6), 'cs': (2, 6, 6),  # smoothed
    'hc': (), 'cb': (2, 3, 3),             # the sample's own covariance blocks, if it has one
    'pf': (6, 6), 'fq': (4,), 'fw': (3,),  # filtered rotation (the window's prior)
    'qp': (),                              # position density of the interval ending here
    'fpm': (6,), 'fpc': (6, 6),            # filtered position (the live intervals' restart)
}


class _States:
    """Per-state rows in growable arrays (amortised O(1) append and front drop)."""

    def __init__(self, capacity: int = 64):
        self.lo = 0
        self.n = 0
        self.a = {k: np.zeros((capacity,) + s) for k, s in _FIELDS.items()}

    def __len__(self):
        return self.n - self.lo

    def grow(self, k: int = 1) -> tuple[int, int]:
        """
        Make room for ``k`` more rows: ``(first new row, shift)``.

        ``shift`` is how many rows the absolute indices moved down (a compaction), else 0.
        """
        cap = next(iter(self.a.values())).shape[0]
        shift = 0
        if self.n + k > cap:
            shift = self.lo
            keep = self.n - self.lo
            new_cap = max(64, 2 * (keep + k))
            for key, arr in self.a.items():
                fresh = np.zeros((new_cap,) + arr.shape[1:])
                fresh[:keep] = arr[self.lo:self.n]
                self.a[key] = fresh
            self.n = keep
            self.lo = 0
        start = self.n
        self.n += k
        return start, shift


class GPSegment(Segment):
    """
    Gaussian-process (constant-velocity prior) smoother on SO(3) x R^3 (module notes).

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing float seconds, ``N >= 2``.
    p_xyz : numpy.ndarray, shape (N, 3)
    q_xyzw : numpy.ndarray, shape (N, 4)
        Unit, sign-continuous quaternions ``q_parent_child``.
    covariance : numpy.ndarray, shape (N, 6, 6), optional
        Per-sample covariances in ROS order (left perturbation); all-NaN rows for none.
    gp_noise : (float, float), optional
        Measurement noise ``(sigma_p_m, sigma_r_rad)`` of samples without a covariance.
    gp_qc : (float, float), optional
        Power spectral densities ``(qc_p, qc_r)`` (m^2/s^3, rad^2/s^3) of the prior.
    gp_relinearize : bool
        Re-solve the unfinalised rotations by Gauss-Newton online (module notes); default
        False.

    Attributes
    ----------
    noise_var, qc : tuple of float
        The values in use (position, rotation); ``n_estimated`` samples they came from.
    """

    name = 'gp'
    interpolating = False
    uses_covariance = True
    carries_estimates = True

    def __init__(self, t_s, p_xyz, q_xyzw, covariance=None, **options):
        # 'carried': the previous run's estimates (PoseSpline passes them; ``carried``).
        self._carried = options.pop('carried', None)
        unknown = sorted(set(options) - {'gp_noise', 'gp_qc', 'gp_relinearize'})
        if unknown:
            raise ConfigError(f'method gp takes the options gp_noise, gp_qc and gp_relinearize, '
                              f'got {unknown}')
        relin = options.get('gp_relinearize', False)
        if not isinstance(relin, (bool, np.bool_)):
            raise ConfigError(f'gp_relinearize={relin!r}: must be True or False')
        self._relinearize = bool(relin)
        # Whether appends take the compiled step (tests compare it with the numpy one), and
        # its relinearisation passes (compiled only; 0: the plain filter step).
        self._compiled = True
        self._relin_passes = GP_RELIN_PASSES
        self._given_noise = _check_pair('gp_noise', options.get('gp_noise'))
        self._given_qc = _check_pair('gp_qc', options.get('gp_qc'))
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if t.shape[0] < 2:
            raise NotEnoughDataError(f'method gp needs at least 2 samples, got {t.shape[0]}')
        p = np.asarray(p_xyz, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(q_xyzw, dtype=np.float64).reshape(-1, 4)
        self._st = _States(max(64, 2 * t.shape[0]))
        st = self._st
        k0, _ = st.grow(t.shape[0])
        st.a['t'][k0:st.n] = t
        st.a['zp'][k0:st.n] = p
        st.a['zq'][k0:st.n] = q
        if covariance is not None:
            cov = np.asarray(covariance, dtype=np.float64).reshape(-1, 6, 6)
            for i in range(cov.shape[0]):
                self._store_cov(k0 + i, cov[i])
        self.n_estimated = 0
        # Work arrays of the per-append prediction (their constant entries set once).
        self._f_buf = np.tile(_I6, (2, 1, 1))
        self._f_buf[1, 3:, :3] = 0.0
        self._q_buf = np.zeros((2, 6, 6))
        self._b_buf = np.zeros((6, 6))
        self._qk_buf = np.zeros((6, 6))
        self._estimate_and_refilter()

    # --- covariances of the samples -------------------------------------------------------------
    def _store_cov(self, k: int, cov) -> None:
        a = self._st.a
        a['hc'][k] = 0.0
        if cov is None:
            return
        cov = np.asarray(cov, dtype=np.float64).reshape(6, 6)
        if np.all(np.isfinite(cov)):
            a['hc'][k] = 1.0
            # The noise floor's variance is added: a positive semi-definite covariance with a
            # zero row (a planar localiser's z, roll and pitch) stays invertible.
            a['cb'][k, 0] = cov[:3, :3] + GP_NOISE_FLOOR[0] ** 2 * _I3
            a['cb'][k, 1] = cov[3:, 3:] + GP_NOISE_FLOOR[1] ** 2 * _I3

    def _cov_means(self, lo: int, hi: int):
        a = self._st.a
        has = a['hc'][lo:hi] > 0.0
        if not np.any(has):
            return (None, None)
        tr = np.trace(a['cb'][lo:hi][has], axis1=-2, axis2=-1) / 3.0     # (n, 2)
        return (float(np.mean(tr[:, 0])), float(np.mean(tr[:, 1])))

    def _fill_rm(self, lo: int, hi: int) -> None:
        a = self._st.a
        rm = a['rm']
        rm[lo:hi, 0] = self.noise_var[0] * _I3
        rm[lo:hi, 1] = self.noise_var[1] * _I3
        has = a['hc'][lo:hi] > 0.0
        if np.any(has):
            rm[lo:hi][has] = a['cb'][lo:hi][has]

    # --- estimation and full (re)solves ---------------------------------------------------------
    def carried(self) -> dict:
        """The estimates in use, for the next run of the same source (``_inherits``)."""
        n = self.n_estimated
        if self._inherits():
            n = max(n, self._carried['n'])
        return {'noise_var': self.noise_var, 'qc': self.qc, 'qc_live': self.qc_live, 'n': n}

    def _inherits(self, m: int | None = None) -> bool:
        """
        Whether the previous run's estimates are used (a run after a gap).

        A run that follows a gap keeps them until it holds as many samples as they came from
        (its own schedule then takes over).
        """
        if self._carried is None:
            return False
        st = self._st
        return (estimate_count(st.n - st.lo) if m is None else m) < self._carried['n']

    def _estimate_and_refilter(self) -> None:
        st = self._st
        lo, n = st.lo, st.n
        m = estimate_count(n - lo)
        a = st.a
        if self._inherits(m):
            c = self._carried
            self.noise_var = c['noise_var'] if self._given_noise is None else (
                self._given_noise[0] ** 2, self._given_noise[1] ** 2)
            self.qc = c['qc'] if self._given_qc is None else tuple(self._given_qc)
            self.qc_live = c['qc_live'] if self._given_qc is None else self.qc[0]
            self.n_estimated = m
            self._fill_rm(lo, n)
            self._solve_batch()
            return
        self.noise_var, self.qc = choose_hyperparameters(
            a['t'][lo:lo + m], a['zp'][lo:lo + m], a['zq'][lo:lo + m],
            self._given_noise, self._given_qc, self._cov_means(lo, lo + m))
        self.n_estimated = m
        self._choose_live()
        self._fill_rm(lo, n)
        self._solve_batch()

    def _choose_live(self) -> None:
        """The live position density from the newest samples at the last schedule point."""
        st = self._st
        a = st.a
        n_held = st.n - st.lo
        if self._inherits():
            self.qc_live = self._carried['qc_live'] if self._given_qc is None else self.qc[0]
            return
        self.qc_live = self.qc[0]
        end = n_held if n_held < GP_ESTIMATE_FIRST else n_held - n_held % GP_LIVE_EVERY
        i0, i1 = st.lo + max(0, end - GP_LIVE_WINDOW), st.lo + end
        if self._given_qc is None and i1 - i0 >= GP_ESTIMATE_MIN:
            cov_p = self._cov_means(i0, i1)[0]
            self.qc_live = choose_live_density(a['t'][i0:i1], a['zp'][i0:i1],
                                               cov_p if cov_p is not None else self.noise_var[0])

    def _solve_batch(self) -> None:
        """The MAP of all samples held: iterated smoother to convergence (module notes)."""
        st = self._st
        a = st.a
        lo, n = st.lo, st.n
        t = a['t'][lo:n]
        h = np.diff(t)
        a['qp'][lo:n] = self.qc[0]
        a['qp'][lo + live_start(n - lo):n] = self.qc_live
        # Initial nominal: the samples, velocities from neighbouring differences.
        nom_q = a['zq'][lo:n].copy()
        rel = so3.log(so3.compose(nom_q[1:], so3.inverse(nom_q[:-1]))) / h[:, None]
        nom_w = np.concatenate([rel, rel[-1:]])
        for it in range(GN_MAX_ITERATIONS):
            diag, _, off, rhs, _ = _rotation_blocks(nom_q, nom_w, a['zq'][lo:n],
                                                    a['rm'][lo:n, 1], h, self.qc[1])
            step = _banded_solve(diag, off, rhs)
            nom_q = so3.compose(so3.exp(step[:, :3]), nom_q)
            nom_w = nom_w + step[:, 3:]
            dmax = float(np.max(np.abs(step[:, :3])))
            if dmax < GN_STEP_TOLERANCE_RAD:
                break
        self.gn_iterations, self.gn_last_step_rad = it + 1, dmax
        self._information_pass(nom_q, nom_w, h)
        if dmax > GN_FAIL_RAD:
            raise ConvergenceError(
                f'method gp: Gauss-Newton did not converge in {GN_MAX_ITERATIONS} iterations '
                f'(last rotation step {dmax:.3g} rad)')
        self._n_final = max(lo, n - GP_LAG)
        self._valid_lo = lo

    def _information_pass(self, nom_q, nom_w, h) -> None:
        """
        At the MAP: the conditionals ``x_k | x_k+1``, the newest filtered state, the smoothed.

        The forward block elimination of the normal equations is the information filter: its
        Schur complement ``S_k`` is the information of ``x_k`` given the samples up to ``k``.
        Positions are solved here (one banded solve, exact); rotations are about their
        converged nominal, where the right-hand side is zero.
        """
        st = self._st
        a = st.a
        lo, n = st.lo, st.n
        pd, pa, po, pr, _ = _position_blocks(a['zp'][lo:n], a['rm'][lo:n, 0], h,
                                             a['qp'][lo + 1:n])
        nom_p = _banded_solve(pd, po, pr)
        # Iterative refinement: the normal equations square the condition number (a noise-free
        # straight line, where GCV picks the stiffest prior, lost 1e-9 m without it).
        for _ in range(POSITION_REFINEMENTS):
            nom_p = nom_p + _banded_solve(pd, po, pr - _block_matvec(pd, po, nom_p))
        rd, ra, ro, rr, r_ahead = _rotation_blocks(nom_q, nom_w, a['zq'][lo:n],
                                                   a['rm'][lo:n, 1], h, self.qc[1])
        diag = np.stack([pd, rd], axis=1)           # (N, 2, 6, 6)
        ahead = np.stack([pa, ra], axis=1)
        off = np.stack([po, ro], axis=1)
        a['ain_q'][lo:n] = nom_q
        a['ain_w'][lo:n] = nom_w
        a['a_q'][lo:n] = nom_q
        a['a_w'][lo:n] = nom_w
        g_all, sc_all, pf_all = a['g'], a['sc'], a['pf']
        # The rotations' filtered means (the window's prior, _solve_window) from the
        # eliminated right-hand side, which is ~0 at the solution once the next prior is in.
        filt = np.zeros((n, 6))
        y = rr[0]
        y_p = pr[0]
        s_full = diag[0]
        # The filtered positions where the live intervals' appends restart (append).
        live_lo = max(1, live_start(n - lo) - 1)
        for i in range(n - 1):
            s_inv = np.linalg.inv(s_full)
            g = -(s_inv @ off[i])
            g_all[lo + i] = g
            sc_all[lo + i] = _sym(s_inv)
            if i:   # the first state's velocity has no information of its own (diffuse)
                pf = np.linalg.inv(s_full[1] - ahead[i, 1])
                pf_all[lo + i] = pf
                filt[i] = pf @ (y - r_ahead[i])
            if i >= live_lo:
                fpc = _sym(np.linalg.inv(s_full[0] - ahead[i, 0]))
                a['fpc'][lo + i] = fpc
                a['fpm'][lo + i] = fpc @ y_p
            y = rr[i + 1] + g[1].T @ y
            y_p = pr[i + 1] + g[0].T @ y_p
            s_full = diag[i + 1] + np.swapaxes(off[i], -1, -2) @ g
        c = np.zeros((n - 1, 2, 6))
        # Absolute positions: x_k = c + G x_k+1 holds at the solution.
        c[:, 0] = nom_p[:-1] - np.einsum('nij,nj->ni', g_all[lo:n - 1, 0], nom_p[1:])
        a['c'][lo:n - 1] = c
        m = np.zeros((2, 6))
        m[0] = nom_p[-1]
        self._newest = (m, _sym(np.linalg.inv(s_full)))
        pf_all[n - 1] = self._newest[1][1]
        a['fpm'][n - 1] = m[0]
        a['fpc'][n - 1] = self._newest[1][0]
        a['fq'][lo:n] = so3.compose(so3.exp(filt[:, :3]), nom_q)
        a['fw'][lo:n] = nom_w + filt[:, 3:]
        a['fq'][n - 1] = nom_q[-1]
        a['fw'][n - 1] = nom_w[-1]
        self._set_newest_smoothed(reanchor=False)
        a['sq'][lo:n] = nom_q
        a['sw'][lo:n] = nom_w
        self._win_n = n
        self._valid_lo = n - 1
        self._n_final = lo
        self._smooth_to(lo)

    # --- the filter -----------------------------------------------------------------------------
    def _meas(self, k, m_pred, p_pred, eps, hr):
        """Measurement update of state ``k`` (both groups) from the predicted mean and cov."""
        a = self._st.a
        hh = np.zeros((2, 3, 3))
        hh[0] = _I3
        hh[1] = hr
        nu = np.stack([a['zp'][k], eps]) - np.einsum('gij,gj->gi', hh, m_pred[:, :3])
        ph = p_pred[:, :, :3] @ np.swapaxes(hh, -1, -2)          # (2, 6, 3)
        s = hh @ ph[:, :3, :] + a['rm'][k]
        kk = ph @ np.linalg.inv(s)
        m = m_pred + np.einsum('gij,gj->gi', kk, nu)
        p = _sym(p_pred - kk @ np.swapaxes(ph, -1, -2))
        return m, p

    def _step(self, k, m_prev, p_prev, f, u, qq, eps, hr):
        """Predict state ``k`` from ``k - 1``, store the conditional of ``k - 1``, update."""
        a = self._st.a
        m_pred = np.einsum('gij,gj->gi', f, m_prev) + u
        pf_t = p_prev @ np.swapaxes(f, -1, -2)
        p_pred = _sym(f @ pf_t + qq)
        g = pf_t @ np.linalg.inv(p_pred)
        a['g'][k - 1] = g
        a['c'][k - 1] = m_prev - np.einsum('gij,gj->gi', g, m_pred)
        a['sc'][k - 1] = _sym(p_prev - g @ pf_t.swapaxes(-1, -2))
        return self._meas(k, m_pred, p_pred, eps, hr)

    def _ekf_transition(self, h, wx, wy, wz):
        """
        ``F`` and ``Q`` of both groups for a prediction along ``xi = h w`` (closed forms).

        For the rotation ``F = [[R(xi), h J_l], [0, J_l (I - h M)]]`` and
        ``Q' = B^-1 Q B^-T`` with ``B^-1 = [[J_l, 0], [-J_l M, J_l]]``, ``M`` the derivative of
        ``J_l^-1(xi) w`` (``_rot_transition`` in general form; the same values here).
        """
        qc_p, qc_r = self.qc_live, self.qc[1]
        f = self._f_buf
        qq = self._q_buf
        h2, h3 = h * h / 2.0, h * h * h / 3.0
        f[0, :3, 3:] = h * _I3
        qq[0, :3, :3] = qc_p * h3 * _I3
        qq[0, :3, 3:] = qq[0, 3:, :3] = qc_p * h2 * _I3
        qq[0, 3:, 3:] = qc_p * h * _I3
        x, y, z = h * wx, h * wy, h * wz
        th2 = x * x + y * y + z * z
        th = math.sqrt(th2)
        if th < so3.JACOBIAN_SERIES_BELOW_RAD:
            ca, cb, cs, cc = 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0, 1.0 - th2 / 6.0, (
                1.0 / 12.0 + th2 / 720.0)
        else:
            ca = (1.0 - math.cos(th)) / th2
            cb = (th - math.sin(th)) / (th2 * th)
            cs = math.sin(th) / th
            cc = 1.0 / th2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
        kx = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        k2 = kx @ kx
        jl = _I3 + ca * kx + cb * k2
        hw = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
        ww = np.array([wx, wy, wz])
        mm = 0.5 * hw + (cc * h) * ((wx * wx + wy * wy + wz * wz) * _I3 - np.outer(ww, ww))
        jm = jl @ mm
        f[1, :3, :3] = _I3 + cs * kx + ca * k2
        f[1, :3, 3:] = h * jl
        f[1, 3:, 3:] = jl - h * jm
        binv = self._b_buf
        binv[:3, :3] = binv[3:, 3:] = jl
        binv[3:, :3] = -jm
        qk = self._qk_buf
        qk[:3, :3] = qc_r * h3 * _I3
        qk[:3, 3:] = qk[3:, :3] = qc_r * h2 * _I3
        qk[3:, 3:] = qc_r * h * _I3
        qq[1] = binv @ qk @ binv.T
        return f, qq

    def _set_newest_smoothed(self, reanchor: bool) -> None:
        st = self._st
        a = st.a
        k = st.n - 1
        m, p = self._newest
        a['sp'][k] = m[0]
        sq = so3.compose(so3.exp(m[1, :3]), a['a_q'][k])
        sw = a['a_w'][k] + m[1, 3:]
        a['sq'][k] = sq
        a['sw'][k] = sw
        a['ps'][k] = p
        if reanchor:
            a['a_q'][k] = sq
            a['a_w'][k] = sw
            m = m.copy()
            m[1] = 0.0
            self._newest = (m, p)

    def _solve_window(self) -> None:
        """
        The rotations of the unfinalised states by Gauss-Newton over a window (module notes).

        The window holds the states from ``GP_WINDOW_MARGIN`` before the first unfinalised one
        to the newest; its first state carries the filter's distribution of it (which holds
        every older sample) instead of its own sample. Warm-started from the last solution.
        """
        if self._win_n == self._st.n:
            return
        st = self._st
        a = st.a
        n = st.n
        w = max(st.lo, self._n_final - GP_WINDOW_MARGIN)
        if n - w < 2:
            self._win_n = n
            return
        nom_q = a['sq'][w:n].copy()
        nom_w = a['sw'][w:n].copy()
        h = np.diff(a['t'][w:n])
        weights = np.linalg.inv(a['rm'][w:n, 1])
        prior = w > st.lo
        if prior:
            weights[0] = 0.0
            prior_info = np.linalg.inv(a['pf'][w])
        for _ in range(GN_MAX_ITERATIONS):
            diag, _, off, rhs, _ = _rotation_blocks(nom_q, nom_w, a['zq'][w:n], None, h,
                                                    self.qc[1], weights)
            if prior:
                e0 = np.concatenate([so3.log(so3.compose(nom_q[0], so3.inverse(a['fq'][w]))),
                                     nom_w[0] - a['fw'][w]])
                jp = np.eye(6)
                jp[:3, :3] = _jl_inv(e0[:3])
                jt_i = jp.T @ prior_info
                diag[0] += jt_i @ jp
                rhs[0] -= jt_i @ e0
            step = _banded_solve(diag, off, rhs)
            nom_q = so3.compose(so3.exp(step[:, :3]), nom_q)
            nom_w = nom_w + step[:, 3:]
            if float(np.max(np.abs(step[:, :3]))) < GN_WINDOW_TOLERANCE_RAD:
                break
        f = self._n_final
        a['sq'][f:n] = nom_q[f - w:]
        a['sw'][f:n] = nom_w[f - w:]
        self._win_n = n

    def _smooth_to(self, k: int) -> None:
        """Make the smoothed states ``>= k`` current (from the newest filtered one back)."""
        if self._relinearize:
            self._solve_window()
        a = self._st.a
        j = self._valid_lo
        k = max(k, self._n_final)
        if _gp_ext is not None and self._compiled and j > k:
            _gp_ext.smooth_range(k, j, not self._relinearize, a['sp'], a['sq'], a['sw'],
                                 a['ps'], a['cs'], a['g'], a['c'], a['sc'], a['ain_q'],
                                 a['ain_w'], a['a_q'], a['a_w'])
            self._valid_lo = k
            return
        while j > k:
            j -= 1
            g = a['g'][j]
            if self._relinearize:
                # Positions by the RTS recursion; rotation means come from the window solve.
                a['sp'][j] = a['c'][j, 0] + g[0] @ a['sp'][j + 1]
            else:
                d = np.empty((2, 6))
                d[0] = a['sp'][j + 1]
                d[1, :3] = _log_tuple(so3.compose_tuple(tuple(a['sq'][j + 1].tolist()),
                                                        _conj(a['ain_q'][j + 1].tolist())))
                d[1, 3:] = a['sw'][j + 1] - a['ain_w'][j + 1]
                x = a['c'][j] + (g @ d[:, :, None])[:, :, 0]
                a['sp'][j] = x[0]
                a['sq'][j] = so3.compose_tuple(so3.exp_tuple(*x[1, :3].tolist()),
                                               tuple(a['a_q'][j].tolist()))
                a['sw'][j] = a['a_w'][j] + x[1, 3:]
            cs = g @ a['ps'][j + 1]
            a['cs'][j] = cs
            a['ps'][j] = _sym(a['sc'][j] + cs @ np.swapaxes(g, -1, -2))
        if j < self._valid_lo:
            self._valid_lo = j

    # --- Segment interface ----------------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Bytes of the per-state arrays (about 3.3 kB a state, capacity included) and buffers."""
        held = sum(arr.nbytes for arr in self._st.a.values())
        return held + sum(b.nbytes for b in (self._f_buf, self._q_buf, self._b_buf,
                                              self._qk_buf))

    @property
    def t_s(self) -> np.ndarray:
        st = self._st
        return st.a['t'][st.lo:st.n].copy()

    def append(self, t_s, p_xyz, q_xyzw, covariance=None):
        st = self._st
        k, shift = st.grow(1)
        # A compaction moved the rows: the indices kept outside the arrays move with them.
        self._n_final -= shift
        self._valid_lo -= shift
        self._win_n -= shift
        a = st.a
        a['t'][k] = float(t_s)
        a['zp'][k] = p_xyz
        a['zq'][k] = q_xyzw
        self._store_cov(k, covariance)
        n_held = st.n - st.lo
        if estimate_count(n_held) > self.n_estimated and (
                self._given_noise is None or self._given_qc is None):
            if self._inherits():
                # The previous run's estimates stay (nothing to re-solve).
                self.n_estimated = estimate_count(n_held)
            else:
                self._estimate_and_refilter()
                return
        if n_held % GP_LIVE_EVERY == 0 and self._given_qc is None:
            # A new live density: the live intervals all take it (_live_refilter re-runs them).
            self._choose_live()
            a['qp'][st.lo + live_start(n_held):k] = self.qc_live
        rm = a['rm'][k]
        if a['hc'][k] > 0.0:
            rm[:] = a['cb'][k]
        else:
            rm[0] = self.noise_var[0] * _I3
            rm[1] = self.noise_var[1] * _I3
        h = float(a['t'][k] - a['t'][k - 1])
        if _gp_ext is not None and self._compiled:
            m, p = self._newest
            _gp_ext.ekf_step(h, self.qc_live, self.qc[1], a['a_q'][k - 1], a['a_w'][k - 1],
                             a['zp'][k], a['zq'][k], rm, m, p, a['g'][k - 1], a['c'][k - 1],
                             a['sc'][k - 1], a['ain_q'][k], a['sq'][k], a['sw'][k])
            a['ain_w'][k] = a['a_w'][k - 1]
            a['a_q'][k] = a['fq'][k] = a['sq'][k]
            a['a_w'][k] = a['fw'][k] = a['sw'][k]
            a['sp'][k] = m[0]
            a['ps'][k] = p
            a['pf'][k] = p[1]
            a['fpm'][k] = m[0]
            a['fpc'][k] = p[0]
            if not self._live_refilter(k):
                return
            if self._relin_passes and not self._relinearize:
                self._relin(k)
        else:
            self._append_numpy(k, h)
            if not self._live_refilter(k):
                return
        self._valid_lo = k
        if k - self._n_final >= GP_LAG + GP_FINAL_CHUNK:
            self._smooth_to(self._n_final)
            self._n_final = k + 1 - GP_LAG
            # The window moves with the states it holds: solve it again before the next use.
            self._win_n = -1

    def _live_refilter(self, k: int) -> bool:
        """
        Every ``GP_LIVE_CHUNK`` appends, end the oldest live intervals (module notes).

        They take the estimated density and the positions' filter is re-run from the state
        before them. A run too short to hold that state is re-solved whole (``False``: the
        append is complete).
        """
        st = self._st
        a = st.a
        a['qp'][k] = self.qc_live
        n_held = k + 1 - st.lo
        b_old, b_new = live_start(n_held - 1), live_start(n_held)
        if b_new == b_old:
            return True
        a['qp'][st.lo + b_old:st.lo + b_new] = self.qc[0]
        if self.qc_live == self.qc[0]:
            return True
        start = st.lo + b_old - 1
        if start < st.lo + 1:
            self._solve_batch()
            return False
        if _gp_ext is not None and self._compiled:
            _gp_ext.pos_refilter(start, k + 1, a['t'], a['zp'], a['rm'], a['qp'], a['fpm'],
                                 a['fpc'], a['g'], a['c'], a['sc'])
        else:
            self._pos_refilter_numpy(start, k + 1)
        m, p = self._newest
        m[0] = a['fpm'][k]
        p[0] = a['fpc'][k]
        a['sp'][k] = m[0]
        a['ps'][k, 0] = p[0]
        return True

    def _pos_refilter_numpy(self, lo: int, hi: int) -> None:
        """``pos_refilter`` of ``core/_ext/gp.c`` in numpy (its reference)."""
        a = self._st.a
        m = a['fpm'][lo].copy()
        p = a['fpc'][lo].copy()
        hm = np.zeros((3, 6))
        hm[:, :3] = _I3
        for k in range(lo + 1, hi):
            h = float(a['t'][k] - a['t'][k - 1])
            f = _I6.copy()
            f[:3, 3:] = h * _I3
            qq = a['qp'][k] * _kron3(_q2(h))
            m_pred = f @ m
            pf_t = p @ f.T
            p_pred = _sym(f @ pf_t + qq)
            g = pf_t @ np.linalg.inv(p_pred)
            a['g'][k - 1, 0] = g
            a['c'][k - 1, 0] = m - g @ m_pred
            a['sc'][k - 1, 0] = _sym(p - g @ pf_t.T)
            ph = p_pred @ hm.T
            kk = ph @ np.linalg.inv(hm @ ph + a['rm'][k, 0])
            m = m_pred + kk @ (a['zp'][k] - m_pred[:3])
            p = _sym(p_pred - kk @ ph.T)
            a['fpm'][k] = m
            a['fpc'][k] = p

    def _relin(self, k: int) -> None:
        """Relinearise the newest rotations at their smoothed values (module notes)."""
        st = self._st
        a = st.a
        if k + 1 - GP_RELIN_WINDOW <= st.lo + 1:
            # The run's first state has no filtered distribution to restart from (its velocity
            # is diffuse): a short run is re-solved whole (below GP_ESTIMATE_FIRST samples an
            # estimated source does so anyway, at every append).
            self._solve_batch()
            return
        lo = max(self._n_final, k + 1 - GP_RELIN_WINDOW)
        m, p = self._newest
        _gp_ext.relin_range(lo, k + 1, self._relin_passes, GP_RELIN_TOL_RAD, self.qc[1], a['t'],
                            a['zq'], a['rm'], a['a_q'], a['a_w'], a['ain_q'], a['ain_w'], a['g'],
                            a['c'], a['sc'], a['pf'], a['fq'], a['fw'], a['sq'], a['sw'], m, p)
        a['ps'][k] = p

    def _append_numpy(self, k: int, h: float) -> None:
        """The filter step of ``append`` in numpy (the compiled ``_ext/gp.c``'s reference)."""
        a = self._st.a
        # Prediction of the nominal: constant velocity from the newest filtered state, so the
        # prior's residual is 0 there and xi = h w is parallel to w (closed forms below).
        q0 = tuple(a['a_q'][k - 1].tolist())
        w = a['a_w'][k - 1]
        wx, wy, wz = w.tolist()
        q1 = so3.compose_tuple(so3.exp_tuple(h * wx, h * wy, h * wz), q0)
        a['ain_q'][k] = q1
        a['ain_w'][k] = w
        a['a_q'][k] = q1
        a['a_w'][k] = w
        f, qq = self._ekf_transition(h, wx, wy, wz)
        eps = _log_tuple(so3.compose_tuple(tuple(a['zq'][k].tolist()), _conj(q1)))
        hr = _jr_inv_matrix(*eps)
        m_prev, p_prev = self._newest
        self._newest = self._step(k, m_prev, p_prev, f, 0.0, qq, np.array(eps), hr)
        m, p = self._newest
        # The newest smoothed state is the filtered one; it becomes its own anchor.
        a['sp'][k] = m[0]
        sq = so3.compose_tuple(so3.exp_tuple(*m[1, :3].tolist()), q1)
        a['sq'][k] = sq
        a['a_q'][k] = sq
        sw = w + m[1, 3:]
        a['sw'][k] = sw
        a['a_w'][k] = sw
        a['ps'][k] = p
        a['pf'][k] = p[1]
        a['fq'][k] = sq
        a['fw'][k] = sw
        a['fpm'][k] = m[0]
        a['fpc'][k] = p[0]
        m[1] = 0.0

    def trim(self, before_s):
        st = self._st
        t = st.a['t']
        j = int(np.searchsorted(t[st.lo:st.n], before_s, side='right')) - 1 + st.lo
        # Keep the bracket holding before_s, and everything not finalised.
        j = min(max(j, st.lo), self._n_final - 1, st.n - 2)
        if j > st.lo:
            st.lo = j

    # --- evaluation -----------------------------------------------------------------------------
    def _brackets(self, x):
        st = self._st
        t = st.a['t'][st.lo:st.n]
        i = np.clip(np.searchsorted(t, x, side='right') - 1, 0, t.shape[0] - 2) + st.lo
        if i.size and int(i.max()) + 1 >= self._n_final:
            self._smooth_to(max(int(i.min()), self._n_final))
        return i

    def _bracket_terms(self, i, x):
        a = self._st.a
        h = a['t'][i + 1] - a['t'][i]
        s = (x - a['t'][i]) / h
        q0 = a['sq'][i]
        xi = so3.log(so3.compose(a['sq'][i + 1], so3.inverse(q0)))
        d1 = np.einsum('nij,nj->ni', _jl_inv(xi), a['sw'][i + 1])
        return h, s, q0, xi, d1

    @staticmethod
    def _hermite(s, h, n_der):
        s2, s3 = s * s, s * s * s
        if n_der == 0:
            return (2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h, -2 * s3 + 3 * s2, (s3 - s2) * h)
        if n_der == 1:
            return ((6 * s2 - 6 * s) / h, 3 * s2 - 4 * s + 1, (6 * s - 6 * s2) / h,
                    3 * s2 - 2 * s)
        return ((12 * s - 6) / h ** 2, (6 * s - 4) / h, (-12 * s + 6) / h ** 2, (6 * s - 2) / h)

    def _eval(self, t_s, n_der: int):
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        i = self._brackets(x)
        a = self._st.a
        h, s, q0, xi, d1 = self._bracket_terms(i, x)
        sp0, sp1 = a['sp'][i], a['sp'][i + 1]
        w0 = a['sw'][i]
        out = []
        for der in range(n_der + 1):
            b0, b1, b2, b3 = (c[:, None] for c in self._hermite(s, h, der))
            pos = b0 * sp0[:, :3] + b1 * sp0[:, 3:] + b2 * sp1[:, :3] + b3 * sp1[:, 3:]
            rot = b1 * w0 + b2 * xi + b3 * d1
            out.append((pos, rot))
        xi_t = out[0][1]
        q = so3.compose(so3.exp(xi_t), q0)
        return out, q, xi_t

    def evaluate(self, t_s):
        out, q, _ = self._eval(t_s, 0)
        return out[0][0], q

    def _body(self, q, v):
        return so3.rotate(so3.inverse(q), v)

    def velocity(self, t_s):
        out, q, xi_t = self._eval(t_s, 1)
        # omega (parent) = J_l(xi) xi'; the segment reports it in the body frame.
        jl = np.linalg.inv(_jl_inv(xi_t))
        omega = np.einsum('nij,nj->ni', jl, out[1][1])
        return out[1][0], self._body(q, omega)

    def acceleration(self, t_s):
        out, q, xi_t = self._eval(t_s, 2)
        # alpha ~ J_l(xi) xi'' (the dJ/dt xi' term is second order and 0 about a fixed axis).
        jl = np.linalg.inv(_jl_inv(xi_t))
        alpha = np.einsum('nij,nj->ni', jl, out[2][1])
        return out[2][0], self._body(q, alpha)

    def evaluate_one(self, t_s: float):
        """Scalar path (same values as ``evaluate`` to rounding): compiled, or plain Python."""
        if _gp_ext is not None and self._compiled:
            st = self._st
            a = st.a
            i, pos, q = _gp_ext.eval_one(t_s, st.lo, st.n, a['t'], a['sp'], a['sq'], a['sw'])
            if i + 1 >= self._n_final and i < self._valid_lo:
                # The bracket's states are not current yet (the first query after an append).
                self._smooth_to(max(i, self._n_final))
                _, pos, q = _gp_ext.eval_one(t_s, st.lo, st.n, a['t'], a['sp'], a['sq'],
                                             a['sw'])
            return pos, q
        return self._evaluate_one_py(t_s)

    def _evaluate_one_py(self, t_s: float):
        st = self._st
        a = st.a
        t = a['t']
        lo, n = st.lo, st.n
        i = bisect_right(t, t_s, lo, n) - 1
        if i < lo:
            i = lo
        elif i > n - 2:
            i = n - 2
        if i + 1 >= self._n_final and i < self._valid_lo:
            self._smooth_to(max(i, self._n_final))
        t0 = float(t[i])
        h = float(t[i + 1]) - t0
        s = (t_s - t0) / h
        s2 = s * s
        s3 = s2 * s
        b0, b1 = 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h
        b2, b3 = -2 * s3 + 3 * s2, (s3 - s2) * h
        # One slice per field (cheaper than indexing the rows one by one).
        p0, p1 = a['sp'][i:i + 2].tolist()
        pos = (b0 * p0[0] + b1 * p0[3] + b2 * p1[0] + b3 * p1[3],
               b0 * p0[1] + b1 * p0[4] + b2 * p1[1] + b3 * p1[4],
               b0 * p0[2] + b1 * p0[5] + b2 * p1[2] + b3 * p1[5])
        qa, qb = a['sq'][i:i + 2].tolist()
        q0 = tuple(qa)
        x1, y1, z1, w1 = qb
        (wx, wy, wz), (vx, vy, vz) = a['sw'][i:i + 2].tolist()
        # xi = Log(q1 q0^-1), then J_l^-1(xi) w1, in plain floats.
        x0, y0, z0, w0 = q0
        rx = -w1 * x0 + x1 * w0 - y1 * z0 + z1 * y0
        ry = -w1 * y0 + x1 * z0 + y1 * w0 - z1 * x0
        rz = -w1 * z0 - x1 * y0 + y1 * x0 + z1 * w0
        rw = w1 * w0 + x1 * x0 + y1 * y0 + z1 * z0
        if rw < 0.0:
            rx, ry, rz, rw = -rx, -ry, -rz, -rw
        sn = math.sqrt(rx * rx + ry * ry + rz * rz)
        ang = 2.0 * math.atan2(sn, rw)
        k = ang / sn if sn > 1e-12 else 2.0 / rw
        xx, xy, xz = rx * k, ry * k, rz * k
        # J_l^-1(xi) v = v - xi x v / 2 + c xi x (xi x v)
        th2 = xx * xx + xy * xy + xz * xz
        if ang < so3.JACOBIAN_SERIES_BELOW_RAD:
            c = 1.0 / 12.0 + th2 / 720.0
        else:
            c = 1.0 / th2 - (1.0 + math.cos(ang)) / (2.0 * ang * math.sin(ang))
        cx, cy, cz = xy * vz - xz * vy, xz * vx - xx * vz, xx * vy - xy * vx
        ccx, ccy, ccz = xy * cz - xz * cy, xz * cx - xx * cz, xx * cy - xy * cx
        dx, dy, dz = vx - 0.5 * cx + c * ccx, vy - 0.5 * cy + c * ccy, vz - 0.5 * cz + c * ccz
        ex = b1 * wx + b2 * xx + b3 * dx
        ey = b1 * wy + b2 * xy + b3 * dy
        ez = b1 * wz + b2 * xz + b3 * dz
        return pos, so3.compose_tuple(so3.exp_tuple(ex, ey, ez), q0)

    # --- covariance -----------------------------------------------------------------------------
    def covariance_one(self, t_s: float, sample_cov=None) -> np.ndarray:
        """``covariance`` at one float time, ``(6, 6)`` (the posterior needs no sample's)."""
        return self.covariance(np.array([t_s], dtype=np.float64), sample_cov)[0]

    def covariance(self, t_s, sample_cov=None):
        """
        Posterior covariance ``(M, 6, 6)`` at float times (ROS order, left perturbation).

        Inside the run: the GP interpolation of the two neighbouring states' posterior (their
        marginals and cross-covariance); outside: the end state's covariance propagated by the
        prior. ``sample_cov`` is not needed (the posterior is the method's own).
        """
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        st = self._st
        a = st.a
        t0, t1 = a['t'][st.lo], a['t'][st.n - 1]
        out = np.zeros((x.shape[0], 6, 6))
        qc = np.array(self.qc)
        inside = (x >= t0) & (x <= t1)
        if np.any(inside):
            xi = x[inside]
            i = self._brackets(xi)
            h = a['t'][i + 1] - a['t'][i]
            tau = xi - a['t'][i]
            qt = _q2(tau)                                           # (m, 2, 2)
            phi_r = np.zeros((tau.shape[0], 2, 2))
            phi_r[:, 0, 0] = phi_r[:, 1, 1] = 1.0
            phi_r[:, 0, 1] = h - tau
            psi = qt @ np.swapaxes(phi_r, -1, -2) @ np.linalg.inv(_q2(h))
            phi_t = phi_r.copy()
            phi_t[:, 0, 1] = tau
            phi_h = phi_r.copy()
            phi_h[:, 0, 1] = h
            lam = phi_t - psi @ phi_h
            q_int = qt - psi @ phi_r @ qt
            # Row 0 of Lambda and Psi (the pose, not the velocity), times I3.
            lp = np.concatenate([_kron3(lam)[:, :3], _kron3(psi)[:, :3]], axis=2)   # (m,3,12)
            p0, p1, c01 = a['ps'][i], a['ps'][i + 1], a['cs'][i]
            joint = np.zeros((xi.shape[0], 2, 12, 12))
            joint[:, :, :6, :6] = p0
            joint[:, :, 6:, 6:] = p1
            joint[:, :, :6, 6:] = c01
            joint[:, :, 6:, :6] = np.swapaxes(c01, -1, -2)
            # The bracket's own position density (the live intervals have theirs).
            qc_g = (a['qp'][i + 1][:, None, None], qc[1])
            for g in range(2):
                blk = lp @ joint[:, g] @ np.swapaxes(lp, -1, -2)
                blk += qc_g[g] * q_int[:, 0, 0, None, None] * _I3
                out[inside, 3 * g:3 * g + 3, 3 * g:3 * g + 3] = _sym(blk)
        for side, mask in ((st.lo, x < t0), (st.n - 1, x > t1)):
            if np.any(mask):
                if side == st.n - 1:
                    self._smooth_to(side)
                else:
                    self._brackets(np.array([t0]))
                dt = x[mask] - a['t'][side]
                phi = np.tile(_I6, (dt.shape[0], 1, 1))
                phi[:, :3, 3:] = dt[:, None, None] * _I3
                qd = _kron3(_q2(np.abs(dt)))
                qc_g = (a['qp'][max(side, st.lo + 1)], qc[1])
                for g in range(2):
                    blk = phi @ a['ps'][side, g] @ np.swapaxes(phi, -1, -2) + qc_g[g] * qd
                    out[mask, 3 * g:3 * g + 3, 3 * g:3 * g + 3] = _sym(blk[:, :3, :3])
        return out
