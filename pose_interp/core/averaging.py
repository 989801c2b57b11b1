"""
Rotation and pose averaging.

Four rotation means, as in the lecture (Gramkow 2001; Hartley, Aftab and Trumpf 2011):

``quaternion``
    The dominant eigenvector of ``sum_i w_i q_i q_i^T`` (Markley et al. 2007). Blind to the sign
    of each ``q_i`` by construction; it minimises the weighted chordal distance on Spin(3).
``chordal``
    The weighted mean of the rotation matrices projected back onto SO(3) by an SVD,
    ``U diag(1, 1, det(U V^T)) V^T``; it minimises the weighted chordal (Frobenius) distance.
    Because ``|R(p) - R(q)|_F^2 = 8 (1 - (p.q)^2)``, this is the same minimiser as
    ``quaternion`` (and scipy's ``Rotation.mean``), reached by another route.
``geodesic``
    The Karcher mean (the minimiser of the weighted sum of squared geodesic angles), iterated in
    the tangent space from the chordal mean: ``R <- R exp(sum_i w_i log(R^T R_i) / sum_i w_i)``
    until the step is below ``GEODESIC_TOLERANCE_RAD`` or ``GEODESIC_MAX_ITERATIONS`` is reached.
``l1``
    Robust averaging in two steps. First the L1 mean (the geometric median on SO(3)) by Hartley
    et al.'s Weiszfeld iteration in the tangent space,
    ``R <- R exp(sum_i w_i v_i / |v_i| / sum_i w_i / |v_i|)`` with ``v_i = log(R^T R_i)``,
    started from the medoid of the samples; outliers barely move it. Then the outlier rule: a
    sample whose geodesic angle from the L1 median exceeds ``OUTLIER_MEDIAN_FACTOR`` times the
    weighted median of those angles (and ``OUTLIER_MIN_RESIDUAL_RAD``) is flagged. The returned
    mean is the Karcher mean of the inliers started from the L1 median: the median alone is a
    noisier estimate than the mean of the inliers (on 20 samples with 0.5 deg noise it sits
    about 0.07 deg from the L2 means), so without outliers ``l1`` agrees with ``geodesic``.

Iterative methods never stop silently: when the iteration cap is reached, ``average_rotations``
raises ``ConvergenceError``, unless ``return_stats=True``, in which case the last iterate is
returned with ``stats.converged = False``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pose_interp.core import so3
from pose_interp.core.errors import (
    ConfigError,
    ConvergenceError,
    InvalidPositionError,
    NotEnoughDataError,
    ShapeError,
)

METHODS = ('quaternion', 'chordal', 'geodesic', 'l1')
#: The method used when none is given.
DEFAULT_METHOD = 'chordal'

# Karcher iteration: stop when the tangent step is below this angle (rad); 1e-12 rad is far
# below any sensor's resolution and well above the rounding noise of a log/exp round trip.
GEODESIC_TOLERANCE_RAD = 1e-12
GEODESIC_MAX_ITERATIONS = 100
# Iteration budget of the L1 minimiser (Newton safeguarded by Weiszfeld, see _l1_minimise); it
# needs a handful of iterations on the cases in test_averaging, the cap is a guard.
L1_MAX_ITERATIONS = 500
# The L1 minimiser stops when the smallest subgradient of the (unit-weight) cost is below this;
# a unit direction to a sample is computed to about 1e-16 relative, so 1e-12 leaves room for
# the rounding of a sum of many of them.
L1_GRADIENT_TOLERANCE = 1e-12
# Newton step, then this many halvings of it, before the Weiszfeld step is taken instead.
L1_NEWTON_BACKTRACKS = 4
# A sample closer than this to the current Weiszfeld iterate is left out of that step (its
# 1/|v| weight would be unbounded; Hartley et al. do the same).
WEISZFELD_COINCIDENT_RAD = 1e-12
WEISZFELD_COINCIDENT_M = 1e-12
# The L1 start is the medoid among at most this many evenly spaced candidate samples, scored
# against all samples (O(candidates * N)).
MEDOID_MAX_CANDIDATES = 64
# Outlier rule (l1 only): residual > factor * weighted median residual, and > the floor.
# Residual angles of isotropic Gaussian noise follow a chi distribution with 3 degrees of
# freedom: its median is 1.54 sigma and its 99.99 % quantile 4.4 sigma, so a factor of 3
# (4.6 sigma) flags fewer than 1 in 10^4 clean samples.
OUTLIER_MEDIAN_FACTOR = 3.0
OUTLIER_MIN_RESIDUAL_RAD = 1e-3
OUTLIER_MIN_RESIDUAL_M = 1e-3
# With stamps, the residuals of the outlier rule are taken about a polynomial in time of at most
# this degree (a moving body; see _trend_residuals), one term per this many samples, refitted on
# the first pass's inliers this many times in all.
OUTLIER_TREND_DEGREE = 2
OUTLIER_TREND_SAMPLES_PER_TERM = 3
OUTLIER_TREND_PASSES = 2


@dataclass(frozen=True, eq=False)
class RotationAverageStats:
    """
    How well a rotation mean represents its samples.

    Attributes
    ----------
    dispersion_rad : float
        Weighted RMS geodesic angle (rad) of the inlier samples from the mean.
    residuals_rad : numpy.ndarray, shape (N,)
        Geodesic angle (rad) of every sample from the mean.
    inlier_mask : numpy.ndarray of bool, shape (N,)
        False for samples flagged as outliers (``l1`` only; all True for the other methods).
    iterations : int
        Iterations of the iterative methods (0 for the closed forms).
    converged : bool
        False when an iterative method hit its iteration cap.
    method : str
        The averaging method used.
    """

    dispersion_rad: float
    residuals_rad: np.ndarray
    inlier_mask: np.ndarray
    iterations: int
    converged: bool
    method: str

    @property
    def outliers(self) -> int:
        """Number of samples flagged as outliers."""
        return int(np.count_nonzero(~self.inlier_mask))


@dataclass(frozen=True, eq=False)
class PoseAverage:
    """
    The average of a set of poses.

    Attributes
    ----------
    p_xyz : numpy.ndarray, shape (3,)
        Mean position (weighted mean; geometric median for ``l1``).
    q_xyzw : numpy.ndarray, shape (4,)
        Mean orientation, unit quaternion with ``w >= 0``.
    covariance : numpy.ndarray, shape (6, 6)
        Weighted covariance of the inlier samples about the mean, in ROS order
        ``[x, y, z, rot_x, rot_y, rot_z]`` (m^2, rad^2, m rad). The rotation part is the
        left-tangent deviation ``log(q_i * q_mean^-1)``, i.e. rotation vectors about the axes of
        the parent frame (the frame of ``p_xyz``), as ``PoseWithCovariance`` reads it. It is the
        spread of the samples, not the standard error of the mean (divide by
        ``samples_used`` for that, when the samples are independent).
    samples_used : int
        Samples that entered the covariance (the inliers).
    outliers : int
        Samples flagged as outliers (``l1`` only).
    inlier_mask : numpy.ndarray of bool, shape (N,)
    dispersion_m : float
        Weighted RMS distance (m) of the inlier positions from the mean position.
    dispersion_rad : float
        Weighted RMS geodesic angle (rad) of the inlier orientations from the mean.
    method : str
    """

    p_xyz: np.ndarray
    q_xyzw: np.ndarray
    covariance: np.ndarray
    samples_used: int
    outliers: int
    inlier_mask: np.ndarray
    dispersion_m: float
    dispersion_rad: float
    method: str


def _check_method(method: str) -> str:
    if not isinstance(method, str) or method not in METHODS:
        raise ConfigError(f'unknown averaging method {method!r}; known methods: '
                          f'{", ".join(METHODS)}')
    return method


def _check_quaternions(q_xyzw) -> np.ndarray:
    q = np.asarray(q_xyzw, dtype=np.float64)
    if q.ndim == 1 and q.shape == (4,):
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 4:
        raise ShapeError(f'q_xyzw must have shape (N, 4), got {q.shape}')
    if q.shape[0] == 0:
        raise NotEnoughDataError('cannot average an empty set of rotations (q_xyzw has 0 rows)')
    return so3.normalize_xyzw(q, name='q_xyzw')


def _check_weights(weights, n: int) -> np.ndarray:
    if weights is None:
        return np.full(n, 1.0 / n)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise ShapeError(f'weights must have shape ({n},), got {w.shape}')
    bad = ~np.isfinite(w) | (w < 0.0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ConfigError(f'weights[{i}] = {float(w[i])!r} is not a finite non-negative number')
    total = float(np.sum(w))
    if not total > 0.0:
        raise ConfigError(f'weights sum to {total!r}; at least one must be positive')
    return w / total


def _weighted_median(values: np.ndarray, w: np.ndarray) -> float:
    """Weighted median; where the cumulative weight hits one half exactly, the midpoint."""
    order = np.argsort(values, kind='stable')
    v = values[order]
    cum = np.cumsum(w[order])
    half = 0.5 * cum[-1]
    k = int(np.searchsorted(cum, half))
    if k + 1 < v.shape[0] and abs(cum[k] - half) <= 1e-12 * cum[-1]:
        return float(0.5 * (v[k] + v[k + 1]))
    return float(v[k])


def _quaternion_mean(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    m = np.einsum('n,ni,nj->ij', w, q, q)
    _, vectors = np.linalg.eigh(m)
    return vectors[:, -1]


def _chordal_mean(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    mean_matrix = np.einsum('n,nij->ij', w, so3.matrix_from_xyzw(q))
    u, _, vt = np.linalg.svd(mean_matrix)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return so3.xyzw_from_matrix(u @ np.diag([1.0, 1.0, d]) @ vt)


def _karcher_mean(q: np.ndarray, w: np.ndarray, start: np.ndarray | None = None
                  ) -> tuple[np.ndarray, int, bool]:
    mean = _chordal_mean(q, w) if start is None else start
    w = w / np.sum(w)
    for iteration in range(1, GEODESIC_MAX_ITERATIONS + 1):
        step = np.einsum('n,ni->i', w, so3.log(so3.between(mean, q)))
        mean = so3.compose(mean, so3.exp(step))
        if np.linalg.norm(step) < GEODESIC_TOLERANCE_RAD:
            return mean, iteration, True
    return mean, GEODESIC_MAX_ITERATIONS, False


def _medoid(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    n = q.shape[0]
    candidates = np.unique(np.linspace(0, n - 1, min(n, MEDOID_MAX_CANDIDATES)).astype(int))
    cost = [np.dot(w, so3.angle_between(q[c], q)) for c in candidates]
    return q[candidates[int(np.argmin(cost))]]


def _at_median(pull: np.ndarray, w: np.ndarray, far: np.ndarray) -> bool:
    """
    Whether the iterate is a minimiser of the weighted sum of distances.

    ``pull`` is the sum of the unit directions (times weights) to the samples away from the
    iterate. Where the iterate sits on samples of total weight ``w_c``, it is optimal exactly
    when ``|pull| <= w_c`` (the subgradient condition; Vardi and Zhang 2000). Plain Weiszfeld
    steps would leave such a point and oscillate, e.g. between the two samples of a pair.
    """
    if not np.any(far):
        return True
    coincident = float(np.sum(w[~far]))
    return coincident > 0.0 and float(np.linalg.norm(pull)) <= coincident


class _L1Problem:
    """
    The weighted sum of distances ``f(x) = sum_i w_i |v_i(x)|`` and its first two derivatives.

    ``residuals(x)`` gives the (N, 3) tangent vectors from ``x`` to the samples and
    ``retract(x, step)`` moves ``x`` by a tangent step: on R^3 a difference and a sum, on SO(3)
    the log and exp of the relative rotation. Samples within ``coincident`` of a point pull
    nothing there (``_at_median`` weighs them).
    """

    def __init__(self, samples, w, residuals, retract, coincident: float):
        self.samples, self.w = samples, w
        self.residuals, self.retract, self.coincident = residuals, retract, coincident

    def at(self, x):
        """(cost, pull, sum of 1/d weights, Hessian, far mask, distances) at ``x``."""
        v = self.residuals(x)
        dist = np.linalg.norm(v, axis=1)
        far = (dist > self.coincident) & (self.w > 0.0)
        inv = self.w[far] / dist[far]
        u = v[far] / dist[far, None]
        pull = np.einsum('n,ni->i', inv, v[far])
        # Hessian of sum_i w_i |x - x_i| (flat; on SO(3) the curvature terms are dropped, which
        # only changes the rate near the solution, not the solution).
        hess = np.sum(inv) * np.eye(3) - np.einsum('n,ni,nj->ij', inv, u, u)
        return float(np.dot(self.w, dist)), pull, float(np.sum(inv)), hess, far, dist

    def cost(self, x) -> float:
        return float(np.dot(self.w, np.linalg.norm(self.residuals(x), axis=1)))


def _l1_minimise(problem: _L1Problem, start) -> tuple[np.ndarray, int, bool]:
    """
    Minimiser of ``problem``'s weighted sum of distances: Newton steps safeguarded by Weiszfeld.

    Plain Weiszfeld (a majorise-minimise step of curvature ``sum_i w_i / d_i``) stalls where the
    cost is nearly flat, which is the normal case for a moving body: samples along a smooth path
    leave the median free along the path, and the iteration crawls at a linear rate near 1. Each
    iteration here therefore tries the Newton step of the exact Hessian first (with backtracking)
    and falls back to the Vardi-Zhang-modified Weiszfeld step, which always lowers the cost.
    Before every step the sample nearest the iterate is tested as the minimiser (the subgradient
    condition of ``_at_median``), since Weiszfeld only approaches a median that sits on a sample
    sub-linearly. Converged: the iterate or a sample meets the optimality condition, the
    smallest subgradient is below ``L1_GRADIENT_TOLERANCE`` (weights sum to 1, so it is
    dimensionless), or no step lowers the cost any more (rounding level).
    """
    x = start
    cost, pull, inv_sum, hess, far, dist = problem.at(x)
    for iteration in range(1, L1_MAX_ITERATIONS + 1):
        if _at_median(pull, problem.w, far):
            return x, iteration, True
        k = int(np.argmin(np.where(far, dist, np.inf)))
        sample = problem.samples[k]
        s_cost, s_pull, s_inv, s_hess, s_far, s_dist = problem.at(sample)
        if _at_median(s_pull, problem.w, s_far):
            return sample, iteration, True
        if s_cost < cost:
            x, cost, pull, inv_sum, hess, far, dist = (sample, s_cost, s_pull, s_inv, s_hess,
                                                        s_far, s_dist)
        coincident = float(np.sum(problem.w[~far]))
        pull_norm = float(np.linalg.norm(pull))
        if pull_norm - coincident <= L1_GRADIENT_TOLERANCE:
            return x, iteration, True
        candidates = []
        if coincident == 0.0:
            try:
                newton = np.linalg.solve(hess, pull)
            except np.linalg.LinAlgError:
                newton = None
            if newton is not None and np.all(np.isfinite(newton)) and np.dot(newton, pull) > 0:
                candidates += [newton * 0.5 ** j for j in range(L1_NEWTON_BACKTRACKS)]
        # Vardi-Zhang: on a sample of weight w_c, the Weiszfeld step shrinks by (1 - w_c/|pull|).
        candidates.append(pull / inv_sum * (1.0 - coincident / pull_norm))
        for step in candidates:
            trial = problem.retract(x, step)
            trial_cost = problem.cost(trial)
            if trial_cost < cost:
                x = trial
                break
        else:
            return x, iteration, True
        cost, pull, inv_sum, hess, far, dist = problem.at(x)
    return x, L1_MAX_ITERATIONS, False


def _l1_mean(q: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, int, bool]:
    """The rotation minimising the weighted sum of geodesic distances, from the medoid."""
    problem = _L1Problem(q, w, lambda mean: so3.log(so3.between(mean, q)),
                         lambda mean, step: so3.compose(mean, so3.exp(step)),
                         WEISZFELD_COINCIDENT_RAD)
    return _l1_minimise(problem, _medoid(q, w))


def _geometric_median(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, int, bool]:
    """Geometric median of points ``(N, 3)``, started from the weighted mean."""
    # Work relative to the weighted mean: far from the origin (a car's UTM coordinates) the
    # differences would otherwise lose digits.
    origin = np.einsum('n,ni->i', w, p)
    local = p - origin
    problem = _L1Problem(local, w, lambda median: local - median,
                         lambda median, step: median + step, WEISZFELD_COINCIDENT_M)
    median, iterations, converged = _l1_minimise(problem, np.zeros(3))
    return median + origin, iterations, converged


def _outlier_mask(residuals: np.ndarray, w: np.ndarray, floor: float) -> np.ndarray:
    threshold = max(OUTLIER_MEDIAN_FACTOR * _weighted_median(residuals, w), floor)
    return residuals <= threshold


def _stamps_s(t_ns, n: int) -> np.ndarray | None:
    if t_ns is None:
        return None
    t = np.asarray(t_ns)
    if t.shape != (n,):
        raise ShapeError(f't_ns must have shape ({n},), got {t.shape}')
    if n and not np.issubdtype(t.dtype, np.integer):
        raise ShapeError(f't_ns must be integer nanoseconds, got dtype {t.dtype}')
    if not n:
        return None
    t = t.astype(np.int64)
    # Differences from the earliest stamp, exact even across the whole int64 range (they wrap
    # in int64 but are correct as uint64).
    with np.errstate(over='ignore'):
        offsets = (t - np.min(t)).view(np.uint64)
    return offsets.astype(np.float64) * 1e-9


def _trend_residuals(v: np.ndarray, t_s: np.ndarray | None, w: np.ndarray,
                     floor: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Outlier mask and residual norms of tangent vectors ``v`` (N, 3) about their motion.

    Without stamps the residual is ``|v_i|`` (the distance from the median; a body held still).
    With stamps it is the distance from a weighted least-squares polynomial in time of degree
    up to ``OUTLIER_TREND_DEGREE`` (lower for few samples, so that residuals stay free), fitted
    on all samples and then again on the inliers of the first pass: a moving body's samples
    are far from their median by the motion, not by error.
    """
    n = v.shape[0]
    res = np.linalg.norm(v, axis=1)
    mask = _outlier_mask(res, w, floor)
    if t_s is None:
        return mask, res
    degree = min(OUTLIER_TREND_DEGREE, (n - 1) // OUTLIER_TREND_SAMPLES_PER_TERM)
    span = float(np.max(t_s) - np.min(t_s))
    x = (t_s - 0.5 * (np.max(t_s) + np.min(t_s))) / (0.5 * span if span > 0.0 else 1.0)
    basis = np.vander(x, degree + 1)
    keep = np.ones(n, dtype=bool)
    for _ in range(OUTLIER_TREND_PASSES):
        sw = np.sqrt(w * keep)
        coef = np.linalg.lstsq(basis * sw[:, None], v * sw[:, None], rcond=None)[0]
        res = np.linalg.norm(v - basis @ coef, axis=1)
        keep = _outlier_mask(res, w, floor)
    return keep, res


def average_rotations(q_xyzw, method: str = DEFAULT_METHOD, weights=None,
                      return_stats: bool = False, *, t_ns=None):
    """
    Average rotations given as quaternions.

    Parameters
    ----------
    q_xyzw : array_like, shape (N, 4)
        Quaternions ``(x, y, z, w)``, ``N >= 1``; the sign of each is irrelevant, small norm
        errors are normalised away.
    method : {'quaternion', 'chordal', 'geodesic', 'l1'}
        See the module docstring.
    weights : array_like, shape (N,), optional
        Non-negative weights, not all zero (normalised internally). Default: equal weights.
    return_stats : bool
        Also return a ``RotationAverageStats``.
    t_ns : array_like of int, shape (N,), optional
        Stamps. Only ``l1`` uses them: its outlier rule then measures residuals about the
        motion over the window (see ``_trend_residuals``), not about the median.

    Returns
    -------
    numpy.ndarray, shape (4,)
        The mean as a unit quaternion with ``w >= 0``; with ``return_stats`` the pair
        ``(mean, stats)``.

    Raises
    ------
    NotEnoughDataError
        For an empty input.
    InvalidQuaternionError
        For a NaN, infinite or non-unit quaternion (names the index).
    ConfigError
        For an unknown method (lists the known ones) or bad weights (names the index).
    ConvergenceError
        When ``geodesic`` or ``l1`` hits its iteration cap and ``return_stats`` is False.
    """
    method = _check_method(method)
    q = _check_quaternions(q_xyzw)
    w = _check_weights(weights, q.shape[0])
    t_s = _stamps_s(t_ns, q.shape[0])
    iterations, converged = 0, True
    if method == 'quaternion':
        mean = _quaternion_mean(q, w)
    elif method == 'chordal':
        mean = _chordal_mean(q, w)
    elif method == 'geodesic':
        mean, iterations, converged = _karcher_mean(q, w)
    else:
        median, iterations, converged = _l1_mean(q, w)
        inliers, _ = _trend_residuals(so3.log(so3.between(median, q)), t_s, w,
                                      OUTLIER_MIN_RESIDUAL_RAD)
        mean, refine_iterations, refined = _karcher_mean(q[inliers], w[inliers], median)
        iterations += refine_iterations
        converged = converged and refined
    mean = so3.canonical(mean / np.linalg.norm(mean))
    if not converged and not return_stats:
        tolerance = (f'{GEODESIC_TOLERANCE_RAD} rad' if method == 'geodesic'
                     else f'{L1_GRADIENT_TOLERANCE} on the subgradient')
        raise ConvergenceError(
            f'{method} rotation average did not converge in {iterations} iterations '
            f'(tolerance {tolerance}); call with return_stats=True to get the last iterate')
    if not return_stats:
        return mean
    residuals = so3.angle_between(mean, q)
    if method != 'l1':
        inliers = np.ones(q.shape[0], dtype=bool)
    stats = RotationAverageStats(
        dispersion_rad=_weighted_rms(residuals, w, inliers),
        residuals_rad=residuals,
        inlier_mask=inliers,
        iterations=iterations,
        converged=converged,
        method=method,
    )
    return mean, stats


def _weighted_rms(values: np.ndarray, w: np.ndarray, mask: np.ndarray) -> float:
    wm = w[mask]
    total = float(np.sum(wm))
    if total <= 0.0:
        return 0.0
    return float(np.sqrt(np.dot(wm, values[mask] ** 2) / total))


def average_poses(*arrays, method: str = DEFAULT_METHOD, weights=None, t_ns=None) -> PoseAverage:
    """
    Average poses: translation and rotation averaged separately (R^3 x SO(3)).

    Called as ``average_poses(p_xyz, q_xyzw, method=..., weights=...)``, or in the shared
    contract's form ``average_poses(t_ns_or_none, p_xyz, q_xyzw, method=..., weights=...)``.

    Parameters
    ----------
    *arrays
        ``(p_xyz, q_xyzw)`` or ``(t_ns_or_none, p_xyz, q_xyzw)``: positions (m) ``(N, 3)``,
        finite; orientations ``(N, 4)``, sign irrelevant; stamps ``(N,)`` int ns (only checked
        for length: the average does not depend on time).
    method : {'quaternion', 'chordal', 'geodesic', 'l1'}
        Rotation method. Translations are averaged by the weighted mean, except with ``l1``,
        which takes the weighted geometric median (Weiszfeld) and flags a sample as an outlier
        when either its rotation or its position residual breaks the module's outlier rule.
    weights : array_like, shape (N,), optional
        Non-negative weights, not all zero.
    t_ns : array_like of int, shape (N,), optional
        Stamps, as a keyword.

    Returns
    -------
    PoseAverage

    Raises
    ------
    NotEnoughDataError, InvalidQuaternionError, InvalidPositionError, ShapeError, ConfigError,
    ConvergenceError
        As ``average_rotations``, plus non-finite positions (names the index) and mismatched
        lengths.
    """
    if len(arrays) == 2:
        p_xyz, q_xyzw = arrays
    elif len(arrays) == 3:
        if t_ns is not None and arrays[0] is not None:
            raise ConfigError('t_ns given both positionally and as a keyword')
        t_ns = arrays[0] if t_ns is None else t_ns
        p_xyz, q_xyzw = arrays[1:]
    else:
        raise ConfigError(f'average_poses takes (p_xyz, q_xyzw) or (t_ns_or_none, p_xyz, '
                          f'q_xyzw) positionally, got {len(arrays)} arrays')
    method = _check_method(method)
    q = _check_quaternions(q_xyzw)
    p = np.asarray(p_xyz, dtype=np.float64)
    if p.ndim == 1 and p.shape == (3,):
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f'p_xyz must have shape (N, 3), got {p.shape}')
    n = q.shape[0]
    if p.shape[0] != n:
        raise ShapeError(f'p_xyz has {p.shape[0]} rows but q_xyzw has {n}')
    t_s = _stamps_s(t_ns, n)
    bad = ~np.all(np.isfinite(p), axis=1)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise InvalidPositionError(f'p_xyz[{i}] = {p[i]} is not finite')
    w = _check_weights(weights, n)
    q_mean, rot_stats = average_rotations(q, method=method, weights=w, return_stats=True,
                                          t_ns=t_ns)
    if not rot_stats.converged:
        raise ConvergenceError(
            f'{method} rotation average did not converge in {rot_stats.iterations} iterations')
    if method == 'l1':
        p_mean, iterations, converged = _geometric_median(p, w)
        if not converged:
            raise ConvergenceError(
                f'geometric median of p_xyz did not converge in {iterations} iterations')
        p_res = np.linalg.norm(p - p_mean, axis=1)
        p_inliers, _ = _trend_residuals(p - p_mean, t_s, w, OUTLIER_MIN_RESIDUAL_M)
        inliers = rot_stats.inlier_mask & p_inliers
    else:
        p_mean = np.einsum('n,ni->i', w, p)
        p_res = np.linalg.norm(p - p_mean, axis=1)
        inliers = np.ones(n, dtype=bool)
    dev = np.concatenate(
        [p - p_mean, so3.log(so3.compose(q, so3.inverse(q_mean)))], axis=1)[inliers]
    wi = w[inliers]
    covariance = np.einsum('n,ni,nj->ij', wi, dev, dev) / np.sum(wi)
    return PoseAverage(
        p_xyz=p_mean,
        q_xyzw=q_mean,
        covariance=0.5 * (covariance + covariance.T),
        samples_used=int(np.count_nonzero(inliers)),
        outliers=int(np.count_nonzero(~inliers)),
        inlier_mask=inliers,
        dispersion_m=_weighted_rms(p_res, w, inliers),
        dispersion_rad=_weighted_rms(rot_stats.residuals_rad, w, inliers),
        method=method,
    )
