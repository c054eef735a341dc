"""FAP-Net (training.models.fapnet): RGB-only inference, training-only teachers, two phases."""
from __future__ import annotations

import pytest
import torch
from nocsforge_testing.pose_batches import make_batch

from training.models.fapnet import (
    FAPNet,
    FAPNetConfig,
    back_project,
    global_information,
    mask_pixels,
)
from training.models.resnet_psp import ResNetPSP

TINY = {"feature_dim": 16, "cnn_base": 8, "psp_channels": 64, "gfa_neighbours": 8, "attn_heads": 2, "head_dim": 32,
        "pn2_npoints": (32, 16), "pn2_radii": ((0.05, 0.1), (0.1, 0.2)), "pn2_nsamples": ((8, 16), (8, 16)),
        "pn2_sa_mlps": (((8, 8, 16), (8, 8, 16)), ((16, 16, 32), (16, 16, 32))),
        "pn2_fp_mlps": ((16, 16), (32, 32))}


def tiny(seed: int = 0, **extra) -> FAPNet:
    torch.manual_seed(seed)
    return FAPNet(FAPNetConfig(**{**TINY, **extra}))


def test_shapes_and_declarations():
    batch = make_batch([1, 3, 5, 6], n=64, rgb=True)
    model = tiny()
    pred = model(batch)
    assert pred["R"].shape == (4, 3, 3) and pred["t"].shape == (4, 3) and pred["size"].shape == (4, 3)
    assert pred["nocs"].shape == (4, 64, 3) and pred["depth_map"].shape == (4, 32, 32)
    assert model.encode(batch).shape == (4, 48)
    assert FAPNet.needs_rgb and FAPNet.needs_intrinsics and not FAPNet.needs_prior
    assert FAPNet.faithful == "partial" and FAPNet.departures
    with pytest.raises(ValueError, match="feature_dim"):
        FAPNetConfig(**{**TINY, "feature_dim": 32})


def test_parameter_count_near_the_paper():
    """Everything built (student + S-FAP autoencoder + siamese P-FAP teacher): 19.8 M, within
    10 % of the paper's 19 M; without weight sharing one more PointNet++ (2.44 M) is added,
    22.2 M against the paper's 21 M."""
    n = sum(p.numel() for p in FAPNet().parameters())
    assert abs(n - 19e6) < 0.1 * 19e6, n
    n2 = sum(p.numel() for p in FAPNet(FAPNetConfig(siamese=False)).parameters())
    assert 2.3e6 < n2 - n < 2.6e6 and abs(n2 - 21e6) < 0.1 * 21e6, n2


def test_eval_prediction_ignores_points_and_nocs():
    batch = make_batch([1, 2, 5, 6], n=64, rgb=True, seed=1)
    model = tiny().eval()
    with torch.no_grad():
        a = model(batch)
        moved = dict(batch, points=torch.randn_like(batch["points"]), nocs=torch.zeros_like(batch["nocs"]))
        b = model(moved)
        c = model(dict(batch, rgb=batch["rgb"].flip(-1)))
    for k in ("R", "t", "size", "nocs"):
        assert torch.equal(a[k], b[k]), k
    assert not torch.allclose(a["t"], c["t"])  # it does read the image
    del moved["points"]
    with torch.no_grad():
        assert torch.equal(model(moved)["t"], a["t"])


