"""The reports as a person sees them: the timeline's lanes, spans and marks (parsed from the
HTML), no raw Python value anywhere, hostile journal text escaped, and every report rendered
by headless Chromium (a screenshot of the right size that is not blank)."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest

from cpih_net.cli import main
from cpih_net.sim.faults import resolve_schedule
from cpih_net.sim.faultsim import simulate_faulty
from cpih_net.sim.results import write_outputs
from cpih_net.sim.scenario import load_scenario, scenario_from_dict
from orchestrator.campaign import run_campaign
from orchestrator.history import JsonlWriter
from orchestrator.launcher import python_command
from orchestrator.report import render_campaign_report, render_report, write_report
from tests.browser import Tree, dump_dom, not_blank, raw_values, screenshot

ROOT = Path(__file__).resolve().parents[2]
EVERY_FAULT = ROOT / "examples" / "faults" / "every-fault.toml"

SCENARIO: dict[str, Any] = {
    "rounds": 12, "agents": 6, "imprecision": {"size": 0.3},
    "adversary": {"count": 1, "strategy": "drift"},
    "checks": {"max_final_diameter": 50.0},
    "inject": {"faults": [
        {"kind": "crash", "targets": [1], "start": 3, "stop": 6},
        {"kind": "partition", "groups": [[0, 1]], "start": 7, "stop": 9},
        {"kind": "drop", "targets": [2, 4], "p": 0.5, "start": 2, "stop": 0},
        {"kind": "router_restart", "start": 10, "down_ms": 200},
    ]},
}


def sim_results(tmp_path: Path) -> Path:
    run = simulate_faulty(scenario_from_dict(SCENARIO))
    out = tmp_path / "run"
    write_outputs(run.result, out, plots=False)
    return out


def distributed_like(tmp_path: Path, hostile: str = "") -> Path:
    """A simulated run dressed as a distributed one: runtime fields, history and journal."""
    out = sim_results(tmp_path)
    summary = json.loads((out / "summary.json").read_text())
    summary["runtime"] = {"transport": "zenoh", "run_id": "r-1", "signing": "ed25519",
                          "lost_reports": [[4, 2]], "recovered_reports": [[6, 0], [6, 3]],
                          "down_agent_rounds": [[3, 1], [4, 1], [5, 1]],
                          "rejected_by_agents": {"0": {"round": 1, "signature": 2}},
                          "rejected_by_orchestrator": {"round": 1},
                          "round_seconds_median": 0.0141, "round_seconds_p95": 0.0185,
                          "round_seconds_max": 0.019,
                          "equivocation_evidence": [{"culprit": 5, "round": 2, "receiver": 0,
                                                     "reported_by": 0}]}
    (out / "summary.json").write_text(json.dumps(summary))
    rejected = {2: {"0": {"signature": 2}}, 3: {"0": {"signature": 2, "msgpack": 1}},
                5: {"0": {"round": 1}}}  # round 5: agent 0 restarted, its counts start over
    with JsonlWriter(out / "history.jsonl") as w:
        w.append({"type": "run", "run_id": "r-1", "agents": 6})
        for r in range(1, 13):
            w.append({"type": "round", "round": r, "states": [], "reported": [0, 2, 3, 4],
                      "missing": [2] if r == 4 else [], "down": [1] if 3 <= r <= 5 else [],
                      "recovered": [0, 3] if r == 6 else [], "empty": [],
                      "rejected": rejected.get(r, rejected[3] if r == 4 else
                                               rejected[5] if r > 5 else {}),
                      "rejected_by_orchestrator": {"round": 1} if r >= 8 else {}})
    with JsonlWriter(out / "faults.jsonl") as w:
        w.append({"type": "fault", "round": 3, "kind": "crash", "action": "inject",
                  "targets": [1], "detail": "SIGKILL" + hostile})
        w.append({"type": "fault", "round": 6, "kind": "crash", "action": "heal",
                  "targets": [1], "detail": "restarted with --rejoin"})
        w.append({"type": "fault", "round": 10, "kind": "router_restart", "action": "skip",
                  "targets": [], "detail": "no router to kill"})
        w.append({"type": "fault", "round": None, "kind": "drop", "action": "applied",
                  "targets": [2], "detail": "14 messages sent by agent 2"})
    return out


def lanes_and_spans(page: str) -> tuple[list[str], list[tuple[str, str, list[str]]]]:
    tree = Tree(page)
    lanes = [tree.elements[k].attrs["data-lane"] for k in tree.find("g", "lane")]
    spans = [(tree.elements[k].attrs["data-kind"], tree.elements[k].attrs["data-status"],
              [r.attrs["data-lane"] for r in tree.children(k, "rect")])
             for k in tree.find("g", "fault")]
    return lanes, spans


def test_timeline_has_one_lane_per_participant_and_one_span_per_fault(tmp_path: Path) -> None:
    page = render_report(sim_results(tmp_path))
    lanes, spans = lanes_and_spans(page)
    assert lanes == [f"agent-{i}" for i in range(6)] + ["router", "orchestrator"]
    assert [kind for kind, _, _ in spans] == ["crash", "partition", "drop", "router_restart"]
    assert spans[0][2] == ["agent-1"]
    assert spans[1][2] == [f"agent-{i}" for i in range(6)]  # a partition cuts every agent
    assert spans[2][2] == ["agent-2", "agent-4"]
    assert spans[3][2] == ["router"]
    # spans are as long as the fault: crash rounds 3-5 is three times the router's one round
    tree = Tree(page)
    widths = [float(tree.children(k, "rect")[0].attrs["width"]) for k in tree.find("g", "fault")]
    assert widths[0] + 2 == pytest.approx(3 * (widths[3] + 2))
    assert widths[2] + 2 == pytest.approx(11 * (widths[3] + 2))  # stop = 0: to the end


def test_the_every_fault_schedule_gets_a_span_per_fault(tmp_path: Path) -> None:
    scenario = load_scenario(EVERY_FAULT)
    run = simulate_faulty(scenario)
    write_outputs(run.result, tmp_path, plots=False)
    _, spans = lanes_and_spans(render_report(tmp_path))
    schedule = resolve_schedule(scenario.inject, seed=scenario.seed, agents=scenario.agents,
                                rounds=scenario.rounds)
    assert [k for k, _, _ in spans] == [f.kind for f in schedule] and len(spans) == 12


def test_marks_show_missing_recovered_down_and_rejected_per_round(tmp_path: Path) -> None:
    tree = Tree(render_report(distributed_like(tmp_path)))
    marks = [(e.attrs["data-mark"], e.attrs["data-lane"], int(e.attrs["data-round"]),
              e.attrs.get("data-reason", "")) for e in (tree.elements[k]
                                                         for k in tree.find("g", "mark"))]
    assert [m for m in marks if m[0] == "missing"] == [("missing", "agent-2", 4, "")]
    assert sorted(m[1:3] for m in marks if m[0] == "recovered") == [("agent-0", 6),
                                                                    ("agent-3", 6)]
    assert sorted(m[2] for m in marks if m[0] == "down") == [3, 4, 5]
    rejected = sorted((m[1], m[2], m[3]) for m in marks if m[0] == "rejected")
    assert rejected == [("agent-0", 2, "signature"), ("agent-0", 3, "msgpack"),
                        ("agent-0", 5, "round"), ("orchestrator", 8, "round")]
    titles = {m.text[0] for m in (tree.elements[k] for k in tree.find("title"))
              if m.parent is not None and tree.elements[m.parent].attrs.get("data-mark")}
    assert "round 2: agent 0 rejected 2 messages: signature" in titles
    evidence = tree.find("table", id="evidence")[0]
    cells = [e.text[0] for e in tree.elements if e.tag == "td" and e.text
             and tree.elements[tree.elements[e.parent or 0].parent or 0].parent == evidence]
    assert cells == ["agent 5", "2", "agent 0", "agent 0"]
    _, spans = lanes_and_spans(render_report(tmp_path / "run"))
    assert ("router_restart", "skipped", ["router"]) in spans


def test_no_raw_python_value_in_any_report(tmp_path: Path) -> None:
    pages = {"in-process": render_report(sim_results(tmp_path / "a")),
             "distributed": render_report(distributed_like(tmp_path / "b"))}
    for name, page in pages.items():
        text = Tree(page).text()
        assert raw_values(text) == [], name
    assert "agents 0–5 took part in every round, rounds 1–12 (but for the crashes" in \
        Tree(pages["in-process"]).text()
    text = Tree(pages["distributed"]).text()
    assert "0, 2–4" in text  # who reported, in the table of every round
    assert "Agents down: round 3: agent 1; round 4: agent 1; round 5: agent 1." in text
    assert "Recovered from the agents' caches: round 6: agents 0, 3." in text
    verdict = Tree(pages["in-process"])
    sentence = verdict.elements[verdict.find("p", id="verdict-sentence")[0]].text[0]
    assert re.match(r"(Pass|Fail) after 12 rounds: safety (held|was violated)", sentence)
    assert "the bound 50" in sentence


def test_a_violation_is_marked_on_the_timeline_and_in_the_sentence(tmp_path: Path) -> None:
    unsafe = {**SCENARIO, "rule": {"name": "mean"}, "imprecision": {"size": 1.0},
              "adversary": {"count": 1, "strategy": "static"}}
    run = simulate_faulty(scenario_from_dict(unsafe))
    assert not run.result.safety.held, "the negative control must violate safety"
    write_outputs(run.result, tmp_path, plots=False)
    tree = Tree(render_report(tmp_path))
    first = run.result.safety.first_violation_round
    assert [tree.elements[k].attrs["data-round"] for k in tree.find("g", "violation")] == [
        str(first)]
    sentence = tree.elements[tree.find("p", id="verdict-sentence")[0]].text[0]
    assert sentence.startswith(f"Fail after 12 rounds: safety was violated from round {first}:")
    assert raw_values(tree.text()) == []
    clean = Tree(render_report(sim_results(tmp_path / "ok")))
    assert clean.find("g", "violation") == []


def test_hostile_journal_text_is_escaped(tmp_path: Path) -> None:
    attack = '<script>document.title="owned"</script><img src="http://example.com/x.png">'
    page = render_report(distributed_like(tmp_path, hostile=attack))
    tree = Tree(page)
    assert len(tree.find("script")) == 1  # only the report's own
    assert all(e.attrs["src"].startswith("data:image/png;base64,")
               for e in tree.elements if e.tag == "img")
    assert "SIGKILL<script>" in tree.text()  # shown as text, in the fault's row


def test_a_damaged_summary_still_gives_a_report_or_a_clear_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = sim_results(tmp_path)
    summary = json.loads((out / "summary.json").read_text())
    summary["scenario"]["inject"] = {"faults": [{"kind": "meteor"}]}  # not a fault kind
    (out / "summary.json").write_text(json.dumps(summary))
    assert main(["report", str(out)]) == 0
    _, spans = lanes_and_spans((out / "report.html").read_text())
    assert spans == []
    (out / "summary.json").write_text("{not json")
    assert main(["report", str(out)]) == 2
    assert "cpih report: error:" in capsys.readouterr().err


#: the campaign's strategies without the one that evaluates the rule (slow, and not needed here)
FAST_STRATEGIES = ("static", "drift", "hull_escape", "equivocate", "collude", "mimic",
                   "random", "static_far")


def campaign_dir(tmp_path: Path) -> Path:
    out = tmp_path / "campaign"
    run_campaign(21, 3, jobs=1, out=out, progress=False, dimensions=(1, 2),
                 strategies=FAST_STRATEGIES)
    return out


def test_campaign_report_tables_and_reproducers(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = campaign_dir(tmp_path)
    doc = json.loads((out / "campaign.json").read_text())
    tree = Tree(render_campaign_report(out))
    assert raw_values(tree.text()) == []
    rules = {o["rule"] for o in doc["outcomes"]}
    rows = tree.find("tr")
    per_rule = tree.find("table", id="per-rule")[0]
    assert len([k for k in rows if tree.elements[k].parent is not None
                and tree.elements[tree.elements[k].parent].parent == per_rule]) == 1 + len(rules)
    failures = [o for o in doc["outcomes"] if o["safe"] is False]
    assert failures, "the campaign's seed was picked to have failures"
    commands = [c for c in tree.text().split("  ") if "cpih simulate" in c]
    text = tree.text()
    assert text.count("cpih simulate ") == len(failures)
    # the first reproducer command really reproduces the failure
    first = failures[0]
    command = re.search(r"cpih simulate (\S+) --out", text)
    assert command is not None and commands is not None
    code = main(["simulate", command.group(1), "--out", str(tmp_path / "again"), "--no-plots",
                 "--quiet"])
    again = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert code == 1 and again["safety"]["held"] is False
    assert again["safety"]["max_violation"] == pytest.approx(first["max_violation"])
    capsys.readouterr()


def test_cpih_report_rebuilds_run_campaign_and_sweep(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    run = distributed_like(tmp_path)
    assert main(["report", str(run)]) == 0 and (run / "report.html").is_file()
    camp = campaign_dir(tmp_path)
    assert main(["report", str(camp)]) == 0 and (camp / "report.html").is_file()
    table = tmp_path / "delta.csv"
    table.write_text((ROOT / "examples" / "sweeps" / "delta.csv").read_text())
    assert main(["report", str(table)]) == 0
    assert {p.name for p in (tmp_path / "delta-report").iterdir()} == {
        "lines-imprecision-size.png", "report.md", "report.html"}
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert main(["report", str(tmp_path / "delta-report")]) == 2  # no summary, no campaign
    err = capsys.readouterr().err
    assert "no such file or directory" in err and "neither a run directory" in err


def test_reports_render_in_headless_chromium(tmp_path: Path) -> None:
    run = write_report(distributed_like(tmp_path))
    dom = dump_dom(run)
    tree = Tree(dom)
    assert tree.elements[tree.find("div", id="verdict")[0]].attrs["data-verdict"] in (
        "pass", "fail")
    body = tree.elements[tree.find("body")[0]]
    assert body.attrs.get("data-figures-loaded") == "2", "figures did not decode"
    lanes, spans = lanes_and_spans(dom)
    assert len(lanes) == 8 and len(spans) == 4
    shot = screenshot(run, tmp_path / "run.png", 1280, 1600)
    not_blank(shot, 1280, 1600)
    # the campaign's and a sweep's reports load as well, and show their tables
    camp = campaign_dir(tmp_path)
    main(["report", str(camp)])
    assert Tree(dump_dom(camp / "report.html")).find("table", id="failures")
    table = tmp_path / "strategies.csv"
    table.write_text((ROOT / "examples" / "sweeps" / "strategies.csv").read_text())
    main(["report", str(table)])
    sweep = tmp_path / "strategies-report" / "report.html"
    assert len(Tree(dump_dom(sweep)).find("img")) == 1


@pytest.mark.slow
def test_the_campaign_and_sweep_reports_paint_in_headless_chromium(tmp_path: Path) -> None:
    """The pixels, not only the DOM (the default suite checks the run report's)."""
    camp = campaign_dir(tmp_path)
    main(["report", str(camp)])
    not_blank(screenshot(camp / "report.html", tmp_path / "camp.png", 1000, 900), 1000, 900,
              colour=False)
    table = tmp_path / "strategies.csv"
    table.write_text((ROOT / "examples" / "sweeps" / "strategies.csv").read_text())
    main(["report", str(table)])
    sweep = tmp_path / "strategies-report" / "report.html"
    not_blank(screenshot(sweep, tmp_path / "sweep.png", 1200, 900), 1200, 900)


@pytest.mark.slow
def test_every_fault_example_over_zenoh_shows_every_fault_on_the_timeline(
        tmp_path: Path) -> None:
    out = tmp_path / "ef"
    done = subprocess.run(python_command("-m", "cpih_net.cli", "run", str(EVERY_FAULT),
                                         "--out", str(out), "--quiet", "--report"),
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode in (0, 1), done.stderr[-800:]
    assert done.stdout.startswith("verdict: ") and raw_values(done.stdout) == []
    page = (out / "report.html").read_text()
    lanes, spans = lanes_and_spans(page)
    assert lanes == [f"agent-{i}" for i in range(6)] + ["router", "orchestrator"]
    assert len(spans) == 12
    assert dict((k, s) for k, s, _ in spans)["netem"] in ("skipped", "injected")
    assert raw_values(Tree(page).text()) == []
    tree = Tree(page)
    assert tree.find("g", "mark", data_mark="rejected"), "corrupt faults: rejections expected"
    not_blank(screenshot(out / "report.html", tmp_path / "ef.png", 1280, 1600), 1280, 1600)
