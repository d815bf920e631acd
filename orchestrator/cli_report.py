"""``cpih report PATH``: (re)build the report of a run, a campaign or a sweep from its files.

``PATH`` is one of

* a run's results directory (``summary.json``, and ``trajectories.csv``, ``history.jsonl``,
  ``faults.jsonl`` when present; from ``cpih run`` or ``cpih simulate``): writes
  ``PATH/report.html``;
* a campaign directory (``campaign.json``): writes ``PATH/report.html`` (per-rule and per-fault
  tables, every failure with its reproducer command);
* a sweep table (``.csv`` or ``.jsonl`` from ``cpih sweep``): writes ``report.html``,
  ``report.md`` and the figures into ``--out`` (default: ``TABLE-report/`` next to the table).

Exit codes: 0 the report was written, 2 the path holds nothing a report can be made of.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cpih_net.errors import CpihError

__all__ = ["configure", "kind_of", "run"]


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare ``cpih report``'s arguments."""
    parser.add_argument("path", metavar="DIR|TABLE",
                        help="a run or campaign directory, or a sweep table (.csv, .jsonl)")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="where a sweep's report goes (default: TABLE-report/ beside it)")


def kind_of(path: Path) -> str:
    """``"run"``, ``"campaign"`` or ``"sweep"``; raises :class:`CpihError` otherwise."""
    if path.is_dir():
        if (path / "summary.json").is_file():
            return "run"
        if (path / "campaign.json").is_file():
            return "campaign"
        raise CpihError(f"{path}: neither a run directory (summary.json) nor a campaign "
                        f"directory (campaign.json)")
    if path.is_file() and path.suffix in (".csv", ".jsonl", ".json"):
        return "sweep"
    if not path.exists():
        raise CpihError(f"{path}: no such file or directory")
    raise CpihError(f"{path}: expected a run or campaign directory or a sweep table "
                    f"(.csv, .jsonl)")


def run(args: argparse.Namespace) -> int:
    """Write the report; see the module docstring."""
    path = Path(args.path)
    try:
        kind = kind_of(path)
        if kind == "run":
            from orchestrator.report import write_report

            written = [write_report(path)]
        elif kind == "campaign":
            from orchestrator.report import write_campaign_report

            written = [write_campaign_report(path)]
        else:
            from cpih_net.sim.sweep_report import write_sweep_report

            out = Path(args.out) if args.out else path.with_name(f"{path.stem}-report")
            written = write_sweep_report(path, out)
    except (CpihError, OSError, ValueError, KeyError) as exc:
        print(f"cpih report: error: {exc}", file=sys.stderr)
        return 2
    for p in written:
        print(f"wrote {p}")
    return 0
