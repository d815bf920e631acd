"""Turn sweep tables into the Markdown tables of docs/results.md.

    python examples/sweeps/summarize.py STRATEGIES.csv [DELTA.csv ...]

The first table crosses update rules and attack strategies (cells: runs with a safety
violation out of the seeds, and the median final diameter of the normal agents); the second
shows, per rule and imprecision size, violations, the median final diameter and the median
share of agent-rounds in which a normal agent's safe region was empty (it then stays put).

Several delta tables (CSV files with the same columns) can be given; they are merged.
"""

from __future__ import annotations

import csv
import statistics
import sys
from collections import defaultdict
from pathlib import Path

RULES = ["cpih", "cpih_self", "centerpoint", "vaidya_garg", "wmsr", "mean"]


def _rows(path: str) -> list[dict[str, str]]:
    with Path(path).open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def _order(values: set[str], preferred: list[str]) -> list[str]:
    return [v for v in preferred if v in values] + sorted(values - set(preferred))


def strategies_table(rows: list[dict[str, str]]) -> str:
    cells: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        cells[(r["rule"], r["strategy"])].append(r)
    rules = _order({r for r, _ in cells}, RULES)
    strategies = sorted({s for _, s in cells})
    out = ["| rule | " + " | ".join(strategies) + " |",
           "| --- |" + " ---: |" * len(strategies)]
    for rule in rules:
        line = [f"| {rule} |"]
        for strategy in strategies:
            runs = cells.get((rule, strategy), [])
            bad = sum(r["safety_held"] != "True" for r in runs)
            diam = statistics.median(float(r["final_diameter"]) for r in runs) if runs else 0.0
            line.append(f" {bad}/{len(runs)} · {diam:.3g} |")
        out.append("".join(line))
    return "\n".join(out)


def delta_table(rows: list[dict[str, str]]) -> str:
    cells: dict[tuple[str, float], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        cells[(r["rule"], float(r["imprecision_size"]))].append(r)
    rules = _order({r for r, _ in cells}, RULES)
    sizes = sorted({s for _, s in cells})
    out = ["| rule | " + " | ".join(f"δ = {s:g}" for s in sizes) + " |",
           "| --- |" + " ---: |" * len(sizes)]
    for rule in rules:
        line = [f"| {rule} |"]
        for size in sizes:
            runs = cells.get((rule, size), [])
            if not runs:
                line.append(" |")
                continue
            bad = sum(r["safety_held"] != "True" for r in runs)
            diam = statistics.median(float(r["final_diameter"]) for r in runs)
            empty = statistics.median(
                int(r["empty_safe_region_events"])
                / max(int(r["rounds"]) * (int(r["agents"]) - int(r["adversaries"])), 1)
                for r in runs
            )
            line.append(f" {bad}/{len(runs)} · {diam:.3g} · {100 * empty:.0f}% |")
        out.append("".join(line))
    return "\n".join(out)


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    print(strategies_table(_rows(argv[0])))
    if len(argv) > 1:
        print()
        print(delta_table([row for path in argv[1:] for row in _rows(path)]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
