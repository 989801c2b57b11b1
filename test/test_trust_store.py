"""
The stamp and position policy of a source (issue 9), without ROS.

tf2's rules and the cases it misses (bag loops, publisher restarts, one bad stamp), and a reset
that is a fresh start.
"""

from __future__ import annotations

import numpy as np
import pytest

from pose_interp import time_policy as tp
from pose_interp.config import SourceConfig
from pose_interp.core import status as st
from pose_interp.core.samples import BUFFER_SLACK
from pose_interp.ros.accounting import (
    METHOD_INTERLEAVED,
    METHOD_RATE,
    METHOD_SEQUENCE,
    STREAM_IDLE_MESSAGES,
    LostCounter,
)
from pose_interp.serving import ClientGoneError, RequestTimeoutError, query_in_chunks
from pose_interp.store import TRIM_SLACK_FRACTION, SourceState, SourceStore

from helpers import NS_PER_S, T0_NS, helix_samples

Q1 = (0.0, 0.0, 0.0, 1.0)
RATE_HZ = 100.0
STEP_NS = int(NS_PER_S / RATE_HZ)


def fed(n=200, window_s=30.0, limits=None, t0_ns=T0_NS):
    state = SourceState(SourceConfig(name='a', topic='/a', window_s=window_s).validate(),
                        limits)
    t, p, q = helix_samples(n, RATE_HZ, t0_ns)
    for ti, pi, qi in zip(t.tolist(), p.tolist(), q.tolist()):
        assert state.add(ti, pi, qi, 'world').accepted
    return state, t, p, q


def snapshot(state):
    t, p, q = state.samples()
    return t.tolist(), p.tolist(), dict(state.drops), state.clears


@pytest.mark.parametrize('stamp, reason', [
    (0, tp.DROP_BAD_STAMP), (-5, tp.DROP_BAD_STAMP),
    (T0_NS - 40 * NS_PER_S, tp.DROP_TOO_OLD),
])
def test_a_zero_negative_or_too_old_stamp_is_dropped_and_counted_not_a_clear(stamp, reason):
    state, t, _, _ = fed()
    held = len(state)
    result = state.add(stamp, (0, 0, 0), Q1, 'world')
    if result.held:  # an old stamp waits for the stream to say it was alone
        result = state.add(int(t[-1]) + STEP_NS, (0, 0, 0), Q1, 'world')
        assert result.accepted
        held += 1
    else:
        assert not result.accepted and result.reason == reason
    assert state.drops[reason] == 1
    assert state.clears == 0 and len(state) == held


def test_a_stamp_ahead_of_the_clock_is_dropped_and_the_check_can_be_turned_off():
    state, t, _, _ = fed()
    now = int(t[-1])
    result = state.add(now + 2 * NS_PER_S, (0, 0, 0), Q1, 'world', now_ns=now)
    assert not result.accepted and result.reason == tp.DROP_AHEAD_OF_CLOCK
    assert str(2.0) in result.detail or '2.000' in result.detail
    off, t, _, _ = fed(limits=tp.SampleLimits(max_ahead_ns=0))
    result = off.add(int(t[-1]) + STEP_NS, (0, 0, 0), Q1, 'world', now_ns=int(t[0]))
    assert result.accepted


def test_a_stale_clock_reading_is_confirmed_by_a_fresh_one_before_a_drop():
    # the node passes a reading of its clock up to 5 ms old and a way to read it afresh
    state, t, _, _ = fed()
    stale = int(t[-1]) - 3 * NS_PER_S
    fresh = int(t[-1])
    reads = []

    def clock():
        reads.append(1)
        return fresh
    near = state.add(int(t[-1]) + STEP_NS, (0, 0, 0), Q1, 'world', now_ns=stale, clock=clock)
    assert near.accepted and len(reads) == 1  # ahead of the stale reading, not of the clock
    state.add(int(t[-1]) + 2 * STEP_NS, (0, 0, 0), Q1, 'world', now_ns=fresh, clock=clock)
    assert len(reads) == 1  # not ahead of the reading: the clock is not read
    far = state.add(fresh + 2 * NS_PER_S, (0, 0, 0), Q1, 'world', now_ns=stale, clock=clock)
    assert not far.accepted and far.reason == tp.DROP_AHEAD_OF_CLOCK
    assert '2.000' in far.detail  # measured against the fresh reading, not the stale one


