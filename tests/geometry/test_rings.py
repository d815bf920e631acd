"""The planar kernels (``geometry.rings``) and the general route's 2D intersection, against brute force.

``clip_rings`` clips for the boxes route (a batch, vertices merged once at the end), ``klevel``
(a batch of one) and the general route's 2D intersection (``ConvexPolytope.from_halfspaces``: a
batch of one, merged after every cut); ``inscribed_centres`` gives the boxes route's Chebyshev
centres (Cramer's rule) and the general route's (LU). These tests check the general route
against the brute-force oracle (scipy's LP and qhull from the definitions), both kernels bit
for bit against plain references written here from the definitions (Sutherland-Hodgman in
Python floats; every triple's 3x3 system solved on its own), that a polygon has the same bits
alone and in any batch, and the kernels' degenerate inputs.
"""

from __future__ import annotations

from itertools import combinations
from unittest.mock import patch

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.geometry import ConvexPolytope
from cpih_net.geometry import rings as kernels
from cpih_net.geometry.polytope import _polygon_from_halfspaces
from cpih_net.geometry.rings import clip_rings, inscribed_centres
from tests.geometry import oracle
from tests.geometry.conftest import examples


def _halfplanes(rng: np.random.Generator, m: int, spread: float) -> tuple[np.ndarray, np.ndarray]:
    """``m`` random unit halfplanes around a random point, most of them near it."""
    angles = rng.uniform(0.0, 2 * np.pi, m)
    A = np.column_stack([np.cos(angles), np.sin(angles)])
    centre = rng.uniform(-spread, spread, 2)
    b = A @ centre + rng.uniform(-0.2, 1.0, m) * spread
    return A, b


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(3, 14),
       spread=st.sampled_from([1e-3, 1.0, 40.0, 1e4]))
def test_from_halfspaces_in_2d_matches_brute_force(seed: int, m: int, spread: float) -> None:
    rng = np.random.default_rng(seed)
    A, b = _halfplanes(rng, m, spread)
    box = np.vstack([np.eye(2), -np.eye(2)])  # bounded (the oracle caps radii at 1e6)
    A = np.vstack([A, box])
    b = np.concatenate([b, np.full(4, 10 * spread)])
    ours = ConvexPolytope.from_halfspaces(A, b)
    tol = 1e-7 * spread * 10
    found = oracle.chebyshev(A, b)
    if found is None or found[1] < -tol:
        assert ours.is_empty
        return
    if not ours.is_empty:  # safety: nothing outside the true intersection
        assert (ours.vertices @ A.T - b).max() <= tol
    true_vertices = oracle.vertices(A, b, min_radius=1e-6 * spread)
    if true_vertices is not None:  # tightness: the true intersection lies inside ours
        assert ours.is_full_dimensional
        assert np.all(ours.contains(true_vertices, tol=tol))
        # the Chebyshev centre (of the clipped ring's polytope) has the LP's radius
        centre = ours.chebyshev_center()
        assert centre is not None
        radius = float(np.min(b - A @ centre))
        assert radius == pytest.approx(found[1], abs=tol, rel=1e-9)


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), batch=st.integers(1, 6),
       merge=st.sampled_from(["end", "each"]), degenerate=st.booleans(),
       excess=st.sampled_from(["elementwise", "matmul"]))
