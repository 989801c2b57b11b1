"""
Closed-form alignment of matched positions: rigid (SE(3)) or similarity (Sim(3)), Umeyama.

Umeyama, "Least-squares estimation of transformation parameters between two point patterns",
IEEE TPAMI 13(4), 1991: the rotation from the SVD of the cross-covariance, the scale (Sim(3)
only) from the singular values over the variance of the points moved.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pose_interp.core import so3
from pose_interp.core.errors import ConfigError, NotEnoughDataError, ShapeError

#: ``none``: positions compared as given; ``se3``: rotation + translation; ``sim3``: and scale.
ALIGNMENTS = ('none', 'se3', 'sim3')
#: Fewer points than this do not fix a rotation.
MIN_ALIGNMENT_POINTS = 3


@dataclass(frozen=True, eq=False)
class Alignment:
    """
    ``p_to ~ scale * R p_from + translation_m`` and what is left of the difference.

    Attributes
    ----------
    mode : str
        One of ``ALIGNMENTS``.
    rotation_xyzw : numpy.ndarray, shape (4,)
    translation_m : numpy.ndarray, shape (3,)
    scale : float
        1.0 unless ``mode == 'sim3'``.
    rms_m, max_m : float
        Of ``|scale R p_from + t - p_to|`` over the points.
    n_points : int
    """

    mode: str
    rotation_xyzw: np.ndarray
    translation_m: np.ndarray
    scale: float
    rms_m: float
    max_m: float
    n_points: int

    def apply(self, p_xyz) -> np.ndarray:
        """Positions of the ``from`` frame, shape (N, 3), moved into the ``to`` frame."""
        p = np.asarray(p_xyz, dtype=np.float64)
        return self.scale * so3.rotate(self.rotation_xyzw, p) + self.translation_m


def align_positions(p_from, p_to, mode: str = 'se3') -> Alignment:
    """
    The least-squares ``mode`` alignment of matched points ``p_from`` onto ``p_to``.

    Parameters
    ----------
    p_from, p_to : array_like, shape (N, 3)
        Matched, finite positions; for ``se3``/``sim3`` ``N >= 3`` and not all collinear.
    mode : {'none', 'se3', 'sim3'}

    Returns
    -------
    Alignment

    Raises
    ------
    ConfigError
        An unknown ``mode``.
    ShapeError, NotEnoughDataError
        Mismatched shapes; fewer than ``MIN_ALIGNMENT_POINTS`` points.
    """
    if mode not in ALIGNMENTS:
        raise ConfigError(f'alignment must be one of {ALIGNMENTS}, got {mode!r}')
    a = np.asarray(p_from, dtype=np.float64)
    b = np.asarray(p_to, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ShapeError(f'p_from and p_to must both be (N, 3), got {a.shape} and {b.shape}')
    if mode == 'none':
        rot, trans, scale = np.eye(3), np.zeros(3), 1.0
        if a.shape[0] == 0:
            raise NotEnoughDataError('alignment needs at least 1 point, got 0')
    else:
        if a.shape[0] < MIN_ALIGNMENT_POINTS:
            raise NotEnoughDataError(f'{mode} alignment needs at least {MIN_ALIGNMENT_POINTS} '
                                     f'points, got {a.shape[0]}')
        mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
        da, db = a - mu_a, b - mu_b
        u, sing, vt = np.linalg.svd(db.T @ da / a.shape[0])
        # The sign flip keeps a proper rotation when the best orthogonal fit is a reflection.
        flip = np.array([1.0, 1.0, -1.0 if np.linalg.det(u) * np.linalg.det(vt) < 0 else 1.0])
        rot = (u * flip) @ vt
        scale = 1.0
        if mode == 'sim3':
            var_a = float(np.mean(np.sum(da ** 2, axis=1)))
            if var_a == 0.0:
                raise NotEnoughDataError('sim3 alignment: every p_from point is the same')
            scale = float(np.sum(sing * flip) / var_a)
        trans = mu_b - scale * rot @ mu_a
    err = np.linalg.norm(scale * a @ rot.T + trans - b, axis=1)
    return Alignment(mode=mode, rotation_xyzw=so3.xyzw_from_matrix(rot), translation_m=trans,
                     scale=scale, rms_m=float(np.sqrt(np.mean(err ** 2))),
                     max_m=float(np.max(err)), n_points=int(a.shape[0]))
