from __future__ import annotations

import numpy as np
import pytest

from cpih_net.sim.checks import (
    AgreementReport,
    HullDistance,
    RunMonitor,
    SafetyReport,
    diameter,
    verdict,
)


def test_hull_distance_is_euclidean_outside_and_zero_inside() -> None:
    d = HullDistance([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    out = d(np.array([[2.0, 2.0], [4.0, 4.0], [7.0, 2.0], [7.0, 8.0], [-1.0, -1.0]]))
    np.testing.assert_allclose(out, [0.0, 0.0, 3.0, 5.0, np.sqrt(2.0)])


def test_hull_distance_for_a_flat_hull() -> None:
    d = HullDistance([[0.0, 0.0], [2.0, 2.0], [1.0, 1.0]])
    assert d.one([1.5, 1.5]) == pytest.approx(0.0, abs=1e-12)
    assert d.one([1.0, -1.0]) == pytest.approx(np.sqrt(2.0))
    assert d.one([3.0, 3.0]) == pytest.approx(np.sqrt(2.0))
    assert HullDistance([[1.0, 1.0]]).one([1.0, 4.0]) == pytest.approx(3.0)


def test_hull_distance_1d_and_3d() -> None:
    assert HullDistance([[0.0], [2.0]]).one([5.0]) == pytest.approx(3.0)
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    assert HullDistance(cube).one([2.0, 0.5, 0.5]) == pytest.approx(1.0)


def test_diameter() -> None:
    assert diameter([[0.0, 0.0]]) == 0.0
    assert diameter([[0.0], [3.0], [-1.0]]) == 4.0
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 2))  # the hull shortcut must give the brute-force answer
    brute = max(np.linalg.norm(a - b) for a in x for b in x)
    assert diameter(x) == pytest.approx(brute)


def test_monitor_records_first_violation_and_history() -> None:
    m = RunMonitor([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]], safety_tol=1e-6)
    m.record(1, [[1.0, 0.5], [0.5, 0.5]])
    m.record(2, [[1.0, 0.5], [2.0, 2.0]], empty=1)
    m.record(3, [[1.0, 0.5], [3.0, 0.0]])
    s = m.safety()
    assert not s.held and s.first_violation_round == 2
    assert s.max_violation == pytest.approx(np.sqrt(2.0))  # (2, 2) is sqrt(2) from x + y = 2
    assert s.violation_history[:2] == (0.0, 0.0) and len(s.violation_history) == 4
    a = m.agreement()
    assert a.initial_diameter == pytest.approx(np.sqrt(8.0))
    assert a.final_diameter == pytest.approx(np.hypot(2.0, 0.5))
    assert a.held is None and m.empty_count == 1 and m.rounds == 3
    assert m.verdict() == "fail"


def test_tiny_excursions_within_tolerance_are_not_violations() -> None:
    m = RunMonitor([[0.0], [1.0]], safety_tol=1e-6, max_final_diameter=0.1)
    m.record(1, [[1.0 + 1e-9], [0.98]])
    assert m.safety().held and m.safety().max_violation > 0
    assert m.agreement().held and m.verdict() == "pass"


def _reports(safe: bool, agreed: bool | None) -> tuple[SafetyReport, AgreementReport]:
    s = SafetyReport(held=safe, max_violation=0.0, first_violation_round=None, tol=0.0,
                     violation_history=())
    a = AgreementReport(0.0, 0.0, 0.0, (), None if agreed is None else 1.0, agreed)
    return s, a


@pytest.mark.parametrize(("safe", "agreed", "expected"),
                         [(True, True, "pass"), (True, None, "unknown"), (True, False, "fail"),
                          (False, True, "fail"), (False, None, "fail")])
def test_verdict(safe: bool, agreed: bool | None, expected: str) -> None:
    assert verdict(*_reports(safe, agreed)) == expected


def test_polygon_shortcut_agrees_with_the_nearest_point() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        d = HullDistance(rng.uniform(0, 10, (7, 2)))
        assert d._edges is not None
        x = rng.uniform(-10, 20, (200, 2))
        exact = np.array([np.linalg.norm(d.hull.nearest(p - d.origin) + d.origin - p) for p in x])
        np.testing.assert_allclose(d(x), exact, atol=1e-9)


@pytest.mark.parametrize("exponent", [0, 300, 600, 900])
def test_the_checks_scale_exactly_and_are_never_vacuous(exponent: int) -> None:
    """Normal states near 1e200 had an infinite diameter (the squares of their differences
    overflowed), hence an infinite safety slack: a state far outside the hull passed. Every
    figure is now the unscaled one times the power of two, bit for bit."""
    rng = np.random.default_rng(exponent)
    base = rng.uniform(-1.0, 1.0, (7, 2))
    outside = np.array([[3.0, 0.0], [0.0, 0.0]])
    k = 2.0 ** exponent
    assert diameter(base * k) == diameter(base) * k
    assert np.array_equal(HullDistance(base * k)(outside * k), HullDistance(base)(outside) * k)
    for dim in (1, 2, 3):
        x0 = rng.uniform(-1.0, 1.0, (6, dim))
        monitor = RunMonitor(x0 * k)
        monitor.record(1, x0 * k)  # still at the start: safe
        far = x0.copy()
        far[0] = x0.max(axis=0) + 0.5  # half a unit outside in every coordinate
        monitor.record(2, far * k)
        safety = monitor.safety()
        assert safety.first_violation_round == 2 and np.isfinite(safety.tol)
        assert safety.max_violation == HullDistance(x0)(far)[0] * k > safety.tol
        agreement = monitor.agreement()
        assert agreement.initial_diameter == diameter(x0) * k
        assert np.isfinite(agreement.final_radius) and agreement.final_radius > 0
