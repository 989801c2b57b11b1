"""
Samples before they reach a ``PoseSpline``: shapes, validation, sorting, de-duplication, spacing.

The one home of these rules: ``PoseSpline`` (the store the node uses) validates each appended
sample with ``check_pose``, the file and bag readers (``pose_interp.io``) sort and de-duplicate
through ``clean_samples``/``order_samples``, and both estimate thresholds from the median spacing
with ``spacing_threshold_ns``.

Recordings are not always clean: bag replay can reorder, EuRoC estimates repeat stamps, a file
may hold a NaN row. ``clean_samples`` makes the arrays acceptable to ``PoseSpline`` and reports
what it changed, so callers (the node, the offline tool) can log it instead of guessing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import operator
from operator import itemgetter

import numpy as np

from pose_interp.core import so3
from pose_interp.core.errors import (
    ConfigError,
    InvalidPositionError,
    InvalidQuaternionError,
    NonMonotonicTimeError,
    OutOfRangeError,
    ShapeError,
)

#: Nanoseconds per second: stamps are int nanoseconds at every boundary.
NS_PER_S = 1_000_000_000
#: The int64 nanosecond range every stamp lives in.
INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1
#: The widest difference of two stamps the numerics take (2**62 ns, about 146 years): the
#: samples of one spline, and how far it extrapolates, stay within it, so that every stamp
#: difference it computes fits int64 with room for one more such span (a stamp sum never wraps).
MAX_SPAN_NS = 2**62

#: What ``clean_samples`` does with repeated stamps: keep the first occurrence, or raise.
DUPLICATE_POLICIES = ('keep-first', 'error')

#: How a run holding a single sample (isolated by gaps on both sides) behaves in a
#: ``PoseSpline``: ``'exact'`` gives its pose at exactly its own stamp (status OK) and nothing
#: around it; ``'drop'`` ignores it (its stamp is IN_GAP, or extrapolated at the ends).
SINGLE_SAMPLE_RUN_POLICIES = ('exact', 'drop')
SINGLE_SAMPLE_RUN_DEFAULT = 'exact'


@dataclass(frozen=True)
class CleanReport:
    """
    What ``clean_samples`` did. Indices refer to rows of the input arrays.

    Attributes
    ----------
    n_in, n_out : int
        Rows received and rows returned.
    was_sorted : bool
        Whether the input stamps were already non-decreasing.
    duplicate_indices : tuple of int
        Rows dropped because an earlier row (in input order) had the same stamp.
    conflicting_duplicate_indices : tuple of int
        The subset of those whose pose differed from the kept row's.
    invalid_indices : tuple of int
        Rows dropped for a non-finite position or an invalid quaternion.
    """

    n_in: int
    n_out: int
    was_sorted: bool
    duplicate_indices: tuple = field(default_factory=tuple)
    conflicting_duplicate_indices: tuple = field(default_factory=tuple)
    invalid_indices: tuple = field(default_factory=tuple)

    @property
    def changed(self) -> bool:
        """Whether the output differs from the input in order or rows."""
        return not self.was_sorted or self.n_out != self.n_in

    def summary(self) -> str:
        """One line for a log."""
        return (f'{self.n_in} samples in, {self.n_out} out; sorted={self.was_sorted}, '
                f'{len(self.duplicate_indices)} duplicate stamps dropped '
                f'({len(self.conflicting_duplicate_indices)} with a different pose), '
                f'{len(self.invalid_indices)} invalid rows dropped')


@dataclass(frozen=True)
class CleanSamples:
    """Cleaned arrays (``t_ns`` int64 strictly increasing, ``p_xyz``, ``q_xyzw``) and a report."""

    t_ns: np.ndarray
    p_xyz: np.ndarray
    q_xyzw: np.ndarray
    report: CleanReport

    def __iter__(self):
        return iter((self.t_ns, self.p_xyz, self.q_xyzw, self.report))


# Room a buffer allocates beyond its rows when it moves them (a fraction of the rows): a source
# holds at most 1 + this times the bytes of its samples (issue 9; doubling held up to 2x, a
# quarter 1.25x). Each row is copied about 1 / this (16) times over its life: 1 KB a sample.
BUFFER_SLACK = 0.0625


class SampleBuffer:
    """
    Growable columns of rows with a moving start: amortised O(1) append, O(1) prefix drop.

    The one buffer type of the core: ``PoseSpline`` keeps its samples in one, and the
    cumulative-form methods' ``SampleStore`` is one with a column of rotation increments.

    Parameters
    ----------
    columns : dict
        ``name -> (row shape, dtype)``, e.g. ``{'t': ((), np.int64), 'p': ((3,), np.float64)}``.
    capacity : int
        Rows allocated at first (at least ``min_capacity``).
    min_capacity : int
        Smallest allocation.

    Notes
    -----
    Rows ``lo .. hi - 1`` of ``arrays[name]`` hold the data; indices are absolute until the rows
    move to the front, which only ``reserve`` (and so ``extend``) or ``compact`` do, and they
    return how far the rows moved so that callers holding indices can shift them.
    """

    def __init__(self, columns: dict, capacity: int = 0, min_capacity: int = 16) -> None:
        self._columns = dict(columns)
        self._fills: dict = {}  # name -> fill of the columns added by add_column
        self._min_capacity = int(min_capacity)
        cap = max(self._min_capacity, int(capacity))
        self.arrays = {name: np.zeros((cap, *shape), dtype=dtype)
                       for name, (shape, dtype) in self._columns.items()}
        # kept as a field: reserve() asks it on every append, the node's per-sample path
        self._cap = cap
        self.lo = 0
        self.hi = 0

    def __len__(self) -> int:
        return self.hi - self.lo

    @property
    def capacity(self) -> int:
        return self._cap

    def view(self, name: str) -> np.ndarray:
        """The held rows of one column (a view)."""
        return self.arrays[name][self.lo:self.hi]

    def add_column(self, name: str, shape: tuple, dtype, fill) -> None:
        """
        A new column, its held rows set to ``fill`` (the rows appended later must be given it).

        For data that only some sources have (a covariance): a buffer pays for such a column
        only from the first row that has it.
        """
        if name in self._columns:
            return
        self._columns[name] = (tuple(shape), dtype)
        self._fills[name] = fill
        self.arrays[name] = np.full((self._cap, *shape), fill, dtype=dtype)

    def _move(self, capacity: int) -> int:
        n = len(self)
        for name, (shape, dtype) in self._columns.items():
            # an added column's rows past the held ones are written before they are read (and
            # filling them cost a 200 Hz source with covariances half its appends' time)
            new = (np.zeros((capacity, *shape), dtype=dtype) if name not in self._fills
                   else np.empty((capacity, *shape), dtype=dtype))
            new[:n] = self.arrays[name][self.lo:self.hi]
            self.arrays[name] = new
        self._cap = capacity
        shift = self.lo
        self.lo, self.hi = 0, n
        return shift

    def reserve(self, count: int) -> int:
        """
        Room for ``count`` more rows; returns how far the rows moved (or 0).

        A move allocates the rows needed plus :data:`BUFFER_SLACK` of them: a window that
        slides (append at the end, drop at the front) then holds at most that much more than
        its rows, and each row is copied about ``1 / BUFFER_SLACK`` times (amortised O(1)).
        """
        if self.hi + count <= self._cap:
            return 0
        needed = len(self) + count
        return self._move(max(self._min_capacity, needed + int(needed * BUFFER_SLACK)))

    def compact(self) -> int:
        """Move the rows to the front, keeping the capacity; returns how far they moved."""
        return self._move(self.capacity) if self.lo else 0

    def extend(self, **rows) -> int:
        """Append rows (one array per column, same length); returns ``reserve``'s shift."""
        count = len(next(iter(rows.values())))
        shift = self.reserve(count)
        for name, values in rows.items():
            self.arrays[name][self.hi:self.hi + count] = values
        self.hi += count
        return shift

    def append(self, **row) -> int:
        """Append one row (one value per column); returns ``reserve``'s shift."""
        shift = self.reserve(1)
        h = self.hi
        for name, value in row.items():
            self.arrays[name][h] = value
        self.hi = h + 1
        return shift

    def drop_front(self, count: int) -> None:
        """Forget the first ``count`` rows (clamped to the rows held)."""
        self.lo += min(max(int(count), 0), len(self))


