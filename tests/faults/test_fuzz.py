"""Bad input: the decoder and the acceptor never crash, never change state, count every reject.

Hypothesis drives random bytes, truncations and mutations of valid messages (wrong types,
NaN and infinity, wrong dimensions, oversized arrays, huge rounds, foreign run ids, tampered
signatures) through :func:`cpih_net.wire.messages.decode` and a signed
:class:`cpih_net.wire.accept.Acceptor` feeding a real :class:`agents.behaviour.NormalBehaviour`.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.behaviour import NormalBehaviour, RunSetup
from cpih_net.errors import ProtocolError
from cpih_net.sim.scenario import scenario_from_dict
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.keys import state_key
from cpih_net.wire.messages import (
    PROTOCOL_VERSION,
    REASONS,
    Kind,
    ReportMessage,
    StateMessage,
    decode,
    encode_signed,
)
from cpih_net.wire.signing import KeyRing, Signer, seal
from tests.runtime.test_links import _env, _sign1

RUN = "fuzz-run"
SIGNERS = {i: Signer.generate(i) for i in range(4)}
RING = KeyRing({i: s.key.public_key() for i, s in SIGNERS.items()})
FUZZ = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])

# everything msgpack can encode, nested a little
atoms = st.one_of(st.none(), st.booleans(), st.integers(min_value=-2**63, max_value=2**64 - 1),
                  st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
                  st.binary(max_size=40))
values = st.recursive(atoms, lambda inner: st.one_of(
    st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=20)


def _valid(round_: int = 3, sender: int = 1, value: tuple[float, ...] = (0.5, -1.0)) -> bytes:
    return seal(StateMessage(RUN, round_, sender, 0, value), SIGNERS[sender])


def _decode_safely(data: bytes) -> str | None:
    try:
        decode(data)
    except ProtocolError as exc:
        assert exc.reason in REASONS, exc.reason
        return exc.reason
    return None


@FUZZ
@given(st.binary(max_size=2000))
def test_random_bytes_never_crash_the_decoder(data: bytes) -> None:
    _decode_safely(data)


@FUZZ
@given(st.integers(min_value=0, max_value=200))
def test_every_truncation_is_rejected_as_msgpack(cut: int) -> None:
    data = _valid()
    cut = cut % len(data)
    assert _decode_safely(data[:cut]) in ("msgpack", "envelope")


@FUZZ
@given(st.integers(0, 6), values)
def test_any_header_field_of_any_type_is_rejected_or_valid(field: int, junk: Any) -> None:
    inner = [PROTOCOL_VERSION, 1, RUN, 3, 1, 0, [0.5, -1.0]]
    inner[field] = junk
    data = msgpack.packb([msgpack.packb(inner, use_bin_type=True), b""], use_bin_type=True)
    reason = _decode_safely(data)
    if reason is None:  # only a value of the right type and range may pass
        env = decode(data)
        assert env.message.run_id == (junk if field == 2 else RUN)


@FUZZ
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=1500))
def test_bodies_with_bad_numbers_or_sizes_are_rejected(body: list[float]) -> None:
    inner = [PROTOCOL_VERSION, 1, RUN, 3, 1, 0, body]
    data = msgpack.packb([msgpack.packb(inner, use_bin_type=True), b""], use_bin_type=True)
    reason = _decode_safely(data)
    finite = all(math.isfinite(x) for x in body)
    if len(data) > 65_536:
        assert reason == "too-large"
    elif not body or len(body) > 1024:
        assert reason == "dimension"
    elif not finite:
        assert reason == "non-finite"
    else:
        assert reason is None


@FUZZ
@given(st.integers(min_value=-2**63, max_value=2**64 - 1))
def test_huge_or_negative_rounds_are_rejected(round_: int) -> None:
    inner = [PROTOCOL_VERSION, 1, RUN, round_, 1, 0, [0.5, -1.0]]
    data = msgpack.packb([msgpack.packb(inner, use_bin_type=True), b""], use_bin_type=True)
    reason = _decode_safely(data)
    assert (reason is None) == (0 <= round_ <= 2**31 - 1)


def _impostor() -> bytes:
    """A message claiming to come from 2, signed with 1's key."""
    inner = encode_signed(StateMessage(RUN, 3, 2, 0, (0.5, -1.0)))
    return _env(inner, _sign1(SIGNERS[1], inner))


