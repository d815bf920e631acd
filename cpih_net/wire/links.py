"""Per-link tags: authenticating STATE messages with a MAC instead of a signature check.

Every STATE message of a signed run still carries its sender's Ed25519 signature (section 4.1
of ``docs/protocol.md``), and since protocol version 4 also a 16-byte *tag*: keyed BLAKE2b of
``signature + signed`` under a key that only the sender and the receiver can derive. The
receiver checks the tag (about 1 us) instead of the signature (about 90 us), and verifies
signatures only when it needs them as proof: when a second, different message for the same
(sender, round) arrives, to decide whether the two are equivocation evidence.

Keys
----
Each participant keeps its one Ed25519 key (the key bundles of section 7 do not change). Its
X25519 key is derived from it as RFC 7748 / libsodium do:

* private: the first 32 bytes of SHA-512 of the Ed25519 seed (X25519 clamps them), which is
  the scalar of the Ed25519 key itself;
* public: the Montgomery ``u = (1 + y) / (1 - y) mod 2^255 - 19`` of the Edwards ``y`` of
  the Ed25519 public key.

(libsodium's ``crypto_sign_ed25519_sk_to_curve25519`` / ``pk_to_curve25519`` when the system
has it, through :mod:`ctypes`; otherwise the formulas above with ``cryptography``'s X25519.
``tests/runtime/test_links.py`` checks that the two agree.) The key of the link ``s -> r`` in
run ``run_id`` is::

    K(s, r) = BLAKE2b-256(key = X25519(x_s, X_r),
                          data = "cpih-net/v4/link" 0x00 + "<run_id>/<s>/<r>")

(ids in decimal, the orchestrator ``-1``). The shared secret is the same from both ends, the
ordered pair and the run id make each direction of each link in each run its own key. A shared
secret of all zeros (a small-order public key) gives no key: such a link has no tags, and its
messages are rejected (``reason="tag"``).

Why nothing is lost
-------------------
*Evidence arises exactly as before.* Evidence (:mod:`cpih_net.wire.evidence`) is two distinct
STATE messages from one sender for one receiver and round that both carry the sender's valid
signature. The receiver now accepts the first tag-valid message unverified; for every further,
different, tag-valid message of that (sender, round) it verifies signatures (the first
message's once, then the new one's) and keeps the first validly signed message of the slot it
has seen. So it holds evidence as soon as it has seen two distinct validly signed messages of
one slot, whatever arrived before, around or between them: the same condition as in version
3, and the orchestrator checks the pair with :meth:`~cpih_net.wire.evidence.Evidence.check` as
before (signatures only: it cannot check tags, and need not).

*A junk signature with a valid tag changes only which of a Byzantine sender's own values is
used.* Only the sender and the receiver can compute ``K(s, r)``, and the tag covers the
signature too, so no third party can alter any byte of a tag-valid message (router, other
agents, a rogue client, anyone who saw the bytes: an evidence envelope, a state cache answer).
A tag-valid message with an invalid signature was made by the sender (an honest sender always
signs correctly, so the sender is Byzantine and may send any value anyway) or by the receiver
itself (which cannot use it against anyone: it is not evidence, its signature does not verify).
The receiver cannot frame an honest sender: it can make tag-valid messages for its own
inbound links, but not the sender's signature, and evidence needs two valid signatures.

*Floods stay bounded.* A forger without the link key fails at the tag: no signature check, no
budget spent (so it can no longer spend an honest sender's budget at all). A Byzantine sender
with the link key that sends many tag-valid variants with junk signatures for one slot costs
its receiver at most the budget of failed signature checks per window (:class:`~cpih_net.wire.
accept.Acceptor`), plus at most three successful ones per slot (the first message, the first
validly signed one, the one that makes evidence; after evidence the slot is closed).

A tag is bound to the run, the ordered pair and, through ``signed``, to the version, kind,
round, sender, receiver and body: moved to another receiver, round or run it does not verify.
Since version 5 it also covers a STATE message's Merkle path (:mod:`cpih_net.wire.merkle`:
the signature is the sender's one signature of the round over the root the path leads to),
so nobody but the two ends of the link can change the path either; what "validly signed"
means above is then "its leaf, path and root make a round statement whose signature
verifies", and the argument is unchanged (docs/protocol.md, section 9).
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Iterable
from typing import Final

from cpih_net.wire.messages import SIGNATURE_BYTES, TAG_BYTES, check_run_id
from cpih_net.wire.signing import KeyRing, Signer, _sodium

__all__ = [
    "LINK_CONTEXT",
    "LinkKeys",
    "link_key",
    "tag_of",
    "x25519_public",
    "x25519_secret",
    "x25519_shared",
]

#: Domain separation of link keys (prefixed to the data of their BLAKE2b).
LINK_CONTEXT: Final = b"cpih-net/v4/link\x00"

_P: Final = 2**255 - 19


def _clamp(scalar: bytes) -> bytes:
    b = bytearray(scalar)
    b[0] &= 248
    b[31] &= 127
    b[31] |= 64
    return bytes(b)


def x25519_secret(signer: Signer, *, sodium: bool = True) -> bytes:
    """The X25519 private key of ``signer``'s Ed25519 key, clamped (32 bytes).

    ``sodium=False`` takes the pure route (SHA-512 of the seed) even with libsodium present.
    """
    lib = _sodium() if sodium else None
    secret: bytes | None = getattr(signer, "_sodium_secret", None)
    if lib is not None and secret is not None:
        return lib.x25519_secret(secret)
    return _clamp(hashlib.sha512(signer.seed).digest()[:32])


def x25519_public(ed25519_public: bytes, *, sodium: bool = True) -> bytes | None:
    """The X25519 public key (Montgomery ``u``) of an Ed25519 public key, or ``None`` if it
    is not one (wrong length, a non-canonical ``y``, ``y = 1``; libsodium also refuses points
    off the curve and of small order).

    Examples
    --------
    >>> x25519_public(bytes(32), sodium=False).hex()[:8]  # y = 0: u = 1
    '01000000'
    """
    if len(ed25519_public) != 32:
        return None
    lib = _sodium() if sodium else None
    if lib is not None:
        return lib.x25519_public(ed25519_public)
    y = int.from_bytes(ed25519_public, "little") & ((1 << 255) - 1)
    if y >= _P or y == 1:
        return None
    u = (1 + y) * pow(1 - y, _P - 2, _P) % _P
    return u.to_bytes(32, "little")


def x25519_shared(secret: bytes, public: bytes, *, sodium: bool = True) -> bytes | None:
    """X25519(``secret``, ``public``), or ``None`` when it is all zero (small order)."""
    lib = _sodium() if sodium else None
    if lib is not None:
        return lib.x25519(secret, public)
    from cryptography.hazmat.primitives.asymmetric.x25519 import (
        X25519PrivateKey,
        X25519PublicKey,
    )

    try:
        return X25519PrivateKey.from_private_bytes(secret).exchange(
            X25519PublicKey.from_public_bytes(public))
    except ValueError:  # cryptography refuses an all-zero result
        return None


def link_key(shared: bytes, run_id: str, sender: int, receiver: int) -> bytes:
    """The 32-byte key of the link ``sender -> receiver`` in ``run_id``.

    >>> link_key(bytes(32), "r1", 1, 0) != link_key(bytes(32), "r1", 0, 1)
    True
    """
    data = LINK_CONTEXT + f"{check_run_id(run_id)}/{int(sender)}/{int(receiver)}".encode()
    return hashlib.blake2b(data, key=shared, digest_size=32).digest()


def tag_of(key: bytes, signed: bytes, signature: bytes, path: bytes = b"") -> bytes:
    """The 16-byte tag of an envelope's ``signature`` (64 bytes), ``path`` (empty, or a
    well-formed Merkle path, whose length its first four bytes fix) and ``signed`` parts:
    keyed BLAKE2b-128 of ``signature + path + signed``."""
    return hashlib.blake2b(signature + path + signed, key=key, digest_size=TAG_BYTES).digest()


class LinkKeys:
    """The link keys of one participant in one run, derived on first use (one X25519 per
    peer; both directions of a link share it), or at once for ``peers``.

    Once a link's keys are derived they are only read, so a participant may tag on one thread
    and check on another (a key derived twice by a race is the same key).

    Parameters
    ----------
    run_id : str
    signer : Signer
        The participant's own key.
    keyring : KeyRing
        The run's public keys.
    peers : iterable of int
        Participants whose links (both directions) are derived now rather than on first use.

    Examples
    --------
    >>> a, b = Signer(1, bytes(range(32))), Signer(0, bytes(32))
    >>> ring = KeyRing({1: a.public_bytes(), 0: b.public_bytes()})
    >>> sender, receiver = LinkKeys("r1", a, ring), LinkKeys("r1", b, ring)
    >>> t = sender.tag(1, 0, b"signed", bytes(64))
    >>> receiver.check(1, 0, b"signed", bytes(64), t)
    True
    >>> receiver.check(1, 0, b"signed!", bytes(64), t)
    False
    """

    def __init__(self, run_id: str, signer: Signer, keyring: KeyRing,
                 peers: Iterable[int] = ()) -> None:
        self.run_id = check_run_id(run_id)
        self.me = signer.participant
        self._keyring = keyring
        self._secret = x25519_secret(signer)
        self._keys: dict[tuple[int, int], bytes | None] = {}
        for peer in peers:
            if peer != self.me:
                self.key(self.me, peer)

    def key(self, sender: int, receiver: int) -> bytes | None:
        """The key of ``sender -> receiver`` (one of them this participant), or ``None``
        when the peer has no usable public key."""
        pair = (sender, receiver)
        try:
            return self._keys[pair]
        except KeyError:
            pass
        peer = receiver if sender == self.me else sender if receiver == self.me else None
        if peer is None or peer == self.me or len(self._keys) >= 4 * 65_536:
            return None  # not a link of ours (or a flood of unknown ids: not remembered)
        raw = self._keyring.public_bytes(peer)
        public = x25519_public(raw) if raw is not None else None
        shared = x25519_shared(self._secret, public) if public is not None else None
        if shared is None:
            self._keys[pair] = None
            return None
        # both directions from the one shared secret, at once
        self._keys[(receiver, sender)] = link_key(shared, self.run_id, receiver, sender)
        key = self._keys[pair] = link_key(shared, self.run_id, sender, receiver)
        return key

    def tag(self, sender: int, receiver: int, signed: bytes, signature: bytes,
            path: bytes = b"") -> bytes:
        """The tag ``sender`` puts on its message to ``receiver``.

        Raises
        ------
        ValueError
            If the link has no key, or ``signature`` is not 64 bytes.
        """
        key = self.key(sender, receiver)
        if key is None or len(signature) != SIGNATURE_BYTES:
            raise ValueError(f"no tag for the link {sender} -> {receiver}")
        return tag_of(key, signed, signature, path)

    def check(self, sender: int, receiver: int, signed: bytes, signature: bytes,
              tag: bytes, path: bytes = b"") -> bool:
        """Whether ``tag`` is the tag of this message on the link (constant-time compare)."""
        if len(signature) != SIGNATURE_BYTES or len(tag) != TAG_BYTES:
            return False
        key = self.key(sender, receiver)
        return key is not None and hmac.compare_digest(tag_of(key, signed, signature, path),
                                                     tag)
