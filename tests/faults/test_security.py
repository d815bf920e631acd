"""Security over real Zenoh: forged, replayed and foreign messages are dropped and counted;
signed equivocation becomes evidence naming the culprit; the deployment router's access control
stops an agent from speaking on another agent's keys."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from pathlib import Path

import msgpack
import pytest
import zenoh

from cpih_net.errors import ProtocolError
from cpih_net.net.bridge import AsyncSubscriber
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.evidence import Evidence
from cpih_net.wire.keys import state_inbox, state_key
from cpih_net.wire.links import LinkKeys
from cpih_net.wire.messages import Kind, StateMessage, encode_signed
from cpih_net.wire.signing import KeyRing, Signer, seal
from orchestrator.acl import write_deploy_config
from orchestrator.launcher import ProcessGroup, free_port, python_command
from tests.runtime.test_links import PATH1, _env, _sign1

RUN = "sec-run"


def _keys() -> tuple[dict[int, Signer], KeyRing]:
    signers = {i: Signer.generate(i) for i in range(4)}
    return signers, KeyRing({i: s.key.public_key() for i, s in signers.items()})


class _CountingRing(KeyRing):
    """The run's key ring, counting signature checks (the expensive step)."""

    def __init__(self, ring: KeyRing) -> None:
        super().__init__({i: ring.public_bytes(i) or b"" for i in range(4)})
        self.checks = 0

    def verify(self, sender: int, signed: bytes, signature: bytes) -> None:
        self.checks += 1
        super().verify(sender, signed, signature)


def _links(signers: dict[int, Signer], ring: KeyRing) -> dict[int, LinkKeys]:
    return {i: LinkKeys(RUN, s, ring) for i, s in signers.items()}


def _attacks(signers: dict[int, Signer], links: dict[int, LinkKeys]
             ) -> list[tuple[str, str, bytes]]:
    """(expected reason, key, payload) for a receiver 0 in round 5 that hears 1, 2 and 3."""
    s1, l1 = signers[1], links[1]
    inner = encode_signed(StateMessage(RUN, 5, 2, 0, (1.0, 1.0)))
    return [
        ("sender", state_key(RUN, 1, 0), seal(StateMessage(RUN, 5, 2, 0, (1.0, 1.0)),
                                              signers[2], links[2])),  # 2 on 1's key
        ("tag", state_key(RUN, 2, 0), _env(inner, _sign1(s1, inner))),  # 1 as 2, untagged
        ("tag", state_key(RUN, 2, 0), _env(inner, _sign1(s1, inner),  # 1's own tag
                                           l1.tag(1, 0, inner, _sign1(s1, inner), PATH1))),
        # version-4 style: signed on its own, no Merkle path
        ("path", state_key(RUN, 2, 0), msgpack.packb([inner, s1.sign(inner),
                                                      l1.tag(1, 0, inner, s1.sign(inner))])),
        ("round", state_key(RUN, 1, 0), seal(StateMessage(RUN, 4, 1, 0, (0.0, 0.0)), s1, l1)),
        ("run-id", state_key(RUN, 1, 0), seal(StateMessage("other-run", 5, 1, 0, (0.0, 0.0)),
                                              s1)),
        ("run-id", state_key("other-run", 1, 0), seal(StateMessage(RUN, 5, 1, 0, (0.0, 0.0)),
                                                      s1, l1)),
        ("tag", state_key(RUN, 3, 0), _env(encode_signed(
            StateMessage(RUN, 5, 3, 0, (0.0, 0.0))), bytes(64))),
        ("msgpack", state_key(RUN, 3, 0), b"\x92\xc4"),
    ]


@pytest.mark.asyncio
async def test_forged_replayed_and_foreign_messages_are_counted_over_zenoh(
        sessions: Callable[[], zenoh.Session]) -> None:
    signers, plain = _keys()
    ring = _CountingRing(plain)
    receiver, attacker = sessions(), sessions()
    loop = asyncio.get_running_loop()
    links = _links(signers, ring)
    acceptor = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1, 2, 3}), keyring=ring,
                        links=links[0])
    attacks = _attacks(signers, links)
    good = seal(StateMessage(RUN, 5, 1, 0, (0.25, 0.5)), signers[1], links[1])
    first = seal(StateMessage(RUN, 5, 3, 0, (9.0, 9.0)), signers[3], links[3])
    # equivocation: both validly signed and tagged by 3
    second = seal(StateMessage(RUN, 5, 3, 0, (-9.0, -9.0)), signers[3], links[3])
    with AsyncSubscriber(receiver, "cpih/*/state/*/0", loop) as sub:
        await asyncio.sleep(0.5)  # let the subscription reach the router
        for _, key, payload in attacks:
            attacker.put(key, payload)
        attacker.put(state_key(RUN, 1, 0), good)
        attacker.put(state_key(RUN, 3, 0), first)
        attacker.put(state_key(RUN, 3, 0), second)
        accepted = []
        expected = len(attacks) + 3
        deadline = time.monotonic() + 20
        for _ in range(expected):
            key, payload = await asyncio.wait_for(sub.queue.get(), deadline - time.monotonic())
            msg = acceptor.accept(key, payload, 5)
            if msg is not None:
                accepted.append(msg)
    want: dict[str, int] = {}
    for reason, _, _ in attacks:
        want[reason] = want.get(reason, 0) + 1
    want["equivocation"] = 1
    assert dict(acceptor.rejected) == want
    assert sorted(m.sender for m in accepted) == [1, 3]
    [ev] = acceptor.evidence
    assert (ev.culprit, ev.round, ev.receiver) == (3, 5, 0)
    assert ring.checks == 2  # only the equivocating pair: every forgery failed at the tag
    checked = Evidence.from_bytes(ev.to_bytes(), ring)  # anyone with the public keys agrees
    assert checked.culprit == 3


