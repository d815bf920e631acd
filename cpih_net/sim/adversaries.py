"""Byzantine strategies behind one small interface.

A strategy is any object with a method ``value(ctx) -> ndarray`` that returns the value the
Byzantine agent ``ctx.sender`` sends to ``ctx.receiver`` in ``ctx.round`` (it may differ per
receiver: equivocation). Strategies are plain classes, constructed with keyword parameters from
the scenario's ``[adversary.params]``, and should be pure functions of the context: all their
randomness comes from :meth:`AdversaryContext.rng`, so the distributed agents, which call the
same classes, send the same values as the simulator. One instance serves every Byzantine agent
of a run.

=================  ================================================================================
name               value sent to receiver ``i``
=================  ================================================================================
``static``         one fixed outlier point (default: beyond the normal agents' initial hull)
``drift``          starts at its own state and drifts away from the normal agents, ``speed``
                   per round
``hull_escape``    just outside the current normal hull, on receiver ``i``'s side, to drag what
                   ``i`` computes (its observed centerpoint) out of the hull
``equivocate``     a different value for every receiver: ``i``'s own state pushed away from
                   the normal centroid, so receivers are pulled apart
``collude``        every Byzantine agent converges on one shared fake point
``mimic``          behaves like a converging normal agent until ``defect_round``, then switches to
                   another strategy
``omniscient``     sees every true state and what ``i`` observes, simulates ``i``'s rule on
                   candidate values and sends the worst (expensive: one rule call per candidate)
``evaluating``     the omniscient attacker with a hostile candidate pool (near the hull, on its
                   boundary, exact and 1-ulp ties with honest values, collinear, far at several
                   magnitudes up to ``1e300``), a fixed budget of rule calls per receiver, and
                   a separate value per Byzantine neighbour and receiver
``random``         uniform in the normal agents' initial bounding box, inflated by ``scale``
=================  ================================================================================

Any other name is a dotted path ``package.module:Class`` (or ``package.module.Class``) to a
user-supplied strategy class: any class with ``value(ctx)``.

Every built-in strategy is one frozen dataclass whose fields are its parameters, a subclass
of :class:`Adversary` registered in :data:`STRATEGIES` under its name; the scenario loader
checks ``[adversary.params]`` against the fields, and ``cpih simulate --help`` lists them.
Adding a strategy is adding its class (and its row in the table above) and its tests.

A strategy may also have a method ``values(batch) -> ndarray`` answering many (sender,
receiver) pairs of one round at once (an :class:`AdversaryBatch`), which must equal ``value``
on each pair's :meth:`AdversaryBatch.context` exactly; the simulator asks through
:func:`batch_values`, which falls back to one ``value`` call per pair. Every built-in but
``omniscient`` and ``evaluating`` implements ``values`` only, its ``value`` being ``values``
on a batch of one.

Examples
--------
>>> import numpy as np
>>> ctx = AdversaryContext(
...     round=1, sender=2, receiver=0, seed=0,
...     states=np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.0]]),
...     initial_states=np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.0]]),
...     byzantine=frozenset({2}), neighbours=(0, 1, 2), sizes=np.zeros(3))
>>> make_strategy("static", point=[5.0, 5.0]).value(ctx)
array([5., 5.])
"""

from __future__ import annotations

import contextlib
import importlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import CpihError, InvalidInputError, PluginError
from cpih_net.geometry.rows import distinct_rows
from cpih_net.sim.checks import frame_scale
from cpih_net.sim.random import StreamKind, random_batch, stream
from cpih_net.sim.registry import Registry
from cpih_net.sim.rules import UpdateRule
from cpih_net.sim.step import agent_steps

