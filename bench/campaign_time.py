"""Where a campaign's time goes: the CPU seconds of each of its in-process runs.

::

    python bench/campaign_time.py --seed 2026 --runs 300 [--start 0] [--cap 60] [--jsonl OUT]

draws runs ``start .. start + runs - 1`` of campaign ``seed`` exactly as ``cpih campaign``
does (:func:`orchestrator.campaign.draw_scenario`), runs each alone in this process
(:func:`orchestrator.campaign.run_in_process`), and prints a table of CPU seconds by attacker
(the strategies that evaluate the receiver's rule against the others) and dimension, the
quantiles, the slowest runs, and the projection for 10,000 runs. A run still going after
``--cap`` seconds of wall time is stopped and counted at that time (``capped``).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator.campaign import draw_scenario, run_in_process, scenario_to_dict  # noqa: E402

EVALUATING = ("evaluating", "omniscient")


class _Capped(BaseException):
    """Not an ``Exception``: ``run_in_process`` turns those into a failed run, and a capped run
    would then be counted as finished (run 220 of seed 2026 was, at about 30 s)."""


def _alarm(*_args: Any) -> None:
    raise _Capped


def time_runs(seed: int, start: int, runs: int, cap: int) -> list[dict[str, Any]]:
    """One record per run: its CPU seconds and what it was."""
    signal.signal(signal.SIGALRM, _alarm)
    out = []
    for index in range(start, start + runs):
        scenario = draw_scenario(seed, index)
        data = scenario_to_dict(scenario)
        t0 = time.process_time()
        signal.alarm(cap)
        try:
            run_in_process(index, data)
            capped = False
        except _Capped:
            capped = True
        finally:
            signal.alarm(0)
        out.append({"index": index, "cpu": time.process_time() - t0, "capped": capped,
                    "dim": scenario.dim, "agents": scenario.agents, "rounds": scenario.rounds,
                    "rule": scenario.rule.name, "strategy": scenario.adversary.strategy,
                    "kind": scenario.imprecision.kind})
    return out


def report(rows: list[dict[str, Any]]) -> str:
    """The tables as Markdown."""
    groups: dict[tuple[bool, int], list[float]] = defaultdict(list)
    for r in rows:
        groups[(r["strategy"] in EVALUATING, r["dim"])].append(r["cpu"])
    total = sum(r["cpu"] for r in rows)
    lines = ["| runs | count | CPU s | per run | share |", "| --- | ---: | ---: | ---: | ---: |"]
    for (evaluating, dim), cpu in sorted(groups.items()):
        name = f"{'/'.join(EVALUATING) if evaluating else 'other strategies'}, d = {dim}"
        lines.append(f"| {name} | {len(cpu)} | {sum(cpu):.1f} | {sum(cpu) / len(cpu):.2f} | "
                     f"{sum(cpu) / total:.0%} |")
    cpu = sorted(r["cpu"] for r in rows)
    q = [cpu[min(len(cpu) - 1, int(p * len(cpu)))] for p in (0.5, 0.9, 0.99)]
    lines += ["", f"{len(rows)} runs, {total:.1f} CPU-s, {total / len(rows):.2f} s a run; "
              f"median {q[0]:.2f} s, 90th percentile {q[1]:.2f} s, 99th {q[2]:.2f} s; "
              f"{sum(r['capped'] for r in rows)} capped",
              f"10,000 runs: about {total / len(rows) * 10000 / 3600:.1f} CPU-hours", "",
              "slowest:"]
    for r in sorted(rows, key=lambda r: -r["cpu"])[:8]:
        lines.append(f"  run {r['index']}: {r['cpu']:.1f} s  d={r['dim']} {r['rule']} "
                     f"{r['strategy']} {r['kind']} {r['agents']} agents {r['rounds']} rounds")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--runs", type=int, default=300)
    parser.add_argument("--start", type=int, default=0)
    parser.add_argument("--cap", type=int, default=60, help="wall seconds per run at most")
    parser.add_argument("--jsonl", type=Path, help="also write one record per run here")
    args = parser.parse_args(argv)
    rows = time_runs(args.seed, args.start, args.runs, args.cap)
    if args.jsonl:
        args.jsonl.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    print(report(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
