"""Honest verdicts and clear errors (issue 9, item 5): one regression test per cause.

* a strategy plug-in that cannot be imported (a syntax error), whose constructor raises, that
  raises while the run goes on, or that returns a wrong-shaped or non-finite value ended in a
  traceback and exit 1 ("violated"); now a one-line error and exit 2 in ``cpih simulate``
  (with and without faults), ``cpih sweep`` (an error row) and ``cpih campaign``; the two
  in-process simulators disagreed (one raised, one silently dropped non-finite values);
* ``observe_many`` inferred the dimension from the number of pairs: with every sender exact
  there are none, and the reshape of an empty array raised ``ValueError``;
* absurd sizes ended in a MemoryError part-way;
* ``rule.level`` below what the bound needs was not seen by the resilience check.

(``cpih run`` has its own tests in tests/runtime/test_plugin_failure.py.)
"""

from __future__ import annotations

import csv
import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cpih_net.cli import main
from cpih_net.errors import CpihError, PluginError, ScenarioError
from cpih_net.sim.engine import simulate
from cpih_net.sim.faultsim import simulate_faulty
from cpih_net.sim.observe import observe_many
from cpih_net.sim.scenario import load_scenario, scenario_from_dict

PLUGINS = "tests.sim.failing_strategies"
BASE = """
name = "verdicts"
rounds = 4
agents = 6
[imprecision]
size = 0.5
[adversary]
count = 1
strategy = "static"
[output]
plots = false
"""
DROP = 'inject.faults=[{kind = "drop", p = 0.2}]'


@pytest.fixture
def base(tmp_path: Path) -> str:
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    return str(path)


@pytest.fixture
def broken_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A plug-in module with a syntax error, importable as ``broken_plugin``."""
    (tmp_path / "broken_plugin.py").write_text(textwrap.dedent("""
        class Strategy:
            def value(self, ctx)
                return ctx.states[ctx.receiver]
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    return "broken_plugin:Strategy"


