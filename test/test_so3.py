"""Property tests of pose_interp.core.so3 (hypothesis), with scipy as the oracle."""

from __future__ import annotations

import math

from hypothesis import assume, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pose_interp.core import so3
from pose_interp.core.errors import InvalidQuaternionError, ShapeError

SETTINGS = settings(max_examples=150, deadline=None)
TOL = 1e-9

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_vectors(draw):
    v = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(3)])
    assume(np.linalg.norm(v) > 1e-3)
    return v / np.linalg.norm(v)


@st.composite
def rotvecs(draw, max_angle=math.pi):
    """Rotation vectors, with extra weight on angles near 0 and near ``max_angle``."""
    axis = draw(unit_vectors())
    kind = draw(st.sampled_from(['any', 'tiny', 'near_pi', 'zero']))
    if kind == 'any':
        angle = draw(st.floats(0.0, max_angle))
    elif kind == 'tiny':
        angle = 10.0 ** draw(st.floats(-14.0, -4.0))
    elif kind == 'near_pi':
        angle = max_angle - 10.0 ** draw(st.floats(-7.0, -2.0))
    else:
        angle = 0.0
    return axis * angle


@st.composite
def quaternions(draw):
    """Unit quaternions of either sign, covering near identity and near pi."""
    q = so3.exp(draw(rotvecs()))
    return q if draw(st.booleans()) else -q


def same_rotation(a, b, tol=TOL):
    return float(so3.angle_between(a, b)) < tol


@SETTINGS
@given(quaternions())
def test_exp_of_log_is_identity(q):
    r = so3.log(q)
    assert np.linalg.norm(r) <= math.pi + 1e-12
    assert same_rotation(so3.exp(r), q)


@SETTINGS
@given(rotvecs(max_angle=math.pi - 1e-6))
def test_log_of_exp_is_identity_below_pi(r):
    back = so3.log(so3.exp(r))
    assert np.allclose(back, r, atol=1e-9, rtol=1e-9)


@SETTINGS
@given(rotvecs())
def test_exp_and_log_match_scipy(r):
    q = so3.exp(r)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    assert same_rotation(q, Rotation.from_rotvec(r).as_quat())
    np.testing.assert_allclose(np.linalg.norm(so3.log(q)),
                               Rotation.from_quat(q).magnitude(), atol=1e-9)


@SETTINGS
@given(quaternions())
def test_log_is_sign_blind(q):
    np.testing.assert_allclose(so3.log(q), so3.log(-q), atol=1e-12)


@SETTINGS
@given(quaternions(), quaternions(), quaternions())
def test_angle_between_is_a_metric(a, b, c):
    dab = float(so3.angle_between(a, b))
    assert 0.0 <= dab <= math.pi + 1e-12
    assert float(so3.angle_between(a, a)) < 1e-7
    assert dab == pytest.approx(float(so3.angle_between(b, a)), abs=1e-12)
    assert float(so3.angle_between(a, c)) <= dab + float(so3.angle_between(b, c)) + 1e-9
    # Sign-blind, and bi-invariant (left and right).
    assert float(so3.angle_between(-a, b)) == pytest.approx(dab, abs=1e-12)
    assert float(so3.angle_between(so3.compose(c, a), so3.compose(c, b))) == pytest.approx(
        dab, abs=1e-9)
    assert float(so3.angle_between(so3.compose(a, c), so3.compose(b, c))) == pytest.approx(
        dab, abs=1e-9)
    # The natural metric is |log(a^-1 b)|, scipy's magnitude of the relative rotation.
    rel = Rotation.from_quat(a).inv() * Rotation.from_quat(b)
    assert dab == pytest.approx(rel.magnitude(), abs=1e-8)


def test_angle_between_distinct_rotations_is_positive():
    a = so3.exp(np.array([0.0, 0.0, 1e-6]))
    assert float(so3.angle_between(a, np.array([0.0, 0.0, 0.0, 1.0]))) == pytest.approx(
        1e-6, rel=1e-9)
    # Antipodal quaternions are the same rotation.
    q = so3.exp(np.array([0.3, -1.0, 2.0]))
    assert float(so3.angle_between(q, -q)) == 0.0


@SETTINGS
@given(quaternions(), quaternions())
def test_slerp_endpoints(a, b):
    assert same_rotation(so3.slerp(a, b, 0.0), a)
    assert same_rotation(so3.slerp(a, b, 1.0), b, tol=1e-8)


