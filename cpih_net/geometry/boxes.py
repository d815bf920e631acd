"""The planar safe region of one exact point among translates of one box, from arrays.

This is the shape of every CPIH step in the paper's setting: an agent knows its own state
``x`` exactly (a :class:`~cpih_net.geometry.Point`) and sees each of its ``M`` neighbours
inside a box of the same half-widths ``h`` around what it observed, ``c_j + [-h, h]``.
:func:`cpih_region_of_boxes` computes the same region as the general route of
:func:`~cpih_net.geometry.cpih_region` (which hands such inputs over to this module), exactly,
from plain arrays, for a whole batch of agents at once, with far fewer candidate directions.

Why the candidate set is complete. Inside an open quadrant of directions with signs ``s``,
box ``j`` has the single lowest vertex ``c_j - s*h`` and the point has ``x``, so
``g_t(u) = t-th largest of u.(lowest vertices)`` bends only where two lowest vertices tie at
the t-th place. Two boxes tie along the normal of ``c_j - c_k`` (the shift ``s*h`` is common
to both); the point and box ``j`` along the normal of ``x - c_j + s*h``; at the quadrant
borders (the axes) the lowest vertices change. So the axes, the normals of the lines through
``x`` and a box corner (kept in the quadrant where that corner is the lowest), and the normals
of the lines through two centres that can sit at the t-th place are all the bends there are.

A box pair ties at the t-th place among all ``M + 1`` values only if, among the centres
alone, at most ``t - 1`` lie strictly above its line and at least ``t - 1`` on or above
(the point adds at most one); with self-trust the others' own t-th level is what bends. For
many neighbours one angular sweep over the centres applies that window
(:func:`~cpih_net.geometry.depth.pair_kink_directions`); for a few, every pair is kept.

For many neighbours the region is first cut by the cheap directions alone (the axes, the
point's lines and a fan of fixed directions): every direction gives a valid constraint, so
when that intersection is already empty the safe region is empty, exactly, and the sweep is
skipped. Empty safe regions are common: plain CPIH has one in most steps once the agents have
gathered.

For a few neighbours (up to 8) every pair's normals and every line through the point and a
box corner are candidates; a candidate whose generating pair does not sit at the level there is
not a bend and is dropped before clipping. From 9 to 24 neighbours only the pairs that can sit
at the level are evaluated (a count against a band twice the tie filter's: the same region),
with the point's lines kept in their own quadrants; before that filter, an agent whose region
the axes or a fan of fixed opposite directions already certify empty (``g(w) + g(-w)`` far below
the clip's tolerances, :func:`_certified_empty`) gets the empty ring the filtered route would
give it. Two opposite candidates whose constraints leave no room between them certify an
empty region at once, with no clipping. For the update rule (and
only there, ``snap=True``), a region that contains the own state and whose constraints tight
there surround it (no angular gap of ``pi - 0.01``) lies within ``SNAP`` tolerances of it and
is taken as that point: the agent stays, as it would up to ``1e-6`` of the coordinates' scale.

The halfplanes are intersected by clipping every agent's polygon at once (always by its most
violated halfplane), and every value is computed elementwise, so an agent's region does not
depend on which other agents share its batch: one agent alone (a distributed agent process)
and the same agent in a simulator's batch get the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError
from cpih_net.geometry.depth import DENSE_PAIRS, pair_kink_directions, resolve_level
from cpih_net.geometry.frame import _FLOOR as _SCALE_FLOOR
from cpih_net.geometry.frame import _TINY as _SCALE_TINY
from cpih_net.geometry.frame import FAR, robust_frames
from cpih_net.geometry.polytope import RELATIVE_TOLERANCE, ConvexPolytope
from cpih_net.geometry.regions import as_finite_points, as_finite_vector
from cpih_net.geometry.rings import SLOTS, clip_rings, inscribed_centres

__all__ = ["BoxFrames", "cpih_region_of_boxes", "cpih_regions_of_boxes", "frames_of_boxes",
           "point_among_boxes"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Fixed directions of the cheap first cut for many neighbours (a fan: emptiness shows early).
FAN = 256

_QUADRANTS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
_AXES = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


def point_among_boxes(half_widths: ArrayLike, point: ArrayLike) -> bool:
    """Whether every agent of a batch has the boxes route's regions: its own a point, every
    other one a box, all of one shape with positive half-widths. The one dispatcher of that
    route (the geometry's :func:`~cpih_net.geometry.cpih_region` and the simulator's step).

    Parameters
    ----------
    half_widths : array_like, shape (B, m) or (B, m, d)
        Each region's half-widths (a scalar per region for square boxes); row ``point[b]`` of
        agent ``b`` (its own region) is not read.
    point : array_like of int, shape (B,)

    Examples
    --------
    >>> point_among_boxes([[0.0, 0.5, 0.5]], [0]), point_among_boxes([[0.0, 0.5, 0.4]], [0])
    (True, False)
    """
    half = np.asarray(half_widths, dtype=np.float64)
    at = np.asarray(point, dtype=np.intp).reshape(-1)
    if half.ndim < 2 or half.shape[0] == 0 or half.shape[1] < 2 or at.shape != half.shape[:1]:
        return False
    rows = np.arange(half.shape[0])
    # every agent's own entry replaced by a neighbour's: then all entries must be one
    # positive shape per row
    peers = half.copy()
    peers[rows, at] = half[rows, (at + 1) % half.shape[1]]
    return bool((peers > 0).all() and (peers == peers[:, :1]).all())


def cpih_region_of_boxes(own: ArrayLike, centres: ArrayLike, half_widths: ArrayLike | float, *,
                         level: int | None = None, self_trust: bool = False) -> ConvexPolytope:
    """The CPIH safe region of an exact point and boxes of common half-widths, in the plane.

    Parameters
    ----------
    own : array_like, shape (2,)
        The agent's exact state (a point region).
    centres : array_like, shape (M, 2)
        The centres of the neighbours' boxes (what the agent observed).
    half_widths : float or array_like, shape (2,)
        The boxes' common half-widths, all positive.
    level : int, optional
        Depth level ``t`` among the ``M + 1`` regions; default ``ceil((M + 1) / 3)``.
    self_trust : bool
        Only the subsets that contain the point (see :func:`~cpih_net.geometry.cpih_region`).

    Returns
    -------
    ConvexPolytope
        The same region as :func:`~cpih_net.geometry.cpih_region` on the region objects.

    Examples
    --------
    >>> from cpih_net.geometry import Point, Polytope, cpih_region
    >>> centres = [[4, 0], [5, 3], [2, 5], [-1, 3], [2, 2]]
    >>> fast = cpih_region_of_boxes([0, 0], centres, 0.5, self_trust=True)
    >>> square = [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]
    >>> general = cpih_region([Point([0, 0])] + [Polytope(c + np.array(square)) for c in centres],
    ...                       self_index=0)
    >>> fast.hausdorff_distance(general) < 1e-12
    True
    """
    x = as_finite_vector(own, "own")
    c = np.asarray(centres, dtype=np.float64)
    c = c.reshape(0, 2) if c.size == 0 else as_finite_points(c, "centres")
    if x.size != 2 or c.ndim != 2 or c.shape[1] != 2:
        raise DimensionMismatchError(f"expected planar inputs, got own {x.shape} and centres "
                                     f"{c.shape}")
    h = _half_widths(half_widths, 1)
    t = resolve_level(c.shape[0] + 1, 2, level)
    return cpih_regions_of_boxes(x[None, :], c[None, :, :], h, level=t, self_trust=self_trust)[0]


def cpih_regions_of_boxes(own: ArrayLike, centres: ArrayLike, half_widths: ArrayLike | float, *,
                          level: int | None = None, self_trust: bool = False
                          ) -> list[ConvexPolytope]:
    """:func:`cpih_region_of_boxes` for a batch of agents with ``M`` neighbours each.

    Parameters
    ----------
    own : array_like, shape (B, 2)
    centres : array_like, shape (B, M, 2)
    half_widths : float or array_like, shape (2,) or (B, 2)
        Per agent, its neighbours' common half-widths.
    level, self_trust
        As for :func:`cpih_region_of_boxes` (one level for the batch).

    Returns
    -------
    list of ConvexPolytope
        Agent ``b``'s region, the same bits as alone.

    Examples
    --------
    Two of the paper's six agents, each seeing the other five in squares of half-width 0.5:

    >>> own = np.array([[2.0, 2.0], [4.0, 0.0]])
    >>> centres = np.array([[[4, 0], [5, 3], [2, 5], [-1, 3], [0, 0]],
    ...                     [[0, 0], [5, 3], [2, 5], [-1, 3], [2, 2]]], dtype=float)
    >>> [(r.dim, bool(r.contains([2.0, 2.0]))) for r in cpih_regions_of_boxes(own, centres, 0.5)]
    [(2, True), (2, True)]
    """
    x = np.asarray(own, dtype=np.float64)
    c = np.asarray(centres, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2 or c.ndim != 3 or c.shape[0] != x.shape[0] or c.shape[2] != 2:
        raise DimensionMismatchError(f"expected own (B, 2) and centres (B, M, 2), got {x.shape} "
                                     f"and {c.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(c))):
        raise InvalidInputError("own states and centres must be finite")
    h = _half_widths(half_widths, x.shape[0])
    t = resolve_level(c.shape[1] + 1, 2, level)
    return regions_of_boxes(x, c, h, t, self_trust)


def _half_widths(value: ArrayLike | float, batch: int) -> FloatArray:
    h = np.asarray(value, dtype=np.float64)
    if h.ndim == 0:
        h = np.full((batch, 2), float(h))
    elif h.shape == (2,):
        h = np.broadcast_to(h, (batch, 2)).copy()
    elif h.shape != (batch, 2):
        raise DimensionMismatchError(f"half_widths must be a number, (2,) or ({batch}, 2), "
                                     f"got shape {h.shape}")
    if not (np.all(np.isfinite(h)) and np.all(h > 0)):
        raise InvalidInputError(f"half_widths must be positive and finite, got {value!r}")
    return h


# ---------------------------------------------------------------------------------------------
# the batch pipeline on validated arrays


@dataclass(frozen=True, eq=False)
class BoxFrames:
    """Each agent's adversary-independent frame (:mod:`cpih_net.geometry.frame`).

    Attributes
    ----------
    origin : ndarray, shape (B, 2)
        The own state (trusted), else a point of the honest range.
    scale : ndarray, shape (B,)
        A power of two no larger than twice the honest spread.
    keep : ndarray of bool, shape (B, M + 1)
        Column 0 the point, then the boxes: the regions within ``FAR`` scales of the origin.
    """

    origin: FloatArray
    scale: FloatArray
    keep: BoolArray

    @property
    def tol(self) -> FloatArray:
        """Each agent's absolute tolerance: ``RELATIVE_TOLERANCE`` times its scale."""
        return np.asarray(RELATIVE_TOLERANCE * self.scale)


