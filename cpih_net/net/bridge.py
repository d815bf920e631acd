"""From Zenoh callbacks to asyncio.

zenoh-python 1.x has no async API. Its callbacks run on Zenoh's threads, and a slow callback
stalls every other subscriber of the session, so the callbacks of :class:`AsyncSubscriber` do
one thing only: hand the sample's key and bytes to the event loop with
``loop.call_soon_threadsafe``. Everything else (decoding, validation, bookkeeping) happens on
the loop.

:class:`AsyncSubscriber` batches the hand-over: samples that arrive while the loop has not yet
picked up the previous ones join them, so a burst of messages costs one wake-up of the loop
instead of one each (every ``call_soon_threadsafe`` writes to the loop's self-pipe).

:class:`DirectSubscriber` goes one step further for a consumer whose work per sample is short
and bounded (checking a message, keeping it): it hands each sample to a handler on the
subscriber's own callback thread (zenoh-python's ``indirect`` callbacks), so nothing waits for
the loop and the loop is woken only when the handler says something it waits for happened (the
agents' STATE inbox, :class:`agents.runtime._Inbox`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable
from typing import Any, Self

import zenoh

__all__ = ["AsyncSubscriber", "DirectSubscriber", "threadsafe_callback"]

log = logging.getLogger("cpih.bridge")

_PUT = zenoh.SampleKind.PUT


def threadsafe_callback(loop: asyncio.AbstractEventLoop,
                        handle: Callable[[str, bytes, bool], Any]) -> zenoh.handlers.Callback:
    """A Zenoh callback that schedules ``handle(key, payload, is_put)`` on ``loop``.

    The callback runs on the network thread (``indirect=False``): it only copies the payload
    and schedules, which takes microseconds. Samples arriving after the loop closed are dropped.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        is_put = sample.kind == zenoh.SampleKind.PUT
        with contextlib.suppress(RuntimeError):  # loop closed: the receiver is gone
            loop.call_soon_threadsafe(handle, key, payload, is_put)

    return zenoh.handlers.Callback(on_sample, indirect=False)


class _SizedQueue(asyncio.Queue[tuple[str, bytes]]):
    """A queue that tells its subscriber how many payload bytes left it."""

    def __init__(self, owner: AsyncSubscriber) -> None:
        super().__init__()
        self._owner = owner

    def _get(self) -> tuple[str, bytes]:
        item: tuple[str, bytes] = super()._get()
        self._owner._release(len(item[1]))
        return item


def _resolve(waiter: asyncio.Future[bool], value: bool) -> None:
    if not waiter.done():
        waiter.set_result(value)


class _Declared:
    """A Zenoh subscriber held by its owner: undeclared by :meth:`close` or on leaving a
    ``with`` block, whatever happens."""

    _subscriber: zenoh.Subscriber[None] | None

    def close(self) -> None:
        """Undeclare the subscriber (idempotent)."""
        sub, self._subscriber = self._subscriber, None
        if sub is not None:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncSubscriber(_Declared):
    """A subscriber whose samples land in an :class:`asyncio.Queue` of ``(key, payload)``.

    Parameters
    ----------
    session : zenoh.Session
        An open session.
    key_expr : str
        What to subscribe to.
    loop : asyncio.AbstractEventLoop
        The loop that owns :attr:`queue`.
    maxsize : int
        Most samples held (handed over or queued); further ones are dropped and counted in
        :attr:`dropped`, so a flood cannot exhaust memory.
    max_bytes : int
        Most payload bytes held; samples beyond it, and any single sample larger than
        ``max_sample`` bytes, are dropped on arrival and counted in :attr:`dropped`.
    max_sample : int
        Largest payload kept (default: no wire message is larger, section 4.1).
    on_batch : callable, optional
        Called on the loop after each hand-over (to consume the queue at once).

    Examples
    --------
    Use as a context manager, so the subscriber is undeclared whatever happens::

        with AsyncSubscriber(session, "cpih/r1/state/*/0", loop) as sub:
            key, payload = await sub.queue.get()
    """

    def __init__(self, session: zenoh.Session, key_expr: str,
                 loop: asyncio.AbstractEventLoop, *, maxsize: int = 65_536,
                 max_bytes: int = 32 * 2**20, max_sample: int = 2 * 65_536 + 64,
                 on_batch: Callable[[], None] | None = None) -> None:
        self.key_expr = key_expr
        self.queue: asyncio.Queue[tuple[str, bytes]] = _SizedQueue(self)
        self.maxsize = maxsize
        self.max_bytes = max_bytes
        self.max_sample = max_sample
        self._held = 0  # payload bytes handed over or queued
        self.received = 0
        self.dropped = 0
        self._on_batch = on_batch
        self._loop = loop
        self._lock = threading.Lock()
        self._batch: list[tuple[str, bytes]] = []  # handed over, not yet on the queue
        self._waiters: list[asyncio.Future[bool]] = []
        self._subscriber: zenoh.Subscriber[None] | None = session.declare_subscriber(
            # on the subscriber's own thread, fed by the network thread through a FIFO of 256
            # samples: 13 against 32 us of CPU a sample on the network thread itself (zenoh-
            # python's network thread pays for entering Python on every call; session 11)
            key_expr, zenoh.handlers.Callback(self._on_sample, indirect=True))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """On a Zenoh thread: append to the batch; wake the loop for a new batch."""
        if sample.kind != _PUT:
            return
        payload = sample.payload.to_bytes()
        size = len(payload)
        with self._lock:
            if (len(self._batch) >= self.maxsize or size > self.max_sample
                    or self._held + size > self.max_bytes):
                self.dropped += 1  # too large, or the loop is far behind: a flood
                return
            self._held += size
            self._batch.append((str(sample.key_expr), payload))
            first = len(self._batch) == 1
        if first:
            with contextlib.suppress(RuntimeError):  # loop closed: the receiver is gone
                self._loop.call_soon_threadsafe(self.flush)

    def flush(self) -> None:
        """Move what was handed over onto :attr:`queue` now (on the loop; the hand-over does
        it anyway, a consumer about to stop calls it so as not to miss the last batch)."""
        with self._lock:
            batch, self._batch = self._batch, []
        self.received += len(batch)
        room = max(self.maxsize - self.queue.qsize(), 0)
        if len(batch) > room:
            self.dropped += len(batch) - room
            self._release(sum(len(p) for _, p in batch[room:]))
            batch = batch[:room]
        for item in batch:
            self.queue.put_nowait(item)
        if self._on_batch is not None:
            self._on_batch()
        self.notify()

    def notify(self) -> None:
        """Wake every :meth:`wait_nonempty` (a consumer that checks messages as they arrive
        calls it when it has something new)."""
        waiters, self._waiters = self._waiters, []
        for waiter in waiters:
            if not waiter.done():
                waiter.set_result(True)

    def _release(self, size: int) -> None:
        with self._lock:
            self._held -= size

    async def wait_nonempty(self, timeout: float) -> bool:
        """Wait until :attr:`queue` holds something (``True``) or ``timeout`` seconds passed.

        Cheaper than ``asyncio.wait_for(queue.get(), timeout)`` per sample (no task each time):
        drain with ``queue.get_nowait()`` afterwards.
        """
        if not self.queue.empty():
            return True
        if timeout <= 0:
            return False
        waiter: asyncio.Future[bool] = self._loop.create_future()
        self._waiters.append(waiter)
        handle = self._loop.call_later(timeout, _resolve, waiter, False)
        try:
            return await waiter
        finally:
            handle.cancel()


