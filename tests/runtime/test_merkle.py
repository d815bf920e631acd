"""One signature per sender and round (protocol version 5, docs/protocol.md sections 4.1, 7.2,
9): the Merkle tree, its paths, and the attacks on them.

Every attack is made as strong as the attacker can make it: where the receiver holds the link
key, the forged envelope carries a valid tag, so only the path and the round signature stand in
the way (and the receiver's acceptor is driven into the signature check by a genuine first
message of the slot).
"""

from __future__ import annotations

import os

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cpih_net.errors import ProtocolError
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.evidence import Evidence
from cpih_net.wire.keys import state_key
from cpih_net.wire.links import LinkKeys
from cpih_net.wire.merkle import (
    HASH_BYTES,
    MAX_LEAVES,
    MAX_PATH,
    build,
    leaf_hash,
    pack_path,
    parse_path,
    path_depth,
    root_of,
    statement,
)
from cpih_net.wire.messages import (
    MAX_DIM,
    MAX_MESSAGE_BYTES,
    Envelope,
    Kind,
    StateMessage,
    decode,
    encode_signed,
    pack_envelope,
)
from cpih_net.wire.signing import KeyRing, Signer, seal_round, verify_envelope
from tests.runtime.counting import CountingRing

RUN = "merkle-run"
N = 6  # agents 0 .. 5; sender 1 sends to the 5 others
RECEIVERS = (0, 2, 3, 4, 5)


@pytest.fixture(scope="module")
def signers() -> dict[int, Signer]:
    rng = np.random.default_rng(5)
    return {i: Signer(i, rng.bytes(32)) for i in range(N)}


@pytest.fixture(scope="module")
def ring(signers: dict[int, Signer]) -> KeyRing:
    return KeyRing({i: s.public_bytes() for i, s in signers.items()})


def _links(signers: dict[int, Signer], ring: KeyRing, who: int) -> LinkKeys:
    return LinkKeys(RUN, signers[who], ring)


def _round(signers: dict[int, Signer], ring: KeyRing, *, sender: int = 1, round_: int = 3,
           shift: float = 0.0, receivers: tuple[int, ...] = RECEIVERS) -> dict[int, bytes]:
    """The genuine, tagged envelopes of one round of ``sender``."""
    return seal_round([StateMessage(RUN, round_, sender, k, (float(k) + shift, 1.0))
                       for k in receivers if k != sender], signers[sender],
                      _links(signers, ring, sender))


def _retagged(links: LinkKeys, signed: bytes, signature: bytes, path: bytes, sender: int = 1,
              receiver: int = 0) -> bytes:
    """An envelope with a valid tag of ``links`` (the receiver's own inbound link key)."""
    return pack_envelope(signed, signature, links.tag(sender, receiver, signed, signature, path),
                         path)


def _receiver_of_1(signers: dict[int, Signer], ring: KeyRing) -> tuple[Acceptor, CountingRing]:
    """Agent 0's acceptor of sender 1's messages, with its link keys and a counting key ring."""
    counting = CountingRing(signers)
    return Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), keyring=counting,
                    links=_links(signers, ring, 0)), counting


def _rejected_at_the_signature(signers: dict[int, Signer], ring: KeyRing, genuine: bytes,
                               forged: bytes) -> None:
    """``forged`` (tag-valid for 1 -> 0, after a genuine first message) is not verified, the
    acceptor makes no evidence of it, and no pair with the genuine message is evidence."""
    acc, counting = _receiver_of_1(signers, ring)
    key = state_key(RUN, 1, 0)
    assert acc.accept(key, genuine, 3) is not None
    assert acc.accept(key, forged, 3) is None
    if decode(forged).signed == decode(genuine).signed:  # the same message: nothing to prove
        assert dict(acc.rejected) == {"duplicate": 1}, acc.rejected
        assert not acc.evidence and counting.checks == 1  # the genuine one's, as proof
    else:
        assert dict(acc.rejected) == {"signature": 1}, acc.rejected
        assert not acc.evidence and counting.checks == 2  # the genuine once, the forgery once
    with pytest.raises(ProtocolError) as info:
        verify_envelope(ring, decode(forged))
    assert info.value.reason == "signature"
    with pytest.raises(ProtocolError):
        Evidence(RUN, 3, 1, 0, genuine, forged).check(ring)


# ----------------------------------------------------------------------------- the tree

