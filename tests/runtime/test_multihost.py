"""`cpih deploy` bundles, used as they are, on three hosts made of network namespaces: a router
per host from its bundle, routers linked over mutually authenticated TLS, agents split across
the hosts, the orchestrator on one of them; then a real link cut in the middle of a run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cpih_net.cli import main as cpih
from cpih_net.sim.checks import HullDistance
from cpih_net.sim.engine import simulate
from cpih_net.sim.results import read_trajectories
from cpih_net.sim.scenario import load_scenario
from orchestrator.launcher import Child, ProcessGroup
from tests.runtime.netns import Mesh, mesh, set_link

ROOT = Path(__file__).resolve().parents[2]

SCENARIO = """
name = "three-hosts"
seed = 11
rounds = {rounds}
agents = 6
dim = 2
[imprecision]
size = 0.4
[rule]
name = "cpih"
[adversary]
count = 1
strategy = "equivocate"
"""


def inventory_text(net: Mesh, scenario: Path, round_timeout: float = 5) -> str:
    placement = [([0, 1], True), ([2, 3], False), ([4, 5], False)]
    hosts = "".join(
        f'\n[[hosts]]\nname = "host-{i}"\naddress = "{address}"\nagents = {agents}\n'
        f'orchestrator = {"true" if orch else "false"}\n'
        for i, (address, (agents, orch)) in enumerate(zip(net.addresses, placement, strict=True)))
    return f'scenario = "{scenario}"\nrun_id = "three-hosts"\nlease_ms = 1000\n' \
           f'round_timeout = {round_timeout}\n{hosts}'


def argv_of(bundle: Path, name: str) -> list[str]:
    """The process's command from the bundle's commands.json, with ``cpih`` as this Python."""
    doc = json.loads((bundle / "commands.json").read_text())
    argv: list[str] = next(p["argv"] for p in doc["processes"] if p["name"] == name)
    assert argv[0] == "cpih"
    return [sys.executable, "-m", "cpih_net.cli", *argv[1:]]


def start_bundles(group: ProcessGroup, net: Mesh, out: Path, logs: Path) -> Child:
    """Start every process of every bundle inside its host; return the orchestrator."""
    # the bundle is the working directory: import this checkout's code, whatever is installed
    env = os.environ | {"CPIH_ZYGOTE": "0", "PYTHONPATH": str(ROOT)}
    for i, ns in enumerate(net.namespaces):
        bundle = out / f"host-{i}"
        router = group.start(f"router-{i}", argv_of(bundle, "router"), cwd=bundle,
                             prefix=["ip", "netns", "exec", ns], stdout=subprocess.PIPE,
                             log_path=logs / f"router-{i}.log", env=env)
        assert router.process.stdout is not None
        line = router.process.stdout.readline()
        assert line.startswith(b"READY"), (logs / f"router-{i}.log").read_text()
    orchestrator = None
    for i, ns in enumerate(net.namespaces):
        bundle = out / f"host-{i}"
        doc = json.loads((bundle / "commands.json").read_text())
        for process in doc["processes"][1:]:
            child = group.start(process["name"], argv_of(bundle, process["name"]), cwd=bundle,
                                prefix=["ip", "netns", "exec", ns], env=env,
                                log_path=logs / f"{process['name']}.log")
            if process["name"] == "orchestrator":
                orchestrator = child
    assert orchestrator is not None
    return orchestrator


def deploy(tmp_path: Path, net: Mesh, rounds: int,
           round_timeout: float = 5) -> tuple[Path, Path]:
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(SCENARIO.format(rounds=rounds))
    inventory = tmp_path / "inventory.toml"
    inventory.write_text(inventory_text(net, scenario, round_timeout))
    out = tmp_path / "bundles"
    assert cpih(["deploy", str(inventory), "--out", str(out)]) == 0
    return scenario, out


def logs_of(logs: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(logs.glob("*.log")))


def test_bundles_hold_only_their_hosts_private_keys(tmp_path: Path) -> None:
    with mesh(3) as net:
        _, out = deploy(tmp_path, net, rounds=3)
    expected = {"host-0": {"0", "1", "orchestrator"}, "host-1": {"2", "3"},
                "host-2": {"4", "5"}}
    for host, names in expected.items():
        keys = sorted(p.name for p in (out / host).rglob("*.key"))
        assert keys == sorted([f"{n}.key" for n in names] + ["router.key"]), keys
        for name in names:
            key = out / host / "keys" / name / f"{name}.key"
            assert (key.stat().st_mode & 0o077) == 0
            assert sorted(p.name for p in key.parent.iterdir()) == [f"{name}.key", "public.json"]
        text = "".join(p.read_text(errors="replace") for p in (out / host).rglob("*")
                       if p.is_file())
        others = [h for h in expected if h != host]
        for other in others:  # no other host's private key bytes, nor its clients' passwords
            for name in expected[other]:
                secret = (out / other / "keys" / name / f"{name}.key").read_text().strip()
                assert secret not in text
        assert "BEGIN PRIVATE KEY" in (out / host / "tls" / "router.key").read_text()
        ca = (out / host / "tls" / "ca.pem").read_text()
        assert ca == (out / "host-0" / "tls" / "ca.pem").read_text()


def run_checked(group: ProcessGroup, orchestrator: Child, logs: Path, timeout: float) -> int:
    try:
        return orchestrator.process.wait(timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the orchestrator did not finish in {timeout} s\n{logs_of(logs)}")


def test_three_hosts_with_tls_equal_the_simulator(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    with mesh(3) as net, ProcessGroup() as group:
        scenario, out = deploy(tmp_path, net, rounds=12)
        orchestrator = start_bundles(group, net, out, logs)
        code = run_checked(group, orchestrator, logs, 240)
        assert code in (0, 2), logs_of(logs)  # held (0), or no agreement threshold set (2)
    results = out / "host-0" / "results"
    summary = json.loads((results / "summary.json").read_text())
    assert summary["runtime"]["rounds_completed"] == 12, logs_of(logs)
    assert summary["runtime"]["lost_reports"] == []
    states, _ = read_trajectories(results / "trajectories.csv")
    expected = simulate(load_scenario(scenario)).states
    assert np.array_equal(states, expected)


def _rounds_done(results: Path) -> int:
    history = results / "history.jsonl"
    return sum(1 for _ in history.open()) if history.exists() else 0


def _cut_later(net: Mesh, links: list[tuple[int, int]], results: Path, at_round: int,
               seconds: float, done: threading.Event, record: list[int]) -> None:
    """Take ``links`` down once the run has ``at_round`` rounds, for ``seconds``; record the
    rounds done when the links went down and when they came back."""
    deadline = time.monotonic() + 200
    while not done.is_set() and time.monotonic() < deadline:
        if _rounds_done(results) >= at_round:
            break
        time.sleep(0.02)
    if done.is_set():
        return
    for i, j in links:
        set_link(net, i, j, up=False)
    record.append(_rounds_done(results))
    done.wait(seconds)
    for i, j in links:
        set_link(net, i, j, up=True)
    record.append(_rounds_done(results))


@pytest.mark.slow
@pytest.mark.parametrize(("links", "seconds", "equal"), [
    ([(0, 1)], 0.5, True),           # one link, shorter than the 1 s lease: TCP holds it all
    ([(0, 1)], 4.0, True),           # one link, longer: the routers route through host 2
    ([(1, 0), (1, 2)], 4.0, False),  # host 1 cut off from both others for 4 leases
], ids=["short-cut", "long-cut", "isolated-host"])
def test_a_link_cut_between_hosts_mid_run(tmp_path: Path, links: list[tuple[int, int]],
                                          seconds: float, equal: bool) -> None:
    """A real cut (veths down, then up) in the middle of a run. The run ends, judged, with
    every report in and the normal agents in their initial hull. A cut that leaves a path, or
    is shorter than the lease, loses nothing: the trajectories are the simulator's. A host cut
    off for longer than the lease is seen to leave (its liveliness is gone and the router
    confirms it): the others carry on without its agents' messages for a round or two, safely
    (the CPIH guard), so the trajectories may leave the simulator's."""
    logs = tmp_path / "logs"
    rounds = 40
    record: list[int] = []
    with mesh(3) as net, ProcessGroup() as group:
        # the round timeout leaves room for a cut (4 s) and the routers' redial (<= 1 s)
        _, out = deploy(tmp_path, net, rounds=rounds, round_timeout=12)
        results = out / "host-0" / "results"
        orchestrator = start_bundles(group, net, out, logs)
        done = threading.Event()
        cutter = threading.Thread(target=_cut_later,
                                  args=(net, links, results, 8, seconds, done, record), daemon=True)
        cutter.start()
        try:
            code = run_checked(group, orchestrator, logs, 300)
        finally:
            done.set()
            cutter.join(30)
    assert len(record) == 2 and record[0] < rounds, record  # the cut came mid-run
    assert code in (0, 2), logs_of(logs)
    summary = json.loads((results / "summary.json").read_text())
    assert summary["runtime"]["rounds_completed"] == rounds, logs_of(logs)
    assert summary["runtime"]["lost_reports"] == [], logs_of(logs)
    states, _ = read_trajectories(results / "trajectories.csv")
    normal = [i for i in range(6) if i not in summary["byzantine"]]
    assert len(normal) == 5
    # whatever the cut did to the messages, the normal agents stayed in their initial hull
    excursion = HullDistance(states[0, normal])(states[:, normal].reshape(-1, 2)).max()
    assert excursion <= 1e-9, excursion
    if equal:  # nothing was lost: the rounds waited for the cut, the run is the simulator's
        assert np.array_equal(states,
                              simulate(load_scenario(tmp_path / "scenario.toml")).states)
    assert summary["safety"]["held"] is True



