"""
The ``linear`` method: tf2's interpolation (lerp on positions, slerp on rotations).

For a stamp ``t`` in the bracket ``[t_i, t_i+1]`` tf2 uses the ratio
``r = (t - t_i) / (t_i+1 - t_i)``, ``p = p_i + r (p_i+1 - p_i)`` and
``q = slerp(q_i, q_i+1, r)`` along the shortest arc. The curve is C0: velocity is constant
inside a bracket and jumps at every sample; acceleration is zero inside brackets (the impulses at
the samples are not represented). At a sample stamp the bracket that starts there is used (the
last sample uses the last bracket), so derivatives are right-continuous.
"""

from __future__ import annotations

from array import array
from bisect import bisect_right

import numpy as np

from pose_interp.core import so3
from pose_interp.core.covariance import (
    bracket_covariance,
    bracket_covariance_one,
    nan_covariances,
)
from pose_interp.core.errors import ConfigError, NotEnoughDataError
from pose_interp.core.methods.base import Segment

# sin(t/2)/t has no cancellation; the offset only keeps t = 0 finite (the vector part is 0 there).
_TINY = 1e-300
# The arrays are compacted when more than 1 / this of their rows are trimmed (see trim).
LIST_COMPACT_DIVISOR = 8


class LinearSegment(Segment):
    """
    Piecewise lerp + slerp between neighbouring samples (tf2 parity).

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing float seconds, ``N >= 2``.
    p_xyz : numpy.ndarray, shape (N, 3)
    q_xyzw : numpy.ndarray, shape (N, 4)
        Unit, sign-continuous quaternions ``q_parent_child``.
    **options
        None are accepted.
    """

    name = 'linear'
    interpolating = True

    def __init__(self, t_s, p_xyz, q_xyzw, **options):
        if options:
            raise ConfigError(f'method linear takes no options, got {sorted(options)}')
        t = np.asarray(t_s, dtype=np.float64)
        if t.shape[0] < 2:
            raise NotEnoughDataError(f'method linear needs at least 2 samples, got {t.shape[0]}')
        # Flat ``array('d')`` columns (8 bytes a number, an append's slack about 1/16): the
        # scalar path bisects and indexes them as it did lists of float tuples, at about a
        # sixth of their bytes (issue 9), and the vectorised path views them without a copy.
        self._t = array('d', t.tobytes())
        self._p = array('d', np.ascontiguousarray(p_xyz, dtype=np.float64).tobytes())
        self._q = array('d', np.ascontiguousarray(q_xyzw, dtype=np.float64).tobytes())
        self._lo = 0
        # The vectorised path's tables (see _tables), rows _tab_lo .. _tab_lo + _tab_n of the
        # columns, with room to grow.
        self._tab = None
        self._tab_lo = 0
        self._tab_n = 0

    def _tables(self):
        """
        Bracket tables as numpy arrays for the vectorised paths: ``(t, p, q, h, rotvec)``.

        Kept with room to grow and extended by the rows appended since the last query (their
        brackets' ``h`` and ``rotvec`` computed by the same expressions as a full build, so the
        same bits), so a query after an append costs O(1) amortised rather than a rebuild of
        every held row; a trim only moves the first row served, a compaction rebuilds. Once
        the vectorised path is used they hold 96 bytes per row (counted by ``nbytes``).
        """
        n = len(self._t)
        if self._tab is None:
            m = n - self._lo
            cap = m + m // LIST_COMPACT_DIVISOR + 16
            self._tab = (np.empty(cap), np.empty((cap, 3)), np.empty((cap, 4)),
                         np.empty(cap), np.empty((cap, 3)))
            self._tab_lo = self._lo
            self._tab_n = 0
        start = self._tab_lo + self._tab_n  # first column row not yet in the tables
        if start < n:
            k0 = self._tab_n
            k1 = n - self._tab_lo
            if k1 > self._tab[0].shape[0]:
                # Grown by an eighth (as the columns' compaction): each row is copied about
                # eight times over its life, and the tables hold at most ~1.25x their rows.
                cap = k1 + k1 // LIST_COMPACT_DIVISOR + 16
                grown = []
                for a in self._tab:
                    b = np.empty((cap,) + a.shape[1:])
                    b[:k0] = a[:k0]
                    grown.append(b)
                self._tab = tuple(grown)
            t, p, q, h, rotvec = self._tab
            t[k0:k1] = np.frombuffer(self._t, dtype=np.float64)[start:n]
            p[k0:k1] = np.frombuffer(self._p, dtype=np.float64).reshape(-1, 3)[start:n]
            q[k0:k1] = np.frombuffer(self._q, dtype=np.float64).reshape(-1, 4)[start:n]
            b0 = max(k0 - 1, 0)  # the bracket that ends at the first new row is new too
            h[b0:k1 - 1] = t[b0 + 1:k1] - t[b0:k1 - 1]
            rotvec[b0:k1 - 1] = so3.log(so3.between(q[b0:k1 - 1], q[b0 + 1:k1]))
            self._tab_n = k1
        off = self._lo - self._tab_lo
        t, p, q, h, rotvec = self._tab
        m = self._tab_n
        return t[off:m], p[off:m], q[off:m], h[off:m - 1], rotvec[off:m - 1]

    @property
    def t_s(self) -> np.ndarray:
        return np.frombuffer(self._t, dtype=np.float64)[self._lo:].copy()

    def _bracket(self, t, x):
        i = np.searchsorted(t, x, side='right') - 1
        return np.clip(i, 0, t.shape[0] - 2)

    def evaluate(self, t_s):
        t, p, q, h, rotvec = self._tables()
        x = np.asarray(t_s, dtype=np.float64)
        i = self._bracket(t, x)
        r = (x - t[i]) / h[i]
        pos = p[i] + r[:, None] * (p[i + 1] - p[i])
        # Component arithmetic (the generic so3 helpers stack and move axes).
        rv = rotvec[i] * r[:, None]
        th = np.sqrt(np.einsum('ij,ij->i', rv, rv))
        sc = np.sin(0.5 * th) / (th + _TINY)
        bx, by, bz, bw = rv[:, 0] * sc, rv[:, 1] * sc, rv[:, 2] * sc, np.cos(0.5 * th)
        q0 = q[i]
        x0, y0, z0, w0 = q0[:, 0], q0[:, 1], q0[:, 2], q0[:, 3]
        rot = np.stack([w0 * bx + x0 * bw + y0 * bz - z0 * by,
                        w0 * by - x0 * bz + y0 * bw + z0 * bx,
                        w0 * bz + x0 * by - y0 * bx + z0 * bw,
                        w0 * bw - x0 * bx - y0 * by - z0 * bz], axis=1)
        return pos, rot

    def evaluate_one(self, t_s: float):
        """Scalar fast path: ``(p (3-tuple), q (4-tuple))`` in pure Python."""
        t = self._t
        i = bisect_right(t, t_s, self._lo) - 1
        if i < self._lo:
            i = self._lo
        elif i > len(t) - 2:
            i = len(t) - 2
        t0 = t[i]
        r = (t_s - t0) / (t[i + 1] - t0)
        # One slice per column (cheaper than indexing the numbers one by one).
        x0, y0, z0, x1, y1, z1 = self._p[3 * i:3 * i + 6]
        pos = (x0 + r * (x1 - x0), y0 + r * (y1 - y0), z0 + r * (z1 - z0))
        q = self._q[4 * i:4 * i + 8].tolist()
        return pos, so3.slerp_tuple(q[:4], q[4:], r)

    def velocity(self, t_s):
        t, p, q, h, rotvec = self._tables()
        i = self._bracket(t, np.asarray(t_s, dtype=np.float64))
        return (p[i + 1] - p[i]) / h[i][:, None], rotvec[i] / h[i][:, None]

    def covariance(self, t_s, sample_cov):
        """
        The first-order covariance of lerp + slerp (``core.covariance.bracket_covariance``).

        Exact to first order for this method with independent samples; a sample's own
        covariance at its stamp.
        """
        x = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if sample_cov is None:
            return nan_covariances(x.shape[0])
        t, _, q, h, _ = self._tables()
        i = self._bracket(t, x)
        s = np.clip((x - t[i]) / h[i], 0.0, 1.0)
        return bracket_covariance(q[i], q[i + 1], s, sample_cov[i], sample_cov[i + 1])

    def covariance_one(self, t_s, sample_cov):
        """``covariance`` at one time, in plain Python (the scalar path's samples)."""
        if sample_cov is None:
            return nan_covariances(1)[0]
        t = self._t
        i = bisect_right(t, t_s, self._lo) - 1
        i = min(max(i, self._lo), len(t) - 2)
        t0 = t[i]
        s = min(max((t_s - t0) / (t[i + 1] - t0), 0.0), 1.0)
        k = i - self._lo
        if s == 0.0 or s == 1.0:
            return sample_cov[k if s == 0.0 else k + 1].copy()
        q = self._q[4 * i:4 * i + 8].tolist()
        return bracket_covariance_one(q[:4], q[4:], s, sample_cov[k], sample_cov[k + 1])

    def acceleration(self, t_s):
        n = np.asarray(t_s).shape[0]
        return np.zeros((n, 3)), np.zeros((n, 3))

    def append(self, t_s, p_xyz, q_xyzw):
        self._t.append(float(t_s))
        self._p.extend(map(float, p_xyz))
        self._q.extend(map(float, q_xyzw))

    def trim(self, before_s):
        # Keep the sample that opens the bracket holding before_s.
        k = bisect_right(self._t, before_s, self._lo) - 1
        k = min(max(k, self._lo), len(self._t) - 2)
        self._lo = k
        # Compact once an eighth is dead (each compaction drops at least that many rows, so
        # amortised O(1)): at half dead they held up to 2x the window (issue 9).
        if self._lo > len(self._t) // LIST_COMPACT_DIVISOR and self._lo > 64:
            k = self._lo
            del self._t[:k], self._p[:3 * k], self._q[:4 * k]
            self._lo = 0
            self._tab = None

