"""The round loop of the in-process simulator.

The one round loop of every run in-process (``cpih simulate``, ``cpih sweep``, campaigns),
with or without the scenario's faults. One round ``r = 1, 2, ...`` for every normal agent
``i`` that is up (all agents move simultaneously, from the states at the start of the round):

1. every neighbour ``j`` yields the value ``i`` sees: a normal ``j`` through
   :func:`~cpih_net.sim.observe.observe_many` keyed ``(r, j, i)``, a Byzantine ``j`` through
   its strategy, which may answer each receiver differently;
2. the faults (:class:`~cpih_net.sim.faultsim.RoundFaults`) say which of those values ``i``
   heard: a per-round mask (a non-finite Byzantine value is not heard either);
3. :func:`~cpih_net.sim.step.guarded_steps` builds the regions of what was heard and applies
   the rule (carrying its per-agent memory, if it keeps one).

The loop computes exactly that in batches: a :class:`RoundPlan` (built once per run) groups
the normal receivers by neighbourhood size, an :class:`ObservationSource` assembles each
group's values as one ``(B, m, d)`` array (the paper's noise drawn ahead for blocks of rounds),
every Byzantine value of the round comes from one :func:`~cpih_net.sim.adversaries.batch_values`
call over one shared snapshot, and each group moves in one
:func:`~cpih_net.sim.step.guarded_steps` call; an agent process calls the same function on a
batch of one. ``tests/sim/test_engine_reference.py`` and ``test_faultsim_reference.py`` keep
the receiver-by-receiver loops and check that the results are bit-identical.

Byzantine agents keep their initial states as their "true" states (they are reported with role
``byzantine`` in the trajectories). After every round a :class:`~cpih_net.sim.checks.RunMonitor`
checks safety and records the diameter.

Examples
--------
>>> from cpih_net.sim.scenario import scenario_from_dict
>>> result = simulate(scenario_from_dict({"rounds": 20, "rule": {"name": "mean"}}))
>>> result.states.shape, result.verdict
((21, 6, 2), 'unknown')
>>> result.agreement.final_diameter < 1e-3
True
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cpih_net.errors import PluginError, ScenarioError
from cpih_net.sim.adversaries import (
    AdversaryBatch,
    InitialSummary,
    Strategy,
    batch_values,
    checked_values,
    make_strategy,
)
from cpih_net.sim.checks import RunMonitor
from cpih_net.sim.distance import pair_sizes
from cpih_net.sim.faultsim import RoundFaults, delivered_values
from cpih_net.sim.network import Network, ResilienceReport, check_resilience, make_network
from cpih_net.sim.observe import observe_many, uniform_box_offsets
from cpih_net.sim.random import StreamKind, stream
from cpih_net.sim.results import SimulationResult, StepSnapshot
from cpih_net.sim.rules import UpdateRule, make_rule, step_size
from cpih_net.sim.scenario import Scenario
from cpih_net.sim.step import guarded_steps, has_memory, initial_memory

__all__ = [
    "ObservationSource",
    "ReceiverGroup",
    "RoundPlan",
    "agent_sizes",
    "byzantine_values",
    "checked_values",
    "initial_states",
    "resilience_for",
    "rule_for",
    "simulate",
    "strategy_for",
]

FloatArray = NDArray[np.float64]
_F64 = np.dtype(np.float64)


def _read_states(path: str) -> FloatArray:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"initial.path: cannot read {path}: {exc.strerror or exc}") from exc
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split("#", 1)[0].replace(",", " ").split()
        if not fields:
            continue
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise ScenarioError(
                f"initial.path: {path}:{number}: expected numbers, got {line.strip()!r}"
            ) from None
    if not rows or len({len(r) for r in rows}) != 1:
        raise ScenarioError(f"initial.path: {path}: expected one state per line, equal lengths")
    return np.array(rows, dtype=np.float64)


def initial_states(scenario: Scenario) -> FloatArray:
    """The agents' round-0 states, shape ``(agents, dim)``, drawn from the seed if random."""
    cfg, n, d = scenario.initial, scenario.agents, scenario.dim
    if cfg.distribution == "explicit":
        return np.array(cfg.states, dtype=np.float64)
    if cfg.distribution == "file":
        x = _read_states(cfg.path)
        if x.shape != (n, d):
            raise ScenarioError(
                f"initial.path: {cfg.path} has {x.shape[0]} states of dimension {x.shape[1]}, "
                f"the scenario needs {n} of dimension {d}"
            )
        return x
    rng = stream(scenario.seed, StreamKind.INITIAL, 0, 0, 0)
    if cfg.distribution == "uniform":
        return np.asarray(rng.uniform(cfg.low, cfg.high, size=(n, d)))
    center = np.array(cfg.center or [0.0] * d, dtype=np.float64)
    return np.asarray(center + cfg.scale * rng.standard_normal((n, d)))


