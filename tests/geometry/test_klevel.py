"""The planar refinement route (:mod:`cpih_net.geometry.klevel`) and the simulator's filtered
pair route (``boxes._rings_of_some_boxes``) against the routes they replace and the exact
rational oracle, adversarial inputs included.

``cpih_region`` takes the refinement route for more than 24 points, boxes or balls of one
radius in the plane. Every case here is computed twice: by ``cpih_region`` (the new route) and
with the new route switched off (the pair-sweep and cone routes it replaced); the two regions
must agree to rounding of the instance's scale, emptiness included, and for points every
vertex of the new region is checked in exact rational arithmetic
(:func:`tests.geometry.exact.excess`). The inputs are what an adversary would send: grids
(ties, collinear triples, coincident centres), far outliers, negative and huge offsets, tiny
spreads.
"""

from __future__ import annotations

import tracemalloc
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cpih_net.geometry import Ball, Box, ConvexPolytope, Point, Region, boxes, cpih_region, hulls, klevel
from cpih_net.geometry.boxes import rings_of_boxes
from cpih_net.geometry.frame import robust_frames
from cpih_net.geometry.klevel import depth_ring, eroded_ring, violations
from tests.geometry import exact
from tests.geometry.conftest import examples

LAYOUTS = ("uniform", "grid", "clustered", "collinear", "far", "negative", "huge", "tiny")
KINDS = ("point", "box", "unequal", "mixed", "ball")


def old_route(regions: list[Region], level: int | None, self_index: int | None
              ) -> ConvexPolytope:
    """The same call with the refinement route switched off."""
    with mock.patch.object(hulls, "planar_region", lambda *args, **kwargs: None):
        return cpih_region(regions, level=level, self_index=self_index)


