"""
The state of one pose source in the node: held samples, their spline, drops by reason.

No rclpy here: the node's callbacks hand plain numbers to :class:`SourceState`, which validates
them, keeps them in a bounded window and answers queries through the core's ``PoseSpline``.
Keeping this free of ROS lets its rules be tested without DDS. :class:`SourceStore` holds
the node's sources by name; every part of the node asks it, and only it, for poses.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
import math
import time
from typing import Any

import numpy as np

from pose_interp.config import SourceConfig
from pose_interp.core import status as st
from pose_interp.core.errors import PoseInterpError
from pose_interp import time_policy as tp

# A quaternion whose norm is further than this from 1 is refused as denormalised; the shared
# recordings store quaternions to 4 decimals (up to 1e-4 off unit length), well inside it.
QUATERNION_NORM_TOLERANCE = 1e-2
# A step back larger than this may start a restart run (pose_interp.time_policy decides);
# smaller steps back are out-of-order samples and are dropped.
BACKWARD_JUMP_NS = tp.RESTART_JUMP_NS
# Samples are trimmed in steps: only when the oldest is this fraction of the window past it, so
# that the core's trim runs rarely.
TRIM_SLACK_FRACTION = 0.1
# The core needs at least this many samples to build a spline.
MIN_SPLINE_SAMPLES = 2
# Up to this many stamps, queries take the core's scalar path (one stamp at a time).
SCALAR_PATH_MAX_STAMPS = 4
# Derived splines (another method than the source's) kept per source.
MAX_DERIVED_SPLINES = 4

DROP_NON_FINITE_POSITION = 'non_finite_position'
DROP_BAD_QUATERNION = 'bad_quaternion'
DROP_DUPLICATE_STAMP = 'duplicate_stamp'
DROP_OUT_OF_ORDER = tp.DROP_OUT_OF_ORDER
DROP_FRAME_MISMATCH = 'frame_mismatch'
DROP_REJECTED_BY_CORE = 'rejected_by_core'
DROP_REASONS = (
    DROP_NON_FINITE_POSITION, DROP_BAD_QUATERNION, DROP_DUPLICATE_STAMP, DROP_OUT_OF_ORDER,
    DROP_FRAME_MISMATCH, DROP_REJECTED_BY_CORE, *tp.POLICY_DROP_REASONS,
)


def _pose_spline_class():
    from pose_interp.core.spline import PoseSpline
    return PoseSpline


@dataclass
class AddResult:
    """
    What became of one sample: ``accepted``, a drop ``reason``, or ``cleared`` the source.

    ``held``: kept aside by the stamp policy until the next samples say what it was (neither
    kept nor counted yet). ``kept``: how many samples were kept (a held one can be kept with
    this one).
    """

    accepted: bool
    reason: str = ''
    cleared: bool = False
    detail: str = ''
    held: bool = False
    kept: int = 1


def _array_field(index: int, doc: str) -> property:
    def get(self):
        return self._array(index)

    def set_(self, value) -> None:
        self._set_array(index, value)
    return property(get, set_, doc=doc)


class QueryResult:
    """
    Poses at requested stamps with their statuses, as arrays and as rows.

    ``p`` (M, 3), ``q`` (M, 4), ``status`` (M,) uint8, twists ``v``, ``w`` (M, 3) or None, and a
    ``message`` (why stamps got no pose, or ``''``); :meth:`rows` gives the same values per
    stamp as plain tuples. A result holds the form its path computed (arrays for many stamps,
    rows for a few, see :meth:`SourceState.query`) and makes the other only when asked: a
    service that turns each row into a message never builds arrays only to unpack them again.
    """

    def __init__(self, p: np.ndarray, q: np.ndarray, status: np.ndarray,
                 v: np.ndarray | None = None, w: np.ndarray | None = None,
                 message: str = '') -> None:
        self._arrays: list | None = [p, q, status, v, w]
        self._rows: list[tuple] | None = None
        self._with_twist = v is not None and w is not None
        self.message = message

    @classmethod
    def from_rows(cls, rows: list[tuple], message: str = '',
                  with_twist: bool = False) -> QueryResult:
        """A result from ``(p, q, status, v, w)`` rows (``v``, ``w`` None without twists)."""
        result = cls.__new__(cls)
        result._arrays = None
        result._rows = rows
        result._with_twist = with_twist
        result.message = message
        return result

    p = _array_field(0, 'Positions (M, 3), NaN where the status gives no pose.')
    q = _array_field(1, 'Orientations (x, y, z, w) (M, 4), NaN where the status gives no pose.')
    status = _array_field(2, 'Status codes (M,) uint8 (``pose_interp.core.status``).')
    v = _array_field(3, 'Linear velocities (M, 3), or None without twists.')
    w = _array_field(4, 'Angular velocities (M, 3), or None without twists.')

    def __len__(self) -> int:
        return len(self._rows) if self._rows is not None else len(self._arrays[2])

    def rows(self) -> list[tuple]:
        """Per stamp ``(p, q, status, v, w)``: float tuples, an int; ``v``, ``w`` may be None."""
        if self._rows is None:
            p, q, status, v, w = self._arrays
            twists = (zip(map(tuple, v.tolist()), map(tuple, w.tolist())) if self._with_twist
                      else ((None, None),) * len(status))
            self._rows = [(tuple(pi), tuple(qi), code, vi, wi) for pi, qi, code, (vi, wi)
                          in zip(p.tolist(), q.tolist(), status.tolist(), twists)]
        return self._rows

    def not_ok(self) -> list[int]:
        """The status codes other than ``OK``, in stamp order."""
        if self._rows is not None:
            return [row[2] for row in self._rows if row[2] != st.OK]
        status = self._arrays[2]
        return status[status != st.OK].tolist()

    def _array(self, index: int):
        if self._arrays is None:
            rows = self._rows
            m = len(rows)
            arrays = [np.array([r[0] for r in rows], dtype=float).reshape(m, 3),
                      np.array([r[1] for r in rows], dtype=float).reshape(m, 4),
                      np.array([r[2] for r in rows], dtype=np.uint8), None, None]
            if self._with_twist:
                arrays[3] = np.array([r[3] for r in rows], dtype=float).reshape(m, 3)
                arrays[4] = np.array([r[4] for r in rows], dtype=float).reshape(m, 3)
            self._arrays = arrays
        return self._arrays[index]

    def _set_array(self, index: int, value) -> None:
        self._array(index)  # the arrays become the one form: the rows are made again if asked
        self._arrays[index] = value
        self._rows = None
        self._with_twist = self._arrays[3] is not None and self._arrays[4] is not None


class _Growable:
    """An append-only array with a moving start (amortised O(1) append and trim)."""

    def __init__(self, width: int, dtype: Any) -> None:
        self._width = width
        self._dtype = dtype
        self._data = np.empty((64, width) if width else (64,), dtype=dtype)
        self._start = 0
        self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    def append(self, row: Any) -> None:
        if self._end == self._data.shape[0]:
            n = len(self)
            capacity = max(64, 2 * n)
            data = np.empty((capacity, self._width) if self._width else (capacity,),
                            dtype=self._dtype)
            data[:n] = self._data[self._start:self._end]
            self._data, self._start, self._end = data, 0, n
        self._data[self._end] = row
        self._end += 1

    def drop_front(self, count: int) -> None:
        self._start += min(count, len(self))

    def view(self) -> np.ndarray:
        return self._data[self._start:self._end]

    def clear(self) -> None:
        self._start = self._end = 0


class SourceState:
    """
    Samples of one source, validated, windowed and interpolated.

    Parameters
    ----------
    config : SourceConfig
        The source's configuration (validated).
    limits : SampleLimits, optional
        The node's bounds on stamps and positions (:mod:`pose_interp.time_policy`).
    """

    def __init__(self, config: SourceConfig, limits: tp.SampleLimits | None = None) -> None:
        self.config = config
        self.limits = limits or tp.SampleLimits()
        self.policy = tp.StampPolicy()
        self.drops: Counter[str] = Counter()
        self.received = 0
        self.clears = 0
        self.core_error = ''
        self.parent_frame = config.parent_frame
        self.child_frame = config.child_frame
        self._t = _Growable(0, np.int64)
        self._p = _Growable(3, np.float64)
        self._q = _Growable(4, np.float64)
        self._static: tuple[int, np.ndarray, np.ndarray] | None = None
        self._spline = None
        self._spline_count = 0  # samples of the buffer that the spline holds
        self._derived: dict[str, tuple[int, Any]] = {}  # method -> (version, spline)
        self._version = 0
        self._last_t_ns: int | None = None
        # (config, stamp): no trim is due until the newest sample passes stamp (under config)
        self._trim_due: tuple[SourceConfig, int] | None = None

    # ----------------------------------------------------------------------------------------
    # Input

    def add(self, t_ns: int, p: tuple[float, float, float], q: tuple[float, float, float, float],
            frame_id: str | None = None, child_frame_id: str | None = None,
            now_ns: int = 0) -> AddResult:
        """
        Validate one sample and keep it, or say why not.

        Parameters
        ----------
        t_ns : int
            Stamp (ns).
        p : 3 floats
            Position (m).
        q : 4 floats
            Orientation, (x, y, z, w); normalised here when within tolerance.
        frame_id, child_frame_id : str or None
            The message's frames; ``None`` where the message type has none.
        now_ns : int
            The node's clock, for the ahead-of-clock check (0: unknown, not checked).

        Returns
        -------
        AddResult
        """
        self.received += 1
        if not all(math.isfinite(c) for c in p):
            return self._drop(DROP_NON_FINITE_POSITION, f'position {tuple(p)} at t_ns={t_ns}')
        if not all(math.isfinite(c) for c in q):
            return self._drop(DROP_BAD_QUATERNION, f'quaternion {tuple(q)} at t_ns={t_ns}')
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            return self._drop(DROP_BAD_QUATERNION,
                              f'quaternion {tuple(q)} has norm {norm:.6g} at t_ns={t_ns}')
        if frame_id is not None:
            if not self.parent_frame:
                self.parent_frame = frame_id
            elif frame_id != self.parent_frame:
                return self._drop(DROP_FRAME_MISMATCH,
                                  f'frame_id {frame_id!r}, expected {self.parent_frame!r}')
        if child_frame_id is not None:
            if not self.child_frame:
                self.child_frame = child_frame_id
            elif child_frame_id != self.child_frame:
                return self._drop(DROP_FRAME_MISMATCH,
                                  f'child_frame_id {child_frame_id!r}, expected '
                                  f'{self.child_frame!r}')
        verdict = self.policy.admit(t_ns, p, q, self._last_t_ns, self.config.window_ns,
                                    now_ns, self.limits)
        return self._apply(verdict, t_ns, p, q, norm)

    def _apply(self, verdict, t_ns: int, p, q, norm: float) -> AddResult:
        """Carry out the stamp policy's verdict (:mod:`pose_interp.time_policy`)."""
        for reason, _ in verdict.late_drops:
            self.drops[reason] += 1
        action = verdict.action
        if action == tp.DROP:
            return self._drop(verdict.reason, verdict.detail)
        if action == tp.HOLD:
            return AddResult(False, held=True)
        if action == tp.RESTART:
            last = self._last_t_ns
            self.clear(forget_frames=False)
            for t, pi, qi in verdict.samples:
                self._keep(t, pi, qi)
            return AddResult(True, cleared=True, kept=len(verdict.samples),
                             detail=f'{verdict.detail}; newest was {last}')
        if action == tp.KEEP_ALL:
            for t, pi, qi in verdict.samples:
                self._keep(t, pi, qi)
            return AddResult(True, kept=len(verdict.samples))
        last = self._last_t_ns
        if last is not None:
            if t_ns == last:
                return self._drop(DROP_DUPLICATE_STAMP, f'stamp t_ns={t_ns} repeated')
            if t_ns < last:
                reason = (tp.DROP_TOO_OLD if last - t_ns > self.config.window_ns
                          else DROP_OUT_OF_ORDER)
                return self._drop(reason, f'stamp t_ns={t_ns} is {(last - t_ns) * 1e-9:.6f} s '
                                  f'older than the newest ({last})')
        self._keep(t_ns, p, q, norm)
        return AddResult(True)

    def _keep(self, t_ns: int, p, q, norm: float | None = None) -> None:
        """Append one checked sample (``q`` normalised here) and trim the window."""
        if norm is None:
            norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        inv = 1.0 / norm
        self._t.append(t_ns)
        self._p.append(p)
        self._q.append((q[0] * inv, q[1] * inv, q[2] * inv, q[3] * inv))
        self._last_t_ns = t_ns
        self._version += 1
        self._trim()

    def set_static(self, t_ns: int, p, q) -> AddResult:
        """Hold a static transform (from ``/tf_static``): valid at every stamp."""
        self.received += 1
        if not all(math.isfinite(c) for c in p):
            return self._drop(DROP_NON_FINITE_POSITION, f'static position {tuple(p)}')
        norm = math.sqrt(sum(c * c for c in q)) if all(math.isfinite(c) for c in q) else 0.0
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            return self._drop(DROP_BAD_QUATERNION, f'static quaternion {tuple(q)}')
        self._static = (int(t_ns), np.asarray(p, float), np.asarray(q, float) / norm)
        self._version += 1
        return AddResult(True)

    def _drop(self, reason: str, detail: str) -> AddResult:
        self.drops[reason] += 1
        return AddResult(False, reason=reason, detail=detail)

    def rebuild(self) -> None:
        """Drop the splines (the configuration changed); they are rebuilt when next asked."""
        self._drop_spline()
        self._derived.clear()
        self._version += 1

    def _drop_spline(self) -> None:
        """Forget the source's own spline; it is rebuilt from the held samples when next asked."""
        self._spline = None
        self._spline_count = 0

    def clear(self, forget_frames: bool = True) -> None:
        """
        Forget every sample (reset, a clock jump back, a restart run), held ones included.

        ``forget_frames``: also forget the frames learned from the messages, so that the next
        bag may come in other frames (a restart run of the same stream keeps them).
        """
        if forget_frames:
            self.parent_frame = self.config.parent_frame
            self.child_frame = self.config.child_frame
        self.policy.reset()
        self._t.clear()
        self._p.clear()
        self._q.clear()
        self._static = None
        self._drop_spline()
        self._derived.clear()
        self._last_t_ns = None
        self._trim_due = None
        self._version += 1
        self.clears += 1
        self.core_error = ''

    # ----------------------------------------------------------------------------------------
    # State

    def __len__(self) -> int:
        return len(self._t) + (1 if self._static is not None else 0)

    @property
    def is_static(self) -> bool:
        """True when the source holds a static transform."""
        return self._static is not None and len(self._t) == 0

    @property
    def newest_ns(self) -> int | None:
        """Stamp of the newest sample, or None."""
        return self._last_t_ns

    @property
    def oldest_ns(self) -> int | None:
        """Stamp of the oldest held sample, or None."""
        return int(self._t.view()[0]) if len(self._t) else None

    def window_span_s(self) -> float:
        """Seconds between the oldest and the newest held sample."""
        if len(self._t) < 2:
            return 0.0
        t = self._t.view()
        return (int(t[-1]) - int(t[0])) * 1e-9

    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the held samples ``(t_ns, p, q)``."""
        self._trim()
        return self._t.view().copy(), self._p.view().copy(), self._q.view().copy()

    def samples_between(self, start_ns: int, end_ns: int):
        """Held samples with ``start_ns <= t <= end_ns`` (views)."""
        t = self._t.view()
        i0 = int(np.searchsorted(t, start_ns, side='left'))
        i1 = int(np.searchsorted(t, end_ns, side='right'))
        return t[i0:i1], self._p.view()[i0:i1], self._q.view()[i0:i1]

    # ----------------------------------------------------------------------------------------
    # Spline upkeep

    def _trim(self) -> None:
        # Every query comes here first: the common answer (nothing to trim yet) is decided on
        # plain ints, without touching the arrays.
        due = self._trim_due
        newest = self._last_t_ns
        if newest is None or (due is not None and due[0] is self.config and newest <= due[1]):
            return
        n = len(self._t)
        if n < 2:
            return
        t = self._t.view()
        window_ns = self.config.window_ns
        slack_ns = int(window_ns * TRIM_SLACK_FRACTION)
        oldest = int(t[0])
        if oldest >= newest - window_ns - slack_ns:
            self._trim_due = (self.config, oldest + window_ns + slack_ns)
            return
        self._trim_due = None
        cut = int(np.searchsorted(t, newest - window_ns, side='left'))
        cut = min(cut, n - MIN_SPLINE_SAMPLES)
        if cut <= 0:
            return
        before_ns = int(t[cut])
        if self._spline is not None and self._spline_count < n:
            # bring the spline up to date first, so that it is trimmed rather than rebuilt
            self._catch_up()
        self._t.drop_front(cut)
        self._p.drop_front(cut)
        self._q.drop_front(cut)
        self._derived.clear()
        if self._spline is not None and self._spline_count - cut >= MIN_SPLINE_SAMPLES:
            try:
                self._spline.trim(before_ns)
                self._spline_count -= cut
            except PoseInterpError as err:
                self.core_error = f'trim: {err}'
                self._drop_spline()
        else:
            # the spline had not caught up with the samples being trimmed: rebuild when asked
            self._drop_spline()

    def _build(self, method: str):
        """A new spline of ``method`` over (copies of) the held samples."""
        return _pose_spline_class()(self._t.view().copy(), self._p.view().copy(),
                                    self._q.view().copy(), method=method,
                                    **self.config.spline_options(method))

    def spline(self, method: str | None = None):
        """
        The spline over the held samples (brought up to date), or None with too few samples.

        Parameters
        ----------
        method : str or None
            None: the source's method, kept up to date by appends. Another method: a spline
            built from the held samples and cached until the next sample.

        Raises
        ------
        PoseInterpError
            When the core refuses to build it.
        """
        self._trim()
        n = len(self._t)
        if n < MIN_SPLINE_SAMPLES:
            return None
        method = method or self.config.method
        if method != self.config.method:
            cached = self._derived.get(method)
            if cached is not None and cached[0] == self._version:
                return cached[1]
            spline = self._build(method)
            if len(self._derived) >= MAX_DERIVED_SPLINES:
                self._derived.clear()
            self._derived[method] = (self._version, spline)
            return spline
        if self._spline is None:
            try:
                self._spline = self._build(method)
            except PoseInterpError as err:
                self.core_error = f'build: {err}'
                raise
            self._spline_count = n
            self.core_error = ''
        elif self._spline_count < n and not self._catch_up():
            return self.spline()
        return self._spline

    def _catch_up(self) -> bool:
        """Append the samples the spline does not hold yet; False (spline dropped) on error."""
        k = self._spline_count
        n = len(self._t)
        try:
            self._spline.append(self._t.view()[k:].copy(), self._p.view()[k:].copy(),
                                self._q.view()[k:].copy())
        except PoseInterpError as err:
            # The core refused the new samples: rebuild from the held ones, which were
            # validated here, rather than leave a spline in an unknown state.
            self.core_error = f'append: {err}'
            self._drop_spline()
            return False
        self._spline_count = n
        return True

    def query(self, t_ns: np.ndarray, method: str | None = None,
              with_twist: bool = False) -> QueryResult:
        """
        Poses (and twists) at ``t_ns`` with their statuses.

        Rows whose status gives no pose are NaN, never invented.

        Parameters
        ----------
        t_ns : numpy.ndarray of int64, shape (M,)
        method : str or None
        with_twist : bool

        Returns
        -------
        QueryResult
        """
        t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        m = t_ns.shape[0]
        if 0 < m <= SCALAR_PATH_MAX_STAMPS:
            # the core's scalar path is much faster than its vectorised one for a few stamps
            rows, note = self.pose_rows(t_ns.tolist(), method, with_twist)
            return QueryResult.from_rows(rows, note, with_twist)
        if self.is_static:
            _, p0, q0 = self._static
            result = QueryResult(np.tile(p0, (m, 1)), np.tile(q0, (m, 1)),
                                 np.full(m, st.OK, dtype=np.uint8))
            if with_twist:
                result.v = np.zeros((m, 3))
                result.w = np.zeros((m, 3))
            return result
        spline = self.spline(method)
        if spline is None:
            nan_p = np.full((m, 3), np.nan)
            nan_q = np.full((m, 4), np.nan)
            result = QueryResult(nan_p, nan_q, np.full(m, st.NO_DATA, dtype=np.uint8),
                                 message=f'source {self.config.name!r} holds {len(self._t)} '
                                 f'sample(s); at least {MIN_SPLINE_SAMPLES} are needed')
            if with_twist:
                result.v, result.w = nan_p.copy(), nan_p.copy()
            return result
        if m == 0:
            empty3 = np.empty((0, 3))
            return QueryResult(empty3, np.empty((0, 4)), np.empty(0, dtype=np.uint8),
                               empty3 if with_twist else None, empty3 if with_twist else None)
        p, q = spline.evaluate(t_ns)
        status = np.asarray(spline.status(t_ns), dtype=np.uint8).reshape(-1)
        result = QueryResult(np.asarray(p, float).reshape(m, 3),
                             np.asarray(q, float).reshape(m, 4), status)
        if with_twist:
            v, w = spline.velocity(t_ns)
            result.v = np.asarray(v, float).reshape(m, 3)
            result.w = np.asarray(w, float).reshape(m, 3)
        return result

    def pose_rows(self, stamps: list[int], method: str | None = None,
                  with_twist: bool = False) -> tuple[list[tuple], str]:
        """
        ``query`` for a few stamps in plain Python: rows ``(p, q, status, v, w)`` and a message.

        The same values as ``query`` (``v``, ``w`` are None without ``with_twist``). For one
        stamp the numpy arrays that ``query`` builds and the node then unpacks cost several
        times the interpolation itself, so ``query`` answers short requests this way.
        """
        if self.is_static:
            _, p0, q0 = self._static
            p0, q0 = tuple(p0.tolist()), tuple(q0.tolist())
            zero = (0.0, 0.0, 0.0) if with_twist else None
            return [(p0, q0, st.OK, zero, zero) for _ in stamps], ''
        spline = self.spline(method)
        if spline is None:
            nan3 = (math.nan,) * 3
            twist = nan3 if with_twist else None
            return ([(nan3, (math.nan,) * 4, st.NO_DATA, twist, twist) for _ in stamps],
                    f'source {self.config.name!r} holds {len(self._t)} sample(s); at least '
                    f'{MIN_SPLINE_SAMPLES} are needed')
        rows = []
        for t in stamps:
            p, q, status = spline.pose_at(t)
            v = w = None
            if with_twist:
                v, w = spline.velocity(t)
                v, w = tuple(v.tolist()), tuple(w.tolist())
            rows.append((p, q, status, v, w))
        return rows, ''

    def covers(self, t_ns: int) -> bool:
        """True when ``t_ns`` lies within the held samples (so it can be interpolated now)."""
        if self.is_static:
            return True
        return (len(self._t) >= MIN_SPLINE_SAMPLES and self.oldest_ns <= t_ns
                <= self._last_t_ns)

    def status_text(self) -> str:
        """One line about the source for messages."""
        if self.is_static:
            return f'{self.config.name}: static transform'
        return (f'{self.config.name}: {len(self._t)} samples over {self.window_span_s():.3f} s, '
                f'newest t_ns={self._last_t_ns}')


class SourceStore(Mapping[str, SourceState]):
    """
    The node's sources by name, one :class:`SourceState` each, and what the node's parts share.

    Samples come in through :meth:`add` (which notes when each source last received one) and
    poses go out through :meth:`query`; both take the source's name. Like the states, this is
    plain Python: the ROS parts hold a store and a node, the way tf2's listener holds a buffer.

    Parameters
    ----------
    configs : iterable of SourceConfig
        The sources, validated.
    """

    def __init__(self, configs: Iterable[SourceConfig],
                 limits: tp.SampleLimits | None = None) -> None:
        self._states: dict[str, SourceState] = {c.name: SourceState(c, limits)
                                                for c in configs}
        self._last_sample_s: dict[str, float] = {}

    def __getitem__(self, name: str) -> SourceState:
        return self._states[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._states)

    def __len__(self) -> int:
        return len(self._states)

    def names_text(self) -> str:
        """The configured names for messages: ``'a, b'`` or ``'(none)'``."""
        return ', '.join(self._states) or '(none)'

    def unknown_source_message(self, name: str) -> str:
        """Why ``name`` cannot be served, naming the configured sources."""
        return f'unknown source {name!r}; configured: {self.names_text()}'

    def add(self, name: str, t_ns: int, p, q, frame_id: str | None = None,
            child_frame_id: str | None = None, now_ns: int = 0) -> AddResult:
        """:meth:`SourceState.add` on source ``name``, noting the time of a kept sample."""
        result = self._states[name].add(t_ns, p, q, frame_id, child_frame_id, now_ns)
        if result.accepted:
            self._last_sample_s[name] = time.monotonic()
        return result

    def seconds_since_sample(self, name: str) -> float:
        """Steady-clock seconds since source ``name`` last kept a sample (inf: never)."""
        last = self._last_sample_s.get(name)
        return time.monotonic() - last if last is not None else math.inf

    def clear(self) -> None:
        """Forget every sample of every source (reset, or the clock jumped back)."""
        for state in self._states.values():
            state.clear()
        self._last_sample_s.clear()

    def set_limits(self, limits: tp.SampleLimits) -> None:
        """Give every source the node's bounds on stamps and positions."""
        for state in self._states.values():
            state.limits = limits

    def query(self, name: str, t_ns, method: str | None = None,
              with_twist: bool = False) -> QueryResult:
        """
        Poses of source ``name`` at ``t_ns``: :meth:`SourceState.query`, with the message.

        The result's ``message`` is ``''`` when every stamp is ``OK``; otherwise it counts the
        other statuses and gives the span the held samples cover, e.g. ``'IN_GAP: 2 of 5
        stamps; held samples cover t_ns 10..20'``, then the state's own note if any.

        Raises
        ------
        KeyError
            For a name that is not configured (see :meth:`unknown_source_message`).
        PoseInterpError
            When the core refuses to build the spline.
        """
        state = self._states[name]
        result = state.query(t_ns, method, with_twist)
        not_ok = result.not_ok()
        result.message = (_status_message(state, not_ok, len(result), result.message)
                          if not_ok else '')
        return result


def _status_message(state: SourceState, not_ok: list[int], n: int, note: str) -> str:
    counts = Counter(st.status_name(c) for c in not_ok)
    held = (f'held samples cover t_ns {state.oldest_ns}..{state.newest_ns}'
            if state.newest_ns is not None else 'no samples held')
    message = (', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))
               + f' of {n} stamps; {held}')
    return f'{message}; {note}' if note else message
