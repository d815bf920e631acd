"""``cpih run``: a whole distributed run on this machine, over Zenoh.

Starts a Zenoh router (a Python process in router mode) unless ``--connect`` names an existing
one, then the orchestrator and one OS process per agent, all on loopback; shows a progress bar;
prints the verdict; and stops every process it started, also on Ctrl-C, SIGTERM or failure.
The results directory has the same format as ``cpih simulate``'s, plus ``logs/`` with one log
per process.

Secure by default: keys are generated per run in a private temporary directory (deleted at the
end) as one bundle per participant, and each process is given only its own bundle (its private
key and the public keys); the router it starts enforces access control (a user and password
per participant, each allowed to speak only on its own keys, :mod:`orchestrator.acl`), so a
client without credentials cannot even connect. ``--no-acl`` starts a router without access
control (the signatures still hold, but anyone who reaches the port can connect and flood);
``--unsigned`` turns the signatures off (then whoever can connect can steer the run).

Exit codes: those of ``cpih orchestrate`` (0 pass, 1 fail, 2 could not be judged); 2 also when
a Byzantine agent process exited with 2 (its strategy plug-in failed, or bad input).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import FrameType
from typing import IO, TYPE_CHECKING, Any

from cpih_net.errors import CpihError

if TYPE_CHECKING:
    from orchestrator.history import JsonlWriter
    from orchestrator.launcher import Child

__all__ = ["configure", "run"]


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare ``cpih run``'s arguments."""
    parser.add_argument("scenario", metavar="SCENARIO.toml", help="the scenario file")
    parser.add_argument("--out", required=True, metavar="DIR", help="results directory")
    parser.add_argument("--rounds", type=int, metavar="N", help="override the scenario's rounds")
    parser.add_argument("--seed", type=int, metavar="S", help="override the scenario's seed")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a scenario field (repeatable)")
    parser.add_argument("--connect", metavar="ENDPOINT",
                        help="use the router at ENDPOINT (tcp/HOST:7447) instead of starting one")
    parser.add_argument("--run-id", help="the run id (default: scenario name + random suffix)")
    keys = parser.add_mutually_exclusive_group()
    keys.add_argument("--unsigned", action="store_true",
                      help="do not sign messages (anyone who can connect can steer the run)")
    keys.add_argument("--keys", metavar="DIR",
                      help="use the key bundles under DIR (cpih orchestrate --init-keys) instead "
                           "of fresh ones: for external agents of a signed run")
    parser.add_argument("--no-acl", action="store_true",
                        help="start the router without access control (any local client can "
                             "connect; the signatures still hold)")
    parser.add_argument("--round-timeout", type=float, default=10.0, metavar="SECONDS",
                        help="deadline for one round's messages (default 10)")
    parser.add_argument("--join-timeout", type=float, default=60.0, metavar="SECONDS",
                        help="how long every process may take to join (default 60)")
    parser.add_argument("--external", type=int, action="append", default=[], metavar="ID",
                        help="do not start agent ID: it is run elsewhere (repeatable; needs "
                             "--connect, --run-id and --keys or --unsigned)")
    parser.add_argument("--netns", action="store_true",
                        help="put the router and every agent in network namespaces of their "
                             "own (root only): link_down and link_oneway faults are then made "
                             "by the kernel (orchestrator.netns)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--report", action="store_true",
                        help="also write OUT/report.html (verdicts, timeline, figures)")
    parser.add_argument("--deadline", type=float, default=None, metavar="SECONDS",
                        help="judge the run unknown and stop it after this long (default: "
                             "from the scenario's rounds and the timeouts)")


class _Interrupted(Exception):
    pass


def _on_sigterm(signum: int, _frame: FrameType | None) -> None:
    raise _Interrupted(signal.Signals(signum).name)


def _bar(done: int, total: int, width: int = 30) -> str:
    filled = width * done // max(total, 1)
    return f"[{'#' * filled}{'.' * (width - filled)}] {done}/{total} rounds"


def _follow(stream: IO[bytes], rounds: int, show: bool) -> dict[str, object]:
    """Read the orchestrator's progress lines; draw the bar; return the ``done`` event."""
    done: dict[str, object] = {}
    tty = sys.stderr.isatty()
    last_shown = -1
    for raw in stream:
        try:
            event = json.loads(raw)
        except ValueError:
            continue
        if event.get("event") == "round" and show:
            r = int(event["round"])
            if tty:
                print(f"\r{_bar(r, rounds)}", end="", file=sys.stderr, flush=True)
            elif r == rounds or r * 10 // max(rounds, 1) > last_shown:
                last_shown = r * 10 // max(rounds, 1)
                print(_bar(r, rounds), file=sys.stderr, flush=True)
        elif event.get("event") == "done":
            done = event
    if show and tty:
        print(file=sys.stderr)
    return done


