"""Receiver-side acceptance: the checks that need the run's context, and counting rejections.

:func:`cpih_net.wire.messages.decode` checks a message on its own; an :class:`Acceptor` then
checks it against what this receiver knows: the run id, its own id, the key expression it came
on (forged senders), the dimension, the current round (replays and floods from the future), the
sender's signature and duplicates. Every rejection is counted by reason and the message dropped:
a malformed message can never change a receiver's state.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Container
from dataclasses import dataclass, field
from typing import Literal

from cpih_net.errors import ProtocolError
from cpih_net.wire.evidence import Evidence
from cpih_net.wire.keys import parse_sender_key
from cpih_net.wire.messages import Envelope, Kind, Message, decode
from cpih_net.wire.signing import KeyRing

__all__ = ["Acceptor"]

SigningPolicy = Literal["ed25519", "none"]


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
        orchestrator).
    keyring : KeyRing or None
        Public keys; required when ``policy == "ed25519"``.
    policy : {"ed25519", "none"}
        ``"ed25519"`` requires a valid signature from the sender; ``"none"`` requires an empty
        signature field.
    window : int
        How many rounds ahead of the current one a message may be (and is buffered).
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
    _seen: dict[tuple[int, int], bytes] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.policy == "ed25519" and self.keyring is None:
            raise ValueError("signing policy 'ed25519' needs a key ring")
        if self.policy not in ("ed25519", "none"):
            raise ValueError(f"unknown signing policy {self.policy!r}")

    def check(self, key: str, payload: bytes, current_round: int) -> Message:
        """Return the message if it is acceptable now, else raise :class:`ProtocolError`.

        ``current_round`` is the round the receiver is in; messages of earlier rounds are
        replays (``reason="round"``) and so are messages more than ``window`` rounds ahead.
        """
        section = "state" if self.kind == Kind.STATE else "report"
        key_sender = parse_sender_key(key, self.run_id, section)
        env: Envelope = decode(payload)
        msg = env.message
        if msg.kind != self.kind:
            raise ProtocolError("kind", f"expected {self.kind.name}, got {msg.kind.name}")
        if msg.run_id != self.run_id:
            raise ProtocolError("run-id", f"message of run {msg.run_id!r}")
        if msg.sender != key_sender:
            raise ProtocolError("sender", f"sender {msg.sender} published on {key!r}")
        if msg.sender not in self.senders:
            raise ProtocolError("sender", f"{msg.sender} may not send to {self.receiver}")
        if msg.receiver != self.receiver:
            raise ProtocolError("receiver", f"message for {msg.receiver}, this is {self.receiver}")
        vector = msg.value if msg.kind == Kind.STATE else msg.state  # type: ignore[union-attr]
        if len(vector) != self.dim:
            raise ProtocolError("dimension", f"{len(vector)} coordinates, run has {self.dim}")
        if msg.round < current_round or msg.round > current_round + self.window:
            raise ProtocolError("round", f"round {msg.round} while in round {current_round}")
        if self.policy == "ed25519":
            assert self.keyring is not None
            self.keyring.verify(msg.sender, env.signed, env.signature)
        elif env.signature:
            raise ProtocolError("signature", "signature present in an unsigned run")
        first = self._seen.get((msg.sender, msg.round))
        if first is None:
            self._seen[(msg.sender, msg.round)] = bytes(payload)
        else:
            if self.policy == "ed25519" and decode(first).signed != env.signed:
                ev = Evidence(self.run_id, msg.round, msg.sender, self.receiver, bytes(first),
                              bytes(payload))
                self.evidence.append(ev)
                if self.on_evidence is not None:
                    self.on_evidence(ev)
                raise ProtocolError("equivocation", f"{msg.sender} signed two different "
                                                    f"messages for round {msg.round}")
            raise ProtocolError("duplicate", f"second message from {msg.sender} for {msg.round}")
        return msg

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
