"""The 3D routes of issues 13 and 15 against brute force and against the routes they replace.

* the plane sweep (:func:`cpih_net.geometry.depth.plane_kink_normals`) keeps every normal the
  level filter keeps among all triples (the old route), bit for bit, and every exact level
  plane of integer points (brute force in integer arithmetic);
* implicit equalities from the vertices and from certificates equal the row-by-row LPs;
* the region depth without its zero vectors equals the old recursion (copied below);
* whole safe regions in 3D (sweep, rounds of halfspaces) equal the old route's and their
  vertices have the exact region depth, on the adversarial inputs of issue 9: far outliers,
  ties, coplanar and collinear sets, flat regions, ``N = 1 (mod 4)``.
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cpih_net.geometry.hulls as hulls
from cpih_net.geometry import Box, Point, Region, cpih_region, region_depth
from cpih_net.geometry.depth import (
    _SWEEP_ANGLE,
    TWO_PI,
    _around_axes,
    _count_below,
    _min_closed_count,
    _near_lines,
    _orthonormal_complement,
    _side_counts,
    batch_of,
    level_values,
    plane_kink_normals,
    resolve_level,
    tuple_normals,
    tuple_normals_of_directions,
)
from cpih_net.geometry.polytope import (
    ConvexPolytope,
    _chebyshev_lp,
    _implicit_equalities,
    _max_slack_rows,
)
from tests.geometry.conftest import examples

seeds = st.integers(0, 2**32 - 1)
KINDS = ("uniform", "lattice", "coplanar", "collinear", "far", "duplicates")


def cloud(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    """``n`` points in 3D of one adversarial kind."""
    p = rng.uniform(-1.0, 1.0, size=(n, 3))
    if kind == "lattice":  # exact ties everywhere
        p = np.round(p * 2) / 2
    elif kind == "coplanar":
        p[: n // 2, 2] = 0.25
    elif kind == "collinear":
        p[: n // 3] = p[0] + np.outer(rng.uniform(-1, 1, n // 3), [1.0, 2.0, 3.0])
    elif kind == "far":
        p[-1] = rng.choice([-1.0, 1.0], size=3) * 10.0 ** rng.uniform(5, 9, size=3)
    elif kind == "duplicates":
        p[n // 2:] = p[: n - n // 2]
    return p


def old_directions(points: np.ndarray, t: int, own: int | None, tol: float = 1e-9,
                   gaps: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """The old route: every triple's normals, kept where the first point is on the level
    (within ``1e3 * tol``); with ``gaps``, also how far each kept plane is from the level,
    relative to the magnitude of its first point (at least 1)."""
    normals, first = tuple_normals(points)
    u = np.vstack([normals, -normals])
    first = np.concatenate([first, first])
    level = level_values(u, batch_of([Point(c) for c in points]), t, own)
    gap = np.abs(np.einsum("ij,ij->i", u, points[first]) - level)
    keep = gap <= 1e3 * tol
    # a gap is rounding only below about 1e-16 of the magnitudes involved
    gap /= np.maximum(1.0, np.abs(points[first]).max(axis=1))
    return (u[keep], gap[keep]) if gaps else u[keep]


def new_directions(points: np.ndarray, t: int, own: int | None, tol: float = 1e-9) -> np.ndarray:
    u, first = plane_kink_normals(points, t, own)
    if u.size == 0:
        return u
    level = level_values(u, batch_of([Point(c) for c in points]), t, own)
    return u[np.abs(np.einsum("ij,ij->i", u, points[first]) - level) <= 1e3 * tol]


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, n=st.integers(4, 28), kind=st.sampled_from(KINDS),
       shift=st.integers(-1, 1), trust=st.booleans())
def test_plane_sweep_keeps_exactly_what_the_level_filter_keeps(seed: int, n: int, kind: str,
                                                               shift: int, trust: bool) -> None:
    """The sweep keeps the old route's normals, in its order, except planes that are really
    off the level: the old filter's tolerance (1e-6) also keeps planes whose gap to the level
    is a genuine offset of a point near them (seed 1, n = 27, collinear: 8e-7), which are no
    bend and which the sweep rightly drops. A dropped plane at the level within rounding
    would be a lost bend."""
    rng = np.random.default_rng(seed)
    points = cloud(rng, n, kind)
    t = min(n, max(1, resolve_level(n, 3, None) + shift))
    own = int(rng.integers(n)) if trust else None
    old, gap = old_directions(points, t, own, gaps=True)
    new = new_directions(points, t, own)
    dropped, j = [], 0  # the sweep's rows are a subsequence of the old route's
    for k, u in enumerate(old):
        if j < new.shape[0] and np.array_equal(u, new[j]):
            j += 1
        else:
            dropped.append(k)
    assert j == new.shape[0], "the sweep made a normal the old route does not have"
    # a dropped plane is off the level by more than rounding, or its normal is kept anyway
    # (the same plane through another triple of it)
    present = {tuple(u) for u in new}
    lost = [k for k in dropped if gap[k] <= 1e-9 and tuple(old[k]) not in present]
    assert lost == [], [(old[k], gap[k]) for k in lost]


@settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, n=st.integers(4, 14), span=st.sampled_from([1, 2, 4]))
def test_plane_sweep_finds_every_exact_level_plane(seed: int, n: int, span: int) -> None:
    """Brute force in integers: small integer points, every triple, exact side counts."""
    rng = np.random.default_rng(seed)
    ints = rng.integers(-span, span + 1, size=(n, 3))
    t = resolve_level(n, 3, None)
    found, _ = plane_kink_normals(ints.astype(float), t)
    for i, j, k in combinations(range(n), 3):
        normal = np.cross(ints[j] - ints[i], ints[k] - ints[i])  # exact (integers)
        if not normal.any():
            continue
        for sign in (1, -1):
            side = (ints - ints[i]) @ (sign * normal)
            if np.sum(side > 0) <= t - 1 and np.sum(side >= 0) >= t:
                unit = sign * normal / np.linalg.norm(normal)
                assert found.size and np.min(np.abs(found - unit).max(axis=1)) < 1e-12, (
                    f"level plane through {i, j, k} (sign {sign}) missing")


@settings(max_examples=examples(10), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, kind=st.sampled_from(KINDS), shape=st.sampled_from(["box", "ball", "point"]),
       trust=st.booleans())
def test_equal_shapes_reuse_the_level_of_the_centres_bit_for_bit(seed: int, kind: str, shape: str,
                                                                 trust: bool) -> None:
    """The equal-shape sweep route takes the values of its halfspaces from the level filter's
    computation: they are the bits :func:`hulls._intersect` computes from scratch, and the
    directions are those of :func:`hulls._tuple_directions`."""
    from cpih_net.geometry.depth import axis_directions
    from cpih_net.geometry.regions import Ball

    rng = np.random.default_rng(seed)
    n = int(rng.integers(hulls.SWEEP_FROM, 34))
    centres = cloud(rng, n, kind)
    radius = float(rng.uniform(0.01, 0.3))
    regions: list[Region] = [Box(c, radius) if shape == "box" else Ball(c, radius)
                             if shape == "ball" else Point(c) for c in centres]
    batch = batch_of(regions)
    t = resolve_level(n, 3, None)
    own = n - 1 if trust else None
    directions, values = hulls._equal_shape_directions_3d(centres, batch, t, own, 1e-9)
    old = hulls._tuple_directions(centres, batch_of([Point(c) for c in centres]), t, own, 1e-9)
    assert np.array_equal(directions, old)
    if values is not None:
        rows = np.vstack([axis_directions(3), directions])
        assert np.array_equal(values, level_values(rows, batch, t, own))


def angle_rows(rng: np.random.Generator, m: int, n: int) -> np.ndarray:
    """Sorted rows of angles in ``[0, 2 pi]`` padded with ``7 pi`` as the sweep makes them, full
    of the near-ties its shortcut must hand back to the searches: angles within ``eps`` of one
    another, of ``0``, ``pi`` and ``2 pi``, of another plus ``pi``, repeated angles, ``2 pi``."""
    eps = _SWEEP_ANGLE
    base = rng.uniform(0.0, TWO_PI, size=(m, n))
    pick = rng.integers(0, 8, size=(m, n))
    partner = np.take_along_axis(base, rng.integers(0, n, size=(m, n)), axis=1)
    jitter = eps * rng.choice([0.0, 0.5, 1.0, 1.5, -0.5, -1.0, 2.0], size=(m, n))
    near = [base, partner + jitter, np.mod(partner + math.pi + jitter, TWO_PI),
            np.abs(jitter), TWO_PI - np.abs(jitter), partner, np.full((m, n), TWO_PI),
            math.pi + jitter]
    theta = np.choose(pick, near)
    if rng.random() < 0.5:  # exactly eps or exactly pi +- eps apart, in floating point
        theta[:, 1::2] = np.minimum(theta[:, ::2][:, :theta[:, 1::2].shape[1]] + eps, TWO_PI)
    theta[rng.random((m, n)) < 0.2] = 7.0 * math.pi  # padding
    return np.sort(theta, axis=1)


@settings(max_examples=examples(60), deadline=None)
@given(seed=seeds, m=st.integers(1, 6), n=st.integers(1, 40))
def test_side_counts_equal_four_binary_searches(seed: int, m: int, n: int) -> None:
    """The sweep's shortcut (one search, positions and neighbour checks) gives the counts of
    the four searches of :func:`_count_below`, bit for bit, on rows full of near-ties."""
    rng = np.random.default_rng(seed)
    values = angle_rows(rng, m, n)
    valid = (values < 7.0 * math.pi).sum(axis=1)
    offs = 8.0 * math.pi * np.arange(m)
    flat = (values + offs[:, None]).ravel()
    rq, pos = np.nonzero(values < 7.0 * math.pi)
    th = values[rq, pos]
    start, cnt, off = rq * n, valid[rq], offs[rq]
    eps = _SWEEP_ANGLE
    got = _side_counts(flat, start + pos, start, cnt, off, th, eps)
    want = (_count_below(flat, start, cnt, off, th + eps, False),
            _count_below(flat, start, cnt, off, th + (math.pi - eps), True),
            _count_below(flat, start, cnt, off, th + (math.pi + eps), False),
            _count_below(flat, start, cnt, off, th - eps, True))
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)


@settings(max_examples=examples(40), deadline=None)
@given(seed=seeds, kind=st.sampled_from(KINDS), m=st.integers(1, 30),
       exponent=st.integers(-200, 160))
def test_sweep_coordinates_and_near_points_have_the_bits_of_the_plain_formulas(
        seed: int, kind: str, m: int, exponent: int) -> None:
    """:func:`_around_axes` and :func:`_near_lines` against ``einsum``, ``norm`` and ``hypot``
    on the whole array, at magnitudes from underflow to overflow of the squares, with points
    at exactly the nearness limit."""
    rng = np.random.default_rng(seed)
    points = cloud(rng, int(rng.integers(3, 30)), kind) * 10.0 ** exponent
    a = rng.integers(0, points.shape[0], size=m)
    e1 = rng.normal(size=(m, 3))
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(e1, rng.normal(size=3))
    e2 /= np.maximum(np.linalg.norm(e2, axis=1), 1e-300)[:, None]
    rel = points[None, :, :] - points[a][:, None, :]
    with np.errstate(over="ignore"):
        x, y, dist = _around_axes(points, a, e1, e2)
        assert np.array_equal(x, np.einsum("mnk,mk->mn", rel, e1))
        assert np.array_equal(y, np.einsum("mnk,mk->mn", rel, e2))
        assert np.array_equal(dist, np.linalg.norm(rel, axis=2))
    with np.errstate(over="ignore", under="ignore"):
        limit = 1e-6 * dist
        y[:, ::3] = limit[:, ::3]  # exactly at the limit, one ulp above, one below
        y[:, 1::3] = np.nextafter(limit[:, 1::3], np.inf)
        y[:, 2::3] = np.nextafter(limit[:, 2::3], 0.0)
        x[:, rng.random(x.shape[1]) < 0.7] = 0.0
        y[:, ::5] *= 1e-300  # squares that underflow, points on the line
        y[:, ::7] = 0.0
        want = (np.hypot(x, y) <= 1e-6 * dist) | (dist <= 1e-9)
        assert np.array_equal(_near_lines(x, y, dist), want)


def thin_polytope(rng: np.random.Generator, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows and offsets of a flat polytope in the unit frame (box rows included), with
    redundant rows and rows through its affine hull from many directions."""
    d = 3
    centre = rng.uniform(-0.2, 0.2, size=d)
    if kind == "point":
        free = np.zeros((d, 0))
    elif kind == "segment":
        free = rng.normal(size=(d, 1))
    else:
        free = rng.normal(size=(d, 2))
    free, _ = np.linalg.qr(free) if free.shape[1] else (free, None)
    rows, offsets = [], []
    # the affine hull from many directions (normals in its orthogonal complement)
    comp = np.linalg.svd(np.hstack([free, np.zeros((d, d - free.shape[1]))]).T)[2][free.shape[1]:]
    for _ in range(int(rng.integers(4, 40))):
        a = rng.normal(size=comp.shape[0]) @ comp
        a /= np.linalg.norm(a)
        rows.append(a)
        offsets.append(a @ centre + rng.choice([0.0, 0.0, 1e-12, 5e-9, 1e-6]))
    # bounds inside the hull, and redundant rows
    for _ in range(int(rng.integers(3, 30))):
        a = rng.normal(size=d)
        a /= np.linalg.norm(a)
        rows.append(a)
        offsets.append(a @ centre + rng.uniform(0.01, 0.3))
    A = np.vstack([np.array(rows), np.eye(d), -np.eye(d)])
    b = np.concatenate([offsets, np.full(d, 0.5), np.full(d, 0.5)])
    return A, b


