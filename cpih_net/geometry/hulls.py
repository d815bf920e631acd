"""Invariant hulls and CPIH safe regions, exactly and in polynomial time.

The published CPIH method intersects the invariant hulls of all ``k``-subsets of an
agent's ``N`` neighbourhood regions. The same set is the *depth region*

    S_t = {p : every closed halfspace through p contains >= t whole regions},
    t = N - k + 1 = ceil(N / (d + 1)),

(``docs/geometry.md`` and :mod:`cpih_net.geometry.depth`), an intersection of
halfspaces ``u.p <= g_t(u)`` over finitely many directions ``u``. We find those
directions and intersect the halfspaces; no subset is ever enumerated.

Routes, chosen per instance:

* **equal shapes** (all points, all boxes of one size, all balls of one radius): the
  region is the Tukey region of the centres eroded by the shape, so the directions
  come from the centres alone; exact, balls included.
* **more than 24 points, boxes or balls of one radius, 2D**: a containing polygon refined
  vertex by vertex with a depth oracle (:mod:`cpih_net.geometry.klevel`), output-sensitive.
* **general, 2D**: the circle of directions is cut into cones in which every region
  has one lowest vertex; inside each cone a per-point angular sweep finds the bends.
* **general, d >= 3**: normals of hyperplanes through ``d`` region vertices.
* inputs whose vertices span a lower-dimensional affine subspace are solved inside it.

Balls of different radii are replaced by circumscribed polytopes: the region returned
is then inside the true one (safe), by at most ``ball_tolerance`` times the radii.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import product

import numpy as np
from numpy.typing import NDArray

from cpih_net.errors import InvalidInputError
from cpih_net.geometry.boxes import point_among_boxes, regions_of_boxes
from cpih_net.geometry.depth import (
    DENSE_PAIRS,
    RegionBatch,
    _min_closed_count,
    axis_directions,
    batch_of,
    default_ball_tolerance,
    level_shifts,
    level_values,
    pair_kink_directions,
    plane_kink_normals,
    polytope_regions,
    resolve_level,
    self_pair_directions,
    tuple_normals,
)
from cpih_net.geometry.frame import FAR, robust_frames
from cpih_net.geometry.klevel import planar_region
from cpih_net.geometry.polytope import RELATIVE_TOLERANCE, ConvexPolytope, _affine_frame
from cpih_net.geometry.regions import (
    Ball,
    Box,
    Point,
    Polytope,
    Region,
    _unit_circumscribed_vertices,
    common_dimension,
    in_frame,
)

__all__ = ["cpih_region", "invariant_hull"]

FloatArray = NDArray[np.float64]


def invariant_hull(regions: Sequence[Region], *, ball_tolerance: float | None = None
                   ) -> ConvexPolytope:
    """The invariant hull: the points inside the convex hull of every possible configuration.

    Parameters
    ----------
    regions : sequence of Region
        Imprecision regions, one per agent, all of the same dimension.
    ball_tolerance : float, optional
        For balls of different radii only: the relative amount by which the stand-in
        polytopes may exceed the balls (the result is then inside the true hull).

    Returns
    -------
    ConvexPolytope
        Possibly empty or lower-dimensional.

    Examples
    --------
    The counterexample to the paper's Theorem: four squares whose triples all have empty
    invariant hulls, while the four together have a quadrilateral of area 3247/777.

    >>> squares = [Box(c, 1.5) for c in ([3, 8], [7, 1], [8, 6], [2, 1])]
    >>> hull = invariant_hull(squares)
    >>> hull.dim, round(hull.volume, 9) == round(3247 / 777, 9)
    (2, True)
    >>> invariant_hull(squares[:3]).is_empty
    True
    """
    return cpih_region(regions, level=1, ball_tolerance=ball_tolerance)


def cpih_region(regions: Sequence[Region], *, level: int | None = None,
                self_index: int | None = None, ball_tolerance: float | None = None
                ) -> ConvexPolytope:
    """The CPIH safe region: the intersection of the invariant hulls of all k-subsets.

    Parameters
    ----------
    regions : sequence of Region
        The ``N`` regions of an agent's neighbourhood, itself included.
    level : int, optional
        Depth level ``t`` (``1 <= t <= N``); default ``ceil(N / (d + 1))``, the paper's
        ``k = floor(dN / (d + 1)) + 1`` via ``t = N - k + 1``.
    self_index : int, optional
        Self-trust: only the k-subsets that contain ``regions[self_index]`` (the agent
        knows it is normal). A point qualifies when every closed halfspace through it
        contains that region or ``t`` of the others. The region is larger and still safe.
    ball_tolerance : float, optional
        See :func:`invariant_hull`.

    Returns
    -------
    ConvexPolytope
        The safe region; empty when no point is safe.

    Examples
    --------
    The paper's setting: six agents in the plane, one of them Byzantine, squares of
    half-width 0.5 around what was observed.

    >>> centres = [[0, 0], [4, 0], [5, 3], [2, 5], [-1, 3], [2, 2]]
    >>> region = cpih_region([Box(c, 0.5) for c in centres])
    >>> region.dim, bool(region.contains([2.0, 2.0]))
    (2, True)
    >>> region.volume < cpih_region([Point(c) for c in centres]).volume
    True
    """
    d = common_dimension(regions)
    items = list(regions)
    n = len(items)
    t = resolve_level(n, d, level)
    own = _resolve_self(self_index, n)
    return _framed_region(items, d, t, own, ball_tolerance)


def _resolve_self(self_index: int | None, n: int) -> int | None:
    if self_index is None:
        return None
    if isinstance(self_index, bool) or not isinstance(self_index, (int, np.integer)):
        raise InvalidInputError(f"self_index must be an integer, got {self_index!r}")
    if not -n <= int(self_index) < n:
        raise InvalidInputError(f"self_index {self_index} is out of range for {n} regions")
    return int(self_index) % n


# ---------------------------------------------------------------------------------------------
# assembly


def _framed_region(regions: list[Region], d: int, t: int, own: int | None,
                   ball_tolerance: float | None, fast: bool = True) -> ConvexPolytope:
    """The safe region, computed in the adversary-independent frame (``cpih_net.geometry.frame``).

    The regions are translated to the frame's origin and divided by its scale, solved with the
    constant tolerance ``RELATIVE_TOLERANCE`` and mapped back. Regions beyond ``FAR`` scales:
    in 1D their ends are clamped (exact); above, each is replaced by a proxy box at ``FAR``
    scales that is inside a halfspace through a point of the region only where the far region
    is too (:func:`_proxies`), so depths can only go down (the result is a subset).
    """
    if fast and d == 2:
        point = _point_among_boxes(regions)
        if point is not None and own in (None, point):
            return _boxes_region(regions, point, t, own is not None)
    lower, upper = _extents(regions)
    origin, scale, keep = robust_frames(lower[None], upper[None], t, own)
    o, s, kept = origin[0], float(scale[0]), keep[0]
    if d == 1:
        # Exact, nothing left out: the region is [t-th smallest upper end, t-th largest lower
        # end], order statistics, which a monotone clamp of the far ends leaves unchanged
        # (at most t - 1 regions lie beyond FAR scales, see cpih_net.geometry.frame).
        local = [_clamped_interval(lower[i, 0], upper[i, 0], float(o[0]), s)
                 for i in range(len(regions))]
        return _depth_region(local, d, t, own, ball_tolerance, RELATIVE_TOLERANCE).mapped(o, s)
    index = np.nonzero(kept)[0].tolist()
    local = in_frame([regions[i] for i in index], o, s)
    own_local = None if own is None else index.index(own)
    clip = None
    if len(index) < len(regions):
        box = _outer_box(lower, upper, t, own)
        if box is None:
            return ConvexPolytope.empty(d, RELATIVE_TOLERANCE * s)
        clip = ((box[0] - o) / s, (box[1] - o) / s)  # the proxies' argument holds inside
        reach = float(np.max(np.abs(np.concatenate(clip))))
        far = np.nonzero(~kept)[0]
        local.extend(_proxies(lower[far], upper[far], o, s, reach))
    if own is None and len(local) < t:
        return ConvexPolytope.empty(d, RELATIVE_TOLERANCE * s)
    region = _depth_region(local, d, t, own_local, ball_tolerance, RELATIVE_TOLERANCE, clip)
    return region.mapped(o, s)


def _outer_box(lower: FloatArray, upper: FloatArray, t: int, own: int | None
               ) -> tuple[FloatArray, FloatArray] | None:
    """A box that contains the safe region (``None``: the region is empty).

    On axis ``j`` the region lies in ``[t-th smallest upper end, t-th largest lower end]``
    (the axis constraints); with self-trust, in ``[min(own, others' t-th), max(...)]``.
    """
    n = lower.shape[0]
    if own is None:
        hi = np.partition(lower, n - t, axis=0)[n - t]
        lo = -np.partition(-upper, n - t, axis=0)[n - t]
    else:
        lo, hi = upper[own].copy(), lower[own].copy()
        if t <= n - 1:
            rest_lo, rest_up = np.delete(lower, own, axis=0), np.delete(upper, own, axis=0)
            hi = np.maximum(hi, np.partition(rest_lo, n - 1 - t, axis=0)[n - 1 - t])
            lo = np.minimum(lo, -np.partition(-rest_up, n - 1 - t, axis=0)[n - 1 - t])
    if np.any(lo > hi):
        return None  # staying put is always safe
    return lo, hi


def _proxies(lower: FloatArray, upper: FloatArray, origin: FloatArray, scale: float,
             reach: float) -> list[Region]:
    """Stand-ins, in the frame, for regions beyond ``FAR`` scales (``lower``/``upper``: their
    extents).

    The safe region lies within ``reach`` (frame units, every coordinate) of the origin. A far
    region with centre ``c`` and circumradius ``r`` at distance ``D = |c - o|`` lies in every
    closed halfspace ``u.x >= u.p`` (unit ``u``, ``p`` within that reach) with
    ``u.w >= theta = (r + sqrt(d) reach scale) / D``, ``w`` the unit vector to ``c``. The proxy,
    a box of half-width ``rho = sqrt(d) reach + P theta`` centred at ``P w`` (``P = FAR``), lies in
    such a halfspace only if ``P u.w >= rho |u|_1 - sqrt(d) reach``, so only if
    ``u.w >= theta``: wherever the proxy counts, the far region does. Regions with
    ``theta >= 1`` would never count and are left out; so is everything when the safe region
    itself reaches beyond ``FAR / 1024`` scales.
    """
    d = lower.shape[1]
    if reach > FAR / 1024:
        return []
    root = math.sqrt(d)
    out: list[Region] = []
    for lo, hi in zip(lower, upper, strict=True):
        # quarter units: no overflow anywhere
        offset = (0.25 * lo + 0.25 * hi) - 0.25 * origin  # (c - o) / 4
        big = float(np.max(np.abs(offset)))
        if big == 0:
            continue
        unit = offset / big
        length = float(np.linalg.norm(unit))
        direction = unit / length
        distance = 4.0 * big * length  # may be inf: then theta is 0
        half = 0.25 * hi - 0.25 * lo
        with np.errstate(over="ignore"):
            radius = float(np.linalg.norm(half)) * 2.0  # half-diagonal
        if radius == math.inf:  # its squares pass the float range, not the half-diagonal
            wide = float(np.max(half))
            radius = 2.0 * wide * float(np.linalg.norm(half / wide))
        theta = (radius + root * reach * scale) / distance * (1 + 1e-9) + 1e-12
        if not theta < 1:
            continue
        half = root * reach * (1 + 1e-9) + FAR * (theta + 1e-9)
        out.append(Box(FAR * direction, half))
    return out


def _extents(regions: list[Region]) -> tuple[FloatArray, FloatArray]:
    """Every region's lowest and highest coordinates, ``(N, d)`` each."""
    lower = np.empty((len(regions), regions[0].dim))
    upper = np.empty_like(lower)
    for i, r in enumerate(regions):
        lower[i], upper[i] = r._bounds()
    return lower, upper


def _clamped_interval(low: float, high: float, origin: float, scale: float) -> Region:
    """The 1D region ``[low, high]`` in the frame, its ends clamped to ``[-2 FAR, 2 FAR]``."""
    ends = np.clip((np.array([low, high]) - origin) / scale, -2 * FAR, 2 * FAR)
    if ends[0] == ends[1]:
        return Point(ends[:1])
    return Box(0.5 * ends[:1] + 0.5 * ends[1:], 0.5 * ends[1:] - 0.5 * ends[:1])


def _depth_region(regions: list[Region], d: int, t: int, own: int | None,
                  ball_tolerance: float | None, tol: float,
                  clip: tuple[FloatArray, FloatArray] | None = None) -> ConvexPolytope:
    """The safe region of regions already in a unit frame, with the absolute tolerance ``tol``,
    intersected with the box ``clip`` when given."""
    shape = _common_shape(regions)
    if shape is not None:
        approx = regions
    elif d >= 3 and _too_many_tuples(regions, d, ball_tolerance):
        approx = [_bounding_box(r) for r in regions]
    else:
        approx = polytope_regions(regions, ball_tolerance)
    batch = batch_of(approx)
    scale = 1.0  # the frame's unit

    flat = None if clip is not None else _flat_frame(batch, tol)
    if flat is not None:
        return _solve_in_subspace(approx, flat, d, t, own, tol)

    if d == 2 and batch.n > DENSE_PAIRS and not batch.polytopes:
        # points, boxes, balls of one radius: output-sensitive refinement (klevel.py)
        planar = planar_region(batch.centers, batch.half, batch.radii, shape, t, own, tol, clip)
        if planar is not None:
            return planar
    if shape is not None:
        centres = batch.centers
        if d == 2 and centres.shape[0] > DENSE_PAIRS:
            directions = _equal_shape_directions_2d(centres, t, own, scale)
        elif d == 1:
            directions = axis_directions(1)
        elif _sweepable(centres):
            directions, values = _equal_shape_directions_3d(centres, batch, t, own, tol)
            if values is not None:
                return _finished(_intersect(directions, batch, t, own, tol, clip, values),
                                 approx, ball_tolerance, t, own, tol)
        else:
            directions = _tuple_directions(centres, batch_of([Point(c) for c in centres]), t, own, tol)
    elif not batch.polytopes:
        directions = _box_directions(batch, t, own, tol, scale)
    else:
        vertices = np.vstack(batch.vertex_sets())
        if d == 2 and vertices.shape[0] > 3 * DENSE_PAIRS:
            directions = _cone_directions_2d(batch, t, own, scale)
        else:
            directions = _tuple_directions(vertices, batch, t, own, tol)
    region = _intersect(directions, batch, t, own, tol, clip)
    return _finished(region, approx, ball_tolerance, t, own, tol)


def _finished(region: ConvexPolytope, approx: list[Region], ball_tolerance: float | None, t: int,
              own: int | None, tol: float) -> ConvexPolytope:
    """A lower-dimensional result in d >= 3 checked by :func:`_verified`."""
    d = region.ambient_dim
    if d >= 3 and 0 <= region.dim < d:
        sets = batch_of(polytope_regions(approx, ball_tolerance)).vertex_sets()
        region = _verified(region, sets, t, own, tol)
    return region


#: Beyond this many d-tuples of vertices (d >= 3), polytope and ball regions are replaced by
#: their bounding boxes: a larger region only shrinks the safe region, so the result stays safe,
#: and boxes go orthant by orthant in polynomial time with a small constant.
MAX_TUPLES = 2_000_000


def _too_many_tuples(regions: list[Region], d: int, ball_tolerance: float | None) -> bool:
    """Whether the stand-ins of :func:`polytope_regions` hold a polytope and more than
    ``MAX_TUPLES`` d-tuples of vertices (counted without building them)."""
    count = 0
    polytopes = False
    for r in regions:
        tol = default_ball_tolerance(d) if ball_tolerance is None else float(ball_tolerance)
        if isinstance(r, Ball) and r.radius > 0:
            count += int(_unit_circumscribed_vertices(d, tol).shape[0])
            polytopes = True
            continue
        v = r.vertices
        if v is None:  # another curved region: its circumscribed polytope stands in
            v = r.circumscribed(tol).vertices
            polytopes = True
        count += 1 if v is None else int(v.shape[0])
        polytopes = polytopes or isinstance(r, Polytope)
    return polytopes and math.comb(count, d) > MAX_TUPLES


def _bounding_box(region: Region) -> Region:
    """The smallest axis-aligned box containing ``region`` (points and boxes unchanged)."""
    if isinstance(region, (Point, Box)):
        return region
    if isinstance(region, Ball):
        return Box(region.center, region.radius)
    lo, hi = region._bounds()
    return Box(0.5 * (lo + hi), 0.5 * (hi - lo))


def _box_directions(batch: RegionBatch, t: int, own: int | None, tol: float, scale: float
                    ) -> FloatArray:
    """Candidate directions for points and boxes of any sizes, orthant by orthant.

    For ``u`` in the open orthant with signs ``s``, box ``i`` has the single lowest vertex
    ``c_i - s * h_i``; a facet normal there is normal to ``d`` such vertices on the level.
    A facet normal on a coordinate hyperplane ``u_j = 0`` belongs to the same problem with
    coordinate ``j`` dropped (the boxes project to boxes), solved one dimension down.
    """
    d = batch.d
    if d == 1:
        return axis_directions(1)
    if d == 2:
        vertices = np.vstack(batch.vertex_sets())
        if vertices.shape[0] > 3 * DENSE_PAIRS:
            return _cone_directions_2d(batch, t, own, scale)
        return _tuple_directions(vertices, batch, t, own, tol)
    out = [axis_directions(d)]
    for signs in product((-1.0, 1.0), repeat=d):
        lowest = batch.centers - np.asarray(signs) * batch.half
        if _sweepable(lowest):
            # in the closed orthant every box's lowest point is this corner: the level there
            # is the level of the corners, and the plane sweep finds its bends
            u, first = plane_kink_normals(lowest, t, own)
        else:
            normals, first = tuple_normals(lowest)
            u = np.vstack([normals, -normals])
            first = np.concatenate([first, first])
        if u.size == 0:
            continue
        inside = np.all(u * np.asarray(signs) >= -1e-12, axis=1)
        u, first = u[inside], first[inside]
        level = level_values(u, batch, t, own)
        gap = np.abs(np.einsum("ij,ij->i", u, lowest[first]) - level)
        out.append(u[gap <= 1e3 * tol])
    for j in range(d):
        rest = [k for k in range(d) if k != j]
        face = RegionBatch(batch.centers[:, rest], batch.half[:, rest], batch.radii, ())
        sub = _box_directions(face, t, own, tol, scale)
        lifted = np.zeros((sub.shape[0], d))
        lifted[:, rest] = sub
        out.append(lifted)
    return np.vstack(out)


def _point_among_boxes(regions: list[Region]) -> int | None:
    """The index of the one Point when every other region is a box of one size (> 0)."""
    points = [i for i, r in enumerate(regions) if isinstance(r, Point)]
    if len(points) != 1 or not all(isinstance(r, Box | Point) for r in regions):
        return None
    half = [r.half_widths if isinstance(r, Box) else np.zeros_like(r.center) for r in regions]
    return points[0] if point_among_boxes(np.array(half)[None], [points[0]]) else None


def _boxes_region(regions: list[Region], point: int, t: int, self_trust: bool) -> ConvexPolytope:
    """The fast route; the point is trusted (the frame's origin) only with self-trust."""
    centres = np.array([r.center for i, r in enumerate(regions) if i != point])
    half = next(r for r in regions if isinstance(r, Box)).half_widths
    return regions_of_boxes(regions[point].center[None, :], centres[None, :, :], half[None, :],
                            t, self_trust, trusted=self_trust)[0]


def general_ring(x: FloatArray, c: FloatArray, h: FloatArray, t: int, self_trust: bool
                 ) -> FloatArray:
    """One agent of the point-among-boxes route by the general route (for far boxes):
    the ring of vertices, counter-clockwise (zero rows if empty)."""
    regions: list[Region] = [Point(x)] + [Box(ci, h) for ci in c]
    region = _framed_region(regions, 2, t, 0 if self_trust else None, None, fast=False)
    return np.asarray(region.vertices).reshape(-1, 2)


def _common_shape(regions: list[Region]) -> str | None:
    """``"point"``, ``"box"`` or ``"ball"`` when all regions are translates of one shape."""
    if all(isinstance(r, Point) for r in regions):
        return "point"
    boxes = [r for r in regions if isinstance(r, Box)]
    if len(boxes) == len(regions):
        half = np.array([r.half_widths for r in boxes])
        if np.all(half == half[0]):
            return "box"
    balls = [r for r in regions if isinstance(r, Ball)]
    if len(balls) == len(regions) and all(r.radius == balls[0].radius for r in balls):
        return "ball"
    return None


def _intersect(directions: FloatArray, batch: RegionBatch, t: int, own: int | None,
               tol: float, clip: tuple[FloatArray, FloatArray] | None = None,
               values: FloatArray | None = None) -> ConvexPolytope:
    """The halfspaces of the axes and ``directions`` at the level (``values``: already
    computed, ``level_values`` of the axes followed by the directions)."""
    d = batch.d
    axes = axis_directions(d)
    u = np.vstack([axes, directions]) if directions.size else axes
    if values is None:
        values = level_values(u, batch, t, own)
    if clip is not None:
        values[:d] = np.minimum(values[:d], clip[1])
        values[d:2 * d] = np.minimum(values[d:2 * d], -clip[0])
    hi, lo = values[:d], -values[d:2 * d]
    if np.any(lo > hi + 4 * tol):
        return ConvexPolytope.empty(d, tol)
    bounds = (lo, np.maximum(hi, lo))
    if d >= 3 and u.shape[0] > MANY_HALFSPACES:
        return _intersect_by_rounds(u, values, tol, bounds)
    return ConvexPolytope.from_halfspaces(u, values, tol=tol, bounds=bounds)


#: Above this many halfspaces (d >= 3) they are intersected in rounds of the violated ones.
MANY_HALFSPACES = 4_000


def _intersect_by_rounds(u: FloatArray, values: FloatArray, tol: float,
                         bounds: tuple[FloatArray, FloatArray]) -> ConvexPolytope:
    """``{x : u x <= values}`` (unit rows, the first ``2d`` the axes) by constraint generation.

    Start from the axes and the rows nearest the box centre; intersect; add, for every vertex
    of the result, the row it violates most if by more than ``tol``; repeat. Each result contains the full
    intersection (it has fewer constraints) and the last one's vertices satisfy every row
    to within ``tol``: it is the full intersection, with the contract of
    :meth:`ConvexPolytope.from_halfspaces`. Most level directions of a large neighbourhood
    are redundant; this keeps the linear program and qhull to the few hundred that are not.

    Each result lies in the one before, so a row that every vertex satisfies with room to
    spare (``_ROOM``) stays satisfied: later rounds look at the other rows only, and the last
    result is checked against every row (a row that still fails goes back into the rounds).
    """
    d = u.shape[1]
    centre = 0.5 * (bounds[0] + bounds[1])
    margin = values - u @ centre
    chosen = np.zeros(u.shape[0], dtype=bool)
    chosen[:2 * d] = True
    chosen[np.argsort(margin, kind="stable")[:256]] = True
    every = np.arange(u.shape[0])
    live = every
    room = _ROOM * max(1.0, float(np.max(np.abs(np.concatenate(bounds)))))
    while True:
        rows = np.nonzero(chosen)[0]
        region = ConvexPolytope.from_halfspaces(u[rows], values[rows], tol=tol, bounds=bounds)
        if region.is_empty:
            return region
        worst, most, closest = _most_violated(region.vertices, u[live], values[live])
        cut = live[worst[most > tol]]
        if cut.size == 0 and live.size < every.size:  # the last result: every row
            worst, most, closest = _most_violated(region.vertices, u, values)
            live = every
            cut = worst[most > tol]
        if cut.size == 0:
            return region
        if chosen[cut].all():
            # rows already intersected and still exceeded (by rounding, or a flat result's
            # own limits): another round would be this one again, forever; the intersection
            # of every row has the contract
            return ConvexPolytope.from_halfspaces(u, values, tol=tol, bounds=bounds)
        chosen[cut] = True
        live = live[closest > -room]


#: A row of :func:`_intersect_by_rounds` that every vertex satisfies by more than this (frame
#: units, times the largest bound when above 1) is left out of the following rounds.
_ROOM = 1e-3


def _most_violated(points: FloatArray, u: FloatArray, values: FloatArray
                   ) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
    """Per point, the row of ``u x <= values`` it violates most and by how much; per row, the
    largest excess over the points (chunked)."""
    worst = np.zeros(points.shape[0], dtype=np.intp)
    most = np.full(points.shape[0], -np.inf)
    closest = np.empty(u.shape[0])
    step = max(1, 1_000_000 // max(points.shape[0], 1))
    for start in range(0, u.shape[0], step):
        excess = points @ u[start:start + step].T - values[start:start + step]
        arg = np.argmax(excess, axis=1)
        best = excess[np.arange(arg.size), arg]
        better = best > most
        worst[better], most[better] = arg[better] + start, best[better]
        closest[start:start + step] = np.max(excess, axis=0)
    return worst, most, closest


def _equal_shape_directions_2d(centres: FloatArray, t: int, own: int | None,
                               scale: float) -> FloatArray:
    if own is None:
        return pair_kink_directions(centres, t, scale)
    others = np.delete(centres, own, axis=0)
    return np.vstack([pair_kink_directions(others, t, scale),
                      self_pair_directions(centres[own], others)])


def _cone_directions_2d(batch: RegionBatch, t: int, own: int | None, scale: float
                        ) -> FloatArray:
    """Bends of ``g_t`` cone by cone, where each region has a single lowest vertex."""
    critical = [0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi]
    for _, verts in batch.polytopes:
        critical.extend(_inward_normal_angles(verts))
    angles = np.unique(np.round(np.mod(critical, 2 * math.pi), 12))
    out = [np.column_stack([np.cos(angles), np.sin(angles)])]
    sets = batch.vertex_sets()
    for lo, hi in zip(angles, np.append(angles[1:], angles[0] + 2 * math.pi), strict=True):
        mid = 0.5 * (lo + hi)
        u = np.array([math.cos(mid), math.sin(mid)])
        lowest = np.array([s[np.argmin(s @ u)] for s in sets])
        cone = (float(lo), float(hi))
        if own is None:
            out.append(pair_kink_directions(lowest, t, scale, cone))
        else:
            others = np.delete(lowest, own, axis=0)
            out.append(pair_kink_directions(others, t, scale, cone))
            out.append(self_pair_directions(lowest[own], others, cone))
    return np.vstack(out)


def _inward_normal_angles(verts: FloatArray) -> list[float]:
    if verts.shape[0] < 2:
        return []
    centre = verts.mean(axis=0)
    order = np.argsort(np.arctan2(verts[:, 1] - centre[1], verts[:, 0] - centre[0]))
    ring = verts[order]
    edges = np.roll(ring, -1, axis=0) - ring
    # Counter-clockwise ring: the inward normal of edge e is (-e_y, e_x).
    return list(np.arctan2(edges[:, 0], -edges[:, 1]))


def _equal_shape_directions_3d(centres: FloatArray, batch: RegionBatch, t: int, own: int | None,
                               tol: float) -> tuple[FloatArray, FloatArray | None]:
    """:func:`_tuple_directions` of the centres by the plane sweep, and with them, when the level
    filter keeps every normal (as it nearly always does), the values of :func:`_intersect`.

    The level of the translates is the centres' level shifted (:func:`level_values`), and the
    centres' level is what the filter computes: computed once, on the axes and the normals in
    the order and chunks of :func:`_intersect`, it has the same bits.
    """
    u, first = plane_kink_normals(centres, t, own)
    if u.size == 0:
        return u, None
    d = centres.shape[1]
    rows = np.vstack([axis_directions(d), u])
    level = level_values(rows, batch_of([Point(c) for c in centres]), t, own)
    gap = np.abs(np.einsum("ij,ij->i", u, centres[first]) - level[2 * d:])
    keep = gap <= 1e3 * tol
    if not keep.all():
        return u[keep], None
    return u, level - level_shifts(rows, batch)


def _tuple_directions(generators: FloatArray, probe: RegionBatch, t: int, own: int | None,
                      tol: float) -> FloatArray:
    """Normals of hyperplanes through ``d`` generators, kept where they can bend the level.

    At a bend, the ``d`` generators of the hyperplane all lie on the level, so the first
    one attains it; the test is loose, so rounding only ever keeps extra directions.
    """
    if _sweepable(generators) and _is_point_batch(probe, generators):
        u, first = plane_kink_normals(generators, t, own)
    else:
        normals, first = tuple_normals(generators)
        if normals.size == 0:
            return normals
        u = np.vstack([normals, -normals])
        first = np.concatenate([first, first])
    level = level_values(u, probe, t, own)
    gap = np.abs(np.einsum("ij,ij->i", u, generators[first]) - level)
    return u[gap <= 1e3 * tol]


#: From this many generators on (d = 3), bends are found by the plane sweep of
#: :func:`~cpih_net.geometry.depth.plane_kink_normals` (``O(n^3 log n)``) instead of evaluating
#: the level at every triple (``O(n^4)``); below it the triples are cheap.
SWEEP_FROM = 25


def _sweepable(generators: FloatArray) -> bool:
    return generators.shape[1] == 3 and generators.shape[0] >= SWEEP_FROM


def _is_point_batch(probe: RegionBatch, generators: FloatArray) -> bool:
    """Whether ``probe`` is exactly the points ``generators`` (the level of the points)."""
    return (not probe.polytopes and not np.any(probe.half) and not np.any(probe.radii)
            and probe.centers.shape == generators.shape
            and bool(np.array_equal(probe.centers, generators)))


def _flat_frame(batch: RegionBatch, tol: float) -> tuple[FloatArray, FloatArray] | None:
    """The affine hull of all regions when it is lower-dimensional, else ``None``."""
    if np.any(batch.radii > 0) or np.any(np.all(batch.half > 0, axis=1)):
        return None  # some region is full-dimensional
    points = np.vstack(batch.vertex_sets())
    origin, basis = _affine_frame(points, tol)
    return (origin, basis) if basis.shape[1] < batch.d else None


def _solve_in_subspace(regions: list[Region], frame: tuple[FloatArray, FloatArray], d: int,
                       t: int, own: int | None, tol: float) -> ConvexPolytope:
    origin, basis = frame
    k = basis.shape[1]
    if k == 0:
        return ConvexPolytope.from_vertices(origin.reshape(1, d), tol=tol)
    local: list[Region] = []
    for r in regions:
        verts = r.vertices
        assert verts is not None
        y = (verts - origin) @ basis
        local.append(Point(y[0]) if y.shape[0] == 1 else Polytope(y))
    sub = _depth_region(local, k, t, own, None, tol)
    if sub.is_empty:
        return ConvexPolytope.empty(d, tol)
    return ConvexPolytope.from_vertices(origin + sub.vertices @ basis.T, tol=tol)


def _verified(region: ConvexPolytope, sets: list[FloatArray], t: int, own: int | None,
              tol: float) -> ConvexPolytope:
    """Keep a lower-dimensional result in d >= 3 only if every vertex has the depth required.

    The hyperplane normals are provably complete for full-dimensional results; for a flat
    one we check its vertices against the exact depth and return the empty region (staying
    put is always safe) when one falls short.
    """
    d = region.ambient_dim
    weights = [1] * len(sets)
    if own is not None:
        weights[own] = t
    for v in region.vertices:
        shifted = [s - v for s in sets]  # frame units: bounded, and tol is the frame's
        # regions at the vertex (to tol) are in every closed halfspace through it: when they
        # alone weigh t (the own point with self-trust) the depth is there without a search
        at = sum(wt for s, wt in zip(shifted, weights, strict=True)
                 if float(np.max(np.linalg.norm(s, axis=1))) <= tol)
        if at >= t:
            continue
        if _min_closed_count(shifted, d, tol, weights) < t:
            return ConvexPolytope.empty(d, tol)
    return region
