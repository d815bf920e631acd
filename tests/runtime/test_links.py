"""Per-link tags on STATE messages (protocol version 4, docs/protocol.md sections 4.1, 6, 7.1,
9 and 11; :mod:`cpih_net.wire.links`).

The key derivation is checked against a second implementation (libsodium against the formulas
with ``cryptography``), and the receiver is attacked directly: forgers without the link key, a
Byzantine sender holding it (junk signatures, equivocation), a receiver trying to frame its
sender, tags moved to other receivers, rounds and runs. Each attack counts the signature checks
(the expensive step) it causes.
"""

from __future__ import annotations

import hashlib
import os

import msgpack
import numpy as np
import pytest
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey
from hypothesis import given
from hypothesis import strategies as st

from cpih_net.errors import ProtocolError
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.evidence import Evidence
from cpih_net.wire.keys import state_key
from cpih_net.wire.links import (
    LinkKeys,
    link_key,
    x25519_public,
    x25519_secret,
    x25519_shared,
)
from cpih_net.wire.merkle import leaf_hash, pack_path, statement
from cpih_net.wire.messages import Kind, StateMessage, decode, encode_signed, pack_envelope
from cpih_net.wire.signing import KeyRing, Signer, _sodium, seal
from tests.runtime.counting import CountingRing

RUN = "link-run"
KEY = state_key(RUN, 1, 0)


@pytest.fixture(scope="module")
def signers() -> dict[int, Signer]:
    rng = np.random.default_rng(13)
    return {i: Signer(i, rng.bytes(32)) for i in (0, 1, 2, -1)}


def _links(signers: dict[int, Signer], who: int, run: str = RUN) -> LinkKeys:
    return LinkKeys(run, signers[who], KeyRing({i: s.public_bytes() for i, s in signers.items()}))


def _state(signers: dict[int, Signer], value: tuple[float, float], *, round_: int = 3,
           sender: int = 1, receiver: int = 0, run: str = RUN) -> bytes:
    """A genuine STATE envelope: signed by ``sender``, tagged for ``receiver``."""
    return seal(StateMessage(run, round_, sender, receiver, value), signers[sender],
                _links(signers, sender, run))


def _acceptor(signers: dict[int, Signer], ring: KeyRing, **kw: object) -> Acceptor:
    return Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1, 2}), keyring=ring,
                    links=_links(signers, 0), **kw)  # type: ignore[arg-type]


#: the path of a round of one message (a tree of one leaf: no siblings)
PATH1 = pack_path(1, 0, [])


def _sign1(signer: Signer, signed: bytes) -> bytes:
    """A valid round signature for ``signed`` as the only message of its round."""
    _, _, run, rnd, sender, _, _ = msgpack.unpackb(signed)
    return signer.sign(statement(run, rnd, sender, 1, leaf_hash(1, 0, signed)))


def _env(signed: bytes, signature: bytes, tag: bytes = b"") -> bytes:
    """A STATE envelope of a round of one."""
    return pack_envelope(signed, signature, tag, PATH1)


def _tagged(links: LinkKeys, signed: bytes, signature: bytes, sender: int = 1,
            receiver: int = 0) -> bytes:
    return _env(signed, signature, links.tag(sender, receiver, signed, signature, PATH1))


# ----------------------------------------------------------------------------- key derivation

@given(st.binary(min_size=32, max_size=32))
def test_x25519_from_ed25519_agrees_with_libsodium_and_cryptography(seed: bytes) -> None:
    signer = Signer(0, seed)
    pure_secret = x25519_secret(signer, sodium=False)
    pure_public = x25519_public(signer.public_bytes(), sodium=False)
    # the converted Ed25519 public key is the public key of the derived X25519 private key
    derived = X25519PrivateKey.from_private_bytes(hashlib.sha512(seed).digest()[:32])
    assert derived.public_key().public_bytes_raw() == pure_public
    if _sodium() is not None:
        assert x25519_secret(signer) == pure_secret
        assert x25519_public(signer.public_bytes()) == pure_public


def test_link_keys_agree_between_the_two_ends_and_differ_per_direction_and_run(
        signers: dict[int, Signer]) -> None:
    one, zero = _links(signers, 1), _links(signers, 0)
    assert one.key(1, 0) == zero.key(1, 0) is not None
    assert one.key(0, 1) == zero.key(0, 1) != zero.key(1, 0)
    assert _links(signers, 1, "other-run").key(1, 0) != zero.key(1, 0)
    assert zero.key(2, 1) is None  # not a link of agent 0's
    eager = LinkKeys(RUN, signers[0], KeyRing({i: s.public_bytes() for i, s in signers.items()}),
                     peers=[0, 1, 2, -1])  # derived at once (0 itself: no link)
    assert len(eager._keys) == 6 and eager.key(1, 0) == zero.key(1, 0)
    assert eager.key(0, -1) == _links(signers, -1).key(0, -1)
    # the pure route (formulas + cryptography) gives the same link key as libsodium's
    pure = x25519_shared(x25519_secret(signers[1], sodium=False),
                         x25519_public(signers[0].public_bytes(), sodium=False),  # type: ignore[arg-type]
                         sodium=False)
    assert pure is not None and link_key(pure, RUN, 1, 0) == zero.key(1, 0)


