"""Randomised fault-injection campaigns: many scenarios, faults, a checker, a verdict table.

Every run of a campaign is a scenario drawn from ``SeedSequence(seed).spawn(runs)`` (one child
per run: sizes, dimension, topology, imprecision, update rule, Byzantine count and strategy,
and a random ``[inject]`` fault schedule). Most runs are simulated in-process
(:func:`cpih_net.sim.faultsim.simulate_faulty`) on every core or on a Dask cluster
(:mod:`cpih_net.sim.executor`: the same outcomes either way); a sample runs over Zenoh with
real processes (``cpih run``, process, router and orchestrator faults included).

The checker is the simulator's: safety (every normal state inside the hull of the normal
initial states) and agreement. A run is *within the bound* when every normal agent meets the
sharp resilience bound. CPIH (``cpih``, ``cpih_self``) must keep safety in every run within
the bound, whatever the faults: a violation is a bug, and the campaign writes a minimal
scenario reproducing it (shrunk by dropping faults and rounds while it still fails).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cpih_net.geometry.shapes import SHAPES
from cpih_net.sim.adversaries import STRATEGIES as STRATEGY_REGISTRY
from cpih_net.sim.executor import Executor, LocalExecutor, RunDeadline, RunFailure
from cpih_net.sim.faults import FAULT_KINDS, FAULTS, FaultSchedule, RandomFaults
from cpih_net.sim.rules import RULES, CpihRule
from cpih_net.sim.rules_memory import MemoryRule
from cpih_net.sim.scenario import (
    Scenario,
    scenario_from_dict,
    scenario_to_dict,
)

__all__ = [
    "CPIH_RULES",
    "EVALUATING_STRATEGIES",
    "CampaignReport",
    "RunOutcome",
    "draw_scenario",
    "expected_cost",
    "minimise",
    "outcome_record",
    "read_results",
    "run_campaign",
    "run_in_process",
    "to_toml",
    "write_reproducer",
]

#: the rules of the registry that promise CPIH's safety (what the campaign hunts violations
#: of): CPIH, and the memory rule of issue 14 (docs/agreement.md), judged like CPIH
CPIH_RULES = tuple(name for name, entry in RULES.items()
                   if issubclass(entry.cls, CpihRule)
                   or (issubclass(entry.cls, MemoryRule) and entry.preset.get("memory", True)))
#: every rule of the registry, CPIH drawn twice as often (it is what the campaign hunts in)
RULE_CHOICES = (*CPIH_RULES, *RULES)
#: every strategy of the registry, ``omniscient`` (evaluates the receiver's rule) included, and
#: ``static_far``: a static outlier at a magnitude drawn up to 1e300
STRATEGIES = (*STRATEGY_REGISTRY, "static_far")
#: the dimensions drawn
DIMENSIONS = (1, 2, 3)
#: fault kinds of the in-process runs: every declared kind (the infrastructure ones leave the
#: simulated run unchanged, which is checked too)
IN_PROCESS_KINDS = FAULT_KINDS
#: fault kinds of the distributed sample: all that real processes can be given without network
#: namespaces (the kernel-made link kinds and netem need `--netns`)
DISTRIBUTED_KINDS = tuple(kind for kind, cls in FAULTS.items()
                          if cls.scope != "os_link" and cls.simulated)


@dataclass(frozen=True)
class RunOutcome:
    """The verdict of one campaign run.

    Attributes
    ----------
    index : int
    transport : {"in-process", "zenoh"}
    rule : str
    within_bound : bool
        Every normal agent meets the sharp resilience bound.
    safe : bool or None
        Safety held (``None``: the run could not be judged).
    verdict : str
    faults : tuple of str
        The kinds of fault injected.
    max_violation : float
    scenario : dict
        The scenario, to rerun it.
    detail : str
    failed : bool
        The run could not be judged because something failed: the simulator raised, or a
        strategy plug-in did (``detail`` says what).
    dim : int
    imprecision : str
        A shape of :data:`cpih_net.geometry.shapes.SHAPES` (``box`` or ``ball``).
    strategy : str
        The Byzantine strategy (``static_far`` for a static outlier at a drawn far-out point).
    lost_reports : int
        Reports the orchestrator of a run over Zenoh never received (should be 0).
    deadline : float
        The budget of CPU seconds (``--run-deadline``) the run used up without ending: it was
        stopped and is not judged (``failed``, reason ``deadline``), and a replay with a bigger
        budget can judge it; 0 for every run that ended.
    """

    index: int
    transport: str
    rule: str
    within_bound: bool
    safe: bool | None
    verdict: str
    faults: tuple[str, ...]
    max_violation: float
    scenario: dict[str, Any]
    detail: str = ""
    failed: bool = False
    dim: int = 0
    imprecision: str = ""
    strategy: str = ""
    lost_reports: int = 0
    deadline: float = 0.0

    @property
    def cpih_violation(self) -> bool:
        """A CPIH run within the bound that left the hull: what the campaign hunts for."""
        return self.rule in CPIH_RULES and self.within_bound and self.safe is False


@dataclass(frozen=True)
class CampaignReport:
    """All runs of a campaign and the per-rule table.

    Attributes
    ----------
    seed : int
    outcomes : tuple of RunOutcome
    reproducers : tuple of str
        Paths of the minimal scenarios written for CPIH violations.
    seconds : float
    """

    seed: int
    outcomes: tuple[RunOutcome, ...]
    reproducers: tuple[str, ...] = ()
    seconds: float = 0.0
    table: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def cpih_violations(self) -> tuple[RunOutcome, ...]:
        """CPIH runs within the bound that violated safety."""
        return tuple(o for o in self.outcomes if o.cpih_violation)

    @property
    def failures(self) -> tuple[RunOutcome, ...]:
        """Runs that could not be judged because something failed (see
        :attr:`RunOutcome.failed`)."""
        return tuple(o for o in self.outcomes if o.failed)

    @property
    def deadline_runs(self) -> tuple[RunOutcome, ...]:
        """Runs stopped at their deadline (see :attr:`RunOutcome.deadline`), among the
        :attr:`failures`."""
        return tuple(o for o in self.outcomes if o.deadline)

    def per_rule(self) -> dict[str, dict[str, int]]:
        """``rule -> {runs, safe, unsafe, unknown, within_bound, safe_within_bound}``."""
        table: dict[str, dict[str, int]] = {}
        for o in self.outcomes:
            row = table.setdefault(o.rule, {"runs": 0, "safe": 0, "unsafe": 0, "unknown": 0,
                                            "within_bound": 0, "safe_within_bound": 0})
            row["runs"] += 1
            row["safe" if o.safe else "unknown" if o.safe is None else "unsafe"] += 1
            if o.within_bound:
                row["within_bound"] += 1
                row["safe_within_bound"] += int(bool(o.safe))
        return dict(sorted(table.items()))

    def as_dict(self) -> dict[str, Any]:
        """``campaign.json``."""
        kinds: dict[str, int] = {}
        for o in self.outcomes:
            for k in o.faults:
                kinds[k] = kinds.get(k, 0) + 1
        return {
            "format": "cpih-net/campaign/1", "seed": self.seed, "runs": len(self.outcomes),
            "in_process": sum(o.transport == "in-process" for o in self.outcomes),
            "distributed": sum(o.transport == "zenoh" for o in self.outcomes),
            "seconds": round(self.seconds, 3), "per_rule": self.per_rule(),
            "faults_by_kind": dict(sorted(kinds.items())),
            "cpih_violations_within_bound": len(self.cpih_violations),
            "failed_runs": len(self.failures),
            "deadline_runs": len(self.deadline_runs),
            "reproducers": list(self.reproducers),
            "per_dimension": _count(self.outcomes, lambda o: [str(o.dim)]),
            "per_imprecision": _count(self.outcomes, lambda o: [o.imprecision]),
            "per_strategy": _count(self.outcomes, lambda o: [o.strategy]),
            "per_fault_kind": _count(self.outcomes, lambda o: sorted(set(o.faults))),
            "outcomes": [outcome_record(o) for o in self.outcomes],
        }


def outcome_record(o: RunOutcome) -> dict[str, Any]:
    """One outcome as JSON (a line of ``results.jsonl``, an entry of ``campaign.json``); a run
    stopped at its deadline also has ``reason`` (``"deadline"``) and ``deadline`` (its budget,
    CPU seconds), the others exactly the keys they had before deadlines existed."""
    rec = {"index": o.index, "transport": o.transport, "rule": o.rule,
           "within_bound": o.within_bound, "safe": o.safe, "verdict": o.verdict,
           "faults": list(o.faults), "max_violation": _finite(o.max_violation),
           "detail": o.detail, "failed": o.failed, "dim": o.dim,
           "imprecision": o.imprecision, "strategy": o.strategy,
           "lost_reports": o.lost_reports}
    if o.deadline:
        rec.update({"reason": "deadline", "deadline": o.deadline})
    return rec


def _finite(value: float) -> float | str:
    """JSON has no infinity: a state that overflowed is written as the string ``"inf"``."""
    return value if math.isfinite(value) else str(value)


def _count(outcomes: Iterable[RunOutcome], keys: Callable[[RunOutcome], list[str]]
           ) -> dict[str, dict[str, int]]:
    """``key -> {runs, safe, cpih_within_bound, cpih_safe_within_bound, cpih_violations}``."""
    table: dict[str, dict[str, int]] = {}
    for o in outcomes:
        for key in keys(o):
            row = table.setdefault(key, {"runs": 0, "safe": 0, "cpih_within_bound": 0,
                                         "cpih_safe_within_bound": 0, "cpih_violations": 0})
            row["runs"] += 1
            row["safe"] += int(bool(o.safe))
            if o.rule in CPIH_RULES and o.within_bound:
                row["cpih_within_bound"] += 1
                row["cpih_safe_within_bound"] += int(bool(o.safe))
            row["cpih_violations"] += int(o.cpih_violation)
    return dict(sorted(table.items()))


# --------------------------------------------------------------------------- drawing


def _rng(seed: int, index: int, stream: int) -> np.random.Generator:
    seq = np.random.SeedSequence(seed, spawn_key=(stream, index))
    return np.random.Generator(np.random.PCG64(seq))


def _os_faults(seed: int, index: int, agents: int, rounds: int) -> list[dict[str, Any]]:
    """Link faults made by the kernel for a ``--netns`` run, each healed before the end: one
    agent isolated, sometimes a group of two cut off, a one-way cut, a router restart."""
    rng = _rng(seed, index, 2)  # its own stream: the rest of the scenario is unchanged

    def span() -> tuple[int, int]:
        start = int(rng.integers(2, max(3, rounds - 1)))
        return start, min(start + int(rng.integers(1, 3)), rounds)

    faults: list[dict[str, Any]] = []
    start, stop = span()
    faults.append({"kind": "link_down", "targets": [int(rng.integers(agents))],
                   "start": start, "stop": stop})
    if rng.random() < 0.5:
        start, stop = span()
        group = sorted(int(a) for a in rng.choice(agents, size=2, replace=False))
        faults.append({"kind": "link_down", "targets": group, "start": start, "stop": stop})
    if rng.random() < 0.6:
        start, stop = span()
        faults.append({"kind": "link_oneway", "targets": [int(rng.integers(agents))],
                       "start": start, "stop": stop})
    if rng.random() < 0.3:
        faults.append({"kind": "router_restart", "start": int(rng.integers(2, rounds + 1)),
                       "down_ms": float(rng.uniform(100, 600))})
    return faults


def draw_scenario(seed: int, index: int, *, distributed: bool = False,
                  strategies: Sequence[str] = STRATEGIES, os_faults: bool = False,
                  dimensions: Sequence[int] = DIMENSIONS) -> Scenario:
    """The ``index``-th scenario of the campaign with ``seed`` (deterministic).

    Parameters
    ----------
    seed, index : int
    distributed : bool
        Draw a small scenario for a run over Zenoh (4-6 agents, 5-8 rounds, every fault kind
        including process, router and orchestrator faults).
    strategies : sequence of str
        The Byzantine strategies to draw from (built-in names or dotted paths of plug-ins).
    dimensions : sequence of int
        The dimensions to draw from (default 1, 2 and 3).
    os_faults : bool
        Add link faults made by the kernel (``link_down``, ``link_oneway``, a router restart;
        for ``cpih run --netns``), drawn from a stream of their own.
    """
    rng = _rng(seed, index, 1 if distributed else 0)
    dim = int(rng.choice(list(dimensions)))
    agents = int(rng.integers(4, 7)) if distributed else int(rng.integers(4, 11))
    rule = str(rng.choice(RULE_CHOICES))
    topology = "complete" if distributed or rng.random() < 0.6 else str(
        rng.choice(["ring", "knn", "erdos_renyi"]))
    network: dict[str, Any] = {"topology": topology}
    if topology == "ring":
        network["k"] = int(rng.integers(2, max(3, agents - 1)))
    elif topology == "knn":
        network["k"] = int(rng.integers(max(2, agents // 2), agents))
    elif topology == "erdos_renyi":
        network["p"] = float(rng.uniform(0.5, 1.0))
    sharp = math.ceil(agents / (dim + 1)) - 1  # the complete graph's bound
    over = rng.random() < 0.2
    count = int(min(agents - 2, sharp + 1 if over else rng.integers(0, max(sharp, 0) + 1)))
    count = max(count, 0)
    kinds = DISTRIBUTED_KINDS if distributed else IN_PROCESS_KINDS
    strategy = str(rng.choice(list(strategies)))
    adversary: dict[str, Any] = {"count": count, "strategy": strategy}
    if strategy == "static_far":  # a far-out value, each coordinate up to 1e300 in magnitude
        exponents = rng.uniform(0.0, 300.0, size=dim)
        signs = rng.choice([-1.0, 1.0], size=dim)
        adversary = {"count": count, "strategy": "static",
                     "params": {"point": [float(v) for v in signs * 10.0 ** exponents]}}
    data: dict[str, Any] = {
        "name": f"campaign-{seed}-{'z' if distributed else 'p'}{index}",
        "seed": int(rng.integers(0, 2**31 - 1)),
        "rounds": int(rng.integers(5, 9)) if distributed else int(rng.integers(8, 25)),
        "agents": agents, "dim": dim,
        "initial": {"distribution": str(rng.choice(["uniform", "gaussian"]))},
        "network": network,
        "imprecision": {"kind": str(rng.choice(list(SHAPES))),
                        "size": float(rng.choice([0.0, rng.uniform(0.05, 0.6)])),
                        "model": str(rng.choice(["uniform", "worst_case"]))},
        "rule": {"name": rule, "alpha": float(rng.choice([0.5, 1.0, rng.uniform(0.1, 1.0)]))},
        "adversary": adversary,
        "inject": {"random": {
            "count": int(rng.integers(1, 4)) if distributed else int(rng.integers(0, 5)),
            "kinds": list(kinds), "max_span": int(rng.integers(1, 6)),
            "max_targets": int(rng.integers(1, 3)), "p": float(rng.uniform(0.1, 0.9))}},
        "output": {"plots": False},
    }
    if os_faults:
        data["inject"]["faults"] = _os_faults(seed, index, agents, data["rounds"])
    # drawn last, so that every earlier draw of a seed is what it was before the model existed:
    # a third of the runs have imprecision growing with distance (docs/imprecision.md)
    # (the memory rules too: their witnesses are the distance model's regions, docs/agreement.md)
    if rng.random() < 1 / 3:
        data["imprecision"]["per_distance"] = float(rng.choice([0.05, 0.1, 0.3,
                                                                rng.uniform(0.0, 0.9)]))
    return scenario_from_dict(data)


def _fault_kinds(scenario: Scenario) -> tuple[str, ...]:
    from cpih_net.sim.faults import resolve_schedule

    specs = resolve_schedule(scenario.inject, seed=scenario.seed, agents=scenario.agents,
                             rounds=scenario.rounds)
    return tuple(s.kind for s in specs)


# --------------------------------------------------------------------------- running


def _labels(scenario: Scenario) -> dict[str, Any]:
    """The dimensions a campaign's tables count runs by."""
    adv = scenario.adversary
    strategy = "static_far" if adv.strategy == "static" and "point" in adv.params \
        else adv.strategy
    imp = scenario.imprecision
    return {"dim": scenario.dim,
            "imprecision": f"{imp.kind}+distance" if imp.per_distance else imp.kind,
            "strategy": strategy if adv.count else "none"}


