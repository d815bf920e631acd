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
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cpih_net.sim.executor import Executor, LocalExecutor, RunFailure
from cpih_net.sim.faults import DEFAULT_RANDOM_KINDS, FaultSchedule, RandomFaults
from cpih_net.sim.scenario import Scenario, scenario_from_dict, scenario_to_dict

__all__ = [
    "CPIH_RULES",
    "CampaignReport",
    "RunOutcome",
    "draw_scenario",
    "minimise",
    "run_campaign",
    "run_in_process",
    "to_toml",
]

CPIH_RULES = ("cpih", "cpih_self")
RULE_CHOICES = ("cpih", "cpih", "cpih_self", "vaidya_garg", "wmsr", "centerpoint", "mean")
STRATEGIES = ("static", "drift", "hull_escape", "equivocate", "collude", "mimic", "random")
#: fault kinds of the distributed sample (all of them can be applied to real processes)
DISTRIBUTED_KINDS = ("crash", "pause", "slow", "drop", "delay", "duplicate", "reorder",
                     "corrupt", "partition", "router_restart", "orchestrator_crash")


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
            "reproducers": list(self.reproducers),
            "outcomes": [{"index": o.index, "transport": o.transport, "rule": o.rule,
                          "within_bound": o.within_bound, "safe": o.safe,
                          "verdict": o.verdict, "faults": list(o.faults),
                          "max_violation": o.max_violation, "detail": o.detail,
                          "failed": o.failed}
                         for o in self.outcomes],
        }


# --------------------------------------------------------------------------- drawing


def _rng(seed: int, index: int, stream: int) -> np.random.Generator:
    seq = np.random.SeedSequence(seed, spawn_key=(stream, index))
    return np.random.Generator(np.random.PCG64(seq))


def draw_scenario(seed: int, index: int, *, distributed: bool = False,
                  strategies: Sequence[str] = STRATEGIES) -> Scenario:
    """The ``index``-th scenario of the campaign with ``seed`` (deterministic).

    Parameters
    ----------
    seed, index : int
    distributed : bool
        Draw a small scenario for a run over Zenoh (4-6 agents, 5-8 rounds, every fault kind
        including process, router and orchestrator faults).
    strategies : sequence of str
        The Byzantine strategies to draw from (built-in names or dotted paths of plug-ins).
    """
    rng = _rng(seed, index, 1 if distributed else 0)
    dim = int(rng.choice([1, 2, 2]))  # 3-D CPIH with ball regions is too slow (see report)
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
    kinds = DISTRIBUTED_KINDS if distributed else (*DEFAULT_RANDOM_KINDS, "router_restart")
    data: dict[str, Any] = {
        "name": f"campaign-{seed}-{'z' if distributed else 'p'}{index}",
        "seed": int(rng.integers(0, 2**31 - 1)),
        "rounds": int(rng.integers(5, 9)) if distributed else int(rng.integers(8, 25)),
        "agents": agents, "dim": dim,
        "initial": {"distribution": str(rng.choice(["uniform", "gaussian"]))},
        "network": network,
        "imprecision": {"kind": str(rng.choice(["box", "ball"])),
                        "size": float(rng.choice([0.0, rng.uniform(0.05, 0.6)])),
                        "model": str(rng.choice(["uniform", "worst_case"]))},
        "rule": {"name": rule, "alpha": float(rng.choice([0.5, 1.0, rng.uniform(0.1, 1.0)]))},
        "adversary": {"count": count, "strategy": str(rng.choice(list(strategies)))},
        "inject": {"random": {
            "count": int(rng.integers(1, 4)) if distributed else int(rng.integers(0, 5)),
            "kinds": list(kinds), "max_span": int(rng.integers(1, 6)),
            "max_targets": int(rng.integers(1, 3)), "p": float(rng.uniform(0.1, 0.9))}},
        "output": {"plots": False},
    }
    return scenario_from_dict(data)


def _fault_kinds(scenario: Scenario) -> tuple[str, ...]:
    from cpih_net.sim.faults import resolve_schedule

    specs = resolve_schedule(scenario.inject, seed=scenario.seed, agents=scenario.agents,
                             rounds=scenario.rounds)
    return tuple(s.kind for s in specs)


# --------------------------------------------------------------------------- running


def run_in_process(index: int, scenario_dict: dict[str, Any]) -> RunOutcome:
    """Simulate one campaign scenario with its faults (a worker-process entry point)."""
    from cpih_net.errors import CpihError
    from cpih_net.sim.adversaries import describe_exception
    from cpih_net.sim.faultsim import simulate_faulty

    scenario = scenario_from_dict(scenario_dict)
    try:
        run = simulate_faulty(scenario)
    except Exception as exc:  # a crash of the simulator is a finding, not a campaign abort
        what = str(exc) if isinstance(exc, CpihError) else \
            f"simulator error: {describe_exception(exc)}"
        return RunOutcome(index, "in-process", scenario.rule.name, False, None, "unknown",
                          _fault_kinds(scenario), 0.0, scenario_dict, " ".join(what.split()),
                          failed=True)
    res = run.result
    return RunOutcome(index, "in-process", scenario.rule.name, res.resilience.all_sharp,
                      res.safety.held, res.verdict, tuple(s.kind for s in run.faults),
                      float(res.safety.max_violation), scenario_dict)


