"""Wire format: round trips, every rejection reason, the acceptor's context checks, fuzzing."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.errors import CpihError, ProtocolError
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.keys import (
    barrier_key,
    new_run_id,
    parse_round_key,
    parse_sender_key,
    report_key,
    state_key,
)
from cpih_net.wire.merkle import leaf_hash, pack_path, statement
from cpih_net.wire.messages import (
    MAX_DIM,
    MAX_MESSAGE_BYTES,
    ORCHESTRATOR,
    PROTOCOL_VERSION,
    REASONS,
    Kind,
    ReportMessage,
    StateMessage,
    decode,
    encode_signed,
    pack_envelope,
)
from cpih_net.wire.signing import KeyRing, Signer, generate_keys, seal

RUN = "test-run"


def raw(inner: object, sig: bytes = b"") -> bytes:
    """An envelope around an arbitrary inner value (bypassing the typed constructors)."""
    return msgpack.packb([msgpack.packb(inner, use_bin_type=True), sig], use_bin_type=True)


def state_inner(**change: object) -> list[object]:
    fields = {"version": PROTOCOL_VERSION, "kind": 1, "run": RUN, "round": 3, "sender": 1,
              "receiver": 2, "body": [0.5, -1.5]}
    fields.update(change)
    return list(fields.values())


def reason_of(data: bytes) -> str:
    with pytest.raises(ProtocolError) as info:
        decode(data)
    assert info.value.reason in REASONS
    return info.value.reason


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("signed", [False, True])
def test_state_round_trip(signed: bool) -> None:
    msg = StateMessage(RUN, 7, sender=4, receiver=0, value=(1.0, 2.5, -3.25))
    signer = Signer.generate(4) if signed else None
    env = decode(seal(msg, signer))
    assert env.message == msg
    assert env.message.kind == Kind.STATE
    assert len(env.signature) == (64 if signed else 0)
    assert env.signed == encode_signed(msg)


def test_report_round_trip() -> None:
    msg = ReportMessage(RUN, 2, sender=3, receiver=ORCHESTRATOR, state=(0.1, 0.2),
                        heard=(5, 1, 2), rejected=(("signature", 2), ("duplicate", 1)),
                        empty=True)
    back = decode(seal(msg, None)).message
    assert back == msg
    assert isinstance(back, ReportMessage)
    assert back.heard == (1, 2, 5) and back.empty
    assert dict(back.rejected) == {"signature": 2, "duplicate": 1}


def test_floats_round_trip_bit_exactly() -> None:
    value = (math.pi, 1e-300, -0.0, 5e-324, 1.7976931348623157e308)
    back = decode(seal(StateMessage(RUN, 0, 0, 1, value), None)).message
    assert isinstance(back, StateMessage)
    assert [x.hex() for x in back.value] == [x.hex() for x in value]


def test_protocol_error_is_a_value_error_and_pickles() -> None:
    import pickle

    err = ProtocolError("round", "round 5 while in round 9")
    assert isinstance(err, CpihError) and isinstance(err, ValueError)
    back = pickle.loads(pickle.dumps(err))
    assert (back.reason, back.detail) == ("round", "round 5 while in round 9")


# --------------------------------------------------------------------------- rejections
@pytest.mark.parametrize(("data", "reason"), [
    (b"", "msgpack"),
    (b"\xc1", "msgpack"),                                    # never-used msgpack byte
    (msgpack.packb([b"a", b""]) + b"\x00", "msgpack"),     # trailing bytes
    (msgpack.packb({"a": 1}), "envelope"),
    (msgpack.packb([b"x"], use_bin_type=True), "envelope"),
    (msgpack.packb(["text", b""], use_bin_type=True), "envelope"),
    (msgpack.packb([b"\x90", b"short"], use_bin_type=True), "signature"),
    (msgpack.packb([b"\xc1", b""], use_bin_type=True), "msgpack"),
    (raw([1, 2, 3]), "header"),
    (raw(state_inner(version=1)), "version"),
    (raw(state_inner(version=4)), "version"),  # the previous protocol (per-message signatures)
    (raw(state_inner(version=6)), "version"),
    (raw(state_inner(version=1.0)), "header"),
    (raw(state_inner(kind=9)), "kind"),
    (raw(state_inner(kind=True)), "header"),
    (raw(state_inner(run="a/b")), "run-id"),
    (raw(state_inner(run="")), "run-id"),
    (raw(state_inner(run=b"bytes")), "header"),
    (raw(state_inner(round=-1)), "round"),
    (raw(state_inner(round=2**40)), "round"),
    (raw(state_inner(round=3.0)), "round"),
    (raw(state_inner(sender=-1)), "sender"),
    (raw(state_inner(sender=70000)), "sender"),
    (raw(state_inner(receiver=-1)), "receiver"),
    (raw(state_inner(body={"x": 1})), "body"),
    (raw(state_inner(body=[1, 2])), "body"),                 # integers are not coordinates
    (raw(state_inner(body=[0.5, True])), "body"),
    (raw(state_inner(body=[])), "dimension"),
    (raw(state_inner(body=[0.0] * (MAX_DIM + 1))), "dimension"),
    (raw(state_inner(body=[0.0, math.nan])), "non-finite"),
    (raw(state_inner(body=[math.inf, 0.0])), "non-finite"),
    (raw(state_inner(body=[-math.inf])), "non-finite"),
    (raw(state_inner(kind=2, receiver=0,
                     body={"state": [1.0], "heard": [], "rejected": {}, "empty": False})),
     "receiver"),
    (raw(state_inner(kind=2, receiver=-1, body={"state": [1.0]})), "body"),
    (raw(state_inner(kind=2, receiver=-1,
                     body={"state": [1.0], "heard": [-3], "rejected": {}, "empty": False})),
     "body"),
    (raw(state_inner(kind=2, receiver=-1,
                     body={"state": [1.0], "heard": [], "rejected": {"bogus": 1},
                           "empty": False})), "body"),
    (raw(state_inner(kind=2, receiver=-1,
                     body={"state": [1.0], "heard": [], "rejected": {}, "empty": 0})), "body"),
    (msgpack.packb(msgpack.ExtType(5, b"xx")), "msgpack"),
    (b"\x00" * (MAX_MESSAGE_BYTES + 1), "too-large"),
])
def test_rejections_name_their_reason(data: bytes, reason: str) -> None:
    assert reason_of(data) == reason


def test_invalid_messages_cannot_be_built() -> None:
    with pytest.raises(ProtocolError, match="non-finite"):
        StateMessage(RUN, 0, 0, 1, (math.nan,))
    with pytest.raises(ProtocolError, match="round"):
        StateMessage(RUN, -1, 0, 1, (0.0,))
    with pytest.raises(ProtocolError, match="receiver"):
        ReportMessage(RUN, 0, 0, 3, state=(0.0,))
    with pytest.raises(ProtocolError, match="run-id"):
        StateMessage("has space", 0, 0, 1, (0.0,))


def test_every_reason_is_documented() -> None:
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    missing = [r for r in REASONS if f"`{r}`" not in doc]
    assert not missing, f"reasons not described in docs/protocol.md: {missing}"


# --------------------------------------------------------------------------- fuzzing
@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_decoder_never_crashes_on_random_bytes(data: bytes) -> None:
    try:
        decode(data)
    except ProtocolError as exc:
        assert exc.reason in REASONS


msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**64) + 1, 2**64 - 1) | st.floats()
    | st.text(max_size=8) | st.binary(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner,
                                                                 max_size=3),
    max_leaves=12)


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 6), msgpack_values)
def test_decoder_rejects_any_single_field_corruption(position: int, junk: object) -> None:
    inner = state_inner()
    inner[position] = junk
    try:
        data = raw(inner)
    except (OverflowError, ValueError, TypeError):
        return  # not encodable: cannot arrive on the wire
    try:
        env = decode(data)
    except ProtocolError as exc:
        assert exc.reason in REASONS
        return
    # accepted: then it must be a valid message equal to what was sent
    msg = env.message
    assert isinstance(msg, StateMessage)
    assert [PROTOCOL_VERSION, 1, msg.run_id, msg.round, msg.sender, msg.receiver,
            list(msg.value)] == inner


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=200), st.integers(0, 10_000))
def test_truncated_or_flipped_messages_are_rejected_or_identical(noise: bytes, where: int) -> None:
    good = seal(StateMessage(RUN, 3, 1, 2, (0.5, -1.5)), None)
    cut = good[: where % len(good)]
    with pytest.raises(ProtocolError):
        decode(cut)
    flipped = bytearray(good)
    flipped[where % len(good)] ^= noise[0] or 1
    try:
        env = decode(bytes(flipped))
    except ProtocolError as exc:
        assert exc.reason in REASONS
    else:
        assert isinstance(env.message, StateMessage)


# --------------------------------------------------------------------------- keys
def test_key_expressions() -> None:
    assert state_key(RUN, 3, 0) == "cpih/test-run/state/3/0"
    assert report_key(RUN, 3) == "cpih/test-run/report/3"
    assert parse_sender_key(state_key(RUN, 3, 0), RUN, "state") == 3
    assert parse_round_key(barrier_key(RUN, 12, ORCHESTRATOR), RUN) == (12, ORCHESTRATOR)
    assert new_run_id("x") != new_run_id("x")


@pytest.mark.parametrize(("key", "reason"), [
    ("cpih/other/state/3/0", "run-id"),
    ("cpih/test-run/state/03/0", "sender"),
    ("cpih/test-run/state/x/0", "sender"),
    ("cpih/test-run/report/3/0", "sender"),
    ("foo/test-run/state/3/0", "sender"),
    ("cpih/test-run/state/orchestrator/0", "sender"),
])
def test_bad_keys(key: str, reason: str) -> None:
    with pytest.raises(ProtocolError) as info:
        parse_sender_key(key, RUN, "state")
    assert info.value.reason == reason


# --------------------------------------------------------------------------- acceptor
@pytest.fixture(scope="module")
def signers(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[int, Signer], KeyRing]:
    root = tmp_path_factory.mktemp("keys")
    ring = generate_keys(root, [0, 1, 2, ORCHESTRATOR])
    assert (root / "0.key").stat().st_mode & 0o777 == 0o600
    loaded = KeyRing.load(root)
    assert len(loaded) == len(ring) == 4
    return {i: Signer.load(root, i) for i in (0, 1, 2)}, loaded


def acceptor(ring: KeyRing, **kw: object) -> Acceptor:
    args: dict[str, object] = {"run_id": RUN, "receiver": 0, "kind": Kind.STATE, "dim": 2,
                               "senders": {1, 2}, "keyring": ring}
    args.update(kw)
    return Acceptor(**args)  # type: ignore[arg-type]


def msg(rnd: int = 3, sender: int = 1, receiver: int = 0, value: tuple[float, ...] = (1.0, 2.0),
        run: str = RUN) -> StateMessage:
    return StateMessage(run, rnd, sender, receiver, value)


def test_acceptor_accepts_a_good_signed_message(signers: tuple[dict[int, Signer], KeyRing]
                                                ) -> None:
    keys, ring = signers
    acc = acceptor(ring)
    got = acc.accept(state_key(RUN, 1, 0), seal(msg(), keys[1]), 3)
    assert got == msg()
    assert not acc.rejected


@pytest.mark.parametrize(("case", "reason"), [
    ("forged-sender-key", "sender"),       # 2 publishes a message claiming to be 1 on 1's key
    ("forged-signature", "signature"),     # claims 1, signed by 2
    ("wrong-key-expr", "sender"),
    ("not-a-neighbour", "sender"),
    ("other-receiver", "receiver"),
    ("replayed-round", "round"),
    ("far-future", "round"),
    ("dimension", "dimension"),
    ("unsigned", "signature"),
    ("tampered", "signature"),
    ("wrong-kind", "kind"),
])
def test_acceptor_rejects(case: str, reason: str,
                          signers: tuple[dict[int, Signer], KeyRing]) -> None:
    keys, ring = signers
    acc = acceptor(ring)
    key, data = state_key(RUN, 1, 0), seal(msg(), keys[1])
    if case == "forged-sender-key":
        key = state_key(RUN, 2, 0)
    elif case == "forged-signature":
        signed = encode_signed(msg())  # 1's round statement (a round of one), signed by 2
        forged = keys[2].sign(statement(RUN, 3, 1, 1, leaf_hash(1, 0, signed)))
        data = pack_envelope(signed, forged, b"", pack_path(1, 0, []))
    elif case == "wrong-key-expr":
        key = "cpih/test-run/report/1"
    elif case == "not-a-neighbour":
        acc = acceptor(ring, senders={2})
    elif case == "other-receiver":
        data = seal(msg(receiver=2), keys[1])
    elif case == "replayed-round":
        data = seal(msg(rnd=2), keys[1])
    elif case == "far-future":
        data = seal(msg(rnd=5), keys[1])
    elif case == "dimension":
        data = seal(msg(value=(1.0, 2.0, 3.0)), keys[1])
    elif case == "unsigned":
        data = seal(msg(), None)
    elif case == "tampered":
        env = decode(data)  # the genuine round signature and path, on another body
        data = pack_envelope(encode_signed(msg(value=(9.0, 2.0))), env.signature, b"",
                             env.path)
    elif case == "wrong-kind":
        data = seal(ReportMessage(RUN, 3, 1, ORCHESTRATOR, state=(1.0, 2.0)), keys[1])
    assert acc.accept(key, data, 3) is None
    assert acc.rejected == {reason: 1}


def test_other_run_is_rejected(signers: tuple[dict[int, Signer], KeyRing]) -> None:
    keys, ring = signers
    acc = acceptor(ring)
    # on another run's key: rejected from the key; on this run's key: from the header
    assert acc.accept(state_key("run-b", 1, 0), seal(msg(run="run-b"), keys[1]), 3) is None
    assert acc.accept(state_key(RUN, 1, 0), seal(msg(run="run-b"), keys[1]), 3) is None
    assert acc.rejected == {"run-id": 2}


def test_duplicates_and_equivocation_to_one_receiver(signers: tuple[dict[int, Signer], KeyRing]
                                                     ) -> None:
    keys, ring = signers
    acc = acceptor(ring)
    key = state_key(RUN, 1, 0)
    assert acc.accept(key, seal(msg(), keys[1]), 3) is not None
    assert acc.accept(key, seal(msg(), keys[1]), 3) is None
    assert acc.accept(key, seal(msg(value=(7.0, 7.0)), keys[1]), 3) is None
    # a different signed value is equivocation (issue 5): counted apart and kept as evidence
    assert acc.rejected == {"duplicate": 1, "equivocation": 1}
    assert [(e.culprit, e.round, e.receiver) for e in acc.evidence] == [(1, 3, 0)]
    acc.forget_before(4)
    assert acc.accept(key, seal(msg(rnd=4), keys[1]), 4) is not None


def test_unsigned_policy(signers: tuple[dict[int, Signer], KeyRing]) -> None:
    keys, _ = signers
    acc = Acceptor(RUN, 0, Kind.STATE, 2, {1}, policy="none")
    assert acc.accept(state_key(RUN, 1, 0), seal(msg(), None), 3) == msg()
    assert acc.accept(state_key(RUN, 1, 0), seal(msg(rnd=4), keys[1]), 3) is None
    assert acc.rejected == {"signature": 1}
    with pytest.raises(ValueError, match="key ring"):
        Acceptor(RUN, 0, Kind.STATE, 2, {1}, policy="ed25519")


def test_signer_refuses_to_sign_for_someone_else() -> None:
    with pytest.raises(ValueError, match="cannot sign"):
        seal(msg(sender=1), Signer.generate(2))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_acceptor_never_raises_and_counts_everything(data: bytes) -> None:
    acc = Acceptor(RUN, 0, Kind.STATE, 2, {1}, policy="none")
    assert acc.accept(state_key(RUN, 1, 0), data, 0) is None or not acc.rejected
    assert sum(acc.rejected.values()) <= 1
    assert set(acc.rejected) <= set(REASONS)


def test_libsodium_and_openssl_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """Both Ed25519 back ends (section 4.1) give the same signatures and accept each other's."""
    from cpih_net.wire import signing

    if signing._sodium() is None:
        pytest.skip("libsodium is not installed: only the OpenSSL back end is in use")
    signer = Signer.generate(1)
    ring = KeyRing({1: signer.key.public_key()})
    data = b"\x93\x01\x02\xa2r1"
    fast = signer.sign(data)
    assert fast == signer.key.sign(signing.SIGNATURE_CONTEXT + data)  # OpenSSL's, directly
    ring.verify(1, data, fast)
    for bad_sig, bad_data in ((bytes(64), data), (fast[:-1] + bytes([fast[-1] ^ 1]), data),
                              (fast, data + b"x")):
        with pytest.raises(ProtocolError) as err:
            ring.verify(1, bad_data, bad_sig)
        assert err.value.reason == "signature"
    monkeypatch.setattr(signing, "_sodium", lambda: None)  # the OpenSSL path
    ring.verify(1, data, fast)
    assert signer.sign(data) == fast
    with pytest.raises(ProtocolError):
        ring.verify(1, data + b"x", fast)


