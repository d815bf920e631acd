"""Region shapes, one module each, and the registry the rest of the code looks them up in.

Adding a shape is one module here (a :class:`~cpih_net.geometry.shapes.base.Shape`
subclass and its instance) and its entry in :data:`SHAPES`; ``docs/geometry.md`` ("Region
shapes") lists what a shape provides.

Examples
--------
>>> list(SHAPES)
['box', 'ball']
>>> shape("ball").region([0.0, 0.0], 1.0)
Ball([0.0, 0.0], 1.0)
>>> shape("disc")
Traceback (most recent call last):
...
cpih_net.errors.InvalidInputError: unknown region kind 'disc' (expected 'box' or 'ball')
"""

from __future__ import annotations

from numpy.typing import ArrayLike

from cpih_net.errors import InvalidInputError
from cpih_net.geometry.regions import Point, Region
from cpih_net.geometry.shapes.ball import BALL
from cpih_net.geometry.shapes.base import Shape
from cpih_net.geometry.shapes.box import BOX

__all__ = ["SHAPES", "Shape", "region_of_size", "shape"]

#: The registered shapes by name, in the order scenarios list them and campaigns draw them.
SHAPES: dict[str, Shape] = {s.name: s for s in (BOX, BALL)}


def shape(kind: str) -> Shape:
    """The registered shape named ``kind``, or :class:`~cpih_net.errors.InvalidInputError`."""
    found = SHAPES.get(kind)
    if found is None:
        names = " or ".join(repr(n) for n in SHAPES)
        raise InvalidInputError(f"unknown region kind {kind!r} (expected {names})")
    return found


def region_of_size(kind: str, center: ArrayLike, size: float) -> Region:
    """The region of ``size`` around ``center``: a :class:`~cpih_net.geometry.Point` at size
    0, else the shape's (a box of half-width or a ball of radius ``size``).

    Examples
    --------
    >>> region_of_size("box", [1.0, 2.0], 0.5), region_of_size("ball", [1.0], 0.0)
    (Box([1.0, 2.0], [0.5, 0.5]), Point([1.0]))
    """
    if size == 0:
        return Point(center)
    return shape(kind).region(center, size)
