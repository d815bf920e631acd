"""The planar depth region of points and boxes by vertex refinement, output-sensitive.

For boxes ``c_i + [-h_i, h_i]`` (``h_i = 0``: a point) in the plane, the safe region is
``S = {p : u.p <= g(u) for every direction u}`` (``docs/geometry.md``), ``g(u)`` the t-th
largest lowest value ``m_i(u) = u.c_i - |u|.h_i`` (with self-trust
``max(m_own(u), t-th largest of the others)``). In the closed quadrant of directions with
signs ``s`` every box has the single lowest corner ``L_i = c_i - s*h_i``, so there ``g`` is the
t-th level of the points ``L_i``: linear while the holder of the t-th place stays the same,
bending only where another corner crosses the holder's line, and at the axes.

Instead of listing every bend (the k-level has ``O(n t^(1/3))`` of them, the pair sweep costs
``O(n^2 log n)`` time and memory), :func:`depth_ring` refines a polygon that always contains
``S``:

1. start from the box of the four axis constraints cut by a small fan of fixed directions
   (every direction gives a valid constraint, so the polygon contains ``S``);
2. test every new vertex ``v`` with the *depth oracle* (:func:`violations`): per quadrant,
   corner ``i`` covers the arc of directions ``u`` with ``u.(L_i - v) >= -tau``; ``v`` is in
   ``S`` (within ``tau``) iff every direction is covered ``t`` times (the own box counting
   ``t``). One sort of ``2 n`` arc ends per vertex and quadrant: ``O(n log n)``;
3. for a vertex that fails, at a direction ``u`` of least cover, the holder ``j`` of the
   t-th place at ``u`` and the first corner to cross its line turning either way give the two
   bends ``b1, b2`` around ``u`` (or the quadrant's axes): ``g`` is linear on the cone between
   them, so ``u = a b1 + b b2`` (``a, b >= 0``) and ``v`` violates ``b1`` or ``b2`` by at least
   its violation at ``u`` over ``a + b``. Both are added (and ``u`` itself when the cone is
   wider than ``2 pi / 3``), the polygon is clipped by them, and the new vertices are tested.

Every constraint added is valid, so the polygon always contains ``S``; it stops when every
vertex passes the oracle, and then, being the convex hull of points of ``S`` (within
``tau``), it *is* ``S`` within the tolerance: exact in the sense of the numerical model,
flat and empty regions included. Only bends of ``g`` are added (finitely many), so the loop
ends; an iteration cap hands pathological inputs back to the caller's general route.
Memory is ``O(n V)`` for ``V`` vertices tested at once: no ``n x n`` array.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cpih_net.geometry.polytope import ConvexPolytope
from cpih_net.geometry.rings import clip_rings

__all__ = ["depth_ring", "eroded_ring", "planar_region", "violations"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

HALF_PI = 0.5 * math.pi

#: Quadrant signs in counter-clockwise order; quadrant ``q`` spans angles
#: ``[q pi / 2, (q + 1) pi / 2]``.
QUADRANTS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])

#: The oracle's tolerance in clipping tolerances: a vertex the clip keeps within ``tol`` of a
#: line must pass.
ORACLE_SLACK = 4.0

#: Fixed directions of the first cut.
FAN = 32

#: Refinement rounds before giving up (the caller then takes its general route).
MAX_ROUNDS = 200

#: Vertices (or directions) against ``n`` corners at once: at most 16, and about
#: ``_BLOCK_CELLS / n`` but at least 4 (memory ``O(16 n)`` values). The passes are bound by
#: memory traffic, so arrays that stay in the cache are faster than fewer, larger ones.
_BLOCK_CELLS = 8192


def _block(n: int) -> int:
    """How many vertices or directions go against ``n`` corners at once."""
    return max(4, min(16, _BLOCK_CELLS // max(n, 1)))


def lowest_values(ux: FloatArray, uy: FloatArray, c: FloatArray,
                  h: FloatArray | None) -> FloatArray:
    """``m_i(u) = u.c_i - |u|.h_i`` for directions ``(K,)`` and boxes ``(n, 2)`` (``h`` None:
    points): ``(K, n)``."""
    out = ux[:, None] * c[None, :, 0]
    out += uy[:, None] * c[None, :, 1]
    if h is not None:
        out -= np.abs(ux)[:, None] * h[None, :, 0] + np.abs(uy)[:, None] * h[None, :, 1]
    return out


def level(ux: FloatArray, uy: FloatArray, c: FloatArray, h: FloatArray | None, t: int,
          own: int | None) -> FloatArray:
    """``g(u)`` for every direction ``(K,)``, :func:`_block` directions at a time."""
    size = _block(c.shape[0])
    if ux.shape[0] > size:
        return np.concatenate([level(ux[k:k + size], uy[k:k + size], c, h, t, own)
                               for k in range(0, ux.shape[0], size)])
    m = lowest_values(ux, uy, c, h)
    n = c.shape[0]
    if own is None:
        m.partition(n - t, axis=1)
        return np.asarray(m[:, n - t])
    mine = m[:, own].copy()
    if t > n - 1:
        return mine
    m[:, own] = -np.inf
    m.partition(n - t, axis=1)
    return np.asarray(np.maximum(mine, m[:, n - t]))


def violations(v: FloatArray, c: FloatArray, h: FloatArray | None, t: int, own: int | None,
               tau: float) -> tuple[BoolArray, FloatArray]:
    """The depth oracle: which points ``v (V, 2)`` fail, and where.

    With boxes (``h (n, 2)``) one sweep per quadrant, with points (``h`` None) one over the
    whole circle. Returns ``failed (V, W)`` and ``angle (V, W)`` (``W`` = 4 quadrants or
    1): whether some direction ``u`` there has ``u.v > g(u) + tau`` (up to the rounding of
    the angles), and the pseudo-angle (:func:`_pseudo_angle`, in ``[q, q + 1]`` for quadrant
    ``q``) of a direction of least cover (meaningful where ``failed``).
    """
    nv = v.shape[0]
    windows: list[int | None] = [None] if h is None else [0, 1, 2, 3]
    failed = np.zeros((nv, len(windows)), dtype=bool)
    angle = np.zeros((nv, len(windows)))
    size = _block(c.shape[0])
    for start in range(0, nv, size):
        block = v[start:start + size]
        rows = slice(start, start + block.shape[0])
        for k, q in enumerate(windows):
            corners = c if q is None or h is None else c - QUADRANTS[q] * h
            failed[rows, k], angle[rows, k] = _sweep(block, corners, q, own, t, tau)
    return failed, angle


def _pseudo_angle(x: FloatArray, y: FloatArray) -> FloatArray:
    """A cheap angle in ``[0, 4)``, increasing with the true angle: ``1 - x / (|x| + |y|)``
    in the upper half-plane, ``3 + x / (|x| + |y|)`` in the lower one. The axes are at the
    exact integers 0 to 3 (quadrant ``q`` spans ``[q, q + 1]``)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        r = x / (np.abs(x) + np.abs(y))
    return np.asarray(np.where(y >= 0, 1.0 - r, 3.0 + r))