@settings(max_examples=examples(30), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, kind=st.sampled_from(["point", "segment", "polygon"]),
       tol=st.sampled_from([1e-9, 1e-10, 3e-9]))
def test_implicit_equalities_equal_the_row_by_row_lps(seed: int, kind: str, tol: float) -> None:
    A, b = thin_polytope(np.random.default_rng(seed), kind)
    found = _chebyshev_lp(A, b + tol, cap=4.0)
    assert found is not None
    every = _max_slack_rows(A, b, tol, np.ones(A.shape[0], dtype=bool))
    assert np.array_equal(_implicit_equalities(A, b, tol, found), every)  # vertices
    assert np.array_equal(_implicit_equalities(A, b, tol), every)  # certificates + LPs


@settings(max_examples=examples(12), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, kind=st.sampled_from(["point", "segment", "polygon"]),
       copies=st.integers(2, 4))
def test_implicit_equalities_of_repeated_rows_equal_the_row_by_row_lps(seed: int, kind: str,
                                                                       copies: int) -> None:
    # flat 3-D campaign regions hold each row about 3 times: decided once, on the distinct rows
    rng = np.random.default_rng(seed)
    A, b = thin_polytope(rng, kind)
    if rng.random() < 0.5:  # a row differing from another in its last bit only: not a copy
        A, b = np.vstack([A, A[:1]]), np.concatenate([b, np.nextafter(b[:1], np.inf)])
    order = rng.permutation(copies * A.shape[0])
    A2, b2 = np.vstack([A] * copies)[order], np.concatenate([b] * copies)[order]
    every = _max_slack_rows(A2, b2, 1e-9, np.ones(A2.shape[0], dtype=bool))
    found = _chebyshev_lp(A2, b2 + 1e-9, cap=4.0)
    assert found is not None
    assert np.array_equal(_implicit_equalities(A2, b2, 1e-9, found), every)
    assert np.array_equal(_implicit_equalities(A2, b2, 1e-9), every)
    distinct = _implicit_equalities(A, b, 1e-9)
    assert np.array_equal(every, np.concatenate([distinct] * copies)[order])


