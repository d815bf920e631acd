"""Theorem 4 of ``docs/agreement.md``: in one dimension, under imprecision that grows with
distance (``a = 0``), ``cpih_self`` at a level ``t`` with ``N - F >= 2t - 1`` normal agents on
a complete graph contracts the normal agents' diameter by at least ``1 - alpha * rho / 2`` per
round, ``rho = (1 - b) / (1 + b)``, whatever the Byzantine agents send and wherever the
observations fall in the model's set (worst case included).

The property is checked one round at a time, straight from the statement: normal states of
every layout (spread, two clusters, ties, tiny and large scales), every observation on the
model's boundary or inside it, and liars that send the receiver's own value, the extremes, far
values, a value beside the receiver, another agent's state, or (the attacker aimed at the
theorem) the candidate that pushes each receiver farthest outwards after evaluating the rule.
Then the whole run: the diameter is below 1e-6 of the initial one by the round the theorem
predicts, under every built-in attack. The two hypotheses that matter are shown to matter:
without self-trust (``cpih``) the bound fails, and with fewer than ``2t - 1`` normal agents two
clusters never move.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpih_net.sim.engine import simulate
from cpih_net.sim.rules import make_rule
from cpih_net.sim.scenario import scenario_from_dict
from cpih_net.sim.step import agent_step

Liar = Callable[[int], float]


def contraction(b: float, alpha: float) -> float:
    """Theorem 4's factor per round."""
    return 1.0 - alpha * (1.0 - b) / (1.0 + b) / 2.0


def next_states(rule_name: str, level: int | None, x: np.ndarray, n_liars: int, b: float,
                alpha: float, rng: np.random.Generator, liar_mode: str) -> np.ndarray:
    """One synchronous round of the normal agents at ``x`` (1-D), with ``n_liars`` liars."""
    rule = make_rule(rule_name) if level is None else make_rule(rule_name, level=level)
    normal = x.size
    n = normal + n_liars
    lo, hi = float(x.min()), float(x.max())
    spread = hi - lo

    def observed(k: int, j: int) -> float:
        # anywhere in {v : |x_j - v| <= b |x_j - x_k|}, its two ends often
        u = float(rng.choice([-1.0, 1.0, rng.uniform(-1.0, 1.0)]))
        return float(x[j] + b * abs(x[j] - x[k]) * u)

    def step(k: int, values: np.ndarray) -> float:
        out = agent_step(rule, [x[k]], values.reshape(n, 1), k, sizes=np.zeros(n),
                         alpha=alpha, per_distance=b)
        return float(out.state[0])

    new = np.empty(normal)
    for k in range(normal):
        values = np.empty(n)
        values[:normal] = [x[k] if j == k else observed(k, j) for j in range(normal)]
        candidates = [x[k], hi, lo, hi + 1e6 * spread, lo - 1e6 * spread,
                      x[k] + 1e-9 * spread, x[k] - 1e-9 * spread, *x.tolist()]
        if liar_mode == "evaluating":
            # the attacker aimed at the bound: every liar sends the candidate that moves this
            # receiver farthest outwards (up for the upper half, down for the lower)
            outwards = 1.0 if x[k] >= (lo + hi) / 2 else -1.0
            best, best_value = -math.inf, candidates[0]
            for c in candidates:
                values[normal:] = c
                moved = outwards * step(k, values)
                if moved > best:
                    best, best_value = moved, c
            values[normal:] = best_value
        else:
            values[normal:] = [candidates[int(rng.integers(len(candidates)))]
                               for _ in range(n_liars)]
        new[k] = step(k, values)
    return new