# --------------------------------------------------------------------------- fast paths
# decode builds messages without running the constructors' checks a second time, remembers
# valid run ids, and an acceptor remembers the keys it parsed: each is checked here against
# the slow route it replaces, and against someone trying to use the shortcut

run_ids = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)
finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(run_ids, st.integers(0, 2**31 - 1), st.integers(0, 65_534), st.integers(0, 65_534),
       st.lists(finite, min_size=1, max_size=8))
def test_decoded_state_equals_the_constructed_one(run: str, rnd: int, sender: int,
                                                  receiver: int, value: list[float]) -> None:
    data = raw([PROTOCOL_VERSION, 1, run, rnd, sender, receiver, value])
    got = decode(data).message
    built = StateMessage(run, rnd, sender, receiver, tuple(value))
    assert got == built and hash(got) == hash(built)
    assert type(got) is StateMessage and got.kind is Kind.STATE
    assert [x.hex() for x in got.value] == [x.hex() for x in built.value]


@settings(max_examples=200, deadline=None)
@given(run_ids, st.integers(0, 2**31 - 1), st.integers(0, 65_534),
       st.lists(finite, min_size=1, max_size=4),
       st.lists(st.integers(0, 65_534), max_size=30),
       st.dictionaries(st.sampled_from(sorted(REASONS)), st.integers(0, 2**63 - 1)),
       st.booleans())
