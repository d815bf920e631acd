"""Self-contained HTML reports: of one run, and of a fault-injection campaign.

``write_report(out_dir)`` reads what a run left in its results directory (``summary.json``,
``trajectories.csv``, and, for distributed runs, ``history.jsonl`` and ``faults.jsonl``) and
writes ``report.html``: one file, no external resources (the timeline is inline SVG, figures
are embedded as base64 PNG, styles are inline), so it can be mailed, archived or opened offline.
Every number and list goes through :mod:`cpih_net.format`.

The run page has stable element ids a test or a script can look for: ``verdict`` (the verdict
word, also in ``data-verdict``), ``verdict-sentence``, ``checks`` (safety, agreement,
resilience), ``timeline`` (the SVG timeline, see :mod:`orchestrator.timeline`), ``faults``
(one row per fault of the schedule), ``rounds`` (one row per round), ``rejections`` (messages
dropped, by reason), ``evidence`` (equivocation evidence) and one ``<img>`` per figure with ids
``fig-trajectories`` and ``fig-diameter``.

``write_campaign_report(out_dir)`` does the same for a campaign directory (``campaign.json``):
per-rule and per-fault-kind tables and every failure with the command that reproduces it.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cpih_net.format import (
    NOTHING,
    count_of,
    ids,
    number,
    plural,
    seconds,
    verdict_sentence,
)
from orchestrator.history import read_history
from orchestrator.timeline import (
    action_words,
    build_timeline,
    describe_fault,
    fault_schedule,
    legend_html,
    render_svg,
)

__all__ = ["render_campaign_report", "render_report", "write_campaign_report", "write_report"]

STYLE = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:72em;padding:0 1.5em;color:#222;
line-height:1.4}
h1{margin-bottom:.1em;font-size:1.7em} h2{margin-top:1.6em;border-bottom:1px solid #ddd}
.sub{color:#555;margin-top:0}
table{border-collapse:collapse;margin:.5em 0 1.2em}
td,th{border:1px solid #d4d4d4;padding:.3em .65em;text-align:left;font-size:.9em;
vertical-align:top}
th{background:#f3f3f3} td.n{text-align:right;font-variant-numeric:tabular-nums}
.pass{background:#d9f2d9} .fail{background:#f8d0d0} .unknown{background:#f7ecc7}
.verdict-box{display:flex;align-items:center;gap:1em;margin:1em 0}
#verdict{font-size:1.6em;font-weight:600;padding:.25em .8em;border-radius:.3em}
#verdict-sentence{margin:0;font-size:1.05em;max-width:52em}
.scroll{overflow-x:auto;border:1px solid #e3e3e3;padding:.3em}
.legend{font-size:.85em;color:#333} .key{margin-right:1.1em;white-space:nowrap}
.key i{display:inline-block;width:1.1em;height:.75em;margin-right:.3em;vertical-align:middle}
.key i.tri{width:0;height:0;border-left:.4em solid transparent;border-right:.4em solid transparent;
border-bottom:.75em solid #e65100}
.key i.skipped{border:1px dashed #777}
img{max-width:100%;border:1px solid #ddd;margin:.5em 0} .figs{display:flex;flex-wrap:wrap;gap:1em}
.figs figure{margin:0} figcaption{font-size:.85em;color:#555}
code{background:#f4f4f4;padding:.05em .3em;border-radius:.2em}
details summary{cursor:pointer;color:#235}
#timeline-svg g.fault:hover rect.span{stroke:#111;stroke-width:1.5}
#timeline-svg g.mark:hover path,#timeline-svg g.mark:hover rect{stroke:#111;stroke-width:1}
"""