def run_in_process(index: int, scenario_dict: dict[str, Any]) -> RunOutcome:
    """Simulate one campaign scenario with its faults (a worker-process entry point)."""
    from cpih_net.errors import CpihError
    from cpih_net.sim.adversaries import describe_exception
    from cpih_net.sim.faultsim import simulate_faulty

    scenario = scenario_from_dict(scenario_dict)
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # far-out values overflow norms
            run = simulate_faulty(scenario)
    except Exception as exc:  # a crash of the simulator is a finding, not a campaign abort
        what = str(exc) if isinstance(exc, CpihError) else \
            f"simulator error: {describe_exception(exc)}"
        return RunOutcome(index, "in-process", scenario.rule.name, False, None, "unknown",
                          _fault_kinds(scenario), 0.0, scenario_dict, " ".join(what.split()),
                          failed=True, **_labels(scenario))
    res = run.result
    return RunOutcome(index, "in-process", scenario.rule.name, res.resilience.all_sharp,
                      res.safety.held, res.verdict, tuple(s.kind for s in run.faults),
                      float(res.safety.max_violation), scenario_dict, **_labels(scenario))


def run_distributed(index: int, scenario: Scenario, workdir: Path,
                    round_timeout: float = 2.0, netns: bool = False) -> RunOutcome:
    """Run one scenario over Zenoh with ``cpih run`` (real processes) and read its verdict
    (``netns``: with ``--netns``, the link faults made by the kernel)."""
    path = workdir / f"z{index}.toml"
    path.write_text(to_toml(scenario_to_dict(scenario)), encoding="utf-8")
    out = workdir / f"z{index}"
    done = subprocess.run(
        [sys.executable, "-m", "cpih_net.cli", "run", str(path), "--out", str(out), "--quiet",
         "--round-timeout", str(round_timeout), "--join-timeout", "60", "--report",
         *(["--netns"] if netns else [])],
        capture_output=True, text=True, check=False, timeout=900)
    kinds = _fault_kinds(scenario)
    try:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return RunOutcome(index, "zenoh", scenario.rule.name, False, None, "unknown", kinds,
                          0.0, scenario_to_dict(scenario),
                          f"no summary (exit {done.returncode}): {done.stderr[-300:]}",
                          failed=True, **_labels(scenario))
    failures = summary["runtime"].get("plugin_failures") or []
    judged = not failures and (summary["verdict"] != "unknown"
                               or not summary["runtime"]["lost_reports"])
    safe = bool(summary["safety"]["held"]) if judged else None
    lost = len(summary["runtime"]["lost_reports"])
    detail = f"exit {done.returncode}, lost {lost}"
    if failures:
        detail += "; " + "; ".join(str(f.get("message", f)) for f in failures)
    return RunOutcome(index, "zenoh", scenario.rule.name,
                      bool(summary.get("resilience", {}).get("all_meet_sharp_bound")),
                      safe, str(summary["verdict"]), kinds,
                      float(summary["safety"]["max_violation"]), scenario_to_dict(scenario),
                      detail, failed=bool(failures), lost_reports=lost, **_labels(scenario))


