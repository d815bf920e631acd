"""Sweep throughput: many small scenarios on every core, and what 10,000 of them would take.

Run from the repository root::

    python bench/sweep.py                 # 1,000 runs (about 2 minutes on two idle cores)
    python bench/sweep.py --seeds 1250    # the issue's 10,000 runs in full

The base is ``examples/sweeps/paper-base.toml`` (2D, box imprecision 1, CPIH, one static
Byzantine agent) for 50 rounds, over ``agents = 6, 8, ..., 20`` times ``--seeds`` seeds, through
:func:`cpih_net.sim.sweep.run_sweep` (the code behind ``cpih sweep``) with ``--jobs`` workers.
Printed: wall time, the CPU time of this process and its workers (``getrusage``), CPU per
run, and the wall time 10,000 such runs would take on ``--jobs`` otherwise idle cores
(CPU per run times 10,000 over the workers; target under 10 minutes). On a shared machine
the wall time follows the load; the CPU time much less. The same command line::

    cpih sweep examples/sweeps/paper-base.toml --rounds 50 \\
        --grid agents=6,8,10,12,14,16,18,20 --seeds 0:1250 --out sweep.csv
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

from cpih_net.sim.scenario import load_scenario, with_overrides
from cpih_net.sim.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=125, help="seeds per agent count")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--rounds", type=int, default=50)
    args = parser.parse_args(argv)
    base = with_overrides(load_scenario(ROOT / "examples" / "sweeps" / "paper-base.toml"),
                          [("rounds", args.rounds)])
    grid = {"agents": list(range(6, 21, 2))}
    print("load average " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))
    cpu, wall = _cpu(), time.perf_counter()
    rows = run_sweep(base, grid, range(args.seeds), jobs=args.jobs, progress=False)
    wall, cpu = time.perf_counter() - wall, _cpu() - cpu
    errors = sum(r["verdict"] == "error" for r in rows)
    per_run = cpu / max(len(rows), 1)
    projected = per_run * 10_000 / args.jobs
    print("| runs | jobs | wall s | CPU s | CPU ms/run | 10,000 runs, idle cores | errors |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    print(f"| {len(rows)} | {args.jobs} | {wall:.1f} | {cpu:.1f} | {1000 * per_run:.1f} | "
          f"{projected / 60:.1f} min ({'met' if projected < 600 else 'MISSED'}: < 10 min) | "
          f"{errors} |")
    print("load average " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))
    return 0 if errors == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
