"""Bad input raises a clear error naming the problem; result types behave as documented."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cpih_net import (
    CpihError,
    DimensionMismatchError,
    InvalidRegionError,
    LevelOutOfRangeError,
)
from cpih_net.geometry import (
    Ball,
    Box,
    ConvexPolytope,
    Point,
    Polytope,
    choose_point,
    cpih_region,
    deepest_point,
    invariant_hull,
    region_depth,
    safe_point,
    tukey_region,
)


@pytest.mark.parametrize("bad", [[math.nan, 0.0], [0.0, math.inf], [], [[1.0, 2.0]], "ab"])
def test_point_rejects_bad_coordinates(bad: object) -> None:
    with pytest.raises(InvalidRegionError):
        Point(bad)  # type: ignore[arg-type]


def test_errors_are_also_value_errors() -> None:
    with pytest.raises(ValueError, match="NaN or infinite"):
        Box([math.nan, 1.0], 1.0)
    assert issubclass(InvalidRegionError, CpihError)


@pytest.mark.parametrize("half", [-1.0, [1.0, -0.5], math.nan])
def test_box_rejects_negative_or_nan_sizes(half: object) -> None:
    with pytest.raises(InvalidRegionError, match="half_widths"):
        Box([0.0, 0.0], half)  # type: ignore[arg-type]


def test_box_half_widths_must_match_the_centre() -> None:
    with pytest.raises(DimensionMismatchError):
        Box([0.0, 0.0], [1.0, 1.0, 1.0])


@pytest.mark.parametrize("radius", [-0.1, math.inf, "x"])
def test_ball_rejects_bad_radius(radius: object) -> None:
    with pytest.raises(InvalidRegionError, match="radius"):
        Ball([0.0, 0.0], radius)  # type: ignore[arg-type]


def test_zero_size_regions_are_points() -> None:
    assert Box([1.0, 2.0], 0.0).is_point
    assert Ball([1.0, 2.0], 0.0).is_point
    assert Polytope([[1.0, 2.0], [1.0, 2.0]]).is_point
    regions = [Box([0.0, 0.0], 0.0), Ball([4.0, 0.0], 0.0), Point([0.0, 4.0])]
    assert invariant_hull(regions).volume == pytest.approx(8.0)


def test_empty_region_list() -> None:
    with pytest.raises(InvalidRegionError, match="empty"):
        cpih_region([])


def test_mixed_dimensions() -> None:
    with pytest.raises(DimensionMismatchError, match="mixed dimensions"):
        cpih_region([Point([0.0, 0.0]), Point([0.0, 0.0, 0.0])])


def test_not_a_region() -> None:
    with pytest.raises(InvalidRegionError, match=r"regions\[1\]"):
        cpih_region([Point([0.0]), [1.0]])  # type: ignore[list-item]


@pytest.mark.parametrize("level", [0, 4, -1, 1.5, True])
def test_level_out_of_range(level: object) -> None:
    with pytest.raises(LevelOutOfRangeError):
        cpih_region([Point([0.0]), Point([1.0]), Point([2.0])], level=level)  # type: ignore[arg-type]


def test_self_index_out_of_range() -> None:
    with pytest.raises(ValueError, match="self_index"):
        cpih_region([Point([0.0]), Point([1.0])], self_index=5)


def test_unknown_rule() -> None:
    with pytest.raises(ValueError, match="unknown safe-point rule"):
        safe_point([Point([0.0, 0.0])], [0.0, 0.0], rule="median")


def test_depth_point_dimension() -> None:
    with pytest.raises(DimensionMismatchError):
        region_depth([0.0, 0.0, 0.0], [Point([0.0, 0.0])])


# -- ConvexPolytope ----------------------------------------------------------------------------


def test_polytope_dimensions() -> None:
    assert ConvexPolytope.from_vertices(np.zeros((0, 3))).dim == -1
    assert ConvexPolytope.from_vertices([[1, 1, 1]]).dim == 0
    seg = ConvexPolytope.from_vertices([[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5]])
    assert seg.dim == 1 and seg.measure == pytest.approx(math.sqrt(3))
    tri = ConvexPolytope.from_vertices([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert tri.dim == 2 and tri.volume == 0.0 and tri.measure == pytest.approx(0.5)
    cube = ConvexPolytope.from_vertices(Box([0, 0, 0], 1.0).vertices)
    assert cube.dim == 3 and cube.volume == pytest.approx(8.0)


def test_lower_dimensional_membership() -> None:
    seg = ConvexPolytope.from_vertices([[0, 0], [2, 2]])
    assert seg.contains([1.0, 1.0])
    assert not seg.contains([1.0, 1.1])
    assert not seg.contains([3.0, 3.0])
    np.testing.assert_allclose(seg.chebyshev_center(), [1.0, 1.0])
    np.testing.assert_allclose(seg.nearest([0.0, 2.0]), [1.0, 1.0])


def test_halfspaces_round_trip_in_3d() -> None:
    cube = ConvexPolytope.from_vertices(Box([1, 2, 3], [1, 2, 3]).vertices)
    again = ConvexPolytope.from_halfspaces(cube.A, cube.b)
    assert again.volume == pytest.approx(48.0)
    assert again.hausdorff_distance(cube) <= 1e-9
    flat = ConvexPolytope.from_halfspaces(
        np.vstack([np.eye(3), -np.eye(3)]), [1, 1, 0, 1, 1, 0])  # z = 0 square
    assert flat.dim == 2 and flat.measure == pytest.approx(4.0)


def test_nearest_point_in_3d() -> None:
    cube = ConvexPolytope.from_vertices(Box([0, 0, 0], 1.0).vertices)
    np.testing.assert_allclose(cube.nearest([3.0, 0.5, -4.0]), [1.0, 0.5, -1.0])
    np.testing.assert_allclose(cube.nearest([0.2, 0.1, 0.0]), [0.2, 0.1, 0.0])


def test_centroid_of_a_tetrahedron() -> None:
    tet = ConvexPolytope.from_vertices([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 4]])
    np.testing.assert_allclose(tet.centroid(), [1.0, 1.0, 1.0])


def test_empty_polytope_queries() -> None:
    e = ConvexPolytope.empty(2)
    assert e.chebyshev_center() is None and e.centroid() is None and e.volume == 0.0
    assert not e.contains([0.0, 0.0])
    assert choose_point(e, [0.0, 0.0]) is None


# -- safe points -------------------------------------------------------------------------------


@pytest.mark.parametrize("rule", ["chebyshev", "nearest", "centroid"])
def test_every_rule_returns_a_point_of_the_region(rule: str) -> None:
    rng = np.random.default_rng(2)
    for _ in range(10):
        regions = [Point(rng.uniform(0, 10, 2))] + [Box(c, 0.3) for c in rng.uniform(0, 10, (8, 2))]
        region = cpih_region(regions, self_index=0)
        p = safe_point(regions, regions[0].center, rule=rule, self_index=0)
        assert p is not None and region.contains(p)


def test_nearest_rule_moves_least() -> None:
    rng = np.random.default_rng(4)
    regions = [Point([20.0, 20.0])] + [Box(c, 0.2) for c in rng.uniform(0, 10, (8, 2))]
    own = regions[0].center
    near = safe_point(regions, own, rule="nearest")
    region = cpih_region(regions)
    assert near is not None
    assert np.all(np.linalg.norm(region.vertices - own, axis=1) >= np.linalg.norm(near - own) - 1e-9)


def test_safe_point_is_none_when_the_region_is_empty() -> None:
    regions = [Box([0.0, 0.0], 5.0), Box([1.0, 0.0], 5.0), Box([0.0, 1.0], 5.0)]
    assert safe_point(regions, [0.0, 0.0]) is None


def test_deepest_point() -> None:
    pts = [Point(p) for p in ([0, 0], [6, 0], [0, 6], [6, 6], [3, 3], [2, 4], [4, 2])]
    best = deepest_point(pts)
    assert best.depth == region_depth(best.point, pts)
    assert cpih_region(pts, level=best.depth + 1).is_empty
    assert deepest_point([Box([0, 0], 5.0), Box([1, 0], 5.0), Box([0, 1], 5.0)]).depth == 0


def test_tukey_region_of_a_square() -> None:
    pts = [[0, 0], [4, 0], [4, 4], [0, 4]]
    assert tukey_region(pts, 1).volume == pytest.approx(16.0)
    np.testing.assert_allclose(tukey_region(pts, 2).vertices, [[2.0, 2.0]])
    assert tukey_region(pts, 3).is_empty


def test_nearest_point_on_many_3d_hulls() -> None:
    """Near-duplicate vertices once produced degenerate boundary simplices (singular solves)."""
    rng = np.random.default_rng(27)
    for _ in range(60):
        regions = [Box(c, h) for c, h in zip(rng.uniform(0, 5, (5, 3)), rng.uniform(0.05, 0.5, (5, 3)),
                                             strict=True)]
        hull = invariant_hull(regions)
        if hull.is_empty:
            continue
        far = np.array([10.0, 10.0, 10.0])
        near = hull.nearest(far)
        assert hull.contains(near, tol=1e-7)
        assert np.linalg.norm(near - far) <= np.min(np.linalg.norm(hull.vertices - far, axis=1)) + 1e-9
