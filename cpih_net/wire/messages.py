"""Wire messages: frozen types, msgpack encoding, strict structural validation.

Every message travels as a msgpack array of two to four elements, the *envelope*::

    [signed: bin, signature: bin]                       REPORT, CONTROL, unsigned STATE
    [signed: bin, signature: bin, tag: bin]             REPORT of a signed run (tagged)
    [signed: bin, signature: bin, tag: bin, path: bin]  STATE of a signed run (version 5)

``signed`` is itself the msgpack encoding of the seven-element array::

    [version: int, kind: int, run_id: str, round: int, sender: int, receiver: int, body]

and ``signature`` is either empty (runs with signing policy ``"none"``) or the 64-byte Ed25519
signature of ``SIGNATURE_CONTEXT + signed`` (see :mod:`cpih_net.wire.signing`). Signing the
exact bytes received, rather than a re-encoding, keeps verification independent of how a
particular msgpack library chooses between equivalent encodings. A signed STATE message is
not signed on its own (protocol version 5): ``signature`` is the sender's one signature of the
round, over the root of a Merkle tree of its STATE messages of that round, and ``path`` leads
from this message to that root (:mod:`cpih_net.wire.merkle`). ``tag`` is the 16-byte per-link
authenticator of :mod:`cpih_net.wire.links` (keyed BLAKE2b of ``signature + path + signed``
under the key only the sender and the receiver can derive): the receiver checks it instead of
the signature, which stays there as the sender's proof for equivocation evidence.

:func:`decode` checks everything that can be checked without knowing the run: sizes, msgpack
well-formedness, the version, field types, finite coordinates and limits. Checks that need the
run's context (run id, expected receiver, dimension, round window, signature, duplicates) live
in :class:`cpih_net.wire.accept.Acceptor`. Both raise :class:`~cpih_net.errors.ProtocolError`
with one of the reasons in :data:`REASONS`.

``docs/protocol.md`` is the normative description; this module is its reference implementation.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Final, TypeAlias, TypeVar

import msgpack

from cpih_net.errors import ProtocolError
from cpih_net.wire.merkle import MAX_LEAVES, check_path

__all__ = [
    "CONTROL_OPS",
    "MAX_AGENTS",
    "MAX_CONTROL_BYTES",
    "MAX_DIM",
    "MAX_MESSAGE_BYTES",
    "MAX_ROUND",
    "ORCHESTRATOR",
    "PROTOCOL_VERSION",
    "REASONS",
    "RUN_ID_PATTERN",
    "TAG_BYTES",
    "ControlMessage",
    "Envelope",
    "Kind",
    "Message",
    "ReportMessage",
    "StateMessage",
    "check_run_id",
    "decode",
    "encode_signed",
    "pack_envelope",
]

#: The protocol version this implementation speaks; a message with any other version is rejected.
PROTOCOL_VERSION: Final = 5  # docs/protocol.md: 4 = per-link tags, 5 = one signature a round
#: Largest envelope accepted, in bytes (checked before any parsing).
MAX_MESSAGE_BYTES: Final = 65_536
#: Largest CONTROL envelope accepted (they are about 120 bytes when signed).
MAX_CONTROL_BYTES: Final = 512
#: What a CONTROL message says: ``join`` (an agent: my subscriptions are in place), ``open``
#: (the orchestrator: round ``round`` is open), ``abort`` (the orchestrator: stop) and
#: ``leave`` (an agent: I finished and am closing my session).
CONTROL_OPS: Final = ("join", "open", "abort", "leave")
#: Largest state dimension accepted.
MAX_DIM: Final = 1_024
#: Rounds are numbered ``0 .. MAX_ROUND``.
MAX_ROUND: Final = 2**31 - 1
#: Agents are numbered ``0 .. MAX_AGENTS - 1``.
MAX_AGENTS: Final = 65_535
assert MAX_LEAVES == MAX_AGENTS - 1  # a sender's Merkle tree: one leaf per other agent
#: The participant id of the orchestrator in ``sender`` / ``receiver`` fields.
ORCHESTRATOR: Final = -1
#: Run ids are one key-expression chunk: no ``/``, ``*``, ``$``, ``?`` or ``#``.
RUN_ID_PATTERN: Final = re.compile(r"[A-Za-z0-9_-]{1,64}")
#: Signature length of Ed25519.
SIGNATURE_BYTES: Final = 64
#: Length of a per-link tag (keyed BLAKE2b-128, :mod:`cpih_net.wire.links`).
TAG_BYTES: Final = 16

#: Every reason a message can be rejected for, with what it means.
REASONS: Final[Mapping[str, str]] = {
    "too-large": f"envelope longer than {MAX_MESSAGE_BYTES} bytes",
    "msgpack": "not exactly one well-formed msgpack value",
    "envelope": "not an array of 2, 3 or 4 bin (4: STATE only)",
    "header": "inner message is not a 7-element array, or a header field has the wrong type",
    "version": f"protocol version is not {PROTOCOL_VERSION}",
    "kind": "unknown message kind",
    "run-id": "malformed run id, or the id of another run",
    "round": "round out of range, already finished, or too far ahead",
    "sender": "sender out of range, or not the sender the key expression names",
    "receiver": "receiver out of range, or not this participant",
    "body": "body has the wrong shape or a field of the wrong type",
    "non-finite": "a coordinate is NaN or infinite",
    "dimension": "state vector of the wrong dimension",
    "signature": "missing, malformed or invalid signature, or unknown sender key",
    "tag": "missing, malformed or wrong per-link tag (STATE of a signed run), or a tag where "
           "none belongs",
    "path": "a signed STATE message without a Merkle path, or one that is malformed (leaf "
            "index not below the leaf count, too many or too few siblings), or a path on "
            "another kind or on an unsigned message",
    "duplicate": "a second message from the same sender for the same round",
    "equivocation": "a second, different, validly signed message from the same sender for the "
                    "same receiver and round (kept as evidence)",
    "budget": "the sender's budget of failed signature checks for this round is spent (a flood)",
    "overflow": "dropped unread: the receiver's queue was full (a flood)",
}


class Kind(IntEnum):
    """Message kinds (the second header field)."""

    #: agent -> agent: the value the sender shows this receiver in this round
    STATE = 1
    #: agent -> orchestrator: the sender's state after this round, and what it heard
    REPORT = 2
    #: control plane: an agent joins; the orchestrator opens a round or aborts the run
    CONTROL = 3


Vector: TypeAlias = tuple[float, ...]


def check_run_id(run_id: object) -> str:
    """Return ``run_id`` if it is a valid run id, else raise ``ProtocolError("run-id")``.

    Examples
    --------
    >>> check_run_id("paper-7f3a")
    'paper-7f3a'
    >>> check_run_id("a/b")
    Traceback (most recent call last):
    ...
    cpih_net.errors.ProtocolError: run-id: run id must match [A-Za-z0-9_-]{1,64}, got 'a/b'
    """
    if type(run_id) is str and run_id in _VALID_RUN_IDS:  # seen valid before: still valid
        return run_id
    if not isinstance(run_id, str) or RUN_ID_PATTERN.fullmatch(run_id) is None:
        raise ProtocolError("run-id", f"run id must match {RUN_ID_PATTERN.pattern}, got {run_id!r}")
    if type(run_id) is str:
        if len(_VALID_RUN_IDS) >= _VALID_RUN_IDS_MAX:  # bounded: a flood of fresh ids
            _VALID_RUN_IDS.clear()
        _VALID_RUN_IDS.add(run_id)
    return run_id


#: run ids that matched :data:`RUN_ID_PATTERN` (a process sees a handful; every message of a
#: run carries its id, so the regular expression runs once per id, not once per message)
_VALID_RUN_IDS: set[str] = set()
_VALID_RUN_IDS_MAX: Final = 256


def _check_int(value: object, lo: int, hi: int, reason: str, name: str) -> int:
    if type(value) is not int:
        raise ProtocolError(reason, f"{name} must be an integer, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise ProtocolError(reason, f"{name} {value} outside [{lo}, {hi}]")
    return value


def _check_vector(value: object, name: str) -> Vector:
    if not isinstance(value, list):
        raise ProtocolError("body", f"{name} must be an array, got {type(value).__name__}")
    if not 1 <= len(value) <= MAX_DIM:
        raise ProtocolError("dimension", f"{name} has {len(value)} coordinates, max {MAX_DIM}")
    for k, x in enumerate(value):
        if type(x) is not float:
            raise ProtocolError("body", f"{name}[{k}] must be a float, got {type(x).__name__}")
        if not math.isfinite(x):
            raise ProtocolError("non-finite", f"{name}[{k}] is {x}")
    return tuple(value)


def _check_ids(value: object, name: str) -> tuple[int, ...]:
    if not isinstance(value, list) or len(value) > MAX_AGENTS:
        raise ProtocolError("body", f"{name} must be an array of agent ids")
    if all(type(v) is int and 0 <= v < MAX_AGENTS for v in value):  # the usual case, at once
        return tuple(value)
    return tuple(_check_int(v, 0, MAX_AGENTS - 1, "body", f"{name}[{k}]")
                 for k, v in enumerate(value))


def _finite_vector(value: Sequence[float], name: str) -> Vector:
    """Validate a vector at construction time (so that invalid messages cannot be built)."""
    vec = tuple(map(float, value))
    if not 1 <= len(vec) <= MAX_DIM:
        raise ProtocolError("dimension", f"{name} has {len(vec)} coordinates, allowed 1..{MAX_DIM}")
    if not all(map(math.isfinite, vec)):
        raise ProtocolError("non-finite", f"{name} has NaN or infinite coordinates: {vec}")
    return vec


@dataclass(frozen=True, slots=True)
class _Header:
    run_id: str
    round: int
    sender: int
    receiver: int

    def _validate(self, *, sender_lo: int, receiver_lo: int) -> None:
        check_run_id(self.run_id)
        _check_int(self.round, 0, MAX_ROUND, "round", "round")
        _check_int(self.sender, sender_lo, MAX_AGENTS - 1, "sender", "sender")
        _check_int(self.receiver, receiver_lo, MAX_AGENTS - 1, "receiver", "receiver")


@dataclass(frozen=True, slots=True)
class StateMessage(_Header):
    """What agent ``sender`` shows agent ``receiver`` in ``round``: an observed state.

    A normal sender sends the value drawn by the observation model for this (round, sender,
    receiver); a Byzantine sender may send anything finite, and different values to different
    receivers (equivocation). The receiver builds the imprecision region around it.

    Examples
    --------
    >>> m = StateMessage("run1", 3, sender=0, receiver=2, value=(0.5, -1.0))
    >>> decode(pack_envelope(encode_signed(m), b"")).message == m
    True
    """

    value: Vector = field(default=())
    kind: Kind = field(default=Kind.STATE, init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _finite_vector(self.value, "value"))
        self._validate(sender_lo=0, receiver_lo=0)

    def _body(self) -> Any:
        return list(self.value)


@dataclass(frozen=True, slots=True)
class ReportMessage(_Header):
    """What agent ``sender`` tells the orchestrator after ``round``.

    Attributes
    ----------
    state : tuple of float
        The sender's true state after the update of ``round`` (the state it starts the next round
        with).
    heard : tuple of int
        The neighbours whose state message for this round arrived and was accepted, ascending.
    rejected : tuple of (str, int)
        Cumulative count of rejected messages by reason since the start of the run, sorted by
        reason.
    empty : bool
        The update rule found no admissible point this round, so the agent kept its state.
    """

    state: Vector = field(default=())
    heard: tuple[int, ...] = ()
    rejected: tuple[tuple[str, int], ...] = ()
    empty: bool = False
    kind: Kind = field(default=Kind.REPORT, init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "state", _finite_vector(self.state, "state"))
        object.__setattr__(self, "heard", tuple(sorted(int(h) for h in self.heard)))
        object.__setattr__(self, "rejected",
                           tuple(sorted((str(k), int(v)) for k, v in self.rejected)))
        self._validate(sender_lo=0, receiver_lo=ORCHESTRATOR)
        if self.receiver != ORCHESTRATOR:
            raise ProtocolError("receiver", f"reports go to the orchestrator ({ORCHESTRATOR})")
        for reason, count in self.rejected:
            if reason not in REASONS or count < 0:
                raise ProtocolError("body", f"bad rejection count {reason!r}: {count}")

    def _body(self) -> Any:
        return {"state": list(self.state), "heard": list(self.heard),
                "rejected": dict(self.rejected), "empty": bool(self.empty)}


@dataclass(frozen=True, slots=True)
class ControlMessage(_Header):
    """A signed statement that makes participants act (protocol version 3, section 5).

    ``op`` is one of :data:`CONTROL_OPS`: ``"join"`` is sent by an agent (``sender`` its id;
    ``round`` the first round it takes part in), ``"open"`` and ``"abort"`` by the orchestrator
    (``sender`` ``-1``; ``round`` the round opened, or the round the run stopped in). The
    receiver is always ``-1``: control messages are addressed to the whole run.

    Examples
    --------
    >>> m = ControlMessage("run1", 4, sender=-1, receiver=-1, op="open")
    >>> decode(pack_envelope(encode_signed(m), b"")).message == m
    True
    """

    op: str = "open"
    kind: Kind = field(default=Kind.CONTROL, init=False, repr=False)

    def __post_init__(self) -> None:
        self._validate(sender_lo=ORCHESTRATOR, receiver_lo=ORCHESTRATOR)
        if self.op not in CONTROL_OPS:
            raise ProtocolError("body", f"unknown control op {self.op!r}")
        if self.receiver != ORCHESTRATOR:
            raise ProtocolError("receiver", "control messages are addressed to -1 (the run)")
        if (self.sender == ORCHESTRATOR) != (self.op in ("open", "abort")):
            raise ProtocolError("sender", f"{self.op!r} cannot come from participant "
                                          f"{self.sender}")

    def _body(self) -> Any:
        return {"op": self.op}


Message: TypeAlias = StateMessage | ReportMessage | ControlMessage

_M = TypeVar("_M", "StateMessage", "ReportMessage")


def _built(cls: type[_M], **fields: object) -> _M:
    """A frozen message of ``cls`` with ``fields`` set as they are, its ``__post_init__``
    checks not run (for fields :func:`decode` has already checked: one STATE message per
    neighbour and round is decoded)."""
    msg: _M = object.__new__(cls)
    for name, value in fields.items():
        object.__setattr__(msg, name, value)
    return msg


def _decoded_state(run_id: str, rnd: int, sender: int, receiver: int,
                   value: Vector) -> StateMessage:
    """A :class:`StateMessage` from checked fields, exactly as the checks of ``__post_init__``
    would leave them (``value`` a tuple of finite floats of 1 .. MAX_DIM coordinates, ids and
    round in range, a valid run id)."""
    return _built(StateMessage, run_id=run_id, round=rnd, sender=sender, receiver=receiver,
                  value=value, kind=Kind.STATE)


def _decoded_report(run_id: str, rnd: int, sender: int, state: Vector,
                    heard: tuple[int, ...], rejected: tuple[tuple[str, int], ...],
                    empty: bool) -> ReportMessage:
    """A :class:`ReportMessage` from checked fields, normalised as ``__post_init__`` does
    (``heard`` and ``rejected`` sorted)."""
    return _built(ReportMessage, run_id=run_id, round=rnd, sender=sender,
                  receiver=ORCHESTRATOR, state=state, heard=tuple(sorted(heard)),
                  rejected=tuple(sorted(rejected)), empty=empty, kind=Kind.REPORT)


@dataclass(frozen=True, slots=True)
class Envelope:
    """A structurally valid message as received: the decoded message and the exact signed bytes.

    Attributes
    ----------
    message : StateMessage or ReportMessage
        The decoded message.
    signed : bytes
        The exact inner bytes the signature covers.
    signature : bytes
        Empty, or the 64-byte Ed25519 signature over ``SIGNATURE_CONTEXT + signed``.
    tag : bytes
        Empty, or the 16-byte per-link tag (:mod:`cpih_net.wire.links`).
    path : bytes
        Empty, or (signed STATE) the Merkle path from ``signed`` to the root the round's
        signature covers (:mod:`cpih_net.wire.merkle`; its shape already checked).
    """

    message: Message
    signed: bytes
    signature: bytes
    tag: bytes = b""
    path: bytes = b""


def encode_signed(message: Message) -> bytes:
    """Return the inner msgpack bytes of ``message`` (the part a signature covers)."""
    return msgpack.packb(
        [PROTOCOL_VERSION, int(message.kind), message.run_id, message.round,
         message.sender, message.receiver, message._body()],
        use_bin_type=True,
    )


def pack_envelope(signed: bytes, signature: bytes, tag: bytes = b"",
                  path: bytes = b"") -> bytes:
    """Wrap inner bytes and their signature (``b""`` when unsigned) into the wire envelope,
    with a per-link ``tag`` as third element when one is given, and a Merkle ``path`` as
    fourth (signed STATE; the tag is then ``b""`` when the sender has no link key)."""
    if signature and len(signature) != SIGNATURE_BYTES:
        raise ProtocolError("signature", f"signature must be {SIGNATURE_BYTES} bytes")
    if tag and len(tag) != TAG_BYTES:
        raise ProtocolError("tag", f"tag must be {TAG_BYTES} bytes")
    parts = [signed, signature, tag, path] if path else [signed, signature, tag] if tag \
        else [signed, signature]
    data = msgpack.packb(parts, use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError("too-large", f"{len(data)} bytes > {MAX_MESSAGE_BYTES}")
    return data


def _unpack(data: bytes, what: str) -> Any:
    try:
        return msgpack.unpackb(
            data, raw=False, use_list=True, strict_map_key=True, timestamp=0,
            ext_hook=_reject_ext,
        )
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises a zoo: ExtraData, ValueError, UnicodeError, ...
        raise ProtocolError("msgpack", f"{what}: {type(exc).__name__}: {exc}") from None


def _reject_ext(code: int, data: bytes) -> Any:
    raise ProtocolError("msgpack", f"msgpack extension type {code} is not allowed")


def decode(data: bytes | bytearray | memoryview) -> Envelope:
    """Decode and structurally validate one envelope.

    Parameters
    ----------
    data : bytes-like
        The payload exactly as received.

    Returns
    -------
    Envelope
        The message with the bytes its signature covers. The signature is *not* verified here.

    Raises
    ------
    ProtocolError
        With ``reason`` one of :data:`REASONS` naming the first problem found.

    Examples
    --------
    >>> decode(b"\\x92\\xc4\\x00")  # an array of two, cut after one element
    Traceback (most recent call last):
    ...
    cpih_net.errors.ProtocolError: msgpack: envelope: ValueError: Unpack failed: incomplete input
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError("envelope", f"payload must be bytes, got {type(data).__name__}")
    raw = bytes(data)
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ProtocolError("too-large", f"{len(raw)} bytes > {MAX_MESSAGE_BYTES}")
    outer = _unpack(raw, "envelope")
    if (not isinstance(outer, list) or not 2 <= len(outer) <= 4
            or not all(type(x) is bytes for x in outer)):
        raise ProtocolError("envelope", "envelope must be an array of 2, 3 or 4 bin")
    signed, signature = outer[0], outer[1]
    tag = outer[2] if len(outer) >= 3 else b""
    path = outer[3] if len(outer) == 4 else b""
    if len(signature) not in (0, SIGNATURE_BYTES):
        raise ProtocolError("signature", f"signature has {len(signature)} bytes, "
                                         f"expected 0 or {SIGNATURE_BYTES}")
    if (len(outer) == 3 or tag) and len(tag) != TAG_BYTES:
        raise ProtocolError("tag", f"tag has {len(tag)} bytes, expected {TAG_BYTES}")
    inner = _unpack(signed, "signed part")
    if not isinstance(inner, list) or len(inner) != 7:
        raise ProtocolError("header", "inner message must be a 7-element array")
    version, kind, run_id, rnd, sender, receiver, body = inner
    if type(version) is not int:
        raise ProtocolError("header", "version must be an integer")
    if version != PROTOCOL_VERSION:
        raise ProtocolError("version", f"version {version}, receiver speaks {PROTOCOL_VERSION}")
    _check_int(kind, 0, 127, "header", "kind")
    if kind not in Kind._value2member_map_:
        raise ProtocolError("kind", f"unknown message kind {kind}")
    if type(run_id) is not str:
        raise ProtocolError("header", "run id must be a string")
    check_run_id(run_id)
    rnd = _check_int(rnd, 0, MAX_ROUND, "round", "round")
    message: Message
    if kind == Kind.CONTROL:
        sender = _check_int(sender, ORCHESTRATOR, MAX_AGENTS - 1, "sender", "sender")
        _check_int(receiver, ORCHESTRATOR, ORCHESTRATOR, "receiver", "receiver")
        if not isinstance(body, dict) or set(body) != {"op"} or body["op"] not in CONTROL_OPS:
            raise ProtocolError("body", "control body must be a map {op: join|open|abort|leave}")
        if len(outer) == 4:
            raise ProtocolError("path", "a Merkle path on a CONTROL message")
        return Envelope(ControlMessage(run_id, rnd, sender, ORCHESTRATOR, op=body["op"]),
                        signed, signature, tag)
    sender = _check_int(sender, 0, MAX_AGENTS - 1, "sender", "sender")
    if kind == Kind.STATE:
        receiver = _check_int(receiver, 0, MAX_AGENTS - 1, "receiver", "receiver")
        message = _decoded_state(run_id, rnd, sender, receiver, _check_vector(body, "value"))
        if signature:  # signed: by the round's signature, through the path
            if len(outer) != 4:
                raise ProtocolError("path", "a signed STATE message without a Merkle path")
            check_path(path)
        elif len(outer) == 4:
            raise ProtocolError("path", "a Merkle path on an unsigned message")
    else:
        receiver = _check_int(receiver, ORCHESTRATOR, ORCHESTRATOR, "receiver", "receiver")
        message = _decode_report(run_id, rnd, sender, body)
        if len(outer) == 4:
            raise ProtocolError("path", "a Merkle path on a REPORT message")
    return Envelope(message, signed, signature, tag, path)


def _decode_report(run_id: str, rnd: int, sender: int, body: object) -> ReportMessage:
    if not isinstance(body, dict) or set(body) != {"state", "heard", "rejected", "empty"}:
        raise ProtocolError("body", "report body must be a map with keys state, heard, "
                                    "rejected, empty")
    if type(body["empty"]) is not bool:
        raise ProtocolError("body", "empty must be a boolean")
    state = _check_vector(body["state"], "state")
    heard = _check_ids(body["heard"], "heard")
    rejected = body["rejected"]
    if not isinstance(rejected, dict) or len(rejected) > len(REASONS):
        raise ProtocolError("body", "rejected must be a map reason -> count")
    counts = []
    for reason, count in rejected.items():
        if reason not in REASONS:
            raise ProtocolError("body", f"unknown rejection reason {reason!r}")
        counts.append((reason, _check_int(count, 0, 2**63 - 1, "body", f"rejected[{reason}]")))
    return _decoded_report(run_id, rnd, sender, state, heard, tuple(counts), body["empty"])
