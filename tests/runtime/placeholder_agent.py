"""A test-only agent process: the real runtime with a trivial update (the mean of what it heard).

Usage: ``python placeholder_agent.py ENDPOINT RUN_ID AGENT N_AGENTS ROUNDS KEYS_DIR|none``.
Byzantine-free, complete graph, 1-D, initial state = the agent id. Exists so the runtime can be
tested without the simulator; it is never shipped.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Mapping

from agents.runtime import AgentPlan, Update, run_agent
from cpih_net.net.config import SessionSettings, open_session
from cpih_net.wire.signing import KeyRing, Signer


class MeanBehaviour:
    def __init__(self, agent: int) -> None:
        self.agent = agent
        self.state = (float(agent),)

    async def prepare(self, round_: int) -> None:
        return None

    def outgoing(self, round_: int, receiver: int) -> tuple[float, ...]:
        return self.state

    def update(self, round_: int, received: Mapping[int, tuple[float, ...]]) -> Update:
        values = [self.state[0], *(v[0] for v in received.values())]
        self.state = (sum(values) / len(values),)
        return Update(self.state)


def main() -> int:
    endpoint, run_id, agent, n, rounds, keys = sys.argv[1:7]
    me, n_agents = int(agent), int(n)
    others = tuple(j for j in range(n_agents) if j != me)
    signed = keys != "none"
    plan = AgentPlan(run_id, me, n_agents, 1, int(rounds), others, others,
                     round_timeout=20, barrier_timeout=20, join_timeout=60,
                     policy="ed25519" if signed else "none")
    signer = Signer.load(keys, me) if signed else None
    keyring = KeyRing.load(keys) if signed else None
    session = open_session(SessionSettings(connect=(endpoint,)))
    try:
        stats = asyncio.run(run_agent(session, plan, MeanBehaviour(me), signer=signer,
                                      keyring=keyring))
    finally:
        session.close()
    print(f"DONE {stats.rounds_done} {sum(stats.silent.values())} {dict(stats.rejected)}",
          file=sys.stderr, flush=True)
    return 0 if stats.rounds_done == plan.rounds and not stats.silent else 1


if __name__ == "__main__":
    sys.exit(main())
