"""
The ``spline`` method in plain numpy: the reference that the compiled path is tested against.

The method is documented in ``interpolating.py``; this module states it as directly as numpy
allows, and is slow on purpose (no caching, no hand-made batching): the cumulative basis by the
Cox-de Boor recursion, the translation system as one sparse solve, the rotation system by
Newton's method with a finite-difference Jacobian, converged to rounding, and evaluation with
``pose_interp.core.so3``. ``ReferenceSpline.append`` re-solves the append window exactly (the
square system of the last ``window`` differences, the earlier ones fixed), which is what the
compiled chord iteration approximates.

Nothing a user runs imports this module (``test/test_spline_newton.py`` builds rough motion with
it unimportable): where the compiled chord stalls, the compiled Newton finishes the solve.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csc_matrix
from scipy.sparse.linalg import splu

from pose_interp.core import so3
from pose_interp.core.errors import ConvergenceError

#: Newton stops once its step (rad) is below this.
NEWTON_STEP_TOL_RAD = 1e-14
#: Newton gives up after this many steps.
NEWTON_MAX_ITERATIONS = 60
#: A step larger than this (rad) must reduce the largest residual, else it is halved.
NEWTON_CHECK_STEP_RAD = 0.05
NEWTON_MAX_HALVINGS = 8
#: Central-difference step (rad) of the Jacobian.
JACOBIAN_STEP_RAD = 1e-7

# Cubic fit of the cumulative basis from its values at u = 0, 1/3, 2/3, 1.
_U_FIT = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
_VANDER_INV = np.linalg.inv(np.vander(_U_FIT, 4, increasing=True))


def cumulative_basis(t: np.ndarray, i0: int, i1: int) -> np.ndarray:
    """
    Cumulative cubic B-spline basis on intervals ``i0 .. i1-1`` of clamped knots at ``t``.

    Parameters
    ----------
    t : numpy.ndarray, shape (N,)
        Strictly increasing knot stamps (s), ``N >= 2``; the end knots are taken four times.
    i0, i1 : int
        Interval range, ``0 <= i0 < i1 <= N - 1``.

    Returns
    -------
    numpy.ndarray, shape (i1 - i0, 3, 4)
        For interval ``i`` and ``k = 0, 1, 2``, the power coefficients (``u^0 .. u^3``, with
        ``u = (t - t_i)/h_i``) of ``Bt_{i+1+k}``.
    """
    n = t.shape[0]
    idx = np.arange(i0, i1)
    # Local knots k[m-2 .. m+3] (m the span index i + 3 in the clamped vector).
    kn = t[np.clip(idx[:, None] + np.arange(-2, 4)[None, :], 0, n - 1)]
    h = kn[:, 3] - kn[:, 2]
    x = kn[:, 2:3] + h[:, None] * _U_FIT[None, :]
    nb = [np.ones_like(x)]
    left = [None]
    right = [None]
    for j in range(1, 4):
        left.append(x - kn[:, 3 - j, None])
        right.append(kn[:, 2 + j, None] - x)
        saved = np.zeros_like(x)
        new = []
        for r in range(j):
            temp = nb[r] / (right[r + 1] + left[j - r])
            new.append(saved + right[r + 1] * temp)
            saved = left[j - r] * temp
        new.append(saved)
        nb = new
    # nb[0..3] = B_i .. B_{i+3} at the fit points; cumulative sums from the top.
    cum = np.stack([nb[1] + nb[2] + nb[3], nb[2] + nb[3], nb[3]], axis=1)
    return cum @ _VANDER_INV.T


def basis_one(kn) -> list[list[float]]:
    """
    ``cumulative_basis`` of one interval in closed form (what the compiled code computes).

    From its six local knots ``k0 .. k5`` (``k[m-2] .. k[m+3]``, interval ``[k2, k3]``, width
    ``h``); returns a (3, 4) list. With ``x = k2 + h u``, the Cox-de Boor pieces give
    ``B_i = h^2 (1 - u)^3 / ((k3 - k0)(k3 - k1))``, ``B_{i+3} = h^2 u^3 / ((k4 - k2)(k5 - k2))``
    and ``B_{i+2} + B_{i+3} = (x - k1)/(k4 - k1) N_{m-1,2} + (x - k2)^2 / ((k4 - k2) h)``, where
    ``N_{m-1,2} = (x - k1)(k3 - x)/((k3 - k1) h) + (k4 - x)(x - k2)/((k4 - k2) h)``; every
    denominator spans the interval, so clamped (repeated) end knots need no special case.
    """
    k0, k1, k2, k3, k4, k5 = kn
    h = k3 - k2
    d1 = k2 - k1
    a = 1.0 / (k3 - k1)
    r = h / (k4 - k2)
    c = h * h * a / (k3 - k0)
    # N_{m-1,2} = n0 + n1 u + n2 u^2, times (x - k1)/(k4 - k1) = dd (d1 + h u).
    n0 = a * d1
    n1 = a * (h - d1) + 1.0
    n2 = -a * h - r
    dd = 1.0 / (k4 - k1)
    return [[1.0 - c, 3.0 * c, -3.0 * c, c],
            [dd * d1 * n0, dd * (d1 * n1 + h * n0), dd * (d1 * n2 + h * n1) + r, dd * h * n2],
            [0.0, 0.0, 0.0, r * h / (k5 - k2)]]


def _rows(t: np.ndarray):
    """
    Every row of the interpolation system of samples at ``t``.

    Returns ``(cols, coef, interval)``: row ``r`` has coefficients ``coef[r]`` on the difference
    columns ``cols[r]`` (0-based: column ``j - 1`` is ``d_j``, ``N + 1`` columns), and is the
    relative row of ``interval[r]``, or an end row (``-1``). Relative rows multiply
    ``(d_{i+1}, d_{i+2}, d_{i+3})`` by the basis differences ``Bt(1) - Bt(0)``; the end rows are
    not-a-knot at ``t_1`` and ``t_{N-2}`` (``N = 2``: ``p'' = p''' = 0``; ``N = 3``:
    ``p''' = 0`` on both intervals).
    """
    n = t.shape[0]
    b = cumulative_basis(t, 0, n - 1)
    a = b[:, :, 0]
    e = b.sum(axis=2)
    rel = np.arange(n - 1)
    cols = [np.stack([rel, rel + 1, rel + 2, rel + 2], axis=1)]
    lin = np.zeros((n - 1, 4))
    lin[:, :3] = e - a
    coef = [lin]
    interval = [rel]
    end_cols, end_coef = [], []
    if n == 2:
        end_cols += [[0, 1, 2, 2]] * 2
        end_coef += [[*b[0, :, 2], 0.0], [*b[0, :, 3], 0.0]]
    elif n == 3:
        end_cols += [[0, 1, 2, 2], [1, 2, 3, 3]]
        end_coef += [[*b[0, :, 3], 0.0], [*b[1, :, 3], 0.0]]
    else:
        for k in (1, n - 2):
            third_left = 6.0 * b[k - 1, :, 3] / (t[k] - t[k - 1]) ** 3
            third_right = 6.0 * b[k, :, 3] / (t[k + 1] - t[k]) ** 3
            scale = (0.5 * (t[k + 1] - t[k - 1])) ** 3 / 6.0
            end_cols.append([k - 1, k, k + 1, k + 2])
            end_coef.append(scale * np.array([-third_left[0], third_right[0] - third_left[1],
                                              third_right[1] - third_left[2], third_right[2]]))
    cols.append(np.array(end_cols, dtype=int).reshape(-1, 4))
    coef.append(np.array(end_coef, dtype=float).reshape(-1, 4))
    interval.append(np.full(len(end_cols), -1))
    return np.concatenate(cols), np.concatenate(coef), np.concatenate(interval), b


def _matrix(cols, coef, n_cols: int, first: int = 0):
    """The rows as a sparse matrix over columns ``first ..``; returns it and the fixed part."""
    rows = np.repeat(np.arange(cols.shape[0]), 4)
    c = cols.ravel()
    k = coef.ravel()
    free = (c >= first) & (k != 0.0)
    mat = csc_matrix((k[free], (rows[free], c[free] - first)),
                     shape=(cols.shape[0], n_cols - first))
    return mat


def _rotation_residual(dr, cols, coef, interval, b, q):
    """
    Residuals of every row at rotation differences ``dr`` (..., N + 1, 3).

    Relative row of interval ``i``: ``log(D_i^-1 exp(-a2 w_{i+2}) exp((e1 - a1) w_{i+1})
    exp(e2 w_{i+2}) exp(e3 w_{i+3}))`` with ``D_i = q_i^-1 q_{i+1}``; end rows are linear.
    """
    rel = interval >= 0
    i = interval[rel]
    a = b[i, :, 0]
    e = b[i].sum(axis=2)
    w1, w2, w3 = dr[..., i, :], dr[..., i + 1, :], dr[..., i + 2, :]
    prod = so3.between(q[i + 1], q[i])
    for factor, w in ((-a[:, 1], w2), (e[:, 0] - a[:, 0], w1), (e[:, 1], w2), (e[:, 2], w3)):
        prod = so3.compose(prod, so3.exp(factor[:, None] * w))
    out = np.empty(dr.shape[:-2] + (cols.shape[0], 3))
    out[..., rel, :] = so3.log(prod)
    end = ~rel
    out[..., end, :] = np.einsum('rk,...rkx->...rx', coef[end], dr[..., cols[end], :])
    return out


def _newton(residual, jacobian, x0, what: str):
    """Newton's method with checked (halved) large steps, to ``NEWTON_STEP_TOL_RAD``."""
    x = x0.copy()
    res = residual(x)
    for _ in range(NEWTON_MAX_ITERATIONS):
        step = jacobian(x)(res.ravel()).reshape(x.shape)
        size = float(np.max(np.abs(step)))
        if not np.isfinite(size):
            break
        before = float(np.max(np.abs(res)))
        scale = 1.0
        for _ in range(NEWTON_MAX_HALVINGS + 1):
            trial = x - scale * step
            res_trial = residual(trial)
            if size * scale < NEWTON_CHECK_STEP_RAD or np.max(np.abs(res_trial)) < before:
                break
            scale *= 0.5
        x, res = trial, res_trial
        if size < NEWTON_STEP_TOL_RAD:
            return x
    raise ConvergenceError(f'{what}: Newton did not converge in {NEWTON_MAX_ITERATIONS} steps')


