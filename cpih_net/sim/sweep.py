"""Sweeps: one scenario over a grid of parameters and seeds, on every core.

Every point of the grid is the base scenario with dotted-key overrides (as ``--set``) and a
seed. The result is a tidy table: one flat record per run (see
:meth:`~cpih_net.sim.results.SimulationResult.record`, without the wall-clock ``elapsed``) with
one column per grid key, in grid order whatever the order in which the workers finish and
wherever they run (local processes or a Dask cluster: :mod:`cpih_net.sim.executor`), so the
same sweep gives the same table byte for byte. ``pandas.DataFrame(records)``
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
import functools
import itertools
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cpih_net.errors import CpihError
from cpih_net.sim.executor import Executor, LocalExecutor, RunFailure
from cpih_net.sim.scenario import Scenario, scenario_to_dict, with_overrides

__all__ = ["SweepPoint", "error_record", "expand_grid", "run_point", "run_sweep", "write_table"]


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


def run_point(base: dict[str, Any], point: SweepPoint, *, timings: bool = False) -> dict[str, Any]:
    """Run one point of a sweep (in a worker process) and return its record.

    An invalid point or a run that could not be judged (a strategy plug-in that failed, ...)
    gives a record with ``verdict = "error"`` and the one-line message in ``error``, so one bad
    point does not lose the rest of the sweep; so does any other exception (its type, message
    and line in ``error``): a sweep never ends in a traceback. The record is a pure function of
    ``base`` and ``point``: the wall-clock column ``elapsed`` is left out unless ``timings``
    is set.
    """
    from cpih_net.sim.adversaries import describe_exception
    from cpih_net.sim.engine import simulate
    from cpih_net.sim.scenario import scenario_from_dict

    try:
        scenario = point.scenario(scenario_from_dict(base))
        record = simulate(scenario).record()
    except CpihError as exc:
        return error_record(point, str(exc))
    except Exception as exc:  # not an error the library raises on purpose: say what and where
        return error_record(point, f"internal error: {describe_exception(exc)}")
    if not timings:
        del record["elapsed"]
    return {**dict(point.overrides), **record, "error": ""}


def error_record(point: SweepPoint, error: str) -> dict[str, Any]:
    """The row of a point whose run failed: its grid values, its seed and the one-line error."""
    return {**dict(point.overrides), "seed": point.seed, "verdict": "error",
            "error": " ".join(error.split())}


def run_sweep(
    scenario: Scenario,
    grid: Mapping[str, Sequence[Any]],
    seeds: Iterable[int],
    *,
    jobs: int | None = None,
    progress: bool = True,
    executor: Executor | None = None,
    timings: bool = False,
) -> list[dict[str, Any]]:
    """Run the grid over the seeds and return one record per run, in grid order.

    The records do not depend on the executor nor on the order in which the runs finish.

    Parameters
    ----------
    scenario : Scenario
        The base scenario.
    grid : mapping of str to sequence
        Dotted keys (``"rule.name"``, ``"imprecision.size"``, ...) and the values each takes.
    seeds : iterable of int
    jobs : int, optional
        Worker processes of the default local executor (default: the number of cores); 1 runs
        in this process.
    progress : bool
        Show a tqdm progress bar on stderr, counting the runs as they come back.
    executor : Executor, optional
        Where the runs execute (a :class:`~cpih_net.sim.executor.DaskExecutor` for a cluster);
        default a :class:`~cpih_net.sim.executor.LocalExecutor` with ``jobs`` processes.
    timings : bool
        Keep the wall-clock column ``elapsed`` (the one column that differs between two runs
        of the same sweep).
    """
    points = expand_grid(grid, seeds)
    for point in points[:1]:  # fail fast on a bad key, before starting workers
        point.scenario(scenario)
    run = functools.partial(run_point, scenario_to_dict(scenario), timings=timings)
    bar = _progress(len(points), progress)
    try:
        if executor is None:
            with LocalExecutor(jobs) as local:
                results = local.map(run, points, on_result=bar.update)
        else:
            results = executor.map(run, points, on_result=bar.update)
    finally:
        bar.close()
    return [error_record(point, result.error) if isinstance(result, RunFailure) else result
            for point, result in zip(points, results, strict=True)]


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
