"""``cpih_memory`` under imprecision that grows with distance (``imprecision.per_distance``).

The witnesses of that model are the regions the receiver built for each neighbour's values in
earlier rounds (boxes whose centre and half-widths depend on the receiver's own state):
:func:`~cpih_net.geometry.pointhull.witnessed_boxes` against its definition (a brute force:
every placement of the true states in their regions, every choice of liars, hull membership by
linear programming), the bounded memory reduction, attackers that try to exploit the tiny
regions of values sent right beside the receiver, and convergence (``docs/agreement.md``,
"Distance-dependent imprecision").
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from cpih_net.errors import ScenarioError
from cpih_net.geometry.distance import distance_region, distance_set_contains
from cpih_net.geometry.pointhull import hull_vertices, witnessed_boxes
from cpih_net.sim.engine import simulate
from cpih_net.sim.rules_memory import AgentMemory, MemoryRule, keep_best_regions, region_row
from cpih_net.sim.scenario import scenario_from_dict

BASE = {
    "name": "memory-distance", "seed": 0, "rounds": 60, "agents": 6, "dim": 2,
    "initial": {"distribution": "uniform", "low": 0.0, "high": 40.0},
    "network": {"topology": "complete"},
    "imprecision": {"kind": "box", "size": 0.0, "per_distance": 0.1, "model": "uniform"},
    "rule": {"name": "cpih_memory", "alpha": 0.5},
    "adversary": {"count": 1, "strategy": "static"},
    "output": {"plots": False},
}


def scenario(**over: object) -> object:
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    for key, value in over.items():
        head, _, tail = key.partition("__")
        if tail:
            data[head][tail] = value  # type: ignore[index]
        else:
            data[head] = value
    return scenario_from_dict(data)


def _inside(p: np.ndarray, pts: np.ndarray) -> bool:
    """``p`` in ``conv(pts)`` by linear programming (independent of the angle machinery)."""
    n = len(pts)
    eq = np.vstack([pts.T, np.ones((1, n))])
    rhs = np.concatenate([p, [1.0]])
    scale = 1.0 + float(np.max(np.abs(pts)))
    done = linprog(np.zeros(n), A_eq=eq, b_eq=rhs, bounds=[(0, None)] * n, method="highs",
                   options={"primal_feasibility_tolerance": 1e-9 * scale})
    return bool(done.status == 0)


# --------------------------------------------------------------------------- the witness test


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), owners=st.integers(1, 5), level=st.integers(1, 3))
def test_witnessed_boxes_are_in_every_consistent_hull(seed: int, owners: int,
                                                      level: int) -> None:
    """From the definition: when ``witnessed_boxes`` passes ``p``, then whichever
    ``level - 1`` owners lie and wherever each honest owner's true point of each round sits in
    that round's box, ``p`` is in the hull of ``hull`` and those points. The placements tried
    are the extreme ones (in each of 720 directions every box's farthest corner, which is what
    a separating halfplane needs) and random ones."""
    rng = np.random.default_rng(seed)
    level = min(level, owners)
    hull = hull_vertices(rng.uniform(-1, 1, size=(rng.integers(1, 4), 2)))
    per = [int(rng.integers(1, 4)) for _ in range(owners)]
    centres = rng.uniform(-6, 6, size=(sum(per), 2))
    half = rng.uniform(0.0, 1.5, size=(sum(per), 2)) * (rng.random((sum(per), 1)) < 0.9)
    owner = np.repeat(np.arange(owners), per)
    theta = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    dirs = np.column_stack([np.cos(theta), np.sin(theta)])
    for p in rng.uniform(-4, 4, size=(10, 2)):
        if not witnessed_boxes(p, hull, centres, half, owner, level):
            continue
        for liars in itertools.combinations(range(owners), level - 1):
            honest = ~np.isin(owner, liars)
            c, h = centres[honest], half[honest]
            for u in dirs[rng.choice(720, size=12, replace=False)]:
                corner = c + np.sign(u) * h  # the farthest point of each box along u
                assert _inside(p, np.vstack([hull, corner])), (p, liars, u)
            for _ in range(2):
                placed = c + rng.uniform(-1, 1, size=c.shape) * h
                assert _inside(p, np.vstack([hull, placed])), (p, liars)


def test_witnessed_boxes_needs_level_distinct_owners_and_whole_boxes() -> None:
    square = hull_vertices(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]))
    p = np.array([3.0, 0.0])
    ring = np.array([[10.0, 10.0], [10.0, -10.0], [12.0, 0.0], [4.0, 6.0], [4.0, -6.0]])
    narrow = np.tile([0.5, 0.5], (5, 1))
    one = np.zeros(5, dtype=np.intp)
    assert not witnessed_boxes(p, square, ring, narrow, one, 2)  # one owner, however many boxes
    two = np.concatenate([ring, ring + 1.0])
    assert witnessed_boxes(p, square, two, np.vstack([narrow, narrow]),
                           np.repeat([0, 1], 5), 2)
    # the same boxes, 80 tall: each crosses every line through p but the vertical one, so the
    # tilted halfplanes are held by nobody
    tall = np.tile([0.5, 40.0], (5, 1))
    assert not witnessed_boxes(p, square, two, np.vstack([tall, tall]), np.repeat([0, 1], 5), 2)


def test_witnessed_boxes_is_scale_free() -> None:
    """The same configuration shrunk by 1e-9 around a point far from the origin (the group
    after convergence): the answer does not change, so no absolute tolerance decides it."""
    rng = np.random.default_rng(3)
    hull = hull_vertices(rng.uniform(-1, 1, size=(3, 2)))
    centres = rng.uniform(-6, 6, size=(8, 2))
    half = rng.uniform(0.05, 1.0, size=(8, 2))
    owner = np.repeat(np.arange(4), 2)
    base = np.array([20.0, 17.0])
    for p in rng.uniform(-4, 4, size=(40, 2)):
        big = witnessed_boxes(p, hull, centres, half, owner, 2)
        small = witnessed_boxes(base + 1e-9 * p, base + 1e-9 * hull, base + 1e-9 * centres,
                                1e-9 * half, owner, 2)
        assert big == small, p


def test_a_huge_liar_box_widens_no_honest_box() -> None:
    """A liar's region near the float limit does not make the honest boxes' margins huge."""
    square = hull_vertices(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]))
    p = np.array([3.0, 0.0])
    ring = np.array([[10.0, 10.0], [10.0, -10.0], [12.0, 0.0], [4.0, 6.0], [4.0, -6.0]])
    two = np.vstack([ring, ring + 1.0, [[1e290, 1e290]]])
    half = np.vstack([np.tile([0.5, 0.5], (10, 1)), [[1e290, 1e290]]])
    assert witnessed_boxes(p, square, two, half, np.repeat([0, 1, 2], [5, 5, 1]), 2)


# --------------------------------------------------------------------------- bounded memory


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), limit=st.integers(4, 12))
def test_keep_best_regions_is_a_subset_holding_each_direction_best(seed: int,
                                                                   limit: int) -> None:
    rng = np.random.default_rng(seed)
    rows = np.column_stack([rng.uniform(-5, 5, size=(30, 2)), rng.uniform(0, 2, size=(30, 2))])
    kept = keep_best_regions(rows, limit)
    assert len(kept) <= limit
    assert all(any(np.array_equal(k, r) for r in rows) for k in kept)
    theta = 2 * np.pi * np.arange(limit) / limit
    for u in np.column_stack([np.cos(theta), np.sin(theta)]):
        support = rows[:, :2] @ u + rows[:, 2:] @ np.abs(u)
        kept_support = kept[:, :2] @ u + kept[:, 2:] @ np.abs(u)
        assert kept_support.min() == support.min()


def test_regions_built_contain_the_distance_set() -> None:
    """The rows remembered are the regions of the model: they contain every ``y`` with
    ``|y - o| <= b |y - x|`` (sampled on the set's boundary)."""
    rng = np.random.default_rng(5)
    x = np.array([3.0, 4.0])
    for o in rng.uniform(-20, 20, size=(20, 2)):
        row = region_row(distance_region("box", x, o, 0.0, 0.3))
        assert row is not None
        for y in o + rng.uniform(-12, 12, size=(400, 2)):
            if distance_set_contains("box", x, o, 0.0, 0.3, y):
                assert np.all(np.abs(y - row[:2]) <= row[2:])


def test_memory_json_round_trip_keeps_the_boxes() -> None:
    m = AgentMemory(hull=np.array([[0.0, 1.0]]), boxes=((3, np.array([[1.0, 2.0, 0.5, 0.25]])),))
    back = AgentMemory.from_json(m.to_json())
    assert back.boxes[0][0] == 3 and back.boxes[0][1].tolist() == [[1.0, 2.0, 0.5, 0.25]]
    assert "boxes" not in AgentMemory(hull=np.array([[0.0, 1.0]])).to_json()


def test_the_memory_stays_bounded_under_the_distance_model() -> None:
    rule = MemoryRule(f=1, max_vertices=8)
    rng = np.random.default_rng(0)
    memory = None
    own = np.array([0.0, 0.0])
    for _ in range(60):
        values = np.vstack([own, rng.uniform(-10, 10, size=(5, 2))])
        _t, memory = rule.advance(memory, own, values, 0, sizes=np.zeros(6), kind="box",
                                  per_distance=0.2)
    assert memory is not None and memory.boxes
    assert all(len(v) <= 8 for _j, v in memory.boxes) and len(memory.hull) <= 8


# --------------------------------------------------------------------------- the scenario


def test_scenarios_accept_the_memory_rules_with_the_distance_model() -> None:
    for name in ("cpih_memory", "cpih_estimate"):
        s = scenario(rule={"name": name, "alpha": 0.5})
        assert s.rule.name == name and s.imprecision.per_distance == 0.1  # type: ignore[attr-defined]
    with pytest.raises(ScenarioError, match="per_distance"):
        scenario(imprecision__per_distance=1.0)


# --------------------------------------------------------------------------- attackers


@pytest.mark.parametrize("strategy", [
    "tests.sim.memory_attackers:Hug",
    "tests.sim.memory_attackers:HugAround",
    "hull_escape",
])
def test_values_beside_the_receiver_cannot_break_safety(strategy: str) -> None:
    """Values right next to the receiver give the liar's regions almost no size, so they fit
    in almost every halfplane: they must still count as one witness only."""
    result = simulate(scenario(rounds=12, adversary={"count": 1, "strategy": strategy}))
    assert result.safety.held, result.safety


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "strategy", "rounds"), [
    ("box", "evaluating", 6), ("box", "omniscient", 8),
    ("ball", "tests.sim.memory_attackers:Hug", 25),
    ("box", "tests.sim.memory_attackers:Surround", 25), ("box", "equivocate", 25),
])
def test_cpih_memory_under_distance_attackers_is_safe(kind: str, strategy: str,
                                                      rounds: int) -> None:
    """b = 0.3. The evaluating and omniscient attackers simulate the receiver's (stateless)
    step on candidate values: expensive, so few rounds (12 to 16 s each at load 3)."""
    adversary: dict[str, object] = {"count": 1, "strategy": strategy}
    if strategy == "evaluating":
        adversary["params"] = {"budget": 24}
    s = scenario(rounds=rounds, imprecision={"kind": kind, "size": 0.0, "per_distance": 0.3,
                                             "model": "uniform"},
                 adversary=adversary)
    assert simulate(s).safety.held