def test_eval_pixels_come_from_the_rgb_mask_alone():
    mask = torch.zeros(2, 4, 4, dtype=torch.bool)
    mask[0, 1, 1:4] = True  # flat 5, 6, 7
    fallback = torch.arange(6).view(2, 3)
    # Three pixels spread over a three-pixel mask; an empty mask keeps its fallback row.
    assert mask_pixels(mask, fallback).tolist() == [[5, 6, 7], [3, 4, 5]]
    mask[0, 3, 3] = True  # flat 5, 6, 7, 15: linspace(0, 3, 3) -> 0, 2 (1.5 rounds to even), 3
    assert mask_pixels(mask, fallback)[0].tolist() == [5, 7, 15]
    batch = make_batch([1, 2, 5, 6], n=64, rgb=True, seed=1)
    model = tiny().eval()
    # The depth points' pixels (choose) are a depth signal: at evaluation they are not read.
    other = dict(batch, choose=batch["choose"].flip(-1)[:, torch.randperm(64)])
    with torch.no_grad():
        a, b = model(batch), model(other)
        assert torch.equal(a["t"], b["t"]) and torch.equal(a["R"], b["R"])
        depth = tiny(test_pixels="depth").eval()
        assert not torch.allclose(depth(batch)["t"], depth(other)["t"])
        # The validation loss still pairs the batch's pixels with its points.
        want = model.loss(model._student(batch), batch)[0]
        assert torch.allclose(model.loss(a, batch)[0], want)


def test_phase_switch_changes_the_loss_terms():
    batch = make_batch([1, 4, 5, 6], n=64, rgb=True, seed=2)
    model = tiny()
    pred = model(batch)
    model.set_epoch(9)
    total1, p1 = model.loss(pred, batch)
    assert set(p1) == {"shape1", "depth", "depth_grad", "depth_normal", "mse1"}
    assert torch.allclose(total1, sum(p1.values()))
    model.set_epoch(10)
    total2, p2 = model.loss(pred, batch)
    assert set(p2) == {"mse2", "mse3", "shape2", "pose", "main"}
    assert torch.allclose(total2, 10 * (p2["mse2"] + p2["mse3"]) + p2["shape2"] + p2["pose"] + p2["main"])
    # Phase 1 does not train the pose head; phase 2 does.
    total1.backward(retain_graph=True)
    assert all(p.grad is None or float(p.grad.abs().sum()) == 0 for p in model.head.parameters())
    total2.backward()
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in model.head.parameters())


def test_geometry_helpers_hand_computed():
    K = torch.tensor([[[500.0, 0, 320], [0, 400, 240], [0, 0, 1]]])
    box = torch.tensor([[140.0, 220, 340, 420]])  # y1, x1, y2, x2: a 200 px square
    gi = global_information(K, box)[0]
    assert torch.allclose(gi, torch.tensor([2.5, 2.0, -0.2, -0.25, 0.2, 0.25]))
    # Crop pixel (row 1, col 2) of a 4x4 crop: centre at edge coordinates (x1 + 2.5 * 50, y1 + 1.5 * 50),
    # half a pixel less in OpenCV's pixel-centre coordinates (those of K).
    p = back_project(torch.tensor([[1 * 4 + 2]]), torch.tensor([[2.0]]), K, box, (4, 4))[0, 0]
    u, v = 220 + 125.0 - 0.5, 140 + 75.0 - 0.5
    assert torch.allclose(p, torch.tensor([(u - 320) / 500 * 2, (v - 240) / 400 * 2, 2.0]))


def test_depth_anchor_is_the_box_depth_and_can_be_switched_off():
    """z_box = 0.75 |mean size| f / side (f = (fx + fy) / 2), halved when the box side doubles;
    the predicted depth map is z_box + D_r + D_g, and depth_anchor: false leaves D_r + D_g."""
    K = torch.tensor([[500.0, 0, 320], [0, 400, 240], [0, 0, 1]]).expand(2, 3, 3)
    box = torch.tensor([[140.0, 220, 340, 420], [140.0, 220, 540, 620]])  # 200 and 400 px squares
    model = tiny()
    cls = torch.tensor([3, 3])
    z = model.box_depth(cls, K, box)
    expected = 0.75 * model.mean_size[3].norm() * 450.0 / 200.0
    assert torch.allclose(z, torch.stack([expected, expected / 2]))
    batch = make_batch([1, 3, 5, 6], n=64, rgb=True)
    off = tiny(depth_anchor=False)
    on = tiny()  # same seed: the same weights, plus the gain (no parameter in the off model)
    assert sum(p.numel() for p in on.parameters()) - sum(p.numel() for p in off.parameters()) == 7
    with torch.no_grad():
        diff = on(batch)["depth_map"] - off(batch)["depth_map"]
    z_box = on.box_depth(batch["cls_id"], batch["K"], batch["crop_box"])
    assert torch.allclose(diff, z_box[:, None, None].expand_as(diff), atol=1e-5)


