from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cpih_net.errors import InvalidInputError, ScenarioError
from cpih_net.sim.rules import RULES
from cpih_net.sim.scenario import (
    Scenario,
    apply_overrides,
    load_scenario,
    parse_override,
    scenario_from_dict,
    scenario_to_dict,
    with_overrides,
)


def test_empty_scenario_has_documented_defaults() -> None:
    s = scenario_from_dict({})
    assert s == Scenario()
    assert (s.agents, s.dim, s.rounds, s.seed) == (6, 2, 100, 0)
    assert s.network.topology == "complete"
    assert s.rule.name == "cpih"
    assert s.byzantine_ids == ()


def test_byzantine_ids_default_to_the_last_agents() -> None:
    s = scenario_from_dict({"agents": 7, "adversary": {"count": 2}})
    assert s.byzantine_ids == (5, 6)
    s = scenario_from_dict({"agents": 7, "adversary": {"count": 2, "ids": [3, 0]}})
    assert s.byzantine_ids == (0, 3)


def test_scenario_error_is_a_value_error() -> None:
    assert issubclass(ScenarioError, InvalidInputError)
    assert issubclass(ScenarioError, ValueError)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"roundz": 3}, "roundz: unknown field (did you mean 'rounds'?)"),
        ({"rule": {"alhpa": 0.5}}, "rule.alhpa: unknown field (did you mean 'alpha'?)"),
        ({"adversary": {"params": 3}}, "adversary.params: must be a table"),
        ({"rule": "cpih"}, "rule: must be a table"),
        ({"rounds": "ten"}, "rounds: must be an integer"),
        ({"rounds": True}, "rounds: must be an integer"),
        ({"rule": {"alpha": "big"}}, "rule.alpha: must be a number"),
        ({"rule": {"alpha": float("nan")}}, "rule.alpha: must be finite"),
        ({"rule": {"alpha": 1.5}}, "rule.alpha: must be in (0, 1]"),
        ({"rule": {"name": "cpihh"}}, "rule.name: must be one of"),
        ({"output": {"plots": 1}}, "output.plots: must be true or false"),
        ({"imprecision": {"size": -1}}, "imprecision.size: must be >= 0"),
        ({"imprecision": {"sizes": [1, -2]}}, "imprecision.sizes[1]: must be >= 0"),
        ({"imprecision": {"sizes": "1"}}, "imprecision.sizes: must be an array"),
        ({"imprecision": {"sizes": [1.0, 2.0]}}, "imprecision.sizes: must have one size per agent"),
        ({"imprecision": {"model": "laplace"}}, "imprecision.model: must be one of"),
        ({"dim": 4}, "dim: must be 1, 2 or 3"),
        ({"agents": 0}, "agents: must be > 0"),
        ({"adversary": {"count": 6}}, "adversary.count: must be less than agents"),
        ({"adversary": {"count": 1, "ids": [9]}}, "adversary.ids[0]: must be an agent id"),
        ({"adversary": {"count": 2, "ids": [1]}}, "adversary.ids: has 1 entries but count is 2"),
        ({"adversary": {"strategy": "sneaky"}}, "adversary.strategy: must be one of"),
        ({"adversary": {"count": 1, "strategy": "drift", "params": {"sped": 1}}},
         "adversary.params.sped: strategy 'drift' takes no parameter 'sped' (it takes speed)"),
        ({"adversary": {"count": 1, "strategy": "drift", "params": {"speed": "fast"}}},
         "adversary.params.speed: must be a number, got 'fast'"),
        ({"adversary": {"count": 1, "strategy": "static", "params": {"point": [1, "a"]}}},
         "adversary.params.point: must be an array of numbers or none"),
        ({"adversary": {"count": 1, "strategy": "mimic", "params": {"then": "sneaky"}}},
         "adversary.params.then_params: unknown strategy 'sneaky' (choose from 'static'"),
        ({"adversary": {"count": 1, "strategy": "mimic", "params": {"then_params": {"speed": 1}}}},
         "adversary.params.then_params.speed: strategy 'hull_escape' takes no parameter"),
        ({"rule": {"safe_point": "deepest"}},
         "rule.safe_point: must be one of 'chebyshev', 'nearest', 'centroid'"),
        ({"rule": {"name": "wmsr", "params": {"g": 1}}},
         "rule.params.g: update rule 'wmsr' takes no parameter 'g' (it takes f)"),
        ({"rule": {"name": "mean", "params": {"f": 1}}}, "rule.params.f: give it as rule.f"),
        ({"rule": {"params": 3}}, "rule.params: must be a table"),
        ({"initial": {"distribution": "explicit"}}, "initial.states: is required"),
        ({"initial": {"distribution": "explicit", "states": [[0, 0]] * 5}},
         "initial.states: must have 6 states"),
        ({"initial": {"distribution": "explicit", "states": [[0, 0]] * 5 + [[1]]}},
         "initial.states[5]: must have 2 coordinates"),
        ({"initial": {"low": 3, "high": 1}}, "initial.high: must be greater than low"),
        ({"network": {"topology": "edges"}}, "network.path: is required"),
        ({"network": {"topology": "knn", "k": 6}}, "network.k: must be less than agents"),
        ({"network": {"p": 2}}, "network.p: must be in [0, 1]"),
        ({"checks": {"max_final_diameter": -1}}, "checks.max_final_diameter: must be >= 0"),
    ],
)
def test_invalid_fields_are_named(data: dict[str, Any], message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    assert str(info.value).startswith(message), str(info.value)


def test_strategy_parameters_are_checked_only_when_there_are_adversaries() -> None:
    """As at run time, where a run without adversaries never builds the strategy."""
    s = scenario_from_dict({"adversary": {"count": 0, "params": {"speed": 1}}})
    assert s.adversary.params == {"speed": 1}
    with pytest.raises(ScenarioError, match=r"adversary.strategy: must be one of"):
        scenario_from_dict({"adversary": {"count": 0, "strategy": "sneaky"}})


def test_integers_are_accepted_for_floats_and_integral_floats_for_ints() -> None:
    s = scenario_from_dict({"rule": {"alpha": 1}, "rounds": 10.0})
    assert s.rule.alpha == 1.0 and isinstance(s.rule.alpha, float)
    assert s.rounds == 10 and isinstance(s.rounds, int)


scenario_dicts = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**32),
        "rounds": st.integers(0, 10_000),
        "rule": st.fixed_dictionaries(
            {"name": st.sampled_from(list(RULES)), "alpha": st.floats(0.01, 1.0)},
            optional={"f": st.integers(0, 3), "level": st.integers(1, 4)},
        ),
        "imprecision": st.fixed_dictionaries(
            {"size": st.floats(0, 5), "kind": st.sampled_from(["box", "ball"])}
        ),
        "adversary": st.fixed_dictionaries(
            {"count": st.integers(0, 2)},
            optional={"params": st.dictionaries(st.sampled_from(["distance", "magnitude"]),
                                                st.floats(0, 3))},
        ),
        "checks": st.fixed_dictionaries({}, optional={"max_final_diameter": st.floats(0, 9)}),
    }
)