def test_clip_rings_has_the_same_bits_alone_and_in_a_batch(seed: int, batch: int, merge: str,
                                                           degenerate: bool, excess: str) -> None:
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 10))
    rings = np.empty((batch, 4, 2))
    for q in range(batch):
        lo, hi = rng.uniform(-5, 0, 2), rng.uniform(0.1, 5, 2)
        if degenerate:  # corners on a grid, met by the cuts below
            lo, hi = np.floor(4 * lo) / 4, np.ceil(4 * hi) / 4
        rings[q] = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
    if degenerate:  # normals on eighths of a turn, offsets on a grid: ties, cuts through corners
        angles = rng.integers(0, 8, (batch, k)) * (np.pi / 4)
        g = rng.integers(-4, 12, (batch, k)) * 0.25
    else:
        angles = rng.uniform(0, 2 * np.pi, (batch, k))
        g = rng.uniform(-1.0, 3.0, (batch, k))
    ux, uy = np.cos(angles), np.sin(angles)
    tol = np.full(batch, 1e-9)
    counts = np.full(batch, 4)
    # a batch of two or more takes the array path, a batch of one the plain-Python one
    together = clip_rings(rings, counts, ux, uy, g, tol, merge=merge, excess=excess)
    for q in range(batch):
        alone = clip_rings(rings[q:q + 1], counts[q:q + 1], ux[q:q + 1], uy[q:q + 1],
                           g[q:q + 1], tol[q:q + 1], merge=merge, excess=excess)[0]
        assert np.array_equal(alone, together[q])
        if alone.shape[0]:  # every vertex satisfies every halfplane (to tol) and the box
            assert np.all(alone @ np.vstack([ux[q], uy[q]]) <= g[q] + 1e-8)


def test_inscribed_centres_refuses_strips_and_masks_padding() -> None:
    # parallel constraints only (a strip): no triple is regular, no centre (the caller, the
    # boxes route, then goes through the polytope)
    ax = np.array([[1.0, -1.0, 1.0]])
    ay = np.array([[0.0, 0.0, 0.0]])
    _, _, found = inscribed_centres(ax, ay, np.array([[1.0, 1.0, 2.0]]),
                                    np.ones((1, 3), dtype=bool), np.array([1e-9]))
    assert not found[0]
    # a padded row (valid False) that would cut everything away is ignored
    b = np.array([[1.0, 1.0, 1.0, 1.0, -100.0]])
    axp = np.array([[1.0, -1.0, 0.0, 0.0, 1.0]])
    ayp = np.array([[0.0, 0.0, 1.0, -1.0, 0.0]])
    valid = np.array([[True, True, True, True, False]])
    px, py, found = inscribed_centres(axp, ayp, b, valid, np.array([1e-9]))
    assert found[0] and px[0] == pytest.approx(0.0, abs=1e-12)
    assert py[0] == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# the kernels bit for bit against plain references from the definitions


def _reference_clip(ring: np.ndarray, A: np.ndarray, b: np.ndarray, tol: float,
                    matmul: bool = False) -> np.ndarray:
    """Sutherland-Hodgman in Python floats: cut by the most violated halfplane (the first on
    a tie) until none is violated by more than ``tol``, dropping the satisfied ones; a vertex
    within ``tol`` of the line is inside; after every cut, each vertex within ``tol`` (per
    coordinate) of its successor is dropped (all of them: the first stays). The excesses in
    Python floats, or (``matmul``, as the general route always computed them) as the matrix
    product of the vertices and the remaining halfplanes."""
    poly = [(float(x), float(y)) for x, y in ring]
    A, b = np.array(A), np.array(b)
    while A.shape[0] and poly:
        if matmul:
            excess = [float(e) for e in (np.array(poly) @ A.T - b).max(axis=0)]
        else:
            excess = [max(float(a[0]) * x + float(a[1]) * y for x, y in poly) - float(c)
                      for a, c in zip(A, b, strict=True)]
        j = max(range(A.shape[0]), key=lambda q: (excess[q], -q))
        if excess[j] <= tol:
            break
        ax, ay, c = float(A[j, 0]), float(A[j, 1]), float(b[j])
        side = [ax * x + ay * y - c for x, y in poly]
        out = []
        for i, (x0, y0) in enumerate(poly):
            k = (i + 1) % len(poly)
            if side[i] <= tol:
                out.append((x0, y0))
            if (side[i] <= tol) != (side[k] <= tol):
                w = min(1.0, max(0.0, side[i] / (side[i] - side[k])))
                out.append((x0 + w * (poly[k][0] - x0), y0 + w * (poly[k][1] - y0)))
        if len(out) > 1:
            kept = [p for p, q in zip(out, out[1:] + out[:1], strict=True)
                    if abs(p[0] - q[0]) > tol or abs(p[1] - q[1]) > tol]
            out = kept or out[:1]
        poly = out
        keep = np.array([q != j and excess[q] > tol for q in range(A.shape[0])], dtype=bool)
        A, b = A[keep], b[keep]
    return np.array(poly).reshape(-1, 2)