def test_translation_starts_from_the_box_centre_ray():
    """With the translation head's output zeroed, t lies on the ray through the box centre (OpenCV
    pixel centres) at the mean depth of the back-projected points; box_ray: false puts it at the
    points' mean (the same depth, other x and y)."""
    batch = make_batch([1, 3, 5, 6], n=64, rgb=True, seed=2)
    pred = {}
    for box_ray in (True, False):
        model = tiny(box_ray=box_ray)
        torch.nn.init.zeros_(model.head.t[-1].weight), torch.nn.init.zeros_(model.head.t[-1].bias)
        with torch.no_grad():
            pred[box_ray] = model(batch)["t"]
    K, box, t = batch["K"], batch["crop_box"], pred[True]
    u, v = (box[:, 1] + box[:, 3]) / 2 - 0.5, (box[:, 0] + box[:, 2]) / 2 - 0.5
    uv = torch.stack([K[:, 0, 0] * t[:, 0] / t[:, 2] + K[:, 0, 2], K[:, 1, 1] * t[:, 1] / t[:, 2] + K[:, 1, 2]], 1)
    assert torch.allclose(uv, torch.stack([u, v], 1), atol=1e-3)
    # Same seed, same depth network: the same mean depth, a different point on that plane.
    assert torch.allclose(pred[False][:, 2], t[:, 2], atol=1e-5) and not torch.allclose(pred[False], t, atol=1e-3)


def test_depth_loss_zero_for_exact_depth():
    batch = make_batch([1, 5], n=64, rgb=True, seed=3)
    model = tiny()
    B, H, W = 2, 32, 32
    gt = torch.full((B, H * W), 0.7)
    gt.scatter_(1, batch["choose"], batch["points"][..., 2])
    parts = model.depth_loss(gt.view(B, H, W), batch)
    assert all(float(v) < 1e-6 for v in parts.values()), parts
    parts = model.depth_loss(gt.view(B, H, W) + 0.1, batch)
    assert abs(float(parts["depth"]) - 0.1) < 1e-5 and float(parts["depth_grad"]) < 1e-5


def test_cnn_keeps_the_crop_resolution():
    out = ResNetPSP(out_channels=5, base=8, psp_channels=32)(torch.rand(1, 3, 32, 32))
    assert out.shape == (1, 5, 32, 32)


@pytest.mark.slow
def test_overfits_8_instances():
    """8 RGB instances (32 px crops, 64 points), 30 phase-1 then 100 phase-2 Adam steps of
    the tiny config: the main loss (Eq. 8) falls below 70 % of its phase-2 start (measured
    57 % after 100 steps, 50 % after 150; RGB-only pose needs far longer to fit) and the
    translation error falls (measured 20.5 -> 5.2 cm)."""
    batch = make_batch([1, 2, 3, 4, 5, 6, 4, 5], n=64, rgb=True, seed=6)
    model = tiny(seed=0)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    model.set_epoch(0)
    for _ in range(30):
        total, _ = model.loss(model(batch), batch)
        opt.zero_grad()
        total.backward()
        opt.step()
    model.set_epoch(10)
    first = t_first = None
    for _ in range(100):
        pred = model(batch)
        total, parts = model.loss(pred, batch)
        if first is None:
            first, t_first = float(parts["main"].detach()), float((pred["t"] - batch["t"]).detach().norm(dim=-1).mean())
        opt.zero_grad()
        total.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        pred = model(batch)
        _, last = model.loss(pred, batch)
    assert float(last["main"]) < 0.7 * first, (first, float(last["main"]))
    assert float((pred["t"] - batch["t"]).norm(dim=-1).mean()) < t_first