def test_an_absurd_position_is_dropped_with_the_bound_named():
    state, t, _, _ = fed(limits=tp.SampleLimits(max_position_m=1e3))
    result = state.add(int(t[-1]) + STEP_NS, (1e200, 0, 0), Q1, 'world')
    assert not result.accepted and result.reason == tp.DROP_ABSURD_POSITION
    assert 'max_position_m=1000' in result.detail
    assert state.add(int(t[-1]) + STEP_NS, (999.0, 0, 0), Q1, 'world').accepted


@pytest.mark.parametrize('bad_s', [None, 2 ** 31 - 1], ids=['newest_plus_10s', 'int32_max'])
def test_a_lone_sample_far_ahead_is_dropped_when_the_stream_does_not_continue_it(bad_s):
    state, t, p, q = fed()
    before = snapshot(state)
    bad = int(t[-1]) + 10 * NS_PER_S if bad_s is None else bad_s * NS_PER_S
    assert state.add(bad, (0, 0, 0), Q1, 'world').held
    assert snapshot(state) == before  # held back: neither served nor counted yet
    nxt = int(t[-1]) + STEP_NS
    assert state.add(nxt, tuple(p[-1]), tuple(q[-1]), 'world').accepted
    assert state.drops[tp.DROP_JUMP_AHEAD] == 1 and state.clears == 0
    assert state.newest_ns == nxt
    assert state.query(np.array([int(t[100])] * 5)).status.tolist() == [st.OK] * 5


def test_a_publisher_restarted_two_seconds_later_is_accepted():
    state, t, _, _ = fed()
    resume = int(t[-1]) + 2 * NS_PER_S
    for k in range(tp.RESUME_RUN_SAMPLES - 1):
        assert state.add(resume + k * STEP_NS, (0, 0, 0), Q1, 'world').held
    last = resume + (tp.RESUME_RUN_SAMPLES - 1) * STEP_NS
    result = state.add(last, (0, 0, 0), Q1, 'world')
    assert result.accepted and result.kept == tp.RESUME_RUN_SAMPLES
    assert state.newest_ns == last and sum(state.drops.values()) == 0


def test_two_bad_stamps_far_ahead_in_a_row_are_dropped_when_the_stream_goes_on():
    state, t, _, _ = fed()
    before = snapshot(state)
    for jump_s in (10, 11):
        assert state.add(int(t[-1]) + jump_s * NS_PER_S, (0, 0, 0), Q1, 'world').held
    assert state.add(int(t[-1]) + STEP_NS, (0, 0, 0), Q1, 'world').accepted
    assert state.drops[tp.DROP_JUMP_AHEAD] == 2 and state.clears == 0
    assert snapshot(state)[0][:-1] == before[0]


@pytest.mark.parametrize('loop_s', [2.0, 25.0])
def test_a_coherent_run_restarting_earlier_clears_the_source_a_bag_loop(loop_s):
    n = int(loop_s * RATE_HZ)
    state, t, p, q = fed(n)
    results = [state.add(int(ti), tuple(pi), tuple(qi), 'world')
               for ti, pi, qi in zip(t[:10], p[:10], q[:10])]
    assert [r.held for r in results[:tp.RESTART_RUN_SAMPLES - 1]] == [True] * 4
    cleared = results[tp.RESTART_RUN_SAMPLES - 1]
    assert cleared.accepted and cleared.cleared and cleared.kept == tp.RESTART_RUN_SAMPLES
    assert all(r.accepted for r in results[tp.RESTART_RUN_SAMPLES:])
    assert state.clears == 1 and len(state) == 10 and sum(state.drops.values()) == 0
    rows = state.query(t[2:8]).p
    np.testing.assert_allclose(rows, p[2:8], atol=1e-9)


