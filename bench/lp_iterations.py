"""How many iterations the geometry's linear programs take, and whether their limits change any.

::

    python bench/lp_iterations.py campaign --seed 2026 --runs 40 --dim 3 [--start 0] [--compare]
    python bench/lp_iterations.py pytest tests/geometry/test_highs.py ... [--compare]

Every program :func:`cpih_net.geometry.highs.solve` is asked (the geometry's ``polytope._lp``:
its first ask and its retries) is recorded with its method, size, status and iteration count
(``nit``, linprog's: simplex iterations, else interior-point ones), over the runs of a campaign
drawn exactly as ``cpih campaign`` draws them (:func:`orchestrator.campaign.run_in_process`), or
over the programs of a pytest session (the geometry's test corpus). It prints a histogram of
the iteration counts per method (powers of two), the largest counts and the largest ratio of
iterations to rows + columns.

``--compare`` solves every program asked with the geometry's simplex limit
(:func:`cpih_net.geometry.highs.simplex_limit`) a second time without it (the options of the
code before it: ``maxiter`` removed from the first ask and from the dual-simplex retry) and
counts the programs whose answer differs in any bit (status, message, ``x``, objective,
marginals, iterations): the limit changes a result only where it is reached.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cpih_net.geometry import highs  # noqa: E402

#: (method, rows, columns, status, nit) of every program solved
Record = tuple[str, int, int, int, int]


class Recorder:
    def __init__(self, compare: bool) -> None:
        self.records: list[Record] = []
        self.compare = compare
        self.compared = 0
        self.differ: list[tuple[Record, str]] = []

    @contextmanager
    def installed(self) -> Iterator[Recorder]:
        real = highs.solve

        def solve(c: Any, A_ub: Any, b_ub: Any, bounds: Any, method: str = "highs",
                  options: Any = None) -> highs.LPResult:
            res = real(c, A_ub, b_ub, bounds, method, options)
            m, n = A_ub.shape
            rec = (method, int(m), int(n), res.status, res.nit)
            self.records.append(rec)
            opts = dict(options or {})
            # the geometry's own simplex limit (not a test's smaller one) taken away
            if self.compare and method in ("highs", "highs-ds") and \
                    opts.get("maxiter") == highs.simplex_limit(m, n):
                del opts["maxiter"]
                old = real(c, A_ub, b_ub, bounds, method, opts)
                self.compared += 1
                if not highs._agree(res, old):
                    self.differ.append((rec, f"without the limit: status {old.status}, "
                                             f"nit {old.nit}"))
            return res

        highs.solve = solve  # type: ignore[assignment]
        try:
            yield self
        finally:
            highs.solve = real  # type: ignore[assignment]

    def report(self) -> None:
        by_method: dict[str, Counter[int]] = defaultdict(Counter)
        for method, _m, _n, _status, nit in self.records:
            by_method[method][0 if nit == 0 else 1 + int(math.log2(nit))] += 1
        print(f"{len(self.records)} programs solved")
        for method, hist in sorted(by_method.items()):
            total = sum(hist.values())
            print(f"\n{method}: {total} programs; iterations (nit):")
            for bucket in sorted(hist):
                lo = 0 if bucket == 0 else 2 ** (bucket - 1)
                hi = 0 if bucket == 0 else 2 ** bucket - 1
                bar = "#" * max(1, round(60 * hist[bucket] / total))
                print(f"  {lo:>6}-{hi:<6} {hist[bucket]:>8}  {bar}")
        print("\nlargest counts (method, rows, columns, status, nit):")
        for rec in sorted(self.records, key=lambda r: -r[4])[:8]:
            print(f"  {rec}")
        for what, status in (("solved (status 0)", (0,)), ("any answer", (0, 1, 2, 3, 4))):
            chosen = [r for r in self.records if r[3] in status and r[0] != "highs-ipm"]
            ratio = max(chosen, key=lambda r: r[4] / (r[1] + r[2]), default=None)
            if ratio is not None:
                print(f"largest simplex nit / (rows + columns), {what}: "
                      f"{ratio[4] / (ratio[1] + ratio[2]):.2f} {ratio}")
        statuses = Counter((r[0], r[3]) for r in self.records)
        print(f"statuses (method, status): {dict(sorted(statuses.items()))}")
        if self.compare:
            print(f"\ncompared without the simplex limit: {self.compared} programs, "
                  f"{len(self.differ)} differ")
            for rec, why in self.differ[:10]:
                print(f"  {rec}: {why}")


def _campaign(args: argparse.Namespace, recorder: Recorder) -> None:
    from orchestrator.campaign import draw_scenario, run_in_process, scenario_to_dict

    started = time.process_time()
    done = 0
    for i in range(args.start, args.start + args.scan):
        if done == args.runs:
            break
        scenario = draw_scenario(args.seed, i)
        if args.dim and scenario.dim not in args.dim:
            continue
        if args.no_evaluating and scenario.adversary.strategy in ("evaluating", "omniscient") \
                and scenario.adversary.count:
            continue
        t = time.process_time()
        out = run_in_process(i, scenario_to_dict(scenario))
        done += 1
        print(f"run {i}: d={scenario.dim} {scenario.rule.name} {scenario.adversary.strategy} "
              f"{out.verdict} {time.process_time() - t:.1f} s CPU", flush=True)
    print(f"{done} runs, {time.process_time() - started:.0f} s CPU")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    camp = sub.add_parser("campaign")
    camp.add_argument("--seed", type=int, default=2026)
    camp.add_argument("--runs", type=int, default=20)
    camp.add_argument("--start", type=int, default=0)
    camp.add_argument("--scan", type=int, default=10_000, help="run indices looked at")
    camp.add_argument("--dim", type=int, action="append", default=None)
    camp.add_argument("--no-evaluating", action="store_true")
    camp.add_argument("--compare", action="store_true")
    tests = sub.add_parser("pytest")
    tests.add_argument("--compare", action="store_true")
    tests.add_argument("args", nargs=argparse.REMAINDER)
    args = parser.parse_args()
    recorder = Recorder(args.compare)
    with recorder.installed():
        if args.what == "campaign":
            _campaign(args, recorder)
        else:
            import pytest

            pytest.main(["-q", "-p", "no:cacheprovider", *args.args])
    recorder.report()
    return 1 if recorder.differ else 0


if __name__ == "__main__":
    sys.exit(main())