def frames_of_boxes(x: FloatArray, c: FloatArray, h: FloatArray, t: int, trusted: bool = True
                    ) -> BoxFrames:
    """The frames of a batch: ``x (B, 2)`` the agents' points (their own states when
    ``trusted``), ``c (B, M, 2)`` the centres, ``h (B, 2)`` the half-widths, level ``t``."""
    if not trusted:
        batch, m = c.shape[0], c.shape[1]
        lower, upper = np.empty((batch, m + 1, 2)), np.empty((batch, m + 1, 2))
        lower[:, 0], upper[:, 0] = x, x
        np.subtract(c, h[:, None, :], out=lower[:, 1:])
        np.add(c, h[:, None, :], out=upper[:, 1:])
        origin, scale, keep = robust_frames(lower, upper, t, None)
        return BoxFrames(origin, scale, keep)
    return _trusted_frames(x, c, h, t)


def _trusted_frames(x: FloatArray, c: FloatArray, h: FloatArray, t: int) -> BoxFrames:
    """:func:`~cpih_net.geometry.frame.robust_frames` for a trusted point among boxes of one
    size, the same quantities with fewer operations (the simulator's hot path): the windows
    of ``N - t + 1`` centres that contain ``x``, the ``t``-th largest width (``2 max(h)`` unless
    ``t`` exceeds the boxes), origin ``x``."""
    batch, m = c.shape[0], c.shape[1]
    n, q = m + 1, m + 2 - t
    half = np.empty((batch, n, 2))  # quarter units: no difference overflows
    np.multiply(x, 0.25, out=half[:, 0])
    np.multiply(c, 0.25, out=half[:, 1:])
    ordered = np.sort(half, axis=1)
    first, last = ordered[:, :n - q + 1], ordered[:, q - 1:]
    mine = half[:, :1]
    spans = np.where((first <= mine) & (last >= mine), last - first, np.inf)
    scale = 4.0 * np.minimum(spans.min(axis=1).max(axis=1), 2.0**1000)
    if t <= m:
        scale = np.maximum(scale, 2.0 * h.max(axis=1))
    scale = np.maximum(scale, np.maximum(_SCALE_FLOOR * np.abs(x).max(axis=1), _SCALE_TINY))
    scale = np.ldexp(1.0, np.frexp(scale)[1])
    reach = np.abs(half[:, 1:] - mine).max(axis=2) + 0.25 * h.max(axis=1)[:, None]
    keep = np.ones((batch, n), dtype=bool)
    keep[:, 1:] = reach <= (0.25 * FAR) * scale[:, None]
    return BoxFrames(x.copy(), scale, keep)


