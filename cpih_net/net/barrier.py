"""A round barrier built from Zenoh liveliness tokens.

In protocol version 3 these tokens are **hints** only: any client can declare any token, so
nothing that changes what a participant does may rest on them (rounds are opened, runs aborted
and agents joined by signed control messages, :mod:`cpih_net.net.control`). The orchestrator
still declares its barrier tokens and follows the alive tokens through this class: fault
harnesses read the former, and a vanished alive token makes it *ask the router* whether the
participant departed. What follows describes the version-2 mechanism the class implements.

Protocol (``docs/protocol.md``, section *Rounds and the barrier*, version 2): a participant ready
for round ``r`` declares the token ``cpih/<run>/barrier/<r>/<participant>``, and passes the
barrier once it has seen the token of round ``r`` of every participant it waits for. Arrival is
sticky: a token that is undeclared later still counts for its round. A participant undeclares
its round ``r-2`` token when it declares ``r``, so at most two of its tokens are alive; keeping
``r-1`` alive is what lets a slow participant, still waiting in ``r-1``, see that the others
arrived there. Subscribing with ``history=True`` replays tokens declared before the subscriber
existed, so a late joiner sees everything it needs.

Which tokens a participant *watches* is a parameter: in a run (protocol version 2) the
orchestrator leads, so an agent watches only ``cpih/<run>/barrier/*/orchestrator`` (one event
per round instead of one per participant), and the orchestrator watches only the last barrier.

Departures are seen through the ``alive`` tokens: a participant whose alive token vanished
(crash: 1-2 ms; frozen: when its lease expires) is not waited for, and waited for again when
its alive token reappears. Every wait also has a deadline: the barrier never blocks forever.
The subscriptions are declared before the alive token, so whoever sees this participant's alive
token can rely on its subscriptions being in place at the router.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Collection
from dataclasses import dataclass

import zenoh

from cpih_net.errors import ProtocolError
from cpih_net.net.bridge import threadsafe_callback
from cpih_net.wire.keys import (
    abort_key,
    alive_key,
    alive_pattern,
    barrier_key,
    barrier_pattern,
    parse_participant,
    parse_round_key,
)

__all__ = ["BarrierOutcome", "RoundBarrier"]


@dataclass(frozen=True)
class BarrierOutcome:
    """How one wait at the barrier ended.

    Attributes
    ----------
    round : int
        The round waited for.
    complete : bool
        Every awaited participant arrived (``False``: the deadline passed first).
    missing : frozenset of int
        Awaited participants that had not arrived when the wait ended.
    departed : frozenset of int
        Participants not waited for because their alive token had vanished.
    waited : float
        Seconds spent waiting.
    aborted : bool
        The orchestrator's abort token was seen: the run is over.
    """

    round: int
    complete: bool
    missing: frozenset[int]
    departed: frozenset[int]
    waited: float
    aborted: bool = False


def _wake(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


class RoundBarrier:
    """Liveliness-token barrier of one participant in one run.

    Parameters
    ----------
    session : zenoh.Session
        An open session (the barrier never closes it).
    run_id : str
        The run.
    me : int
        This participant's id (``-1``: the orchestrator).
    loop : asyncio.AbstractEventLoop
        The event loop :meth:`wait` runs on.
    watch : str, optional
        Key expression of the barrier tokens to follow (default: every barrier token of the
        run, :func:`~cpih_net.wire.keys.barrier_pattern`). Tokens outside it are never seen, so
        only wait for participants it covers.
    watch_abort : bool
        Follow the abort token (protocol version 2). In version 3 nothing follows it: an
        abort is a signed control message (:mod:`cpih_net.net.control`).

    Notes
    -----
    Call :meth:`close` (or use ``with``) to undeclare the tokens and subscribers.
    """

    def __init__(self, session: zenoh.Session, run_id: str, me: int,
                 loop: asyncio.AbstractEventLoop, *, watch: str | None = None,
                 watch_abort: bool = True) -> None:
        self.run_id = run_id
        self.me = me
        self._session = session
        self._arrived: dict[int, set[int]] = {}
        self._alive: set[int] = set()
        self._departed: set[int] = set()
        self._tokens: dict[int, zenoh.LivelinessToken] = {}
        self._loop = loop
        self._waiters: list[asyncio.Future[None]] = []  # woken by any change
        self._floor = 0  # rounds below this are forgotten
        self._abort_token: zenoh.LivelinessToken | None = None
        self.aborted = False
        self.malformed = 0
        liveliness = session.liveliness()
        self._subs = [
            liveliness.declare_subscriber(
                watch or barrier_pattern(run_id), threadsafe_callback(loop, self._on_barrier),
                history=True),
            liveliness.declare_subscriber(
                alive_pattern(run_id), threadsafe_callback(loop, self._on_alive), history=True),
        ]
        if watch_abort:
            self._subs.append(liveliness.declare_subscriber(
                abort_key(run_id), threadsafe_callback(loop, self._on_abort), history=True))
        # last: seeing it means this participant's subscriptions are in place
        self._alive_token: zenoh.LivelinessToken | None = liveliness.declare_token(
            alive_key(run_id, me))

    # -- callbacks, on the loop -------------------------------------------------------------
    def _on_barrier(self, key: str, _payload: bytes, is_put: bool) -> None:
        if not is_put:
            return  # arrival is sticky
        try:
            round_, who = parse_round_key(key, self.run_id)
        except ProtocolError:
            self.malformed += 1
            return
        if round_ >= self._floor:
            self._arrived.setdefault(round_, set()).add(who)
            self._notify()

    def _on_alive(self, key: str, _payload: bytes, is_put: bool) -> None:
        try:
            who = parse_participant(key.rsplit("/", 1)[-1])
        except ProtocolError:
            self.malformed += 1
            return
        if is_put:
            self._alive.add(who)
            self._departed.discard(who)
        else:
            self._alive.discard(who)
            self._departed.add(who)
        self._notify()

    def _on_abort(self, _key: str, _payload: bytes, is_put: bool) -> None:
        if is_put:
            self.aborted = True
            self._notify()

    def _notify(self) -> None:
        waiters, self._waiters = self._waiters, []
        for waiter in waiters:
            if not waiter.done():
                waiter.set_result(None)

    async def _change(self, timeout: float) -> None:
        """Return at the next change of what the barrier saw, or after ``timeout`` seconds."""
        if timeout <= 0:
            return
        waiter: asyncio.Future[None] = self._loop.create_future()
        self._waiters.append(waiter)
        handle = self._loop.call_later(timeout, _wake, waiter)
        try:
            await waiter
        finally:
            handle.cancel()

    # -- API --------------------------------------------------------------------------------
    @property
    def alive(self) -> frozenset[int]:
        """Participants whose alive token is currently seen (this one included)."""
        return frozenset(self._alive)

    def _connected(self) -> bool:
        """Whether the session has a router (client mode) or a peer to talk to."""
        try:
            info = self._session.info
            return bool(list(info.routers_zid())) or bool(list(info.peers_zid()))
        except zenoh.ZError:
            return False

    def latest_round(self) -> int:
        """The highest round any other participant has been seen arriving at (0: none)."""
        return max((r for r, who in self._arrived.items() if who - {self.me}), default=0)

    def arrived(self, round_: int) -> frozenset[int]:
        """Participants seen arriving at ``round_`` so far."""
        return frozenset(self._arrived.get(round_, ()))

    def arrive(self, round_: int, *, declare: bool = True) -> None:
        """Declare this participant's token for ``round_`` and drop its ``round_ - 2`` token.

        With ``declare=False`` the token is not declared (the older ones are still dropped):
        the participant only follows the rounds.
        """
        if declare and round_ not in self._tokens:
            self._tokens[round_] = self._session.liveliness().declare_token(
                barrier_key(self.run_id, round_, self.me))
        for old in [r for r in self._tokens if r <= round_ - 2]:
            with contextlib.suppress(zenoh.ZError):
                self._tokens.pop(old).undeclare()
        self._floor = max(self._floor, round_ - 2)
        for old in [r for r in self._arrived if r < self._floor]:
            del self._arrived[old]

    async def wait_alive(self, participants: Collection[int], timeout: float) -> frozenset[int]:
        """Wait until every participant's alive token is seen; return those still missing."""
        deadline = time.monotonic() + timeout
        while True:
            missing = frozenset(participants) - self._alive
            remaining = deadline - time.monotonic()
            if not missing or remaining <= 0:
                return missing
            await self._change(remaining)

    async def wait(self, round_: int, participants: Collection[int], timeout: float, *,
                   excuse_departed: bool = True, declare: bool = True) -> BarrierOutcome:
        """Arrive at ``round_`` and wait for ``participants`` (this one need not be listed).

        Parameters
        ----------
        round_ : int
            The round about to start.
        participants : collection of int
            Who to wait for.
        timeout : float
            Seconds after which the wait ends anyway (``complete=False``).
        excuse_departed : bool
            Do not wait for participants whose alive token vanished (seen at least once, then
            gone). Never excuses a participant that was never seen.
        declare : bool
            Declare this participant's own token for ``round_`` (see :meth:`arrive`).
        """
        start = time.monotonic()
        self.arrive(round_, declare=declare)
        awaited = frozenset(participants) - {self.me}
        while True:
            # excuse departures only while this session still reaches the router (or sees
            # someone): if it lost the router, the others did not depart (issue 5)
            excuse = excuse_departed and (bool(self._alive - {self.me}) or self._connected())
            departed = frozenset(self._departed & awaited) if excuse else frozenset()
            missing = awaited - departed - self.arrived(round_)
            elapsed = time.monotonic() - start
            if not missing or elapsed >= timeout or self.aborted:
                return BarrierOutcome(round_, not missing, missing, departed, elapsed,
                                      self.aborted)
            await self._change(timeout - elapsed)

    def abort(self) -> None:
        """Declare the run's abort token (the orchestrator's way to stop every participant)."""
        if self._abort_token is None:
            self._abort_token = self._session.liveliness().declare_token(abort_key(self.run_id))

    def close(self) -> None:
        """Undeclare every token and subscriber (idempotent)."""
        items: list[zenoh.LivelinessToken | zenoh.Subscriber[None]] = [
            *self._tokens.values(), *self._subs]
        items += [t for t in (self._alive_token, self._abort_token) if t is not None]
        self._tokens, self._subs, self._alive_token, self._abort_token = {}, [], None, None
        for item in items:
            with contextlib.suppress(zenoh.ZError):
                item.undeclare()

    def __enter__(self) -> RoundBarrier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
