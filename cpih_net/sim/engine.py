"""The round loop of the in-process simulator.

One round ``r = 1, 2, ...`` for every normal agent ``i`` (all agents move simultaneously, from
the states at the start of the round):

1. every neighbour ``j`` yields the value ``i`` sees: a normal ``j`` through
   :func:`~cpih_net.sim.observe.observe` keyed ``(r, j, i)``, a Byzantine ``j`` through its
   strategy, which may answer each receiver differently;
2. :func:`~cpih_net.sim.step.agent_step` builds the regions and applies the rule.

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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cpih_net.errors import ScenarioError
from cpih_net.sim.adversaries import AdversaryContext, InitialSummary, Strategy, make_strategy
from cpih_net.sim.checks import RunMonitor
from cpih_net.sim.network import check_resilience, make_network
from cpih_net.sim.observe import observe_many
from cpih_net.sim.random import StreamKind, stream
from cpih_net.sim.results import SimulationResult, StepSnapshot
from cpih_net.sim.rules import UpdateRule, make_rule, step_size
from cpih_net.sim.scenario import Scenario
from cpih_net.sim.step import agent_step

__all__ = ["agent_sizes", "initial_states", "rule_for", "simulate", "strategy_for"]

FloatArray = NDArray[np.float64]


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
    r = scenario.rule
    params: dict[str, object] = {}
    if r.name in ("cpih", "cpih_self"):
        params = {"safe_point": r.safe_point, "level": r.level}
    elif r.name == "centerpoint":
        params = {"safe_point": r.safe_point}
    elif r.name == "vaidya_garg":
        params = {"f": scenario.faults, "safe_point": r.safe_point}
    elif r.name == "wmsr":
        params = {"f": scenario.faults}
    return make_rule(r.name, **params)


def strategy_for(scenario: Scenario) -> Strategy:
    """The Byzantine strategy a scenario describes (one instance serves every Byzantine agent)."""
    try:
        return make_strategy(scenario.adversary.strategy, **dict(scenario.adversary.params))
    except ValueError as exc:
        raise ScenarioError(f"adversary.strategy: {exc}") from exc


def simulate(
    scenario: Scenario,
    *,
    on_round: Callable[[int, FloatArray], None] | None = None,
) -> SimulationResult:
    """Run a scenario and return everything it produced.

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
    normal = [i for i in range(n) if i not in bad]
    network = make_network(scenario.network, n, x0, seed)
    resilience = check_resilience(network, byzantine, d, declared=scenario.adversary.count)
    rule = rule_for(scenario)
    strategy = strategy_for(scenario) if bad else None
    sizes = agent_sizes(scenario)
    summary = InitialSummary.of(x0, bad)
    anchor = summary.anchor
    monitor = RunMonitor(
        x0[normal],
        safety_tol=scenario.checks.safety_tol,
        max_final_diameter=scenario.checks.max_final_diameter,
    )
    history = np.empty((scenario.rounds + 1, n, d))
    history[0] = x0
    empty = np.zeros((scenario.rounds, n), dtype=bool)
    sent = np.full((scenario.rounds, n, d), np.nan)  # Byzantine values seen by normal[0]
    hoods = [network.neighbours[i] for i in range(n)]
    hood_sizes = [sizes[list(h)] for h in hoods]
    snapshot: StepSnapshot | None = None
    plan = _Plan.of(hoods, normal, bad)
    x0.flags.writeable = False  # strategies see these arrays: nobody may change them
    states = x0.copy()
    states.flags.writeable = False
    started = time.perf_counter()
    for r in range(1, scenario.rounds + 1):
        alpha = step_size(scenario.rule.alpha, scenario.rule.schedule, r)
        new = states.copy()
        # every normal sender's observation by every normal receiver, in one batch
        seen = observe_many(imp.model, seed, r, plan.senders, plan.receivers,
                            states[plan.senders], kind=imp.kind, sizes=sizes[plan.senders],
                            anchor=anchor, sigma=imp.sigma)
        for i in normal:
            hood = hoods[i]
            values = np.empty((len(hood), d))
            values[plan.own_row[i]] = states[i]
            values[plan.byz_rows[i]] = np.nan
            values[plan.normal_rows[i]] = seen[plan.slices[i]]
            byz_rows = plan.byz_rows[i]
            if byz_rows:
                assert strategy is not None
                lies = byzantine_values(strategy, byz_rows, round_=r, receiver=i, hood=hood,
                                        seed=seed, states=states, x0=x0, bad=bad, sizes=sizes,
                                        kind=imp.kind, values=values, rule=rule, alpha=alpha,
                                        initial=summary)
                for k, lie in zip(byz_rows, lies, strict=True):
                    values[k] = _checked(lie, d, scenario.adversary.strategy)
                    if i == normal[0]:
                        sent[r - 1, hood[k]] = values[k]
            outcome = agent_step(rule, states[i], values, plan.own_row[i], sizes=hood_sizes[i],
                                 kind=imp.kind, alpha=alpha)
            new[i] = outcome.state
            empty[r - 1, i] = outcome.empty
            if snapshot is None:
                snapshot = StepSnapshot(round=r, agent=i, neighbours=hood, values=values.copy(),
                                        sizes=hood_sizes[i].copy(), kind=imp.kind,
                                        true_states=states.copy())
        new.flags.writeable = False
        states = new
        history[r] = states
        monitor.record(r, states[normal], int(np.count_nonzero(empty[r - 1])))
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
    )


