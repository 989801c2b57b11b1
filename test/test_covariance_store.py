"""
Covariances in the node's store (pose_interp/store.py).

Kept with the samples, judged, counted, answered by ``query(..., with_covariance=True)`` as
``QueryResult.cov``, and kept through rebuilds, reconfiguration, trims, a changed time offset,
derived splines and held samples.
"""

from __future__ import annotations

from dataclasses import replace
import math

import numpy as np
import pytest

from pose_interp.config import SourceConfig
from pose_interp.core import status as st
from pose_interp.core.samples import COVARIANCE_INVALID, COVARIANCE_UNKNOWN
from pose_interp.store import SourceState, SourceStore

from helpers import NS_PER_S, helix_samples

RATE_HZ = 100.0
STEP_NS = int(NS_PER_S / RATE_HZ)


def covariances(n, rng):
    a = rng.normal(size=(n, 6, 6))
    c = a @ np.swapaxes(a, 1, 2) * 1e-4 + np.eye(6) * 1e-5
    return c


def flat(c):
    return tuple(c.reshape(36).tolist())


def fed(n=100, method='spline', window_s=30.0, rng=None, every=1):
    state = SourceState(SourceConfig(name='a', topic='/a', type='PoseWithCovarianceStamped',
                                     method=method, window_s=window_s).validate())
    t, p, q = helix_samples(n, RATE_HZ)
    c = covariances(n, rng or np.random.default_rng(3))
    for i, (ti, pi, qi) in enumerate(zip(t.tolist(), p.tolist(), q.tolist())):
        cov = flat(c[i]) if i % every == 0 else None
        assert state.add(ti, pi, qi, 'world', covariance=cov).accepted
    return state, t, p, q, c


