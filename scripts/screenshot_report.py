#!/usr/bin/env python3
"""Render a nocsforge HTML page (``nocsforge view``'s ``index.html``, or any report) with headless
Chromium, check it, and write a PNG screenshot.

    python scripts/screenshot_report.py out/demo_view/index.html --png docs/view.png \
        --thumbnails 48 --plots 9

Checks (exit 1 naming each failure, 0 when all pass; 2 without Chromium):
- no console message (an uncaught script error is one) while the page loads;
- the page's script ran: every browser block's counter reads "N shown" with N its tiles;
- ``--thumbnails N``: exactly N thumbnail images in the tiles; ``--plots M``: M figures;
- no ``src`` or ``href`` reaches the network (http:, https:, //host), and every ``<img>`` is a
  data URI or a file that exists beside the page.
The network is kept off anyway (every host name resolves to nothing). Chromium: Debian's
``chromium`` package (installed by ``scripts/setup.sh``), or ``--chromium PATH``.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse


class _Page(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.refs: list[tuple[str, str, str]] = []  # (tag, attribute, value)
        self.thumbs = self.figures = self.tiles = 0
        self.counts: list[str] = []
        self._stack: list[tuple[str, str]] = []
        self._in_count = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = a.get("class") or ""
        for key in ("src", "href"):
            if a.get(key):
                self.refs.append((tag, key, a[key]))
        if tag == "div" and "tile" in cls.split():
            self.tiles += 1
        if tag == "figure":
            self.figures += 1
        if tag == "img" and self._stack and self._stack[-1][1] == "tile":
            self.thumbs += 1  # a tile's own image (the detail is inside its hidden .info)
        if tag == "span" and "count" in cls.split():
            self._in_count = True
        if tag not in ("img", "br", "meta", "input", "link"):
            self._stack.append((tag, "tile" if "tile" in cls.split() else cls))

    def handle_endtag(self, tag):
        if self._stack:
            self._stack.pop()
        if tag == "span":
            self._in_count = False

    def handle_data(self, data):
        if self._in_count:
            self.counts.append(data.strip())


def find_chromium(given: str | None) -> str | None:
    for name in ([given] if given else ["chromium", "chromium-browser", "google-chrome"]):
        path = shutil.which(name) if name else None
        if path:
            return path
    return None


def _chromium(binary: str, args: list[str], timeout: int) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="nocsforge-chromium-") as profile:
        cmd = [binary, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--hide-scrollbars",
               f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0",
               "--host-resolver-rules=MAP * ~NOTFOUND", "--virtual-time-budget=1000", *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def check(page: Path, png: Path | None, thumbnails: int | None, plots: int | None, chromium: str,
          width: int = 1280, height: int = 2000, timeout: int = 120) -> list[str]:
    """The failures (empty when the page passes); writes ``png`` when given."""
    page = page.resolve()
    url = page.as_uri()
    failures = []
    shot = []
    if png is not None:  # one launch: the DOM after the scripts ran, and the screenshot
        png = png.resolve()
        png.parent.mkdir(parents=True, exist_ok=True)
        shot = [f"--screenshot={png}", f"--window-size={width},{height}"]
    dom = _chromium(chromium, [*shot, "--dump-dom", url], timeout)
    if dom.returncode != 0:
        return [f"chromium exited {dom.returncode}: {dom.stderr.strip()[-300:]}"]
    failures += [f"console: {m}" for m in re.findall(r":CONSOLE[^\]]*\]\s*(.*)", dom.stderr)]
    p = _Page()
    p.feed(dom.stdout)
    for tag, key, value in p.refs:
        u = urlparse(value)
        if u.scheme in ("http", "https") or value.startswith("//") or (u.scheme and u.scheme not in ("data", "file")
                                                                        and len(u.scheme) > 1):
            failures.append(f"<{tag} {key}={value[:80]!r}> reaches outside the page's folder")
        elif tag == "img" and u.scheme != "data":
            target = (page.parent / unquote(u.path)).resolve()
            if not target.is_file():
                failures.append(f"<img src={value!r}>: {target} does not exist")
    shown = [int(c.split()[0]) for c in p.counts if re.fullmatch(r"\d+ shown", c)]
    if p.tiles and sum(shown) != p.tiles:
        failures.append(f"the filter script did not run or miscounted (counters {p.counts!r}, {p.tiles} tiles)")
    if thumbnails is not None and p.thumbs != thumbnails:
        failures.append(f"{p.thumbs} thumbnails, expected {thumbnails}")
    if plots is not None and p.figures != plots:
        failures.append(f"{p.figures} figures, expected {plots}")
    if png is not None and not png.is_file():
        failures.append(f"no screenshot written ({dom.stderr.strip()[-200:]})")
    print(f"{page}: {p.tiles} tiles, {p.thumbs} thumbnails, {p.figures} figures, {len(p.refs)} references"
          + (f"; screenshot {png}" if png is not None and png.is_file() else ""))
    return failures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("page", type=Path, help="the HTML page")
    ap.add_argument("--png", type=Path, default=None, help="write the screenshot here")
    ap.add_argument("--thumbnails", type=int, default=None, help="expected number of frame thumbnails")
    ap.add_argument("--plots", type=int, default=None, help="expected number of figures")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=2000)
    ap.add_argument("--chromium", default=None, help="the Chromium binary (default: chromium on PATH)")
    args = ap.parse_args(argv)
    if not args.page.is_file():
        print(f"screenshot_report: {args.page}: no such page", file=sys.stderr)
        return 2
    binary = find_chromium(args.chromium)
    if binary is None:
        print("screenshot_report: no chromium found (Debian: apt-get install chromium; scripts/setup.sh does)",
              file=sys.stderr)
        return 2
    failures = check(args.page, args.png, args.thumbnails, args.plots, binary, args.width, args.height)
    for f in failures:
        print(f"FAIL: {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
