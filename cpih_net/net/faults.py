"""Application-layer link faults (the report cache is :mod:`cpih_net.net.recovery`).

A :class:`FaultyLink` stands in for the Zenoh publisher of one link ``sender -> receiver``
(``agents.runtime.run_agent(..., wrap=...)``): for every message it asks
:func:`cpih_net.sim.faults.link_fate` what happens to it, the same deterministic decision the
in-process simulator takes, and then drops, delays (with jitter), duplicates, holds back
(reorders) or corrupts it before it reaches Zenoh. Every fault that touched a message is
counted in :attr:`FaultyLink.counts` (the agent logs the totals, the harness reads them).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import Counter
from collections.abc import Sequence
from typing import Any

import zenoh

from cpih_net.sim.faults import FaultSpec, link_fate
from cpih_net.wire.messages import decode

__all__ = ["FaultyLink"]


class FaultyLink:
    """A publisher for one link that applies the scenario's link faults.

    Parameters
    ----------
    publisher : zenoh.Publisher
        The real publisher (``put``, ``undeclare``).
    faults : sequence of FaultSpec
        The run's resolved faults.
    seed : int
        The scenario seed (fates are drawn from it).
    sender, receiver : int
        The link.
    loop : asyncio.AbstractEventLoop
        Where delayed messages are scheduled.
    """

    def __init__(self, publisher: Any, faults: Sequence[FaultSpec], seed: int, sender: int,
                 receiver: int, loop: asyncio.AbstractEventLoop) -> None:
        self.publisher = publisher
        self.faults = tuple(faults)
        self.seed = seed
        self.sender = sender
        self.receiver = receiver
        self.loop = loop
        self.counts: Counter[str] = Counter()
        self._held: bytes | None = None
        self._timers: list[asyncio.TimerHandle] = []
        self._closed = False

    def _send(self, data: bytes) -> None:
        if not self._closed:
            with contextlib.suppress(zenoh.ZError):
                self.publisher.put(data)

    def put(self, data: bytes) -> None:
        """Publish one sealed message, through the faults active in its round."""
        round_ = decode(data).message.round
        fate = link_fate(self.faults, self.seed, round_, self.sender, self.receiver,
                         os_level=False)
        held, self._held = self._held, None
        self.counts.update(fate.causes)
        if fate.dropped:
            pass
        else:
            if fate.corrupt:
                buf = bytearray(data)
                for offset in fate.corrupt:
                    buf[offset % len(buf)] ^= 0xFF
                data = bytes(buf)
            copies = 2 if fate.duplicated else 1
            if fate.reordered:
                self._held = data  # goes out after the link's next message
            elif fate.delay_s > 0:
                now = self.loop.time()  # forget the timers that fired (bounded memory)
                self._timers = [t for t in self._timers if t.when() > now]
                for _ in range(copies):
                    self._timers.append(self.loop.call_later(fate.delay_s, self._send, data))
            else:
                for _ in range(copies):
                    self._send(data)
        if held is not None:
            self._send(held)

    def undeclare(self) -> None:
        """Flush a held message, cancel pending delays, undeclare the publisher."""
        if self._held is not None:
            self._send(self._held)
            self._held = None
        self._closed = True
        for timer in self._timers:
            timer.cancel()
        self.publisher.undeclare()