def test_too_many_liars_for_the_level_break_it() -> None:
    """The control: with level 1 and no trimming (no liar tolerated) the outlier's regions
    count as certified and its value pulls the estimate, and the receivers leave the hull: the
    checker and the scenario can fail, so the safe runs are safe because the level counts the
    liar."""
    s = scenario(rounds=10, rule={"name": "cpih_memory", "alpha": 0.5, "level": 1, "f": 0},
                 adversary={"count": 1, "strategy": "static"})
    assert not simulate(s).safety.held


# --------------------------------------------------------------------------- convergence


def _ratio_and_round(s: object) -> tuple[float, int | None]:
    result = simulate(s)  # type: ignore[arg-type]
    assert result.safety.held
    normal = result.normal
    d = [float(np.max(np.ptp(result.states[r, normal], axis=0)))
         for r in range(result.states.shape[0])]
    below = [r for r, v in enumerate(d) if v < 1e-6 * d[0]]
    return d[-1] / d[0], (below[0] if below else None)


@pytest.mark.parametrize("strategy", ["static", "random"])
def test_cpih_memory_converges_under_the_distance_model(strategy: str) -> None:
    """a = 0, b = 0.1, the paper's scenario: below 1e-6 of the initial spread (measured 21 and
    23 rounds on seed 0; CPIH stalls at 0.12 to 1 of it)."""
    ratio, first = _ratio_and_round(scenario(rounds=60,
                                             adversary={"count": 1, "strategy": strategy}))
    assert first is not None and first <= 60 and ratio < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize(("b", "strategy", "seed"), [
    (0.01, "static", 0), (0.01, "hull_escape", 0), (0.01, "equivocate", 1), (0.1, "drift", 0),
    (0.1, "collude", 1), (0.1, "mimic", 1), (0.1, "far_1e300", 0), (0.1, "distance_liar", 1),
])
def test_cpih_memory_converges_slow(b: float, strategy: str, seed: int) -> None:
    """Runs measured to reach 1e-6 within 20 to 32 rounds (docs/results.md), where CPIH stalls
    in most of them: within 100 rounds, with zero violations."""
    adversary: dict[str, object] = {"count": 1, "strategy": strategy}
    if strategy == "far_1e300":
        adversary = {"count": 1, "strategy": "static", "params": {"point": [1e300, -1e300]}}
    elif strategy == "distance_liar":
        adversary = {"count": 1, "strategy": "cpih_net.sim.adversaries_distance:DistanceLiar",
                     "params": {"mode": "mixed"}}
    ratio, first = _ratio_and_round(scenario(
        rounds=100, seed=seed, imprecision={"kind": "box", "size": 0.0, "per_distance": b,
                                            "model": "uniform"},
        adversary=adversary))
    assert first is not None and ratio < 1e-6


