"""
Covariances composed along a chain (``core.covariance.compose_covariance`` and friends).

For ``X_a_c = X_a_b X_b_c`` with independent left errors ``[p_true - p, log(R_true R^T)]``
the first-order covariance is ``J_a C_a_b J_a^T + J_b C_b_c J_b^T`` with
``J_a = [[I, -hat(R_a_b p_b_c)], [0, I]]`` and ``J_b = diag(R_a_b, R_a_b)``; the inverse's
``J = [[-R^T, -R^T hat(p)], [0, -R^T]]`` (derivation in ``core/covariance.py``). Checked
against a Monte Carlo of 10 000 draws within 5 % (each diagonal entry and the Frobenius norm);
then a ``chain`` source of the store over configured sources and a static TF edge: one link
with covariances gives that link's carried through, two compose, a chain walked up (inverted)
too, and a chain whose links carry none stays NaN.
"""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp.config import SourceConfig
from pose_interp.core import so3
from pose_interp.core.covariance import (
    CHAIN_SCALAR_MAX_STAMPS,
    chain_covariance,
    compose_covariance,
    invert_covariance,
)
from pose_interp.frame_views import views_factory
from pose_interp.store import SourceStore

DRAWS = 10_000
BOUND = 0.05
NS = 1_000_000_000
T0 = 1_700_000_000 * NS


def _cov6(rng, sigma_p, sigma_r):
    scale = np.array([sigma_p] * 3 + [sigma_r] * 3)
    a = rng.normal(size=(6, 6))
    c = a @ a.T / 6.0 + 0.2 * np.eye(6)
    c = c * np.outer(scale, scale)
    return 0.5 * (c + c.T)


def _draw(rng, p, q, cov, n=DRAWS):
    d = rng.multivariate_normal(np.zeros(6), cov, size=n)
    return p + d[:, :3], so3.compose(so3.exp(d[:, 3:]), np.broadcast_to(q, (n, 4)))


def _spread(p, q, p_nom, q_nom):
    err = np.concatenate([p - p_nom, so3.log(so3.compose(q, so3.inverse(q_nom)))], axis=1)
    return np.cov(err.T)


def _assert_close(got, want):
    diag = np.abs(np.diag(got) / np.diag(want) - 1.0)
    assert np.max(diag) < BOUND, (np.diag(got), np.diag(want))
    assert np.linalg.norm(got - want) / np.linalg.norm(want) < BOUND


@pytest.mark.parametrize('which', ['first', 'second', 'both'])
def test_composition_matches_monte_carlo(which):
    rng = np.random.default_rng(4)
    p_ab, q_ab = np.array([2.0, -1.0, 0.5]), so3.exp(np.array([0.9, -1.4, 0.6]))
    p_bc, q_bc = np.array([-0.7, 1.5, 2.0]), so3.exp(np.array([-0.5, 0.8, 1.9]))
    c_ab = _cov6(rng, 0.02, 0.02) if which != 'second' else None
    c_bc = _cov6(rng, 0.03, 0.015) if which != 'first' else None
    pa, qa = _draw(rng, p_ab, q_ab, c_ab) if c_ab is not None else (p_ab, q_ab)
    pb, qb = _draw(rng, p_bc, q_bc, c_bc) if c_bc is not None else (p_bc, q_bc)
    p = pa + so3.rotate(qa, pb)
    q = so3.compose(qa, qb)
    want = compose_covariance(p_ab[None], q_ab[None], None if c_ab is None else c_ab[None],
                              p_bc[None], None if c_bc is None else c_bc[None])[0]
    _assert_close(_spread(p, q, p_ab + so3.rotate(q_ab, p_bc), so3.compose(q_ab, q_bc)), want)


def test_inverse_matches_monte_carlo():
    rng = np.random.default_rng(6)
    p_ab, q_ab = np.array([1.5, 2.0, -0.8]), so3.exp(np.array([-1.1, 0.4, 2.2]))
    c = _cov6(rng, 0.02, 0.03)
    pa, qa = _draw(rng, p_ab, q_ab, c)
    qi = so3.inverse(qa)
    p = -so3.rotate(qi, pa)
    q_nom = so3.inverse(q_ab)
    want = invert_covariance(p_ab[None], q_ab[None], c[None])[0]
    _assert_close(_spread(p, qi, -so3.rotate(q_nom, p_ab), q_nom), want)


def test_exact_factors_add_nothing():
    p = np.zeros((1, 3))
    q = np.array([[0.0, 0.0, 0.0, 1.0]])
    assert np.array_equal(compose_covariance(p, q, None, p, None), np.zeros((1, 6, 6)))


# ------------------------------------------------------------------- a chain source of the store

P_MOUNT = (0.12, -0.03, 0.25)
Q_MOUNT = tuple(so3.exp(np.array([-1.2, 0.3, -1.5])).tolist())


