"""Guard against the name lists drifting apart again (issue 12, item 6).

Every registered rule, strategy, safe-point rule and fault kind is accepted by the scenario
loader, runs, is documented (``cpih simulate --help``, the module's table, or docs/), and is
named by at least one test besides this file. Unknown names and bad parameters are refused
with the accepted ones listed, and ``cpih simulate`` exits 2 on them.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

import cpih_net.sim.adversaries as adversaries
import cpih_net.sim.rules as rules
from cpih_net.cli import main
from cpih_net.errors import ScenarioError
from cpih_net.geometry.safepoint import SAFE_POINT_RULES
from cpih_net.sim.adversaries import STRATEGIES
from cpih_net.sim.engine import simulate
from cpih_net.sim.faults import FAULT_KINDS
from cpih_net.sim.rules import RULES
from cpih_net.sim.scenario import scenario_from_dict

ROOT = Path(__file__).resolve().parents[2]
THIS = Path(__file__).resolve()


def _help(capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--help"])
    assert info.value.code == 0
    return capsys.readouterr().out


def _named_in_other_tests(name: str) -> list[Path]:
    pattern = re.compile(rf"""["'=,]{re.escape(name)}["',\s\]]""")
    return [p for p in (ROOT / "tests").rglob("*.py")
            if p.resolve() != THIS and pattern.search(p.read_text(encoding="utf-8"))]


def _docs() -> str:
    return "\n".join(p.read_text(encoding="utf-8")
                     for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))])


# --------------------------------------------------------------------------- rules


@pytest.mark.parametrize("name", list(RULES))
def test_every_rule_loads_runs_and_is_documented(name: str, capsys: pytest.CaptureFixture[str]
                                                 ) -> None:
    scenario = scenario_from_dict({"rounds": 2, "agents": 5, "rule": {"name": name},
                                   "imprecision": {"size": 0.2}, "adversary": {"count": 1},
                                   "output": {"plots": False}})
    result = simulate(scenario)
    assert result.record()["rule"] == name
    assert result.states.shape == (3, 5, 2)
    assert re.search(rf"^  {name}\(", _help(capsys), re.M), f"{name} not in cpih simulate --help"
    assert f"``{name}``" in (rules.__doc__ or ""), f"{name} not in the table of sim/rules.py"
    assert _named_in_other_tests(name), f"no test besides this one names the rule {name!r}"


@pytest.mark.parametrize("safe_point", SAFE_POINT_RULES)
def test_every_safe_point_rule_loads_runs_and_is_documented(
        safe_point: str, capsys: pytest.CaptureFixture[str]) -> None:
    for name, entry in RULES.items():
        if "safe_point" in entry.parameters:
            scenario = scenario_from_dict({"rounds": 1, "agents": 5, "rule": {
                "name": name, "safe_point": safe_point}, "imprecision": {"size": 0.2}})
            assert simulate(scenario).states.shape == (2, 5, 2)
    assert safe_point in _help(capsys).splitlines()[-1]
    assert _named_in_other_tests(safe_point)


# --------------------------------------------------------------------------- strategies


@pytest.mark.parametrize("name", list(STRATEGIES))
def test_every_strategy_loads_runs_and_is_documented(
        name: str, capsys: pytest.CaptureFixture[str]) -> None:
    params = {"budget": 4, "random": 2} if name == "evaluating" else {}
    scenario = scenario_from_dict({"rounds": 2, "agents": 5, "imprecision": {"size": 0.2},
                                   "adversary": {"count": 1, "strategy": name,
                                                 "params": params}})
    result = simulate(scenario)
    assert result.record()["strategy"] == name
    assert result.sent is not None
    assert re.search(rf"^  {name}\(", _help(capsys), re.M), f"{name} not in cpih simulate --help"
    assert f"``{name}``" in (adversaries.__doc__ or ""), f"{name} not in sim/adversaries.py"
    assert _named_in_other_tests(name), f"no test besides this one names the strategy {name!r}"


