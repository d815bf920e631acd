"""The memory rules (``cpih_memory``, ``cpih_estimate``): safety whatever the Byzantine agents
send, bounded memory, the witness certificate against its definition, the lower-bound
instance, scenario validation, and the simulators agreeing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from cpih_net.errors import InvalidInputError, ScenarioError
from cpih_net.geometry import ConvexPolytope
from cpih_net.geometry.pointhull import (
    bounded_vertices,
    hull_vertices,
    nearest_in_hull,
    witnessed,
)
from cpih_net.sim.checks import HullDistance, safety_tolerance
from cpih_net.sim.engine import rule_for, simulate
from cpih_net.sim.faultsim import simulate_faulty
from cpih_net.sim.rules_memory import (
    AgentMemory,
    MemoryRule,
    guarded_memory_step,
    memory_steps,
    trimmed_mean,
)
from cpih_net.sim.scenario import load_scenario, scenario_from_dict

PAPER = "examples/sweeps/paper-base.toml"

coords = st.floats(-50.0, 50.0, allow_nan=False, width=64)


# --------------------------------------------------------------------------- point hulls

@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coords, coords), min_size=3, max_size=30))
def test_hull_vertices_match_qhull(points: list[tuple[float, float]]) -> None:
    pts = np.array(points)
    ours = hull_vertices(pts)
    # a subset of the input, and the same polygon as qhull's (when it is full-dimensional)
    assert all(any(np.array_equal(v, p) for p in pts) for v in ours)
    try:
        ref = ConvexHull(pts)
    except Exception:  # flat sets: qhull refuses, nothing to compare
        return
    # thin sets: ConvexPolytope calls a set flat within its tolerance of the set's size
    if ref.volume < 1e-6 * max(1.0, float(np.ptp(pts, axis=0).max())) ** 2:
        return
    assert ConvexPolytope.from_vertices(ours).volume == pytest.approx(ref.volume, rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coords, coords), min_size=1, max_size=12), st.tuples(coords, coords))
def test_nearest_in_hull_is_the_nearest_point(points: list[tuple[float, float]],
                                              x: tuple[float, float]) -> None:
    verts = hull_vertices(np.array(points))
    got = nearest_in_hull(verts, x)
    poly = ConvexPolytope.from_vertices(verts)
    assert bool(poly.contains(got, tol=1e-9 * (1 + np.abs(verts).max())))
    want = poly.nearest(np.array(x))
    assert np.linalg.norm(got - np.array(x)) <= np.linalg.norm(want - np.array(x)) + 1e-9


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(coords, coords), min_size=5, max_size=40), st.integers(4, 8))
def test_bounded_vertices_are_a_subset(points: list[tuple[float, float]], limit: int) -> None:
    verts = hull_vertices(np.array(points))
    kept = bounded_vertices(verts, limit)
    assert len(kept) <= limit
    assert all(any(np.array_equal(k, v) for v in verts) for k in kept)


# --------------------------------------------------------------------------- the witness test

def _inside(p: np.ndarray, points: np.ndarray) -> bool:
    poly = ConvexPolytope.from_vertices(points)
    return bool(poly.contains(p, tol=1e-9 * (1.0 + float(np.abs(points).max()))))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(3, 6), st.integers(1, 3))
def test_witnessed_points_are_in_every_consistent_hull(seed: int, witnesses: int,
                                                       level: int) -> None:
    """From the definition: if ``witnessed`` says yes, then whichever ``level - 1`` witnesses
    lie, and wherever the honest ones' true points sit in their boxes (one box per witness, as
    in some round), ``p`` is in the hull of ``hull`` and those points."""
    rng = np.random.default_rng(seed)
    level = min(level, witnesses)
    hull = hull_vertices(rng.uniform(-1, 1, size=(rng.integers(1, 4), 2)))
    boxes = [rng.uniform(-6, 6, size=(rng.integers(1, 4), 2)) for _ in range(witnesses)]
    sizes = rng.uniform(0.05, 1.5, size=witnesses)
    for p in rng.uniform(-4, 4, size=(12, 2)):
        if not witnessed(p, hull, boxes, sizes, level):
            continue
        for _ in range(12):
            liars = rng.choice(witnesses, size=level - 1, replace=False)
            pts = [hull]
            for j in range(witnesses):
                if j in liars:
                    continue
                # one true point in each of its boxes (each box is one round's observation),
                # mostly at the corners: the extreme placements
                v = boxes[j]
                corner = rng.choice([-1.0, 1.0], size=v.shape) * sizes[j]
                pts.append(v + rng.uniform(0.8, 1.0, size=(len(v), 1)) * corner)
            assert _inside(p, np.vstack(pts)), (p, hull, boxes, sizes, level, liars)


def test_witnessed_needs_level_distinct_witnesses() -> None:
    square = hull_vertices(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]))
    p = np.array([3.0, 0.0])
    # one witness holding every halfplane beyond p (many boxes, as a liar's history would be)
    liar = np.array([[10.0, 10.0], [10.0, -10.0], [12.0, 0.0], [4.0, 6.0], [4.0, -6.0]])
    assert not witnessed(p, square, [liar], [0.5], 2)
    assert witnessed(p, square, [liar, liar + 1.0], [0.5, 0.5], 2)
    assert witnessed(p, square, [liar], [0.5], 1)


def test_witnessed_is_not_fooled_by_far_values() -> None:
    square = hull_vertices(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]))
    huge = np.array([[1e300, 0.0], [-1e300, 1e300], [0.0, -1e300]])
    beside = np.array([[2.5, 3.0]])  # holds some of the halfplanes beyond p, not all
    beyond = np.array([[3.0, 0.2]])  # holds all of them
    # the liar far out holds every halfplane; one honest witness more is still needed
    assert not witnessed([2.0, 0.0], square, [huge, beside], [1.0, 0.1], 2)
    assert witnessed([2.0, 0.0], square, [huge, beyond], [1.0, 0.1], 2)
    assert not witnessed([2.0, 0.0], square, [huge, beyond], [1.0, 0.1], 3)
    assert not witnessed([2.0, 0.0], square, [huge, huge * 0.5], [1.0, 1.0], 3)


# --------------------------------------------------------------------------- the rule

def test_trimmed_mean_stays_within_the_honest_values() -> None:
    honest = np.array([[0.0, 5.0], [1.0, 6.0], [2.0, 7.0]])
    for lie in ([1e300, -1e300], [-1e308, 1e308], [1.5, 6.5]):
        m = trimmed_mean(np.vstack([honest, [lie]]), 1)
        assert np.all(m >= honest.min(axis=0)) and np.all(m <= honest.max(axis=0))
    with pytest.raises(InvalidInputError):
        trimmed_mean(honest[:2], 1)


def test_rule_rejects_bad_parameters_and_values() -> None:
    for bad in ({"f": -1}, {"gain": 0.0}, {"gain": 1.5}, {"max_vertices": 3}, {"level": 0}):
        with pytest.raises(InvalidInputError):
            MemoryRule(**bad)  # type: ignore[arg-type]
    rule = MemoryRule()
    with pytest.raises(InvalidInputError):
        rule.advance(None, [0.0, 0.0], [[0.0, 0.0], [np.nan, 1.0]], 0, sizes=[0.0, 1.0])
    with pytest.raises(InvalidInputError):
        rule.advance(None, [0.0, 0.0], [[0.0, 0.0], [np.inf, 1.0]], 0, sizes=[0.0, 1.0])


def _paper(**over: object) -> object:
    items = [(k.replace("__", "."), v) for k, v in over.items()]
    return load_scenario(PAPER, items)


@pytest.mark.parametrize("field,value,message", [
    ("rule.gain", 0.0, "rule.gain"),
    ("rule.gain", 2.0, "rule.gain"),
    ("rule.max_vertices", 3, "rule.max_vertices"),
    ("rule.name", "cpih_memroy", "rule.name"),
])
def test_scenario_rejects_bad_memory_parameters(field: str, value: object, message: str) -> None:
    with pytest.raises(ScenarioError, match=message.replace(".", r"\.")):
        load_scenario(PAPER, [("rule.name", "cpih_memory"), (field, value)])


def test_rule_for_builds_the_memory_rules() -> None:
    rule = rule_for(load_scenario(PAPER, [("rule.name", "cpih_memory"), ("rule.gain", 0.25)]))
    assert isinstance(rule, MemoryRule) and rule.stateful and rule.gain == 0.25 and rule.f == 1
    plain = rule_for(load_scenario(PAPER, [("rule.name", "cpih_estimate")]))
    assert isinstance(plain, MemoryRule) and not plain.stateful and not plain.witnesses


# --------------------------------------------------------------------------- safety

def _normal_hull(x0: np.ndarray) -> tuple[HullDistance, float]:
    return HullDistance(x0), safety_tolerance(x0, 1e-7)


hostile = st.one_of(
    st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, 1e-300, -1e9, 1e9, 5.0, 10.0, 1e300, -1e300]),
)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(4, 7), st.sampled_from([0.0, 0.3, 1.0, 2.5]),
       st.lists(st.tuples(hostile, hostile), min_size=4, max_size=4),
       st.sampled_from(["box", "ball"]), st.sampled_from([1.0, 0.3]))
def test_never_leaves_the_initial_hull_2d(seed: int, n: int, size: float,
                                          lies: list[tuple[float, float]], kind: str,
                                          gain: float) -> None:
    """Random agents in the plane, as many Byzantine as the level allows, their values drawn
    from near, tied and huge ones, changing every round and per receiver; observations uniform
    in the imprecision region. Every normal state stays in the normal agents' initial hull."""
    _run_and_check(seed, n, 2, size, lies, kind, gain, rounds=8)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(3, 7), st.sampled_from([0.0, 0.5]),
       st.lists(st.tuples(hostile, hostile), min_size=4, max_size=4))
