"""The run's history: append-only JSON lines, fsynced record by record.

The orchestrator appends one ``round`` record per closed round to ``history.jsonl`` in the
results directory, and the harness appends one ``fault`` record per fault action to
``faults.jsonl`` (two files, so the two processes never write to the same one). Each record is
one line, written with a single ``write`` and followed by ``fsync``, so after a crash the file
holds every record that was completely written, and at worst a truncated last line, which
:func:`read_history` skips and reports. The orchestrator's writer fsyncs on a background
thread (``background_sync=True``): the ``write`` itself is done before :meth:`JsonlWriter.append`
returns, so a crashed *process* loses nothing, and the fsync that protects against a crashed
*machine* follows within milliseconds without stalling the round loop (an fsync took up to 4 ms
on the shared test machine).

Record types
------------
``{"type": "run", "run_id", "agents", "dim", "rounds", "normal", "x0"}``
    First line of ``history.jsonl``.
``{"type": "round", "round", "states", "reported", "missing", "down", "recovered", "empty",
"rejected", "rejected_by_orchestrator"}``
    One closed round: every agent's state after it (as far as known), who reported, whose
    report never came (``missing``), who was known to be down (liveliness), whose report was
    fetched from its cache after the fact (``recovered``), whose rule found no point, and the
    cumulative counts of rejected messages by reason (per reporting agent, and the
    orchestrator's own).
``{"type": "resume", "at_round"}``
    A restarted orchestrator took over after ``at_round``.
``{"type": "fault", "round", "kind", "action", "targets", "detail", "t"}``
    In ``faults.jsonl``: a fault action (``inject``, ``heal``, ``skip`` with the reason).
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["JsonlWriter", "RunHistory", "read_history"]


class JsonlWriter:
    """Append JSON records to a file, one line each, fsynced after every record.

    Parameters
    ----------
    path : path-like
        Created if missing; never truncated.
    background_sync : bool
        Fsync on a background thread (coalescing records written meanwhile) instead of
        before :meth:`append` returns; :meth:`close` waits for the last fsync.
    """

    def __init__(self, path: str | os.PathLike[str], *, background_sync: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        # a truncated last line from a crash: start on a fresh line
        if self.path.stat().st_size:
            with self.path.open("rb") as fh:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    os.write(self._fd, b"\n")
        self._dirty = threading.Event()
        self._closing = False
        self._syncer: threading.Thread | None = None
        if background_sync:
            self._syncer = threading.Thread(target=self._sync_loop, name="jsonl-fsync",
                                            daemon=True)
            self._syncer.start()

    def _sync_loop(self) -> None:
        while True:
            self._dirty.wait()
            self._dirty.clear()
            fd = self._fd
            if fd >= 0:
                with contextlib.suppress(OSError):  # closed meanwhile: close() synced it
                    os.fsync(fd)
            if self._closing:
                return

    def append(self, record: dict[str, Any]) -> None:
        """Write one record and fsync it (or have it fsynced, with ``background_sync``)."""
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        os.write(self._fd, line.encode("utf-8"))
        if self._syncer is None:
            os.fsync(self._fd)
        else:
            self._dirty.set()

    def close(self) -> None:
        """Fsync and close the file (idempotent)."""
        if self._syncer is not None:
            self._closing = True
            self._dirty.set()
            self._syncer.join()
            self._syncer = None
        if self._fd >= 0:
            os.fsync(self._fd)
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

