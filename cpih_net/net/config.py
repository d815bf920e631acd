"""Building Zenoh session configurations.

The runtime's default topology is *client mode through one router*: measured lossless and about
twice as fast as a peer mesh on this kind of machine (``shared/design/runtime.md``). Multicast
scouting is always off unless asked for: it does not cross Docker networks or network
namespaces, and on a shared host it lets unrelated runs find each other.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import zenoh

from cpih_net.errors import InvalidInputError

__all__ = [
    "DEFAULT_PORT",
    "SessionSettings",
    "build_config",
    "check_endpoint",
    "open_session",
]

#: The port a Zenoh router listens on by convention.
DEFAULT_PORT = 7447

Mode = Literal["client", "peer", "router"]


def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it looks like a Zenoh locator ``proto/host:port``.

    >>> check_endpoint("tcp/127.0.0.1:7447")
    'tcp/127.0.0.1:7447'
    >>> check_endpoint("127.0.0.1:7447")
    Traceback (most recent call last):
    ...
    cpih_net.errors.InvalidInputError: endpoint must look like tcp/HOST:PORT, got '127.0.0.1:7447'
    """
    proto, sep, rest = endpoint.partition("/")
    host, colon, port = rest.rpartition(":")
    if (not sep or proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
            or (proto != "unixsock-stream" and (not colon or not host or not port.isdigit()))):
        raise InvalidInputError(f"endpoint must look like tcp/HOST:PORT, got {endpoint!r}")
    return endpoint


@dataclass(frozen=True)
class SessionSettings:
    """Everything needed to open one session of a run.

    Parameters
    ----------
    mode : {"client", "peer", "router"}
        Zenoh mode; agents and the orchestrator are clients of one router.
    connect : sequence of str
        Endpoints to connect to (``tcp/HOST:PORT``).
    listen : sequence of str
        Endpoints to listen on (routers).
    connect_timeout_ms : int
        How long opening a client waits for a router that starts late (-1: forever).
    lease_ms : int or None
        Transport lease: a frozen peer is declared gone after this long (Zenoh default 10 s).
    config_file : str or None
        A standard Zenoh json5 configuration to start from; the fields above override it.
        When ``None``, the ``ZENOH_CONFIG`` environment variable is honoured the same way.
    multicast_scouting : bool
        Leave multicast scouting on (off by default).
    """

    mode: Mode = "client"
    connect: Sequence[str] = ()
    listen: Sequence[str] = ()
    connect_timeout_ms: int = 10_000
    lease_ms: int | None = None
    config_file: str | None = None
    multicast_scouting: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise InvalidInputError(f"mode must be client, peer or router, got {self.mode!r}")
        object.__setattr__(self, "connect", tuple(check_endpoint(e) for e in self.connect))
        object.__setattr__(self, "listen", tuple(check_endpoint(e) for e in self.listen))
        if self.lease_ms is not None and self.lease_ms < 100:
            raise InvalidInputError(f"lease must be at least 100 ms, got {self.lease_ms}")


def build_config(settings: SessionSettings) -> zenoh.Config:
    """Turn ``settings`` into a :class:`zenoh.Config`.

    Raises
    ------
    InvalidInputError
        If the configuration file cannot be read or Zenoh refuses a value.
    """
    path = settings.config_file or os.environ.get("ZENOH_CONFIG")
    try:
        config = zenoh.Config.from_file(path) if path else zenoh.Config()
        config.insert_json5("mode", json.dumps(settings.mode))
        if settings.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
        if settings.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if settings.mode != "router":
            config.insert_json5("connect/timeout_ms", json.dumps(settings.connect_timeout_ms))
            # the whole object: inserting a single field of connect/retry is refused
            config.insert_json5("connect/retry", json.dumps(
                {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}))
        config.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
        if settings.lease_ms is not None:
            config.insert_json5("transport/link/tx/lease", json.dumps(settings.lease_ms))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise InvalidInputError(f"invalid Zenoh configuration: {exc}") from exc
    return config


def open_session(settings: SessionSettings) -> zenoh.Session:
    """Open a session; the caller must close it (in ``finally``: an unclosed session with a
    callback subscriber makes the interpreter hang at exit).

    Raises
    ------
    ConnectionError
        If no router could be reached within ``connect_timeout_ms``.
    """
    config = build_config(settings)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise ConnectionError(f"cannot open a Zenoh session ({settings.mode}, "
                              f"connect={list(settings.connect)}): {exc}") from exc
