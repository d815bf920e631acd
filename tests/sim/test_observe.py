from __future__ import annotations

import numpy as np
import pytest

from cpih_net.errors import InvalidInputError
from cpih_net.geometry import Ball, Box, Point
from cpih_net.sim.observe import observe, region_around

MODELS = ("uniform", "worst_case", "gaussian")


def _draws(model: str, kind: str, d: int, size: float = 1.0, count: int = 400) -> np.ndarray:
    s = np.full(d, 5.0)
    return np.array([observe(model, 9, r, 1, 2, s, kind=kind, size=size, anchor=np.zeros(d))
                     for r in range(count)]) - s


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("kind", ["box", "ball"])
@pytest.mark.parametrize("d", [1, 2, 3])
def test_observations_stay_in_the_region(model: str, kind: str, d: int) -> None:
    offsets = _draws(model, kind, d, size=0.7, count=200)
    norms = np.abs(offsets).max(axis=1) if kind == "box" else np.linalg.norm(offsets, axis=1)
    assert np.all(norms <= 0.7 + 1e-12)
    # and the region the receiver builds around the observation holds the true state
    obs = offsets[0] + 5.0
    assert region_around(kind, obs, 0.7).contains(np.full(d, 5.0), tol=1e-12)


def test_uniform_fills_the_box() -> None:
    offsets = _draws("uniform", "box", 2, count=2000)
    assert np.all(np.abs(offsets.mean(axis=0)) < 0.06)
    assert np.allclose(offsets.std(axis=0), 1 / np.sqrt(3), atol=0.03)
    assert np.abs(offsets).max() > 0.99


def test_uniform_fills_the_ball() -> None:
    radii = np.linalg.norm(_draws("uniform", "ball", 2, count=2000), axis=1)
    # P(r <= 1/2) = 1/4 for a uniform disc
    assert abs(np.mean(radii <= 0.5) - 0.25) < 0.04


def test_gaussian_is_concentrated() -> None:
    g = _draws("gaussian", "box", 2, count=2000)
    assert np.all(np.abs(g.mean(axis=0)) < 0.05)
    assert np.all(g.std(axis=0) < 0.5)  # sigma 0.5, truncated at 2 sigma: about 0.44
    assert np.all(g.std(axis=0) > 0.38)
    radii = np.linalg.norm(_draws("gaussian", "ball", 3, count=1000), axis=1)
    assert np.mean(radii) < np.mean(np.linalg.norm(_draws("uniform", "ball", 3, count=1000),
                                                   axis=1))


def test_worst_case_pulls_away_from_the_anchor() -> None:
    v = observe("worst_case", 0, 1, 0, 1, [5.0, -2.0], kind="box", size=0.5, anchor=[0.0, 0.0])
    np.testing.assert_array_equal(v, [5.5, -2.5])
    v = observe("worst_case", 0, 1, 0, 1, [3.0, 4.0], kind="ball", size=1.0, anchor=[0.0, 0.0])
    np.testing.assert_allclose(v, [3.6, 4.8])
    with pytest.raises(InvalidInputError, match="anchor"):
        observe("worst_case", 0, 1, 0, 1, [0.0], kind="box", size=1.0)


def test_own_state_and_zero_size_are_exact() -> None:
    s = np.array([1.0, 2.0])
    np.testing.assert_array_equal(observe("uniform", 0, 1, 3, 3, s, kind="box", size=5.0), s)
    np.testing.assert_array_equal(observe("gaussian", 0, 1, 3, 4, s, kind="ball", size=0.0), s)


def test_observations_are_keyed_by_round_sender_receiver() -> None:
    def obs(seed: int, r: int, j: int, i: int) -> np.ndarray:
        return observe("uniform", seed, r, j, i, [0.0, 0.0], kind="box", size=1.0)

    np.testing.assert_array_equal(obs(1, 2, 3, 4), obs(1, 2, 3, 4))
    keys = [(2, 2, 3, 4), (1, 3, 3, 4), (1, 2, 4, 4), (1, 2, 3, 5), (1, 2, 4, 3)]
    assert all(not np.array_equal(obs(1, 2, 3, 4), obs(*k)) for k in keys)


def test_region_around() -> None:
    assert isinstance(region_around("box", [0.0], 0.0), Point)
    assert isinstance(region_around("box", [0.0, 1.0], 1.0), Box)
    assert isinstance(region_around("ball", [0.0, 1.0], 1.0), Ball)
    with pytest.raises(InvalidInputError, match="kind"):
        region_around("hexagon", [0.0], 1.0)
    with pytest.raises(InvalidInputError, match="model"):
        observe("laplace", 0, 1, 0, 1, [0.0], kind="box", size=1.0)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("kind", ["box", "ball"])
def test_observe_many_equals_observe(model: str, kind: str) -> None:
    from cpih_net.sim.observe import observe_many

    rng = np.random.default_rng(4)
    m, d = 60, 3
    senders, receivers = rng.integers(0, 9, m), rng.integers(0, 9, m)
    states = rng.uniform(-5, 5, (m, d))
    sizes = rng.choice([0.0, 0.3, 1.0], m)
    batch = observe_many(model, 8, 5, senders, receivers, states, kind=kind, sizes=sizes,
                         anchor=np.zeros(d))
    single = np.array([observe(model, 8, 5, int(s), int(r), x, kind=kind, size=float(z),
                               anchor=np.zeros(d))
                       for s, r, x, z in zip(senders, receivers, states, sizes, strict=True)])
    np.testing.assert_array_equal(batch, single)
