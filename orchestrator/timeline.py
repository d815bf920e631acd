"""The timeline of a run as inline SVG, in the spirit of Jepsen's ``timeline.html``.

One lane per agent, one for the router and one for the orchestrator; rounds run left to right.
Every fault of the run's schedule is one span (an SVG group ``g.fault`` holding one rectangle
per lane it hits); per round, marks show reports that were missing or recovered from a cache,
agents known to be down, and messages rejected, by reason. Every span and mark has a
``<title>``, which browsers show on hover. The SVG needs no script and no network.

:func:`build_timeline` turns what a results directory holds (``summary.json``, the history and
the fault journal) into a :class:`Timeline`; :func:`render_svg` draws it.

Stable hooks for tests and scripts: ``svg#timeline-svg``; ``g.lane[data-lane]`` (``agent-0``,
..., ``router``, ``orchestrator``); ``g.fault[data-kind][data-status]`` with
``rect[data-lane]`` children; ``g.mark[data-mark][data-lane][data-round]``; and
``g.violation[data-round]``, the first round in which safety was violated.
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from cpih_net.format import ids, number, plural

__all__ = [
    "FAULT_COLOURS",
    "Lane",
    "Mark",
    "Span",
    "Timeline",
    "action_words",
    "build_timeline",
    "describe_fault",
    "fault_schedule",
    "legend_html",
    "render_svg",
]

#: colour of each fault kind's spans
FAULT_COLOURS: Mapping[str, str] = {
    "crash": "#d62728", "pause": "#9467bd", "slow": "#8c564b", "drop": "#ff7f0e",
    "delay": "#bcbd22", "duplicate": "#17becf", "reorder": "#e377c2", "corrupt": "#7f7f7f",
    "partition": "#1f77b4", "router_restart": "#2ca02c", "orchestrator_crash": "#393b79",
    "netem": "#c7c7c7",
}
_MARKS: Mapping[str, tuple[str, str]] = {  # kind -> (colour, what it means)
    "missing": ("#b00020", "report missing: the round closed without it"),
    "recovered": ("#2e7d32", "report recovered from the agent's cache"),
    "down": ("#555555", "known to be down (liveliness token gone)"),
    "resume": ("#393b79", "a restarted orchestrator took over here"),
    "rejected": ("#e65100", "messages rejected"),
}
_INFRA_LANE = {"router_restart": "router", "netem": "router", "orchestrator_crash": "orchestrator"}


@dataclass(frozen=True)
class Lane:
    """One participant: ``key`` (``agent-3``, ``router``, ``orchestrator``) and its label."""

    key: str
    label: str
    role: str = "normal"


@dataclass(frozen=True)
class Span:
    """One fault: the lanes it hits, rounds ``start <= r < stop``, and what it was."""

    index: int
    kind: str
    lanes: tuple[str, ...]
    start: int
    stop: int
    title: str
    status: str = "injected"


@dataclass(frozen=True)
class Mark:
    """Something that happened on one lane in one round."""

    kind: str
    lane: str
    round: int
    title: str
    reason: str = ""
    count: int = 1


@dataclass(frozen=True)
class Timeline:
    """What :func:`render_svg` draws."""

    rounds: int
    lanes: tuple[Lane, ...]
    spans: tuple[Span, ...] = ()
    marks: tuple[Mark, ...] = ()
    notes: tuple[str, ...] = field(default=())
    #: the first round in which a normal agent left the hull (drawn as a red line), if any
    violation: int | None = None
    violation_title: str = ""


# --------------------------------------------------------------------------- building


def fault_schedule(summary: Mapping[str, Any]) -> list[Any]:
    """The resolved fault schedule of the run's scenario (as ``cpih run`` resolves it)."""
    scenario = summary.get("scenario")
    if not isinstance(scenario, Mapping) or not scenario.get("inject"):
        return []
    from cpih_net.sim.faults import resolve_schedule
    from cpih_net.sim.scenario import scenario_from_dict

    try:
        s = scenario_from_dict(dict(scenario))
        return list(resolve_schedule(s.inject, seed=s.seed, agents=s.agents, rounds=s.rounds))
    except (ValueError, TypeError, KeyError):  # a damaged summary: a report without spans
        return []