@given(st.integers(1, 200), st.data())
def test_every_path_verifies_and_any_single_byte_change_breaks_it(n: int,
                                                                   data: st.DataObject) -> None:
    leaves_data = [bytes([i % 256, i // 256]) * 3 for i in range(n)]
    leaves = [leaf_hash(n, i, d) for i, d in enumerate(leaves_data)]
    root, paths = build(leaves)
    for i in range(n):  # every leaf's path leads to the root
        assert len(paths[i]) == path_depth(n, i) <= max(0, (n - 1).bit_length())
        got_n, got_i, siblings = parse_path(pack_path(n, i, paths[i]))
        assert (got_n, got_i) == (n, i)
        assert root_of(leaf_hash(n, i, leaves_data[i]), n, i, siblings) == root
    i = data.draw(st.integers(0, n - 1))
    blob = leaves_data[i] + pack_path(n, i, paths[i])  # the message, then its path
    pos = data.draw(st.integers(0, len(blob) - 1))
    delta = data.draw(st.integers(1, 255))
    bad = bytearray(blob)
    bad[pos] ^= delta
    bad_data, bad_path = bytes(bad[:len(leaves_data[i])]), bytes(bad[len(leaves_data[i]):])
    try:
        bn, bi, bs = parse_path(bad_path)
        reached = root_of(leaf_hash(bn, bi, bad_data), bn, bi, bs)
    except ProtocolError as exc:
        assert exc.reason == "path"
    else:
        # a changed count or index that still parses must make its statement differ
        assert (reached, bn) != (root, n)


def test_the_shape_for_small_counts() -> None:
    assert [path_depth(1, 0)] == [0]
    assert [path_depth(3, i) for i in range(3)] == [2, 2, 1]
    assert [path_depth(7, i) for i in range(7)] == [3, 3, 3, 3, 3, 3, 2]
    a, b, c = (leaf_hash(3, i, bytes([i])) for i in range(3))
    from cpih_net.wire.merkle import node_hash

    assert build([a, b, c])[0] == node_hash(node_hash(a, b), c)  # RFC 9162's shape
    assert build([a])[0] == a
    assert MAX_PATH == 16 and MAX_LEAVES == 65_534


def test_leaves_and_nodes_cannot_stand_for_each_other() -> None:
    from cpih_net.wire.merkle import node_hash

    a, b = leaf_hash(2, 0, b"x"), leaf_hash(2, 1, b"y")
    root = node_hash(a, b)
    # a node's children as a leaf's data: different prefix, different hash
    assert leaf_hash(1, 0, a + b) != root
    # the same message at another index or in a tree of another size is another leaf
    assert len({leaf_hash(2, 0, b"x"), leaf_hash(2, 1, b"x"), leaf_hash(3, 0, b"x")}) == 3


@pytest.mark.parametrize(("path", "why"), [
    (b"", "empty"),
    (b"\x00\x01\x00", "too short for a header"),
    (pack_path(0, 0, []), "no leaves"),
    (pack_path(5, 5, [bytes(32)]), "index = count"),
    (pack_path(5, 7, [bytes(32)]), "index beyond the count"),
    (pack_path(5, 0, [bytes(32)] * 2), "too few siblings"),
    (pack_path(5, 4, [bytes(32)] * 2), "too many siblings"),
    (pack_path(5, 0, [bytes(32)] * 3) + b"\x00", "a stray byte"),
    (pack_path(65_535, 0, [bytes(32)] * 16), "more leaves than receivers"),
    (pack_path(65_534, 0, [bytes(32)] * 17), "longer than 16 siblings"),
    (pack_path(2, 0, [bytes(32)]) + bytes(32 * 40), "overlong"),
])
def test_a_malformed_path_is_dropped_at_decoding(signers: dict[int, Signer], ring: KeyRing,
                                                 path: bytes, why: str) -> None:
    env = decode(_round(signers, ring)[0])
    links0 = _links(signers, ring, 0)
    bad = _retagged(links0, env.signed, env.signature, path)  # even with a valid tag
    with pytest.raises(ProtocolError) as info:
        decode(bad)
    assert info.value.reason == "path", why
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), keyring=CountingRing(signers),
                   links=links0)
    assert acc.accept(state_key(RUN, 1, 0), bad, 3) is None
    assert dict(acc.rejected) == {"path": 1}


def test_a_path_on_another_kind_or_a_signed_state_without_one_is_malformed(
        signers: dict[int, Signer], ring: KeyRing) -> None:
    env = decode(_round(signers, ring)[0])
    for parts in ([env.signed, env.signature],  # version 4's envelope
                  [env.signed, env.signature, env.tag],
                  [env.signed, b"", env.tag, env.path]):  # a path on an unsigned message
        with pytest.raises(ProtocolError) as info:
            decode(msgpack.packb(parts))
        assert info.value.reason == "path"


def test_the_largest_messages_fit(signers: dict[int, Signer], ring: KeyRing) -> None:
    """N = 100 (99 receivers: 7 siblings) and the worst case allowed (16 siblings) with the
    largest dimension stay under MAX_MESSAGE_BYTES."""
    msgs = [StateMessage(RUN, 1, 0, k, (1.5,) * 3) for k in range(1, 100)]
    hundred = seal_round(msgs, signers[0])
    # 64 + 32 + 3 leaves: depths 7, 7 and 4 or 3
    assert {len(decode(e).path) for e in hundred.values()} == {4 + d * HASH_BYTES
                                                              for d in (7, 4, 3)}
    biggest = encode_signed(StateMessage(RUN, 2**31 - 1, 65_534, 65_533, (1.0 / 3,) * MAX_DIM))
    worst = pack_envelope(biggest, bytes(64), bytes(16), pack_path(65_534, 0, [bytes(32)] * 16))
    assert len(worst) < MAX_MESSAGE_BYTES
    assert decode(worst).path  # and it parses


# ----------------------------------------------------------------------------- attacks

def test_genuine_rounds_verify_for_every_receiver(signers: dict[int, Signer],
                                                  ring: KeyRing) -> None:
    envs = {k: decode(e) for k, e in _round(signers, ring).items()}
    assert len({e.signature for e in envs.values()}) == 1  # one signature for the round
    for k, env in envs.items():
        verify_envelope(ring, env)
        assert _links(signers, ring, k).check(1, k, env.signed, env.signature, env.tag,
                                              env.path)


@pytest.mark.parametrize("source", ["round", "receiver", "sender"])
def test_a_path_and_signature_from_another_round_receiver_or_sender_are_rejected(
        signers: dict[int, Signer], ring: KeyRing, source: str) -> None:
    """Receiver 0 (which holds the link key 1 -> 0 and so can tag anything on it) takes a
    genuine signature and path of another round, of 1's message to another receiver, or of
    another sender's round, and puts them on a message to itself in 1's name for round 3."""
    genuine = _round(signers, ring)[0]
    donor = {
        "round": _round(signers, ring, round_=4)[0],
        "receiver": _round(signers, ring)[2],
        "sender": _round(signers, ring, sender=2)[0],
    }[source]
    d = decode(donor)
    fake = encode_signed(StateMessage(RUN, 3, 1, 0, (50.0, 50.0)))
    _rejected_at_the_signature(signers, ring, genuine,
                               _retagged(_links(signers, ring, 0), fake, d.signature, d.path))


def _parts(env: Envelope) -> tuple[int, int, list[bytes]]:
    return parse_path(env.path)


def test_a_forged_sibling_is_rejected(signers: dict[int, Signer], ring: KeyRing) -> None:
    genuine = _round(signers, ring)[0]
    env = decode(genuine)
    n, i, siblings = _parts(env)
    fake = encode_signed(StateMessage(RUN, 3, 1, 0, (50.0, 50.0)))
    for j in range(len(siblings)):
        forged_siblings = list(siblings)
        forged_siblings[j] = os.urandom(HASH_BYTES)
        _rejected_at_the_signature(signers, ring, genuine, _retagged(
            _links(signers, ring, 0), fake, env.signature, pack_path(n, i, forged_siblings)))
        # even over the genuine message: the changed sibling leads elsewhere
        _rejected_at_the_signature(signers, ring, genuine, _retagged(
            _links(signers, ring, 0), env.signed, env.signature,
            pack_path(n, i, forged_siblings)))


def test_an_index_that_points_elsewhere_is_rejected(signers: dict[int, Signer],
                                                    ring: KeyRing) -> None:
    """Receiver 0 has leaf 0 of 5; it relabels its genuine message and path as leaf 1, 2 or 3
    (same depth, so the path parses), or moves another receiver's path under its message."""
    round_ = _round(signers, ring)
    genuine = round_[0]
    env = decode(genuine)
    n, i, siblings = _parts(env)
    assert (n, i) == (5, 0)
    links0 = _links(signers, ring, 0)
    for other in (1, 2, 3):
        _rejected_at_the_signature(signers, ring, genuine, _retagged(
            links0, env.signed, env.signature, pack_path(n, other, siblings)))
    other_env = decode(round_[3])  # leaf 2's true path, on 0's message with 0's value changed
    fake = encode_signed(StateMessage(RUN, 3, 1, 0, (9.0, 9.0)))
    _rejected_at_the_signature(signers, ring, genuine, _retagged(
        links0, fake, env.signature, other_env.path))


def test_an_overlong_path_is_rejected_unverified(signers: dict[int, Signer],
                                                 ring: KeyRing) -> None:
    genuine = _round(signers, ring)[0]
    env = decode(genuine)
    n, i, siblings = _parts(env)
    counting = CountingRing(signers)
    links0 = _links(signers, ring, 0)
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), keyring=counting, links=links0)
    key = state_key(RUN, 1, 0)
    assert acc.accept(key, genuine, 3) is not None
    for extra in (1, 2, 20):
        long_path = pack_path(n, i, [*siblings, *(os.urandom(32) for _ in range(extra))])
        assert acc.accept(key, _retagged(links0, env.signed, env.signature, long_path), 3) is None
    assert dict(acc.rejected) == {"path": 3} and counting.checks == 0


