"""nocsforge fit: the statistics, the parameter space, the background option, and identifiability
(a target made with known sensor parameters is fitted back from other ones)."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from datagen.config import ConfigError, load_scene, scene_from_dict, scene_to_dict
from studies.fit.measures import STATISTICS, FitStats, distances, measure_frame
from studies.fit.space import SPACES, fitted_scene, scene_values, space
from studies.gap.measure import GapConfig
from nocsforge_testing.fit_targets import small_scene, write_rgbd_target

TRUE = {"baseline_m": 0.12, "disparity_step_px": 0.0625, "noise_scale": 2.5}
FRAMES = 2  # source frames rendered (the fit's and the composition tests')
# Tolerances, relative, for FRAMES frames of 160 x 120 px and 72 evaluations: baseline
# (projector shadow width), step and noise come back within ~8 % with 2 frames (the step was
# ~20 % off with 3: depth stored in whole millimetres resolves the few-mm depth levels of a
# small image coarsely, and the step enters the quantisation only as step / baseline).
# noise_scale 0.3 since the objective weighs statistics by their bootstrap spread over target
# frames (#31): with this target's 2 frames the noise curve's spread is wide, so it weighs less
# (1.85 for 2.5, where the older before-normalised objective gave ~2.7).
TOL = {"baseline_m": 0.2, "disparity_step_px": 0.3, "noise_scale": 0.3}


def plane_depth(h=96, w=128, z0=1.0, slope=0.2):
    yy, xx = np.mgrid[0:h, 0:w]
    return (z0 + slope * (xx - w / 2) / w).astype(np.float32)


def test_measures_see_quantisation_holes_and_flying_pixels():
    K = np.array([[120.0, 0, 64], [0, 120.0, 48], [0, 0, 1]])
    cfg = GapConfig(min_windows_per_bin=1)
    z = plane_depth()
    coarse = np.round(z / 0.004) * 0.004  # 4 mm levels
    holed = z.copy()
    holed[:, :40] = 0
    a, b, c = FitStats(), FitStats(), FitStats()
    measure_frame(z, None, K, cfg, a)
    measure_frame(coarse.astype(np.float32), None, K, cfg, b)
    measure_frame(holed, None, K, cfg, c)
    a, b, c = a.finish(), b.finish(), c.finish()
    assert np.median(b.quant_s) == pytest.approx(0.004, abs=2e-4)
    assert np.median(a.quant_s) < 0.002
    d = distances(a, c, cfg)
    assert d["hole_rate"] == pytest.approx(40 / 128, abs=1e-9)
    assert distances(a, a, cfg)["noise_vs_distance"] == 0.0
    # a step edge: mixed pixels between the two surfaces are flying, a clean step has none
    step = np.where(np.arange(128)[None, :] < 64, 1.0, 1.5).astype(np.float32).repeat(96, 0)
    mixed = step.copy()
    mixed[::2, 64] = 1.25
    s1, s2 = FitStats(), FitStats()
    measure_frame(step, None, K, cfg, s1)
    measure_frame(mixed, None, K, cfg, s2)
    s1, s2 = s1.finish(), s2.finish()
    assert s1.counts["flying"] == 0 and s2.counts["flying"] == 48


def test_fit_and_gap_read_one_depth_measure():
    """The fit's plane and hole numbers are the gap report's (studies.gap.depth.measure_depth)
    for a frame without instance mask; the sensor extras come on top."""
    from types import SimpleNamespace

    from studies.gap.measure import SetMeasures
    from studies.gap.measure import measure_frame as gap_frame

    K = np.array([[120.0, 0, 64], [0, 120.0, 48], [0, 0, 1]])
    cfg = GapConfig()
    z = plane_depth() + np.random.default_rng(0).normal(0, 0.002, (96, 128)).astype(np.float32)
    z[:, :20] = 0
    fit, gap = FitStats(), SetMeasures("a", "a", "nocsforge", "val", 1)
    measure_frame(z, None, K, cfg, fit)
    no_instances = np.zeros(z.shape, np.uint8)  # no mask border: the edges are the depth jumps only
    gap_frame(SimpleNamespace(depth_m=z, mask=no_instances, K=K, instances=[], rgb=None), cfg, gap)
    fit, _ = fit.finish(), gap.finish()
    assert len(fit.plane_d) > 50 and len(fit.plane_a) == len(fit.plane_d) and len(fit.quant_s) > 0
    assert np.array_equal(fit.plane_d, gap.plane["distance_m"]) and np.array_equal(fit.plane_r, gap.plane["residual_m"])
    assert np.array_equal(fit.hole_d, gap.holes["distance_m"]) and np.array_equal(fit.hole_r, gap.holes["rate"])
    assert {k: fit.counts[k] for k in ("pixels", "holes", "band_pixels", "band_holes")} == \
        {k: gap.holes[k] for k in ("pixels", "holes", "band_pixels", "band_holes")}
    assert fit.counts["holes"] == 96 * 20


def test_space_round_trip_and_fitted_scene_loads():
    assert SPACES
    for model in SPACES:
        params = space(model)
        assert params, model
        for p in params:
            for u in (0.0, 0.3, 1.0):
                v = p.from_unit(u)
                assert p.lo <= v <= p.hi
                if not p.integer:
                    assert p.to_unit(v) == pytest.approx(u, abs=1e-9)
    cfg = scene_from_dict(small_scene())
    fitted = fitted_scene(cfg, "structured_light", {"noise_scale": 2.0, "edge_dropout_p": 0.5,
                                                    "blur_sigma_max_px": 1.5}, on_background=True)
    again = scene_from_dict(yaml.safe_load(yaml.safe_dump(scene_to_dict(fitted))))
    assert again == fitted
    assert again.output.depth_sensor[0]["params"]["noise_scale"] == 2.0
    assert again.output.depth_sensor[1]["model"] == "edge_dropout"
    assert again.harmonize.blur_sigma_px == (0.0, 1.5)
    assert scene_values(again, "structured_light")["noise_scale"] == 2.0
    with pytest.raises(ValueError, match="unknown fit parameter"):
        space("tof", only=["baseline_m"])


def test_background_option_needs_builtin_backgrounds(tmp_path):
    d = small_scene(depth_sensor_on_background=True)
    d["backgrounds"] = {"source": "folders", "folders": [{"path": str(tmp_path)}]}
    with pytest.raises(ConfigError, match="depth_sensor_on_background"):
        scene_from_dict(d)


@pytest.fixture(scope="module")
def cache():
    from studies.fit.search import render_frames

    return render_frames(scene_from_dict(small_scene()), FRAMES, seed=0)


@pytest.mark.slow
def test_fit_composes_the_frames_generate_makes(cache, tmp_path):
    """fit's source frames come from the generator's frame loop: composed with the clean
    scene, each is the frame a worker of that scene and seed makes, skips included."""
    from datagen.generate import plan_frames
    from datagen.job import GenerateJob
    from datagen.worker import FrameWorker
    from studies.fit.search import clean_scene, compose_one

    clean = clean_scene(scene_from_dict(small_scene()))
    worker = FrameWorker(GenerateJob(clean, 0, tmp_path))
    try:
        made = [worker.make(split, index)[0] for split, index in plan_frames(clean, FRAMES).frames()]
    finally:
        worker.close()
    made = [f for f in made if f is not None]
    assert len(made) == len(cache) > 0
    for item, frame in zip(cache, made):
        again = compose_one(item, clean)
        assert (again.split, again.index) == (frame.split, frame.index)
        for a, b in ((again.rgb, frame.rgb), (again.depth_mm, frame.depth_mm), (again.mask, frame.mask),
                     (again.nocs, frame.nocs)):
            assert np.array_equal(a, b)


@pytest.mark.slow
def test_background_option_changes_only_the_background_depth(cache):
    from studies.fit.search import compose_one

    block = [{"name": "depth", "model": "structured_light", "p": 1.0}]
    off = scene_from_dict(small_scene(depth_sensor=block))
    on = scene_from_dict(small_scene(depth_sensor=block, depth_sensor_on_background=True))
    plain = scene_from_dict(small_scene())
    assert len(cache) == FRAMES
    for item in cache:
        f0, f1, f2 = compose_one(item, plain), compose_one(item, off), compose_one(item, on)
        near = cv2.dilate((f1.mask < 255).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        assert np.array_equal(f1.depth_mm[~near], f0.depth_mm[~near])  # option off: background untouched
        assert not np.array_equal(f2.depth_mm[~near], f0.depth_mm[~near])
        assert np.array_equal(f2.rgb, f1.rgb) and np.array_equal(f2.nocs, f1.nocs) and np.array_equal(f2.mask, f1.mask)


@pytest.mark.slow
def test_fit_recovers_known_sensor_parameters(cache, tmp_path):
    from studies.fit.command import fit_command

    src = small_scene()
    (tmp_path / "source.yaml").write_text(yaml.safe_dump(src))
    truth = scene_from_dict(small_scene(depth_sensor=[{"name": "depth", "model": "structured_light", "p": 1.0,
                                                       "params": TRUE}], depth_sensor_on_background=True))
    write_rgbd_target(cache, truth, tmp_path / "target")
    runs = []
    for k in range(2):
        out = tmp_path / f"fit{k}"
        fit_command(str(tmp_path / "target"), str(tmp_path / "source.yaml"), out, model="structured_light",
                    scope="frame", frames=FRAMES, seed=0, budget=72, harmonize=False, only=list(TRUE),
                    log=lambda s: None, bootstrap=20)
        runs.append(out)
    doc = json.loads((runs[0] / "fit.json").read_text())
    assert doc["improved"]
    assert (runs[0] / "fit.json").read_bytes() == (runs[1] / "fit.json").read_bytes()  # same seed, same fit
    for name, value in TRUE.items():
        assert doc["params_fitted"][name] == pytest.approx(value, rel=TOL[name]), name
    assert set(doc["distances"]) == set(STATISTICS)
    far = [k for k, d in doc["distances"].items() if d["before"] is not None and d["before"] > STATISTICS[k][1]]
    assert far, doc["distances"]  # the scene as given is far from the target in some statistic
    assert doc["worsened"] == []  # nothing worse beyond its interval (#31)
    for k in far:
        d = doc["distances"][k]
        assert d["after"] is not None and (d["after"] < d["before"] or not d["worsened"]), k
    assert sum(doc["distances"][k]["after"] < doc["distances"][k]["before"] for k in far) >= len(far) - 1
    scene = load_scene(runs[0] / "scene.yaml")  # nocsforge generate --scene takes it
    assert scene.output.depth_sensor_on_background and scene.output.depth_sensor[0]["model"] == "structured_light"
    assert (runs[0] / "report.html").read_text().count("<img") >= 5


def test_study_generate_block_takes_a_fitted_scene(tmp_path):
    from studies.config import GenerateSpec
    from studies.data import generated_complete

    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(small_scene()))
    g = GenerateSpec(scene=tmp_path / "scene.yaml", out=tmp_path / "data" / "src", frames=4,
                     fit={"target": str(tmp_path / "target:nocsforge:val"), "budget": 5})
    assert g.generated_scene() is None and not generated_complete(g)  # the fit has not run
    assert g.fit_dir.parent == tmp_path / "data" and g.fit_dir.name.startswith("src_fit-")
    other = GenerateSpec(scene=tmp_path / "scene.yaml", out=tmp_path / "data" / "src", frames=4,
                         fit={"target": str(tmp_path / "target:nocsforge:val"), "budget": 6})
    assert other.fit_dir != g.fit_dir  # another fit block fits again
    fitted = fitted_scene(g.scene_config(), "structured_light", {"noise_scale": 1.5}, on_background=True)
    g.fit_dir.mkdir(parents=True)
    (g.fit_dir / "scene.yaml").write_text(yaml.safe_dump(scene_to_dict(fitted)))
    assert g.generated_scene() == fitted
    plain = GenerateSpec(scene=tmp_path / "scene.yaml", out=tmp_path / "data" / "plain", frames=4)
    assert plain.generated_scene() == plain.scene_config()
    with pytest.raises(ValueError, match="budget"):
        GenerateSpec(scene=tmp_path / "scene.yaml", out=tmp_path / "x", frames=4, fit={"target": "t", "budget": 0})


def _zero_depth_folder(root):
    root.mkdir()
    for i in range(2):
        cv2.imwrite(str(root / f"{i:04d}_color.png"), np.full((48, 64, 3), 128, np.uint8))
        cv2.imwrite(str(root / f"{i:04d}_depth.png"), np.zeros((48, 64), np.uint16))
    (root / "intrinsics.yaml").write_text("fx: 60\nfy: 60\ncx: 32\ncy: 24\n")
    return str(root)


def _zero_depth_dataset(root):
    from dataclasses import replace

    from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset

    frames = [render_frame(demo_objects(v), width=160, height=120) for v in range(2)]
    frames = [replace(f, depth_m=np.zeros_like(f.depth_m), object_depth_m=np.zeros_like(f.object_depth_m))
              for f in frames]
    return f"{write_nocsforge_dataset(root, {'val': frames})}:nocsforge:val"


@pytest.mark.parametrize("make,refused", [(_zero_depth_folder, ", 2 of them refused by the reader"),
                                          (_zero_depth_dataset, "")], ids=["rgbd folder", "dataset"])
def test_fit_on_a_target_without_depth_is_a_one_line_error(tmp_path, capsys, make, refused):
    from studies.fit.command import main

    target = make(tmp_path / "target")
    assert main([target, "--scene", "scenes/default.yaml", "--out", str(tmp_path / "fit")]) == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert err == (f"error: {target}: no depth to fit: every pixel of the 2 target frame(s) read is 0 / invalid"
                   f"{refused} (fit measures the target's depth sensor; check the depth files and their unit)")
    assert not (tmp_path / "fit").exists()


@pytest.mark.parametrize("name", ["scene.yaml", "fit.json", "report.html"])
def test_fit_never_overwrites_the_users_files(tmp_path, capsys, name):
    from studies.fit.command import main

    out = tmp_path / "fit"
    out.mkdir()
    (out / name).write_text("the user's own")
    assert main([_zero_depth_folder(tmp_path / "target"), "--scene", "scenes/default.yaml", "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"error: {out / name}: already there and not written by nocsforge fit; refusing to overwrite it "
        f"(choose another --out, or move the file)")
    assert (out / name).read_text() == "the user's own" and sorted(p.name for p in out.iterdir()) == [name]


def test_a_fit_folder_of_nocsforge_may_be_written_again(tmp_path):
    from nocsforge_core.files import refuse_foreign_outputs

    out = tmp_path / "fit"
    out.mkdir()
    (out / "scene.yaml").write_text("# fitted by nocsforge fit\n")
    (out / "fit.json").write_text(json.dumps({"format": "nocsforge-fit", "version": 1}))
    refuse_foreign_outputs(out, ["fit.json", "scene.yaml"], "fit.json", {"format": "nocsforge-fit"}, "nocsforge fit")
    (out / "fit.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match="fit.json: already there and not written by nocsforge fit"):
        refuse_foreign_outputs(out, ["fit.json", "scene.yaml"], "fit.json", {"format": "nocsforge-fit"}, "nocsforge fit")


def test_fit_frames_are_the_frames_generate_writes_with_the_sensor_on_the_background(tmp_path):
    """The fit composes its candidates from frames made without a disk cache; generate reads
    built-in backgrounds through one. With ``depth_sensor_on_background`` both must run the
    sensor on the background's clean depth (a cache once dropped it, so generate ran the
    sensor on the background's own sensor depth: thick table-edge and dark-texture holes)."""
    from datagen.generate import generate
    from studies.fit.search import compose_one, render_frames

    d = small_scene(depth_sensor=[{"name": "depth", "model": "tof", "p": 1.0}], depth_sensor_on_background=True)
    cfg = scene_from_dict(d)
    made = [compose_one(it, cfg) for it in render_frames(cfg, 2, seed=3)]
    for run in ("miss", "hit"):  # the first run fills the cache, the second reads it
        out = tmp_path / run
        generate(cfg, out, frames=2, val_frames=0, seed=3, progress=False, preview=False,
                 cache_dir=tmp_path / "cache", log=lambda s: None)
        written = sorted(out.glob("train/*/*_depth.png"))
        assert len(written) == len(made) == 2
        for f, p in zip(made, written):
            np.testing.assert_array_equal(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), f.depth_mm, err_msg=f"{run} {p}")