def agent_sizes(scenario: Scenario) -> FloatArray:
    """Each agent's imprecision size (the region others build around its values)."""
    imp = scenario.imprecision
    if imp.sizes:
        return np.array(imp.sizes, dtype=np.float64)
    return np.full(scenario.agents, imp.size, dtype=np.float64)


def rule_for(scenario: Scenario) -> UpdateRule:
    """The update rule a scenario describes."""
    return make_rule(scenario.rule.name, **scenario.rule.parameters(scenario.faults))


def resilience_for(scenario: Scenario, network: Network) -> ResilienceReport:
    """The resilience report of a scenario on its network, at the depth level in force (a
    ``rule.level`` of ``cpih`` / ``cpih_self`` changes the bound, see
    :func:`~cpih_net.sim.network.check_resilience`)."""
    level = scenario.rule.parameters(scenario.faults).get("level")
    return check_resilience(network, scenario.byzantine_ids, scenario.dim,
                            declared=scenario.adversary.count, level=level)


def strategy_for(scenario: Scenario) -> Strategy:
    """The Byzantine strategy a scenario describes (one instance serves every Byzantine agent)."""
    try:
        return make_strategy(scenario.adversary.strategy, **dict(scenario.adversary.params))
    except PluginError as exc:
        raise PluginError(f"adversary.strategy: {exc}") from exc.__cause__
    except ValueError as exc:
        raise ScenarioError(f"adversary.strategy: {exc}") from exc