def describe_fault(spec: Any) -> str:
    """A fault in words: ``'drop on agent 0's links, Gilbert-Elliott bursts, rounds 2–9'``."""
    kind = str(spec.kind)
    start, stop = int(spec.start), int(getattr(spec, "stop", 0) or 0)
    when = (f"round {start}" if stop == start + 1 else f"rounds {start}–{stop - 1}") if stop \
        else f"from round {start}"
    targets = tuple(getattr(spec, "targets", ()) or ())
    peers = tuple(getattr(spec, "peers", ()) or ())
    if kind in ("crash", "pause", "slow"):
        who = f" {ids(targets, 'agent')}"
    elif kind == "partition":
        groups = [ids(g) for g in getattr(spec, "groups", ())]
        who = " cutting " + " | ".join(f"{{{g}}}" for g in groups) + " from the rest"
    elif kind in _INFRA_LANE:
        who = ""
    else:
        senders = ids(targets, "agent") if targets else "every agent"
        receivers = f" to {ids(peers, 'agent')}" if peers else ""
        who = f" on messages from {senders}{receivers}"
    how = {
        "drop": (f", p = {number(getattr(spec, 'p', 0))}" if getattr(spec, "model", "")
                 != "gilbert_elliott" else
                 f", Gilbert-Elliott bursts (p_bad = {number(getattr(spec, 'p_bad', 0))}, "
                 f"r_good = {number(getattr(spec, 'r_good', 0))})"),
        "delay": f", {number(getattr(spec, 'delay_ms', 0), unit='ms')} + up to "
                 f"{number(getattr(spec, 'jitter_ms', 0), unit='ms')} jitter",
        "slow": f", {number(getattr(spec, 'delay_ms', 0), unit='ms')} per round",
        "duplicate": f", p = {number(getattr(spec, 'p', 0))}",
        "reorder": f", p = {number(getattr(spec, 'p', 0))}",
        "corrupt": f", p = {number(getattr(spec, 'p', 0))}, "
                   f"{plural(int(getattr(spec, 'bytes', 1)), 'byte')} flipped",
        "router_restart": f", down {number(getattr(spec, 'down_ms', 0), unit='ms')}",
        "orchestrator_crash": f", down {number(getattr(spec, 'down_ms', 0), unit='ms')}",
        "netem": f" “{getattr(spec, 'netem', '')}”",
    }.get(kind, "")
    return f"{kind.replace('_', ' ')}{who}, {when}{how}"


def action_words(record: Mapping[str, Any]) -> str:
    """A ``faults.jsonl`` action in words: ``'round 3: SIGKILL (agent 1)'``."""
    action = str(record.get("action"))
    targets = record.get("targets") or []
    whom = f" ({ids(targets, 'agent')})" if targets else ""
    detail = str(record.get("detail", ""))
    what = {"armed": "armed in the agents", "skip": f"skipped: {detail}"}.get(
        action, detail or action)
    return f"round {record.get('round')}: {what}{whom}"


def _lanes_of(spec: Any, agents: int) -> tuple[str, ...]:
    kind = str(spec.kind)
    if kind in _INFRA_LANE:
        return (_INFRA_LANE[kind],)
    targets = tuple(int(t) for t in getattr(spec, "targets", ()) or ())
    if kind == "partition" or not targets:
        targets = tuple(range(agents))
    return tuple(f"agent-{i}" for i in sorted(set(targets)) if 0 <= i < agents)


def _rejected_marks(rounds: Mapping[int, Mapping[str, Any]]) -> list[Mark]:
    """Per-round rejections from the cumulative counts the reports carry."""
    marks: list[Mark] = []
    last: dict[str, dict[str, int]] = {}
    for r in sorted(rounds):
        record = rounds[r]
        per_lane: dict[str, Mapping[str, Any]] = {
            f"agent-{a}": c for a, c in (record.get("rejected") or {}).items()}
        if isinstance(record.get("rejected_by_orchestrator"), Mapping):
            per_lane["orchestrator"] = record["rejected_by_orchestrator"]
        for lane, counts in per_lane.items():
            before = last.get(lane, {})
            now = {str(k): int(v) for k, v in counts.items()}
            if any(now.get(k, 0) < v for k, v in before.items()):
                before = {}  # a restarted process counts from zero again
            for reason in sorted(now):
                new = now[reason] - before.get(reason, 0)
                if new > 0:
                    who = lane.replace("-", " ")
                    marks.append(Mark("rejected", lane, r, f"round {r}: {who} rejected "
                                      f"{plural(new, 'message')}: {reason}", reason, new))
            last[lane] = now
    return marks