def test_a_leaf_count_that_lies_is_rejected(signers: dict[int, Signer], ring: KeyRing) -> None:
    """Leaf 0 of 5 has the same three sides as leaf 0 of 6, 7 or 8: the path parses with the
    count changed, but the leaf and the statement name the count, so it leads nowhere signed."""
    genuine = _round(signers, ring)[0]
    env = decode(genuine)
    _, i, siblings = _parts(env)
    for lie in (6, 7, 8):
        assert path_depth(lie, i) == len(siblings)
        _rejected_at_the_signature(signers, ring, genuine, _retagged(
            _links(signers, ring, 0), env.signed, env.signature, pack_path(lie, i, siblings)))


def test_a_signature_over_a_root_of_other_leaves_is_rejected(signers: dict[int, Signer],
                                                             ring: KeyRing) -> None:
    """1's genuine signature of another tree of round 3 (other values, so other leaves) does
    not cover the root this message's path leads to."""
    genuine = _round(signers, ring)[0]
    env = decode(genuine)
    other = decode(_round(signers, ring, shift=0.5)[0])
    assert other.signature != env.signature
    _rejected_at_the_signature(signers, ring, genuine, _retagged(
        _links(signers, ring, 0), env.signed, other.signature, env.path))
    # and the statement itself is what is signed: the root alone, signed as a message, is not
    n, i, siblings = _parts(env)
    root = root_of(leaf_hash(n, i, env.signed), n, i, siblings)
    assert statement(RUN, 3, 1, n, root) != root
    _rejected_at_the_signature(signers, ring, genuine, _retagged(
        _links(signers, ring, 0), env.signed, signers[1].sign(root), env.path))


