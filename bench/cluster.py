"""Sweep throughput: a Dask scheduler with two local workers against the local process pool.

Run from the repository root (needs ``pip install -e '.[cluster]'``)::

    python bench/cluster.py            # two workloads, median of 5 interleaved repeats
    python bench/cluster.py --quick    # one repeat

It starts a real ``dask scheduler`` and two ``dask worker`` processes (one thread each, no
nanny) on loopback, then runs the same sweep (``examples/sweeps/paper-base.toml``, CPIH) through

* **pool**: :class:`~cpih_net.sim.executor.LocalExecutor` with 2 processes (the default of
  ``cpih sweep`` on this 2-core machine), once started by the sweep as the command does
  (process start and imports included), once already started and warm (the throughput alone);
* **in-process**: ``jobs=1``, for scale;
* **dask**: :class:`~cpih_net.sim.executor.DaskExecutor` on the two workers, with the automatic
  chunk size and with one run per task (``--chunk 1``); the connection and the workers' check
  (``connect``) are timed apart and included in ``total``.

Two workloads: *short* runs (20 rounds, about 15 ms each: the per-task overhead shows) and
*long* runs (200 rounds, about 0.3 s each). The Dask workers are warm (a cluster outlives its
sweeps). ``vs pool`` and ``vs warm pool`` are the pool's time over the row's time (above 1:
faster than the pool). Every row's table is checked equal to the first one's. The repeats are
interleaved (each round times every row once) so that a drifting load on a shared machine hits
every row alike; the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from cpih_net.sim.executor import DaskExecutor, Executor, LocalExecutor
from cpih_net.sim.scenario import load_scenario, scenario_to_dict
from cpih_net.sim.sweep import expand_grid, run_point

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "sweeps" / "paper-base.toml"
WORKLOADS = {"short": (20, 96), "long": (200, 24)}  # rounds, runs


def _load() -> str:
    try:
        return "load average " + ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # not available on this platform
        return "load average unknown"


@contextlib.contextmanager
def dask_cluster(workers: int = 2) -> Iterator[str]:
    """A scheduler and ``workers`` single-thread worker processes on loopback; yields its address."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory(prefix="cpih-bench-dask-") as tmp:
        info = Path(tmp) / "scheduler.json"
        dask = [sys.executable, "-m", "dask"]
        procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                   "--no-dashboard", "--scheduler-file", str(info),
                                   "--idle-timeout", "900s"],
                                  env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        try:
            deadline = time.monotonic() + 120
            address = ""
            while not address:
                if time.monotonic() > deadline or procs[0].poll() is not None:
                    raise RuntimeError("the dask scheduler did not start")
                with contextlib.suppress(OSError, ValueError, KeyError):
                    address = json.loads(info.read_text())["address"]
                time.sleep(0.1)
            procs += [subprocess.Popen([*dask, "worker", address, "--nthreads", "1", "--no-nanny",
                                        "--host", "127.0.0.1", "--no-dashboard",
                                        "--death-timeout", "60",
                                        "--local-directory", str(Path(tmp) / f"w{k}")],
                                       env=env, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL) for k in range(workers)]
            from distributed import Client

            with Client(address, timeout=60, set_as_default=False) as client:
                client.wait_for_workers(workers, timeout=120)
            yield address
        finally:
            for proc in procs:
                proc.terminate()
            for proc in procs:
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()


def _time(make: Callable[[], Executor], fn: Callable[[Any], Any], items: list[Any],
          warm: list[Any]) -> tuple[float, float, list[Any]]:
    executor = make()
    if warm:  # processes started and their imports done before the clock starts
        executor.map(fn, warm)
    started = time.perf_counter()
    with executor if warm else make() as used:
        connected = time.perf_counter()
        out = used.map(fn, items)
    if not warm:
        executor.close()
    return connected - started, time.perf_counter() - started, out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="one repeat instead of five")
    parser.add_argument("--repeat", type=int, default=None, metavar="K")
    args = parser.parse_args(argv)
    repeat = args.repeat or (1 if args.quick else 5)
    print(f"{_load()}; median of {repeat} repeat(s); {os.cpu_count()} CPUs")
    with dask_cluster(2) as address:
        print("\n| workload | runs | executor | connect s | total s | runs/s | vs pool | "
              "vs warm pool |")
        print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |")
        for name, (rounds, runs) in WORKLOADS.items():
            base = scenario_to_dict(load_scenario(PAPER, [("rounds", rounds)]))
            points = expand_grid({"rule.name": ["cpih"]}, range(runs))
            fn = functools.partial(run_point, base)
            warm = expand_grid({"rule.name": ["cpih"]}, range(runs, runs + 4))
            with DaskExecutor(address, chunk_size=1) as warming:  # imports done on the workers
                warming.map(fn, warm)
            LocalExecutor(1).map(fn, warm[:1])  # and in this process
            rows: list[tuple[str, Callable[[], Executor], list[Any]]] = [
                ("pool, 2 processes (started by the sweep)", lambda: LocalExecutor(2), []),
                ("pool, 2 processes (already warm)", lambda: LocalExecutor(2), warm),
                ("in-process", lambda: LocalExecutor(1), []),
                ("dask, 2 workers, auto chunk", lambda: DaskExecutor(address), []),
                ("dask, 2 workers, chunk 1", lambda: DaskExecutor(address, chunk_size=1), []),
            ]
            # repeats interleaved (every row once per round): a shared machine's load drifts
            times: dict[str, list[tuple[float, float]]] = {label: [] for label, _, _ in rows}
            reference: list[Any] | None = None
            for _ in range(repeat):
                for label, make, warm_items in rows:
                    connect, total, out = _time(make, fn, points, warm_items)
                    if reference is None:
                        reference = out
                    if out != reference:
                        raise SystemExit(f"{label}: a different table than the first row's")
                    times[label].append((connect, total))
            cold, warm_pool = (statistics.median(t for _, t in times[label])
                               for label, _, _ in rows[:2])
            for label, _, _ in rows:
                connect = statistics.median(c for c, _ in times[label])
                total = statistics.median(t for _, t in times[label])
                print(f"| {name} ({rounds} rounds) | {runs} | {label} | {connect:.2f} | "
                      f"{total:.2f} | {runs / total:.1f} | {cold / total:.2f}x | "
                      f"{warm_pool / total:.2f}x |", flush=True)
    print(f"\n{_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