def test_a_router_of_another_deployment_cannot_join(tmp_path: Path) -> None:
    """Host 2 runs a bundle of another `cpih deploy` of the same inventory: its certificate is
    signed by another CA and its passwords are other ones, so the TLS links to it fail and the
    orchestrator reports its agents missing (exit 2) instead of running without them."""
    logs = tmp_path / "logs"
    with mesh(3) as net, ProcessGroup() as group:
        _, out = deploy(tmp_path, net, rounds=5)
        inventory = tmp_path / "inventory.toml"
        other = tmp_path / "other"
        assert cpih(["deploy", str(inventory), "--out", str(other)]) == 0
        (out / "host-2").rename(tmp_path / "host-2-unused")
        (other / "host-2").rename(out / "host-2")
        for bundle in out.iterdir():  # a short join timeout: this run cannot complete
            doc = json.loads((bundle / "commands.json").read_text())
            for process in doc["processes"]:
                argv = process["argv"]
                if "--join-timeout" in argv:
                    argv[argv.index("--join-timeout") + 1] = "8"
            (bundle / "commands.json").write_text(json.dumps(doc))
        orchestrator = start_bundles(group, net, out, logs)
        code = run_checked(group, orchestrator, logs, 120)
    text = (logs / "orchestrator.log").read_text()
    assert code == 2, logs_of(logs)
    assert "did not join" in text and "[4, 5]" in text, text
