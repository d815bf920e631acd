"""Rogue-client attacks on a real ``cpih run`` (docs/protocol.md, sections 5, 6 and 11).

A plain Zenoh client that holds no key connects to the run's router (``--connect`` to a
router without access control, so that it *can* connect: these tests prove that the
signatures hold on their own) and tries to steer the run with liveliness tokens and puts.
Every test asserts the run's verdict and its trajectories, which must equal ``cpih simulate``
for the same scenario and seed, and that no round took longer than the round timeout.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import pytest
import zenoh

from cpih_net.wire.keys import abort_key, alive_key, barrier_key, state_key
from cpih_net.wire.messages import ORCHESTRATOR
from tests.runtime.test_run import assert_same_as_simulator, cpih_run, write_scenario

SCENARIO = """
name = "attacked"
seed = 3
rounds = 6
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

ROUND_TIMEOUT = 10.0


@pytest.fixture
def rogue(sessions: Callable[[], zenoh.Session]) -> zenoh.Session:
    """A client session of the attacker: no key, no credentials."""
    return sessions()


def _run(tmp_path: Path, router: str, run_id: str, *extra: str) -> dict[str, object]:
    scenario = write_scenario(tmp_path / "s.toml", SCENARIO)
    out = tmp_path / "out"
    done = cpih_run(scenario, out, run_id, "--connect", router, "--quiet",
                    "--round-timeout", str(ROUND_TIMEOUT), *extra, timeout=240)
    assert done.returncode == 0, done.stderr + done.stdout
    assert "verdict: pass" in done.stdout
    assert_same_as_simulator(scenario, out)
    summary = json.loads((out / "summary.json").read_text())
    runtime = summary["runtime"]
    assert runtime["rounds_completed"] == 6
    assert runtime["lost_reports"] == [] and runtime["unheard_states"] == 0
    assert runtime["round_seconds_max"] < ROUND_TIMEOUT
    return dict(runtime)


def test_fake_barrier_token_of_a_huge_round_changes_nothing(
        tmp_path: Path, router: str, rogue: zenoh.Session) -> None:
    run_id = "attack-barrier"
    live = rogue.liveliness()
    tokens = [live.declare_token(barrier_key(run_id, r, ORCHESTRATOR))
              for r in (3, 1000, 2**31 - 1)]
    try:
        _run(tmp_path, router, run_id)
    finally:
        for token in tokens:
            token.undeclare()


def test_fake_abort_token_stops_nobody(tmp_path: Path, router: str,
                                       rogue: zenoh.Session) -> None:
    run_id = "attack-abort"
    token = rogue.liveliness().declare_token(abort_key(run_id))
    try:
        runtime = _run(tmp_path, router, run_id)
    finally:
        token.undeclare()
    assert runtime["aborted"] is False
    assert runtime["unsigned_control"]["abort"] >= 1  # the orchestrator saw it and said so


def test_fake_alive_tokens_before_the_join_do_not_open_round_one(
        tmp_path: Path, router: str, rogue: zenoh.Session) -> None:
    run_id = "attack-alive"
    live = rogue.liveliness()
    tokens = [live.declare_token(alive_key(run_id, i)) for i in range(5)]
    try:
        _run(tmp_path, router, run_id)
    finally:
        for token in tokens:
            token.undeclare()


class Flood:
    """Puts junk on an agent's inbox (and the control keys) as fast as one client can."""

    def __init__(self, session: zenoh.Session, run_id: str, victim: int) -> None:
        self.session = session
        self.run_id = run_id
        self.victim = victim
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _junk(self) -> Iterator[tuple[str, bytes]]:
        run, v = self.run_id, self.victim
        keys = [state_key(run, j, v) for j in range(5) if j != v]
        control = [f"cpih/{run}/control/orchestrator", f"cpih/{run}/control/1"]
        k = 0
        while True:
            k += 1
            inner = msgpack.packb([3, 1, run, 10**6 + k, 1, v, [0.0, 0.0]])
            yield keys[k % len(keys)], msgpack.packb([inner, os.urandom(64)])  # far ahead
            yield keys[k % len(keys)], os.urandom(40)  # garbage
            yield keys[k % len(keys)], b"\x00" * 70_000  # oversized
            inner = msgpack.packb([3, 3, run, 10**6 + k, -1, -1, {"op": "open"}])
            yield control[k % 2], msgpack.packb([inner, os.urandom(64)])

    def _loop(self) -> None:
        pubs: dict[str, zenoh.Publisher] = {}
        for key, payload in self._junk():
            if self._stop.is_set():
                break
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = self.session.declare_publisher(key)
            pub.put(payload)
            self.sent += 1
        for pub in pubs.values():
            pub.undeclare()

    def __enter__(self) -> Flood:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(30)


def test_flood_on_one_agents_inbox_slows_no_round_past_the_timeout(
        tmp_path: Path, router: str, rogue: zenoh.Session) -> None:
    run_id = "attack-flood"
    with Flood(rogue, run_id, victim=0) as flood:
        time.sleep(1.0)  # the flood is on before the run starts, and lasts the whole run
        runtime = _run(tmp_path, router, run_id)
    assert flood.sent > 10_000
    rejected = runtime["rejected_by_agents"]
    assert isinstance(rejected, dict) and sum(rejected["0"].values()) > 1000
