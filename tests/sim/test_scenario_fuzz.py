"""The scenario loader under fuzzed input: every bad scenario is a ScenarioError naming its field.

Hypothesis builds TOML-like tables from the real field names with hostile values (wrong types,
NaN and infinities, negative and huge numbers, nested junk) mixed with valid ones, so that
validation is exercised past the first field. Whatever comes in, the loader either returns a
scenario whose derived quantities are usable (finite initial states, a network) or raises a
:class:`~cpih_net.errors.ScenarioError` whose message starts with the dotted name of a field
that is in the input; never another exception (a ``TypeError``, ``OverflowError``,
``MemoryError`` or a numpy error would be a traceback in ``cpih simulate``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cpih_net.errors import ScenarioError
from cpih_net.sim.engine import initial_states
from cpih_net.sim.network import make_network
from cpih_net.sim.scenario import Scenario, parse_override, scenario_from_dict, with_overrides

SECTIONS: dict[str, dict[str, st.SearchStrategy[Any]]] = {
    "": {"name": st.just("fuzz"), "seed": st.integers(0, 2**32), "rounds": st.integers(0, 5),
         "agents": st.integers(1, 9), "dim": st.integers(1, 3)},
    "initial": {"distribution": st.sampled_from(["uniform", "gaussian", "explicit"]),
                "low": st.floats(-1e3, 1e3), "high": st.floats(-1e3, 1e3),
                "center": st.lists(st.floats(-10, 10), max_size=3),
                "scale": st.floats(0.01, 10),
                "states": st.lists(st.lists(st.floats(-5, 5), min_size=1, max_size=3),
                                   max_size=9)},
    "network": {"topology": st.sampled_from(["complete", "ring", "erdos_renyi", "geometric",
                                             "knn"]),
                "k": st.integers(1, 8), "p": st.floats(0, 1), "radius": st.floats(0.1, 20),
                "directed": st.booleans()},
    "imprecision": {"kind": st.sampled_from(["box", "ball"]), "size": st.floats(0, 2),
                    "sizes": st.lists(st.floats(0, 2), max_size=9),
                    "model": st.sampled_from(["uniform", "worst_case", "gaussian"]),
                    "sigma": st.floats(0.01, 2)},
    "rule": {"name": st.sampled_from(["cpih", "cpih_self", "mean", "wmsr"]),
             "alpha": st.floats(0.01, 1), "schedule": st.sampled_from(["constant", "inverse"]),
             "safe_point": st.sampled_from(["chebyshev", "nearest"]), "f": st.integers(0, 3),
             "level": st.integers(1, 5)},
    "adversary": {"count": st.integers(0, 3), "ids": st.lists(st.integers(0, 8), max_size=3),
                  "strategy": st.sampled_from(["static", "drift", "random"]),
                  "params": st.just({})},
    "checks": {"safety_tol": st.floats(0, 1e-3), "max_final_diameter": st.floats(0, 10)},
    "output": {"trajectories": st.booleans(), "plots": st.booleans()},
    "inject": {"faults": st.just([{"kind": "drop", "p": 0.5}]),
               "random": st.just({"count": 1})},
}

JUNK: st.SearchStrategy[Any] = st.recursive(
    st.one_of(st.booleans(), st.integers(-2**80, 2**80), st.text(max_size=6),
              st.floats(allow_nan=True, allow_infinity=True),
              st.sampled_from([math.nan, math.inf, -math.inf, -1, 0, 1e12, 1e300, -1e300,
                               2**63, 10**20, 1.7e308, -0.0, "", "1e12"])),
    lambda inner: st.one_of(st.lists(inner, max_size=3),
                            st.dictionaries(st.text(max_size=4), inner, max_size=3)),
    max_leaves=6)


@st.composite
def tables(draw: st.DrawFn) -> dict[str, Any]:
    data: dict[str, Any] = {}
    for section, fields in SECTIONS.items():
        if section and draw(st.integers(0, 3)) == 0:
            continue  # leave the section out
        if section and draw(st.integers(0, 9)) == 0:
            data[section] = draw(JUNK)  # a section that is not a table
            continue
        table: dict[str, Any] = {}
        for name, good in fields.items():
            choice = draw(st.integers(0, 5))
            if choice == 0:
                continue
            table[name] = draw(JUNK) if choice == 1 else draw(good)
        if draw(st.integers(0, 15)) == 0:
            table[draw(st.text(min_size=1, max_size=5))] = draw(JUNK)  # an unknown field
        if section:
            data[section] = table
        else:
            data.update(table)
    return data


def _names_a_field_of(data: dict[str, Any], message: str) -> bool:
    """Whether ``message`` starts with a dotted field path (``rule.alpha: ...``,
    ``inject.faults[0].p: ...``) whose first part is a key of ``data``."""
    return any(message.startswith(f"{key}:") or message.startswith(f"{key}.")
               or message.startswith(f"{key}[") for key in data)


def _usable(s: Scenario) -> None:
    if s.initial.distribution in ("uniform", "gaussian", "explicit"):
        x = initial_states(s)
        assert x.shape == (s.agents, s.dim) and np.all(np.isfinite(x))
        network = make_network(s.network, s.agents, x, s.seed)
        assert len(network.neighbours) == s.agents


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tables())
def test_loader_accepts_or_names_the_field(data: dict[str, Any]) -> None:
    try:
        s = scenario_from_dict(data)
    except ScenarioError as exc:
        assert _names_a_field_of(data, str(exc)), (str(exc), data)
        return
    _usable(s)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["rounds", "agents", "dim", "seed", "rule.alpha", "rule.level",
                        "imprecision.size", "initial.low", "initial.high", "initial.scale",
                        "network.k", "adversary.count", "checks.safety_tol",
                        "imprecision.sizes", "initial.center"]),
       st.one_of(JUNK, st.text(max_size=12)))
def test_set_overrides_accept_or_name_the_field(key: str, raw: Any) -> None:
    base = scenario_from_dict({"rounds": 2})
    text = f"{key}={raw!s}" if isinstance(raw, str) else f"{key}={raw!r}"
    try:
        s = with_overrides(base, [parse_override(text)])
    except ScenarioError as exc:
        # the field itself, or (for a conflict between two fields of one table, e.g.
        # initial.low = 10 against high = 10) the other field of the same table
        table = key.split(".")[0]
        assert str(exc).startswith((f"{key}:", f"{key}[", table + ":", table + ".",
                                    "override")), str(exc)
        return
    _usable(s)


def test_a_few_hostile_tables_by_hand() -> None:
    cases = {
        "rounds": {"rounds": 1e12}, "agents": {"agents": 10**9},
        "dim": {"dim": math.inf}, "seed": {"seed": -1},
        "initial.high": {"initial": {"low": -1.7e308, "high": 1.7e308}},
        "initial.scale": {"initial": {"distribution": "gaussian", "scale": 1e308}},
        "imprecision.size": {"imprecision": {"size": math.nan}},
        "rule.level": {"rule": {"level": 0}},
        "network.k": {"network": {"k": -3}},
        "adversary.params": {"adversary": {"params": [1, 2]}},
        "checks": {"checks": 5},
    }
    for field, data in cases.items():
        try:
            scenario_from_dict(data)
        except ScenarioError as exc:
            assert str(exc).startswith(f"{field}: "), (field, str(exc))
        else:
            raise AssertionError(f"{data} was accepted")
