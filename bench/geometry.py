"""Safe-region speed: ``cpih_net.cpih_region`` against k-subset enumeration, same run.

Run from the repository root::

    python bench/geometry.py            # the full table (about 1.5 minutes)
    python bench/geometry.py --quick    # a reduced set in a few seconds
    python bench/geometry.py --outliers # only the honest-vs-far-outlier table
    python bench/geometry.py --scale    # only the scale table (N = 1,000 to 10,000, 2D)

For every case (dimension, equal or unequal boxes, N) the script builds one seeded
random instance (centres uniform in [0, 10]^d; half-width 0.3 on every axis for equal
boxes, uniform in [0.05, 0.5] per axis and per box for unequal ones) and times

* **ours**: ``cpih_region(boxes)`` at the default level ``t = ceil(N / (d + 1))``;
* **baseline**: the paper's method, the intersection of the invariant hulls of all
  ``k``-subsets (``k = floor(dN / (d + 1)) + 1``), with each subset's invariant hull
  computed the fast way (below) and one halfspace intersection at the end.

Times are medians of repeated runs (``time.perf_counter``; runs repeat until about
0.3 s have passed, at least 3 runs). When ``C(N, k)`` exceeds the enumeration limit
(50,000 subsets; 2,000 with ``--quick``) the baseline is timed on a random sample of
subsets and extrapolated linearly in the number of subsets (the final intersection
is added once, as measured on the sample, which can only under-estimate the
baseline); such cells are marked ``~``.

Where the baseline was enumerated in full, the Hausdorff distance between the two
regions is printed as a correctness check; a separate table checks N = 6..9 in 2D
on several seeds. The exit status is 1 when a correctness check fails (and, with
``--strict``, when a timing target is missed), else 0.

The baseline's invariant hull of a subset C
--------------------------------------------
* Equal boxes ``c_i + [-delta, delta]^d``: IHull(C) is conv(centres of C) eroded by
  the box: every facet ``a.x <= b`` of the centres' hull (scipy ``ConvexHull``) moves
  to ``a.x <= b - sum_j |a_j| delta_j``.
* Boxes of different sizes: in the closed orthant of directions with sign pattern
  ``s`` every box has one lowest corner ``c_i - s * h_i``, so ``max_i m_i(u)`` is the
  support function of the hull of those corners there. IHull(C) is the intersection,
  over the orthants, of the facets of that hull whose normals lie in the orthant, plus
  the cone's extreme rays: the axes and, in 3D, the edges of the projected (2D) hulls
  on each coordinate plane, with normals in the quadrant. This is exact: the level
  function is linear between those directions.

Honest instances against far outliers
-------------------------------------
The last table (also alone with ``--outliers``) times one agent step,
``cpih_net.sim.step.agent_step`` (the function the simulator and the agents call), for
``d = 1, 2, 3`` (N = 4, 6, 6, one Byzantine neighbour: the sharp bound), boxes and balls of
imprecision 0.5, rules ``cpih`` and ``cpih_self``: first on an honest instance (the Byzantine
value drawn like a normal state), then on the same instance with the Byzantine value
``1e3``, ``1e9``, ``1e100`` and ``1e300`` away from the normal centroid. It prints the median
time and the peak memory (``tracemalloc``, Python allocations during one step) of each, and
the ratios outlier/honest of the same run: the cost of a step must not depend on what the
adversary sends.

Scale (issue 13)
----------------
``--scale`` times ``cpih_region`` in 2D on points, equal boxes (half-width 0.3) and unequal
boxes (half-widths uniform in [0.05, 0.5]), centres uniform in a 10-unit square, N = 1,000,
3,000 and 10,000, with its peak memory (``tracemalloc``: every numpy allocation during one
call); and, in the same run, the route it replaced (the refinement route switched off:
``cpih_net.geometry.hulls.planar_region`` patched out) up to ``--old-up-to`` regions (its cost
grows like N^2.3, so 10,000 takes minutes), with the ratio old/new and the Hausdorff distance
between the two regions. Targets: points and equal boxes N = 1,000 under 50 ms and N = 10,000
under 1 s; unequal boxes N = 1,000 under 0.1 s.

Only numpy, scipy and the standard library (and ``cpih_net`` for "ours").
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import partial
from itertools import combinations, product
from pathlib import Path
from typing import Any

import numpy as np
import scipy
from numpy.typing import NDArray
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from cpih_net import Box, ConvexPolytope, Point, Polytope, cpih_region

FloatArray = np.ndarray

# ---------------------------------------------------------------------------------------------
# instances


def make_instance(d: int, n: int, equal: bool, seed: int) -> tuple[FloatArray, FloatArray]:
    """Seeded random boxes: centres ``(n, d)`` and half-widths ``(n, d)``."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.0, 10.0, size=(n, d))
    half = np.full((n, d), 0.3) if equal else rng.uniform(0.05, 0.5, size=(n, d))
    return centres, half


