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

from cpih_net.wire.keys import abort_key, alive_key, barrier_key, new_run_id, state_key
from cpih_net.wire.merkle import pack_path
from cpih_net.wire.messages import ORCHESTRATOR, PROTOCOL_VERSION, pack_envelope
from tests.runtime.test_links import _env, _sign1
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
    run_id = new_run_id("attack-barrier")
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
    run_id = new_run_id("attack-abort")
    token = rogue.liveliness().declare_token(abort_key(run_id))
    try:
        runtime = _run(tmp_path, router, run_id)
    finally:
        token.undeclare()
    assert runtime["aborted"] is False
    assert runtime["unsigned_control"]["abort"] >= 1  # the orchestrator saw it and said so


def test_fake_alive_tokens_before_the_join_do_not_open_round_one(
        tmp_path: Path, router: str, rogue: zenoh.Session) -> None:
    run_id = new_run_id("attack-alive")
    live = rogue.liveliness()
    tokens = [live.declare_token(alive_key(run_id, i)) for i in range(5)]
    try:
        _run(tmp_path, router, run_id)
    finally:
        for token in tokens:
            token.undeclare()


class Flood:
    """Puts junk on an agent's inbox (and the control keys) as fast as one client can."""

    def __init__(self, session: zenoh.Session, run_id: str, victim: int,
                 senders: list[int] | None = None) -> None:
        self.session = session
        self.run_id = run_id
        self.victim = victim
        self.senders = senders
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _junk(self) -> Iterator[tuple[str, bytes]]:
        run, v = self.run_id, self.victim
        senders = self.senders or [j for j in range(5) if j != v]
        keys = [state_key(run, j, v) for j in senders]
        control = [f"cpih/{run}/control/orchestrator", f"cpih/{run}/control/{senders[0]}"]
        k = 0
        while True:
            k += 1
            inner = msgpack.packb([PROTOCOL_VERSION, 1, run, 10**6 + k, senders[k % len(senders)], v,
                                   [0.0, 0.0]])
            yield keys[k % len(keys)], pack_envelope(  # far ahead (v5 shape, random sig/tag)
                inner, os.urandom(64), os.urandom(16), pack_path(1, 0, []))
            yield keys[k % len(keys)], os.urandom(40)  # garbage
            yield keys[k % len(keys)], b"\x00" * 70_000  # oversized
            inner = msgpack.packb([PROTOCOL_VERSION, 3, run, 10**6 + k, -1, -1, {"op": "open"}])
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
    run_id = new_run_id("attack-flood")
    with Flood(rogue, run_id, victim=0) as flood:
        time.sleep(1.0)  # the flood is on before the run starts, and lasts the whole run
        runtime = _run(tmp_path, router, run_id)
    assert flood.sent > 10_000
    rejected = runtime["rejected_by_agents"]
    # the flood reached the victim (how much of it depends on how busy the machine is: 783
    # of the junk at load 15, thousands on a quiet machine), and was rejected, not acted on
    assert isinstance(rejected, dict) and sum(rejected["0"].values()) > 100
    # checked on arrival, on the inbox's callback thread (agents.runtime._Inbox), and counted
    # by reason in the victim's reports: the far-future forgeries as "round" (no signature
    # check), the oversized junk as "overflow" (dropped unread)
    assert rejected["0"].get("round", 0) > 0 and rejected["0"].get("overflow", 0) > 0, \
        rejected["0"]
    assert "signature" not in rejected["0"] and "budget" not in rejected["0"]


# ----------------------------------------------------------- stolen keys, framing, defaults

