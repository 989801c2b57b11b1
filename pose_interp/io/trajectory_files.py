"""
Trajectory files: TUM text, EuRoC CSV and KITTI poses in, TUM text out.

Every reader returns a :class:`Trajectory` with int64 nanosecond stamps parsed exactly from the
decimal text, positions ``(N, 3)`` and xyzw quaternions ``(N, 4)`` as stored (not renormalised:
the spline normalises, and a round trip stays exact).

Rows that cannot be a pose (a token that is not a number, NaN or inf, a quaternion whose norm is
zero or further than ``so3.QUAT_NORM_TOLERANCE`` from one, a rotation matrix that is not one, the
wrong number of columns) refuse the file with an :class:`InputFileError` naming the file and line,
unless ``skip_invalid=True``: then they are dropped and counted in ``Trajectory.skipped_invalid``.

Stamp order (``order=``): ``'sort'`` (the default) sorts the rows stably by stamp and drops
repeated stamps, keeping the first row in the file, and warns with a :class:`StampOrderWarning`
saying how many rows moved or went; ``'strict'`` refuses a file whose stamps are not strictly
increasing, naming the first line at fault; ``'keep'`` returns the rows in file order, unchanged.
Real recordings have repeated stamps with different poses (EuRoC V1_02 estimate: 4, TUM fr2_desk:
1); no rule can tell which one is right, and the first keeps the file's own order.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import tempfile
import warnings

import numpy as np

from pose_interp.core import so3
from pose_interp.core.errors import ConfigError, ShapeError
from pose_interp.core.samples import NS_PER_S, invalid_rows, sorted_unique_index
from pose_interp.io import staging
from pose_interp.io.errors import InputFileError, OutputExistsError, StampOrderWarning
from pose_interp.io.stamps import (
    fast_ns_from_tokens,
    ns_from_seconds_text,
)

FORMATS = ('tum', 'euroc', 'kitti')
ORDERS = ('sort', 'strict', 'keep')
TUM_COLUMNS = 8
EUROC_MIN_COLUMNS = 8
KITTI_COLUMNS = 12
# |det R - 1| above this: the 3x3 block of a KITTI row is not a rotation (scipy would still
# project it onto SO(3) without a word).
ROTATION_DET_TOLERANCE = 1e-2
TUM_HEADER = '# timestamp tx ty tz qx qy qz qw'


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """
    Poses read from one file.

    Attributes
    ----------
    t_ns : numpy.ndarray, int64, shape (N,)
        Stamps in nanoseconds.
    p_xyz : numpy.ndarray, float64, shape (N, 3)
        Positions, metres.
    q_xyzw : numpy.ndarray, float64, shape (N, 4)
        Orientations as stored in the file (KITTI: from the rotation matrices, unit).
    path : pathlib.Path or None
        The file read, or None for a trajectory built in memory.
    fmt : str
        ``'tum'``, ``'euroc'``, ``'kitti'`` or a bag topic's message type.
    skipped_invalid : int
        Rows dropped by ``skip_invalid=True``.
    dropped_duplicates : int
        Rows dropped because their stamp repeated an earlier row's (``order='sort'``).
    resorted : bool
        The rows were not in stamp order in the file and were sorted.
    topic, frame_id, child_frame_id : str
        For poses from a bag: the topic and the frames of its messages (empty for files).
    static : bool
        A static transform (from ``/tf_static``): one sample that holds at every time.
    covariance : numpy.ndarray, float64, shape (N, 6, 6), or None
        Each pose's covariance in ROS order (x, y, z, rotation about the parent frame's x, y,
        z), NaN where a message had none usable; None when the input type carries none.
    covariance_dropped : dict
        Reason name (``'covariance_unknown'``, ``'covariance_invalid'``) -> messages whose
        covariance was left out for it (their poses are kept).
    """

    t_ns: np.ndarray
    p_xyz: np.ndarray
    q_xyzw: np.ndarray
    path: Path | None = None
    fmt: str = ''
    skipped_invalid: int = 0
    dropped_duplicates: int = 0
    resorted: bool = False
    topic: str = ''
    frame_id: str = ''
    child_frame_id: str = ''
    static: bool = False
    covariance: np.ndarray | None = None
    covariance_dropped: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


def _read_lines(path: Path) -> list[str]:
    try:
        with open(path, encoding='utf-8') as handle:
            return handle.read().splitlines()
    except FileNotFoundError as err:
        raise InputFileError(f'{path}: no such file') from err
    except IsADirectoryError as err:
        raise InputFileError(f'{path}: is a directory, not a trajectory file') from err
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(f'{path}: cannot read as text: {err}') from err


def _data_rows(lines: list[str], sep: str | None,
               start: int = 1) -> tuple[list[int], list[list[str]]]:
    """
    Line numbers and tokens of the lines that are neither blank nor comments.

    ``start`` is the line number of ``lines[0]`` (1 for a whole file).
    """
    numbers: list[int] = []
    rows: list[list[str]] = []
    for number, line in enumerate(lines, start=start):
        stripped = line.strip()
        if not stripped or stripped.startswith('#'):
            continue
        numbers.append(number)
        if sep is None:
            rows.append(stripped.split())
        else:
            rows.append([tok.strip() for tok in stripped.split(sep)])
    return numbers, rows


class RowChecker:
    """
    Collects rows that cannot be a pose: refuses at the first, or counts them.

    ``source`` names the input in messages (``'{source}:{line}: ...'``): the file, or a bag's
    topic.
    """

    def __init__(self, source: str, skip_invalid: bool) -> None:
        self.source = source
        self.skip_invalid = skip_invalid
        self.skipped = 0

    def bad(self, line: int, reason: str) -> None:
        if not self.skip_invalid:
            raise InputFileError(
                f'{self.source}:{line}: {reason} (pass skip_invalid / --skip-invalid to drop '
                f'such rows)')
        self.skipped += 1


def _parse_table(numbers: list[int], rows: list[list[str]], columns: int, exact: bool,
                 checker: RowChecker, stamp_col: int | None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Rows with the right column count, as floats.

    ``exact``: the column count must equal ``columns`` (else at least). Returns the line numbers,
    the float values, and ``(stamp tokens, good mask)``: the text of column ``stamp_col`` (kept
    as text for the exact stamp parsers; empty when None) and which rows parsed.
    """
    keep_numbers: list[int] = []
    keep_rows: list[list[str]] = []
    for number, row in zip(numbers, rows):
        n = len(row)
        if n != columns if exact else n < columns:
            want = f'{columns}' if exact else f'at least {columns}'
            checker.bad(number, f'{n} columns, expected {want}')
            continue
        keep_numbers.append(number)
        keep_rows.append(row[:columns])
    values = np.empty((len(keep_rows), columns), dtype=np.float64)
    good = np.ones(len(keep_rows), dtype=bool)
    try:
        if keep_rows:
            values[:] = np.array(keep_rows, dtype=np.float64)
    except ValueError:
        # Find the rows at fault one by one (rare path).
        for i, row in enumerate(keep_rows):
            try:
                values[i] = [float(tok) for tok in row]
            except ValueError:
                bad_tokens = [tok for tok in row if not _is_float(tok)]
                checker.bad(keep_numbers[i], f'not a number: {bad_tokens[0]!r}')
                good[i] = False
    stamps = [row[stamp_col] for row in keep_rows] if stamp_col is not None else []
    return np.array(keep_numbers, dtype=np.int64), values, (stamps, good)


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def check_poses(numbers: np.ndarray, p_xyz: np.ndarray, q_xyzw: np.ndarray, good: np.ndarray,
                checker: RowChecker) -> np.ndarray:
    """Mark rows with non-finite positions or quaternions that cannot be unit; returns mask."""
    bad = np.flatnonzero(good & invalid_rows(p_xyz, q_xyzw))
    # The norms again for the bad rows only, for their messages; invalid_rows has already
    # warned once about any that overflow.
    with np.errstate(over='ignore'):
        norm = np.linalg.norm(q_xyzw[bad], axis=1)
    for i, norm_i in zip(bad.tolist(), norm.tolist()):
        if not np.all(np.isfinite(p_xyz[i])):
            checker.bad(int(numbers[i]), f'position {p_xyz[i].tolist()} is not finite')
        else:
            checker.bad(int(numbers[i]),
                        f'quaternion {q_xyzw[i].tolist()} has norm {norm_i:.6g}, cannot be a '
                        f'rotation (tolerance {so3.QUAT_NORM_TOLERANCE} from 1)')
        good[i] = False
    return good


