"""Convex polytopes as results: H- and V-representation, empty and flat cases.

A :class:`ConvexPolytope` is what the geometry returns: an invariant hull, a CPIH
safe region, a Tukey region. It keeps both representations,

* ``A x <= b`` with unit-norm rows (lower-dimensional polytopes carry their
  affine hull as pairs of opposite rows), and
* ``vertices``, an ``(k, d)`` array (counter-clockwise in 2D),

and its affine dimension ``dim``: ``-1`` when empty, ``0`` for a single point,
``1`` for a segment, up to ``d`` when full-dimensional.

Numerical tolerance: every polytope carries ``tol``, an absolute length. Safe regions carry
``1e-9`` times their adversary-independent scale (``docs/geometry.md``, "Numerical model");
:meth:`ConvexPolytope.from_vertices` without ``tol`` takes ``1e-9`` times the largest coordinate
magnitude of its own points. Constraints are satisfied to within ``tol``; faces thinner than a
few ``tol`` collapse to lower dimension.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import combinations, product
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError, NumericalError
from cpih_net.geometry import highs
from cpih_net.geometry.rings import clip_rings, inscribed_centres
from cpih_net.geometry.rows import distinct_rows

__all__ = ["ConvexPolytope", "default_tolerance"]

FloatArray = NDArray[np.float64]

#: Relative tolerance: the absolute tolerance is this times the coordinate scale.
RELATIVE_TOLERANCE = 1e-9


def default_tolerance(*arrays: ArrayLike) -> float:
    """Absolute tolerance for geometry on inputs with these coordinates.

    Examples
    --------
    >>> default_tolerance(np.array([[1000.0, -5.0]]))
    1e-06
    """
    scale = 0.0
    for a in arrays:
        arr = np.asarray(a, dtype=np.float64)
        if arr.size:
            scale = max(scale, float(np.max(np.abs(arr))))
    return RELATIVE_TOLERANCE * scale if scale > 0 else 1e-12


# ---------------------------------------------------------------------------------------------
# affine hulls


def _affine_frame(points: FloatArray, tol: float) -> tuple[FloatArray, FloatArray]:
    """Origin and orthonormal basis ``(d, k)`` of the affine hull of ``points`` (to ``tol``)."""
    origin = points.mean(axis=0)
    centred = points - origin
    if points.shape[0] == 1:
        return origin, np.zeros((points.shape[1], 0))
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    spread = np.max(np.abs(centred @ vt.T), axis=0)
    k = int(np.sum(spread > 4 * tol))
    return origin, vt[:k].T.copy()


def _complement(basis: FloatArray) -> FloatArray:
    """Orthonormal basis ``(d, d - k)`` of the orthogonal complement of ``basis``."""
    d, k = basis.shape
    if k == 0:
        return np.eye(d)
    q, _ = np.linalg.qr(np.hstack([basis, np.eye(d)]))
    return q[:, k:d]


# ---------------------------------------------------------------------------------------------
# low-dimensional hulls in local coordinates


def _hull_local(y: FloatArray, tol: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Vertices, facet normals and offsets of the full-dimensional hull of ``y`` (k >= 1)."""
    k = y.shape[1]
    if k == 1:
        lo, hi = float(y.min()), float(y.max())
        return np.array([[lo], [hi]]), np.array([[-1.0], [1.0]]), np.array([-lo, hi])
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(y)
    except QhullError:
        hull = ConvexHull(y, qhull_options="QJ")
    idx = hull.vertices  # counter-clockwise in 2D
    normals = hull.equations[:, :-1]
    offsets = -hull.equations[:, -1]
    normals, offsets = _merge_facets(normals, offsets, tol)
    return y[idx], normals, offsets


def _merge_close(y: FloatArray, tol: float) -> FloatArray:
    """Drop points within ``tol`` (max-norm) of an earlier one: no zero-length hull edges."""
    if y.shape[0] <= 1:
        return y
    keys = np.floor(y / max(4 * tol, 1e-300))
    _, first = np.unique(keys, axis=0, return_index=True)
    y = y[np.sort(first)]
    gap = np.abs(y[:, None, :] - y[None, :, :]).max(axis=2) if y.shape[0] <= 256 else None
    if gap is None:
        return y
    keep = ~np.any(np.triu(gap <= tol, 1), axis=0)
    return y[keep]


def _merge_facets(normals: FloatArray, offsets: FloatArray, tol: float) -> tuple[FloatArray, FloatArray]:
    """Drop duplicate facets (qhull splits a facet into simplices in 3D and above)."""
    if normals.shape[0] <= 1:
        return normals, offsets
    key = np.round(np.hstack([normals, offsets[:, None] / max(tol, 1e-300) * 1e-6]), 9)
    _, keep = np.unique(key, axis=0, return_index=True)
    keep.sort()
    return normals[keep], offsets[keep]


# ---------------------------------------------------------------------------------------------
# halfspace intersection


def _polygon_from_halfspaces(A: FloatArray, b: FloatArray, lo: FloatArray, hi: FloatArray,
                             tol: float) -> FloatArray:
    """Intersect halfplanes (unit rows) within the box ``[lo, hi]``: the box's ring clipped by
    the most violated halfplane again and again, near-duplicate vertices merged after every
    cut (:func:`~cpih_net.geometry.rings.clip_rings` on a batch of one). Returns the
    counter-clockwise ring, with zero rows when the intersection is empty."""
    x0, y0, x1, y1 = float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
    ring = np.array([[(x0, y0), (x1, y0), (x1, y1), (x0, y1)]])
    return clip_rings(ring, np.array([4]), A[None, :, 0], A[None, :, 1], b[None],
                      np.array([tol]), merge="each", excess="matmul")[0]


