"""``cpih run`` with a Byzantine agent whose strategy plug-in fails: "cannot judge", exit 2.

Before, the Byzantine process died with a traceback in its log, the normal agents went on
without it, and the orchestrator judged the run as if the adversary had simply been silent
("pass", exit 0). Now the agent puts a signed failure notice (:mod:`cpih_net.wire.failure`)
and exits 2 with one line, and the orchestrator stops the run and judges it "unknown".
Real processes and real Zenoh on loopback.
"""

from __future__ import annotations

import json
import os
import textwrap
import time
from pathlib import Path

import msgpack
import pytest

from cpih_net.errors import ProtocolError
from cpih_net.wire.failure import FailureNotice, failure_key
from cpih_net.wire.signing import Signer, generate_keys
from tests.runtime.test_run import cpih_run, write_scenario

SCENARIO = """
name = "plugin-failure"
seed = 3
rounds = 4
agents = 5
dim = 2
[imprecision]
size = 0.4
[adversary]
count = 1
strategy = "{strategy}"
[checks]
max_final_diameter = 100.0
"""


def _logs(out: Path) -> str:
    return "\n".join(p.read_text(errors="replace") for p in sorted((out / "logs").iterdir()))


@pytest.mark.parametrize(("strategy", "expected"), [
    ("tests.sim.failing_strategies:Boom", "raised in round 2: RuntimeError: the plug-in exploded"),
    # (a value that is not finite is a message the receivers drop, not a failed plug-in:
    # tests/faults/test_one_loop.py)
])
def test_a_failing_plugin_in_a_byzantine_process_cannot_be_judged(
        tmp_path: Path, strategy: str, expected: str) -> None:
    scenario = write_scenario(tmp_path / "s.toml", SCENARIO.format(strategy=strategy))
    out = tmp_path / "out"
    started = time.monotonic()
    done = cpih_run(scenario, out, f"plugfail-{strategy.rsplit(':', 1)[1].lower()}",
                    "--round-timeout", "2", "--quiet")
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert "verdict: unknown" in done.stdout
    lines = [line for line in done.stderr.splitlines() if "cannot be judged" in line]
    assert lines and expected in lines[0] and "agent 4" in lines[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "unknown"
    assert summary["runtime"]["plugin_failures"][0]["agent"] == 4
    assert expected in summary["runtime"]["plugin_failures"][0]["message"]
    assert summary["runtime"]["rounds_completed"] < 4  # stopped, not run to the end
    logs = _logs(out)
    assert "Traceback" not in logs
    assert f"cpih agent: error: adversary.strategy: {strategy!r}" in logs
    assert time.monotonic() - started < 120


def test_a_plugin_that_cannot_load_is_refused_before_anything_starts(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "broken_agent_plugin.py").write_text(textwrap.dedent("""
        class S:
            def value(self, ctx)
                return 0
    """))
    scenario = write_scenario(tmp_path / "s.toml",
                              SCENARIO.format(strategy="broken_agent_plugin:S"))
    monkeypatch.setenv("PYTHONPATH",
                       f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    done = cpih_run(scenario, tmp_path / "out", "plugfail-syntax", "--quiet")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert done.stderr.startswith("cpih run: error: adversary.strategy:")
    assert "SyntaxError" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- the notice


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("keys")
    generate_keys(directory, [0, 1, 2, -1])
    return directory


def test_notice_round_trip_signed(keys: Path) -> None:
    from cpih_net.wire.signing import KeyRing

    ring = KeyRing.load(keys)
    notice = FailureNotice("r1", 2, "adversary.strategy: 'x' raised\nin round 3")
    got = FailureNotice.from_bytes(failure_key("r1", 2), notice.to_bytes(Signer.load(keys, 2)),
                                   run_id="r1", n_agents=3, keyring=ring)
    assert got.agent == 2 and got.message == "adversary.strategy: 'x' raised in round 3"


def _forged(keys: Path) -> list[tuple[str, bytes, str]]:
    good = FailureNotice("r1", 2, "boom")
    signed_by_1 = FailureNotice("r1", 2, "boom")._signed()
    return [
        (failure_key("r1", 2), good.to_bytes(None), "signature"),  # unsigned in a signed run
        (failure_key("r1", 2), msgpack.packb([signed_by_1, Signer.load(keys, 1).sign(
            signed_by_1)]), "signature"),  # agent 1 signing agent 2's notice
        (failure_key("r1", 1), good.to_bytes(Signer.load(keys, 2)), "sender"),  # wrong key
        (failure_key("r2", 2), good.to_bytes(Signer.load(keys, 2)), "run-id"),
        (failure_key("r1", 7), FailureNotice("r1", 7, "x").to_bytes(None), "sender"),
        ("cpih/r1/failed/orchestrator", good.to_bytes(None), "sender"),
        (failure_key("r1", 2), b"\xc1", "msgpack"),
        (failure_key("r1", 2), msgpack.packb([b"x"]), "envelope"),
        (failure_key("r1", 2), msgpack.packb([msgpack.packb([1, 2, 3, 4, 5, 6, 7]), b""]),
         "body"),
        (failure_key("r1", 2), b"\x00" * 5000, "too-large"),
    ]


def test_forged_or_malformed_notices_are_rejected(keys: Path) -> None:
    from cpih_net.wire.signing import KeyRing

    ring = KeyRing.load(keys)
    for key, data, reason in _forged(keys):
        with pytest.raises(ProtocolError) as info:
            FailureNotice.from_bytes(key, data, run_id="r1", n_agents=3, keyring=ring)
        assert info.value.reason == reason, (key, reason, info.value)


def test_cpih_run_records_and_warns_about_a_level_below_the_bound(tmp_path: Path) -> None:
    # not a plug-in failure, but the same kind of dishonest summary: rule.level = 1 with F = 1
    text = SCENARIO.format(strategy="static").replace("rounds = 4", "rounds = 2") \
        + "[rule]\nlevel = 1\n"
    scenario = write_scenario(tmp_path / "level.toml", text)
    out = tmp_path / "out"
    done = cpih_run(scenario, out, "plugfail-level", "--round-timeout", "2", "--quiet")
    assert done.returncode in (0, 1), done.stderr
    assert "note: rule.level = 1 makes CPIH safe against at most 0" in done.stderr
    resilience = json.loads((out / "summary.json").read_text())["resilience"]
    assert resilience["all_meet_sharp_bound"] is False and resilience["rule_level"] == 1