def simulate(
    scenario: Scenario,
    *,
    on_round: Callable[[int, FloatArray], None] | None = None,
) -> SimulationResult:
    """Run a scenario, with its ``[inject]`` faults, and return everything it produced.

    The one round loop of the simulator: ``cpih simulate``, ``cpih sweep`` and campaigns run
    it, and an agent process takes the same step (:func:`~cpih_net.sim.step.guarded_steps`
    on a batch of one). Faults are data: :class:`~cpih_net.sim.faultsim.RoundFaults` says per
    round who is down and which messages each receiver heard; a scenario without faults hears
    everything.

    Parameters
    ----------
    scenario : Scenario
    on_round : callable, optional
        Called as ``on_round(round, states)`` after every round (states of all agents).

    Returns
    -------
    SimulationResult
    """
    n, d, seed = scenario.agents, scenario.dim, scenario.seed
    imp = scenario.imprecision
    x0 = initial_states(scenario)
    byzantine = scenario.byzantine_ids
    bad = frozenset(byzantine)
    normal = np.array([i for i in range(n) if i not in bad], dtype=np.intp)
    network = make_network(scenario.network, n, x0, seed)
    resilience = resilience_for(scenario, network)
    rule = rule_for(scenario)
    strategy = strategy_for(scenario) if bad else None
    name = scenario.adversary.strategy
    sizes = agent_sizes(scenario)
    summary = InitialSummary.of(x0, bad)
    monitor = RunMonitor(
        x0[normal],
        safety_tol=scenario.checks.safety_tol,
        max_final_diameter=scenario.checks.max_final_diameter,
    )
    rounds = scenario.rounds
    history = np.empty((rounds + 1, n, d))
    history[0] = x0
    empty = np.zeros((rounds, n), dtype=bool)
    sent = np.full((rounds, n, d), np.nan)  # Byzantine values seen by normal[0]
    hoods = [network.neighbours[i] for i in range(n)]
    plan = RoundPlan.of(hoods, normal.tolist(), bad, sizes, every_link=imp.per_distance > 0)
    source = ObservationSource(plan, scenario, summary.anchor, sizes)
    faults = RoundFaults.of(scenario, plan)
    snapshot: StepSnapshot | None = None
    first = int(normal[0]) if normal.size else -1
    first_pairs = plan.pairs_of(first)
    first_senders = plan.byz_senders[first_pairs]
    # normal[0] comes first in the Byzantine batch: its values are a prefix of every round's
    assert np.array_equal(first_pairs, np.arange(first_pairs.size))
    byz_count = plan.byz_count
    # a rule with per-agent memory (has_memory): one value per agent, carried across rounds
    # (an agent down keeps its memory, as a restarted process reads it from its checkpoint)
    memory = [initial_memory(rule, i, x0[i]) for i in range(n)] if has_memory(rule) else None
    x0.flags.writeable = False  # strategies see these arrays: nobody may change them
    states = x0.copy()
    states.flags.writeable = False
    started = time.perf_counter()
    for r in range(1, rounds + 1):
        alpha = step_size(scenario.rule.alpha, scenario.rule.schedule, r)
        down = faults.begin(r)
        blocks = source.blocks(r, states)
        heard = faults.heard(r, down)
        if byz_count:
            assert strategy is not None
            keep = faults.live_pairs(down)
            if keep is None or keep.size:
                batch = plan.batch(blocks, round_=r, seed=seed, states=states, x0=x0, bad=bad,
                                   sizes=sizes, kind=imp.kind, rule=rule, alpha=alpha,
                                   initial=summary, keep=keep,
                                   per_distance=imp.per_distance)
                lies, finite = delivered_values(strategy, batch, name)
                if keep is not None:
                    full = np.zeros((byz_count, d))
                    full[keep] = lies
                    lies = full
                    if finite is not None:
                        every = np.ones(byz_count, dtype=bool)
                        every[keep] = finite
                        finite = every
                plan.fill(blocks, lies)
                if finite is not None:  # non-finite values are dropped, as malformed messages
                    heard = faults.drop_pairs(heard, ~finite)
                if first not in down:
                    own = lies[: first_pairs.size]
                    if finite is not None:
                        own = np.where(finite[: first_pairs.size, None], own, np.nan)
                    sent[r - 1, first_senders] = own
        if snapshot is None and normal.size and first not in down:
            g, b = plan.where[first]
            snapshot = StepSnapshot(round=r, agent=first, neighbours=hoods[first],
                                    values=blocks[g][b].copy(), sizes=sizes[list(hoods[first])],
                                    kind=imp.kind, true_states=states.copy())
        new = history[r]
        new[...] = states
        done = empty[r - 1]
        for g, (group, values) in enumerate(zip(plan.groups, blocks, strict=True)):
            live = faults.live_rows(g, down)
            if live is None:
                receivers, vals, idx = group.receivers, values, group.self_index
                size, mask = group.sizes, None if heard is None else heard[g]
                ids = group.hood
            elif live.size:
                receivers, vals, idx = group.receivers[live], values[live], group.self_index[live]
                size, mask = group.sizes[live], None if heard is None else heard[g][live]
                ids = group.hood[live]
            else:
                continue
            rows = None if memory is None else [memory[i] for i in receivers.tolist()]
            steps = guarded_steps(rule, states[receivers], vals, idx, sizes=size,
                                  kind=imp.kind, alpha=alpha, heard=mask, memory=rows,
                                  per_distance=imp.per_distance, senders=ids)
            new[receivers] = steps.states
            done[receivers] = steps.empty
            if memory is not None and steps.memory is not None:
                for i, m in zip(receivers.tolist(), steps.memory, strict=True):
                    memory[i] = m
            faults.stepped(mask, steps.starved, group.hood.shape[1])
        states = new.view()
        states.flags.writeable = False
        monitor.record(r, states[normal], int(np.count_nonzero(done)))
        faults.end(r, down)
        if on_round is not None:
            on_round(r, states)
    elapsed = time.perf_counter() - started
    return SimulationResult(
        scenario=scenario,
        states=history,
        byzantine=byzantine,
        network=network,
        resilience=resilience,
        safety=monitor.safety(),
        agreement=monitor.agreement(),
        empty=empty,
        elapsed=elapsed,
        snapshot=snapshot,
        sent=sent if bad else None,
        faults=faults.specs,
        events=tuple(faults.events),
        counts=faults.totals(),
    )


