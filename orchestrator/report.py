"""A self-contained HTML report of one run: verdicts, faults, a timeline, trajectories.

``write_report(out_dir)`` reads what a run left in its results directory (``summary.json``,
``trajectories.csv``, and, for distributed runs, ``history.jsonl`` and ``faults.jsonl``) and
writes ``report.html``: one file, no external resources (figures are embedded as base64 PNG,
styles are inline), so it can be mailed, archived or opened offline.

The page has stable element ids a test or a script can look for: ``verdict`` (the verdict
word, also in the ``data-verdict`` attribute), ``checks`` (safety and agreement),
``faults`` (one row per fault action), ``timeline`` (one row per round: who reported, who was
missing, down or recovered, and which faults were active), ``rejections`` (messages dropped by
reason), ``evidence`` (equivocation evidence) and one ``<img>`` per figure with ids
``fig-trajectories``, ``fig-diameter`` and ``fig-timeline``.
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

from orchestrator.history import read_history

__all__ = ["render_report", "write_report"]

_STYLE = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:70em;color:#222}
h1{margin-bottom:.2em} table{border-collapse:collapse;margin:.5em 0 1.5em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left;font-size:.9em}
th{background:#f3f3f3} .pass{background:#d9f2d9} .fail{background:#f8d0d0}
.unknown{background:#f7ecc7} #verdict{font-size:1.6em;padding:.3em .8em;display:inline-block}
img{max-width:100%;border:1px solid #ddd;margin:.5em 0}
"""


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figures(states: NDArray[np.float64] | None, byzantine: Sequence[int],
             summary: Mapping[str, Any], faults: Sequence[Mapping[str, Any]],
             rounds: Mapping[int, Mapping[str, Any]]) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: dict[str, str] = {}
    bad = set(byzantine)
    if states is not None and states.size:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        n, d = states.shape[1], states.shape[2]
        for i in range(n):
            style: dict[str, Any] = {"color": "crimson", "ls": ":"} if i in bad else {}
            if d >= 2:
                ax.plot(states[:, i, 0], states[:, i, 1], marker=".", ms=3, lw=1,
                        label=f"agent {i}{' (byz)' if i in bad else ''}", **style)
                ax.plot(states[0, i, 0], states[0, i, 1], "ko", ms=4)
            else:
                ax.plot(range(len(states)), states[:, i, 0], lw=1, label=f"agent {i}", **style)
        ax.set_xlabel("x0" if d >= 2 else "round")
        ax.set_ylabel("x1" if d >= 2 else "x0")
        ax.set_title("trajectories (black dots: initial states)")
        if n <= 12:
            ax.legend(fontsize=7)
        out["trajectories"] = _png(fig)
    history = summary.get("agreement", {}).get("diameter_history") or []
    if history:
        fig, ax = plt.subplots(figsize=(6, 3))
        ax.plot(range(len(history)), history, marker=".")
        ax.set_xlabel("round")
        ax.set_ylabel("diameter of normal states")
        out["diameter"] = _png(fig)
    total = int(summary.get("rounds", 0))
    if total:
        fig, ax = plt.subplots(figsize=(7, 0.6 + 0.35 * (len(faults) + 1)))
        labels = []
        faults = [f for f in faults if f.get("round") is not None]  # not the totals
        for k, f in enumerate(faults):
            start = int(f.get("round") or 1)
            stop = int(f.get("stop") or 0) or start + 1
            ax.barh(k, max(stop - start, 1), left=start, color="tab:orange"
                    if f.get("action") != "skip" else "lightgray")
            labels.append(f"{f.get('kind')} {f.get('action')}")
        missing = [r for r, rec in rounds.items() if rec.get("missing")]
        ax.scatter(missing, [len(faults)] * len(missing), color="crimson", marker="x")
        labels.append("rounds with lost reports")
        ax.set_yticks(range(len(labels)), labels, fontsize=7)
        ax.set_xlim(0.5, total + 1.5)
        ax.set_xlabel("round")
        out["timeline"] = _png(fig)
    return out


