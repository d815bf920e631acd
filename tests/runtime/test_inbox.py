"""The agent's STATE inbox checks messages on Zenoh's thread, over real Zenoh sessions.

:class:`agents.runtime._Inbox` checks every sample as it arrives, on the inbox subscriber's
callback thread, under its own lock, and wakes the event loop only when the round it waits for
is complete. Attackers here: a rogue client flooding junk and valid-looking future-round
messages while the agent computes (the loop is busy and checks nothing itself), honest and
replayed messages landing exactly at the round switch and at the deadline, and answers to
recovery asks racing the pushes they repeat.
"""

from __future__ import annotations

import asyncio
import os
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from agents.runtime import AgentPlan, _collect, _Inbox
from cpih_net.net.bridge import DirectSubscriber
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.keys import new_run_id, state_inbox, state_key
from cpih_net.wire.merkle import pack_path
from cpih_net.wire.messages import (
    MAX_MESSAGE_BYTES,
    Kind,
    StateMessage,
    encode_signed,
    pack_envelope,
)
from cpih_net.wire.signing import KeyRing, Signer, seal

Sessions = Callable[[], zenoh.Session]
SENDERS = (1, 2, 3)


def _keys() -> tuple[dict[int, Signer], KeyRing]:
    signers = {i: Signer.generate(i) for i in range(4)}
    return signers, KeyRing({i: s.public_bytes() for i, s in signers.items()})


def _inbox(run: str, keyring: KeyRing, loop: asyncio.AbstractEventLoop,
           senders: tuple[int, ...] = SENDERS) -> _Inbox:
    acceptor = Acceptor(run, 0, Kind.STATE, 2, frozenset(senders), keyring=keyring,
                        policy="ed25519", window=1)
    return _Inbox(acceptor, loop)


def _plan(run: str, timeout: float, senders: tuple[int, ...] = SENDERS) -> AgentPlan:
    return AgentPlan(run, 0, 4, 2, 1000, senders=senders, receivers=senders,
                     round_timeout=timeout, recover_after=0.0)


def _no_ask(_round: int, _missing: set[int]) -> None:
    raise AssertionError("recover_after is 0: nobody is asked")


def _envelope(signers: dict[int, Signer], run: str, sender: int, round_: int) -> bytes:
    """Sender's round-``round_`` message to 0; its value says whose and which round it is."""
    return seal(StateMessage(run, round_, sender, 0, (float(round_), float(sender))),
                signers[sender])


def _forged_envelope(signed: bytes) -> bytes:
    """A well-formed version-5 STATE envelope (a round of one) with a random signature and
    tag: what a rogue without keys can make."""
    return pack_envelope(signed, os.urandom(64), os.urandom(16), pack_path(1, 0, []))


def _junk(run: str, round_: int) -> Iterator[tuple[str, bytes]]:
    """A keyless rogue's flood on agent 0's inbox: forgeries of the next round (well-formed,
    in the window, random signatures: each costs a signature check until the budget is
    spent), messages far in the future, random bytes, and payloads larger than any message."""
    k = 0
    while True:
        k += 1
        sender = SENDERS[k % len(SENDERS)]
        key = state_key(run, sender, 0)
        forged = encode_signed(StateMessage(run, round_ + 1, sender, 0, (-1.0, -1.0)))
        yield key, _forged_envelope(forged)
        far = encode_signed(StateMessage(run, 10**6 + k, sender, 0, (-1.0, -1.0)))
        yield key, _forged_envelope(far)
        yield key, os.urandom(40)
        yield key, b"\x00" * 70_000


