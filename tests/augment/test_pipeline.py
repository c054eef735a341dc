"""Pipelines from the YAML block: validation, order and skip_if, the block as a config field,
numpy/torch agreement step by step, seeded repeats, label consistency of the default mix,
depth / mask / box / mesh entries."""
from typing import Annotated

import numpy as np
import pytest
import torch
import yaml
from pydantic import BaseModel, Field, ValidationError

from augment.diagnostics import audit_pipeline, label_consistency_error, synthetic_sample
from augment.pipeline import (DEFAULT_PIPELINE, STEP_NAMES, AugmentBlock, AugmentConfigError, BlockKey, Pipeline,
                              build_pipeline, default_pipeline)
from augment.layout import from_cf, to_cf
from augment.step import from_batch, stack_params, to_batch
from nocsforge_core.categories import CAMERA_K

BLOCK_YAML = """
augment:
  - {name: box_scale, p: 0.3, range: [0.8, 1.2]}
  - {name: box_cage, p: 0.3}
  - {name: nonlinear, p: 0.3, skip_if: box_cage}
  - {name: pose, p: 0.3, max_angle_deg: 15, max_shift_m: 0.05}
  - {name: jitter, p: 1.0, sigma_m: 0.001, clip_m: 0.005}
  - {name: outliers, p: 0.1}
  - {name: canonicalize_symmetric}
  - {name: depth, model: gaussian, p: 0.5, params: {sigma_m: 0.003}}
  - {name: mask_noise, p: 0.5}
  - {name: box_jitter}
"""


def _samples(n=12, n_points=64, n_model=128, seed=0):
    rng = np.random.default_rng(seed)
    return [synthetic_sample(rng, 1 + i % 6, n_points, n_model, handle_visible=bool(i % 4 < 2)) for i in range(n)]


def test_yaml_block_builds_and_round_trips():
    pipe = build_pipeline(yaml.safe_load(BLOCK_YAML))
    assert [s.name for s in pipe.steps] == [e["name"] for e in yaml.safe_load(BLOCK_YAML)["augment"]]
    again = build_pipeline(pipe.to_block())
    assert again.to_block() == pipe.to_block()
    assert build_pipeline(list(DEFAULT_PIPELINE)).to_block() == default_pipeline().to_block()
    assert build_pipeline(None).steps == () and build_pipeline([]).steps == ()


def test_augment_block_field_builds_once_and_writes_back_the_entries_as_given():
    class Cfg(BaseModel):
        augment: AugmentBlock = Field(default_factory=AugmentBlock)
        sensor: Annotated[AugmentBlock, BlockKey("sensor")] = Field(default_factory=AugmentBlock)

    entries = [{"name": "box_scale", "p": 0.3, "range": [0.8, 1.2]}, {"name": "jitter"}]
    cfg = Cfg(augment=entries)
    assert [s.name for s in cfg.augment.pipeline.steps] == ["box_scale", "jitter"]
    assert list(cfg.augment) == entries and cfg.augment[1]["name"] == "jitter" and len(cfg.augment) == 2
    # The entries as written, not Pipeline.to_block's spelled-out defaults (configs, checkpoint
    # identities and cache keys are written from the dump).
    assert cfg.model_dump(mode="json") == {"augment": entries, "sensor": []}
    assert Cfg.model_validate_json(cfg.model_dump_json()) == cfg
    assert Cfg(augment=cfg.augment).augment is cfg.augment  # a built block is handed on, not rebuilt
    assert not Cfg().augment and Cfg().augment.pipeline.steps == ()
    with pytest.raises(ValidationError, match=r"sensor\[0\] \(nope\): unknown step name 'nope'"):
        Cfg(sensor=[{"name": "nope"}])
    with pytest.raises(ValidationError, match="Input should be a valid list"):
        Cfg(augment="jitter")


