"""A long run over Zenoh with random faults throughout: is anything growing?

    python bench/soak.py --rounds 10000 --faults 300 --out /tmp/soak

starts ``cpih run`` on a paper-sized scenario with ``--faults`` random faults spread over the run
(crash, pause, slow, drop, delay, duplicate, reorder, corrupt, partition), samples every process
of the run once a second from ``/proc`` (resident memory, open file descriptors, threads) and,
at the end, prints one row per process role: the first and last sample after the warm-up, the
growth per 1,000 rounds (least squares over the samples after the warm-up) and the spread of
file descriptors and threads. ``OUT/memory.csv`` holds every sample and ``OUT/memory.png`` draws
resident memory against rounds. Exit code 0 when nothing grows (memory growth below
``--max-growth`` MB per 1,000 rounds for every process, file descriptors and threads back at
their level), 1 otherwise, 2 when the run itself failed.

A restarted agent (crash fault) is a new process: its samples are kept under the same role, and
its memory is judged from its own start.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import textwrap
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from procs import descendants, measure, role_of

SCENARIO = """\
name = "soak"
seed = {seed}
rounds = {rounds}
agents = {agents}
dim = 2

[imprecision]
kind = "box"
size = 0.5

[rule]
name = "cpih"

[adversary]
count = 1
strategy = "equivocate"

[checks]
max_final_diameter = 1000.0

