"""``cpih run`` under the distance-dependent imprecision model equals ``cpih simulate`` bit for bit.

Real OS processes over Zenoh: each normal agent's process observes its neighbours with the error
bound ``a + b |x_j - x_i|`` from the seed streams and builds the distance model's regions from
its own state and the values it received; the Byzantine processes attack (equivocating, and
``hull_escape``, which reads the sizes and the region kind). The ``evaluating`` attacker with
ball regions and ``cpih_self`` once differed between the two under constant imprecision (before
the one round loop); it is kept here, with constant sizes, so that it cannot again.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cpih_net.sim.engine import simulate
from cpih_net.sim.results import read_trajectories
from cpih_net.sim.scenario import load_scenario
from cpih_net.wire.keys import new_run_id
from tests.runtime.test_run import cpih_run, write_scenario

DISTANCE = """
name = "distance"
seed = 21
rounds = 5
agents = 6
dim = 2
[initial]
low = 0.0
high = 40.0
[imprecision]
kind = "{kind}"
size = {a}
per_distance = {b}
[rule]
name = "{rule}"
[adversary]
count = 1
strategy = "{strategy}"
"""


@pytest.mark.parametrize(("kind", "a", "b", "rule", "strategy"), [
    ("box", 0.0, 0.05, "cpih", "equivocate"),
    ("ball", 0.2, 0.1, "cpih_self", "hull_escape"),
    # (slow: the attacker scores 96 plans per receiver and round on the general ball route,
    # about 30 s in all on a quiet machine, 130 s at load 4)
    pytest.param("ball", 0.2, 0.0, "cpih_self", "evaluating", marks=pytest.mark.slow),
    # the memory rule: its witnesses are the distance regions each process builds itself
    ("box", 0.0, 0.1, "cpih_memory", "hull_escape"),
])
def test_cpih_run_equals_simulate_bit_for_bit(tmp_path: Path, kind: str, a: float, b: float,
                                              rule: str, strategy: str) -> None:
    text = DISTANCE.format(kind=kind, a=a, b=b, rule=rule, strategy=strategy)
    scenario = write_scenario(tmp_path / "distance.toml", text)
    out = tmp_path / "out"
    # the evaluating attacker scores its plans with the receiver's rule inside the round: a
    # round timeout with room for a loaded machine (it took 9 of the default 10 s at load 5)
    done = cpih_run(scenario, out, new_run_id(f"runtest-distance-{kind}"), "--quiet",
                    "--round-timeout", "40")
    assert done.returncode in (0, 2), done.stderr  # no agreement threshold: "unknown"
    expected = simulate(load_scenario(scenario))
    states, byzantine = read_trajectories(out / "trajectories.csv")
    assert byzantine == expected.byzantine
    np.testing.assert_array_equal(states, expected.states)
    # the normal agents did move (a run where nobody moves would compare nothing)
    normal = [i for i in range(6) if i not in byzantine]
    assert np.any(states[-1, normal] != states[0, normal])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["safety"]["held"] and expected.safety.held
