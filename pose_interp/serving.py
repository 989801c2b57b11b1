"""
A large query evaluated in chunks, so that serving never starves the samples' callbacks.

The node's lock guards the sources; a request for 100k stamps evaluated in one piece would hold
it for as long as the evaluation takes, and every sample arriving meanwhile would wait (and,
with a full middleware queue, be lost). :func:`query_in_chunks` takes the lock for one chunk of
stamps at a time, checks the request's deadline and whether its client is still there between
chunks, and joins the chunks into one :class:`~pose_interp.store.QueryResult`. Samples that
arrive between two chunks are taken in; a later chunk may see them (for the local methods the
pose at a stamp already covered does not change; ``smoothing`` may move by its own tolerance).
Plain Python, no ROS.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from pose_interp.core.errors import PoseInterpError
from pose_interp.store import QueryResult, SourceStore, status_message

# Stamps evaluated under one hold of the lock.
CHUNK_STAMPS = 2000
# Rows of a response built between two pauses (ros/services.py).
RESPONSE_CHUNK = 500
# The pause (s): the lock alone is not enough, since the samples' callbacks run on another thread
# of the same interpreter and need the GIL for every step of a message. A thread that computes
# without pause lets them in only every switch interval (5 ms) per step; measured over DDS, a
# 100k-stamp request at 500 Hz of samples lost about a tenth of them from a 50-deep queue.
YIELD_S = 0.0005
# Serving work (s) between two pauses. A pause after every chunk (every 0.4 ms of work) gave the
# samples' thread more than half the time and cost a 100k-stamp get_poses 25 of its 45 ms in the
# node; one every 2 ms still gives it a fifth (a sample takes 0.05-0.2 ms) at a tenth the cost.
YIELD_EVERY_S = 0.002


class Pacer:
    """Pauses a long piece of serving work now and then, so that samples get the GIL."""

    def __init__(self, every_s: float = YIELD_EVERY_S) -> None:
        self._every_s = every_s
        self._last = time.monotonic()

    def tick(self) -> None:
        """Between two steps of the work: pause for ``YIELD_S`` once ``every_s`` have passed."""
        now = time.monotonic()
        if now - self._last >= self._every_s:
            time.sleep(YIELD_S)
            self._last = time.monotonic()


class RequestTimeoutError(PoseInterpError):
    """A request still being evaluated after its time bound (``max_request_s``)."""


class ClientGoneError(PoseInterpError):
    """The client of a request left before its answer was ready."""


def query_in_chunks(store: SourceStore, lock, name: str, t_ns, method: str | None = None,
                    with_twist: bool = False, max_s: float = float('inf'),
                    client_gone: Callable[[], bool] | None = None,
                    chunk: int = CHUNK_STAMPS, with_covariance: bool = False) -> QueryResult:
    """
    ``store.query(name, t_ns, ...)``, holding ``lock`` for at most ``chunk`` stamps at a time.

    Parameters
    ----------
    store : SourceStore
    lock : context manager
        The lock the sources' callbacks take.
    name : str
        The source.
    t_ns : sequence of int
        The stamps.
    method : str or None
    with_twist : bool
    max_s : float
        Seconds the evaluation may take; checked between chunks.
    client_gone : callable, optional
        True when the request's client has left; checked between chunks.
    chunk : int
        Stamps per hold of the lock.
    with_covariance : bool
        Also ``QueryResult.cov`` (M, 6, 6), NaN where none (:meth:`SourceStore.query`).

    Raises
    ------
    RequestTimeoutError, ClientGoneError
        Between chunks, when the time is up or the client left.
    KeyError, PoseInterpError
        As :meth:`SourceStore.query`.
    """
    m = len(t_ns)
    if m <= chunk:
        with lock:
            return store.query(name, t_ns, method, with_twist, with_covariance)
    stamps = np.asarray(t_ns, dtype=np.int64)
    start = time.monotonic()
    pacer = Pacer()
    parts = []
    for i0 in range(0, m, chunk):
        if i0:
            elapsed = time.monotonic() - start
            if elapsed > max_s:
                raise RequestTimeoutError(
                    f'{m} stamps: {i0} evaluated in {elapsed:.3f} s, more than '
                    f'max_request_s={max_s:g}; ask for fewer stamps per call')
            if client_gone is not None and client_gone():
                raise ClientGoneError(f'the client left after {i0} of {m} stamps')
            pacer.tick()
        with lock:
            parts.append(store.query(name, stamps[i0:i0 + chunk], method, with_twist,
                                     with_covariance))
    result = QueryResult(np.concatenate([r.p for r in parts]),
                         np.concatenate([r.q for r in parts]),
                         np.concatenate([r.status for r in parts]),
                         np.concatenate([r.v for r in parts]) if with_twist else None,
                         np.concatenate([r.w for r in parts]) if with_twist else None)
    if with_covariance:
        result.cov = np.concatenate([r.cov for r in parts])
    frames = store.frames
    if frames is not None and name in frames.views:
        # a view's message names the edges that limited it: the first chunk's that says so
        result.message = next((r.message for r in parts if r.message), '')
        return result
    not_ok = result.not_ok()
    if not_ok:
        with lock:
            result.message = status_message(store[name], not_ok, m, '')
    return result
