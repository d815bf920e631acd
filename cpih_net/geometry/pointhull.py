"""The convex hull of a small point set kept as its vertices: merge, project, bound.

The memory rules of :mod:`cpih_net.sim.rules_memory` keep, per agent, a convex set ``K`` known
to lie inside the normal agents' initial hull, as the vertices of ``K`` only. Three operations
are needed, and each is exact in the sense that matters for safety: every point returned is a
convex combination of the input points (up to the rounding of one such combination), and a
bounded vertex set is always a *subset* of the vertices (so its hull can only shrink).

* :func:`hull_vertices`: the vertices of ``conv(points)`` (a subset of ``points``);
* :func:`nearest_in_hull`: the point of ``conv(vertices)`` nearest to a point;
* :func:`bounded_vertices`: at most ``k`` of the vertices, chosen to lose little of the hull.

The plane has its own exact routes (Andrew's monotone chain; edges for the projection); other
dimensions go through :class:`~cpih_net.geometry.ConvexPolytope`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError
from cpih_net.geometry.polytope import ConvexPolytope

__all__ = ["ANGLE_MARGIN", "bounded_vertices", "hull_vertices", "nearest_in_hull", "witnessed",
           "witnessed_arrays", "witnessed_boxes"]

FloatArray = NDArray[np.float64]


def _points(points: ArrayLike) -> FloatArray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] == 0:
        raise DimensionMismatchError(f"expected a non-empty (n, d) point set, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InvalidInputError("points must be finite")
    return pts


def _cross(o: FloatArray, a: FloatArray, b: FloatArray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _chain_2d(pts: FloatArray) -> FloatArray:
    """Andrew's monotone chain: the hull's vertices counter-clockwise, collinear points
    dropped (a subset of ``pts``)."""
    with np.errstate(all="ignore"):  # hostile values near the float limit: still a subset
        return _chain_2d_unchecked(pts)


def _chain_2d_unchecked(pts: FloatArray) -> FloatArray:
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    p = pts[order]
    keep = np.ones(len(p), dtype=bool)
    keep[1:] = np.any(p[1:] != p[:-1], axis=1)
    p = p[keep]
    if len(p) <= 2:
        return p.copy()
    lower: list[FloatArray] = []
    for q in p:
        while len(lower) >= 2 and _cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    upper: list[FloatArray] = []
    for q in p[::-1]:
        while len(upper) >= 2 and _cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return np.array(lower[:-1] + upper[:-1])


def hull_vertices(points: ArrayLike) -> FloatArray:
    """The vertices of the convex hull of ``points``, a subset of its rows.

    In 1D the two extremes, in 2D counter-clockwise (collinear and repeated points dropped),
    in higher dimensions those of :meth:`ConvexPolytope.from_vertices` (any affine dimension).

    Examples
    --------
    >>> hull_vertices([[0, 0], [2, 0], [1, 1], [2, 2], [0, 2], [1, 0]])
    array([[0., 0.],
           [2., 0.],
           [2., 2.],
           [0., 2.]])
    >>> hull_vertices([[3.0], [1.0], [2.0]])
    array([[1.],
           [3.]])
    """
    pts = _points(points)
    d = pts.shape[1]
    if d == 1:
        lo, hi = pts.min(), pts.max()
        return np.array([[lo]]) if lo == hi else np.array([[lo], [hi]])
    if d == 2:
        return _chain_2d(pts)
    return np.array(ConvexPolytope.from_vertices(pts).vertices)


def _nearest_2d(v: FloatArray, x: FloatArray) -> FloatArray:
    k = len(v)
    if k == 1:
        return v[0].copy()
    if k == 2:
        return _on_segments(v[:1], v[1:] - v[:1], x)
    edge = np.roll(v, -1, axis=0) - v
    rel = x - v
    cross = edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]
    if np.all(cross >= 0):  # counter-clockwise: inside or on the boundary
        return x.copy()
    return _on_segments(v, edge, x)


def _on_segments(start: FloatArray, edge: FloatArray, x: FloatArray) -> FloatArray:
    """The nearest point to ``x`` on the segments ``start + t edge``, ``0 <= t <= 1``: a convex
    combination of a segment's two ends."""
    norms = np.einsum("ek,ek->e", edge, edge)
    rel = x - start
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(norms > 0, np.einsum("ek,ek->e", rel, edge) / norms, 0.0)
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    foot = start + t[:, None] * edge
    gap = foot - x
    best = int(np.argmin(np.einsum("ek,ek->e", gap, gap)))
    # (1 - t) a + t b: a convex combination of the two ends, whatever the rounding of t
    a, b = start[best], start[best] + edge[best]
    s = float(t[best])
    return np.asarray((1.0 - s) * a + s * b)


