"""Benchmark: round time with and without a flood on one agent's inbox, in the same run.

One signed run (6 agent processes by default, CPIH rule, complete graph, loopback, a plain
router *without* access control, so that a keyless client can connect at all). After
``--quiet-rounds`` rounds a rogue client starts putting junk as fast as it can, from one
thread, on every key of agent 0's inbox and on the control keys: well-formed STATE messages of
rounds far ahead with random signatures, random bytes, oversized payloads, and forged
``open`` messages. Printed: the flood's rate, the round-time median / p95 / max of the rounds
before and during the flood (from the orchestrator's progress lines), the verdict, and what
agent 0 rejected. Usage::

    python bench/flood.py [--agents 6] [--rounds 200] [--quiet-rounds 100]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import zenoh

from cpih_net.net.config import SessionSettings, open_session
from cpih_net.wire.keys import control_key, state_key
from cpih_net.wire.messages import ORCHESTRATOR, PROTOCOL_VERSION
from cpih_net.wire.signing import bundle_dir, write_bundles
from orchestrator.launcher import ProcessGroup, python_command, start_router

SCENARIO = """
name = "bench-flood"
seed = 1
rounds = {rounds}
agents = {n}
dim = 2
[imprecision]
kind = "box"
size = 0.3
[rule]
name = "cpih"
[output]
plots = false
"""


def flood(session: zenoh.Session, run_id: str, n: int, stop: threading.Event,
          sent: list[int]) -> None:
    """Junk on agent 0's inbox and the control keys until ``stop`` is set."""
    keys = [state_key(run_id, j, 0) for j in range(1, n)]
    pubs = {k: session.declare_publisher(k) for k in
            [*keys, control_key(run_id, ORCHESTRATOR), control_key(run_id, 1)]}
    control = [control_key(run_id, ORCHESTRATOR), control_key(run_id, 1)]
    k = 0
    while not stop.is_set():
        k += 1
        key = keys[k % len(keys)]
        inner = msgpack.packb([PROTOCOL_VERSION, 1, run_id, 10**6 + k, 1 + k % (n - 1), 0, [0.0, 0.0]])
        pubs[key].put(msgpack.packb([inner, os.urandom(64)]))
        pubs[key].put(os.urandom(40))
        pubs[key].put(b"\x00" * 70_000)
        inner = msgpack.packb([PROTOCOL_VERSION, 3, run_id, 10**6 + k, -1, -1, {"op": "open"}])
        pubs[control[k % 2]].put(msgpack.packb([inner, os.urandom(64)]))
        sent[0] += 4
    for pub in pubs.values():
        pub.undeclare()


def stats(values: list[float]) -> str:
    if not values:
        return "-"
    ordered = sorted(values)
    p95 = ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))]
    return (f"{1000 * statistics.median(values):.1f} / {1000 * p95:.1f} / "
            f"{1000 * max(values):.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=200)
    parser.add_argument("--quiet-rounds", type=int, default=100)
    parser.add_argument("--round-timeout", type=float, default=10.0)
    args = parser.parse_args()
    n, rounds = args.agents, args.rounds
    with tempfile.TemporaryDirectory() as tmp, ProcessGroup(label="bench-flood") as group:
        work = Path(tmp)
        scenario = work / "s.toml"
        scenario.write_text(SCENARIO.format(rounds=rounds, n=n))
        keys, out = work / "keys", work / "out"
        write_bundles(keys, [*range(n), ORCHESTRATOR])
        run_id = "bench-flood"
        group.warm_up()
        _, endpoint = start_router(group)
        common = [str(scenario), "--run-id", run_id, "--connect", endpoint,
                  "--round-timeout", str(args.round_timeout), "--join-timeout", "120"]
        orch = group.start("orchestrator", python_command(
            "-m", "cpih_net.cli", "orchestrate", *common, "--out", str(out), "--progress",
            "--keys", str(bundle_dir(keys, ORCHESTRATOR))),
            stdout=subprocess.PIPE, log_path=work / "orch.log")
        for i in range(n):
            group.start(f"agent-{i}", python_command(
                "-m", "cpih_net.cli", "agent", "--id", str(i), *common,
            "--keys", str(bundle_dir(keys, i))),
                log_path=work / f"agent-{i}.log", preloaded=True)
        rogue = open_session(SessionSettings(connect=(endpoint,)))
        stop, sent = threading.Event(), [0]
        flooder = threading.Thread(target=flood, args=(rogue, run_id, n, stop, sent),
                                   daemon=True)
        closed: list[float] = []
        flood_started = flood_stopped = 0.0
        try:
            assert orch.process.stdout is not None
            for raw in orch.process.stdout:
                event = json.loads(raw)
                if event.get("event") == "round":
                    closed.append(time.monotonic())
                    if event["round"] == args.quiet_rounds:
                        flood_started = time.monotonic()
                        flooder.start()
                elif event.get("event") == "done":
                    break
            orch.process.wait()
        finally:
            stop.set()
            if flooder.is_alive():
                flooder.join(30)
            flood_stopped = time.monotonic()
            rogue.close()
        summary = json.loads((out / "summary.json").read_text())
        durations = [b - a for a, b in itertools.pairwise(closed)]
        quiet = durations[: args.quiet_rounds - 1]
        flooded = durations[args.quiet_rounds:]
        rate = sent[0] / max(flood_stopped - flood_started, 1e-9) if flood_started else 0.0
        rejected = summary["runtime"]["rejected_by_agents"].get("0", {})
    print(f"load: {os.getloadavg()}")
    print(f"flood: {sent[0]} messages at {rate:.0f}/s from one client thread")
    print("| rounds | median / p95 / max ms |")
    print("| --- | --- |")
    print(f"| 2 .. {args.quiet_rounds} (no flood) | {stats(quiet)} |")
    print(f"| {args.quiet_rounds + 2} .. {rounds} (flood) | {stats(flooded)} |")
    print(f"verdict: {summary['verdict']}; rounds completed "
          f"{summary['runtime']['rounds_completed']}; lost reports "
          f"{len(summary['runtime']['lost_reports'])}; unheard states "
          f"{summary['runtime']['unheard_states']}; round timeout {args.round_timeout} s")
    print(f"agent 0 rejected: {json.dumps(rejected, sort_keys=True)}")
    print(f"orchestrator saw unsigned control: {summary['runtime']['unsigned_control']}")


if __name__ == "__main__":
    main()
