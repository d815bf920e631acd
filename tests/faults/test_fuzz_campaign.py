"""The seeded fuzz campaign of ``bench/fuzz_messages.py``, small here and large under ``-m slow``.

The campaign drives the four receivers of a signed run (agent 0's STATE acceptor feeding a real
NormalBehaviour, the orchestrator's REPORT acceptor, both with their link keys, and both
control acceptors) with mutated,
structure-aware and random messages, and checks every message against an oracle written from
docs/protocol.md. These tests also check that the oracle can fail: a receiver that skips the
signature check, or the tag check, is caught.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

from cpih_net.errors import ProtocolError
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.messages import REASONS, Kind, StateMessage
from cpih_net.wire.signing import KeyRing, Signer, seal

BENCH = Path(__file__).resolve().parents[2] / "bench" / "fuzz_messages.py"


@pytest.fixture(scope="module")
def fuzz() -> ModuleType:
    spec = importlib.util.spec_from_file_location("fuzz_messages", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_messages"] = module
    spec.loader.exec_module(module)
    return module


def _check(camp: object, fuzz: ModuleType, messages: int) -> None:
    failures = camp.failures  # type: ignore[attr-defined]
    assert not failures, [(f.what, f.index, f.generator, f.target, f.detail)
                          for f in failures[:5]]
    by_generator = camp.by_generator  # type: ignore[attr-defined]
    assert sum(v for k, v in by_generator.items() if k != "genuine") == messages
    # every family ran, and the never-valid ones were never accepted
    for generator in ("flip", "truncate", "structured", "random-bytes", "wrong-key", "replay",
                      "other-run", "equivocation"):
        assert by_generator[generator] > 0, generator
    accepted = camp.accepted_by_generator  # type: ignore[attr-defined]
    assert not any(accepted[g] for g in fuzz.NEVER)
    for target, counts in camp.reasons.items():  # type: ignore[attr-defined]
        assert set(counts) <= set(REASONS), target
        assert sum(counts.values()) > 0, target
    # the genuine traffic still gets through (most of it: floods may spend a budget)
    genuine = camp.genuine  # type: ignore[attr-defined]
    got = camp.genuine_accepted  # type: ignore[attr-defined]
    assert got["state"] > genuine["state"] // 4
    assert got["ctl-orch"] > 0


def test_a_few_thousand_bad_messages(fuzz: ModuleType) -> None:
    camp = fuzz.Campaign(seed=7, rounds=10, per_round=200)
    camp.run(4000)
    _check(camp, fuzz, 4000)


def test_the_campaign_is_reproducible(fuzz: ModuleType) -> None:
    a, b = fuzz.Campaign(seed=3), fuzz.Campaign(seed=3)
    a.run(1500)
    b.run(1500)
    assert a.by_generator == b.by_generator
    assert a.reasons == b.reasons
    assert a.accepted_by_generator == b.accepted_by_generator


def test_the_oracle_catches_a_receiver_that_skips_signatures(
        fuzz: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(KeyRing, "verify", lambda self, sender, signed, signature: None)
    camp = fuzz.Campaign(seed=5, rounds=10, per_round=200)
    camp.run(3000)
    wrong = [f for f in camp.failures if f.what == "wrongly accepted"]
    assert wrong and all(f.detail in ("bad signature", "unsigned") for f in wrong)
    assert {f.generator for f in wrong} & {"wrong-key", "structured", "swap-fields"}


def test_the_oracle_catches_a_receiver_that_skips_tags(
        fuzz: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    """The STATE and REPORT receivers check per-link tags (protocol version 4): one that
    takes every tag as valid accepts forgeries, and the oracle (its own link keys, derived
    from the seeds with cryptography and hashlib) says so."""
    from cpih_net.wire.links import LinkKeys

    monkeypatch.setattr(LinkKeys, "check", lambda self, *args: True)
    camp = fuzz.Campaign(seed=5, rounds=10, per_round=200)
    camp.run(3000)
    wrong = [f for f in camp.failures if f.what == "wrongly accepted"]
    assert wrong and {f.target for f in wrong} <= {"state", "report"}
    assert {f.detail for f in wrong} <= {"bad tag", "not [bin, bin, bin]"}


def test_a_unicode_digit_in_a_key_is_rejected_not_a_crash() -> None:
    # "²".isdigit() holds but int("²") raises ValueError: found by the campaign
    signer = Signer.generate(1)
    acceptor = Acceptor("r", 0, Kind.STATE, 2, frozenset({1}),
                        keyring=KeyRing({1: signer.key.public_key()}))
    payload = seal(StateMessage("r", 1, 1, 0, (0.0, 0.0)), signer)
    for key in ("cpih/r/state/\u00b2/0", "cpih/r/state/\u0661/0"):
        with pytest.raises(ProtocolError) as err:
            acceptor.check(key, payload, 1)
        assert err.value.reason == "sender"
    assert acceptor.accept("cpih/r/state/1/0", payload, 1) is not None


@pytest.mark.slow
def test_a_hundred_thousand_bad_messages(fuzz: ModuleType) -> None:
    camp = fuzz.Campaign(seed=11)
    camp.run(100_000)
    _check(camp, fuzz, 100_000)
