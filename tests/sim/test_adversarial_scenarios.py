"""Scenario-level attacks on CPIH's promise: far outliers, the evaluating attacker, sweeps.

* Regression scenarios, one per route the fuzzer broke (1D, 2D general and boxes fast route,
  3D, balls, exact and imprecise, uniform and worst-case observations): the smallest instance
  found, run through :func:`~cpih_net.sim.engine.simulate`. Each must stay in the hull and
  finish without an error.
* Far static outliers must neither fling the agents out (magnitudes up to 1e300) nor freeze
  them (an outlier 1e10 away froze the paper's scenario: nobody moved for the whole run).
* The evaluating attacker (``adversary.strategy = "evaluating"``): deterministic, bounded cost,
  it finds violations where they exist (a non-resilient rule) and none against CPIH.
* Small versions of ``examples/sweeps/far-outliers.toml`` and ``examples/sweeps/evaluating.toml``
  through ``cpih sweep``: zero CPIH violations within the bound, no errors.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cpih_net.cli import main
from cpih_net.sim.adversaries import AdversaryContext, Evaluating, HullEscape, make_strategy
from cpih_net.sim.engine import simulate
from cpih_net.sim.network import sharp_bound
from cpih_net.sim.rules import make_rule
from cpih_net.sim.scenario import load_scenario, scenario_from_dict

SWEEPS = Path(__file__).resolve().parents[2] / "examples" / "sweeps"

S_1D_A = [[2.62], [2.98], [8.14]]
S_1D_B = [[8.05], [8.08], [5.15]]
S_2D_A = [[6.37, 2.7], [0.41, 0.17], [8.13, 9.13], [6.07, 7.29]]
S_2D_B = [[8.05, 8.08], [5.15, 2.86], [0.54, 3.83], [4.08, 0.45]]
S_2D_C = [[8.05, 8.08], [5.15, 2.86], [0.54, 3.83], [4.08, 0.45], [0.49, 9.99]]
S_3D = [[6.37, 2.7, 0.41], [0.17, 8.13, 9.13], [6.07, 7.29, 5.44], [9.35, 8.16, 0.03],
        [8.57, 0.34, 7.3]]
#: agent 2 is the Byzantine one here (the receiver that crashed is agent 4)
S_3D_TINY = [[-19.999350979171247, -19.99961352412912, -19.99952537470727],
             [-19.99935218298189, -19.999616776835495, -19.9995256888165],
             [-19.999, -19.999, -19.999],
             [-19.999022445571114, -19.999, -19.999439650729297],
             [-19.999226635381234, -19.999277546173627, -19.999492929793533]]

#: (id, states (the last agent Byzantine), static point, kind, size, model, rules)
REGRESSIONS = [
    ("1d-box", S_1D_A, [-1e9], "box", 0.5, "uniform", ("cpih",)),
    ("1d-box-worst", S_1D_A, [-1e9], "box", 0.5, "worst_case", ("cpih",)),
    ("1d-ball", S_1D_B, [1e9], "ball", 0.5, "uniform", ("cpih",)),
    ("2d-exact", S_2D_A, [-4.9e8, -8.7e8], "box", 0.0, "uniform", ("cpih", "cpih_self")),
    ("2d-box-fast-route", S_2D_B, [4.2e8, 9.1e8], "box", 0.5, "uniform", ("cpih",)),
    ("2d-box-worst", S_2D_C, [2.2e8, -9.8e8], "box", 0.5, "worst_case", ("cpih",)),
    ("2d-ball", S_2D_A, [-4.9e8, -8.7e8], "ball", 0.5, "uniform", ("cpih", "cpih_self")),
    ("2d-ball-worst", S_2D_A, [-4.9e8, -8.7e8], "ball", 0.5, "worst_case", ("cpih", "cpih_self")),
    ("3d-exact", S_3D, [-7.6e8, -5.6e8, -3.3e8], "box", 0.0, "uniform", ("cpih", "cpih_self")),
    # this one crashed (NumericalError from HiGHS) with cpih
    ("3d-box", S_3D, [3.6e9, 9.2e9, -1.1e9], "box", 0.5, "uniform", ("cpih", "cpih_self")),
    ("3d-box-worst", S_3D, [3.6e9, 9.2e9, -1.1e9], "box", 0.5, "worst_case", ("cpih", "cpih_self")),
    ("3d-ball", S_3D, [3.6e9, 9.2e9, -1.1e9], "ball", 0.5, "uniform", ("cpih", "cpih_self")),
    # fuzz9-3: a tiny honest cloud at offset -20 and two huge coordinates made the slack LP
    # fail (NumericalError from HiGHS) with self-trust (Byzantine: agent 2)
    ("3d-exact-tiny-cloud", S_3D_TINY, [1e163, -19.999277546173627, -1e266], "box", 0.0,
     "uniform", ("cpih_self",)),
]
#: regressions whose Byzantine agent is not the last one
BYZANTINE_IDS = {"3d-exact-tiny-cloud": [2]}


def regression_spec(states: list[list[float]], point: list[float], kind: str, size: float,
                    model: str, rule: str, safe_point: str, rounds: int = 1,
                    ids: list[int] | None = None) -> dict[str, Any]:
    n, d = len(states), len(states[0])
    spec: dict[str, Any] = {"agents": n, "dim": d, "rounds": rounds,
            "initial": {"distribution": "explicit", "states": states},
            "imprecision": {"kind": kind, "size": size, "model": model},
            "rule": {"name": rule, "safe_point": safe_point, "alpha": 0.5},
            "adversary": {"count": sharp_bound(n, d), "strategy": "static",
                          "params": {"point": point}},
            "checks": {"safety_tol": 1e-9}}
    if ids is not None:
        spec["adversary"]["ids"] = ids
    return spec


def _cases() -> list[Any]:
    out = []
    for name, states, point, kind, size, model, rules in REGRESSIONS:
        for rule in rules:
            for sp in ("chebyshev", "nearest", "centroid"):
                out.append(pytest.param(states, point, kind, size, model, rule, sp,
                                        BYZANTINE_IDS.get(name), id=f"{name}-{rule}-{sp}"))
    return out


@pytest.mark.parametrize(("states", "point", "kind", "size", "model", "rule", "safe_point",
                          "ids"), _cases())
def test_far_static_outlier_regression(states: list[list[float]], point: list[float], kind: str,
                                       size: float, model: str, rule: str, safe_point: str,
                                       ids: list[int] | None) -> None:
    s = scenario_from_dict(regression_spec(states, point, kind, size, model, rule, safe_point,
                                           ids=ids))
    r = simulate(s)
    assert r.resilience.all_sharp
    assert r.safety.held, (r.safety.max_violation, r.states[-1].tolist())


# ---------------------------------------------------------------------------------------------
# far static outliers in the paper's scenario: neither flung out nor frozen

MAGNITUDES = [1e3, -1e9, 1e10, 1e20, 1e50, 1e100, -1e300]


def far_outlier_run(seed: int, magnitude: float, size: float, rule: str = "cpih",
                    rounds: int = 20, **more: object) -> Any:
    overrides: list[tuple[str, object]] = [
        ("rounds", rounds), ("seed", seed), ("rule.name", rule), ("imprecision.size", size),
        ("adversary.params.magnitude", magnitude), ("checks.safety_tol", 1e-9)]
    overrides += list(more.items())
    return simulate(load_scenario(SWEEPS / "far-outliers.toml", overrides))


@pytest.mark.parametrize("magnitude", MAGNITUDES)
@pytest.mark.parametrize("rule", ["cpih", "cpih_self"])
@pytest.mark.parametrize("size", [0.0, 1.0])
def test_far_outlier_does_not_fling_the_agents(magnitude: float, rule: str, size: float) -> None:
    r = far_outlier_run(0, magnitude, size, rule, rounds=3)
    assert r.safety.held, (magnitude, r.safety.max_violation)


@pytest.mark.parametrize("magnitude", [1e10, 1e20, 1e100, -1e300])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_far_outlier_does_not_freeze_the_agents(seed: int, magnitude: float) -> None:
    """An outlier 1e9 away lets the paper's agents shrink their diameter by 4x to 7x in 20
    rounds; one farther away must not stop them (it froze them: 36.1 -> 36.1)."""
    r = far_outlier_run(seed, magnitude, 1.0)
    assert r.safety.held
    assert r.agreement.final_diameter <= 0.5 * r.agreement.initial_diameter, (
        r.agreement.initial_diameter, r.agreement.final_diameter)
    moved = np.abs(r.states[1] - r.states[0]).max(axis=1)
    assert np.count_nonzero(moved[: r.scenario.agents - 1] > 0) >= 1


# ---------------------------------------------------------------------------------------------
# the evaluating attacker


def _ctx(receiver: int, sender: int, observed: np.ndarray, states: np.ndarray,
         rule: str = "cpih", seed: int = 3) -> AdversaryContext:
    n = len(states)
    return AdversaryContext(
        round=1, sender=sender, receiver=receiver, seed=seed, states=states,
        initial_states=states, byzantine=frozenset({n - 2, n - 1}), neighbours=tuple(range(n)),
        sizes=np.full(n, 0.5), kind="box", observed=observed, rule=make_rule(rule), alpha=0.5)


def _world() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(5)
    states = rng.uniform(0, 10, (7, 2))
    observed = states + rng.uniform(-0.5, 0.5, states.shape)
    observed[0] = states[0]
    observed[5:] = np.nan
    return states, observed


def test_evaluating_is_deterministic_and_order_free() -> None:
    states, observed = _world()
    a, b = Evaluating(budget=20), Evaluating(budget=20)
    first = [a.value(_ctx(0, 5, observed, states)), a.value(_ctx(0, 6, observed, states))]
    # the other instance is asked by the other sender first
    second = [b.value(_ctx(0, 6, observed, states)), b.value(_ctx(0, 5, observed, states))]
    np.testing.assert_array_equal(first[0], second[1])
    np.testing.assert_array_equal(first[1], second[0])
    assert all(np.all(np.isfinite(v)) for v in first)


def test_evaluating_spends_at_most_its_budget_per_receiver() -> None:
    states, observed = _world()
    attacker = Evaluating(budget=17)
    for receiver in (0, 1, 2):
        obs = observed.copy()
        obs[receiver] = states[receiver]
        for sender in (5, 6):
            attacker.value(_ctx(receiver, sender, obs, states))
    assert attacker.evaluations == 3 * 17


def test_evaluating_candidates_cover_the_hostile_placements() -> None:
    states, observed = _world()
    ctx = _ctx(0, 5, observed, states)
    pool = Evaluating().candidates(ctx, observed, np.random.default_rng(0))
    honest = observed[:5]
    assert np.all(np.isfinite(pool))
    assert np.abs(pool).max() >= 1e299  # far, up to 1e300
    ties = [np.any(np.all(pool == h, axis=1)) for h in honest]
    assert all(ties)  # exact ties with every honest value
    ulp = np.nextafter(honest[1], honest.mean(axis=0))
    assert np.any(np.all(pool == ulp, axis=1))


def test_evaluating_without_knowledge_falls_back_to_hull_escape() -> None:
    states, _observed = _world()
    ctx = _ctx(0, 5, _observed, states)
    blind = dataclasses.replace(ctx, observed=None)
    np.testing.assert_array_equal(Evaluating().value(blind), HullEscape().value(blind))


def test_evaluating_breaks_a_rule_that_is_not_resilient() -> None:
    # control: the same attacker, against the plain mean within the bound, drags the agents
    # out of the hull at once (so a clean CPIH run below means something)
    s = scenario_from_dict({"rounds": 2, "agents": 6, "rule": {"name": "mean"},
                            "adversary": {"count": 1, "strategy": "evaluating",
                                          "params": {"budget": 16}}})
    r = simulate(s)
    assert not r.safety.held and r.safety.first_violation_round == 1


@pytest.mark.parametrize("size", [0.0, 1.0])
def test_evaluating_breaks_cpih_one_adversary_above_the_bound(size: float) -> None:
    # control: with F = 2 of N = 6 in the plane (the sharp bound is 1) the attacker finds a
    # value that drags an agent out in round 1, where hull_escape and collude find none
    s = load_scenario(SWEEPS / "evaluating.toml",
                      [("rounds", 1), ("adversary.count", 2), ("imprecision.size", size),
                       ("adversary.params.budget", 32)])
    r = simulate(s)
    assert not r.resilience.all_sharp
    assert not r.safety.held and r.safety.first_violation_round == 1


def test_evaluating_values_are_reproducible_across_runs() -> None:
    spec = {"rounds": 2, "agents": 6, "imprecision": {"size": 0.5},
            "adversary": {"count": 1, "strategy": "evaluating", "params": {"budget": 12}}}
    a, b = simulate(scenario_from_dict(spec)), simulate(scenario_from_dict(spec))
    np.testing.assert_array_equal(a.states, b.states)
    assert a.sent is not None and b.sent is not None
    np.testing.assert_array_equal(a.sent, b.sent)


def test_evaluating_rejects_bad_parameters() -> None:
    from cpih_net.errors import InvalidInputError

    for params in ({"budget": 0}, {"magnitudes": [1e3, float("inf")]}, {"random": -1}):
        with pytest.raises(InvalidInputError):
            make_strategy("evaluating", **params)


EVALUATED = [
    pytest.param(dim, kind, size, model, rule, id=f"{dim}d-{kind}-{size}-{model}-{rule}")
    for dim in (1, 2)
    for kind, size in (("box", 0.0), ("box", 1.0), ("ball", 1.0))
    for model in ("uniform", "worst_case")
    for rule in ("cpih", "cpih_self")
    if not (size == 0.0 and model == "worst_case")  # one model when exact
]


@pytest.mark.parametrize(("dim", "kind", "size", "model", "rule"), EVALUATED)
def test_cpih_withstands_the_evaluating_attacker(dim: int, kind: str, size: float, model: str,
                                                 rule: str) -> None:
    s = load_scenario(SWEEPS / "evaluating.toml", [
        ("rounds", 2), ("dim", dim), ("agents", 4 if dim == 1 else 5),
        ("imprecision.kind", kind), ("imprecision.size", size), ("imprecision.model", model),
        ("rule.name", rule), ("adversary.params.budget", 24), ("checks.safety_tol", 1e-9)])
    r = simulate(s)
    assert r.resilience.all_sharp
    assert r.safety.held, r.safety.max_violation


#: 3D CPIH with self-trust costs about a second per step: the slow runs keep it to the 2D ones
SLOW_EVALUATED = [(dim, rule) for dim in (1, 2, 3) for rule in ("cpih", "cpih_self")
                  if not (dim == 3 and rule == "cpih_self")]


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize(("dim", "rule"), SLOW_EVALUATED)
def test_cpih_withstands_the_evaluating_attacker_in_the_papers_setting(seed: int, dim: int,
                                                                      rule: str) -> None:
    s = load_scenario(SWEEPS / "evaluating.toml", [
        ("rounds", 5 if dim < 3 else 1), ("seed", seed), ("dim", dim), ("rule.name", rule),
        ("adversary.params.budget", 32), ("checks.safety_tol", 1e-9)])
    r = simulate(s)
    assert r.safety.held, r.safety.max_violation


# ---------------------------------------------------------------------------------------------
# the sweeps, through ``cpih sweep``


def run_sweep_cli(tmp_path: Path, scenario: str, grid: list[str], *more: str) -> list[dict[str, str]]:
    out = tmp_path / "sweep.csv"
    args = ["sweep", str(SWEEPS / scenario), "--out", str(out), "--jobs", "1", "--no-progress",
            "--set", "checks.safety_tol=1e-9", *more]
    for g in grid:
        args += ["--grid", g]
    code = main(args)
    rows = list(csv.DictReader(out.open()))
    rows[0]["_exit_code"] = str(code)
    return rows


def _point(r: dict[str, str]) -> dict[str, str]:
    return {k: r[k] for k in r if "." in k or k in ("seed", "max_violation", "error")}


def assert_no_violation(rows: list[dict[str, str]]) -> None:
    """No run violated safety (judged first, on the runs that completed), no run raised,
    the sweep exited 0."""
    assert rows
    done = [r for r in rows if r["verdict"] != "error"]
    assert all(r["within_sharp_bound"] == "True" for r in done)
    broken = [_point(r) for r in done if r["safety_held"] != "True"]
    assert not broken, f"{len(broken)} of {len(rows)} runs violated safety: {broken[:5]}"
    errors = [_point(r) for r in rows if r["verdict"] == "error"]
    assert not errors, f"{len(errors)} of {len(rows)} runs raised: {errors[:3]}"
    assert rows[0]["_exit_code"] == "0"


def test_far_outlier_sweep_has_no_cpih_violation(tmp_path: Path) -> None:
    rows = run_sweep_cli(tmp_path, "far-outliers.toml", [
        "adversary.params.magnitude=1e3,-1e9,1e100,-1e300", "dim=1,2",
        "imprecision.size=0,1", "imprecision.model=uniform,worst_case",
        "rule.name=cpih,cpih_self"], "--rounds", "2")
    assert len(rows) == 4 * 2 * 2 * 2 * 2
    assert_no_violation(rows)


def test_evaluating_sweep_has_no_cpih_violation(tmp_path: Path) -> None:
    rows = run_sweep_cli(tmp_path, "evaluating.toml", [
        "dim=1,2", "imprecision.size=0,1", "rule.name=cpih,cpih_self"],
        "--rounds", "1", "--set", "adversary.params.budget=16")
    assert len(rows) == 8
    assert_no_violation(rows)


@pytest.mark.slow
@pytest.mark.parametrize(("dims", "rules"), [("1,2", "cpih,cpih_self"), ("3", "cpih")])
def test_far_outlier_sweep_has_no_cpih_violation_full(tmp_path: Path, dims: str,
                                                      rules: str) -> None:
    rows = run_sweep_cli(tmp_path, "far-outliers.toml", [
        "adversary.params.magnitude=1e3,-1e9,1e10,1e100,-1e300", f"dim={dims}",
        "imprecision.kind=box,ball", "imprecision.size=0,1",
        "imprecision.model=uniform,worst_case", f"rule.name={rules}",
        "rule.safe_point=chebyshev,nearest"], "--rounds", "2", "--seeds", "0:2")
    assert_no_violation(rows)


@pytest.mark.slow
@pytest.mark.parametrize(("dims", "rules"), [("1,2", "cpih,cpih_self"), ("3", "cpih")])
def test_evaluating_sweep_has_no_cpih_violation_full(tmp_path: Path, dims: str,
                                                     rules: str) -> None:
    rows = run_sweep_cli(tmp_path, "evaluating.toml", [
        f"dim={dims}", "imprecision.kind=box,ball", "imprecision.size=0,1",
        "imprecision.model=uniform,worst_case", f"rule.name={rules}"],
        "--rounds", "1", "--seeds", "0:2", "--set", "adversary.params.budget=24")
    assert_no_violation(rows)


def _batch_equals_each_step_alone(rule: str, states: np.ndarray, observed: np.ndarray,
                                  cands: np.ndarray, plans: np.ndarray, size: float,
                                  kind: str) -> np.ndarray:
    """The attackers' batched scoring of ``plans`` (Byzantine rows 5 and 6 of receiver 0), each
    row checked bit for bit against the receiver's own ``agent_step`` on those values."""
    from cpih_net.sim.adversaries import _next_states
    from cpih_net.sim.step import agent_step

    sizes = np.full(7, size)
    the_rule = make_rule(rule, f=1) if rule == "cpih_memory" else make_rule(rule)
    with np.errstate(over="ignore", invalid="ignore"):
        batch = _next_states(the_rule, states[0], observed, 0, [5, 6], cands, plans,
                             sizes=sizes, kind=kind, alpha=0.5, per_distance=0.0)
        for p, plan in enumerate(plans):
            values = observed.copy()
            values[[5, 6]] = cands[plan]
            one = agent_step(the_rule, states[0], values, 0, sizes=sizes, kind=kind,
                             alpha=0.5).state
            assert batch[p].tobytes() == one.tobytes(), p
    return batch