@dataclass(frozen=True, eq=False)
class ReceiverGroup:
    """Normal receivers whose neighbourhoods have one size: one ``guarded_steps`` call a round.

    Attributes
    ----------
    receivers : ndarray of int, shape (B,)
    hood : ndarray of int, shape (B, m)
        Each receiver's neighbourhood, in neighbourhood order.
    self_index : ndarray of int, shape (B,)
        Each receiver's row in its neighbourhood.
    sizes : ndarray, shape (B, m)
        The imprecision size of each neighbour.
    noisy : ndarray of int
        Flat rows (of ``B * m``) observed from a normal sender with a positive size: the
        observations in :attr:`pairs` of the round's observation batch, in order.
    pairs : slice
    byz : ndarray of int
        Flat rows of Byzantine neighbours.
    byz_pairs : ndarray of int
        Their pairs in the round's Byzantine batch, in the order of :attr:`byz`.
    byz_whole : bool
        Whether :attr:`byz_pairs` is the whole batch in order (a single group).
    """

    receivers: NDArray[np.intp]
    hood: NDArray[np.intp]
    self_index: NDArray[np.intp]
    sizes: FloatArray
    noisy: NDArray[np.intp]
    pairs: slice
    byz: NDArray[np.intp]
    byz_pairs: NDArray[np.intp]
    byz_whole: bool = False


