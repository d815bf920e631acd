"""3D safe-region speed (issues 13 and 15): the new routes against the old ones, same run.

Run from the repository root::

    python bench/geometry3d.py           # the table (a few minutes on a loaded machine)
    python bench/geometry3d.py --quick   # N = 50 and the campaign steps only

Cases (one seeded instance each, centres uniform in ``[0, 10]^3``; the issue's setting):

* ``equal N``: ``cpih_region`` on boxes of half-width 0.3 at the default level;
* ``unequal N``: half-widths uniform in ``[0.05, 0.5]`` per axis and box;
* ``campaign flat``: the 3-D step of campaign seed 15 run 7 that took seconds (own point and
  three boxes, self-trust; the region is the own point), and a ball step of the same kind.

``old`` is the route before this work in the same process: every triple's normal evaluated
against the level (``hulls.SWEEP_FROM`` and ``hulls.MANY_HALFSPACES`` set out of reach) and
implicit equalities by one LP per tight row (the vertex and certificate steps switched off).
The region depth's zero-vector filter has no switch (the old code is in
``tests/geometry/test_routes_3d.py``). Times are the best of ``--repeat`` runs; peak memory is
``tracemalloc``'s (Python allocations, numpy arrays included) during one run. Every row checks
that both routes give the same region (Hausdorff distance).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import cpih_net.geometry.hulls as hulls
import cpih_net.geometry.polytope as polytope
from cpih_net import Ball, Box, Point, cpih_region
from cpih_net.geometry import ConvexPolytope, Region


@contextmanager
def old_routes() -> Iterator[None]:
    """The routes before issue 13/15's 3-D work, in this process."""
    saved = (hulls.SWEEP_FROM, hulls.MANY_HALFSPACES, polytope._vertex_slacks,
             polytope._decide_tight_rows)
    hulls.SWEEP_FROM = hulls.MANY_HALFSPACES = 10**9
    polytope._vertex_slacks = lambda *a: None
    polytope._decide_tight_rows = lambda A, b, tol, tight, implicit: tight
    try:
        yield
    finally:
        (hulls.SWEEP_FROM, hulls.MANY_HALFSPACES, polytope._vertex_slacks,
         polytope._decide_tight_rows) = saved


def boxes(n: int, equal: bool, seed: int) -> list[Region]:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.0, 10.0, size=(n, 3))
    half = np.full((n, 3), 0.3) if equal else rng.uniform(0.05, 0.5, size=(n, 3))
    return [Box(c, h) for c, h in zip(centres, half, strict=True)]


def campaign_box_step() -> tuple[list[Region], dict[str, Any]]:
    h = 0.5518875020409687
    regions: list[Region] = [
        Point([-0.30447911286193363, 0.10565448446518755, -0.15883411097773886]),
        Box([-0.8109880918875463, -0.6003288354040659, 0.764543321416526], h),
        Box([-0.16275193671166915, 0.17713907484161256, -0.30633605842929434], h),
        Box([-0.16275193671166915, 0.17713907484161256, -0.30633605842929434], h),
        Box([0.2, -0.1, 0.05], h)]
    return regions, {"level": 2, "self_index": 0}


def campaign_ball_step() -> tuple[list[Region], dict[str, Any]]:
    rng = np.random.default_rng(35)
    own = rng.uniform(-1, 1, size=3)
    regions: list[Region] = [Point(own)] + [Ball(own + rng.normal(scale=0.6, size=3), 0.23)
                                            for _ in range(7)]
    return regions, {"self_index": 0}


def timed(fn: Callable[[], ConvexPolytope], repeat: int) -> tuple[float, int, ConvexPolytope]:
    best = float("inf")
    out = fn()
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return best, peak, out


def distance(a: ConvexPolytope, b: ConvexPolytope) -> str:
    if a.is_empty or b.is_empty:
        return "both empty" if a.is_empty == b.is_empty else "DIFFER"
    return f"{a.hausdorff_distance(b):.1e}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    cases: list[tuple[str, list[Region], dict[str, Any], float | None]] = []
    sizes = [(50, True), (50, False)] if args.quick else [
        (100, True), (200, True), (50, False), (100, False)]
    for n, equal in sizes:
        cases.append((f"{'equal' if equal else 'unequal'} N={n}", boxes(n, equal, args.seed), {},
                      1.0 if (equal and n == 200) or (not equal and n == 100) else None))
    for name, (regions, kw) in (("campaign flat, boxes", campaign_box_step()),
                                ("campaign flat, balls", campaign_ball_step())):
        cases.append((name, regions, kw, None))
    print(f"load average {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f} "
          f"{os.getloadavg()[2]:.1f}, best of {args.repeat}")
    print("| case | new | old | old/new | peak new | peak old | target | same region |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | --- | --- |")
    bad = False
    for name, regions, kw, target in cases:
        call = partial(cpih_region, regions, **kw)
        t_new, m_new, r_new = timed(call, args.repeat)
        with old_routes():
            t_old, m_old, r_old = timed(call, 1)
        same = distance(r_new, r_old)
        bad |= same == "DIFFER" or (same[0].isdigit() and float(same) > 1e-7)
        goal = "" if target is None else f"< {target:g} s: {'met' if t_new < target else 'missed'}"
        print(f"| {name} | {t_new:.3f} s | {t_old:.3f} s | {t_old / t_new:.1f}x | "
              f"{m_new / 2**20:.1f} MiB | {m_old / 2**20:.1f} MiB | {goal} | {same} |",
              flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
