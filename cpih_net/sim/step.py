"""One agent, one round: the function the simulator and the agent process both call.

Given the values a normal agent received this round (one per neighbour, its own state exact),
:func:`agent_step` builds the regions, asks the update rule for a target and moves towards it.
The simulator's engine and the distributed agent call exactly this function with exactly these
inputs, so their trajectories agree to rounding.

Examples
--------
>>> from cpih_net.sim.rules import make_rule
>>> out = agent_step(make_rule("mean"), np.array([0.0, 0.0]),
...                  np.array([[0.0, 0.0], [2.0, 2.0]]), 0, sizes=[0.0, 0.5], alpha=0.5)
>>> out.state, out.empty
(array([0.5, 0.5]), False)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError
from cpih_net.geometry import Point, Region
from cpih_net.sim.observe import region_around
from cpih_net.sim.rules import UpdateRule

__all__ = ["StepOutcome", "agent_step", "build_regions"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class StepOutcome:
    """The result of one agent's round.

    Attributes
    ----------
    state : ndarray, shape (d,)
        The new state.
    target : ndarray or None
        The point the rule chose; ``None`` when its safe region was empty (the agent stayed).
    """

    state: FloatArray
    target: FloatArray | None

    @property
    def empty(self) -> bool:
        """Whether the rule found no admissible point (the agent kept its state)."""
        return self.target is None


def build_regions(
    values: FloatArray, self_index: int, sizes: ArrayLike, kind: str = "box"
) -> list[Region]:
    """One region per received value: a Point for the agent itself, else a box or ball."""
    size = np.asarray(sizes, dtype=np.float64)
    return [
        Point(v) if k == self_index else region_around(kind, v, float(size[k]))
        for k, v in enumerate(values)
    ]


def agent_step(
    rule: UpdateRule,
    own_state: ArrayLike,
    values: ArrayLike,
    self_index: int,
    *,
    sizes: ArrayLike,
    kind: str = "box",
    alpha: float,
) -> StepOutcome:
    """Apply ``rule`` for one agent and one round.

    Parameters
    ----------
    rule : UpdateRule
    own_state : array_like, shape (d,)
        The agent's exact state.
    values : array_like, shape (m, d)
        The values received from the neighbourhood, one per neighbour in neighbourhood order;
        row ``self_index`` is replaced by ``own_state``.
    self_index : int
        The agent's position in its neighbourhood.
    sizes : array_like, shape (m,)
        The imprecision size of each neighbour (the region half-width or radius).
    kind : {"box", "ball"}
    alpha : float
        This round's step size.

    Returns
    -------
    StepOutcome
    """
    x = np.array(own_state, dtype=np.float64)
    vals = np.array(values, dtype=np.float64)
    if vals.ndim != 2 or vals.shape[1] != x.size:
        raise DimensionMismatchError(f"values have shape {vals.shape}, own state {x.shape}")
    if not 0 <= self_index < len(vals):
        raise InvalidInputError(f"self_index {self_index} outside the {len(vals)} values")
    if not np.all(np.isfinite(vals)):
        raise InvalidInputError("received values must be finite")
    vals[self_index] = x
    regions: Sequence[Region] | None = None
    if rule.uses_regions:
        regions = build_regions(vals, self_index, sizes, kind)
    target = rule.target(x, vals, self_index, regions)
    if target is None:
        return StepOutcome(state=x, target=None)
    target = np.asarray(target, dtype=np.float64)
    return StepOutcome(state=x + alpha * (target - x), target=target)
