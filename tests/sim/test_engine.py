from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cpih_net.cli import main
from cpih_net.errors import ScenarioError
from cpih_net.sim.adversaries import AdversaryContext
from cpih_net.sim.engine import agent_sizes, initial_states, rule_for, simulate, strategy_for
from cpih_net.sim.network import make_network
from cpih_net.sim.observe import observe
from cpih_net.sim.results import read_trajectories, write_outputs
from cpih_net.sim.rules import step_size
from cpih_net.sim.scenario import Scenario, with_overrides
from cpih_net.sim.step import agent_step
from cpih_net.sim.sweep import run_sweep, write_table

from .conftest import scenario

SMALL = dict(rounds=8, imprecision={"size": 0.5}, adversary={"count": 1, "strategy": "equivocate"})


def test_same_seed_same_run_other_seed_other_run() -> None:
    s = scenario(**SMALL, rule={"name": "cpih_self"})
    a, b = simulate(s), simulate(s)
    np.testing.assert_array_equal(a.states, b.states)
    assert {k: v for k, v in a.record().items() if k != "elapsed"} == \
        {k: v for k, v in b.record().items() if k != "elapsed"}
    c = simulate(with_overrides(s, ["seed=1"]))
    assert not np.array_equal(a.states, c.states)


def _replay(s: Scenario) -> np.ndarray:
    """The run rebuilt the way distributed agents do it: each receiver on its own, from the
    seed, in reverse order, through the public seam only (observe, strategy, agent_step)."""
    x = initial_states(s)
    n, d = x.shape
    bad = frozenset(s.byzantine_ids)
    net = make_network(s.network, n, x, s.seed)
    rule, strategy, sizes = rule_for(s), strategy_for(s), agent_sizes(s)
    anchor = x[[i for i in range(n) if i not in bad]].mean(axis=0)
    states = [x.copy()]
    for r in range(1, s.rounds + 1):
        cur, new = states[-1], states[-1].copy()
        alpha = step_size(s.rule.alpha, s.rule.schedule, r)
        for i in reversed([i for i in range(n) if i not in bad]):
            hood = net.neighbours[i]
            observed = np.array([
                cur[i] if j == i else np.full(d, np.nan) if j in bad else
                observe(s.imprecision.model, s.seed, r, j, i, cur[j], kind=s.imprecision.kind,
                        size=float(sizes[j]), anchor=anchor, sigma=s.imprecision.sigma)
                for j in hood
            ])
            values = observed.copy()
            for k, j in enumerate(hood):
                if j in bad:
                    values[k] = strategy.value(AdversaryContext(
                        round=r, sender=j, receiver=i, seed=s.seed, states=cur, initial_states=x,
                        byzantine=bad, neighbours=hood, sizes=sizes, kind=s.imprecision.kind,
                        observed=observed, rule=rule, alpha=alpha))
            new[i] = agent_step(rule, cur[i], values, hood.index(i), sizes=sizes[list(hood)],
                                kind=s.imprecision.kind, alpha=alpha).state
        states.append(new)
    return np.array(states)


@pytest.mark.parametrize(("rule", "strategy", "model"),
                         [("cpih", "hull_escape", "uniform"), ("centerpoint", "random", "gaussian"),
                          ("wmsr", "equivocate", "worst_case")])
def test_engine_matches_an_independent_replay_through_the_seam(
        rule: str, strategy: str, model: str) -> None:
    s = scenario(rounds=6, agents=7, imprecision={"size": 0.7, "model": model},
                 rule={"name": rule}, adversary={"count": 2, "strategy": strategy},
                 network={"topology": "ring", "k": 6})
    np.testing.assert_array_equal(simulate(s).states, _replay(s))


@pytest.mark.parametrize("topology", ["complete", "ring", "erdos_renyi", "geometric", "knn"])
def test_every_topology_runs(topology: str) -> None:
    s = scenario(rounds=5, agents=9, network={"topology": topology, "k": 4, "radius": 6.0,
                                              "p": 0.6},
                 rule={"name": "wmsr"}, adversary={"count": 1})
    r = simulate(s)
    assert r.states.shape == (6, 9, 2)
    assert len(r.resilience.nodes) == 8


