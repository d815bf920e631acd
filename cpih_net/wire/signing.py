"""Ed25519 signatures over whole messages (and, for STATE messages, over round statements:
:func:`seal_round`, :func:`verify_envelope`, :mod:`cpih_net.wire.merkle`), and the key files
of a run.

A signature covers ``SIGNATURE_CONTEXT + signed`` where ``signed`` is the inner msgpack array of
a message (:func:`cpih_net.wire.messages.encode_signed`), which holds the protocol version, the
kind, the run id, the round, the sender, the receiver and the body. So a signed message cannot
be moved to another run, round, receiver or sender without breaking its signature, and two
different signed values from one sender for one round are evidence of equivocation.

Key files
---------
``<dir>/public.json``
    ``{"algorithm": "ed25519", "keys": {"<participant>": "<64 hex digits>", ...}}`` where
    participant is an agent id or ``"orchestrator"``.
``<dir>/<participant>.key``
    The 32-byte raw private key in hex, mode 0600.

Key bundles (docs/protocol.md, section 7): :func:`write_bundles` writes one directory per
participant, ``<root>/<participant>/`` (mode 0700), holding that participant's private key and
``public.json`` and nothing else; a process is given only its own bundle, and
:func:`check_bundle` refuses a directory that holds another participant's private key or that
others can read.

Speed: signing and verifying use libsodium (``crypto_sign_detached``,
``crypto_sign_verify_detached``, through :mod:`ctypes`) when the system has it, and
``cryptography`` (OpenSSL) otherwise or with ``CPIH_SODIUM=0``. Both implement RFC 8032 pure
Ed25519 and produce the same signatures; on the 2-core test machine libsodium verified in
88 us instead of 155 us and signed in 30 us instead of 48 us, and a run verifies one signature
per message. (libsodium is the stricter verifier: it also rejects small-order keys and
non-canonical points, which no honest signer produces.)
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import json
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Final

from cpih_net.errors import InvalidInputError, ProtocolError

if TYPE_CHECKING:  # imported where used: with libsodium present an agent never loads it
    from cryptography.hazmat.primitives.asymmetric.ed25519 import (
        Ed25519PrivateKey,
        Ed25519PublicKey,
    )

    from cpih_net.wire.links import LinkKeys
from cpih_net.wire import merkle
from cpih_net.wire.messages import (
    ORCHESTRATOR,
    SIGNATURE_BYTES,
    Envelope,
    Kind,
    Message,
    StateMessage,
    encode_signed,
    pack_envelope,
)

__all__ = [
    "SIGNATURE_CONTEXT",
    "KeyRing",
    "Signer",
    "bundle_dir",
    "check_bundle",
    "generate_keys",
    "participant_name",
    "seal",
    "seal_round",
    "verify_envelope",
    "write_bundles",
]

#: Domain separation: prefixed to the signed bytes, so a cpih-net signature is never valid
#: for anything else signed with the same key.
SIGNATURE_CONTEXT: Final = b"cpih-net/v1/message\x00"


class _Sodium:
    """libsodium's detached Ed25519 functions through ctypes."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        self.verify_detached = lib.crypto_sign_verify_detached
        self.verify_detached.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_ulonglong,
                                         ctypes.c_char_p]
        self.verify_detached.restype = ctypes.c_int
        self.sign_detached = lib.crypto_sign_detached
        self.sign_detached.argtypes = [ctypes.c_char_p, ctypes.c_void_p, ctypes.c_char_p,
                                       ctypes.c_ulonglong, ctypes.c_char_p]
        self.sign_detached.restype = ctypes.c_int
        self.seed_keypair = lib.crypto_sign_seed_keypair
        self.seed_keypair.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p]
        self.seed_keypair.restype = ctypes.c_int
        # the Ed25519 -> X25519 conversions and X25519 itself (cpih_net.wire.links)
        self.pk_to_curve = lib.crypto_sign_ed25519_pk_to_curve25519
        self.pk_to_curve.argtypes = [ctypes.c_char_p, ctypes.c_char_p]
        self.pk_to_curve.restype = ctypes.c_int
        self.sk_to_curve = lib.crypto_sign_ed25519_sk_to_curve25519
        self.sk_to_curve.argtypes = [ctypes.c_char_p, ctypes.c_char_p]
        self.sk_to_curve.restype = ctypes.c_int
        self.scalarmult = lib.crypto_scalarmult
        self.scalarmult.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p]
        self.scalarmult.restype = ctypes.c_int

    def x25519_public(self, ed25519_public: bytes) -> bytes | None:
        """The X25519 public key of an Ed25519 public key (``None``: not a valid point)."""
        out = ctypes.create_string_buffer(32)
        return out.raw if self.pk_to_curve(out, ed25519_public) == 0 else None

    def x25519_secret(self, secret_key: bytes) -> bytes:
        """The (clamped) X25519 private key of a 64-byte libsodium Ed25519 secret key."""
        out = ctypes.create_string_buffer(32)
        if self.sk_to_curve(out, secret_key) != 0:
            raise ValueError("crypto_sign_ed25519_sk_to_curve25519 failed")
        return out.raw

    def x25519(self, secret: bytes, public: bytes) -> bytes | None:
        """The X25519 shared secret (``None``: all zero, a small-order public key)."""
        out = ctypes.create_string_buffer(32)
        return out.raw if self.scalarmult(out, secret, public) == 0 else None

    def secret_key(self, seed: bytes) -> bytes:
        """libsodium's 64-byte secret key (seed and public key) for a 32-byte seed."""
        pk, sk = ctypes.create_string_buffer(32), ctypes.create_string_buffer(64)
        if self.seed_keypair(pk, sk, seed) != 0:
            raise ValueError("crypto_sign_seed_keypair failed")
        return sk.raw

    def sign(self, secret_key: bytes, data: bytes) -> bytes:
        sig = ctypes.create_string_buffer(SIGNATURE_BYTES)
        if self.sign_detached(sig, None, data, len(data), secret_key) != 0:
            raise ValueError("crypto_sign_detached failed")
        return sig.raw

    def verify(self, public_key: bytes, signature: bytes, data: bytes) -> bool:
        return self.verify_detached(signature, data, len(data), public_key) == 0


