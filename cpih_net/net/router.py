"""A Zenoh router as a plain Python process: ``python -m cpih_net.net.router --listen EP``.

Routing runs on Zenoh's own threads; the main thread only waits for SIGTERM or SIGINT and then
closes the session. Once the session is open the process prints one line ``READY <endpoint>``
on stdout (and flushes), which is what launchers wait for. Exit code 0 after a signal, 3 when
the endpoint cannot be bound (for example the port is taken), 2 on bad arguments or an
unreadable configuration. ``cpih router`` is the same program.

``--parent PID`` ties the router to the process that started it: once that process is gone
(``cpih run`` killed with SIGKILL, which leaves it no chance to stop its children), the router
sees itself adopted by another process within half a second and exits with code 0, instead of
holding its port for ever. Deployments that start routers on their own (compose, systemd) do
not pass it.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

from cpih_net.net.config import SessionSettings, build_config

__all__ = ["configure", "main", "run"]

EXIT_BIND_FAILED = 3


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare the router's arguments (``cpih router`` and ``python -m cpih_net.net.router``)."""
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; "
                             "default: the config file's listen endpoints)")
    parser.add_argument("--config", metavar="FILE",
                        help="a Zenoh json5 config to start from (a deployment bundle's "
                             "zenoh/router.json5: access control, TLS, router links)")
    parser.add_argument("--parent", type=int, default=None, metavar="PID",
                        help="exit once the process PID (the launcher) is no longer this "
                             "router's parent")


def run(args: argparse.Namespace) -> int:
    """Run a router until SIGTERM/SIGINT; see the module docstring for the exit codes."""
    if not args.listen and not args.config:
        print("router: error: give --listen ENDPOINT or --config FILE", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    import zenoh  # after the handlers: a signal during the import is not lost

    # Zenoh's own log (refused logins, TLS handshakes) goes to stderr: errors by default,
    # more with RUST_LOG=warn or RUST_LOG=info
    zenoh.init_log_from_env_or("error")

    from cpih_net.errors import InvalidInputError

    where = args.listen or f"the endpoints of {args.config}"
    try:
        settings = SessionSettings(mode="router", listen=args.listen or (),
                                   config_file=args.config)
        session = zenoh.open(build_config(settings))
    except InvalidInputError as exc:
        print(f"router: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except (zenoh.ZError, ValueError) as exc:
        print(f"router: cannot listen on {where}: {exc}", file=sys.stderr, flush=True)
        return EXIT_BIND_FAILED
    try:
        print(f"READY {' '.join(args.listen) if args.listen else args.config}", flush=True)
        while not stop.wait(0.5):
            if args.parent is not None and os.getppid() != args.parent:
                break  # the launcher is gone: this router serves nobody now
    finally:
        session.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m cpih_net.net.router``: parse ``argv`` and :func:`run`."""
    parser = argparse.ArgumentParser(prog="python -m cpih_net.net.router",
                                     description="a Zenoh router for cpih-net runs")
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
