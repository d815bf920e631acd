"""The one round loop: faults, silent neighbours and non-finite Byzantine values are data of
the same step on every path, so ``cpih run`` equals ``cpih simulate`` on a faulty scenario too;
and the fault package loads without the geometry."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cpih_net.sim.engine import simulate
from cpih_net.sim.results import read_trajectories
from cpih_net.sim.scenario import load_scenario, scenario_from_dict
from cpih_net.wire.keys import new_run_id
from tests.runtime.test_run import cpih_run, write_scenario

ROOT = Path(__file__).resolve().parents[2]
PLUGINS = "tests.sim.failing_strategies"

#: link faults the agents apply from the seed, and a Byzantine agent that turns to sending
#: infinity in round 3 (dropped as malformed on both paths)
FAULTY = f"""
name = "faulty-equivalence"
seed = 21
rounds = 5
agents = 5
dim = 2
[imprecision]
kind = "box"
size = 0.4
[rule]
name = "cpih"
[adversary]
count = 1
strategy = "{PLUGINS}:NonFinite"
params = {{ kind = "inf", at = 3 }}
[checks]
max_final_diameter = 100.0
[[inject.faults]]
kind = "partition"
groups = [[0, 1]]
start = 2
stop = 3
[[inject.faults]]
kind = "drop"
targets = [0]
p = 0.5
start = 2
stop = 5
[[inject.faults]]
kind = "corrupt"
p = 0.3
bytes = 2
start = 3
stop = 5
[[inject.faults]]
kind = "duplicate"
p = 0.5
start = 2
[[inject.faults]]
kind = "delay"
delay_ms = 5
jitter_ms = 10
start = 4
"""


def test_loading_a_scenario_imports_no_scipy() -> None:
    code = (
        "import sys\n"
        "from cpih_net.sim.scenario import load_scenario\n"
        f"s = load_scenario({str(ROOT / 'examples/faults/every-fault.toml')!r})\n"
        "assert len(s.inject.faults) == 12\n"
        "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy')))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == ""


def test_the_fault_modules_import_no_geometry() -> None:
    """What a fault kind is and does needs no geometry, no step and no rule (every import
    statement of the fault modules, at any depth of the file)."""
    import ast

    for path in ("cpih_net/sim/faults.py", "cpih_net/net/faults.py", "agents/faults.py",
                 "orchestrator/faults.py"):
        tree = ast.parse((ROOT / path).read_text())
        names = {node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
        names |= {a.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                  for a in node.names}
        bad = sorted(n for n in names if n.split(".")[0] == "scipy"
                     or n.startswith("cpih_net.geometry")
                     or n in ("cpih_net.sim.step", "cpih_net.sim.rules", "cpih_net.sim.engine"))
        assert bad == [], f"{path} imports {bad}"


def test_a_non_finite_byzantine_value_is_dropped_and_counted() -> None:
    base = {"rounds": 5, "agents": 6, "adversary": {
        "count": 1, "strategy": f"{PLUGINS}:NonFinite", "params": {"kind": "inf", "at": 3}}}
    run = simulate(scenario_from_dict(base))
    receivers = 5  # the complete graph: every normal agent hears the Byzantine one
    assert run.counts["messages_non_finite"] == 3 * receivers  # rounds 3, 4, 5
    assert run.counts["silent_links"] == 3 * receivers
    assert run.safety.held
    # until round 2 the strategy sends the receiver's own state: as a run that never turns
    honest = simulate(scenario_from_dict({**base, "adversary": {
        "count": 1, "strategy": f"{PLUGINS}:NonFinite", "params": {"at": 99}}}))
    assert np.array_equal(run.states[:3], honest.states[:3])
    assert not np.array_equal(run.states[3:], honest.states[3:])
    # what the first normal agent was sent: NaN where the value was dropped
    byz = run.byzantine[0]
    assert run.sent is not None
    assert np.isfinite(run.sent[:2, byz]).all() and np.isnan(run.sent[2:, byz]).all()


def test_nan_is_dropped_like_inf() -> None:
    s = scenario_from_dict({"rounds": 3, "adversary": {
        "count": 1, "strategy": f"{PLUGINS}:NonFinite", "params": {"kind": "nan"}}})
    assert simulate(s).counts["messages_non_finite"] == 3 * 5


@pytest.mark.parametrize("batched", [False, True])
def test_the_agent_step_is_the_batched_step(batched: bool) -> None:
    """An agent's update (a batch of one) is the simulator's row, silent neighbours too."""
    from agents.behaviour import NormalBehaviour, RunSetup

    scenario = load_scenario(ROOT / "examples/faults/every-fault.toml")
    run = simulate(scenario)
    setup = RunSetup(scenario)
    # replay round 1 of agent 0 from the simulator's snapshot, with one neighbour silent
    snap = run.snapshot
    assert snap is not None and snap.round == 1
    agent = NormalBehaviour(setup, snap.agent)
    hood = snap.neighbours
    silent = {hood[-1]} if batched else set()
    received = {j: tuple(v) for j, v in zip(hood, snap.values.tolist(), strict=True)
                if j != snap.agent and j not in silent}
    update = agent.update(1, received)
    from cpih_net.sim.step import guarded_steps

    heard = np.array([[j not in silent for j in hood]])
    states, empty, _, _ = guarded_steps(
        setup.rule, snap.true_states[[snap.agent]], snap.values[None], [hood.index(snap.agent)],
        sizes=snap.sizes[None], kind=snap.kind, alpha=setup.alpha(1), heard=heard)
    assert np.array_equal(np.array(update.state), states[0]) and update.empty == empty[0]


def test_cpih_run_equals_simulate_on_a_faulty_scenario(tmp_path: Path) -> None:
    """Real processes over Zenoh: link faults applied by the sending agents from the seed and
    a Byzantine agent whose values turn infinite; the trajectories are the simulator's, bit
    for bit."""
    scenario = write_scenario(tmp_path / "faulty.toml", FAULTY)
    out = tmp_path / "out"
    done = cpih_run(scenario, out, new_run_id("oneloop-faulty"), "--round-timeout", "4",
                    "--quiet")
    assert done.returncode in (0, 2), done.stderr
    expected = simulate(load_scenario(scenario))
    assert expected.counts["messages_non_finite"] > 0
    assert expected.counts["messages_drop"] + expected.counts["messages_partition"] > 0
    states, byzantine = read_trajectories(out / "trajectories.csv")
    assert byzantine == expected.byzantine
    assert np.array_equal(states, expected.states)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == expected.verdict
    assert summary["runtime"]["plugin_failures"] == []
    assert summary["safety"]["held"] == expected.safety.held


#: the memory rule with an agent killed in round 3 and restarted in round 5: the restarted
#: process reads its remembered hull and witnesses from its checkpoint (agents.recovery)
MEMORY_CRASH = """
name = "memory-crash"
seed = 5
rounds = 8
agents = 6
dim = 2
[imprecision]
kind = "box"
size = 0.5
[rule]
name = "cpih_memory"
[adversary]
count = 1
strategy = "equivocate"
[checks]
max_final_diameter = 100.0
[[inject.faults]]
kind = "crash"
targets = [2]
start = 3
stop = 5
"""


def test_a_memory_survives_a_checkpoint_exactly(tmp_path: Path) -> None:
    from agents.recovery import Checkpoint, read_checkpoint
    from cpih_net.sim.rules_memory import AgentMemory, MemoryRule

    memory = AgentMemory(hull=np.array([[0.1, 1.0 / 3.0], [2.0, -1e-300]]),
                         seen=((4, 0.5, np.array([[np.pi, 1e300]])),))
    point = Checkpoint(tmp_path / "agent.json")
    point.write(7, [1.0, 2.0], memory)
    back = read_checkpoint(tmp_path / "agent.json")
    assert back is not None and back.round == 7
    again = MemoryRule.memory_from_json(back.memory)
    assert again is not None and np.array_equal(again.hull, memory.hull)
    assert [(j, h) for j, h, _v in again.seen] == [(4, 0.5)]
    assert np.array_equal(again.seen[0][2], memory.seen[0][2])
    from cpih_net.errors import InvalidInputError

    with pytest.raises(InvalidInputError):
        MemoryRule.memory_from_json({"hull": [[float("nan"), 0.0]], "seen": []})


def test_a_crashed_memory_agent_restarts_from_its_checkpointed_memory(tmp_path: Path) -> None:
    """Real processes: the crashed agent's checkpoint holds its memory (hull and witnesses),
    the run equals the simulator until the crash, and after it too when the restarted process
    joined the round it was restarted in (it asks the others for that round's messages): the
    usual case. A restart slower than the round timeout joins later; the run then stays safe."""
    scenario = write_scenario(tmp_path / "memory-crash.toml", MEMORY_CRASH)
    out = tmp_path / "out"
    done = cpih_run(scenario, out, new_run_id("oneloop-memory"), "--round-timeout", "4",
                    "--quiet")
    assert done.returncode in (0, 1), done.stderr
    expected = simulate(load_scenario(scenario))
    states, _byzantine = read_trajectories(out / "trajectories.csv")
    assert np.array_equal(states[:5], expected.states[:5])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["safety"]["held"]
    log = (out / "logs" / "agent-2.log").read_text()
    assert "rejoins at round" in log
    if "rejoins at round 5 " in log:  # in time for round 5, where the simulator has it back
        assert np.array_equal(states, expected.states, equal_nan=True)
    points = sorted((out / "checkpoints").glob("agent-*.json"))
    docs = [json.loads(p.read_text()) for p in points if p.is_file()]
    crashed = [d for d in docs if "memory" in d]
    assert crashed, f"no checkpoint holds a memory: {[p.name for p in points]}"
    from cpih_net.sim.rules_memory import MemoryRule

    memory = MemoryRule.memory_from_json(crashed[0]["memory"])
    assert memory is not None and memory.hull.shape[1] == 2 and len(memory.seen) >= 4


def test_a_damaged_checkpointed_memory_restarts_without_it_safely(tmp_path: Path) -> None:
    """Real processes: while agent 2 is down, its checkpoint's memory is damaged (a hull with
    NaN, as a torn disk might leave). The restarted process refuses it, says so, and goes on
    without memory (its state alone is certified, which is safe); the run stays safe."""
    import subprocess
    import time

    from tests.runtime.test_run import processes_mentioning

    scenario = write_scenario(tmp_path / "memory-crash.toml", MEMORY_CRASH)
    out = tmp_path / "out"
    run_id = new_run_id("oneloop-damaged")
    proc = subprocess.Popen(
        [sys.executable, "-m", "cpih_net.cli", "run", str(scenario), "--out", str(out),
         "--run-id", run_id, "--round-timeout", "4", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    damaged = False
    try:
        journal, point = out / "faults.jsonl", out / "checkpoints" / "agent-2.json"
        deadline = time.monotonic() + 120
        while not damaged and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
            text = journal.read_text() if journal.exists() else ""
            if '"inject"' in text and '"heal"' not in text and point.exists():
                doc = json.loads(point.read_text())
                assert "memory" in doc, doc  # the memory rule checkpoints its memory
                doc["memory"]["hull"] = [[float("nan"), 0.0]]
                point.write_text(json.dumps(doc))
                damaged = True
        _, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        assert processes_mentioning(run_id) == [], "cpih run left processes behind"
    assert damaged, "the crash never came"
    assert proc.returncode in (0, 1), stderr
    log = (out / "logs" / "agent-2.log").read_text()
    assert "rejoins at round" in log
    assert "starting without memory" in log, log[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["safety"]["held"]
    assert summary["runtime"]["rounds_completed"] == summary["rounds"]


@pytest.mark.slow
def test_cpih_run_equals_simulate_on_every_fault_kind(tmp_path: Path) -> None:
    """Real processes, every fault kind of the shipped example at once (crash and restart,
    pause, slowness, bursty loss, delay, duplication, reordering, corruption, a partition, a
    router restart, an orchestrator crash; netem is skipped with its reason), under a rule
    that moves every agent every round (wmsr; the example's CPIH stays put throughout, which
    would hide a difference): every row of the trajectories is the simulator's, bit for bit,
    and no report is lost."""
    example = ROOT / "examples/faults/every-fault.toml"
    out = tmp_path / "out"
    done = cpih_run(example, out, new_run_id("oneloop-every"), "--set", "rule.name=wmsr",
                    "--round-timeout", "4", "--quiet")
    assert done.returncode == 0, done.stderr[-2000:]
    expected = simulate(load_scenario(example, ["rule.name=wmsr"]))
    moves = np.any(expected.states[1:] != expected.states[:-1], axis=2)
    assert moves.sum() > expected.states.shape[0] * 2  # agents really move
    states, byzantine = read_trajectories(out / "trajectories.csv")
    assert byzantine == expected.byzantine
    for r in range(expected.states.shape[0]):
        assert np.array_equal(states[r], expected.states[r]), f"round {r} differs"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runtime"]["lost_reports"] == []
    assert summary["verdict"] == expected.verdict
    journal = [json.loads(line) for line in (out / "faults.jsonl").read_text().splitlines()]
    made = {e["kind"] for e in journal if e["action"] in ("inject", "armed")}
    assert made >= {"crash", "pause", "slow", "drop", "delay", "duplicate", "reorder",
                    "corrupt", "partition", "router_restart", "orchestrator_crash"}