@pytest.mark.asyncio
async def test_a_flood_is_consumed_while_the_agent_computes_and_the_round_completes(
        sessions: Sessions) -> None:
    run = new_run_id("inbox-flood")
    signers, keyring = _keys()
    receiver, rogue, honest = sessions(), sessions(), sessions()
    loop = asyncio.get_running_loop()
    inbox = _inbox(run, keyring, loop)
    inbox.current = 5
    sent = [0]
    stop = threading.Event()

    def flood() -> None:
        pubs: dict[str, zenoh.Publisher] = {}
        for key, payload in _junk(run, 5):
            if stop.is_set():
                break
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = rogue.declare_publisher(key)
            pub.put(payload)
            sent[0] += 1
        for pub in pubs.values():
            pub.undeclare()

    with DirectSubscriber(receiver, state_inbox(run, 0), inbox.push,
                          max_sample=MAX_MESSAGE_BYTES) as sub:
        await asyncio.sleep(0.5)  # the subscription reaches the router
        thread = threading.Thread(target=flood, daemon=True)
        thread.start()
        try:
            # the agent computes: the loop is busy for a second and checks nothing itself
            time.sleep(1.0)
            checked = sum(n for _, n in inbox.rejected_items())  # oversized ones left out
            assert checked > 100, "the flood was not checked while the loop was busy"
            assert sub.dropped > 0  # and the oversized junk was dropped unread
            assert inbox.pending == {}  # nothing the rogue sent was taken
            # the round still completes, as soon as the honest messages are in
            start = time.monotonic()
            for j in SENDERS:
                honest.put(state_key(run, j, 0), _envelope(signers, run, j, 5))
            got = await _collect(inbox, _plan(run, 10.0), 5, _no_ask)
            took = time.monotonic() - start
        finally:
            stop.set()
            thread.join(30)
        assert got == {j: (5.0, float(j)) for j in SENDERS}
        assert took < 5.0
        await asyncio.sleep(0.3)  # the flood's tail, and the budget's window (0.1 s) passes
        # the next round's message, early: kept (the round-6 forgeries spent sender 1's
        # budget for round 6 during the flood, but a window later it is back)
        honest.put(state_key(run, 1, 0), _envelope(signers, run, 1, 6))
        deadline = time.monotonic() + 5
        while not inbox.pending and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        rejected = dict(inbox.rejected_items(sub.dropped))
        # bounded: what is kept is one value per sender and round of the window, and the
        # acceptor remembers one envelope per accepted (sender, round)
        assert inbox.pending == {6: {1: (6.0, 1.0)}}
        assert len(inbox.acceptor._seen) == len(SENDERS) + 1
        assert sub.errors == 0
    assert sent[0] > 1000
    # every kind of junk was seen and counted under its reason
    for reason in ("round", "overflow"):
        assert rejected.get(reason, 0) > 0, (reason, rejected)
    assert rejected.get("signature", 0) + rejected.get("budget", 0) > 0, rejected
    assert sum(rejected.values()) - rejected.get("overflow", 0) > len(SENDERS), rejected
    assert "duplicate" not in rejected


