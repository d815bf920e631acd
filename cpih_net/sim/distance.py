"""The distance-dependent observation model: error bound ``a + b |x_j - x_i|``.

With ``imprecision.per_distance = b > 0``, a normal sender ``j`` is seen by receiver ``i``
through the scenario's observation model (:func:`~cpih_net.sim.observe.observe`, the same
per-(round, sender, receiver) stream) with the size ``a_j + b |x_j - x_i|`` of the two TRUE
states at the start of the round (the max norm for boxes, the Euclidean norm for balls). The
receiver, which knows only its own state and the value, builds
:func:`~cpih_net.geometry.distance.distance_region` around it
(:func:`~cpih_net.sim.step.build_regions`). ``docs/imprecision.md`` has the model.

Examples
--------
>>> pair_sizes("box", [0.5, 0.0], 0.1, [[3.0, 4.0], [0.0, 0.0]], [[0.0, 0.0], [1.0, 0.0]])
array([0.9, 0.1])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import InvalidInputError
from cpih_net.geometry.distance import norms

__all__ = ["pair_sizes"]

FloatArray = NDArray[np.float64]


def pair_sizes(kind: str, a: ArrayLike, b: float, senders: ArrayLike,
               receivers: ArrayLike) -> FloatArray:
    """The true error bound of each (sender, receiver) pair: ``a + b |x_s - x_r|``.

    Parameters
    ----------
    kind : {"box", "ball"}
    a : array_like, shape (m,)
        Each pair's sender's constant size.
    b : float
        The growth per unit of distance.
    senders, receivers : array_like, shape (m, d)
        The two true states of each pair.

    Returns
    -------
    ndarray, shape (m,)
        Row ``k`` has the same bits whatever the other rows (:func:`norms`).
    """
    xs = np.atleast_2d(np.asarray(senders, dtype=np.float64))
    xr = np.atleast_2d(np.asarray(receivers, dtype=np.float64))
    size = np.asarray(a, dtype=np.float64).reshape(-1)
    if xs.shape != xr.shape or size.shape != xs.shape[:1]:
        raise InvalidInputError(f"sizes {size.shape}, senders {xs.shape} and receivers "
                                f"{xr.shape} do not describe the same pairs")
    return np.asarray(size + b * norms(xs - xr, kind))