def test_campaigns_draw_the_memory_rules_with_the_distance_model() -> None:
    """Campaign seed 14 draws ``cpih_memory`` with ``per_distance`` in run 56 (and
    ``cpih_estimate`` in runs 4 and 5): the drawn runs execute, with faults, and are judged."""
    from cpih_net.sim.scenario import scenario_to_dict
    from orchestrator.campaign import draw_scenario, run_in_process

    drawn = {i: draw_scenario(14, i) for i in (4, 56)}
    assert drawn[56].rule.name == "cpih_memory" and drawn[56].imprecision.per_distance > 0
    for index, s in drawn.items():
        outcome = run_in_process(index, scenario_to_dict(s))
        assert not outcome.failed, outcome.detail
        assert outcome.imprecision.endswith("+distance")
        assert outcome.safe or not outcome.within_bound


@pytest.mark.slow
def test_the_stalled_agent_could_be_outside_the_hull_wherever_it_moved(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Proposition 3 of docs/agreement.md on the stalled run (``hull_escape``, b = 0.1, seed 0):
    after 30 rounds agent 0 has not moved, and for every probe point near it (36 directions)
    there is a liar and a placement of the others' true states inside the regions agent 0
    built, in every round it remembers, whose hull misses the point. So no rule that reasons
    from those regions could have moved it there."""
    seen: dict[str, object] = {}
    original = MemoryRule._finish

    def spy(self, memory, x, vals, si, rv, senders, sizes, kind,  # type: ignore[no-untyped-def]
            distance_regions=None):
        out = original(self, memory, x, vals, si, rv, senders, sizes, kind, distance_regions)
        if list(senders)[si] == 0:
            seen["x"], seen["memory"] = x.copy(), out[1]
        return out

    monkeypatch.setattr(MemoryRule, "_finish", spy)
    result = simulate(scenario(rounds=30, adversary={"count": 1, "strategy": "hull_escape"}))
    assert result.safety.held
    x, memory = seen["x"], seen["memory"]
    assert isinstance(memory, AgentMemory) and isinstance(x, np.ndarray)
    np.testing.assert_array_equal(x, result.states[0, 0])  # it never moved
    hull = memory.hull
    rows = np.vstack([v for _j, v in memory.boxes])
    owner = np.concatenate([np.full(len(v), n) for n, (_j, v) in enumerate(memory.boxes)])
    theta = np.linspace(0.0, 2 * np.pi, 1440, endpoint=False)
    dirs = np.column_stack([np.cos(theta), np.sin(theta)])
    for phi in np.linspace(0.0, 2 * np.pi, 36, endpoint=False):
        p = x + 0.5 * np.array([np.cos(phi), np.sin(phi)])
        found = False
        for u in dirs:
            if np.any(hull @ u <= u @ p):
                continue  # the halfplane {u.y <= u.p} holds a point of K
            whole = rows[:, :2] @ u + rows[:, 2:] @ np.abs(u) <= u @ p
            liars = np.unique(owner[whole])
            if liars.size > 1:  # level 2: at most one liar
                continue
            keep = ~np.isin(owner, liars)
            placed = rows[keep, :2] + np.sign(u) * rows[keep, 2:]  # each region's far corner
            assert np.all(placed @ u > u @ p)
            if not _inside(p, np.vstack([hull, placed])):
                found = True
                break
        assert found, phi


def test_a_point_near_the_float_limit_is_not_witnessed_and_does_not_raise() -> None:
    """A far goal (a liar's value near 1e300) once made the angles NaN and the test raise."""
    square = hull_vertices(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]))
    centres = np.array([[10.0, 10.0], [10.0, -10.0], [1e300, -1e300]])
    half = np.array([[0.5, 0.5], [0.5, 0.5], [1e299, 1e299]])
    for p in ([1e300, -1e300], [1.7e308, 1.7e308], [-1e308, 3.0]):
        assert not witnessed_boxes(p, square, centres, half, np.arange(3), 2)
    # the input that raised (a ray towards DistanceLiar's largest float, b = 0.1, seed 1)
    hull = np.array([[33.64509991830857, 34.891598696787035],
                     [36.626467066982975, 24.812884570812038],
                     [36.210159146971314, 32.582569124225294]])
    biggest = np.finfo(np.float64).max
    assert not witnessed_boxes([biggest, biggest], hull, centres, half, np.arange(3), 2)


