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
``cpih_memory``           the point of the agent's remembered safe hull (every region it
                          certified, and witnessed points) nearest to a trimmed mean
                          (:mod:`cpih_net.sim.rules_memory`, ``docs/agreement.md``)
``cpih_estimate``         the same without memory: this round's ``cpih_self`` region only
========================  ==================================================================

**The Vaidya-Garg safe area is a Tukey depth region.** For points ``P`` (``|P| = N``) and
``p`` in R^d: ``p`` is outside ``conv(S)`` for some ``S`` of size ``N - F`` iff a hyperplane
strictly separates ``p`` from ``S``, i.e. iff some open halfspace ``{x : u.x > u.p}`` contains at
least ``N - F`` points, i.e. iff the closed halfspace ``{x : u.x <= u.p}`` contains at most ``F``
points. So ``p`` lies in every such hull iff every closed halfspace with ``p`` on its boundary
contains at least ``F + 1`` points: the safe area is exactly the Tukey depth region at level
``F + 1``. This replaces ``C(N, F)`` hull intersections by one depth region, and the tests check
it against the enumeration.

A rule is one frozen dataclass whose fields are its parameters, a subclass of :class:`Rule`
that registers itself in :data:`RULES` under its name (``class WmsrRule(Rule, name="wmsr")``).
The scenario loader, ``cpih simulate --help`` and the campaigns read the names and the
parameters from there: adding a rule is adding its class (and its row in the table above)
and its tests. A parameter the scenario's ``[rule]`` table has (``safe_point``, ``level``,
``f``: the scenario's fault count) is passed from there; any other comes from
``[rule.params]``.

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
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from cpih_net.errors import InvalidInputError
from cpih_net.geometry import (
    SAFE_POINT_RULES,
    ConvexPolytope,
    Region,
    SafePointRule,
    centerpoint_region,
    choose_point,
    safe_point,
    tukey_region,
)
from cpih_net.geometry.boxes import chebyshev_centres, frames_of_boxes, rings_of_boxes
from cpih_net.geometry.depth import resolve_level
from cpih_net.sim.registry import Registry

