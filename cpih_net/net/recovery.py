"""Recovery of what an orchestrator lost: the report cache of every agent.

A :class:`ReportCache` wraps the report publisher: it keeps the sealed REPORTs this agent
sent that may still be asked for (:meth:`ReportCache.forget_before`) and answers queries on
``cpih/<run>/reports/<agent>`` with all of them. An orchestrator
that lost reports (it crashed and restarted, or the router restarted) fetches them from there
(:func:`fetch_reports`); they are signed, so the cache cannot lie about them.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

import zenoh

from cpih_net.errors import ProtocolError
from cpih_net.wire.keys import PREFIX
from cpih_net.wire.messages import check_run_id, decode

__all__ = ["ReportCache", "fetch_reports", "reports_cache_key"]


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
        self._keep(data)
        if self._fd >= 0:
            os.write(self._fd, len(data).to_bytes(4, "big") + data)
            os.fsync(self._fd)
        self.publisher.put(data)

    def _keep(self, data: bytes) -> None:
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
