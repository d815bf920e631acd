"""Campaign runs' outcome records and state hashes, from whichever cpih-net ``PYTHONPATH`` gives:
two checkouts' outputs compared byte for byte (a change that must keep every bit).

::

    PYTHONPATH=/path/to/old python bench/outcomes_3d.py 2026 0 40 old.jsonl
    PYTHONPATH=.            python bench/outcomes_3d.py 2026 0 40 new.jsonl
    cmp old.jsonl new.jsonl

writes, for the first ``COUNT`` runs from index ``START`` of campaign ``SEED`` with d = 3 and no
attacker that evaluates the receiver's rule (those take minutes), one line each: the run's
record (:func:`orchestrator.campaign.outcome_record`) and the SHA-256 of its states.
"""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np


def main(argv: list[str]) -> int:
    import cpih_net
    from cpih_net.sim.faultsim import simulate_faulty
    from orchestrator.campaign import (
        EVALUATING_STRATEGIES,
        draw_scenario,
        outcome_record,
        run_in_process,
        scenario_to_dict,
    )

    seed, start, count, out = int(argv[0]), int(argv[1]), int(argv[2]), argv[3]
    print(f"cpih_net from {cpih_net.__file__}", file=sys.stderr)
    done = 0
    with open(out, "w", encoding="utf-8") as fh:
        index = start
        while done < count:
            s = draw_scenario(seed, index)
            index += 1
            if s.dim != 3 or (s.adversary.count and s.adversary.strategy in EVALUATING_STRATEGIES):
                continue
            rec = outcome_record(run_in_process(index - 1, scenario_to_dict(s)))
            with np.errstate(over="ignore", invalid="ignore"):
                states = simulate_faulty(s).result.states
            digest = hashlib.sha256(np.ascontiguousarray(states).tobytes()).hexdigest()
            fh.write(json.dumps({"record": rec, "states": digest}, sort_keys=True,
                                default=str) + "\n")
            done += 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
