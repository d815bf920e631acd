"""Network namespaces for a distributed run, and link faults made by the kernel in them.

:func:`star` builds the network of ``cpih run --netns``: the router in a *hub* namespace, one
namespace per agent, each joined to the hub by its own veth pair, and one more veth pair from
the hub to the host (where ``cpih run``, the orchestrator and the fault driver's watcher stay)::

    host ──veth── hub (router, 10.219.S.1) ──veth── agent 0 (10.219.S.2)
                                            ──veth── agent 1 (10.219.S.3) ...

Every agent reaches the others only through the router, so taking an agent's veth down
(:meth:`Star.set_link`) really cuts it off: its TCP session to the router stalls, its
liveliness token vanishes when the router's lease on it expires, and the messages it sends are
lost in the kernel, not dropped by the program. :meth:`Star.one_way` cuts one direction only,
with a ``blackhole`` route (the kernel discards what the agent sends to the router; what the
router sends still arrives). ``tc netem`` is used where the kernel has it
(:func:`orchestrator.faults.netem_support`).

Only addresses in ``10.219.0.0/16`` are used, the host end of the hub's veth is the only device
made outside the namespaces, and :meth:`Star.close` removes everything (deleting a namespace
removes the veth ends inside it, and with them their peers). :func:`available` says why
namespaces cannot be made (not root, no ``ip``) without making any.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Star", "available", "claim_subnet", "ip", "remove_leftovers", "star"]

#: the router's port inside the hub namespace (private to it)
ROUTER_PORT = 7447


def ip(*args: str) -> subprocess.CompletedProcess[str]:
    """``ip ARGS`` (never raises for a non-zero exit; bounded at 30 s)."""
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=False,
                          timeout=30)


def _must(*args: str) -> None:
    done = ip(*args)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


def available() -> str | None:
    """``None`` when network namespaces can be made here, else the reason they cannot."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN)"
    return None


@dataclass
class Star:
    """The namespaces of one run (see the module docstring).

    Attributes
    ----------
    tag : str
        Prefix of every namespace and device name of this run.
    hub : str
        The router's namespace.
    agents : tuple of str
        One namespace per agent.
    router_address : str
        Where the router listens, inside the hub.
    """

    tag: str
    hub: str
    agents: tuple[str, ...]
    router_address: str
    host_device: str
    made: list[str] = field(default_factory=list)
    cut: set[int] = field(default_factory=set)

    @property
    def endpoint(self) -> str:
        """The Zenoh endpoint of the router (reachable from the host and every agent)."""
        return f"tcp/{self.router_address}:{ROUTER_PORT}"

    def prefix(self, agent: int | None) -> list[str]:
        """The command prefix running a process in an agent's namespace (``None``: the hub)."""
        return ["ip", "netns", "exec", self.hub if agent is None else self.agents[agent]]

    def _devices(self, agent: int) -> tuple[str, str]:
        return f"{self.tag}x{agent}", f"{self.tag}h{agent}"

    def _address(self, agent: int) -> str:
        return self.router_address.rsplit(".", 1)[0] + f".{agent + 2}"

    def set_link(self, agent: int, up: bool) -> None:
        """Take an agent's veth link to the hub down (both ends) or up again."""
        inner, outer = self._devices(agent)
        _must("-n", self.agents[agent], "link", "set", "dev", inner, "up" if up else "down")
        _must("-n", self.hub, "link", "set", "dev", outer, "up" if up else "down")
        if up:  # the on-link routes go with the devices: put them back
            self._routes(agent)
            self.cut.discard(agent)
        else:
            self.cut.add(agent)

    def one_way(self, agent: int, cut: bool) -> None:
        """Discard (``cut``) or restore what ``agent`` sends to the router; the other direction
        is untouched (a ``blackhole`` route in the agent's namespace)."""
        inner, _ = self._devices(agent)
        if cut:
            _must("-n", self.agents[agent], "route", "replace", "blackhole",
                  f"{self.router_address}/32")
        else:
            _must("-n", self.agents[agent], "route", "replace", f"{self.router_address}/32",
                  "dev", inner, "src", self._address(agent))

    def _routes(self, agent: int) -> None:
        inner, outer = self._devices(agent)
        _must("-n", self.agents[agent], "route", "replace", f"{self.router_address}/32",
              "dev", inner, "src", self._address(agent))
        _must("-n", self.hub, "route", "replace", f"{self._address(agent)}/32", "dev", outer,
              "src", self.router_address)

    def close(self) -> None:
        """Delete every namespace of the run (idempotent); the veth pairs go with them."""
        while self.made:
            ip("netns", "del", self.made.pop())


