"""Run results: the result object, ``summary.json``, ``trajectories.csv`` and plots.

The distributed runtime writes the same files through these functions, so the two kinds of run
can be compared file by file.

``summary.json`` holds ``verdict`` (``"pass"``, ``"fail"`` or ``"unknown"``), ``rule``, ``seed``,
``rounds``, ``safety`` {``held``, ``max_violation``, ``first_violation_round``, ``tol``},
``agreement`` {``held``, ``initial_diameter``, ``final_diameter``, ``final_radius``,
``max_final_diameter``, ``diameter_history``}, ``empty_safe_region_rounds`` (rounds in which at
least one normal agent's safe region was empty), ``empty_safe_region_events`` (agent-rounds with
an empty safe region), ``resilience`` and the resolved ``scenario``.

``trajectories.csv`` has one row per agent per round (round 0 = the initial states) with the
columns ``round,agent,role,x0,...``; ``role`` is ``normal`` or ``byzantine`` and the coordinates
are the true states, written with 17 significant digits (exact round trip).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import InvalidInputError
from cpih_net.sim.checks import AgreementReport, SafetyReport, verdict
from cpih_net.sim.network import Network, ResilienceReport
from cpih_net.sim.scenario import Scenario, scenario_to_dict

__all__ = [
    "SUMMARY_FORMAT",
    "SimulationResult",
    "StepSnapshot",
    "read_trajectories",
    "summary_dict",
    "write_fault_events",
    "write_outputs",
    "write_plots",
    "write_summary",
    "write_trajectories",
]

FloatArray = NDArray[np.float64]

#: the value of ``summary.json``'s ``format`` field
SUMMARY_FORMAT = "cpih-net/summary/1"


@dataclass(frozen=True, eq=False)
class StepSnapshot:
    """What one normal agent received in one round (for the instance picture)."""

    round: int
    agent: int
    neighbours: tuple[int, ...]
    values: FloatArray
    sizes: FloatArray
    kind: str
    true_states: FloatArray


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Everything a run produced.

    Attributes
    ----------
    scenario : Scenario
        The resolved scenario (rerun it to reproduce the run exactly).
    states : ndarray, shape (rounds + 1, n, d)
        True states of every agent at every round, round 0 first.
    byzantine : tuple of int
    network : Network
    resilience : ResilienceReport
    safety : SafetyReport
    agreement : AgreementReport
    empty : ndarray of bool, shape (rounds, n)
        ``empty[r - 1, i]``: normal agent ``i``'s safe region was empty in round ``r``.
    elapsed : float
        Wall-clock seconds of the round loop.
    snapshot : StepSnapshot or None
        Round 1 as seen by the first normal agent.
    sent : ndarray or None, shape (rounds, n, d)
        ``sent[r - 1, j]``: the value Byzantine agent ``j`` sent the first normal agent in round
        ``r`` (NaN where ``j`` is normal or not its neighbour, the first normal agent was down,
        or the value was dropped as not finite); ``None`` without adversaries.
    faults : tuple of FaultSpec
        The resolved ``[inject]`` schedule (explicit and drawn faults); empty without faults.
    events : tuple of dict
        The fault history: one entry per fault per round it was active, with what it hit
        (written to ``fault-events.jsonl``; ``faults.jsonl`` is the journal of a ``cpih run``
        fault driver, another format).
    counts : dict of str to int
        Totals: messages hit per fault kind, agent-rounds down, starved agent-rounds, silent
        links, non-finite Byzantine values dropped (``messages_non_finite``).
    """

    scenario: Scenario
    states: FloatArray
    byzantine: tuple[int, ...]
    network: Network
    resilience: ResilienceReport
    safety: SafetyReport
    agreement: AgreementReport
    empty: NDArray[np.bool_]
    elapsed: float
    snapshot: StepSnapshot | None = None
    sent: FloatArray | None = None
    faults: tuple[Any, ...] = ()
    events: tuple[dict[str, Any], ...] = ()
    counts: Mapping[str, int] = field(default_factory=dict)

    @property
    def verdict(self) -> str:
        """``"pass"``, ``"fail"`` or ``"unknown"`` (see :func:`cpih_net.sim.checks.verdict`)."""
        return verdict(self.safety, self.agreement)

    @property
    def normal(self) -> tuple[int, ...]:
        """The normal agents' ids."""
        bad = set(self.byzantine)
        return tuple(i for i in range(self.states.shape[1]) if i not in bad)

    @property
    def final_states(self) -> FloatArray:
        """The normal agents' states after the last round."""
        return np.asarray(self.states[-1, list(self.normal)])

    @property
    def empty_safe_region_rounds(self) -> int:
        """Rounds in which at least one normal agent's safe region was empty."""
        return int(np.count_nonzero(self.empty.any(axis=1))) if self.empty.size else 0

    @property
    def empty_safe_region_events(self) -> int:
        """Agent-rounds with an empty safe region."""
        return int(np.count_nonzero(self.empty))

    def summary(self) -> dict[str, Any]:
        """The content of ``summary.json``."""
        return summary_dict(
            scenario=self.scenario,
            byzantine=self.byzantine,
            safety=self.safety,
            agreement=self.agreement,
            empty_rounds=self.empty_safe_region_rounds,
            empty_events=self.empty_safe_region_events,
            resilience=self.resilience,
            elapsed=self.elapsed,
        )

    def record(self) -> dict[str, Any]:
        """One flat row describing the run (the unit of a sweep's table)."""
        s = self.scenario
        return {
            "name": s.name,
            "rule": s.rule.name,
            "strategy": s.adversary.strategy,
            "adversaries": s.adversary.count,
            "seed": s.seed,
            "rounds": s.rounds,
            "agents": s.agents,
            "dim": s.dim,
            "topology": s.network.topology,
            "imprecision_kind": s.imprecision.kind,
            "imprecision_size": s.imprecision.size,
            "observation_model": s.imprecision.model,
            "alpha": s.rule.alpha,
            "verdict": self.verdict,
            "safety_held": self.safety.held,
            "max_violation": self.safety.max_violation,
            "first_violation_round": self.safety.first_violation_round,
            "initial_diameter": self.agreement.initial_diameter,
            "final_diameter": self.agreement.final_diameter,
            "final_radius": self.agreement.final_radius,
            **self._agreement_columns(),
            "empty_safe_region_rounds": self.empty_safe_region_rounds,
            "empty_safe_region_events": self.empty_safe_region_events,
            "within_sharp_bound": self.resilience.all_sharp,
            "within_paper_bound": self.resilience.all_paper,
            "elapsed": self.elapsed,
        }

    def _agreement_columns(self) -> dict[str, Any]:
        """The final diameter in units of the imprecision size, the first round within 1.1
        times it, and the largest diameter over the run's second half (how much it still
        fluctuates)."""
        history = np.asarray(self.agreement.diameter_history, dtype=np.float64)
        final = self.agreement.final_diameter
        size = self.scenario.imprecision.size
        within = np.flatnonzero(history <= 1.1 * final) if history.size else history
        late = history[history.size // 2:] if history.size else history
        return {
            "final_diameter_per_size": final / size if size > 0 else None,
            "rounds_to_within_1_1": int(within[0]) if within.size else None,
            "late_max_diameter": float(late.max()) if late.size else final,
        }

    def trajectory_records(self) -> list[dict[str, Any]]:
        """One dict per agent per round: ``round``, ``agent``, ``role``, ``x0``, ...."""
        bad = set(self.byzantine)
        rounds, n, d = self.states.shape
        return [
            {
                "round": r,
                "agent": i,
                "role": "byzantine" if i in bad else "normal",
                **{f"x{k}": float(self.states[r, i, k]) for k in range(d)},
            }
            for r in range(rounds)
            for i in range(n)
        ]


def summary_dict(
    *,
    scenario: Scenario,
    byzantine: Sequence[int],
    safety: SafetyReport,
    agreement: AgreementReport,
    empty_rounds: int,
    empty_events: int,
    resilience: ResilienceReport | None = None,
    elapsed: float | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble ``summary.json`` from its parts (the orchestrator calls this too)."""
    out: dict[str, Any] = {
        "format": SUMMARY_FORMAT,
        "verdict": verdict(safety, agreement),
        "rule": scenario.rule.name,
        "seed": scenario.seed,
        "rounds": scenario.rounds,
        "agents": scenario.agents,
        "dim": scenario.dim,
        "byzantine": list(byzantine),
        "safety": safety.as_dict(),
        "agreement": agreement.as_dict(),
        "empty_safe_region_rounds": int(empty_rounds),
        "empty_safe_region_events": int(empty_events),
    }
    if resilience is not None:
        out["resilience"] = resilience.as_dict()
    if elapsed is not None:
        out["elapsed_seconds"] = round(float(elapsed), 6)
    if extra:
        out.update(extra)
    out["scenario"] = scenario_to_dict(scenario)
    return out


def _json_safe(value: Any) -> Any:
    """``value`` with every non-finite float written as the string ``"inf"``, ``"-inf"`` or
    ``"nan"`` (JSON has none; a state an attacker pushed past 1e308 overflows to inf).

    Examples
    --------
    >>> _json_safe({"a": [1.0, float("inf")], "b": float("nan")})
    {'a': [1.0, 'inf'], 'b': 'nan'}
    """
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def write_summary(path: str | Path, summary: dict[str, Any] | SimulationResult) -> Path:
    """Write ``summary.json`` (from a result or an assembled dict); returns the path.

    Non-finite numbers (a state that overflowed) are written as strings (``"inf"``)."""
    data = summary.summary() if isinstance(summary, SimulationResult) else summary
    path = Path(path)
    path.write_text(json.dumps(_json_safe(data), indent=2, allow_nan=False) + "\n",
                    encoding="utf-8")
    return path


def write_trajectories(path: str | Path, states: ArrayLike, byzantine: Sequence[int]) -> Path:
    """Write ``trajectories.csv`` from states of shape ``(rounds + 1, n, d)``."""
    x = np.asarray(states, dtype=np.float64)
    if x.ndim != 3:
        raise InvalidInputError(f"states must have shape (rounds + 1, n, d), got {x.shape}")
    rounds, n, d = x.shape
    bad = set(byzantine)
    roles = ["byzantine" if i in bad else "normal" for i in range(n)]
    path = Path(path)
    with path.open("w", encoding="utf-8", newline="") as fh:
        fh.write(",".join(["round", "agent", "role", *(f"x{k}" for k in range(d))]) + "\n")
        for r in range(rounds):
            for i in range(n):
                coords = ",".join(f"{v:.17g}" for v in x[r, i])
                fh.write(f"{r},{i},{roles[i]},{coords}\n")
    return path


def read_trajectories(path: str | Path) -> tuple[FloatArray, tuple[int, ...]]:
    """Read ``trajectories.csv`` back: the states ``(rounds + 1, n, d)`` and Byzantine ids."""
    with Path(path).open(encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    d = len(header) - 3
    rounds = max(int(r[0]) for r in rows) + 1
    n = max(int(r[1]) for r in rows) + 1
    states = np.full((rounds, n, d), np.nan)
    byzantine = set()
    for row in rows:
        r, i = int(row[0]), int(row[1])
        states[r, i] = [float(v) for v in row[3:]]
        if row[2] == "byzantine":
            byzantine.add(i)
    return states, tuple(sorted(byzantine))


# --------------------------------------------------------------------------- plots


def _hull_polygon(points: FloatArray) -> FloatArray | None:
    from cpih_net.geometry import ConvexPolytope

    hull = ConvexPolytope.from_vertices(points)
    return hull.vertices if hull.dim == 2 else None


def plot_trajectories(result: SimulationResult, path: str | Path) -> Path:
    """Trajectories of the normal agents with their initial hull shaded (2D; first two
    coordinates in 3D; coordinate against round in 1D)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 5.0), layout="constrained")
    ax = fig.add_subplot()
    x = result.states
    normal, bad = list(result.normal), list(result.byzantine)
    if x.shape[2] == 1:
        rounds = np.arange(x.shape[0])
        lo, hi = x[0, normal, 0].min(), x[0, normal, 0].max()
        ax.axhspan(lo, hi, color="tab:blue", alpha=0.12, label="initial normal hull")
        for i in normal:
            ax.plot(rounds, x[:, i, 0], lw=0.9)
        for i in bad:
            ax.plot(rounds, x[:, i, 0], "r--", lw=0.8)
        ax.set_xlabel("round")
        ax.set_ylabel("state")
    else:
        poly = _hull_polygon(x[0, normal, :2])
        if poly is not None:
            ax.fill(poly[:, 0], poly[:, 1], color="tab:blue", alpha=0.15,
                    label="initial normal hull")
        for i in normal:
            ax.plot(x[:, i, 0], x[:, i, 1], lw=0.8)
            ax.plot(x[0, i, 0], x[0, i, 1], "o", color="k", ms=4)
            ax.plot(x[-1, i, 0], x[-1, i, 1], "*", color="tab:green", ms=8)
        if bad:
            ax.plot(x[0, bad, 0], x[0, bad, 1], "rx", ms=8, label="Byzantine (own state)")
        if result.sent is not None and np.isfinite(result.sent).any():
            first = result.normal[0]
            values = result.sent[:, bad, :2].reshape(-1, 2)
            ax.plot(values[:, 0], values[:, 1], ".", color="tab:red", ms=2, alpha=0.4,
                    label=f"Byzantine values sent to agent {first}")
        ax.set_xlabel("x0")
        ax.set_ylabel("x1")
        ax.set_aspect("equal", adjustable="datalim")
    s = result.scenario
    ax.set_title(f"{s.name}: {s.rule.name}, {s.imprecision.kind} size {s.imprecision.size:g}, "
                 f"{s.rounds} rounds ({result.verdict})", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    path = Path(path)
    fig.savefig(path, dpi=120)
    return path


def plot_metrics(result: SimulationResult, path: str | Path) -> Path:
    """Diameter of the normal states and the largest safety violation, per round."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 4.0), layout="constrained")
    ax = fig.add_subplot()
    diam = np.asarray(result.agreement.diameter_history)
    rounds = np.arange(len(diam))
    ax.semilogy(rounds, np.maximum(diam, 1e-300), label="diameter of normal states")
    viol = np.asarray(result.safety.violation_history)
    if viol.max() > 0:
        ax.semilogy(rounds, np.where(viol > 0, viol, np.nan), "r", label="distance outside hull")
    ax.set_xlabel("round")
    ax.legend(fontsize=8)
    ax.set_title(f"{result.scenario.name}: agreement and safety", fontsize=9)
    path = Path(path)
    fig.savefig(path, dpi=120)
    return path


def plot_instance(result: SimulationResult, path: str | Path) -> Path | None:
    """One agent's view in round 1: the regions, their invariant hull and the CPIH safe region
    (and the centerpoint region of the observed values for comparison). 2D only."""
    snap = result.snapshot
    if snap is None or snap.values.shape[1] != 2:
        return None
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon, Rectangle

    from cpih_net.geometry import centerpoint_region, cpih_region, invariant_hull
    from cpih_net.sim.step import build_regions

    own = snap.neighbours.index(snap.agent)
    regions = build_regions(snap.values, own, snap.sizes, snap.kind)
    fig = Figure(figsize=(6.0, 5.5), layout="constrained")
    ax = fig.add_subplot()
    for k, (v, size) in enumerate(zip(snap.values, snap.sizes, strict=True)):
        if k == own or size == 0:
            continue
        if snap.kind == "box":
            ax.add_patch(Rectangle((v[0] - size, v[1] - size), 2 * size, 2 * size,
                                   fill=False, ec="0.4", lw=0.8))
        else:
            ax.add_patch(Circle((v[0], v[1]), size, fill=False, ec="0.4", lw=0.8))
    shapes = [
        (invariant_hull(regions), "tab:blue", 0.2, "invariant hull"),
        (cpih_region(regions), "tab:green", 0.5, "CPIH safe region"),
        (centerpoint_region(snap.values), "tab:orange", 0.0, "centerpoint region (observed)"),
    ]
    for poly, colour, alpha, label in shapes:
        if poly.dim == 2:
            ax.add_patch(Polygon(poly.vertices, closed=True, fc=colour, alpha=alpha or 1.0,
                                 fill=alpha > 0, ec=colour, lw=1.5, label=label))
        elif poly.dim >= 0:
            ax.plot(poly.vertices[:, 0], poly.vertices[:, 1], "-o", color=colour, label=label)
    bad = set(result.byzantine)
    roles = ["byzantine" if j in bad else "normal" for j in snap.neighbours]
    for k, (v, role) in enumerate(zip(snap.values, roles, strict=True)):
        ax.plot(v[0], v[1], "rx" if role == "byzantine" else ("k*" if k == own else "k."), ms=8)
    normal_true = np.array([snap.true_states[j] for j in snap.neighbours if j not in bad])
    ax.plot(normal_true[:, 0], normal_true[:, 1], "o", mfc="none", mec="tab:purple",
            label="true normal states")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"agent {snap.agent}, round {snap.round}: observed regions", fontsize=9)
    path = Path(path)
    fig.savefig(path, dpi=120)
    return path


def write_plots(result: SimulationResult, out_dir: str | Path) -> list[Path]:
    """Write ``trajectories.png``, ``metrics.png`` and (2D) ``instance.png``."""
    out = Path(out_dir)
    written = [
        plot_trajectories(result, out / "trajectories.png"),
        plot_metrics(result, out / "metrics.png"),
    ]
    instance = plot_instance(result, out / "instance.png")
    if instance is not None:
        written.append(instance)
    return written


def write_fault_events(path: str | Path, result: SimulationResult) -> Path:
    """Write the faults a simulated run applied as JSON lines: one ``{"round", "fault",
    "kind", "down", "messages_hit"}`` per fault per round it was active, then one
    ``{"totals": {...}}`` line with the run's counts."""
    path = Path(path)
    with path.open("w", encoding="utf-8") as fh:
        for event in result.events:
            fh.write(json.dumps(_json_safe(dict(event))) + "\n")
        fh.write(json.dumps({"totals": dict(result.counts)}) + "\n")
    return path


def write_outputs(
    result: SimulationResult,
    out_dir: str | Path,
    *,
    trajectories: bool | None = None,
    plots: bool | None = None,
) -> list[Path]:
    """Write every output of a run into ``out_dir`` (created if needed); returns the paths.

    ``trajectories`` and ``plots`` default to the scenario's ``[output]`` settings.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [write_summary(out / "summary.json", result)]
    if result.faults or result.counts:
        written.append(write_fault_events(out / "fault-events.jsonl", result))
    output = result.scenario.output
    if output.trajectories if trajectories is None else trajectories:
        written.append(
            write_trajectories(out / "trajectories.csv", result.states, result.byzantine)
        )
    if output.plots if plots is None else plots:
        written.extend(write_plots(result, out))
    return written