def _stamps_from_text(stamps: list[str], numbers: np.ndarray, good: np.ndarray,
                      checker: RowChecker, seconds: bool) -> np.ndarray:
    if seconds:
        out, slow = fast_ns_from_tokens(stamps, integer_is_ns=False)
    else:
        out = np.zeros(len(stamps), dtype=np.int64)
        slow = np.arange(len(stamps))
    for i in slow.tolist():
        if not good[i]:
            continue
        token = stamps[i]
        try:
            if seconds:
                out[i] = ns_from_seconds_text(token)
            else:
                if not token.lstrip('+-').isascii() or not token.lstrip('+-').isdigit():
                    raise ValueError(f'not an integer nanosecond stamp: {token!r}')
                out[i] = int(token)
        except (ValueError, OverflowError) as err:
            checker.bad(int(numbers[i]), str(err))
            good[i] = False
    return out


def order_rows(t_ns: np.ndarray, arrays: list[np.ndarray], numbers: np.ndarray, order: str,
               source: str) -> tuple[np.ndarray, list[np.ndarray], int, bool]:
    """
    Apply a stamp-order policy to rows (see the module docstring).

    Parameters
    ----------
    t_ns : numpy.ndarray, int64, shape (N,)
    arrays : list of numpy.ndarray, each with N rows
        Carried along with the stamps.
    numbers : numpy.ndarray, shape (N,)
        Source line (or message) numbers, for messages.
    order : {'sort', 'strict', 'keep'}
    source : str
        Names the input in messages.

    Returns
    -------
    t_ns, arrays, dropped_duplicates, resorted
    """
    if order not in ORDERS:
        raise ConfigError(f'order must be one of {ORDERS}, got {order!r}')
    if order == 'keep' or t_ns.shape[0] < 2:
        return t_ns, arrays, 0, False
    step = np.diff(t_ns)
    if np.all(step > 0):
        return t_ns, arrays, 0, False
    first_bad = int(np.flatnonzero(step <= 0)[0])
    if order == 'strict':
        what = 'repeats' if step[first_bad] == 0 else 'goes back from'
        raise InputFileError(
            f'{source}:{numbers[first_bad + 1]}: stamp {t_ns[first_bad + 1]} ns {what} the one '
            f'before ({t_ns[first_bad]} ns); stamps must be strictly increasing')
    resorted = bool(np.any(step < 0))
    idx = sorted_unique_index(t_ns)
    dropped = t_ns.shape[0] - idx.shape[0]
    parts = []
    if resorted:
        parts.append(f'rows not in stamp order (first at {numbers[first_bad + 1]}) were sorted')
    if dropped:
        parts.append(f'{dropped} rows repeating an earlier stamp were dropped (first kept)')
    warnings.warn(f'{source}: ' + '; '.join(parts), StampOrderWarning, stacklevel=3)
    return t_ns[idx], [a[idx] for a in arrays], dropped, resorted


