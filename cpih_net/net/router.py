"""A Zenoh router as a plain Python process: ``python -m cpih_net.net.router --listen EP``.

Routing runs on Zenoh's own threads; the main thread only waits for SIGTERM or SIGINT and then
closes the session. Once the session is open the process prints one line ``READY <endpoint>``
on stdout (and flushes), which is what launchers wait for. Exit code 0 after a signal, 3 when
the endpoint cannot be bound (for example the port is taken), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

from cpih_net.net.config import SessionSettings, build_config

__all__ = ["main"]

EXIT_BIND_FAILED = 3


def main(argv: Sequence[str] | None = None) -> int:
    """Run a router until SIGTERM/SIGINT; see the module docstring for the exit codes."""
    parser = argparse.ArgumentParser(prog="python -m cpih_net.net.router",
                                     description="a Zenoh router for cpih-net runs")
    parser.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--config", metavar="FILE", help="a Zenoh json5 config to start from")
    args = parser.parse_args(argv)

    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    import zenoh  # after the handlers: a signal during the import is not lost

    try:
        settings = SessionSettings(mode="router", listen=args.listen, config_file=args.config)
        session = zenoh.open(build_config(settings))
    except (zenoh.ZError, ValueError) as exc:
        print(f"router: cannot listen on {args.listen}: {exc}", file=sys.stderr, flush=True)
        return EXIT_BIND_FAILED
    try:
        print(f"READY {' '.join(args.listen)}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
