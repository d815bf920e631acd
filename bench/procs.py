"""Processes of a run, read from ``/proc``: who they are and what they hold (Linux only)."""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

__all__ = ["descendants", "maps_mention", "measure", "role_of"]


def descendants(root: int) -> list[int]:
    """Every descendant of ``root`` (from /proc's parent links)."""
    parents: dict[int, list[int]] = defaultdict(list)
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", encoding="ascii", errors="replace") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            parents[int(fields[1])].append(int(entry))
        except (OSError, IndexError, ValueError):
            continue
    out: list[int] = []
    todo = [root]
    while todo:
        pid = todo.pop()
        for child in parents.get(pid, []):
            out.append(child)
            todo.append(child)
    return out


def role_of(pid: int) -> str | None:
    """``router``, ``orchestrator``, ``agent-<i>``: every process of ``cpih run`` writes its
    stderr to ``logs/<role>.log`` (forked agents share the zygote's command line, not its log)."""
    try:
        target = os.readlink(f"/proc/{pid}/fd/2")
    except OSError:
        return None
    name = Path(target).name
    return name.removesuffix(".log") if name.endswith(".log") else None


def measure(pid: int) -> tuple[float, int, int] | None:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
        rss = int(fields["VmRSS"].split()[0]) / 1024
        threads = int(fields["Threads"])
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, KeyError, ValueError):
        return None
    return rss, fds, threads


def maps_mention(pid: int, needle: str) -> bool:
    """Whether a file whose path contains ``needle`` is mapped into process ``pid``."""
    try:
        with open(f"/proc/{pid}/maps", encoding="ascii", errors="replace") as fh:
            return any(needle in line for line in fh)
    except OSError:
        return False