@pytest.mark.parametrize('m', [1, 3, 40])  # the rows path (few stamps) and the arrays path
def test_query_gives_the_samples_covariances(m):
    state, t, _, _, c = fed()
    stamps = t[10:10 + m]
    result = state.query(stamps, with_covariance=True)
    assert result.cov.shape == (m, 6, 6)
    np.testing.assert_allclose(result.cov, c[10:10 + m], atol=1e-12)
    assert state.query(stamps).cov is None  # not asked: none
    np.testing.assert_allclose(state.covariances(), c, atol=1e-15)
    assert state.has_covariance
    between = state.query(t[10:12] + STEP_NS // 2, with_covariance=True).cov
    assert np.all(np.isfinite(between))


def test_samples_without_covariance_and_views_of_none_are_nan():
    state, t, _, _, c = fed(every=2)
    cov = state.query(t[:6], with_covariance=True).cov
    assert np.all(np.isnan(cov[1::2]))
    np.testing.assert_allclose(cov[0::2], c[0:6:2], atol=1e-12)
    plain = SourceState(SourceConfig(name='b', topic='/b').validate())
    tt, pp, qq = helix_samples(10, RATE_HZ)
    for ti, pi, qi in zip(tt.tolist(), pp.tolist(), qq.tolist()):
        plain.add(ti, pi, qi, 'world')
    assert not plain.has_covariance
    assert np.all(np.isnan(plain.query(tt, with_covariance=True).cov))
    # outside the samples: no pose, no covariance
    out = state.query(np.array([t[-1] + NS_PER_S]), with_covariance=True)
    assert out.status[0] == st.OUT_OF_RANGE and np.all(np.isnan(out.cov))


@pytest.mark.parametrize('bad, reason', [
    ((0.0,) * 36, COVARIANCE_UNKNOWN),
    ((-1.0,) + (0.0,) * 35, COVARIANCE_UNKNOWN),
    ((math.nan,) * 36, COVARIANCE_INVALID),
    (tuple(np.diag([1.0, 1, 1, 1, 1, math.inf]).reshape(36)), COVARIANCE_INVALID),
    (tuple(np.diag([1.0, 1, 1, 1, 1, -1.0]).reshape(36)), COVARIANCE_INVALID),
    (tuple((np.eye(6) + np.triu(np.ones((6, 6)), 1)).reshape(36)), COVARIANCE_INVALID),
    ((1.0, 2.0), COVARIANCE_INVALID),  # not 36 numbers
    ('not numbers', COVARIANCE_INVALID),
    (np.eye(6) * 1e-3 - 2e-3 * np.eye(6)[::-1], COVARIANCE_INVALID),  # an array, not PSD
])
def test_bad_covariance_counted_sample_kept(bad, reason):
    state, t, p, q, c = fed(n=20)
    t_new = int(t[-1]) + STEP_NS
    result = state.add(t_new, tuple(p[-1]), tuple(q[-1]), 'world', covariance=bad)
    assert result.accepted
    assert state.newest_ns == t_new
    assert dict(state.covariance_refused) == {reason: 1}
    assert sum(state.drops.values()) == 0
    cov = state.query(np.array([t_new, int(t[-1])]), with_covariance=True).cov
    assert np.all(np.isnan(cov[0]))
    np.testing.assert_allclose(cov[1], c[-1], atol=1e-12)


def test_rebuilds_reconfigure_offset_and_derived_keep_covariances():
    state, t, _, _, c = fed(n=60, method='spline')
    stamps = t[5:50]
    want = state.query(stamps, with_covariance=True).cov
    state.rebuild()
    np.testing.assert_allclose(state.query(stamps, with_covariance=True).cov, want, atol=1e-12)
    # another method over the same samples (a derived spline, then a reconfigured source)
    derived = state.query(stamps, method='linear', with_covariance=True).cov
    np.testing.assert_allclose(derived, c[5:50], atol=1e-12)
    state.reconfigure(replace(state.config, method='shoemake').validate())
    np.testing.assert_allclose(state.query(stamps, with_covariance=True).cov, c[5:50],
                               atol=1e-12)
    # a changed time offset moves the samples with their covariances
    offset_s = 0.25
    moved = state.reconfigure(replace(state.config, time_offset_s=offset_s).validate())
    assert moved == 60
    shifted = stamps + int(offset_s * NS_PER_S)
    np.testing.assert_allclose(state.query(shifted, with_covariance=True).cov, c[5:50],
                               atol=1e-12)


def test_trims_keep_the_covariances_of_the_window():
    state, t, _, _, c = fed(n=400, window_s=1.0)
    assert state.oldest_ns > t[0]
    k = int(np.searchsorted(t, state.oldest_ns))
    np.testing.assert_allclose(state.covariances(), c[k:], atol=1e-15)
    np.testing.assert_allclose(state.query(t[k:], with_covariance=True).cov, c[k:], atol=1e-12)


def test_a_held_sample_keeps_its_covariance():
    """A jump ahead is held until the next samples confirm it; its covariance waits with it."""
    state, t, p, q, c = fed(n=20)
    rng = np.random.default_rng(9)
    extra = covariances(3, rng)
    t_jump = int(t[-1]) + 5 * NS_PER_S
    results = [state.add(t_jump + k * STEP_NS, tuple(p[-1]), tuple(q[-1]), 'world',
                         covariance=flat(extra[k])) for k in range(3)]
    assert results[0].held
    assert results[-1].accepted
    stamps = np.array([t_jump + k * STEP_NS for k in range(3)])
    np.testing.assert_allclose(state.query(stamps, with_covariance=True).cov, extra,
                               atol=1e-12)


def test_store_query_with_covariance():
    config = SourceConfig(name='a', topic='/a', type='Odometry').validate()
    store = SourceStore([config])
    t, p, q = helix_samples(10, RATE_HZ)
    c = covariances(10, np.random.default_rng(1))
    for i in range(10):
        assert store.add('a', int(t[i]), tuple(p[i]), tuple(q[i]), 'odom', 'base',
                         covariance=flat(c[i])).accepted
    result = store.query('a', t, with_covariance=True)
    np.testing.assert_allclose(result.cov, c, atol=1e-12)
    assert result.message == ''


def test_query_in_chunks_with_covariance():
    import threading

    from pose_interp.serving import query_in_chunks
    config = SourceConfig(name='a', topic='/a', type='PoseWithCovarianceStamped').validate()
    store = SourceStore([config])
    t, p, q = helix_samples(50, RATE_HZ)
    c = covariances(50, np.random.default_rng(2))
    for i in range(50):
        store.add('a', int(t[i]), tuple(p[i]), tuple(q[i]), 'map', covariance=flat(c[i]))
    lock = threading.Lock()
    whole = query_in_chunks(store, lock, 'a', t, with_covariance=True)
    chunked = query_in_chunks(store, lock, 'a', t, with_covariance=True, chunk=7)
    np.testing.assert_allclose(chunked.cov, c, atol=1e-12)
    np.testing.assert_array_equal(chunked.cov, whole.cov)
    assert query_in_chunks(store, lock, 'a', t, chunk=7).cov is None
