"""The round loop of one agent process, independent of what the agent computes.

Rounds are numbered ``1 .. rounds`` like the simulator's. One round ``r`` of agent ``i``
(``docs/protocol.md``, section *Rounds*):

1. wait for the orchestrator's signed ``open`` of round ``r`` (protocol version 3: it sends
   it once round ``r - 1`` is closed; :class:`cpih_net.net.control.ControlPlane`), at most
   ``barrier_timeout`` seconds (``join_timeout`` in round 1, after the agent's signed
   ``join``); then ``behaviour.prepare(r)`` (a Byzantine agent waits there for the reports it
   needs). Liveliness tokens are only hints: none makes the agent skip a round or stop;
2. publish one STATE message per out-neighbour ``k``, on ``cpih/<run>/state/<i>/<k>``, holding
   ``behaviour.outgoing(r, k)``;
3. collect the in-neighbours' STATE messages of round ``r`` until all have arrived or
   ``round_timeout`` seconds have passed: a neighbour that did not deliver by then is *silent*
   in round ``r``. After ``recover_after`` seconds, and then every ``recover_after`` seconds,
   the agent asks the senders still missing for their message
   (:class:`cpih_net.net.recovery.StateCache`): a push the network lost (a link cut with
   bytes in flight) arrives after all, through whatever path the routers found. Senders the
   scenario's faults make unheard (``behaviour.unheard``) are neither waited for nor taken,
   and in a round the scenario takes the agent down (``behaviour.is_down``) it collects
   nothing; after such a round it asks which round is open and joins that one (woken from a
   pause), asking the state caches at once;
4. ``behaviour.update(r, received)`` gives the new state, which goes to the orchestrator in a
   REPORT message on ``cpih/<run>/report/<i>``.

A behaviour whose ``outgoing_ahead`` attribute is true (a normal agent: what it shows in round
``r + 1`` depends only on its state after round ``r``) has its round ``r + 1`` messages encoded
and signed right after its round ``r`` report, while the orchestrator is still closing the
round, so that opening round ``r + 1`` costs it only the puts.

After the last round the agent waits for the signed ``open`` of round ``rounds + 1`` (the
release, once the orchestrator has every report), sends a signed ``leave`` and ends. Every
wait has a deadline, so an agent never blocks forever; a signed ``abort`` ends the loop at the
next wait.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from array import array
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import zenoh

from cpih_net.net.bridge import DirectSubscriber
from cpih_net.net.control import ControlPlane
from cpih_net.net.recovery import StateCache, ask_states
from cpih_net.wire.accept import Acceptor, SigningPolicy
from cpih_net.wire.keys import alive_key, barrier_key, report_key, state_inbox, state_key
from cpih_net.wire.links import LinkKeys
from cpih_net.wire.messages import (
    MAX_MESSAGE_BYTES,
    ORCHESTRATOR,
    Kind,
    ReportMessage,
    StateMessage,
)
from cpih_net.wire.signing import KeyRing, Signer, seal, seal_round

__all__ = ["AgentPlan", "AgentStats", "Behaviour", "Update", "run_agent"]

log = logging.getLogger("cpih.agent")

Vector = tuple[float, ...]


@dataclass(frozen=True)
class Update:
    """The result of one round's update: the new state, and whether the rule found no point."""

    state: Sequence[float]
    empty: bool = False


class Behaviour(Protocol):
    """What an agent computes; the runtime only moves values around.

    An optional attribute ``outgoing_ahead`` (default false) declares that
    ``outgoing(r + 1, k)`` may be called as soon as ``update(r, ...)`` returned, before
    ``prepare(r + 1)``; an optional method ``outgoing_many(r, receivers)`` returns the values
    for several receivers at once (a mapping; equal to one ``outgoing`` call each). An
    optional method ``is_down(r)`` says that the scenario takes the agent down in round ``r``
    (crashed or paused, :class:`agents.faults.FaultAwareBehaviour`): the runtime then collects
    nothing in that round (what it would hear is not used) and, after it, asks the
    orchestrator's cache which round is open, so that an agent woken from a pause joins the
    open round at once (docs/protocol.md, section 5.2, step 5). An optional method
    ``unheard(r, senders)`` names the senders whose round-``r`` message the scenario's faults
    make unheard: the runtime neither waits for them nor takes their message.
    """

    async def prepare(self, round_: int) -> None:
        """Called after barrier ``round_`` passed, before any value of the round is sent."""
        ...

    def outgoing(self, round_: int, receiver: int) -> Sequence[float] | None:
        """The value to show ``receiver`` in ``round_`` (``None``: send nothing)."""
        ...

    def update(self, round_: int, received: Mapping[int, Vector]) -> Update | None:
        """The state after ``round_`` from the values heard (``None``: send no report)."""
        ...


