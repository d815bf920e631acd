"""Key expressions of a run, and the run id.

All keys of one run live under ``cpih/<run_id>/``::

    cpih/<run>/state/<sender>/<receiver>     STATE messages, one key per ordered pair of agents
    cpih/<run>/report/<sender>               REPORT messages, agent -> orchestrator
    cpih/<run>/barrier/<round>/<participant> liveliness token: participant is ready for round
    cpih/<run>/alive/<participant>           liveliness token: participant's session is up
    cpih/<run>/control/<participant>         put: signed CONTROL messages (join, open, abort,
                                             leave); the orchestrator's is also a queryable
    cpih/<run>/control/abort                 liveliness token: only ever a (forged) hint

``<participant>`` is an agent id in decimal, or ``orchestrator``. A distinct key per (sender,
receiver) makes equivocation possible (a Byzantine sender can tell each receiver something
else) and visible to an access-control layer (a router can restrict each agent to publishing
under ``state/<own id>/*``).
"""

from __future__ import annotations

import secrets
from typing import Final

from cpih_net.errors import ProtocolError
from cpih_net.wire.messages import MAX_AGENTS, MAX_ROUND, ORCHESTRATOR, check_run_id
from cpih_net.wire.signing import participant_name

__all__ = [
    "PREFIX",
    "abort_key",
    "alive_key",
    "alive_pattern",
    "barrier_key",
    "barrier_pattern",
    "control_key",
    "control_pattern",
    "leader_barrier_pattern",
    "new_run_id",
    "parse_control_key",
    "parse_participant",
    "parse_round_key",
    "parse_sender_key",
    "report_key",
    "report_pattern",
    "round_barrier_pattern",
    "state_inbox",
    "state_key",
]

PREFIX: Final = "cpih"


def new_run_id(label: str = "run") -> str:
    """A fresh run id: ``label`` (sanitised, at most 40 characters) and 12 random hex digits.

    Examples
    --------
    >>> rid = new_run_id("paper six")
    >>> rid.startswith("paper-six-") and len(rid) == len("paper-six-") + 12
    True
    """
    clean = "".join(c if c.isalnum() or c in "_-" else "-" for c in label)[:40] or "run"
    return check_run_id(f"{clean}-{secrets.token_hex(6)}")


def _base(run_id: str) -> str:
    return f"{PREFIX}/{check_run_id(run_id)}"


def state_key(run_id: str, sender: int, receiver: int) -> str:
    """The key on which ``sender`` publishes its STATE messages for ``receiver``.

    >>> state_key("r1", 3, 0)
    'cpih/r1/state/3/0'
    """
    return f"{_base(run_id)}/state/{sender}/{receiver}"


def state_inbox(run_id: str, receiver: int) -> str:
    """The key expression matching every STATE message addressed to ``receiver``."""
    return f"{_base(run_id)}/state/*/{receiver}"


def report_key(run_id: str, sender: int) -> str:
    """The key on which agent ``sender`` publishes its REPORT messages."""
    return f"{_base(run_id)}/report/{sender}"


def report_pattern(run_id: str) -> str:
    """The key expression matching every REPORT message of the run."""
    return f"{_base(run_id)}/report/*"


def barrier_key(run_id: str, round_: int, participant: int) -> str:
    """The liveliness token ``participant`` declares when it is ready for ``round_``.

    >>> barrier_key("r1", 4, -1)
    'cpih/r1/barrier/4/orchestrator'
    """
    return f"{_base(run_id)}/barrier/{round_}/{participant_name(participant)}"


def barrier_pattern(run_id: str) -> str:
    """The key expression matching every barrier token of the run."""
    return f"{_base(run_id)}/barrier/*/*"


def leader_barrier_pattern(run_id: str) -> str:
    """The key expression matching the orchestrator's barrier tokens (what agents wait for).

    >>> leader_barrier_pattern("r1")
    'cpih/r1/barrier/*/orchestrator'
    """
    return f"{_base(run_id)}/barrier/*/orchestrator"


def round_barrier_pattern(run_id: str, round_: int) -> str:
    """The key expression matching every participant's barrier token of one round.

    >>> round_barrier_pattern("r1", 9)
    'cpih/r1/barrier/9/*'
    """
    return f"{_base(run_id)}/barrier/{int(round_)}/*"


def alive_key(run_id: str, participant: int) -> str:
    """The liveliness token a participant holds while its session is up."""
    return f"{_base(run_id)}/alive/{participant_name(participant)}"


def alive_pattern(run_id: str) -> str:
    """The key expression matching every alive token of the run."""
    return f"{_base(run_id)}/alive/*"


def abort_key(run_id: str) -> str:
    """The liveliness token the orchestrator declares to stop the run."""
    return f"{_base(run_id)}/control/abort"


def control_key(run_id: str, participant: int) -> str:
    """The key of ``participant``'s signed CONTROL messages (and the orchestrator's cache).

    >>> control_key("r1", -1)
    'cpih/r1/control/orchestrator'
    """
    return f"{_base(run_id)}/control/{participant_name(participant)}"


def control_pattern(run_id: str) -> str:
    """The key expression matching every participant's CONTROL messages."""
    return f"{_base(run_id)}/control/*"


def parse_control_key(key: str, run_id: str) -> int:
    """The participant whose CONTROL key ``key`` is.

    >>> parse_control_key("cpih/r1/control/orchestrator", "r1")
    -1
    """
    return parse_participant(_split(key, run_id, "control", 1)[0])


def parse_participant(chunk: str) -> int:
    """Parse a participant chunk (``"12"`` or ``"orchestrator"``).

    Raises
    ------
    ProtocolError
        ``reason="sender"`` if the chunk is neither.
    """
    if chunk == "orchestrator":
        return ORCHESTRATOR
    # ASCII digits only: "²".isdigit() holds, and int("²") raises ValueError
    if not (chunk.isascii() and chunk.isdigit()) or len(chunk) > 5 or int(chunk) >= MAX_AGENTS or (
            len(chunk) > 1 and chunk[0] == "0"):
        raise ProtocolError("sender", f"bad participant {chunk!r} in key expression")
    return int(chunk)


def _split(key: str, run_id: str, section: str, parts: int) -> list[str]:
    chunks = str(key).split("/")
    if (len(chunks) != 3 + parts or chunks[0] != PREFIX or chunks[2] != section):
        raise ProtocolError("sender", f"key {key!r} is not a {section} key")
    if chunks[1] != run_id:
        raise ProtocolError("run-id", f"key {key!r} belongs to another run")
    return chunks[3:]


def parse_sender_key(key: str, run_id: str, section: str) -> int:
    """The sender named by a ``state`` or ``report`` key of run ``run_id``.

    >>> parse_sender_key("cpih/r1/state/3/0", "r1", "state")
    3
    """
    parts = 2 if section == "state" else 1
    sender = parse_participant(_split(key, run_id, section, parts)[0])
    if sender == ORCHESTRATOR:
        raise ProtocolError("sender", f"key {key!r}: the orchestrator sends no {section} messages")
    return sender


def parse_round_key(key: str, run_id: str) -> tuple[int, int]:
    """``(round, participant)`` of a barrier token key of run ``run_id``.

    >>> parse_round_key("cpih/r1/barrier/7/orchestrator", "r1")
    (7, -1)
    """
    round_chunk, who = _split(key, run_id, "barrier", 2)
    if (not (round_chunk.isascii() and round_chunk.isdigit()) or len(round_chunk) > 10
            or int(round_chunk) > MAX_ROUND):
        raise ProtocolError("round", f"bad round in barrier key {key!r}")
    return int(round_chunk), parse_participant(who)