def _degenerate_halfplanes(rng: np.random.Generator, m: int, spread: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Halfplanes that attack the clipper's ties: normals on a grid of eighths of a turn
    (repeated and opposite ones), offsets on a grid (cuts through vertices, equal excesses)."""
    angles = rng.integers(0, 8, m) * (np.pi / 4)
    A = np.column_stack([np.cos(angles), np.sin(angles)])
    b = rng.integers(-2, 4, m) * (0.25 * spread)
    return A, b


def _box_ring(spread: float) -> np.ndarray:
    return np.array([[-spread, -spread], [spread, -spread], [spread, spread], [-spread, spread]])


@settings(max_examples=examples(80), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 44),
       spread=st.sampled_from([1e-3, 1.0, 40.0, 1e4]), degenerate=st.booleans(),
       excess=st.sampled_from(["elementwise", "matmul"]))
def test_clip_rings_merging_after_every_cut_is_the_reference_bit_for_bit(
        seed: int, m: int, spread: float, degenerate: bool, excess: str) -> None:
    rng = np.random.default_rng(seed)
    A, b = (_degenerate_halfplanes if degenerate else _halfplanes)(rng, m, spread)
    ring, tol = _box_ring(2 * spread), 1e-9 * spread
    expected = _reference_clip(ring, A, b, tol, matmul=excess == "matmul")
    args = (ring[None], np.array([4]), A[None, :, 0], A[None, :, 1], b[None], np.array([tol]))
    got = clip_rings(*args, merge="each", excess=excess)[0]  # a batch of one: Python
    with patch.object(kernels, "ONE_RING_AT_MOST", 0):  # the array path
        arrays = clip_rings(*args, merge="each", excess=excess)[0]
    for ours in (got, arrays):
        assert ours.shape == expected.shape
        assert np.array_equal(ours, expected)
        assert np.array_equal(np.signbit(ours), np.signbit(expected))
    if excess == "matmul":
        # the general route's 2D intersection (the box's ring cut by the halfplanes) is this
        lo, hi = np.full(2, -2 * spread), np.full(2, 2 * spread)
        assert np.array_equal(_polygon_from_halfspaces(A, b, lo, hi, tol), expected)


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 30), degenerate=st.booleans())
def test_clip_rings_merge_modes_give_the_same_polygon_up_to_rounding(
        seed: int, m: int, degenerate: bool) -> None:
    rng = np.random.default_rng(seed)
    A, b = (_degenerate_halfplanes if degenerate else _halfplanes)(rng, m, 1.0)
    ring, tol = _box_ring(2.0), 1e-9
    args = (ring[None], np.array([4]), A[None, :, 0], A[None, :, 1], b[None], np.array([tol]))
    end, each = clip_rings(*args)[0], clip_rings(*args, merge="each")[0]
    assert (end.shape[0] == 0) == (each.shape[0] == 0)
    if end.shape[0]:  # every vertex of one lies on the other (within a few tol)
        gaps = np.abs(end[:, None, :] - each[None, :, :]).max(axis=2)
        assert gaps.min(axis=1).max() <= 4 * tol or ConvexPolytope.polygon(each, tol).contains(
            end, tol=4 * tol).all()
        assert gaps.min(axis=0).max() <= 4 * tol or ConvexPolytope.polygon(end, tol).contains(
            each, tol=4 * tol).all()


def _reference_centre(A: np.ndarray, b: np.ndarray, bound: float) -> np.ndarray | None:
    """Every triple of constraints tight, its 3x3 system solved on its own by LAPACK's LU (a
    determinant within ``1e-12`` of zero: skipped); of the solutions with every slack
    ``>= -bound`` (the slacks, as the general route always computed them, a matrix product of
    the stacked solutions and the constraints) the first with the largest radius."""
    solutions = []
    for i, j, k in combinations(range(A.shape[0]), 3):
        system = np.array([[A[q, 0], A[q, 1], 1.0] for q in (i, j, k)])
        if abs(float(np.linalg.det(system))) > 1e-12:
            solutions.append(np.linalg.solve(system, np.array([b[i], b[j], b[k]])))
    if not solutions:
        return None
    S = np.array(solutions)
    slack = b[None, :] - S[:, :2] @ A.T - S[:, 2:3]
    best = None
    for q in range(S.shape[0]):
        if np.all(slack[q] >= -bound) and (best is None or S[q, 2] > S[best, 2]):
            best = q
    return None if best is None else S[best, :2]


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(3, 12),
       spread=st.sampled_from([1e-3, 1.0, 1e4]), degenerate=st.booleans())
def test_inscribed_centres_by_lu_is_the_reference_bit_for_bit(
        seed: int, m: int, spread: float, degenerate: bool) -> None:
    rng = np.random.default_rng(seed)
    A, b = (_degenerate_halfplanes if degenerate else _halfplanes)(rng, m, spread)
    A, b = np.vstack([A, np.eye(2), -np.eye(2)]), np.concatenate([b, np.full(4, 2 * spread)])
    bound = 1e-9 * float(np.max(np.abs(b)))
    expected = _reference_centre(A, b, bound)
    valid = np.ones((1, A.shape[0]), dtype=bool)
    px, py, found = inscribed_centres(A[None, :, 0], A[None, :, 1], b[None], valid,
                                      np.array([bound]), solver="lu")
    assert bool(found[0]) == (expected is not None)
    if expected is None:
        return
    assert px[0] == expected[0] and py[0] == expected[1]
    # Cramer's rule finds the same centre up to rounding (or, on a tie, another one of the
    # same radius)
    cx, cy, found_c = inscribed_centres(A[None, :, 0], A[None, :, 1], b[None], valid,
                                        np.array([bound]))
    assert found_c[0]
    def radius(x: float, y: float) -> float:
        return float(np.min(b - A @ np.array([x, y])))

    assert radius(cx[0], cy[0]) == pytest.approx(radius(px[0], py[0]), abs=1e-8 * spread)


def test_inscribed_centres_lu_alone_and_in_a_padded_batch() -> None:
    rng = np.random.default_rng(7)
    sets = [_halfplanes(rng, m, 1.0) for m in (3, 5, 8)]
    width = max(A.shape[0] for A, _ in sets)
    ax, ay = np.full((3, width), np.nan), np.full((3, width), np.nan)  # padding: anything
    b, valid = np.full((3, width), np.inf), np.zeros((3, width), dtype=bool)
    for q, (A, c) in enumerate(sets):
        m = A.shape[0]
        ax[q, :m], ay[q, :m], b[q, :m], valid[q, :m] = A[:, 0], A[:, 1], c, True
    bound = np.full(3, 1e-9)
    px, py, found = inscribed_centres(ax, ay, b, valid, bound, solver="lu")
    for q, (A, c) in enumerate(sets):
        one = inscribed_centres(A[None, :, 0], A[None, :, 1], c[None],
                                np.ones((1, A.shape[0]), dtype=bool), bound[:1], solver="lu")
        assert (one[0][0], one[1][0], one[2][0]) == (px[q], py[q], found[q])


def test_the_kernels_refuse_unknown_modes_and_too_few_constraints() -> None:
    square = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    one = np.array([[1.0]])
    with pytest.raises(ValueError, match="merge"):
        clip_rings(square, np.array([4]), one, one * 0, one, np.array([1e-9]),
                   merge="never")
    with pytest.raises(ValueError, match="excess"):
        clip_rings(square, np.array([4]), one, one * 0, one, np.array([1e-9]),
                   excess="fma")
    with pytest.raises(ValueError, match="solver"):
        inscribed_centres(one, one, one, np.ones((1, 1), dtype=bool), np.array([1e-9]),
                          solver="qr")
    # two constraints have no triple: nothing found (the polytope then asks its LP)
    _, _, found = inscribed_centres(np.array([[1.0, -1.0]]), np.array([[0.0, 0.0]]),
                                    np.array([[1.0, 1.0]]), np.ones((1, 2), dtype=bool),
                                    np.array([1e-9]), solver="lu")
    assert not found[0]
    # no halfplane at all: the ring unchanged, not merged, in either mode
    tiny = np.array([[[0.0, 0.0], [1e-12, 0.0], [1.0, 1.0]]])
    none = np.zeros((1, 0))
    assert clip_rings(tiny, np.array([3]), none, none, none, np.array([1e-9]),
                      merge="each")[0].shape == (3, 2)
    assert clip_rings(tiny, np.array([3]), none, none, none, np.array([1e-9]))[0].shape == (2, 2)


def _clip_batch(rng: np.random.Generator, batch: int, layout: str
                ) -> tuple[np.ndarray, ...]:
    """Squares (some empty) and halfplanes for :func:`clip_rings`, of a layout: ``plain``,
    ``grid`` (ties, cuts through corners), ``huge`` (coordinates 1e299 to 1e301, beyond the
    far cut's guard) or ``mixed`` (small rings done early beside rings cut many times)."""
    k = int(rng.integers(1, 30))
    lo, hi = rng.uniform(-5, 0, (batch, 2)), rng.uniform(0.1, 5, (batch, 2))
    if layout == "grid":
        lo, hi = np.floor(4 * lo) / 4, np.ceil(4 * hi) / 4
    elif layout == "huge":
        scale = 10.0 ** rng.uniform(299, 301, (batch, 1))
        lo, hi = lo * scale, hi * scale
    rings = np.stack([np.column_stack([lo[:, 0], lo[:, 1]]), np.column_stack([hi[:, 0], lo[:, 1]]),
                      np.column_stack([hi[:, 0], hi[:, 1]]), np.column_stack([lo[:, 0], hi[:, 1]])],
                     axis=1)
    if layout == "grid":
        angles = rng.integers(0, 8, (batch, k)) * (np.pi / 4)
        g = rng.integers(-4, 12, (batch, k)) * 0.25
    else:
        angles = rng.uniform(0, 2 * np.pi, (batch, k))
        g = rng.uniform(-1.0, 3.0, (batch, k))
    if layout in ("mixed", "huge"):  # half the rings satisfy every halfplane at once
        g[::2] += 100.0
    if layout == "huge":
        g *= np.abs(rings).max(axis=(1, 2))[:, None]
    counts = np.where(rng.random(batch) < 0.1, 0, 4)
    active = rng.random((batch, k)) < 0.8 if rng.random() < 0.5 else None
    return rings, counts, np.cos(angles), np.sin(angles), g, active


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), batch=st.integers(2, 40),
       layout=st.sampled_from(["plain", "grid", "huge", "mixed"]),
       merge=st.sampled_from(["end", "each"]), excess=st.sampled_from(["elementwise", "matmul"]),
       tol=st.sampled_from([1e-9, 0.0, -1.0]))