@pytest.mark.parametrize(
    "block,message",
    [
        ([{"name": "boxcage"}], "augment[0] (boxcage): unknown step name 'boxcage'; allowed: box_scale, box_cage"),
        ([{"p": 0.3}], "missing 'name'"),
        ([{"name": "box_cage", "strength": 2}], "augment[0] (box_cage): unknown parameter 'strength'; allowed: p, skip_if, range, classes"),
        ([{"name": "jitter"}, {"name": "pose", "p": 1.5}], "augment[1] (pose): p: Input should be less than or equal to 1"),
        ([{"name": "nonlinear", "skip_if": "box_cage"}], "skip_if 'box_cage' must name an earlier step"),
        ([{"name": "box_cage", "classes": ["cup"]}], "unknown category 'cup'"),
        ([{"name": "depth", "model": "kinect"}], "unknown model 'kinect'; allowed:"),
        ([{"name": "depth", "model": "gaussian", "params": {"sigma": 1}}], "unknown params ['sigma']; allowed: sigma_m"),
        ({"augmentation": []}, "expected a list of steps or {augment: [...]}"),
        ("box_scale", "expected a list of steps"),
    ],
)
def test_bad_blocks_fail_at_load_naming_the_key(block, message):
    with pytest.raises(AugmentConfigError) as e:
        build_pipeline(block)
    assert message in str(e.value)


def test_every_step_name_is_documented_in_errors():
    with pytest.raises(AugmentConfigError) as e:
        build_pipeline([{"name": "nope"}])
    for name in STEP_NAMES:
        assert name in str(e.value)


def test_skip_if_skips_where_the_earlier_step_fired():
    pipe = build_pipeline([{"name": "box_cage", "p": 0.5}, {"name": "nonlinear", "p": 1.0, "skip_if": "box_cage"}])
    rng = np.random.default_rng(0)
    seen = set()
    for s in _samples(24):
        (n1, f1, _), (n2, f2, _) = pipe.trace_numpy(s, rng)
        seen.add((f1, f2))
        assert not (f1 and f2)
        if s["cls_id"] != 5:  # laptops have no warp axis
            assert f1 or f2
    assert {(True, False), (False, True)} <= seen
    # torch: bowls / mugs where the cage fired keep their height (the y warp would change it)
    batch = to_batch(_samples(24), dtype=torch.float64)
    out = build_pipeline([{"name": "box_cage", "p": 1.0}, {"name": "nonlinear", "p": 1.0, "skip_if": "box_cage"}]).apply_torch(
        batch, torch.Generator().manual_seed(0)
    )
    cage = (batch["cls_id"] == 2) | (batch["cls_id"] == 6)
    assert torch.allclose(out["size"][cage, 1], batch["size"][cage, 1], atol=1e-12)
    warped = (batch["cls_id"] == 1) | (batch["cls_id"] == 4)
    assert (out["size"][warped, 1] / batch["size"][warped, 1] > 1.09).all()  # r_max >= 1.1


def test_default_pipeline_keeps_labels_exact_after_every_step():
    pipe = build_pipeline([{**e, "p": 1.0} if e["name"] not in ("jitter", "outliers") else e for e in DEFAULT_PIPELINE])
    rows = audit_pipeline(pipe, _samples(18), np.random.default_rng(1))
    assert [r["step"] for r in rows] == [e["name"] for e in DEFAULT_PIPELINE]
    for r in rows:
        assert r["fired"] > 0, r
        assert r["size_m"] < 1e-9 and r["unit_diagonal"] < 1e-9 and r["box_centre"] < 1e-9, r
        # jitter moves the points off their NOCS by at most its clip (5 mm per axis)
        limit = 1e-9 if r["step"] in ("box_scale", "box_cage", "nonlinear", "pose") else 0.005 * np.sqrt(3) + 1e-9
        assert r["points_m"] < limit, r


@pytest.mark.parametrize("block", [list(DEFAULT_PIPELINE), [{"name": "dropout", "p": 0.7}, {"name": "box_scale", "p": 0.5, "flare": True}]])
def test_torch_pipeline_agrees_with_numpy_step_by_step(block):
    pipe = build_pipeline(block)
    samples = _samples(12)
    batch = to_batch(samples, dtype=torch.float64)
    rng = np.random.default_rng(3)
    steps = list(pipe.of_kind("shape", "pose", "points"))
    assert steps, block
    for step in steps:
        params = [step.draw_numpy(rng, s) for s in samples]
        samples = [step.apply_numpy(s, p) for s, p in zip(samples, params)]
        batch = step.apply_torch(batch, stack_params(params))
        for s, g in zip(samples, from_batch(batch), strict=True):
            for key in ("points", "nocs", "model_points", "R", "t", "size"):
                np.testing.assert_allclose(g[key], s[key], atol=1e-10, err_msg=f"{step.name} {key}")