_LOADED_SCRIPT = """<script>
// set by the browser once the page has loaded: how many embedded figures decoded
window.addEventListener("load", function () {
  var ok = Array.prototype.filter.call(document.images, function (i) {
    return i.complete && i.naturalWidth > 0; }).length;
  document.body.setAttribute("data-figures-loaded", String(ok));
});
</script>"""


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def table(rows: Sequence[Sequence[Any]], header: Sequence[str], table_id: str,
          numeric: Sequence[int] = ()) -> str:
    """An HTML table; cells are shown as given (format them first), ``—`` for empty."""
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(
            f'<td{" class=n" if k in numeric else ""}>{_e(c if c not in ("", None) else NOTHING)}'
            f"</td>" for k, c in enumerate(row)) + "</tr>"
        for row in rows)
    if not rows:
        body = f'<tr><td colspan="{len(header)}">none</td></tr>'
    return f'<table id="{table_id}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


# --------------------------------------------------------------------------- figures


def _figures(states: NDArray[np.float64] | None, byzantine: Sequence[int],
             summary: Mapping[str, Any]) -> dict[str, tuple[str, str]]:
    from matplotlib.figure import Figure

    out: dict[str, tuple[str, str]] = {}
    bad = set(byzantine)
    if states is not None and states.size:
        fig = Figure(figsize=(6, 4.6), layout="constrained")
        ax = fig.add_subplot()
        n, d = states.shape[1], states.shape[2]
        for i in range(n):
            style: dict[str, Any] = {"color": "crimson", "ls": ":"} if i in bad else {}
            label = f"agent {i}" + (" (Byzantine)" if i in bad else "")
            if d >= 2:
                ax.plot(states[:, i, 0], states[:, i, 1], marker=".", ms=3, lw=1, label=label,
                        **style)
                ax.plot(states[0, i, 0], states[0, i, 1], "ko", ms=4)
            else:
                ax.plot(range(len(states)), states[:, i, 0], lw=1, label=label, **style)
        ax.set_xlabel("x₀" if d >= 2 else "round")
        ax.set_ylabel("x₁" if d >= 2 else "x₀")
        if d >= 2:
            ax.set_aspect("equal", adjustable="datalim")
        if n <= 12:
            ax.legend(fontsize=7)
        out["trajectories"] = (_png(fig), "Trajectories of every agent (black dots: initial "
                                          "states; dotted: Byzantine).")
    agreement = summary.get("agreement", {})
    history = agreement.get("diameter_history") or []
    if history:
        fig = Figure(figsize=(6, 3.2), layout="constrained")
        ax = fig.add_subplot()
        ax.plot(range(len(history)), history, marker=".", label="diameter of the normal states")
        bound = agreement.get("max_final_diameter")
        if isinstance(bound, int | float):
            ax.axhline(bound, color="tab:red", ls="--", lw=1, label=f"bound {number(bound)}")
        ax.set_xlabel("round")
        ax.set_ylabel("diameter")
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=8)
        out["diameter"] = (_png(fig), "Diameter of the normal agents' states per round.")
    return out


def _images(figs: Mapping[str, tuple[str, str]]) -> str:
    return '<div class="figs">' + "".join(
        f'<figure><img id="fig-{name}" alt="{_e(caption)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{_e(caption)}</figcaption></figure>"
        for name, (data, caption) in figs.items()) + "</div>"


def _page(title: str, body: str) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width,initial-scale=1">'
            f"<title>{_e(title)}</title><style>{STYLE}</style></head><body>\n{body}\n"
            f"{_LOADED_SCRIPT}\n</body></html>\n")


# --------------------------------------------------------------------------- run report


