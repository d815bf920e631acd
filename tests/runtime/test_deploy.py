"""Deployment: a run across Linux network namespaces, where the router is reachable only over
veth links (the compose file and the bundles have tests of their own: test_compose.py,
test_multihost.py)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from cpih_net.sim.engine import simulate
from cpih_net.sim.results import read_trajectories
from cpih_net.sim.scenario import load_scenario
from orchestrator.launcher import ProcessGroup, free_port, python_command
from tests.runtime.conftest import HERE

ROOT = HERE.parents[1]


def test_init_keys_writes_one_private_bundle_per_participant(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text("agents = 3\nrounds = 2\n")
    done = subprocess.run(python_command(
        "-m", "cpih_net.cli", "orchestrate", str(scenario), "--run-id", "k", "--keys",
        str(tmp_path / "keys"), "--init-keys", "--out", str(tmp_path / "o")),
        capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 0, done.stderr
    from cpih_net.wire.signing import KeyRing, Signer, check_bundle

    ring = KeyRing.load(tmp_path / "keys")
    for who, name in [(0, "0"), (1, "1"), (2, "2"), (-1, "orchestrator")]:
        bundle = tmp_path / "keys" / name
        assert sorted(p.name for p in bundle.iterdir()) == [f"{name}.key", "public.json"]
        assert bundle.stat().st_mode & 0o777 == 0o700
        assert (bundle / f"{name}.key").stat().st_mode & 0o777 == 0o600
        check_bundle(bundle, who)
        signer = Signer.load(bundle, who)
        ring.verify(who, b"x", signer.sign(b"x"))
    # the flat directory of every key, as before, is refused: it would hand out all keys
    from cpih_net.errors import InvalidInputError
    from cpih_net.wire.signing import generate_keys

    generate_keys(tmp_path / "flat", [0, 1, -1])
    with pytest.raises(InvalidInputError, match="other participants"):
        check_bundle(tmp_path / "flat", 0)
    (tmp_path / "keys" / "0").chmod(0o755)
    with pytest.raises(InvalidInputError, match="readable by others"):
        check_bundle(tmp_path / "keys" / "0", 0)


# --------------------------------------------------------------------------- namespaces
def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=False)


@contextlib.contextmanager
def namespaces(count: int) -> Iterator[list[tuple[str, str]]]:
    """``count`` namespaces, each joined to this one by a veth pair on its own /30 subnet.

    Yields ``(namespace, host_address)`` pairs and removes everything afterwards, also when the
    test fails. Only addresses of these links are ever used.
    """
    if shutil.which("ip") is None:
        pytest.skip("the ip command (iproute2) is not installed")
    tag = f"cpt{os.getpid() % 100000}"
    made: list[str] = []
    spaces: list[tuple[str, str]] = []
    try:
        for i in range(count):
            ns, host_if, ns_if = f"{tag}n{i}", f"{tag}h{i}", f"{tag}p{i}"
            host_ip, ns_ip = f"10.213.{i}.1", f"10.213.{i}.2"
            first = _ip("netns", "add", ns)
            if first.returncode != 0:
                if i == 0:
                    pytest.skip(f"cannot create network namespaces here: {first.stderr.strip()}")
                raise RuntimeError(f"ip netns add {ns}: {first.stderr.strip()}")
            made.append(ns)
            for step in [("link", "add", host_if, "type", "veth", "peer", "name", ns_if),
                         ("link", "set", ns_if, "netns", ns),
                         ("addr", "add", f"{host_ip}/30", "dev", host_if),
                         ("link", "set", host_if, "up"),
                         ("-n", ns, "addr", "add", f"{ns_ip}/30", "dev", ns_if),
                         ("-n", ns, "link", "set", ns_if, "up"),
                         ("-n", ns, "link", "set", "lo", "up")]:
                done = _ip(*step)
                if done.returncode != 0:
                    if i == 0:
                        pytest.skip(f"cannot set up veth links: {done.stderr.strip()}")
                    raise RuntimeError(f"ip {' '.join(step)}: {done.stderr.strip()}")
            spaces.append((ns, host_ip))
        yield spaces
    finally:
        for i, ns in enumerate(made):
            _ip("link", "del", f"{tag}h{i}")  # removes both ends of the pair
            _ip("netns", "del", ns)


def test_run_across_network_namespaces(tmp_path: Path) -> None:
    n = 4
    scenario = tmp_path / "ns.toml"
    scenario.write_text(f"""
name = "netns"
seed = 2
rounds = 4
agents = {n}
dim = 2
[imprecision]
size = 0.3
[rule]
name = "cpih"
""")
    with namespaces(n) as spaces, ProcessGroup() as group:
        port = free_port()
        # the router listens on loopback (for the orchestrator) and on each veth host address
        # only: each agent reaches it solely over its own link
        listen = ["--listen", f"tcp/127.0.0.1:{port}"]
        for _, host_ip in spaces:
            listen += ["--listen", f"tcp/{host_ip}:{port}"]
        router = group.start("router", python_command("-m", "cpih_net.net.router", *listen),
                             log_path=tmp_path / "router.log", stdout=subprocess.PIPE)
        assert router.process.stdout is not None
        assert router.process.stdout.readline().startswith(b"READY")
        common = [str(scenario), "--run-id", "netns-run", "--unsigned", "--join-timeout", "60"]
        orch = group.start("orchestrator", python_command(
            "-m", "cpih_net.cli", "orchestrate", *common, "--connect", f"tcp/127.0.0.1:{port}",
            "--out", str(tmp_path / "out")), log_path=tmp_path / "orchestrator.log")
        agents = [group.start(f"agent-{i}", python_command(
            "-m", "cpih_net.cli", "agent", "--id", str(i), *common,
            "--connect", f"tcp/{host_ip}:{port}"), prefix=["ip", "netns", "exec", ns],
            log_path=tmp_path / f"agent-{i}.log") for i, (ns, host_ip) in enumerate(spaces)]
        code = orch.process.wait(180)
        logs = {p.name: p.read_text() for p in tmp_path.glob("*.log")}
        assert code == 2, logs  # no agreement threshold: judged "unknown", but complete
        for child in agents:
            assert child.process.wait(60) == 0, logs
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["runtime"]["rounds_completed"] == 4
    assert summary["runtime"]["lost_reports"] == []
    states, _ = read_trajectories(tmp_path / "out" / "trajectories.csv")
    expected = simulate(load_scenario(scenario)).states
    assert abs(states - expected).max() <= 1e-9