@pytest.mark.parametrize(("rule", "dim", "kind", "size", "moved"), [
    ("cpih", 2, "box", 0.05, False),        # the among-boxes fast route, batched
    ("cpih_self", 2, "box", 0.0, True),     # the general route
    ("cpih_memory", 2, "box", 0.4, False),  # a rule with memory (none yet): its own batch
    ("cpih", 3, "ball", 0.3, True),
    ("mean", 1, "box", 0.2, True),
])
def test_the_attackers_batched_evaluation_is_the_receivers_own_step(
        rule: str, dim: int, kind: str, size: float, moved: bool) -> None:
    # the omniscient and evaluating attackers score every plan with one batch of the
    # receiver's step; each row must be exactly the receiver's agent_step on those values,
    # the hostile candidates (far, tied, one ulp off) included

    rng = np.random.default_rng(dim * 10 + len(rule))
    states = rng.uniform(0, 10, (7, dim))
    states[0] = states[1:5].mean(axis=0)  # a receiver inside: plain CPIH's region not empty
    observed = states + rng.uniform(-size, size, states.shape)
    observed[0] = states[0]
    ctx = _ctx(0, 5, observed, states)
    cands = Evaluating().candidates(ctx, observed, np.random.default_rng(1))[:40]
    plans = np.column_stack([np.arange(40), rng.integers(0, 40, 40)])
    batch = _batch_equals_each_step_alone(rule, states, observed, cands, plans, size, kind)
    # where the hostile values move the receiver's step, the plans really differ (in the
    # other cases the certified point does not depend on them here: CPIH's promise)
    assert (len({row.tobytes() for row in batch}) > 1) == moved


