"""Recovery of what the network lost: the report and state caches of every agent.

A :class:`ReportCache` wraps the report publisher: it keeps the sealed REPORTs this agent
sent that may still be asked for (:meth:`ReportCache.forget_before`) and answers queries on
``cpih/<run>/reports/<agent>`` with all of them. An orchestrator
that lost reports (it crashed and restarted, or the router restarted) fetches them from there
(:func:`fetch_reports`); they are signed, so the cache cannot lie about them.

A :class:`StateCache` does the same for the STATE messages of the rounds still open: a push
can be lost although both ends are alive (a link that goes down takes the bytes in its socket
buffers with it, before the routers notice and route round it), and a receiver still waiting
for a sender asks for its message (:func:`ask_states`) on the sender's state key. Only the
bytes a publisher really put on the wire are served, exactly as they went: what a fault the
scenario asked for dropped, corrupted or held back is never served, so recovery repairs the
network and never a fault (docs/protocol.md, section 10).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import zenoh

from cpih_net.errors import ProtocolError
from cpih_net.wire.keys import PREFIX, state_key
from cpih_net.wire.messages import check_run_id, decode

__all__ = ["ReportCache", "StateCache", "ask_states", "fetch_reports", "reports_cache_key"]

#: most replies of one state query that are handed on (a rogue queryable cannot flood)
MAX_STATE_REPLIES = 4


def reports_cache_key(run_id: str, agent: int | str) -> str:
    """The queryable on which an agent serves the reports it sent.

    >>> reports_cache_key("r1", 3)
    'cpih/r1/reports/3'
    """
    return f"{PREFIX}/{check_run_id(run_id)}/reports/{agent}"


class ReportCache:
    """A report publisher that also serves the reports it sent on a queryable (bounded).

    Parameters
    ----------
    session : zenoh.Session
    publisher : zenoh.Publisher
        The real report publisher.
    run_id : str
    agent : int
    limit : int
        Most reports kept (the oldest are dropped first).
    persist : path-like, optional
        Also append every report to this file (length-prefixed, fsynced) and serve the ones
        already there: a restarted agent still answers for what its previous process sent.
    """

    def __init__(self, session: zenoh.Session, publisher: Any, run_id: str, agent: int,
                 limit: int = 4096, persist: str | os.PathLike[str] | None = None) -> None:
        self.publisher = publisher
        self.limit = limit
        self._sent: list[bytes] = []
        self._rounds: list[int] = []  # the round of each report kept (ascending as sent)
        self._fd = -1
        if persist is not None:
            for data in _read_frames(Path(persist))[-limit:]:
                self._keep(data)
            self._fd = os.open(persist, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        self._key = reports_cache_key(run_id, agent)
        self._queryable: Any = session.declare_queryable(
            self._key, zenoh.handlers.Callback(self._answer, indirect=False))

    def _answer(self, query: zenoh.Query) -> None:
        with contextlib.suppress(zenoh.ZError):
            for data in list(self._sent):
                query.reply(self._key, data)

    def put(self, data: bytes) -> None:
        """Publish a sealed report and keep it."""
        self.put_report(data, None)

    def put_report(self, data: bytes, round_: int | None) -> None:
        """:meth:`put`, told the report's round (the sender knows it: no decoding)."""
        self._keep(data, round_)
        if self._fd >= 0:
            os.write(self._fd, len(data).to_bytes(4, "big") + data)
            os.fsync(self._fd)
        self.publisher.put(data)

    def _keep(self, data: bytes, round_: int | None = None) -> None:
        if round_ is None:
            try:
                round_ = decode(data).message.round
            except ProtocolError:
                round_ = 0
        self._sent.append(data)
        self._rounds.append(round_)
        if len(self._sent) > self.limit:
            del self._sent[0], self._rounds[0]

    def forget_before(self, round_: int) -> None:
        """Drop the reports of rounds before ``round_``: nobody can ask for them any more.

        The agent calls it with ``opened - 2`` (``opened``: the highest round the orchestrator
        verifiably opened): a round below that was closed, and recorded, by an orchestrator
        that went on to open two more rounds, so neither it nor a successor resuming from its
        history asks for that round again (docs/protocol.md, section 10). What the cache keeps
        is then a few rounds' reports, plus the rounds reported while no orchestrator opened
        any (up to ``limit``).
        """
        k = 0
        while k < len(self._rounds) and self._rounds[k] < round_:
            k += 1
        if k:
            del self._sent[:k], self._rounds[:k]

    def __len__(self) -> int:
        return len(self._sent)

    def undeclare(self) -> None:
        """Undeclare the queryable and the publisher."""
        with contextlib.suppress(zenoh.ZError):
            self._queryable.undeclare()
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        self.publisher.undeclare()


def _read_frames(path: Path) -> list[bytes]:
    """The length-prefixed records of a report file (a torn last record is ignored)."""
    try:
        raw = path.read_bytes()
    except OSError:
        return []
    out, k = [], 0
    while k + 4 <= len(raw):
        n = int.from_bytes(raw[k:k + 4], "big")
        if k + 4 + n > len(raw):
            break
        out.append(raw[k + 4:k + 4 + n])
        k += 4 + n
    return out