def check_shapes(t_ns, p_xyz, q_xyzw):
    """
    Arrays as ``int64 (N,)``, ``float64 (N, 3)``, ``float64 (N, 4)``; ``ShapeError`` otherwise.

    Float stamps are refused (time is integer nanoseconds at every boundary); integral floats
    would silently lose precision at epoch times.
    """
    t = np.asarray(t_ns)
    if t.ndim != 1:
        raise ShapeError(f't_ns must have shape (N,), got {t.shape}')
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise ShapeError(f't_ns must be integer nanoseconds, got dtype {t.dtype}')
    t = t.astype(np.int64)
    p = np.asarray(p_xyz, dtype=np.float64)
    q = np.asarray(q_xyzw, dtype=np.float64)
    n = t.shape[0]
    if n == 0:
        p = p.reshape(0, 3) if p.size == 0 else p
        q = q.reshape(0, 4) if q.size == 0 else q
    if p.shape != (n, 3):
        raise ShapeError(f'p_xyz must have shape ({n}, 3) to match t_ns, got {p.shape}')
    if q.shape != (n, 4):
        raise ShapeError(f'q_xyzw must have shape ({n}, 4) to match t_ns, got {q.shape}')
    return t, p, q


def stamp_distance_ns(a_ns, b_ns) -> np.ndarray:
    """
    ``|b - a|`` of int64 stamps, exact, as uint64: no int64 wrap even from -2**63 to 2**63 - 1.

    ``b - a`` in int64 wraps once the stamps are more than 2**63 ns apart (a stamp near -8e18
    against an epoch one): the wrapped value would look small and invent a pose.
    """
    a = np.asarray(a_ns, dtype=np.int64)
    b = np.asarray(b_ns, dtype=np.int64)
    # Two's complement: the uint64 difference of the larger and the smaller is the true one.
    hi = np.maximum(a, b).astype(np.uint64)
    lo = np.minimum(a, b).astype(np.uint64)
    return hi - lo


