"""``nocsforge evaluate RESULTS``: the NOCS evaluation of a results folder.

Results format (the one NOCS, Wang et al. CVPR 2019, and SPD, Tian et al. ECCV 2020, write,
and ``nocsforge predict`` writes): one pickle per frame, named ``results_*.pkl``, holding a
dict (or a list of such dicts, as SPD also accepts) with

- ``gt_class_ids`` (G,) int, 1-based (1 bottle, 2 bowl, 3 camera, 4 can, 5 laptop, 6 mug; or the
  ids of another category set: ``--categories NAME_OR_YAML``, else the ``categories.yaml`` that
  ``nocsforge predict`` writes beside the results, else NOCS's six)
- ``gt_RTs`` (G, 4, 4): ``s R | t``, s the box diagonal folded into the 3x3 block, t metres,
  NOCS frame -> OpenCV camera frame
- ``gt_scales`` (G, 3): NOCS box extents (norm 1)
- ``gt_handle_visibility`` (G,) 0/1 (``handle_visibility`` is accepted too; when absent all
  handles count as visible, as in SPD's evaluate.py)
- ``pred_class_ids`` (P,), ``pred_RTs`` (P, 4, 4), ``pred_scales`` (P, 3), ``pred_scores`` (P,)

Other keys (``gt_bboxes``, ``pred_bboxes``, ...) are ignored; ``image_path`` names the frame:
the NOCS evaluation counts every frame once, so two results for one ``image_path`` (a results
file and a stale copy left in the folder, say) are an error naming both files, never a frame
counted twice (the same file reached twice, through a folder and by name, is read once).
Predictions with a NaN or infinite pose or size count as misses, with a warning naming the
file and how many. The published
NOCS and SPD ``results_*.pkl`` files read as they are (with
:func:`nocsforge_core.camera25.load_pickle`, Python 2 pickles included).

Outputs in ``--out``: ``metrics.json`` (every AP, per class and mean, curves included),
``metrics.md`` (the tables, one per IoU method, labelled, and the depth errors of
training.metrics.depth_errors, the diagnostic of an RGB-only model), ``ap_curves.png`` (AP
against the IoU, rotation and translation thresholds, per class and mean) and ``metrics.html``
(the tables and the curves in one self-contained page). The Markdown and the HTML are one
:class:`nocsforge_core.report.Report`.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from nocsforge_core.camera25 import load_pickle
from nocsforge_core.categories import NOCS, CategorySet, load_category_set
from nocsforge_core.category_set import CATEGORIES_FILE  # the set of a results folder (nocsforge predict)
from nocsforge_core.errors import ConfigError
from nocsforge_core.files import to_jsonable
from nocsforge_core.report import Report, png_bytes, write_text
from training.metrics import (DEPTH_STATS, IOU_METHOD_LABELS, IOU_METHODS, METRICS, APResult, FrameResult,
                              compute_ap_tables, depth_error_table)

REQUIRED_KEYS = ("gt_class_ids", "gt_RTs", "gt_scales", "pred_class_ids", "pred_RTs", "pred_scales", "pred_scores")
RESULTS_PATTERN = "results_*.pkl"
DEFAULT_IOU_METHODS = ("legacy", "aligned", "oriented")
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:pink", "tab:olive", "tab:purple")


def _colour(k: int):
    """The six NOCS colours, then matplotlib's tab20 for larger sets."""
    if k < len(_COLOURS):
        return _COLOURS[k]
    from matplotlib import colormaps

    return colormaps["tab20"]((k - len(_COLOURS)) % 20)


class ResultsFormatError(ValueError):
    """A results file that does not hold the NOCS results format; names the file and key."""


# ----------------------------------------------------------------------------- reading




def results_category_set(paths: str | Path | Sequence[str | Path], spec=None) -> CategorySet:
    """``spec`` (a set's name, YAML path or set) when given; else the ``categories.yaml`` of the
    first results folder (or of a results file's folder); else NOCS."""
    if spec is not None:
        return load_category_set(spec)
    first = Path(paths if isinstance(paths, (str, Path)) else next(iter(paths)))
    f = (first if first.is_dir() else first.parent) / CATEGORIES_FILE
    return load_category_set(f) if f.is_file() else NOCS


