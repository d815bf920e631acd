"""Regenerate the paper's experiments: ``python examples/paper/regenerate.py [--rounds N]``.

Runs every scenario in this directory (the same as ``cpih simulate NAME.toml --out NAME/``),
writes each run's ``summary.json`` and plots into ``examples/paper/NAME/`` and prints one line
per run. The trajectories CSV files are left out (large, and regenerated exactly from the seed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cpih_net.sim.engine import simulate
from cpih_net.sim.results import write_outputs
from cpih_net.sim.scenario import load_scenario

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, help="override the number of rounds (quick look)")
    parser.add_argument("names", nargs="*", help="scenario names (default: all)")
    args = parser.parse_args(argv)
    names = args.names or sorted(p.stem for p in HERE.glob("*.toml"))
    overrides = [] if args.rounds is None else [("rounds", args.rounds)]
    for name in names:
        scenario = load_scenario(HERE / f"{name}.toml", overrides)
        result = simulate(scenario)
        write_outputs(result, HERE / name, trajectories=False, plots=True)
        s, a = result.safety, result.agreement
        print(f"{name:24} {result.verdict:8} max violation {s.max_violation:8.3g} "
              f"(first round {s.first_violation_round}) final diameter {a.final_diameter:8.4g} "
              f"empty rounds {result.empty_safe_region_rounds:5d} {result.elapsed:7.1f} s",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
