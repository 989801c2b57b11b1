"""
``PoseSpline``: poses at any stamp from timestamped samples, with gaps, statuses and appends.

The class owns everything that is not a method's curve: validation, the time origin, splitting
the samples into runs at dropouts, per-stamp statuses, extrapolation, derivative frames, appends
and trims. Each run of two or more samples is handed to one ``Segment`` of the configured method
(``pose_interp.core.methods``).

Time
    Stamps are int64 nanoseconds at the interface. Internally a segment sees float seconds
    relative to ``origin_ns``, the stamp of the first sample the spline ever held (kept through
    trims, so appends and trims never shift the numerics); float seconds are exact to the
    nanosecond for 104 days from the origin.

Runs and gaps (``max_gap_s``)
    A bracket (two consecutive samples) longer than ``max_gap_s`` is a dropout: stamps strictly
    inside it are ``IN_GAP`` (NaN rows; no pose is invented across it) and each side is its own
    run with its own curve. When ``max_gap_s`` is not given, it is ``DEFAULT_GAP_FACTOR`` (10)
    times the median spacing of the first ``GAP_ESTIMATE_SAMPLES`` (64) samples ever held. The
    threshold is therefore a function of the first 64 samples only: until 64 have been seen,
    every append recomputes it and, if it changed, rebuilds the runs (cheap at that size); then
    it is frozen for the life of the spline, trims included. This is what makes a
    spline built by appends equal one built in one batch from the same samples. With fewer than
    two samples there is no spacing and no gap.

Bridges (``bridge_gap_s``)
    A bracket longer than ``bridge_gap_s`` but not longer than ``max_gap_s`` (a short dropout)
    is *bridged*: the curves stop on each side of it and the stamps inside it get lerp + slerp
    between its two samples (status OK, constant velocity, zero acceleration). A cubic spanning
    such a bracket is a guess about unseen motion and overshoots: on recordings with short mocap
    dropouts (TUM fr2_desk) it is worse than lerp+slerp in those brackets, enough to make the
    whole recording worse; bridged, the spline is better than lerp+slerp again
    (``benchmarks/bench_accuracy.py`` measures both). The default is ``DEFAULT_BRIDGE_FACTOR``
    (3) times the median spacing, estimated and frozen like the gap threshold; regular sources
    never reach it.
    ``bridge_gap_s=math.inf`` turns bridging off.

Single-sample runs (``single_sample_runs``)
    ``'exact'`` (default): the pose exists at exactly that stamp (status OK) and nowhere around
    it; ``'drop'``: the sample is ignored (its stamp is IN_GAP, or treated as outside at the
    ends).

Statuses (``pose_interp.core.status``), per stamp
    ``OK`` inside a run; ``IN_GAP`` between runs; before the first or after the last sample,
    ``EXTRAPOLATED`` when the policy allows it within ``max_extrapolation_s`` and ``OUT_OF_RANGE``
    otherwise; ``NO_DATA`` when the spline holds no sample. Only OK and EXTRAPOLATED stamps get a
    pose; the others are NaN rows.

Extrapolation (``extrapolation``, ``max_extrapolation_s``)
    ``'none'`` (default): nothing outside the samples. ``'hold'``: the end sample's pose, zero
    velocity. ``'linear'``: constant velocity from the curve's end derivatives
    (``p + v dt``, ``q * exp(omega_body dt)``), zero acceleration. Both only within
    ``max_extrapolation_s`` (default ``DEFAULT_MAX_EXTRAPOLATION_S`` = 0.1 s) of the end sample.

Covariances (``covariance=``, ``with_covariance=True``)
    6x6 in ROS order, the error ``[p_true - p, log(R_true R^T)]`` (``pose_interp.core.
    covariance``). Kept per sample (NaN: none) from the first one given; asked with
    ``spline(t, with_covariance=True)``: inside a run the segment's ``Segment.covariance``
    (first order through the bracket's two samples unless the method knows better), in a bridged
    bracket lerp + slerp's, extrapolated the covariance at the end sample (``'linear'`` adds no
    velocity uncertainty), NaN at stamps neither OK nor EXTRAPOLATED.

Derivative frames (``frame=`` of ``velocity``/``acceleration``)
    For the pose ``q_parent_child``, ``p_parent_child``: ``'parent'`` (default) gives the linear
    velocity/acceleration of the child origin and the angular velocity/acceleration, all in parent
    coordinates; ``'child'`` gives the same two vectors expressed in child coordinates
    (``R^T v``, ``R^T omega`` with ``R^T dR/dt = hat(omega_child)``; the linear acceleration is
    ``R^T a``, the parent-frame acceleration in child coordinates, not the derivative of the
    child-frame velocity).
"""

from __future__ import annotations

from bisect import bisect_right
import math

import numpy as np

from pose_interp.core import so3
from pose_interp.core.covariance import bracket_covariance, nan_covariances
from pose_interp.core.errors import (
    ConfigError,
    InvalidCovarianceError,
    InvalidPositionError,
    NonMonotonicTimeError,
    ShapeError,
)
from pose_interp.core.methods import DEFAULT_METHOD, segment_class
from pose_interp.core.samples import (
    COVARIANCE_INVALID,
    COVARIANCE_PSD_RTOL,
    COVARIANCE_SYMMETRY_RTOL,
    MAX_SPAN_NS,
    NS_PER_S,
    SINGLE_SAMPLE_RUN_DEFAULT,
    SINGLE_SAMPLE_RUN_POLICIES,
    SampleBuffer,
    check_pose,
    check_shapes,
    check_span_ns,
    covariance_problem,
    spacing_threshold_ns,
    stamp_distance_ns,
    symmetric_flat,
)
from pose_interp.core.status import EXTRAPOLATED, IN_GAP, NO_DATA, OK, OUT_OF_RANGE

#: The default gap threshold is this many times the median sample spacing.
DEFAULT_GAP_FACTOR = 10.0
#: The default bridge threshold is this many times the median sample spacing.
DEFAULT_BRIDGE_FACTOR = 3.0
#: How the defaults read in parameter descriptions and help texts.
DEFAULT_GAP_TEXT = f'{DEFAULT_GAP_FACTOR:g}x the median spacing'
DEFAULT_BRIDGE_TEXT = f'{DEFAULT_BRIDGE_FACTOR:g}x the median spacing'
#: The default gap threshold is estimated from (at most) this many first samples, then frozen.
GAP_ESTIMATE_SAMPLES = 64
#: Extrapolation policies.
EXTRAPOLATION_POLICIES = ('none', 'hold', 'linear')
DEFAULT_EXTRAPOLATION = 'none'
#: How far (s) past the end samples 'hold' and 'linear' may extrapolate by default.
DEFAULT_MAX_EXTRAPOLATION_S = 0.1
#: Derivative frames accepted by ``velocity``/``acceleration``.
FRAMES = ('parent', 'child')
#: Derivative orders accepted by ``PoseSpline.__call__``: pose, velocity, acceleration.
ORDERS = (0, 1, 2)
#: Appending a batch larger than this fraction of the last run rebuilds that run in one solve
#: instead of appending sample by sample (same result within the methods' append tolerance).
BATCH_REBUILD_FRACTION = 0.25


