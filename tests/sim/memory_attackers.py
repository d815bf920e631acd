"""Strategies written against ``cpih_memory`` (loaded by dotted path in the tests and sweeps).

* :class:`Split` drags the receivers' trimmed estimates apart: half the receivers are told a
  value far out on one side, the other half far out on the other, the sides swapping every
  round and the axis turning, so the estimates disagree as much as one value can make them.
* :class:`Surround` attacks the witness certificate: its values circle the whole group at
  three times its spread, one step of the golden angle per round, so the hull of what it has
  sent soon surrounds every agent and it "holds" every halfplane. The certificate must still
  need one honest witness more (safety), whatever the liar holds.
* :class:`Starve` keeps ``K`` small: it sends each receiver the receiver's own state (an exact
  tie), which adds no whole box in any halfplane away from the receiver.
"""

from __future__ import annotations

import math

import numpy as np

from cpih_net.sim.adversaries import AdversaryContext

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


def _centre_and_spread(ctx: AdversaryContext) -> tuple[np.ndarray, float]:
    normal = ctx.states[ctx.normal]
    centre = normal.mean(axis=0)
    spread = max(float(np.max(np.abs(normal - centre))), 1e-9)
    return centre, spread


class Split:
    """Far on one side for even receivers, far on the other for odd ones, alternating."""

    def __init__(self, magnitude: float = 1e9) -> None:
        self.magnitude = float(magnitude)

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        centre, spread = _centre_and_spread(ctx)
        u = np.zeros(ctx.dim)
        u[ctx.round % ctx.dim] = 1.0
        side = 1.0 if (ctx.receiver + ctx.round) % 2 == 0 else -1.0
        return np.asarray(centre + side * self.magnitude * spread * u)


class Surround:
    """Circle the group at ``factor`` times its spread, turning by the golden angle."""

    def __init__(self, factor: float = 3.0) -> None:
        self.factor = float(factor)

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        centre, spread = _centre_and_spread(ctx)
        angle = _GOLDEN * (ctx.round + 7 * ctx.receiver)
        u = np.zeros(ctx.dim)
        u[0] = math.cos(angle)
        if ctx.dim > 1:
            u[1] = math.sin(angle)
        return np.asarray(centre + self.factor * spread * u)


class Starve:
    """Tell each receiver exactly its own state."""

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        return np.array(ctx.states[ctx.receiver], dtype=np.float64)


class Hug:
    """Under the distance model: send each receiver a value right beside its own state, just
    outside the normal agents' current hull, so that the receiver builds an almost point-like
    region for it (``b`` times a tiny distance), one that fits in almost every halfplane
    through points near the receiver. It must count as one witness, however small."""

    def __init__(self, offset: float = 1e-6) -> None:
        self.offset = float(offset)

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        centre, spread = _centre_and_spread(ctx)
        own = np.asarray(ctx.states[ctx.receiver], dtype=np.float64)
        away = own - centre
        norm = float(np.linalg.norm(away))
        u = away / norm if norm > 0 else np.eye(ctx.dim)[0]
        return np.asarray(own + self.offset * spread * u)


class HugAround:
    """:class:`Hug` circling the receiver at a tiny radius (one golden-angle step a round), so
    that the liar's remembered regions surround the receiver on every side."""

    def __init__(self, offset: float = 1e-3) -> None:
        self.offset = float(offset)

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        _centre, spread = _centre_and_spread(ctx)
        own = np.asarray(ctx.states[ctx.receiver], dtype=np.float64)
        angle = _GOLDEN * (ctx.round + 3 * ctx.receiver)
        u = np.zeros(ctx.dim)
        u[0] = math.cos(angle)
        if ctx.dim > 1:
            u[1] = math.sin(angle)
        return np.asarray(own + self.offset * spread * u)
