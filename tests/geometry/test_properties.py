"""Property tests of the geometric guarantees (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from cpih_net.geometry import (
    Ball,
    Box,
    Point,
    Polytope,
    Region,
    cpih_region,
    invariant_hull,
    region_depth,
)
from tests.geometry.conftest import examples, random_regions

seeds = st.integers(0, 2**32 - 1)
KINDS = [("point", "box"), ("cube",), ("box",), ("point", "box", "poly")]


def inside_all(inner: np.ndarray, region_A: np.ndarray, region_b: np.ndarray, tol: float) -> bool:
    return bool(np.all(inner @ region_A.T <= region_b + tol))


def grown(r: Region, rng: np.random.Generator) -> Region:
    """A region that contains ``r``."""
    if isinstance(r, Point):
        return Box(r.center, rng.uniform(0, 1, r.dim))
    if isinstance(r, Box):
        return Box(r.center, r.half_widths + rng.uniform(0, 1, r.dim))
    v = np.asarray(r.vertices)
    return Polytope(np.vstack([v, v.mean(axis=0) + 1.5 * (v - v.mean(axis=0))]))


@settings(max_examples=examples(50), deadline=None)
@given(seed=seeds, n=st.integers(3, 12), d=st.sampled_from([2, 2, 3]), kinds=st.sampled_from(KINDS))
def test_growing_a_region_never_grows_the_safe_region(seed: int, n: int, d: int,
                                                      kinds: tuple[str, ...]) -> None:
    rng = np.random.default_rng(seed)
    if d == 3:
        n = min(n, 7)
    regions = random_regions(rng, n, d, kinds)
    before = cpih_region(regions)
    which = int(rng.integers(0, n))
    regions[which] = grown(regions[which], rng)
    after = cpih_region(regions)
    if after.is_empty:
        return
    assert not before.is_empty
    assert np.all(before.contains(after.vertices, tol=1e-7 * 20))


@settings(max_examples=examples(40), deadline=None)
@given(seed=seeds, n=st.integers(3, 12), kinds=st.sampled_from(KINDS),
       shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50)))
def test_translation_moves_the_region_with_the_regions(seed: int, n: int, kinds: tuple[str, ...],
                                                      shift: tuple[float, float]) -> None:
    rng = np.random.default_rng(seed)
    regions = random_regions(rng, n, 2, kinds)
    s = np.array(shift)
    moved = [translated(r, s) for r in regions]
    a, b = cpih_region(regions), cpih_region(moved)
    assert a.dim == b.dim
    if not a.is_empty:
        assert a.hausdorff_distance(translated_polytope(b, -s)) <= 1e-6


def translated(r: Region, s: np.ndarray) -> Region:
    if isinstance(r, Point):
        return Point(r.center + s)
    if isinstance(r, Box):
        return Box(r.center + s, r.half_widths)
    if isinstance(r, Ball):
        return Ball(r.center + s, r.radius)
    return Polytope(np.asarray(r.vertices) + s)


def translated_polytope(p, s):  # type: ignore[no-untyped-def]
    from cpih_net.geometry import ConvexPolytope

    return ConvexPolytope.from_vertices(p.vertices + s)


@settings(max_examples=examples(40), deadline=None)
@given(seed=seeds, n=st.integers(3, 12), angle=st.floats(0, 2 * math.pi),
       radius=st.floats(0.0, 1.5), self_trust=st.booleans())
def test_rotating_equal_balls_rotates_the_region(seed: int, n: int, angle: float, radius: float,
                                                 self_trust: bool) -> None:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 10, (n, 2))
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    own = 0 if self_trust else None
    a = cpih_region([Ball(c, radius) for c in centres], self_index=own)
    b = cpih_region([Ball(c, radius) for c in centres @ rot.T], self_index=own)
    assert a.is_empty == b.is_empty
    if not a.is_empty:
        from cpih_net.geometry import ConvexPolytope

        assert ConvexPolytope.from_vertices(a.vertices @ rot.T).hausdorff_distance(b) <= 1e-6


@settings(max_examples=examples(40), deadline=None)
@given(seed=seeds, n=st.integers(3, 12), kinds=st.sampled_from(KINDS), d=st.sampled_from([2, 3]))
def test_permuting_the_regions_changes_nothing(seed: int, n: int, kinds: tuple[str, ...],
                                               d: int) -> None:
    rng = np.random.default_rng(seed)
    regions = random_regions(rng, min(n, 8) if d == 3 else n, d, kinds)
    order = rng.permutation(len(regions))
    a = cpih_region(regions, self_index=0)
    b = cpih_region([regions[i] for i in order], self_index=int(np.argmin(order)))
    assert a.is_empty == b.is_empty
    if not a.is_empty:
        assert a.hausdorff_distance(b) <= 1e-7 * 20


def sample_in(r: Region, rng: np.random.Generator) -> np.ndarray:
    """A random point of the region (its vertices included with some probability)."""
    v = r.vertices
    if isinstance(r, Ball):
        u = rng.standard_normal(r.dim)
        return r.center + r.radius * rng.uniform() ** (1 / r.dim) * u / np.linalg.norm(u)
    assert v is not None
    if rng.uniform() < 0.5:
        return v[int(rng.integers(0, len(v)))]
    w = rng.dirichlet(np.ones(len(v)))
    return w @ v


def in_hull(points: np.ndarray, config: np.ndarray, tol: float) -> bool:
    try:
        eq = ConvexHull(config).equations
    except Exception:  # flat configuration: fall back to the LP test
        from scipy.optimize import linprog

        for p in points:
            res = linprog(np.zeros(len(config)), A_eq=np.vstack([config.T, np.ones(len(config))]),
                          b_eq=np.r_[p, 1], bounds=(0, None), method="highs")
            if res.status != 0:
                return False
        return True
    return bool(np.all(points @ eq[:, :-1].T + eq[:, -1] <= tol))


@settings(max_examples=examples(40), deadline=None)
@given(seed=seeds, n=st.integers(3, 15), d=st.sampled_from([2, 3]), kinds=st.sampled_from(KINDS))
def test_invariant_hull_is_inside_every_configurations_hull(seed: int, n: int, d: int,
                                                            kinds: tuple[str, ...]) -> None:
    rng = np.random.default_rng(seed)
    regions = random_regions(rng, min(n, 8) if d == 3 else n, d, kinds)
    hull = invariant_hull(regions)
    if hull.is_empty:
        return
    for _ in range(20):
        config = np.array([sample_in(r, rng) for r in regions])
        assert in_hull(hull.vertices, config, 1e-7)


@settings(max_examples=examples(40), deadline=None)
@given(seed=seeds, normal=st.integers(3, 14), d=st.sampled_from([1, 2, 2, 3]),
       at_edge=st.booleans(), strategy=st.sampled_from(["far", "huge", "mimic", "collude"]),
       self_trust=st.booleans())
def test_safety_against_adversarial_regions(seed: int, normal: int, d: int, at_edge: bool,
                                            strategy: str, self_trust: bool) -> None:
    """With F <= ceil(N/(d+1)) - 1 adversaries anywhere, the safe region stays inside the
    hull of the normal agents' true states, for every configuration of those states."""
    rng = np.random.default_rng(seed)
    if d == 3:
        normal = min(normal, 8)
    good = random_regions(rng, normal, d, ("point", "box"))
    # The largest F with N - F >= k, i.e. F <= ceil(N/(d+1)) - 1, for N = normal + F.
    f = 0
    while -(-(normal + f + 1) // (d + 1)) - 1 >= f + 1:
        f += 1
    if not at_edge:
        f = int(rng.integers(0, f + 1))
    centre = np.mean([r.center for r in good], axis=0)
    bad: list[Region] = []
    for _ in range(f):
        if strategy == "far":
            bad.append(Point(centre + rng.standard_normal(d) * 100))
        elif strategy == "huge":
            bad.append(Box(centre + rng.standard_normal(d) * 5, 50.0))
        elif strategy == "mimic":
            bad.append(Box(good[0].center + rng.uniform(-0.1, 0.1, d), 0.01))
        else:
            bad.append(Point(centre + 20.0 * np.ones(d)))
    regions = good + bad
    order = rng.permutation(len(regions))
    shuffled = [regions[i] for i in order]
    own = int(np.argmin(order)) if self_trust else None  # the agent itself is good[0]
    if self_trust:
        shuffled[own] = Point(good[0].center)
        good[0] = Point(good[0].center)
    region = cpih_region(shuffled, self_index=own)
    if region.is_empty:
        return
    truth = invariant_hull(good)  # exactly the points inside every normal configuration
    assert not truth.is_empty
    assert np.all(truth.contains(region.vertices, tol=1e-6))
    for _ in range(10):
        config = np.array([sample_in(r, rng) for r in good])
        if d == 1:
            assert config.min() - 1e-7 <= region.vertices.min()
            assert region.vertices.max() <= config.max() + 1e-7
        else:
            assert in_hull(region.vertices, config, 1e-6)


def test_one_adversary_beyond_the_bound_can_break_safety() -> None:
    # N = 6 in 2D tolerates F = ceil(6/3) - 1 = 1; three colluding points outside the normal
    # hull (F = 3 > 1) pull the safe region out of it.
    good = [Point(p) for p in ([0, 0], [1, 0], [0, 1])]
    bad = [Point(p) for p in ([5, 5], [5.1, 5], [5, 5.1])]
    region = cpih_region(good + bad)
    truth = invariant_hull(good)
    assert not region.is_empty
    assert not np.all(truth.contains(region.vertices, tol=1e-6))


@settings(max_examples=examples(30), deadline=None)
@given(seed=seeds, n=st.integers(2, 9), d=st.sampled_from([1, 2, 3]),
       kinds=st.sampled_from([("point",), ("point", "box"), ("cube",), ("point", "poly")]))
def test_depth_agrees_with_membership(seed: int, n: int, d: int, kinds: tuple[str, ...]) -> None:
    """``region_depth(p) >= t`` exactly when ``p`` is in the level-t region."""
    rng = np.random.default_rng(seed)
    if d == 3:
        n = min(n, 6)
    regions = random_regions(rng, n, d, kinds)
    probes = [rng.uniform(0, 10, d) for _ in range(6)]
    for level in range(1, n + 1):
        region = cpih_region(regions, level=level)
        for p in probes:
            depth = region_depth(p, regions)
            if region.is_empty or not region.contains(p, tol=1e-6):
                assert depth < level or region.contains(p, tol=1e-3)
            elif region.contains(p, tol=-1e-6):  # comfortably inside
                assert depth >= level


def test_depth_regions_are_nested() -> None:
    rng = np.random.default_rng(7)
    regions = random_regions(rng, 12, 2, ("point", "box"))
    previous = None
    for level in range(1, 13):
        region = cpih_region(regions, level=level)
        if previous is not None and not region.is_empty:
            assert np.all(previous.contains(region.vertices))
        previous = region


def test_self_trust_region_contains_the_plain_one() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        regions = random_regions(rng, 9, 2, ("point", "box"))
        regions[0] = Point(regions[0].center)
        plain, own = cpih_region(regions), cpih_region(regions, self_index=0)
        if not plain.is_empty:
            assert np.all(own.contains(plain.vertices))


def test_unequal_balls_give_a_region_inside_the_true_one() -> None:
    # Sandwich: the circumscribed approximation (ours) lies inside the region computed with
    # inscribed polygons, which contains the true one.
    rng = np.random.default_rng(11)
    compared = 0
    for _ in range(10):
        centres = rng.uniform(0, 10, (7, 2))
        radii = rng.uniform(0.05, 0.5, 7)
        ours = cpih_region([Ball(c, r) for c, r in zip(centres, radii, strict=True)], level=2)
        angles = np.linspace(0, 2 * math.pi, 256, endpoint=False)
        ring = np.column_stack([np.cos(angles), np.sin(angles)])
        outer = cpih_region([Polytope(c + r * ring) for c, r in zip(centres, radii, strict=True)],
                            level=2)
        if ours.is_empty:
            continue
        compared += 1
        assert np.all(outer.contains(ours.vertices, tol=1e-7))
        loose = cpih_region([Ball(c, r) for c, r in zip(centres, radii, strict=True)],
                            level=2, ball_tolerance=1e-1)
        if not loose.is_empty:  # a looser approximation is smaller still
            assert np.all(ours.contains(loose.vertices, tol=1e-7))
            assert loose.volume <= ours.volume + 1e-9
        # The approximation error is small: ours is within 2e-2 * max radius of the outer.
        assert outer.hausdorff_distance(ours) <= 2e-3 * radii.max() * 10
    assert compared > 0, "every instance was empty: the test compared nothing"


def test_equal_balls_are_exact_erosions_of_the_centres_tukey_region() -> None:
    rng = np.random.default_rng(5)
    centres = rng.uniform(0, 10, (9, 2))
    r = 0.4
    ours = cpih_region([Ball(c, r) for c in centres])
    tukey = cpih_region([Point(c) for c in centres])
    # Every point of ours is at distance >= r inside the Tukey region, and vice versa for the
    # boundary: the distance from our boundary to the Tukey boundary is exactly r.
    for v in ours.vertices:
        slack = np.min(tukey.b - tukey.A @ v)
        assert abs(slack - r) <= 1e-7


def test_tukey_depth_matches_the_definition() -> None:
    pts = np.array([[0, 0], [4, 0], [4, 4], [0, 4], [2, 1], [1, 3]], dtype=float)
    x = np.array([2.0, 2.0])
    # Tukey depth from the definition: minimum over halfplanes through x, sampled densely and
    # at every critical direction.
    dirs = [np.array([-(p - x)[1], (p - x)[0]]) for p in pts] + [np.array([1.0, 0.0])]
    counts = []
    for u in dirs:
        for eps in (-1e-7, 1e-7):
            c, s = math.cos(eps), math.sin(eps)
            w = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
            counts.append(int(np.sum((pts - x) @ w >= 0)))
            counts.append(int(np.sum((pts - x) @ -w >= 0)))
    assert region_depth(x, [Point(p) for p in pts]) == min(counts)


def test_3d_balls_fall_back_to_bounding_boxes_on_the_safe_side() -> None:
    """Many ball vertices in 3D: the boxes around the balls give a region inside the true one."""
    rng = np.random.default_rng(8)
    phi = (1 + 5**0.5) / 2
    ico = np.array([[0, s1, s2 * phi] for s1 in (-1, 1) for s2 in (-1, 1)], dtype=float)
    ico = np.vstack([ico, np.roll(ico, 1, axis=1), np.roll(ico, 2, axis=1)])
    ico /= np.linalg.norm(ico[0])  # vertices on the unit sphere: an inscribed polytope
    checked = 0
    for _ in range(3):
        centres, radii = rng.uniform(0, 10, (8, 3)), rng.uniform(0.1, 0.6, 8)
        balls: list[Region] = [Point(centres[0])]
        balls += [Ball(c, r) for c, r in zip(centres[1:], radii[1:], strict=True)]
        inner: list[Region] = [Point(centres[0])]
        inner += [Polytope(c + r * ico) for c, r in zip(centres[1:], radii[1:], strict=True)]
        ours = cpih_region(balls, self_index=0)
        outer = cpih_region(inner, self_index=0)  # contains the true region
        if not ours.is_empty:
            checked += 1
            assert np.all(outer.contains(ours.vertices, tol=1e-7))
    assert checked > 0, "every instance was empty: the test compared nothing"
