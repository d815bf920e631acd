"""Campaigns at scale: what they draw, resuming after a kill, a reproducer for every failure,
and the report's new tables (checked in headless Chromium)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from cpih_net.sim.adversaries import STRATEGIES as STRATEGY_REGISTRY
from cpih_net.sim.faults import FAULT_KINDS, OS_LINK_KINDS, link_fate, make_fault, resolve_schedule
from cpih_net.sim.rules import RULES
from orchestrator.campaign import CPIH_RULES, draw_scenario, run_campaign
from orchestrator.report import render_campaign_report, write_campaign_report
from tests.browser import Tree, chromium, dump_dom

ROOT = Path(__file__).resolve().parents[2]


def _labels(seed: int, count: int) -> dict[str, set[Any]]:
    seen: dict[str, set[Any]] = {k: set() for k in ("dim", "kind", "rule", "strategy",
                                                    "fault")}
    far = 0.0
    for i in range(count):
        s = draw_scenario(seed, i)
        seen["dim"].add(s.dim)
        seen["kind"].add(s.imprecision.kind)
        seen["rule"].add(s.rule.name)
        seen["strategy"].add(s.adversary.strategy)
        if "point" in s.adversary.params:
            far = max(far, max(abs(v) for v in s.adversary.params["point"]))
        for f in resolve_schedule(s.inject, seed=s.seed, agents=s.agents, rounds=s.rounds):
            seen["fault"].add(f.kind)
    seen["far"] = {far}
    return seen


def test_the_campaign_draws_every_dimension_rule_strategy_and_fault_kind() -> None:
    seen = _labels(15, 600)
    assert seen["dim"] == {1, 2, 3}
    assert seen["kind"] == {"box", "ball"}
    assert seen["rule"] == set(RULES) | {"cpih_memory"}
    assert seen["strategy"] >= set(STRATEGY_REGISTRY)  # omniscient (evaluates the rule) too
    assert seen["fault"] == set(FAULT_KINDS)
    assert max(seen["far"]) > 1e200  # the static outliers reach far-out magnitudes


def test_os_link_faults_in_the_simulator_and_never_in_the_agents() -> None:
    down = make_fault("link_down", targets=(1,), start=2, stop=4)
    oneway = make_fault("link_oneway", targets=(2,), start=2, stop=4)
    faults = (down, oneway)
    assert link_fate(faults, 0, 2, 1, 0).dropped and link_fate(faults, 0, 3, 0, 1).dropped
    assert link_fate(faults, 0, 2, 2, 0).dropped  # what 2 sends is cut ...
    assert not link_fate(faults, 0, 2, 0, 2).dropped  # ... what it is sent is not
    assert not link_fate(faults, 0, 4, 1, 0).dropped  # healed at stop
    assert all(link_fate(faults, 0, 2, i, j, os_level=False).clean
               for i in range(3) for j in range(3) if i != j)  # the kernel's, not the agents'
    with pytest.raises(ValueError, match="targets"):
        make_fault("link_down", start=1)
    assert set(OS_LINK_KINDS) <= set(FAULT_KINDS)


def _comparable(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k not in ("seconds", "resumed_runs", "reproducers")}


def _campaign(out: Path, *extra: str) -> subprocess.Popen[bytes]:
    # Strategies that do not evaluate the receiver's rule: resuming does not depend on them, and
    # ten such runs take a second or two where the built-ins' evaluating ones take many.
    cheap = ("--strategy", "static_far", "--strategy", "equivocate", "--strategy", "hull_escape")
    return subprocess.Popen([sys.executable, "-m", "cpih_net.cli", "campaign", "--runs", "10",
                             "--seed", "4", "--dim", "1", "--jobs", "1", "--quiet", *cheap,
                             "--out", str(out), *extra], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_a_campaign_killed_midway_resumes_to_the_same_verdicts(tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    assert _campaign(whole).wait(600) in (0, 1)
    part = tmp_path / "part"
    proc = _campaign(part)
    results = part / "results.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and len(results.read_text().splitlines()) >= 5:
            break
        time.sleep(0.05)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)  # mid-way: no chance to clean up
    proc.wait(30)
    with results.open("a") as fh:
        fh.write('{"index": 9, "transp')  # a torn last line, as a kill mid-write leaves
    done_before = len(results.read_text().splitlines()) - 2
    assert 4 <= done_before < 10 or proc.returncode in (0, 1)
    assert _campaign(part, "--resume").wait(600) in (0, 1)
    a = json.loads((whole / "campaign.json").read_text())
    b = json.loads((part / "campaign.json").read_text())
    assert b["complete"] and b["resumed_runs"] >= 1
    assert _comparable(a) == _comparable(b)
    indices = [json.loads(line)["index"] for line in results.read_text().splitlines()[1:]]
    assert sorted(indices) == list(range(10))  # each run once, the torn line dropped


def test_resume_refuses_another_campaigns_results(tmp_path: Path) -> None:
    run_campaign(2, 1, jobs=1, out=tmp_path, progress=False, dimensions=(1,))
    done = subprocess.run([sys.executable, "-m", "cpih_net.cli", "campaign", "--runs", "2",
                           "--seed", "2", "--dim", "1", "--quiet", "--out", str(tmp_path),
                           "--resume"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "another campaign" in done.stderr


def test_every_failed_run_gets_a_reproducer_and_the_report_shows_the_new_tables(
        tmp_path: Path) -> None:
    strategies = ("tests.sim.failing_strategies:Boom", "static_far", "omniscient")
    report = run_campaign(12, 5, jobs=1, out=tmp_path, progress=False, strategies=strategies,
                          dimensions=(1, 2))
    failed = [o for o in report.outcomes if o.failed]
    assert failed, "the Boom strategy raises in every run that has a Byzantine agent"
    for o in failed:
        repro = tmp_path / f"repro-{o.index}.toml"
        assert repro.is_file() and "could not be judged" in repro.read_text().splitlines()[0]
    assert not report.cpih_violations
    doc = json.loads((tmp_path / "campaign.json").read_text())
    assert set(doc["per_dimension"]) <= {"1", "2"} and doc["per_strategy"]
    html = render_campaign_report(tmp_path)
    for table_id in ("per-dimension", "per-imprecision", "per-strategy", "per-fault-kind",
                     "per-rule", "per-fault", "failures"):
        assert f'id="{table_id}"' in html
    assert 'id="bound"' in html and "ceil(n / (d + 1)) - 1" in html
    for o in failed:
        assert f"repro-{o.index}.toml" in html  # its reproducer command is listed


def test_campaign_report_with_os_faults_in_chromium(tmp_path: Path) -> None:
    """The report of a campaign whose distributed runs had kernel link faults: the fault table
    marks them (OS), the note says where they came from, and Chromium renders the tables."""
    browser = chromium()
    run_campaign(6, 5, jobs=1, out=tmp_path, progress=False, dimensions=(1,))
    doc = json.loads((tmp_path / "campaign.json").read_text())
    # the distributed part as `cpih campaign --netns` records it (a fixed, hand-made outcome)
    doc["outcomes"].append({"index": 6, "transport": "zenoh", "rule": "cpih",
                            "within_bound": True, "safe": True, "verdict": "pass",
                            "faults": ["link_down", "link_oneway"], "max_violation": 0.0,
                            "detail": "exit 0, lost 0", "failed": False, "dim": 2,
                            "imprecision": "box", "strategy": "drift", "lost_reports": 0})
    doc["per_fault_kind"]["link_down"] = {"runs": 1, "safe": 1, "cpih_within_bound": 1,
                                          "cpih_safe_within_bound": 1, "cpih_violations": 0}
    doc.update(distributed=1, netns=True, lost_reports=0,
               netem="tc netem unavailable: Error: Specified qdisc kind is unknown.")
    (tmp_path / "campaign.json").write_text(json.dumps(doc))
    page = write_campaign_report(tmp_path)
    assert browser
    tree = Tree(dump_dom(page))
    text = tree.text()
    assert "link down (OS)" in text
    assert "network namespaces" in text and "Reports lost: 0" in text
    assert "tc netem unavailable" in text
    for table_id in ("per-dimension", "per-strategy", "per-fault-kind"):
        assert tree.find("table", id=table_id), table_id


def test_a_state_pushed_past_the_float_range_is_judged_not_a_traceback(tmp_path: Path) -> None:
    """Found by campaign seed 16 (run 25 over Zenoh): a `mean` run against a static outlier at
    1e300 overflowed to inf, and writing summary.json raised (the orchestrator died, the run
    could not be judged). Now the run is judged unsafe and the distance is written as "inf"."""
    scenario = tmp_path / "far.toml"
    scenario.write_text('name = "far"\nseed = 1\nrounds = 4\nagents = 5\ndim = 2\n'
                        '[rule]\nname = "mean"\n[adversary]\ncount = 1\nstrategy = "static"\n'
                        'params = {point = [1e300, -1e300]}\n')
    done = subprocess.run([sys.executable, "-m", "cpih_net.cli", "simulate", str(scenario),
                           "--out", str(tmp_path / "out")], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 1, done.stderr[-1500:]
    assert "Traceback" not in done.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["safety"]["held"] is False and summary["safety"]["max_violation"] == "inf"


UNJUDGED_2026 = json.loads((ROOT / "tests" / "faults" / "data" /
                            "campaign-2026-unjudged.json").read_text())


@pytest.mark.parametrize("index", [
    pytest.param(274, id="274-vaidya_garg-chebyshev"),
    pytest.param(552, id="552-vaidya_garg-chebyshev", marks=pytest.mark.slow),
    pytest.param(1541, id="1541-cpih_memory-affine-hull", marks=pytest.mark.slow),
    # session 7: qhull refused a halfspace intersection (a wide facet) in 3-D centerpoint
    pytest.param(9459, id="9459-centerpoint-qhull-wide-facet"),
    pytest.param(8357, id="8357-cpih_self-qhull-wide-facet"),
])
def test_the_runs_campaign_2026_could_not_judge_are_judged(index: int) -> None:
    """Campaign seed 2026 (session 6) could not judge three 3-D runs: HiGHS failed with a status
    other than 4 (15 on the Chebyshev LP of far-apart offsets, 0 "Not Set" on the affine-hull LP
    of a flat region) and the geometry raised out of the attacker's evaluation; session 7's
    resumed campaign one more (qhull's wide-facet check, run 9459). The scenarios are kept as
    drawn then (the draw may change; these may not)."""
    from orchestrator.campaign import run_in_process

    outcome = run_in_process(index, UNJUDGED_2026[str(index)])
    assert not outcome.failed, outcome.detail
    assert outcome.safe is not None
    if outcome.rule == "cpih_memory":  # a rule that promises safety: it must keep it
        assert outcome.within_bound and outcome.safe
    if outcome.rule in CPIH_RULES and outcome.within_bound:
        assert outcome.safe


def test_a_campaign_runs_its_cheapest_runs_first_and_finds_the_same(tmp_path: Path) -> None:
    """Session 7: a few 3-D runs with the attackers that evaluate the receiver's rule take
    tens of minutes each (campaign 2026 runs 220, 1551); run in index order they held a
    one-core campaign for an hour. The runs now go cheapest first (``expected_cost``), so an
    interrupted campaign has judged what it could; what each run finds is keyed by its index."""
    from collections.abc import Callable, Iterator, Sequence

    from cpih_net.sim.executor import Executor, RunFailure, run_chunk
    from orchestrator.campaign import expected_cost, outcome_record

    class Recording(Executor):
        description = "recording"

        def __init__(self) -> None:
            self.order: list[int] = []

        def map_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]
                          ) -> Iterator[tuple[int, Any | RunFailure]]:
            for k, item in enumerate(items):
                self.order.append(item[0])
                yield from run_chunk(fn, [(k, item)])

    strategies = ("static", "drift", "equivocate")
    runs = 10
    recording = Recording()
    report = run_campaign(runs, 2026, strategies=strategies, executor=recording,
                          out=tmp_path / "a", progress=False, dimensions=(1, 2))
    costs = {i: expected_cost(draw_scenario(2026, i, strategies=strategies, dimensions=(1, 2)))
             for i in range(runs)}
    assert recording.order == sorted(range(runs), key=lambda i: (costs[i], i))
    assert recording.order != list(range(runs))  # the draw does reorder them
    assert [o.index for o in report.outcomes] == list(range(runs))
    in_order = run_campaign(runs, 2026, strategies=strategies, jobs=1, out=tmp_path / "b",
                            progress=False, dimensions=(1, 2))
    strip = lambda o: {k: v for k, v in outcome_record(o).items() if k != "elapsed"}  # noqa: E731
    assert [strip(o) for o in report.outcomes] == [strip(o) for o in in_order.outcomes]


def test_a_campaign_with_a_run_that_never_ends_finishes_and_says_so(tmp_path: Path) -> None:
    """A strategy plug-in that spins without end (``tests.cluster.plugins:Spin``, drawn in runs
    0 and 2 of campaign 4's first six with these strategies) would stall its worker, and the
    campaign, for ever. With ``--run-deadline 1`` both are stopped after a CPU second, recorded
    as not judged (reason ``deadline``), the four others are judged exactly as alone in this
    process, and the exit code is 2 (runs not judged, no violation). ``--resume`` with the same
    budget keeps the two as they are."""
    from orchestrator.campaign import (
        _judges_again,
        outcome_record,
        run_in_process,
        scenario_to_dict,
    )

    strategies = ("tests.cluster.plugins:Spin", "static_far", "equivocate")
    command = [sys.executable, "-m", "cpih_net.cli", "campaign", "--runs", "6", "--seed", "4",
               "--dim", "1", "--jobs", "2", "--quiet", "--run-deadline", "1", "--out",
               str(tmp_path), *[a for s in strategies for a in ("--strategy", s)]]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "2 runs stopped at their deadline" in done.stderr
    lines = (tmp_path / "results.jsonl").read_text().splitlines()[1:]
    records = {rec["index"]: rec for rec in map(json.loads, lines)}
    assert sorted(records) == list(range(6))
    stopped = sorted(i for i, rec in records.items() if rec.get("reason") == "deadline")
    assert stopped == [0, 2]
    for i in stopped:
        rec = records[i]
        assert rec["failed"] and rec["safe"] is None and rec["deadline"] == 1.0
        assert rec["strategy"] == "tests.cluster.plugins:Spin"
    for i in set(range(6)) - set(stopped):
        scenario = draw_scenario(4, i, strategies=strategies, dimensions=(1,))
        alone = outcome_record(run_in_process(i, scenario_to_dict(scenario)))
        assert records[i] == alone  # the same record, key for key, without a deadline
    doc = json.loads((tmp_path / "campaign.json").read_text())
    assert doc["deadline_runs"] == 2 and doc["failed_runs"] == 2 and doc["run_deadline"] == 1
    assert "2 runs stopped at their deadline" in render_campaign_report(tmp_path)
    again = run_campaign(6, 4, jobs=2, out=tmp_path, progress=False, strategies=strategies,
                         dimensions=(1,), resume=True, run_deadline=1.0)
    assert len(again.deadline_runs) == 2  # kept: nothing was run again
    assert json.loads((tmp_path / "campaign.json").read_text())["resumed_runs"] == 6
    assert not _judges_again(records[0], 1.0)  # the same budget would stop it again
    assert _judges_again(records[0], 2.0) and _judges_again(records[0], None)
    assert not _judges_again(records[1], None)  # a judged run is never redone