def _checks(summary: Mapping[str, Any]) -> str:
    safety = summary.get("safety", {})
    agreement = summary.get("agreement", {})
    resilience = summary.get("resilience", {})
    held = agreement.get("held")
    rows = [
        ["safety", "held" if safety.get("held") else "violated",
         f"largest distance outside the hull {number(safety.get('max_violation'))}"
         + ("" if safety.get("held") else
            f", first in round {number(safety.get('first_violation_round'))}"),
         f"tolerance {number(safety.get('tol'))}"],
        ["agreement", {True: "held", False: "violated", None: "not judged"}[held],
         f"final diameter {number(agreement.get('final_diameter'))} (initially "
         f"{number(agreement.get('initial_diameter'))}; cluster radius "
         f"{number(agreement.get('final_radius'))})",
         f"at most {number(agreement.get('max_final_diameter'))}"
         if agreement.get("max_final_diameter") is not None else "no bound set"],
    ]
    if resilience:
        failing = resilience.get("failing_sharp") or []
        rows.append(["resilience", "within the bound" if resilience.get("all_meet_sharp_bound")
                     else f"outside the bound for {ids(failing, 'agent')}",
                     f"Byzantine: {ids(summary.get('byzantine', []), 'agent')}; smallest "
                     f"neighbourhood {number(resilience.get('min_neighbourhood'))}",
                     "sharp bound per agent"])
    empty = summary.get("empty_safe_region_rounds")
    if empty is not None:
        rows.append(["safe regions", "never empty" if not empty else
                     f"empty in {plural(int(empty), 'round')}",
                     f"{plural(int(summary.get('empty_safe_region_events', 0)), 'agent-round')} "
                     f"with no safe point (the agent stays put)", NOTHING])
    return table(rows, ["property", "result", "measured", "bound"], "checks")


def _fault_rows(summary: Mapping[str, Any], journal: Sequence[Mapping[str, Any]],
                spans: Sequence[Any]) -> list[list[str]]:
    schedule = fault_schedule(summary)
    by_index = {s.index: s for s in spans}
    applied: dict[str, list[tuple[list[int], str]]] = {}
    for rec in journal:
        if rec.get("round") is None and rec.get("action") == "applied":
            applied.setdefault(str(rec.get("kind")), []).append(
                (list(rec.get("targets") or []), str(rec.get("detail", ""))))
    rows: list[list[str]] = []
    for k, spec in enumerate(schedule):
        span = by_index.get(k)
        stop = int(getattr(spec, "stop", 0) or 0)
        happened = [action_words(rec) for rec in journal if rec.get("kind") == spec.kind
                    and rec.get("round") in (spec.start, stop)]
        hits = applied.get(str(spec.kind), [])
        if hits:
            total = sum(int(d.split()[0]) for _, d in hits if d.split()[0].isdigit())
            happened.append(f"{plural(total, 'message')} hit, sent by "
                            f"{ids([t for ts, _ in hits for t in ts], 'agent')}")
        rows.append([spec.kind.replace("_", " "), describe_fault(spec),
                     span.status if span else "after the last round",
                     "; ".join(happened) or NOTHING])
    return rows


def _round_rows(rounds: Mapping[int, Mapping[str, Any]]) -> list[list[str]]:
    return [[str(r), ids(rec.get("reported") or []), ids(rec.get("missing") or []),
             ids(rec.get("down") or []), ids(rec.get("recovered") or [])]
            for r, rec in sorted(rounds.items())]


def _rejections(runtime: Mapping[str, Any]) -> str:
    from cpih_net.wire.messages import REASONS

    by_agents: dict[str, int] = {}
    receivers: dict[str, list[int]] = {}
    for agent, counts in (runtime.get("rejected_by_agents") or {}).items():
        for reason, c in counts.items():
            by_agents[reason] = by_agents.get(reason, 0) + int(c)
            receivers.setdefault(reason, []).append(int(agent))
    by_orch = {str(k): int(v) for k, v in (runtime.get("rejected_by_orchestrator") or {}).items()}
    rows = [[reason, REASONS.get(reason, NOTHING), number(by_agents.get(reason)),
             ids(receivers.get(reason, [])), number(by_orch.get(reason))]
            for reason in sorted(set(by_agents) | set(by_orch))]
    return table(rows, ["reason", "meaning", "rejected by agents", "receiving agents",
                        "rejected by the orchestrator"], "rejections", numeric=(2, 4))


