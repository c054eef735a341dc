"""The one report writer: ``nocsforge evaluate`` (metrics.md / .html), ``nocsforge assets``
(index.md / .html), the studies (``audit``, ``transfer``, the estimators study), ``gap``, ``fit``
and the dataset browser ``view``.

A :class:`Report` is a list of blocks (headings, paragraphs, bullet lists, tables, figures,
galleries of cards, a browser of tiles) rendered two ways from the same content: Markdown
(figures as PNG files in ``figures/`` next to it) and one HTML page that fetches nothing: the
same PNGs embedded as base64 (``embed=True``, the default: a single self-contained file) or
linked by relative path to the PNG files beside it (``embed=False``, for pages of hundreds of
images), inline CSS, and no script except the few lines that filter a browser's tiles and
open one in a dialog (only on a page with a browser; :mod:`nocsforge_core.report_browser`).
Figures are drawn with matplotlib's object API on the Agg canvas (no pyplot, no global state); :func:`png_bytes` turns one into the bytes a figure
block holds. :func:`write_csv` / :func:`write_json` store every number (JSON: NaN as null),
:func:`write_text` any other text file of a report. Every file is written atomically
(:mod:`nocsforge_core.files`), so an interrupted run never leaves half a report behind.

Numbers are AP in [0, 1] in the data files and percent in the tables and plots.
"""
from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from nocsforge_core.files import atomic_write_bytes, atomic_write_text, to_jsonable
from nocsforge_core.report_browser import BROWSER_CSS, BROWSER_JS, Tile, browser_html

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn: writing tables stays cheap to import
    from matplotlib.figure import Figure

_PALETTE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
            "tab:gray", "tab:olive", "tab:cyan")


# ----------------------------------------------------------------------------- formatting

def pct(x: float | None, digits: int = 1) -> str:
    """AP in [0, 1] -> ``"12.3"`` (percent); None / NaN -> ``"-"``."""
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:.{digits}f}"


def mean_std(mean: float | None, std: float | None, n: int | None = None) -> str:
    """``"54.1 ± 1.2"`` in percent (std omitted when undefined, e.g. one seed)."""
    if mean is None or not math.isfinite(mean):
        return "-"
    s = pct(mean)
    if std is not None and math.isfinite(std):
        s += f" ± {pct(std)}"
    return s + (f" (n={n})" if n is not None else "")


def signed_interval(stats: Mapping[str, Any]) -> str:
    """A paired difference as ``"+2.1 ± 0.8 [+0.3, +3.9] *"`` (percent points; ``*`` when the
    interval excludes 0); mean only when the interval is undefined (fewer than 2 pairs)."""
    m = stats.get("mean")
    if m is None or not math.isfinite(m):
        return "-"
    s = f"{100 * m:+.1f}"
    sd, lo, hi = stats.get("std"), stats.get("ci_low"), stats.get("ci_high")
    if sd is not None and math.isfinite(sd):
        s += f" ± {100 * sd:.1f}"
    if lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
        s += f" [{100 * lo:+.1f}, {100 * hi:+.1f}]"
    if stats.get("significant"):
        s += " *"
    return s


def write_text(path: str | Path, text: str) -> Path:
    """A text file of a report (UTF-8), written atomically; its folder is created."""
    path = Path(path)
    atomic_write_text(path, text)
    return path


def write_json(path: str | Path, obj: Any) -> Path:
    """``obj`` as indented JSON (nocsforge_core.files.to_jsonable: numpy to Python, NaN as null)."""
    return write_text(path, json.dumps(to_jsonable(obj), indent=1, allow_nan=False) + "\n")


def write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Rows of dicts -> CSV; columns in first-seen order; None / NaN as empty cells."""
    fields: dict[str, None] = {}
    for r in rows:
        fields.update(dict.fromkeys(r))
    buf = io.StringIO(newline="")  # the csv module's own line ends (\r\n), as a file opened with newline=""
    w = csv.DictWriter(buf, fieldnames=list(fields))
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v)
                    for k, v in to_jsonable(dict(r)).items()})
    return write_text(path, buf.getvalue())


# ----------------------------------------------------------------------------- documents

@dataclass(frozen=True)
class Card:
    """One tile of a :meth:`Report.gallery`: an image with a few lines of facts under it.

    ``name``: the PNG's file name without ``.png`` (as :meth:`Report.figure`); ``png``: its
    bytes, or None for a card without an image; ``lines``: the facts, one a line; ``note``: a
    small grey line at the bottom (e.g. the source file); ``flagged``: drawn as a warning
    (e.g. a skipped mesh); ``alt``: the image's alternative text (default: the name)."""

    name: str
    png: bytes | None
    lines: Sequence[str]
    note: str = ""
    flagged: bool = False
    alt: str = ""


