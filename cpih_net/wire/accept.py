"""Receiver-side acceptance: the checks that need the run's context, and counting rejections.

:func:`cpih_net.wire.messages.decode` checks a message on its own; an :class:`Acceptor` then
checks it against what this receiver knows: the run id, its own id, the key expression it came
on (forged senders), the dimension, the current round (replays and floods from the future), the
sender's signature (or, given the receiver's :class:`~cpih_net.wire.links.LinkKeys`, the
per-link tag instead: protocol version 4) and duplicates. Every rejection is counted by reason
and the message dropped: a malformed message can never change a receiver's state.

With link keys, the first tag-valid message of a (sender, round) is accepted without a
signature check; a second, different, tag-valid one makes the receiver verify signatures (the
first message's once, the new one's within the sender's budget), keep the first validly signed
message of the slot, and turn two distinct validly signed ones into evidence, exactly as a
signature-checking receiver does (why this loses nothing: :mod:`cpih_net.wire.links`).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Container
from dataclasses import dataclass, field
from typing import Literal, NoReturn

from cpih_net.errors import ProtocolError
from cpih_net.wire.evidence import Evidence
from cpih_net.wire.keys import parse_control_key, parse_sender_key
from cpih_net.wire.links import LinkKeys
from cpih_net.wire.messages import (
    MAX_CONTROL_BYTES,
    MAX_MESSAGE_BYTES,
    ORCHESTRATOR,
    SIGNATURE_BYTES,
    ControlMessage,
    Envelope,
    Kind,
    Message,
    decode,
)
from cpih_net.wire.signing import KeyRing, verify_envelope

__all__ = ["Acceptor", "ControlAcceptor", "SigningPolicy"]

SigningPolicy = Literal["ed25519", "none"]

#: most key expressions an :class:`Acceptor` remembers as parsed (one per sender in a run;
#: more only from someone publishing on many keys, and then it parses again)
MAX_KEYS = 4096


@dataclass
class Acceptor:
    """Validates incoming messages for one receiver.

    Parameters
    ----------
    run_id : str
        The run this receiver belongs to.
    receiver : int
        Its own participant id (the orchestrator is ``-1``).
    kind : Kind
        The one kind of message this receiver expects on its subscription.
    dim : int
        The state dimension of the run.
    senders : container of int
        Ids allowed to send to this receiver (its in-neighbours; every agent for the
        orchestrator). Fixed for the acceptor's life (pass a frozenset): the key expressions
        found allowed are remembered.
    keyring : KeyRing or None
        Public keys; required when ``policy == "ed25519"``.
    policy : {"ed25519", "none"}
        ``"ed25519"`` requires a valid signature from the sender; ``"none"`` requires an empty
        signature field.
    window : int
        How many rounds ahead of the current one a message may be (and is buffered).
    budget : int
        Failed signature checks one sender may cause per round within ``budget_window``
        seconds (a flood costs the receiver at most ``budget / budget_window`` verifications
        per second per sender and round).
    links : LinkKeys or None
        The receiver's link keys (signed runs): the per-link tag is checked instead of the
        signature, which is verified only for evidence (module docstring). ``None``: every
        signature is verified and a tag, if present, is ignored (a third party that holds no
        link key, such as a Byzantine agent reading the reports).
    """

    run_id: str
    receiver: int
    kind: Kind
    dim: int
    senders: Container[int]
    keyring: KeyRing | None = None
    policy: SigningPolicy = "ed25519"
    window: int = 1
    rejected: Counter[str] = field(default_factory=Counter)
    #: called with each new piece of equivocation evidence (signed runs only)
    on_evidence: Callable[[Evidence], None] | None = None
    evidence: list[Evidence] = field(default_factory=list)
    #: failed signature checks a sender may cause per round before its messages of that
    #: round are dropped unchecked (``reason="budget"``)
    budget: int = 8
    #: seconds after which a spent budget is given back (so a forger without access control
    #: cannot silence an honest sender for a whole round, at a bounded cost)
    budget_window: float = 0.1
    #: the clock of the budget windows (a fuzzer passes a virtual one, to be reproducible)
    clock: Callable[[], float] = time.monotonic
    links: LinkKeys | None = None
    _seen: dict[tuple[int, int], bytes] = field(default_factory=dict, repr=False)
    #: tag mode: the first validly signed (signed bytes, envelope) of a slot, once known
    _proof: dict[tuple[int, int], tuple[bytes, bytes]] = field(default_factory=dict,
                                                               repr=False)
    #: tag mode: slots whose first (accepted) message's signature was checked already
    _checked: set[tuple[int, int]] = field(default_factory=set, repr=False)
    _failed: dict[tuple[int, int], tuple[int, float]] = field(default_factory=dict,
                                                               repr=False)
    _convicted: set[tuple[int, int]] = field(default_factory=set, repr=False)
    #: key expressions already parsed and allowed -> the sender they name (bounded)
    _keys: dict[str, int] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.policy == "ed25519" and self.keyring is None:
            raise ValueError("signing policy 'ed25519' needs a key ring")
        if self.policy not in ("ed25519", "none"):
            raise ValueError(f"unknown signing policy {self.policy!r}")

    def check(self, key: str, payload: bytes, current_round: int) -> Message:
        """Return the message if it is acceptable now, else raise :class:`ProtocolError`.

        ``current_round`` is the round the receiver is in; messages of earlier rounds are
        replays (``reason="round"``) and so are messages more than ``window`` rounds ahead.
        The checks run cheapest first (docs/protocol.md, section 6): size, key, decoding,
        header and round window, duplicates, the sender's budget, and only then the
        signature, so a junk message costs no signature check. With :attr:`links`, the tag
        comes after the duplicates, and signatures are checked only for a second, different,
        tag-valid message of the same slot (:meth:`_second`).
        """
        if len(payload) > MAX_MESSAGE_BYTES:
            raise ProtocolError("too-large", f"{len(payload)} bytes > {MAX_MESSAGE_BYTES}")
        key_sender = self._keys.get(key)
        if key_sender is None:  # a key not seen before: parse it (and remember it if it is good)
            section = "state" if self.kind == Kind.STATE else "report"
            key_sender = parse_sender_key(key, self.run_id, section)
            if key_sender not in self.senders:
                raise ProtocolError("sender", f"{key_sender} may not send to {self.receiver}")
            if len(self._keys) >= MAX_KEYS:
                self._keys.clear()
            self._keys[key] = key_sender
        env: Envelope = decode(payload)
        msg = env.message
        if msg.kind != self.kind:
            raise ProtocolError("kind", f"expected {self.kind.name}, got {msg.kind.name}")
        if msg.run_id != self.run_id:
            raise ProtocolError("run-id", f"message of run {msg.run_id!r}")
        if msg.sender != key_sender:
            raise ProtocolError("sender", f"sender {msg.sender} published on {key!r}")
        if msg.receiver != self.receiver:
            raise ProtocolError("receiver", f"message for {msg.receiver}, this is {self.receiver}")
        if msg.round < current_round or msg.round > current_round + self.window:
            raise ProtocolError("round", f"round {msg.round} while in round {current_round}")
        vector = msg.value if msg.kind == Kind.STATE else msg.state  # type: ignore[union-attr]
        if len(vector) != self.dim:
            raise ProtocolError("dimension", f"{len(vector)} coordinates, run has {self.dim}")
        slot = (msg.sender, msg.round)
        first = self._seen.get(slot)
        if first is not None and (first == payload or slot in self._convicted
                                  or self.policy != "ed25519"):
            raise ProtocolError("duplicate", f"second message from {msg.sender} for {msg.round}")
        if self.policy == "ed25519" and self.links is not None:
            if len(env.signature) != SIGNATURE_BYTES:
                raise ProtocolError("signature", f"message from {msg.sender} is not signed")
            if not self.links.check(msg.sender, self.receiver, env.signed, env.signature,
                                    env.tag, env.path):
                raise ProtocolError("tag", f"no valid tag for {msg.sender} -> {self.receiver}")
            if first is None:
                self._seen[slot] = bytes(payload)
                return msg
            self._second(slot, first, env, bytes(payload))
        if self.policy == "ed25519":
            self._verify(slot, env)
        elif env.signature:
            raise ProtocolError("signature", "signature present in an unsigned run")
        elif env.tag:
            raise ProtocolError("tag", "tag present in an unsigned run")
        if first is None:
            self._seen[slot] = bytes(payload)
            return msg
        if decode(first).signed == env.signed:  # same signed bytes, other encoding
            raise ProtocolError("duplicate", f"second message from {msg.sender} for {msg.round}")
        self._convict(slot, bytes(first), bytes(payload))

    def _convict(self, slot: tuple[int, int], first: bytes, second: bytes) -> NoReturn:
        """Keep two validly signed, different envelopes of ``slot`` as evidence, and raise."""
        sender, round_ = slot
        ev = Evidence(self.run_id, round_, sender, self.receiver, first, second)
        self._convicted.add(slot)  # one piece of evidence per (sender, round) is enough
        self.evidence.append(ev)
        if self.on_evidence is not None:
            self.on_evidence(ev)
        raise ProtocolError("equivocation", f"{sender} signed two different "
                                            f"messages for round {round_}")

    def _verify(self, slot: tuple[int, int], env: Envelope) -> None:
        """Check ``env``'s signature within the slot's budget: raise ``budget`` when it is
        spent, ``signature`` when it does not verify (which counts against it)."""
        assert self.keyring is not None
        failed, since = self._failed.get(slot, (0, 0.0))
        if failed >= self.budget:
            now = self.clock()
            if now - since < self.budget_window:
                raise ProtocolError("budget", f"sender {slot[0]}, round {slot[1]}: "
                                              f"{self.budget} bad signatures already")
            failed, since = 0, now  # a new window: the sender's budget is back
        try:
            verify_envelope(self.keyring, env)
        except ProtocolError:
            self._failed[slot] = (failed + 1, since if failed else self.clock())
            raise

    def _second(self, slot: tuple[int, int], first: bytes, env: Envelope,
                payload: bytes) -> NoReturn:
        """Tag mode: a second, different, tag-valid message for ``slot``; always raises.

        Only the sender (or this receiver) can have made it. Signatures are checked now: the
        first message's once, and the new one's unless its signed bytes are those of the
        slot's known validly signed message. The first validly signed message of the slot is
        kept; two distinct ones are evidence (``equivocation``), anything else is a
        ``duplicate`` (the accepted value stands) or a bad ``signature``.
        """
        proof = self._proof.get(slot)
        if proof is None and slot not in self._checked:
            first_env = decode(first)
            try:
                self._verify(slot, first_env)  # (a spent budget: dropped, checked later)
            except ProtocolError as exc:
                if exc.reason != "signature":
                    raise
            else:
                proof = self._proof[slot] = (first_env.signed, first)
            self._checked.add(slot)
        if proof is not None and proof[0] == env.signed:
            raise ProtocolError("duplicate", f"second message from {slot[0]} for {slot[1]}")
        self._verify(slot, env)
        if proof is None:
            self._proof[slot] = (env.signed, payload)
            raise ProtocolError("duplicate", f"second message from {slot[0]} for {slot[1]}")
        self._convict(slot, proof[1], payload)

    def accept(self, key: str, payload: bytes, current_round: int) -> Message | None:
        """Like :meth:`check`, but count a rejection by reason and return ``None``."""
        try:
            return self.check(key, payload, current_round)
        except ProtocolError as exc:
            self.rejected[exc.reason] += 1
            return None

    def forget_before(self, round_: int) -> None:
        """Drop duplicate-detection state of rounds before ``round_`` (bounded memory)."""
        for k in [k for k in self._seen if k[1] < round_]:
            del self._seen[k]
        for k in [k for k in self._failed if k[1] < round_]:
            del self._failed[k]
        for k in [k for k in self._proof if k[1] < round_]:
            del self._proof[k]
        self._convicted = {k for k in self._convicted if k[1] >= round_}
        self._checked = {k for k in self._checked if k[1] >= round_}


@dataclass
class ControlAcceptor:
    """Validates CONTROL messages (docs/protocol.md, sections 5 and 6), cheapest checks first.

    It keeps what the accepted messages established: the highest round the orchestrator
    opened, whether it aborted, and which agents joined (and left). A message is acted on only
    once its signature verified (in a signed run); before that it is checked for size, key,
    structure, run id, sender, and whether it would change anything (a stale ``open``, a
    second ``abort`` or ``join`` is dropped without a signature check), and each sender may
    cause at most ``budget`` failed signature checks per epoch (the caller's round).

    Parameters
    ----------
    run_id : str
    rounds : int
        Rounds of the run (``open`` is valid for ``1 .. rounds + 1``).
    agents : frozenset of int
        Agents whose ``join`` and ``leave`` are accepted (empty: none).
    orchestrator : bool
        Accept the orchestrator's ``open`` and ``abort``.
    keyring : KeyRing or None
    policy : {"ed25519", "none"}
    budget : int
        Failed signature checks per sender and epoch.
    """

    run_id: str
    rounds: int
    agents: frozenset[int] = frozenset()
    orchestrator: bool = True
    keyring: KeyRing | None = None
    policy: SigningPolicy = "ed25519"
    budget: int = 16
    rejected: Counter[str] = field(default_factory=Counter)
    opened: int = 0
    aborted: bool = False
    joined: dict[int, int] = field(default_factory=dict)
    left: set[int] = field(default_factory=set)
    _failed: dict[tuple[int, int], int] = field(default_factory=dict, repr=False)
    _last: dict[int, bytes] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.policy == "ed25519" and self.keyring is None:
            raise ValueError("signing policy 'ed25519' needs a key ring")

    def check(self, key: str, payload: bytes, epoch: int = 0) -> ControlMessage:
        """Return the message if it changes something and is authentic, else raise."""
        if len(payload) > MAX_CONTROL_BYTES:
            raise ProtocolError("too-large", f"{len(payload)} bytes > {MAX_CONTROL_BYTES}")
        who = parse_control_key(key, self.run_id)
        if not ((who == ORCHESTRATOR and self.orchestrator) or who in self.agents):
            raise ProtocolError("sender", f"no control messages from {who} expected here")
        env = decode(payload)
        msg = env.message
        if not isinstance(msg, ControlMessage):
            raise ProtocolError("kind", f"expected CONTROL, got {msg.kind.name}")
        if msg.run_id != self.run_id:
            raise ProtocolError("run-id", f"message of run {msg.run_id!r}")
        if msg.sender != who:
            raise ProtocolError("sender", f"sender {msg.sender} published on {key!r}")
        if not 0 <= msg.round <= self.rounds + 1:
            raise ProtocolError("round", f"round {msg.round} outside 0 .. {self.rounds + 1}")
        if ((msg.op == "open" and (msg.round < 1 or msg.round <= self.opened))
                or (msg.op == "join" and msg.round <= self.joined.get(who, 0))):
            raise ProtocolError("round", f"{msg.op} {msg.round}: stale or a replay")
        if (msg.op == "abort" and self.aborted) or (msg.op == "leave" and who in self.left):
            raise ProtocolError("duplicate", f"a second {msg.op} from {who}")
        if env.tag:
            raise ProtocolError("tag", "CONTROL messages carry no tag")
        if self.policy == "ed25519":
            assert self.keyring is not None
            slot = (who, epoch)
            if self._failed.get(slot, 0) >= self.budget:
                raise ProtocolError("budget", f"{who}: {self.budget} bad signatures already")
            try:
                self.keyring.verify(who, env.signed, env.signature)
            except ProtocolError:
                if len(self._failed) > 4096:
                    self._failed.clear()
                self._failed[slot] = self._failed.get(slot, 0) + 1
                raise
        elif env.signature:
            raise ProtocolError("signature", "signature present in an unsigned run")
        if msg.op == "open":
            self.opened = msg.round
        elif msg.op == "abort":
            self.aborted = True
        elif msg.op == "join":
            self.joined[who] = msg.round
            self.left.discard(who)
        else:
            self.left.add(who)
        self._last[who] = bytes(payload)
        return msg

    def accept(self, key: str, payload: bytes, epoch: int = 0) -> ControlMessage | None:
        """Like :meth:`check`, but count a rejection by reason and return ``None``.

        An exact repeat of the last message accepted from the same participant (agents repeat
        their ``join``) is ignored without being counted.
        """
        if payload in self._last.values():
            return None
        try:
            return self.check(key, payload, epoch)
        except ProtocolError as exc:
            self.rejected[exc.reason] += 1
            return None
