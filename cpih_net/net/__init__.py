"""Zenoh: session configuration, the asyncio bridge, the liveliness round barrier, a router.

Importing this package imports ``zenoh``; the command line imports it only inside the commands
that need it.
"""

from cpih_net.net.barrier import BarrierOutcome, RoundBarrier
from cpih_net.net.bridge import AsyncSubscriber, threadsafe_callback
from cpih_net.net.config import DEFAULT_PORT, SessionSettings, build_config, open_session

__all__ = [
    "DEFAULT_PORT",
    "AsyncSubscriber",
    "BarrierOutcome",
    "RoundBarrier",
    "SessionSettings",
    "build_config",
    "open_session",
    "threadsafe_callback",
]
