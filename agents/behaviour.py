"""What a scenario's agents compute, in a distributed run: the simulator's own code, per process.

A normal agent sends every out-neighbour the value :func:`cpih_net.sim.observe.observe` draws
for this (round, sender, receiver), and updates with :func:`cpih_net.sim.step.guarded_steps`
on a batch of one (the neighbours it did not hear masked out), the very step of
:func:`cpih_net.sim.engine.simulate`; a Byzantine agent answers each receiver with the
scenario's strategy (a value that is not finite is not sent, as the simulator drops it). Both
draw from the same per-(round, sender, receiver) streams, so a run over Zenoh reproduces the
simulator's trajectories bit for bit.

A Byzantine process is as omniscient as the simulator's adversary: it reads every REPORT (the
true states after the previous round) and recomputes what each receiver observes from the seed.

Under the distance-dependent model (``imprecision.per_distance > 0``) the error bound of a link
depends on both true states, so the observation is made where a range sensor would make it, at
the receiver: a normal sender sends its exact state, and the receiver's process draws the
observation from the same per-(round, sender, receiver) stream with the size
``a_j + b |x_j - x_i|`` before its rule sees anything (:meth:`NormalBehaviour.update`); a
Byzantine sender's value is taken as sent, as in the simulator. The rule only ever sees the
observed values and builds the distance model's regions from them and its own state.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.runtime import Update
from cpih_net.errors import InvalidInputError
from cpih_net.geometry.shapes import shape
from cpih_net.net.bridge import AsyncSubscriber
from cpih_net.sim.adversaries import AdversaryContext, Strategy
from cpih_net.sim.distance import pair_sizes
from cpih_net.sim.engine import agent_sizes, initial_states, rule_for, strategy_for
from cpih_net.sim.faultsim import delivered_value
from cpih_net.sim.network import Network, make_network
from cpih_net.sim.observe import observe, observe_many
from cpih_net.sim.random import StreamKind, random_rounds
from cpih_net.sim.rules import UpdateRule, step_size
from cpih_net.sim.scenario import Scenario
from cpih_net.sim.step import guarded_steps, initial_memory
from cpih_net.wire.accept import Acceptor
from cpih_net.wire.messages import ReportMessage

__all__ = ["ByzantineBehaviour", "NormalBehaviour", "RunSetup"]

FloatArray = NDArray[np.float64]
Vector = tuple[float, ...]

#: from this many receivers on, a normal agent draws its observations in one vectorised call
#: (models that do not draw ``d`` uniforms per observation; the others: see ROUNDS_AHEAD)
MANY_FROM = 12

#: a normal agent under a model that draws ``d`` unit uniforms per observation (``uniform``
#: in a box) draws them for this many rounds at once (:meth:`RunSetup.observe_all`): fewer when
#: rounds x receivers x d would exceed UNIFORMS_HELD doubles
ROUNDS_AHEAD = 32
UNIFORMS_HELD = 2**16


@dataclass(frozen=True, eq=False)
class RunSetup:
    """Everything every process derives identically from the scenario and its seed."""

    scenario: Scenario

    @cached_property
    def x0(self) -> FloatArray:
        return initial_states(self.scenario)

    @cached_property
    def network(self) -> Network:
        return make_network(self.scenario.network, self.scenario.agents, self.x0,
                            self.scenario.seed)

    @cached_property
    def byzantine(self) -> frozenset[int]:
        return frozenset(self.scenario.byzantine_ids)

    @cached_property
    def normal(self) -> tuple[int, ...]:
        return tuple(i for i in range(self.scenario.agents) if i not in self.byzantine)

    @cached_property
    def sizes(self) -> FloatArray:
        return agent_sizes(self.scenario)

    @cached_property
    def anchor(self) -> FloatArray:
        return np.asarray(self.x0[list(self.normal)].mean(axis=0))

    @cached_property
    def rule(self) -> UpdateRule:
        return rule_for(self.scenario)

    @cached_property
    def strategy(self) -> Strategy:
        return strategy_for(self.scenario)

    def senders(self, agent: int) -> tuple[int, ...]:
        """Whom ``agent`` observes (its in-neighbours, itself excluded)."""
        return tuple(j for j in self.network.neighbours[agent] if j != agent)

    def receivers(self, agent: int) -> tuple[int, ...]:
        """Who observes ``agent`` (its out-neighbours, itself excluded)."""
        return tuple(i for i, hood in enumerate(self.network.neighbours)
                     if agent in hood and i != agent)

    def alpha(self, round_: int) -> float:
        return step_size(self.scenario.rule.alpha, self.scenario.rule.schedule, round_)

    @property
    def per_distance(self) -> float:
        return self.scenario.imprecision.per_distance

    @property
    def draws_uniforms(self) -> bool:
        """Whether an observation is the centre plus an offset made from ``d`` unit uniforms
        (``uniform`` in a shape that draws them, such as the paper's box), which
        :meth:`observe_all` draws for a block of rounds at once."""
        imp = self.scenario.imprecision
        return imp.model == "uniform" and not imp.per_distance and \
            shape(imp.kind).draws_uniforms

    @cached_property
    def _uniforms(self) -> dict[tuple[int, tuple[int, ...]], tuple[int, FloatArray]]:
        # (sender, receivers) -> (first round of the block, its uniforms (rounds, m, d))
        return {}

    def _uniforms_of(self, round_: int, sender: int, receivers: tuple[int, ...]) -> FloatArray:
        """``stream(seed, OBSERVE, round_, sender, k).random(d)`` for every receiver ``k``
        (rows), from a block of rounds drawn at once (:func:`~cpih_net.sim.random.random_rounds`,
        bit for bit the streams); a block is drawn when ``round_`` leaves the last one."""
        m, d = len(receivers), self.scenario.dim
        ahead = max(1, min(ROUNDS_AHEAD, UNIFORMS_HELD // max(m * d, 1)))
        first, block = self._uniforms.get((sender, receivers), (-1, None))
        if block is None or not first <= round_ < first + len(block):
            first = round_ - round_ % ahead
            block = random_rounds(self.scenario.seed, StreamKind.OBSERVE,
                                  np.arange(first, first + ahead), [sender] * m, list(receivers),
                                  d)
            self._uniforms[(sender, receivers)] = (first, block)
        return block[round_ - first]

    def observe_all(self, round_: int, sender: int, receivers: Sequence[int],
                    state: FloatArray) -> FloatArray:
        """:meth:`observe` for several receivers: row ``k`` is what ``receivers[k]`` sees.

        Bit for bit the same as one :meth:`observe` per receiver
        (:func:`cpih_net.sim.observe.observe_many`), in one vectorised draw; under a model
        that draws ``d`` uniforms per observation (:attr:`draws_uniforms`) those uniforms come
        from a block of :data:`ROUNDS_AHEAD` rounds drawn at once (the same numbers:
        observe_many draws them for one round, with the same function), and the offsets are
        made from them as observe_many makes them.
        """
        imp = self.scenario.imprecision
        size = float(self.sizes[sender])
        m = len(receivers)
        x = np.asarray(state, dtype=np.float64)
        if size == 0 or m == 0:  # exact: observe returns the state itself
            return np.repeat(x[None, :], m, axis=0)
        if self.draws_uniforms and sender not in receivers:  # no pair observes itself
            u = self._uniforms_of(round_, sender, tuple(receivers))
            return np.asarray(np.repeat(x[None, :], m, axis=0)
                              + shape(imp.kind).uniform_offsets(u, np.full(m, size)))
        return observe_many(imp.model, self.scenario.seed, round_, [sender] * m, list(receivers),
                            np.repeat(x[None, :], m, axis=0), kind=imp.kind, sizes=[size] * m,
                            anchor=self.anchor, sigma=imp.sigma)

    def observe(self, round_: int, sender: int, receiver: int, state: FloatArray,
                receiver_state: FloatArray | None = None) -> FloatArray:
        """What ``receiver`` sees of normal ``sender``'s true ``state`` (the engine's call);
        the distance-dependent model needs the receiver's true state too."""
        imp = self.scenario.imprecision
        size = float(self.sizes[sender])
        if imp.per_distance:
            if receiver_state is None:
                raise InvalidInputError("the distance-dependent model needs the receiver's state")
            size = float(pair_sizes(imp.kind, [size], imp.per_distance,
                                    np.asarray(state, dtype=np.float64)[None, :],
                                    np.asarray(receiver_state, dtype=np.float64)[None, :])[0])
        return observe(imp.model, self.scenario.seed, round_, sender, receiver, state,
                       kind=imp.kind, size=size, anchor=self.anchor, sigma=imp.sigma)


