"""Subnet claims of the namespace networks: runs side by side (two checkouts, two test
sessions) never share addresses or namespace names, and a killed holder frees its claim."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys

import pytest

from orchestrator.netns import SUBNETS, claim_subnet

HOLD = ("import sys, time\nfrom orchestrator.netns import claim_subnet\n"
        "with claim_subnet(sys.argv[1]) as s:\n    print(s, flush=True)\n    time.sleep(600)\n")


def _claim_all(space: str, stack: contextlib.ExitStack) -> list[int]:
    """Claim until none is left; the subnets got."""
    got = []
    with pytest.raises(RuntimeError, match="in use"):
        while True:
            got.append(stack.enter_context(claim_subnet(space)))
    return got


def test_claims_held_together_are_distinct_and_free_again_afterwards() -> None:
    with claim_subnet("t-claims") as a, claim_subnet("t-claims") as b, \
            claim_subnet("t-claims") as c:
        assert len({a, b, c}) == 3 and all(20 <= s < 20 + SUBNETS for s in (a, b, c))
    with claim_subnet("t-claims") as again:  # released: the first choice is free again
        assert again == a


def test_a_claim_of_another_process_is_respected_until_it_is_killed() -> None:
    holder = subprocess.Popen([sys.executable, "-c", HOLD, "t-killed"], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout is not None
        theirs = int(holder.stdout.readline())
        with contextlib.ExitStack() as stack:  # every other subnet, never theirs
            ours = _claim_all("t-killed", stack)
        assert len(ours) == SUBNETS - 1 and theirs not in ours
        holder.send_signal(signal.SIGKILL)
        holder.wait(30)
        with contextlib.ExitStack() as stack:  # the kernel dropped the dead holder's lock
            assert sorted(_claim_all("t-killed", stack)) == list(range(20, 20 + SUBNETS))
    finally:
        holder.kill()
        holder.wait(30)
