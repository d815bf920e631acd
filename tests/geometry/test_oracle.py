"""Cross-checks of the exact algorithms against brute force from the definitions."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.geometry import Box, Point, Polytope, Region, cpih_region, invariant_hull
from tests.geometry import oracle
from tests.geometry.conftest import examples, random_regions


def assert_matches_oracle(regions: list[Region], level: int, self_index: int | None = None
                          ) -> None:
    ours = cpih_region(regions, level=level, self_index=self_index)
    sets = [np.asarray(r.vertices) for r in regions]
    A, b = oracle.cpih_halfspaces(sets, level, self_index)
    scale = max(1.0, float(np.max(np.abs(np.vstack(sets)))))
    tol = 1e-7 * scale
    # Safety: nothing we return lies outside the true region.
    if not ours.is_empty:
        excess = (ours.vertices @ A.T - b).max()
        assert excess <= tol, f"our region leaves the brute-force region by {excess}"
    # Tightness: the true region lies inside ours.
    centre = oracle.chebyshev(A, b)
    if centre is None or centre[1] < -tol:
        assert ours.is_empty, f"brute force is empty, ours is {ours}"
        return
    assert not ours.is_empty, "brute force region is not empty, ours is"
    assert ours.contains(centre[0], tol=tol)
    true_vertices = oracle.vertices(A, b, min_radius=1e-6 * scale)
    if true_vertices is not None:
        assert np.all(ours.contains(true_vertices, tol=tol)), "ours misses part of the region"
        assert ours.is_full_dimensional
    else:
        assert ours.volume <= 1e-5 * scale ** regions[0].dim


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 6),
       kinds=st.sampled_from([("point",), ("cube",), ("box",), ("point", "box"), ("poly",),
                              ("point", "box", "poly")]),
       level_kind=st.sampled_from(["default", "one", "random"]),
       self_trust=st.booleans())
def test_2d_random_instances_match_brute_force(seed: int, n: int, kinds: tuple[str, ...],
                                               level_kind: str, self_trust: bool) -> None:
    rng = np.random.default_rng(seed)
    regions = random_regions(rng, n, 2, kinds)
    level = {"default": -(-n // 3), "one": 1, "random": int(rng.integers(1, n + 1))}[level_kind]
    own = int(rng.integers(0, n)) if self_trust else None
    assert_matches_oracle(regions, level, own)


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(4, 7))
def test_2d_equal_squares_at_the_paper_level(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    regions = [Box(c, rng.uniform(0.1, 1.5)) for c in rng.uniform(0, 10, (1, 2)).repeat(n, 0)
               + rng.uniform(-5, 5, (n, 2))]
    half = regions[0].half_widths  # make every square the same size
    regions = [Box(r.center, half) for r in regions]
    assert_matches_oracle(regions, -(-n // 3))


@settings(max_examples=examples(25), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 5),
       kinds=st.sampled_from([("point",), ("point", "cube"), ("cube",), ("point", "poly"),
                              ("point", "box"), ("box",)]),
       self_trust=st.booleans())
def test_3d_random_instances_match_brute_force(seed: int, n: int, kinds: tuple[str, ...],
                                               self_trust: bool) -> None:
    rng = np.random.default_rng(seed)
    regions = random_regions(rng, n, 3, kinds)
    if sum(0 if r.is_point else 1 for r in regions) > 2:  # keep the enumeration small
        regions = [Point(r.center) if i > 1 else r for i, r in enumerate(regions)]
    level = int(rng.integers(1, -(-n // 4) + 2))
    own = int(rng.integers(0, n)) if self_trust else None
    assert_matches_oracle(regions, level, own)


@settings(max_examples=examples(30), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), level=st.integers(1, 4))
def test_1d_intervals_match_brute_force(seed: int, n: int, level: int) -> None:
    rng = np.random.default_rng(seed)
    regions: list[Region] = [Box(rng.uniform(0, 10, 1), rng.uniform(0, 2, 1)) for _ in range(n)]
    assert_matches_oracle(regions, min(level, n))


# -- degenerate instances ----------------------------------------------------------------------


@pytest.mark.parametrize("level", [1, 2, 3])
def test_collinear_points_give_a_segment(level: int) -> None:
    pts = [Point([t, 2 * t + 1]) for t in (0.0, 1.0, 2.5, 4.0, 7.0)]
    region = cpih_region(pts, level=level)
    assert_matches_oracle(pts, level)
    expected_dim = {1: 1, 2: 1, 3: 0}[level]
    assert region.dim == expected_dim
    if level == 3:
        np.testing.assert_allclose(region.vertices, [[2.5, 6.0]], atol=1e-12)


def test_coincident_centres() -> None:
    regions: list[Region] = [Point([1.0, 1.0])] * 3 + [Box([1.0, 1.0], 0.5), Point([4.0, 1.0])]
    for level in (1, 2, 3):
        assert_matches_oracle(regions, level)


def test_collinear_boxes_and_points_in_3d() -> None:
    regions: list[Region] = [Point([t, t, 0.0]) for t in (0.0, 1.0, 3.0)] + [
        Box([2.0, 2.0, 0.0], [0.5, 0.5, 0.0])]
    for level in (1, 2):
        assert_matches_oracle(regions, level)


def test_all_regions_one_point() -> None:
    region = cpih_region([Point([2.0, 3.0])] * 4)
    np.testing.assert_array_equal(region.vertices, [[2.0, 3.0]])
    assert region.dim == 0


def test_overlapping_big_boxes_have_an_empty_invariant_hull() -> None:
    regions = [Box([0.0, 0.0], 5.0), Box([1.0, 0.0], 5.0), Box([0.0, 1.0], 5.0)]
    assert invariant_hull(regions).is_empty
    assert_matches_oracle(regions, 1)


def test_flat_safe_region_in_2d() -> None:
    # Three points on a line and two boxes symmetric about it: a flat invariant hull.
    regions: list[Region] = [Point([0.0, 0.0]), Point([4.0, 0.0]), Point([2.0, 0.0]),
                             Box([2.0, 3.0], 0.5), Box([2.0, -3.0], 0.5)]
    for level in (1, 2):
        assert_matches_oracle(regions, level)


def test_single_region() -> None:
    assert invariant_hull([Box([0.0, 0.0], 1.0)]).is_empty
    assert invariant_hull([Point([1.0, 2.0])]).dim == 0
    assert cpih_region([Point([1.0, 2.0])], self_index=0).dim == 0


# -- the counterexample to the paper's Theorem ------------------------------------------------


SQUARES = [Box(c, 1.5) for c in ([3, 8], [7, 1], [8, 6], [2, 1])]


def exact_area(vertices: np.ndarray) -> Fraction:
    pts = [tuple(Fraction(v).limit_denominator(10_000) for v in row) for row in vertices]
    twice = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True))
    return abs(twice) / 2


def test_counterexample_area_is_exactly_3247_over_777() -> None:
    hull = invariant_hull(SQUARES)
    assert hull.dim == 2 and hull.vertices.shape[0] == 4
    assert exact_area(hull.vertices) == Fraction(3247, 777)
    assert_matches_oracle(SQUARES, 1)


def test_counterexample_triples_are_empty() -> None:
    from itertools import combinations

    for triple in combinations(SQUARES, 3):
        assert invariant_hull(list(triple)).is_empty


def test_polytope_regions_of_different_shapes() -> None:
    regions: list[Region] = [
        Polytope([[0, 0], [1, 0], [0, 1]]),
        Polytope([[6, 0], [7, 1], [6, 2], [5, 1]]),
        Polytope([[3, 6], [4, 7], [2, 7]]),
        Point([3.0, 2.0]),
    ]
    for level in (1, 2):
        assert_matches_oracle(regions, level)


@settings(max_examples=examples(8), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 7), level=st.integers(1, 3))
def test_4d_points_and_a_box_match_brute_force(seed: int, n: int, level: int) -> None:
    """The tuple-normal route works in any dimension; checked here in d = 4."""
    rng = np.random.default_rng(seed)
    regions: list[Region] = [Point(p) for p in rng.uniform(0, 10, (n - 1, 4))]
    regions.append(Box(rng.uniform(0, 10, 4), 0.5))
    assert_matches_oracle(regions, min(level, n))


@settings(max_examples=examples(10), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 8))
def test_3d_points_at_every_level_including_flat_and_empty(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    regions: list[Region] = [Point(p) for p in rng.uniform(0, 10, (n, 3))]
    for level in range(1, n // 2 + 2):
        assert_matches_oracle(regions, level)


@settings(max_examples=examples(2), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), self_trust=st.booleans())
def test_3d_unequal_boxes_match_brute_force(seed: int, self_trust: bool) -> None:
    """The orthant-by-orthant route for boxes of different sizes, against enumeration."""
    rng = np.random.default_rng(seed)
    regions: list[Region] = [Box(c, h) for c, h in zip(rng.uniform(0, 6, (4, 3)),
                                                       rng.uniform(0.05, 1.0, (4, 3)), strict=True)]
    regions.append(Point(rng.uniform(0, 6, 3)))
    own = 4 if self_trust else None
    for level in (1, 2):
        assert_matches_oracle(regions, level, own)
