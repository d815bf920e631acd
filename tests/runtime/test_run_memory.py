"""``cpih run`` with the memory rule: real agent processes over Zenoh, each carrying its own
memory from round to round, give the simulator's trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cpih_net.sim.engine import simulate
from cpih_net.sim.scenario import load_scenario
from cpih_net.wire.keys import new_run_id
from tests.runtime.test_run import assert_same_as_simulator, cpih_run, write_scenario

MEMORY = """
name = "memory"
seed = 3
rounds = 8
agents = 6
dim = 2
[initial]
low = 0.0
high = 40.0
[imprecision]
kind = "box"
size = 1.0
[rule]
name = "cpih_memory"
gain = 0.5
[adversary]
count = 1
strategy = "equivocate"
[checks]
max_final_diameter = 100.0
"""


def test_cpih_run_memory_rule_equals_simulate(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "memory.toml", MEMORY)
    # the memory matters in this run: without it the trajectories differ
    with_memory = simulate(load_scenario(scenario))
    without = simulate(load_scenario(scenario, [("rule.name", "cpih_estimate")]))
    assert not np.allclose(with_memory.states, without.states, atol=1e-6)
    out = tmp_path / "out"
    done = cpih_run(scenario, out, new_run_id("runtest-memory"), "--quiet")
    assert done.returncode == 0, done.stderr
    assert_same_as_simulator(scenario, out)