def test_never_leaves_the_initial_hull_1d(seed: int, n: int, size: float,
                                          lies: list[tuple[float, float]]) -> None:
    _run_and_check(seed, n, 1, size, lies, "box", 1.0, rounds=6)


@pytest.mark.slow
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(5, 8), st.sampled_from([0.0, 0.5]),
       st.lists(st.tuples(hostile, hostile), min_size=4, max_size=4))
def test_never_leaves_the_initial_hull_3d(seed: int, n: int, size: float,
                                          lies: list[tuple[float, float]]) -> None:
    _run_and_check(seed, n, 3, size, lies, "box", 1.0, rounds=3)


def _run_and_check(seed: int, n: int, d: int, size: float, lies: list[tuple[float, float]],
                   kind: str, gain: float, rounds: int) -> None:
    rng = np.random.default_rng(seed)
    level = math.ceil(n / (d + 1))
    byz = level - 1
    x0 = rng.uniform(0.0, 10.0, size=(n, d))
    normal = list(range(n - byz))
    distance, tol = _normal_hull(x0[normal])
    rule = MemoryRule(f=max(byz, 0), gain=gain)
    states = x0.copy()
    memories: list[AgentMemory | None] = [None] * len(normal)
    sizes = np.full((len(normal), n), size)
    idx = np.array(normal)
    for r in range(rounds):
        values = np.broadcast_to(states, (len(normal), n, d)).copy()
        if size > 0:
            if kind == "box":
                noise = rng.uniform(-size, size, size=values.shape)
            else:
                u = rng.standard_normal(values.shape)
                u /= np.linalg.norm(u, axis=2, keepdims=True)
                noise = u * size * rng.uniform(0, 1, size=(*values.shape[:2], 1))
            values = values + noise
        for b in range(len(normal)):
            for j in range(len(normal), n):
                a, c = lies[(r + b + j) % len(lies)]
                lie = np.full(d, a)
                lie[-1] = c
                if r % 3 == 1:  # a tie with an honest observation
                    lie = values[b, (b + 1) % len(normal)].copy()
                values[b, j] = lie
        moved, empty, memories = memory_steps(rule, memories, states[normal], values, idx,
                                              sizes=sizes, kind=kind, alpha=0.5)
        assert not empty.any()
        assert np.all(np.isfinite(moved))
        out = distance(moved)
        assert float(out.max()) <= tol, (r, out, moved)
        states = states.copy()
        states[normal] = moved


