"""Test hosts made of Linux network namespaces (root only; skipped with a reason elsewhere).

:func:`mesh` makes ``count`` namespaces joined pairwise by veth links, a full mesh: host ``i``
has the address ``10.216.<tag>.<i + 1>`` on its loopback and reaches every other host over the
direct veth link to it, so taking one link down (:func:`set_link`) cuts exactly two hosts
apart while both still reach the third. :func:`lan` joins namespaces to one bridge, like the
network of a docker-compose project, and writes ``/etc/netns/<ns>/hosts`` so that service names
resolve. Only these addresses are ever used, and everything is removed afterwards, also when the
test fails.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

__all__ = ["Mesh", "lan", "mesh", "set_link"]


from orchestrator.netns import claim_subnet, remove_leftovers  # a subnet of our own
from orchestrator.netns import ip as _ip  # one place runs ip; the run's namespaces live there


def _must(*args: str, first: bool = False) -> None:
    done = _ip(*args)
    if done.returncode != 0:
        if first:
            pytest.skip(f"cannot make network namespaces here (ip {' '.join(args)}: "
                        f"{done.stderr.strip()})")
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


def _check_tools() -> None:
    from orchestrator.netns import available

    reason = available()
    if reason is not None:
        pytest.skip(reason)


@dataclass(frozen=True)
class Mesh:
    """Hosts of :func:`mesh`: namespace names, addresses, and the veth of each pair."""

    namespaces: tuple[str, ...]
    addresses: tuple[str, ...]
    tag: str

    def link(self, i: int, j: int) -> tuple[str, str]:
        """``(namespace, device)`` of host ``i``'s end of the link to host ``j``."""
        return self.namespaces[i], f"{self.tag}v{i}{j}"


def set_link(net: Mesh, i: int, j: int, up: bool) -> None:
    """Take the link between hosts ``i`` and ``j`` down or up (both ends)."""
    for a, b in ((i, j), (j, i)):
        ns, dev = net.link(a, b)
        _must("-n", ns, "link", "set", "dev", dev, "up" if up else "down")
        if up:  # the on-link route goes with the device: put it back
            _ip("-n", ns, "route", "replace", f"{net.addresses[b]}/32", "dev", dev,
                "src", net.addresses[a])


@contextlib.contextmanager
def mesh(count: int) -> Iterator[Mesh]:
    """``count`` hosts, pairwise linked (see the module docstring)."""
    _check_tools()
    with claim_subnet("mesh") as subnet:
        tag = f"cm{subnet}"
        names = tuple(f"{tag}h{i}" for i in range(count))
        addresses = tuple(f"10.216.{subnet}.{i + 1}" for i in range(count))
        remove_leftovers(names)  # of a killed run on our subnet
        made: list[str] = []
        try:
            for i, ns in enumerate(names):
                _must("netns", "add", ns, first=i == 0)
                made.append(ns)
                _must("-n", ns, "link", "set", "lo", "up")
                _must("-n", ns, "addr", "add", f"{addresses[i]}/32", "dev", "lo")
            net = Mesh(names, addresses, tag)
            for i in range(count):
                for j in range(i + 1, count):
                    (ns_i, dev_i), (ns_j, dev_j) = net.link(i, j), net.link(j, i)
                    _must("link", "add", dev_i, "netns", ns_i, "type", "veth",
                          "peer", "name", dev_j, "netns", ns_j, first=(i, j) == (0, 1))
            for i in range(count):
                for j in range(count):
                    if i != j:
                        ns, dev = net.link(i, j)
                        _must("-n", ns, "link", "set", "dev", dev, "up")
                        _must("-n", ns, "route", "add", f"{addresses[j]}/32", "dev", dev,
                              "src", addresses[i])
            yield net
        finally:
            for ns in made:
                _ip("netns", "del", ns)  # removes the veth ends inside it, hence both ends


@contextlib.contextmanager
def lan(services: Sequence[str]) -> Iterator[dict[str, str]]:
    """One namespace per service, all on one bridge (itself in a namespace of its own, like a
    docker network), names resolved through ``/etc/netns/<ns>/hosts``; yields
    ``service -> namespace``."""
    _check_tools()
    with claim_subnet("lan") as subnet:
        tag = f"cl{subnet}"
        switch = f"{tag}sw"
        spaces = {s: f"{tag}s{i}" for i, s in enumerate(services)}
        remove_leftovers((switch, *spaces.values()))  # of a killed run on our subnet
        address = {s: f"10.217.{subnet}.{i + 2}" for i, s in enumerate(services)}
        hosts = "127.0.0.1 localhost\n" + "".join(f"{address[s]} {s}\n" for s in services)
        made: list[str] = []
        etc: list[Path] = []
        try:
            _must("netns", "add", switch, first=True)
            made.append(switch)
            _must("-n", switch, "link", "add", "br0", "type", "bridge")
            _must("-n", switch, "link", "set", "br0", "up")
            for i, service in enumerate(services):
                ns = spaces[service]
                _must("netns", "add", ns)
                made.append(ns)
                folder = Path("/etc/netns") / ns
                folder.mkdir(parents=True, exist_ok=True)
                (folder / "hosts").write_text(hosts, encoding="utf-8")
                etc.append(folder)
                port, inside = f"p{i}", f"eth{i}"
                _must("-n", switch, "link", "add", port, "type", "veth", "peer", "name", inside,
                      "netns", ns)
                _must("-n", switch, "link", "set", port, "master", "br0")
                _must("-n", switch, "link", "set", port, "up")
                _must("-n", ns, "link", "set", "lo", "up")
                _must("-n", ns, "addr", "add", f"{address[service]}/24", "dev", inside)
                _must("-n", ns, "link", "set", inside, "up")
            yield spaces
        finally:
            for ns in reversed(made):
                _ip("netns", "del", ns)
            for folder in etc:
                shutil.rmtree(folder, ignore_errors=True)