def build_timeline(summary: Mapping[str, Any], rounds: Mapping[int, Mapping[str, Any]],
                   journal: Sequence[Mapping[str, Any]], resumes: Sequence[int] = ()) -> Timeline:
    """The timeline of a run.

    Parameters
    ----------
    summary : mapping
        ``summary.json``.
    rounds : mapping of int to mapping
        The history's ``round`` records (empty for an in-process run).
    journal : sequence of mapping
        The ``fault`` records of ``faults.jsonl``.
    resumes : sequence of int
        Rounds after which a restarted orchestrator took over.
    """
    agents = int(summary.get("agents", 0))
    total = int(summary.get("rounds", 0)) or max(rounds, default=0)
    byzantine = set(summary.get("byzantine", []))
    distributed = summary.get("runtime", {}).get("transport") == "zenoh" or bool(rounds)
    lanes = [Lane(f"agent-{i}", f"agent {i}" + (" (Byzantine)" if i in byzantine else ""),
                  "byzantine" if i in byzantine else "normal") for i in range(agents)]
    schedule = fault_schedule(summary)
    if distributed or any(s.kind in _INFRA_LANE for s in schedule):
        lanes += [Lane("router", "router", "infra"), Lane("orchestrator", "orchestrator", "infra")]
    actions: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    applied: dict[str, list[str]] = {}
    for rec in journal:
        if rec.get("round") is None:
            if rec.get("action") == "applied":
                applied.setdefault(str(rec.get("kind")), []).append(str(rec.get("detail", "")))
            continue
        actions.setdefault((str(rec.get("kind")), int(rec["round"])), []).append(rec)
    spans: list[Span] = []
    for k, spec in enumerate(schedule):
        start = int(spec.start)
        stop = int(getattr(spec, "stop", 0) or 0)
        if spec.kind in ("router_restart", "orchestrator_crash", "netem"):
            stop = start + 1
        stop = min(stop or total + 1, total + 1)
        lines = [describe_fault(spec)]
        status = "injected" if journal or not distributed else "scheduled"
        for r in (start, stop):
            for rec in actions.get((str(spec.kind), r), []):
                if rec.get("action") == "skip":
                    status = "skipped"
                lines.append(action_words(rec))
        if applied.get(str(spec.kind)):
            hits = sum(int(d.split()[0]) for d in applied[str(spec.kind)]
                       if d.split() and d.split()[0].isdigit())
            lines.append(f"every {spec.kind} fault of the run hit {plural(hits, 'message')}")
        if not journal:
            lines.append("simulated in-process" if not distributed else "no journal")
        if start <= total:
            spans.append(Span(k, str(spec.kind), _lanes_of(spec, agents), start,
                              max(stop, start + 1), "\n".join(lines), status))
    marks: list[Mark] = []
    for r in sorted(rounds):
        record = rounds[r]
        for kind in ("missing", "recovered", "down"):
            for a in record.get(kind) or []:
                marks.append(Mark(kind, f"agent-{a}", r, f"round {r}: agent {a}: "
                                  f"{_MARKS[kind][1]}"))
    marks += _rejected_marks(rounds)
    for r in resumes:
        marks.append(Mark("resume", "orchestrator", int(r) + 1,
                          f"round {int(r) + 1}: {_MARKS['resume'][1]} (after round {r})"))
    notes: tuple[str, ...] = ()
    if rounds and not any(rec.get("rejected") for rec in rounds.values()):
        notes = ("per-round rejections were not recorded by this run's orchestrator",)
    if not spans and not marks:
        notes += ("no fault was injected and nothing was missed, recovered or rejected: the "
                  "lanes are empty",)
    safety = summary.get("safety", {})
    first = safety.get("first_violation_round")
    violation = int(first) if isinstance(first, int) and not safety.get("held") else None
    title = (f"round {violation}: safety first violated (a normal agent "
             f"{number(safety.get('max_violation'))} outside the hull, at the worst)"
             if violation is not None else "")
    return Timeline(total, tuple(lanes), tuple(spans), tuple(marks), notes, violation, title)


# --------------------------------------------------------------------------- drawing

_LABEL_W = 150
_PLOT_W = 900
_TRACK_H = 11
_MARK_H = 14
_REJECT_H = 11
_AXIS_H = 26


def _tracks(spans: Sequence[Span], lane: str) -> dict[int, int]:
    """Stack overlapping spans on a lane: span index -> track (greedy, by start)."""
    ends: list[int] = []
    out: dict[int, int] = {}
    for span in sorted((s for s in spans if lane in s.lanes), key=lambda s: (s.start, s.index)):
        for t, end in enumerate(ends):
            if end <= span.start:
                ends[t] = span.stop
                out[span.index] = t
                break
        else:
            out[span.index] = len(ends)
            ends.append(span.stop)
    return out


def _esc(text: str) -> str:
    return html.escape(text, quote=True)


