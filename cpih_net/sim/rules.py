"""Update rules behind one interface.

A rule maps what a normal agent knows in one round, its own exact state and one observed value
per neighbour (and, for the imprecision-aware rules, one region per neighbour), to a *target*
point; the agent then moves ``x <- x + alpha_r (target - x)``. A rule that finds no admissible
target (an empty safe region) returns ``None`` and the agent stays put.

========================  ==================================================================
name                      target
========================  ==================================================================
``cpih``                  a safe point of the CPIH safe region of the neighbours' regions
                          (the paper)
``cpih_self``             the same with self-trust: only subsets that contain the agent
``centerpoint``           a point of the centerpoint region of the observed values, which
                          are taken as exact (Abbas et al. 2022); fails under imprecision
``vaidya_garg``           a point of the Vaidya-Garg safe area: the intersection of the hulls
                          of all ``(N - F)``-subsets of the observed values
``wmsr``                  coordinate-wise W-MSR: per coordinate, drop up to ``F`` values
                          above and ``F`` below the agent's own, average the rest
``mean``                  the plain average (not resilient; a reference)
========================  ==================================================================

**The Vaidya-Garg safe area is a Tukey depth region.** For points ``P`` (``|P| = N``) and
``p`` in R^d: ``p`` is outside ``conv(S)`` for some ``S`` of size ``N - F`` iff a hyperplane
strictly separates ``p`` from ``S``, i.e. iff some open halfspace ``{x : u.x > u.p}`` contains at
least ``N - F`` points, i.e. iff the closed halfspace ``{x : u.x <= u.p}`` contains at most ``F``
points. So ``p`` lies in every such hull iff every closed halfspace with ``p`` on its boundary
contains at least ``F + 1`` points: the safe area is exactly the Tukey depth region at level
``F + 1``. This replaces ``C(N, F)`` hull intersections by one depth region, and the tests check
it against the enumeration.

Examples
--------
>>> rule = make_rule("mean")
>>> rule.target(np.zeros(2), np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 3.0]]), 0)
array([2., 1.])
>>> wmsr = make_rule("wmsr", f=1)
>>> wmsr.target(np.array([0.0]), np.array([[0.0], [1.0], [100.0], [-2.0]]), 0)
array([0.5])
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from cpih_net.errors import InvalidInputError
from cpih_net.geometry import (
    ConvexPolytope,
    Region,
    centerpoint_region,
    choose_point,
    safe_point,
    tukey_region,
)
from cpih_net.geometry.boxes import chebyshev_centres, frames_of_boxes, rings_of_boxes
from cpih_net.geometry.depth import resolve_level

__all__ = [
    "RULES",
    "CenterpointRule",
    "CpihRule",
    "MeanRule",
    "UpdateRule",
    "VaidyaGargRule",
    "WmsrRule",
    "make_rule",
    "step_size",
]

FloatArray = NDArray[np.float64]


@runtime_checkable
class UpdateRule(Protocol):
    """What every update rule provides.

    Attributes
    ----------
    name : str
        The rule's name in scenarios and results.
    uses_regions : bool
        Whether :meth:`target` reads ``regions`` (the caller builds them only then).
    """

    name: str
    uses_regions: bool

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        """The point to move towards, or ``None`` to stay put.

        Parameters
        ----------
        own_state : ndarray, shape (d,)
            The agent's exact state (equal to ``values[self_index]``).
        values : ndarray, shape (m, d)
            One observed value per neighbour, the agent's own state at ``self_index``.
        self_index : int
            The agent's row in ``values``.
        regions : sequence of Region, optional
            One region per row of ``values`` (a Point at ``self_index``); required when
            :attr:`uses_regions` is true.
        """
        ...


class CpihRule:
    """CPIH: move towards a safe point of the neighbours' CPIH safe region.

    Parameters
    ----------
    safe_point : {"chebyshev", "nearest", "centroid"}
        How the point is chosen inside the safe region.
    level : int, optional
        Depth level (default ``ceil(N / (d + 1))``, which the paper's bound needs).
    self_trust : bool
        Intersect only over subsets containing the agent itself (a larger region, still safe).

    Notes
    -----
    In the plane, with every neighbour's region a box of one size (the paper's setting), the
    batch route :meth:`targets_among_boxes` is used (by :func:`~cpih_net.sim.step.agent_step`
    as well): the same regions, with one difference in the choice of point: a region that
    contains the agent's own state and lies within 800 tolerances of it (``8e-7`` of the
    adversary-independent scale of ``docs/geometry.md``, "Numerical model") gives the own state
    itself, without being clipped.
    """

    uses_regions = True

    def __init__(
        self, safe_point: str = "chebyshev", level: int | None = None, self_trust: bool = False
    ) -> None:
        if safe_point not in ("chebyshev", "nearest", "centroid"):
            raise InvalidInputError(f"unknown safe point rule {safe_point!r}")
        self.safe_point = safe_point
        self.level = level
        self.self_trust = self_trust
        self.name = "cpih_self" if self_trust else "cpih"

    def __repr__(self) -> str:
        return (f"CpihRule(safe_point={self.safe_point!r}, level={self.level!r}, "
                f"self_trust={self.self_trust!r})")

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        if regions is None:
            raise InvalidInputError("the CPIH rule needs one region per neighbour")
        point = safe_point(
            list(regions),
            own_state,
            rule=self.safe_point,
            self_index=self_index if self.self_trust else None,
            level=self.level,
        )
        return None if point is None else np.asarray(point, dtype=np.float64)

    def targets_among_boxes(
        self, own_states: FloatArray, centres: FloatArray, half_widths: FloatArray
    ) -> list[FloatArray | None]:
        """:meth:`target` for a batch of planar agents whose neighbours are boxes of one size.

        ``own_states (B, 2)``, ``centres (B, M, 2)`` (the other neighbours' observed values),
        ``half_widths (B, 2)`` positive. The same regions as :meth:`target` on the region
        objects, computed together (:func:`~cpih_net.geometry.cpih_regions_of_boxes`).
        """
        level = resolve_level(centres.shape[1] + 1, 2, self.level)
        frames = frames_of_boxes(own_states, centres, half_widths, level)
        tol = frames.tol
        rings = rings_of_boxes(own_states, centres, half_widths, level, self.self_trust, frames,
                               snap=True)
        if self.safe_point == "chebyshev":
            return chebyshev_centres(rings, tol)
        return [None if ring.shape[0] == 0 else
                choose_point(ConvexPolytope.polygon(ring, float(tol[b])), own_states[b],
                             self.safe_point)
                for b, ring in enumerate(rings)]


class CenterpointRule:
    """Move towards a point of the centerpoint region of the observed values.

    The values are taken as exact points: this is the method of Abbas et al. (2022), which is
    safe without imprecision and leaves the hull of the normal states with it.
    """

    uses_regions = False
    name = "centerpoint"

    def __init__(self, safe_point: str = "chebyshev") -> None:
        self.safe_point = safe_point

    def __repr__(self) -> str:
        return f"CenterpointRule(safe_point={self.safe_point!r})"

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        return choose_point(centerpoint_region(values), own_state, self.safe_point)


class VaidyaGargRule:
    """Move towards a point of the Vaidya-Garg safe area of the observed values.

    The safe area, the intersection of the convex hulls of all ``(N - f)``-subsets, is computed
    as the Tukey depth region at level ``f + 1`` (proof in the module notes).

    Parameters
    ----------
    f : int
        The number of faults tolerated.
    safe_point : {"chebyshev", "nearest", "centroid"}
    """

    uses_regions = False
    name = "vaidya_garg"

    def __init__(self, f: int = 1, safe_point: str = "chebyshev") -> None:
        if f < 0:
            raise InvalidInputError(f"f must be >= 0, got {f}")
        self.f = f
        self.safe_point = safe_point

    def __repr__(self) -> str:
        return f"VaidyaGargRule(f={self.f!r}, safe_point={self.safe_point!r})"

    def safe_area(self, values: FloatArray) -> ConvexPolytope | None:
        """The safe area of ``values``, or ``None`` when ``f >= len(values)`` (no subsets)."""
        if self.f >= len(values):
            return None
        return tukey_region(values, self.f + 1)

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        area = self.safe_area(values)
        return None if area is None else choose_point(area, own_state, self.safe_point)


class WmsrRule:
    """Coordinate-wise W-MSR with equal weights.

    In each coordinate, the ``f`` largest values strictly above the agent's own and the ``f``
    smallest strictly below it are dropped (all of them when there are fewer), and the target
    is the mean of the rest, the agent's own value included.
    """

    uses_regions = False
    name = "wmsr"

    def __init__(self, f: int = 1) -> None:
        if f < 0:
            raise InvalidInputError(f"f must be >= 0, got {f}")
        self.f = f

    def __repr__(self) -> str:
        return f"WmsrRule(f={self.f!r})"

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        result = np.empty(values.shape[1])
        for k in range(values.shape[1]):
            column = np.sort(values[:, k])
            own = own_state[k]
            above = int(np.count_nonzero(column > own))
            below = int(np.count_nonzero(column < own))
            kept = column[min(self.f, below) : len(column) - min(self.f, above)]
            result[k] = kept.mean()
        return result


class MeanRule:
    """The plain average of the observed values (no resilience at all)."""

    uses_regions = False
    name = "mean"

    def __repr__(self) -> str:
        return "MeanRule()"

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        return np.asarray(values.mean(axis=0))


def _cpih_self(**params: Any) -> CpihRule:
    return CpihRule(self_trust=True, **params)


#: rule name -> constructor taking the rule's keyword parameters
RULES: dict[str, Callable[..., UpdateRule]] = {
    "cpih": CpihRule,
    "cpih_self": _cpih_self,
    "centerpoint": CenterpointRule,
    "vaidya_garg": VaidyaGargRule,
    "wmsr": WmsrRule,
    "mean": MeanRule,
}

#: the parameters each rule accepts, for building a rule from a scenario
RULE_PARAMETERS: dict[str, tuple[str, ...]] = {
    "cpih": ("safe_point", "level"),
    "cpih_self": ("safe_point", "level"),
    "centerpoint": ("safe_point",),
    "vaidya_garg": ("f", "safe_point"),
    "wmsr": ("f",),
    "mean": (),
}


def make_rule(name: str, **params: Any) -> UpdateRule:
    """Build the rule called ``name`` with its keyword parameters.

    Raises
    ------
    InvalidInputError
        For an unknown name or a parameter the rule does not take.
    """
    try:
        factory = RULES[name]
    except KeyError:
        raise InvalidInputError(
            f"unknown update rule {name!r} (choose from {', '.join(RULES)})"
        ) from None
    unknown = sorted(set(params) - set(RULE_PARAMETERS[name]))
    if unknown:
        raise InvalidInputError(f"rule {name!r} takes no parameter {', '.join(unknown)}")
    return factory(**params)


def step_size(alpha: float, schedule: str, round: int) -> float:
    """The step size of ``round`` (``>= 1``): ``alpha``, ``alpha / r`` or ``alpha / sqrt(r)``.

    Examples
    --------
    >>> step_size(0.5, "inverse", 4), step_size(0.5, "inverse_sqrt", 4)
    (0.125, 0.25)
    """
    if schedule == "constant":
        return alpha
    if schedule == "inverse":
        return alpha / max(round, 1)
    if schedule == "inverse_sqrt":
        return alpha / math.sqrt(max(round, 1))
    raise InvalidInputError(f"unknown step size schedule {schedule!r}")