@dataclass
class Report:
    """An ordered document; add blocks, then :meth:`write`."""

    title: str
    blocks: list[tuple] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(("heading", level, text))

    def text(self, text: str) -> None:
        """A paragraph; inline ``code`` and **bold** are rendered in both formats."""
        self.blocks.append(("text", text))

    def bullets(self, items: Sequence[str]) -> None:
        self.blocks.append(("bullets", list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[Any]], caption: str = "") -> None:
        """Cells are shown as ``str(cell)``; a None cell is left blank (``| |`` in the Markdown)."""
        self.blocks.append(("table", [str(h) for h in header],
                            [[None if c is None else str(c) for c in r] for r in rows], caption))

    def figure(self, name: str, png: bytes, caption: str = "", alt: str = "", linked: bool = True) -> None:
        """A PNG (bytes); ``name`` becomes ``figures/<name>.png`` next to the Markdown.
        ``alt``: the image's alternative text (default: the caption, else the name).
        ``linked=False``: the PNG is written and embedded in the HTML but the Markdown does not
        show it (for a Markdown whose text is fixed, e.g. evaluate's metrics.md)."""
        _check_name(name)
        self.blocks.append(("figure", name, png, caption, alt or caption or name, linked))

    def gallery(self, cards: Sequence[Card]) -> None:
        """Cards side by side (one per item of a library); their PNGs go where figures go."""
        for c in cards:
            if c.png is not None:
                _check_name(c.name)
        self.blocks.append(("gallery", list(cards)))

    def browser(self, tiles: Sequence[Tile], filters: Sequence[str] = ()) -> None:
        """A grid of thumbnails with one drop-down per filter group in ``filters`` (its values:
        those of the tiles, in first-seen order); a tile opens to its detail picture."""
        for t in tiles:
            _check_name(t.name)
            for _text, href in t.links:
                if re.match(r"[a-z][a-z0-9+.-]*:", href, re.I) or href.startswith("//"):
                    raise ValueError(f"tile {t.name}: link {href!r} is not a relative path (the page fetches nothing)")
        self.blocks.append(("browser", list(tiles), list(filters)))

    def images(self) -> list[tuple[str, bytes]]:
        """(file name without .png, PNG bytes) of every picture the document shows."""
        out = [(b[1], b[2]) for b in self.blocks if b[0] == "figure"]
        out += [(c.name, c.png) for b in self.blocks if b[0] == "gallery" for c in b[1] if c.png is not None]
        for b in self.blocks:
            if b[0] == "browser":
                for t in b[1]:
                    out += [(n, png) for n, png in ((t.name, t.thumb), (f"{t.name}-detail", t.detail))
                            if png is not None]
        return out

    def markdown(self, figure_dir: str = "figures") -> str:
        """The document as Markdown, figures linked as ``<figure_dir>/<name>.png`` (next to
        the Markdown file when ``figure_dir`` is empty)."""
        prefix = f"{figure_dir}/" if figure_dir else ""
        out = [f"# {self.title}", ""]
        for b in self.blocks:
            kind = b[0]
            if kind == "heading":
                out += ["#" * b[1] + " " + b[2], ""]
            elif kind == "text":
                out += [b[1], ""]
            elif kind == "bullets":
                out += [f"- {item}" for item in b[1]] + [""]
            elif kind == "table":
                _, header, rows, caption = b
                if caption:
                    out += [caption, ""]
                out.append("| " + " | ".join(_md_cell(h) for h in header) + " |")
                out.append("|" + "---|" * len(header))
                out += [_md_row(r) for r in rows]
                out.append("")
            elif kind == "figure":
                _, name, _, caption, alt, linked = b
                if linked:
                    out += [f"![{alt}]({prefix}{name}.png)", ""]
                    if caption:
                        out += [f"*{caption}*", ""]
            elif kind == "gallery":
                for c in b[1]:
                    if c.png is not None:
                        out += [f"![{c.alt or c.name}]({prefix}{c.name}.png)", ""]
                    out += [f"- {line}" for line in c.lines] + ([f"- {c.note}"] if c.note else []) + [""]
            elif kind == "browser":
                out += ["| tile | facts | picture |", "|---|---|---|"]
                for t in b[1]:
                    facts = "; ".join([*t.lines, *(f"[{text}]({href})" for text, href in t.links)])
                    pic = f"[open]({prefix}{t.name}-detail.png)" if t.detail is not None else ""
                    out.append(_md_row([t.title, facts, pic]))
                out.append("")
        return "\n".join(out)

    def html(self, image_dir: str | None = None) -> str:
        """The page. ``image_dir``: None embeds every PNG (one self-contained file); a folder
        name (relative to the page, "" for beside it) links ``<image_dir>/<name>.png`` instead."""
        kinds = {b[0] for b in self.blocks}
        # The gallery's and browser's rules only where they are used: the other reports' pages stay as they were.
        css = _CSS + (_GALLERY_CSS if "gallery" in kinds else "") + (BROWSER_CSS if "browser" in kinds else "")

        def img(name: str, png: bytes, alt: str) -> str:
            if image_dir is None:
                return _img(png, alt)
            src = f"{image_dir}/{name}.png" if image_dir else f"{name}.png"
            return f'<img alt="{html.escape(alt)}" loading="lazy" src="{html.escape(src)}">'

        parts = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(self.title)}"
                 f"</title>\n<style>{css}</style></head><body>\n<h1>{html.escape(self.title)}</h1>"]
        for b in self.blocks:
            kind = b[0]
            if kind == "heading":
                parts.append(f"<h{b[1]}>{_inline(b[2])}</h{b[1]}>")
            elif kind == "text":
                parts.append(f"<p>{_inline(b[1])}</p>")
            elif kind == "bullets":
                parts.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b[1]) + "</ul>")
            elif kind == "table":
                _, header, rows, caption = b
                cap = f"<caption>{_inline(caption)}</caption>" if caption else ""
                head = "".join(f"<th>{_inline(h)}</th>" for h in header)
                body = "".join("<tr>" + "".join(f"<td>{_inline(c or '')}</td>" for c in r) + "</tr>" for r in rows)
                parts.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            elif kind == "figure":
                _, name, png, caption, alt, _linked = b
                parts.append(f"<figure>{img(name, png, alt)}"
                             + (f"<figcaption>{_inline(caption)}</figcaption>" if caption else "") + "</figure>")
            elif kind == "gallery":
                cards = []
                for c in b[1]:
                    pic = "" if c.png is None else img(c.name, c.png, c.alt or c.name)
                    facts = "".join(f"<div>{html.escape(line)}</div>" for line in c.lines)  # data, not markup
                    note = f'<div class="note">{html.escape(c.note)}</div>' if c.note else ""
                    # id: another page links a card as index.html#<name> (the dataset browser's asset links)
                    cards.append(f'<div class="card{" flagged" if c.flagged else ""}" id="{html.escape(c.name)}">'
                                 f"{pic}{facts}{note}</div>")
                parts.append('<div class="gallery">' + "".join(cards) + "</div>")
            elif kind == "browser":
                parts.append(browser_html(b[1], b[2], img))
        if "browser" in kinds:
            parts.append(f"<dialog id=\"tile-dialog\"><button class=\"close\" type=\"button\">close</button>"
                         f"<div class=\"body\"></div></dialog><script>{BROWSER_JS}</script>")
        parts.append("</body></html>\n")
        return "\n".join(parts)

    def write(self, out_dir: str | Path, stem: str = "report", figure_dir: str = "figures",
              embed: bool = True) -> dict[str, Path]:
        """Write ``<stem>.md``, ``<stem>.html`` and ``<figure_dir>/*.png`` (``figure_dir`` ""
        puts the PNGs next to the Markdown); returns their paths. ``embed=False``: the HTML
        links the PNG files instead of holding them (keep the folder together)."""
        out = Path(out_dir)
        fig_dir = out / figure_dir if figure_dir else out
        fig_dir.mkdir(parents=True, exist_ok=True)
        paths = {}
        for name, png in self.images():
            p = fig_dir / f"{name}.png"
            atomic_write_bytes(p, png)
            paths[f"figure:{name}"] = p
        paths["markdown"] = write_text(out / f"{stem}.md", self.markdown(figure_dir))
        paths["html"] = write_text(out / f"{stem}.html", self.html(None if embed else figure_dir))
        return paths