def minimise(scenario: Scenario, fails: Callable[[Scenario], bool]) -> Scenario:
    """Shrink a failing scenario: fewer rounds, explicit faults only, fewer faults.

    ``fails(s)`` must be true for ``scenario``; the result still fails.
    """
    from dataclasses import replace

    from cpih_net.sim.faults import resolve_schedule

    best = scenario
    explicit = replace(best, inject=FaultSchedule(
        faults=resolve_schedule(best.inject, seed=best.seed, agents=best.agents,
                                rounds=best.rounds), random=RandomFaults()))
    if fails(explicit):
        best = explicit
    changed = True
    while changed:
        changed = False
        for k in range(len(best.inject.faults)):
            faults = best.inject.faults[:k] + best.inject.faults[k + 1:]
            trial = replace(best, inject=FaultSchedule(faults=faults))
            if fails(trial):
                best, changed = trial, True
                break
    lo, hi = 1, best.rounds
    while lo < hi:  # the fewest rounds that still fail
        mid = (lo + hi) // 2
        if fails(replace(best, rounds=mid)):
            hi = mid
        else:
            lo = mid + 1
    return replace(best, rounds=hi)


def _fails(s: Scenario) -> bool:
    from cpih_net.sim.faultsim import simulate_faulty

    try:
        return not simulate_faulty(s).result.safety.held
    except Exception:
        return False