__all__ = [
    "RULES",
    "CenterpointRule",
    "CpihRule",
    "MeanRule",
    "Rule",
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

    @property
    def name(self) -> str: ...

    @property
    def uses_regions(self) -> bool: ...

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


#: rule name -> :class:`~cpih_net.sim.registry.Entry` (call it with the rule's parameters)
RULES: Registry[Rule] = Registry("update rule")


class Rule:
    """Base of the built-in rules: a frozen dataclass whose fields are the rule's parameters.

    A subclass given a ``name``, or ``variants`` (names, each with some parameters fixed), is
    registered in :data:`RULES`::

        @dataclass(frozen=True)
        class MyRule(Rule, name="my_rule"):
            \"\"\"One line the help shows.\"\"\"
            f: int = 1
            def target(self, own_state, values, self_index, regions=None): ...
    """

    #: the name the class is registered under
    rule_name: ClassVar[str] = ""
    #: whether :meth:`target` reads ``regions``
    uses_regions: ClassVar[bool] = False

    def __init_subclass__(cls, *, name: str | None = None,
                          variants: dict[str, dict[str, Any]] | None = None,
                          **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if name is not None:
            cls.rule_name = name
            RULES.add(name, cls)
        for variant, preset in (variants or {}).items():
            cls.rule_name = cls.rule_name or variant
            RULES.add(variant, cls, preset)

    @property
    def name(self) -> str:
        """The rule's name in scenarios and results."""
        return type(self).rule_name

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        """See :meth:`UpdateRule.target`."""
        raise NotImplementedError


#: a ``safe_point`` field: its accepted names are :data:`~cpih_net.geometry.SafePointRule`'s
_SAFE_POINT = {"annotation": SafePointRule}


def _check_safe_point(value: str) -> None:
    if value not in SAFE_POINT_RULES:
        raise InvalidInputError(f"unknown safe point rule {value!r} "
                                f"(choose from {', '.join(map(repr, SAFE_POINT_RULES))})")


def _check_faults(f: int) -> None:
    if f < 0:
        raise InvalidInputError(f"f must be >= 0, got {f}")


@dataclass(frozen=True)
class CpihRule(Rule, variants={"cpih": {"self_trust": False}, "cpih_self": {"self_trust": True}}):
    """CPIH: move towards a safe point of the neighbours' CPIH safe region.

    Parameters
    ----------
    safe_point : {"chebyshev", "nearest", "centroid"}
        How the point is chosen inside the safe region.
    level : int, optional
        Depth level (default ``ceil(N / (d + 1))``, which the paper's bound needs).
    self_trust : bool
        Intersect only over subsets containing the agent itself (a larger region, still safe):
        the rule ``cpih_self``.

    Notes
    -----
    In the plane, with every neighbour's region a box of one size (the paper's setting), the
    batch route :meth:`targets_among_boxes` is used (by :func:`~cpih_net.sim.step.agent_step`
    as well): the same regions, with one difference in the choice of point: a region that
    contains the agent's own state and lies within 800 tolerances of it (``8e-7`` of the
    adversary-independent scale of ``docs/geometry.md``, "Numerical model") gives the own state
    itself, without being clipped.
    """

    uses_regions: ClassVar[bool] = True

    safe_point: str = field(default="chebyshev", metadata=_SAFE_POINT)
    level: int | None = None
    self_trust: bool = False

    def __post_init__(self) -> None:
        _check_safe_point(self.safe_point)

    @property
    def name(self) -> str:
        return "cpih_self" if self.self_trust else "cpih"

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


@dataclass(frozen=True)
class CenterpointRule(Rule, name="centerpoint"):
    """Move towards a point of the centerpoint region of the observed values.

    The values are taken as exact points: this is the method of Abbas et al. (2022), which is
    safe without imprecision and leaves the hull of the normal states with it.
    """

    safe_point: str = field(default="chebyshev", metadata=_SAFE_POINT)

    def __post_init__(self) -> None:
        _check_safe_point(self.safe_point)

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        return choose_point(centerpoint_region(values), own_state, self.safe_point)


@dataclass(frozen=True)
class VaidyaGargRule(Rule, name="vaidya_garg"):
    """Move towards a point of the Vaidya-Garg safe area of the observed values.

    The safe area, the intersection of the convex hulls of all ``(N - f)``-subsets, is computed
    as the Tukey depth region at level ``f + 1`` (proof in the module notes).

    Parameters
    ----------
    f : int
        The number of faults tolerated.
    safe_point : {"chebyshev", "nearest", "centroid"}
    """

    f: int = 1
    safe_point: str = field(default="chebyshev", metadata=_SAFE_POINT)

    def __post_init__(self) -> None:
        _check_faults(self.f)
        _check_safe_point(self.safe_point)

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


@dataclass(frozen=True)
class WmsrRule(Rule, name="wmsr"):
    """Coordinate-wise W-MSR with equal weights.

    In each coordinate, the ``f`` largest values strictly above the agent's own and the ``f``
    smallest strictly below it are dropped (all of them when there are fewer), and the target
    is the mean of the rest, the agent's own value included.
    """

    f: int = 1

    def __post_init__(self) -> None:
        _check_faults(self.f)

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


@dataclass(frozen=True)
class MeanRule(Rule, name="mean"):
    """The plain average of the observed values (no resilience at all)."""

    def target(
        self,
        own_state: FloatArray,
        values: FloatArray,
        self_index: int,
        regions: Sequence[Region] | None = None,
    ) -> FloatArray | None:
        return np.asarray(values.mean(axis=0))


def make_rule(name: str, **params: Any) -> UpdateRule:
    """Build the rule called ``name`` with its keyword parameters.

    Raises
    ------
    InvalidInputError
        For an unknown name, a parameter the rule does not take or one of the wrong type
        (the message lists what is accepted).
    """
    entry = RULES.check(name, params, "rule")
    rule: UpdateRule = entry(**params)
    return rule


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


# the rules with per-agent memory live in their own module; importing it registers them
from cpih_net.sim import rules_memory as _rules_memory  # noqa: E402, F401