@pytest.mark.parametrize("how", ["two-trees", "one-tree-two-leaves"])
def test_a_byzantine_sender_equivocating_across_trees_is_caught(
        signers: dict[int, Signer], ring: KeyRing, how: str) -> None:
    """Sender 1 signs two different trees for round 3 (two statements), or one tree with two
    leaves for receiver 0 (one statement): receiver 0 sees two tag-valid, validly signed,
    different messages, and its evidence passes the orchestrator's check."""
    links1 = _links(signers, ring, 1)
    if how == "two-trees":
        a = _round(signers, ring)[0]
        b = _round(signers, ring, shift=-3.0)[0]
    else:
        signed = [encode_signed(StateMessage(RUN, 3, 1, 0, (v, 1.0))) for v in (1.0, -1.0)]
        leaves = [leaf_hash(2, i, s) for i, s in enumerate(signed)]
        root, paths = build(leaves)
        signature = signers[1].sign(statement(RUN, 3, 1, 2, root))
        a, b = (_retagged(links1, s, signature, pack_path(2, i, paths[i]))
                for i, s in enumerate(signed))
    acc, counting = _receiver_of_1(signers, ring)
    key = state_key(RUN, 1, 0)
    assert acc.accept(key, a, 3) is not None
    assert acc.accept(key, b, 3) is None
    assert dict(acc.rejected) == {"equivocation": 1} and counting.checks == 2
    [ev] = acc.evidence
    assert Evidence.from_bytes(ev.to_bytes(), ring).culprit == 1  # the orchestrator's check
    if how == "one-tree-two-leaves":
        assert decode(a).signature == decode(b).signature  # one statement, still evidence