class NormalBehaviour:
    """A normal agent: observed values out, the scenario's rule in."""

    #: what it shows in round r + 1 depends only on its state after round r (see
    #: :class:`agents.runtime.Behaviour`): the runtime seals those messages early
    outgoing_ahead = True

    def __init__(self, setup: RunSetup, agent: int) -> None:
        self.setup = setup
        self.agent = agent
        self.state: FloatArray = setup.x0[agent].copy()
        #: the rule's memory of this agent (``None`` for a stateless rule), checkpointed with
        #: the state (agents.recovery)
        self.memory: Any = initial_memory(setup.rule, agent, setup.x0[agent])

    async def prepare(self, round_: int) -> None:
        return None

    def outgoing(self, round_: int, receiver: int) -> Vector:
        if self.setup.per_distance:  # the receiver observes (see the module notes)
            return tuple(self.state.tolist())
        return tuple(self.setup.observe(round_, self.agent, receiver, self.state).tolist())

    def outgoing_many(self, round_: int, receivers: Sequence[int]) -> dict[int, Vector]:
        """:meth:`outgoing` for several receivers at once, exactly.

        From :data:`MANY_FROM` receivers on in one vectorised draw
        (:meth:`RunSetup.observe_all`): it has a fixed cost of a few hundred microseconds and
        then costs a few per receiver, against about 70 per receiver one by one (measured on
        the 2-core test machine).
        """
        if self.setup.per_distance or (len(receivers) < MANY_FROM
                                       and not self.setup.draws_uniforms):
            return {k: self.outgoing(round_, k) for k in receivers}
        rows = self.setup.observe_all(round_, self.agent, receivers, self.state)
        return {k: tuple(row) for k, row in zip(receivers, rows.tolist(), strict=True)}

    def update(self, round_: int, received: Mapping[int, Vector]) -> Update:
        """The simulator's step (:func:`~cpih_net.sim.step.guarded_steps`) on a batch of one,
        with the neighbours not heard this round masked out."""
        setup, i = self.setup, self.agent
        hood = setup.network.neighbours[i]
        heard = np.array([j == i or j in received for j in hood], dtype=bool)
        values = np.array([self.state if j == i or j not in received else received[j]
                           for j in hood], dtype=np.float64)
        if setup.per_distance:  # observe the normal senders' exact states from here
            for k, j in enumerate(hood):
                if j != i and j in received and j not in setup.byzantine:
                    values[k] = setup.observe(round_, j, i, values[k], self.state)
        # guarded: with silent neighbours CPIH keeps its full-neighbourhood level, and stays
        # put when it heard fewer regions than that (the unmasked step when all are heard)
        steps = guarded_steps(
            setup.rule, self.state[None, :], values[None], [hood.index(i)],
            sizes=setup.sizes[list(hood)][None], kind=setup.scenario.imprecision.kind,
            alpha=setup.alpha(round_), heard=heard[None], memory=[self.memory],
            per_distance=setup.per_distance, senders=np.asarray(hood, dtype=np.intp)[None])
        self.state = np.asarray(steps.states[0], dtype=np.float64)
        if steps.memory is not None:
            self.memory = steps.memory[0]
        return Update(tuple(self.state.tolist()), bool(steps.empty[0]))


