from __future__ import annotations

import numpy as np
import pytest

from cpih_net.errors import InvalidInputError
from cpih_net.sim.random import StreamKind, stream


def test_stream_is_the_documented_generator() -> None:
    expected = np.random.Generator(
        np.random.PCG64(np.random.SeedSequence(11, spawn_key=(int(StreamKind.OBSERVE), 4, 2, 3)))
    ).random(5)
    np.testing.assert_array_equal(stream(11, StreamKind.OBSERVE, 4, 2, 3).random(5), expected)


def test_every_key_element_changes_the_stream() -> None:
    base = stream(1, 2, 3, 4, 5).random()
    variants = [(2, 2, 3, 4, 5), (1, 3, 3, 4, 5), (1, 2, 4, 4, 5), (1, 2, 3, 5, 5), (1, 2, 3, 4, 6)]
    values = {stream(*key).random() for key in variants}
    assert base not in values
    assert len(values) == len(variants)


def test_kind_numbers_are_stable() -> None:
    # part of the reproducibility contract with the distributed runtime
    assert [int(k) for k in StreamKind] == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("key", [(-1, 0, 0, 0, 0), (0, 0, -1, 0, 0), (0, 0, 0, 1.5, 0),
                                 (0, 0, 0, 0, True)])
def test_bad_keys_raise(key: tuple[int, ...]) -> None:
    with pytest.raises(InvalidInputError):
        stream(*key)


@pytest.mark.parametrize("seed", [0, 1, 12345, 2**32 - 1, 2**32 + 5, 2**63 + 7, 2**70])
def test_random_batch_is_the_streams_bit_for_bit(seed: int) -> None:
    from cpih_net.sim.random import random_batch

    rng = np.random.default_rng(seed % 1000)
    senders = np.append(rng.integers(0, 2**31, 200), [0, 2**32 - 1])
    receivers = np.append(rng.integers(0, 500, 200), [2**32 - 1, 0])
    for kind, rnd, count in ((StreamKind.OBSERVE, 3, 2), (StreamKind.ADVERSARY, 2**31, 5)):
        batch = random_batch(seed, kind, rnd, senders, receivers, count)
        one_by_one = np.array([stream(seed, kind, rnd, int(s), int(r)).random(count)
                               for s, r in zip(senders, receivers, strict=True)])
        np.testing.assert_array_equal(batch, one_by_one)


def test_random_batch_outside_one_word_falls_back() -> None:
    from cpih_net.sim.random import random_batch

    out = random_batch(3, 2, 1, [2**40], [1], 2)
    np.testing.assert_array_equal(out[0], stream(3, 2, 1, 2**40, 1).random(2))
    assert random_batch(3, 2, 1, [], [], 2).shape == (0, 2)
