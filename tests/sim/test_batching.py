"""Batched draws, observations, Byzantine values and checks equal their one-at-a-time forms."""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
import pytest
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

from cpih_net.errors import ScenarioError
from cpih_net.sim.adversaries import (
    STRATEGIES,
    Adversary,
    AdversaryBatch,
    AdversaryContext,
    InitialSummary,
    StaticOutlier,
    batch_values,
    make_strategy,
)
from cpih_net.sim.checks import HullDistance, RunMonitor, diameter
from cpih_net.sim.engine import checked_values
from cpih_net.sim.observe import observe, uniform_box_offsets
from cpih_net.sim.random import StreamKind, random_batch, random_rounds, stream
from cpih_net.sim.rules import make_rule

# --------------------------------------------------------------------------- random_rounds


@pytest.mark.parametrize("seed", [0, 3, 2**32 - 1, 2**32, 2**63 + 11, 2**64 - 1, 2**64, 2**80])
def test_random_rounds_is_the_streams_bit_for_bit(seed: int) -> None:
    rng = np.random.default_rng(seed % 977)
    rounds = np.append(rng.integers(0, 2**32, 5), [0, 1, 2**32 - 1, 2**32, 2**40])
    senders = np.append(rng.integers(0, 2**31, 12), [0, 2**32 - 1])
    receivers = np.append(rng.integers(0, 300, 12), [2**32 - 1, 0])
    for kind, count in ((StreamKind.OBSERVE, 2), (StreamKind.ADVERSARY, 3), (2**32 - 1, 1)):
        block = random_rounds(seed, kind, rounds, senders, receivers, count)
        assert block.shape == (rounds.size, senders.size, count)
        for t, rnd in enumerate(rounds.tolist()):
            for k, (s, r) in enumerate(zip(senders.tolist(), receivers.tolist(), strict=True)):
                np.testing.assert_array_equal(block[t, k],
                                              stream(seed, kind, rnd, s, r).random(count))


def test_random_rounds_round_as_a_row_word_is_random_batch() -> None:
    """Moving the round from the shared prefix to a per-row word gives the same bits."""
    senders, receivers = np.arange(40) % 7, np.arange(40) // 7
    rounds = np.arange(1, 300)
    block = random_rounds(9, StreamKind.OBSERVE, rounds, senders, receivers, 2)
    for t in (0, 1, 137, 298):
        np.testing.assert_array_equal(
            block[t], random_batch(9, StreamKind.OBSERVE, int(rounds[t]), senders, receivers, 2))
    assert random_rounds(9, 2, [], senders, receivers, 2).shape == (0, 40, 2)
    assert random_rounds(9, 2, [1, 2], [], [], 2).shape == (2, 0, 2)
    with pytest.raises(ValueError, match="differ in shape"):
        random_rounds(9, 2, [1], [1, 2], [1], 2)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_uniform_box_offsets_give_observe_exactly(d: int) -> None:
    rng = np.random.default_rng(d)
    senders = np.array([0, 1, 2, 3, 4, 5, 2])
    receivers = np.array([1, 0, 0, 3, 2, 2, 5])  # (3, 3): the receiver itself
    sizes = np.array([0.5, 1.0, 0.0, 2.0, 1e-3, 7.0, 0.25])
    rounds = np.array([1, 2, 77, 4096])
    off = uniform_box_offsets(2**40 + 1, rounds, senders, receivers, sizes, d)
    for t, rnd in enumerate(rounds.tolist()):
        for k in range(senders.size):
            x = rng.uniform(-50, 50, d)
            want = observe("uniform", 2**40 + 1, rnd, int(senders[k]), int(receivers[k]), x,
                           kind="box", size=float(sizes[k]))
            np.testing.assert_array_equal(x + off[t, k], want)
            # the engine adds -0.0 on exact rows: x itself, for every x
            np.testing.assert_array_equal(x + -0.0, x)


# --------------------------------------------------------------------------- Byzantine values


