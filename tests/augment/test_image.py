"""Colour jitter of the RGB crops: the hand-computed factors, the batch path against the sample
path, labels untouched, and training configs that refuse steps training would not apply."""
import numpy as np
import pytest
import torch

from augment.image import ColorJitter, hue_matrices, jitter_colors
from augment.pipeline import build_pipeline
from augment.step import stack_params


def _sample(rng, h=6, w=5):
    return {"rgb": rng.random((3, h, w)).astype(np.float32), "points": rng.random((8, 3)), "nocs": rng.random((8, 3)) - 0.5,
            "R": np.eye(3), "t": np.array([0.0, 0.0, 0.7]), "size": np.array([0.1, 0.2, 0.1]), "cls_id": 3,
            "choose": np.arange(8)}


def test_each_factor_is_the_hand_computed_one():
    rgb = np.array([0.2, 0.5, 0.8])[:, None, None] * np.ones((3, 2, 2))
    gray = 0.299 * 0.2 + 0.587 * 0.5 + 0.114 * 0.8
    np.testing.assert_allclose(jitter_colors(rgb, 1.5, 1.0, 1.0, 0.0), np.clip(1.5 * rgb, 0, 1), atol=1e-12)
    # one colour everywhere: the mean gray is the pixel's gray
    np.testing.assert_allclose(jitter_colors(rgb, 1.0, 0.5, 1.0, 0.0), 0.5 * rgb + 0.5 * gray, atol=1e-12)
    np.testing.assert_allclose(jitter_colors(rgb, 1.0, 1.0, 0.0, 0.0), np.full_like(rgb, gray), atol=1e-12)
    np.testing.assert_allclose(jitter_colors(rgb, 1.0, 1.0, 1.0, 0.0), rgb, atol=1e-12)


def test_hue_rotation_keeps_luma_and_gray_and_composes():
    for h in (0.1, -0.3, 0.5):
        M = hue_matrices(np.float64(h))
        np.testing.assert_allclose(np.array([0.299, 0.587, 0.114]) @ M, [0.299, 0.587, 0.114], atol=1e-6)  # luma kept
        np.testing.assert_allclose(M @ np.ones(3), np.ones(3), atol=1e-6)  # gray stays gray
    np.testing.assert_allclose(hue_matrices(np.float64(0.2)) @ hue_matrices(np.float64(0.15)), hue_matrices(np.float64(0.35)), atol=1e-9)
    np.testing.assert_allclose(hue_matrices(np.float64(1.0)), np.eye(3), atol=1e-9)
    # a third of a turn takes a pure red towards green: its green channel grows, its red falls
    red = hue_matrices(np.float64(1 / 3)) @ np.array([0.8, 0.1, 0.1])
    assert red[1] > red[0]


def test_batch_path_matches_the_sample_path_and_leaves_labels():
    rng = np.random.default_rng(4)
    step = ColorJitter(p=0.5, brightness=0.4, contrast=0.3, saturation=0.5, hue=0.1)
    samples = [_sample(rng) for _ in range(9)]
    params = [step.draw_numpy(rng, s) for s in samples]
    assert 0 < sum(p["active"] for p in params) < 9
    outs = [step.apply_numpy(s, p) for s, p in zip(samples, params)]
    batch = {"rgb": torch.as_tensor(np.stack([s["rgb"] for s in samples]), dtype=torch.float64),
             "points": torch.as_tensor(np.stack([s["points"] for s in samples]))}
    before = batch["rgb"].clone()
    got = step._apply_torch(batch, stack_params(params))
    np.testing.assert_allclose(got["rgb"].numpy(), np.stack([o["rgb"] for o in outs]), atol=1e-6)
    assert torch.equal(batch["rgb"], before)  # the loader's images are not written to
    for s, p, o in zip(samples, params, outs):
        assert o["rgb"].dtype == np.float32 and o["rgb"].min() >= 0 and o["rgb"].max() <= 1
        if not p["active"]:
            np.testing.assert_array_equal(o["rgb"], s["rgb"])
        for key in ("points", "nocs", "R", "t", "size", "choose"):
            assert o[key] is s[key]


def test_pipeline_jitters_a_batch_and_replays_with_the_seed():
    pipe = build_pipeline([{"name": "jitter"}, {"name": "color_jitter"}])
    g = torch.Generator().manual_seed(0)
    batch = {"rgb": torch.rand(4, 3, 8, 8, generator=g), "points": torch.rand(4, 16, 3, generator=g),
             "cls_id": torch.tensor([1, 2, 3, 6])}
    a = pipe.apply_torch(batch, torch.Generator().manual_seed(5))
    b = pipe.apply_torch(batch, torch.Generator().manual_seed(5))
    assert torch.equal(a["rgb"], b["rgb"]) and not torch.equal(a["rgb"], batch["rgb"])
    with pytest.raises(KeyError, match="rgb"):
        pipe.apply_torch({k: v for k, v in batch.items() if k != "rgb"}, torch.Generator().manual_seed(5))


def _train_config(augment, with_rgb=True, model="fapnet"):
    from training.config import TrainConfig

    data = {"train": [{"layout": "nocsforge", "root": "out/quick"}], "with_rgb": with_rgb, "with_intrinsics": True}
    return TrainConfig.model_validate({"data": data, "augment": augment, "model": {"name": model}})


def test_training_refuses_steps_it_would_not_apply():
    assert list(_train_config([{"name": "color_jitter"}]).augment) == [{"name": "color_jitter"}]
    for entry, says in (({"name": "box_jitter"}, "not applied by training"), ({"name": "mask_noise"}, "not applied by training"),
                        ({"name": "depth", "model": "tof"}, "depth_augment")):
        with pytest.raises(ValueError, match=says):
            _train_config([entry])
    with pytest.raises(ValueError, match=r"color_jitter.*data.with_rgb: true"):
        _train_config([{"name": "color_jitter"}], with_rgb=False, model="baseline")


def test_a_study_variant_refuses_them_too():
    from studies.config import VariantConfig

    assert VariantConfig(augment=[{"name": "color_jitter", "hue": 0.1}]).augment[0]["hue"] == 0.1
    with pytest.raises(ValueError, match=r"augment\[0\] \(box_jitter\): a box step is not applied by training"):
        VariantConfig(augment=[{"name": "box_jitter"}])
