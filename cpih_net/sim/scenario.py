"""Scenarios: one TOML file fully describes a run.

A scenario is a tree of frozen dataclasses. Every field has a default, so an empty file is a valid
scenario (six agents on a complete graph in 2D running CPIH). Unknown fields, wrong types and
invalid values raise :class:`~cpih_net.errors.ScenarioError` whose message starts with the dotted
name of the field::

    rule.alpha: must be in (0, 1], got 1.5

A scenario file looks like this (every section and field is optional)::

    name = "cpih-delta-1"
    seed = 1
    rounds = 5000
    agents = 6
    dim = 2

    [network]
    topology = "complete"

    [imprecision]
    kind = "box"
    size = 1.0
    model = "uniform"

    [rule]
    name = "cpih"
    alpha = 0.5

    [adversary]
    count = 1
    strategy = "hull_escape"

Examples
--------
>>> s = scenario_from_dict({"rule": {"name": "mean"}, "rounds": 10})
>>> s.rule.name, s.rounds, s.agents
('mean', 10, 6)
>>> scenario_from_dict({"rule": {"alhpa": 0.5}})
Traceback (most recent call last):
...
cpih_net.errors.ScenarioError: rule.alhpa: unknown field (did you mean 'alpha'?)
>>> with_overrides(s, ["rule.alpha=0.25", "imprecision.size=1"]).rule.alpha
0.25
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

from cpih_net.errors import InvalidInputError, ScenarioError
from cpih_net.geometry.safepoint import SAFE_POINT_RULES
from cpih_net.geometry.shapes import SHAPES
from cpih_net.sim.adversaries import STRATEGIES, check_strategy
from cpih_net.sim.faults import FaultSchedule
from cpih_net.sim.rules import RULES

__all__ = [
    "HISTORY_BUDGET_BYTES",
    "IMPRECISION_KINDS",
    "INITIAL_DISTRIBUTIONS",
    "MAX_AGENTS",
    "MAX_LINKS",
    "MAX_ROUNDS",
    "OBSERVATION_MODELS",
    "SCHEDULES",
    "TOPOLOGIES",
    "AdversaryConfig",
    "ChecksConfig",
    "ImprecisionConfig",
    "InitialConfig",
    "NetworkConfig",
    "OutputConfig",
    "RuleConfig",
    "Scenario",
    "apply_overrides",
    "history_bytes",
    "load_scenario",
    "parse_override",
    "scenario_from_dict",
    "scenario_to_dict",
    "with_overrides",
]

TOPOLOGIES = ("complete", "ring", "erdos_renyi", "geometric", "knn", "edges")
INITIAL_DISTRIBUTIONS = ("uniform", "gaussian", "explicit", "file")
IMPRECISION_KINDS = tuple(SHAPES)  # the registered region shapes: "box", "ball"
OBSERVATION_MODELS = ("uniform", "worst_case", "gaussian")
SCHEDULES = ("constant", "inverse", "inverse_sqrt")
# The rule names are those of :data:`cpih_net.sim.rules.RULES`, the strategy names those of
# :data:`cpih_net.sim.adversaries.STRATEGIES` (any other strategy is a dotted path
# ``package.module:Class``), the safe-point rules
# :data:`cpih_net.geometry.safepoint.SAFE_POINT_RULES`.


#: At most this many agents (the wire protocol's limit, so every scenario also runs over Zenoh).
MAX_AGENTS = 65_535
#: At most this many rounds (the wire protocol numbers rounds up to ``2**31 - 1``, and the
#: distributed run's last barrier is ``rounds + 1``).
MAX_ROUNDS = 2**31 - 2
#: The largest trajectory a run may record (``rounds + 1`` states of every agent, plus what the
#: Byzantine agents sent, as float64): a run is refused up front rather than failing with a
#: MemoryError part-way.
HISTORY_BUDGET_BYTES = 4 * 2**30
#: At most this many (receiver, sender) pairs in a network (10 000 agents on a complete graph).
MAX_LINKS = 10**8


def history_bytes(rounds: int, agents: int, dim: int) -> int:
    """What a run of this size records: the states, the values sent, the empty-region flags."""
    return (2 * rounds + 1) * agents * dim * 8 + rounds * agents


def _fail(name: str, message: str) -> typing.NoReturn:
    raise ScenarioError(f"{name}: {message}")


def _choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        _fail(name, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")


def _checked(check: typing.Callable[[], object]) -> None:
    """Run a registry check, its :class:`InvalidInputError` as a :class:`ScenarioError`."""
    try:
        check()
    except InvalidInputError as exc:
        raise ScenarioError(str(exc)) from None


def _positive(name: str, value: float, *, strict: bool = True) -> None:
    if value < 0 or (strict and value == 0):
        _fail(name, f"must be {'>' if strict else '>='} 0, got {value!r}")


@dataclass(frozen=True)
class InitialConfig:
    """Where the agents start.

    Attributes
    ----------
    distribution : {"uniform", "gaussian", "explicit", "file"}
        ``uniform`` draws each coordinate uniformly in ``[low, high]``; ``gaussian`` draws
        ``center + scale * N(0, I)``; ``explicit`` takes :attr:`states`; ``file`` reads
        :attr:`path` (one state per line, numbers separated by commas or spaces, ``#`` comments).
    low, high : float
        The cube of the uniform distribution.
    center : tuple of float
        Mean of the Gaussian distribution (empty: the origin).
    scale : float
        Standard deviation of the Gaussian distribution.
    states : tuple of tuple of float
        One state per agent, for ``explicit``.
    path : str
        The file for ``file`` (relative paths are relative to the scenario file).
    """

    distribution: str = "uniform"
    low: float = 0.0
    high: float = 10.0
    center: tuple[float, ...] = ()
    scale: float = 1.0
    states: tuple[tuple[float, ...], ...] = ()
    path: str = ""

    def __post_init__(self) -> None:
        _choice("distribution", self.distribution, INITIAL_DISTRIBUTIONS)
        if not self.low < self.high:
            _fail("high", f"must be greater than low ({self.low!r}), got {self.high!r}")
        if not math.isfinite(self.high - self.low):  # uniform draws low + (high - low) * u
            _fail("high", f"high - low must be a finite number, got {self.high!r} - {self.low!r}")
        _positive("scale", self.scale)
        # a Gaussian draw is center + scale * z with |z| < 40: that must stay finite
        if not all(math.isfinite(abs(c) + 40.0 * self.scale) for c in (*self.center, 0.0)):
            _fail("scale", f"center + scale * N(0, 1) must stay finite, got scale {self.scale!r}"
                  f" and center {list(self.center)}")
        if self.distribution == "explicit" and not self.states:
            _fail("states", "is required when distribution is 'explicit'")
        if self.distribution == "file" and not self.path:
            _fail("path", "is required when distribution is 'file'")


@dataclass(frozen=True)
class NetworkConfig:
    """Who observes whom. Every neighbourhood includes the agent itself.

    Attributes
    ----------
    topology : {"complete", "ring", "erdos_renyi", "geometric", "knn", "edges"}
        ``ring`` is a ring lattice joining each agent to the ``k // 2`` nearest on each side;
        ``erdos_renyi`` joins each pair with probability :attr:`p`; ``geometric`` joins agents
        whose initial states are within :attr:`radius`; ``knn`` lets each agent observe its
        :attr:`k` nearest agents (by initial state); ``edges`` reads an edge list from
        :attr:`path` (lines ``u v``, 0-based).
    k : int
        Neighbour count for ``ring`` and ``knn``.
    p : float
        Edge probability for ``erdos_renyi``.
    radius : float
        Sensing radius for ``geometric``.
    path : str
        Edge list file for ``edges`` (relative paths are relative to the scenario file).
    directed : bool
        For ``edges``: a line ``u v`` lets ``v`` observe ``u`` only (default: both ways).
    """

    topology: str = "complete"
    k: int = 4
    p: float = 0.5
    radius: float = 3.0
    path: str = ""
    directed: bool = False

    def __post_init__(self) -> None:
        _choice("topology", self.topology, TOPOLOGIES)
        _positive("k", self.k)
        if not 0.0 <= self.p <= 1.0:
            _fail("p", f"must be in [0, 1], got {self.p!r}")
        _positive("radius", self.radius)
        if self.topology == "edges" and not self.path:
            _fail("path", "is required when topology is 'edges'")


@dataclass(frozen=True)
class ImprecisionConfig:
    """How precisely an agent perceives its neighbours' states.

    Attributes
    ----------
    kind : {"box", "ball"}
        The shape of the region around each observation, one of
        :data:`cpih_net.geometry.shapes.SHAPES`: an axis-aligned cube of half-width ``size``
        (the paper's square) or a Euclidean ball of radius ``size``.
    size : float
        Half-width or radius shared by every agent (0: exact observations).
    sizes : tuple of float
        One size per agent (the sender's imprecision); overrides :attr:`size` when given.
    model : {"uniform", "worst_case", "gaussian"}
        Where the observation falls inside the region around the true state: uniformly (the
        paper), on the boundary on the side away from the centre of the normal agents' initial
        states (pulling the observer outward), or a Gaussian truncated to the region.
    sigma : float
        Standard deviation of the Gaussian model, as a fraction of the size.
    per_distance : float
        Growth ``b`` of the imprecision with distance, in ``[0, 1)``: receiver ``i`` sees
        sender ``j`` within ``a + b |x_j - x_i|`` (``a`` the sender's size; the max norm for
        boxes, the Euclidean norm for balls) and builds the region of
        :func:`~cpih_net.geometry.distance.distance_region` (``docs/imprecision.md``).
        0 (the default) is the constant model.
    """

    kind: str = "box"
    size: float = 0.0
    sizes: tuple[float, ...] = ()
    model: str = "uniform"
    sigma: float = 0.5
    per_distance: float = 0.0

    def __post_init__(self) -> None:
        _choice("kind", self.kind, IMPRECISION_KINDS)
        _positive("size", self.size, strict=False)
        for i, s in enumerate(self.sizes):
            _positive(f"sizes[{i}]", s, strict=False)
        _choice("model", self.model, OBSERVATION_MODELS)
        _positive("sigma", self.sigma)
        if not (math.isfinite(self.per_distance) and 0.0 <= self.per_distance < 1.0):
            _fail("per_distance", "the growth per unit of distance must be in [0, 1) (a "
                  "region around a far observation would otherwise be unbounded), got "
                  f"{self.per_distance!r}")


@dataclass(frozen=True)
class RuleConfig:
    """The update rule of the normal agents.

    Attributes
    ----------
    name : str
        A rule of :data:`cpih_net.sim.rules.RULES` (``cpih``, ``cpih_self``, ...; ``cpih
        simulate --help`` lists them with their parameters).
    alpha : float
        Step size in ``(0, 1]``: ``x <- x + alpha_r (p - x)``.
    schedule : {"constant", "inverse", "inverse_sqrt"}
        ``alpha_r = alpha``, ``alpha / r`` or ``alpha / sqrt(r)`` in round ``r >= 1``.
    safe_point : {"chebyshev", "nearest", "centroid"}
        Which point of a safe region the region-based rules move towards.
    f : int, optional
        The number of faults ``vaidya_garg`` and ``wmsr`` tolerate, and the values trimmed on
        each side by ``cpih_memory`` / ``cpih_estimate`` (default: the number of adversaries).
    level : int, optional
        Override of CPIH's depth level (default ``ceil(N / (d + 1))``).
    max_vertices : int
        ``cpih_memory`` keeps at most this many vertices of its remembered hull (>= 4).
    gain : float
        ``cpih_memory`` / ``cpih_estimate``: the fraction in ``(0, 1]`` of the way to its
        chosen point that the target goes (a damped target averages the imprecision out).
    params : mapping, optional
        The rule's other parameters (``[rule.params]``), checked against the rule's class.

    A rule takes ``safe_point``, ``level`` and ``f`` from here when it has a parameter of that
    name (``f`` is :attr:`Scenario.faults`); a rule without one ignores them.
    """

    name: str = "cpih"
    alpha: float = 0.5
    schedule: str = "constant"
    safe_point: str = "chebyshev"
    f: int | None = None
    level: int | None = None
    max_vertices: int = 32
    gain: float = 1.0
    params: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        _choice("name", self.name, tuple(RULES))
        if isinstance(self.max_vertices, bool) or self.max_vertices < 4:
            _fail("max_vertices", f"must be an integer >= 4, got {self.max_vertices!r}")
        if not 0.0 < self.gain <= 1.0:
            _fail("gain", f"must be in (0, 1], got {self.gain!r}")
        if not 0.0 < self.alpha <= 1.0:
            _fail("alpha", f"must be in (0, 1], got {self.alpha!r}")
        _choice("schedule", self.schedule, SCHEDULES)
        _choice("safe_point", self.safe_point, SAFE_POINT_RULES)
        if self.f is not None:
            _positive("f", self.f, strict=False)
        if self.level is not None:
            _positive("level", self.level)
        if self.params is not None:
            if not isinstance(self.params, types.MappingProxyType):
                object.__setattr__(self, "params", types.MappingProxyType(dict(self.params)))
            shared = sorted(set(self.params) & set(_RULE_FIELDS))
            if shared:
                _fail(f"params.{shared[0]}", f"give it as rule.{shared[0]}")
            _checked(lambda: RULES.check(self.name, dict(self.params or {}), "params"))

    def parameters(self, faults: int) -> dict[str, Any]:
        """The keyword parameters of the rule's class: each one it takes that is a field of
        ``[rule]`` (``f`` is ``faults``), and :attr:`params`."""
        accepted = RULES[self.name].parameters
        out = {k: faults if k == "f" else getattr(self, k)
               for k in accepted if k in _RULE_FIELDS and k not in _NOT_PARAMETERS}
        out.update(self.params or {})
        return out


#: the fields of ``[rule]``: a rule parameter of one of these names is given there
_RULE_FIELDS = tuple(f.name for f in dataclasses.fields(RuleConfig))
#: the fields of ``[rule]`` that are never a rule's parameters
_NOT_PARAMETERS = ("name", "alpha", "schedule", "params")


@dataclass(frozen=True)
class AdversaryConfig:
    """The Byzantine agents.

    Attributes
    ----------
    count : int
        How many agents are Byzantine.
    ids : tuple of int
        Which agents (default: the last ``count`` agents).
    strategy : str
        A strategy of :data:`cpih_net.sim.adversaries.STRATEGIES` (``cpih simulate --help``
        lists them with their parameters) or a dotted path ``package.module:Class``.
    params : mapping
        Keyword arguments of the strategy's constructor (for a built-in strategy and a
        ``count`` above 0, checked against its class here).
    """

    count: int = 0
    ids: tuple[int, ...] = ()
    strategy: str = "static"
    params: Mapping[str, Any] = field(default_factory=lambda: types.MappingProxyType({}))

    def __post_init__(self) -> None:
        _positive("count", self.count, strict=False)
        if self.ids and len(self.ids) != self.count:
            _fail("ids", f"has {len(self.ids)} entries but count is {self.count}")
        if len(set(self.ids)) != len(self.ids):
            _fail("ids", f"has duplicates: {list(self.ids)}")
        if self.strategy not in STRATEGIES and ":" not in self.strategy \
                and "." not in self.strategy:
            _fail(
                "strategy",
                f"must be one of {STRATEGIES.choices()} or a dotted path "
                f"'package.module:Class', got {self.strategy!r}",
            )
        if not isinstance(self.params, types.MappingProxyType):
            object.__setattr__(self, "params", types.MappingProxyType(dict(self.params)))
        if self.count:  # as at run time: without adversaries the strategy is never built
            _checked(lambda: check_strategy(self.strategy, self.params, "params"))


@dataclass(frozen=True)
class ChecksConfig:
    """How the verdict is reached.

    Attributes
    ----------
    safety_tol : float
        A normal state farther than this times the diameter of the normal initial states (plus
        rounding at their coordinates' size) outside their hull is a safety violation
        (:func:`cpih_net.sim.checks.safety_tolerance`).
    max_final_diameter : float, optional
        Agreement holds when the final diameter of the normal states is at most this. When not
        given, agreement is measured but not judged, and a safe run's verdict is ``"unknown"``.
    """

    safety_tol: float = 1e-7
    max_final_diameter: float | None = None

    def __post_init__(self) -> None:
        _positive("safety_tol", self.safety_tol, strict=False)
        if self.max_final_diameter is not None:
            _positive("max_final_diameter", self.max_final_diameter, strict=False)


@dataclass(frozen=True)
class OutputConfig:
    """What ``cpih simulate`` writes besides ``summary.json``.

    Attributes
    ----------
    trajectories : bool
        Write ``trajectories.csv``.
    plots : bool
        Write PNG plots (needs matplotlib).
    """

    trajectories: bool = True
    plots: bool = True


@dataclass(frozen=True)
class Scenario:
    """A complete, reproducible description of one run.

    Attributes
    ----------
    name : str
        A label used in results.
    description : str
        Free text.
    seed : int
        The one seed every random draw derives from (see :mod:`cpih_net.sim.random`).
    rounds : int
        Number of synchronous rounds.
    agents : int
        Number of agents, normal and Byzantine.
    dim : int
        Dimension of the state space (1, 2 or 3).
    """

    name: str = "scenario"
    description: str = ""
    seed: int = 0
    rounds: int = 100
    agents: int = 6
    dim: int = 2
    initial: InitialConfig = field(default_factory=InitialConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    imprecision: ImprecisionConfig = field(default_factory=ImprecisionConfig)
    rule: RuleConfig = field(default_factory=RuleConfig)
    adversary: AdversaryConfig = field(default_factory=AdversaryConfig)
    checks: ChecksConfig = field(default_factory=ChecksConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    #: faults to inject (``[inject]``, see :mod:`cpih_net.sim.faults`); none by default
    inject: FaultSchedule = field(default_factory=FaultSchedule)

    def __post_init__(self) -> None:
        _positive("seed", self.seed, strict=False)
        _positive("rounds", self.rounds, strict=False)
        if self.rounds > MAX_ROUNDS:
            _fail("rounds", f"must be at most {MAX_ROUNDS}, got {self.rounds!r}")
        _positive("agents", self.agents)
        if self.agents > MAX_AGENTS:
            _fail("agents", f"must be at most {MAX_AGENTS}, got {self.agents!r}")
        if self.dim not in (1, 2, 3):
            _fail("dim", f"must be 1, 2 or 3, got {self.dim!r}")
        n, d = self.agents, self.dim
        need = history_bytes(self.rounds, n, d)
        if need > HISTORY_BUDGET_BYTES:
            field_name = "rounds" if self.rounds * d >= n else "agents"
            _fail(field_name,
                  f"{self.rounds} rounds of {n} agents in {d}D would record {need / 2**30:.3g} "
                  f"GiB of trajectories, more than the {HISTORY_BUDGET_BYTES // 2**30} GiB "
                  "a run may hold; lower rounds or agents")
        if self.initial.center and len(self.initial.center) != d:
            _fail("initial.center",
                  f"must have {d} coordinates (dim), got {len(self.initial.center)}")
        if self.initial.distribution == "explicit":
            if len(self.initial.states) != n:
                _fail("initial.states",
                      f"must have {n} states (agents), got {len(self.initial.states)}")
            for i, s in enumerate(self.initial.states):
                if len(s) != d:
                    _fail(f"initial.states[{i}]", f"must have {d} coordinates (dim), got {len(s)}")
        if self.imprecision.sizes and len(self.imprecision.sizes) != n:
            _fail("imprecision.sizes",
                  f"must have one size per agent ({n}), got {len(self.imprecision.sizes)}")
        if self.adversary.count >= n:
            _fail("adversary.count", f"must be less than agents ({n}), got {self.adversary.count}")
        for i, a in enumerate(self.adversary.ids):
            if not 0 <= a < n:
                _fail(f"adversary.ids[{i}]", f"must be an agent id in [0, {n}), got {a}")
        # every topology but a ring or an edge list is built from an n-by-n matrix, and a run
        # touches every neighbourhood every round
        links = n * min(n, self.network.k + 1) if self.network.topology == "ring" else n * n
        if links > MAX_LINKS:
            _fail("agents", f"{n} agents on a {self.network.topology!r} network make {links} "
                  f"(receiver, sender) pairs, more than the {MAX_LINKS} a run may have")
        if self.rule.level is not None and self.rule.level > n:
            _fail("rule.level", f"must be at most agents ({n}), got {self.rule.level}")
        if self.network.topology == "knn" and self.network.k >= n:
            _fail("network.k", f"must be less than agents ({n}) for 'knn', got {self.network.k}")
        self.inject.validate_for(n)

    @property
    def byzantine_ids(self) -> tuple[int, ...]:
        """The Byzantine agents' ids, sorted."""
        if self.adversary.ids:
            return tuple(sorted(self.adversary.ids))
        return tuple(range(self.agents - self.adversary.count, self.agents))

    @property
    def faults(self) -> int:
        """The fault count that ``vaidya_garg`` and ``wmsr`` tolerate."""
        return self.adversary.count if self.rule.f is None else self.rule.f


# --------------------------------------------------------------------------- conversion


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp)


def _convert(value: Any, tp: Any, name: str) -> Any:
    """Convert a TOML (or JSON) value to the field type ``tp``, or raise naming ``name``."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            _fail(name, f"must be a table, got {value!r}")
        return _build(tp, value, name)
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], name)
    if tp is bool:
        if not isinstance(value, bool):
            _fail(name, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            _fail(name, f"must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            _fail(name, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            _fail(name, f"must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            _fail(name, f"must be a string, got {value!r}")
        return value
    if origin is tuple:
        if isinstance(value, str | bytes | Mapping) or not isinstance(value, Iterable):
            _fail(name, f"must be an array, got {value!r}")
        (item_type, _ellipsis) = typing.get_args(tp)
        return tuple(_convert(v, item_type, f"{name}[{i}]") for i, v in enumerate(value))
    if origin in (Mapping, dict) or tp is Mapping:
        if not isinstance(value, Mapping):
            _fail(name, f"must be a table, got {value!r}")
        return types.MappingProxyType(dict(value))
    raise TypeError(f"unsupported field type {_type_name(tp)} for {name}")  # pragma: no cover


def _build(cls: type[Any], data: Mapping[str, Any], prefix: str) -> Any:
    select = getattr(cls, "select_kind", None)
    if select is not None:  # a family of classes (the fault kinds): the table picks one
        cls, data = select(data, prefix)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    dotted = (lambda k: f"{prefix}.{k}") if prefix else (lambda k: k)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            _fail(dotted(str(key)), f"unknown field{hint}")
        kwargs[key] = _convert(value, hints[key], dotted(key))
    try:
        return cls(**kwargs)
    except ScenarioError as exc:
        if prefix and not str(exc).startswith(f"{prefix}."):
            raise ScenarioError(f"{prefix}.{exc}") from None
        raise


def scenario_from_dict(data: Mapping[str, Any]) -> Scenario:
    """Build and validate a :class:`Scenario` from nested mappings (parsed TOML or JSON).

    Raises
    ------
    ScenarioError
        On an unknown field, a wrong type or an invalid value; the message names the field.
    """
    if not isinstance(data, Mapping):
        raise ScenarioError(f"a scenario must be a table, got {type(data).__name__}")
    result: Scenario = _build(Scenario, data, "")
    return result


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: _plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if getattr(value, f.name) is not None
        }
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The scenario as plain nested dicts and lists (JSON and TOML friendly).

    ``scenario_from_dict(scenario_to_dict(s)) == s`` for every scenario ``s``; fields that are
    ``None`` (meaning "the default behaviour") are left out.
    """
    result: dict[str, Any] = _plain(scenario)
    return result


# --------------------------------------------------------------------------- overrides


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``key=value`` and parse the value as a TOML value (a bare word stays a string).

    Examples
    --------
    >>> parse_override("rule.alpha=0.25")
    ('rule.alpha', 0.25)
    >>> parse_override("adversary.strategy=drift")
    ('adversary.strategy', 'drift')
    >>> parse_override("adversary.params.point=[1, 2]")
    ('adversary.params.point', [1, 2])
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ScenarioError(f"override {text!r} must have the form key=value")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def apply_overrides(
    data: Mapping[str, Any], overrides: Iterable[str | tuple[str, Any]]
) -> dict[str, Any]:
    """A copy of ``data`` with dotted-key overrides applied (validation happens later).

    Each override is a ``"key=value"`` string (see :func:`parse_override`) or a ``(key, value)``
    pair.
    """
    result = _deep_copy(data)
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        parts = key.split(".")
        node = result
        for depth, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                _fail(".".join(parts[: depth + 1]), f"is not a table, cannot set {key!r}")
            node = child
        node[parts[-1]] = value
    return result


def _deep_copy(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def with_overrides(scenario: Scenario, overrides: Iterable[str | tuple[str, Any]]) -> Scenario:
    """A new scenario with dotted-key overrides applied and validated."""
    return scenario_from_dict(apply_overrides(scenario_to_dict(scenario), overrides))


def load_scenario(
    path: str | Path, overrides: Iterable[str | tuple[str, Any]] = ()
) -> Scenario:
    """Read a TOML scenario file, apply ``--set``-style overrides and validate.

    Relative file paths inside the file (``initial.path``, ``network.path``) are resolved against
    the file's directory; paths given as overrides are taken as they are.

    Raises
    ------
    ScenarioError
        When the file cannot be read or parsed, or the scenario is invalid.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from exc
    for section in ("initial", "network"):
        table = data.get(section)
        if isinstance(table, dict) and isinstance(table.get("path"), str) and table["path"]:
            file_path = Path(table["path"])
            if not file_path.is_absolute():
                table["path"] = str((path.parent / file_path).resolve())
    return scenario_from_dict(apply_overrides(data, overrides))
