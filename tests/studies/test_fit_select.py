"""nocsforge fit --model auto: the candidate models and scopes, the bootstrap weighing, the
worsened-statistic mark, hidden sensors found again, a target no model explains, the object-only
target, and targets read through the readers' layouts.

Sizes: 2 source frames of 160 x 120 px; a target is those frames composed with the hidden
sensor under 3 other noise seeds (6 frames), so the fit sees the target's geometry but never
its noise draws."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import yaml

from datagen.config import load_scene, scene_from_dict
from studies.fit.measures import STATISTICS, FitStats, measure_frame, take_frames
from studies.fit.space import MODELS, SCOPES, SPACES, fitted_scene
from studies.gap.measure import GapConfig
from nocsforge_testing.fit_targets import H, W, small_scene, write_rgbd_target

FRAMES = 2
NOISE_SEEDS = (101, 102, 103)
GAP = GapConfig()
# The hidden parameters are drawn uniformly in these sub-ranges of each model's space (the ends
# of the space are left out: at 160 x 120 px a 3 cm baseline's shadow is under a pixel).
# Identifiable at this size, with tolerance (tested): structured light's quantisation, which
# the step enters only as disparity_step / baseline (z^2 step / (f b)), within 10 %; time of
# flight's base noise within 25 %. Not identifiable here (searched, not asserted): the baseline
# alone (shadows of a pixel or two), noise_scale under coarse quantisation, ToF's per-metre
# slope (the scenes span well under a metre) and lateral shift.
HIDDEN = {"structured_light": {"baseline_m": (0.05, 0.15), "disparity_step_px": (1 / 16, 1 / 4),
                               "noise_scale": (0.5, 3.0)},
          "tof": {"shift_sigma_px": (0.1, 0.8), "noise_base_m": (0.001, 0.004), "noise_per_m": (0.002, 0.008)}}
SEARCHED = sorted({k for r in HIDDEN.values() for k in r})


@pytest.fixture(scope="module")
def cache():
    from studies.fit.search import render_frames

    return render_frames(scene_from_dict(small_scene()), FRAMES, seed=0)


def target_stats(cache, scene) -> FitStats:
    from studies.fit.search import CachedFrame, compose_one

    s = FitStats()
    for seed in NOISE_SEEDS:
        for it in cache:
            item = CachedFrame(it.background, it.render, dataclasses.replace(it.spec, seed=seed), it.noise_sigma)
            f = compose_one(item, scene)
            measure_frame(f.depth_mm.astype(np.float32) / 1000.0, f.rgb, f.K, GAP, s)
    return s.finish()


def test_every_camera_model_has_a_space_and_scopes_follow_the_backgrounds(tmp_path):
    from augment.depth import CAMERA_MODELS
    from studies.fit.select import plan

    assert set(MODELS) == set(CAMERA_MODELS) == set(SPACES) and len(MODELS) >= 2
    cfg = scene_from_dict(small_scene())
    assert [(m, s) for m, s, _ in plan("auto", "auto", cfg)] == [(m, s) for m in MODELS for s in SCOPES]
    # --params keeps each model to its own names, and a model with none of them is left out
    assert [(m, s, n) for m, s, n in plan("auto", "frame", cfg, only=["noise_base_m"])] == \
        [("tof", "frame", ["noise_base_m"])]
    d = small_scene()
    d["backgrounds"] = {"source": "folders", "folders": [{"path": str(tmp_path)}]}
    folders = scene_from_dict(d)
    assert [s for _, s, _ in plan("auto", "auto", folders)] == ["objects"] * len(MODELS)
    with pytest.raises(ValueError, match="--scope frame needs a scene with backgrounds.source 'builtin'"):
        plan("tof", "frame", folders)
    with pytest.raises(ValueError, match="unknown sensor model 'kinect'; expected 'auto'"):
        plan("kinect", "auto", cfg)
    with pytest.raises(ValueError, match=r"unknown fit parameter\(s\) \['focal'\]"):
        plan("auto", "auto", cfg, only=["focal"])


def test_take_frames_is_a_resample_over_frames():
    K = np.array([[120.0, 0, 64], [0, 120.0, 48], [0, 0, 1]])
    rng = np.random.default_rng(0)
    s = FitStats()
    for i in range(3):
        z = (1.0 + 0.3 * i + rng.normal(0, 0.002 * (i + 1), (96, 128))).astype(np.float32)
        z[:, : 10 * i] = 0
        measure_frame(z, np.full((96, 128, 3), 40 * (i + 1), np.uint8), K, GAP, s)
    s = s.finish()
    again = take_frames(s, [0, 1, 2])
    assert np.array_equal(again.plane_r, s.plane_r) and again.counts == s.counts
    third = take_frames(s, [2, 2])
    assert third.frames == 2 and third.counts["holes"] == 2 * 96 * 20
    assert len(third.plane_r) == 2 * s.sizes["plane_r"][2] > 0
    assert np.all(third.images["brightness"] == s.images["brightness"][2])
    assert np.array_equal(third.plane_r[: s.sizes["plane_r"][2]], s.plane_r[-s.sizes["plane_r"][2]:])


def _select(cache, target, **kw):
    from studies.fit.select import select

    kw = {"harmonize": False, "gap_cfg": GAP, "bootstrap": 20, "budget": 30, **kw}
    return select(target, scene_from_dict(small_scene()), cache, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("model", list(HIDDEN))
def test_auto_finds_a_hidden_sensor_and_its_identifiable_parameters(cache, model):
    rng = np.random.default_rng([31, len(model)])
    truth = {k: float(rng.uniform(*r)) for k, r in HIDDEN[model].items()}
    cfg = scene_from_dict(small_scene())
    target = target_stats(cache, fitted_scene(cfg, model, truth, on_background=True))
    sel = _select(cache, target, model="auto", scope="frame", only=SEARCHED, budget=40)
    assert {c.model for c in sel.candidates} == set(MODELS)
    res = sel.result
    assert res is not None and res.model == model, [(c.model, c.uncertain.objective) for c in sel.candidates]
    assert not res.worsened and not sel.poor
    others = [c.uncertain.objective for c in sel.candidates if c.model != model]
    assert res.uncertain.objective < min(others) / 2  # not a close call
    got = res.fitted
    if model == "structured_light":
        ratio = got["disparity_step_px"] / got["baseline_m"]
        assert ratio == pytest.approx(truth["disparity_step_px"] / truth["baseline_m"], rel=0.10)
    else:
        assert got["noise_base_m"] == pytest.approx(truth["noise_base_m"], rel=0.25)
    for k, iv in res.uncertain.intervals.items():  # every distance has an interval holding it
        d = res.uncertain.distances[k]
        assert (iv is None) == (d is None) and (iv is None or iv[0] <= d <= iv[1]), k


def test_a_sensor_no_model_has_gets_the_closest_and_a_poor_fit(cache):
    """ToF noise with 8 mm depth steps on top (a sum of two sensors): no model of nocsforge
    makes steps that do not grow with distance; the fit keeps the closest and says it is poor."""
    steps = [{"name": "depth", "model": "tof", "p": 1.0, "params": {"noise_base_m": 0.002}},
             {"name": "depth", "model": "quantize", "p": 1.0, "params": {"unit_m": 0.008}}]
    target = target_stats(cache, scene_from_dict(small_scene(depth_sensor=steps, depth_sensor_on_background=True)))
    sel = _select(cache, target, model="auto", scope="frame", only=SEARCHED, budget=12)
    assert sel.result is not None and sel.result.improved  # the closest was kept
    assert "quantisation_step" in sel.poor and sel.poor["quantisation_step"] > 6
    from studies.fit.report import fit_json

    doc = fit_json(sel, GAP, seed=0)
    assert doc["fit_quality"]["poor"] and any(line.startswith("The fit is poor") for line in doc["summary"][:3])


def test_an_object_only_target_is_fitted_on_the_objects_and_said_so(cache):
    cfg = scene_from_dict(small_scene())
    truth = {"noise_base_m": 0.003, "shift_sigma_px": 0.5}
    target = target_stats(cache, fitted_scene(cfg, "tof", truth, on_background=False))
    sel = _select(cache, target, model="tof", scope="auto", only=list(truth), budget=16)
    assert [c.scope for c in sel.candidates] == list(SCOPES)
    assert sel.result is not None and sel.result.scope == "objects"
    from studies.fit.report import fit_json

    doc = fit_json(sel, GAP, seed=0)
    assert doc["scope"] == "objects" and doc["target"]["frames_measured"] == FRAMES * len(NOISE_SEEDS)
    assert "its depth noise differs between objects and background" in doc["summary"][-1]
    assert set(doc["target"]["scope_objectives"]) == set(SCOPES)


def test_a_worsened_statistic_is_beyond_its_spread_and_its_interval():
    from studies.fit.uncertainty import Uncertain, worsened

    keys = ("hole_rate", "quantisation_step", "flying_pixel_rate")
    scale = {"hole_rate": 0.005, "quantisation_step": 0.6, "flying_pixel_rate": 0.01}
    before = Uncertain({"hole_rate": 0.010, "quantisation_step": 3.6, "flying_pixel_rate": None},
                       {"hole_rate": [0.0, 0.03], "quantisation_step": [3.0, 4.2], "flying_pixel_rate": None},
                       1.0, [0.8, 1.2])
    # the issue's case: hole rate 0.010 -> 0.036, beyond its spread 0.005; 3.6 -> 4.1 mm is inside 0.6 mm
    after = {"hole_rate": 0.036, "quantisation_step": 4.1, "flying_pixel_rate": 0.5}
    assert worsened(after, before, keys, scale) == ["hole_rate"]
    tight = {"hole_rate": [0.030, 0.042], "quantisation_step": [3.5, 4.7], "flying_pixel_rate": [0.4, 0.6]}
    assert worsened(after, before, keys, scale, tight) == ["hole_rate"]
    # the same increase, but its interval reaches down to the scene's distance: not beyond the uncertainty
    wide = {**tight, "hole_rate": [0.008, 0.06]}
    assert worsened(after, before, keys, scale, wide) == []
    assert worsened({"hole_rate": 0.0149, "quantisation_step": 1.0, "flying_pixel_rate": None}, before, keys,
                    scale) == []
    assert worsened({"hole_rate": 0.01, "quantisation_step": None, "flying_pixel_rate": None}, before, keys,
                    scale) == ["quantisation_step"]  # a statistic the fit loses counts as worse


def test_the_search_barrier_counts_spreads_beyond_the_first_that_a_statistic_worsens():
    from studies.fit.uncertainty import MISSING_PENALTY, WORSENING_WEIGHT, Weighing

    keys = ("hole_rate", "quantisation_step", "flying_pixel_rate")
    w = Weighing(keys, {"hole_rate": 0.005, "quantisation_step": 0.5, "flying_pixel_rate": 0.01},
                 {"depth": 1.0, "image": 1.0}, {"hole_rate": 0.010, "quantisation_step": 3.0, "flying_pixel_rate": None})
    # hole rate 0.010 -> 0.030: 4 spreads worse, 3 beyond the first; the step 3.0 -> 3.4 mm is
    # within one spread; the flying rate has no distance before (left out)
    d = {"hole_rate": 0.030, "quantisation_step": 3.4, "flying_pixel_rate": 0.9}
    assert w.excess(d) == pytest.approx(3.0)
    assert w.search_objective(d) == pytest.approx(w.objective(d) + 3.0 * WORSENING_WEIGHT)
    assert w.excess({"hole_rate": 0.001, "quantisation_step": 0.1, "flying_pixel_rate": 0.0}) == 0.0
    assert w.excess({"hole_rate": 0.010, "quantisation_step": None, "flying_pixel_rate": 0.0}) == MISSING_PENALTY


def _fake_select(monkeypatch, candidates):
    """select() over prepared candidates (model, objective, worsened, improved), no search."""
    import types

    import studies.fit.select as sel_mod
    from studies.fit.uncertainty import Weighing

    w = Weighing(("hole_rate",), {"hole_rate": 1.0}, {"depth": 1.0, "image": 1.0}, {"hole_rate": 1.0})
    base = types.SimpleNamespace(before=types.SimpleNamespace(objective=10.0, distances={"hole_rate": 1.0}),
                                 weighing=w)
    monkeypatch.setattr(sel_mod, "baseline", lambda *a, **k: base)
    made = iter(candidates)

    def fake_fit(*a, model, on_background, **k):
        m, obj, bad, better = next(made)
        assert m == model
        return types.SimpleNamespace(model=m, scope="frame" if on_background else "objects", improved=better,
                                     worsened=list(bad), uncertain=types.SimpleNamespace(objective=obj),
                                     after={"hole_rate": 0.5})

    monkeypatch.setattr(sel_mod, "fit", fake_fit)
    return sel_mod.select(None, scene_from_dict(small_scene()), [], scope="frame", harmonize=False)


def test_the_kept_candidate_never_worsens_a_statistic(monkeypatch):
    """#31: a candidate that improves the total but worsens a statistic beyond its uncertainty is
    passed over, however much lower its objective, and the reason names it."""
    sel = _fake_select(monkeypatch, [("structured_light", 2.0, ["hole_rate"], True), ("tof", 4.0, [], True)])
    assert sel.result.model == "tof"
    assert "passed over: structured_light, frame (objective 2) worsens hole_rate" in sel.reason
    sel = _fake_select(monkeypatch, [("structured_light", 2.0, ["hole_rate"], True), ("tof", 12.0, [], False)])
    assert sel.result is None and sel.reason.startswith("every candidate that matched the target better worsens")
    sel = _fake_select(monkeypatch, [("structured_light", 11.0, [], False), ("tof", 12.0, [], False)])
    assert sel.result is None and sel.reason == "no candidate matched the target better than the scene as given"
    sel = _fake_select(monkeypatch, [("structured_light", 3.0, [], True), ("tof", 4.0, [], True)])
    assert sel.result.model == "structured_light" and sel.reason == "lowest objective"


def test_fit_command_default_is_auto_with_the_candidate_table(cache, tmp_path):
    from studies.fit.command import main

    cfg = scene_from_dict(small_scene())
    target = write_rgbd_target(cache, fitted_scene(cfg, "tof", {"noise_base_m": 0.003}, on_background=True),
                            tmp_path / "target")
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(small_scene()))
    args = ["--scene", str(tmp_path / "scene.yaml"), "--frames", str(FRAMES), "--budget", "6", "--bootstrap", "10",
            "--no-harmonize"]
    for out in (tmp_path / "fit", tmp_path / "again"):
        assert main([target, "--out", str(out), *args]) == 0
    out = tmp_path / "fit"
    assert (out / "fit.json").read_bytes() == (tmp_path / "again" / "fit.json").read_bytes()  # seeded bootstrap
    doc = json.loads((out / "fit.json").read_text())
    assert [(c["model"], c["scope"]) for c in doc["candidates"]] == [(m, s) for m in MODELS for s in SCOPES]
    for c in doc["candidates"]:
        assert set(c["distances"]) == set(STATISTICS) and c["objective_interval"] is not None
    for k, d in doc["distances"].items():
        assert (d["before_interval"] is None) == (d["before"] is None), k
        assert d["spread"] >= STATISTICS[k][1] and isinstance(d["worsened"], bool)
    assert doc["objective"]["weights"] == {"depth": 1.0, "image": 1.0}
    assert doc["target"]["frames_measured"] == doc["target"]["frames_listed"] == FRAMES
    md = (out / "report.md").read_text()
    first = md.split("\n## ")[0]
    assert doc["summary"][0] in first and "frames measured" in first
    assert "## Candidates" in md and md.count("| structured_light |") == len(SCOPES)
    assert load_scene(out / "scene.yaml") is not None


def test_a_bad_weight_is_a_one_line_error_before_any_work(tmp_path, capsys):
    from studies.fit.command import main

    out = tmp_path / "fit"
    assert main([str(tmp_path), "--scene", "scenes/default.yaml", "--out", str(out), "--image-weight", "-1"]) == 2
    assert capsys.readouterr().err.splitlines()[-1] == "error: fit weights: image must be a finite number >= 0, got -1.0"
    assert not out.exists()


@pytest.mark.parametrize("layout", ["camera25", "real275"])
def test_fit_reads_its_target_through_the_readers_layouts(tmp_path, layout):
    from nocsforge_testing.synthetic_data import (demo_objects, render_frame, write_camera25_dataset,
                                                  write_real275_dataset)

    from studies.fit.command import measure_target

    frames = [render_frame(demo_objects(v), width=W, height=H) for v in range(2)]
    if layout == "camera25":
        root = write_camera25_dataset(tmp_path / "d", frames, split="val", label=False)
    else:
        root = write_real275_dataset(tmp_path / "d", frames, split="test", gts=False)
    for spec in (str(root), f"{root}:{layout}"):  # detected, and named
        s = measure_target(spec, 10, 0, GAP)
        assert s.frames == s.listed == 2 and s.counts["pixels"] == 2 * W * H and len(s.plane_r) > 0