def _batch(strategy_name: str, *, d: int, round_: int, seed: int = 4,
           **params: Any) -> tuple[Any, AdversaryBatch, list[AdversaryContext]]:
    rng = np.random.default_rng(round_ * 10 + d)
    n = 9
    x0 = rng.uniform(0, 10, (n, d))
    states = x0 + rng.normal(0, 0.5, (n, d))
    states[7:] = x0[7:]
    bad = frozenset({7, 8})
    sizes = rng.uniform(0.0, 1.0, n)
    summary = InitialSummary.of(x0, bad)
    hoods = {i: tuple(j for j in range(n) if j == i or (i + j) % 4 != 1) for i in range(7)}
    observed = {}
    for i, hood in hoods.items():
        obs = states[list(hood)] + rng.uniform(-0.3, 0.3, (len(hood), d))
        obs[hood.index(i)] = states[i]
        obs[[k for k, j in enumerate(hood) if j in bad]] = np.nan
        observed[i] = obs
    pairs = [(j, i) for i in range(7) for j in hoods[i] if j in bad]
    rule = make_rule("wmsr", f=2)  # omniscient simulates it per candidate: a cheap one
    batch = AdversaryBatch(
        round=round_, seed=seed, states=states, initial_states=x0, byzantine=bad,
        senders=np.array([p[0] for p in pairs]), receivers=np.array([p[1] for p in pairs]),
        neighbours=[hoods[i] for _, i in pairs], sizes=sizes, kind="box",
        observed=observed.__getitem__, rule=rule, alpha=0.5, initial=summary)
    contexts = [AdversaryContext(
        round=round_, sender=j, receiver=i, seed=seed, states=states, initial_states=x0,
        byzantine=bad, neighbours=hoods[i], sizes=sizes, kind="box",
        observed=observed[i].copy(), rule=rule, alpha=0.5, initial=summary) for j, i in pairs]
    return make_strategy(strategy_name, **params), batch, contexts


CASES: list[tuple[str, dict[str, Any]]] = [
    ("static", {}), ("static", {"point": [1.0, 2.0]}), ("drift", {"speed": 0.3}),
    ("hull_escape", {}), ("hull_escape", {"margin": 0.2, "scale": 1.5}),
    ("equivocate", {"distance": 0.7}), ("collude", {"ramp": 7}), ("random", {"scale": 1.3}),
    ("mimic", {"defect_round": 5}), ("mimic", {"defect_round": 2, "then": "random"}),
    ("omniscient", {"directions": 4}), ("tests.sim.plugin_strategy:Shift", {"offset": 0.5}),
]


# ---- one-pair references, written from the strategies' definitions (the strategies implement
# ``values`` only, their ``value`` being a batch of one: these keep that batch honest)


