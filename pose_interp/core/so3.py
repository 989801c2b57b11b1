"""
SO(3) and Spin(3) building blocks on raw arrays.

Quaternions are ``(..., 4)`` arrays in ``(x, y, z, w)`` order (Hamilton convention, as in ROS
messages and scipy); rotation vectors are ``(..., 3)`` arrays (axis times angle, radians).
``compose(q_a_b, q_b_c)`` gives ``q_a_c``. Conversions to and from matrices go through scipy;
the small vectorised products are written here because a scipy ``Rotation`` round trip costs more
than the arithmetic for the shapes the splines use.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from pose_interp.core.errors import InvalidQuaternionError, ShapeError

# A quaternion whose norm is further than this from 1 is refused rather than normalised: it is
# not a rounding error (4-decimal files are ~1e-4 off) but a corrupt or uninitialised value.
QUAT_NORM_TOLERANCE = 1e-2
# Below this angle (rad) exp and log use their Taylor series; the closed forms lose digits there.
SMALL_ANGLE_RAD = 1e-6


def _check_last_axis(a: np.ndarray, n: int, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != n:
        raise ShapeError(f'{name} must have shape (..., {n}), got {a.shape}')
    return a


def normalize_xyzw(q_xyzw: np.ndarray, *, name: str = 'q_xyzw') -> np.ndarray:
    """
    Validate and normalise quaternions.

    Parameters
    ----------
    q_xyzw : array_like, shape (..., 4)
        Quaternions, any sign, norm within ``QUAT_NORM_TOLERANCE`` of one.
    name : str
        Name used in error messages.

    Returns
    -------
    numpy.ndarray, shape (..., 4)
        Unit quaternions (signs kept).

    Raises
    ------
    InvalidQuaternionError
        On NaN, inf, zero norm or a norm too far from one; the message names the first
        offending index and value.
    """
    q = _check_last_axis(q_xyzw, 4, name)
    norm = np.linalg.norm(q, axis=-1)
    bad = ~np.isfinite(norm) | (np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE)
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        idx = index[0] if len(index) == 1 else index
        value = q[index] if index else q
        raise InvalidQuaternionError(
            f'{name}[{idx}] = {np.array2string(value, precision=6)} is not a unit quaternion '
            f'(norm {norm[index] if index else norm:.6g}, tolerance {QUAT_NORM_TOLERANCE})')
    return q / norm[..., None]


def xyzw_from_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """Reorder ``(..., 4)`` quaternions from ``(w, x, y, z)`` to ``(x, y, z, w)``."""
    q = _check_last_axis(q_wxyz, 4, 'q_wxyz')
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def wxyz_from_xyzw(q_xyzw: np.ndarray) -> np.ndarray:
    """Reorder ``(..., 4)`` quaternions from ``(x, y, z, w)`` to ``(w, x, y, z)``."""
    q = _check_last_axis(q_xyzw, 4, 'q_xyzw')
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def compose(q_a_b: np.ndarray, q_b_c: np.ndarray) -> np.ndarray:
    """Hamilton product ``q_a_c = q_a_b * q_b_c`` of ``(..., 4)`` xyzw quaternions (broadcasts)."""
    x1, y1, z1, w1 = np.moveaxis(np.asarray(q_a_b, dtype=np.float64), -1, 0)
    x2, y2, z2, w2 = np.moveaxis(np.asarray(q_b_c, dtype=np.float64), -1, 0)
    return np.stack([
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    ], axis=-1)


def inverse(q_a_b: np.ndarray) -> np.ndarray:
    """Inverse (conjugate) of unit ``(..., 4)`` xyzw quaternions: ``q_b_a``."""
    q = np.array(q_a_b, dtype=np.float64, copy=True)
    q[..., :3] *= -1.0
    return q


def between(q_w_a: np.ndarray, q_w_b: np.ndarray) -> np.ndarray:
    """Relative rotation ``q_a_b = inverse(q_w_a) * q_w_b``."""
    return compose(inverse(q_w_a), q_w_b)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    Cross products of ``(..., 3)`` vectors (broadcast), as ``numpy.cross`` computes them.

    The same products and differences, so the same bits; ``numpy.cross`` spends most of a
    call on a few vectors in axis handling (``benchmarks/bench_core_speed.py``, "velocity").
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack(np.broadcast_arrays(ay * bz - az * by, az * bx - ax * bz,
                                        ax * by - ay * bx), axis=-1)


def rotate(q_a_b: np.ndarray, v_b: np.ndarray) -> np.ndarray:
    """Rotate ``(..., 3)`` vectors from frame b into frame a by unit quaternions ``q_a_b``."""
    q = np.asarray(q_a_b, dtype=np.float64)
    v = np.asarray(v_b, dtype=np.float64)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def exp(rotvec: np.ndarray) -> np.ndarray:
    """
    Exponential map: rotation vectors ``(..., 3)`` to unit xyzw quaternions ``(..., 4)``.

    Uses the Taylor series below ``SMALL_ANGLE_RAD``; exact for any angle (no wrap needed).
    """
    r = _check_last_axis(rotvec, 3, 'rotvec')
    angle = np.linalg.norm(r, axis=-1)
    half = 0.5 * angle
    small = angle < SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, angle)
    # sin(angle/2)/angle, with its series 1/2 - angle^2/48 near zero.
    scale = np.where(small, 0.5 - angle * angle / 48.0, np.sin(half) / safe)
    return np.concatenate([r * scale[..., None], np.cos(half)[..., None]], axis=-1)


def log(q_xyzw: np.ndarray) -> np.ndarray:
    """
    Logarithm map: unit xyzw quaternions ``(..., 4)`` to rotation vectors ``(..., 3)``.

    The sign of ``q`` does not matter; the result has angle in ``[0, pi]``. Stable near the
    identity (series) and near pi (``atan2`` on the vector norm, not ``acos`` of w).
    """
    q = _check_last_axis(q_xyzw, 4, 'q_xyzw')
    sign = np.where(q[..., 3:4] < 0.0, -1.0, 1.0)
    v = q[..., :3] * sign
    w = q[..., 3] * sign[..., 0]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 0.5 * SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, s)
    # angle/s, with its series 2/w * (1 + s^2/(3 w^2)) near zero (w ~ 1 there).
    scale = np.where(small, 2.0 / w * (1.0 + s * s / (3.0 * w * w)), angle / safe)
    return v * scale[..., None]


def angle_between(q_w_a: np.ndarray, q_w_b: np.ndarray) -> np.ndarray:
    """Geodesic distance (the natural metric on SO(3)) in radians, in ``[0, pi]``; sign-blind."""
    rel = between(q_w_a, q_w_b)
    s = np.linalg.norm(rel[..., :3], axis=-1)
    return 2.0 * np.arctan2(s, np.abs(rel[..., 3]))


def slerp(q0_xyzw: np.ndarray, q1_xyzw: np.ndarray, u: np.ndarray) -> np.ndarray:
    """
    Spherical linear interpolation along the shortest arc: ``q0 * exp(u * log(q0^-1 q1))``.

    ``u`` broadcasts against the leading axes; ``u = 0`` gives ``q0`` and ``u = 1`` gives ``q1``
    or ``-q1`` (the same rotation).
    """
    u = np.asarray(u, dtype=np.float64)
    rel = between(q0_xyzw, q1_xyzw)
    return compose(q0_xyzw, exp(log(rel) * u[..., None]))


def make_continuous(q_xyzw: np.ndarray) -> np.ndarray:
    """
    Flip signs along axis 0 so that consecutive quaternions have a non-negative dot product.

    Parameters
    ----------
    q_xyzw : array_like, shape (N, 4)

    Returns
    -------
    numpy.ndarray, shape (N, 4)
        The same rotations on one sheet of the double cover.
    """
    q = np.array(q_xyzw, dtype=np.float64, copy=True)
    if q.shape[0] < 2:
        return q
    dots = np.einsum('ij,ij->i', q[1:], q[:-1])
    flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    return q


def canonical(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternions with ``w >= 0`` (the same rotations)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices ``(..., 3, 3)`` with ``hat(a) @ b == cross(a, b)``."""
    v = _check_last_axis(v, 3, 'v')
    x, y, z = np.moveaxis(v, -1, 0)
    zero = np.zeros_like(x)
    return np.stack([
        np.stack([zero, -z, y], axis=-1),
        np.stack([z, zero, -x], axis=-1),
        np.stack([-y, x, zero], axis=-1),
    ], axis=-2)


