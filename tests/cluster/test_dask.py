"""``--scheduler``: sweeps and campaigns on a real Dask cluster (a scheduler and two worker
processes on loopback) give the local results byte for byte, lose nothing when a worker is
killed, stop cleanly on Ctrl-C and fail in one line when the cluster is not there."""

from __future__ import annotations

import csv
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from cpih_net.cli import main
from cpih_net.sim.executor import DaskExecutor
from cpih_net.sim.scenario import load_scenario
from cpih_net.sim.sweep import expand_grid, run_point
from tests.cluster import plugins
from tests.cluster.conftest import ROOT, Cluster, start_cluster
from tests.cluster.test_executor import SWEEP_GRID, SWEEP_TOML

pytest.importorskip("distributed")

#: runs long enough (a few tenths of a second each) that a sweep is still going when it is hit
SLOW_GRID = ["--grid", "rule.name=cpih", "--seeds", "0:12", "--rounds", "200"]
PAPER = ROOT / "examples" / "sweeps" / "paper-base.toml"
DEADLINE = 180.0


def _cpih_tasks(dask_scheduler: Any) -> int:
    """(On the scheduler) the tasks of cpih runs it still knows."""
    return sum(str(key).startswith("cpih-run-") for key in dask_scheduler.tasks)


def _wait_for(condition: Callable[[], bool], what: str, timeout: float = DEADLINE) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _cli(*args: str, **kwargs: Any) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "cpih_net.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep_on_the_cluster_is_the_local_table(cluster: Cluster, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    base = tmp_path / "base.toml"
    base.write_text(SWEEP_TOML)
    local, chunked, single = (tmp_path / f"{name}.csv" for name in ("local", "chunked", "single"))
    assert main(["sweep", str(base), *SWEEP_GRID, "--out", str(local), "--jobs", "1",
                 "--no-progress"]) == 2
    local_err = capsys.readouterr().err
    assert main(["sweep", str(base), *SWEEP_GRID, "--out", str(chunked), "--no-progress",
                 "--scheduler", cluster.address]) == 2
    cluster_err = capsys.readouterr().err
    assert main(["sweep", str(base), *SWEEP_GRID, "--out", str(single), "--no-progress",
                 "--scheduler", cluster.address, "--chunk", "1"]) == 2
    assert local.read_bytes() == chunked.read_bytes() == single.read_bytes()
    rows = _rows(local)
    assert len(rows) == 12 and {r["verdict"] for r in rows} >= {"error"}
    # a plug-in that raised on a worker is recorded like a local failure, with its reproducer
    exploded = [r for r in rows if "RuntimeError: plug-in exploded" in r["error"]]
    assert [r["seed"] for r in exploded] == ["1", "1"]
    assert cluster_err.replace(str(chunked), "TABLE") == local_err.replace(str(local), "TABLE")
    assert local_err.count("rerun: cpih simulate") == 5


