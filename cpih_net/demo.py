"""``cpih demo``: the CPIH safe region of the paper's six-agent example, printed and plotted."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cpih_net.geometry import Box, Point, Region, centerpoint_region, cpih_region, invariant_hull

__all__ = ["PAPER_STATES", "configure", "demo_regions", "run"]

#: Six pairwise-adjacent agents in the plane; agent 5 is the Byzantine one.
PAPER_STATES = np.array([[1.0, 1.0], [8.0, 2.0], [9.0, 7.0], [4.0, 9.0], [0.0, 6.0], [5.0, 5.0]])


def demo_regions(delta: float, observer: int = 0) -> list[Region]:
    """What ``observer`` sees: its own state exactly, every other state as a square."""
    return [Point(x) if i == observer else Box(x, delta) for i, x in enumerate(PAPER_STATES)]


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--delta", type=float, default=0.5,
                        help="half-width of the square imprecision regions (default 0.5)")
    parser.add_argument("--plot", type=Path, default=None, metavar="PNG",
                        help="also draw the regions, invariant hull and safe region to this file")


def run(args: argparse.Namespace) -> int:
    delta = float(args.delta)
    if not delta >= 0:
        print("cpih demo: --delta must be >= 0")
        return 2
    regions = demo_regions(delta)
    plain = cpih_region(regions)
    trusted = cpih_region(regions, self_index=0)
    hull = invariant_hull(regions)
    exact = centerpoint_region(PAPER_STATES)
    print(f"Six agents in the plane, squares of half-width {delta}; agent 0 observes.")
    print(f"  level t = ceil(N/(d+1)) = {-(-len(regions) // 3)} (k = {len(regions) - 1}-subsets)")
    for name, region in (("invariant hull", hull), ("CPIH safe region", plain),
                         ("CPIH with self-trust", trusted), ("centerpoint region (exact)", exact)):
        if region.is_empty:
            print(f"  {name:<28} empty")
            continue
        centre = region.chebyshev_center()
        assert centre is not None
        print(f"  {name:<28} dim {region.dim}, area {region.volume:7.3f}, "
              f"{len(region.vertices)} vertices, Chebyshev centre ({centre[0]:.3f}, {centre[1]:.3f})")
    if args.plot is not None:
        _plot(args.plot, regions, hull, plain, trusted)
        print(f"  picture written to {args.plot}")
    return 0


def _plot(path: Path, regions: list[Region], *polytopes: object) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as Patch

    fig, ax = plt.subplots(figsize=(6, 6))
    for r in regions:
        v = r.vertices
        assert v is not None
        if len(v) == 1:
            ax.plot(*v[0], "ko")
        else:
            ring = v[np.argsort(np.arctan2(*(v - v.mean(axis=0)).T[::-1]))]
            ax.add_patch(Patch(ring, closed=True, fill=False, ec="0.4"))
    styles = (("invariant hull", "tab:blue", 0.15), ("CPIH safe region", "tab:green", 0.45),
              ("CPIH with self-trust", "tab:orange", 0.25))
    for poly, (label, colour, alpha) in zip(polytopes, styles, strict=True):
        verts = getattr(poly, "vertices", np.zeros((0, 2)))
        if len(verts) >= 3:
            ax.add_patch(Patch(verts, closed=True, fc=colour, alpha=alpha, label=label))
    ax.set_xlim(-1.5, 10.5)
    ax.set_ylim(-0.5, 10.5)
    ax.set_aspect("equal")
    ax.legend(loc="upper left")
    ax.set_title("Regions seen by agent 0, and the safe regions")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
