"""Kernels on many convex polygons at once: clipping by halfplanes, inscribed discs.

A batch holds ``B`` counter-clockwise rings (or ``B`` sets of halfplanes), padded to one
width; every value is computed elementwise along the batch, so a polygon's result does not
depend on which others share its batch. The single case is a batch of one: the general
route's 2D halfspace intersection (:class:`~cpih_net.geometry.polytope.ConvexPolytope`)
and its Chebyshev centre call these kernels just as the boxes route does, each route in its
own mode (``clip_rings(merge=..., excess=...)``, ``inscribed_centres(solver=...)``) so that
each keeps its bits. A small batch of one is clipped in plain Python, operation for operation the
array code (faster on one polygon).

Examples
--------
>>> square = np.array([[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]])
>>> clip_rings(square, np.array([4]), np.array([[1.0]]), np.array([[0.0]]), np.array([[1.0]]),
...            np.array([1e-9]))[0].tolist()
[[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [0.0, 2.0]]
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ["SLOTS", "clip_rings", "inscribed_centres"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def clip_rings(rings: FloatArray, counts: NDArray[np.intp] | NDArray[np.int64], ux: FloatArray,
               uy: FloatArray, g: FloatArray, tol: FloatArray, active: BoolArray | None = None,
               merge: Literal["end", "each"] = "end",
               excess: Literal["elementwise", "matmul"] = "elementwise") -> list[FloatArray]:
    """Cut every agent's convex polygon by its halfplanes ``u.p <= g`` (unit ``u = (ux, uy)``).

    ``rings (B, V, 2)`` holds counter-clockwise polygons of ``counts[b]`` vertices (0: empty).
    Each agent is clipped by its most violated halfplane again and again; after each cut the
    halfplanes its polygon satisfies are dropped for good (the polygon only shrinks). A vertex
    within ``tol`` of a line counts as inside and stays where it is, so polygons that collapse
    to a segment or a point survive rounding. Consecutive vertices closer than ``tol`` (per
    coordinate) are merged once at the end (``merge="end"``, the boxes route and ``klevel``)
    or after every cut of a ring (``merge="each"``, the general route's 2D intersection,
    :meth:`~cpih_net.geometry.polytope.ConvexPolytope.from_halfspaces`); the two give the
    same polygon up to rounding, not the same bits. ``active`` (default all) masks halfplanes
    out. The excesses (which halfplane cuts next, which are dropped) are computed
    elementwise (``excess="elementwise"``) or, as the general route always did, ring by ring
    as the matrix product of the ring's vertices and its remaining halfplanes
    (``excess="matmul"``: BLAS rounds with a fused multiply-add in an order that depends on
    those shapes, and on a tie that picks the halfplane). Either way a ring's result does not
    depend on its batch.

    Examples
    --------
    A cut through a vertex leaves two copies of it, merged in either mode:

    >>> tri = np.array([[[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]]])
    >>> args = (np.array([3]), np.array([[1.0]]), np.array([[0.0]]), np.array([[0.0]]),
    ...         np.array([1e-9]))
    >>> clip_rings(tri, *args, merge="each")[0].tolist()
    [[0.0, 0.0], [0.0, 2.0]]
    """
    if merge not in ("end", "each"):
        raise ValueError(f"merge must be 'end' or 'each', not {merge!r}")
    if excess not in ("elementwise", "matmul"):
        raise ValueError(f"excess must be 'elementwise' or 'matmul', not {excess!r}")
    each, matmul = merge == "each", excess == "matmul"
    n = np.asarray(counts, dtype=np.intp).copy()
    if rings.shape[0] == 1 and rings.shape[1] + g.shape[1] <= ONE_RING_AT_MOST:
        return [_clip_one(rings[0, :n[0]], ux[0], uy[0], g[0], float(tol[0]),
                          None if active is None else active[0], each, matmul)]
    if g.shape[1] == 0 or rings.shape[1] == 0:
        if each:  # no cut, nothing merged
            return _rings_of(rings[:, :, 0], rings[:, :, 1], n)
        return _merged_rings(rings[:, :, 0], rings[:, :, 1], n, tol)
    rows = np.arange(rings.shape[0])
    px, py = _pad_with_first(np.ascontiguousarray(rings[:, :, 0]),
                             np.ascontiguousarray(rings[:, :, 1]), n)
    active = np.ones(g.shape, dtype=bool) if active is None else active.copy()
    active[n == 0] = False
    if active.sum() < 0.7 * active.size:
        keep = np.nonzero(active.any(axis=0))[0]
        ux, uy, g, active = ux[:, keep], uy[:, keep], g[:, keep], active[:, keep]
    whole, tol_all = rings.shape[0], tol
    index = rows  # the original row of every working row
    finished: list[tuple[NDArray[np.intp], FloatArray, FloatArray, NDArray[np.intp]]] = []
    with np.errstate(invalid="ignore", over="ignore"):
        reach_of_u = float(np.max(np.abs(ux) + np.abs(uy), initial=0.0))
    tol_col = tol[:, None]
    while active.shape[1]:
        if matmul:
            over = _matmul_excess(px, py, n, ux, uy, g, active)
        else:
            # the padding repeats vertex 0, so the largest reach over all slots is the polygon's
            reach = px[:, :, None] * ux[:, None, :]
            reach += py[:, :, None] * uy[:, None, :]
            over = reach.max(axis=1)
            over -= g
        over[~active] = -np.inf
        j = over.argmax(axis=1)
        worst = over[rows, j]
        cut = worst > tol
        if not cut.any():
            break
        if DROP_DONE and (~cut).sum() >= max(1, rows.size // 8):
            # rows that are done leave the batch: what the loop would still do to them
            # (a cut at 1e300) provably keeps every vertex
            leave = ~cut & _far_cut_keeps(px, py, n, reach_of_u, tol)
            if leave.any():
                finished.append((index[leave], px[leave], py[leave], n[leave]))
                stay = ~leave
                index, px, py, n = index[stay], px[stay], py[stay], n[stay]
                ux, uy, g, active = ux[stay], uy[stay], g[stay], active[stay]
                over, j, cut, tol = over[stay], j[stay], cut[stay], tol[stay]
                tol_col, rows = tol[:, None], np.arange(index.size)
        active &= over > tol_col
        active[rows, j] = False
        b = g[rows, j]
        b[~cut] = 1e300  # agents that are done are "cut" by a halfplane that keeps everything
        px, py, n = _clip_once(px, py, n, ux[rows, j], uy[rows, j], b, tol_col)
        if each:
            px, py, n = _merged(px, py, n, tol_col, cut)
        active[n == 0] = False
        alive = active.any(axis=0)
        if alive.sum() < 0.7 * alive.size:  # drop the columns no agent needs any more
            if not alive.any():
                break
            keep = np.nonzero(alive)[0]
            ux, uy, g, active = ux[:, keep], uy[:, keep], g[:, keep], active[:, keep]
    if finished:  # every row back in its place (only a ring's first n slots are read)
        finished.append((index, px, py, n))
        width = max(part[1].shape[1] for part in finished)
        px, py = np.zeros((whole, width)), np.zeros((whole, width))
        n = np.zeros(whole, dtype=np.intp)
        for at, qx, qy, count in finished:
            px[at, :qx.shape[1]], py[at, :qy.shape[1]], n[at] = qx, qy, count
    return _rings_of(px, py, n) if each else _merged_rings(px, py, n, tol_all)


#: Whether :func:`clip_rings` takes the rings that are done out of its batch (off: they go
#: on being "cut" by a halfplane that keeps them, as they always did; the tests compare the
#: two bit for bit).
DROP_DONE = True


def _far_cut_keeps(px: FloatArray, py: FloatArray, n: NDArray[np.intp], reach_of_u: float,
                   tol: FloatArray) -> BoolArray:
    """The rings that a cut ``u.p <= 1e300`` by any of the batch's directions leaves as they
    are: finite vertices with ``(|p_x| + |p_y|) max(|u_x| + |u_y|) <= 1e299`` and
    ``tol >= 0`` (every side ``u.p - 1e300`` is then below ``-8e299``, every vertex inside);
    an empty ring always."""
    valid = SLOTS[None, :px.shape[1]] < n[:, None]
    with np.errstate(invalid="ignore", over="ignore"):
        size = np.where(valid, np.abs(px) + np.abs(py), 0.0).max(axis=1, initial=0.0)
        return np.asarray((n == 0) | ((size * reach_of_u <= 1e299) & (tol >= 0)))


#: Vertex slot numbers (a polygon cut by K halfplanes has at most 4 + K vertices).
SLOTS = np.arange(1 << 16)

#: A batch of one with at most this many vertices plus halfplanes is clipped in plain Python
#: (:func:`_clip_one`): the same operations in the same order, so the same bits, and several
#: times faster than the array code on one small polygon (the general route's 2D intersection).
ONE_RING_AT_MOST = 256


def _matmul_excess(px: FloatArray, py: FloatArray, n: NDArray[np.intp], ux: FloatArray,
                   uy: FloatArray, g: FloatArray, active: BoolArray) -> FloatArray:
    """Every ring's excesses over its active halfplanes as ``(vertices @ normals.T - g).max``,
    one ring at a time with its own shapes (BLAS rounds by them); ``-inf`` elsewhere."""
    out = np.full(g.shape, -np.inf)
    for r in np.nonzero(n > 0)[0]:
        live = np.nonzero(active[r])[0]
        if live.size:
            P = np.column_stack([px[r, :n[r]], py[r, :n[r]]])
            U = np.column_stack([ux[r, live], uy[r, live]])
            out[r, live] = (P @ U.T - g[r, live]).max(axis=0)
    return out


def _clip_one(ring: FloatArray, ux: FloatArray, uy: FloatArray, g: FloatArray, tol: float,
              active: BoolArray | None, each: bool, matmul: bool) -> FloatArray:
    """:func:`clip_rings` on one ring (``ring (n, 2)``, halfplanes ``(K,)``), in Python floats.

    Every value is the batch code's, operation for operation: the excesses ``max_v (ux x +
    uy y) - g`` (elementwise, or the same matrix product as :func:`_matmul_excess`), the
    sides ``ux x + uy y - g``, the weights ``min(1, max(0, s0 / (s0 - s1)))`` and the
    crossings ``x0 + w (x1 - x0)``; the tests hold the two to the bit.
    """
    poly = [(float(x), float(y)) for x, y in ring]
    if active is not None:
        ux, uy, g = ux[active], uy[active], g[active]
    U = np.column_stack([ux, uy])
    while g.size and poly:
        P = np.array(poly)
        excess = ((P @ U.T - g).max(axis=0) if matmul
                  else (P[:, :1] * ux + P[:, 1:] * uy).max(axis=0) - g)
        j = int(np.argmax(excess))
        if not excess[j] > tol:
            break
        ax, ay, b = float(ux[j]), float(uy[j]), float(g[j])
        keep = excess > tol  # a satisfied halfplane stays satisfied: the polygon shrinks
        keep[j] = False
        ux, uy, g, U = ux[keep], uy[keep], g[keep], U[keep]
        poly = _cut_one(poly, ax, ay, b, tol)
        if each:
            poly = _merged_one(poly, tol)
    if not each:
        poly = _merged_one(poly, tol)
    return np.array(poly).reshape(-1, 2)


def _cut_one(poly: list[tuple[float, float]], ax: float, ay: float, b: float, tol: float
             ) -> list[tuple[float, float]]:
    """One Sutherland-Hodgman step on one ring, as :func:`_clip_once`."""
    side = [ax * x + ay * y - b for x, y in poly]
    n = len(poly)
    out: list[tuple[float, float]] = []
    for i in range(n):
        x0, y0 = poly[i]
        s0 = side[i]
        k = i + 1 if i + 1 < n else 0
        inside = s0 <= tol
        if inside:
            out.append((x0, y0))
        if inside != (side[k] <= tol):
            x1, y1 = poly[k]
            w = min(1.0, max(0.0, s0 / (s0 - side[k])))
            out.append((x0 + w * (x1 - x0), y0 + w * (y1 - y0)))
    return out


def _merged_one(poly: list[tuple[float, float]], tol: float) -> list[tuple[float, float]]:
    """One ring merged as by :func:`_apart`."""
    kept = [p for p, q in zip(poly, poly[1:] + poly[:1], strict=True)
            if abs(p[0] - q[0]) > tol or abs(p[1] - q[1]) > tol]
    return kept or poly[:1]


def _pad_with_first(px: FloatArray, py: FloatArray, n: NDArray[np.intp]
                    ) -> tuple[FloatArray, FloatArray]:
    """Fill every ring's unused slots with its first vertex (the largest reach is unchanged)."""
    unused = SLOTS[None, :px.shape[1]] >= n[:, None]
    return np.where(unused, px[:, :1], px), np.where(unused, py[:, :1], py)


