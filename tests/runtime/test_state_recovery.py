"""A STATE push the network lost is asked for again, over real Zenoh sessions.

The push is lost below the cache (the bytes left the sender and never arrived, as on a link
that goes down with bytes in its socket buffers): the receiver, still waiting, asks the
sender's :class:`StateCache` and gets the very bytes. What was never emitted (a fault dropped
or corrupted it) is never served, a rogue queryable's answers are checked like pushes and
bounded, and a rogue querier gets nothing it did not ask for properly.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import pytest
import zenoh

from agents.runtime import AgentPlan, _collect, _Inbox
from cpih_net.net.bridge import DirectSubscriber
from cpih_net.net.recovery import MAX_STATE_REPLIES, StateCache, ask_states
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.keys import new_run_id, state_inbox, state_key
from cpih_net.wire.messages import MAX_MESSAGE_BYTES, Kind, StateMessage
from cpih_net.wire.signing import KeyRing, Signer, seal

Sessions = Callable[[], zenoh.Session]


class _Lost:
    """The network below the publisher: whatever is put here never arrives."""

    def __init__(self) -> None:
        self.put_count = 0

    def put(self, data: bytes) -> None:
        self.put_count += 1

    def undeclare(self) -> None:
        pass


def _keys() -> tuple[dict[int, Signer], KeyRing]:
    signers = {i: Signer.generate(i) for i in range(3)}
    return signers, KeyRing({i: s.public_bytes() for i, s in signers.items()})


def _plan(run: str, *, timeout: float, recover_after: float) -> AgentPlan:
    return AgentPlan(run, 0, 3, 2, 5, senders=(1, 2), receivers=(1, 2),
                     round_timeout=timeout, recover_after=recover_after)


async def _gather(session: zenoh.Session, run: str, keyring: KeyRing, plan: AgentPlan,
                  round_: int) -> tuple[dict[int, tuple[float, ...]], Acceptor]:
    """Receiver 0 collects round ``round_`` as the agent does, asking like the agent."""
    loop = asyncio.get_running_loop()
    acceptor = Acceptor(run, 0, Kind.STATE, 2, frozenset(plan.senders), keyring=keyring,
                        policy="ed25519", window=1)
    inbox = _Inbox(acceptor, loop)
    inbox.current = round_

    def ask(r: int, missing: set[int]) -> None:
        def on_reply(sender: int, key: str, payload: bytes) -> None:  # on Zenoh's thread
            inbox.take_reply(r, sender, key, payload)
        ask_states(session, run, 0, r, sorted(missing), on_reply, timeout=0.5)

    with DirectSubscriber(session, state_inbox(run, 0), inbox.push,
                          max_sample=MAX_MESSAGE_BYTES):
        got = await _collect(inbox, plan, round_, ask)
    return {j: tuple(v) for j, v in got.items()}, acceptor


def _envelope(signers: dict[int, Signer], run: str, sender: int, round_: int,
              value: tuple[float, float]) -> bytes:
    return seal(StateMessage(run, round_, sender, 0, value), signers[sender])


@pytest.mark.asyncio
async def test_a_lost_push_is_asked_for_and_arrives(sessions: Sessions) -> None:
    run = new_run_id("lost")
    signers, keyring = _keys()
    receiver, one, two = sessions(), sessions(), sessions()
    cache1, cache2 = StateCache(one, run, 1), StateCache(two, run, 2)
    try:
        # sender 1's push reaches the network and is lost there; sender 2's arrives
        lost = _Lost()
        data1 = _envelope(signers, run, 1, 3, (1.0, 2.0))
        cache1.offer(0, 3, data1)
        cache1.emitting(lost).put(data1)
        data2 = _envelope(signers, run, 2, 3, (5.0, 6.0))
        pub2 = two.declare_publisher(state_key(run, 2, 0))
        cache2.offer(0, 3, data2)

        async def push_later() -> None:
            await asyncio.sleep(0.3)  # after the receiver subscribed
            cache2.emitting(pub2).put(data2)

        task = asyncio.create_task(push_later())
        plan = _plan(run, timeout=20.0, recover_after=0.5)
        got, acceptor = await _gather(receiver, run, keyring, plan, 3)
        await task
        assert lost.put_count == 1
        assert got == {1: (1.0, 2.0), 2: (5.0, 6.0)}
        assert dict(acceptor.rejected) == {}  # nothing counted: no duplicate, no junk
        assert cache1.served >= 1
        pub2.undeclare()
    finally:
        cache1.close()
        cache2.close()


@pytest.mark.asyncio
async def test_what_a_fault_kept_back_is_never_served(sessions: Sessions) -> None:
    """Offered but not emitted (a drop), or emitted other than offered (a corruption): the
    receiver waits out its deadline without the message, as the simulator says."""
    run = new_run_id("kept")
    signers, keyring = _keys()
    receiver, one, two = sessions(), sessions(), sessions()
    cache1, cache2 = StateCache(one, run, 1), StateCache(two, run, 2)
    try:
        cache1.offer(0, 2, _envelope(signers, run, 1, 2, (1.0, 1.0)))  # dropped: never put
        data2 = _envelope(signers, run, 2, 2, (2.0, 2.0))
        cache2.offer(0, 2, data2)
        broken = bytearray(data2)
        broken[-5] ^= 0xFF
        cache2.emitting(_Lost()).put(bytes(broken))  # corrupted on the way out, then lost
        plan = _plan(run, timeout=1.6, recover_after=0.3)
        got, acceptor = await _gather(receiver, run, keyring, plan, 2)
        assert got == {}
        assert dict(acceptor.rejected) == {}
        assert cache1.served == cache2.served == 0
    finally:
        cache1.close()
        cache2.close()


@pytest.mark.asyncio
async def test_the_cache_answers_only_a_precise_question(sessions: Sessions) -> None:
    """A rogue querier: wildcards, no round, another round, junk parameters, a round that was
    forgotten. Only the one precise question gets the one envelope."""
    run = new_run_id("ask")
    signers, _ = _keys()
    rogue, one = sessions(), sessions()
    cache = StateCache(one, run, 1)
    try:
        data = _envelope(signers, run, 1, 4, (3.0, 4.0))
        cache.offer(0, 4, data)
        cache.emitting(_Lost()).put(data)

        def answers(selector: str) -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in rogue.get(selector, timeout=1.0)
                    if r.ok is not None]

        for _ in range(50):  # until the queryable's declaration reached the router
            if answers(f"{state_key(run, 1, 0)}?round=4") == [data]:
                break
        assert cache.served >= 1
        served = cache.served
        for selector in (f"cpih/{run}/state/1/*?round=4", f"cpih/{run}/state/**",
                         state_key(run, 1, 0), f"{state_key(run, 1, 0)}?round=3",
                         f"{state_key(run, 1, 0)}?round=x", f"{state_key(run, 1, 0)}?round=" +
                         "9" * 5000, f"{state_key(run, 1, 2)}?round=4"):
            assert answers(selector) == [], selector
        cache.forget_before(5)
        assert len(cache) == 0
        assert answers(f"{state_key(run, 1, 0)}?round=4") == []
        assert cache.served == served
    finally:
        cache.close()


@pytest.mark.asyncio
async def test_a_rogue_queryable_cannot_push_a_value_or_flood(sessions: Sessions) -> None:
    """Another participant answers the receiver's question for sender 1: forgeries signed
    with another key, junk, and a flood. At most MAX_STATE_REPLIES answers are checked, each
    is counted and dropped, and the receiver takes no value from it."""
    run = new_run_id("rogue")
    _, keyring = _keys()
    receiver, rogue = sessions(), sessions()
    key = state_key(run, 1, 0)
    impostor = Signer.generate(1)  # sender 1's name, a key the ring does not hold
    forged = seal(StateMessage(run, 2, 1, 0, (1e9, 1e9)), impostor)

    def flood(query: zenoh.Query) -> None:
        for k in range(100):
            query.reply(key, forged if k % 2 else b"\x93junk")

    queryable = rogue.declare_queryable(key, zenoh.handlers.Callback(flood, indirect=False))
    try:
        plan = AgentPlan(run, 0, 3, 2, 5, senders=(1,), receivers=(1,), round_timeout=3.2,
                         recover_after=0.5)
        got, acceptor = await _gather(receiver, run, keyring, plan, 2)
        assert got == {}
        rejected = sum(acceptor.rejected.values())
        assert 1 <= rejected <= 6 * MAX_STATE_REPLIES  # asked six times at most, each bounded
        assert acceptor.rejected["signature"] >= 1
    finally:
        queryable.undeclare()
