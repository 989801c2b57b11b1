"""clean_samples: stable sorting, duplicate stamps, invalid rows, and the report."""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp.core.errors import (
    ConfigError,
    InvalidPositionError,
    InvalidQuaternionError,
    NonMonotonicTimeError,
)
from pose_interp.core.samples import clean_samples
from pose_interp.core.spline import PoseSpline

IDENTITY = [0.0, 0.0, 0.0, 1.0]


def _rows(stamps):
    n = len(stamps)
    p = np.arange(3 * n, dtype=float).reshape(n, 3)
    q = np.tile(IDENTITY, (n, 1))
    return np.array(stamps, dtype=np.int64), p, q


def test_sorts_stably_and_keeps_the_first_duplicate():
    t, p, q = _rows([30, 10, 20, 10, 40, 20])
    q[3] = [0.0, 0.0, 1.0, 0.0]              # the second stamp-10 row has another pose
    t2, p2, q2, report = clean_samples(t, p, q)
    assert t2.tolist() == [10, 20, 30, 40]
    np.testing.assert_array_equal(p2, p[[1, 2, 0, 4]])
    assert not report.was_sorted and report.changed
    assert report.duplicate_indices == (3, 5)
    assert report.conflicting_duplicate_indices == (3, 5)
    assert report.n_in == 6 and report.n_out == 4
    assert '2 duplicate stamps dropped' in report.summary()
    PoseSpline(t2, p2, q2, method='linear')  # acceptable as is


def test_duplicates_can_be_an_error_naming_rows_and_stamp():
    t, p, q = _rows([10, 20, 20, 30])
    with pytest.raises(NonMonotonicTimeError, match='t_ns = 20 at rows 1 and 2'):
        clean_samples(t, p, q, duplicates='error')
    with pytest.raises(ConfigError, match='duplicates'):
        clean_samples(t, p, q, duplicates='last')


def test_invalid_rows_raise_or_are_dropped():
    t, p, q = _rows([10, 20, 30, 40])
    p[1, 2] = np.inf
    q[3] = [0.0, 0.0, 0.0, 0.0]
    with pytest.raises(InvalidPositionError, match=r'p_xyz\[1\]'):
        clean_samples(t, p, q)
    p_ok = p.copy()
    p_ok[1, 2] = 0.0
    with pytest.raises(InvalidQuaternionError, match=r'q_xyzw\[3\]'):
        clean_samples(t, p_ok, q)
    t2, p2, q2, report = clean_samples(t, p, q, drop_invalid=True)
    assert t2.tolist() == [10, 30]
    assert report.invalid_indices == (1, 3)


def test_clean_input_is_unchanged_and_quaternions_normalised():
    t, p, q = _rows([1, 2, 3])
    q[1] = [0.0, 0.0, 0.0, 1.00005]
    t2, p2, q2, report = clean_samples(t, p, q)
    assert not report.changed and report.was_sorted
    np.testing.assert_allclose(np.linalg.norm(q2, axis=1), 1.0, atol=1e-15)
    empty = clean_samples(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 4)))
    assert empty.t_ns.shape == (0,) and empty.report.n_out == 0
