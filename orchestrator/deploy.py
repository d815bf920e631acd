"""Per-host bundles of a deployment: from an inventory and a scenario to what each machine needs.

One router per host; a host's agents and (on one host) the orchestrator connect to their local
router on loopback; routers connect to each other over mutually authenticated TLS. A bundle is
one directory per host::

    <host>/
      scenario.toml                the run's scenario (identical on every host)
      keys/<participant>/          one directory per participant on this host (mode 0700):
        <participant>.key            its Ed25519 private key (mode 0600)
        public.json                  the public keys of every participant of the run
      zenoh/router.json5           the router: client port on loopback, TLS port for the
                                   other routers, user/password authentication and access
                                   control (each participant may speak only on its own keys)
      zenoh/credentials.txt        the router's password dictionary (mode 0600): this host's
                                   participants and the routers that connect to it
      zenoh/<participant>.json5    a client configuration with its password (mode 0600)
      tls/ca.pem                   the run's CA certificate (its private key is not kept)
      tls/router.pem, router.key   this router's certificate (common name: the host's name)
      bin/<process>.sh             the exact command of each process, run from the bundle
      systemd/cpih-<run>-<process>.service
      commands.json                the same commands, machine-readable
      README.md                    what to start, in which order

No bundle holds another host's private keys or passwords. Every path inside a bundle is
relative to the bundle's root, which is every process's working directory.
"""

from __future__ import annotations

import json
import os
import secrets
import shlex
import shutil
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cpih_net.errors import InventoryError
from orchestrator.acl import ALL_MESSAGES, acl_rules
from orchestrator.inventory import Host, Inventory
from orchestrator.tls import CertificateAuthority

__all__ = ["SERVICE_RESULTS", "Bundle", "Process", "commands", "write_bundles"]

#: how long the orchestrator waits for every agent of every host to join
JOIN_TIMEOUT_S = 300.0

#: where the orchestrator of a per-service layout writes its results (a volume of its own)
SERVICE_RESULTS = "/results"


@dataclass(frozen=True)
class Process:
    """One process a bundle starts: its name (``router``, ``orchestrator``, ``agent-3``) and
    its command line, run from the bundle's root."""

    name: str
    argv: tuple[str, ...]


@dataclass(frozen=True)
class Bundle:
    """The bundle written for one host."""

    host: str
    directory: Path
    processes: tuple[Process, ...]

    def process(self, name: str) -> Process:
        """The process called ``name``."""
        return next(p for p in self.processes if p.name == name)


def _write_private(path: Path, data: str | bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data.encode() if isinstance(data, str) else data)


def _user(participant: str) -> str:
    return participant if participant == "orchestrator" else f"agent-{participant}"


def _process_name(participant: str) -> str:
    return participant if participant == "orchestrator" else f"agent-{participant}"


def _key_material(participants: Iterable[str]) -> tuple[dict[str, str], dict[str, str]]:
    """Fresh Ed25519 keys: ``(private hex by participant, public hex by participant)``."""
    from cpih_net.wire.signing import Signer

    private: dict[str, str] = {}
    public: dict[str, str] = {}
    for name in participants:
        signer = Signer.generate(0)
        private[name] = signer.seed.hex()
        public[name] = signer.public_hex()
    return private, public


def _write_keys(root: Path, participants: Iterable[str], private: Mapping[str, str],
                public: Mapping[str, str]) -> None:
    doc = json.dumps({"algorithm": "ed25519", "keys": dict(public)}, indent=2) + "\n"
    for name in participants:
        directory = root / "keys" / name
        directory.mkdir(parents=True, exist_ok=True)
        directory.chmod(0o700)
        _write_private(directory / f"{name}.key", private[name] + "\n")
        (directory / "public.json").write_text(doc, encoding="utf-8")