def finish_rows(t_ns: np.ndarray, p_xyz: np.ndarray, q_xyzw: np.ndarray, numbers: np.ndarray,
                good: np.ndarray, checker: RowChecker, order: str, empty: str,
                **metadata) -> Trajectory:
    """
    The good rows in the order asked for, as a :class:`Trajectory` (files and bags).

    ``empty`` is the message when no row is good; ``checker.source`` names the input in the
    stamp-order messages; ``metadata`` (``path``, ``fmt``, ...) goes to the Trajectory as given,
    but for a ``covariance`` (N, 6, 6), which goes with its rows.
    """
    covariance = metadata.pop('covariance', None)
    t_ns, p_xyz, q_xyzw, numbers = t_ns[good], p_xyz[good], q_xyzw[good], numbers[good]
    if t_ns.shape[0] == 0:
        raise InputFileError(empty)
    carried = [p_xyz, q_xyzw] + ([] if covariance is None else [covariance[good]])
    t_ns, carried, dropped, resorted = order_rows(t_ns, carried, numbers, order, checker.source)
    p_xyz, q_xyzw = carried[:2]
    if covariance is not None:
        metadata['covariance'] = np.ascontiguousarray(carried[2], dtype=np.float64)
    return Trajectory(
        t_ns=np.ascontiguousarray(t_ns, dtype=np.int64),
        p_xyz=np.ascontiguousarray(p_xyz, dtype=np.float64),
        q_xyzw=np.ascontiguousarray(q_xyzw, dtype=np.float64),
        skipped_invalid=checker.skipped, dropped_duplicates=dropped, resorted=resorted,
        **metadata)


