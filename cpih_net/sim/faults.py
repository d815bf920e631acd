"""Faults as data: what a scenario's ``[inject]`` section declares, and what it does per message.

A scenario injects faults with an ``[inject]`` table (Jepsen's split: the *schedule* is data,
the *faults* are applied by the simulator or the distributed harness, a *checker* judges the
history)::

    [[inject.faults]]
    kind = "crash"          # SIGKILL agent 2 when round 3 starts, restart it when round 6 starts
    targets = [2]
    start = 3
    stop = 6

    [[inject.faults]]
    kind = "drop"           # bursty loss on every link from agents 0-1 to agents 3-4
    targets = [0, 1]
    peers = [3, 4]
    model = "gilbert_elliott"
    p_bad = 0.3
    r_good = 0.5
    start = 2
    stop = 8

    [inject.random]         # plus three faults drawn from the seed
    count = 3

A fault is active in rounds ``start <= r < stop`` (``stop = 0``: until the end of the run).

Kinds
-----
process faults (``targets``: the agents)
    ``crash`` (SIGKILL at ``start``, restart at ``stop``; ``stop = 0``: never), ``pause``
    (SIGSTOP at ``start``, SIGCONT at ``stop``), ``slow`` (each round the agent sleeps
    ``delay_ms`` before sending).
link faults (``targets``: sending group, ``peers``: receiving group; empty means everyone)
    ``drop`` (probability ``p`` per message, or a Gilbert-Elliott burst model), ``delay``
    (``delay_ms`` plus uniform jitter in ``[0, jitter_ms]``), ``duplicate`` (probability
    ``p``), ``reorder`` (probability ``p``: the message is held back and sent after the
    link's next message), ``corrupt`` (probability ``p``: ``bytes`` random bytes flipped).
``partition``
    ``groups``: messages between agents of different groups are dropped; agents in no group
    form one more group.
links cut by the operating system (``targets``: the agents cut off)
    ``link_down`` (the agent's veth link is taken down, ``ip link set down``, and up again at
    ``stop``: nothing crosses either way, liveliness is lost), ``link_oneway`` (what the agent
    sends is discarded by a ``blackhole`` route; what it is sent still arrives). Made in the
    kernel by ``cpih run --netns`` (:mod:`orchestrator.netns`); without namespaces they are
    skipped with the reason. The simulator drops the messages they cut.
infrastructure
    ``router_restart`` (the router is killed at ``start`` and restarted after ``down_ms``),
    ``orchestrator_crash`` (SIGKILL at ``start``, restarted with ``--resume`` after
    ``down_ms``), ``netem`` (``tc qdisc ... netem <netem>`` inside each agent's network
    namespace where the kernel has netem; skipped with the reason elsewhere).

Every random decision is drawn from
``stream(seed, FAULT_STREAM, round, sender + 1, receiver + 1)`` (and the burst chain from
``FAULT_BURST_STREAM``), so the simulator and every agent process of a distributed run decide
the same fate for the same message. A random schedule is drawn from
``SeedSequence(seed, spawn_key=(FAULT_SCHEDULE_STREAM,)).spawn(count)``: one child per fault.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from cpih_net.errors import ScenarioError
from cpih_net.sim.random import stream
from cpih_net.sim.rules import CpihRule, UpdateRule
from cpih_net.sim.step import StepOutcome, agent_step

__all__ = [
    "FAULT_KINDS",
    "INFRA_KINDS",
    "LINK_KINDS",
    "OS_LINK_KINDS",
    "PROCESS_KINDS",
    "FaultSchedule",
    "FaultSpec",
    "LinkFate",
    "RandomFaults",
    "down_agents",
    "guarded_step",
    "link_fate",
    "required_heard",
    "resolve_schedule",
    "slow_delay",
]

#: Stream kinds used by the fault layer (far from the simulator's own small numbers).
FAULT_STREAM: Final = 101
FAULT_BURST_STREAM: Final = 102
FAULT_SCHEDULE_STREAM: Final = 103

PROCESS_KINDS: Final = ("crash", "pause", "slow")
LINK_KINDS: Final = ("drop", "delay", "duplicate", "reorder", "corrupt", "partition")
INFRA_KINDS: Final = ("router_restart", "orchestrator_crash", "netem")
#: link faults the operating system makes (``cpih run --netns``); the agents never apply them
OS_LINK_KINDS: Final = ("link_down", "link_oneway")
FAULT_KINDS: Final = PROCESS_KINDS + LINK_KINDS + INFRA_KINDS + OS_LINK_KINDS
LOSS_MODELS: Final = ("independent", "gilbert_elliott")
#: What a random schedule draws from by default (every kind the simulator models).
DEFAULT_RANDOM_KINDS: Final = ("crash", "pause", "slow", "drop", "delay", "duplicate",
                               "reorder", "corrupt", "partition")


def _fail(name: str, message: str) -> None:
    raise ScenarioError(f"{name}: {message}")


def _probability(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        _fail(name, f"must be a probability in [0, 1], got {value!r}")


@dataclass(frozen=True)
class FaultSpec:
    """One fault: what, whom, when, how.

    Attributes
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    targets : tuple of int
        Process faults: the agents hit. Link faults: the sending group (empty: every agent).
    peers : tuple of int
        Link faults: the receiving group (empty: every agent).
    groups : tuple of tuple of int
        ``partition``: the sides.
    start, stop : int
        Active in rounds ``start <= r < stop``; ``stop = 0`` means until the end.
    p : float
        Per-message probability (drop, duplicate, reorder, corrupt).
    model : {"independent", "gilbert_elliott"}
        ``drop``: independent losses with probability ``p``, or the two-state burst chain.
    p_bad, r_good, loss_bad, loss_good : float
        Gilbert-Elliott: P(good -> bad), P(bad -> good) per round, and the loss probability in
        the bad and good states.
    delay_ms, jitter_ms : float
        ``delay`` (per message) and ``slow`` (per round) in milliseconds.
    bytes : int
        ``corrupt``: how many bytes are flipped.
    down_ms : float
        ``router_restart``, ``orchestrator_crash``: downtime before the restart.
    netem : str
        ``netem``: the netem arguments, e.g. ``"delay 20ms loss 5%"``.
    """

    kind: str = "drop"
    targets: tuple[int, ...] = ()
    peers: tuple[int, ...] = ()
    groups: tuple[tuple[int, ...], ...] = ()
    start: int = 1
    stop: int = 0
    p: float = 1.0
    model: str = "independent"
    p_bad: float = 0.2
    r_good: float = 0.5
    loss_bad: float = 1.0
    loss_good: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    bytes: int = 1
    down_ms: float = 500.0
    netem: str = "delay 20ms loss 5%"

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            _fail("kind", f"must be one of {', '.join(map(repr, FAULT_KINDS))}, got {self.kind!r}")
        if self.start < 1:
            _fail("start", f"must be a round >= 1, got {self.start}")
        if self.stop != 0 and self.stop <= self.start:
            _fail("stop", f"must be 0 (never) or a round after start ({self.start}), "
                          f"got {self.stop}")
        for name in ("p", "p_bad", "r_good", "loss_bad", "loss_good"):
            _probability(name, getattr(self, name))
        if self.model not in LOSS_MODELS:
            _fail("model", f"must be one of {', '.join(map(repr, LOSS_MODELS))}, "
                           f"got {self.model!r}")
        for name in ("delay_ms", "jitter_ms", "down_ms"):
            value = getattr(self, name)
            if value < 0 or not math.isfinite(value):
                _fail(name, f"must be a finite number >= 0, got {value!r}")
        if self.bytes < 1:
            _fail("bytes", f"must be >= 1, got {self.bytes}")
        for name in ("targets", "peers"):
            for k, a in enumerate(getattr(self, name)):
                if a < 0:
                    _fail(f"{name}[{k}]", f"must be an agent id >= 0, got {a}")
        if self.kind in PROCESS_KINDS + OS_LINK_KINDS and not self.targets:
            _fail("targets", f"a {self.kind!r} fault needs at least one target agent")
        if self.kind == "partition" and not self.groups:
            _fail("groups", "a 'partition' fault needs at least one group")
        seen: set[int] = set()
        for g, group in enumerate(self.groups):
            if set(group) & seen:
                _fail(f"groups[{g}]", "an agent may be in only one group")
            seen |= set(group)

    def active(self, round_: int) -> bool:
        """Whether the fault is in force in ``round_``."""
        return self.start <= round_ and (self.stop == 0 or round_ < self.stop)

    def hits_link(self, sender: int, receiver: int) -> bool:
        """Whether a link fault applies to messages ``sender -> receiver``."""
        if self.kind == "partition":
            return _side(self.groups, sender) != _side(self.groups, receiver)
        if self.kind == "link_down":
            return sender in self.targets or receiver in self.targets
        if self.kind == "link_oneway":
            return sender in self.targets
        return ((not self.targets or sender in self.targets)
                and (not self.peers or receiver in self.peers))

    def describe(self) -> str:
        """A one-line human description (for histories and reports)."""
        span = f"rounds {self.start}..{self.stop - 1}" if self.stop else f"from round {self.start}"
        who = ""
        if self.kind == "partition":
            who = " groups " + " | ".join(",".join(map(str, g)) for g in self.groups)
        elif self.targets or self.peers:
            who = f" {list(self.targets) or 'all'}"
            if self.kind in LINK_KINDS:
                who += f" -> {list(self.peers) or 'all'}"
        extra = {
            "drop": f" p={self.p}" if self.model == "independent" else
                    f" gilbert_elliott(p_bad={self.p_bad}, r_good={self.r_good}, "
                    f"loss_bad={self.loss_bad})",
            "delay": f" {self.delay_ms}+U(0,{self.jitter_ms}) ms",
            "slow": f" {self.delay_ms} ms per round",
            "duplicate": f" p={self.p}", "reorder": f" p={self.p}",
            "corrupt": f" p={self.p}, {self.bytes} bytes",
            "router_restart": f" down {self.down_ms} ms",
            "orchestrator_crash": f" down {self.down_ms} ms",
            "netem": f" '{self.netem}'",
        }.get(self.kind, "")
        return f"{self.kind}{who} {span}{extra}"


def _side(groups: Sequence[Sequence[int]], agent: int) -> int:
    for k, group in enumerate(groups):
        if agent in group:
            return k
    return len(groups)


@dataclass(frozen=True)
class RandomFaults:
    """Faults drawn from the seed.

    Attributes
    ----------
    count : int
        How many faults to draw.
    kinds : tuple of str
        What to draw from.
    max_span : int
        Longest active span, in rounds.
    max_targets : int
        Most agents one process or link fault hits.
    p : float
        Probability of the drawn link faults.
    """

    count: int = 0
    kinds: tuple[str, ...] = DEFAULT_RANDOM_KINDS
    max_span: int = 5
    max_targets: int = 1
    p: float = 0.5

    def __post_init__(self) -> None:
        if self.count < 0:
            _fail("count", f"must be >= 0, got {self.count}")
        for k, kind in enumerate(self.kinds):
            if kind not in FAULT_KINDS:
                _fail(f"kinds[{k}]", f"must be one of {', '.join(map(repr, FAULT_KINDS))}, "
                                     f"got {kind!r}")
        if self.count and not self.kinds:
            _fail("kinds", "must not be empty when count > 0")
        if self.max_span < 1:
            _fail("max_span", f"must be >= 1, got {self.max_span}")
        if self.max_targets < 1:
            _fail("max_targets", f"must be >= 1, got {self.max_targets}")
        _probability("p", self.p)


@dataclass(frozen=True)
class FaultSchedule:
    """The ``[inject]`` section of a scenario: explicit faults plus random ones.

    Attributes
    ----------
    faults : tuple of FaultSpec
    random : RandomFaults
    """

    faults: tuple[FaultSpec, ...] = ()
    random: RandomFaults = field(default_factory=RandomFaults)

    @property
    def empty(self) -> bool:
        """No fault declared at all."""
        return not self.faults and self.random.count == 0

    def validate_for(self, agents: int) -> None:
        """Check the agent ids against the scenario's size (called by ``Scenario``)."""
        for k, spec in enumerate(self.faults):
            for name in ("targets", "peers"):
                for a in getattr(spec, name):
                    if a >= agents:
                        _fail(f"inject.faults[{k}].{name}",
                              f"agent {a} is not in [0, {agents})")
            for g, group in enumerate(spec.groups):
                for a in group:
                    if not 0 <= a < agents:
                        _fail(f"inject.faults[{k}].groups[{g}]",
                              f"agent {a} is not in [0, {agents})")


