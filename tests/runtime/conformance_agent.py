"""An agent written from docs/protocol.md (version 5) alone: zenoh, msgpack, cryptography and
hashlib, no cpih_net import.

Two behaviours, both on a complete graph:

* ``mean ALPHA X0...``: an honest agent whose update is
  ``x <- x + alpha * (mean(own and heard values) - x)`` (the scenario rule "mean",
  imprecision 0); it sends its true state to everyone and reports every round;
* ``static P...``: a Byzantine agent that shows everyone the fixed point P every round (the
  scenario strategy "static" with ``point = P``) and sends no reports.

KEYS is the agent's own key bundle (section 7: its private key and public.json), or ``none``
for an unsigned run.

Usage: python conformance_agent.py ENDPOINT RUN_ID ID N ROUNDS KEYS|none mean ALPHA X0 [X0 ...]
       python conformance_agent.py ENDPOINT RUN_ID ID N ROUNDS KEYS|none static P [P ...]
"""

import hashlib
import hmac
import json
import sys
import threading
import time
from pathlib import Path

import msgpack
import zenoh
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey

VERSION = 5
STATE, REPORT, CONTROL = 1, 2, 3
CONTEXT = b"cpih-net/v1/message\x00"  # section 4.1
LINK_CONTEXT = b"cpih-net/v4/link\x00"  # section 7.1
LEAF, NODE = b"\x00cpih-net/v5/leaf", b"\x01cpih-net/v5/node"  # section 7.2
ROUND_CONTEXT = b"cpih-net/v5/round\x00"
P = 2**255 - 19


def montgomery_u(ed25519_public: bytes) -> bytes:
    """Section 7.1: the X25519 public key of an Ed25519 public key, u = (1 + y) / (1 - y)."""
    y = int.from_bytes(ed25519_public, "little") & ((1 << 255) - 1)
    return ((1 + y) * pow(1 - y, P - 2, P) % P).to_bytes(32, "little")


def link_keys(run, me, seed, publics):
    """Section 7.1: the key of every link to and from this agent, (sender, receiver) -> key."""
    own = X25519PrivateKey.from_private_bytes(hashlib.sha512(seed).digest()[:32])
    keys = {}
    for name, raw in publics.items():
        peer = -1 if name == "orchestrator" else int(name)
        if peer == me:
            continue
        shared = own.exchange(X25519PublicKey.from_public_bytes(montgomery_u(raw)))
        for s, r in ((me, peer), (peer, me)):
            keys[(s, r)] = hashlib.blake2b(LINK_CONTEXT + f"{run}/{s}/{r}".encode(),
                                           key=shared, digest_size=32).digest()
    return keys


def tag(key, data, signature, path=b""):
    """Section 4.1: keyed BLAKE2b-128 of the signature, the path (STATE) and the signed
    bytes."""
    return hashlib.blake2b(signature + path + data, key=key, digest_size=16).digest()


def h(data):
    return hashlib.blake2b(data, digest_size=32).digest()


def merkle(leaves):
    """Section 7.2, step 4 and 5: the root over the leaves and each leaf's siblings, bottom
    first (split at the largest power of two strictly below the count)."""
    if len(leaves) == 1:
        return leaves[0], [[]]
    k = 1
    while 2 * k < len(leaves):
        k *= 2
    left, left_paths = merkle(leaves[:k])
    right, right_paths = merkle(leaves[k:])
    return (h(NODE + left + right),
            [[*p, right] for p in left_paths] + [[*p, left] for p in right_paths])


def u16(v):
    return v.to_bytes(2, "big")


def path_ok(path):
    """Section 6, step 3: the shape of a path (this agent never follows one to a root)."""
    if not isinstance(path, bytes) or len(path) < 4:
        return False
    n, i = int.from_bytes(path[:2], "big"), int.from_bytes(path[2:4], "big")
    if not i < n <= 65534:
        return False
    d = 0
    while n > 1:
        k = 1
        while 2 * k < n:
            k *= 2
        n, i = (k, i) if i < k else (n - k, i - k)
        d += 1
    return len(path) == 4 + 32 * d