# The columns of a spline's sample buffer; 'c' (covariances, NaN for none) is added when the
# first covariance is given, so that a source without covariances pays nothing for it.
_SAMPLE_COLUMNS = {'t': ((), np.int64), 'p': ((3,), np.float64), 'q': ((4,), np.float64)}
# Rows of 36 (row-major; ``_c`` views them as 6x6): a message's 36 doubles are stored as they
# come, without an array made for them.
_COV_COLUMN = ('c', (36,), np.float64, np.nan)
# "No covariance" for one sample (copied into the buffer).
_NO_COV = (math.nan,) * 36


class _Run:
    """Samples ``[lo, hi)`` of the buffers (absolute indices) and their segment (None if 1)."""

    __slots__ = ('lo', 'hi', 'seg')

    def __init__(self, lo: int, hi: int, seg):
        self.lo = lo
        self.hi = hi
        self.seg = seg


class PoseSpline:
    """
    Interpolated poses ``(p_parent_child, q_parent_child)`` at any int64 nanosecond stamp.

    Parameters
    ----------
    t_ns : array_like of int, shape (N,)
        Strictly increasing stamps (int64 nanoseconds). ``N = 0`` gives an empty spline (every
        stamp NO_DATA) that ``append`` can fill. Use ``pose_interp.core.samples.clean_samples``
        first for unsorted or duplicated input.
    p_xyz : array_like, shape (N, 3)
        Positions of the child frame in the parent frame (m), finite.
    q_xyzw : array_like, shape (N, 4)
        Quaternions ``q_parent_child``; any sign, norms within ``so3.QUAT_NORM_TOLERANCE`` of 1
        (normalised here).
    method : str
        An interpolation method (``pose_interp.core.methods.known_methods()``); default
        ``'spline'``.
    covariance : array_like, shape (N, 6, 6) or (N, 36), optional
        The samples' pose covariances in ROS order (``pose_interp.core.covariance``); an
        all-NaN row: that sample has none; all zeros or a first element of -1 (ROS's
        "unknown"/"ignore") count as none too. ``spline(t, with_covariance=True)`` answers with
        covariances propagated from them (``Segment.covariance``).
    max_gap_s : float, optional
        Brackets longer than this are dropouts (see the module notes for the default).
    bridge_gap_s : float, optional
        Brackets longer than this (and not dropouts) are bridged by lerp + slerp (module notes);
        ``math.inf``: never.
    extrapolation : {'none', 'hold', 'linear'}
    max_extrapolation_s : float
        Default ``DEFAULT_MAX_EXTRAPOLATION_S``.
    single_sample_runs : {'exact', 'drop'}
    **method_options
        Passed to the method's segments (for example ``knot_spacing_r_s``, ``order``).

    Raises
    ------
    NonMonotonicTimeError
        If a stamp is not greater than the previous one (names the index and both stamps).
    InvalidPositionError, InvalidQuaternionError, ShapeError, ConfigError
        On bad rows (named by index and value), shapes or options.
    InvalidCovarianceError
        For a covariance with NaN or inf entries (not all NaN), not symmetric or not positive
        semi-definite (``samples.check_covariance``), named by index.
    """

    def __init__(self, t_ns=(), p_xyz=(), q_xyzw=(), method: str = DEFAULT_METHOD, *,
                 covariance=None, max_gap_s: float | None = None,
                 bridge_gap_s: float | None = None,
                 extrapolation: str = DEFAULT_EXTRAPOLATION,
                 max_extrapolation_s: float = DEFAULT_MAX_EXTRAPOLATION_S,
                 single_sample_runs: str = SINGLE_SAMPLE_RUN_DEFAULT, **method_options):
        self._method = method
        self._segment_cls = segment_class(method)
        self._method_options = dict(method_options)
        self._max_gap_ns = None
        self._bridge_ns = None
        if max_gap_s is not None:
            # no two samples are farther apart than MAX_SPAN_NS: a longer gap is the same as it
            # (and 1e300 s would overflow the int)
            self._max_gap_ns = int(min(round(_positive_float('max_gap_s', max_gap_s) * NS_PER_S,
                                             0), MAX_SPAN_NS))
        if bridge_gap_s is not None:
            bridge = float(bridge_gap_s) if bridge_gap_s == math.inf else _positive_float(
                'bridge_gap_s', bridge_gap_s)
            self._bridge_ns = math.inf if bridge == math.inf else int(min(
                round(bridge * NS_PER_S, 0), MAX_SPAN_NS))
        self._gap_explicit = max_gap_s is not None
        self._bridge_explicit = bridge_gap_s is not None
        self._gap_frozen = self._gap_explicit and self._bridge_explicit
        if extrapolation not in EXTRAPOLATION_POLICIES:
            raise ConfigError(
                f'extrapolation must be one of {EXTRAPOLATION_POLICIES}, got {extrapolation!r}')
        self._extrapolation = extrapolation
        max_extrap_s = _positive_float('max_extrapolation_s', max_extrapolation_s,
                                       allow_zero=True)
        if max_extrap_s * NS_PER_S > MAX_SPAN_NS:
            # beyond it, the extrapolated stamp's distance to the end sample would not fit int64
            raise ConfigError(f'max_extrapolation_s must be at most {MAX_SPAN_NS / NS_PER_S:.6g} '
                              f's (int64 nanoseconds), got {max_extrapolation_s!r}')
        self._max_extrap_ns = int(round(max_extrap_s * NS_PER_S))
        if single_sample_runs not in SINGLE_SAMPLE_RUN_POLICIES:
            raise ConfigError(f'single_sample_runs must be one of {SINGLE_SAMPLE_RUN_POLICIES}, '
                              f'got {single_sample_runs!r}')
        self._single = single_sample_runs

        t, p, q = check_shapes(t_ns, p_xyz, q_xyzw)
        _check_increasing(t, 0)
        if t.shape[0]:
            check_span_ns(t[0], t[-1], 'PoseSpline samples')
        _check_positions(p, 0)
        c = _covariance_rows(covariance, t.shape[0], 0)
        if q.shape[0]:
            q = so3.make_continuous(so3.normalize_xyzw(q))
        n = t.shape[0]
        self._buf = SampleBuffer(_SAMPLE_COLUMNS, capacity=2 * n)
        # A method that reads its samples in this buffer (``shares_samples``: ``spline``) holds
        # no copy of them; the buffer then keeps the rows it still reads (``first_row``) before
        # the first sample held, ``_first``.
        self._shares = getattr(self._segment_cls, 'shares_samples', False)
        self._has_cov = False
        if c is not None:
            self._add_cov_column()
            self._buf.extend(t=t, p=p, q=q, c=c.reshape(-1, 36))
        else:
            self._buf.extend(t=t, p=p, q=q)
        self._first = self._buf.lo
        self._bound_p = self._buf.arrays['p']
        self._n_seen = n
        # The first stamps ever held (trims do not touch them): the default gap threshold's data.
        self._head_ns = [int(v) for v in t[:GAP_ESTIMATE_SAMPLES]]
        self._origin_ns = int(t[0]) if n else None
        self._last_t = int(t[-1]) if n else None
        self._last_q = tuple(map(float, q[-1])) if n else None
        self._runs: list[_Run] = []
        self._run_start: list[int] = []
        self._run_end: list[int] = []
        self._update_gap()
        self._rebuild()

    # ------------------------------------------------------------------ properties

    # The sample buffer's columns and bounds (absolute row indices; runs hold such indices).
    @property
    def _t(self) -> np.ndarray:
        return self._buf.arrays['t']

    @property
    def _p(self) -> np.ndarray:
        return self._buf.arrays['p']

    @property
    def _q(self) -> np.ndarray:
        return self._buf.arrays['q']

    @property
    def _c(self) -> np.ndarray:
        """The covariance column as ``(capacity, 6, 6)`` (a view of its rows of 36)."""
        return self._buf.arrays['c'].reshape(-1, 6, 6)

    def _add_cov_column(self) -> None:
        self._buf.add_column(*_COV_COLUMN)
        self._has_cov = True

    @property
    def has_covariance(self) -> bool:
        """Whether a covariance was ever given (the buffer holds a covariance column)."""
        return self._has_cov

    @property
    def covariance(self) -> np.ndarray:
        """Covariances of the samples held, shape (N, 6, 6) (copy); NaN rows where none."""
        if not self._has_cov:
            return nan_covariances(self._hi - self._lo)
        return self._c[self._lo:self._hi].copy()

    @property
    def _lo(self) -> int:
        return self._first

    @property
    def _hi(self) -> int:
        return self._buf.hi

    @property
    def method(self) -> str:
        """The interpolation method's name."""
        return self._method

    @property
    def t_ns(self) -> np.ndarray:
        """Stamps held (int64, copy)."""
        return self._t[self._lo:self._hi].copy()

    @property
    def p_xyz(self) -> np.ndarray:
        """Positions held, shape (N, 3) (copy)."""
        return self._p[self._lo:self._hi].copy()

    @property
    def q_xyzw(self) -> np.ndarray:
        """Normalised, sign-continuous quaternions held, shape (N, 4) (copy)."""
        return self._q[self._lo:self._hi].copy()

    def samples(self, start_ns: int | None = None, end_ns: int | None = None, *,
                with_covariance: bool = False):
        """
        Copies of the held samples ``(t_ns, p_xyz, q_xyzw)`` with ``start_ns <= t <= end_ns``.

        ``None`` leaves that side open. Quaternions are the normalised, sign-continuous ones the
        curves use. ``with_covariance``: a fourth item, their covariances ``(K, 6, 6)`` (NaN
        where none), or None when the spline holds none.
        """
        t = self._t[self._lo:self._hi]
        i0 = 0 if start_ns is None else int(np.searchsorted(t, int(start_ns), side='left'))
        i1 = t.shape[0] if end_ns is None else int(np.searchsorted(t, int(end_ns),
                                                                    side='right'))
        lo, hi = self._lo + i0, self._lo + max(i0, i1)
        out = self._t[lo:hi].copy(), self._p[lo:hi].copy(), self._q[lo:hi].copy()
        if with_covariance:
            return (*out, self._c[lo:hi].copy() if self._has_cov else None)
        return out

    @property
    def nbytes(self) -> int:
        """Bytes held: the sample buffer at its whole capacity, and the runs' segments."""
        total = sum(a.nbytes for a in self._buf.arrays.values())
        return total + sum(r.seg.nbytes for r in self._runs if r.seg is not None)

    @property
    def capacity(self) -> int:
        """Rows the sample buffer has room for (held ones included)."""
        return self._buf.capacity

    @property
    def n_samples(self) -> int:
        """Number of samples held."""
        return self._hi - self._lo

    @property
    def start_ns(self) -> int | None:
        """Oldest stamp held, or None."""
        return int(self._t[self._lo]) if self._hi > self._lo else None

    @property
    def end_ns(self) -> int | None:
        """Newest stamp held, or None."""
        return self._last_t if self._hi > self._lo else None

    @property
    def span_ns(self) -> int:
        """Newest minus oldest stamp held (0 when fewer than 2)."""
        return (self._last_t - int(self._t[self._lo])) if self._hi > self._lo else 0

    @property
    def origin_ns(self) -> int | None:
        """Stamp of the first sample ever held: the float-seconds origin of the numerics."""
        return self._origin_ns

    @property
    def max_gap_s(self) -> float:
        """The gap threshold in force (inf while fewer than 2 samples set the default)."""
        return math.inf if self._max_gap_ns is None else self._max_gap_ns / NS_PER_S

    @property
    def bridge_gap_s(self) -> float:
        """The bridge threshold in force (inf: no bridging)."""
        return math.inf if self._bridge_ns is None else self._bridge_ns / NS_PER_S

    @property
    def extrapolation(self) -> str:
        return self._extrapolation

    @property
    def max_extrapolation_s(self) -> float:
        return self._max_extrap_ns / NS_PER_S

    @property
    def runs_ns(self) -> list[tuple[int, int]]:
        """
        ``(first, last)`` stamps of each stretch with a pose throughout.

        The runs, with bridged brackets joining their neighbours (dropped single-sample runs
        excluded).
        """
        spans: list[tuple[int, int]] = []
        for start, end in zip(self._run_start, self._run_end):
            if spans and (self._max_gap_ns is None or start - spans[-1][1] <= self._max_gap_ns):
                spans[-1] = (spans[-1][0], end)
            else:
                spans.append((start, end))
        return spans

    def __len__(self) -> int:
        return self.n_samples

    def __repr__(self) -> str:
        return (f'PoseSpline(method={self._method!r}, n_samples={self.n_samples}, '
                f'runs={len(self._runs)}, max_gap_s={self.max_gap_s:.6g})')

    # ------------------------------------------------------------------ building

    def _update_gap(self) -> bool:
        """Recompute the default gap and bridge thresholds; True if either changed."""
        if self._gap_frozen:
            return False
        old = (self._max_gap_ns, self._bridge_ns)
        if not self._gap_explicit:
            self._max_gap_ns = spacing_threshold_ns(self._head_ns, DEFAULT_GAP_FACTOR)
        if not self._bridge_explicit:
            self._bridge_ns = spacing_threshold_ns(self._head_ns, DEFAULT_BRIDGE_FACTOR)
        if self._n_seen >= GAP_ESTIMATE_SAMPLES:
            self._gap_frozen = True
        return (self._max_gap_ns, self._bridge_ns) != old

    def _cut_ns(self):
        """Brackets longer than this end a run (a bridge or a dropout); None: no cuts."""
        gap, bridge = self._max_gap_ns, self._bridge_ns
        if gap is None:
            return None if bridge is None or bridge == math.inf else bridge
        return gap if bridge is None or bridge == math.inf else min(gap, bridge)

    def _seconds(self, t_ns):
        return (np.asarray(t_ns, dtype=np.int64) - self._origin_ns) / NS_PER_S

    def _make_segment(self, lo: int, hi: int, prev=None):
        opts = self._method_options
        if prev is not None and getattr(self._segment_cls, 'carries_estimates', False):
            # A new run of the same source starts from the previous run's estimates (gp's noise
            # and density; the method decides when its own take over).
            opts = {**opts, 'carried': prev.carried()}
        if self._shares:
            return self._segment_cls.on_samples(self._buf, lo, hi, self._origin_ns,
                                                **self._method_options)
        t_s = self._seconds(self._t[lo:hi])
        if self._segment_cls.uses_covariance:
            cov = self._c[lo:hi].copy() if self._has_cov else None
            return self._segment_cls(t_s, self._p[lo:hi].copy(), self._q[lo:hi].copy(),
                                     covariance=cov, **opts)
        return self._segment_cls(t_s, self._p[lo:hi].copy(), self._q[lo:hi].copy(),
                                 **self._method_options)

    def _rebuild(self, from_run: int = 0) -> None:
        """Recompute runs (from run ``from_run`` on) and their segments."""
        if from_run > 0:
            del self._runs[from_run:]
            start = self._runs[-1].hi
        else:
            self._runs = []
            start = self._lo
        t = self._t[start:self._hi]
        if t.shape[0]:
            cut_ns = self._cut_ns()
            if cut_ns is None:
                cuts = np.zeros(0, dtype=np.int64)
            else:
                cuts = np.flatnonzero(np.diff(t) > cut_ns) + 1
            bounds = [0, *cuts.tolist(), t.shape[0]]
            for a, b in zip(bounds[:-1], bounds[1:]):
                lo, hi = start + a, start + b
                prev = self._runs[-1].seg if self._runs else None
                self._runs.append(_Run(lo, hi, self._make_segment(lo, hi, prev) if hi - lo >= 2
                                       else None))
        self._sync_run_lists()

    def _sync_run_lists(self) -> None:
        runs = [r for r in self._runs if r.seg is not None or self._single == 'exact']
        self._live = runs
        self._run_start = [int(self._t[r.lo]) for r in runs]
        self._run_end = [int(self._t[r.hi - 1]) for r in runs]

    # ------------------------------------------------------------------ append / trim

    def append(self, t_ns, p_xyz, q_xyzw, covariance=None) -> None:
        """
        Add newer samples, all later than the newest held.

        One sample (``t_ns`` int, ``p`` (3,), ``q`` (4,), ``covariance`` (6, 6) or 36 numbers)
        or a batch (``(K,)``, ``(K, 3)``, ``(K, 4)``, ``(K, 6, 6)``); ``covariance`` None: none
        (as the constructor's).

        O(1) amortised per sample for every method (global methods re-solve a bounded window).

        Raises
        ------
        NonMonotonicTimeError
            If a stamp is not later than the previous one; nothing is added then.
        InvalidCovarianceError
            For a covariance the constructor refuses; nothing is added then.
        """
        # a plain int first: the node's per-sample path (np.ndim costs more than the check)
        if type(t_ns) is int or np.ndim(t_ns) == 0:
            self._append_one(t_ns, p_xyz, q_xyzw, covariance)
            return
        t, p, q = check_shapes(t_ns, p_xyz, q_xyzw)
        k = t.shape[0]
        if k == 0:
            return
        base = self._n_seen
        c = _covariance_rows(covariance, k, base)
        if self._last_t is not None and int(t[0]) <= self._last_t:
            raise NonMonotonicTimeError(
                f't_ns[{base}] = {int(t[0])} is not later than t_ns[{base - 1}] = '
                f'{self._last_t}')
        _check_increasing(t, base)
        check_span_ns(self._origin_ns if self._origin_ns is not None else int(t[0]), int(t[-1]),
                      f'PoseSpline.append t_ns[{base + k - 1}]')
        _check_positions(p, base)
        q = so3.normalize_xyzw(q, name='q_xyzw')
        last_run_len = (self._runs[-1].hi - self._runs[-1].lo) if self._runs else 0
        if k <= 2 or k < BATCH_REBUILD_FRACTION * last_run_len:
            for i in range(k):
                self._append_one(int(t[i]), p[i], q[i], None if c is None else c[i])
            return
        if self._last_q is not None and float(np.dot(self._last_q, q[0])) < 0.0:
            q = -q
        q = so3.make_continuous(q)
        self._store(t, p, q, c)
        if self._update_gap() or not self._runs:
            self._rebuild()
        else:
            # Rebuild the last run (it may grow) and everything after it in one solve.
            self._rebuild(from_run=len(self._runs) - 1)

    def _shift_runs(self, shift: int) -> None:
        """
        Follow a move of the buffer's rows (after a store), if it made one.

        The rows went ``shift`` to the front, into new arrays: the runs' indices move with them
        and the segments that read the buffer are rebound.
        """
        if self._buf.arrays['p'] is self._bound_p:
            return
        self._bound_p = self._buf.arrays['p']
        self._first -= shift
        for r in self._runs:
            r.lo -= shift
            r.hi -= shift
            if self._shares and r.seg is not None:
                r.seg.rebind(shift)

    def _store(self, t, p, q, c=None) -> None:
        k = t.shape[0]
        if c is not None and not self._has_cov:
            self._add_cov_column()
        if self._has_cov:
            self._shift_runs(self._buf.extend(
                t=t, p=p, q=q, c=(nan_covariances(k) if c is None else c).reshape(k, 36)))
        else:
            self._shift_runs(self._buf.extend(t=t, p=p, q=q))
        self._n_seen += k
        if len(self._head_ns) < GAP_ESTIMATE_SAMPLES:
            self._head_ns.extend(int(v) for v in t[:GAP_ESTIMATE_SAMPLES - len(self._head_ns)])
        if self._origin_ns is None:
            self._origin_ns = int(t[0])
        self._last_t = int(t[-1])
        self._last_q = tuple(map(float, q[-1]))

    def _append_one(self, t_ns, p_xyz, q_xyzw, covariance=None) -> None:
        t = int(t_ns)
        idx = self._n_seen
        if self._last_t is not None and t <= self._last_t:
            raise NonMonotonicTimeError(
                f't_ns[{idx}] = {t} is not later than t_ns[{idx - 1}] = {self._last_t}')
        if self._origin_ns is not None and t - self._origin_ns > MAX_SPAN_NS:
            check_span_ns(self._origin_ns, t, f'PoseSpline.append t_ns[{idx}]')
        (px, py, pz), (qx, qy, qz, qw) = check_pose(p_xyz, q_xyzw, f'[{idx}]')
        c = None if covariance is None else _one_covariance(covariance, idx)
        lq = self._last_q
        if lq is not None and lq[0] * qx + lq[1] * qy + lq[2] * qz + lq[3] * qw < 0.0:
            qx, qy, qz, qw = -qx, -qy, -qz, -qw
        prev_t = self._last_t
        if c is not None and not self._has_cov:
            self._add_cov_column()
        if self._has_cov:
            self._shift_runs(self._buf.append(t=t, p=(px, py, pz), q=(qx, qy, qz, qw),
                                              c=_NO_COV if c is None else c))
        else:
            self._shift_runs(self._buf.append(t=t, p=(px, py, pz), q=(qx, qy, qz, qw)))
        self._n_seen += 1
        if len(self._head_ns) < GAP_ESTIMATE_SAMPLES:
            self._head_ns.append(t)
        if self._origin_ns is None:
            self._origin_ns = t
        self._last_t = t
        self._last_q = (qx, qy, qz, qw)
        if self._update_gap() or not self._runs:
            self._rebuild()
            return
        last = self._runs[-1]
        cut_ns = self._cut_ns()
        if cut_ns is not None and t - prev_t > cut_ns:
            self._runs.append(_Run(self._hi - 1, self._hi, None))
            self._sync_run_lists()
            return
        last.hi = self._hi
        if last.seg is None:
            prev = self._runs[-2].seg if len(self._runs) > 1 else None
            last.seg = self._make_segment(last.lo, last.hi, prev)
            self._sync_run_lists()
            return
        if self._segment_cls.uses_covariance:
            last.seg.append((t - self._origin_ns) / NS_PER_S, (px, py, pz), (qx, qy, qz, qw),
                            covariance=None if c is None else np.array(c).reshape(6, 6))
        else:
            last.seg.append((t - self._origin_ns) / NS_PER_S, (px, py, pz), (qx, qy, qz, qw))
        if self._live and self._live[-1] is last:
            self._run_end[-1] = t
        else:
            self._sync_run_lists()

    def trim(self, before_ns: int) -> None:
        """
        Drop samples no longer needed to evaluate at stamps ``>= before_ns``.

        The newest sample at or before ``before_ns`` is kept (it opens the bracket holding
        ``before_ns``), so stamps from that sample on evaluate as before; older stamps become
        out of range. The gap threshold and the time origin do not change.
        """
        before = int(before_ns)
        if self._hi == self._lo or before <= int(self._t[self._lo]):
            return
        k = int(np.searchsorted(self._t[self._lo:self._hi], before, side='right')) - 1 + self._lo
        if k <= self._lo:
            return
        while self._runs and self._runs[0].hi <= k:
            self._runs.pop(0)
        if self._runs:
            first = self._runs[0]
            if first.lo < k:
                first.lo = k
                if first.hi - first.lo < 2:
                    first.seg = None
                elif first.seg is not None:
                    first.seg.trim((before - self._origin_ns) / NS_PER_S)
        keep = k
        if self._shares and self._runs and self._runs[0].seg is not None:
            keep = min(k, self._runs[0].seg.first_row)
        self._first = k
        self._buf.drop_front(keep - self._buf.lo)
        self._sync_run_lists()

    # ------------------------------------------------------------------ queries

    def _classify(self, t: np.ndarray):
        """
        Status codes and run index per stamp.

        The index is into ``self._live`` for stamps inside a run, ``-(j + 2)`` for stamps in the
        bridged bracket after run ``j``, and -1 where there is no pose.
        """
        m = t.shape[0]
        if not self._live:
            if self._hi > self._lo:
                return self._outside_status(t), np.full(m, -1)
            return np.full(m, NO_DATA, dtype=np.int8), np.full(m, -1)
        starts = np.array(self._run_start, dtype=np.int64)
        ends = np.array(self._run_end, dtype=np.int64)
        j = np.searchsorted(starts, t, side='right') - 1
        jc = np.maximum(j, 0)
        inside = (j >= 0) & (t <= ends[jc])
        status = np.where(inside, OK, IN_GAP).astype(np.int8)
        outside = (t < starts[0]) | (t > ends[-1])
        run = np.where(inside, j, -1)
        between = ~inside & ~outside
        if len(self._live) > 1 and np.any(between):
            span = starts[1:] - ends[:-1]
            bridged = span <= (self._max_gap_ns if self._max_gap_ns is not None else span.max())
            jb = np.minimum(jc, len(self._live) - 2)
            sel = between & bridged[jb]
            status[sel] = OK
            run[sel] = -(jb[sel] + 2)
        if np.any(outside):
            status[outside] = self._outside_status(t[outside])
        return status, run

    def _outside_status(self, t: np.ndarray) -> np.ndarray:
        if self._extrapolation == 'none' or not self._live:
            return np.full(t.shape[0], OUT_OF_RANGE, dtype=np.int8)
        lo, hi = self._run_start[0], self._run_end[-1]
        # exact distances (uint64): ``lo - t`` in int64 wraps for a stamp near -8e18 and would
        # call it near
        dist = stamp_distance_ns(np.where(t < lo, lo, hi), t)
        return np.where(dist <= np.uint64(self._max_extrap_ns), EXTRAPOLATED,
                        OUT_OF_RANGE).astype(np.int8)

    def status(self, t_ns):
        """
        Status code per stamp (``pose_interp.core.status``).

        An int for a scalar stamp, an int8 array ``(M,)`` for an array.
        """
        scalar = np.ndim(t_ns) == 0
        t = _stamps(t_ns)
        s, _ = self._classify(t)
        return int(s[0]) if scalar else s

    def __call__(self, t_ns, order: int = 0, *, with_status: bool = False,
                 frame: str = 'parent', with_covariance: bool = False):
        """
        The one way to ask for poses or their derivatives (as scipy's ``RotationSpline``).

        Parameters
        ----------
        t_ns : int or array_like of int, shape (M,)
            Stamps (int64 nanoseconds).
        order : {0, 1, 2}
            0: poses ``(p_xyz, q_xyzw)``; 1: velocities ``(v, omega)``; 2: accelerations
            ``(a, alpha)`` (module notes: derivative frames).
        with_status : bool
            Also return the status code(s) as a third item.
        frame : {'parent', 'child'}
            Coordinates of the derivatives (orders 1 and 2).
        with_covariance : bool
            Order 0 only: also return the pose covariances (after the pose, before the status):
            ``(6, 6)`` for a scalar stamp, ``(M, 6, 6)`` for an array, NaN where there is none
            (no covariance held, or a stamp neither OK nor EXTRAPOLATED). Inside a run the
            segment's ``Segment.covariance`` (first order through the bracket's two samples by
            default); in a bridged bracket that of lerp + slerp between its two samples;
            extrapolated, the covariance at the end sample (for ``'linear'`` extrapolation the
            velocity's uncertainty is not added: it is a lower bound there).

        Returns
        -------
        tuple of numpy.ndarray
            Shapes ``(3,)``, ``(4,)`` (or ``(3,)``, ``(3,)``) for a scalar stamp, ``(M, 3)``,
            ``(M, 4)`` for an array; then the covariances when asked; then an int (scalar) or
            int8 ``(M,)`` status when asked. Rows whose status is neither OK nor EXTRAPOLATED
            are NaN.

        Notes
        -----
        A scalar stamp's pose is computed by the segment's ``evaluate_one`` (a plain-Python path
        where the method has one; the same values to rounding), an array's by ``evaluate``.
        """
        if order not in ORDERS:
            raise ConfigError(f'order must be one of {ORDERS}, got {order!r}')
        if order == 0:
            # a plain int first: np.ndim alone costs 1.5 us, half the one-pose budget
            if type(t_ns) is int or np.ndim(t_ns) == 0:
                p, q, s = self._pose_one(t_ns)
                out = (np.array(p), np.array(q))
                if with_covariance:
                    out = (*out, self._covariance_one(int(t_ns)))
                return (*out, s) if with_status else out
            t = _stamps(t_ns)
            p, q, s = self._evaluate(t)
            out = (p, q, self._covariance_at(t)) if with_covariance else (p, q)
            return (*out, s) if with_status else out
        if with_covariance:
            raise ConfigError(f'with_covariance needs order=0 (poses), got order={order}')
        lin, ang, s = self._derivative(t_ns, frame, order)
        return (lin, ang, s) if with_status else (lin, ang)

    def covariance_at(self, t_ns) -> np.ndarray:
        """
        The covariances alone: what ``spline(t_ns, with_covariance=True)`` adds to the poses.

        ``(6, 6)`` for a scalar stamp (``Segment.covariance_one``), ``(M, 6, 6)`` for an array;
        for a caller that has the poses already (the node's store), so that a pose is not
        computed twice.
        """
        if type(t_ns) is int or np.ndim(t_ns) == 0:
            return self._covariance_one(int(t_ns))
        return self._covariance_at(_stamps(t_ns))

    def evaluate(self, t_ns):
        """
        Poses at int64 stamps: ``spline(t_ns)`` (see ``__call__``).

        Returns
        -------
        p_xyz, q_xyzw : numpy.ndarray
            Shapes ``(3,)``, ``(4,)`` for a scalar stamp, ``(M, 3)``, ``(M, 4)`` for an array.
            Rows whose status is neither OK nor EXTRAPOLATED are NaN.
        """
        return self(t_ns)

    def evaluate_with_status(self, t_ns):
        """``(p, q, status)`` in one pass: ``spline(t_ns, with_status=True)``."""
        return self(t_ns, with_status=True)

    def pose_at(self, t_ns) -> tuple[tuple, tuple, int]:
        """
        One pose as plain floats with its status: ``((x, y, z), (qx, qy, qz, qw), status)``.

        The values of ``spline(t_ns, with_status=True)`` at a scalar stamp, as tuples (no numpy
        on the way for a stamp inside a run). NaN where there is no pose.
        """
        return self._pose_one(t_ns)

    def _pose_one(self, t_ns) -> tuple[tuple, tuple, int]:
        """The scalar path: the run's ``Segment.evaluate_one`` for a stamp inside a run."""
        try:
            t = int(t_ns)
        except (TypeError, ValueError) as err:
            raise ShapeError(f't_ns must be an integer stamp, got {t_ns!r}') from err
        starts = self._run_start
        if starts and starts[0] <= t <= self._run_end[-1]:
            j = bisect_right(starts, t) - 1
            if t <= self._run_end[j]:
                run = self._live[j]
                if run.seg is None:
                    return tuple(self._p[run.lo].tolist()), tuple(self._q[run.lo].tolist()), OK
                p, q = run.seg.evaluate_one((t - self._origin_ns) / NS_PER_S)
                return tuple(p), tuple(q), OK
        p, q, s = self._evaluate(np.array([t], dtype=np.int64))
        return tuple(p[0].tolist()), tuple(q[0].tolist()), int(s[0])

    def _evaluate(self, t: np.ndarray):
        m = t.shape[0]
        if len(self._live) == 1 and m and self._live[0].seg is not None:
            # Common case: one run holding every stamp; no masks, no scatter.
            lo_ns, hi_ns = self._run_start[0], self._run_end[0]
            if int(t.min()) >= lo_ns and int(t.max()) <= hi_ns:
                p, q = self._live[0].seg.evaluate(self._seconds(t))
                return p, q, np.zeros(m, dtype=np.int8)
        p = np.full((m, 3), np.nan)
        q = np.full((m, 4), np.nan)
        status, run = self._classify(t)
        ok = status == OK
        if np.any(ok):
            self._fill(t, ok & (run >= 0), run, p, q, 0)
            self._fill_bridges(t, ok & (run <= -2), run, p, q, 0)
        ext = status == EXTRAPOLATED
        if np.any(ext):
            self._extrapolate(t, ext, p, q)
        return p, q, status

    def _segment_cov(self, run: _Run) -> np.ndarray | None:
        """
        The covariances of ``run.seg``'s samples, aligned with ``run.seg.t_s``, or None.

        A segment may keep older samples than the spline after a trim (methods that need a few
        for their window): those rows are NaN; one that kept fewer gets the newest rows.
        """
        if not self._has_cov:
            return None
        c = self._c[run.lo:run.hi]
        # the count without building t_s (``spline``'s reads every stamp: 6 us at 2000)
        n_seg = run.seg.n_samples
        n = c.shape[0]
        if n_seg == n:
            return c
        if n_seg < n:
            return c[n - n_seg:]
        return np.concatenate([nan_covariances(n_seg - n), c])

    def _covariance_one(self, t: int) -> np.ndarray:
        """The covariance at one stamp (6, 6): ``Segment.covariance_one`` inside a run."""
        if not (self._has_cov or self._segment_cls.uses_covariance):
            return nan_covariances(1)[0]
        starts = self._run_start
        if starts and starts[0] <= t <= self._run_end[-1]:
            j = bisect_right(starts, t) - 1
            if t <= self._run_end[j]:
                run = self._live[j]
                if run.seg is not None:
                    return run.seg.covariance_one((t - self._origin_ns) / NS_PER_S,
                                                  self._segment_cov(run))
        return self._covariance_at(np.array([t], dtype=np.int64))[0]

    def _covariance_at(self, t: np.ndarray) -> np.ndarray:
        """Pose covariances ``(M, 6, 6)`` at int64 stamps (``__call__``'s with_covariance)."""
        m = t.shape[0]
        out = nan_covariances(m)
        if not m or not (self._has_cov or self._segment_cls.uses_covariance):
            return out
        status, run = self._classify(t)
        ok = status == OK
        idx = np.flatnonzero(ok & (run >= 0))
        if idx.size:
            for j, g in self._run_groups(idx, run[idx]):
                r = self._live[j]
                if r.seg is None:
                    if self._has_cov:
                        out[g] = self._c[r.lo]
                else:
                    out[g] = r.seg.covariance(self._seconds(t[g]), self._segment_cov(r))
        bridged = ok & (run <= -2)
        if self._has_cov and np.any(bridged):
            j = -run[bridged] - 2
            a = np.array([self._live[k].hi - 1 for k in j.tolist()])
            b = np.array([self._live[k + 1].lo for k in j.tolist()])
            u = (t[bridged] - self._t[a]) / (self._t[b] - self._t[a])
            out[bridged] = bracket_covariance(self._q[a], self._q[b], u, self._c[a], self._c[b])
        ext = status == EXTRAPOLATED
        for at_end in (False, True):
            sel = ext & ((t > self._run_end[-1]) if at_end else (t < self._run_start[0]))
            if not np.any(sel):
                continue
            r = self._live[-1] if at_end else self._live[0]
            i = r.hi - 1 if at_end else r.lo
            if r.seg is not None:
                out[sel] = r.seg.covariance(self._seconds(self._t[i:i + 1]),
                                            self._segment_cov(r))[0]
            elif self._has_cov:
                out[sel] = self._c[i]
        return out

    @staticmethod
    def _run_groups(idx: np.ndarray, r: np.ndarray):
        """``(run, indices)`` pairs of the stamps ``idx`` whose run indices are ``r``."""
        by_run = np.argsort(r, kind='stable')
        idx, r = idx[by_run], r[by_run]
        cuts = np.flatnonzero(np.diff(r)) + 1
        return [(int(rg[0]), g) for rg, g in zip(np.split(r, cuts), np.split(idx, cuts))]

    def _fill_bridges(self, t, mask, run, out_a, out_b, order: int):
        """Lerp + slerp (or its constant velocity, zero acceleration) in bridged brackets."""
        if not np.any(mask):
            return
        j = -run[mask] - 2
        a = np.array([self._live[k].hi - 1 for k in j.tolist()])
        b = np.array([self._live[k + 1].lo for k in j.tolist()])
        dt_s = (self._t[b] - self._t[a]) / NS_PER_S
        if order == 0:
            u = (t[mask] - self._t[a]) / (self._t[b] - self._t[a])
            out_a[mask] = self._p[a] + u[:, None] * (self._p[b] - self._p[a])
            out_b[mask] = so3.slerp(self._q[a], self._q[b], u)
        elif order == 1:
            out_a[mask] = (self._p[b] - self._p[a]) / dt_s[:, None]
            out_b[mask] = so3.log(so3.between(self._q[a], self._q[b])) / dt_s[:, None]
        else:
            out_a[mask] = 0.0
            out_b[mask] = 0.0

    def _fill(self, t, mask, run, out_a, out_b, order: int):
        """Order ``order`` of the runs' segments at the stamps of ``mask`` (run index ``run``)."""
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        r = run[idx]
        if len(self._live) == 1:
            groups = [(0, idx)]
        else:
            by_run = np.argsort(r, kind='stable')
            idx, r = idx[by_run], r[by_run]
            cuts = np.flatnonzero(np.diff(r)) + 1
            groups = [(int(rg[0]), g) for rg, g in zip(np.split(r, cuts), np.split(idx, cuts))]
        for j, g in groups:
            seg = self._live[j].seg
            if seg is None:
                lo = self._live[j].lo
                if order == 0:
                    out_a[g] = self._p[lo]
                    out_b[g] = self._q[lo]
                else:
                    out_a[g] = 0.0
                    out_b[g] = 0.0
                continue
            a, b = (seg.evaluate, seg.velocity, seg.acceleration)[order](self._seconds(t[g]))
            out_a[g] = a
            out_b[g] = b

    def _end_state(self, at_end: bool):
        """End pose and (v parent, omega body) of the first/last run."""
        run = self._live[-1] if at_end else self._live[0]
        i = run.hi - 1 if at_end else run.lo
        t_end = int(self._t[i])
        if self._extrapolation == 'linear' and run.seg is not None:
            v, w = run.seg.velocity(self._seconds(np.array([t_end])))
            v, w = v[0], w[0]
        else:
            v, w = np.zeros(3), np.zeros(3)
        return t_end, self._p[i], self._q[i], v, w

    def _extrapolate(self, t, mask, p, q):
        for at_end in (False, True):
            sel = mask & ((t > self._run_end[-1]) if at_end else (t < self._run_start[0]))
            if not np.any(sel):
                continue
            t_end, p0, q0, v, w = self._end_state(at_end)
            dt = (t[sel] - t_end) / NS_PER_S
            p[sel] = p0 + dt[:, None] * v
            q[sel] = so3.compose(q0, so3.exp(dt[:, None] * w))

    def _derivative(self, t_ns, frame, order: int):
        """``(linear, angular, status)`` of order 1 or 2, scalar or per stamp."""
        if frame not in FRAMES:
            raise ConfigError(f'frame must be one of {FRAMES}, got {frame!r}')
        scalar = np.ndim(t_ns) == 0
        t = _stamps(t_ns)
        m = t.shape[0]
        common = self._derivative_in_one_run(t, frame, order)
        if common is not None:
            lin, ang = common
            if scalar:
                return lin[0], ang[0], OK
            return lin, ang, np.zeros(m, dtype=np.int8)
        lin = np.full((m, 3), np.nan)
        ang = np.full((m, 3), np.nan)
        status, run = self._classify(t)
        ok = status == OK
        if np.any(ok):
            self._fill(t, ok & (run >= 0), run, lin, ang, order)
            self._fill_bridges(t, ok & (run <= -2), run, lin, ang, order)
        ext = status == EXTRAPOLATED
        if np.any(ext):
            for at_end in (False, True):
                sel = ext & ((t > self._run_end[-1]) if at_end else (t < self._run_start[0]))
                if np.any(sel):
                    _, _, _, v, w = self._end_state(at_end)
                    if order == 1:
                        lin[sel], ang[sel] = v, w
                    else:
                        lin[sel], ang[sel] = 0.0, 0.0
        # Segments give linear in parent and angular in body coordinates.
        live = ok | ext
        if np.any(live):
            _, qv, _ = self._evaluate(t[live])
            if frame == 'parent':
                ang[live] = so3.rotate(qv, ang[live])
            else:
                lin[live] = so3.rotate(so3.inverse(qv), lin[live])
        if scalar:
            return lin[0], ang[0], int(status[0])
        return lin, ang, status

    def _derivative_in_one_run(self, t, frame, order: int):
        """
        ``_derivative``'s common case, or None: one run holding every stamp.

        The same segment calls as the general path, without its masks and scatters, which cost
        most of a one-stamp twist (``benchmarks/bench_core_speed.py``, "velocity").
        """
        if len(self._live) != 1 or not t.shape[0] or self._live[0].seg is None:
            return None
        if int(t.min()) < self._run_start[0] or int(t.max()) > self._run_end[0]:
            return None
        seg = self._live[0].seg
        x = self._seconds(t)
        lin, ang = seg.velocity(x) if order == 1 else seg.acceleration(x)
        _, qv = seg.evaluate(x)
        # Segments give linear in parent and angular in body coordinates.
        if frame == 'parent':
            ang = so3.rotate(qv, ang)
        else:
            lin = so3.rotate(so3.inverse(qv), lin)
        return lin, ang

    def velocity(self, t_ns, frame: str = 'parent'):
        """
        Linear velocity ``v`` (m/s) and angular velocity ``omega`` (rad/s): ``spline(t_ns, 1)``.

        Parameters
        ----------
        t_ns : int or array_like of int, shape (M,)
        frame : {'parent', 'child'}
            Coordinates of both vectors (see the module notes); default parent.

        Returns
        -------
        v, omega : numpy.ndarray, shape (3,) or (M, 3)
            NaN rows where there is no pose; zeros under 'hold' extrapolation, the end velocity
            under 'linear'.
        """
        return self(t_ns, 1, frame=frame)

    def acceleration(self, t_ns, frame: str = 'parent'):
        """
        Linear acceleration ``a`` (m/s^2), angular acceleration ``alpha``: ``spline(t_ns, 2)``.

        Same conventions as ``velocity``; zero under extrapolation.
        """
        return self(t_ns, 2, frame=frame)