def test_campaign_on_the_cluster_has_the_local_verdicts(cluster: Cluster, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    def campaign(out: Path, *options: str) -> tuple[dict[str, Any], list[str]]:
        assert main(["campaign", "--runs", "12", "--seed", "3", "--quiet", "--dim", "1",
                     "--strategy", "drift", "--strategy", "static_far", "--out", str(out),
                     *options]) == 0
        doc = json.loads((out / "campaign.json").read_text())
        del doc["seconds"]
        budgets.append(doc.pop("run_deadline"))
        table = [line for line in capsys.readouterr().out.splitlines() if " runs in " not in line]
        return doc, table

    budgets: list[float | None] = []
    local = campaign(tmp_path / "local", "--jobs", "1")
    remote = campaign(tmp_path / "remote", "--scheduler", cluster.address, "--chunk", "1")
    assert local == remote  # the local runs under their default deadline, the cluster's without
    assert budgets == [1800.0, None]
    assert local[0]["runs"] == 12 and len(local[0]["outcomes"]) == 12
    assert [o["index"] for o in local[0]["outcomes"]] == list(range(12))


def test_a_worker_killed_mid_sweep_loses_no_row(tmp_path: Path) -> None:
    own = start_cluster(tmp_path / "dask")
    try:
        with own.client() as watcher:
            pids = watcher.run(os.getpid)
            assert len(pids) == 2
            out = tmp_path / "cluster.csv"
            sweep = _cli("sweep", str(PAPER), *SLOW_GRID, "--out", str(out), "--no-progress",
                         "--scheduler", own.address, "--chunk", "1")
            busy: list[str] = []

            def victim_found() -> bool:
                assert sweep.poll() is None, sweep.communicate()
                busy[:] = [w for w, keys in watcher.processing().items()
                           if any(str(k).startswith("cpih-run-") for k in keys)]
                return bool(busy)

            _wait_for(victim_found, "a worker running a cpih run")
            os.kill(pids[busy[0]], signal.SIGKILL)
            stdout, stderr = sweep.communicate(timeout=DEADLINE)
            assert sweep.returncode == 0, stderr
            assert "12 runs" in stdout
            _wait_for(lambda: len(watcher.scheduler_info()["workers"]) == 1,
                      "the scheduler to drop the killed worker", timeout=60)
    finally:
        own.stop()
    local = tmp_path / "local.csv"
    assert main(["sweep", str(PAPER), *SLOW_GRID, "--out", str(local), "--jobs", "1",
                 "--no-progress"]) == 0
    assert out.read_bytes() == local.read_bytes()
    rows = _rows(out)
    assert sorted(int(r["seed"]) for r in rows) == list(range(12))  # every row, once
    assert all(r["error"] == "" for r in rows)


def test_ctrl_c_cancels_the_outstanding_runs(cluster: Cluster) -> None:
    base = load_scenario(PAPER, [("rounds", 200)])
    from cpih_net.sim.scenario import scenario_to_dict

    run = functools.partial(run_point, scenario_to_dict(base))
    points = expand_grid({"rule.name": ["cpih"]}, range(12))
    with cluster.client() as client:
        outstanding: list[int] = []

        def interrupt(n: int) -> None:
            outstanding.append(client.run_on_scheduler(_cpih_tasks))
            raise KeyboardInterrupt

        executor = DaskExecutor(client=client, chunk_size=1)
        with pytest.raises(KeyboardInterrupt):
            executor.map(run, points, on_result=interrupt)
        assert outstanding[0] > 0  # tasks were still queued or running when Ctrl-C came
        _wait_for(lambda: client.run_on_scheduler(_cpih_tasks) == 0,
                  "the scheduler to forget the cancelled runs", timeout=60)
        assert executor.map(plugins.square, [1, 2, -3])[:2] == [1, 4]  # still usable
        executor.close()
        assert client.status == "running"  # a client it was given is not closed


def test_ctrl_c_on_the_command_line(cluster: Cluster, tmp_path: Path) -> None:
    with cluster.client() as client:
        sweep = _cli("sweep", str(PAPER), *SLOW_GRID, "--out", str(tmp_path / "t.csv"),
                     "--no-progress", "--scheduler", cluster.address, "--chunk", "1")

        def started() -> bool:
            assert sweep.poll() is None, sweep.communicate()
            return bool(client.run_on_scheduler(_cpih_tasks))

        _wait_for(started, "the sweep's tasks on the scheduler")
        sweep.send_signal(signal.SIGINT)
        _, stderr = sweep.communicate(timeout=DEADLINE)
        assert sweep.returncode == 2
        assert "interrupted" in stderr and "Traceback" not in stderr
        assert not (tmp_path / "t.csv").exists()
        _wait_for(lambda: client.run_on_scheduler(_cpih_tasks) == 0,
                  "the scheduler to forget the interrupted sweep", timeout=60)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.mark.parametrize("command", ["sweep", "campaign"])
def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path: Path, command: str) -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"  # nobody listens there
    args = ([str(PAPER), "--out", str(tmp_path / "t.csv"), "--no-progress"]
            if command == "sweep" else ["--runs", "2", "--seed", "0", "--quiet"])
    proc = _cli(command, *args, "--scheduler", address, "--scheduler-timeout", "2")
    _, stderr = proc.communicate(timeout=DEADLINE)
    assert proc.returncode == 2
    assert stderr.count("\n") == 1, stderr
    assert stderr.startswith(f"cpih {command}: error: cannot reach the Dask scheduler at "
                             f"{address}")