@dataclass(frozen=True)
class AgentPlan:
    """Everything about a run one agent needs, besides its behaviour.

    Parameters
    ----------
    run_id : str
        The run.
    agent : int
        This agent's id.
    n_agents : int
        Number of agents (ids ``0 .. n_agents - 1``).
    dim : int
        State dimension.
    rounds : int
        Number of rounds (numbered ``1 .. rounds``).
    senders : tuple of int
        In-neighbours, whose STATE messages this agent waits for (itself excluded).
    receivers : tuple of int
        Out-neighbours, to which it sends STATE messages (itself excluded).
    round_timeout, barrier_timeout, join_timeout, final_timeout : float
        Deadlines in seconds: collecting a round's messages; one barrier; the first barrier
        (everyone joining); the last barrier (the orchestrator collecting the last reports).
    policy : {"ed25519", "none"}
        Signing policy of the run.
    wait_for_senders : bool
        Wait for the senders' values each round (``False`` for an agent that ignores them,
        such as a Byzantine one: their messages are still validated and drained).
    """

    run_id: str
    agent: int
    n_agents: int
    dim: int
    rounds: int
    senders: tuple[int, ...]
    receivers: tuple[int, ...]
    round_timeout: float = 10.0
    barrier_timeout: float = 10.0
    join_timeout: float = 60.0
    final_timeout: float = 30.0
    policy: SigningPolicy = "ed25519"
    wait_for_senders: bool = True
    #: rejoining after a restart: rounds ``resume_round .. first_round - 1`` were missed (the
    #: agent reports them with its unchanged state), the loop rejoins at ``first_round``
    resume_round: int = 1
    first_round: int = 1
    #: called with each piece of equivocation evidence the acceptor finds (signed runs)
    evidence_sink: Callable[[Any], None] | None = None
    #: seconds of waiting for a round's messages before asking the missing senders for them
    #: (and then between two askings); ``0`` never asks
    recover_after: float = 1.0


@dataclass
class AgentStats:
    """What happened in one agent's run (logged at the end, and useful to tests)."""

    rounds_done: int = 0
    aborted: bool = False
    silent: Counter[int] = field(default_factory=Counter)
    barrier_timeouts: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    round_seconds: array[float] = field(default_factory=lambda: array("d"))
    final_state: Vector | None = None
    control_rejected: Counter[str] = field(default_factory=Counter)