def test_evidence_cannot_frame_an_honest_sender() -> None:
    signers, ring = _keys()
    honest = seal(StateMessage(RUN, 2, 1, 0, (1.0, 2.0)), signers[1])
    inner = encode_signed(StateMessage(RUN, 2, 1, 0, (5.0, 5.0)))
    fake = _env(inner, _sign1(signers[0], inner))  # the receiver signs "for" 1
    with pytest.raises(ProtocolError, match="signature"):
        Evidence(RUN, 2, 1, 0, honest, fake).check(ring)
    with pytest.raises(ProtocolError, match="the same"):
        Evidence(RUN, 2, 1, 0, honest, bytes(honest)).check(ring)
    other_round = seal(StateMessage(RUN, 3, 1, 0, (5.0, 5.0)), signers[1])
    with pytest.raises(ProtocolError, match="differ in round"):
        Evidence(RUN, 2, 1, 0, honest, other_round).check(ring)
    other_receiver = seal(StateMessage(RUN, 2, 1, 2, (5.0, 5.0)), signers[1])
    with pytest.raises(ProtocolError, match="differ in receiver"):
        Evidence(RUN, 2, 1, 0, honest, other_receiver).check(ring)


def test_unsigned_runs_never_claim_evidence() -> None:
    acceptor = Acceptor(RUN, 0, Kind.STATE, 2, frozenset({1}), policy="none")
    one = seal(StateMessage(RUN, 1, 1, 0, (0.0, 0.0)), None)
    two = seal(StateMessage(RUN, 1, 1, 0, (1.0, 0.0)), None)
    assert acceptor.accept(state_key(RUN, 1, 0), one, 1) is not None
    assert acceptor.accept(state_key(RUN, 1, 0), two, 1) is None
    assert dict(acceptor.rejected) == {"duplicate": 1} and not acceptor.evidence


# --------------------------------------------------------------------------- the ACL router


def _open(config: Path, **extra: object) -> zenoh.Session:
    cfg = zenoh.Config.from_file(str(config))
    for key, value in extra.items():
        cfg.insert_json5(key, json.dumps(value))
    return zenoh.open(cfg)


def test_router_acl_confines_each_agent_to_its_own_keys(tmp_path: Path) -> None:
    port = free_port()
    write_deploy_config(tmp_path, 3, listen=f"tcp/127.0.0.1:{port}",
                        connect=f"tcp/127.0.0.1:{port}")
    router = _open(tmp_path / "zenoh-router-acl.json5")  # a real router session with the ACL
    opened = [router]
    try:
        a0, a2 = _open(tmp_path / "agent-0.json5"), _open(tmp_path / "agent-2.json5")
        opened += [a0, a2]
        got: list[str] = []
        tokens: list[str] = []
        sub = a2.declare_subscriber(state_inbox("r1", 2), lambda s: got.append(str(s.key_expr)))
        live = a2.liveliness().declare_subscriber(
            "cpih/r1/alive/*", lambda s: tokens.append(str(s.key_expr)), history=True)
        time.sleep(0.5)
        a0.put(state_key("r1", 0, 2), b"own key")
        a0.put(state_key("r1", 1, 2), b"agent 1's key")  # must be blocked by the router
        a0.put("cpih/r1/report/1", b"agent 1's report")
        own = a0.liveliness().declare_token("cpih/r1/alive/0")
        forged = a0.liveliness().declare_token("cpih/r1/alive/1")
        abort = a0.liveliness().declare_token("cpih/r1/control/abort")
        deadline = time.monotonic() + 10
        while (not got or not tokens) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # anything forged would have arrived by now, too
        assert got == [state_key("r1", 0, 2)]
        assert tokens == ["cpih/r1/alive/0"]
        for item in (sub, live, own, forged, abort):
            item.undeclare()
        # the wrong password is refused at the door
        with pytest.raises(zenoh.ZError):
            _open(tmp_path / "agent-1.json5", **{"transport/auth/usrpwd/password": "wrong",
                                                 "connect/timeout_ms": 1500})
    finally:
        for session in reversed(opened):
            session.close()


