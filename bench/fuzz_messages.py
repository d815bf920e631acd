"""A million bad messages: a seeded fuzz campaign against the receive path of every receiver.

    python bench/fuzz_messages.py --messages 1000000 --seed 1

Four receivers of one signed run (4 agents, d = 2) take the messages, exactly as the runtime
builds them: agent 0's STATE :class:`~cpih_net.wire.accept.Acceptor` (in-neighbours 1, 2, 3,
window 1) feeding a real :class:`agents.behaviour.NormalBehaviour` (its update runs at the end
of every round over the values accepted), the orchestrator's REPORT acceptor (window ``R``),
agent 0's :class:`~cpih_net.wire.accept.ControlAcceptor` (the orchestrator's ``open`` and
``abort``) and the orchestrator's (the agents' ``join`` and ``leave``). The run goes through
episodes of ``R`` rounds; in each round the genuine messages (signed openings, STATEs, REPORTs,
joins) arrive at random places among the hostile ones:

* mutations of valid signed messages: bit flips, byte overwrites, truncation, extension,
  header fields swapped (keeping the signature and tag, or re-signed and re-tagged by the real
  sender), re-signed and re-tagged by another participant, replays of earlier rounds, other
  run ids, other receivers, rounds far ahead, the right payload on the wrong key, other
  encodings of the same envelope, and second, different, validly signed and tagged messages
  (equivocation);
* structure-aware msgpack: envelopes of the right shape whose fields are hostile (wrong types,
  NaN and infinities, huge and negative integers, nested containers, extension types, huge
  claimed lengths, deep nesting, bodies of the wrong shape or dimension), unsigned, with random
  signatures, with a wrong key's, or validly signed by the real sender; STATE and REPORT ones
  untagged, with a random tag, or tagged by the real sender (also over a junk signature: what
  a Byzantine sender holding the link key can send);
* random bytes (some starting like an envelope, a few larger than any message may be).

The STATE and REPORT receivers hold their link keys (protocol version 4), as in a run: they
check tags, not signatures. Checked for every message: nothing escapes ``accept`` (zero
crashes); an accepted message passes an independent check written from docs/protocol.md (the
tag under a link key derived here from the seeds with ``cryptography``'s X25519 and
``hashlib``, or for CONTROL the ``cryptography`` Ed25519 verifier; the exact types and ranges,
the key, the receiver, freshness: zero wrongly accepted); a rejected
message leaves the receiver's state unchanged (what it accepted, what it opened, joined, left);
every rejection is counted under one of :data:`cpih_net.wire.messages.REASONS`. The budget
windows run on a virtual clock (one tick per message), so a run is a pure function of
``--seed``. Any failure prints a reproducer (``--stop-at INDEX`` replays the stream up to that
message and shows it). Exit code 0: every property held; 1: some failed.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import math
import sys
import time
import traceback
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey

from agents.behaviour import NormalBehaviour, RunSetup
from cpih_net.sim.scenario import scenario_from_dict
from cpih_net.wire.accept import Acceptor, ControlAcceptor
from cpih_net.wire.keys import control_key, report_key, state_key
from cpih_net.wire.links import LinkKeys
from cpih_net.wire.merkle import leaf_hash, pack_path, statement
from cpih_net.wire.messages import (
    MAX_AGENTS,
    MAX_CONTROL_BYTES,
    MAX_MESSAGE_BYTES,
    ORCHESTRATOR,
    PROTOCOL_VERSION,
    REASONS,
    ControlMessage,
    Kind,
    Message,
    ReportMessage,
    StateMessage,
    check_run_id,
    encode_signed,
)
from cpih_net.wire.signing import SIGNATURE_CONTEXT, KeyRing, Signer, seal_round

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/, run as a script
from tests.runtime import conformance_agent

RUN = "fuzz-run"
AGENTS = 4
DIM = 2
ME = 0  # the agent under test
SENDERS = (1, 2, 3)  # its in-neighbours (3 equivocates now and then: a Byzantine sender)
PARTICIPANTS = (ORCHESTRATOR, *range(AGENTS))
TARGETS = ("state", "report", "ctl-agent", "ctl-orch")

__all__ = ["Campaign", "Failure", "main"]


# -- the run's keys, made from the seed (reproducible) -------------------------------------------
def _signers(seed: int) -> dict[int, Signer]:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED]))
    return {p: Signer(p, rng.bytes(32)) for p in PARTICIPANTS}


def _pack(obj: Any) -> bytes:
    return bytes(msgpack.packb(obj, use_bin_type=True))


def _envelope(signed: bytes, signature: bytes, tag: bytes = b"", path: bytes = b"") -> bytes:
    return _pack([signed, signature, tag, path] if path else
                 [signed, signature, tag] if tag else [signed, signature])


def _path_ok(path: bytes) -> bool:
    """Whether ``path`` has the shape of section 7.2 (u16 n, u16 i, i < n <= 65534, depth
    siblings of 32 bytes): the conformance agent's check, written from the document alone."""
    return bool(conformance_agent.path_ok(path))


