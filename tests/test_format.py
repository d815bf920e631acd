"""The formatter against references written from what it promises: numbers read back to within
their significant digits, id lists read back to the same set, nothing prints as a Python value."""

from __future__ import annotations

import re
from decimal import Decimal

from hypothesis import given
from hypothesis import strategies as st

from cpih_net.format import ids, number, percent, seconds, summary_line, verdict_sentence
from tests.browser import raw_values

_SUPER = str.maketrans("⁻⁰¹²³⁴⁵⁶⁷⁸⁹", "-0123456789")


def read_back(text: str) -> Decimal:
    """The value a reader takes from :func:`number`'s text."""
    text = text.replace("−", "-").replace(",", "")
    m = re.fullmatch(r"(-?[\d.]+ × )?(-?)10([⁻⁰¹²³⁴⁵⁶⁷⁸⁹]+)", text)
    if m:
        mantissa = Decimal(m.group(1)[:-3]) if m.group(1) else Decimal(-1 if m.group(2) else 1)
        return mantissa * Decimal(10) ** int(m.group(3).translate(_SUPER))
    return Decimal(text)


@given(st.floats(allow_nan=False, allow_infinity=False, width=64))
def test_numbers_read_back_within_their_digits(x: float) -> None:
    text = number(x)
    assert "e" not in text and raw_values(text) == []
    significant = re.sub(r"\D", "", text.split("×")[0]).lstrip("0")
    assert len(significant) <= max(3, len(f"{abs(round(x)):d}"))
    error = abs(read_back(text) - Decimal(x))
    scientific = "10" in text and ("×" in text or not 1e-3 <= abs(x) < 1e6)
    assert error <= Decimal(0.05 if scientific else 0.005) * abs(Decimal(x)) + Decimal(
        0.0005 if not scientific and abs(x) >= 1e-3 else 0)


@given(st.integers(-10**12, 10**12))
def test_integers_print_in_full(n: int) -> None:
    assert int(number(n).replace(",", "").replace("−", "-")) == n


def read_ids(text: str) -> set[int]:
    out: set[int] = set()
    for part in re.sub(r"^[a-z]+ ", "", text).split(", "):
        lo, _, hi = part.partition("–")
        out.update(range(int(lo), int(hi or lo) + 1))
    return out


@given(st.sets(st.integers(0, 60), min_size=1))
def test_id_ranges_read_back_to_the_same_set(values: set[int]) -> None:
    text = ids(sorted(values, reverse=True), "agent")
    assert read_ids(text) == values
    assert text.startswith("agent " if len(values) == 1 else "agents ")
    assert "[" not in text


def test_nothing_is_a_dash() -> None:
    assert number(None) == number(float("nan")) == number("") == percent(None) == "—"
    assert seconds(None) == ids([]) == "—"


def test_hostile_summary_values_do_not_crash_the_sentence() -> None:
    # a summary rebuilt from a damaged or hostile file: wrong types, missing fields
    text = verdict_sentence({"verdict": "fail", "rounds": "many",
                             "safety": {"held": False, "max_violation": float("inf")},
                             "agreement": {"held": None, "final_diameter": "x"}})
    assert text.startswith("Fail: safety was violated from round —")
    assert "∞" in text and raw_values(text) == []
    line = summary_line({})
    assert line.startswith("unknown | rule —") and raw_values(line) == []
