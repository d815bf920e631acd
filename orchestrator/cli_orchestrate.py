"""``cpih orchestrate``: the orchestrator process of a distributed run.

It knows the scenario, waits for every agent to join, opens the first round, collects every
normal agent's true state each round, runs the simulator's safety and agreement checks online
(:class:`cpih_net.sim.checks.RunMonitor`) and writes the results directory in the same format as
``cpih simulate`` (``summary.json`` with an extra ``runtime`` section, ``trajectories.csv``,
plots).

With ``--progress`` it prints one JSON object per line on stdout: ``{"event": "joined", ...}``,
``{"event": "round", "round": r, "rounds": R, ...}`` and ``{"event": "done", "verdict": ...}``;
``cpih run`` draws its progress bar from them.

Exit codes: 0 the properties held, 1 a property was violated, 2 the run could not be judged
(agents missing, reports lost, aborted, a Byzantine agent's strategy plug-in failed (its
failure notice, :mod:`cpih_net.wire.failure`, stops the run at once), bad arguments, no
router).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import signal
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cpih_net.errors import CpihError

__all__ = ["configure", "run"]

log = logging.getLogger("cpih.orchestrator")

EXIT = {"pass": 0, "fail": 1, "unknown": 2}


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare ``cpih orchestrate``'s arguments."""
    from cpih_net.net.options import add_run_options

    add_run_options(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="results directory")
    parser.add_argument("--progress", action="store_true",
                        help="print JSON progress lines on stdout")
    parser.add_argument("--init-keys", action="store_true",
                        help="only write one key bundle per participant under --keys "
                             "(DIR/<participant>/: its private key and public.json) and exit")
    parser.add_argument("--key-owner", metavar="UID[:GID]",
                        help="with --init-keys: give the bundles to this user")
    parser.add_argument("--resume", action="store_true",
                        help="restarted after a crash: continue the run recorded in "
                             "OUT/history.jsonl (the agents kept running)")


def _emit(enabled: bool, **event: Any) -> None:
    if enabled:
        print(json.dumps(event), flush=True)