def test_clip_rings_taking_done_rings_out_is_the_old_loop_bit_for_bit(
        seed: int, batch: int, layout: str, merge: str, excess: str, tol: float) -> None:
    """``clip_rings`` takes the rings that are done out of its batch (``DROP_DONE``), where
    the old loop went on cutting them at 1e300: every ring has the old loop's bits."""
    rings, counts, ux, uy, g, active = _clip_batch(np.random.default_rng(seed), batch, layout)
    tols = np.full(batch, tol)
    with np.errstate(over="ignore", invalid="ignore"):
        new = clip_rings(rings, counts, ux, uy, g, tols, active, merge=merge, excess=excess)
        with patch.object(kernels, "DROP_DONE", False):
            old = clip_rings(rings, counts, ux, uy, g, tols, active, merge=merge, excess=excess)
    for q, (p, r) in enumerate(zip(new, old, strict=True)):
        assert p.shape == r.shape and p.tobytes() == r.tobytes(), f"ring {q}"


def test_the_far_cut_guard_keeps_rings_that_the_old_loop_cut_at_1e300() -> None:
    """A ring done at once but reaching past 1e300 is cut by the old loop's "keeps
    everything" halfplane ``x <= 1e300`` while the others go on; taking it out regardless
    would change its bits, so the guard (``_far_cut_keeps``) keeps it in the batch."""
    big = np.array([[0.0, 0.0], [1.5e300, 0.0], [1.5e300, 1.5e300], [0.0, 1.5e300]])
    small = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    rings = np.stack([big, small, small])
    angles = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    ux, uy = np.tile(np.cos(angles), (3, 1)), np.tile(np.sin(angles), (3, 1))
    g = np.tile(1.0 + 0.1 * np.arange(12), (3, 1))
    g[0] = 1.6e300  # every halfplane holds the big ring: done in the first round
    args = (rings, np.full(3, 4), ux, uy, g, np.full(3, 1e-9))
    with patch.object(kernels, "DROP_DONE", False):
        old = clip_rings(*args)
    assert old[0][:, 0].max() == 1e300  # the old loop did cut it
    new = clip_rings(*args)
    assert all(p.tobytes() == r.tobytes() for p, r in zip(new, old, strict=True))
    with patch.object(kernels, "_far_cut_keeps", lambda px, *rest: np.ones(px.shape[0], bool)):
        unguarded = clip_rings(*args)
    assert unguarded[0].tobytes() != old[0].tobytes()


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), batch=st.integers(1, 30), width=st.integers(3, 14),
       layout=st.sampled_from(["polygons", "grid", "parallel", "rectangles", "huge", "holes"]))
