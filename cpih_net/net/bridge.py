"""From Zenoh callbacks to asyncio.

zenoh-python 1.x has no async API. Its callbacks run on Zenoh's threads, and a slow callback
stalls every other subscriber of the session, so the callbacks here do one thing only: hand the
sample's key and bytes to the event loop with ``loop.call_soon_threadsafe``. Everything else
(decoding, validation, bookkeeping) happens on the loop.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

import zenoh

__all__ = ["AsyncSubscriber", "threadsafe_callback"]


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


class AsyncSubscriber:
    """A subscriber whose samples land in an :class:`asyncio.Queue` of ``(key, payload)``.

    Parameters
    ----------
    session : zenoh.Session
        An open session.
    key_expr : str
        What to subscribe to.
    loop : asyncio.AbstractEventLoop
        The loop that owns :attr:`queue`.

    Examples
    --------
    Use as a context manager, so the subscriber is undeclared whatever happens::

        with AsyncSubscriber(session, "cpih/r1/state/*/0", loop) as sub:
            key, payload = await sub.queue.get()
    """

    def __init__(self, session: zenoh.Session, key_expr: str,
                 loop: asyncio.AbstractEventLoop) -> None:
        self.key_expr = key_expr
        self.queue: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()
        self.received = 0
        self._subscriber: zenoh.Subscriber[None] | None = session.declare_subscriber(
            key_expr, threadsafe_callback(loop, self._deliver))

    def _deliver(self, key: str, payload: bytes, is_put: bool) -> None:
        if is_put:
            self.received += 1
            self.queue.put_nowait((key, payload))

    def close(self) -> None:
        """Undeclare the subscriber (idempotent)."""
        sub, self._subscriber = self._subscriber, None
        if sub is not None:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()

    def __enter__(self) -> AsyncSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
