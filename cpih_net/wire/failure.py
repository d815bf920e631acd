"""A participant's notice that the run cannot be judged: its strategy plug-in failed.

A Byzantine agent process runs the scenario's strategy. When that strategy cannot be loaded,
raises, or returns something other than ``dim`` finite numbers, the adversary the scenario
describes is not running, and whatever the normal agents do afterwards says nothing about it:
the run must be judged *cannot judge* (exit code 2), not *pass*. The agent says so to the
orchestrator before it stops (``docs/protocol.md``, section *Failure notices*)::

    cpih/<run>/failed/<agent>     [signed: bin, signature: bin]
    signed = msgpack ["plugin-failure", run_id: str, agent: int, message: str]

``signature`` is the agent's Ed25519 signature of ``SIGNATURE_CONTEXT + signed`` (empty in
unsigned runs). ``signed`` is a four-element array whose first element is a string, so it can
never be mistaken for a message (a seven-element array starting with the version). A notice
can only ever make a run *cannot judge*, never *pass* or *fail*; in signed runs the
orchestrator takes it only from the agent it names, verified, so nobody else can stop a run's
verdict with one.

Examples
--------
>>> notice = FailureNotice("r1", 5, "adversary.strategy: 'x' raised in round 2: boom")
>>> FailureNotice.from_bytes(failure_key("r1", 5), notice.to_bytes(None), run_id="r1",
...                          n_agents=6, keyring=None) == notice
True
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import msgpack

from cpih_net.errors import ProtocolError
from cpih_net.wire.keys import PREFIX, parse_participant
from cpih_net.wire.messages import ORCHESTRATOR, check_run_id
from cpih_net.wire.signing import KeyRing, Signer

__all__ = ["FAILURE_TAG", "MAX_NOTICE_BYTES", "FailureNotice", "failure_key", "failure_pattern"]

#: The first element of a notice's signed array.
FAILURE_TAG: Final = "plugin-failure"
#: Largest notice accepted, in bytes (checked before any parsing); messages are cut to fit.
MAX_NOTICE_BYTES: Final = 2048
_MAX_TEXT: Final = 1000


def failure_key(run_id: str, agent: int) -> str:
    """Where ``agent`` puts its failure notice.

    >>> failure_key("r1", 3)
    'cpih/r1/failed/3'
    """
    return f"{PREFIX}/{check_run_id(run_id)}/failed/{agent}"


def failure_pattern(run_id: str) -> str:
    """Every failure key of the run."""
    return f"{PREFIX}/{check_run_id(run_id)}/failed/*"


@dataclass(frozen=True)
class FailureNotice:
    """Agent :attr:`agent` of run :attr:`run_id` could not run its strategy: :attr:`message`."""

    run_id: str
    agent: int
    message: str

    def _signed(self) -> bytes:
        text = " ".join(self.message.split())[:_MAX_TEXT]
        return bytes(msgpack.packb([FAILURE_TAG, self.run_id, self.agent, text],
                                   use_bin_type=True))

    def to_bytes(self, signer: Signer | None) -> bytes:
        """The wire form, signed by ``signer`` (who must be :attr:`agent`) when given."""
        signed = self._signed()
        if signer is not None and signer.participant != self.agent:
            raise ValueError(f"signer {signer.participant} cannot sign for agent {self.agent}")
        signature = b"" if signer is None else signer.sign(signed)
        return bytes(msgpack.packb([signed, signature], use_bin_type=True))

    @classmethod
    def from_bytes(cls, key: str, data: bytes, *, run_id: str, n_agents: int,
                   keyring: KeyRing | None) -> FailureNotice:
        """Parse and check a notice received on ``key``.

        Raises
        ------
        ProtocolError
            When it is too large, malformed, for another run, from a participant other than
            the one the key names or outside the run, or (with ``keyring``) not validly signed
            by that agent.
        """
        if len(data) > MAX_NOTICE_BYTES:
            raise ProtocolError("too-large", f"failure notice of {len(data)} bytes")
        chunks = str(key).split("/")
        if len(chunks) != 4 or chunks[0] != PREFIX or chunks[2] != "failed":
            raise ProtocolError("sender", f"key {key!r} is not a failure key")
        if chunks[1] != run_id:
            raise ProtocolError("run-id", f"key {key!r} belongs to another run")
        named = parse_participant(chunks[3])
        if named == ORCHESTRATOR or not 0 <= named < n_agents:
            raise ProtocolError("sender", f"key {key!r} names no agent of this run")
        try:
            outer = msgpack.unpackb(bytes(data), raw=False, use_list=True)
            if (not isinstance(outer, list) or len(outer) != 2
                    or not all(type(x) is bytes for x in outer)):
                raise ProtocolError("envelope", "a failure notice is [bin, bin]")
            inner = msgpack.unpackb(outer[0], raw=False, use_list=True)
        except ProtocolError:
            raise
        except Exception as exc:
            raise ProtocolError("msgpack", f"failure notice: {type(exc).__name__}") from None
        if (not isinstance(inner, list) or len(inner) != 4 or inner[0] != FAILURE_TAG
                or not isinstance(inner[1], str) or type(inner[2]) is not int
                or not isinstance(inner[3], str)):
            raise ProtocolError("body", "a failure notice is [tag, run id, agent, message]")
        if inner[1] != run_id:
            raise ProtocolError("run-id", "failure notice of another run")
        if inner[2] != named:
            raise ProtocolError("sender", f"failure notice of agent {inner[2]} on {key!r}")
        if keyring is not None:
            keyring.verify(named, outer[0], outer[1])
        return cls(run_id, named, inner[3])
