"""Functions and a strategy plug-in the executor tests send to worker processes (by reference)."""

from __future__ import annotations

import os
import signal

import numpy as np

from cpih_net.sim.adversaries import AdversaryContext


def square(x: int) -> int:
    """``x * x``; a negative ``x`` raises (a run that fails for its own reasons)."""
    if x < 0:
        raise ArithmeticError(f"negative input {x}")
    return x * x


def die(x: int) -> int:
    """Kill the process that runs it (as an out-of-memory killer would) when ``x`` is 1."""
    if x == 1:
        os._exit(17)
    return x


class Explode:
    """A Byzantine strategy whose code raises ``RuntimeError`` in runs with the seed ``seed``."""

    def __init__(self, seed: int = 1) -> None:
        self.seed = seed

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        if ctx.seed == self.seed:
            raise RuntimeError(f"plug-in exploded in round {ctx.round}")
        return np.asarray(ctx.states[ctx.receiver] + 1.0)


class KillWorker:
    """A Byzantine strategy that kills the process running it (SIGKILL) in runs with ``seed``."""

    def __init__(self, seed: int = 1) -> None:
        self.seed = seed

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        if ctx.seed == self.seed:
            os.kill(os.getpid(), signal.SIGKILL)
        return np.asarray(ctx.states[ctx.receiver] + 1.0)


def spin(x: int) -> int:
    """Spin on the CPU without end when ``x`` is 1 (a run stuck in a loop); else ``x``."""
    while x == 1:
        pass
    return x


def nap(x: int) -> int:
    """Sleep without end when ``x`` is 1 (a run blocked without using the CPU); else ``x``."""
    import time

    while x == 1:
        time.sleep(3600)
    return x


class Spin:
    """A Byzantine strategy whose code never returns (it spins on the CPU) in runs with the
    seed ``seed``, or in every run (``seed=None``, the default): what a value that makes a
    computation run without bound does to a run."""

    def __init__(self, seed: int | None = None) -> None:
        self.seed = seed

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        while self.seed is None or ctx.seed == self.seed:
            pass
        return np.asarray(ctx.states[ctx.receiver] + 1.0)
