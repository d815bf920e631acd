"""Convergence under imprecision that grows with distance (a = 0): rounds to 1e-6, rates.

Runs ``examples/sweeps/distance.toml`` over rules x b x region kind x attack x seed and writes one
CSV row per run: safety (the simulator's own checker, relative to the normal initial hull),
the final diameter over the initial one, the first round below 1e-6 of it, and the contraction
rate per round (geometric mean over the run). A run stops early once below 1e-6 (converged) or
when the diameter fell by less than a millionth over the last 200 rounds (stalled: with a = 0
the problem is scale-invariant, so a stalled configuration stays stalled). It also saves every
diameter history (``.npz``) for the figure (``--plot``).

    python examples/sweeps/distance_convergence.py --out distance-convergence.csv --jobs 2
    python examples/sweeps/distance_convergence.py --rules cpih_memory,cpih,cpih_self \
        --b 0.01,0.1,0.3 --seeds 0,1 --attacks static,hull_escape,hug --out memory.csv
    python examples/sweeps/distance_convergence.py --plot distance-convergence.csv \\
        --figure docs/img/distance-diameter.png
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import itertools
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
TARGET = 1e-6
ATTACKS: dict[str, tuple[str, dict[str, Any]]] = {
    "static": ("static", {}),
    "drift": ("drift", {}),
    "hull_escape": ("hull_escape", {}),
    "equivocate": ("equivocate", {}),
    "collude": ("collude", {}),
    "mimic": ("mimic", {}),
    "random": ("random", {}),
    "far_1e300": ("static", {"point": [1e300, -1e300]}),
    "distance_liar": ("cpih_net.sim.adversaries_distance:DistanceLiar", {"mode": "mixed"}),
    "evaluating": ("evaluating", {"budget": 8}),
    "omniscient": ("omniscient", {}),
    "hug": ("tests.sim.memory_attackers:Hug", {}),
}


class _Stop(Exception):
    pass


def run_one(job: tuple[str, str, float, str, int, int]) -> dict[str, Any]:
    from cpih_net.sim.checks import RunMonitor
    from cpih_net.sim.engine import initial_states, simulate
    from cpih_net.sim.scenario import load_scenario, with_overrides

    rule, kind, b, attack, seed, rounds = job
    strategy, params = ATTACKS[attack]
    base = load_scenario(HERE / "distance.toml")
    scenario = with_overrides(base, [f'rule.name="{rule}"', f'imprecision.kind="{kind}"',
                                     f"imprecision.per_distance={b}", f"seed={seed}",
                                     f"rounds={rounds}", f'adversary.strategy="{strategy}"'])
    if params:
        from dataclasses import replace

        scenario = replace(scenario, adversary=replace(scenario.adversary, params=params))
    normal = [i for i in range(scenario.agents) if i not in scenario.byzantine_ids]
    x0 = initial_states(scenario)
    monitor = RunMonitor(x0[normal], safety_tol=scenario.checks.safety_tol)
    d0 = monitor.agreement().initial_diameter
    history = [d0]
    reached: list[int] = []

    def on_round(r: int, states: np.ndarray) -> None:
        monitor.record(r, states[normal])
        d = monitor.agreement().final_diameter
        history.append(d)
        if d < TARGET * d0:
            reached.append(r)
            raise _Stop
        if r >= 200 and history[-201] - d <= 1e-6 * history[-201]:
            raise _Stop

    with contextlib.suppress(_Stop):
        simulate(scenario, on_round=on_round)
    safety = monitor.safety()
    done = len(history) - 1
    final = history[-1] / d0
    return {
        "rule": rule, "kind": kind, "b": b, "attack": attack, "seed": seed,
        "violations": int(not safety.held), "max_violation": safety.max_violation,
        "initial_diameter": d0, "final_over_initial": final,
        "rounds_to_1e-6": reached[0] if reached else "",
        "rounds_run": done, "stalled": int(not reached and done < rounds),
        "rate_per_round": final ** (1.0 / done) if done and final > 0 else 0.0,
        "history": history,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path)
    parser.add_argument("--rules", default="cpih,cpih_self")
    parser.add_argument("--kinds", default="box")
    parser.add_argument("--b", default="0.01,0.03,0.05,0.1,0.2,0.3")
    parser.add_argument("--attacks", default=",".join(a for a in ATTACKS if a != "evaluating"))
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--rounds", type=int, default=2000)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--plot", type=Path, help="draw the figure from this CSV's .npz")
    parser.add_argument("--figure", type=Path, default=Path("distance-diameter.png"))
    parser.add_argument("--table", type=Path, nargs="+", help="print the markdown table of "
                        "these CSVs (rule x b rows, one column per attack)")
    args = parser.parse_args(argv)
    if args.plot:
        return plot(args.plot, args.figure)
    if args.table:
        return table(args.table)
    jobs = [(r, k, float(b), a, int(s), args.rounds) for r, k, b, a, s in itertools.product(
        args.rules.split(","), args.kinds.split(","), args.b.split(","),
        args.attacks.split(","), args.seeds.split(","))]
    rows = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for row in pool.map(run_one, jobs):
            rows.append(row)
            print(f"{row['rule']:9} {row['kind']:4} b={row['b']:<5} {row['attack']:13} "
                  f"seed {row['seed']}: viol {row['violations']} final/initial "
                  f"{row['final_over_initial']:.3g} to-1e-6 {row['rounds_to_1e-6'] or '-':>5} "
                  f"rate {row['rate_per_round']:.4f}", flush=True)
    assert args.out is not None
    fields = [k for k in rows[0] if k != "history"]
    with args.out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row[k] for k in fields})
    np.savez_compressed(args.out.with_suffix(".npz"), **{
        f"{r['rule']}|{r['kind']}|{r['b']}|{r['attack']}|{r['seed']}": np.array(r["history"])
        for r in rows})
    return 0


def table(paths: list[Path]) -> int:
    """Cells: rounds to 1e-6 of the initial diameter, or ``stall x`` (the final diameter over
    the initial one when it stopped moving); ``!`` marks a safety violation."""
    rows: list[dict[str, str]] = []
    for path in paths:
        with path.open() as fh:
            rows.extend(csv.DictReader(fh))
    attacks = list(dict.fromkeys(r["attack"] for r in rows))
    keys = list(dict.fromkeys((r["rule"], r["kind"], r["b"]) for r in rows))
    print("| rule | kind | b | " + " | ".join(attacks) + " |")
    print("|---" * (3 + len(attacks)) + "|")
    for rule, kind, b in keys:
        cells = []
        for attack in attacks:
            runs = [r for r in rows if (r["rule"], r["kind"], r["b"], r["attack"]) ==
                    (rule, kind, b, attack)]
            parts = []
            for r in runs:
                mark = "!" if r["violations"] != "0" else ""
                if r["rounds_to_1e-6"]:
                    parts.append(f"{mark}{r['rounds_to_1e-6']}")
                else:
                    parts.append(f"{mark}stall {float(r['final_over_initial']):.2g}")
            cells.append(", ".join(parts) or "")
        print(f"| {rule} | {kind} | {b} | " + " | ".join(cells) + " |")
    runs = len(rows)
    bad = sum(r["violations"] != "0" for r in rows)
    print(f"\n{runs} runs, {bad} with a safety violation")
    return 0


def plot(table: Path, figure: Path) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = np.load(table.with_suffix(".npz"))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, rule in zip(axes, ("cpih", "cpih_self"), strict=True):
        for key in sorted(data.files, key=lambda k: float(k.split("|")[2])):
            r, kind, b, attack, seed = key.split("|")
            if r != rule or attack != "static" or seed != "0":
                continue
            h = data[key] / data[key][0]
            ax.semilogy(np.arange(h.size), np.maximum(h, 1e-16),
                        label=f"b = {b} ({kind})", ls="-" if kind == "box" else "--")
        ax.axhline(TARGET, color="grey", lw=0.8, ls=":")
        ax.set_title(f"{rule}: a = 0, static outlier, seed 0")
        ax.set_xlabel("round")
        ax.grid(True, which="major", alpha=0.3)
    axes[0].set_ylabel("diameter / initial diameter")
    axes[1].legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(figure, dpi=110)
    print(f"wrote {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
