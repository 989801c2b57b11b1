"""
The state of one pose source in the node: its ``PoseSpline`` (the sample store), drops by reason.

No rclpy here: the node's callbacks hand plain numbers to :class:`SourceState`, which applies the
node's rules (frames, duplicate and out-of-order stamps, backward jumps, the window) and keeps
the samples in the core's ``PoseSpline``, which validates and stores them and answers queries.
Keeping this free of ROS lets its rules be tested without DDS. :class:`SourceStore` holds
the node's sources by name; every part of the node asks it, and only it, for poses.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
import math
import time
from typing import Any, Callable

import numpy as np

from pose_interp.config import VIEW_SOURCE_TYPES, SourceConfig
from pose_interp.core import status as st
from pose_interp.core.errors import (
    InvalidCovarianceError,
    InvalidPositionError,
    InvalidQuaternionError,
    PoseInterpError,
    ShapeError,
)
from pose_interp.core.samples import (
    COVARIANCE_INVALID,
    COVARIANCE_UNKNOWN,
    NS_PER_S,
    check_pose,
)
import pose_interp.time_policy as tp

# A step back larger than this may start a restart run (pose_interp.time_policy decides);
# smaller steps back are out-of-order samples and are dropped.
BACKWARD_JUMP_NS = tp.RESTART_JUMP_NS
# Samples are trimmed in steps: only when the oldest is this fraction of the window past it, so
# that the core's trim runs rarely.
TRIM_SLACK_FRACTION = 0.1
# The core needs at least this many samples to build a spline.
MIN_SPLINE_SAMPLES = 2
# The node's own choice of path for short requests (``node.py`` imports it); the core answers a
# scalar stamp on its scalar path by itself, so nothing here branches on it.
SCALAR_PATH_MAX_STAMPS = 4
# Derived splines (another method than the source's) kept per source.
MAX_DERIVED_SPLINES = 4

# Every stamp the node holds fits a builtin_interfaces/Time (int32 seconds), which its outputs
# carry: only a source's time offset can take a message's stamp outside.
MIN_STAMP_NS = -(2**31) * NS_PER_S
MAX_STAMP_NS = 2**31 * NS_PER_S - 1

DROP_NON_FINITE_POSITION = 'non_finite_position'
DROP_BAD_QUATERNION = 'bad_quaternion'
DROP_DUPLICATE_STAMP = 'duplicate_stamp'
DROP_OUT_OF_ORDER = tp.DROP_OUT_OF_ORDER
DROP_FRAME_MISMATCH = 'frame_mismatch'
DROP_REJECTED_BY_CORE = 'rejected_by_core'
DROP_STAMP_OUT_OF_RANGE = 'stamp_out_of_range'
DROP_REASONS = (
    DROP_NON_FINITE_POSITION, DROP_BAD_QUATERNION, DROP_DUPLICATE_STAMP, DROP_OUT_OF_ORDER,
    DROP_FRAME_MISMATCH, DROP_REJECTED_BY_CORE, DROP_STAMP_OUT_OF_RANGE,
    *tp.POLICY_DROP_REASONS,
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

    ``p`` (M, 3), ``q`` (M, 4), ``status`` (M,) uint8, twists ``v``, ``w`` (M, 3) or None,
    ``cov`` (M, 6, 6) pose covariances when asked (``with_covariance``; NaN where there is
    none) or None, and a ``message`` (why stamps got no pose, or ``''``); :meth:`rows` gives the
    same values per stamp as plain tuples. A result holds the form its path computed (arrays for
    many stamps, rows for a few, see :meth:`SourceState.query`) and makes the other only when
    asked: a service that turns each row into a message never builds arrays only to unpack them
    again.
    """

    def __init__(self, p: np.ndarray, q: np.ndarray, status: np.ndarray,
                 v: np.ndarray | None = None, w: np.ndarray | None = None,
                 message: str = '') -> None:
        self._arrays: list | None = [p, q, status, v, w]
        self._rows: list[tuple] | None = None
        self._with_twist = v is not None and w is not None
        self.message = message
        #: pose covariances (M, 6, 6) in ROS order, NaN where none; None when not asked
        self.cov: np.ndarray | None = None

    @classmethod
    def from_rows(cls, rows: list[tuple], message: str = '',
                  with_twist: bool = False) -> QueryResult:
        """A result from ``(p, q, status, v, w)`` rows (``v``, ``w`` None without twists)."""
        result = cls.__new__(cls)
        result._arrays = None
        result._rows = rows
        result._with_twist = with_twist
        result.message = message
        result.cov = None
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