def case_seed(d: int, equal: bool, n: int, base: int) -> int:
    return base * 100_003 + d * 10_007 + (0 if equal else 5_003) + n


def level_and_k(n: int, d: int) -> tuple[int, int]:
    k = (d * n) // (d + 1) + 1
    return n - k + 1, k


# ---------------------------------------------------------------------------------------------
# baseline: k-subset enumeration, each subset's invariant hull the fast way


def _hull_equations(points: FloatArray) -> FloatArray:
    """qhull's facet rows ``[a, -b]`` of ``conv(points) = {a.x <= b}`` (``a`` unit, outward)."""
    try:
        return ConvexHull(points).equations
    except QhullError:  # a degenerate subset (never happens on these random instances)
        return ConvexHull(points, qhull_options="QJ").equations


def subset_rows_equal(centres: FloatArray, delta: FloatArray, idx: NDArray[np.intp]
                      ) -> FloatArray:
    """Rows ``[a, b]`` of every subset's IHull, equal boxes: each centres' hull, eroded.

    One qhull call per subset (``idx`` is ``(m, k)``); the erosion
    ``b - sum_j |a_j| delta_j`` is applied to all facets at once.
    """
    eq = np.vstack([_hull_equations(pts) for pts in centres[idx]])
    a = eq[:, :-1]
    return np.column_stack([a, -eq[:, -1] - np.abs(a) @ delta])


_SIGNS = {d: np.array(list(product((1.0, -1.0), repeat=d))) for d in (2, 3)}
_PLANES_3D = [[1, 2], [0, 2], [0, 1]]  # the coordinate planes u_j = 0, by remaining axes


def _rows_in_orthant(eq: FloatArray, signs: FloatArray, axes: list[int], d: int
                     ) -> FloatArray:
    """Facets ``[a, b]`` whose normal lies in the closed orthant ``signs``, lifted to R^d."""
    a = eq[:, :-1]
    keep = np.all(a * signs >= -1e-12, axis=1)
    out = np.zeros((int(keep.sum()), d + 1))
    out[:, axes] = a[keep]
    out[:, d] = -eq[keep, -1]
    return out


def subset_rows_boxes(centres: FloatArray, half: FloatArray, idx: NDArray[np.intp]
                      ) -> FloatArray:
    """Rows ``[a, b]`` of every subset's IHull, boxes of different sizes, orthant by orthant.

    For directions with sign pattern ``s`` the lowest point of box i is the corner
    ``c_i - s * h_i``; ``max_i m_i(u)`` is there the support function of those corners'
    hull, linear between the hull's facet normals and the orthant's edges. So IHull(C) is
    cut out by: the axes; per orthant, the facets of the corners' hull with normals in the
    orthant; in 3D also, per coordinate plane and quadrant, the edges of the projected
    corners' 2D hull with normals in the quadrant. One qhull call per subset and orthant
    (4 in 2D, 8 + 12 in 3D); the filtering is done for all subsets at once.
    """
    d = centres.shape[1]
    c, h = centres[idx], half[idx]  # (m, k, d)
    eye = np.eye(d)
    low, high = (c - h).max(axis=1), (c + h).min(axis=1)  # (m, d)
    rows = [np.column_stack([np.tile(eye, (len(idx), 1)), low.reshape(-1)]),
            np.column_stack([np.tile(-eye, (len(idx), 1)), -high.reshape(-1)])]
    groups = [(list(range(d)), _SIGNS[d])]
    if d == 3:
        groups += [(axes, _SIGNS[2]) for axes in _PLANES_3D]
    for axes, signs in groups:
        cg, hg = c[:, :, axes], h[:, :, axes]
        for s in signs:
            corners = cg - s * hg
            eq = np.vstack([_hull_equations(w) for w in corners])
            rows.append(_rows_in_orthant(eq, s, axes, d))
    return np.vstack(rows)