@functools.lru_cache(maxsize=1)
def _sodium() -> _Sodium | None:
    """libsodium if the system has it (and ``CPIH_SODIUM`` is not ``0``), else ``None``."""
    if os.environ.get("CPIH_SODIUM", "1") == "0":
        return None
    try:
        name = ctypes.util.find_library("sodium") or "libsodium.so.23"
        lib = ctypes.CDLL(name)
        if lib.sodium_init() < 0:
            return None
        return _Sodium(lib)
    except (OSError, AttributeError):
        return None


def participant_name(participant: int) -> str:
    """The name of a participant in key files: the agent id, or ``"orchestrator"``."""
    return "orchestrator" if participant == ORCHESTRATOR else str(participant)


@dataclass(frozen=True)
class Signer:
    """Signs messages as one participant.

    Parameters
    ----------
    participant : int
        The agent id (or :data:`~cpih_net.wire.messages.ORCHESTRATOR`) the key belongs to.
    seed : bytes
        Its 32-byte Ed25519 private key (the RFC 8032 seed, as in the key files). Never shown
        in ``repr``.
    """

    participant: int
    seed: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.seed, bytes) or len(self.seed) != 32:
            raise InvalidInputError("an Ed25519 private key is 32 bytes")
        sodium = _sodium()
        secret = sodium.secret_key(self.seed) if sodium is not None else None
        object.__setattr__(self, "_sodium_secret", secret)

    @classmethod
    def from_key(cls, participant: int, key: Ed25519PrivateKey) -> Signer:
        """A signer for a ``cryptography`` private key."""
        return cls(participant, key.private_bytes_raw())

    @classmethod
    def generate(cls, participant: int) -> Signer:
        """A signer with a fresh random key (from the operating system's random source)."""
        return cls(participant, secrets.token_bytes(32))

    @classmethod
    def load(cls, directory: str | os.PathLike[str], participant: int) -> Signer:
        """Load ``<directory>/<participant>.key``."""
        path = Path(directory) / f"{participant_name(participant)}.key"
        try:
            return cls(participant, bytes.fromhex(path.read_text(encoding="ascii").strip()))
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"cannot read private key {path}: {exc}") from exc

    @functools.cached_property
    def key(self) -> Ed25519PrivateKey:
        """The same key as a ``cryptography`` object (imported on first use: with libsodium
        present, an agent never loads ``cryptography``)."""
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

        return Ed25519PrivateKey.from_private_bytes(self.seed)

    def public_bytes(self) -> bytes:
        """The raw 32-byte public key."""
        secret: bytes | None = getattr(self, "_sodium_secret", None)
        if secret is not None:
            return secret[32:]  # libsodium's secret key is the seed, then the public key
        return self.key.public_key().public_bytes_raw()

    def public_hex(self) -> str:
        """The raw public key as 64 hex digits."""
        return self.public_bytes().hex()

    def sign(self, signed: bytes) -> bytes:
        """The 64-byte signature of ``SIGNATURE_CONTEXT + signed``."""
        secret: bytes | None = getattr(self, "_sodium_secret", None)
        sodium = _sodium()
        if secret is not None and sodium is not None:
            return sodium.sign(secret, SIGNATURE_CONTEXT + signed)
        return self.key.sign(SIGNATURE_CONTEXT + signed)