def _colour_jacobian(residual, x, free_lo: int):
    """
    Sparse Jacobian of ``residual`` at ``x`` (N + 1, 3) over columns ``free_lo ..``.

    Every row touches at most four consecutive columns, so columns four apart never share a
    row: twelve central-difference pairs (four colours, three components) give every block.
    """
    ncol = x.shape[0] - free_lo
    probes = np.zeros((12, 2) + x.shape)
    for colour in range(4):
        for comp in range(3):
            k = 3 * colour + comp
            probes[k, 0, free_lo + colour::4, comp] = JACOBIAN_STEP_RAD
            probes[k, 1, free_lo + colour::4, comp] = -JACOBIAN_STEP_RAD
    res = residual(x[None, None] + probes)
    diff = (res[:, 0] - res[:, 1]) / (2.0 * JACOBIAN_STEP_RAD)   # (12, R, 3)
    return diff, ncol


def solve_rotation(t: np.ndarray, q_xyzw: np.ndarray, dr0: np.ndarray) -> np.ndarray:
    """
    Rotation differences ``(N + 1, 3)`` of samples ``t``, ``q_xyzw``: Newton from ``dr0``.

    Raises
    ------
    ConvergenceError
        If Newton does not converge.
    """
    cols, coef, interval, b = _rows(t)
    n_cols = t.shape[0] + 1

    def residual(dr):
        return _rotation_residual(dr, cols, coef, interval, b, q_xyzw)

    def jacobian(dr):
        diff, _ = _colour_jacobian(residual, dr, 0)
        # Block (row r, column c, component b) is diff[3 * (c % 4) + b, r]; relative rows
        # repeat their last column in slot 3 with a zero coefficient, which is skipped.
        r, slot = np.nonzero((coef != 0.0) | (np.arange(4) < 3))
        c = cols[r, slot]
        keep = (slot < 3) | (c != cols[r, 2])
        r, c = r[keep], c[keep]
        rows = 3 * r[:, None, None] + np.arange(3)[None, :, None]          # (K, 3 a, 1)
        cc = 3 * c[:, None, None] + np.arange(3)[None, None, :]            # (K, 1, 3 b)
        vals = diff[3 * (c % 4)[:, None] + np.arange(3)[None, :], r[:, None]]  # (K, 3 b, 3 a)
        rows, cc = np.broadcast_arrays(rows, cc)
        mat = csc_matrix((np.swapaxes(vals, 1, 2).ravel(), (rows.ravel(), cc.ravel())),
                         shape=(3 * cols.shape[0], 3 * n_cols))
        return splu(mat).solve

    return _newton(residual, jacobian, np.asarray(dr0, dtype=np.float64),
                   f'spline rotation solve (samples {t.shape[0]})')