def _unit(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    if norm > 1e-12:
        return v / norm
    if fallback is not None:
        return fallback
    e = np.zeros(v.size)
    e[0] = 1.0
    return e


def _ref_static(ctx: AdversaryContext, point: Any = None, distance: float = 2.0,
                direction: Any = None, magnitude: float | None = None) -> np.ndarray:
    if point is not None:
        return np.asarray(point, dtype=np.float64)
    u = _unit(np.ones(ctx.dim) if direction is None else np.asarray(direction, dtype=float))
    if magnitude is None:
        return ctx.anchor + (1.0 + distance) * ctx.spread * u
    return np.clip(ctx.anchor + magnitude * u, -1e300, 1e300)


def _ref_drift(ctx: AdversaryContext, speed: float = 0.05) -> np.ndarray:
    x0 = ctx.initial_states[ctx.sender]
    return x0 + speed * ctx.round * _unit(x0 - ctx.anchor)


def _ref_hull_escape(ctx: AdversaryContext, margin: float | None = None,
                     scale: float = 1.0) -> np.ndarray:
    normal = ctx.states[ctx.normal]
    c = normal.mean(axis=0)
    u = _unit(ctx.states[ctx.receiver] - c, _unit(ctx.initial_states[ctx.receiver] - ctx.anchor))
    support = float(np.max((normal - c) @ u))
    return c + scale * (support + (ctx.own_size if margin is None else margin)) * u


def _ref_equivocate(ctx: AdversaryContext, distance: float = 1.0) -> np.ndarray:
    c = ctx.states[ctx.normal].mean(axis=0)
    x = ctx.states[ctx.receiver]
    angle = 2.0 * np.pi * ctx.receiver / len(ctx.states)
    fallback = np.zeros(ctx.dim)
    fallback[0] = np.cos(angle)
    if ctx.dim > 1:
        fallback[1] = np.sin(angle)
    return x + distance * ctx.spread * _unit(x - c, _unit(fallback))


def _ref_collude(ctx: AdversaryContext, ramp: int = 20) -> np.ndarray:
    x0 = ctx.initial_states[ctx.sender]
    fake = _ref_static(ctx, distance=0.5)
    return x0 + min(1.0, ctx.round / ramp) * (fake - x0)


def _ref_random(ctx: AdversaryContext, scale: float = 2.0) -> np.ndarray:
    pts = ctx.initial_states[ctx.normal]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    half = np.maximum((hi - lo) / 2.0, 1e-9) * scale
    return (lo + hi) / 2.0 + half * (2.0 * ctx.rng().random(ctx.dim) - 1.0)


def _ref_mimic(ctx: AdversaryContext, defect_round: int = 50, then: str = "hull_escape"
               ) -> np.ndarray:
    if ctx.round >= defect_round:
        return REFERENCES[then](ctx)
    return ctx.states[[j for j in ctx.neighbours if j not in ctx.byzantine]].mean(axis=0)


REFERENCES: dict[str, Any] = {
    "static": _ref_static, "drift": _ref_drift, "hull_escape": _ref_hull_escape,
    "equivocate": _ref_equivocate, "collude": _ref_collude, "random": _ref_random,
    "mimic": _ref_mimic,
}


@pytest.mark.parametrize(("name", "params"), CASES)
@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("round_", [1, 3, 40])
def test_batch_values_equal_the_per_call_values(name: str, params: dict[str, Any], d: int,
                                                round_: int) -> None:
    if "point" in params and d != 2:
        params = {"point": list(range(d))}
    strategy, batch, contexts = _batch(name, d=d, round_=round_, **params)
    fresh = make_strategy(name, **params)  # no state shared with the batched calls
    want = np.array([fresh.value(ctx) for ctx in contexts], dtype=np.float64)
    got = checked_values(batch_values(strategy, batch), len(batch), d, name)
    np.testing.assert_array_equal(got, want)
    # and the batch's own contexts are the ones ``value`` would have been given
    again = make_strategy(name, **params)
    np.testing.assert_array_equal(np.array([again.value(c) for c in batch.contexts()]), want)
    # the one-pair reference written from the definition agrees to rounding
    reference = REFERENCES.get(name)
    if reference is not None:
        ref = np.array([reference(ctx, **params) for ctx in contexts])
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_the_builtins_implement_values_only_but_the_evaluating_ones() -> None:
    """One implementation per strategy: ``values`` (``value`` is its batch of one), or
    ``value`` alone for the attackers that evaluate one receiver at a time."""
    for name, entry in STRATEGIES.items():
        cls = entry.cls
        assert issubclass(cls, Adversary), name
        one_at_a_time = name in ("omniscient", "evaluating")
        assert ("value" in vars(cls)) == one_at_a_time, name
        assert ("values" in vars(cls)) != one_at_a_time, name


def test_a_subclass_that_changes_value_only_is_asked_pair_by_pair() -> None:
    class Nudged(StaticOutlier):
        def value(self, ctx: AdversaryContext) -> np.ndarray:
            return super().value(ctx) + ctx.receiver

    strategy, batch, contexts = _batch("static", d=2, round_=1)
    got = np.array(batch_values(Nudged(), batch))
    np.testing.assert_array_equal(got, [Nudged().value(c) for c in contexts])
    assert not np.array_equal(got, strategy.values(batch))


def test_contexts_of_one_receiver_share_one_copy_of_its_observations() -> None:
    _, batch, _ = _batch("static", d=2, round_=1)
    contexts = batch.contexts()
    same = [c for c in contexts if c.receiver == contexts[0].receiver]
    assert len(same) == 2 and same[0].observed is same[1].observed
    assert same[0].observed is not None and np.isnan(same[0].observed).any()
    rebuilt = AdversaryBatch.of_contexts(contexts)
    assert np.array_equal(rebuilt.senders, batch.senders) and len(rebuilt) == len(batch)


def test_checked_values_names_the_first_bad_value() -> None:
    good = np.ones((3, 2))
    assert checked_values(good, 3, 2, "x") is good
    np.testing.assert_array_equal(checked_values([[1, 2], (3, 4)], 2, 2, "x"), [[1, 2], [3, 4]])
    bad = good.copy()
    bad[1, 0] = np.inf
    with pytest.raises(ScenarioError, match=r"'x' returned array\(\[inf,  1\.\]\)"):
        checked_values(bad, 3, 2, "x")
    with pytest.raises(ScenarioError, match="expected 2 finite numbers"):
        checked_values([[1, 2], [3]], 2, 2, "x")
    with pytest.raises(ScenarioError, match="returned 1 values for 2"):
        checked_values([[1, 2]], 2, 2, "x")


# --------------------------------------------------------------------------- checks


def _old_diameter(points: np.ndarray) -> float:
    x = np.asarray(points, dtype=np.float64)
    if x.ndim == 1:
        x = x.reshape(-1, 1)
    if len(x) < 2:
        return 0.0
    if len(x) > 64 and x.shape[1] > 1:
        with contextlib.suppress(QhullError, ValueError):
            x = x[ConvexHull(x).vertices]
    return float(pdist(x).max())


def _old_distance(h: HullDistance, states: np.ndarray) -> np.ndarray:
    # the hull lives in the points' centred frame (h.origin), as in HullDistance itself
    x = np.atleast_2d(np.asarray(states, dtype=np.float64)) - h.origin
    out = np.zeros(len(x))
    slack = (x @ h.hull.A.T - h.hull.b).max(axis=1)
    outside = np.flatnonzero(slack > 0)
    if outside.size and h._edges is not None:
        start, edge = h._edges
        rel = x[outside, None, :] - start[None, :, :]
        t = np.clip(np.einsum("pek,ek->pe", rel, edge) / np.einsum("ek,ek->e", edge, edge),
                    0.0, 1.0)
        gap = rel - t[:, :, None] * edge[None, :, :]
        out[outside] = np.sqrt(np.einsum("pek,pek->pe", gap, gap).min(axis=1))
        return out
    for k in outside:
        out[k] = float(np.linalg.norm(h.hull.nearest(x[k]) - x[k]))
    return out


@pytest.mark.parametrize("d", [1, 2, 3])
def test_hull_distance_and_diameter_are_unchanged(d: int) -> None:
    rng = np.random.default_rng(d)
    for trial in range(40 if d < 3 else 12):
        m = int(rng.integers(2, 80))
        x0 = rng.uniform(-5, 5, (int(rng.integers(d + 1, 9)), d))
        if trial % 7 == 0:
            x0[:, -1] = 0.0  # a flat hull
        h = HullDistance(x0)
        x = rng.uniform(-8, 8, (m, d)) * rng.uniform(0.1, 2.0)
        x[: m // 3] = x0.mean(axis=0) + 0.1 * (x[: m // 3] - x0.mean(axis=0))  # some inside
        want = _old_distance(h, x)
        np.testing.assert_array_equal(h(x), want)
        assert h.worst(x) == float(want.max())
        inside = x0.mean(axis=0) + 0.01 * (x - x0.mean(axis=0))
        assert h.worst(inside) == float(_old_distance(h, inside).max())
        assert diameter(x) == _old_diameter(x)


def test_degenerate_hulls_and_no_states_are_unchanged() -> None:
    rng = np.random.default_rng(5)
    for x0 in ([[1.0, 2.0]], [[0.0, 0.0], [3.0, 1.0]], [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]]):
        h = HullDistance(x0)
        x = rng.uniform(-3, 3, (9, len(x0[0])))
        np.testing.assert_array_equal(h(x), _old_distance(h, x))
        assert h.worst(x) == float(_old_distance(h, x).max())
        assert h(np.zeros((0, len(x0[0])))).shape == (0,)
        assert h.worst(np.zeros((0, len(x0[0])))) == 0.0


def test_monitor_records_as_before() -> None:
    x0 = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [3.0, 3.0]])
    monitor = RunMonitor(x0, safety_tol=1e-9)
    rng = np.random.default_rng(0)
    h = HullDistance(x0)
    violations = [0.0]
    for r in range(1, 30):
        x = rng.uniform(-1, 5, (4, 2))
        monitor.record(r, x, r % 3)
        violations.append(float(_old_distance(h, x).max()))
    assert monitor.safety().violation_history == tuple(violations)
    assert monitor.empty_count == sum(r % 3 for r in range(1, 30))
    monitor.record(30, [[1.0, 1.0]])  # lists still work
    assert monitor.rounds == 30


