"""The signed control plane of a run (docs/protocol.md, version 3, section 5).

Everything that makes a participant change what it does travels as a signed CONTROL message
(:class:`cpih_net.wire.messages.ControlMessage`) put on ``cpih/<run>/control/<sender>``:

* an agent's ``join`` (its subscriptions are in place; repeated until round 1 opens, so an
  orchestrator that starts later still gets it) and ``leave`` (it finished);
* the orchestrator's ``open`` of round ``r`` (``r = rounds + 1`` releases the agents) and
  ``abort``.

The orchestrator also answers queries on its control key with its latest ``open`` and its
``abort``: an agent that missed a push (it rejoined, the router restarted, or a flood spent
the budget of signature checks) asks there, after ``poll`` seconds of waiting and then
periodically. Each message is checked by a :class:`~cpih_net.wire.accept.ControlAcceptor`
before it is acted on; liveliness tokens are only hints (the fault harness and the
orchestrator's departure detection read them, and a departure is confirmed with a liveliness
query before it counts).

An orchestrator counts the control messages it sees on its own key that it did not send, and
the abort liveliness tokens (:attr:`ControlPlane.foreign`): somebody tried to steer the run.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import time
from collections import Counter

import zenoh

from cpih_net.errors import ProtocolError
from cpih_net.net.bridge import AsyncSubscriber, threadsafe_callback
from cpih_net.wire.accept import ControlAcceptor, SigningPolicy
from cpih_net.wire.keys import abort_key, alive_pattern, control_key, control_pattern
from cpih_net.wire.messages import (
    MAX_CONTROL_BYTES,
    ORCHESTRATOR,
    ControlMessage,
    decode,
)
from cpih_net.wire.signing import KeyRing, Signer, seal

__all__ = ["ControlPlane", "absent", "latest_open"]

log = logging.getLogger("cpih.control")

#: how often an agent repeats its ``join`` until round 1 opens (seconds)
JOIN_EVERY = 0.25
#: most replies of one query that are checked (the rest cost nothing)
MAX_REPLIES = 8
#: forged control messages the orchestrator decodes to count them by op (then: "unread")
FOREIGN_DECODED = 1024


def _wake(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


class ControlPlane:
    """One participant's side of the control plane.

    Parameters
    ----------
    session : zenoh.Session
    run_id : str
    me : int
        This participant (``-1``: the orchestrator).
    loop : asyncio.AbstractEventLoop
    rounds : int
    agents : frozenset of int
        The run's agents.
    signer : Signer or None
        This participant's key (``None`` in an unsigned run).
    keyring : KeyRing or None
    policy : {"ed25519", "none"}
    """

    def __init__(self, session: zenoh.Session, run_id: str, me: int,
                 loop: asyncio.AbstractEventLoop, *, rounds: int, agents: frozenset[int],
                 signer: Signer | None, keyring: KeyRing | None,
                 policy: SigningPolicy = "ed25519") -> None:
        if policy == "ed25519" and signer is None:
            raise ValueError("a signed run needs this participant's private key")
        self.run_id = run_id
        self.me = me
        self.rounds = rounds
        self._session = session
        self._loop = loop
        self._signer = signer
        self.acceptor = ControlAcceptor(run_id, rounds, agents if me == ORCHESTRATOR
                                        else frozenset(), orchestrator=me != ORCHESTRATOR,
                                        keyring=keyring, policy=policy)
        #: the caller's current round: the epoch of the per-sender budget
        self.epoch = 0
        #: orchestrator: control messages on its key it did not send, and abort tokens
        self.foreign: Counter[str] = Counter()
        # its own latest messages (delivered back to it on its key); bounded: a long run
        self._own: collections.deque[bytes] = collections.deque(maxlen=64)
        self._served: dict[str, bytes] = {}  # op -> envelope (the orchestrator's cache)
        self._waiters: list[asyncio.Future[None]] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._closed = False
        self._queryable: zenoh.Queryable[None] | None = None
        self._hints: list[zenoh.Subscriber[None]] = []
        self._publisher = session.declare_publisher(
            control_key(run_id, me), congestion_control=zenoh.CongestionControl.BLOCK)
        self._sub = AsyncSubscriber(
            session, control_pattern(run_id) if me == ORCHESTRATOR else
            control_key(run_id, ORCHESTRATOR), loop, maxsize=4096, max_bytes=2**20,
            max_sample=MAX_CONTROL_BYTES, on_batch=self._drain)
        if me == ORCHESTRATOR:
            self._queryable = session.declare_queryable(
                control_key(run_id, ORCHESTRATOR),
                zenoh.handlers.Callback(self._answer, indirect=False))
            self._hints.append(session.liveliness().declare_subscriber(
                abort_key(run_id), threadsafe_callback(loop, self._on_abort_hint),
                history=True))

    # -- state --------------------------------------------------------------------------------
    @property
    def opened(self) -> int:
        """The highest round the orchestrator verifiably opened (0: none yet)."""
        return self.acceptor.opened

    @property
    def aborted(self) -> bool:
        """The orchestrator verifiably aborted the run."""
        return self.acceptor.aborted

    @property
    def joined(self) -> frozenset[int]:
        """Agents whose signed ``join`` arrived (orchestrator)."""
        return frozenset(self.acceptor.joined)

    @property
    def left(self) -> frozenset[int]:
        """Agents whose signed ``leave`` arrived (orchestrator)."""
        return frozenset(self.acceptor.left)

    @property
    def rejected(self) -> Counter[str]:
        """Rejected control messages by reason."""
        return self.acceptor.rejected

    # -- receiving ----------------------------------------------------------------------------
    def _take(self, key: str, payload: bytes) -> None:
        if self.me == ORCHESTRATOR and key.endswith("/orchestrator"):
            if payload in self._own:
                return  # its own message, delivered back
            self._count_foreign(payload)
            return
        if self.acceptor.accept(key, payload, self.epoch) is not None:
            self._notify()

    def _count_foreign(self, payload: bytes) -> None:
        op = "junk"
        if sum(self.foreign.values()) >= FOREIGN_DECODED:
            op = "unread"  # a flood: counted, no longer decoded
        elif len(payload) <= MAX_CONTROL_BYTES:
            with contextlib.suppress(ProtocolError):
                msg = decode(payload).message
                if isinstance(msg, ControlMessage):
                    op = msg.op
        if not self.foreign:
            log.warning("a control message (%s) on the orchestrator's key that it did not "
                        "sign: ignored, and counted", op)
        self.foreign[op] += 1

    def _on_abort_hint(self, _key: str, _payload: bytes, is_put: bool) -> None:
        if is_put:
            log.warning("an abort liveliness token the orchestrator did not declare: ignored")
            self.foreign["abort"] += 1

    def _drain(self) -> None:
        queue = self._sub.queue
        while not queue.empty():
            self._take(*queue.get_nowait())

    def _notify(self) -> None:
        waiters, self._waiters = self._waiters, []
        for waiter in waiters:
            _wake(waiter)

    async def _change(self, timeout: float) -> None:
        if timeout <= 0:
            return
        waiter: asyncio.Future[None] = self._loop.create_future()
        self._waiters.append(waiter)
        handle = self._loop.call_later(timeout, _wake, waiter)
        try:
            await waiter
        finally:
            handle.cancel()

    def _get(self, timeout: float) -> list[tuple[str, bytes]]:
        out: list[tuple[str, bytes]] = []
        with contextlib.suppress(zenoh.ZError):
            replies = self._session.get(control_key(self.run_id, ORCHESTRATOR),
                                        timeout=timeout,
                                        consolidation=zenoh.ConsolidationMode.NONE)
            for reply in replies:
                if reply.ok is not None and len(out) < MAX_REPLIES:
                    out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    async def query(self, timeout: float = 1.0) -> None:
        """Ask the orchestrator's cache for its latest ``open`` and ``abort`` (agents)."""
        replies = await self._loop.run_in_executor(None, self._get, timeout)
        before = (self.opened, self.aborted)
        for key, payload in replies:
            self.acceptor.accept(key, payload, self.epoch)
        if (self.opened, self.aborted) != before:
            self._notify()

    async def wait_open(self, round_: int, timeout: float, *, poll: float = 0.5) -> bool:
        """Wait until round ``round_`` (or a later one) is open; ``False`` on the deadline.

        Returns at once when the run is aborted (check :attr:`aborted`). After ``poll``
        seconds without it, and then every ``poll`` seconds, asks the orchestrator's cache.
        """
        start = time.monotonic()
        deadline = start + timeout
        next_poll = start + poll
        while self.opened < round_ and not self.aborted:
            now = time.monotonic()
            if now >= deadline:
                return False
            if now >= next_poll:
                await self.query(min(1.0, max(0.05, deadline - now)))
                next_poll = time.monotonic() + poll
                continue
            await self._change(min(deadline, next_poll) - now)
        return True

    async def wait_joined(self, agents: frozenset[int], timeout: float) -> frozenset[int]:
        """Wait for every agent's signed ``join`` (orchestrator); return those missing."""
        deadline = time.monotonic() + timeout
        while True:
            missing = agents - self.joined
            remaining = deadline - time.monotonic()
            if not missing or remaining <= 0:
                return missing
            await self._change(remaining)

    async def wait_left(self, agents: frozenset[int], timeout: float) -> frozenset[int]:
        """Wait for every agent's signed ``leave`` (orchestrator), or for its alive token to be
        gone (asked of the router every half second); return those still there."""
        deadline = time.monotonic() + timeout
        next_check = time.monotonic() + 0.5
        while True:
            missing = agents - self.left
            now = time.monotonic()
            if not missing or now >= deadline:
                return missing
            if now >= next_check:
                gone = await self._loop.run_in_executor(None, absent, self._session,
                                                        self.run_id, missing, 0.5)
                if gone >= missing:
                    return frozenset()
                next_check = time.monotonic() + 0.5
                continue
            await self._change(min(deadline, next_check) - now)

    # -- sending ------------------------------------------------------------------------------
    def _put(self, message: ControlMessage) -> bytes:
        data = seal(message, self._signer)
        if self.me == ORCHESTRATOR:
            self._own.append(data)
        with contextlib.suppress(zenoh.ZError):
            self._publisher.put(data)
        return data

    def open(self, round_: int) -> None:
        """Open ``round_`` (orchestrator): push it, and serve it to whoever asks."""
        msg = ControlMessage(self.run_id, round_, ORCHESTRATOR, ORCHESTRATOR, op="open")
        self._served["open"] = self._put(msg)
        self.epoch = round_

    def abort(self, round_: int) -> None:
        """Abort the run (orchestrator): push it, and serve it to whoever asks."""
        if "abort" not in self._served:
            msg = ControlMessage(self.run_id, min(round_, self.rounds + 1), ORCHESTRATOR,
                                 ORCHESTRATOR, op="abort")
            self._served["abort"] = self._put(msg)

    def _answer(self, query: zenoh.Query) -> None:
        with contextlib.suppress(zenoh.ZError):
            for data in list(self._served.values()):
                query.reply(control_key(self.run_id, ORCHESTRATOR), data)

    def join(self, round_: int) -> None:
        """Announce this agent (its subscriptions are in place) and repeat it every
        :data:`JOIN_EVERY` seconds until ``round_`` opens or the run is aborted."""
        data = self._put(ControlMessage(self.run_id, round_, self.me, ORCHESTRATOR, op="join"))

        async def repeat() -> None:
            while not self._closed and self.opened < round_ and not self.aborted:
                await asyncio.sleep(JOIN_EVERY)
                with contextlib.suppress(zenoh.ZError):
                    self._publisher.put(data)

        self._tasks.append(self._loop.create_task(repeat()))

    def leave(self) -> None:
        """Tell the orchestrator this agent finished (it may stop waiting for it)."""
        self._put(ControlMessage(self.run_id, self.rounds + 1, self.me, ORCHESTRATOR,
                                 op="leave"))

    def close(self) -> None:
        """Undeclare the subscriptions and the queryable; stop repeating (idempotent)."""
        self._closed = True
        for task in self._tasks:
            task.cancel()
        self._tasks = []
        self._sub.close()
        items: list[zenoh.Subscriber[None] | zenoh.Queryable[None] | zenoh.Publisher] = [
            *self._hints, self._publisher]
        if self._queryable is not None:
            items.append(self._queryable)
        self._hints, self._queryable = [], None
        for item in items:
            with contextlib.suppress(zenoh.ZError):
                item.undeclare()

    def __enter__(self) -> ControlPlane:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def absent(session: zenoh.Session, run_id: str, participants: frozenset[int] | set[int],
           timeout: float = 1.0) -> frozenset[int]:
    """Which of ``participants`` have no alive token at the router now (blocking).

    Used to confirm a departure seen as a liveliness hint: a forged token that appeared and
    vanished cannot make a live participant count as departed. If the router cannot be
    asked, nobody is reported absent.
    """
    from cpih_net.wire.keys import parse_participant

    present: set[int] = set()
    try:
        for reply in session.liveliness().get(alive_pattern(run_id), timeout=timeout):
            if reply.ok is not None:
                with contextlib.suppress(ProtocolError):
                    present.add(parse_participant(str(reply.ok.key_expr).rsplit("/", 1)[-1]))
    except zenoh.ZError:
        return frozenset()
    return frozenset(participants) - present


def latest_open(session: zenoh.Session, run_id: str, *, rounds: int, keyring: KeyRing | None,
                policy: SigningPolicy, timeout: float = 2.0) -> int:
    """The highest round the orchestrator verifiably opened, from its cache (blocking; 0:
    none, or no orchestrator answered). What a restarted agent rejoins after."""
    acceptor = ControlAcceptor(run_id, rounds, keyring=keyring, policy=policy)
    with contextlib.suppress(zenoh.ZError):
        replies = session.get(control_key(run_id, ORCHESTRATOR), timeout=timeout,
                              consolidation=zenoh.ConsolidationMode.NONE)
        for k, reply in enumerate(replies):
            if reply.ok is not None and k < MAX_REPLIES:
                acceptor.accept(str(reply.ok.key_expr), reply.ok.payload.to_bytes())
    return acceptor.opened
