"""Micro-benchmark: what checking and sealing STATE messages costs, with and without the
per-link tags of protocol version 4 (``cpih_net.wire.links``) and the one signature per round
of version 5 (``cpih_net.wire.merkle``).

    python bench/tags.py [--messages 2000] [--repeat 5]

In one process, for the same messages (receiver 0's of sender 1 in rounds of 19 receivers, as
at N = 20: a path of 5 siblings): ``Acceptor.check`` of a fresh STATE message (a new slot each
time, as in a run) verifying the signature (a reader without the link key: leaf, path, root,
statement, Ed25519) or checking the tag (the receivers of a run); sealing a whole round of 19
messages as version 4 did (a signature and a tag each) and as version 5 does
(``seal_round``: 19 leaves, 18 nodes, one signature, 19 tags); the raw primitives (libsodium
verify and sign, keyed BLAKE2b, BLAKE2b-256); the derivation of one link (X25519). Times are
CPU (``time.process_time``), best of ``--repeat``, in microseconds per message (per round for
the round rows).
"""

from __future__ import annotations

import argparse
import hashlib
import time
from collections.abc import Callable

from cpih_net.wire.accept import Acceptor
from cpih_net.wire.keys import state_key
from cpih_net.wire.links import LinkKeys
from cpih_net.wire.messages import Kind, StateMessage, decode, encode_signed, pack_envelope
from cpih_net.wire.signing import KeyRing, Signer, _sodium, seal_round

RUN = "bench-tags-0123456789ab"


def _best(fn: Callable[[], None], n: int, repeat: int) -> float:
    """Best CPU microseconds per call of ``fn`` (called ``n`` times per repeat)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best / n * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    n, repeat = args.messages, args.repeat
    signers = {i: Signer.generate(i) for i in range(20)}
    ring = KeyRing({i: s.public_bytes() for i, s in signers.items()})
    links = {i: LinkKeys(RUN, s, ring) for i, s in signers.items()}
    value = (12.345678901234567, -3.25)
    receivers = [k for k in range(20) if k != 1]
    round_msgs = [[StateMessage(RUN, r, 1, k, value) for k in receivers]
                  for r in range(1, n + 1)]
    payloads = [seal_round(ms, signers[1], links[1])[0] for ms in round_msgs]
    key = state_key(RUN, 1, 0)
    rounds = max(1, n // 20)  # rounds sealed per repeat

    def check(with_links: bool) -> Callable[[], None]:
        def run() -> None:
            acc = Acceptor(RUN, 0, Kind.STATE, 2, frozenset(range(1, 20)), keyring=ring,
                           window=1, links=links[0] if with_links else None)
            links[0].key(1, 0)  # derived once per run, not per message
            for r, payload in enumerate(payloads, 1):
                acc.check(key, payload, r)
        return run

    def sealing_v4() -> None:  # what version 4 did: every message signed and tagged
        for ms in round_msgs[:rounds]:
            for m in ms:
                signed = encode_signed(m)
                signature = signers[1].sign(signed)
                pack_envelope(signed, signature, links[1].tag(1, m.receiver, signed, signature))

    def sealing_v5() -> None:
        for ms in round_msgs[:rounds]:
            seal_round(ms, signers[1], links[1])

    env = decode(payloads[0])
    data = b"cpih-net/v1/message\x00" + env.signed
    link = links[0].key(1, 0) or b""
    sodium = _sodium()
    rows = [
        ("Acceptor.check, signature via path (v5)", _best(check(False), n, repeat)),
        ("Acceptor.check, tag (v5)", _best(check(True), n, repeat)),
        ("a round of 19, v4 (19 signatures) / round", _best(sealing_v4, rounds, repeat)),
        ("a round of 19, v5 (seal_round) / round", _best(sealing_v5, rounds, repeat)),
        ("keyed BLAKE2b-128 of signature+path+signed",
         _best(lambda: [hashlib.blake2b(env.signature + env.path + env.signed, key=link,
                                        digest_size=16).digest() for _ in range(n)],
               n, repeat)),
        ("BLAKE2b-256 of a node (65 bytes)",
         _best(lambda: [hashlib.blake2b(bytes(65), digest_size=32).digest()
                        for _ in range(n)], n, repeat)),
    ]
    if sodium is not None:
        secret = sodium.secret_key(signers[1].seed)
        public = signers[1].public_bytes()
        rows += [("libsodium verify", _best(lambda: [sodium.verify(public, env.signature, data)
                                                     for _ in range(n)], n, repeat)),
                 ("libsodium sign", _best(lambda: [sodium.sign(secret, data) for _ in range(n)],
                                          n, repeat))]
    peers = 19
    rows.append(("one link derived (X25519 + BLAKE2b)", _best(
        lambda: [LinkKeys(RUN, signers[0], ring).key(j, 0) for j in range(1, peers + 1)],
        peers, repeat)))
    print(f"libsodium: {'yes' if sodium is not None else 'no'}; {n} messages, best of {repeat}")
    for name, us in rows:
        print(f"{name:<42}{us:>9.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