def seal_round(messages: Sequence[StateMessage], signer: Signer | None,
               links: LinkKeys | None = None) -> dict[int, bytes]:
    """The envelopes of one sender's STATE messages of one round, per receiver.

    Signed (protocol version 5, :mod:`cpih_net.wire.merkle`): one leaf per message in
    ascending receiver order, one Ed25519 signature of the round statement over their root,
    and in each envelope that signature, the message's path and (given ``links``, the
    sender's :class:`~cpih_net.wire.links.LinkKeys`) the tag of its link. Unsigned
    (``signer`` ``None``): each message on its own, as :func:`seal` does.

    Raises
    ------
    ValueError
        If the messages are not of one run, round and sender (``signer``'s), or two have one
        receiver.
    """
    if not messages:
        return {}
    if signer is None:
        return {m.receiver: pack_envelope(encode_signed(m), b"") for m in messages}
    ordered = sorted(messages, key=lambda m: m.receiver)
    head = ordered[0]
    if any((m.kind, m.run_id, m.round, m.sender) != (Kind.STATE, head.run_id, head.round,
                                                      head.sender) for m in ordered):
        raise ValueError("a round's envelopes are STATE messages of one run, round and sender")
    if len({m.receiver for m in ordered}) != len(ordered):
        raise ValueError("one STATE message per receiver and round")
    if signer.participant != head.sender:
        raise ValueError(f"signer {signer.participant} cannot sign for sender {head.sender}")
    n = len(ordered)
    signed = [encode_signed(m) for m in ordered]
    root, paths = merkle.build([merkle.leaf_hash(n, i, s) for i, s in enumerate(signed)])
    signature = signer.sign(merkle.statement(head.run_id, head.round, head.sender, n, root))
    out: dict[int, bytes] = {}
    for i, (m, s) in enumerate(zip(ordered, signed, strict=True)):
        path = merkle.pack_path(n, i, paths[i])
        tag = links.tag(m.sender, m.receiver, s, signature, path) if links is not None \
            else b""
        out[m.receiver] = pack_envelope(s, signature, tag, path)
    return out


def verify_envelope(keyring: KeyRing, env: Envelope) -> None:
    """Check the sender's signature of a decoded envelope: of its ``signed`` bytes, or for a
    signed STATE message (version 5) of the round statement its path leads to.

    Raises
    ------
    ProtocolError
        ``reason="signature"`` as :meth:`KeyRing.verify`; ``reason="path"`` for a STATE
        message without a well-formed path.
    """
    msg = env.message
    if msg.kind != Kind.STATE:
        keyring.verify(msg.sender, env.signed, env.signature)
        return
    if len(env.signature) != SIGNATURE_BYTES:
        raise ProtocolError("signature", f"message from {msg.sender} is not signed")
    if not env.path:
        raise ProtocolError("path", f"STATE message from {msg.sender} has no Merkle path")
    n, index, siblings = merkle.parse_path(env.path)
    root = merkle.root_of(merkle.leaf_hash(n, index, env.signed), n, index, siblings)
    keyring.verify(msg.sender, merkle.statement(msg.run_id, msg.round, msg.sender, n, root),
                   env.signature)


