"""Fixtures of the fault-injection tests: the runtime's (real routers, processes, leak checks)."""

from __future__ import annotations

from tests.runtime.conftest import group, no_leaks, router, sessions

__all__ = ["group", "no_leaks", "router", "sessions"]