def run_distributed(index: int, scenario: Scenario, workdir: Path,
                    round_timeout: float = 2.0) -> RunOutcome:
    """Run one scenario over Zenoh with ``cpih run`` (real processes) and read its verdict."""
    path = workdir / f"z{index}.toml"
    path.write_text(to_toml(scenario_to_dict(scenario)), encoding="utf-8")
    out = workdir / f"z{index}"
    done = subprocess.run(
        [sys.executable, "-m", "cpih_net.cli", "run", str(path), "--out", str(out), "--quiet",
         "--round-timeout", str(round_timeout), "--join-timeout", "60", "--report"],
        capture_output=True, text=True, check=False, timeout=900)
    kinds = _fault_kinds(scenario)
    try:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return RunOutcome(index, "zenoh", scenario.rule.name, False, None, "unknown", kinds,
                          0.0, scenario_to_dict(scenario),
                          f"no summary (exit {done.returncode}): {done.stderr[-300:]}")
    failures = summary["runtime"].get("plugin_failures") or []
    judged = not failures and (summary["verdict"] != "unknown"
                               or not summary["runtime"]["lost_reports"])
    safe = bool(summary["safety"]["held"]) if judged else None
    detail = f"exit {done.returncode}, lost {len(summary['runtime']['lost_reports'])}"
    if failures:
        detail += "; " + "; ".join(str(f.get("message", f)) for f in failures)
    return RunOutcome(index, "zenoh", scenario.rule.name,
                      bool(summary.get("resilience", {}).get("all_meet_sharp_bound")),
                      safe, str(summary["verdict"]), kinds,
                      float(summary["safety"]["max_violation"]), scenario_to_dict(scenario),
                      detail, failed=bool(failures))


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
    rule = scenario_dict.get("rule", {}).get("name", "unknown")
    return RunOutcome(index, "in-process", str(rule), False, None, "unknown", (), 0.0,
                      scenario_dict, f"simulator error: {error}")


def run_campaign(runs: int, seed: int, *, distributed: int = 0, jobs: int | None = None,
                 out: Path | None = None, progress: bool = True,
                 round_timeout: float = 2.0, strategies: Sequence[str] = STRATEGIES,
                 executor: Executor | None = None) -> CampaignReport:
    """Run ``runs`` in-process scenarios and ``distributed`` over Zenoh; see the module notes.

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
    """
    from tqdm import tqdm

    started = time.monotonic()
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="cpih-campaign-"))
    out.mkdir(parents=True, exist_ok=True)
    scenarios = [scenario_to_dict(draw_scenario(seed, i, strategies=strategies))
                 for i in range(runs)]
    outcomes: list[RunOutcome] = []
    bar = tqdm(total=runs + distributed, disable=not progress, unit="run", desc="campaign")
    if runs:
        items = list(enumerate(scenarios))
        if executor is None:
            with LocalExecutor(jobs) as local:
                results = local.map(_run_item, items, on_result=bar.update)
        else:
            results = executor.map(_run_item, items, on_result=bar.update)
        outcomes.extend(_failed_run(i, d, r.error) if isinstance(r, RunFailure) else r
                        for (i, d), r in zip(items, results, strict=True))
    zdir = out / "distributed"
    if distributed:
        zdir.mkdir(exist_ok=True)
    for k in range(distributed):
        outcomes.append(run_distributed(
            runs + k, draw_scenario(seed, k, distributed=True, strategies=strategies), zdir,
            round_timeout))
        bar.update(1)
    bar.close()
    outcomes.sort(key=lambda o: o.index)
    reproducers = []
    for o in outcomes:
        if o.cpih_violation:
            small = minimise(scenario_from_dict(o.scenario), _fails) \
                if o.transport == "in-process" else scenario_from_dict(o.scenario)
            path = out / f"repro-{o.index}.toml"
            path.write_text(f"# CPIH left the hull within the resilience bound (campaign "
                            f"seed {seed}, run {o.index}); rerun: cpih simulate {path.name}\n"
                            + to_toml(scenario_to_dict(small)), encoding="utf-8")
            reproducers.append(str(path))
    report = CampaignReport(seed, tuple(outcomes), tuple(reproducers),
                            time.monotonic() - started)
    (out / "campaign.json").write_text(json.dumps(report.as_dict(), indent=2) + "\n",
                                       encoding="utf-8")
    return report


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


def outcomes_by_rule(outcomes: Sequence[RunOutcome]) -> dict[str, dict[str, int]]:
    """The per-rule table of :class:`CampaignReport` for any list of outcomes."""
    return CampaignReport(0, tuple(outcomes)).per_rule()
