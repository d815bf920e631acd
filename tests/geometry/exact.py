"""An exact membership oracle for safe regions of polytope regions, in rational arithmetic.

Test oracle only, written from the characterisation ``S_t = {p : u.p <= g_t(u) for all u}``
(``docs/geometry.md``), with no tolerance anywhere: every float is a rational number, and the
test runs in :class:`fractions.Fraction`.

In 1D and 2D the test over all directions reduces to finitely many: ``u.p - g_t(u)`` is
positively homogeneous and linear on every cone of directions on which the order of all the
values ``u.v`` (``v`` a vertex of some region) does not change, and such cones are bounded
by the normals of the lines through two vertices (where two values tie) and, to keep every
cone below a half-turn, by the axes. A linear function on a cone is at most zero inside when
it is at most zero on the cone's edges, so ``p`` is in ``S_t`` iff the inequality holds on
those finitely many rational directions (the normal of ``v_b - v_a`` is
``(a_y - b_y, b_x - a_x)``, exactly rational). That is what :func:`excess` checks.

Violations are reported in length units: ``(u.p - g_t(u)) / |u|``, rounded to float only
at the end.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from fractions import Fraction
from itertools import combinations

import numpy as np

Rational = Fraction


def _rational(points: np.ndarray) -> list[tuple[Fraction, ...]]:
    return [tuple(Fraction(float(x)) for x in row) for row in np.atleast_2d(points)]


def _directions(all_vertices: list[tuple[Fraction, ...]], d: int,
                extra: Sequence[tuple[Fraction, ...]] = ()) -> list[tuple[Fraction, ...]]:
    one, zero = Fraction(1), Fraction(0)
    if d == 1:
        return [(one,), (-one,)]
    assert d == 2, "the exact oracle covers d = 1 and d = 2"
    out = {(one, zero), (zero, one), (-one, zero), (zero, -one)}
    points = list(dict.fromkeys(list(all_vertices) + list(extra)))
    for a, b in combinations(points, 2):
        n = (a[1] - b[1], b[0] - a[0])
        if n != (zero, zero):
            out.add(n)
            out.add((-n[0], -n[1]))
    return list(out)


def excess(point: np.ndarray, vertex_sets: Sequence[np.ndarray], level: int,
           self_index: int | None = None) -> float:
    """``max over u`` of ``(u.p - g_t(u)) / |u|``: ``<= 0`` exactly when ``p`` is in ``S_t``.

    ``vertex_sets[i]`` holds the vertices of region ``i`` (a point has one row). With
    ``self_index``, ``g(u) = max(m_self(u), t-th largest m_i(u) over the others)``.
    """
    p = _rational(np.asarray(point, dtype=float).reshape(1, -1))[0]
    sets = [_rational(np.asarray(s, dtype=float)) for s in vertex_sets]
    d = len(p)
    every = [v for s in sets for v in s]
    worst: float = -float("inf")
    for u in _directions(every, d):
        lows = [min(sum(ui * vi for ui, vi in zip(u, v, strict=True)) for v in s) for s in sets]
        if self_index is None:
            g = sorted(lows, reverse=True)[level - 1]
        else:
            others = sorted((lw for i, lw in enumerate(lows) if i != self_index), reverse=True)
            g = lows[self_index] if level > len(others) else max(lows[self_index],
                                                                  others[level - 1])
        value = sum(ui * pi for ui, pi in zip(u, p, strict=True)) - g
        norm = Fraction(math.hypot(*(float(ui) for ui in u)))
        worst = max(worst, float(value / norm))
    return worst


def box_vertices(centre: np.ndarray, half: np.ndarray | float) -> np.ndarray:
    """The corners of an axis-aligned box (one row when it is a point)."""
    c = np.asarray(centre, dtype=float)
    h = np.broadcast_to(np.asarray(half, dtype=float), c.shape)
    if not np.any(h):
        return c.reshape(1, -1)
    if c.size == 1:
        return np.array([[c[0] - h[0]], [c[0] + h[0]]])
    return np.array([[c[0] - h[0], c[1] - h[1]], [c[0] + h[0], c[1] - h[1]],
                     [c[0] + h[0], c[1] + h[1]], [c[0] - h[0], c[1] + h[1]]])