def _link_keys(seeds: dict[int, bytes]) -> dict[tuple[int, int], bytes]:
    """Every link key of the run, from docs/protocol.md section 7.1 alone (not the project's
    code): X25519 private key = SHA-512(seed)[:32], public u = (1 + y) / (1 - y)."""
    p = 2**255 - 19
    publics = {}
    for who, seed in seeds.items():
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

        raw = Ed25519PrivateKey.from_private_bytes(seed).public_key().public_bytes_raw()
        y = int.from_bytes(raw, "little") & ((1 << 255) - 1)
        publics[who] = ((1 + y) * pow(1 - y, p - 2, p) % p).to_bytes(32, "little")
    keys = {}
    for s_, seed in seeds.items():
        own = X25519PrivateKey.from_private_bytes(hashlib.sha512(seed).digest()[:32])
        for r_ in seeds:
            if r_ != s_:
                shared = own.exchange(X25519PublicKey.from_public_bytes(publics[r_]))
                keys[(s_, r_)] = hashlib.blake2b(b"cpih-net/v4/link\x00" +
                                                 f"{RUN}/{s_}/{r_}".encode(), key=shared,
                                                 digest_size=32).digest()
    return keys


# -- the independent acceptance check, from docs/protocol.md alone -------------------------------
def _int(v: object, lo: int, hi: int) -> bool:
    return type(v) is int and lo <= v <= hi


def _agent(chunk: str) -> int | None:
    """The agent a key chunk names: ASCII decimal without leading zeros."""
    if chunk.isascii() and chunk.isdigit() and (chunk == "0" or chunk[0] != "0") \
            and len(chunk) <= 5 and int(chunk) < MAX_AGENTS:
        return int(chunk)
    return None


def _vector(v: object) -> bool:
    return (type(v) is list and len(v) == DIM
            and all(type(x) is float and math.isfinite(x) for x in v))


@dataclass
class Oracle:
    """Says whether one receiver may accept a message, written from the protocol text."""

    target: str
    publics: dict[int, Any]
    rounds: int
    #: (sender, receiver) -> link key, for the tags of STATE and REPORT messages
    links: dict[tuple[int, int], bytes] = field(default_factory=dict)
    accepted: set[tuple[int, int]] = field(default_factory=set)  # (sender, round) accepted

    def allows(self, key: str, payload: bytes, current: int, control: ControlAcceptor | None,
               ) -> str | None:
        """``None`` if acceptable, else what is wrong (for the failure report)."""
        limit = MAX_CONTROL_BYTES if self.target.startswith("ctl") else MAX_MESSAGE_BYTES
        if len(payload) > limit:
            return "too large"
        parts = key.split("/")
        if len(parts) < 4 or parts[0] != "cpih" or parts[1] != RUN:
            return "foreign key"
        try:
            outer = msgpack.unpackb(payload, raw=False, strict_map_key=True, timestamp=0)
        except Exception:
            return "not one msgpack value"
        tagged = self.target in ("state", "report")  # version 4: these carry a tag
        parts_ = 4 if self.target == "state" else 3 if tagged else 2  # 5: STATE, a path
        if type(outer) is not list or len(outer) != parts_ \
                or any(type(x) is not bytes for x in outer):
            return f"not {parts_} bin"
        signed, signature = outer[0], outer[1]
        path = outer[3] if self.target == "state" else b""
        if self.target == "state" and not _path_ok(path):
            return "malformed path"
        try:
            inner = msgpack.unpackb(signed, raw=False, strict_map_key=True, timestamp=0)
        except Exception:
            return "signed part is not one msgpack value"
        if type(inner) is not list or len(inner) != 7:
            return "not 7 fields"
        version, kind, run_id, rnd, sender, receiver, body = inner
        if not (type(version) is int and version == PROTOCOL_VERSION and run_id == RUN
                and type(run_id) is str and _int(rnd, 0, 2**31 - 1)):
            return "header"
        if self.target == "state":
            # (the receiver chunk is the subscription's business: the message names its
            # receiver, and that is checked)
            if len(parts) != 5 or parts[2] != "state":
                return "wrong key"
            named = _agent(parts[3])
            if named not in SENDERS or not (_int(kind, 1, 1) and sender == named
                                            and _int(receiver, ME, ME)):
                return "sender/receiver/kind"
            if not (current <= rnd <= current + 1 and _vector(body)):
                return "round or body"
        elif self.target == "report":
            if len(parts) != 4 or parts[2] != "report":
                return "wrong key"
            named = _agent(parts[3])
            if named not in range(AGENTS) or not (_int(kind, 2, 2) and sender == named
                                                  and _int(receiver, -1, -1)):
                return "sender/receiver/kind"
            if not (current <= rnd <= current + self.rounds and type(body) is dict
                    and set(body) == {"state", "heard", "rejected", "empty"}
                    and _vector(body["state"]) and type(body["empty"]) is bool
                    and type(body["heard"]) is list
                    and all(_int(h, 0, MAX_AGENTS - 1) for h in body["heard"])
                    and type(body["rejected"]) is dict
                    and all(k in REASONS and _int(v, 0, 2**63 - 1)
                            for k, v in body["rejected"].items())):
                return "round or body"
        else:
            assert control is not None
            if len(parts) != 4 or parts[2] != "control":
                return "wrong key"
            if not (_int(kind, 3, 3) and _int(receiver, -1, -1) and type(body) is dict
                    and set(body) == {"op"} and _int(rnd, 0, self.rounds + 1)):
                return "control header or body"
            op = body["op"]
            if self.target == "ctl-agent":
                if parts[3] != "orchestrator" or sender != ORCHESTRATOR:
                    return "not the orchestrator"
                if not ((op == "open" and rnd > max(control.opened, 0) and rnd >= 1)
                        or (op == "abort" and not control.aborted)):
                    return "stale or not an orchestrator's op"
            else:
                named = _agent(parts[3])
                if named not in range(AGENTS) or sender != named:
                    return "not that agent"
                if not ((op == "join" and rnd > control.joined.get(named, 0))
                        or (op == "leave" and named not in control.left)):
                    return "stale or not an agent's op"
        if type(sender) is not int or sender not in self.publics or len(signature) != 64:
            return "unsigned"
        if tagged:  # the tag of the link, instead of the signature (section 6, step 6)
            receiver_id = ME if self.target == "state" else ORCHESTRATOR
            key_ = self.links.get((sender, receiver_id))
            if key_ is None or len(outer[2]) != 16 or not hmac.compare_digest(
                    hashlib.blake2b(signature + path + signed, key=key_,
                                    digest_size=16).digest(),
                    outer[2]):
                return "bad tag"
        else:
            try:
                self.publics[sender].verify(signature, SIGNATURE_CONTEXT + signed)
            except InvalidSignature:
                return "bad signature"
        if self.target in ("state", "report"):
            if (sender, rnd) in self.accepted:
                return "not fresh (slot already accepted)"
            self.accepted.add((sender, rnd))
        return None