def _interval_from_halfspaces(a: FloatArray, b: FloatArray, tol: float) -> FloatArray:
    a = a.reshape(-1)
    pos, neg = a > 0.5, a < -0.5  # rows are unit norm: +1 or -1 (near-zero rows were removed)
    hi = float(np.min(b[pos] / a[pos])) if pos.any() else math.inf
    lo = float(np.max(b[neg] / a[neg])) if neg.any() else -math.inf
    if not (math.isfinite(hi) and math.isfinite(lo)):
        raise InvalidInputError("the halfspaces do not bound a polytope")
    if lo > hi + 2 * tol:
        return np.zeros((0, 1))
    if lo > hi:
        lo = hi = 0.5 * (lo + hi)
    return np.array([[lo], [hi]])


def _normalise_rows(A: FloatArray, b: FloatArray, tol: float) -> tuple[FloatArray, FloatArray, bool]:
    """Scale rows to unit norm; rows with a (near) zero normal only say ``0 <= b``."""
    norms = np.linalg.norm(A, axis=1)
    null = norms <= 1e-12
    feasible = bool(np.all(b[null] >= -tol))
    keep = ~null
    return A[keep] / norms[keep, None], b[keep] / norms[keep], feasible


_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}

#: scipy's statuses that are the problem's answer (solved, infeasible, unbounded); any other
#: (1: iteration limit, 4: numerical difficulties) is a failure of the solver, not a verdict.
_LP_ANSWERS = frozenset({0, 2, 3})

#: Iterations of the interior-point retries. HiGHS sets no limit of its own, and on some
#: ill-conditioned programs it never converges: campaign 2026 run 4220 (3-D, two `evaluating`
#: attackers, round 15) met a 258 x 261 slack program on which it ran for over an hour, at
#: about 0.6 ms an iteration. Converging solves take tens of iterations; one stopped at the
#: limit is a failure like any other (status 1), which each caller meets by shrinking.
#: (linprog's ``maxiter`` limits both kinds of iteration: the crossover's simplex ones too.)
_IPM_ITERATIONS = 1000

#: What HiGHS is asked next, in order, while it fails: the interior-point method, then both
#: methods without presolve (seen to succeed where presolve on far-apart offsets fails). An ask
#: without ``maxiter`` gets the program's simplex limit (:func:`_lp`).
_LP_RETRIES: tuple[tuple[str, dict[str, bool | int]], ...] = (
    ("highs-ipm", {"maxiter": _IPM_ITERATIONS}), ("highs-ds", {"presolve": False}),
    ("highs-ipm", {"presolve": False, "maxiter": _IPM_ITERATIONS}))


def _lp(c: FloatArray, A_ub: FloatArray, b_ub: FloatArray, bounds: list[tuple[float | None, float | None]]
        ) -> highs.LPResult:
    """HiGHS with feasibility tolerances well below the geometry's own, asked again by the
    methods of ``_LP_RETRIES`` while it fails.

    Every ask has an iteration limit: the dual simplex (the first ask, the retry without
    presolve) that of :func:`~cpih_net.geometry.highs.simplex_limit`, the interior-point
    retries ``_IPM_ITERATIONS``; so no program, whatever its values, keeps HiGHS going without
    bound. The result may still be a failure (``status`` not in ``_LP_ANSWERS``, a limit
    reached among them); each caller then does what can only shrink the region it computes,
    never enlarge it. Each program is solved by :func:`~cpih_net.geometry.highs.solve`:
    ``linprog``'s answer, bit for bit, at about half the cost.
    """
    limit = {"maxiter": highs.simplex_limit(*A_ub.shape)}
    res = highs.solve(c, A_ub, b_ub, bounds, "highs", {**_LP_OPTIONS, **limit})
    for method, extra in _LP_RETRIES:
        if res.status in _LP_ANSWERS:
            break
        res = highs.solve(c, A_ub, b_ub, bounds, method, {**_LP_OPTIONS, **limit, **extra})
    return res


def _chebyshev_lp(A: FloatArray, b: FloatArray, cap: float) -> tuple[FloatArray, float] | None:
    """Largest inscribed ball of ``A x <= b`` (unit rows), radius capped; ``None`` if empty.

    Raises :class:`NumericalError` when every solver fails.
    """
    m, d = A.shape
    c = np.zeros(d + 1)
    c[-1] = -1.0
    res: Any = _lp(c, np.hstack([A, np.ones((m, 1))]), b, [(None, None)] * d + [(None, cap)])
    if res.status == 2:
        return None
    if res.status != 0:
        raise NumericalError(f"Chebyshev-centre linear program failed: {res.message}")
    return res.x[:d], float(res.x[-1])


def _box_corners(lo: FloatArray, hi: FloatArray) -> FloatArray:
    return np.array([np.where(mask, hi, lo) for mask in product((False, True), repeat=lo.size)])


def _vertices_from_halfspaces(A: FloatArray, b: FloatArray, lo: FloatArray, hi: FloatArray,
                              tol: float) -> FloatArray:
    """Vertices of ``{A x <= b} within [lo, hi]`` in any dimension, flat and empty cases included."""
    d = A.shape[1]
    A, b, feasible = _normalise_rows(A, b, tol)
    if not feasible:
        return np.zeros((0, d))
    A = np.vstack([A, np.eye(d), -np.eye(d)])
    b = np.concatenate([b, hi, -lo])
    if d == 1:
        return _interval_from_halfspaces(A, b, tol)
    if d == 2:
        return _polygon_from_halfspaces(A, b, lo, hi, tol)
    # Work in coordinates centred on the box and of unit size: the LP tolerances are absolute.
    centre = 0.5 * (lo + hi)
    size = max(float(np.max(hi - lo)), tol, 1e-300)
    local = _vertices_in_unit_frame(A, (b - A @ centre) / size, tol / size)
    return centre + size * local


