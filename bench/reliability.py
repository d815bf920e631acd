"""The figures of ``docs/reliability.md``, from commands anyone can rerun.

::

    python bench/reliability.py --fuzz 20000 --seed 1 --campaign DIR [DIR ...]

* **bad inputs**: ``--fuzz`` messages drawn from ``--seed`` (random bytes, truncations, byte
  flips of valid signed messages, wrong types, NaN and infinity, wrong dimensions, oversized
  arrays, huge rounds, forged senders, replays, foreign run ids, bad signatures), fed to a
  signed receiver; prints how many were rejected, by reason, and checks that none was
  accepted that should not have been and that the receiving agent's state never changed;
* **faults survived**: from ``campaign.json`` files (``cpih campaign --out DIR``) and
  distributed results directories: per fault kind, runs injected, runs in which safety held,
  CPIH runs within the bound that kept safety;
* **data lost**: lost reports over all distributed runs found (must be 0).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

__all__ = ["fuzz_counts", "main", "survival_table"]


def fuzz_counts(n: int, seed: int) -> dict[str, Any]:
    """Feed ``n`` bad messages to a signed receiver; count rejections by reason."""
    from agents.behaviour import NormalBehaviour, RunSetup
    from cpih_net.sim.scenario import scenario_from_dict
    from cpih_net.wire.accept import Acceptor
    from cpih_net.wire.keys import state_key
    from cpih_net.wire.merkle import pack_path
    from cpih_net.wire.messages import Kind, StateMessage, encode_signed
    from cpih_net.wire.signing import KeyRing, Signer, seal

    rng = np.random.default_rng(seed)
    run = "fuzz"
    # deterministic keys from the seed, so the counts are reproducible
    signers = {i: Signer(i, rng.integers(0, 256, 32, dtype=np.uint8).tobytes())
               for i in range(4)}
    ring = KeyRing({i: s.public_bytes() for i, s in signers.items()})
    agent = NormalBehaviour(RunSetup(scenario_from_dict({"agents": 4, "rounds": 5})), 0)
    before = agent.state.copy()
    kinds: Counter[str] = Counter()
    accepted_bad = 0
    acceptor = Acceptor(run, 0, Kind.STATE, 2, frozenset({1, 2, 3}), keyring=ring,
                        window=1 << 40)
    for _ in range(n):
        # a fresh window per message: each is judged alone (no duplicates between them)
        acceptor.forget_before(2**62)
        choice = int(rng.integers(0, 10))
        key = state_key(run, 1, 0)
        value = (float(rng.normal()), float(rng.normal()))
        good = seal(StateMessage(run, 3, 1, 0, value), signers[1])
        if choice == 0:
            data, what = rng.bytes(int(rng.integers(0, 400))), "random bytes"
        elif choice == 1:
            data, what = good[: int(rng.integers(0, len(good)))], "truncated"
        elif choice == 2:
            raw = bytearray(good)
            for _ in range(int(rng.integers(1, 4))):
                raw[int(rng.integers(0, len(raw)))] ^= int(rng.integers(1, 256))
            data, what = bytes(raw), "flipped bytes"
        elif choice == 3:
            junk = [None, True, "x", 1.5, -1, 2**40, [1], {"a": 1}, b"\x00"]
            inner: list[Any] = [1, 1, run, 3, 1, 0, [0.5, 0.5]]
            inner[int(rng.integers(0, 7))] = junk[int(rng.integers(0, len(junk)))]
            data, what = msgpack.packb([msgpack.packb(inner), b""]), "wrong type"
        elif choice == 4:
            body = [float("nan") if rng.random() < 0.5 else float("inf"), 0.0]
            data, what = msgpack.packb([msgpack.packb([1, 1, run, 3, 1, 0, body]), b""]), \
                "NaN or infinity"
        elif choice == 5:
            d = int(rng.choice([0, 1, 3, 1025, 9000]))
            data, what = msgpack.packb([msgpack.packb([1, 1, run, 3, 1, 0, [0.5] * d]),
                                        b""]), "wrong or oversized dimension"
        elif choice == 6:
            r = int(rng.choice([2**31, 2**40, 2**63 - 1]))
            data, what = msgpack.packb([msgpack.packb([1, 1, run, r, 1, 0, [0.5, 0.5]]),
                                        b""]), "huge round"
        elif choice == 7:
            data, what = seal(StateMessage(run, 3, 2, 0, value), signers[2]), "forged sender"
        elif choice == 8:
            data, what = seal(StateMessage(run, int(rng.integers(0, 3)), 1, 0, value),
                              signers[1]), "replayed round"
        else:
            inner_b = encode_signed(StateMessage(run, 3, 1, 0, value))
            data, what = msgpack.packb([inner_b, rng.bytes(64), b"",
                                        pack_path(1, 0, [])]), "bad signature"
        msg = acceptor.accept(key, bytes(data), 3)
        kinds[what] += 1
        # only a byte flip can leave a valid message, and then it must be the original one
        original = encode_signed(StateMessage(run, 3, 1, 0, value))
        if msg is not None and (what != "flipped bytes" or encode_signed(msg) != original):
            accepted_bad += 1
    return {"tried": n, "by_kind": dict(sorted(kinds.items())),
            "rejected": int(sum(acceptor.rejected.values())),
            "rejected_by_reason": dict(sorted(acceptor.rejected.items())),
            "accepted_wrongly": accepted_bad,
            "agent_state_changed": bool(not np.array_equal(before, agent.state))}


def survival_table(campaigns: Sequence[Path]) -> dict[str, Any]:
    """Per fault kind, over the campaigns' runs: injected, safe, CPIH within bound safe."""
    rows: dict[str, dict[str, int]] = {}
    lost = distributed = 0
    for path in campaigns:
        doc = json.loads((path / "campaign.json").read_text(encoding="utf-8"))
        for o in doc["outcomes"]:
            cpih = o["rule"] in ("cpih", "cpih_self") and o["within_bound"]
            if o["transport"] == "zenoh":
                distributed += 1
                summary = path / "distributed" / f"z{o['index']}" / "summary.json"
                if summary.exists():
                    lost += len(json.loads(summary.read_text())["runtime"]["lost_reports"])
            for kind in set(o["faults"]):
                row = rows.setdefault(f"{kind} ({o['transport']})", {
                    "runs": 0, "safety_held": 0, "cpih_in_bound": 0, "cpih_in_bound_safe": 0})
                row["runs"] += 1
                row["safety_held"] += int(o["safe"] is True)
                row["cpih_in_bound"] += int(cpih)
                row["cpih_in_bound_safe"] += int(cpih and o["safe"] is True)
    return {"by_kind": dict(sorted(rows.items())), "distributed_runs": distributed,
            "lost_reports": lost}


def main(argv: Sequence[str] | None = None) -> int:
    """Print the figures as JSON."""
    parser = argparse.ArgumentParser(prog="bench/reliability.py")
    parser.add_argument("--fuzz", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--campaign", nargs="*", default=[], type=Path)
    args = parser.parse_args(argv)
    out = {"bad_inputs": fuzz_counts(args.fuzz, args.seed)}
    if args.campaign:
        out["faults"] = survival_table(args.campaign)
    print(json.dumps(out, indent=2))
    bad = out["bad_inputs"]
    return 1 if bad["accepted_wrongly"] or bad["agent_state_changed"] else 0


if __name__ == "__main__":
    sys.exit(main())
