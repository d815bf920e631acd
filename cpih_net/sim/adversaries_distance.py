"""An attacker of the distance-dependent imprecision model (a plug-in: ``strategy =
"cpih_net.sim.adversaries_distance:DistanceLiar"``, ``params = { mode = "mixed" }``).

Under ``per_distance = b`` the region a receiver builds around a value shrinks as the value
approaches the receiver's own state and grows without bound as it moves away; a Byzantine agent
chooses the value, so it chooses the region's size too. :class:`DistanceLiar` uses that:

``own``
    the receiver's own exact state: with ``a = 0`` a region that is a single point, at ``x_i``;
``near``
    just outside the normal agents' hull, next to the receiver (a tiny, precise region that
    pulls outward);
``far``
    ``magnitude`` times the spread away, in a direction per receiver (a huge region);
``max``
    the largest finite float in every coordinate (regions beyond the numerical limit);
``collinear``
    on the line through the receiver and the normal centroid, beyond the receiver (degenerate
    regions lined up with the receiver's view of the group);
``mixed``
    one of the above per (round, receiver), from the attacker's stream.
"""

from __future__ import annotations

import numpy as np

from cpih_net.errors import InvalidInputError
from cpih_net.sim.adversaries import AdversaryContext

__all__ = ["MODES", "DistanceLiar"]

#: The modes :class:`DistanceLiar` draws from when ``mode = "mixed"``.
MODES = ("own", "near", "far", "max", "collinear")


class DistanceLiar:
    """Values whose distance-model regions are tiny, huge, beyond the numerical limit or
    degenerate (see the module notes); per receiver, from the omniscient true states."""

    def __init__(self, mode: str = "mixed", magnitude: float = 1e9) -> None:
        if mode not in (*MODES, "mixed"):
            raise InvalidInputError(f"unknown mode {mode!r} (expected one of {MODES} or "
                                    "'mixed')")
        self.mode = mode
        self.magnitude = float(magnitude)

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        rng = ctx.rng()
        mode = self.mode if self.mode != "mixed" else MODES[int(rng.integers(len(MODES)))]
        x = np.asarray(ctx.states[ctx.receiver], dtype=np.float64)
        normal = [j for j in ctx.neighbours if j not in ctx.byzantine]
        truth = ctx.states[normal]
        centre = truth.mean(axis=0)
        away = x - centre
        norm = float(np.linalg.norm(away))
        unit = away / norm if norm > 0 else np.eye(x.size)[0]
        spread = max(float(np.max(np.abs(truth - centre))), 1e-300)
        if mode == "own":
            return x.copy()
        if mode == "near":
            return np.asarray(x + 1e-6 * spread * unit)
        if mode == "far":
            u = rng.standard_normal(x.size)
            u /= max(float(np.linalg.norm(u)), 1e-300)
            return np.asarray(np.clip(centre + self.magnitude * spread * u, -1e300, 1e300))
        if mode == "max":
            return np.full(x.size, np.finfo(np.float64).max)
        return np.asarray(x + 0.5 * spread * unit)  # collinear
