"""The executor seam without a cluster: the local pool, results independent of completion order,
failures recorded per run, and Dask never imported unless asked for."""

from __future__ import annotations

import shlex
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cpih_net.cli import main
from cpih_net.errors import ExecutorError
from cpih_net.sim.executor import (
    Executor,
    LocalExecutor,
    RunFailure,
    check_address,
    run_chunk,
)
from cpih_net.sim.scenario import scenario_from_dict
from cpih_net.sim.sweep import run_sweep, write_table
from tests.cluster import plugins

T = TypeVar("T")
R = TypeVar("R")

ROOT = Path(__file__).resolve().parents[2]

#: a small sweep with every kind of row: normal runs, an invalid point (rule.alpha = 7) and a
#: plug-in that raises in the runs with seed 1
SWEEP_TOML = """\
name = "exec"
rounds = 6
agents = 6
[adversary]
count = 1
strategy = "tests.cluster.plugins:Explode"
params = { seed = 1 }
"""
SWEEP_GRID = ["--grid", "rule.name=cpih,mean", "--grid", "rule.alpha=0.5,7", "--seeds", "0:3"]


def _scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "base.toml"
    path.write_text(SWEEP_TOML)
    return path


class ShuffledExecutor(Executor):
    """The hostile completion order: every result out of order, some of them twice."""

    def __init__(self, order: Sequence[int], twice: Sequence[int]) -> None:
        self.order, self.twice = list(order), set(twice)

    def map_unordered(self, fn: Callable[[T], R],
                      items: Sequence[T]) -> Iterator[tuple[int, R | RunFailure]]:
        results = dict(run_chunk(fn, list(enumerate(items))))
        for k in self.order:
            yield k, results[k]
            if k in self.twice:  # as after a resubmission: a duplicate must count once
                yield k, results[k]


def test_map_keeps_item_order_and_records_failures() -> None:
    items = [3, -1, 0, 5, -2, 4]
    for executor in (LocalExecutor(jobs=1), LocalExecutor(jobs=2, chunk_size=2)):
        seen: list[int] = []
        with executor:
            out = executor.map(plugins.square, items, on_result=seen.append)
        assert out[0] == 9 and out[2] == 0 and out[3] == 25 and out[5] == 16
        assert out[1] == RunFailure("ArithmeticError: negative input -1")
        assert out[4] == RunFailure("ArithmeticError: negative input -2")
        assert sum(seen) == len(items)


def test_a_dead_local_worker_is_a_clear_error() -> None:
    with LocalExecutor(jobs=2) as executor, pytest.raises(ExecutorError, match="died"):
        executor.map(plugins.die, [0, 1, 2, 3])


#: a parent that starts a pool of two workers on hour-long runs and says when they are busy
BUSY_PARENT = """\
import sys, time
from cpih_net.sim.executor import LocalExecutor
pool = LocalExecutor(jobs=2)
runs = pool.map_unordered(time.sleep, [3600.0] * 6)
pool._processes(2).submit(print, "up", flush=True).result()
print("busy", flush=True)
for _ in runs:
    pass
"""


