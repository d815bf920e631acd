"""Simulator speed: the issue's two targets and the per-round cost against N, same-run ratios.

Run from the repository root::

    python bench/sim.py            # measured on a prefix of every run, projected (about 1 min)
    python bench/sim.py --full     # the targets run in full (many minutes at today's speed)

Cases

* **paper**: the shipped ``examples/paper/cpih-delta-1.toml`` (six agents on a complete graph in
  2D, one Byzantine, square imprecision 1, CPIH), target 5,000 rounds in under 5 s;
* **N = 100**: 100 agents on a complete graph in 2D, CPIH with box imprecision 0.5, 200 rounds,
  target under 30 s;
* **per round against N**: CPIH on complete graphs of 6 to 100 agents.

Every case is also run with the plain ``mean`` rule on the same scenario (same observations, same
adversary, no geometry): the **baseline**. ``ratio`` is the case's time per round over the
baseline's, so it shows how much of a round the update rule costs, independently of the
machine. Without ``--full`` each case runs only its first ``--rounds`` rounds (timed with
``time.perf_counter`` around the round loop) and the target's time is *projected* linearly,
marked ``~``; CPIH's per-round cost does change along a run (the safe region shrinks, or is
empty and costs less), so the full run is the real answer.

The exit status is 1 with ``--strict`` when a target is missed, else 0.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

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

    @property
    def projected_s(self) -> float:
        return self.ms_per_round * self.rounds / 1000.0

    @property
    def ratio(self) -> float:
        return self.ms_per_round / self.baseline_ms_per_round


def _per_round(scenario: Scenario, rounds: int) -> float:
    result = simulate(with_overrides(scenario, [("rounds", rounds)]))
    return 1000.0 * result.elapsed / max(rounds, 1)


def measure(case: str, scenario: Scenario, measured: int, target_s: float | None) -> Row:
    rounds = scenario.rounds
    measured = min(measured, rounds)
    ms = _per_round(scenario, measured)
    base = _per_round(with_overrides(scenario, [("rule.name", "mean")]), measured)
    return Row(case, scenario.agents, rounds, measured, ms, base, target_s)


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
    parser.add_argument("--full", action="store_true", help="run the targets in full")
    parser.add_argument("--rounds", type=int, default=100,
                        help="rounds measured per case without --full (default 100; N >= 50 "
                             "uses a tenth of it)")
    parser.add_argument("--sizes", type=int, nargs="*", default=[6, 12, 25, 50, 100])
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target is missed")
    args = parser.parse_args(argv)

    paper = load_scenario(ROOT / "examples" / "paper" / "cpih-delta-1.toml")
    big = complete_graph(100, 200)
    targets = [
        measure("paper, 6 agents", paper, paper.rounds if args.full else args.rounds, 5.0),
        measure("complete, 100 agents", big, big.rounds if args.full else max(args.rounds // 10, 2),
                30.0),
    ]
    print("Targets (time of the whole run; ~ = projected from the measured rounds)\n")
    print("| case | rounds | measured | ms/round | baseline ms/round | ratio | time | target |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    missed = False
    for row in targets:
        mark = "" if row.measured_rounds == row.rounds else "~"
        met = row.target_s is not None and row.projected_s <= row.target_s
        missed |= not met
        print(f"| {row.case} | {row.rounds} | {row.measured_rounds} | {row.ms_per_round:.2f} | "
              f"{row.baseline_ms_per_round:.2f} | {row.ratio:.1f}x | {mark}{row.projected_s:.1f} s "
              f"| < {row.target_s:g} s {'met' if met else 'MISSED'} |")

    print("\nPer-round cost against N (CPIH, complete graph, 2D, box 0.5, F = N/3 - 1)\n")
    print("| N | measured rounds | ms/round | ms per agent-step | baseline ms/round | ratio |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in args.sizes:
        rounds = args.rounds if n < 50 else max(args.rounds // 10, 2)
        scenario = complete_graph(n, rounds)
        row = measure(f"N={n}", scenario, rounds, None)
        steps = n - scenario.adversary.count  # normal agents update, Byzantine ones do not
        print(f"| {n} | {row.measured_rounds} | {row.ms_per_round:.2f} | "
              f"{row.ms_per_round / steps:.3f} | {row.baseline_ms_per_round:.2f} | {row.ratio:.1f}x |",
              flush=True)
    return 1 if args.strict and missed else 0


if __name__ == "__main__":
    sys.exit(main())
