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
