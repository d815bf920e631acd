"""The distance-dependent imprecision model in the simulator: parameters, observations, the
regions built from them, attackers, sweeps and campaigns (``docs/imprecision.md``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cpih_net.errors import ScenarioError
from cpih_net.geometry.distance import distance_region
from cpih_net.sim.distance import pair_sizes
from cpih_net.sim.engine import simulate
from cpih_net.sim.faultsim import simulate_faulty
from cpih_net.sim.observe import observe, observe_many
from cpih_net.sim.scenario import scenario_from_dict
from orchestrator.campaign import draw_scenario, run_in_process

PAPER = {
    "seed": 0, "rounds": 30, "agents": 6, "dim": 2,
    "initial": {"distribution": "uniform", "low": 0.0, "high": 40.0},
    "network": {"topology": "complete"},
    "imprecision": {"kind": "box", "size": 0.0, "per_distance": 0.1},
    "rule": {"name": "cpih", "alpha": 0.5},
    "adversary": {"count": 1, "strategy": "static"},
}


def paper(**changes: object) -> dict[str, object]:
    data = json.loads(json.dumps(PAPER))
    for key, value in changes.items():
        table, _, name = key.partition("__")
        if name:
            data[table][name] = value
        else:
            data[table] = value
    return data


@pytest.mark.parametrize("value", [1.0, 1.5, -0.1, math.inf, math.nan])
def test_impossible_growth_is_a_scenario_error(value: float) -> None:
    with pytest.raises(ScenarioError, match="per_distance"):
        scenario_from_dict(paper(imprecision__per_distance=value))


def test_impossible_growth_exits_2_from_the_cli(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('rounds = 3\n[imprecision]\nper_distance = 1.0\n')
    done = subprocess.run([sys.executable, "-m", "cpih_net.cli", "simulate", str(path), "--out",
                           str(tmp_path / "o")], capture_output=True, text=True, check=False)
    assert done.returncode == 2
    assert "per_distance" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("kind", ["box", "ball"])
@pytest.mark.parametrize("model", ["uniform", "worst_case", "gaussian"])
def test_every_observation_lies_in_the_true_bound_and_its_region(kind: str, model: str) -> None:
    rng = np.random.default_rng(7)
    m, d = 400, 2
    xs = rng.uniform(-50, 50, (m, d)) * 10.0 ** rng.integers(-3, 3, (m, 1))
    xr = xs + rng.standard_normal((m, d)) * 10.0 ** rng.integers(-6, 2, (m, 1))
    a = rng.choice([0.0, 0.3], m)
    b = 0.3
    sizes = pair_sizes(kind, a, b, xs, xr)
    senders, receivers = np.arange(m), np.arange(m) + m
    seen = observe_many(model, 5, 2, senders, receivers, xs, kind=kind, sizes=sizes,
                        anchor=np.zeros(d))
    for k in range(m):
        # the batch is the one-by-one model, bit for bit
        one = observe(model, 5, 2, int(senders[k]), int(receivers[k]), xs[k], kind=kind,
                      size=float(sizes[k]), anchor=np.zeros(d))
        assert np.array_equal(one, seen[k])
        err = seen[k] - xs[k]
        norm = np.max(np.abs(err)) if kind == "box" else np.linalg.norm(err)
        assert norm <= sizes[k] * (1 + 1e-12) + 4e-16 * np.max(np.abs(xs[k]))  # + rounding
        region = distance_region(kind, xr[k], seen[k], float(a[k]), b)
        assert region.contains(xs[k]), (k, region, xs[k])


@pytest.mark.parametrize("kind", ["box", "ball"])
def test_the_faulty_loop_without_faults_is_the_plain_loop(kind: str) -> None:
    scenario = scenario_from_dict(paper(imprecision__kind=kind, rounds=4,
                                        adversary={"count": 1, "strategy": "hull_escape"}))
    plain = simulate(scenario)
    faulty = simulate_faulty(scenario).result
    assert np.array_equal(plain.states, faulty.states)
    assert np.any(plain.states[-1, :5] != plain.states[0, :5])


def test_constant_model_unchanged_by_a_zero_growth() -> None:
    base = paper(imprecision={"kind": "box", "size": 1.0})
    with_zero = paper(imprecision={"kind": "box", "size": 1.0, "per_distance": 0.0})
    one = simulate(scenario_from_dict(base))
    two = simulate(scenario_from_dict(with_zero))
    assert np.array_equal(one.states, two.states)


ATTACKS = [
    ("cpih_net.sim.adversaries_distance:DistanceLiar", {"mode": mode})
    for mode in ("own", "near", "far", "max", "collinear", "mixed")
] + [
    ("cpih_net.sim.adversaries_distance:DistanceLiar", {"mode": "far", "magnitude": 1e300}),
    ("static", {"point": [1e300, -1e300]}),
    ("static", {"point": [1e9, 1e9]}),
    ("evaluating", {"budget": 8}),
    ("hull_escape", {}),
]


def _attack(rule: str, kind: str, strategy: str, params: dict[str, object],
            rounds: int) -> None:
    scenario = scenario_from_dict(paper(
        rounds=rounds, imprecision={"kind": kind, "size": 0.0, "per_distance": 0.2},
        rule={"name": rule, "alpha": 0.5},
        adversary={"count": 1, "strategy": strategy, "params": params}))
    result = simulate(scenario)
    assert result.safety.held, (strategy, params, result.safety.max_violation)
    assert np.all(np.isfinite(result.states))


@pytest.mark.parametrize(("strategy", "params"), ATTACKS)
def test_no_attack_breaks_safety(strategy: str, params: dict[str, object]) -> None:
    _attack("cpih", "box", strategy, params, 2 if strategy == "evaluating" else 6)
    if strategy != "evaluating":  # balls of many radii: the general route, slower
        _attack("cpih_self", "ball", strategy, params, 3)


@pytest.mark.slow
@pytest.mark.parametrize("rule", ["cpih", "cpih_self"])
@pytest.mark.parametrize("kind", ["box", "ball"])
@pytest.mark.parametrize(("strategy", "params"), ATTACKS)
def test_no_attack_breaks_safety_every_rule_and_kind(rule: str, kind: str, strategy: str,
                                                     params: dict[str, object]) -> None:
    _attack(rule, kind, strategy, params, 10)


def test_cpih_converges_geometrically_for_a_small_growth() -> None:
    """a = 0, b = 0.01 on the paper's setting: below 1e-6 of the initial diameter within 25
    rounds and 1e-11 within 50 (no tolerance floor as the cluster shrinks: the numerics are
    relative to the honest spread), no violation (docs/results.md has the rates and where it
    stalls)."""
    scenario = scenario_from_dict(paper(rounds=50, imprecision__per_distance=0.01))
    result = simulate(scenario)
    history = np.asarray(result.agreement.diameter_history) / result.agreement.initial_diameter
    assert result.safety.held
    assert history[25] < 1e-6
    assert history[-1] < 1e-11


def test_sweep_over_the_growth(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('name = "d"\nrounds = 4\n[imprecision]\nkind = "ball"\n'
                    '[adversary]\ncount = 1\nstrategy = "static"\n')
    out = tmp_path / "table.csv"
    done = subprocess.run([sys.executable, "-m", "cpih_net.cli", "sweep", str(path), "--out",
                           str(out), "--grid", "imprecision.per_distance=0.0,0.1,0.3",
                           "--jobs", "1", "--no-progress"],
                          capture_output=True, text=True, check=False)
    assert done.returncode in (0, 2), done.stderr
    assert "Traceback" not in done.stderr
    table = out.read_text()
    assert table.count("\n") == 4 and "0.3" in table


def test_campaigns_draw_the_distance_model_and_run_it() -> None:
    drawn = [draw_scenario(14, i) for i in range(60)]
    growths = [s.imprecision.per_distance for s in drawn]
    assert any(g == 0 for g in growths) and any(g > 0 for g in growths)
    index = next(i for i, s in enumerate(drawn) if s.imprecision.per_distance > 0
                 and s.adversary.count > 0)
    from cpih_net.sim.scenario import scenario_to_dict

    outcome = run_in_process(index, scenario_to_dict(drawn[index]))
    assert not outcome.failed, outcome.detail
    assert outcome.imprecision.endswith("+distance")
    assert outcome.safe or not outcome.within_bound
