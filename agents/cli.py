"""``cpih agent``: one agent process of a distributed run.

Normally started by ``cpih run`` or a deployment (docker-compose, one container per agent)::

    cpih agent SCENARIO.toml --id 3 --run-id paper-1a2b --connect tcp/router:7447 --keys KEYS/

Exit codes: 0 every round completed, 1 the run was aborted or cut short, 2 bad arguments, no
router reachable, or (a Byzantine agent) its strategy plug-in failed: it then puts a failure
notice (:mod:`cpih_net.wire.failure`) for the orchestrator, which judges the run "cannot
judge", and prints one line.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import logging
import signal
import sys
from typing import Any

import numpy as np

from cpih_net.errors import CpihError, InvalidInputError, PluginError
from cpih_net.wire.failure import FailureNotice, failure_key

__all__ = ["configure", "run"]

log = logging.getLogger("cpih.agent")


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare ``cpih agent``'s arguments."""
    from cpih_net.net.options import add_run_options

    parser.add_argument("--id", type=int, required=True, dest="agent", metavar="ID",
                        help="this agent's id, 0 .. agents-1")
    add_run_options(parser)
    parser.add_argument("--checkpoint", metavar="FILE",
                        help="persist (round, state) here after every round (fsync per round)")
    parser.add_argument("--rejoin", action="store_true",
                        help="restarted after a crash: resume from --checkpoint and rejoin "
                             "the run at the round the others are in")


