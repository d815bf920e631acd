"""Region shapes, one module each, and the registry the rest of the code looks them up in.

Adding a shape is one module here: a :class:`~cpih_net.geometry.shapes.base.Shape`
subclass and its instance, which :data:`SHAPES` finds (:func:`discover`);
``docs/geometry.md`` ("Region shapes") lists what a shape provides.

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

import importlib
import pkgutil

from numpy.typing import ArrayLike

from cpih_net.errors import InvalidInputError
from cpih_net.geometry.regions import Point, Region
from cpih_net.geometry.shapes.base import Shape

__all__ = ["SHAPES", "Shape", "discover", "region_of_size", "shape"]


def discover(package: str) -> dict[str, Shape]:
    """The :class:`Shape` instances the modules of ``package`` define, by name, in rank order.

    Every module of the package is imported (``base`` too: it defines none), and each
    contributes the instances of the shape classes it defines itself; two shapes of one name
    or one rank are an error (of the author of the second, at import time).
    """
    found: dict[str, Shape] = {}
    path = importlib.import_module(package).__path__
    for info in sorted(pkgutil.iter_modules(path), key=lambda m: m.name):
        module = importlib.import_module(f"{package}.{info.name}")
        for value in vars(module).values():
            if not isinstance(value, Shape) or type(value).__module__ != module.__name__:
                continue  # not a shape, or one this module imports from another
            clash = [s for s in found.values() if s.name == value.name or s.rank == value.rank]
            if clash:
                raise InvalidInputError(f"{package}.{info.name}: shape {value.name!r} (rank "
                                        f"{value.rank}) clashes with {clash[0]!r}")
            found[value.name] = value
    return {s.name: s for s in sorted(found.values(), key=lambda s: s.rank)}


#: The registered shapes by name, in the order scenarios list them and campaigns draw them:
#: every shape a module of this package defines.
SHAPES: dict[str, Shape] = discover(__name__)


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
