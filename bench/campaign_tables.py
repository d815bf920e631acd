"""Markdown tables of a campaign's ``campaign.json`` (for docs/reliability.md).

::

    python bench/campaign_tables.py campaign-15/

prints, for every dimension of the campaign (rule, d, imprecision, strategy, fault kind): runs,
safety held, CPIH runs within the bound, of them safe, CPIH violations within the bound; then
the totals (runs judged, reports lost, time).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def _row(name: str, r: dict[str, Any]) -> str:
    return (f"| {name} | {r['runs']:,} | {r['safe']:,} | {r['cpih_within_bound']:,} | "
            f"{r['cpih_safe_within_bound']:,} | **{r['cpih_violations']}** |")


def tables(doc: dict[str, Any]) -> str:
    """The tables as Markdown."""
    out: list[str] = []
    per_rule: dict[str, dict[str, int]] = {}
    for o in doc["outcomes"]:
        row = per_rule.setdefault(o["rule"], {"runs": 0, "safe": 0, "cpih_within_bound": 0,
                                              "cpih_safe_within_bound": 0,
                                              "cpih_violations": 0})
        row["runs"] += 1
        row["safe"] += int(bool(o["safe"]))
        if o["rule"] in ("cpih", "cpih_self") and o["within_bound"]:
            row["cpih_within_bound"] += 1
            row["cpih_safe_within_bound"] += int(bool(o["safe"]))
            row["cpih_violations"] += int(o["safe"] is False)
    head = ("| {} | runs | safety held | CPIH within the bound | of them safe | "
            "CPIH violations within the bound |\n| --- | ---: | ---: | ---: | ---: | ---: |")
    for title, data in (("rule", dict(sorted(per_rule.items()))),
                        ("d", doc.get("per_dimension", {})),
                        ("imprecision", doc.get("per_imprecision", {})),
                        ("strategy", doc.get("per_strategy", {})),
                        ("fault kind (runs containing it)", doc.get("per_fault_kind", {}))):
        out.append(head.format(title))
        out += [_row(name, r) for name, r in data.items()]
        out.append("")
    judged = sum(o["safe"] is not None for o in doc["outcomes"])
    out.append(f"runs: {doc['runs']:,} ({doc['in_process']:,} in-process, "
               f"{doc['distributed']:,} over Zenoh) of {doc.get('planned')}; safety judged in "
               f"{judged:,}; failed (not judged) {doc['failed_runs']}; reports lost "
               f"{doc.get('lost_reports', 0)}; CPIH violations within the bound "
               f"{doc['cpih_violations_within_bound']}; {doc['seconds']:.0f} s; netem: "
               f"{doc.get('netem', 'not drawn')}")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaign", type=Path, help="a campaign's OUT directory")
    args = parser.parse_args()
    print(tables(json.loads((args.campaign / "campaign.json").read_text(encoding="utf-8"))))


if __name__ == "__main__":
    main()
