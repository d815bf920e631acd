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

``steps`` is the part of a round spent in :func:`cpih_net.sim.step.agent_steps` (the update
rule: geometry for CPIH); ``loop`` is the rest (observations, adversaries, checks), so the two
halves of the simulator can be judged apart.

``--repeat K`` runs every measurement K times and reports the median (the machine may be
shared: the load average is printed before and after).

The exit status is 1 with ``--strict`` when a target is missed, else 0.
"""

from __future__ import annotations

import argparse
import os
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
    """One run: seconds of the round loop and of them, seconds inside ``agent_steps``."""
    inner = engine.agent_steps
    spent = 0.0

    def timed(*args: Any, **kwargs: Any) -> Any:
        nonlocal spent
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            spent += time.perf_counter() - start

    engine.agent_steps = timed  # type: ignore[assignment]
    try:
        elapsed = simulate(scenario).elapsed
    finally:
        engine.agent_steps = inner
    return elapsed, spent


def _per_round(scenario: Scenario, rounds: int) -> tuple[float, float]:
    """Median over ``REPEAT`` runs of the round loop's milliseconds per round, and the
    milliseconds per round spent in ``agent_steps`` in that run."""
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="measure the targets on a prefix of --rounds rounds and project")
    parser.add_argument("--rounds", type=int, default=100,
                        help="rounds measured per prefix (default 100; N >= 50 uses a tenth)")
    parser.add_argument("--sizes", type=int, nargs="*", default=[6, 12, 25, 50, 100])
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    parser.add_argument("--repeat", type=int, default=1,
                        help="runs per measurement, the median is reported (default 1)")
    args = parser.parse_args(argv)
    global REPEAT
    REPEAT = max(args.repeat, 1)
    print(f"{_load()}; median of {REPEAT} run(s) per measurement\n")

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
    print(f"\n{_load()}")
    return 1 if args.strict and missed else 0


if __name__ == "__main__":
    sys.exit(main())
