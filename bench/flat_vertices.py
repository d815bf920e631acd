"""How far the vertices of a flat region leave its rows (``polytope._flat_vertices``).

Run with ``PYTHONPATH=<tree> python bench/flat_vertices.py`` (from the tree's root):

* the frozen thin region of campaign 2026 run 4220 (``tests/geometry/data/
  highs-ipm-stalls-2026-4220.npz``: 258 unit rows ``A x <= b + tol`` in the unit frame):
  its implicit rows, their singular values, the vertices' largest excess ``max(A v - b) / tol``
  over all rows and over the implicit ones, each vertex's L-inf distance to ``{A x <= b + tol}``
  (an LP) and the region's true extent along the flat direction;
* an attacker's family in 3-D: ``m`` rows ``(cos t_j, sin t_j, 0) x <= 0`` around the circle
  and two tilted ones ``+-(1, 0, delta) x <= 0`` (every row implicit: the region is a needle
  along ``z`` of half-length about ``tol / delta``), in the box ``[-1, 1]^3``, ``tol = 1e-9``.
  The rank cut (singular values below ``1e-6`` of the largest are zero) takes the tilt as
  flat while ``delta < ~1e-6 sqrt(m) / 2``, so the excess can grow like ``sqrt(m)``.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import linprog

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cpih_net.geometry import polytope
from tests.geometry.test_flat_vertices import linf_distance  # the tests' reference


def frozen() -> None:
    data = np.load(Path(__file__).resolve().parents[1] / "tests" / "geometry" / "data"
                   / "highs-ipm-stalls-2026-4220.npz")
    A, b, tol = data["A"], data["b"], float(data["tol"])
    centre = (data["x0"], float(data["radius"]))
    implicit = polytope._implicit_equalities(A, b, tol, centre)
    s = np.linalg.svd(A[implicit], compute_uv=False)
    v = polytope._vertices_in_unit_frame(A, b, tol)
    excess = A @ v.T - b[:, None]
    u = np.linalg.svd(A[implicit])[2][-1]
    ends = [linprog(c * u, A_ub=A, b_ub=b + tol, bounds=[(None, None)] * 3, method="highs").x @ u
            for c in (1.0, -1.0)]
    print(f"frozen 2026/4220: {A.shape[0]} rows, tol {tol:.3e}, {int(implicit.sum())} implicit, "
          f"singular values {np.array2string(s, precision=3)}")
    print(f"  {v.shape[0]} vertices; max excess / tol: all rows {excess.max() / tol:.2f}, "
          f"implicit {excess[implicit].max() / tol:.2f}, loose {excess[~implicit].max() / tol:.2e}")
    for p in v:
        print(f"  vertex at {p @ u:+.6f} along the flat direction: L-inf distance to the region "
              f"{linf_distance(p, A, b + tol) / tol:.3e} tol")
    print(f"  the region's extent along it: [{ends[0]:+.6f}, {ends[1]:+.6f}]")


def needle(m: int, delta: float, tol: float = 1e-9) -> tuple[float, float, int]:
    """(max excess / tol, largest vertex distance to the region / tol, vertex count)."""
    theta = 2 * np.pi * np.arange(m) / m
    flat = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(m)])
    tilt = np.array([[1.0, 0.0, delta], [-1.0, 0.0, -delta]])
    A = np.vstack([flat, tilt / np.linalg.norm(tilt, axis=1)[:, None]])
    b = np.zeros(A.shape[0])
    lo, hi = -np.ones(3), np.ones(3)
    v = polytope._vertices_from_halfspaces(A, b, lo, hi, tol)
    if v.shape[0] == 0:
        return -math.inf, 0.0, 0
    box = np.vstack([A, np.eye(3), -np.eye(3)])
    bb = np.concatenate([b + tol, hi, -lo])
    far = max(linf_distance(p, box, bb) for p in v)
    return float((A @ v.T - b[:, None]).max() / tol), far / tol, v.shape[0]


def family() -> None:
    print("needle family (tol 1e-9, box [-1, 1]^3): m, delta -> max excess / tol, "
          "largest vertex distance / tol, vertices")
    for m in (8, 64, 512, 2048):
        for delta in (1e-8, 1e-7, 0.4e-6 * math.sqrt(m)):
            excess, far, count = needle(m, delta)
            print(f"  m {m:5d}  delta {delta:.2e}:  excess {excess:10.2f}  distance {far:.3e}"
                  f"  ({count} vertices)")


if __name__ == "__main__":
    frozen()
    family()