def seal(message: Message, signer: Signer | None, links: LinkKeys | None = None) -> bytes:
    """Encode ``message`` into its wire envelope, signed when ``signer`` is given, and with
    the per-link tag for its receiver when ``links`` (the sender's
    :class:`~cpih_net.wire.links.LinkKeys`) is given too. A signed STATE message is sealed
    as a round of one (:func:`seal_round`: a tree of one leaf).

    Raises
    ------
    ValueError
        If ``signer`` belongs to another participant than ``message.sender``.
    """
    if signer is not None and isinstance(message, StateMessage):
        return seal_round([message], signer, links)[message.receiver]
    signed = encode_signed(message)
    if signer is None:
        return pack_envelope(signed, b"")
    if signer.participant != message.sender:
        raise ValueError(f"signer {signer.participant} cannot sign for sender {message.sender}")
    signature = signer.sign(signed)
    if links is None:
        return pack_envelope(signed, signature)
    return pack_envelope(signed, signature,
                         links.tag(message.sender, message.receiver, signed, signature))


class KeyRing:
    """The public keys of a run's participants; verifies signatures.

    Parameters
    ----------
    keys : mapping of int to bytes or Ed25519PublicKey
        Participant id -> public key (raw 32 bytes, or a ``cryptography`` key).
    """

    def __init__(self, keys: Mapping[int, bytes | Ed25519PublicKey]) -> None:
        self._raw = {k: v if isinstance(v, bytes) else v.public_bytes_raw()
                     for k, v in keys.items()}
        bad = [k for k, v in self._raw.items() if len(v) != 32]
        if bad:
            raise InvalidInputError(f"public keys of {bad} are not 32 bytes")
        self._openssl: dict[int, Ed25519PublicKey] = {}

    @classmethod
    def load(cls, directory: str | os.PathLike[str]) -> KeyRing:
        """Load ``<directory>/public.json``."""
        path = Path(directory) / "public.json"
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            if doc.get("algorithm") != "ed25519":
                raise ValueError(f"algorithm {doc.get('algorithm')!r} is not 'ed25519'")
            keys: dict[int, bytes | Ed25519PublicKey] = {
                (ORCHESTRATOR if name == "orchestrator" else int(name)): bytes.fromhex(value)
                for name, value in doc["keys"].items()
            }
            return cls(keys)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise InvalidInputError(f"cannot read public keys {path}: {exc}") from exc

    def __contains__(self, participant: object) -> bool:
        return participant in self._raw

    def public_bytes(self, participant: int) -> bytes | None:
        """The raw 32-byte public key of ``participant`` (``None`` if it has none)."""
        return self._raw.get(participant)

    def __len__(self) -> int:
        return len(self._raw)

    def verify(self, sender: int, signed: bytes, signature: bytes) -> None:
        """Check that ``signature`` is ``sender``'s signature of ``signed``.

        Raises
        ------
        ProtocolError
            ``reason="signature"`` when the sender has no key, the signature is missing or
            malformed, or it does not verify.
        """
        raw = self._raw.get(sender)
        if raw is None:
            raise ProtocolError("signature", f"no public key for sender {sender}")
        if len(signature) != SIGNATURE_BYTES:
            raise ProtocolError("signature", f"message from {sender} is not signed")
        sodium = _sodium()
        if sodium is not None:
            if not sodium.verify(raw, bytes(signature), SIGNATURE_CONTEXT + signed):
                raise ProtocolError("signature", f"bad signature for sender {sender}")
            return
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

        key = self._openssl.get(sender)
        if key is None:
            key = self._openssl[sender] = Ed25519PublicKey.from_public_bytes(raw)
        try:
            key.verify(signature, SIGNATURE_CONTEXT + signed)
        except InvalidSignature:
            raise ProtocolError("signature", f"bad signature for sender {sender}") from None