def test_a_small_order_or_invalid_public_key_gives_no_link_key(signers: dict[int, Signer]
                                                               ) -> None:
    identity = (1).to_bytes(32, "little")  # y = 1: the neutral point, u undefined
    assert x25519_public(identity, sodium=False) is None
    ring = KeyRing({0: signers[0].public_bytes(), 1: identity})
    links = LinkKeys(RUN, signers[0], ring)
    assert links.key(1, 0) is None
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), keyring=ring, links=links)
    with pytest.raises(ProtocolError) as info:
        acc.check(KEY, _state(signers, (0.0, 0.0)), 3)
    assert info.value.reason == "tag"


# ----------------------------------------------------------------------------- the attacks

def test_honest_messages_cost_no_signature_check(signers: dict[int, Signer]) -> None:
    ring = CountingRing(signers)
    acc = _acceptor(signers, ring)
    for r in range(3, 13):
        acc.forget_before(r)
        for j in (1, 2):
            good = _state(signers, (float(r), float(j)), round_=r, sender=j)
            assert acc.accept(state_key(RUN, j, 0), good, r) is not None
            assert acc.accept(state_key(RUN, j, 0), good, r) is None  # a replay: duplicate
    assert ring.checks == 0 and dict(acc.rejected) == {"duplicate": 20}


def test_forgeries_without_the_link_key_are_dropped_by_tag_unchecked(
        signers: dict[int, Signer]) -> None:
    """A rogue client (no key at all), agent 2 (its own keys, not the link 1 -> 0), and
    version-3-style messages: every one fails the tag and none costs a signature check."""
    ring = CountingRing(signers)
    acc = _acceptor(signers, ring)
    signed = encode_signed(StateMessage(RUN, 3, 1, 0, (9.0, 9.0)))
    genuine = _state(signers, (0.5, 0.5))
    env = decode(genuine)
    two = _links(signers, 2)
    forged = [
        _env(signed, os.urandom(64), os.urandom(16)),  # rogue: random everything
        _env(signed, _sign1(signers[1], signed)),  # validly signed, untagged (v3)
        _env(signed, env.signature, env.tag),  # the genuine tag on another body
        _env(env.signed, env.signature, bytes(16)),
        _env(env.signed, os.urandom(64), env.tag),  # the tag covers the signature
        # agent 2 tags with the only key it has towards 0 (2 -> 0), or guesses 1 -> 2
        _env(signed, _sign1(signers[1], signed), two.tag(2, 0, signed, bytes(64), PATH1)),
        _env(signed, _sign1(signers[1], signed), two.tag(2, 1, signed, bytes(64), PATH1)),
    ]
    for k in range(200):
        payload = forged[k % len(forged)]
        assert acc.accept(KEY, payload, 3) is None
    assert dict(acc.rejected) == {"tag": 200}
    assert ring.checks == 0 and not acc.evidence
    # and it spent nobody's budget: the genuine message is taken at once
    assert acc.accept(KEY, genuine, 3) is not None
    assert ring.checks == 0


def test_a_tag_moved_to_another_receiver_round_or_run_is_rejected(
        signers: dict[int, Signer]) -> None:
    ring = CountingRing(signers)
    links0 = _links(signers, 0)
    to_zero = decode(_state(signers, (1.0, 1.0), round_=3))
    other = {  # validly signed by 1, carrying the round-3 tag of the link 1 -> 0
        "round": StateMessage(RUN, 4, 1, 0, (1.0, 1.0)),
        "run": StateMessage("other-run", 3, 1, 0, (1.0, 1.0)),
        "receiver": StateMessage(RUN, 3, 1, 2, (1.0, 1.0)),
    }
    for what, msg in other.items():
        signed = encode_signed(msg)
        moved = _env(signed, _sign1(signers[1], signed), to_zero.tag)
        if what == "receiver":  # checked by receiver 2, with its own link keys
            acc = Acceptor(RUN, 2, Kind.STATE, 2, frozenset({1}), keyring=ring,
                           links=_links(signers, 2))
        else:
            acc = Acceptor(msg.run_id, 0, Kind.STATE, 2, frozenset({1}), keyring=ring,
                           links=LinkKeys(msg.run_id, signers[0], ring))
        with pytest.raises(ProtocolError) as info:
            acc.check(state_key(msg.run_id, 1, msg.receiver), moved, msg.round)
        assert info.value.reason == "tag", what
    assert links0.check(1, 0, to_zero.signed, to_zero.signature, to_zero.tag, to_zero.path)
    assert ring.checks == 0


