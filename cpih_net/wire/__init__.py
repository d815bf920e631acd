"""The wire protocol, independent of any transport: messages, key expressions, signatures.

``docs/protocol.md`` is the normative description.
"""

from cpih_net.wire.accept import Acceptor
from cpih_net.wire.links import LinkKeys
from cpih_net.wire.messages import (
    MAX_MESSAGE_BYTES,
    ORCHESTRATOR,
    PROTOCOL_VERSION,
    REASONS,
    Envelope,
    Kind,
    Message,
    ReportMessage,
    StateMessage,
    decode,
)
from cpih_net.wire.signing import KeyRing, Signer, generate_keys, seal

__all__ = [
    "MAX_MESSAGE_BYTES",
    "ORCHESTRATOR",
    "PROTOCOL_VERSION",
    "REASONS",
    "Acceptor",
    "Envelope",
    "KeyRing",
    "Kind",
    "LinkKeys",
    "Message",
    "ReportMessage",
    "Signer",
    "StateMessage",
    "decode",
    "generate_keys",
    "seal",
]