def _run_item(item: tuple[int, dict[str, Any]]) -> RunOutcome:
    """:func:`run_in_process` on one ``(index, scenario dict)`` item of an executor."""
    return run_in_process(*item)


def _failed_run(index: int, scenario_dict: dict[str, Any], error: str) -> RunOutcome:
    scenario = scenario_from_dict(scenario_dict)
    return RunOutcome(index, "in-process", scenario.rule.name, False, None, "unknown",
                      _fault_kinds(scenario), 0.0, scenario_dict,
                      f"simulator error: {error}", failed=True, **_labels(scenario))


def _deadline_run(index: int, scenario_dict: dict[str, Any], stopped: RunDeadline) -> RunOutcome:
    """A run stopped at its deadline: not judged (reason ``deadline``)."""
    scenario = scenario_from_dict(scenario_dict)
    return RunOutcome(index, "in-process", scenario.rule.name, False, None, "unknown",
                      _fault_kinds(scenario), 0.0, scenario_dict, stopped.error, failed=True,
                      deadline=float(stopped.seconds), **_labels(scenario))


def _judges_again(rec: Mapping[str, Any], budget: float | None) -> bool:
    """Whether ``--resume`` runs a recorded run again: only one stopped at its deadline, and only
    with a bigger budget (or none) than the one it used up; the same budget would stop it
    again."""
    stopped = float(rec.get("deadline", 0.0) or 0.0)
    return stopped > 0 and (budget is None or budget > stopped)