def render_svg(timeline: Timeline) -> str:
    """The timeline as one ``<svg>`` element (inline in an HTML page, or saved as ``.svg``)."""
    total = max(timeline.rounds, 1)
    cell = _PLOT_W / total
    x0 = _LABEL_W

    def x(r: float) -> float:
        return x0 + (r - 1) * cell

    tracks = {lane.key: _tracks(timeline.spans, lane.key) for lane in timeline.lanes}
    rejecting = {m.lane for m in timeline.marks if m.kind == "rejected"}
    heights = {k: 8 + _TRACK_H * max(1, 1 + max(t.values(), default=-1)) + _MARK_H
               + (_REJECT_H if k in rejecting else 0)
               for k, t in tracks.items()}
    tops: dict[str, float] = {}
    pad = 16.0 if timeline.violation is not None else 0.0  # room for the violation's label
    top_axis = _AXIS_H + pad
    y = top_axis
    for lane in timeline.lanes:
        tops[lane.key] = y
        y += heights[lane.key]
    height = y + _AXIS_H
    out: list[str] = [
        f'<svg id="timeline-svg" xmlns="http://www.w3.org/2000/svg" role="img" '
        f'viewBox="0 0 {x0 + _PLOT_W + 10:.0f} {height:.0f}" width="{x0 + _PLOT_W + 10:.0f}" '
        f'height="{height:.0f}" style="max-width:100%;height:auto" '
        f'font-family="system-ui,sans-serif" font-size="11">',
        "<title>timeline: faults and what they did, per round</title>",
    ]
    step = max(1, round(total / 24))
    for nice in (1, 2, 5, 10, 20, 25, 50, 100, 200, 250, 500, 1000, 2000, 5000):
        if nice >= step:
            step = nice
            break
    out.append('<g class="axis">')
    for r in range(1, total + 1):
        if r == 1 or r % step == 0:
            cx = x(r) + cell / 2
            out.append(f'<line x1="{cx:.1f}" y1="{top_axis - 4}" x2="{cx:.1f}" '
                       f'y2="{height - _AXIS_H + 4:.0f}" stroke="#e6e6e6"/>')
            for ty in (top_axis - 8, height - _AXIS_H + 16):
                out.append(f'<text x="{cx:.1f}" y="{ty:.0f}" text-anchor="middle" '
                           f'fill="#555">{r}</text>')
    out.append(f'<text x="{x0 - 8}" y="{top_axis - 8:.0f}" text-anchor="end" '
               f'fill="#555">round</text>')
    out.append("</g>")
    for k, lane in enumerate(timeline.lanes):
        top, h = tops[lane.key], heights[lane.key]
        fill = "#fbeaea" if lane.role == "byzantine" else "#f4f6fb" if lane.role == "infra" \
            else ("#ffffff" if k % 2 else "#fafafa")
        out.append(f'<g class="lane" data-lane="{lane.key}" data-role="{lane.role}">'
                   f'<rect x="0" y="{top:.1f}" width="{x0 + _PLOT_W:.0f}" height="{h}" '
                   f'fill="{fill}" stroke="#e0e0e0"/>'
                   f'<text x="{x0 - 8}" y="{top + h / 2 + 4:.1f}" text-anchor="end" '
                   f'fill="#222">{_esc(lane.label)}</text></g>')
    for span in timeline.spans:
        colour = FAULT_COLOURS.get(span.kind, "#999999")
        skipped = span.status == "skipped"
        out.append(f'<g class="fault" data-fault="{span.index}" data-kind="{_esc(span.kind)}" '
                   f'data-status="{span.status}"><title>{_esc(span.title)}</title>')
        for lane_key in span.lanes:
            if lane_key not in tops:
                continue
            t = tracks[lane_key][span.index]
            ry = tops[lane_key] + 4 + t * _TRACK_H
            rw = max((span.stop - span.start) * cell - 2, 2)
            style = (f'fill="none" stroke="{colour}" stroke-dasharray="3 2"' if skipped
                     else f'fill="{colour}" fill-opacity="0.85"')
            out.append(f'<rect class="span" data-lane="{lane_key}" x="{x(span.start) + 1:.1f}" '
                       f'y="{ry:.1f}" width="{rw:.1f}" height="{_TRACK_H - 2}" rx="2" {style}/>')
            label = span.kind.replace("_", " ") + (" (skipped)" if skipped else "")
            if rw > 7 * len(label):
                out.append(f'<text x="{x(span.start) + 4:.1f}" y="{ry + 8:.1f}" font-size="8.5" '
                           f'fill="{"#333" if skipped else "#fff"}">{_esc(label)}</text>')
        out.append("</g>")
    if timeline.violation is not None and 1 <= timeline.violation <= total:
        vx = x(timeline.violation)
        out.append(f'<g class="violation" data-round="{timeline.violation}"><title>'
                   f'{_esc(timeline.violation_title)}</title><rect x="{vx:.1f}" '
                   f'y="{top_axis - 2:.1f}" width="{max(cell, 2):.1f}" '
                   f'height="{height - _AXIS_H - top_axis + 4:.1f}" fill="#b00020" '
                   f'fill-opacity="0.10" stroke="#b00020" stroke-dasharray="4 3"/>'
                   f'<text x="{vx + max(cell, 2) / 2:.1f}" y="12" text-anchor="middle" '
                   f'fill="#b00020" '
                   f'font-weight="600">safety violated</text></g>')
    reasons = sorted({m.reason for m in timeline.marks if m.kind == "rejected"})
    slots = {reason: k for k, reason in enumerate(reasons)}
    for mark in timeline.marks:
        if mark.lane not in tops or not 1 <= mark.round <= total:
            continue
        colour = _MARKS[mark.kind][0]
        # status marks in one row under the spans, rejections in a row of their own below
        below = _REJECT_H if mark.lane in rejecting else 0
        my = tops[mark.lane] + heights[mark.lane] - _MARK_H / 2 - 1 - (
            0 if mark.kind == "rejected" else below)
        cx = x(mark.round) + cell / 2
        attrs = (f'class="mark" data-mark="{mark.kind}" data-lane="{mark.lane}" '
                 f'data-round="{mark.round}"' + (f' data-reason="{_esc(mark.reason)}"'
                                                 if mark.reason else ""))
        if mark.kind == "missing":
            shape = (f'<path d="M{cx - 4:.1f},{my - 4:.1f}l8,8m0,-8l-8,8" stroke="{colour}" '
                     f'stroke-width="2"/>')
        elif mark.kind == "recovered":
            shape = (f'<path d="M{cx:.1f},{my - 5:.1f}l5,5l-5,5l-5,-5z" fill="{colour}"/>')
        elif mark.kind == "down":
            shape = (f'<rect x="{cx - 4:.1f}" y="{my - 2:.1f}" width="8" height="4" '
                     f'fill="{colour}"/>')
        elif mark.kind == "resume":
            shape = (f'<path d="M{cx - 5:.1f},{my - 5:.1f}l9,5l-9,5z" fill="{colour}"/>')
        else:  # rejected: one small triangle per reason, side by side in the round's cell
            n = max(len(reasons), 1)
            width = min(cell - 2, 9.0 * n)
            px = x(mark.round) + (cell - width) / 2 + (slots[mark.reason] + 0.5) * width / n
            shade = _REASON_COLOURS[slots[mark.reason] % len(_REASON_COLOURS)]
            shape = (f'<path d="M{px:.1f},{my - 4:.1f}l3.5,7h-7z" fill="{shade}"/>')
        out.append(f"<g {attrs}><title>{_esc(mark.title)}</title>{shape}</g>")
    out.append("</svg>")
    return "\n".join(out)


