"""
What became of each service's requests: answered, refused (``busy`` among them), dropped.

A request is answered (``success = true``), refused (``success = false``: a bad request, or
``busy ...`` when the node could not take it in time), or never taken: DDS drops the oldest
request of a full queue before the node sees it. Those are counted from the requests' sequence
numbers: each client numbers its requests from 1, so a gap in one client's numbers is that many
dropped. Where the take gives the client's writer GUID (ros/rcl_direct.py) the count is per
client and exact; where it does not (rclpy's take gives the number only) the clients' numbers
interleave and are told apart as the samples' publishers are
(:class:`~pose_interp.ros.accounting.LostCounter` with ``origin=0``): an estimate. So
``answered + refused + dropped`` is the number of requests the clients sent, once every
client's last request was taken. The counts are shown per service in ``/diagnostics``.
"""

from __future__ import annotations

from collections import OrderedDict
import threading

from pose_interp.ros.accounting import LostCounter

#: Clients remembered per service (the least recently heard of goes first).
MAX_CLIENTS = 4096


class ServiceCounts:
    """The counts of one service (thread-safe: the service loop and its large lane write)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.answered = 0
        self.refused = 0
        self.busy = 0
        self.taken = 0
        self._numbers = LostCounter(origin=0)
        self._clients: OrderedDict[bytes, int] = OrderedDict()  # GUID -> last number
        self._client_dropped = 0

    @property
    def dropped(self) -> int:
        """Requests DDS dropped before the node took them (from the sequence numbers)."""
        return self._numbers.lost + self._client_dropped

    def on_taken(self, sequence_number: int, client: bytes | None = None) -> None:
        """A request taken from the middleware: its client's sequence number (and GUID)."""
        with self._lock:
            self.taken += 1
            if sequence_number <= 0:
                return
            if client is None:
                self._numbers.on_number(sequence_number)
                return
            last = self._clients.pop(client, 0)
            self._client_dropped += max(sequence_number - last - 1, 0)
            self._clients[client] = max(last, sequence_number)
            if len(self._clients) > MAX_CLIENTS:
                self._clients.popitem(last=False)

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
