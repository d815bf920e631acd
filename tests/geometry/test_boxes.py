"""The exact fast route for one point among boxes of one size (``cpih_net.geometry.boxes``).

It is checked three ways: against the brute force written from the definitions (small N,
every level, with and without self-trust, ties), against the general route on the same
boxes given as polytopes (which the fast route never takes: large N, where the angular sweep
and the cheap first cut run), and for batch invariance (an agent's ring has the same bits
alone and in any batch, which the simulator-runtime equivalence relies on).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.errors import DimensionMismatchError, InvalidInputError, InvalidRegionError
from cpih_net.geometry import (
    Box,
    ConvexPolytope,
    Point,
    Polytope,
    Region,
    cpih_region,
    cpih_region_of_boxes,
    cpih_regions_of_boxes,
)
from cpih_net.geometry.boxes import chebyshev_centres, frames_of_boxes, rings_of_boxes
from tests.geometry.conftest import examples
from tests.geometry.test_oracle import assert_matches_oracle


def as_polytopes(own: np.ndarray, centres: np.ndarray, half: np.ndarray) -> list[Region]:
    """The same regions in a form the fast route does not take: the general route's input."""
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
    return [Point(own)] + [Polytope(c + corners) for c in centres]


def instance(rng: np.random.Generator, m: int, grid: bool) -> tuple[np.ndarray, ...]:
    centres = rng.uniform(0, 10, (m, 2))
    if grid:  # ties: collinear triples, coincident centres, the point on a centre
        centres = np.round(centres / 2.0) * 2.0
    own = centres[0].copy() if grid and rng.random() < 0.3 else rng.uniform(0, 10, 2)
    half = rng.uniform(0.05, 1.5, 2) if rng.random() < 0.5 else np.full(2, rng.uniform(0.05, 1.5))
    shift = rng.uniform(-20.0, 10.0, 2)  # negative coordinates too: nothing may rely on signs
    return own + shift, centres + shift, half


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 7), grid=st.booleans(),
       trust=st.booleans(), data=st.data())
def test_matches_brute_force(seed: int, m: int, grid: bool, trust: bool, data: st.DataObject
                             ) -> None:
    rng = np.random.default_rng(seed)
    own, centres, half = instance(rng, m, grid)
    level = data.draw(st.integers(1, m + 1), label="level")
    regions: list[Region] = [Point(own)] + [Box(c, half) for c in centres]
    # cpih_region hands exactly this shape of input to the fast route
    assert_matches_oracle(regions, level, 0 if trust else None)