def _pairs(pairs: Sequence[Sequence[int]]) -> str:
    """``[[11, 0], [11, 1]]`` (round, agent) -> ``'round 11: agents 0–1'``."""
    by_round: dict[int, list[int]] = {}
    for r, a in pairs:
        by_round.setdefault(int(r), []).append(int(a))
    return "; ".join(f"round {r}: {ids(a, 'agent')}" for r, a in sorted(by_round.items())) \
        or "none"


def render_report(out_dir: str | Path) -> str:
    """The report of the run in ``out_dir`` as one HTML string."""
    from cpih_net.sim.results import read_trajectories

    out = Path(out_dir)
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    states: NDArray[np.float64] | None = None
    byzantine: Sequence[int] = summary.get("byzantine", [])
    if (out / "trajectories.csv").exists():
        states, byzantine = read_trajectories(out / "trajectories.csv")
    hist = read_history(out)
    verdict = str(summary.get("verdict", "unknown"))
    runtime = summary.get("runtime", {})
    scenario = summary.get("scenario", {})
    agents = int(summary.get("agents", 0))
    total = int(summary.get("rounds", 0))
    timeline = build_timeline(summary, hist.rounds, hist.faults, hist.resumes)
    name = str(scenario.get("name") or "run")
    title = f"{name}: {verdict}"
    transport = "over Zenoh" if runtime.get("transport") == "zenoh" else "in-process"
    signing = runtime.get("signing")
    sub = (f"rule <b>{_e(summary.get('rule'))}</b> · {plural(agents, 'agent')} "
           f"({_e(ids(byzantine, 'agent') + ' Byzantine' if byzantine else 'none Byzantine')}) · "
           f"{number(summary.get('dim'))}-D · {plural(total, 'round')} · seed "
           f"{_e(summary.get('seed', NOTHING))} · {transport}"
           + (f", signed ({_e(signing)})" if signing and signing != "none" else "")
           + (f" · run <code>{_e(runtime['run_id'])}</code>" if runtime.get("run_id") else ""))
    v = _e(verdict)
    body = [f"<h1>{_e(name)}</h1>", f'<p class="sub">{sub}</p>',
            f'<div class="verdict-box"><div id="verdict" class="{v}" data-verdict="{v}">{v}'
            f'</div><p id="verdict-sentence">{_e(verdict_sentence(summary))}</p></div>',
            "<h2>Checks</h2>", _checks(summary),
            "<h2>Timeline</h2>",
            '<p class="legend">Rounds run left to right; one lane per participant. Hover over a '
            "span or a mark to see what it was.</p>",
            f'<div class="scroll" id="timeline">{render_svg(timeline)}</div>',
            legend_html(timeline)]
    body += [f'<p class="legend"><i>{_e(note)}</i></p>' for note in timeline.notes]
    body += ["<h2>Faults</h2>",
             table(_fault_rows(summary, hist.faults, timeline.spans),
                   ["kind", "fault", "status", "what happened"], "faults")]
    if runtime:
        lost = runtime.get("lost_reports", [])
        body += ["<h2>Reports and messages</h2>",
                 f'<p id="data-lost" data-lost="{len(lost)}">Reports lost: {_e(_pairs(lost))}. '
                 f"Recovered from the agents' caches: "
                 f"{_e(_pairs(runtime.get('recovered_reports', [])))}. Agents down: "
                 f"{_e(_pairs(runtime.get('down_agent_rounds', [])))}."
                 + (f" A restarted orchestrator resumed at round "
                    f"{number(runtime.get('resumed_at_round'))}."
                    if runtime.get("resumed_at_round") else "")
                 + f" Round time: median {_e(seconds(runtime.get('round_seconds_median')))}, "
                 f"95th percentile {_e(seconds(runtime.get('round_seconds_p95')))}, slowest "
                 f"{_e(seconds(runtime.get('round_seconds_max')))}."
                 + (f" History lines unreadable: {_e(ids(hist.bad_lines))}."
                    if hist.bad_lines else "") + "</p>",
                 "<h3>Rejected messages</h3>", _rejections(runtime),
                 "<h3>Equivocation evidence</h3>",
                 table([[f"agent {e.get('culprit')}", number(e.get("round")),
                         f"agent {e.get('receiver')}", f"agent {e.get('reported_by')}"]
                        for e in runtime.get("equivocation_evidence", [])],
                       ["culprit", "round", "receiver", "reported by"], "evidence")]
    if hist.rounds:
        body += ["<details><summary>Every round</summary>",
                 table(_round_rows(hist.rounds), ["round", "reported", "missing", "down",
                                                  "recovered"], "rounds"),
                 "</details>"]
    else:
        downs = " (but for the crashes and pauses above)" if any(
            s.kind in ("crash", "pause") for s in timeline.spans) else ""
        body.append(f"<p>In-process run: {_e(ids(range(agents), 'agent'))} took part "
                    f"in every round{_e(', rounds 1–' + number(total) if total > 1 else '')}"
                    f"{downs}.</p>")
    body += [
             "<h2>Figures</h2>",
             _images(_figures(states, byzantine, summary))]
    return _page(title, "\n".join(body))


