"""``cpih simulate SCENARIO.toml --out DIR``: run a scenario in-process and write its results.

Exit codes: 0 when no property was violated (verdict ``pass``, or ``unknown`` when the scenario
sets no agreement threshold), 1 when safety or agreement was violated, 2 on an error (bad
scenario, unreadable file, ...).
"""

from __future__ import annotations

import argparse
import sys

from cpih_net.errors import CpihError

__all__ = ["configure", "names_help", "run"]


def names_help() -> str:
    """The rules, strategies and safe-point rules a scenario may name, with their parameters:
    read from the registries (``cpih simulate --help`` ends with it)."""
    from cpih_net.geometry.safepoint import SAFE_POINT_RULES
    from cpih_net.sim.adversaries import STRATEGIES
    from cpih_net.sim.rules import RULES

    return "\n".join([
        "update rules ([rule] name = ...; safe_point, level and f from [rule], others from "
        "[rule.params]):",
        RULES.help(),
        "",
        "Byzantine strategies ([adversary] strategy = ..., parameters in [adversary.params]; "
        "or a dotted path 'package.module:Class' to a class with value(ctx)):",
        STRATEGIES.help(),
        "",
        f"safe-point rules ([rule] safe_point = ...): {', '.join(SAFE_POINT_RULES)}",
    ])


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare the options of ``cpih simulate``."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = names_help()
    parser.add_argument("scenario", metavar="SCENARIO.toml", help="the scenario file")
    parser.add_argument("--out", metavar="DIR", required=True,
                        help="directory for summary.json, trajectories.csv and plots")
    parser.add_argument("--rounds", type=int, metavar="N", help="override the number of rounds")
    parser.add_argument("--seed", type=int, metavar="S", help="override the seed")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="override a scenario field by dotted key (TOML value), repeatable")
    parser.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    parser.add_argument("--no-trajectories", action="store_true",
                        help="do not write trajectories.csv")
    parser.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")


def run(args: argparse.Namespace) -> int:
    """Run ``cpih simulate``; returns the exit code."""
    from cpih_net.sim.engine import simulate
    from cpih_net.sim.results import write_outputs
    from cpih_net.sim.scenario import load_scenario

    overrides: list[str | tuple[str, object]] = list(args.overrides)
    if args.rounds is not None:
        overrides.append(("rounds", args.rounds))
    if args.seed is not None:
        overrides.append(("seed", args.seed))
    try:
        scenario = load_scenario(args.scenario, overrides)
        result = simulate(scenario)  # with the scenario's faults, if it declares any
        if result.faults and not args.quiet:
            from cpih_net.format import count_of

            hits = count_of({k.replace("_", " "): v for k, v in result.counts.items()})
            print(f"faults: {len(result.faults)} injected ({hits}); "
                  f"history in fault-events.jsonl")
            for kind in sorted({f.kind for f in result.faults if not f.simulated}):
                print(f"note: {kind} faults are NOT applied in-process (they shape real links: "
                      f"cpih run --netns where the kernel has them)", file=sys.stderr)
        written = write_outputs(
            result,
            args.out,
            trajectories=False if args.no_trajectories else None,
            plots=False if args.no_plots else None,
        )
    except (CpihError, OSError) as exc:
        print(f"cpih simulate: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:  # matplotlib (a dependency) broken or removed: no plots
        print(f"cpih simulate: error: {exc} (plots need matplotlib; pass --no-plots)",
              file=sys.stderr)
        return 2
    if not args.quiet:
        from cpih_net.format import summary_line

        print(f"{scenario.name}: " + summary_line(result.summary(), elapsed=result.elapsed,
                                                  where=f"wrote {len(written)} files to "
                                                        f"{args.out}"))
        warning = result.resilience.warning()
        if warning is not None:
            print(f"note: {warning}", file=sys.stderr)
    return 1 if result.verdict == "fail" else 0