def test_a_byzantine_sender_with_junk_signatures_costs_a_bounded_number_of_checks(
        signers: dict[int, Signer]) -> None:
    """Sender 1 holds its link key: 1000 tag-valid variants with junk signatures for one
    slot. The first is taken (its value is 1's to choose), the rest cost at most the budget
    of failed checks, make no evidence and crash nothing."""
    ring = CountingRing(signers)
    acc = _acceptor(signers, ring, budget=8, budget_window=3600.0)
    links1 = _links(signers, 1)
    for k in range(1000):
        signed = encode_signed(StateMessage(RUN, 3, 1, 0, (float(k), 0.0)))
        msg = acc.accept(KEY, _tagged(links1, signed, os.urandom(64)), 3)
        assert (msg is not None) == (k == 0)
    assert ring.checks == 8  # the first's signature once, then 7 variants: the budget
    assert dict(acc.rejected) == {"signature": 7, "budget": 992}
    assert not acc.evidence
    # the other sender and the next round are untouched
    assert acc.accept(state_key(RUN, 2, 0), _state(signers, (0.0, 0.0), sender=2), 3)
    acc.forget_before(4)
    assert acc.accept(KEY, _state(signers, (0.0, 0.0), round_=4), 4) is not None
    assert ring.checks == 8


def test_with_a_short_window_the_checks_stay_within_the_budget_rate(
        signers: dict[int, Signer]) -> None:
    clock = [0.0]
    ring = CountingRing(signers)
    acc = _acceptor(signers, ring, budget=8, budget_window=0.1, clock=lambda: clock[0])
    links1 = _links(signers, 1)
    for k in range(2000):  # 2 s of virtual time, one message per ms
        clock[0] = k / 1000
        signed = encode_signed(StateMessage(RUN, 3, 1, 0, (float(k), 1.0)))
        acc.accept(KEY, _tagged(links1, signed, os.urandom(64)), 3)
    assert ring.checks <= 8 * 21  # at most 8 per 0.1 s window
    assert not acc.evidence


def test_equivocation_with_two_valid_signatures_is_evidence_the_orchestrator_accepts(
        signers: dict[int, Signer]) -> None:
    """Whatever came first (here a tag-valid message with a junk signature, then a validly
    signed duplicate of its body), two distinct validly signed messages of one slot are
    evidence, checked from scratch with the public keys alone."""
    ring = CountingRing(signers)
    acc = _acceptor(signers, ring)
    links1 = _links(signers, 1)
    junk_signed = encode_signed(StateMessage(RUN, 3, 1, 0, (7.0, 7.0)))
    assert acc.accept(KEY, _tagged(links1, junk_signed, bytes(64)), 3) is not None
    a = _state(signers, (7.0, 7.0))  # same body, valid signature: proof, not evidence
    assert acc.accept(KEY, a, 3) is None and not acc.evidence
    assert acc.accept(KEY, a, 3) is None  # exact replay: duplicate, unchecked
    b = _state(signers, (-7.0, 7.0))
    assert acc.accept(KEY, b, 3) is None
    [ev] = acc.evidence
    assert (ev.culprit, ev.round, ev.receiver) == (1, 3, 0)
    assert {ev.first, ev.second} == {a, b}
    plain = KeyRing({i: s.public_bytes() for i, s in signers.items()})
    assert Evidence.from_bytes(ev.to_bytes(), plain).culprit == 1  # the orchestrator's check
    checks = ring.checks
    for k in range(50):  # the slot is closed: cheap duplicates from now on
        assert acc.accept(KEY, _state(signers, (float(k), 0.0)), 3) is None
    assert ring.checks == checks <= 3
    assert dict(acc.rejected) == {"duplicate": 52, "equivocation": 1}


def test_valid_first_then_valid_second_is_evidence_with_two_checks(
        signers: dict[int, Signer]) -> None:
    ring = CountingRing(signers)
    acc = _acceptor(signers, ring)
    assert acc.accept(KEY, _state(signers, (1.0, 1.0)), 3) is not None
    assert ring.checks == 0
    assert acc.accept(KEY, _state(signers, (2.0, 1.0)), 3) is None
    assert ring.checks == 2 and len(acc.evidence) == 1
    assert dict(acc.rejected) == {"equivocation": 1}