# ----------------------------------------------------------- Theorem 2' (no rule guarantees it)


@pytest.mark.parametrize("b", [0.01, 0.1, 0.3])
def test_two_coincident_groups_under_exact_values_never_move(b: float) -> None:
    """docs/agreement.md, Theorem 2': with ``a = 0`` and any ``b > 0`` in the plane, two groups
    of agents each at one point, every value exact (the truth) and no liar at all. No safe rule
    may move anyone; none of the CPIH rules does, round after round. And the proof's step from
    the definition: for a point ``p`` off the group's point, some placement ``y`` of the other
    group consistent with every value seen (``|y - q| <= b |y - x_i|``) has ``p`` outside the
    segment ``[x_i, y]``, the whole initial hull of that execution."""
    from cpih_net.sim.rules import make_rule
    from cpih_net.sim.step import agent_step

    here, there = np.array([3.0, 4.0]), np.array([13.0, 9.0])
    x = np.array([here, here, here, there, there, there])
    n = len(x)
    memory_rule = MemoryRule(f=1)
    memories: list[AgentMemory | None] = [None] * n
    for _ in range(15):
        for i in range(n):
            for name in ("cpih", "cpih_self"):
                out = agent_step(make_rule(name), x[i], x, i, sizes=np.zeros(n), kind="box",
                                 alpha=0.5, per_distance=b)
                np.testing.assert_array_equal(out.state, x[i])
            goal, memories[i] = memory_rule.advance(memories[i], x[i], x, i, sizes=np.zeros(n),
                                                    kind="box", per_distance=b)
            np.testing.assert_array_equal(goal, x[i])
    unsafe = agent_step(make_rule("mean"), x[0], x, 0, sizes=np.zeros(n), kind="box", alpha=0.5,
                        per_distance=b)
    assert not np.array_equal(unsafe.state, x[0])  # a rule without the guarantee moves here
    rng = np.random.default_rng(0)
    gap = float(np.max(np.abs(there - here)))
    for _ in range(50):
        p = here + rng.uniform(-1.0, 1.0, size=2) * gap * rng.uniform(1e-6, 1.0)
        away = np.array([-(p - here)[1], (p - here)[0]])  # perpendicular to p - x_i,
        away *= 1.0 if away @ (there - here) >= 0 else -1.0  # turning y further from p's line
        y = there + away / np.max(np.abs(away)) * 0.5 * b * gap
        assert distance_set_contains("box", here, there, 0.0, b, y)  # consistent with q
        assert not _inside(p, np.array([here, y]))