class ByzantineBehaviour:
    """A Byzantine agent: the scenario's strategy, per receiver, from the true states.

    Parameters
    ----------
    setup : RunSetup
    agent : int
    reports : AsyncSubscriber
        Subscribed to every REPORT of the run.
    acceptor : Acceptor
        Validates those reports (receiver: the orchestrator).
    timeout : float
        How long :meth:`prepare` waits for the previous round's reports; a normal agent whose
        report is late keeps its last known state.
    absent : callable, optional
        ``absent(r)``: the agents the scenario takes down in round ``r`` (they report nothing;
        their state is the last one known, as in the simulator), so :meth:`prepare` does not
        wait for them.
    recover : callable, optional
        ``await recover()``: the reports the agents' report caches hold, as ``(report key,
        envelope)`` pairs (:func:`cpih_net.net.recovery.fetch_reports`). Asked after
        ``recover_after`` seconds without every report, and then as often: a report put while
        the router was away (a router restart) reached the orchestrator through the caches,
        and the adversary must see the same true states to make the simulator's values.
    """

    def __init__(self, setup: RunSetup, agent: int, reports: AsyncSubscriber,
                 acceptor: Acceptor, timeout: float,
                 absent: Callable[[int], frozenset[int]] | None = None, *,
                 recover: Callable[[], Awaitable[list[tuple[str, bytes]]]] | None = None,
                 recover_after: float = 1.0) -> None:
        self.setup = setup
        self.agent = agent
        self.reports = reports
        self.acceptor = acceptor
        self.timeout = timeout
        self.absent = absent
        self.recover = recover
        self.recover_after = recover_after
        self.states: FloatArray = setup.x0.copy()  # Byzantine rows stay initial (engine rule)
        self._pending: dict[int, dict[int, Vector]] = {}
        self._observed: dict[int, FloatArray] = {}
        #: (sender, receiver) -> what the receiver observes this round, for every normal
        #: receiver of this agent (drawn at once, at the round's first value)
        self._pairs: dict[tuple[int, int], FloatArray] = {}
        self._pairs_round = -1
        self.late_reports = 0
        self.non_finite = 0

    async def prepare(self, round_: int) -> None:
        """Learn the true states at the start of ``round_`` (the reports of ``round_ - 1``)."""
        self._observed.clear()
        self._pairs, self._pairs_round = {}, -1
        if round_ == 1:
            return
        wanted = set(self.setup.normal)
        if self.absent is not None:
            wanted -= self.absent(round_ - 1)
        deadline = time.monotonic() + self.timeout
        next_ask = time.monotonic() + self.recover_after if self.recover is not None \
            else float("inf")
        got = self._pending.setdefault(round_ - 1, {})
        while not wanted <= got.keys():
            now = time.monotonic()
            remaining = deadline - now
            if remaining <= 0:
                self.late_reports += len(wanted - got.keys())
                break
            if now >= next_ask and self.recover is not None:
                for key, payload in await self.recover():
                    self._take(key, payload, round_ - 1)
                next_ask = time.monotonic() + self.recover_after
                continue
            try:
                key, payload = await asyncio.wait_for(self.reports.queue.get(),
                                                      min(remaining, next_ask - now))
            except TimeoutError:
                continue
            self._take(key, payload, round_ - 1)
        for j, state in self._pending.pop(round_ - 1, {}).items():
            self.states[j] = state
        for old in [r for r in self._pending if r < round_ - 1]:  # skipped rounds (bounded)
            del self._pending[old]
        self.acceptor.forget_before(round_ - 1)

    def _take(self, key: str, payload: bytes, round_: int) -> None:
        msg = self.acceptor.accept(key, payload, round_)
        if isinstance(msg, ReportMessage):
            self._pending.setdefault(msg.round, {}).setdefault(msg.sender, msg.state)

    def _observe_round(self, round_: int) -> None:
        """What every normal receiver of this agent observes of each normal neighbour this
        round, in one :func:`~cpih_net.sim.observe.observe_many` call: row for row the
        engine's per-pair :meth:`RunSetup.observe` (which is observe_many on one pair), for
        a model whose sizes do not depend on the distance."""
        setup = self.setup
        self._pairs, self._pairs_round = {}, round_
        senders: list[int] = []
        receivers: list[int] = []
        for i in setup.receivers(self.agent):
            if i in setup.byzantine:
                continue
            for j in setup.network.neighbours[i]:
                if j != i and j not in setup.byzantine:
                    senders.append(j)
                    receivers.append(i)
        if not senders:
            return
        imp = setup.scenario.imprecision
        rows = observe_many(imp.model, setup.scenario.seed, round_, senders, receivers,
                            self.states[senders], kind=imp.kind, sizes=setup.sizes[senders],
                            anchor=setup.anchor, sigma=imp.sigma)
        self._pairs = {(j, i): rows[k] for k, (j, i) in enumerate(zip(senders, receivers,
                                                                      strict=True))}

    def _observed_by(self, round_: int, receiver: int) -> FloatArray:
        """What ``receiver`` observes of its neighbourhood this round (the engine's array)."""
        if receiver not in self._observed:
            setup = self.setup
            hood = setup.network.neighbours[receiver]
            rows = np.empty((len(hood), setup.scenario.dim))
            for k, j in enumerate(hood):
                if j == receiver:
                    rows[k] = self.states[receiver]
                elif j in setup.byzantine:
                    rows[k] = np.nan
                else:
                    if not setup.per_distance and self._pairs_round != round_:
                        self._observe_round(round_)
                    row = self._pairs.get((j, receiver))
                    rows[k] = row if row is not None else setup.observe(
                        round_, j, receiver, self.states[j], self.states[receiver])
            self._observed[receiver] = rows
        return self._observed[receiver]

    def outgoing(self, round_: int, receiver: int) -> Vector | None:
        setup = self.setup
        if receiver in setup.byzantine:
            return None  # Byzantine agents do not update; nothing to tell them
        ctx = AdversaryContext(
            round=round_, sender=self.agent, receiver=receiver, seed=setup.scenario.seed,
            states=self.states, initial_states=setup.x0, byzantine=setup.byzantine,
            neighbours=setup.network.neighbours[receiver], sizes=setup.sizes,
            kind=setup.scenario.imprecision.kind, observed=self._observed_by(round_, receiver),
            rule=setup.rule, alpha=setup.alpha(round_), per_distance=setup.per_distance)
        # a strategy that raises or returns garbage is a PluginError: the agent tells the
        # orchestrator (the run cannot be judged) and stops (agents.cli)
        # a value that is not finite is not sent (a receiver would drop it as malformed), as
        # the simulator drops it (cpih_net.sim.faultsim.delivered_values)
        value = delivered_value(setup.strategy, ctx, setup.scenario.adversary.strategy)
        if value is None:
            self.non_finite += 1
            return None
        return tuple(value.tolist())

    def update(self, round_: int, received: Mapping[int, Vector]) -> Update | None:
        return None