async def _main(args: argparse.Namespace) -> int:
    from cpih_net.errors import ProtocolError
    from cpih_net.net.bridge import threadsafe_callback
    from cpih_net.net.config import open_session
    from cpih_net.net.options import scenario_overrides, session_settings
    from cpih_net.sim.checks import RunMonitor
    from cpih_net.sim.engine import initial_states, resilience_for
    from cpih_net.sim.network import make_network
    from cpih_net.sim.results import (
        SimulationResult,
        summary_dict,
        write_outputs,
        write_summary,
    )
    from cpih_net.sim.scenario import load_scenario
    from cpih_net.wire.failure import FailureNotice, failure_pattern
    from cpih_net.wire.messages import ORCHESTRATOR, check_run_id
    from cpih_net.wire.signing import KeyRing, Signer, check_bundle, write_bundles
    from orchestrator.history import JsonlWriter, read_history
    from orchestrator.supervisor import RoundRecord, SupervisorPlan, supervise

    scenario = load_scenario(args.scenario, scenario_overrides(args))
    run_id = check_run_id(args.run_id)
    if args.init_keys:
        if args.keys is None:
            raise CpihError("--init-keys needs --keys DIR")
        owner = None
        if args.key_owner:
            uid, _, gid = args.key_owner.partition(":")
            if not uid.isdigit() or (gid and not gid.isdigit()):
                raise CpihError(f"--key-owner must be UID[:GID], got {args.key_owner!r}")
            owner = (int(uid), int(gid or uid))
        write_bundles(args.keys, [*range(scenario.agents), ORCHESTRATOR], owner=owner)
        return 0
    signed = not args.unsigned
    if signed and args.keys is None:
        raise CpihError("give --keys DIR (or --unsigned for an unsigned run)")
    if signed:
        check_bundle(args.keys, ORCHESTRATOR)  # its own private key only
    keyring = KeyRing.load(args.keys) if signed else None
    signer = Signer.load(args.keys, ORCHESTRATOR) if signed else None
    n, d, rounds = scenario.agents, scenario.dim, scenario.rounds
    x0 = initial_states(scenario)
    network = make_network(scenario.network, n, x0, scenario.seed)
    byzantine = scenario.byzantine_ids
    normal = [i for i in range(n) if i not in set(byzantine)]
    resilience = resilience_for(scenario, network)
    monitor = RunMonitor(x0[normal], safety_tol=scenario.checks.safety_tol,
                         max_final_diameter=scenario.checks.max_final_diameter)
    history = np.empty((rounds + 1, n, d))
    history[0] = x0
    empty = np.zeros((rounds, n), dtype=bool)
    states = x0.copy()
    lost: list[tuple[int, int]] = []
    down_rounds: list[tuple[int, int]] = []
    recovered: list[tuple[int, int]] = []
    # STATE messages a normal agent expected and did not get in time (lost or late), per round
    expected = {i: frozenset(j for j in network.neighbours[i] if j != i) for i in normal}
    unheard = [0]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start_round, resumed_from = 1, None
    past = read_history(out) if args.resume else None
    if past is not None and past.header is None:
        # killed before it wrote anything (crashed while the agents were joining): the run
        # has not started, so start it
        log.warning("--resume: no history in %s yet; starting the run from round 1", out)
        past = None
    if past is not None:
        if past.header is None or past.header.get("run_id") != run_id:
            raise CpihError(f"--resume: {out / 'history.jsonl'} does not record run {run_id}")
        for r in range(1, past.last_round + 1):
            rec = past.rounds.get(r)
            if rec is None:  # not in the file (cut by the crash): unknown, judged so
                history[r] = states
                lost.extend((r, i) for i in normal)
                continue
            states[:] = np.array(rec["states"], dtype=np.float64)
            history[r] = states
            for i in rec.get("empty", []):
                empty[r - 1, i] = True
            lost.extend((r, i) for i in rec.get("missing", []))
            down_rounds.extend((r, i) for i in rec.get("down", []))
            recovered.extend((r, i) for i in rec.get("recovered", []))
            monitor.record(r, states[normal], len(rec.get("empty", [])))
        start_round = resumed_from = past.last_round + 1
    journal = JsonlWriter(out / "history.jsonl", background_sync=True)
    if resumed_from is None:
        journal.append({"type": "run", "run_id": run_id, "agents": n, "dim": d,
                        "rounds": rounds, "normal": normal, "x0": x0.tolist()})
    else:
        journal.append({"type": "resume", "at_round": resumed_from - 1})

    def on_round(record: RoundRecord) -> None:
        r = record.round
        for i, state in record.states.items():
            states[i] = state
        for i, heard in record.heard.items():
            unheard[0] += len(expected.get(i, frozenset()) - set(heard))
        lost.extend((r, i) for i in sorted(record.missing))  # those keep their last state
        down_rounds.extend((r, i) for i in sorted(record.down))
        recovered.extend((r, i) for i in sorted(record.recovered))
        history[r] = states
        for i in record.empty:
            empty[r - 1, i] = True
        monitor.record(r, states[normal], len(record.empty))
        journal.append({"type": "round", "round": r, "states": states.tolist(),
                        "reported": sorted(record.states), "missing": sorted(record.missing),
                        "down": sorted(record.down), "recovered": sorted(record.recovered),
                        "empty": sorted(record.empty),
                        "rejected": {str(i): c for i, c in record.rejected.items() if c},
                        "rejected_by_orchestrator": record.orchestrator_rejected})
        _emit(args.progress, event="round", round=r, rounds=rounds,
              missing=sorted(record.missing))

    plan = SupervisorPlan(run_id=run_id, n_agents=n, dim=d, rounds=rounds,
                          reporters=frozenset(normal), join_timeout=args.join_timeout,
                          round_timeout=3 * args.round_timeout + 5,
                          leave_timeout=3 * args.round_timeout,
                          policy="ed25519" if signed else "none",
                          start_round=start_round, resume=resumed_from is not None,
                          keep_records=False)
    settings = session_settings(args)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    session = open_session(settings)
    failures: dict[int, str] = {}  # agent -> message: its strategy plug-in failed

    def on_failure(key: str, payload: bytes, is_put: bool) -> None:
        if not is_put:
            return
        try:
            notice = FailureNotice.from_bytes(key, payload, run_id=run_id, n_agents=n,
                                              keyring=keyring)
        except ProtocolError as exc:
            log.warning("dropped a failure notice on %s: %s", key, exc)
            return
        if notice.agent not in failures:
            failures[notice.agent] = notice.message
            log.error("agent %d cannot go on: %s", notice.agent, notice.message)
        stop.set()  # the run cannot be judged any more: stop it now

    try:
        failed_sub = session.declare_subscriber(failure_pattern(run_id),
                                                threadsafe_callback(loop, on_failure))
        try:
            result = await supervise(session, plan, keyring=keyring, signer=signer,
                                     on_round=on_round, stop=stop)
        finally:
            failed_sub.undeclare()
    finally:
        session.close()
        journal.close()
    if result.joined:
        _emit(args.progress, event="joined", seconds=round(result.join_seconds, 3))

    completed = result.closed + start_round - 1
    closes = np.concatenate(([result.started_at], np.frombuffer(result.closed_at)))
    latencies = np.diff(closes).tolist()
    judged = (result.joined and not result.aborted and completed == rounds and not lost
              and not failures)
    sim = SimulationResult(
        scenario=scenario, states=history[: completed + 1], byzantine=byzantine,
        network=network, resilience=resilience, safety=monitor.safety(),
        agreement=monitor.agreement(), empty=empty[:completed],
        elapsed=float(closes[-1] - closes[0]) if completed else 0.0)
    verdict = sim.verdict if judged else "unknown"
    runtime = {
        "transport": "zenoh",
        "run_id": run_id,
        "signing": plan.policy,
        "joined": result.joined,
        "aborted": result.aborted,
        "missing_at_join": sorted(result.missing_at_join),
        "rounds_completed": completed,
        "lost_reports": [list(x) for x in lost],
        "unheard_states": unheard[0],
        "down_agent_rounds": [list(x) for x in down_rounds],
        "recovered_reports": [list(x) for x in recovered],
        "resumed_at_round": resumed_from,
        "join_seconds": round(result.join_seconds, 6),
        "round_seconds_median": round(statistics.median(latencies), 6) if latencies else None,
        "round_seconds_p95": (round(float(np.percentile(latencies, 95)), 6)
                              if latencies else None),
        "round_seconds_max": round(max(latencies), 6) if latencies else None,
        "first_round_seconds": round(latencies[0], 6) if latencies else None,
        "rejected_by_orchestrator": result.rejected,
        "equivocation_evidence": result.evidence,
        "bad_evidence": result.bad_evidence,
        "unsigned_control": result.unsigned_control,
        "rejected_control": result.control_rejected,
        "rejected_by_agents": {str(k): v for k, v in sorted(result.agent_rejected.items())},
        "plugin_failures": [{"agent": a, "message": m} for a, m in sorted(failures.items())],
    }
    reason = None
    if failures:
        a, m = min(failures.items())
        reason = f"agent {a} could not run its strategy: {m}"
        print(f"cpih orchestrate: the run cannot be judged: {reason}", file=sys.stderr)
    write_outputs(sim, out)
    summary = summary_dict(
        scenario=scenario, byzantine=byzantine, safety=sim.safety, agreement=sim.agreement,
        empty_rounds=sim.empty_safe_region_rounds, empty_events=sim.empty_safe_region_events,
        resilience=resilience, elapsed=sim.elapsed, extra={"runtime": runtime})
    summary["verdict"] = verdict
    write_summary(out / "summary.json", summary)
    _emit(args.progress, event="done", verdict=verdict, rounds=completed,
          out=str(out / "summary.json"), **({"reason": reason} if reason else {}))
    return EXIT[verdict]


def run(args: argparse.Namespace) -> int:
    """Run the orchestrator; see the module docstring for the exit codes."""
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s orchestrator %(levelname)s %(message)s")
    try:
        return asyncio.run(_main(args))
    except (CpihError, ConnectionError) as exc:
        print(f"cpih orchestrate: error: {exc}", file=sys.stderr)
        return 2