def nearest_in_hull(vertices: ArrayLike, x: ArrayLike) -> FloatArray:
    """The point of ``conv(vertices)`` nearest to ``x`` (Euclidean).

    ``vertices`` as returned by :func:`hull_vertices` (counter-clockwise in 2D). The result is
    ``x`` itself when it is inside, else a convex combination of at most ``d`` vertices.

    Examples
    --------
    >>> square = hull_vertices([[0, 0], [1, 0], [1, 1], [0, 1]])
    >>> nearest_in_hull(square, [3.0, 0.5]), nearest_in_hull(square, [0.25, 0.5])
    (array([1. , 0.5]), array([0.25, 0.5 ]))
    >>> nearest_in_hull([[1.0], [3.0]], [5.0])
    array([3.])
    """
    v = _points(vertices)
    p = np.asarray(x, dtype=np.float64).reshape(-1)
    if p.shape[0] != v.shape[1]:
        raise DimensionMismatchError(f"point dimension {p.shape[0]} != {v.shape[1]}")
    if not np.all(np.isfinite(p)):
        raise InvalidInputError("the point must be finite")
    if v.shape[1] == 1:
        return np.array([min(max(p[0], float(v.min())), float(v.max()))])
    if v.shape[1] == 2:
        return _nearest_2d(v, p)
    return np.asarray(ConvexPolytope.from_vertices(v).nearest(p))


def bounded_vertices(vertices: ArrayLike, limit: int) -> FloatArray:
    """At most ``limit`` of ``vertices`` (a subset, so their hull is inside the original).

    In 2D (counter-clockwise vertices) the vertex whose triangle with its two neighbours has
    the smallest area is dropped until ``limit`` remain (the hull loses the least area each
    time); in other dimensions the vertices nearest to the vertices' centroid go first.

    Examples
    --------
    >>> octagon = hull_vertices([[2, 0], [3, 1], [3, 2], [2, 3], [1, 3], [0, 2], [0, 1], [1, 0]])
    >>> len(bounded_vertices(octagon, 4))
    4
    >>> bounded_vertices(octagon, 16) is octagon
    True
    """
    v = np.asarray(vertices, dtype=np.float64)
    if limit < max(2, v.shape[1] + 1 if v.ndim == 2 else 2):
        raise InvalidInputError(f"limit must be at least d + 1 and 2, got {limit}")
    if len(v) <= limit:
        return vertices if isinstance(vertices, np.ndarray) else v
    if v.shape[1] == 2:
        keep = list(range(len(v)))
        while len(keep) > limit:
            pts = v[keep]
            prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
            area = np.abs((pts[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1])
                          - (pts[:, 1] - prev[:, 1]) * (nxt[:, 0] - prev[:, 0]))
            del keep[int(np.argmin(area))]
        return v[keep]
    centre = v.mean(axis=0)
    far = np.argsort(-np.einsum("ik,ik->i", v - centre, v - centre), kind="stable")[:limit]
    return v[np.sort(far)]


def _wrap(a: FloatArray) -> FloatArray:
    """Angles into ``(-pi, pi]``."""
    return np.asarray(np.pi - np.mod(np.pi - a, 2.0 * np.pi))


#: angular margin of :func:`witnessed`: every arc in which a box counts is shrunk by this much
#: and the arc of directions that must be witnessed is widened by it, far more than the
#: rounding of the angles (about 1e-16 rad in the own state's frame)
ANGLE_MARGIN = 1e-9


