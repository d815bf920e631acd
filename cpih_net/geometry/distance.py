"""Regions for imprecision that grows with distance: ``|x_j - o| <= a + b |x_j - x_i|``.

An observer ``i`` at its exact state ``x`` sees a neighbour at ``o``, and the model promises
that the neighbour's true state ``y`` satisfies ``|y - o| <= a + b |y - x|`` (``a >= 0``,
``0 <= b < 1``, the max norm for boxes, the Euclidean norm for balls). That set ``R`` is not
always convex; :func:`distance_region` returns a box or ball that contains it (the smallest
one when ``a = 0``, and within ``2ab / (1 - b^2)`` of the smallest otherwise).
``docs/imprecision.md`` has the derivation and the proofs.

Examples
--------
>>> ball = distance_region("ball", [0.0, 0.0], [1.0, 0.0], 0.0, 0.5)  # an Apollonius ball
>>> ball.center.tolist(), round(ball.radius, 12)  # (o - b^2 x) / (1 - b^2), b|o - x| / (1 - b^2)
([1.3333333333333333, 0.0], 0.666666666667)
>>> box = distance_region("box", [0.0, 0.0], [1.0, 0.0], 0.0, 0.5)
>>> box.center.round(12).tolist(), box.half_widths.round(12).tolist()  # [2/3, 2] x [-1, 1]
([1.333333333333, 0.0], [0.666666666667, 1.0])
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import InvalidInputError
from cpih_net.geometry.regions import Region, as_finite_vector
from cpih_net.geometry.shapes import shape
from cpih_net.geometry.shapes.base import LIMIT

__all__ = ["LIMIT", "distance_region", "distance_set_contains", "norms", "validate_growth"]

FloatArray = NDArray[np.float64]



def validate_growth(a: float, b: float) -> None:
    """Raise :class:`~cpih_net.errors.InvalidInputError` unless ``a >= 0`` and ``0 <= b < 1``
    (both finite).

    Examples
    --------
    >>> validate_growth(0.0, 1.0)
    Traceback (most recent call last):
    ...
    cpih_net.errors.InvalidInputError: the growth per unit of distance b must be in [0, 1), got 1.0
    """
    if not (isinstance(a, (int, float)) and math.isfinite(a) and a >= 0):
        raise InvalidInputError(f"the constant imprecision a must be finite and >= 0, got {a!r}")
    if not (isinstance(b, (int, float)) and math.isfinite(b) and 0 <= b < 1):
        raise InvalidInputError(
            f"the growth per unit of distance b must be in [0, 1), got {b!r}")


def norms(v: ArrayLike, kind: str) -> FloatArray:
    """Row-wise max norm (``kind="box"``) or Euclidean norm (``"ball"``) of ``(m, d)`` vectors.

    Without overflow (each row is scaled by its largest coordinate), and with one fixed order
    of operations: a row has the same bits alone and in any batch.

    Examples
    --------
    >>> norms([[3.0, -4.0], [1e300, 1e300]], "ball").tolist()
    [5.0, 1.4142135623730952e+300]
    >>> norms([[3.0, -4.0]], "box").tolist()
    [4.0]
    """
    w = np.atleast_2d(np.asarray(v, dtype=np.float64))
    return shape(kind).norms(w)


def _norm(v: FloatArray, kind: str) -> float:
    return float(norms(v.reshape(1, -1), kind)[0])


def distance_region(kind: str, own: ArrayLike, observed: ArrayLike, a: float, b: float) -> Region:
    """A convex region certain to contain every ``y`` with ``|y - o| <= a + b |y - x|``.

    Parameters
    ----------
    kind : {"box", "ball"}
        The max norm (the region is an axis-aligned :class:`~cpih_net.geometry.Box`) or the
        Euclidean norm (a :class:`~cpih_net.geometry.Ball`).
    own : array_like, shape (d,)
        The observer's exact state ``x``.
    observed : array_like, shape (d,)
        The observed value ``o``.
    a, b : float
        The model's constant part (``>= 0``) and growth per unit of distance (``[0, 1)``).

    Returns
    -------
    Region
        *ball*: centre ``c0 = (o - b^2 x) / (1 - b^2)``, radius
        ``b |o - x| / (1 - b^2) + a / (1 - b)`` (exactly ``R`` when ``a = 0``, an Apollonius
        ball). *box*: the bounding box of ``R`` for ``a = 0``, widened by ``a / (1 - b)`` on
        every side. Both carry a few ulps of outward rounding margin. A region that would reach
        beyond :data:`LIMIT` is replaced by the point ``o`` (only a Byzantine value can get
        there); ``o = x`` with ``a = 0`` gives the point ``x``.

    Examples
    --------
    >>> r = distance_region("box", [0.0, 0.0], [2.0, 1.0], 0.1, 0.2)
    >>> far = 2.0 + (0.1 + 0.2 * 2.0) / (1 - 0.2)  # the farthest point away from x, in R
    >>> bool(r.contains([far, 1.0])), bool(r.contains([far + 1e-9, 1.0]))
    (True, False)
    >>> distance_region("box", [5.0], [5.0], 0.0, 0.5)
    Point([5.0])
    """
    x = as_finite_vector(own, "own state")
    o = as_finite_vector(observed, "observed value")
    if x.shape != o.shape:
        raise InvalidInputError(f"own state {x.shape} and observed value {o.shape} differ in shape")
    validate_growth(a, b)
    found = shape(kind)
    with np.errstate(over="ignore", invalid="ignore"):  # overflow means a far value: o
        return found.distance_region(x, o, float(a), float(b))


def distance_set_contains(kind: str, own: ArrayLike, observed: ArrayLike, a: float, b: float,
                          y: ArrayLike) -> bool:
    """Whether ``|y - o| <= a + b |y - x|`` (the definition of ``R``, in floating point).

    Examples
    --------
    >>> distance_set_contains("ball", [0.0, 0.0], [1.0, 0.0], 0.0, 0.5, [2.0, 0.0])
    True
    """
    x = np.asarray(own, dtype=np.float64)
    o = np.asarray(observed, dtype=np.float64)
    p = np.asarray(y, dtype=np.float64)
    return _norm(p - o, kind) <= a + b * _norm(p - x, kind)
