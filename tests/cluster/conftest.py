"""A real ``dask.distributed`` cluster on loopback: a scheduler and worker OS processes.

Started with the ``dask scheduler`` and ``dask worker`` command lines as a person would, each
worker one process with one thread and no nanny (so that a SIGKILL really takes a worker away).
The scheduler stops by itself after a few idle minutes and the workers when it is gone, so
nothing outlives a test run that was itself killed.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: generous: two cores shared with other work, every process imports numpy and distributed
START_DEADLINE = 120.0


@dataclass
class Cluster:
    """A scheduler and its workers, each its own OS process."""

    address: str
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def client(self) -> Any:
        from distributed import Client

        return Client(self.address, timeout=30, set_as_default=False)

    def stop(self) -> None:
        for proc in [*self.workers, self.scheduler]:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5  # a grace period, then SIGKILL: nothing outlives a test
        for proc in [*self.workers, self.scheduler]:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=20)


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ, **(extra or {}))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["OMP_NUM_THREADS"] = "1"  # one run per worker thread, as docs/cluster.md advises
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    return env


def start_cluster(tmp: Path, workers: int = 2, *, nanny: bool = False,
                  config: dict[str, str] | None = None) -> Cluster:
    """Start ``dask scheduler`` on a free loopback port and ``workers`` single-thread workers.

    ``nanny`` restarts a worker that dies; ``config`` is Dask configuration as environment
    variables (``DASK_DISTRIBUTED__...``) of every process.
    """
    pytest.importorskip("distributed")
    info = tmp / "scheduler.json"
    logs = tmp / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    dask = [sys.executable, "-m", "dask"]
    scheduler = subprocess.Popen(
        [*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
         "--scheduler-file", str(info), "--idle-timeout", "600s"],
        cwd=ROOT, env=_env(config), stdout=subprocess.DEVNULL,
        stderr=(logs / "scheduler.log").open("wb"))
    cluster = Cluster(address="", scheduler=scheduler)
    try:
        deadline = time.monotonic() + START_DEADLINE
        while not info.exists():
            if scheduler.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the dask scheduler did not start: "
                                   f"{(logs / 'scheduler.log').read_text()[-2000:]}")
            time.sleep(0.1)
        while True:
            with contextlib.suppress(ValueError):
                cluster.address = json.loads(info.read_text())["address"]
                break
            time.sleep(0.1)
        for k in range(workers):
            cluster.workers.append(subprocess.Popen(
                [*dask, "worker", cluster.address, "--nthreads", "1",
                 "--nanny" if nanny else "--no-nanny",
                 "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{k}",
                 "--death-timeout", "60", "--local-directory", str(tmp / f"w{k}")],
                cwd=ROOT, env=_env(config), stdout=subprocess.DEVNULL,
                stderr=(logs / f"worker-{k}.log").open("wb")))
        if workers:
            with cluster.client() as client:
                client.wait_for_workers(workers, timeout=max(1.0, deadline - time.monotonic()))
    except BaseException:
        cluster.stop()
        raise
    return cluster


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    """One cluster for the module's tests that leave it as they found it."""
    running = start_cluster(tmp_path_factory.mktemp("dask"))
    try:
        yield running
    finally:
        running.stop()
