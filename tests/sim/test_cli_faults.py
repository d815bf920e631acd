"""`cpih simulate` applies a scenario's `[inject]` faults (it used to skip them silently)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cpih_net.cli import main
from cpih_net.sim.engine import simulate
from cpih_net.sim.faults import FaultSchedule
from cpih_net.sim.faultsim import simulate_faulty
from cpih_net.sim.scenario import load_scenario

EVERY_FAULT = Path(__file__).resolve().parents[2] / "examples" / "faults" / "every-fault.toml"


def test_simulate_command_injects_the_declared_faults(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", str(EVERY_FAULT), "--out", str(tmp_path), "--no-plots"])
    out = capsys.readouterr().out
    assert code == 0
    assert "faults: 12 injected" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["safety"]["held"] is True
    # the history of what was applied is saved beside the summary, as `cpih run` does
    events = (tmp_path / "fault-events.jsonl").read_text().splitlines()
    lines = [json.loads(line) for line in events]
    run = simulate(load_scenario(EVERY_FAULT))
    assert lines[:-1] == [json.loads(json.dumps(e)) for e in run.events]
    assert lines[-1] == {"totals": dict(run.counts)}
    assert {e["kind"] for e in lines[:-1]} >= {"crash", "drop", "partition", "router_restart"}


def test_faulty_runs_keep_snapshot_and_sent() -> None:
    run = simulate_faulty(load_scenario(EVERY_FAULT))
    assert run.result.snapshot is not None and run.result.sent is not None
    assert run.result.faults == run.faults and len(run.faults) == 12
    # the first normal agent hears its Byzantine neighbour in every round it is up
    assert np.isfinite(run.result.sent[:, list(run.result.byzantine)]).any()


def test_faults_change_the_run() -> None:
    # The plain average moves every round, so any dropped or delayed value shows.
    scenario = load_scenario(EVERY_FAULT, [("rule.name", "mean")])
    plain = simulate(replace(scenario, inject=FaultSchedule()))
    faulty = simulate_faulty(scenario)
    assert faulty.counts["messages_drop"] > 0
    assert not np.allclose(plain.states[-1], faulty.result.states[-1])