def router_acl(host: Host, n_agents: int, linked_hosts: Iterable[str]) -> dict[str, Any]:
    """The ``access_control`` section of ``host``'s router.

    The host's own participants get the per-participant rules of :func:`acl_rules` (each may
    speak only on its own keys); routers of linked hosts, recognised by the common name of
    their TLS certificate, may forward everything under ``cpih/``. Nobody else may do anything.
    """
    full = acl_rules(n_agents)
    local = {_user(p) for p in host.participants}
    policies = [p for p in full["policies"] if p["subjects"][0] in local]
    used = {r for p in policies for r in p["rules"]}
    rules = [r for r in full["rules"] if r["id"] in used]
    subjects = [s for s in full["subjects"] if s["id"] in local]
    peers = sorted(linked_hosts)
    if peers:
        rules.append({"id": "forward", "permission": "allow", "flows": ["ingress", "egress"],
                      "messages": list(ALL_MESSAGES), "key_exprs": ["cpih/**"]})
        subjects.append({"id": "routers", "cert_common_names": peers})
        policies.append({"id": "routers-policy", "subjects": ["routers"], "rules": ["forward"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _router_config(inventory: Inventory, host: Host, n_agents: int, password: str,
                   client_host: str) -> dict[str, Any]:
    outgoing = [inventory.host(link.target) for link in inventory.links
                if link.source == host.name]
    linked = {link.target if link.source == host.name else link.source
              for link in inventory.links if host.name in (link.source, link.target)}
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [f"tcp/{client_host}:{inventory.client_port}"]
                   + ([f"tls/0.0.0.0:{inventory.link_port}"] if linked else [])},
        "connect": {"endpoints": [f"tls/{h.address}:{inventory.link_port}" for h in outgoing],
                    # keep redialling a router that is down or cut off, forever
                    # redial a router that is down or cut off every second, forever: a link
                    # that heals is back well within a round timeout
                    "retry": {"period_init_ms": 250, "period_max_ms": 1000,
                              "period_increase_factor": 2}},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tx": {"lease": inventory.lease_ms}},
            "auth": {"usrpwd": {"user": f"router-{host.name}", "password": password,
                                "dictionary_file": "zenoh/credentials.txt"}},
        },
        "access_control": router_acl(host, n_agents, linked),
    }
    if linked:
        config["transport"]["link"]["tls"] = {
            "root_ca_certificate": "tls/ca.pem",
            "listen_private_key": "tls/router.key", "listen_certificate": "tls/router.pem",
            "connect_private_key": "tls/router.key", "connect_certificate": "tls/router.pem",
            "enable_mtls": True, "verify_name_on_connect": True,
        }
    return config