def tolerances_of_boxes(x: FloatArray, c: FloatArray, h: FloatArray, t: int | None = None
                        ) -> FloatArray:
    """Each agent's absolute tolerance: ``1e-9`` times its adversary-independent scale."""
    level = resolve_level(c.shape[1] + 1, 2, t)
    return frames_of_boxes(x, c, h, level).tol


def regions_of_boxes(x: FloatArray, c: FloatArray, h: FloatArray, t: int, self_trust: bool,
                     trusted: bool = True) -> list[ConvexPolytope]:
    """The safe regions of a batch on validated arrays: ``x (B, 2)``, ``c (B, M, 2)``,
    ``h (B, 2)`` positive, ``1 <= t <= M + 1`` (the simulator's hot path). ``trusted``: the
    points are the agents' own states (always with ``self_trust``)."""
    frames = frames_of_boxes(x, c, h, t, trusted or self_trust)
    rings = rings_of_boxes(x, c, h, t, self_trust, frames)
    tol = frames.tol
    return [ConvexPolytope.polygon(ring, float(tol[b])) if ring.shape[0]
            else ConvexPolytope.empty(2, float(tol[b])) for b, ring in enumerate(rings)]


def rings_of_boxes(x: FloatArray, c: FloatArray, h: FloatArray, t: int, self_trust: bool,
                   frames: BoxFrames | None = None, snap: bool = False) -> list[FloatArray]:
    """Each agent's safe region as a counter-clockwise ring of vertices (zero rows if empty).

    Computed in each agent's frame (``frames``, by default :func:`frames_of_boxes` with the
    points trusted): translated to the origin, divided by the scale, one constant tolerance;
    the rings are mapped back. An agent with a box beyond ``FAR`` scales goes through the
    general route instead, where far regions are replaced by safe proxies.

    With ``snap``, a region that contains the agent's own state and provably lies within
    ``SNAP`` tolerances of it is returned as that one point without being clipped (the
    simulator's rule: moving by less than that is below the model's resolution, and the
    point is safe). Without it the region is exact.
    """
    if frames is None:
        frames = frames_of_boxes(x, c, h, t)
    far: BoolArray = ~np.asarray(frames.keep.all(axis=1))
    if far.any():
        # an agent with a region beyond FAR scales takes the general route (proxies, see
        # cpih_net.geometry.hulls); the others stay together: the same bits either way
        from cpih_net.geometry.hulls import general_ring

        mixed = [general_ring(x[b], c[b], h[b], t, self_trust) if far[b] else np.zeros((0, 2))
                 for b in range(x.shape[0])]
        near = np.nonzero(~far)[0]
        if near.size:
            sub = BoxFrames(frames.origin[near], frames.scale[near], frames.keep[near])
            for k, ring in zip(near.tolist(), rings_of_boxes(x[near], c[near], h[near], t,
                                                             self_trust, sub, snap), strict=True):
                mixed[k] = ring
        return mixed
    origin, scale = frames.origin, frames.scale
    s = scale[:, None]
    xl = (x - origin) / s
    cl = (c - origin[:, None, :]) / s[:, :, None]
    hl = h / s
    tol = np.full(x.shape[0], RELATIVE_TOLERANCE)
    rings, settled = _local_rings(xl, cl, hl, t, self_trust, tol, snap, None)
    out = []
    for b, ring in enumerate(rings):
        if settled[b]:
            out.append(x[b:b + 1].copy())
        elif ring.shape[0]:
            out.append(origin[b] + scale[b] * ring)
        else:
            out.append(ring)
    return out


def _local_rings(x: FloatArray, c: FloatArray, h: FloatArray, t: int, self_trust: bool,
                 tol: FloatArray, snap: bool, drop: BoolArray | None
                 ) -> tuple[list[FloatArray], BoolArray]:
    """:func:`rings_of_boxes` in the agents' frames; also which agents snapped to their point."""
    batch, m = c.shape[0], c.shape[1]
    settled = np.zeros(batch, bool)
    if m > DENSE_PAIRS:
        return _rings_of_many_boxes(x, c, h, t, self_trust, tol, drop), settled
    if m > FEW_PAIRS and drop is None:
        return _rings_of_some_boxes(x, c, h, t, self_trust, tol, snap)
    ax, ay = _axes_of(batch)
    if not m:
        return _clip_from_axes(ax, ay, level_of_boxes(ax, ay, x, c, h, t, self_trust, drop),
                               tol), settled
    corner_x, corner_y = _corner_lines(x, c, h)
    pair_x, pair_y = _all_pair_normals(c)
    ux = np.concatenate([ax, corner_x, pair_x], axis=1)
    uy = np.concatenate([ay, corner_y, pair_y], axis=1)
    g = level_of_boxes(ux, uy, x, c, h, t, self_trust, drop)
    # certified empty: two opposite constraints leave no room between them (every block of
    # candidates is its first half followed by that half negated)
    limit = -4 * tol[:, None]
    lines, pairs = corner_x.shape[1] // 2, pair_x.shape[1] // 2
    corners, opposite = g[:, 4:4 + 2 * lines], g[:, 4 + 2 * lines:]
    empty = ((g[:, 0] + g[:, 2] < -4 * tol) | (g[:, 1] + g[:, 3] < -4 * tol)
             | np.any(corners[:, :lines] + corners[:, lines:] < limit, axis=1)
             | np.any(opposite[:, :pairs] + opposite[:, pairs:] < limit, axis=1))
    rings: list[FloatArray] = [np.zeros((0, 2))] * batch
    if empty.all():
        return rings, settled
    if snap:
        settled = _settled_at_own(ux, uy, g, x, tol) & ~empty
    for b in np.nonzero(settled)[0]:
        rings[b] = x[b:b + 1].copy()
    rest = np.nonzero(~empty & ~settled)[0]
    if rest.size == 0:
        return rings, settled
    first = np.concatenate([_pairs_of(m)[0]] * 2)
    # the value each candidate's generating pair shares there: a bend only at the level
    ties = np.concatenate([
        np.full((batch, 4), np.nan),
        corner_x * x[:, 0, None] + corner_y * x[:, 1, None],
        pair_x * c[:, first, 0] + pair_y * c[:, first, 1]
        - (np.abs(pair_x) * h[:, 0, None] + np.abs(pair_y) * h[:, 1, None])], axis=1)
    if rest.size == batch:
        return _clip_from_axes(ux, uy, g, tol, ties), settled
    for b, ring in zip(rest, _clip_from_axes(ux[rest], uy[rest], g[rest], tol[rest], ties[rest]),
                       strict=True):
        rings[b] = ring
    return rings, settled