@pytest.mark.parametrize('tail', [1, 2])
def test_a_stream_ending_with_samples_after_a_pause_keeps_them_once_it_is_quiet(tail):
    store = SourceStore([SourceConfig(name='a', topic='/a', window_s=30.0).validate()])
    state = store['a']
    t, p, q = helix_samples(200, RATE_HZ, T0_NS)
    for ti, pi, qi in zip(t.tolist(), p.tolist(), q.tolist()):
        store.add('a', ti, tuple(pi), tuple(qi), 'world')
    after = [int(t[-1]) + 2 * NS_PER_S + k * STEP_NS for k in range(tail)]
    for ti in after:  # fewer than RESUME_RUN_SAMPLES: held, as a lone bad stamp would be
        assert store.add('a', ti, (0, 0, 0), Q1, 'world').held
    arrived = state.arrived_s
    assert store.settle_quiet(tp.SETTLE_AFTER_S, arrived + tp.SETTLE_AFTER_S / 2) == []
    assert state.policy.held == tail and state.newest_ns == int(t[-1])
    assert store.settle_quiet(tp.SETTLE_AFTER_S, arrived + tp.SETTLE_AFTER_S) == [('a', tail)]
    assert state.policy.held == 0 and state.newest_ns == after[-1]
    assert sum(state.drops.values()) == 0 and len(state) == 200 + tail
    assert state.query(np.array(after)).status.tolist() == [st.OK] * tail
    assert store.settle_quiet(tp.SETTLE_AFTER_S, arrived + 10.0) == []  # nothing left to do


def test_a_restart_run_left_alone_at_the_end_is_dropped_and_counted_once_quiet():
    store = SourceStore([SourceConfig(name='a', topic='/a', window_s=30.0).validate()])
    state = store['a']
    t, p, q = helix_samples(300, RATE_HZ, T0_NS)
    for ti, pi, qi in zip(t.tolist(), p.tolist(), q.tolist()):
        store.add('a', ti, tuple(pi), tuple(qi), 'world')
    for k in range(2):
        assert store.add('a', int(t[10 + k]) + 1, (0, 0, 0), Q1, 'world').held
    assert store.settle_quiet(tp.SETTLE_AFTER_S, state.arrived_s + tp.SETTLE_AFTER_S) == []
    assert state.policy.held == 0 and state.drops[tp.DROP_OUT_OF_ORDER] == 2
    assert state.clears == 0 and state.newest_ns == int(t[-1]) and len(state) == 300


def test_a_few_late_samples_far_back_do_not_clear_when_the_stream_goes_on():
    state, t, _, _ = fed()
    for k in range(3):
        assert state.add(int(t[10 + k]) + 1, (0, 0, 0), Q1, 'world').held
    assert state.add(int(t[-1]) + STEP_NS, (0, 0, 0), Q1, 'world').accepted
    assert state.clears == 0 and state.drops[tp.DROP_OUT_OF_ORDER] == 3


def test_reset_forgets_learned_frames_so_a_second_bag_in_another_frame_is_served():
    state, t, p, q = fed()
    assert not state.add(int(t[-1]) + STEP_NS, (0, 0, 0), Q1, 'map').accepted
    state.clear()
    for ti, pi, qi in zip(t[:5].tolist(), p[:5].tolist(), q[:5].tolist()):
        assert state.add(ti, pi, qi, 'map').accepted
    assert state.parent_frame == 'map'


def test_a_refused_sample_leaves_the_state_as_it_was():
    state, t, _, _ = fed()
    before = snapshot(state)
    for stamp, p in ((0, (0, 0, 0)), (int(t[-1]) + STEP_NS, (2e8, 0, 0))):
        state.add(stamp, p, Q1, 'world')
    after = snapshot(state)
    assert after[:2] == before[:2] and after[3] == before[3]


def test_lost_samples_from_sequence_numbers_one_publisher_several_and_from_the_rate():
    counter = LostCounter()
    for k, s in enumerate([1, 2, 3, 7, 8, 10]):  # 3 then 1 lost
        counter.on_message({'publication_sequence_number': s}, k)
    assert counter.lost == 4 and counter.method == METHOD_SEQUENCE
    # two publishers interleaving their numbers (no GID in the info): told apart as streams
    two = LostCounter()
    a = [1, 2, 3, 7, 8, 10]
    b = [1, 2, 5, 6, 7, 9]
    for k, (sa, sb) in enumerate(zip(a, b)):
        two.on_message({'publication_sequence_number': sa}, k)
        two.on_message({'publication_sequence_number': sb}, k)
    assert two.method == METHOD_INTERLEAVED and two.streams == 2
    assert two.lost == 4 + 3
    # a publisher restarted: its numbers start again; the old stream ends after a while
    restarted = LostCounter()
    for s in range(1, 50):
        restarted.on_message({'publication_sequence_number': s}, s)
    for s in range(1, 2 * STREAM_IDLE_MESSAGES):
        restarted.on_message({'publication_sequence_number': s}, s)
    assert restarted.lost == 0 and restarted.streams == 1
    assert restarted.method == METHOD_SEQUENCE
    # no sequence numbers from the middleware: the rate's estimate, said so
    rate = LostCounter()
    t = T0_NS
    for k in range(50):
        t += STEP_NS * (4 if k == 30 else 1)  # 3 samples missing once
        rate.on_message({'publication_sequence_number': 0}, t)
    assert rate.method == METHOD_RATE and rate.lost == 3


