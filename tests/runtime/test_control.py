"""The signed control plane and the flood defences (docs/protocol.md, sections 5 and 6).

The acceptors are attacked directly: every forged, replayed, stale or junk message must be
rejected for the documented reason, and the expensive part (a signature check) must be spent
only on messages that passed every cheap check, at most ``budget`` times per sender and round.
Then the control plane over a real router: a forged opening changes nothing, a lost one is
found in the orchestrator's cache.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable

import msgpack
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.errors import ProtocolError
from cpih_net.net.control import ControlPlane, latest_open
from cpih_net.wire.accept import Acceptor, ControlAcceptor
from cpih_net.wire.keys import control_key, state_key
from cpih_net.wire.merkle import pack_path
from cpih_net.wire.messages import (
    ORCHESTRATOR,
    ControlMessage,
    Kind,
    StateMessage,
    decode,
    encode_signed,
)
from cpih_net.wire.signing import KeyRing, Signer, seal
from tests.runtime.counting import CountingRing

RUN = "ctl-run"


@pytest.fixture(scope="module")
def signers() -> dict[int, Signer]:
    return {i: Signer.generate(i) for i in (0, 1, 2, ORCHESTRATOR)}


def forged_state(round_: int, sender: int = 1, receiver: int = 0) -> bytes:
    inner = encode_signed(StateMessage(RUN, round_, sender, receiver, (1.0, 2.0)))
    return msgpack.packb([inner, os.urandom(64), b"", pack_path(1, 0, [])])  # a round of one


def test_junk_costs_no_signature_check(signers: dict[int, Signer]) -> None:
    ring = CountingRing(signers)
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1, 2}), keyring=ring)
    junk = [
        (state_key(RUN, 1, 0), b"\x00" * 70_000, "too-large"),
        (state_key(RUN, 1, 0), os.urandom(40), "msgpack"),
        (state_key(RUN, 0, 0), forged_state(3, 0), "sender"),  # not an in-neighbour
        (state_key("other", 1, 0), forged_state(3), "run-id"),
        (state_key(RUN, 1, 0), forged_state(10**6), "round"),  # far ahead
        (state_key(RUN, 1, 0), forged_state(2), "round"),  # a replay
        (state_key(RUN, 2, 0), forged_state(3), "sender"),  # 1's message on 2's key
    ]
    for key, payload, reason in junk:
        with pytest.raises(ProtocolError) as info:
            acc.check(key, payload, 3)
        assert info.value.reason == reason
    assert ring.checks == 0


def test_budget_bounds_signature_checks_per_sender_and_round(signers: dict[int, Signer]
                                                             ) -> None:
    ring = CountingRing(signers)
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1, 2}), keyring=ring, budget=8,
                   budget_window=3600.0)
    for _ in range(1000):
        acc.accept(state_key(RUN, 1, 0), forged_state(3), 3)
    assert ring.checks == 8
    assert dict(acc.rejected) == {"signature": 8, "budget": 992}
    # another sender, and the next round, have their own budget
    good = seal(StateMessage(RUN, 3, 2, 0, (0.0, 0.0)), signers[2])
    assert acc.accept(state_key(RUN, 2, 0), good, 3) is not None
    acc.forget_before(4)
    good = seal(StateMessage(RUN, 4, 1, 0, (0.0, 0.0)), signers[1])
    assert acc.accept(state_key(RUN, 1, 0), good, 4) is not None


def test_a_spent_budget_comes_back_so_the_honest_message_gets_through(
        signers: dict[int, Signer]) -> None:
    """A forger without access control spends sender 1's budget; after the window the
    genuine message is checked and accepted, and the forger's cost per window stays 8."""
    ring = CountingRing(signers)
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), keyring=ring, budget=8,
                   budget_window=0.05)
    for _ in range(100):
        acc.accept(state_key(RUN, 1, 0), forged_state(3), 3)
    assert ring.checks <= 16  # 8, or 16 if the window turned on a slow machine
    genuine = seal(StateMessage(RUN, 3, 1, 0, (0.5, 0.5)), signers[1])
    time.sleep(0.06)
    assert acc.accept(state_key(RUN, 1, 0), genuine, 3) is not None