class SourceState:
    """
    Samples of one source, validated, windowed and interpolated.

    Every stamp it holds, takes and answers is on the node's clock: a sample's own stamp plus
    the source's ``time_offset_s`` (added in :meth:`add`).

    Parameters
    ----------
    config : SourceConfig
        The source's configuration (validated). Change it with :meth:`reconfigure`.
    limits : SampleLimits, optional
        The node's bounds on stamps and positions (:mod:`pose_interp.time_policy`).
    """

    def __init__(self, config: SourceConfig, limits: tp.SampleLimits | None = None) -> None:
        self.config = config
        self.limits = limits or tp.SampleLimits()
        self.policy = tp.StampPolicy()
        self._offset_ns = config.time_offset_ns
        self.drops: Counter[str] = Counter()
        #: covariances not kept, by reason (``core.samples.COVARIANCE_REASONS``): their samples
        #: were kept without one, so these are not drops
        self.covariance_refused: Counter[str] = Counter()
        # covariances of samples the stamp policy holds back, by stamp
        self._held_cov: dict[int, Any] = {}
        self.received = 0
        #: steady-clock time of the last sample that reached :meth:`add` (held ones too)
        self.arrived_s = -math.inf
        self.clears = 0
        self.core_error = ''
        self.parent_frame = config.parent_frame
        self.child_frame = config.child_frame
        self._static: tuple[int, np.ndarray, np.ndarray] | None = None
        # The store: every held sample, validated, and the source's own curve over them.
        self._spline = self._new_spline()
        self._derived: dict[str, tuple[int, Any]] = {}  # method -> (version, spline)
        self._version = 0

    def _new_spline(self, t_ns=(), p_xyz=(), q_xyzw=(), method: str | None = None,
                    covariance=None):
        method = method or self.config.method
        return _pose_spline_class()(t_ns, p_xyz, q_xyzw, method=method, covariance=covariance,
                                    **self.config.spline_options(method))

    # ----------------------------------------------------------------------------------------
    # Input

    def add(self, t_ns: int, p: tuple[float, float, float], q: tuple[float, float, float, float],
            frame_id: str | None = None, child_frame_id: str | None = None,
            now_ns: int = 0, clock: Callable[[], int] | None = None,
            covariance=None) -> AddResult:
        """
        Validate one sample and keep it, or say why not (:mod:`pose_interp.time_policy`).

        Parameters
        ----------
        t_ns : int
            The sample's own stamp (ns); held at ``t_ns`` + the source's time offset, and named
            so (on the node's clock) in the drop details below.
        p : 3 floats
            Position (m).
        q : 4 floats
            Orientation, (x, y, z, w); normalised by the core when within its tolerance.
        frame_id, child_frame_id : str or None
            The message's frames; ``None`` where the message type has none.
        now_ns : int
            The node's clock, for the ahead-of-clock check (0: unknown, not checked); with
            ``clock``, a recent reading of it, no later than the clock now.
        clock : callable, optional
            Reads the clock afresh; asked only when the sample looks ahead of ``now_ns``.
        covariance : 36 floats (row-major) or (6, 6), optional
            The pose's covariance in ROS order, for the message types that carry one. Kept with
            the sample; one the core cannot use (``core.samples.check_covariance``: all zeros
            or -1 first, NaN, asymmetric, not PSD) is counted in ``covariance_refused`` by
            reason and the sample is kept without it.

        Returns
        -------
        AddResult
        """
        self.received += 1
        self.arrived_s = time.monotonic()
        t_ns += self._offset_ns
        if not MIN_STAMP_NS <= t_ns <= MAX_STAMP_NS:
            return self._drop(DROP_STAMP_OUT_OF_RANGE,
                              f'stamp t_ns={t_ns} (its own {t_ns - self._offset_ns} + '
                              f'{self.config.name}.time_offset_s={self.config.time_offset_s!r}) '
                              f'does not fit a ROS Time')
        bad = self._bad_values(t_ns, p, q, '')
        if bad is not None:
            return bad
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
        t_ns = int(t_ns)
        spline = self._spline
        n = spline.n_samples
        step_ns = spline.span_ns // (n - 1) if n > 1 else 0
        verdict = self.policy.admit(t_ns, p, q, spline.end_ns, self.config.window_ns, now_ns,
                                    self.limits, step_ns, clock)
        return self._apply(verdict, t_ns, p, q, covariance)

    def _apply(self, verdict: tp.Verdict, t_ns: int, p, q, covariance=None) -> AddResult:
        """Carry out the stamp policy's verdict (:mod:`pose_interp.time_policy`)."""
        for reason, _ in verdict.late_drops:
            self.drops[reason] += 1
        action = verdict.action
        if action == tp.DROP:
            self._forget_held_cov()
            return self._drop(verdict.reason, verdict.detail)
        if action == tp.HOLD:
            if covariance is not None:
                self._held_cov[t_ns] = covariance
            self._forget_held_cov()
            return AddResult(False, held=True)
        if action in (tp.RESTART, tp.KEEP_ALL):
            last = self._spline.end_ns
            covs = self._held_cov
            self._held_cov = {}
            if covariance is not None:
                covs[t_ns] = covariance
            if action == tp.RESTART:
                self.clear(forget_frames=False)
            kept = 0
            refused = None
            for t, pi, qi in verdict.samples:
                drop = self._keep(t, pi, qi, covs.get(t))
                if drop is None:
                    kept += 1
                else:
                    refused = drop
            if not kept:
                return refused
            if action == tp.KEEP_ALL:
                return AddResult(True, kept=kept)
            return AddResult(True, cleared=True, kept=kept,
                             detail=f'{verdict.detail}; newest was {last}')
        last = self._spline.end_ns
        if last is not None:
            if t_ns == last:
                return self._drop(DROP_DUPLICATE_STAMP, f'stamp t_ns={t_ns} repeated')
            if t_ns < last:
                reason = (tp.DROP_TOO_OLD if last - t_ns > self.config.window_ns
                          else DROP_OUT_OF_ORDER)
                return self._drop(reason, f'stamp t_ns={t_ns} is {(last - t_ns) / NS_PER_S:.6f}'
                                  f' s older than the newest ({last})')
        self._forget_held_cov()
        refused = self._keep(t_ns, p, q, covariance)
        return refused if refused is not None else AddResult(True)

    def _forget_held_cov(self) -> None:
        """Let go of held covariances once the policy holds no sample (given up or kept)."""
        if self._held_cov and not self.policy.held:
            self._held_cov.clear()

    def settle_held(self) -> int:
        """
        Settle the samples held back when none came after them (:meth:`StampPolicy.settle`).

        Returns
        -------
        int
            How many were kept (the rest are counted as drops).
        """
        verdict = self.policy.settle(self._spline.end_ns, self.config.window_ns)
        for reason, _ in verdict.late_drops:
            self.drops[reason] += 1
        covs = self._held_cov
        self._held_cov = {}
        return sum(self._keep(t, p, q, covs.get(t)) is None for t, p, q in verdict.samples)

    def _keep(self, t_ns: int, p, q, covariance=None) -> AddResult | None:
        """Append one checked sample to the store and trim the window; the drop if refused."""
        try:
            if covariance is None:
                self._spline.append(int(t_ns), p, q)
            else:
                self._append_with_covariance(int(t_ns), p, q, covariance)
        except PoseInterpError as err:
            self.core_error = f'append: {err}'
            return self._drop(DROP_REJECTED_BY_CORE, f'the core refused t_ns={t_ns}: {err}')
        self._version += 1
        self._trim()
        return None

    def _append_with_covariance(self, t_ns: int, p, q, covariance) -> None:
        """
        Append a sample with its covariance; one the core refuses is counted, the sample kept.

        The core judges it (``check_covariance``, once); an unusable one raises before anything
        is added, so the sample is then appended without it.
        """
        c = covariance
        # all NaN is the core's "none" but a message's NaN entries, and all zeros or -1 first
        # are ROS's "unknown": counted here, where the core would take them silently
        if type(c) is not tuple:
            try:
                c = tuple(np.asarray(c, dtype=np.float64).ravel().tolist())
            except (TypeError, ValueError):
                c = ()  # not numbers: the core refuses it below
        if len(c) == 36 and (c[0] == -1.0 or not any(c)):
            self.covariance_refused[COVARIANCE_UNKNOWN] += 1
            self._spline.append(t_ns, p, q)
            return
        if len(c) == 36 and c[0] != c[0]:
            self.covariance_refused[COVARIANCE_INVALID] += 1
            self._spline.append(t_ns, p, q)
            return
        try:
            self._spline.append(t_ns, p, q, c)
        except (InvalidCovarianceError, ShapeError):
            # raised before the core added anything (the pose was checked before)
            self.covariance_refused[COVARIANCE_INVALID] += 1
            self._spline.append(t_ns, p, q)

    def _bad_values(self, t_ns, p, q, what: str) -> AddResult | None:
        """The drop of a sample whose values the core would refuse (``samples.check_pose``)."""
        try:
            check_pose(p, q, f' at t_ns={t_ns}')
        except InvalidPositionError:
            return self._drop(DROP_NON_FINITE_POSITION, f'{what}position {tuple(p)} at '
                              f't_ns={t_ns}')
        except (InvalidQuaternionError, ShapeError) as err:
            return self._drop(DROP_BAD_QUATERNION, f'{what}quaternion {tuple(q)}: {err}')
        return None

    def set_static(self, t_ns: int, p, q) -> AddResult:
        """Hold a static transform (from ``/tf_static``): valid at every stamp."""
        self.received += 1
        bad = self._bad_values(t_ns, p, q, 'static ')
        if bad is not None:
            return bad
        p_ok, q_ok = check_pose(p, q, '')
        self._static = (int(t_ns), np.array(p_ok), np.array(q_ok))
        self._version += 1
        return AddResult(True)

    def _drop(self, reason: str, detail: str) -> AddResult:
        self.drops[reason] += 1
        return AddResult(False, reason=reason, detail=detail)

    def time_offset_problem(self, time_offset_ns: int) -> str:
        """
        Why the held samples cannot move to a new time offset, or ``''`` when they can.

        They cannot when a moved stamp would not fit a ROS Time (the node's outputs carry them).
        """
        if self._spline.n_samples == 0:
            return ''
        delta_ns = time_offset_ns - self._offset_ns
        lo, hi = self.oldest_ns + delta_ns, self.newest_ns + delta_ns
        if MIN_STAMP_NS <= lo and hi <= MAX_STAMP_NS:
            return ''
        return (f'{self.config.name}.time_offset_s={time_offset_ns / NS_PER_S!r} would move the '
                f'held samples to t_ns {lo}..{hi}, which does not fit a ROS Time')

    def reconfigure(self, config: SourceConfig) -> int:
        """
        Take a changed configuration (validated) and rebuild the spline over the held samples.

        A changed ``time_offset_s`` moves every held sample by the change, so that the window
        stays on the node's clock and the samples still to come line up with the held ones
        (clearing instead would leave the source without data for a window's length).

        Returns
        -------
        int
            How many held samples moved (0 when the offset did not change).
        """
        delta_ns = config.time_offset_ns - self._offset_ns
        self.config = config
        self._offset_ns = config.time_offset_ns
        if delta_ns:
            self.policy.reset()  # samples held back are on the old clock: let them go
        self.rebuild(delta_ns)
        # 0 as well when the move failed and the samples were dropped (``core_error`` says so)
        return self._spline.n_samples if delta_ns else 0

    def rebuild(self, shift_ns: int = 0) -> None:
        """
        Rebuild the spline over the held samples (the configuration changed).

        Parameters
        ----------
        shift_ns : int
            Added to every held stamp first (a changed time offset).
        """
        t, p, q, c = self._spline.samples(with_covariance=True)
        try:
            self._spline = self._new_spline(t + shift_ns, p, q, covariance=c)
            self.core_error = ''
        except PoseInterpError as err:
            if shift_ns:
                # The old curve is on the old clock: serving it would answer at wrong stamps.
                self.clear(forget_frames=False)
                self.core_error = (f'build: {err}; the {t.shape[0]} held samples could not be '
                                   f'moved to the new time offset and were dropped')
            else:
                # Keep serving from the old curve rather than lose the samples; say why.
                self.core_error = f'build: {err}'
        self._derived.clear()
        self._version += 1
        self._trim()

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
        self._held_cov.clear()
        self._spline = self._new_spline()
        self._static = None
        self._derived.clear()
        self._version += 1
        self.clears += 1
        self.core_error = ''

    # ----------------------------------------------------------------------------------------
    # State

    def __len__(self) -> int:
        return self._spline.n_samples + (1 if self._static is not None else 0)

    @property
    def is_static(self) -> bool:
        """True when the source holds a static transform."""
        return self._static is not None and self._spline.n_samples == 0

    @property
    def newest_ns(self) -> int | None:
        """Stamp of the newest sample, or None."""
        return self._spline.end_ns

    @property
    def oldest_ns(self) -> int | None:
        """Stamp of the oldest held sample, or None."""
        return self._spline.start_ns

    @property
    def nbytes(self) -> int:
        """Bytes the source holds: its store (buffer capacity and segments), derived splines."""
        return self._spline.nbytes + sum(spline.nbytes for _, spline in self._derived.values())

    def window_span_s(self) -> float:
        """Seconds between the oldest and the newest held sample."""
        return self._spline.span_ns / NS_PER_S

    @property
    def curve(self):
        """The store's own ``PoseSpline`` (any number of samples): what a frame graph holds."""
        return self._spline

    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the held samples ``(t_ns, p, q)`` (quaternions sign-continuous)."""
        return self._spline.samples()

    @property
    def has_covariance(self) -> bool:
        """Whether the held samples came with covariances (some may have none: NaN rows)."""
        return self._spline.has_covariance

    def covariances(self) -> np.ndarray:
        """Covariances of the held samples ``(N, 6, 6)`` (copy), NaN where a sample has none."""
        return self._spline.covariance

    def samples_between(self, start_ns: int, end_ns: int):
        """Copies of the held samples with ``start_ns <= t <= end_ns``."""
        return self._spline.samples(start_ns, end_ns)

    # ----------------------------------------------------------------------------------------
    # Spline upkeep

    def _trim(self) -> None:
        """Drop samples older than the window (in steps of ``TRIM_SLACK_FRACTION``)."""
        spline = self._spline
        n = spline.n_samples
        if n <= MIN_SPLINE_SAMPLES:
            return
        newest, oldest = spline.end_ns, spline.start_ns
        window_ns = self.config.window_ns
        slack_ns = int(window_ns * TRIM_SLACK_FRACTION)
        if oldest >= newest - window_ns - slack_ns:
            return
        # Keep the first sample inside the window, and at least MIN_SPLINE_SAMPLES.
        t, _, _ = spline.samples(newest - window_ns)
        keep_from = int(t[0]) if t.shape[0] >= MIN_SPLINE_SAMPLES else None
        if keep_from is None:
            t, _, _ = spline.samples()
            keep_from = int(t[-MIN_SPLINE_SAMPLES])
        try:
            spline.trim(keep_from)
        except PoseInterpError as err:
            self.core_error = f'trim: {err}'
            t, p, q, c = spline.samples(keep_from, with_covariance=True)
            self._spline = self._new_spline(t, p, q, covariance=c)
        self._derived.clear()

    def spline(self, method: str | None = None):
        """
        The spline over the held samples, or None with too few samples.

        Parameters
        ----------
        method : str or None
            None: the source's method, the store itself. Another method: a spline built from the
            held samples and cached until the next sample.

        Raises
        ------
        PoseInterpError
            When the core refuses to build it.
        """
        if self._spline.n_samples < MIN_SPLINE_SAMPLES:
            return None
        method = method or self.config.method
        if method == self._spline.method:
            return self._spline
        cached = self._derived.get(method)
        if cached is not None and cached[0] == self._version:
            return cached[1]
        t, p, q, c = self._spline.samples(with_covariance=True)
        spline = self._new_spline(t, p, q, method=method, covariance=c)
        if len(self._derived) >= MAX_DERIVED_SPLINES:
            self._derived.clear()
        self._derived[method] = (self._version, spline)
        return spline

    def _no_data_message(self) -> str:
        return (f'source {self.config.name!r} holds {self._spline.n_samples} sample(s); at '
                f'least {MIN_SPLINE_SAMPLES} are needed')

    def query(self, t_ns: np.ndarray, method: str | None = None,
              with_twist: bool = False, with_covariance: bool = False) -> QueryResult:
        """
        Poses (and twists, covariances) at ``t_ns`` with their statuses.

        Rows whose status gives no pose are NaN, never invented.

        Parameters
        ----------
        t_ns : numpy.ndarray of int64, shape (M,)
        method : str or None
        with_twist : bool
        with_covariance : bool
            Also fill ``QueryResult.cov`` (M, 6, 6): the core's ``with_covariance`` answer, NaN
            where there is none (a source without covariances, a static transform, no pose).

        Returns
        -------
        QueryResult
        """
        result = self._query(t_ns, method, with_twist)
        if with_covariance:
            result.cov = self._covariance_at(np.asarray(t_ns, dtype=np.int64).reshape(-1),
                                             method)
        return result

    def _covariance_at(self, t_ns: np.ndarray, method: str | None) -> np.ndarray:
        if self.is_static:
            return np.full((t_ns.shape[0], 6, 6), np.nan)
        spline = self.spline(method)
        if spline is None:
            return np.full((t_ns.shape[0], 6, 6), np.nan)
        if t_ns.shape[0] <= SCALAR_PATH_MAX_STAMPS:
            # the core's scalar path, as for the poses (the covariances alone: the poses are
            # the query's already)
            return np.array([spline.covariance_at(t) for t in t_ns.tolist()]).reshape(-1, 6, 6)
        return spline.covariance_at(t_ns)

    def _query(self, t_ns: np.ndarray, method: str | None = None,
               with_twist: bool = False) -> QueryResult:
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
                                 message=self._no_data_message())
            if with_twist:
                result.v, result.w = nan_p.copy(), nan_p.copy()
            return result
        p, q, status = spline(t_ns, with_status=True)
        result = QueryResult(p, q, status.astype(np.uint8))
        if with_twist:
            result.v, result.w = spline(t_ns, 1)
        return result

    def pose_rows(self, stamps: list[int], method: str | None = None,
                  with_twist: bool = False) -> tuple[list[tuple], str]:
        """
        ``query`` as plain-Python rows ``(p, q, status, v, w)`` and a message, one per stamp.

        Each stamp is asked of the core as a scalar (``PoseSpline.pose_at``), so the core's
        scalar path answers it; ``v``, ``w`` are None without ``with_twist``. For one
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
                    self._no_data_message())
        rows = []
        for t in stamps:
            p, q, status = spline.pose_at(t)
            v = w = None
            if with_twist:
                v, w = spline(int(t), 1)
                v, w = tuple(v.tolist()), tuple(w.tolist())
            rows.append((p, q, status, v, w))
        return rows, ''

    def covers(self, t_ns: int) -> bool:
        """True when ``t_ns`` lies within the held samples (so it can be interpolated now)."""
        if self.is_static:
            return True
        spline = self._spline
        return (spline.n_samples >= MIN_SPLINE_SAMPLES and spline.start_ns <= t_ns
                <= spline.end_ns)

    def status_text(self) -> str:
        """One line about the source for messages."""
        if self.is_static:
            return f'{self.config.name}: static transform'
        return (f'{self.config.name}: {self._spline.n_samples} samples over '
                f'{self.window_span_s():.3f} s, newest t_ns={self._spline.end_ns}')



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
    views : callable, optional
        ``views(configs, states)`` builds what answers the ``TF`` and ``chain`` sources (the
        node passes :func:`pose_interp.frame_views.views_factory`); ``states`` are the topic
        sources' states. Required when such sources are configured.
    limits : SampleLimits, optional
        The node's bounds on stamps and positions, for every topic source (TF edges keep the
        defaults: :mod:`pose_interp.time_policy`).

    Attributes
    ----------
    frames : FrameViews or None
        The TF tree and the ``TF`` and ``chain`` sources, which are views of frame chains
        (:mod:`pose_interp.frame_views`); their entries here are its ``ViewState``.
    """

    def __init__(self, configs: Iterable[SourceConfig], views=None,
                 limits: tp.SampleLimits | None = None) -> None:
        configs = tuple(configs)
        self._states: dict[str, Any] = {c.name: SourceState(c, limits) for c in configs
                                        if c.type not in VIEW_SOURCE_TYPES}
        self.frames = None
        if views is not None:
            self.frames = views(configs, dict(self._states))
            # in configuration order
            views_by_name = self.frames.views
            self._states = {c.name: views_by_name[c.name] if c.name in views_by_name
                            else self._states[c.name] for c in configs}
        elif len(self._states) < len(configs):
            raise ValueError('TF and chain sources need the views argument (frame_views)')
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
            child_frame_id: str | None = None, now_ns: int = 0,
            clock: Callable[[], int] | None = None, covariance=None) -> AddResult:
        """:meth:`SourceState.add` on source ``name``, noting the time of a kept sample."""
        result = self._states[name].add(t_ns, p, q, frame_id, child_frame_id, now_ns, clock,
                                        covariance)
        if result.accepted:
            self._last_sample_s[name] = time.monotonic()
        return result

    def seconds_since_sample(self, name: str) -> float:
        """Steady-clock seconds since source ``name`` last kept a sample (inf: never)."""
        view = self.frames.views.get(name) if self.frames is not None else None
        if view is not None:
            return view.seconds_since_sample(self)
        last = self._last_sample_s.get(name)
        return time.monotonic() - last if last is not None else math.inf

    def settle_quiet(self, quiet_s: float = tp.SETTLE_AFTER_S,
                     now_s: float | None = None) -> list[tuple[str, int]]:
        """
        Settle the held-back samples of every topic source silent for ``quiet_s`` (steady s).

        Returns
        -------
        list of (str, int)
            The sources that kept samples so, and how many each.
        """
        now_s = time.monotonic() if now_s is None else now_s
        kept = []
        for name, state in self._states.items():
            if (isinstance(state, SourceState) and state.policy.held
                    and now_s - state.arrived_s >= quiet_s):
                n = state.settle_held()
                if n:
                    self._last_sample_s[name] = now_s
                    kept.append((name, n))
        return kept

    def clear(self) -> None:
        """Forget every sample of every source (reset, or the clock jumped back)."""
        for state in self._states.values():
            state.clear()
        self._last_sample_s.clear()
        if self.frames is not None:
            self.frames.clear()

    def set_limits(self, limits: tp.SampleLimits) -> None:
        """Give every topic source the node's bounds on stamps and positions."""
        for state in self._states.values():
            if isinstance(state, SourceState):
                state.limits = limits

    def query(self, name: str, t_ns, method: str | None = None,
              with_twist: bool = False, with_covariance: bool = False) -> QueryResult:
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
            When the core refuses to build the spline; for a ``TF`` or ``chain`` source, a
            ``FrameError`` (unknown or disconnected frames, two parents, a cycle).
        """
        state = self._states[name]
        view = self.frames is not None and name in self.frames.views
        if view:
            # a view's message names the edges that limited it; a chain composes its links'
            # covariances (TF carries none: NaN)
            return state.query(t_ns, method, with_twist, with_covariance)
        result = state.query(t_ns, method, with_twist, with_covariance)
        not_ok = result.not_ok()
        result.message = (status_message(state, not_ok, len(result), result.message)
                          if not_ok else '')
        return result


def status_message(state: SourceState, not_ok: list[int], n: int, note: str) -> str:
    """Count the ``not_ok`` statuses of ``n`` stamps and give the span ``state`` holds."""
    counts = Counter(st.status_name(c) for c in not_ok)
    held = (f'held samples cover t_ns {state.oldest_ns}..{state.newest_ns}'
            if state.newest_ns is not None else 'no samples held')
    message = (', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))
               + f' of {n} stamps; {held}')
    return f'{message}; {note}' if note else message