def write_report(out_dir: str | Path) -> Path:
    """Write ``out_dir/report.html``; return its path."""
    path = Path(out_dir) / "report.html"
    path.write_text(render_report(out_dir), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- campaign


def _campaign_tables(doc: Mapping[str, Any]) -> tuple[list[list[str]], list[str],
                                                       list[list[str]], list[str]]:
    outcomes = doc.get("outcomes", [])
    rules = sorted({o["rule"] for o in outcomes})
    kinds = sorted({k for o in outcomes for k in o.get("faults", [])})
    header = ["rule", "runs", "safe", "unsafe", "not judged", "within the bound",
              "safe within the bound"]
    per_rule = doc.get("per_rule", {})
    rule_rows = [[rule, number(r.get("runs")), number(r.get("safe")), number(r.get("unsafe")),
                  number(r.get("unknown")), number(r.get("within_bound")),
                  f"{number(r.get('safe_within_bound'))} of {number(r.get('within_bound'))}"]
                 for rule, r in sorted(per_rule.items())]
    cross = []
    for rule in rules:
        row = [rule]
        for kind in [*kinds, ""]:
            runs = [o for o in outcomes if o["rule"] == rule
                    and ((kind in o.get("faults", [])) if kind else not o.get("faults"))]
            unsafe = sum(o.get("safe") is False for o in runs)
            row.append(f"{unsafe} / {len(runs)}" if runs else NOTHING)
        cross.append(row)
    return rule_rows, header, cross, ["rule", *[k.replace("_", " ") for k in kinds],
                                       "no fault"]


def _failures(doc: Mapping[str, Any], out: Path) -> list[list[str]]:
    """Every run that violated safety, and the command that reruns it (its scenario file is
    written to ``out/failures/`` when the campaign did not keep one)."""
    from orchestrator.campaign import draw_scenario, scenario_to_dict, to_toml

    repros = {Path(p).name: p for p in doc.get("reproducers", [])}
    rows = []
    for o in doc.get("outcomes", []):
        if o.get("safe") is not False and not o.get("failed"):
            continue
        index = int(o.get("index", 0))
        repro = repros.get(f"repro-{index}.toml")
        if repro:
            tool = "cpih run" if o.get("transport") == "zenoh" else "cpih simulate"
            command = f"{tool} {repro} --out repro-{index}"
        elif o.get("transport") == "zenoh":
            command = f"cpih run {out / 'distributed' / f'z{index}.toml'} --out z{index} --report"
        else:
            path = out / "failures" / f"run-{index}.toml"
            if not path.exists():
                path.parent.mkdir(exist_ok=True)
                scenario = draw_scenario(int(doc.get("seed", 0)), index,
                                         dimensions=tuple(doc.get("dimensions", (1, 2, 3))))
                path.write_text(f"# campaign seed {doc.get('seed')}, run {index}\n"
                                + to_toml(scenario_to_dict(scenario)), encoding="utf-8")
            command = f"cpih simulate {path} --out run-{index}"
        rows.append([number(index), o.get("transport", NOTHING), o.get("rule", NOTHING),
                     "yes" if o.get("within_bound") else "no",
                     _kinds(o.get("faults", [])),
                     number(o.get("max_violation")), command])
    return rows


def _kinds(kinds: Sequence[str]) -> str:
    """``["drop", "crash", "drop"]`` -> ``'crash, drop ×2'``."""
    counts: dict[str, int] = {}
    for k in kinds:
        counts[k] = counts.get(k, 0) + 1
    return ", ".join(k.replace("_", " ") + (f" ×{n}" if n > 1 else "")
                     for k, n in sorted(counts.items())) or NOTHING


def _distributed_runs(doc: Mapping[str, Any], out: Path) -> list[str]:
    """The runs over Zenoh, each with a link to its own report (relative: works offline)."""
    runs = [o for o in doc.get("outcomes", []) if o.get("transport") == "zenoh"]
    if not runs:
        return []
    rows = []
    for o in runs:
        index = int(o.get("index", 0))
        page = out / "distributed" / f"z{index}" / "report.html"
        link = (f'<a href="distributed/z{index}/report.html">report</a>' if page.is_file()
                else NOTHING)
        rows.append("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in (
            number(index), o.get("rule", NOTHING), o.get("verdict", NOTHING),
            _kinds(o.get("faults", [])), o.get("detail") or NOTHING)) + f"<td>{link}</td></tr>")
    head = "".join(f"<th>{h}</th>" for h in ("run", "rule", "verdict", "faults", "detail",
                                              "its report"))
    return ["<h2>Runs over Zenoh</h2>",
            f'<table id="distributed"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}'
            "</tbody></table>"]


