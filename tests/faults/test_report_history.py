"""The history files survive crashes; the HTML report is self-contained and shows the run in a
real browser (headless Chromium, Debian's ``chromium`` package)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import pytest

from cpih_net.sim.faultsim import simulate_faulty
from cpih_net.sim.results import write_outputs
from cpih_net.sim.scenario import scenario_from_dict
from orchestrator.history import JsonlWriter, read_history
from orchestrator.report import render_report, write_report


def test_history_is_append_only_and_survives_a_torn_last_line(tmp_path: Path) -> None:
    with JsonlWriter(tmp_path / "history.jsonl") as w:
        w.append({"type": "run", "run_id": "r"})
        w.append({"type": "round", "round": 1, "states": [[0.0]]})
    with (tmp_path / "history.jsonl").open("ab") as fh:
        fh.write(b'{"type": "round", "round": 2, "sta')  # the crash cut this record
    with JsonlWriter(tmp_path / "history.jsonl") as w:  # the restarted writer appends
        w.append({"type": "resume", "at_round": 1})
        w.append({"type": "round", "round": 2, "states": [[1.0]]})
    h = read_history(tmp_path)
    assert h.header == {"type": "run", "run_id": "r"}
    assert sorted(h.rounds) == [1, 2] and h.rounds[2]["states"] == [[1.0]]
    assert h.resumes == [1] and h.bad_lines == [3] and h.contiguous()


def _sim_results(tmp_path: Path) -> Path:
    s = scenario_from_dict({"rounds": 12, "agents": 6, "imprecision": {"size": 0.3},
                            "adversary": {"count": 1, "strategy": "drift"},
                            "checks": {"max_final_diameter": 50.0},
                            "inject": {"faults": [{"kind": "crash", "targets": [1],
                                                   "start": 3, "stop": 6}]}})
    run = simulate_faulty(s)
    out = tmp_path / "run"
    write_outputs(run.result, out, plots=False)
    with JsonlWriter(out / "faults.jsonl") as w:
        for event in run.events[:3]:
            w.append({"type": "fault", "round": event["round"], "kind": event["kind"],
                      "action": "inject", "targets": event["down"], "detail": event["fault"]})
    return out


class _Collect(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.srcs: list[str] = []
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        d = dict(attrs)
        if d.get("src"):
            self.srcs.append(str(d["src"]))
        if tag == "link" and d.get("href"):
            self.links.append(str(d["href"]))


def test_report_is_self_contained(tmp_path: Path) -> None:
    text = render_report(_sim_results(tmp_path))
    parser = _Collect()
    parser.feed(text)
    assert parser.srcs and all(s.startswith("data:image/png;base64,") for s in parser.srcs)
    assert not parser.links
    assert 'data-verdict="pass"' in text
    assert text.count("<tr>") >= 12  # timeline rows, one per round at least


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run"]


def _chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        exe = shutil.which(name)
        if exe:
            return exe
    pytest.skip("chromium is not installed (Debian: apt-get install -y chromium)")


def test_report_renders_in_headless_chromium(tmp_path: Path) -> None:
    exe = _chromium()
    report = write_report(_sim_results(tmp_path))
    profile = tempfile.mkdtemp(prefix="cpih-chromium-")
    try:
        done = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                               "--dump-dom", report.as_uri()],
                              capture_output=True, text=True, timeout=120, check=False)
        shot = tmp_path / "shot.png"
        subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                        f"--screenshot={shot}", "--window-size=1200,2400", report.as_uri()],
                       capture_output=True, timeout=120, check=False)
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    dom = done.stdout
    assert done.returncode == 0, done.stderr[-500:]
    # what the browser shows: the verdict, the faults, every round, every figure decoded
    assert re.search(r'<div id="verdict"[^>]*>pass</div>', dom)
    assert re.search(r'<body[^>]*data-figures-loaded="3"', dom), "figures did not decode"
    faults = re.search(r'<table id="faults">.*?</table>', dom, re.S)
    assert faults and faults.group(0).count("<tr>") == 1 + 3 and "crash" in faults.group(0)
    timeline = re.search(r'<table id="timeline">.*?</table>', dom, re.S)
    assert timeline and timeline.group(0).count("<tr>") == 1 + 12
    assert shot.is_file() and shot.stat().st_size > 10_000
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_of_a_distributed_run_lists_lost_data(tmp_path: Path) -> None:
    out = _sim_results(tmp_path)
    summary = json.loads((out / "summary.json").read_text())
    summary["runtime"] = {"transport": "zenoh", "run_id": "r-1", "lost_reports": [[2, 1]],
                          "recovered_reports": [[3, 0]], "rejected_by_agents": {
                              "0": {"duplicate": 2}}, "rejected_by_orchestrator": {"round": 1},
                          "equivocation_evidence": [{"culprit": 5, "round": 2, "receiver": 0,
                                                     "reported_by": "0"}]}
    (out / "summary.json").write_text(json.dumps(summary))
    text = render_report(out)
    assert 'data-lost="1"' in text and "round (orchestrator)" in text
    assert re.search(r'<table id="evidence">.*<td>5</td>', text, re.S)