_CSS = ("body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
        "table{border-collapse:collapse;margin:0.8em 0;font-size:0.9em}"
        "th,td{border:1px solid #bbb;padding:3px 8px;text-align:right}th{background:#eee}"
        "td:first-child,th:first-child{text-align:left}caption{caption-side:top;text-align:left;padding:4px 0;"
        "font-style:italic}code{background:#f3f3f3;padding:0 3px}img{max-width:100%}figcaption{font-style:italic}")


_GALLERY_CSS = (".card{display:inline-block;margin:6px;padding:6px;border:1px solid #bbb;vertical-align:top;"
                "width:490px;font-size:0.85em}.flagged{background:#fee}.note{color:#666;font-size:0.85em;"
                "word-break:break-all}")


def _check_name(name: str) -> None:
    if not re.fullmatch(r"[A-Za-z0-9_.+-]+", name):
        raise ValueError(f"figure name {name!r}: use letters, digits and _ . + - only (it is a file name)")


def _img(png: bytes, alt: str) -> str:
    """An ``<img>`` holding the PNG itself (base64): the page needs no file beside it."""
    return f"<img alt=\"{html.escape(alt)}\" src=\"data:image/png;base64,{base64.b64encode(png).decode('ascii')}\">"


def _md_cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


def _md_row(cells: Sequence[str | None]) -> str:
    """``| a | b |``; a blank (None) cell is one space between its bars, as written by hand."""
    return "|" + "".join(" |" if c is None else f" {_md_cell(c)} |" for c in cells)