def make_regions(seed: int, n: int, kind: str, layout: str) -> tuple[list[Region], float]:
    """``n`` regions of ``kind`` placed by ``layout``; also the instance's scale."""
    rng = np.random.default_rng(seed)
    spread, offset = 10.0, 0.0
    if layout == "grid":
        centres = rng.integers(0, 4, (n, 2)).astype(float) * 2.5
    elif layout == "clustered":
        centres = rng.uniform(0, 10, (3, 2))[rng.integers(0, 3, n)]
        centres[: n // 2] += rng.uniform(-1, 1, (n // 2, 2))
    elif layout == "collinear":
        centres = rng.uniform(0, 10, (n, 2))
        line = rng.choice(n, size=n // 2, replace=False)
        s = rng.uniform(0, 10, line.size)
        centres[line] = np.column_stack([s, 0.5 * s + 1.0])  # exactly on y = x / 2 + 1
    else:
        centres = rng.uniform(0, 10, (n, 2))
    if layout == "far":
        far = rng.choice(n, size=max(1, n // 4 - 1), replace=False)
        direction = rng.standard_normal((far.size, 2))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        centres[far] = 5.0 + float(rng.choice([1e4, 1e9, 1e100])) * direction
    elif layout == "negative":
        offset = -1e3
    elif layout == "huge":
        offset = 1e9
    elif layout == "tiny":
        spread = 1e-6
        centres *= 1e-7
    centres = centres + offset
    size = 0.03 * spread
    regions: list[Region] = []
    for k, c in enumerate(centres):
        if kind == "point" or (kind == "mixed" and k % 3 == 0):
            regions.append(Point(c))
        elif kind == "box":
            regions.append(Box(c, size * 10))
        elif kind == "ball":
            regions.append(Ball(c, size * 10))
        else:
            regions.append(Box(c, rng.uniform(0.01, 0.6, 2) * spread * 0.5))
    return regions, spread


def assert_same_region(new: ConvexPolytope, old: ConvexPolytope, scale: float, what: str
                       ) -> None:
    tol = 1e-7 * scale
    if new.is_empty or old.is_empty:
        other = old if new.is_empty else new
        if not other.is_empty:
            extent = np.ptp(other.vertices, axis=0).max()
            assert extent <= 1e-6 * scale, (
                f"{what}: one route empty, the other {extent:.3g} across: {other.vertices}")
        return
    gap = new.hausdorff_distance(old)
    assert gap <= tol, f"{what}: routes differ by {gap:.3g} (tolerance {tol:.3g})"


def assert_exact_for_points(new: ConvexPolytope, regions: list[Region], level: int,
                            self_index: int | None, scale: float) -> None:
    """Every vertex of the new region satisfies every constraint, in rational arithmetic."""
    if new.is_empty:
        return
    sets = [np.asarray(r.center)[None, :] for r in regions]
    for v in new.vertices:
        worst = exact.excess(v, sets, level, self_index)
        assert worst <= 1e-8 * scale, f"vertex {v} is {worst:.3g} outside the exact region"


def check(seed: int, n: int, kind: str, layout: str, level_kind: str, trust: bool) -> None:
    regions, spread = make_regions(seed, n, kind, layout)
    rng = np.random.default_rng(seed + 1)
    level = {"default": -(-n // 3), "one": 1, "random": int(rng.integers(1, n // 2 + 1))}[level_kind]
    self_index = int(rng.integers(0, n)) if trust else None
    what = f"seed={seed} n={n} kind={kind} layout={layout} level={level} self={self_index}"
    new = cpih_region(regions, level=level, self_index=self_index)
    old = old_route(regions, level, self_index)
    # the regions' own scale: at level 1 the far values are part of the hull; and the frame's,
    # the resolution both routes promise (docs/geometry.md, "Numerical model"): with fewer
    # than `level` far regions beside a cluster, the far ones set it (seed 195, n 28, level 4:
    # six regions at 1e100, so the frame's scale is ~1e100 and the cluster is one point at
    # the origin to within 1e-9 of it; the two routes' single points lay 1.9e84 apart)
    lower, upper = hulls._extents(regions)
    frame = float(robust_frames(lower[None], upper[None], level, self_index)[1][0])
    scale = max([spread, frame] + [float(np.ptp(r.vertices, axis=0).max()) for r in (new, old)
                                   if not r.is_empty])
    own = regions[self_index] if self_index is not None else None
    centre = None if own is None else getattr(own, "center", None)
    if own is not None and centre is None:
        centre = own.vertices.mean(axis=0)
    if centre is not None and layout == "far" and np.abs(centre).max() > 1e3:
        # the trusted own region is itself one of the far ones: outside the numerical model's
        # frame (docs/geometry.md, "Numerical model"), where a route may only shrink the region
        # (found by the slow fuzzer: seed 161955, n 25, level 9, self 19: the new route empty,
        # the old one a segment 1e100 long; which one is exact there is open)
        assert new.is_empty or all(old.contains(v, tol=1e-7 * scale) for v in new.vertices), what
        return
    assert_same_region(new, old, scale, what)
    if kind == "point" and layout not in ("far", "huge") and n <= 28:
        assert_exact_for_points(new, regions, level, self_index, scale)


@settings(max_examples=examples(8), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(25, 36), kind=st.sampled_from(KINDS),
       layout=st.sampled_from(LAYOUTS),
       level_kind=st.sampled_from(["default", "default", "one", "random"]),
       trust=st.booleans())
def test_refinement_matches_the_old_route(seed: int, n: int, kind: str, layout: str,
                                          level_kind: str, trust: bool) -> None:
    check(seed, n, kind, layout, level_kind, trust)


@pytest.mark.slow
@settings(max_examples=examples(300), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(25, 90), kind=st.sampled_from(KINDS),
       layout=st.sampled_from(LAYOUTS),
       level_kind=st.sampled_from(["default", "one", "random"]), trust=st.booleans())
def test_refinement_matches_the_old_route_many(seed: int, n: int, kind: str, layout: str,
                                               level_kind: str, trust: bool) -> None:
    check(seed, n, kind, layout, level_kind, trust)


@pytest.mark.parametrize("kind", ["point", "box", "unequal"])
@pytest.mark.parametrize("layout", ["grid", "collinear", "far"])
def test_fixed_adversarial_cases(kind: str, layout: str) -> None:
    for seed in range(3):
        check(seed, 30, kind, layout, "default", seed == 1)


def test_coincident_centres_and_a_single_point_region() -> None:
    """Every centre on one of two spots: the region is a segment or a point, never lost."""
    centres = np.array([[1.0, 2.0]] * 20 + [[3.0, -1.0]] * 10)
    regions = [Point(c) for c in centres]
    for level in (1, 5, 10, 11, 20):
        assert_same_region(cpih_region(regions, level=level), old_route(regions, level, None),
                           1.0, f"level {level}")
    assert cpih_region(regions, level=11).vertices.tolist() == [[1.0, 2.0]]


def test_the_oracle_flags_outside_points_and_passes_inside_ones() -> None:
    """Depth 2 of the square's corners and centre is the centre: a point a hair outside
    fails in some window, the centre passes in every one."""
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.0]])
    failed, _ = violations(np.array([[1.0, 1.0], [1.0 + 1e-6, 1.0]]), pts, None, 3, None, 4e-9)
    assert not failed[0].any() and failed[1].any()
    boxes, _ = violations(np.array([[1.0, 1.0], [1.0, 1.0 + 1e-6]]), pts, np.zeros_like(pts), 3,
                          None, 4e-9)
    assert not boxes[0].any() and boxes[1].any()


def plain_sweep(v: np.ndarray, corners: np.ndarray, q: int | None, own: int | None, t: int,
                tau: float) -> tuple[np.ndarray, np.ndarray]:
    """The depth oracle of one window written plainly, one numpy expression a step (the
    first version of ``klevel._sweep``): the reference for the in-place one."""
    wx = corners[None, :, 0] - v[:, None, 0]
    wy = corners[None, :, 1] - v[:, None, 1]
    r = np.sqrt(wx * wx + wy * wy)
    far = r > tau
    sin = tau / np.where(far, r, np.inf)
    cos = np.sqrt(1.0 - sin * sin)
    cwy, cwx, swx, swy = cos * wy, cos * wx, sin * wx, sin * wy
    opening = klevel._pseudo_angle(-cwy - swx, cwx - swy)
    closing = klevel._pseudo_angle(cwy - swx, -cwx - swy)
    if q:
        opening -= q
        opening += np.where(opening < 0, 4.0, 0.0)
        closing -= q
        closing += np.where(closing < 0, 4.0, 0.0)
    n = corners.shape[0]
    weight = np.ones(n, dtype=np.int64)
    if own is not None:
        weight[own] = t
    initial = ((far & (closing < opening)) * weight[None, :]).sum(axis=1)
    opening = np.where(far, opening, 5.0)
    closing = np.where(far, closing, 5.0)
    open_key, close_key = klevel._encode(opening, 2), klevel._encode(closing, 1)
    if own is not None:
        open_key[:, own] += 1
        close_key[:, own] -= 1
    keys = np.sort(np.concatenate([close_key, open_key], axis=1), axis=1)
    tags = keys & 3
    running = np.cumsum(np.array([-t, -1, 1, t], dtype=np.int64)[tags], axis=1) + initial[:, None]
    coords = klevel._decode(keys)
    width = 4.0 if q is None else 1.0
    scores = np.where((tags >= 2) & (coords < width), running, -1)
    best = scores.argmax(axis=1)
    rows = np.arange(v.shape[0])
    peak = scores[rows, best]
    at_start = initial >= peak
    failed = np.maximum(peak, initial) > (n - 1 if own is not None else n - t)
    here = np.where(at_start, 0.0, np.clip(coords[rows, best], 0.0, width))
    nxt = np.where(at_start, np.argmax(coords > 0.0, axis=1), best + 1)
    has_next = nxt < keys.shape[1]
    after = np.clip(coords[rows, np.minimum(nxt, keys.shape[1] - 1)], 0.0, width)
    after = np.where(has_next & (after > here), after, width)
    return failed, (0 if q is None else q) + 0.5 * (here + after)


def check_oracle(seed: int, n: int, layout: str, sizes: str, trust: bool, tau: float) -> None:
    rng = np.random.default_rng(seed)
    c = rng.uniform(0, 1, (n, 2))
    if layout == "grid":
        c = np.round(c * 3) / 3  # ties, collinear triples
    elif layout == "stacked":
        c[: n // 2] = c[0]
    elif layout == "collinear":
        c[:, 1] = 0.5 * c[:, 0]
    elif layout == "far":
        c[: max(1, n // 5)] *= 1e9
    h = {"points": None, "equal": np.full((n, 2), 0.1),
         "unequal": rng.uniform(0, 0.3, (n, 2))}[sizes]
    t = int(rng.integers(1, n + 1))
    own = int(rng.integers(0, n)) if trust else None
    picks = rng.integers(0, n, (6, 2))
    v = np.vstack([rng.uniform(-0.2, 1.2, (6, 2)), c[picks[:, 0]],  # on corners, between them
                   0.5 * (c[picks[:, 0]] + c[picks[:, 1]])])
    what = f"seed={seed} n={n} {layout} {sizes} t={t} own={own} tau={tau}"
    for q in [None] if h is None else [0, 1, 2, 3]:
        corners = c if h is None or q is None else c - klevel.QUADRANTS[q] * h
        got, want = klevel._sweep(v, corners, q, own, t, tau), plain_sweep(v, corners, q, own, t,
                                                                            tau)
        assert np.array_equal(got[0], want[0]), what
        assert got[1].tobytes() == want[1].tobytes(), what
    # the blocks (sized to the cache) change neither the verdicts nor the bends, nor their order
    theta = rng.uniform(0, 2 * np.pi, 21)
    quadrant = None if h is None else np.floor(theta / klevel.HALF_PI).astype(np.intp)
    results = []
    for cells in (1, 10**9):
        with mock.patch.object(klevel, "_BLOCK_CELLS", cells):
            bx, by = klevel._bends(theta, quadrant, c, h, t, own)
            results.append((violations(v, c, h, t, own, tau), bx, by,
                            klevel.level(bx, by, c, h, t, own)))
    (va, ba, bya, ga), (vb, bb, byb, gb) = results
    assert np.array_equal(va[0], vb[0]) and va[1].tobytes() == vb[1].tobytes(), what
    assert ba.tobytes() == bb.tobytes() and bya.tobytes() == byb.tobytes(), what
    assert ga.tobytes() == gb.tobytes(), what


ORACLE_LAYOUTS = ("uniform", "grid", "stacked", "collinear", "far")


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 60), layout=st.sampled_from(ORACLE_LAYOUTS),
       sizes=st.sampled_from(["points", "equal", "unequal"]), trust=st.booleans(),
       tau=st.sampled_from([0.0, 4e-12, 1e-3]))
def test_the_in_place_oracle_is_the_plain_one_bit_for_bit(seed: int, n: int, layout: str,
                                                          sizes: str, trust: bool,
                                                          tau: float) -> None:
    """``klevel._sweep`` (in place, int32 counts, keys compared instead of decoded) gives the
    verdicts and least-covered angles of the plain formulas, bit for bit, on ties, stacked
    duplicates, collinear sets and far outliers, with vertices on the corners themselves; and
    the cache-sized blocks change no verdict, bend or level."""
    check_oracle(seed, n, layout, sizes, trust, tau)


@pytest.mark.slow
@settings(max_examples=examples(400), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 400), layout=st.sampled_from(ORACLE_LAYOUTS),
       sizes=st.sampled_from(["points", "equal", "unequal"]), trust=st.booleans(),
       tau=st.sampled_from([0.0, 4e-12, 1e-3]))
def test_the_in_place_oracle_is_the_plain_one_bit_for_bit_many(seed: int, n: int, layout: str,
                                                               sizes: str, trust: bool,
                                                               tau: float) -> None:
    check_oracle(seed, n, layout, sizes, trust, tau)


def test_erosion_of_a_flat_region_is_empty() -> None:
    segment = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert eroded_ring(segment, np.array([0.1, 0.1]), 0.0, 1e-9).shape == (0, 2)
    assert eroded_ring(segment, np.zeros(2), 0.0, 1e-9).shape == (2, 2)  # points: no erosion


def test_memory_is_linear_in_the_number_of_regions() -> None:
    """No n x n array: 4,000 points would need 128 MB for one; the route stays far below."""
    rng = np.random.default_rng(5)
    n = 4000
    centres = rng.uniform(-5, 5, (n, 2))
    tracemalloc.start()
    try:
        ring = depth_ring(centres, None, -(-n // 3), None, 1e-9)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert ring is not None and ring.shape[0] >= 3
    assert peak < 16 * 2**20, f"peak {peak / 2**20:.1f} MiB"


# ---------------------------------------------------------------------------------------------
# the simulator's route for 9 to 24 neighbours: only the pairs that can sit at the level


def dense_rings(x: np.ndarray, c: np.ndarray, h: np.ndarray, t: int, trust: bool, snap: bool
                ) -> list[np.ndarray]:
    """The same batch through the dense route (every pair's normals)."""
    with mock.patch.object(boxes, "FEW_PAIRS", 10**6):
        return rings_of_boxes(x, c, h, t, trust, snap=snap)


def some_boxes_instance(seed: int, layout: str) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    batch, m = 6, int(rng.integers(9, 25))
    if layout == "grid":  # ties, collinear triples, coincident centres, the point on a centre
        x = rng.integers(0, 4, (batch, 2)).astype(float)
        c = rng.integers(0, 4, (batch, m, 2)).astype(float)
    else:
        x = rng.uniform(0, 10, (batch, 2))
        c = x[:, None, :] + rng.uniform(-3, 3, (batch, m, 2))
    if layout == "negative":
        x, c = x - 1e4, c - 1e4
    elif layout == "huge":
        x, c = x + 1e12, c + 1e12
    h = np.full((batch, 2), float(rng.choice([0.05, 0.3, 1.0])))
    return x, c, h


@settings(max_examples=examples(30), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1),
       layout=st.sampled_from(["uniform", "grid", "negative", "huge"]),
       trust=st.booleans(), snap=st.booleans(), level=st.sampled_from(["default", "random"]))
def test_filtered_pairs_give_the_dense_region(seed: int, layout: str, trust: bool, snap: bool,
                                              level: str) -> None:
    x, c, h = some_boxes_instance(seed, layout)
    m = c.shape[1]
    t = -(-(m + 1) // 3) if level == "default" else int(np.random.default_rng(seed).integers(1, m))
    new = rings_of_boxes(x, c, h, t, trust, snap=snap)
    old = dense_rings(x, c, h, t, trust, snap)
    for b, (p, q) in enumerate(zip(new, old, strict=True)):
        what = f"agent {b}, m={m}, t={t}, trust={trust}, snap={snap}, layout={layout}"
        assert (p.shape[0] == 0) == (q.shape[0] == 0), what
        if p.shape[0]:
            gap = ConvexPolytope.polygon(p, 1e-6).hausdorff_distance(ConvexPolytope.polygon(q, 1e-6))
            assert gap <= 1e-8 * (1.0 + float(np.abs(x[b]).max())) + 1e-7, f"{what}: {gap:.3g}"


def test_filtered_pairs_keep_the_bits_alone_and_in_a_batch() -> None:
    """A distributed agent computes alone what the simulator computes in its batch."""
    x, c, h = some_boxes_instance(11, "uniform")
    x, c = np.vstack([x, x]), np.vstack([c, c[::-1]])
    h = np.vstack([h, h])
    t = -(-(c.shape[1] + 1) // 3)
    for trust in (False, True):
        together = rings_of_boxes(x, c, h, t, trust, snap=True)
        assert any(ring.shape[0] > 1 for ring in together)
        for b in range(x.shape[0]):
            alone = rings_of_boxes(x[b:b + 1], c[b:b + 1], h[b:b + 1], t, trust, snap=True)[0]
            assert np.array_equal(alone, together[b])


def test_filtered_pairs_drop_most_pairs() -> None:
    """The point of the route: far fewer than the 2 M (M - 1) / 2 pair normals remain."""
    rng = np.random.default_rng(2)
    m = 20
    x = rng.uniform(0, 3, (50, 2))
    c = x[:, None, :] + rng.uniform(-1, 1, (50, m, 2))
    ux, _, _ = boxes._level_pair_normals(x, c, np.full((50, 2), 0.3), 7, False,
                                         np.full(50, 1e-9))
    assert ux.shape[1] < 0.25 * m * (m - 1)


@pytest.mark.parametrize("width", [0, 1, 20, 255, 256, 300])
def test_the_pair_filters_counts_are_count_nonzeros(width: int) -> None:
    """``boxes._count_true`` counts in bytes what ``np.count_nonzero(axis=-1)`` counts, on
    all-true and all-false rows, widths at the byte's limit, and strided masks."""
    rng = np.random.default_rng(width)
    mask = rng.random((7, 5, width)) < rng.random((7, 5, 1))
    mask[0], mask[1] = True, False
    for m in (mask, mask[:, ::2], np.swapaxes(mask, 0, 1)):
        got = boxes._count_true(m)
        assert got.dtype == np.intp
        np.testing.assert_array_equal(got, np.count_nonzero(m, axis=-1))


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1),
       layout=st.sampled_from(["uniform", "grid", "far", "outlier", "stacked", "huge"]),
       trust=st.booleans(), repeats=st.sampled_from([0.0, 0.05, 0.3, 0.9]))
def test_the_level_with_axis_repeats_is_the_level_bit_for_bit(seed: int, layout: str,
                                                              trust: bool, repeats: float) -> None:
    """``boxes._level_with_axis_repeats`` copies column 0's value onto the padding's repeated
    axis ``(1, 0)`` and computes the rest on gathered rows: every value is
    :func:`level_of_boxes`' to the bit, on the attacker's layouts (far boxes, centres near
    1e300, stacked duplicates, grids of ties, 1e12 offsets), with ``(1, -0)`` and ``(-1, 0)``
    among the directions and every level from 1 to ``M + 1``."""
    x, c, h = early_empty_instance(seed, layout)
    rng = np.random.default_rng(seed)
    batch, m = c.shape[0], c.shape[1]
    angle = rng.uniform(0, 2 * np.pi, (batch, 40))
    ux, uy = np.cos(angle), np.sin(angle)
    pad = rng.random(ux.shape) < repeats
    ux[pad], uy[pad] = 1.0, 0.0
    ux[:, 5], uy[:, 5] = 1.0, -0.0
    ux[:, 6], uy[:, 6] = -1.0, 0.0
    ux[:, 7:9], uy[:, 7:9] = ux[:, 9:11], uy[:, 9:11]  # duplicate directions
    ux = np.concatenate([np.broadcast_to(boxes._AXES[:, 0], (batch, 4)), ux], axis=1)
    uy = np.concatenate([np.broadcast_to(boxes._AXES[:, 1], (batch, 4)), uy], axis=1)
    for t in sorted({1, 2, -(-(m + 1) // 3), m, m + 1}):
        with np.errstate(over="ignore", invalid="ignore"):
            got = boxes._level_with_axis_repeats(ux, uy, x, c, h, t, trust)
            want = boxes.level_of_boxes(ux, uy, x, c, h, t, trust)
        assert got.shape == want.shape and got.tobytes() == want.tobytes(), f"t={t}"


def full_route_rings(x: np.ndarray, c: np.ndarray, h: np.ndarray, t: int, trust: bool,
                     snap: bool) -> list[np.ndarray]:
    """The same batch with no agent certified empty first (every one through the full route)."""
    with mock.patch.object(boxes, "EARLY_EMPTY", False):
        return rings_of_boxes(x, c, h, t, trust, snap=snap)


def assert_same_bits(new: list[np.ndarray], old: list[np.ndarray], what: str) -> None:
    assert len(new) == len(old), what
    for b, (p, q) in enumerate(zip(new, old, strict=True)):
        assert p.shape == q.shape and np.array_equal(p, q), f"{what}, agent {b}"


def early_empty_instance(seed: int, layout: str) -> tuple[np.ndarray, ...]:
    """:func:`some_boxes_instance` and the layouts an attacker adds: far outliers (within the
    frame's reach and near 1e300, beyond it), all centres on one point, the point on them."""
    x, c, h = some_boxes_instance(seed, "grid" if layout in ("grid", "stacked") else "uniform")
    rng = np.random.default_rng(seed + 1)
    if layout == "far":  # a few boxes 1e4 to 1e6 spreads away: still this route
        far = rng.choice(c.shape[1], size=3, replace=False)
        c[:, far] = x[:, None, :] + rng.choice([-1.0, 1.0], (x.shape[0], 3, 2)) * 10.0 ** rng.uniform(
            4, 6, (x.shape[0], 3, 1))
    elif layout == "outlier":  # near the largest floats: those agents take the general route
        c[::2, 0] = 1e300
        c[1::3, 1] = -1e300
    elif layout == "stacked":  # duplicates: every centre on one of two points, some on x
        c[:] = np.where(rng.random(c.shape[:2])[:, :, None] < 0.5, x[:, None, :],
                        x[:, None, :] + 1.0)
    elif layout == "huge":
        x, c = x + 1e12, c + 1e12
    return x, c, h


@settings(max_examples=examples(30), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1),
       layout=st.sampled_from(["uniform", "grid", "far", "outlier", "stacked", "huge"]),
       trust=st.booleans(), snap=st.booleans(), level=st.sampled_from(["default", "random"]),
       grow=st.sampled_from([1.0, 3.0, 10.0]))
def test_agents_certified_empty_first_get_the_full_routes_bits(
        seed: int, layout: str, trust: bool, snap: bool, level: str, grow: float) -> None:
    """``boxes._rings_of_some_boxes`` drops the agents that the axes and a fan certify empty
    before its pair filter: every agent's ring is the full route's, bit for bit (larger boxes,
    ``grow``, empty more regions)."""
    x, c, h = early_empty_instance(seed, layout)
    h = h * grow
    m = c.shape[1]
    t = -(-(m + 1) // 3) if level == "default" else int(np.random.default_rng(seed).integers(1, m))
    new = rings_of_boxes(x, c, h, t, trust, snap=snap)
    old = full_route_rings(x, c, h, t, trust, snap)
    assert_same_bits(new, old, f"m={m}, t={t}, trust={trust}, snap={snap}, layout={layout}")


@pytest.mark.parametrize("trust", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_early_empty_at_the_edge_of_emptiness_is_the_full_route(trust: bool, seed: int) -> None:
    """Regions on the edge of being empty: each agent's box size is bisected to where the full
    route's region vanishes, then both routes are compared bit for bit just below, at and just
    above it (relative steps down to 1e-12); the certificate must not fire on a region the
    full route keeps, and fires on the clearly empty ones. With self-trust no region is ever
    empty (the own state is in it), and none is certified."""
    x, c, _ = some_boxes_instance(seed, "grid" if seed % 3 == 0 else "uniform")
    m = c.shape[1]
    t = -(-(m + 1) // 3) + (seed % 2)
    lo, hi = np.full(x.shape[0], 1e-6), np.full(x.shape[0], 20.0)
    for _ in range(45):  # per agent: the largest box size with a region left
        mid = 0.5 * (lo + hi)
        rings = full_route_rings(x, c, np.column_stack([mid, mid]), t, trust, False)
        kept = np.array([r.shape[0] > 0 for r in rings])
        lo, hi = np.where(kept, mid, lo), np.where(kept, hi, mid)
    certified = 0
    for step in (-1e-3, -1e-6, -1e-9, -1e-12, 0.0, 1e-12, 1e-9, 1e-6, 1e-3, 0.5, 3.0):
        size = hi * (1.0 + step)
        size = np.column_stack([size, size])
        for snap in (False, True):
            new = rings_of_boxes(x, c, size, t, trust, snap=snap)
            old = full_route_rings(x, c, size, t, trust, snap)
            assert_same_bits(new, old, f"seed {seed}, step {step}, snap {snap}")
        frames = boxes.frames_of_boxes(x, c, size, t)
        s = frames.scale[:, None]
        local = boxes._certified_empty(np.zeros_like(x), (c - x[:, None, :]) / s[:, :, None],
                                       size / s, t, trust, np.full(x.shape[0], 1e-9))
        certified += int(local.sum())
    if trust:  # the own state is in every region (g(u) >= u.x): never certified
        assert certified == 0
    else:  # the clearly empty sizes (step 3, four times the edge) were
        assert certified > 0


@pytest.mark.parametrize("trust", [False, True])
def test_a_cluster_beside_fewer_far_regions_than_the_level_is_one_point_of_the_frame(
        trust: bool) -> None:
    """Found by the slow fuzzer (seed 195): six points at 1e100 beside 22 near ones, level 4:
    at least three far points are honest, so the frame's scale is ~1e100 and both routes return
    the cluster as one point near the origin, the two 1.9e84 apart: equal within the frame's
    resolution, which the comparison now uses."""
    check(195, 28, "point", "far", "random", trust)
