"""One seed, split per purpose, round, sender and receiver.

Every random draw of a run comes from :func:`stream`. A stream is named by the run's seed and a
key ``(kind, round, sender, receiver)``, so the value agent ``i`` sees from agent ``j`` in round
``r`` does not depend on the order in which anything else was drawn, nor on which process draws
it: the simulator and a distributed agent with the same seed draw exactly the same numbers.

Examples
--------
>>> a = stream(7, StreamKind.OBSERVE, 3, 1, 2).random()
>>> b = stream(7, StreamKind.OBSERVE, 3, 1, 2).random()
>>> a == b
True
>>> a == stream(7, StreamKind.OBSERVE, 3, 2, 1).random()
False
"""

from __future__ import annotations

from enum import IntEnum
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cpih_net.errors import InvalidInputError

__all__ = ["StreamKind", "random_batch", "random_rounds", "stream"]


class StreamKind(IntEnum):
    """What a stream is used for: the first element of its spawn key.

    The numbers are part of the reproducibility contract: never renumber a member.
    """

    INITIAL = 0
    """Initial states (round 0, sender 0, receiver 0)."""
    NETWORK = 1
    """Random topologies (round 0, sender 0, receiver 0)."""
    OBSERVE = 2
    """The observation ``receiver`` makes of ``sender``'s state in ``round``."""
    ADVERSARY = 3
    """A Byzantine ``sender``'s draws for the value it sends ``receiver`` in ``round``."""
    SIZES = 4
    """Per-agent imprecision sizes drawn from a distribution (round 0, sender = the agent)."""


def stream(seed: int, kind: int, round: int, sender: int, receiver: int) -> np.random.Generator:
    """The random generator for one ``(kind, round, sender, receiver)`` key of a run.

    Parameters
    ----------
    seed : int
        The run's seed (``>= 0``).
    kind : int
        A :class:`StreamKind` (any non-negative integer is accepted, for plug-ins).
    round, sender, receiver : int
        Non-negative integers; use 0 where a key element does not apply.

    Returns
    -------
    numpy.random.Generator
        ``Generator(PCG64(SeedSequence(seed, spawn_key=(kind, round, sender, receiver))))``.

    Raises
    ------
    InvalidInputError
        If any key element is negative or not an integer.
    """
    key = (seed, int(kind) if isinstance(kind, StreamKind) else kind, round, sender, receiver)
    if not all(type(v) is int and v >= 0 for v in key):  # fast path: plain ints (hot loop)
        for name, value in zip(("seed", "kind", "round", "sender", "receiver"), key, strict=True):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise InvalidInputError(
                    f"stream {name} must be a non-negative integer, got {value!r}"
                )
        key = tuple(int(v) for v in key)  # type: ignore[assignment]
    sequence = np.random.SeedSequence(key[0], spawn_key=key[1:])
    return np.random.Generator(np.random.PCG64(sequence))


# --------------------------------------------------------------------------- many streams at once
#
# ``random_batch`` draws ``stream(seed, kind, round, s, r).random(count)`` for many (s, r) pairs
# in one vectorised pass, bit for bit: it reimplements numpy's SeedSequence (the hash mixing of
# the entropy pool, then ``generate_state(4, uint64)``), PCG64's seeding
# (``pcg_setseq_128_srandom_r``) and its XSL-RR output with the conversion to doubles. The
# hash constants' sequence does not depend on the data, so every pair runs the same arithmetic
# on its own column. The tests compare it with :func:`stream` on many keys.

_M32 = 0xFFFFFFFF
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = np.uint32(0xCA01F9DD), np.uint32(0x4973F715)
_PCG_MULT = 0x2360ED051FC65DA44385DF649FCCF645
_U32 = NDArray[np.uint32]
_U64 = NDArray[np.uint64]


def _hashmix(value: _U32, const: int) -> tuple[_U32, int]:
    value = value ^ np.uint32(const)
    const = (const * _MULT_A) & _M32
    value = value * np.uint32(const)
    return value ^ (value >> np.uint32(16)), const


def _mix(x: _U32, y: _U32) -> _U32:
    r = _MIX_L * x - _MIX_R * y
    return r ^ (r >> np.uint32(16))


def _hashmix_int(value: int, const: int) -> tuple[int, int]:
    value ^= const
    const = (const * _MULT_A) & _M32
    value = (value * const) & _M32
    return value ^ (value >> 16), const


def _mix_int(x: int, y: int) -> int:
    r = (int(_MIX_L) * x - int(_MIX_R) * y) & _M32
    return r ^ (r >> 16)