def test_only_the_sender_answers_for_its_state_messages_behind_the_acl(tmp_path: Path) -> None:
    """The state cache behind the router's ACL: agent 0 serves what it sent (a receiver that
    missed it gets it), agent 2 may ask, and agent 1 cannot answer in agent 0's name (its
    queryable on 0's state keys is refused by the router), so a forged answer never arrives."""
    from cpih_net.net.recovery import StateCache

    port = free_port()
    write_deploy_config(tmp_path, 3, listen=f"tcp/127.0.0.1:{port}",
                        connect=f"tcp/127.0.0.1:{port}")
    router = _open(tmp_path / "zenoh-router-acl.json5")
    opened = [router]
    try:
        a0, a1, a2 = (_open(tmp_path / f"agent-{i}.json5") for i in range(3))
        opened += [a0, a1, a2]
        cache = StateCache(a0, "r1", 0)

        class _Wire:
            def put(self, data: bytes) -> None:
                pass

        cache.offer(2, 4, b"agent 0's envelope")
        cache.emitting(_Wire()).put(b"agent 0's envelope")
        forged = a1.declare_queryable(
            state_key("r1", 0, 2), lambda q: q.reply(state_key("r1", 0, 2), b"forged by 1"))
        answers: list[bytes] = []
        deadline = time.monotonic() + 10
        while not answers and time.monotonic() < deadline:
            answers = [r.ok.payload.to_bytes() for r in
                       a2.get(f"{state_key('r1', 0, 2)}?round=4", timeout=1.0)
                       if r.ok is not None]
        assert answers == [b"agent 0's envelope"]
        forged.undeclare()
        cache.close()
    finally:
        for session in reversed(opened):
            session.close()


def test_a_whole_signed_run_passes_through_the_acl_router(tmp_path: Path,
                                                          group: ProcessGroup) -> None:
    """Every key the protocol uses is allowed for its owner: a run completes behind the ACL."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    write_deploy_config(tmp_path / "acl", 4, listen=endpoint, connect=endpoint)
    scenario = tmp_path / "s.toml"
    scenario.write_text('rounds = 3\nagents = 4\n[adversary]\ncount = 1\nstrategy = "drift"\n'
                        '[checks]\nmax_final_diameter = 100.0\n')
    keys = tmp_path / "keys"
    common = [str(scenario), "--run-id", "acl-run", "--connect", endpoint,
              "--round-timeout", "5", "--join-timeout", "60"]
    from cpih_net.wire.signing import bundle_dir, write_bundles

    write_bundles(keys, [0, 1, 2, 3, -1])
    router = group.start("router", python_command(
        "-m", "cpih_net.net.router", "--listen", endpoint, "--config",
        str(tmp_path / "acl" / "zenoh-router-acl.json5")), log_path=tmp_path / "router.log")
    del router
    orch = group.start("orchestrator", python_command(
        "-m", "cpih_net.cli", "orchestrate", *common, "--out", str(tmp_path / "out"),
        "--keys", str(bundle_dir(keys, -1)),
        "--zenoh-config", str(tmp_path / "acl" / "orchestrator.json5")),
        log_path=tmp_path / "orchestrator.log")
    for i in range(4):
        group.start(f"agent-{i}", python_command(
            "-m", "cpih_net.cli", "agent", "--id", str(i), *common,
            "--keys", str(bundle_dir(keys, i)), "--zenoh-config",
            str(tmp_path / "acl" / f"agent-{i}.json5")), log_path=tmp_path / f"agent-{i}.log")
    code = orch.process.wait(timeout=180)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert code == 0, (tmp_path / "orchestrator.log").read_text()
    assert summary["verdict"] == "pass"
    assert summary["runtime"]["rounds_completed"] == 3
    assert summary["runtime"]["lost_reports"] == []


def test_checked_in_deploy_acl_matches_the_generator() -> None:
    from orchestrator.acl import acl_rules

    text = (Path(__file__).resolve().parents[2] / "deploy" / "zenoh-router-acl.json5").read_text()
    doc = json.loads("\n".join(line for line in text.splitlines()
                               if not line.lstrip().startswith("//")))
    assert doc["access_control"] == acl_rules(6)
    assert doc["access_control"]["default_permission"] == "deny"
    zenoh.Config.from_file(str(Path(__file__).resolve().parents[2] / "deploy"
                               / "zenoh-router-acl.json5"))  # zenoh accepts it
