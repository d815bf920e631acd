"""A normal agent's observations drawn a block of rounds at once are the simulator's, bit for bit.

:meth:`agents.behaviour.RunSetup.observe_all` draws the unit uniforms of the ``uniform`` model
for :data:`~agents.behaviour.ROUNDS_AHEAD` rounds in one pass; every value an agent sends must
still be what :func:`cpih_net.sim.observe.observe` (the engine's per-pair draw) gives for that
(round, sender, receiver), across block boundaries, for every receiver count, dimension, size
and shape, and for the models that are not drawn that way.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import behaviour
from agents.behaviour import NormalBehaviour, RunSetup
from cpih_net.sim.observe import observe
from cpih_net.sim.scenario import scenario_from_dict


def _setup(agents: int, dim: int, kind: str, model: str, sizes: list[float],
           seed: int) -> RunSetup:
    return RunSetup(scenario_from_dict({
        "seed": seed, "rounds": 80, "agents": agents, "dim": dim,
        "imprecision": {"kind": kind, "model": model, "sizes": sizes},
        "rule": {"name": "mean"}}))


def _reference(setup: RunSetup, agent: NormalBehaviour, r: int,
               receivers: tuple[int, ...]) -> dict[int, list[str]]:
    """What the simulator's per-pair draw gives each receiver, as hex (sign of zero kept)."""
    imp = setup.scenario.imprecision
    size = float(setup.sizes[agent.agent])
    return {k: [v.hex() for v in observe(imp.model, setup.scenario.seed, r, agent.agent, k,
                                         agent.state, kind=imp.kind, size=size,
                                         anchor=setup.anchor, sigma=imp.sigma).tolist()]
            for k in receivers}


def _hex(values: dict[int, tuple[float, ...] | None]) -> dict[int, list[str]]:
    return {k: [x.hex() for x in v] for k, v in values.items() if v is not None}


@pytest.mark.parametrize("kind", ["box", "ball"])
@pytest.mark.parametrize("model", ["uniform", "gaussian", "worst_case"])
@pytest.mark.parametrize("agents", [4, 30])  # fewer and more receivers than MANY_FROM
def test_sent_values_are_the_per_pair_draws(kind: str, model: str, agents: int) -> None:
    sizes = [0.3 * (1 + i % 3) for i in range(agents)]
    setup = _setup(agents, 2, kind, model, sizes, seed=11)
    for i in (0, agents - 1):
        agent = NormalBehaviour(setup, i)
        receivers = setup.receivers(i)
        for r in [0, 1, 2, 31, 32, 33, 63, 64, 65, 40, 3, 79]:  # across blocks, and back
            agent.state = agent.state + np.float64(0.125)  # a new state every round
            assert _hex(agent.outgoing_many(r, receivers)) == _reference(setup, agent, r,
                                                                         receivers)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 40), st.integers(1, 3), st.integers(0, 2**32), st.integers(0, 500),
       st.floats(1e-6, 1e6), st.sampled_from(["box", "ball"]))
def test_block_draws_match_for_any_run(agents: int, dim: int, seed: int, r: int, size: float,
                                       kind: str) -> None:
    setup = _setup(agents, dim, kind, "uniform", [size] * agents, seed)
    agent = NormalBehaviour(setup, agents // 2)
    agent.state = np.linspace(-1e3, 1e3, dim)
    receivers = setup.receivers(agent.agent)
    assert _hex(agent.outgoing_many(r, receivers)) == _reference(setup, agent, r, receivers)


def test_an_exact_sender_sends_its_state_and_blocks_are_bounded(
        monkeypatch: pytest.MonkeyPatch) -> None:
    setup = _setup(30, 3, "box", "uniform", [0.0] + [0.5] * 29, seed=2)
    exact = NormalBehaviour(setup, 0)
    exact.state = np.array([-0.0, 1.0, 2.0])
    sent = exact.outgoing_many(5, setup.receivers(0))
    assert all([x.hex() for x in v] == ["-0x0.0p+0", "0x1.0000000000000p+0",
                                        "0x1.0000000000000p+1"] for v in sent.values()
               if v is not None)
    monkeypatch.setattr(behaviour, "UNIFORMS_HELD", 100)  # 29 receivers x 3: one round a block
    agent = NormalBehaviour(setup, 1)
    receivers = setup.receivers(1)
    for r in (7, 8, 9):
        assert _hex(agent.outgoing_many(r, receivers)) == _reference(setup, agent, r, receivers)
        first, block = setup._uniforms[(1, tuple(receivers))]
        assert (first, block.shape) == (r, (1, 29, 3))


@pytest.mark.parametrize("kind", ["box", "ball"])
@pytest.mark.parametrize("model", ["uniform", "gaussian", "worst_case"])
def test_a_byzantine_agent_sees_what_each_receiver_observes(kind: str, model: str) -> None:
    """The adversary's view of every receiver's observations (drawn for the whole round at
    once) is the simulator's per-pair draw, bit for bit, round after round."""
    from agents.behaviour import ByzantineBehaviour

    setup = RunSetup(scenario_from_dict({
        "seed": 4, "rounds": 10, "agents": 12, "dim": 2,
        "imprecision": {"kind": kind, "model": model,
                        "sizes": [0.0] + [0.2 * (1 + i % 3) for i in range(11)]},
        "rule": {"name": "cpih"}, "adversary": {"count": 2, "strategy": "equivocate"}}))
    bad = min(setup.byzantine)
    adversary = ByzantineBehaviour(setup, bad, None, None, 1.0)  # type: ignore[arg-type]
    rng = np.random.default_rng(0)
    imp = setup.scenario.imprecision
    for r in (1, 2, 5):
        adversary._observed.clear()
        adversary._pairs_round = -1
        adversary.states = setup.x0 + rng.normal(size=setup.x0.shape)
        for i in setup.receivers(bad):
            if i in setup.byzantine:
                continue
            got = adversary._observed_by(r, i)
            for k, j in enumerate(setup.network.neighbours[i]):
                if j == i or j in setup.byzantine:
                    continue
                want = observe(imp.model, setup.scenario.seed, r, j, i, adversary.states[j],
                               kind=imp.kind, size=float(setup.sizes[j]), anchor=setup.anchor,
                               sigma=imp.sigma)
                assert [x.hex() for x in got[k]] == [x.hex() for x in want]
        assert adversary._pairs  # drawn at once
