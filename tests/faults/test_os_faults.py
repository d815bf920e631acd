"""Link faults made by the kernel: network namespaces, veth links cut and healed, one-way cuts
(root only; skipped with the reason elsewhere). Real sockets, real ``cpih run`` processes."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.netns import ROUTER_PORT, available, ip, star

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(available() is not None,
                                reason=f"no network namespaces: {available()}")

LISTEN = ("import socket\ns = socket.socket()\n"
          "s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n"
          f"s.bind(('0.0.0.0', {ROUTER_PORT}))\ns.listen(50)\n"
          "while True:\n    c, _ = s.accept()\n    c.close()\n")


def _reaches(prefix: list[str], address: str) -> bool:
    code = (f"import socket\nsocket.create_connection(('{address}', {ROUTER_PORT}), "
            "timeout=2).close()")
    return subprocess.run([*prefix, sys.executable, "-c", code], capture_output=True,
                          timeout=60).returncode == 0


def _namespaces(tag: str) -> list[str]:
    return [line.split()[0] for line in ip("netns", "list").stdout.splitlines()
            if line.startswith(tag)]


def test_veth_cuts_isolate_one_agent_and_one_way_cuts_one_direction() -> None:
    with star(3, tag="cqt") as net:
        listener = subprocess.Popen([*net.prefix(None), sys.executable, "-c", LISTEN])
        try:
            deadline = time.monotonic() + 30
            while not _reaches(net.prefix(0), net.router_address):
                assert time.monotonic() < deadline, "the listener never came up"
                time.sleep(0.2)
            assert _reaches([], net.router_address)  # the host reaches the hub
            net.set_link(1, False)
            assert not _reaches(net.prefix(1), net.router_address)  # cut off ...
            assert _reaches(net.prefix(2), net.router_address)  # ... and only it
            net.set_link(1, True)
            assert _reaches(net.prefix(1), net.router_address)  # healed
            net.one_way(2, True)
            assert not _reaches(net.prefix(2), net.router_address)
            # the other direction still crosses: the route from the hub to agent 2 is intact
            route = ip("-n", net.hub, "route", "get", net._address(2)).stdout
            assert f"{net.tag}h2" in route
            net.one_way(2, False)
            assert _reaches(net.prefix(2), net.router_address)
        finally:
            listener.kill()
            listener.wait(10)
        assert len(_namespaces("cqt")) == 4
    assert _namespaces("cqt") == []  # every namespace removed, with its veth pairs
    assert net.host_device not in ip("-br", "link").stdout


@pytest.mark.slow
def test_cpih_run_with_kernel_link_faults(tmp_path: Path) -> None:
    """Agent 1's veth down in rounds 3..4: its liveliness is really lost (the orchestrator
    lists it down), the run goes on with bounded waits, and once the links heal nothing is
    lost: every round has every normal report, and the verdict is the simulator's."""
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "cpih_net.cli", "run",
                           str(ROOT / "examples" / "faults" / "os-links.toml"), "--netns",
                           # a round timeout of several leases (1 s): the router notices the
                           # cut well inside the round, however loaded the machine
                           "--out", str(out), "--round-timeout", "4", "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "pass" and summary["safety"]["held"]
    assert summary["runtime"]["lost_reports"] == []
    rounds = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()
              if json.loads(line).get("type") == "round"]
    assert [r["round"] for r in rounds] == list(range(1, 11))
    assert any(1 in r["down"] for r in rounds if r["round"] in (3, 4))  # liveliness lost
    assert all(1 not in r["down"] for r in rounds if r["round"] >= 6)  # and back
    journal = [json.loads(line) for line in (out / "faults.jsonl").read_text().splitlines()]
    acts = {(e["kind"], e["action"]) for e in journal}
    assert {("link_down", "inject"), ("link_down", "heal"), ("link_oneway", "inject"),
            ("link_oneway", "heal"), ("router_restart", "heal")} <= acts


#: kernel cuts under a rule that moves every agent every round: agent 1 cut off both ways in
#: rounds 3..4, what agent 2 sends blackholed in rounds 6..7
KERNEL_CUTS = """
name = "kernel-cuts-equal"
seed = 4
rounds = 8
agents = 5
dim = 2
[imprecision]
kind = "box"
size = 0.3
[rule]
name = "wmsr"
[adversary]
count = 1
strategy = "drift"
[checks]
max_final_diameter = 100.0
[[inject.faults]]
kind = "link_down"
targets = [1]
start = 3
stop = 5
[[inject.faults]]
kind = "link_oneway"
targets = [2]
start = 6
stop = 8
"""


@pytest.mark.slow
def test_kernel_cuts_give_the_simulators_values(tmp_path: Path) -> None:
    """Real veth cuts (``--netns``): the receivers take nothing the simulator says they do not
    hear, so every row is the simulator's, bit for bit, but for what cannot be: the
    ``link_oneway`` target's reports of its cut rounds never reach the orchestrator (it is
    recorded down, with its last reported state), while the simulator has it moving. From the
    heal on it is the simulator's again (its next report carries its true state; ``drift``
    reads only the initial states, so the adversary's stale view of it changes nothing)."""
    import numpy as np

    from cpih_net.sim.engine import simulate
    from cpih_net.sim.results import read_trajectories
    from cpih_net.sim.scenario import load_scenario

    scenario = tmp_path / "cuts.toml"
    scenario.write_text(KERNEL_CUTS)
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "cpih_net.cli", "run", str(scenario),
                           "--netns", "--out", str(out), "--round-timeout", "4", "--quiet"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    expected = simulate(load_scenario(scenario))
    states, _ = read_trajectories(out / "trajectories.csv")
    rounds = {r["round"]: r for r in map(json.loads, (out / "history.jsonl").read_text()
                                         .splitlines()) if r.get("type") == "round"}
    for r in range(expected.states.shape[0]):
        if r in (6, 7):  # agent 2's reports were blackholed: its last reported state stands
            others = [i for i in range(5) if i != 2]
            assert np.array_equal(states[r, others], expected.states[r, others]), r
            assert 2 in rounds[r]["down"] or 2 in rounds[r]["missing"]
            assert np.array_equal(states[r, 2], states[5, 2])
        else:
            assert np.array_equal(states[r], expected.states[r]), f"round {r} differs"
    assert not np.array_equal(expected.states[7, 2], expected.states[5, 2])  # it did move