def test_a_scheduler_without_workers_is_one_line_and_exit_2(tmp_path: Path) -> None:
    lonely = start_cluster(tmp_path / "dask", workers=0)
    try:
        proc = _cli("sweep", str(PAPER), "--out", str(tmp_path / "t.csv"), "--no-progress",
                    "--scheduler", lonely.address, "--scheduler-timeout", "2")
        _, stderr = proc.communicate(timeout=DEADLINE)
    finally:
        lonely.stop()
    assert proc.returncode == 2 and stderr.count("\n") == 1, stderr
    assert "has no worker" in stderr and f"dask worker {lonely.address}" in stderr


@pytest.mark.slow
def test_a_run_that_kills_every_worker_is_recorded_and_the_rest_complete(tmp_path: Path) -> None:
    # Dask gives up on a task after the first worker death (KilledWorker); the executor then
    # resubmits it MAX_RESUBMITS times and records it; nannies bring the killed workers back.
    # A worker holds one task at a time (saturation 1), so no other run shares the killer's fate.
    own = start_cluster(tmp_path / "dask", nanny=True, config={
        "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0",
        "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0"})
    base = tmp_path / "base.toml"
    base.write_text(SWEEP_TOML.replace("plugins:Explode", "plugins:KillWorker"))
    out = tmp_path / "t.csv"
    try:
        sweep = _cli("sweep", str(base), "--grid", "rule.name=mean", "--seeds", "0:4",
                     "--out", str(out), "--no-progress", "--scheduler", own.address,
                     "--chunk", "2")
        _, stderr = sweep.communicate(timeout=2 * DEADLINE)
    finally:
        own.stop()
    assert sweep.returncode == 2, stderr
    rows = _rows(out)
    assert [(r["rule.name"], r["seed"]) for r in rows] == [("mean", str(s)) for s in range(4)]
    killed = [r for r in rows if r["error"]]
    assert [r["seed"] for r in killed] == ["1"]
    assert all(r["error"].startswith("KilledWorker: every worker that ran this run died (3 "
                                     "submissions") for r in killed)
    assert all(r["verdict"] != "error" for r in rows if r["seed"] != "1")


@pytest.mark.slow
def test_losing_the_scheduler_is_one_line_and_exit_2(tmp_path: Path) -> None:
    own = start_cluster(tmp_path / "dask", workers=1)
    try:
        with own.client() as watcher:
            sweep = _cli("sweep", str(PAPER), *SLOW_GRID, "--out", str(tmp_path / "t.csv"),
                         "--no-progress", "--scheduler", own.address, "--chunk", "1")

            def started() -> bool:
                assert sweep.poll() is None, sweep.communicate()
                return bool(watcher.run_on_scheduler(_cpih_tasks))

            _wait_for(started, "the sweep's tasks on the scheduler")
        own.scheduler.kill()
        _, stderr = sweep.communicate(timeout=DEADLINE)
    finally:
        own.stop()
    assert sweep.returncode == 2
    assert stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    assert stderr.startswith("cpih sweep: error: lost the Dask scheduler at ")


def test_workers_with_other_sources_are_refused(cluster: Cluster, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    # a package this machine has and the workers do not (as an edited checkout would differ)
    from cpih_net.errors import ExecutorError

    (tmp_path / "cpih_fp_only_here").mkdir()
    (tmp_path / "cpih_fp_only_here" / "__init__.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ExecutorError, match=r"has cpih_fp_only_here sources missing, this "
                                            r"machine [0-9a-f]{16}: the results would not"):
        DaskExecutor(cluster.address, packages=("cpih_net", "cpih_fp_only_here"))
