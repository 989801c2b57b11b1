"""
Samples that never reached a callback: counted per source from sequence numbers or the rate.

rclpy (7.1.6) hands a subscription callback that takes ``(msg, info)`` the middleware's message
info. Its ``publication_sequence_number`` grows by one per message of a publisher (Fast DDS on
these wheels), so a step of more than one shows exactly how many of that publisher's messages
were lost, in the middleware's queue or on the way. The info names no publisher (no GID in this
rclpy), so several publishers on one topic interleave their numbers: each number is then given
to the stream (one per publisher, as far as can be told) whose last number is the largest below
it, a new stream when there is none. With one publisher that is exact (``sequence_numbers``);
with several it is an estimate (``sequence_numbers_interleaved``): a loss may be charged to the
wrong publisher, but the total is exact whenever every publisher's newest message arrives. When
the middleware gives no sequence numbers (0), the count falls back to an estimate from the
source's own stamp spacing (``rate_estimate``). The subscription's message-lost event, where
the middleware raises it, is counted beside (``lost_event``), not added in, since it may
describe the same messages.

The first message of a stream is its baseline: a subscriber that joins a publisher late cannot
tell what it was never sent from what it lost, so nothing before it is counted.

A message that arrived but could not be read (truncated, header only, a bad string length,
garbage, a TFMessage without transforms) is ``malformed``: its sequence number is noted like any
other, so it is never mistaken for a lost one (before, the gap it left was counted ``lost``, "the
node or the network cannot keep up").

The same counting, with ``origin=0``, gives the requests a service never took (DDS dropped them
from a full request queue): a client's request numbers start at 1, so a stream's first number
counts the ones before it too. There every stream is kept (up to ``MAX_STREAMS``, the least
recently continued going first, never by idleness): a quiet client beside a busy one would
otherwise start a new stream and have its whole history counted again. Then the total is exact
whenever every client's newest request is taken and no more than ``MAX_STREAMS`` clients
called: each number goes to the stream with the largest last number below it, which keeps one
stream per client at or below that client's last number, so the sum of the streams' last
numbers is the number of requests sent.
"""

from __future__ import annotations

# Streams remembered per source (a restarted publisher starts a new one; the oldest goes).
MAX_STREAMS = 64
# A stream not continued for this many messages of its source has ended: forgotten, so that a
# restarted publisher leaves one stream (and the exact method) again.
STREAM_IDLE_MESSAGES = 1000
# A stamp step this many times the usual one counts as a gap in the rate estimate.
GAP_FACTOR = 1.5
# Weight of a new normal step in the usual step (exponential average).
STEP_SMOOTHING = 0.05
# A step longer than this is a pause (publisher stopped), not lost samples.
MAX_ESTIMATE_GAP_NS = 1_000_000_000

METHOD_NONE = 'none'
METHOD_SEQUENCE = 'sequence_numbers'
METHOD_INTERLEAVED = 'sequence_numbers_interleaved'
METHOD_RATE = 'rate_estimate'


class LostCounter:
    """The lost samples of one source (``lost``), how they were counted (``method``)."""

    def __init__(self, origin: int | None = None) -> None:
        self.lost = 0
        self.lost_event = 0
        self.malformed = 0
        self.method = METHOD_NONE
        # a new stream's number before its first (None: its first is the baseline)
        self._origin = origin
        self._streams: list[list[int]] = []  # [last number, message index when continued]
        self._messages = 0
        self._last_t_ns: int | None = None
        self._step_ns = 0.0

    def reset(self) -> None:
        """Forget the streams and the rate (a reset is a fresh start); keep the totals."""
        self._streams.clear()
        self._last_t_ns = None
        self._step_ns = 0.0

    @property
    def streams(self) -> int:
        """The publishers' streams told apart and still going."""
        return len(self._streams)

    def on_message(self, info, t_ns: int | None) -> int:
        """
        Note one message (its middleware ``info`` and stamp); return the samples found lost.

        Parameters
        ----------
        info : dict or None
            rclpy's message info (``publication_sequence_number``).
        t_ns : int or None
            The message's stamp, for the rate estimate (None: a message without one).
        """
        self._messages += 1
        seq = info.get('publication_sequence_number') if isinstance(info, dict) else None
        if seq:
            found = self._on_sequence(int(seq))
            self.method = METHOD_INTERLEAVED if len(self._streams) > 1 else METHOD_SEQUENCE
        elif t_ns is not None:
            found = self._estimate(t_ns)
            self.method = METHOD_RATE
        else:
            found = 0
        self.lost += found
        return found

    def on_malformed(self, info) -> int:
        """Note a message that arrived but could not be read; return the samples found lost."""
        self.malformed += 1
        return self.on_message(info, None)

    def on_number(self, seq: int) -> int:
        """Note one sequence number (a request's); return how many were found missing."""
        self._messages += 1
        found = self._on_sequence(int(seq))
        self.method = METHOD_INTERLEAVED if len(self._streams) > 1 else METHOD_SEQUENCE
        self.lost += found
        return found

    def _on_sequence(self, seq: int) -> int:
        now = self._messages
        if self._origin is None:
            # a stream not continued for a while has ended (a publisher gone or restarted)
            self._streams = [s for s in self._streams if now - s[1] <= STREAM_IDLE_MESSAGES]
        best = None
        for stream in self._streams:
            # the largest number below; of equal ones, the stream continued last
            if stream[0] < seq and (best is None or stream > best):
                best = stream
        if best is None:  # below every stream: another (or a restarted) publisher
            self._streams.append([seq, now])
            if len(self._streams) > MAX_STREAMS:
                self._streams.remove(min(self._streams, key=lambda s: s[1]))
            return 0 if self._origin is None else max(seq - self._origin - 1, 0)
        found = seq - best[0] - 1
        best[0], best[1] = seq, now
        return found

    def _estimate(self, t_ns: int) -> int:
        last, self._last_t_ns = self._last_t_ns, t_ns
        if last is None or t_ns <= last:
            if last is not None and t_ns < last:
                self._last_t_ns = last
            return 0
        step = t_ns - last
        usual = self._step_ns
        if usual <= 0.0:
            self._step_ns = float(step)
            return 0
        if step > GAP_FACTOR * usual:
            if step > MAX_ESTIMATE_GAP_NS:
                return 0
            return max(int(round(step / usual)) - 1, 0)
        self._step_ns = usual + STEP_SMOOTHING * (step - usual)
        return 0

    def on_lost_event(self, total_count_change: int) -> None:
        """The middleware's message-lost event: ``total_count_change`` more messages lost."""
        self.lost_event += max(int(total_count_change), 0)