def _vertices_in_unit_frame(A: FloatArray, b: FloatArray, tol: float) -> FloatArray:
    d = A.shape[1]
    try:
        found = _chebyshev_lp(A, b + tol, cap=4.0)
    except NumericalError:
        # every solver failed: a region that cannot be decided is taken as empty, which can
        # only shrink what is computed (the caller's safe region or intersection)
        return np.zeros((0, d))
    if found is None or found[1] < 0:
        return np.zeros((0, d))
    x0, radius = found
    if radius > 8 * tol:
        return _qhull_vertices(A, b, x0)
    implicit = _implicit_equalities(A, b, tol, (x0, radius))
    if not implicit.any():
        # Thin but with no face to collapse onto: intersect the slightly relaxed constraints.
        return _qhull_vertices(A, b + tol, x0) if radius > 0 else x0.reshape(1, d)
    return _flat_vertices(A, b, implicit, tol)


def _qhull_vertices(A: FloatArray, b: FloatArray, interior: FloatArray) -> FloatArray:
    """Vertices of ``{A x <= b}`` around a strict ``interior`` point (unit frame, unit rows).

    An interior point close to the boundary puts qhull's dual points far out, and its check
    for wide facets may refuse (campaign 2026 run 9459: slack ``3.6e-6``, a precision error
    of 1,410 times qhull's own bound). The intersection is then asked again with wide facets
    allowed (``Q12``) and its vertices are kept only if each satisfies every row: their hull
    then lies in the polytope, so it can only be smaller. Otherwise the polytope is taken as
    the ``interior`` point alone (in it, and again only smaller). Never raises for qhull.
    """
    from scipy.spatial import HalfspaceIntersection, QhullError

    halfspaces = np.hstack([A, -b[:, None]])
    try:
        return np.asarray(HalfspaceIntersection(halfspaces, interior).intersections)
    except QhullError:
        pass
    try:
        found = np.asarray(HalfspaceIntersection(halfspaces, interior,
                                                 qhull_options="Q12").intersections)
    except QhullError:
        return interior.reshape(1, -1).copy()
    scale = 1.0 + float(np.max(np.abs(b)))
    if found.size and np.all(np.isfinite(found)) and \
            float(np.max(A @ found.T - b[:, None])) <= 1e-12 * scale:
        return found
    return interior.reshape(1, -1).copy()


def _implicit_equalities(A: FloatArray, b: FloatArray, tol: float,
                         centre: tuple[FloatArray, float] | None = None) -> NDArray[np.bool_]:
    """Rows that no point of ``{A x <= b + tol}`` satisfies with slack beyond ``16 tol``.

    ``centre``, the Chebyshev centre and radius of that polytope, lets the vertices decide
    most rows at once (:func:`_vertex_slacks`). Then one LP (maximise the capped slacks) leaves
    a point where every other row has some slack, maybe little; the rows still open and within
    ``1e3 tol`` there are decided by :func:`_decide_tight_rows` (a few LPs with certificates),
    and whatever it leaves undecided gets an LP of its own (:func:`_max_slack_rows`).

    Rows repeated exactly (the same bits of normal and offset: the halfspaces of several
    subsets, often three copies of each in a flat 3-D region) are one constraint of the same
    polytope, so they have one largest slack: it is decided once for all copies, on the
    polytope of the distinct rows.
    """
    first, copies = distinct_rows(np.column_stack([A, b]))
    if first.size < A.shape[0]:
        return _implicit_equalities(A[first], b[first], tol, centre)[copies]
    m, d = A.shape
    implicit = np.zeros(m, dtype=bool)
    open_ = np.ones(m, dtype=bool)
    if centre is not None:
        largest = _vertex_slacks(A, b + tol, centre[0], centre[1], tol)
        if largest is not None:
            limit = 16 * tol
            implicit = largest <= limit * (1 - 1e-3)
            open_ = ~implicit & (largest < limit * (1 + 1e-3))
            if not open_.any():
                return implicit
    res: Any = _lp(np.concatenate([np.zeros(d), -np.ones(m)]), np.hstack([A, np.eye(m)]), b + tol,
                   [(None, None)] * d + [(0.0, 1.0)] * m)
    # every solver failed: no row is known to have slack, each open row is decided on its own
    tight = open_ & (res.x[d:] <= 1e3 * tol) if res.status == 0 else open_
    undecided = _decide_tight_rows(A, b, tol, tight, implicit)
    implicit |= _max_slack_rows(A, b, tol, undecided)
    return implicit


def _vertex_slacks(A: FloatArray, bt: FloatArray, x0: FloatArray, radius: float, tol: float
                   ) -> FloatArray | None:
    """Every row's largest slack over ``{A x <= bt}``, from its vertices; ``None`` if unsure.

    The polytope is thin (Chebyshev radius ``radius <= 8 tol`` around ``x0``): in coordinates
    ``y = (x - x0) / tol`` it has unit size across, and qhull finds its vertices to about
    ``1e-12`` of their extent. A linear function attains its maximum over a polytope at a
    vertex, so the largest slack of row ``j`` is ``max_v (bt_j - A_j v)``: the row-by-row LPs'
    answer for every row at once. ``None`` (the LPs decide) when the centre is too close to
    the boundary for qhull, when qhull fails, or when the vertices reach beyond ``1e6 tol``.
    """
    if not radius >= 1e-3 * tol:
        return None
    from scipy.spatial import HalfspaceIntersection, QhullError

    offsets = (bt - A @ x0) / tol
    try:
        hs = HalfspaceIntersection(np.hstack([A, -offsets[:, None]]), np.zeros(A.shape[1]))
    except QhullError:
        return None
    y = np.asarray(hs.intersections)
    if y.size == 0 or not np.all(np.isfinite(y)) or float(np.max(np.abs(y))) > 1e6:
        return None
    return np.asarray(tol * np.max(offsets[:, None] - A @ y.T, axis=1))


#: Rounds of certificates before the rows left get an LP each (a round that decides a row or
#: two is no faster than those LPs, and ill-conditioned flat regions can go on like that).
_CERTIFICATE_ROUNDS = 4


