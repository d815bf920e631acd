"""Reference hashes of a few runs, computed with the code before the one round loop (issue
12): the redesign changed no bit of them. ``bench/golden.py`` checks every shipped example
the same way against a saved directory; this keeps a cheap subset in the suite.

A deliberate change of results must update these hashes, saying why in the commit.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from cpih_net.sim.engine import simulate
from cpih_net.sim.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[2]


def _hash(a: np.ndarray | None) -> str:
    assert a is not None
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


@pytest.mark.parametrize(("name", "states", "empty", "sent"), [
    ("cpih-delta-1", "c57dfe6434c011db", "af9ee9430055e927", "27554b5039dd9a84"),
    ("centerpoint-imprecise", "25412e2cf9c53bb8", "834a709ba2534ebe", "27554b5039dd9a84"),
])
def test_paper_examples_twelve_rounds(name: str, states: str, empty: str, sent: str) -> None:
    run = simulate(load_scenario(ROOT / "examples" / "paper" / f"{name}.toml", [("rounds", 12)]))
    assert (_hash(run.states), _hash(run.empty), _hash(run.sent)) == (states, empty, sent)


def test_every_fault_example() -> None:
    run = simulate(load_scenario(ROOT / "examples" / "faults" / "every-fault.toml"))
    assert (_hash(run.states), _hash(run.empty)) == ("45c9978f9ea2b470", "9b2e42331e3af4c7")


#: campaign seed 7, runs 0 and 3 as main drew them when these hashes were taken (campaign
#: draws change as the registries grow: the scenarios are kept, not the draw)
DRAWN = [json.loads(line) for line in
         (ROOT / "tests" / "sim" / "golden_draws.jsonl").read_text().splitlines()]


@pytest.mark.parametrize(("index", "states", "empty"), [
    (0, "6c7416a0f43baf74", "efbb03b7a7f6fd3c"),
    (1, "22b1aec5fc989445", "b753b12c68162212"),
])
def test_drawn_campaign_scenarios(index: int, states: str, empty: str) -> None:
    run = simulate(scenario_from_dict(DRAWN[index]))
    assert (_hash(run.states), _hash(run.empty)) == (states, empty)