def _clip_once(px: FloatArray, py: FloatArray, n: NDArray[np.intp], ax: FloatArray,
               ay: FloatArray, b: FloatArray, tol_col: FloatArray
               ) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
    """One Sutherland-Hodgman step: every agent's ring cut by its own halfplane.

    Vertex ``i`` emits itself if inside and the crossing point on edge ``(i, i + 1)`` if that
    edge crosses the line: two slots per vertex, compacted by one stable sort; the slots past
    a ring's end repeat its first vertex.
    """
    batch, cap = px.shape
    rows = np.arange(batch)[:, None]
    valid = SLOTS[None, :cap] < n[:, None]
    nxt = SLOTS[None, 1:cap + 1] % np.maximum(n, 1)[:, None]
    s0 = px * ax[:, None]
    s0 += py * ay[:, None]
    s0 -= b[:, None]
    in0 = s0 <= tol_col
    cross = (in0 != in0[rows, nxt]) & valid
    w = np.divide(s0, s0 - s0[rows, nxt], out=np.zeros_like(s0), where=cross)
    w = np.where(w > 0.0, w, 0.0)  # min(1, max(0, w)) as Python's: NaN (overflow) gives 0
    w = np.where(w < 1.0, w, 1.0)
    emit = np.empty((batch, 2 * cap), dtype=bool)
    emit[:, 0::2] = in0 & valid
    emit[:, 1::2] = cross
    total = emit.sum(axis=1)
    width = max(int(total.max()), 1)
    order = np.argsort(~emit, axis=1, kind="stable")[:, :width]
    order = np.where(SLOTS[None, :width] < total[:, None], order, order[:, :1])
    both = np.empty((batch, 2 * cap))
    both[:, 0::2] = px
    both[:, 1::2] = px + w * (px[rows, nxt] - px)
    qx = both[rows, order]
    both[:, 0::2] = py
    both[:, 1::2] = py + w * (py[rows, nxt] - py)
    qy = both[rows, order]
    return qx, qy, total