@SETTINGS
@given(quaternions(), quaternions(), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_slerp_constant_angular_speed(a, b, u1, u2):
    theta = float(so3.angle_between(a, b))
    assume(theta < math.pi - 1e-6)
    q1, q2 = so3.slerp(a, b, u1), so3.slerp(a, b, u2)
    assert float(so3.angle_between(q1, q2)) == pytest.approx(abs(u1 - u2) * theta, abs=1e-8)
    # On the geodesic: the two pieces add up to the whole.
    assert float(so3.angle_between(a, q1)) + float(so3.angle_between(q1, b)) == pytest.approx(
        theta, abs=1e-8)


@SETTINGS
@given(quaternions(), quaternions(), st.floats(0.0, 1.0))
def test_slerp_matches_scipy(a, b, u):
    theta = float(so3.angle_between(a, b))
    assume(theta < math.pi - 1e-3)
    from scipy.spatial.transform import Slerp

    rots = Rotation.from_quat(np.stack([a, b]))
    assert same_rotation(so3.slerp(a, b, u), Slerp([0.0, 1.0], rots)([u]).as_quat()[0],
                         tol=1e-8)


@SETTINGS
@given(quaternions(), quaternions(), st.tuples(finite, finite, finite))
def test_compose_inverse_rotate_between_match_scipy(a, b, v):
    ra, rb = Rotation.from_quat(a), Rotation.from_quat(b)
    assert same_rotation(so3.compose(a, b), (ra * rb).as_quat())
    assert same_rotation(so3.inverse(a), ra.inv().as_quat())
    assert same_rotation(so3.between(a, b), (ra.inv() * rb).as_quat())
    np.testing.assert_allclose(so3.rotate(a, np.array(v)), ra.apply(v), atol=1e-12)
    assert same_rotation(so3.compose(a, so3.inverse(a)), np.array([0.0, 0.0, 0.0, 1.0]))


def test_compose_broadcasts(rng):
    a = Rotation.random(5, random_state=1).as_quat()
    b = Rotation.random(random_state=2).as_quat()
    out = so3.compose(a, b)
    assert out.shape == (5, 4)
    for i in range(5):
        assert same_rotation(out[i], so3.compose(a[i], b))


@SETTINGS
@given(quaternions())
def test_matrix_round_trip_and_scipy(q):
    m = so3.matrix_from_xyzw(q)
    np.testing.assert_allclose(m, Rotation.from_quat(q).as_matrix(), atol=1e-12)
    assert same_rotation(so3.xyzw_from_matrix(m), q)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)


@SETTINGS
@given(quaternions())
def test_order_converters_round_trip(q):
    wxyz = so3.wxyz_from_xyzw(q)
    assert wxyz[0] == q[3]
    np.testing.assert_array_equal(so3.xyzw_from_wxyz(wxyz), q)


@SETTINGS
@given(st.tuples(finite, finite, finite), st.tuples(finite, finite, finite))
def test_hat_is_the_cross_product(a, b):
    np.testing.assert_allclose(so3.hat(np.array(a)) @ np.array(b), np.cross(a, b), atol=1e-15)
    h = so3.hat(np.array(a))
    np.testing.assert_array_equal(h, -h.T)


@SETTINGS
@given(st.lists(quaternions(), min_size=1, max_size=12))
def test_make_continuous_and_canonical(qs):
    q = np.array(qs)
    c = so3.make_continuous(q)
    assert np.all(np.einsum('ij,ij->i', c[1:], c[:-1]) >= 0.0)
    np.testing.assert_array_equal(np.abs(c), np.abs(q))
    can = so3.canonical(q)
    assert np.all(can[:, 3] >= 0.0)
    for i in range(q.shape[0]):
        assert same_rotation(c[i], q[i], tol=1e-12) and same_rotation(can[i], q[i], tol=1e-12)


def test_near_pi_log_is_stable():
    # Around pi, acos(w) loses half the digits; atan2 does not.
    for eps in (1e-4, 1e-8, 1e-12):
        r = np.array([0.0, 1.0, 0.0]) * (math.pi - eps)
        np.testing.assert_allclose(so3.log(so3.exp(r)), r, atol=1e-12)


def test_near_identity_is_stable():
    for angle in (1e-3, 1e-7, 1e-10, 1e-15):
        r = np.array([0.6, 0.0, 0.8]) * angle
        np.testing.assert_allclose(so3.log(so3.exp(r)), r, rtol=1e-12, atol=0.0)


def test_normalize_xyzw_accepts_small_errors():
    q = np.array([[0.0, 0.0, 0.0, 1.0 + 1e-4], [0.0, 0.7071, 0.0, 0.7071]])
    out = so3.normalize_xyzw(q)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(out[1], [0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)])


@pytest.mark.parametrize('bad,index', [
    ([[0.0, 0.0, 0.0, 1.0], [np.nan, 0.0, 0.0, 1.0]], 1),
    ([[np.inf, 0.0, 0.0, 1.0]], 0),
    ([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]], 2),
    ([[0.0, 0.0, 0.0, 1.5]], 0),
    ([[0.0, 0.0, 0.0, 0.9]], 0),
])
def test_normalize_xyzw_errors_name_the_index(bad, index):
    with pytest.raises(InvalidQuaternionError, match=rf'q_xyzw\[{index}\]'):
        so3.normalize_xyzw(np.array(bad))


def test_normalize_xyzw_errors_name_the_argument_and_shape():
    with pytest.raises(InvalidQuaternionError, match=r'orientation\[0\]'):
        so3.normalize_xyzw(np.zeros((1, 4)), name='orientation')
    with pytest.raises(ShapeError, match=r'\(\.\.\., 4\), got \(3,\)'):
        so3.normalize_xyzw(np.zeros(3))
    with pytest.raises(ShapeError):
        so3.exp(np.zeros((2, 4)))
    # Input errors are ValueErrors too.
    with pytest.raises(ValueError):
        so3.normalize_xyzw(np.array([np.nan, 0.0, 0.0, 1.0]))


def test_log_tuple_equals_log(rng):
    # The scalar log (SampleStore.append, smoothing's new knot) against the array one: random
    # rotations, the series branch near the identity, angles near pi, and a negative w.
    q = so3.exp(np.concatenate([rng.normal(size=(200, 3)),
                                rng.normal(scale=1e-8, size=(20, 3)),
                                np.array([[np.pi - 1e-9, 0.0, 0.0], [0.0, 0.0, 1e-3]])]))
    q[::3] *= -1.0
    for row in q:
        assert np.allclose(so3.log_tuple(tuple(row.tolist())), so3.log(row), rtol=0, atol=1e-15)
