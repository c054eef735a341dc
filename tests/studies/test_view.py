"""``nocsforge view``: the dataset browser on fixture datasets of every layout with exactly known
instances -- the page is well-formed HTML that fetches nothing, every picture it shows exists,
the histograms count exactly the dataset's instances, skipped and unreadable frames are shown
and counted, asset cards are linked, ``--compare`` names each set by its folder (in the gap
report too) -- and headless Chromium renders it without a console message (when installed)."""
from __future__ import annotations

import contextlib
import io
import json
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from nocsforge.cli import main as cli_main
from nocsforge_core.categories import BY_ID, CAMERA_K
from nocsforge_testing import REPO
from nocsforge_testing.bop_data import write_bop_dataset
from nocsforge_testing.html_pages import check_page
from nocsforge_testing.synthetic_data import (demo_objects, render_frame, write_camera25_dataset,
                                              write_nocsforge_dataset, write_real275_dataset)
from studies.gap.measure import DatasetSpec, dataset_names
from studies.view import collect, view

N_FIGURES = 1  # one dataset: one figure of eight panels (six quantities, objects per frame, mug handles)
N_COMPARED = 8  # compared: a figure each
SCRIPT = REPO / "scripts" / "screenshot_report.py"


def _kept(frames) -> list[list]:
    """Per frame, its category objects with mask pixels (what the page must count)."""
    return [[o for o in fr.objects if o.cls_id and fr.pixels[o.inst_id]] for fr in frames]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    K = CAMERA_K * np.array([[0.5], [0.5], [1.0]])  # the demo view at 320 x 240: a quarter of the ray casting
    frames = [render_frame(demo_objects(v), K, 320, 240) for v in range(4)]
    gen = write_nocsforge_dataset(root / "gen", {"train": frames[:3], "val": frames[3:]})
    # A planned frame the run skipped (no files, the manifest counting it) and a frame whose colour is broken.
    man = json.loads((gen / "manifest.json").read_text())
    man["splits"]["train"]["frames_requested"] = 4
    man["skipped"] = {"render_failed": 1}
    man["skipped_frames"] = {"render_failed": [{"frame": "train/00000/0003", "detail": "the renderer gave up"}]}
    man["asset_skip_files"] = {"meshes": [{"path": "/lib/mug_9.obj", "reason": "degenerate", "detail": "no faces"}]}
    (gen / "manifest.json").write_text(json.dumps(man))
    (gen / "train" / "00000" / "0001_color.png").write_bytes(b"not a png")
    assets = gen / "assets"  # what nocsforge assets writes, reduced to what the links need; found there by itself
    assets.mkdir()
    (assets / "assets.json").write_text(json.dumps({"summary": "", "meshes": [{"model_id": "bottle_a"}]}))
    (assets / "index.html").write_text("<!DOCTYPE html><html><body></body></html>")
    sets = {"nocsforge": (gen, [frames[0], frames[2], frames[3]]),
            "camera25": (write_camera25_dataset(root / "cam", frames[:2]), frames[:2]),
            "real275": (write_real275_dataset(root / "real", frames[2:], split="test"), frames[2:])}
    pages, said = {}, io.StringIO()
    for layout, (path, _) in sets.items():
        out = root / f"view_{layout}"
        if layout == "camera25":  # this one through the command line, as a user runs it
            with contextlib.redirect_stdout(said):
                assert cli_main(["view", str(path), "--out", str(out), "--thumbnails", "10", "--assets", str(assets),
                                 "--no-progress"]) == 0
            pages[layout] = (out, json.loads((out / "view.json").read_text()))
        else:
            pages[layout] = (out, view([str(path)], out, thumbnails=10, assets=[assets] if layout != "nocsforge" else [],
                                       log=lambda *_: None))
    return {"root": root, "sets": sets, "pages": pages, "assets": assets, "said": said.getvalue()}


@pytest.mark.parametrize("layout", ["nocsforge", "camera25", "real275"])
def test_page_of_each_layout_counts_the_datasets_instances(data, layout):
    path, frames = data["sets"][layout]
    out, doc = data["pages"][layout]
    facts = check_page(out / "index.html")  # well-formed, nothing fetched, every <img> exists
    name = path.name
    d = doc["datasets"][name]
    kept = _kept(frames)
    want = Counter(BY_ID[o.cls_id].name for objs in kept for o in objs)
    assert d["instances_per_category"] == dict(sorted(want.items()))
    assert d["frames_read"] == len(frames)
    for key in ("distance_m", "elevation_deg", "inplane_deg", "visible_fraction", "diagonal_m", "pixels"):
        counts = doc["plots"][key]
        assert counts["all"] == {name: sum(want.values())}, key
        assert {c: n[name] for c, n in counts.items() if c != "all"} == dict(want), key
    per_frame = doc["plots"]["objects_per_frame"]
    assert per_frame["all"] == {name: len(frames)}  # one value per frame read
    mugs = [o for objs in kept for o in objs if o.cls_id == 6]
    hidden = 0 if layout == "camera25" else sum(not o.handle_visible for o in mugs)  # SPD's CAMERA labels: no handle
    assert doc["plots"]["handle_visibility"]["mug"][name] == {"visible": len(mugs) - hidden, "hidden": hidden}
    assert facts.figures == N_FIGURES == doc["figures"]
    assert facts.thumbnails == len(frames) == doc["thumbnails"]
    drawn = sorted(json.loads(t)["category"] for t in facts.tile_tags if json.loads(t)["category"])
    assert drawn == sorted(sorted({BY_ID[o.cls_id].name for o in objs}) for objs in kept)  # the filter's values
    md = (out / "index.md").read_text()
    assert "## Frames" in md and "## Distributions" in md
    html = (out / "index.html").read_text()
    assert html.count('href="../gen/assets/index.html#bottle_a"') == sum(
        any(o.model_id == "bottle_a" for o in objs) for objs in kept)  # each frame with the bottle links its card