def _table(rows: Sequence[Sequence[Any]], header: Sequence[str], table_id: str) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f'<table id="{table_id}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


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
    faults = hist.faults
    verdict = str(summary.get("verdict", "unknown"))
    safety = summary.get("safety", {})
    agreement = summary.get("agreement", {})
    runtime = summary.get("runtime", {})
    figs = _figures(states, byzantine, summary, faults, hist.rounds)
    checks = _table([
        ["safety", "held" if safety.get("held") else "VIOLATED",
         f"max violation {safety.get('max_violation')}, first round "
         f"{safety.get('first_violation_round')}"],
        ["agreement", {True: "held", False: "VIOLATED", None: "not judged"}[
            agreement.get("held")], f"final diameter {agreement.get('final_diameter')} "
                                    f"(threshold {agreement.get('max_final_diameter')})"],
        ["resilience", "within bound" if summary.get("resilience", {}).get(
            "all_meet_sharp_bound") else "outside the sharp bound",
         f"byzantine {summary.get('byzantine')}"],
    ], ["property", "result", "detail"], "checks")
    fault_rows = [[f.get("round"), f.get("kind"), f.get("action"), f.get("targets"),
                   f.get("detail")] for f in faults]
    faults_html = _table(fault_rows, ["round", "kind", "action", "targets", "detail"], "faults")
    active_by_round: dict[int, list[str]] = {}
    for f in faults:
        if f.get("action") in ("inject", "armed"):
            active_by_round.setdefault(int(f.get("round") or 0), []).append(str(f.get("kind")))
    timeline_rows = [[r, rec.get("reported"), rec.get("missing"), rec.get("down"),
                      rec.get("recovered"), ", ".join(active_by_round.get(r, []))]
                     for r, rec in sorted(hist.rounds.items())]
    if not timeline_rows and states is not None:
        timeline_rows = [[r, "all (in-process)", [], [], [], ""] for r in range(1, len(states))]
    timeline = _table(timeline_rows, ["round", "reported", "missing", "down", "recovered",
                                      "faults starting"], "timeline")
    rejected: dict[str, int] = {}
    for counts in runtime.get("rejected_by_agents", {}).values():
        for reason, c in counts.items():
            rejected[reason] = rejected.get(reason, 0) + int(c)
    for reason, c in runtime.get("rejected_by_orchestrator", {}).items():
        rejected[f"{reason} (orchestrator)"] = int(c)
    rejections = _table(sorted(rejected.items()), ["reason", "messages dropped"], "rejections")
    evidence = _table([[e.get("culprit"), e.get("round"), e.get("receiver"),
                        e.get("reported_by")] for e in runtime.get("equivocation_evidence", [])],
                      ["culprit", "round", "receiver", "reported by"], "evidence")
    images = "".join(f'<h3>{name}</h3><img id="fig-{name}" alt="{name}" '
                     f'src="data:image/png;base64,{data}">' for name, data in figs.items())
    title = html.escape(f"cpih-net run {runtime.get('run_id', summary.get('scenario', {}).get('name', ''))}")
    lost = runtime.get("lost_reports", [])
    v = html.escape(verdict)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>{_STYLE}</style></head><body>
<h1>{title}</h1>
<p>rule <b>{html.escape(str(summary.get('rule')))}</b>, {summary.get('agents')} agents,
dimension {summary.get('dim')}, {summary.get('rounds')} rounds, seed {summary.get('seed')},
transport {html.escape(str(runtime.get('transport', 'in-process')))}</p>
<div id="verdict" class="{v}" data-verdict="{v}">{v}</div>
<h2>Checks</h2>{checks}
<p id="data-lost" data-lost="{len(lost)}">reports lost: {len(lost)}; recovered from caches:
{len(runtime.get('recovered_reports', []))}; history lines unreadable: {len(hist.bad_lines)}</p>
<h2>Faults</h2>{faults_html}
<h2>Timeline</h2>{timeline}
<h2>Rejected messages</h2>{rejections}
<h2>Equivocation evidence</h2>{evidence}
<h2>Figures</h2>{images}
<script>
// set by the browser once the page has loaded: how many embedded figures decoded
window.addEventListener("load", function () {{
  var ok = Array.prototype.filter.call(document.images, function (i) {{
    return i.complete && i.naturalWidth > 0; }}).length;
  document.body.setAttribute("data-figures-loaded", String(ok));
}});
</script>
</body></html>
"""


def write_report(out_dir: str | Path) -> Path:
    """Write ``out_dir/report.html``; return its path."""
    path = Path(out_dir) / "report.html"
    path.write_text(render_report(out_dir), encoding="utf-8")
    return path
