"""Looking at reports as a person does: a headless Chromium, and a parser of what it shows.

Debian's ``chromium`` package; the tests that need it skip with the reason where it is absent.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from typing import ClassVar

import pytest

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]

#: what a Python value looks like when it leaks into a page: a list or dict repr, None/True/
#: False as words, a float printed with all its digits
RAW_VALUE = re.compile(r"\[\d+, \d+|\{'|\bNone\b|\bTrue\b|\bFalse\b|\d\.\d{9,}|\de[+-]\d\d")


def chromium() -> str:
    """The browser executable, or skip the test."""
    for name in ("chromium", "chromium-browser"):
        exe = shutil.which(name)
        if exe:
            return exe
    pytest.skip("chromium is not installed (Debian: apt-get install -y chromium)")


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    profile = tempfile.mkdtemp(prefix="cpih-chromium-")
    try:
        return subprocess.run([chromium(), *FLAGS, f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=180, check=False)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def dump_dom(page: Path) -> str:
    """The DOM after the page loaded (scripts ran) in headless Chromium."""
    done = _run(["--dump-dom", page.resolve().as_uri()])
    assert done.returncode == 0, done.stderr[-800:]
    return done.stdout


def screenshot(page: Path, shot: Path, width: int = 1280, height: int = 1600) -> Path:
    """A PNG of the page's first ``width`` x ``height`` pixels."""
    done = _run([f"--screenshot={shot}", f"--window-size={width},{height}",
                 page.resolve().as_uri()])
    assert shot.is_file(), done.stderr[-800:]
    return shot


@dataclass
class Element:
    tag: str
    attrs: dict[str, str]
    parent: int | None
    text: list[str] = field(default_factory=list)


class Tree(HTMLParser):
    """Every element with its attributes and parent; the visible text (no script, no style)."""

    VOID: ClassVar[set[str]] = {"meta", "img", "br", "link", "input", "hr", "rect", "line", "path", "circle"}

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.elements: list[Element] = []
        self._stack: list[int] = []
        self.visible: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        parent = self._stack[-1] if self._stack else None
        self.elements.append(Element(tag, {k: v or "" for k, v in attrs}, parent))
        if tag not in self.VOID:
            self._stack.append(len(self.elements) - 1)

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        parent = self._stack[-1] if self._stack else None
        self.elements.append(Element(tag, {k: v or "" for k, v in attrs}, parent))

    def handle_endtag(self, tag: str) -> None:
        while self._stack:
            top = self.elements[self._stack.pop()].tag
            if top == tag:
                break

    def handle_data(self, data: str) -> None:
        inside = {self.elements[i].tag for i in self._stack}
        if not inside & {"script", "style"}:
            self.visible.append(data)
            if self._stack:
                self.elements[self._stack[-1]].text.append(data)

    def find(self, tag: str, cls: str | None = None, **attrs: str) -> list[int]:
        return [k for k, e in enumerate(self.elements) if e.tag == tag
                and (cls is None or cls in e.attrs.get("class", "").split())
                and all(e.attrs.get(a.replace("_", "-")) == v for a, v in attrs.items())]

    def children(self, index: int, tag: str) -> list[Element]:
        return [e for e in self.elements if e.parent == index and e.tag == tag]

    def text(self) -> str:
        return " ".join(self.visible)


def raw_values(text: str) -> list[str]:
    """Python values that leaked into the visible text of a page."""
    return [m.group(0) for m in RAW_VALUE.finditer(text)]


def not_blank(shot: Path, width: int, height: int, *, colour: bool = True) -> None:
    """The screenshot has the asked size and shows something: ink, variety and (``colour``)
    coloured pixels, as the timeline's spans are."""
    import numpy as np
    from PIL import Image

    with Image.open(shot) as image:
        assert image.size == (width, height)
        pixels = np.asarray(image.convert("RGB"), dtype=np.int16)[::4, ::4].reshape(-1, 3)
    ink = float(np.mean(pixels.min(axis=1) < 200))
    colourful = float(np.mean(pixels.max(axis=1) - pixels.min(axis=1) > 60))
    assert ink > 0.02, f"almost blank: {ink:.3f} of the pixels have ink"
    if colour:
        assert colourful > 0.005, "no colour: the timeline's spans are missing"
    assert len(np.unique(pixels, axis=0)) > 100