def _no_valid_rows(path: Path, fmt: str) -> str:
    return f'{path}: no valid {fmt} rows in the file'


def read_tum(path: str | os.PathLike[str], *, skip_invalid: bool = False,
             order: str = 'sort') -> Trajectory:
    """
    Read a TUM trajectory: ``t tx ty tz qx qy qz qw`` per line, ``t`` in decimal seconds.

    Blank lines and lines starting with ``#`` are skipped. Stamps are parsed exactly from their
    digits (``1.403715529112143517e+09`` gives ``1403715529112143517`` ns).

    Parameters
    ----------
    path : path-like
    skip_invalid : bool
        Drop and count rows that cannot be a pose instead of refusing the file.
    order : {'sort', 'strict', 'keep'}
        Stamp-order policy (module docstring).

    Returns
    -------
    Trajectory

    Raises
    ------
    InputFileError
        Unreadable file, no rows, or a bad row (file and line named).
    """
    path = Path(path)
    return _parse_tum(path, _read_lines(path), skip_invalid, order)


def _parse_tum(path: Path, lines: list[str], skip_invalid: bool, order: str) -> Trajectory:
    checker = RowChecker(str(path), skip_invalid)
    numbers, rows = _data_rows(lines, None)
    if not rows:
        raise InputFileError(f'{path}: empty, no TUM rows')
    numbers, values, (stamps, good) = _parse_table(
        numbers, rows, TUM_COLUMNS, True, checker, 0)
    p_xyz, q_xyzw = values[:, 1:4], values[:, 4:8]
    good = check_poses(numbers, p_xyz, q_xyzw, good, checker)
    t_ns = _stamps_from_text(stamps, numbers, good, checker, seconds=True)
    return finish_rows(t_ns, p_xyz, q_xyzw, numbers, good, checker, order,
                   _no_valid_rows(path, 'tum'), path=path, fmt='tum')


def _euroc_header(lines: list[str]) -> tuple[int, list[str]] | None:
    """The (index, field names) of an EuRoC header line, or None."""
    for i, line in enumerate(lines):
        stripped = line.strip()
        if not stripped:
            continue
        names = [f.strip().lower() for f in stripped.lstrip('#').split(',')]
        if len(names) >= EUROC_MIN_COLUMNS and 'timestamp' in names[0]:
            return i, names
        return None
    return None


def read_euroc(path: str | os.PathLike[str], *, skip_invalid: bool = False,
               order: str = 'sort') -> Trajectory:
    """
    Read a EuRoC ground-truth CSV: ``timestamp [ns], px, py, pz, qw, qx, qy, qz, ...``.

    The header line (``#timestamp, p_RS_R_x [m], ...``) is required: it tells the format and the
    quaternion order, which is w first. Columns past the eighth (velocities, biases) are ignored.

    Parameters
    ----------
    path : path-like
    skip_invalid : bool
        Drop and count rows that cannot be a pose instead of refusing the file.
    order : {'sort', 'strict', 'keep'}
        Stamp-order policy (module docstring).

    Returns
    -------
    Trajectory

    Raises
    ------
    InputFileError
        No EuRoC header, a header whose fifth column is not a w component, or a bad row.
    """
    path = Path(path)
    return _parse_euroc(path, _read_lines(path), skip_invalid, order)


def _parse_euroc(path: Path, lines: list[str], skip_invalid: bool, order: str) -> Trajectory:
    header = _euroc_header(lines)
    if header is None:
        raise InputFileError(
            f'{path}: not a EuRoC CSV (its first line must be a header like '
            f'"#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], ...")')
    index, names = header
    w_name = names[4].split('[')[0].strip()
    if not w_name.endswith('w'):
        raise InputFileError(
            f'{path}:{index + 1}: EuRoC column 5 must be the quaternion w, header says '
            f'{names[4]!r}')
    checker = RowChecker(str(path), skip_invalid)
    numbers, rows = _data_rows(lines[index + 1:], ',', start=index + 2)
    if not rows:
        raise InputFileError(f'{path}: EuRoC header but no rows')
    numbers, values, (stamps, good) = _parse_table(
        numbers, rows, EUROC_MIN_COLUMNS, False, checker, 0)
    p_xyz = values[:, 1:4]
    q_xyzw = so3.xyzw_from_wxyz(values[:, 4:8])
    good = check_poses(numbers, p_xyz, q_xyzw, good, checker)
    t_ns = _stamps_from_text(stamps, numbers, good, checker, seconds=False)
    return finish_rows(t_ns, p_xyz, q_xyzw, numbers, good, checker, order,
                   _no_valid_rows(path, 'euroc'), path=path, fmt='euroc')


