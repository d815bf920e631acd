"""Simulator speed: the issue's two targets and the per-round cost against N, same-run ratios.

Run from the repository root::

    python bench/sim.py            # the two targets run in full (about half a minute)
    python bench/sim.py --quick    # the targets measured on a prefix and projected

Cases

* **paper**: the shipped ``examples/paper/cpih-delta-1.toml`` (six agents on a complete graph in
  2D, one Byzantine, square imprecision 1, CPIH), target 5,000 rounds in under 5 s;
* **N = 100**: 100 agents on a complete graph in 2D, CPIH with box imprecision 0.5, 200 rounds,
  target under 30 s;
* **per round against N**: CPIH on complete graphs of 6 to 100 agents.

Every case is also run with the plain ``mean`` rule on the same scenario (same observations, same
adversary, no geometry): the **baseline**. ``ratio`` is the case's time per round over the
baseline's, so it shows how much of a round the update rule costs, independently of the
machine. The targets run in full; with ``--quick`` they run only their first ``--rounds``
rounds (timed with ``time.perf_counter`` around the round loop) and the time is *projected*
linearly, marked ``~``. CPIH's per-round cost changes along a run (the safe region shrinks, or
is empty and costs less: the paper's first 100 rounds cost about 1.3 times the average), so the
full run is the real answer. The per-round table against N always measures a prefix.

``steps`` is the part of a round spent in :func:`cpih_net.sim.step.guarded_steps` (the update
rule: geometry for CPIH); ``loop`` is the rest (observations, adversaries, checks), so the two
halves of the simulator can be judged apart.

**Scale** (``--scale``, about two to three minutes): each row runs in a fresh process, which
reports the round loop's time per round and its peak resident memory (``ru_maxrss``):

* complete graph of 1,000 agents (box 0.5, 332 static Byzantine), one round: target peak
  memory under 2 GiB;
* k-nearest graphs, k = 20, 2D, box 0.3, CPIH, 5 % equivocating Byzantine agents, centres
  uniform in a square of side ``10 sqrt(N / 1000)`` (the density of the geometry bench):
  1,000 agents (target under 50 ms per round) and 10,000 agents (target under 1 s per round),
  each against the ``mean`` rule on the same scenario (``ratio``) and against CPIH through the
  dense pair route it replaced (``dense``: every pair's normals, ``boxes.FEW_PAIRS`` raised),
  same run. At box 0.3 every normal agent's safe region is empty (the swarm stands still), so
  ``knn-moving`` (1,000 agents, box 0.02: the agents move) is recorded beside them, with no
  target.

``--repeat K`` runs every measurement K times and reports the median (the machine may be
shared: the load average is printed before and after).

The exit status is 1 with ``--strict`` when a target is missed, else 0.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cpih_net.sim.engine as engine
from cpih_net.sim.engine import simulate
from cpih_net.sim.scenario import Scenario, load_scenario, scenario_from_dict, with_overrides

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Row:
    case: str
    agents: int
    rounds: int
    measured_rounds: int
    ms_per_round: float
    baseline_ms_per_round: float
    target_s: float | None
    steps_ms_per_round: float = 0.0
    baseline_steps_ms_per_round: float = 0.0

    @property
    def projected_s(self) -> float:
        return self.ms_per_round * self.rounds / 1000.0

    @property
    def ratio(self) -> float:
        return self.ms_per_round / self.baseline_ms_per_round

    @property
    def loop_ms_per_round(self) -> float:
        return self.ms_per_round - self.steps_ms_per_round

    @property
    def baseline_loop_ms_per_round(self) -> float:
        return self.baseline_ms_per_round - self.baseline_steps_ms_per_round


REPEAT = 1


def _timed_run(scenario: Scenario) -> tuple[float, float]:
    """One run: seconds of the round loop and of them, seconds inside ``guarded_steps``."""
    inner = engine.guarded_steps  # the one step of the round loop
    spent = 0.0

    def timed(*args: Any, **kwargs: Any) -> Any:
        nonlocal spent
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            spent += time.perf_counter() - start

    engine.guarded_steps = timed  # type: ignore[assignment]
    try:
        elapsed = simulate(scenario).elapsed
    finally:
        engine.guarded_steps = inner
    return elapsed, spent


def _per_round(scenario: Scenario, rounds: int) -> tuple[float, float]:
    """Median over ``REPEAT`` runs of the round loop's milliseconds per round, and the
    milliseconds per round spent in ``guarded_steps`` in that run."""
    short = with_overrides(scenario, [("rounds", rounds)])
    runs = sorted(_timed_run(short) for _ in range(REPEAT))
    elapsed, steps = runs[(len(runs) - 1) // 2]
    scale = 1000.0 / max(rounds, 1)
    return elapsed * scale, steps * scale


def measure(case: str, scenario: Scenario, measured: int, target_s: float | None) -> Row:
    rounds = scenario.rounds
    measured = min(measured, rounds)
    ms, steps = _per_round(scenario, measured)
    base, base_steps = _per_round(with_overrides(scenario, [("rule.name", "mean")]), measured)
    return Row(case, scenario.agents, rounds, measured, ms, base, target_s, steps, base_steps)


def _load() -> str:
    try:
        return "load average " + ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # not available on this platform
        return "load average unknown"


def complete_graph(n: int, rounds: int) -> Scenario:
    return scenario_from_dict({
        "name": f"complete-{n}", "seed": 0, "rounds": rounds, "agents": n, "dim": 2,
        "initial": {"low": 0.0, "high": 40.0},
        "imprecision": {"kind": "box", "size": 0.5},
        "rule": {"name": "cpih"},
        "adversary": {"count": max(1, n // 3 - 1), "strategy": "static"},
    })


def k_nearest_swarm(n: int, rounds: int, rule: str = "cpih", size: float = 0.3) -> Scenario:
    side = 10.0 * (n / 1000) ** 0.5
    return scenario_from_dict({
        "name": f"knn-{n}", "seed": 0, "rounds": rounds, "agents": n, "dim": 2,
        "initial": {"low": 0.0, "high": side},
        "network": {"topology": "knn", "k": 20},
        "imprecision": {"kind": "box", "size": size},
        "rule": {"name": rule},
        "adversary": {"count": n // 20, "strategy": "equivocate"},
    })


def moving_swarm(n: int, rounds: int) -> Scenario:
    """The k-nearest swarm with box 0.02: most safe regions are not empty, so the agents move
    (at box 0.3 every region is empty and the swarm stands still: a cheap case)."""
    return k_nearest_swarm(n, rounds, size=0.02)


SCALE_CASES: dict[str, Any] = {
    "complete": complete_graph,
    "knn": k_nearest_swarm,
    "knn-moving": moving_swarm,
}


def _scale_child(case: str, n: int, rounds: int, rule: str) -> None:
    """In a fresh process: run one scale case and print its figures as JSON."""
    import resource

    if rule == "cpih-dense":  # the route the filtered pairs replaced (every pair's normals)
        import cpih_net.geometry.boxes as boxes

        boxes.FEW_PAIRS = 10**6
        rule = "cpih"
    scenario = SCALE_CASES[case](n, rounds)
    if rule != scenario.rule.name:
        scenario = with_overrides(scenario, [("rule.name", rule)])
    started = time.perf_counter()
    result = simulate(scenario)
    total = time.perf_counter() - started
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
    print(json.dumps({"ms_per_round": 1000.0 * result.elapsed / rounds,
                      "setup_s": total - result.elapsed, "peak_bytes": peak}))


def _scale_row(case: str, n: int, rounds: int, rule: str) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, __file__, "--child", case, str(n), str(rounds), rule],
        check=True, capture_output=True, text=True)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def scale_table() -> bool:
    """The scale rows (each in a fresh process); whether every target was met."""
    gib = float(1 << 30)
    rows = [  # case, N, rounds, target ms per round, target peak GiB
        ("complete", 1000, 1, None, 2.0),
        ("knn", 1000, 20, 50.0, None),
        ("knn", 10000, 3, 1000.0, None),
        ("knn-moving", 1000, 10, None, None),  # no target: the swarm does not move
    ]
    print("\nScale (each row a fresh process; peak = peak resident memory of that process)\n")
    print("| case | N | rounds | ms/round | setup s | peak MiB | mean ms/round | ratio | "
          "dense ms/round | dense/ours | target |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    met_all = True
    for case, n, rounds, target_ms, target_gib in rows:
        ours = _scale_row(case, n, rounds, "cpih")
        base = _scale_row(case, n, rounds, "mean")
        dense = _scale_row(case, n, rounds, "cpih-dense") if case.startswith("knn") else None
        goals = []
        if target_ms is not None:
            met = ours["ms_per_round"] <= target_ms
            goals.append(f"< {target_ms:g} ms {'met' if met else 'MISSED'}")
            met_all &= met
        if target_gib is not None:
            met = ours["peak_bytes"] <= target_gib * gib
            goals.append(f"peak < {target_gib:g} GiB {'met' if met else 'MISSED'}")
            met_all &= met
        print(f"| {case} | {n} | {rounds} | {ours['ms_per_round']:.1f} | "
              f"{ours['setup_s']:.2f} | {ours['peak_bytes'] / (1 << 20):.0f} | "
              f"{base['ms_per_round']:.1f} | {ours['ms_per_round'] / base['ms_per_round']:.1f}x"
              f" | {'-' if dense is None else format(dense['ms_per_round'], '.1f')} | "
              f"{'-' if dense is None else format(dense['ms_per_round'] / ours['ms_per_round'], '.2f') + 'x'}"
              f" | {'; '.join(goals) or 'none (recorded)'} |", flush=True)
    return met_all


def main(argv: list[str] | None = None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        _scale_child(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="measure the targets on a prefix of --rounds rounds and project")
    parser.add_argument("--rounds", type=int, default=100,
                        help="rounds measured per prefix (default 100; N >= 50 uses a tenth)")
    parser.add_argument("--sizes", type=int, nargs="*", default=[6, 12, 25, 50, 100])
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    parser.add_argument("--scale", action="store_true",
                        help="also the scale rows: 1,000 and 10,000 agents, peak memory")
    parser.add_argument("--only-scale", action="store_true", help="only the scale rows")
    parser.add_argument("--repeat", type=int, default=1,
                        help="runs per measurement, the median is reported (default 1)")
    args = parser.parse_args(argv)
    global REPEAT
    REPEAT = max(args.repeat, 1)
    print(f"{_load()}; median of {REPEAT} run(s) per measurement\n")
    if args.only_scale:
        met = scale_table()
        print(f"\n{_load()}")
        return 1 if args.strict and not met else 0

    paper = load_scenario(ROOT / "examples" / "paper" / "cpih-delta-1.toml")
    big = complete_graph(100, 200)
    targets = [
        measure("paper, 6 agents", paper, args.rounds if args.quick else paper.rounds, 5.0),
        measure("complete, 100 agents", big,
                max(args.rounds // 10, 2) if args.quick else big.rounds, 30.0),
    ]
    print("Targets (time of the whole run; ~ = projected from the measured rounds)\n")
    print("| case | rounds | measured | ms/round | steps | loop | baseline ms/round | "
          "baseline loop | ratio | time | target |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    missed = False
    for row in targets:
        mark = "" if row.measured_rounds == row.rounds else "~"
        met = row.target_s is not None and row.projected_s <= row.target_s
        missed |= not met
        print(f"| {row.case} | {row.rounds} | {row.measured_rounds} | {row.ms_per_round:.2f} | "
              f"{row.steps_ms_per_round:.2f} | {row.loop_ms_per_round:.2f} | "
              f"{row.baseline_ms_per_round:.2f} | {row.baseline_loop_ms_per_round:.2f} | "
              f"{row.ratio:.1f}x | {mark}{row.projected_s:.1f} s "
              f"| < {row.target_s:g} s {'met' if met else 'MISSED'} |")

    print("\nPer-round cost against N (CPIH, complete graph, 2D, box 0.5, F = N/3 - 1)\n")
    print("| N | measured rounds | ms/round | ms per agent-step | loop | baseline ms/round | "
          "baseline loop | ratio |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in args.sizes:
        rounds = args.rounds if n < 50 else max(args.rounds // 10, 2)
        scenario = complete_graph(n, rounds)
        row = measure(f"N={n}", scenario, rounds, None)
        steps = n - scenario.adversary.count  # normal agents update, Byzantine ones do not
        print(f"| {n} | {row.measured_rounds} | {row.ms_per_round:.2f} | "
              f"{row.ms_per_round / steps:.3f} | {row.loop_ms_per_round:.2f} | "
              f"{row.baseline_ms_per_round:.2f} | {row.baseline_loop_ms_per_round:.2f} | "
              f"{row.ratio:.1f}x |", flush=True)
    if args.scale:
        missed |= not scale_table()
    print(f"\n{_load()}")
    return 1 if args.strict and missed else 0


if __name__ == "__main__":
    sys.exit(main())