class ReferenceSpline:
    """
    The ``spline`` method by the book: batch build, exact window appends, evaluation.

    Parameters
    ----------
    t_s, p_xyz, q_xyzw : numpy.ndarray
        As ``InterpolatingSplineSegment``.
    window : int
        The append window (differences re-solved per append).
    """

    def __init__(self, t_s, p_xyz, q_xyzw, window: int = 20):
        self.t = np.array(t_s, dtype=np.float64)
        self.p = np.array(p_xyz, dtype=np.float64)
        self.q = np.array(q_xyzw, dtype=np.float64)
        self.window = window
        self._solve_all()

    def _linear_start(self, cols, coef, interval):
        """Translation differences and the rotation's linear start (the Jacobian at w = 0)."""
        n = self.t.shape[0]
        mat = _matrix(cols, coef, n + 1)
        rhs = np.zeros((cols.shape[0], 6))
        rel = interval >= 0
        i = interval[rel]
        rhs[rel, :3] = self.p[i + 1] - self.p[i]
        rhs[rel, 3:] = so3.log(so3.between(self.q[i], self.q[i + 1]))
        sol = splu(mat).solve(rhs)
        return sol[:, :3], sol[:, 3:]

    def _solve_all(self):
        cols, coef, interval, _ = _rows(self.t)
        self.dp, dr0 = self._linear_start(cols, coef, interval)
        self.dr = solve_rotation(self.t, self.q, dr0)

    def append(self, t_s: float, p_xyz, q_xyzw) -> None:
        """Add one newer sample; re-solve the last ``window`` differences exactly."""
        self.t = np.append(self.t, t_s)
        self.p = np.vstack([self.p, p_xyz])
        self.q = np.vstack([self.q, q_xyzw])
        n = self.t.shape[0]
        first = n + 1 - self.window
        if first < 4:
            self._solve_all()
            return
        cols, coef, interval, b = _rows(self.t)
        # The window's square system: relative rows of intervals first-1 .. n-2, the end row at
        # t_{n-2}; columns before first are fixed.
        keep = (interval >= first - 1) | ((interval < 0) & (cols[:, 0] == n - 3))
        cols, coef, interval = cols[keep], coef[keep], interval[keep]
        dp = np.vstack([self.dp, self.dp[-1]])
        mat = _matrix(cols, coef, n + 1, first).toarray()
        fixed = _matrix(cols, coef, n + 1).toarray()[:, :first] @ dp[:first]
        rhs = -fixed
        rel = interval >= 0
        i = interval[rel]
        rhs[rel] += self.p[i + 1] - self.p[i]
        dp[first:] = np.linalg.solve(mat, rhs)
        self.dp = dp
        # Rotation: Newton from the previous solution, the new difference where the last
        # relative row, linearised, puts it.
        a = b[n - 2, :, 0]
        e = b[n - 2].sum(axis=1)
        d = so3.log(so3.between(self.q[n - 2], self.q[n - 1]))
        guess = (d - (e[0] - a[0]) * self.dr[n - 2] - (e[1] - a[1]) * self.dr[n - 1]) / e[2]
        dr = np.vstack([self.dr, guess])

        def residual(x):
            return _rotation_residual(x, cols, coef, interval, b, self.q)

        def jacobian(x):
            n_free = 3 * (n + 1 - first)
            probes = np.zeros((n_free,) + x.shape)
            j = np.arange(n_free)
            probes[j, first + j // 3, j % 3] = JACOBIAN_STEP_RAD
            diff = (residual(x + probes) - residual(x - probes)) / (2.0 * JACOBIAN_STEP_RAD)
            inverse = np.linalg.inv(diff.reshape(n_free, -1).T)

            def solve(v):
                out = np.zeros_like(x)
                out[first:] = (inverse @ v).reshape(-1, 3)
                return out
            return solve

        self.dr = _newton(residual, jacobian, dr, f'spline append window (samples {n})')

    def _interval(self, x):
        i = np.searchsorted(self.t, x, side='right') - 1
        return np.clip(i, 0, self.t.shape[0] - 2)

    def _factors(self, x, order: int):
        """Basis values (and derivatives) of the three factors at ``x``, per stamp."""
        i = self._interval(x)
        b = cumulative_basis(self.t, 0, self.t.shape[0] - 1)[i]
        h = self.t[i + 1] - self.t[i]
        u = (x - self.t[i]) / h
        powers = np.stack([np.ones_like(u), u, u * u, u ** 3], axis=1)
        d_powers = np.stack([np.zeros_like(u), np.ones_like(u), 2.0 * u, 3.0 * u * u], axis=1)
        beta = np.einsum('mkj,mj->mk', b, powers)
        beta_dot = np.einsum('mkj,mj->mk', b, d_powers) / h[:, None]
        return i, b, beta, beta_dot

    def evaluate(self, x):
        """Positions and quaternions at ``x`` (s)."""
        x = np.asarray(x, dtype=np.float64)
        i, b, beta, _ = self._factors(x, 0)
        a = b[:, :, 0]
        p = self.p[i].copy()
        q = so3.compose(self.q[i], so3.exp(-a[:, 1, None] * self.dr[i + 1]))
        for k in range(3):
            p += (beta[:, k] - a[:, k])[:, None] * self.dp[i + k]
            scale = beta[:, k] - (a[:, 0] if k == 0 else 0.0)
            q = so3.compose(q, so3.exp(scale[:, None] * self.dr[i + k]))
        return p, q

    def velocity(self, x):
        """Linear (parent) and angular (body) velocity at ``x``."""
        x = np.asarray(x, dtype=np.float64)
        i, b, beta, beta_dot = self._factors(x, 1)
        a = b[:, :, 0]
        v = np.zeros((x.shape[0], 3))
        omega = np.zeros((x.shape[0], 3))
        for k in range(3):
            v += beta_dot[:, k, None] * self.dp[i + k]
            scale = beta[:, k] - (a[:, 0] if k == 0 else 0.0)
            factor = so3.exp(scale[:, None] * self.dr[i + k])
            # omega of R E_k: E_k^T omega + (d scale/dt) w_k
            omega = so3.rotate(so3.inverse(factor), omega) + beta_dot[:, k, None] * self.dr[i + k]
        return v, omega
