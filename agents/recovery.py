"""Recovery of a crashed agent: its checkpoint of ``(round, state, memory)`` after every round.

A :class:`Checkpoint` is written after every update (to a temporary file, fsynced and renamed:
a crash leaves either the old or the new checkpoint, never half of one); an agent restarted
with ``--rejoin`` reads it back (:func:`read_checkpoint`) and goes on with the state, and the
rule's per-agent memory, it had (:func:`cpih_net.sim.step.guarded_steps`; the memory must be a
JSON value: numbers, strings, lists and tables).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Checkpoint", "Resume", "read_checkpoint"]


class Resume(NamedTuple):
    """What a checkpoint holds: the last round done, the state after it, the rule's memory."""

    round: int
    state: tuple[float, ...]
    memory: Any = None


class Checkpoint:
    """Where an agent persists ``(round, state)`` after each round.

    Parameters
    ----------
    path : path-like
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def write(self, round_: int, state: Sequence[float], memory: Any = None) -> None:
        """Atomically replace the checkpoint with ``(round_, state, memory)``."""
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        doc: dict[str, Any] = {"round": round_, "state": [float(x) for x in state]}
        if memory is not None:  # a JSON value, or an object that says how to be one
            doc["memory"] = memory.to_json() if callable(getattr(memory, "to_json", None)) \
                else memory
        data = json.dumps(doc)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)


def read_checkpoint(path: str | os.PathLike[str]) -> Resume | None:
    """``(round, state, memory)`` from a checkpoint file, or ``None`` if there is none (or it
    is bad)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        round_ = int(doc["round"])
        state = tuple(float(x) for x in doc["state"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if round_ < 0 or not state or not all(np.isfinite(state)):
        return None
    return Resume(round_, state, doc.get("memory"))