def fetch_reports(session: zenoh.Session, run_id: str, agent: int | str = "*",
                  timeout: float = 2.0) -> list[tuple[str, bytes]]:
    """Ask agents' report caches for everything they sent: ``(key, payload)`` pairs.

    Blocking (call it from a thread); bounded by ``timeout`` seconds.
    """
    out: list[tuple[str, bytes]] = []
    with contextlib.suppress(zenoh.ZError):
        # every reply has the same key: without NONE, consolidation keeps only the last one
        replies = session.get(reports_cache_key(run_id, agent), timeout=timeout,
                              consolidation=zenoh.ConsolidationMode.NONE)
        for reply in replies:
            if reply.ok is not None:
                sample = reply.ok
                out.append((str(sample.key_expr), sample.payload.to_bytes()))
    return out


class _Emitting:
    """A publisher that tells its :class:`StateCache` what it really put on the wire."""

    def __init__(self, cache: StateCache, publisher: Any) -> None:
        self._cache = cache
        self.publisher = publisher

    def put(self, data: bytes) -> None:
        self.publisher.put(data)
        self._cache._emitted.add(data)

    def undeclare(self) -> None:
        self.publisher.undeclare()


class StateCache:
    """The STATE messages an agent put on the wire, served to a receiver that missed one.

    The agent wraps each raw per-receiver publisher with :meth:`emitting` (a fault layer goes
    on top of it, so the cache sees the bytes after the faults), and hands each sealed
    envelope to :meth:`offer` before it publishes it. A query on
    ``cpih/<run>/state/<agent>/<receiver>?round=<r>`` is answered with the envelope of round
    ``r`` for ``receiver`` if, and only if, those very bytes were emitted: a dropped, corrupted
    or held-back message, or one whose delay has not yet passed, is not served.

    Parameters
    ----------
    session : zenoh.Session
    run_id : str
    agent : int
        The sender.
    """

    def __init__(self, session: zenoh.Session, run_id: str, agent: int) -> None:
        self._offered: dict[tuple[int, int], bytes] = {}  # (receiver, round) -> envelope
        self._emitted: set[bytes] = set()
        self._run_id = run_id
        self._agent = agent
        self.served = 0
        self._queryable: Any = session.declare_queryable(
            f"{PREFIX}/{check_run_id(run_id)}/state/{agent}/*",
            zenoh.handlers.Callback(self._answer, indirect=False))

    def emitting(self, publisher: Any) -> Any:
        """``publisher``, telling this cache what it puts."""
        return _Emitting(self, publisher)

    def offer(self, receiver: int, round_: int, data: bytes) -> None:
        """The sealed round-``round_`` envelope for ``receiver``, about to be published."""
        self._offered[(receiver, round_)] = data

    def forget_before(self, round_: int) -> None:
        """Drop what was offered for rounds before ``round_`` (every receiver is past them)."""
        for slot in [s for s in self._offered if s[1] < round_]:
            del self._offered[slot]
        kept = set(self._offered.values())
        self._emitted = {d for d in self._emitted if d in kept}

    def __len__(self) -> int:
        return len(self._offered)

    def _answer(self, query: zenoh.Query) -> None:
        """On Zenoh's thread: one reply at most, and only with bytes that went out."""
        try:
            receiver = int(str(query.key_expr).rsplit("/", 1)[1])
            round_ = int(str(query.parameters.get("round")))
        except (IndexError, TypeError, ValueError):
            return  # not a question this cache answers (a wildcard, no round): no reply
        data = self._offered.get((receiver, round_))
        if data is not None and data in self._emitted:
            # counted before the reply goes out: whoever has the reply sees the count
            self.served += 1
            try:
                query.reply(state_key(self._run_id, self._agent, receiver), data)
            except zenoh.ZError:
                self.served -= 1

    def close(self) -> None:
        """Undeclare the queryable (idempotent)."""
        queryable, self._queryable = self._queryable, None
        if queryable is not None:
            with contextlib.suppress(zenoh.ZError):
                queryable.undeclare()


def ask_states(session: zenoh.Session, run_id: str, receiver: int, round_: int,
               senders: Iterable[int], on_reply: Callable[[int, str, bytes], None],
               timeout: float) -> None:
    """Ask each of ``senders`` for its round-``round_`` STATE message to ``receiver``.

    Does not block: each reply (at most :data:`MAX_STATE_REPLIES` per sender, whoever sends
    them) is handed to ``on_reply(sender, key, payload)`` on Zenoh's thread, so ``on_reply``
    must be short and never block: schedule (``loop.call_soon_threadsafe``), or check under a
    lock as the agent's inbox does (:meth:`agents.runtime._Inbox.take_reply`). The replies
    are what anyone on the network may say: check them as any pushed message.
    """
    for sender in senders:
        count = [0]

        def reply(r: zenoh.Reply, sender: int = sender, count: list[int] = count) -> None:
            sample = r.ok
            if sample is None or count[0] >= MAX_STATE_REPLIES:
                return
            count[0] += 1
            on_reply(sender, str(sample.key_expr), sample.payload.to_bytes())

        with contextlib.suppress(zenoh.ZError):
            session.get(f"{state_key(run_id, sender, receiver)}?round={round_}",
                        zenoh.handlers.Callback(reply, indirect=False), timeout=timeout,
                        consolidation=zenoh.ConsolidationMode.NONE)
