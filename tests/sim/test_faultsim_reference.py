"""The fault-aware simulator against the per-receiver loop it had before batching."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import pytest

from cpih_net.sim.adversaries import AdversaryContext, InitialSummary
from cpih_net.sim.engine import agent_sizes, initial_states, rule_for, strategy_for
from cpih_net.sim.faults import down_agents, link_fate, resolve_schedule
from cpih_net.sim.faultsim import simulate_faulty
from cpih_net.sim.network import make_network
from cpih_net.sim.observe import observe
from cpih_net.sim.rules import step_size
from cpih_net.sim.scenario import Scenario, scenario_from_dict
from cpih_net.sim.step import guarded_step


def _reference(s: Scenario) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    n, d, seed = s.agents, s.dim, s.seed
    imp = s.imprecision
    x0 = initial_states(s)
    bad = frozenset(s.byzantine_ids)
    normal = [i for i in range(n) if i not in bad]
    summary = InitialSummary.of(x0, bad)
    faults = resolve_schedule(s.inject, seed=seed, agents=n, rounds=s.rounds)
    network = make_network(s.network, n, x0, seed)
    rule = rule_for(s)
    strategy = strategy_for(s) if bad else None
    sizes = agent_sizes(s)
    anchor = x0[normal].mean(axis=0)
    history = np.empty((s.rounds + 1, n, d))
    history[0] = x0
    empty = np.zeros((s.rounds, n), dtype=bool)
    hoods = [network.neighbours[i] for i in range(n)]
    states = x0.copy()
    counts: Counter[str] = Counter()
    outage = {f.start for f in faults if f.kind == "router_restart"}
    for r in range(1, s.rounds + 1):
        alpha = step_size(s.rule.alpha, s.rule.schedule, r)
        down = down_agents(faults, r)
        counts["agent_rounds_down"] += len(down)
        new = states.copy()
        for i in normal:
            if i in down:
                continue
            hood = hoods[i]
            values = np.empty((len(hood), d))
            heard = np.ones(len(hood), dtype=bool)
            byz_rows = []
            for k, j in enumerate(hood):
                if j == i:
                    values[k] = states[i]
                    continue
                if j in bad:
                    values[k] = np.nan
                    byz_rows.append(k)
                else:
                    values[k] = observe(imp.model, seed, r, j, i, states[j], kind=imp.kind,
                                        size=float(sizes[j]), anchor=anchor, sigma=imp.sigma)
                if j in down or r in outage:
                    heard[k] = False
                    continue
                fate = link_fate(faults, seed, r, j, i)
                counts.update(f"messages_{c}" for c in fate.causes)
                if not fate.delivered_in_round:
                    heard[k] = False
            if byz_rows:
                assert strategy is not None
                observed = values.copy()
                for k in byz_rows:
                    lie = strategy.value(AdversaryContext(
                        round=r, sender=hood[k], receiver=i, seed=seed, states=states,
                        initial_states=x0, byzantine=bad, neighbours=hood, sizes=sizes,
                        kind=imp.kind, observed=observed, rule=rule, alpha=alpha,
                        initial=summary))
                    v = np.asarray(lie, dtype=np.float64).reshape(-1)
                    assert v.shape == (d,) and np.all(np.isfinite(v))
                    values[k] = v
            keep = np.flatnonzero(heard)
            sub = [hood[k] for k in keep]
            outcome, starved = guarded_step(
                rule, states[i], values[keep], sub.index(i), sizes=sizes[sub], kind=imp.kind,
                alpha=alpha, neighbourhood=len(hood), dim=d)
            counts["starved_agent_rounds"] += int(starved)
            counts["silent_links"] += len(hood) - len(sub)
            new[i] = outcome.state
            empty[r - 1, i] = outcome.empty
        states = new
        history[r] = states
    return history, empty, dict(counts)


class Split:
    """A plug-in that tells even receivers one thing in odd rounds and the rest another (a
    plug-in returning garbage fails the run instead: tests/sim/test_verdicts.py)."""

    def value(self, ctx: AdversaryContext) -> Any:
        if ctx.round % 2 and ctx.receiver % 2 == 0:
            return [-3.0] * ctx.dim
        return ctx.states[ctx.receiver] + 1.0


FAULTS: list[dict[str, Any]] = [
    {"kind": "crash", "targets": [2], "start": 2, "stop": 5},
    {"kind": "pause", "targets": [6], "start": 3, "stop": 4},
    {"kind": "drop", "p": 0.3},
    {"kind": "router_restart", "start": 4},
]


@pytest.mark.parametrize(("strategy", "model", "topology"), [
    ("equivocate", "uniform", "complete"), ("random", "gaussian", "ring"),
    ("tests.sim.test_faultsim_reference:Split", "uniform", "complete"),
    ("omniscient", "worst_case", "complete"),
])
def test_faulty_simulator_matches_the_per_receiver_loop(strategy: str, model: str,
                                                        topology: str) -> None:
    s = scenario_from_dict({"rounds": 6, "agents": 8, "seed": 5,
                            "network": {"topology": topology, "k": 6},
                            "imprecision": {"size": 0.4, "model": model},
                            "rule": {"name": "cpih" if strategy == "omniscient" else "wmsr"},
                            "adversary": {"count": 2, "strategy": strategy},
                            "inject": {"faults": FAULTS}})
    run = simulate_faulty(s)
    states, empty, counts = _reference(s)
    np.testing.assert_array_equal(run.result.states, states)
    np.testing.assert_array_equal(run.result.empty, empty)
    for key in ("agent_rounds_down", "starved_agent_rounds", "silent_links",
                "messages_drop"):
        assert run.counts.get(key, 0) == counts.get(key, 0), key
