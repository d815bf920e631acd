from __future__ import annotations

import numpy as np
import pytest

from cpih_net.errors import InvalidInputError
from cpih_net.geometry import ConvexPolytope
from cpih_net.sim.adversaries import (
    STRATEGIES,
    HullEscape,
    Omniscient,
    Strategy,
    make_strategy,
)
from cpih_net.sim.checks import HullDistance
from cpih_net.sim.rules import make_rule

from .conftest import context

NORMAL = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [4.0, 6.0]])
STATES = np.vstack([NORMAL, [[5.0, 5.0]], [[6.0, 4.0]]])  # agents 5 and 6 are Byzantine
BYZ = {5, 6}
HULL = ConvexPolytope.from_vertices(NORMAL)
OUTSIDE = HullDistance(NORMAL)


def test_every_strategy_gives_a_finite_value_of_the_right_dimension() -> None:
    for d in (1, 2, 3):
        x = np.random.default_rng(d).uniform(0, 10, (7, d))
        for name in STRATEGIES:
            strategy = make_strategy(name)
            assert isinstance(strategy, Strategy)
            for receiver in (0, 3):
                ctx = context(x, BYZ, receiver=receiver, observed=None)
                v = strategy.value(ctx)
                assert v.shape == (d,) and np.all(np.isfinite(v)), name


def test_static_outlier() -> None:
    ctx = context(STATES, BYZ)
    np.testing.assert_array_equal(make_strategy("static", point=[1, 2]).value(ctx), [1.0, 2.0])
    far = make_strategy("static", distance=2.0).value(ctx)
    assert OUTSIDE.one(far) > 5.0
    assert np.array_equal(far, make_strategy("static").value(context(STATES, BYZ, receiver=3)))
    with pytest.raises(InvalidInputError, match="coordinates"):
        make_strategy("static", point=[1, 2, 3]).value(ctx)


def test_drift_away_moves_linearly_from_its_own_state() -> None:
    s = make_strategy("drift", speed=0.5)
    v0, v10, v20 = (s.value(context(STATES, BYZ, sender=6, round=r)) for r in (0, 10, 20))
    np.testing.assert_allclose(v0, STATES[6])
    np.testing.assert_allclose(v20 - v10, v10 - v0)
    assert np.linalg.norm(v20 - v10) == pytest.approx(5.0)
    anchor = NORMAL.mean(axis=0)
    assert np.linalg.norm(v20 - anchor) > np.linalg.norm(v0 - anchor)


def test_hull_escape_sits_just_outside_on_the_receivers_side() -> None:
    sizes = np.full(7, 0.5)
    for receiver in range(5):
        v = HullEscape().value(context(STATES, BYZ, receiver=receiver, sizes=sizes))
        assert 0.0 < OUTSIDE.one(v) <= 0.5 + 1e-9
        side = NORMAL[receiver] - NORMAL.mean(axis=0)
        assert np.dot(v - NORMAL.mean(axis=0), side) > 0
    on_boundary = HullEscape(margin=0.0).value(context(STATES, BYZ, receiver=1))
    assert OUTSIDE.one(on_boundary) == pytest.approx(0.0, abs=1e-9)


def test_equivocation_differs_per_receiver_and_pulls_apart() -> None:
    s = make_strategy("equivocate", distance=1.0)
    values = [s.value(context(STATES, BYZ, receiver=i)) for i in range(5)]
    assert len({tuple(v) for v in values}) == 5
    centre = NORMAL.mean(axis=0)
    for i, v in enumerate(values):
        assert np.linalg.norm(v - centre) > np.linalg.norm(NORMAL[i] - centre)


def test_colluders_converge_on_one_fake_point() -> None:
    s = make_strategy("collude", ramp=10)
    early = [s.value(context(STATES, BYZ, sender=j, round=1)) for j in (5, 6)]
    late = [s.value(context(STATES, BYZ, sender=j, round=10, receiver=r)) for j, r in
            ((5, 0), (6, 3))]
    assert not np.allclose(early[0], early[1])
    np.testing.assert_allclose(late[0], late[1])
    assert OUTSIDE.one(late[0]) > 0


def test_mimic_then_defect() -> None:
    s = make_strategy("mimic", defect_round=5, then="static", then_params={"point": [99, 99]})
    before = s.value(context(STATES, BYZ, round=4))
    assert HULL.contains(before) and OUTSIDE.one(before) == 0
    np.testing.assert_array_equal(s.value(context(STATES, BYZ, round=5)), [99.0, 99.0])


def test_random_is_seeded_and_inside_the_inflated_box() -> None:
    s = make_strategy("random", scale=2.0)
    a = s.value(context(STATES, BYZ, receiver=1, round=3))
    assert np.array_equal(a, s.value(context(STATES, BYZ, receiver=1, round=3)))
    assert not np.array_equal(a, s.value(context(STATES, BYZ, receiver=2, round=3)))
    draws = np.array([s.value(context(STATES, BYZ, round=r)) for r in range(200)])
    assert draws.min() >= -5.0 and draws.max() <= 15.0 and np.ptp(draws) > 15


def _observed(receiver: int, size: float) -> np.ndarray:
    rng = np.random.default_rng(receiver)
    obs = STATES + rng.uniform(-size, size, STATES.shape)
    obs[receiver] = STATES[receiver]
    obs[list(BYZ)] = np.nan
    return obs


def test_omniscient_is_at_least_as_bad_as_hull_escape() -> None:
    rule = make_rule("centerpoint")
    sizes = np.full(7, 1.0)
    strategy = Omniscient(directions=8)
    for receiver in (0, 2):
        obs = _observed(receiver, 1.0)
        ctx = context(STATES, BYZ, receiver=receiver, sizes=sizes, observed=obs, rule=rule,
                      alpha=1.0)

        def damage(value: np.ndarray, obs: np.ndarray = obs, receiver: int = receiver) -> float:
            values = obs.copy()
            values[list(BYZ)] = value
            target = rule.target(STATES[receiver], values, receiver)
            assert target is not None
            return OUTSIDE.one(target)

        worst = strategy.value(ctx)
        assert damage(worst) >= damage(HullEscape().value(ctx)) - 1e-12
        np.testing.assert_array_equal(strategy.value(ctx), worst)  # cached per (round, receiver)
    assert strategy._cache.hits == 1


def test_omniscient_without_knowledge_falls_back_to_hull_escape() -> None:
    ctx = context(STATES, BYZ, receiver=1)
    np.testing.assert_array_equal(Omniscient().value(ctx), HullEscape().value(ctx))


def test_user_strategy_by_dotted_path() -> None:
    for path in ("tests.sim.plugin_strategy:Shift", "tests.sim.plugin_strategy.Shift"):
        s = make_strategy(path, offset=2.0)
        np.testing.assert_array_equal(s.value(context(STATES, BYZ, receiver=1)), [12.0, 2.0])


@pytest.mark.parametrize(
    ("name", "params", "message"),
    [
        ("sneaky", {}, "unknown strategy"),
        ("tests.sim.no_such_module:X", {}, "cannot import"),
        ("tests.sim.plugin_strategy:Nope", {}, "has no 'Nope'"),
        ("tests.sim.plugin_strategy:NoValue", {}, "no value"),
        ("static", {"colour": "red"}, "takes no parameter .colour. .it takes point, distance"),
    ],
)
def test_bad_strategies(name: str, params: dict[str, object], message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        make_strategy(name, **params)