def test_a_large_query_lets_go_of_the_lock_between_chunks_and_stops_when_told():
    store = SourceStore([SourceConfig(name='a', topic='/a').validate()])
    t, p, q = helix_samples(300, RATE_HZ)
    for ti, pi, qi in zip(t.tolist(), p.tolist(), q.tolist()):
        store.add('a', ti, pi, qi, 'world')
    stamps = np.linspace(t[0], t[-1] + NS_PER_S, 5000).astype(np.int64).tolist()

    class CountingLock:
        holds = 0

        def __enter__(self):
            CountingLock.holds += 1

        def __exit__(self, *exc):
            return False
    whole = store.query('a', stamps)
    chunked = query_in_chunks(store, CountingLock(), 'a', stamps, chunk=1000)
    assert CountingLock.holds >= 5
    np.testing.assert_array_equal(chunked.status, whole.status)
    np.testing.assert_allclose(chunked.p, whole.p)
    assert chunked.message.split(';')[0] == whole.message.split(';')[0]
    with pytest.raises(ClientGoneError):
        query_in_chunks(store, CountingLock(), 'a', stamps, chunk=1000, client_gone=lambda: True)
    with pytest.raises(RequestTimeoutError, match='max_request_s=0'):
        query_in_chunks(store, CountingLock(), 'a', stamps, chunk=1000, max_s=0.0)


@pytest.mark.parametrize('method', ['spline', 'linear'])
def test_memory_of_a_source_is_bounded_by_its_window_over_a_long_feed(method):
    # 500 Hz through a 5 s window for 60 s (12 windows), one sample at a time as the node adds
    rate_hz, window_s, feed_s = 500.0, 5.0, 60.0
    state = SourceState(SourceConfig(name='a', topic='/a', window_s=window_s,
                                     method=method).validate())
    n = int(rate_hz * feed_s)
    t, p, q = helix_samples(n, rate_hz)
    t, p, q = t.tolist(), p.tolist(), q.tolist()
    most_held = int(window_s * rate_hz * (1 + TRIM_SLACK_FRACTION)) + 2
    per_window = int(window_s * rate_hz)
    ratios = []
    for i in range(n):
        assert state.add(t[i], p[i], q[i], 'world').accepted
        if (i + 1) % per_window == 0:
            held = len(state)
            capacity = state.spline().capacity
            assert held <= most_held
            assert capacity <= (1 + BUFFER_SLACK) * most_held + 1
            ratios.append(state.nbytes / (held * 64))
    steady = ratios[2:]
    # flat: the last windows hold no more than the third did (beyond the trim's own swing)
    assert max(steady) <= 1.15 * steady[0], ratios
    if method == 'spline':
        # the node's default: buffer <= 1.06x, the compiled segment ~1.8x and its fixed window
        # scratch (~16 KB, 0.1x of this small window's 2500 samples): 3.0 to 3.1 measured (3.5
        # with a quarter of slack), not the issue's ~1.5x
        assert max(steady) < 3.3, ratios


def test_a_slow_source_is_not_held_back_by_the_jump_rule():
    # 0.5 Hz: every step is 2 s, more than the 1 s jump bound, but the usual step for it
    state = SourceState(SourceConfig(name='a', topic='/a', window_s=600.0).validate())
    t, p, q = helix_samples(20, 0.5)
    results = [state.add(ti, pi, qi, 'world') for ti, pi, qi in
               zip(t.tolist(), p.tolist(), q.tolist())]
    # the second sample has no spacing to go by yet: held until a run of them continues it
    n = tp.RESUME_RUN_SAMPLES
    assert all(r.held for r in results[1:n]) and results[n].kept == n
    assert all(r.accepted and not r.held for r in results[n + 1:])
    assert len(state) == 20 and sum(state.drops.values()) == 0
    # and a lone jump of 10 usual steps and more is still held
    assert state.add(int(t[-1]) + 25 * NS_PER_S, (0, 0, 0), Q1, 'world').held
