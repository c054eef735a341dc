"""Checks of an HTML page written by :class:`nocsforge_core.report.Report`, with the standard
library's ``html.parser``: well-formed (every element closed in order, void elements aside),
what it references (``src`` / ``href``), its figures and browser tiles."""
from __future__ import annotations

from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}


@dataclass
class PageFacts:
    refs: list[tuple[str, str, str]] = field(default_factory=list)  # (tag, attribute, value)
    figures: int = 0
    tiles: int = 0
    thumbnails: int = 0
    tile_tags: list[str] = field(default_factory=list)  # each tile's data-tags JSON
    text: list[str] = field(default_factory=list)


class _Checker(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[tuple[str, bool]] = []  # (tag, is a tile)
        self.facts = PageFacts()
        self.errors: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k in ("src", "href"):
            if a.get(k) is not None:
                self.facts.refs.append((tag, k, a[k]))
        classes = (a.get("class") or "").split()
        if tag == "figure":
            self.facts.figures += 1
        if tag == "img" and self.stack and self.stack[-1][1]:
            self.facts.thumbnails += 1
        is_tile = tag == "div" and "tile" in classes
        if is_tile:
            self.facts.tiles += 1
            self.facts.tile_tags.append(a.get("data-tags", ""))
        if tag not in VOID:
            self.stack.append((tag, is_tile))

    def handle_startendtag(self, tag, attrs):
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.stack.pop()

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1][0] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1][0] if self.stack else 'nothing'}")
            return
        self.stack.pop()

    def handle_data(self, data):
        if data.strip():
            self.facts.text.append(data.strip())


def check_page(path: Path) -> PageFacts:
    """Parse ``path``; AssertionError unless it is well-formed, starts with a doctype, fetches
    nothing from the network and every ``<img>`` it links exists beside it."""
    text = Path(path).read_text(encoding="utf-8")
    assert text.lstrip().lower().startswith("<!doctype html>"), f"{path}: no doctype"
    p = _Checker()
    p.feed(text)
    p.close()
    assert not p.errors, f"{path}: {p.errors[:5]}"
    assert not p.stack, f"{path}: unclosed {[t for t, _ in p.stack]}"
    for tag, key, value in p.facts.refs:
        u = urlparse(value)
        assert u.scheme not in ("http", "https", "ftp") and not value.startswith("//"), f"{path}: {tag} {key}={value}"
        if tag == "img" and u.scheme != "data":
            assert u.scheme == "", f"{path}: {value}"
            assert (Path(path).parent / unquote(u.path)).is_file(), f"{path}: <img src={value}> does not exist"
    return p.facts
