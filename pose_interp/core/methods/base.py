"""
The interface every interpolation method implements.

``PoseSpline`` (``pose_interp/core/spline.py``) owns validation, time origins, gaps, statuses and
extrapolation. It splits the samples into *runs* (no bracket longer than ``max_gap_s``) and hands
each run to one ``Segment`` of the configured method. A segment only ever sees float seconds
relative to the spline's origin, strictly increasing, positions ``(N, 3)`` and unit quaternions
``(N, 4)`` already made sign-continuous, and is only asked about times inside its own span.
"""

from __future__ import annotations

from array import array
import sys

import numpy as np

from pose_interp.core.covariance import (
    bracket_covariance,
    bracket_covariance_one,
    nan_covariances,
)


def _held_bytes(value) -> int:
    if isinstance(value, np.ndarray):
        return value.nbytes
    if isinstance(value, array):
        return sys.getsizeof(value)  # its allocation, slack included
    if isinstance(value, tuple):
        return sum(_held_bytes(v) for v in value)
    if isinstance(value, list):
        if not value:
            return sys.getsizeof(value)
        first = value[0]
        row = sys.getsizeof(first)
        if isinstance(first, tuple):
            row += sum(sys.getsizeof(x) for x in first)
        return sys.getsizeof(value) + len(value) * row
    return 0