def test_a_receiver_cannot_frame_an_honest_sender_with_its_other_paths(
        signers: dict[int, Signer], ring: KeyRing) -> None:
    """Receiver 0 holds every envelope of honest sender 1's round 3 (to 0, 2, 3, 4, 5: they
    were published) and the link key 1 -> 0. Whatever it builds from them (another receiver's
    message as is, relabelled for 0, or 0's message with another's path), its acceptor finds
    no evidence and no pair passes the orchestrator's check."""
    round_ = {k: decode(e) for k, e in _round(signers, ring).items()}
    mine = _round(signers, ring)[0]
    links0 = _links(signers, ring, 0)
    candidates = []
    for k, env in round_.items():
        if k == 0:
            continue
        candidates.append(pack_envelope(env.signed, env.signature, env.tag, env.path))
        inner = msgpack.unpackb(env.signed)
        inner[5] = 0  # relabelled for receiver 0, keeping k's value, signature and path
        relabelled = msgpack.packb(inner, use_bin_type=True)
        candidates.append(_retagged(links0, relabelled, env.signature, env.path))
        candidates.append(_retagged(links0, round_[0].signed, env.signature, env.path))
    counting = CountingRing(signers)
    acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), keyring=counting, links=links0)
    key = state_key(RUN, 1, 0)
    assert acc.accept(key, mine, 3) is not None
    for fake in candidates:
        acc.accept(key, fake, 3)
    assert not acc.evidence
    assert acc.rejected["equivocation"] == 0
    for x in [mine, *candidates]:
        for y in candidates:
            if x != y:
                with pytest.raises(ProtocolError):
                    Evidence(RUN, 3, 1, 0, x, y).check(ring)


def test_nobody_without_the_link_key_can_change_a_path(signers: dict[int, Signer],
                                                        ring: KeyRing) -> None:
    """The tag covers the path: a router or another agent that alters a genuine envelope's
    path (keeping its tag) is stopped at the tag, before any hash of the tree or signature."""
    genuine = decode(_round(signers, ring)[0])
    n, i, siblings = _parts(genuine)
    acc, counting = _receiver_of_1(signers, ring)
    altered = [pack_path(n, i, [siblings[0][::-1], *siblings[1:]]),
               pack_path(n + 1, i, siblings), pack_path(n, i + 1, siblings)]
    for path in altered:
        payload = pack_envelope(genuine.signed, genuine.signature, genuine.tag, path)
        assert acc.accept(state_key(RUN, 1, 0), payload, 3) is None
    assert dict(acc.rejected) == {"tag": 3} and counting.checks == 0


def test_the_round_statement_is_the_documented_bytes() -> None:
    """docs/protocol.md section 7.2, step 6, spelled out by hand."""
    root = bytes(range(32))
    want = (b"cpih-net/v5/round\x00" + bytes([10]) + b"merkle-run" + (3).to_bytes(4, "big")
            + (1).to_bytes(2, "big") + (5).to_bytes(2, "big") + root)
    assert statement(RUN, 3, 1, 5, root) == want
    import hashlib

    assert leaf_hash(5, 2, b"m") == hashlib.blake2b(
        b"\x00cpih-net/v5/leaf" + b"\x00\x05\x00\x02m", digest_size=32).digest()


@given(st.binary(max_size=600), st.integers(0, 65_535), st.integers(0, 65_535))
def test_the_decoders_shape_check_agrees_with_parse_path(tail: bytes, n: int, i: int) -> None:
    for path in (tail, pack_path(n, i, []) + tail,
                 pack_path(n, i, [bytes(32)] * (path_depth(n, i) if i < n else 0))):
        from cpih_net.wire.merkle import check_path

        try:
            parse_path(path)
        except ProtocolError:
            with pytest.raises(ProtocolError):
                check_path(path)
        else:
            check_path(path)