# -- hostile values ------------------------------------------------------------------------------
_EDGE_INTS = (0, -1, 1, 2**31, 2**31 - 1, -2**31, 2**63 - 1, -2**63, 2**64 - 1, 65535, 65534, -2)
def _junk(rng: np.random.Generator, depth: int = 0) -> Any:
    """Anything msgpack can carry, hostile: wrong types, NaN, huge ints, containers."""
    c = int(rng.integers(0, 18 if depth < 3 else 12))
    if c == 0:
        return None
    if c == 1:
        return bool(rng.integers(0, 2))
    if c == 2:
        return _EDGE_INTS[int(rng.integers(0, len(_EDGE_INTS)))]
    if c == 3:
        return int(rng.integers(-2**62, 2**62))
    if c == 4:
        return float(rng.choice([math.nan, math.inf, -math.inf, -0.0, 1e308, -1e308, 5e-324]))
    if c == 5:
        return float(rng.normal() * 10.0 ** rng.integers(-5, 300))
    if c == 6:
        return rng.bytes(int(rng.integers(0, 80))).decode("latin-1")
    if c == 7:
        return rng.bytes(int(rng.integers(0, 80)))
    if c == 8:
        return str(rng.choice(["fuzz-run", "other", "", "x" * 65, "fuzz-run/", "*", "é"]))
    if c == 9:
        return msgpack.ExtType(int(rng.integers(0, 128)), rng.bytes(int(rng.integers(0, 9))))
    if c == 10:
        return [float(rng.normal())] * int(rng.choice([0, 1, 3, 1024, 1025, 1500]))
    if c == 11:
        return float(np.float32(rng.normal()))
    if c in (12, 13, 14):
        return [_junk(rng, depth + 1) for _ in range(int(rng.integers(0, 5)))]
    if c == 15:
        return {str(rng.choice(["state", "heard", "rejected", "empty", "op", "x"])):
                _junk(rng, depth + 1) for _ in range(int(rng.integers(0, 5)))}
    if c == 16:  # keys that are not strings (ints, bytes, None, floats: the hashable junk)
        keys = [_junk(rng, 3) for _ in range(int(rng.integers(1, 3)))]
        return {k: _junk(rng, 3) for k in keys if not isinstance(k, list | dict)}
    return [[[[[[[[[]]]]]]]]]


_KEYS = ("state/2/0", "state/1/1", "state/01/0", "report/3", "report/-1", "control/orchestrator",
         "control/2", "control/abort", "state/1/0/x", "state/*/0", "state/\u00b2/0",
         "report/\u0661", "control/\u00b9", "state/1", "report", "", "state/3/0", "report/0")

#: msgpack prefixes that claim far more than follows (array32, map32, bin32, str32), deep nests
_LIARS = (b"\xdd\xff\xff\xff\xff", b"\xdf\xff\xff\xff\xff", b"\xc6\xff\xff\xff\xff",
          b"\xdb\xff\xff\xff\xff", b"\x91" * 3000, b"\x81\xa1a" * 600, b"\xc1", b"\xd4\x05\x00")


@dataclass(frozen=True)
class Failure:
    """One broken property, with what reproduces it."""

    index: int
    what: str
    generator: str
    target: str
    key: str
    payload: bytes
    detail: str


@dataclass
class _Receiver:
    target: str
    acceptor: Acceptor | ControlAcceptor
    oracle: Oracle
    handled: int = 0
    accepted: int = 0
    none: int = 0
    ignored: int = 0


