"""Every fault kind over real Zenoh and real OS processes (``cpih run``), judged from what the
run left behind: ``summary.json``, the fsynced ``history.jsonl`` and ``faults.jsonl``."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cpih_net.wire.keys import new_run_id
from orchestrator.faults import netem_support
from orchestrator.history import read_history
from orchestrator.launcher import python_command
from tests.runtime.test_run import processes_mentioning

BASE = """
seed = {seed}
rounds = {rounds}
agents = 5
dim = 2
[imprecision]
size = 0.3
[rule]
name = "{rule}"
[adversary]
count = 1
strategy = "{strategy}"
[checks]
max_final_diameter = 100.0
"""


def run_faulty(tmp_path: Path, name: str, faults: str, *, rounds: int = 8, seed: int = 4,
               strategy: str = "equivocate", rule: str = "cpih",
               round_timeout: float = 2) -> tuple[int, dict[str, Any], Path]:
    """``cpih run`` a five-agent scenario with ``faults``; return exit code, summary, out."""
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(BASE.format(seed=seed, rounds=rounds, strategy=strategy, rule=rule)
                        + faults)
    out = tmp_path / name
    run_id = new_run_id(f"faults-{name}")
    done = subprocess.run(
        python_command("-m", "cpih_net.cli", "run", str(scenario), "--out", str(out), "--quiet",
                       "--round-timeout", str(round_timeout), "--run-id", run_id, "--report"),
        capture_output=True, text=True, timeout=300, check=False)
    assert not processes_mentioning(run_id), "processes left behind"
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "report.html").is_file()
    history = read_history(out)
    assert history.contiguous() and history.last_round == rounds, "rounds missing from history"
    assert not history.bad_lines
    return done.returncode, summary, out


def actions(out: Path, kind: str) -> list[tuple[str, list[int]]]:
    return [(f["action"], f["targets"]) for f in read_history(out).faults if f["kind"] == kind]


def no_data_lost(summary: dict[str, Any]) -> bool:
    return summary["runtime"]["lost_reports"] == [] and summary["runtime"]["rounds_completed"] \
        == summary["rounds"]


def test_crash_restart_and_bursty_loss(tmp_path: Path) -> None:
    code, summary, out = run_faulty(tmp_path, "crash", """
