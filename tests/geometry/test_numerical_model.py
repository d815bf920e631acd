"""Regression tests for the numerical model (``docs/geometry.md``, "Numerical model").

One test per root cause found in issue 9, each on the smallest instance found, named after the
cause. Every one failed before the fix (an adversary-chosen value changed the numerics for the
honest part of the input); the containment checks use the exact rational oracle of
:mod:`tests.geometry.exact`, so no tolerance of ours takes part in them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.geometry import (
    Box,
    ConvexPolytope,
    Point,
    Polytope,
    Region,
    cpih_region,
    cpih_region_of_boxes,
    cpih_regions_of_boxes,
    region_depth,
)
from cpih_net.geometry.boxes import frames_of_boxes, rings_of_boxes
from cpih_net.geometry.highs import LPResult
from cpih_net.sim.rules import make_rule
from cpih_net.sim.step import agent_step
from tests.geometry.conftest import examples
from tests.geometry.exact import box_vertices, excess

#: The paper's setting: the own state, four honest neighbours (squares of half-width 1) and one
#: Byzantine neighbour placed ``R`` away.
OWN = np.array([17.0, 21.0])
HONEST = np.array([[3.0, 5.0], [36.0, 8.0], [30.0, 35.0], [8.0, 31.0]])


def _worst(region: ConvexPolytope, sets: list[np.ndarray], level: int,
           self_index: int | None = None) -> float:
    """The largest exact excess of a vertex of ``region`` over the exact safe region."""
    assert not region.is_empty
    return max(excess(v, sets, level, self_index) for v in region.vertices)


def _paper(far: float) -> tuple[np.ndarray, list[np.ndarray]]:
    centres = np.vstack([HONEST, [[far, 0.3 * far]]])
    return centres, [OWN.reshape(1, 2)] + [box_vertices(c, 1.0) for c in centres]


@pytest.mark.parametrize("far", [1e9, 1e12, 1e100, -1e300])
@pytest.mark.parametrize("trust", [False, True])
def test_fast_route_tolerance_from_the_largest_coordinate(far: float, trust: bool) -> None:
    """Cause: the point-among-boxes route took its tolerance (clipping, tie filter, emptiness
    certificates) as 1e-9 times the largest coordinate of any box, the Byzantine one included:
    an outlier at 1e9 made the tolerance 1, and vertices 0.5 to 0.9 outside the exact region."""
    centres, sets = _paper(far)
    region = cpih_region_of_boxes(OWN, centres, 1.0, self_trust=trust)
    assert _worst(region, sets, 2, 0 if trust else None) <= 1e-12
    at_1e7 = frames_of_boxes(OWN[None], _paper(1e7)[0][None], np.ones((1, 2)), 2)
    here = frames_of_boxes(OWN[None], centres[None], np.ones((1, 2)), 2)
    assert np.array_equal(here.tol, at_1e7.tol)


def test_snap_radius_scaled_by_the_adversary() -> None:
    """Cause: the update rule's snap ("the region lies within 800 tolerances of the own state:
    stay") used the same inflated tolerance: an outlier at 1e10 froze every agent (8000 units)."""
    centres, _ = _paper(1e10)
    x, c, h = OWN[None], centres[None], np.ones((1, 2))
    frames = frames_of_boxes(x, c, h, 2)
    snapped = rings_of_boxes(x, c, h, 2, False, frames, snap=True)[0]
    exact = rings_of_boxes(x, c, h, 2, False, frames)[0]
    assert snapped.shape[0] >= 3 and np.array_equal(snapped, exact)
    out = agent_step(make_rule("cpih"), OWN, np.vstack([OWN, centres]), 0, sizes=[0.0] + [1.0] * 5,
                     alpha=0.5)
    assert out.target is not None and np.linalg.norm(out.state - OWN) > 1.0


def test_batch_with_far_boxes_same_bits_as_alone() -> None:
    """Agents with a far box leave the batch for the general route: the others keep their bits."""
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 40, (4, 2))
    c = rng.uniform(0, 40, (4, 5, 2))
    c[1, 2] = [1e200, -3e199]
    c[3, 0] = [-4e11, 2e11]
    together = cpih_regions_of_boxes(x, c, 1.0)
    for b in range(4):
        alone = cpih_regions_of_boxes(x[b:b + 1], c[b:b + 1], 1.0)[0]
        assert np.array_equal(alone.vertices, together[b].vertices)