@pytest.mark.parametrize("m", [30, 60, 99])
@pytest.mark.parametrize("trust", [False, True])
def test_matches_the_general_route_for_many_neighbours(m: int, trust: bool) -> None:
    rng = np.random.default_rng(m + 1000 * trust)
    empty = full = 0
    for trial in range(12):
        own, centres, half = instance(rng, m, grid=trial % 3 == 0)
        if trial % 4 == 1:  # a colluding group far away: the regions are mostly empty
            centres[: m // 3] = centres[0] + 40.0 + rng.uniform(-0.1, 0.1, (m // 3, 2))
        level = None if trial % 2 else int(rng.integers(1, m // 2))
        fast = cpih_region_of_boxes(own, centres, half, level=level, self_trust=trust)
        general = cpih_region(as_polytopes(own, centres, half), level=level,
                              self_index=0 if trust else None)
        assert fast.is_empty == general.is_empty
        if fast.is_empty:
            empty += 1
            continue
        full += 1
        assert fast.dim == general.dim
        assert fast.hausdorff_distance(general) <= 1e-9 * 50
    # both outcomes were compared (with self-trust the own state is always safe: never empty)
    assert full and (empty or trust)


def test_coincident_centres_far_below_the_origin() -> None:
    """Colluding neighbours on one point, every coordinate negative: opposite candidate pairs
    of coincident centres must not certify emptiness."""
    rng = np.random.default_rng(3)
    full = 0
    for _ in range(40):
        m = int(rng.integers(3, 20))
        centres = rng.uniform(-60.0, -50.0, (m, 2))
        centres[: m // 3] = centres[0]
        own = rng.uniform(-60.0, -50.0, 2)
        for trust in (False, True):
            fast = cpih_region_of_boxes(own, centres, 0.5, self_trust=trust)
            general = cpih_region(as_polytopes(own, centres, np.full(2, 0.5)),
                                  self_index=0 if trust else None)
            assert fast.is_empty == general.is_empty
            if not fast.is_empty:
                full += 1
                assert fast.hausdorff_distance(general) <= 1e-9 * 100
    assert full > 20


def test_small_batches_match_the_general_route() -> None:
    rng = np.random.default_rng(7)
    full = 0
    for trial in range(40):
        m = int(rng.integers(1, 24))
        own, centres, half = instance(rng, m, grid=trial % 2 == 0)
        fast = cpih_region_of_boxes(own, centres, half, self_trust=trial % 3 == 0)
        general = cpih_region(as_polytopes(own, centres, half),
                              self_index=0 if trial % 3 == 0 else None)
        assert fast.is_empty == general.is_empty
        if not fast.is_empty:
            full += 1
            assert fast.hausdorff_distance(general) <= 1e-9 * 30
    assert full > 10  # regions were compared, not only emptiness


@pytest.mark.parametrize("m", [5, 40])
def test_an_agent_gets_the_same_bits_alone_and_in_a_batch(m: int) -> None:
    rng = np.random.default_rng(m)
    batch = 7
    x = rng.uniform(0, 10, (batch, 2))
    c = rng.uniform(0, 10, (batch, m, 2))
    h = rng.uniform(0.05, 1.0, (batch, 2))
    t = -(-(m + 1) // 3)
    for trust in (False, True):
        together = rings_of_boxes(x, c, h, t, trust)
        assert any(ring.shape[0] for ring in together)
        for b in range(batch):
            alone = rings_of_boxes(x[b:b + 1], c[b:b + 1], h[b:b + 1], t, trust)[0]
            assert alone.shape == together[b].shape
            assert np.array_equal(alone, together[b])


def test_the_batch_function_returns_one_region_per_agent() -> None:
    own = np.array([[0.0, 0.0], [2.0, 2.0]])
    centres = np.array([[[4, 0], [0, 4], [4, 4]], [[0, 0], [4, 0], [0, 4]]], dtype=float)
    regions = cpih_regions_of_boxes(own, centres, [0.5, 0.25], self_trust=True)
    for b, region in enumerate(regions):
        single = cpih_region([Point(own[b])] + [Box(c, [0.5, 0.25]) for c in centres[b]],
                             self_index=0)
        assert region.hausdorff_distance(single) == 0.0


def test_no_neighbours_leaves_the_point_itself() -> None:
    region = cpih_region_of_boxes([1.0, 2.0], np.zeros((0, 2)), 0.5)
    assert region.dim == 0
    assert np.allclose(region.vertices, [[1.0, 2.0]])


@pytest.mark.parametrize("own, centres, half, error", [
    ([0.0, 0.0, 0.0], [[1.0, 1.0]], 0.5, DimensionMismatchError),
    ([0.0, 0.0], [[1.0, 1.0, 1.0]], 0.5, DimensionMismatchError),
    ([0.0, 0.0], [[1.0, 1.0]], 0.0, InvalidInputError),
    ([0.0, 0.0], [[1.0, 1.0]], [0.5, -1.0], InvalidInputError),
    ([0.0, 0.0], [[1.0, 1.0]], [0.5, 0.5, 0.5], DimensionMismatchError),
    ([0.0, np.nan], [[1.0, 1.0]], 0.5, InvalidRegionError),
    ([0.0, 0.0], [[1.0, np.inf]], 0.5, InvalidRegionError),
])
def test_bad_input_is_a_clear_error(own: object, centres: object, half: object,
                                    error: type[Exception]) -> None:
    with pytest.raises(error):
        cpih_region_of_boxes(own, centres, half)  # type: ignore[arg-type]


def test_bad_batches_are_a_clear_error() -> None:
    with pytest.raises(DimensionMismatchError):
        cpih_regions_of_boxes(np.zeros((2, 2)), np.zeros((3, 4, 2)), 0.5)
    with pytest.raises(InvalidInputError):
        cpih_regions_of_boxes(np.zeros((1, 2)), np.full((1, 4, 2), np.nan), 0.5)
    with pytest.raises(InvalidInputError):
        cpih_regions_of_boxes(np.zeros((1, 2)), np.zeros((1, 4, 2)), 0.5, level=6)


def test_chebyshev_centres_match_the_polytope_and_the_batch() -> None:
    rng = np.random.default_rng(11)
    compared = 0
    for trial in range(30):
        batch, m = 6, int(rng.integers(3, 12))
        x = rng.uniform(0, 40, (batch, 2))
        c = rng.uniform(0, 40, (batch, m, 2))
        h = np.full((batch, 2), rng.uniform(0.1, 2.0))
        t = -(-(m + 1) // 3)
        frames = frames_of_boxes(x, c, h, t)
        tol = frames.tol
        rings = rings_of_boxes(x, c, h, t, trial % 2 == 0, frames)
        centres = chebyshev_centres(rings, tol)
        for b, (ring, centre) in enumerate(zip(rings, centres, strict=True)):
            alone = chebyshev_centres([ring], tol[b:b + 1])[0]
            if ring.shape[0] == 0:
                assert centre is None and alone is None
                continue
            assert centre is not None and alone is not None
            assert np.array_equal(centre, alone)  # the same bits in any batch
            polygon = ConvexPolytope.polygon(ring, float(tol[b]))
            reference = polygon.chebyshev_center()
            assert polygon.contains(centre, tol=1e-9)
            if polygon.dim == 2:  # the same (largest) inscribed radius
                radius = float(np.min(polygon.b - polygon.A @ centre))
                assert radius == pytest.approx(float(np.min(polygon.b - polygon.A @ reference)),
                                               abs=1e-9)
                compared += 1
    assert compared > 20


def test_chebyshev_centres_of_thin_rings() -> None:
    segment = np.array([[0.0, 0.0], [2.0, 2.0]])
    point = np.array([[1.0, 3.0]])
    sliver = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1e-12], [0.0, 1e-12]])
    got = chebyshev_centres([segment, point, sliver], np.full(3, 1e-9))
    assert np.allclose(got[0], [1.0, 1.0])
    assert np.allclose(got[1], [1.0, 3.0])
    assert got[2] is not None and abs(got[2][1]) < 1e-9 and 0.0 <= got[2][0] <= 2.0


def test_snapping_to_the_own_state_stays_inside_the_exact_region(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The update rule's ``snap``: where it answers "the own state", that state is in the exact
    region and the exact region lies within ``SNAP`` tolerances of it."""
    from pathlib import Path

    import cpih_net.sim.rules as rules
    from cpih_net.geometry import boxes
    from cpih_net.sim.engine import simulate
    from cpih_net.sim.scenario import load_scenario, with_overrides

    seen: list[tuple[np.ndarray, ...]] = []
    real = boxes.rings_of_boxes

    def spy(x: np.ndarray, c: np.ndarray, h: np.ndarray, t: int, trust: bool,
            frames: boxes.BoxFrames | None = None, snap: bool = False) -> list[np.ndarray]:
        seen.append((x.copy(), c.copy(), h.copy(), np.array([t, trust])))
        return real(x, c, h, t, trust, frames, snap)

    monkeypatch.setattr(rules, "rings_of_boxes", spy)
    # the snap radius is 800 tolerances of the adversary-independent scale: rare, so the widest
    # imprecision and a longer run (8 snaps in 750 steps at the time of writing)
    paper = Path(__file__).resolve().parents[2] / "examples" / "paper" / "cpih-delta-1.5.toml"
    simulate(with_overrides(load_scenario(paper), [("rounds", 150)]))
    snapped = 0
    for x, c, h, (t, trust) in seen:
        frames = frames_of_boxes(x, c, h, int(t))
        tol = frames.tol
        fast = real(x, c, h, int(t), bool(trust), frames, snap=True)
        exact = real(x, c, h, int(t), bool(trust), frames, snap=False)
        for b in range(x.shape[0]):
            if np.array_equal(fast[b], exact[b]):
                continue
            snapped += 1
            assert np.array_equal(fast[b], x[b:b + 1])
            assert exact[b].shape[0] > 0
            region = ConvexPolytope.polygon(exact[b], float(tol[b]))
            assert region.contains(x[b], tol=8 * float(tol[b]))
            reach = np.linalg.norm(exact[b] - x[b], axis=1).max()
            assert reach <= boxes.SNAP * float(tol[b])
    assert snapped >= 3


def test_padded_rings_are_the_per_ring_stack_and_mean_bit_for_bit() -> None:
    """``chebyshev_centres`` pads and averages its rings together (``boxes._padded_rings``):
    every ring's padding and origin are its own ``vstack``/``repeat`` and ``mean(axis=0)``,
    to the bit, on rings of 1 to 200 vertices holding signed zeros, ties, duplicates, values
    near the largest floats (sums that overflow), mixed magnitudes, and rings in Fortran
    order, strided or of integers (those take their own ``mean``)."""
    from cpih_net.geometry.boxes import _padded_rings

    rng = np.random.default_rng(7)
    rings = []
    for k in range(300):
        n = int(rng.integers(1, 13)) if k % 4 else int(rng.integers(13, 201))
        ring = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-300, 300, (1, 2))
        if k % 5 == 0:
            ring[rng.random(n) < 0.5] = -0.0
        if k % 6 == 0:
            ring = np.round(ring[:1] * 4) / 4 + np.round(rng.normal(size=(n, 2)))  # ties
        if k % 7 == 0:
            ring[rng.random(n) < 0.4] = rng.choice([-1.0, 1.0]) * 1.7e308  # overflowing sums
        if k % 8 == 0:
            ring[1::2] = ring[::2][:ring[1::2].shape[0]]  # duplicates
        if k % 9 == 0:
            ring = ring + 1e16 * (rng.random((n, 2)) < 0.3)
        if k % 23 == 0:
            ring = np.asfortranarray(ring)
        elif k % 29 == 0:
            ring = np.repeat(ring, 2, axis=0)[::2]
        elif k % 31 == 0:
            ring = rng.integers(-5, 5, (n, 2))
        rings.append(ring)
    rings += [np.full((3, 2), -0.0), np.array([[-0.0, 1.0]]), np.array([[-0.0, -0.0], [0.0, -0.0]])]
    n = np.array([r.shape[0] for r in rings], dtype=np.intp)
    cap = int(n.max())
    with np.errstate(over="ignore", invalid="ignore"):
        R, origin = _padded_rings(rings, n, cap)
        want_R = np.stack([np.vstack([r, np.repeat(r[:1], cap - r.shape[0], axis=0)])
                           for r in rings])
        want_origin = np.array([r.mean(axis=0) for r in rings])
    assert R.dtype == want_R.dtype and R.tobytes() == want_R.tobytes()
    assert origin.dtype == want_origin.dtype and origin.tobytes() == want_origin.tobytes()
    assert np.isinf(want_origin).any()  # the overflowing case was hit
