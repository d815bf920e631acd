"""The agent zygote: one process that imports the agent's modules once, then forks agents.

``python -m agents.zygote --label LABEL`` is started by the launcher
(:class:`orchestrator.launcher.ProcessGroup`, through :class:`orchestrator.zygote.Zygote`),
which the rationale and the wire protocol are described with. In short: an agent process spends
about 0.65 CPU-seconds on imports before it does anything; forked from this process, which did
them once, it does not. Every child is still its own OS process, in its own session and process
group, with stdin and stdout on ``/dev/null``, stderr appended to its log file, and runs
``python -m MODULE ARGS...`` with :mod:`runpy`, exactly what ``subprocess`` would have run; it
opens its own Zenoh session after the fork. The zygote imports ``zenoh`` but never opens a
session (a child forked from a process with an open session hangs in ``zenoh.open``; after a
mere ``import zenoh`` it was measured to work).

Protocol (one JSON object per line): on stdin ``{"module": M, "args": [...], "log": PATH|null,
"cwd": DIR|null}``; on stdout ``{"ready": PID}`` once the imports are done, ``{"started": PID}``
in answer to each request, and ``{"exited": PID, "code": C}`` whenever a child ends (``C`` as
:attr:`subprocess.Popen.returncode`: negative for a signal). It ignores SIGTERM and SIGINT (so
it outlives its children long enough to report their exit codes) and exits when its stdin
closes.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import json
import os
import select
import signal
import sys
from collections.abc import Sequence
from typing import Any

__all__ = ["PRELOAD", "main"]

#: What the zygote imports once: what ``cpih agent`` needs.
PRELOAD: tuple[str, ...] = (
    "numpy", "scipy.spatial", "scipy.optimize", "scipy.linalg", "msgpack", "zenoh",
    "cryptography.hazmat.primitives.asymmetric.ed25519", "asyncio", "logging", "runpy",
    "cpih_net", "cpih_net.cli", "cpih_net.sim.engine", "cpih_net.sim.faults",
    "cpih_net.sim.scenario", "cpih_net.net.config", "cpih_net.net.options",
    "cpih_net.net.barrier", "cpih_net.net.bridge", "cpih_net.net.faults", "cpih_net.net.recovery",
    "cpih_net.wire.accept", "cpih_net.wire.evidence", "cpih_net.wire.links",
    "cpih_net.wire.signing", "cryptography.hazmat.primitives.asymmetric.x25519",
    "agents.cli", "agents.runtime", "agents.behaviour", "agents.faults", "agents.recovery",
)


def _child(request: dict[str, Any], wakeup: tuple[int, int]) -> None:
    """In the forked child: detach, stdio like ``subprocess``, then ``python -m``; never returns."""
    code: Any = 1
    try:
        signal.set_wakeup_fd(-1)
        for fd in wakeup:
            os.close(fd)
        os.setsid()  # its own session and process group, like start_new_session=True
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        null = os.open(os.devnull, os.O_RDWR)
        log = request.get("log")
        err = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644) if log else null
        os.dup2(null, 0)
        os.dup2(null, 1)
        os.dup2(err, 2)
        for fd in {null, err}:
            os.close(fd)
        if request.get("cwd"):
            os.chdir(request["cwd"])
        import runpy

        sys.argv = [request["module"], *request["args"]]
        try:
            runpy.run_module(request["module"], run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exc:
            code = exc.code
        except BaseException:
            import traceback

            traceback.print_exc()
            code = 1
    finally:
        with contextlib.suppress(BaseException):
            import logging

            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
        if code is None:
            code = 0
        elif not isinstance(code, int):
            with contextlib.suppress(BaseException):
                print(code, file=sys.stderr, flush=True)
            code = 1
        os._exit(code & 0xFF)


def _serve(preload: Sequence[str]) -> int:
    for name in preload:
        with contextlib.suppress(Exception):  # the child imports what it needs itself
            importlib.import_module(name)
    # what was imported stays: out of the collector's way (cheaper collections in every
    # child, and its pages are not written by the collector, so they stay shared)
    gc.collect()
    gc.freeze()
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    out = sys.stdout
    stdin = sys.stdin.buffer
    children: set[int] = set()
    buffer = b""

    def say(obj: dict[str, Any]) -> None:
        out.write(json.dumps(obj) + "\n")
        out.flush()

    def reap() -> None:
        for pid in list(children):
            with contextlib.suppress(ChildProcessError):
                done, status = os.waitpid(pid, os.WNOHANG)
                if done:
                    children.discard(pid)
                    say({"exited": pid, "code": os.waitstatus_to_exitcode(status)})

    say({"ready": os.getpid()})
    while True:
        ready, _, _ = select.select([stdin, wake_r], [], [])
        if wake_r in ready:
            with contextlib.suppress(BlockingIOError):
                while os.read(wake_r, 512):
                    pass
        reap()
        if stdin not in ready:
            continue
        chunk = os.read(stdin.fileno(), 65536)
        if not chunk:
            return 0  # the launcher is gone; its ProcessGroup takes care of the children
        buffer += chunk
        while b"\n" in buffer:
            line, buffer = buffer.split(b"\n", 1)
            if not line.strip():
                continue
            request = json.loads(line)
            out.flush()
            pid = os.fork()
            if pid == 0:
                _child(request, (wake_r, wake_w))
            children.add(pid)
            say({"started": pid})


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m orchestrator.zygote --label LABEL``: serve fork requests on stdin."""
    parser = argparse.ArgumentParser(prog="python -m agents.zygote")
    parser.add_argument("--label", default="", help="shows in the command line of every child")
    parser.add_argument("--preload", action="append", default=None, metavar="MODULE",
                        help="a module to import once (repeatable; default: the agent's)")
    args = parser.parse_args(argv)
    return _serve(args.preload or PRELOAD)


if __name__ == "__main__":
    sys.exit(main())
