"""The base of the region shapes and their registry (``docs/geometry.md``, "Region shapes").

A shape is what an imprecision region looks like around an observation: its region class,
its norm, the region of the distance-dependent model and how the observation models draw a
point in it. One module per shape (:mod:`~cpih_net.geometry.shapes.box`,
:mod:`~cpih_net.geometry.shapes.ball`) defines a :class:`Shape` and its instance; the registry
:data:`cpih_net.geometry.shapes.SHAPES` finds them in the package and names them, and the
simulator's observation models, the scenario loader, the campaign draws and
:mod:`~cpih_net.geometry.distance` look a shape up there by its name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.geometry.regions import Region

__all__ = ["LIMIT", "MARGIN", "Shape"]

FloatArray = NDArray[np.float64]

#: Regions reaching beyond this coordinate magnitude are never built: an honest region is
#: assumed to lie within ``|coordinate| <= LIMIT`` (docs/imprecision.md), so a value whose
#: region would not is a Byzantine value, and any region is safe for it (the observed point).
LIMIT = 2.0**1000

#: Outward rounding margin, relative to the magnitudes involved (a few ulps of them).
MARGIN = 16.0 * np.finfo(np.float64).eps


class Shape(ABC):
    """One region shape: a stateless value, registered under :attr:`name`.

    Sizes are positive here (a size of 0 is the caller's :class:`~cpih_net.geometry.Point`);
    vectors are float64 arrays.
    """

    #: The name scenarios give the shape (``[imprecision] kind = ...``).
    name: ClassVar[str]
    #: The region class it builds.
    region_class: ClassVar[type[Region]]
    #: One line for the docs: what ``size`` means for this shape.
    description: ClassVar[str]
    #: Where the shape stands in :data:`~cpih_net.geometry.shapes.SHAPES`, the order in
    #: which scenarios list the shapes and campaigns draw them: a new shape takes the next
    #: number, so that the campaigns of earlier seeds draw what they drew.
    rank: ClassVar[int]

    @abstractmethod
    def region(self, center: ArrayLike, size: float) -> Region:
        """The region of ``size`` around ``center``."""

    @abstractmethod
    def norms(self, w: FloatArray) -> FloatArray:
        """The shape's norm of every row of ``(m, d)`` vectors, without overflow and with one
        fixed order of operations (a row has the same bits alone and in any batch)."""

    @abstractmethod
    def distance_region(self, x: FloatArray, o: FloatArray, a: float, b: float) -> Region:
        """A region of this shape (or a :class:`~cpih_net.geometry.Point`) containing every
        ``y`` with ``|y - o| <= a + b |y - x|`` (inputs already validated; overflow is
        ignored by the caller and means a far value: the point ``o``)."""

    @abstractmethod
    def sample_uniform(self, rng: np.random.Generator, center: FloatArray, size: float
                       ) -> FloatArray:
        """A point drawn uniformly in the region of ``size`` around ``center``."""

    @abstractmethod
    def sample_boundary(self, center: FloatArray, size: float, away: FloatArray) -> FloatArray:
        """The boundary point of the region of ``size`` around ``center`` in the direction
        ``away`` (no random draw)."""

    @abstractmethod
    def sample_gaussian(self, rng: np.random.Generator, center: FloatArray, size: float,
                        scale: float) -> FloatArray:
        """A Gaussian of standard deviation ``scale`` centred at ``center``, truncated to the
        region of ``size`` (exactly: one draw per coordinate or radius)."""

    #: Whether :meth:`sample_uniform` draws exactly ``d`` unit uniforms (``rng.random(d)``)
    #: and maps them elementwise: then :meth:`uniform_offsets` draws many points at once.
    draws_uniforms: ClassVar[bool] = False

    def uniform_offsets(self, u: FloatArray, sizes: FloatArray) -> FloatArray:
        """Offsets from the centres of many uniform points, from their ``(m, d)`` unit
        uniforms and ``(m,)`` sizes: bit for bit :meth:`sample_uniform` minus the centre, on a
        generator that yields those uniforms (only where :attr:`draws_uniforms`)."""
        raise NotImplementedError(f"the {self.name} shape does not draw d uniforms a point")

    def __repr__(self) -> str:
        return f"shape({self.name!r})"
