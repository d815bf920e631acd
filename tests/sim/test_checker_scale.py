"""The safety checker scales with the normal agents, and nothing the adversary sends moves it.

Two causes, both found by running honest and crafted scenarios at other scales than the
paper's (docs/results.md):

* the slack was an absolute ``1e-7``: a hull of size ``1e-3`` hid a violation of ``1e-6`` of
  its size, and a hull far from the origin saw rounding as violations;
* the hull of the normal initial states was built with a tolerance relative to the size of
  their *coordinates* (``1e-9 * max |x|``): at an offset of ``1e9`` a hull of size 1 collapsed
  (points within that tolerance merged), and honest runs "violated" safety by a third of it.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.sim.checks import HullDistance, RunMonitor, safety_tolerance
from cpih_net.sim.engine import simulate
from cpih_net.sim.scenario import scenario_from_dict


def _crafted(h: float, far: float, excess: float = 1e-6) -> dict[str, object]:
    return {
        "rounds": 1, "agents": 5, "dim": 1,
        "initial": {"distribution": "explicit",
                    "states": [[0.0], [h / 2], [h], [0.0], [0.0]]},
        "rule": {"name": "wmsr", "alpha": 1.0, "f": 1},
        "adversary": {"count": 2, "strategy": "tests.sim.failing_strategies:Crafted",
                      "params": {"far": far, "excess": excess}},
    }


@pytest.mark.parametrize("h", [1e-3, 1.0, 1e4])
@pytest.mark.parametrize("far", [1e8, 1e100, 1e300])
def test_a_violation_of_1e_6_of_the_hull_is_reported_whatever_the_adversary_sent(
        h: float, far: float) -> None:
    result = simulate(scenario_from_dict(_crafted(h, far)))
    assert result.sent is not None and np.nanmax(np.abs(result.sent)) == far
    s = result.safety
    # the top agent really left the hull by 1e-6 of its size (to rounding)
    assert s.max_violation == pytest.approx(1e-6 * h, rel=1e-6)
    assert not s.held and s.first_violation_round == 1
    assert s.tol < 1e-6 * h / 5
    assert s.hull_size == h and s.relative_tol == 1e-7


def test_the_same_crafted_run_inside_the_hull_holds() -> None:
    result = simulate(scenario_from_dict(_crafted(1e-3, 1e300, excess=-1e-6)))
    assert result.safety.held and result.safety.max_violation == 0.0


@pytest.mark.parametrize("rule", ["cpih", "cpih_self", "mean"])
@pytest.mark.parametrize(("offset", "size"), [(1e9, 1.0), (3e7, 1e-2), (1e12, 1e3),
                                              (0.0, 1e-6)])
def test_honest_runs_far_from_the_origin_or_tiny_hold(rule: str, offset: float,
                                                      size: float) -> None:
    s = scenario_from_dict({"rounds": 30, "agents": 7, "seed": 1, "rule": {"name": rule},
                            "initial": {"low": offset, "high": offset + size},
                            "imprecision": {"size": 0.1 * size}})
    safety = simulate(s).safety
    assert safety.held, (safety.max_violation, safety.tol)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1, 2, 3]),
       st.floats(-1e5, 1e5), st.floats(-6, 6))
def test_monitor_reports_1e_6_outside_and_nothing_inside(seed: int, d: int, ratio: float,
                                                         log_size: float) -> None:
    # hulls of any size, centred up to 1e5 of their sizes from the origin (further away,
    # 1e-6 of the size is within a few ulps of the coordinates and cannot be resolved)
    rng = np.random.default_rng(seed)
    size = 10.0 ** log_size
    offset = ratio * size
    x0 = offset + size * rng.uniform(-0.5, 0.5, (max(d + 2, 6), d))
    hull = HullDistance(x0)
    assert hull.size > 0
    monitor = RunMonitor(x0)
    # convex combinations are inside: never a violation
    weights = rng.dirichlet(np.ones(len(x0)), 40)
    monitor.record(1, weights @ x0)
    assert monitor.safety().held
    # a vertex pushed outward (away from the centroid) by 1e-6 of the hull's size
    vertex = x0[np.argmax(np.linalg.norm(x0 - x0.mean(axis=0), axis=1))]
    away = vertex - x0.mean(axis=0)
    out = vertex + 1e-6 * hull.size * away / np.linalg.norm(away)
    assert hull.one(out) > 0.5e-6 * hull.size  # really outside (at least half of that)
    monitor.record(2, np.vstack([weights[:3] @ x0, out]))
    s = monitor.safety()
    assert not s.held and s.first_violation_round == 2


def test_tolerance_comes_from_the_normal_initial_states_only() -> None:
    x0 = np.array([[0.0, 0.0], [1e-3, 0.0], [0.0, 1e-3]])
    monitor = RunMonitor(x0)
    before = monitor.tolerance
    assert before == safety_tolerance(x0, 1e-7) < 1e-9
    monitor.record(1, [[1e300, 1e300], [0.0, 0.0], [1e-4, 1e-4]])  # a flung normal agent
    assert monitor.tolerance == before and not monitor.safety().held