@lru_cache(maxsize=16)
def _seed_pool(run_words: tuple[int, int, int, int]) -> tuple[tuple[int, ...], int]:
    """The entropy pool and hash constant after mixing the run entropy (once per seed)."""
    const = _INIT_A
    pool = []
    for word in run_words:
        v, const = _hashmix_int(word, const)
        pool.append(v)
    for src in range(4):
        for dst in range(4):
            if src != dst:
                h, const = _hashmix_int(pool[src], const)
                pool[dst] = _mix_int(pool[dst], h)
    return tuple(pool), const


def _pool_prefix(prefix: tuple[int, ...]) -> tuple[list[int], int]:
    """The entropy pool and hash constant after mixing the words shared by a whole batch.

    ``prefix`` is the run entropy padded to the pool size followed by the shared spawn-key
    words (kind, and round for :func:`random_batch`): everything before the per-row words.
    """
    start, const = _seed_pool((prefix[0], prefix[1], prefix[2], prefix[3]))
    pool = list(start)
    for word in prefix[4:]:
        for dst in range(4):
            h, const = _hashmix_int(word, const)
            pool[dst] = _mix_int(pool[dst], h)
    return pool, const


def _seed_states(prefix: tuple[int, ...], columns: list[_U32]) -> list[_U64]:
    """``SeedSequence(...).generate_state(4, uint64)`` for the entropy ``prefix + row``.

    ``columns`` are the words that differ between rows, in key order; they broadcast against
    each other (a ``(R, 1)`` column of rounds and ``(m,)`` columns of senders and receivers
    give ``(R, m)`` rows), and each word is hashed on its own shape, so a word shared by many
    rows is hashed once.
    """
    start, const = _pool_prefix(prefix)
    pool: list[Any] = [np.uint32(v) for v in start]
    for column in columns:
        for dst in range(4):
            h, const = _hashmix(column, const)
            pool[dst] = _mix(pool[dst], h)
    shape = np.broadcast_shapes(*(c.shape for c in columns))
    const = _INIT_B
    out = []
    for i in range(8):
        v = np.broadcast_to(pool[i % 4], shape) ^ np.uint32(const)
        const = (const * _MULT_B) & _M32
        v = v * np.uint32(const)
        out.append((v ^ (v >> np.uint32(16))).reshape(-1))
    return [out[2 * k].astype(np.uint64) | (out[2 * k + 1].astype(np.uint64) << np.uint64(32))
            for k in range(4)]


_PCG_HI, _PCG_LO = _PCG_MULT >> 64, _PCG_MULT & ((1 << 64) - 1)
_K32, _S32 = np.uint64(_M32), np.uint64(32)
_LO0, _LO1 = np.uint64(_PCG_LO & _M32), np.uint64(_PCG_LO >> 32)


def _step(hi: _U64, lo: _U64, inc_hi: _U64, inc_lo: _U64) -> tuple[_U64, _U64]:
    """``state * PCG_MULT + inc`` modulo 2^128, on (hi, lo) halves (fresh arrays)."""
    # the high word of lo * PCG_LO, from 32-bit halves: t and u cannot overflow
    a0 = lo & _K32
    a1 = lo >> _S32
    t = a1 * _LO0
    t += (a0 * _LO0) >> _S32
    u = a0 * _LO1
    u += t & _K32
    t >>= _S32
    u >>= _S32
    a1 *= _LO1
    a1 += t
    a1 += u
    # + the cross terms (modulo 2^64) + the increment, with the carry of the low word
    new_hi = hi * np.uint64(_PCG_LO)
    new_hi += a1
    new_hi += lo * np.uint64(_PCG_HI)
    new_hi += inc_hi
    new_lo = lo * np.uint64(_PCG_LO)
    new_lo += inc_lo
    new_hi += new_lo < inc_lo
    return new_hi, new_lo