def test_torch_pipeline_is_seeded_and_leaves_the_input_alone():
    pipe = default_pipeline()
    batch = to_batch(_samples(16))
    batch["frame_id"] = [f"f{i}" for i in range(16)]  # training batches carry extra keys
    batch["rgb"] = torch.rand(16, 3, 8, 8)
    before = {k: v.clone() for k, v in batch.items() if isinstance(v, torch.Tensor)}
    a = pipe.apply_torch(batch, torch.Generator().manual_seed(1))
    b = pipe.apply_torch(batch, torch.Generator().manual_seed(1))
    c = pipe.apply_torch(batch, torch.Generator().manual_seed(2))
    for k in before:
        assert torch.equal(batch[k], before[k]), k
        assert torch.equal(a[k], b[k]), k
        assert a[k].shape == batch[k].shape and a[k].dtype == batch[k].dtype
    assert not torch.equal(a["points"], c["points"])
    assert a["frame_id"] == batch["frame_id"] and a["rgb"] is batch["rgb"]
    err = label_consistency_error(a)
    assert err["size_m"] < 1e-6 and err["unit_diagonal"] < 1e-5 and err["rotation"] < 1e-5


def test_numpy_pipeline_is_seeded():
    pipe = default_pipeline()
    s = _samples(1)[0]
    a = pipe.apply_numpy(s, np.random.default_rng(5))
    b = pipe.apply_numpy(s, np.random.default_rng(5))
    for k in a:
        assert np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k


def test_channel_first_round_trip():
    batch = to_batch(_samples(3))
    back = from_cf(to_cf(batch))
    for k in batch:
        assert torch.equal(back[k], batch[k])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    pipe = default_pipeline()
    batch = to_batch(_samples(16), dtype=torch.float64)
    cpu = pipe.apply_torch(batch, torch.Generator().manual_seed(4))
    gpu = pipe.apply_torch({k: v.cuda() for k, v in batch.items()}, torch.Generator().manual_seed(4))
    for k in cpu:
        torch.testing.assert_close(gpu[k].cpu(), cpu[k], atol=1e-9, rtol=0)


def test_depth_mask_and_box_entries():
    pipe = build_pipeline(yaml.safe_load(BLOCK_YAML))
    depth = np.full((48, 64), 0.8, dtype=np.float32)
    outs = [pipe.apply_depth(depth, CAMERA_K, np.random.default_rng(s)) for s in range(8)]
    assert any(np.array_equal(o, depth) for o in outs) and any(not np.array_equal(o, depth) for o in outs)  # p = 0.5
    noisy = next(o for o in outs if not np.array_equal(o, depth))
    assert 0.001 < float(np.std(noisy - depth)) < 0.006
    assert np.array_equal(pipe.apply_depth(depth, CAMERA_K, np.random.default_rng(1)), outs[1])
    mask = np.zeros((48, 64), bool)
    mask[10:30, 20:40] = True
    m = [pipe.apply_mask(mask, np.random.default_rng(s)) for s in range(6)]
    assert all(x.dtype == bool for x in m) and any(not np.array_equal(x, mask) for x in m)
    box = pipe.apply_box(np.array([10, 20, 30, 40]), np.random.default_rng(0), image_size=(48, 64))
    assert box.shape == (4,) and box[2] - box[0] == pytest.approx(box[3] - box[1])
    # Point pipelines ignore image entries and vice versa.
    assert np.array_equal(build_pipeline([{"name": "jitter"}]).apply_depth(depth, CAMERA_K, np.random.default_rng(0)), depth)


def test_mesh_entries_run_shape_steps_only():
    from augment.diagnostics import synthetic_mesh

    v = np.asarray(synthetic_mesh(2).vertices)
    pipe = build_pipeline(yaml.safe_load(BLOCK_YAML))
    new, info = pipe.deform_mesh(v, 2, np.random.default_rng(0))
    assert [s["name"] for s in info["steps"]] == ["box_scale", "box_cage", "nonlinear"]
    identity, info0 = Pipeline(()).deform_mesh(v, 2, np.random.default_rng(0))
    np.testing.assert_array_equal(identity, v)
    assert info0["scale_factor"] == 1.0