@given(scenario_dicts)
def test_round_trip_through_plain_dicts(data: dict[str, Any]) -> None:
    s = scenario_from_dict(data)
    plain = scenario_to_dict(s)
    assert scenario_from_dict(plain) == s
    assert plain["rule"]["name"] == data["rule"]["name"]


def test_parse_override_values() -> None:
    assert parse_override("rounds=50") == ("rounds", 50)
    assert parse_override("rule.name=centerpoint") == ("rule.name", "centerpoint")
    assert parse_override("rule.name='cpih'") == ("rule.name", "cpih")
    assert parse_override("output.plots=false") == ("output.plots", False)
    assert parse_override(" imprecision.sizes = [1, 2.5] ") == ("imprecision.sizes", [1, 2.5])
    with pytest.raises(ScenarioError, match="key=value"):
        parse_override("rounds")


def test_apply_overrides_does_not_touch_the_input() -> None:
    data = {"rule": {"alpha": 0.5}}
    out = apply_overrides(data, ["rule.alpha=0.1", ("adversary.params.point", [1, 2])])
    assert data == {"rule": {"alpha": 0.5}}
    assert out == {"rule": {"alpha": 0.1}, "adversary": {"params": {"point": [1, 2]}}}
    with pytest.raises(ScenarioError, match=r"^rule\.alpha: is not a table"):
        apply_overrides(out, ["rule.alpha.x=1"])


def test_with_overrides_validates() -> None:
    s = with_overrides(Scenario(), ["rule.name=mean", "rounds=7"])
    assert (s.rule.name, s.rounds) == ("mean", 7)
    with pytest.raises(ScenarioError, match=r"^rule\.alhpa: unknown field"):
        with_overrides(s, ["rule.alhpa=0.3"])


def test_load_scenario_resolves_relative_paths(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "edges.txt").write_text("0 1\n")
    path = tmp_path / "s.toml"
    path.write_text(
        'name = "x"\nagents = 3\n[network]\ntopology = "edges"\npath = "sub/edges.txt"\n'
    )
    s = load_scenario(path, ["seed=4"])
    assert Path(s.network.path) == (tmp_path / "sub" / "edges.txt").resolve()
    assert s.seed == 4 and s.name == "x"


def test_load_scenario_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("rounds = = 3\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
    bad.write_text("[rule]\nalpha = 2\n")
    with pytest.raises(ScenarioError, match=r"^rule\.alpha: must be in \(0, 1\]"):
        load_scenario(bad)
