"""The report of a sweep: tables and figures from the tidy table ``cpih sweep`` writes.

:func:`write_sweep_report` reads a sweep table (CSV or JSON lines, one row per run) and writes
into a directory:

* ``heatmap.png``: when the sweep varies both the update rule and the attack, a rule × attack
  heatmap of the runs that violated safety and of the median final diameter;
* ``lines-<parameter>.png``: for every numeric swept parameter (``imprecision.size``, ...), the
  median final diameter, the share of agent-rounds with an empty safe region and the share of
  runs violating safety against that parameter, one line per rule, the band spanning the seeds
  (smallest to largest);
* ``report.md`` (the same tables in Markdown) and ``report.html`` (one self-contained page).

Every number goes through :mod:`cpih_net.format`. ``cpih sweep ... --plot`` and
``cpih report TABLE.csv`` call it.

Examples
--------
>>> rows = [{"rule": "cpih", "strategy": "static", "seed": s, "safety_held": True,
...          "final_diameter": 2.0 + s, "rounds": 10, "agents": 6, "adversaries": 1,
...          "empty_safe_region_events": 5, "imprecision.size": 0.5} for s in range(3)]
>>> cells = rule_attack_cells(rows)
>>> cells[("cpih", "static")].violations, cells[("cpih", "static")].runs
(0, 3)
>>> print(markdown_rule_attack(rows))
| rule | static |
| --- | ---: |
| cpih | 0 / 3 · 3 |
"""

from __future__ import annotations

import csv
import json
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cpih_net.errors import InvalidInputError
from cpih_net.format import NOTHING, number, percent, plural
from cpih_net.sim.rules import RULES

__all__ = [
    "Cell",
    "markdown_parameter",
    "markdown_rule_attack",
    "numeric_parameters",
    "plot_heatmap",
    "plot_lines",
    "read_table",
    "rule_attack_cells",
    "write_sweep_report",
]

#: the order rules are shown in: the registry's (others follow, sorted)
RULE_ORDER = tuple(RULES)


def _typed(text: str) -> Any:
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_table(path: str | Path) -> list[dict[str, Any]]:
    """A sweep table (``.csv`` or ``.jsonl``) as a list of records with typed values."""
    path = Path(path)
    try:
        if path.suffix in (".jsonl", ".json"):
            rows = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()
                    if line.strip()]
        else:
            with path.open(encoding="utf-8", newline="") as fh:
                rows = [{k: _typed(v) for k, v in row.items()} for row in csv.DictReader(fh)]
    except (OSError, ValueError) as exc:
        raise InvalidInputError(f"{path}: not a readable sweep table ({exc})") from None
    if not rows or not all(isinstance(r, dict) and "rule" in r for r in rows):
        raise InvalidInputError(f"{path}: not a sweep table (no rows with a 'rule' column)")
    return [r for r in rows if r.get("verdict") != "error"]


def _order(values: set[str]) -> list[str]:
    return [v for v in RULE_ORDER if v in values] + sorted(values - set(RULE_ORDER))


def _unsafe(row: Mapping[str, Any]) -> bool:
    return row.get("safety_held") is False


def _empty_share(row: Mapping[str, Any]) -> float:
    normal = int(row.get("agents", 0)) - int(row.get("adversaries", 0) or 0)
    return int(row.get("empty_safe_region_events", 0) or 0) / max(int(row.get("rounds", 1))
                                                                  * normal, 1)


@dataclass(frozen=True)
class Cell:
    """The runs of one (rule, attack) or (rule, parameter value): violations and diameters."""

    runs: int
    violations: int
    median_diameter: float
    diameters: tuple[float, ...]
    empty_shares: tuple[float, ...]

    @classmethod
    def of(cls, rows: Sequence[Mapping[str, Any]]) -> Cell:
        diameters = tuple(float(r["final_diameter"]) for r in rows)
        return cls(len(rows), sum(_unsafe(r) for r in rows), statistics.median(diameters),
                   diameters, tuple(_empty_share(r) for r in rows))

    def text(self, empty: bool = False) -> str:
        """``'0 / 4 · 19.5'`` (and the median empty share with ``empty``)."""
        out = f"{self.violations} / {self.runs} · {number(self.median_diameter)}"
        return out + (f" · {percent(statistics.median(self.empty_shares))}" if empty else "")


def rule_attack_cells(rows: Sequence[Mapping[str, Any]]) -> dict[tuple[str, str], Cell]:
    """``(rule, attack) -> Cell`` over every seed."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((str(r["rule"]), str(r.get("strategy"))), []).append(r)
    return {k: Cell.of(v) for k, v in groups.items()}


def numeric_parameters(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Swept grid keys (dotted columns) whose values are numbers, with more than one value."""
    keys = [k for k in rows[0] if "." in k]
    out = []
    for key in keys:
        values = {r.get(key) for r in rows}
        if len(values) > 1 and all(isinstance(v, int | float) and not isinstance(v, bool)
                                   for v in values):
            out.append(key)
    return out


