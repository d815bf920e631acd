from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from cpih_net.sim.adversaries import AdversaryContext
from cpih_net.sim.scenario import Scenario, scenario_from_dict


def scenario(**sections: Any) -> Scenario:
    """A scenario from keyword sections: ``scenario(rounds=5, rule={"name": "mean"})``."""
    return scenario_from_dict(sections)


def context(
    states: Any,
    byzantine: set[int],
    *,
    receiver: int = 0,
    sender: int | None = None,
    round: int = 1,
    sizes: Any = None,
    initial: Any = None,
    **extra: Any,
) -> AdversaryContext:
    x = np.asarray(states, dtype=np.float64)
    n = len(x)
    return AdversaryContext(
        round=round,
        sender=max(byzantine) if sender is None else sender,
        receiver=receiver,
        seed=3,
        states=x,
        initial_states=x if initial is None else np.asarray(initial, dtype=np.float64),
        byzantine=frozenset(byzantine),
        neighbours=tuple(range(n)),
        sizes=np.zeros(n) if sizes is None else np.asarray(sizes, dtype=np.float64),
        **extra,
    )


@pytest.fixture
def square_states() -> np.ndarray:
    """Four normal agents at the corners of a 10 x 10 square and one Byzantine at the centre."""
    return np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [5.0, 5.0]])
