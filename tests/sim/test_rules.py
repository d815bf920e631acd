from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cpih_net.errors import InvalidInputError, ScenarioError
from cpih_net.geometry import ConvexPolytope, cpih_region
from cpih_net.sim.network import sharp_bound
from cpih_net.sim.observe import observe
from cpih_net.sim.rules import (
    RULES,
    CpihRule,
    Rule,
    UpdateRule,
    VaidyaGargRule,
    make_rule,
    step_size,
)
from cpih_net.sim.step import agent_step, build_regions


def _target(rule: UpdateRule, own: np.ndarray, values: np.ndarray, i: int) -> np.ndarray:
    out = rule.target(own, values, i)
    assert out is not None
    return out


def test_every_rule_satisfies_the_protocol() -> None:
    for name in RULES:
        rule = make_rule(name)
        assert isinstance(rule, UpdateRule)
        assert rule.name == name


def test_make_rule_errors() -> None:
    with pytest.raises(InvalidInputError, match="unknown update rule"):
        make_rule("median")
    with pytest.raises(InvalidInputError, match="choose from 'cpih', 'cpih_self', 'centerpoint'"):
        make_rule("median")
    with pytest.raises(InvalidInputError,
                       match=r"rule.f: update rule 'cpih' takes no parameter 'f' "
                             r"\(it takes safe_point, level\)"):
        make_rule("cpih", f=1)
    with pytest.raises(InvalidInputError, match="takes no parameter 'self_trust'"):
        make_rule("cpih", self_trust=True)  # that is the rule cpih_self
    with pytest.raises(InvalidInputError,
                       match=r"rule.safe_point: must be 'chebyshev' or 'nearest' or 'centroid'"):
        make_rule("cpih", safe_point="deepest-ish")
    with pytest.raises(InvalidInputError, match=r"rule.f: must be an integer, got '1'"):
        make_rule("wmsr", f="1")
    with pytest.raises(InvalidInputError, match=r"rule.level: must be an integer or none"):
        make_rule("cpih_self", level=1.5)
    with pytest.raises(InvalidInputError, match="unknown safe point rule 'x'"):
        CpihRule(safe_point="x")  # the class checks it too, built directly


def test_a_rule_is_a_frozen_value_whose_fields_are_its_parameters() -> None:
    assert make_rule("cpih_self", level=2) == CpihRule(level=2, self_trust=True)
    assert hash(make_rule("wmsr", f=2)) == hash(make_rule("wmsr", f=2))
    assert make_rule("wmsr", f=2) != make_rule("wmsr", f=1)
    assert repr(make_rule("vaidya_garg", f=3)) == "VaidyaGargRule(f=3, safe_point='chebyshev')"
    with pytest.raises(dataclasses.FrozenInstanceError):
        make_rule("wmsr").f = 4  # type: ignore[misc]
    assert {name: list(entry.parameters) for name, entry in RULES.items()} == {
        "cpih": ["safe_point", "level"], "cpih_self": ["safe_point", "level"],
        "centerpoint": ["safe_point"], "vaidya_garg": ["f", "safe_point"], "wmsr": ["f"],
        "mean": [],
        "cpih_memory": ["f", "level", "max_vertices", "gain", "witnesses"],
        "cpih_estimate": ["f", "level", "max_vertices", "gain", "witnesses"]}


def test_a_new_rule_is_one_class() -> None:
    """Defining the class registers it; the scenario loader and the engine then take it,
    its own parameters from ``[rule.params]``."""
    from cpih_net.sim.engine import rule_for, simulate
    from cpih_net.sim.scenario import scenario_from_dict

    @dataclasses.dataclass(frozen=True)
    class Towards(Rule, name="towards_test_only"):
        """Move towards a fixed point (a test rule)."""

        point: tuple[float, ...] = (0.0, 0.0)
        f: int = 0

        def target(self, own_state, values, self_index, regions=None):  # type: ignore[no-untyped-def]
            return np.asarray(self.point, dtype=np.float64)

    try:
        s = scenario_from_dict({"rounds": 3, "rule": {"name": "towards_test_only",
                                                     "params": {"point": [1, 2]}},
                                "adversary": {"count": 1}})
        assert rule_for(s) == Towards(point=[1, 2], f=1)  # type: ignore[arg-type]
        assert simulate(s).record()["rule"] == "towards_test_only"
        with pytest.raises(ScenarioError, match=r"rule.params.point: must be an array of numbers"):
            scenario_from_dict({"rule": {"name": "towards_test_only", "params": {"point": "x"}}})
        with pytest.raises(ScenarioError, match=r"rule.params.f: give it as rule.f"):
            scenario_from_dict({"rule": {"name": "towards_test_only", "params": {"f": 1}}})
        with pytest.raises(TypeError, match="registered twice"):
            type("Again", (Rule,), {}, name="towards_test_only")
    finally:
        del RULES._entries["towards_test_only"]


