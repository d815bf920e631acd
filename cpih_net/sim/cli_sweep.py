"""``cpih sweep SCENARIO.toml --grid KEY=V1,V2 --seeds 0:10 --out TABLE.csv``.

Runs the base scenario for every combination of the grid's values and every seed, on all cores
(``--jobs``) or on a Dask cluster (``--scheduler tcp://HOST:8786``, see ``docs/cluster.md``), with
a progress bar, and writes one tidy table (CSV, or JSON lines for ``.jsonl``). The table is the
same byte for byte wherever and in whichever order the runs execute (``--timings`` adds the one
column that is not: the wall-clock ``elapsed``).

Grid values are TOML values separated by commas (``--grid rule.name=cpih,centerpoint``), or one
TOML array (``--grid adversary.params.point=[[1, 2], [3, 4]]``). Seeds are ``N`` (0 to N-1),
``A:B`` (A to B-1) or a comma list. ``--plot [DIR]`` also writes the sweep's figures and its
report (:mod:`cpih_net.sim.sweep_report`; default ``TABLE-report/``).

Exit codes: 0 when every run completed (whatever its verdict); 2 when some runs could not be
judged (a failed strategy plug-in, an invalid grid point: they are in the table with verdict
``error`` and the one-line message in ``error``, and the command that reruns each of the first
ones is printed), on bad arguments or an invalid scenario, an unreachable cluster or Ctrl-C (the
outstanding runs are cancelled and no table is written). A sweep never exits 1: that code means
"a property was violated", which a sweep reports per row.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
import tomllib
from typing import Any

from cpih_net.errors import CpihError, ScenarioError

__all__ = ["configure", "parse_grid", "parse_seeds", "run"]


def parse_seeds(text: str) -> list[int]:
    """``"5"`` -> 0..4, ``"3:6"`` -> 3, 4, 5, ``"1,4,9"`` -> 1, 4, 9.

    Examples
    --------
    >>> parse_seeds("3"), parse_seeds("3:6"), parse_seeds("1,4")
    ([0, 1, 2], [3, 4, 5], [1, 4])
    """
    try:
        if ":" in text:
            start, stop = text.split(":", 1)
            seeds = list(range(int(start), int(stop)))
        elif "," in text:
            seeds = [int(t) for t in text.split(",")]
        else:
            seeds = list(range(int(text)))
    except ValueError:
        raise ScenarioError(f"--seeds: expected N, A:B or a comma list, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise ScenarioError(f"--seeds: expected a non-empty list of seeds >= 0, got {text!r}")
    return seeds


def _value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw.strip()


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """Parse ``KEY=V1,V2`` (or ``KEY=[TOML array]``) options into a grid.

    Examples
    --------
    >>> parse_grid(["rule.name=cpih,mean", "imprecision.size=[0.5, 1]"])
    {'rule.name': ['cpih', 'mean'], 'imprecision.size': [0.5, 1]}
    """
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or not key or not raw:
            raise ScenarioError(f"--grid: expected KEY=V1,V2,..., got {item!r}")
        if raw.startswith("["):
            values = _value(raw)
            if not isinstance(values, list):
                raise ScenarioError(f"--grid {key}: not a TOML array: {raw!r}")
        else:
            values = [_value(v) for v in raw.split(",")]
        grid[key] = values
    return grid


def configure(parser: argparse.ArgumentParser) -> None:
    """Declare the options of ``cpih sweep``."""
    parser.add_argument("scenario", metavar="SCENARIO.toml", help="the base scenario")
    parser.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2",
                        help="a dotted scenario key and its values, repeatable")
    parser.add_argument("--seeds", default="1", metavar="N|A:B|S1,S2",
                        help="seeds to run for every grid point (default: 1, the seed 0)")
    parser.add_argument("--out", required=True, metavar="TABLE.csv",
                        help="the results table (.csv, or .jsonl for JSON lines)")
    parser.add_argument("--jobs", type=int, default=None, metavar="J",
                        help="worker processes (default: all cores)")
    parser.add_argument("--rounds", type=int, metavar="N", help="override the number of rounds")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override a base scenario field, repeatable")
    parser.add_argument("--timings", action="store_true",
                        help="add the wall-clock column 'elapsed' (it differs from run to run)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--plot", nargs="?", const="", default=None, metavar="DIR",
                        help="also write the sweep's figures and report (default DIR: "
                             "TABLE-report/ beside the table)")
    from cpih_net.sim.executor import add_arguments

    add_arguments(parser)


def reproducer(args: argparse.Namespace, row: dict[str, Any], grid: dict[str, list[Any]]) -> str:
    """The ``cpih simulate`` command that reruns one row of the table on its own."""
    from cpih_net.sim.scenario import parse_override

    words = ["cpih", "simulate", args.scenario, "--out", f"repro-seed{row.get('seed')}"]
    for item in args.overrides:
        words += ["--set", item]
    if args.rounds is not None:
        words += ["--rounds", str(args.rounds)]
    for key in grid:
        value = row[key]
        bare = isinstance(value, str) and parse_override(f"{key}={value}")[1] == value
        words += ["--set", f"{key}={value if bare else json.dumps(value)}"]
    words += ["--seed", str(row.get("seed"))]
    return shlex.join(words)


def run(args: argparse.Namespace) -> int:
    """Run ``cpih sweep``; returns the exit code."""
    from cpih_net.sim.executor import from_arguments
    from cpih_net.sim.scenario import load_scenario
    from cpih_net.sim.sweep import run_sweep, write_table

    overrides: list[str | tuple[str, object]] = list(args.overrides)
    if args.rounds is not None:
        overrides.append(("rounds", args.rounds))
    try:
        if args.jobs is not None and args.jobs < 1:
            raise ScenarioError(f"--jobs: must be >= 1, got {args.jobs}")
        scenario = load_scenario(args.scenario, overrides)
        grid = parse_grid(args.grid)
        seeds = parse_seeds(args.seeds)
        started = time.perf_counter()
        with from_arguments(args, args.jobs) as executor:
            records = run_sweep(scenario, grid, seeds, executor=executor,
                                progress=not args.no_progress, timings=args.timings)
        path = write_table(records, args.out)
    except KeyboardInterrupt:
        print("\ncpih sweep: interrupted; the outstanding runs were cancelled, no table written",
              file=sys.stderr)
        return 2
    except (CpihError, OSError) as exc:
        print(f"cpih sweep: error: {exc}", file=sys.stderr)
        return 2
    if args.plot is not None:  # the table is written whatever happens to the figures
        from pathlib import Path

        from cpih_net.sim.sweep_report import write_sweep_report

        figures = Path(args.plot or path.with_name(f"{path.stem}-report"))
        try:
            print(f"report: {write_sweep_report(records, figures)[-1]}", file=sys.stderr)
        except (CpihError, OSError) as exc:
            print(f"cpih sweep: no report: {exc}", file=sys.stderr)
    errors = [r for r in records if r.get("verdict") == "error"]
    verdicts: dict[str, int] = {}
    for r in records:
        verdicts[str(r.get("verdict"))] = verdicts.get(str(r.get("verdict")), 0) + 1
    from cpih_net.format import count_of, plural, seconds

    print(f"{plural(len(records), 'run')} in {seconds(time.perf_counter() - started)} "
          f"({count_of(verdicts)}); wrote {path}")
    for r in errors[:5]:
        where = ", ".join(f"{k} = {v}" for k, v in r.items() if k not in ("verdict", "error"))
        print(f"  error at {where}: {r['error']}\n    rerun: {reproducer(args, r, grid)}",
              file=sys.stderr)
    if errors:
        print(f"cpih sweep: {len(errors)} of {len(records)} runs could not be judged "
              f"(verdict 'error' in {path})", file=sys.stderr)
    return 2 if errors else 0