def test_byzantine_values_for_one_receiver_is_the_per_call_loop() -> None:
    from cpih_net.sim.engine import byzantine_values

    _, batch, contexts = _batch("hull_escape", d=2, round_=2)
    receiver = int(batch.receivers[0])
    rows_of = [k for k in range(len(batch)) if batch.receivers[k] == receiver]
    hood = batch.neighbours[rows_of[0]]
    observed = contexts[rows_of[0]].observed
    assert observed is not None
    rows = [hood.index(int(batch.senders[k])) for k in rows_of]
    for name in ("hull_escape", "omniscient", "tests.sim.plugin_strategy:Shift"):
        got = byzantine_values(make_strategy(name), rows, round_=2, receiver=receiver,
                               hood=hood, seed=batch.seed, states=batch.states,
                               x0=batch.initial_states, bad=batch.byzantine, sizes=batch.sizes,
                               kind="box", values=observed, rule=make_rule("wmsr", f=2),
                               alpha=0.5, initial=batch.summary)
        fresh = make_strategy(name)
        want = [fresh.value(contexts[k]) for k in rows_of]
        np.testing.assert_array_equal(np.array(got, dtype=np.float64), np.array(want))


@pytest.mark.parametrize(("neighbours", "spread"), [(5, 3.0), (20, 6.0), (30, 40.0)])
def test_among_boxes_in_chunks_equals_one_batch(neighbours: int, spread: float,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """Receivers go through the among-boxes route in chunks (bounded memory): every chunking,
    down to one receiver at a time, gives exactly the one-batch states and empties; the
    batches mix settled, clipped and empty regions, far outliers and duplicate values."""
    import cpih_net.sim.step as step

    rng = np.random.default_rng(neighbours)
    batch, m = 23, neighbours + 1
    own = rng.uniform(0, spread, (batch, 2))
    values = rng.uniform(0, spread, (batch, m, 2))
    values[::4, -1] = [1e6, -1e6]  # far outliers
    values[1::5, 1] = values[1::5, 2]  # duplicates
    values[2] = np.round(values[2])  # ties
    idx = rng.integers(0, m, batch)
    sizes = np.full((batch, m), 0.3)
    rule = make_rule("cpih")
    monkeypatch.setattr(step, "CELLS_PER_CHUNK", 1 << 40)
    assert step.receivers_per_chunk(neighbours) >= batch
    whole = step.agent_steps(rule, own, values, idx, sizes=sizes, alpha=0.5)
    assert not whole[1].all()  # some regions are not empty: the clipping runs
    for cells in (1, 3 * step.receivers_per_chunk(neighbours) // batch + 1, 5000):
        monkeypatch.setattr(step, "CELLS_PER_CHUNK", cells)
        part = step.agent_steps(rule, own, values, idx, sizes=sizes, alpha=0.5)
        np.testing.assert_array_equal(part[0], whole[0])
        np.testing.assert_array_equal(part[1], whole[1])


@pytest.mark.slow
def test_a_complete_graph_round_runs_in_bounded_memory() -> None:
    """300 agents on a complete graph (199 normal receivers of 299 boxes each): one batch of
    them at once peaked at about 800 MiB (tracemalloc); in chunks the round stays near 11 MiB."""
    import tracemalloc

    from cpih_net.sim.engine import simulate
    from cpih_net.sim.scenario import scenario_from_dict

    scenario = scenario_from_dict({
        "rounds": 1, "agents": 300, "dim": 2, "initial": {"low": 0.0, "high": 40.0},
        "imprecision": {"kind": "box", "size": 0.5}, "rule": {"name": "cpih"},
        "adversary": {"count": 99, "strategy": "static"}})
    tracemalloc.start()
    try:
        result = simulate(scenario)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert result.states.shape == (2, 300, 2)
    assert peak < 256 << 20, f"peak {peak / 2**20:.0f} MiB"


# ---- the equivocating attacker's receivers together against its one-receiver push


def _equivocation_states(layout: str, d: int, seed: int) -> tuple[np.ndarray, frozenset[int]]:
    """48 agents, the last 8 Byzantine, the 40 normal ones placed as an attacker would like."""
    rng = np.random.default_rng(seed)
    n, bad = 48, frozenset(range(40, 48))
    if layout == "grid":  # integer states: duplicates, ties, and an exact centroid of 40
        half = rng.integers(-3, 4, (20, d)).astype(float)
        half[::4] = 0.0  # ten receivers on the centroid, which is exactly 0 (symmetric sums)
        states = np.vstack([half, -half, rng.integers(-3, 4, (8, d)).astype(float)])
    elif layout == "near_centroid":  # receivers within 1e-12 of the centroid: the fallback
        states = rng.uniform(-1.0, 1.0, (n, d))
        offsets = rng.uniform(-1e-13, 1e-13, (14, d))
        for _ in range(60):  # the centroid moves with them: to its fixed point
            states[:40:3] = states[:40].mean(axis=0) + offsets
    elif layout in ("far", "overflow", "limit"):  # squares beyond the float range, mixed in
        scale = {"far": 1e150, "overflow": 1e200, "limit": 1e300}[layout]
        states = rng.uniform(-1.0, 1.0, (n, d))
        states[rng.choice(40, 12, replace=False)] *= scale
    else:
        states = rng.uniform(-50.0, 50.0, (n, d))
    return states, bad


@pytest.mark.parametrize("layout", ["uniform", "grid", "near_centroid", "far", "overflow",
                                    "limit"])
@pytest.mark.parametrize("d", [1, 2, 3])
def test_equivocate_together_is_its_one_receiver_push_bit_for_bit(layout: str, d: int) -> None:
    """``Equivocate.values`` pushes every plain receiver at once: the same bits as its
    one-receiver ``_push`` (the route it replaced), with receivers on or within ``1e-12`` of
    the centroid (the fallback direction), duplicates, and directions whose squares overflow
    (``1e200``, ``1e300``) among them."""
    for seed in range(4):
        states, bad = _equivocation_states(layout, d, seed)
        rng = np.random.default_rng(seed + 100)
        x0 = states + rng.uniform(-1.0, 1.0, states.shape)
        receivers = np.concatenate([rng.permutation(40), rng.integers(0, 40, 30)])
        senders = rng.choice(sorted(bad), receivers.size)
        batch = AdversaryBatch(
            round=3, seed=seed, states=states, initial_states=x0, byzantine=bad,
            senders=senders, receivers=receivers,
            neighbours=[(int(i), int(j)) for i, j in zip(receivers, senders, strict=True)],
            sizes=np.full(48, 0.3), kind="box")
        for distance in (1.0, 0.7, 3.0):
            strategy = make_strategy("equivocate", distance=distance)
            c = states[batch.normal].mean(axis=0)
            want = np.array([strategy._push(states, c, int(i), batch.spread) for i in receivers])
            got = strategy.values(batch)
            assert got.shape == want.shape
            assert np.array_equal(got, want), (layout, d, seed, distance)
            assert np.all(np.isfinite(got))
        if layout in ("grid", "near_centroid"):  # the fallback was taken
            norms = np.linalg.norm(states[:40] - states[:40].mean(axis=0), axis=1)
            assert (norms <= 1e-12).sum() >= 6
        if layout in ("overflow", "limit"):  # and the squares overflowed
            with np.errstate(over="ignore"):
                assert np.any(np.isinf(np.sum((states[:40] - c) ** 2, axis=1)))