def test_a_receiver_cannot_frame_an_honest_sender(signers: dict[int, Signer]) -> None:
    """Receiver 0 holds the link key 1 -> 0: it makes tag-valid messages in 1's name with the
    honest signature copied onto another body, with its own signature, with a junk one. Its
    own acceptor finds no evidence, and no pair it can build passes the orchestrator's check."""
    ring = CountingRing(signers)
    acc = _acceptor(signers, ring)
    links0 = _links(signers, 0)
    honest = _state(signers, (1.0, 2.0))
    honest_env = decode(honest)
    assert acc.accept(KEY, honest, 3) is not None
    fake_signed = encode_signed(StateMessage(RUN, 3, 1, 0, (5.0, 5.0)))
    fakes = [
        _tagged(links0, fake_signed, honest_env.signature),  # the copied signature
        _tagged(links0, fake_signed, _sign1(signers[0], fake_signed)),  # its own signature
        _tagged(links0, fake_signed, bytes(64)),
    ]
    plain = KeyRing({i: s.public_bytes() for i, s in signers.items()})
    for fake in fakes:
        assert acc.accept(KEY, fake, 3) is None
        with pytest.raises(ProtocolError, match="signature"):
            Evidence(RUN, 3, 1, 0, honest, fake).check(plain)
    assert not acc.evidence and dict(acc.rejected) == {"signature": 3}
    assert ring.checks == 4  # the honest message's signature once, then each fake's


def test_unsigned_runs_take_no_tags(signers: dict[int, Signer]) -> None:
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), policy="none")
    signed = encode_signed(StateMessage(RUN, 3, 1, 0, (1.0, 1.0)))
    with pytest.raises(ProtocolError) as info:
        acc.check(KEY, msgpack.packb([signed, b"", os.urandom(16)]), 3)
    assert info.value.reason == "tag"
    assert acc.accept(KEY, seal(StateMessage(RUN, 3, 1, 0, (1.0, 1.0)), None), 3) is not None


def test_a_reader_without_link_keys_verifies_the_signature_and_ignores_the_tag(
        signers: dict[int, Signer]) -> None:
    ring = CountingRing(signers)
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), keyring=ring)
    assert acc.accept(KEY, _state(signers, (1.0, 1.0)), 3) is not None
    signed = encode_signed(StateMessage(RUN, 4, 1, 0, (1.0, 1.0)))
    assert acc.accept(KEY, _env(signed, bytes(64), os.urandom(16)), 4) is None
    assert ring.checks == 2 and dict(acc.rejected) == {"signature": 1}


@pytest.mark.parametrize("length", [0, 1, 15, 17, 64])
def test_a_tag_of_the_wrong_length_is_malformed(signers: dict[int, Signer], length: int
                                                ) -> None:
    env = decode(_state(signers, (1.0, 1.0)))
    with pytest.raises(ProtocolError) as info:
        # (an empty tag is malformed in [signed, signature, tag]; [.., b"", path] is the
        # untagged STATE of a sender without link keys, rejected by the acceptor: "tag")
        decode(msgpack.packb([env.signed, env.signature, bytes(length)]
                             + ([env.path] if length else [])))
    assert info.value.reason == "tag"


def test_reports_are_tagged_for_the_orchestrator_and_still_signed_for_readers(
        signers: dict[int, Signer]) -> None:
    """The orchestrator checks the tag of the link i -> -1; a reader without that key (a
    Byzantine agent following the true states) verifies the signature; a report without a
    tag, or tagged for another link, is dropped by the orchestrator unchecked."""
    from cpih_net.wire.keys import report_key
    from cpih_net.wire.messages import ORCHESTRATOR, ReportMessage

    ring = CountingRing(signers)
    orchestrator = Acceptor(RUN, ORCHESTRATOR, Kind.REPORT, 2, frozenset({1, 2}), keyring=ring,
                            window=5, links=_links(signers, ORCHESTRATOR))
    spy = Acceptor(RUN, ORCHESTRATOR, Kind.REPORT, 2, frozenset({1, 2}), keyring=ring,
                   window=5)
    report = ReportMessage(RUN, 3, 1, ORCHESTRATOR, state=(1.0, 2.0), heard=(2,))
    tagged = seal(report, signers[1], _links(signers, 1))
    assert orchestrator.accept(report_key(RUN, 1), tagged, 3) == report
    assert ring.checks == 0
    assert spy.accept(report_key(RUN, 1), tagged, 3) == report
    assert ring.checks == 1
    other = ReportMessage(RUN, 4, 1, ORCHESTRATOR, state=(1.0, 2.0))
    signed = encode_signed(other)
    signature = signers[1].sign(signed)
    for payload in (seal(other, signers[1]),  # untagged
                    pack_envelope(signed, signature, _links(signers, 1).tag(1, 0, signed,
                                                                            signature))):
        assert orchestrator.accept(report_key(RUN, 1), payload, 3) is None
    assert dict(orchestrator.rejected) == {"tag": 2} and ring.checks == 1
