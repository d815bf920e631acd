"""Rows repeated bit for bit: the halfspaces of several subsets, the corners of boxes that round
to one point. Such copies pose the same sub-problem, so the geometry decides each once.

Examples
--------
>>> first, copy = distinct_rows(np.array([[1.0, 2.0], [0.0, 1.0], [1.0, 2.0], [-0.0, 1.0]]))
>>> first.tolist(), copy.tolist()  # -0.0 and 0.0 differ: compared by their bytes
([0, 1, 3], [0, 1, 0, 2])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["distinct_rows"]


def distinct_rows(rows: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The first copy of every distinct row (by its bytes), in the rows' order, and for every
    row the position of its copy among them."""
    flat = np.ascontiguousarray(rows)
    keys = flat.view(np.dtype((np.void, flat.dtype.itemsize * flat.shape[1]))).ravel()
    _, index, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(index, kind="stable")  # the distinct rows in the order they come
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return index[order], rank[inverse.reshape(-1)]
