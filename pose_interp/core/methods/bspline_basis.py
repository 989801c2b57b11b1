"""
Non-uniform B-spline basis functions and their derivatives, vectorised over query times.

For a degree ``d`` spline on a knot vector ``tau`` the ``d + 1`` basis functions that are nonzero
on the knot span ``[tau_s, tau_s+1)`` are ``B_s-d .. B_s``; they depend only on the ``2 d``
knots ``tau_s-d+1 .. tau_s+d``. ``basis_derivatives`` takes those local knots per query and
returns the values and the first ``n_derivatives`` time derivatives (Cox-de Boor recursion with
the derivative recursion of Piegl and Tiller, *The NURBS Book*, algorithm A2.3). The cumulative
weights of Kim, Kim and Shin are the reverse cumulative sums ``cumulative_from_basis``.
"""

from __future__ import annotations

import numpy as np

from pose_interp.core.errors import ShapeError


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    # Repeated (clamped) knots give 0/0 terms whose basis function is identically zero there.
    out = np.zeros(np.broadcast(num, den).shape)
    np.divide(num, den, out=out, where=den != 0.0)
    return out


def basis_derivatives(local_knots: np.ndarray, x: np.ndarray, degree: int,
                      n_derivatives: int = 2) -> np.ndarray:
    """
    Nonzero B-spline basis functions and their derivatives on each query's knot span.

    Parameters
    ----------
    local_knots : numpy.ndarray, shape (M, 2 * degree)
        Per query, the knots ``tau_s-d+1 .. tau_s+d`` around its span ``[tau_s, tau_s+1)``
        (columns ``degree - 1`` and ``degree`` bound the span; they must differ).
    x : numpy.ndarray, shape (M,)
        Query parameters (seconds), inside their spans (the closed end is accepted).
    degree : int
        Polynomial degree ``d >= 0``.
    n_derivatives : int
        Highest derivative order returned.

    Returns
    -------
    numpy.ndarray, shape (n_derivatives + 1, M, degree + 1)
        ``out[k, m, j]`` is the ``k``-th derivative of ``B_s-d+j`` at ``x[m]``
        (zero for ``k > degree``).
    """
    x = np.asarray(x, dtype=np.float64)
    kn = np.asarray(local_knots, dtype=np.float64)
    d = int(degree)
    m = x.shape[0]
    if kn.shape != (m, 2 * d):
        raise ShapeError(f'local_knots must have shape ({m}, {2 * d}), got {kn.shape}')
    out = np.zeros((n_derivatives + 1, m, d + 1))
    if d == 0:
        out[0] = 1.0
        return out
    # Knot tau_s+k (k may be negative) is column d - 1 + k.
    left = [None] + [x - kn[:, d - j] for j in range(1, d + 1)]
    right = [None] + [kn[:, d - 1 + j] - x for j in range(1, d + 1)]
    # ndu[j][r]: upper triangle holds basis values of increasing degree, lower triangle the
    # knot differences used by the derivative recursion (Piegl and Tiller's layout).
    ndu = [[None] * (d + 1) for _ in range(d + 1)]
    ndu[0][0] = np.ones(m)
    for j in range(1, d + 1):
        saved = np.zeros(m)
        for r in range(j):
            ndu[j][r] = right[r + 1] + left[j - r]
            temp = _safe_div(ndu[r][j - 1], ndu[j][r])
            ndu[r][j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j][j] = saved
    for j in range(d + 1):
        out[0, :, j] = ndu[j][d]
    n_der = min(n_derivatives, d)
    for r in range(d + 1):
        a = [[np.zeros(m) for _ in range(d + 1)] for _ in range(2)]
        s1, s2 = 0, 1
        a[0][0] = np.ones(m)
        for k in range(1, n_der + 1):
            acc = np.zeros(m)
            rk = r - k
            pk = d - k
            if r >= k:
                a[s2][0] = _safe_div(a[s1][0], ndu[pk + 1][rk])
                acc = acc + a[s2][0] * ndu[rk][pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = k - 1 if r - 1 <= pk else d - r
            for j in range(j1, j2 + 1):
                a[s2][j] = _safe_div(a[s1][j] - a[s1][j - 1], ndu[pk + 1][rk + j])
                acc = acc + a[s2][j] * ndu[rk + j][pk]
            if r <= pk:
                a[s2][k] = _safe_div(-a[s1][k - 1], ndu[pk + 1][r])
                acc = acc + a[s2][k] * ndu[r][pk]
            out[k, :, r] = acc
            s1, s2 = s2, s1
    factor = float(d)
    for k in range(1, n_der + 1):
        out[k] *= factor
        factor *= d - k
    return out


def cumulative_from_basis(basis: np.ndarray) -> np.ndarray:
    """
    Cumulative weights ``B~_j = sum_{l >= j} B_l`` over the last axis (any leading axes).

    Column 0 of the result is the sum of all (1 for values by the partition of unity, 0 for
    derivatives); the cumulative form uses columns ``1..`` as the increments' weights.
    """
    return np.flip(np.cumsum(np.flip(basis, axis=-1), axis=-1), axis=-1)