def _client_config(inventory: Inventory, user: str, password: str,
                   router_host: str) -> dict[str, Any]:
    return {"mode": "client",
            "connect": {"endpoints": [f"tcp/{router_host}:{inventory.client_port}"]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}


def commands(inventory: Inventory, host: Host, run_id: str, *,
             results: str = "results") -> tuple[Process, ...]:
    """The processes of ``host``: the router first, then its agents and the orchestrator."""
    run = ["scenario.toml", "--run-id", run_id, "--lease-ms", str(inventory.lease_ms),
           "--round-timeout", f"{inventory.round_timeout:g}",
           "--join-timeout", f"{JOIN_TIMEOUT_S:g}"]
    for override in inventory.overrides:
        run += ["--set", override]
    out = [Process("router", ("cpih", "router", "--config", "zenoh/router.json5"))]
    for agent in host.agents:
        out.append(Process(f"agent-{agent}", (
            "cpih", "agent", "--id", str(agent), *run,
            "--zenoh-config", f"zenoh/{agent}.json5", "--keys", f"keys/{agent}")))
    if host.orchestrator:
        out.append(Process("orchestrator", (
            "cpih", "orchestrate", *run, "--zenoh-config", "zenoh/orchestrator.json5",
            "--keys", "keys/orchestrator", "--out", results)))
    return tuple(out)


def _systemd_unit(run_id: str, process: Process, prefix: str) -> str:
    after = "" if process.name == "router" else (
        f"After=cpih-{run_id}-router.service\nRequires=cpih-{run_id}-router.service\n")
    once = process.name != "router"
    return (f"[Unit]\nDescription=cpih-net {run_id}: {process.name}\n{after}\n"
            f"[Service]\nWorkingDirectory={prefix}\n"
            f"ExecStart={shlex.join(process.argv)}\n"
            + ("Type=exec\nRestart=no\n" if once else "Type=exec\nRestart=on-failure\n")
            + "KillSignal=SIGTERM\nTimeoutStopSec=20\n"
            "\n[Install]\nWantedBy=multi-user.target\n")


def _readme(host: Host, run_id: str, processes: tuple[Process, ...], service: bool) -> str:
    what = (f"process {processes[0].name}" if service
            else f"host {host.name} ({host.address})")
    lines = [f"# cpih-net run {run_id}: bundle of {what}", "",
             "Copy this directory to where it runs, and only there: it holds private keys or",
             "passwords of its own participants. With cpih-net of the same version installed,",
             "start from this directory:", ""]
    lines += [f"    bin/{p.name}.sh &" if p.name == "router" else f"    bin/{p.name}.sh"
              for p in processes]
    lines += ["", "or install the units in systemd/ (their WorkingDirectory is where the bundle is "
              "expected to live) and `systemctl start` them, the router first.",
              "The router must be up before its processes start; the other hosts may start",
              f"in any order within {JOIN_TIMEOUT_S:g} s."]
    if any(p.name == "orchestrator" for p in processes):
        lines += ["", "The orchestrator runs here: its verdict is its exit code (0 held, 1 "
                  "violated, 2 could not be judged), its results go to results/."]
    return "\n".join(lines) + "\n"


def _prepare(directory: Path, replace: bool) -> None:
    """Make ``directory`` an empty bundle directory (emptied first with ``replace``)."""
    if directory.exists() and any(directory.iterdir()):
        if not replace:
            raise InventoryError(f"--out: {directory} is not empty (pass --replace to "
                                 f"overwrite an earlier run's bundles)")
        for child in directory.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    directory.mkdir(parents=True, exist_ok=True)
    directory.chmod(0o700)


def _write_processes(directory: Path, processes: tuple[Process, ...], run_id: str,
                     prefix: str) -> None:
    (directory / "bin").mkdir()
    (directory / "systemd").mkdir()
    for process in processes:
        script = directory / "bin" / f"{process.name}.sh"
        script.write_text("#!/bin/sh\n# generated by cpih deploy: run from the bundle's root\n"
                          f'cd "$(dirname "$0")/.." && exec {shlex.join(process.argv)}\n',
                          encoding="utf-8")
        script.chmod(0o755)
        (directory / "systemd" / f"cpih-{run_id}-{process.name}.service").write_text(
            _systemd_unit(run_id, process, prefix), encoding="utf-8")
    (directory / "commands.json").write_text(json.dumps(
        {"run_id": run_id, "processes": [{"name": p.name, "argv": list(p.argv)}
                                         for p in processes]}, indent=2) + "\n",
        encoding="utf-8")


def _chown_tree(root: Path, owner: tuple[int, int]) -> None:
    for path in [root, *root.rglob("*")]:
        os.chown(path, *owner, follow_symlinks=False)


def write_bundles(inventory: Inventory, out: str | os.PathLike[str], *, run_id: str,
                  n_agents: int, prefix: str | None = None, layout: str = "host",
                  owner: tuple[int, int] | None = None, replace: bool = False) -> list[Bundle]:
    """Write the bundles of ``inventory`` into ``out``: one per host, or one per process.

    Parameters
    ----------
    inventory : Inventory
        Validated; its agents must match the scenario's (checked here).
    out : path-like
        Directory to write the bundles into, one subdirectory each.
    run_id : str
        The run's id (the same in every process).
    n_agents : int
        The scenario's number of agents.
    prefix : str, optional
        Where the bundles will live on their hosts, for the systemd units
        (default ``/opt/cpih-net/<run_id>``).
    layout : {"host", "service"}
        ``"host"``: one bundle per host (router and local processes share it; they reach
        the router on loopback). ``"service"``: for containers on one network (a one-host
        inventory): bundles ``router``, ``orchestrator`` and ``agent-<i>``, each holding only
        what its process needs; the router listens on every interface and the others reach
        it as ``router``.
    owner : (uid, gid), optional
        Give every written file to this user (containers that run as a user of their own).
    replace : bool
        Empty bundle directories that hold an earlier run's files instead of refusing.

    Raises
    ------
    InventoryError
        If the inventory does not place the scenario's agents, or a bundle directory is not
        empty (without ``replace``).
    """
    inventory.check_agents(n_agents)
    if layout not in ("host", "service"):
        raise InventoryError(f"layout must be 'host' or 'service', got {layout!r}")
    if layout == "service" and len(inventory.hosts) != 1:
        raise InventoryError(f"hosts: a per-service layout (docker-compose) needs an inventory "
                             f"with one host, got {len(inventory.hosts)}")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    prefix = prefix or f"/opt/cpih-net/{run_id}"
    participants = [str(a) for a in range(n_agents)] + ["orchestrator"]
    private, public = _key_material(participants)
    ca = CertificateAuthority.create(run_id)
    router_password = {h.name: secrets.token_hex(16) for h in inventory.hosts}
    bundles: list[Bundle] = []
    for host in inventory.hosts:
        service = layout == "service"
        passwords = {_user(p): secrets.token_hex(16) for p in host.participants}
        incoming = [link.source for link in inventory.links if link.target == host.name]
        dictionary = dict(passwords) | {f"router-{h}": router_password[h] for h in incoming}
        router = _router_config(inventory, host, n_agents, router_password[host.name],
                                "0.0.0.0" if service else "127.0.0.1")
        processes = commands(inventory, host, run_id,
                             results=SERVICE_RESULTS if service else "results")
        # which directory each piece goes to: the host's, or each process's own
        homes = {p.name: root / (p.name if service else host.name) for p in processes}
        for directory in dict.fromkeys(homes.values()):
            _prepare(directory, replace)
        router_home = homes["router"]
        _write_private(router_home / "zenoh" / "credentials.txt",
                       "".join(f"{u}:{p}\n" for u, p in dictionary.items()))
        _write_private(router_home / "zenoh" / "router.json5",
                       "// generated by cpih deploy\n" + json.dumps(router, indent=2) + "\n")
        if any(host.name in (link.source, link.target) for link in inventory.links):
            issued = ca.issue(host.name, (host.address,))
            (router_home / "tls").mkdir()
            (router_home / "tls" / "ca.pem").write_bytes(ca.certificate_pem)
            (router_home / "tls" / "router.pem").write_bytes(issued.certificate_pem)
            _write_private(router_home / "tls" / "router.key", issued.private_key_pem)
        for participant in host.participants:
            home = homes[_process_name(participant)]
            shutil.copyfile(inventory.scenario, home / "scenario.toml")
            _write_keys(home, (participant,), private, public)
            client = _client_config(inventory, _user(participant), passwords[_user(participant)],
                                    "router" if service else "127.0.0.1")
            _write_private(home / "zenoh" / f"{participant}.json5",
                           json.dumps(client, indent=2) + "\n")
        for directory in dict.fromkeys(homes.values()):
            mine = tuple(p for p in processes if homes[p.name] == directory)
            place = f"{prefix}/{directory.name}"
            _write_processes(directory, mine, run_id, place)
            (directory / "README.md").write_text(_readme(host, run_id, mine, service),
                                                 encoding="utf-8")
            if owner is not None:
                _chown_tree(directory, owner)
            bundles.append(Bundle(directory.name, directory, mine))
    return bundles