def round_envelopes(run, me, r, values, secret, links):
    """Section 7.2: the STATE envelopes of round r, receiver -> envelope; one signature over
    the root of a tree with one leaf per receiver, ascending (unsigned: secret None)."""
    receivers = sorted(values)
    datas = [msgpack.packb([VERSION, STATE, run, r, me, k, values[k]], use_bin_type=True)
             for k in receivers]
    if secret is None:
        return {k: msgpack.packb([d, b""], use_bin_type=True)
                for k, d in zip(receivers, datas, strict=True)}
    count = len(datas)
    root, paths = merkle([h(LEAF + u16(count) + u16(i) + d) for i, d in enumerate(datas)])
    rid = run.encode("ascii")
    statement = (ROUND_CONTEXT + bytes([len(rid)]) + rid + r.to_bytes(4, "big") + u16(me)
                 + u16(count) + root)
    signature = secret.sign(CONTEXT + statement)
    out = {}
    for i, (k, d) in enumerate(zip(receivers, datas, strict=True)):
        path = u16(count) + u16(i) + b"".join(paths[i])
        out[k] = msgpack.packb([d, signature, tag(links[(me, k)], d, signature, path), path],
                               use_bin_type=True)
    return out


def main() -> int:
    endpoint, run, me, n, rounds, keys, mode = sys.argv[1:8]
    me, n, rounds = int(me), int(n), int(rounds)
    params = [float(v) for v in sys.argv[8:]]
    if mode == "mean":
        alpha, state = params[0], params[1:]
    else:
        alpha, state = 0.0, params  # static: the point shown to everyone
    others = [j for j in range(n) if j != me]
    signed = keys != "none"
    if signed:  # section 7: the own bundle only
        bundle = Path(keys)
        seed = bytes.fromhex((bundle / f"{me}.key").read_text().strip())
        secret = Ed25519PrivateKey.from_private_bytes(seed)
        raw = {name: bytes.fromhex(value) for name, value
               in json.loads((bundle / "public.json").read_text())["keys"].items()}
        orchestrator_key = Ed25519PublicKey.from_public_bytes(raw["orchestrator"])
        links = link_keys(run, me, seed, raw)

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    lock = threading.Condition()
    inbox = {}      # (round, sender) -> value
    control = {"opened": 0, "aborted": False}

    def seal_round(r, values):
        return round_envelopes(run, me, r, values, secret if signed else None,
                               links if signed else None)

    def seal(inner):
        data = msgpack.packb(inner, use_bin_type=True)
        signature = secret.sign(CONTEXT + data) if signed else b""
        if signed and inner[1] == REPORT:  # section 4.1: reports carry a tag
            return msgpack.packb([data, signature, tag(links[(me, inner[5])], data, signature)],
                                 use_bin_type=True)
        return msgpack.packb([data, signature], use_bin_type=True)

    def on_state(sample):
        if mode != "mean":
            return  # a Byzantine agent ignores what it is shown
        try:
            data, signature, *rest = msgpack.unpackb(sample.payload.to_bytes())
            version, kind, run_id, rnd, sender, receiver, body = msgpack.unpackb(data)
            key_sender = int(str(sample.key_expr).split("/")[3])
        except (ValueError, TypeError, IndexError):
            return  # malformed: dropped
        ok = (version == VERSION and kind == STATE and run_id == run and receiver == me
              and sender == key_sender and sender in others and len(body) == len(state))
        if ok and signed:
            # section 6: the shape of the path, then the tag of the link sender -> me over
            # signature, path and signed bytes, instead of the signature (this agent keeps
            # the first message per slot and claims no evidence, so it never needs to verify
            # a STATE signature)
            ok = (len(rest) == 2 and isinstance(rest[0], bytes) and isinstance(signature, bytes)
                  and len(signature) == 64 and path_ok(rest[1]) and hmac.compare_digest(
                tag(links[(sender, me)], data, signature, rest[1]), rest[0]))
        elif signature or rest:
            ok = False
        if ok:
            with lock:
                inbox.setdefault((rnd, sender), [float(x) for x in body])
                lock.notify_all()

    def take_control(payload):
        """Section 5.1 and 6: act on the orchestrator's open/abort only once it is checked."""
        try:
            if len(payload) > 512:
                return
            data, signature = msgpack.unpackb(payload)
            version, kind, run_id, rnd, sender, receiver, body = msgpack.unpackb(data)
            op = body["op"]
        except (ValueError, TypeError, KeyError, IndexError):
            return
        if (version != VERSION or kind != CONTROL or run_id != run or sender != -1
                or receiver != -1 or op not in ("open", "abort")):
            return
        with lock:
            if op == "open" and not control["opened"] < rnd <= rounds + 1:
                return  # stale or out of range: no signature check needed
            if op == "abort" and control["aborted"]:
                return
        if signed:
            try:
                orchestrator_key.verify(signature, CONTEXT + data)
            except InvalidSignature:
                return
        elif signature:
            return
        with lock:
            if op == "open":
                control["opened"] = max(control["opened"], rnd)
            else:
                control["aborted"] = True
            lock.notify_all()

    live = session.liveliness()
    # section 3 and 5.2 step 0: subscriptions first, then the alive token and the join
    subs = [
        session.declare_subscriber(f"cpih/{run}/state/*/{me}", on_state),
        session.declare_subscriber(f"cpih/{run}/control/orchestrator",
                                   lambda s: take_control(s.payload.to_bytes())),
    ]
    held = {"alive": live.declare_token(f"cpih/{run}/alive/{me}"),
            1: live.declare_token(f"cpih/{run}/barrier/1/{me}")}
    pubs = {k: session.declare_publisher(f"cpih/{run}/state/{me}/{k}",
                                         congestion_control=zenoh.CongestionControl.BLOCK)
            for k in others}
    report_pub = session.declare_publisher(f"cpih/{run}/report/{me}",
                                           congestion_control=zenoh.CongestionControl.BLOCK)
    control_pub = session.declare_publisher(f"cpih/{run}/control/{me}",
                                            congestion_control=zenoh.CongestionControl.BLOCK)
    join = seal([VERSION, CONTROL, run, 1, me, -1, {"op": "join"}])

    def ask_cache():
        """Section 5.3: the orchestrator's latest open and abort, at most 8 replies."""
        replies = session.get(f"cpih/{run}/control/orchestrator", timeout=1.0,
                              consolidation=zenoh.ConsolidationMode.NONE)
        for k, reply in enumerate(replies):
            if reply.ok is not None and k < 8:
                take_control(reply.ok.payload.to_bytes())

    def wait_open(rnd, timeout):
        # section 5.2 step 1; in round 1 also repeat the join every 0.25 s
        deadline = time.monotonic() + timeout
        next_ask = time.monotonic() + 0.5
        next_join = time.monotonic()
        while True:
            with lock:
                if control["aborted"] or control["opened"] >= rnd:
                    return not control["aborted"]
            now = time.monotonic()
            if now >= deadline:
                return True  # go on anyway
            if rnd == 1 and now >= next_join:
                control_pub.put(join)
                next_join = now + 0.25
            if now >= next_ask:
                ask_cache()
                next_ask = time.monotonic() + 0.5
            with lock:
                lock.wait(max(0.0, min(deadline, next_ask, next_join if rnd == 1 else deadline)
                              - time.monotonic()))

    try:
        for r in range(1, rounds + 1):
            if r == 3:
                held.pop(1).undeclare()
            if not wait_open(r, 60 if r == 1 else 10):
                return 1
            for k, envelope in seal_round(r, {k: state for k in pubs}).items():
                pubs[k].put(envelope)
            if mode != "mean":
                continue  # Byzantine: no collecting, no report
            deadline = time.monotonic() + 10
            with lock:
                while not all((r, j) in inbox for j in others):
                    if not lock.wait(max(0.0, deadline - time.monotonic())):
                        break
                heard = sorted(j for j in others if (r, j) in inbox)  # ascending, not itself
                values = [state] + [inbox[(r, j)] for j in heard]
            mean = [sum(v[c] for v in values) / len(values) for c in range(len(state))]
            state = [x + alpha * (m - x) for x, m in zip(state, mean, strict=True)]
            body = {"state": state, "heard": heard, "rejected": {}, "empty": False}
            report_pub.put(seal([VERSION, REPORT, run, r, me, -1, body]))
        held[rounds + 1] = live.declare_token(f"cpih/{run}/barrier/{rounds + 1}/{me}")
        if wait_open(rounds + 1, 30):
            control_pub.put(seal([VERSION, CONTROL, run, rounds + 1, me, -1, {"op": "leave"}]))
        return 0
    finally:
        for s in subs:
            s.undeclare()
        for t in held.values():
            t.undeclare()
        session.close()


if __name__ == "__main__":
    sys.exit(main())