def one_lp_per_row(A: np.ndarray, b: np.ndarray, tol: float) -> np.ndarray:
    """The row-by-row method from its definition: one LP per row for its largest slack."""
    from cpih_net.geometry.polytope import _lp

    out = np.zeros(A.shape[0], dtype=bool)
    for i in range(A.shape[0]):
        res = _lp(A[i], A, b + tol, [(None, None)] * A.shape[1])
        out[i] = True if res.status == 4 else b[i] + tol - res.fun <= 16 * tol  # type: ignore[attr-defined]
    return out


def test_repeated_rows_get_the_answer_of_their_own_lp() -> None:
    # the halfspaces of several subsets often repeat exactly; one LP answers for all copies
    mixed = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        A, b = thin_polytope(rng, ("point", "segment", "polygon")[seed % 3])
        order = rng.permutation(2 * A.shape[0])
        A2, b2 = np.vstack([A, A])[order], np.concatenate([b, b])[order]
        every = one_lp_per_row(A2, b2, 1e-9)
        asked = np.ones(A2.shape[0], dtype=bool)
        assert np.array_equal(_max_slack_rows(A2, b2, 1e-9, asked), every), seed
        some = rng.random(A2.shape[0]) < 0.5  # only the rows asked are decided
        assert np.array_equal(_max_slack_rows(A2, b2, 1e-9, some), every & some), seed
        mixed += bool(every.any() and not every.all())
    assert mixed >= 3  # instances with implicit rows and loose ones both