def witnessed(p: ArrayLike, hull: ArrayLike, witnesses: Sequence[ArrayLike],
              half_widths: ArrayLike, level: int) -> bool:
    """Whether every closed halfplane through ``p`` holds a point of ``conv(hull)`` or a whole
    box of ``level`` distinct witnesses (planar).

    Witness ``j`` holds a halfplane when one of its boxes ``B(v, h_j)``, ``v`` a row of
    ``witnesses[j]``, lies in it. With at most ``level - 1`` witnesses lying and every box of
    an honest one containing a point of a convex set ``H`` (as does ``conv(hull)``), a point
    that passes is in ``H``: a halfplane separating it from ``H`` would hold no such point.
    The test is conservative: arcs of directions are computed with angles in the frame of
    ``hull[0]``, each box is widened by 1e-12 of the frame's scale and each arc in which a box
    counts shrunk by :data:`ANGLE_MARGIN`; it can only answer ``False`` more often.

    Examples
    --------
    >>> square = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
    >>> far = [np.array([[10.0, 10.0]]), np.array([[10.0, -10.0]]), np.array([[12.0, 0.0]])]
    >>> witnessed([3.0, 0.0], square, far, [0.5, 0.5, 0.5], 2)
    True
    >>> witnessed([11.0, 0.0], square, far, [0.5, 0.5, 0.5], 2)
    False
    """
    pts = [np.asarray(c, dtype=np.float64).reshape(-1, 2) for c in witnesses]
    sizes = np.asarray(half_widths, dtype=np.float64).reshape(-1)
    if sizes.shape[0] != len(pts):
        raise DimensionMismatchError(f"{len(pts)} witnesses but {sizes.shape[0]} half-widths")
    centres = np.vstack(pts) if pts else np.zeros((0, 2))
    widths = np.repeat(sizes, [len(c) for c in pts])
    owner = np.repeat(np.arange(len(pts)), [len(c) for c in pts])
    return witnessed_arrays(p, hull, centres, widths, owner, level)


def witnessed_arrays(p: ArrayLike, hull: ArrayLike, centres: FloatArray, widths: FloatArray,
                     owner: NDArray[np.intp], level: int) -> bool:
    """:func:`witnessed` with the witnesses' boxes flattened: centres ``(n, 2)``, half-widths
    ``(n,)`` and the witness each belongs to ``(n,)`` (for repeated tests with one set)."""
    arc = _arc(p, hull)
    if arc is None:
        return True
    q, k, origin, start, length = arc
    if not len(centres) or np.unique(owner).size < level:
        return False
    scale = float(np.max(np.abs(k))) + float(np.max(np.abs(q))) + float(widths.max())
    slack = 1e-12 * max(scale, 1e-300) + 4.0 * float(np.spacing(np.max(np.abs(origin))))
    w = widths + slack
    return _held(q, centres - origin, np.column_stack([w, w]), owner, level, start, length)


def _arc(p: ArrayLike, hull: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, float,
                                                  float] | None:
    """``(q, k, origin, start, length)``: ``p`` and the hull's vertices in the frame of the
    first vertex, and the arc ``[start, start + length]`` of directions ``u`` whose halfplane
    ``{u.y <= u.p}`` misses ``conv(hull)`` (widened by :data:`ANGLE_MARGIN`); ``None`` when
    there is none (``p`` is in the hull)."""
    k = np.asarray(hull, dtype=np.float64).reshape(-1, 2)
    origin = k[0].copy()
    q = np.asarray(p, dtype=np.float64).reshape(2) - origin
    k = k - origin
    if len(k) > 2:
        near = nearest_in_hull(k, q)
    elif len(k) == 2:
        near = _on_segments(k[:1], (k[-1] - k[0])[None, :], q)
    else:
        near = k[0]
    gap = near - q
    if not np.any(gap):  # p is in conv(hull)
        return None
    # the directions u whose halfplane {x : u.x <= u.p} misses conv(hull): u.(k - p) > 0 for
    # every vertex k; relative to the direction from p to the hull they are within pi / 2
    ref = float(np.arctan2(gap[1], gap[0]))
    rel = _wrap(np.arctan2(k[:, 1] - q[1], k[:, 0] - q[0]) - ref)
    lo = float(rel.max()) - np.pi / 2 - ANGLE_MARGIN
    hi = float(rel.min()) + np.pi / 2 + ANGLE_MARGIN
    if lo >= hi:
        return None
    return q, k, origin, ref + lo, hi - lo