def _decide_tight_rows(A: FloatArray, b: FloatArray, tol: float, tight: NDArray[np.bool_],
                       implicit: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Decide the ``tight`` rows with few LPs; set ``implicit`` and return the rows left open.

    Each round maximises the common slack ``s <= 32 tol`` of the open rows
    (``A_T x + s <= b_T + tol``, the other rows as they are). Both answers are checked here,
    not taken from the solver:

    * at the LP's point ``x`` (checked to lie in ``{A x <= b + tol}``), every open row with slack
      beyond ``16 tol`` is not an implicit equality;
    * the LP's duals ``y >= 0`` give, for every point of the polytope,
      ``sum_i y_i slack_i(x) = y.(b + tol) - (A^T y).x <= y.(b + tol) + |A^T y|_1 R``
      (``R`` bounds the coordinates: the unit frame's box rows), every term non-negative: so
      ``slack_i <= that / y_i`` and rows where this is at most ``16 tol`` are implicit;
    * a row in the span of implicit rows ``I``, ``A_j = l.A_I + e``, has
      ``slack_j = (b_j - l.b_I) + l.z - e.x`` with ``0 <= z_i <= sigma_i`` (the slack bounds of
      ``I``): bounded above without an LP (the flat region is a point: every row at once).

    Each certificate only ever decides a row the way its own LP would (up to the solvers'
    ``1e-10`` feasibility tolerance): the result is that of the row-by-row method.
    """
    m, d = A.shape
    bt = b + tol
    limit = 16 * tol
    reach = _coordinate_reach(A, bt)
    sigma = np.full(m, np.inf)  # certified bounds on the slack of the implicit rows
    open_ = tight.copy()
    for _ in range(_CERTIFICATE_ROUNDS):
        if not open_.any():
            break
        rows = np.nonzero(open_)[0]
        step = np.zeros((m, 1))
        step[rows, 0] = 1.0
        c = np.zeros(d + 1)
        c[-1] = -1.0
        res: Any = _lp(c, np.hstack([A, step]), bt, [(None, None)] * d + [(None, 2 * limit)])
        if res.status != 0:
            break  # the rows left go one by one (which handles solver failures)
        decided = np.zeros(m, dtype=bool)
        x = res.x[:d]
        slack = bt - A @ x
        if slack.min() >= -1e-12:  # the point is in the polytope (to rounding)
            free = open_ & (slack > limit)
            decided |= free
        y = np.clip(-np.asarray(res.marginals, dtype=np.float64), 0.0, None)
        total = float(y @ bt) + float(np.abs(A.T @ y).sum()) * reach + 1e-15 * float(
            np.abs(y).sum() * (np.abs(bt).max() + reach))
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = np.where(y > 0, total / np.where(y > 0, y, 1.0), np.inf)
        certified = open_ & ~decided & (bound <= limit)
        if certified.any():
            implicit |= certified
            sigma[certified] = np.maximum(bound[certified], 0.0)
            decided |= certified
            spanned = _spanned_rows(A, bt, np.nonzero(implicit)[0], sigma, reach,
                                    open_ & ~decided, limit)
            implicit |= spanned
            decided |= spanned
            sigma[spanned] = limit
        if not decided.any():
            break
        open_ &= ~decided
    return open_


def _coordinate_reach(A: FloatArray, b: FloatArray) -> float:
    """A bound on every coordinate of ``{A x <= b}`` from its box rows ``+-e_j`` (else inf)."""
    d = A.shape[1]
    reach = 0.0
    for j in range(d):
        for sign in (1.0, -1.0):
            rows = np.nonzero(A[:, j] * sign >= 1.0 - 1e-15)[0]
            if rows.size == 0:
                return math.inf
            reach = max(reach, float(np.abs(b[rows]).min()))
    return reach


def _spanned_rows(A: FloatArray, bt: FloatArray, eq: NDArray[np.intp], sigma: FloatArray,
                  reach: float, candidates: NDArray[np.bool_], limit: float) -> NDArray[np.bool_]:
    """Candidate rows whose slack is at most ``limit`` on the whole polytope because they lie in
    the span of the implicit rows ``eq`` (slacks at most ``sigma``); see :func:`_decide_tight_rows`."""
    out = np.zeros(A.shape[0], dtype=bool)
    cand = np.nonzero(candidates)[0]
    if cand.size == 0 or eq.size == 0 or not math.isfinite(reach):
        return out
    basis = A[eq]  # (r, d)
    lam, *_ = np.linalg.lstsq(basis.T, A[cand].T, rcond=None)  # (r, c)
    resid = A[cand] - lam.T @ basis
    upper = (bt[cand] - lam.T @ bt[eq] + np.clip(lam, 0.0, None).T @ sigma[eq]
             + np.abs(resid).sum(axis=1) * reach)
    upper += 1e-15 * (np.abs(lam).sum(axis=0) * np.abs(bt[eq]).max() + np.abs(bt[cand]))
    out[cand[upper <= limit]] = True
    return out


def _max_slack_rows(A: FloatArray, b: FloatArray, tol: float, rows: NDArray[np.bool_]
                    ) -> NDArray[np.bool_]:
    """The row-by-row method: one LP per row in ``rows`` for its largest slack.

    Rows repeated exactly (the same normal and offset, as the halfspaces of several subsets
    often are) pose the same LP: it is solved once for all of them.
    """
    d = A.shape[1]
    implicit = np.zeros(A.shape[0], dtype=bool)
    asked = np.nonzero(rows)[0]
    if asked.size == 0:
        return implicit
    _, first, repeat = np.unique(np.column_stack([A[asked], b[asked]]), axis=0,
                                 return_index=True, return_inverse=True)
    decided = np.zeros(first.size, dtype=bool)
    for u, i in enumerate(asked[first]):
        row: Any = _lp(A[i], A, b + tol, [(None, None)] * d)
        if row.status == 3:
            continue  # the row's slack is unbounded: not an implicit equality
        # the solvers gave up (or, after the Chebyshev LP found a point, call the polytope
        # infeasible): taking the row as tight can only shrink the result (a face of the
        # polytope), never enlarge it
        decided[u] = row.status != 0 or b[i] + tol - row.fun <= 16 * tol
    implicit[asked] = decided[repeat.reshape(-1)]
    return implicit


def _flat_vertices(A: FloatArray, b: FloatArray, implicit: NDArray[np.bool_], tol: float
                   ) -> FloatArray:
    """Vertices of a polytope lying in the affine subspace where the ``implicit`` rows are tight."""
    d = A.shape[1]
    rows, values = A[implicit], b[implicit]
    # the same bits as full_matrices=True whenever rows >= d (LAPACK), without the (m, m) U
    _, s, vt = np.linalg.svd(rows, full_matrices=rows.shape[0] < d)
    rank = int(np.sum(s > 1e-6 * s[0]))
    basis = vt[rank:].T  # (d, k)
    x, *_ = np.linalg.lstsq(rows, values, rcond=None)  # a point of the subspace
    k = basis.shape[1]
    if k == 0:
        feasible = bool(np.all(A @ x <= b + 16 * tol))
        return np.asarray(x.reshape(1, d)) if feasible else np.zeros((0, d))
    loose = ~implicit
    A_loc, b_loc = A[loose] @ basis, b[loose] - A[loose] @ x
    corners = (_box_corners(-np.ones(d), np.ones(d)) - x) @ basis  # the unit frame's box
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    vertices = x + _vertices_from_halfspaces(A_loc, b_loc, lo, hi, tol) @ basis.T
    if vertices.shape[0] == 0 or float(np.max(rows @ vertices.T - values[:, None])) <= tol:
        return vertices
    # The implicit rows are only nearly of rank d - k (singular values below 1e-6 of the largest
    # taken as zero): along the subspace they tilt by up to ~1e-6, so far from x its points leave
    # the thin region (campaign 2026 run 4220: a vertex 82 tol outside an implicit row and 0.4
    # frame units from the region). Clip the subspace by every row, the implicit ones as they are.
    local = _vertices_from_halfspaces(A @ basis, b + np.where(implicit, tol, 0.0) - A @ x, lo, hi, tol)
    return x + local @ basis.T


# ---------------------------------------------------------------------------------------------
# nearest points


def _nearest_on_simplices(simplices: FloatArray, y: FloatArray) -> FloatArray:
    """Nearest point to ``y`` over a batch of simplices ``(s, k+1, k')`` (any face may win)."""
    best = None
    best_dist = math.inf
    npts = simplices.shape[1]
    for size in range(1, npts + 1):
        for subset in combinations(range(npts), size):
            verts = simplices[:, list(subset), :]  # (s, size, k)
            base = verts[:, 0, :]
            if size == 1:
                cand = base
            else:
                edges = verts[:, 1:, :] - base[:, None, :]  # (s, size-1, k)
                gram = edges @ edges.transpose(0, 2, 1)
                rhs = np.einsum("sij,sj->si", edges, y - base)
                lam = np.einsum("sij,sj->si", np.linalg.pinv(gram), rhs)
                ok = np.all(lam >= -1e-12, axis=1) & (lam.sum(axis=1) <= 1 + 1e-12)
                cand = base + np.einsum("si,sij->sj", lam, edges)
                cand = np.where(ok[:, None], cand, np.nan)
            dist = np.linalg.norm(cand - y, axis=1)
            if np.all(np.isnan(dist)):
                continue
            j = int(np.nanargmin(dist))
            if best is None or dist[j] < best_dist:  # ``y`` far out: every distance may be inf
                best_dist, best = float(dist[j]), cand[j]
    assert best is not None  # the vertices (size 1) always give a candidate
    return best


# ---------------------------------------------------------------------------------------------
# the result type


@dataclass(frozen=True, eq=False)
class ConvexPolytope:
    """A convex polytope in R^d, possibly empty or lower-dimensional.

    Build one with :meth:`from_vertices` or :meth:`from_halfspaces`; the geometry
    functions return them.

    Attributes
    ----------
    A, b : ndarray
        H-representation ``A x <= b``; rows of ``A`` have unit norm.
    vertices : ndarray, shape (k, d)
        The vertices (counter-clockwise in 2D); empty when the polytope is.
    dim : int
        Affine dimension: -1 empty, 0 point, 1 segment, ..., d full.
    tol : float
        Absolute numerical tolerance the polytope was computed with.

    Examples
    --------
    >>> square = ConvexPolytope.from_vertices([[0, 0], [2, 0], [2, 2], [0, 2], [1, 1]])
    >>> square.dim, square.volume, square.vertices.shape
    (2, 4.0, (4, 2))
    >>> bool(square.contains([1.0, 1.5])), bool(square.contains([3.0, 0.0]))
    (True, False)
    >>> ConvexPolytope.from_vertices([[0, 0], [1, 1], [2, 2]]).dim
    1
    """

    A: FloatArray
    b: FloatArray
    vertices: FloatArray
    dim: int
    tol: float
    _origin: FloatArray = field(repr=False)
    _basis: FloatArray = field(repr=False)
    _local_A: FloatArray = field(repr=False)
    _local_b: FloatArray = field(repr=False)

    def __post_init__(self) -> None:
        for name in ("A", "b", "vertices", "_origin", "_basis", "_local_A", "_local_b"):
            getattr(self, name).flags.writeable = False

    # -- construction --------------------------------------------------------------------------

    @classmethod
    def empty(cls, d: int, tol: float = RELATIVE_TOLERANCE) -> ConvexPolytope:
        """The empty polytope in R^d (``0 . x <= -1`` has no solution).

        Examples
        --------
        >>> ConvexPolytope.empty(2).is_empty
        True
        """
        e = np.zeros((0, d))
        return cls(
            A=np.zeros((1, d)), b=np.array([-1.0]), vertices=e, dim=-1, tol=tol,
            _origin=np.zeros(d), _basis=np.zeros((d, 0)), _local_A=np.zeros((0, 0)),
            _local_b=np.zeros(0),
        )

    @classmethod
    def from_vertices(cls, points: ArrayLike, tol: float | None = None) -> ConvexPolytope:
        """The convex hull of ``points`` (``(n, d)``; ``n = 0`` gives the empty polytope)."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if pts.ndim != 2:
            raise InvalidInputError(f"points must have shape (n, d), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise InvalidInputError("points have NaN or infinite coordinates")
        d = pts.shape[1]
        tol = default_tolerance(pts) if tol is None else float(tol)
        if pts.shape[0] == 0:
            return cls.empty(d, tol)
        origin, basis = _affine_frame(pts, tol)
        k = basis.shape[1]
        comp = _complement(basis)
        eq_A = np.vstack([comp.T, -comp.T])
        eq_b = np.concatenate([comp.T @ origin, -(comp.T @ origin)])
        if k == 0:
            point = origin.reshape(1, d)
            return cls(A=eq_A, b=eq_b, vertices=point, dim=0, tol=tol, _origin=origin,
                       _basis=basis, _local_A=np.zeros((0, 0)), _local_b=np.zeros(0))
        y = _merge_close(((pts - origin) @ basis), tol)
        local_v, local_A, local_b = _hull_local(y, tol)
        A = np.vstack([local_A @ basis.T, eq_A])
        b = np.concatenate([local_b + local_A @ basis.T @ origin, eq_b])
        return cls(A=A, b=b, vertices=origin + local_v @ basis.T, dim=k, tol=tol, _origin=origin,
                   _basis=basis, _local_A=local_A, _local_b=local_b)

    @classmethod
    def from_halfspaces(cls, A: ArrayLike, b: ArrayLike, *, tol: float | None = None,
                        bounds: tuple[ArrayLike, ArrayLike] | None = None) -> ConvexPolytope:
        """The polytope ``{x : A x <= b}``, which must be bounded.

        Parameters
        ----------
        A, b : array_like
            Constraint matrix ``(m, d)`` and right-hand side ``(m,)``.
        tol : float, optional
            Absolute tolerance; by default scaled to ``b``.
        bounds : (lo, hi), optional
            A box known to contain the polytope (speeds up the computation); by default
            found with linear programs.

        Examples
        --------
        >>> tri = ConvexPolytope.from_halfspaces([[-1, 0], [0, -1], [1, 1]], [0, 0, 1])
        >>> round(tri.volume, 12)
        0.5
        >>> ConvexPolytope.from_halfspaces([[1.0], [-1.0]], [0.0, -1.0]).is_empty
        True
        """
        A_ = np.atleast_2d(np.asarray(A, dtype=np.float64))
        b_ = np.asarray(b, dtype=np.float64).reshape(-1)
        if A_.shape[0] != b_.shape[0]:
            raise DimensionMismatchError(f"A has {A_.shape[0]} rows but b has {b_.shape[0]}")
        if not (np.all(np.isfinite(A_)) and np.all(np.isfinite(b_))):
            raise InvalidInputError("A and b must be finite")
        d = A_.shape[1]
        if bounds is None:
            lo, hi = _bounding_box(A_, b_)
        else:
            lo = np.asarray(bounds[0], dtype=np.float64).reshape(d)
            hi = np.asarray(bounds[1], dtype=np.float64).reshape(d)
        if tol is None:
            tol = default_tolerance(lo, hi)
        if np.any(lo > hi + tol):
            return cls.empty(d, tol)
        verts = _vertices_from_halfspaces(A_, b_, lo, hi, tol)
        if d == 2:
            return cls._from_convex_polygon(verts, tol)
        return cls.from_vertices(verts, tol=tol)

    @classmethod
    def polygon(cls, ring: ArrayLike, tol: float) -> ConvexPolytope:
        """A convex polygon from its vertices in counter-clockwise order (as clipping gives).

        Thin rings (a segment, a point) and rings that are not strictly convex go through
        :meth:`from_vertices`.
        """
        return cls._from_convex_polygon(np.asarray(ring, dtype=np.float64).reshape(-1, 2), tol)

    @classmethod
    def _from_convex_polygon(cls, ring: FloatArray, tol: float) -> ConvexPolytope:
        """Fast path for a counter-clockwise ring of vertices of a convex polygon."""
        if ring.shape[0] < 3:
            return cls.from_vertices(ring, tol=tol)
        edges = np.roll(ring, -1, axis=0) - ring
        lengths = np.hypot(edges[:, 0], edges[:, 1])
        if np.any(lengths <= tol):
            return cls.from_vertices(ring, tol=tol)
        normals = np.column_stack([edges[:, 1], -edges[:, 0]]) / lengths[:, None]
        offsets = np.einsum("ij,ij->i", normals, ring)
        depth = offsets[:, None] - normals @ ring.T  # distance of each vertex inside each edge
        if depth.max(axis=1).min() <= 4 * tol or depth.min() < -4 * tol:
            return cls.from_vertices(ring, tol=tol)  # thin (a segment or a point) or not convex
        turn = np.einsum("ij,ij->i", np.roll(normals, 1, axis=0), normals)
        keep = turn < 1.0 - 1e-15  # drop vertices between two collinear edges
        ring_kept = ring[np.roll(keep, 0)]
        if not keep.all():
            return cls.from_vertices(ring, tol=tol)
        origin = ring.mean(axis=0)
        return cls(A=normals, b=offsets, vertices=ring_kept, dim=2, tol=tol, _origin=origin,
                   _basis=np.eye(2), _local_A=normals, _local_b=offsets - normals @ origin)

    def mapped(self, origin: ArrayLike, scale: float) -> ConvexPolytope:
        """The image under ``y -> origin + scale * y`` (``scale > 0``), tolerance scaled too.

        Examples
        --------
        >>> unit = ConvexPolytope.from_vertices([[0, 0], [1, 0], [0, 1]])
        >>> image = unit.mapped([10.0, 0.0], 4.0)
        >>> bool(image.contains([13.0, 0.5])), round(image.volume, 9)
        (True, 8.0)
        """
        o = np.asarray(origin, dtype=np.float64).reshape(self.ambient_dim)
        s = float(scale)
        if self.is_empty:
            return ConvexPolytope.empty(self.ambient_dim, self.tol * s)
        return ConvexPolytope(A=self.A, b=s * self.b + self.A @ o, vertices=o + s * self.vertices,
                              dim=self.dim, tol=self.tol * s, _origin=o + s * self._origin,
                              _basis=self._basis, _local_A=self._local_A,
                              _local_b=s * self._local_b)

    # -- queries -------------------------------------------------------------------------------

    @property
    def ambient_dim(self) -> int:
        """The dimension d of the space the polytope lives in."""
        return int(self.A.shape[1])

    @property
    def is_empty(self) -> bool:
        """Whether the polytope has no points."""
        return self.dim < 0

    @property
    def is_full_dimensional(self) -> bool:
        """Whether the polytope has positive d-dimensional volume."""
        return self.dim == self.ambient_dim

    def contains(self, x: ArrayLike, tol: float | None = None) -> bool | NDArray[np.bool_]:
        """Whether ``x`` (one point ``(d,)`` or a batch ``(m, d)``) lies in the polytope.

        ``tol`` (default: the polytope's own) is the slack allowed in each constraint.
        """
        pts = np.asarray(x, dtype=np.float64)
        if pts.shape[-1] != self.ambient_dim:
            raise DimensionMismatchError(
                f"point dimension {pts.shape[-1]} != polytope dimension {self.ambient_dim}"
            )
        slack = self.tol if tol is None else float(tol)
        inside = np.all(pts @ self.A.T <= self.b + slack, axis=-1)
        return bool(inside) if pts.ndim == 1 else inside

    @property
    def volume(self) -> float:
        """The d-dimensional volume (0 for empty or lower-dimensional polytopes)."""
        if not self.is_full_dimensional:
            return 0.0
        return _local_volume(self._local_vertices())

    @property
    def measure(self) -> float:
        """The volume within the polytope's own affine hull (length of a segment, ...)."""
        if self.dim <= 0:
            return 0.0
        return _local_volume(self._local_vertices())

    def _local_vertices(self) -> FloatArray:
        return np.asarray((self.vertices - self._origin) @ self._basis)

    def _lift(self, y: FloatArray) -> FloatArray:
        return np.asarray(self._origin + self._basis @ y)

    def chebyshev_center(self) -> FloatArray | None:
        """Centre of the largest ball inside the polytope, within its own affine hull.

        Returns ``None`` for the empty polytope.

        Examples
        --------
        >>> box = ConvexPolytope.from_vertices([[0, 0], [4, 0], [4, 2], [0, 2]])
        >>> float(box.chebyshev_center()[1])  # any x in [1, 3] is a centre
        1.0
        """
        if self.dim < 0:
            return None
        if self.dim == 0:
            return self.vertices[0].copy()
        if self.dim == 1:
            return np.asarray(self.vertices.mean(axis=0))
        if self.dim == 2 and self._local_A.shape[0] <= 30:
            # every triple of edges tried as the tight ones: cheaper than an LP for a dozen
            A, b = self._local_A, self._local_b
            px, py, solved = inscribed_centres(
                A[None, :, 0], A[None, :, 1], b[None], np.ones((1, A.shape[0]), dtype=bool),
                # relative to the polygon's own size (no absolute floor: the frame may be
                # tiny or huge)
                np.array([1e-9 * float(np.max(np.abs(b)))]), solver="lu")
            if solved[0]:  # else (no feasible triple: rounding) the LP below
                return self._lift(np.array([px[0], py[0]]))
        # in units of the polytope's own size: HiGHS' tolerances are absolute
        unit = max(float(np.max(np.abs(self._local_b))), 1e-300)
        try:
            found = _chebyshev_lp(self._local_A, self._local_b / unit, cap=math.inf)
        except NumericalError:
            found = None
        if found is None:
            # every solver failed (or found a non-empty polytope empty): the vertices' mean is
            # a point of the polytope too, only not the most central one
            return np.asarray(self.vertices.mean(axis=0))
        return self._lift(unit * found[0])

    def centroid(self) -> FloatArray | None:
        """The centre of mass of the polytope within its own affine hull (``None`` if empty).

        Examples
        --------
        >>> ConvexPolytope.from_vertices([[0, 0], [3, 0], [0, 3]]).centroid()
        array([1., 1.])
        """
        if self.dim < 0:
            return None
        if self.dim == 0:
            return self.vertices[0].copy()
        return self._lift(_local_centroid(self._local_vertices()))

    def nearest(self, x: ArrayLike) -> FloatArray:
        """The point of the polytope nearest to ``x`` (Euclidean).

        Examples
        --------
        >>> square = ConvexPolytope.from_vertices([[0, 0], [1, 0], [1, 1], [0, 1]])
        >>> square.nearest([3.0, 0.5])
        array([1. , 0.5])
        """
        p = np.asarray(x, dtype=np.float64).reshape(-1)
        if p.shape[0] != self.ambient_dim:
            raise DimensionMismatchError(f"point dimension {p.shape[0]} != {self.ambient_dim}")
        if self.dim < 0:
            raise InvalidInputError("the empty polytope has no nearest point")
        if self.dim == 0:
            return self.vertices[0].copy()
        y = (p - self._origin) @ self._basis
        if np.all(self._local_A @ y <= self._local_b):
            return self._lift(y)
        local = self._local_vertices()
        if self.dim == 1:
            lo, hi = local.min(), local.max()
            return self._lift(np.clip(y, lo, hi))
        faces = _boundary_simplices(local)
        return self._lift(_nearest_on_simplices(faces, y))

    def hausdorff_distance(self, other: ConvexPolytope) -> float:
        """Hausdorff distance to another non-empty polytope (attained at vertices)."""
        if self.is_empty or other.is_empty:
            raise InvalidInputError("Hausdorff distance needs two non-empty polytopes")
        there = max(float(np.linalg.norm(other.nearest(v) - v)) for v in self.vertices)
        back = max(float(np.linalg.norm(self.nearest(v) - v)) for v in other.vertices)
        return max(there, back)

    def __repr__(self) -> str:
        if self.is_empty:
            return f"ConvexPolytope(empty, d={self.ambient_dim})"
        return (f"ConvexPolytope(dim={self.dim}, d={self.ambient_dim}, "
                f"vertices={self.vertices.shape[0]})")

    # -- value semantics -----------------------------------------------------------------------

    def _vertex_set(self) -> FloatArray:
        return np.unique(self.vertices + 0.0, axis=0)  # + 0.0: -0.0 is 0.0

    def __eq__(self, other: object) -> bool:
        """Equal when of the same ambient dimension with exactly the same vertex set (in any
        order); the tolerance and the H-representation, ways of computing it, do not count.
        Computed vertices carry rounding: :meth:`equals_exact` compares within a tolerance.

        Examples
        --------
        >>> a = ConvexPolytope.from_vertices([[0, 0], [1, 0], [0, 1]])
        >>> a == ConvexPolytope.from_vertices([[0, 0], [1, 0], [0, 1]])
        True
        >>> b = ConvexPolytope.from_vertices([[1, 0], [0, 1], [0, 0], [0.2, 0.2]])
        >>> a == b, a.equals_exact(b, 1e-12), len({a, b, ConvexPolytope.empty(2)})
        (False, True, 3)
        """
        if self is other:
            return True
        if not isinstance(other, ConvexPolytope):
            return NotImplemented
        if self.ambient_dim != other.ambient_dim or self.dim != other.dim:
            return False
        mine, theirs = self._vertex_set(), other._vertex_set()
        return mine.shape == theirs.shape and bool(np.array_equal(mine, theirs))

    def equals_exact(self, other: ConvexPolytope, tolerance: float = 0.0) -> bool:
        """Whether ``other`` has the same ambient and affine dimension and every vertex of
        each lies within ``tolerance`` (per coordinate) of a vertex of the other."""
        if not math.isfinite(tolerance) or tolerance < 0:
            raise InvalidInputError(f"tolerance must be finite and >= 0, got {tolerance!r}")
        if self.ambient_dim != other.ambient_dim or self.dim != other.dim:
            return False
        a, b = self.vertices, other.vertices
        if a.shape[0] == 0 or b.shape[0] == 0:
            return a.shape[0] == b.shape[0]
        gaps = np.max(np.abs(a[:, None, :] - b[None, :, :]), axis=2)
        return bool(np.all(gaps.min(axis=1) <= tolerance) and np.all(gaps.min(axis=0) <= tolerance))

    def __hash__(self) -> int:
        vertices = np.ascontiguousarray(self._vertex_set())
        return hash((self.ambient_dim, self.dim, vertices.shape, vertices.tobytes()))


def _local_volume(y: FloatArray) -> float:
    k = y.shape[1]
    if k == 1:
        return float(y.max() - y.min())
    if k == 2:
        x0, x1 = y[:, 0], y[:, 1]
        return float(0.5 * abs(np.dot(x0, np.roll(x1, -1)) - np.dot(x1, np.roll(x0, -1))))
    from scipy.spatial import ConvexHull

    return float(ConvexHull(y).volume)


def _local_centroid(y: FloatArray) -> FloatArray:
    k = y.shape[1]
    if k == 1:
        return np.array([0.5 * (y.min() + y.max())])
    if k == 2:
        x0, x1 = y[:, 0], y[:, 1]
        x0n, x1n = np.roll(x0, -1), np.roll(x1, -1)
        cross = x0 * x1n - x0n * x1
        area = 0.5 * cross.sum()
        cx = ((x0 + x0n) * cross).sum() / (6 * area)
        cy = ((x1 + x1n) * cross).sum() / (6 * area)
        return np.array([cx, cy])
    from scipy.spatial import Delaunay

    tri = Delaunay(y)
    simplices = y[tri.simplices]  # (s, k+1, k)
    vols = np.abs(np.linalg.det(simplices[:, 1:, :] - simplices[:, :1, :])) / math.factorial(k)
    centres = simplices.mean(axis=1)
    return np.asarray((vols[:, None] * centres).sum(axis=0) / vols.sum())


def _boundary_simplices(y: FloatArray) -> FloatArray:
    k = y.shape[1]
    if k == 2:
        return np.stack([y, np.roll(y, -1, axis=0)], axis=1)
    from scipy.spatial import ConvexHull

    hull = ConvexHull(y)
    return np.asarray(hull.points[hull.simplices])


def _bounding_box(A: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    d = A.shape[1]
    lo, hi = np.empty(d), np.empty(d)
    for j in range(d):
        for sign, target in ((1.0, hi), (-1.0, lo)):
            c = np.zeros(d)
            c[j] = -sign
            res: Any = _lp(c, A, b, [(None, None)] * d)
            if res.status == 2:
                zero = np.zeros(d)
                return zero, zero - 1.0  # infeasible: an empty box
            if res.status == 3:
                raise InvalidInputError("the halfspaces do not bound a polytope")
            if res.status != 0:
                raise NumericalError(f"bounding-box linear program failed: {res.message}")
            target[j] = res.x[j]
    return lo, hi
