"""A rule may keep a memory per agent across rounds: passed in and returned by the one step,
carried by the round loop (and, in an agent process, checkpointed with the state)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import cpih_net.sim.engine as engine
from agents.recovery import Checkpoint, read_checkpoint
from cpih_net.sim.scenario import scenario_from_dict
from cpih_net.sim.step import guarded_steps, has_memory, initial_memory


class Counting:
    """Moves its agent by (rounds it moved before) along the first axis: the trajectory shows
    the memory."""

    uses_regions = False
    name = "counting"

    def target(self, own_state: Any, values: Any, self_index: int, regions: Any) -> Any:
        raise AssertionError("a rule with memory is asked through target_with_memory")

    def initial_memory(self, agent: int, state: Any) -> int:
        return 0

    def target_with_memory(self, own_state: Any, values: Any, self_index: int, regions: Any,
                           memory: int) -> tuple[Any, int]:
        return own_state + np.eye(own_state.size)[0] * memory, memory + 1


def test_a_stateless_rule_has_no_memory() -> None:
    from cpih_net.sim.rules import make_rule

    rule = make_rule("mean")
    assert not has_memory(rule) and initial_memory(rule, 0, [0.0]) is None
    steps = guarded_steps(rule, np.zeros((1, 1)), np.zeros((1, 2, 1)), [0],
                          sizes=np.zeros((1, 2)), alpha=1.0)
    assert steps.memory is None


def test_memory_is_passed_in_and_returned_and_kept_when_starved() -> None:
    rule = Counting()
    assert has_memory(rule)
    values = np.zeros((2, 3, 1))
    steps = guarded_steps(rule, np.zeros((2, 1)), values, [0, 0], sizes=np.zeros((2, 3)),
                          alpha=1.0, memory=[2, 5], heard=[[True, True, True],
                                                          [True, False, True]])
    assert steps.memory == [3, 6]
    assert steps.states[:, 0].tolist() == [2.0, 5.0]


def test_the_round_loop_carries_each_agents_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(engine, "rule_for", lambda scenario: Counting())
    run = engine.simulate(scenario_from_dict({"rounds": 4, "agents": 3, "dim": 1,
                                              "initial": {"distribution": "explicit",
                                                          "states": [[0.0], [0.0], [0.0]]}}))
    # memory m after round m: x_r = x_{r-1} + alpha * (r - 1), alpha = 0.5
    assert run.states[:, 0, 0].tolist() == [0.0, 0.0, 0.5, 1.5, 3.0]


def test_a_crashed_agent_keeps_its_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(engine, "rule_for", lambda scenario: Counting())
    run = engine.simulate(scenario_from_dict({
        "rounds": 4, "agents": 3, "dim": 1,
        "initial": {"distribution": "explicit", "states": [[0.0], [0.0], [0.0]]},
        "inject": {"faults": [{"kind": "crash", "targets": [0], "start": 2, "stop": 3}]}}))
    # agent 0 is down in round 2: it moves 0 (round 1), stays, then 1 and 2 (memory 1, 2)
    assert run.states[:, 0, 0].tolist() == [0.0, 0.0, 0.0, 0.5, 1.5]


def test_the_checkpoint_holds_the_memory(tmp_path: Any) -> None:
    path = tmp_path / "agent.json"
    Checkpoint(path).write(3, [1.0, 2.0], {"safe": [[0.5, 0.5]], "rounds": 3})
    resume = read_checkpoint(path)
    assert resume is not None
    assert resume.round == 3 and resume.state == (1.0, 2.0)
    assert resume.memory == {"safe": [[0.5, 0.5]], "rounds": 3}
    Checkpoint(path).write(4, [1.0, 2.0])
    again = read_checkpoint(path)
    assert again is not None and again.memory is None
