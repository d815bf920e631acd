"""`cpih simulate` applies a scenario's `[inject]` faults (it used to skip them silently)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cpih_net.cli import main
from cpih_net.sim.engine import simulate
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


def test_faults_change_the_run() -> None:
    # The plain average moves every round, so any dropped or delayed value shows.
    scenario = load_scenario(EVERY_FAULT, [("rule.name", "mean")])
    plain = simulate(scenario)
    faulty = simulate_faulty(scenario)
    assert faulty.counts["messages_drop"] > 0
    assert not np.allclose(plain.states[-1], faulty.result.states[-1])