def _apart(px: FloatArray, py: FloatArray, n: NDArray[np.intp], tol_col: FloatArray
           ) -> BoolArray:
    """The vertices that stay: farther than ``tol`` (per coordinate) from their successor;
    of a ring whose vertices all merge, its first."""
    slots = SLOTS[None, :px.shape[1]]
    nxt = np.where(slots + 1 < n[:, None], slots + 1, 0)
    rows = np.arange(px.shape[0])[:, None]
    apart = (np.abs(px - px[rows, nxt]) > tol_col) | (np.abs(py - py[rows, nxt]) > tol_col)
    apart &= slots < n[:, None]
    none = ~apart.any(axis=1) & (n > 0)
    apart[none, 0] = True  # all merged: keep the first
    return apart


def _merged(px: FloatArray, py: FloatArray, n: NDArray[np.intp], tol_col: FloatArray,
            which: BoolArray) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
    """The rings ``which`` merged as by :func:`_apart`, compacted and padded with their first
    vertex again; the others unchanged."""
    keep = _apart(px, py, n, tol_col)
    keep[~which] = (SLOTS[None, :px.shape[1]] < n[:, None])[~which]
    total = keep.sum(axis=1)
    width = max(int(total.max()), 1)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    order = np.where(SLOTS[None, :width] < total[:, None], order, order[:, :1])
    rows = np.arange(px.shape[0])[:, None]
    return px[rows, order], py[rows, order], total


