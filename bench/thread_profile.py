"""Where an agent's and the orchestrator's CPU goes, in thread CPU time (issue 13, session 11).

Runs ``bench/runtime.py`` once (default: 20 agents, 100 rounds, mode ``floor``) with
``bench/thread_profile/sitecustomize.py`` first on every process's ``PYTHONPATH``: the
runtime's functions get ``time.thread_time`` timers, and every agent and the orchestrator
write their CPU per round between rounds 20 and 80. Printed: per role, each timed function's
inclusive milliseconds and calls per round (mean over the processes of the role; ``@z``: on a
Zenoh callback thread), the main thread's total and the whole process's. The timers add 15-30 %
to what they time: compare trees with ``bench/runtime.py``'s ``cpu_ms``, and use this for the
split. Usage::

    python bench/thread_profile.py [--agents 20] [--rounds 100] [--mode floor]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def summary(out: Path) -> str:
    roles: dict[str, list[dict[str, list[float]]]] = {"agent": [], "orchestrator": []}
    for path in sorted(out.glob("*.json")):
        data = json.loads(path.read_text())
        role = "orchestrator" if "orchestrate" in data["argv"] else "agent"
        roles[role].append(data["per_round"])
    lines = []
    for role, group in roles.items():
        if not group:
            continue
        lines.append(f"{role} x{len(group)}: ms per round (mean), calls per round")
        keys = {k for g in group for k in g}

        def mean(key: str, col: int, group: list[dict[str, list[float]]] = group) -> float:
            return statistics.mean(g.get(key, [0.0, 0.0])[col] for g in group)

        for key in sorted(keys, key=lambda k: -mean(k, 0)):
            lines.append(f"  {key:40s} {mean(key, 0):7.3f} {mean(key, 1):7.1f}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=100)
    parser.add_argument("--mode", default="floor", choices=["floor", "cpih"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tree = str(HERE.parent)
        env = {**os.environ, "CPIH_PROF": tmp,
               "CPIH_PROF_LO": str(max(1, args.rounds // 5)),
               "CPIH_PROF_HI": str(max(2, args.rounds - args.rounds // 5)),
               "PYTHONPATH": os.pathsep.join(
                   [str(HERE / "thread_profile"), tree, os.environ.get("PYTHONPATH", "")])}
        done = subprocess.run([sys.executable, str(HERE / "runtime.py"), "--sizes",
                               str(args.agents), "--rounds", str(args.rounds), "--modes",
                               args.mode], env=env, capture_output=True, text=True, check=False)
        print(done.stdout.splitlines()[0] if done.stdout else done.stderr[-2000:])
        print(summary(Path(tmp)))


if __name__ == "__main__":
    main()