ATTACKS = ["static", "drift", "hull_escape", "equivocate", "collude", "mimic", "random",
           "tests.sim.memory_attackers:Split", "tests.sim.memory_attackers:Surround",
           "tests.sim.memory_attackers:Starve"]


@pytest.mark.parametrize("strategy", ATTACKS)
def test_every_strategy_keeps_cpih_memory_in_the_hull(strategy: str) -> None:
    scenario = load_scenario(PAPER, [("rule.name", "cpih_memory"), ("rounds", 25),
                                     ("adversary.strategy", strategy), ("seed", 2)])
    result = simulate(scenario)
    assert result.safety.held and result.safety.max_violation <= result.safety.tol


@pytest.mark.parametrize("params", [{"magnitude": 1e9}, {"magnitude": 1e300}])
def test_far_outliers_keep_cpih_memory_in_the_hull(params: dict[str, float]) -> None:
    scenario = scenario_from_dict({
        "rounds": 20, "agents": 6, "dim": 2, "seed": 3,
        "initial": {"low": 0.0, "high": 40.0},
        "imprecision": {"kind": "box", "size": 1.0},
        "rule": {"name": "cpih_memory"},
        "adversary": {"count": 1, "strategy": "static", "params": params}})
    result = simulate(scenario)
    assert result.safety.held and result.safety.max_violation <= result.safety.tol
    assert result.agreement.final_diameter < result.agreement.initial_diameter


@pytest.mark.parametrize("strategy", ["evaluating", "omniscient"])
def test_evaluating_attackers_keep_cpih_memory_in_the_hull(strategy: str) -> None:
    params = {"budget": 12, "random": 4} if strategy == "evaluating" else {"directions": 4}
    scenario = scenario_from_dict({
        "rounds": 6, "agents": 6, "dim": 2, "seed": 4,
        "initial": {"low": 0.0, "high": 40.0},
        "imprecision": {"kind": "box", "size": 1.0},
        "rule": {"name": "cpih_memory"},
        "adversary": {"count": 1, "strategy": strategy, "params": params}})
    result = simulate(scenario)
    assert result.safety.held and result.safety.max_violation <= result.safety.tol