def test_a_stolen_key_cannot_frame_an_honest_agent(tmp_path: Path, router: str,
                                                   rogue: zenoh.Session) -> None:
    """The attacker holds agent 4's bundle (the Byzantine agent's: all it could steal from
    one process) and forges, in agent 2's name, STATE messages and equivocation evidence."""
    from cpih_net.wire.evidence import evidence_key
    from cpih_net.wire.messages import StateMessage, encode_signed
    from cpih_net.wire.signing import Signer, bundle_dir, write_bundles

    run_id = new_run_id("attack-frame")
    keys = tmp_path / "keys"
    write_bundles(keys, [*range(5), ORCHESTRATOR])
    stolen = Signer.load(bundle_dir(keys, 4), 4)
    assert sorted(p.name for p in bundle_dir(keys, 4).glob("*.key")) == ["4.key"]
    stop = threading.Event()

    def forge() -> None:  # a few forgeries per round: within every receiver's budget
        while not stop.wait(0.05):
            for r in range(1, 7):
                fakes = []
                for value in ((50.0, 50.0), (-50.0, -50.0)):
                    inner = encode_signed(StateMessage(run_id, r, 2, 0, value))
                    fakes.append(_env(inner, _sign1(stolen, inner)))  # untagged
                rogue.put(state_key(run_id, 2, 0), fakes[0])
                rogue.put(evidence_key(run_id, 0), msgpack.packb(fakes))

    thread = threading.Thread(target=forge, daemon=True)
    thread.start()
    try:
        runtime = _run(tmp_path, router, run_id, "--keys", str(keys))
    finally:
        stop.set()
        thread.join(10)
    assert runtime["equivocation_evidence"] == []  # nobody was framed
    assert isinstance(runtime["bad_evidence"], int) and runtime["bad_evidence"] > 0
    rejected = runtime["rejected_by_agents"]
    # the forgeries (agent 4 cannot tag the link 2 -> 0) fail at the tag, unverified
    assert isinstance(rejected, dict) and rejected["0"].get("tag", 0) > 0
    assert rejected["0"].get("signature", 0) == 0


def test_equivocation_with_valid_signatures_and_tags_is_evidence_the_orchestrator_lists(
        tmp_path: Path, router: str, rogue: zenoh.Session) -> None:
    """The attacker holds the Byzantine agent's bundle and, beside the real process, sends
    agent 0 two more values per round in its name, validly signed and tagged for the link (as
    the Byzantine agent itself could): agent 0 takes the first of each round (a Byzantine
    value either way), sees two distinct validly signed ones, and its evidence passes the
    orchestrator's check (signatures only: it cannot check tags)."""
    from cpih_net.sim.scenario import load_scenario
    from cpih_net.wire.links import LinkKeys
    from cpih_net.wire.messages import StateMessage
    from cpih_net.wire.signing import KeyRing, Signer, bundle_dir, seal, write_bundles

    run_id = new_run_id("attack-equivocate")
    scenario = write_scenario(tmp_path / "s.toml", SCENARIO)
    culprit = load_scenario(scenario).byzantine_ids[0]
    keys = tmp_path / "keys"
    write_bundles(keys, [*range(5), ORCHESTRATOR])
    stolen = Signer.load(bundle_dir(keys, culprit), culprit)
    links = LinkKeys(run_id, stolen, KeyRing.load(bundle_dir(keys, culprit)))
    stop = threading.Event()

    def equivocate() -> None:
        pub = rogue.declare_publisher(state_key(run_id, culprit, 0))
        while not stop.wait(0.05):
            for r in range(1, 7):
                for value in ((50.0, 50.0), (-50.0, -50.0)):
                    pub.put(seal(StateMessage(run_id, r, culprit, 0, value), stolen, links))
        pub.undeclare()

    thread = threading.Thread(target=equivocate, daemon=True)
    thread.start()
    try:
        out = tmp_path / "out"
        done = cpih_run(scenario, out, run_id, "--connect", router, "--quiet", "--keys",
                        str(keys), "--round-timeout", str(ROUND_TIMEOUT), timeout=240)
    finally:
        stop.set()
        thread.join(10)
    assert done.returncode == 0, done.stderr + done.stdout  # CPIH holds: a Byzantine value
    runtime = json.loads((out / "summary.json").read_text())["runtime"]
    assert runtime["rounds_completed"] == 6 and runtime["bad_evidence"] == 0
    caught = runtime["equivocation_evidence"]
    assert caught and {(e["culprit"], e["receiver"]) for e in caught} == {(culprit, 0)}
    rounds = [e["round"] for e in caught]
    assert len(set(rounds)) == len(rounds) and set(rounds) <= set(range(1, 7))  # one a slot
    rejected = runtime["rejected_by_agents"]["0"]
    # (the counts are those of agent 0's last report, the evidence what reached the
    # orchestrator by the agents' leave: one round's evidence can fall on either side)
    assert rejected.get("equivocation", 0) >= 1
    assert abs(len(caught) - rejected.get("equivocation", 0)) <= 1
    assert rejected.get("signature", 0) == 0  # every copy was validly signed