def subset_rows(centres: FloatArray, half: FloatArray, equal: bool, subsets: Iterable[Any]
                ) -> FloatArray:
    """The part of the baseline that is linear in the number of subsets."""
    idx = np.array(list(subsets), dtype=np.intp)
    if equal:
        return subset_rows_equal(centres, half[0], idx)
    return subset_rows_boxes(centres, half, idx)


def intersect_rows(rows: FloatArray, d: int) -> FloatArray | None:
    """Vertices of ``{a.x <= b}`` (rows ``[a, b]``), or ``None`` when empty or flat.

    Facets shared by many subsets are merged first (the same centres give the same
    facet); the interior point is the Chebyshev centre (one HiGHS LP), the vertices
    come from qhull's halfspace intersection.
    """
    _, first = np.unique(np.round(rows, 10), axis=0, return_index=True)
    rows = rows[first]
    a, b = rows[:, :d], rows[:, d]
    norms = np.linalg.norm(a, axis=1)
    c = np.zeros(d + 1)
    c[-1] = -1.0
    res = linprog(c, A_ub=np.column_stack([a, norms]), b_ub=b,
                  bounds=[(None, None)] * d + [(0.0, None)], method="highs")
    if res.status != 0 or res.x[-1] <= 1e-9:
        return None
    hs = HalfspaceIntersection(np.column_stack([a, -b]), res.x[:d])
    return np.asarray(hs.intersections)


def baseline_full(centres: FloatArray, half: FloatArray, k: int, equal: bool
                  ) -> FloatArray | None:
    """The paper's safe region: intersect IHull(C) over all k-subsets C."""
    n, d = centres.shape
    return intersect_rows(subset_rows(centres, half, equal, combinations(range(n), k)), d)


# ---------------------------------------------------------------------------------------------
# timing


def median_time(fn: Callable[[], Any], budget: float, min_runs: int = 3) -> tuple[float, Any]:
    """Median wall time of ``fn()`` over runs repeated until ``budget`` s (>= ``min_runs``)."""
    wall, _, out = median_times(fn, budget, min_runs)
    return wall, out


def median_times(fn: Callable[[], Any], budget: float, min_runs: int = 3
                 ) -> tuple[float, float, Any]:
    """Median wall time (``perf_counter``) and CPU time (``process_time``) of ``fn()``."""
    walls: list[float] = []
    cpus: list[float] = []
    out = None
    start = time.perf_counter()
    while len(walls) < min_runs or time.perf_counter() - start < budget:
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), float(np.median(cpus)), out


@dataclass
class Row:
    d: int
    equal: bool
    n: int
    t: int
    k: int
    subsets: int
    ours: float
    ours_cpu: float
    base: float
    extrapolated: bool
    sample: int
    hausdorff: float | None
    note: str

    @property
    def ratio(self) -> float:
        return self.base / self.ours


def time_baseline(centres: FloatArray, half: FloatArray, k: int, equal: bool, limit: int,
                  budget: float, rng: np.random.Generator
                  ) -> tuple[float, bool, int, FloatArray | None]:
    """Baseline time: full enumeration, or a sample extrapolated linearly."""
    n = centres.shape[0]
    total = math.comb(n, k)
    if total <= limit:
        secs, verts = median_time(lambda: baseline_full(centres, half, k, equal), budget)
        return secs, False, total, verts
    # Size the sample so that one pass takes about a quarter of the budget.
    d = centres.shape[1]
    probe = [rng.choice(n, size=k, replace=False) for _ in range(20)]
    t0 = time.perf_counter()
    subset_rows(centres, half, equal, probe)
    per = (time.perf_counter() - t0) / len(probe)
    m = int(min(limit, max(200, 0.25 * budget / max(per, 1e-9))))
    sample = [rng.choice(n, size=k, replace=False) for _ in range(m)]
    per_pass, rows = median_time(lambda: subset_rows(centres, half, equal, sample), budget)
    final, _ = median_time(lambda: intersect_rows(rows, d), min(budget, 0.1))
    return per_pass * (total / m) + final, True, m, None


