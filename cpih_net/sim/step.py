"""The step: a batch of agents, one round, the function the simulator and the agent process
both call.

Given the values each normal agent received this round (one per neighbour, its own state
exact), :func:`guarded_steps` builds the regions of the neighbours it heard, asks the update
rule for a target (passing the rule's per-agent memory, if it keeps one: :func:`has_memory`)
and moves towards it. The simulator's round loop calls it once per neighbourhood size, an
agent process on a batch of one, so their trajectories are the same bits. :func:`agent_steps`
and :func:`agent_step` (one agent) are the same body without silent neighbours.

Examples
--------
>>> from cpih_net.sim.rules import make_rule
>>> out = agent_step(make_rule("mean"), np.array([0.0, 0.0]),
...                  np.array([[0.0, 0.0], [2.0, 2.0]]), 0, sizes=[0.0, 0.5], alpha=0.5)
>>> out.state, out.empty
(array([0.5, 0.5]), False)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError
from cpih_net.geometry import Point, Region
from cpih_net.geometry.boxes import FAN, FEW_PAIRS, point_among_boxes
from cpih_net.geometry.depth import DENSE_PAIRS
from cpih_net.geometry.distance import distance_region
from cpih_net.sim.observe import region_around
from cpih_net.sim.rules import CpihRule, UpdateRule

__all__ = [
    "StepOutcome",
    "Steps",
    "agent_step",
    "agent_steps",
    "build_regions",
    "guarded_step",
    "guarded_steps",
    "has_memory",
    "initial_memory",
    "receivers_per_chunk",
    "required_heard",
]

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
    states, targets, _memory = _steps(rule, x[None, :], vals[None], [self_index],
                                      np.asarray(sizes, dtype=np.float64).reshape(1, -1), kind,
                                      alpha, per_distance=per_distance)
    return StepOutcome(state=states[0], target=targets[0])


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
    states, targets, _memory = _steps(rule, own_states, values, self_index, sizes, kind, alpha,
                                      per_distance=per_distance)
    return states, np.array([t is None for t in targets], dtype=bool)


def _steps(rule: UpdateRule, own_states: ArrayLike, values: ArrayLike, self_index: ArrayLike,
           sizes: ArrayLike, kind: str, alpha: float, memory: Sequence[Any] | None = None,
           *, per_distance: float = 0.0, senders: ArrayLike | None = None
           ) -> tuple[FloatArray, list[FloatArray | None], list[Any] | None]:
    """The new states, the rule's targets (``None``: empty) and the new memories of a batch:
    the one body of :func:`agent_step`, :func:`agent_steps` and :func:`guarded_steps`."""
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
    targets: list[FloatArray | None] = []
    remembers = has_memory(rule)
    new_memory: list[Any] | None = None
    if remembers:
        new_memory = list(memory) if memory is not None else [None] * batch
        if len(new_memory) != batch:
            raise DimensionMismatchError(f"{len(new_memory)} memories for {batch} agents")
    if remembers and callable(getattr(rule, "steps_with_memory", None)):
        # a rule with memory that does its own batch (and wants each row's neighbour id)
        ids = (np.broadcast_to(np.arange(vals.shape[1]), vals.shape[:2]) if senders is None
               else np.asarray(senders, dtype=np.intp).reshape(vals.shape[:2]))
        assert new_memory is not None
        found, new_memory = rule.steps_with_memory(  # type: ignore[attr-defined]
            new_memory, x, vals, idx, size, kind, ids, per_distance=per_distance)
        targets.extend(None if t is None else np.asarray(t, dtype=np.float64) for t in found)
    elif not remembers and not per_distance and _among_boxes(rule, vals, idx, size, kind):
        # fast exact, in chunks
        chunk = receivers_per_chunk(vals.shape[1] - 1)
        for start in range(0, batch, chunk):
            part = slice(start, start + chunk)
            targets.extend(_targets_among_boxes(rule, x[part], vals[part], idx[part],
                                                size[part]))
    else:
        for b in range(batch):
            regions: Sequence[Region] | None = None
            if rule.uses_regions:
                regions = build_regions(vals[b], int(idx[b]), size[b], kind, per_distance)
            if new_memory is not None:
                target, new_memory[b] = rule.target_with_memory(  # type: ignore[attr-defined]
                    x[b], vals[b], int(idx[b]), regions, new_memory[b])
            else:
                target = rule.target(x[b], vals[b], int(idx[b]), regions)
            targets.append(None if target is None else np.asarray(target, dtype=np.float64))
    out = x.copy()
    for b, target in enumerate(targets):
        if target is not None:
            out[b] = x[b] + alpha * (target - x[b])
    return out, targets, new_memory


# --------------------------------------------------------------------------- per-agent memory


def has_memory(rule: UpdateRule) -> bool:
    """Whether ``rule`` keeps a memory per agent across rounds.

    Such a rule has two methods besides the stateless ones:

    ``initial_memory(agent, state)``
        The memory of ``agent`` before round 1 (its round-0 ``state`` given): any JSON value
        (numbers, strings, lists, tables), since an agent process checkpoints it.
    ``target_with_memory(own_state, values, self_index, regions, memory)``
        As ``target``, with the agent's memory after the previous round; returns
        ``(target, memory)``, the memory after this round.

    A stateless rule has neither and costs nothing: its memory is ``None`` throughout.

    Examples
    --------
    >>> from cpih_net.sim.rules import make_rule
    >>> has_memory(make_rule("cpih"))
    False
    """
    return callable(getattr(rule, "target_with_memory", None))


def initial_memory(rule: UpdateRule, agent: int, state: ArrayLike) -> Any:
    """``rule.initial_memory(agent, state)`` for a rule with memory, else ``None``."""
    if not has_memory(rule):
        return None
    return rule.initial_memory(agent, np.asarray(state, dtype=np.float64))  # type: ignore[attr-defined]


class Steps(NamedTuple):
    """A batch's round (:func:`guarded_steps`)."""

    #: the new states, shape (B, d)
    states: FloatArray
    #: which agents stayed because the rule found no admissible point, or starved
    empty: NDArray[np.bool_]
    #: which agents stayed because they heard too few neighbours
    starved: NDArray[np.bool_]
    #: each agent's memory after the round (``None``: the rule keeps none)
    memory: list[Any] | None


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
    directions (:mod:`cpih_net.geometry.boxes`). Between the two (``FEW_PAIRS < m <=
    DENSE_PAIRS``) only the pairs that can sit at the level are candidates, a few dozen; the
    pair filter's own arrays (``m (m - 1) / 2`` pairs against ``m`` centres) are of the size
    of the corner lines' cells, so the count is the axes and corner lines alone (k-nearest
    swarm, k = 20: 76 receivers at once; 22 when every pair was counted cost about a third
    more CPU, docs/benchmarks.md).

    Examples
    --------
    >>> receivers_per_chunk(5), receivers_per_chunk(20), receivers_per_chunk(999)
    (682, 76, 1)
    """
    m = max(int(neighbours), 0)
    pairs = m * (m - 1) if m <= FEW_PAIRS else 0 if m <= DENSE_PAIRS else FAN
    directions = 4 + 8 * m + pairs
    return max(1, CELLS_PER_CHUNK // (directions * (m + 1)))


def _among_boxes(rule: UpdateRule, vals: FloatArray, idx: NDArray[np.intp], size: FloatArray,
                 kind: str) -> bool:
    """Whether every agent of the batch is CPIH in the plane with neighbours' boxes of one
    positive size (its own region a point): the fast exact route."""
    if not isinstance(rule, CpihRule) or kind != "box" or vals.shape[2] != 2:
        return False
    return point_among_boxes(size, idx)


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


# --------------------------------------------------------------------------- silent neighbours


def required_heard(neighbourhood: int, dim: int, level: int | None) -> int:
    """How many regions (own included) CPIH needs before it may move.

    The CPIH level is fixed by the *declared* neighbourhood: ``level`` if the scenario sets
    one, else ``ceil(N_v / (d + 1))`` with ``N_v`` the full neighbourhood, which tolerates
    ``level - 1`` Byzantine neighbours. When neighbours are silent the level must stay the same
    (recomputing it from the smaller count would lower the number of faults tolerated, and a
    Byzantine neighbour that keeps talking could then drag the agent out of the hull), and a
    depth level above the number of regions heard is meaningless: the agent stays put.

    Examples
    --------
    >>> required_heard(6, 2, None), required_heard(7, 2, None), required_heard(7, 2, 1)
    (2, 3, 1)
    """
    return level if level is not None else math.ceil(neighbourhood / (dim + 1))


def guarded_steps(
    rule: UpdateRule,
    own_states: ArrayLike,
    values: ArrayLike,
    self_index: ArrayLike,
    *,
    sizes: ArrayLike,
    kind: str = "box",
    alpha: float,
    heard: ArrayLike | None = None,
    memory: Sequence[Any] | None = None,
    per_distance: float = 0.0,
    senders: ArrayLike | None = None,
) -> Steps:
    """:func:`agent_steps` over the neighbours each agent *heard*: the one step of every path.

    The simulator (with or without faults) and the agent process (a batch of one) both call
    this. A row whose ``heard`` mask is all true is exactly :func:`agent_steps`'s row; a row
    with silent neighbours updates over the rows heard only, CPIH keeping the level of its full
    neighbourhood (:func:`required_heard`) and staying put, *starved*, when it heard fewer
    regions than that level. The silent rows of ``values`` are never read (they may be NaN).

    Parameters
    ----------
    rule, own_states, values, self_index, sizes, kind, alpha
        As for :func:`agent_steps` (``values`` and ``sizes`` over the full neighbourhood).
    heard : array_like of bool, shape (B, m), optional
        Which neighbours were heard (the own row always counts as heard); default all.
    memory : sequence, optional
        Each agent's memory after the previous round, for a rule that keeps one
        (:func:`has_memory`; start from :func:`initial_memory`). A starved agent keeps its
        memory.
    per_distance : float
        The growth ``b`` of the distance-dependent model (0: constant sizes), as for
        :func:`agent_step`.
    senders : array_like of int, shape (B, m), optional
        The neighbour id of each row of ``values`` (default: the row numbers), for a rule with
        memory that remembers what each neighbour sent.

    Returns
    -------
    Steps
        ``(states, empty, starved, memory)``.

    Examples
    --------
    >>> from cpih_net.sim.rules import make_rule
    >>> states, empty, starved, memory = guarded_steps(
    ...     make_rule("mean"), np.zeros((1, 1)), np.array([[[0.0], [2.0], [np.nan]]]), [0],
    ...     sizes=np.zeros((1, 3)), alpha=1.0, heard=[[True, True, False]])
    >>> states, empty, starved
    (array([[1.]]), array([False]), array([False]))
    """
    x = np.asarray(own_states, dtype=np.float64)
    batch = x.shape[0]
    vals = np.asarray(values, dtype=np.float64)
    idx = np.asarray(self_index, dtype=np.intp).reshape(-1)
    size = np.asarray(sizes, dtype=np.float64)
    if heard is None:
        states, targets, mem = _steps(rule, x, vals, idx, size, kind, alpha, memory,
                                      per_distance=per_distance, senders=senders)
        return Steps(states, np.array([t is None for t in targets], dtype=bool),
                     np.zeros(batch, dtype=bool), mem)
    mask = np.array(heard, dtype=bool)
    if vals.ndim != 3 or mask.shape != vals.shape[:2] or idx.shape != (batch,):
        raise DimensionMismatchError(
            f"heard {mask.shape} does not match values {vals.shape} and self_index {idx.shape}")
    if np.any(idx < 0) or np.any(idx >= vals.shape[1]):
        raise InvalidInputError(f"self_index outside the {vals.shape[1]} values")
    rows = np.arange(batch)
    mask[rows, idx] = True
    count = mask.sum(axis=1)
    m = vals.shape[1]
    full = count == m
    if full.all():
        return guarded_steps(rule, x, vals, idx, sizes=size, kind=kind, alpha=alpha,
                             memory=memory, per_distance=per_distance, senders=senders)
    out = np.array(x, dtype=np.float64, copy=True)
    empty = np.zeros(batch, dtype=bool)
    starved = np.zeros(batch, dtype=bool)
    mem = None if memory is None else list(memory)

    ids = (np.broadcast_to(np.arange(vals.shape[1]), vals.shape[:2]) if senders is None
           else np.asarray(senders, dtype=np.intp).reshape(vals.shape[:2]))

    def step(part: NDArray[np.intp], sub_rule: UpdateRule, sub_vals: FloatArray,
             sub_idx: NDArray[np.intp], sub_size: FloatArray, sub_ids: NDArray[np.intp]) -> None:
        rows = None if mem is None else [mem[b] for b in part.tolist()]
        states, targets, moved = _steps(sub_rule, x[part], sub_vals, sub_idx, sub_size, kind,
                                        alpha, rows, per_distance=per_distance,
                                        senders=sub_ids)
        out[part] = states
        empty[part] = [t is None for t in targets]
        if mem is not None and moved is not None:
            for b, m in zip(part.tolist(), moved, strict=True):
                mem[b] = m

    if full.any():
        part = np.flatnonzero(full)
        step(part, rule, vals[part], idx[part], size[part], ids[part])
    for heard_count in np.unique(count[~full]).tolist():
        part = np.flatnonzero(~full & (count == heard_count))
        sub_rule: UpdateRule = rule
        if isinstance(rule, CpihRule):
            level = required_heard(m, x.shape[1], rule.level)
            if heard_count < level:
                starved[part] = empty[part] = True
                continue
            sub_rule = _fixed_level(rule.safe_point, level, rule.self_trust)
        elif callable(getattr(rule, "with_level", None)):  # a CPIH-based rule of its own
            level = required_heard(m, x.shape[1], getattr(rule, "level", None))
            if heard_count < level:
                starved[part] = empty[part] = True
                continue
            sub_rule = rule.with_level(level)  # type: ignore[attr-defined]
        keep = mask[part]
        sub_vals = vals[part][keep].reshape(part.size, heard_count, -1)
        sub_size = size[part][keep].reshape(part.size, heard_count)
        sub_idx = np.cumsum(keep, axis=1)[np.arange(part.size), idx[part]] - 1
        sub_ids = ids[part][keep].reshape(part.size, heard_count)
        step(part, sub_rule, sub_vals, sub_idx, sub_size, sub_ids)
    return Steps(out, empty, starved, mem)


def guarded_step(rule: UpdateRule, own_state: ArrayLike, values: ArrayLike, self_index: int, *,
                 sizes: ArrayLike, kind: str, alpha: float, neighbourhood: int,
                 dim: int) -> tuple[StepOutcome, bool]:
    """:func:`agent_step` over the neighbours heard only (``values`` has one row per neighbour
    heard, the agent itself included; ``neighbourhood`` is the full size ``N_v``), guarded as
    in :func:`guarded_steps`. Returns the outcome and whether the agent starved; with every
    neighbour heard this is exactly ``agent_step(rule, ...)``. The per-receiver reference of
    the tests; the loops call :func:`guarded_steps`.
    """
    heard = len(np.asarray(values))
    if isinstance(rule, CpihRule) and heard < neighbourhood:
        level = required_heard(neighbourhood, dim, rule.level)
        if heard < level:
            return StepOutcome(state=np.array(own_state, dtype=np.float64), target=None), True
        rule = _fixed_level(rule.safe_point, level, rule.self_trust)
    outcome = agent_step(rule, own_state, values, self_index, sizes=sizes, kind=kind,
                         alpha=alpha)
    return outcome, False


@lru_cache(maxsize=256)
def _fixed_level(safe_point: str, level: int, self_trust: bool) -> CpihRule:
    return CpihRule(safe_point=safe_point, level=level, self_trust=self_trust)