def test_an_accepted_message_is_never_checked_again(signers: dict[int, Signer]) -> None:
    ring = CountingRing(signers)
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), keyring=ring)
    first = seal(StateMessage(RUN, 3, 1, 0, (0.0, 0.0)), signers[1])
    assert acc.accept(state_key(RUN, 1, 0), first, 3) is not None
    for _ in range(100):  # replays of the very bytes: dropped without a check
        assert acc.accept(state_key(RUN, 1, 0), first, 3) is None
    # equivocation: two signed values from 1; evidence once, then cheap duplicates
    for k in range(50):
        other = seal(StateMessage(RUN, 3, 1, 0, (float(k + 1), 0.0)), signers[1])
        assert acc.accept(state_key(RUN, 1, 0), other, 3) is None
    assert ring.checks == 2 and len(acc.evidence) == 1
    assert dict(acc.rejected) == {"duplicate": 149, "equivocation": 1}


def control(signers: dict[int, Signer], round_: int, op: str = "open", sender: int = -1
            ) -> bytes:
    return seal(ControlMessage(RUN, round_, sender, ORCHESTRATOR, op=op), signers[sender])


def test_control_acceptor_acts_only_on_the_orchestrators_signature(
        signers: dict[int, Signer]) -> None:
    ring = CountingRing(signers)
    acc = ControlAcceptor(RUN, rounds=10, keyring=ring)
    key = control_key(RUN, ORCHESTRATOR)
    inner = encode_signed(ControlMessage(RUN, 5, -1, -1, op="open"))
    forged = [
        (msgpack.packb([inner, signers[1].sign(inner)]), "signature"),  # a stolen agent key
        (msgpack.packb([inner, b""]), "signature"),  # unsigned
        (control(signers, 2**31 - 1), "round"),  # a huge round, even genuinely signed
        (control(signers, 0), "round"),
        (control(signers, 3, "join", 1), "sender"),  # an agent's join on the orchestrator's key
        (b"\x00" * 600, "too-large"),
    ]
    for payload, reason in forged:
        assert acc.accept(key, payload) is None
        assert acc.rejected[reason] >= 1
    assert acc.opened == 0 and not acc.aborted
    assert acc.accept(control_key(RUN, 1), control(signers, 3, "join", 1)) is None  # not here
    assert acc.accept(key, control(signers, 4)) is not None and acc.opened == 4
    assert acc.accept(key, control(signers, 3)) is None  # stale: no check needed
    checks = ring.checks
    assert acc.accept(key, control(signers, 2)) is None and ring.checks == checks
    assert acc.accept(key, control(signers, 5, "abort")) is not None and acc.aborted


def test_orchestrator_takes_joins_only_from_each_agent_itself(signers: dict[int, Signer]
                                                              ) -> None:
    acc = ControlAcceptor(RUN, rounds=10, agents=frozenset({0, 1, 2}), orchestrator=False,
                          keyring=KeyRing({i: s.key.public_key() for i, s in signers.items()}))
    inner = encode_signed(ControlMessage(RUN, 1, 2, -1, op="join"))
    assert acc.accept(control_key(RUN, 2), msgpack.packb([inner, signers[1].sign(inner)])) is None
    assert acc.accept(control_key(RUN, 1), control(signers, 1, "join", 2)) is None  # other key
    assert acc.accept(control_key(RUN, ORCHESTRATOR), control(signers, 1)) is None
    assert acc.joined == {}
    join = control(signers, 1, "join", 2)
    assert acc.accept(control_key(RUN, 2), join) is not None and acc.joined == {2: 1}
    assert acc.accept(control_key(RUN, 2), join) is None  # repeated: ignored, not counted
    assert sum(acc.rejected.values()) == 3