def resolve_schedule(schedule: FaultSchedule, *, seed: int, agents: int, rounds: int,
                     protect: Iterable[int] = ()) -> tuple[FaultSpec, ...]:
    """The concrete faults of a run: the explicit ones, then the random ones drawn from ``seed``.

    Parameters
    ----------
    schedule : FaultSchedule
    seed, agents, rounds : int
        From the scenario.
    protect : iterable of int
        Agents random process faults never hit (none by default).

    Examples
    --------
    >>> s = FaultSchedule(random=RandomFaults(count=2, kinds=("crash", "drop")))
    >>> a = resolve_schedule(s, seed=1, agents=6, rounds=10)
    >>> a == resolve_schedule(s, seed=1, agents=6, rounds=10), len(a)
    (True, 2)
    """
    out = list(schedule.faults)
    rnd = schedule.random
    if rnd.count == 0 or rounds < 1:
        return tuple(out)
    children = np.random.SeedSequence(seed, spawn_key=(FAULT_SCHEDULE_STREAM,)).spawn(rnd.count)
    pool = [a for a in range(agents) if a not in set(protect)] or list(range(agents))
    for child in children:
        rng = np.random.Generator(np.random.PCG64(child))
        kind = str(rnd.kinds[int(rng.integers(len(rnd.kinds)))])
        start = int(rng.integers(1, rounds + 1))
        span = int(rng.integers(1, rnd.max_span + 1))
        stop = start + span if start + span <= rounds else 0
        width = int(rng.integers(1, min(rnd.max_targets, len(pool)) + 1))
        targets = tuple(sorted(int(a) for a in rng.choice(pool, size=width, replace=False)))
        kw: dict[str, object] = {"kind": kind, "start": start, "stop": stop, "p": rnd.p}
        if kind in OS_LINK_KINDS:
            kw.update(targets=targets)
        elif kind in PROCESS_KINDS:
            kw.update(targets=targets,
                      delay_ms=float(rng.uniform(1, 50)) if kind == "slow" else 0.0)
        elif kind == "partition":
            side = tuple(sorted(int(a) for a in rng.choice(agents, size=max(1, agents // 3),
                                                           replace=False)))
            kw.update(groups=(side,))
        elif kind in LINK_KINDS:
            kw.update(targets=targets, delay_ms=float(rng.uniform(0, 20)),
                      jitter_ms=float(rng.uniform(0, 20)),
                      model=("gilbert_elliott" if kind == "drop" and rng.random() < 0.5
                             else "independent"))
        else:
            kw.update(down_ms=float(rng.uniform(100, 800)))
        spec = FaultSpec(**kw)  # type: ignore[arg-type]
        out.append(spec)
    return tuple(out)


# --------------------------------------------------------------------------- process faults


def down_agents(faults: Sequence[FaultSpec], round_: int) -> frozenset[int]:
    """Agents crashed or paused during ``round_`` (they neither send nor update)."""
    down: set[int] = set()
    for spec in faults:
        if spec.kind in ("crash", "pause") and spec.active(round_):
            down.update(spec.targets)
    return frozenset(down)


# --------------------------------------------------------------------------- link faults


@dataclass(frozen=True)
class LinkFate:
    """What happens to one message ``sender -> receiver`` of one round.

    Attributes
    ----------
    dropped : bool
        Not delivered (drop or partition).
    delay_s : float
        Sent this many seconds late.
    duplicated : bool
        Delivered twice.
    reordered : bool
        Held back until after the link's next message (so it arrives a round late).
    corrupt : tuple of int
        Byte offsets (modulo the message length) to flip.
    causes : tuple of str
        The kinds of fault that decided this fate.
    """

    dropped: bool = False
    delay_s: float = 0.0
    duplicated: bool = False
    reordered: bool = False
    corrupt: tuple[int, ...] = ()
    causes: tuple[str, ...] = ()

    @property
    def delivered_in_round(self) -> bool:
        """Whether the message can be accepted in its own round (the simulator's view)."""
        return not (self.dropped or self.reordered or self.corrupt)

    @property
    def clean(self) -> bool:
        """No fault touched the message."""
        return not self.causes


CLEAN: Final = LinkFate()


_CHAINS: dict[tuple[int, int, FaultSpec, int, int], list[bool]] = {}


def _bad_state(seed: int, index: int, spec: FaultSpec, round_: int, sender: int,
               receiver: int) -> bool:
    """Gilbert-Elliott chain state of one link in ``round_`` (good before ``spec.start``)."""
    if len(_CHAINS) > 100_000:
        _CHAINS.clear()
    chain = _CHAINS.setdefault((seed, index, spec, sender, receiver), [False])
    while len(chain) <= round_ - spec.start:  # chain[k]: state in round spec.start + k
        u = stream(seed, FAULT_BURST_STREAM, spec.start + len(chain),
                   (sender + 1) * 1000 + index, receiver + 1).random()
        bad = chain[-1]
        chain.append(bool(u >= spec.r_good) if bad else bool(u < spec.p_bad))
    return chain[max(0, round_ - spec.start)]


def link_fate(faults: Sequence[FaultSpec], seed: int, round_: int, sender: int,
              receiver: int, *, os_level: bool = True) -> LinkFate:
    """The fate of the round-``round_`` message ``sender -> receiver`` under ``faults``.

    Deterministic in its arguments: the simulator and the sending agent process agree.
    ``os_level=False`` leaves out the faults the operating system makes
    (:data:`OS_LINK_KINDS`): an agent process never applies those itself.

    Examples
    --------
    >>> f = (FaultSpec(kind="drop", p=1.0, targets=(1,)),)
    >>> link_fate(f, 0, 3, 1, 0).dropped, link_fate(f, 0, 3, 0, 1).dropped
    (True, False)
    """
    kinds = LINK_KINDS + OS_LINK_KINDS if os_level else LINK_KINDS
    active = [(k, s) for k, s in enumerate(faults)
              if s.kind in kinds and s.active(round_) and s.hits_link(sender, receiver)]
    if not active:
        return CLEAN
    rng = stream(seed, FAULT_STREAM, round_, sender + 1, receiver + 1)
    draws = rng.random(len(faults) * 4)
    dropped = duplicated = reordered = False
    delay = 0.0
    corrupt: list[int] = []
    causes: list[str] = []
    for k, spec in active:
        u, v = float(draws[4 * k]), float(draws[4 * k + 1])
        hit = False
        if spec.kind in ("partition", *OS_LINK_KINDS):
            hit = dropped = True
        elif spec.kind == "drop":
            if spec.model == "gilbert_elliott":
                bad = _bad_state(seed, k, spec, round_, sender, receiver)
                loss = spec.loss_bad if bad else spec.loss_good
            else:
                loss = spec.p
            if u < loss:
                hit = dropped = True
        elif spec.kind == "delay":
            delay += (spec.delay_ms + v * spec.jitter_ms) / 1000.0
            hit = delay > 0
        elif spec.kind == "duplicate" and u < spec.p:
            hit = duplicated = True
        elif spec.kind == "reorder" and u < spec.p:
            hit = reordered = True
        elif spec.kind == "corrupt" and u < spec.p:
            hit = True
            corrupt.extend(int(x) for x in
                           np.floor(draws[4 * k + 2] * 1e9 + np.arange(spec.bytes) * 7919))
        if hit:
            causes.append(spec.kind)
    return LinkFate(dropped, delay, duplicated, reordered, tuple(corrupt), tuple(causes))


def slow_delay(faults: Sequence[FaultSpec], round_: int, agent: int) -> float:
    """Seconds ``agent`` sleeps before sending in ``round_`` (``slow`` faults)."""
    return sum(s.delay_ms for s in faults
               if s.kind == "slow" and s.active(round_) and agent in s.targets) / 1000.0


# --------------------------------------------------------------------------- safety guard


def required_heard(neighbourhood: int, dim: int, level: int | None) -> int:
    """How many regions (own included) CPIH needs before it may move.

    The CPIH level is fixed by the *declared* neighbourhood: ``level`` if the scenario sets
    one, else ``ceil(N_v / (d + 1))`` with ``N_v`` the full neighbourhood, which tolerates
    ``level - 1`` Byzantine neighbours. When neighbours are silent the level must stay the same
    (recomputing it from the smaller count would lower the number of faults tolerated, and a
    Byzantine neighbour that keeps talking could then drag the agent out of the hull), and a
    depth level above the number of regions heard is meaningless: the agent stays put.

    Examples
    --------
    >>> required_heard(6, 2, None), required_heard(7, 2, None), required_heard(7, 2, 1)
    (2, 3, 1)
    """
    return level if level is not None else math.ceil(neighbourhood / (dim + 1))


def guarded_step(rule: UpdateRule, own_state: ArrayLike, values: ArrayLike, self_index: int, *,
                 sizes: ArrayLike, kind: str, alpha: float, neighbourhood: int,
                 dim: int, per_distance: float = 0.0) -> tuple[StepOutcome, bool]:
    """:func:`~cpih_net.sim.step.agent_step` over the neighbours *heard*, safe when some are silent.

    Parameters
    ----------
    rule : UpdateRule
    own_state, values, self_index, sizes, kind, alpha, per_distance
        As for :func:`~cpih_net.sim.step.agent_step`, with one row per neighbour heard
        (the agent itself included).
    neighbourhood : int
        The full neighbourhood size ``N_v`` (the agent included).
    dim : int

    Returns
    -------
    (StepOutcome, bool)
        The outcome, and whether the agent stayed put because it heard too few neighbours
        (*starved*; see :func:`required_heard`). With every neighbour heard this is exactly
        ``agent_step(rule, ...)``.
    """
    heard = len(np.asarray(values))
    if isinstance(rule, CpihRule) and heard < neighbourhood:
        level = required_heard(neighbourhood, dim, rule.level)
        if heard < level:
            return StepOutcome(state=np.array(own_state, dtype=np.float64), target=None), True
        rule = _fixed_level(rule.safe_point, level, rule.self_trust)
    outcome = agent_step(rule, own_state, values, self_index, sizes=sizes, kind=kind,
                         alpha=alpha, per_distance=per_distance)
    return outcome, False


@lru_cache(maxsize=256)
def _fixed_level(safe_point: str, level: int, self_trust: bool) -> CpihRule:
    return CpihRule(safe_point=safe_point, level=level, self_trust=self_trust)
