"""The fault driver when it learns of several rounds at once.

The driver follows the rounds over Zenoh; while its session reconnects (a router restart) it
can miss openings and learn of a later round directly. A fault whose whole window passed
meanwhile is recorded as not applied, with the reason, instead of being made (and healed) at
once in rounds the schedule did not name; a fault still inside its window is made late. The
watcher is a stand-in here: this is the driver's bookkeeping, the real watcher is exercised
by the distributed tests.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from cpih_net.sim.faults import make_fault
from orchestrator.faults import FaultDriver
from orchestrator.history import JsonlWriter
from orchestrator.launcher import ProcessGroup


class _Watcher:
    """Reports the rounds 1, then 6 (rounds 2..5 unseen), then the release."""

    def __init__(self, seen: list[int]) -> None:
        self.seen = list(seen)
        self.lock = threading.Lock()

    def wait_beyond(self, round_: int, timeout: float) -> int:
        with self.lock:
            return self.seen.pop(0) if self.seen else round_


def test_a_window_that_passed_unseen_is_recorded_not_applied(tmp_path: Path) -> None:
    journal = JsonlWriter(tmp_path / "faults.jsonl")
    faults = [make_fault("link_down", targets=(1,), start=3, stop=5),   # 3..4: passed unseen
              make_fault("link_oneway", targets=(2,), start=4, stop=8),  # still on at 6: late
              make_fault("link_down", targets=(0,), start=7, stop=8)]    # ahead: on time
    group = ProcessGroup()

    def nothing(*_: object) -> None:
        raise AssertionError("no process is restarted here")

    driver = FaultDriver(faults, 10, group, _Watcher([1, 6, 7, 8, 11]), journal,  # type: ignore[arg-type]
                         restart_agent=nothing, restart_router=nothing,  # type: ignore[arg-type]
                         restart_orchestrator=nothing)  # type: ignore[arg-type]
    driver.run()
    journal.close()
    entries = [json.loads(line) for line in (tmp_path / "faults.jsonl").read_text().splitlines()]
    by_fault = [(e["kind"], e["round"], e["action"]) for e in entries]
    # without namespaces every kernel fault is a "skip" too: the details tell them apart
    missed = [e for e in entries if "had passed" in e["detail"]]
    assert [(e["kind"], e["round"]) for e in missed] == [("link_down", 3)]
    assert "rounds 3..4 had passed when the driver learned that round 6 began" in \
        missed[0]["detail"]
    assert ("link_down", 5, "heal") not in by_fault  # nothing to heal: it was never made
    made = [(e["kind"], e["round"]) for e in entries if "had passed" not in e["detail"]]
    assert ("link_oneway", 4) in made and ("link_down", 7) in made  # late, and on time
    assert driver.errors == []


def test_the_watcher_reads_the_rounds_from_the_history_too(tmp_path: Path, router: str) -> None:
    """The round watcher's second view, the orchestrator's history.jsonl (it does not depend
    on the router): what an earlier run left in the file, other runs' rounds and a line still
    being written are not taken; this run's recorded round ``r`` means round ``r + 1`` began."""
    from orchestrator.faults import RoundWatcher

    history = tmp_path / "history.jsonl"
    old = [{"type": "run", "run_id": "mine", "rounds": 9}] + [
        {"type": "round", "round": r} for r in range(1, 10)]
    history.write_text("".join(json.dumps(d) + "\n" for d in old))  # an earlier run, same id
    watcher = RoundWatcher(router, "mine", 99, history=history)  # 99: round 1 never by tokens
    try:
        assert watcher.wait_beyond(0, 0.2) == 0

        def append(*docs: dict[str, object], tail: str = "") -> None:
            with history.open("a") as fh:
                fh.write("".join(json.dumps(d) + "\n" for d in docs) + tail)

        append({"type": "run", "run_id": "mine", "rounds": 9},
               *({"type": "round", "round": r} for r in (1, 2, 3)))
        assert watcher.wait_beyond(0, 2.0) == 4
        append(tail='{"type": "round", "round": 7')  # still being written
        assert watcher.wait_beyond(4, 0.2) == 4
        append(tail="}\n")
        assert watcher.wait_beyond(4, 2.0) == 8
        append({"type": "resume", "at_round": 7}, {"type": "round", "round": 8},
               {"type": "run", "run_id": "another"}, {"type": "round", "round": 9})
        assert watcher.wait_beyond(8, 2.0) == 9  # the resumed run's 8; not the other's 9
        assert watcher.wait_beyond(9, 0.2) == 9
    finally:
        watcher.close()
