"""Sweep reports: tables cross-checked against a count made straight from the CSV, figures
written by ``cpih sweep --plot`` and ``cpih report TABLE``."""

from __future__ import annotations

import csv
import statistics
from pathlib import Path

import pytest

from cpih_net.cli import main
from cpih_net.errors import InvalidInputError
from cpih_net.format import number
from cpih_net.sim.sweep_report import markdown_parameter, markdown_rule_attack, read_table
from tests.browser import raw_values

SWEEPS = Path(__file__).resolve().parents[2] / "examples" / "sweeps"


def cells_of(markdown: str) -> dict[tuple[str, str], str]:
    lines = [line.strip("|").split("|") for line in markdown.splitlines()]
    header = [h.strip() for h in lines[0]]
    return {(row[0].strip(), header[k]): cell.strip()
            for row in lines[2:] for k, cell in enumerate(row) if k}


def test_rule_attack_table_counts_what_the_csv_holds() -> None:
    with (SWEEPS / "strategies.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    cells = cells_of(markdown_rule_attack(read_table(SWEEPS / "strategies.csv")))
    for (rule, attack), text in cells.items():
        runs = [r for r in rows if r["rule"] == rule and r["strategy"] == attack]
        bad = sum(r["safety_held"] == "False" for r in runs)
        median = statistics.median(float(r["final_diameter"]) for r in runs)
        assert text == f"{bad} / {len(runs)} · {number(median)}", (rule, attack)
    assert len(cells) == 6 * 7


def test_parameter_table_has_a_column_per_value() -> None:
    rows = read_table(SWEEPS / "delta.csv")
    table = markdown_parameter(rows, "imprecision.size")
    assert table.splitlines()[0].count("δ = ") == 8
    assert cells_of(table)[("centerpoint", "δ = 0.5")].startswith("4 / 4 · ")
    assert raw_values(table) == []


def test_sweep_plot_writes_the_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('rounds = 3\nagents = 5\n[adversary]\ncount = 1\n')
    table = tmp_path / "t.csv"
    code = main(["sweep", str(scenario), "--grid", "rule.name=cpih,mean", "--grid",
                 "adversary.strategy=static,drift", "--grid", "imprecision.size=0,0.5",
                 "--seeds", "2", "--jobs", "1", "--out", str(table), "--no-progress", "--plot"])
    assert code == 0
    out = capsys.readouterr().out
    assert out.startswith("16 runs in ") and raw_values(out) == []
    written = {p.name for p in (tmp_path / "t-report").iterdir()}
    assert written == {"heatmap.png", "lines-imprecision-size.png", "report.md", "report.html"}
    md = (tmp_path / "t-report" / "report.md").read_text()
    assert "![Every rule against every attack](heatmap.png)" in md and raw_values(md) == []
    for name in ("heatmap.png", "lines-imprecision-size.png"):
        assert (tmp_path / "t-report" / name).read_bytes()[:4] == b"\x89PNG"


def test_a_table_that_is_not_a_sweep_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(InvalidInputError, match="not a sweep table"):
        read_table(bad)
    assert main(["report", str(bad)]) == 2
