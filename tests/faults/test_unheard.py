"""What an agent process takes from a round is what the simulator's round hears: the agent's
``FaultAwareBehaviour.unheard`` against the simulator's per-round mask
(:meth:`cpih_net.sim.faultsim.RoundFaults.heard`), and a down agent keeps its state and memory
exactly, as the simulator's down row."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.behaviour import NormalBehaviour, RunSetup
from agents.faults import FaultAwareBehaviour
from cpih_net.sim.engine import RoundPlan, agent_sizes, initial_states
from cpih_net.sim.faults import (
    DEFAULT_RANDOM_KINDS,
    make_fault,
    resolve_schedule,
)
from cpih_net.sim.faultsim import RoundFaults
from cpih_net.sim.network import make_network
from cpih_net.sim.scenario import scenario_from_dict

KINDS = (*DEFAULT_RANDOM_KINDS, "link_down", "link_oneway", "router_restart")


def _simulator_unheard(specs, seed, hoods, normal, bad, sizes, round_):
    """Per normal receiver, the neighbours the simulator's round does not hear."""
    plan = RoundPlan.of(hoods, normal, bad, sizes)
    faults = RoundFaults(specs, seed, plan)
    down = faults.begin(round_)
    masks = faults.heard(round_, down)
    out = {}
    for i in normal:
        if i in down:
            continue  # a down receiver does not update: nothing to compare
        g, b = plan.where[i]
        row = masks[g][b] if masks is not None else np.ones(len(hoods[i]), dtype=bool)
        out[i] = frozenset(j for j, ok in zip(plan.groups[g].hood[b].tolist(), row.tolist(),
                                              strict=True) if not ok and j != i)
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), count=st.integers(1, 6),
       topology=st.sampled_from(["complete", "ring"]))
def test_unheard_is_the_simulators_mask(seed: int, count: int, topology: str) -> None:
    """Random schedules of every kind the receivers filter by (hypothesis draws the seed):
    for every round and every normal receiver that is up, the senders the agent neither
    waits for nor takes are exactly the ones the simulator's round does not hear."""
    scenario = scenario_from_dict({
        "seed": seed, "rounds": 8, "agents": 6, "network": {"topology": topology},
        "adversary": {"count": 1, "strategy": "drift"},
        "inject": {"random": {"count": count, "kinds": list(KINDS), "max_targets": 2}}})
    specs = resolve_schedule(scenario.inject, seed=seed, agents=6, rounds=8)
    x0 = initial_states(scenario)
    network = make_network(scenario.network, 6, x0, seed)
    hoods = [network.neighbours[i] for i in range(6)]
    bad = frozenset(scenario.byzantine_ids)
    normal = [i for i in range(6) if i not in bad]
    sizes = agent_sizes(scenario)
    agents = {i: FaultAwareBehaviour(object(), i, specs, None, seed=seed)  # type: ignore[arg-type]
              for i in normal}
    for r in range(1, 9):
        want = _simulator_unheard(specs, seed, hoods, normal, bad, sizes, r)
        for i, expected in want.items():
            assert agents[i].unheard(r, hoods[i]) == expected, (r, i, specs)


def test_unheard_covers_a_router_restart_round_and_down_senders() -> None:
    specs = (make_fault("router_restart", start=3), make_fault("crash", targets=(2,), start=5,
                                                               stop=7))
    agent = FaultAwareBehaviour(object(), 0, specs, None, seed=1)  # type: ignore[arg-type]
    assert agent.unheard(3, (0, 1, 2, 3)) == {1, 2, 3}
    assert agent.unheard(5, (0, 1, 2, 3)) == {2}
    assert agent.unheard(7, (0, 1, 2, 3)) == frozenset()
    assert FaultAwareBehaviour(object(), 0, (), None).unheard(3, (0, 1)) == frozenset()  # type: ignore[arg-type]


@pytest.mark.parametrize("rule", ["wmsr", "cpih_memory"])
def test_a_down_agent_keeps_its_state_and_memory_exactly(rule: str) -> None:
    """Whatever it was sent, a down agent's update is its state unchanged (not empty) and its
    rule's memory untouched: the simulator does not step a down row."""
    scenario = scenario_from_dict({"seed": 3, "rounds": 6, "agents": 6, "rule": {"name": rule},
                                   "adversary": {"count": 1, "strategy": "drift"}})
    setup = RunSetup(scenario)
    inner = NormalBehaviour(setup, 0)
    pause = make_fault("pause", targets=(0,), start=2, stop=4)
    agent = FaultAwareBehaviour(inner, 0, (pause,), None, seed=3)
    heard = {j: tuple(float(v) + 0.5 for v in setup.x0[j]) for j in (1, 2, 3, 4)}
    first = agent.update(1, heard)  # up: it moves
    assert first is not None and not np.array_equal(first.state, setup.x0[0])
    state, memory = inner.state.copy(), inner.memory
    for r in (2, 3):
        update = agent.update(r, heard)
        assert update is not None and update.state == tuple(state.tolist())
        assert not update.empty
        assert np.array_equal(inner.state, state) and inner.memory is memory
    assert agent.outgoing(2, 1) is None and agent.outgoing_many(3, (1, 2)) == {1: None, 2: None}
    assert agent.update(4, heard) is not None and not np.array_equal(inner.state, state)
