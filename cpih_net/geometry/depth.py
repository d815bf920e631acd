"""Region depth, the level function ``g_t`` and the candidate directions that pin it down.

Write ``m_i(u) = min_{x in B_i} u.x``. A point ``p`` has *region depth* ``D`` when
every closed halfspace ``H(u, p) = {x : u.x >= u.p}`` contains at least ``D``
whole regions, and some contains exactly ``D``. The set of depth ``>= t`` is

    S_t = {p : u.p <= g_t(u) for every u},   g_t(u) = t-th largest of m_i(u),

the CPIH safe region (``t = ceil(N/(d+1))``) and, at ``t = 1``, the invariant hull.
``g_t`` is positively homogeneous and piecewise linear for polytope regions, so
``S_t`` is the intersection of finitely many halfspaces ``u.p <= g_t(u)``: one for
every direction where ``g_t`` bends, and a few more that keep every linear piece
on a pointed cone. This module finds those directions.

Everything here works on plain arrays; :mod:`cpih_net.geometry.hulls` assembles it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from itertools import chain, combinations, product

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError, LevelOutOfRangeError
from cpih_net.geometry.frame import robust_frames
from cpih_net.geometry.regions import (
    Ball,
    Box,
    Point,
    Region,
    as_finite_vector,
    common_dimension,
)
from cpih_net.geometry.rows import distinct_rows

__all__ = ["region_depth"]

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi

#: Default safe-side approximation of balls with different radii: the polytope that replaces
#: a ball lies within ``(1 + tolerance) * radius`` of its centre.
DEFAULT_BALL_TOLERANCE = {2: 1e-3}
DEFAULT_BALL_TOLERANCE_HIGH_DIM = 5e-2

#: Up to this many points, every pair's normals are taken without the angular sweep.
DENSE_PAIRS = 24

#: Tolerance of the depth count's sign tests, in the unit frame (relative to each vector).
RELATIVE_DEPTH_TOLERANCE = 1e-10

#: How many direction-by-region values one evaluation chunk may hold.
_CHUNK = 2_000_000


# ---------------------------------------------------------------------------------------------
# region batches


@dataclass(frozen=True)
class RegionBatch:
    """Regions as arrays: ``m_i(u)`` for a batch of directions in one matrix product.

    Points, boxes and balls are ``centre - |u|.half - radius*|u|``; polytopes keep their
    vertices and take a minimum.
    """

    centers: FloatArray  # (n, d)
    half: FloatArray  # (n, d)
    radii: FloatArray  # (n,)
    polytopes: tuple[tuple[int, FloatArray], ...]  # (index, vertices)

    @property
    def n(self) -> int:
        return int(self.centers.shape[0])

    @property
    def d(self) -> int:
        return int(self.centers.shape[1])

    def lower(self, u: FloatArray) -> FloatArray:
        """``m_i(u)`` for every direction (rows of ``u``) and region: shape ``(m, n)``."""
        values = u @ self.centers.T
        if np.any(self.half):
            values -= np.abs(u) @ self.half.T
        if np.any(self.radii):
            values -= np.linalg.norm(u, axis=1)[:, None] * self.radii[None, :]
        for i, verts in self.polytopes:
            values[:, i] = np.min(u @ verts.T, axis=1)
        return values

    def vertex_sets(self) -> list[FloatArray]:
        """The vertices of each region (balls of positive radius are not allowed here).

        A box lists all ``2^d`` corners, repeated where a half-width is zero.
        """
        if np.any(self.radii > 0):
            raise InvalidInputError("vertex_sets() needs polytope regions, got a ball")
        corners = self.centers[:, None, :] + _corner_signs(self.d)[None, :, :] * self.half[:, None, :]
        sets = list(corners)
        for p in np.nonzero(~np.any(self.half, axis=1))[0].tolist():
            sets[p] = self.centers[p:p + 1]  # a point
        for q, verts in self.polytopes:
            sets[q] = verts
        return sets


@lru_cache(maxsize=8)
def _corner_signs(d: int) -> FloatArray:
    signs = np.array(list(product((-1.0, 1.0), repeat=d)))
    signs.flags.writeable = False
    return signs


def batch_of(regions: Sequence[Region]) -> RegionBatch:
    """Pack validated regions (points, boxes, balls, polytopes) into a :class:`RegionBatch`."""
    d = regions[0].dim
    n = len(regions)
    centers = np.zeros((n, d))
    half = np.zeros((n, d))
    radii = np.zeros(n)
    polys: list[tuple[int, FloatArray]] = []
    for i, r in enumerate(regions):
        if isinstance(r, Point):
            centers[i] = r.center
        elif isinstance(r, Box):
            centers[i] = r.center
            half[i] = r.half_widths
        elif isinstance(r, Ball):
            centers[i] = r.center
            radii[i] = r.radius
        else:
            verts = r.vertices
            if verts is None:  # a curved region other than a ball: its circumscribed polytope
                verts = r.circumscribed(default_ball_tolerance(d)).vertices
            if verts is None:
                raise InvalidInputError(f"region {i} ({type(r).__name__}) has no vertices and "
                                        "its circumscribed region has none either")
            polys.append((i, np.asarray(verts)))
    return RegionBatch(centers, half, radii, tuple(polys))


def polytope_regions(regions: Sequence[Region], ball_tolerance: float | None) -> list[Region]:
    """Replace balls of positive radius (and any region without vertices) by circumscribed
    polytopes (the safe side)."""
    if all(type(r) in (Point, Box) or r.vertices is not None  # (a box's corners: no need)
           for r in regions):  # no ball of positive radius, no curve
        return list(regions)
    d = regions[0].dim
    tol = default_ball_tolerance(d) if ball_tolerance is None else float(ball_tolerance)
    return [r.circumscribed(tol) for r in regions]


def default_ball_tolerance(d: int) -> float:
    """The relative size by which a ball's stand-in polytope may exceed it, by dimension."""
    return DEFAULT_BALL_TOLERANCE.get(d, DEFAULT_BALL_TOLERANCE_HIGH_DIM)