def compare(ours: ConvexPolytope, verts: FloatArray | None, d: int) -> tuple[float | None, str]:
    """Hausdorff distance between our region and the baseline's (None if not comparable)."""
    if verts is None:
        if ours.is_empty or ours.dim < d:
            return 0.0, "both empty/flat"
        return math.inf, "baseline empty, ours not"
    if ours.is_empty:
        return math.inf, "ours empty, baseline not"
    # Both sides rebuilt from merged vertices: ConvexPolytope keeps near-duplicate vertices
    # (qhull returns them), and nearest() then raises LinAlgError on the sliver simplices
    # (reported with the benchmark; cpih_net is not changed here).
    theirs = ConvexPolytope.from_vertices(merge_close(verts))
    mine = ConvexPolytope.from_vertices(merge_close(ours.vertices))
    try:
        return mine.hausdorff_distance(theirs), ""
    except np.linalg.LinAlgError as exc:
        return math.inf, f"hausdorff_distance raised LinAlgError: {exc}"


def merge_close(verts: FloatArray, rel: float = 1e-7) -> FloatArray:
    """Drop vertices within ``rel * scale`` of an earlier one (qhull's near-duplicates).

    ``HalfspaceIntersection`` returns one vertex per simplex of the dual hull, so a
    vertex where more than ``d`` planes (nearly) meet comes back several times, a few
    ulps or nanometres apart.
    """
    tol = rel * max(1.0, float(np.max(np.abs(verts))))
    kept: list[FloatArray] = []
    for v in verts:
        if all(np.max(np.abs(v - w)) > tol for w in kept):
            kept.append(v)
    return np.array(kept)


def run_case(d: int, equal: bool, n: int, *, seed: int, limit: int, budget: float) -> Row:
    centres, half = make_instance(d, n, equal, case_seed(d, equal, n, seed))
    boxes = [Box(c, h) for c, h in zip(centres, half, strict=True)]
    t, k = level_and_k(n, d)
    ours_s, ours_cpu, region = median_times(lambda: cpih_region(boxes), budget)
    rng = np.random.default_rng(case_seed(d, equal, n, seed) + 1)
    base_s, extrap, sample, verts = time_baseline(centres, half, k, equal, limit, budget, rng)
    haus, note = (None, "") if extrap else compare(region, verts, d)
    if region.is_empty and not note:
        note = "empty region"
    return Row(d, equal, n, t, k, math.comb(n, k), ours_s, ours_cpu, base_s, extrap, sample,
               haus, note)


# ---------------------------------------------------------------------------------------------
# targets (issue 2, "Speed")

TIME_TARGETS = {  # (d, equal, N) -> seconds
    (2, True, 6): 2e-3,
    (2, True, 100): 20e-3,
    (2, True, 1000): 0.5,
    (2, False, 100): 0.5,
    (3, True, 50): 0.5,
}
# N = 20 in 2D (38,760 subsets): the issue states it for the erosion baseline (equal boxes);
# the unequal row is held to the same bar.
RATIO_TARGETS = {(2, True, 20): 1000.0, (2, False, 20): 1000.0}
HAUSDORFF_TOL = 1e-7


def target_of(row: Row) -> tuple[str, bool | None]:
    key = (row.d, row.equal, row.n)
    parts, ok = [], None
    if key in TIME_TARGETS:
        limit = TIME_TARGETS[key]
        parts.append(f"< {_fmt_time(limit)}")
        ok = row.ours < limit
    if key in RATIO_TARGETS:
        want = RATIO_TARGETS[key]
        parts.append(f"ratio >= {want:,.0f}")
        ok = (ok is not False) and row.ratio >= want
    return " & ".join(parts), ok


# ---------------------------------------------------------------------------------------------
# output


def _fmt_time(s: float) -> str:
    if s < 1e-3:
        return f"{s * 1e6:.0f} us"
    if s < 1.0:
        return f"{s * 1e3:.3g} ms"
    if s < 1e5:
        return f"{s:.3g} s"
    return f"{s:.1e} s"


def _fmt_count(c: int) -> str:
    return f"{c:,}" if c < 10**7 else f"{c:.1e}"


def _fmt_ratio(r: float) -> str:
    if r < 10:
        return f"{r:.2g}"
    return f"{r:,.0f}" if r < 1e7 else f"{r:.1e}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    line = "| " + " | ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)) + " |"
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    body = ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |"
            for r in rows]
    return "\n".join([line, sep, *body])


