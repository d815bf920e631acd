"""The box shape: an axis-aligned cube of half-width ``size``, the max norm.

Examples
--------
>>> from cpih_net.geometry.shapes import shape
>>> box = shape("box")
>>> box.norms(np.array([[3.0, -4.0]])).tolist()
[4.0]
>>> box.sample_boundary(np.array([5.0, 5.0]), 1.0, np.array([5.0, -1.0]))
array([6., 4.])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from cpih_net.geometry.regions import Box, Point, Region
from cpih_net.geometry.shapes.base import LIMIT, MARGIN, FloatArray, Shape

__all__ = ["BOX", "BoxShape"]


class BoxShape(Shape):
    """Axis-aligned boxes (the paper's squares): :class:`~cpih_net.geometry.Box`."""

    name = "box"
    rank = 0
    region_class = Box
    description = "an axis-aligned cube of half-width size (the max norm)"
    draws_uniforms = True

    def region(self, center: ArrayLike, size: float) -> Region:
        return Box(center, size)

    def norms(self, w: FloatArray) -> FloatArray:
        return np.asarray(np.max(np.abs(w), axis=1))

    def distance_region(self, x: FloatArray, o: FloatArray, a: float, b: float) -> Region:
        # per axis k, the largest excursion of y_k - o_k away from (up) and towards (down)
        # the observer, sign-wise, over R with a = 0 (docs/imprecision.md, section 2);
        # quarter units: no difference of finite floats overflows
        v = o * 0.25 - x * 0.25
        aq = a * 0.25 / (1.0 - b)  # the widening a / (1 - b), in quarter units
        absv = np.abs(v)
        d = v.size
        order = np.sort(absv)
        top = float(order[-1])
        second = float(order[-2]) if d > 1 else 0.0
        others = np.where(absv == top, second, top)  # per axis, the largest over the others
        far = b / (1.0 - b)
        near = b / (1.0 + b)
        base = far * others
        own_away = far * absv
        own_toward = near * absv
        up = np.maximum(base, np.where(v > 0, own_away, own_toward)) + aq
        down = np.maximum(base, np.where(v < 0, own_away, own_toward)) + aq
        centre = o + 2.0 * (up - down)
        half = 2.0 * (up + down)
        if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(half))):
            return Point(o)
        scale = float(np.max(np.abs(centre))) + float(np.max(np.abs(x))) + float(np.max(half))
        half = half + MARGIN * scale * (half > 0)
        if float(np.max(np.abs(centre) + half)) > LIMIT:
            return Point(o)
        if not np.any(half > 0):
            return Point(o)
        return Box(centre, half)

    def sample_uniform(self, rng: np.random.Generator, center: FloatArray, size: float
                       ) -> FloatArray:
        return np.asarray(center + size * (2.0 * rng.random(center.size) - 1.0))

    def sample_boundary(self, center: FloatArray, size: float, away: FloatArray) -> FloatArray:
        return np.asarray(center + size * np.sign(away))

    def sample_gaussian(self, rng: np.random.Generator, center: FloatArray, size: float,
                        scale: float) -> FloatArray:
        from scipy import special

        edge = special.ndtr(size / scale)
        u = rng.uniform(1.0 - edge, edge, center.size)
        return np.asarray(center + scale * np.clip(special.ndtri(u), -size / scale, size / scale))

    def uniform_offsets(self, u: FloatArray, sizes: FloatArray) -> FloatArray:
        return np.asarray(sizes[:, None] * (2.0 * u - 1.0))


#: The one instance the registry holds.
BOX = BoxShape()
