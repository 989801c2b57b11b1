"""The node's per-source state (pose_interp.store), without ROS: rules and windowing."""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp.config import SourceConfig
from pose_interp.core import so3
from pose_interp.core import status as st
from pose_interp.core.spline import PoseSpline
from pose_interp.store import BACKWARD_JUMP_NS, TRIM_SLACK_FRACTION, SourceState
from pose_interp.time_policy import RESTART_RUN_SAMPLES

from helpers import helix_samples

NS = 1_000_000_000


def feed(state, t, p, q, frame='world'):
    for i in range(len(t)):
        result = state.add(int(t[i]), tuple(p[i]), tuple(q[i]), frame, None)
        # samples after a gap of more than a second wait for a run of them (a resume)
        assert result.accepted or result.held, result


@pytest.mark.parametrize('method', ['linear', 'spline'])
def test_window_is_kept_and_answers_match_a_batch_over_the_held_samples(method):
    window_s = 5.0
    state = SourceState(SourceConfig(name='a', topic='/a', method=method,
                                     window_s=window_s).validate())
    t, p, q = helix_samples(400)
    for k in range(0, 400, 37):   # queries between bursts of samples
        feed(state, t[k:k + 37], p[k:k + 37], q[k:k + 37])
        state.query(np.array([int(t[min(k + 36, 399)]) - NS // 20]))
        span = state.window_span_s()
        assert span <= window_s * (1 + TRIM_SLACK_FRACTION) + 0.1
    assert state.window_span_s() >= window_s - 0.1
    t_h, p_h, q_h = state.samples()
    assert t_h[-1] == t[-1] and t_h[0] >= t[-1] - int(window_s * 1.2 * NS)
    probe = (t_h[10:-1] + np.diff(t_h[10:]) // 3).astype(np.int64)
    result = state.query(probe)
    assert np.all(result.status == st.OK)
    ref_p, ref_q = PoseSpline(t_h, p_h, q_h, method=method).evaluate(probe)
    # linear is local, so exact; the spline's trimmed history differs from a fresh batch only
    # near the window start, which the probe skips
    tol = 1e-9 if method == 'linear' else 1e-6
    assert np.max(np.abs(result.p - ref_p)) < tol
    assert np.max(so3.angle_between(result.q, ref_q)) < tol


def test_rules_for_bad_and_jumping_samples():
    state = SourceState(SourceConfig(name='a', topic='/a', method='linear').validate())
    t, p, q = helix_samples(20)
    feed(state, t, p, q)
    assert state.add(int(t[-1]), (0, 0, 0), (0, 0, 0, 1), 'world', None).reason == \
        'duplicate_stamp'
    assert state.add(int(t[-1]) - BACKWARD_JUMP_NS // 2, (0, 0, 0), (0, 0, 0, 1), 'world',
                     None).reason == 'out_of_order'
    assert state.add(int(t[-1]) + 1, (0, 0, 0), (0, 0, 0, 1.02), 'world',
                     None).reason == 'bad_quaternion'
    assert state.add(int(t[-1]) + 1, (0, 0, 0), (0, 0, 0, 1.0001), 'world', None).accepted
    # one stamp far back is held, not a clear; a run of them restarting earlier (a bag loop) is
    for k in range(RESTART_RUN_SAMPLES - 1):
        assert state.add(int(t[0]) - 5 * NS + k, (0, 0, 0), (0, 0, 0, 1), 'world', None).held
    assert state.clears == 0 and len(state) == 21
    result = state.add(int(t[0]) - 5 * NS + 9, (0, 0, 0), (0, 0, 0, 1), 'world', None)
    assert result.accepted and result.cleared and state.clears == 1
    assert len(state) == RESTART_RUN_SAMPLES
    assert list(state.query(np.array([int(t[5])])).status) != [st.OK]


def test_static_transform_answers_everywhere():
    state = SourceState(SourceConfig(name='s', type='TF', parent_frame='a',
                                     child_frame='b').validate())
    assert state.set_static(0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 2.0)).reason == 'bad_quaternion'
    assert state.set_static(0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)).accepted
    result = state.query(np.array([-5, 0, 10**18]), with_twist=True)
    assert list(result.status) == [st.OK] * 3 and np.allclose(result.p, [1, 2, 3])
    assert np.all(result.v == 0)


def test_stamps_in_any_order_get_the_same_answers(rng):
    state = SourceState(SourceConfig(name='a', topic='/a').validate())
    t, p, q = helix_samples(50)
    feed(state, t, p, q)
    x = rng.integers(int(t[0]) - NS, int(t[-1]) + NS, 300)
    order = np.argsort(x)
    shuffled, in_order = state.query(x), state.query(x[order])
    assert np.array_equal(shuffled.status[order], in_order.status)
    assert set(in_order.status.tolist()) == {st.OK, st.OUT_OF_RANGE}
    assert np.array_equal(shuffled.p[order], in_order.p, equal_nan=True)


@pytest.mark.parametrize('with_twist', [False, True])
def test_few_stamp_rows_equal_the_vectorised_query(rng, with_twist):
    """pose_rows (the services' path for a few stamps) against query over more stamps."""
    state = SourceState(SourceConfig(name='a', topic='/a', extrapolation='linear',
                                     max_extrapolation_s=0.2).validate())
    empty_rows, note = state.pose_rows([0, 1], with_twist=with_twist)
    assert [row[2] for row in empty_rows] == [st.NO_DATA] * 2 and 'holds 0 sample' in note
    t, p, q = helix_samples(200)
    t[120:] += 4 * NS                       # a gap the source reports as IN_GAP
    feed(state, t, p, q)
    probe = np.concatenate([[t[0] - NS, t[0], (t[119] + t[120]) // 2, t[-1] + NS // 10,
                             t[-1] + NS], rng.integers(t[0], t[-1], 20)]).astype(np.int64)
    whole = state.query(probe, with_twist=with_twist)          # > 4 stamps: vectorised
    rows, note = state.pose_rows(probe.tolist(), with_twist=with_twist)
    assert note == ''
    assert [row[2] for row in rows] == whole.status.tolist()
    assert {st.OK, st.IN_GAP, st.OUT_OF_RANGE, st.EXTRAPOLATED} <= set(whole.status.tolist())
    np.testing.assert_allclose([row[0] for row in rows], whole.p, atol=1e-9, rtol=0)
    np.testing.assert_allclose([row[1] for row in rows], whole.q, atol=1e-9, rtol=0)
    if with_twist:
        np.testing.assert_allclose([row[3] for row in rows], whole.v, atol=1e-7, rtol=0)
        np.testing.assert_allclose([row[4] for row in rows], whole.w, atol=1e-7, rtol=0)
    else:
        assert all(row[3] is None and row[4] is None for row in rows)
    for i in range(0, len(probe), 3):   # and query's own short path, through pose_rows
        short = state.query(probe[i:i + 3], with_twist=with_twist)
        assert short.status.tolist() == whole.status[i:i + 3].tolist()
        np.testing.assert_allclose(short.p, whole.p[i:i + 3], atol=1e-9, rtol=0)
