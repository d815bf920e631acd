"""Theorem 4 of docs/agreement.md measured: one dimension, imprecision growing with distance.

Seven agents on a complete graph, two of them Byzantine, ``cpih_self`` at level ``F + 1 = 3``,
``a = 0``, ``b = 0.1``, ``alpha = 0.5``, for as many rounds as the theorem needs to bring the
diameter below 1e-6 of the initial one (61). Prints one markdown row per observation model and
attack: safety, the final diameter over the initial one, the first round below 1e-6 of it, and
the largest diameter ratio between consecutive rounds (the theorem's factor is 0.7955).

    python examples/sweeps/distance_1d.py [--seed 0] [--b 0.1] [--alpha 0.5]
"""

from __future__ import annotations

import argparse
import math
import warnings

import numpy as np

from cpih_net.sim.engine import simulate
from cpih_net.sim.scenario import scenario_from_dict

ATTACKS = ("static", "drift", "hull_escape", "equivocate", "collude", "mimic", "random",
           "evaluating", "omniscient")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--b", type=float, default=0.1)
    parser.add_argument("--alpha", type=float, default=0.5)
    args = parser.parse_args()
    factor = 1 - args.alpha * (1 - args.b) / (1 + args.b) / 2
    rounds = math.ceil(math.log(1e-6) / math.log(factor))
    print(f"factor {factor:.4f}, predicted rounds to 1e-6: {rounds}\n")
    print("| observations | attack | safe | final / initial | first round below 1e-6 "
          "| largest ratio per round |")
    print("| --- | --- | --- | ---: | ---: | ---: |")
    for model in ("worst_case", "uniform"):
        for attack in ATTACKS:
            scenario = scenario_from_dict({
                "name": "distance-1d", "seed": args.seed, "rounds": rounds, "agents": 7,
                "dim": 1, "initial": {"distribution": "uniform", "low": 0.0, "high": 40.0},
                "network": {"topology": "complete"},
                "imprecision": {"kind": "box", "size": 0.0, "per_distance": args.b,
                                "model": model},
                "rule": {"name": "cpih_self", "alpha": args.alpha, "level": 3},
                "adversary": {"count": 2, "strategy": attack},
                "output": {"plots": False},
            })
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                run = simulate(scenario)
            history = np.asarray(run.agreement.diameter_history)
            below = np.flatnonzero(history <= 1e-6 * history[0])
            first = str(int(below[0])) if below.size else "-"
            ratio = float(np.max(history[1:] / history[:-1]))
            print(f"| {model} | {attack} | {run.safety.held} | {history[-1] / history[0]:.1e} "
                  f"| {first} | {ratio:.4f} |", flush=True)


if __name__ == "__main__":
    main()
