"""
The time offset between two pose sources, from their orientations alone.

Sign: OTHER's stamp + ``offset_s`` = REF's clock; ``shift_stamps(other_t_ns, offset_s)`` puts
OTHER's samples on REF's clock.

Model
    ``q_ref(t + offset) = q_wr_wo * q_other(t) * q_bo_br`` for every raw OTHER sample at ``t``:
    ``q_wr_wo`` (``world_rotation_xyzw``) takes OTHER's world frame into REF's, ``q_bo_br``
    (``body_rotation_xyzw``) is the fixed rotation from REF's body frame to OTHER's. Neither is
    known. For each trial offset both are solved in closed form, as in hand-eye calibration:
    the body rotation first from the rotation vectors of relative motions over
    ``HAND_EYE_LAG_S`` (they see only the body rotation), then both by alternating orthogonal
    Procrustes steps on ``|M_ref - A M_other B|_F``. The cost is what is left: the rotation
    residual of OTHER's raw samples against REF's spline, so neither unknown frame biases it.

Search
    A coarse grid of step ``COARSE_STEP_S`` over ``[-max_offset_s, max_offset_s]`` on at most
    ``COARSE_MAX_SAMPLES`` samples with a trimmed cost (global, insensitive to spikes), then
    bounded Brent (``scipy.optimize.minimize_scalar``) on every usable sample within one grid
    step of the best node. The refinement is iteratively reweighted: Cauchy weights at scale
    ``CAUCHY_C`` times the robust (MAD) residual scale are fixed for one Brent run and
    recomputed at its minimum, ``IRLS_ROUNDS`` times, so the spikes of motion capture near its
    dropouts count for little. Only OTHER samples that stay inside one run of REF over the whole
    searched interval take part, so the set does not change with the trial offset.

Uncertainty
    Gauss-Newton at the minimum: the residual scale of the weighted fit times the inverse
    information of (offset, body rotation, world rotation), whose offset column is REF's body
    angular velocity. The offset's variance is taken after the two rotations are marginalised,
    so motion they could also explain does not count.

Refusals (``OffsetNotDeterminedError``)
    Fewer than ``min_overlap_s`` seconds of OTHER samples inside REF; an effective angular rate
    (square root of the offset's information per sample, rad/s) below ``min_rate_rad_s``: with
    too little rotation, or rotation about a fixed axis explained by the two frames, a
    rotation-only estimate is not determined; a best offset on the edge of the search range.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from scipy.optimize import minimize_scalar

from pose_interp.core import so3
from pose_interp.core.errors import ConfigError, OffsetNotDeterminedError
from pose_interp.core.samples import INT64_MAX, INT64_MIN

NS_PER_S = 1_000_000_000
DEFAULT_MAX_OFFSET_S = 0.5
#: The overlap (seconds of OTHER samples inside REF) below which no estimate is given.
DEFAULT_MIN_OVERLAP_S = 10.0
#: RMS angular rate (rad/s) that the offset must see after the two frames take their share.
DEFAULT_MIN_RATE_RAD_S = 0.05
#: Grid step of the coarse search; well below the width of a rotation residual's basin.
COARSE_STEP_S = 0.01
#: The coarse search uses at most this many OTHER samples (evenly picked).
COARSE_MAX_SAMPLES = 1000
#: The coarse cost keeps residuals below this many times their median (spikes are dropped).
COARSE_TRIM_FACTOR = 3.0
#: Lag (s) of the relative motions that give the body rotation its first value.
HAND_EYE_LAG_S = 0.5
#: Alternating Procrustes steps for the two rotations per trial offset.
ALTERNATIONS = 10
#: Reweighted Brent runs in the refinement.
IRLS_ROUNDS = 2
#: Cauchy scale as a multiple of the MAD residual scale (95 % efficiency for Gaussian residuals).
CAUCHY_C = 2.3849
#: MAD to standard deviation for Gaussian residuals.
MAD_TO_SIGMA = 1.4826
#: A residual scale never goes below this (rad): an exact fit would give zero weights' scale.
MIN_RESIDUAL_SCALE_RAD = 1e-9
#: Brent stops when the offset is known to this many seconds.
BRENT_XTOL_S = 1e-7
#: Parameters beside the offset in the information matrix: body and world rotations.
_N_ROTATION_PARAMS = 6


@dataclass(frozen=True, eq=False)
class TimeOffset:
    """
    The estimated offset and the frames found with it.

    Attributes
    ----------
    offset_s : float
        OTHER's stamp + ``offset_s`` = REF's clock.
    offset_std_s : float
        Its standard deviation (Gauss-Newton, see the module notes).
    body_rotation_xyzw : numpy.ndarray, shape (4,)
        ``q_bo_br``: REF's body frame into OTHER's.
    world_rotation_xyzw : numpy.ndarray, shape (4,)
        ``q_wr_wo``: OTHER's world frame into REF's.
    residual : float
        RMS rotation residual (rad) of the inlier samples (Cauchy weight above one half).
    overlap_s : float
        Seconds of OTHER samples that took part.
    n_samples : int
        OTHER samples that took part.
    n_outliers : int
        Of those, samples with Cauchy weight one half or less.
    rate_rad_s : float
        The effective angular rate that determines the offset (see the refusals).
    """

    offset_s: float
    offset_std_s: float
    body_rotation_xyzw: np.ndarray
    world_rotation_xyzw: np.ndarray
    residual: float
    overlap_s: float
    n_samples: int
    n_outliers: int
    rate_rad_s: float

    def as_dict(self) -> dict:
        """JSON-ready fields (the keys of ``pose-interp offset --json``)."""
        return {
            'offset_s': self.offset_s, 'offset_std_s': self.offset_std_s,
            'body_rotation_xyzw': [float(v) for v in self.body_rotation_xyzw],
            'world_rotation_xyzw': [float(v) for v in self.world_rotation_xyzw],
            'residual': self.residual, 'overlap_s': self.overlap_s,
            'n_samples': self.n_samples, 'n_outliers': self.n_outliers,
            'rate_rad_s': self.rate_rad_s,
        }


def shift_stamps(t_ns, offset_s: float) -> np.ndarray:
    """
    Stamps moved onto the other clock: ``t_ns + round(offset_s * 1e9)`` (int64 ns).

    Raises
    ------
    ConfigError
        ``offset_s`` is not finite.
    """
    if not (isinstance(offset_s, (int, float)) and math.isfinite(offset_s)):
        raise ConfigError(f'time offset must be a finite number of seconds, got {offset_s!r}')
    t = np.asarray(t_ns, dtype=np.int64)
    if abs(float(offset_s)) > (INT64_MAX - INT64_MIN) / NS_PER_S:
        raise ConfigError(f'time offset {offset_s!r} s is outside the int64 nanosecond range')
    offset_ns = round(float(offset_s) * NS_PER_S)
    if t.size:
        # checked in Python ints first: the int64 sum would wrap silently (or overflow)
        lo, hi = int(t.min()) + offset_ns, int(t.max()) + offset_ns
        if lo < INT64_MIN or hi > INT64_MAX:
            raise ConfigError(f'time offset {offset_s!r} s takes the stamps '
                              f'{int(t.min())} .. {int(t.max())} ns to {lo} .. {hi} ns, outside '
                              f'the int64 nanosecond range')
    elif not INT64_MIN <= offset_ns <= INT64_MAX:
        raise ConfigError(f'time offset {offset_s!r} s is outside the int64 nanosecond range')
    return t + np.int64(offset_ns)


def _project(m: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``m`` (3, 3) in the Frobenius norm."""
    u, _, vt = np.linalg.svd(m)
    flip = np.array([1.0, 1.0, -1.0 if np.linalg.det(u) * np.linalg.det(vt) < 0 else 1.0])
    return (u * flip) @ vt