async def _main(args: argparse.Namespace) -> int:
    from agents.behaviour import ByzantineBehaviour, NormalBehaviour, RunSetup
    from agents.runtime import AgentPlan, run_agent
    from cpih_net.net.bridge import AsyncSubscriber
    from cpih_net.net.config import open_session
    from cpih_net.net.options import scenario_overrides, session_settings
    from cpih_net.sim.scenario import load_scenario
    from cpih_net.wire.accept import Acceptor
    from cpih_net.wire.keys import report_key, report_pattern
    from cpih_net.wire.messages import ORCHESTRATOR, Kind, check_run_id
    from cpih_net.wire.signing import KeyRing, Signer, check_bundle

    scenario = load_scenario(args.scenario, scenario_overrides(args))
    run_id = check_run_id(args.run_id)
    if not 0 <= args.agent < scenario.agents:
        raise CpihError(f"--id {args.agent} is not an agent of this scenario "
                        f"(0 .. {scenario.agents - 1})")
    setup = RunSetup(scenario)
    me = args.agent
    signed = not args.unsigned
    if signed and args.keys is None:
        raise CpihError("give --keys DIR (or --unsigned for an unsigned run)")
    if signed:
        check_bundle(args.keys, me)  # its own private key only, readable by it only
    signer = Signer.load(args.keys, me) if signed else None
    keyring = KeyRing.load(args.keys) if signed else None
    byzantine = me in setup.byzantine
    from agents.faults import FaultAwareBehaviour
    from agents.recovery import Checkpoint, read_checkpoint
    from cpih_net.net.faults import FaultyLink
    from cpih_net.net.recovery import ReportCache, fetch_reports
    from cpih_net.sim.faults import LINK_KINDS, down_agents, resolve_schedule

    faults = resolve_schedule(scenario.inject, seed=scenario.seed, agents=scenario.agents,
                              rounds=scenario.rounds)
    resume = read_checkpoint(args.checkpoint) if args.rejoin and args.checkpoint else None
    if args.rejoin and args.checkpoint is None:
        raise CpihError("--rejoin needs --checkpoint FILE")
    plan = AgentPlan(
        run_id=run_id, agent=me, n_agents=scenario.agents, dim=scenario.dim,
        rounds=scenario.rounds, senders=setup.senders(me), wait_for_senders=not byzantine,
        receivers=setup.receivers(me), round_timeout=args.round_timeout,
        barrier_timeout=args.round_timeout, join_timeout=args.join_timeout,
        final_timeout=args.round_timeout * 3, policy="ed25519" if signed else "none")
    session = open_session(session_settings(args))
    from cpih_net.wire.evidence import Evidence, evidence_key

    def report_evidence(ev: Evidence) -> None:
        log.warning("agent %d: EVIDENCE of equivocation by agent %d in round %d", me,
                    ev.culprit, ev.round)
        session.put(evidence_key(run_id, me), ev.to_bytes())

    plan = dataclasses.replace(plan, evidence_sink=report_evidence)
    if args.rejoin:
        from cpih_net.net.control import latest_open

        # the round the others are in: the orchestrator's latest signed opening, from its
        # cache (a liveliness token would be only a hint)
        current = latest_open(session, run_id, rounds=scenario.rounds, keyring=keyring,
                              policy=plan.policy)
        # it joins the round that is open: the others are still collecting it (a restart
        # comes as a round begins) and keep what they sent in it, so it asks them for that
        # (cpih_net.net.recovery.StateCache); if the round closed meanwhile, its late messages
        # are dropped as stale and it goes on with the next
        plan = dataclasses.replace(plan, resume_round=(resume[0] + 1) if resume else 1,
                                   first_round=max(current, 1))
        log.warning("agent %d rejoins at round %d (checkpoint: round %s)", me,
                    plan.first_round, resume[0] if resume else None)
    try:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, task.cancel)
        with contextlib.ExitStack() as stack:
            if byzantine:
                feed = stack.enter_context(AsyncSubscriber(session, report_pattern(run_id), loop))
                spy = Acceptor(run_id, ORCHESTRATOR, Kind.REPORT, scenario.dim,
                               frozenset(setup.normal), keyring=keyring, policy=plan.policy,
                               window=scenario.rounds)
                async def recover_reports() -> list[tuple[str, bytes]]:
                    replies = await loop.run_in_executor(None, fetch_reports, session, run_id,
                                                         "*", 1.0)
                    return [(report_key(run_id, int(key.rsplit("/", 1)[-1])), payload)
                            for key, payload in replies if key.rsplit("/", 1)[-1].isdigit()]

                # it waits for the true states (the reports) at most three quarters of the
                # round timeout, so that its values still reach the receivers within their
                # deadline when a report cannot come (an agent the kernel cut off): it then
                # takes the last state it knew, as the orchestrator does
                behaviour: NormalBehaviour | ByzantineBehaviour = ByzantineBehaviour(
                    setup, me, feed, spy, 0.75 * args.round_timeout,
                    absent=lambda r: down_agents(faults, r), recover=recover_reports)
            else:
                behaviour = NormalBehaviour(setup, me)
                if resume is not None and len(resume.state) == scenario.dim:
                    behaviour.state = np.array(resume.state, dtype=np.float64)
                    if resume.memory is not None:  # the rule's memory, as checkpointed
                        back = getattr(behaviour.setup.rule, "memory_from_json", None)
                        try:
                            behaviour.memory = back(resume.memory) if callable(back) \
                                else resume.memory
                        except InvalidInputError as exc:  # damaged: forget (only less is
                            log.warning("agent %d: %s; starting without memory", me, exc)
                            behaviour.memory = None  # certified then, which is safe)
            checkpoint = Checkpoint(args.checkpoint) if args.checkpoint else None
            wrapped = FaultAwareBehaviour(behaviour, me, faults, checkpoint,
                                          seed=scenario.seed)
            links: list[FaultyLink] = []
            has_link_faults = any(f.kind in LINK_KINDS for f in faults)

            def wrap(receiver: int, pub: Any) -> Any:
                if receiver == ORCHESTRATOR:
                    return ReportCache(session, pub, run_id, me, persist=(
                        f"{args.checkpoint}.reports" if args.checkpoint else None))
                if not has_link_faults:
                    return pub
                link = FaultyLink(pub, faults, scenario.seed, me, receiver, loop)
                links.append(link)
                return link

            try:
                stats = await run_agent(session, plan, wrapped, signer=signer,
                                        keyring=keyring, wrap=wrap)
            except PluginError as exc:
                # the adversary the scenario describes is not running: tell the orchestrator
                # (the run cannot be judged), then stop with the one-line error (exit 2)
                await _notify_failure(session, FailureNotice(run_id, me, str(exc)), signer)
                raise
            hit: dict[str, int] = {}
            for link in links:
                for kind, count in link.counts.items():
                    hit[kind] = hit.get(kind, 0) + count
            if hit:  # one machine-readable line; `cpih run` copies it into faults.jsonl
                log.warning("agent %d: LINK-FAULTS %s", me, json.dumps(hit, sort_keys=True))
    finally:
        session.close()
    log.info("agent %d: %d rounds, silent %s, rejected %s", me, stats.rounds_done,
             dict(stats.silent), dict(stats.rejected))
    if stats.silent or stats.rejected:
        log.warning("agent %d heard nothing from %s (rounds) and rejected %s", me,
                    dict(stats.silent), dict(stats.rejected))
    log.warning("agent %d: done, %d rounds, rejected %s", me, stats.rounds_done,
                dict(stats.rejected))
    finished = stats.rounds_done == plan.rounds or (args.rejoin and plan.first_round > plan.rounds)
    return 0 if finished and not stats.aborted else 1


async def _notify_failure(session: Any, notice: FailureNotice, signer: Any) -> None:
    """Put ``notice`` on the agent's failure key (twice, a moment apart, so that closing the
    session right after cannot lose it)."""
    payload = notice.to_bytes(signer)
    for _ in range(2):
        session.put(failure_key(notice.run_id, notice.agent), payload)
        await asyncio.sleep(0.2)


def run(args: argparse.Namespace) -> int:
    """Run one agent; see the module docstring for the exit codes."""
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format=f"%(asctime)s agent {args.agent} %(levelname)s %(message)s")
    try:
        return asyncio.run(_main(args))
    except (CpihError, ConnectionError) as exc:
        print(f"cpih agent: error: {exc}", file=sys.stderr)
        return 2
    except asyncio.CancelledError:
        print("cpih agent: interrupted", file=sys.stderr)
        return 1