RESULTS_FORMAT = "cpih-net/campaign-results/1"


def _outcome_from_record(rec: Mapping[str, Any], scenario: Scenario) -> RunOutcome:
    mv = rec["max_violation"]
    return RunOutcome(int(rec["index"]), str(rec["transport"]), str(rec["rule"]),
                      bool(rec["within_bound"]), rec["safe"], str(rec["verdict"]),
                      tuple(rec["faults"]), float(mv), scenario_to_dict(scenario),
                      str(rec["detail"]), bool(rec["failed"]), int(rec["dim"]),
                      str(rec["imprecision"]), str(rec["strategy"]),
                      int(rec.get("lost_reports", 0)), float(rec.get("deadline", 0.0) or 0.0))


def read_results(path: Path, header: Mapping[str, Any]) -> dict[int, dict[str, Any]]:
    """The outcomes recorded in a campaign's ``results.jsonl``, by run index.

    A torn last line (the campaign was killed while writing it) is ignored: that run is redone.

    Raises
    ------
    InvalidInputError
        When the file belongs to another campaign (other seed or strategies) or is not a
        results file.
    """
    from cpih_net.errors import InvalidInputError

    done: dict[int, dict[str, Any]] = {}
    with path.open(encoding="utf-8") as fh:
        lines = fh.read().split("\n")
    try:
        first = json.loads(lines[0])
    except ValueError:
        raise InvalidInputError(f"{path}: not a campaign results file") from None
    keys = ("format", "seed", "strategies", "netns", "dimensions")
    defaults = {"netns": False, "dimensions": list(DIMENSIONS)}  # files of older campaigns
    mine = {k: first.get(k, defaults.get(k)) for k in keys}
    want = {k: header.get(k) for k in keys}
    if mine != want:
        raise InvalidInputError(f"{path}: results of another campaign ({mine}), cannot resume "
                                f"{want}")
    for line in lines[1:]:
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            done[int(rec["index"])] = rec
        except (ValueError, KeyError, TypeError):
            continue  # a torn line: the run is redone
    return done