def _resolve(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


class _Inbox:
    """Checks STATE messages as they arrive, on Zenoh's thread, whatever the agent is doing.

    Each sample is checked when Zenoh hands it over (:meth:`push`, the handler of a
    :class:`~cpih_net.net.bridge.DirectSubscriber`), against the round the agent is in
    (:attr:`current`): accepted values wait in ``pending`` by round, everything else is counted
    and dropped. Nothing is queued, so a flood is consumed while the agent waits for an opening
    or computes, and never piles up (docs/protocol.md, section 6). The acceptor, ``pending``
    and ``current`` are shared by Zenoh's threads and the event loop: every use holds
    ``_lock``, and each hold is one check or one bookkeeping step (a few microseconds), so
    neither side waits long. The loop is woken only when what it waits for happened (the
    round's wanted senders all delivered, :meth:`complete`), about once a round, instead of
    once per batch of samples.

    The acceptor's ``on_evidence`` is called under the lock, on whichever thread checked the
    message: it must only schedule (the agent hands the evidence to the loop, which puts it).
    """

    def __init__(self, acceptor: Acceptor, loop: asyncio.AbstractEventLoop) -> None:
        self.acceptor = acceptor
        self.pending: dict[int, dict[int, Vector]] = {}
        self._current = 1
        self._loop = loop
        self._lock = threading.Lock()
        #: what the loop waits for: (round, senders, the future to resolve when all are in)
        self._want: tuple[int, frozenset[int], asyncio.Future[None]] | None = None

    @property
    def current(self) -> int:
        """The round the agent is in: messages are checked against it."""
        return self._current

    @current.setter
    def current(self, round_: int) -> None:
        with self._lock:
            self._current = round_

    def _keep(self, msg: Any) -> asyncio.Future[None] | None:
        """Under the lock: keep an accepted message; the waiter to wake if it completes."""
        assert isinstance(msg, StateMessage)
        got = self.pending.setdefault(msg.round, {})
        got[msg.sender] = msg.value
        want = self._want
        if want is not None and want[0] == msg.round and want[1] <= got.keys():
            self._want = None
            return want[2]
        return None

    def _wake(self, waiter: asyncio.Future[None]) -> None:
        with contextlib.suppress(RuntimeError):  # the loop closed: the agent is gone
            self._loop.call_soon_threadsafe(_resolve, waiter)

    def push(self, key: str, payload: bytes) -> None:
        """A pushed sample (on Zenoh's thread): check it now; wake the loop if it completes
        what the loop waits for."""
        with self._lock:
            msg = self.acceptor.accept(key, payload, self._current)
            waiter = None if msg is None else self._keep(msg)
        if waiter is not None:
            self._wake(waiter)

    def take_reply(self, round_: int, sender: int, key: str, payload: bytes) -> None:
        """An answer to asking ``sender`` for its round-``round_`` message (any thread).

        Checked as any pushed message, unless the push came in meanwhile: an answer that
        crossed its push is not a duplicate anyone sent.
        """
        with self._lock:
            if round_ != self._current or sender in self.pending.get(round_, {}):
                return
            msg = self.acceptor.accept(key, payload, self._current)
            waiter = None if msg is None else self._keep(msg)
        if waiter is not None:
            self._wake(waiter)

    def missing(self, round_: int, wanted: frozenset[int]) -> frozenset[int]:
        """The senders in ``wanted`` whose round-``round_`` message is not in yet."""
        with self._lock:
            return wanted - self.pending.get(round_, {}).keys()

    async def complete(self, round_: int, wanted: frozenset[int],
                       timeout: float) -> frozenset[int]:
        """Wait (on the loop) until every sender in ``wanted`` delivered round ``round_``, or
        ``timeout`` seconds passed; return the senders still missing."""
        with self._lock:
            missing = wanted - self.pending.get(round_, {}).keys()
            if not missing or timeout <= 0:
                return missing
            waiter: asyncio.Future[None] = self._loop.create_future()
            self._want = (round_, wanted, waiter)
        handle = self._loop.call_later(timeout, _resolve, waiter)
        try:
            await waiter
        finally:
            handle.cancel()
            with self._lock:
                if self._want is not None and self._want[2] is waiter:
                    self._want = None
                missing = wanted - self.pending.get(round_, {}).keys()
        return missing

    def take(self, round_: int) -> dict[int, Vector]:
        """Round ``round_``'s accepted values, removed; rounds before it are dropped (a pause
        skipped them: never collected)."""
        with self._lock:
            got = self.pending.pop(round_, {})
            for old in [k for k in self.pending if k < round_]:
                del self.pending[old]
        return got

    def forget_before(self, round_: int) -> None:
        """The acceptor forgets the rounds before ``round_`` (bounded memory)."""
        with self._lock:
            self.acceptor.forget_before(round_)

    def rejected_items(self, overflow: int = 0) -> tuple[tuple[str, int], ...]:
        """The rejected counts by reason, as the REPORT carries them (``overflow``, if not 0:
        the samples the subscriber dropped unread, counted as ``overflow``)."""
        with self._lock:
            if overflow:
                self.acceptor.rejected["overflow"] = overflow
            return tuple(self.acceptor.rejected.items())


async def _collect(inbox: _Inbox, plan: AgentPlan, round_: int,
                   ask: Callable[[int, set[int]], None], *, ask_now: bool = False,
                   unheard: frozenset[int] = frozenset()) -> dict[int, Vector]:
    """Gather round ``round_``'s values until every sender delivered or the deadline passed.

    The deadline holds however busy the inbox is: checking happens on Zenoh's thread as
    messages arrive, and this only waits for the inbox to say the round is complete. Every
    ``plan.recover_after`` seconds of waiting (from the start with ``ask_now``: a rejoining
    agent missed the pushes), ``ask(round_, missing)`` asks the missing senders again for what
    they sent. Senders in ``unheard`` (the scenario's faults say their message is not heard)
    are neither waited for nor taken.
    """
    wanted = frozenset(plan.senders) - unheard if plan.wait_for_senders else frozenset()
    now = time.monotonic()
    deadline = now + plan.round_timeout
    every = plan.recover_after if plan.recover_after > 0 else float("inf")
    next_ask = now if ask_now and plan.recover_after > 0 else now + every
    missing = inbox.missing(round_, wanted)
    while missing:
        now = time.monotonic()
        remaining = deadline - now
        if remaining <= 0:
            break  # the deadline passed
        if now >= next_ask:
            ask(round_, set(missing))
            next_ask = now + every
        missing = await inbox.complete(round_, wanted, min(remaining, next_ask - now))
    got = inbox.take(round_)
    for j in unheard & got.keys():
        del got[j]
    return got


def _seal_round(behaviour: Behaviour, plan: AgentPlan, r: int, receivers: Sequence[int],
                signer: Signer | None, links: LinkKeys | None = None) -> dict[int, bytes]:
    """The sealed STATE envelopes of round ``r``, per receiver (none for ``None`` values):
    one signature for the round over a Merkle tree of them (protocol version 5)."""
    many = getattr(behaviour, "outgoing_many", None)  # optional: all receivers at once
    values = many(r, receivers) if many is not None else \
        {k: behaviour.outgoing(r, k) for k in receivers}
    return seal_round([StateMessage(plan.run_id, r, plan.agent, k, tuple(value))
                       for k in receivers if (value := values.get(k)) is not None],
                      signer, links)


def _report(reporter: Any, plan: AgentPlan, r: int, update: Update | None,
            rejected: Callable[[], tuple[tuple[str, int], ...]], signer: Signer | None,
            links: LinkKeys | None, stats: AgentStats, heard: tuple[int, ...] = ()) -> None:
    """Seal and put round ``r``'s REPORT (``rejected()``: the counts it carries, read once the
    update is made)."""
    if update is not None:
        stats.final_state = tuple(float(x) for x in update.state)
        report = ReportMessage(plan.run_id, r, plan.agent, ORCHESTRATOR,
                               state=stats.final_state, heard=heard,
                               rejected=rejected(), empty=update.empty)
        data = seal(report, signer, links)  # tagged for the orchestrator (v4)
        put_report = getattr(reporter, "put_report", None)  # a report cache: told the round
        if put_report is not None:
            put_report(data, r)
        else:
            reporter.put(data)
    stats.rounds_done = r


async def run_agent(session: zenoh.Session, plan: AgentPlan, behaviour: Behaviour, *,
                    signer: Signer | None, keyring: KeyRing | None,
                    wrap: Callable[[int, Any], Any] | None = None) -> AgentStats:
    """Run every round of ``plan`` on an open ``session`` (which the caller closes).

    Parameters
    ----------
    session : zenoh.Session
        The agent's one session.
    plan : AgentPlan
        The run as this agent sees it.
    behaviour : Behaviour
        The values to send and the update.
    signer, keyring : Signer, KeyRing or None
        Required when ``plan.policy == "ed25519"``.
    wrap : callable, optional
        ``wrap(receiver, publisher)`` returns the object to publish through (receiver ``-1``:
        the report publisher); the fault-injection layer (:mod:`cpih_net.net.faults`) uses it.

    Returns
    -------
    AgentStats
    """
    if plan.policy == "ed25519" and (signer is None or keyring is None):
        raise ValueError("a signed run needs the agent's private key and the public keys")
    loop = asyncio.get_running_loop()
    stats = AgentStats()
    # per-link tags on STATE messages (protocol version 4, cpih_net.wire.links)
    links = LinkKeys(plan.run_id, signer, keyring, {*plan.senders, *plan.receivers,
                                                    ORCHESTRATOR}) \
        if plan.policy == "ed25519" and signer is not None and keyring is not None else None
    sink = plan.evidence_sink

    def on_evidence(ev: Any) -> None:
        """Called under the inbox's lock, on Zenoh's thread: the evidence is put from the loop
        (a put from inside a callback could wait on the very thread that runs it)."""
        assert sink is not None
        with contextlib.suppress(RuntimeError):  # the loop closed: the agent is gone
            loop.call_soon_threadsafe(sink, ev)

    acceptor = Acceptor(plan.run_id, plan.agent, Kind.STATE, plan.dim, frozenset(plan.senders),
                        keyring=keyring, policy=plan.policy, window=1,
                        on_evidence=on_evidence if sink is not None else None, links=links)
    stats.rejected = acceptor.rejected
    sent = StateCache(session, plan.run_id, plan.agent)
    publishers = {k: sent.emitting(session.declare_publisher(
        state_key(plan.run_id, plan.agent, k),
        congestion_control=zenoh.CongestionControl.BLOCK)) for k in plan.receivers}
    reporter = session.declare_publisher(report_key(plan.run_id, plan.agent),
                                         congestion_control=zenoh.CongestionControl.BLOCK)
    if wrap is not None:
        publishers = {k: wrap(k, pub) for k, pub in publishers.items()}
        reporter = wrap(ORCHESTRATOR, reporter)
    forget_reports: Callable[[int], None] | None = getattr(reporter, "forget_before", None)
    inbox = _Inbox(acceptor, loop)
    skip_to = max(plan.first_round, plan.resume_round)
    is_down: Callable[[int], bool] | None = getattr(behaviour, "is_down", None)
    unheard: Callable[[int, Sequence[int]], Any] | None = getattr(behaviour, "unheard", None)

    def down(round_: int) -> bool:
        return is_down is not None and bool(is_down(round_))

    # the round joined after missing pushes (a restart, a pause): asks the caches at once
    catch_up = plan.first_round if plan.first_round > 1 else 0
    ahead = bool(getattr(behaviour, "outgoing_ahead", False))
    sealed: tuple[int, dict[int, bytes]] | None = None  # next round's envelopes, made early
    hints: dict[str, zenoh.LivelinessToken] = {}

    def take(round_: int) -> Callable[[int, str, bytes], None]:
        def on_reply(sender: int, key: str, payload: bytes) -> None:  # on Zenoh's thread
            inbox.take_reply(round_, sender, key, payload)  # checked there, under its lock
        return on_reply

    def ask(round_: int, missing: set[int]) -> None:
        ask_states(session, plan.run_id, plan.agent, round_, sorted(missing), take(round_),
                   timeout=max(plan.recover_after, 0.1))

    def hint(key: str, on: bool = True) -> None:
        """Liveliness tokens are hints for a fault harness and the orchestrator only."""
        if on and key not in hints:
            hints[key] = session.liveliness().declare_token(key)
        elif not on and key in hints:
            with contextlib.suppress(zenoh.ZError):
                hints.pop(key).undeclare()

    try:
        with (DirectSubscriber(session, state_inbox(plan.run_id, plan.agent), inbox.push,
                               max_sample=MAX_MESSAGE_BYTES) as sub,
              ControlPlane(session, plan.run_id, plan.agent, loop, rounds=plan.rounds,
                           agents=frozenset(range(plan.n_agents)), signer=signer,
                           keyring=keyring, policy=plan.policy) as control):
            # subscriptions first: the join (and the alive hint) say they are in place
            hint(alive_key(plan.run_id, plan.agent))
            if skip_to == 1:
                hint(barrier_key(plan.run_id, 1, plan.agent))
            control.join(min(skip_to, plan.rounds + 1))
            rejoined = plan.first_round > 1
            if rejoined:  # the round to join is open already: learn it now, not at a poll
                await control.query()
            for r in range(plan.resume_round, plan.rounds + 1):
                if r < skip_to:  # missed (crashed, frozen): heard nobody, so did not move
                    _report(reporter, plan, r, behaviour.update(r, {}), inbox.rejected_items,
                            signer, links, stats)
                    continue
                start = time.monotonic()
                control.epoch = inbox.current = r
                # the orchestrator opens round r once round r-1 is closed (a signed ``open``);
                # if it is gone, wait for its successor, bounded by the deadline
                if r == 3:
                    hint(barrier_key(plan.run_id, 1, plan.agent), on=False)
                complete = await control.wait_open(
                    r, plan.join_timeout if r == 1 else plan.barrier_timeout)
                if control.aborted:
                    stats.aborted = True
                    log.warning("round %d: the orchestrator aborted the run", r)
                    break
                if not complete:
                    stats.barrier_timeouts += 1
                    log.warning("round %d: no signed opening of the round before the deadline",
                                r)
                await behaviour.prepare(r)
                envelopes = sealed[1] if sealed is not None and sealed[0] == r else \
                    _seal_round(behaviour, plan, r, tuple(publishers), signer, links)
                sealed = None
                sent.forget_before(r - 1)  # everyone is past those rounds
                outgoing = [(k, pub, envelopes[k]) for k, pub in publishers.items()
                            if k in envelopes]
                for k, _, data in outgoing:
                    sent.offer(k, r, data)
                for _, pub, data in outgoing:  # back to back: Zenoh batches them
                    pub.put(data)
                if down(r):  # heard nobody: take nothing, wait for nothing
                    inbox.take(r)
                    received = {}
                else:
                    received = await _collect(
                        inbox, plan, r, ask, ask_now=r == catch_up,
                        unheard=frozenset(unheard(r, plan.senders)) if unheard else frozenset())
                inbox.forget_before(r)
                if forget_reports is not None:  # only rounds still asked for (bounded memory)
                    forget_reports(control.opened - 2)
                if plan.wait_for_senders:
                    for j in set(plan.senders) - received.keys():
                        stats.silent[j] += 1
                # the samples dropped unread (larger than any message) count as "overflow"
                _report(reporter, plan, r, behaviour.update(r, received),
                        lambda: inbox.rejected_items(sub.dropped), signer, links, stats,
                        heard=tuple(received))
                stats.round_seconds.append(time.monotonic() - start)
                if down(r) and control.opened <= r + 1 and not control.aborted:
                    # a paused process wakes when a later round opens, and the openings
                    # pushed while it was frozen are lost with its session: ask for the latest
                    await control.query(max(plan.recover_after, 0.1))
                if control.opened > r + 1:  # signed: the others went on without us (paused)
                    # the open round is still collecting (a pause ends as a round begins):
                    # join it, as the simulator has the agent back in it, and ask the others'
                    # state caches at once for the messages pushed while it was frozen
                    skip_to = catch_up = control.opened
                    log.warning("agent %d: after round %d, round %d is open: joins it",
                                plan.agent, r, skip_to)
                elif down(r) and r < plan.rounds and not down(r + 1):
                    catch_up = r + 1  # back from a down round: the pushes may be lost
                elif ahead and r < plan.rounds:  # while the orchestrator closes round r
                    sealed = (r + 1, _seal_round(behaviour, plan, r + 1, tuple(publishers),
                                                 signer, links))
            if not stats.aborted:
                # released once the orchestrator holds every report; if it crashed, its
                # successor releases us
                hint(barrier_key(plan.run_id, plan.rounds + 1, plan.agent))
                control.epoch = plan.rounds + 1
                if not await control.wait_open(plan.rounds + 1, plan.final_timeout):
                    log.warning("final barrier: no signed release before the deadline")
                control.leave()
            stats.control_rejected = control.rejected
    finally:
        for token in hints.values():
            with contextlib.suppress(zenoh.ZError):
                token.undeclare()
        sent.close()
        for pub in (*publishers.values(), reporter):
            pub.undeclare()
    return stats