def _doubles(seeds: list[_U64], count: int) -> NDArray[np.float64]:
    """``Generator(PCG64(...)).random(count)`` for PCG64 seeded with each row of ``seeds``."""
    s0, s1, s2, s3 = seeds
    # pcg_setseq_128_srandom_r: state = 0; inc = initseq << 1 | 1; step; state += initstate;
    # step. With initstate = (s0, s1) and initseq = (s2, s3) as (high, low) halves.
    inc_hi = (s2 << np.uint64(1)) | (s3 >> np.uint64(63))
    inc_lo = (s3 << np.uint64(1)) | np.uint64(1)
    lo = inc_lo + s1
    hi = inc_hi + s0
    hi += lo < inc_lo
    hi, lo = _step(hi, lo, inc_hi, inc_lo)
    out = np.empty((s0.size, count))
    for k in range(count):
        hi, lo = _step(hi, lo, inc_hi, inc_lo)
        # XSL-RR output, then the top 53 bits as a double in [0, 1)
        x = hi ^ lo
        rot = hi >> np.uint64(58)
        left = np.uint64(64) - rot
        left &= np.uint64(63)
        word = x << left
        x >>= rot
        word |= x
        word >>= np.uint64(11)
        np.multiply(word, 1.0 / 9007199254740992.0, out=out[:, k])
    return out


def _pairs(senders: ArrayLike, receivers: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    s = np.asarray(senders, dtype=np.int64).reshape(-1)
    r = np.asarray(receivers, dtype=np.int64).reshape(-1)
    if s.shape != r.shape:
        raise InvalidInputError(f"senders {s.shape} and receivers {r.shape} differ in shape")
    return s, r


def _one_word(values: NDArray[np.int64]) -> bool:
    """Whether every value is a single 32-bit word of SeedSequence entropy."""
    return values.size == 0 or bool(values.min() >= 0 and values.max() < 2**32)


def random_batch(
    seed: int,
    kind: int,
    round: int,
    senders: ArrayLike,
    receivers: ArrayLike,
    count: int,
) -> NDArray[np.float64]:
    """``stream(seed, kind, round, s, r).random(count)`` for every pair, in one pass.

    Parameters
    ----------
    seed, kind, round : int
        As for :func:`stream`.
    senders, receivers : array_like of int, shape (m,)
        The pairs' senders and receivers.
    count : int
        Doubles drawn per pair.

    Returns
    -------
    ndarray, shape (m, count)
        Row ``k`` equals ``stream(seed, kind, round, senders[k], receivers[k]).random(count)``
        exactly.

    Examples
    --------
    >>> batch = random_batch(5, StreamKind.OBSERVE, 2, [0, 3], [1, 1], 2)
    >>> bool(np.array_equal(batch[1], stream(5, StreamKind.OBSERVE, 2, 3, 1).random(2)))
    True
    """
    return random_rounds(seed, kind, [round], senders, receivers, count)[0]


def random_rounds(
    seed: int,
    kind: int,
    rounds: ArrayLike,
    senders: ArrayLike,
    receivers: ArrayLike,
    count: int,
) -> NDArray[np.float64]:
    """``stream(seed, kind, t, s, r).random(count)`` for every round ``t`` and pair, in one
    pass (:func:`random_batch` is this for one round).

    SeedSequence mixes the words of its spawn key in order, so a round that varies per row
    hashes exactly as a round shared by the batch: every row is still bit for bit its stream.
    Each round's word is hashed once for all pairs and each pair's words once for all rounds.

    Parameters
    ----------
    seed, kind : int
        As for :func:`stream`.
    rounds : array_like of int, shape (R,)
    senders, receivers : array_like of int, shape (m,)
    count : int
        Doubles drawn per pair and round.

    Returns
    -------
    ndarray, shape (R, m, count)
        ``out[t, k]`` equals ``stream(seed, kind, rounds[t], senders[k], receivers[k])
        .random(count)`` exactly.

    Examples
    --------
    >>> block = random_rounds(5, StreamKind.OBSERVE, [2, 9], [0, 3], [1, 1], 2)
    >>> bool(np.array_equal(block[1, 0], stream(5, StreamKind.OBSERVE, 9, 0, 1).random(2)))
    True
    """
    s, r = _pairs(senders, receivers)
    t = np.asarray(rounds, dtype=np.int64).reshape(-1)
    small = (0 <= seed < 2**64 and 0 <= int(kind) < 2**32
             and _one_word(t) and _one_word(s) and _one_word(r))
    if not small:  # entropy longer than one word per key element: the general path
        return np.array([[stream(seed, kind, int(rnd), int(a), int(b)).random(count)
                          for a, b in zip(s, r, strict=True)]
                         for rnd in t]).reshape(t.size, s.size, count)
    prefix = (seed & _M32, seed >> 32, 0, 0, int(kind))
    columns = [t.astype(np.uint32)[:, None], s.astype(np.uint32), r.astype(np.uint32)]
    with np.errstate(over="ignore"):
        out = _doubles(_seed_states(prefix, columns), count)
    return out.reshape(t.size, s.size, count)