def test_mean() -> None:
    values = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 6.0]])
    np.testing.assert_allclose(_target(make_rule("mean"), values[0], values, 0), [1.0, 2.0])


def test_wmsr_drops_extremes_per_coordinate() -> None:
    rule = make_rule("wmsr", f=1)
    values = np.array([[0.0, 5.0], [1.0, 4.0], [2.0, 3.0], [100.0, -100.0], [-1.0, 6.0]])
    # x: own 0; drop 100 (largest above) and -1 (smallest below): mean(0, 1, 2) = 1
    # y: own 5; drop 6 above and -100 below: mean(5, 4, 3) = 4
    np.testing.assert_allclose(_target(rule, values[0], values, 0), [1.0, 4.0])
    # with fewer values above than f, only those are dropped: 10 goes, and 1 and 2 below
    column = np.array([[9.0], [10.0], [1.0], [2.0], [3.0]])
    np.testing.assert_allclose(_target(make_rule("wmsr", f=2), column[0], column, 0), [6.0])


def test_wmsr_stays_within_the_normal_range_in_1d() -> None:
    rng = np.random.default_rng(0)
    rule = make_rule("wmsr", f=2)
    for _ in range(50):
        normal = rng.uniform(0, 1, (5, 1))
        values = np.vstack([normal, rng.uniform(-50, 50, (2, 1))])
        t = rule.target(normal[0], values, 0)
        assert t is not None and normal.min() - 1e-12 <= t[0] <= normal.max() + 1e-12


def _brute_force_safe_area(points: np.ndarray, f: int) -> ConvexPolytope:
    hulls = [ConvexPolytope.from_vertices(points[list(c)])
             for c in itertools.combinations(range(len(points)), len(points) - f)]
    A = np.vstack([h.A for h in hulls])
    b = np.concatenate([h.b for h in hulls])
    return ConvexPolytope.from_halfspaces(A, b)


