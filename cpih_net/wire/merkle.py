"""One signature per sender and round: a Merkle tree over the round's STATE messages.

Protocol version 5 (``docs/protocol.md``, sections 4.1, 7.2 and 9). In a signed run a sender
does not sign each STATE message of a round: it hashes each message's ``signed`` bytes into a
*leaf* (receivers in ascending order), builds a Merkle tree over the leaves, and signs one
*round statement* (run id, round, sender, leaf count, root). Each STATE envelope carries its
``signed`` bytes, that one signature, and its *path*: the leaf count, its index and the sibling
hashes from the leaf up to the root. Anyone holding the run's public keys can recompute the
leaf, the root and the statement from one envelope and verify the signature: one envelope is a
self-contained, signed proof of what the sender said to that receiver, as in version 4.

Hashes (``H`` is unkeyed BLAKE2b-256)::

    leaf(n, i, signed) = H(LEAF_PREFIX || u16(n) || u16(i) || signed)
    node(left, right)  = H(NODE_PREFIX || left || right)

with ``u16`` big-endian. The prefixes differ in their first byte (``0x00`` and ``0x01``), so a
leaf is never a node and a node never a leaf (no second-preimage by reinterpretation); the leaf
also names its index and the leaf count, so a path cannot be read for another position or
another tree size.

Shape (that of RFC 9162's Merkle tree hash, for any leaf count ``n >= 1``): one leaf is its own
root; for ``n > 1`` let ``k`` be the largest power of two below ``n``: the root is
``node(root of leaves[:k], root of leaves[k:])``. A leaf's path lists the siblings from the
bottom up; its length is fixed by ``(n, i)`` (:func:`path_depth`, at most
``ceil(log2 n) <= MAX_PATH``) and the side of each sibling too, so the path bytes hold no
direction bits to tamper with.

Path bytes (the fourth element of a signed STATE envelope)::

    u16(n) || u16(i) || sibling_1 || ... || sibling_d     d = path_depth(n, i), 32 bytes each

Round statement (what the Ed25519 signature covers, after ``SIGNATURE_CONTEXT``)::

    ROUND_CONTEXT || u8(len(run_id)) || run_id || u32(round) || u16(sender) || u16(n) || root

Its first byte (``c``, 0x63) is never the first byte of a message's ``signed`` bytes (a msgpack
array, 0x97 for STATE, REPORT and CONTROL) or of a failure notice (0x94), so a round statement
signature is never valid for a message or the other way round.

Cost: ``n`` leaf and ``n - 1`` node hashes (about 1 us each) and one signature per round,
instead of ``n`` signatures (about 35 us each with libsodium).

Examples
--------
>>> leaves = [leaf_hash(3, i, bytes([i])) for i in range(3)]
>>> root, paths = build(leaves)
>>> all(root_of(leaves[i], 3, i, paths[i]) == root for i in range(3))
True
>>> [len(p) for p in paths]  # leaves 0 and 1 under one node, leaf 2 next to it
[2, 2, 1]
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Sequence
from typing import Final

from cpih_net.errors import ProtocolError

__all__ = [
    "HASH_BYTES",
    "LEAF_PREFIX",
    "MAX_LEAVES",
    "MAX_PATH",
    "NODE_PREFIX",
    "ROUND_CONTEXT",
    "build",
    "check_path",
    "leaf_hash",
    "node_hash",
    "pack_path",
    "parse_path",
    "path_depth",
    "root_of",
    "statement",
]

#: Length of leaf and node hashes (BLAKE2b-256: 128-bit collision resistance).
HASH_BYTES: Final = 32
#: Prefix of leaf hashes.
LEAF_PREFIX: Final = b"\x00cpih-net/v5/leaf"
#: Prefix of node hashes (differs from :data:`LEAF_PREFIX` in the first byte).
NODE_PREFIX: Final = b"\x01cpih-net/v5/node"
#: Prefix of a round statement (signed after ``SIGNATURE_CONTEXT``).
ROUND_CONTEXT: Final = b"cpih-net/v5/round\x00"
#: Most leaves of a tree: one per receiver, and receivers are agents other than the sender
#: (``MAX_AGENTS - 1`` of :mod:`cpih_net.wire.messages`, which imports this module).
MAX_LEAVES: Final = 65_534
#: Longest path: ``ceil(log2(MAX_LEAVES))``.
MAX_PATH: Final = (MAX_LEAVES - 1).bit_length()


def _split(n: int) -> int:
    """The largest power of two strictly below ``n`` (``n >= 2``)."""
    return 1 << ((n - 1).bit_length() - 1)


def leaf_hash(n: int, index: int, signed: bytes) -> bytes:
    """The leaf of message ``signed`` at ``index`` in a tree of ``n`` leaves."""
    return hashlib.blake2b(LEAF_PREFIX + n.to_bytes(2, "big") + index.to_bytes(2, "big")
                           + signed, digest_size=HASH_BYTES).digest()


def node_hash(left: bytes, right: bytes) -> bytes:
    """The node over two children."""
    return hashlib.blake2b(NODE_PREFIX + left + right, digest_size=HASH_BYTES).digest()


def _sides(n: int, index: int) -> list[bool]:
    """For each level from the root down, whether the leaf is in the left subtree."""
    sides = []
    while n > 1:
        k = _split(n)
        if index < k:
            sides.append(True)
            n = k
        else:
            sides.append(False)
            index -= k
            n -= k
    return sides


@functools.lru_cache(maxsize=1024)  # a run sees a few (n, index) pairs per receiver
def path_depth(n: int, index: int) -> int:
    """The number of siblings on the path of leaf ``index`` of ``n``.

    >>> [path_depth(5, i) for i in range(5)]
    [3, 3, 3, 3, 1]
    """
    return len(_sides(n, index))


def check_path(path: bytes) -> None:
    """Check the shape of path bytes as :func:`parse_path` does, without splitting them (what
    a receiver's decoder does for every STATE message).

    Raises
    ------
    ProtocolError
        ``reason="path"``, as :func:`parse_path`.
    """
    size = len(path)
    if size < 4 or size > 4 + MAX_PATH * HASH_BYTES:
        raise ProtocolError("path", f"a path of {size} bytes")
    n, index = (path[0] << 8) | path[1], (path[2] << 8) | path[3]
    if not index < n <= MAX_LEAVES or size != 4 + path_depth(n, index) * HASH_BYTES:
        parse_path(path)  # (raises, with the reason spelled out)


def build(leaves: Sequence[bytes]) -> tuple[bytes, list[list[bytes]]]:
    """The root over ``leaves`` (at least one) and each leaf's path (siblings, bottom up)."""
    if not 1 <= len(leaves) <= MAX_LEAVES:
        raise ValueError(f"a tree has 1 .. {MAX_LEAVES} leaves, not {len(leaves)}")
    paths: list[list[bytes]] = [[] for _ in leaves]

    def subtree(lo: int, hi: int) -> bytes:
        if hi - lo == 1:
            return leaves[lo]
        mid = lo + _split(hi - lo)
        left, right = subtree(lo, mid), subtree(mid, hi)
        for i in range(lo, mid):
            paths[i].append(right)
        for i in range(mid, hi):
            paths[i].append(left)
        return node_hash(left, right)

    return subtree(0, len(leaves)), paths


def root_of(leaf: bytes, n: int, index: int, siblings: Sequence[bytes]) -> bytes:
    """The root that ``leaf`` at ``index`` of ``n`` and its path lead to.

    Raises
    ------
    ProtocolError
        ``reason="path"`` if ``index`` is not below ``n`` or the path has the wrong length.
    """
    if not 0 <= index < n <= MAX_LEAVES:
        raise ProtocolError("path", f"leaf {index} of {n}")
    sides = _sides(n, index)
    if len(siblings) != len(sides):
        raise ProtocolError("path", f"leaf {index} of {n} has {len(sides)} siblings, "
                                    f"not {len(siblings)}")
    h = leaf
    for sibling, left in zip(siblings, reversed(sides), strict=True):
        h = node_hash(h, sibling) if left else node_hash(sibling, h)
    return h


def pack_path(n: int, index: int, siblings: Sequence[bytes]) -> bytes:
    """The path bytes ``u16(n) || u16(index) || siblings``."""
    return n.to_bytes(2, "big") + index.to_bytes(2, "big") + b"".join(siblings)


def parse_path(path: bytes) -> tuple[int, int, list[bytes]]:
    """``(n, index, siblings)`` of path bytes, checked for shape (not against a root).

    Raises
    ------
    ProtocolError
        ``reason="path"`` if it is too short or too long for its ``(n, index)``, or
        ``index >= n``, ``n = 0`` or ``n > MAX_LEAVES``.

    >>> parse_path(pack_path(1, 0, []))
    (1, 0, [])
    >>> parse_path(pack_path(2, 2, [bytes(32)]))
    Traceback (most recent call last):
    ...
    cpih_net.errors.ProtocolError: path: leaf 2 of a tree of 2
    """
    if not 4 <= len(path) <= 4 + MAX_PATH * HASH_BYTES:
        raise ProtocolError("path", f"a path of {len(path)} bytes")
    n, index = int.from_bytes(path[:2], "big"), int.from_bytes(path[2:4], "big")
    if not 0 <= index < n <= MAX_LEAVES:
        raise ProtocolError("path", f"leaf {index} of a tree of {n}")
    depth = path_depth(n, index)
    if len(path) != 4 + depth * HASH_BYTES:
        raise ProtocolError("path", f"leaf {index} of {n} needs {depth} siblings, the path "
                                    f"has {(len(path) - 4) / HASH_BYTES:g}")
    return n, index, [path[4 + HASH_BYTES * j:4 + HASH_BYTES * (j + 1)] for j in range(depth)]


def statement(run_id: str, round_: int, sender: int, n: int, root: bytes) -> bytes:
    """The round statement a sender signs (module docstring); ``run_id`` a valid run id."""
    rid = run_id.encode("ascii")
    return (ROUND_CONTEXT + len(rid).to_bytes(1, "big") + rid + round_.to_bytes(4, "big")
            + sender.to_bytes(2, "big") + n.to_bytes(2, "big") + root)