def _from_pseudo_angle(p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """A unit vector at pseudo-angle ``p`` (the inverse of :func:`_pseudo_angle`)."""
    p = np.mod(p, 4.0)
    upper = p <= 2.0
    x = np.where(upper, 1.0 - p, p - 3.0)
    y = np.where(upper, 1.0 - np.abs(x), np.abs(x) - 1.0)
    length = np.hypot(x, y)
    return x / length, y / length


_ONE_BITS = np.array([1.0]).view(np.int64)[0]


def _encode(coord: FloatArray, tag: int) -> NDArray[np.int64]:
    """Sort keys that order by ``coord`` (in ``[-1, 10]``), then by ``tag`` (0 to 3)."""
    bits = (coord + 2.0).view(np.int64) - _ONE_BITS
    return np.asarray(bits * 4 + tag)


def _decode(key: NDArray[np.int64]) -> FloatArray:
    return np.asarray(((key >> 2) + _ONE_BITS).view(np.float64) - 2.0)


#: The smallest key of a coordinate above 0, and the smallest of a coordinate at or past the
#: window's end (1 for a quadrant, 4 for the whole circle): ``coord > 0`` and ``coord < end``
#: compared on the keys (``coord + 2`` is exact from the key, so these are the same tests).
_KEY_ABOVE_ZERO = int(_encode(np.array([0.0]), 3)[0]) + 1
_KEY_END = {1.0: int(_encode(np.array([1.0]), 0)[0]), 4.0: int(_encode(np.array([4.0]), 0)[0])}


def _sweep(v: FloatArray, corners: FloatArray, q: int | None, own: int | None, t: int,
           tau: float) -> tuple[BoolArray, FloatArray]:
    """:func:`violations` in quadrant ``q`` (``corners``: the lowest corners there), or over
    the whole circle (``q`` None).

    Corner ``i`` leaves uncovered the open arc of directions ``u`` with
    ``u.(L_i - v) < -tau``, from ``cos(d) perp(w) - sin(d) w`` to ``-cos(d) perp(w) -
    sin(d) w`` counter-clockwise (``w = L_i - v``, ``sin(d) = tau / |w|``; no arc when
    ``|w| <= tau``). ``v`` fails where the uncovered weight (the own box ``t``, the others
    ``1``) exceeds the total less ``t``. In pseudo-angles relative to the window's start the
    arcs' ends are sorted as integer keys (closings before openings at equal angles: the arcs
    are open); the count starts at the weight of the arcs that wrap past the start.
    Candidates: the window's start and every opening inside the window.

    Memory traffic, not arithmetic, is most of the cost: in place where numpy is fast in place
    (not for masked ufuncs, ten times slower than ``np.where``), int32 counts.
    """
    nv, n = v.shape[0], corners.shape[0]
    wx = corners[None, :, 0] - v[:, None, 0]
    wy = corners[None, :, 1] - v[:, None, 1]
    r = wx * wx
    r += wy * wy
    np.sqrt(r, out=r)  # |w|
    far = r > tau
    sin = np.divide(tau, np.where(far, r, np.inf), out=r)
    cos = sin * sin
    np.subtract(1.0, cos, out=cos)
    np.sqrt(cos, out=cos)
    cwx, cwy = cos * wx, cos * wy
    swx, swy = np.multiply(sin, wx, out=wx), np.multiply(sin, wy, out=wy)
    x = np.negative(cwy)
    x -= swx
    y = cwx - swy
    opening = _pseudo_angle(x, y)  # of (-cwy - swx, cwx - swy)
    np.subtract(cwy, swx, out=x)
    np.negative(cwx, out=y)
    y -= swy
    closing = _pseudo_angle(x, y)  # of (cwy - swx, -cwx - swy)
    if q:
        opening -= q
        opening += np.where(opening < 0, 4.0, 0.0)
        closing -= q
        closing += np.where(closing < 0, 4.0, 0.0)
    wrapped = closing < opening
    wrapped &= far
    initial = wrapped.sum(axis=1, dtype=np.int32)
    if own is not None:
        initial += (t - 1) * wrapped[:, own]
    # no arc: both ends after everything, no step (masked ufuncs are slow: np.where)
    ends = np.concatenate([np.where(far, closing, 5.0), np.where(far, opening, 5.0)], axis=1)
    ends += 2.0  # the keys of _encode, in place: closings then openings
    keys = ends.view(np.int64)
    keys -= _ONE_BITS
    keys <<= 2
    keys[:, :n] += 1
    keys[:, n:] += 2
    if own is not None:
        keys[:, n + own] += 1  # tag 3: the own box opens after the others
        keys[:, own] -= 1  # tag 0: and closes before them
    keys.sort(axis=1)
    tags = keys & 3
    running = np.take(np.array([-t, -1, 1, t], dtype=np.int32), tags)
    np.cumsum(running, axis=1, out=running)
    running += initial[:, None]
    width = 4.0 if q is None else 1.0
    candidate = tags >= 2
    candidate &= keys < _KEY_END[width]
    scores = np.where(candidate, running, np.int32(-1))
    best = scores.argmax(axis=1)
    rows = np.arange(nv)
    peak = scores[rows, best]
    at_start = initial >= peak
    peak = np.maximum(peak, initial)
    limit = n - 1 if own is not None else n - t
    failed = peak > limit
    here = np.where(at_start, 0.0, np.clip(_decode(keys[rows, best]), 0.0, width))
    # the next event after the candidate (the first event above 0 for the start)
    first_above = np.argmax(keys >= _KEY_ABOVE_ZERO, axis=1)
    nxt = np.where(at_start, first_above, best + 1)
    has_next = nxt < keys.shape[1]
    after = np.clip(_decode(keys[rows, np.minimum(nxt, keys.shape[1] - 1)]), 0.0, width)
    after = np.where(has_next & (after > here), after, width)
    return failed, (0 if q is None else q) + 0.5 * (here + after)


#: The bends go to the clip in blocks of this many directions (each block's counter-clockwise
#: bends, its clockwise ones, its wide directions): the order of the first version, whose
#: rings this keeps bit for bit (a clip's rounding depends on the order of its lines).
_BEND_ORDER_BLOCK = 16


def _bends(theta: FloatArray, quadrant: IntArray | None, c: FloatArray, h: FloatArray | None,
           t: int, own: int | None) -> tuple[FloatArray, FloatArray]:
    """The bends of ``g`` on either side of each direction ``theta`` (radians, in
    ``quadrant``; ``None``: points, no quadrants): unit directions, per block of
    ``_BEND_ORDER_BLOCK`` directions the counter-clockwise ones, then the clockwise ones, then
    ``theta`` itself where the cone between them is wider than ``2 pi / 3``.

    The holder ``j`` of the t-th place at ``theta`` keeps it until another corner crosses
    its line, at the turn where the direction is normal to ``L_k - L_j``; the first such
    turn either way (or the quadrant's border, an axis) is the bend.
    """
    count = theta.shape[0]
    ux, uy = np.cos(theta), np.sin(theta)
    # per direction and side: the first crossing corner's d = L_k - L_j and (a, b), and
    # whether there is none (the arrays against all corners, in blocks: bounded memory)
    found = np.empty((2, 4, count))
    none = np.empty((2, count), dtype=bool)
    size = _block(c.shape[0])
    for start in range(0, count, size):
        rows = slice(start, start + size)
        found[:, :, rows], none[:, rows] = _crossings(
            ux[rows], uy[rows], None if quadrant is None else quadrant[rows], c, h, t, own)
    (ex1, ey1, a1, b1), (ex2, ey2, a2, b2) = found

    def turn(ak: FloatArray, bk: FloatArray) -> FloatArray:
        """The counter-clockwise turn to the normal of ``d_k``: the angle of ``(-b, a)``
        taken in the upper half-plane."""
        return np.where(ak == 0, 0.0, np.arctan2(np.abs(ak), -bk * np.sign(ak)))

    phi1 = np.where(none[0], np.inf, turn(a1, b1))
    phi2 = np.where(none[1], np.inf, np.where(a2 == 0, 0.0, math.pi - turn(a2, b2)))
    if quadrant is None:
        border_ccw = border_cw = np.full(count, math.pi)
    else:
        low = quadrant * HALF_PI
        border_ccw, border_cw = low + HALF_PI - theta, theta - low
    sides = []
    for phi, ex, ey, border, sign in ((phi1, ex1, ey1, border_ccw, 1.0),
                                      (phi2, ex2, ey2, border_cw, -1.0)):
        axis = phi >= border
        target = theta + sign * np.minimum(phi, border)
        length = np.hypot(ex, ey)
        safe = np.where(length > 0, length, 1.0)
        nx, ny = -ey / safe, ex / safe  # the pair's normal, turned towards the target angle
        flip = nx * np.cos(target) + ny * np.sin(target) < 0
        nx, ny = np.where(flip, -nx, nx), np.where(flip, -ny, ny)
        if quadrant is None:
            axis_x, axis_y = ux, uy  # no crossing at all: every point on the holder
        else:
            edge = np.where(sign > 0, quadrant + 1, quadrant) % 4
            axis_x = np.array([1.0, 0.0, -1.0, 0.0])[edge]
            axis_y = np.array([0.0, 1.0, 0.0, -1.0])[edge]
        sides.append(np.column_stack([np.where(axis, axis_x, nx), np.where(axis, axis_y, ny)]))
    wide = np.minimum(phi1, border_ccw) + np.minimum(phi2, border_cw) > 2.0 * math.pi / 3.0
    itself = np.column_stack([ux, uy])
    out = []
    for start in range(0, count, _BEND_ORDER_BLOCK):
        rows = slice(start, start + _BEND_ORDER_BLOCK)
        out += [sides[0][rows], sides[1][rows], itself[rows][wide[rows]]]
    both = np.vstack(out) if out else np.zeros((0, 2))
    return both[:, 0].copy(), both[:, 1].copy()


def _crossings(ux: FloatArray, uy: FloatArray, quadrant: IntArray | None, c: FloatArray,
               h: FloatArray | None, t: int, own: int | None
               ) -> tuple[FloatArray, BoolArray]:
    """For :func:`_bends`, directions ``(F,)`` against all corners: the holder ``j`` of the
    t-th place and the first corner ``k`` to cross its line either way, as ``(2, 4, F)``
    (per side: ``d = L_k - L_j`` and its coordinates ``(a, b)`` in the frame of ``u``) and
    ``(2, F)``: whether no corner crosses that way."""
    count = ux.shape[0]
    rows = np.arange(count)
    if quadrant is None or h is None:
        lx, ly = np.broadcast_to(c[None, :, 0], (count, c.shape[0])), \
            np.broadcast_to(c[None, :, 1], (count, c.shape[0]))
    else:
        s = QUADRANTS[quadrant]  # (F, 2)
        lx = c[None, :, 0] - s[:, 0, None] * h[None, :, 0]
        ly = c[None, :, 1] - s[:, 1, None] * h[None, :, 1]
    values = ux[:, None] * lx
    values += uy[:, None] * ly
    n = c.shape[0]
    if own is None:
        holder = np.argpartition(np.negative(values, out=values), t - 1, axis=1)[:, t - 1]
    elif t > n - 1:
        holder = np.full(count, own)
    else:
        others = values.copy()
        others[:, own] = -np.inf
        top = np.argpartition(-others, t - 1, axis=1)[:, t - 1]
        holder = np.where(values[:, own] >= others[rows, top], own, top)
    dx = lx - lx[rows, holder][:, None]
    dy = ly - ly[rows, holder][:, None]
    # In the frame of u, d = L_k - L_j is (a, b) (along u, along u turned a quarter); the
    # direction turned by phi is normal to d when tan(phi) = -a / b: the first such turn
    # counter-clockwise has the smallest b / a, clockwise the largest (a = 0: a tie now).
    a = dx * ux[:, None]
    a += dy * uy[:, None]
    b = dy * ux[:, None]
    b -= dx * uy[:, None]
    apart = dx != 0
    apart |= dy != 0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio_ccw = b / a
    tie = a == 0
    tie &= apart
    ratio_cw = ratio_ccw.copy()
    together = ~apart
    np.putmask(ratio_ccw, together, np.inf)
    np.putmask(ratio_ccw, tie, -np.inf)
    np.putmask(ratio_cw, together, -np.inf)
    np.putmask(ratio_cw, tie, np.inf)
    k1, k2 = ratio_ccw.argmin(axis=1), ratio_cw.argmax(axis=1)
    none = np.array([~apart[rows, k1] | (ratio_ccw[rows, k1] == np.inf),
                     ~apart[rows, k2] | (ratio_cw[rows, k2] == -np.inf)])
    found = np.array([[dx[rows, k], dy[rows, k], a[rows, k], b[rows, k]] for k in (k1, k2)])
    return found, none


def depth_ring(c: FloatArray, h: FloatArray | None, t: int, own: int | None, tol: float,
               clip: tuple[FloatArray, FloatArray] | None = None) -> FloatArray | None:
    """The safe region of boxes ``c (n, 2)``, ``h (n, 2) >= 0`` (``None``: points) at level
    ``t`` as a counter-clockwise ring (zero rows: empty), in a frame where ``tol`` is the
    absolute tolerance; intersected with the box ``clip = (lo, hi)`` when given. ``None``
    when the refinement did not settle (the caller takes another route).

    Examples
    --------
    The Tukey region of depth 3 of a square's corners and its centre is the centre alone:

    >>> pts = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.0]])
    >>> depth_ring(pts, None, 3, None, 1e-9)
    array([[1., 1.]])
    """
    axes = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    fan = np.asarray((np.arange(FAN) + 0.5) * (2.0 * math.pi / FAN), dtype=np.float64)
    ux = np.concatenate([axes[:, 0], np.cos(fan)])
    uy = np.concatenate([axes[:, 1], np.sin(fan)])
    g = level(ux, uy, c, h, t, own)
    hi_x, hi_y, lo_x, lo_y = g[0], g[1], -g[2], -g[3]
    if clip is not None:
        lo_x, lo_y = max(lo_x, float(clip[0][0])), max(lo_y, float(clip[0][1]))
        hi_x, hi_y = min(hi_x, float(clip[1][0])), min(hi_y, float(clip[1][1]))
    if lo_x > hi_x + 4 * tol or lo_y > hi_y + 4 * tol:
        return np.zeros((0, 2))
    hi_x, hi_y = max(hi_x, lo_x), max(hi_y, lo_y)
    ring = np.array([[lo_x, lo_y], [hi_x, lo_y], [hi_x, hi_y], [lo_x, hi_y]])
    tols = np.array([tol])
    # the fan's own constraints and the bends on either side of each fan direction
    quadrant0: IntArray | None = None if h is None else np.floor(fan / HALF_PI).astype(np.intp)
    fx, fy = _bends(fan, quadrant0, c, h, t, own)
    fg = level(fx, fy, c, h, t, own)
    ring = _clip(ring, np.concatenate([ux[4:], fx]), np.concatenate([uy[4:], fy]),
                 np.concatenate([g[4:], fg]), tols)
    passed = np.zeros((0, 2))
    tau = ORACLE_SLACK * tol
    for _ in range(MAX_ROUNDS):
        if ring.shape[0] == 0:
            return ring
        new = ~(ring[:, None, :] == passed[None, :, :]).all(axis=2).any(axis=1)
        if not new.any():
            return ring
        fresh = ring[new]
        failed, angle = violations(fresh, c, h, t, own, tau)
        bad = failed.any(axis=1)
        passed = np.vstack([passed, fresh[~bad]])
        if not bad.any():
            return ring
        which, window = np.nonzero(failed)
        px, py = _from_pseudo_angle(angle[which, window])
        theta = np.mod(np.arctan2(py, px), 2.0 * math.pi)
        quadrant: IntArray | None = None
        if h is not None:
            quadrant = window
            theta = np.asarray(np.clip(theta, window * HALF_PI, (window + 1) * HALF_PI),
                               dtype=np.float64)
        bx, by = _bends(theta, quadrant, c, h, t, own)
        gb = level(bx, by, c, h, t, own)
        clipped = _clip(ring, bx, by, gb, tols)
        # A failed vertex that its own bends leave in place satisfies them within tol, so
        # its violation is at most (a + b) tol <= 2 tol < tau there: a failure in the
        # rounding of the angles, or elsewhere. It passes only if a looser oracle passes it.
        stuck = fresh[bad]
        stuck = stuck[(stuck[:, None, :] == clipped[None, :, :]).all(axis=2).any(axis=1)]
        if stuck.shape[0]:
            again, _ = violations(stuck, c, h, t, own, 4 * tau)
            if again.any():
                return None
            passed = np.vstack([passed, stuck])
        ring = clipped
    return None


def eroded_ring(ring: FloatArray, half: FloatArray, radius: float, tol: float) -> FloatArray:
    """``P - B`` (``{p : p + B in P}``) for the convex polygon ``ring`` and the box of
    half-widths ``half`` (or the disc of ``radius``) centred at 0: every edge ``a.p <= b``
    of ``P`` moves to ``a.p <= b - |a|.half - radius``, exactly (``P - B`` is the
    intersection of the edges' halfplanes eroded one by one). A flat ``P`` (a segment, a
    point) eroded by a region with positive width is empty.

    >>> square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    >>> eroded_ring(square, np.array([0.5, 0.25]), 0.0, 1e-9)
    array([[0.5 , 0.25],
           [1.5 , 0.25],
           [1.5 , 1.75],
           [0.5 , 1.75]])
    """
    if ring.shape[0] == 0:
        return ring
    if not (np.any(half > 0) or radius > 0):
        return ring
    lo, hi = ring.min(axis=0) + half + radius, ring.max(axis=0) - half - radius
    if np.any(lo > hi + 4 * tol) or ring.shape[0] < 3:
        return np.zeros((0, 2))
    hi = np.maximum(hi, lo)
    box = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    edges = np.roll(ring, -1, axis=0) - ring
    length = np.hypot(edges[:, 0], edges[:, 1])
    keep = length > 0
    ax, ay = edges[keep, 1] / length[keep], -edges[keep, 0] / length[keep]  # outward
    b = ax * ring[keep, 0] + ay * ring[keep, 1]
    b -= np.abs(ax) * half[0] + np.abs(ay) * half[1] + radius
    return _clip(box, ax, ay, b, np.array([tol]))


def _clip(ring: FloatArray, ux: FloatArray, uy: FloatArray, g: FloatArray,
          tol: FloatArray) -> FloatArray:
    return clip_rings(ring[None], np.array([ring.shape[0]]), ux[None], uy[None], g[None], tol)[0]


def planar_region(centres: FloatArray, half: FloatArray, radii: FloatArray, shape: str | None,
                  t: int, own: int | None, tol: float,
                  clip: tuple[FloatArray, FloatArray] | None = None) -> ConvexPolytope | None:
    """The safe region of points, boxes, or balls of one radius in the plane, by
    refinement; ``None`` for inputs this route does not take (balls of several radii,
    polytopes are the caller's to exclude) or when the refinement did not settle.

    Translates of one shape (``shape`` ``"point"``, ``"box"``, ``"ball"``) go through the
    centres' region, eroded by the shape; points and boxes of any sizes quadrant by quadrant.
    """
    if shape is not None and clip is None:
        ring = depth_ring(centres, None, t, own, tol)
        if ring is not None:
            radius = float(radii[0]) if shape == "ball" else 0.0
            ring = eroded_ring(ring, half[0] if shape == "box" else np.zeros(2), radius, tol)
    elif np.any(radii > 0):
        return None
    else:
        ring = depth_ring(centres, half, t, own, tol, clip)
    if ring is None:
        return None
    if ring.shape[0] == 0:
        return ConvexPolytope.empty(2, tol)
    return ConvexPolytope.polygon(ring, tol)
