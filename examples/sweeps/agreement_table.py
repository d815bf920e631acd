"""The Markdown tables of docs/results.md, "Agreement under constant imprecision", from a sweep
table: ``python examples/sweeps/agreement_table.py agreement.csv [more.csv ...]``.

One row per rule and imprecision size, one column per attack; each cell: runs that violated
safety out of the runs, the median final diameter in units of delta (and the largest over the
seeds), the median round at which the diameter first came within 1.1 times its final value.
"""

from __future__ import annotations

import csv
import statistics
import sys
from collections import defaultdict


def _short(strategy: str) -> str:
    return strategy.rsplit(":", 1)[-1]


def main(paths: list[str]) -> int:
    cells: dict[tuple[str, str, str], list[dict[str, str]]] = defaultdict(list)
    strategies: list[str] = []
    for path in paths:
        with open(path, newline="", encoding="utf-8") as handle:
            for row in csv.DictReader(handle):
                if row.get("verdict") == "error":
                    print(f"error row: {row}", file=sys.stderr)
                    continue
                key = (row["rule"], row["imprecision_size"], _short(row["strategy"]))
                cells[key].append(row)
                if key[2] not in strategies:
                    strategies.append(key[2])
    rows = sorted({(r, s) for r, s, _a in cells}, key=lambda k: (float(k[1]), k[0]))
    print("| rule | δ | " + " | ".join(strategies) + " |")
    print("| --- | ---: | " + " | ".join("---:" for _ in strategies) + " |")
    for rule, size in rows:
        out = []
        for a in strategies:
            runs = cells.get((rule, size, a), [])
            if not runs:
                out.append("—")
                continue
            bad = sum(r["safety_held"] != "True" for r in runs)
            per = [float(r["final_diameter"]) / float(size) for r in runs]
            within = [int(r["rounds_to_within_1_1"]) for r in runs]
            out.append(f"{bad}/{len(runs)} · {statistics.median(per):.2g} ({max(per):.2g}) · "
                       f"{statistics.median(within):.0f}")
        print(f"| {rule} | {size} | " + " | ".join(out) + " |")
    print()
    print("| rule | δ | largest final diameter / δ | largest diameter over the second half / δ "
          "| runs violating safety |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for rule, size in rows:
        runs = [r for (ru, si, _a), rs in cells.items() if (ru, si) == (rule, size) for r in rs]
        final = max(float(r["final_diameter"]) for r in runs) / float(size)
        late = max(float(r["late_max_diameter"]) for r in runs) / float(size)
        bad = sum(r["safety_held"] != "True" for r in runs)
        print(f"| {rule} | {size} | {final:.3g} | {late:.3g} | {bad} / {len(runs)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