def _rings_of(px: FloatArray, py: FloatArray, n: NDArray[np.intp]) -> list[FloatArray]:
    """Each ring's first ``n[b]`` vertices as an ``(n[b], 2)`` array."""
    return [np.column_stack([px[b, :n[b]], py[b, :n[b]]]).reshape(-1, 2)
            for b in range(px.shape[0])]


def _merged_rings(px: FloatArray, py: FloatArray, n: NDArray[np.intp], tol: FloatArray
                  ) -> list[FloatArray]:
    """Each ring with vertices within ``tol`` (per coordinate) of their successor dropped;
    a ring whose vertices all merge keeps its first."""
    if px.shape[1] == 0:
        return [np.zeros((0, 2)) for _ in range(px.shape[0])]
    apart = _apart(px, py, n, tol[:, None])
    both = np.empty((px.shape[0], px.shape[1], 2))
    both[:, :, 0], both[:, :, 1] = px, py
    # every ring's kept vertices, row after row, then cut into the rings (row b's slice is
    # both[b][apart[b]], without a boolean index per ring)
    flat = both[apart]
    ends = np.cumsum(apart.sum(axis=1)).tolist()
    return [flat[start:end] for start, end in zip([0, *ends[:-1]], ends, strict=True)]


# ---------------------------------------------------------------------------------------------
# inscribed discs


