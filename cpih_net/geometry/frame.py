"""The adversary-independent frame every safe-region computation runs in.

An agent's neighbourhood holds up to ``t - 1`` Byzantine regions, which may lie anywhere
(``1e300`` away, on top of an honest region, ...). Nothing the safety guarantee rests on may
depend on where they are: no tolerance, no scale, no cost. This module derives, per agent and
from quantities the Byzantine regions cannot move beyond the honest ones,

* a **scale** ``s`` (a power of two): per axis, the narrowest window of ``q = N - t + 1``
  consecutive region centres (in sorted order; windows that contain the trusted own state when
  there is one), and the ``t``-th largest region width. At most ``t - 1`` regions are Byzantine,
  so the honest regions (at least ``q`` of them) span a window at least as wide and some honest
  region is at least as wide: ``s`` never exceeds the honest spread (centres and sizes), however
  large the Byzantine values are;
* an **origin** ``o``: the trusted own state, else the middle of the narrowest window (a point
  of the honest range);
* the regions to **keep**: those within ``FAR * s`` of ``o`` in every coordinate (the own
  region always). The others are left out of the count while the level ``t`` stays that of the
  full neighbourhood, which can only lower depths: the safe region computed is a subset of the
  true one (``docs/geometry.md``, "Numerical model"). The price is liveness only: an honest
  neighbour more than ``FAR`` times the honest spread away is ignored.

The computation then runs on ``(region - o) / s``, where every kept coordinate is at most
``FAR`` and every tolerance is the constant ``RELATIVE_TOLERANCE``; the result is mapped back
with ``o + s * y`` (``s`` a power of two: the scaling is exact).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["FAR", "robust_frames"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Regions farther than this many scales from the origin (in some coordinate) are left out.
FAR = float(2**20)

#: Floor of the scale, relative to the origin's magnitude (when every honest value coincides).
_FLOOR = 2.0**-40
_TINY = 2.0**-1000


def robust_frames(lower: FloatArray, upper: FloatArray, t: int, own: int | None = None
                  ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Origins ``(B, d)``, scales ``(B,)`` (powers of two) and kept regions ``(B, N)``.

    ``lower[b, i]`` and ``upper[b, i]`` (``(B, N, d)``) are region ``i``'s lowest and highest
    coordinates; ``t`` is the level; ``own`` the index of the trusted own region, if any.
    Every row is computed on its own (the same bits alone and in a batch).

    Examples
    --------
    One outlier 1e12 away changes neither the scale nor the origin, and is left out:

    >>> lo = np.array([[[0.0], [1.0], [3.0], [1e12]]])
    >>> origin, scale, keep = robust_frames(lo, lo, 2, own=0)
    >>> origin.tolist(), scale.tolist(), keep.tolist()
    ([[0.0]], [4.0], [[True, True, True, False]])
    """
    n = lower.shape[1]
    q = n - t + 1
    # in quarter units no sum or difference of finite floats overflows
    low, high = 0.25 * lower, 0.25 * upper
    half = low + high  # half the centres
    ordered = np.sort(half, axis=1)
    first, last = ordered[:, :n - q + 1, :], ordered[:, q - 1:, :]
    spans = last - first  # half the window widths, (B, windows, d)
    if own is not None:
        mine = half[:, own, None, :]
        spans = np.where((first <= mine) & (last >= mine), spans, np.inf)
        origin = 0.5 * lower[:, own, :] + 0.5 * upper[:, own, :]
        width = spans.min(axis=1)
    else:
        best = spans.argmin(axis=1)[:, None, :]
        origin = (np.take_along_axis(first, best, axis=1)
                  + np.take_along_axis(last, best, axis=1))[:, 0, :]
        width = np.take_along_axis(spans, best, axis=1)[:, 0, :]
    size = np.partition(np.max(high - low, axis=2), n - t, axis=1)[:, n - t]  # quarter sizes
    scale = np.maximum(width.max(axis=1), 2.0 * size)
    scale = 2.0 * np.minimum(scale, 2.0**1000)
    scale = np.maximum(scale, np.maximum(_FLOOR * np.max(np.abs(origin), axis=1), _TINY))
    scale = np.ldexp(1.0, np.frexp(scale)[1])
    quarter = 0.25 * origin[:, None, :]
    reach = np.maximum(np.abs(low - quarter), np.abs(high - quarter))
    keep = np.all(reach <= (0.25 * FAR) * scale[:, None, None], axis=2)
    if own is not None:
        keep[:, own] = True
    return origin, scale, keep