def draw_round(seed: int, rule_name: str = "cpih_self") -> tuple[float, float, float, bool]:
    """An instance of Theorem 4's hypotheses from ``seed``; returns (D, D', bound, safe)."""
    rng = np.random.default_rng(seed)
    f = int(rng.integers(0, 3))
    n = int(rng.integers(3 * f + 1, 3 * f + 5))
    default_level = math.ceil(n / 2)
    level: int | None = f + 1
    if n - f >= 2 * default_level - 1 and rng.random() < 0.3:
        level = None  # the default level where the hypothesis holds for it (F <= 1, N even)
    b = float(rng.choice([0.0, 0.01, 0.1, 0.3, 0.5, 0.8, 0.95]))
    alpha = float(rng.choice([0.1, 0.5, 1.0]))
    normal = n - f
    layout = int(rng.integers(0, 4))
    scale = 10.0 ** rng.uniform(-6, 6)
    if layout == 0:
        x = rng.uniform(0.0, 1.0, normal)
    elif layout == 1:
        x = rng.choice([0.0, 1.0], normal)  # two clusters
    elif layout == 2:
        x = np.round(rng.uniform(0.0, 3.0, normal)) / 3.0  # ties
    else:
        x = np.sort(rng.uniform(0.0, 1.0, normal)) ** 6  # crowded at one end
    x = 1e3 * scale + scale * x  # away from the origin, at any scale
    x[int(rng.integers(normal))] = 1e3 * scale  # never all equal
    x[int(rng.integers(normal))] = 1e3 * scale + scale
    mode = str(rng.choice(["random", "evaluating"]))
    new = next_states(rule_name, level, x, f, b, alpha, rng, mode)
    d0, d1 = float(np.ptp(x)), float(np.ptp(new))
    slack = 1e-9 * d0
    safe = bool(new.min() >= x.min() - slack and new.max() <= x.max() + slack)
    return d0, d1, contraction(b, alpha) * d0, safe


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_each_round_contracts_the_diameter_by_the_theorems_factor(seed: int) -> None:
    d0, d1, bound, safe = draw_round(seed)
    assert safe
    assert d1 <= bound + 1e-9 * d0, (d0, d1, bound)


def test_the_check_catches_a_rule_without_self_trust() -> None:
    """The same check on ``cpih`` (the own state may be dropped as a possible liar's): it
    fails, so the property above is not vacuous."""
    def fails(seed: int) -> bool:
        d0, d1, bound, _ = draw_round(seed, "cpih")
        return d1 > bound + 1e-9 * d0

    assert any(fails(seed) for seed in range(300))


def test_too_few_normal_agents_for_the_level_stall_two_clusters() -> None:
    """N = 7, F = 1 at the default level t = 4: 6 normal agents < 2t - 1. Two clusters of
    three, exact values, and a liar who sends each receiver its own position: no one moves,
    with or without imprecision (the hypothesis N - F >= 2t - 1 is needed)."""
    x = np.array([0.0, 0.0, 0.0, 10.0, 10.0, 10.0])
    for b in (0.0, 0.1):
        rule = make_rule("cpih_self")
        for k in range(6):
            values = np.append(x, x[k]).reshape(7, 1)
            out = agent_step(rule, [x[k]], values, k, sizes=np.zeros(7), alpha=1.0,
                             per_distance=b)
            assert out.state[0] == x[k]
    # at level F + 1 = 2 the same agents meet at once
    rule = make_rule("cpih_self", level=2)
    new = [agent_step(rule, [x[k]], np.append(x, x[k]).reshape(7, 1), k, sizes=np.zeros(7),
                      alpha=1.0, per_distance=0.0).state[0] for k in range(6)]
    assert np.ptp(new) <= contraction(0.0, 1.0) * 10.0


ATTACKS = ["static", "drift", "hull_escape", "equivocate", "collude", "mimic", "random",
           "omniscient",
           pytest.param("evaluating", marks=pytest.mark.slow)]  # 96 plans per receiver: ~30 s


@pytest.mark.parametrize("model", ["worst_case", pytest.param("uniform", marks=pytest.mark.slow)])
@pytest.mark.parametrize("strategy", ATTACKS)
def test_a_run_reaches_a_millionth_by_the_predicted_round(model: str, strategy: str) -> None:
    b, alpha = 0.1, 0.5
    rounds = math.ceil(math.log(1e-6) / math.log(contraction(b, alpha)))  # 61
    scenario = scenario_from_dict({
        "name": "distance-1d", "seed": 0, "rounds": rounds, "agents": 7, "dim": 1,
        "initial": {"distribution": "uniform", "low": 0.0, "high": 40.0},
        "network": {"topology": "complete"},
        "imprecision": {"kind": "box", "size": 0.0, "per_distance": b, "model": model},
        "rule": {"name": "cpih_self", "alpha": alpha, "level": 3},
        "adversary": {"count": 2, "strategy": strategy},
        "output": {"plots": False},
    })
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # far values of some attacks overflow norms
        run = simulate(scenario)
    assert run.safety.held and run.safety.max_violation == 0.0
    history = np.asarray(run.agreement.diameter_history)
    assert history[-1] <= 1e-6 * history[0]
    ratios = history[1:] / history[:-1]
    assert ratios.max() <= contraction(b, alpha) + 1e-9