def test_every_strategy_parameter_is_accepted_with_its_default() -> None:
    for name, entry in STRATEGIES.items():
        defaults = {k: (list(p.default) if isinstance(p.default, tuple) else p.default)
                    for k, p in entry.parameters.items() if p.default is not None}
        scenario_from_dict({"adversary": {"count": 1, "strategy": name, "params": defaults}})
    from cpih_net.sim.scenario import RuleConfig

    fields = {f.name for f in dataclasses.fields(RuleConfig)}
    for name, entry in RULES.items():
        given = {k: p.default for k, p in entry.parameters.items()
                 if k not in ("safe_point", "level", "f")}
        # a parameter named like a field of [rule] is given there, the others in [rule.params]
        rule = {"name": name, **{k: v for k, v in given.items() if k in fields},
                "params": {k: v for k, v in given.items() if k not in fields}}
        scenario_from_dict({"rule": rule})


# --------------------------------------------------------------------------- fault kinds


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_every_fault_kind_is_accepted_documented_and_tested(kind: str) -> None:
    scenario = scenario_from_dict({"agents": 5, "rounds": 4, "inject": {
        "random": {"count": 1, "kinds": [kind]}}})
    assert scenario.inject.random.kinds == (kind,)
    assert re.search(rf"`{kind}`|\b{kind}\b", _docs()), f"fault kind {kind!r} not in the docs"
    assert _named_in_other_tests(kind), f"no test besides this one names the fault kind {kind!r}"


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(("data", "accepted"), [
    ({"rule": {"name": "median"}}, list(RULES)),
    ({"rule": {"safe_point": "deepest"}}, list(SAFE_POINT_RULES)),
    ({"adversary": {"count": 1, "strategy": "sneaky"}}, list(STRATEGIES)),
    ({"adversary": {"count": 1, "strategy": "drift", "params": {"sped": 1}}}, ["speed"]),
    ({"rule": {"name": "wmsr", "params": {"g": 1}}}, ["f"]),
    ({"inject": {"random": {"count": 1, "kinds": ["meteor"]}}}, list(FAULT_KINDS)),
])
def test_an_unknown_name_lists_what_is_accepted(data: dict[str, object],
                                                accepted: list[str]) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    for name in accepted:
        assert name in str(info.value), (name, str(info.value))


@pytest.mark.parametrize("text", [
    '[rule]\nname = "median"\n',
    '[adversary]\ncount = 1\nstrategy = "drift"\n[adversary.params]\nspeed = "fast"\n',
    '[rule]\nname = "cpih"\nsafe_point = "deepest"\n',
])
def test_cpih_simulate_exits_2_on_bad_names(text: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    assert main(["simulate", str(path), "--out", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cpih simulate: error: ") and "Traceback" not in err
    assert "must be" in err or "takes no parameter" in err


def test_no_list_of_names_is_written_by_hand_in_the_package() -> None:
    """No tuple or list of the names in code (a numpydoc ``name : {...}`` line documents one
    parameter, and ``SafePointRule`` is the one ``Literal`` of the safe-point rules)."""
    listing = re.compile(r"""["']cpih["'],\s*["']cpih_self["']|["']static["'],\s*["']drift["']"""
                         r"""|["']chebyshev["'],\s*["']nearest["']""")
    offenders = []
    for package in ("cpih_net", "agents", "orchestrator"):
        for p in (ROOT / package).rglob("*.py"):
            text = p.read_text(encoding="utf-8")
            for match in listing.finditer(text):  # one per line or all on one line
                start = text.rfind("\n", 0, match.start()) + 1
                line = text[start:text.find("\n", match.start())]
                documented = re.match(r"\s*\w+ : \{", line)
                if "Literal[" not in line and not documented:
                    offenders.append(f"{p.relative_to(ROOT)}: {line.strip()}")
    assert not offenders, offenders
