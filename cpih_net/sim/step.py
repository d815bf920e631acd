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
from cpih_net.geometry.boxes import FAN
from cpih_net.geometry.depth import DENSE_PAIRS
from cpih_net.geometry.distance import distance_region
from cpih_net.sim.observe import region_around
from cpih_net.sim.rules import CpihRule, UpdateRule

__all__ = ["StepOutcome", "agent_step", "agent_steps", "build_regions", "receivers_per_chunk"]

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
    values: FloatArray, self_index: int, sizes: ArrayLike, kind: str = "box",
    per_distance: float = 0.0,
) -> list[Region]:
    """One region per received value: a Point for the agent itself, else a box or ball
    (with ``per_distance > 0``, the region of the distance-dependent model around the value,
    :func:`~cpih_net.geometry.distance.distance_region`)."""
    size = np.asarray(sizes, dtype=np.float64)
    if per_distance > 0:
        own = values[self_index]
        return [Point(v) if k == self_index
                else distance_region(kind, own, v, float(size[k]), per_distance)
                for k, v in enumerate(values)]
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
    per_distance: float = 0.0,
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
    per_distance : float
        The growth ``b`` of the distance-dependent model (0: constant sizes); ``sizes`` are
        then its constant parts ``a``.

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
    size = np.asarray(sizes, dtype=np.float64).reshape(1, -1)
    idx = np.array([self_index], dtype=np.intp)
    if not per_distance and _among_boxes(rule, vals[None, :, :], idx, size, kind):
        target = _targets_among_boxes(rule, x[None, :], vals[None, :, :], idx, size)[0]
        if target is None:
            return StepOutcome(state=x, target=None)
        return StepOutcome(state=x + alpha * (target - x), target=target)
    regions: Sequence[Region] | None = None
    if rule.uses_regions:
        regions = build_regions(vals, self_index, sizes, kind, per_distance)
    target = rule.target(x, vals, self_index, regions)
    if target is None:
        return StepOutcome(state=x, target=None)
    target = np.asarray(target, dtype=np.float64)
    return StepOutcome(state=x + alpha * (target - x), target=target)


