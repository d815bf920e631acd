"""Safe-point rules: which point of the safe region an agent moves towards."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError
from cpih_net.geometry.hulls import cpih_region
from cpih_net.geometry.polytope import ConvexPolytope
from cpih_net.geometry.regions import Region, as_finite_vector, common_dimension

__all__ = ["SAFE_POINT_RULES", "DeepestPoint", "SafePointRule", "choose_point", "deepest_point",
           "safe_point"]

FloatArray = NDArray[np.float64]
#: The type of a safe-point rule name: the one list of the names.
SafePointRule = Literal["chebyshev", "nearest", "centroid"]

#: The rules :func:`safe_point` accepts.
SAFE_POINT_RULES: tuple[str, ...] = get_args(SafePointRule)


def choose_point(region: ConvexPolytope, own_state: ArrayLike, rule: str = "chebyshev"
                 ) -> FloatArray | None:
    """Pick a point of ``region`` by ``rule``; ``None`` when the region is empty.

    * ``"chebyshev"``: the centre of the largest inscribed ball (within the region's own
      affine hull): far from every boundary, so robust to rounding.
    * ``"nearest"``: the point nearest to ``own_state``: the least movement.
    * ``"centroid"``: the centre of mass.

    Examples
    --------
    >>> square = ConvexPolytope.from_vertices([[0, 0], [2, 0], [2, 2], [0, 2]])
    >>> choose_point(square, [5.0, 1.0], "nearest")
    array([2., 1.])
    """
    if rule not in SAFE_POINT_RULES:
        raise InvalidInputError(f"unknown safe-point rule {rule!r}; choose from {SAFE_POINT_RULES}")
    if region.is_empty:
        return None
    if rule == "chebyshev":
        return region.chebyshev_center()
    if rule == "centroid":
        return region.centroid()
    x = as_finite_vector(own_state, "own_state")
    if x.size != region.ambient_dim:
        raise DimensionMismatchError(f"own_state has dimension {x.size}, region {region.ambient_dim}")
    return region.nearest(x)


def safe_point(regions: Sequence[Region], own_state: ArrayLike, *, rule: str = "chebyshev",
               self_index: int | None = None, level: int | None = None,
               ball_tolerance: float | None = None) -> FloatArray | None:
    """A point of the CPIH safe region of ``regions``, or ``None`` when it is empty.

    Parameters
    ----------
    regions : sequence of Region
        The agent's neighbourhood regions, itself included.
    own_state : array_like, shape (d,)
        The agent's own (exact) state; used by the ``"nearest"`` rule.
    rule : {"chebyshev", "nearest", "centroid"}
    self_index, level, ball_tolerance
        As for :func:`~cpih_net.geometry.hulls.cpih_region`.

    Examples
    --------
    >>> from cpih_net.geometry.regions import Box, Point
    >>> regions = [Point([0, 0]), Box([4, 0], 0.5), Box([0, 4], 0.5), Box([4, 4], 0.5)]
    >>> p = safe_point(regions, [0.0, 0.0], rule="nearest", self_index=0)
    >>> bool(cpih_region(regions, self_index=0).contains(p))
    True
    """
    d = common_dimension(regions)
    x = as_finite_vector(own_state, "own_state")
    if x.size != d:
        raise DimensionMismatchError(f"own_state has dimension {x.size}, regions {d}")
    region = cpih_region(regions, level=level, self_index=self_index,
                         ball_tolerance=ball_tolerance)
    return choose_point(region, x, rule)


@dataclass(frozen=True)
class DeepestPoint:
    """The deepest point of a region list, its depth and the region of that depth."""

    point: FloatArray | None
    depth: int
    region: ConvexPolytope


def deepest_point(regions: Sequence[Region], *, self_index: int | None = None,
                  ball_tolerance: float | None = None) -> DeepestPoint:
    """The point of maximum region depth (the analogue of the Tukey median).

    The depth regions shrink as the level grows, so a binary search over the level finds
    the deepest non-empty one; its Chebyshev centre is returned.

    Examples
    --------
    >>> from cpih_net.geometry.regions import Point
    >>> best = deepest_point([Point(p) for p in ([0, 0], [4, 0], [0, 4], [4, 4], [2, 2])])
    >>> best.depth, best.point
    (3, array([2., 2.]))
    """
    n = len(regions)
    common_dimension(regions)
    lo, hi = 0, n  # depth lo is reachable (or 0), depth hi + 1 is not
    found: ConvexPolytope | None = None
    while lo < hi:
        mid = (lo + hi + 1) // 2
        region = cpih_region(regions, level=mid, self_index=self_index,
                             ball_tolerance=ball_tolerance)
        if region.is_empty:
            hi = mid - 1
        else:
            lo, found = mid, region
    if found is None:
        d = regions[0].dim
        if lo == 0:
            return DeepestPoint(None, 0, ConvexPolytope.empty(d))
        found = cpih_region(regions, level=lo, self_index=self_index,
                            ball_tolerance=ball_tolerance)
    return DeepestPoint(found.chebyshev_center(), lo, found)