#: fault kinds made by the operating system (network namespaces), marked in the tables
_OS_KINDS = ("link_down", "link_oneway")


def _dimension_tables(doc: Mapping[str, Any]) -> list[str]:
    """Per dimension, imprecision kind, Byzantine strategy and fault kind: runs, safety, and
    CPIH within the bound (the figure that must show no violation)."""
    header = ["runs", "safety held", "CPIH runs within the bound", "of them safe",
              "CPIH violations within the bound"]
    out: list[str] = []
    for key, title, label in (("per_dimension", "Per dimension", "d"),
                              ("per_imprecision", "Per imprecision", "imprecision"),
                              ("per_strategy", "Per Byzantine strategy", "strategy"),
                              ("per_fault_kind", "Per fault kind", "fault")):
        rows_in = doc.get(key)
        if not rows_in:
            continue
        rows = []
        for name, r in rows_in.items():
            shown = name.replace("_", " ") + (" (OS)" if name in _OS_KINDS else "")
            rows.append([shown, number(r.get("runs")), number(r.get("safe")),
                         number(r.get("cpih_within_bound")),
                         number(r.get("cpih_safe_within_bound")),
                         number(r.get("cpih_violations"))])
        out += [f"<h2>{title}</h2>",
                table(rows, [label, *header], key.replace("_", "-"),
                      numeric=tuple(range(1, 6)))]
    return out