#: Up to this many neighbours every pair's normals are candidates (the paper's setting has 5);
#: above it, up to ``DENSE_PAIRS``, only the pairs that can sit at the level
#: (:func:`_level_pair_normals`).
FEW_PAIRS = 8

#: The pair filter's band, in tolerances: wider than the tie filter's ``1e3`` (so it keeps every
#: pair the tie filter would, rounding included).
_PAIR_BAND = 2e3


#: Opposite pairs of fixed directions whose levels may certify an empty region before the
#: pair filter (:func:`_certified_empty`).
EMPTY_FAN = 8

#: The certificate's margin: ``g(w) + g(-w)`` must lie below ``-(EMPTY_MARGIN tol + 1e-9 R)``,
#: ``R`` the agent's largest coordinate in its frame (far above the clip's few tolerances and
#: every rounding).
EMPTY_MARGIN = 1e4

#: Whether :func:`_rings_of_some_boxes` first drops the agents it can certify empty (off:
#: every agent through the full route; the tests compare the two bit for bit).
EARLY_EMPTY = True


def _rings_of_some_boxes(x: FloatArray, c: FloatArray, h: FloatArray, t: int, self_trust: bool,
                         tol: FloatArray, snap: bool) -> tuple[list[FloatArray], BoolArray]:
    """:func:`_rings_of_some_boxes_in_full` for the agents whose region is not certified empty
    by a few directions first (:func:`_certified_empty`); the others get the empty ring that
    route would give them, without its pair filter (most of its cost). Each agent's result is
    computed from its own row only, so it has the same bits either way."""
    batch = x.shape[0]
    if not EARLY_EMPTY or self_trust:  # trusted, the own state is in every region
        return _rings_of_some_boxes_in_full(x, c, h, t, self_trust, tol, snap)
    live = np.nonzero(~_certified_empty(x, c, h, t, self_trust, tol))[0]
    if live.size == batch:
        return _rings_of_some_boxes_in_full(x, c, h, t, self_trust, tol, snap)
    rings: list[FloatArray] = [np.zeros((0, 2))] * batch
    settled = np.zeros(batch, bool)
    if live.size:
        part, part_settled = _rings_of_some_boxes_in_full(x[live], c[live], h[live], t,
                                                          self_trust, tol[live], snap)
        for b, ring in zip(live.tolist(), part, strict=True):
            rings[b] = ring
        settled[live] = part_settled
    return rings, settled


@lru_cache(maxsize=16)
def _empty_fan_of(batch: int) -> Directions:
    """``EMPTY_FAN`` directions of the upper half plane, then their negatives."""
    angles = (np.arange(EMPTY_FAN) + 0.5) * (math.pi / EMPTY_FAN)
    ux = np.concatenate([np.cos(angles), -np.cos(angles)])
    uy = np.concatenate([np.sin(angles), -np.sin(angles)])
    return np.broadcast_to(ux, (batch, ux.size)), np.broadcast_to(uy, (batch, uy.size))


def _certified_empty(x: FloatArray, c: FloatArray, h: FloatArray, t: int, self_trust: bool,
                     tol: FloatArray) -> BoolArray:
    """The agents to which :func:`_rings_of_some_boxes_in_full` gives an empty ring (and no
    snap), found from the axes and a fan of fixed directions alone.

    On the axes, its own test: ``g(e) + g(-e) < -4 tol`` (its first four directions, the same
    values elementwise); for the agents the axes leave, on a fan direction ``w``: ``g(w) +
    g(-w) < -(EMPTY_MARGIN tol + 1e-9 R)``. Why that route is then empty too: its candidates
    hold every bend of ``g`` and the axes, so consecutive candidates are at most a right angle
    apart and ``g`` is linear between them; its clip stops with every vertex within ``tol``
    (plus rounding) of every candidate's halfplane, its start box within ``4 tol`` of the
    axes' (its snap test asks ``4 tol`` of the own state). A point ``v`` it returned would so
    have ``w.v <= g(w) + 4 sqrt(2) tol`` plus rounding for every direction ``w``, both ``w``
    and ``-w``: ``g(w) + g(-w) >= -12 tol`` minus rounding of the order of ``1e-15 R``. The
    margin is far above both (``tests/geometry/test_klevel.py`` holds the two routes to the
    bit, at the edge of emptiness too).
    """
    ax, ay = _axes_of(x.shape[0])
    g = level_of_boxes(ax, ay, x, c, h, t, self_trust)
    empty = (g[:, 0] + g[:, 2] < -4 * tol) | (g[:, 1] + g[:, 3] < -4 * tol)
    rest = np.nonzero(~empty)[0]
    if rest.size == 0:
        return np.asarray(empty)
    x, c, h, tol = x[rest], c[rest], h[rest], tol[rest]
    ux, uy = _empty_fan_of(rest.size)
    g = level_of_boxes(ux, uy, x, c, h, t, self_trust)
    reach = np.maximum(np.abs(c).max(axis=(1, 2)), np.abs(x).max(axis=1)) + h.max(axis=1)
    margin = EMPTY_MARGIN * tol + 1e-9 * reach
    empty[rest] = (g[:, :EMPTY_FAN] + g[:, EMPTY_FAN:]).min(axis=1) < -margin
    return np.asarray(empty)