def test_initial_states_from_every_source(tmp_path: Path) -> None:
    x = initial_states(scenario(agents=50, initial={"low": 2.0, "high": 3.0}))
    assert x.shape == (50, 2) and x.min() >= 2.0 and x.max() <= 3.0
    g = initial_states(scenario(agents=400, dim=1,
                                initial={"distribution": "gaussian", "center": [7.0],
                                         "scale": 2.0}))
    assert abs(g.mean() - 7.0) < 0.4 and abs(g.std() - 2.0) < 0.3
    explicit = [[0.0, 1.0], [2.0, 3.0]]
    np.testing.assert_array_equal(
        initial_states(scenario(agents=2, initial={"distribution": "explicit",
                                                   "states": explicit})), explicit)
    path = tmp_path / "x.csv"
    path.write_text("# x, y\n0, 1\n2 3\n")
    s = scenario(agents=2, initial={"distribution": "file", "path": str(path)})
    np.testing.assert_array_equal(initial_states(s), explicit)
    with pytest.raises(ScenarioError, match=r"initial\.path: .* needs 3 of dimension 2"):
        initial_states(scenario(agents=3, initial={"distribution": "file", "path": str(path)}))


def test_per_agent_sizes() -> None:
    s = scenario(rounds=3, agents=4, imprecision={"sizes": [0.0, 0.1, 0.2, 0.3]},
                 rule={"name": "cpih_self"})
    np.testing.assert_array_equal(agent_sizes(s), [0.0, 0.1, 0.2, 0.3])
    assert simulate(s).safety.held


def test_bad_user_strategy_values_are_reported() -> None:
    s = scenario(rounds=2, adversary={"count": 1, "strategy": "static",
                                      "params": {"point": [1.0, 2.0, 3.0]}})
    with pytest.raises(ValueError, match="coordinates"):
        simulate(s)


def test_outputs(tmp_path: Path) -> None:
    r = simulate(scenario(**SMALL, name="outputs"))
    written = write_outputs(r, tmp_path / "out")
    names = {p.name for p in written}
    assert {"summary.json", "trajectories.csv", "trajectories.png", "metrics.png",
            "instance.png"} <= names
    for p in written:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    for key in ("verdict", "rule", "seed", "rounds", "safety", "agreement",
                "empty_safe_region_rounds", "scenario"):
        assert key in summary
    assert set(summary["safety"]) >= {"held", "max_violation", "first_violation_round"}
    assert len(summary["agreement"]["diameter_history"]) == 9
    assert summary["scenario"]["name"] == "outputs"
    assert with_overrides(Scenario(), []) != r.scenario
    from cpih_net.sim.scenario import scenario_from_dict
    assert scenario_from_dict(summary["scenario"]) == r.scenario  # enough to reproduce
    states, byzantine = read_trajectories(tmp_path / "out" / "trajectories.csv")
    np.testing.assert_array_equal(states, r.states)
    assert byzantine == (5,)
    header = (tmp_path / "out" / "trajectories.csv").read_text().splitlines()[0]
    assert header == "round,agent,role,x0,x1"


def test_records_are_dataframe_friendly() -> None:
    r = simulate(scenario(rounds=3, rule={"name": "mean"}))
    rows = r.trajectory_records()
    assert len(rows) == 4 * 6 and rows[0] == {"round": 0, "agent": 0, "role": "normal",
                                              "x0": r.states[0, 0, 0], "x1": r.states[0, 0, 1]}
    rec = r.record()
    assert all(isinstance(v, str | int | float | bool | None) for v in rec.values())


def _toml(tmp_path: Path, text: str) -> str:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


