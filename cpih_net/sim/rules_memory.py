"""Agreement under imprecision: CPIH safe regions remembered, and a robust estimate to aim at.

CPIH certifies, in each round, a region that lies inside the hull of the normal neighbours'
*true* states. Every such region therefore lies inside the normal agents' initial hull (by
induction over the rounds), and so does the convex hull of all of them together with the
agent's own states. The rules here keep that hull, ``K``, per agent (its vertices only, at
most ``max_vertices`` of them) and move towards the point of ``K`` nearest to a robust
estimate of where the group is:

    m_i     = coordinate-wise trimmed mean of the values received (own state included),
              ``f`` trimmed on each side of every coordinate;
    target  = the point of K_i nearest to m_i;
    x_i    <- x_i + alpha (target - x_i).

Safety needs nothing of ``m_i``: the target is in ``K_i``, and ``K_i`` is built only from the
agent's own exact states and its own certifications, which no Byzantine value can move outside
the hull (it can only keep the certified regions small). The proof and the lower bound on what
any safe rule can reach are in ``docs/agreement.md``.

========================  ==================================================================
name                      target
========================  ==================================================================
``cpih_memory``           nearest point to ``m_i`` of the remembered hull ``K_i``
``cpih_estimate``         the same without memory: ``K_i = conv(x_i, this round's region)``
========================  ==================================================================

Both use the self-trust region of ``cpih_self`` (never empty: it holds the own state).

The memory is a plain array, the vertices of ``K_i`` (shape ``(k, d)``), passed in and
returned by :meth:`MemoryRule.advance`; :meth:`MemoryRule.target` is the stateless step of the
:class:`~cpih_net.sim.rules.UpdateRule` protocol (``K_i`` from the own state and this round's
region only, i.e. ``cpih_estimate``).

Examples
--------
>>> rule = MemoryRule(f=1)
>>> own = np.array([0.0, 0.0])
>>> values = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0], [2.0, 2.0], [90.0, 90.0]])
>>> memory = rule.initial_memory(0, own)  # nothing yet: None
>>> target, memory = rule.advance(memory, own, values, 0, sizes=np.full(6, 0.25))
>>> bool(np.all(target >= 0) and np.all(target <= 4)), memory.hull.shape[1]
(True, 2)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError
from cpih_net.geometry import Box, ConvexPolytope, Point, Region, cpih_region, cpih_regions_of_boxes
from cpih_net.geometry.depth import resolve_level
from cpih_net.geometry.pointhull import (
    bounded_vertices,
    hull_vertices,
    nearest_in_hull,
    witnessed_arrays,
    witnessed_boxes,
)
from cpih_net.sim.rules import Rule

__all__ = ["MEMORY_RULES", "AgentMemory", "MemoryRule", "guarded_memory_step", "honest_scale",
           "keep_best_regions", "memory_steps", "region_row", "trimmed_mean"]

FloatArray = NDArray[np.float64]

#: the memory rules' names
MEMORY_RULES = ("cpih_memory", "cpih_estimate")


def trimmed_mean(values: ArrayLike, f: int) -> FloatArray:
    """Coordinate-wise trimmed mean: in each coordinate the ``f`` smallest and ``f`` largest
    values are dropped and the rest averaged.

    With at most ``f`` of the values hostile, each coordinate of the result lies between the
    smallest and the largest honest value of that coordinate. When the mean of the kept values
    overflows (hostile values near the float limit) their median is returned instead.

    Examples
    --------
    >>> trimmed_mean([[0.0, 1.0], [1.0, 2.0], [2.0, 3.0], [1e300, -1e300]], 1)
    array([1.5, 1.5])
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise DimensionMismatchError(f"values must have shape (m, d), got {v.shape}")
    m = v.shape[0]
    if f < 0 or m <= 2 * f:
        raise InvalidInputError(f"trimming {f} on each side needs more than {2 * f} values, "
                                f"got {m}")
    kept = np.sort(v, axis=0)[f:m - f]
    with np.errstate(over="ignore", invalid="ignore"):
        mean = kept.mean(axis=0)
    if not np.all(np.isfinite(mean)):
        mean = np.where(np.isfinite(mean), mean, np.median(kept, axis=0))
    return np.asarray(mean)


