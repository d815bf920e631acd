"""Imprecision regions: the convex sets known to contain an agent's true state.

Four kinds cover the paper and its extensions: a :class:`Point` (no imprecision),
an axis-aligned :class:`Box`, a Euclidean :class:`Ball` and a convex
:class:`Polytope` given by its vertices. All are immutable and work in any
dimension ``d >= 1``.

The geometry only ever needs two things of a region: its *support function*
``h(u) = max_{x in B} u.x`` and, for polytopes, its vertices.

Regions are values, as shapely's geometries are: two regions are equal (``==``) when they
are of the same type and have exactly the same coordinates (a :class:`Polytope`: the same
vertex set, in any order), and equal regions hash alike, so they work as dict keys and in
sets. The comparison is exact, float for float (``0.0`` and ``-0.0`` are equal); regions of
different types are unequal even when they are the same set (``Box(c, 0) != Point(c)``), and
a region never equals a non-region. Coordinates are always finite (the constructors refuse NaN
and infinities), so equality is reflexive. :meth:`Region.equals_exact` compares within a
tolerance.

Examples
--------
>>> Box([0, 0], 1) == Box([0.0, 0.0], [1.0, 1.0]), Box([0, 0], 1) == Box([0, 0], 2)
(True, False)
>>> len({Ball([1, 2], 0.5), Ball([1.0, 2.0], 0.5), Point([1, 2])})
2
>>> Box([0, 0], 1).equals_exact(Box([1e-9, 0], 1), tolerance=1e-6)
True
"""

from __future__ import annotations

import contextlib
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from functools import lru_cache
from hashlib import blake2b
from itertools import product
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import DimensionMismatchError, InvalidInputError, InvalidRegionError
from cpih_net.geometry.highs import simplex_limit

__all__ = ["Ball", "Box", "Point", "Polytope", "Region", "common_dimension", "in_frame"]

FloatArray = NDArray[np.float64]


