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

    def _move(self, capacity: int) -> int:
        n = len(self)
        for name, (shape, dtype) in self._columns.items():
            new = np.zeros((capacity, *shape), dtype=dtype)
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