class _Problem:
    """OTHER's raw samples (a subset) against REF's spline, for trial offsets."""

    def __init__(self, ref, t_ns: np.ndarray, q_xyzw: np.ndarray, lag: int):
        self.ref = ref
        self.t_ns = t_ns
        self.q_other = q_xyzw
        self.m_other = so3.matrix_from_xyzw_direct(so3.normalize_xyzw(q_xyzw))
        self.lag = lag
        self.v_other = so3.log(so3.between(q_xyzw[:-lag], q_xyzw[lag:])) if lag else None

    def ref_at(self, offset_s: float) -> np.ndarray:
        """REF's rotation matrices at OTHER's stamps + ``offset_s``, shape (n, 3, 3)."""
        _, q = self.ref.evaluate(shift_stamps(self.t_ns, offset_s))
        return so3.matrix_from_xyzw_direct(q)

    def hand_eye(self, m_ref: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The body rotation from relative motions over ``lag`` samples (blind to the worlds)."""
        if not self.lag:
            return np.eye(3)
        rel = np.einsum('nji,njk->nik', m_ref[:-self.lag], m_ref[self.lag:])
        v_ref = so3.log(so3.xyzw_from_matrix(rel))
        wp = np.minimum(w[:-self.lag], w[self.lag:])
        # v_other = B v_ref for every pair.
        return _project(np.einsum('n,ni,nj->ij', wp, self.v_other, v_ref))

    def fit(self, m_ref: np.ndarray, w: np.ndarray, b: np.ndarray | None = None):
        """
        Rotations ``A`` (world) and ``B`` (body) for weights ``w``, and squared residuals.

        The residual of a sample is chordal, ``|M_ref - A M_other B|_F^2 = 4 (1 - cos angle)``,
        the squared angle to fourth order. ``b`` starts the alternation (default: hand-eye).
        """
        if b is None:
            b = self.hand_eye(m_ref, w)
        # Both Procrustes steps are linear in the weighted moments
        # T[a, b, c, d] = sum w M_ref[a, b] M_other[c, d]; computed once, they make each step
        # a 3x3 problem whatever the number of samples.
        n = w.shape[0]
        moments = ((w[:, None] * m_ref.reshape(n, 9)).T @ self.m_other.reshape(n, 9))
        moments = moments.reshape(3, 3, 3, 3)
        for _ in range(ALTERNATIONS):
            # A from sum w M_ref B^T M_other^T, then B from sum w M_other^T A^T M_ref.
            a = _project(np.einsum('kj,ijlk->il', b, moments))
            b = _project(np.einsum('kj,klji->il', a, moments))
        pred = a @ self.m_other @ b
        r2 = np.maximum(6.0 - 2.0 * np.einsum('nij,nij->n', pred, m_ref), 0.0)
        return a, b, r2

    def residual_vectors(self, m_ref: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``log((A M_other B)^-1 M_ref)`` per sample, in REF's body frame (rad)."""
        rel = np.einsum('nji,njk->nik', a @ self.m_other @ b, m_ref)
        return so3.log(so3.xyzw_from_matrix(rel))

    def cost(self, offset_s: float, w: np.ndarray, b: np.ndarray) -> float:
        """The weighted residual at ``offset_s``, the alternation started from ``b``."""
        r2 = self.fit(self.ref_at(offset_s), w, b)[2]
        return float(np.sum(w * r2))


def _usable(ref, t_ns: np.ndarray, lo_s: float, hi_s: float) -> np.ndarray:
    """Samples whose shifted stamps stay inside one run of ``ref`` for offsets in [lo, hi]."""
    runs = np.array(ref.runs_ns, dtype=np.int64).reshape(-1, 2)
    lo = shift_stamps(t_ns, lo_s)
    hi = shift_stamps(t_ns, hi_s)
    j = np.searchsorted(runs[:, 0], lo, side='right') - 1
    ok = j >= 0
    ok[ok] = hi[ok] <= runs[j[ok], 1]
    return ok


def _overlap_s(other, t_ns: np.ndarray, used: np.ndarray) -> float:
    """Seconds between consecutive used samples, brackets longer than OTHER's gaps left out."""
    dt = np.diff(t_ns) / NS_PER_S
    both = used[:-1] & used[1:] & (dt <= other.max_gap_s)
    return float(np.sum(dt[both]))


def _lag(other_t_ns: np.ndarray) -> int:
    spacing = float(np.median(np.diff(other_t_ns))) / NS_PER_S
    return max(1, int(round(HAND_EYE_LAG_S / spacing)))


def _cauchy_weights(r2: np.ndarray) -> np.ndarray:
    norm = np.sqrt(r2)
    scale = max(MAD_TO_SIGMA * float(np.median(norm)), MIN_RESIDUAL_SCALE_RAD)
    return 1.0 / (1.0 + (norm / (CAUCHY_C * scale)) ** 2)


def _check_rate(rate: float, min_rate_rad_s: float) -> None:
    if rate < min_rate_rad_s:
        raise OffsetNotDeterminedError(
            f'offset: the motion does not determine it: effective angular rate {rate:.4f} '
            f'rad/s (rotation the two frames cannot explain) is below the minimum '
            f'{min_rate_rad_s} rad/s')


def _coarse(ref, other, max_offset_s: float, min_rate_rad_s: float) -> float:
    """The grid node with the lowest trimmed cost (after a first look at the rotation)."""
    t, q = other.t_ns, other.q_xyzw
    used = _usable(ref, t, -max_offset_s, max_offset_s)
    idx = np.flatnonzero(used)
    if idx.size > COARSE_MAX_SAMPLES:
        idx = idx[np.linspace(0, idx.size - 1, COARSE_MAX_SAMPLES).round().astype(int)]
    problem = _Problem(ref, t[idx], q[idx], min(_lag(t[idx]), max(idx.size - 1, 0)))
    grid = np.arange(-max_offset_s, max_offset_s + 0.5 * COARSE_STEP_S, COARSE_STEP_S)
    ones = np.ones(idx.size)
    # Refused before the search when REF hardly turns: a flat cost has no minimum to find.
    info, w_sum = _information(ref, problem.t_ns, 0.0, problem.ref_at(0.0), ones)
    _check_rate(math.sqrt(info / w_sum), min_rate_rad_s)
    # One evaluation for the whole grid: a spline's per-call cost is paid once.
    n = idx.size
    stamps = problem.t_ns[None, :] + np.round(grid * NS_PER_S).astype(np.int64)[:, None]
    _, q_grid = ref.evaluate(stamps.reshape(-1))
    m_grid = so3.matrix_from_xyzw_direct(q_grid).reshape(grid.size, n, 3, 3)
    costs = np.empty(grid.size)
    for k in range(grid.size):
        _, b, r2 = problem.fit(m_grid[k], ones)
        keep = (r2 <= COARSE_TRIM_FACTOR ** 2 * np.median(r2)).astype(np.float64)
        r2 = problem.fit(m_grid[k], keep, b)[2]
        costs[k] = float(np.sum(keep * r2) / np.sum(keep))
    best = int(np.argmin(costs))
    if best in (0, grid.size - 1):
        raise OffsetNotDeterminedError(
            f'the best offset lies at the edge of the search range +-{max_offset_s} s '
            f'({grid[best]:+.3f} s); widen the range (max_offset_s, --max-offset)')
    return float(grid[best])


def _information(ref, t_ns, offset_s, m_ref, w) -> tuple[float, float]:
    """The offset's marginal information per unit weight, and the weights' sum."""
    _, omega = ref.velocity(shift_stamps(t_ns, offset_s), frame='child')
    n = t_ns.shape[0]
    jac = np.zeros((n, 3, 1 + _N_ROTATION_PARAMS))
    jac[:, :, 0] = omega
    jac[:, :, 1:4] = -np.eye(3)
    jac[:, :, 4:7] = -np.transpose(m_ref, (0, 2, 1))
    info = np.einsum('n,nki,nkj->ij', w, jac, jac)
    schur = info[0, 0] - info[0, 1:] @ np.linalg.lstsq(info[1:, 1:], info[1:, 0], rcond=None)[0]
    return float(max(schur, 0.0)), float(np.sum(w))


def estimate_time_offset(ref, other, max_offset_s: float = DEFAULT_MAX_OFFSET_S, *,
                         min_overlap_s: float = DEFAULT_MIN_OVERLAP_S,
                         min_rate_rad_s: float = DEFAULT_MIN_RATE_RAD_S) -> TimeOffset:
    """
    The offset that puts OTHER's samples on REF's clock, with the two frames' rotations.

    Parameters
    ----------
    ref : PoseSpline
        The reference: its curve is evaluated at OTHER's shifted stamps.
    other : PoseSpline
        The other source: only its raw samples (``t_ns``, ``q_xyzw``) and ``max_gap_s`` are used.
    max_offset_s : float
        The search range is ``[-max_offset_s, max_offset_s]``.
    min_overlap_s : float
        Refuse with less overlap than this (s).
    min_rate_rad_s : float
        Refuse when the effective angular rate is below this (rad/s).

    Returns
    -------
    TimeOffset

    Raises
    ------
    ConfigError
        A non-positive or non-finite option.
    OffsetNotDeterminedError
        See the module notes; the message names the figure at fault and the limit.
    """
    for name, value in (('max_offset_s', max_offset_s), ('min_overlap_s', min_overlap_s),
                        ('min_rate_rad_s', min_rate_rad_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(f'{name} must be a finite number > 0, got {value!r}')
    t, q = other.t_ns, other.q_xyzw
    if ref.n_samples < 2 or t.shape[0] < 2:
        raise OffsetNotDeterminedError(
            f'offset: need at least 2 samples in each source, got {ref.n_samples} (ref) and '
            f'{t.shape[0]} (other)')
    overlap = _overlap_s(other, t, _usable(ref, t, -max_offset_s, max_offset_s))
    if overlap < min_overlap_s:
        raise OffsetNotDeterminedError(
            f'offset: the sources overlap for {overlap:.3f} s over the whole search range '
            f'+-{max_offset_s} s, less than the minimum {min_overlap_s} s')
    start = _coarse(ref, other, max_offset_s, min_rate_rad_s)
    lo, hi = start - COARSE_STEP_S, start + COARSE_STEP_S
    used = _usable(ref, t, lo, hi)
    idx = np.flatnonzero(used)
    problem = _Problem(ref, t[idx], q[idx], min(_lag(t[idx]), idx.size - 1))
    offset = start
    w = np.ones(idx.size)
    m_ref = problem.ref_at(offset)
    b = problem.hand_eye(m_ref, w)
    for _ in range(IRLS_ROUNDS):
        a, b, r2 = problem.fit(m_ref, w, b)
        w = _cauchy_weights(r2)
        found = minimize_scalar(problem.cost, bounds=(lo, hi), args=(w, b), method='bounded',
                                options={'xatol': BRENT_XTOL_S})
        offset = float(found.x)
        m_ref = problem.ref_at(offset)
    a, b, _ = problem.fit(m_ref, w, b)
    r = problem.residual_vectors(m_ref, a, b)
    r2 = np.sum(r * r, axis=1)
    info, w_sum = _information(ref, t[idx], offset, m_ref, w)
    rate = math.sqrt(info / w_sum)
    _check_rate(rate, min_rate_rad_s)
    dof = 3.0 * w_sum - (1 + _N_ROTATION_PARAMS)
    sigma2 = float(np.sum(w * r2)) / max(dof, 1.0)
    inlier = w > 0.5
    return TimeOffset(
        offset_s=offset, offset_std_s=math.sqrt(sigma2 / info),
        body_rotation_xyzw=so3.canonical(so3.xyzw_from_matrix(b)),
        world_rotation_xyzw=so3.canonical(so3.xyzw_from_matrix(a)),
        residual=float(np.sqrt(np.mean(r2[inlier]))) if np.any(inlier) else math.nan,
        overlap_s=_overlap_s(other, t, used), n_samples=int(idx.size),
        n_outliers=int(np.count_nonzero(~inlier)), rate_rad_s=rate)