def test_decoded_report_equals_the_constructed_one(run: str, rnd: int, sender: int,
                                                   state: list[float], heard: list[int],
                                                   rejected: dict[str, int],
                                                   empty: bool) -> None:
    # the wire may carry ``heard`` unsorted: the decoded message is normalised as built ones
    body = {"state": state, "heard": heard, "rejected": rejected, "empty": empty}
    got = decode(raw([PROTOCOL_VERSION, 2, run, rnd, sender, -1, body])).message
    built = ReportMessage(run, rnd, sender, ORCHESTRATOR, state=tuple(state),
                          heard=tuple(heard), rejected=tuple(rejected.items()), empty=empty)
    assert got == built and hash(got) == hash(built)
    assert type(got) is ReportMessage and got.kind is Kind.REPORT
    assert got.heard == tuple(sorted(heard))


@pytest.mark.parametrize("heard", [[1, True], [1, 2.0], [65_535], [-1], [1, "2"]])
def test_report_ids_of_the_wrong_type_or_range_are_rejected(heard: list[object]) -> None:
    body = {"state": [1.0], "heard": heard, "rejected": {}, "empty": False}
    assert reason_of(raw([PROTOCOL_VERSION, 2, RUN, 1, 0, -1, body])) == "body"


def test_a_flood_of_run_ids_never_makes_an_invalid_one_valid() -> None:
    from cpih_net.wire import messages

    for k in range(3 * messages._VALID_RUN_IDS_MAX):  # more valid ids than are remembered
        assert decode(raw(state_inner(run=f"r{k}"))).message.run_id == f"r{k}"
        assert len(messages._VALID_RUN_IDS) <= messages._VALID_RUN_IDS_MAX
    for bad in ["a/b", "", "x" * 65, "r1 ", "r1\n"]:
        assert reason_of(raw(state_inner(run=bad))) == "run-id"
    assert decode(raw(state_inner(run="r1"))).message.run_id == "r1"