class Segment:
    """
    One method's curve over one run of samples.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing float seconds (relative to the owning spline's origin), ``N >= 1``.
    p_xyz : numpy.ndarray, shape (N, 3)
        Positions of the child frame in the parent frame.
    q_xyzw : numpy.ndarray, shape (N, 4)
        Unit quaternions ``q_parent_child``, sign-continuous along the run.
    **options
        Method options (validated by the method; unknown ones raise ``ConfigError``).

    Notes
    -----
    Frames of the derivatives: linear velocity and acceleration are in the parent frame;
    angular velocity ``omega`` and angular acceleration ``alpha`` are in the child (body) frame,
    i.e. ``R^T dR/dt = hat(omega)``. ``PoseSpline`` rotates them as its callers ask.
    """

    #: Name under which the method is registered (``method=`` of ``PoseSpline``).
    name = 'base'
    #: Whether the curve passes through every sample.
    interpolating = True
    #: Whether the curve itself depends on the samples' covariances. When True, ``PoseSpline``
    #: passes ``covariance=`` (the run's ``(N, 6, 6)`` array, or None when the spline holds
    #: none) to ``__init__`` and ``covariance=`` (a ``(6, 6)`` array or None) to ``append``.
    uses_covariance = False

    def __init__(self, t_s: np.ndarray, p_xyz: np.ndarray, q_xyzw: np.ndarray, **options):
        raise NotImplementedError

    @property
    def t_s(self) -> np.ndarray:
        """Sample times of the run, shape (N,)."""
        raise NotImplementedError

    def evaluate(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(M, 3)`` and unit quaternions ``(M, 4)`` at times ``(M,)`` in the span."""
        raise NotImplementedError

    @property
    def n_samples(self) -> int:
        """Samples the segment holds: ``t_s.shape[0]`` (a method may count them cheaper)."""
        return self.t_s.shape[0]

    @property
    def nbytes(self) -> int:
        """
        Bytes the segment keeps: numpy and ``array`` arrays, lists of floats or float tuples.

        A list is estimated from its first item (the segments' lists hold rows of one shape),
        so that asking costs the same for any number of samples.
        """
        return sum(_held_bytes(v) for v in vars(self).values())

    def evaluate_one(self, t_s: float) -> tuple[tuple, tuple]:
        """
        One pose at a float time in the span: ``(p (3-tuple), q (4-tuple))``.

        ``PoseSpline`` answers a scalar stamp through this. The default goes through
        ``evaluate``; a method may override it with a plain-Python path (for one pose numpy's
        per-call overheads cost more than the arithmetic) that gives the same values to rounding.
        """
        p, q = self.evaluate(np.array([t_s], dtype=np.float64))
        return tuple(p[0].tolist()), tuple(q[0].tolist())

    def velocity(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Linear velocity (parent frame) ``(M, 3)`` and angular velocity (body) ``(M, 3)``."""
        raise NotImplementedError

    def acceleration(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Linear acceleration (parent) ``(M, 3)`` and angular acceleration (body) ``(M, 3)``."""
        raise NotImplementedError

    def append(self, t_s: float, p_xyz, q_xyzw) -> None:
        """
        Add one newer sample (``t_s`` greater than the last; ``q`` already sign-continuous).

        ``p_xyz`` and ``q_xyzw`` are 3 and 4 floats, as tuples or arrays (``PoseSpline`` passes
        tuples: building arrays cost the node's cycle about 1 us).

        Methods with local support update in O(1); global ones re-solve a bounded window.
        """
        raise NotImplementedError

    def trim(self, before_s: float) -> None:
        """Drop what is no longer needed to evaluate at times ``>= before_s``."""
        raise NotImplementedError

    def covariance(self, t_s: np.ndarray, sample_cov: np.ndarray | None) -> np.ndarray:
        """
        Pose covariances ``(M, 6, 6)`` at float times ``(M,)`` in the span.

        Parameters
        ----------
        t_s : numpy.ndarray, shape (M,)
        sample_cov : numpy.ndarray, shape (N, 6, 6), or None
            The covariances of the segment's samples, row ``k`` that of ``self.t_s[k]`` (NaN
            where a sample has none; ``PoseSpline`` pads with NaN the old samples a method keeps
            after the spline trimmed them). None: the spline holds none.

        Returns
        -------
        numpy.ndarray, shape (M, 6, 6)
            NaN where there is none.

        Notes
        -----
        The default is first-order propagation through the bracket's two samples as if the curve
        were lerp + slerp between them (``pose_interp.core.covariance.bracket_covariance``, with
        the bracket fraction and the curve's own rotations at the two samples): exact at a
        sample's stamp (that sample's covariance) and, for ``linear``, the first-order
        covariance of the curve. It ignores the samples beyond the bracket that shape a wider
        curve (1.2-1.5x the variance between samples for the cubics, docs/methods.md), so every
        other shipped method overrides it with its own weights (``spline``, ``shoemake``, the
        cumulative form's ``kernel-*`` and ``cumulative``, ``se3``) or gives its own (``gp``'s
        posterior, ``smoothing``'s fit where it has one); none models correlated samples.
        """
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if sample_cov is None:
            return nan_covariances(x.shape[0])
        t = self.t_s
        i = np.clip(np.searchsorted(t, x, side='right') - 1, 0, t.shape[0] - 2)
        s = np.clip((x - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
        _, q_ends = self.evaluate(np.concatenate([t[i], t[i + 1]]))
        m = x.shape[0]
        return bracket_covariance(q_ends[:m], q_ends[m:], s, sample_cov[i], sample_cov[i + 1])

    def covariance_one(self, t_s: float, sample_cov: np.ndarray | None) -> np.ndarray:
        """
        ``covariance`` at one float time: ``(6, 6)``.

        ``PoseSpline`` answers a scalar stamp through this. A method that overrides
        ``covariance`` only gets it through ``covariance`` here; the default (the bracket
        propagation) runs in plain Python (``core.covariance.bracket_covariance_one``) with the
        curve's rotations at the bracket's ends from ``evaluate_one``.
        """
        if sample_cov is None:
            return nan_covariances(1)[0]
        if type(self).covariance is not Segment.covariance:
            return self.covariance(np.array([t_s], dtype=np.float64), sample_cov)[0]
        t = self.t_s
        i = min(max(int(np.searchsorted(t, t_s, side='right')) - 1, 0), t.shape[0] - 2)
        t0, t1 = float(t[i]), float(t[i + 1])
        s = min(max((t_s - t0) / (t1 - t0), 0.0), 1.0)
        if s == 0.0 or s == 1.0:
            return sample_cov[i if s == 0.0 else i + 1].copy()
        _, qa = self.evaluate_one(t0)
        _, qb = self.evaluate_one(t1)
        return bracket_covariance_one(qa, qb, s, sample_cov[i], sample_cov[i + 1])