def old_min_closed_count(wsets: list[np.ndarray], k: int, tol: float,
                         weights: np.ndarray | None = None) -> int:
    """The region depth recursion before issue 15 (zero vectors kept, per-owner ``at``)."""
    if not wsets:
        return 0
    weight = np.ones(len(wsets), dtype=np.int64) if weights is None else np.asarray(weights)
    if k == 1:
        plus = sum(int(wt) for w, wt in zip(wsets, weight, strict=True) if np.all(w[:, 0] >= -tol))
        minus = sum(int(wt) for w, wt in zip(wsets, weight, strict=True) if np.all(w[:, 0] <= tol))
        return min(plus, minus)
    owners = np.concatenate([np.full(len(w), i) for i, w in enumerate(wsets)])
    allw = np.vstack(wsets)
    norms = np.linalg.norm(allw, axis=1)
    normals = allw[norms > tol] / norms[norms > tol, None]
    normals = np.vstack([normals, np.eye(k)])
    if k == 2:
        rays = np.column_stack([-normals[:, 1], normals[:, 0]])
    else:
        rays = tuple_normals_of_directions(normals, k)
    rays = np.vstack([rays, -rays])
    signs = rays @ allw.T
    scaled_tol = tol * np.maximum(norms, 1.0)[None, :]
    neg = signs < -scaled_tol
    tie = ~neg & (signs <= scaled_tol)
    n = len(wsets)
    has_neg = np.zeros((rays.shape[0], n), dtype=bool)
    has_tie = np.zeros((rays.shape[0], n), dtype=bool)
    np.logical_or.at(has_neg.T, owners, neg.T)
    np.logical_or.at(has_tie.T, owners, tie.T)
    always = (~has_neg & ~has_tie).astype(np.int64) @ weight
    undecided = ~has_neg & has_tie
    best = int(weight.sum())
    for qi in np.argsort(always, kind="stable"):
        if always[qi] >= best:
            break
        cand = np.nonzero(undecided[qi])[0]
        if cand.size == 0:
            best = min(best, int(always[qi]))
            continue
        basis = _orthonormal_complement(rays[qi])
        sub = [wsets[i][tie[qi, owners == i]] @ basis for i in cand]
        best = min(best, int(always[qi]) + old_min_closed_count(sub, k - 1, tol, weight[cand]))
    return best


@settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, n=st.integers(1, 6), at=st.integers(0, 2), lattice=st.booleans())
def test_region_depth_without_zero_vectors_equals_the_old_recursion(seed: int, n: int, at: int,
                                                                    lattice: bool) -> None:
    rng = np.random.default_rng(seed)
    sets = []
    for i in range(n + at):
        if i >= n:  # a region at the point: all its vectors zero
            sets.append(np.zeros((int(rng.integers(1, 4)), 3)))
            continue
        w = rng.normal(size=(int(rng.choice([1, 2, 8])), 3))
        if lattice:
            w = np.round(w)
        if rng.random() < 0.3:
            w[0] = 0.0  # a corner at the point
        sets.append(w)
    weights = rng.integers(1, 3, size=len(sets))
    assert _min_closed_count(sets, 3, 1e-9, weights) == old_min_closed_count(sets, 3, 1e-9, weights)


def sampled_closed_count(wsets: list[np.ndarray], weights: np.ndarray, rng: np.random.Generator,
                         tol: float) -> int:
    """From the definition: the least weight of the sets with ``u.w >= 0`` for all their
    vectors, over random unit ``u`` and ``u`` normal to pairs of vectors (an upper bound)."""
    allw = np.vstack([w for w in wsets if w.size] + [np.eye(3)])
    us = [rng.normal(size=(400, 3))]
    i, j = np.triu_indices(allw.shape[0], 1)
    cross = np.cross(allw[i], allw[j])
    cross = cross[np.linalg.norm(cross, axis=1) > 1e-9]
    for _ in range(3):  # next to each ray: where the arrangement's cells are
        us.append(cross + 1e-3 * np.linalg.norm(cross, axis=1, keepdims=True)
                  * rng.normal(size=cross.shape))
    u = np.vstack(us)
    u = np.vstack([u, -u])
    inside = np.array([np.all(u @ w.T >= -tol * max(1.0, float(np.abs(w).max(initial=0))), axis=1)
                       for w in wsets]).T
    return int((inside.astype(np.int64) @ weights).min())


@settings(max_examples=examples(30), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, n=st.integers(2, 4), copies=st.integers(2, 4), shape=st.sampled_from(
    ["collinear", "lattice", "shared"]))