def load_results(paths: str | Path | Sequence[str | Path], categories: CategorySet | None = None) -> list[FrameResult]:
    """Frames of NOCS-format results, in sorted file order (the order NOCS / SPD use).

    paths: a folder (every ``results_*.pkl`` below it), a pickle file, or a list of these.
    Raises ``FileNotFoundError`` for a missing path or a folder without results and
    :class:`ResultsFormatError` naming the file and key for a malformed pickle. ``categories``:
    the set the class ids belong to (None: NOCS).
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    frames: list[FrameResult] = []
    first_source: dict[str, str] = {}  # image_path -> the results entry that first held it
    read: set[Path] = set()
    for path in _result_files([Path(p) for p in paths]):
        if path.resolve() in read:
            continue
        read.add(path.resolve())
        content = _read_pickle(path)
        if isinstance(content, dict):
            entries = [(content, str(path))]
        elif isinstance(content, list):
            entries = [(d, f"{path}[{i}]") for i, d in enumerate(content)]
        else:
            raise ResultsFormatError(f"{path}: holds a {type(content).__name__}; expected a dict of "
                                     f"NOCS results (or a list of them) with keys {list(REQUIRED_KEYS)}")
        nonfinite = 0
        for d, source in entries:
            frame = frame_from_dict(d, source, categories)
            image = d.get("image_path")
            if image is not None:
                key = image.decode("latin1") if isinstance(image, bytes) else str(image)
                if key in first_source:
                    raise ResultsFormatError(f"{source}: image_path {key!r} is also in {first_source[key]}; the "
                                             f"evaluation counts each frame once (remove the stale results file)")
                first_source[key] = source
            nonfinite += int(np.sum(~(np.all(np.isfinite(frame.pred_RTs), axis=(1, 2))
                                      & np.all(np.isfinite(frame.pred_scales), axis=1))))
            frames.append(frame)
        if nonfinite:
            print(f"warning: {path}: {nonfinite} prediction(s) with a NaN or infinite pose or size, counted as "
                  f"misses", file=sys.stderr)
    return frames


def _result_files(paths: list[Path]) -> list[Path]:
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(p.rglob(RESULTS_PATTERN), key=str)
            if not found:
                raise FileNotFoundError(f"{p}: no {RESULTS_PATTERN} files in this folder (expected NOCS "
                                        f"results pickles, e.g. results_real_test_scene_1_0000.pkl)")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such results file or folder")
    return files


def _read_pickle(path: Path):
    try:
        return load_pickle(path)  # Python 2 pickles (NOCS era) included
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad input file
        raise ResultsFormatError(f"{path}: not a readable pickle ({type(e).__name__}: {e})") from None


def frame_from_dict(d: dict, source: str, categories: CategorySet | None = None) -> FrameResult:
    """One :class:`FrameResult` from a NOCS results dict; ``source`` names it in errors."""
    if not isinstance(d, dict):
        raise ResultsFormatError(f"{source}: holds a {type(d).__name__}; expected a dict with keys {list(REQUIRED_KEYS)}")
    missing = [k for k in REQUIRED_KEYS if k not in d]
    if missing:
        raise ResultsFormatError(f"{source}: missing key {missing[0]!r} (a NOCS results dict holds "
                                 f"{list(REQUIRED_KEYS)}; this one has {sorted(map(str, d))})")
    hv = d.get("gt_handle_visibility", d.get("handle_visibility"))
    try:
        return FrameResult(gt_class_ids=d["gt_class_ids"], gt_RTs=d["gt_RTs"], gt_scales=d["gt_scales"],
                           pred_class_ids=d["pred_class_ids"], pred_RTs=d["pred_RTs"],
                           pred_scales=d["pred_scales"], pred_scores=d["pred_scores"],
                           gt_handle_visibility=hv, source=source,
                           categories=None if categories is None or categories is NOCS else categories)
    except ValueError as e:
        raise ResultsFormatError(str(e)) from None


# ----------------------------------------------------------------------------- outputs


def evaluate(frames: Sequence[FrameResult], out_dir: str | Path,
             iou_methods: Sequence[str] = DEFAULT_IOU_METHODS, curves: bool = True) -> dict:
    """Evaluate ``frames`` with each IoU method; write metrics.json, metrics.md, metrics.html and
    (``curves``) the AP curves to ``out_dir`` (created). Returns the JSON content (AP in [0, 1],
    NaN as None)."""
    if not len(frames):
        raise ValueError("evaluate: no frames to evaluate")
    methods = parse_iou_methods(iou_methods)
    results = {m: compute_ap_tables(frames, m) for m in methods}
    names = frames[0].category_set.names
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = _summary(frames, results, names)
    summary["depth"] = _rounded(depth_error_table(frames))
    write_text(out / "metrics.json", to_json(summary))
    # The curves are embedded in metrics.html only: metrics.md keeps its text, ap_curves.png lies beside it.
    evaluation_report(summary, plot_ap_curves(results, names) if curves else None).write(out, stem="metrics", figure_dir="")
    return summary


def to_json(summary: dict) -> str:
    """Indented JSON with each list of numbers on one line (curves stay readable)."""
    text = json.dumps(summary, indent=1, allow_nan=False)
    return re.sub(r"\[\s+([^\[\]{}\"]*?)\s+\]", lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]", text) + "\n"


def parse_iou_methods(methods: str | Sequence[str]) -> list[str]:
    """``"legacy,aligned"`` or a sequence -> checked list, in the given order, no repeats."""
    names = [m.strip() for m in methods.split(",")] if isinstance(methods, str) else list(methods)
    bad = [m for m in names if m not in IOU_METHODS]
    if bad or not names:
        raise ValueError(f"--iou: unknown IoU method(s) {bad}; choose from {', '.join(IOU_METHODS)}")
    return list(dict.fromkeys(names))


def _rounded(x, digits: int = 6):
    """A copy of plain JSON data (nocsforge_core.files.to_jsonable) with every float rounded."""
    if isinstance(x, dict):
        return {k: _rounded(v, digits) for k, v in x.items()}
    if isinstance(x, list):
        return [_rounded(v, digits) for v in x]
    return round(x, digits) if isinstance(x, float) else x


def _per_class(values: np.ndarray, mean, names: Sequence[str]) -> dict:
    return {**dict(zip(names, values)), "mean": mean}


def _summary(frames: Sequence[FrameResult], results: dict[str, APResult], names: Sequence[str] = NOCS.names) -> dict:
    first = next(iter(results.values()))
    methods = {}
    for name, r in results.items():
        d_cm, s_deg = len(r.shift_thresholds) - 1, len(r.degree_thresholds) - 1  # the sentinels
        methods[name] = {
            "label": IOU_METHOD_LABELS[name],
            "metrics": r.table(),
            "num_pose_gt": dict(zip(names, r.num_pose_gt)),
            "curves": {
                "iou": {"thresholds": r.iou_thresholds, "ap": _per_class(r.iou_ap, r.mean_iou_ap, names)},
                "degrees": {"thresholds": r.degree_thresholds[:-1], "at_cm": r.shift_thresholds[d_cm],
                            "ap": _per_class(r.pose_ap[:, :-1, d_cm], r.mean_pose_ap[:-1, d_cm], names)},
                "cm": {"thresholds": r.shift_thresholds[:-1], "at_degrees": r.degree_thresholds[s_deg],
                       "ap": _per_class(r.pose_ap[:, s_deg, :-1], r.mean_pose_ap[s_deg, :-1], names)},
            },
            "pose_grid": {"degree_thresholds": r.degree_thresholds, "shift_thresholds": r.shift_thresholds,
                          "ap": _per_class(r.pose_ap, r.mean_pose_ap, names)},
        }
    return _rounded(to_jsonable({
        "protocol": "NOCS / SPD evaluation: IoU matching (strict >) by score, pose matching among pairs "
                    f"matched at IoU > {first.pose_iou_threshold}, VOC all-point AP per class, mean over "
                    "classes with ground truth",
        "unit": "AP in [0, 1]; thresholds: IoU fraction, degrees, cm",
        "num_frames": len(frames),
        "category_set": frames[0].category_set.name,
        "categories": list(names),
        "num_gt": dict(zip(names, first.num_gt)),
        "num_pred": dict(zip(names, first.num_pred)),
        "num_invalid_pred": first.num_invalid_pred,
        "pose_iou_threshold": first.pose_iou_threshold,
        "iou_methods": list(results),
        "methods": methods,
    }))


def markdown_report(summary: dict) -> str:
    """The Markdown tables (AP in percent) of a :func:`evaluate` summary, one per IoU method
    (the text of metrics.md)."""
    return evaluation_report(summary).markdown(figure_dir="")


def evaluation_report(summary: dict, curves_png: bytes | None = None) -> Report:
    """The report of a :func:`evaluate` summary: the AP tables (percent), one per IoU method,
    the depth errors and the notes; ``curves_png`` (ap_curves.png) is shown in the HTML only."""
    names = list(METRICS)
    classes = summary.get("categories", list(NOCS.names))
    rep = Report("NOCS evaluation")
    rep.text(f"{summary['num_frames']} frames; ground truths / predictions per class: "
             + ", ".join(f"{c} {summary['num_gt'][c]}/{summary['num_pred'][c]}" for c in classes)
             + f"; {summary['num_invalid_pred']} predictions with an invalid pose (never matched).")
    for method in summary["iou_methods"]:
        m = summary["methods"][method]
        rep.heading(f"IoU: {method} - {m['label']}")
        rep.table(["class", *names],
                  [[f"**{row}**" if row == "mean" else row,
                    *("-" if m["metrics"][k][row] is None else f"{100 * m['metrics'][k][row]:.1f}" for k in names)]
                   for row in list(classes) + ["mean"]])
    if curves_png is not None:
        rep.figure("ap_curves", curves_png, alt="AP against the IoU, rotation and translation thresholds",
                   linked=False)
    if "depth" in summary:
        _depth_section(rep, summary["depth"])
    rep.text("Notes")
    rep.bullets([
        "AP in percent (VOC all-point). IoU25/50/75: 3D IoU > 0.25/0.5/0.75. NdegMcm: rotation error "
        "<= N degrees and translation error <= M cm, among predictions and ground truths matched at "
        f"IoU > {summary['pose_iou_threshold']} with that table's IoU (as NOCS / SPD).",
        "**legacy** reproduces NOCS `compute_3d_iou_new` with its reduction over the wrong axis: "
        "compare it with published tables; it is not a correct IoU. **aligned** is the corrected IoU "
        "(CATRE); **oriented** the exact IoU of the oriented boxes.",
        "Bottle, bowl, can (and mugs with hidden handle), or the categories of the set continuous about y: IoU "
        "maximised over 20 rotations of the prediction about its y axis; rotation error between y axes only. "
        "A category with a discrete symmetry group (n-fold, a box's half turns): rotation error the minimum "
        "over the group.",
        "'-': no ground truth of that class; the mean is over the classes with ground truth.",
    ])
    return rep


def _depth_section(rep: Report, depth: dict) -> None:
    """The depth-error table of metrics.md (training.metrics.depth_errors), in percent."""
    heads = ["median abs error", "median error (> 0: too far)", *(f"within {k.split('_')[1]} %" for k in DEPTH_STATS[2:])]
    rep.heading("Depth of the predictions that point at an object")
    rep.text("Relative error z_pred / z_gt - 1 of the box centres' camera z, for each prediction whose centre's ray "
             "lies within its ground truth's angular radius (the diagnostic of an RGB-only model).")
    fmt = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731
    rows = [[name, row["pairs"], row["unpaired_gt"], *(fmt(row[k]) for k in DEPTH_STATS)]
            for name, row in depth["classes"].items()]
    # The mean row leaves pairs and unpaired gt blank (None), as metrics.md always has.
    rows.append(["**mean**", None, None, *(fmt(depth["mean"][k]) for k in DEPTH_STATS)])
    rep.table(["class", "pairs", "unpaired gt", *heads], rows)


def plot_ap_curves(results: dict[str, APResult], names: Sequence[str] = NOCS.names) -> bytes:
    """PNG (bytes) of AP against IoU, degrees (at the 100 cm sentinel) and cm (at 360 degrees):
    one row per IoU method, one line per class and the mean (dashed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # no pyplot: no global state
    from matplotlib.figure import Figure

    h = 3.3 * len(results)
    fig = Figure(figsize=(11, h))
    FigureCanvasAgg(fig)
    # Fixed margins (inches) rather than constrained layout: the panels and labels are the same
    # in every plot, and the automatic layout cost a third of the drawing time (a study draws
    # one plot per run and target).
    fig.subplots_adjust(left=0.75 / 11, right=1 - 0.15 / 11, bottom=0.55 / h, top=1 - 0.2 / h,
                        wspace=0.22, hspace=0.55 / 3.3 * 1.5)
    axes = fig.subplots(len(results), 3, squeeze=False)
    for row, (method, r) in enumerate(results.items()):
        d_cm, s_deg = len(r.shift_thresholds) - 1, len(r.degree_thresholds) - 1
        curves = [
            (100 * r.iou_thresholds, r.iou_ap, r.mean_iou_ap, f"3D IoU ({method}), %", (0, 100)),
            (r.degree_thresholds[:-1], r.pose_ap[:, :-1, d_cm], r.mean_pose_ap[:-1, d_cm], "rotation, degrees", (0, 60)),
            (r.shift_thresholds[:-1], r.pose_ap[:, s_deg, :-1], r.mean_pose_ap[s_deg, :-1], "translation, cm", (0, 10)),
        ]
        for ax, (x, per_class, mean, xlabel, xlim) in zip(axes[row], curves):
            for k, name in enumerate(names):
                if not np.all(np.isnan(per_class[k])):
                    ax.plot(x, 100 * per_class[k], color=_colour(k), label=name)
            ax.plot(x, 100 * mean, color="black", linestyle="--", label="mean")
            ax.set(xlim=xlim, ylim=(0, 100), xlabel=xlabel)
            ax.grid(True, alpha=0.4)
        axes[row, 0].set_ylabel(f"AP, % ({method})")
    axes[0, 2].legend(loc="lower right", fontsize="small")
    return png_bytes(fig, dpi=100)


# ----------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``nocsforge evaluate``."""
    parser.add_argument("results", nargs="+", type=Path,
                        help=f"results folder(s) ({RESULTS_PATTERN} below them) or pickle file(s), NOCS results format")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default: <first RESULTS folder>/evaluation)")
    parser.add_argument("--iou", default=",".join(DEFAULT_IOU_METHODS),
                        help=f"comma-separated IoU methods from {','.join(IOU_METHODS)} "
                             f"(default: %(default)s); legacy is the one of the published tables")
    parser.add_argument("--categories", default=None,
                        help="category set of the class ids: a built-in name (nocs, housecat6d, boxes) or a YAML "
                             f"file (default: {CATEGORIES_FILE} beside the results, else nocs)")