def test_cli_simulate_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ok = _toml(tmp_path, 'rounds = 5\n[rule]\nname = "mean"\n[checks]\nmax_final_diameter = 100.0\n')
    assert main(["simulate", ok, "--out", str(tmp_path / "a"), "--no-plots"]) == 0
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["verdict"] == "pass"
    assert "pass" in capsys.readouterr().out
    # the plain mean is dragged out of the hull by one far outlier
    assert main(["simulate", ok, "--out", str(tmp_path / "b"), "--no-plots", "--rounds", "7",
                 "--seed", "3", "--set", "adversary.count=1", "--set",
                 "adversary.params.distance=5"]) == 1
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["verdict"] == "fail" and summary["rounds"] == 7 and summary["seed"] == 3
    assert summary["safety"]["first_violation_round"] == 1
    assert main(["simulate", ok, "--out", str(tmp_path / "c"), "--set", "rule.alhpa=1"]) == 2
    assert "rule.alhpa: unknown field" in capsys.readouterr().err
    assert main(["simulate", str(tmp_path / "none.toml"), "--out", str(tmp_path / "d")]) == 2


def test_sweep_in_process_and_on_two_cores(tmp_path: Path) -> None:
    """The workers (allocator tuned by ``keep_freed_memory``) give the in-process records."""
    base = scenario(rounds=4, adversary={"count": 1})
    grid: dict[str, list[object]] = {"rule.name": ["mean", "wmsr", "cpih"],
                                     "imprecision.size": [0.0, 0.5]}
    one = run_sweep(base, grid, [0, 1], jobs=1, progress=False)
    two = run_sweep(base, grid, [0, 1], jobs=2, progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "elapsed"} for r in rows]  # noqa: E731
    assert strip(one) == strip(two)
    assert [(r["rule.name"], r["imprecision.size"], r["seed"]) for r in one][:3] == \
        [("mean", 0.0, 0), ("mean", 0.0, 1), ("mean", 0.5, 0)]
    path = write_table(one, tmp_path / "t.csv")
    lines = path.read_text().splitlines()
    assert len(lines) == 13 and lines[0].startswith("rule.name,imprecision.size,name,rule,")


def test_sweep_records_errors_per_point() -> None:
    rows = run_sweep(scenario(rounds=2), {"rule.f": [0, -1]}, [0], jobs=1, progress=False)
    assert rows[0]["verdict"] != "error" and rows[1]["verdict"] == "error"
    assert "rule.f" in rows[1]["error"]


def test_cli_sweep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = _toml(tmp_path, "rounds = 3\nagents = 5\n")
    out = tmp_path / "sweep.csv"
    code = main(["sweep", base, "--grid", "rule.name=mean,wmsr", "--seeds", "0:2",
                 "--out", str(out), "--jobs", "1", "--no-progress"])
    assert code == 0
    assert len(out.read_text().splitlines()) == 5
    assert "4 runs" in capsys.readouterr().out
    assert main(["sweep", base, "--grid", "rule.nme=mean", "--out", str(out),
                 "--no-progress"]) == 2
    assert main(["sweep", base, "--seeds", "x", "--out", str(out)]) == 2


@pytest.mark.parametrize("dim", [1, 3])
def test_outputs_in_1d_and_3d(tmp_path: Path, dim: int) -> None:
    r = simulate(scenario(rounds=3, dim=dim, agents=5, rule={"name": "wmsr"},
                          adversary={"count": 1}))
    names = {p.name for p in write_outputs(r, tmp_path)}
    assert {"trajectories.png", "metrics.png", "trajectories.csv"} <= names
    assert "instance.png" not in names  # the instance picture is 2D only
    assert (tmp_path / "trajectories.csv").read_text().splitlines()[0].count(",x") == dim


def test_zero_rounds() -> None:
    r = simulate(scenario(rounds=0))
    assert r.states.shape == (1, 6, 2) and r.empty.shape == (0, 6)
    assert r.verdict == "unknown" and r.snapshot is None
    assert r.agreement.final_diameter == r.agreement.initial_diameter