#: how many subnets a claim can choose from (``20 .. 20 + SUBNETS - 1``)
SUBNETS = 200


@contextlib.contextmanager
def claim_subnet(space: str) -> Iterator[int]:
    """A subnet number in ``[20, 220)`` that no other holder of a claim on ``space`` uses
    until the ``with`` block ends (an exclusive ``flock`` on a file of the temporary
    directory, released by the kernel even if the holder is killed).

    Runs side by side (two checkouts, two test sessions) get different addresses and
    namespace names. The search starts at a place derived from the process id.

    Raises
    ------
    RuntimeError
        When every subnet is claimed.

    Examples
    --------
    >>> with claim_subnet("doc") as a, claim_subnet("doc") as b:
    ...     a != b and 20 <= min(a, b) and max(a, b) < 220
    True
    """
    folder = Path(tempfile.gettempdir()) / "cpih-netns-claims"
    folder.mkdir(mode=0o700, exist_ok=True)
    first = os.getpid() % SUBNETS
    for step in range(SUBNETS):
        subnet = 20 + (first + step) % SUBNETS
        handle = open(folder / f"{space}-{subnet}.lock", "a")  # noqa: SIM115 (held below)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        try:
            yield subnet
        finally:
            handle.close()  # releases the lock
        return
    raise RuntimeError(f"every one of the {SUBNETS} {space} subnets is in use")


def remove_leftovers(names: tuple[str, ...]) -> None:
    """Namespaces of these names left by a run that was killed (its claim is ours now)."""
    present = {line.split()[0] for line in ip("netns", "list").stdout.splitlines() if line}
    for name in names:
        if name in present:
            ip("netns", "del", name)


@contextlib.contextmanager
def star(agents: int, *, tag: str | None = None) -> Iterator[Star]:
    """The namespaces of a run of ``agents`` agents (on a subnet of its own:
    :func:`claim_subnet`); removed on leaving, also on an error.

    Raises
    ------
    RuntimeError
        When namespaces cannot be made (:func:`available` says why) or an ``ip`` step fails.
    """
    reason = available()
    if reason is not None:
        raise RuntimeError(f"cannot make network namespaces: {reason}")
    if not 1 <= agents <= 200:
        raise ValueError(f"agents must be in [1, 200], got {agents}")
    with claim_subnet("star") as subnet, _star(agents, tag or f"cq{subnet}", subnet,
                                                  own_names=tag is None) as net:
        yield net


@contextlib.contextmanager
def _star(agents: int, tag: str, subnet: int, *, own_names: bool) -> Iterator[Star]:
    net = Star(tag=tag, hub=f"{tag}hub", agents=tuple(f"{tag}a{i}" for i in range(agents)),
               router_address=f"10.219.{subnet}.1", host_device=f"{tag}r")
    host_address = f"10.219.{subnet}.254"
    if own_names:  # names of our claimed subnet: what is there was left by a killed run
        remove_leftovers((net.hub, *net.agents))
        ip("link", "del", net.host_device)
    try:
        _must("netns", "add", net.hub)
        net.made.append(net.hub)
        _must("-n", net.hub, "link", "set", "lo", "up")
        _must("-n", net.hub, "addr", "add", f"{net.router_address}/32", "dev", "lo")
        # the host's way in: one veth pair, its hub end inside the hub
        _must("link", "add", net.host_device, "type", "veth", "peer", "name", f"{tag}hr",
              "netns", net.hub)
        _must("addr", "add", f"{host_address}/32", "dev", net.host_device)
        _must("link", "set", "dev", net.host_device, "up")
        _must("route", "replace", f"{net.router_address}/32", "dev", net.host_device,
              "src", host_address)
        _must("-n", net.hub, "link", "set", "dev", f"{tag}hr", "up")
        _must("-n", net.hub, "route", "replace", f"{host_address}/32", "dev", f"{tag}hr",
              "src", net.router_address)
        for i, ns in enumerate(net.agents):
            _must("netns", "add", ns)
            net.made.append(ns)
            _must("-n", ns, "link", "set", "lo", "up")
            _must("-n", ns, "addr", "add", f"{net._address(i)}/32", "dev", "lo")
            inner, outer = net._devices(i)
            _must("link", "add", inner, "netns", ns, "type", "veth", "peer", "name", outer,
                  "netns", net.hub)
            _must("-n", ns, "link", "set", "dev", inner, "up")
            _must("-n", net.hub, "link", "set", "dev", outer, "up")
            net._routes(i)
        yield net
    finally:
        net.close()
        ip("link", "del", net.host_device)  # gone with the hub already; never left behind