def format_rows(rows: list[Row]) -> str:
    header = ["d", "boxes", "N", "t", "k", "C(N,k)", "ours", "ours cpu", "baseline", "ratio",
              "hausdorff", "target", "pass"]
    out = []
    for r in rows:
        target, ok = target_of(r)
        mark = "~" if r.extrapolated else ""
        haus = "-" if r.hausdorff is None else f"{r.hausdorff:.1e}"
        if r.note:
            haus = f"{haus} ({r.note})"
        out.append([
            str(r.d), "equal" if r.equal else "unequal", str(r.n), str(r.t), str(r.k),
            _fmt_count(r.subsets), _fmt_time(r.ours), _fmt_time(r.ours_cpu),
            mark + _fmt_time(r.base),
            mark + _fmt_ratio(r.ratio), haus, target or "-",
            {None: "-", True: "PASS", False: "FAIL"}[ok],
        ])
    return _table(header, out)


# ---------------------------------------------------------------------------------------------
# main

FULL_CASES = [
    (2, True, [6, 20, 100, 1000]),
    (2, False, [6, 20, 100]),
    (3, True, [6, 20, 50]),
    (3, False, [6, 12]),
]
QUICK_CASES = [
    (2, True, [6, 20, 100]),
    (2, False, [6, 20]),
    (3, True, [6, 20]),
    (3, False, [6]),
]


def correctness_table(ns: list[int], seeds: int, base_seed: int) -> tuple[str, bool]:
    """Ours against full enumeration, 2D, N = 6..9: the largest Hausdorff distance."""
    out, fine = [], True
    for equal in (True, False):
        for n in ns:
            _, k = level_and_k(n, 2)
            worst, empty, bad = 0.0, 0, []
            for s in range(seeds):
                seed = case_seed(2, equal, n, base_seed) * 31 + s
                centres, half = make_instance(2, n, equal, seed)
                region = cpih_region([Box(c, h) for c, h in zip(centres, half, strict=True)])
                haus, note = compare(region, baseline_full(centres, half, k, equal), 2)
                assert haus is not None
                empty += int(note == "both empty/flat")
                worst = max(worst, haus)
                if not haus <= HAUSDORFF_TOL:
                    bad.append(f"seed {seed}: {note or haus}")
            fine &= not bad
            out.append(["equal" if equal else "unequal", str(n), str(k), str(seeds), str(empty),
                        f"{worst:.1e}", "PASS" if not bad else "FAIL " + "; ".join(bad)])
    header = ["boxes", "N", "k", "instances", "both empty", "max hausdorff",
              f"<= {HAUSDORFF_TOL:g}"]
    return _table(header, out), fine