def test_page_of_a_bop_dataset_counts_its_instances(data, tmp_path):
    """A BOP dataset (the layout real YCB-V / HOPE frames come in) gets the same page."""
    frames = data["sets"]["real275"][1]
    write_bop_dataset(tmp_path / "ycbv_like", frames)
    doc = view([str(tmp_path / "ycbv_like")], tmp_path / "page", thumbnails=10, log=lambda *_: None)
    facts = check_page(tmp_path / "page" / "index.html")
    want = Counter(BY_ID[o.cls_id].name for objs in _kept(frames) for o in objs)
    d = doc["datasets"]["ycbv_like"]
    assert d["layout"] == "bop" and d["frames_read"] == len(frames)
    assert d["instances_per_category"] == dict(sorted(want.items()))
    assert doc["plots"]["distance_m"]["all"] == {"ycbv_like": sum(want.values())}
    assert facts.thumbnails == len(frames) == doc["thumbnails"]


def test_measures_are_the_labels(data):
    path, frames = data["sets"]["nocsforge"]
    v = collect(DatasetSpec(path), "gen")
    tab = v.instance_table()
    objs = [(fr, o) for fr, kept in zip(frames, _kept(frames)) for o in kept]
    assert np.allclose(np.sort(tab["distance_m"]), np.sort([np.linalg.norm(o.t) for _, o in objs]), atol=1e-9)
    assert np.allclose(np.sort(tab["diagonal_m"]), np.sort([o.s for _, o in objs]), atol=1e-9)
    assert np.array_equal(np.sort(tab["pixels"]), np.sort([fr.pixels[o.inst_id] for fr, o in objs]))
    assert np.all((tab["visible_fraction"] > 0) & (tab["visible_fraction"] <= 1))
    assert all(i["visible_from"] == "model" for f in v.frames for i in f.instances)  # the fixture's meshes


def test_skipped_and_unreadable_frames_are_shown_and_counted(data):
    out, doc = data["pages"]["nocsforge"]
    d = doc["datasets"]["gen"]
    assert (d["frames_read"], d["frames_missing"], d["frames_unreadable"]) == (3, 1, 1)
    assert d["skips"]["frame missing"] == 1 and d["skips"]["frame unreadable"] == 1
    status = {f["frame_id"]: f for f in d["frames"]}
    missing = status["train/00000/0003"]
    assert missing["status"] == "missing" and "render_failed (the renderer gave up)" in missing["skips"][0]
    assert status["train/00000/0001"]["status"] == "unreadable" and "0001_color.png" in status["train/00000/0001"]["skips"][0]
    facts = check_page(out / "index.html")
    assert facts.tiles == 5 and facts.thumbnails == 3  # the two broken frames are listed, without a picture
    assert sum(json.loads(t)["skips"] == ["yes"] for t in facts.tile_tags) == 2
    html = (out / "index.html").read_text()
    assert "train/00000/0003" in html and "render_failed" in html and "0001_color.png" in html
    assert "meshes: /lib/mug_9.obj: degenerate (no faces)" in html  # the run's skipped asset files


