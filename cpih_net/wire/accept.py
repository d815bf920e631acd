"""Receiver-side acceptance: the checks that need the run's context, and counting rejections.

:func:`cpih_net.wire.messages.decode` checks a message on its own; an :class:`Acceptor` then
checks it against what this receiver knows: the run id, its own id, the key expression it came
on (forged senders), the dimension, the current round (replays and floods from the future), the
sender's signature and duplicates. Every rejection is counted by reason and the message dropped:
a malformed message can never change a receiver's state.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Container
from dataclasses import dataclass, field
from typing import Literal

from cpih_net.errors import ProtocolError
from cpih_net.wire.evidence import Evidence
from cpih_net.wire.keys import parse_control_key, parse_sender_key
from cpih_net.wire.messages import (
    MAX_CONTROL_BYTES,
    MAX_MESSAGE_BYTES,
    ORCHESTRATOR,
    ControlMessage,
    Envelope,
    Kind,
    Message,
    decode,
)
from cpih_net.wire.signing import KeyRing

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
    _seen: dict[tuple[int, int], bytes] = field(default_factory=dict, repr=False)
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
        signature, so a junk message costs no signature check.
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
        if self.policy == "ed25519":
            assert self.keyring is not None
            failed, since = self._failed.get(slot, (0, 0.0))
            if failed >= self.budget:
                now = self.clock()
                if now - since < self.budget_window:
                    raise ProtocolError("budget", f"sender {msg.sender}, round {msg.round}: "
                                                  f"{self.budget} bad signatures already")
                failed, since = 0, now  # a new window: the sender's budget is back
            try:
                self.keyring.verify(msg.sender, env.signed, env.signature)
            except ProtocolError:
                self._failed[slot] = (failed + 1, since if failed else self.clock())
                raise
        elif env.signature:
            raise ProtocolError("signature", "signature present in an unsigned run")
        if first is None:
            self._seen[slot] = bytes(payload)
            return msg
        if decode(first).signed == env.signed:  # same signed bytes, other encoding
            raise ProtocolError("duplicate", f"second message from {msg.sender} for {msg.round}")
        ev = Evidence(self.run_id, msg.round, msg.sender, self.receiver, bytes(first),
                      bytes(payload))
        self._convicted.add(slot)  # one piece of evidence per (sender, round) is enough
        self.evidence.append(ev)
        if self.on_evidence is not None:
            self.on_evidence(ev)
        raise ProtocolError("equivocation", f"{msg.sender} signed two different "
                                            f"messages for round {msg.round}")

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
        self._convicted = {k for k in self._convicted if k[1] >= round_}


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