def _one_line_error(err: str, command: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err
    errors = [line for line in lines if line.startswith(f"cpih {command}: error:")]
    assert errors, err
    return errors[0]


FAILING = [
    (f"{PLUGINS}:Boom", "raised in round 2: RuntimeError: the plug-in exploded"),
    (f"{PLUGINS}:BoomOnBuild", "building it failed: KeyError"),
    (f"{PLUGINS}:WrongShape", "returned array([0., 0., 0.]) in round 1, expected 2 finite"),
    (f"{PLUGINS}:NotNumbers", "returned 'far away' in round 1, expected 2 finite"),
    (f"{PLUGINS}:BatchTooShort", "returned 4 values in round 1 for 5 receivers"),
]


@pytest.mark.parametrize("faults", [False, True], ids=["simulate", "faulty"])
@pytest.mark.parametrize(("strategy", "message"), FAILING)
def test_failing_plugin_is_one_line_and_exit_2(base: str, tmp_path: Path, strategy: str,
                                               message: str, faults: bool,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    extra = ["--set", DROP] if faults else []
    code = main(["simulate", base, "--out", str(tmp_path / "out"), "--no-plots", "-q",
                 "--set", f"adversary.strategy={strategy}", *extra])
    line = _one_line_error(capsys.readouterr().err, "simulate")
    assert code == 2
    assert f"adversary.strategy: {strategy!r}" in line or "adversary.strategy: strategy" in line
    assert message in line


def test_plugin_with_a_syntax_error(base: str, tmp_path: Path, broken_module: str,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", base, "--out", str(tmp_path / "out"), "--no-plots",
                 "--set", f"adversary.strategy={broken_module}"])
    line = _one_line_error(capsys.readouterr().err, "simulate")
    assert code == 2
    assert "importing 'broken_plugin' failed: SyntaxError" in line and "line 3" in line


@pytest.mark.parametrize("strategy", [f"{PLUGINS}:NotNumbers", f"{PLUGINS}:WrongShape"])
def test_both_simulators_refuse_garbage_the_same_way(strategy: str) -> None:
    s = scenario_from_dict({"rounds": 3, "adversary": {"count": 1, "strategy": strategy,
                                                       "params": {}}})
    with pytest.raises(PluginError) as plain:
        simulate(s)
    with pytest.raises(PluginError) as faulty:
        simulate_faulty(s)
    assert str(plain.value) == str(faulty.value)


def test_a_non_finite_value_is_a_dropped_message_not_a_failed_plugin() -> None:
    """NaN or infinity is what a hostile sender may put in a message: the receiver drops it
    and counts it (tests/faults/test_one_loop.py has the details), on both entry points."""
    s = scenario_from_dict({"rounds": 5, "adversary": {
        "count": 1, "strategy": f"{PLUGINS}:NonFinite", "params": {"kind": "inf", "at": 3}}})
    assert simulate(s).counts["messages_non_finite"] == simulate_faulty(s).counts[
        "messages_non_finite"] == 3 * 5


def test_sweep_records_a_failed_plugin_as_an_error_row_and_exits_2(
        base: str, tmp_path: Path, broken_module: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sweep.csv"
    code = main(["sweep", base, "--out", str(out), "--jobs", "1", "--no-progress", "--grid",
                 f"adversary.strategy=static,{PLUGINS}:Boom,{broken_module}"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "2 of 3 runs could not be judged" in err
    rows = list(csv.DictReader(out.open()))
    assert [r["verdict"] for r in rows] == ["unknown", "error", "error"]
    assert "raised in round 2: RuntimeError" in rows[1]["error"]
    assert "SyntaxError" in rows[2]["error"] and "\n" not in rows[2]["error"]


def test_sweep_on_two_workers_records_the_same_rows(base: str, tmp_path: Path) -> None:
    out = tmp_path / "sweep.csv"
    code = main(["sweep", base, "--out", str(out), "--jobs", "2", "--no-progress", "--grid",
                 f"adversary.strategy=static,{PLUGINS}:Boom"])
    assert code == 2
    assert [r["verdict"] for r in csv.DictReader(out.open())] == ["unknown", "error"]


def test_campaign_with_a_failing_plugin_exits_2(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["campaign", "--runs", "4", "--seed", "1", "--jobs", "2", "--quiet", "--dim", "1",
                 "--out", str(tmp_path), "--strategy", f"{PLUGINS}:Boom"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "could not be judged: adversary.strategy:" in err
    doc = json.loads((tmp_path / "campaign.json").read_text())
    failed = [o for o in doc["outcomes"] if o["failed"]]
    assert failed and doc["failed_runs"] == len(failed)
    assert all("the plug-in exploded" in o["detail"] for o in failed)


def test_campaign_refuses_a_plugin_that_cannot_load(broken_module: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["campaign", "--runs", "2", "--seed", "1", "--quiet",
                 "--strategy", broken_module])
    line = _one_line_error(capsys.readouterr().err, "campaign")
    assert code == 2 and "SyntaxError" in line


# --------------------------------------------------------------------------- observe_many


@pytest.mark.parametrize(("model", "kind"), [("worst_case", "box"), ("gaussian", "box"),
                                             ("uniform", "ball"), ("worst_case", "ball")])
@pytest.mark.parametrize("point", [[1e9], [-5.0], [3.0]])
def test_exact_states_with_a_per_pair_model_and_two_static_adversaries(
        model: str, kind: str, point: list[float]) -> None:
    # the instance of the issue: 1D, size 0, worst_case, two static Byzantine agents
    s = scenario_from_dict({"rounds": 3, "agents": 7, "dim": 1,
                            "imprecision": {"size": 0.0, "model": model, "kind": kind},
                            "adversary": {"count": 2, "strategy": "static",
                                          "params": {"point": point}}})
    result = simulate(s)
    assert result.states.shape == (4, 7, 1) and result.safety.held
    assert np.array_equal(simulate_faulty(s).result.states, result.states)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_observe_many_of_no_pairs_keeps_the_dimension(d: int) -> None:
    out = observe_many("worst_case", 0, 1, [], [], np.empty((0, d)), kind="box", sizes=[],
                       anchor=np.zeros(d))
    assert out.shape == (0, d)


def test_observe_many_refuses_mismatched_pairs() -> None:
    with pytest.raises(CpihError, match="do not describe the same pairs"):
        observe_many("worst_case", 0, 1, [0, 1], [2, 2], np.zeros((3, 2)), kind="box",
                     sizes=[1.0, 1.0], anchor=np.zeros(2))


# --------------------------------------------------------------------------- sizes


@pytest.mark.parametrize(("override", "field"), [
    ("rounds=1e12", "rounds"), ("rounds=1000000000000", "rounds"),
    ("agents=1000000", "agents"), ("agents=20000", "agents"),
    ("rounds=50000000", "rounds"),  # within the round limit, beyond the trajectory budget
    ("initial.low=-1.7e308,initial.high=1.7e308", "initial.high"),  # high - low overflows
])
def test_absurd_sizes_are_refused_up_front_naming_the_field(base: str, override: str,
                                                            field: str) -> None:
    with pytest.raises(ScenarioError, match=rf"^{field}: "):
        load_scenario(base, override.split(","))


@pytest.mark.parametrize("args", [["--rounds", "1000000000000"], ["--set", "rounds=1e12"],
                                  ["--set", "agents=100000"]])
def test_absurd_sizes_on_the_command_line(base: str, tmp_path: Path, args: list[str],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    for command in (["simulate", base, "--out", str(tmp_path / "o")],
                    ["sweep", base, "--out", str(tmp_path / "t.csv"), "--no-progress"],
                    ["run", base, "--out", str(tmp_path / "r")]):
        assert main([*command, *args]) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and "MemoryError" not in err
        assert ": error: rounds: " in err or ": error: agents: " in err


def test_gaussian_scale_that_overflows_is_refused() -> None:
    with pytest.raises(ScenarioError, match=r"^initial\.scale: "):
        scenario_from_dict({"initial": {"distribution": "gaussian", "scale": 1e307}})


# --------------------------------------------------------------------------- rule.level


def test_level_below_the_bound_is_seen_by_the_resilience_check(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "level.toml"
    path.write_text(BASE.replace('strategy = "static"',
                                 'strategy = "static"\nparams = { point = [1e3, 1e3] }')
                    + "[rule]\nlevel = 1\n")
    out = tmp_path / "out"
    code = main(["simulate", str(path), "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    res = summary["resilience"]
    assert res["all_meet_sharp_bound"] is False and res["all_meet_paper_bound"] is False
    assert res["rule_level"] == 1 and res["level_lowers_bound"] == [0, 1, 2, 3, 4]
    assert "rule.level = 1" in res["warning"] and "rule.level = 1" in err
    assert all(n["sharp_bound"] == 0 and n["default_sharp_bound"] == 1 for n in res["nodes"])
    if code == 1:  # it did violate safety here: the summary must not claim the bound held
        assert summary["safety"]["held"] is False


def test_default_and_high_levels_keep_the_bound() -> None:
    for level, sharp in ((None, True), (2, True), (6, True)):
        rule = {"name": "cpih"} if level is None else {"name": "cpih", "level": level}
        s = scenario_from_dict({"rounds": 1, "rule": rule, "adversary": {"count": 1}})
        res = simulate(s).resilience
        assert res.all_sharp is sharp and res.warning() is None
    with pytest.raises(ScenarioError, match=r"^rule\.level: must be at most agents"):
        scenario_from_dict({"rule": {"level": 7}})
    # other rules have no level: the bound stays CPIH's default
    s = scenario_from_dict({"rounds": 1, "rule": {"name": "mean", "level": 1},
                            "adversary": {"count": 1}})
    assert simulate(s).resilience.all_sharp