def read_kitti(path: str | os.PathLike[str], times_path: str | os.PathLike[str] | None, *,
               skip_invalid: bool = False, order: str = 'sort') -> Trajectory:
    """
    Read KITTI poses (12 numbers a line, the 3x4 matrix ``[R | t]`` row-major) with a times file.

    Parameters
    ----------
    path : path-like
        The poses file.
    times_path : path-like
        Seconds (decimal), one line per pose, as in KITTI's ``times.txt``.
    skip_invalid : bool
        Drop and count rows that cannot be a pose instead of refusing the file.
    order : {'sort', 'strict', 'keep'}
        Stamp-order policy (module docstring).

    Returns
    -------
    Trajectory

    Raises
    ------
    InputFileError
        No times file, line counts that differ, a row that is not a rigid transform.
    """
    path = Path(path)
    times_path, times_lines = _kitti_times(path, times_path)
    return _parse_kitti(path, _read_lines(path), times_path, times_lines, skip_invalid, order)


def _kitti_times(path: Path, times_path: str | os.PathLike[str] | None,
                 ) -> tuple[Path, list[str]]:
    """The times file of the KITTI poses ``path`` and its lines."""
    if times_path is None:
        raise InputFileError(f'{path}: KITTI poses carry no stamps; give the times file '
                             f'(times_path / --times)')
    times_path = Path(times_path)
    return times_path, _read_lines(times_path)


def _parse_kitti(path: Path, lines: list[str], times_path: Path, times_lines: list[str],
                 skip_invalid: bool, order: str) -> Trajectory:
    time_numbers, time_rows = _data_rows(times_lines, None)
    checker = RowChecker(str(path), skip_invalid)
    numbers, rows = _data_rows(lines, None)
    if not rows:
        raise InputFileError(f'{path}: empty, no KITTI rows')
    if len(time_rows) != len(rows):
        raise InputFileError(
            f'{path}: {len(rows)} pose rows but {times_path} has {len(time_rows)} stamps')
    time_tokens = {}
    for n_pose, n_time, trow in zip(numbers, time_numbers, time_rows):
        time_tokens[n_pose] = (n_time, trow[0])
    numbers, values, (_, good) = _parse_table(
        numbers, rows, KITTI_COLUMNS, True, checker, None)
    m = values.reshape(-1, 3, 4)
    rot = m[:, :, :3]
    p_xyz = np.ascontiguousarray(m[:, :, 3])
    finite = np.all(np.isfinite(values), axis=1)
    det = np.full(len(values), np.nan)
    det[finite] = np.linalg.det(rot[finite])
    for i in np.flatnonzero(good & ~(np.abs(det - 1.0) <= ROTATION_DET_TOLERANCE)):
        if not finite[i]:
            checker.bad(int(numbers[i]), f'non-finite values {values[i].tolist()}')
        else:
            checker.bad(int(numbers[i]), f'the 3x3 block has determinant {det[i]:.6g}, not a '
                                         f'rotation')
        good[i] = False
    q_xyzw = np.zeros((len(values), 4))
    q_xyzw[:, 3] = 1.0
    if np.any(good):
        q_xyzw[good] = so3.xyzw_from_matrix(rot[good])
    t_ns = np.zeros(len(values), dtype=np.int64)
    for i, number in enumerate(numbers):
        if not good[i]:
            continue
        n_time, token = time_tokens[int(number)]
        try:
            t_ns[i] = ns_from_seconds_text(token)
        except ValueError as err:
            raise InputFileError(f'{times_path}:{n_time}: {err}') from err
    return finish_rows(t_ns, p_xyz, q_xyzw, numbers, good, checker, order,
                   _no_valid_rows(path, 'kitti'), path=path, fmt='kitti')