@pytest.mark.parametrize("far", [1e7, 1e9, 1e100])
@pytest.mark.parametrize("kind", ["points", "polytopes"])
def test_general_route_tolerance_from_the_largest_coordinate(far: float, kind: str) -> None:
    """Cause: the general route (points, polytopes, unequal boxes, balls; 1D to 3D) set
    ``tol = 1e-9 * largest coordinate magnitude`` of the whole input, and the angular sweep's
    coincidence threshold from the same scale."""
    centres = np.vstack([[OWN], HONEST, [[far, -0.7 * far]]])
    if kind == "points":
        regions: list[Region] = [Point(c) for c in centres]
        sets = [c.reshape(1, 2) for c in centres]
    else:
        regions = [Point(OWN)] + [Polytope(box_vertices(c, 1.0)) for c in centres[1:]]
        sets = [OWN.reshape(1, 2)] + [box_vertices(c, 1.0) for c in centres[1:]]
    for self_index in (None, 0):
        region = cpih_region(regions, self_index=self_index)
        assert _worst(region, sets, 2, self_index) <= 1e-9 * 40


def test_cpih_self_exact_states_far_outlier_flings_agents() -> None:
    """Cause (same family, exact states): cpih_self with size 0 and an outlier at 1e100 sent the
    agent about 1e83 away in one round."""
    values = np.vstack([OWN, HONEST, [[1e100, 2e99]]])
    for rule in ("cpih", "cpih_self"):
        out = agent_step(make_rule(rule), OWN, values, 0, sizes=[0.0] * 6, alpha=1.0)
        assert out.target is not None
        assert excess(out.state, [v.reshape(1, 2) for v in values], 2,
                      0 if rule == "cpih_self" else None) <= 1e-9


@pytest.mark.parametrize("values", [
    [[10.464485369972657], [1.4751603665922755e+50], [11.959665841758063]],
    [[25.478467492858172], [-1e15], [10.70019299282704]],
    [[40.0], [39.9999999999], [40.0]],
])
def test_one_dimension_exact_with_far_and_tied_values(values: list[list[float]]) -> None:
    """Cause, 1D: the interval's tolerance came from the outlier (a 0.02 excursion at 1e50), and a
    Byzantine value 1e-10 from an exact honest tie was merged with it. Now order statistics in
    the frame, far ends clamped: exact, and never empty with exact states."""
    v = np.asarray(values)
    for kind, size in (("box", 0.0), ("box", 0.1), ("ball", 0.1)):
        sizes = [0.0, size, size]
        out = agent_step(make_rule("cpih"), v[0], v, 0, sizes=sizes, kind=kind, alpha=1.0)
        sets = [np.array([[v[i, 0] - sizes[i]], [v[i, 0] + sizes[i]]]) for i in range(3)]
        if size == 0.0:
            assert out.target is not None
        if out.target is not None:
            assert excess(out.target, sets, 2) <= 0.0


def test_depth_tolerance_from_the_largest_coordinate() -> None:
    """Cause: ``region_depth`` took ``1e-10 * largest coordinate`` as its tie tolerance: one point
    at 1e12 made every honest vector a tie, and the depth of a point outside everything 2."""
    regions = [Point([1.0, 1.0]), Point([2.0, 2.0]), Point([1e12, 0.0])]
    assert region_depth([0.0, 0.0], regions) == 0
    assert region_depth([1.0, 1.0], regions) == 1


def test_three_dimensions_far_outlier_cost(monkeypatch: pytest.MonkeyPatch) -> None:
    """Cause, cost: in 3D an outlier at 1e9 made the tolerance 1; the region came out thin and
    every nearly tight row got its own linear program to decide whether it was an implicit
    equality: thousands of LPs, minutes for one agent step. The work must not depend on the
    outlier: the number of linear programs is the honest instance's (capped, not timed)."""
    from cpih_net.geometry import polytope

    calls = {"n": 0}
    real = polytope._lp

    def counted(*args: object, **kwargs: object) -> object:
        calls["n"] += 1
        if calls["n"] > 200:
            raise AssertionError("linear programs without bound")
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(polytope, "_lp", counted)
    rng = np.random.default_rng(0)
    values = rng.uniform(0, 40, (8, 3))
    agent_step(make_rule("cpih"), values[0], values, 0, sizes=[1.0] * 8, alpha=0.5)
    honest = calls["n"]
    for far in ([1e9, -1e9 / 3, 1e9 / 7], [1e300, 0.0, -1e299]):
        values[3] = far
        calls["n"] = 0
        agent_step(make_rule("cpih"), values[0], values, 0, sizes=[1.0] * 8, alpha=0.5)
        assert calls["n"] <= honest + 4


@settings(max_examples=examples(20), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), exponent=st.integers(-300, 300),
       trust=st.booleans(), exact=st.booleans())
