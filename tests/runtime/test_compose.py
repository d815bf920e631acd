"""docker-compose.yml: generated from deploy/compose/inventory.toml and kept in sync; every file
it references exists; each service mounts only its own bundle; and every service's command,
run the way compose would (one network namespace per service, service names resolved through
/etc/netns/<ns>/hosts, each volume a directory, each working directory its mount), completes a
run equal to the simulator's."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from cpih_net.cli import COMMANDS
from cpih_net.cli import main as cpih
from cpih_net.sim.engine import simulate
from cpih_net.sim.results import read_trajectories
from cpih_net.sim.scenario import load_scenario
from orchestrator.compose import compose_text
from orchestrator.inventory import load_inventory
from orchestrator.launcher import ProcessGroup
from tests.runtime.netns import lan

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
INVENTORY = "deploy/compose/inventory.toml"


def services() -> dict[str, dict]:
    return yaml.safe_load(COMPOSE.read_text())["services"]


def test_compose_file_is_the_generated_one() -> None:
    inventory = load_inventory(ROOT / INVENTORY)
    n = load_scenario(inventory.scenario, inventory.overrides).agents
    assert COMPOSE.read_text() == compose_text(inventory, INVENTORY, n_agents=n), \
        f"regenerate: cpih deploy {INVENTORY} --compose docker-compose.yml"


def test_compose_file_is_valid_for_docker_compose() -> None:
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip("docker-compose is not installed (Debian: apt-get install docker-compose)")
    done = subprocess.run([exe, "-f", str(COMPOSE), "config", "--quiet"], capture_output=True,
                          text=True, check=False, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr


def parse_command(argv: list[str]) -> argparse.Namespace:
    """Parse ``cpih ARGV`` exactly as the dispatcher does (argparse exits 2 on errors)."""
    module_name, _ = COMMANDS[argv[0]]
    parser = argparse.ArgumentParser(prog=f"cpih {argv[0]}")
    importlib.import_module(module_name).configure(parser)
    return parser.parse_args(argv[1:])


def test_each_service_mounts_only_its_own_bundle() -> None:
    svc = services()
    runners = {name for name in svc if name != "bundles"}
    assert {"router", "orchestrator"} <= runners
    agents = sorted(int(n.removeprefix("agent-")) for n in runners if n.startswith("agent-"))
    assert agents == list(range(len(agents))) and agents
    for name in runners:
        volumes = svc[name]["volumes"]
        bundles = [v for v in volumes if v.startswith("bundle-")]
        assert bundles == [f"bundle-{name}:/bundle:ro"], (name, volumes)
        assert svc[name]["working_dir"] == "/bundle"
        assert all(v.startswith(("bundle-", "results:")) for v in volumes), volumes
    # the bundles service alone sees every bundle
    assert sorted(svc["bundles"]["volumes"]) == sorted(
        f"bundle-{n}:/bundles/{n}" for n in runners)
    # the router runs the access-control configuration of its bundle
    assert svc["router"]["command"] == ["router", "--config", "zenoh/router.json5"]


def test_every_file_the_compose_file_references_exists() -> None:
    svc = services()
    ns = parse_command(svc["bundles"]["command"])
    inventory = load_inventory(ROOT / ns.inventory)  # /app is the project's checkout
    assert inventory.scenario.is_file()
    assert (ROOT / "Dockerfile").is_file()
    docker = (ROOT / "Dockerfile").read_text()
    for copied in re.findall(r"^COPY (\S+) ", docker, flags=re.MULTILINE):
        assert (ROOT / copied).exists(), copied
    assert "COPY deploy" in docker  # the bundles service reads the inventory from the image
    for name, service in svc.items():
        if name != "bundles":
            parse_command(service["command"])  # every command parses with the real CLI


def _translate(value: str, mounts: dict[str, Path]) -> str:
    """A container path as the directory that stands for its mount here."""
    for target in sorted(mounts, key=len, reverse=True):
        if value == target or value.startswith(target + "/"):
            return str(mounts[target]) + value[len(target):]
    return value


def _mounts(service: dict, volumes: Path) -> dict[str, Path]:
    """Container path -> the directory standing for it: each named volume a directory under
    ``volumes``, bind mounts the project's own paths, ``/app`` the checkout (the image's copy),
    and a parent of mounts (``/bundles``) a directory of links to them."""
    out: dict[str, Path] = {"/app": ROOT}
    for volume in service.get("volumes", []):
        source, target = volume.split(":")[:2]
        out[target] = (ROOT / source) if source.startswith(".") else volumes / source
        out[target].mkdir(parents=True, exist_ok=True)
    for target in list(out):
        parent = str(Path(target).parent)
        if parent != "/" and parent not in out:
            out[parent] = volumes / ("root" + parent.replace("/", "_"))
            out[parent].mkdir(parents=True, exist_ok=True)
        if parent in out and parent != "/":
            link = out[parent] / Path(target).name
            if not link.exists():
                link.symlink_to(out[target], target_is_directory=True)
    return out


def _argv(service: dict, mounts: dict[str, Path]) -> list[str]:
    return [sys.executable, "-m", "cpih_net.cli",
            *(_translate(a, mounts) for a in service["command"])]


def test_compose_services_complete_a_run(tmp_path: Path) -> None:
    svc = services()
    volumes = tmp_path / "volumes"
    env = os.environ | {"CPIH_ZYGOTE": "0", "PYTHONPATH": str(ROOT)}
    logs = tmp_path / "logs"
    logs.mkdir()
    # 1. the bundles service, run to completion first (depends_on: service_completed_successfully)
    mounts = _mounts(svc["bundles"], volumes)
    done = subprocess.run(_argv(svc["bundles"], mounts), cwd=_translate("/app", mounts), env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    runners = [n for n in svc if n != "bundles"]
    with lan(runners) as spaces, ProcessGroup() as group:
        children = {}
        for name in ["router", *[n for n in runners if n != "router"]]:
            service = svc[name]
            mounts = _mounts(service, volumes)
            children[name] = group.start(
                name, _argv(service, mounts), cwd=_translate(service["working_dir"], mounts),
                prefix=["ip", "netns", "exec", spaces[name]], env=env,
                log_path=logs / f"{name}.log",
                stdout=subprocess.PIPE if name == "router" else None)
            if name == "router":
                stdout = children[name].process.stdout
                assert stdout is not None
                assert stdout.readline().startswith(b"READY"), (logs / "router.log").read_text()
        try:
            code = children["orchestrator"].process.wait(300)
        except subprocess.TimeoutExpired:
            pytest.fail("the compose run did not finish\n" + "\n".join(
                p.read_text()[-2000:] for p in logs.glob("*.log")))
    assert code == 0, "\n".join(p.read_text()[-2000:] for p in logs.glob("*.log"))
    results = volumes / "results"
    summary = json.loads((results / "summary.json").read_text())
    inventory = load_inventory(ROOT / INVENTORY)
    scenario = load_scenario(inventory.scenario, inventory.overrides)
    assert summary["runtime"]["rounds_completed"] == scenario.rounds
    assert summary["runtime"]["lost_reports"] == []
    states, _ = read_trajectories(results / "trajectories.csv")
    assert np.array_equal(states, simulate(scenario).states)


def test_the_compose_bundles_are_per_service(tmp_path: Path) -> None:
    out = tmp_path / "b"
    assert cpih(["deploy", str(ROOT / INVENTORY), "--out", str(out), "--layout", "service"]) == 0
    keys = {p.parent.parent.parent.name: p.name for p in out.rglob("*.key")}
    assert keys == {"orchestrator": "orchestrator.key",
                    **{f"agent-{i}": f"{i}.key" for i in range(6)}}
    router = out / "router"
    assert not list(router.rglob("*.key"))
    config = json.loads((router / "zenoh" / "router.json5").read_text().split("\n", 1)[1])
    assert config["access_control"]["enabled"] is True
    assert config["access_control"]["default_permission"] == "deny"
    # a second run into the same volumes needs --replace, and then holds fresh keys
    assert cpih(["deploy", str(ROOT / INVENTORY), "--out", str(out), "--layout", "service"]) == 2
    before = (out / "agent-0" / "keys" / "0" / "0.key").read_text()
    assert cpih(["deploy", str(ROOT / INVENTORY), "--out", str(out), "--layout", "service",
                 "--replace"]) == 0
    assert (out / "agent-0" / "keys" / "0" / "0.key").read_text() != before