@dataclass(frozen=True, eq=False)
class AgentMemory:
    """What a memory rule carries from one round to the next for one agent.

    Attributes
    ----------
    hull : ndarray, shape (k, d)
        The vertices of ``K``, the remembered safe hull (at most ``max_vertices``).
    seen : tuple of (int, float, ndarray)
        Per neighbour id, its imprecision size and the vertices of the hull of every value
        received from it so far (at most ``max_vertices``; planar boxes of constant size only,
        else empty): the *witnesses*.
    boxes : tuple of (int, ndarray)
        Under the distance-dependent model (planar boxes): per neighbour id, regions this
        agent built for that neighbour's values in earlier rounds, one row
        ``(centre_x, centre_y, half_width_x, half_width_y)`` each (at most ``max_vertices``):
        the witnesses of that model (``docs/agreement.md``, "Distance-dependent imprecision").
    """

    hull: FloatArray
    seen: tuple[tuple[int, float, FloatArray], ...] = ()
    boxes: tuple[tuple[int, FloatArray], ...] = ()

    def __post_init__(self) -> None:
        self.hull.flags.writeable = False
        for _j, _h, v in self.seen:
            v.flags.writeable = False
        for _j, v in self.boxes:
            v.flags.writeable = False

    @property
    def size(self) -> int:
        """How many points the memory holds (bounded by ``(neighbours + 1) * max_vertices``)."""
        return int(self.hull.shape[0] + sum(v.shape[0] for _j, _h, v in self.seen)
                   + sum(v.shape[0] for _j, v in self.boxes))

    def to_json(self) -> dict[str, Any]:
        """The memory as plain JSON values (an agent process checkpoints it; floats round-trip
        exactly through JSON)."""
        doc: dict[str, Any] = {"hull": self.hull.tolist(),
                               "seen": [[j, h, v.tolist()] for j, h, v in self.seen]}
        if self.boxes:
            doc["boxes"] = [[j, v.tolist()] for j, v in self.boxes]
        return doc

    @classmethod
    def from_json(cls, doc: Any) -> AgentMemory:
        """The inverse of :meth:`to_json`.

        Raises
        ------
        InvalidInputError
            If ``doc`` is not such a memory (a damaged checkpoint).

        Examples
        --------
        >>> m = AgentMemory(hull=np.array([[0.0, 1.0]]), seen=((3, 0.5, np.array([[2.0, 2.0]])),))
        >>> back = AgentMemory.from_json(m.to_json())
        >>> back.hull.tolist(), back.seen[0][0], back.seen[0][2].tolist()
        ([[0.0, 1.0]], 3, [[2.0, 2.0]])
        """
        try:
            hull = np.array(doc["hull"], dtype=np.float64)
            seen = tuple((int(j), float(h), np.array(v, dtype=np.float64).reshape(-1, hull.shape[1]))
                         for j, h, v in doc["seen"])
            boxes = tuple((int(j), np.array(v, dtype=np.float64).reshape(-1, 4))
                          for j, v in doc.get("boxes", []))
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise InvalidInputError(f"not a memory of cpih_memory: {exc}") from exc
        if hull.ndim != 2 or hull.shape[0] == 0 or not np.all(np.isfinite(hull)) or not all(
                np.all(np.isfinite(v)) for _j, _h, v in seen) or not all(
                np.all(np.isfinite(v)) and np.all(v[:, 2:] >= 0) for _j, v in boxes):
            raise InvalidInputError("not a memory of cpih_memory: bad hull or values")
        return cls(hull=hull, seen=seen, boxes=boxes)


