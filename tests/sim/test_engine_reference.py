"""The engine's batched round loop against the straightforward loop it replaced.

``_reference`` is the engine's round loop as it was before batching (one receiver at a time,
one ``strategy.value`` call per Byzantine pair, ``agent_step`` per agent): the batched engine
must give bit-identical results for every rule, strategy, observation model and topology.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cpih_net.sim.adversaries import AdversaryContext, InitialSummary, _checked
from cpih_net.sim.checks import RunMonitor
from cpih_net.sim.engine import (
    agent_sizes,
    initial_states,
    rule_for,
    simulate,
    strategy_for,
)
from cpih_net.sim.network import make_network
from cpih_net.sim.observe import observe_many
from cpih_net.sim.rules import step_size
from cpih_net.sim.scenario import Scenario, load_scenario, with_overrides
from cpih_net.sim.step import agent_step

from .conftest import scenario


def _reference(s: Scenario) -> dict[str, Any]:
    """The pre-batching engine loop, kept verbatim in substance."""
    n, d, seed = s.agents, s.dim, s.seed
    imp = s.imprecision
    x0 = initial_states(s)
    bad = frozenset(s.byzantine_ids)
    normal = [i for i in range(n) if i not in bad]
    network = make_network(s.network, n, x0, seed)
    rule = rule_for(s)
    strategy = strategy_for(s) if bad else None
    sizes = agent_sizes(s)
    summary = InitialSummary.of(x0, bad)
    monitor = RunMonitor(x0[normal], safety_tol=s.checks.safety_tol,
                         max_final_diameter=s.checks.max_final_diameter)
    history = np.empty((s.rounds + 1, n, d))
    history[0] = x0
    empty = np.zeros((s.rounds, n), dtype=bool)
    sent = np.full((s.rounds, n, d), np.nan)
    hoods = [network.neighbours[i] for i in range(n)]
    snapshot = None
    senders, receivers, slices = [], [], {}
    for i in normal:
        rows = [k for k, j in enumerate(hoods[i]) if j != i and j not in bad]
        start = len(senders)
        senders.extend(hoods[i][k] for k in rows)
        receivers.extend(i for _ in rows)
        slices[i] = (slice(start, len(senders)), rows)
    x0.flags.writeable = False
    states = x0.copy()
    states.flags.writeable = False
    for r in range(1, s.rounds + 1):
        alpha = step_size(s.rule.alpha, s.rule.schedule, r)
        new = states.copy()
        seen = observe_many(imp.model, seed, r, senders, receivers, states[senders],
                            kind=imp.kind, sizes=sizes[senders], anchor=summary.anchor,
                            sigma=imp.sigma)
        for i in normal:
            hood = hoods[i]
            own = hood.index(i)
            part, rows = slices[i]
            values = np.empty((len(hood), d))
            values[own] = states[i]
            byz_rows = [k for k, j in enumerate(hood) if j in bad]
            values[byz_rows] = np.nan
            values[rows] = seen[part]
            if byz_rows:
                assert strategy is not None
                observed = values.copy()
                lies = [strategy.value(AdversaryContext(
                    round=r, sender=hood[k], receiver=i, seed=seed, states=states,
                    initial_states=x0, byzantine=bad, neighbours=hood, sizes=sizes,
                    kind=imp.kind, observed=observed, rule=rule, alpha=alpha, initial=summary))
                    for k in byz_rows]
                for k, lie in zip(byz_rows, lies, strict=True):
                    values[k] = _checked(lie, d, s.adversary.strategy)
                    if i == normal[0]:
                        sent[r - 1, hood[k]] = values[k]
            outcome = agent_step(rule, states[i], values, own, sizes=sizes[list(hood)],
                                 kind=imp.kind, alpha=alpha)
            new[i] = outcome.state
            empty[r - 1, i] = outcome.empty
            if snapshot is None:
                snapshot = (r, i, hood, values.copy(), sizes[list(hood)], states.copy())
        new.flags.writeable = False
        states = new
        history[r] = states
        monitor.record(r, states[normal], int(np.count_nonzero(empty[r - 1])))
    return {"states": history, "empty": empty, "sent": sent if bad else None,
            "snapshot": snapshot, "safety": monitor.safety(), "agreement": monitor.agreement()}


def _same(s: Scenario) -> None:
    got, want = simulate(s), _reference(s)
    np.testing.assert_array_equal(got.states, want["states"])
    np.testing.assert_array_equal(got.empty, want["empty"])
    if want["sent"] is None:
        assert got.sent is None
    else:
        np.testing.assert_array_equal(got.sent, want["sent"])
    assert got.safety == want["safety"]
    assert got.agreement == want["agreement"]
    snap = got.snapshot
    assert snap is not None
    r, i, hood, values, sizes, true_states = want["snapshot"]
    assert (snap.round, snap.agent, snap.neighbours) == (r, i, hood)
    np.testing.assert_array_equal(snap.values, values)
    np.testing.assert_array_equal(snap.sizes, sizes)
    np.testing.assert_array_equal(snap.true_states, true_states)


RULES = ["mean", "wmsr", "centerpoint", "cpih", "cpih_self", "vaidya_garg"]


@pytest.mark.parametrize("rule", RULES)
def test_paper_scenario_every_rule(rule: str) -> None:
    paper = load_scenario(Path(__file__).resolve().parents[2] / "examples" / "paper"
                          / "cpih-delta-1.toml")
    _same(with_overrides(paper, [("rounds", 12), ("rule.name", rule)]))


STRATEGIES = ["static", "drift", "hull_escape", "equivocate", "collude", "mimic", "random",
              "omniscient", "tests.sim.plugin_strategy:Shift"]


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_ring_lattice_every_strategy(strategy: str) -> None:
    params: dict[str, object] = {"defect_round": 3} if strategy == "mimic" else {}
    _same(scenario(rounds=6, agents=9, seed=4, network={"topology": "ring", "k": 6},
                   imprecision={"size": 0.6}, rule={"name": "wmsr"},
                   adversary={"count": 2, "strategy": strategy, "params": params}))


@pytest.mark.parametrize("model", ["uniform", "worst_case", "gaussian"])
@pytest.mark.parametrize("kind", ["box", "ball"])
def test_every_observation_model(model: str, kind: str) -> None:
    _same(scenario(rounds=5, agents=7, seed=2, imprecision={"size": 0.8, "model": model,
                                                           "kind": kind},
                   rule={"name": "cpih" if kind == "box" else "mean"},
                   adversary={"count": 1, "strategy": "hull_escape"}))


@pytest.mark.parametrize("model", ["uniform", "gaussian", "worst_case"])
def test_per_agent_sizes_with_an_exact_agent(model: str) -> None:
    _same(scenario(rounds=6, agents=6, imprecision={"sizes": [0.0, 0.2, 0.0, 0.4, 0.5, 0.6],
                                                    "model": model},
                   rule={"name": "cpih_self"}, adversary={"count": 1, "strategy": "random"}))


@pytest.mark.parametrize("topology", ["erdos_renyi", "geometric", "knn"])
def test_neighbourhoods_of_many_sizes(topology: str) -> None:
    s = scenario(rounds=5, agents=12, seed=3,
                 network={"topology": topology, "k": 5, "radius": 4.0, "p": 0.5},
                 imprecision={"size": 0.5}, rule={"name": "wmsr"},
                 adversary={"count": 2, "strategy": "equivocate"})
    hoods = make_network(s.network, s.agents, initial_states(s), s.seed).neighbours
    if topology != "knn":  # k nearest neighbours: one size
        assert len({len(hoods[i]) for i in range(s.agents)}) > 1  # several groups
    _same(s)


def test_directed_edge_list(tmp_path: Path) -> None:
    path = tmp_path / "edges.txt"
    path.write_text("0 1\n1 2\n2 3\n3 4\n4 0\n0 2\n5 0\n5 1\n5 3\n2 5\n")
    _same(scenario(rounds=5, agents=6, network={"topology": "edges", "path": str(path),
                                                "directed": True},
                   rule={"name": "mean"}, adversary={"count": 1, "strategy": "equivocate"}))


def test_schedules_dimensions_and_no_adversary() -> None:
    _same(scenario(rounds=6, agents=5, dim=3, rule={"name": "mean", "schedule": "inverse"},
                   adversary={"count": 1, "strategy": "drift"}))
    _same(scenario(rounds=6, agents=5, dim=1, rule={"name": "wmsr"},
                   adversary={"count": 1, "strategy": "collude"}))
    _same(scenario(rounds=4, agents=5, adversary={"count": 0}, rule={"name": "mean"}))


def test_large_seed_and_many_rounds_cross_noise_blocks() -> None:
    _same(scenario(rounds=300, agents=4, seed=2**40 + 3, rule={"name": "mean"},
                   adversary={"count": 1}))
    _same(scenario(rounds=3, agents=4, seed=2**70, rule={"name": "mean"},
                   adversary={"count": 1, "strategy": "random"}))


def test_on_round_sees_every_round_read_only() -> None:
    seen: list[tuple[int, np.ndarray]] = []

    def on_round(r: int, states: np.ndarray) -> None:
        assert not states.flags.writeable
        seen.append((r, states.copy()))

    s = scenario(rounds=5, rule={"name": "mean"}, adversary={"count": 1})
    result = simulate(s, on_round=on_round)
    assert [r for r, _ in seen] == [1, 2, 3, 4, 5]
    for r, states in seen:
        np.testing.assert_array_equal(states, result.states[r])
    np.testing.assert_array_equal(result.states, _reference(s)["states"])