@dataclass(frozen=True, eq=False)
class RoundPlan:
    """Where every value of a round goes, for a fixed topology (built once per run).

    The normal receivers are grouped by neighbourhood size (:class:`ReceiverGroup`); a
    round's values are one ``(B, m, d)`` array per group. Observations of normal senders
    are one batch of pairs (:attr:`senders`, :attr:`receivers`); Byzantine values are one
    batch of pairs (:attr:`byz_senders`, :attr:`byz_receivers`) in the order the simulator
    always asked for them: receivers in id order, each one's neighbours in neighbourhood order.
    """

    groups: tuple[ReceiverGroup, ...]
    senders: NDArray[np.intp]
    receivers: NDArray[np.intp]
    byz_senders: NDArray[np.intp]
    byz_receivers: NDArray[np.intp]
    byz_hoods: tuple[tuple[int, ...], ...]
    where: dict[int, tuple[int, int]]

    @classmethod
    def of(cls, hoods: Sequence[tuple[int, ...]], normal: Sequence[int], bad: frozenset[int],
           sizes: FloatArray, *, every_link: bool = False) -> RoundPlan:
        """The plan for receivers ``normal`` with neighbourhoods ``hoods`` (indexed by id);
        with ``every_link``, every normal sender is observed, whatever its size (the
        distance-dependent model)."""
        by_size: dict[int, list[int]] = {}
        for i in normal:
            by_size.setdefault(len(hoods[i]), []).append(i)
        byz_at: dict[tuple[int, int], int] = {}
        byz_s: list[int] = []
        byz_r: list[int] = []
        byz_h: list[tuple[int, ...]] = []
        for i in normal:
            for j in hoods[i]:
                if j in bad:
                    byz_at[(i, j)] = len(byz_s)
                    byz_s.append(j)
                    byz_r.append(i)
                    byz_h.append(hoods[i])
        groups = []
        senders: list[int] = []
        receivers: list[int] = []
        where: dict[int, tuple[int, int]] = {}
        for g, (m, members) in enumerate(by_size.items()):
            start = len(senders)
            noisy: list[int] = []
            byz: list[int] = []
            byz_pairs: list[int] = []
            for b, i in enumerate(members):
                where[i] = (g, b)
                for k, j in enumerate(hoods[i]):
                    if j in bad:
                        byz.append(b * m + k)
                        byz_pairs.append(byz_at[(i, j)])
                    elif j != i and (every_link or sizes[j] != 0):
                        noisy.append(b * m + k)
                        senders.append(j)
                        receivers.append(i)
            hood = np.array([hoods[i] for i in members], dtype=np.intp).reshape(len(members), m)
            groups.append(ReceiverGroup(
                receivers=np.array(members, dtype=np.intp), hood=hood,
                self_index=np.array([hoods[i].index(i) for i in members], dtype=np.intp),
                sizes=np.asarray(sizes[hood], dtype=np.float64),
                noisy=np.array(noisy, dtype=np.intp), pairs=slice(start, len(senders)),
                byz=np.array(byz, dtype=np.intp), byz_pairs=np.array(byz_pairs, dtype=np.intp)))
        groups = [replace(g, byz_whole=bool(np.array_equal(g.byz_pairs, np.arange(len(byz_s)))))
                  for g in groups]
        return cls(groups=tuple(groups), senders=np.array(senders, dtype=np.intp),
                   receivers=np.array(receivers, dtype=np.intp),
                   byz_senders=np.array(byz_s, dtype=np.intp),
                   byz_receivers=np.array(byz_r, dtype=np.intp), byz_hoods=tuple(byz_h),
                   where=where)

    @property
    def byz_count(self) -> int:
        """How many Byzantine values a round needs."""
        return int(self.byz_senders.size)

    def pairs_of(self, receiver: int) -> NDArray[np.intp]:
        """The Byzantine batch's pairs of ``receiver``."""
        return np.flatnonzero(self.byz_receivers == receiver)

    def assemble(self, states: FloatArray, seen: FloatArray) -> list[FloatArray]:
        """The round's values before the Byzantine ones: one ``(B, m, d)`` array per group.

        Normal neighbours' rows with a positive size are the observations ``seen``, row for
        row of the observation batch; the others are true states (own rows exact), the
        Byzantine rows NaN.
        """
        d = states.shape[1]
        blocks = []
        for group in self.groups:
            values = states[group.hood]
            flat = values.reshape(-1, d)
            if group.noisy.size:
                flat[group.noisy] = seen[group.pairs]
            if group.byz.size:
                flat[group.byz] = np.nan
            blocks.append(values)
        return blocks

    def observed(self, blocks: list[FloatArray]) -> Callable[[int], FloatArray]:
        """``observed(receiver)``: that receiver's row of ``blocks``."""
        where = self.where

        def of(receiver: int) -> FloatArray:
            g, b = where[receiver]
            return blocks[g][b]

        return of

    def batch(self, blocks: list[FloatArray], *, round_: int, seed: int, states: FloatArray,
              x0: FloatArray, bad: frozenset[int], sizes: FloatArray, kind: str,
              rule: UpdateRule, alpha: float, initial: InitialSummary,
              keep: NDArray[np.intp] | None = None, per_distance: float = 0.0) -> AdversaryBatch:
        """The round's Byzantine batch (only the pairs ``keep``, when given), whose
        strategies observe ``blocks`` as assembled (Byzantine rows NaN)."""
        senders, receivers, hoods = self.byz_senders, self.byz_receivers, self.byz_hoods
        if keep is not None:
            senders, receivers = senders[keep], receivers[keep]
            hoods = tuple(hoods[k] for k in keep.tolist())
        return AdversaryBatch(
            round=round_, seed=seed, states=states, initial_states=x0, byzantine=bad,
            senders=senders, receivers=receivers, neighbours=hoods, sizes=sizes, kind=kind,
            observed=self.observed(blocks), rule=rule, alpha=alpha, initial=initial,
            per_distance=per_distance)

    def fill(self, blocks: list[FloatArray], lies: FloatArray) -> None:
        """Write the Byzantine values ``lies`` (one per pair of the batch) into ``blocks``."""
        for group, values in zip(self.groups, blocks, strict=True):
            if group.byz.size:
                values.reshape(-1, values.shape[2])[group.byz] = (
                    lies if group.byz_whole else lies[group.byz_pairs])