_REASON_COLOURS = ("#e65100", "#6a1b9a", "#00838f", "#ad1457", "#558b2f", "#4e342e", "#283593")


def legend_html(timeline: Timeline) -> str:
    """A small HTML legend of the fault kinds and marks the timeline uses."""
    items: list[str] = []
    for kind in dict.fromkeys(s.kind for s in timeline.spans):
        items.append(f'<span class="key"><i style="background:{FAULT_COLOURS.get(kind, "#999")}">'
                     f'</i>{_esc(kind.replace("_", " "))}</span>')
    for kind in dict.fromkeys(m.kind for m in timeline.marks if m.kind != "rejected"):
        items.append(f'<span class="key"><i style="background:{_MARKS[kind][0]}"></i>'
                     f'{_esc(_MARKS[kind][1])}</span>')
    reasons = sorted({m.reason for m in timeline.marks if m.kind == "rejected"})
    for k, reason in enumerate(reasons):
        items.append(f'<span class="key"><i class="tri" style="border-bottom-color:'
                     f'{_REASON_COLOURS[k % len(_REASON_COLOURS)]}"></i>rejected: '
                     f'{_esc(reason)}</span>')
    if timeline.violation is not None:
        items.append('<span class="key"><i style="background:#f3d6da;border:1px dashed #b00020"></i>'
                     "first round in which safety was violated</span>")
    if any(s.status == "skipped" for s in timeline.spans):
        items.append('<span class="key"><i class="skipped"></i>skipped (with the reason)</span>')
    return '<p class="legend">' + " ".join(items) + "</p>"