def witnessed_boxes(p: ArrayLike, hull: ArrayLike, centres: FloatArray, half_widths: FloatArray,
                    owner: NDArray[np.intp], level: int) -> bool:
    """:func:`witnessed_arrays` for boxes of their own half-width per axis (planar).

    Box ``n`` is ``{y : |y_k - centres[n, k]| <= half_widths[n, k]}``, owned by witness
    ``owner[n]``; ``p`` passes when every closed halfplane through it holds a point of
    ``conv(hull)`` or a whole box of ``level`` distinct witnesses. The margins are those of
    :func:`witnessed`, except that each box is widened by ``1e-12`` of *its own* scale (its
    distance to the frame's origin and its half-widths, plus the hull's and ``p``'s), so that a
    box far away or huge (a liar's) widens no other box: an honest box keeps a margin relative
    to the honest scale, however small (the regions of the distance model shrink with the
    group).

    Examples
    --------
    >>> square = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
    >>> c = np.array([[10.0, 10.0], [10.0, -10.0], [12.0, 0.0]])
    >>> w = np.array([[0.5, 2.0], [0.5, 2.0], [0.5, 0.1]])
    >>> who = np.arange(3)
    >>> witnessed_boxes([3.0, 0.0], square, c, w, who, 2), witnessed_boxes([11.0, 0.0], square,
    ...                                                                     c, w, who, 2)
    (True, False)
    """
    with np.errstate(over="ignore", invalid="ignore"):
        arc = _arc(p, hull)
    if arc is None:
        return True
    q, k, origin, start, length = arc
    if not (math.isfinite(start) and math.isfinite(length)):
        return False  # a point too far for the angles (overflow): not witnessed, conservative
    if not len(centres) or np.unique(owner).size < level:
        return False
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2) - origin
    hw = np.asarray(half_widths, dtype=np.float64).reshape(-1, 2)
    base = float(np.max(np.abs(k))) + float(np.max(np.abs(q)))
    # a box near the float limit may overflow here (its margin, corners or angles become inf
    # or NaN): it then fails every test below and holds no halfplane, which is conservative
    with np.errstate(over="ignore", invalid="ignore"):
        own = np.max(np.abs(c), axis=1) + np.max(hw, axis=1)
        slack = 1e-12 * np.maximum(base + own, 1e-300) + 4.0 * float(
            np.spacing(np.max(np.abs(origin))))
        return _held(q, c, hw + slack[:, None], owner, level, start, length)


def _held(q: FloatArray, c: FloatArray, w: FloatArray, owner: NDArray[np.intp], level: int,
          start: float, length: float) -> bool:
    """Whether every direction of the arc ``[start, start + length]`` is held by ``level``
    distinct owners: a box ``c[n] +- w[n]`` (per axis, frame of the hull) lies in the
    halfplane ``{u.y <= u.q}``."""
    outside = np.any(np.abs(q - c) > w, axis=1)
    c, w, who = c[outside], w[outside], owner[outside]
    # the box lies in the halfplane iff u.(p - corner) >= 0 for its four corners
    signs = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    to_p = q - (c[:, None, :] + w[:, None, :] * signs[None])
    centre_dir = np.arctan2(q[1] - c[:, 1], q[0] - c[:, 0])
    rel_c = _wrap(np.arctan2(to_p[..., 1], to_p[..., 0]) - centre_dir[:, None])
    a = rel_c.max(axis=1) - np.pi / 2 + ANGLE_MARGIN
    b = rel_c.min(axis=1) + np.pi / 2 - ANGLE_MARGIN
    ok = a < b
    if np.unique(who[ok]).size < level:
        return False
    s = np.mod(centre_dir[ok] + a[ok] - start, 2.0 * np.pi)
    width = (b - a)[ok]
    who = who[ok]
    ends = np.concatenate([s, s + width, s - 2.0 * np.pi, s + width - 2.0 * np.pi, [0.0, length]])
    ends = np.unique(ends[(ends >= 0.0) & (ends <= length)])
    probes = np.concatenate([ends, 0.5 * (ends[1:] + ends[:-1])])
    tau = probes[:, None]
    inside = (((tau >= s) & (tau <= s + width))
              | ((tau >= s - 2.0 * np.pi) & (tau <= s + width - 2.0 * np.pi)))
    # witnesses holding each probe direction: any of their boxes
    ids, col = np.unique(who, return_inverse=True)
    onehot = np.zeros((len(who), ids.size))
    onehot[np.arange(len(who)), col] = 1.0
    held = (inside.astype(np.float64) @ onehot) > 0
    return bool(held.sum(axis=1).min() >= level)