def test_any_byzantine_magnitude_keeps_the_region_inside(seed: int, exponent: int, trust: bool,
                                                         exact: bool) -> None:
    """Property: for one Byzantine value of any magnitude 1e-300..1e300 (or an exact tie with an
    honest centre), the fast route's region lies inside the exact region of the true inputs."""
    rng = np.random.default_rng(seed)
    honest = rng.uniform(-20, 20, (4, 2))
    own = rng.uniform(-20, 20, 2)
    if rng.random() < 0.2:
        bad = honest[int(rng.integers(0, 4))].copy()  # an exact tie
    else:
        bad = rng.standard_normal(2) * 10.0 ** exponent
    centres = np.vstack([honest, bad])
    half = 1e-3 if exact else float(rng.uniform(0.1, 2.0))
    region = cpih_region_of_boxes(own, centres, half, self_trust=trust)
    if region.is_empty:
        return
    sets = [own.reshape(1, 2)] + [box_vertices(c, half) for c in centres]
    assert _worst(region, sets, 2, 0 if trust else None) <= 1e-9 * 40


@settings(max_examples=examples(30), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), exponent=st.integers(5, 300))
def test_far_box_tolerance_is_unchanged(seed: int, exponent: int) -> None:
    """Property: the frames (tolerance, origin) do not move when the Byzantine value does."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 40, (1, 2))
    c = rng.uniform(0, 40, (1, 5, 2))
    # outside the honest range on both axes (at 1e4 already): an outlier inside the honest
    # range on one axis may legitimately move the scale, but only within the honest bound
    direction = rng.choice([-1.0, 1.0], 2) * rng.uniform(0.1, 1.0, 2)
    c[0, 4] = direction * 1e4
    near = frames_of_boxes(x, c, np.ones((1, 2)), 2)
    c[0, 4] = direction * 10.0 ** exponent
    far = frames_of_boxes(x, c, np.ones((1, 2)), 2)
    assert np.array_equal(near.scale, far.scale) and np.array_equal(near.origin, far.origin)
    assert far.scale[0] <= 2 * 80  # at most twice the honest spread (and the own state's)


def test_scale_at_tiny_coordinates_keeps_regions() -> None:
    """The frame has no absolute floor: honest states at 1e-200 give the same region shape as
    at 1 (scaling by a power of two is exact)."""
    centres = np.vstack([HONEST, [[50.0, 3.0]]])
    one = cpih_region_of_boxes(OWN, centres, 1.0)
    tiny = cpih_region_of_boxes(OWN * 2.0**-660, centres * 2.0**-660, 2.0**-660)
    assert one.dim == tiny.dim == 2
    assert np.allclose(tiny.vertices * 2.0**660, one.vertices, rtol=0, atol=1e-9)


def test_degenerate_lp_solver_failure_is_not_a_crash() -> None:
    """Found by the fuzzer (fuzz9-3): exact states nearly collinear (extent 6e-4 at -20) and one
    Byzantine value with two huge coordinates made HiGHS give up (status 4) on an implicit-
    equality LP of the flat region: a NumericalError out of ``agent_step``. A row the solver
    cannot decide is now taken as tight (a face: only smaller), after one interior-point retry."""
    values = np.array([
        [-19.999350979171247, -19.99961352412912, -19.99952537470727],
        [-19.99935218298189, -19.999616776835495, -19.9995256888165],
        [1e+163, -19.999277546173627, -1e+266],
        [-19.999022445571114, -19.999, -19.999439650729297],
        [-19.999226635381234, -19.999277546173627, -19.999492929793533]])
    for kind in ("box", "ball"):
        out = agent_step(make_rule("cpih_self"), values[4], values, 4, sizes=[0.0] * 5, kind=kind,
                         alpha=1.0)
        honest = values[[0, 1, 3, 4]]
        assert np.all(out.state >= honest.min(axis=0) - 1e-12)
        assert np.all(out.state <= honest.max(axis=0) + 1e-12)


def _failing_solve(real: Any, fail: Callable[[str, dict[str, Any]], bool]) -> Any:
    """``geometry.highs.solve`` (the geometry's ``linprog``) that reports a solver failure
    (status 4) when ``fail`` says."""
    def solve(c: Any, A_ub: Any, b_ub: Any, bounds: Any, method: str = "highs",
              options: dict[str, Any] | None = None) -> Any:
        if fail(method, dict(options or {})):
            return LPResult(status=4, message="fake solver failure", x=None, fun=None,
                            marginals=None)
        return real(c, A_ub, b_ub, bounds, method, options)
    return solve


def _thin_3d() -> tuple[np.ndarray, np.ndarray]:
    """A flat 3-D polytope: the square ``[0, 1]^2`` at ``z = 0.5``, as halfspaces."""
    A = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    b = np.array([1.0, 0, 1, 0, 0.5, -0.5])
    return A, b


def test_solver_failures_are_retried_with_other_methods(monkeypatch: pytest.MonkeyPatch) -> None:
    """A failure of the first method is asked again (interior point, then without presolve):
    the answer is the one the solver gives when it does not fail."""
    from cpih_net.geometry import highs
    from cpih_net.geometry.polytope import _vertices_from_halfspaces

    A, b = _thin_3d()
    lo, hi = np.full(3, -2.0), np.full(3, 2.0)
    expected = _vertices_from_halfspaces(A, b, lo, hi, 1e-9)
    calls: list[str] = []

    def fail(method: str, options: dict[str, Any]) -> bool:
        calls.append(method)
        return options.get("presolve", True)  # only the presolve-free retry succeeds

    monkeypatch.setattr(highs, "solve", _failing_solve(highs.solve, fail))
    got = _vertices_from_halfspaces(A, b, lo, hi, 1e-9)
    assert "highs-ipm" in calls and "highs-ds" in calls
    assert {tuple(v) for v in np.round(got, 9)} == {tuple(v) for v in np.round(expected, 9)}


def test_a_solver_that_always_fails_only_shrinks_the_result(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """When every method fails, each LP's caller does what can only shrink its result: an
    undecided region is empty, an undecided row is tight, and the Chebyshev centre of a known
    polytope falls back to its vertices' mean (a point of it). No NumericalError escapes."""
    from cpih_net.geometry import highs
    from cpih_net.geometry.polytope import (
        _implicit_equalities,
        _max_slack_rows,
        _vertices_from_halfspaces,
    )

    square = ConvexPolytope.from_vertices([[0, 0, 0.5], [1, 0, 0.5], [1, 1, 0.5], [0, 1, 0.5]])
    solid = ConvexPolytope.from_vertices(
        [[0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 2], [2, 2, 2]])
    A, b = _thin_3d()
    monkeypatch.setattr(highs, "solve", _failing_solve(highs.solve, lambda m, o: True))
    assert _vertices_from_halfspaces(A, b, np.full(3, -2.0), np.full(3, 2.0), 1e-9).shape == (0, 3)
    assert _max_slack_rows(A, b, 1e-9, np.ones(6, dtype=bool)).all()
    assert _implicit_equalities(A, b, 1e-9).all()
    for polytope in (square, solid):
        centre = polytope.chebyshev_center()
        assert centre is not None and polytope.contains(centre)
        assert np.allclose(centre, polytope.vertices.mean(axis=0))


def test_a_far_region_too_wide_to_square_counts_as_its_width_says() -> None:
    """Found with ``-W error`` (session 6): under imprecision that grows with distance, the
    evaluating attacker's value at 1e300 gets a box of half-width ~1e299 whose half-diagonal's
    squares overflow; the proxy's radius became inf (with a RuntimeWarning, a PluginError under
    ``-W error``) and the region was dropped. Its radius is now computed rescaled: the region
    counts as the same box 1e150 times nearer does (the proxy depends on direction and the ratio
    of radius to distance only)."""
    import warnings

    honest = [Box(c, 0.5) for c in ([0, 0], [4, 0], [5, 3], [2, 5], [-1, 3])]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        far = cpih_region([*honest, Box([1e300, 2e300], 4e299)])
    near = cpih_region([*honest, Box([1e150, 2e150], 4e149)])
    assert far.dim == near.dim == 2
    assert np.allclose(far.vertices[np.lexsort(far.vertices.T)],
                       near.vertices[np.lexsort(near.vertices.T)], rtol=0, atol=1e-9)


WIDE_FACET = Path(__file__).parent / "data" / "qhull-wide-facet-2026-9459.npz"


def test_a_wide_facet_qhull_refuses_gives_checked_vertices_not_an_error() -> None:
    """Campaign 2026 run 9459 (3-D `centerpoint`, balls with distance): the Chebyshev centre of
    a 90-row polytope in the unit frame had slack 3.6e-6, qhull's dual points went far out and
    its wide-facet check raised (QH6297); the run could not be judged. Now qhull is asked again
    allowing wide facets, and the vertices are kept because each satisfies every row."""
    from cpih_net.geometry.polytope import _qhull_vertices

    data = np.load(WIDE_FACET)
    A, b, interior = data["A"], data["b"], data["interior"]
    vertices = _qhull_vertices(A, b, interior)
    assert vertices.shape[0] >= 4  # a solid, not the one-point fallback
    assert float(np.max(A @ vertices.T - b[:, None])) <= 1e-12


def test_when_qhull_fails_twice_the_polytope_shrinks_to_its_interior_point(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import scipy.spatial

    from cpih_net.geometry.polytope import _qhull_vertices

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise scipy.spatial.QhullError("refused on purpose")

    monkeypatch.setattr(scipy.spatial, "HalfspaceIntersection", refuse)
    data = np.load(WIDE_FACET)
    got = _qhull_vertices(data["A"], data["b"], data["interior"])
    np.testing.assert_array_equal(got, data["interior"].reshape(1, -1))