def _inline(s: str) -> str:
    """Escape HTML, then render `code`, **bold** and [text](relative/link) (the only Markdown the
    reports use; a link with a scheme stays text: a page links only the files beside it)."""
    s = html.escape(s)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\[([^\]]+)\]\(((?![a-zA-Z][a-zA-Z0-9+.-]*:|//)[^)\s]+)\)", r'<a href="\2">\1</a>', s)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)


# ----------------------------------------------------------------------------- figures

def png_bytes(fig: Figure, dpi: int = 90) -> bytes:
    """A matplotlib figure as PNG bytes (what :meth:`Report.figure` takes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _figure(width: float, height: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def seed_points_figure(panels: Mapping[str, Mapping[str, Sequence[float]]], title: str = "",
                       ylabel: str = "AP, %") -> bytes:
    """One panel per metric: for each group (variant / domain) the value of every seed as a
    point and the mean with a +-1 std error bar. panels: metric -> group -> values in [0, 1]
    (NaN skipped)."""
    names = list(panels)
    cols = min(len(names), 4)
    rows = max(1, math.ceil(len(names) / cols))
    fig = _figure(3.2 * cols, 2.9 * rows)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, metric in zip(axes, names):
        groups = list(panels[metric])
        for k, g in enumerate(groups):
            v = 100 * np.asarray([x for x in panels[metric][g] if x is not None], float)
            v = v[np.isfinite(v)]
            colour = _PALETTE[k % len(_PALETTE)]
            if len(v):
                # Seeds spread sideways a little so that equal values stay visible.
                offsets = np.linspace(-0.12, 0.12, len(v)) if len(v) > 1 else np.zeros(1)
                ax.scatter(k + offsets, v, s=14, color=colour, alpha=0.6, zorder=2)
                ax.errorbar(k + 0.28, v.mean(), yerr=v.std(ddof=1) if len(v) > 1 else 0.0, fmt="o",
                            color=colour, capsize=3, zorder=3)
        ax.set_xticks(range(len(groups)), groups, rotation=30, ha="right", fontsize="small")
        ax.set_title(metric, fontsize="medium")
        ax.grid(True, axis="y", alpha=0.4)
        ax.set_ylabel(ylabel)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    return png_bytes(fig)


def heatmap_figure(panels: Mapping[str, np.ndarray], row_labels: Sequence[str], col_labels: Sequence[str],
                   title: str = "", cbar_label: str = "delta AP, points") -> bytes:
    """Annotated diverging heatmaps (one panel each) of (rows, cols) matrices in [0, 1] units,
    shown in points; a shared colour scale symmetric about 0; NaN cells blank."""
    names = list(panels)
    mats = [100 * np.asarray(panels[n], float) for n in names]
    finite = np.concatenate([m[np.isfinite(m)] for m in mats]) if mats else np.zeros(0)
    vmax = max(float(np.abs(finite).max()) if finite.size else 1.0, 0.5)
    cols = min(len(names), 3)
    rows = max(1, math.ceil(len(names) / cols))
    fig = _figure(0.75 * len(col_labels) * cols + 2.0, (0.45 * len(row_labels) + 1.3) * rows)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    image = None
    for ax, name, m in zip(axes, names, mats):
        image = ax.imshow(np.ma.masked_invalid(m), cmap="RdBu", vmin=-vmax, vmax=vmax, aspect="auto")
        ax.set_xticks(range(len(col_labels)), col_labels, rotation=30, ha="right", fontsize="small")
        ax.set_yticks(range(len(row_labels)), row_labels, fontsize="small")
        for (i, j), v in np.ndenumerate(m):
            if np.isfinite(v):
                ax.text(j, i, f"{v:+.1f}", ha="center", va="center", fontsize="x-small",
                        color="white" if abs(v) > 0.6 * vmax else "black")
        ax.set_title(name, fontsize="medium")
    for ax in axes[len(names):]:
        ax.set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=list(axes[:len(names)]), label=cbar_label, shrink=0.8)
    if title:
        fig.suptitle(title)
    return png_bytes(fig)


def curves_figure(panels: Sequence[tuple[str, np.ndarray, Mapping[str, tuple[np.ndarray, np.ndarray]]]],
                  title: str = "", xlims: Sequence[tuple[float, float]] | None = None) -> bytes:
    """AP-versus-threshold curves: one panel per (xlabel, thresholds (T,), {label: (mean (T,),
    std (T,))}) in [0, 1] units; the mean as a line, +-1 std as a band."""
    fig = _figure(3.7 * len(panels), 3.2)
    axes = np.atleast_1d(fig.subplots(1, len(panels), squeeze=False)).ravel()
    for p, (ax, (xlabel, x, lines)) in enumerate(zip(axes, panels)):
        for k, (label, (mean, std)) in enumerate(lines.items()):
            colour = _PALETTE[k % len(_PALETTE)]
            mean, std = 100 * np.asarray(mean, float), 100 * np.asarray(std, float)
            ax.plot(x, mean, color=colour, label=label)
            if np.isfinite(std).any():
                ax.fill_between(x, mean - np.nan_to_num(std), mean + np.nan_to_num(std), color=colour, alpha=0.15,
                                linewidth=0)
        ax.set(xlabel=xlabel, ylim=(0, 100))
        if xlims is not None:
            ax.set_xlim(*xlims[p])
        ax.grid(True, alpha=0.4)
    axes[0].set_ylabel("mean AP over classes, %")
    axes[-1].legend(loc="best", fontsize="x-small")
    if title:
        fig.suptitle(title)
    return png_bytes(fig)


def forest_figure(panels: Mapping[str, Sequence[tuple[str, Mapping[str, Any]]]], title: str = "",
                  xlabel: str = "difference, AP points") -> bytes:
    """A forest plot: one panel per metric, one row per (label, stats) with the mean as a dot and
    the ``ci_low``-``ci_high`` interval as a bar (stats in [0, 1] units, shown in points, as
    :func:`signed_interval` reads them); a line at 0; filled where the interval excludes 0
    (``significant``), open otherwise; a row without an interval (fewer than 2 pairs) is its dot."""
    names = list(panels)
    rows = max((len(panels[n]) for n in names), default=1)
    cols = min(len(names), 3)
    nrows = max(1, math.ceil(len(names) / cols))
    fig = _figure(3.6 * cols + 1.2, (0.32 * rows + 1.2) * nrows)
    axes = np.atleast_1d(fig.subplots(nrows, cols, squeeze=False)).ravel()
    for ax, name in zip(axes, names):
        entries = list(panels[name])
        for k, (label, st) in enumerate(entries):
            y = len(entries) - 1 - k
            m, lo, hi = (st.get(x) for x in ("mean", "ci_low", "ci_high"))
            if m is None or not math.isfinite(m):
                continue
            colour = _PALETTE[k % len(_PALETTE)]
            if lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
                ax.plot([100 * lo, 100 * hi], [y, y], color=colour, linewidth=2)
            ax.plot([100 * m], [y], "o", color=colour, markerfacecolor=colour if st.get("significant") else "white")
        ax.axvline(0.0, color="black", linewidth=0.8)
        ax.set_yticks(range(len(entries)), [e[0] for e in reversed(entries)], fontsize="small")
        ax.set_ylim(-0.6, len(entries) - 0.4)
        ax.set_title(name, fontsize="medium")
        ax.set_xlabel(xlabel, fontsize="small")
        ax.grid(True, axis="x", alpha=0.4)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    return png_bytes(fig)
