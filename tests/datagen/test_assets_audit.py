"""``nocsforge assets``: the audit of a mesh folder (cards, contact sheet, assets.json)."""
from __future__ import annotations

import json

import cv2
import pytest

from nocsforge_testing.mesh_shapes import SHAPES, in_convention


@pytest.mark.slow
def test_assets_audit_of_a_plain_folder(tmp_path):
    from nocsforge.cli import main

    root = tmp_path / "lib"
    for cat, up in (("bottle", "+z"), ("mug", "-x")):
        (root / cat).mkdir(parents=True)
        in_convention(SHAPES[cat](), up, 0.4, 100.0).export(root / cat / f"{cat}.ply")
    (root / "bottle" / "sheet.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (root / "mug" / "mug.nocs.yaml").write_text("unit: mm\n")
    out = tmp_path / "audit"
    assert main(["assets", str(root), "--out", str(out), "--cache", str(tmp_path / "cache")]) == 0
    data = json.loads((out / "assets.json").read_text())
    recs = {r["model_id"]: r for r in data["meshes"]}
    assert set(recs) == {"bottle-bottle", "bottle-sheet", "mug-mug"}
    assert recs["bottle-sheet"]["skipped"] == "flat" and recs["bottle-sheet"]["split"] is None
    b, m = recs["bottle-bottle"], recs["mug-mug"]
    assert b["orientation"] == "auto" and b["up"] == [0.0, 0.0, 1.0] and b["unit_guess"] == "cm"
    assert m["up"] == [-1.0, 0.0, 0.0] and m["handle_found"] is True and m["unit_guess"] == "mm"  # the override
    assert b["source_faces"] == b["faces"] > 0 and b["split"] in ("train", "val")
    card = cv2.imread(str(out / m["image"]))
    assert card.shape[0] > 100 and card.shape[1] == 3 * card.shape[0]
    assert (card < 200).any(axis=2).mean() > 0.05  # something drawn: the mesh, its box and axes
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] >= card.shape[1]
    page = (out / "index.html").read_text()
    assert page.count('class="card') == 3 and "SKIPPED: flat" in page
    assert page.count("data:image/png;base64,") == 2 and 'src="cards/' not in page  # self-contained: two images
    md = (out / "index.md").read_text()
    assert "](cards/mug-mug.png)" in md and "- SKIPPED: flat" in md


def test_assets_audit_bad_target_is_a_one_line_error(tmp_path, capsys):
    from nocsforge.cli import main

    assert main(["assets", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "nope.yaml" in err


@pytest.mark.parametrize("name", ["index.html", "index.md", "assets.json", "contact_sheet.png"])
def test_assets_audit_never_overwrites_the_users_files(tmp_path, capsys, name):
    from nocsforge.cli import main

    (tmp_path / "lib" / "bottle").mkdir(parents=True)
    out = tmp_path / "audit"
    out.mkdir()
    (out / name).write_text("the user's own")
    assert main(["assets", str(tmp_path / "lib"), "--out", str(out), "--cache", str(tmp_path / "cache")]) == 2
    assert capsys.readouterr().err == (f"error: {out / name}: already there and not written by nocsforge assets; "
                                       f"refusing to overwrite it (choose another --out, or move the file)\n")
    assert (out / name).read_text() == "the user's own" and sorted(p.name for p in out.iterdir()) == [name]