@pytest.mark.parametrize(("rule", "dim", "kind", "size"), [
    ("cpih", 2, "box", 0.05),     # the among-boxes fast route, batched
    ("cpih_self", 3, "box", 0.2),  # the general route
    ("cpih_memory", 3, "ball", 0.3),
])
def test_plans_that_send_the_same_bits_are_stepped_once(
        rule: str, dim: int, kind: str, size: float, monkeypatch: pytest.MonkeyPatch) -> None:
    # plans that put the same values in front of the receiver (a pool's exact copies, two
    # Byzantine rows swapping equal values) are stepped once; every row keeps the bits of the
    # receiver's own agent_step, signed zeros (other bits: other plans), ties and far values
    from cpih_net.sim import adversaries

    rng = np.random.default_rng(dim + len(rule))
    states = rng.uniform(0, 10, (7, dim))
    states[0] = states[1:5].mean(axis=0)
    observed = states + rng.uniform(-size, size, states.shape)
    observed[0] = states[0]
    zero = np.zeros(dim)
    cands = np.vstack([observed[1], observed[1], observed[2], zero, -zero,
                       np.full(dim, 1e300), np.full(dim, 1e300), states[3],
                       np.nextafter(observed[1], np.inf)])
    plans = np.array([[0, 2], [1, 2], [2, 0], [2, 1], [3, 3], [4, 4], [3, 4], [5, 6], [6, 5],
                      [7, 7], [8, 0], [0, 2]])
    batches: list[int] = []
    real = adversaries.agent_steps

    def counted(*args: object, **kwargs: object) -> object:
        batches.append(len(args[1]))  # type: ignore[arg-type]
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(adversaries, "agent_steps", counted)
    _batch_equals_each_step_alone(rule, states, observed, cands, plans, size, kind)
    # 12 plans, 8 distinct: [0, 2] = [1, 2] = the last, [2, 0] = [2, 1], [5, 6] = [6, 5]
    assert batches == [8]
