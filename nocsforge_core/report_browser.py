"""The browser block of :class:`nocsforge_core.report.Report`: a grid of thumbnail tiles with
drop-down filters, each opening to a larger picture in a dialog. Its CSS and its few lines of
script are inline (no library, nothing fetched); the page's images come through ``img``, the
report's embed-or-link choice."""
from __future__ import annotations

import html
import json
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence


@dataclass(frozen=True)
class Tile:
    """One tile of a :meth:`Report.browser`: a thumbnail that opens to a larger picture.

    ``name``: the thumbnail's file name without ``.png`` (the detail picture is
    ``<name>-detail.png``); ``thumb`` / ``detail``: PNG bytes or None; ``title``: the tile's
    caption; ``lines``: facts shown when it is opened; ``tags``: filter group -> the values
    this tile has (a tile shows when, for every group, the chosen value is among its values);
    ``links``: (text, relative href) shown when opened, e.g. asset cards; ``flagged``: drawn
    as a warning (e.g. a skipped frame)."""

    name: str
    thumb: bytes | None
    detail: bytes | None
    title: str
    lines: Sequence[str] = ()
    tags: Mapping[str, Sequence[str]] = field(default_factory=dict)
    links: Sequence[tuple[str, str]] = ()
    flagged: bool = False


BROWSER_CSS = (".filters{margin:0.6em 0}.filters label{margin-right:1em}.tiles{display:flex;flex-wrap:wrap;gap:6px}"
                ".tile{width:208px;border:1px solid #bbb;padding:3px;font-size:0.8em;cursor:pointer;background:#fff}"
                ".tile img{width:100%;display:block}.tile.flagged{background:#fee;border-color:#c66}"
                ".tile.hidden{display:none}.tile .info{display:none}#tile-dialog{max-width:95vw}"
                "#tile-dialog img{max-width:100%}#tile-dialog .close{float:right}.count{color:#666}")

# Filters the tiles by the drop-downs' values and opens a tile in the dialog; no library.
BROWSER_JS = """
(function(){
var dlg=document.getElementById('tile-dialog');
function apply(b){var sel=b.querySelectorAll('select');var n=0;
b.querySelectorAll('.tile').forEach(function(t){var tags=JSON.parse(t.dataset.tags);var ok=true;
sel.forEach(function(s){if(s.value&&(tags[s.name]||[]).indexOf(s.value)<0){ok=false;}});
t.classList.toggle('hidden',!ok);if(ok){n++;}});
b.querySelector('.count').textContent=n+' shown';}
document.querySelectorAll('.browser').forEach(function(b){
b.querySelectorAll('select').forEach(function(s){s.addEventListener('change',function(){apply(b);});});
b.querySelectorAll('.tile').forEach(function(t){t.addEventListener('click',function(){
dlg.querySelector('.body').innerHTML=t.querySelector('.info').innerHTML;dlg.showModal();});});
apply(b);});
dlg.querySelector('.close').addEventListener('click',function(){dlg.close();});
})();
"""


def browser_html(tiles: Sequence[Tile], filters: Sequence[str], img: Callable[[str, bytes, str], str]) -> str:
    """The HTML of one browser block; ``img(name, png, alt)`` gives an ``<img>``."""
    values: dict[str, dict[str, None]] = {f: {} for f in filters}
    for t in tiles:
        for f in filters:
            values[f].update(dict.fromkeys(str(v) for v in t.tags.get(f, ())))
    selects = "".join(
        f'<label>{html.escape(f)} <select name="{html.escape(f)}"><option value="">all</option>'
        + "".join(f'<option value="{html.escape(v)}">{html.escape(v)}</option>' for v in vals) + "</select></label>"
        for f, vals in values.items())
    out = []
    for t in tiles:
        tags = json.dumps({f: [str(v) for v in t.tags.get(f, ())] for f in filters}, sort_keys=True)
        thumb = img(t.name, t.thumb, t.title) if t.thumb is not None else ""
        detail = img(f"{t.name}-detail", t.detail, t.title) if t.detail is not None else ""
        facts = "".join(f"<div>{html.escape(line)}</div>" for line in t.lines)
        links = "".join(f'<div><a href="{html.escape(href)}">{html.escape(text)}</a></div>' for text, href in t.links)
        out.append(f'<div class="tile{" flagged" if t.flagged else ""}" data-tags="{html.escape(tags)}">{thumb}'
                   f"<div>{html.escape(t.title)}</div><div class=\"info\"><h3>{html.escape(t.title)}</h3>{detail}"
                   f"{facts}{links}</div></div>")
    return (f'<div class="browser"><div class="filters">{selects}<span class="count"></span></div>'
            f'<div class="tiles">{"".join(out)}</div></div>')


