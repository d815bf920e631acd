"""Starting and always stopping the processes of a run.

Every child is started in a new session, so it leads its own process group, and
:meth:`ProcessGroup.stop` can signal the child *and everything it started*: SIGTERM first,
SIGKILL after a grace period. Children are started with ``subprocess`` (never a plain ``fork``
of the launcher: a forked child of a process that opened a Zenoh session hangs in
``zenoh.open``), or, with ``preloaded=True``, forked from the group's *zygote*, a process that
has already imported the project (:mod:`orchestrator.zygote`: the same command, without the
0.65 CPU-s of imports per process). The zygote is started on first use and stopped last.
Use a :class:`ProcessGroup` as a context manager and nothing outlives it, whether the run ends
normally, fails, or is interrupted with Ctrl-C.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from orchestrator.zygote import ForkedProcess, Zygote, zygote_command, zygote_enabled

__all__ = ["Child", "ProcessGroup", "free_port", "python_command", "start_router"]


def python_command(*args: str) -> list[str]:
    """``[python, *args]`` with the running interpreter (the console script may not be on PATH)."""
    return [sys.executable, *args]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (callers retry if it is taken by then)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


@dataclass
class Child:
    """One started process."""

    name: str
    process: subprocess.Popen[bytes] | ForkedProcess
    log_path: Path | None

    @property
    def pid(self) -> int:
        return self.process.pid


class ProcessGroup:
    """Children of a run, each in its own process group; stopped together.

    Parameters
    ----------
    grace : float
        Seconds between SIGTERM and SIGKILL in :meth:`stop`.
    label : str
        Put in the zygote's command line, hence in every preloaded child's (use the run id, so
        the run's processes can be found by it).
    """

    def __init__(self, grace: float = 3.0, *, label: str = "") -> None:
        self.grace = grace
        self.label = label
        self.children: list[Child] = []
        self._lock = threading.Lock()
        self._zygote: Zygote | None = None
        self._zygote_lock = threading.Lock()

    def warm_up(self) -> None:
        """Start the zygote now (if preloaded children are forked), so it imports meanwhile."""
        if zygote_enabled():
            self.zygote()

    def zygote(self) -> Zygote:
        """The group's zygote, started on first use (a child of the group, stopped last)."""
        with self._zygote_lock:
            if self._zygote is None:
                process = subprocess.Popen(
                    zygote_command(self.label),
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                    start_new_session=True)
                self._zygote = Zygote(process)
            return self._zygote

    def start(self, name: str, argv: Sequence[str], *, log_path: Path | None = None,
              stdout: int | IO[bytes] | None = None, env: Mapping[str, str] | None = None,
              cwd: str | os.PathLike[str] | None = None,
              prefix: Sequence[str] = (), preloaded: bool = False) -> Child:
        """Start ``prefix + argv`` in a new process group; stderr goes to ``log_path``.

        ``prefix`` wraps the command, e.g. ``["ip", "netns", "exec", "ns1"]``. With
        ``preloaded``, a ``python -m MODULE ...`` command (:func:`python_command`) without
        prefix, environment or stdout is forked from the pre-loaded fork server instead
        (unless ``CPIH_FORKSERVER=0``).
        """
        if (preloaded and not prefix and env is None and stdout is None and len(argv) >= 3
                and argv[0] == sys.executable and argv[1] == "-m" and zygote_enabled()):
            if log_path is not None:
                log_path.parent.mkdir(parents=True, exist_ok=True)
            forked = self.zygote().start(argv[2], argv[3:], log_path=log_path, cwd=cwd)
            child = Child(name, forked, log_path)
            with self._lock:
                self.children.append(child)
            return child
        err: int | IO[bytes] = subprocess.DEVNULL
        if log_path is not None:
            log_path.parent.mkdir(parents=True, exist_ok=True)
            err = log_path.open("ab")
        try:
            process = subprocess.Popen(
                [*prefix, *argv], stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL if stdout is None else stdout, stderr=err,
                start_new_session=True, env=None if env is None else dict(env), cwd=cwd)
        finally:
            if not isinstance(err, int):
                err.close()  # the child holds its own descriptor
        child = Child(name, process, log_path)
        with self._lock:
            self.children.append(child)
        return child

    def stop(self) -> None:
        """SIGTERM every child's process group, then SIGKILL whatever is left; reap all."""
        with self._lock:
            children = list(self.children)
        for child in children:
            _signal_group(child.process, signal.SIGTERM)
        deadline = time.monotonic() + self.grace
        for child in children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(max(0.0, deadline - time.monotonic()))
        for child in children:
            # also after a clean exit: grandchildren may remain in the group
            _signal_group(child.process, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(5.0)
        with self._zygote_lock:  # last: it reports its children's exit codes until here
            zygote, self._zygote, self._zygote_child = self._zygote, None, None
        if zygote is not None:
            _signal_group(zygote.process, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                zygote.process.wait(5.0)
            for pipe in (zygote.process.stdin, zygote.process.stdout):
                with contextlib.suppress(OSError):
                    if pipe is not None:
                        pipe.close()

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _signal_group(process: subprocess.Popen[bytes] | ForkedProcess, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, sig)  # start_new_session: pgid == pid


def start_router(group: ProcessGroup, *, host: str = "127.0.0.1", port: int | None = None,
                 log_path: Path | None = None, attempts: int = 5, timeout: float = 20.0,
                 prefix: Sequence[str] = (), config: Path | None = None) -> tuple[Child, str]:
    """Start ``python -m cpih_net.net.router`` and wait for its ``READY`` line.

    ``config`` is a Zenoh router configuration to start from (e.g. access control,
    :mod:`orchestrator.acl`); its listen endpoints are replaced by the one chosen here. The
    router is told this process's id (``--parent``) and exits when this process is gone, even
    if it was killed without running :meth:`ProcessGroup.stop`.

    Returns
    -------
    (Child, str)
        The router process and the endpoint clients connect to.

    Raises
    ------
    RuntimeError
        If no router came up after ``attempts`` tries (each on a fresh free port unless
        ``port`` is given).
    """
    last = ""
    for _ in range(attempts):
        endpoint = f"tcp/{host}:{port if port is not None else free_port(host)}"
        extra = ["--config", str(config)] if config is not None else []
        child = group.start("router", python_command("-m", "cpih_net.net.router",
                                                     "--listen", endpoint, *extra,
                                                     "--parent", str(os.getpid())),
                            log_path=log_path, stdout=subprocess.PIPE, prefix=prefix)
        assert child.process.stdout is not None
        line = _readline_with_timeout(child.process.stdout, timeout)
        if line.startswith(b"READY"):
            child.process.stdout.close()  # the router prints nothing else
            return child, endpoint
        child.process.wait(timeout)
        last = f"exit code {child.process.returncode}"
    raise RuntimeError(f"could not start a Zenoh router on {host} ({last})")


def _readline_with_timeout(stream: IO[bytes], timeout: float) -> bytes:
    result: list[bytes] = []
    reader = threading.Thread(target=lambda: result.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    return result[0] if result else b""
