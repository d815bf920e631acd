"""Regions and polytopes are values: equality and hashing by type and coordinates."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.errors import InvalidInputError, InvalidRegionError
from cpih_net.geometry import Ball, Box, ConvexPolytope, Point, Polytope, Region

coords = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
sizes = st.floats(0, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def regions(draw: st.DrawFn, dim: int | None = None) -> Region:
    d = draw(st.integers(1, 3)) if dim is None else dim
    c = draw(st.lists(coords, min_size=d, max_size=d))
    kind = draw(st.sampled_from(["point", "box", "ball", "polytope"]))
    if kind == "point":
        return Point(c)
    if kind == "box":
        return Box(c, draw(st.lists(sizes, min_size=d, max_size=d)))
    if kind == "ball":
        return Ball(c, draw(sizes))
    pts = draw(st.lists(st.lists(coords, min_size=d, max_size=d), min_size=1, max_size=6))
    return Polytope(pts)


def _rebuilt(r: Region) -> Region:
    """The same region built again from plain Python numbers (a different object)."""
    if isinstance(r, Point):
        return Point(r.center.tolist())
    if isinstance(r, Box):
        return Box(r.center.tolist(), r.half_widths.tolist())
    if isinstance(r, Ball):
        return Ball(r.center.tolist(), r.radius)
    assert isinstance(r, Polytope)
    return Polytope.of_vertices(np.array(r.vertices[::-1]))  # the vertices in another order


@settings(max_examples=200, deadline=None)
@given(regions())
def test_equal_regions_are_equal_and_hash_alike(r: Region) -> None:
    again = _rebuilt(r)
    assert again is not r
    assert r == again and again == r
    assert (r != again) is False
    assert hash(r) == hash(again)
    assert {r: "x"}[again] == "x" and again in {r}
    assert r.equals_exact(again) and r.equals_exact(again, 1e-9)
    assert pickle.loads(pickle.dumps(r)) == r


@settings(max_examples=200, deadline=None)
@given(regions(), st.data())
def test_moving_one_coordinate_by_one_ulp_makes_it_unequal(r: Region, data: st.DataObject) -> None:
    if isinstance(r, Polytope):
        v = np.array(r.vertices)
        i = data.draw(st.integers(0, v.shape[0] - 1))
        j = data.draw(st.integers(0, v.shape[1] - 1))
        gap = np.nextafter(v[i, j], np.inf) - v[i, j]
        v[i, j] = np.nextafter(v[i, j], np.inf)
        if any(np.array_equal(v[i], w) for k, w in enumerate(r.vertices) if k != i):
            return  # moved onto another vertex: the same set
        moved: Region = Polytope.of_vertices(v)
    else:
        c = np.array(r.center)
        j = data.draw(st.integers(0, c.size - 1))
        gap = np.nextafter(c[j], np.inf) - c[j]
        c[j] = np.nextafter(c[j], np.inf)
        moved = (Point(c) if isinstance(r, Point) else Box(c, r.half_widths)
                 if isinstance(r, Box) else Ball(c, r.radius))  # type: ignore[attr-defined]
    assert moved != r and r != moved
    assert not r.equals_exact(moved) and r.equals_exact(moved, float(gap))


@settings(max_examples=100, deadline=None)
@given(regions(), regions())
def test_equality_is_an_equivalence_consistent_with_hash(a: Region, b: Region) -> None:
    assert a == a
    assert (a == b) == (b == a)
    if a == b:
        assert hash(a) == hash(b)
        assert type(a) is type(b) and a.dim == b.dim
    assert (a == b) == a.equals_exact(b)


def test_the_issues_example_and_its_neighbours() -> None:
    assert Box([0, 0], 1) == Box([0, 0], 1)
    assert hash(Box([0, 0], 1)) == hash(Box([0.0, 0.0], [1.0, 1.0]))
    assert Box([0, 0], 1) != Box([0, 0, 0], 1)  # dimension
    assert Box([0, 0], 1) != Box([0, 0], [1, 2])  # size
    assert Box([0.0], 1) == Box([-0.0], 1) and hash(Box([0.0], 1)) == hash(Box([-0.0], 1))
    assert Box([1, 2], 0) != Point([1, 2]) and Ball([1, 2], 0) != Point([1, 2])  # type counts
    assert Ball([0, 0], 1) != Box([0, 0], 1)
    assert Polytope([[0, 0], [1, 0], [0, 1], [0.2, 0.2]]) == Polytope([[0, 1], [1, 0], [0, 0]])
    assert Box([0, 0], 1) != "Box([0, 0], 1)" and Box([0, 0], 1) != [0, 0]
    assert len({Box([0, 0], 1), Box([0, 0], 1.0), Ball([0, 0], 1), Point([0, 0])}) == 3


def test_nan_never_gets_in() -> None:
    """Equality can be exact and reflexive because no region holds a NaN."""
    for build in (lambda: Point([np.nan]), lambda: Box([0.0], np.nan), lambda: Ball([0.0], np.nan),
                  lambda: Polytope([[np.nan, 0.0]])):
        with pytest.raises(InvalidRegionError):
            build()


def test_the_arrays_are_read_only() -> None:
    """A region's hash is cached: its arrays must not change under it."""
    box = Box([0.0, 0.0], 1.0)
    before = hash(box)
    for array in (box.center, box.half_widths, box.vertices):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 5.0
    assert hash(box) == before == hash(Box([0, 0], 1))


def test_equals_exact_rejects_a_bad_tolerance() -> None:
    for tol in (-1.0, float("nan"), float("inf")):
        with pytest.raises(InvalidRegionError):
            Box([0], 1).equals_exact(Box([0], 1), tol)
        with pytest.raises(InvalidInputError):
            ConvexPolytope.empty(1).equals_exact(ConvexPolytope.empty(1), tol)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.lists(coords, min_size=2, max_size=2), min_size=1, max_size=7),
       st.randoms(use_true_random=False))
def test_convex_polytopes_compare_by_vertex_set(points: list[list[float]], rnd: object) -> None:
    a = ConvexPolytope.from_vertices(points)
    again = ConvexPolytope.from_vertices(points)
    assert a == again and hash(a) == hash(again) and {a: 1}[again] == 1
    shuffled = ConvexPolytope(A=a.A, b=a.b, vertices=a.vertices[::-1].copy(), dim=a.dim,
                              tol=a.tol, _origin=a._origin, _basis=a._basis,
                              _local_A=a._local_A, _local_b=a._local_b)
    assert shuffled == a and hash(shuffled) == hash(a)
    assert a.equals_exact(again) and a.equals_exact(again, 1e-9)
    if a.vertices.shape[0]:
        v = a.vertices.copy()
        v[0, 0] = np.nextafter(v[0, 0], np.inf) if v[0, 0] < 1e6 else v[0, 0] - 1.0
        moved = ConvexPolytope(A=a.A, b=a.b, vertices=v, dim=a.dim, tol=a.tol,
                               _origin=a._origin, _basis=a._basis, _local_A=a._local_A,
                               _local_b=a._local_b)
        if not any(np.array_equal(v[0], w) for w in a.vertices[1:]):
            assert moved != a
    assert ConvexPolytope.empty(2) == ConvexPolytope.empty(2)
    assert ConvexPolytope.empty(2) != ConvexPolytope.empty(3)
    assert a != ConvexPolytope.empty(2)