def _network_note(doc: Mapping[str, Any]) -> str:
    """Where the distributed runs' link faults came from, and netem's availability."""
    parts = []
    if doc.get("distributed"):
        parts.append(
            "Runs over Zenoh: the router and every agent in network namespaces of their own; "
            "link faults marked (OS) are made by the kernel (a veth link taken down, a "
            "blackhole route for one direction)." if doc.get("netns") else
            "Runs over Zenoh on the host loopback: link faults applied by the agents "
            "(application layer).")
        parts.append(f"Reports lost: {number(doc.get('lost_reports', 0))}.")
    if doc.get("netem"):
        parts.append(f"tc netem: {doc['netem']}.")
    if doc.get("deadline_runs"):
        parts.append(f"{number(doc['deadline_runs'])} runs stopped at their deadline "
                     f"({doc.get('run_deadline')} CPU seconds each): not judged; cpih campaign "
                     "--resume with a bigger --run-deadline judges them.")
    if doc.get("complete") is False:
        planned = doc.get("planned", {})
        parts.append(f"Stopped early (--stop-after): {number(doc.get('runs'))} of "
                     f"{number(planned.get('in_process', 0) + planned.get('distributed', 0))}"
                     " planned runs done; cpih campaign --resume finishes it.")
    return f'<p id="network">{_e(" ".join(parts))}</p>' if parts else ""


def render_campaign_report(out_dir: str | Path) -> str:
    """The report of the campaign in ``out_dir`` (``campaign.json``) as one HTML string."""
    out = Path(out_dir)
    doc: dict[str, Any] = json.loads((out / "campaign.json").read_text(encoding="utf-8"))
    rule_rows, rule_header, cross, cross_header = _campaign_tables(doc)
    failures = _failures(doc, out)
    bad = int(doc.get("cpih_violations_within_bound", 0))
    verdict = "fail" if bad else "pass"
    sentence = (f"CPIH left the hull within the resilience bound in {plural(bad, 'run')}; "
                f"each has a reproducer below." if bad else
                f"No CPIH run within the resilience bound left the hull, over "
                f"{plural(int(doc.get('runs', 0)), 'run')} with "
                f"{plural(sum(doc.get('faults_by_kind', {}).values()), 'fault')} injected.")
    body = [f"<h1>Campaign, seed {number(doc.get('seed'))}</h1>",
            f'<p class="sub">{plural(int(doc.get("in_process", 0)), "run")} in-process, '
            f'{number(doc.get("distributed", 0))} over Zenoh, in '
            f'{_e(seconds(doc.get("seconds")))}; faults by kind: '
            f'{_e(count_of(doc.get("faults_by_kind", {})))}</p>',
            f'<div class="verdict-box"><div id="verdict" class="{verdict}" '
            f'data-verdict="{verdict}">{verdict}</div><p id="verdict-sentence">{_e(sentence)}</p>'
            "</div>",
            _network_note(doc),
            '<p id="bound">The bound: an agent is <em>within the resilience bound</em> when '
            "it has at most ceil(n / (d + 1)) - 1 Byzantine agents among its n neighbours "
            "(itself included) in dimension d, the sharp bound of CPIH. CPIH must keep every "
            "normal state inside the hull of the normal initial states in every run within "
            "the bound, whatever the faults; outside it, and for the baseline rules, "
            "violations are expected.</p>",
            "<h2>Per rule</h2>", table(rule_rows, rule_header, "per-rule",
                                       numeric=tuple(range(1, 7))),
            *_dimension_tables(doc),
            "<h2>Per rule and fault kind</h2>",
            "<p>Each cell: runs that violated safety / runs with that kind of fault (a run "
            "may have several kinds).</p>",
            table(cross, cross_header, "per-fault", numeric=tuple(range(1, len(cross_header)))),
            "<h2>Every failure</h2>",
            "<p>Runs in which safety was violated (expected for the baseline rules; a CPIH run "
            "within the bound here is a bug) or that could not be judged, with the command "
            "that reproduces each.</p>",
            table(failures, ["run", "transport", "rule", "within the bound", "faults",
                             "largest distance outside the hull", "reproduce with"],
                  "failures", numeric=(0, 5)),
            *_distributed_runs(doc, out)]
    return _page(f"campaign {doc.get('seed')}: {verdict}", "\n".join(body))


def write_campaign_report(out_dir: str | Path) -> Path:
    """Write ``out_dir/report.html`` for a campaign; return its path."""
    path = Path(out_dir) / "report.html"
    path.write_text(render_campaign_report(out_dir), encoding="utf-8")
    return path
