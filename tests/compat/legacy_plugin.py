"""A strategy plug-in exactly as users wrote them before the registries (December 2026).

KEEP THIS FILE AS IT IS: it is the API promise to plug-in authors (issue 12, item 5). It is a
plain class (no base class, no dataclass), built with keyword parameters, with one method
``value(ctx)`` that reads the context's sender, receiver, Byzantine set, true states, initial
states, observations, neighbourhood, sizes, rule, step size and random stream.
"""

from __future__ import annotations

import numpy as np

from cpih_net.sim.adversaries import AdversaryContext


class PullTowardsOutlier:
    """Send what the receiver observes of its normal neighbours, pulled ``pull`` of the way
    towards a point ``reach`` hull radii out, plus a little noise from the context's stream."""

    def __init__(self, pull: float = 0.5, reach: float = 3.0, noise: float = 0.0) -> None:
        self.pull = float(pull)
        self.reach = float(reach)
        self.noise = float(noise)
        self.calls = 0

    def value(self, ctx: AdversaryContext) -> np.ndarray:
        self.calls += 1
        assert ctx.sender in ctx.byzantine and ctx.receiver not in ctx.byzantine
        assert ctx.receiver in ctx.neighbours and ctx.sender in ctx.neighbours
        normal = [j for j in range(len(ctx.states)) if j not in ctx.byzantine]
        centre = ctx.initial_states[normal].mean(axis=0)
        far = centre + self.reach * ctx.spread * np.ones(ctx.dim) / np.sqrt(ctx.dim)
        if ctx.observed is not None:
            rows = [k for k, j in enumerate(ctx.neighbours) if j not in ctx.byzantine]
            seen = np.asarray(ctx.observed)[rows].mean(axis=0)
        else:
            seen = ctx.states[ctx.receiver]
        out = seen + self.pull * (far - seen)
        if self.noise:
            out = out + self.noise * ctx.own_size * ctx.rng().standard_normal(ctx.dim)
        return np.asarray(out, dtype=np.float64)
