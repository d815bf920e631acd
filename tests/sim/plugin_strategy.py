"""A user-supplied strategy, loaded by dotted path in the tests."""

from __future__ import annotations

import numpy as np

from cpih_net.sim.adversaries import AdversaryContext


class Shift:
    """Send the receiver's own state shifted by ``offset`` in every coordinate."""

    def __init__(self, offset: float = 1.0) -> None:
        self.offset = offset

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        return np.asarray(ctx.states[ctx.receiver] + self.offset)


class NoValue:
    """Not a strategy: no value method."""
