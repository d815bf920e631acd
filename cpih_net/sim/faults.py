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

Every kind is one frozen dataclass below (a subclass of :class:`FaultSpec`): its fields are its
parameters, its docstring says what it means, :meth:`FaultSpec.draw` how a random schedule
draws it, and its hooks what it does: :meth:`FaultSpec.on_message` to one message of a link it
hits (the simulator and the agent's publisher both ask :func:`link_fate`),
:attr:`FaultSpec.takes_down` to a process (the simulator), :meth:`FaultSpec.begin` /
:meth:`FaultSpec.end` through a :class:`ProcessControl` (the orchestrator's driver). The
registry :data:`FAULTS` is built from the classes; every list of kind names derives from it,
so a new kind is one class here. A table with fields a kind does not have is refused, except
the fields of the former flat record (files written by earlier versions list all of them for
every kind): those are ignored.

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

Nothing here imports the geometry (loading a scenario does not import scipy); the step that
copes with silent neighbours is :func:`cpih_net.sim.step.guarded_steps`.

Every random decision is drawn from
``stream(seed, FAULT_STREAM, round, sender + 1, receiver + 1)`` (and the burst chain from
``FAULT_BURST_STREAM``), so the simulator and every agent process of a distributed run decide
the same fate for the same message. A random schedule is drawn from
``SeedSequence(seed, spawn_key=(FAULT_SCHEDULE_STREAM,)).spawn(count)``: one child per fault.
"""


from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Final, Protocol

import numpy as np

from cpih_net.errors import ScenarioError
from cpih_net.sim.random import stream

__all__ = [
    "DEFAULT_RANDOM_KINDS",
    "FAULTS",
    "FAULT_KINDS",
    "INFRA_KINDS",
    "LINK_KINDS",
    "OS_LINK_KINDS",
    "PROCESS_KINDS",
    "Corrupt",
    "Crash",
    "Delay",
    "Drop",
    "Duplicate",
    "FaultSchedule",
    "FaultSpec",
    "LinkDown",
    "LinkFate",
    "LinkFault",
    "LinkOneway",
    "MessageDraws",
    "Netem",
    "OrchestratorCrash",
    "Partition",
    "Pause",
    "ProcessControl",
    "RandomFaults",
    "Reorder",
    "RouterRestart",
    "Slow",
    "TargetedFault",
    "down_agents",
    "link_fate",
    "make_fault",
    "resolve_schedule",
    "slow_delay",
]

#: Stream kinds used by the fault layer (far from the simulator's own small numbers).
FAULT_STREAM: Final = 101
FAULT_BURST_STREAM: Final = 102
FAULT_SCHEDULE_STREAM: Final = 103

LOSS_MODELS: Final = ("independent", "gilbert_elliott")

#: the fields of the flat record every kind shared before kinds were classes: accepted in a
#: table of any kind (files written then list them all) and ignored where the kind has none
LEGACY_FIELDS: Final = frozenset({
    "targets", "peers", "groups", "p", "model", "p_bad", "r_good", "loss_bad", "loss_good",
    "delay_ms", "jitter_ms", "bytes", "down_ms", "netem"})


def _fail(name: str, message: str) -> None:
    raise ScenarioError(f"{name}: {message}")


def _probability(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        _fail(name, f"must be a probability in [0, 1], got {value!r}")


def _non_negative(name: str, value: float) -> None:
    if value < 0 or not math.isfinite(value):
        _fail(name, f"must be a finite number >= 0, got {value!r}")


def _agents(name: str, agents: Sequence[int]) -> None:
    for k, a in enumerate(agents):
        if a < 0:
            _fail(f"{name}[{k}]", f"must be an agent id >= 0, got {a}")


# --------------------------------------------------------------------------- what a fault does


class ProcessControl(Protocol):
    """What the orchestrator's fault driver can do to the processes and links of a run (the
    primitives a kind's :meth:`FaultSpec.begin` and :meth:`FaultSpec.end` are written in)."""

    def signal(self, agents: Sequence[int], name: str) -> list[int]:
        """Send signal ``name`` (``"SIGKILL"``, ``"SIGSTOP"``, ``"SIGCONT"``) to the agents'
        process groups; the agents it reached (SIGKILL waits for them to end)."""
        ...

    def restart_agents(self, agents: Sequence[int]) -> list[int]:
        """Start the agents that are not running again with ``--rejoin``; those started."""
        ...

    def restart_router(self, down_s: float) -> None:
        """Kill the router, wait ``down_s`` seconds, start it again on the same endpoint."""
        ...

    def restart_orchestrator(self, down_s: float) -> None:
        """Kill the orchestrator, wait ``down_s``, start it again with ``--resume``."""
        ...

    def links(self, agents: Sequence[int], how: str, on: bool) -> list[int] | None:
        """Cut (``on``) or restore the agents' links, ``how`` = ``"down"`` (the veth link,
        both ways) or ``"oneway"`` (what they send); ``None`` without network namespaces."""
        ...

    def netem(self, args: str | None) -> tuple[list[int], str]:
        """Shape every agent's link with ``tc netem args`` (``None``: remove it); the agents
        shaped and, when none was, the reason."""
        ...

    def record(self, action: str, targets: Sequence[int] = (), detail: str = "") -> None:
        """Journal an action (``"inject"``, ``"heal"``, ``"skip"``) of the fault at hand."""
        ...


@dataclass
class MessageDraws:
    """One message's random numbers and what the faults decided so far (:func:`link_fate`).

    ``draws[4 * k : 4 * k + 4]`` belong to the ``k``-th fault of the schedule.
    """

    seed: int
    round: int
    sender: int
    receiver: int
    draws: np.ndarray
    dropped: bool = False
    delay_s: float = 0.0
    duplicated: bool = False
    reordered: bool = False
    corrupt: list[int] = field(default_factory=list)


@dataclass(frozen=True)
class FaultSpec:
    """One fault: what, when (every kind's common part; the kinds are its subclasses).

    Attributes
    ----------
    kind : str
        The kind's name (set by the class).
    start, stop : int
        Active in rounds ``start <= r < stop``; ``stop = 0`` means until the end.
    """

    kind: str = field(init=False, default="")
    start: int = 1
    stop: int = 0

    #: the name in scenario files
    KIND: ClassVar[str] = ""
    #: ``"process"``, ``"link"`` (applied by the sending agent), ``"os_link"`` (by the kernel,
    #: ``cpih run --netns``) or ``"infra"`` (router, orchestrator, qdisc)
    scope: ClassVar[str] = ""
    #: whether the orchestrator's driver applies it (:meth:`begin`, :meth:`end`)
    driven: ClassVar[bool] = False
    #: drawn by a random schedule unless it names its kinds
    drawn_by_default: ClassVar[bool] = False
    #: an agent hit is down in the rounds it is active: it neither sends nor updates
    takes_down: ClassVar[bool] = False
    #: the fault is an event of its start round even after it ends (for histories)
    momentary: ClassVar[bool] = False
    #: every message of the start round is lost (the simulator's view of a router restart)
    loses_round: ClassVar[bool] = False
    #: what the in-process simulator can say of it (``False``: it shapes real links only)
    simulated: ClassVar[bool] = True
    #: it freezes or cuts off a process: ``cpih run`` shortens the liveliness lease to notice
    short_lease: ClassVar[bool] = False
    #: the driver restarts agents it killed (they need a checkpoint to rejoin from)
    restarts_agents: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.KIND:
            FAULTS[cls.KIND] = cls

    def __post_init__(self) -> None:
        if not type(self).KIND:
            raise TypeError("FaultSpec is the base of the fault kinds: use make_fault(kind, ...)")
        object.__setattr__(self, "kind", type(self).KIND)
        if self.start < 1:
            _fail("start", f"must be a round >= 1, got {self.start}")
        if self.stop != 0 and self.stop <= self.start:
            _fail("stop", f"must be 0 (never) or a round after start ({self.start}), "
                          f"got {self.stop}")
        self.validate()

    # -- per kind ---------------------------------------------------------------------------
    def validate(self) -> None:
        """Check the kind's own fields (raise :class:`~cpih_net.errors.ScenarioError`)."""

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        """The parameters of a randomly drawn fault of this kind (after its span and
        ``targets`` were drawn; ``p`` is the schedule's probability)."""
        del rng, targets, agents, p
        return {}

    def hits_link(self, sender: int, receiver: int) -> bool:
        """Whether the fault applies to messages ``sender -> receiver`` (link kinds)."""
        del sender, receiver
        return False

    def on_message(self, index: int, m: MessageDraws) -> bool:
        """Apply the fault to one message it hits (``index``: its place in the schedule);
        whether it touched it."""
        del index, m
        return False

    def begin(self, ctl: ProcessControl) -> None:
        """What the driver does when round :attr:`start` begins."""

    def end(self, ctl: ProcessControl) -> None:
        """What the driver does when round :attr:`stop` begins."""

    def detail(self) -> str:
        """The parameters, for :meth:`describe` (``""``: none worth saying)."""
        return ""

    # -- common -----------------------------------------------------------------------------
    def active(self, round_: int) -> bool:
        """Whether the fault is in force in ``round_``."""
        return self.start <= round_ and (self.stop == 0 or round_ < self.stop)

    def describe(self) -> str:
        """A one-line human description (for histories and reports)."""
        span = f"rounds {self.start}..{self.stop - 1}" if self.stop else f"from round {self.start}"
        return f"{self.kind}{self._who()} {span}{self.detail()}"

    def _who(self) -> str:
        return ""

    @classmethod
    def select_kind(cls, data: Mapping[str, Any],
                    prefix: str) -> tuple[type[FaultSpec], dict[str, Any]]:
        """The class a scenario table names (its ``kind``) and the table's fields for it
        (the scenario loader's hook; legacy fields the kind has not are left out)."""
        kind = data.get("kind", "drop")
        where = f"{prefix}.kind" if prefix else "kind"
        if kind not in FAULTS:
            _fail(where, f"must be one of {', '.join(map(repr, FAULTS))}, got {kind!r}")
        sub = FAULTS[kind]
        own = {f.name for f in fields(sub)}
        return sub, {k: v for k, v in data.items()
                     if k != "kind" and (k in own or k not in LEGACY_FIELDS)}


#: every fault kind, by name (built from the classes below, in their order)
FAULTS: dict[str, type[FaultSpec]] = {}


def make_fault(kind: str, **params: Any) -> FaultSpec:
    """A fault of ``kind`` with ``params`` (the kind's fields).

    Examples
    --------
    >>> make_fault("drop", p=0.5, targets=(1,)).describe()
    'drop [1] -> all from round 1 p=0.5'
    """
    if kind not in FAULTS:
        _fail("kind", f"must be one of {', '.join(map(repr, FAULTS))}, got {kind!r}")
    cls = FAULTS[kind]
    own = {f.name for f in fields(cls) if f.init}
    for name in params:
        if name not in own:
            _fail(name, f"not a parameter of a {kind!r} fault (it has {', '.join(sorted(own))})")
    return cls(**params)


@dataclass(frozen=True)
class TargetedFault(FaultSpec):
    """A fault of some agents (``targets``, at least one)."""

    targets: tuple[int, ...] = ()

    def validate(self) -> None:
        _agents("targets", self.targets)
        if not self.targets:
            _fail("targets", f"a {self.kind!r} fault needs at least one target agent")

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        return {"targets": targets}

    def _who(self) -> str:
        return f" {list(self.targets)}"


@dataclass(frozen=True)
class LinkFault(FaultSpec):
    """A fault of the links from ``targets`` to ``peers`` (empty: every agent), applied by
    the sending agent to each message (:func:`link_fate`)."""

    targets: tuple[int, ...] = ()
    peers: tuple[int, ...] = ()

    scope: ClassVar[str] = "link"
    drawn_by_default: ClassVar[bool] = True

    def validate(self) -> None:
        _agents("targets", self.targets)
        _agents("peers", self.peers)

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        return {"targets": targets, "p": p} if "p" in {f.name for f in fields(cls)} \
            else {"targets": targets}

    def hits_link(self, sender: int, receiver: int) -> bool:
        return ((not self.targets or sender in self.targets)
                and (not self.peers or receiver in self.peers))

    def _who(self) -> str:
        if not (self.targets or self.peers):
            return ""
        return f" {list(self.targets) or 'all'} -> {list(self.peers) or 'all'}"


# --------------------------------------------------------------------------- process kinds


@dataclass(frozen=True)
class Crash(TargetedFault):
    """``crash``: SIGKILL the targets when round ``start`` begins, restart them (``--rejoin``,
    from their checkpoints) when round ``stop`` begins (``stop = 0``: never). Down meanwhile."""

    KIND: ClassVar[str] = "crash"
    scope: ClassVar[str] = "process"
    driven: ClassVar[bool] = True
    drawn_by_default: ClassVar[bool] = True
    takes_down: ClassVar[bool] = True
    short_lease: ClassVar[bool] = True
    restarts_agents: ClassVar[bool] = True

    def begin(self, ctl: ProcessControl) -> None:
        ctl.record("inject", ctl.signal(self.targets, "SIGKILL"), "SIGKILL")

    def end(self, ctl: ProcessControl) -> None:
        ctl.record("heal", ctl.restart_agents(self.targets), "restarted with --rejoin")


@dataclass(frozen=True)
class Pause(TargetedFault):
    """``pause``: SIGSTOP the targets at ``start``, SIGCONT at ``stop``. Down meanwhile."""

    KIND: ClassVar[str] = "pause"
    scope: ClassVar[str] = "process"
    driven: ClassVar[bool] = True
    drawn_by_default: ClassVar[bool] = True
    takes_down: ClassVar[bool] = True
    short_lease: ClassVar[bool] = True

    def begin(self, ctl: ProcessControl) -> None:
        ctl.record("inject", ctl.signal(self.targets, "SIGSTOP"), "SIGSTOP")

    def end(self, ctl: ProcessControl) -> None:
        ctl.record("heal", ctl.signal(self.targets, "SIGCONT"), "SIGCONT")


@dataclass(frozen=True)
class Slow(TargetedFault):
    """``slow``: each active round the targets sleep ``delay_ms`` before sending
    (:func:`slow_delay`, applied in the agent); under the round deadline nothing changes."""

    delay_ms: float = 0.0

    KIND: ClassVar[str] = "slow"
    scope: ClassVar[str] = "process"
    drawn_by_default: ClassVar[bool] = True

    def validate(self) -> None:
        super().validate()
        _non_negative("delay_ms", self.delay_ms)

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        return {"targets": targets, "delay_ms": float(rng.uniform(1, 50))}

    def detail(self) -> str:
        return f" {self.delay_ms} ms per round"


# --------------------------------------------------------------------------- link kinds


@dataclass(frozen=True)
class Drop(LinkFault):
    """``drop``: each message is lost with probability ``p`` (``model = "independent"``), or
    as a Gilbert-Elliott burst chain per link: P(good -> bad) ``p_bad`` and P(bad -> good)
    ``r_good`` per round, loss probability ``loss_bad`` / ``loss_good`` in each state."""

    p: float = 1.0
    model: str = "independent"
    p_bad: float = 0.2
    r_good: float = 0.5
    loss_bad: float = 1.0
    loss_good: float = 0.0

    KIND: ClassVar[str] = "drop"

    def validate(self) -> None:
        super().validate()
        for name in ("p", "p_bad", "r_good", "loss_bad", "loss_good"):
            _probability(name, getattr(self, name))
        if self.model not in LOSS_MODELS:
            _fail("model", f"must be one of {', '.join(map(repr, LOSS_MODELS))}, "
                           f"got {self.model!r}")

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        rng.uniform(0, 20, size=2)  # the delay and jitter every link kind once drew
        return {"targets": targets, "p": p,
                "model": "gilbert_elliott" if rng.random() < 0.5 else "independent"}

    def on_message(self, index: int, m: MessageDraws) -> bool:
        if self.model == "gilbert_elliott":
            bad = _bad_state(m.seed, index, self, m.round, m.sender, m.receiver)
            loss = self.loss_bad if bad else self.loss_good
        else:
            loss = self.p
        if float(m.draws[4 * index]) < loss:
            m.dropped = True
            return True
        return False

    def detail(self) -> str:
        if self.model == "independent":
            return f" p={self.p}"
        return (f" gilbert_elliott(p_bad={self.p_bad}, r_good={self.r_good}, "
                f"loss_bad={self.loss_bad})")


@dataclass(frozen=True)
class Delay(LinkFault):
    """``delay``: each message is sent ``delay_ms`` plus uniform jitter in ``[0, jitter_ms]``
    late (under the round deadline it is still heard)."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0

    KIND: ClassVar[str] = "delay"

    def validate(self) -> None:
        super().validate()
        _non_negative("delay_ms", self.delay_ms)
        _non_negative("jitter_ms", self.jitter_ms)

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        return {"targets": targets, "delay_ms": float(rng.uniform(0, 20)),
                "jitter_ms": float(rng.uniform(0, 20))}

    def on_message(self, index: int, m: MessageDraws) -> bool:
        m.delay_s += (self.delay_ms + float(m.draws[4 * index + 1]) * self.jitter_ms) / 1000.0
        return m.delay_s > 0

    def detail(self) -> str:
        return f" {self.delay_ms}+U(0,{self.jitter_ms}) ms"


@dataclass(frozen=True)
class Duplicate(LinkFault):
    """``duplicate``: each message is delivered twice with probability ``p``."""

    p: float = 1.0

    KIND: ClassVar[str] = "duplicate"

    def validate(self) -> None:
        super().validate()
        _probability("p", self.p)

    def on_message(self, index: int, m: MessageDraws) -> bool:
        if float(m.draws[4 * index]) < self.p:
            m.duplicated = True
            return True
        return False

    def detail(self) -> str:
        return f" p={self.p}"


@dataclass(frozen=True)
class Reorder(Duplicate):
    """``reorder``: with probability ``p`` a message is held back and sent after the link's
    next message (it arrives a round late and is rejected as a replay: not heard)."""

    KIND: ClassVar[str] = "reorder"

    def on_message(self, index: int, m: MessageDraws) -> bool:
        if float(m.draws[4 * index]) < self.p:
            m.reordered = True
            return True
        return False


@dataclass(frozen=True)
class Corrupt(LinkFault):
    """``corrupt``: with probability ``p`` a message has ``bytes`` bytes flipped (the receiver
    rejects it: not heard)."""

    p: float = 1.0
    bytes: int = 1

    KIND: ClassVar[str] = "corrupt"

    def validate(self) -> None:
        super().validate()
        _probability("p", self.p)
        if self.bytes < 1:
            _fail("bytes", f"must be >= 1, got {self.bytes}")

    def on_message(self, index: int, m: MessageDraws) -> bool:
        if float(m.draws[4 * index]) < self.p:
            m.corrupt.extend(int(x) for x in np.floor(m.draws[4 * index + 2] * 1e9
                                                      + np.arange(self.bytes) * 7919))
            return True
        return False

    def detail(self) -> str:
        return f" p={self.p}, {self.bytes} bytes"


@dataclass(frozen=True)
class Partition(FaultSpec):
    """``partition``: messages between agents of different ``groups`` are dropped; agents in
    no group form one more group."""

    groups: tuple[tuple[int, ...], ...] = ()

    KIND: ClassVar[str] = "partition"
    scope: ClassVar[str] = "link"
    drawn_by_default: ClassVar[bool] = True

    def validate(self) -> None:
        if not self.groups:
            _fail("groups", "a 'partition' fault needs at least one group")
        seen: set[int] = set()
        for g, group in enumerate(self.groups):
            if set(group) & seen:
                _fail(f"groups[{g}]", "an agent may be in only one group")
            seen |= set(group)

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        side = tuple(sorted(int(a) for a in rng.choice(agents, size=max(1, agents // 3),
                                                       replace=False)))
        return {"groups": (side,)}

    def hits_link(self, sender: int, receiver: int) -> bool:
        return _side(self.groups, sender) != _side(self.groups, receiver)

    def on_message(self, index: int, m: MessageDraws) -> bool:
        m.dropped = True
        return True

    def _who(self) -> str:
        return " groups " + " | ".join(",".join(map(str, g)) for g in self.groups)


def _side(groups: Sequence[Sequence[int]], agent: int) -> int:
    for k, group in enumerate(groups):
        if agent in group:
            return k
    return len(groups)


# --------------------------------------------------------------------------- kernel link kinds


@dataclass(frozen=True)
class LinkDown(TargetedFault):
    """``link_down``: the targets' veth links go down at ``start`` (``ip link set down``) and
    up at ``stop``: nothing crosses either way, liveliness is lost. Made by the kernel
    (``cpih run --netns``); skipped with the reason elsewhere. The simulator drops what it
    cuts."""

    KIND: ClassVar[str] = "link_down"
    scope: ClassVar[str] = "os_link"
    driven: ClassVar[bool] = True
    short_lease: ClassVar[bool] = True
    how: ClassVar[str] = "down"

    def hits_link(self, sender: int, receiver: int) -> bool:
        return sender in self.targets or receiver in self.targets

    def on_message(self, index: int, m: MessageDraws) -> bool:
        m.dropped = True
        return True

    def begin(self, ctl: ProcessControl) -> None:
        hit = ctl.links(self.targets, self.how, True)
        if hit is None:
            ctl.record("skip", (), "needs network namespaces (cpih run --netns, as root)")
        else:
            ctl.record("inject", hit, "ip link set down (veth, both ends)" if self.how == "down"
                       else "blackhole route agent -> router")

    def end(self, ctl: ProcessControl) -> None:
        hit = ctl.links(self.targets, self.how, False)
        if hit is not None:
            ctl.record("heal", hit, "ip link set up" if self.how == "down"
                       else "route to the router restored")


@dataclass(frozen=True)
class LinkOneway(LinkDown):
    """``link_oneway``: what the targets send is discarded by a ``blackhole`` route (what they
    are sent still arrives), from ``start`` to ``stop``. Made by the kernel, as
    :class:`LinkDown`."""

    KIND: ClassVar[str] = "link_oneway"
    how: ClassVar[str] = "oneway"

    def hits_link(self, sender: int, receiver: int) -> bool:
        return sender in self.targets


# --------------------------------------------------------------------------- infrastructure


@dataclass(frozen=True)
class RouterRestart(FaultSpec):
    """``router_restart``: the router is killed when round ``start`` begins and restarted
    after ``down_ms`` (every message of that round is lost)."""

    down_ms: float = 500.0

    KIND: ClassVar[str] = "router_restart"
    scope: ClassVar[str] = "infra"
    driven: ClassVar[bool] = True
    short_lease: ClassVar[bool] = True
    momentary: ClassVar[bool] = True
    loses_round: ClassVar[bool] = True

    def validate(self) -> None:
        _non_negative("down_ms", self.down_ms)

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        return {"down_ms": float(rng.uniform(100, 800))}

    def begin(self, ctl: ProcessControl) -> None:
        ctl.restart_router(self.down_ms / 1000)

    def detail(self) -> str:
        return f" down {self.down_ms} ms"


@dataclass(frozen=True)
class OrchestratorCrash(RouterRestart):
    """``orchestrator_crash``: SIGKILL the orchestrator at ``start``, restart it with
    ``--resume`` after ``down_ms`` (it refetches lost reports from the agents' caches)."""

    KIND: ClassVar[str] = "orchestrator_crash"
    loses_round: ClassVar[bool] = False  # the agents' messages still flow
    short_lease: ClassVar[bool] = False

    def begin(self, ctl: ProcessControl) -> None:
        ctl.restart_orchestrator(self.down_ms / 1000)


@dataclass(frozen=True)
class Netem(FaultSpec):
    """``netem``: ``tc qdisc ... netem <netem>`` on every agent's link, from ``start`` to
    ``stop``, where the kernel has netem and the agents have their own namespaces
    (``cpih run --netns``); elsewhere not applied, and the reason recorded and reported."""

    netem: str = "delay 20ms loss 5%"

    KIND: ClassVar[str] = "netem"
    scope: ClassVar[str] = "infra"
    driven: ClassVar[bool] = True
    simulated: ClassVar[bool] = False

    def validate(self) -> None:
        if not self.netem.split():
            _fail("netem", "must give netem arguments, e.g. 'delay 20ms loss 5%'")

    @classmethod
    def draw(cls, rng: np.random.Generator, *, targets: tuple[int, ...], agents: int,
             p: float) -> dict[str, Any]:
        return {}

    def begin(self, ctl: ProcessControl) -> None:
        hit, reason = ctl.netem(self.netem)
        if hit:
            ctl.record("inject", hit, f"tc netem {self.netem} on every agent's veth")
        else:
            ctl.record("skip", (), reason)

    def end(self, ctl: ProcessControl) -> None:
        hit, _reason = ctl.netem(None)
        if hit:
            ctl.record("heal", (), "netem removed")

    def detail(self) -> str:
        return f" '{self.netem}'"


def _kinds(scope: str) -> tuple[str, ...]:
    return tuple(k for k, c in FAULTS.items() if c.scope == scope)


PROCESS_KINDS: Final = _kinds("process")
LINK_KINDS: Final = _kinds("link")
INFRA_KINDS: Final = _kinds("infra")
#: link faults the operating system makes (``cpih run --netns``); the agents never apply them
OS_LINK_KINDS: Final = _kinds("os_link")
FAULT_KINDS: Final = PROCESS_KINDS + LINK_KINDS + INFRA_KINDS + OS_LINK_KINDS
#: What a random schedule draws from by default (every kind the simulator models).
DEFAULT_RANDOM_KINDS: Final = tuple(k for k, c in FAULTS.items() if c.drawn_by_default)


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
            if kind not in FAULTS:
                _fail(f"kinds[{k}]", f"must be one of {', '.join(map(repr, FAULTS))}, "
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
                for a in getattr(spec, name, ()):
                    if a >= agents:
                        _fail(f"inject.faults[{k}].{name}",
                              f"agent {a} is not in [0, {agents})")
            for g, group in enumerate(getattr(spec, "groups", ())):
                for a in group:
                    if not 0 <= a < agents:
                        _fail(f"inject.faults[{k}].groups[{g}]",
                              f"agent {a} is not in [0, {agents})")


def resolve_schedule(schedule: FaultSchedule, *, seed: int, agents: int, rounds: int,
                     protect: Iterable[int] = ()) -> tuple[FaultSpec, ...]:
    """The concrete faults of a run: the explicit ones, then the random ones drawn from ``seed``.

    Each random fault draws its kind, start, span and targets, then its kind's parameters
    (:meth:`FaultSpec.draw`), from a generator of its own.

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
        params = FAULTS[kind].draw(rng, targets=targets, agents=agents, p=rnd.p)
        out.append(make_fault(kind, start=start, stop=stop, **params))
    return tuple(out)


# --------------------------------------------------------------------------- process faults


def down_agents(faults: Sequence[FaultSpec], round_: int) -> frozenset[int]:
    """Agents down during ``round_`` (crashed or paused: they neither send nor update)."""
    down: set[int] = set()
    for spec in faults:
        if spec.takes_down and spec.active(round_):
            down.update(getattr(spec, "targets", ()))
    return frozenset(down)


def slow_delay(faults: Sequence[FaultSpec], round_: int, agent: int) -> float:
    """Seconds ``agent`` sleeps before sending in ``round_`` (``slow`` faults)."""
    return sum(s.delay_ms for s in faults
               if isinstance(s, Slow) and s.active(round_) and agent in s.targets) / 1000.0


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


def _bad_state(seed: int, index: int, spec: Drop, round_: int, sender: int,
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
    >>> f = (make_fault("drop", p=1.0, targets=(1,)),)
    >>> link_fate(f, 0, 3, 1, 0).dropped, link_fate(f, 0, 3, 0, 1).dropped
    (True, False)
    """
    scopes = ("link", "os_link") if os_level else ("link",)
    active = [(k, s) for k, s in enumerate(faults)
              if s.scope in scopes and s.active(round_) and s.hits_link(sender, receiver)]
    if not active:
        return CLEAN
    rng = stream(seed, FAULT_STREAM, round_, sender + 1, receiver + 1)
    m = MessageDraws(seed, round_, sender, receiver, rng.random(len(faults) * 4))
    causes = [spec.kind for k, spec in active if spec.on_message(k, m)]
    return LinkFate(m.dropped, m.delay_s, m.duplicated, m.reordered, tuple(m.corrupt),
                    tuple(causes))
