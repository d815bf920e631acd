"""Fault kinds are classes with a registry: every list of kinds derives from it, old flat
tables still load, and a new kind is one class."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np
import pytest

from cpih_net.errors import ScenarioError
from cpih_net.sim import faults
from cpih_net.sim.engine import simulate
from cpih_net.sim.faults import FAULTS, FaultSpec, MessageDraws, make_fault
from cpih_net.sim.scenario import scenario_from_dict, scenario_to_dict
from orchestrator.faults import DRIVER_KINDS

#: one valid table per kind (the kinds' own fields only)
EXAMPLES = {
    "crash": {"targets": [1], "start": 2, "stop": 4},
    "pause": {"targets": [1], "start": 2, "stop": 4},
    "slow": {"targets": [1], "delay_ms": 5.0},
    "drop": {"targets": [0], "model": "gilbert_elliott", "p_bad": 0.3},
    "delay": {"delay_ms": 5.0, "jitter_ms": 2.0},
    "duplicate": {"p": 0.5},
    "reorder": {"p": 0.5},
    "corrupt": {"p": 0.5, "bytes": 2},
    "partition": {"groups": [[0, 1]]},
    "router_restart": {"start": 3, "down_ms": 100.0},
    "orchestrator_crash": {"start": 3, "down_ms": 100.0},
    "netem": {"netem": "delay 5ms"},
    "link_down": {"targets": [2]},
    "link_oneway": {"targets": [2]},
}

#: every field of the flat record of earlier versions, as `cpih campaign` wrote reproducers
LEGACY = {"targets": [1], "peers": [], "groups": [[0, 1]], "start": 2, "stop": 4, "p": 0.5,
          "model": "independent", "p_bad": 0.2, "r_good": 0.5, "loss_bad": 1.0,
          "loss_good": 0.0, "delay_ms": 3.0, "jitter_ms": 0.0, "bytes": 1, "down_ms": 500.0,
          "netem": "delay 20ms loss 5%"}


def test_every_list_of_kinds_derives_from_the_registry() -> None:
    assert set(EXAMPLES) == set(FAULTS) == set(faults.FAULT_KINDS)
    assert set(DRIVER_KINDS) == {k for k, c in FAULTS.items() if c.driven}
    assert set(faults.DEFAULT_RANDOM_KINDS) <= set(FAULTS)
    for kind, cls in FAULTS.items():
        assert kind == cls.KIND and cls.__doc__ and f"``{kind}``" in cls.__doc__


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_each_kind_loads_round_trips_and_describes_itself(kind: str) -> None:
    data = {"agents": 6, "inject": {"faults": [{"kind": kind, **EXAMPLES[kind]}]}}
    scenario = scenario_from_dict(data)
    [spec] = scenario.inject.faults
    assert type(spec) is FAULTS[kind] and spec.kind == kind
    assert scenario_from_dict(scenario_to_dict(scenario)) == scenario
    written = scenario_to_dict(scenario)["inject"]["faults"][0]
    assert set(written) == {"kind"} | {f.name for f in fields(spec) if f.init}
    assert spec.describe().startswith(kind)


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_a_flat_table_of_earlier_versions_still_loads(kind: str) -> None:
    table = {"kind": kind, **LEGACY}
    scenario = scenario_from_dict({"agents": 6, "inject": {"faults": [table]}})
    [spec] = scenario.inject.faults
    for f in fields(spec):
        if f.init:
            expected = LEGACY[f.name]
            got = getattr(spec, f.name)
            assert (list(map(list, got)) if f.name == "groups" else
                    list(got) if isinstance(got, tuple) else got) == expected


def test_a_field_no_kind_has_is_refused() -> None:
    with pytest.raises(ScenarioError, match=r"inject.faults\[0\].colour: unknown field"):
        scenario_from_dict({"inject": {"faults": [{"kind": "drop", "colour": "red"}]}})
    with pytest.raises(ScenarioError, match="not a parameter of a 'crash' fault"):
        make_fault("crash", targets=(1,), p=0.5)
    with pytest.raises(TypeError, match="make_fault"):
        FaultSpec()


@pytest.fixture
def blackout() -> Iterator[type[FaultSpec]]:
    """A kind written as a user would: one class (registered when it is defined)."""

    @dataclass(frozen=True)
    class Blackout(faults.LinkFault):
        """``blackout``: every message of the links it hits is lost while it lasts."""

        KIND: ClassVar[str] = "blackout"

        def on_message(self, index: int, m: MessageDraws) -> bool:
            m.dropped = True
            return True

    try:
        yield Blackout
    finally:
        del FAULTS["blackout"]


def test_a_new_kind_is_one_class(blackout: type[FaultSpec]) -> None:
    """Declared, loaded from a scenario, applied by the simulator (and, through link_fate, by
    the sending agent), described: nothing else was edited."""
    base = {"rounds": 4, "agents": 6, "rule": {"name": "mean"}}
    cut = scenario_from_dict({**base, "inject": {"faults": [
        {"kind": "blackout", "targets": [0], "start": 2, "stop": 3}]}})
    assert isinstance(cut.inject.faults[0], blackout)
    run = simulate(cut)
    assert run.counts["messages_blackout"] == 5  # agent 0's messages to the five others
    assert run.events[0]["fault"] == "blackout [0] -> all rounds 2..2"
    plain = simulate(scenario_from_dict(base))
    assert np.array_equal(run.states[:2], plain.states[:2])
    assert not np.array_equal(run.states[2:], plain.states[2:])
