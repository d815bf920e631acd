"""The edge profile of an agent process: resident memory and start-up time.

    python bench/edge.py [--rounds 300] [--repeats 5]

Two workloads, run back to back with standalone ``cpih agent`` processes (as a deployment starts
them: no zygote), six agents, signed, through one router on loopback:

* ``2D boxes (fast route)``: the paper's setting, CPIH among boxes of one size in 2D: the agent
  needs numpy, Zenoh, msgpack and the signatures, and never loads SciPy or matplotlib;
* ``3D balls (general route)``: CPIH among balls in 3D, which needs SciPy's HiGHS and qhull.

For each: resident memory per agent (mean and max of ``VmRSS`` sampled mid-run, and the peak
``VmHWM``), and whether SciPy and matplotlib were mapped into the agents. Start-up time is the
median wall time of importing what ``cpih agent`` imports, in a fresh interpreter, without and
with SciPy's modules (the same machine, interleaved). Also run by ``bench/runtime.py --edge``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from procs import descendants, maps_mention, measure, role_of

SCENARIOS = {
    "2D boxes (fast route)": """
name = "edge-2d"
seed = 1
rounds = {rounds}
agents = 6
dim = 2
[imprecision]
kind = "box"
size = 0.5
[rule]
name = "cpih"
[adversary]
count = 1
strategy = "equivocate"
""",
    "3D balls (general route)": """
name = "edge-3d"
seed = 1
rounds = {rounds}
agents = 8
dim = 3
[imprecision]
kind = "ball"
size = 0.5
[rule]
name = "cpih"
[adversary]
count = 1
strategy = "static"
""",
}

AGENT_IMPORTS = "import agents.cli, agents.behaviour, agents.runtime"
SCIPY_IMPORTS = "import scipy.optimize, scipy.spatial, scipy.linalg"


def startup_seconds(code: str, repeats: int) -> float:
    """Median wall time of ``python -c code`` in a fresh interpreter."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def agent_memory(scenario: str, rounds: int, work: Path) -> dict[str, object]:
    """Run ``scenario`` with standalone agents; sample them from /proc while it runs."""
    path = work / "scenario.toml"
    path.write_text(scenario.format(rounds=rounds))
    env = os.environ | {"CPIH_ZYGOTE": "0"}
    run = subprocess.Popen([sys.executable, "-m", "cpih_net.cli", "run", str(path), "--out",
                            str(work / "out")], env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    rss: list[float] = []
    peaks: dict[int, float] = {}
    scipy = matplotlib = False
    history = work / "out" / "history.jsonl"
    while run.poll() is None:
        done = sum(1 for _ in history.open()) - 1 if history.exists() else 0
        for pid in descendants(run.pid):
            if not (role_of(pid) or "").startswith("agent-"):
                continue
            measured = measure(pid)
            if measured is None:
                continue
            if done >= rounds // 3:  # mid-run: every module the step needs is loaded
                rss.append(measured[0])
                scipy |= maps_mention(pid, "/scipy/")
                matplotlib |= maps_mention(pid, "/matplotlib/")
            try:
                status = Path(f"/proc/{pid}/status").read_text()
                hwm = next(int(line.split()[1]) for line in status.splitlines()
                           if line.startswith("VmHWM"))
                peaks[pid] = hwm / 1024
            except (OSError, StopIteration, ValueError):
                pass
        time.sleep(0.2)
    return {"exit": run.returncode, "rss_mean": statistics.fmean(rss) if rss else float("nan"),
            "rss_max": max(rss, default=float("nan")),
            "peak": max(peaks.values(), default=float("nan")), "scipy": scipy,
            "matplotlib": matplotlib, "samples": len(rss)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--rounds", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    print(f"load {os.getloadavg()[0]:.1f} at the start")
    edge = startup_seconds(AGENT_IMPORTS, args.repeats)
    full = startup_seconds(f"{AGENT_IMPORTS}; {SCIPY_IMPORTS}", args.repeats)
    print(f"start-up (imports of cpih agent, median of {args.repeats}): {edge:.2f} s; with "
          f"SciPy's modules {full:.2f} s (ratio {edge / full:.2f})")
    print("| workload | exit | agent RSS mean (MB) | max (MB) | peak VmHWM (MB) | SciPy loaded "
          "| matplotlib loaded |")
    print("|---|---|---|---|---|---|---|")
    rows = {}
    for name, scenario in SCENARIOS.items():
        with tempfile.TemporaryDirectory(prefix="cpih-edge-") as tmp:
            row = agent_memory(scenario, args.rounds, Path(tmp))
        rows[name] = row
        print(f"| {name} | {row['exit']} | {row['rss_mean']:.1f} | {row['rss_max']:.1f} | "
              f"{row['peak']:.1f} | {'yes' if row['scipy'] else 'no'} | "
              f"{'yes' if row['matplotlib'] else 'no'} |")
    fast, general = rows.values()
    print(f"2D agent / 3D agent resident memory: {float(fast['rss_mean']) / float(general['rss_mean']):.2f}; "  # type: ignore[arg-type]
          f"load {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
