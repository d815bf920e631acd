"""Numbers and words for people: one formatter for the CLI, the HTML reports and Markdown tables.

Every value a report shows goes through these functions, so a number reads the same wherever it
appears: a few significant digits, a unit where there is one, ``—`` for nothing, and id lists
as ranges ("agents 0–4").

Examples
--------
>>> number(6.391761280959791), number(3.417843767009939e-16), number(None)
('6.39', '3.4 × 10⁻¹⁶', '—')
>>> ids([0, 1, 2, 3, 4]), ids([1, 3, 4, 5], noun="agent"), ids([])
('0–4', 'agents 1, 3–5', '—')
>>> seconds(95.93), seconds(0.0141), plural(1, "round"), plural(12, "round")
('1 min 36 s', '14.1 ms', '1 round', '12 rounds')
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = [
    "NOTHING",
    "count_of",
    "ids",
    "number",
    "percent",
    "plural",
    "seconds",
    "summary_line",
    "verdict_sentence",
]

#: what a report shows where there is no value
NOTHING = "—"

_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _is_missing(value: Any) -> bool:
    return value is None or value == "" or (isinstance(value, float) and math.isnan(value))


def number(value: Any, digits: int = 3, unit: str = "") -> str:
    """A number with ``digits`` significant digits (``—`` for ``None``, ``NaN`` or ``""``).

    Integers print in full with thousands separators; magnitudes outside [10⁻³, 10⁶) print as
    ``m × 10ⁿ`` with two significant digits. ``unit`` follows after a space.

    Examples
    --------
    >>> number(0), number(12345), number(0.35355), number(100.0), number(2.5e-15)
    ('0', '12,345', '0.354', '100', '2.5 × 10⁻¹⁵')
    >>> number(1e-07), number(float("inf")), number(20, unit="ms"), number(True)
    ('10⁻⁷', '∞', '20 ms', 'yes')
    """
    if _is_missing(value):
        return NOTHING
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, str):
        try:
            value = float(value) if any(c in value for c in ".eE") else int(value)
        except ValueError:
            return value
    suffix = f" {unit}" if unit else ""
    if isinstance(value, int) or (isinstance(value, float) and value.is_integer()
                                  and abs(value) < 1e6):
        return f"{int(value):,}{suffix}"
    x = float(value)
    if math.isinf(x):
        return ("∞" if x > 0 else "−∞") + suffix
    magnitude = abs(x)
    if 1e-3 <= magnitude < 1e6:
        text = f"{x:.{digits}g}"
        if "e" in text:  # 1234.5 with 3 digits: print the rounded integer instead
            text = f"{round(x):,}"
        elif magnitude >= 1000:
            text = f"{float(text):,.0f}"
        return text.replace("-", "−") + suffix
    mantissa, exponent = f"{x:.1e}".split("e")
    power = "10" + str(int(exponent)).translate(_SUPERSCRIPT)
    if mantissa.lstrip("-") in ("1.0", "1"):
        text = ("−" if x < 0 else "") + power
    else:
        text = f"{mantissa.rstrip('0').rstrip('.')} × {power}".replace("-", "−", 1)
    return text + suffix


def percent(fraction: Any, digits: int = 2) -> str:
    """A fraction as a percentage (``0.571`` -> ``'57 %'``; ``—`` for nothing).

    Examples
    --------
    >>> percent(0.5714), percent(0.0004), percent(0), percent(None)
    ('57 %', '0.04 %', '0 %', '—')
    """
    if _is_missing(fraction):
        return NOTHING
    return number(100 * float(fraction), digits) + " %"


def seconds(value: Any) -> str:
    """A duration: ``ms`` under a second, ``s`` under a minute, then ``min`` and ``s``.

    Examples
    --------
    >>> seconds(0.000412), seconds(1.25), seconds(3725), seconds(None)
    ('0.412 ms', '1.25 s', '1 h 2 min', '—')
    """
    if _is_missing(value):
        return NOTHING
    x = float(value)
    if x < 1:
        return number(1000 * x, 3, "ms")
    if x < 60:
        return number(x, 3, "s")
    if x < 3600:
        return f"{int(x // 60)} min {round(x % 60):d} s"
    return f"{int(x // 3600)} h {round(x % 3600 / 60):d} min"


def plural(n: int, noun: str, nouns: str | None = None) -> str:
    """``1 round``, ``2 rounds`` (``nouns`` for an irregular plural)."""
    return f"{number(int(n))} {noun if n == 1 else nouns or noun + 's'}"


def count_of(mapping: Mapping[str, Any]) -> str:
    """``{"drop": 3, "crash": 1}`` -> ``'crash 1, drop 3'`` (sorted, zeros left out; ``—``)."""
    parts = [f"{k} {number(v)}" for k, v in sorted(mapping.items()) if v]
    return ", ".join(parts) or NOTHING


def ids(values: Iterable[Any], noun: str = "", nouns: str | None = None) -> str:
    """Integer ids as ranges: ``[0, 1, 2, 5]`` -> ``'0–2, 5'`` (with ``noun``: ``'agents 0–2, 5'``).

    Non-integer items are shown as they are, after the ranges; an empty list is ``—``.
    """
    items = list(values)
    numbers = sorted({int(v) for v in items if isinstance(v, int) and not isinstance(v, bool)})
    others = [str(v) for v in items if not (isinstance(v, int) and not isinstance(v, bool))]
    if not numbers and not others:
        return NOTHING
    parts: list[str] = []
    k = 0
    while k < len(numbers):
        j = k
        while j + 1 < len(numbers) and numbers[j + 1] == numbers[j] + 1:
            j += 1
        if j == k:
            parts.append(str(numbers[k]))
        elif j == k + 1:
            parts.extend([str(numbers[k]), str(numbers[j])])
        else:
            parts.append(f"{numbers[k]}–{numbers[j]}")
        k = j + 1
    parts.extend(others)
    text = ", ".join(parts)
    if not noun:
        return text
    many = len(numbers) + len(others) > 1
    return f"{(nouns or noun + 's') if many else noun} {text}"


def _agreement_clause(agreement: Mapping[str, Any]) -> str:
    final = agreement.get("final_diameter")
    initial = agreement.get("initial_diameter")
    bound = agreement.get("max_final_diameter")
    shrink = ""
    if isinstance(final, int | float) and isinstance(initial, int | float) and initial > 0:
        shrink = f" (from {number(initial)})" if number(initial) != number(final) \
            else " (unchanged)"
    if agreement.get("held") is None:
        return (f"agreement was not judged (the scenario sets no bound): final diameter "
                f"{number(final)}{shrink}")
    word = "held" if agreement["held"] else "was violated"
    relation = "≤" if agreement["held"] else ">"
    share = ""
    if isinstance(final, int | float) and isinstance(bound, int | float) and bound > 0:
        share = f", {percent(final / bound)} of it"
    return (f"agreement {word}: final diameter {number(final)}{shrink} {relation} the bound "
            f"{number(bound)}{share}")


def _safety_clause(safety: Mapping[str, Any]) -> str:
    worst, tol = safety.get("max_violation"), safety.get("tol")
    if safety.get("held"):
        if not worst:
            return "safety held: no normal agent ever left the hull of the normal initial states"
        return (f"safety held: the normal agents stayed within {number(worst)} of the hull of "
                f"their initial states (tolerance {number(tol)})")
    return (f"safety was violated from round {number(safety.get('first_violation_round'))}: "
            f"a normal agent went {number(worst)} outside the hull of the normal initial "
            f"states (tolerance {number(tol)})")


def verdict_sentence(summary: Mapping[str, Any]) -> str:
    """One sentence on a run's ``summary.json``: what held, by how much, against which bound.

    Examples
    --------
    >>> text = verdict_sentence({"verdict": "pass", "rounds": 12,
    ...     "safety": {"held": True, "max_violation": 3.4e-16, "tol": 1e-07},
    ...     "agreement": {"held": True, "initial_diameter": 9.8, "final_diameter": 6.39,
    ...                   "max_final_diameter": 100.0}})
    >>> print(text.split(": ", 1)[0])
    Pass after 12 rounds
    >>> print(text.split(": ", 1)[1].split("; ")[0])  # doctest: +NORMALIZE_WHITESPACE
    safety held: the normal agents stayed within 3.4 × 10⁻¹⁶ of the hull of
    their initial states (tolerance 10⁻⁷)
    >>> text.split("; ")[1]
    'agreement held: final diameter 6.39 (from 9.8) ≤ the bound 100, 6.4 % of it.'
    """
    word = str(summary.get("verdict", "unknown"))
    rounds = summary.get("rounds")
    head = word.capitalize() + (f" after {plural(int(rounds), 'round')}"
                                if isinstance(rounds, int) else "")
    return (f"{head}: {_safety_clause(summary.get('safety', {}))}; "
            f"{_agreement_clause(summary.get('agreement', {}))}.")


def summary_line(summary: Mapping[str, Any], *, elapsed: float | None = None,
                 where: str = "") -> str:
    """The one-line summary the CLI prints after a run (the same words as the reports).

    Examples
    --------
    >>> summary_line({"verdict": "pass", "rule": "cpih", "seed": 4, "rounds": 12,
    ...     "safety": {"held": True, "max_violation": 0.0},
    ...     "agreement": {"initial_diameter": 9.8, "final_diameter": 6.39}}, elapsed=95.9)
    'pass | rule cpih, seed 4, 12 rounds in 1 min 36 s | safety held (max excursion 0) | diameter 9.8 → 6.39'
    """
    safety = summary.get("safety", {})
    agreement = summary.get("agreement", {})
    first = safety.get("first_violation_round")
    held = "held" if safety.get("held") else f"violated from round {number(first)}"
    took = f" in {seconds(elapsed)}" if elapsed is not None else ""
    rounds = summary.get("rounds")
    parts = [
        str(summary.get("verdict", "unknown")),
        f"rule {summary.get('rule', NOTHING)}, seed {summary.get('seed', NOTHING)}, "
        f"{plural(int(rounds), 'round') if isinstance(rounds, int) else NOTHING}{took}",
        f"safety {held} (max excursion {number(safety.get('max_violation'))})",
        f"diameter {number(agreement.get('initial_diameter'))} → "
        f"{number(agreement.get('final_diameter'))}",
    ]
    empty = summary.get("empty_safe_region_rounds")
    if empty:
        parts.append(f"empty safe regions in {plural(int(empty), 'round')}")
    if where:
        parts.append(where)
    return " | ".join(parts)