class ObservationSource:
    """A round's values before the Byzantine ones, for a :class:`RoundPlan`: one
    ``(B, m, d)`` array per group (own rows exact, Byzantine rows NaN).

    The paper's model (``uniform`` in a ``box``) draws its offsets ahead for blocks of rounds
    (:func:`~cpih_net.sim.observe.uniform_box_offsets`), spread over each group's rows with
    ``-0.0`` on the exact rows (``x + -0.0`` is ``x`` for every ``x``) and NaN on the
    Byzantine ones, so a round costs one gather and one addition per group. The other models
    go through :func:`~cpih_net.sim.observe.observe_many` every round. Both give exactly
    :func:`~cpih_net.sim.observe.observe`'s values.
    """

    #: pairs per block of drawn offsets: where the vectorised draw is cheapest per pair
    PAIRS_PER_BLOCK = 6144

    def __init__(self, plan: RoundPlan, scenario: Scenario, anchor: FloatArray,
                 sizes: FloatArray) -> None:
        imp = scenario.imprecision
        self.plan = plan
        self.model, self.kind, self.sigma = imp.model, imp.kind, imp.sigma
        self.seed, self.dim = scenario.seed, scenario.dim
        self.last = scenario.rounds
        self.anchor = anchor
        self.pair_sizes = sizes[plan.senders]
        self.per_distance = imp.per_distance
        self.blocked = self.model == "uniform" and self.kind == "box" and not self.per_distance
        rows = max(plan.senders.size, sum(g.hood.size for g in plan.groups), 1)
        self.block = max(1, min(256, self.PAIRS_PER_BLOCK // rows))
        self._first = 0
        self._dense: list[FloatArray] = []

    def _draw(self, first: int) -> None:
        # never past the run's last round (a short run draws no more than it needs)
        rounds = np.arange(first, max(min(first + self.block, self.last + 1), first + 1),
                           dtype=np.int64)
        plan, d = self.plan, self.dim
        offsets = uniform_box_offsets(self.seed, rounds, plan.senders, plan.receivers,
                                      self.pair_sizes, d)
        self._first = first
        self._dense = []
        for group in plan.groups:
            dense = np.full((rounds.size, group.hood.size, d), -0.0)
            dense[:, group.noisy] = offsets[:, group.pairs]
            dense[:, group.byz] = np.nan
            self._dense.append(dense.reshape(rounds.size, *group.hood.shape, d))

    def blocks(self, round_: int, states: FloatArray) -> list[FloatArray]:
        """This round's values of every group, before the Byzantine ones (fresh arrays)."""
        plan = self.plan
        if self.blocked:
            t = round_ - self._first
            if not self._dense or not 0 <= t < self._dense[0].shape[0]:
                self._draw(round_)
                t = 0
            return [states[g.hood] + dense[t]
                    for g, dense in zip(plan.groups, self._dense, strict=True)]
        sizes = self.pair_sizes
        if self.per_distance:  # the true error bound of each link this round
            sizes = pair_sizes(self.kind, sizes, self.per_distance, states[plan.senders],
                               states[plan.receivers])
        seen = observe_many(self.model, self.seed, round_, plan.senders, plan.receivers,
                            states[plan.senders], kind=self.kind, sizes=sizes,
                            anchor=self.anchor, sigma=self.sigma)
        return plan.assemble(states, seen)


def byzantine_values(strategy: Strategy, rows: Sequence[int], *, round_: int, receiver: int,
                     hood: tuple[int, ...], seed: int, states: FloatArray, x0: FloatArray,
                     bad: frozenset[int], sizes: FloatArray, kind: str, values: FloatArray,
                     rule: UpdateRule, alpha: float, initial: InitialSummary) -> list[object]:
    """What each Byzantine neighbour in ``rows`` of ``hood`` tells ``receiver`` this round.

    Every strategy sees the same snapshot of the receiver's observations (``values``, with the
    Byzantine rows still unset); the raw values are returned unchecked, for the caller's policy.
    """
    observed = values.copy()
    batch = AdversaryBatch(
        round=round_, seed=seed, states=states, initial_states=x0, byzantine=bad,
        senders=np.array([hood[k] for k in rows], dtype=np.intp),
        receivers=np.full(len(rows), receiver, dtype=np.intp),
        neighbours=[hood] * len(rows), sizes=sizes, kind=kind,
        observed=lambda _receiver: observed, rule=rule, alpha=alpha, initial=initial)
    return list(batch_values(strategy, batch))
