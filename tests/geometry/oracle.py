"""Brute-force reference, written straight from the definitions. Test oracle only.

* The invariant hull of polytope regions is the intersection, over every choice of one
  vertex per region, of the convex hull of the chosen vertices.
* The CPIH safe region is the intersection of the invariant hulls of all k-subsets
  (with self-trust: of the k-subsets that contain the agent).

Nothing here uses the library's geometry; only numpy and scipy.
"""

from __future__ import annotations

from itertools import combinations, product

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection


def hull_halfspaces(points: np.ndarray, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` with ``conv(points) = {x : A x <= b}``, flat hulls included."""
    points = np.asarray(points, dtype=float)
    d = points.shape[1]
    origin = points.mean(axis=0)
    centred = points - origin
    _, s, vt = np.linalg.svd(centred, full_matrices=True)
    scale = max(1.0, float(np.abs(points).max()))
    rank = int(np.sum(s > tol * scale)) if points.shape[0] > 1 else 0
    basis, comp = vt[:rank], vt[rank:]
    rows = [comp, -comp]
    rhs = [comp @ origin, -(comp @ origin)]
    if rank == 1:
        y = centred @ basis[0]
        rows += [basis, -basis]
        rhs += [np.array([y.max() + basis[0] @ origin]), np.array([-y.min() - basis[0] @ origin])]
    elif rank >= 2:
        y = centred @ basis.T
        eq = ConvexHull(y).equations
        normal = eq[:, :-1] @ basis
        rows.append(normal)
        rhs.append(-eq[:, -1] + normal @ origin)
    A = np.vstack([r.reshape(-1, d) for r in rows])
    b = np.concatenate([np.ravel(r) for r in rhs])
    return A, b


def _hulls_2d(configs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised hull halfspaces of many planar point sets ``(m, n, 2)``.

    A closed halfplane bounded by the line through two points is a hull constraint when
    every point lies in it; with the bounding box this is exact, flat sets included.
    """
    m, n, _ = configs.shape
    rows, rhs = [], []
    for i, j in combinations(range(n), 2):
        e = configs[:, j] - configs[:, i]
        normal = np.stack([e[:, 1], -e[:, 0]], axis=1)
        norm = np.linalg.norm(normal, axis=1)
        ok = norm > 0
        normal = normal[ok] / norm[ok, None]
        c = configs[ok]
        off = np.einsum("mk,mk->m", normal, c[:, i])
        side = np.einsum("mk,mnk->mn", normal, c) - off[:, None]
        scale = 1e-9 * max(1.0, float(np.abs(configs).max()))
        below = np.all(side <= scale, axis=1)
        above = np.all(side >= -scale, axis=1)
        rows += [normal[below], -normal[above]]
        rhs += [off[below], -off[above]]
    for k in range(2):
        e = np.zeros(2)
        e[k] = 1.0
        rows += [np.tile(e, (m, 1)), np.tile(-e, (m, 1))]
        rhs += [configs[:, :, k].max(axis=1), -configs[:, :, k].min(axis=1)]
    return np.vstack(rows), np.concatenate(rhs)


def invariant_hull_halfspaces(vertex_sets: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Halfspaces of the invariant hull: every vertex configuration's hull."""
    d = vertex_sets[0].shape[1]
    configs = np.array([np.array(c) for c in product(*vertex_sets)])
    if d == 2:
        return _hulls_2d(configs)
    rows, rhs = [], []
    for c in configs:
        A, b = hull_halfspaces(c)
        rows.append(A)
        rhs.append(b)
    return np.vstack(rows), np.concatenate(rhs)


def cpih_halfspaces(vertex_sets: list[np.ndarray], level: int,
                    self_index: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Halfspaces of the CPIH safe region at ``level`` t, by k-subset enumeration."""
    n = len(vertex_sets)
    k = n - level + 1
    rows, rhs = [], []
    for subset in combinations(range(n), k):
        if self_index is not None and self_index not in subset:
            continue
        A, b = invariant_hull_halfspaces([vertex_sets[i] for i in subset])
        rows.append(A)
        rhs.append(b)
    A, b = np.vstack(rows), np.concatenate(rhs)
    key = np.round(np.hstack([A, b[:, None]]), 12)
    _, keep = np.unique(key, axis=0, return_index=True)
    return A[keep], b[keep]


def chebyshev(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Centre and radius of the largest ball in ``A x <= b``; ``None`` when infeasible."""
    d = A.shape[1]
    norms = np.linalg.norm(A, axis=1)
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.hstack([A, norms[:, None]]), b_ub=b,
                  bounds=[(None, None)] * d + [(None, 1e6)], method="highs")
    if res.status == 2:
        return None
    assert res.status == 0, res.message
    return res.x[:d], float(res.x[-1])


def vertices(A: np.ndarray, b: np.ndarray, min_radius: float) -> np.ndarray | None:
    """Vertices of a full-dimensional ``A x <= b`` (``None`` if thinner than ``min_radius``)."""
    found = chebyshev(A, b)
    if found is None or found[1] < min_radius:
        return None
    if A.shape[1] == 1:
        a = A[:, 0]
        return np.array([[np.max(b[a < 0] / a[a < 0])], [np.min(b[a > 0] / a[a > 0])]])
    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), found[0])
    return np.asarray(hs.intersections)