def _record_link_faults(journal: JsonlWriter, logs: Path) -> None:
    """Copy what the agents' link-fault layers did (``LINK-FAULTS`` log lines) to the history."""
    for path in sorted(logs.glob("agent-*.log")):
        agent = int(path.stem.split("-", 1)[1])
        totals: dict[str, int] = {}
        with contextlib.suppress(OSError):
            for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
                _, sep, rest = line.partition("LINK-FAULTS ")
                if sep:
                    with contextlib.suppress(ValueError, AttributeError):
                        for kind, n in json.loads(rest).items():
                            totals[kind] = totals.get(kind, 0) + int(n)
        for kind, n in sorted(totals.items()):
            journal.append({"type": "fault", "round": None, "kind": kind, "action": "applied",
                            "targets": [agent], "detail": f"{n} messages sent by agent {agent}",
                            "t": round(time.time(), 3)})


def run(args: argparse.Namespace) -> int:
    """Run a scenario over Zenoh; see the module docstring."""
    from cpih_net.net.config import check_endpoint
    from cpih_net.sim.scenario import load_scenario
    from cpih_net.wire.keys import new_run_id
    from cpih_net.wire.messages import ORCHESTRATOR, check_run_id
    from cpih_net.wire.signing import bundle_dir, write_bundles
    from orchestrator.acl import OBSERVER, client_config, write_deploy_config
    from orchestrator.launcher import ProcessGroup, python_command, start_router

    overrides = list(args.set)
    if args.rounds is not None:
        overrides.append(f"rounds={args.rounds}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    try:
        scenario = load_scenario(args.scenario, overrides)
        run_id = check_run_id(args.run_id) if args.run_id else new_run_id(scenario.name)
        if args.connect:
            check_endpoint(args.connect)
        bad = [i for i in args.external if not 0 <= i < scenario.agents]
        if bad:
            raise CpihError(f"--external {bad}: not agents of this scenario")
        if args.external and not (args.connect and args.run_id
                                  and (args.unsigned or args.keys)):
            raise CpihError("--external needs --connect, --run-id and --keys or --unsigned, "
                            "so the external agents can join")
        if args.netns:
            from orchestrator.netns import available

            if args.connect or args.external:
                raise CpihError("--netns starts its own router and every agent: it cannot be "
                                "combined with --connect or --external")
            why = available()
            if why is not None:
                raise CpihError(f"--netns: {why}")
        if set(scenario.byzantine_ids) - set(args.external):
            from cpih_net.sim.engine import strategy_for

            strategy_for(scenario)  # a plug-in that cannot even be loaded: say so before starting

    except (CpihError, ValueError) as exc:
        print(f"cpih run: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    keys = Path(tempfile.mkdtemp(prefix="cpih-keys-"))  # mode 0700
    acl = keys / "router"  # access control of the router this run starts
    use_acl = not args.connect and not args.no_acl
    from cpih_net.sim.faults import resolve_schedule
    from orchestrator.faults import DRIVER_KINDS, FaultDriver, RoundWatcher
    from orchestrator.history import JsonlWriter

    faults = resolve_schedule(scenario.inject, seed=scenario.seed, agents=scenario.agents,
                              rounds=scenario.rounds)
    kinds = {f.kind for f in faults}
    restarts = any(f.restarts_agents for f in faults)  # restarted agents rejoin from checkpoints
    journal = JsonlWriter(out / "faults.jsonl") if faults else None
    driver: FaultDriver | None = None
    watcher: RoundWatcher | None = None
    skipped: list[dict[str, Any]] = []
    budget = args.deadline if args.deadline is not None else (
        args.join_timeout + (scenario.rounds + 4) * (2 * args.round_timeout + 2)
        + sum(getattr(f, "down_ms", 0.0) / 1000 + 5 for f in faults))
    timed_out = threading.Event()
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    started = time.monotonic()
    group = ProcessGroup(label=run_id)  # preloaded agents show the run id
    from orchestrator.netns import ROUTER_PORT, Star, star

    namespaces = star(scenario.agents) if args.netns else None
    net: Star | None = None
    try:
        if namespaces is not None:
            net = namespaces.__enter__()
        common = [str(Path(args.scenario)), "--run-id", run_id,
                  "--round-timeout", str(args.round_timeout),
                  "--join-timeout", str(args.join_timeout)]
        for value in overrides:
            common += ["--set", value]
        if any(f.short_lease for f in faults):
            common += ["--lease-ms", "1000"]  # notice a frozen or cut-off process in 1 s
        if args.unsigned:
            common.append("--unsigned")
        elif args.keys is None:
            write_bundles(keys / "bundles", [*range(scenario.agents), ORCHESTRATOR])
        key_root = Path(args.keys) if args.keys else keys / "bundles"

        def own(participant: int) -> list[str]:
            """The options only this participant gets: its key bundle, its credentials."""
            out = [] if args.unsigned else ["--keys", str(bundle_dir(key_root, participant))]
            if use_acl:
                out += ["--zenoh-config", str(client_config(acl, participant))]
            return out

        if set(range(scenario.agents)) - set(args.external):
            group.warm_up()  # the zygote starts importing now, alongside the router and the orchestrator
        router_config = None
        if use_acl:
            write_deploy_config(acl, scenario.agents)  # endpoints: replaced below
            router_config = acl / "zenoh-router-acl.json5"
        if args.connect:
            endpoint = args.connect
        elif net is not None:
            _, endpoint = start_router(group, host=net.router_address, port=ROUTER_PORT,
                                       log_path=logs / "router.log", config=router_config,
                                       prefix=net.prefix(None))
        else:
            _, endpoint = start_router(group, log_path=logs / "router.log",
                                       config=router_config)
        common += ["--connect", endpoint]

        def start_orchestrator(resume: bool = False) -> Child:
            return group.start(
                "orchestrator",
                python_command("-m", "cpih_net.cli", "orchestrate", *common, "--out", str(out),
                               "--progress", *own(ORCHESTRATOR),
                               *(["--resume"] if resume else [])),
                log_path=logs / "orchestrator.log", stdout=subprocess.PIPE)

        def start_agent(i: int, rejoin: bool = False) -> Child:
            extra = ["--checkpoint", str(out / "checkpoints" / f"agent-{i}.json")] \
                if restarts else []
            return group.start(f"agent-{i}",
                               python_command("-m", "cpih_net.cli", "agent", "--id", str(i),
                                              *common, *own(i), *extra,
                                              *(["--rejoin"] if rejoin else [])),
                               log_path=logs / f"agent-{i}.log", preloaded=True,
                               prefix=net.prefix(i) if net is not None else ())

        def restart_router() -> Child:
            host, _, port = endpoint.split("/", 1)[1].rpartition(":")
            child, _ = start_router(group, host=host, port=int(port), attempts=20,
                                    log_path=logs / "router.log", config=router_config,
                                    prefix=net.prefix(None) if net is not None else ())
            return child

        if restarts:
            (out / "checkpoints").mkdir(exist_ok=True)
        orchestrator = start_orchestrator()
        for i in sorted(set(range(scenario.agents)) - set(args.external)):
            start_agent(i)
        if journal is not None:
            for spec in faults:
                if spec.kind not in DRIVER_KINDS:  # applied inside the agents, from the seed
                    journal.append({"type": "fault", "round": spec.start, "kind": spec.kind,
                                    "action": "armed", "targets": list(getattr(spec, "targets", ())),
                                    "detail": spec.describe(), "t": round(time.time(), 3)})
        if kinds & set(DRIVER_KINDS):
            assert journal is not None
            watcher = RoundWatcher(endpoint, run_id, scenario.agents + 1, config_file=(
                str(client_config(acl, OBSERVER)) if use_acl else None),
                history=Path(args.out) / "history.jsonl")
            driver = FaultDriver(faults, scenario.rounds, group, watcher, journal,
                                 restart_agent=lambda i: start_agent(i, rejoin=True),
                                 restart_router=restart_router,
                                 restart_orchestrator=lambda: start_orchestrator(resume=True),
                                 net=net)
            driver.start()

        def on_deadline() -> None:
            timed_out.set()
            current = [c for c in group.children if c.name == "orchestrator"][-1]
            with contextlib.suppress(ProcessLookupError):
                current.process.send_signal(signal.SIGTERM)  # it aborts the run, writes results

        watchdog = threading.Timer(budget, on_deadline)
        watchdog.daemon = True
        watchdog.start()
        if not args.quiet:
            print(f"cpih run: {scenario.agents} agents, {scenario.rounds} rounds, run {run_id}, "
                  f"router {endpoint}", file=sys.stderr)
        while True:
            assert orchestrator.process.stdout is not None
            done = _follow(orchestrator.process.stdout, scenario.rounds, not args.quiet)
            code = orchestrator.process.wait()
            if done or driver is None or not driver.orchestrator_restarting.is_set():
                break
            driver.orchestrator_ready.wait(60)  # killed by the harness: follow its successor
            driver.orchestrator_restarting.clear()
            orchestrator = [c for c in group.children if c.name == "orchestrator"][-1]
        watchdog.cancel()
        for child in group.children:
            if child.name.startswith("agent-"):
                try:
                    child.process.wait(timeout=3 * args.round_timeout)
                except subprocess.TimeoutExpired:
                    break  # stop() below takes care of it
        latest = {c.name: c for c in group.children}  # a process the harness killed and
        failed = [c.name for c in latest.values()     # restarted is judged by its successor
                  if c.name.startswith("agent-") and c.process.returncode not in (0, None)]
        # exit 2: bad input or a failed strategy plug-in (which the orchestrator also hears of
        # through the agent's failure notice): the verdict cannot stand
        byzantine = {f"agent-{i}" for i in scenario.byzantine_ids}
        broken = [c.name for c in latest.values()
                  if c.name in byzantine and c.process.returncode == 2]
    except (KeyboardInterrupt, _Interrupted):
        print("\ncpih run: interrupted; stopping every process", file=sys.stderr)
        return 2
    except (CpihError, RuntimeError, OSError) as exc:
        print(f"cpih run: error: {exc}", file=sys.stderr)
        return 2
    finally:
        try:
            if driver is not None:
                driver.stop()
                for error in driver.errors:
                    print(f"cpih run: the fault driver failed: {error}", file=sys.stderr)
                skipped = [a for a in driver.applied if a.get("action") == "skip"]
            if watcher is not None:
                watcher.close()
        finally:
            group.stop()  # whatever happened above: nothing outlives the run
            if namespaces is not None:
                namespaces.__exit__(None, None, None)  # the namespaces neither
            if journal is not None:
                _record_link_faults(journal, logs)
                journal.close()
        shutil.rmtree(keys, ignore_errors=True)
        signal.signal(signal.SIGTERM, previous)
    verdict = str(done.get("verdict", "unknown"))
    if timed_out.is_set():
        verdict = "unknown"
        print(f"cpih run: the run passed its deadline ({budget:.0f} s) and was stopped",
              file=sys.stderr)
    if args.report:
        from orchestrator.report import write_report

        try:
            print(f"report: {write_report(out)}", file=sys.stderr)
        except (OSError, ValueError, KeyError) as exc:
            print(f"cpih run: no report: {exc}", file=sys.stderr)
    if code not in (0, 1, 2):
        print(f"cpih run: the orchestrator failed (exit {code}); see {logs}", file=sys.stderr)
        return 2
    if failed:
        print(f"cpih run: agents exited with an error: {', '.join(failed)}; see {logs}",
              file=sys.stderr)
    if done.get("reason"):
        print(f"cpih run: the run cannot be judged: {done['reason']}", file=sys.stderr)
    from cpih_net.format import summary_line

    try:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        summary = {"rule": scenario.rule.name, "seed": scenario.seed, "rounds": scenario.rounds}
    if skipped:  # faults the machine could not make (netem without the kernel module, ...)
        for entry in skipped:
            print(f"note: {entry['kind']} fault of round {entry['round']} was NOT applied: "
                  f"{entry['detail']}", file=sys.stderr)
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            summary.setdefault("runtime", {})["faults_not_applied"] = [
                {"kind": e["kind"], "round": e["round"], "reason": e["detail"]} for e in skipped]
            from cpih_net.sim.results import write_summary

            write_summary(out / "summary.json", summary)
    with contextlib.suppress(AttributeError, KeyError, TypeError):
        warning = summary["resilience"]["warning"]
        if warning:  # e.g. a rule.level below what the bound needs
            print(f"note: {warning}", file=sys.stderr)
    if broken and verdict != "unknown":
        verdict = "unknown"
        print(f"cpih run: the run cannot be judged: {', '.join(broken)} failed (exit 2); see "
              f"{logs}", file=sys.stderr)
    print("verdict: " + summary_line(
        {**summary, "verdict": verdict}, elapsed=time.monotonic() - started,
        where=f"{done.get('rounds', 0)}/{scenario.rounds} rounds over Zenoh; results in {out}"))
    if timed_out.is_set() or broken:
        return 2
    return int(code)
