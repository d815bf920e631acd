"""Fixtures for runtime tests: real routers, real sessions, real processes, nothing left behind."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from cpih_net.net.config import SessionSettings, open_session
from orchestrator.launcher import ProcessGroup, start_router

HERE = Path(__file__).resolve().parent
PLACEHOLDER = HERE / "placeholder_agent.py"


def _descendants(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        with contextlib.suppress(OSError):
            stat = Path(f"/proc/{entry}/stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(entry))
    found: set[int] = set()
    todo = [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _live(pids: set[int]) -> set[int]:
    alive = set()
    for pid in pids:
        with contextlib.suppress(OSError):
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            if state != "Z":
                alive.add(pid)
    return alive


@pytest.fixture
def group() -> Iterator[ProcessGroup]:
    """A process group stopped at teardown; the test fails if any of its processes survive."""
    pg = ProcessGroup(grace=3.0)
    try:
        yield pg
    finally:
        pg.stop()
        leftovers = _live({c.pid for c in pg.children})
        assert not leftovers, f"processes left behind: {sorted(leftovers)}"


@pytest.fixture
def no_leaks() -> Iterator[None]:
    """Fail if the test leaves child processes of this interpreter behind."""
    before = _descendants(os.getpid())
    yield
    after = _live(_descendants(os.getpid()) - before)
    assert not after, f"processes left behind: {sorted(after)}"


@pytest.fixture
def router(group: ProcessGroup, tmp_path: Path) -> str:
    """A fresh Python Zenoh router on loopback; returns its endpoint."""
    _, endpoint = start_router(group, log_path=tmp_path / "router.log")
    return endpoint


@pytest.fixture
def sessions(router: str) -> Iterator[Callable[[], zenoh.Session]]:
    """Open client sessions to :func:`router`; all are closed at teardown."""
    opened: list[zenoh.Session] = []

    def make() -> zenoh.Session:
        session = open_session(SessionSettings(connect=(router,), connect_timeout_ms=5000))
        opened.append(session)
        return session

    try:
        yield make
    finally:
        for session in opened:
            session.close()
