"""The two findings the project stands on, as tests.

1. CPIH never leaves the hull of the normal initial states while the number of Byzantine
   neighbours is within the sharp bound ``F <= ceil(N / (d + 1)) - 1``, whatever the strategy.
2. The centerpoint baseline does leave it under imprecision in the paper's setting (and does
   not without imprecision).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cpih_net.sim.adversaries import STRATEGIES
from cpih_net.sim.engine import simulate
from cpih_net.sim.network import sharp_bound
from cpih_net.sim.scenario import Scenario, load_scenario, scenario_from_dict

PAPER = Path(__file__).resolve().parents[2] / "examples" / "paper"
CHEAP_STRATEGIES = sorted(set(STRATEGIES) - {"omniscient", "evaluating"})


def random_scenario(
    seed: int,
    *,
    rounds: int,
    dims: tuple[int, ...] = (1, 2),
    kinds: tuple[str, ...] = ("box", "ball"),
    rules: tuple[str, ...] = ("cpih", "cpih_self"),
) -> Scenario:
    """A random complete-graph scenario with as many Byzantine agents as the sharp bound allows."""
    rng = np.random.default_rng(seed)
    d = int(rng.choice(dims))
    n = int(rng.integers(d + 2, 10 if d < 3 else 6))
    f = sharp_bound(n, d)
    return scenario_from_dict({
        "seed": seed,
        "rounds": rounds,
        "agents": n,
        "dim": d,
        "initial": {"high": float(rng.uniform(5, 40))},
        "imprecision": {"kind": str(rng.choice(kinds)),
                        "size": float(rng.uniform(0.0, 1.5)),
                        "model": str(rng.choice(["uniform", "worst_case", "gaussian"]))},
        "rule": {"name": str(rng.choice(rules)),
                 "alpha": float(rng.uniform(0.2, 1.0)),
                 "safe_point": str(rng.choice(["chebyshev", "nearest", "centroid"]))},
        "adversary": {"count": f, "strategy": str(rng.choice(CHEAP_STRATEGIES))},
        "checks": {"safety_tol": 1e-7},
    })


@pytest.mark.parametrize("seed", range(24))
def test_cpih_never_violates_safety_within_the_bound(seed: int) -> None:
    s = random_scenario(seed, rounds=6)
    r = simulate(s)
    assert r.resilience.all_sharp
    assert r.safety.held, (s, r.safety)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(24, 224))
def test_cpih_never_violates_safety_within_the_bound_many(seed: int) -> None:
    s = random_scenario(seed, rounds=25)
    r = simulate(s)
    assert r.safety.held, (s, r.safety)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_cpih_never_violates_safety_in_3d(seed: int) -> None:
    # 3D safe regions are costly today (balls and self-trust take minutes per round): boxes,
    # the paper's rule, one round
    s = random_scenario(seed, rounds=1, dims=(3,), kinds=("box",), rules=("cpih",))
    assert simulate(s).safety.held


def test_cpih_withstands_the_omniscient_adversary() -> None:
    s = scenario_from_dict({"rounds": 4, "agents": 7, "imprecision": {"size": 0.5},
                            "rule": {"name": "cpih_self"},
                            "adversary": {"count": 2, "strategy": "omniscient",
                                          "params": {"directions": 6}}})
    assert simulate(s).safety.held


def test_one_adversary_more_than_the_bound_breaks_a_rule_that_trusted_it() -> None:
    # Control for the tests above: the same machinery does detect violations. With F above
    # the bound the Byzantine majority of a neighbourhood drags a plain average out at once.
    s = scenario_from_dict({"rounds": 3, "agents": 6, "rule": {"name": "mean"},
                            "adversary": {"count": 2, "strategy": "collude", "params": {"ramp": 1}}})
    r = simulate(s)
    assert not r.safety.held and r.safety.first_violation_round == 1


def test_centerpoint_leaves_the_hull_under_imprecision_in_the_papers_setting() -> None:
    s = load_scenario(PAPER / "centerpoint-imprecise.toml", [("rounds", 60)])
    assert (s.agents, s.dim, s.adversary.count, s.imprecision.kind) == (6, 2, 1, "box")
    r = simulate(s)
    assert r.resilience.all_paper  # within the bound: the failure is the method's
    assert not r.safety.held
    assert r.safety.max_violation > 0.5  # far beyond the tolerance of 1e-7


def test_centerpoint_is_safe_without_imprecision_in_the_papers_setting() -> None:
    r = simulate(load_scenario(PAPER / "centerpoint-exact.toml", [("rounds", 60)]))
    assert r.safety.held and r.safety.max_violation == 0.0
    assert r.agreement.final_diameter < 1e-3 * r.agreement.initial_diameter


@pytest.mark.parametrize("name", ["cpih-delta-0.5", "cpih-delta-1", "cpih-delta-1.5"])
def test_paper_cpih_examples_stay_in_the_hull(name: str) -> None:
    r = simulate(load_scenario(PAPER / f"{name}.toml", [("rounds", 40)]))
    assert r.safety.held
    assert r.agreement.final_diameter < r.agreement.initial_diameter


@pytest.mark.slow
def test_cpih_cluster_grows_with_delta() -> None:
    finals = [simulate(load_scenario(PAPER / f"{name}.toml", [("rounds", 300)]))
              for name in ("cpih-delta-0.5", "cpih-delta-1", "cpih-delta-1.5")]
    assert all(r.safety.held for r in finals)
    sizes = [r.agreement.final_diameter for r in finals]
    assert sizes[0] < sizes[1] < sizes[2], sizes
