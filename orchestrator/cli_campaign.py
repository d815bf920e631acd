"""``cpih campaign``: a randomised fault-injection campaign, and its verdict per update rule.

::

    cpih campaign --runs 500 --seed 1 --distributed 20 --out campaign-1/

draws ``--runs`` scenarios (sizes, dimensions, topologies, imprecision, update rules, Byzantine
strategies, random fault schedules) and simulates them in-process on every core (or on a Dask
cluster with ``--scheduler tcp://HOST:8786``, see ``docs/cluster.md``), then runs
``--distributed`` small scenarios over Zenoh with real processes (crashes, pauses, router and
orchestrator restarts included). It prints, per update rule, how many runs kept safety, and
writes ``OUT/campaign.json``.

Exit codes: 0 no CPIH run within the resilience bound violated safety; 1 one did (a minimal
scenario reproducing it is written to ``OUT/repro-<run>.toml``); 2 bad arguments, an
unreachable cluster, Ctrl-C (the outstanding runs are cancelled), or some runs could not be
judged because something failed (a strategy plug-in raised or returned garbage, the simulator
raised, or a run used up its ``--run-deadline``): one line each is printed, and they are
``failed`` in ``campaign.json``.

``--run-deadline SECONDS`` (default :data:`DEFAULT_RUN_DEADLINE`, 0 = none) is the budget of CPU
seconds of each in-process run: a run that uses it up without ending (stuck in C code, or
blocked for ten times as long in wall-clock seconds) is stopped with its worker process, which
is replaced; the run is recorded as not judged (``"reason": "deadline"``) and the campaign goes
on. ``--resume`` with a bigger budget (or 0) runs such runs again; with the same budget it
keeps them. Not with ``--scheduler`` (Dask cannot stop a task stuck in C code: the option is
refused there and no deadline applies; docs/reliability.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["DEFAULT_RUN_DEADLINE", "configure", "run"]

#: CPU seconds each in-process run may use by default: seven times the slowest of campaign
#: 2026's 10,000 runs (run 4220, 260 s on a quiet machine), so that only a run without end
#: meets it
DEFAULT_RUN_DEADLINE = 1800.0


def _non_negative(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare ``cpih campaign``'s arguments."""
    parser.add_argument("--runs", type=_non_negative, required=True, metavar="N",
                        help="in-process runs")
    parser.add_argument("--seed", type=_non_negative, required=True, metavar="S",
                        help="the campaign's seed (every draw derives from it)")
    parser.add_argument("--distributed", type=_non_negative, default=0, metavar="K",
                        help="runs over Zenoh with real processes (default 0)")
    parser.add_argument("--jobs", type=_non_negative, default=0, metavar="J",
                        help="worker processes (default: every core)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="where to write campaign.json and reproducers (default: a "
                             "temporary directory)")
    parser.add_argument("--round-timeout", type=float, default=2.0, metavar="SECONDS",
                        help="round deadline of the distributed runs (default 2)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--netns", action="store_true",
                        help="run the distributed sample in network namespaces (root) with "
                             "link faults made by the kernel in every run (link_down, "
                             "link_oneway; see orchestrator.netns)")
    parser.add_argument("--dim", type=int, action="append", choices=(1, 2, 3), default=None,
                        help="a dimension to draw from (repeatable; default 1, 2 and 3)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the campaign recorded in OUT/results.jsonl (the runs "
                             "done there are skipped; same verdicts as an uninterrupted run)")
    parser.add_argument("--stop-after", type=float, default=None, metavar="SECONDS",
                        help="start no new run after SECONDS; report the runs done "
                             "(--resume finishes the campaign later)")
    parser.add_argument("--run-deadline", type=float, default=None, metavar="SECONDS",
                        help="CPU seconds each in-process run may use; a run that uses them up "
                             "is stopped and recorded as not judged (reason deadline) "
                             f"(default {DEFAULT_RUN_DEADLINE:g}; 0 = none; not with "
                             "--scheduler)")
    parser.add_argument("--strategy", action="append", default=None, metavar="NAME",
                        help="a Byzantine strategy to draw from (a built-in name or a dotted "
                             "path package.module:Class; repeatable; default: the built-ins)")
    from cpih_net.sim.executor import add_arguments

    add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Run the campaign; see the module docstring for the exit codes."""
    from cpih_net.errors import CpihError
    from cpih_net.sim.engine import strategy_for
    from cpih_net.sim.executor import from_arguments
    from cpih_net.sim.scenario import scenario_from_dict
    from orchestrator.campaign import STRATEGIES, run_campaign

    if args.round_timeout <= 0:
        print("cpih campaign: error: --round-timeout: must be > 0", file=sys.stderr)
        return 2
    if args.resume and not args.out:
        print("cpih campaign: error: --resume needs --out DIR", file=sys.stderr)
        return 2
    if args.stop_after is not None and args.stop_after <= 0:
        print("cpih campaign: error: --stop-after: must be > 0", file=sys.stderr)
        return 2
    deadline = args.run_deadline
    if deadline is not None and not (deadline >= 0 and deadline < float("inf")):
        print("cpih campaign: error: --run-deadline: must be >= 0 (0: none)", file=sys.stderr)
        return 2
    if args.scheduler is not None:
        if deadline:
            print("cpih campaign: error: --run-deadline: not with --scheduler (a Dask task "
                  "stuck in C code cannot be stopped; docs/reliability.md)", file=sys.stderr)
            return 2
        deadline = None
    elif deadline is None:
        deadline = DEFAULT_RUN_DEADLINE
    deadline = deadline or None  # 0: none
    if args.netns:
        from orchestrator.netns import available

        why = available()
        if why is not None:
            print(f"cpih campaign: error: --netns: {why}", file=sys.stderr)
            return 2
    strategies = tuple(args.strategy or STRATEGIES)
    try:  # a plug-in that cannot even be loaded fails here, once, not in every run
        for name in strategies:
            if name == "static_far":  # the campaign's own: a static outlier far out
                continue
            strategy_for(scenario_from_dict({"adversary": {"count": 1, "strategy": name}}))
    except CpihError as exc:
        print(f"cpih campaign: error: --strategy: {exc}", file=sys.stderr)
        return 2
    try:
        with from_arguments(args, args.jobs or None, packages=("cpih_net", "orchestrator"),
                            deadline=deadline) as executor:
            report = run_campaign(args.runs, args.seed, distributed=args.distributed,
                                  out=Path(args.out) if args.out else None,
                                  progress=not args.quiet, round_timeout=args.round_timeout,
                                  strategies=strategies, executor=executor,
                                  resume=args.resume, stop_after=args.stop_after,
                                  netns=args.netns,
                                  dimensions=tuple(sorted(set(args.dim or (1, 2, 3)))))
    except KeyboardInterrupt:
        print("\ncpih campaign: interrupted; the outstanding runs were cancelled (the runs "
              "done are in OUT/results.jsonl: rerun with --resume to finish)", file=sys.stderr)
        return 2
    except (CpihError, OSError) as exc:
        print(f"cpih campaign: error: {exc}", file=sys.stderr)
        return 2
    table = report.per_rule()
    print(f"{'rule':<12} {'runs':>5} {'safe':>5} {'unsafe':>6} {'unknown':>7} "
          f"{'in bound':>8} {'safe in bound':>13}")
    for rule, row in table.items():
        print(f"{rule:<12} {row['runs']:>5} {row['safe']:>5} {row['unsafe']:>6} "
              f"{row['unknown']:>7} {row['within_bound']:>8} {row['safe_within_bound']:>13}")
    doc = report.as_dict()
    from cpih_net.format import count_of, seconds

    print(f"{doc['in_process']} in-process and {doc['distributed']} distributed runs in "
          f"{seconds(report.seconds)}; faults injected by kind: {count_of(doc['faults_by_kind'])}")
    written = json.loads((Path(args.out) / "campaign.json").read_text(encoding="utf-8")) \
        if args.out else {}  # what only the written report has: complete, planned, netem
    doc.update({k: written[k] for k in ("complete", "planned", "netem") if k in written})
    if doc["distributed"]:
        print(f"distributed runs: {sum(o.lost_reports for o in report.outcomes)} reports lost"
              + (", network namespaces with link faults made by the kernel"
                 if args.netns else "")
              + (f"; netem: {doc['netem']}" if doc.get("netem") else ""))
    if not doc.get("complete", True):
        print(f"cpih campaign: stopped after {seconds(report.seconds)} (--stop-after) with "
              f"{len(report.outcomes)} of {doc['planned']['in_process']} + "
              f"{doc['planned']['distributed']} runs done; --resume finishes it",
              file=sys.stderr)
    for o in report.failures[:5]:
        print(f"cpih campaign: run {o.index} ({o.transport}, rule {o.rule}) could not be "
              f"judged: {o.detail}", file=sys.stderr)
    if report.deadline_runs:
        print(f"cpih campaign: {len(report.deadline_runs)} runs stopped at their deadline "
              f"({deadline:g} CPU seconds each), not judged: --resume with a bigger "
              f"--run-deadline (or 0) judges them", file=sys.stderr)
    if report.cpih_violations:
        print(f"CPIH VIOLATED SAFETY within the resilience bound in "
              f"{len(report.cpih_violations)} runs; reproducers: "
              f"{', '.join(report.reproducers)} (cpih report DIR writes the report)",
              file=sys.stderr)
        return 1
    if report.failures:
        print(f"cpih campaign: {len(report.failures)} runs could not be judged; no CPIH "
              "safety violation within the bound among the others", file=sys.stderr)
        return 2
    print("no CPIH safety violation within the resilience bound")
    return 0
