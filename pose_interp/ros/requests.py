"""
What became of each service's requests: answered, refused (``busy`` among them), dropped.

A request is answered (``success = true``), refused (``success = false``: a bad request, or
``busy ...`` when the node could not take it in time), or never taken: DDS drops the oldest
request of a full queue before the node sees it. Those are counted from the requests' sequence
numbers (one stream per client, numbered from 1; :class:`~pose_interp.ros.accounting.LostCounter`
with ``origin=0``), as the samples lost before the callback are; the service loop notes every
request it takes. So ``answered + refused + dropped`` is the number of requests the clients
sent, exactly whenever every client's last request was taken (see accounting.py). The counts
are shown per service in ``/diagnostics``.
"""

from __future__ import annotations

import threading

from pose_interp.ros.accounting import LostCounter


class ServiceCounts:
    """The counts of one service (thread-safe: the service loop and its large lane write)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.answered = 0
        self.refused = 0
        self.busy = 0
        self.taken = 0
        self._numbers = LostCounter(origin=0)

    @property
    def dropped(self) -> int:
        """Requests DDS dropped before the node took them (from the sequence numbers)."""
        return self._numbers.lost

    def on_taken(self, sequence_number: int) -> None:
        """A request taken from the middleware, with its client's sequence number."""
        with self._lock:
            self.taken += 1
            if sequence_number > 0:
                self._numbers.on_number(sequence_number)

    def on_answer(self, success: bool, busy: bool = False) -> None:
        """A response sent: answered (``success``) or refused (``busy`` when for lack of time)."""
        with self._lock:
            if success:
                self.answered += 1
            else:
                self.refused += 1
                self.busy += int(busy)

    def snapshot(self) -> dict[str, int]:
        """The counts at one instant."""
        with self._lock:
            return {'answered': self.answered, 'refused': self.refused, 'busy': self.busy,
                    'dropped': self.dropped, 'taken': self.taken}


#: Message prefix of a request refused for lack of time (clients may retry it).
BUSY = 'busy'