def test_a_remembered_key_still_names_its_sender(signers: tuple[dict[int, Signer], KeyRing]
                                                 ) -> None:
    keys, ring = signers
    acc = acceptor(ring)
    assert acc.accept(state_key(RUN, 1, 0), seal(msg(rnd=3), keys[1]), 3) is not None
    # 2 signs a message as itself and puts it on 1's key, which the acceptor knows: refused
    assert acc.accept(state_key(RUN, 1, 0), seal(msg(rnd=3, sender=2), keys[2]), 3) is None
    # a sender that may not send is refused however often it tries: never remembered
    for _ in range(3):
        assert acc.accept(state_key(RUN, 0, 0), seal(msg(sender=0), keys[0]), 3) is None
    assert acc.rejected == {"sender": 4}
    assert acc.accept(state_key(RUN, 2, 0), seal(msg(rnd=3, sender=2), keys[2]), 3) is not None


def test_the_remembered_keys_are_bounded(signers: tuple[dict[int, Signer], KeyRing]) -> None:
    from cpih_net.wire.accept import MAX_KEYS

    keys, ring = signers
    acc = acceptor(ring)
    data = seal(msg(rnd=3), keys[1])
    for k in range(MAX_KEYS + 10):  # keys that parse (sender 1, any last chunk) but differ
        acc.accept(f"cpih/{RUN}/state/1/x{k}", data, 3)
        assert len(acc._keys) <= MAX_KEYS
    assert acc.rejected == {"duplicate": MAX_KEYS + 9}
