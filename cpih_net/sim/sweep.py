"""Sweeps: one scenario over a grid of parameters and seeds, on every core.

Every point of the grid is the base scenario with dotted-key overrides (as ``--set``) and a
seed. The result is a tidy table: one flat record per run (see
:meth:`~cpih_net.sim.results.SimulationResult.record`) with one column per grid key, in grid
order whatever the order in which the worker processes finish. ``pandas.DataFrame(records)``
turns it into a data frame.

Examples
--------
>>> points = expand_grid({"rule.name": ["cpih", "mean"]}, seeds=[0, 1])
>>> [(p.overrides, p.seed) for p in points][:2]
[((('rule.name', 'cpih'),), 0), ((('rule.name', 'cpih'),), 1)]
>>> from cpih_net.sim.scenario import scenario_from_dict
>>> base = scenario_from_dict({"rounds": 3})
>>> rows = run_sweep(base, {"rule.name": ["mean", "wmsr"]}, seeds=[0], jobs=1, progress=False)
>>> [(r["rule.name"], r["seed"], r["rounds"]) for r in rows]
[('mean', 0, 3), ('wmsr', 0, 3)]
"""

from __future__ import annotations

import csv
import itertools
import json
import multiprocessing
import os
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cpih_net.errors import CpihError
from cpih_net.sim.scenario import Scenario, scenario_to_dict, with_overrides

__all__ = ["SweepPoint", "expand_grid", "keep_freed_memory", "run_point", "run_sweep",
           "write_table"]

#: glibc ``mallopt`` parameters (``malloc.h``)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: arrays below this size come from the heap, and this much freed memory stays there
_KEEP_BYTES = 64 << 20


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep: overrides of the base scenario and a seed."""

    overrides: tuple[tuple[str, Any], ...]
    seed: int

    def scenario(self, base: Scenario) -> Scenario:
        """The base scenario with this point's overrides and seed."""
        return with_overrides(base, [*self.overrides, ("seed", self.seed)])


def expand_grid(grid: Mapping[str, Sequence[Any]], seeds: Iterable[int]) -> list[SweepPoint]:
    """Every combination of the grid's values, crossed with every seed (seed varies fastest)."""
    keys = list(grid)
    seed_list = list(seeds)
    return [
        SweepPoint(overrides=tuple(zip(keys, combo, strict=True)), seed=seed)
        for combo in itertools.product(*(list(grid[k]) for k in keys))
        for seed in seed_list
    ]


def run_point(base: dict[str, Any], point: SweepPoint) -> dict[str, Any]:
    """Run one point of a sweep (in a worker process) and return its record.

    An invalid point or a run that could not be judged (a strategy plug-in that failed, ...)
    gives a record with ``verdict = "error"`` and the one-line message in ``error``, so one bad
    point does not lose the rest of the sweep; so does any other exception (its type, message
    and line in ``error``): a sweep never ends in a traceback.
    """
    from cpih_net.sim.adversaries import describe_exception
    from cpih_net.sim.engine import simulate
    from cpih_net.sim.scenario import scenario_from_dict

    columns = {key: value for key, value in point.overrides}
    try:
        scenario = point.scenario(scenario_from_dict(base))
        record = simulate(scenario).record()
    except CpihError as exc:
        return _error_row(columns, point.seed, str(exc))
    except Exception as exc:  # not an error the library raises on purpose: say what and where
        return _error_row(columns, point.seed, f"internal error: {describe_exception(exc)}")
    return {**columns, **record, "error": ""}


def keep_freed_memory() -> bool:
    """Let this process's allocator reuse freed memory instead of returning it at once.

    A run allocates and frees arrays of a few hundred kilobytes to a few megabytes every
    round; glibc's default gives each of them fresh pages from the kernel (``mmap``) and hands
    them back when freed, so a sweep worker spends a large part of its time in page faults.
    With the threshold raised, such arrays come from the heap and freed memory is kept for
    the next round (at most :data:`_KEEP_BYTES` more per process). The sweep's worker
    processes call this at start-up. Nothing changes but where the memory comes from: the
    results are the same. Returns whether it took effect (``False`` off glibc).
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _KEEP_BYTES)
                and mallopt(_M_TRIM_THRESHOLD, 2 * _KEEP_BYTES))


def _error_row(columns: dict[str, Any], seed: int, message: str) -> dict[str, Any]:
    return {**columns, "seed": seed, "verdict": "error", "error": " ".join(message.split())}


def run_sweep(
    scenario: Scenario,
    grid: Mapping[str, Sequence[Any]],
    seeds: Iterable[int],
    *,
    jobs: int | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run the grid over the seeds and return one record per run, in grid order.

    Parameters
    ----------
    scenario : Scenario
        The base scenario.
    grid : mapping of str to sequence
        Dotted keys (``"rule.name"``, ``"imprecision.size"``, ...) and the values each takes.
    seeds : iterable of int
    jobs : int, optional
        Worker processes (default: the number of cores); 1 runs in this process.
    progress : bool
        Show a tqdm progress bar on stderr.
    """
    points = expand_grid(grid, seeds)
    for point in points[:1]:  # fail fast on a bad key, before starting workers
        point.scenario(scenario)
    base = scenario_to_dict(scenario)
    jobs = jobs or os.cpu_count() or 1
    bar = _progress(len(points), progress)
    results: list[dict[str, Any] | None] = [None] * len(points)
    try:
        if jobs == 1:
            for k, point in enumerate(points):
                results[k] = run_point(base, point)
                bar.update(1)
        else:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                     initializer=keep_freed_memory) as pool:
                futures: dict[Future[dict[str, Any]], int] = {
                    pool.submit(run_point, base, point): k for k, point in enumerate(points)
                }
                for future in as_completed(futures):
                    k = futures[future]
                    try:
                        results[k] = future.result()
                    except BrokenProcessPool as exc:  # a worker died (killed, out of memory)
                        point = points[k]
                        results[k] = _error_row(dict(point.overrides), point.seed,
                                                f"the worker process died: {exc}")
                    bar.update(1)
    finally:
        bar.close()
    return [r for r in results if r is not None]


class _NoBar:
    def update(self, n: int) -> None:
        del n

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="sweep", dynamic_ncols=True)


def write_table(records: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Write records as CSV (``.csv``) or JSON lines (``.jsonl``, ``.json``)."""
    path = Path(path)
    if path.suffix in (".jsonl", ".json"):
        with path.open("w", encoding="utf-8") as fh:
            for row in records:
                fh.write(json.dumps(dict(row)) + "\n")
        return path
    columns: list[str] = []
    for row in records:
        columns.extend(k for k in row if k not in columns)
    with path.open("w", encoding="utf-8", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in records:
            writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in columns})
    return path
