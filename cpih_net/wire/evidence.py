"""Evidence of equivocation: two validly signed messages that contradict each other.

A Byzantine sender may tell different receivers different things (that is what the CPIH
resilience bound is about), so per-receiver differences prove nothing. What it cannot do
without leaving proof is sign two *different* STATE messages for the **same receiver and the
same round**: both carry its Ed25519 signature over (version, kind, run id, round, sender,
receiver, body) (since protocol version 5 through a Merkle path to the root of a signed round
statement, :mod:`cpih_net.wire.merkle`; the two statements may differ or be one), so anyone
holding the run's public keys can check that the sender said two things where the protocol
allows one. :class:`Evidence` holds the two envelopes;
:meth:`Evidence.check` verifies them from scratch, so a receiver cannot frame an honest sender
(it cannot forge the sender's signature).

On the wire (``docs/protocol.md``, section 9) an agent that detects equivocation puts the
msgpack array ``[first_envelope: bin, second_envelope: bin]`` on
``cpih/<run>/evidence/<receiver>``; the orchestrator checks it and names the culprit in the
results.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgpack

from cpih_net.errors import ProtocolError
from cpih_net.wire.keys import PREFIX
from cpih_net.wire.messages import check_run_id, decode
from cpih_net.wire.signing import KeyRing, verify_envelope

__all__ = ["Evidence", "evidence_key", "evidence_pattern"]


def evidence_key(run_id: str, reporter: int) -> str:
    """Where agent ``reporter`` publishes the equivocation evidence it holds.

    >>> evidence_key("r1", 2)
    'cpih/r1/evidence/2'
    """
    return f"{PREFIX}/{check_run_id(run_id)}/evidence/{reporter}"


def evidence_pattern(run_id: str) -> str:
    """Every evidence key of the run."""
    return f"{PREFIX}/{check_run_id(run_id)}/evidence/*"


@dataclass(frozen=True)
class Evidence:
    """Two envelopes from one sender, for one receiver and one round, with different contents.

    Attributes
    ----------
    run_id : str
    round : int
    culprit : int
        The sender who signed both.
    receiver : int
        To whom both were addressed.
    first, second : bytes
        The two envelopes exactly as received.
    """

    run_id: str
    round: int
    culprit: int
    receiver: int
    first: bytes
    second: bytes

    def to_bytes(self) -> bytes:
        """The wire form ``[first, second]``."""
        return bytes(msgpack.packb([self.first, self.second], use_bin_type=True))

    @classmethod
    def from_bytes(cls, data: bytes, keyring: KeyRing) -> Evidence:
        """Parse and :meth:`check` evidence received from someone else.

        Raises
        ------
        ProtocolError
            ``reason="body"`` (or the decoder's reason) when it is not valid evidence.
        """
        try:
            pair = msgpack.unpackb(data, raw=False, use_list=True)
        except Exception as exc:
            raise ProtocolError("msgpack", f"evidence: {type(exc).__name__}") from None
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(type(x) is bytes for x in pair)):
            raise ProtocolError("body", "evidence must be [bin, bin]")
        a = decode(pair[0]).message
        ev = cls(a.run_id, a.round, a.sender, a.receiver, pair[0], pair[1])
        ev.check(keyring)
        return ev

    def check(self, keyring: KeyRing) -> None:
        """Verify that this really is equivocation by :attr:`culprit`.

        Raises
        ------
        ProtocolError
            If the envelopes do not match in run, round, sender, receiver and kind, have the
            same content, or either signature does not verify.
        """
        one, two = decode(self.first), decode(self.second)
        head = ("run_id", "round", "sender", "receiver", "kind")
        for name in head:
            if getattr(one.message, name) != getattr(two.message, name):
                raise ProtocolError("body", f"evidence: the two messages differ in {name}")
        if (one.message.run_id, one.message.round, one.message.sender,
                one.message.receiver) != (self.run_id, self.round, self.culprit, self.receiver):
            raise ProtocolError("body", "evidence: header does not match the messages")
        if one.signed == two.signed:
            raise ProtocolError("body", "evidence: the two messages are the same")
        verify_envelope(keyring, one)  # STATE: the leaf, its path and the round's signature
        verify_envelope(keyring, two)

    def as_dict(self) -> dict[str, object]:
        """JSON-friendly summary (the envelopes in hex)."""
        return {"culprit": self.culprit, "round": self.round, "receiver": self.receiver,
                "first": self.first.hex(), "second": self.second.hex()}
