"""Observation models: what a receiver sees of a sender's true state.

A normal sender ``j`` with true state ``s`` and imprecision ``size`` is seen by receiver ``i`` in
round ``r`` at ``observe(model, seed, r, j, i, s, kind=..., size=...)``, a point within ``size``
of ``s`` (in the max norm for a box, the Euclidean norm for a ball). The receiver then takes
``region_around(kind, value, size)``, which is certain to contain ``s``. An agent sees its own
state exactly: that region is a :class:`~cpih_net.geometry.Point`.

The three models are

``uniform``
    uniform inside the region around ``s`` (the paper's simulations);
``worst_case``
    on the boundary of that region, on the side away from ``anchor`` (the simulator passes the
    centre of the normal agents' initial states): observations pull every observer outward;
``gaussian``
    a Gaussian centred at ``s`` with standard deviation ``sigma * size``, truncated to the
    region (exactly, by inverting the distribution function, so it costs one draw).

Every draw comes from ``stream(seed, StreamKind.OBSERVE, round, sender, receiver)``.

Examples
--------
>>> v = observe("uniform", 1, 3, 0, 1, [5.0, 5.0], kind="box", size=1.0)
>>> bool(np.all(np.abs(v - 5.0) <= 1.0))
True
>>> observe("worst_case", 1, 3, 0, 1, [5.0, 5.0], kind="box", size=1.0, anchor=[0.0, 6.0])
array([6., 4.])
>>> region_around("box", [1.0, 2.0], 0.5)
Box([1.0, 2.0], [0.5, 0.5])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import InvalidInputError
from cpih_net.geometry import Region
from cpih_net.geometry.shapes import region_of_size, shape
from cpih_net.sim.random import StreamKind, random_batch, random_rounds, stream

__all__ = [
    "observe",
    "observe_many",
    "region_around",
    "sample_in_region",
    "uniform_box_offsets",
]

FloatArray = NDArray[np.float64]


def region_around(kind: str, value: ArrayLike, size: float) -> Region:
    """The region a receiver builds around an observed ``value``: a box or ball of ``size``
    (the registered shape ``kind``, :data:`cpih_net.geometry.shapes.SHAPES`).

    A size of 0 gives a :class:`~cpih_net.geometry.Point`.
    """
    return region_of_size(kind, value, size)


def sample_in_region(
    model: str,
    rng: np.random.Generator,
    center: FloatArray,
    *,
    kind: str,
    size: float,
    anchor: ArrayLike | None = None,
    sigma: float = 0.5,
) -> FloatArray:
    """Draw one point within ``size`` of ``center`` following ``model`` (see the module notes);
    the shape ``kind`` draws it."""
    if model == "uniform":
        return shape(kind).sample_uniform(rng, center, size)
    if model == "worst_case":
        if anchor is None:
            raise InvalidInputError("the worst_case observation model needs an anchor point")
        away = center - np.asarray(anchor, dtype=np.float64)
        return shape(kind).sample_boundary(center, size, away)
    if model == "gaussian":
        return shape(kind).sample_gaussian(rng, center, size, sigma * size)
    raise InvalidInputError(
        f"unknown observation model {model!r} (expected 'uniform', 'worst_case' or 'gaussian')"
    )


def observe(
    model: str,
    seed: int,
    round: int,
    sender: int,
    receiver: int,
    true_state: ArrayLike,
    *,
    kind: str,
    size: float,
    anchor: ArrayLike | None = None,
    sigma: float = 0.5,
) -> FloatArray:
    """The value ``receiver`` sees of a normal ``sender``'s ``true_state`` in ``round``.

    Parameters
    ----------
    model : {"uniform", "worst_case", "gaussian"}
    seed, round, sender, receiver : int
        Name the random stream (see :func:`cpih_net.sim.random.stream`).
    true_state : array_like, shape (d,)
    kind : {"box", "ball"}
        Shape of the imprecision region.
    size : float
        Half-width (box) or radius (ball) of the sender's imprecision; 0 means exact.
    anchor : array_like, optional
        The point the ``worst_case`` model pulls away from.
    sigma : float
        Standard deviation of the ``gaussian`` model as a fraction of ``size``.

    Returns
    -------
    numpy.ndarray, shape (d,)
        ``true_state`` itself when ``size`` is 0 or the receiver is the sender.
    """
    x = np.array(true_state, dtype=np.float64).reshape(1, -1)
    return observe_many(model, seed, round, [sender], [receiver], x, kind=kind, sizes=[size],
                        anchor=anchor, sigma=sigma)[0]


def observe_many(
    model: str,
    seed: int,
    round: int,
    senders: ArrayLike,
    receivers: ArrayLike,
    true_states: ArrayLike,
    *,
    kind: str,
    sizes: ArrayLike,
    anchor: ArrayLike | None = None,
    sigma: float = 0.5,
) -> FloatArray:
    """What each receiver sees of its sender, for many (sender, receiver) pairs of one round.

    Row ``k`` is what ``receivers[k]`` sees of ``senders[k]``'s ``true_states[k]``, drawn from
    ``stream(seed, OBSERVE, round, senders[k], receivers[k])`` (:func:`observe` is this on one
    pair). The paper's model (``uniform`` in a ``box``, a shape that draws its uniform points
    from ``d`` unit uniforms) is drawn for all pairs in one vectorised pass
    (:func:`~cpih_net.sim.random.random_batch`, bit for bit the per-pair streams); the others
    go pair by pair through :func:`sample_in_region`.

    Parameters
    ----------
    senders, receivers : array_like of int, shape (m,)
    true_states : array_like, shape (m, d)
        The sender's true state for each pair.
    sizes : array_like, shape (m,)
        The sender's imprecision size for each pair.
    """
    s = np.asarray(senders, dtype=np.int64).reshape(-1)
    r = np.asarray(receivers, dtype=np.int64).reshape(-1)
    x = np.array(true_states, dtype=np.float64)
    if x.ndim != 2:  # the dimension comes from the states' shape, never inferred from their
        # count (no pairs at all, e.g. every sender exact, is an empty (0, d) batch)
        if x.ndim != 1 or s.size != 1:
            raise InvalidInputError(f"true_states must have shape ({s.size}, d), got {x.shape}")
        x = x.reshape(1, -1)
    size = np.asarray(sizes, dtype=np.float64).reshape(-1)
    if not s.shape == r.shape == size.shape == x.shape[:1]:
        raise InvalidInputError(f"senders {s.shape}, receivers {r.shape}, sizes {size.shape} and "
                                f"true_states {x.shape} do not describe the same pairs")
    if model == "uniform" and shape(kind).draws_uniforms:
        u = random_batch(seed, StreamKind.OBSERVE, round, s, r, x.shape[1])
        out = x + shape(kind).uniform_offsets(u, size)
        exact = (size == 0) | (s == r)
        out[exact] = x[exact]
        return np.asarray(out)
    out = x.copy()
    for k in np.flatnonzero((size != 0) & (s != r)).tolist():
        rng = stream(seed, StreamKind.OBSERVE, round, int(s[k]), int(r[k]))
        out[k] = sample_in_region(model, rng, x[k], kind=kind, size=float(size[k]),
                                  anchor=anchor, sigma=sigma)
    return out


def uniform_box_offsets(
    seed: int,
    rounds: ArrayLike,
    senders: ArrayLike,
    receivers: ArrayLike,
    sizes: ArrayLike,
    dim: int,
) -> FloatArray:
    """The paper's observation noise for many rounds at once: ``uniform`` in a ``box``.

    That model's offset does not depend on the state (``x + size * (2u - 1)``), so it can be
    drawn ahead for a block of rounds in one vectorised pass
    (:func:`~cpih_net.sim.random.random_rounds`).

    Parameters
    ----------
    seed : int
    rounds : array_like of int, shape (R,)
    senders, receivers : array_like of int, shape (m,)
    sizes : array_like, shape (m,)
        The sender's imprecision size for each pair.
    dim : int

    Returns
    -------
    ndarray, shape (R, m, dim)
        For a pair with a positive size and ``sender != receiver``, ``x + out[t, k]`` equals
        ``observe("uniform", seed, rounds[t], senders[k], receivers[k], x, kind="box",
        size=sizes[k])`` bit for bit, for every state ``x`` (the other pairs observe ``x``
        itself; their offsets are zero).

    Examples
    --------
    >>> off = uniform_box_offsets(1, [3], [0], [1], [1.0], 2)
    >>> x = np.array([5.0, 5.0])
    >>> bool(np.array_equal(x + off[0, 0], observe("uniform", 1, 3, 0, 1, x, kind="box",
    ...                                             size=1.0)))
    True
    """
    s = np.asarray(senders, dtype=np.int64).reshape(-1)
    r = np.asarray(receivers, dtype=np.int64).reshape(-1)
    size = np.asarray(sizes, dtype=np.float64).reshape(-1)
    if size.shape != s.shape:
        raise InvalidInputError(f"sizes {size.shape} and senders {s.shape} differ in shape")
    u = random_rounds(seed, StreamKind.OBSERVE, rounds, s, r, dim)
    out = size[None, :, None] * (2.0 * u - 1.0)
    out[:, (size == 0) | (s == r)] = 0.0
    return np.asarray(out)