def _parameter_cells(rows: Sequence[Mapping[str, Any]], key: str
                     ) -> dict[tuple[str, float], Cell]:
    groups: dict[tuple[str, float], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((str(r["rule"]), float(r[key])), []).append(r)
    return {k: Cell.of(v) for k, v in groups.items()}


def _markdown(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| --- |" + " ---: |" * (len(header) - 1)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def _rule_attack_grid(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[str],
                                                                  dict[tuple[str, str], Cell]]:
    cells = rule_attack_cells(rows)
    rules = _order({r for r, _ in cells})
    attacks = sorted({a for _, a in cells})
    return rules, attacks, cells


def markdown_rule_attack(rows: Sequence[Mapping[str, Any]]) -> str:
    """Rule × attack: runs violating safety / runs · median final diameter."""
    rules, attacks, cells = _rule_attack_grid(rows)
    body = [[rule, *[cells[(rule, a)].text() if (rule, a) in cells else NOTHING
                     for a in attacks]] for rule in rules]
    return _markdown(["rule", *attacks], body)


def _label(key: str) -> str:
    return {"imprecision.size": "δ", "rule.alpha": "α", "adversary.count": "F",
            "agents": "N"}.get(key, key)


def markdown_parameter(rows: Sequence[Mapping[str, Any]], key: str) -> str:
    """Rule × parameter value: violations / runs · median final diameter · median empty share."""
    cells = _parameter_cells(rows, key)
    rules = _order({r for r, _ in cells})
    values = sorted({v for _, v in cells})
    body = [[rule, *[cells[(rule, v)].text(empty=True) if (rule, v) in cells else NOTHING
                     for v in values]] for rule in rules]
    return _markdown(["rule", *[f"{_label(key)} = {number(v)}" for v in values]], body)


# --------------------------------------------------------------------------- figures


def plot_heatmap(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Rule × attack: share of runs violating safety, and the median final diameter."""
    import numpy as np
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    rules, attacks, cells = _rule_attack_grid(rows)
    unsafe = np.full((len(rules), len(attacks)), np.nan)
    diam = np.full_like(unsafe, np.nan)
    for i, rule in enumerate(rules):
        for j, attack in enumerate(attacks):
            c = cells.get((rule, attack))
            if c is not None:
                unsafe[i, j] = c.violations / c.runs
                diam[i, j] = max(c.median_diameter, 1e-16)
    width = 2.2 + 0.95 * len(attacks)
    fig = Figure(figsize=(2 * width, 0.9 + 0.5 * len(rules)), layout="constrained")
    left, right = fig.subplots(1, 2, sharey=True)
    im = left.imshow(unsafe, cmap="Reds", vmin=0, vmax=1, aspect="auto")
    fig.colorbar(im, ax=left, label="share of runs violating safety", shrink=0.9)
    positive = diam[np.isfinite(diam)]
    im2 = right.imshow(diam, cmap="viridis", aspect="auto",
                       norm=LogNorm(vmin=positive.min(), vmax=max(positive.max(),
                                                                  positive.min() * 10)))
    fig.colorbar(im2, ax=right, label="median final diameter", shrink=0.9)
    for i, rule in enumerate(rules):
        for j, attack in enumerate(attacks):
            c = cells.get((rule, attack))
            if c is None:
                continue
            left.text(j, i, f"{c.violations}/{c.runs}", ha="center", va="center", fontsize=8,
                      color="white" if unsafe[i, j] > 0.6 else "black")
            right.text(j, i, number(c.median_diameter), ha="center", va="center", fontsize=7,
                       color="white" if diam[i, j] < np.sqrt(positive.min() * positive.max())
                       else "black")
    for ax, title in ((left, "safety violations"), (right, "median final diameter")):
        ax.set_xticks(range(len(attacks)), attacks, rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(len(rules)), rules, fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("attack")
    seeds = len({r.get("seed") for r in rows})
    fig.suptitle(f"every rule against every attack ({plural(seeds, 'seed')} per cell)",
                 fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path


def plot_lines(rows: Sequence[Mapping[str, Any]], key: str, path: str | Path) -> Path:
    """Measures against the swept parameter ``key``: a line per rule (median over seeds), a
    band from the smallest to the largest seed."""
    import numpy as np
    from matplotlib.figure import Figure

    cells = _parameter_cells(rows, key)
    rules = _order({r for r, _ in cells})
    values = sorted({v for _, v in cells})
    measures = [("final diameter of the normal agents", lambda c: c.diameters, False),
                ("agent-rounds with an empty safe region", lambda c: c.empty_shares, False),
                ("runs violating safety", None, False)]
    fig = Figure(figsize=(12, 3.6), layout="constrained")
    axes = fig.subplots(1, len(measures))
    colours = {rule: f"C{k}" for k, rule in enumerate(rules)}
    for ax, (title, get, log) in zip(axes, measures, strict=True):
        for rule in rules:
            xs = [v for v in values if (rule, v) in cells]
            if get is None:
                ys = [cells[(rule, v)].violations / cells[(rule, v)].runs for v in xs]
                ax.plot(xs, ys, "o-", color=colours[rule], label=rule, ms=4)
                continue
            samples = [np.asarray(get(cells[(rule, v)]), dtype=float) for v in xs]
            floor = 1e-16 if log else -np.inf
            med = [max(float(np.median(s)), floor) for s in samples]
            lo = [max(float(s.min()), floor) for s in samples]
            hi = [max(float(s.max()), floor) for s in samples]
            ax.plot(xs, med, "o-", color=colours[rule], label=rule, ms=4)
            ax.fill_between(xs, lo, hi, color=colours[rule], alpha=0.18, lw=0)
        if log:
            ax.set_yscale("log")
        elif ax is not axes[0]:
            ax.yaxis.set_major_formatter(_percent_formatter())
            ax.set_ylim(-0.03, 1.03)
        else:
            ax.set_ylim(bottom=0)
        ax.set_xlabel(_label(key) if _label(key) == key else f"{_label(key)} ({key})")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    seeds = len({r.get("seed") for r in rows})
    fig.suptitle(f"against {key}: median over {plural(seeds, 'seed')}, band from the smallest "
                 f"to the largest", fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path


def _percent_formatter() -> Any:
    from matplotlib.ticker import FuncFormatter

    return FuncFormatter(lambda v, _pos: percent(v, 2))


# --------------------------------------------------------------------------- the report


def write_sweep_report(table: str | Path | Sequence[Mapping[str, Any]],
                       out_dir: str | Path) -> list[Path]:
    """Write the figures, ``report.md`` and ``report.html`` of a sweep; return the paths.

    Parameters
    ----------
    table : path or sequence of records
        The sweep table (as written by ``cpih sweep``) or its records.
    out_dir : path
        Created if needed.
    """
    import base64

    rows = read_table(table) if isinstance(table, str | Path) else \
        [dict(r) for r in table if r.get("verdict") != "error"]
    if not rows:
        raise InvalidInputError("the sweep has no completed runs to report")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    sections: list[tuple[str, str, Path]] = []
    rules = {r["rule"] for r in rows}
    attacks = {r.get("strategy") for r in rows}
    if len(rules) > 1 and len(attacks) > 1:
        fig = plot_heatmap(rows, out / "heatmap.png")
        written.append(fig)
        sections.append(("Every rule against every attack",
                         "Each cell: runs that violated safety / runs · median final diameter "
                         "of the normal agents.\n\n" + markdown_rule_attack(rows), fig))
    for key in numeric_parameters(rows):
        fig = plot_lines(rows, key, out / f"lines-{key.replace('.', '-')}.png")
        written.append(fig)
        sections.append((f"Against {key}",
                         "Each cell: runs violating safety / runs · median final diameter · "
                         "median share of agent-rounds with an empty safe region.\n\n"
                         + markdown_parameter(rows, key), fig))
    seeds = {r.get("seed") for r in rows if r.get("seed") is not None}
    intro = (f"{plural(len(rows), 'run')}: {plural(len(rules), 'rule')}, "
             f"{plural(len(attacks), 'attack')}, {plural(len(seeds), 'seed')}; "
             f"{sum(_unsafe(r) for r in rows)} violated safety.")
    md = ["# Sweep report", "", intro, ""]
    for title, text, fig in sections:
        md += [f"## {title}", "", text, "", f"![{title}]({fig.name})", ""]
    written.append(out / "report.md")
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    html_parts = [f"<h1>Sweep report</h1><p>{_escape(intro)}</p>"]
    for title, text, fig in sections:
        html_parts.append(f"<h2>{_escape(title)}</h2>")
        html_parts.append(_markdown_to_html(text))
        data = base64.b64encode(fig.read_bytes()).decode("ascii")
        html_parts.append(f'<img alt="{_escape(title)}" src="data:image/png;base64,{data}">')
    style = ("body{font-family:system-ui,sans-serif;margin:2em auto;max-width:80em;padding:0 "
             "1.5em;color:#222}table{border-collapse:collapse;margin:.5em 0 1em}td,th{border:1px "
             "solid #d4d4d4;padding:.25em .6em;font-size:.9em}th{background:#f3f3f3}"
             "td.n{text-align:right}img{max-width:100%;border:1px solid #ddd}")
    page = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>Sweep report'
            f"</title><style>{style}</style></head><body>\n" + "\n".join(html_parts)
            + "\n</body></html>\n")
    written.append(out / "report.html")
    (out / "report.html").write_text(page, encoding="utf-8")
    return written


def _escape(text: str) -> str:
    import html

    return html.escape(text, quote=True)


def _markdown_to_html(text: str) -> str:
    """The paragraphs and pipe tables :func:`write_sweep_report` writes, as HTML."""
    out: list[str] = []
    lines = text.split("\n")
    table: list[list[str]] = []
    for line in [*lines, ""]:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if not all(set(c) <= set("-: ") for c in cells):
                table.append(cells)
            continue
        if table:
            head = "".join(f"<th>{_escape(c)}</th>" for c in table[0])
            body = "".join("<tr>" + "".join(
                f'<td{" class=n" if k else ""}>{_escape(c)}</td>' for k, c in enumerate(row))
                + "</tr>" for row in table[1:])
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            table = []
        if line.strip():
            out.append(f"<p>{_escape(line)}</p>")
    return "\n".join(out)