def test_control_budget(signers: dict[int, Signer]) -> None:
    ring = CountingRing(signers)
    acc = ControlAcceptor(RUN, rounds=10, keyring=ring, budget=16)
    for k in range(500):
        inner = encode_signed(ControlMessage(RUN, 1 + k % 10, -1, -1, op="open"))
        acc.accept(control_key(RUN, ORCHESTRATOR), msgpack.packb([inner, os.urandom(64)]),
                   epoch=1)
    assert ring.checks == 16 and acc.rejected["budget"] == 484
    # the budget is spent for this round: the genuine opening comes through the cache (below)
    assert acc.accept(control_key(RUN, ORCHESTRATOR), control(signers, 2), epoch=1) is None
    assert acc.accept(control_key(RUN, ORCHESTRATOR), control(signers, 2), epoch=2) is not None


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_control_acceptor_never_raises(data: bytes) -> None:
    acc = ControlAcceptor(RUN, rounds=10, policy="none")
    assert acc.accept(control_key(RUN, ORCHESTRATOR), data) is None or acc.opened > 0


def test_control_messages_round_trip_and_refuse_wrong_senders() -> None:
    m = ControlMessage(RUN, 7, 3, -1, op="leave")
    assert decode(seal(m, None)).message == m
    with pytest.raises(ProtocolError, match="sender"):
        ControlMessage(RUN, 7, 3, -1, op="open")
    with pytest.raises(ProtocolError, match="sender"):
        ControlMessage(RUN, 7, -1, -1, op="join")
    with pytest.raises(ProtocolError, match="body"):
        ControlMessage(RUN, 7, -1, -1, op="skip")


# --------------------------------------------------------------------------- over Zenoh
@pytest.mark.asyncio
async def test_forged_openings_change_nothing_and_a_lost_one_is_found_in_the_cache(
        signers: dict[int, Signer], sessions: Callable[[], zenoh.Session]) -> None:
    ring = KeyRing({i: s.key.public_key() for i, s in signers.items()})
    loop = asyncio.get_running_loop()
    rogue = sessions()
    with (ControlPlane(sessions(), RUN, ORCHESTRATOR, loop, rounds=10,
                       agents=frozenset({0, 1}), signer=signers[ORCHESTRATOR],
                       keyring=ring) as orch,
          ControlPlane(sessions(), RUN, 0, loop, rounds=10, agents=frozenset({0, 1}),
                       signer=signers[0], keyring=ring) as agent):
        await asyncio.sleep(0.5)  # let the subscriptions reach the router
        for r in (2, 1000, 2**31 - 1):
            rogue.put(control_key(RUN, ORCHESTRATOR), forged_open(r, signers[1]))
        rogue.liveliness().declare_token(f"cpih/{RUN}/control/abort")
        agent.join(1)
        missing = await orch.wait_joined(frozenset({0}), 20)
        assert not missing
        assert not await agent.wait_open(1, 0.8)  # forged openings do not count
        assert agent.opened == 0 and not agent.aborted
        orch.open(1)
        assert await agent.wait_open(1, 20) and agent.opened == 1
        deadline = loop.time() + 20
        while orch.foreign.get("abort", 0) < 1 and loop.time() < deadline:
            await asyncio.sleep(0.05)
        assert orch.foreign["open"] == 3 and orch.foreign["abort"] >= 1
        # an opening nobody pushed (as if lost): the agent finds it in the cache
        orch._served["open"] = seal(ControlMessage(RUN, 5, -1, -1, op="open"),
                                    signers[ORCHESTRATOR])
        assert await agent.wait_open(5, 20, poll=0.2) and agent.opened == 5
        got = await loop.run_in_executor(None, lambda: latest_open(
            rogue, RUN, rounds=10, keyring=ring, policy="ed25519"))
        assert got == 5


def forged_open(round_: int, signer: Signer) -> bytes:
    inner = encode_signed(ControlMessage(RUN, round_, -1, -1, op="open"))
    return msgpack.packb([inner, signer.sign(inner)])
