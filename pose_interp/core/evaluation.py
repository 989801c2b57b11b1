"""
Accuracy protocols: decimate a recording, interpolate it back, measure the error.

Pure functions, arrays in and numbers out; the offline ``pose-interp evaluate`` command, the
accuracy tests and ``benchmarks/bench_accuracy.py`` all call this module.

The decimate-and-reinterpolate protocol (``decimate_study``)
    1. The recording (strictly increasing int64 ns stamps) is decimated: every ``every``-th
       sample is kept, starting with the first. Asked for a rate instead,
       ``every = max(1, round(1 / (rate_hz * median source spacing)))``.
    2. The *nominal decimated spacing* is ``every`` times the median source spacing. A bracket
       between two consecutive kept samples is a *dropout* when it is longer than
       ``dropout_factor`` (default ``DROPOUT_FACTOR`` = 1.5) times the nominal spacing: the
       source lost samples there, and there is no truth worth scoring against what a method
       invents across it. With ``every = k``, a bracket spans ``k`` source intervals, so it
       exceeds the factor only when the source lost at least ``k / 2`` nominal source spacings
       of time inside it; one lost sample (a bracket ``(k + 1) / k`` long) is not a dropout for
       ``k >= 3``, and stamp jitter in the shared recordings is far below 50 %. The held-out
       samples inside such a bracket are excluded from the scores (counted in
       ``Split.excluded``); the kept samples around it are still given to every method.
    3. The held-out stamps are the samples not kept, strictly inside the kept span, whose
       bracket is not a dropout. The methods are built from the kept samples only (with their
       own defaults, e.g. ``PoseSpline``'s ``max_gap_s``) and evaluated at the held-out stamps.
    4. Errors against the held-out truth: translation ``|p - p_true|`` (m) and rotation the
       geodesic angle ``angle_between(q, q_true)`` (rad); RMS and max of each.

The baselines are measured in the same call: ``linear`` is ``PoseSpline(method='linear')`` (tf2's
lerp + slerp, tested against an independent tf2 reference in the spline tests), and ``scipy`` is
``scipy.interpolate.CubicSpline`` (not-a-knot) on positions with
``scipy.spatial.transform.RotationSpline`` on orientations, built on float seconds from the first
kept sample.

The noisy protocol (``noisy_study``)
    The recording is decimated to about ``NOISY_RATE_HZ`` (30 Hz); Gaussian noise of
    ``NOISY_SIGMA_P_M`` (2 mm) per axis is added to the kept positions, and a right-multiplied
    rotation vector with ``NOISY_SIGMA_R_RAD`` (0.2 deg) per axis to the kept orientations, from
    ``numpy.random.default_rng(seed)``; errors are measured against the clean held-out truth.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from pose_interp.core import so3
from pose_interp.core.errors import (
    ConfigError,
    InvalidPositionError,
    NonMonotonicTimeError,
    NotEnoughDataError,
    ShapeError,
)
from pose_interp.core.samples import NS_PER_S

# A kept-to-kept bracket longer than this many nominal decimated spacings is a dropout.
DROPOUT_FACTOR = 1.5
# Name of the scipy CubicSpline + RotationSpline baseline in results.
SCIPY = 'scipy'
# The noisy protocol of the issue.
NOISY_RATE_HZ = 30.0
NOISY_SIGMA_P_M = 0.002
NOISY_SIGMA_R_RAD = math.radians(0.2)
# The accuracy protocol's rate.
STUDY_RATE_HZ = 10.0
# Fewest kept samples a study needs (scipy's not-a-knot cubic needs 4).
MIN_KEPT_SAMPLES = 4


@dataclass(frozen=True, eq=False)
class MethodAccuracy:
    """
    Error of one method against the held-out truth.

    Attributes
    ----------
    method : str
        ``PoseSpline`` method name, or ``'scipy'`` for the scipy baseline.
    rms_translation_m, max_translation_m : float
        RMS and max of ``|p - p_true|`` over the stamps the method gave a pose for.
    rms_rotation_rad, max_rotation_rad : float
        RMS and max geodesic angle to the true orientation.
    evaluated : int
        Held-out stamps scored.
    missing : int
        Held-out stamps for which the method returned no pose (a NaN row); not in the figures.
    t_ns : numpy.ndarray, shape (M,)
        The held-out stamps.
    translation_error_m, rotation_error_rad : numpy.ndarray, shape (M,)
        Per-stamp errors (NaN where missing).
    """

    method: str
    rms_translation_m: float
    max_translation_m: float
    rms_rotation_rad: float
    max_rotation_rad: float
    evaluated: int
    missing: int
    t_ns: np.ndarray
    translation_error_m: np.ndarray
    rotation_error_rad: np.ndarray


@dataclass(frozen=True, eq=False)
class Split:
    """
    Which samples a decimation keeps and which it scores against.

    Attributes
    ----------
    kept : numpy.ndarray of int, shape (K,)
        Indices of the kept samples.
    held_out : numpy.ndarray of int, shape (M,)
        Indices of the scored samples (not kept, inside the kept span, not in a dropout).
    every : int
        Decimation factor.
    spacing_ns : int
        Nominal decimated spacing: ``every`` times the median source spacing.
    dropout_brackets : int
        Kept-to-kept brackets longer than ``dropout_factor * spacing_ns``.
    excluded : int
        Samples not kept, inside the span, left out because their bracket is a dropout.
    """

    kept: np.ndarray
    held_out: np.ndarray
    every: int
    spacing_ns: int
    dropout_brackets: int
    excluded: int


def _check_trajectory(t_ns, p_xyz, q_xyzw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(t_ns)
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise ShapeError(f't_ns must be a 1-D integer (ns) array, got shape {t.shape} '
                         f'dtype {t.dtype}')
    t = t.astype(np.int64)
    n = t.shape[0]
    p = np.asarray(p_xyz, dtype=np.float64)
    if p.shape != (n, 3):
        raise ShapeError(f'p_xyz must have shape ({n}, 3), got {p.shape}')
    bad = ~np.all(np.isfinite(p), axis=1)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise InvalidPositionError(f'p_xyz[{i}] = {p[i]} is not finite')
    q = np.asarray(q_xyzw, dtype=np.float64)
    if q.shape != (n, 4):
        raise ShapeError(f'q_xyzw must have shape ({n}, 4), got {q.shape}')
    q = so3.normalize_xyzw(q)
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise NonMonotonicTimeError(
            f't_ns[{i}] = {int(t[i])} is not after t_ns[{i - 1}] = {int(t[i - 1])}; '
            f'the protocol needs strictly increasing stamps')
    return t, p, q


def decimation_split(t_ns, every: int | None = None, rate_hz: float | None = None,
                     dropout_factor: float = DROPOUT_FACTOR) -> Split:
    """
    Choose the kept and the held-out samples of a recording (steps 1 to 3 of the protocol).

    Parameters
    ----------
    t_ns : array_like of int, shape (N,)
        Strictly increasing stamps.
    every : int, optional
        Keep every ``every``-th sample (>= 2). Exactly one of ``every`` and ``rate_hz``.
    rate_hz : float, optional
        Target rate; ``every`` is derived from the median source spacing, and must come out
        >= 2 (a rate at or above the source's holds nothing out: ``ConfigError``).
    dropout_factor : float
        A bracket longer than this times the nominal decimated spacing is a dropout (> 1).

    Returns
    -------
    Split
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if t.ndim != 1 or t.shape[0] < 2:
        raise NotEnoughDataError(f'need at least 2 stamps to decimate, got shape {t.shape}')
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise NonMonotonicTimeError(f't_ns[{i}] = {int(t[i])} is not after the stamp before')
    if not (isinstance(dropout_factor, (int, float)) and dropout_factor > 1.0):
        raise ConfigError(f'dropout_factor must be a number > 1, got {dropout_factor!r}')
    median_ns = float(np.median(np.diff(t)))
    if (every is None) == (rate_hz is None):
        raise ConfigError(f'give exactly one of every and rate_hz (got every={every!r}, '
                          f'rate_hz={rate_hz!r})')
    if rate_hz is not None:
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError(f'rate_hz must be a positive number, got {rate_hz!r}')
        every = max(1, int(round(NS_PER_S / (rate_hz * median_ns))))
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ConfigError(f'every must be an integer >= 2, got {every!r}')
    every = int(every)
    if every < 2:
        source_hz = NS_PER_S / median_ns
        asked = f' for rate_hz={rate_hz!r}' if rate_hz is not None else ''
        raise ConfigError(f'decimating by 1{asked} keeps every sample of a {source_hz:.4g} Hz '
                          f'recording: nothing is held out to score against')
    kept = np.arange(0, t.shape[0], every)
    if kept.shape[0] < MIN_KEPT_SAMPLES:
        raise NotEnoughDataError(f'decimating {t.shape[0]} samples by {every} keeps '
                                 f'{kept.shape[0]}; need at least {MIN_KEPT_SAMPLES}')
    spacing_ns = int(round(every * median_ns))
    t_kept = t[kept]
    long_bracket = np.diff(t_kept) > dropout_factor * spacing_ns
    is_kept = np.zeros(t.shape[0], dtype=bool)
    is_kept[kept] = True
    inside = (~is_kept) & (t > t_kept[0]) & (t < t_kept[-1])
    candidates = np.flatnonzero(inside)
    bracket = np.searchsorted(t_kept, t[candidates], side='right') - 1
    in_dropout = long_bracket[bracket]
    return Split(
        kept=kept,
        held_out=candidates[~in_dropout],
        every=every,
        spacing_ns=spacing_ns,
        dropout_brackets=int(np.count_nonzero(long_bracket)),
        excluded=int(np.count_nonzero(in_dropout)),
    )


def pose_errors(p_est, q_est, p_true, q_true) -> tuple[np.ndarray, np.ndarray]:
    """
    Per-row translation error (m) and geodesic rotation error (rad); NaN rows stay NaN.

    Parameters
    ----------
    p_est, p_true : array_like, shape (M, 3)
    q_est, q_true : array_like, shape (M, 4)
        Unit quaternions (sign irrelevant).

    Returns
    -------
    tuple of numpy.ndarray, shapes (M,) and (M,)
    """
    p_est = np.asarray(p_est, dtype=np.float64)
    q_est = np.asarray(q_est, dtype=np.float64)
    trans = np.linalg.norm(p_est - np.asarray(p_true, dtype=np.float64), axis=1)
    rot = so3.angle_between(q_est, np.asarray(q_true, dtype=np.float64))
    return trans, rot


def summarize(method: str, t_ns, translation_error_m, rotation_error_rad) -> MethodAccuracy:
    """
    RMS and max of per-stamp errors; rows that are NaN in either count as missing.

    Parameters
    ----------
    method : str
    t_ns : array_like of int, shape (M,)
    translation_error_m, rotation_error_rad : array_like, shape (M,)

    Returns
    -------
    MethodAccuracy
    """
    trans = np.asarray(translation_error_m, dtype=np.float64)
    rot = np.asarray(rotation_error_rad, dtype=np.float64)
    ok = np.isfinite(trans) & np.isfinite(rot)
    n = int(np.count_nonzero(ok))

    def rms(a):
        return float(np.sqrt(np.mean(a[ok] ** 2))) if n else math.nan

    def peak(a):
        return float(np.max(a[ok])) if n else math.nan

    return MethodAccuracy(
        method=method,
        rms_translation_m=rms(trans),
        max_translation_m=peak(trans),
        rms_rotation_rad=rms(rot),
        max_rotation_rad=peak(rot),
        evaluated=n,
        missing=int(trans.shape[0] - n),
        t_ns=np.asarray(t_ns, dtype=np.int64),
        translation_error_m=np.where(ok, trans, np.nan),
        rotation_error_rad=np.where(ok, rot, np.nan),
    )


def scipy_poses(t_kept_ns, p_kept, q_kept, t_eval_ns) -> tuple[np.ndarray, np.ndarray]:
    """
    The scipy baseline: ``CubicSpline`` (not-a-knot) on p and ``RotationSpline`` on q.

    Parameters
    ----------
    t_kept_ns : array_like of int, shape (K,)
        Strictly increasing sample stamps, ``K >= 4``.
    p_kept : array_like, shape (K, 3)
    q_kept : array_like, shape (K, 4)
    t_eval_ns : array_like of int, shape (M,)
        Stamps inside the sample span.

    Returns
    -------
    tuple of numpy.ndarray, shapes (M, 3) and (M, 4)
    """
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, RotationSpline

    t_kept = np.asarray(t_kept_ns, dtype=np.int64)
    t0 = t_kept[0]
    ts = (t_kept - t0).astype(np.float64) / NS_PER_S
    te = (np.asarray(t_eval_ns, dtype=np.int64) - t0).astype(np.float64) / NS_PER_S
    p = CubicSpline(ts, np.asarray(p_kept, dtype=np.float64), axis=0)(te)
    q = RotationSpline(ts, Rotation.from_quat(np.asarray(q_kept, dtype=np.float64)))(te)
    return p, q.as_quat()


def method_poses(method: str, t_kept_ns, p_kept, q_kept, t_eval_ns,
                 **options) -> tuple[np.ndarray, np.ndarray]:
    """
    Poses of one method, built on the kept samples, at the evaluation stamps.

    ``method`` is a ``PoseSpline`` method name (options passed through), or ``'scipy'``.
    """
    if method == SCIPY:
        if options:
            raise ConfigError(f'the scipy baseline takes no options, got {sorted(options)}')
        return scipy_poses(t_kept_ns, p_kept, q_kept, t_eval_ns)
    from pose_interp.core.spline import PoseSpline

    spline = PoseSpline(np.asarray(t_kept_ns, dtype=np.int64), p_kept, q_kept, method=method,
                        **options)
    return spline.evaluate(np.asarray(t_eval_ns, dtype=np.int64))


def _methods_list(methods, include_scipy: bool) -> list[str]:
    if isinstance(methods, str):
        methods = [methods]
    names = [str(m) for m in methods]
    if include_scipy and SCIPY not in names:
        names.append(SCIPY)
    if not names:
        raise ConfigError('no methods to evaluate (methods is empty and include_scipy=False)')
    return names


def _run(t, p_true, q_true, split: Split, p_in, q_in, methods, method_options):
    options = dict(method_options or {})
    unknown = set(options) - set(methods)
    if unknown:
        raise ConfigError(f'method_options for methods not evaluated: {sorted(unknown)}')
    kept, held = split.kept, split.held_out
    results = []
    for name in methods:
        p_est, q_est = method_poses(name, t[kept], p_in, q_in, t[held], **options.get(name, {}))
        trans, rot = pose_errors(p_est, q_est, p_true[held], q_true[held])
        results.append(summarize(name, t[held], trans, rot))
    return results


def decimate_study(t_ns, p_xyz, q_xyzw, every: int | None = None, rate_hz: float | None = None,
                   methods=('linear', 'spline'), include_scipy: bool = True,
                   method_options: dict | None = None,
                   dropout_factor: float = DROPOUT_FACTOR) -> list[MethodAccuracy]:
    """
    The decimate-and-reinterpolate protocol (see the module docstring).

    Parameters
    ----------
    t_ns : array_like of int64, shape (N,)
        Strictly increasing stamps of the recording.
    p_xyz : array_like, shape (N, 3)
    q_xyzw : array_like, shape (N, 4)
    every, rate_hz
        Decimation: exactly one of them (``rate_hz=10.0`` for the issue's gates).
    methods : sequence of str
        ``PoseSpline`` method names, in the order of the results.
    include_scipy : bool
        Append the ``'scipy'`` baseline.
    method_options : dict, optional
        ``{method: {option: value}}`` passed to ``PoseSpline`` for that method.
    dropout_factor : float

    Returns
    -------
    list of MethodAccuracy
        One per method, in order, the scipy baseline last.
    """
    t, p, q = _check_trajectory(t_ns, p_xyz, q_xyzw)
    split = decimation_split(t, every=every, rate_hz=rate_hz, dropout_factor=dropout_factor)
    return _run(t, p, q, split, p[split.kept], q[split.kept],
                _methods_list(methods, include_scipy), method_options)


def add_pose_noise(p_xyz, q_xyzw, sigma_p_m: float, sigma_r_rad: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """
    Gaussian position noise per axis, and a right-multiplied Gaussian rotation vector.

    Parameters
    ----------
    p_xyz : array_like, shape (N, 3)
    q_xyzw : array_like, shape (N, 4)
    sigma_p_m : float
        Standard deviation per axis (m).
    sigma_r_rad : float
        Standard deviation per axis of the body-frame rotation vector (rad).
    rng : numpy.random.Generator

    Returns
    -------
    tuple of numpy.ndarray
        ``p + n_p`` and ``q * exp(n_r)``.
    """
    p = np.asarray(p_xyz, dtype=np.float64)
    q = np.asarray(q_xyzw, dtype=np.float64)
    noise_p = rng.normal(0.0, sigma_p_m, p.shape)
    noise_r = rng.normal(0.0, sigma_r_rad, (q.shape[0], 3))
    return p + noise_p, so3.compose(q, so3.exp(noise_r))


def noisy_study(t_ns, p_xyz, q_xyzw, rate_hz: float = NOISY_RATE_HZ,
                sigma_p_m: float = NOISY_SIGMA_P_M, sigma_r_rad: float = NOISY_SIGMA_R_RAD,
                seed: int = 0, methods=('linear', 'smoothing'), include_scipy: bool = True,
                method_options: dict | None = None,
                dropout_factor: float = DROPOUT_FACTOR) -> list[MethodAccuracy]:
    """
    The noisy protocol: decimate, add noise to the kept samples, score against clean truth.

    Parameters are those of ``decimate_study`` plus the noise levels and the seed of
    ``numpy.random.default_rng``. The same seed gives the same noisy samples to every method.

    Returns
    -------
    list of MethodAccuracy
    """
    for name, value in (('sigma_p_m', sigma_p_m), ('sigma_r_rad', sigma_r_rad)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ConfigError(f'{name} must be a finite number >= 0, got {value!r}')
    t, p, q = _check_trajectory(t_ns, p_xyz, q_xyzw)
    split = decimation_split(t, rate_hz=rate_hz, dropout_factor=dropout_factor)
    p_noisy, q_noisy = add_pose_noise(p[split.kept], q[split.kept], sigma_p_m, sigma_r_rad,
                                      np.random.default_rng(seed))
    return _run(t, p, q, split, p_noisy, q_noisy, _methods_list(methods, include_scipy),
                method_options)


def sample_hit_error(t_ns, p_xyz, q_xyzw, method: str = 'spline',
                     **options) -> tuple[float, float]:
    """
    Largest translation (m) and rotation (rad) error of a method at its own samples.

    An interpolating method gives ~0; an approximating one (``cumulative``, ``smoothing``)
    does not, by design.
    """
    t, p, q = _check_trajectory(t_ns, p_xyz, q_xyzw)
    p_est, q_est = method_poses(method, t, p, q, t, **options)
    trans, rot = pose_errors(p_est, q_est, p, q)
    return float(np.max(trans)), float(np.max(rot))


def by_method(results: list[MethodAccuracy]) -> dict[str, MethodAccuracy]:
    """Results keyed by method name."""
    return {r.method: r for r in results}


@dataclass(frozen=True, eq=False)
class TrajectoryAccuracy:
    """
    Absolute trajectory error of an estimate after a rigid alignment to the truth.

    Attributes
    ----------
    rms_translation_m, max_translation_m : float
        Of ``|R p_est + t - p_true|`` after the best rigid (rotation + translation, no scale)
        alignment of the positions (Kabsch).
    matched : int
        Estimate stamps at which the truth had a pose (inside its span, not in its gaps).
    rotation_xyzw : numpy.ndarray, shape (4,)
    translation_m : numpy.ndarray, shape (3,)
        The alignment, mapping estimate positions onto the truth's frame.
    """

    rms_translation_m: float
    max_translation_m: float
    matched: int
    rotation_xyzw: np.ndarray
    translation_m: np.ndarray


def rigid_alignment(p_from, p_to) -> tuple[np.ndarray, np.ndarray]:
    """
    Rotation and translation minimising ``sum |R p_from + t - p_to|^2`` (Kabsch, no scale).

    Parameters
    ----------
    p_from, p_to : array_like, shape (N, 3)
        Matched points, ``N >= 3`` and not collinear.

    Returns
    -------
    tuple of numpy.ndarray
        ``q_xyzw`` (4,) of ``R``, and ``t`` (3,).
    """
    a = np.asarray(p_from, dtype=np.float64)
    b = np.asarray(p_to, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ShapeError(f'p_from and p_to must both be (N, 3), got {a.shape} and {b.shape}')
    if a.shape[0] < 3:
        raise NotEnoughDataError(f'rigid alignment needs at least 3 points, got {a.shape[0]}')
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((b - cb).T @ (a - ca))
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    r = u @ np.diag([1.0, 1.0, d]) @ vt
    return so3.xyzw_from_matrix(r), cb - r @ ca


def trajectory_error(t_est_ns, p_est, t_true_ns, p_true, q_true,
                     truth_method: str = 'spline') -> TrajectoryAccuracy:
    """
    Absolute trajectory error of estimated positions against a (denser) ground truth.

    The truth is interpolated at the estimate's stamps with ``PoseSpline(method=truth_method)``
    (stamps where it has no pose are left out), the estimate is rigidly aligned to it, and the
    remaining position error is measured.
    """
    from pose_interp.core.spline import PoseSpline

    t_est = np.asarray(t_est_ns, dtype=np.int64)
    p_est = np.asarray(p_est, dtype=np.float64)
    truth = PoseSpline(np.asarray(t_true_ns, dtype=np.int64), p_true, q_true,
                       method=truth_method)
    p_ref, _ = truth.evaluate(t_est)
    ok = np.all(np.isfinite(p_ref), axis=1)
    q_align, t_align = rigid_alignment(p_est[ok], p_ref[ok])
    err = np.linalg.norm(so3.rotate(q_align, p_est[ok]) + t_align - p_ref[ok], axis=1)
    return TrajectoryAccuracy(
        rms_translation_m=float(np.sqrt(np.mean(err ** 2))),
        max_translation_m=float(np.max(err)),
        matched=int(np.count_nonzero(ok)),
        rotation_xyzw=q_align,
        translation_m=t_align,
    )