[[inject.faults]]
kind = "crash"
targets = [1]
start = 3
stop = 5
[[inject.faults]]
kind = "drop"
targets = [0]
model = "gilbert_elliott"
p_bad = 0.5
r_good = 0.3
start = 2
stop = 7
""", strategy="drift")
    assert code == 0, summary["verdict"]
    assert summary["safety"]["held"] and no_data_lost(summary)
    assert actions(out, "crash") == [("inject", [1]), ("heal", [1])]
    assert actions(out, "drop") == [("armed", [0]), ("applied", [0])]  # and what it hit
    down = summary["runtime"]["down_agent_rounds"]
    assert down and {a for _, a in down} == {1}  # detected through liveliness
    log = (out / "logs" / "agent-1.log").read_text()
    assert "rejoins at round" in log  # the restarted process rejoined the running rounds
    assert (out / "checkpoints" / "agent-1.json").is_file()


def test_pause_mid_run_equals_the_simulator_every_row(tmp_path: Path) -> None:
    """Agent 2 SIGSTOPped when round 3 begins, SIGCONTed when round 6 begins: the simulator
    has it down in rounds 3..5 and back in round 6. The woken process joins the open round at
    once (it asks which round is open, and the others' state caches for what it missed), so
    every row of the trajectories is the simulator's, bit for bit. The rule moves every agent
    every round (wmsr), so a woken agent that kept still one round more, or was not heard in
    round 6, would show."""
    from cpih_net.sim.engine import simulate
    from cpih_net.sim.results import read_trajectories
    from cpih_net.sim.scenario import load_scenario

    code, summary, out = run_faulty(tmp_path, "pause", """
[[inject.faults]]
kind = "pause"
targets = [2]
start = 3
stop = 6
""", rounds=7, rule="wmsr", round_timeout=4)
    assert code == 0 and summary["safety"]["held"] and no_data_lost(summary)
    assert actions(out, "pause") == [("inject", [2]), ("heal", [2])]
    expected = simulate(load_scenario(tmp_path / "pause.toml"))
    moves = np.any(expected.states[1:] != expected.states[:-1], axis=2)  # (round, agent)
    assert moves[5, 2] and not moves[2:5, 2].any()  # still while down, moves when back
    states, byzantine = read_trajectories(out / "trajectories.csv")
    assert byzantine == expected.byzantine
    for r in range(expected.states.shape[0]):
        assert np.array_equal(states[r], expected.states[r]), f"round {r} differs"
    # down in the paused rounds, as the simulator has it (reported or detected departed)
    history = read_history(out)
    assert all(2 in history.rounds[r]["down"] or 2 in history.rounds[r]["reported"]
               for r in (3, 4, 5))
    assert 2 in history.rounds[6]["reported"]


def test_router_restart_loses_no_data(tmp_path: Path) -> None:
    code, summary, out = run_faulty(tmp_path, "router", """
[[inject.faults]]
kind = "router_restart"
start = 4
down_ms = 300
""")
    assert code == 0 and summary["safety"]["held"] and no_data_lost(summary)
    assert [a for a, _ in actions(out, "router_restart")] == ["inject", "heal"]


def test_orchestrator_crash_resumes_from_its_history(tmp_path: Path) -> None:
    code, summary, out = run_faulty(tmp_path, "orch", """
[[inject.faults]]
kind = "orchestrator_crash"
start = 3
down_ms = 300
""")
    assert code == 0 and summary["safety"]["held"] and no_data_lost(summary)
    assert summary["runtime"]["resumed_at_round"] is not None
    history = read_history(out)
    assert history.resumes and history.header is not None
    assert [a for a, _ in actions(out, "orchestrator_crash")] == ["inject", "heal"]


def test_orchestrator_crash_while_agents_join(tmp_path: Path) -> None:
    """Killed before round 1 opened (maybe before writing its history): the successor starts."""
    code, summary, out = run_faulty(tmp_path, "orch1", """
[[inject.faults]]
kind = "orchestrator_crash"
start = 1
down_ms = 100
""", rounds=4)
    assert code == 0 and summary["safety"]["held"] and no_data_lost(summary)
    assert [a for a, _ in actions(out, "orchestrator_crash")] == ["inject", "heal"]


def test_link_faults_partition_and_slowness(tmp_path: Path) -> None:
    code, summary, out = run_faulty(tmp_path, "links", """
[[inject.faults]]
kind = "partition"
groups = [[0, 1]]
start = 2
stop = 4
[[inject.faults]]
kind = "delay"
delay_ms = 20
jitter_ms = 30
start = 4
stop = 6
[[inject.faults]]
kind = "duplicate"
p = 0.5
start = 5
[[inject.faults]]
kind = "reorder"
p = 0.3
start = 6
[[inject.faults]]
kind = "corrupt"
p = 0.3
bytes = 2
start = 3
stop = 6
[[inject.faults]]
kind = "slow"
targets = [3]
delay_ms = 100
start = 2
stop = 4
[[inject.faults]]
kind = "netem"
start = 2
""")
    assert code == 0 and summary["safety"]["held"] and no_data_lost(summary)
    rejected: dict[str, int] = {}
    for counts in summary["runtime"]["rejected_by_agents"].values():
        for reason, n in counts.items():
            rejected[reason] = rejected.get(reason, 0) + n
    assert rejected.get("duplicate", 0) > 0  # duplicates arrived and were dropped
    assert rejected.get("msgpack", 0) + rejected.get("signature", 0) + rejected.get(
        "envelope", 0) + rejected.get("tag", 0) > 0  # corrupted bytes were caught
    for kind in ("duplicate", "corrupt", "delay"):
        assert ("armed", []) in actions(out, kind)
        assert any(a == "applied" for a, _ in actions(out, kind)), kind
    [(action, _)] = actions(out, "netem")
    support = netem_support()
    assert action == "skip"
    skip = next(f for f in read_history(out).faults if f["kind"] == "netem")
    # the summary says it plainly: netem was not applied, and why
    assert summary["runtime"]["faults_not_applied"] == [
        {"kind": "netem", "round": 2, "reason": skip["detail"]}]
    if not support.available:
        assert skip["detail"] == support.reason  # the machine's reason, recorded


@pytest.mark.slow
def test_random_fault_schedule_over_zenoh(tmp_path: Path) -> None:
    code, summary, out = run_faulty(tmp_path, "random", """
[inject.random]
count = 4
kinds = ["crash", "pause", "drop", "partition", "router_restart", "orchestrator_crash"]
""", rounds=10, seed=9)
    assert summary["safety"]["held"]
    assert code in (0, 2)
    assert read_history(out).faults


def test_a_run_that_cannot_finish_is_stopped_and_judged_unknown(tmp_path: Path) -> None:
    """No hang: an agent sleeps 2 s before sending, every round, beyond the 1 s round
    timeout (a loss the schedule predicts is not waited for, a late message is), so every
    round waits its deadline; the run's deadline (--deadline) stops it long before its 100
    rounds and it is judged unknown."""
    scenario = tmp_path / "stuck.toml"
    scenario.write_text(BASE.format(seed=1, rounds=100, strategy="drift", rule="cpih") + """
[[inject.faults]]
kind = "slow"
targets = [0]
delay_ms = 2000
""")
    out = tmp_path / "stuck"
    run_id = new_run_id("faults-stuck")
    done = subprocess.run(
        python_command("-m", "cpih_net.cli", "run", str(scenario), "--out", str(out), "--quiet",
                       "--round-timeout", "1", "--deadline", "6", "--run-id", run_id),
        capture_output=True, text=True, timeout=300, check=False)
    assert not processes_mentioning(run_id), "processes left behind"
    assert done.returncode == 2, done.stderr
    assert "passed its deadline" in done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "unknown"
    assert summary["safety"]["held"]  # CPIH is safe whoever it did not hear
    history = read_history(out)
    assert history.contiguous() and 0 < history.last_round < 100
