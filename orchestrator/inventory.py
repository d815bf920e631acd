"""The inventory of a deployment: which hosts there are, how their routers reach each other and
which participants run on each.

An inventory is a TOML file::

    scenario = "examples/paper/cpih-delta-1.toml"   # relative to the inventory file
    run_id = "lab-paper"                            # optional: a fresh id when left out

    [[hosts]]
    name = "lab-a"               # letters, digits, '-' and '_'
    address = "192.0.2.10"       # where the other hosts' routers reach this one
    agents = [0, 1]
    orchestrator = true          # exactly one host runs the orchestrator

    [[hosts]]
    name = "lab-b"
    address = "192.0.2.11"
    agents = [2, 3, 4, 5]

    [[links]]                    # optional; when left out every pair of hosts is linked
    from = "lab-b"               # lab-b's router connects to lab-a's
    to = "lab-a"

Optional top-level fields: ``client_port`` (default 7447, where a host's own processes reach
its router on loopback), ``link_port`` (default 7448, the TLS port routers listen on for each
other), ``lease_ms`` (Zenoh transport lease of every process, default 2000),
``round_timeout`` (seconds, default 10) and ``overrides`` (scenario fields to override, as
``cpih run --set`` takes them: ``overrides = ["rounds=500"]``).

Every error names the field it is about (``hosts[1].agents: agent 3 is placed twice ...``).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cpih_net.errors import InventoryError

__all__ = ["Host", "Inventory", "Link", "inventory_from_dict", "load_inventory"]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,39}$")
_ADDRESS = re.compile(r"^[A-Za-z0-9.:_-]{1,253}$")
_TOP_FIELDS = {"scenario", "run_id", "hosts", "links", "client_port", "link_port", "lease_ms",
               "round_timeout", "overrides"}
_HOST_FIELDS = {"name", "address", "agents", "orchestrator"}
_LINK_FIELDS = {"from", "to"}


@dataclass(frozen=True)
class Host:
    """One machine of a deployment.

    Parameters
    ----------
    name : str
        The host's name in the inventory (also its router's TLS common name).
    address : str
        IP address or DNS name the other hosts' routers connect to.
    agents : tuple of int
        The agents that run on this host.
    orchestrator : bool
        Whether the orchestrator runs here.
    """

    name: str
    address: str
    agents: tuple[int, ...]
    orchestrator: bool = False

    @property
    def participants(self) -> tuple[str, ...]:
        """Key-file names of every participant on this host (agents, then the orchestrator)."""
        return tuple(str(a) for a in self.agents) + (("orchestrator",) if self.orchestrator else ())


@dataclass(frozen=True)
class Link:
    """A router-to-router link: ``source``'s router connects to ``target``'s over TLS."""

    source: str
    target: str


@dataclass(frozen=True)
class Inventory:
    """A validated inventory (see the module docstring for the file format)."""

    scenario: Path
    hosts: tuple[Host, ...]
    links: tuple[Link, ...]
    run_id: str | None = None
    client_port: int = 7447
    link_port: int = 7448
    lease_ms: int = 2000
    round_timeout: float = 10.0
    overrides: tuple[str, ...] = ()

    @property
    def orchestrator_host(self) -> Host:
        """The host that runs the orchestrator."""
        return next(h for h in self.hosts if h.orchestrator)

    def host(self, name: str) -> Host:
        """The host called ``name``."""
        for h in self.hosts:
            if h.name == name:
                return h
        raise KeyError(name)

    def host_of_agent(self, agent: int) -> Host:
        """The host agent ``agent`` runs on."""
        return next(h for h in self.hosts if agent in h.agents)

    def check_agents(self, count: int) -> None:
        """Check that the hosts place agents ``0 .. count - 1``, each exactly once.

        Raises
        ------
        InventoryError
            Naming the agents that are missing or out of range.
        """
        placed = sorted(a for h in self.hosts for a in h.agents)
        extra = [a for a in placed if a >= count]
        if extra:
            raise InventoryError(f"hosts: agents {_ranges(extra)} are placed, but the scenario "
                                 f"has only {count} agents (0 to {count - 1})")
        missing = sorted(set(range(count)) - set(placed))
        if missing:
            raise InventoryError(f"hosts: agents {_ranges(missing)} of the scenario's {count} "
                                 f"are placed on no host")


def _ranges(values: Sequence[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0–2, 5"``."""
    out: list[str] = []
    start = prev = None
    for v in sorted(values):
        if start is None:
            start = prev = v
        elif prev is not None and v == prev + 1:
            prev = v
        else:
            out.append(f"{start}" if start == prev else f"{start}–{prev}")
            start = prev = v
    if start is not None:
        out.append(f"{start}" if start == prev else f"{start}–{prev}")
    return ", ".join(out)


