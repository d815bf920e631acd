"""Save, or compare against, the exact results of the shipped examples (issue 12's done-when).

    python bench/golden.py --save DIR     # with the code before a change
    python bench/golden.py --check DIR    # after it: every array and summary bit-identical

Cases: every ``examples/paper/*.toml`` (``simulate``), ``examples/faults/every-fault.toml``
(the fault-aware simulator, its events and counts), the two grids of
``examples/sweeps/paper-base.toml`` and the two small sweeps on seeds 0..1 (their records),
and a few drawn campaign scenarios (in-process, with random faults). Each case is stored as
``NAME.npz`` (states, empty, sent, snapshot values) and ``NAME.json`` (summary, records,
events); ``--check`` prints one line per case and exits 1 on any difference (an array a run keeps now
and did not before is noted, not a difference; a saved summary's scenario is read again with
the code at hand, so only a change of the scenario itself, not of how it is written, counts).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SWEEP_GRIDS = {
    "strategies": {"rule.name": ["cpih", "cpih_self", "centerpoint", "vaidya_garg", "wmsr",
                                 "mean"],
                   "adversary.strategy": ["static", "drift", "hull_escape", "equivocate",
                                          "collude", "mimic", "random"]},
    "delta": {"rule.name": ["cpih", "cpih_self", "centerpoint"],
              "imprecision.size": [0, 0.1, 0.25, 0.5, 1, 1.5, 2, 3]},
}


def _result_arrays(result: Any) -> dict[str, np.ndarray]:
    arrays = {"states": result.states, "empty": result.empty}
    if getattr(result, "sent", None) is not None:
        arrays["sent"] = result.sent
    snap = getattr(result, "snapshot", None)
    if snap is not None:
        arrays["snapshot_values"] = snap.values
        arrays["snapshot_true"] = snap.true_states
    return arrays


def _summary(result: Any) -> dict[str, Any]:
    summary = result.summary()
    summary.pop("elapsed_seconds", None)
    return summary


def cases(quick: bool = False) -> dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]]:
    """Every case's arrays and JSON-able data, computed with the code at hand."""
    from cpih_net.sim.engine import simulate
    from cpih_net.sim.scenario import load_scenario, scenario_to_dict
    from cpih_net.sim.sweep import expand_grid, run_point

    out: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]] = {}
    for path in sorted((ROOT / "examples/paper").glob("*.toml")):
        result = simulate(load_scenario(path))
        out[f"paper-{path.stem}"] = (_result_arrays(result), {"summary": _summary(result)})
    from cpih_net.sim.faultsim import simulate_faulty

    every = load_scenario(ROOT / "examples/faults/every-fault.toml")
    for seed in (every.seed, 0, 1, 2):
        from dataclasses import replace

        faulty = simulate_faulty(replace(every, seed=seed))
        out[f"every-fault-{seed}"] = (_result_arrays(faulty.result), {
            "summary": _summary(faulty.result), "events": list(faulty.events),
            "counts": dict(sorted(faulty.counts.items()))})
    sweeps = [("paper-base", name, grid, [0] if quick else [0, 1])
              for name, grid in SWEEP_GRIDS.items()]
    sweeps += [(stem, "seeds", {}, [0, 1]) for stem in ("evaluating", "far-outliers")]
    for stem, name, grid, seeds in sweeps:
        base = scenario_to_dict(load_scenario(ROOT / f"examples/sweeps/{stem}.toml"))
        rows = [run_point(base, p) for p in expand_grid(grid, seeds)]
        out[f"sweep-{stem}-{name}"] = ({}, {"records": rows})
    from orchestrator.campaign import draw_scenario, outcome_record, run_in_process

    for index in range(4 if quick else 12):
        scenario = draw_scenario(7, index, dimensions=(1, 2),
                                 strategies=("static", "drift", "static_far", "equivocate"))
        faulty = simulate_faulty(scenario)
        rec = outcome_record(run_in_process(index, scenario_to_dict(scenario)))
        out[f"campaign-7-{index}"] = (_result_arrays(faulty.result), {
            "summary": _summary(faulty.result), "events": list(faulty.events),
            "counts": dict(sorted(faulty.counts.items())), "outcome": rec})
    return out


def _canon(data: Any) -> str:
    return json.dumps(data, sort_keys=True, default=str)


def digest(arrays: dict[str, np.ndarray], data: dict[str, Any]) -> str:
    """One hash of a case (arrays bit for bit, data as canonical JSON)."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    h.update(_canon(data).encode())
    return h.hexdigest()


def _normalise(data: dict[str, Any]) -> None:
    """Read a saved summary's ``scenario`` again with the code at hand, so that a change of
    how a scenario is written out (not of the scenario) is no difference."""
    from cpih_net.sim.scenario import scenario_from_dict, scenario_to_dict

    summary = data.get("summary")
    if isinstance(summary, dict) and "scenario" in summary:
        summary["scenario"] = json.loads(_canon(
            scenario_to_dict(scenario_from_dict(summary["scenario"]))))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", type=Path, metavar="DIR")
    group.add_argument("--check", type=Path, metavar="DIR")
    parser.add_argument("--quick", action="store_true", help="fewer seeds and campaign runs")
    parser.add_argument("--ignore", action="append", default=[], metavar="KEY",
                        help="array or data key to leave out of the comparison (a deliberate "
                             "change), repeatable")
    args = parser.parse_args(argv)
    computed = cases(args.quick)
    if args.save:
        args.save.mkdir(parents=True, exist_ok=True)
        for name, (arrays, data) in computed.items():
            np.savez(args.save / f"{name}.npz", **arrays)
            (args.save / f"{name}.json").write_text(_canon(data), encoding="utf-8")
        print(f"saved {len(computed)} cases to {args.save}")
        return 0
    bad = 0
    for name, (arrays, data) in computed.items():
        ref_path = args.check / f"{name}.npz"
        if not ref_path.exists():
            print(f"{name:40s} (no reference)")
            continue
        with np.load(ref_path) as ref:
            ref_arrays = {k: ref[k] for k in ref.files}
        ref_data = json.loads((args.check / f"{name}.json").read_text(encoding="utf-8"))
        diffs: list[str] = []
        notes: list[str] = []
        _normalise(ref_data)
        for key in sorted(set(ref_arrays) | set(arrays)):
            if key in args.ignore:
                continue
            a, b = ref_arrays.get(key), arrays.get(key)
            if a is None and b is not None:
                notes.append(f"adds {key}")
            elif a is None or b is None:
                diffs.append(f"{key}: missing")
            elif a.shape != b.shape or a.dtype != b.dtype or a.tobytes() != b.tobytes():
                diffs.append(f"{key}: differs")
        mine = json.loads(_canon(data))
        for key in sorted(set(ref_data) | set(mine)):
            if key in args.ignore:
                continue
            if _canon(ref_data.get(key)) != _canon(mine.get(key)):
                diffs.append(f"{key}: differs")
        verdict = "identical" if not diffs else "; ".join(diffs)
        print(f"{name:40s} {verdict}{' (' + ', '.join(notes) + ')' if notes else ''}")
        bad += bool(diffs)
    print(f"{len(computed) - bad} of {len(computed)} cases identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
