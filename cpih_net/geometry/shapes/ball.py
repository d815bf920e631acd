"""The ball shape: a Euclidean ball of radius ``size``, the Euclidean norm.

Examples
--------
>>> from cpih_net.geometry.shapes import shape
>>> ball = shape("ball")
>>> ball.norms(np.array([[3.0, -4.0], [1e300, 1e300]])).tolist()
[5.0, 1.4142135623730952e+300]
>>> ball.sample_boundary(np.array([0.0, 0.0]), 2.0, np.array([3.0, 4.0]))
array([1.2, 1.6])
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from cpih_net.geometry.regions import Ball, Point, Region
from cpih_net.geometry.shapes.base import LIMIT, MARGIN, FloatArray, Shape

__all__ = ["BALL", "BallShape"]


class BallShape(Shape):
    """Euclidean balls: :class:`~cpih_net.geometry.Ball`."""

    name = "ball"
    rank = 1
    region_class = Ball
    description = "a Euclidean ball of radius size (the Euclidean norm)"

    def region(self, center: ArrayLike, size: float) -> Region:
        return Ball(center, size)

    def norms(self, w: FloatArray) -> FloatArray:
        m = np.max(np.abs(w), axis=1)
        safe = np.where(m > 0, m, 1.0)  # each row scaled by its largest coordinate
        total = np.zeros(w.shape[0])
        for k in range(w.shape[1]):  # a fixed summation order
            c = w[:, k] / safe
            total += c * c
        return np.asarray(m * np.sqrt(total))

    def distance_region(self, x: FloatArray, o: FloatArray, a: float, b: float) -> Region:
        v = o * 0.25 - x * 0.25  # quarter units: no difference of finite floats overflows
        aq = a * 0.25 / (1.0 - b)  # the widening a / (1 - b), in quarter units
        dist = float(self.norms(v.reshape(1, -1))[0])
        shift = (b * b / (1.0 - b * b)) * v
        radius = 4.0 * (b * dist / (1.0 - b * b) + aq)
        centre = o + 4.0 * shift
        if not np.all(np.isfinite(centre)) or not math.isfinite(radius):
            return Point(o)
        if radius > 0:
            radius += MARGIN * (radius + float(np.max(np.abs(centre)))
                                + float(np.max(np.abs(x))))
        if radius + float(np.max(np.abs(centre))) > LIMIT:
            return Point(o)
        return Point(centre) if radius == 0.0 else Ball(centre, radius)

    def sample_uniform(self, rng: np.random.Generator, center: FloatArray, size: float
                       ) -> FloatArray:
        d = center.size
        direction = rng.standard_normal(d)
        norm = float(np.linalg.norm(direction))
        radius = size * rng.random() ** (1.0 / d)
        return center + (radius / norm) * direction if norm > 0 else center.copy()

    def sample_boundary(self, center: FloatArray, size: float, away: FloatArray) -> FloatArray:
        norm = float(np.linalg.norm(away))
        return center + (size / norm) * away if norm > 0 else center.copy()

    def sample_gaussian(self, rng: np.random.Generator, center: FloatArray, size: float,
                        scale: float) -> FloatArray:
        # Isotropic Gaussian truncated to the ball: a uniform direction and a radius drawn by
        # inverting P(|z| <= rho) = P(d/2, rho^2 / (2 scale^2)) (regularised lower gamma).
        from scipy import special

        d = center.size
        direction = rng.standard_normal(d)
        norm = float(np.linalg.norm(direction))
        top = special.gammainc(d / 2.0, size**2 / (2.0 * scale**2))
        radius = scale * math.sqrt(2.0 * special.gammaincinv(d / 2.0, rng.random() * top))
        radius = min(radius, size)
        return center + (radius / norm) * direction if norm > 0 else center.copy()


#: The one instance the registry holds.
BALL = BallShape()