def inscribed_centres(ax: FloatArray, ay: FloatArray, b: FloatArray, valid: BoolArray,
                      bound: FloatArray, solver: Literal["cramer", "lu"] = "cramer"
                      ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """The centre of the largest disc inside ``{p : ax p_x + ay p_y <= b}`` for every row.

    ``ax, ay, b`` are ``(B, K)`` (unit normals; ``valid`` masks the padding). The optimum of
    ``max r : a.p + r <= b`` is attained where three constraints are tight: every triple's
    3x3 system ``[a 1] (p, r) = b`` is solved (``|det| <= 1e-12``: skipped) and the feasible
    solution (every slack ``>= -bound``) with the largest radius is taken, the first such
    triple in lexicographic order on a tie. ``solver`` is the 3x3 arithmetic: ``"cramer"``
    (the boxes route, in each ring's centred frame) or ``"lu"`` (LAPACK's LU with partial
    pivoting, ``numpy.linalg.solve``: the general route's 2D Chebyshev centre, in the
    polytope's SVD frame; its slacks, as that route always computed them, are a matrix
    product per row); the two agree up to rounding. Returns the centres' coordinates
    ``(B,)`` each and whether one was found.

    Examples
    --------
    >>> ax = np.array([[1.0, 0.0, -1.0, 0.0]]); ay = np.array([[0.0, 1.0, 0.0, -1.0]])
    >>> px, py, found = inscribed_centres(ax, ay, np.array([[3.0, 1.0, 1.0, 1.0]]),
    ...                                   np.ones((1, 4), dtype=bool), np.array([1e-9]))
    >>> float(py[0]), bool(found[0])
    (0.0, True)
    >>> _, py, found = inscribed_centres(ax, ay, np.array([[3.0, 1.0, 1.0, 1.0]]),
    ...                                  np.ones((1, 4), dtype=bool), np.array([1e-9]), "lu")
    >>> float(py[0]), bool(found[0])
    (0.0, True)
    """
    if solver not in ("cramer", "lu"):
        raise ValueError(f"solver must be 'cramer' or 'lu', not {solver!r}")
    i, j, k = _triples_of(ax.shape[1])
    if i.size == 0:  # fewer than three constraints: no vertex of the (p, r) problem
        nothing = np.zeros(ax.shape[0])
        return nothing, nothing.copy(), np.zeros(ax.shape[0], dtype=bool)
    live = valid[:, i] & valid[:, j] & valid[:, k]
    if solver == "cramer" and FLAT_TRIPLES:
        return _inscribed_by_live_triples(ax, ay, b, valid, bound, live, (i, j, k))
    if solver == "cramer":
        px, py, r = _cramer(ax, ay, b, i, j, k, live)
        slack = (b[:, None, :] - ax[:, None, :] * px[:, :, None]
                 - ay[:, None, :] * py[:, :, None] - r[:, :, None])
        feasible = live & np.all((slack >= -bound[:, None, None]) | ~valid[:, None, :], axis=2)
    else:
        px, py, r = _lu(ax, ay, b, i, j, k, live)
        feasible = np.zeros(live.shape, dtype=bool)
        for row in np.nonzero(live.any(axis=1))[0]:
            # as the general route always did: the slacks as a matrix product of the regular
            # triples' solutions and the halfplanes (BLAS rounds by those shapes)
            S = np.column_stack([px[row], py[row], r[row]])[live[row]]
            U = np.column_stack([ax[row, valid[row]], ay[row, valid[row]]])
            slack = b[row, valid[row]][None, :] - S[:, :2] @ U.T - S[:, 2:3]
            feasible[row, live[row]] = np.all(slack >= -bound[row], axis=1)
    best = np.where(feasible, r, -np.inf).argmax(axis=1)
    pick = np.arange(ax.shape[0])
    return px[pick, best], py[pick, best], feasible[pick, best]


#: Whether :func:`inscribed_centres` (``"cramer"``) solves only every row's own triples of
#: valid constraints (off: every triple of the padded width, as it always did; the tests
#: compare the two bit for bit).
FLAT_TRIPLES = True


def _inscribed_by_live_triples(ax: FloatArray, ay: FloatArray, b: FloatArray, valid: BoolArray,
                               bound: FloatArray, live: BoolArray,
                               triples: tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]
                               ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """:func:`inscribed_centres` by Cramer's rule on the ``(row, triple)`` pairs of valid
    constraints only (a ring of ``n`` edges in a batch padded to ``cap`` has ``C(n, 3)`` of
    the ``C(cap, 3)``): the same values elementwise, and the same choice, the first triple in
    lexicographic order with the largest feasible radius; a row whose largest is ``-inf``
    (none feasible, or only ``r = -inf``) gets triple ``(0, 1, 2)``'s values, as ``argmax``
    over all its triples gives."""
    i, j, k = triples
    rows, at = np.nonzero(live)  # grouped by row, each row's triples in lexicographic order
    ti, tj, tk = i[at], j[at], k[at]
    px, py, r, regular = _cramer_of(ax, ay, b, rows, ti, tj, tk, np.ones(rows.size, bool))
    slack = b[rows] - ax[rows] * px[:, None] - ay[rows] * py[:, None] - r[:, None]
    feasible = regular & np.all((slack >= -bound[rows, None]) | ~valid[rows], axis=1)
    value = np.where(feasible, r, -np.inf)
    batch = ax.shape[0]
    top = np.full(batch, -np.inf)
    if rows.size:
        first_of_row, starts = np.unique(rows, return_index=True)
        top[first_of_row] = np.maximum.reduceat(value, starts)
    chosen = top > -np.inf
    # triple (0, 1, 2) of every row, as the padded route computes it (its live mask included)
    zero = np.zeros(batch, dtype=np.intp)
    every = np.arange(batch)
    px0, py0, r0, regular0 = _cramer_of(ax, ay, b, every, zero, zero + 1, zero + 2, live[:, 0])
    slack0 = b - ax * px0[:, None] - ay * py0[:, None] - r0[:, None]
    found = regular0 & np.all((slack0 >= -bound[:, None]) | ~valid, axis=1)
    out_x, out_y = px0, py0
    if chosen.any():
        best = np.nonzero((value == top[rows]) & chosen[rows])[0]
        picked_rows, first = np.unique(rows[best], return_index=True)
        pick = best[first]
        out_x, out_y = px0.copy(), py0.copy()
        out_x[picked_rows], out_y[picked_rows] = px[pick], py[pick]
        found = found.copy()
        found[picked_rows] = True
    return out_x, out_y, found


def _cramer_of(ax: FloatArray, ay: FloatArray, b: FloatArray, rows: NDArray[np.intp],
               i: NDArray[np.intp], j: NDArray[np.intp], k: NDArray[np.intp], live: BoolArray
               ) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
    """:func:`_cramer` on the pairs ``(rows[l], (i[l], j[l], k[l]))`` whose ``live[l]`` says
    whether the triple is one of valid constraints: ``(p_x, p_y, r)`` and which are live and
    regular (the others divided by 1, as there)."""
    return _cramer_solved(ax[rows, i], ay[rows, i], b[rows, i], ax[rows, j], ay[rows, j],
                          b[rows, j], ax[rows, k], ay[rows, k], b[rows, k], live)


def _cramer(ax: FloatArray, ay: FloatArray, b: FloatArray, i: NDArray[np.intp],
            j: NDArray[np.intp], k: NDArray[np.intp], live: BoolArray
            ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Every triple's ``(p_x, p_y, r)`` by Cramer's rule; ``live`` loses the singular ones."""
    px, py, r, regular = _cramer_solved(ax[:, i], ay[:, i], b[:, i], ax[:, j], ay[:, j],
                                        b[:, j], ax[:, k], ay[:, k], b[:, k], live)
    live[...] = regular
    return px, py, r


def _cramer_solved(a1x: FloatArray, a1y: FloatArray, b1: FloatArray, a2x: FloatArray,
                   a2y: FloatArray, b2: FloatArray, a3x: FloatArray, a3y: FloatArray,
                   b3: FloatArray, live: BoolArray
                   ) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
    """Cramer's rule for ``a_q.p + r = b_q`` (q = 1, 2, 3), elementwise: ``(p_x, p_y, r)`` and
    which systems are ``live`` and regular (the others divided by 1)."""
    det = a1x * (a2y - a3y) - a1y * (a2x - a3x) + (a2x * a3y - a3x * a2y)
    regular = live & (np.abs(det) > 1e-12)
    safe = np.where(regular, det, 1.0)
    px = (b1 * (a2y - a3y) - a1y * (b2 - b3) + (b2 * a3y - b3 * a2y)) / safe
    py = (a1x * (b2 - b3) - b1 * (a2x - a3x) + (a2x * b3 - a3x * b2)) / safe
    r = (a1x * (a2y * b3 - a3y * b2) - a1y * (a2x * b3 - a3x * b2) + b1 * (a2x * a3y - a3x * a2y)) / safe
    return px, py, r, regular


def _lu(ax: FloatArray, ay: FloatArray, b: FloatArray, i: NDArray[np.intp],
        j: NDArray[np.intp], k: NDArray[np.intp], live: BoolArray
        ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Every triple's ``(p_x, p_y, r)`` by LAPACK's LU (each 3x3 system on its own, so the
    bits do not depend on the batch); ``live`` loses the singular ones (the LU's determinant)."""
    system = np.stack([np.stack([ax[:, t], ay[:, t], np.ones(ax[:, t].shape)], axis=-1)
                       for t in (i, j, k)], axis=-2)  # (B, T, 3, 3): a triple's rows [a 1]
    rhs = np.stack([b[:, i], b[:, j], b[:, k]], axis=-1)
    # the padding's systems are zeroed (singular), whatever it holds
    live &= np.abs(np.linalg.det(np.where(live[..., None, None], system, 0.0))) > 1e-12
    solution = np.zeros(rhs.shape)
    if live.any():
        solution[live] = np.linalg.solve(system[live], rhs[live][..., None])[..., 0]
    return solution[..., 0], solution[..., 1], solution[..., 2]


@lru_cache(maxsize=32)
def _triples_of(k: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    idx = np.array([(a, b, c) for a in range(k) for b in range(a + 1, k) for c in range(b + 1, k)],
                   dtype=np.intp).reshape(-1, 3)
    return idx[:, 0], idx[:, 1], idx[:, 2]