def test_compare_names_each_set_by_its_folder_and_shows_the_gap_plots(data, tmp_path):
    from studies.view.page import write_page

    gen, real = data["sets"]["nocsforge"][0], data["sets"]["real275"][0]
    names = dataset_names([gen, real])
    assert names == ("gen", "real")
    assert dataset_names([Path("x/a/demo"), Path("x/b/demo")]) == ("a/demo", "b/demo")
    assert dataset_names([Path("x/demo"), Path("x/demo")]) == ("x/demo (1)", "x/demo (2)")
    views = [collect(DatasetSpec(p), n) for p, n in zip((gen, real), names)]
    # The gap report's own run is tested with nocsforge gap (its plots cost more than the whole page);
    # here its result and PNGs as view() hands them over.
    (tmp_path / "gap").mkdir()
    png = (data["pages"]["nocsforge"][0] / "figures" / "distributions.png").read_bytes()
    for name in ("depth_vs_distance", "holes", "images"):
        (tmp_path / "gap" / f"{name}.png").write_bytes(png)
    paths, doc = write_page(views, tmp_path, thumbnails=1, gap={"sentences": ["real's depth is noisier than gen's."]})
    assert doc["names"] == ["gen", "real"]
    n_gen = sum(map(len, _kept(data["sets"]["nocsforge"][1])))
    n_real = sum(map(len, _kept(data["sets"]["real275"][1])))
    for key in ("distance_m", "visible_fraction", "pixels"):
        assert doc["plots"][key]["all"] == {"gen": n_gen, "real": n_real}, key  # each set's own, overlaid
    facts = check_page(paths["html"])
    assert facts.figures == doc["figures"] == N_COMPARED + 3
    assert {tuple(json.loads(t)["dataset"]) for t in facts.tile_tags} == {("gen",), ("real",)}
    html = paths["html"].read_text()
    assert "real&#x27;s depth is noisier than gen&#x27;s." in html and '<a href="gap/report.html">' in html


def test_cli_says_where_and_refuses_bad_input(data, tmp_path, capsys):
    out = data["pages"]["camera25"][0]
    assert str(out / "index.html") in data["said"] and "cam: 2 frames" in data["said"]
    gen = data["sets"]["nocsforge"][0]
    assert cli_main(["view", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nope" in err
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "index.html").write_text("my page")
    assert cli_main(["view", str(gen), "--out", str(mine), "--no-progress"]) == 2
    assert (mine / "index.html").read_text() == "my page" and "refusing" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("chromium") is None, reason="needs Debian's chromium (scripts/setup.sh installs it)")
def test_chromium_renders_the_page(data, tmp_path):
    out, doc = data["pages"]["nocsforge"]
    png = tmp_path / "shot.png"
    run = subprocess.run([sys.executable, str(SCRIPT), str(out / "index.html"), "--png", str(png),
                          "--thumbnails", str(doc["thumbnails"]), "--plots", str(N_FIGURES), "--height", "900"],
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stdout + run.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = tmp_path / "bad.html"  # a script error and a missing image: the check must fail both
    bad.write_text('<!DOCTYPE html><html><body><img src="none.png"><script>undefinedCall();</script></body></html>')
    run = subprocess.run([sys.executable, str(SCRIPT), str(bad)], capture_output=True, text=True, timeout=180)
    assert run.returncode == 1 and "console" in run.stderr and "none.png" in run.stderr


def test_fit_curves_page_from_a_fit_json(tmp_path):
    from studies.view.fit_page import write_fit_curves

    doc = {"format": "nocsforge-fit", "version": 1, "scene": "s.yaml", "target_spec": "t", "model": "structured_light",
           "evaluations": 12, "improved": True, "bins_m": [0.5, 1.0, 1.5], "angle_bins_deg": [0, 30, 60],
           "params_start": {"sigma": 0.001}, "params_fitted": {"sigma": 0.003},
           "distances": {"noise_vs_distance": {"unit": "mm", "before": 2.0, "after": 1.0},
                         "hole_rate": {"unit": "", "before": None, "after": 0.1}},
           "curves": {k: {"target": [1.0, 2.0], "before": [0.5, None], "after": [0.9, 2.1]}
                      for k in ("noise_vs_distance", "noise_vs_angle", "hole_rate_vs_distance", "quantisation_step")},
           "scalars": {"target": {"holes": 0.1}, "before": {"holes": 0.0}, "after": {"holes": 0.09}}}
    (tmp_path / "fit.json").write_text(json.dumps(doc))
    page = write_fit_curves(tmp_path)
    facts = check_page(page)
    assert page.name == "curves.html" and facts.figures == 1 and (tmp_path / "figures" / "curves.png").is_file()
    text = " ".join(facts.text)
    assert "-50 %" in text and "0.003" in text and "report.html" in text  # the change, the fitted value, the link
    (tmp_path / "fit.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match="not written by nocsforge fit"):
        write_fit_curves(tmp_path)


def test_tiles_are_distinct_frames_spread_over_the_dataset():
    from studies.view.collect import DatasetView, FrameView
    from studies.view.page import pick_tiles

    frames = [FrameView("d", "train", f"train/00000/{i:04d}", "ok", i) for i in range(10)]
    frames[7].reader_skips = [(1, "no_gt_match")]
    v = DatasetView("d", Path("d"), "nocsforge", {"train": 10}, None, frames)
    for n in (3, 10, 48):
        ids = [f.frame_id for f in pick_tiles(v, n)]
        assert len(ids) == len(set(ids)) == min(n, 10) and "train/00000/0007" in ids  # the frame with skips first
    assert [f.position for f in pick_tiles(v, 4)] == [0, 3, 6, 7]  # spread evenly, in order
