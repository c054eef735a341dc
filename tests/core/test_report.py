"""The report writer's browser block, linked images and relative links: the page is well-formed,
fetches nothing, links only files that exist, and the Markdown lists the same tiles."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from nocsforge_core.report import Card, Report, Tile, _inline, forest_figure
from nocsforge_testing.html_pages import check_page


def _png(value: int) -> bytes:
    return cv2.imencode(".png", np.full((4, 6, 3), value, np.uint8))[1].tobytes()


def test_browser_page_links_its_pictures_and_filters(tmp_path):
    rep = Report("t")
    rep.figure("plot", _png(1))
    rep.browser([Tile("f1", _png(2), _png(3), "frame 1", ["mug 0.9 m"], {"category": ["mug"], "skips": ["no"]},
                      [("card", "../assets/index.html#m1")]),
                 Tile("f2", None, None, "frame 2", ["missing"], {"category": [], "skips": ["yes"]}, flagged=True)],
                ["category", "skips"])
    paths = rep.write(tmp_path, stem="index", embed=False)
    facts = check_page(paths["html"])
    assert facts.figures == 1 and facts.tiles == 2 and facts.thumbnails == 1
    html = paths["html"].read_text()
    assert 'src="figures/f1.png"' in html and 'src="figures/f1-detail.png"' in html and "base64" not in html
    assert '<option value="mug">mug</option>' in html and '<option value="yes">yes</option>' in html
    assert 'class="tile flagged"' in html and "<script>" in html and 'href="../assets/index.html#m1"' in html
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == ["f1-detail.png", "f1.png", "plot.png"]
    md = paths["markdown"].read_text()
    assert "| frame 1 | mug 0.9 m; [card](../assets/index.html#m1) | [open](figures/f1-detail.png) |" in md
    embedded = rep.html()  # the default: one self-contained page
    assert embedded.count("data:image/png;base64,") == 3 and "figures/" not in embedded


def test_a_report_without_a_browser_has_no_script_and_cards_have_anchors():
    rep = Report("t")
    rep.gallery([Card("model_1", _png(5), ["a mug"])])
    html = rep.html()
    assert "<script" not in html and 'id="model_1"' in html


@pytest.mark.parametrize("href", ["https://example.com/x", "//example.com/x", "javascript:alert(1)"])
def test_links_outside_the_page_are_refused(href):
    with pytest.raises(ValueError, match="not a relative path"):
        Report("t").browser([Tile("f", None, None, "x", links=[("bad", href)])])
    assert "<a " not in _inline(f"[bad]({href})")
    assert _inline("[ok](gap/report.html)") == '<a href="gap/report.html">ok</a>'


def test_forest_figure_draws_rows_with_and_without_intervals():
    png = forest_figure({"IoU50": [("a", {"mean": 0.02, "ci_low": -0.01, "ci_high": 0.05, "significant": False}),
                                   ("b", {"mean": -0.03, "ci_low": None, "ci_high": None}),
                                   ("c", {"mean": None})]}, "t")
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] > 50 and img.shape[1] > 100