def test_region_depth_of_repeated_vectors_equals_the_old_recursion(seed: int, n: int, copies: int,
                                                                   shape: str) -> None:
    """Campaign seed 2026 run 220: a Byzantine scale makes every box's 8 corners one point in
    the frame (and its points lie on one line): the rays repeat bit for bit. Taking each
    distinct ray once gives the old recursion's count, and no direction has fewer."""
    rng = np.random.default_rng(seed)
    line = rng.normal(size=3)
    sets = []
    for _ in range(n):
        if shape == "collinear":  # every vector on one line through the point (run 220)
            base = rng.choice([-5.0, -1.0, 1e-17, 1.0, 2.0])[None] * line[None]
        elif shape == "lattice":
            base = np.round(rng.normal(size=(int(rng.integers(1, 3)), 3)))
        else:  # the same corner in several regions
            base = np.vstack([line, rng.normal(size=3)])[: int(rng.integers(1, 3))]
        sets.append(np.repeat(base, copies, axis=0))  # a box's corners, rounded to one
    weights = rng.integers(1, 3, size=n)
    count = _min_closed_count(sets, 3, 1e-9, weights)
    assert count == old_min_closed_count(sets, 3, 1e-9, weights)
    assert count <= sampled_closed_count(sets, weights, rng, 1e-9)


def boxes(rng: np.random.Generator, n: int, kind: str, equal: bool) -> list[Region]:
    centres = cloud(rng, n, kind) * 3.0
    if equal:
        return [Box(c, 0.3) for c in centres]
    return [Box(c, rng.uniform(0.0, 0.5, size=3)) for c in centres]


def old_route(regions: list[Region], **kw: object) -> ConvexPolytope:
    saved = hulls.SWEEP_FROM, hulls.MANY_HALFSPACES
    hulls.SWEEP_FROM, hulls.MANY_HALFSPACES = 10**9, 10**9
    try:
        return cpih_region(regions, **kw)  # type: ignore[arg-type]
    finally:
        hulls.SWEEP_FROM, hulls.MANY_HALFSPACES = saved


def assert_same_region(new: ConvexPolytope, old: ConvexPolytope, scale: float) -> None:
    assert new.is_empty == old.is_empty
    if not new.is_empty:
        assert new.dim == old.dim
        assert new.hausdorff_distance(old) <= 1e-8 * scale


# the old route takes up to a minute per unequal instance here (minutes with a far box)
QUICK = {(kind, True) for kind in KINDS} | {("coplanar", False), ("duplicates", False)}
CASES = [pytest.param(kind, equal, n, trust,
                      marks=() if (kind, equal) in QUICK and not trust else pytest.mark.slow)
         for kind in KINDS for equal in (True, False)
         for n, trust in ((25, False), (29, True))  # 29 = 1 (mod 4)
         if not (kind == "far" and not equal and trust)]


@pytest.mark.parametrize(("kind", "equal", "n", "trust"), CASES)
def test_3d_safe_regions_equal_the_old_route(kind: str, equal: bool, n: int, trust: bool) -> None:
    rng = np.random.default_rng(sum(map(ord, kind)) + equal + n)
    regions = boxes(rng, n, kind, equal)
    if equal and kind != "far":
        regions = [*regions[:-1], Point(regions[-1].center)] if trust else regions
    own = n - 1 if trust else None
    new = cpih_region(regions, self_index=own)
    old = old_route(regions, self_index=own)
    assert_same_region(new, old, 3.0)
    t = resolve_level(n, 3, None)
    # the region depth of every vertex, nudged inside (a brute-force arrangement search;
    # it leaves far regions out, so it is exact only without them)
    for v in new.vertices if own is None and kind != "far" else ():
        assert region_depth(v + 1e-7 * (new.vertices.mean(axis=0) - v), regions) >= t