def _mutations() -> st.SearchStrategy[tuple[str, bytes, str]]:
    """(description, payload, key) of messages a signed receiver 0 in round 3 must reject."""
    good = _valid()
    env = msgpack.unpackb(good)

    def flip(k: int) -> tuple[str, bytes, str]:
        raw = bytearray(good)
        raw[k % len(raw)] ^= 0x5A
        return ("flip", bytes(raw), state_key(RUN, 1, 0))

    return st.one_of(
        st.integers(0, len(good) - 1).map(flip),
        st.just(("forged sender", _valid(sender=2), state_key(RUN, 1, 0))),
        st.just(("impostor", _impostor(), state_key(RUN, 2, 0))),
        st.integers(0, 2).map(lambda r: ("replay", _valid(round_=r), state_key(RUN, 1, 0))),
        st.integers(5, 2**31 - 1).map(lambda r: ("future", _valid(round_=r),
                                                 state_key(RUN, 1, 0))),
        st.just(("other run", seal(StateMessage("other", 3, 1, 0, (0.5, -1.0)), SIGNERS[1]),
                 state_key(RUN, 1, 0))),
        st.just(("unsigned", msgpack.packb([env[0], b""]), state_key(RUN, 1, 0))),
        st.binary(min_size=64, max_size=64).map(
            lambda sig: ("bad signature", msgpack.packb([env[0], sig]), state_key(RUN, 1, 0))),
        st.just(("wrong dimension", _valid(value=(1.0, 2.0, 3.0)), state_key(RUN, 1, 0))),
        st.just(("report on a state key", seal(ReportMessage(RUN, 3, 1, -1, state=(0.0, 0.0)),
                                               SIGNERS[1]), state_key(RUN, 1, 0))),
        st.binary(max_size=300).map(lambda b: ("noise", b, state_key(RUN, 1, 0))),
    )


def _fresh() -> tuple[Acceptor, NormalBehaviour]:
    acceptor = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1, 2, 3}), keyring=RING)
    setup = RunSetup(scenario_from_dict({"agents": 4, "rounds": 5}))
    return acceptor, NormalBehaviour(setup, 0)


@FUZZ
@given(st.lists(_mutations(), min_size=1, max_size=8))
def test_rejected_messages_never_change_state_and_are_all_counted(
        batch: list[tuple[str, bytes, str]]) -> None:
    acceptor, agent = _fresh()
    before = agent.state.copy()
    accepted = {}
    rejected = 0
    for _what, payload, key in batch:
        msg = acceptor.accept(key, payload, 3)
        if msg is None:
            rejected += 1
        else:
            accepted[msg.sender] = msg
    # a mutation that happens to be a valid message from sender 1 is the original one
    assert all(m == decode(_valid()).message for m in accepted.values())
    assert sum(acceptor.rejected.values()) == rejected
    assert set(acceptor.rejected) <= set(REASONS)
    assert np.array_equal(agent.state, before)  # nothing reaches the agent but accepted values


def test_each_attack_is_rejected_for_its_reason() -> None:
    acceptor, _ = _fresh()
    good = _valid()
    env = msgpack.unpackb(good)
    cases = {
        "sender": (_valid(sender=2), state_key(RUN, 1, 0)),
        "round": (_valid(round_=2), state_key(RUN, 1, 0)),
        "run-id": (seal(StateMessage("other", 3, 1, 0, (0.5, -1.0)), SIGNERS[1]),
                   state_key(RUN, 1, 0)),
        "signature": (msgpack.packb([env[0], bytes(64), b"", env[3]]), state_key(RUN, 1, 0)),
        "path": (msgpack.packb([env[0], env[1]]), state_key(RUN, 1, 0)),  # version 4's form
        "dimension": (_valid(value=(1.0,)), state_key(RUN, 1, 0)),
    }
    for reason, (payload, key) in cases.items():
        assert acceptor.accept(key, payload, 3) is None
        assert acceptor.rejected[reason] == 1, (reason, acceptor.rejected)
    # signed by 1 but claiming to be 2, on 2's key: the signature does not verify
    assert acceptor.accept(state_key(RUN, 2, 0), _impostor(), 3) is None
    assert acceptor.rejected["signature"] == 2
    assert acceptor.accept(state_key(RUN, 1, 0), good, 3) is not None
    assert acceptor.accept(state_key(RUN, 1, 0), bytes(good), 3) is None
    assert acceptor.rejected["duplicate"] == 1
    assert sum(acceptor.rejected.values()) == 8
    assert Counter(acceptor.rejected) == Counter({"sender": 1, "round": 1, "run-id": 1,
                                                  "signature": 2, "dimension": 1,
                                                  "path": 1, "duplicate": 1})
    assert encode_signed(decode(good).message) == env[0]
