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


@pytest.mark.parametrize("magnitude", [8e307, 1.7e308])
def test_the_checks_judge_normal_states_spread_beyond_the_largest_float(magnitude: float) -> None:
    """Normal states spread over more than the largest float: their diameter is infinite, so
    the slack was infinite and a state far outside passed (near 8e307); beyond 2^1023 the
    frame's power of two was 2^1024 = inf, every scaled coordinate 0 and every figure NaN (a
    state inside was a violation). Both are decided in the hull's frame now."""
    rng = np.random.default_rng(7)
    for dim in (1, 2, 3):
        x0 = rng.uniform(-1.0, 1.0, (6, dim))
        x0[0], x0[1] = -1.0, 1.0  # a diameter of at least 2 * magnitude: not a float
        start = x0 * magnitude
        inside = x0.mean(axis=0, keepdims=True) * magnitude
        monitor = RunMonitor(start)
        monitor.record(1, np.repeat(inside, 6, axis=0))
        assert monitor.safety().held, dim
        far = start.copy()
        far[2] = 0.05 * magnitude
        far[2, 0] = 1.02 * magnitude if magnitude < 1.7e308 else np.finfo(float).max
        monitor.record(2, far)
        safety = monitor.safety()
        assert safety.first_violation_round == 2, dim
        assert safety.max_violation > 0.01 * magnitude


@pytest.mark.parametrize("scale", [1e200, 1e307, 1.7e308])
def test_the_attackers_placed_from_far_normal_states_send_finite_values(scale: float) -> None:
    """The hull's radius of normal states near 1e200 overflowed (its squares), so the
    ``static`` attacker sent ``inf``, and ``equivocate``'s unit direction was the zero vector
    (a norm of ``inf``), so it sent the receiver's own state: weaker attackers than the ones
    the scenario asks for."""
    from cpih_net.sim.adversaries import InitialSummary, make_strategy

    rng = np.random.default_rng(3)
    states = rng.uniform(-1.0, 1.0, (7, 2)) * scale
    summary = InitialSummary.of(states, frozenset({6}))
    assert np.all(np.isfinite(summary.anchor)) and np.isfinite(summary.spread)
    assert summary.spread >= 0.4 * scale
    static = make_strategy("static")._target(2, summary)
    assert np.all(np.isfinite(static))
    # beyond the normal states in the direction (1, 1), as at any scale
    assert ((static / scale).sum() > (states[:6] / scale).sum(axis=1).max()) or np.all(
        np.abs(static) >= np.finfo(float).max / 2)
    equivocate = make_strategy("equivocate")
    for receiver in range(6):
        pushed = equivocate._push(states, summary.anchor, receiver, summary.spread)
        assert np.all(np.isfinite(pushed)), receiver
        # pushed away from the centroid, beyond the receiver (unless clipped at max / 2)
        away = np.dot((pushed - states[receiver]) / scale, (states[receiver] - summary.anchor) / scale)
        assert away > 0 or np.any(np.abs(pushed) >= np.finfo(float).max / 2), receiver
