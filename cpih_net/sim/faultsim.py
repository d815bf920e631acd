"""The in-process simulator with the scenario's ``[inject]`` faults applied.

The same round as :func:`cpih_net.sim.engine.simulate`, except that

* a crashed or paused agent (:func:`~cpih_net.sim.faults.down_agents`) neither sends nor
  updates in that round (its state stays what it was: a restarted agent rejoins with the state
  it had checkpointed);
* each message's fate comes from :func:`~cpih_net.sim.faults.link_fate`, exactly as in the
  agent process that sends it: a dropped, corrupted or reordered message is not heard in its
  round (a corrupted one is rejected by the receiver, a reordered one arrives a round late
  and is rejected as a replay); delays, jitter, duplicates and slowness under the round
  deadline change nothing the update sees;
* a normal agent updates over the neighbours it heard through
  :func:`~cpih_net.sim.faults.guarded_step` (CPIH keeps the level of its full neighbourhood
  and stays put when it heard fewer regions than that level);
* a ``router_restart`` loses every message of its first round.

With no faults the result equals ``simulate(scenario)``.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cpih_net.sim.adversaries import InitialSummary, strategy_values
from cpih_net.sim.checks import RunMonitor
from cpih_net.sim.engine import (
    ObservationSource,
    RoundPlan,
    agent_sizes,
    initial_states,
    resilience_for,
    rule_for,
    strategy_for,
)
from cpih_net.sim.faults import (
    FaultSpec,
    down_agents,
    guarded_step,
    link_fate,
    resolve_schedule,
)
from cpih_net.sim.network import make_network
from cpih_net.sim.results import SimulationResult
from cpih_net.sim.rules import step_size
from cpih_net.sim.rules_memory import AgentMemory, MemoryRule, guarded_memory_step
from cpih_net.sim.scenario import Scenario

__all__ = ["FaultyResult", "simulate_faulty"]


@dataclass(frozen=True, eq=False)
class FaultyResult:
    """A simulated run under faults.

    Attributes
    ----------
    result : SimulationResult
        States, checks and verdict, as :func:`~cpih_net.sim.engine.simulate` gives them.
    faults : tuple of FaultSpec
        The resolved schedule (explicit and random faults).
    events : tuple of dict
        The history: one entry per fault per round it was active, with what it hit.
    counts : dict of str to int
        Totals: messages hit per fault kind, agent-rounds down, starved agent-rounds.
    """

    result: SimulationResult
    faults: tuple[FaultSpec, ...]
    events: tuple[dict[str, Any], ...] = ()
    counts: dict[str, int] = field(default_factory=dict)


def simulate_faulty(scenario: Scenario) -> FaultyResult:
    """Run ``scenario`` in-process with its faults; see the module docstring."""
    n, d, seed = scenario.agents, scenario.dim, scenario.seed
    imp = scenario.imprecision
    x0 = initial_states(scenario)
    byzantine = scenario.byzantine_ids
    bad = frozenset(byzantine)
    normal = [i for i in range(n) if i not in bad]
    summary = InitialSummary.of(x0, bad)
    faults = resolve_schedule(scenario.inject, seed=seed, agents=n, rounds=scenario.rounds)
    network = make_network(scenario.network, n, x0, seed)
    resilience = resilience_for(scenario, network)
    rule = rule_for(scenario)
    strategy = strategy_for(scenario) if bad else None
    sizes = agent_sizes(scenario)
    monitor = RunMonitor(x0[normal], safety_tol=scenario.checks.safety_tol,
                         max_final_diameter=scenario.checks.max_final_diameter)
    history = np.empty((scenario.rounds + 1, n, d))
    history[0] = x0
    empty = np.zeros((scenario.rounds, n), dtype=bool)
    hoods = [network.neighbours[i] for i in range(n)]
    plan = RoundPlan.of(hoods, normal, bad, sizes)
    source = ObservationSource(plan, scenario, summary.anchor, sizes)
    states = x0.copy()
    counts: Counter[str] = Counter()
    events: list[dict[str, Any]] = []
    outage = {s.start for s in faults if s.kind == "router_restart"}
    memories: dict[int, AgentMemory | None] = {}  # a memory rule's memory per normal agent
    started = time.perf_counter()
    for r in range(1, scenario.rounds + 1):
        alpha = step_size(scenario.rule.alpha, scenario.rule.schedule, r)
        down = down_agents(faults, r)
        hit: Counter[str] = Counter()
        counts["agent_rounds_down"] += len(down)
        new = states.copy()
        # every normal receiver's observations (true states, own state exact, Byzantine NaN)
        blocks = source.blocks(r, states)
        if plan.byz_count:
            assert strategy is not None
            # every live receiver's Byzantine values, in one batch over the same snapshot
            keep = np.flatnonzero([i not in down for i in plan.byz_receivers.tolist()])
            if keep.size:
                batch = plan.batch(blocks, round_=r, seed=seed, states=states, x0=x0, bad=bad,
                                   sizes=sizes, kind=imp.kind, rule=rule, alpha=alpha,
                                   initial=summary, keep=keep)
                # a strategy that raises or returns garbage fails the run (PluginError), as in
                # simulate() and in a Byzantine agent process: it did not run as configured
                lies = strategy_values(strategy, batch, scenario.adversary.strategy)
                full = np.zeros((plan.byz_count, d))
                full[keep] = lies
                plan.fill(blocks, full)
        for i in normal:
            if i in down:
                continue
            hood = hoods[i]
            g, b = plan.where[i]
            values = blocks[g][b]
            heard = np.ones(len(hood), dtype=bool)
            for k, j in enumerate(hood):
                if j == i:
                    continue
                if j in down or r in outage:
                    heard[k] = False
                    continue
                fate = link_fate(faults, seed, r, j, i)
                hit.update(fate.causes)
                if not fate.delivered_in_round:
                    heard[k] = False
            keep_rows = np.flatnonzero(heard)
            sub = [hood[k] for k in keep_rows]
            if isinstance(rule, MemoryRule):
                new[i], starved, memories[i] = guarded_memory_step(
                    rule, memories.get(i), states[i], values[keep_rows], sub.index(i),
                    sizes=sizes[sub], kind=imp.kind, alpha=alpha, neighbourhood=len(hood),
                    dim=d, senders=sub)
                counts["starved_agent_rounds"] += int(starved)
                counts["silent_links"] += len(hood) - len(sub)
                continue
            outcome, starved = guarded_step(
                rule, states[i], values[keep_rows], sub.index(i), sizes=sizes[sub],
                kind=imp.kind, alpha=alpha, neighbourhood=len(hood), dim=d)
            counts["starved_agent_rounds"] += int(starved)
            counts["silent_links"] += len(hood) - len(sub)
            new[i] = outcome.state
            empty[r - 1, i] = outcome.empty
        states = new
        history[r] = states
        monitor.record(r, states[normal], int(np.count_nonzero(empty[r - 1])))
        for spec in faults:
            if spec.active(r) or (spec.kind in ("router_restart", "orchestrator_crash")
                                  and spec.start == r):
                events.append({"round": r, "fault": spec.describe(), "kind": spec.kind,
                               "down": sorted(down) if spec.kind in ("crash", "pause") else [],
                               "messages_hit": int(hit.get(spec.kind, 0))})
        for kind, value in hit.items():
            counts[f"messages_{kind}"] += value
    result = SimulationResult(
        scenario=scenario, states=history, byzantine=byzantine, network=network,
        resilience=resilience, safety=monitor.safety(), agreement=monitor.agreement(),
        empty=empty, elapsed=time.perf_counter() - started)
    return FaultyResult(result, faults, tuple(events), dict(counts))