#: The strategies that run the receiver's rule on every candidate plan (up to 96 per receiver
#: and round): they cost tens of plain runs' time, most in 3-D.
EVALUATING_STRATEGIES = frozenset({"evaluating", "omniscient"})


def expected_cost(scenario: Scenario) -> float:
    """A rough relative cost of one in-process run, to order a campaign's runs cheapest first.

    Agent-rounds, times a factor per dimension (the geometry of a step) and one for the
    strategies that evaluate the receiver's rule (measured on campaign seed 2026:
    docs/reliability.md, "Where a 10,000-run campaign's time goes"). Only the order of the runs
    depends on it, never what they find.

    Examples
    --------
    >>> a, b = draw_scenario(2026, 0), draw_scenario(2026, 1551)  # b: 3-D, evaluating
    >>> expected_cost(a) < expected_cost(b)
    True
    """
    evaluating = scenario.adversary.count > 0 and \
        scenario.adversary.strategy in EVALUATING_STRATEGIES
    per_dim = {1: 1.0, 2: 3.0}.get(scenario.dim, 10.0)
    return scenario.agents * scenario.rounds * per_dim * (50.0 if evaluating else 1.0)


def run_campaign(runs: int, seed: int, *, distributed: int = 0, jobs: int | None = None,
                 out: Path | None = None, progress: bool = True,
                 round_timeout: float = 2.0, strategies: Sequence[str] = STRATEGIES,
                 executor: Executor | None = None, resume: bool = False,
                 stop_after: float | None = None, netns: bool = False,
                 dimensions: Sequence[int] = DIMENSIONS,
                 run_deadline: float | None = None) -> CampaignReport:
    """Run ``runs`` in-process scenarios and ``distributed`` over Zenoh; see the module notes.

    Every outcome is appended to ``OUT/results.jsonl`` as it arrives (one line per run, keyed
    by its index), so an interrupted campaign loses nothing: ``resume=True`` skips the runs
    recorded there and gives the same verdicts as an uninterrupted campaign.

    Parameters
    ----------
    runs : int
        In-process runs.
    seed : int
        The campaign's seed: everything is drawn from it.
    distributed : int
        Runs over Zenoh (sequential: each already uses every core).
    jobs : int, optional
        Worker processes of the default local executor (default: every core).
    out : Path, optional
        Where to write ``campaign.json``, the distributed runs and the reproducers.
    progress : bool
        Show a tqdm progress bar.
    round_timeout : float
        Round deadline of the distributed runs.
    strategies : sequence of str
        The Byzantine strategies the scenarios draw from (default: the built-ins).
    executor : Executor, optional
        Where the in-process runs execute (a :class:`~cpih_net.sim.executor.DaskExecutor` for
        a cluster); default a local pool of ``jobs`` processes. The outcomes do not depend on
        it. The runs over Zenoh and the shrinking of reproducers always run on this machine.
    resume : bool
        Continue the campaign recorded in ``OUT/results.jsonl``. A run recorded as stopped at
        its deadline is run again only when the budget now is bigger (or none).
    stop_after : float, optional
        Start no new run after this many seconds; the report then covers the runs done
        (``complete`` is false in ``campaign.json``; ``resume=True`` finishes it later).
    dimensions : sequence of int
        The dimensions the scenarios draw from.
    netns : bool
        Run the distributed sample with ``cpih run --netns`` (root): the router and every
        agent in network namespaces, plus link faults made by the kernel in every run
        (``link_down``, ``link_oneway``; see :mod:`orchestrator.netns`).
    run_deadline : float, optional
        CPU seconds each in-process run of the default executor may use (``None``: no limit;
        a given ``executor`` has its own, :attr:`~cpih_net.sim.executor.Executor.deadline`). A
        run that uses them up is stopped, recorded as not judged (reason ``deadline``,
        :attr:`RunOutcome.deadline`), and the campaign goes on; every other run's outcome is
        the same with or without a deadline.
    """
    from tqdm import tqdm

    started = time.monotonic()
    budget = run_deadline if executor is None else executor.deadline
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="cpih-campaign-"))
    out.mkdir(parents=True, exist_ok=True)
    header = {"format": RESULTS_FORMAT, "seed": seed, "strategies": list(strategies),
              "netns": netns, "dimensions": list(dimensions)}
    results_path = out / "results.jsonl"
    done: dict[int, dict[str, Any]] = {}
    if resume and results_path.exists():
        done = {i: rec for i, rec in read_results(results_path, header).items()
                if not _judges_again(rec, budget)}
        with results_path.open("rb+") as fh:  # drop a torn last line before appending
            data = fh.read()
            if data and not data.endswith(b"\n"):
                fh.truncate(data.rfind(b"\n") + 1)
    else:
        results_path.write_text(json.dumps(header) + "\n", encoding="utf-8")
    sink = results_path.open("a", encoding="utf-8")

    def record(o: RunOutcome) -> None:
        sink.write(json.dumps(outcome_record(o)) + "\n")
        sink.flush()
        os.fsync(sink.fileno())

    def late() -> bool:
        return stop_after is not None and time.monotonic() - started > stop_after

    drawn = {i: draw_scenario(seed, i, strategies=strategies, dimensions=dimensions)
             for i in range(runs)}
    outcomes: dict[int, RunOutcome] = {
        i: _outcome_from_record(done[i], drawn[i]) for i in range(runs) if i in done}
    bar = tqdm(total=runs + distributed, initial=len(done), disable=not progress, unit="run",
               desc="campaign", smoothing=0.05)
    # cheapest first, so that an interrupted campaign has judged as many runs as it could;
    # the outcomes are keyed by index and do not depend on the order
    todo = [(i, scenario_to_dict(drawn[i]))
            for i in sorted((i for i in range(runs) if i not in done),
                            key=lambda i: (expected_cost(drawn[i]), i))]
    try:
        if todo and not late():  # (a tiny --stop-after with --resume: just the report)
            local = LocalExecutor(jobs, deadline=run_deadline) if executor is None else None
            pool = local if local is not None else executor
            assert pool is not None
            try:
                for k, r in pool.map_unordered(_run_item, todo):
                    i, d = todo[k]
                    o = _deadline_run(i, d, r) if isinstance(r, RunDeadline) else \
                        _failed_run(i, d, r.error) if isinstance(r, RunFailure) else r
                    if i not in outcomes:
                        outcomes[i] = o
                        record(o)
                        bar.update(1)
                    if late():
                        break
            finally:
                if local is not None:
                    local.close()
        zdir = out / "distributed"
        if distributed:
            zdir.mkdir(exist_ok=True)
        for k in range(distributed):
            index = runs + k
            scenario = draw_scenario(seed, k, distributed=True, strategies=strategies,
                                     os_faults=netns, dimensions=dimensions)
            if index in done:
                outcomes[index] = _outcome_from_record(done[index], scenario)
                continue
            if late():
                break
            outcomes[index] = o = run_distributed(index, scenario, zdir, round_timeout,
                                                  netns=netns)
            record(o)
            bar.update(1)
    finally:
        bar.close()
        sink.close()
    ordered = [outcomes[i] for i in sorted(outcomes)]
    reproducers = [write_reproducer(o, seed, out) for o in ordered
                   if o.cpih_violation or o.failed]
    report = CampaignReport(seed, tuple(ordered), tuple(reproducers),
                            time.monotonic() - started)
    doc = report.as_dict()
    doc["planned"] = {"in_process": runs, "distributed": distributed}
    doc["complete"] = len(ordered) == runs + distributed
    doc["resumed_runs"] = len(done)
    doc["netns"] = netns
    doc["dimensions"] = list(dimensions)
    doc["lost_reports"] = sum(o.lost_reports for o in ordered)
    doc["run_deadline"] = budget
    if netns or any(o.faults and "netem" in o.faults for o in ordered):
        from orchestrator.faults import netem_support

        doc["netem"] = netem_support().reason
    (out / "campaign.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return report


def write_reproducer(o: RunOutcome, seed: int, out: Path) -> str:
    """``OUT/repro-<run>.toml`` for a failed run: a CPIH violation (shrunk, in-process) or a
    run that could not be judged (as drawn); the first line says how to rerun it."""
    scenario = scenario_from_dict(o.scenario)
    if o.cpih_violation and o.transport == "in-process":
        scenario = minimise(scenario, _fails)
        what = "CPIH left the hull within the resilience bound"
    elif o.cpih_violation:
        what = "CPIH left the hull within the resilience bound (over Zenoh)"
    else:
        what = f"the run could not be judged: {o.detail[:200]}"
    path = out / f"repro-{o.index}.toml"
    command = "cpih run" if o.transport == "zenoh" else "cpih simulate"
    path.write_text(f"# {' '.join(what.split())} (campaign seed {seed}, run {o.index}); "
                    f"rerun: {command} {path.name}\n" + to_toml(scenario_to_dict(scenario)),
                    encoding="utf-8")
    return str(path)


# --------------------------------------------------------------------------- TOML out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(v)}"
                               for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def to_toml(data: Mapping[str, Any], prefix: str = "") -> str:
    """Plain nested dicts and lists (``scenario_to_dict``) as TOML that ``tomllib`` reads back.

    Examples
    --------
    >>> import tomllib
    >>> d = {"a": 1, "t": {"x": [1.5, 2.0]}, "inject": {"faults": [{"kind": "drop"}]}}
    >>> tomllib.loads(to_toml(d)) == d
    True
    """
    lines: list[str] = []
    tables: list[tuple[str, Mapping[str, Any]]] = []
    arrays: list[tuple[str, Iterable[Mapping[str, Any]]]] = []
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value and not (prefix.count(".") >= 2):
            tables.append((name, value))
        elif (isinstance(value, list | tuple) and value
              and all(isinstance(v, Mapping) for v in value)):
            arrays.append((name, value))
        else:
            lines.append(f"{json.dumps(str(key))} = {_toml_value(value)}")
    text = "\n".join(lines) + ("\n" if lines else "")
    for name, table in tables:
        body = to_toml(table, f"{name}.")
        text += f"\n[{name}]\n{body}"
    for name, items in arrays:
        for item in items:
            text += f"\n[[{name}]]\n" + "\n".join(
                f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in item.items()) + "\n"
    return text

