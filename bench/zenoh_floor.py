"""The bare cost of the runtime's message pattern: plain Zenoh processes, no protocol.

The same processes as ``cpih run`` (one Python router, one collector in the orchestrator's
place, ``N`` agent processes, all clients over loopback) exchange the same messages with the
same sizes, and nothing else:

* round ``r`` opens when the collector puts one ``go`` message (the minimal barrier: the
  runtime's leader token plays this part);
* every agent then puts one STATE-sized payload per other agent, on its own per-receiver key
  (``floor/<run>/state/<i>/<k>``, one declared publisher per receiver, congestion control
  BLOCK, as the runtime does), and waits until it holds the round's payload of every other
  agent;
* it then puts one REPORT-sized payload to the collector, which closes the round once it holds
  all ``N``.

No signing, no encoding, no checks, no rule, no asyncio: the payload sizes are those of a real
sealed STATE and REPORT of the run (``cpih_net.wire``), measured once at start-up. The round
time is the time between consecutive rounds closing at the collector, like the runtime's
``round_seconds_median``. ``lost`` counts STATE payloads an agent did not get within the
deadline plus reports the collector never got.

Usage::

    python bench/zenoh_floor.py --agents 20 --rounds 100     # one run, one JSON line

``bench/runtime.py`` runs it in the same session as ``cpih run`` (mode ``zenoh``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import statistics
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

HEADER = struct.Struct("<IHH")  # round, sender, heard (agents) / unused
ROOT = Path(__file__).resolve().parents[1]


def payload_sizes(run_id: str, n: int, dim: int = 2) -> tuple[int, int]:
    """The byte sizes of a sealed STATE and REPORT message of an ``n``-agent run."""
    from cpih_net.wire.links import LinkKeys
    from cpih_net.wire.messages import ORCHESTRATOR, ReportMessage, StateMessage
    from cpih_net.wire.signing import KeyRing, Signer, seal, seal_round

    me = max(n - 1, 0)
    signer = Signer.generate(me)
    others = [k for k in range(max(n, 2)) if k != me]
    ring = KeyRing({p: Signer.generate(p).public_bytes() for p in (*others, ORCHESTRATOR)}
                   | {me: signer.public_bytes()})
    links = LinkKeys(run_id, signer, ring)  # STATE and REPORT carry per-link tags (v4)
    value = tuple(12.345678901234567 + k for k in range(dim))
    # a whole round (v5): receiver 0's envelope carries the longest Merkle path
    state = seal_round([StateMessage(run_id, 50, sender=me, receiver=k, value=value)
                        for k in others], signer, links)[others[0]]
    report = seal(ReportMessage(run_id, 50, sender=me, receiver=ORCHESTRATOR, state=value,
                                heard=tuple(range(n - 1))), signer, links)
    return len(state), len(report)


def _session(endpoint: str) -> Any:
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def _payload(size: int, round_: int, sender: int, heard: int = 0) -> bytes:
    head = HEADER.pack(round_, sender, heard)
    return head + bytes(max(size - len(head), 0))


def agent(args: argparse.Namespace) -> int:
    import zenoh

    n, me, base = args.agents, args.id, f"floor/{args.run}"
    session = _session(args.endpoint)
    go: queue.Queue[int] = queue.Queue()
    lock = threading.Condition()
    got: dict[int, set[int]] = {}

    def on_state(sample: Any) -> None:
        r, sender, _ = HEADER.unpack_from(bytes(sample.payload))
        with lock:
            got.setdefault(r, set()).add(sender)
            lock.notify_all()

    def on_go(sample: Any) -> None:
        go.put(HEADER.unpack_from(bytes(sample.payload))[0])

    lost = 0
    try:
        subs = [session.declare_subscriber(f"{base}/state/*/{me}", on_state),
                session.declare_subscriber(f"{base}/go", on_go)]
        pubs = {k: session.declare_publisher(
            f"{base}/state/{me}/{k}", congestion_control=zenoh.CongestionControl.BLOCK)
            for k in range(n) if k != me}
        reporter = session.declare_publisher(f"{base}/report/{me}",
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        # the collector may subscribe after our first hello: repeat it until round 1 opens
        opened = 0
        joined_by = time.monotonic() + args.join_timeout
        while not opened and time.monotonic() < joined_by:
            session.put(f"{base}/hello/{me}", b"")
            with contextlib.suppress(queue.Empty):
                opened = go.get(timeout=0.25)
        if not opened:
            return 2
        for r in range(1, args.rounds + 1):
            while opened < r:
                opened = go.get(timeout=args.timeout)
            for pub in pubs.values():
                pub.put(_payload(args.state_bytes, r, me))
            deadline = time.monotonic() + args.timeout
            with lock:
                while len(got.get(r, ())) < n - 1 and time.monotonic() < deadline:
                    lock.wait(max(deadline - time.monotonic(), 0.0))
                heard = len(got.pop(r, ()))
            lost += n - 1 - heard
            reporter.put(_payload(args.report_bytes, r, me, heard))
        while opened <= args.rounds:  # released after the last round
            opened = go.get(timeout=args.timeout)
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    return 0 if lost == 0 else 1


def collector(args: argparse.Namespace) -> int:
    n, base = args.agents, f"floor/{args.run}"
    session = _session(args.endpoint)
    lock = threading.Condition()
    hello: set[int] = set()
    reports: dict[int, list[int]] = {}

    def on_hello(sample: Any) -> None:
        with lock:
            hello.add(int(str(sample.key_expr).rsplit("/", 1)[1]))
            lock.notify_all()

    def on_report(sample: Any) -> None:
        r, _sender, heard = HEADER.unpack_from(bytes(sample.payload))
        with lock:
            reports.setdefault(r, []).append(heard)
            lock.notify_all()

    closed: list[float] = []
    lost_reports = unheard = 0
    try:
        subs = [session.declare_subscriber(f"{base}/hello/*", on_hello),
                session.declare_subscriber(f"{base}/report/*", on_report)]
        go = session.declare_publisher(f"{base}/go")
        with lock:
            lock.wait_for(lambda: len(hello) == n, timeout=args.join_timeout)
            joined = len(hello)
        if joined < n:
            print(json.dumps({"n": n, "mode": "zenoh", "error": f"only {joined} joined"}),
                  flush=True)
            return 2
        started = time.monotonic()
        for r in range(1, args.rounds + 1):
            go.put(_payload(HEADER.size, r, 0))
            deadline = time.monotonic() + args.timeout
            with lock:
                while len(reports.get(r, ())) < n and time.monotonic() < deadline:
                    lock.wait(max(deadline - time.monotonic(), 0.0))
                got = reports.pop(r, [])
            closed.append(time.monotonic())
            lost_reports += n - len(got)
            unheard += sum(n - 1 - h for h in got)
        go.put(_payload(HEADER.size, args.rounds + 1, 0))
        time.sleep(0.2)  # let the release reach every agent before the session closes
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    gaps = [b - a for a, b in zip([started, *closed[:-1]], closed, strict=True)]
    gaps = gaps[1:] or gaps  # round 1 includes the first puts' route set-up
    ordered = sorted(gaps)
    print(json.dumps({
        "n": n, "mode": "zenoh", "rounds": len(closed),
        "median_ms": 1000 * statistics.median(gaps),
        "p95_ms": 1000 * ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))],
        "lost": lost_reports + unheard, "joined": len(hello),
    }), flush=True)
    return 0


def one_run(n: int, rounds: int, work: Path | None = None) -> dict[str, Any]:
    """One floor run of ``n`` agents: router, collector and agents as separate processes."""
    from orchestrator.launcher import ProcessGroup, start_router

    run_id = f"floor-{n}-{time.monotonic_ns()}"
    state_bytes, report_bytes = payload_sizes(run_id, n)
    launched = time.monotonic()
    with ProcessGroup(label=run_id) as group:
        _, endpoint = start_router(group)
        common = [str(Path(__file__).resolve()), "--agents", str(n), "--rounds", str(rounds),
                  "--endpoint", endpoint, "--run", run_id, "--state-bytes", str(state_bytes),
                  "--report-bytes", str(report_bytes)]
        coll = group.start("collector", [sys.executable, *common, "--role", "collector"],
                           stdout=subprocess.PIPE,
                           log_path=None if work is None else work / f"floor-coll-{n}.log")
        agents = [group.start(f"floor-agent-{i}",
                              [sys.executable, *common, "--role", "agent", "--id", str(i)],
                              log_path=None if work is None else work / f"floor-{n}-{i}.log")
                  for i in range(n)]
        assert coll.process.stdout is not None
        out = coll.process.stdout.read().decode()
        coll.process.wait()
        codes = [a.process.wait(60) for a in agents]
    row: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    if "error" in row:
        raise RuntimeError(f"zenoh floor, {n} agents: {row['error']}")
    messages = n * (n - 1) + n
    row.update(msgs_per_s=messages / (row["median_ms"] / 1000), state_bytes=state_bytes,
               report_bytes=report_bytes, agents_failed=sum(c != 0 for c in codes),
               wall_s=time.monotonic() - launched)
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=100)
    parser.add_argument("--role", choices=["run", "agent", "collector"], default="run")
    parser.add_argument("--id", type=int, default=0)
    parser.add_argument("--endpoint", default="")
    parser.add_argument("--run", default="floor")
    parser.add_argument("--state-bytes", type=int, default=108)
    parser.add_argument("--report-bytes", type=int, default=160)
    parser.add_argument("--timeout", type=float, default=30.0, help="per-round deadline, s")
    parser.add_argument("--join-timeout", type=float, default=120.0)
    args = parser.parse_args(argv)
    if args.role == "agent":
        return agent(args)
    if args.role == "collector":
        return collector(args)
    sys.path.insert(0, str(ROOT))
    print(json.dumps(one_run(args.agents, args.rounds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
