"""Values beyond the resilience bound can push states and regions to the largest floats: the
run must still be judged (no traceback, no plug-in failure of a built-in strategy), and a state
that is not a point at all must count as a violation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from cpih_net.geometry.boxes import _slow_chebyshev_centre
from cpih_net.geometry.polytope import ConvexPolytope
from cpih_net.sim.checks import HullDistance, RunMonitor
from cpih_net.sim.engine import simulate
from cpih_net.sim.scenario import scenario_from_dict


def test_a_state_that_is_not_finite_is_a_violation() -> None:
    hull = HullDistance([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    out = hull([[0.2, 0.2], [np.nan, 0.0], [np.inf, 0.5], [2.0, 0.0]])
    assert out[:3].tolist() == [0.0, np.inf, np.inf] and out[3] == pytest.approx(1.0)
    assert hull.worst([[0.2, 0.2], [0.1, np.nan]]) == np.inf
    monitor = RunMonitor(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    monitor.record(1, np.array([[0.1, 0.1], [np.nan, np.nan], [0.0, 0.5]]))
    safety = monitor.safety()
    assert not safety.held and safety.first_violation_round == 1
    assert safety.max_violation == np.inf


def test_a_ring_qhull_cannot_build_falls_back_to_a_point_of_it() -> None:
    ring = np.array([[1e300, 1e300], [1.0000000000000002e300, 1e300],
                     [1e300, 1.0000000000000002e300]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from scipy.spatial import QhullError

        with pytest.raises(QhullError):
            ConvexPolytope.polygon(ring, 1e-9)
        centre = _slow_chebyshev_centre(ring, 1e-9)
    assert centre is not None
    assert np.all(centre >= ring.min(axis=0)) and np.all(centre <= ring.max(axis=0))
    # a ring whose mean overflows: no point, the agent stays (empty)
    huge = np.array([[1.7e308, 1.7e308], [1.79e308, 1.7e308], [1.7e308, 1.79e308]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert _slow_chebyshev_centre(huge, 1e-9) is None


#: campaign seed 15 run 16 as drawn when it was found (draws change as the registries grow)
SEED_15_RUN_16 = {
    "name": "campaign-15-p16", "seed": 833892555, "rounds": 19, "agents": 10, "dim": 2,
    "initial": {"distribution": "gaussian", "scale": 1.0},
    "network": {"topology": "ring", "k": 8},
    "imprecision": {"kind": "box", "size": 0.4210474120770479, "model": "worst_case"},
    "rule": {"name": "cpih_memory", "alpha": 1.0},
    "adversary": {"count": 4, "strategy": "evaluating"},
    "output": {"plots": False},
}


@pytest.mark.slow  # 25-55 s: the default suite keeps the cheaper far-float regressions above
def test_campaign_seed_15_run_16_is_judged() -> None:
    """Four evaluating attackers in a ring of ten (beyond the bound): once every hostile
    candidate overflowed (the attacker raised on an empty choice), a memory agent went to NaN
    (the checker called it safe) and qhull failed on its region near 1e290."""
    scenario = scenario_from_dict(SEED_15_RUN_16)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = simulate(scenario)
    assert run.resilience.failing  # beyond the bound: unsafe is allowed, unjudged is not
    assert np.all(np.isfinite(run.states))
    assert run.verdict in ("pass", "fail")
    assert max(run.safety.violation_history) > 1e100  # the attackers did reach the far floats