def resolve_level(n: int, d: int, level: int | None) -> int:
    """The depth level ``t``: by default ``ceil(N/(d+1))``, the paper's ``k = floor(dN/(d+1))+1``."""
    if level is None:
        return -(-n // (d + 1))
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)):
        raise LevelOutOfRangeError(f"level must be an integer, got {level!r}")
    if not 1 <= int(level) <= n:
        raise LevelOutOfRangeError(f"level must be between 1 and N = {n}, got {level}")
    return int(level)


# ---------------------------------------------------------------------------------------------
# the level function


def level_values(u: FloatArray, batch: RegionBatch, t: int, self_index: int | None) -> FloatArray:
    """``g_t(u)``, or with self-trust ``max(m_self(u), t-th largest m_i(u) over the others)``."""
    out = np.empty(u.shape[0])
    n = batch.n
    step = max(1, _CHUNK // max(n, 1))
    # Translates of one box or ball: the order statistic of the centres, shifted once.
    shared = (not batch.polytopes and bool(np.all(batch.half == batch.half[0]))
              and bool(np.all(batch.radii == batch.radii[0])))
    centres = RegionBatch(batch.centers, np.zeros_like(batch.half), np.zeros_like(batch.radii), ())
    for start in range(0, u.shape[0], step):
        chunk = u[start:start + step]
        m = centres.lower(chunk) if shared else batch.lower(chunk)
        if shared:
            shift = np.abs(chunk) @ batch.half[0] + np.linalg.norm(chunk, axis=1) * batch.radii[0]
            out[start:start + step] = _level(m, t, self_index) - shift
            continue
        out[start:start + step] = _level(m, t, self_index)
    return out


def level_shifts(u: FloatArray, batch: RegionBatch) -> FloatArray:
    """For translates of one box or ball (``batch.half[0]``, ``batch.radii[0]``): how far their
    level lies below the centres' level, ``|u| . half + radius |u|``, with the bits of
    :func:`level_values` (the same chunks)."""
    out = np.empty(u.shape[0])
    step = max(1, _CHUNK // max(batch.n, 1))
    for start in range(0, u.shape[0], step):
        chunk = u[start:start + step]
        out[start:start + step] = (np.abs(chunk) @ batch.half[0]
                                   + np.linalg.norm(chunk, axis=1) * batch.radii[0])
    return out


def _level(m: FloatArray, t: int, self_index: int | None) -> FloatArray:
    """Per row, the t-th largest entry (with self-trust: ``max(own, t-th of the others)``)."""
    n = m.shape[1]
    if self_index is None:
        return np.asarray(np.partition(m, n - t, axis=1)[:, n - t])
    own = m[:, self_index]
    if t > n - 1:
        return np.asarray(own)
    others = np.delete(m, self_index, axis=1)
    return np.maximum(own, np.partition(others, n - 1 - t, axis=1)[:, n - 1 - t])


def axis_directions(d: int) -> FloatArray:
    """``+-e_j``: they keep every linear piece of ``g_t`` on a pointed cone."""
    eye = np.eye(d)
    return np.vstack([eye, -eye])


# ---------------------------------------------------------------------------------------------
# candidate directions in the plane


def _count_below(flat: np.ndarray, start: np.ndarray, n_valid: np.ndarray,
                 offsets: np.ndarray, x: np.ndarray, strict: bool) -> np.ndarray:
    """Per query, how many angles of its row are ``< x`` (``<= x`` if not strict).

    Angles are counted around the circle without wrapping: ``x`` may lie outside
    ``[0, 2 pi)``, and every full turn adds the whole row.
    """
    over, under = x >= TWO_PI, x < 0.0  # the queries stay within one turn of [0, 2 pi)
    rest = x - TWO_PI * over + TWO_PI * under
    found = np.searchsorted(flat, (offsets + rest).ravel(), side="left" if strict else "right")
    return found.reshape(x.shape) - start + (over.astype(np.intp) - under) * n_valid


def pair_kink_directions(points: FloatArray, t: int, scale: float,
                         cone: tuple[float, float] | None = None,
                         lowest: int | None = None) -> FloatArray:
    """Unit normals of lines through two points that can be a bend of the t-th level.

    For the points ``W_i`` and ``u`` normal to ``W_b - W_a``, ``u.W_a`` is the t-th
    largest of ``u.W_i`` when at most ``t - 1`` points lie strictly above the line and
    at least ``t`` on or above it. One angular sort per point decides this for all
    pairs in ``O(n^2 log n)``. The test is loosened by a small angle so that rounding
    can only keep extra directions (harmless: every direction gives a valid
    constraint), never drop a needed one.

    ``cone`` restricts the normals to angles in ``[lo, hi]`` (radians, ``lo < hi``).
    ``lowest`` (default ``t``) widens the window: lines with at most ``t - 1`` points
    strictly above and at least ``lowest`` on or above are kept, the bends of every level
    from ``lowest`` to ``t`` at once.
    """
    n = points.shape[0]
    if n < 2:
        return np.zeros((0, 2))
    if n <= DENSE_PAIRS:
        return all_pair_normals(points, cone)
    eps = 1e-9
    dx = points[None, :, 0] - points[:, None, 0]  # dx[a, c] = x_c - x_a
    dy = points[None, :, 1] - points[:, None, 1]
    dist2 = dx * dx + dy * dy
    near = dist2 <= (1e-6 * scale) ** 2
    theta = np.arctan2(dy, dx)
    theta += TWO_PI * (theta < 0)
    values = np.where(near, 7.0 * math.pi, theta)
    values.sort(axis=1)
    ties_at_a = near.sum(axis=1)  # a itself and every point (nearly) on top of it
    row_offset = 8.0 * math.pi * np.arange(n)
    flat = (values + row_offset[:, None]).ravel()
    offs = row_offset[:, None]
    first = (np.arange(n) * n)[:, None]
    count = (n - ties_at_a)[:, None]

    # Queries in sorted order per row (cache-friendly binary searches); the rows' padding
    # entries (7 pi) give garbage counts and are masked out at the end.
    th = values
    above_low = (_count_below(flat, first, count, offs, th + (math.pi - eps), strict=True)
                 - _count_below(flat, first, count, offs, th + eps, strict=False))
    on_or_above_high = (_count_below(flat, first, count, offs, th + (math.pi + eps), strict=False)
                        - _count_below(flat, first, count, offs, th - eps, strict=True)
                        + ties_at_a[:, None])
    keep = ((above_low <= t - 1) & (on_or_above_high >= (t if lowest is None else lowest))
            & (th < 7.0 * math.pi))
    normal_angles = th[keep] + 0.5 * math.pi

    # Nearly coincident pairs: their angle is noise, keep both normals unconditionally.
    close_a, close_b = np.nonzero(near & (dist2 > (1e-13 * scale) ** 2))
    if close_a.size:
        th_close = theta[close_a, close_b]
        normal_angles = np.concatenate([normal_angles, th_close + 0.5 * math.pi,
                                        th_close - 0.5 * math.pi])
    return _directions_in_cone(normal_angles, cone)


def all_pair_normals(points: FloatArray, cone: tuple[float, float] | None = None) -> FloatArray:
    """Both unit normals of the line through every pair of distinct points (no filtering).

    For a few points this is cheaper than the sweep, and it is a superset of its output.
    """
    i, j = _pair_indices(points.shape[0])
    diff = points[j] - points[i]
    keep = np.hypot(diff[:, 0], diff[:, 1]) > 0
    th = np.arctan2(diff[keep, 1], diff[keep, 0])
    return _directions_in_cone(np.concatenate([th + 0.5 * math.pi, th - 0.5 * math.pi]), cone)


@lru_cache(maxsize=64)
def _pair_indices(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    i, j = np.triu_indices(n, 1)
    return i, j


def self_pair_directions(own: FloatArray, others: FloatArray,
                         cone: tuple[float, float] | None = None) -> FloatArray:
    """Both normals of every line through ``own`` and another point (self-trust bends)."""
    diff = others - own
    keep = np.hypot(diff[:, 0], diff[:, 1]) > 0
    th = np.arctan2(diff[keep, 1], diff[keep, 0])
    return _directions_in_cone(np.concatenate([th + 0.5 * math.pi, th - 0.5 * math.pi]), cone)


def _directions_in_cone(angles: FloatArray, cone: tuple[float, float] | None) -> FloatArray:
    angles = np.mod(angles, TWO_PI)
    if cone is not None:
        lo, hi = cone
        slack = 1e-9
        rel = np.mod(angles - lo + slack, TWO_PI)
        angles = angles[rel <= (hi - lo) + 2 * slack]
    return np.column_stack([np.cos(angles), np.sin(angles)])


# ---------------------------------------------------------------------------------------------
# candidate directions in three and more dimensions


def tuple_normals(points: FloatArray) -> tuple[FloatArray, NDArray[np.intp]]:
    """Unit normals (one sign) of hyperplanes through every d-tuple of ``points``.

    Tuples that do not span a hyperplane are skipped. Also returns, per normal, the
    index of the tuple's first point.
    """
    n, d = points.shape
    if n < d:
        return np.zeros((0, d)), np.zeros(0, dtype=np.intp)
    count = math.comb(n, d)
    idx = np.fromiter(chain.from_iterable(combinations(range(n), d)), dtype=np.intp,
                      count=count * d).reshape(count, d)
    out, firsts = [], []
    step = max(1, 400_000 // d)
    for start in range(0, count, step):
        block = points[idx[start:start + step]]  # (m, d, d)
        edges = block[:, 1:, :] - block[:, :1, :]  # (m, d-1, d)
        normals = _generalised_cross(edges)
        norms = np.linalg.norm(normals, axis=1)
        scale = np.prod(np.linalg.norm(edges, axis=2), axis=1)
        ok = norms > 1e-10 * np.maximum(scale, 1e-300)
        out.append(normals[ok] / norms[ok, None])
        firsts.append(idx[start:start + step, 0][ok])
    return np.vstack(out), np.concatenate(firsts)


#: Angle (radians) by which the plane sweep's side tests are loosened.
_SWEEP_ANGLE = 1e-7

#: How many pair-by-point angles one chunk of the plane sweep may hold.
_SWEEP_CHUNK = 262_144


def plane_kink_normals(points: FloatArray, t: int, own: int | None = None
                       ) -> tuple[FloatArray, NDArray[np.intp]]:
    """Unit normals of planes through three of ``points`` (3D) that can be a bend of the level.

    The same normals, with the same bits, as :func:`tuple_normals` (both signs), restricted to
    those whose plane has at most ``t - 1`` counted points strictly above and at least ``t`` on
    or above it (a bend of the ``t``-th level needs both). With ``own`` (self-trust, the level
    ``max(own, t-th of the others)``), the own point is not counted; the second condition
    also holds when it is on or above the plane, and planes through it need only the first.
    Also returns, per normal, the smallest index of its triple.

    For every pair ``(a, b)`` the other points are sorted by their angle around the line
    ``ab``; one binary search per third point ``c`` and side counts the points on each side
    of the plane through ``a, b, c``: ``O(n^3 log n)`` time instead of the ``O(n^4)`` of
    evaluating the level at every triple, and memory in bounded chunks. The side tests are
    loosened by ``1e-7`` radians, and points within ``1e-6`` radians of the line (seen from
    ``a``) count as on every plane through it; triples that are that close to degenerate are
    kept unconditionally: rounding can only keep extra normals, never drop a bend.
    """
    n = points.shape[0]
    counted = np.ones(n, dtype=bool)
    if own is not None:
        counted[own] = False
    others = np.nonzero(counted)[0]
    out_u: list[NDArray[np.intp]] = []
    out_first: list[NDArray[np.bool_]] = []
    # pairs of counted points, third points after the pair's second (each triple once)
    ia, ib = np.triu_indices(others.size, 1)
    pairs = np.column_stack([others[ia], others[ib]])
    lowest = t
    if pairs.size:
        _sweep(points, pairs, counted, t, lowest, own, out_u, out_first)
    if own is not None and others.size >= 2:
        own_pairs = np.column_stack([np.full(others.size, own), others])
        _sweep(points, own_pairs, counted, t, None, own, out_u, out_first)
    if not out_u:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.intp)
    tri = np.vstack(out_u).astype(np.intp)
    flipped = np.concatenate(out_first)
    # the order of tuple_normals: every triple in lexicographic order, then the negations
    order = np.lexsort((tri[:, 2], tri[:, 1], tri[:, 0], flipped))
    tri, flipped = tri[order], flipped[order]
    normals, _ = _triple_normals(points, tri)
    return np.where(flipped[:, None], -normals, normals), tri[:, 0]


def _sweep(points: FloatArray, pairs: NDArray[np.intp], counted: NDArray[np.bool_], t: int,
           lowest: int | None, own: int | None, out_tri: list[NDArray[np.intp]],
           out_flipped: list[NDArray[np.bool_]]) -> None:
    """:func:`plane_kink_normals` for the planes through each pair's line and a counted third
    point of larger index than the pair's second: appends the kept triples (sorted indices)
    and whether the normal kept is the negated cross product."""
    n = points.shape[0]
    eps = _SWEEP_ANGLE
    step = max(1, _SWEEP_CHUNK // max(n, 1))
    index = np.arange(n)
    for start in range(0, pairs.shape[0], step):
        a, b = pairs[start:start + step, 0], pairs[start:start + step, 1]
        m = a.size
        axis = points[b] - points[a]
        length = np.linalg.norm(axis, axis=1)
        coincident = length <= 1e-9
        e = axis / np.where(coincident, 1.0, length)[:, None]
        e[coincident] = (1.0, 0.0, 0.0)  # any line: every triple of the pair is kept below
        # a unit vector orthogonal to e: cross with the axis least aligned with it
        least = np.argmin(np.abs(e), axis=1)
        helper = np.zeros((m, 3))
        helper[np.arange(m), least] = 1.0
        e1 = np.cross(e, helper)
        e1 /= np.linalg.norm(e1, axis=1)[:, None]
        e2 = np.cross(e, e1)
        x, y, dist = _around_axes(points, a, e1, e2)
        near = _near_lines(x, y, dist)
        theta = np.arctan2(y, x)
        theta += TWO_PI * (theta < 0)
        live = counted[None, :] & ~near
        padded = np.where(live, theta, 7.0 * math.pi)
        order = np.argsort(padded, axis=1)
        values = np.take_along_axis(padded, order, axis=1)
        ties = (counted[None, :] & near).sum(axis=1)
        valid = live.sum(axis=1)
        offs = 8.0 * math.pi * np.arange(m)
        flat = (values + offs[:, None]).ravel()
        # queries: the live third points (index above the pair's second), in sorted order
        # within each row (cache-friendly searches); padding is what is not live
        third_sorted = (order > b[:, None]) & (values < 7.0 * math.pi)
        rq, pos = np.nonzero(third_sorted)
        th = values[rq, pos]
        start, cnt, off = rq * n, valid[rq], offs[rq]
        s1, s2, s3, s4 = _side_counts(flat, start + pos, start, cnt, off, th, eps)
        # + (normal at theta_c + pi/2): strictly above = angles in (th, th + pi), loosened
        keep_plus = s2 - s1 <= t - 1
        keep_minus = s4 + cnt - s3 <= t - 1
        if lowest is not None:
            up_plus = s3 - s4 + ties[rq]
            up_minus = s1 + cnt - s2 + ties[rq]
            if own is not None:  # the own point on or above: the level may be its value
                o_th, o_near = theta[rq, own], near[rq, own]
                span = math.pi + 2 * eps
                up_plus = up_plus + lowest * (o_near | (np.mod(o_th - th + eps, TWO_PI) <= span))
                up_minus = up_minus + lowest * (
                    o_near | (np.mod(o_th - th - math.pi + eps, TWO_PI) <= span))
            keep_plus &= up_plus >= lowest
            keep_minus &= up_minus >= lowest
        ok_rows = ~coincident[rq]
        keep_plus &= ok_rows
        keep_minus &= ok_rows
        sure = keep_plus | keep_minus
        # nearly degenerate (never a query: those are live, in rows that are not coincident):
        # keep both normals
        third = counted[None, :] & (index[None, :] > b[:, None])
        loose_r, loose_c = np.nonzero(third & (near | coincident[:, None]))
        rows = np.concatenate([rq[sure], loose_r])
        if rows.size == 0:
            continue
        cols = np.concatenate([order[rq[sure], pos[sure]], loose_c])
        loose = np.ones(loose_r.size, dtype=bool)
        plus = np.concatenate([keep_plus[sure], loose])
        minus = np.concatenate([keep_minus[sure], loose])
        tri = np.sort(np.column_stack([a[rows], b[rows], cols]), axis=1)
        normals, ok = _triple_normals(points, tri)
        # orient: + is the normal at angle theta_c + pi/2 in the (e1, e2) plane
        ang = theta[rows, cols]
        v_plus = -np.sin(ang)[:, None] * e1[rows] + np.cos(ang)[:, None] * e2[rows]
        sign = np.where(np.einsum("ij,ij->i", normals, v_plus) >= 0, 1.0, -1.0)
        want_p = plus & ok  # near-degenerate triples are in both
        want_m = minus & ok
        out_tri.append(np.vstack([tri[want_p], tri[want_m]]))
        out_flipped.append(np.concatenate([sign[want_p] < 0, sign[want_m] > 0]))


def _around_axes(points: FloatArray, a: NDArray[np.intp], e1: FloatArray, e2: FloatArray
                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per pair (its first point ``a`` and unit vectors ``e1``, ``e2`` across its line) and per
    point ``c``: the coordinates of ``c - a`` along ``e1`` and ``e2``, and ``|c - a|``, each
    ``(m, n)``.

    The bits of ``einsum("mnk,mk->mn", c - a, e)`` (which adds its terms in the order 0, 2, 1)
    and of ``norm(c - a, axis=2)``, without the ``(m, n, 3)`` array of differences; the
    distances once per distinct ``a``.
    """
    px, py, pz = np.ascontiguousarray(points.T)  # contiguous rows broadcast much faster
    rx = px[None, :] - px[a][:, None]
    ry = py[None, :] - py[a][:, None]
    rz = pz[None, :] - pz[a][:, None]
    x = rx * e1[:, 0:1]
    x += rz * e1[:, 2:3]
    x += ry * e1[:, 1:2]
    y = rx * e2[:, 0:1]
    y += rz * e2[:, 2:3]
    y += ry * e2[:, 1:2]
    firsts, which = np.unique(a, return_inverse=True)
    dist = np.linalg.norm(points[None, :, :] - points[firsts][:, None, :], axis=2)[which]
    return x, y, dist


def _near_lines(x: FloatArray, y: FloatArray, dist: FloatArray) -> NDArray[np.bool_]:
    """``(hypot(x, y) <= 1e-6 * dist) | (dist <= 1e-9)``: the points within ``1e-6`` radians of
    their pair's line (seen from its first point), or on that point.

    ``hypot`` only where the squares say a point may be that near (a superset: the squares
    cannot overflow where ``dist`` is finite, and their underflow only adds candidates).
    """
    near = dist <= 1e-9
    limit = 1e-6 * dist
    square = x * x
    square += y * y
    maybe = np.nonzero((square <= limit * limit * 1.0002) & ~near)
    near[maybe] = np.hypot(x[maybe], y[maybe]) <= limit[maybe]
    return near


def _side_counts(flat: np.ndarray, at: np.ndarray, start: np.ndarray,
                 cnt: np.ndarray, off: np.ndarray, th: np.ndarray, eps: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sweep's four counts of :func:`_count_below` for queries that are the sorted angles
    themselves (``th`` is the angle stored at ``flat[at]``), with one binary search instead of four.

    Around its own angle a query's counts follow from its position unless a neighbour lies within
    ``eps``; the two counts near ``th + pi`` differ only if an angle lies in the window between
    them. Every query for which that is not certain (a near-tie, a window across a full turn)
    gets the searches of :func:`_count_below`: the counts are the same, bit for bit.
    """
    size = flat.size
    # s1: angles <= th + eps; s4: angles < th - eps
    x1, x4 = th + eps, th - eps
    nxt = flat[np.minimum(at + 1, size - 1)]
    prv = flat[np.maximum(at - 1, 0)]
    s1 = at + 1 - start
    s4 = at - start
    slow1 = (x1 >= TWO_PI) | ((at + 1 < size) & (nxt <= off + x1))
    slow4 = (x4 < 0.0) | ((at > 0) & (prv >= off + x4))
    if slow1.any():
        s1[slow1] = _count_below(flat, start[slow1], cnt[slow1], off[slow1], x1[slow1], False)
    if slow4.any():
        s4[slow4] = _count_below(flat, start[slow4], cnt[slow4], off[slow4], x4[slow4], True)
    # s2: angles < th + pi - eps (searched); s3: angles <= th + pi + eps
    x2, x3 = th + (math.pi - eps), th + (math.pi + eps)
    over2, over3 = x2 >= TWO_PI, x3 >= TWO_PI
    found = np.searchsorted(flat, off + (x2 - TWO_PI * over2), side="left")
    s2 = found - start + over2 * cnt
    s3 = s2.copy()
    past = flat[np.minimum(found, size - 1)]
    slow3 = (over2 != over3) | ((found < size) & (past <= off + (x3 - TWO_PI * over3)))
    if slow3.any():
        s3[slow3] = _count_below(flat, start[slow3], cnt[slow3], off[slow3], x3[slow3], False)
    return s1, s2, s3, s4


def _triple_normals(points: FloatArray, tri: NDArray[np.intp]) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Unit normals of the planes through sorted index triples, as :func:`tuple_normals`
    computes them (same bits), and whether each spans a plane."""
    block = points[tri]
    edges = block[:, 1:, :] - block[:, :1, :]
    normals = _generalised_cross(edges)
    norms = np.linalg.norm(normals, axis=1)
    scale = np.prod(np.linalg.norm(edges, axis=2), axis=1)
    ok = norms > 1e-10 * np.maximum(scale, 1e-300)
    return normals / np.where(ok, norms, 1.0)[:, None], ok


def _generalised_cross(edges: FloatArray) -> FloatArray:
    """Vectors orthogonal to the ``d - 1`` rows of each ``(d-1, d)`` matrix (cofactors)."""
    m, _, d = edges.shape
    if d == 3:
        return np.cross(edges[:, 0, :], edges[:, 1, :])
    if d == 2:
        return np.column_stack([-edges[:, 0, 1], edges[:, 0, 0]])
    out = np.empty((m, d))
    for j in range(d):
        minor = np.delete(edges, j, axis=2)
        out[:, j] = (-1) ** j * np.linalg.det(minor)
    return out


# ---------------------------------------------------------------------------------------------
# region depth of a point


def region_depth(point: ArrayLike, regions: Sequence[Region], *,
                 ball_tolerance: float | None = None) -> int:
    """The number of regions inside the worst closed halfspace through ``point``.

    ``p`` lies in the CPIH safe region at level ``t`` exactly when its region depth is
    at least ``t``; for points it is the Tukey depth. Exact for point, box and polytope
    regions in any dimension; balls of different radii are replaced by circumscribed
    polytopes, so the depth returned for them never exceeds the true one. Like the safe
    regions, it is computed in the adversary-independent frame of
    :mod:`cpih_net.geometry.frame` centred on ``point``: regions farther than ``FAR`` scales
    are not counted (the depth returned never exceeds the true one).

    Parameters
    ----------
    point : array_like, shape (d,)
    regions : sequence of Region

    Returns
    -------
    int
        Between 0 and ``len(regions)``.

    Examples
    --------
    >>> corners = [[0, 0], [4, 0], [0, 4], [4, 4]]
    >>> region_depth([2.0, 2.0], [Point(c) for c in corners])
    2

    Imprecision costs depth: the line x + y = 4 cuts two of the squares.

    >>> region_depth([2.0, 2.0], [Box(c, 0.5) for c in corners])
    1
    >>> region_depth([9.0, 9.0], [Box(c, 0.5) for c in corners])
    0
    """
    d = common_dimension(regions)
    x = as_finite_vector(point, "point")
    if x.size != d:
        raise DimensionMismatchError(f"point has dimension {x.size}, regions {d}")
    approx = polytope_regions(regions, ball_tolerance)
    sets = batch_of(approx).vertex_sets()
    # the frame of cpih_net.geometry.frame, with the query point as its (trusted) origin
    n = len(sets)
    lower = np.vstack([np.vstack([s.min(axis=0) for s in sets]), x])
    upper = np.vstack([np.vstack([s.max(axis=0) for s in sets]), x])
    _, scale, keep = robust_frames(lower[None], upper[None], resolve_level(n, d, None), own=n)
    del scale
    shifted = [s - x for s, kept in zip(sets, keep[0, :n], strict=True) if kept]
    return _min_closed_count(unit_rows(shifted), d, RELATIVE_DEPTH_TOLERANCE)


def unit_rows(wsets: list[FloatArray]) -> list[FloatArray]:
    """Every nonzero vector scaled to unit length (first by its largest coordinate: no overflow
    or underflow): the depth count only needs the signs of ``u.w``, and the tolerance of its
    sign tests is then relative to each vector, whatever the magnitudes."""
    out = []
    for w in wsets:
        big = np.max(np.abs(w), axis=1, keepdims=True)
        scaled = np.divide(w, big, out=np.zeros_like(w), where=big > 0)
        norms = np.linalg.norm(scaled, axis=1, keepdims=True)
        out.append(np.divide(scaled, norms, out=np.zeros_like(w), where=norms > 0))
    return out


def _min_closed_count(wsets: list[FloatArray], k: int, tol: float,
                      weights: Sequence[int] | np.ndarray | None = None) -> int:
    """``min over u`` of how many sets have every vector ``w`` with ``u.w >= 0``.

    The count is upper semicontinuous in ``u``, so its minimum is attained on an open
    cell of the arrangement of hyperplanes ``u.w = 0``. Every such cell has an extreme
    ray ``q``; next to ``q`` the sets with a vector strictly below are out, those strictly
    above are in, and the rest form the same problem one dimension lower, in ``q``'s
    orthogonal complement. Near-ties are treated as ties, which can only lower the count.
    """
    if not wsets:
        return 0
    weight = np.ones(len(wsets), dtype=np.int64) if weights is None else np.asarray(weights)
    # A vector of length <= tol is a tie for every unit ray here and in every sub-problem (its
    # projections are no longer), so it never excludes its set: drop it, and count a set with
    # nothing else as always in. Same count, far fewer undecided sets (a region at the point).
    active = [w[np.linalg.norm(w, axis=1) > tol] for w in wsets]
    idle = np.array([a.shape[0] == 0 for a in active])
    if idle.any():
        base = int(weight[idle].sum())
        rest = [a for a, gone in zip(active, idle, strict=True) if not gone]
        return base + _min_closed_count(rest, k, tol, weight[~idle])
    wsets = active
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
    signs = rays @ allw.T  # (q, total)
    scaled_tol = tol * np.maximum(norms, 1.0)[None, :]
    neg = signs < -scaled_tol
    tie = ~neg & (signs <= scaled_tol)
    # every set is non-empty and the owners run in blocks: one reduction per block
    starts = np.concatenate([[0], np.cumsum([len(w) for w in wsets])[:-1]])
    has_neg = np.logical_or.reduceat(neg, starts, axis=1)
    has_tie = np.logical_or.reduceat(tie, starts, axis=1)
    always = (~has_neg & ~has_tie).astype(np.int64) @ weight
    undecided = ~has_neg & has_tie
    best = int(weight.sum())
    first = np.zeros(rays.shape[0], dtype=bool)
    first[distinct_rows(rays)[0]] = True
    for qi in np.argsort(always, kind="stable"):
        if not first[qi]:
            continue  # the same bits as a ray already taken: the same sub-problem, same count
        if always[qi] >= best:
            break
        cand = np.nonzero(undecided[qi])[0]
        if cand.size == 0:
            best = min(best, int(always[qi]))
            continue
        q = rays[qi]
        basis = _orthonormal_complement(q)
        sub = [wsets[i][tie[qi, owners == i]] @ basis for i in cand]
        best = min(best, int(always[qi]) + _min_closed_count(sub, k - 1, tol, weight[cand]))
    return best


def tuple_normals_of_directions(normals: FloatArray, k: int) -> FloatArray:
    """Unit vectors orthogonal to every ``k - 1``-subset of ``normals`` (rays of the fan)."""
    m = normals.shape[0]
    if m < k - 1:
        return np.zeros((0, k))
    count = math.comb(m, k - 1)
    idx = np.fromiter(chain.from_iterable(combinations(range(m), k - 1)), dtype=np.intp,
                      count=count * (k - 1)).reshape(count, k - 1)
    rays = _generalised_cross(normals[idx])
    norms = np.linalg.norm(rays, axis=1)
    ok = norms > 1e-12
    return rays[ok] / norms[ok, None]


def _orthonormal_complement(q: FloatArray) -> FloatArray:
    """Orthonormal basis ``(k, k-1)`` of the hyperplane orthogonal to unit vector ``q``."""
    k = q.size
    mat = np.column_stack([q, np.eye(k)])
    basis, _ = np.linalg.qr(mat)
    return basis[:, 1:k]