def matrix_from_xyzw(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from xyzw quaternions (through scipy)."""
    q = _check_last_axis(q_xyzw, 4, 'q_xyzw')
    flat = Rotation.from_quat(q.reshape(-1, 4)).as_matrix()
    return flat.reshape(q.shape[:-1] + (3, 3))


def xyzw_from_matrix(m: np.ndarray) -> np.ndarray:
    """
    Unit xyzw quaternions from ``(..., 3, 3)`` rotation matrices.

    Through scipy, which projects slightly non-orthogonal input onto SO(3).
    """
    m = np.asarray(m, dtype=np.float64)
    if m.ndim < 2 or m.shape[-2:] != (3, 3):
        raise ShapeError(f'rotation matrices must have shape (..., 3, 3), got {m.shape}')
    flat = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat()
    return flat.reshape(m.shape[:-2] + (4,))


# Below this angle (rad) the Jacobian coefficients use their series (the closed forms cancel).
JACOBIAN_SERIES_BELOW_RAD = 1e-4


def _jacobian_coefficients(theta: np.ndarray):
    """(1 - cos t)/t^2, (t - sin t)/t^3 and 1/t^2 - (1 + cos t)/(2 t sin t), stable near 0."""
    t2 = theta * theta
    small = theta < JACOBIAN_SERIES_BELOW_RAD
    safe = np.where(small, 1.0, theta)
    safe2 = safe * safe
    a = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(safe)) / safe2)
    b = np.where(small, 1.0 / 6.0 - t2 / 120.0, (safe - np.sin(safe)) / (safe2 * safe))
    with np.errstate(divide='ignore', invalid='ignore'):
        c = np.where(small, 1.0 / 12.0 + t2 / 720.0,
                     1.0 / safe2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    return a, b, c


def right_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """
    Right Jacobian ``Jr(phi)`` of SO(3), shape ``(..., 3, 3)``.

    ``exp(phi + d) ~ exp(phi) exp(Jr(phi) d)`` for small ``d``.
    """
    r = _check_last_axis(rotvec, 3, 'rotvec')
    a, b, _ = _jacobian_coefficients(np.linalg.norm(r, axis=-1))
    k = hat(r)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye - a[..., None, None] * k + b[..., None, None] * (k @ k)


def right_jacobian_inv(rotvec: np.ndarray) -> np.ndarray:
    """
    Inverse right Jacobian, ``(..., 3, 3)``: ``log(exp(phi) exp(d)) ~ phi + Jr^-1(phi) d``.

    Singular at an angle of ``2 pi``; fine on ``[0, pi]`` where ``log`` returns.
    """
    r = _check_last_axis(rotvec, 3, 'rotvec')
    _, _, c = _jacobian_coefficients(np.linalg.norm(r, axis=-1))
    k = hat(r)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + 0.5 * k + c[..., None, None] * (k @ k)


def matrix_from_xyzw_direct(q_xyzw: np.ndarray) -> np.ndarray:
    """
    Rotation matrices ``(..., 3, 3)`` of unit xyzw quaternions by the closed form.

    No scipy round trip; for the small batches of the spline solvers.
    """
    q = np.asarray(q_xyzw, dtype=np.float64)
    x, y, z, w = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.stack([
        np.stack([1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)], axis=-1),
        np.stack([2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)], axis=-1),
        np.stack([2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)], axis=-1),
    ], axis=-2)


# ---------------------------------------------------------------------------------------------
# Scalar helpers on plain tuples: the same operations for one quaternion at a time. The methods'
# scalar paths (``Segment.evaluate_one``) use them because numpy's per-call overheads cost more
# than the arithmetic for one pose (``benchmarks/bench_core_speed.py``, "one pose").

#: Below this sine of the angle between two quaternions ``slerp_tuple`` falls back to a
#: normalised lerp (the sine ratio is 0/0 there and the lerp is exact to rounding).
SLERP_LERP_BELOW = 1e-12


def exp_tuple(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """``exp`` of one rotation vector ``(x, y, z)``: an xyzw 4-tuple."""
    angle = math.sqrt(x * x + y * y + z * z)
    # Below SMALL_ANGLE_RAD the scalar exp uses its series, as exp does.
    if angle < SMALL_ANGLE_RAD:
        k = 0.5 - angle * angle / 48.0
    else:
        k = math.sin(0.5 * angle) / angle
    return (x * k, y * k, z * k, math.cos(0.5 * angle))


def log_tuple(q_xyzw) -> tuple[float, float, float]:
    """``log`` of one unit xyzw 4-tuple: a rotation vector 3-tuple (the same branches)."""
    x, y, z, w = q_xyzw
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 0.5 * SMALL_ANGLE_RAD:
        k = 2.0 / w * (1.0 + s * s / (3.0 * w * w))
    else:
        k = 2.0 * math.atan2(s, w) / s
    return (x * k, y * k, z * k)


def compose_tuple(q_a_b, q_b_c) -> tuple[float, float, float, float]:
    """``compose`` of two xyzw 4-tuples: ``q_a_c``."""
    x1, y1, z1, w1 = q_a_b
    x2, y2, z2, w2 = q_b_c
    return (w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2)


def rotate_tuple(q_a_b, v_b) -> tuple[float, float, float]:
    """``rotate`` of one 3-tuple by one unit xyzw 4-tuple in plain floats."""
    ux, uy, uz, w = q_a_b
    vx, vy, vz = v_b
    tx = 2.0 * (uy * vz - uz * vy)
    ty = 2.0 * (uz * vx - ux * vz)
    tz = 2.0 * (ux * vy - uy * vx)
    return (vx + w * tx + uy * tz - uz * ty,
            vy + w * ty + uz * tx - ux * tz,
            vz + w * tz + ux * ty - uy * tx)


def slerp_tuple(q0_xyzw, q1_xyzw, u: float) -> tuple[float, float, float, float]:
    """Shortest-arc ``slerp`` of two xyzw 4-tuples (``q1`` flipped if the dot is < 0)."""
    x0, y0, z0, w0 = q0_xyzw
    x1, y1, z1, w1 = q1_xyzw
    dot = x0 * x1 + y0 * y1 + z0 * z1 + w0 * w1
    if dot < 0.0:
        x1, y1, z1, w1, dot = -x1, -y1, -z1, -w1, -dot
    # sin of the half angle from the norm of the cross terms keeps precision near identity.
    theta = math.atan2(math.sqrt(max(0.0, 1.0 - dot * dot)), dot)
    s = math.sin(theta)
    if s < SLERP_LERP_BELOW:
        a, b = 1.0 - u, u
    else:
        a = math.sin((1.0 - u) * theta) / s
        b = math.sin(u * theta) / s
    x = a * x0 + b * x1
    y = a * y0 + b * y1
    z = a * z0 + b * z1
    w = a * w0 + b * w1
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / n, y / n, z / n, w / n)