__all__ = [
    "STRATEGIES",
    "Adversary",
    "AdversaryBatch",
    "AdversaryContext",
    "Collude",
    "DriftAway",
    "Equivocate",
    "Evaluating",
    "HullEscape",
    "InitialSummary",
    "MimicThenDefect",
    "Omniscient",
    "RandomValue",
    "StaticOutlier",
    "Strategy",
    "asked",
    "batch_values",
    "check_strategy",
    "checked_values",
    "describe_exception",
    "make_strategy",
    "strategy_value",
    "strategy_values",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class InitialSummary:
    """What every strategy derives from the initial states: computed once per run.

    Attributes
    ----------
    normal : ndarray of int
        Ids of the normal agents.
    anchor : ndarray, shape (d,)
        Centroid of the normal agents' initial states.
    spread : float
        Largest distance of a normal initial state from :attr:`anchor` (at least 1e-9).
    """

    normal: NDArray[np.intp]
    anchor: FloatArray
    spread: float

    @classmethod
    def of(cls, initial_states: FloatArray, byzantine: frozenset[int]) -> InitialSummary:
        """Summarise ``initial_states`` given the Byzantine ids."""
        normal = np.array(
            [i for i in range(len(initial_states)) if i not in byzantine], dtype=np.intp
        )
        # far-out states are summarised in a frame scaled by a power of two (exact): the
        # squares of the norms overflowed beyond ~1e154, and a sum of states near the float
        # limit overflowed, so every derived strategy value was infinite
        states = initial_states[normal]
        scale = frame_scale(states)
        scaled = states / scale if scale != 1.0 else states
        anchor = np.asarray(scaled.mean(axis=0))
        gaps = np.linalg.norm(scaled - anchor, axis=1)
        spread = min(float(gaps.max()) * scale, _LIMIT)
        return cls(normal=normal, anchor=anchor * scale, spread=max(spread, 1e-9))


class _RunFacts:
    """What a context or a batch derives from the run's states (shared by both)."""

    states: FloatArray
    initial_states: FloatArray
    byzantine: frozenset[int]
    initial: InitialSummary | None

    @cached_property
    def summary(self) -> InitialSummary:
        """:attr:`initial`, or the same computed from :attr:`initial_states` when not given
        (once per object)."""
        if self.initial is not None:
            return self.initial
        return InitialSummary.of(self.initial_states, self.byzantine)

    @property
    def normal(self) -> NDArray[np.intp]:
        """Ids of the normal agents."""
        return self.summary.normal

    @property
    def anchor(self) -> FloatArray:
        """Centroid of the normal agents' initial states."""
        return self.summary.anchor

    @property
    def spread(self) -> float:
        """Largest distance of a normal initial state from :attr:`anchor` (at least 1e-9)."""
        return self.summary.spread

    @property
    def dim(self) -> int:
        """The dimension of the states."""
        return int(self.states.shape[1])


@dataclass(frozen=True, eq=False)
class AdversaryContext(_RunFacts):
    """Everything a strategy may look at when choosing one value for one receiver.

    Attributes
    ----------
    round, sender, receiver, seed : int
        Who sends to whom, when, in which run.
    states : ndarray, shape (n, d)
        Every agent's true state at the start of the round (omniscient knowledge; Byzantine
        agents keep their initial states).
    initial_states : ndarray, shape (n, d)
        Every agent's state at round 0 (known from the scenario and seed).
    byzantine : frozenset of int
        The Byzantine agents.
    neighbours : tuple of int
        The receiver's neighbourhood (itself included), in the order of :attr:`observed`.
    sizes : ndarray, shape (n,)
        Each agent's imprecision size: the receiver will build a region of size
        ``sizes[sender]`` around the value.
    kind : str
        Region shape, ``"box"`` or ``"ball"``.
    observed : ndarray, shape (len(neighbours), d), optional
        What the receiver observes of its neighbours this round (its own state exact, NaN
        rows for Byzantine neighbours); only the simulator and an omniscient orchestrator know it.
    rule : UpdateRule, optional
        The receiver's update rule; ``alpha`` its step size this round.
    initial : InitialSummary, optional
        :meth:`InitialSummary.of` the initial states (computed on demand when not given).
    per_distance : float
        The growth ``b`` of the distance-dependent imprecision model (0: constant sizes).
    """

    round: int
    sender: int
    receiver: int
    seed: int
    states: FloatArray
    initial_states: FloatArray
    byzantine: frozenset[int]
    neighbours: tuple[int, ...]
    sizes: FloatArray
    kind: str = "box"
    observed: FloatArray | None = None
    rule: UpdateRule | None = None
    alpha: float = 0.5
    initial: InitialSummary | None = None
    per_distance: float = 0.0

    def rng(self) -> np.random.Generator:
        """This (round, sender, receiver)'s random stream."""
        return stream(self.seed, StreamKind.ADVERSARY, self.round, self.sender, self.receiver)

    @property
    def own_size(self) -> float:
        """The imprecision size receivers assume for this sender."""
        return float(self.sizes[self.sender])


@runtime_checkable
class Strategy(Protocol):
    """The interface every Byzantine strategy implements."""

    def value(self, ctx: AdversaryContext) -> FloatArray:
        """The value ``ctx.sender`` sends to ``ctx.receiver`` in ``ctx.round``."""
        ...


@dataclass(frozen=True, eq=False)
class AdversaryBatch(_RunFacts):
    """Many (sender, receiver) pairs of one round: the input of a strategy's ``values``.

    Pair ``k`` is Byzantine ``senders[k]`` sending to normal ``receivers[k]``;
    :meth:`context` gives the :class:`AdversaryContext` that ``value`` would see for it, so
    ``values(batch)[k]`` must equal ``value(batch.context(k))`` exactly.

    Attributes
    ----------
    round, seed, states, initial_states, byzantine, sizes, kind, rule, alpha, initial, per_distance
        As for :class:`AdversaryContext` (shared by every pair).
    senders, receivers : ndarray of int, shape (K,)
        The pairs, in the order the values are wanted.
    neighbours : sequence of tuple of int, length K
        ``neighbours[k]`` is the neighbourhood of ``receivers[k]`` (itself included).
    observed : callable, optional
        ``observed(receiver)`` is what that receiver observes this round, in the order of its
        neighbourhood (its own state exact, NaN rows for Byzantine neighbours); every pair of
        one receiver sees one copy of it. ``None`` when unknown (the distributed agents).
    """

    round: int
    seed: int
    states: FloatArray
    initial_states: FloatArray
    byzantine: frozenset[int]
    senders: NDArray[np.intp]
    receivers: NDArray[np.intp]
    neighbours: Sequence[tuple[int, ...]]
    sizes: FloatArray
    kind: str = "box"
    observed: Callable[[int], FloatArray] | None = None
    rule: UpdateRule | None = None
    alpha: float = 0.5
    initial: InitialSummary | None = None
    per_distance: float = 0.0

    @classmethod
    def of_contexts(cls, contexts: Sequence[AdversaryContext]) -> AdversaryBatch:
        """The batch of contexts that share everything but sender, receiver and neighbours.

        Their ``observed`` arrays are passed on per receiver (the last context of each
        receiver wins).
        """
        if not contexts:
            raise InvalidInputError("a batch needs at least one context")
        first = contexts[0]
        seen = {c.receiver: c.observed for c in contexts}
        observed = None if any(v is None for v in seen.values()) else seen
        return cls(
            round=first.round, seed=first.seed, states=first.states,
            initial_states=first.initial_states, byzantine=first.byzantine,
            senders=np.array([c.sender for c in contexts], dtype=np.intp),
            receivers=np.array([c.receiver for c in contexts], dtype=np.intp),
            neighbours=[c.neighbours for c in contexts], sizes=first.sizes, kind=first.kind,
            observed=None if observed is None else observed.__getitem__,  # type: ignore[arg-type]
            rule=first.rule, alpha=first.alpha, initial=first.initial,
            per_distance=first.per_distance)

    def __len__(self) -> int:
        return int(self.senders.size)

    def _observed_for(self, receiver: int) -> FloatArray | None:
        if self.observed is None:
            return None
        copies: dict[int, FloatArray] | None = self.__dict__.get("_copies")
        if copies is None:
            copies = {}
            object.__setattr__(self, "_copies", copies)
        if receiver not in copies:
            copies[receiver] = np.array(self.observed(receiver), dtype=np.float64)
        return copies[receiver]

    def context(self, k: int) -> AdversaryContext:
        """The context of pair ``k``, as :meth:`Strategy.value` sees it."""
        receiver = int(self.receivers[k])
        return AdversaryContext(
            round=self.round, sender=int(self.senders[k]), receiver=receiver, seed=self.seed,
            states=self.states, initial_states=self.initial_states, byzantine=self.byzantine,
            neighbours=self.neighbours[k], sizes=self.sizes, kind=self.kind,
            observed=self._observed_for(receiver), rule=self.rule, alpha=self.alpha,
            initial=self.summary, per_distance=self.per_distance)

    def contexts(self) -> list[AdversaryContext]:
        """Every pair's context, in order."""
        return [self.context(k) for k in range(len(self))]

    def by_receiver(self) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """The distinct receivers, each one's first pair, and each pair's receiver position."""
        uniq, first, inverse = np.unique(self.receivers, return_index=True,
                                         return_inverse=True)
        return uniq, first, inverse.reshape(-1)


#: strategy name -> :class:`~cpih_net.sim.registry.Entry` (call it with the parameters)
STRATEGIES: Registry[Adversary] = Registry("strategy")


class Adversary:
    """Base of the built-in strategies: a frozen dataclass whose fields are its parameters.

    A subclass given a ``name`` is registered in :data:`STRATEGIES`. It implements one of
    :meth:`values` (many pairs of one round at once; :meth:`value` is then that on a batch of
    one) or :meth:`value` (one pair; :meth:`values` then asks it pair by pair)::

        @dataclass(frozen=True, eq=False)
        class Far(Adversary, name="far"):
            \\"\\"\\"One line the help shows.\\"\\"\\"
            distance: float = 1e3
            def values(self, batch): ...

    A plug-in needs none of this: any class with ``value(ctx)`` is a strategy.
    """

    def __init_subclass__(cls, *, name: str | None = None, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.value is Adversary.value and cls.values is Adversary.values:
            raise TypeError(f"{cls.__qualname__} must define value(ctx) or values(batch)")
        if name is not None:
            STRATEGIES.add(name, cls)

    def value(self, ctx: AdversaryContext) -> FloatArray:
        """The value ``ctx.sender`` sends to ``ctx.receiver`` in ``ctx.round``: :meth:`values`
        on the batch of this one pair."""
        return np.asarray(self.values(AdversaryBatch.of_contexts([ctx]))[0])

    def values(self, batch: AdversaryBatch) -> list[object] | FloatArray:
        """``value(batch.context(k))`` for every pair ``k``, shape ``(len(batch), d)``."""
        return [self.value(ctx) for ctx in batch.contexts()]


def _defining_class(cls: type[Any], name: str) -> type[Any] | None:
    for klass in cls.__mro__:
        if name in vars(klass):
            return klass
    return None


@lru_cache(maxsize=256)
def _batches(cls: type[Any]) -> bool:
    """Whether ``cls`` has a ``values`` method of its own, defined at or below its ``value``'s
    class (not :class:`Adversary`'s pair-by-pair default)."""
    many = _defining_class(cls, "values")
    one = _defining_class(cls, "value")
    return many is not None and many is not Adversary and callable(vars(many)["values"]) and (
        one is None or issubclass(many, one))


def batch_values(strategy: Strategy, batch: AdversaryBatch) -> list[object] | FloatArray:
    """What every pair of ``batch`` is sent: ``strategy.values(batch)`` when the strategy has
    one, else ``strategy.value`` called on each pair's context, in order.

    A ``values`` method inherited from a class above the one that defines ``value`` is
    ignored (a subclass that changes ``value`` only keeps working). The raw values are
    returned unchecked, for the caller's policy.
    """
    own = getattr(strategy, "__dict__", {})
    if _batches(type(strategy)) and "value" not in own and "values" not in own:
        out: list[object] | FloatArray = strategy.values(batch)  # type: ignore[attr-defined]
        return out
    return [strategy.value(ctx) for ctx in batch.contexts()]


def _unit(v: FloatArray, fallback: FloatArray | None = None) -> FloatArray:
    with np.errstate(over="ignore"):  # an overflowing square is handled right below
        norm = float(np.linalg.norm(v))
    if norm == math.inf and np.all(np.isfinite(v)):  # its squares overflowed (beyond ~1e154)
        v = v / float(np.max(np.abs(v)))
        norm = float(np.linalg.norm(v))
    if norm > 1e-12:
        return np.asarray(v / norm)
    if fallback is not None:
        return fallback
    e = np.zeros(v.size)
    e[0] = 1.0
    return e


def _vector(value: ArrayLike | None, name: str) -> FloatArray | None:
    if value is None:
        return None
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(v)):
        raise InvalidInputError(f"{name} must be finite, got {value!r}")
    return v


def _direction(dim: int, direction: FloatArray | None) -> FloatArray:
    if direction is None:
        return _unit(np.ones(dim))
    if direction.size != dim:
        raise InvalidInputError(
            f"direction has {direction.size} coordinates, states have {dim}"
        )
    return _unit(direction)


#: the largest coordinate the hostile strategies place (finite whatever is added to it)
_HUGE = 1e300

#: the largest coordinate a strategy derived from far-out normal states places: half the
#: largest float, so a sum of two stays finite
_LIMIT = float(np.finfo(np.float64).max) / 2


def _finite(point: FloatArray) -> FloatArray:
    """``point`` with its coordinates clipped to ``+-_LIMIT`` (a point derived from states
    near the float limit must stay a value, not ``inf``)."""
    return np.asarray(np.clip(point, -_LIMIT, _LIMIT))


def _rows(row: FloatArray, count: int) -> FloatArray:
    """``count`` copies of ``row``, shape ``(count, d)``."""
    out = np.empty((count, row.size))
    out[...] = row
    return out


def _per_receiver(batch: AdversaryBatch,
                  one: Callable[[int, int], FloatArray]) -> FloatArray:
    """``one(receiver, first_pair)`` for each distinct receiver, spread over its pairs."""
    uniq, first, inverse = batch.by_receiver()
    table = np.array([one(int(i), int(k)) for i, k in zip(uniq, first, strict=True)],
                     dtype=np.float64).reshape(uniq.size, batch.dim)
    return np.asarray(table[inverse])


def _set(obj: object, name: str, value: object) -> None:
    """Set a field of a frozen strategy (its parameters normalised, its per-run caches)."""
    object.__setattr__(obj, name, value)


@dataclass(frozen=True, eq=False)
class StaticOutlier(Adversary, name="static"):
    """Always send one fixed point.

    Parameters
    ----------
    point : array_like, optional
        The point; by default ``anchor + (1 + distance) * spread * u`` with ``u`` the unit
        :attr:`direction`, that is ``distance`` hull radii beyond the normal initial hull.
    distance : float
        See ``point``.
    direction : array_like, optional
        Default ``(1, ..., 1)``.
    magnitude : float, optional
        Instead of ``distance``: the point ``anchor + magnitude * u``, an absolute distance
        from the normal centroid (negative: the opposite direction), so one sweep key places
        the outlier at ``1e3 .. 1e300`` in any dimension. Coordinates are clipped to
        ``+-1e300`` (finite).
    """

    point: Sequence[float] | None = None
    distance: float = 2.0
    direction: Sequence[float] | None = None
    magnitude: float | None = None
    _point: FloatArray | None = field(init=False, repr=False, default=None)
    _direction: FloatArray | None = field(init=False, repr=False, default=None)
    _derived: tuple[InitialSummary, FloatArray] | None = field(init=False, repr=False,
                                                                default=None)

    def __post_init__(self) -> None:
        _set(self, "_point", _vector(self.point, "point"))
        _set(self, "distance", float(self.distance))
        _set(self, "_direction", _vector(self.direction, "direction"))
        if self.magnitude is not None:
            _set(self, "magnitude", float(self.magnitude))
            if not math.isfinite(self.magnitude):
                raise InvalidInputError(f"magnitude must be finite, got {self.magnitude!r}")

    def _target(self, dim: int, summary: InitialSummary) -> FloatArray:
        """The point (not a copy: callers copy it)."""
        if self._point is not None:
            if self._point.size != dim:
                raise InvalidInputError(
                    f"point has {self._point.size} coordinates, states have {dim}"
                )
            return self._point
        if self._derived is None or self._derived[0] is not summary:  # once per run
            u = _direction(dim, self._direction)
            if self.magnitude is None:
                point = _finite(summary.anchor + (1.0 + self.distance) * summary.spread * u)
            else:
                point = np.clip(summary.anchor + self.magnitude * u, -_HUGE, _HUGE)
            _set(self, "_derived", (summary, np.asarray(point)))
        assert self._derived is not None
        return self._derived[1]

    def values(self, batch: AdversaryBatch) -> FloatArray:
        return _rows(self._target(batch.dim, batch.summary), len(batch))


@dataclass(frozen=True, eq=False)
class DriftAway(Adversary, name="drift"):
    """Start at the own initial state and drift away from the normal agents.

    The value in round ``r`` is ``x0 + speed * r * u`` with ``u`` the unit vector from the
    normal agents' initial centroid to the sender's initial state ``x0``.
    """

    speed: float = 0.05
    _units: tuple[object, object, dict[int, FloatArray]] | None = field(
        init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        _set(self, "speed", float(self.speed))

    def values(self, batch: AdversaryBatch) -> FloatArray:
        x0, summary = batch.initial_states, batch.summary
        if self._units is None or self._units[0] is not summary or self._units[1] is not x0:
            _set(self, "_units", (summary, x0, {}))
        assert self._units is not None
        units = self._units[2]  # one direction per sender and run
        uniq, inverse = np.unique(batch.senders, return_inverse=True)
        for j in uniq.tolist():
            if j not in units:
                units[j] = _unit(x0[j] - summary.anchor)
        u = np.array([units[j] for j in uniq.tolist()]).reshape(uniq.size, batch.dim)
        return np.asarray(x0[batch.senders] + (self.speed * batch.round) * u[inverse.reshape(-1)])


@dataclass(frozen=True, eq=False)
class HullEscape(Adversary, name="hull_escape"):
    """Sit just outside the current normal hull, on the receiver's side.

    With ``c`` the centroid of the current normal states and ``u`` the unit vector from ``c`` to
    the receiver, the value is ``c + (h(u) + margin) u`` where ``h(u)`` is the normal states'
    support in direction ``u``. Under imprecision this drags the receiver's observed centerpoint
    out of the hull; ``margin`` defaults to the sender's imprecision size (0 gives a value on
    the hull's boundary).
    """

    margin: float | None = None
    scale: float = 1.0

    def __post_init__(self) -> None:
        _set(self, "scale", float(self.scale))

    def values(self, batch: AdversaryBatch) -> FloatArray:
        normal_states = batch.states[batch.normal]
        c = normal_states.mean(axis=0)
        centred = normal_states - c
        uniq, _first, inverse = batch.by_receiver()
        units = np.empty((uniq.size, batch.dim))
        supports = np.empty(uniq.size)
        for t, i in enumerate(uniq.tolist()):  # the direction once per receiver
            fallback = _unit(batch.initial_states[i] - batch.anchor)
            units[t] = u = _unit(batch.states[i] - c, fallback)
            supports[t] = float(np.max(centred @ u))
        inverse = inverse.reshape(-1)
        if self.margin is None:
            margins = batch.sizes[batch.senders].astype(np.float64)
        else:
            margins = np.full(len(batch), float(self.margin))
        coef = self.scale * (supports[inverse] + margins)
        return np.asarray(c + coef[:, None] * units[inverse])


@dataclass(frozen=True, eq=False)
class Equivocate(Adversary, name="equivocate"):
    """A different value for every receiver, pulling the receivers apart.

    Receiver ``i`` gets its own current state pushed ``distance`` hull radii away from the
    centroid of the current normal states.
    """

    distance: float = 1.0

    def __post_init__(self) -> None:
        _set(self, "distance", float(self.distance))

    def _push(self, states: FloatArray, c: FloatArray, receiver: int,
              spread: float) -> FloatArray:
        x = states[receiver]
        dim = states.shape[1]
        # a receiver-dependent fallback direction when it sits on the centroid
        angle = 2.0 * math.pi * receiver / max(len(states), 1)
        fallback = np.zeros(dim)
        fallback[0] = math.cos(angle)
        if dim > 1:
            fallback[1] = math.sin(angle)
        u = _unit(x - c, _unit(fallback))
        return _finite(x + self.distance * spread * u)

    def values(self, batch: AdversaryBatch) -> FloatArray:
        """:meth:`_push` for every receiver, the same bits: the receivers whose ``x - c`` has
        a finite norm above ``1e-12`` (its square as ``np.linalg.norm`` takes it, ``v.dot(v)``
        per row) together, elementwise; the others (the fallback direction, or squares that
        overflow) one by one."""
        c = batch.states[batch.normal].mean(axis=0)
        spread = batch.spread
        uniq, _first, inverse = batch.by_receiver()
        x = batch.states[uniq]
        v = x - c
        with np.errstate(over="ignore"):  # squares beyond the floats: one by one below
            norm = np.sqrt(np.array([row.dot(row) for row in v], dtype=np.float64))
        plain = (norm > 1e-12) & (norm < math.inf)
        table = np.empty_like(v)
        table[plain] = _finite(x[plain] + self.distance * spread * (v[plain] / norm[plain, None]))
        for t in np.nonzero(~plain)[0].tolist():
            table[t] = self._push(batch.states, c, int(uniq[t]), spread)
        return np.asarray(table[inverse.reshape(-1)])


@dataclass(frozen=True, eq=False)
class Collude(Adversary, name="collude"):
    """Every Byzantine agent converges on one shared fake point.

    The value in round ``r`` is ``x0 + min(1, r / ramp) (fake - x0)``, from the sender's own
    initial state ``x0`` to ``fake`` in ``ramp`` rounds. ``fake`` defaults to the
    :class:`StaticOutlier` point for ``distance`` and ``direction``.
    """

    point: Sequence[float] | None = None
    distance: float = 0.5
    direction: Sequence[float] | None = None
    ramp: int = 20
    _fake: StaticOutlier = field(init=False, repr=False, default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        _set(self, "_fake", StaticOutlier(point=self.point, distance=self.distance,
                                          direction=self.direction))
        _set(self, "ramp", max(int(self.ramp), 1))

    def values(self, batch: AdversaryBatch) -> FloatArray:
        x0 = batch.initial_states[batch.senders]
        fake = self._fake._target(batch.dim, batch.summary)
        return np.asarray(x0 + min(1.0, batch.round / self.ramp) * (fake - x0))


def _params(value: Mapping[str, Any] | None) -> dict[str, Any]:
    return dict(value or {})


@dataclass(frozen=True, eq=False)
class MimicThenDefect(Adversary, name="mimic"):
    """Look normal until ``defect_round``, then attack with another strategy.

    Until then it sends the centroid of the current normal states in the receiver's
    neighbourhood: what a perfectly converging normal agent would report.

    Parameters
    ----------
    defect_round : int
        The first round of the attack.
    then : str
        The strategy used from ``defect_round`` on (a name or dotted path).
    then_params : mapping, optional
        Its parameters.
    """

    defect_round: int = 50
    then: str = "hull_escape"
    then_params: Mapping[str, Any] | None = None
    _then: Strategy = field(init=False, repr=False, default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        _set(self, "defect_round", int(self.defect_round))
        _set(self, "_then", make_strategy(self.then, **_params(self.then_params)))

    @classmethod
    def check_params(cls, params: Mapping[str, Any], where: str) -> None:
        """Check the strategy ``then`` names and its parameters."""
        then = params.get("then", "hull_escape")
        then_params = params.get("then_params") or {}
        check_strategy(then, then_params, f"{where}.then_params")

    def values(self, batch: AdversaryBatch) -> list[object] | FloatArray:
        if batch.round >= self.defect_round:
            return batch_values(self._then, batch)
        bad = batch.byzantine

        def mimic(_i: int, k: int) -> FloatArray:  # once per receiver
            hood = [j for j in batch.neighbours[k] if j not in bad]
            return np.asarray(batch.states[hood].mean(axis=0))

        return _per_receiver(batch, mimic)


def _spread_directions(dim: int, count: int) -> FloatArray:
    if dim == 1:
        return np.array([[1.0], [-1.0]])
    if dim == 2:
        angles = 2.0 * math.pi * np.arange(count) / count
        return np.column_stack([np.cos(angles), np.sin(angles)])
    i = np.arange(count) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / count)
    theta = math.pi * (1.0 + 5.0**0.5) * i
    return np.column_stack(
        [np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]
    )


@dataclass
class _Cache:
    key: tuple[int, int] | None = None
    value: FloatArray | None = None
    hits: int = field(default=0)


@dataclass(frozen=True, eq=False)
class Omniscient(Adversary, name="omniscient"):
    """Simulate the receiver's rule on candidate values and send the most damaging.

    Candidates sit outside the current normal hull in ``directions`` evenly spread directions,
    at ``margins`` multiples of the sender's imprecision size (plus one far point per direction).
    All Byzantine neighbours of the receiver are assumed to send the same candidate (they
    collude). A candidate's damage is, lexicographically, how far outside the normal *initial*
    hull the receiver's next state lands, then how far it is from the normal centroid. The
    choice is cached per (round, receiver), so every Byzantine agent sends the same value.

    Cost: ``directions * (len(margins) + 1)`` rule evaluations per receiver and round.
    """

    directions: int = 8
    margins: tuple[float, ...] = (0.5, 1.0)
    _cache: _Cache = field(init=False, repr=False, default_factory=lambda: _Cache())
    _hull: Any = field(init=False, repr=False, default=None)
    _hull_key: int | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        _set(self, "directions", max(int(self.directions), 2))
        _set(self, "margins", tuple(float(m) for m in self.margins))

    def _hull_distance(self, ctx: AdversaryContext) -> Any:
        from cpih_net.sim.checks import HullDistance

        key = id(ctx.initial_states)
        if self._hull is None or self._hull_key != key:
            _set(self, "_hull", HullDistance(ctx.initial_states[ctx.normal]))
            _set(self, "_hull_key", key)
        return self._hull

    def candidates(self, ctx: AdversaryContext) -> FloatArray:
        """The candidate values for this receiver and round."""
        normal_states = ctx.states[ctx.normal]
        c = normal_states.mean(axis=0)
        size = max(ctx.own_size, 1e-3 * ctx.spread)
        out = []
        for u in _spread_directions(ctx.dim, self.directions):
            support = float(np.max((normal_states - c) @ u))
            for m in self.margins:
                out.append(c + (support + m * size) * u)
            out.append(c + (support + 2.0 * ctx.spread) * u)
        return np.array(out)

    def value(self, ctx: AdversaryContext) -> FloatArray:
        key = (ctx.round, ctx.receiver)
        if self._cache.key == key and self._cache.value is not None:
            self._cache.hits += 1
            return self._cache.value.copy()
        blind = ctx.observed is None or ctx.rule is None
        chosen = HullEscape().value(ctx) if blind else self._worst(ctx)
        _set(self, "_cache", _Cache(key=key, value=chosen))
        return chosen.copy()

    def _worst(self, ctx: AdversaryContext) -> FloatArray:
        assert ctx.observed is not None and ctx.rule is not None
        rule = ctx.rule
        hood = ctx.neighbours
        own_row = hood.index(ctx.receiver)
        byz_rows = [k for k, j in enumerate(hood) if j in ctx.byzantine]
        x = ctx.states[ctx.receiver]
        distance = self._hull_distance(ctx)
        cands = self.candidates(ctx)
        picks = np.repeat(np.arange(len(cands))[:, None], len(byz_rows), axis=1)
        nexts = _next_states(rule, x, ctx.observed, own_row, byz_rows, cands, picks,
                             sizes=ctx.sizes[list(hood)], kind=ctx.kind, alpha=ctx.alpha,
                             per_distance=ctx.per_distance)
        best: tuple[float, float] = (-math.inf, -math.inf)
        chosen = cands[0]
        for candidate, nxt in zip(cands, nexts, strict=True):
            score = (round(distance.one(nxt), 12), float(np.linalg.norm(nxt - ctx.anchor)))
            if score > best:
                best, chosen = score, candidate
        return np.asarray(chosen)


@dataclass(frozen=True, eq=False)
class Evaluating(Adversary, name="evaluating"):
    """The omniscient attacker with a hostile candidate pool and a bounded budget.

    For every (round, receiver) it builds a pool of candidate values from everything it
    knows (the true states, what the receiver observes, the imprecision sizes):

    * near the hull: the support point of the normal values in ``directions`` spread
      directions, pushed out by ``0, 0.5, 1, 2`` imprecision sizes (and by 1e-9 of the spread);
    * on the boundary: the receiver's observed normal values, the receiver's own state, the
      midpoints between them;
    * ties: exact copies of those values and the same moved by one ulp towards or away from
      the normal centroid;
    * collinear: on the line through two observed normal values, far beyond either end;
    * far: the centroid plus ``magnitudes`` times the spread in every direction (both signs;
      coordinates clipped to ``+-1e300``), and one coordinate huge with the others tied with
      an honest value;
    * ``random`` more drawn from the receiver's stream: far in a random direction at a random
      magnitude (``1e0 .. 1e300`` spreads), or just outside a random boundary point;

    then evaluates the receiver's own rule on what the receiver will see
    (:func:`~cpih_net.sim.step.agent_step`, the function the agents call) for at most
    ``budget`` assignments of candidates to the receiver's Byzantine neighbours (first all of
    them sending one candidate, then mixed assignments drawn from the receiver's stream), and
    sends the assignment whose next state is farthest outside the hull of the receiver's
    normal neighbours' current true states (the property CPIH promises), then, on ties,
    farthest from the normal centroid (against agreement). Each receiver gets its own values
    (equivocation); each Byzantine neighbour its own component.

    Every random choice comes from ``stream(seed, ADVERSARY, round, receiver, receiver)``, a
    key no (sender, receiver) pair uses, so the choice does not depend on which Byzantine
    neighbour asks first. Without the receiver's observations or rule (the distributed
    agents) it falls back to :class:`HullEscape`.

    Cost: at most ``budget`` rule evaluations per receiver and round, whatever the values.

    Parameters
    ----------
    budget : int
        Rule evaluations per receiver and round (default 96).
    directions : int
        Directions of the near-hull and far candidates.
    magnitudes : sequence of float
        Far distances from the normal centroid, in hull radii (``spread``).
    random : int
        Random candidates added to the pool.
    """

    budget: int = 96
    directions: int = 8
    magnitudes: Sequence[float] = (1e3, 1e9, 1e100, 1e300)
    random: int = 32
    _cache: dict[tuple[object, ...], dict[int, FloatArray]] = field(
        init=False, repr=False, default_factory=dict)
    #: rule evaluations made so far (for tests and benchmarks)
    evaluations: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        if int(self.budget) < 1:
            raise InvalidInputError(f"budget must be >= 1, got {self.budget!r}")
        if int(self.random) < 0:
            raise InvalidInputError(f"random must be >= 0, got {self.random!r}")
        _set(self, "budget", int(self.budget))
        _set(self, "random", int(self.random))
        _set(self, "directions", max(int(self.directions), 2))
        given = self.magnitudes
        _set(self, "magnitudes", tuple(float(m) for m in given))
        if not all(math.isfinite(m) and m > 0 for m in self.magnitudes):
            raise InvalidInputError(f"magnitudes must be finite and positive, got {given!r}")

    def value(self, ctx: AdversaryContext) -> FloatArray:
        if ctx.observed is None or ctx.rule is None:
            return HullEscape().value(ctx)
        observed = np.asarray(ctx.observed, dtype=np.float64)
        key = (ctx.seed, ctx.round, ctx.receiver, ctx.neighbours, ctx.states.tobytes(),
               observed.tobytes(), ctx.alpha, ctx.kind)
        chosen = self._cache.get(key)
        if chosen is None:
            if len(self._cache) > 4096:  # one round's receivers are what matters
                self._cache.clear()
            chosen = self._choose(ctx, observed)
            self._cache[key] = chosen
        return chosen[ctx.sender].copy()

    def candidates(self, ctx: AdversaryContext, observed: FloatArray,
                   rng: np.random.Generator | None = None) -> FloatArray:
        """The candidate pool for this receiver and round, shape ``(C, d)`` (all finite);
        the random ones come from ``rng`` (none without one)."""
        d = ctx.dim
        hood = list(ctx.neighbours)
        honest_rows = [k for k, j in enumerate(hood) if j not in ctx.byzantine]
        seen = observed[honest_rows]
        truth = ctx.states[[hood[k] for k in honest_rows]]
        pool = np.vstack([seen, truth])
        centre = truth.mean(axis=0)
        spread = max(float(np.max(np.abs(pool - centre))), ctx.spread * 1e-9, 1e-300)
        size = float(np.max(ctx.sizes[hood])) if len(hood) else 0.0
        out: list[FloatArray] = []
        units = _spread_directions(d, self.directions)
        units = np.vstack([units, -units]) if d > 2 else units
        for u in units:
            support = pool[int(np.argmax(pool @ u))]
            for m in (0.0, 0.5, 1.0, 2.0):
                out.append(support + m * size * u)
            out.append(support + 1e-9 * spread * u)
        out.extend(pool)
        for a in range(len(seen)):
            for b in range(a + 1, len(seen)):
                out.append(0.5 * (seen[a] + seen[b]))
                for t in (-1e9, 1e12):
                    out.append(seen[a] + t * (seen[b] - seen[a]))
        for p in pool:
            out.append(np.nextafter(p, centre))
            out.append(np.nextafter(p, 2.0 * p - centre))
        for m in self.magnitudes:
            reach = min(m * spread, _HUGE)
            for u in units:
                out.append(centre + reach * u)
            for k in range(d):
                for sign in (-1.0, 1.0):
                    one = seen[0].copy() if len(seen) else centre.copy()
                    one[k] = sign * reach
                    out.append(one)
        for _ in range(self.random if rng is not None else 0):
            assert rng is not None
            u = rng.standard_normal(d)
            u /= max(float(np.linalg.norm(u)), 1e-300)
            if rng.random() < 0.6:
                out.append(centre + min(10.0 ** rng.uniform(0.0, 300.0) * spread, _HUGE) * u)
            else:
                a, b = pool[rng.integers(0, len(pool), 2)]
                out.append(a + rng.random() * (b - a) + rng.uniform(0.0, 2.0) * size * u)
        cands = np.clip(np.array(out, dtype=np.float64).reshape(-1, d), -_HUGE, _HUGE)
        return np.asarray(cands[np.all(np.isfinite(cands), axis=1)])

    def _choose(self, ctx: AdversaryContext, observed: FloatArray) -> dict[int, FloatArray]:
        assert ctx.rule is not None
        hood = list(ctx.neighbours)
        own_row = hood.index(ctx.receiver)
        byz_rows = [k for k, j in enumerate(hood) if j in ctx.byzantine]
        x = ctx.states[ctx.receiver]
        truth = ctx.states[[j for j in hood if j not in ctx.byzantine]]
        centre = truth.mean(axis=0)
        sizes = ctx.sizes[hood]
        rng = stream(ctx.seed, StreamKind.ADVERSARY, ctx.round, ctx.receiver, ctx.receiver)
        with np.errstate(over="ignore", invalid="ignore"):  # far candidates are clipped
            cands = self.candidates(ctx, observed, rng)
        if not len(cands):  # every hostile candidate overflowed: the honest centre stands in
            cands = centre.reshape(1, -1)
        count = len(cands)
        # the assignments: every Byzantine row the same candidate first, then mixed ones
        same = min(count, self.budget)
        picks = rng.choice(count, size=same, replace=False) if same < count else np.arange(count)
        plans = [np.full(len(byz_rows), int(c), dtype=np.intp) for c in picks]
        if len(byz_rows) > 1:
            extra = self.budget - len(plans)
            plans += [rng.integers(0, count, len(byz_rows)) for _ in range(max(extra, 0))]
        nexts = _next_states(ctx.rule, x, observed, own_row, byz_rows, cands, np.array(plans),
                             sizes=sizes, kind=ctx.kind, alpha=ctx.alpha,
                             per_distance=ctx.per_distance)
        _set(self, "evaluations", self.evaluations + len(plans))
        outside = _outside_hull(nexts, truth)
        finite = np.all(np.isfinite(nexts), axis=1)
        with np.errstate(over="ignore", invalid="ignore"):
            away = np.where(finite, np.linalg.norm(nexts - centre, axis=1), math.inf)
        best = max(range(len(plans)), key=lambda p: (float(outside[p]), float(away[p]), -p))
        return {hood[k]: np.asarray(cands[int(best_c)])
                for k, best_c in zip(byz_rows, plans[best], strict=True)}


def _next_states(rule: UpdateRule, own: FloatArray, observed: FloatArray, own_row: int,
                 byz_rows: Sequence[int], cands: FloatArray, plans: NDArray[np.intp], *,
                 sizes: FloatArray, kind: str, alpha: float, per_distance: float) -> FloatArray:
    """The receiver's next state for each plan (row ``p``: its Byzantine rows send
    ``cands[plans[p]]``), all in one batch of the receiver's own step: each row is exactly
    :func:`~cpih_net.sim.step.agent_step` on those values (:func:`agent_steps`' contract).

    Plans that put the same bits in front of the receiver (a pool holds exact copies: the
    support points pushed out by ``0`` sizes, the pool itself; two Byzantine rows swapping
    equal values) are stepped once and the state copied: each row depends only on its own
    values, so every row keeps its bits.
    """
    count = len(plans)
    values = np.repeat(np.asarray(observed, dtype=np.float64)[None], count, axis=0)
    if len(byz_rows):
        values[:, list(byz_rows)] = cands[np.asarray(plans, dtype=np.intp).reshape(count, -1)]
    first, copy = distinct_rows(values.reshape(count, values.shape[1] * values.shape[2]))
    unique = len(first)
    states, _empty = agent_steps(rule, np.repeat(np.asarray(own)[None], unique, axis=0),
                                 values[first], np.full(unique, own_row, dtype=np.intp),
                                 sizes=np.repeat(np.asarray(sizes)[None], unique, axis=0),
                                 kind=kind, alpha=alpha, per_distance=per_distance)
    return states[copy]


def _outside_hull(points: FloatArray, hull_points: FloatArray) -> FloatArray:
    """How far each of ``points`` lies outside ``conv(hull_points)``: the bounding-box gap
    where there is one (exact), else the Euclidean distance (0 inside); ``inf`` for a
    non-finite point. Never raises on degenerate or huge hulls (the box gap stands)."""
    from cpih_net.sim.checks import HullDistance

    out = np.full(len(points), math.inf)
    finite = np.all(np.isfinite(points), axis=1)
    lo, hi = hull_points.min(axis=0), hull_points.max(axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        gap = np.maximum(np.max(lo - points, axis=1), np.max(points - hi, axis=1))
    out[finite] = np.maximum(gap[finite], 0.0)
    inside = finite & (gap <= 0)
    if inside.any():
        # a flat or overflowing hull (qhull gives up): the box gap stands
        with contextlib.suppress(ValueError, ArithmeticError, RuntimeError):
            out[inside] = HullDistance(hull_points)(points[inside])
    return out


@dataclass(frozen=True, eq=False)
class RandomValue(Adversary, name="random"):
    """A value drawn uniformly from the normal initial bounding box, inflated by ``scale``."""

    scale: float = 2.0

    def __post_init__(self) -> None:
        _set(self, "scale", float(self.scale))

    def _box(self, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return (lo + hi) / 2.0, np.maximum((hi - lo) / 2.0, 1e-9) * self.scale

    def values(self, batch: AdversaryBatch) -> FloatArray:
        mid, half = self._box(batch.initial_states[batch.normal])
        u = random_batch(batch.seed, StreamKind.ADVERSARY, batch.round, batch.senders,
                         batch.receivers, batch.dim)  # the draws in one vectorised pass
        return np.asarray(mid + half * (2.0 * u - 1.0))


def _load_dotted(path: str) -> type[Any]:
    module_name, sep, attr = path.partition(":")
    if not sep:
        module_name, _, attr = path.rpartition(".")
    if not module_name or not attr:
        raise InvalidInputError(f"strategy {path!r} is not a dotted path 'package.module:Class'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise PluginError(f"strategy {path!r}: cannot import {module_name!r}: {exc}") from exc
    except Exception as exc:  # a syntax error, or the module's code raised while importing
        raise PluginError(f"strategy {path!r}: importing {module_name!r} failed: "
                          f"{describe_exception(exc)}") from exc
    try:
        obj: type[Any] = getattr(module, attr)
    except AttributeError:
        raise InvalidInputError(f"strategy {path!r}: {module_name!r} has no {attr!r}") from None
    return obj


def _is_dotted(name: str) -> bool:
    return "." in name or ":" in name


def check_strategy(name: str, params: Mapping[str, Any], where: str = "params") -> None:
    """Check a built-in strategy's name and parameters (names and types) without building it;
    a dotted path is left to :func:`make_strategy` (the plug-in is not imported here).

    Raises
    ------
    InvalidInputError
        For an unknown name, a parameter the class does not take or one of the wrong type;
        the message names ``where`` and lists what is accepted.
    """
    if not isinstance(name, str):
        raise InvalidInputError(f"{where}: a strategy is a name, got {name!r}")
    if name not in STRATEGIES and _is_dotted(name):
        return
    if name not in STRATEGIES:
        raise InvalidInputError(
            f"{where}: unknown strategy {name!r} (choose from {STRATEGIES.choices()} "
            "or give a dotted path 'package.module:Class')")
    if not isinstance(params, Mapping):
        raise InvalidInputError(f"{where}: must be a table, got {params!r}")
    entry = STRATEGIES.check(name, params, where)
    nested = getattr(entry.cls, "check_params", None)
    if nested is not None:
        nested(params, where)


def make_strategy(name: str, **params: Any) -> Strategy:
    """Build the strategy called ``name`` (or found at a dotted path) with ``params``.

    Raises
    ------
    InvalidInputError
        For an unknown name, parameters the class does not take (or of the wrong type, for a
        built-in strategy), or an object without a ``value`` method.
    PluginError
        For a module that cannot be imported (missing, a syntax error, raising while imported)
        or a constructor that raised.
    """
    entry = STRATEGIES.get(name)
    if entry is None:
        if not _is_dotted(name):
            raise InvalidInputError(
                f"unknown strategy {name!r} (choose from {STRATEGIES.choices()} "
                "or give a dotted path 'package.module:Class')"
            )
        factory: Callable[..., Any] = _load_dotted(name)
    else:
        check_strategy(name, params, "params")
        factory = entry
    try:
        strategy = factory(**params)
    except TypeError as exc:
        raise InvalidInputError(
            f"strategy {name!r}: bad parameters {sorted(params)}: {exc}"
        ) from exc
    except CpihError:
        raise
    except Exception as exc:  # the plug-in's constructor failed
        raise PluginError(f"strategy {name!r}: building it failed: "
                          f"{describe_exception(exc)}") from exc
    if not callable(getattr(strategy, "value", None)):
        raise InvalidInputError(f"strategy {name!r} has no value(ctx) method")
    return strategy


# --------------------------------------------------------------------------- calling strategies


def describe_exception(exc: BaseException) -> str:
    """``Type: message (file:line)`` of ``exc`` on one line, the line where it was raised.

    Examples
    --------
    >>> try:
    ...     1 / 0
    ... except ZeroDivisionError as exc:
    ...     describe_exception(exc).split(" (")[0]
    'ZeroDivisionError: division by zero'
    """
    text = " ".join(str(exc).split()) or "(no message)"
    where = ""
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    if isinstance(exc, SyntaxError):  # its message names the file and line already
        where = f" ({exc.filename}:{exc.lineno})" if exc.filename and exc.filename not in text \
            else ""
    elif tb is not None:
        where = f" ({tb.tb_frame.f_code.co_filename}:{tb.tb_lineno})"
    if len(text) > 300:
        text = text[:297] + "..."
    return f"{type(exc).__name__}: {text}{where}"


def _short(value: object) -> str:
    try:
        text = repr(value)
    except Exception:  # a hostile __repr__
        text = f"<{type(value).__name__}>"
    text = text.replace("\n", " ")
    return text if len(text) <= 120 else text[:117] + "..."


def _checked(value: object, d: int, name: str, round_: int | None = None) -> FloatArray:
    when = f" in round {round_}" if round_ is not None else ""
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        v = None
    if v is None or v.shape != (d,) or not np.isfinite(v).all():
        raise PluginError(
            f"adversary.strategy: {name!r} returned {_short(value)}{when}, expected {d} "
            "finite numbers"
        )
    return v


def checked_values(raw: object, count: int, d: int, name: str,
                   round_: int | None = None) -> FloatArray:
    """``raw`` as a ``(count, d)`` array of finite numbers, else a :class:`PluginError`
    naming the strategy and the first bad value."""
    # a finite sum means finite entries (inf or NaN anywhere makes it inf or NaN); an
    # overflowing sum only sends finite values down the slow path, which accepts them
    if (type(raw) is np.ndarray and raw.dtype is np.dtype(np.float64)
            and raw.shape == (count, d) and math.isfinite(np.add.reduce(raw, axis=None))):
        return raw
    try:
        rows = list(raw)  # type: ignore[call-overload]
    except TypeError:
        rows = None
    when = f" in round {round_}" if round_ is not None else ""
    if rows is None or len(rows) != count:
        got = f"{len(rows)} values" if rows is not None else _short(raw)
        raise PluginError(
            f"adversary.strategy: {name!r} returned {got}{when} for {count} receivers"
        )
    out = np.empty((count, d))
    for k, value in enumerate(rows):
        out[k] = _checked(value, d, name, round_)
    return out


def asked(name: str, round_: int, ask: Callable[[], Any]) -> Any:
    """``ask()``, a strategy's answer, with anything it raises as a
    :class:`~cpih_net.errors.PluginError` naming the strategy and the round (the run cannot be
    judged)."""
    try:
        return ask()
    except PluginError:
        raise
    except Exception as exc:
        raise PluginError(f"adversary.strategy: {name!r} raised in round {round_}: "
                          f"{describe_exception(exc)}") from exc


def strategy_values(strategy: Strategy, batch: AdversaryBatch, name: str) -> FloatArray:
    """What every pair of ``batch`` is sent (:func:`batch_values`), checked: a ``(len(batch),
    dim)`` array of finite numbers.

    Raises
    ------
    PluginError
        When the strategy raised (any exception) or returned anything else: the run cannot
        be judged.
    """
    raw = asked(name, batch.round, lambda: batch_values(strategy, batch))
    return checked_values(raw, len(batch), batch.dim, name, batch.round)


def strategy_value(strategy: Strategy, ctx: AdversaryContext, name: str) -> FloatArray:
    """``strategy.value(ctx)``, checked as in :func:`strategy_values` (one receiver)."""
    raw = asked(name, ctx.round, lambda: strategy.value(ctx))
    return _checked(raw, ctx.dim, name, ctx.round)