def generate_keys(directory: str | os.PathLike[str], participants: Iterable[int]) -> KeyRing:
    """Write a fresh key pair per participant into ``directory`` and return the key ring.

    Private keys are written with mode 0600; ``public.json`` holds all public keys.
    """
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    public: dict[str, str] = {}
    keys: dict[int, bytes | Ed25519PublicKey] = {}
    for participant in participants:
        signer = Signer.generate(participant)
        name = participant_name(participant)
        path = root / f"{name}.key"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(signer.seed.hex() + "\n")
        public[name] = signer.public_hex()
        keys[participant] = signer.public_bytes()
    doc = {"algorithm": "ed25519", "keys": public}
    (root / "public.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return KeyRing(keys)


def bundle_dir(root: str | os.PathLike[str], participant: int) -> Path:
    """The key bundle of ``participant`` under ``root``: ``root/<participant name>``.

    >>> bundle_dir("/keys", -1).as_posix()
    '/keys/orchestrator'
    """
    return Path(root) / participant_name(participant)


def write_bundles(root: str | os.PathLike[str], participants: Iterable[int], *,
                  owner: tuple[int, int] | None = None) -> KeyRing:
    """Write one key bundle per participant under ``root``; return the key ring.

    ``root/public.json`` holds every public key; ``root/<participant>/`` (mode 0700) holds
    ``<participant>.key`` (mode 0600) and a copy of ``public.json``, nothing else. With
    ``owner`` (uid, gid) the bundles are given to that user (a deployment whose processes run
    as another user than the one writing the keys).
    """
    base = Path(root)
    base.mkdir(parents=True, exist_ok=True)
    participants = list(participants)
    public: dict[str, str] = {}
    keys: dict[int, bytes | Ed25519PublicKey] = {}
    private: dict[int, str] = {}
    for participant in participants:
        signer = Signer.generate(participant)
        public[participant_name(participant)] = signer.public_hex()
        keys[participant] = signer.public_bytes()
        private[participant] = signer.seed.hex()
    doc = json.dumps({"algorithm": "ed25519", "keys": public}, indent=2) + "\n"
    (base / "public.json").write_text(doc, encoding="utf-8")
    for participant in participants:
        bundle = bundle_dir(base, participant)
        bundle.mkdir(mode=0o700, exist_ok=True)
        os.chmod(bundle, 0o700)
        for stale in bundle.glob("*.key"):
            stale.unlink()
        path = bundle / f"{participant_name(participant)}.key"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(private[participant] + "\n")
        (bundle / "public.json").write_text(doc, encoding="utf-8")
        if owner is not None:
            for item in (bundle, path, bundle / "public.json"):
                os.chown(item, *owner)
    return KeyRing(keys)


def check_bundle(directory: str | os.PathLike[str], participant: int) -> None:
    """Refuse a key directory that is not ``participant``'s own bundle.

    Raises
    ------
    InvalidInputError
        If the directory holds another participant's private key (every process would then
        hold keys it could sign with in another's name), or if the directory or the private
        key can be read by the group or others.
    """
    root = Path(directory)
    own = f"{participant_name(participant)}.key"
    try:
        found = sorted(p.name for p in root.glob("*.key"))
        modes = {root: root.stat().st_mode, root / own: (root / own).stat().st_mode}
    except OSError as exc:
        raise InvalidInputError(f"cannot read key bundle {root}: {exc}") from exc
    if found != [own]:
        others = [f for f in found if f != own]
        raise InvalidInputError(
            f"key directory {root} holds private keys of other participants ({', '.join(others)}"
            f"): give each process its own bundle (cpih orchestrate --init-keys writes them)")
    loose = [str(p) for p, mode in modes.items() if mode & 0o077]
    if loose:
        raise InvalidInputError(f"{', '.join(loose)}: readable by others; use mode 0700 for "
                                f"the directory and 0600 for the key")