class DirectSubscriber(_Declared):
    """A subscriber that hands each sample's key and bytes to ``handle`` on a Zenoh thread.

    For a consumer that checks and keeps what arrives in microseconds, under its own lock
    (:class:`agents.runtime._Inbox`): nothing waits for the event loop, so a flood is consumed
    as it arrives, and the loop is woken only when the consumer decides
    (``loop.call_soon_threadsafe``), not per sample or per batch.

    ``handle`` runs on the subscriber's own callback thread, which zenoh-python feeds from the
    network thread through a FIFO of 256 samples (``indirect=True``): a short burst never
    holds up the network thread, and a consumer slower than the senders holds at most those
    256 samples, then pushes back on the network instead of growing a queue (what was put
    with congestion control DROP, a flood's default, is dropped on the way: 14,234 of 20,000
    samples put at once reached a consumer taking 0.5 ms each). It is also cheaper than
    running Python on the network thread itself (``indirect=False``): 13 against 32 us of CPU
    per sample for its put, routing and delivery in one process (docs/benchmarks.md, session
    11). ``handle`` must still be short and must not block (a full FIFO stalls the network
    thread, hence every subscriber of the session) nor put to Zenoh and wait; an exception it raises is caught
    and logged (the first one, then every 1024th), counted in :attr:`errors`, and the sample
    is dropped: nothing propagates into Zenoh.

    Parameters
    ----------
    session : zenoh.Session
        An open session.
    key_expr : str
        What to subscribe to.
    handle : callable
        ``handle(key, payload)``, on Zenoh's thread.
    max_sample : int
        Largest payload handed on; larger samples are dropped unread and counted in
        :attr:`dropped`.

    Examples
    --------
    Use as a context manager, so the subscriber is undeclared whatever happens::

        with DirectSubscriber(session, "cpih/r1/state/*/0", inbox.push) as sub:
            ...
    """

    def __init__(self, session: zenoh.Session, key_expr: str,
                 handle: Callable[[str, bytes], None], *,
                 max_sample: int = 2 * 65_536 + 64) -> None:
        self.key_expr = key_expr
        self.max_sample = max_sample
        self.dropped = 0
        self.errors = 0
        self._handle = handle
        self._lock = threading.Lock()  # the counters (Zenoh may call from several threads)
        self._subscriber: zenoh.Subscriber[None] | None = session.declare_subscriber(
            key_expr, zenoh.handlers.Callback(self._on_sample, indirect=True))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """On the subscriber's callback thread: the size check, then the handler; never raises."""
        try:
            if sample.kind != _PUT:
                return
            payload = sample.payload.to_bytes()
            if len(payload) > self.max_sample:
                with self._lock:
                    self.dropped += 1  # larger than any message can be: dropped unread
                return
            self._handle(str(sample.key_expr), payload)
        except Exception:  # a bug in the handler must not reach Zenoh's thread
            with self._lock:
                self.errors += 1
                errors = self.errors
            if errors % 1024 == 1:
                log.exception("%s: a sample's handler failed (%d so far); sample dropped",
                              self.key_expr, errors)