class Campaign:
    """A seeded stream of messages against the four receivers; :meth:`run` checks them all."""

    def __init__(self, seed: int, *, rounds: int = 20, per_round: int = 250) -> None:
        self.seed = seed
        self.rounds = rounds
        self.per_round = per_round
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF022]))
        self.signers = _signers(seed)
        self.publics = {p: s.key.public_key() for p, s in self.signers.items()}
        self.ring = KeyRing(dict(self.publics))
        self.links = {p: LinkKeys(RUN, s, self.ring) for p, s in self.signers.items()}
        self.link_keys = _link_keys({p: s.seed for p, s in self.signers.items()})
        self.setup = RunSetup(scenario_from_dict({"agents": AGENTS, "rounds": rounds,
                                                  "dim": DIM, "seed": seed}))
        self.tick = 0.0
        self.by_generator: Counter[str] = Counter()
        self.accepted_by_generator: Counter[str] = Counter()
        self.reasons: dict[str, Counter[str]] = {t: Counter() for t in TARGETS}
        self.failures: list[Failure] = []
        self.genuine = Counter[str]()
        self.genuine_accepted = Counter[str]()
        self.updates = 0
        self.old: deque[tuple[str, str, bytes]] = deque(maxlen=64)  # genuine, earlier rounds
        self.bases: dict[str, list[tuple[str, bytes]]] = {}  # valid messages to mutate

    # -- receivers -------------------------------------------------------------------------------
    def _clock(self) -> float:
        return self.tick

    def _episode(self) -> dict[str, _Receiver]:
        r = self.rounds
        return {
            "state": _Receiver("state", Acceptor(RUN, ME, Kind.STATE, DIM, frozenset(SENDERS),
                                                 keyring=self.ring, window=1, clock=self._clock,
                                                 links=self.links[ME]),
                               Oracle("state", self.publics, r, self.link_keys)),
            "report": _Receiver("report", Acceptor(RUN, ORCHESTRATOR, Kind.REPORT, DIM,
                                                   frozenset(range(AGENTS)), keyring=self.ring,
                                                   window=r, clock=self._clock,
                                                   links=self.links[ORCHESTRATOR]),
                                Oracle("report", self.publics, r, self.link_keys)),
            "ctl-agent": _Receiver("ctl-agent", ControlAcceptor(RUN, r, keyring=self.ring),
                                   Oracle("ctl-agent", self.publics, r)),
            "ctl-orch": _Receiver("ctl-orch", ControlAcceptor(
                RUN, r, agents=frozenset(range(AGENTS)), orchestrator=False, keyring=self.ring),
                Oracle("ctl-orch", self.publics, r)),
        }

    # -- genuine messages ------------------------------------------------------------------------
    def _seal(self, msg: Message, signer: int | None = None) -> bytes:
        if isinstance(msg, StateMessage) and signer is None:  # a real round: one leaf per
            j = msg.sender                                    # receiver, one signature
            others = [StateMessage(RUN, msg.round, j, k, self._value())
                      for k in range(AGENTS) if k not in (j, msg.receiver)]
            return seal_round([msg, *others], self.signers[j], self.links[j])[msg.receiver]
        signed = encode_signed(msg)
        who = msg.sender if signer is None else signer
        signature = self.signers[who].sign(signed)
        tagged = "state" if msg.kind == Kind.STATE else "report" if msg.kind == Kind.REPORT \
            else "control"
        return _envelope(signed, signature, self._tag_as(tagged, who, msg.receiver, signed,
                                                         signature))

    def _tag_as(self, target: str, who: object, receiver: object, signed: bytes,
                signature: bytes, path: bytes = b"") -> bytes:
        """What ``who`` puts as tag on a message to ``receiver``: the tag of its link when it
        has one (a participant can tag only its own links), else 16 random bytes; none on
        CONTROL messages."""
        if target not in ("state", "report"):
            return b""
        if (type(who) is int and who in self.links and type(receiver) is int
                and len(signature) == 64):
            key = self.links[who].key(who, receiver)
            if key is not None:
                return self.links[who].tag(who, receiver, signed, signature, path)
        return self.rng.bytes(16)

    def _state_sign_as(self, who: object, signed: bytes) -> tuple[bytes, bytes]:
        """(signature, path) of ``signed`` as the only message of a round, signed by ``who``
        (random bytes when ``who`` has no key or the fields make no statement)."""
        path = pack_path(1, 0, [])
        try:
            _, _, run, rnd, sender, _, _ = msgpack.unpackb(signed, strict_map_key=False)
            stmt = statement(check_run_id(run), rnd, sender, 1, leaf_hash(1, 0, signed))
        except Exception:  # hostile fields: no statement
            return self.rng.bytes(64), path
        if type(who) is int and who in self.signers:
            return self.signers[who].sign(stmt), path
        return self.rng.bytes(64), path

    def _resealed(self, target: str, who: object, inner: list[Any], new: bytes) -> bytes:
        """``new`` signed and tagged by ``who`` (as the real sender would, when it is it)."""
        if target == "state":
            signature, path = self._state_sign_as(who, new)
            return _envelope(new, signature, self._tag_as(target, who, inner[5], new,
                                                          signature, path), path)
        signature = self._sign_as(who, new)
        return _envelope(new, signature, self._tag_as(target, who, inner[5], new, signature))

    def _value(self) -> tuple[float, ...]:
        return tuple(float(x) for x in self.rng.normal(size=DIM) * 10.0 ** self.rng.integers(
            -3, 4))

    def _genuine(self, target: str, r: int, sender: int | None = None) -> tuple[str, bytes]:
        if target == "state":
            j = int(self.rng.choice(SENDERS)) if sender is None else sender
            return state_key(RUN, j, ME), self._seal(StateMessage(RUN, r, j, ME, self._value()))
        if target == "report":
            j = int(self.rng.integers(0, AGENTS)) if sender is None else sender
            rej = {str(k): int(self.rng.integers(0, 9)) for k in
                   self.rng.choice(list(REASONS), size=int(self.rng.integers(0, 4)))}
            heard = sorted(int(h) for h in SENDERS if h != j and self.rng.random() < 0.8)
            return report_key(RUN, j), self._seal(ReportMessage(
                RUN, r, j, ORCHESTRATOR, state=self._value(), heard=heard,
                rejected=tuple(rej.items()), empty=bool(self.rng.random() < 0.1)))
        if target == "ctl-agent":
            op = "open" if self.rng.random() < 0.95 else "abort"
            return control_key(RUN, ORCHESTRATOR), self._seal(ControlMessage(
                RUN, min(r, self.rounds + 1), ORCHESTRATOR, ORCHESTRATOR, op=op))
        j = int(self.rng.integers(0, AGENTS)) if sender is None else sender
        op = "join" if self.rng.random() < 0.8 else "leave"
        return control_key(RUN, j), self._seal(ControlMessage(
            RUN, min(r, self.rounds + 1), j, ORCHESTRATOR, op=op))

    # -- the three families of hostile messages --------------------------------------------------
    def _mutated(self, target: str, r: int) -> tuple[str, str, bytes]:
        rng = self.rng
        pool = self.bases[target]
        key, good = pool[int(rng.integers(0, len(pool)))]
        c = int(rng.integers(0, 15))
        if c == 0:
            raw = bytearray(good)
            for _ in range(int(rng.integers(1, 5))):
                raw[int(rng.integers(0, len(raw)))] ^= 1 << int(rng.integers(0, 8))
            return "flip" if raw != good else "no-op", key, bytes(raw)  # (a bit flipped twice)
        if c == 1:
            raw = bytearray(good)
            raw[int(rng.integers(0, len(raw)))] = int(rng.integers(0, 256))
            return "overwrite" if raw != good else "no-op", key, bytes(raw)
        if c == 2:
            return "truncate", key, good[:int(rng.integers(0, len(good)))]
        if c == 3:
            tail = rng.bytes(int(rng.integers(1, 20))) if rng.random() < 0.5 \
                else _pack(_junk(rng))
            return "extend", key, good + tail
        signed, sig, *tag = msgpack.unpackb(good)
        inner = msgpack.unpackb(signed, strict_map_key=False)
        if c == 4:
            a = int(rng.integers(0, 7))
            b = (a + int(rng.integers(1, 7))) % 7
            same = inner[a] == inner[b] and type(inner[a]) is type(inner[b])
            inner[a], inner[b] = inner[b], inner[a]
            new = _pack(inner)
            if rng.random() < 0.5:  # (swapping two equal fields gives the genuine message)
                return "swap-equal" if same else "swap-fields", key, _envelope(new, sig, *tag)
            return "swap-fields-resigned", key, self._resealed(target, inner[4], inner, new)
        if c == 5 and target == "state":
            wrong = int(rng.choice([p for p in PARTICIPANTS if p != inner[4]]))
            wrong_sig, path = self._state_sign_as(wrong, signed)
            return "wrong-key", key, _envelope(signed, wrong_sig, self._tag_as(
                target, wrong, inner[5], signed, wrong_sig, path), path)
        if c == 5:
            wrong = int(rng.choice([p for p in PARTICIPANTS if p != inner[4]]))
            wrong_sig = self.signers[wrong].sign(signed)
            return "wrong-key", key, _envelope(signed, wrong_sig, self._tag_as(
                target, wrong, inner[5], signed, wrong_sig))
        if c == 6 and self.old:
            _target, k, payload = self.old[int(rng.integers(0, len(self.old)))]
            return "replay", k, payload
        if c in (6, 7):
            inner[2] = str(rng.choice(["other", "fuzz-run2", "fuzz-ru", "FUZZ-RUN"]))
            new = _pack(inner)
            return "other-run", key, self._resealed(target, inner[4], inner, new)
        if c == 8:
            inner[5] = int(rng.choice([-1, 1, 2, 3, 4, 65534])) if target == "state" \
                else int(rng.choice([0, 1, 2, 65534]))
            new = _pack(inner)
            return "other-receiver", key, self._resealed(target, inner[4], inner, new)
        if c == 9:  # rounds this receiver may not take (already finished, or too far ahead)
            bad = {"state": [r + 2, r + 3, 2**31 - 1, r - 1],
                   "report": [r - 1, r + self.rounds + 1, 2**31 - 1]}.get(
                target, [self.rounds + 2, 2**31 - 1])
            inner[3] = int(rng.choice(bad))
            new = _pack(inner)
            return "far-round", key, self._resealed(target, inner[4], inner, new)
        if c == 10:
            other = str(_KEYS[int(rng.integers(0, len(_KEYS)))])
            if other == key.split("/", 2)[2] or (target == "state" and other == "state/1/1"):
                # the right key, or another receiver's chunk (its subscription's business: the
                # message names its receiver, and that is checked)
                return "right-key", key, good
            run = RUN if rng.random() < 0.8 else "other"
            return "wrong-key-expression", f"cpih/{run}/{other}", good
        if c == 11:  # the same envelope, encoded with wider msgpack headers
            wide = (b"\xdc\x00" + bytes([2 + len(tag)]) + b"\xc6" + len(signed).to_bytes(4, "big")
                    + signed + b"\xc6" + len(sig).to_bytes(4, "big") + sig
                    + b"".join(b"\xc6" + len(t).to_bytes(4, "big") + t for t in tag))
            return "re-encoded", key, wide
        if c == 13 and target == "state":
            return self._bad_path(key, signed, sig, tag[0], tag[1], inner)
        if c == 12 and target in ("state", "report"):
            # the real sender signs a second, different message for the slot: equivocation
            if target == "state":
                inner[6] = list(self._value())
            else:
                inner[6]["state"] = list(self._value())
            new = _pack(inner)
            return "equivocation", key, self._resealed(target, inner[4], inner, new)
        # a genuine message of a participant that may not send this (an agent's "open")
        # (an agent may sign anything as itself; nobody but the orchestrator signs as it)
        sender = int(rng.choice(PARTICIPANTS))
        op = str(rng.choice(["open", "abort", "join", "leave", "OPEN", ""]))
        new = _pack([PROTOCOL_VERSION, 3, RUN, int(rng.integers(0, self.rounds + 3)), sender,
                     -1, {"op": op}])
        signer = sender if sender != ORCHESTRATOR else int(rng.integers(0, AGENTS))
        return "control-impersonation", key, _envelope(new, self._sign_as(signer, new))

    def _bad_path(self, key: str, signed: bytes, sig: bytes, tag: bytes, path: bytes,
                  inner: list[Any]) -> tuple[str, str, bytes]:
        """A genuine STATE message with its path changed: a sibling flipped, the index or the
        leaf count changed, siblings added or removed; keeping the tag, or re-tagged by the
        real sender (a Byzantine sender's own junk: a valid tag over a path to nowhere)."""
        rng = self.rng
        n, siblings = int.from_bytes(path[:2], "big"), path[4:]
        c = int(rng.integers(0, 6))
        if c == 0 and siblings:
            b = bytearray(path)
            b[4 + int(rng.integers(0, len(siblings)))] ^= 1 << int(rng.integers(0, 8))
            new = bytes(b)
        elif c == 1:
            new = path[:2] + int(rng.integers(0, 65536)).to_bytes(2, "big") + siblings
        elif c == 2:
            new = int(rng.choice([0, 1, n + 1, 65534, 65535])).to_bytes(2, "big") + path[2:]
        elif c == 3:
            new = path + rng.bytes(32 * int(rng.integers(1, 18)))
        elif c == 4:
            new = path[:max(4, len(path) - 32 * int(rng.integers(1, 3)))]
        else:
            new = path[:4] + rng.bytes(len(siblings))
        what = "path-" + ("flip", "index", "count", "long", "short", "siblings")[c]
        if rng.random() < 0.5:
            return what, key, _envelope(signed, sig, tag, new or b"\x00")
        return what + "-retagged", key, _envelope(signed, sig, self._tag_as(
            "state", inner[4], inner[5], signed, sig, new), new or b"\x00")

    def _sign_as(self, who: object, signed: bytes) -> bytes:
        if type(who) is int and who in self.signers:
            return self.signers[who].sign(signed)
        return self.rng.bytes(64)

    def _structured(self, target: str, r: int) -> tuple[str, str, bytes]:
        rng = self.rng
        kind = {"state": 1, "report": 2}.get(target, 3)
        sender = int(rng.choice(SENDERS)) if target == "state" else int(rng.integers(0, AGENTS))
        if target == "ctl-agent":
            sender = ORCHESTRATOR
        receiver = ME if target == "state" else -1
        if target == "state":
            body: Any = [float(x) for x in self._value()]
        elif target == "report":
            body = {"state": list(self._value()), "heard": [1, 2], "rejected": {}, "empty": False}
        else:
            body = {"op": str(rng.choice(["open", "abort"] if sender == -1 else
                                         ["join", "leave"]))}
        inner: list[Any] = [PROTOCOL_VERSION, kind, RUN, r, sender, receiver, body]
        for k in range(7):
            if rng.random() < 0.3:
                inner[k] = _junk(rng)
        if isinstance(inner[6], dict) and rng.random() < 0.5:
            for k in list(inner[6]):
                if rng.random() < 0.5:
                    inner[6][k] = _junk(rng)
        if rng.random() < 0.1:
            inner = inner[:int(rng.integers(0, 7))] if rng.random() < 0.5 \
                else [*inner, _junk(rng)]
        try:
            signed = _pack(inner)
        except (OverflowError, ValueError, TypeError):
            signed = _pack([PROTOCOL_VERSION, kind, RUN, r, sender, receiver, None])
        if rng.random() < 0.1:
            signed = bytes(rng.choice(_LIARS)) + signed[:int(rng.integers(0, len(signed) + 1))]
        s = int(rng.integers(0, 5))
        signature = (b"" if s == 0 else rng.bytes(64) if s == 1
                     else rng.bytes(int(rng.integers(1, 100))) if s == 2
                     else self.signers[int(rng.choice(PARTICIPANTS))].sign(signed) if s == 3
                     else self._sign_as(inner[4] if len(inner) > 4 else None, signed))
        path = b""
        if target == "state" and len(signature) == 64:  # signed STATE: a round of one
            p = rng.random()
            if p < 0.6:
                signature, path = self._state_sign_as(
                    inner[4] if len(inner) > 4 and s == 4 else None, signed)
            else:
                path = (pack_path(1, 0, []) if p < 0.8 else rng.bytes(int(rng.integers(0, 40)))
                        if p < 0.9 else pack_path(3, int(rng.integers(0, 3)), [rng.bytes(32)]))
        t = rng.random()  # STATE and REPORT: mostly tagged as the named sender would
        tag = (b"" if t < 0.1 else rng.bytes(16) if t < 0.2 else
               self._tag_as(target, inner[4] if len(inner) > 4 else None,
                            inner[5] if len(inner) > 5 else None, signed, signature, path))
        if rng.random() < 0.05:
            payload = _pack([signed] if rng.random() < 0.3 else
                            [signed.decode("latin-1"), signature] if rng.random() < 0.5 else
                            [signed, signature, b""] if rng.random() < 0.5 else
                            [signed, signature, tag or b"x", b""])
        else:
            payload = _envelope(signed, signature, tag, path)
        if target == "state":
            key = state_key(RUN, sender if type(sender) is int and sender >= 0 else 1, ME)
        elif target == "report":
            key = report_key(RUN, sender)
        else:
            key = control_key(RUN, sender)
        return "structured", key, payload

    def _random(self, target: str, r: int) -> tuple[str, str, bytes]:
        rng = self.rng
        u = rng.random()
        n = int(rng.geometric(0.01)) if u < 0.999 else int(rng.integers(65_000, 70_000))
        data = rng.bytes(n)
        if u < 0.3:
            data = b"\x92\xc4" + data  # starts like an envelope
        key = {"state": state_key(RUN, int(rng.choice(SENDERS)), ME),
               "report": report_key(RUN, int(rng.integers(0, AGENTS))),
               "ctl-agent": control_key(RUN, ORCHESTRATOR),
               "ctl-orch": control_key(RUN, int(rng.integers(0, AGENTS)))}[target]
        return "random-bytes", key, data

    # -- the loop --------------------------------------------------------------------------------
    def _deliver(self, index: int, rec: _Receiver, generator: str, key: str, payload: bytes,
                 current: int, stop_at: int | None) -> Any:
        acc = rec.acceptor
        if isinstance(acc, Acceptor):
            before: Any = dict(acc._seen)
            repeat = False
        else:
            before = (acc.opened, acc.aborted, dict(acc.joined), frozenset(acc.left))
            repeat = payload in acc._last.values()
        counted = sum(acc.rejected.values())
        if stop_at is not None and index == stop_at:
            print(f"message {index}: generator {generator}, receiver {rec.target}, "
                  f"round {current}\n  key {key}\n  payload {payload.hex()}")
        self.tick += 1e-4  # virtual time: 10,000 messages per second
        try:
            msg = acc.accept(key, payload, current)
        except Exception:
            self._fail(index, "crash", generator, rec.target, key, payload,
                       traceback.format_exc(limit=6))
            return None
        rec.handled += 1
        self.by_generator[generator] += 1
        rejected = sum(acc.rejected.values()) - counted
        if msg is None:
            rec.none += 1
            rec.ignored += repeat
            after = dict(acc._seen) if isinstance(acc, Acceptor) else (
                acc.opened, acc.aborted, dict(acc.joined), frozenset(acc.left))
            if after != before:
                self._fail(index, "state changed by a rejected message", generator, rec.target,
                           key, payload, f"{before!r} -> {after!r}")
            if rejected != (0 if repeat else 1) or not set(acc.rejected) <= set(REASONS):
                self._fail(index, "rejection not counted under one reason", generator,
                           rec.target, key, payload, f"counted {rejected}: {acc.rejected}")
            return None
        rec.accepted += 1
        self.accepted_by_generator[generator] += 1
        why = rec.oracle.allows(key, payload, current,
                                acc if isinstance(acc, ControlAcceptor) else None) \
            if not isinstance(acc, ControlAcceptor) else self._control_oracle(rec, key, payload,
                                                                              before)
        if why is not None:
            self._fail(index, "wrongly accepted", generator, rec.target, key, payload, why)
        elif generator in NEVER:
            self._fail(index, "accepted from a never-valid generator", generator, rec.target,
                       key, payload, f"{msg!r}")
        if rejected:
            self._fail(index, "accepted and counted as rejected", generator, rec.target, key,
                       payload, str(acc.rejected))
        return msg

    def _control_oracle(self, rec: _Receiver, key: str, payload: bytes, before: Any) -> str | None:
        # judge against the state *before* the message changed it
        shadow = ControlAcceptor(RUN, self.rounds, keyring=self.ring)
        shadow.opened, shadow.aborted, shadow.joined, shadow.left = (
            before[0], before[1], dict(before[2]), set(before[3]))
        return rec.oracle.allows(key, payload, 0, shadow)

    def _fail(self, index: int, what: str, generator: str, target: str, key: str,
              payload: bytes, detail: str) -> None:
        self.failures.append(Failure(index, what, generator, target, key, payload, detail))

    def run(self, messages: int, *, stop_at: int | None = None,
            progress: Callable[[int], None] | None = None) -> None:
        """Send ``messages`` hostile messages (plus the genuine traffic between them)."""
        rng = self.rng
        index = 0
        while index < messages:
            recv = self._episode()
            self.old.clear()  # (a new episode is a new run: same keys, so never replayable)
            behaviour = NormalBehaviour(self.setup, ME)
            for j in range(AGENTS):  # every agent joins at round 1
                key, payload = self._genuine("ctl-orch", 1, sender=j)
                self._genuine_deliver(index, recv["ctl-orch"], key, payload, 0, stop_at)
            for r in range(1, self.rounds + 1):
                genuine = [("ctl-agent", *self._genuine("ctl-agent", r))]
                genuine += [("state", *self._genuine("state", r, sender=j)) for j in SENDERS]
                genuine += [("report", *self._genuine("report", r, sender=j))
                            for j in range(AGENTS)]
                if rng.random() < 0.3:  # an early STATE of the next round
                    genuine.append(("state", *self._genuine("state", r + 1)))
                # what the mutations start from: valid messages of this round and the next
                self.bases = {t: [self._genuine(t, r + k % 2) for k in range(4)]
                              for t in TARGETS}
                at = sorted(int(x) for x in rng.integers(0, self.per_round, size=len(genuine)))
                received: dict[int, tuple[float, ...]] = {}
                g = 0
                for k in range(self.per_round):
                    while g < len(genuine) and at[g] == k:
                        target, key, payload = genuine[g]
                        msg = self._genuine_deliver(index, recv[target], key, payload, r,
                                                    stop_at)
                        if isinstance(msg, StateMessage) and msg.round == r:
                            received[msg.sender] = msg.value
                        g += 1
                    if index >= messages:
                        break
                    target = TARGETS[int(rng.integers(0, 4))]
                    u = rng.random()
                    family = self._mutated if u < 0.4 else self._structured if u < 0.75 \
                        else self._random
                    generator, key, payload = family(target, r)
                    msg = self._deliver(index, recv[target], generator, key, payload, r,
                                        stop_at)
                    if isinstance(msg, StateMessage) and msg.round == r:
                        received[msg.sender] = msg.value
                    index += 1
                    if progress is not None and index % 10_000 == 0:
                        progress(index)
                    if stop_at is not None and index > stop_at:
                        return
                for target, key, payload in genuine[:1 + len(SENDERS) + AGENTS]:  # round r's
                    self.old.append((target, key, payload))
                # the agent's update over what it accepted (the real rule, CPIH)
                behaviour.update(r, received)
                self.updates += 1
                if not np.all(np.isfinite(behaviour.state)):
                    self._fail(index, "agent state not finite", "update", "state", "", b"",
                               repr(behaviour.state))
                st_acc = recv["state"].acceptor
                assert isinstance(st_acc, Acceptor)
                st_acc.forget_before(r + 1)
                rep_acc = recv["report"].acceptor
                assert isinstance(rep_acc, Acceptor)
                rep_acc.forget_before(r + 1)
                for rec in recv.values():
                    for reason, n in rec.acceptor.rejected.items():
                        self.reasons[rec.target][reason] += n
                    rec.acceptor.rejected.clear()
                if index >= messages:
                    break
                for oracle_rec in recv.values():  # the slots of finished rounds are done
                    oracle_rec.oracle.accepted = {s for s in oracle_rec.oracle.accepted
                                                  if s[1] > r}

    def _genuine_deliver(self, index: int, rec: _Receiver, key: str, payload: bytes,
                         current: int, stop_at: int | None) -> Any:
        self.genuine[rec.target] += 1
        msg = self._deliver(index, rec, "genuine", key, payload, current, None)
        self.by_generator["genuine"] -= 1  # genuine messages are not counted as hostile
        if msg is not None:
            self.accepted_by_generator["genuine"] -= 1
            self.genuine_accepted[rec.target] += 1
        return msg