def test_inscribed_centres_on_live_triples_is_the_padded_route_bit_for_bit(
        seed: int, batch: int, width: int, layout: str) -> None:
    """``inscribed_centres`` (Cramer) solves only each row's triples of valid constraints
    (``FLAT_TRIPLES``): centres and ``found`` have the padded route's bits, on rings of 0 to
    ``width`` edges, masks with holes, duplicate and parallel edges (ties, singular
    triples), offsets near 1e300 (radii that overflow to +-inf) and zero bounds."""
    rng = np.random.default_rng(seed)
    n = rng.integers(0, width + 1, batch)
    valid = np.arange(width)[None, :] < n[:, None]
    if layout == "holes":
        valid = rng.random((batch, width)) < 0.7
    if layout == "grid":
        angles = rng.integers(0, 8, (batch, width)) * (np.pi / 4)
        b = rng.integers(-2, 6, (batch, width)) * 0.5
    else:
        angles = np.sort(rng.uniform(0, 2 * np.pi, (batch, width)), axis=1)
        b = rng.uniform(0.1, 3.0, (batch, width))
    if layout == "parallel":
        angles[:, 1::2] = angles[:, ::2][:, :angles[:, 1::2].shape[1]]  # duplicate normals
        b[:, 1::3] = b[:, ::3][:, :b[:, 1::3].shape[1]]
    if layout == "rectangles":  # long rectangles: equal radii at different centres (ties)
        angles = rng.integers(0, 4, (batch, width)) * (np.pi / 2)
        b = np.where(angles % np.pi == 0, rng.integers(2, 4, (batch, 1)), 1.0).astype(float)
    ax, ay = np.cos(angles), np.sin(angles)
    if layout == "rectangles":
        ax, ay = np.round(ax), np.round(ay)
    if layout == "huge":  # radii and centres overflow: -inf radii that stay feasible (and
        with np.errstate(over="ignore"):  # some offsets infinite)
            b = b * 10.0 ** rng.uniform(300, 308, (batch, 1)) * rng.choice([-1.0, 1.0], b.shape)
    bound = np.where(rng.random(batch) < 0.3, 0.0, 1e-9 * np.abs(b).max(axis=1))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        new = inscribed_centres(ax, ay, b, valid, bound)
        with patch.object(kernels, "FLAT_TRIPLES", False):
            old = inscribed_centres(ax, ay, b, valid, bound)
    for got, want in zip(new, old, strict=True):
        assert got.shape == want.shape and got.dtype == want.dtype
        assert got.tobytes() == want.tobytes()