@dataclass(frozen=True)
class _Plan:
    """Where each normal receiver's observations sit in a round's batch (fixed topology)."""

    senders: NDArray[np.int64]
    receivers: NDArray[np.int64]
    slices: dict[int, slice]
    own_row: dict[int, int]
    normal_rows: dict[int, list[int]]
    byz_rows: dict[int, list[int]]

    @classmethod
    def of(cls, hoods: list[tuple[int, ...]], normal: list[int], bad: frozenset[int]) -> _Plan:
        senders: list[int] = []
        receivers: list[int] = []
        slices, own_row, normal_rows, byz_rows = {}, {}, {}, {}
        for i in normal:
            hood = hoods[i]
            rows = [k for k, j in enumerate(hood) if j != i and j not in bad]
            start = len(senders)
            senders.extend(hood[k] for k in rows)
            receivers.extend(i for _ in rows)
            slices[i] = slice(start, len(senders))
            own_row[i] = hood.index(i)
            normal_rows[i] = rows
            byz_rows[i] = [k for k, j in enumerate(hood) if j in bad]
        return cls(np.array(senders, dtype=np.int64), np.array(receivers, dtype=np.int64),
                   slices, own_row, normal_rows, byz_rows)


def byzantine_values(strategy: Strategy, rows: Sequence[int], *, round_: int, receiver: int,
                     hood: tuple[int, ...], seed: int, states: FloatArray, x0: FloatArray,
                     bad: frozenset[int], sizes: FloatArray, kind: str, values: FloatArray,
                     rule: UpdateRule, alpha: float, initial: InitialSummary) -> list[object]:
    """What each Byzantine neighbour in ``rows`` of ``hood`` tells ``receiver`` this round.

    Every strategy sees the same snapshot of the receiver's observations (``values``, with the
    Byzantine rows still unset); the raw values are returned unchecked, for the caller's policy.
    """
    observed = values.copy()
    return [strategy.value(AdversaryContext(
        round=round_, sender=hood[k], receiver=receiver, seed=seed, states=states,
        initial_states=x0, byzantine=bad, neighbours=hood, sizes=sizes, kind=kind,
        observed=observed, rule=rule, alpha=alpha, initial=initial)) for k in rows]


def _checked(value: object, d: int, name: str) -> FloatArray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.shape != (d,) or not np.isfinite(v).all():
        raise ScenarioError(
            f"adversary.strategy: {name!r} returned {value!r}, expected {d} finite numbers"
        )
    return v