def _descendants(pid: int) -> set[int]:
    out: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            kids = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            continue
        out.update(map(int, kids))
        todo.extend(map(int, kids))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_the_workers_die_with_a_parent_killed_by_sigkill() -> None:
    """Killing ``cpih campaign`` or ``cpih sweep`` with SIGKILL used to leave its spawned workers
    running their hour-long queue (seen in session 6: two workers at 160 % CPU beside CI)."""
    import os
    import signal
    import time

    parent = subprocess.Popen([sys.executable, "-c", BUSY_PARENT], cwd=ROOT,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        for _ in range(2):
            parent.stdout.readline()
        workers = _descendants(parent.pid)
        assert len(workers) >= 2  # the two workers (and the resource tracker)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30
        while any(map(_alive, workers)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(map(_alive, workers)), [w for w in workers if _alive(w)]
    finally:
        if parent.poll() is None:
            parent.kill()


def test_executor_arguments_are_checked() -> None:
    with pytest.raises(ExecutorError):
        LocalExecutor(jobs=0)
    with pytest.raises(ExecutorError):
        LocalExecutor(chunk_size=0)
    assert check_address("127.0.0.1:8786") == "tcp://127.0.0.1:8786"
    assert check_address("tcp://[::1]:8786") == "tcp://[::1]:8786"
    for bad in ("", "host", "host:", "host:99999", "http://host:80", "tcp://:8786", "a b:1"):
        with pytest.raises(ExecutorError, match="--scheduler"):
            check_address(bad)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_table_does_not_depend_on_completion_order(data: st.DataObject, tmp_path_factory:
                                                   pytest.TempPathFactory) -> None:
    base = scenario_from_dict({"rounds": 3, "agents": 5, "adversary": {"count": 1}})
    grid: dict[str, list[Any]] = {"rule.name": ["mean", "wmsr"], "rule.f": [1, -1]}
    seeds = [0, 1]
    n = 8
    order = data.draw(st.permutations(range(n)))
    twice = data.draw(st.lists(st.integers(0, n - 1), max_size=3))
    tmp = tmp_path_factory.mktemp("order")
    plain = write_table(run_sweep(base, grid, seeds, jobs=1, progress=False), tmp / "a.csv")
    shuffled = write_table(run_sweep(base, grid, seeds, progress=False,
                                     executor=ShuffledExecutor(order, twice)), tmp / "b.csv")
    assert plain.read_bytes() == shuffled.read_bytes()
    assert plain.read_text().count("\n") == n + 1 and ",error," in plain.read_text()


def test_sweep_table_is_the_same_bytes_in_process_and_on_the_pool(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = _scenario_file(tmp_path)
    one, two = tmp_path / "one.csv", tmp_path / "two.csv"
    assert main(["sweep", str(base), *SWEEP_GRID, "--out", str(one), "--jobs", "1",
                 "--no-progress"]) == 2
    assert main(["sweep", str(base), *SWEEP_GRID, "--out", str(two), "--jobs", "2",
                 "--chunk", "2", "--no-progress"]) == 2
    assert one.read_bytes() == two.read_bytes()
    text = one.read_text()
    assert "elapsed" not in text.splitlines()[0]
    assert text.count("RuntimeError: plug-in exploded") == 2  # seed 1 of the two valid points
    assert text.count("rule.alpha") >= 3  # the header and the invalid points' error messages
    err = capsys.readouterr().err
    assert "rerun: cpih simulate" in err


def test_timings_add_the_wall_clock_column(tmp_path: Path) -> None:
    base = tmp_path / "b.toml"
    base.write_text("rounds = 2\n")
    out = tmp_path / "t.csv"
    assert main(["sweep", str(base), "--out", str(out), "--jobs", "1", "--no-progress",
                 "--timings"]) == 0
    header, row = out.read_text().splitlines()
    assert header.split(",")[-2:] == ["elapsed", "error"] and float(row.split(",")[-2]) >= 0


def test_reproducer_of_a_failed_row_reruns_it(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    base = tmp_path / "b.toml"
    base.write_text("rounds = 2\n")
    out = tmp_path / "t.csv"
    assert main(["sweep", str(base), "--grid", "rule.alpha=0.5,7", "--out", str(out),
                 "--jobs", "1", "--no-progress", "--set", "agents=5"]) == 2
    err = capsys.readouterr().err
    command = next(line.split("rerun: ", 1)[1] for line in err.splitlines() if "rerun:" in line)
    words = shlex.split(command)
    assert words[:3] == ["cpih", "simulate", str(base)] and "agents=5" in words
    words[words.index("--out") + 1] = str(tmp_path / "repro")
    assert main(words[1:]) == 2  # the same invalid value, the same message
    assert "rule.alpha" in capsys.readouterr().err


def _run_python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, check=False)


def test_dask_is_never_imported_without_scheduler(tmp_path: Path) -> None:
    base = tmp_path / "b.toml"
    base.write_text("rounds = 2\n")
    code = f"""
import sys
from cpih_net.cli import main
assert main(["sweep", {str(base)!r}, "--out", {str(tmp_path / 't.csv')!r}, "--jobs", "2",
             "--no-progress", "--seeds", "3"]) == 0
assert main(["campaign", "--runs", "2", "--seed", "1", "--jobs", "2", "--quiet", "--dim", "1",
             "--out", {str(tmp_path / 'c')!r}]) == 0
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("dask", "distributed"))
print("loaded:", loaded)
"""
    done = _run_python(code)
    assert done.returncode == 0, done.stderr
    assert "loaded: []" in done.stdout
    assert (tmp_path / "t.csv").exists() and (tmp_path / "c" / "campaign.json").exists()


def test_scheduler_without_the_cluster_extra_is_one_line_and_exit_2(tmp_path: Path) -> None:
    base = tmp_path / "b.toml"
    base.write_text("rounds = 2\n")
    code = f"""
import sys
sys.modules["distributed"] = None  # as if cpih-net[cluster] were not installed
from cpih_net.cli import main
sys.exit(main(["sweep", {str(base)!r}, "--out", {str(tmp_path / 't.csv')!r},
               "--scheduler", "tcp://127.0.0.1:8786", "--no-progress"]))
"""
    done = _run_python(code)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "pip install 'cpih-net[cluster]'" in done.stderr


@pytest.mark.parametrize("options", [
    ["--chunk", "0"],
    ["--jobs", "2", "--scheduler", "tcp://127.0.0.1:8786"],
    ["--scheduler", "tcp//127.0.0.1"],
    ["--scheduler", "127.0.0.1:8786", "--scheduler-timeout", "0"],
])
def test_bad_execution_options_are_one_line_and_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], options: list[str]) -> None:
    base = tmp_path / "b.toml"
    base.write_text("rounds = 2\n")
    assert main(["sweep", str(base), "--out", str(tmp_path / "t.csv"), "--no-progress",
                 *options]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cpih sweep: error: ")
    assert main(["campaign", "--runs", "1", "--seed", "0", "--quiet", *options]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cpih campaign: error: ")


def test_fingerprint_tells_edited_sources_apart(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from cpih_net.sim.executor import environment_fingerprint

    package = tmp_path / "cpih_fp_probe"
    package.mkdir()
    (package / "__init__.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    first = environment_fingerprint(("cpih_net", "cpih_fp_probe"))
    assert set(first) == {"python", "machine", "numpy", "scipy", "cpih_net sources",
                          "cpih_fp_probe sources"}
    assert first == environment_fingerprint(("cpih_net", "cpih_fp_probe"))
    (package / "__init__.py").write_text("X = 2\n")
    second = environment_fingerprint(("cpih_net", "cpih_fp_probe"))
    assert second["cpih_fp_probe sources"] != first["cpih_fp_probe sources"]
    assert second["cpih_net sources"] == first["cpih_net sources"]
    assert environment_fingerprint(("no_such_package_here",))["no_such_package_here sources"] \
        == "missing"


@pytest.mark.slow  # (the default suite has the campaign's: test_campaign_scale.py)
def test_a_run_past_its_cpu_deadline_is_stopped_and_the_others_go_on() -> None:
    """A run that spins without end (as one stuck in C code does) is killed with its worker by
    the kernel after its budget of CPU seconds and gives a ``RunDeadline``; a fresh worker
    takes the rest of the chunk, and every other run's result is the one without a deadline."""
    from cpih_net.sim.executor import RunDeadline

    items = [0, 1, 2, 3, 4, 5]  # chunks [0, 1, 2] and [3, 4, 5]: 2 is run by a fresh worker
    with LocalExecutor(jobs=2, chunk_size=3, deadline=1) as executor:
        out = executor.map(plugins.spin, items)
    assert [out[k] for k in (0, 2, 3, 4, 5)] == [0, 2, 3, 4, 5]
    stopped = out[1]
    assert isinstance(stopped, RunDeadline) and stopped.seconds == 1
    assert "deadline" in stopped.error and "CPU seconds" in stopped.error


@pytest.mark.slow
def test_a_run_blocked_without_using_the_cpu_is_stopped_by_the_wall_clock() -> None:
    """Asleep for ever, a run never uses up a CPU budget: it is stopped after ``WALL_FACTOR``
    times the budget in wall-clock seconds (here 10 x 0.3 s)."""
    from cpih_net.sim.executor import WALL_FACTOR, RunDeadline

    with LocalExecutor(jobs=2, deadline=0.3) as executor:
        out = executor.map(plugins.nap, [0, 1, 2, 3])
    assert [out[k] for k in (0, 2, 3)] == [0, 2, 3]
    assert isinstance(out[1], RunDeadline) and f"{WALL_FACTOR * 0.3:g} wall-clock" in out[1].error


def test_a_worker_dead_of_something_else_is_still_a_clear_error_with_a_deadline() -> None:
    with LocalExecutor(jobs=2, deadline=60) as executor, pytest.raises(ExecutorError,
                                                                       match="died"):
        executor.map(plugins.die, [0, 1, 2, 3])
    with pytest.raises(ExecutorError, match="deadline"):
        LocalExecutor(deadline=0)


@pytest.mark.parametrize(("options", "says"), [
    (["--run-deadline", "5", "--scheduler", "tcp://127.0.0.1:1"], "not with --scheduler"),
    (["--run-deadline", "-1"], "must be >= 0"),
    (["--run-deadline", "nan"], "must be >= 0"),
])
def test_bad_run_deadlines_are_one_line_and_exit_2(capsys: pytest.CaptureFixture[str],
                                                   options: list[str], says: str) -> None:
    assert main(["campaign", "--runs", "1", "--seed", "0", "--quiet", *options]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cpih campaign: error: --run-deadline")
    assert says in err