@pytest.mark.asyncio
async def test_messages_at_the_round_switch_and_the_deadline_stay_in_their_round(
        sessions: Sessions) -> None:
    """Sender 1 puts its message of round r + 1 the moment the receiver enters round r (one
    round ahead: kept for r + 1, never lost); sender 2 puts its round-r message in round r,
    except every third round, where it puts it exactly at the receiver's deadline; a rogue
    replays the envelopes of the last rounds, all the time. No round ever holds a value of another
    round, no honest message in time is lost, and the replays are counted."""
    run = new_run_id("inbox-switch")
    signers, keyring = _keys()
    receiver, senders, rogue = sessions(), sessions(), sessions()
    loop = asyncio.get_running_loop()
    inbox = _inbox(run, keyring, loop, senders=(1, 2))
    timeout, rounds = 1.0, 12
    plan = _plan(run, timeout, senders=(1, 2))
    entered: list[threading.Event] = [threading.Event() for _ in range(rounds + 2)]
    entered_at = [0.0] * (rounds + 2)
    put: list[tuple[str, bytes]] = []
    stop = threading.Event()

    def honest() -> None:
        pub1 = senders.declare_publisher(state_key(run, 1, 0),
                                         congestion_control=zenoh.CongestionControl.BLOCK)
        pub2 = senders.declare_publisher(state_key(run, 2, 0),
                                         congestion_control=zenoh.CongestionControl.BLOCK)
        first = _envelope(signers, run, 1, 1)
        put.append((state_key(run, 1, 0), first))
        pub1.put(first)
        for r in range(1, rounds + 1):
            if not entered[r].wait(30):
                break
            ahead = _envelope(signers, run, 1, r + 1)
            pub1.put(ahead)  # at the switch into round r: round r + 1's
            put.append((state_key(run, 1, 0), ahead))
            mine = _envelope(signers, run, 2, r)
            if r % 3 == 0:  # at the deadline
                time.sleep(max(0.0, entered_at[r] + timeout - time.monotonic()))
            pub2.put(mine)
            put.append((state_key(run, 2, 0), mine))
        pub1.undeclare()
        pub2.undeclare()

    def replay() -> None:  # the envelopes of the rounds around the switch, again and again
        while not stop.is_set():
            for key, payload in put[-6:]:
                rogue.put(key, payload)
            time.sleep(0.002)

    got: dict[int, dict[int, tuple[float, ...]]] = {}
    with DirectSubscriber(receiver, state_inbox(run, 0), inbox.push,
                          max_sample=MAX_MESSAGE_BYTES):
        await asyncio.sleep(0.5)
        threads = [threading.Thread(target=honest, daemon=True),
                   threading.Thread(target=replay, daemon=True)]
        for thread in threads:
            thread.start()
        try:
            for r in range(1, rounds + 1):
                inbox.current = r
                entered_at[r] = time.monotonic()
                entered[r].set()
                got[r] = {j: tuple(v) for j, v in (await _collect(inbox, plan, r,
                                                                  _no_ask)).items()}
                inbox.forget_before(r)
        finally:
            stop.set()
            for thread in threads:
                thread.join(30)
    for r, values in got.items():
        assert all(v == (float(r), float(j)) for j, v in values.items()), (r, values)
        assert 1 in values, f"round {r}: sender 1's message, put a round ahead, was lost"
        if r % 3:
            assert 2 in values, f"round {r}: sender 2's message, put in time, was lost"
    assert sum(2 in got[r] for r in got if r % 3 == 0) < rounds // 3 + 1
    rejected = dict(inbox.rejected_items())
    assert set(rejected) <= {"duplicate", "round"}, rejected
    assert rejected.get("duplicate", 0) + rejected.get("round", 0) > rounds, rejected


@pytest.mark.asyncio
async def test_answers_racing_their_pushes_are_taken_once(sessions: Sessions) -> None:
    """In each round the push of sender 1 goes over Zenoh while four threads hand the very
    same envelope in as answers to a recovery ask, fifty times each. The value is taken once;
    an answer that crossed its push is not counted; the push, if an answer beat it, counts
    as the one duplicate of the round."""
    run = new_run_id("inbox-race")
    signers, keyring = _keys()
    receiver, sender = sessions(), sessions()
    loop = asyncio.get_running_loop()
    inbox = _inbox(run, keyring, loop, senders=(1,))
    plan = _plan(run, 10.0, senders=(1,))
    rounds = 15
    pushes = [0]

    def push(key: str, payload: bytes) -> None:  # on Zenoh's thread
        inbox.push(key, payload)
        pushes[0] += 1

    with DirectSubscriber(receiver, state_inbox(run, 0), push, max_sample=MAX_MESSAGE_BYTES):
        await asyncio.sleep(0.5)
        pub = sender.declare_publisher(state_key(run, 1, 0))
        for r in range(1, rounds + 1):
            inbox.current = r
            data = _envelope(signers, run, 1, r)
            go = threading.Barrier(5)

            def answer(data: bytes = data, r: int = r, go: threading.Barrier = go) -> None:
                go.wait()
                for _ in range(50):
                    inbox.take_reply(r, 1, state_key(run, 1, 0), data)

            threads = [threading.Thread(target=answer) for _ in range(4)]
            for thread in threads:
                thread.start()
            go.wait()
            pub.put(data)
            for thread in threads:
                thread.join(30)
            got = await _collect(inbox, plan, r, _no_ask)
            assert got == {1: (float(r), 1.0)}
            deadline = time.monotonic() + 10
            while pushes[0] < r and time.monotonic() < deadline:  # the push is in
                await asyncio.sleep(0.005)
            assert pushes[0] == r
            inbox.forget_before(r)
        pub.undeclare()
    rejected = dict(inbox.rejected_items())
    assert set(rejected) <= {"duplicate"}, rejected
    assert rejected.get("duplicate", 0) <= rounds, rejected  # at most the push, per round
