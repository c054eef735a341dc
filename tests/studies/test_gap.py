"""``nocsforge gap``: the measurements on hand-computed cases, and a report between two fixture
datasets where B differs from A in known ways (depth noise of a known sigma, punched holes,
objects 1.25x farther, images half as bright) -- the report must find each direction and its
magnitude -- plus the Frechet distance, the CLI outputs, determinism and bad input."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import ndimage
from scipy.spatial.transform import Rotation

from nocsforge_testing import TINY_MODEL
from nocsforge_core.categories import CAMERA_K, REAL_K
from studies.gap import (DatasetSpec, GapConfig, box_visible_fraction, compare_features, depth_edges, elevation_deg,
                          encode_samples, frechet_distance, gap_report, gap_sentence, gaussian_frechet, hole_windows,
                          image_statistics, inplane_deg, main, measure_set, open_spec, parse_dataset_spec,
                          plane_fit_residuals, sample_frames)
from training.models import build_model
from nocsforge_testing.synthetic_data import (FixtureObject, demo_objects, render_frame, write_nocsforge_dataset,
                              write_real275_dataset)

SIGMA_M = 0.003  # depth noise added to B
RANDOM_HOLES = 0.10  # share of B's pixels punched at random
BAND_HOLES = 0.5  # and of the rest within 3 px of a mask border
FARTHER = 1.25  # B's objects: t scaled (same rays, so same elevation and in-plane angle)
N_FRAMES = 4


def border_band(mask: np.ndarray, px: int = 3) -> np.ndarray:
    """Pixels within ``px`` (chessboard) of a 4-neighbour pair with different mask values,
    built with scipy's distance transform (independently of studies.gap's OpenCV dilation)."""
    border = np.zeros(mask.shape, bool)
    dy, dx = mask[1:] != mask[:-1], mask[:, 1:] != mask[:, :-1]
    border[1:] |= dy
    border[:-1] |= dy
    border[:, 1:] |= dx
    border[:, :-1] |= dx
    return ndimage.distance_transform_cdt(~border, metric="chessboard") <= px


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("gap")
    rng = np.random.default_rng(7)
    frames_a, frames_b, punched, objs_a, objs_b = [], [], [], [], []
    for v in range(N_FRAMES):
        fa = render_frame(demo_objects(v))
        objs = demo_objects(v)
        for o in objs:
            o.t = o.t * FARTHER
        fb = render_frame(objs)
        holes = rng.random(fb.mask.shape) < RANDOM_HOLES
        holes |= border_band(fb.mask) & (rng.random(fb.mask.shape) < BAND_HOLES)
        fb.depth_m = np.where(holes, 0.0, fb.depth_m + rng.normal(0.0, SIGMA_M, fb.depth_m.shape))
        fb.rgb = (fb.rgb // 2).astype(np.uint8)
        frames_a.append(fa)
        frames_b.append(fb)
        punched.append(holes)
        objs_a += [o for o in fa.objects if o.cls_id and fa.pixels[o.inst_id]]
        objs_b += [o for o in fb.objects if o.cls_id and fb.pixels[o.inst_id]]
    a = write_nocsforge_dataset(root / "A", {"val": frames_a})
    b = write_nocsforge_dataset(root / "B", {"val": frames_b})
    ckpt = root / "encoder.pt"
    with torch.random.fork_rng():  # a seeded random encoder, without touching the global RNG's state
        torch.manual_seed(0)
        model = build_model("baseline", TINY_MODEL)
    torch.save({"model": model.state_dict(), "model_name": "baseline", "model_params": TINY_MODEL,
                "config": {"data": {"n_points": 64}}}, ckpt)
    return {"root": root, "A": a, "B": b, "ckpt": ckpt, "punched": punched, "frames_a": frames_a,
            "frames_b": frames_b, "objs_a": objs_a, "objs_b": objs_b}


CFG = GapConfig(plane_min_valid=0.8)  # B has 10 % random holes: few 7x7 windows would be complete


@pytest.fixture(scope="module")
def report(data):
    out = data["root"] / "report"
    res = gap_report(str(data["A"]), f"{data['B']}:nocsforge:val", out, CFG, checkpoint=str(data["ckpt"]))
    return res, out


# -- measurements on hand-made inputs ------------------------------------------------------------
def test_plane_fit_is_exact_on_a_tilted_plane_and_reads_the_added_sigma():
    rows, cols = np.mgrid[0:480, 0:640]
    ray = np.stack([(cols - CAMERA_K[0, 2]) / CAMERA_K[0, 0], (rows - CAMERA_K[1, 2]) / CAMERA_K[1, 1],
                    np.ones(rows.shape)], -1)
    n = np.array([0.25, -0.6, 1.0])  # plane n . X = 1 seen at a slant: depth 0.8-2.4 m
    z = 1.0 / (ray @ n)
    d, r = plane_fit_residuals(z, 7)
    assert len(r) == (480 // 7) * (640 // 7)
    assert r.max() < 1e-9
    # distance = the window's mean depth
    assert d[0] == pytest.approx(z[:7, :7].mean(), rel=1e-12)
    rng = np.random.default_rng(0)
    for sigma in (0.001, 0.004):
        _, r = plane_fit_residuals(z + rng.normal(0, sigma, z.shape), 7)
        assert np.sqrt(np.mean(r**2)) == pytest.approx(sigma, rel=0.02)  # unbiased: n - 3 dof, noise-free u, v
        assert np.median(r) == pytest.approx(sigma, rel=0.03)


def test_plane_fit_skips_sparse_and_edge_windows():
    z = np.full((14, 14), 1.0)
    z[0, 0] = 0.0  # window (0, 0) has 48 of 49 pixels
    excl = np.zeros(z.shape, bool)
    excl[10, 10] = True  # window (1, 1) touches an edge
    d, r = plane_fit_residuals(z, 7, 1.0, exclude=excl)
    assert len(d) == 2  # windows (0, 1) and (1, 0)
    d, r = plane_fit_residuals(z, 7, 0.9, exclude=excl)
    assert len(d) == 3 and np.all(r < 1e-12)


def test_depth_edges_and_hole_windows():
    z = np.full((8, 8), 1.0)
    z[:, 4:] = 1.2  # a 20 % jump between columns 3 and 4
    z[0, 0] = 0.0  # a hole: its border is no edge
    e = depth_edges(z, None, 0.03)
    assert e[:, 3:5].all() and not e[:, :3].any() and not e[:, 5:].any()
    mask = np.full((8, 8), 255, np.uint8)
    mask[6:, :2] = 1
    e = depth_edges(np.full((8, 8), 1.0), mask, 0.03)
    # both sides of the mask border: above it (row 5) and beside it (column 2)
    assert set(zip(*np.nonzero(e))) == {(5, 0), (5, 1), (6, 0), (6, 1), (7, 1), (6, 2), (7, 2)}
    z = np.full((32, 32), 1.5)
    z[:16, :16] = 0.0  # window 0 empty
    z[16:, :16][:4] = 0.0  # window 2: 64 of 256 holes, the rest at 1.5
    z[16:, 16:] = 0.8
    d, rate, empty = hole_windows(z, 16)
    assert empty == 1
    assert d.tolist() == [1.5, 1.5, 0.8] and rate.tolist() == [0.0, 0.25, 0.0]


def test_elevation_and_inplane_angles_by_hand():
    t = np.array([[0.0, 0.0, 1.0]])
    for a in (0.0, 30.0, 60.0):  # up axis tilted towards the camera by a: seen from a above
        ar = np.radians(a)
        up = np.array([0.0, -np.cos(ar), -np.sin(ar)])
        R = np.eye(3)[None].copy()
        R[0, :, 1] = up
        assert elevation_deg(R, t)[0] == pytest.approx(a, abs=1e-9)
        assert inplane_deg(R, t, CAMERA_K)[0] == pytest.approx(0.0, abs=1e-9)
    for roll in (-45.0, 20.0, 90.0, 180.0):  # up rolled about the optical axis, clockwise on screen
        rr = np.radians(roll)
        R = np.eye(3)[None].copy()
        R[0, :, 1] = [np.sin(rr), -np.cos(rr), 0.0]
        assert inplane_deg(R, t, CAMERA_K)[0] == pytest.approx(roll, abs=1e-9)
        assert elevation_deg(R, t)[0] == pytest.approx(0.0, abs=1e-9)


def test_visible_fraction_of_an_unoccluded_box_and_of_half_of_it():
    R = Rotation.from_euler("xy", [25, 35], degrees=True).as_matrix()
    box = FixtureObject(1, 3, "cam", "box", [0.6, 0.5, 0.4], R, [0.05, -0.03, 0.8], 0.2)
    fr = render_frame([box], plane_z=2.0)
    px = fr.pixels[1]
    # the silhouette of a convex box is the hull of its projected corners
    assert box_visible_fraction(px, R, box.t, box.s, box.extents, CAMERA_K) == pytest.approx(1.0, abs=0.02)
    assert box_visible_fraction(px // 2, R, box.t, box.s, box.extents, CAMERA_K) == pytest.approx(0.5, abs=0.015)
    assert np.isnan(box_visible_fraction(px, R, np.array([0, 0, 0.05]), box.s, box.extents, CAMERA_K))


def test_image_statistics_by_hand():
    img = np.zeros((20, 30, 3), np.uint8)
    img[...] = (200, 100, 50)
    s = image_statistics(img)
    assert s["brightness"] == pytest.approx(0.299 * 200 + 0.587 * 100 + 0.114 * 50, abs=0.5)
    assert (s["red"], s["green"], s["blue"]) == (200.0, 100.0, 50.0)
    assert s["saturation"] == pytest.approx(150 / 200, abs=1 / 255)
    assert s["sharpness"] == 0.0 and s["noise"] == 0.0


def test_frechet_distance_hand_value_identity_and_growth():
    # diagonal Gaussians: ||mu||^2 + sum (sqrt(a) - sqrt(b))^2 = 1 + (1-2)^2 + (2-3)^2
    fd = gaussian_frechet(np.zeros(2), np.diag([1.0, 4.0]), np.array([1.0, 0.0]), np.diag([4.0, 9.0]), eps=0.0)
    assert fd == pytest.approx(3.0, abs=1e-9)
    rng = np.random.default_rng(3)
    x = rng.normal(size=(150, 64))
    assert frechet_distance(x, x.copy()) < 1e-8
    y = rng.normal(size=(150, 64))  # another sample of the same Gaussian: FD > 0 by sampling alone
    fds = [frechet_distance(x, y + d) for d in (0.0, 0.1, 0.3, 0.6)]
    assert all(a < b for a, b in zip(fds, fds[1:]))
    # the shift direction dominates the pooled variance: the projected distance keeps ~||delta||^2
    assert fds[-1] - fds[0] == pytest.approx(64 * 0.6**2, rel=0.15)
    small = frechet_distance(x[:6], x[6:12] + 1.0, max_dims=32)  # 6 + 6 instances: 11 dims, finite
    assert np.isfinite(small) and small > 0
    with pytest.raises(ValueError, match="at least 2"):
        frechet_distance(x[:1], x)


def test_gap_sentences_point_the_right_way():
    kw = dict(stat="mean", unit=" m", fmt=".2f", more="{B} more than {A}", less="{B} less than {A}",
              same="{A} same as {B}", abs_tol=0.01)
    assert gap_sentence(("A", "B"), 1.0, 2.0, **kw) == "B more than A: mean 2.00 m vs 1.00 m."
    assert gap_sentence(("A", "B"), 2.0, 1.0, **kw).startswith("B less than A")
    assert gap_sentence(("A", "B"), 1.0, 1.02, **kw).startswith("A same as B")
    assert "not enough data" in gap_sentence(("A", "B"), None, 1.0, **kw)


def test_frame_sampling_is_seeded():
    a = sample_frames(50, 10, np.random.default_rng(1))
    assert len(a) == 10 and len(set(a.tolist())) == 10 and np.all(np.diff(a) > 0)
    assert np.array_equal(a, sample_frames(50, 10, np.random.default_rng(1)))
    assert not np.array_equal(a, sample_frames(50, 10, np.random.default_rng(2)))
    assert np.array_equal(sample_frames(5, 10, np.random.default_rng(1)), np.arange(5))


def test_dataset_spec_syntax_and_default_split(tmp_path):
    s = parse_dataset_spec("/d")
    assert s == DatasetSpec(Path("/d"), "auto", None, "/d")  # the text is kept for error messages
    s = parse_dataset_spec("/d:real275")
    assert (s.path, s.layout, s.split) == (Path("/d"), "real275", None)
    s = parse_dataset_spec("/d:camera25:train")
    assert (s.path, s.layout, s.split) == (Path("/d"), "camera25", "train")
    s = parse_dataset_spec("/d::test")
    assert (s.path, s.layout, s.split) == (Path("/d"), "auto", "test")
    odd = tmp_path / "a:b"
    odd.mkdir()
    assert parse_dataset_spec(str(odd)).path == odd  # an existing path is taken whole
    with pytest.raises(ValueError, match="'nocs' is not a layout"):
        parse_dataset_spec("/d:nocs:val")
    objs = demo_objects(0)
    for o in objs:
        o.model_id += "_norm"
    real = write_real275_dataset(tmp_path / "real", [render_frame(objs, K=REAL_K)], split="test")
    index = open_spec(parse_dataset_spec(str(real)))
    assert (index.layout, index.split, len(index)) == ("real275", "test", 1)  # REAL275 has no val


# -- the report between A and B ----------------------------------------------------------------
@pytest.mark.slow
def test_depth_noise_is_found_with_its_sigma(report):
    res, _ = report
    dn = res["depth_noise"]
    expected = 1000 * np.sqrt(SIGMA_M**2 + 0.001**2 / 12)  # plus mm quantisation
    assert dn["B"]["overall_median_mm"] == pytest.approx(expected, rel=0.03)
    assert dn["A"]["overall_median_mm"] < 0.35  # exact depth, only mm rounding on slanted faces
    edges = np.array(res["bins_m"])
    k = int(np.searchsorted(edges, 1.5, side="right") - 1)  # the background plane's bin
    assert dn["B"]["median_residual_mm"][k] == pytest.approx(expected, rel=0.03)
    assert dn["A"]["median_residual_mm"][k] == 0.0
    assert dn["sentence"].startswith("B's depth is noisier than A's")


@pytest.mark.slow
def test_hole_rates_match_the_punched_pixels(report, data):
    res, _ = report
    ho = res["holes"]
    assert ho["A"]["overall"] == 0.0 and ho["A"]["near_edges"] == 0.0
    punched = np.array(data["punched"])
    assert ho["B"]["overall"] == pytest.approx(punched.mean(), abs=1e-12)
    assert ho["B"]["near_edges"] == pytest.approx(RANDOM_HOLES + (1 - RANDOM_HOLES) * BAND_HOLES, abs=0.04)
    assert ho["B"]["away_from_edges"] == pytest.approx(RANDOM_HOLES, abs=0.01)
    edges = np.array(res["bins_m"])
    k = int(np.searchsorted(edges, 1.5, side="right") - 1)
    assert RANDOM_HOLES - 0.01 < ho["B"]["rate_vs_distance"][k] < RANDOM_HOLES + 0.05
    assert ho["sentence"].startswith("B's depth has more holes than A's")


@pytest.mark.slow
def test_instance_distributions(report, data):
    res, _ = report
    inst = res["instances"]
    da = np.mean([np.linalg.norm(o.t) for o in data["objs_a"]])
    db = np.mean([np.linalg.norm(o.t) for o in data["objs_b"]])
    assert inst["distance_m"]["all"]["A"]["mean"] == pytest.approx(da, rel=1e-9)
    assert inst["distance_m"]["all"]["B"]["mean"] == pytest.approx(db, rel=1e-9)
    assert db == pytest.approx(FARTHER * da, rel=0.05)
    assert inst["distance_m"]["sentence"].startswith("B's objects are farther away than A's")
    assert inst["distance_m"]["all"]["w1"] == pytest.approx(db - da, rel=0.02)  # a shift: W1 = the shift
    # scaling t keeps the rays: same elevation and in-plane angle; same objects: same size
    for key in ("elevation_deg", "inplane_deg", "diagonal_m"):
        assert inst[key]["all"]["w1"] < 1e-9, key
        assert "about" in inst[key]["sentence"], key
    assert set(inst["distance_m"]) == {"all", "bottle", "camera", "mug", "sentence"}
    assert inst["distance_m"]["mug"]["A"]["n"] == sum(o.cls_id == 6 for o in data["objs_a"])
    sizes = {o.model_id: o.s * o.extents for o in data["objs_a"]}
    assert inst["mean_extents_m"]["bottle"]["A"] == pytest.approx(sizes["bottle_a"].tolist(), rel=1e-9)
    vf = inst["visible_fraction"]["all"]["A"]
    assert 0.3 < vf["p5"] and vf["p95"] < 1.05


@pytest.mark.slow
def test_image_statistics_find_the_darker_set(report):
    res, _ = report
    im = res["images"]
    assert im["brightness"]["B"]["mean"] / im["brightness"]["A"]["mean"] == pytest.approx(0.5, abs=0.01)
    assert im["brightness"]["sentence"].startswith("B's images are darker than A's")
    assert im["sharpness"]["B"]["mean"] < im["sharpness"]["A"]["mean"]  # half the contrast


@pytest.mark.slow
def test_frechet_section_with_a_checkpoint(report, data):
    res, out = report
    fe = res["features"]
    assert fe["instances"] == {"A": len(data["objs_a"]), "B": len(data["objs_b"])}
    assert fe["n_points"] == 64 and fe["feature_dim"] == 8 * TINY_MODEL["width"]
    # identical inputs give identical features: distance ~0, far below A vs B
    from training.inference import load_checkpoint

    model = load_checkpoint(data["ckpt"]).model
    sets = []
    for name in ("A", "A2"):
        S = measure_set(open_spec(parse_dataset_spec(str(data["A"]))), CFG, np.random.default_rng(0), name,
                        n_points=64)
        S.features, S.feature_cls = encode_samples(model, S.samples, "cpu")
        sets.append(S)
    same = compare_features(*sets, CFG, np.random.default_rng(0))
    assert same["fd"] < 1e-6
    assert fe["fd"] > 1e3 * max(same["fd"], 1e-9) and fe["fd"] > 0
    assert "Frechet distance" in fe["sentence"]
    assert "Learned-feature distance" in (out / "report.md").read_text()


@pytest.mark.slow
def test_report_files(report):
    res, out = report
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    assert res["sentences"]
    for s in res["sentences"]:
        assert s in md and s.replace("'", "&#x27;") in page
    assert page.count("data:image/png;base64,") == 8 and "src='depth" not in page  # self-contained
    on_disk = json.loads((out / "gap.json").read_text())
    assert on_disk["holes"]["B"]["overall"] == res["holes"]["B"]["overall"]
    assert on_disk["config"]["plane_min_valid"] == 0.8


@pytest.mark.slow
@pytest.mark.integration
def test_cli_writes_md_html_json_deterministically(data, capsys):
    outs = [data["root"] / f"cli{k}" for k in range(2)]
    for out in outs:
        assert main([f"{data['A']}:nocsforge", str(data["B"]), "--out", str(out), "--max-frames", "2",
                     "--seed", "3", "--names", "generated,real", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "real's depth is noisier than generated's" in printed
    res = json.loads((outs[0] / "gap.json").read_text())
    assert res["names"] == {"A": "generated", "B": "real"}  # numbers keyed by role, whatever the names
    assert res["datasets"]["B"]["frames_measured"] == 2 and res["datasets"]["B"]["frames_listed"] == N_FRAMES
    assert "no --checkpoint given" in res["features"]["skipped"]
    for name in ("report.md", "report.html", "gap.json", "depth_vs_distance.png", "instances_inplane_deg.png"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name


def test_bad_input_names_the_path(data, tmp_path, capsys):
    missing = tmp_path / "no_such_dataset"
    assert main([str(missing), str(data["A"]), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "does not exist" in err
    assert main([str(data["A"]), f"{data['B']}:nocs", "--out", str(tmp_path / "o")]) == 2
    assert "'nocs' is not a layout" in capsys.readouterr().err
    assert main([str(data["A"]), f"{data['B']}:nocsforge:train", "--out", str(tmp_path / "o")]) == 2
    assert "no split 'train'" in capsys.readouterr().err
    assert main([str(data["A"]), str(data["B"]), "--checkpoint", str(tmp_path / "none.pt"),
                 "--out", str(tmp_path / "o")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_sets_are_named_by_their_folders_by_default(data, tmp_path, monkeypatch):
    import studies.gap.command as command

    (tmp_path / "synthetic").symlink_to(data["A"])
    (tmp_path / "kinect").symlink_to(data["B"])
    seen = []

    def measured(index, cfg, rng, name, *a, **k):  # the names the report is written with; stop there
        seen.append(name)
        raise KeyboardInterrupt

    monkeypatch.setattr(command, "measure_set", measured)
    with pytest.raises(KeyboardInterrupt):
        gap_report(str(tmp_path / "synthetic"), f"{tmp_path / 'kinect'}:nocsforge:val", tmp_path / "o", CFG)
    assert seen == ["synthetic"]
    assert command.dataset_names([tmp_path / "synthetic", tmp_path / "kinect"]) == ("synthetic", "kinect")