def many_halfspaces(rng: np.random.Generator, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows (the axes first) and offsets of a polytope in the unit frame with a thousand or so
    rows, most redundant, of one kind: near-facets (a shallow cap of many rows almost on one
    plane), exact copies, a thin slab, or rows tangent to a ball."""
    m = int(rng.integers(400, 1500))
    u = rng.normal(size=(m, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    centre = rng.uniform(-0.3, 0.3, size=3)
    values = u @ centre + rng.uniform(0.05, 1.0, size=m)
    if kind == "caps":  # many rows within 1e-7 of touching one vertex
        apex = centre + 0.01 * u[0]
        cone = u[0] + 0.3 * u[: m // 2]
        u[: m // 2] = cone / np.linalg.norm(cone, axis=1)[:, None]
        values[: m // 2] = u[: m // 2] @ apex + rng.choice([0.0, 1e-12, 1e-9, 1e-7], size=m // 2)
    elif kind == "copies":
        u[m // 2:], values[m // 2:] = u[: m - m // 2], values[: m - m // 2]
    elif kind == "slab":  # two facets 1e-6 apart and many rows nearly parallel to them
        u[:8] = [[0.0, 0.0, 1.0]] * 4 + [[0.0, 0.0, -1.0]] * 4
        values[:8] = 5e-7 + np.array([1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0]) * centre[2]
        tilt = u[8:m // 2] * 1e-4
        tilt[:, 2] = np.sign(tilt[:, 2]) + (tilt[:, 2] == 0)
        u[8:m // 2] = tilt / np.linalg.norm(tilt, axis=1)[:, None]
        values[8:m // 2] = u[8:m // 2] @ centre + 5e-7 + rng.uniform(0, 1e-6, size=m // 2 - 8)
    else:  # 150 rows tangent to a ball (all facets), the rest redundant
        values[:150] = u[:150] @ centre + 0.4
        values[150:] = u[150:] @ centre + rng.uniform(0.45, 1.0, size=m - 150)
    axes = np.vstack([np.eye(3), -np.eye(3)])
    u, values = np.vstack([axes, u]), np.concatenate([np.abs(centre) + 2.0, np.abs(centre) + 2.0,
                                                        values])
    return u, values


@settings(max_examples=examples(12), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, kind=st.sampled_from(["caps", "copies", "slab", "ball"]),
       room=st.sampled_from([None, -1e9]))
def test_rounds_of_halfspaces_equal_one_intersection(seed: int, kind: str,
                                                     room: float | None) -> None:
    """:func:`hulls._intersect_by_rounds` (rows left out once every vertex clears them) against
    all rows at once; with ``room = -1e9`` every row is left out after each round and only the
    final check over every row brings the violated ones back."""
    u, values = many_halfspaces(np.random.default_rng(seed), kind)
    bounds = (-values[3:6], values[:3])
    tol = 1e-9
    saved = hulls._ROOM
    hulls._ROOM = hulls._ROOM if room is None else room
    try:
        rounds = hulls._intersect_by_rounds(u, values, tol, bounds)
    finally:
        hulls._ROOM = saved
    once = ConvexPolytope.from_halfspaces(u, values, tol=tol, bounds=bounds)
    assert rounds.is_empty == once.is_empty
    if not once.is_empty:
        assert rounds.dim == once.dim
        # every vertex meets every row: within tol of the intersection, which it contains
        assert np.max(rounds.vertices @ u.T - values) <= tol
        assert rounds.volume == pytest.approx(once.volume, rel=1e-6, abs=1e-12)


@pytest.mark.slow
def test_equal_boxes_at_scale_through_rounds_of_halfspaces() -> None:
    """Enough centres for the rounds of :func:`hulls._intersect_by_rounds`; vertices checked."""
    rng = np.random.default_rng(13)
    regions: list[Region] = [Box(c, 0.3) for c in rng.uniform(0, 10, size=(100, 3))]
    seen: list[int] = []
    original = hulls._intersect_by_rounds

    def spy(u: np.ndarray, *args: object) -> ConvexPolytope:
        seen.append(u.shape[0])
        return original(u, *args)  # type: ignore[arg-type]

    hulls._intersect_by_rounds = spy  # type: ignore[assignment]
    try:
        new = cpih_region(regions)
    finally:
        hulls._intersect_by_rounds = original
    assert seen and seen[0] > hulls.MANY_HALFSPACES
    old = old_route(regions)
    assert_same_region(new, old, 10.0)
    assert new.volume == pytest.approx(old.volume, rel=1e-9)


def test_the_campaign_step_that_took_minutes() -> None:
    """Campaign seed 15 run 7 (3-D, cpih_self, boxes 0.55, worst case): the region is the own
    point, found with no row-by-row LP (was about a second each, 116 s for the run)."""
    h = 0.5518875020409687
    regions: list[Region] = [
        Point([-0.30447911286193363, 0.10565448446518755, -0.15883411097773886]),
        Box([-0.8109880918875463, -0.6003288354040659, 0.764543321416526], h),
        Box([-0.16275193671166915, 0.17713907484161256, -0.30633605842929434], h),
        Box([-0.16275193671166915, 0.17713907484161256, -0.30633605842929434], h),
    ]
    import cpih_net.geometry.polytope as polytope

    calls: list[int] = []
    original = polytope._max_slack_rows

    def spy(A: np.ndarray, b: np.ndarray, tol: float, rows: np.ndarray) -> np.ndarray:
        calls.append(int(rows.sum()))
        return original(A, b, tol, rows)

    polytope._max_slack_rows = spy
    try:
        region = cpih_region(regions, level=2, self_index=0)
    finally:
        polytope._max_slack_rows = original
    assert region.dim == 0
    assert np.allclose(region.vertices[0], regions[0].center, atol=1e-12)
    assert sum(calls) == 0
    assert math.isclose(float(old_route(regions, level=2, self_index=0).vertices[0][0]),
                        float(region.vertices[0][0]), abs_tol=1e-12)


def test_the_campaign_step_with_boxes_rounded_to_points() -> None:
    """Campaign seed 2026 run 220 (3-D ``cpih``, outside the bound: the states reach 1e300):
    in the frame every box is narrower than its centre's ulp, so its 8 corners are one point,
    and the points lie on one line. The flat region's vertex check took about a second per
    step (its rays repeated up to 8 times at every level); each distinct ray is searched once
    now (``test_region_depth_of_repeated_vectors_equals_the_old_recursion`` checks the counts
    against the old recursion)."""
    tiny = 7.795347832788988e-301
    regions: list[Region] = [
        Point([-0.03601777188106933, 0.3683051287496234, -0.02333159046258047]),
        Box([0.07203554376213867, -0.7366102574992468, 0.04666318092516094], tiny),
        Box([0.03601777188106933, -0.3683051287496234, 0.02333159046258047], tiny),
        Box([-0.03601777188106933, 0.3683051287496234, -0.02333159046258047], tiny),
        Box([-0.03601777188106933, 0.3683051287496234, -0.02333159046258047], tiny),
    ]
    import cpih_net.geometry.depth as depth

    counts: list[int] = []
    original = depth._min_closed_count

    def spy(wsets: list[np.ndarray], k: int, tol: float, weights: object = None) -> int:
        count = original(wsets, k, tol, weights)  # type: ignore[arg-type]
        counts.append(count)
        return count

    depth._min_closed_count = spy  # type: ignore[assignment]
    hulls._min_closed_count = spy  # type: ignore[assignment]
    try:
        region = cpih_region(regions)
    finally:
        depth._min_closed_count = hulls._min_closed_count = original
    assert region.dim == 1 and len(region.vertices) == 2
    assert 0 < len(counts) < 300, len(counts)  # was 7,652 calls
    t = resolve_level(len(regions), 3, None)
    sets = batch_of(regions).vertex_sets()
    searched = 0
    for v in region.vertices:
        shifted = [s - v for s in sets]
        if sum(float(np.abs(w).max()) <= 1e-9 for w in shifted) >= t:
            continue  # passes without a search (regions at the vertex)
        searched += 1
        count = original(shifted, 3, 1e-9)
        assert t <= count <= sampled_closed_count(shifted, np.ones(len(sets), dtype=np.int64),
                                                  np.random.default_rng(0), 1e-9)
    assert searched


# heavier twins of the property tests above (CI's slow phase)
@pytest.mark.slow
@settings(max_examples=examples(600), deadline=None)
@given(seed=seeds, m=st.integers(1, 12), n=st.integers(1, 120))
def test_side_counts_equal_four_binary_searches_many(seed: int, m: int, n: int) -> None:
    test_side_counts_equal_four_binary_searches.hypothesis.inner_test(seed, m, n)  # type: ignore[attr-defined]


@pytest.mark.slow
@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, kind=st.sampled_from(["caps", "copies", "slab", "ball"]),
       room=st.sampled_from([None, -1e9]))
def test_rounds_of_halfspaces_equal_one_intersection_many(seed: int, kind: str,
                                                          room: float | None) -> None:
    test_rounds_of_halfspaces_equal_one_intersection.hypothesis.inner_test(seed, kind, room)  # type: ignore[attr-defined]


@pytest.mark.slow
@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds, kind=st.sampled_from(KINDS), shape=st.sampled_from(["box", "ball", "point"]),
       trust=st.booleans())
def test_equal_shapes_reuse_the_level_of_the_centres_many(seed: int, kind: str, shape: str,
                                                          trust: bool) -> None:
    test_equal_shapes_reuse_the_level_of_the_centres_bit_for_bit.hypothesis.inner_test(  # type: ignore[attr-defined]
        seed, kind, shape, trust)
