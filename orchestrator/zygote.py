"""Starting agent processes fast: forked from a pre-loaded *zygote*, not exec'ed from scratch.

An agent process spends about 0.65 CPU-seconds importing numpy, scipy, zenoh, cryptography and
the project before it does anything; twenty of them on two cores took about 13 s to reach the
first round. The zygote, ``python -m agents.zygote --label LABEL`` (started here with
``subprocess``, like any agent command: the orchestrator package never imports ``agents``),
imports those modules once and then forks one child per request. Each child is still its own
OS process, in its own session and process group, with its own Zenoh session (opened after the
fork), stdin and stdout on ``/dev/null``, stderr appended to its log file, and the same command
line it would have had: it runs ``python -m MODULE ARGS...`` with :mod:`runpy`. A child's
``/proc/PID/cmdline`` is the zygote's, which carries the label (``cpih run`` and the benchmark
use the run id), so a run's processes are still found by their command line.

:class:`ForkedProcess` gives a child the part of the :class:`subprocess.Popen` interface the
launchers use (``pid``, ``poll``, ``wait``, ``returncode``, ``send_signal``), so
:class:`orchestrator.launcher.ProcessGroup` stops forked children like any other, and stops the
zygote last. The zygote's wire protocol is in :mod:`agents.zygote`. Set ``CPIH_ZYGOTE=0`` in
the environment to start every process with ``subprocess`` instead.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO

__all__ = ["ForkedProcess", "Zygote", "zygote_command", "zygote_enabled"]


def zygote_enabled() -> bool:
    """Whether preloaded children are forked from a zygote (``CPIH_ZYGOTE`` is not ``0``)."""
    return os.environ.get("CPIH_ZYGOTE", "1") != "0" and hasattr(os, "fork")


def zygote_command(label: str) -> list[str]:
    """The zygote's command line (``label`` shows in every child's ``/proc/PID/cmdline``)."""
    return [sys.executable, "-m", "agents.zygote", "--label", label or "-"]


class ForkedProcess:
    """A child of a zygote, with the :class:`subprocess.Popen` methods the launchers use."""

    stdout: IO[bytes] | None = None

    def __init__(self, zygote: Zygote, pid: int, args: Sequence[str]) -> None:
        self._zygote = zygote
        self.pid = pid
        self.args = list(args)

    @property
    def returncode(self) -> int | None:
        return self._zygote.exit_code(self.pid)

    def poll(self) -> int | None:
        """The exit code (negative: killed by that signal), or ``None`` while it runs."""
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the exit code; :class:`subprocess.TimeoutExpired` after ``timeout``."""
        code = self._zygote.wait(self.pid, timeout)
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)


class Zygote:
    """Talks to one running zygote process (started by the caller with stdin and stdout pipes).

    Parameters
    ----------
    process : subprocess.Popen
        :func:`zygote_command` started with ``stdin=PIPE, stdout=PIPE``.
    timeout : float
        How long to wait for the zygote to be ready (its imports) and for each fork.
    """

    def __init__(self, process: subprocess.Popen[bytes], timeout: float = 60.0) -> None:
        self.process = process
        self.timeout = timeout
        self._cond = threading.Condition()
        self._started: list[int] = []
        self._codes: dict[int, int] = {}
        self._ready = False
        self._gone = False
        self._send = threading.Lock()
        self._reader = threading.Thread(target=self._read, name="zygote-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for raw in self.process.stdout:
            with contextlib.suppress(ValueError):
                msg = json.loads(raw)
                with self._cond:
                    if "ready" in msg:
                        self._ready = True
                    elif "started" in msg:
                        self._started.append(int(msg["started"]))
                    elif "exited" in msg:
                        self._codes[int(msg["exited"])] = int(msg["code"])
                    self._cond.notify_all()
        with self._cond:
            self._gone = True
            self._cond.notify_all()

    def start(self, module: str, args: Sequence[str], *, log_path: Path | None = None,
              cwd: str | os.PathLike[str] | None = None) -> ForkedProcess:
        """Fork a child running ``python -m module *args``; stderr appended to ``log_path``.

        Raises
        ------
        RuntimeError
            If the zygote is gone or does not answer in time.
        """
        request = {"module": module, "args": list(args),
                   "log": None if log_path is None else str(log_path),
                   "cwd": None if cwd is None else str(cwd)}
        with self._send:  # one request at a time: answers come in order
            with self._cond:
                if not self._cond.wait_for(lambda: self._ready or self._gone, self.timeout) \
                        or self._gone:
                    raise RuntimeError("the zygote is not running")
                before = len(self._started)
            assert self.process.stdin is not None
            try:
                self.process.stdin.write((json.dumps(request) + "\n").encode())
                self.process.stdin.flush()
            except OSError as exc:
                raise RuntimeError(f"the zygote is not running: {exc}") from exc
            with self._cond:
                if not self._cond.wait_for(lambda: len(self._started) > before or self._gone,
                                           self.timeout) or len(self._started) <= before:
                    raise RuntimeError("the zygote did not fork")
                pid = self._started[before]
        return ForkedProcess(self, pid, [sys.executable, "-m", module, *args])

    def exit_code(self, pid: int) -> int | None:
        with self._cond:
            if pid in self._codes:
                return self._codes[pid]
            gone = self._gone
        if gone and not _alive(pid):  # the zygote died: the child was reparented and reaped
            return -signal.SIGKILL
        return None

    def wait(self, pid: int, timeout: float | None) -> int | None:
        with self._cond:
            self._cond.wait_for(lambda: pid in self._codes or self._gone, timeout)
        if self._gone:  # poll the orphan until it is gone (bounded by timeout)
            deadline = None if timeout is None else time.monotonic() + timeout
            while self.exit_code(pid) is None:
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                time.sleep(0.02)
        return self.exit_code(pid)

    def close(self) -> None:
        """Close the zygote's stdin: it exits (its children are left to the process group)."""
        with contextlib.suppress(OSError):
            if self.process.stdin is not None:
                self.process.stdin.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    with contextlib.suppress(OSError):  # a zombie is not alive
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    return True