def _unknown(where: str, doc: Mapping[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise InventoryError(f"{where}: unknown field {unknown[0]!r} "
                             f"(expected one of {', '.join(sorted(allowed))})")


def _port(doc: Mapping[str, Any], field: str, default: int) -> int:
    value = doc.get(field, default)
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 65535:
        raise InventoryError(f"{field}: must be a port number from 1 to 65535, got {value!r}")
    return value


def _host(index: int, doc: Any) -> Host:
    where = f"hosts[{index}]"
    if not isinstance(doc, Mapping):
        raise InventoryError(f"{where}: must be a table, got {type(doc).__name__}")
    _unknown(where, doc, _HOST_FIELDS)
    name = doc.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise InventoryError(f"{where}.name: must be 1 to 40 letters, digits, '-' or '_' "
                             f"(starting with a letter or digit), got {name!r}")
    address = doc.get("address")
    if not isinstance(address, str) or not _ADDRESS.match(address):
        raise InventoryError(f"{where}.address: must be an IP address or host name, "
                             f"got {address!r}")
    agents = doc.get("agents", [])
    if not isinstance(agents, list) or not all(
            isinstance(a, int) and not isinstance(a, bool) for a in agents):
        raise InventoryError(f"{where}.agents: must be a list of agent ids, got {agents!r}")
    if any(a < 0 for a in agents):
        raise InventoryError(f"{where}.agents: agent ids are 0 or more, got {agents!r}")
    twice = sorted({a for a in agents if agents.count(a) > 1})
    if twice:
        raise InventoryError(f"{where}.agents: agent {_ranges(twice)} is listed twice")
    orchestrator = doc.get("orchestrator", False)
    if not isinstance(orchestrator, bool):
        raise InventoryError(f"{where}.orchestrator: must be true or false, got {orchestrator!r}")
    if not agents and not orchestrator:
        raise InventoryError(f"{where}: host {name!r} runs no agent and not the orchestrator")
    return Host(name, address, tuple(sorted(agents)), orchestrator)


def inventory_from_dict(doc: Mapping[str, Any], *, base: Path | None = None) -> Inventory:
    """Validate a parsed inventory.

    Parameters
    ----------
    doc : mapping
        The TOML document.
    base : Path, optional
        Directory that a relative ``scenario`` path is relative to (default: the working
        directory).

    Raises
    ------
    InventoryError
        Naming the offending field.

    Examples
    --------
    >>> inv = inventory_from_dict({"scenario": "s.toml", "hosts": [
    ...     {"name": "a", "address": "10.0.0.1", "agents": [0, 1], "orchestrator": True},
    ...     {"name": "b", "address": "10.0.0.2", "agents": [2]}]})
    >>> [h.name for h in inv.hosts], [(l.source, l.target) for l in inv.links]
    (['a', 'b'], [('b', 'a')])
    >>> inventory_from_dict({"scenario": "s.toml", "hosts": [
    ...     {"name": "a", "address": "10.0.0.1", "agents": [0], "orchestrator": True},
    ...     {"name": "b", "address": "10.0.0.2", "agents": [0]}]})
    Traceback (most recent call last):
    ...
    cpih_net.errors.InventoryError: hosts[1].agents: agent 0 is already placed on host 'a'
    """
    if not isinstance(doc, Mapping):
        raise InventoryError("inventory: must be a table")
    _unknown("inventory", doc, _TOP_FIELDS)
    scenario = doc.get("scenario")
    if not isinstance(scenario, str) or not scenario:
        raise InventoryError(f"scenario: must be the path of a scenario file, got {scenario!r}")
    path = Path(scenario)
    if not path.is_absolute() and base is not None:
        path = base / path
    run_id = doc.get("run_id")
    if run_id is not None and (not isinstance(run_id, str) or not _NAME.match(run_id)):
        raise InventoryError(f"run_id: must be 1 to 40 letters, digits, '-' or '_', got {run_id!r}")
    raw_hosts = doc.get("hosts")
    if not isinstance(raw_hosts, list) or not raw_hosts:
        raise InventoryError("hosts: must be a non-empty list of [[hosts]] tables")
    hosts: list[Host] = []
    owner: dict[int, str] = {}
    for index, raw in enumerate(raw_hosts):
        host = _host(index, raw)
        if any(h.name == host.name for h in hosts):
            raise InventoryError(f"hosts[{index}].name: host {host.name!r} is listed twice")
        if any(h.address == host.address for h in hosts):
            raise InventoryError(f"hosts[{index}].address: {host.address!r} is already the "
                                 f"address of another host")
        for agent in host.agents:
            if agent in owner:
                raise InventoryError(f"hosts[{index}].agents: agent {agent} is already placed "
                                     f"on host {owner[agent]!r}")
            owner[agent] = host.name
        hosts.append(host)
    orchestrators = [h.name for h in hosts if h.orchestrator]
    if len(orchestrators) != 1:
        raise InventoryError(f"hosts: exactly one host must have orchestrator = true, "
                             f"got {len(orchestrators)} ({', '.join(orchestrators) or 'none'})")
    names = [h.name for h in hosts]
    links = _links(doc.get("links"), names)
    _check_connected(names, links)
    round_timeout = doc.get("round_timeout", 10.0)
    if (isinstance(round_timeout, bool) or not isinstance(round_timeout, int | float)
            or not math.isfinite(round_timeout) or not 0 < round_timeout <= 3600):
        raise InventoryError(f"round_timeout: must be seconds in (0, 3600], got {round_timeout!r}")
    lease = doc.get("lease_ms", 2000)
    if isinstance(lease, bool) or not isinstance(lease, int) or not 100 <= lease <= 600_000:
        raise InventoryError(f"lease_ms: must be milliseconds from 100 to 600000, got {lease!r}")
    client_port = _port(doc, "client_port", 7447)
    link_port = _port(doc, "link_port", 7448)
    if client_port == link_port:
        raise InventoryError("link_port: must differ from client_port")
    overrides = doc.get("overrides", [])
    if not isinstance(overrides, list) or not all(
            isinstance(o, str) and "=" in o for o in overrides):
        raise InventoryError(f"overrides: must be a list of 'field=value' strings, "
                             f"got {overrides!r}")
    return Inventory(path, tuple(hosts), links, run_id, client_port, link_port, lease,
                     float(round_timeout), tuple(overrides))


def _links(raw: Any, names: list[str]) -> tuple[Link, ...]:
    if raw is None:  # every pair, the later host connecting to the earlier one
        return tuple(Link(names[j], names[i]) for i in range(len(names))
                     for j in range(i + 1, len(names)))
    if not isinstance(raw, list):
        raise InventoryError("links: must be a list of [[links]] tables")
    out: list[Link] = []
    for index, item in enumerate(raw):
        where = f"links[{index}]"
        if not isinstance(item, Mapping):
            raise InventoryError(f"{where}: must be a table")
        _unknown(where, item, _LINK_FIELDS)
        for field in ("from", "to"):
            if item.get(field) not in names:
                raise InventoryError(f"{where}.{field}: unknown host {item.get(field)!r} "
                                     f"(hosts are {', '.join(names)})")
        link = Link(item["from"], item["to"])
        if link.source == link.target:
            raise InventoryError(f"{where}: a host cannot link to itself ({link.source!r})")
        if any({link.source, link.target} == {o.source, o.target} for o in out):
            raise InventoryError(f"{where}: hosts {link.source!r} and {link.target!r} are "
                                 f"already linked")
        out.append(link)
    return tuple(out)


def _check_connected(names: list[str], links: tuple[Link, ...]) -> None:
    reached = {names[0]}
    grew = True
    while grew:
        grew = False
        for link in links:
            ends = {link.source, link.target}
            if ends & reached and not ends <= reached:
                reached |= ends
                grew = True
    cut = [n for n in names if n not in reached]
    if cut:
        raise InventoryError(f"links: hosts {', '.join(cut)} cannot reach host {names[0]!r}: "
                             f"the router links must connect every host")


def load_inventory(path: str | Path) -> Inventory:
    """Read and validate an inventory file (see the module docstring).

    Raises
    ------
    InventoryError
        If the file cannot be read, is not TOML, or a field is wrong.
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InventoryError(f"cannot read inventory {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise InventoryError(f"inventory {path} is not valid TOML: {exc}") from exc
    return inventory_from_dict(doc, base=path.parent)
