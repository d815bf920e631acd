"""Faults applied to the simulated round: who is down, which messages each receiver hears.

The simulator has one round loop, :func:`cpih_net.sim.engine.simulate`; faults reach it as
data, through :class:`RoundFaults`:

* a crashed or paused agent (:func:`~cpih_net.sim.faults.down_agents`) neither sends nor
  updates in that round (its state stays what it was: a restarted agent rejoins with the state
  it had checkpointed);
* each message's fate comes from :func:`~cpih_net.sim.faults.link_fate`, exactly as in the
  agent process that sends it: a dropped, corrupted or reordered message is not heard in its
  round (a corrupted one is rejected by the receiver, a reordered one arrives a round late
  and is rejected as a replay); delays, jitter, duplicates and slowness under the round
  deadline change nothing the update sees;
* a ``router_restart`` loses every message of its first round;
* a Byzantine value that is not finite is not heard either (:func:`delivered_values`): over
  the network such a value is a malformed message, which the receiver drops and counts, and a
  Byzantine agent process sends nothing instead; the simulator drops it and counts it in
  ``messages_non_finite``.

What a receiver heard is a per-round mask handed to
:func:`~cpih_net.sim.step.guarded_steps` (CPIH keeps the level of its full neighbourhood and
stays put when it heard fewer regions than that level). With no faults every mask is all true
and the round is exactly the fault-free one.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cpih_net.sim.adversaries import (
    AdversaryBatch,
    AdversaryContext,
    Strategy,
    batch_values,
    checked_values,
)
from cpih_net.sim.faults import (
    FaultSpec,
    down_agents,
    link_fate,
    resolve_schedule,
)

if TYPE_CHECKING:
    from cpih_net.sim.engine import RoundPlan
    from cpih_net.sim.results import SimulationResult
    from cpih_net.sim.scenario import Scenario

__all__ = ["FaultyResult", "RoundFaults", "delivered_value", "delivered_values",
           "simulate_faulty"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class FaultyResult:
    """A simulated run under faults (the fault fields of its result, spelt out).

    Attributes
    ----------
    result : SimulationResult
        States, checks and verdict, as :func:`~cpih_net.sim.engine.simulate` gives them.
    faults : tuple of FaultSpec
        The resolved schedule (explicit and random faults).
    events : tuple of dict
        The history: one entry per fault per round it was active, with what it hit.
    counts : dict of str to int
        Totals: messages hit per fault kind, agent-rounds down, starved agent-rounds.
    """

    result: SimulationResult
    faults: tuple[FaultSpec, ...]
    events: tuple[dict[str, Any], ...] = ()
    counts: dict[str, int] = field(default_factory=dict)


def simulate_faulty(scenario: Scenario) -> FaultyResult:
    """:func:`~cpih_net.sim.engine.simulate` with its fault history as a :class:`FaultyResult`."""
    from cpih_net.sim.engine import simulate

    result = simulate(scenario)
    counts = {"agent_rounds_down": 0, "starved_agent_rounds": 0, "silent_links": 0,
              **result.counts}
    return FaultyResult(result, result.faults, result.events, counts)


def delivered_values(strategy: Strategy, batch: AdversaryBatch,
                     name: str) -> tuple[FloatArray, BoolArray | None]:
    """What every pair of ``batch`` is sent, and which of those values are finite.

    Returns the ``(len(batch), dim)`` values (a non-finite one replaced by zeros) and the
    mask of the finite ones, or ``None`` when all are. A non-finite value of the right shape
    is a message the receiver drops; anything else the strategy got wrong (it raised, returned
    the wrong number or shape of values, or no numbers) is a :class:`~cpih_net.errors.PluginError`,
    as in :func:`~cpih_net.sim.adversaries.strategy_values`.
    """
    from cpih_net.sim.adversaries import asked

    raw = asked(name, batch.round, lambda: batch_values(strategy, batch))
    count, d = len(batch), batch.dim
    if (type(raw) is np.ndarray and raw.dtype == np.float64 and raw.shape == (count, d)
            and np.isfinite(np.add.reduce(raw, axis=None))):
        return raw, None
    try:
        rows: list[object] | None = list(raw)
    except TypeError:
        rows = None
    finite: BoolArray | None = None
    if rows is not None and len(rows) == count:
        for k, value in enumerate(rows):
            try:
                v = np.asarray(value, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError, OverflowError):
                continue
            if v.size == d and not np.all(np.isfinite(v)):
                if finite is None:
                    finite = np.ones(count, dtype=bool)
                finite[k] = False
                rows[k] = np.zeros(d)
    return checked_values(raw if finite is None else rows, count, d, name, batch.round), finite


def delivered_value(strategy: Strategy, ctx: AdversaryContext, name: str) -> FloatArray | None:
    """:func:`delivered_values` for one receiver (a Byzantine agent process): the checked
    value, or ``None`` when it is not finite (the process sends nothing: the receiver would
    drop it as malformed)."""
    from cpih_net.sim.adversaries import asked

    raw = asked(name, ctx.round, lambda: strategy.value(ctx))
    try:
        v = np.asarray(raw, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        v = None
    if v is not None and v.size == ctx.dim and not np.all(np.isfinite(v)):
        return None
    return checked_values([raw], 1, ctx.dim, name, ctx.round)[0]


class RoundFaults:
    """A run's faults as per-round data for the round loop (see the module docstring).

    Without faults every method is a no-op answering "everyone is up, everything heard"
    (``None`` masks), so the fault-free round costs nothing more.

    Parameters
    ----------
    specs : sequence of FaultSpec
        The resolved schedule.
    seed : int
    plan : RoundPlan
        Where every value of a round goes.
    """

    def __init__(self, specs: Sequence[FaultSpec], seed: int, plan: RoundPlan) -> None:
        self.specs = tuple(specs)
        self.seed = seed
        self.plan = plan
        self.active = bool(self.specs)
        # a router restart loses every message of its round
        self.outage = {s.start for s in self.specs if s.loses_round}
        self.events: list[dict[str, Any]] = []
        self.counts: Counter[str] = Counter()
        self._hit: Counter[str] = Counter()

    @classmethod
    def of(cls, scenario: Scenario, plan: RoundPlan) -> RoundFaults:
        """The faults ``scenario`` declares (explicit and drawn), for ``plan``."""
        specs: tuple[FaultSpec, ...] = ()
        if not scenario.inject.empty:
            specs = resolve_schedule(scenario.inject, seed=scenario.seed,
                                     agents=scenario.agents, rounds=scenario.rounds)
        return cls(specs, scenario.seed, plan)

    def begin(self, round_: int) -> frozenset[int]:
        """Start ``round_``: the agents down in it."""
        if not self.active:
            return frozenset()
        down = down_agents(self.specs, round_)
        self._hit = Counter()
        self.counts["agent_rounds_down"] += len(down)
        return down

    def heard(self, round_: int, down: frozenset[int]) -> list[BoolArray] | None:
        """Per receiver group, a ``(B, m)`` mask of the neighbours heard in ``round_`` (own
        rows true), or ``None``: everything heard. Rows of agents down are left true."""
        if not self.active:
            return None
        plan, seed, specs, hit = self.plan, self.seed, self.specs, self._hit
        cut = round_ in self.outage
        masks = [np.ones(g.hood.shape, dtype=bool) for g in plan.groups]
        for i in sorted(plan.where):  # in id order, as the per-receiver loop counted them
            if i in down:
                continue
            g, b = plan.where[i]
            row = masks[g][b]
            for k, j in enumerate(plan.groups[g].hood[b].tolist()):
                if j == i:
                    continue
                if j in down or cut:
                    row[k] = False
                    continue
                fate = link_fate(specs, seed, round_, j, i)
                hit.update(fate.causes)
                if not fate.delivered_in_round:
                    row[k] = False
        return masks

    def live_pairs(self, down: frozenset[int]) -> NDArray[np.intp] | None:
        """The Byzantine batch's pairs whose receiver is up (``None``: all of them)."""
        if not down:
            return None
        return np.flatnonzero([i not in down for i in self.plan.byz_receivers.tolist()])

    def live_rows(self, group: int, down: frozenset[int]) -> NDArray[np.intp] | None:
        """The rows of receiver group ``group`` that are up (``None``: all of them)."""
        if not down:
            return None
        receivers = self.plan.groups[group].receivers.tolist()
        return np.flatnonzero([i not in down for i in receivers])

    def drop_pairs(self, heard: list[BoolArray] | None,
                   dropped: BoolArray) -> list[BoolArray]:
        """``heard`` with the Byzantine pairs ``dropped`` (a mask over the batch) unheard."""
        plan = self.plan
        if heard is None:
            heard = [np.ones(g.hood.shape, dtype=bool) for g in plan.groups]
        for group, mask in zip(plan.groups, heard, strict=True):
            if group.byz.size:
                flat = mask.reshape(-1)
                flat[group.byz] &= ~dropped[group.byz_pairs]
        self.counts["messages_non_finite"] += int(np.count_nonzero(dropped))
        return heard

    def stepped(self, heard: BoolArray | None, starved: BoolArray, neighbourhood: int) -> None:
        """Count a group's starved agents and silent links after its step."""
        if heard is None and not self.active:
            return
        self.counts["starved_agent_rounds"] += int(np.count_nonzero(starved))
        silent = 0 if heard is None else int(heard.size - np.count_nonzero(heard))
        self.counts["silent_links"] += silent

    def end(self, round_: int, down: frozenset[int]) -> None:
        """Close ``round_``: its events and message counts."""
        if not self.active:
            return
        for spec in self.specs:
            if spec.active(round_) or (spec.momentary and spec.start == round_):
                self.events.append({
                    "round": round_, "fault": spec.describe(), "kind": spec.kind,
                    "down": sorted(down) if spec.takes_down else [],
                    "messages_hit": int(self._hit.get(spec.kind, 0))})
        for kind, value in self._hit.items():
            self.counts[f"messages_{kind}"] += value

    def totals(self) -> dict[str, int]:
        """Every count so far."""
        return dict(self.counts)