def run(args: argparse.Namespace) -> int:
    """Run ``nocsforge evaluate``; prints the mean table; 0 on success, 2 on bad input."""
    try:
        methods = parse_iou_methods(args.iou)
        t0 = time.perf_counter()
        cats = results_category_set(args.results, args.categories)
        frames = load_results(args.results, cats)
        t_load = time.perf_counter() - t0
    except (FileNotFoundError, ValueError, ConfigError) as e:
        print(f"nocsforge evaluate: error: {e}", file=sys.stderr)
        return 2
    first = Path(args.results[0])
    out = args.out if args.out is not None else (first if first.is_dir() else first.parent) / "evaluation"
    t0 = time.perf_counter()
    summary = evaluate(frames, out, methods)
    t_eval = time.perf_counter() - t0
    print(f"{len(frames)} frames, {sum(summary['num_gt'].values())} ground truths, "
          f"{sum(summary['num_pred'].values())} predictions; read {t_load:.1f} s, evaluated {t_eval:.1f} s")
    print("mean AP, %: " + " ".join(f"{k:>9}" for k in METRICS))
    for method in methods:
        means = summary["methods"][method]["metrics"]
        print(f"{method:>11}: " + " ".join(
            f"{'-' if means[k]['mean'] is None else format(100 * means[k]['mean'], '.1f'):>9}" for k in METRICS))
    depth = summary["depth"]["mean"]
    if depth["median_abs"] is not None:
        print(f"depth of the predictions that point at an object (class means): median |z / z_gt - 1| "
              f"{100 * depth['median_abs']:.1f} % (signed median {100 * depth['median']:+.1f} %), within 5 % "
              f"{100 * depth['within_5']:.1f} %, within 10 % {100 * depth['within_10']:.1f} %")
    print(f"wrote {out / 'metrics.json'}, {out / 'metrics.md'}, {out / 'metrics.html'}, {out / 'ap_curves.png'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge evaluate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
