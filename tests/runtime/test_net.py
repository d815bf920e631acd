"""Zenoh layer over real sessions on loopback: config, the asyncio bridge, the barrier, routers,
and process groups that leave nothing behind."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from cpih_net.errors import InvalidInputError
from cpih_net.net.barrier import RoundBarrier
from cpih_net.net.bridge import AsyncSubscriber
from cpih_net.net.config import SessionSettings, build_config, open_session
from cpih_net.wire.keys import new_run_id
from cpih_net.wire.messages import ORCHESTRATOR
from cpih_net.wire.signing import Signer, generate_keys
from orchestrator.launcher import ProcessGroup, free_port, python_command, start_router
from orchestrator.supervisor import SupervisorPlan, supervise
from orchestrator.zygote import ForkedProcess
from tests.runtime.conftest import PLACEHOLDER, _live

RUN = "net-test"


def test_config_builder_sets_what_it_says() -> None:
    cfg = build_config(SessionSettings(connect=("tcp/127.0.0.1:7447",), lease_ms=2000,
                                       connect_timeout_ms=1234))
    assert json.loads(cfg.get_json("mode")) == "client"
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == 2000
    assert json.loads(cfg.get_json("connect/timeout_ms")) == 1234


def test_config_file_is_the_base(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", connect: { endpoints: ["tcp/10.0.0.1:7447"] } }')
    cfg = build_config(SessionSettings(config_file=str(path)))
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert json.loads(cfg.get_json("mode")) == "client"


@pytest.mark.parametrize("bad", ["127.0.0.1:7447", "tcp/:7447", "tcp/host", "bogus/h:1"])
def test_bad_endpoints_are_refused(bad: str) -> None:
    with pytest.raises(InvalidInputError, match="endpoint"):
        SessionSettings(connect=(bad,))


def test_client_without_router_fails_fast() -> None:
    port = free_port()
    with pytest.raises(ConnectionError, match="cannot open"):
        open_session(SessionSettings(connect=(f"tcp/127.0.0.1:{port}",), connect_timeout_ms=0))


def test_bridge_delivers_in_order(sessions: Callable[[], zenoh.Session]) -> None:
    a, b = sessions(), sessions()

    async def main() -> list[tuple[str, bytes]]:
        loop = asyncio.get_running_loop()
        with AsyncSubscriber(b, f"cpih/{RUN}/x/*", loop) as sub:
            pub = a.declare_publisher(f"cpih/{RUN}/x/1",
                                      congestion_control=zenoh.CongestionControl.BLOCK)
            await asyncio.sleep(0.3)  # subscription propagation; puts before it are lost
            for k in range(200):
                pub.put(k.to_bytes(2, "big"))
            got = [await asyncio.wait_for(sub.queue.get(), 10) for _ in range(200)]
            pub.undeclare()
            return got

    got = asyncio.run(main())
    assert [int.from_bytes(p, "big") for _, p in got] == list(range(200))
    assert {k for k, _ in got} == {f"cpih/{RUN}/x/1"}


def test_barrier_waits_for_everyone_and_sees_late_tokens(
        sessions: Callable[[], zenoh.Session]) -> None:
    s0, s1 = sessions(), sessions()

    async def main() -> None:
        loop = asyncio.get_running_loop()
        with RoundBarrier(s0, RUN, 0, loop) as b0:
            # 1 has not arrived: the barrier must not pass, whatever the timeout
            alone = await b0.wait(0, {0, 1}, timeout=0.5)
            assert not alone.complete and alone.missing == {1}
            with RoundBarrier(s1, RUN, 1, loop) as b1:  # late joiner: needs history
                both = await b1.wait(0, {0, 1}, timeout=30)
                assert both.complete and not both.missing
                again = await b0.wait(0, {0, 1}, timeout=30)
                assert again.complete
                assert await b0.wait_alive({0, 1}, 30) == frozenset()
                b1.arrive(1)
                b1.arrive(2)
                b1.arrive(3)  # undeclares round 1: arrival stays sticky for b0
                r1 = await b0.wait(1, {0, 1}, timeout=30)
                assert r1.complete
            # 1 left: its alive token vanishes and it is excused from now on
            deadline = time.monotonic() + 30
            while 1 in b0.alive and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            left = await b0.wait(5, {0, 1}, timeout=30)
            assert left.complete and left.departed == {1}

    asyncio.run(main())


def test_abort_token_ends_waits(sessions: Callable[[], zenoh.Session]) -> None:
    s0, s1 = sessions(), sessions()

    async def main() -> None:
        loop = asyncio.get_running_loop()
        with RoundBarrier(s0, RUN, 0, loop) as agent, \
                RoundBarrier(s1, RUN, ORCHESTRATOR, loop) as orch:
            orch.abort()
            outcome = await agent.wait(0, {0, 1, ORCHESTRATOR}, timeout=60)
            assert outcome.aborted and not outcome.complete

    asyncio.run(main())


@pytest.mark.parametrize(("signed", "preloaded"), [(True, False), (False, False), (True, True)])
def test_agent_processes_run_rounds_through_the_barrier(
        signed: bool, preloaded: bool, group: ProcessGroup, router: str, tmp_path: Path,
        sessions: Callable[[], zenoh.Session]) -> None:
    """Five real agent processes (placeholder update: the mean) and a supervisor; with
    ``preloaded``, the agents are forked from the zygote (each opens its own session)."""
    n, rounds = 5, 8
    keys = tmp_path / "keys"
    ring = generate_keys(keys, [*range(n), ORCHESTRATOR]) if signed else None
    program = ("-m", "tests.runtime.placeholder_agent") if preloaded else (str(PLACEHOLDER),)
    agents = [group.start(f"agent{i}", python_command(
        *program, router, RUN, str(i), str(n), str(rounds),
        str(keys) if signed else "none"), log_path=tmp_path / f"agent{i}.log",
        preloaded=preloaded) for i in range(n)]
    assert all(isinstance(a.process, ForkedProcess) == preloaded for a in agents)
    plan = SupervisorPlan(RUN, n, 1, rounds, frozenset(range(n)), join_timeout=60,
                          round_timeout=60, policy="ed25519" if signed else "none")
    signer = Signer.load(keys, ORCHESTRATOR) if signed else None
    result = asyncio.run(supervise(sessions(), plan, keyring=ring, signer=signer))
    assert result.joined and not result.aborted
    assert [r.round for r in result.records] == list(range(1, rounds + 1))
    assert all(not r.missing for r in result.records)
    # the mean of 0..4 is reached after one round and kept
    assert all(r.states == {i: (2.0,) for i in range(n)} for r in result.records)
    assert all(r.heard[i] == tuple(j for j in range(n) if j != i) for r in result.records
               for i in range(n))
    assert result.rejected == {}
    for child in agents:
        assert child.process.wait(60) == 0, (tmp_path / f"{child.name}.log").read_text()


def test_supervisor_gives_up_when_agents_do_not_join(sessions: Callable[[], zenoh.Session]
                                                    ) -> None:
    plan = SupervisorPlan(RUN, 2, 1, 3, frozenset({0, 1}), join_timeout=0.5, policy="none")
    result = asyncio.run(supervise(sessions(), plan, keyring=None))
    assert not result.joined and result.aborted
    assert result.missing_at_join == {0, 1}


def test_router_exits_cleanly_on_sigterm(group: ProcessGroup, tmp_path: Path) -> None:
    child, endpoint = start_router(group, log_path=tmp_path / "r.log")
    s = open_session(SessionSettings(connect=(endpoint,)))
    s.close()
    child.process.send_signal(signal.SIGTERM)
    assert child.process.wait(30) == 0


def test_a_router_outlives_no_launcher_killed_with_sigkill(tmp_path: Path) -> None:
    """``cpih run`` killed with SIGKILL cannot stop its children: the router it started must
    notice that its launcher is gone and exit, not hold its port for ever."""
    script = ("import sys; from pathlib import Path; "
              "from orchestrator.launcher import ProcessGroup, start_router; "
              "child, endpoint = start_router(ProcessGroup(), log_path=Path(sys.argv[1])); "
              "print(child.process.pid, endpoint, flush=True); "
              "import time; time.sleep(600)")
    launcher = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "r.log")],
                                stdout=subprocess.PIPE, start_new_session=True,
                                cwd=Path(__file__).resolve().parents[2])
    try:
        assert launcher.stdout is not None
        pid_text, endpoint = launcher.stdout.readline().split()
        router = int(pid_text)
        s = open_session(SessionSettings(connect=(endpoint.decode(),)))  # it is serving
        s.close()
        assert _live({router}) == {router}
    finally:
        launcher.kill()
        launcher.wait(30)
    deadline = time.monotonic() + 30
    while _live({router}) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _live({router}), "the router outlived its launcher"
    # a router started with --parent of a live process keeps serving
    with ProcessGroup() as group:
        child, endpoint2 = start_router(group, log_path=tmp_path / "r2.log")
        time.sleep(1.2)  # more than two of the router's checks
        assert child.process.poll() is None
        open_session(SessionSettings(connect=(endpoint2,))).close()


def test_router_reports_a_taken_port(group: ProcessGroup, tmp_path: Path) -> None:
    _, endpoint = start_router(group, log_path=tmp_path / "r1.log")
    port = int(endpoint.rsplit(":", 1)[1])
    with pytest.raises(RuntimeError, match="could not start"):
        start_router(group, port=port, attempts=1, log_path=tmp_path / "r2.log")


def test_process_group_kills_grandchildren(tmp_path: Path) -> None:
    script = ("import subprocess, sys, time; "
              "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)']); "
              "print(p.pid, flush=True); time.sleep(600)")
    with ProcessGroup(grace=0.5) as pg:
        child = pg.start("parent", [sys.executable, "-c", script], stdout=subprocess.PIPE)
        assert child.process.stdout is not None
        grandchild = int(child.process.stdout.readline())
        child.process.stdout.close()
        assert _live({grandchild}) == {grandchild}
    assert child.process.returncode is not None
    deadline = time.monotonic() + 30  # the orphan is reaped by init, not by us
    while _live({grandchild}) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _live({grandchild})


def test_zygote_children_are_real_processes_stopped_with_the_group(tmp_path: Path) -> None:
    """Forked children: exit codes, the label in their command line, and nothing left behind."""
    from tests.runtime.test_run import processes_mentioning

    label = new_run_id("zygote-test")
    group = ProcessGroup(grace=3.0, label=label)
    try:
        bad = group.start("bad", python_command("-m", "cpih_net.net.router"), preloaded=True,
                          log_path=tmp_path / "bad.log")  # no --listen: argparse exits 2
        assert bad.process.wait(60) == 2
        assert "--listen" in (tmp_path / "bad.log").read_text()
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        child = group.start("router", python_command("-m", "cpih_net.net.router", "--listen",
                                                     endpoint), preloaded=True)
        assert isinstance(child.process, ForkedProcess) and child.process.poll() is None
        assert child.pid in processes_mentioning(label)  # the zygote's command line
        zygote = group.zygote().process.pid
        assert zygote in processes_mentioning(label)
        # it is a real Zenoh router in its own process: a client can open a session on it
        session = open_session(SessionSettings(connect=(endpoint,)))
        session.close()
        child.process.send_signal(signal.SIGTERM)
        assert child.process.wait(30) == 0  # the router's exit code after SIGTERM
    finally:
        group.stop()
    deadline = time.monotonic() + 10
    while processes_mentioning(label) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert processes_mentioning(label) == []