def agent_steps(
    rule: UpdateRule,
    own_states: ArrayLike,
    values: ArrayLike,
    self_index: ArrayLike,
    *,
    sizes: ArrayLike,
    kind: str = "box",
    alpha: float,
    per_distance: float = 0.0,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """:func:`agent_step` for a batch of agents with neighbourhoods of one size.

    Each agent's new state is exactly ``agent_step(...).state`` for its row: the batch only
    shares the work (CPIH among boxes in the plane goes through
    :meth:`~cpih_net.sim.rules.CpihRule.targets_among_boxes` for the whole batch).

    Parameters
    ----------
    rule : UpdateRule
    own_states : array_like, shape (B, d)
    values : array_like, shape (B, m, d)
        Row ``b`` is what agent ``b`` received, as for :func:`agent_step`.
    self_index : array_like of int, shape (B,)
    sizes : array_like, shape (B, m)
    kind : {"box", "ball"}
    alpha : float
    per_distance : float
        As for :func:`agent_step`.

    Returns
    -------
    states : ndarray, shape (B, d)
        The new states.
    empty : ndarray of bool, shape (B,)
        Which agents found no admissible point and stayed.

    Examples
    --------
    >>> from cpih_net.sim.rules import make_rule
    >>> states, empty = agent_steps(make_rule("mean"), np.zeros((2, 2)), np.ones((2, 3, 2)),
    ...                             [0, 1], sizes=np.zeros((2, 3)), alpha=0.5)
    >>> states[0], empty
    (array([0.33333333, 0.33333333]), array([False, False]))
    """
    x = np.array(own_states, dtype=np.float64)
    vals = np.array(values, dtype=np.float64)
    idx = np.asarray(self_index, dtype=np.intp).reshape(-1)
    size = np.asarray(sizes, dtype=np.float64)
    batch = x.shape[0]
    if vals.ndim != 3 or vals.shape[0] != batch or vals.shape[2] != x.shape[1]:
        raise DimensionMismatchError(f"values have shape {vals.shape}, own states {x.shape}")
    if idx.shape != (batch,) or size.shape != vals.shape[:2]:
        raise DimensionMismatchError(
            f"self_index {idx.shape} and sizes {size.shape} do not match values {vals.shape}")
    if np.any(idx < 0) or np.any(idx >= vals.shape[1]):
        raise InvalidInputError(f"self_index outside the {vals.shape[1]} values")
    if not np.all(np.isfinite(vals)):
        raise InvalidInputError("received values must be finite")
    vals[np.arange(batch), idx] = x
    if per_distance or not _among_boxes(rule, vals, idx, size, kind):
        out = np.empty_like(x)
        empty = np.zeros(batch, dtype=bool)
        for b in range(batch):
            outcome = agent_step(rule, x[b], vals[b], int(idx[b]), sizes=size[b], kind=kind,
                                 alpha=alpha, per_distance=per_distance)
            out[b] = outcome.state
            empty[b] = outcome.empty
        return out, empty
    targets: list[FloatArray | None] = []
    chunk = receivers_per_chunk(vals.shape[1] - 1)
    for start in range(0, batch, chunk):
        part = slice(start, start + chunk)
        targets.extend(_targets_among_boxes(rule, x[part], vals[part], idx[part], size[part]))
    empty = np.array([t is None for t in targets], dtype=bool)
    out = x.copy()
    for b, target in enumerate(targets):
        if target is not None:
            out[b] = x[b] + alpha * (target - x[b])
    return out, empty


#: How many cells (one candidate direction of one receiver against one of its regions) the
#: among-boxes route may hold at once: receivers go through it in chunks of at most this much
#: work, so a round's memory stays bounded (about 8 bytes a cell, a few arrays of that size)
#: however many receivers share a neighbourhood size. Each receiver's region depends only on
#: its own row, so the chunking changes no bit of the result.
CELLS_PER_CHUNK = 1 << 18


def receivers_per_chunk(neighbours: int) -> int:
    """How many receivers with ``neighbours`` other neighbours the among-boxes route takes at
    once (at least one).

    The route compares every receiver's candidate directions against its ``neighbours + 1``
    regions: the four axes and the lines through the own state and each box corner, plus,
    for a few neighbours, the normals of every pair of centres and, for many, a fan of
    directions (:mod:`cpih_net.geometry.boxes`).

    Examples
    --------
    >>> receivers_per_chunk(5), receivers_per_chunk(999)
    (682, 1)
    """
    m = max(int(neighbours), 0)
    directions = 4 + 8 * m + (m * (m - 1) if m <= DENSE_PAIRS else FAN)
    return max(1, CELLS_PER_CHUNK // (directions * (m + 1)))


def _among_boxes(rule: UpdateRule, vals: FloatArray, idx: NDArray[np.intp], size: FloatArray,
                 kind: str) -> bool:
    """Whether every agent of the batch is CPIH in the plane with neighbours' boxes of one
    positive size (its own region a point): the fast exact route."""
    if (not isinstance(rule, CpihRule) or kind != "box" or vals.shape[0] == 0
            or vals.shape[2] != 2 or vals.shape[1] < 2):
        return False
    # every agent's own entry replaced by a neighbour's: then all entries must be one positive
    # number per row
    rows = np.arange(size.shape[0])
    peers = size.copy()
    peers[rows, idx] = size[rows, (idx + 1) % size.shape[1]]
    return bool((peers > 0).all() and (peers == peers[:, :1]).all())


def _others(rows: FloatArray, idx: NDArray[np.intp]) -> FloatArray:
    """Each row of ``rows (B, m, ...)`` without its entry ``idx[b]``: shape ``(B, m - 1, ...)``."""
    batch, m = rows.shape[0], rows.shape[1]
    keep = np.arange(m)[None, :] != idx[:, None]
    return rows[keep].reshape(batch, m - 1, *rows.shape[2:])


def _targets_among_boxes(rule: UpdateRule, x: FloatArray, vals: FloatArray,
                         idx: NDArray[np.intp], size: FloatArray) -> list[FloatArray | None]:
    assert isinstance(rule, CpihRule)
    half = _others(size, idx)[:, 0]
    return rule.targets_among_boxes(x, _others(vals, idx), np.column_stack([half, half]))