@dataclass(frozen=True)
class MemoryRule(Rule, variants={"cpih_memory": {"memory": True},
                                 "cpih_estimate": {"memory": False}}):
    """Move towards the point of the remembered safe hull nearest to a robust estimate.

    Parameters
    ----------
    f : int
        Values trimmed on each side of each coordinate by the estimate (the scenario's fault
        count).
    level : int, optional
        CPIH depth level of the certified regions and of the witness test (default
        ``ceil(N / (d + 1))``); at most ``level - 1`` neighbours may be Byzantine.
    memory : bool
        Keep what earlier rounds certified and every neighbour's earlier values
        (``cpih_memory``); without, only this round's region and the own state
        (``cpih_estimate``).
    max_vertices : int
        At most this many vertices of ``K`` and of each neighbour's value hull are kept
        (bounded memory); dropping vertices can only shrink what is certified, never unsafe.
    gain : float
        The target goes this fraction of the way from the own state to the chosen point (in
        ``(0, 1]``; smaller averages the imprecision out over more rounds).
    witnesses : bool
        Planar boxes with memory only: each round, also certify the farthest point towards
        the estimate that every halfplane through it holds a point of ``K`` or one earlier
        box of ``level`` distinct neighbours (:func:`~cpih_net.geometry.pointhull.witnessed`).
        Under the distance model (``per_distance > 0``) the earlier boxes are the regions this
        agent built for the neighbour's values, each from its own state of that round
        (:func:`~cpih_net.geometry.pointhull.witnessed_boxes`, ``docs/agreement.md``).

    Attributes
    ----------
    uses_regions : bool
        Always true (the certified region is CPIH's).
    stateful : bool
        Whether the rule carries memory from round to round (:meth:`advance`).
    """

    uses_regions: ClassVar[bool] = True

    #: bisection steps of the witness search along the segment to the estimate
    SEARCH_STEPS: ClassVar[int] = 8

    f: int = 1
    level: int | None = None
    memory: bool = True
    max_vertices: int = 32
    gain: float = 1.0
    witnesses: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.f, bool) or not isinstance(self.f, (int, np.integer)) or self.f < 0:
            raise InvalidInputError(f"f must be an integer >= 0, got {self.f!r}")
        if self.level is not None and (isinstance(self.level, bool) or int(self.level) < 1):
            raise InvalidInputError(f"level must be an integer >= 1, got {self.level!r}")
        if isinstance(self.max_vertices, bool) or int(self.max_vertices) < 4:
            raise InvalidInputError(f"max_vertices must be at least 4, got {self.max_vertices!r}")
        if not 0.0 < float(self.gain) <= 1.0:
            raise InvalidInputError(f"gain must be in (0, 1], got {self.gain!r}")
        object.__setattr__(self, "f", int(self.f))
        object.__setattr__(self, "max_vertices", int(self.max_vertices))
        object.__setattr__(self, "gain", float(self.gain))
        object.__setattr__(self, "memory", bool(self.memory))
        object.__setattr__(self, "witnesses", bool(self.witnesses) and self.memory)

    @property
    def name(self) -> str:
        return "cpih_memory" if self.memory else "cpih_estimate"

    @property
    def stateful(self) -> bool:
        """Whether the rule carries memory from round to round (:meth:`advance`)."""
        return self.memory

    def with_level(self, level: int) -> MemoryRule:
        """The same rule at a fixed depth level (for rounds in which neighbours are silent)."""
        return MemoryRule(f=self.f, level=level, memory=self.memory,
                          max_vertices=self.max_vertices, gain=self.gain,
                          witnesses=self.witnesses)

    # -- the round loop's interface (cpih_net.sim.step.has_memory) ---------------------------

    def initial_memory(self, agent: int, own_state: ArrayLike) -> None:
        """The memory before round 1: nothing yet (the first round starts ``K`` from the own
        state, which is the initial state)."""
        return None

    def target_with_memory(self, own_state: FloatArray, values: FloatArray, self_index: int,
                           regions: Sequence[Region] | None, memory: AgentMemory | None
                           ) -> tuple[FloatArray, AgentMemory]:
        """One agent's round from its regions alone (the neighbours are the row numbers and
        no witness is kept: the loop calls :meth:`steps_with_memory`, which knows more)."""
        return self.advance(memory, own_state, values, self_index, regions)

    def steps_with_memory(self, memories: Sequence[AgentMemory | None], own_states: FloatArray,
                          values: FloatArray, self_index: NDArray[np.intp], sizes: FloatArray,
                          kind: str, senders: NDArray[np.intp], *, per_distance: float = 0.0
                          ) -> tuple[list[FloatArray], list[AgentMemory]]:
        """A batch's targets and new memories (what :func:`memory_steps` moves by); the round
        loop's call (:func:`cpih_net.sim.step.guarded_steps`)."""
        from scipy.spatial import QhullError

        if not per_distance and _among_boxes(values, self_index, sizes, kind):
            try:
                return self.advance_among_boxes(memories, own_states, values, self_index,
                                                sizes, senders)
            except QhullError:  # one agent's region near the float limits: row by row below
                pass
        targets: list[FloatArray] = []
        kept: list[AgentMemory | None] = []
        for b in range(own_states.shape[0]):
            h: AgentMemory | None
            try:
                t, h = self.advance(memories[b], own_states[b], values[b], int(self_index[b]),
                                    sizes=sizes[b], kind=kind, senders=senders[b].tolist(),
                                    per_distance=per_distance)
            except QhullError:
                # qhull cannot build this round's region (coordinates near the largest floats,
                # left by values beyond the resilience bound): the agent stays and remembers
                # what it did, which is safe
                t, h = np.array(own_states[b], dtype=np.float64), memories[b]
            targets.append(t)
            kept.append(h)
        return targets, kept  # type: ignore[return-value]

    @staticmethod
    def memory_from_json(doc: Any) -> AgentMemory | None:
        """A checkpointed memory (:meth:`AgentMemory.to_json`) back."""
        return None if doc is None else AgentMemory.from_json(doc)

    # -- the pieces ------------------------------------------------------------------------

    def estimate(self, values: FloatArray, self_index: int) -> FloatArray:
        """The robust estimate ``m_i`` (the own state when there are too few values)."""
        if values.shape[0] <= 2 * self.f:
            return np.array(values[self_index], dtype=np.float64)
        return trimmed_mean(values, self.f)

    def certified(self, own_state: FloatArray, values: FloatArray, self_index: int,
                  regions: Sequence[Region]) -> ConvexPolytope:
        """This round's certified region: CPIH's with self-trust."""
        return cpih_region(list(regions), level=self.level, self_index=self_index)

    def remember(self, memory: AgentMemory | None, own_state: FloatArray,
                 region_vertices: FloatArray) -> FloatArray:
        """``K`` grown by the own state and a certified region: its bounded vertices."""
        parts = [own_state.reshape(1, -1), region_vertices.reshape(-1, own_state.size)]
        if memory is not None and self.memory:
            parts.insert(0, memory.hull)
        return bounded_vertices(hull_vertices(np.vstack(parts)), self.max_vertices)

    def _seen(self, memory: AgentMemory | None, values: FloatArray, self_index: int,
              senders: Sequence[int], sizes: FloatArray
              ) -> tuple[tuple[int, float, FloatArray], ...]:
        old = {j: (h, v) for j, h, v in memory.seen} if memory is not None else {}
        out = []
        for k, j in enumerate(senders):
            if k == self_index:
                continue
            row = values[k].reshape(1, -1)
            prev = old.get(int(j))
            pts = row if prev is None else np.vstack([prev[1], row])
            out.append((int(j), float(sizes[k]),
                        bounded_vertices(hull_vertices(pts), self.max_vertices)))
        # neighbours not heard this round keep what they showed before
        heard = {j for j, _h, _v in out}
        out.extend((j, h, v) for j, (h, v) in old.items() if j not in heard)
        return tuple(sorted(out, key=lambda item: item[0]))

    def _seen_regions(self, memory: AgentMemory | None, regions: Sequence[Region],
                      self_index: int, senders: Sequence[int]
                      ) -> tuple[tuple[int, FloatArray], ...]:
        """The distance model's witnesses after this round: per neighbour, the regions built
        for its values (this round's added), at most ``max_vertices`` of them
        (:func:`keep_best_regions`)."""
        old = dict(memory.boxes) if memory is not None else {}
        out = []
        for k, j in enumerate(senders):
            if k == self_index:
                continue
            row = region_row(regions[k])
            if row is None:  # not a box (cannot happen for the box kind): no witness
                continue
            prev = old.get(int(j))
            rows = row[None, :] if prev is None else np.vstack([prev, row[None, :]])
            out.append((int(j), keep_best_regions(rows, self.max_vertices)))
        heard = {j for j, _v in out}
        out.extend((j, v) for j, v in old.items() if j not in heard)
        return tuple(sorted(out, key=lambda item: item[0]))

    def _reach(self, hull: FloatArray, start: FloatArray, goal: FloatArray,
               seen: tuple[tuple[int, float, FloatArray], ...], level: int
               ) -> FloatArray | None:
        """The farthest point of the segment ``start -> goal`` found witnessed, or ``None``."""
        centres = np.vstack([v for _j, _h, v in seen])
        widths = np.concatenate([np.full(len(v), h) for _j, h, v in seen])
        owner = np.concatenate([np.full(len(v), n, dtype=np.intp)
                                for n, (_j, _h, v) in enumerate(seen)])

        def ok(t: float) -> bool:
            return witnessed_arrays((1.0 - t) * start + t * goal, hull, centres, widths, owner,
                                    level)

        return self._bisect(ok, start, goal)

    def _reach_boxes(self, hull: FloatArray, start: FloatArray, goal: FloatArray,
                     boxes: tuple[tuple[int, FloatArray], ...], level: int
                     ) -> FloatArray | None:
        """:meth:`_reach` with the distance model's remembered regions as the witnesses."""
        rows = np.vstack([v for _j, v in boxes])
        owner = np.concatenate([np.full(len(v), n, dtype=np.intp)
                                for n, (_j, v) in enumerate(boxes)])
        centres, half = rows[:, :2], rows[:, 2:]

        def ok(t: float) -> bool:
            return witnessed_boxes((1.0 - t) * start + t * goal, hull, centres, half, owner,
                                   level)

        return self._bisect(ok, start, goal)

    def _bisect(self, ok: Callable[[float], bool], start: FloatArray, goal: FloatArray
                ) -> FloatArray | None:
        """The farthest point of ``start -> goal`` that ``ok`` passes (at the bisection's
        resolution), or ``None``."""
        if ok(1.0):
            return goal.copy()
        lo, hi = 0.0, 1.0
        for _ in range(self.SEARCH_STEPS):
            mid = 0.5 * (lo + hi)
            if ok(mid):
                lo = mid
            else:
                hi = mid
        return None if lo == 0.0 else np.asarray((1.0 - lo) * start + lo * goal)

    def choose(self, hull: FloatArray, own_state: FloatArray, estimate: FloatArray
               ) -> FloatArray:
        """The target: ``x + gain (p - x)`` for ``p`` the point of ``conv(hull)`` nearest to
        ``estimate`` (in ``conv(hull)`` too, as the own state ``x`` is)."""
        p = nearest_in_hull(hull, estimate)
        if not np.all(np.isfinite(p)):  # overflow near a hull reaching 1e300: stay (x is in K)
            p = np.array(own_state, dtype=np.float64)
        if self.gain == 1.0:
            return p
        return np.asarray((1.0 - self.gain) * own_state + self.gain * p)

    def _finish(self, memory: AgentMemory | None, x: FloatArray, vals: FloatArray,
                self_index: int, region_vertices: FloatArray, senders: Sequence[int],
                sizes: FloatArray | None, kind: str,
                distance_regions: Sequence[Region] | None = None
                ) -> tuple[FloatArray, AgentMemory]:
        hull = self.remember(memory, x, region_vertices)
        m = self.estimate(vals, self_index)
        seen: tuple[tuple[int, float, FloatArray], ...] = ()
        if distance_regions is not None:  # the distance model: regions depend on the receiver
            boxes: tuple[tuple[int, FloatArray], ...] = ()
            if self.witnesses and x.size == 2 and kind == "box":
                boxes = self._seen_regions(memory, distance_regions, self_index, senders)
                start = nearest_in_hull(hull, m)
                scale = honest_scale(distance_regions, self_index, self.f)
                if boxes and float(np.linalg.norm(m - start)) > 1e-3 * scale:
                    level = resolve_level(len(vals), 2, self.level)
                    found = self._reach_boxes(hull, start, m, boxes, level)
                    points = [] if found is None else [found]
                    if found is None or np.any(found != m):
                        # the witnessed set is convex (docs/agreement.md): when the estimate
                        # is out of reach, look along the rays towards every value received
                        # too (each clamped, per coordinate, into the range the trimming keeps,
                        # so that no far value makes a far goal), and keep every point found
                        for goal in _ray_goals(vals, self_index, self.f, start):
                            more = self._reach_boxes(hull, start, goal, boxes, level)
                            if more is not None:
                                points.append(more)
                    if points:
                        hull = bounded_vertices(hull_vertices(np.vstack([hull, *points])),
                                                self.max_vertices)
            return self.choose(hull, x, m), AgentMemory(hull=hull, boxes=boxes)
        if self.witnesses and x.size == 2 and kind == "box" and sizes is not None:
            seen = self._seen(memory, vals, self_index, senders, sizes)
            start = nearest_in_hull(hull, m)
            # a search for less than a thousandth of the imprecision is not worth its cost
            if float(np.linalg.norm(m - start)) > 1e-3 * float(np.max(sizes)):
                level = resolve_level(len(vals), 2, self.level)
                reached = self._reach(hull, start, m, seen, level)
                if reached is not None:
                    hull = bounded_vertices(hull_vertices(np.vstack([hull, reached])),
                                            self.max_vertices)
        return self.choose(hull, x, m), AgentMemory(hull=hull, seen=seen)

    # -- one agent, one round ------------------------------------------------------------

    def advance(self, memory: AgentMemory | None, own_state: ArrayLike, values: ArrayLike,
                self_index: int, regions: Sequence[Region] | None = None, *,
                sizes: ArrayLike | None = None, kind: str = "box",
                senders: Sequence[int] | None = None, per_distance: float = 0.0
                ) -> tuple[FloatArray, AgentMemory]:
        """One round: the target and the new memory.

        Parameters
        ----------
        memory : AgentMemory or None
            What the agent remembers (``None``: nothing yet).
        own_state, values, self_index, regions
            As for :meth:`~cpih_net.sim.rules.UpdateRule.target`; ``regions`` may be left out
            when ``sizes`` (one per row of ``values``) and ``kind`` are given.
        sizes, kind
            The neighbours' imprecision sizes and region kind (the witness test needs them).
        senders : sequence of int, optional
            The neighbour id of each row (default: the row numbers).
        per_distance : float
            The growth ``b`` of the distance-dependent model (0: constant sizes; ``sizes`` are
            then its constant parts ``a``): the regions are
            :func:`~cpih_net.geometry.distance.distance_region`'s around each value, seen from
            the own state, and the witnesses are those regions (planar boxes).
        """
        x = np.asarray(own_state, dtype=np.float64).reshape(-1)
        vals = np.array(values, dtype=np.float64)
        if vals.ndim != 2 or vals.shape[1] != x.size:
            raise DimensionMismatchError(f"values have shape {vals.shape}, own state {x.shape}")
        if not np.all(np.isfinite(vals)) or not np.all(np.isfinite(x)):
            raise InvalidInputError("received values must be finite")
        vals[self_index] = x
        size = None if sizes is None else np.asarray(sizes, dtype=np.float64).reshape(-1)
        if regions is None:
            if size is None:
                raise InvalidInputError("the memory rule needs regions or sizes")
            from cpih_net.sim.step import build_regions

            regions = build_regions(vals, self_index, size, kind, per_distance)
        elif per_distance:
            raise InvalidInputError("with per_distance the memory rule builds its own regions "
                                    "(give sizes, not regions)")
        region = self.certified(x, vals, self_index, regions)
        ids = list(range(len(vals))) if senders is None else [int(j) for j in senders]
        return self._finish(memory, x, vals, self_index, region.vertices, ids, size, kind,
                            distance_regions=regions if per_distance else None)

    def target(self, own_state: FloatArray, values: FloatArray, self_index: int,
               regions: Sequence[Region] | None = None) -> FloatArray | None:
        """The stateless step (no memory of earlier rounds): ``cpih_estimate``'s target."""
        if regions is None:
            raise InvalidInputError("the memory rule needs one region per neighbour")
        x = np.asarray(own_state, dtype=np.float64)
        plain = self if not self.memory else MemoryRule(
            f=self.f, level=self.level, memory=False, max_vertices=self.max_vertices,
            gain=self.gain)
        return plain.advance(None, x, values, self_index, regions)[0]

    def advance_among_boxes(self, memories: Sequence[AgentMemory | None], own_states: FloatArray,
                            values: FloatArray, self_index: NDArray[np.intp],
                            sizes: FloatArray, senders: NDArray[np.intp]
                            ) -> tuple[list[FloatArray], list[AgentMemory]]:
        """:meth:`advance` for planar agents whose neighbours are boxes of one size each.

        ``own_states (B, 2)``; ``values (B, m, 2)`` with each own row already the own state;
        ``sizes (B, m)`` (the other rows of each one positive and equal); ``senders (B, m)``.
        The certified regions come from :func:`~cpih_net.geometry.cpih_regions_of_boxes`
        (the same regions as the general route, computed together).
        """
        batch, m = values.shape[0], values.shape[1]
        keep = np.arange(m)[None, :] != self_index[:, None]
        centres = values[keep].reshape(batch, m - 1, 2)
        half = sizes[keep].reshape(batch, m - 1)[:, 0]
        regions = cpih_regions_of_boxes(own_states, centres, np.column_stack([half, half]),
                                        level=self.level, self_trust=True)
        targets, kept = [], []
        for b in range(batch):
            t, mem = self._finish(memories[b], own_states[b], values[b], int(self_index[b]),
                                  regions[b].vertices, senders[b].tolist(), sizes[b], "box")
            targets.append(t)
            kept.append(mem)
        return targets, kept