@pytest.mark.parametrize("seed", range(12))
def test_vaidya_garg_safe_area_is_the_tukey_region(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, f = int(rng.integers(5, 9)), int(rng.integers(1, 3))
    points = rng.uniform(0, 10, (n, 2))
    fast = VaidyaGargRule(f=f).safe_area(points)
    slow = _brute_force_safe_area(points, f)
    assert fast is not None
    assert fast.is_empty == slow.is_empty
    if not slow.is_empty:
        assert fast.hausdorff_distance(slow) < 1e-7


def test_vaidya_garg_with_too_many_faults_stays_put() -> None:
    values = np.array([[0.0, 0.0], [1.0, 0.0]])
    out = agent_step(make_rule("vaidya_garg", f=2), values[0], values, 0, sizes=[0, 0], alpha=1)
    assert out.empty and np.array_equal(out.state, values[0])


def test_centerpoint_without_imprecision_stays_in_the_normal_hull() -> None:
    rng = np.random.default_rng(1)
    rule = make_rule("centerpoint")
    for _ in range(20):
        normal = rng.uniform(0, 10, (5, 2))
        values = np.vstack([normal, rng.uniform(-100, 100, (1, 2))])
        t = rule.target(normal[0], values, 0)
        assert t is not None
        assert ConvexPolytope.from_vertices(normal).contains(t, tol=1e-9)


def _cpih_instance(rng: np.random.Generator, d: int) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Normal true states, observed values (Byzantine last), the size, and the fault count."""
    n = int(rng.integers(d + 2, 10))
    f = sharp_bound(n, d)
    size = float(rng.uniform(0.05, 0.8))
    truth = rng.uniform(0, 10, (n - f, d))
    observed = np.array([observe("uniform", 7, 1, j, 0, truth[j], kind="box", size=size)
                         for j in range(n - f)])
    mode = rng.integers(3)
    if mode == 0:
        byz = rng.uniform(-100, 100, (f, d))
    elif mode == 1:  # just outside the hull, all in one place
        byz = np.repeat(truth.mean(axis=0) + (np.ptp(truth, axis=0) / 2 + size) * 1.01, f)
        byz = byz.reshape(d, f).T
    else:  # mimic normal agents
        byz = truth[rng.integers(0, n - f, f)] + rng.uniform(-size, size, (f, d))
    return truth, np.vstack([observed, byz]), size, f


@pytest.mark.parametrize("name", ["cpih", "cpih_self"])
@pytest.mark.parametrize("d", [1, 2])
def test_cpih_target_is_inside_the_true_normal_hull(name: str, d: int) -> None:
    rng = np.random.default_rng(100 + d)
    rule = make_rule(name)
    moved = 0
    for _ in range(25):
        truth, values, size, _ = _cpih_instance(rng, d)
        sizes = np.full(len(values), size)
        out = agent_step(rule, truth[0], values, 0, sizes=sizes, alpha=1.0)
        if out.target is not None:
            moved += 1
            hull = ConvexPolytope.from_vertices(truth)
            assert hull.contains(out.target, tol=1e-7), (truth, values, out.target)
    assert moved >= 3  # the check above must have bitten


def test_self_trust_region_contains_the_plain_region() -> None:
    rng = np.random.default_rng(5)
    for _ in range(10):
        _, values, size, _ = _cpih_instance(rng, 2)
        regions = build_regions(values, 0, np.full(len(values), size))
        plain, trusted = cpih_region(regions), cpih_region(regions, self_index=0)
        if not plain.is_empty:
            assert not trusted.is_empty
            assert np.all(trusted.contains(plain.vertices, tol=1e-7))


def test_empty_safe_region_keeps_the_agent_put() -> None:
    # six agents, t = 2: no point has 2 whole regions in every halfplane through it (this
    # instance came out of a simulation; a dense grid of directions confirms it)
    values = np.array([[2.7272438, 0.03042319], [6.37388607, 7.43722769],
                       [4.45246439, 8.79848317], [4.17268305, 5.68015672],
                       [5.57843652, 0.99922164], [1.13807988, 4.86220205]])
    sizes = [0.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    out = agent_step(make_rule("cpih"), values[0], values, 0, sizes=sizes, alpha=0.5)
    assert out.empty and np.array_equal(out.state, values[0])
    # self-trust makes the region non-empty here, and the agent moves
    moved = agent_step(make_rule("cpih_self"), values[0], values, 0, sizes=sizes, alpha=0.5)
    assert not moved.empty


def test_cpih_needs_regions() -> None:
    with pytest.raises(InvalidInputError, match="region"):
        make_rule("cpih").target(np.zeros(2), np.zeros((3, 2)), 0)


def test_agent_step_moves_by_alpha_and_trusts_its_own_state() -> None:
    values = np.array([[99.0, 99.0], [4.0, 0.0]])  # row 0 is replaced by the own state
    out = agent_step(make_rule("mean"), [0.0, 0.0], values, 0, sizes=[0, 1], alpha=0.25)
    assert out.target is not None
    np.testing.assert_allclose(out.target, [2.0, 0.0])
    np.testing.assert_allclose(out.state, [0.5, 0.0])
    with pytest.raises(InvalidInputError):
        agent_step(make_rule("mean"), [0.0, 0.0], values, 2, sizes=[0, 1], alpha=0.25)
    with pytest.raises(InvalidInputError):
        agent_step(make_rule("mean"), [0.0, 0.0], [[0.0, 0.0], [np.nan, 1.0]], 0, sizes=[0, 1],
                   alpha=0.25)


def test_step_size_schedules() -> None:
    assert step_size(0.5, "constant", 10) == 0.5
    assert step_size(0.5, "inverse", 10) == 0.05
    assert step_size(0.5, "inverse_sqrt", 25) == 0.1
    with pytest.raises(InvalidInputError):
        step_size(0.5, "cosine", 1)


@settings(max_examples=60, deadline=None)
@given(
    values=arrays(np.float64, st.tuples(st.integers(2, 8), st.integers(1, 3)),
                  elements=st.floats(-1e3, 1e3)),
    alpha=st.floats(0.01, 1.0),
    name=st.sampled_from(["mean", "wmsr"]),
)
def test_a_step_moves_along_the_segment_to_the_target(values: np.ndarray, alpha: float,
                                                      name: str) -> None:
    rule = make_rule(name, **({"f": 1} if name == "wmsr" else {}))
    out = agent_step(rule, values[0], values, 0, sizes=np.zeros(len(values)), alpha=alpha)
    assert out.target is not None
    np.testing.assert_allclose(out.state, values[0] + alpha * (out.target - values[0]))
    # both rules average observed values: the target is in their bounding box
    assert np.all(out.target >= values.min(axis=0) - 1e-9)
    assert np.all(out.target <= values.max(axis=0) + 1e-9)