def _processes(run_id: str) -> dict[str, list[str]]:
    """``name -> argv`` of the run's live orchestrator and agent processes."""
    from tests.runtime.test_run import processes_mentioning

    found: dict[str, list[str]] = {}
    for pid in processes_mentioning(run_id):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
        except OSError:
            continue
        if "orchestrate" in argv:
            found["orchestrator"] = argv
        elif "agent" in argv and "--id" in argv:
            found[argv[argv.index("--id") + 1]] = argv
    return found


def test_default_run_keeps_keys_private_and_strangers_out(tmp_path: Path) -> None:
    """A default ``cpih run``: every process holds only its own private key; a client
    without credentials cannot connect to the router; a client with the Byzantine agent's
    credentials can flood only its own keys, and the run is unchanged."""
    import subprocess

    from cpih_net.sim.scenario import load_scenario
    from orchestrator.launcher import python_command
    from tests.runtime.test_run import processes_mentioning

    run_id = new_run_id("attack-default")
    scenario = write_scenario(tmp_path / "s.toml", SCENARIO.replace("rounds = 6", "rounds = 50"))
    byzantine = load_scenario(scenario).byzantine_ids[0]
    out = tmp_path / "out"
    proc = subprocess.Popen(
        python_command("-m", "cpih_net.cli", "run", str(scenario), "--out", str(out),
                       "--run-id", run_id, "--round-timeout", str(ROUND_TIMEOUT)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        env={**os.environ, "CPIH_ZYGOTE": "0"})  # plain processes: their argv is visible
    flood: Flood | None = None
    stranger: zenoh.Session | None = None
    try:
        assert proc.stderr is not None
        endpoint = ""
        for line in proc.stderr:
            if "router tcp/" in line:
                endpoint = line.rsplit("router ", 1)[1].strip()
                break
        assert endpoint
        deadline = time.monotonic() + 60
        found = _processes(run_id)
        while len(found) < 6 and time.monotonic() < deadline:
            time.sleep(0.1)
            found = _processes(run_id)
        assert set(found) == {"orchestrator", *map(str, range(5))}
        dirs = {}
        for name, argv in found.items():
            bundle = Path(argv[argv.index("--keys") + 1])
            dirs[name] = bundle
            assert sorted(p.name for p in bundle.glob("*.key")) == [f"{name}.key"]
            assert bundle.stat().st_mode & 0o777 == 0o700
            assert (bundle / f"{name}.key").stat().st_mode & 0o777 == 0o600
            # no other participant's bundle (or the root holding them) on its command line
            others = {str(d) for n, d in dirs.items() if n != name} | {str(bundle.parent)}
            assert not others & set(argv)
        assert len(set(dirs.values())) == 6
        # a stranger is refused at the door
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/timeout_ms", "1500")
        with pytest.raises(zenoh.ZError):
            stranger = zenoh.open(conf)
        # with the Byzantine agent's credentials: junk on its own keys only
        argv = found[str(byzantine)]
        creds = zenoh.Config.from_file(argv[argv.index("--zenoh-config") + 1])
        creds.insert_json5("connect/endpoints", json.dumps([endpoint]))
        insider = zenoh.open(creds)
        flood = Flood(insider, run_id, victim=0, senders=[byzantine])
        flood.__enter__()
        code = proc.wait(240)
        assert flood.sent > 0
    finally:
        if flood is not None:
            flood.__exit__()
            flood.session.close()
        if stranger is not None:
            stranger.close()
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
            proc.wait()
    assert processes_mentioning(run_id) == []
    assert code == 0
    assert flood.sent > 1000
    assert_same_as_simulator(scenario, out)
    runtime = json.loads((out / "summary.json").read_text())["runtime"]
    assert runtime["lost_reports"] == [] and runtime["unheard_states"] == 0
    assert runtime["round_seconds_max"] < ROUND_TIMEOUT


def test_alive_tokens_that_come_and_go_make_nobody_departed(
        tmp_path: Path, router: str, rogue: zenoh.Session) -> None:
    """Copies of every agent's alive token, declared and undeclared over and over during the
    run: a vanished token is only a hint, and the router still sees the real one."""
    run_id = new_run_id("attack-depart")
    stop = threading.Event()

    def flicker() -> None:
        live = rogue.liveliness()
        while not stop.is_set():
            tokens = [live.declare_token(alive_key(run_id, i)) for i in range(5)]
            time.sleep(0.01)
            for token in tokens:
                token.undeclare()
            time.sleep(0.01)

    thread = threading.Thread(target=flicker, daemon=True)
    thread.start()
    try:
        runtime = _run(tmp_path, router, run_id)
    finally:
        stop.set()
        thread.join(10)
    assert runtime["down_agent_rounds"] == []


# ----------------------------------------------------------- the state caches (recovery)

DELAYED = SCENARIO + """
[[inject.faults]]
kind = "delay"        # agent 1's messages of rounds 2-3 arrive after 1.5 s: receivers ask
targets = [1]
delay_ms = 1500
start = 2
stop = 4
"""


def test_hostile_answers_and_a_query_flood_change_nothing(
        tmp_path: Path, router: str, rogue: zenoh.Session) -> None:
    """While receivers really ask for agent 1's late messages, the attacker answers every
    question on every state key first (forged values under agent 1's name, junk, oversized
    bytes) and floods every agent's state cache with questions (precise, wildcard, junk
    rounds). The answers are checked like pushes and dropped; the delayed pushes are taken
    when they come; the run equals the simulator and no round passes its timeout."""
    from cpih_net.wire.messages import StateMessage, encode_signed

    run_id = new_run_id("attack-cache")
    answered = [0]

    def answer(query: zenoh.Query) -> None:
        key = str(query.key_expr)
        parts = key.split("/")
        try:
            sender, receiver, round_ = int(parts[3]), int(parts[4]), \
                int(str(query.parameters.get("round")))
        except (IndexError, ValueError):
            return
        inner = encode_signed(StateMessage(run_id, round_, sender, receiver, (1e6, -1e6)))
        for payload in (_env(inner, os.urandom(64), os.urandom(16)), os.urandom(40),
                        b"\x00" * 70_000):
            with _quiet():
                query.reply(key, payload)
                answered[0] += 1

    queryable = rogue.declare_queryable(f"cpih/{run_id}/state/*/*",
                                        zenoh.handlers.Callback(answer, indirect=False))
    stop = threading.Event()
    asked = [0]

    def flood() -> None:
        selectors = [f"cpih/{run_id}/state/*/*", f"cpih/{run_id}/state/**?round=2"]
        selectors += [f"{state_key(run_id, j, k)}?round={r}" for j in range(5) for k in range(5)
                      if j != k for r in (0, 2, 3, 10**9)]
        k = 0
        while not stop.is_set():
            with _quiet():
                rogue.get(selectors[k % len(selectors)], zenoh.handlers.Callback(
                    lambda _reply: None, indirect=False), timeout=0.5)
            asked[0] += 1
            k += 1
            if k % 50 == 0:
                time.sleep(0.01)

    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        scenario = write_scenario(tmp_path / "s.toml", DELAYED)
        out = tmp_path / "out"
        done = cpih_run(scenario, out, run_id, "--connect", router, "--quiet",
                        "--round-timeout", str(ROUND_TIMEOUT), timeout=240)
    finally:
        stop.set()
        thread.join(10)
        queryable.undeclare()
    assert done.returncode == 0, done.stderr + done.stdout
    assert_same_as_simulator(scenario, out)
    runtime = json.loads((out / "summary.json").read_text())["runtime"]
    assert runtime["rounds_completed"] == 6 and runtime["lost_reports"] == []
    assert runtime["round_seconds_max"] < ROUND_TIMEOUT
    assert asked[0] > 500  # the flood ran through the run
    assert answered[0] > 0  # receivers asked, and the attacker answered them
    rejected = runtime["rejected_by_agents"]
    assert isinstance(rejected, dict)
    # its forgeries reached the tag check (and failed it, costing no signature check), its
    # junk the decoder
    assert any(v.get("tag", 0) > 0 for v in rejected.values()), rejected
    assert all(v.get("signature", 0) == 0 for v in rejected.values()), rejected


class _quiet:
    """Ignore Zenoh's refusals (a closed query, a reply after the timeout)."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> bool:
        return kind is not None and issubclass(kind, zenoh.ZError)