def _rings_of_some_boxes_in_full(x: FloatArray, c: FloatArray, h: FloatArray, t: int,
                                 self_trust: bool, tol: FloatArray, snap: bool
                                 ) -> tuple[list[FloatArray], BoolArray]:
    """A dozen to two dozen neighbours: the axes, the point's lines through the corners in
    their own quadrants, and the pair normals that can be bends (at the level), all at once.

    The same directions as the dense route minus pairs that are provably not at the level
    there: the tie filter would drop them (a direction whose generating pair is not at the
    level is not a bend), so the region is the same; ``O(M^3)`` comparisons per agent instead
    of ``O(M^3)`` with an order statistic per direction.
    """
    batch = x.shape[0]
    settled = np.zeros(batch, bool)
    ax, ay = _axes_of(batch)
    corner_x, corner_y = _point_corner_directions(x, c, h)
    pair_x, pair_y, first = _level_pair_normals(x, c, h, t, self_trust, tol)
    ux = np.concatenate([ax, corner_x, pair_x], axis=1)
    uy = np.concatenate([ay, corner_y, pair_y], axis=1)
    g = _level_with_axis_repeats(ux, uy, x, c, h, t, self_trust)
    empty = (g[:, 0] + g[:, 2] < -4 * tol) | (g[:, 1] + g[:, 3] < -4 * tol)
    rings: list[FloatArray] = [np.zeros((0, 2))] * batch
    if snap:
        settled = _settled_at_own(ux, uy, g, x, tol) & ~empty
    for b in np.nonzero(settled)[0]:
        rings[b] = x[b:b + 1].copy()
    rest = np.nonzero(~empty & ~settled)[0]
    if rest.size == 0:
        return rings, settled
    rows = np.arange(batch)[:, None]
    lead = c[rows, first]
    ties = np.concatenate([
        np.full((batch, 4), np.nan),
        corner_x * x[:, 0, None] + corner_y * x[:, 1, None],
        pair_x * lead[:, :, 0] + pair_y * lead[:, :, 1]
        - (np.abs(pair_x) * h[:, 0, None] + np.abs(pair_y) * h[:, 1, None])], axis=1)
    for b, ring in zip(rest, _clip_from_axes(ux[rest], uy[rest], g[rest], tol[rest], ties[rest]),
                       strict=True):
        rings[b] = ring
    return rings, settled