def test_one_byzantine_more_than_the_bound_breaks_it() -> None:
    """The control: the proof needs at most ``level - 1`` liars. At level 1 (no liar allowed)
    and with nothing trimmed, one static outlier drags the agents out of the hull."""
    scenario = load_scenario(PAPER, [("rule.name", "cpih_memory"), ("rule.level", 1),
                                     ("rule.f", 0), ("rounds", 40), ("seed", 0)])
    assert not simulate(scenario).safety.held


# --------------------------------------------------------------------------- agreement

@pytest.mark.parametrize("strategy", ["hull_escape", "tests.sim.memory_attackers:Split",
                                      "tests.sim.memory_attackers:Starve"])
def test_agrees_within_two_delta_where_cpih_self_does_not(strategy: str) -> None:
    over = [("rounds", 150), ("seed", 1), ("adversary.strategy", strategy)]
    mine = simulate(load_scenario(PAPER, [("rule.name", "cpih_memory"), *over]))
    theirs = simulate(load_scenario(PAPER, [("rule.name", "cpih_self"), *over]))
    assert mine.safety.held and theirs.safety.held
    assert mine.agreement.final_diameter <= 2.0  # delta = 1
    assert mine.agreement.final_diameter < theirs.agreement.final_diameter


def test_lower_bound_instance_nobody_moves() -> None:
    """docs/agreement.md, Theorem 1: every normal agent within delta (max norm) of c and every
    value seen equal to c, round after round. No safe rule may move anyone; this one does not
    (and its hull stays the own state)."""
    rng = np.random.default_rng(7)
    c = np.array([3.0, 4.0])
    n = 6
    x = c + rng.uniform(-1.0, 1.0, size=(n, 2))
    rule = MemoryRule(f=1)
    memories: list[AgentMemory | None] = [None] * n
    values = np.broadcast_to(c, (n, n, 2)).copy()
    sizes = np.ones((n, n))
    for _ in range(30):
        moved, _empty, memories = memory_steps(rule, memories, x, values, np.arange(n),
                                               sizes=sizes, alpha=0.5)
        np.testing.assert_array_equal(moved, x)
    assert all(m is not None and m.hull.shape == (1, 2) for m in memories)


def test_memory_stays_bounded() -> None:
    rule = MemoryRule(f=1, max_vertices=6)
    rng = np.random.default_rng(3)
    n = 6
    x = rng.uniform(0, 40, size=(n, 2))
    memories: list[AgentMemory | None] = [None] * n
    for _ in range(120):
        values = x[None, :, :] + rng.uniform(-1, 1, size=(n, n, 2))
        values[:, -1] = rng.uniform(-1e6, 1e6, size=(n, 2))
        x_new, _e, memories = memory_steps(rule, memories, x, values, np.arange(n),
                                           sizes=np.ones((n, n)), alpha=0.5)
        x = x_new
    for m in memories:
        assert m is not None
        assert m.hull.shape[0] <= 6 and all(v.shape[0] <= 6 for _j, _h, v in m.seen)
        assert m.size <= n * 6


def test_guarded_step_keeps_the_full_level_when_neighbours_are_silent() -> None:
    rule = MemoryRule(f=1)
    x = np.array([1.0, 1.0])
    values = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 1.0]])
    state, starved, memory = guarded_memory_step(
        rule, None, x, values, 0, sizes=[0.0, 0.1, 0.1], kind="box", alpha=0.5,
        neighbourhood=12, dim=2, senders=[0, 4, 7])
    assert starved and memory is None and np.array_equal(state, x)
    state, starved, memory = guarded_memory_step(
        rule, None, x, values, 0, sizes=[0.0, 0.1, 0.1], kind="box", alpha=0.5,
        neighbourhood=6, dim=2, senders=[0, 4, 7])
    assert not starved and memory is not None
    assert [j for j, _h, _v in memory.seen] == [4, 7]


def test_simulate_faulty_without_faults_equals_simulate() -> None:
    scenario = load_scenario(PAPER, [("rule.name", "cpih_memory"), ("rounds", 12),
                                     ("adversary.strategy", "equivocate")])
    a = simulate(scenario)
    b = simulate_faulty(scenario).result
    np.testing.assert_array_equal(a.states, b.states)


def test_cpih_estimate_is_stateless_and_safe() -> None:
    scenario = load_scenario(PAPER, [("rule.name", "cpih_estimate"), ("rounds", 30)])
    result = simulate(scenario)
    assert result.safety.held