def detect_format(path: str | os.PathLike[str]) -> str:
    """
    ``'tum'``, ``'euroc'`` or ``'kitti'`` from a file's first data line (and EuRoC's header).

    Raises
    ------
    InputFileError
        The file is unreadable, empty, or its first data line has an unknown column count.
    """
    path = Path(path)
    return _detect_format(path, _read_lines(path))


def _detect_format(path: Path, lines: list[str]) -> str:
    if _euroc_header(lines) is not None:
        return 'euroc'
    numbers, rows = _data_rows(lines[:200], None)
    if not rows:
        raise InputFileError(f'{path}: empty, no trajectory rows')
    first = rows[0]
    if len(first) == 1 and ',' in first[0]:
        raise InputFileError(f'{path}:{numbers[0]}: comma-separated but no EuRoC header line')
    if len(first) == TUM_COLUMNS:
        return 'tum'
    if len(first) == KITTI_COLUMNS:
        return 'kitti'
    raise InputFileError(
        f'{path}:{numbers[0]}: {len(first)} columns; expected {TUM_COLUMNS} (TUM), '
        f'{KITTI_COLUMNS} (KITTI) or a EuRoC CSV header')


def read_trajectory(path: str | os.PathLike[str], fmt: str | None = None,
                    times_path: str | os.PathLike[str] | None = None, *,
                    skip_invalid: bool = False, order: str = 'sort') -> Trajectory:
    """
    Read a trajectory file in any supported format, detected when ``fmt`` is None.

    Parameters
    ----------
    path : path-like
    fmt : {'tum', 'euroc', 'kitti'} or None
    times_path : path-like or None
        KITTI's times file.
    skip_invalid, order
        As in :func:`read_tum`.

    Returns
    -------
    Trajectory
    """
    if fmt is not None and fmt not in FORMATS:
        raise InputFileError(f'{path}: unknown trajectory format {fmt!r}; known: {FORMATS}')
    if fmt == 'kitti':
        # The times file is asked for, and read, before the poses, as read_kitti does.
        return read_kitti(path, times_path, skip_invalid=skip_invalid, order=order)
    path = Path(path)
    lines = _read_lines(path)
    if fmt is None:
        fmt = _detect_format(path, lines)
    if fmt == 'tum':
        return _parse_tum(path, lines, skip_invalid, order)
    if fmt == 'euroc':
        return _parse_euroc(path, lines, skip_invalid, order)
    times_path, times_lines = _kitti_times(path, times_path)
    return _parse_kitti(path, lines, times_path, times_lines, skip_invalid, order)


def tum_lines(t_ns: np.ndarray, p_xyz: np.ndarray, q_xyzw: np.ndarray) -> list[str]:
    """TUM rows as text: 9 decimals of seconds exact from ns, floats in shortest round trip."""
    t = np.asarray(t_ns, dtype=np.int64)
    whole, frac = np.divmod(np.abs(t), NS_PER_S)
    values = np.concatenate([np.asarray(p_xyz, dtype=np.float64).reshape(-1, 3),
                             np.asarray(q_xyzw, dtype=np.float64).reshape(-1, 4)], axis=1)
    sign = np.where(t < 0, '-', '')
    out = []
    for s, w, f, row in zip(sign.tolist(), whole.tolist(), frac.tolist(), values.tolist()):
        out.append(f'{s}{w}.{f:09d} {row[0]!r} {row[1]!r} {row[2]!r} {row[3]!r} {row[4]!r} '
                   f'{row[5]!r} {row[6]!r}')
    return out