def region_row(region: Region) -> FloatArray | None:
    """A box region as one row ``(centre, half-widths)`` (a point: half-widths 0); ``None``
    for any other region.

    Examples
    --------
    >>> from cpih_net.geometry import Box, Point
    >>> region_row(Box([1.0, 2.0], [0.5, 0.25])).tolist(), region_row(Point([3.0, 4.0])).tolist()
    ([1.0, 2.0, 0.5, 0.25], [3.0, 4.0, 0.0, 0.0])
    """
    if isinstance(region, Box):
        return np.concatenate([region.center, region.half_widths])
    if isinstance(region, Point):
        c = np.asarray(region.center, dtype=np.float64)
        return np.concatenate([c, np.zeros_like(c)])
    return None


def keep_best_regions(rows: FloatArray, limit: int) -> FloatArray:
    """At most ``limit`` of the box rows ``(cx, cy, hx, hy)``: for each of ``limit`` fixed
    directions ``u`` the box whose support ``u.c + |u_x| h_x + |u_y| h_y`` is smallest (the
    box that fits in the most halfplanes ``{u.y <= t}``), a subset of the rows, in their order.

    A box lies in a halfplane ``{y : u.y <= t}`` exactly when its support in ``u`` is at most
    ``t``, and the support is linear in the row: a subset only loses halfplanes, never certifies
    more (safety needs nothing of which subset is kept).

    Examples
    --------
    >>> rows = np.array([[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.5, 0.5], [0.0, 0.0, 2.0, 2.0],
    ...                  [5.0, 0.0, 0.1, 0.1], [0.0, 5.0, 0.1, 0.1], [-5.0, 0.0, 0.1, 0.1]])
    >>> keep_best_regions(rows, 4)[:, :2].tolist()  # the far ones: each fits the most in some u
    [[5.0, 0.0], [0.0, 5.0], [-5.0, 0.0]]
    """
    if len(rows) <= limit:
        return rows
    theta = 2.0 * np.pi * np.arange(limit) / limit
    u = np.column_stack([np.cos(theta), np.sin(theta)])
    with np.errstate(over="ignore", invalid="ignore"):  # a liar's far rows: inf, dropped
        support = rows[:, :2] @ u.T + rows[:, 2:] @ np.abs(u).T
    return rows[np.unique(np.argmin(support, axis=0))]