def as_finite_vector(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a read-only 1-D float array, or raise naming ``name``."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidRegionError(f"{name} must be a vector of numbers, got {value!r}") from exc
    if array.ndim == 0:
        array = array.reshape(1)
    if array.ndim != 1 or array.size == 0:
        raise InvalidRegionError(f"{name} must be a non-empty vector, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidRegionError(f"{name} has NaN or infinite coordinates: {array.tolist()}")
    array.flags.writeable = False
    return array


def as_finite_points(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a read-only ``(n, d)`` float array, or raise naming ``name``."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidRegionError(f"{name} must be an array of points, got {value!r}") from exc
    if array.ndim == 1:
        array = array.reshape(-1, 1)
    if array.ndim != 2 or array.shape[0] == 0 or array.shape[1] == 0:
        raise InvalidRegionError(f"{name} must have shape (n, d) with n, d >= 1, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidRegionError(f"{name} has NaN or infinite coordinates")
    array.flags.writeable = False
    return array


def _as_directions(directions: ArrayLike, dim: int) -> tuple[FloatArray, bool]:
    u = np.asarray(directions, dtype=np.float64)
    single = u.ndim == 1
    u = np.atleast_2d(u)
    if u.shape[-1] != dim:
        raise DimensionMismatchError(f"directions have dimension {u.shape[-1]}, region has {dim}")
    return u, single


def _canonical(array: FloatArray) -> FloatArray:
    """``array`` with ``-0.0`` as ``0.0`` (equal coordinates, equal bytes)."""
    return array + 0.0


class Region(ABC):
    """A compact convex set in R^d that contains an agent's true state.

    Regions are immutable values: ``==`` and :func:`hash` go by type and coordinates (see the
    module notes).
    """

    __slots__ = ("_hash",)
    _hash: int  # computed on first use: the arrays are read-only

    @abstractmethod
    def _key(self) -> tuple[FloatArray, ...]:
        """The arrays that define the region, compared exactly by ``==``."""

    def __eq__(self, other: object) -> bool:
        if self is other:
            return True
        if type(other) is not type(self):
            return NotImplemented if not isinstance(other, Region) else False
        assert isinstance(other, Region)
        mine, theirs = self._key(), other._key()
        return all(a.shape == b.shape and bool(np.array_equal(a, b))
                   for a, b in zip(mine, theirs, strict=True))

    def __hash__(self) -> int:
        try:
            return self._hash
        except AttributeError:
            pass
        digest = blake2b(type(self).__name__.encode(), digest_size=8)
        for array in self._key():
            digest.update(repr(array.shape).encode())
            digest.update(np.ascontiguousarray(_canonical(array)).tobytes())
        value = int.from_bytes(digest.digest(), "little", signed=True)
        object.__setattr__(self, "_hash", value)
        return value

    def equals_exact(self, other: Region, tolerance: float = 0.0) -> bool:
        """Whether ``other`` is of the same type with every coordinate within ``tolerance``
        (absolute) of this one's; ``tolerance=0`` is ``==``.

        Examples
        --------
        >>> Ball([0, 0], 1).equals_exact(Ball([0, 0], 1 + 1e-12), 1e-9)
        True
        >>> Ball([0, 0], 1).equals_exact(Box([0, 0], 1), 1.0)
        False
        """
        if not math.isfinite(tolerance) or tolerance < 0:
            raise InvalidRegionError(f"tolerance must be finite and >= 0, got {tolerance!r}")
        if type(other) is not type(self):
            return False
        return all(a.shape == b.shape and bool(np.all(np.abs(a - b) <= tolerance))
                   for a, b in zip(self._key(), other._key(), strict=True))

    @property
    @abstractmethod
    def dim(self) -> int:
        """The dimension d of the ambient space."""

    @property
    @abstractmethod
    def center(self) -> FloatArray:
        """A representative point of the region (its centre of symmetry where it has one)."""

    @property
    @abstractmethod
    def vertices(self) -> FloatArray | None:
        """The vertices as an ``(m, d)`` array, or ``None`` for a ball of positive radius."""

    @abstractmethod
    def _support(self, u: FloatArray) -> FloatArray:
        """Support function for a ``(m, d)`` batch of directions."""

    def support(self, directions: ArrayLike) -> FloatArray | float:
        """Support function ``h(u) = max_{x in B} u.x``, for one direction or a batch.

        Examples
        --------
        >>> Box([0.0, 0.0], 1.0).support([1.0, 1.0])
        2.0
        """
        u, single = _as_directions(directions, self.dim)
        values = self._support(u)
        return float(values[0]) if single else values

    def lower(self, directions: ArrayLike) -> FloatArray | float:
        """``m(u) = min_{x in B} u.x``, the lowest value of ``u.x`` over the region.

        Examples
        --------
        >>> Ball([1.0, 0.0], 0.5).lower([1.0, 0.0])
        0.5
        """
        u, single = _as_directions(directions, self.dim)
        values = -self._support(-u)
        return float(values[0]) if single else values

    def contains(self, point: ArrayLike, tol: float = 0.0) -> bool:
        """Whether ``point`` lies in the region, up to ``tol`` in every direction."""
        x = np.asarray(point, dtype=np.float64)
        if x.shape != (self.dim,):
            raise DimensionMismatchError(f"point has shape {x.shape}, region dimension {self.dim}")
        return self._contains(x, tol)

    @abstractmethod
    def _contains(self, x: FloatArray, tol: float) -> bool: ...

    @property
    def is_point(self) -> bool:
        """Whether the region is a single point (no imprecision)."""
        v = self.vertices
        return v is not None and v.shape[0] == 1

    def circumscribed(self, tolerance: float) -> Region:
        """A polytope region that contains this one (the region itself when it is one)."""
        del tolerance
        return self

    def _bounds(self) -> tuple[FloatArray, FloatArray]:
        """The lowest and highest coordinates (here from the vertices; curved regions say)."""
        verts = self.vertices
        if verts is None:  # pragma: no cover - a user subclass without vertices
            raise InvalidInputError(f"{type(self).__name__} has no vertices and no bounds")
        return verts.min(axis=0), verts.max(axis=0)

    def _in_frame(self, origin: FloatArray, scale: float) -> Region:
        """``(region - origin) / scale``, of the same shape (here the polytope of the moved
        vertices); ``scale`` a power of two keeps it exact up to the translation."""
        return Polytope.of_vertices((np.asarray(self.vertices) - origin) / scale)


@lru_cache(maxsize=8)
def _signs(d: int) -> FloatArray:
    return np.array(list(product((-1.0, 1.0), repeat=d)))


def _dedupe_rows(points: FloatArray) -> FloatArray:
    return np.unique(points, axis=0)


class Point(Region):
    """A single point: an exactly known state.

    Examples
    --------
    >>> Point([1.0, 2.0]).vertices
    array([[1., 2.]])
    """

    __slots__ = ("_x",)

    def __init__(self, x: ArrayLike) -> None:
        self._x = as_finite_vector(x, "Point coordinates")

    @classmethod
    def _trusted(cls, x: FloatArray) -> Point:
        """A point of the read-only, finite coordinates ``x``, not checked again."""
        out = cls.__new__(cls)
        out._x = x
        return out

    def _key(self) -> tuple[FloatArray, ...]:
        return (self._x,)

    def __repr__(self) -> str:
        return f"Point({self._x.tolist()})"

    @property
    def dim(self) -> int:
        return int(self._x.size)

    @property
    def center(self) -> FloatArray:
        return self._x

    @property
    def vertices(self) -> FloatArray:
        return self._x.reshape(1, -1)

    def _support(self, u: FloatArray) -> FloatArray:
        return u @ self._x

    def _bounds(self) -> tuple[FloatArray, FloatArray]:
        return self._x, self._x

    def _in_frame(self, origin: FloatArray, scale: float) -> Region:
        return Point((self._x - origin) / scale)

    def _contains(self, x: FloatArray, tol: float) -> bool:
        return bool(np.all(np.abs(x - self._x) <= tol))


class Box(Region):
    """An axis-aligned box ``{x : |x_j - c_j| <= h_j}``.

    Parameters
    ----------
    center : array_like, shape (d,)
    half_widths : float or array_like, shape (d,)
        Half side lengths, one for all axes or one per axis; each must be >= 0.
        A box of zero size is a point.

    Examples
    --------
    >>> Box([0.0, 0.0], [1.0, 0.5]).vertices.shape
    (4, 2)
    >>> Box([3.0], 0.0).is_point
    True
    """

    __slots__ = ("_c", "_h", "_v")

    def __init__(self, center: ArrayLike, half_widths: ArrayLike) -> None:
        c = as_finite_vector(center, "Box center")
        h = np.array(half_widths, dtype=np.float64)
        if h.ndim == 0:
            h = np.full(c.shape, float(h))
        if h.shape != c.shape:
            raise DimensionMismatchError(
                f"Box half_widths have shape {h.shape}, center has shape {c.shape}"
            )
        if not np.all(np.isfinite(h)):
            raise InvalidRegionError("Box half_widths must be finite")
        if np.any(h < 0):
            raise InvalidRegionError(f"Box half_widths must be >= 0, got {h.tolist()}")
        h.flags.writeable = False
        self._c = c
        self._h = h
        self._v: FloatArray | None = None

    @classmethod
    def _trusted(cls, c: FloatArray, h: FloatArray) -> Box:
        """A box of the read-only, finite centre ``c`` and half-widths ``h >= 0`` (same
        shape), not checked again."""
        out = cls.__new__(cls)
        out._c, out._h, out._v = c, h, None
        return out

    def _key(self) -> tuple[FloatArray, ...]:
        return (self._c, self._h)

    def __repr__(self) -> str:
        return f"Box({self._c.tolist()}, {self._h.tolist()})"

    @property
    def dim(self) -> int:
        return int(self._c.size)

    @property
    def center(self) -> FloatArray:
        return self._c

    @property
    def half_widths(self) -> FloatArray:
        """Half side lengths per axis."""
        return self._h

    @property
    def vertices(self) -> FloatArray:
        if self._v is None:
            corners = _dedupe_rows(self._c + _signs(self.dim) * self._h)
            corners.flags.writeable = False
            self._v = corners
        return self._v

    def _support(self, u: FloatArray) -> FloatArray:
        return u @ self._c + np.abs(u) @ self._h

    def _bounds(self) -> tuple[FloatArray, FloatArray]:
        return self._c - self._h, self._c + self._h

    def _in_frame(self, origin: FloatArray, scale: float) -> Region:
        return Box((self._c - origin) / scale, self._h / scale)

    def _contains(self, x: FloatArray, tol: float) -> bool:
        return bool(np.all(np.abs(x - self._c) <= self._h + tol))


def in_frame(regions: Sequence[Region], origin: FloatArray, scale: float) -> list[Region]:
    """Every region's ``(region - origin) / scale`` (:meth:`Region._in_frame`), the points
    and the boxes in one numpy pass each: the same floats as one by one.

    >>> moved = in_frame([Point([3.0, 1.0]), Box([1.0, 1.0], 2.0)], np.array([1.0, 1.0]), 2.0)
    >>> moved[0] == Point([1.0, 0.0]), moved[1] == Box([0.0, 0.0], 1.0)
    (True, True)
    """
    out: list[Region | None] = [None] * len(regions)
    points = [i for i, r in enumerate(regions) if type(r) is Point]
    boxes = [i for i, r in enumerate(regions) if type(r) is Box]
    if not scale > 0:  # the frame's scale is positive; anything else: one by one
        points = boxes = []
    with np.errstate(over="ignore"):
        if len(points) > 1 and len({regions[i].dim for i in points}) == 1:
            x = (np.array([regions[i].center for i in points]) - origin) / scale
            if np.all(np.isfinite(x)):  # else the regions' own constructors say why
                x.flags.writeable = False
                for i, xi in zip(points, x, strict=True):
                    out[i] = Point._trusted(xi)
        typed = [r for r in regions if isinstance(r, Box) and type(r) is Box]
        if len(typed) > 1 and len({r.dim for r in typed}) == 1:
            c = (np.array([r.center for r in typed]) - origin) / scale
            h = np.array([r.half_widths for r in typed]) / scale
            if np.all(np.isfinite(c)) and np.all(np.isfinite(h)):
                c.flags.writeable = h.flags.writeable = False
                for i, ci, hi in zip(boxes, c, h, strict=True):
                    out[i] = Box._trusted(ci, hi)
    return [r._in_frame(origin, scale) if o is None else o
            for r, o in zip(regions, out, strict=True)]


class Ball(Region):
    """A closed Euclidean ball.

    A ball has a curved boundary: regions built from balls of *different* radii
    are approximated from the safe side (see :meth:`circumscribed`). Balls that
    all share one radius are handled exactly.

    Examples
    --------
    >>> Ball([0.0, 0.0], 2.0).support([3.0, 4.0])
    10.0
    """

    __slots__ = ("_c", "_r")

    def __init__(self, center: ArrayLike, radius: float) -> None:
        c = as_finite_vector(center, "Ball center")
        try:
            r = float(radius)
        except (TypeError, ValueError) as exc:
            raise InvalidRegionError(f"Ball radius must be a number, got {radius!r}") from exc
        if not math.isfinite(r) or r < 0:
            raise InvalidRegionError(f"Ball radius must be finite and >= 0, got {radius!r}")
        self._c = c
        self._r = r

    def _key(self) -> tuple[FloatArray, ...]:
        return (self._c, np.array([self._r]))

    def __repr__(self) -> str:
        return f"Ball({self._c.tolist()}, {self._r})"

    @property
    def dim(self) -> int:
        return int(self._c.size)

    @property
    def center(self) -> FloatArray:
        return self._c

    @property
    def radius(self) -> float:
        """The radius (0 for a point)."""
        return self._r

    @property
    def vertices(self) -> FloatArray | None:
        return self._c.reshape(1, -1) if self._r == 0 else None

    def _support(self, u: FloatArray) -> FloatArray:
        return u @ self._c + self._r * np.linalg.norm(u, axis=1)

    def _bounds(self) -> tuple[FloatArray, FloatArray]:
        return self._c - self._r, self._c + self._r

    def _in_frame(self, origin: FloatArray, scale: float) -> Region:
        return Ball((self._c - origin) / scale, self._r / scale)

    def _contains(self, x: FloatArray, tol: float) -> bool:
        return bool(np.linalg.norm(x - self._c) <= self._r + tol)

    def circumscribed(self, tolerance: float) -> Region:
        """A polytope that contains the ball and lies within ``(1 + tolerance) * radius``.

        All balls of one dimension and tolerance share the same facet normals.

        Examples
        --------
        >>> outer = Ball([0.0, 0.0], 1.0).circumscribed(1e-3)
        >>> bool(np.all(np.linalg.norm(outer.vertices, axis=1) <= 1.001 + 1e-12))
        True
        """
        if self._r == 0:
            return Point(self._c)
        if self.dim == 1:
            return Box(self._c, self._r)
        unit = _unit_circumscribed_vertices(self.dim, float(tolerance))
        return Polytope(self._c + self._r * unit)


@lru_cache(maxsize=32)
def _unit_circumscribed_vertices(dim: int, tolerance: float) -> FloatArray:
    """Vertices of a polytope containing the unit ball, circumradius <= 1 + tolerance."""
    if not tolerance > 0:
        raise InvalidRegionError(f"ball tolerance must be > 0, got {tolerance!r}")
    if dim == 2:
        m = math.ceil(math.pi / math.acos(1.0 / (1.0 + tolerance)))
        m = max(4, 4 * math.ceil(m / 4))  # facet normals include the axes
        angles = (2 * np.arange(m) + 1) * math.pi / m
        verts = np.column_stack([np.cos(angles), np.sin(angles)]) / math.cos(math.pi / m)
        verts.flags.writeable = False
        return verts
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    count = 2 * dim + 8
    while True:
        normals = np.vstack([np.eye(dim), -np.eye(dim), _sphere_points(dim, count)])
        halfspaces = np.hstack([normals, -np.ones((len(normals), 1))])
        verts = HalfspaceIntersection(halfspaces, np.zeros(dim)).intersections
        verts = verts[ConvexHull(verts).vertices]
        if np.max(np.linalg.norm(verts, axis=1)) <= 1.0 + tolerance:
            verts.flags.writeable = False
            return verts
        count *= 2


def _sphere_points(dim: int, count: int) -> FloatArray:
    """Well-spread deterministic unit vectors (a Fibonacci lattice in 3D)."""
    if dim == 3:
        i = np.arange(count) + 0.5
        phi = np.arccos(1 - 2 * i / count)
        theta = math.pi * (1 + 5**0.5) * i
        return np.column_stack(
            [np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]
        )
    rng = np.random.default_rng(12345 + dim)  # fixed: the result must not depend on a seed
    pts = rng.standard_normal((count, dim))
    return pts / np.linalg.norm(pts, axis=1, keepdims=True)


class Polytope(Region):
    """The convex hull of finitely many points.

    Interior points are dropped; a polytope of one point is a point.

    Examples
    --------
    >>> Polytope([[0, 0], [2, 0], [0, 2], [0.5, 0.5]]).vertices.shape
    (3, 2)
    """

    __slots__ = ("_v",)

    def __init__(self, vertices: ArrayLike) -> None:
        v = _dedupe_rows(as_finite_points(vertices, "Polytope vertices"))
        n, d = v.shape
        if n > d + 1:
            from scipy.spatial import ConvexHull, QhullError

            # A flat or tiny set keeps every point: the support function is unaffected.
            with contextlib.suppress(QhullError, ValueError):
                v = v[np.sort(ConvexHull(v).vertices)]
        v.flags.writeable = False
        self._v = v

    @classmethod
    def of_vertices(cls, vertices: FloatArray) -> Polytope:
        """A polytope from finite ``(n, d)`` points already known to be its vertices (or a
        superset of them), without recomputing the hull: the support function is the same."""
        out = cls.__new__(cls)
        v = np.array(vertices, dtype=np.float64)
        v.flags.writeable = False
        out._v = v
        return out

    def __repr__(self) -> str:
        return f"Polytope({self._v.tolist()})"

    def _key(self) -> tuple[FloatArray, ...]:
        # the vertex set, in one order whatever the order given (rows sorted)
        return (_dedupe_rows(_canonical(self._v)),)

    def equals_exact(self, other: Region, tolerance: float = 0.0) -> bool:
        """Whether ``other`` is a polytope whose vertices are, one for one, within
        ``tolerance`` of this one's (every vertex of each near a vertex of the other)."""
        if tolerance == 0 or not isinstance(other, Polytope):
            return super().equals_exact(other, tolerance)
        if not math.isfinite(tolerance) or tolerance < 0:
            raise InvalidRegionError(f"tolerance must be finite and >= 0, got {tolerance!r}")
        a, b = self._v, other._v
        if a.shape[1] != b.shape[1]:
            return False
        gaps = np.max(np.abs(a[:, None, :] - b[None, :, :]), axis=2)
        return bool(np.all(gaps.min(axis=1) <= tolerance) and np.all(gaps.min(axis=0) <= tolerance))

    @property
    def dim(self) -> int:
        return int(self._v.shape[1])

    @property
    def center(self) -> FloatArray:
        return np.asarray(self._v.mean(axis=0))

    @property
    def vertices(self) -> FloatArray:
        return self._v

    def _support(self, u: FloatArray) -> FloatArray:
        return np.asarray(np.max(u @ self._v.T, axis=1))

    def _contains(self, x: FloatArray, tol: float) -> bool:
        from scipy.optimize import linprog

        n, d = self._v.shape
        res = linprog(
            np.zeros(n),
            A_eq=np.vstack([self._v.T, np.ones(n)]),
            b_eq=np.append(x, 1.0),
            bounds=(0, None),
            method="highs",
            # a bound on HiGHS' work (it sets none): a program stopped there (status 1) is
            # answered as one HiGHS could not solve, by the distance below
            options={"maxiter": simplex_limit(d + 1, n)},
        )
        if res.status == 0:
            return True
        if tol <= 0:
            return False
        # Within tol of the hull: check the support function in the hull's facet normals.
        return bool(_distance_to_hull(self._v, x) <= tol)


def _distance_to_hull(vertices: FloatArray, x: FloatArray) -> float:
    from cpih_net.geometry.polytope import ConvexPolytope

    return float(np.linalg.norm(ConvexPolytope.from_vertices(vertices).nearest(x) - x))


def common_dimension(regions: Sequence[Any]) -> int:
    """The common dimension of a non-empty sequence of regions, or raise.

    Examples
    --------
    >>> common_dimension([Point([0, 0]), Box([1, 1], 0.5)])
    2
    """
    if isinstance(regions, Region):
        raise InvalidRegionError("expected a sequence of regions, got a single region")
    try:
        items = list(regions)
    except TypeError as exc:
        raise InvalidRegionError(f"expected a sequence of regions, got {regions!r}") from exc
    if not items:
        raise InvalidRegionError("the region list is empty")
    for i, r in enumerate(items):
        if not isinstance(r, Region):
            raise InvalidRegionError(f"regions[{i}] is not a Region: {r!r}")
    dims = {r.dim for r in items}
    if len(dims) != 1:
        raise DimensionMismatchError(f"regions have mixed dimensions {sorted(dims)}")
    return dims.pop()