def atomic_write_text(path: str | os.PathLike[str], chunks, *, force: bool = False) -> Path:
    """
    Write text to ``path`` through a temporary file in the same folder and ``os.replace``.

    ``chunks`` is an iterable of strings. Nothing is left at ``path`` (nor a temporary file) when
    writing fails; an existing ``path`` is kept unless ``force``. Staging files of ``path`` left
    by a killed writer are removed first (``pose_interp.io.staging``).

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``force`` is False.
    InputFileError
        The folder does not exist or cannot be written.
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f'{path}: exists; pass force / --force to overwrite')
    if path.is_dir():
        raise OutputExistsError(f'{path}: is a directory; not overwriting it with a file')
    folder = path.parent if str(path.parent) else Path('.')
    if not folder.is_dir():
        raise InputFileError(f'{path}: folder {folder} does not exist')
    staging.remove_stale_staging(path)
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=staging.staging_prefix(path),
                                        suffix=staging.STAGING_SUFFIX, dir=folder)
    except OSError as err:
        raise InputFileError(f'{path}: cannot write in {folder}: {err}') from err
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, 'w', encoding='utf-8') as handle:
            for chunk in chunks:
                handle.write(chunk)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        if path.exists() and not force:
            raise OutputExistsError(f'{path}: appeared while writing; not overwriting it')
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_tum(path: str | os.PathLike[str], t_ns: np.ndarray, p_xyz: np.ndarray,
              q_xyzw: np.ndarray, force: bool = False, *, header: bool = True) -> Path:
    """
    Write a TUM trajectory atomically (temporary file in the same folder, then ``os.replace``).

    Stamps are written as seconds with 9 decimals, exact from the int64 nanoseconds; positions
    and quaternions in Python's shortest round-trip form, so reading the file back gives the same
    float64 values.

    Parameters
    ----------
    path : path-like
    t_ns : array_like, int64, shape (N,)
    p_xyz : array_like, shape (N, 3)
    q_xyzw : array_like, shape (N, 4)
    force : bool
        Overwrite an existing file.
    header : bool
        Start with a ``# timestamp tx ty tz qx qy qz qw`` comment line.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``force`` is False.
    ShapeError
        The arrays do not have matching shapes.
    """
    t = np.asarray(t_ns)
    p = np.asarray(p_xyz, dtype=np.float64)
    q = np.asarray(q_xyzw, dtype=np.float64)
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise ShapeError(f't_ns must be a 1-D integer array, got {t.dtype} {t.shape}')
    if p.shape != (t.shape[0], 3) or q.shape != (t.shape[0], 4):
        raise ShapeError(
            f'p_xyz and q_xyzw must be ({t.shape[0]}, 3) and ({t.shape[0]}, 4), got {p.shape} '
            f'and {q.shape}')
    block = 65536

    def chunks():
        if header:
            yield TUM_HEADER + '\n'
        for start in range(0, t.shape[0], block):
            stop = start + block
            lines = tum_lines(t[start:stop], p[start:stop], q[start:stop])
            yield '\n'.join(lines) + '\n'

    return atomic_write_text(path, chunks(), force=force)


#: Header of a covariance CSV: the stamp (seconds, 9 decimals) and the 36 values row-major,
#: ``c<row><col>`` in ROS order (0-2 x y z, 3-5 rotation about the parent frame's x y z).
COVARIANCE_CSV_HEADER = 'stamp_s,' + ','.join(f'c{i}{j}' for i in range(6) for j in range(6))


def write_covariance_csv(path: str | os.PathLike[str], t_ns: np.ndarray, cov: np.ndarray,
                         force: bool = False) -> Path:
    """
    Write one covariance a row (stamp, then 36 values row-major), atomically.

    The stamps are written as :func:`write_tum` writes them (the rows of the two files join on
    the text), values in shortest round-trip form, ``nan`` where a pose has no covariance.

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``force`` is False.
    ShapeError
        ``cov`` is not (N, 6, 6) for N stamps.
    """
    t = np.asarray(t_ns)
    c = np.asarray(cov, dtype=np.float64)
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise ShapeError(f't_ns must be a 1-D integer array, got {t.dtype} {t.shape}')
    if c.shape != (t.shape[0], 6, 6):
        raise ShapeError(f'cov must be ({t.shape[0]}, 6, 6), got {c.shape}')
    block = 16384

    def chunks():
        yield COVARIANCE_CSV_HEADER + '\n'
        for start in range(0, t.shape[0], block):
            stop = start + block
            whole, frac = np.divmod(np.abs(t[start:stop].astype(np.int64)), NS_PER_S)
            sign = np.where(t[start:stop] < 0, '-', '')
            rows = c[start:stop].reshape(-1, 36).tolist()
            yield ''.join(f'{s}{w}.{f:09d},' + ','.join(map(repr, row)) + '\n'
                          for s, w, f, row in zip(sign.tolist(), whole.tolist(), frac.tolist(),
                                                  rows))

    return atomic_write_text(path, chunks(), force=force)