#: generators whose messages must never be accepted, whatever the receiver's state
NEVER = frozenset({"flip", "overwrite", "truncate", "extend", "swap-fields", "wrong-key",
                   "replay", "other-run", "other-receiver", "far-round", "wrong-key-expression",
                   "random-bytes"})


def main(argv: list[str] | None = None) -> int:
    """Run the campaign, print the table, exit 0 when every property held."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=20, help="rounds per episode")
    ap.add_argument("--per-round", type=int, default=250, help="hostile messages per round")
    ap.add_argument("--stop-at", type=int, default=None,
                    help="replay the stream up to this message index and print it")
    args = ap.parse_args(argv)
    camp = Campaign(args.seed, rounds=args.rounds, per_round=args.per_round)
    t0 = time.perf_counter()
    last = [t0]

    def progress(n: int) -> None:
        if n % 100_000 == 0:
            now = time.perf_counter()
            print(f"  {n:>9,} messages  {100_000 / (now - last[0]):>8,.0f}/s", file=sys.stderr)
            last[0] = now

    camp.run(args.messages, stop_at=args.stop_at, progress=progress)
    elapsed = time.perf_counter() - t0
    hostile = sum(v for k, v in camp.by_generator.items() if k != "genuine")
    wrongly = [f for f in camp.failures if f.what == "wrongly accepted"]
    never = {g: camp.accepted_by_generator[g] for g in NEVER if camp.accepted_by_generator[g]}
    print(f"seed {args.seed}: {hostile:,} hostile messages in {elapsed:.1f} s "
          f"({hostile / elapsed:,.0f} messages/s), plus "
          f"{sum(camp.genuine.values()):,} genuine ({sum(camp.genuine_accepted.values()):,} "
          f"accepted), {camp.updates:,} agent updates")
    print(f"{'generator':<24}{'messages':>11}{'accepted':>10}")
    for g, n in sorted(camp.by_generator.items()):
        if g != "genuine":
            print(f"{g:<24}{n:>11,}{camp.accepted_by_generator[g]:>10,}")
    print(f"\n{'rejected for':<16}" + "".join(f"{t:>11}" for t in TARGETS))
    for reason in REASONS:
        row = [camp.reasons[t][reason] for t in TARGETS]
        if any(row):
            print(f"{reason:<16}" + "".join(f"{n:>11,}" for n in row))
    print(f"\nwrongly accepted: {len(wrongly)}; accepted from never-valid generators: "
          f"{sum(never.values())}; crashes: "
          f"{sum(f.what == 'crash' for f in camp.failures)}; other failures: "
          f"{sum(f.what not in ('crash', 'wrongly accepted') for f in camp.failures)}")
    for f in camp.failures[:10]:
        print(f"FAIL {f.what} at message {f.index} ({f.generator} -> {f.target}): {f.detail}\n"
              f"  reproduce: python bench/fuzz_messages.py --seed {args.seed} "
              f"--rounds {args.rounds} --per-round {args.per_round} --messages {f.index + 1} "
              f"--stop-at {f.index}")
    return 1 if camp.failures or never else 0


if __name__ == "__main__":
    sys.exit(main())