def _ray_goals(vals: FloatArray, self_index: int, f: int, start: FloatArray
               ) -> list[FloatArray]:
    """The other values, each clamped per coordinate into ``[f-th smallest, f-th largest]`` of
    the values (the range the trimmed mean keeps: within the honest values' range), distinct
    and not ``start``."""
    m = vals.shape[0]
    if m > 2 * f:
        ordered = np.sort(vals, axis=0)
        lo, hi = ordered[f], ordered[m - 1 - f]
    else:
        lo, hi = vals[self_index], vals[self_index]
    goals: list[FloatArray] = []
    for k in range(m):
        if k == self_index:
            continue
        g = np.minimum(np.maximum(vals[k], lo), hi)
        if np.any(g != start) and not any(np.array_equal(g, h) for h in goals):
            goals.append(g)
    return goals


def honest_scale(regions: Sequence[Region], self_index: int, f: int) -> float:
    """A size of this round's regions that ``f`` liars cannot raise: the largest half-width
    of each neighbour's region, the ``f`` largest of them dropped (0 when none is left).

    Examples
    --------
    >>> from cpih_net.geometry import Box, Point
    >>> regs = [Point([0.0, 0.0]), Box([1.0, 0.0], [0.1, 0.2]), Box([9.0, 9.0], [1e9, 1e9])]
    >>> honest_scale(regs, 0, 1)
    0.2
    """
    sizes = []
    for k, r in enumerate(regions):
        if k == self_index:
            continue
        row = region_row(r)
        sizes.append(0.0 if row is None else float(np.max(row[row.size // 2:])))
    kept = np.sort(np.array(sizes))[:max(len(sizes) - f, 0)]
    return float(kept[-1]) if kept.size else 0.0


def _among_boxes(values: FloatArray, idx: NDArray[np.intp], size: FloatArray, kind: str) -> bool:
    """Planar agents whose other neighbours are boxes of one positive size per agent."""
    if kind != "box" or values.shape[0] == 0 or values.shape[2] != 2 or values.shape[1] < 2:
        return False
    rows = np.arange(size.shape[0])
    peers = size.copy()
    peers[rows, idx] = size[rows, (idx + 1) % size.shape[1]]
    return bool((peers > 0).all() and (peers == peers[:, :1]).all())


def memory_steps(rule: MemoryRule, memories: Sequence[AgentMemory | None], own_states: ArrayLike,
                 values: ArrayLike, self_index: ArrayLike, *, sizes: ArrayLike,
                 kind: str = "box", alpha: float, senders: ArrayLike | None = None
                 ) -> tuple[FloatArray, NDArray[np.bool_], list[AgentMemory]]:
    """One round of a memory rule for a batch of agents with neighbourhoods of one size.

    The counterpart of :func:`~cpih_net.sim.step.agent_steps` for a rule with memory: the
    same inputs plus each agent's memory, and the new memories out.

    Returns
    -------
    states : ndarray, shape (B, d)
    empty : ndarray of bool, shape (B,)
        Always false (the self-trust region holds the own state).
    memories : list of AgentMemory
        Each agent's new memory.

    ``senders (B, m)`` are the neighbour ids of the rows (default: the row numbers).

    Examples
    --------
    >>> rule = MemoryRule(f=1)
    >>> x = np.array([[0.0], [1.0], [2.0]])
    >>> vals = np.broadcast_to(x.reshape(1, 3, 1), (3, 3, 1)).copy()
    >>> states, empty, mem = memory_steps(rule, [None] * 3, x, vals, [0, 1, 2],
    ...                                   sizes=np.zeros((3, 3)), alpha=0.5)
    >>> states.ravel(), [m.hull.ravel().tolist() for m in mem]
    (array([0.5, 1. , 1.5]), [[0.0, 1.0], [1.0], [1.0, 2.0]])
    """
    from cpih_net.sim.step import guarded_steps  # (the step imports the rules)

    steps = guarded_steps(rule, own_states, values, self_index, sizes=sizes, kind=kind,
                          alpha=alpha, memory=list(memories), senders=senders)
    assert steps.memory is not None
    return steps.states, steps.empty, steps.memory


def guarded_memory_step(rule: MemoryRule, memory: AgentMemory | None, own_state: ArrayLike,
                        values: ArrayLike, self_index: int, *, sizes: ArrayLike, kind: str,
                        alpha: float, neighbourhood: int, dim: int,
                        senders: Sequence[int] | None = None
                        ) -> tuple[FloatArray, bool, AgentMemory | None]:
    """One agent's round of a memory rule over the neighbours *heard*, safe when some are silent.

    The counterpart of :func:`~cpih_net.sim.faults.guarded_step`: the certified region keeps the
    depth level of the full neighbourhood (``neighbourhood`` regions, the agent included), and
    an agent that heard fewer regions than that level stays put with its memory unchanged
    (*starved*). With every neighbour heard this is exactly one row of :func:`memory_steps`
    (the simulator's computation, bit for bit).

    Returns
    -------
    (state, starved, memory)
        ``senders`` are the neighbour ids of the rows heard (default: the row numbers).

    Examples
    --------
    >>> rule = MemoryRule(f=1)
    >>> state, starved, memory = guarded_memory_step(
    ...     rule, None, [0.0], [[0.0], [1.0]], 0, sizes=[0.0, 0.0], kind="box", alpha=0.5,
    ...     neighbourhood=6, dim=1)
    >>> state, starved, memory
    (array([0.]), True, None)
    """
    x = np.array(own_state, dtype=np.float64).reshape(-1)
    vals = np.asarray(values, dtype=np.float64)
    heard = len(vals)
    if heard < neighbourhood:
        level = rule.level if rule.level is not None else math.ceil(neighbourhood / (dim + 1))
        if heard < level:
            return x, True, memory
        rule = rule.with_level(level)
    ids = None if senders is None else np.asarray(senders, dtype=np.intp)[None, :]
    states, _empty, kept = memory_steps(rule, [memory], x[None, :], vals[None, :, :],
                                        [self_index],
                                        sizes=np.asarray(sizes, dtype=np.float64)[None, :],
                                        kind=kind, alpha=alpha, senders=ids)
    return states[0], False, kept[0]
