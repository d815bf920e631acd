"""A strategy plug-in and a scenario file written before the registries still load and run."""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from cpih_net.cli import main
from cpih_net.sim.adversaries import AdversaryContext, batch_values, strategy_value
from cpih_net.sim.engine import simulate, strategy_for
from cpih_net.sim.scenario import load_scenario, scenario_to_dict

from .legacy_plugin import PullTowardsOutlier

HERE = Path(__file__).parent
SCENARIO = HERE / "legacy_scenario.toml"
DOTTED = "tests.compat.legacy_plugin:PullTowardsOutlier"


def test_the_files_are_as_they_were_written() -> None:
    """The plug-in is a plain class and the scenario names it by dotted path: no base
    class, no registration (if this fails, the test below no longer tests old code)."""
    assert PullTowardsOutlier.__bases__ == (object,)
    assert f'strategy = "{DOTTED}"' in SCENARIO.read_text()
    pinned = {"legacy_plugin.py": "b0da7e548615811150ec1254630db1692adb3ee099626e2a43f936514cb113c2",
              "legacy_scenario.toml": "4e0b81ce979c905a906dc824c866e92f3f08ab13861443facd2eb21ea0d8045e"}
    for name, digest in pinned.items():
        assert hashlib.sha256((HERE / name).read_bytes()).hexdigest() == digest, (
            f"{name} changed: it must stay as plug-in authors wrote it (issue 12, item 5)")


def test_cpih_simulate_runs_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", str(SCENARIO), "--out", str(tmp_path), "-q"])
    assert code == 0, capsys.readouterr().err  # CPIH within the bound: safe
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario"]["adversary"]["strategy"] == DOTTED
    assert summary["scenario"]["adversary"]["params"] == {"pull": 0.75, "reach": 4.0,
                                                         "noise": 0.5}
    assert summary["safety"]["held"] is True
    assert (tmp_path / "trajectories.csv").stat().st_size > 0


def test_the_plugin_is_used_as_it_is_and_its_values_are_sent() -> None:
    scenario = load_scenario(SCENARIO)
    strategy = strategy_for(scenario)
    assert type(strategy) is PullTowardsOutlier and strategy.pull == 0.75
    result = simulate(scenario)
    assert result.sent is not None
    bad = list(result.byzantine)
    sent = result.sent[:, bad]  # what the Byzantine agents sent, per round
    assert np.all(np.isfinite(sent))
    # far from the Byzantine agents' own (initial) states: the plug-in chose them
    assert np.all(np.linalg.norm(sent - result.states[0, bad], axis=-1) > 1e-6)
    again = simulate(scenario)  # its noise comes from ctx.rng(): the same seed, the same run
    np.testing.assert_array_equal(again.states, result.states)


def test_one_receiver_at_a_time_equals_the_batch() -> None:
    """The agents ask ``value(ctx)`` per receiver; the simulator asks a batch; a plug-in with
    ``value`` only gives the same either way."""
    x = np.random.default_rng(1).uniform(0, 10, (7, 2))
    contexts = [AdversaryContext(round=3, sender=s, receiver=r, seed=7, states=x,
                                 initial_states=x, byzantine=frozenset({5, 6}),
                                 neighbours=tuple(range(7)), sizes=np.full(7, 0.5),
                                 observed=x + 0.1)
                for r in range(5) for s in (5, 6)]
    from cpih_net.sim.adversaries import AdversaryBatch

    batch = AdversaryBatch.of_contexts(contexts)
    plugin = PullTowardsOutlier(noise=1.0)
    got = np.array(batch_values(plugin, batch))
    want = np.array([strategy_value(PullTowardsOutlier(noise=1.0), c, DOTTED) for c in contexts])
    np.testing.assert_array_equal(got, want)


def test_cpih_sweep_runs_it(tmp_path: Path) -> None:
    out = tmp_path / "table.csv"
    code = main(["sweep", str(SCENARIO), "--grid", "rule.name=cpih,mean", "--seeds", "2",
                 "--jobs", "1", "--no-progress", "--out", str(out)])
    assert code in (0, 1)  # 1: the mean rule may be dragged out of the hull
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    assert {r["strategy"] for r in rows} == {DOTTED}
    assert {r["rule"] for r in rows} == {"cpih", "mean"}
    assert all(r.get("error", "") == "" for r in rows), rows
    cpih = [r for r in rows if r["rule"] == "cpih"]
    assert all(r["safety_held"] == "True" for r in cpih), cpih


def test_the_scenario_round_trips() -> None:
    scenario = load_scenario(SCENARIO)
    data = scenario_to_dict(scenario)
    assert "params" not in data["rule"]  # nothing new written into old files' summaries
    assert data["adversary"]["params"] == {"pull": 0.75, "reach": 4.0, "noise": 0.5}