def source_state() -> str:
    """The commit measured, and whether ``cpih_net/`` differs from it (uncommitted edits)."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, check=True,
                              capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "cpih_net/geometry"], cwd=root,
                               check=True, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "commit unknown"
    return f"commit {head}" + (" + uncommitted changes in cpih_net/geometry/" if dirty else "")


def point_among_boxes_table(ns: list[int], seed: int, budget: float) -> str:
    """The paper's CPIH step: one exact point among N - 1 squares of half-width 0.5.

    ``general`` is the general 2D route (the squares given as polytopes, which the fast route
    never takes); ``fast`` is :func:`cpih_region` on Point and Box objects (it hands them to
    the batched route); ``batch/agent`` is one whole round of N agents through
    :func:`cpih_net.geometry.boxes.rings_of_boxes`, per agent. Hausdorff distance of fast
    against general.
    """
    from cpih_net.geometry.boxes import rings_of_boxes

    out = []
    for n in ns:
        rng = np.random.default_rng(seed + n)
        states = rng.uniform(0.0, 40.0, (n, 2))
        own, centres = states[0], states[1:] + rng.uniform(-0.5, 0.5, (n - 1, 2))
        corners = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
        general_regions = [Point(own)] + [Polytope(c + corners) for c in centres]
        fast_regions = [Point(own)] + [Box(c, 0.5) for c in centres]
        t_general, general = median_time(partial(cpih_region, general_regions), budget)
        t_fast, fast = median_time(partial(cpih_region, fast_regions), budget)
        x = states.copy()
        c = np.stack([np.delete(states, i, axis=0) + rng.uniform(-0.5, 0.5, (n - 1, 2))
                      for i in range(n)])
        h = np.full((n, 2), 0.5)
        t = -(-n // 3)
        t_batch, _ = median_time(partial(rings_of_boxes, x, c, h, t, False), budget)
        haus = "-" if general.is_empty or fast.is_empty else f"{fast.hausdorff_distance(general):.1e}"
        both = "both empty" if general.is_empty and fast.is_empty else haus
        out.append([str(n), _fmt_time(t_general), _fmt_time(t_fast), _fmt_time(t_batch / n),
                    _fmt_ratio(t_general / t_fast), _fmt_ratio(t_general * n / t_batch), both])
    return _table(["N", "general", "fast", "batch/agent", "fast ratio", "batch ratio",
                   "hausdorff"], out)


# ---------------------------------------------------------------------------------------------
# honest instances against the same instances with far outliers (issue 9: bounded cost)

OUTLIER_MAGNITUDES = (1e3, 1e9, 1e100, 1e300)
#: (d, N) of the outlier table: one Byzantine neighbour at the sharp bound in each case
OUTLIER_SIZES = ((1, 4), (2, 6), (3, 6))


def outlier_instance(d: int, n: int, kind: str, magnitude: float | None, seed: int
                     ) -> tuple[FloatArray, FloatArray, int, FloatArray]:
    """One receiver's round: ``(own, values, self_index, sizes)``. The receiver is row 0
    (exact), the normal neighbours are seen within imprecision 0.5 of their states in
    ``[0, 40]^d``, and the ``F = ceil(N / (d + 1)) - 1`` Byzantine rows are either honest-looking
    (``magnitude`` None: a point drawn like a normal state) or ``magnitude`` away from the
    normal centroid in a seeded random direction. The honest part is the same for every
    magnitude."""
    rng = np.random.default_rng(seed * 1009 + d * 31 + n)
    f = math.ceil(n / (d + 1)) - 1
    states = rng.uniform(0.0, 40.0, (n, d))
    values = states.copy()
    values[1:] += rng.uniform(-0.5, 0.5, (n - 1, d)) if kind == "box" else 0.0
    if kind == "ball":
        u = rng.standard_normal((n - 1, d))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        values[1:] += 0.5 * rng.random((n - 1, 1)) ** (1.0 / d) * u
    directions = rng.standard_normal((f, d))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    if magnitude is not None:
        centre = states[: n - f].mean(axis=0)
        values[n - f:] = np.clip(centre + magnitude * directions, -1e300, 1e300)
    sizes = np.full(n, 0.5)
    sizes[0] = 0.0
    return states[0], values, 0, sizes


def peak_memory(fn: Callable[[], Any]) -> int:
    """Peak bytes allocated by Python during one ``fn()`` (``tracemalloc``)."""
    import tracemalloc

    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        fn()
        return max(tracemalloc.get_traced_memory()[1] - base, 0)
    finally:
        tracemalloc.stop()


def _fmt_bytes(b: float) -> str:
    return f"{b / 1024:.0f} KiB" if b < 1024**2 else f"{b / 1024**2:.1f} MiB"


def outlier_table(seed: int, budget: float, rules: tuple[str, ...] = ("cpih", "cpih_self"),
                  magnitudes: tuple[float, ...] = OUTLIER_MAGNITUDES) -> str:
    """Time and peak memory of one agent step (``cpih_net.sim.step.agent_step``, the function
    the simulator and the agents call), honest instance against the same instance with the
    Byzantine values far away; ratios outlier/honest from the same run."""
    from cpih_net.sim.rules import make_rule
    from cpih_net.sim.step import agent_step

    out = []
    for d, n in OUTLIER_SIZES:
        for kind in ("box", "ball"):
            for rule_name in rules:
                rule = make_rule(rule_name)

                def step(m: float | None, rule: Any = rule, d: int = d, n: int = n,
                         kind: str = kind) -> Any:
                    own, values, idx, sizes = outlier_instance(d, n, kind, m, seed)
                    return agent_step(rule, own, values, idx, sizes=sizes, kind=kind, alpha=0.5)

                t_honest, _ = median_time(partial(step, None), budget)
                m_honest = peak_memory(partial(step, None))
                for m in magnitudes:
                    t_far, _ = median_time(partial(step, m), budget)
                    m_far = peak_memory(partial(step, m))
                    out.append([str(d), kind, rule_name, str(n), f"{m:.0e}",
                                _fmt_time(t_honest), _fmt_time(t_far),
                                _fmt_ratio(t_far / t_honest), _fmt_bytes(m_honest),
                                _fmt_bytes(m_far), _fmt_ratio(m_far / max(m_honest, 1))])
                print(f"#   outliers d={d} {kind} {rule_name}: honest {_fmt_time(t_honest)}",
                      file=sys.stderr, flush=True)
    return _table(["d", "region", "rule", "N", "outlier at", "honest time", "outlier time",
                   "time ratio", "honest peak", "outlier peak", "memory ratio"], out)


# ---------------------------------------------------------------------------------------------
# scale (issue 13): N = 1,000 to 10,000 in the plane, ours against the route it replaced

SCALE_SIZES = (1000, 3000, 10000)
SCALE_KINDS = ("points", "equal", "unequal")
SCALE_TARGETS = {("points", 1000): 0.05, ("equal", 1000): 0.05, ("points", 10000): 1.0,
                 ("equal", 10000): 1.0, ("unequal", 1000): 0.1}


def scale_regions(kind: str, n: int, seed: int) -> list[Any]:
    rng = np.random.default_rng(seed * 7919 + n + {"points": 0, "equal": 1, "unequal": 2}[kind])
    centres = rng.uniform(0.0, 10.0, (n, 2))
    if kind == "points":
        return [Point(c) for c in centres]
    if kind == "equal":
        return [Box(c, 0.3) for c in centres]
    return [Box(c, h) for c, h in zip(centres, rng.uniform(0.05, 0.5, (n, 2)), strict=True)]


def old_route(regions: list[Any]) -> ConvexPolytope:
    """``cpih_region`` with the refinement route switched off (the route it replaced)."""
    from unittest import mock

    from cpih_net.geometry import hulls

    with mock.patch.object(hulls, "planar_region", lambda *args, **kwargs: None):
        return cpih_region(regions)


def scale_table(seed: int, budget: float, old_up_to: int,
                sizes: tuple[int, ...] = SCALE_SIZES) -> tuple[str, bool]:
    out, met_all = [], True
    for kind in SCALE_KINDS:
        for n in sizes:
            regions = scale_regions(kind, n, seed)
            t_new, cpu_new, new = median_times(partial(cpih_region, regions), budget, 1)
            m_new = peak_memory(partial(cpih_region, regions))
            old_cells = ["-", "-", "-", "-"]
            if n <= old_up_to:
                t_old, _, old = median_times(partial(old_route, regions), budget, 1)
                m_old = peak_memory(partial(old_route, regions))
                haus = ("both empty" if new.is_empty and old.is_empty else
                        f"{new.hausdorff_distance(old):.1e}" if not (new.is_empty or old.is_empty)
                        else "EMPTY MISMATCH")
                old_cells = [_fmt_time(t_old), _fmt_bytes(m_old), _fmt_ratio(t_old / t_new), haus]
            target = SCALE_TARGETS.get((kind, n))
            goal = "-"
            if target is not None:
                met = t_new < target
                met_all &= met
                goal = f"< {_fmt_time(target)} {'met' if met else 'MISSED'}"
            verts = 0 if new.is_empty else new.vertices.shape[0]
            out.append([kind, f"{n:,}", str(verts), _fmt_time(t_new), _fmt_time(cpu_new),
                        _fmt_bytes(m_new), *old_cells, goal])
            print(f"#   scale {kind} N={n}: ours {_fmt_time(t_new)}", file=sys.stderr, flush=True)
    header = ["regions", "N", "vertices", "ours", "ours cpu", "ours peak", "old route",
              "old peak", "ratio old/ours", "hausdorff", "target"]
    return _table(header, out), met_all


def scale_main(args: argparse.Namespace) -> int:
    """``--scale``: the scale table alone."""
    budget = 0.05 if args.quick else 0.3
    sizes = (1000, 3000) if args.quick else SCALE_SIZES
    print(f"# cpih_region at scale, 2D ({time.strftime('%Y-%m-%d %H:%M')}, python "
          f"{platform.python_version()}, numpy {np.__version__}, seed {args.seed})")
    print(f"# {source_state()}; {os.cpu_count()} CPUs, load average "
          + " ".join(f"{x:.1f}" for x in os.getloadavg()), flush=True)
    print("# times: wall-clock medians (one run at least); peak: tracemalloc during one call; "
          "old route = the refinement route switched off, same run\n")
    table, met = scale_table(args.seed, budget, args.old_up_to, sizes)
    print(table)
    print("\n# load average after: " + " ".join(f"{x:.1f}" for x in os.getloadavg()))
    return 1 if args.strict and not met else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a reduced set in a few seconds")
    parser.add_argument("--seed", type=int, default=0, help="base seed of the instances")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 when a timing target is missed")
    parser.add_argument("--outliers", action="store_true",
                        help="only the honest-vs-outlier table (time and peak memory per step)")
    parser.add_argument("--scale", action="store_true",
                        help="only the scale table (2D, N = 1,000 to 10,000, peak memory)")
    parser.add_argument("--old-up-to", type=int, default=1000,
                        help="with --scale: time the replaced route up to this N (default 1000)")
    args = parser.parse_args(argv)
    if args.outliers:
        return outliers_main(args)
    if args.scale:
        return scale_main(args)

    cases = QUICK_CASES if args.quick else FULL_CASES
    limit = 2_000 if args.quick else 50_000
    budget = 0.05 if args.quick else 0.3
    print(f"# cpih_region vs k-subset enumeration  ({time.strftime('%Y-%m-%d %H:%M')}, "
          f"python {platform.python_version()}, numpy {np.__version__}, "
          f"scipy {scipy.__version__}, {'quick' if args.quick else 'full'}, seed {args.seed})")
    print(f"# {source_state()}; {os.cpu_count()} CPUs, load average "
          + " ".join(f"{x:.1f}" for x in os.getloadavg()))
    print("# times are wall-clock medians (the targets apply to 'ours'); 'ours cpu' is the median"
          " process CPU time of the same runs; '~' = baseline timed on a sample of subsets and"
          " extrapolated", flush=True)
    rows: list[Row] = []
    for d, equal, ns in cases:
        for n in ns:
            rows.append(run_case(d, equal, n, seed=args.seed, limit=limit, budget=budget))
            r = rows[-1]
            print(f"#   d={d} {'equal' if equal else 'unequal'} N={n}: ours {_fmt_time(r.ours)}, "
                  f"baseline {'~' if r.extrapolated else ''}{_fmt_time(r.base)}",
                  file=sys.stderr, flush=True)
    print()
    print(format_rows(rows))
    sampled = [r for r in rows if r.extrapolated]
    if sampled:
        print("\n~ extrapolated from a random sample of subsets: "
              + ", ".join(f"d={r.d} {'eq' if r.equal else 'uneq'} N={r.n}: {r.sample:,}"
                          for r in sampled))

    ns, seeds = ([6, 7], 2) if args.quick else ([6, 7, 8, 9], 20)
    table, correct = correctness_table(ns, seeds, args.seed)
    print("\nCorrectness, 2D: ours against full enumeration (Hausdorff distance)\n")
    print(table)

    print("\nOne exact point among N - 1 squares (the paper's CPIH step): the fast route against "
          "the general one\n")
    print(point_among_boxes_table([6, 25, 100] if args.quick else [6, 12, 25, 50, 100],
                                  args.seed, budget))

    print(OUTLIER_CAPTION)
    print(outlier_table(args.seed, budget, rules=("cpih",) if args.quick else ("cpih", "cpih_self")))

    haus_ok = all(r.hausdorff is None or r.hausdorff <= HAUSDORFF_TOL for r in rows)
    timing_ok = all(target_of(r)[1] is not False for r in rows)
    print(f"\ncorrectness: {'PASS' if correct and haus_ok else 'FAIL'}; "
          f"targets: {'all met' if timing_ok else 'some missed'}")
    if not (correct and haus_ok):
        return 1
    return 1 if args.strict and not timing_ok else 0


OUTLIER_CAPTION = ("\nOne agent step, honest instance vs the same instance with the Byzantine "
                   "value far away (time: wall-clock median; peak: tracemalloc; ratio = "
                   "outlier / honest, same run)\n")


def outliers_main(args: argparse.Namespace) -> int:
    """``--outliers``: the honest-vs-outlier table alone."""
    budget = 0.05 if args.quick else 0.3
    print(f"# one agent step, honest vs far outliers ({time.strftime('%Y-%m-%d %H:%M')}, "
          f"python {platform.python_version()}, numpy {np.__version__}, "
          f"scipy {scipy.__version__}, seed {args.seed})")
    print(f"# {source_state()}; {os.cpu_count()} CPUs, load average "
          + " ".join(f"{x:.1f}" for x in os.getloadavg()), flush=True)
    print(OUTLIER_CAPTION)
    print(outlier_table(args.seed, budget))
    return 0


if __name__ == "__main__":
    sys.exit(main())
