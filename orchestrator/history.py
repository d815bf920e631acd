"""The run's history: append-only JSON lines, fsynced record by record.

The orchestrator appends one ``round`` record per closed round to ``history.jsonl`` in the
results directory, and the harness appends one ``fault`` record per fault action to
``faults.jsonl`` (two files, so the two processes never write to the same one). Each record is
one line, written with a single ``write`` and followed by ``fsync``, so after a crash the file
holds every record that was completely written, and at worst a truncated last line, which
:func:`read_history` skips and reports.

Record types
------------
``{"type": "run", "run_id", "agents", "dim", "rounds", "normal", "x0"}``
    First line of ``history.jsonl``.
``{"type": "round", "round", "states", "reported", "missing", "down", "recovered", "empty"}``
    One closed round: every agent's state after it (as far as known), who reported, whose
    report never came (``missing``), who was known to be down (liveliness), whose report was
    fetched from its cache after the fact (``recovered``), whose rule found no point.
``{"type": "resume", "at_round"}``
    A restarted orchestrator took over after ``at_round``.
``{"type": "fault", "round", "kind", "action", "targets", "detail", "t"}``
    In ``faults.jsonl``: a fault action (``inject``, ``heal``, ``skip`` with the reason).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["HistoryReader", "JsonlWriter", "RunHistory", "read_history"]


class JsonlWriter:
    """Append JSON records to a file, one line each, fsynced after every record.

    Parameters
    ----------
    path : path-like
        Created if missing; never truncated.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        # a truncated last line from a crash: start on a fresh line
        if self.path.stat().st_size:
            with self.path.open("rb") as fh:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    os.write(self._fd, b"\n")

    def append(self, record: dict[str, Any]) -> None:
        """Write one record and fsync it."""
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        os.write(self._fd, line.encode("utf-8"))
        os.fsync(self._fd)

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> JsonlWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _lines(path: Path) -> Iterator[tuple[int, dict[str, Any] | None]]:
    if not path.exists():
        return
    with path.open("rb") as fh:
        for number, raw in enumerate(fh, start=1):
            try:
                record = json.loads(raw)
            except ValueError:
                yield number, None
                continue
            yield number, record if isinstance(record, dict) else None


@dataclass
class RunHistory:
    """What a history file says about a run.

    Attributes
    ----------
    header : dict or None
        The ``run`` record.
    rounds : dict of int to dict
        The last ``round`` record of every round.
    faults : list of dict
        The ``fault`` records (from ``faults.jsonl``).
    resumes : list of int
        Rounds after which a restarted orchestrator took over.
    bad_lines : list of int
        Lines that could not be parsed (a record cut by a crash).
    """

    header: dict[str, Any] | None = None
    rounds: dict[int, dict[str, Any]] = field(default_factory=dict)
    faults: list[dict[str, Any]] = field(default_factory=list)
    resumes: list[int] = field(default_factory=list)
    bad_lines: list[int] = field(default_factory=list)

    @property
    def last_round(self) -> int:
        """The highest round closed and persisted (0: none)."""
        return max(self.rounds, default=0)

    def contiguous(self) -> bool:
        """Every round from 1 to :attr:`last_round` is present."""
        return set(self.rounds) == set(range(1, self.last_round + 1))


def read_history(out_dir: str | os.PathLike[str]) -> RunHistory:
    """Read ``history.jsonl`` and ``faults.jsonl`` of a results directory."""
    out = Path(out_dir)
    history = RunHistory()
    for number, record in _lines(out / "history.jsonl"):
        if record is None:
            history.bad_lines.append(number)
        elif record.get("type") == "run":
            history.header = record
        elif record.get("type") == "round" and isinstance(record.get("round"), int):
            history.rounds[record["round"]] = record
        elif record.get("type") == "resume":
            history.resumes.append(int(record.get("at_round", 0)))
    history.faults = [r for _, r in _lines(out / "faults.jsonl") if r is not None]
    return history


HistoryReader = read_history
