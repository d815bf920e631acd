from __future__ import annotations

import os

import numpy as np

from cpih_net.geometry import Box, Point, Polytope, Region


def random_region(rng: np.random.Generator, d: int, kind: str, spread: float = 10.0) -> Region:
    """One random region of ``kind`` ("point", "box", "cube" or "poly") in R^d."""
    centre = rng.uniform(0, spread, d)
    if kind == "point":
        return Point(centre)
    if kind == "box":
        return Box(centre, rng.uniform(0.05, 1.5, d))
    if kind == "cube":
        return Box(centre, 0.7)
    count = d + 1 + int(rng.integers(0, 2))
    return Polytope(centre + rng.uniform(-1.2, 1.2, (count, d)))


def random_regions(rng: np.random.Generator, n: int, d: int, kinds: tuple[str, ...]
                   ) -> list[Region]:
    return [random_region(rng, d, str(rng.choice(kinds))) for _ in range(n)]


def examples(n: int) -> int:
    """Hypothesis example count, scaled by ``CPIH_EXAMPLES_SCALE`` for thorough local runs."""
    return max(1, int(n * float(os.environ.get("CPIH_EXAMPLES_SCALE", "1"))))
