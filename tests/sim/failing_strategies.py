"""Strategy plug-ins that fail, or that craft a precise violation; loaded by dotted path.

A module with a syntax error cannot live here (ruff would refuse the file): the tests write it
into a temporary directory.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cpih_net.sim.adversaries import AdversaryContext


class Boom:
    """Honest-looking until round ``at``, then raises (a bug in the plug-in)."""

    def __init__(self, at: int = 2) -> None:
        self.at = at

    def value(self, ctx: AdversaryContext) -> Any:
        if ctx.round >= self.at:
            raise RuntimeError("the plug-in exploded")
        return np.asarray(ctx.states[ctx.receiver], dtype=np.float64)


class BoomOnBuild:
    """Its constructor raises."""

    def __init__(self) -> None:
        raise KeyError("no configuration")

    def value(self, ctx: AdversaryContext) -> Any:  # pragma: no cover - never built
        return ctx.states[ctx.receiver]


class NonFinite:
    """Sends NaN (``kind = "nan"``) or infinity (``"inf"``) from round ``at`` on."""

    def __init__(self, kind: str = "nan", at: int = 1) -> None:
        self.fill = float(kind)
        self.at = at

    def value(self, ctx: AdversaryContext) -> Any:
        if ctx.round >= self.at:
            return np.full(ctx.dim, self.fill)
        return np.asarray(ctx.states[ctx.receiver], dtype=np.float64)


class WrongShape:
    """Sends one coordinate too many."""

    def value(self, ctx: AdversaryContext) -> Any:
        return np.zeros(ctx.dim + 1)


class NotNumbers:
    """Sends a string."""

    def value(self, ctx: AdversaryContext) -> Any:
        return "far away"


class BatchTooShort:
    """A batch method that answers one receiver too few."""

    def value(self, ctx: AdversaryContext) -> Any:
        return ctx.states[ctx.receiver]

    def values(self, batch: Any) -> Any:
        return np.zeros((len(batch) - 1, batch.dim))


class Crafted:
    """Against ``wmsr`` with ``f = 1`` in 1D: the last Byzantine agent sends ``far`` (W-MSR
    trims it), the one before sends the top normal agent exactly the value that puts its mean,
    and so its next state (``alpha = 1``), ``excess`` times the hull's diameter above the hull.
    Everyone else is told their own state."""

    def __init__(self, far: float = 1e300, excess: float = 1e-6) -> None:
        self.far = far
        self.excess = excess

    def value(self, ctx: AdversaryContext) -> Any:
        normal = ctx.initial_states[ctx.normal, 0]
        lo, hi = float(normal.min()), float(normal.max())
        if ctx.sender == max(ctx.byzantine):
            return np.array([self.far])
        if ctx.states[ctx.receiver, 0] == hi:
            # kept after trimming: the middle agent's state, the own state and this value
            middle = float(np.median(normal))
            return np.array([3.0 * (hi + self.excess * (hi - lo)) - middle - hi])
        return np.asarray(ctx.states[ctx.receiver], dtype=np.float64)
