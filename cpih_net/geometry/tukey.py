"""Tukey depth regions and centerpoints of exact points: the baselines' geometry.

For points, region depth is Tukey (halfspace) depth, so these are the CPIH machinery
applied to :class:`~cpih_net.geometry.regions.Point` regions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from cpih_net.geometry.depth import region_depth, resolve_level
from cpih_net.geometry.hulls import cpih_region
from cpih_net.geometry.polytope import ConvexPolytope
from cpih_net.geometry.regions import Point, as_finite_points

__all__ = ["centerpoint_region", "tukey_depth", "tukey_region"]


def _points(points: ArrayLike) -> list[Point]:
    return [Point(p) for p in as_finite_points(points, "points")]


def tukey_region(points: ArrayLike, level: int) -> ConvexPolytope:
    """The points of Tukey depth at least ``level`` with respect to ``points``.

    Parameters
    ----------
    points : array_like, shape (n, d)
    level : int
        ``1 <= level <= n``; level 1 is the convex hull.

    Examples
    --------
    >>> pts = [[0, 0], [4, 0], [4, 4], [0, 4]]
    >>> tukey_region(pts, 1).volume
    16.0
    >>> tukey_region(pts, 2).vertices
    array([[2., 2.]])
    """
    return cpih_region(_points(points), level=level)


def centerpoint_region(points: ArrayLike) -> ConvexPolytope:
    """The centerpoint region: Tukey depth at least ``ceil(n / (d + 1))`` (never empty).

    Examples
    --------
    >>> centerpoint_region([[0, 0], [4, 0], [0, 4]]).vertices.shape
    (3, 2)
    """
    pts = _points(points)
    level = resolve_level(len(pts), pts[0].dim, None)
    return cpih_region(pts, level=level)


def tukey_depth(point: ArrayLike, points: ArrayLike) -> int:
    """The Tukey depth of ``point`` with respect to ``points``.

    Examples
    --------
    >>> tukey_depth([1.0, 1.0], [[0, 0], [4, 0], [0, 4], [4, 4]])
    1
    """
    return region_depth(np.asarray(point, dtype=np.float64), _points(points))
