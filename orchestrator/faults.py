"""Process, router and orchestrator faults of a distributed run, driven by the rounds.

:class:`FaultDriver` runs in ``cpih run`` (which owns every process of the run). A
:class:`RoundWatcher` (its own Zenoh session, subscribed to the barrier tokens with history
and to the orchestrator's openings) tells it when a round begins. At that moment
the driver applies what the schedule says for ``r``:

======================  =======================================================================
``crash``               SIGKILL the agent's process group at ``start``; at ``stop`` start it
                        again with ``--rejoin`` (it reads its checkpoint and rejoins)
``pause``               SIGSTOP at ``start``, SIGCONT at ``stop`` (the others see its lease
                        expire and go on; it joins the open round when it wakes)
``router_restart``      SIGKILL the router at ``start``, start it again on the same port after
                        ``down_ms``
``orchestrator_crash``  SIGKILL the orchestrator at ``start``, start it again with ``--resume``
                        after ``down_ms``
``netem``               ``tc ... netem`` in the agents' network namespaces when the kernel has
                        netem; otherwise skipped, and the reason recorded
``link_down``           ``ip link set down`` on the targets' veth links at ``start``, ``up`` at
                        ``stop`` (``cpih run --netns``, :mod:`orchestrator.netns`)
``link_oneway``         a ``blackhole`` route for what the targets send to the router, removed
                        at ``stop``
======================  =======================================================================

Without namespaces the last two are skipped and the reason recorded. Every link the driver cut
is restored when it stops, so the orchestrator can still fetch what was sent across it.

Link faults and ``slow`` are applied inside the agent processes (:mod:`cpih_net.net.faults`,
:mod:`agents.faults`). Every action is appended to ``faults.jsonl`` (fsynced) with the round it
was applied in, what it hit and when.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cpih_net.sim.faults import FAULTS, FaultSpec
from orchestrator.history import JsonlWriter
from orchestrator.launcher import Child, ProcessGroup
from orchestrator.netns import Star

__all__ = ["DRIVER_KINDS", "FaultDriver", "NetemSupport", "RoundWatcher", "netem_support"]

#: The kinds the driver applies (the rest act inside the agents).
DRIVER_KINDS = tuple(kind for kind, cls in FAULTS.items() if cls.driven)


@dataclass(frozen=True)
class NetemSupport:
    """Whether ``tc netem`` works inside a network namespace on this machine, and why not."""

    available: bool
    reason: str


@functools.lru_cache(maxsize=1)
def netem_support() -> NetemSupport:
    """Probe once: root, ``ip`` and ``tc``, a scratch namespace, a netem qdisc on its loopback.

    The scratch namespace is always deleted.
    """
    if os.geteuid() != 0:
        return NetemSupport(False, "not root: network namespaces need CAP_NET_ADMIN")
    ip, tc = shutil.which("ip"), shutil.which("tc")
    if ip is None or tc is None:
        return NetemSupport(False, f"missing binaries: {'ip ' if ip is None else ''}"
                                   f"{'tc' if tc is None else ''}".strip())
    ns = f"cpih-probe-{os.getpid()}"
    try:
        made = subprocess.run([ip, "netns", "add", ns], capture_output=True, text=True,
                              timeout=10, check=False)
        if made.returncode != 0:
            return NetemSupport(False, f"ip netns add failed: {made.stderr.strip()}")
        probe = subprocess.run([ip, "netns", "exec", ns, tc, "qdisc", "add", "dev", "lo",
                                "root", "netem", "delay", "1ms"], capture_output=True,
                               text=True, timeout=10, check=False)
        if probe.returncode != 0:
            return NetemSupport(False, f"tc netem unavailable: {probe.stderr.strip()}")
        return NetemSupport(True, "tc netem works inside network namespaces")
    except (OSError, subprocess.SubprocessError) as exc:
        return NetemSupport(False, f"probe failed: {exc}")
    finally:
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            subprocess.run([ip, "netns", "delete", ns], capture_output=True, timeout=10,
                           check=False)


#: how often the round watcher looks at the history file (seconds)
HISTORY_POLL = 0.02


class RoundWatcher:
    """Tracks the highest round that began, from the openings and the barrier tokens.

    Round ``r >= 2`` begins when the orchestrator puts its ``open`` of ``r`` (or a participant
    arrives at barrier ``r``: ``R + 1``); round 1 when
    *every* participant has arrived at barrier 1 (before that the run has not started, and a
    process fault would only stop a participant from joining).

    The openings come over the router, so while the watcher's session reconnects (a router
    restart) it would learn of rounds late, several at once. With ``history`` it also reads
    the orchestrator's ``history.jsonl`` (a round recorded means the next one began) and takes
    whichever view is ahead.

    Parameters
    ----------
    endpoint : str
        The router.
    run_id : str
    participants : int
        How many participants arrive at barrier 1 (the agents and the orchestrator).
    config_file : str, optional
        A Zenoh client configuration (credentials for a router with access control).
    history : path-like, optional
        The orchestrator's ``history.jsonl`` (it may not exist yet).
    """

    def __init__(self, endpoint: str, run_id: str, participants: int = 0, *,
                 config_file: str | None = None,
                 history: str | os.PathLike[str] | None = None) -> None:
        from cpih_net.net.config import SessionSettings, open_session
        from cpih_net.wire.keys import barrier_pattern, control_key
        from cpih_net.wire.messages import ORCHESTRATOR

        self.run_id = run_id
        self.participants = participants
        self.latest = 0
        self._history = None if history is None else os.fspath(history)
        # what the file held before (an earlier run in the same directory) is not this run's
        try:
            self._read = os.path.getsize(self._history) if self._history else 0
        except OSError:
            self._read = 0  # bytes of the history consumed (complete lines only)
        self._ours = False  # after this run's header ("run", or "resume" of it)
        self._recorded = 0  # the highest round the history recorded for this run
        self._first: set[int] = set()
        self.changed = threading.Condition()
        self._session = open_session(SessionSettings(connect=(endpoint,),
                                                     connect_timeout_ms=20_000,
                                                     config_file=config_file))
        self._sub: Any = self._session.liveliness().declare_subscriber(
            barrier_pattern(run_id), self._on_token, history=True)
        # rounds 2 .. R: the orchestrator's openings (it declares no token per round)
        self._opens: Any = self._session.declare_subscriber(
            control_key(run_id, ORCHESTRATOR), self._on_open)

    def _on_open(self, sample: Any) -> None:
        from cpih_net.errors import ProtocolError
        from cpih_net.wire.messages import ControlMessage, decode

        try:
            msg = decode(sample.payload.to_bytes()).message
        except ProtocolError:
            return
        if (isinstance(msg, ControlMessage) and msg.op == "open" and msg.run_id == self.run_id
                and msg.round >= 2):
            with self.changed:
                if msg.round > self.latest:
                    self.latest = msg.round
                    self.changed.notify_all()

    def _on_token(self, sample: Any) -> None:
        from cpih_net.errors import ProtocolError
        from cpih_net.wire.keys import parse_round_key

        try:
            round_, who = parse_round_key(str(sample.key_expr), self.run_id)
        except ProtocolError:
            return
        with self.changed:
            if round_ == 1:
                self._first.add(who)
                if len(self._first) < self.participants:
                    return
            if round_ > self.latest:
                self.latest = round_
                self.changed.notify_all()

    def _read_history(self) -> None:
        """Take the rounds recorded in the history since the last look (round ``r`` recorded:
        round ``r + 1`` began)."""
        if self._history is None:
            return
        try:
            with open(self._history, "rb") as fh:
                fh.seek(self._read)
                chunk = fh.read()
        except OSError:
            return
        end = chunk.rfind(b"\n") + 1  # a line still being written waits for the next look
        self._read += end
        for line in chunk[:end].splitlines():
            try:
                doc = json.loads(line)
                kind = doc.get("type")
                if kind == "run":
                    self._ours = doc.get("run_id") == self.run_id
                elif kind == "round" and self._ours:
                    self._recorded = max(self._recorded, int(doc["round"]))
            except (ValueError, KeyError, TypeError, AttributeError):
                continue
        began = self._recorded + 1 if self._recorded else 0
        if began:
            with self.changed:
                if began > self.latest:
                    self.latest = began
                    self.changed.notify_all()

    def wait_beyond(self, round_: int, timeout: float) -> int:
        """Wait until a round above ``round_`` began (or ``timeout``); return the latest."""
        deadline = time.monotonic() + timeout
        while True:
            self._read_history()
            with self.changed:
                remaining = deadline - time.monotonic()
                if self.latest > round_ or remaining <= 0:
                    return self.latest
                self.changed.wait_for(lambda: self.latest > round_,
                                      min(remaining, HISTORY_POLL if self._history else remaining))

    def close(self) -> None:
        """Close the session (idempotent)."""
        with contextlib.suppress(Exception):
            self._sub.undeclare()
        with contextlib.suppress(Exception):
            self._opens.undeclare()
        with contextlib.suppress(Exception):
            self._session.close()


class FaultDriver(threading.Thread):
    """Applies the process and infrastructure faults of a run as its rounds begin.

    Parameters
    ----------
    faults : sequence of FaultSpec
        The resolved schedule (kinds other than :data:`DRIVER_KINDS` are ignored here).
    rounds : int
    group : ProcessGroup
        Owns every process of the run.
    watcher : RoundWatcher
    journal : JsonlWriter
        ``faults.jsonl``.
    restart_agent : callable
        ``restart_agent(i)`` starts agent ``i`` again with ``--rejoin``; returns its Child.
    restart_router : callable
        ``restart_router()`` starts the router again on its port; returns its Child.
    restart_orchestrator : callable
        ``restart_orchestrator()`` starts the orchestrator again with ``--resume``.
    net : Star, optional
        The run's network namespaces (``cpih run --netns``): link faults made by the kernel.
    """

    def __init__(self, faults: Sequence[FaultSpec], rounds: int, group: ProcessGroup,
                 watcher: RoundWatcher, journal: JsonlWriter, *,
                 restart_agent: Callable[[int], Child],
                 restart_router: Callable[[], Child],
                 restart_orchestrator: Callable[[], Child],
                 net: Star | None = None) -> None:
        super().__init__(name="fault-driver", daemon=True)
        self.faults = [f for f in faults if f.driven]
        self.rounds = rounds
        self.group = group
        self.watcher = watcher
        self.journal = journal
        self.restart_agent = restart_agent
        self.restart_router = restart_router
        self.restart_orchestrator = restart_orchestrator
        self.net = net
        self._oneway: set[int] = set()
        self.orchestrator_restarting = threading.Event()
        self.orchestrator_ready = threading.Event()
        self.applied: list[dict[str, Any]] = []
        self._halt = threading.Event()
        self._paused: set[int] = set()
        self._lock = threading.Lock()
        self.errors: list[str] = []

    # -- helpers ----------------------------------------------------------------------------
    def _child(self, name: str) -> Child | None:
        found = [c for c in self.group.children if c.name == name]
        return found[-1] if found else None

    def _record(self, round_: int, spec: FaultSpec, action: str, targets: Sequence[int] = (),
                detail: str = "") -> None:
        entry = {"type": "fault", "round": round_, "kind": spec.kind, "action": action,
                 "targets": list(targets), "detail": detail or spec.describe(),
                 "t": round(time.time(), 3)}
        with self._lock:
            self.applied.append(entry)
            self.journal.append(entry)

    @staticmethod
    def _signal(child: Child | None, sig: signal.Signals) -> bool:
        if child is None or child.process.poll() is not None:
            return False
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(child.pid, sig)
            return True
        return False

    # -- actions: each kind says what to do (FaultSpec.begin / end), in these primitives --
    def _begin(self, spec: FaultSpec, r: int) -> None:
        spec.begin(_Control(self, spec, r))

    def _end(self, spec: FaultSpec, r: int) -> None:
        spec.end(_Control(self, spec, r))

    def _heal_links(self, agents: Sequence[int], kind: str) -> None:
        assert self.net is not None
        for i in agents:
            if kind == "link_down" and i in self.net.cut:
                self.net.set_link(i, True)
            elif kind == "link_oneway" and i in self._oneway:
                self.net.one_way(i, False)
                self._oneway.discard(i)

    def heal_all(self) -> None:
        """Restore every link this driver cut (idempotent)."""
        if self.net is not None:
            self._heal_links(sorted(self.net.cut), "link_down")
            self._heal_links(sorted(self._oneway), "link_oneway")

    def run(self) -> None:
        """Follow the rounds; apply each fault when its start and stop rounds begin."""
        done = 0
        missed: set[int] = set()  # faults whose whole window passed unseen
        try:
            while not self._halt.is_set() and done <= self.rounds:
                latest = self.watcher.wait_beyond(done, 0.2)
                for r in range(done + 1, min(latest, self.rounds + 1) + 1):
                    for k, spec in enumerate(self.faults):
                        if spec.start == r and r < spec.stop <= latest:
                            # its rounds are over already (the watcher missed the openings,
                            # e.g. while it reconnected to a restarted router): making it now
                            # would hit other rounds than the schedule's; say so instead
                            missed.add(k)
                            self._record(r, spec, "skip", (), (
                                f"rounds {spec.start}..{spec.stop - 1} had passed when the "
                                f"driver learned that round {latest} began"))
                        elif spec.start == r:
                            self._begin(spec, r)
                        if spec.stop == r and k not in missed:
                            self._end(spec, r)
                    done = r
                if latest > self.rounds:
                    break
        except Exception as exc:  # a driver bug must not hang the run: record it
            self.errors.append(f"{type(exc).__name__}: {exc}")

    def stop(self) -> None:
        """Stop following rounds; resume paused agents (so they can be stopped)."""
        self._halt.set()
        self.join(10)
        try:
            self.heal_all()
        except RuntimeError as exc:
            self.errors.append(f"healing the links: {exc}")
        for i in sorted(self._paused):
            self._signal(self._child(f"agent-{i}"), signal.SIGCONT)
        self._paused.clear()


class _Control:
    """The :class:`~cpih_net.sim.faults.ProcessControl` of one fault in one round: the
    driver's primitives, journaling under that fault."""

    def __init__(self, driver: FaultDriver, spec: FaultSpec, round_: int) -> None:
        self.driver, self.spec, self.round = driver, spec, round_

    def record(self, action: str, targets: Sequence[int] = (), detail: str = "") -> None:
        self.driver._record(self.round, self.spec, action, targets, detail)

    def signal(self, agents: Sequence[int], name: str) -> list[int]:
        d = self.driver
        sig = signal.Signals[name]
        hit = [i for i in agents if d._signal(d._child(f"agent-{i}"), sig)]
        if sig == signal.SIGKILL:
            for i in hit:
                child = d._child(f"agent-{i}")
                if child is not None:
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        child.process.wait(5)
        elif sig == signal.SIGSTOP:
            d._paused.update(hit)
        elif sig == signal.SIGCONT:
            d._paused.difference_update(hit)
        return hit

    def restart_agents(self, agents: Sequence[int]) -> list[int]:
        d = self.driver
        restarted = []
        for i in agents:
            child = d._child(f"agent-{i}")
            if child is not None and child.process.poll() is not None:
                d.restart_agent(i)
                restarted.append(i)
        return restarted

    def _kill(self, name: str) -> None:
        """SIGKILL the child ``name`` and wait (bounded) until it is gone; record it."""
        d = self.driver
        child = d._child(name)
        d._signal(child, signal.SIGKILL)
        if child is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(5)
        self.record("inject", (), f"{name} SIGKILL")

    def restart_router(self, down_s: float) -> None:
        self._kill("router")
        time.sleep(down_s)
        self.driver.restart_router()
        self.record("heal", (), "router restarted on the same endpoint")

    def restart_orchestrator(self, down_s: float) -> None:
        d = self.driver
        d.orchestrator_ready.clear()
        d.orchestrator_restarting.set()
        self._kill("orchestrator")
        time.sleep(down_s)
        d.restart_orchestrator()
        d.orchestrator_ready.set()
        self.record("heal", (), "orchestrator restarted with --resume")

    def links(self, agents: Sequence[int], how: str, on: bool) -> list[int] | None:
        d = self.driver
        if d.net is None:
            return None
        hit = [i for i in agents if 0 <= i < len(d.net.agents)]
        kind = "link_down" if how == "down" else "link_oneway"
        if not on:
            d._heal_links(hit, kind)
            return hit
        for i in hit:
            if how == "down":
                d.net.set_link(i, False)
            else:
                d.net.one_way(i, True)
                d._oneway.add(i)
        return hit

    def netem(self, args: str | None) -> tuple[list[int], str]:
        d = self.driver
        support = netem_support()
        if not support.available or d.net is None:
            reason = support.reason if not support.available else (
                "agents of `cpih run` share the host loopback (use --netns); netem would also "
                "shape the router's other links")
            return [], reason
        for i, ns in enumerate(d.net.agents):
            command = (["qdisc", "replace", "dev", f"{d.net.tag}x{i}", "root", "netem",
                        *args.split()] if args is not None else
                       ["qdisc", "del", "dev", f"{d.net.tag}x{i}", "root"])
            subprocess.run(["ip", "netns", "exec", ns, "tc", *command], capture_output=True,
                           timeout=10, check=args is not None)
        return list(range(len(d.net.agents))), ""
