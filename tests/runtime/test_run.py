"""Whole distributed runs: ``cpih run`` end to end, equivalence with ``cpih simulate``, an agent
written from the protocol document alone, and cleanup on Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from cpih_net.sim.engine import simulate
from cpih_net.sim.results import read_trajectories
from cpih_net.sim.scenario import load_scenario
from cpih_net.wire.keys import new_run_id
from orchestrator.launcher import ProcessGroup, python_command
from tests.runtime.conftest import HERE

ROOT = HERE.parents[1]


def processes_mentioning(token: str) -> list[int]:
    """Live processes whose command line contains ``token`` (the run id makes it unique)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ")
                state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if token.encode() in cmd and state != "Z":
                found.append(int(entry))
    return found


def write_scenario(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


SMALL = """
name = "small"
seed = 11
rounds = 4
agents = 5
dim = 2
[imprecision]
kind = "box"
size = 0.4
[rule]
name = "cpih"
[adversary]
count = 1
strategy = "equivocate"
[checks]
max_final_diameter = 100.0
"""

EQUIVOCATING = """
name = "equivocating"
seed = 5
rounds = 6
agents = 10
dim = 2
[imprecision]
kind = "box"
size = 0.3
[rule]
name = "cpih"
[adversary]
count = 2
strategy = "equivocate"
"""


def cpih_run(scenario: Path, out: Path, run_id: str, *extra: str,
             timeout: float = 240) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(
            python_command("-m", "cpih_net.cli", "run", str(scenario), "--out", str(out),
                           "--run-id", run_id, *extra),
            capture_output=True, text=True, timeout=timeout, check=False)
    finally:
        assert processes_mentioning(run_id) == [], "cpih run left processes behind"


def assert_same_as_simulator(scenario: Path, out: Path, overrides: tuple[str, ...] = ()
                             ) -> None:
    expected = simulate(load_scenario(scenario, overrides))
    states, byzantine = read_trajectories(out / "trajectories.csv")
    assert byzantine == expected.byzantine
    assert states.shape == expected.states.shape
    np.testing.assert_allclose(states, expected.states, rtol=0, atol=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == expected.verdict
    assert summary["safety"]["held"] == expected.safety.held
    assert summary["agreement"]["final_diameter"] == pytest.approx(
        expected.agreement.final_diameter, abs=1e-9)


def test_cpih_run_small_scenario(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "small.toml", SMALL)
    out = tmp_path / "out"
    done = cpih_run(scenario, out, "runtest-small")
    assert done.returncode == 0, done.stderr
    assert "verdict: pass" in done.stdout
    assert "4/4 rounds" in done.stderr  # the progress bar
    summary = json.loads((out / "summary.json").read_text())
    runtime = summary["runtime"]
    assert runtime["transport"] == "zenoh" and runtime["signing"] == "ed25519"
    assert runtime["rounds_completed"] == 4 and runtime["lost_reports"] == []
    assert runtime["rejected_by_orchestrator"] == {}
    assert all(v == {} for v in runtime["rejected_by_agents"].values())
    assert {p.name for p in (out / "logs").iterdir()} == {
        "router.log", "orchestrator.log", *(f"agent-{i}.log" for i in range(5))}
    assert_same_as_simulator(scenario, out)


def test_equivalence_with_several_equivocating_adversaries(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "eq.toml", EQUIVOCATING)
    out = tmp_path / "out"
    done = cpih_run(scenario, out, "runtest-equiv", "--seed", "9", "--quiet")
    assert done.returncode == 2, done.stderr  # no agreement threshold: "unknown"
    assert_same_as_simulator(scenario, out, ("seed=9",))


def paper_scenarios() -> list[Path]:
    return sorted((ROOT / "examples" / "paper").glob("*.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("scenario", paper_scenarios() or [None])
def test_equivalence_paper_scenario(scenario: Path | None, tmp_path: Path) -> None:
    if scenario is None:
        pytest.skip("examples/paper/ has no scenario file yet")
    out = tmp_path / "out"
    rounds = min(load_scenario(scenario).rounds, 30)
    done = cpih_run(scenario, out, "runtest-paper", "--rounds", str(rounds), "--quiet",
                    timeout=600)
    assert done.returncode in (0, 1, 2), done.stderr
    assert_same_as_simulator(scenario, out, (f"rounds={rounds}",))


@pytest.mark.parametrize("count", [1, 2, 3, 5, 8, 19])
def test_the_conformance_agents_round_statements_verify_with_the_reference(count: int) -> None:
    """The Merkle trees and round statements of section 7.2 as written from the document
    (conformance_agent.round_envelopes) are what the reference verifies and tags check."""
    import importlib.util

    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from cpih_net.wire.links import LinkKeys
    from cpih_net.wire.messages import decode
    from cpih_net.wire.signing import KeyRing, Signer, verify_envelope

    spec = importlib.util.spec_from_file_location("conformance_agent",
                                                  HERE / "conformance_agent.py")
    assert spec is not None and spec.loader is not None
    agent = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(agent)
    signers = {i: Signer(i, bytes([i + 1]) * 32) for i in range(count + 1)}
    ring = KeyRing({i: s.public_bytes() for i, s in signers.items()})
    raw = {str(i): s.public_bytes() for i, s in signers.items()}
    links = agent.link_keys("conf-run", 0, signers[0].seed, raw)
    values = {k: [float(k), -1.0] for k in range(1, count + 1)}
    envelopes = agent.round_envelopes("conf-run", 0, 7, values,
                                      Ed25519PrivateKey.from_private_bytes(signers[0].seed),
                                      links)
    assert sorted(envelopes) == sorted(values)
    for k, data in envelopes.items():
        env = decode(data)
        assert env.message.receiver == k and list(env.message.value) == values[k]
        verify_envelope(ring, env)  # the reference: leaf, path, root, statement, signature
        assert LinkKeys("conf-run", signers[k], ring).check(0, k, env.signed, env.signature,
                                                            env.tag, env.path)


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_conformance_agent_written_from_the_protocol_document(
        tmp_path: Path, router: str, group: ProcessGroup, signed: bool) -> None:
    """Agent 2 is tests/runtime/conformance_agent.py: zenoh + msgpack (+ cryptography and
    hashlib when signed: it checks the per-link tags of section 4.1 and tags its own STATE
    messages), no project code."""
    from cpih_net.wire.messages import ORCHESTRATOR
    from cpih_net.wire.signing import bundle_dir, write_bundles

    n, rounds, alpha = 4, 3, 0.5
    x0 = [[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [4.0, 4.0]]
    states_toml = ", ".join(f"[{a}, {b}]" for a, b in x0)
    scenario = write_scenario(tmp_path / "c.toml", f"""
name = "conformance"
rounds = {rounds}
agents = {n}
dim = 2
[initial]
distribution = "explicit"
states = [{states_toml}]
[rule]
name = "mean"
alpha = {alpha}
""")
    text = (HERE / "conformance_agent.py").read_text()
    assert "cpih_net" not in text.replace("no cpih_net import", "")
    keys = tmp_path / "keys"
    if signed:
        write_bundles(keys, [*range(n), ORCHESTRATOR])
    run_id = "runtest-conf-tagged" if signed else "runtest-conf"
    external = group.start("doc-agent", python_command(
        str(HERE / "conformance_agent.py"), router, run_id, "2", str(n), str(rounds),
        str(bundle_dir(keys, 2)) if signed else "none", "mean", str(alpha), *map(str, x0[2])),
        log_path=tmp_path / "doc-agent.log")
    out = tmp_path / "out"
    done = cpih_run(scenario, out, run_id, "--connect", router,
                    *(("--keys", str(keys)) if signed else ("--unsigned",)),
                    "--external", "2", "--quiet")
    assert external.process.wait(60) == 0, (tmp_path / "doc-agent.log").read_text()
    assert done.returncode == 2, done.stderr  # judged "unknown": no agreement threshold
    summary = json.loads((out / "summary.json").read_text())
    runtime = summary["runtime"]
    assert runtime["rounds_completed"] == rounds and runtime["lost_reports"] == []
    assert runtime["rejected_by_orchestrator"] == {}
    assert all(v == {} for v in runtime["rejected_by_agents"].values())
    assert_same_as_simulator(scenario, out)


def test_conformance_agent_is_the_byzantine_agent_of_a_signed_cpih_run(
        tmp_path: Path, router: str, group: ProcessGroup) -> None:
    """Agent 4, Byzantine (strategy static), is tests/runtime/conformance_agent.py with its own
    key bundle: signed joins, verified openings, signed STATE messages, a signed leave."""
    from cpih_net.wire.messages import ORCHESTRATOR
    from cpih_net.wire.signing import bundle_dir, write_bundles

    point = [2.5, -1.0]
    scenario = write_scenario(tmp_path / "c.toml", f"""
name = "conformance-signed"
seed = 4
rounds = 5
agents = 5
dim = 2
[imprecision]
kind = "box"
size = 0.4
[rule]
name = "cpih"
[adversary]
count = 1
ids = [4]
strategy = "static"
params = {{ point = [{point[0]}, {point[1]}] }}
[checks]
max_final_diameter = 100.0
""")
    keys = tmp_path / "keys"
    write_bundles(keys, [*range(5), ORCHESTRATOR])
    external = group.start("doc-agent", python_command(
        str(HERE / "conformance_agent.py"), router, "runtest-conf-signed", "4", "5", "5",
        str(bundle_dir(keys, 4)), "static", *map(str, point)),
        log_path=tmp_path / "doc-agent.log")
    out = tmp_path / "out"
    done = cpih_run(scenario, out, "runtest-conf-signed", "--connect", router, "--keys",
                    str(keys), "--external", "4", "--quiet")
    assert external.process.wait(60) == 0, (tmp_path / "doc-agent.log").read_text()
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    runtime = summary["runtime"]
    assert runtime["signing"] == "ed25519"
    assert runtime["rounds_completed"] == 5 and runtime["lost_reports"] == []
    assert runtime["unheard_states"] == 0  # every normal agent heard agent 4 every round
    assert all(v == {} for v in runtime["rejected_by_agents"].values())
    assert runtime["rejected_control"] == {} and runtime["unsigned_control"] == {}
    assert_same_as_simulator(scenario, out)


def test_ctrl_c_stops_every_process(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "long.toml", SMALL.replace("rounds = 4", "rounds = 100000"))
    run_id = new_run_id("runtest-ctrlc")
    proc = subprocess.Popen(
        python_command("-m", "cpih_net.cli", "run", str(scenario), "--out", str(tmp_path / "o"),
                       "--run-id", run_id), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
        start_new_session=True)
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # wait until rounds are running
            if b"rounds" in line and b"/100000" in line:
                break
        assert len(processes_mentioning(run_id)) >= 7  # cpih run, router?, orchestrator, 5 agents
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 2
        deadline = time.monotonic() + 10
        while processes_mentioning(run_id) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert processes_mentioning(run_id) == []
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid in processes_mentioning(run_id):
            os.kill(pid, signal.SIGKILL)


def test_bad_arguments_exit_2(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "s.toml", SMALL)
    done = subprocess.run(python_command("-m", "cpih_net.cli", "run", str(scenario), "--out",
                                         str(tmp_path / "o"), "--connect", "nonsense"),
                          capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 2 and "endpoint" in done.stderr
    done = subprocess.run(python_command("-m", "cpih_net.cli", "run", str(scenario), "--out",
                                         str(tmp_path / "o"), "--external", "1"),
                          capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 2 and "--external needs" in done.stderr

