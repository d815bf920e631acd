"""Benchmark of the distributed runtime: round latency, messages/s, memory, start-up time.

For each size (default 6, 20 and 50 agent processes, complete graph, 2-D, loopback, client mode
through one Python router, signed messages) two runs are made back to back:

* ``cpih``: the scenario's CPIH rule with box imprecision (the real workload);
* ``floor``: the same processes, message pattern and barrier, with rule ``mean`` and no
  imprecision, so no geometry at all: what the protocol stack costs without the rule;
* ``zenoh``: the bare-Zenoh floor (``bench/zenoh_floor.py``): the same number of processes
  (router, collector, agents) putting payloads of the same sizes on the same per-receiver
  keys, a REPORT to the collector per round and one ``go`` put as the barrier, with no
  signing, encoding, checks, rule or asyncio: what the message pattern itself costs.

``vs zenoh`` is each run's median round over the ``zenoh`` run's at the same size, measured in
the same session (the issue's target for ``cpih``: within 1.5x).

Printed per run: round latency median and p95 (time between consecutive rounds closing at the
orchestrator), STATE+REPORT messages per second, mean and max resident memory per agent (sampled
mid-run), time from launch (router, orchestrator and agents) to the end of round 1, and lost
messages: reports the orchestrator never got plus STATE messages a normal agent did not hear
within the round (from the reports' ``heard`` lists), and the CPU time per round (``cpu_ms``,
from ``/proc`` between rounds R/5 and 4R/5: router, orchestrator, all agents, each split into
the main thread and Zenoh's threads, ``_zenoh``, where the sample callbacks run; not for the
``zenoh`` mode). Agents are forked from the zygote
(:mod:`orchestrator.zygote`), as ``cpih run`` does; ``CPIH_ZYGOTE=0`` starts them with
``subprocess``. Usage::

    python bench/runtime.py [--sizes 6 20 50] [--rounds 100]
    python bench/runtime.py --edge      # an agent's memory and start-up (bench/edge.py)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cpih_net.wire.messages import ORCHESTRATOR
from cpih_net.wire.signing import bundle_dir, write_bundles
from orchestrator.launcher import ProcessGroup, python_command, start_router

sys.path.insert(0, str(Path(__file__).resolve().parent))
import zenoh_floor  # bench/zenoh_floor.py, beside this file

TICKS = os.sysconf("SC_CLK_TCK")

SCENARIO = """
name = "bench-{mode}-{n}"
seed = 1
rounds = {rounds}
agents = {n}
dim = 2
[imprecision]
kind = "box"
size = {size}
[rule]
name = "{rule}"
[output]
plots = false
"""


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def cpu_seconds(pid: int) -> tuple[float, float]:
    """CPU seconds (user + system) of process ``pid`` so far: its main thread, and every
    other thread (Zenoh's runtime: ``rx``, ``tx``, ``acc``, ``app``, ``net``), from ``/proc``."""
    main = rest = 0.0
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return main, rest
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat", encoding="ascii", errors="replace") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        used = (int(fields[11]) + int(fields[12])) / TICKS
        if int(tid) == pid:
            main += used
        else:
            rest += used
    return main, rest


def cpu_window(pids: dict[str, list[int]]) -> dict[str, float]:
    """CPU seconds so far per role (``router``, ``orchestrator``, ``agents``: their sum), each
    split into the main (Python) thread and the other threads (``<role>_zenoh``)."""
    out: dict[str, float] = {}
    for role, group in pids.items():
        times = [cpu_seconds(pid) for pid in group]
        out[role] = sum(m for m, _ in times)
        out[f"{role}_zenoh"] = sum(r for _, r in times)
    return out


def one_run(n: int, rounds: int, mode: str, work: Path) -> dict[str, object]:
    if mode == "zenoh":
        row = zenoh_floor.one_run(n, rounds, work)
        return {"n": n, "mode": mode, "rounds": row["rounds"], "median_ms": row["median_ms"],
                "p95_ms": row["p95_ms"], "msgs_per_s": row["msgs_per_s"],
                "rss_mean_mb": float("nan"), "rss_max_mb": float("nan"),
                "first_round_s": float("nan"), "lost": row["lost"]}
    rule, size = ("cpih", 0.3) if mode == "cpih" else ("mean", 0.0)
    scenario = work / f"{mode}-{n}.toml"
    scenario.write_text(SCENARIO.format(mode=mode, n=n, rounds=rounds, rule=rule, size=size))
    keys, out = work / f"keys-{mode}-{n}", work / f"out-{mode}-{n}"
    write_bundles(keys, [*range(n), ORCHESTRATOR])
    run_id = f"bench-{mode}-{n}"
    launched = time.monotonic()
    first_round = None
    rss: list[float] = []
    # CPU per round of each role, from round ``lo`` to round ``hi`` (start-up and the end left
    # out): what the machine spends, beside the wall time
    lo, hi = max(1, rounds // 5), max(2, rounds - rounds // 5)
    marks: dict[int, dict[str, float]] = {}
    with ProcessGroup(label=run_id) as group:
        group.warm_up()  # the zygote starts importing now, alongside the router and the orchestrator
        router, endpoint = start_router(group)
        common = [str(scenario), "--run-id", run_id, "--connect", endpoint,
                  "--round-timeout", "30", "--join-timeout", "120"]
        orch = group.start("orchestrator", python_command(
            "-m", "cpih_net.cli", "orchestrate", *common, "--out", str(out), "--progress",
            "--keys", str(bundle_dir(keys, ORCHESTRATOR))),
            stdout=subprocess.PIPE, log_path=work / f"orch-{mode}-{n}.log")
        agents = [group.start(f"agent-{i}", python_command(
            "-m", "cpih_net.cli", "agent", "--id", str(i), *common,
            "--keys", str(bundle_dir(keys, i))),
            log_path=work / f"agent-{mode}-{n}-{i}.log", preloaded=True) for i in range(n)]
        pids = {"router": [router.pid], "orchestrator": [orch.pid],
                "agents": [a.pid for a in agents]}
        assert orch.process.stdout is not None
        for raw in orch.process.stdout:
            event = json.loads(raw)
            if event.get("event") == "round":
                if event["round"] in (lo, hi):
                    marks[event["round"]] = cpu_window(pids)
                if event["round"] == 1:
                    first_round = time.monotonic() - launched
                if event["round"] == max(1, rounds // 2):
                    rss = [m for m in (rss_mb(a.pid) for a in agents) if m is not None]
        orch.process.wait()
    runtime = json.loads((out / "summary.json").read_text())["runtime"]
    median = runtime["round_seconds_median"]
    messages = n * (n - 1) + n  # STATE per ordered pair + one REPORT per agent, per round
    cpu = {role: 1000 * (marks[hi][role] - marks[lo][role]) / (hi - lo)
           for role in marks.get(lo, {})} if len(marks) == 2 else {}
    return {
        "n": n, "mode": mode, "rounds": runtime["rounds_completed"],
        "median_ms": 1000 * median, "p95_ms": 1000 * runtime["round_seconds_p95"],
        "msgs_per_s": messages / median,
        "rss_mean_mb": statistics.mean(rss) if rss else float("nan"),
        "rss_max_mb": max(rss) if rss else float("nan"),
        "first_round_s": first_round,
        # lost: reports the orchestrator never got, plus STATE messages a normal agent did not
        # hear in time (from the reports' ``heard`` lists)
        "lost": len(runtime["lost_reports"]) + int(runtime.get("unheard_states", 0)),
        # CPU ms per round (rounds lo .. hi): router, orchestrator, all agents (main thread,
        # and ``_zenoh``: Zenoh's threads, where the sample callbacks run), and the total
        "cpu_ms": {**{k: round(v, 2) for k, v in cpu.items()},
                   "total": round(sum(cpu.values()), 2)} if cpu else {},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[6, 20, 50])
    parser.add_argument("--rounds", type=int, default=100)
    parser.add_argument("--modes", nargs="+", default=["zenoh", "floor", "cpih"],
                        choices=["zenoh", "floor", "cpih"])
    parser.add_argument("--edge", action="store_true",
                        help="instead: the edge profile of an agent (memory, start-up; "
                             "bench/edge.py)")
    args = parser.parse_args()
    if args.edge:
        import edge

        edge.main([])
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            for mode in args.modes:
                rows.append(one_run(n, args.rounds, mode, Path(tmp)))
                print(json.dumps(rows[-1]), flush=True)
    print()
    print("| agents | run | rounds | median ms | p95 ms | msgs/s | RSS/agent MB (max) | "
          "launch to round 1 s | lost | vs floor | vs zenoh | CPU ms/round |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    floor = {r["n"]: r["median_ms"] for r in rows if r["mode"] == "floor"}
    bare = {r["n"]: r["median_ms"] for r in rows if r["mode"] == "zenoh"}

    def over(base: dict[object, object], r: dict[str, object]) -> str:
        if r["n"] not in base:
            return "-"
        return f"{r['median_ms'] / base[r['n']]:.2f}"  # type: ignore[operator]

    def cpu_cell(r: dict[str, object]) -> str:
        cpu = r.get("cpu_ms") or {}
        assert isinstance(cpu, dict)
        if not cpu:
            return "-"
        agents = cpu["agents"] + cpu["agents_zenoh"]
        return (f"{cpu['total']:.0f} (agents {agents:.0f}, orchestrator "
                f"{cpu['orchestrator'] + cpu['orchestrator_zenoh']:.1f}, router "
                f"{cpu['router'] + cpu['router_zenoh']:.1f})")

    for r in rows:
        print(f"| {r['n']} | {r['mode']} | {r['rounds']} | {r['median_ms']:.1f} | "
              f"{r['p95_ms']:.1f} | {r['msgs_per_s']:.0f} | {r['rss_mean_mb']:.0f} "
              f"({r['rss_max_mb']:.0f}) | {r['first_round_s']:.2f} | {r['lost']} | "
              f"{over(floor, r)} | {over(bare, r)} | {cpu_cell(r)} |")


if __name__ == "__main__":
    main()