def _level_pair_normals(x: FloatArray, c: FloatArray, h: FloatArray, t: int, self_trust: bool,
                        tol: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
    """Unit normals of the lines through two centres that the tie filter could keep, per
    agent: ``(ux, uy, first)``, each ``(B, P)``, ``first`` the pair's first centre (the
    pivot); rows padded by repeating the axis ``(1, 0)`` with pivot 0 (a duplicate constraint).

    For the normal ``u`` of ``c_j - c_i`` (made as the dense route makes it) the boxes' values
    ``u.c_k - |u|.h`` lie above the pair's by ``u.c_k - u.c_i``, the point's by
    ``u.(x - c_i) + |u|.h``. A pair is kept when at most ``t - 1`` values lie more than the
    band ``_PAIR_BAND tol`` above its value and at least ``t`` lie no more than the band below
    (with self-trust: the boxes' own level, or the point within the band): a superset of the
    pairs whose value is within ``1e3 tol`` of the level, all that the tie filter keeps, so
    the region is the dense route's. ``O(M^3)`` comparisons, but no order statistic.
    """
    m = c.shape[1]
    band = (_PAIR_BAND * tol)[:, None, None]
    i, j = _pairs_of(m)
    ex, ey = c[:, j, 0] - c[:, i, 0], c[:, j, 1] - c[:, i, 1]
    length = np.hypot(ex, ey)
    zero = length == 0
    length[zero] = 1.0
    nx, ny = -ey / length, ex / length
    nx[zero], ny[zero] = 1.0, 0.0
    # u.c_k for every pair's first normal u and every centre, against the pivot's u.c_i
    # (a matrix product: its rounding, far below the band, may differ from the level's)
    proj = np.matmul(np.stack([nx, ny], axis=2), c.transpose(0, 2, 1))
    pivot_value = nx * c[:, i, 0] + ny * c[:, i, 1]
    sure_up = _count_true(proj > (pivot_value + band[:, :, 0])[:, :, None])
    may_up = _count_true(proj >= (pivot_value - band[:, :, 0])[:, :, None])
    sure_down, may_down = m - may_up, m - sure_up  # the same for the opposite normal
    shift = np.abs(nx) * h[:, 0, None] + np.abs(ny) * h[:, 1, None]
    lead = c[:, i]
    along = nx * (x[:, 0, None] - lead[:, :, 0]) + ny * (x[:, 1, None] - lead[:, :, 1])
    wide = band[:, :, 0]
    up, down = along + shift, shift - along  # the point above the pair, either normal
    if self_trust:
        keep = np.concatenate([(sure_up <= t - 1) & (may_up >= t) | (np.abs(up) <= wide),
                               (sure_down <= t - 1) & (may_down >= t) | (np.abs(down) <= wide)],
                              axis=1)
    else:
        keep = np.concatenate([(sure_up + (up > wide) <= t - 1) & (may_up + (up >= -wide) >= t),
                               (sure_down + (down > wide) <= t - 1)
                               & (may_down + (down >= -wide) >= t)], axis=1)
    nx = np.concatenate([nx, -nx], axis=1)
    ny = np.concatenate([ny, -ny], axis=1)
    pivot = np.concatenate([i, i])
    width = max(int(keep.sum(axis=1).max()), 1)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    picked = np.take_along_axis(keep, order, axis=1)
    ux = np.where(picked, np.take_along_axis(nx, order, axis=1), 1.0)
    uy = np.where(picked, np.take_along_axis(ny, order, axis=1), 0.0)
    return ux, uy, np.where(picked, pivot[order], 0)


def _count_true(mask: BoolArray) -> NDArray[np.intp]:
    """How many entries along the last axis are true: ``np.count_nonzero(mask, axis=-1)``,
    counted in bytes (``count_nonzero`` with an axis casts and sums in ``intp``, about three
    times slower on the pair filter's arrays)."""
    dtype = np.uint8 if mask.shape[-1] < 256 else np.intp
    return mask.view(np.uint8).sum(axis=-1, dtype=dtype).astype(np.intp)


#: With ``snap``, how many tolerances a region may reach beyond the own state it contains
#: and still be taken as that point (see :func:`_settled_at_own`).
SNAP = 800


def _settled_at_own(ux: FloatArray, uy: FloatArray, g: FloatArray, x: FloatArray,
                    tol: FloatArray) -> BoolArray:
    """Agents whose own state satisfies every constraint and whose constraints tight there
    (within ``4 tol``) leave no angular gap of ``pi - 0.01`` or more.

    Then every direction ``w`` is within ``(pi - 0.01) / 2`` of a tight normal ``u``, so
    ``u.w >= sin(0.005) > 1 / 201``, and a point ``x + r w`` of the region has
    ``r <= 201 * 4 tol < SNAP * tol``.
    """
    reach = ux * x[:, 0, None] + uy * x[:, 1, None] - g
    slack = 4 * tol[:, None]
    inside = (reach <= slack).all(axis=1)
    tight = np.abs(reach) <= slack
    angle = np.where(tight, np.arctan2(uy, ux), 10.0)  # past every angle: sorts last
    angle.sort(axis=1)
    count = tight.sum(axis=1)
    steps = angle[:, 1:] - angle[:, :-1]
    steps[SLOTS[None, :steps.shape[1]] >= (count - 1)[:, None]] = 0.0
    wrap = angle[:, 0] + 2.0 * math.pi - angle[np.arange(x.shape[0]), np.maximum(count - 1, 0)]
    widest = np.maximum(steps.max(axis=1, initial=0.0), wrap)
    return np.asarray(inside & (count >= 3) & (widest < math.pi - 0.01))


def _rings_of_many_boxes(x: FloatArray, c: FloatArray, h: FloatArray, t: int, self_trust: bool,
                         tol: FloatArray, drop: BoolArray | None) -> list[FloatArray]:
    """Many neighbours: the axes, then the cheap directions, then the sweep, each only for the
    agents whose region is not empty yet."""
    batch = x.shape[0]
    rings: list[FloatArray] = [np.zeros((0, 2))] * batch
    ax, ay = _axes_of(batch)
    g = level_of_boxes(ax, ay, x, c, h, t, self_trust, drop)
    alive = np.nonzero((g[:, 2] + g[:, 0] >= -4 * tol) & (g[:, 3] + g[:, 1] >= -4 * tol))[0]
    if alive.size == 0:
        return rings
    x, c, h, tol = x[alive], c[alive], h[alive], tol[alive]
    drop = None if drop is None else drop[alive]
    corner_x, corner_y = _point_corner_directions(x, c, h)
    fan_x, fan_y = _fan_of(FAN, alive.size)
    ux = np.concatenate([_axes_of(alive.size)[0], corner_x, fan_x], axis=1)
    uy = np.concatenate([_axes_of(alive.size)[1], corner_y, fan_y], axis=1)
    cheap = _clip_from_axes(ux, uy, level_of_boxes(ux, uy, x, c, h, t, self_trust, drop), tol)
    lowest = max(t if self_trust else t - 1, 0)
    for k, ring in enumerate(cheap):
        if ring.shape[0] == 0:
            continue
        # the sweep counts centres: only the kept ones (the frame's unit scale)
        centres = c[k] if drop is None else c[k][~drop[k, 1:]]
        kinks = pair_kink_directions(centres, t, 1.0, lowest=lowest)
        if kinks.shape[0]:
            kx, ky = kinks[None, :, 0], kinks[None, :, 1]
            values = level_of_boxes(kx, ky, x[k:k + 1], c[k:k + 1], h[k:k + 1], t, self_trust,
                                    None if drop is None else drop[k:k + 1])
            ring = clip_rings(ring[None], np.array([ring.shape[0]]), kx, ky, values,
                              tol[k:k + 1])[0]
        rings[int(alive[k])] = ring
    return rings


def _clip_from_axes(ux: FloatArray, uy: FloatArray, g: FloatArray, tol: FloatArray,
                    ties: FloatArray | None = None) -> list[FloatArray]:
    """Clip the bounding box that the four axes (``u[:, :4]``) give by the other directions.

    ``g`` is the level on ``u``. ``ties``, when given, holds per direction the value its two
    generating vertices share there (NaN: keep the direction whatever it is). A direction
    whose tie is not at the level is not a bend of ``g``: between two bends ``g`` is linear,
    so its constraint follows from theirs and is left out (loosely: rounding only keeps extra
    ones).
    """
    active = None
    if ties is not None:
        gap = np.abs(ties[:, 4:] - g[:, 4:])
        active = ~(gap > 1e3 * tol[:, None])  # NaN ties stay
    lo_x, lo_y, hi_x, hi_y = -g[:, 2], -g[:, 3], g[:, 0], g[:, 1]
    bounded = (lo_x <= hi_x + 4 * tol) & (lo_y <= hi_y + 4 * tol)
    hi_x, hi_y = np.maximum(hi_x, lo_x), np.maximum(hi_y, lo_y)
    start = np.stack([np.column_stack([lo_x, lo_y]), np.column_stack([hi_x, lo_y]),
                      np.column_stack([hi_x, hi_y]), np.column_stack([lo_x, hi_y])], axis=1)
    return clip_rings(start, np.where(bounded, 4, 0), ux[:, 4:], uy[:, 4:], g[:, 4:], tol,
                      active)


def level_of_boxes(ux: FloatArray, uy: FloatArray, x: FloatArray, c: FloatArray, h: FloatArray,
                   t: int, self_trust: bool, drop: BoolArray | None = None) -> FloatArray:
    """``g_t(u)`` for every agent's directions ``u = (ux, uy)``, each ``(B, K)``.

    ``m_j(u) = u.c_j - |u|.h`` for the boxes and ``u.x`` for the point, elementwise. ``drop``
    (``(B, M + 1)``, column 0 the point) leaves regions out of the count: their values are
    ``-inf``, with the level ``t`` unchanged.
    """
    batch, k, m = ux.shape[0], ux.shape[1], c.shape[1]
    shift = np.abs(ux) * h[:, 0, None] + np.abs(uy) * h[:, 1, None]  # (B, K)
    point = ux * x[:, 0, None] + uy * x[:, 1, None]
    every = np.empty((batch, k, m + 1))
    boxes = every[:, :, 1:]
    np.multiply(ux[:, :, None], c[:, None, :, 0], out=boxes)
    boxes += uy[:, :, None] * c[:, None, :, 1]
    boxes -= shift[:, :, None]  # (B, K, M)
    if drop is not None:
        np.copyto(boxes, -np.inf, where=drop[:, None, 1:])
        point = np.where(drop[:, :1], -np.inf, point)
    if self_trust:
        if t > m:
            return point
        others = np.partition(boxes, m - t, axis=2)[:, :, m - t]
        return np.asarray(np.maximum(point, others))
    every[:, :, 0] = point
    return np.asarray(np.partition(every, m + 1 - t, axis=2)[:, :, m + 1 - t])


def _level_with_axis_repeats(ux: FloatArray, uy: FloatArray, x: FloatArray, c: FloatArray,
                             h: FloatArray, t: int, self_trust: bool) -> FloatArray:
    """:func:`level_of_boxes` (no ``drop``) on directions whose first column is the axis
    ``(1, 0)``, which the rows' padding repeats (about 30 % of the filtered route's cells):
    every other ``(1.0, +0.0)`` takes column 0's value, the rest are computed by
    :func:`level_of_boxes` itself on the gathered cells, so every value has the same bits."""
    repeat = (ux == 1.0) & (uy == 0.0) & ~np.signbit(uy)
    repeat[:, 0] = False
    if repeat.sum() < 0.1 * repeat.size:
        return level_of_boxes(ux, uy, x, c, h, t, self_trust)
    r, k = np.nonzero(~repeat)
    # each (agent, direction) cell its own row of one direction: a cell's level depends only
    # on its direction and its agent's regions
    values = level_of_boxes(ux[r, k][:, None], uy[r, k][:, None], x[r], c[r], h[r], t,
                            self_trust)[:, 0]
    g = np.empty(ux.shape)
    g[r, k] = values
    rows = np.nonzero(repeat)[0]
    g[repeat] = g[rows, 0]
    return g


Directions = tuple[FloatArray, FloatArray]


@lru_cache(maxsize=64)
def _axes_of(batch: int) -> Directions:
    ux = np.broadcast_to(_AXES[:, 0], (batch, 4))
    uy = np.broadcast_to(_AXES[:, 1], (batch, 4))
    return ux, uy


def _corner_offsets(x: FloatArray, c: FloatArray, h: FloatArray
                    ) -> tuple[FloatArray, FloatArray]:
    """``corner - x`` for every quadrant's lowest corner ``c_j - s*h`` of every box: two
    arrays of shape ``(B, 4, M)`` (the quadrants in the order of ``_QUADRANTS``)."""
    dx = (c[:, None, :, 0] - _QUADRANTS[None, :, 0, None] * h[:, 0, None, None]) - x[:, 0, None, None]
    dy = (c[:, None, :, 1] - _QUADRANTS[None, :, 1, None] * h[:, 1, None, None]) - x[:, 1, None, None]
    return dx, dy


def _point_corner_directions(x: FloatArray, c: FloatArray, h: FloatArray) -> Directions:
    """Unit normals of the lines through ``x`` and a box corner, each in its own quadrant.

    In the quadrant of signs ``s`` box ``j``'s lowest vertex is ``c_j - s*h``; of the two
    normals of the line through it and ``x`` only one lying in that (closed) quadrant can be a
    bend there. The kept ones come first in each row, the row is cut to the longest count of
    kept ones, and the rest of a shorter row repeats the axis ``(1, 0)`` (a duplicate
    constraint, never a new one).
    """
    batch = x.shape[0]
    dx, dy = _corner_offsets(x, c, h)
    length = np.hypot(dx, dy)  # (B, 4, M)
    sx, sy = _QUADRANTS[None, :, 0, None], _QUADRANTS[None, :, 1, None]
    slack = 1e-12 * length
    # the normal (-dy, dx) or its negative (dy, -dx), whichever lies in the quadrant
    plus = (-dy * sx >= -slack) & (dx * sy >= -slack)
    minus = (dy * sx >= -slack) & (-dx * sy >= -slack)
    good = length > 0
    safe = np.where(good, length, 1.0)
    nx, ny = -dy / safe, dx / safe
    ux = np.concatenate([np.where(plus & good, nx, 1.0), np.where(minus & good, -nx, 1.0)],
                        axis=1).reshape(batch, -1)
    uy = np.concatenate([np.where(plus & good, ny, 0.0), np.where(minus & good, -ny, 0.0)],
                        axis=1).reshape(batch, -1)
    keep = np.concatenate([plus & good, minus & good], axis=1).reshape(batch, -1)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :max(int(keep.sum(axis=1).max()), 1)]
    rows = np.arange(batch)[:, None]
    return ux[rows, order], uy[rows, order]


