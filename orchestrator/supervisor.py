"""The orchestrator's side of a run, independent of the scenario: joining, reports, the end.

:func:`supervise` waits for every agent's alive token, opens round 1 by arriving at barrier 1,
then collects REPORT messages round by round (rounds ``1 .. rounds``). A round is *closed* when
every expected reporter's report for it arrived, or when its deadline passed (then the missing
reporters are recorded). The orchestrator leads the rounds (protocol version 2): closing round
``r`` it arrives at barrier ``r + 1`` at once, which is what the agents wait for, and only then
hands the closed round to ``on_round`` (where the scenario layer runs the online checks and
writes its history), so that work overlaps the agents' next round. Arriving at barrier
``rounds + 1`` releases the agents; it then waits for them to leave.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import statistics
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from cpih_net.errors import ProtocolError
from cpih_net.net.barrier import RoundBarrier
from cpih_net.net.bridge import AsyncSubscriber
from cpih_net.net.control import ControlPlane, absent
from cpih_net.net.recovery import fetch_reports
from cpih_net.wire.accept import Acceptor, SigningPolicy
from cpih_net.wire.evidence import Evidence, evidence_pattern
from cpih_net.wire.keys import report_key, report_pattern, round_barrier_pattern
from cpih_net.wire.links import LinkKeys
from cpih_net.wire.messages import ORCHESTRATOR, Kind, ReportMessage
from cpih_net.wire.signing import KeyRing, Signer

__all__ = ["RoundRecord", "Supervision", "SupervisorPlan", "supervise"]

log = logging.getLogger("cpih.orchestrator")

#: how many times a lost report is asked for from the agents' caches (0.5 s apart)
RECOVERY_ATTEMPTS = 6
#: evidence messages checked after this many bad ones are counted as bad unchecked
MAX_BAD_EVIDENCE = 64
#: reports read from the queue before the loop looks at the clock and the agents again
DRAIN_AT_ONCE = 4096
#: a round open this long (seconds; or ten times the recent median round, if longer) makes the
#: orchestrator ask the agents' caches for the reports it still waits for
PROBE_AFTER = 1.0


@dataclass(frozen=True)
class SupervisorPlan:
    """The run as the orchestrator supervises it.

    Parameters
    ----------
    run_id : str
        The run.
    n_agents : int
        Number of agent processes (all must join).
    dim : int
        State dimension.
    rounds : int
        Number of rounds.
    reporters : frozenset of int
        Agents whose report closes a round (the normal agents).
    join_timeout : float
        Seconds to wait for every agent to join.
    round_timeout : float
        Seconds a round may take, counted from when the previous round closed.
    leave_timeout : float
        Seconds to wait for the agents to leave after the last round.
    policy : {"ed25519", "none"}
        Signing policy.
    """

    run_id: str
    n_agents: int
    dim: int
    rounds: int
    reporters: frozenset[int]
    join_timeout: float = 60.0
    round_timeout: float = 30.0
    leave_timeout: float = 30.0
    policy: SigningPolicy = "ed25519"
    #: a restarted orchestrator resumes at this round (the agents are already running)
    start_round: int = 1
    resume: bool = False
    #: keep every :class:`RoundRecord` in :attr:`Supervision.records` (tests); a long run passes
    #: them to ``on_round`` only, so the orchestrator's memory does not grow with the rounds
    keep_records: bool = True


@dataclass(frozen=True)
class RoundRecord:
    """One closed round: the reported states and what was missing.

    Attributes
    ----------
    round : int
        The round.
    states : dict of int to tuple of float
        Reported state after the round, per reporter.
    heard : dict of int to tuple of int
        Whom each reporter heard in the round.
    missing : frozenset of int
        Expected reporters without a report when the round closed.
    empty : frozenset of int
        Reporters whose rule found no admissible point (they kept their state).
    closed_at : float
        ``time.monotonic()`` when the round closed.
    """

    round: int
    states: dict[int, tuple[float, ...]]
    heard: dict[int, tuple[int, ...]]
    missing: frozenset[int]
    empty: frozenset[int]
    closed_at: float
    down: frozenset[int] = frozenset()
    recovered: frozenset[int] = frozenset()
    #: cumulative rejected-message counts by reason: per reporter, and the orchestrator's own
    rejected: dict[int, dict[str, int]] = field(default_factory=dict)
    orchestrator_rejected: dict[str, int] = field(default_factory=dict)


@dataclass
class Supervision:
    """The outcome of :func:`supervise`."""

    joined: bool = False
    missing_at_join: frozenset[int] = frozenset()
    aborted: bool = False
    #: every round's record, only if the plan asks for them (``keep_records``)
    records: list[RoundRecord] = field(default_factory=list)
    #: rounds closed by this orchestrator
    closed: int = 0
    #: ``time.monotonic()`` when each closed round closed (``closed_at[:closed]``; compact)
    closed_at: array[float] = field(default_factory=lambda: array("d"))
    rejected: dict[str, int] = field(default_factory=dict)
    agent_rejected: dict[int, dict[str, int]] = field(default_factory=dict)
    started_at: float = 0.0
    join_seconds: float = 0.0
    #: verified equivocation evidence: dicts with culprit, round, receiver, reported_by
    evidence: list[dict[str, object]] = field(default_factory=list)
    #: evidence messages that did not verify (a receiver cannot frame an honest sender)
    bad_evidence: int = 0
    #: control messages on the orchestrator's key it did not send, and abort tokens, by op
    unsigned_control: dict[str, int] = field(default_factory=dict)
    #: rejected control messages (joins, leaves) by reason
    control_rejected: dict[str, int] = field(default_factory=dict)


async def supervise(session: zenoh.Session, plan: SupervisorPlan, *,
                    keyring: KeyRing | None, signer: Signer | None = None,
                    on_round: Callable[[RoundRecord], None] | None = None,
                    stop: asyncio.Event | None = None) -> Supervision:
    """Supervise one run on an open ``session`` (which the caller closes).

    A round closes as soon as every expected reporter's report arrived. Under faults it also
    closes when each reporter still awaited has either *departed* (its alive token vanished
    while others are still visible: it crashed or froze; it keeps its last state) or *moved
    on* (a report of a later round arrived, so this one was lost); reports still missing then
    are fetched from the agents' report caches (:class:`cpih_net.net.recovery.ReportCache`)
    before the round is closed with them missing. Every wait is bounded by
    ``plan.round_timeout``.

    Parameters
    ----------
    session : zenoh.Session
        The orchestrator's session.
    plan : SupervisorPlan
        The run.
    keyring : KeyRing or None
        Public keys (required for signed runs).
    signer : Signer or None
        The orchestrator's private key (required for signed runs): it signs the control
        messages (``open``, ``abort``).
    on_round : callable, optional
        Called with each closed round, in order.
    stop : asyncio.Event, optional
        Set it (e.g. from a SIGTERM handler) to abort the run: the abort token is declared and
        every agent stops at its next wait.
    """
    loop = asyncio.get_running_loop()
    result = Supervision()
    stop = stop or asyncio.Event()
    agents = frozenset(range(plan.n_agents))
    # per-link tags on REPORT messages (protocol version 4): checked instead of signatures
    links = LinkKeys(plan.run_id, signer, keyring, agents) if plan.policy == "ed25519" and \
        signer is not None and keyring is not None else None
    acceptor = Acceptor(plan.run_id, ORCHESTRATOR, Kind.REPORT, plan.dim, agents,
                        keyring=keyring, policy=plan.policy, window=plan.rounds, links=links)
    t0 = time.monotonic()
    with (AsyncSubscriber(session, report_pattern(plan.run_id), loop) as sub,
          AsyncSubscriber(session, evidence_pattern(plan.run_id), loop, maxsize=1024,
                          max_bytes=4 * 2**20) as evidence,
          ControlPlane(session, plan.run_id, ORCHESTRATOR, loop, rounds=plan.rounds,
                       agents=agents, signer=signer, keyring=keyring,
                       policy=plan.policy) as control,
          RoundBarrier(session, plan.run_id, ORCHESTRATOR, loop,  # hints only
                       watch=round_barrier_pattern(plan.run_id, plan.rounds + 1),
                       watch_abort=False) as barrier):
        try:
            return await _supervise(session, plan, keyring, on_round, stop, result, acceptor,
                                    sub, barrier, control, agents, t0)
        finally:
            _check_evidence(evidence, keyring, result)
            result.unsigned_control = dict(control.foreign)
            result.control_rejected = dict(control.rejected)


def _check_evidence(sub: AsyncSubscriber, keyring: KeyRing | None, result: Supervision) -> None:
    seen: set[tuple[int, int, int]] = set()
    sub.flush()  # evidence handed over but not yet queued (its thread is not the leaves')
    result.bad_evidence += sub.dropped  # a flood: dropped unread
    while not sub.queue.empty():
        key, payload = sub.queue.get_nowait()
        if keyring is None or result.bad_evidence >= MAX_BAD_EVIDENCE:
            result.bad_evidence += 1  # unsigned runs have no evidence; a flood: unchecked
            continue
        try:
            ev = Evidence.from_bytes(payload, keyring)
        except ProtocolError:
            result.bad_evidence += 1
            continue
        if (ev.culprit, ev.round, ev.receiver) not in seen:
            seen.add((ev.culprit, ev.round, ev.receiver))
            result.evidence.append({"culprit": ev.culprit, "round": ev.round,
                                    "receiver": ev.receiver,
                                    "reported_by": key.rsplit("/", 1)[-1]})


async def _supervise(session: zenoh.Session, plan: SupervisorPlan, keyring: KeyRing | None,
                     on_round: Callable[[RoundRecord], None] | None, stop: asyncio.Event,
                     result: Supervision, acceptor: Acceptor, sub: AsyncSubscriber,
                     barrier: RoundBarrier, control: ControlPlane, agents: frozenset[int],
                     t0: float) -> Supervision:
    loop = asyncio.get_running_loop()
    if plan.resume:
        await barrier.wait_alive(agents, min(plan.join_timeout, 2.0))  # a hint: bounded
        # (re)open the round to continue: the predecessor may have died before its opening
        # of that round left the process (agents already in it ignore a second one)
        control.open(min(plan.start_round, plan.rounds + 1))
        barrier.arrive(min(plan.start_round, plan.rounds + 1))
    else:
        # present means a verified signed join: an alive token alone proves nothing
        join = asyncio.ensure_future(control.wait_joined(agents, plan.join_timeout))
        stopper = asyncio.ensure_future(stop.wait())
        await asyncio.wait({join, stopper}, return_when=asyncio.FIRST_COMPLETED)
        if not join.done() or join.result():
            join.cancel()
            stopper.cancel()
            result.missing_at_join = agents if not join.done() else join.result()
            result.aborted = True
            log.error("agents %s did not join within %.0f s",
                      sorted(result.missing_at_join), plan.join_timeout)
            control.abort(0)
            await asyncio.sleep(0.2)  # let the abort propagate before closing
            return result
        stopper.cancel()
        control.open(1)
        barrier.arrive(1)
    result.joined = True
    result.join_seconds = time.monotonic() - t0
    result.started_at = time.monotonic()
    by_round: dict[int, dict[int, ReportMessage]] = {}
    latest: dict[int, int] = {}
    cached: set[tuple[int, int]] = set()  # (round, sender) fetched from a report cache
    current, opened = plan.start_round, time.monotonic()
    latencies: collections.deque[float] = collections.deque(maxlen=20)  # the last 20 rounds
    probed = opened
    if plan.resume:  # what happened while no orchestrator was listening: from the caches
        await _recover(session, plan, keyring, current, by_round, plan.reporters, cached,
                       links=acceptor.links)

    confirmed: tuple[frozenset[int], frozenset[int], float] = (frozenset(), frozenset(), 0.0)

    async def departed(hint: frozenset[int]) -> frozenset[int]:
        """Departures hinted by vanished alive tokens, confirmed by asking the router."""
        nonlocal confirmed
        if not hint:
            return hint
        if hint != confirmed[0] or time.monotonic() - confirmed[2] > 1.0:
            gone = await loop.run_in_executor(None, absent, session, plan.run_id, hint, 1.0)
            confirmed = (hint, gone, time.monotonic())
        return confirmed[1]

    def take(key: str, payload: bytes) -> None:
        msg = acceptor.accept(key, payload, current)
        if isinstance(msg, ReportMessage):
            by_round.setdefault(msg.round, {})[msg.sender] = msg
            latest[msg.sender] = max(latest.get(msg.sender, 0), msg.round)

    while current <= plan.rounds and not stop.is_set():
        for _ in range(min(sub.queue.qsize(), DRAIN_AT_ONCE)):  # what is here (bounded)
            take(*sub.queue.get_nowait())
        got = by_round.get(current, {})
        timed_out = time.monotonic() - opened >= plan.round_timeout
        visible = barrier.alive - {ORCHESTRATOR}
        down = await departed((plan.reporters - barrier.alive - got.keys()) if visible
                              else frozenset())
        waiting = plan.reporters - got.keys() - down
        moved_on = {s for s in waiting if latest.get(s, 0) > current}
        now = time.monotonic()
        # a round far slower than usual: reports may have been lost (router restart), and the
        # agents cannot move on before this round closes, so ask their caches now and then
        patience = max(PROBE_AFTER, 10 * statistics.median(latencies)) if latencies \
            else PROBE_AFTER
        if waiting and not timed_out and now - opened >= patience and now - probed >= patience:
            probed = now
            await _recover(session, plan, keyring, current, by_round, waiting, cached,
                           attempts=1, links=acceptor.links)
            continue
        if not waiting or timed_out or waiting <= moved_on:
            if waiting:
                await _recover(session, plan, keyring, current, by_round, waiting, cached,
                               links=acceptor.links)
                got = by_round.get(current, {})
            record = RoundRecord(
                current, {s: m.state for s, m in sorted(got.items())},
                {s: m.heard for s, m in sorted(got.items())},
                plan.reporters - got.keys() - down,
                frozenset(s for s, m in got.items() if m.empty), time.monotonic(),
                down=frozenset(down - got.keys()),
                recovered=frozenset(s for s in got if (current, s) in cached),
                rejected={s: dict(m.rejected) for s, m in sorted(got.items())},
                orchestrator_rejected=dict(acceptor.rejected))
            if not stop.is_set():
                control.open(current + 1)  # opens the next round (releases: after the last)
                # a hint token for the release only: a liveliness token on a new key every
                # round makes every Zenoh session and the router keep each key expression
                # (about 1.5 MB per 1,000 rounds, docs/reliability.md); harnesses follow the
                # signed openings instead
                barrier.arrive(current + 1, declare=current + 1 > plan.rounds)
            next_opened = time.monotonic()
            if record.missing:
                log.warning("round %d closed without reports from %s", current,
                            sorted(record.missing))
            for s, m in got.items():
                result.agent_rejected[s] = dict(m.rejected)
            if plan.keep_records:
                result.records.append(record)
            result.closed += 1
            result.closed_at.append(record.closed_at)
            if on_round is not None:
                on_round(record)
            for stale in [k for k in by_round if k <= current]:
                del by_round[stale]
            cached.difference_update([c for c in cached if c[0] <= current])
            acceptor.forget_before(current + 1)
            latencies.append(record.closed_at - opened)
            current, opened = current + 1, next_opened
            probed = opened
            continue
        # wake up now and then: liveliness changes (and ``stop``) do not arrive on the queue
        if sub.queue.empty():
            left = max(0.0, min(0.25, plan.round_timeout - (time.monotonic() - opened)))
            await sub.wait_nonempty(left)
        else:
            await asyncio.sleep(0)  # a busy queue (a flood): still let the rest run
    result.rejected = dict(acceptor.rejected)
    if sub.dropped:  # a flood filled the queue
        result.rejected["overflow"] = sub.dropped
    if stop.is_set():
        result.aborted = True
        control.abort(current)
        await asyncio.sleep(0.2)
        return result
    # the agents were released; wait until each said it leaves (signed) or is gone, so none
    # misses the release (it may ask the orchestrator's cache for it until then)
    leaving = asyncio.ensure_future(control.wait_left(agents, plan.leave_timeout))
    stopper = asyncio.ensure_future(stop.wait())
    await asyncio.wait({leaving, stopper}, return_when=asyncio.FIRST_COMPLETED)
    for task in (leaving, stopper):
        task.cancel()
    return result


async def _recover(session: zenoh.Session, plan: SupervisorPlan, keyring: KeyRing | None,
                   current: int, by_round: dict[int, dict[int, ReportMessage]],
                   wanted: frozenset[int] | set[int], cached: set[tuple[int, int]], *,
                   attempts: int = 0, links: LinkKeys | None = None) -> set[int]:
    """Fetch lost reports from the agents' caches; return who was recovered for ``current``.

    ``attempts`` (default :data:`RECOVERY_ATTEMPTS`) queries, 0.5 s apart, until every wanted
    report was found.
    """
    loop = asyncio.get_running_loop()
    found: set[int] = set()
    for attempt in range(attempts or RECOVERY_ATTEMPTS):  # the router may be coming back: retry a little
        if attempt:
            await asyncio.sleep(0.5)
        replies = await loop.run_in_executor(None, fetch_reports, session, plan.run_id, "*",
                                             1.0)
        # a fresh acceptor: these are second copies of messages, not duplicates or replays
        checker = Acceptor(plan.run_id, ORCHESTRATOR, Kind.REPORT, plan.dim,
                           frozenset(range(plan.n_agents)), keyring=keyring,
                           policy=plan.policy, window=plan.rounds, links=links)
        for key, payload in replies:
            chunk = key.rsplit("/", 1)[-1]
            if not chunk.isdigit():
                continue
            msg = checker.accept(report_key(plan.run_id, int(chunk)), payload, current)
            if isinstance(msg, ReportMessage) and msg.sender not in by_round.get(msg.round, {}):
                by_round.setdefault(msg.round, {})[msg.sender] = msg
                cached.add((msg.round, msg.sender))
                if msg.round == current and msg.sender in wanted:
                    found.add(msg.sender)
        if found >= set(wanted):
            break
    if found:
        log.warning("round %d: recovered the reports of %s from their caches", current,
                    sorted(found))
    return found