def test_inscribed_centres_ties_and_infinite_radii_are_the_padded_routes() -> None:
    """The fixed cases behind the property test: a 4 x 2 rectangle (triples (0, 2, 3) and
    (1, 2, 3) both give radius 1, at (1, 0) and (-1, 0): the first in lexicographic order is
    taken) padded beside a wider ring, and a row whose only feasible radius is -inf (its
    ``found`` is triple (0, 1, 2)'s, as ``argmax`` over -inf gives)."""
    ax = np.array([[1.0, -1.0, 0.0, 0.0, 0.0], [1.0, -1.0, 0.0, 0.0, 1.0]])
    ay = np.array([[0.0, 0.0, 1.0, -1.0, 0.0], [0.0, 0.0, 1.0, -1.0, 0.0]])
    b = np.array([[2.0, 2.0, 1.0, 1.0, 0.0], [2.0, 2.0, 1.0, 1.0, 5.0]])
    valid = np.array([[True, True, True, True, False], [True] * 5])
    bound = np.full(2, 1e-9)
    new = inscribed_centres(ax, ay, b, valid, bound)
    with patch.object(kernels, "FLAT_TRIPLES", False):
        old = inscribed_centres(ax, ay, b, valid, bound)
    assert new[0].tolist() == [1.0, 1.0] and new[1].tolist() == [0.0, 0.0]
    assert all(p.tobytes() == q.tobytes() for p, q in zip(new, old, strict=True))
    # radii of -inf: b so large that Cramer's numerators overflow
    ax = np.array([[0.98540236, -0.15649507, -0.56589036]] * 2)
    ay = np.array([[0.17024154, -0.98767874, 0.8244805]] * 2)
    b = np.array([[-8.90932041e307, -8.28837389e307, -7.80025814e307]] * 2)
    valid = np.ones((2, 3), bool)
    with np.errstate(over="ignore", invalid="ignore"):
        r = kernels._cramer_of(ax, ay, b, np.arange(2), np.zeros(2, np.intp), np.ones(2, np.intp),
                               np.full(2, 2), valid[:, 0])[2]
        new = inscribed_centres(ax, ay, b, valid, np.array([1e-9, np.inf]))
        with patch.object(kernels, "FLAT_TRIPLES", False):
            old = inscribed_centres(ax, ay, b, valid, np.array([1e-9, np.inf]))
    assert np.isneginf(r).all() and new[2].all()  # found, with a radius of -inf
    assert all(p.tobytes() == q.tobytes() for p, q in zip(new, old, strict=True))


@pytest.mark.parametrize("seed", range(4))
def test_merged_rings_are_the_per_ring_boolean_index_bit_for_bit(seed: int) -> None:
    """``_merged_rings`` cuts one gathered array into the rings: each is ``both[b][apart[b]]``
    to the bit (empty rings, rings that merge to one vertex, signed zeros, tol 0)."""
    rng = np.random.default_rng(seed)
    batch, width = 40, 9
    px = np.round(rng.normal(size=(batch, width)), 1)  # many vertices within tol of the next
    py = np.round(rng.normal(size=(batch, width)), 1)
    px[::7], py[::7] = -0.0, 0.0  # every vertex merges
    n = rng.integers(0, width + 1, batch)
    tol = np.where(rng.random(batch) < 0.3, 0.0, 0.05)
    got = kernels._merged_rings(px, py, n, tol)
    apart = kernels._apart(px, py, n, tol[:, None])
    both = np.stack([px, py], axis=2)
    for b, ring in enumerate(got):
        want = both[b][apart[b]]
        assert ring.shape == want.shape and ring.tobytes() == want.tobytes()
        assert ring.flags.c_contiguous
    assert {ring.shape[0] for ring in got} >= {0, 1}