def _corner_lines(x: FloatArray, c: FloatArray, h: FloatArray) -> Directions:
    """Both unit normals of the line through ``x`` and every corner of every box.

    A superset of :func:`_point_corner_directions`, for few neighbours, where the tie test
    (a bend only where the generating pair sits at the level) does the filtering instead.
    The second half of the row is the first negated; a corner on top of ``x`` gives the axes
    ``(1, 0)`` and ``(-1, 0)``, duplicate constraints, and stays an opposite pair.
    """
    batch = x.shape[0]
    dx, dy = _corner_offsets(x, c, h)
    length = np.hypot(dx, dy).reshape(batch, -1)
    zero = length == 0
    length[zero] = 1.0
    nx, ny = -dy.reshape(batch, -1) / length, dx.reshape(batch, -1) / length
    nx[zero], ny[zero] = 1.0, 0.0
    return np.concatenate([nx, -nx], axis=1), np.concatenate([ny, -ny], axis=1)


@lru_cache(maxsize=64)
def _pairs_of(m: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    return np.triu_indices(m, 1)


def _all_pair_normals(c: FloatArray) -> Directions:
    """Both unit normals of the line through every pair of centres: the second half of the
    row is the first negated (a coincident pair gives the axes ``(1, 0)`` and ``(-1, 0)``,
    duplicate constraints that stay an opposite pair)."""
    i, j = _pairs_of(c.shape[1])
    dx = c[:, j, 0] - c[:, i, 0]
    dy = c[:, j, 1] - c[:, i, 1]
    length = np.hypot(dx, dy)
    zero = length == 0
    length[zero] = 1.0
    nx, ny = -dy / length, dx / length
    nx[zero], ny[zero] = 1.0, 0.0
    return np.concatenate([nx, -nx], axis=1), np.concatenate([ny, -ny], axis=1)


@lru_cache(maxsize=16)
def _fan_of(count: int, batch: int) -> Directions:
    angles = (np.arange(count) + 0.5) * (2.0 * math.pi / count)
    return (np.broadcast_to(np.cos(angles), (batch, count)),
            np.broadcast_to(np.sin(angles), (batch, count)))


# ---------------------------------------------------------------------------------------------
# Chebyshev centres of many polygons


def chebyshev_centres(rings: list[FloatArray], tol: FloatArray) -> list[FloatArray | None]:
    """The centre of the largest disc inside each ring, ``None`` for an empty one.

    The same point as ``ConvexPolytope.polygon(ring, tol).chebyshev_center()`` up to rounding:
    well-formed polygons (edges longer than ``tol``, thicker than ``4 tol``, no two edges in
    line) are solved together, by trying every triple of edges as the tight ones in each
    polygon's own centred frame; anything thinner goes through :class:`ConvexPolytope`.

    Examples
    --------
    >>> square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    >>> chebyshev_centres([square, np.zeros((0, 2))], np.array([1e-9, 1e-9]))
    [array([1., 1.]), None]
    """
    out: list[FloatArray | None] = [None] * len(rings)
    sizes = np.array([r.shape[0] for r in rings], dtype=np.intp)
    batch = np.nonzero(sizes >= 3)[0]
    for b in np.nonzero((sizes > 0) & (sizes < 3))[0]:  # a point, or a segment's midpoint
        out[b] = rings[b][0].copy() if sizes[b] == 1 else rings[b].mean(axis=0)
    if batch.size == 0:
        return out
    cap = int(sizes[batch].max())
    n = sizes[batch]
    slots = SLOTS[None, :cap]
    valid = slots < n[:, None]
    # pad every ring by repeating its first vertex: padded edges repeat the last real edge's
    # start, so they are dropped below by the validity mask
    R, origin = _padded_rings([rings[b] for b in batch], n, cap)
    rows = np.arange(batch.size)[:, None]
    nxt = np.where(slots + 1 < n[:, None], slots + 1, 0)
    ex = R[rows, nxt, 0] - R[:, :, 0]
    ey = R[rows, nxt, 1] - R[:, :, 1]
    length = np.hypot(ex, ey)
    length = np.where(valid, length, 1.0)
    ax, ay = ey / length, -ex / length  # outward normals of a counter-clockwise ring
    offset = ax * R[:, :, 0] + ay * R[:, :, 1]
    local = offset - (ax * origin[:, 0, None] + ay * origin[:, 1, None])
    tol_b = tol[batch]
    depth = offset[:, :, None] - (ax[:, :, None] * R[:, None, :, 0] + ay[:, :, None] * R[:, None, :, 1])
    pair = valid[:, :, None] & valid[:, None, :]
    prev = np.where(slots > 0, slots - 1, n[:, None] - 1)
    turn = ax[rows, prev] * ax + ay[rows, prev] * ay
    good = (np.all((length > tol_b[:, None]) | ~valid, axis=1)
            & np.all(np.where(pair, depth, np.inf) >= -4 * tol_b[:, None, None], axis=(1, 2))
            & (np.where(valid, np.where(pair, depth, -np.inf).max(axis=2), np.inf).min(axis=1)
               > 4 * tol_b)
            & np.all((turn < 1.0 - 1e-15) | ~valid, axis=1))
    bound = np.maximum(1e-9 * np.where(valid, np.abs(local), 0.0).max(axis=1), tol_b)
    px, py, found = inscribed_centres(ax, ay, local, valid, bound)
    centre_x = origin[:, 0] + px
    centre_y = origin[:, 1] + py
    for q, b in enumerate(batch):
        if good[q] and found[q]:
            out[b] = np.array([centre_x[q], centre_y[q]])
        else:
            out[b] = _slow_chebyshev_centre(rings[b], float(tol[b]))
    return out


def _padded_rings(rings: list[FloatArray], n: NDArray[np.intp], cap: int
                  ) -> tuple[FloatArray, FloatArray]:
    """The rings (``n[q] >= 1`` vertices each) as one ``(Q, cap, 2)`` array, each padded by
    repeating its first vertex, and each ring's ``mean(axis=0)``, the same bits.

    ``ndarray.mean(axis=0)`` of a C-ordered float ring adds its rows one after the other
    onto ``+0.0`` and divides by the count; that sum is taken here slot by slot for all the
    rings at once. A ring in another layout or type (``mean`` may then sum pairwise) gets its
    own ``mean``.
    """
    flat = np.concatenate(rings, axis=0)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    slots = SLOTS[None, :cap]
    R = flat[start[:, None] + np.where(slots < n[:, None], slots, 0)]
    total = np.zeros((len(rings), 2)) + R[:, 0]
    for k in range(1, cap):
        total = np.where((k < n)[:, None], total + R[:, k], total)
    origin = total / n[:, None]
    for q, ring in enumerate(rings):
        if ring.dtype != np.float64 or not ring.flags.c_contiguous:
            origin[q] = ring.mean(axis=0)
    return R, origin


def _slow_chebyshev_centre(ring: FloatArray, tol: float) -> FloatArray | None:
    """A thin or ill-formed ring's centre through :class:`ConvexPolytope`; where qhull cannot
    build it (coordinates near the largest floats, left by values beyond the resilience bound),
    the mean of its vertices, a point of the convex ring, or ``None`` (empty: the agent stays)
    when even that overflows."""
    from scipy.spatial import QhullError

    try:
        return ConvexPolytope.polygon(ring, tol).chebyshev_center()
    except (QhullError, ValueError, FloatingPointError):
        with np.errstate(over="ignore", invalid="ignore"):
            centre = ring.mean(axis=0)
        return centre if np.all(np.isfinite(centre)) else None