def _store(loc_cov: bool, odo_cov: bool):
    configs = [
        SourceConfig(name='loc', topic='/loc', type='PoseWithCovarianceStamped',
                     parent_frame='map', child_frame='odom', window_s=600.0),
        SourceConfig(name='odo', topic='/odo', type='Odometry', parent_frame='odom',
                     child_frame='base_link', window_s=600.0),
        SourceConfig(name='mount', type='TF', parent_frame='base_link', child_frame='camera'),
        SourceConfig(name='cam', type='chain', parent_frame='map', child_frame='camera',
                     window_s=600.0),
        SourceConfig(name='back', type='chain', parent_frame='camera', child_frame='map',
                     window_s=600.0),
    ]
    store = SourceStore([c.validate() for c in configs], views=views_factory())
    rng = np.random.default_rng(12)
    samples = {}
    for name, n, rate, frames, with_cov, sigma in (
            ('loc', 20, 2.0, ('map', 'odom'), loc_cov, 0.03),
            ('odo', 150, 15.0, ('odom', 'base_link'), odo_cov, 0.01)):
        t = T0 + (np.arange(n) * NS / rate).astype(np.int64) + (13_000_000 if name == 'odo'
                                                                 else 0)
        s = (t - T0) / NS
        p = np.stack([np.cos(0.3 * s), np.sin(0.2 * s), 0.1 * s], axis=1)
        q = so3.exp(np.stack([0.3 * np.sin(0.5 * s) + 0.5, 0.2 * s, -0.4 * s], axis=1))
        c = np.stack([_cov6(rng, sigma, sigma) for _ in range(n)])
        for i in range(n):
            result = store.add(name, int(t[i]), tuple(p[i]), tuple(q[i]), *frames,
                               covariance=c[i] if with_cov else None)
            assert result.accepted
        samples[name] = (t, p, q, c)
    store.frames.add_tf('base_link', 'camera', T0, P_MOUNT, Q_MOUNT, static=True)
    return store, samples


def _stamps(samples):
    t_loc = samples['loc'][0]
    return np.linspace(t_loc[2], t_loc[-3], 7).astype(np.int64) + 1234


def test_chain_with_one_covariance_link_carries_it_through():
    store, samples = _store(loc_cov=True, odo_cov=False)
    t = _stamps(samples)
    chain = store.query('cam', t, with_covariance=True)
    loc = store.query('loc', t, with_covariance=True)
    # the rest of the chain (odom -> camera) is exact: its pose is the chain's from odom
    p_rest = so3.rotate(so3.inverse(loc.q), chain.p - loc.p)
    want = compose_covariance(loc.p, loc.q, loc.cov, p_rest, None)
    np.testing.assert_allclose(chain.cov, want, rtol=1e-9, atol=1e-15)
    assert not np.isnan(chain.cov).any()
    # a chain with no covariance-carrying link on it: the TF source, NaN
    assert np.isnan(store.query('mount', t, with_covariance=True).cov).all()


def test_chain_of_two_covariance_links_matches_monte_carlo():
    store, samples = _store(loc_cov=True, odo_cov=True)
    t = _stamps(samples)[3:4]
    chain = store.query('cam', t, with_covariance=True)
    loc = store.query('loc', t, with_covariance=True)
    odo = store.query('odo', t, with_covariance=True)
    rng = np.random.default_rng(3)
    pa, qa = _draw(rng, loc.p[0], loc.q[0], loc.cov[0])
    pb, qb = _draw(rng, odo.p[0], odo.q[0], odo.cov[0])
    p = pa + so3.rotate(qa, pb + so3.rotate(qb, np.array(P_MOUNT)))
    q = so3.compose(so3.compose(qa, qb), np.array(Q_MOUNT))
    _assert_close(_spread(p, q, chain.p[0], chain.q[0]), chain.cov[0])
    # walked up (camera -> map): the inverse's covariance, also a Monte Carlo
    back = store.query('back', t, with_covariance=True)
    qi = so3.inverse(q)
    _assert_close(_spread(-so3.rotate(qi, p), qi, back.p[0], back.q[0]), back.cov[0])
    # and the chain's array path (many stamps) gives the few-stamp (scalar) answers
    few = _stamps(samples)
    many_t = np.concatenate([few, few + 7_000_000, few + 9_000_000])
    assert many_t.shape[0] > CHAIN_SCALAR_MAX_STAMPS >= few.shape[0]
    many = store.query('cam', many_t, with_covariance=True)
    np.testing.assert_allclose(many.cov[:few.shape[0]],
                               store.query('cam', few, with_covariance=True).cov,
                               rtol=1e-9, atol=1e-12 * np.abs(many.cov).max())
    np.testing.assert_allclose(many.cov[3], chain.cov[0], rtol=1e-9,
                               atol=1e-12 * np.abs(many.cov).max())


def test_chain_without_covariances_stays_nan():
    store, samples = _store(loc_cov=False, odo_cov=False)
    t = _stamps(samples)
    chain = store.query('cam', t, with_covariance=True)
    assert chain.cov.shape == (t.shape[0], 6, 6)
    assert np.isnan(chain.cov).all()
    assert not np.isnan(chain.p).any()


def test_chain_covariance_is_nan_where_the_chain_has_no_pose():
    store, samples = _store(loc_cov=True, odo_cov=False)
    t = np.array([samples['loc'][0][5], samples['odo'][0][-1] + 50 * NS], dtype=np.int64)
    chain = store.query('cam', t, with_covariance=True)
    assert not np.isnan(chain.cov[0]).any()
    assert np.isnan(chain.p[1]).all() and np.isnan(chain.cov[1]).all()
    # the function alone, on an empty chain: NaN
    assert np.isnan(chain_covariance((), t)).all()


def test_a_method_named_in_the_request_keeps_the_links_covariances():
    # a request that names a method rebuilds every dynamic edge with it: the covariance
    # link must keep its covariances (not be taken for an exact one)
    store, samples = _store(loc_cov=True, odo_cov=False)
    t = _stamps(samples)
    t = np.concatenate([t, t + 5_000_000, t + 9_000_000])  # the array path too
    chain = store.query('cam', t, method='linear', with_covariance=True)
    loc = store.query('loc', t, method='linear', with_covariance=True)
    p_rest = so3.rotate(so3.inverse(loc.q), chain.p - loc.p)
    want = compose_covariance(loc.p, loc.q, loc.cov, p_rest, None)
    np.testing.assert_allclose(chain.cov, want, rtol=1e-9, atol=1e-15)
    # and it is linear's, not the default method's
    assert not np.allclose(chain.cov, store.query('cam', t, with_covariance=True).cov)