def check_span_ns(start_ns: int, end_ns: int, what: str) -> None:
    """
    Refuse stamps ``start_ns`` .. ``end_ns`` farther apart than ``MAX_SPAN_NS``.

    Raises
    ------
    OutOfRangeError
        Naming both stamps and ``what`` they are.
    """
    if int(end_ns) - int(start_ns) > MAX_SPAN_NS:
        raise OutOfRangeError(
            f'{what}: stamps {int(start_ns)} and {int(end_ns)} ns are more than {MAX_SPAN_NS} ns '
            f'({MAX_SPAN_NS / NS_PER_S:.4g} s) apart; their differences would not fit int64 '
            f'nanoseconds')


def sorted_unique_index(t_ns) -> np.ndarray:
    """
    Row indices that sort ``t_ns`` (stable) keeping the first row, in input order, per stamp.

    The one sorting and de-duplication rule: ``clean_samples`` and the file and bag readers'
    ``order='sort'`` both keep the earliest row of a repeated stamp.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    idx = np.argsort(t, kind='stable')
    t_sorted = t[idx]
    keep = np.ones(t_sorted.shape[0], dtype=bool)
    keep[1:] = t_sorted[1:] != t_sorted[:-1]
    return idx[keep]


def median_spacing_ns(t_ns) -> float | None:
    """Median step of increasing stamps (ns, float), or None with fewer than two."""
    t = np.asarray(t_ns, dtype=np.int64)
    if t.shape[0] < 2:
        return None
    return float(np.median(np.diff(t)))


def spacing_threshold_ns(t_ns, factor: float) -> int | None:
    """
    ``factor`` times the median step of ``t_ns``, rounded to int ns; None with fewer than two.

    The defaults of ``PoseSpline``'s gap and bridge thresholds are such multiples.
    """
    med = median_spacing_ns(t_ns)
    return None if med is None else int(round(factor * med))


def check_pose(p_xyz, q_xyzw, where: str) -> tuple[tuple, tuple]:
    """
    Validate one sample in plain Python: finite position, quaternion within tolerance of unit.

    Parameters
    ----------
    p_xyz : 3 numbers
    q_xyzw : 4 numbers
    where : str
        Names the sample in error messages (``'p_xyz[12]'`` style prefixes use it).

    Returns
    -------
    p, q : tuple of float
        The position, and the quaternion normalised (signs kept).

    Raises
    ------
    ShapeError, InvalidPositionError, InvalidQuaternionError
        Naming ``where`` and the value (and the norm, with ``so3.QUAT_NORM_TOLERANCE``).
    """
    try:
        # A numpy row becomes Python floats in one call (iterating it makes numpy scalars: 4 us
        # a sample where this costs 1)
        if type(p_xyz) is np.ndarray:
            p_xyz = p_xyz.tolist()
        if type(q_xyzw) is np.ndarray:
            q_xyzw = q_xyzw.tolist()
        px, py, pz = p_xyz
        qx, qy, qz, qw = q_xyzw
        px, py, pz = float(px), float(py), float(pz)
        qx, qy, qz, qw = float(qx), float(qy), float(qz), float(qw)
    except (TypeError, ValueError) as err:
        raise ShapeError(f'{where}: a sample needs p (3,) and q (4,), got {p_xyz!r}, '
                         f'{q_xyzw!r}') from err
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        raise InvalidPositionError(f'p_xyz{where} = {[px, py, pz]} is not finite')
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not math.isfinite(norm) or abs(norm - 1.0) > so3.QUAT_NORM_TOLERANCE:
        raise InvalidQuaternionError(
            f'q_xyzw{where} = {[qx, qy, qz, qw]} is not a unit quaternion (norm {norm:.6g}, '
            f'tolerance {so3.QUAT_NORM_TOLERANCE})')
    return (px, py, pz), (qx / norm, qy / norm, qz / norm, qw / norm)


#: Reasons ``check_covariance`` gives for a covariance it does not keep (the store counts them).
COVARIANCE_UNKNOWN = 'covariance_unknown'
COVARIANCE_INVALID = 'covariance_invalid'
COVARIANCE_REASONS = (COVARIANCE_UNKNOWN, COVARIANCE_INVALID)
#: A covariance is symmetric when ``|C - C^T| <= this * max|C|`` elementwise (messages built by
#: other software carry rounding; larger asymmetry is a bug at the sender).
COVARIANCE_SYMMETRY_RTOL = 1e-6
#: A covariance is positive semi-definite when its trace is positive and its smallest eigenvalue
#: greater than ``-this`` times its trace (rounding of a singular PSD matrix): when
#: ``C + this * trace(C) * I`` has a Cholesky factor.
COVARIANCE_PSD_RTOL = 1e-9


# Row-major entries of a 6x6: above the diagonal, their mirrors below, the diagonal, and the
# off-diagonal ones (itemgetters: the per-sample check stays in C loops).
_UPPER_INDEX = tuple(6 * i + j for i in range(6) for j in range(i + 1, 6))
_LOWER_INDEX = tuple(6 * j + i for i in range(6) for j in range(i + 1, 6))
_UPPER = itemgetter(*_UPPER_INDEX)
_LOWER = itemgetter(*_LOWER_INDEX)
_DIAGONAL = itemgetter(*(7 * i for i in range(6)))
_OFF_DIAGONAL = itemgetter(*(k for k in range(36) if k % 7))


def covariance_problem(cov) -> tuple[str | None, str]:
    """
    Why a covariance is not usable: ``(reason, detail)``, or ``(None, '')`` when it is.

    ``cov``: 36 numbers, row-major (a tuple, a list or an array of any shape holding 36). The
    rules of ``check_covariance`` (which see), with a detail for messages. Plain Python but for
    the eigenvalues of a matrix that is not diagonal: the node judges every sample's covariance.
    """
    c = cov.ravel().tolist() if isinstance(cov, np.ndarray) else cov
    if c[0] == -1.0:
        # ROS's "ignore": the other entries mean nothing then, NaN included
        return COVARIANCE_UNKNOWN, 'first element -1 (ROS: ignore this covariance)'
    if not math.isfinite(sum(c)) and not all(map(math.isfinite, c)):
        return COVARIANCE_INVALID, 'NaN or inf entries'
    if not any(c):
        return COVARIANCE_UNKNOWN, 'all zeros (ROS: unknown covariance)'
    upper, lower = _UPPER(c), _LOWER(c)
    if upper != lower:
        scale = max(map(abs, c))
        asym = max(map(abs, map(operator.sub, upper, lower)))
        if asym > COVARIANCE_SYMMETRY_RTOL * scale:
            return COVARIANCE_INVALID, f'not symmetric (max |C - C^T| = {asym:.3g})'
    d = _DIAGONAL(c)
    trace = sum(d)
    if any(_OFF_DIAGONAL(c)):
        psd = trace > 0.0 and _has_cholesky(c, COVARIANCE_PSD_RTOL * trace)
    else:
        # diagonal (the common case): its eigenvalues are its diagonal
        psd = trace > 0.0 and min(d) > -COVARIANCE_PSD_RTOL * trace
    if not psd:
        m = np.array(c, dtype=np.float64).reshape(6, 6)
        low = float(np.linalg.eigvalsh(0.5 * (m + m.T))[0])
        return COVARIANCE_INVALID, f'not positive semi-definite (smallest eigenvalue {low:.3g})'
    return None, ''


def _has_cholesky(c, shift: float) -> bool:
    """
    Whether ``C + shift I`` (36 numbers, symmetric) has a Cholesky factor: is positive definite.

    Plain Python, about half the cost of numpy's eigenvalues for one 6x6 (the node's path).
    """
    lower = [0.0] * 36
    for j in range(6):
        rj = 6 * j
        s = c[rj + j] + shift
        for k in range(j):
            v = lower[rj + k]
            s -= v * v
        if not s > 0.0:
            return False
        ljj = math.sqrt(s)
        lower[rj + j] = ljj
        for i in range(j + 1, 6):
            ri = 6 * i
            s = 0.5 * (c[ri + j] + c[rj + i])
            for k in range(j):
                s -= lower[ri + k] * lower[rj + k]
            lower[ri + j] = s / ljj
    return True


def symmetric_flat(c) -> tuple:
    """36 numbers (row-major) made exactly symmetric, ``(C + C^T) / 2``, as a tuple of floats."""
    upper, lower = _UPPER(c), _LOWER(c)
    if upper == lower:
        return c if type(c) is tuple else tuple(map(float, c))
    out = list(map(float, c))
    for a, b in zip(_UPPER_INDEX, _LOWER_INDEX):
        out[a] = out[b] = 0.5 * (out[a] + out[b])
    return tuple(out)


def check_covariance(cov, index=None) -> tuple[np.ndarray | None, str | None]:
    """
    Judge one pose covariance: the symmetrised 6x6, or None and why it cannot be used.

    Parameters
    ----------
    cov : 36 numbers (row-major: a tuple, a list, an array) or shape (6, 6), or None
        ROS order ``[x, y, z, rot_x, rot_y, rot_z]`` (``pose_interp.core.covariance``).
    index : int or str, optional
        Names the sample in the ``ShapeError`` of a wrong shape.

    Returns
    -------
    cov : numpy.ndarray, shape (6, 6), or None
        ``(C + C^T) / 2`` when usable; None for no covariance (``cov`` None) or an unusable one.
    reason : str or None
        None when usable or not given; ``'covariance_unknown'`` for all zeros or a first
        element of -1 (ROS's "unknown" and "ignore"); ``'covariance_invalid'`` for NaN or inf
        entries, asymmetry beyond ``COVARIANCE_SYMMETRY_RTOL`` of the largest entry, or not
        positive semi-definite (a trace that is not positive, or an eigenvalue below
        ``-COVARIANCE_PSD_RTOL`` times the trace).
        The sample's pose is not at fault: keep it without a covariance.

    Raises
    ------
    ShapeError
        If ``cov`` is neither 36 numbers nor 6x6.
    """
    if cov is None:
        return None, None
    if type(cov) is tuple and len(cov) == 36:
        flat = cov  # a message's 36 doubles: no array until it is kept
    else:
        try:
            arr = np.asarray(cov, dtype=np.float64)
        except (TypeError, ValueError) as err:
            where = '' if index is None else f'[{index}]'
            raise ShapeError(f'covariance{where} must be 36 numbers or 6x6, got '
                             f'{cov!r}') from err
        if arr.size != 36 or arr.shape not in ((6, 6), (36,)):
            where = '' if index is None else f'[{index}]'
            raise ShapeError(f'covariance{where} must be 36 numbers or 6x6, got shape '
                             f'{arr.shape}')
        flat = arr.ravel().tolist()
    try:
        reason, _ = covariance_problem(flat)
    except TypeError as err:
        where = '' if index is None else f'[{index}]'
        raise ShapeError(f'covariance{where} must be 36 numbers, got {cov!r}') from err
    if reason is not None:
        return None, reason
    m = np.array(flat, dtype=np.float64).reshape(6, 6)
    return 0.5 * (m + m.T), None


def invalid_rows(p_xyz: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """Mask of rows with a non-finite position or a quaternion ``normalize_xyzw`` refuses."""
    bad_p = ~np.all(np.isfinite(p_xyz), axis=1)
    norm = np.linalg.norm(q_xyzw, axis=1)
    bad_q = ~np.isfinite(norm) | (np.abs(norm - 1.0) > so3.QUAT_NORM_TOLERANCE)
    return bad_p | bad_q


def clean_samples(t_ns, p_xyz, q_xyzw, *, duplicates: str = 'keep-first',
                  drop_invalid: bool = False) -> CleanSamples:
    """
    Sort samples by stamp (stable), drop repeated stamps, optionally drop invalid rows.

    Parameters
    ----------
    t_ns : array_like of int, shape (N,)
        Stamps in integer nanoseconds, any order.
    p_xyz : array_like, shape (N, 3)
    q_xyzw : array_like, shape (N, 4)
    duplicates : {'keep-first', 'error'}
        ``'keep-first'`` keeps the earliest row in input order for each stamp;
        ``'error'`` raises ``NonMonotonicTimeError`` naming the rows and the stamp.
    drop_invalid : bool
        Drop rows with NaN/inf positions or invalid quaternions (reported); when false such a
        row raises ``InvalidPositionError`` / ``InvalidQuaternionError`` naming it.

    Returns
    -------
    CleanSamples
        ``t_ns`` strictly increasing int64, ``p_xyz`` float64, ``q_xyzw`` normalised float64
        (signs as given), and the ``CleanReport``. Unpacks as ``t, p, q, report``.
    """
    if duplicates not in DUPLICATE_POLICIES:
        raise ConfigError(f'duplicates must be one of {DUPLICATE_POLICIES}, got {duplicates!r}')
    t, p, q = check_shapes(t_ns, p_xyz, q_xyzw)
    n_in = t.shape[0]
    index = np.arange(n_in)

    invalid = ()
    bad = invalid_rows(p, q)
    if np.any(bad):
        if not drop_invalid:
            i = int(np.flatnonzero(bad)[0])
            if not np.all(np.isfinite(p[i])):
                raise InvalidPositionError(f'p_xyz[{i}] = {p[i].tolist()} is not finite')
            raise InvalidQuaternionError(
                f'q_xyzw[{i}] = {q[i].tolist()} is not a unit quaternion '
                f'(norm {np.linalg.norm(q[i]):.6g})')
        invalid = tuple(int(i) for i in index[bad])
        keep = ~bad
        t, p, q, index = t[keep], p[keep], q[keep], index[keep]

    was_sorted = bool(np.all(np.diff(t) >= 0))
    if not was_sorted:
        order = np.argsort(t, kind='stable')
        t, p, q, index = t[order], p[order], q[order], index[order]

    dup_idx = ()
    conflict_idx = ()
    same = np.flatnonzero(np.diff(t) == 0) + 1 if t.shape[0] > 1 else np.zeros(0, dtype=int)
    if same.size:
        if duplicates == 'error':
            j = int(same[0])
            raise NonMonotonicTimeError(
                f'duplicate stamp t_ns = {int(t[j])} at rows {int(index[j - 1])} and '
                f'{int(index[j])}')
        # After a stable sort the first row of each equal-stamp group is the earliest in input.
        first = np.ones(t.shape[0], dtype=bool)
        first[same] = False
        group_start = np.maximum.accumulate(np.where(first, np.arange(t.shape[0]), 0))
        differs = np.any(p[same] != p[group_start[same]], axis=1) | np.any(
            q[same] != q[group_start[same]], axis=1)
        dup_idx = tuple(sorted(int(i) for i in index[same]))
        conflict_idx = tuple(sorted(int(i) for i in index[same][differs]))
        t, p, q = t[first], p[first], q[first]

    q = so3.normalize_xyzw(q) if q.shape[0] else q
    report = CleanReport(n_in=n_in, n_out=int(t.shape[0]), was_sorted=was_sorted,
                         duplicate_indices=dup_idx, conflicting_duplicate_indices=conflict_idx,
                         invalid_indices=invalid)
    return CleanSamples(t, p, q, report)