def _stamps(t_ns) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t_ns))
    if t.ndim != 1:
        raise ShapeError(f't_ns must be a scalar or shape (M,), got {t.shape}')
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise ShapeError(f't_ns must be integer nanoseconds, got dtype {t.dtype}')
    return t.astype(np.int64, copy=False)


def _one_covariance(covariance, idx: int) -> tuple | None:
    """
    One sample's covariance as 36 numbers (row-major, symmetric), or None.

    None for all NaN (none) and ROS's "unknown"; ``InvalidCovarianceError`` for a covariance
    ``check_covariance`` refuses.
    """
    flat = covariance
    if type(flat) is not tuple or len(flat) != 36:
        try:
            arr = np.asarray(covariance, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ShapeError(f'covariance[{idx}] must be 36 numbers or 6x6, got '
                             f'{covariance!r}') from err
        if arr.shape not in ((6, 6), (36,)):
            raise ShapeError(f'covariance[{idx}] must be 36 numbers or 6x6, got shape '
                             f'{arr.shape}')
        flat = tuple(arr.ravel().tolist())
    if flat[0] != flat[0] and all(v != v for v in flat):
        return None  # all NaN: none
    try:
        reason, detail = covariance_problem(flat)
    except TypeError as err:
        raise ShapeError(f'covariance[{idx}] must be 36 numbers, got {covariance!r}') from err
    if reason == COVARIANCE_INVALID:
        raise InvalidCovarianceError(f'covariance[{idx}] is not a covariance: {detail}')
    return None if reason is not None else symmetric_flat(flat)


def _covariance_rows(covariance, n: int, base: int) -> np.ndarray | None:
    """
    ``(N, 6, 6)`` symmetric covariances (NaN rows: none), or None when no row has one.

    All-NaN rows, all zeros and a first element of -1 are "none"; any other row that
    ``check_covariance`` refuses raises ``InvalidCovarianceError`` naming it. Vectorised (a
    batch of 10^5 rows costs one batched eigenvalue call).
    """
    if covariance is None:
        return None
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape == (n, 36):
        c = c.reshape(n, 6, 6)
    if c.shape != (n, 6, 6):
        raise ShapeError(f'covariance must have shape ({n}, 6, 6) to match t_ns, got {c.shape}')
    flat = c.reshape(n, 36)
    given = ~np.all(np.isnan(flat), axis=1)
    scale = np.max(np.abs(flat), axis=1)
    unknown = given & ((c[:, 0, 0] == -1.0) | (scale == 0.0))
    keep = given & ~unknown
    if not np.any(keep):
        return None
    ck = c[keep]
    with np.errstate(invalid='ignore'):
        finite = np.all(np.isfinite(ck.reshape(-1, 36)), axis=1)
        asym = np.max(np.abs(ck - np.swapaxes(ck, 1, 2)).reshape(-1, 36), axis=1)
        sym = 0.5 * (ck + np.swapaxes(ck, 1, 2))
        ok = finite & (asym <= COVARIANCE_SYMMETRY_RTOL * scale[keep])
        eig = np.full((ck.shape[0], 6), np.nan)
        if np.any(ok):
            eig[ok] = np.linalg.eigvalsh(sym[ok])
        trace = np.trace(ck, axis1=1, axis2=2)
        ok &= (trace > 0.0) & (eig[:, 0] > -COVARIANCE_PSD_RTOL * trace)
    if not np.all(ok):
        i = int(np.flatnonzero(keep)[np.flatnonzero(~ok)[0]])
        _, detail = covariance_problem(c[i])
        raise InvalidCovarianceError(f'covariance[{base + i}] is not a covariance: {detail}')
    out = nan_covariances(n)
    out[keep] = sym
    return out


def _check_increasing(t: np.ndarray, base: int) -> None:
    if t.shape[0] < 2:
        return
    # compared, not subtracted: np.diff wraps for stamps more than 2**63 ns apart
    bad = np.flatnonzero(t[1:] <= t[:-1])
    if bad.size:
        i = int(bad[0]) + 1
        raise NonMonotonicTimeError(
            f't_ns[{base + i}] = {int(t[i])} is not later than t_ns[{base + i - 1}] = '
            f'{int(t[i - 1])} (use pose_interp.core.samples.clean_samples to sort and '
            f'deduplicate)')


def _check_positions(p: np.ndarray, base: int) -> None:
    finite = np.all(np.isfinite(p), axis=1)
    if not np.all(finite):
        i = int(np.flatnonzero(~finite)[0])
        raise InvalidPositionError(f'p_xyz[{base + i}] = {p[i].tolist()} is not finite')


def _positive_float(name: str, value, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ConfigError(f'{name} must be a number, got {value!r}') from err
    if not math.isfinite(v) or (v < 0.0 if allow_zero else v <= 0.0):
        kind = 'non-negative' if allow_zero else 'positive'
        raise ConfigError(f'{name} must be {kind} and finite, got {value!r}')
    return v
