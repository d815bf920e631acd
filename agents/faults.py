"""An agent process under fault injection: slowness, down rounds, checkpoints, and rejoining.

* :class:`FaultAwareBehaviour` wraps a behaviour: it sleeps before sending in rounds where the
  scenario makes this agent ``slow``, and after every update it writes a checkpoint
  (:class:`agents.recovery.Checkpoint`: the round, the state and the rule's memory). In a
  round where the scenario takes this agent down (``crash``, ``pause``) it sends nothing and
  keeps its state and memory, as the simulator's down agent: the driver's signal comes
  when the round begins, and a process a little faster than the signal must not deliver what
  the simulator says it never sent. The runtime reads :meth:`FaultAwareBehaviour.is_down`
  too: it collects nothing in a down round, and after one it asks which round is open, so a
  process woken from a pause joins the open round at once (the round its pause ends in).
* A restarted agent asks the orchestrator's control cache for its latest signed ``open``
  (:func:`cpih_net.net.control.latest_open`), so it knows the round the others are in and
  joins that round (``AgentPlan.first_round``), reporting the rounds it missed with the
  state it had.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping, Sequence

from agents.recovery import Checkpoint
from agents.runtime import Behaviour, Update
from cpih_net.sim.faults import FaultSpec, down_agents, link_fate, slow_delay

__all__ = ["FaultAwareBehaviour"]

Vector = tuple[float, ...]


class FaultAwareBehaviour:
    """A behaviour with the scenario's ``slow`` faults applied and a checkpoint per round.

    Parameters
    ----------
    inner : Behaviour
        The real behaviour.
    agent : int
    faults : sequence of FaultSpec
        The resolved faults of the run.
    checkpoint : Checkpoint or None
    """

    def __init__(self, inner: Behaviour, agent: int, faults: Sequence[FaultSpec],
                 checkpoint: Checkpoint | None, *, seed: int = 0) -> None:
        self.inner = inner
        self.agent = agent
        self.faults = tuple(faults)
        self.checkpoint = checkpoint
        self.seed = seed
        self._outage = frozenset(s.start for s in self.faults if s.loses_round)

    @property
    def outgoing_ahead(self) -> bool:
        """As the inner behaviour (slowness delays sending, not what is sent)."""
        return bool(getattr(self.inner, "outgoing_ahead", False))

    async def prepare(self, round_: int) -> None:
        """Sleep if this agent is ``slow`` in ``round_``, then the inner ``prepare``."""
        delay = slow_delay(self.faults, round_, self.agent)
        if delay > 0:
            await asyncio.sleep(delay)
        await self.inner.prepare(round_)

    def is_down(self, round_: int) -> bool:
        """Whether the scenario takes this agent down in ``round_``."""
        return self.agent in down_agents(self.faults, round_)

    def unheard(self, round_: int, senders: Sequence[int]) -> frozenset[int]:
        """The ``senders`` whose round-``round_`` message the scenario says this agent does
        not hear, as the simulator's mask (:meth:`cpih_net.sim.faultsim.RoundFaults.heard`):
        every one in a round the router restarts in, the agents down in the round, and those
        whose message a link fault drops, corrupts or holds back (kernel-made cuts included).

        The runtime neither waits for them nor takes their message if it came after all (a
        kernel cut made after the round began, a corruption an unsigned run cannot see, a
        message of a router-restart round that was recovered): which values a round's update
        sees is the scenario's data, the same on every path.
        """
        if not self.faults:
            return frozenset()
        others = [j for j in senders if j != self.agent]
        if round_ in self._outage:
            return frozenset(others)
        down = down_agents(self.faults, round_)
        return frozenset(j for j in others if j in down or not link_fate(
            self.faults, self.seed, round_, j, self.agent).delivered_in_round)

    def outgoing(self, round_: int, receiver: int) -> Sequence[float] | None:
        """The inner behaviour's value (link faults act on the publisher, not here); none in
        a round this agent is down."""
        if self.is_down(round_):
            return None
        return self.inner.outgoing(round_, receiver)

    def outgoing_many(self, round_: int,
                      receivers: Sequence[int]) -> Mapping[int, Sequence[float] | None]:
        """The inner behaviour's values for several receivers (its ``outgoing_many`` if any)."""
        if self.is_down(round_):
            return dict.fromkeys(receivers)
        many = getattr(self.inner, "outgoing_many", None)
        if many is not None:
            return dict(many(round_, receivers))
        return {k: self.inner.outgoing(round_, k) for k in receivers}

    def update(self, round_: int, received: Mapping[int, Vector]) -> Update | None:
        """The inner update, then the checkpoint of the new state (before it is reported).

        In a round this agent is down it does not update at all, as the simulator's down
        agent: its state (and the rule's memory) stay what they were, reported as not empty
        (what a rejoining or woken agent reports for the rounds it missed, docs/protocol.md
        section 10). A behaviour without a ``state`` (a Byzantine one) updates as having heard
        nobody.
        """
        state = getattr(self.inner, "state", None)
        if self.is_down(round_) and state is not None:
            update: Update | None = Update(tuple(float(x) for x in state), False)
        else:
            update = self.inner.update(round_, {} if self.is_down(round_) else received)
        if update is not None and self.checkpoint is not None:
            self.checkpoint.write(round_, update.state, getattr(self.inner, "memory", None))
        return update
