"""
Samples that never reached a callback: counted per source from sequence numbers or the rate.

rclpy (7.1.6) hands a subscription callback that takes ``(msg, info)`` the middleware's message
info. Its ``publication_sequence_number`` grows by one per message of a publisher (Fast DDS on
these wheels), so a step of more than one shows exactly how many of that publisher's messages
were lost, in the middleware's queue or on the way; the numbers are kept per publisher GID. When
the info has no usable publisher GID and the numbers interleave (several publishers on one
topic), the count falls back to an estimate from the source's own stamp spacing, and says so
(:attr:`LostCounter.method`). The subscription's message-lost event, where the middleware
raises it, adds its own count (``lost_event``); it is reported beside, not added in, since it may
describe the same messages.
"""

from __future__ import annotations

from collections import OrderedDict

# Publishers remembered per source (a restarted publisher comes back with a new GID).
MAX_PUBLISHERS = 64
# A stamp step this many times the usual one counts as a gap in the rate estimate.
GAP_FACTOR = 1.5
# Weight of a new normal step in the usual step (exponential average).
STEP_SMOOTHING = 0.05
# A step longer than this is a pause (publisher stopped), not lost samples.
MAX_ESTIMATE_GAP_NS = 1_000_000_000

METHOD_NONE = 'none'
METHOD_SEQUENCE = 'sequence_numbers'
METHOD_RATE = 'rate_estimate'


def _gid_key(info) -> bytes | None:
    gid = info.get('publisher_gid') if isinstance(info, dict) else None
    if gid is None:
        return None
    data = gid.get('data') if isinstance(gid, dict) else gid
    try:
        key = bytes(data)
    except (TypeError, ValueError):
        return None
    return key if any(key) else None


class LostCounter:
    """The lost samples of one source (``lost``), how they were counted (``method``)."""

    def __init__(self) -> None:
        self.lost = 0
        self.lost_event = 0
        self.method = METHOD_NONE
        self._seq: OrderedDict[bytes | None, int] = OrderedDict()
        self._interleaved = False
        self._last_t_ns: int | None = None
        self._step_ns = 0.0

    def reset(self) -> None:
        """Forget the publishers and the rate (a reset is a fresh start); keep the totals."""
        self._seq.clear()
        self._interleaved = False
        self._last_t_ns = None
        self._step_ns = 0.0

    def on_message(self, info, t_ns: int) -> int:
        """
        Note one message (its middleware ``info`` and stamp); return the samples found lost.

        Parameters
        ----------
        info : dict or None
            rclpy's message info (``publication_sequence_number``, ``publisher_gid``).
        t_ns : int
            The message's stamp, for the rate estimate.
        """
        found = 0
        seq = info.get('publication_sequence_number') if isinstance(info, dict) else None
        if seq and not self._interleaved:
            key = _gid_key(info)
            last = self._seq.get(key)
            if last is not None and seq <= last and key is None:
                # no GID to tell publishers apart and the numbers went back: interleaved
                self._interleaved = True
                self._seq.clear()
            else:
                if last is not None and seq > last + 1:
                    found = seq - last - 1
                self._seq[key] = max(seq, last or 0)
                self._seq.move_to_end(key)
                if len(self._seq) > MAX_PUBLISHERS:
                    self._seq.popitem(last=False)
                self.method = METHOD_SEQUENCE
        if self._interleaved or not seq:
            found = self._estimate(t_ns)
            self.method = METHOD_RATE
        elif self._last_t_ns is None or t_ns > self._last_t_ns:
            self._last_t_ns = t_ns
        self.lost += found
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