[inject.random]
count = {faults}
max_span = 5
p = 0.3
"""


@dataclass(frozen=True)
class Sample:
    seconds: float
    rounds: int
    pid: int
    role: str
    rss_mb: float
    fds: int
    threads: int


def _rounds_done(history: Path) -> int:
    try:
        with history.open("rb") as fh:
            return max(sum(1 for _ in fh) - 1, 0)  # the first line is the header
    except OSError:
        return 0


def soak(args: argparse.Namespace) -> tuple[int, list[Sample]]:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = out / "soak.toml"
    scenario.write_text(SCENARIO.format(seed=args.seed, rounds=args.rounds, agents=args.agents,
                                        faults=args.faults))
    run_dir = out / "run"
    cmd = [sys.executable, "-m", "cpih_net.cli", "run", str(scenario), "--out", str(run_dir)]
    started = time.monotonic()
    process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    samples: list[Sample] = []
    while process.poll() is None:
        rounds = _rounds_done(run_dir / "history.jsonl")
        now = time.monotonic() - started
        for pid in descendants(process.pid):
            role = role_of(pid)
            if role is None or role == "zygote":
                continue
            measured = measure(pid)
            if measured is not None:
                samples.append(Sample(now, rounds, pid, role, *measured))
        time.sleep(args.every)
    stderr = process.stderr.read().decode(errors="replace") if process.stderr else ""
    if process.returncode not in (0, 1):
        print(f"cpih run ended with exit code {process.returncode}:\n{stderr[-3000:]}",
              file=sys.stderr)
    return int(process.returncode), samples


def judge(samples: list[Sample], rounds: int, warmup: float,
          max_growth: float) -> tuple[list[list[str]], bool]:
    rows: list[list[str]] = []
    flat = True
    by_role: dict[str, list[Sample]] = defaultdict(list)
    for sample in samples:
        by_role[sample.role].append(sample)
    for role in sorted(by_role, key=lambda r: (r.startswith("agent"), r)):
        series = by_role[role]
        # judge each process (pid) from its own warm-up on; take the longest-lived one
        by_pid: dict[int, list[Sample]] = defaultdict(list)
        for s in series:
            by_pid[s.pid].append(s)
        longest = max(by_pid.values(), key=lambda v: v[-1].rounds - v[0].rounds)
        start = longest[0].rounds + warmup * (longest[-1].rounds - longest[0].rounds)
        steady = [s for s in longest if s.rounds >= start]
        if len(steady) < 3 or steady[-1].rounds == steady[0].rounds:
            rows.append([role, str(len(by_pid)), "—", "—", "—", "—", "—"])
            continue
        r = np.array([s.rounds for s in steady], dtype=float)
        m = np.array([s.rss_mb for s in steady])
        slope = float(np.polyfit(r, m, 1)[0]) * 1000  # MB per 1,000 rounds
        fds = [s.fds for s in steady]
        threads = [s.threads for s in steady]
        # a leak ends above anything seen in the first half (Zenoh's thread pools come and go:
        # the router runs 8 to 10 threads, 11 while every agent disconnects at the end)
        early = steady[:len(steady) // 2]
        grows = (slope > max_growth or fds[-1] > max(s.fds for s in early) + 2
                 or threads[-1] > max(s.threads for s in early) + 2)
        flat &= not grows
        rows.append([role, str(len(by_pid)), f"{m[0]:.1f}", f"{m[-1]:.1f}", f"{slope:+.3f}",
                     f"{min(fds)}–{max(fds)} (last {fds[-1]})",
                     f"{min(threads)}–{max(threads)} (last {threads[-1]})"])
    return rows, flat


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |"  # noqa: E731
    return "\n".join([line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|",
                      *map(line, rows)])


def _plot(samples: list[Sample], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    by_pid: dict[tuple[str, int], list[Sample]] = defaultdict(list)
    for s in samples:
        by_pid[(s.role, s.pid)].append(s)
    for (role, _), series in sorted(by_pid.items()):
        ax.plot([s.rounds for s in series], [s.rss_mb for s in series], lw=1,
                label=role if role in ("router", "orchestrator", "agent-0") else None)
    ax.set_xlabel("rounds")
    ax.set_ylabel("resident memory (MB)")
    ax.set_title("soak: resident memory of every process against rounds")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=textwrap.dedent(__doc__ or ""),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=10_000)
    parser.add_argument("--agents", type=int, default=6)
    parser.add_argument("--faults", type=int, default=300, help="random faults over the run")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--every", type=float, default=1.0, help="seconds between samples")
    parser.add_argument("--warmup", type=float, default=0.1,
                        help="fraction of a process's rounds before it is judged")
    parser.add_argument("--max-growth", type=float, default=1.0,
                        help="allowed memory growth, MB per 1,000 rounds")
    parser.add_argument("--out", default="soak-out")
    parser.add_argument("--rejudge", metavar="CSV", default=None,
                        help="judge the samples of an earlier soak's memory.csv; run nothing")
    args = parser.parse_args(argv)
    if args.rejudge is not None:
        with open(args.rejudge, newline="") as fh:
            old = [Sample(float(r["seconds"]), int(r["rounds"]), int(r["pid"]), r["role"],
                          float(r["rss_mb"]), int(r["fds"]), int(r["threads"]))
                   for r in csv.DictReader(fh)]
        rows, flat = judge(old, args.rounds, args.warmup, args.max_growth)
        print(_table(rows, ["process", "pids", "RSS after warm-up (MB)", "RSS at end (MB)",
                            "growth (MB / 1k rounds)", "open fds", "threads"]))
        print("memory flat" if flat else "SOMETHING GROWS")
        return 0 if flat else 1
    t0 = time.monotonic()
    code, samples = soak(args)
    elapsed = time.monotonic() - t0
    out = Path(args.out)
    with (out / "memory.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["seconds", "rounds", "pid", "role", "rss_mb", "fds", "threads"])
        for s in samples:
            writer.writerow([f"{s.seconds:.2f}", s.rounds, s.pid, s.role, f"{s.rss_mb:.2f}",
                             s.fds, s.threads])
    if samples:
        _plot(samples, out / "memory.png")
    summary_path = out / "run" / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    runtime = summary.get("runtime", {})
    print(f"soak: {args.rounds} rounds, {args.agents} agents, {args.faults} random faults, "
          f"{elapsed:.0f} s, exit {code}, verdict {summary.get('verdict', '—')}, "
          f"rounds completed {runtime.get('rounds_completed', '—')}, "
          f"lost reports {len(runtime.get('lost_reports', [])) if runtime else '—'}, "
          f"load {os.getloadavg()[0]:.1f}")
    rows, flat = judge(samples, args.rounds, args.warmup, args.max_growth)
    print(_table(rows, ["process", "pids", "RSS after warm-up (MB)", "RSS at end (MB)",
                        "growth (MB / 1k rounds)", "open fds", "threads"]))
    print("memory flat" if flat else "SOMETHING GROWS")
    if code not in (0, 1):
        return 2
    return 0 if flat else 1


if __name__ == "__main__":
    sys.exit(main())
